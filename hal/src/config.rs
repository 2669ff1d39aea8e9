//! Validation shared by the configurations of every crate.
//!
//! Every configuration struct deserialises with unknown keys rejected and then validates its
//! values; a bad value is reported as an [`InvalidConfig`] naming the key (relative to the
//! struct; the caller prefixes its own section, so the user sees `base.sim.max_linear_speed`).

use core::fmt;

/// A configuration value that cannot be used.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("`{key}`: {reason}")]
pub struct InvalidConfig {
    /// The dotted key path, for example `max_linear_speed` or `base.sim.max_linear_speed`.
    pub key: String,
    /// What is wrong with its value.
    pub reason: String,
}

impl InvalidConfig {
    /// An invalid value at `key`.
    pub fn new(key: impl Into<String>, reason: impl fmt::Display) -> Self {
        InvalidConfig {
            key: key.into(),
            reason: reason.to_string(),
        }
    }

    /// The same error with `prefix.` put in front of the key.
    #[must_use]
    pub fn within(mut self, prefix: &str) -> Self {
        if !prefix.is_empty() {
            self.key = if self.key.is_empty() {
                prefix.to_string()
            } else {
                format!("{prefix}.{}", self.key)
            };
        }
        self
    }
}

/// `value` must be finite and > 0.
pub fn positive(key: &str, value: f64) -> Result<(), InvalidConfig> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(InvalidConfig::new(
            key,
            format!("must be a positive number, got {value}"),
        ))
    }
}

/// `value` must be finite and >= 0.
pub fn non_negative(key: &str, value: f64) -> Result<(), InvalidConfig> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(InvalidConfig::new(
            key,
            format!("must be zero or positive, got {value}"),
        ))
    }
}

/// `value` must be finite and in `[min, max]`.
pub fn in_range(key: &str, value: f64, min: f64, max: f64) -> Result<(), InvalidConfig> {
    if value.is_finite() && (min..=max).contains(&value) {
        Ok(())
    } else {
        Err(InvalidConfig::new(
            key,
            format!("must lie in [{min}, {max}], got {value}"),
        ))
    }
}

/// Every value must be finite.
pub fn finite(key: &str, values: &[f64]) -> Result<(), InvalidConfig> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(InvalidConfig::new(
            key,
            format!("must be finite numbers, got {values:?}"),
        ))
    }
}

