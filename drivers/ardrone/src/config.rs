//! The driver's configuration (TOML section `[drone.ardrone]` of a rig file).

use core::net::{IpAddr, Ipv4Addr};
use core::time::Duration;

use serde::Deserialize;
use tandem_hal::config::{InvalidConfig, in_range};
use tandem_hal::{CameraLimits, Isometry3};

/// Standard gravity, m/s^2 (the tilt-to-speed model).
pub const GRAVITY: f64 = 9.81;

/// 1/s: the tilt-to-speed model's largest drag; 100/s settles it in 10 ms, faster than the
/// drone's own attitude loop.
pub(crate) const MAX_TILT_DRAG: f64 = 100.0;

/// Configuration of [`ArDrone`](crate::ArDrone). Every default is the real drone's
/// (`docs/protocols/ardrone.md` §1 and §2.6) or, where the drone has no such setting, this project's
/// choice, said so below.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct ArDroneConfig {
    /// The drone's address (default 192.168.1.1, the drone's own access point). Navdata from
    /// any other address is dropped and counted.
    pub address: IpAddr,
    /// The drone's AT-command port, UDP (default 5556).
    pub at_port: u16,
    /// The drone's navdata port, UDP (default 5554).
    pub navdata_port: u16,
    /// The drone's video port, TCP (default 5555).
    pub video_port: u16,
    /// The drone's control (configuration) port, TCP (default 5559).
    pub control_port: u16,
    /// The local address the driver's sockets bind to (default 0.0.0.0).
    pub bind: IpAddr,
    /// The local navdata port (default 0: any free port; the drone answers the port the
    /// wake-up came from).
    pub local_navdata_port: u16,
    /// Period of the AT-command stream, s (default 0.03: the guide's 30 ms; must stay well
    /// under the drone's 50 ms watchdog, section 2.7).
    pub command_period: f64,
    /// Navdata silence after which the link counts as lost and the driver reconnects, s
    /// (default 0.5; the demo stream runs at 15 Hz).
    pub stale_after: f64,
    /// Period of the navdata wake-up while nothing arrives, s (default 0.2; node-ar-drone
    /// uses 0.1, the SDK 1.0).
    pub wakeup_period: f64,
    /// How long a CONFIG may wait for its ACK (navdata state bit 6) before it is sent again,
    /// s (default 0.5, node-ar-drone's timeout).
    pub ack_timeout: f64,
    /// How often a CONFIG is sent before it is given up (default 3).
    pub config_attempts: u8,
    /// Velocity commands older than this are replaced by hover, s (default 0.3): the stream
    /// never stops, but a silent teleoperation loop no longer steers the drone.
    pub command_timeout: f64,
    /// Ask for the demo navdata (15 Hz, demo option only) instead of the full navdata
    /// (200 Hz, every option) (default true).
    pub navdata_demo: bool,
    /// `control:altitude_max`, m (default 10.0; the drone's own default is 3 m, below the
    /// default camera placement 5 m up, `docs/controller.md` §2).
    pub altitude_max: f64,
    /// `control:euler_angle_max`: the tilt of a full PCMD roll or pitch, rad (default 0.2094,
    /// the drone's 12 degrees).
    pub euler_angle_max: f64,
    /// `control:control_vz_max`: the vertical speed of a full PCMD gaz, m/s (default 0.7).
    pub control_vz_max: f64,
    /// `control:control_yaw`: the yaw rate of a full PCMD yaw, rad/s (default 1.745).
    pub control_yaw: f64,
    /// `control:outdoor` (default false: indoor limits and hull).
    pub outdoor: bool,
    /// Largest horizontal speed command, m/s (default 2.0). Also bounded by the tilt model:
    /// `g tan(euler_angle_max) / tilt_drag`.
    pub max_horizontal_speed: f64,
    /// Linear drag of the tilt-to-speed model, 1/s (default 1.0, this project's model): a
    /// tilt `a` held gives a speed `g tan(a) / tilt_drag`. The feed-forward of the velocity
    /// loop.
    pub tilt_drag: f64,
    /// Proportional gain of the horizontal velocity loop, (m/s^2) per (m/s) (default 1.0).
    pub velocity_gain: f64,
    /// Integral gain of the horizontal velocity loop, (m/s^2) per m (default 0.5; 0 turns it
    /// off). Its contribution is bounded to half of `euler_angle_max`.
    pub velocity_integral_gain: f64,
    /// Use multiconfiguration ids for the keys that need them (section 2.6, default true).
    pub multiconfig: bool,
    /// `custom:session_id`, 8 hex digits (default "74616e64", "tand").
    pub session_id: String,
    /// `custom:profile_id`, 8 hex digits (default "74616e64").
    pub profile_id: String,
    /// `custom:application_id`, 8 hex digits (default "74616e64").
    pub application_id: String,
    /// Downward pitch of the camera's optical axis from the body's forward axis, rad (default
    /// 1.0304, the simulated drone's: the real front camera looks straight ahead (0), so
    /// either tilt the drone's camera mount or set this to what the rig really has).
    pub camera_pitch: f64,
    /// Camera position in the body frame, m (default 0.2 m forward, the front camera).
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub camera_offset: [f64; 3],
}

