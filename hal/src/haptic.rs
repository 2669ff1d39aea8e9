//! The haptic input device: the operator's stylus.
//!
//! Frames (`docs/controller.md` §1): every pose and force is in `mo`, the device's workspace origin,
//! with X toward the operator (out of the screen), Y to the operator's right and Z up. Each
//! driver converts its device's own axes into `mo`.
//!
//! # For implementors
//! A driver owns its I/O; [`sample`](HapticDevice::sample) returns the newest sample without
//! waiting, and [`set_force`](HapticDevice::set_force) queues the newest force, replacing any
//! force not yet sent. A force beyond [`HapticInfo::max_force`] is refused with
//! [`ErrorKind::LimitExceeded`](crate::ErrorKind::LimitExceeded) and a non-finite one with
//! [`ErrorKind::Rejected`](crate::ErrorKind::Rejected); in both cases the previous force stays.
//! Run `contract::haptic_device` (feature `contract`) against the driver.
//!
//! # For users
//! ```
//! use tandem_hal::{HapticDevice, Vector3};
//!
//! /// Pulls the tip back toward the workspace origin with a spring of `k` N/m.
//! fn center<H: HapticDevice>(device: &mut H, k: f64) -> Result<(), H::Error> {
//!     let sample = device.sample()?;
//!     let force = -k * sample.pose.translation.vector;
//!     device.set_force_clamped(force)
//! }
//! ```

use crate::error::{CommandError, ErrorType, check_finite};
use crate::time::MonoTime;
use crate::types::{Buttons, Isometry3, Vector3};

/// One sample of the haptic device.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HapticSample {
    /// When the device measured it, on the driver's injected clock.
    pub stamp: MonoTime,
    /// The tip pose `T_mi^mo`: the tip frame `mi` in the workspace frame `mo`, metres.
    pub pose: Isometry3<f64>,
    /// The tip's linear velocity in `mo`, m/s.
    pub velocity: Vector3<f64>,
    /// The tip's angular velocity in `mo`, rad/s.
    pub angular_velocity: Vector3<f64>,
    /// Buttons and dock.
    pub buttons: Buttons,
}

/// What a haptic device is and can do.
///
/// `Copy` and allocation-free, so the controller may read it in its cycle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HapticInfo {
    /// The device model, for people (for example "Phantom Omni").
    pub model: &'static str,
    /// Half extents of the reachable box centred on the `mo` origin, metres, along `mo`'s X, Y
    /// and Z. Nominal: real devices reach slightly beyond it at some orientations.
    pub workspace_half_extents: Vector3<f64>,
    /// The largest force magnitude the device renders, N.
    pub max_force: f64,
    /// Whether the device renders torques (the Omni and the Falcon do not; the controller
    /// renders no orientation feedback on such devices).
    pub renders_torque: bool,
    /// The device's own servo rate, Hz.
    pub rate_hz: f64,
}

/// A haptic input device with force feedback.
pub trait HapticDevice: ErrorType {
    /// The newest sample, without waiting.
    ///
    /// # Errors
    /// [`ErrorKind::Disconnected`](crate::ErrorKind::Disconnected) when the device is gone,
    /// [`ErrorKind::Timeout`](crate::ErrorKind::Timeout) when its data is stale.
    fn sample(&mut self) -> Result<HapticSample, Self::Error>;

    /// Queues the force to render at the tip, in `mo`, N.
    ///
    /// # Errors
    /// `LimitExceeded` when `|force| > max_force`, `Rejected` when a component is not finite;
    /// the previous force stays in both cases.
    fn set_force(&mut self, force: Vector3<f64>) -> Result<(), Self::Error>;

    /// What the device is; cheap and allocation-free.
    fn info(&self) -> HapticInfo;

    /// Queues `force`, scaled down to `max_force` if it is longer (direction kept); a
    /// non-finite force is still refused.
    ///
    /// # Errors
    /// As [`set_force`](HapticDevice::set_force), for non-finite components only.
    fn set_force_clamped(&mut self, force: Vector3<f64>) -> Result<(), Self::Error> {
        let max = self.info().max_force;
        self.set_force(clamp_norm(force, max))
    }
}

/// Scales `v` down to length `max` if it is longer (direction kept); non-finite input is
/// returned unchanged for the caller's check to refuse.
pub fn clamp_norm(v: Vector3<f64>, max: f64) -> Vector3<f64> {
    let n = v.norm();
    if n.is_finite() && n > max && n > 0.0 {
        v * (max / n)
    } else {
        v
    }
}

/// Checks a force command against a device's max force (`|force| <= max_force`, finite).
///
/// # Errors
/// [`CommandError::NotFinite`] or [`CommandError::LimitExceeded`] (component `force`, N).
pub fn check_force(force: &Vector3<f64>, max_force: f64) -> Result<(), CommandError> {
    check_finite("fx", force.x)?;
    check_finite("fy", force.y)?;
    check_finite("fz", force.z)?;
    crate::error::check_magnitude("force", force.norm(), max_force)
}

macro_rules! forward_haptic_device {
    ($($ty:ty),*) => {$(
        impl<T: HapticDevice + ?Sized> HapticDevice for $ty {
            fn sample(&mut self) -> Result<HapticSample, Self::Error> {
                (**self).sample()
            }
            fn set_force(&mut self, force: Vector3<f64>) -> Result<(), Self::Error> {
                (**self).set_force(force)
            }
            fn info(&self) -> HapticInfo {
                (**self).info()
            }
        }
    )*};
}
forward_haptic_device!(&mut T, Box<T>);