/// Physical upper bounds shared by the configurations of every crate. Each is generous: it
/// refuses a value no real device of the kind reaches (a typo, a unit slip, `1e30`), never a
/// real robot's setting. A crate with bounds of its own keeps them beside its configuration.
pub mod bounds {
    /// m/s: a wheeled indoor mobile base; the fastest omni bases drive about 3 m/s.
    pub const BASE_SPEED: f64 = 5.0;
    /// rad/s: a base's yaw rate; over 1.5 turns per second.
    pub const BASE_ANGULAR_SPEED: f64 = 10.0;
    /// m/s^2: a base's acceleration or deceleration; 2 g on the wheels' grip.
    pub const BASE_ACCELERATION: f64 = 20.0;
    /// rad/s^2: a base's yaw acceleration.
    pub const BASE_ANGULAR_ACCELERATION: f64 = 50.0;
    /// m: a wheel's distance from the base's centre (a 10 m wide base is not a mobile base).
    pub const WHEEL_DISTANCE: f64 = 5.0;
    /// m: a wheel's radius.
    pub const WHEEL_RADIUS: f64 = 1.0;
    /// Motor revolutions per wheel revolution: gearboxes stop well below this.
    pub const GEAR_RATIO: f64 = 10_000.0;
    /// Encoder increments per motor revolution: 24-bit absolute encoders give 1.7e7.
    pub const ENCODER_COUNTS: f64 = 1e9;
    /// m: a position in the world, or a frame's offset in a scene (an arena is tens of metres).
    pub const PLACEMENT: f64 = 1000.0;
    /// m: a mounting offset on one robot (a tool, a camera, the arm on the base).
    pub const MOUNT_OFFSET: f64 = 10.0;
    /// rad: an angle given as a rotation or a heading (two full turns either way).
    pub const ANGLE: f64 = 4.0 * core::f64::consts::PI;
    /// N: a haptic device's force (desktop devices render 3 to 40 N).
    pub const HAPTIC_FORCE: f64 = 100.0;
    /// m: a haptic device's workspace half extent (desk-sized devices reach tens of centimetres).
    pub const HAPTIC_WORKSPACE: f64 = 2.0;
    /// Hz: a device or control rate; nothing here runs faster than 100 kHz.
    pub const RATE_HZ: f64 = 100_000.0;
    /// s: a timeout, a period or a delay of a link or a bring-up step (an hour).
    pub const TIMEOUT: f64 = 3600.0;
    /// s: a time constant of a modelled response.
    pub const TIME_CONSTANT: f64 = 60.0;
    /// m/s: a drone's speed (an AR.Drone flies about 5 m/s; racing drones 50).
    pub const DRONE_SPEED: f64 = 50.0;
    /// rad/s: a drone's yaw rate.
    pub const DRONE_YAW_RATE: f64 = 20.0;
    /// m: a drone's altitude indoors or over a work site.
    pub const ALTITUDE: f64 = 500.0;
    /// Attempts or retries of a protocol step.
    pub const ATTEMPTS: u64 = 1_000_000;
    /// 1/s: a proportional gain on a position or an orientation error (a 0.1 ms time constant).
    pub const GAIN: f64 = 10_000.0;
    /// N/m: a virtual spring's stiffness (a stiff haptic wall is a few kN/m).
    pub const STIFFNESS: f64 = 100_000.0;
    /// N s/m: a virtual damper.
    pub const DAMPING: f64 = 10_000.0;
    /// N m/rad: an arm joint's impedance stiffness (a torque-controlled joint renders a few
    /// thousand; a rigid joint is position control, not a stiffness).
    pub const JOINT_STIFFNESS: f64 = 100_000.0;
    /// N m/rad: a Cartesian rotational stiffness.
    pub const ROTATIONAL_STIFFNESS: f64 = 10_000.0;
    /// A dimensionless scale factor or ratio.
    pub const SCALE: f64 = 1_000_000.0;
    /// Charge per s (full battery = 1): a battery drained in a second.
    pub const DRAIN: f64 = 1.0;
    /// m, rad: the standard deviation of simulated noise or drift.
    pub const NOISE: f64 = 10.0;
}

/// A number as a person reads it: plain in the usual range, in exponent form when huge or tiny
/// (`1e30`, not thirty-one digits).
pub fn number(value: f64) -> String {
    let magnitude = value.abs();
    if value.is_finite() && magnitude != 0.0 && !(1e-4..1e7).contains(&magnitude) {
        format!("{value:e}")
    } else {
        format!("{value}")
    }
}

/// `value` followed by its unit (`2 m/s`; the bare number when `unit` is empty).
fn with_unit(value: f64, unit: &str) -> String {
    if unit.is_empty() {
        number(value)
    } else {
        format!("{} {unit}", number(value))
    }
}

/// `value` must be finite and at most `max` (in `unit`, which the message repeats); `what`
/// says whose limit it is (`an omni base`): `1e30 m/s is above the 5 m/s limit for an omni
/// base`.
pub fn at_most(
    key: &str,
    value: f64,
    max: f64,
    unit: &str,
    what: &str,
) -> Result<(), InvalidConfig> {
    if !value.is_finite() {
        Err(InvalidConfig::new(
            key,
            format!("must be a finite number, got {value}"),
        ))
    } else if value > max {
        Err(InvalidConfig::new(
            key,
            format!(
                "{} is above the {} limit for {what}",
                with_unit(value, unit),
                with_unit(max, unit)
            ),
        ))
    } else {
        Ok(())
    }
}

/// `value` must be finite, > 0 and at most `max` ([`positive`], then [`at_most`]).
pub fn positive_at_most(
    key: &str,
    value: f64,
    max: f64,
    unit: &str,
    what: &str,
) -> Result<(), InvalidConfig> {
    positive(key, value)?;
    at_most(key, value, max, unit, what)
}

