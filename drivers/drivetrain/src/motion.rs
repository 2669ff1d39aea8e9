//! Base-level motion shared by the field-bus masters of the omni base (CANopen, EtherCAT):
//! the commanded twist's ramp and the odometry integration (`docs/protocols/cia402.md` §2.5).

use tandem_hal::types::wrap_angle;
use tandem_hal::{BaseLimits, Pose2, Twist2};

/// Moves `setpoint` toward `target` (base frame, m/s and rad/s) within the acceleration
/// limits over `dt` seconds: the planar part along a straight line at most
/// `max_linear_acceleration * dt` (the direction is kept), the yaw rate at most
/// `max_angular_acceleration * dt`. Reaches `target` exactly once within reach.
pub fn ramp_twist(setpoint: Twist2, target: Twist2, limits: &BaseLimits, dt: f64) -> Twist2 {
    let (dx, dy) = (target.vx - setpoint.vx, target.vy - setpoint.vy);
    let norm = dx.hypot(dy);
    let max = limits.max_linear_acceleration * dt;
    let scale = if norm > max && norm > 0.0 {
        max / norm
    } else {
        1.0
    };
    let max_dw = limits.max_angular_acceleration * dt;
    let dw = (target.wz - setpoint.wz).clamp(-max_dw, max_dw);
    let next = Twist2::new(
        setpoint.vx + dx * scale,
        setpoint.vy + dy * scale,
        setpoint.wz + dw,
    );
    if scale == 1.0 && (target.wz - next.wz).abs() < 1e-12 {
        target
    } else {
        next
    }
}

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

    fn limits() -> BaseLimits {
        BaseLimits {
            max_linear_speed: 1.0,
            max_angular_speed: 1.0,
            max_linear_acceleration: 1.0,
            max_angular_acceleration: 2.0,
        }
    }

    #[test]
    fn ramp_keeps_the_direction_and_the_rate() {
        let next = ramp_twist(Twist2::ZERO, Twist2::new(0.3, 0.4, 0.0), &limits(), 0.1);
        assert!((next.vx - 0.06).abs() < 1e-12 && (next.vy - 0.08).abs() < 1e-12);
        let w = ramp_twist(Twist2::ZERO, Twist2::new(0.0, 0.0, -1.0), &limits(), 0.1);
        assert!((w.wz + 0.2).abs() < 1e-12);
    }

    #[test]
    fn ramp_lands_on_the_target() {
        let target = Twist2::new(0.05, -0.02, 0.1);
        assert_eq!(ramp_twist(Twist2::ZERO, target, &limits(), 0.1), target);
    }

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
