//! SI value types shared by the device traits. Each type says its unit and its frame; the frame
//! names are the paper's (`docs/controller.md` §1): `mo` the haptic workspace origin, `mi` the haptic
//! tip, `s` the remote world, `c` the camera, `r` the robot TCP; plus `b` the base frame of the
//! mobile base (X forward, Y left, Z up) and `odom` the odometry frame a base or drone
//! estimates its own pose in.

pub use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::error::{CommandError, check_finite};

/// A planar twist of the mobile base, in the base frame `b`: linear velocity `vx` (forward) and
/// `vy` (left) in m/s, angular velocity `wz` about the base's Z (up) axis in rad/s,
/// counter-clockwise positive.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Twist2 {
    /// Forward velocity, m/s, base frame X.
    pub vx: f64,
    /// Leftward velocity, m/s, base frame Y.
    pub vy: f64,
    /// Yaw rate, rad/s, about base frame Z, counter-clockwise positive.
    pub wz: f64,
}

impl Twist2 {
    /// No motion.
    pub const ZERO: Twist2 = Twist2 {
        vx: 0.0,
        vy: 0.0,
        wz: 0.0,
    };

    /// A twist from its components (m/s, m/s, rad/s; base frame).
    pub const fn new(vx: f64, vy: f64, wz: f64) -> Self {
        Twist2 { vx, vy, wz }
    }

    /// The planar speed `sqrt(vx^2 + vy^2)`, m/s.
    pub fn linear_speed(&self) -> f64 {
        self.vx.hypot(self.vy)
    }

    /// Whether every component is exactly zero.
    pub fn is_zero(&self) -> bool {
        self.vx == 0.0 && self.vy == 0.0 && self.wz == 0.0
    }

    /// Whether every component is finite.
    pub fn is_finite(&self) -> bool {
        self.vx.is_finite() && self.vy.is_finite() && self.wz.is_finite()
    }

    /// Checks every component is finite.
    ///
    /// # Errors
    /// [`CommandError::NotFinite`] naming the component.
    pub fn check_finite(&self) -> Result<(), CommandError> {
        check_finite("vx", self.vx)?;
        check_finite("vy", self.vy)?;
        check_finite("wz", self.wz)
    }
}

/// A planar pose: position `x`, `y` in metres and heading `theta` in rad (counter-clockwise
/// from the frame's X axis, wrapped to (-pi, pi]). Which frame it is in is said where it is used
/// (for a base's odometry: the base frame `b` expressed in `odom`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Pose2 {
    /// X position, m.
    pub x: f64,
    /// Y position, m.
    pub y: f64,
    /// Heading, rad, in (-pi, pi].
    pub theta: f64,
}

impl Pose2 {
    /// The origin, heading along X.
    pub const IDENTITY: Pose2 = Pose2 {
        x: 0.0,
        y: 0.0,
        theta: 0.0,
    };

    /// A pose from its components (m, m, rad); the heading is wrapped to (-pi, pi].
    pub fn new(x: f64, y: f64, theta: f64) -> Self {
        Pose2 {
            x,
            y,
            theta: wrap_angle(theta),
        }
    }

    /// This pose as a 3-D isometry (Z up, no height).
    pub fn to_isometry3(&self) -> Isometry3<f64> {
        Isometry3::new(Vector3::new(self.x, self.y, 0.0), Vector3::z() * self.theta)
    }
}

/// Wraps an angle to (-pi, pi], rad.
pub fn wrap_angle(angle: f64) -> f64 {
    use core::f64::consts::{PI, TAU};
    if !angle.is_finite() {
        return angle;
    }
    let mut a = angle % TAU;
    if a <= -PI {
        a += TAU;
    } else if a > PI {
        a -= TAU;
    }
    a
}

/// The buttons of a haptic device. `primary` is the deadman: the controller engages only while
/// it is held (`docs/controller.md` §2, engagement).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct Buttons {
    /// The first stylus button (the Phantom Omni's grey one, the Falcon's centre one): the
    /// deadman.
    pub primary: bool,
    /// The second stylus button.
    pub secondary: bool,
    /// The stylus is docked in its inkwell (devices without a dock report `false`).
    pub docked: bool,
}

impl Buttons {
    /// No button pressed, not docked.
    pub const NONE: Buttons = Buttons {
        primary: false,
        secondary: false,
        docked: false,
    };
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::f64::consts::PI;

    #[test]
    fn wrap_angle_stays_in_half_open_interval() {
        assert_eq!(wrap_angle(PI), PI);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-9);
        assert!((wrap_angle(0.5 - 4.0 * PI) - 0.5).abs() < 1e-9);
        assert!(wrap_angle(f64::NAN).is_nan());
    }

    #[test]
    fn pose2_to_isometry_rotates_about_z() {
        let p = Pose2::new(1.0, 2.0, PI / 2.0).to_isometry3();
        let x_axis = p.rotation * Vector3::x();
        assert!((x_axis - Vector3::y()).norm() < 1e-12);
        assert_eq!(p.translation.vector, Vector3::new(1.0, 2.0, 0.0));
    }
}
