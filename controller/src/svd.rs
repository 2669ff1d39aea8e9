//! The pseudo-inverse `J+` of the CLIK (`docs/controller.md` §4.2): a one-sided Jacobi
//! (Hestenes) SVD of `J^T` for a `6 x C` Jacobian ([`JacobiSvd`]).
//!
//! Fixed-size and allocation-free, so it runs inside the control cycle. From a cold start it is
//! about twice as fast as nalgebra's general SVD for 6x10, and warm-started from the previous
//! cycle's basis ([`JacobiSvd::warm`], as [`Clik::step`](crate::clik::Clik::step) does) it
//! needs two or three sweeps. It is also more accurate: nalgebra's SVD of some rank-deficient
//! 6x10 matrices is off by 1e-3 (`controller/tests/clik.rs`). Singular values below a threshold are dropped
//! (the paper's choice, [`Pseudoinverse::Truncated`]) or every one is damped
//! ([`Pseudoinverse::Damped`]).
//!
//! Units: the Jacobian's mixed units (rows `[v; w]`, m/s and rad/s per joint rate); the
//! solution is in joint rates (m/s or rad/s per component).

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};
use tandem_hal::config::InvalidConfig;

/// The most sweeps of the Jacobi SVD; a cold start on a 6x10 Jacobian converges in 5 to 7,
/// a warm start in 1 to 3.
pub const MAX_SWEEPS: usize = 16;

/// Two columns count as orthogonal when `|b_i . b_j| <= 1e-15 |b_i| |b_j|` (compared squared).
const ORTHOGONALITY_TOLERANCE_SQUARED: f64 = 1e-30;

/// A sweep with no coupling `|b_i . b_j| / (|b_i| |b_j|)` above 1e-8 ends the iteration (see
/// [`JacobiSvd::warm`]); compared squared.
const QUADRATIC_STOP_SQUARED: f64 = 1e-16;

/// The 15 column pairs of a Jacobi sweep over 6 columns, in the round-robin order: five rounds
/// of three disjoint pairs, which the processor can rotate in parallel (the cyclic-by-row order
/// chains every pair on the one before).
const PAIRS: [(usize, usize); 15] = [
    (0, 1),
    (2, 3),
    (4, 5),
    (0, 2),
    (1, 4),
    (3, 5),
    (0, 3),
    (1, 5),
    (2, 4),
    (0, 4),
    (1, 3),
    (2, 5),
    (0, 5),
    (1, 2),
    (3, 4),
];

/// The identity basis: a cold start.
pub(crate) const IDENTITY_6: [[f64; 6]; 6] = [
    [1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
    [0.0, 0.0, 0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 0.0, 0.0, 1.0, 0.0],
    [0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
];

/// How the pseudo-inverse treats small singular values.
///
/// In TOML: `pseudoinverse = { kind = "truncated", min_singular_value = 1e-3 }` or
/// `pseudoinverse = { kind = "damped", damping = 0.05 }`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Pseudoinverse {
    /// Singular values at or below `min_singular_value` are removed (the paper's choice):
    /// `J+ x = sum_{sigma_i > min} v_i (u_i . x) / sigma_i`.
    Truncated {
        /// The smallest singular value kept, in the Jacobian's mixed units (m or 1 per rad).
        min_singular_value: f64,
    },
    /// Damped least squares, `J^T (J J^T + lambda^2 I)^-1`:
    /// `J+ x = sum_i v_i (u_i . x) sigma_i / (sigma_i^2 + lambda^2)`.
    Damped {
        /// `lambda`, in the Jacobian's units.
        damping: f64,
    },
}

impl Default for Pseudoinverse {
    fn default() -> Self {
        Pseudoinverse::Truncated {
            min_singular_value: 1e-3,
        }
    }
}

impl Pseudoinverse {
    /// Checks the threshold or damping is positive.
    ///
    /// # Errors
    /// [`InvalidConfig`] at `min_singular_value` or `damping`.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        match *self {
            Pseudoinverse::Truncated { min_singular_value } => {
                tandem_hal::config::positive_at_most(
                    "min_singular_value",
                    min_singular_value,
                    crate::config::MAX_SINGULAR_VALUE,
                    "",
                    "a Jacobian's singular value",
                )
            }
            Pseudoinverse::Damped { damping } => tandem_hal::config::positive_at_most(
                "damping",
                damping,
                crate::config::MAX_SINGULAR_VALUE,
                "",
                "a Jacobian's singular value",
            ),
        }
    }
}

