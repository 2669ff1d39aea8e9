//! Omni-wheel kinematics of a holonomic base, shared by the base drivers, the simulated base
//! and the controller (`docs/controller.md` §4, "Wheel kinematics").
//!
//! Wheel `i` sits at `p_i` in the base frame `b`, drives along the unit direction `d_i` and has
//! radius `r_i`. For a body twist `(v, w)` its speed is
//! `r_i * phi_dot_i = d_i . (v + w x p_i)`, i.e. one row of the wheel Jacobian `J`
//! (`phi_dot = J [vx, vy, wz]`). Odometry inverts it by the pseudo-inverse
//! `(J^T J)^-1 J^T`, the least-squares twist when the wheels disagree (slip).
//!
//! BMM1's wheel layout is not published; [`WheelLayout::three_wheel`] gives the default of
//! three wheels at 120 degrees, and any layout of up to [`MAX_WHEELS`] wheels can be
//! configured.

use nalgebra::{Matrix3, Vector3};

use crate::base::MAX_WHEELS;
use crate::types::Twist2;

/// One wheel of a holonomic base, in the base frame `b`. In a rig file it is the table
/// `{ position = [x, y], drive_direction = [x, y], radius = r }`.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Wheel {
    /// Contact position `(x, y)` in the base frame, m.
    #[serde(deserialize_with = "crate::config::exact_array")]
    pub position: [f64; 2],
    /// Drive direction `(x, y)` in the base frame: the direction the contact point moves when
    /// the wheel turns positively (normalised by [`WheelLayout::new`]).
    #[serde(deserialize_with = "crate::config::exact_array")]
    pub drive_direction: [f64; 2],
    /// Wheel radius, m.
    pub radius: f64,
}

/// Why a wheel layout cannot be used.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum LayoutError {
    /// A holonomic base needs at least three wheels.
    #[error("a holonomic base needs at least 3 wheels, got {count}")]
    TooFewWheels {
        /// Wheels given.
        count: usize,
    },
    /// More wheels than [`MAX_WHEELS`].
    #[error("at most {max} wheels are supported, got {count}")]
    TooManyWheels {
        /// Wheels given.
        count: usize,
        /// [`MAX_WHEELS`].
        max: usize,
    },
    /// A wheel's radius is not positive and finite.
    #[error("wheel {index}: radius {radius} m is not positive and finite")]
    BadRadius {
        /// The wheel's index.
        index: usize,
        /// The radius given, m.
        radius: f64,
    },
    /// A wheel's drive direction has no length or is not finite.
    #[error("wheel {index}: drive direction ({x}, {y}) has no direction")]
    BadDirection {
        /// The wheel's index.
        index: usize,
        /// X component given.
        x: f64,
        /// Y component given.
        y: f64,
    },
    /// A wheel's position is not finite.
    #[error("wheel {index}: position is not finite")]
    BadPosition {
        /// The wheel's index.
        index: usize,
    },
    /// The wheels cannot produce every planar twist (for example all drive directions
    /// parallel), so odometry is undefined.
    #[error("the wheel layout is singular: it cannot produce every planar twist")]
    Singular,
}

/// A validated wheel layout with its precomputed pseudo-inverse.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WheelLayout {
    count: usize,
    wheels: [Wheel; MAX_WHEELS],
    /// Rows of `J`: `phi_dot_i = jacobian[i] . (vx, vy, wz)`, rad/s per (m/s, m/s, rad/s).
    jacobian: [[f64; 3]; MAX_WHEELS],
    /// Columns of `(J^T J)^-1 J^T`: twist = sum_i pinv[i] * phi_dot_i.
    pinv: [[f64; 3]; MAX_WHEELS],
}

