//! The Falcon's configuration (TOML section `[haptic.falcon]` of a rig file).

use core::time::Duration;
use std::path::PathBuf;

use serde::Deserialize;
use tandem_hal::config::{InvalidConfig, in_range};
use tandem_hal::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// The default serial port: a udev symlink to the Falcon's `ttyUSB*` (see the module docs).
pub const DEFAULT_PORT: &str = "/dev/tandem-falcon";
/// The default firmware path. Nothing is installed there by tandem: the firmware is Novint's.
pub const DEFAULT_FIRMWARE: &str = "/etc/tandem/falcon/nvent_firmware.bin";

/// Configuration of [`Falcon`](super::Falcon), `[haptic.falcon]`. Unknown keys are refused.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct FalconConfig {
    /// The serial port of the Falcon's FTDI chip (default `/dev/tandem-falcon`).
    pub port: String,
    /// The firmware blob the user supplies (default `/etc/tandem/falcon/nvent_firmware.bin`);
    /// never shipped with tandem (`docs/protocols/haptics.md` §1.2, "Licensing traps").
    pub firmware: PathBuf,
    /// The largest force `set_force` accepts, N (default 8.0, CHAI3D's `m_maxLinearForce`;
    /// at most 9.0, the H3D figure).
    pub max_force: f64,
    /// The device-frame point that becomes the `mo` origin, m (default `[0, 0, 0.11]`, the
    /// workspace centre).
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub origin: [f64; 3],
    /// How the device is turned on the desk: its yaw about `mo` Z, degrees, counter-clockwise
    /// seen from above (default 0: the grip points at the operator).
    pub yaw_deg: f64,
    /// No valid packet for this long makes `sample()` fail with `Timeout`, s (default 0.02).
    pub stale_after: f64,
    /// No valid packet for this long makes `sample()` fail with `Disconnected`, s (default 0.1).
    pub disconnect_after: f64,
    /// `pump()` sends the next packet after this long without an answer, s (default 0.005).
    pub resend_after: f64,
    /// How long one bring-up step waits for its answer, real time, s (default 0.1).
    pub reply_timeout: f64,
    /// Attempts of the handshake, step 6 (default 100, as libnifalcon).
    pub handshake_attempts: u32,
    /// Attempts of the whole firmware load (default 3).
    pub firmware_attempts: u32,
    /// Whether each firmware chunk's echo is compared byte by byte (default true; libnifalcon's
    /// `skip_checksum` is the opposite).
    pub verify_firmware_echo: bool,
    /// Whether the driver sets the homing bit until all axes are homed (default true).
    pub home_on_start: bool,
    /// Whether `sample()` refuses to report positions before homing (default true): unhomed
    /// encoders are relative to where the grip was at power-on.
    pub require_homing: bool,
    /// Whether the driver drives the LEDs itself: red until homed, then green (default true).
    /// Off, the LEDs are whatever [`Falcon::set_leds`](super::Falcon::set_leds) sets.
    pub status_leds: bool,
    /// The cut-off of the first-order filter on the finite-difference velocity, Hz
    /// (default 100).
    pub velocity_cutoff_hz: f64,
    /// Without a new `set_force` for this long on the injected clock the next packets carry
    /// zero motor commands (counted in [`FalconStats::force_timeouts`](super::FalconStats))
    /// until the next `set_force` (`docs/protocols/haptics.md` §4.6, "Force freshness"), s
    /// (default 0.05; in [0.001, 1]).
    pub command_timeout: f64,
}

impl Default for FalconConfig {
    fn default() -> Self {
        FalconConfig {
            port: DEFAULT_PORT.to_string(),
            firmware: PathBuf::from(DEFAULT_FIRMWARE),
            max_force: 8.0,
            origin: [0.0, 0.0, 0.11],
            yaw_deg: 0.0,
            stale_after: 0.02,
            disconnect_after: 0.1,
            resend_after: 0.005,
            reply_timeout: 0.1,
            handshake_attempts: 100,
            firmware_attempts: 3,
            verify_firmware_echo: true,
            home_on_start: true,
            require_homing: true,
            status_leds: true,
            velocity_cutoff_hz: 100.0,
            command_timeout: 0.05,
        }
    }
}

