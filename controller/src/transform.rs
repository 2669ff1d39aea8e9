//! Rigid transforms as they appear in configuration files.

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};
use tandem_hal::config::InvalidConfig;

/// A rigid transform `T_child^parent` written as a translation and fixed-axis roll, pitch, yaw.
///
/// `translation` is in metres, in the parent frame. The rotation is
/// `R = Rz(yaw) Ry(pitch) Rx(roll)` with the angles in radians (the URDF `rpy` convention), so a
/// KUKA or URDF calibration can be copied in without conversion.
///
/// In TOML: `mount = { translation = [0.0, 0.0, 0.55], rpy = [0.0, 0.0, 0.0] }`; either key may
/// be left out (zero).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TransformConfig {
    /// Origin of the child frame in the parent frame (m).
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub translation: [f64; 3],
    /// Roll, pitch, yaw of the child frame in the parent frame (rad), `R = Rz Ry Rx`.
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub rpy: [f64; 3],
}

impl TransformConfig {
    /// The identity transform.
    pub const IDENTITY: TransformConfig = TransformConfig {
        translation: [0.0; 3],
        rpy: [0.0; 3],
    };

    /// A transform from its translation (m) and roll, pitch, yaw (rad).
    pub const fn new(translation: [f64; 3], rpy: [f64; 3]) -> Self {
        TransformConfig { translation, rpy }
    }

    /// The transform as an isometry (metres, radians).
    pub fn to_isometry(&self) -> Isometry3<f64> {
        let [x, y, z] = self.translation;
        let [roll, pitch, yaw] = self.rpy;
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(roll, pitch, yaw),
        )
    }

    /// The configuration of an isometry (inverse of [`TransformConfig::to_isometry`] up to the
    /// roll-pitch-yaw representation).
    pub fn from_isometry(iso: &Isometry3<f64>) -> Self {
        let (roll, pitch, yaw) = iso.rotation.euler_angles();
        let t = iso.translation.vector;
        TransformConfig {
            translation: [t.x, t.y, t.z],
            rpy: [roll, pitch, yaw],
        }
    }

    /// Every component must be finite.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        use tandem_hal::config::{bounds as b, each_within};
        each_within(
            "translation",
            &self.translation,
            b::PLACEMENT,
            "m",
            "a frame's offset",
        )?;
        each_within("rpy", &self.rpy, b::ANGLE, "rad", "a rotation")
    }
}

impl Default for TransformConfig {
    fn default() -> Self {
        TransformConfig::IDENTITY
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn rpy_is_fixed_axis_roll_then_pitch_then_yaw() {
        let t = TransformConfig::new([1.0, 2.0, 3.0], [0.0, 0.0, core::f64::consts::FRAC_PI_2]);
        let p = t.to_isometry() * nalgebra::Point3::new(1.0, 0.0, 0.0);
        assert!((p.coords - Vector3::new(1.0, 3.0, 3.0)).norm() < 1e-12);
        let back = TransformConfig::from_isometry(&t.to_isometry());
        assert!((back.rpy[2] - core::f64::consts::FRAC_PI_2).abs() < 1e-12);
    }

    #[test]
    fn non_finite_values_name_their_key() {
        let t = TransformConfig::new([f64::NAN, 0.0, 0.0], [0.0; 3]);
        assert_eq!(t.validate().unwrap_err().key, "translation");
    }
}