impl WheelLayout {
    /// Validates a layout and precomputes its pseudo-inverse.
    ///
    /// # Errors
    /// [`LayoutError`] naming the wheel and value at fault, or `Singular`.
    pub fn new(wheels: &[Wheel]) -> Result<Self, LayoutError> {
        let count = wheels.len();
        if count < 3 {
            return Err(LayoutError::TooFewWheels { count });
        }
        if count > MAX_WHEELS {
            return Err(LayoutError::TooManyWheels {
                count,
                max: MAX_WHEELS,
            });
        }
        let mut layout = WheelLayout {
            count,
            wheels: [Wheel::default(); MAX_WHEELS],
            jacobian: [[0.0; 3]; MAX_WHEELS],
            pinv: [[0.0; 3]; MAX_WHEELS],
        };
        let mut jtj = Matrix3::<f64>::zeros();
        for (index, (wheel, (slot, row))) in wheels
            .iter()
            .zip(layout.wheels.iter_mut().zip(layout.jacobian.iter_mut()))
            .enumerate()
        {
            if !(wheel.radius.is_finite() && wheel.radius > 0.0) {
                return Err(LayoutError::BadRadius {
                    index,
                    radius: wheel.radius,
                });
            }
            let [px, py] = wheel.position;
            if !(px.is_finite() && py.is_finite()) {
                return Err(LayoutError::BadPosition { index });
            }
            let [dx, dy] = wheel.drive_direction;
            let norm = dx.hypot(dy);
            if !(norm.is_finite() && norm > 1e-9) {
                return Err(LayoutError::BadDirection {
                    index,
                    x: dx,
                    y: dy,
                });
            }
            let (dx, dy) = (dx / norm, dy / norm);
            *slot = Wheel {
                position: [px, py],
                drive_direction: [dx, dy],
                radius: wheel.radius,
            };
            // d . (v + w x p) with w x p = wz (-py, px).
            let r = wheel.radius;
            *row = [dx / r, dy / r, (dy * px - dx * py) / r];
            let j = Vector3::from(*row);
            jtj += j * j.transpose();
        }
        // A relative determinant test: scale-free, so a small base is not called singular.
        let scale = jtj.diagonal().iter().product::<f64>();
        let inverse = match jtj.try_inverse() {
            Some(inv) if scale > 0.0 && jtj.determinant().abs() > 1e-9 * scale => inv,
            _ => return Err(LayoutError::Singular),
        };
        for (row, col) in layout
            .jacobian
            .iter()
            .zip(layout.pinv.iter_mut())
            .take(count)
        {
            *col = (inverse * Vector3::from(*row)).into();
        }
        Ok(layout)
    }

    /// `count` identical wheels spaced evenly around the centre, the first on the base's +X
    /// axis, each `distance` m from the centre, driving tangentially (counter-clockwise), of
    /// radius `radius` m.
    ///
    /// # Errors
    /// As [`new`](WheelLayout::new) for too few or too many wheels, or a non-positive radius
    /// or distance.
    pub fn symmetric(count: usize, distance: f64, radius: f64) -> Result<Self, LayoutError> {
        if count > MAX_WHEELS {
            return Err(LayoutError::TooManyWheels {
                count,
                max: MAX_WHEELS,
            });
        }
        let mut wheels = [Wheel::default(); MAX_WHEELS];
        for (i, wheel) in wheels.iter_mut().enumerate().take(count) {
            let azimuth = i as f64 * core::f64::consts::TAU / count as f64;
            let (s, c) = azimuth.sin_cos();
            *wheel = Wheel {
                position: [distance * c, distance * s],
                drive_direction: [-s, c],
                radius,
            };
        }
        Self::new(wheels.get(..count).unwrap_or(&[]))
    }

    /// Three wheels at 120 degrees (see [`symmetric`](WheelLayout::symmetric)): the default
    /// layout, since BMM1's is not published.
    ///
    /// # Errors
    /// As [`symmetric`](WheelLayout::symmetric).
    pub fn three_wheel(distance: f64, radius: f64) -> Result<Self, LayoutError> {
        Self::symmetric(3, distance, radius)
    }

    /// The wheels, normalised, in configuration order.
    pub fn wheels(&self) -> &[Wheel] {
        self.wheels.get(..self.count).unwrap_or(&[])
    }

