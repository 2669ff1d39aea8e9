//! The Falcon's delta kinematics (`docs/protocols/haptics.md` §1.2, "Kinematics and force mapping"): Stamper's
//! 3-leg parallel manipulator with libnifalcon's geometry, written from the geometry, not
//! from libnifalcon's code.
//!
//! Everything here is in the **device frame** `d` (libnifalcon's): metres, origin at the centre
//! of the three leg bases, `x` to the user's right, `y` up, `z` out of the device toward the
//! user (the tip sits near `z = 0.11 m`). Angles are the motor (upper arm) angles θ1 of the
//! three legs, radians; leg `i` is driven by motor `i` and read by encoder `i`.
//!
//! Leg `i` sits at azimuth φᵢ = {π/2, −π/6, −5π/6} + π/12 about `z`. In its own coordinates
//! `u = −r + cos φ x + sin φ y`, `v = −s − sin φ x + cos φ y`, `w = z` a tip at `(u, v, w)`
//! satisfies, with the upper arm at θ:
//!
//! `(u + c − a cos θ)² + (w − a sin θ)² = (b sin θ₃ + d + e)²`, where `cos θ₃ = (v + f)/b`
//!
//! (the parallelogram of length `b` tilts by θ₃ out of the arm's plane; `c`, `d`, `e` are
//! joint offsets). [`inverse`] solves it per leg in closed form; [`forward`] solves the three
//! together by Newton's method; [`jacobian`] is `∂p/∂θ` by implicit differentiation, and
//! [`torques`] is `τ = Jᵀ F`.

use nalgebra::{Matrix3, Vector3};

/// Upper arm length `a`, m.
pub const A: f64 = 0.060;
/// Parallelogram length `b`, m.
pub const B: f64 = 0.1025;
/// Offset `c`, m.
pub const C: f64 = 0.01443;
/// Offset `d`, m.
pub const D: f64 = 0.01125;
/// Offset `e`, m.
pub const E: f64 = 0.01125;
/// Offset `f`, m.
pub const F: f64 = -0.025;
/// Leg base radius `r`, m.
pub const R: f64 = 0.0400;
/// Leg base offset `s`, m.
pub const S: f64 = -0.02309;

/// Encoder counts to arm angle: `((0.01425 π)/(320·4)) / ((π·0.110)/360)` degrees per count
/// (320 slots, quadrature, 14.25 mm shaft on a 110 mm drum; `docs/protocols/haptics.md` §1.2), ≈ 0.0364°.
pub const DEGREES_PER_COUNT: f64 = (0.01425 / (320.0 * 4.0)) / (0.110 / 360.0);
/// The arm angle at encoder count 0 once homed, degrees.
pub const ANGLE_AT_ZERO_DEG: f64 = 35.0;
/// libnifalcon's gain from joint torque (N·m) to motor command units: `motor = −τ · 10000`.
pub const MOTOR_GAIN: f64 = 10_000.0;
/// libnifalcon's torque bound, N·m: beyond it all three torques are scaled down together.
pub const MAX_TORQUE: f64 = 30.0;
/// The nominal workspace centre in the device frame, m (where libnifalcon's examples centre
/// their scenes; a ±4 cm cube about it is reachable).
pub const WORKSPACE_CENTER: Vector3<f64> = Vector3::new(0.0, 0.0, 0.11);

/// The legs' azimuths about the device `z` axis, radians.
pub fn leg_azimuths() -> [f64; 3] {
    use core::f64::consts::PI;
    [
        PI / 2.0 + PI / 12.0,
        -PI / 6.0 + PI / 12.0,
        -5.0 * PI / 6.0 + PI / 12.0,
    ]
}

/// Encoder count to arm angle, radians.
pub fn encoder_to_angle(count: i16) -> f64 {
    (f64::from(count) * DEGREES_PER_COUNT + ANGLE_AT_ZERO_DEG).to_radians()
}

/// Arm angle (radians) to the nearest encoder count, saturated to `i16`.
pub fn angle_to_encoder(angle: f64) -> i16 {
    let counts = ((angle.to_degrees() - ANGLE_AT_ZERO_DEG) / DEGREES_PER_COUNT).round();
    saturate_i16(counts)
}

/// Rounds and saturates to `i16` (NaN gives 0).
pub fn saturate_i16(value: f64) -> i16 {
    if value.is_nan() {
        0
    } else {
        // In range after the clamp, so the cast is exact.
        value
            .round()
            .clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
    }
}

