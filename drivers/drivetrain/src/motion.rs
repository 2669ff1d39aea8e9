//! Base-level motion shared by the field-bus masters of the omni base (CANopen, EtherCAT): the
//! odometry integration (`docs/protocols/cia402.md` §2.5). Their
//! setpoint ramp is [`BaseLimits::ramp`](tandem_hal::BaseLimits::ramp), the one the simulated
//! base and the controller's limiter use too.

use tandem_hal::types::wrap_angle;
use tandem_hal::{Pose2, Twist2};

/// Odometry from travel: `pose` (the base frame `b` in `odom`, m, m, rad) moved by `travel`,
/// the base's displacement in its own frame (m, m, rad) since the previous step, as the
/// pseudo-inverse gives it from the wheels' travel. Rotated into `odom` at the midpoint
/// heading; no time step enters, so a late or irregular sample loses nothing.
pub fn advance_odometry(pose: Pose2, travel: Twist2) -> Pose2 {
    let heading = pose.theta + travel.wz / 2.0;
    let (s, c) = heading.sin_cos();
    Pose2::new(
        pose.x + travel.vx * c - travel.vy * s,
        pose.y + travel.vx * s + travel.vy * c,
        wrap_angle(pose.theta + travel.wz),
    )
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

    #[test]
    fn odometry_turns_on_the_midpoint_heading() {
        // A quarter turn while moving forward pi/2 m, in one step: the travel of 1 m/s and
        // 1 rad/s held for pi/2 s, at the midpoint heading pi/4.
        let dt = core::f64::consts::FRAC_PI_2;
        let p = advance_odometry(Pose2::IDENTITY, Twist2::new(dt, 0.0, dt));
        assert!((p.x - dt * core::f64::consts::FRAC_1_SQRT_2).abs() < 1e-12);
        assert!((p.y - dt * core::f64::consts::FRAC_1_SQRT_2).abs() < 1e-12);
        assert!((p.theta - dt).abs() < 1e-12);
    }
}
