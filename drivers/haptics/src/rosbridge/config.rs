//! The configuration of [`RosbridgeOmni`](super::RosbridgeOmni): TOML section
//! `[haptic.rosbridge]` of a rig file.

use core::time::Duration;

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use serde::Deserialize;
use tandem_hal::config::{InvalidConfig, in_range};

/// The rosbridge server's default address (`rosbridge_websocket` port 9090, `docs/protocols/haptics.md` §2.2).
pub const DEFAULT_URL: &str = "ws://localhost:9090";
/// The ROS 2 `omni_common` node's pose topic (prefix `phantom`, `docs/protocols/haptics.md` §2.1).
pub const DEFAULT_POSE_TOPIC: &str = "/phantom/pose";
/// The pose topic's type.
pub const DEFAULT_POSE_TYPE: &str = "geometry_msgs/msg/PoseStamped";
/// The ROS 2 `omni_common` node's button topic.
pub const DEFAULT_BUTTON_TOPIC: &str = "/phantom/button";
/// The button topic's type.
pub const DEFAULT_BUTTON_TYPE: &str = "omni_msgs/msg/OmniButtonEvent";
/// The ROS 2 `omni_common` node's force topic (it subscribes to it).
pub const DEFAULT_FORCE_TOPIC: &str = "/phantom/force_feedback";
/// The force topic's type.
pub const DEFAULT_FORCE_TYPE: &str = "omni_msgs/msg/OmniFeedback";
/// The twist topic's type when one is configured.
pub const DEFAULT_TWIST_TYPE: &str = "geometry_msgs/msg/TwistStamped";
/// The Omni's and the Touch's nominal maximum force, N (CHAI3D, `docs/protocols/haptics.md` §3).
pub const OMNI_MAX_FORCE: f64 = 3.3;

/// A rigid transform `T_mo^ros`: the ROS driver's base frame expressed in `mo`. Translation in
/// metres; rotation `R = Rz(yaw) Ry(pitch) Rx(roll)` from `rpy = [roll, pitch, yaw]` in radians
/// (the URDF convention, as the controller's transforms).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FrameTransform {
    /// The ROS frame's origin in `mo`, m (default 0: the ROS 2 node's origin, OpenHaptics'
    /// workspace centre, is `mo`'s).
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub translation: [f64; 3],
    /// `[roll, pitch, yaw]`, rad (default `[0, 0, pi/2]`, see [`RosbridgeOmniConfig`]).
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub rpy: [f64; 3],
}

impl Default for FrameTransform {
    fn default() -> Self {
        FrameTransform {
            translation: [0.0; 3],
            rpy: [0.0, 0.0, core::f64::consts::FRAC_PI_2],
        }
    }
}

impl FrameTransform {
    /// The transform as an isometry.
    pub fn isometry(&self) -> Isometry3<f64> {
        let [x, y, z] = self.translation;
        let [roll, pitch, yaw] = self.rpy;
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(roll, pitch, yaw),
        )
    }

    fn validate(&self) -> Result<(), InvalidConfig> {
        use tandem_hal::config::{bounds as b, each_within};
        each_within(
            "translation",
            &self.translation,
            b::MOUNT_OFFSET,
            "m",
            "a device frame",
        )?;
        each_within("rpy", &self.rpy, b::ANGLE, "rad", "a rotation")
    }
}

