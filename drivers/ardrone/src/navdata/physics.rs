//! What a drone can physically report: the bounds on the demo values the driver reads
//! (`docs/protocols/ardrone.md` §3.5, the bounds table). A packet can carry a valid checksum
//! around a NaN or an altitude of a kilometre (a firmware fault, a corrupted buffer, or
//! anyone on the drone's network); such a packet is malformed, not a state.

use super::{Demo, Navdata, NavdataError};

/// Largest altitude accepted, mm (|altitude|): the firmware's `control:altitude_max` ceiling,
/// 100 m.
pub const MAX_ALTITUDE_MM: f64 = 100_000.0;
/// Largest horizontal velocity accepted per body axis, mm/s (|vx|, |vy|): three times the
/// AR.Drone 2.0's top speed of about 5 m/s.
pub const MAX_HORIZONTAL_SPEED_MM_S: f64 = 15_000.0;
/// Largest vertical velocity accepted, mm/s (|vz|): five times `control:control_vz_max`'s
/// ceiling of 2 m/s.
pub const MAX_VERTICAL_SPEED_MM_S: f64 = 10_000.0;
/// Largest attitude angle accepted, millidegrees (|theta|, |phi|, |psi|): one turn (psi wraps
/// at about ±180000).
pub const MAX_ANGLE_MDEG: f64 = 360_000.0;

/// Checks the demo option's attitude, altitude and velocity (the values the driver turns into
/// its state) against the bounds above; a packet without the demo option passes.
///
/// # Errors
/// [`NavdataError::Implausible`] naming the first value that is not finite or beyond its bound.
pub fn check_physics(navdata: &Navdata) -> Result<(), NavdataError> {
    let Some(demo) = navdata.demo.as_ref() else {
        return Ok(());
    };
    check_demo(demo)
}

fn check_demo(demo: &Demo) -> Result<(), NavdataError> {
    let values: [(&'static str, f64, f64, &'static str); 7] = [
        ("theta", f64::from(demo.theta_mdeg), MAX_ANGLE_MDEG, "mdeg"),
        ("phi", f64::from(demo.phi_mdeg), MAX_ANGLE_MDEG, "mdeg"),
        ("psi", f64::from(demo.psi_mdeg), MAX_ANGLE_MDEG, "mdeg"),
        (
            "altitude",
            f64::from(demo.altitude_mm),
            MAX_ALTITUDE_MM,
            "mm",
        ),
        (
            "vx",
            f64::from(demo.vx_mm_s),
            MAX_HORIZONTAL_SPEED_MM_S,
            "mm/s",
        ),
        (
            "vy",
            f64::from(demo.vy_mm_s),
            MAX_HORIZONTAL_SPEED_MM_S,
            "mm/s",
        ),
        (
            "vz",
            f64::from(demo.vz_mm_s),
            MAX_VERTICAL_SPEED_MM_S,
            "mm/s",
        ),
    ];
    for (field, value, limit, unit) in values {
        if !value.is_finite() || value.abs() > limit {
            return Err(NavdataError::Implausible {
                field,
                value,
                limit,
                unit,
            });
        }
    }
    Ok(())
}
