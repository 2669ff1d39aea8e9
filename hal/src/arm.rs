//! A position-controlled serial arm with `N` joints (the KUKA LWR 4+ has 7).
//!
//! Joint values are in rad, rad/s and N m, in joint order (for the LWR: A1, A2, E1, A3, A4,
//! A5, A6). Arrays are fixed-size: reading a state or sending a command never allocates.
//!
//! # Link modes
//! Many arms, FRI among them, only accept commands in a mode the controller cannot enter by
//! itself (on a KRC: KRL's `friStart`). [`ArmState::link`] reports the mode; while the link is
//! not in [`LinkMode::Command`], [`command_positions`](JointArm::command_positions) is refused
//! with [`ErrorKind::Rejected`](crate::ErrorKind::Rejected) and the driver keeps the arm where
//! its controller holds it.
//!
//! # For implementors
//! A target outside [`JointLimits`] is refused with `LimitExceeded`; a target far from the
//! present position is approached at no more than `max_velocity` per joint (the driver or the
//! device limits the step). Run `contract::joint_arm` (feature `contract`).
//!
//! # For users
//! ```
//! use tandem_hal::JointArm;
//!
//! /// Holds the arm where it is.
//! fn hold<A: JointArm<7>>(arm: &mut A) -> Result<(), A::Error> {
//!     let state = arm.state()?;
//!     arm.command_positions(state.measured)
//! }
//! ```

use crate::error::{CommandError, ErrorType, check_range};
use crate::time::MonoTime;

/// The mode of the link to the arm's controller (for FRI: `FRI_STATE_OFF/MON/CMD`,
/// `docs/protocols/fri.md` §1.4).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum LinkMode {
    /// No data flows.
    #[default]
    Off,
    /// Data flows; commands are not executed (the driver mirrors the controller's own).
    Monitor,
    /// Commands are executed.
    Command,
}

/// The quality of the link, as the arm's controller rates it (for FRI: `FRI_QUALITY_*`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
#[non_exhaustive]
pub enum LinkQuality {
    /// Commanding is not allowed.
    #[default]
    Unacceptable,
    /// Sustained misses.
    Bad,
    /// Good enough to command.
    Ok,
    /// Every cycle answered in time.
    Perfect,
}

/// The state of the link to the arm's controller.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct ArmLink {
    /// Off, monitor or command.
    pub mode: LinkMode,
    /// The controller's rating of the link.
    pub quality: LinkQuality,
    /// The drives are powered (brakes open).
    pub powered: bool,
}

/// The joint limits of an arm, per joint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointLimits<const N: usize> {
    /// Lower position bound, rad.
    pub min_position: [f64; N],
    /// Upper position bound, rad.
    pub max_position: [f64; N],
    /// Largest speed magnitude, rad/s.
    pub max_velocity: [f64; N],
    /// Largest torque magnitude, N m.
    pub max_torque: [f64; N],
}

/// Joint names of the KUKA LWR 4+, in joint order.
pub const LWR4_JOINT_NAMES: [&str; 7] = ["A1", "A2", "E1", "A3", "A4", "A5", "A6"];

const fn deg(d: f64) -> f64 {
    d * core::f64::consts::PI / 180.0
}

/// The KUKA LWR 4+ limits of `docs/protocols/fri.md` §4.2 (the commonly quoted data-sheet values:
/// +-170/120/170/120/170/120/170 deg, 110/110/128/128/204/184/184 deg/s,
/// 176/176/100/100/100/38/38 N m).
pub const LWR4_LIMITS: JointLimits<7> = JointLimits {
    min_position: [
        deg(-170.0),
        deg(-120.0),
        deg(-170.0),
        deg(-120.0),
        deg(-170.0),
        deg(-120.0),
        deg(-170.0),
    ],
    max_position: [
        deg(170.0),
        deg(120.0),
        deg(170.0),
        deg(120.0),
        deg(170.0),
        deg(120.0),
        deg(170.0),
    ],
    max_velocity: [
        deg(110.0),
        deg(110.0),
        deg(128.0),
        deg(128.0),
        deg(204.0),
        deg(184.0),
        deg(184.0),
    ],
    max_torque: [176.0, 176.0, 100.0, 100.0, 100.0, 38.0, 38.0],
};

/// The names of joint components, used in error messages (`q1` .. `q16`).
const JOINT_COMPONENTS: [&str; 16] = [
    "q1", "q2", "q3", "q4", "q5", "q6", "q7", "q8", "q9", "q10", "q11", "q12", "q13", "q14", "q15",
    "q16",
];