/// A one-sided Jacobi (Hestenes) SVD of `J^T` for a `6 x C` Jacobian `J`.
///
/// The 6 columns of `B = J^T W` (each of length `C`) are orthogonalised by plane rotations,
/// accumulated in the orthogonal 6x6 `W`. At convergence `b_i = sigma_i u_i`, so
/// `J = W Sigma U^T` and `J+ x = sum_i b_i (w_i . x) / sigma_i^2`. Fixed-size, no
/// allocation; at most [`MAX_SWEEPS`] sweeps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JacobiSvd<const C: usize> {
    b: [[f64; C]; 6],
    w: [[f64; 6]; 6],
    sigma: [f64; 6],
    sweeps: usize,
}

/// `a . b` with four partial sums: a single running sum is one long chain of dependent
/// additions, and the dot products are most of the Jacobi SVD's time.
fn dot<const N: usize>(a: &[f64; N], b: &[f64; N]) -> f64 {
    let mut partial = [0.0; 4];
    let mut chunks_a = a.chunks_exact(4);
    let mut chunks_b = b.chunks_exact(4);
    for (ca, cb) in (&mut chunks_a).zip(&mut chunks_b) {
        for ((p, x), y) in partial.iter_mut().zip(ca).zip(cb) {
            *p += x * y;
        }
    }
    let tail: f64 = chunks_a
        .remainder()
        .iter()
        .zip(chunks_b.remainder())
        .map(|(x, y)| x * y)
        .sum();
    let [p0, p1, p2, p3] = partial;
    ((p0 + p1) + (p2 + p3)) + tail
}

fn rotate<const N: usize>(a: &mut [f64; N], b: &mut [f64; N], c: f64, s: f64) {
    for (x, y) in a.iter_mut().zip(b.iter_mut()) {
        let (xi, yi) = (*x, *y);
        *x = c * xi - s * yi;
        *y = s * xi + c * yi;
    }
}

/// Mutable references to elements `i < j` of `items`.
fn pair_mut<T>(items: &mut [T], i: usize, j: usize) -> Option<(&mut T, &mut T)> {
    let (low, high) = items.split_at_mut_checked(j)?;
    Some((low.get_mut(i)?, high.first_mut()?))
}

impl<const C: usize> JacobiSvd<C> {
    /// The SVD of `j`, from the identity basis.
    pub fn new(j: &SMatrix<f64, 6, C>) -> Self {
        Self::warm(j, &IDENTITY_6)
    }

    /// The SVD of `j`, starting from the orthogonal basis `w0` (columns; e.g. the
    /// [`basis`](Self::basis) of the previous cycle, which leaves little to rotate).
    pub fn warm(j: &SMatrix<f64, 6, C>, w0: &[[f64; 6]; 6]) -> Self {
        let mut b = [[0.0; C]; 6];
        for (b_i, w_i) in b.iter_mut().zip(w0) {
            for (slot, column) in b_i.iter_mut().zip(j.column_iter()) {
                *slot = column.iter().zip(w_i).map(|(x, y)| x * y).sum();
            }
        }
        let mut w = *w0;
        let mut norms = [0.0; 6];
        let mut sweeps = 0;
        while sweeps < MAX_SWEEPS {
            sweeps += 1;
            // Squared norms are carried through the rotations in closed form and refreshed
            // once a sweep, so rounding cannot accumulate.
            for (n, b_i) in norms.iter_mut().zip(&b) {
                *n = dot(b_i, b_i);
            }
            let mut rotated = false;
            let mut still_coupled = false;
            for &(i, j) in &PAIRS {
                let (Some((b_i, b_j)), Some((w_i, w_j)), Some((n_i, n_j))) = (
                    pair_mut(&mut b, i, j),
                    pair_mut(&mut w, i, j),
                    pair_mut(&mut norms, i, j),
                ) else {
                    continue;
                };
                let (alpha, beta) = (*n_i, *n_j);
                let gamma = dot(b_i, b_j);
                // Squared comparisons keep square roots off the critical path; a NaN skips the
                // pair.
                let coupling = gamma * gamma;
                let product = alpha * beta;
                let coupled = coupling > ORTHOGONALITY_TOLERANCE_SQUARED * product;
                if !coupled {
                    continue;
                }
                still_coupled |= coupling > QUADRATIC_STOP_SQUARED * product;
                // The rotation that zeroes the off-diagonal of [[alpha, gamma], [gamma, beta]]
                // (Golub and Van Loan's symmetric Schur 2x2, the smaller angle), written with
                // d = beta - alpha, g = 2 gamma, r = |(d, g)|, D = |d| + r:
                // tan = sign(d) g / D, and since D^2 + g^2 = 2 r D,
                // cos = D / sqrt(2 r D), sin = sign(d) g / sqrt(2 r D).
                let d = beta - alpha;
                let g = 2.0 * gamma;
                let sign = if d < 0.0 { -1.0 } else { 1.0 };
                let r = (d * d + g * g).sqrt();
                let big_d = d.abs() + r;
                let inv_h = 1.0 / (2.0 * r * big_d).sqrt();
                let c = big_d * inv_h;
                let s = sign * g * inv_h;
                let t = sign * g / big_d;
                rotate(b_i, b_j, c, s);
                rotate(w_i, w_j, c, s);
                *n_i = alpha - t * gamma;
                *n_j = beta + t * gamma;
                rotated = true;
            }
            // Convergence is quadratic: after a sweep whose couplings were all below 1e-8, the couplings left are of order its square, at the tolerance, so
            // the confirming sweep is skipped.
            if !rotated || !still_coupled {
                break;
            }
        }
        let mut sigma = [0.0; 6];
        for (s, b_i) in sigma.iter_mut().zip(&b) {
            *s = dot(b_i, b_i).sqrt();
        }
        JacobiSvd {
            b,
            w,
            sigma,
            sweeps,
        }
    }

