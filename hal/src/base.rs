//! The holonomic mobile base.
//!
//! Frames: commands and measured twists are in the base frame `b` (X forward, Y left, Z up);
//! the odometry pose is `b` in the `odom` frame, which is where the base was when odometry
//! started.
//!
//! # Drive states
//! A base starts disabled. [`enable`](OmniBase::enable) brings its drives to operation (for
//! CiA 402 drives: fault reset, then the controlword sequence to "Operation enabled"), which
//! may take several cycles; [`BaseState::drive`] says when it is done. While the base is not
//! enabled, or a quick stop or fault is active, a non-zero twist is refused with
//! [`ErrorKind::Rejected`](crate::ErrorKind::Rejected); a zero twist is always accepted, so a
//! stop command never fails for being redundant. [`quick_stop`](OmniBase::quick_stop) brakes
//! at the drives' quick-stop deceleration and latches until the next `enable`.
//!
//! # For implementors
//! A twist beyond [`BaseLimits`] is refused with `LimitExceeded` and the previous command stays.
//! Accelerations are limited by the device: the measured twist never changes faster than
//! [`BaseLimits`] allow. Run `contract::omni_base` (feature `contract`).
//!
//! # For users
//! ```
//! use tandem_hal::{OmniBase, Twist2};
//!
//! fn creep_forward<B: OmniBase>(base: &mut B) -> Result<(), B::Error> {
//!     if base.state()?.drive.enabled {
//!         base.set_twist_clamped(Twist2::new(0.05, 0.0, 0.0))?;
//!     }
//!     Ok(())
//! }
//! ```

use crate::error::{CommandError, ErrorType, check_magnitude};
use crate::time::MonoTime;
use crate::types::{Pose2, Twist2};

/// The most wheels a base may have; per-wheel state is held in a fixed array of this size so
/// that reading the state never allocates.
pub const MAX_WHEELS: usize = 8;

/// The velocity and acceleration limits of a base, all magnitudes, in the base frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BaseLimits {
    /// Largest planar speed `|(vx, vy)|`, m/s.
    pub max_linear_speed: f64,
    /// Largest yaw rate `|wz|`, rad/s.
    pub max_angular_speed: f64,
    /// Largest planar acceleration, m/s^2.
    pub max_linear_acceleration: f64,
    /// Largest yaw acceleration, rad/s^2.
    pub max_angular_acceleration: f64,
}

impl BaseLimits {
    /// Checks a twist against these limits.
    ///
    /// # Errors
    /// [`CommandError::NotFinite`] or [`CommandError::LimitExceeded`] (component `linear
    /// speed` in m/s or `wz` in rad/s).
    pub fn check(&self, twist: &Twist2) -> Result<(), CommandError> {
        twist.check_finite()?;
        check_magnitude("linear speed", twist.linear_speed(), self.max_linear_speed)?;
        check_magnitude("wz", twist.wz, self.max_angular_speed)
    }

    /// `twist` scaled into these limits: the planar part scaled down to `max_linear_speed`
    /// (direction kept) and `wz` saturated.
    pub fn clamp(&self, twist: Twist2) -> Twist2 {
        let speed = twist.linear_speed();
        let scale = if speed > self.max_linear_speed && speed > 0.0 {
            self.max_linear_speed / speed
        } else {
            1.0
        };
        Twist2 {
            vx: twist.vx * scale,
            vy: twist.vy * scale,
            wz: twist
                .wz
                .clamp(-self.max_angular_speed, self.max_angular_speed),
        }
    }