/// The name `q<i+1>` of joint `i` for messages (`q?` beyond 16 joints).
pub fn joint_component(i: usize) -> &'static str {
    JOINT_COMPONENTS.get(i).copied().unwrap_or("q?")
}

impl<const N: usize> JointLimits<N> {
    /// Checks a position target against the position bounds.
    ///
    /// # Errors
    /// [`CommandError::NotFinite`] or [`CommandError::LimitExceeded`] naming the joint
    /// (`q1`..) and the bound crossed, rad.
    pub fn check_positions(&self, q: &[f64; N]) -> Result<(), CommandError> {
        for (i, &value) in q.iter().enumerate() {
            let (min, max) = self.bounds(i);
            check_range(joint_component(i), value, min, max)?;
        }
        Ok(())
    }

    /// `q` saturated into the position bounds (non-finite values are left for the check to
    /// refuse).
    pub fn clamp_positions(&self, mut q: [f64; N]) -> [f64; N] {
        for (i, value) in q.iter_mut().enumerate() {
            let (min, max) = self.bounds(i);
            if value.is_finite() {
                *value = value.clamp(min, max);
            }
        }
        q
    }

    /// The position bounds of joint `i`, rad (an empty-looking `(0, 0)` beyond `N`).
    pub fn bounds(&self, i: usize) -> (f64, f64) {
        (
            self.min_position.get(i).copied().unwrap_or(0.0),
            self.max_position.get(i).copied().unwrap_or(0.0),
        )
    }
}

/// The measured state of an arm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmState<const N: usize> {
    /// When it was measured, on the driver's injected clock.
    pub stamp: MonoTime,
    /// Measured joint positions, rad.
    pub measured: [f64; N],
    /// Joint positions the arm's controller is commanding now, rad (for FRI:
    /// `cmdJntPos + cmdJntPosFriOffset`).
    pub commanded: [f64; N],
    /// Measured joint velocities, rad/s (estimated by the driver where the device reports none).
    pub velocity: [f64; N],
    /// Measured joint torques, N m.
    pub torque: [f64; N],
    /// The link to the arm's controller.
    pub link: ArmLink,
}

/// A position-controlled arm with `N` joints.
pub trait JointArm<const N: usize>: ErrorType {
    /// The newest measured state, without waiting.
    ///
    /// # Errors
    /// `Disconnected` or `Timeout` when the link is gone or stale.
    fn state(&mut self) -> Result<ArmState<N>, Self::Error>;

    /// Queues joint position targets, rad, replacing any not yet sent.
    ///
    /// # Errors
    /// `LimitExceeded` outside [`limits`](JointArm::limits); `Rejected` for non-finite values
    /// or while the link is not in [`LinkMode::Command`].
    fn command_positions(&mut self, positions: [f64; N]) -> Result<(), Self::Error>;

    /// The arm's joint limits.
    fn limits(&self) -> JointLimits<N>;
}

macro_rules! forward_joint_arm {
    ($($ty:ty),*) => {$(
        impl<const N: usize, T: JointArm<N> + ?Sized> JointArm<N> for $ty {
            fn state(&mut self) -> Result<ArmState<N>, Self::Error> {
                (**self).state()
            }
            fn command_positions(&mut self, positions: [f64; N]) -> Result<(), Self::Error> {
                (**self).command_positions(positions)
            }
            fn limits(&self) -> JointLimits<N> {
                (**self).limits()
            }
        }
    )*};
}
forward_joint_arm!(&mut T, Box<T>);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Error;

    #[test]
    fn lwr4_limits_match_the_spec_in_degrees() {
        let to_deg = |r: f64| (r.to_degrees() * 1e6).round() / 1e6;
        assert_eq!(to_deg(LWR4_LIMITS.max_position[1]), 120.0);
        assert_eq!(to_deg(LWR4_LIMITS.min_position[4]), -170.0);
        assert_eq!(to_deg(LWR4_LIMITS.max_velocity[4]), 204.0);
        assert_eq!(LWR4_LIMITS.max_torque[6], 38.0);
    }

    #[test]
    fn position_check_names_the_joint() {
        let mut q = [0.0; 7];
        q[3] = 2.5;
        let err = LWR4_LIMITS.check_positions(&q).unwrap_err();
        assert_eq!(err.kind(), crate::ErrorKind::LimitExceeded);
        assert!(err.to_string().contains("q4"), "{err}");
        let clamped = LWR4_LIMITS.clamp_positions(q);
        assert!(LWR4_LIMITS.check_positions(&clamped).is_ok());
        assert_eq!(joint_component(20), "q?");
    }
}