    /// The singular values, largest first.
    pub fn singular_values(&self) -> [f64; 6] {
        let mut sorted = self.sigma;
        sorted.sort_unstable_by(|a, b| b.total_cmp(a));
        sorted
    }

    /// The sweeps used (a sweep with no rotation ends the iteration).
    pub fn sweeps(&self) -> usize {
        self.sweeps
    }

    /// The orthogonal basis `W` (columns, left singular vectors of `J` in no particular order),
    /// to warm-start the next decomposition.
    pub fn basis(&self) -> &[[f64; 6]; 6] {
        &self.w
    }

    /// `J+ x` with small singular values treated per `mode`; also the number of singular
    /// values used (for `Damped`: the numerical rank) and the smallest used (for `Damped`:
    /// the smallest of all; 0 when none is used).
    pub fn solve(
        &self,
        x: &SVector<f64, 6>,
        mode: &Pseudoinverse,
    ) -> (SVector<f64, C>, usize, f64) {
        let mut out = SVector::<f64, C>::zeros();
        let largest = self.sigma.iter().copied().fold(0.0, f64::max);
        let rank_tolerance = f64::EPSILON * (C.max(6) as f64) * largest;
        let mut rank = 0;
        let mut smallest = f64::INFINITY;
        for ((b_i, w_i), &sigma) in self.b.iter().zip(&self.w).zip(&self.sigma) {
            let projection: f64 = w_i.iter().zip(x.iter()).map(|(a, b)| a * b).sum();
            let factor = match *mode {
                Pseudoinverse::Truncated { min_singular_value } => {
                    let kept = sigma > min_singular_value;
                    if !kept {
                        continue;
                    }
                    rank += 1;
                    smallest = smallest.min(sigma);
                    projection / (sigma * sigma)
                }
                Pseudoinverse::Damped { damping } => {
                    if sigma > rank_tolerance {
                        rank += 1;
                    }
                    smallest = smallest.min(sigma);
                    let denominator = sigma * sigma + damping * damping;
                    let usable = denominator > 0.0;
                    if !usable {
                        continue;
                    }
                    projection / denominator
                }
            };
            for (o, b) in out.iter_mut().zip(b_i) {
                *o += factor * b;
            }
        }
        if !smallest.is_finite() {
            smallest = 0.0;
        }
        (out, rank, smallest)
    }
}

/// `J+ x` for a `6 x C` Jacobian, by [`JacobiSvd`]: the solution, the number of singular values
/// used and the smallest used (see [`JacobiSvd::solve`]).
pub fn pseudo_inverse_solve<const C: usize>(
    j: &SMatrix<f64, 6, C>,
    x: &SVector<f64, 6>,
    mode: &Pseudoinverse,
) -> (SVector<f64, C>, usize, f64) {
    JacobiSvd::new(j).solve(x, mode)
}
