//! The drive train of an omni base on CiA 402 drives, as the field-bus masters configure it:
//! the wheel layout, each drive's counting direction, the increment scaling, the base limits
//! and each drive's quick-stop deceleration (`docs/protocols/cia402.md` §2, §1.6). The CANopen and the
//! EtherCAT configurations share these keys and their checks.

use core::time::Duration;

pub use tandem_hal::BaseLimits;
use tandem_hal::base::MAX_WHEELS;
use tandem_hal::config::{InvalidConfig, positive};
use tandem_hal::wheels::{Wheel, WheelLayout};

use tandem_cia402::Scaling;

/// The drive-train keys of a base configuration, borrowed from it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DriveTrainSpec<'a> {
    /// The configuration key that lists the drives (`nodes`, `drives`), for messages.
    pub drives_key: &'static str,
    /// How many drives (one per wheel).
    pub drives: usize,
    /// Distance of evenly spaced wheels from the centre, m, when `wheels` is empty.
    pub wheel_distance: f64,
    /// Radius of evenly spaced wheels, m, when `wheels` is empty.
    pub wheel_radius: f64,
    /// An explicit layout, one wheel per drive, base frame.
    pub wheels: &'a [Wheel],
    /// Drives that count the other way: none, or one flag per drive.
    pub invert: &'a [bool],
    /// Encoder increments per motor revolution.
    pub encoder_counts_per_rev: f64,
    /// Motor revolutions per wheel revolution.
    pub gear_ratio: f64,
    /// The base's speed and acceleration limits.
    pub limits: BaseLimits,
    /// Deceleration of the wheel rims in a quick stop, m/s^2.
    pub quick_stop_deceleration: f64,
    /// How long the base keeps a twist without a new `set_twist`, s: 0 < t <=
    /// [`MAX_COMMAND_TIMEOUT`]. Past it the base ramps to zero and holds.
    pub command_timeout: f64,
}

/// The `command_timeout` of a rig file that leaves it out: a 1 kHz controller misses a
/// hundred cycles before its base stops on its own.
pub const DEFAULT_COMMAND_TIMEOUT: Duration = Duration::from_millis(100);
/// The longest `command_timeout` accepted, s: beyond it a base at full speed would travel
/// most of a metre on the word of a controller that is gone.
pub const MAX_COMMAND_TIMEOUT: f64 = 1.0;

/// The serde default of `command_timeout` for the bus configurations, s.
pub fn default_command_timeout() -> f64 {
    DEFAULT_COMMAND_TIMEOUT.as_secs_f64()
}

/// The [`DriveTrainSpec`] of a configuration struct that names its drive-train keys the
/// standard way (`wheel_distance`, `wheel_radius`, `wheels`, `invert`,
/// `encoder_counts_per_rev`, `gear_ratio`, `max_linear_speed`, `max_angular_speed`,
/// `max_linear_acceleration`, `max_angular_acceleration`, `quick_stop_deceleration`,
/// `command_timeout`), with
/// `$count` drives listed under the key `$key`. The CANopen and the EtherCAT configurations
/// both do, so that their rig-file tables stay flat and alike.
#[macro_export]
macro_rules! drive_train_spec {
    ($config:expr, $key:expr, $count:expr) => {
        $crate::drivetrain::DriveTrainSpec {
            drives_key: $key,
            drives: $count,
            wheel_distance: $config.wheel_distance,
            wheel_radius: $config.wheel_radius,
            wheels: &$config.wheels,
            invert: &$config.invert,
            encoder_counts_per_rev: $config.encoder_counts_per_rev,
            gear_ratio: $config.gear_ratio,
            limits: $crate::drivetrain::BaseLimits {
                max_linear_speed: $config.max_linear_speed,
                max_angular_speed: $config.max_angular_speed,
                max_linear_acceleration: $config.max_linear_acceleration,
                max_angular_acceleration: $config.max_angular_acceleration,
            },
            quick_stop_deceleration: $config.quick_stop_deceleration,
            command_timeout: $config.command_timeout,
        }
    };
}

/// A checked drive train, in the units the masters work in.
#[derive(Clone, Debug, PartialEq)]
pub struct DriveTrain {
    /// The wheel layout.
    pub layout: WheelLayout,
    /// +1 or -1 per drive: wheel speed = sign x drive speed.
    pub signs: Vec<f64>,
    /// Increments per wheel revolution.
    pub scaling: Scaling,
    /// The base's limits.
    pub limits: BaseLimits,
    /// 0x6085 per drive, increments/s^2 (at least 1).
    pub quick_stop_counts: Vec<u32>,
}