/// An omni base's wheel geometry: evenly spaced wheels at `wheel_distance` with `wheel_radius`
/// (m, each > 0 and within the [`bounds`]) when `wheels` is empty, else each explicit wheel
/// ([`wheels`]).
///
/// # Errors
/// The first [`InvalidConfig`], naming its key.
pub fn wheel_geometry(
    wheel_distance: f64,
    wheel_radius: f64,
    explicit: &[crate::wheels::Wheel],
) -> Result<(), InvalidConfig> {
    const BASE: &str = "an omni base";
    if explicit.is_empty() {
        positive_at_most(
            "wheel_distance",
            wheel_distance,
            bounds::WHEEL_DISTANCE,
            "m",
            BASE,
        )?;
        positive_at_most(
            "wheel_radius",
            wheel_radius,
            bounds::WHEEL_RADIUS,
            "m",
            BASE,
        )
    } else {
        wheels("wheels", explicit)
    }
}

/// The speed and acceleration limits of an omni base, and its quick-stop deceleration (m/s^2),
/// each finite, > 0 and within the [`bounds`] of a mobile base; the keys are the rig file's
/// (`max_linear_speed`, `max_angular_speed`, `max_linear_acceleration`,
/// `max_angular_acceleration`, `quick_stop_deceleration`), shared by every base section.
///
/// # Errors
/// The first [`InvalidConfig`], naming its key.
pub fn base_limits(
    limits: &crate::BaseLimits,
    quick_stop_deceleration: f64,
) -> Result<(), InvalidConfig> {
    const BASE: &str = "an omni base";
    positive_at_most(
        "max_linear_speed",
        limits.max_linear_speed,
        bounds::BASE_SPEED,
        "m/s",
        BASE,
    )?;
    positive_at_most(
        "max_angular_speed",
        limits.max_angular_speed,
        bounds::BASE_ANGULAR_SPEED,
        "rad/s",
        BASE,
    )?;
    positive_at_most(
        "max_linear_acceleration",
        limits.max_linear_acceleration,
        bounds::BASE_ACCELERATION,
        "m/s^2",
        BASE,
    )?;
    positive_at_most(
        "max_angular_acceleration",
        limits.max_angular_acceleration,
        bounds::BASE_ANGULAR_ACCELERATION,
        "rad/s^2",
        BASE,
    )?;
    positive_at_most(
        "quick_stop_deceleration",
        quick_stop_deceleration,
        bounds::BASE_ACCELERATION,
        "m/s^2",
        BASE,
    )
}

/// A camera drone's velocity limits, each finite, > 0 and within the [`bounds`] of a drone;
/// the keys (`max_horizontal_speed`, `max_vertical_speed`, `max_yaw_rate`) are the rig file's,
/// shared by the tracking and the simulated drone.
///
/// # Errors
/// The first [`InvalidConfig`], naming its key.
pub fn camera_limits(limits: &crate::CameraLimits) -> Result<(), InvalidConfig> {
    const DRONE: &str = "a camera drone";
    positive_at_most(
        "max_horizontal_speed",
        limits.max_horizontal_speed,
        bounds::DRONE_SPEED,
        "m/s",
        DRONE,
    )?;
    positive_at_most(
        "max_vertical_speed",
        limits.max_vertical_speed,
        bounds::DRONE_SPEED,
        "m/s",
        DRONE,
    )?;
    positive_at_most(
        "max_yaw_rate",
        limits.max_yaw_rate,
        bounds::DRONE_YAW_RATE,
        "rad/s",
        DRONE,
    )
}

/// `value` must be finite, >= 0 and at most `max` ([`non_negative`], then [`at_most`]).
pub fn non_negative_at_most(
    key: &str,
    value: f64,
    max: f64,
    unit: &str,
    what: &str,
) -> Result<(), InvalidConfig> {
    non_negative(key, value)?;
    at_most(key, value, max, unit, what)
}

/// `value` must be finite and in `[min, max]` (in `unit`); a signed range, for coordinates and
/// angles.
pub fn between(
    key: &str,
    value: f64,
    min: f64,
    max: f64,
    unit: &str,
    what: &str,
) -> Result<(), InvalidConfig> {
    if value.is_finite() && (min..=max).contains(&value) {
        Ok(())
    } else {
        Err(InvalidConfig::new(
            key,
            format!(
                "{} is outside [{}, {}] {unit} for {what}",
                with_unit(value, unit),
                number(min),
                number(max)
            ),
        ))
    }
}

