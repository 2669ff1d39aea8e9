//! `[haptic.haply]`: where the Inverse Service is, which Inverse3 to drive, limits, and how the
//! service's axes map onto `mo`.

use core::time::Duration;

use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};
use tandem_hal::config::{self, InvalidConfig};
use tandem_hal::{HapticInfo, Vector3};

/// The Inverse Service's simulation channel (`docs/protocols/haptics.md` §1.3, "Service and ports").
pub const DEFAULT_URL: &str = "ws://localhost:10001";

/// One axis of the service's basis with a sign, as written in a rig file: `"+x"`, `"-y"`, ...
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum DeviceAxis {
    /// The service's +X (default basis: right).
    #[serde(rename = "+x")]
    PlusX,
    /// The service's -X.
    #[serde(rename = "-x")]
    MinusX,
    /// The service's +Y (default basis: forward, away from the operator).
    #[serde(rename = "+y")]
    PlusY,
    /// The service's -Y.
    #[serde(rename = "-y")]
    MinusY,
    /// The service's +Z (up).
    #[serde(rename = "+z")]
    PlusZ,
    /// The service's -Z.
    #[serde(rename = "-z")]
    MinusZ,
}

impl DeviceAxis {
    /// (index of the service axis, sign).
    const fn index_sign(self) -> (usize, f64) {
        match self {
            DeviceAxis::PlusX => (0, 1.0),
            DeviceAxis::MinusX => (0, -1.0),
            DeviceAxis::PlusY => (1, 1.0),
            DeviceAxis::MinusY => (1, -1.0),
            DeviceAxis::PlusZ => (2, 1.0),
            DeviceAxis::MinusZ => (2, -1.0),
        }
    }
}

/// The `[haptic.haply]` section of a rig file. Every key has a default; unknown keys are
/// refused.
///
/// ```toml
/// [haptic.haply]
/// url = "ws://localhost:10001"
/// device_id = "049D"          # or device_index = 0; neither: the first Inverse3 listed
/// max_force = 5.0             # N
/// axes = ["-y", "+x", "+z"]   # mo X, Y, Z taken from these service axes
/// origin = [0.0, -0.12, 0.15] # the mo origin in the service's frame, m
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HaplyConfig {
    /// The simulation channel's WebSocket URL. Default [`DEFAULT_URL`].
    pub url: String,
    /// Drive the Inverse3 with this `device_id` (compared without regard to ASCII case).
    /// Default none; at most one of `device_id` and `device_index`.
    pub device_id: Option<String>,
    /// Drive the `device_index`-th Inverse3 of the service's inventory (0-based). Default
    /// none; with neither key the first one is driven.
    pub device_index: Option<usize>,
    /// The largest force accepted by `set_force`, N. Default 5.0: the spec found no Inverse3
    /// force rating (`docs/protocols/haptics.md` §1.3, "Verdict"), so this is a conservative limit; raise it for
    /// your unit.
    pub max_force: f64,
    /// Which service axis, with sign, gives each `mo` axis (X, Y, Z). Default
    /// `["-y", "+x", "+z"]`: with the service's default basis (+X right, +Y forward, +Z up)
    /// and the operator in front of the device, `mo` X (toward the operator) is service -Y,
    /// `mo` Y (operator's right) is service +X, `mo` Z (up) is service +Z (`docs/controller.md` §1). Must
    /// be a proper rotation (each axis once, determinant +1).
    pub axes: [DeviceAxis; 3],
    /// The `mo` origin in the service's frame, m. Default `[0.0, -0.12, 0.15]`, the cursor
    /// position of the service's documented inventory example (websocket-protocol page): a
    /// neutral point in front of the base. Measure yours with the handle at rest centre.
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub origin: [f64; 3],
    /// Half extents of the reachable box about the `mo` origin, m (for `info()`). Default
    /// 0.10 m each, the workspace radius Haply's tutorials clamp the Inverse3 to.
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub workspace_half_extents: [f64; 3],
    /// The nominal tick rate reported by `info()`, Hz. Default 1000: the service ticks as fast
    /// as the client replies (`docs/protocols/haptics.md` §1.3, "Loop semantics").
    pub rate_hz: f64,
    /// Data older than this on the injected clock makes `sample()` return `Timeout`, s.
    /// Default 0.02.
    pub stale_after: f64,
    /// No frame for this long on the injected clock makes `sample()` return `Disconnected`,
    /// s. Default 0.1 (MoveIt Servo's `incoming_command_timeout`, `docs/protocols/haptics.md` §4.6). Must be at
    /// least `stale_after`.
    pub disconnect_after: f64,
    /// How long `connect` waits for the socket and the inventory frame, s (wall time: it paces
    /// a socket, not the control cycle). Default 2.0.
    pub connect_timeout: f64,
    /// The session profile name sent on the first message. Default `"tandem"`.
    pub profile_name: String,
    /// Without a new `set_force` for this long on the injected clock the I/O thread sends a
    /// zero force (and counts it in [`HaplyStats::force_timeouts`](super::HaplyStats)) until
    /// the next one, so a stalled controller leaves no force on the handle
    /// (`docs/protocols/haptics.md` §4.6, "Force freshness"), s. Default 0.05; in [0.001, 1].
    pub command_timeout: f64,
}