    /// The twist one step of `dt` seconds takes from `from` toward `toward` within these
    /// acceleration limits; all three twists in the base frame `b` (m/s, m/s, rad/s).
    ///
    /// The planar velocity moves along the straight line to the target by at most
    /// `max_linear_acceleration * dt` (m/s^2 times s): the planar acceleration is bounded as a
    /// vector, so the path keeps its direction and a diagonal change is not faster than one
    /// along an axis. The yaw rate moves by at most `max_angular_acceleration * dt` (rad/s^2
    /// times s), independently. Each part lands exactly on the target once it is within one
    /// step. Speeds are not bounded here; compose with [`clamp`](Self::clamp).
    ///
    /// The result is finite whatever the input:
    /// - a `toward` with a non-finite component is no target at all: the twist brakes toward
    ///   zero, within the same limits;
    /// - a non-finite `from` restarts from rest (zero);
    /// - a `dt` that is not positive and finite changes nothing;
    /// - a negative or NaN acceleration limit allows no change (an infinite one, any change).
    pub fn ramp(&self, from: Twist2, toward: Twist2, dt: f64) -> Twist2 {
        let from = if from.is_finite() { from } else { Twist2::ZERO };
        if !(dt.is_finite() && dt > 0.0) {
            return from;
        }
        let toward = if toward.is_finite() {
            toward
        } else {
            Twist2::ZERO
        };
        // `max(0.0)` also maps a NaN bound to zero.
        let max_dv = (self.max_linear_acceleration * dt).max(0.0);
        let max_dw = (self.max_angular_acceleration * dt).max(0.0);

        let (dvx, dvy) = (toward.vx - from.vx, toward.vy - from.vy);
        let dv = dvx.hypot(dvy);
        let (vx, vy) = if dv <= max_dv {
            (toward.vx, toward.vy)
        } else {
            let k = max_dv / dv;
            let (vx, vy) = (from.vx + k * dvx, from.vy + k * dvy);
            // Only a difference that overflowed to infinity gets here non-finite.
            if vx.is_finite() && vy.is_finite() {
                (vx, vy)
            } else {
                (from.vx, from.vy)
            }
        };

        let dw = toward.wz - from.wz;
        let wz = if dw.abs() <= max_dw {
            toward.wz
        } else {
            let wz = from.wz + max_dw.copysign(dw);
            if wz.is_finite() { wz } else { from.wz }
        };
        Twist2::new(vx, vy, wz)
    }
}

/// One wheel's measured state.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct WheelState {
    /// Wheel angle, rad (accumulated, not wrapped).
    pub position: f64,
    /// Wheel speed, rad/s, positive when the wheel drives along its drive direction.
    pub velocity: f64,
    /// Motor torque at the wheel, N m.
    pub torque: f64,
    /// The drive's fault code (CiA 402 object 0x603F), if it is in fault.
    pub fault_code: Option<u16>,
}

/// The states of all wheels, in a fixed-capacity array (no allocation).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Wheels {
    count: usize,
    states: [WheelState; MAX_WHEELS],
}

impl Wheels {
    /// Wheel states from a slice; wheels beyond [`MAX_WHEELS`] are dropped.
    pub fn from_slice(states: &[WheelState]) -> Self {
        let mut wheels = Wheels::default();
        for (slot, state) in wheels.states.iter_mut().zip(states) {
            *slot = *state;
        }
        wheels.count = states.len().min(MAX_WHEELS);
        wheels
    }

    /// The wheels, in configuration order.
    pub fn as_slice(&self) -> &[WheelState] {
        self.states.get(..self.count).unwrap_or(&[])
    }

    /// The wheels, mutable, in configuration order.
    pub fn as_mut_slice(&mut self) -> &mut [WheelState] {
        self.states.get_mut(..self.count).unwrap_or(&mut [])
    }

    /// How many wheels.
    pub fn len(&self) -> usize {
        self.count
    }

    /// Whether there are no wheels.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }
}

/// A drive fault of one wheel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DriveFault {
    /// The wheel's index in configuration order.
    pub wheel: usize,
    /// The drive's error code (CiA 402 object 0x603F).
    pub code: u16,
}

/// The drives' state, as far as the controller needs it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DriveStatus {
    /// Every drive is in operation and accepts twists.
    pub enabled: bool,
    /// A quick stop is active (latched until the next `enable`).
    pub quick_stop: bool,
    /// The first drive fault found, if any.
    pub fault: Option<DriveFault>,
}

/// The measured state of a base.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BaseState {
    /// When it was measured, on the driver's injected clock.
    pub stamp: MonoTime,
    /// Odometry: the base frame `b` in `odom` (m, m, rad).
    pub odometry: Pose2,
    /// The measured twist in the base frame `b` (m/s, rad/s).
    pub twist: Twist2,
    /// The last twist accepted by [`OmniBase::set_twist`], base frame.
    pub commanded: Twist2,
    /// Per-wheel state, in configuration order.
    pub wheels: Wheels,
    /// Drive state.
    pub drive: DriveStatus,
}