/// Every value must be finite with a magnitude of at most `max` (in `unit`): the signed
/// range `[-max, max]` for each component of a vector or a pose.
pub fn each_within(
    key: &str,
    values: &[f64],
    max: f64,
    unit: &str,
    what: &str,
) -> Result<(), InvalidConfig> {
    for (i, &value) in values.iter().enumerate() {
        between(key, value, -max, max, unit, what).map_err(|e| InvalidConfig {
            reason: format!("element {i}: {}", e.reason),
            ..e
        })?;
    }
    Ok(())
}

/// Every value must be finite, > 0 and at most `max` (in `unit`).
pub fn each_positive_at_most(
    key: &str,
    values: &[f64],
    max: f64,
    unit: &str,
    what: &str,
) -> Result<(), InvalidConfig> {
    for (i, &value) in values.iter().enumerate() {
        positive_at_most(key, value, max, unit, what).map_err(|e| InvalidConfig {
            reason: format!("element {i}: {}", e.reason),
            ..e
        })?;
    }
    Ok(())
}

/// Every value must be finite, >= 0 and at most `max` (in `unit`).
pub fn each_non_negative_at_most(
    key: &str,
    values: &[f64],
    max: f64,
    unit: &str,
    what: &str,
) -> Result<(), InvalidConfig> {
    for (i, &value) in values.iter().enumerate() {
        non_negative_at_most(key, value, max, unit, what).map_err(|e| InvalidConfig {
            reason: format!("element {i}: {}", e.reason),
            ..e
        })?;
    }
    Ok(())
}

/// A count or an integer setting must be at most `max`.
pub fn count_at_most(key: &str, value: u64, max: u64, what: &str) -> Result<(), InvalidConfig> {
    if value > max {
        Err(InvalidConfig::new(
            key,
            format!("{value} is above the {max} limit for {what}"),
        ))
    } else {
        Ok(())
    }
}

/// A list must have exactly `expected` elements (a wrong length is refused, never truncated or
/// padded).
pub fn length(key: &str, got: usize, expected: usize) -> Result<(), InvalidConfig> {
    if got == expected {
        Ok(())
    } else {
        Err(InvalidConfig::new(
            key,
            format!("must have {expected} elements, got {got}"),
        ))
    }
}

/// A port a peer sends to or that names a remote must not be 0 (0 only means "any port" for a
/// local socket being bound).
pub fn port_nonzero(key: &str, port: u16) -> Result<(), InvalidConfig> {
    if port == 0 {
        Err(InvalidConfig::new(
            key,
            "must be a port number from 1 to 65535: the peer has to know it, and 0 means any",
        ))
    } else {
        Ok(())
    }
}

/// Every explicitly given wheel sits within [`bounds::WHEEL_DISTANCE`] of the centre, has a
/// radius in `(0, `[`bounds::WHEEL_RADIUS`]`]` and a finite drive direction; the error's key is
/// `key[i]`.
pub fn wheels(key: &str, wheels: &[crate::wheels::Wheel]) -> Result<(), InvalidConfig> {
    const BASE: &str = "an omni base";
    for (i, wheel) in wheels.iter().enumerate() {
        let at = format!("{key}[{i}]");
        each_within(&at, &wheel.position, bounds::WHEEL_DISTANCE, "m", BASE)
            .map_err(|e| InvalidConfig::new(format!("{at}.position"), e.reason))?;
        finite(&format!("{at}.drive_direction"), &wheel.drive_direction)?;
        positive_at_most(
            &format!("{at}.radius"),
            wheel.radius,
            bounds::WHEEL_RADIUS,
            "m",
            BASE,
        )?;
    }
    Ok(())
}

