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
//! [`BaseLimits`] allow. Run [`contract::omni_base`](crate::contract::omni_base).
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

    #[test]
    fn wheels_hold_at_most_max_wheels() {
        let many = [WheelState::default(); 10];
        assert_eq!(Wheels::from_slice(&many).len(), MAX_WHEELS);
        let three = Wheels::from_slice(&many[..3]);
        assert_eq!(three.as_slice().len(), 3);
        assert!(Wheels::default().is_empty());
    }
}