/// Configuration of [`RosbridgeOmni`](super::RosbridgeOmni) (`[haptic.rosbridge]`).
///
/// Topic names and types default to the ROS 2 `omni_common` node (`docs/protocols/haptics.md` §2.1): it
/// publishes `/phantom/pose` (metres) and `/phantom/button` and subscribes to
/// `/phantom/force_feedback`. For ROS 1 `phantom_omni` use `omni1_*` topics with ROS 1 type
/// names (`phantom_omni/OmniFeedback`, ...).
///
/// The default `transform` is the ROS 2 node's axes: it publishes HD positions re-ordered as
/// `(x_hd, -z_hd, y_hd)`, that is X to the operator's right, Y into the screen, Z up, and takes
/// forces in the same axes (it renders `(f_x, f_z, -f_y)` in HD). `mo` has X toward the
/// operator, Y right, Z up (`docs/controller.md` §1), so `T_mo^ros` is a yaw of +90 degrees.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct RosbridgeOmniConfig {
    /// The rosbridge server, `ws://host:port` (default `ws://localhost:9090`).
    pub url: String,
    /// The stylus pose topic (default `/phantom/pose`).
    pub pose_topic: String,
    /// Its type (default `geometry_msgs/msg/PoseStamped`).
    pub pose_type: String,
    /// The button topic (default `/phantom/button`).
    pub button_topic: String,
    /// Its type (default `omni_msgs/msg/OmniButtonEvent`).
    pub button_type: String,
    /// The force topic the driver advertises and publishes (default
    /// `/phantom/force_feedback`).
    pub force_topic: String,
    /// Its type (default `omni_msgs/msg/OmniFeedback`).
    pub force_type: String,
    /// A tip velocity topic (`TwistStamped` or `Twist`, in the ROS frame), or empty for none
    /// (default): the velocity is then differentiated from the pose stream.
    pub twist_topic: String,
    /// Its type (default `geometry_msgs/msg/TwistStamped`).
    pub twist_type: String,
    /// `T_mo^ros`, the ROS base frame in `mo` (default: translation 0, yaw +pi/2).
    pub transform: FrameTransform,
    /// A rotation applied on the tip side, `R_mi = R_mo^ros R_ros^tip R_tip`, `[roll, pitch,
    /// yaw]` rad (default 0): the ROS 2 node's orientation is `R_offset R_hd`, not a change of
    /// basis, so a rig that uses the stylus orientation calibrates this.
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub tip_rpy: [f64; 3],
    /// Metres per unit of the pose topic's positions (default 1.0: the ROS 2 node's
    /// `phantom/pose` is in metres with its default `units = mm`).
    pub position_scale: f64,
    /// The largest force sent, N, at most 3.3 (default 3.3, the Omni's and Touch's nominal
    /// maximum, `docs/protocols/haptics.md` §3).
    pub max_force: f64,
    /// The rate poses are asked for and reported as [`HapticInfo::rate_hz`], Hz (default 100):
    /// the subscription's `throttle_rate` is `1000 / rate_hz` ms. In [1, 1000].
    ///
    /// [`HapticInfo::rate_hz`]: tandem_hal::HapticInfo::rate_hz
    pub rate_hz: f64,
    /// The most force messages sent per second, Hz (default 100); a newer force replaces one
    /// not yet sent. In [1, 1000].
    pub force_rate_hz: f64,
    /// No pose for this long makes `sample()` fail with `Timeout`, s (default 0.1, MoveIt
    /// Servo's `incoming_command_timeout`, `docs/protocols/haptics.md` §4.1).
    pub stale_after: f64,
    /// No pose for this long (or none since connecting) makes `sample()` fail with
    /// `Disconnected`, s (default 1.0); at least `stale_after`.
    pub disconnect_after: f64,
    /// How long `connect` waits for the WebSocket handshake, s (default 5).
    pub connect_timeout: f64,
    /// Half extents of the reachable box in `mo`, m (default `[0.08, 0.08, 0.06]`, as the
    /// simulated Omni; the datasheet box is 160 W x 120 H x 70 D mm).
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub workspace_half_extents: [f64; 3],
    /// Without a new `set_force` for this long on the injected clock the I/O thread publishes
    /// one zero force (the ROS node holds the last force forever) and sends nothing else until
    /// the next `set_force`, counted in
    /// [`RosbridgeStats::force_timeouts`](super::RosbridgeStats::force_timeouts)
    /// (`docs/protocols/haptics.md` §4.6, "Force freshness"), s (default 0.05; in [0.001, 1]).
    pub command_timeout: f64,
}

impl Default for RosbridgeOmniConfig {
    fn default() -> Self {
        RosbridgeOmniConfig {
            url: DEFAULT_URL.to_string(),
            pose_topic: DEFAULT_POSE_TOPIC.to_string(),
            pose_type: DEFAULT_POSE_TYPE.to_string(),
            button_topic: DEFAULT_BUTTON_TOPIC.to_string(),
            button_type: DEFAULT_BUTTON_TYPE.to_string(),
            force_topic: DEFAULT_FORCE_TOPIC.to_string(),
            force_type: DEFAULT_FORCE_TYPE.to_string(),
            twist_topic: String::new(),
            twist_type: DEFAULT_TWIST_TYPE.to_string(),
            transform: FrameTransform::default(),
            tip_rpy: [0.0; 3],
            position_scale: 1.0,
            max_force: OMNI_MAX_FORCE,
            rate_hz: 100.0,
            force_rate_hz: 100.0,
            stale_after: 0.1,
            disconnect_after: 1.0,
            connect_timeout: 5.0,
            workspace_half_extents: [0.08, 0.08, 0.06],
            command_timeout: 0.05,
        }
    }
}

