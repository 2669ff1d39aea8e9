//! The free-flying camera: a drone carrying a fixed camera.
//!
//! Frames: velocity commands are in the drone's *heading frame* `h` (X forward along the
//! drone's heading, horizontal; Y left; Z up), and the yaw rate is about the vertical,
//! counter-clockwise seen from above positive. The estimated pose is the drone body `d` in the
//! drone's own `odom` frame (Z up; where the drone started estimating); it may be
//! dead-reckoned and drift. The camera frame `c` follows the optical convention: Z along the
//! optical axis, X right in the image, Y down in the image.
//!
//! # Flight states
//! [`FlightState`] is named after the AR.Drone's control states (`docs/protocols/ardrone.md` §3.5).
//! [`takeoff`](FlyingCamera::takeoff) is accepted when landed, [`land`](FlyingCamera::land)
//! when airborne; velocities take effect only while airborne and are otherwise accepted and
//! ignored (as the AR.Drone ignores PCMD on the ground). [`emergency`](FlyingCamera::emergency)
//! cuts the motors in any state and latches until [`clear_emergency`](FlyingCamera::clear_emergency).
//!
//! # For implementors
//! A velocity beyond [`CameraLimits`] is refused with `LimitExceeded`, a non-finite one with
//! `Rejected`; the previous command stays. Each driver runs its own keep-alive (the AR.Drone
//! needs commands at 30 Hz). Run `contract::flying_camera` (feature `contract`).
//!
//! # For users
//! ```
//! use tandem_hal::{DroneVelocity, FlightState, FlyingCamera};
//!
//! fn turn_slowly<D: FlyingCamera>(drone: &mut D) -> Result<(), D::Error> {
//!     if drone.state()?.flight.is_airborne() {
//!         drone.set_velocity(DroneVelocity { yaw_rate: 0.2, ..DroneVelocity::ZERO })?;
//!     }
//!     Ok(())
//! }
//! ```

use crate::error::{CommandError, ErrorType, check_finite, check_magnitude};
use crate::time::MonoTime;
use crate::types::{Isometry3, Vector3};

/// A velocity command in the heading frame `h`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DroneVelocity {
    /// Forward, m/s.
    pub vx: f64,
    /// Left, m/s.
    pub vy: f64,
    /// Up, m/s.
    pub vz: f64,
    /// Yaw rate about the vertical, rad/s, counter-clockwise positive.
    pub yaw_rate: f64,
}

impl DroneVelocity {
    /// Hold position.
    pub const ZERO: DroneVelocity = DroneVelocity {
        vx: 0.0,
        vy: 0.0,
        vz: 0.0,
        yaw_rate: 0.0,
    };

    /// The horizontal speed `|(vx, vy)|`, m/s.
    pub fn horizontal_speed(&self) -> f64 {
        self.vx.hypot(self.vy)
    }

    /// Whether every component is exactly zero.
    pub fn is_zero(&self) -> bool {
        *self == DroneVelocity::ZERO
    }
}

/// The command limits of a flying camera (magnitudes, heading frame).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraLimits {
    /// Largest horizontal speed, m/s.
    pub max_horizontal_speed: f64,
    /// Largest vertical speed, m/s (the AR.Drone's `control:control_vz_max`).
    pub max_vertical_speed: f64,
    /// Largest yaw rate, rad/s (the AR.Drone's `control:control_yaw`).
    pub max_yaw_rate: f64,
}

impl CameraLimits {
    /// Checks a velocity command against these limits.
    ///
    /// # Errors
    /// [`CommandError::NotFinite`] or [`CommandError::LimitExceeded`] (components
    /// `horizontal speed`, `vz` in m/s, `yaw_rate` in rad/s).
    pub fn check(&self, v: &DroneVelocity) -> Result<(), CommandError> {
        check_finite("vx", v.vx)?;
        check_finite("vy", v.vy)?;
        check_magnitude(
            "horizontal speed",
            v.horizontal_speed(),
            self.max_horizontal_speed,
        )?;
        check_magnitude("vz", v.vz, self.max_vertical_speed)?;
        check_magnitude("yaw_rate", v.yaw_rate, self.max_yaw_rate)
    }