/// Deserialises a fixed-length array and refuses any other length, naming both: serde's own
/// array impl reads the first `N` elements of a longer TOML array and drops the rest. Use with
/// `#[serde(deserialize_with = "tandem_hal::config::exact_array")]`.
///
/// # Errors
/// The deserialiser's error, or an invalid length (`invalid length 4, expected an array of
/// length 3`).
pub fn exact_array<'de, D, T, const N: usize>(deserializer: D) -> Result<[T; N], D::Error>
where
    D: serde::Deserializer<'de>,
    T: serde::Deserialize<'de>,
{
    use serde::de::Error as _;
    let items = <Vec<T> as serde::Deserialize>::deserialize(deserializer)?;
    let got = items.len();
    items
        .try_into()
        .map_err(|_| D::Error::invalid_length(got, &format!("an array of length {N}").as_str()))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn bounds_say_value_limit_and_unit() {
        let e = positive_at_most("max_linear_speed", 1e30, 5.0, "m/s", "an omni base").unwrap_err();
        assert_eq!(
            e.to_string(),
            "`max_linear_speed`: 1e30 m/s is above the 5 m/s limit for an omni base"
        );
        let e = positive_at_most("x", -1.0, 5.0, "m", "a wheel").unwrap_err();
        assert_eq!(e.to_string(), "`x`: must be a positive number, got -1");
        let e = non_negative_at_most("x", f64::NAN, 5.0, "s", "a delay").unwrap_err();
        assert_eq!(e.to_string(), "`x`: must be zero or positive, got NaN");
        let e = at_most("x", f64::INFINITY, 5.0, "s", "a delay").unwrap_err();
        assert_eq!(e.to_string(), "`x`: must be a finite number, got inf");
        assert!(non_negative_at_most("x", 0.0, 5.0, "s", "a delay").is_ok());
        assert!(positive_at_most("x", 5.0, 5.0, "s", "a delay").is_ok());
        let e = each_within("pose", &[0.0, -1e30], 1e3, "m", "a pose").unwrap_err();
        assert_eq!(
            e.to_string(),
            "`pose`: element 1: -1e30 m is outside [-1000, 1000] m for a pose"
        );
        let e = at_most("gain", 2e7, 1e6, "", "a ratio").unwrap_err();
        assert_eq!(
            e.to_string(),
            "`gain`: 2e7 is above the 1000000 limit for a ratio"
        );
    }

    #[test]
    fn lengths_counts_and_ports() {
        assert_eq!(
            length("rest_posture", 8, 7).unwrap_err().to_string(),
            "`rest_posture`: must have 7 elements, got 8"
        );
        assert!(length("x", 3, 3).is_ok());
        assert!(count_at_most("n", 10, 10, "a thing").is_ok());
        assert!(count_at_most("n", 11, 10, "a thing").is_err());
        assert!(port_nonzero("p", 0).is_err());
        assert!(port_nonzero("p", 1).is_ok());
    }

    #[test]
    fn explicit_wheels_are_bounded() {
        let wheel = crate::wheels::Wheel {
            position: [0.3, 0.0],
            drive_direction: [0.0, 1.0],
            radius: 0.1,
        };
        assert!(wheels("wheels", &[wheel, wheel]).is_ok());
        let far = crate::wheels::Wheel {
            position: [1e30, 0.0],
            ..wheel
        };
        assert_eq!(
            wheels("wheels", &[wheel, far]).unwrap_err().key,
            "wheels[1].position"
        );
        let flat = crate::wheels::Wheel {
            radius: -0.1,
            ..wheel
        };
        assert_eq!(
            wheels("wheels", &[flat]).unwrap_err().key,
            "wheels[0].radius"
        );
    }

    #[derive(Debug, serde::Deserialize)]
    struct Three {
        #[serde(deserialize_with = "exact_array")]
        v: [f64; 3],
    }

    #[test]
    fn exact_arrays_refuse_extra_and_missing_elements() {
        let ok: Three = serde::Deserialize::deserialize(serde::de::value::MapDeserializer::<
            _,
            serde::de::value::Error,
        >::new(
            [(
                "v",
                serde::de::value::SeqDeserializer::new([1.0, 2.0, 3.0].into_iter()),
            )]
            .into_iter(),
        ))
        .unwrap();
        assert_eq!(ok.v, [1.0, 2.0, 3.0]);
        for n in [2, 4] {
            let items = vec![1.0; n];
            let e =
                <Three as serde::Deserialize>::deserialize(serde::de::value::MapDeserializer::<
                    _,
                    serde::de::value::Error,
                >::new(
                    [(
                        "v",
                        serde::de::value::SeqDeserializer::new(items.into_iter()),
                    )]
                    .into_iter(),
                ))
                .unwrap_err();
            assert!(
                e.to_string().contains(&format!(
                    "invalid length {n}, expected an array of length 3"
                )),
                "{e}"
            );
        }
    }
}
