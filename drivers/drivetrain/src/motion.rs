//! Base-level motion shared by the field-bus masters of the omni base (CANopen, EtherCAT): the
//! odometry integration (`docs/protocols/cia402.md` §2.5). Their
//! setpoint ramp is [`BaseLimits::ramp`](tandem_hal::BaseLimits::ramp), the one the simulated
//! base and the controller's limiter use too.

use tandem_hal::types::wrap_angle;
use tandem_hal::{Pose2, Twist2};

/// Odometry: `pose` (the base frame `b` in `odom`, m, m, rad) moved by the measured twist
/// (base frame) held for `dt` seconds, rotated into `odom` at the midpoint heading.
pub fn integrate_odometry(pose: Pose2, twist: Twist2, dt: f64) -> Pose2 {
    let heading = pose.theta + twist.wz * dt / 2.0;
    let (s, c) = heading.sin_cos();
    Pose2::new(
        pose.x + (twist.vx * c - twist.vy * s) * dt,
        pose.y + (twist.vx * s + twist.vy * c) * dt,
        wrap_angle(pose.theta + twist.wz * dt),
    )
}

/// Odometry from travel: `pose` (the base frame `b` in `odom`, m, m, rad) moved by `travel`,
/// the base's displacement in its own frame (m, m, rad) since the previous step, as the
/// pseudo-inverse gives it from the wheels' travel. Rotated into `odom` at the midpoint
/// heading; no time step enters, so a late or irregular sample loses nothing.
pub fn advance_odometry(pose: Pose2, travel: Twist2) -> Pose2 {
    // The travel is the twist held for one unit of time.
    integrate_odometry(pose, travel, 1.0)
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
        // A quarter turn at 1 rad/s while moving forward at 1 m/s for pi/2 s, in one step:
        // the chord of the arc of radius 1 has length 2 sin(pi/4), at heading pi/4.
        let dt = core::f64::consts::FRAC_PI_2;
        let p = integrate_odometry(Pose2::IDENTITY, Twist2::new(1.0, 0.0, 1.0), dt);
        assert!((p.x - dt * core::f64::consts::FRAC_1_SQRT_2).abs() < 1e-12);
        assert!((p.y - dt * core::f64::consts::FRAC_1_SQRT_2).abs() < 1e-12);
        assert!((p.theta - dt).abs() < 1e-12);
    }
}