    /// `v` scaled into these limits (horizontal direction kept, the rest saturated).
    pub fn clamp(&self, v: DroneVelocity) -> DroneVelocity {
        let speed = v.horizontal_speed();
        let scale = if speed > self.max_horizontal_speed && speed > 0.0 {
            self.max_horizontal_speed / speed
        } else {
            1.0
        };
        DroneVelocity {
            vx: v.vx * scale,
            vy: v.vy * scale,
            vz: v
                .vz
                .clamp(-self.max_vertical_speed, self.max_vertical_speed),
            yaw_rate: v.yaw_rate.clamp(-self.max_yaw_rate, self.max_yaw_rate),
        }
    }
}

/// The flight state, after the AR.Drone's major control states (`CTRL_STATES`, `docs/protocols/ardrone.md` §3.5) plus the emergency state bit (bit 31).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum FlightState {
    /// Booting or state unknown (`CTRL_DEFAULT`, `CTRL_INIT`).
    #[default]
    Init,
    /// On the ground, motors off (`CTRL_LANDED`).
    Landed,
    /// Taking off (`CTRL_TRANS_TAKEOFF`).
    TakingOff,
    /// Holding position (`CTRL_HOVERING`).
    Hovering,
    /// Moving under velocity commands (`CTRL_FLYING`, `CTRL_TRANS_GOTOFIX`).
    Flying,
    /// Landing (`CTRL_TRANS_LANDING`).
    Landing,
    /// Motors cut (state bit `ARDRONE_EMERGENCY_MASK`), latched until cleared.
    Emergency,
}

impl FlightState {
    /// Whether the drone is in the air under control (hovering or flying).
    pub fn is_airborne(self) -> bool {
        matches!(self, FlightState::Hovering | FlightState::Flying)
    }

    /// A short name, as printed by the CLI.
    pub const fn as_str(self) -> &'static str {
        match self {
            FlightState::Init => "init",
            FlightState::Landed => "landed",
            FlightState::TakingOff => "taking off",
            FlightState::Hovering => "hovering",
            FlightState::Flying => "flying",
            FlightState::Landing => "landing",
            FlightState::Emergency => "emergency",
        }
    }
}

/// The state of a flying camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DroneState {
    /// When it was measured, on the driver's injected clock.
    pub stamp: MonoTime,
    /// Flight state.
    pub flight: FlightState,
    /// Battery charge, 0.0 (empty) to 1.0 (full).
    pub battery: f64,
    /// The drone reports its battery too low to fly (it lands by itself).
    pub battery_low: bool,
    /// Estimated pose of the body `d` in the drone's `odom` frame, metres; the position may be
    /// dead-reckoned and drift.
    pub pose: Isometry3<f64>,
    /// Estimated velocity in the heading frame `h`, m/s.
    pub velocity: Vector3<f64>,
    /// Estimated yaw rate, rad/s, counter-clockwise positive.
    pub yaw_rate: f64,
    /// The camera frame `c` in the body frame `d` (fixed mount), metres.
    pub camera_mount: Isometry3<f64>,
}

/// A drone carrying a fixed camera.
pub trait FlyingCamera: ErrorType {
    /// Requests take-off.
    ///
    /// # Errors
    /// `Rejected` unless landed (in emergency, or already flying).
    fn takeoff(&mut self) -> Result<(), Self::Error>;

    /// Requests landing. Accepted in every state but emergency (redundant requests are no-ops).
    ///
    /// # Errors
    /// `Rejected` in emergency.
    fn land(&mut self) -> Result<(), Self::Error>;

    /// Holds position: the same as a zero velocity, and for the AR.Drone the hover flag.
    ///
    /// # Errors
    /// `Disconnected` when the link is gone.
    fn hover(&mut self) -> Result<(), Self::Error>;

    /// Cuts the motors now, in any state; latched until [`clear_emergency`](FlyingCamera::clear_emergency).
    ///
    /// # Errors
    /// `Disconnected` when the link is gone.
    fn emergency(&mut self) -> Result<(), Self::Error>;

    /// Leaves the emergency state (to [`FlightState::Landed`]); a no-op outside emergency.
    ///
    /// # Errors
    /// `Disconnected` when the link is gone.
    fn clear_emergency(&mut self) -> Result<(), Self::Error>;