impl Default for ArDroneConfig {
    fn default() -> Self {
        ArDroneConfig {
            address: IpAddr::V4(Ipv4Addr::new(192, 168, 1, 1)),
            at_port: 5556,
            navdata_port: 5554,
            video_port: 5555,
            control_port: 5559,
            bind: IpAddr::V4(Ipv4Addr::UNSPECIFIED),
            local_navdata_port: 0,
            command_period: 0.03,
            stale_after: 0.5,
            wakeup_period: 0.2,
            ack_timeout: 0.5,
            config_attempts: 3,
            command_timeout: 0.3,
            navdata_demo: true,
            altitude_max: 10.0,
            euler_angle_max: 0.2094,
            control_vz_max: 0.7,
            control_yaw: 1.745,
            outdoor: false,
            max_horizontal_speed: 2.0,
            tilt_drag: 1.0,
            velocity_gain: 1.0,
            velocity_integral_gain: 0.5,
            multiconfig: true,
            session_id: "74616e64".to_string(),
            profile_id: "74616e64".to_string(),
            application_id: "74616e64".to_string(),
            camera_pitch: 1.0304,
            camera_offset: [0.2, 0.0, 0.0],
        }
    }
}

impl ArDroneConfig {
    /// The default configuration aimed at a drone (or emulator) at `address`, with the real
    /// ports.
    pub fn at_address(address: IpAddr) -> Self {
        ArDroneConfig {
            address,
            ..ArDroneConfig::default()
        }
    }

    /// Checks every value.
    ///
    /// # Errors
    /// The first [`InvalidConfig`], naming the key.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        in_range("command_period", self.command_period, 0.005, 0.045)?;
        in_range("stale_after", self.stale_after, 0.1, 10.0)?;
        in_range("wakeup_period", self.wakeup_period, 0.01, 5.0)?;
        in_range("ack_timeout", self.ack_timeout, 0.05, 10.0)?;
        if self.config_attempts == 0 {
            return Err(InvalidConfig::new("config_attempts", "must be at least 1"));
        }
        in_range("command_timeout", self.command_timeout, 0.01, 10.0)?;
        // The drone takes altitude_max in mm as an integer; below 0.5 m it cannot hover.
        in_range("altitude_max", self.altitude_max, 0.5, 100.0)?;
        // Section 2.6: the firmware accepts 0 to 30 degrees (0.52 rad).
        in_range("euler_angle_max", self.euler_angle_max, 0.01, 0.52)?;
        in_range("control_vz_max", self.control_vz_max, 0.2, 2.0)?;
        in_range("control_yaw", self.control_yaw, 0.7, 6.11)?;
        use tandem_hal::config::{bounds as b, each_within, port_nonzero, positive_at_most};
        // The drone listens on these (ardrone.md §1): the driver must name them.
        port_nonzero("at_port", self.at_port)?;
        port_nonzero("navdata_port", self.navdata_port)?;
        port_nonzero("video_port", self.video_port)?;
        port_nonzero("control_port", self.control_port)?;
        positive_at_most(
            "max_horizontal_speed",
            self.max_horizontal_speed,
            b::DRONE_SPEED,
            "m/s",
            "a camera drone",
        )?;
        positive_at_most(
            "tilt_drag",
            self.tilt_drag,
            MAX_TILT_DRAG,
            "1/s",
            "the tilt-to-speed model",
        )?;
        each_within(
            "camera_offset",
            &self.camera_offset,
            b::MOUNT_OFFSET,
            "m",
            "a camera mount",
        )?;
        in_range("velocity_gain", self.velocity_gain, 0.0, 100.0)?;
        in_range(
            "velocity_integral_gain",
            self.velocity_integral_gain,
            0.0,
            100.0,
        )?;
        for (key, id) in [
            ("session_id", &self.session_id),
            ("profile_id", &self.profile_id),
            ("application_id", &self.application_id),
        ] {
            if id.len() != 8 || !id.bytes().all(|b| b.is_ascii_hexdigit()) {
                return Err(InvalidConfig::new(
                    key,
                    format!("`{id}` is not 8 hexadecimal digits"),
                ));
            }
        }
        in_range(
            "camera_pitch",
            self.camera_pitch,
            -core::f64::consts::FRAC_PI_2,
            core::f64::consts::FRAC_PI_2,
        )?;
        Ok(())
    }

    /// The command limits: the configured horizontal speed, bounded by what the tilt limit
    /// can hold in the tilt model; the vertical speed and yaw rate of a full PCMD.
    pub fn limits(&self) -> CameraLimits {
        let tilt_speed = GRAVITY * self.euler_angle_max.tan() / self.tilt_drag;
        CameraLimits {
            max_horizontal_speed: self.max_horizontal_speed.min(tilt_speed),
            max_vertical_speed: self.control_vz_max,
            max_yaw_rate: self.control_yaw,
        }
    }

    /// The camera frame `c` in the body frame `d`: optical axis forward, pitched down by
    /// `camera_pitch`, image X to the body's right.
    pub fn camera_mount(&self) -> Isometry3<f64> {
        tandem_hal::camera::pitched_camera_mount(self.camera_pitch, self.camera_offset)
    }

    /// A configured time in seconds, to the microsecond (so that 0.03 s is 30 ms exactly,
    /// not the 29.999999 ms of its binary value).
    pub(crate) fn seconds(value: f64) -> Duration {
        Duration::from_micros((value.max(0.0) * 1e6).round() as u64)
    }
}