/// Why a position or angle set has no kinematic solution.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum KinematicsError {
    /// The position lies outside what leg `leg` can reach.
    #[error("position ({x:.4}, {y:.4}, {z:.4}) m is out of reach of leg {leg}")]
    Unreachable {
        /// Which leg (0–2).
        leg: usize,
        /// Device-frame x, m.
        x: f64,
        /// Device-frame y, m.
        y: f64,
        /// Device-frame z, m.
        z: f64,
    },
    /// Newton's method found no position for these angles.
    #[error("no tip position found for arm angles ({0:.4}, {1:.4}, {2:.4}) rad")]
    NoSolution(f64, f64, f64),
    /// The mechanism is singular here (the Jacobian cannot be inverted).
    #[error("the mechanism is singular at this pose")]
    Singular,
}

/// Leg-local coordinates `(u, v, w)` of a device-frame point.
fn leg_coordinates(phi: f64, p: &Vector3<f64>) -> (f64, f64, f64) {
    let (sin, cos) = phi.sin_cos();
    (-R + cos * p.x + sin * p.y, -S - sin * p.x + cos * p.y, p.z)
}

/// The constraint of one leg, `g = (u + c − a cos θ)² + (w − a sin θ)² − ρ(v)²`, with its
/// gradient in `p` (device frame) and its derivative in θ. `None` when `|v + f| ≥ b`.
fn leg_constraint(phi: f64, p: &Vector3<f64>, theta: f64) -> Option<(f64, Vector3<f64>, f64)> {
    let (u, v, w) = leg_coordinates(phi, p);
    let q = (v + F) / B;
    let root = (1.0 - q * q).sqrt();
    if root.is_nan() || root <= 1e-9 {
        return None;
    }
    let rho = B * root + D + E;
    let (sin_t, cos_t) = theta.sin_cos();
    let du = u + C - A * cos_t;
    let dw = w - A * sin_t;
    let g = du * du + dw * dw - rho * rho;
    // dρ/dv = b · d(sqrt(1 − q²))/dv = −q / root.
    let drho_dv = -q / root;
    let dg_du = 2.0 * du;
    let dg_dv = -2.0 * rho * drho_dv;
    let dg_dw = 2.0 * dw;
    let (sin_p, cos_p) = phi.sin_cos();
    // u = −r + cos φ x + sin φ y, v = −s − sin φ x + cos φ y, w = z.
    let grad = Vector3::new(
        dg_du * cos_p - dg_dv * sin_p,
        dg_du * sin_p + dg_dv * cos_p,
        dg_dw,
    );
    let dg_dtheta = 2.0 * du * A * sin_t - 2.0 * dw * A * cos_t;
    Some((g, grad, dg_dtheta))
}

/// Inverse kinematics: the three arm angles (radians) that put the tip at `p` (device frame,
/// m). Takes the branch of the real Falcon (elbows out).
///
/// # Errors
/// [`KinematicsError::Unreachable`] naming the leg that cannot reach `p`.
pub fn inverse(p: &Vector3<f64>) -> Result<[f64; 3], KinematicsError> {
    let mut angles = [0.0; 3];
    for (leg, (phi, angle)) in leg_azimuths().iter().zip(angles.iter_mut()).enumerate() {
        let unreachable = KinematicsError::Unreachable {
            leg,
            x: p.x,
            y: p.y,
            z: p.z,
        };
        let (u, v, w) = leg_coordinates(*phi, p);
        let q = (v + F) / B;
        if q.is_nan() || q.abs() >= 1.0 {
            return Err(unreachable);
        }
        let rho = B * (1.0 - q * q).sqrt() + D + E;
        // (u + c) cos θ + w sin θ = K / 2a, with K as below.
        let k = u * u + w * w + 2.0 * C * u + A * A + C * C - rho * rho;
        let radius = (u + C).hypot(w);
        let cos_arg = k / (2.0 * A * radius);
        if cos_arg.is_nan() || cos_arg.abs() > 1.0 {
            return Err(unreachable);
        }
        *angle = w.atan2(u + C) - cos_arg.acos();
    }
    Ok(angles)
}

/// The constraint values and their `p` and θ derivatives for all three legs.
fn constraints(
    p: &Vector3<f64>,
    theta: &[f64; 3],
) -> Option<(Vector3<f64>, Matrix3<f64>, Vector3<f64>)> {
    let phis = leg_azimuths();
    let [l0, l1, l2] = [0usize, 1, 2].map(|i| {
        let phi = phis.get(i).copied().unwrap_or(0.0);
        let t = theta.get(i).copied().unwrap_or(0.0);
        leg_constraint(phi, p, t)
    });
    let ((g0, r0, t0), (g1, r1, t1), (g2, r2, t2)) = (l0?, l1?, l2?);
    let g = Vector3::new(g0, g1, g2);
    let gp = Matrix3::from_rows(&[r0.transpose(), r1.transpose(), r2.transpose()]);
    let gt = Vector3::new(t0, t1, t2);
    Some((g, gp, gt))
}