impl RosbridgeOmniConfig {
    /// The default configuration for the server at `url`.
    pub fn for_url(url: impl Into<String>) -> Self {
        RosbridgeOmniConfig {
            url: url.into(),
            ..Self::default()
        }
    }

    /// Checks every value.
    ///
    /// # Errors
    /// The first [`InvalidConfig`], naming the key.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        if !(self.url.starts_with("ws://") || self.url.starts_with("wss://")) {
            return Err(InvalidConfig::new(
                "url",
                format!("must start with ws:// or wss://, got {:?}", self.url),
            ));
        }
        for (key, topic) in [
            ("pose_topic", &self.pose_topic),
            ("button_topic", &self.button_topic),
            ("force_topic", &self.force_topic),
        ] {
            if topic.is_empty() {
                return Err(InvalidConfig::new(key, "must not be empty"));
            }
        }
        for (key, ty) in [
            ("pose_type", &self.pose_type),
            ("button_type", &self.button_type),
            ("force_type", &self.force_type),
            ("twist_type", &self.twist_type),
        ] {
            if !ty.contains('/') {
                return Err(InvalidConfig::new(
                    key,
                    format!("must be a ROS type `pkg/msg/Type` or `pkg/Type`, got {ty:?}"),
                ));
            }
        }
        self.transform
            .validate()
            .map_err(|e| e.within("transform"))?;
        use tandem_hal::config::{
            bounds as b, each_positive_at_most, each_within, positive_at_most,
        };
        each_within("tip_rpy", &self.tip_rpy, b::ANGLE, "rad", "a rotation")?;
        positive_at_most(
            "position_scale",
            self.position_scale,
            b::SCALE,
            "m per pose unit",
            "a unit conversion",
        )?;
        if !(self.max_force.is_finite() && self.max_force > 0.0 && self.max_force <= OMNI_MAX_FORCE)
        {
            return Err(InvalidConfig::new(
                "max_force",
                format!(
                    "must lie in (0, {OMNI_MAX_FORCE}] N (the Omni's nominal maximum), got {}",
                    self.max_force
                ),
            ));
        }
        in_range("rate_hz", self.rate_hz, 1.0, 1000.0)?;
        in_range("force_rate_hz", self.force_rate_hz, 1.0, 1000.0)?;
        in_range("stale_after", self.stale_after, 0.001, 60.0)?;
        in_range(
            "disconnect_after",
            self.disconnect_after,
            self.stale_after,
            600.0,
        )?;
        in_range("connect_timeout", self.connect_timeout, 0.001, 600.0)?;
        each_positive_at_most(
            "workspace_half_extents",
            &self.workspace_half_extents,
            b::HAPTIC_WORKSPACE,
            "m",
            "a haptic device",
        )?;
        in_range("command_timeout", self.command_timeout, 0.001, 1.0)?;
        Ok(())
    }

    /// The subscription's `throttle_rate`, ms.
    pub fn throttle_ms(&self) -> u32 {
        (1000.0 / self.rate_hz).round().clamp(0.0, 1000.0) as u32
    }

    pub(crate) fn stale_after(&self) -> Duration {
        secs(self.stale_after)
    }

    pub(crate) fn disconnect_after(&self) -> Duration {
        secs(self.disconnect_after)
    }

    pub(crate) fn connect_timeout(&self) -> Duration {
        secs(self.connect_timeout)
    }

    pub(crate) fn command_timeout(&self) -> Duration {
        secs(self.command_timeout)
    }

    pub(crate) fn force_period(&self) -> Duration {
        secs(1.0 / self.force_rate_hz)
    }
}

fn secs(s: f64) -> Duration {
    Duration::try_from_secs_f64(s).unwrap_or(Duration::ZERO)
}