    /// Queues a velocity command in the heading frame, replacing the previous one.
    ///
    /// # Errors
    /// `LimitExceeded` beyond [`limits`](FlyingCamera::limits), `Rejected` for non-finite
    /// values.
    fn set_velocity(&mut self, velocity: DroneVelocity) -> Result<(), Self::Error>;

    /// The newest state, without waiting.
    ///
    /// # Errors
    /// `Disconnected` or `Timeout` when the link is gone or stale.
    fn state(&mut self) -> Result<DroneState, Self::Error>;

    /// The command limits.
    fn limits(&self) -> CameraLimits;

    /// Queues `velocity` clamped into [`limits`](FlyingCamera::limits).
    ///
    /// # Errors
    /// As [`set_velocity`](FlyingCamera::set_velocity), except `LimitExceeded`.
    fn set_velocity_clamped(&mut self, velocity: DroneVelocity) -> Result<(), Self::Error> {
        let limits = self.limits();
        self.set_velocity(limits.clamp(velocity))
    }
}

macro_rules! forward_flying_camera {
    ($($ty:ty),*) => {$(
        impl<T: FlyingCamera + ?Sized> FlyingCamera for $ty {
            fn takeoff(&mut self) -> Result<(), Self::Error> {
                (**self).takeoff()
            }
            fn land(&mut self) -> Result<(), Self::Error> {
                (**self).land()
            }
            fn hover(&mut self) -> Result<(), Self::Error> {
                (**self).hover()
            }
            fn emergency(&mut self) -> Result<(), Self::Error> {
                (**self).emergency()
            }
            fn clear_emergency(&mut self) -> Result<(), Self::Error> {
                (**self).clear_emergency()
            }
            fn set_velocity(&mut self, velocity: DroneVelocity) -> Result<(), Self::Error> {
                (**self).set_velocity(velocity)
            }
            fn state(&mut self) -> Result<DroneState, Self::Error> {
                (**self).state()
            }
            fn limits(&self) -> CameraLimits {
                (**self).limits()
            }
        }
    )*};
}
forward_flying_camera!(&mut T, Box<T>);

/// A camera fixed on a drone's body `d`: the camera frame `c` in `d` for an optical axis
/// pointing forward and pitched down by `pitch` (rad), image X to the body's right, at `offset`
/// (m, body frame).
pub fn pitched_camera_mount(pitch: f64, offset: [f64; 3]) -> Isometry3<f64> {
    let (s, c) = pitch.sin_cos();
    let z = Vector3::new(c, 0.0, -s);
    let x = Vector3::new(0.0, -1.0, 0.0);
    let y = z.cross(&x);
    let rotation =
        nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, z]));
    Isometry3::from_parts(
        crate::types::Translation3::from(Vector3::from(offset)),
        crate::types::UnitQuaternion::from_rotation_matrix(&rotation),
    )
}

/// The yaw of a pose about the vertical (ZYX Euler yaw, `atan2(r21, r11)`), rad.
pub fn yaw_of(pose: &Isometry3<f64>) -> f64 {
    let m = pose.rotation.to_rotation_matrix();
    let r = m.matrix();
    r[(1, 0)].atan2(r[(0, 0)])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Error;

    #[test]
    fn camera_limits_check_and_clamp() {
        let limits = CameraLimits {
            max_horizontal_speed: 1.0,
            max_vertical_speed: 0.5,
            max_yaw_rate: 1.0,
        };
        let v = DroneVelocity {
            vx: 2.0,
            vy: 0.0,
            vz: -1.0,
            yaw_rate: 3.0,
        };
        assert_eq!(
            limits.check(&v).unwrap_err().kind(),
            crate::ErrorKind::LimitExceeded
        );
        let c = limits.clamp(v);
        assert_eq!((c.vx, c.vz, c.yaw_rate), (1.0, -0.5, 1.0));
        assert!(limits.check(&c).is_ok());
        let nan = DroneVelocity {
            yaw_rate: f64::NAN,
            ..DroneVelocity::ZERO
        };
        assert_eq!(
            limits.check(&nan).unwrap_err().kind(),
            crate::ErrorKind::Rejected
        );
    }

    #[test]
    fn yaw_of_reads_the_heading() {
        let pose = Isometry3::new(Vector3::zeros(), Vector3::z() * 0.7);
        assert!((yaw_of(&pose) - 0.7).abs() < 1e-12);
    }
}