impl Default for HaplyConfig {
    fn default() -> Self {
        HaplyConfig {
            url: DEFAULT_URL.to_string(),
            device_id: None,
            device_index: None,
            max_force: 5.0,
            axes: [DeviceAxis::MinusY, DeviceAxis::PlusX, DeviceAxis::PlusZ],
            origin: [0.0, -0.12, 0.15],
            workspace_half_extents: [0.10, 0.10, 0.10],
            rate_hz: 1000.0,
            stale_after: 0.02,
            disconnect_after: 0.1,
            connect_timeout: 2.0,
            profile_name: "tandem".to_string(),
            command_timeout: 0.05,
        }
    }
}

/// The rotation from the service's frame to `mo`: `v_mo = R v_service`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisMap {
    r: Matrix3<f64>,
}

impl AxisMap {
    /// The map of `axes` (see [`HaplyConfig::axes`]).
    ///
    /// # Errors
    /// `axes` when an axis repeats or the map is a reflection.
    pub fn new(axes: [DeviceAxis; 3]) -> Result<Self, InvalidConfig> {
        let mut r = Matrix3::zeros();
        let mut used = [false; 3];
        for (row, axis) in axes.iter().enumerate() {
            let (col, sign) = axis.index_sign();
            match used.get_mut(col) {
                Some(u) if !*u => *u = true,
                _ => {
                    return Err(InvalidConfig::new(
                        "axes",
                        format!("service axis {axis:?} used twice in {axes:?}"),
                    ));
                }
            }
            if let Some(c) = r.get_mut((row, col)) {
                *c = sign;
            }
        }
        if r.determinant() < 0.0 {
            return Err(InvalidConfig::new(
                "axes",
                format!("{axes:?} is a reflection; mo is right-handed (negate one axis)"),
            ));
        }
        Ok(AxisMap { r })
    }

    /// A service-frame vector in `mo`.
    pub fn to_mo(&self, v: Vector3<f64>) -> Vector3<f64> {
        self.r * v
    }

    /// A `mo` vector in the service's frame.
    pub fn to_device(&self, v: Vector3<f64>) -> Vector3<f64> {
        self.r.transpose() * v
    }
}

impl HaplyConfig {
    /// Checks every value; the key in the error is relative to `[haptic.haply]`.
    ///
    /// # Errors
    /// The first invalid key.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        if !(self.url.starts_with("ws://") || self.url.starts_with("wss://")) {
            return Err(InvalidConfig::new(
                "url",
                format!("must be a ws:// URL, got {:?}", self.url),
            ));
        }
        if self.device_id.is_some() && self.device_index.is_some() {
            return Err(InvalidConfig::new(
                "device_id",
                "give device_id or device_index, not both",
            ));
        }
        if let Some(id) = &self.device_id
            && id.is_empty()
        {
            return Err(InvalidConfig::new("device_id", "must not be empty"));
        }
        use tandem_hal::config::bounds as b;
        const DEVICE: &str = "a haptic device";
        config::positive_at_most("max_force", self.max_force, b::HAPTIC_FORCE, "N", DEVICE)?;
        AxisMap::new(self.axes)?;
        config::each_within("origin", &self.origin, b::HAPTIC_WORKSPACE, "m", DEVICE)?;
        config::each_positive_at_most(
            "workspace_half_extents",
            &self.workspace_half_extents,
            b::HAPTIC_WORKSPACE,
            "m",
            DEVICE,
        )?;
        config::positive_at_most("rate_hz", self.rate_hz, b::RATE_HZ, "Hz", DEVICE)?;
        config::positive_at_most("stale_after", self.stale_after, b::TIMEOUT, "s", "a link")?;
        config::positive_at_most(
            "disconnect_after",
            self.disconnect_after,
            b::TIMEOUT,
            "s",
            "a link",
        )?;
        if self.disconnect_after < self.stale_after {
            return Err(InvalidConfig::new(
                "disconnect_after",
                format!(
                    "must be at least stale_after ({} s), got {} s",
                    self.stale_after, self.disconnect_after
                ),
            ));
        }
        config::positive_at_most(
            "connect_timeout",
            self.connect_timeout,
            b::TIMEOUT,
            "s",
            "a link",
        )?;
        config::in_range("command_timeout", self.command_timeout, 0.001, 1.0)?;
        Ok(())
    }

    /// The axis map of [`axes`](Self::axes).
    ///
    /// # Errors
    /// As [`AxisMap::new`].
    pub fn axis_map(&self) -> Result<AxisMap, InvalidConfig> {
        AxisMap::new(self.axes)
    }

    /// `stale_after` as a duration.
    pub fn stale_after(&self) -> Duration {
        secs(self.stale_after)
    }

    /// `disconnect_after` as a duration.
    pub fn disconnect_after(&self) -> Duration {
        secs(self.disconnect_after)
    }

    /// `connect_timeout` as a duration.
    pub fn connect_timeout(&self) -> Duration {
        secs(self.connect_timeout)
    }

    /// `command_timeout` as a duration.
    pub fn command_timeout(&self) -> Duration {
        secs(self.command_timeout)
    }

    /// What `info()` reports for this configuration.
    pub fn info(&self) -> HapticInfo {
        let [hx, hy, hz] = self.workspace_half_extents;
        HapticInfo {
            model: "Haply Inverse3",
            workspace_half_extents: Vector3::new(hx, hy, hz),
            max_force: self.max_force,
            renders_torque: false,
            rate_hz: self.rate_hz,
        }
    }
}

/// Seconds as a duration; negative or NaN gives zero, too large saturates (never panics).
fn secs(s: f64) -> Duration {
    Duration::try_from_secs_f64(s.max(0.0)).unwrap_or(Duration::MAX)
}
