//! Forward kinematics of the LWR 4+ for msrCartPos / cmdCartPos: the standard DH table of
//! `docs/protocols/fri.md` §4.1 (d = 0.3105, 0, 0.40, 0, 0.39, 0, 0.078 m; a = 0; alpha = +-pi/2), zero
//! pose straight up. This project's model: sign conventions of KUKA's own frames may differ.

use core::f64::consts::FRAC_PI_2;

const D: [f64; 7] = [0.3105, 0.0, 0.40, 0.0, 0.39, 0.0, 0.078];
const ALPHA: [f64; 7] = [
    FRAC_PI_2, -FRAC_PI_2, -FRAC_PI_2, FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, 0.0,
];

/// The flange frame in the robot base, m, as FRI's 3x4 row-major frame
/// `[r11 r12 r13 px r21 r22 r23 py r31 r32 r33 pz]` (`docs/protocols/fri.md` §1.5).
pub(super) fn flange_frame(q: &[f64; 7]) -> [f32; 12] {
    // Homogeneous transform, rotation r and translation p.
    let mut r = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let mut p = [0.0f64; 3];
    for ((&theta, &d), &alpha) in q.iter().zip(D.iter()).zip(ALPHA.iter()) {
        let (st, ct) = theta.sin_cos();
        let (sa, ca) = alpha.sin_cos();
        // Standard DH: Rz(theta) Tz(d) Tx(0) Rx(alpha).
        let a = [
            [ct, -st * ca, st * sa],
            [st, ct * ca, -ct * sa],
            [0.0, sa, ca],
        ];
        let t = [0.0, 0.0, d];
        let mut next = [[0.0; 3]; 3];
        for (row, r_row) in next.iter_mut().zip(r.iter()) {
            for (j, cell) in row.iter_mut().enumerate() {
                *cell = r_row
                    .iter()
                    .zip(a.iter())
                    .map(|(rk, ak)| rk * ak.get(j).copied().unwrap_or(0.0))
                    .sum();
            }
        }
        for (pi, r_row) in p.iter_mut().zip(r.iter()) {
            *pi += r_row.iter().zip(t.iter()).map(|(x, y)| x * y).sum::<f64>();
        }
        r = next;
    }
    let mut out = [0.0f32; 12];
    for (i, (r_row, pi)) in r.iter().zip(p.iter()).enumerate() {
        for (j, &v) in r_row.iter().enumerate() {
            if let Some(o) = out.get_mut(4 * i + j) {
                *o = v as f32;
            }
        }
        if let Some(o) = out.get_mut(4 * i + 3) {
            *o = *pi as f32;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    #![allow(clippy::indexing_slicing)]
    use super::*;

    #[test]
    fn the_zero_pose_points_straight_up() {
        let f = flange_frame(&[0.0; 7]);
        let expected = [
            1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.1785,
        ];
        for (a, b) in f.iter().zip(expected.iter()) {
            assert!((a - b).abs() < 1e-6, "{f:?}");
        }
    }

    #[test]
    fn bending_a2_tips_the_arm_over() {
        // A2 at +90 deg lays the arm flat: the flange ends 0.868 m from the A2 axis, at the
        // shoulder's height.
        let f = flange_frame(&[0.0, FRAC_PI_2, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let reach = (f[3].powi(2) + f[7].powi(2)).sqrt();
        assert!((reach - 0.868).abs() < 1e-5, "{f:?}");
        assert!((f[11] - 0.3105).abs() < 1e-5, "{f:?}");
    }
}
