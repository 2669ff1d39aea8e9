//! The output limiters of the supervisor (`docs/controller.md` §6, output limits): the last
//! bounds on the commands leaving the controller, applied every cycle after the CLIK with the
//! caps of [`OutputLimits`](crate::supervisor::OutputLimits) merged with the device's own.
//!
//! Pure and allocation-free; a non-finite command never passes.

use tandem_hal::{BaseLimits, JointLimits, Twist2};

/// Limits a base twist command (base frame `b`, m/s and rad/s) to the speed caps of `limits`
/// and to its acceleration caps relative to the previous command over `dt` s: the planar speed
/// scaled as a vector (direction kept, see [`BaseLimits::clamp`]), the change toward it bounded
/// as in [`BaseLimits::ramp`] (planar acceleration in m/s^2 as a vector, yaw acceleration in
/// rad/s^2 on its own). A non-finite command is a stop: zero at once, as the hold path sends,
/// and the base brakes on its own ramp.
pub fn limit_base_twist(command: Twist2, previous: Twist2, limits: &BaseLimits, dt: f64) -> Twist2 {
    if !command.is_finite() {
        return Twist2::ZERO;
    }
    let ramped = limits.ramp(previous, limits.clamp(command), dt);
    // The previous command may itself have been faster than the current caps (caps lowered):
    // never return more than the caps.
    limits.clamp(ramped)
}

/// Limits an arm position command: each joint inside its position bounds and moved from the
/// previous command by at most its velocity limit times `dt` (s). A non-finite joint keeps the
/// previous value.
pub fn limit_arm_step<const N: usize>(
    command: &[f64; N],
    previous: &[f64; N],
    limits: &JointLimits<N>,
    dt: f64,
) -> [f64; N] {
    let mut out = *previous;
    for (i, (o, (c, p))) in out.iter_mut().zip(command.iter().zip(previous)).enumerate() {
        if !c.is_finite() {
            continue;
        }
        let (lo, hi) = limits.bounds(i);
        let step = limits.max_velocity.get(i).copied().unwrap_or(0.0) * dt;
        let target = c.clamp(p - step, p + step);
        *o = if lo <= hi {
            target.clamp(lo, hi)
        } else {
            target
        };
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base_limiter_keeps_speed_and_acceleration() {
        let limits = BaseLimits {
            max_linear_speed: 1.0,
            max_angular_speed: 1.0,
            max_linear_acceleration: 2.0,
            max_angular_acceleration: 4.0,
        };
        let out = limit_base_twist(Twist2::new(10.0, 0.0, 10.0), Twist2::ZERO, &limits, 0.01);
        assert!((out.vx - 0.02).abs() < 1e-12);
        assert!((out.wz - 0.04).abs() < 1e-12);
        let mut v = Twist2::ZERO;
        for _ in 0..1000 {
            v = limit_base_twist(Twist2::new(3.0, 4.0, -9.0), v, &limits, 0.01);
        }
        assert!((v.linear_speed() - 1.0).abs() < 1e-9);
        assert!((v.vx / v.vy - 0.75).abs() < 1e-9);
        assert!((v.wz + 1.0).abs() < 1e-12);
        let nan = limit_base_twist(Twist2::new(f64::NAN, 0.0, 0.0), v, &limits, 0.01);
        assert_eq!(nan, Twist2::ZERO);
    }

    #[test]
    fn arm_limiter_bounds_steps_and_positions() {
        let limits = tandem_hal::LWR4_LIMITS;
        let previous = [0.0; 7];
        let mut command = [1.0; 7];
        command[6] = f64::NAN;
        let out = limit_arm_step(&command, &previous, &limits, 0.001);
        for (i, q) in out.iter().enumerate().take(6) {
            assert!((q - limits.max_velocity[i] * 0.001).abs() < 1e-12);
        }
        assert_eq!(out[6], 0.0);
        let beyond = [10.0; 7];
        let out = limit_arm_step(&beyond, &limits.max_position, &limits, 0.001);
        assert_eq!(out, limits.max_position);
    }
}