fn seconds(s: f64) -> Duration {
    Duration::from_nanos((s.max(0.0) * 1e9).round() as u64)
}

impl FalconConfig {
    /// The defaults with another port and firmware path.
    pub fn new(port: impl Into<String>, firmware: impl Into<PathBuf>) -> Self {
        FalconConfig {
            port: port.into(),
            firmware: firmware.into(),
            ..FalconConfig::default()
        }
    }

    /// Checks every value.
    ///
    /// # Errors
    /// The first [`InvalidConfig`], naming the key.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        if self.port.is_empty() {
            return Err(InvalidConfig::new("port", "must name a serial port"));
        }
        if self.firmware.as_os_str().is_empty() {
            return Err(InvalidConfig::new(
                "firmware",
                "must name the firmware file",
            ));
        }
        in_range("max_force", self.max_force, 0.1, 9.0)?;
        tandem_hal::config::each_within(
            "origin",
            &self.origin,
            tandem_hal::config::bounds::HAPTIC_WORKSPACE,
            "m",
            "a haptic device's origin",
        )?;
        in_range("yaw_deg", self.yaw_deg, -360.0, 360.0)?;
        in_range("stale_after", self.stale_after, 0.001, 10.0)?;
        in_range(
            "disconnect_after",
            self.disconnect_after,
            self.stale_after,
            10.0,
        )?;
        in_range("resend_after", self.resend_after, 0.0005, 1.0)?;
        in_range("reply_timeout", self.reply_timeout, 0.001, 10.0)?;
        for (key, attempts) in [
            ("handshake_attempts", u64::from(self.handshake_attempts)),
            ("firmware_attempts", u64::from(self.firmware_attempts)),
        ] {
            tandem_hal::config::count_at_most(
                key,
                attempts,
                tandem_hal::config::bounds::ATTEMPTS,
                "a bring-up step",
            )?;
        }
        if self.handshake_attempts == 0 {
            return Err(InvalidConfig::new(
                "handshake_attempts",
                "must be at least 1",
            ));
        }
        if self.firmware_attempts == 0 {
            return Err(InvalidConfig::new(
                "firmware_attempts",
                "must be at least 1",
            ));
        }
        in_range("velocity_cutoff_hz", self.velocity_cutoff_hz, 0.1, 10_000.0)?;
        in_range("command_timeout", self.command_timeout, 0.001, 1.0)?;
        Ok(())
    }

    /// `T_d^mo`: the device frame in `mo`. `mo` X (toward the operator) is device `z`, `mo` Y
    /// (operator's right) is device `x`, `mo` Z (up) is device `y`; then the yaw about `mo` Z,
    /// and `origin` lands on the `mo` origin.
    pub fn device_in_mo(&self) -> Isometry3<f64> {
        // Columns: the device axes x, y, z expressed in mo.
        let axes = nalgebra::Matrix3::new(0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0);
        let swap = UnitQuaternion::from_matrix(&axes);
        let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.yaw_deg.to_radians());
        let rotation = yaw * swap;
        let origin = Vector3::from(self.origin);
        Isometry3::from_parts(Translation3::from(-(rotation * origin)), rotation)
    }

    pub(crate) fn stale_after(&self) -> Duration {
        seconds(self.stale_after)
    }

    pub(crate) fn disconnect_after(&self) -> Duration {
        seconds(self.disconnect_after)
    }

    pub(crate) fn resend(&self) -> Duration {
        seconds(self.resend_after)
    }

    pub(crate) fn command_timeout(&self) -> Duration {
        seconds(self.command_timeout)
    }

    pub(crate) fn reply(&self) -> Duration {
        seconds(self.reply_timeout)
    }
}