/// A holonomic mobile base.
pub trait OmniBase: ErrorType {
    /// Queues the twist to drive, in the base frame (m/s, rad/s). It replaces the previous
    /// command and holds until the next one (drivers add their own command watchdog).
    ///
    /// # Errors
    /// `LimitExceeded` beyond [`limits`](OmniBase::limits); `Rejected` for a non-finite twist,
    /// or a non-zero twist while not enabled, in quick stop or in fault.
    fn set_twist(&mut self, twist: Twist2) -> Result<(), Self::Error>;

    /// The newest measured state, without waiting.
    ///
    /// # Errors
    /// `Disconnected` or `Timeout` when the bus is gone or stale.
    fn state(&mut self) -> Result<BaseState, Self::Error>;

    /// Requests the drives to enter operation, resetting faults and a latched quick stop.
    /// Non-blocking: [`BaseState::drive`] reports when it is done.
    ///
    /// # Errors
    /// `Disconnected` when the bus is gone; `Fault` when a fault cannot be reset.
    fn enable(&mut self) -> Result<(), Self::Error>;

    /// Requests the drives to leave operation after braking to a stop.
    ///
    /// # Errors
    /// `Disconnected` when the bus is gone.
    fn disable(&mut self) -> Result<(), Self::Error>;

    /// Brakes at the quick-stop deceleration and latches until the next `enable`. Must work
    /// in every state, and is never refused for being redundant.
    ///
    /// # Errors
    /// `Disconnected` when the bus is gone (the drives' own watchdogs then stop the base).
    fn quick_stop(&mut self) -> Result<(), Self::Error>;

    /// The base's limits.
    fn limits(&self) -> BaseLimits;

    /// Queues `twist` clamped into [`limits`](OmniBase::limits) (see [`BaseLimits::clamp`]).
    ///
    /// # Errors
    /// As [`set_twist`](OmniBase::set_twist), except `LimitExceeded`.
    fn set_twist_clamped(&mut self, twist: Twist2) -> Result<(), Self::Error> {
        let limits = self.limits();
        self.set_twist(limits.clamp(twist))
    }
}