impl DriveTrainSpec<'_> {
    /// The wheel layout: evenly spaced wheels when `wheels` is empty, else `wheels`.
    ///
    /// # Errors
    /// [`InvalidConfig`] at `wheels` (or `wheel_radius`) when the layout is unusable, or
    /// `wheels` when it has not one wheel per drive.
    pub fn layout(&self) -> Result<WheelLayout, InvalidConfig> {
        if self.wheels.is_empty() {
            return WheelLayout::symmetric(self.drives, self.wheel_distance, self.wheel_radius)
                .map_err(|e| InvalidConfig::new("wheel_radius", e));
        }
        if self.wheels.len() != self.drives {
            return Err(InvalidConfig::new(
                "wheels",
                format!(
                    "{} wheels for {} drives in `{}`: give one wheel per drive",
                    self.wheels.len(),
                    self.drives,
                    self.drives_key
                ),
            ));
        }
        WheelLayout::new(self.wheels).map_err(|e| InvalidConfig::new("wheels", e))
    }

    /// The checked `command_timeout`.
    ///
    /// # Errors
    /// [`InvalidConfig`] at `command_timeout` unless 0 < t <= [`MAX_COMMAND_TIMEOUT`] s.
    pub fn command_timeout(&self) -> Result<Duration, InvalidConfig> {
        positive("command_timeout", self.command_timeout)?;
        if self.command_timeout > MAX_COMMAND_TIMEOUT {
            return Err(InvalidConfig::new(
                "command_timeout",
                format!(
                    "must be at most {MAX_COMMAND_TIMEOUT} s, got {}",
                    self.command_timeout
                ),
            ));
        }
        Duration::try_from_secs_f64(self.command_timeout)
            .map_err(|e| InvalidConfig::new("command_timeout", format!("not a duration: {e}")))
    }

    /// Every number of the drive train against the physics of a mobile base
    /// ([`tandem_hal::config::bounds`]): the wheel geometry (or each explicit wheel), the
    /// encoder, the gear, the limits.
    ///
    /// # Errors
    /// The first [`InvalidConfig`], naming its key.
    pub fn check_bounds(&self) -> Result<(), InvalidConfig> {
        use tandem_hal::config::{bounds as b, positive_at_most as pos};
        tandem_hal::config::wheel_geometry(self.wheel_distance, self.wheel_radius, self.wheels)?;
        pos(
            "encoder_counts_per_rev",
            self.encoder_counts_per_rev,
            b::ENCODER_COUNTS,
            "counts/rev",
            "an encoder",
        )?;
        pos(
            "gear_ratio",
            self.gear_ratio,
            b::GEAR_RATIO,
            "",
            "a gearbox",
        )?;
        tandem_hal::config::base_limits(&self.limits, self.quick_stop_deceleration)
    }

    /// Checks every key and builds the drive train.
    ///
    /// # Errors
    /// The first [`InvalidConfig`], naming its key.
    pub fn build(&self) -> Result<DriveTrain, InvalidConfig> {
        if self.drives < 3 || self.drives > MAX_WHEELS {
            return Err(InvalidConfig::new(
                self.drives_key,
                format!(
                    "a holonomic base needs 3..={MAX_WHEELS} drives, got {}",
                    self.drives
                ),
            ));
        }
        self.check_bounds()?;
        let layout = self.layout()?;
        if !self.invert.is_empty() && self.invert.len() != self.drives {
            return Err(InvalidConfig::new(
                "invert",
                format!(
                    "{} flags for {} drives: give none or one per drive",
                    self.invert.len(),
                    self.drives
                ),
            ));
        }
        let signs = (0..self.drives)
            .map(|i| {
                if self.invert.get(i).copied().unwrap_or(false) {
                    -1.0
                } else {
                    1.0
                }
            })
            .collect();
        let scaling = Scaling::from_gear(self.encoder_counts_per_rev, self.gear_ratio);
        let l = self.limits;
        self.command_timeout()?;
        let quick_stop_counts = layout
            .wheels()
            .iter()
            .map(|w| {
                // Rim deceleration to wheel rad/s^2, then increments/s^2, at least 1.
                let counts = (self.quick_stop_deceleration / w.radius)
                    * scaling.counts_per_wheel_rev
                    / core::f64::consts::TAU;
                counts.round().clamp(1.0, f64::from(u32::MAX)) as u32
            })
            .collect();
        Ok(DriveTrain {
            layout,
            signs,
            scaling,
            limits: l,
            quick_stop_counts,
        })
    }
}

#[cfg(test)]
mod tests {
    #![allow(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic,
        clippy::indexing_slicing
    )]
    use super::*;

    fn spec(invert: &[bool]) -> DriveTrainSpec<'_> {
        DriveTrainSpec {
            drives_key: "drives",
            drives: 3,
            wheel_distance: 0.35,
            wheel_radius: 0.1,
            wheels: &[],
            invert,
            encoder_counts_per_rev: 4096.0,
            gear_ratio: 20.0,
            limits: BaseLimits {
                max_linear_speed: 1.0,
                max_angular_speed: 1.0,
                max_linear_acceleration: 1.0,
                max_angular_acceleration: 2.0,
            },
            quick_stop_deceleration: 2.0,
            command_timeout: 0.1,
        }
    }

    #[test]
    fn quick_stop_is_the_rim_deceleration_in_increments() {
        let t = spec(&[]).build().unwrap();
        // 2 m/s^2 / 0.1 m = 20 rad/s^2; x 81920 / 2 pi.
        assert_eq!(t.quick_stop_counts, vec![260_759; 3]);
        assert_eq!(t.signs, vec![1.0; 3]);
    }

    #[test]
    fn every_bad_key_is_named() {
        let bad = spec(&[true]).build().unwrap_err();
        assert!(bad.to_string().contains("invert"), "{bad}");
        let mut few = spec(&[]);
        few.drives = 2;
        assert!(few.build().unwrap_err().to_string().contains("drives"));
        let mut gear = spec(&[]);
        gear.gear_ratio = 0.0;
        assert!(gear.build().unwrap_err().to_string().contains("gear_ratio"));
        let wheels = [Wheel::default()];
        let mut one = spec(&[]);
        one.wheels = &wheels;
        assert!(one.build().unwrap_err().to_string().contains("wheels"));
        for bad in [0.0, -0.1, 1.5, f64::NAN] {
            let mut timeout = spec(&[]);
            timeout.command_timeout = bad;
            let err = timeout.build().unwrap_err();
            assert!(err.to_string().contains("command_timeout"), "{bad}: {err}");
        }
        let mut longest = spec(&[]);
        longest.command_timeout = MAX_COMMAND_TIMEOUT;
        assert_eq!(longest.command_timeout().unwrap(), Duration::from_secs(1));
    }
}