/// Forward kinematics from a starting guess (for example the previous solution): the tip
/// position (device frame, m) for arm angles `theta` (radians).
///
/// # Errors
/// [`KinematicsError::NoSolution`] when Newton's method does not converge.
pub fn forward_from(
    theta: &[f64; 3],
    guess: &Vector3<f64>,
) -> Result<Vector3<f64>, KinematicsError> {
    let fail = KinematicsError::NoSolution(theta[0], theta[1], theta[2]);
    let mut p = *guess;
    for _ in 0..50 {
        let Some((g, gp, _)) = constraints(&p, theta) else {
            return Err(fail);
        };
        let Some(step) = gp.lu().solve(&g) else {
            return Err(fail);
        };
        // Bounded steps keep a far guess from jumping to the mirror solution.
        let norm = step.norm();
        let step = if norm > 0.02 {
            step * (0.02 / norm)
        } else {
            step
        };
        p -= step;
        if step.norm() < 1e-12 {
            break;
        }
    }
    match constraints(&p, theta) {
        Some((g, _, _)) if g.amax() < 1e-12 && p.iter().all(|v| v.is_finite()) => Ok(p),
        _ => Err(fail),
    }
}

/// Forward kinematics: the tip position (device frame, m) for arm angles `theta` (radians),
/// solved from the workspace centre.
///
/// # Errors
/// [`KinematicsError::NoSolution`] when Newton's method does not converge.
pub fn forward(theta: &[f64; 3]) -> Result<Vector3<f64>, KinematicsError> {
    forward_from(theta, &WORKSPACE_CENTER)
}

/// The Jacobian `J = ∂p/∂θ` at tip position `p` (device frame): column `i` is the tip's
/// velocity (m/s) per rad/s of arm `i`.
///
/// # Errors
/// [`KinematicsError::Unreachable`] or [`KinematicsError::Singular`].
pub fn jacobian(p: &Vector3<f64>) -> Result<Matrix3<f64>, KinematicsError> {
    let theta = inverse(p)?;
    let (_, gp, gt) = constraints(p, &theta).ok_or(KinematicsError::Singular)?;
    // g(p, θ) = 0 ⇒ G_p dp + diag(G_θ) dθ = 0 ⇒ dp = −G_p⁻¹ diag(G_θ) dθ.
    let inv = gp.try_inverse().ok_or(KinematicsError::Singular)?;
    let j = -inv * Matrix3::from_diagonal(&gt);
    if j.iter().all(|v| v.is_finite()) {
        Ok(j)
    } else {
        Err(KinematicsError::Singular)
    }
}

/// Joint torques (N·m) rendering the tip force `force` (device frame, N) at `p`: `τ = Jᵀ F`.
///
/// # Errors
/// As [`jacobian`].
pub fn torques(p: &Vector3<f64>, force: &Vector3<f64>) -> Result<Vector3<f64>, KinematicsError> {
    Ok(jacobian(p)?.transpose() * force)
}

/// The tip force (device frame, N) that joint torques `tau` (N·m) render at `p`:
/// `F = J⁻ᵀ τ` (for the emulator).
///
/// # Errors
/// As [`jacobian`].
pub fn force_from_torques(
    p: &Vector3<f64>,
    tau: &Vector3<f64>,
) -> Result<Vector3<f64>, KinematicsError> {
    let jt = jacobian(p)?.transpose();
    jt.lu().solve(tau).ok_or(KinematicsError::Singular)
}

/// Motor command units for joint torques `tau` (N·m): libnifalcon's `−τ · 10000`, with all
/// three scaled down together when one exceeds [`MAX_TORQUE`] or would not fit an `i16`
/// (direction kept), then saturated to `i16` (`docs/protocols/haptics.md` §1.2: libnifalcon does not clamp and
/// the value wraps).
pub fn motor_commands(tau: &Vector3<f64>) -> [i16; 3] {
    let limit = MAX_TORQUE.min(f64::from(i16::MAX) / MOTOR_GAIN);
    let largest = tau.amax();
    let scale = if largest.is_finite() && largest > limit {
        limit / largest
    } else {
        1.0
    };
    let mut out = [0i16; 3];
    for (o, t) in out.iter_mut().zip(tau.iter()) {
        *o = saturate_i16(-t * scale * MOTOR_GAIN);
    }
    out
}

/// Joint torques (N·m) a motor command applies: the inverse of [`motor_commands`] (for the
/// emulator).
pub fn torques_from_motor(motor: &[i16; 3]) -> Vector3<f64> {
    Vector3::new(
        -f64::from(motor[0]) / MOTOR_GAIN,
        -f64::from(motor[1]) / MOTOR_GAIN,
        -f64::from(motor[2]) / MOTOR_GAIN,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centre_round_trips() {
        let theta = inverse(&WORKSPACE_CENTER).unwrap();
        assert!((theta[0] - theta[1]).abs() < 1e-12);
        let p = forward(&theta).unwrap();
        assert!((p - WORKSPACE_CENTER).norm() < 1e-9);
    }
}