macro_rules! forward_omni_base {
    ($($ty:ty),*) => {$(
        impl<T: OmniBase + ?Sized> OmniBase for $ty {
            fn set_twist(&mut self, twist: Twist2) -> Result<(), Self::Error> {
                (**self).set_twist(twist)
            }
            fn state(&mut self) -> Result<BaseState, Self::Error> {
                (**self).state()
            }
            fn enable(&mut self) -> Result<(), Self::Error> {
                (**self).enable()
            }
            fn disable(&mut self) -> Result<(), Self::Error> {
                (**self).disable()
            }
            fn quick_stop(&mut self) -> Result<(), Self::Error> {
                (**self).quick_stop()
            }
            fn limits(&self) -> BaseLimits {
                (**self).limits()
            }
        }
    )*};
}
forward_omni_base!(&mut T, Box<T>);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Error;
    use proptest::prelude::*;

    const LIMITS: BaseLimits = BaseLimits {
        max_linear_speed: 1.0,
        max_angular_speed: 0.5,
        max_linear_acceleration: 1.0,
        max_angular_acceleration: 1.0,
    };

    #[test]
    fn limits_check_and_clamp_agree() {
        let fast = Twist2::new(3.0, 4.0, -2.0);
        assert_eq!(
            LIMITS.check(&fast).unwrap_err().kind(),
            crate::ErrorKind::LimitExceeded
        );
        let clamped = LIMITS.clamp(fast);
        assert!((clamped.vx - 0.6).abs() < 1e-12 && (clamped.vy - 0.8).abs() < 1e-12);
        assert_eq!(clamped.wz, -0.5);
        assert!(LIMITS.check(&clamped).is_ok());
        let nan = Twist2::new(f64::NAN, 0.0, 0.0);
        assert_eq!(
            LIMITS.check(&nan).unwrap_err().kind(),
            crate::ErrorKind::Rejected
        );
    }

    /// Acceleration limits with a planar bound different from the yaw bound, so a mix-up shows.
    const RAMP: BaseLimits = BaseLimits {
        max_linear_speed: 1.0,
        max_angular_speed: 1.0,
        max_linear_acceleration: 1.0,
        max_angular_acceleration: 2.0,
    };

    #[test]
    fn ramp_keeps_the_direction_and_the_rate() {
        let next = RAMP.ramp(Twist2::ZERO, Twist2::new(0.3, 0.4, 0.0), 0.1);
        assert!((next.vx - 0.06).abs() < 1e-12 && (next.vy - 0.08).abs() < 1e-12);
        assert_eq!(next.wz, 0.0);
        let w = RAMP.ramp(Twist2::ZERO, Twist2::new(0.0, 0.0, -1.0), 0.1);
        assert!((w.wz + 0.2).abs() < 1e-12);
        assert_eq!((w.vx, w.vy), (0.0, 0.0));
    }

    #[test]
    fn ramp_lands_on_the_target() {
        let target = Twist2::new(0.05, -0.02, 0.1);
        assert_eq!(RAMP.ramp(Twist2::ZERO, target, 0.1), target);
        // Each part lands on its own: the yaw rate is reached while the planar part still ramps.
        let far = Twist2::new(1.0, 0.0, 0.1);
        let next = RAMP.ramp(Twist2::ZERO, far, 0.1);
        assert_eq!(next.wz, far.wz);
        assert!((next.vx - 0.1).abs() < 1e-12);
    }

    #[test]
    fn ramp_bounds_the_planar_acceleration_as_a_vector() {
        // Per axis, a diagonal change would be sqrt(2) times too fast.
        let next = RAMP.ramp(Twist2::ZERO, Twist2::new(1.0, 1.0, 0.0), 0.1);
        assert!((next.linear_speed() - 0.1).abs() < 1e-12);
        assert!((next.vx - next.vy).abs() < 1e-15);
    }

    #[test]
    fn ramp_without_a_usable_target_brakes() {
        let moving = Twist2::new(0.5, 0.0, -0.5);
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let next = RAMP.ramp(moving, Twist2::new(0.1, bad, 0.2), 0.1);
            assert!((next.vx - 0.4).abs() < 1e-12, "{next:?}");
            assert_eq!(next.vy, 0.0);
            assert!((next.wz + 0.3).abs() < 1e-12, "{next:?}");
        }
    }

    #[test]
    fn ramp_from_a_non_finite_twist_restarts_from_rest() {
        let next = RAMP.ramp(
            Twist2::new(f64::NAN, 0.0, 0.0),
            Twist2::new(1.0, 0.0, 1.0),
            0.1,
        );
        assert!((next.vx - 0.1).abs() < 1e-12 && (next.wz - 0.2).abs() < 1e-12);
        let held = RAMP.ramp(Twist2::new(0.0, f64::INFINITY, 0.0), Twist2::ZERO, 0.0);
        assert_eq!(held, Twist2::ZERO);
    }

    #[test]
    fn ramp_without_time_changes_nothing() {
        let from = Twist2::new(0.2, -0.1, 0.3);
        let toward = Twist2::new(-1.0, 1.0, -1.0);
        for dt in [0.0, -0.1, f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(RAMP.ramp(from, toward, dt), from, "dt = {dt}");
        }
    }

    #[test]
    fn ramp_with_bad_acceleration_limits_holds_or_jumps() {
        let from = Twist2::new(0.2, -0.1, 0.3);
        let toward = Twist2::new(-1.0, 1.0, -1.0);
        for bad in [f64::NAN, -1.0, 0.0] {
            let limits = BaseLimits {
                max_linear_acceleration: bad,
                max_angular_acceleration: bad,
                ..RAMP
            };
            assert_eq!(limits.ramp(from, toward, 0.1), from, "limit {bad}");
        }
        let unlimited = BaseLimits {
            max_linear_acceleration: f64::INFINITY,
            max_angular_acceleration: f64::INFINITY,
            ..RAMP
        };
        assert_eq!(unlimited.ramp(from, toward, 0.1), toward);
    }

    fn twist() -> impl Strategy<Value = Twist2> {
        (-5.0..5.0_f64, -5.0..5.0_f64, -5.0..5.0_f64)
            .prop_map(|(vx, vy, wz)| Twist2::new(vx, vy, wz))
    }

    fn component() -> impl Strategy<Value = f64> {
        prop_oneof![
            4 => -5.0..5.0_f64,
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
            1 => Just(f64::NEG_INFINITY),
        ]
    }

    fn limits() -> impl Strategy<Value = BaseLimits> {
        (1e-3..10.0_f64, 1e-3..10.0_f64).prop_map(|(linear, angular)| BaseLimits {
            max_linear_acceleration: linear,
            max_angular_acceleration: angular,
            ..RAMP
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig {
            rng_seed: proptest::test_runner::RngSeed::Fixed(2),
            ..ProptestConfig::default()
        })]

        #[test]
        fn ramp_never_exceeds_the_acceleration_bounds(
            limits in limits(), from in twist(), toward in twist(), dt in 1e-4..0.5_f64,
        ) {
            let next = limits.ramp(from, toward, dt);
            let dv = (next.vx - from.vx).hypot(next.vy - from.vy);
            let max_dv = limits.max_linear_acceleration * dt;
            let max_dw = limits.max_angular_acceleration * dt;
            prop_assert!(dv <= max_dv * (1.0 + 1e-12) + 1e-15, "{dv} > {max_dv}");
            prop_assert!((next.wz - from.wz).abs() <= max_dw * (1.0 + 1e-12) + 1e-15);
            // Never past the target: the step is along the straight line toward it.
            let left = (toward.vx - next.vx).hypot(toward.vy - next.vy);
            let before = (toward.vx - from.vx).hypot(toward.vy - from.vy);
            prop_assert!((left - (before - dv).max(0.0)).abs() <= 1e-9 * (1.0 + before));
            prop_assert!((toward.wz - next.wz).abs() <= (toward.wz - from.wz).abs());
        }

        #[test]
        fn ramp_reaches_a_target_within_one_step(
            limits in limits(), from in twist(), dt in 1e-4..0.5_f64,
            direction in 0.0..core::f64::consts::TAU, fraction in 0.0..=1.0_f64, yaw_fraction in -1.0..=1.0_f64,
        ) {
            let reach = fraction * limits.max_linear_acceleration * dt;
            let toward = Twist2::new(
                from.vx + reach * direction.cos(),
                from.vy + reach * direction.sin(),
                from.wz + yaw_fraction * limits.max_angular_acceleration * dt,
            );
            let next = limits.ramp(from, toward, dt);
            // Rounding of `from + reach` may land a hair beyond one step; then the ramp stops
            // that hair short.
            prop_assert!((next.vx - toward.vx).abs() <= 1e-12 && (next.vy - toward.vy).abs() <= 1e-12);
            prop_assert!((next.wz - toward.wz).abs() <= 1e-12);
            if fraction < 0.999 && yaw_fraction.abs() < 0.999 {
                prop_assert_eq!(next, toward);
            }
        }

        #[test]
        fn ramp_output_is_always_finite(
            limits in limits(),
            from in (component(), component(), component()),
            toward in (component(), component(), component()),
            dt in prop_oneof![4 => 1e-4..0.5_f64, 1 => Just(0.0), 1 => Just(f64::NAN), 1 => Just(-1.0)],
        ) {
            let next = limits.ramp(
                Twist2::new(from.0, from.1, from.2),
                Twist2::new(toward.0, toward.1, toward.2),
                dt,
            );
            prop_assert!(next.is_finite(), "{next:?}");
        }

        #[test]
        fn ramp_without_time_is_a_no_op(
            limits in limits(), from in twist(), toward in twist(),
            dt in prop_oneof![Just(0.0), -1.0..0.0_f64, Just(f64::NAN), Just(f64::INFINITY)],
        ) {
            prop_assert_eq!(limits.ramp(from, toward, dt), from);
        }
    }

    #[test]
    fn wheels_hold_at_most_max_wheels() {
        let many = [WheelState::default(); 10];
        assert_eq!(Wheels::from_slice(&many).len(), MAX_WHEELS);
        let three = Wheels::from_slice(&many[..3]);
        assert_eq!(three.as_slice().len(), 3);
        assert!(Wheels::default().is_empty());
    }
}