    /// How many wheels.
    pub fn len(&self) -> usize {
        self.count
    }

    /// Always false: a layout has at least three wheels.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// Wheel speeds (rad/s) for a body twist in the base frame, written into `out` in
    /// configuration order. Writes `min(out.len(), len())` values.
    pub fn wheel_speeds(&self, twist: &Twist2, out: &mut [f64]) {
        for (row, speed) in self.jacobian.iter().take(self.count).zip(out.iter_mut()) {
            *speed = row[0] * twist.vx + row[1] * twist.vy + row[2] * twist.wz;
        }
    }

    /// The least-squares body twist (base frame) for measured wheel speeds (rad/s), by the
    /// pseudo-inverse. Missing speeds count as zero.
    pub fn twist_from_wheel_speeds(&self, speeds: &[f64]) -> Twist2 {
        let mut t = [0.0; 3];
        for (col, &speed) in self.pinv.iter().take(self.count).zip(speeds) {
            for (acc, c) in t.iter_mut().zip(col) {
                *acc += c * speed;
            }
        }
        Twist2::new(t[0], t[1], t[2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn three_wheel_round_trip_and_pure_rotation() {
        let layout = WheelLayout::three_wheel(0.3, 0.1).unwrap();
        let twist = Twist2::new(0.4, -0.2, 0.7);
        let mut speeds = [0.0; 3];
        layout.wheel_speeds(&twist, &mut speeds);
        let back = layout.twist_from_wheel_speeds(&speeds);
        assert!((back.vx - 0.4).abs() < 1e-12);
        assert!((back.vy + 0.2).abs() < 1e-12);
        assert!((back.wz - 0.7).abs() < 1e-12);
        // A pure rotation turns every tangential wheel at w * distance / radius.
        layout.wheel_speeds(&Twist2::new(0.0, 0.0, 1.0), &mut speeds);
        for s in speeds {
            assert!((s - 3.0).abs() < 1e-12, "{s}");
        }
        // Forward motion: the first wheel (on +X, driving along +Y) does not turn.
        layout.wheel_speeds(&Twist2::new(1.0, 0.0, 0.0), &mut speeds);
        assert!(speeds[0].abs() < 1e-12);
    }

    #[test]
    fn least_squares_averages_disagreeing_wheels() {
        let wheels: Vec<Wheel> = (0..4)
            .map(|i| {
                let a = i as f64 * core::f64::consts::FRAC_PI_2;
                Wheel {
                    position: [0.25 * a.cos(), 0.25 * a.sin()],
                    drive_direction: [-a.sin(), a.cos()],
                    radius: 0.05,
                }
            })
            .collect();
        let layout = WheelLayout::new(&wheels).unwrap();
        let mut speeds = [0.0; 4];
        layout.wheel_speeds(&Twist2::new(0.0, 0.0, 0.5), &mut speeds);
        speeds[0] += 0.4; // one wheel slips
        let twist = layout.twist_from_wheel_speeds(&speeds);
        assert!((twist.wz - (0.5 + 0.4 * 0.05 / 0.25 / 4.0)).abs() < 1e-12);
    }

    #[test]
    fn bad_layouts_name_their_fault() {
        assert_eq!(
            WheelLayout::new(&[Wheel::default(); 2]),
            Err(LayoutError::TooFewWheels { count: 2 })
        );
        assert!(matches!(
            WheelLayout::three_wheel(0.3, -1.0),
            Err(LayoutError::BadRadius { index: 0, .. })
        ));
        let parallel = [Wheel {
            position: [0.0, 0.0],
            drive_direction: [1.0, 0.0],
            radius: 0.1,
        }; 3];
        assert_eq!(WheelLayout::new(&parallel), Err(LayoutError::Singular));
        assert_eq!(
            WheelLayout::three_wheel(0.0, 0.1),
            Err(LayoutError::Singular)
        );
    }
}
