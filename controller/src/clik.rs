//! Closed-loop inverse kinematics of the whole body, the paper's Eq. 7 (`docs/controller.md` §4):
//!
//! `q_dot = J+ [ p_dot_d + K_P e_p ; L^-1 (L^T w_d + K_o e_o) ]`
//!
//! with `e_p = p_d - p` and the orientation error of Siciliano and Caccavale, for
//! `R = [n s a]` and `R_d = [n_d s_d a_d]`:
//! `e_o = 1/2 (n x n_d + s x s_d + a x a_d)`,
//! `L = -1/2 (S(n_d) S(n) + S(s_d) S(s) + S(a_d) S(a))`, so that
//! `e_o_dot = L^T w_d - L w` and Eq. 7 gives `e_o_dot = -K_o e_o`.
//!
//! Everything is in the world frame `s` (m, rad, m/s, rad/s); `q = [x, y, theta, q1..q7]`
//! (see [`crate::kinematics`]).
//!
//! # Orientation errors beyond 90 degrees
//! For an error of angle `theta` about the unit axis `r` (`R_d R^T = Rot(r, theta)`),
//! `e_o = sin(theta) r` and `L r = cos(theta) r`; `det L = cos(theta) cos^2(theta / 2)`. So `L`
//! is singular at 90 degrees, and beyond it Eq. 7 drives the error to 180 degrees, where
//! `e_o = 0` again. While `cos(theta) >= `[`L_MIN_COS`] Eq. 7 is used exactly; beyond, the
//! feedback along `r` is held at the value Eq. 7 has at the threshold, `K_o tan(theta_min)`,
//! with `r` taken from the quaternion of `R_d R^T` (defined up to and at 180 degrees), so the
//! feedback is continuous in the error, always turns toward the target and never stalls; the
//! feed-forward is passed as `w_d` there. (The paper, like Caccavale et al., uses `e_o` for
//! small errors only; after clutched engagement the error starts at zero.)
//!
//! # Pseudo-inverse
//! `J+` comes from [`crate::svd`]: a one-sided Jacobi SVD of `J^T`, fixed-size and
//! allocation-free, which [`Clik::step`] warm-starts from the previous cycle's basis. Small
//! singular values are dropped or damped per [`Pseudoinverse`].
//!
//! # Limits
//! [`Clik::step`] never exceeds a limit of [`ClikLimits`]:
//! 1. joint speeds, base planar speed and yaw rate: the free part of `q_dot` is scaled down
//!    uniformly by the smallest ratio (direction kept, reported as `velocity_scale`);
//! 2. base acceleration: the base gets its rates as a twist in its own frame `b` and limits
//!    how fast that twist changes, so a planar rate or yaw rate whose base-frame twist would
//!    change by more than the acceleration times `dt` since the previous cycle is fixed at the
//!    reachable rate nearest along the change;
//! 3. arm positions: a joint that would leave `[min + margin, max - margin]` is fixed at the
//!    rate that reaches the bound exactly (a joint already outside may only move inward).
//!
//! Fixed components are removed from the Jacobian (their contribution moved to the right-hand
//! side) and the task is solved again for the rest, so the arm makes up for a saturated joint
//! or a slowly accelerating base; at most [`MAX_SOLVES`] solves a cycle, then whatever is still
//! violated is clamped component by component.

use nalgebra::{Matrix3, Rotation3, SMatrix, SVector, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};
use tandem_hal::config::InvalidConfig;
use tandem_hal::{BaseLimits, JointLimits, LWR4_LIMITS};

use crate::kinematics::{ARM_DOF, BASE_DOF, WHOLE_BODY_DOF, WholeBody, split};
use crate::svd::IDENTITY_6;
pub use crate::svd::{JacobiSvd, MAX_SWEEPS, Pseudoinverse, pseudo_inverse_solve};

/// The smallest `cos(theta)` of the orientation error for which Eq. 7 is used as printed
/// (theta about 78 degrees); beyond, see the module documentation.
pub const L_MIN_COS: f64 = 0.2;

/// The most pseudo-inverse solves in one [`Clik::step`] (one plus the re-solves after joints
/// are fixed at a limit).
pub const MAX_SOLVES: usize = 4;

/// Cycles between cold starts of the SVD in [`Clik::step`] (about a minute at 1 kHz).
const COLD_START_PERIOD: u32 = 1 << 16;

/// Gains and options of the CLIK.
///
/// In TOML: `position_gain = 20.0`, `orientation_gain = 20.0`,
/// `joint_position_margin = 0.0175`, `pseudoinverse = { kind = "truncated", .. }`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct ClikConfig {
    /// `K_P`, 1/s: the position error decays as `exp(-K_P t)`. Stable in discrete time while
    /// `K_P dt < 2`; the default 20 is 0.02 at 1 kHz.
    pub position_gain: f64,
    /// `K_o`, 1/s: the orientation error decays as `exp(-K_o t)`; same bound as `K_P`.
    pub orientation_gain: f64,
    /// How `J+` treats small singular values.
    pub pseudoinverse: Pseudoinverse,
    /// Kept inside each arm joint's position limit, rad (default 1 degree).
    pub joint_position_margin: f64,
    /// Gain (1/s) of the secondary task that pulls the arm toward `rest_posture` in the null
    /// space of the TCP task: `q_dot += (I - J+ J) k (q_rest - q)` on the arm joints. It never
    /// moves the TCP (to first order) and 0 is the paper's Eq. 7 exactly; without it the
    /// minimum-norm solution lets the redundant joints drift, and a camera yawed for a minute
    /// winds A1 into its limit (about half of every base turn goes to A1).
    pub posture_gain: f64,
    /// The arm posture the secondary task pulls toward, rad (default: elbow up, the simulated
    /// LWR's start).
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub rest_posture: [f64; ARM_DOF],
}

impl Default for ClikConfig {
    fn default() -> Self {
        ClikConfig {
            position_gain: 20.0,
            orientation_gain: 20.0,
            pseudoinverse: Pseudoinverse::default(),
            joint_position_margin: 0.0175,
            posture_gain: 1.0,
            rest_posture: [
                0.0,
                core::f64::consts::FRAC_PI_6,
                0.0,
                -core::f64::consts::FRAC_PI_2,
                0.0,
                core::f64::consts::FRAC_PI_3,
                0.0,
            ],
        }
    }
}

impl ClikConfig {
    /// Checks every value: positive gains, a valid pseudo-inverse, a non-negative margin.
    ///
    /// # Errors
    /// [`InvalidConfig`] with the key relative to this struct, e.g. `pseudoinverse.damping`.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        use tandem_hal::config::{
            bounds as b, each_within, non_negative_at_most, positive_at_most,
        };
        positive_at_most(
            "position_gain",
            self.position_gain,
            b::GAIN,
            "1/s",
            "K_P (Eq. 7)",
        )?;
        positive_at_most(
            "orientation_gain",
            self.orientation_gain,
            b::GAIN,
            "1/s",
            "K_o (Eq. 7)",
        )?;
        self.pseudoinverse
            .validate()
            .map_err(|e| e.within("pseudoinverse"))?;
        non_negative_at_most(
            "joint_position_margin",
            self.joint_position_margin,
            core::f64::consts::PI,
            "rad",
            "a joint's margin",
        )?;
        non_negative_at_most(
            "posture_gain",
            self.posture_gain,
            b::GAIN,
            "1/s",
            "the null-space pull",
        )?;
        each_within(
            "rest_posture",
            &self.rest_posture,
            b::ANGLE,
            "rad",
            "a joint position",
        )
    }
}

/// The limits the CLIK keeps to.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClikLimits {
    /// Base speed and acceleration: the planar speed `|(x_dot, y_dot)|` (m/s, the same in the
    /// world and base frames), `|theta_dot|` (rad/s), and the change per cycle of the twist in
    /// the base frame (m/s^2, rad/s^2; see [`crate::kinematics::base_twist`]).
    pub base: BaseLimits,
    /// Arm joint positions (rad) and speeds (rad/s); torques are not used.
    pub arm: JointLimits<ARM_DOF>,
}

impl ClikLimits {
    /// The LWR 4+ data-sheet limits ([`LWR4_LIMITS`]) with the given base.
    pub fn lwr4(base: BaseLimits) -> Self {
        ClikLimits {
            base,
            arm: LWR4_LIMITS,
        }
    }
}

/// The CLIK target: the desired TCP pose and velocity in the world `s`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClikTarget {
    /// `T_r^s` desired (m).
    pub pose: nalgebra::Isometry3<f64>,
    /// `p_dot_d`, m/s, world frame.
    pub linear_velocity: Vector3<f64>,
    /// `w_d`, rad/s, world frame.
    pub angular_velocity: Vector3<f64>,
}

impl ClikTarget {
    /// A target standing still at `pose`.
    pub fn at(pose: nalgebra::Isometry3<f64>) -> Self {
        ClikTarget {
            pose,
            linear_velocity: Vector3::zeros(),
            angular_velocity: Vector3::zeros(),
        }
    }
}

/// The outcome of one [`Clik::step`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClikSolution {
    /// Joint rates `[x_dot, y_dot, theta_dot, q1_dot..q7_dot]` (m/s, m/s, rad/s, rad/s), world
    /// frame for the base; within every limit.
    pub qdot: [f64; WHOLE_BODY_DOF],
    /// `q + q_dot dt`: the next joint positions to command (m, rad).
    pub q_next: [f64; WHOLE_BODY_DOF],
    /// The TCP pose `T_r^s` at `q` (before the step).
    pub tcp: nalgebra::Isometry3<f64>,
    /// `e_p = p_d - p` at `q`, m, world frame.
    pub position_error: Vector3<f64>,
    /// `e_o` at `q` (dimensionless, `sin(angle) axis`), world frame.
    pub orientation_error: Vector3<f64>,
    /// The uniform factor the free rates were scaled by to meet the speed limits (1 =
    /// unscaled).
    pub velocity_scale: f64,
    /// Bit `i` set: component `i` of `q` (3..=9 for the arm joints A1..A6) is held at a
    /// position limit this cycle.
    pub saturated: u16,
    /// Singular values the pseudo-inverse used (for `Damped`: the numerical rank).
    pub rank: usize,
    /// The smallest singular value used (for `Damped`: the smallest of all).
    pub smallest_singular_value: f64,
    /// Pseudo-inverse solves this cycle, 1 to [`MAX_SOLVES`] (more than one when a limit fixed
    /// some rates and the task was solved again; 0 for a bad `dt`).
    pub solves: usize,
}

/// One joint-velocity solution for a TCP twist, without the position and acceleration limits
/// (see [`Clik::solve_velocity`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VelocitySolution {
    /// Joint rates `[x_dot, y_dot, theta_dot, q1_dot..q7_dot]` (m/s, m/s, rad/s, rad/s).
    pub qdot: [f64; WHOLE_BODY_DOF],
    /// The TCP pose `T_r^s` at `q`.
    pub tcp: nalgebra::Isometry3<f64>,
    /// The uniform factor applied to meet the speed limits (1 = unscaled).
    pub velocity_scale: f64,
    /// Singular values used.
    pub rank: usize,
    /// The smallest singular value used.
    pub smallest_singular_value: f64,
}

/// The orientation error `e_o` and the matrix `L` of Eq. 7 for the rotation `r` (present) and
/// `r_d` (desired), both in the world frame: `e_o = 1/2 (n x n_d + s x s_d + a x a_d)`,
/// `L = -1/2 (S(n_d) S(n) + S(s_d) S(s) + S(a_d) S(a))`. `L = I` when `r == r_d`.
pub fn orientation_error(r: &Matrix3<f64>, r_d: &Matrix3<f64>) -> (Vector3<f64>, Matrix3<f64>) {
    let mut e_o = Vector3::zeros();
    let mut sum = Matrix3::zeros();
    for (c, c_d) in r.column_iter().zip(r_d.column_iter()) {
        let c = c.into_owned();
        let c_d = c_d.into_owned();
        e_o += c.cross(&c_d);
        sum += c_d.cross_matrix() * c.cross_matrix();
    }
    (0.5 * e_o, -0.5 * sum)
}

/// The angular part of Eq. 7, `L^-1 (L^T w_d + K_o e_o)`, with the large-error continuation
/// of the module documentation.
fn angular_command(
    r: &Matrix3<f64>,
    r_d: &Matrix3<f64>,
    e_o: &Vector3<f64>,
    l: &Matrix3<f64>,
    w_d: &Vector3<f64>,
    gain: f64,
) -> Vector3<f64> {
    // cos(theta) = (tr(R^T R_d) - 1) / 2, and tr(R^T R_d) = n.n_d + s.s_d + a.a_d.
    let trace: f64 = r
        .column_iter()
        .zip(r_d.column_iter())
        .map(|(c, c_d)| c.dot(&c_d))
        .sum();
    let cos_theta = 0.5 * (trace - 1.0);
    if cos_theta >= L_MIN_COS {
        let rhs = l.transpose() * w_d + gain * e_o;
        // det L >= L_MIN_COS (1 + L_MIN_COS) / 2 here, so the LU solve succeeds; the fallback
        // only guards against a non-rotation input.
        return l.lu().solve(&rhs).unwrap_or(w_d + gain * e_o);
    }
    let error = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
        r_d * r.transpose(),
    ));
    match error.axis() {
        Some(axis) => {
            let tan_min = (1.0 - L_MIN_COS * L_MIN_COS).sqrt() / L_MIN_COS;
            w_d + gain * tan_min * axis.into_inner()
        }
        None => w_d + gain * e_o,
    }
}

/// What [`Clik::limited_solve`] found.
struct Solved {
    qdot: [f64; WHOLE_BODY_DOF],
    scale: f64,
    saturated: u16,
    rank: usize,
    smallest: f64,
    solves: usize,
}

/// Which limit groups of `q_dot` are fixed this cycle: `(x_dot, y_dot)` together, then one per
/// remaining component.
#[derive(Clone, Copy)]
struct Fixed {
    fixed: [bool; WHOLE_BODY_DOF],
    rate: [f64; WHOLE_BODY_DOF],
}

/// The factor that brings the components of `qdot` not in `fixed` within the speed limits.
fn speed_scale(
    qdot: &[f64; WHOLE_BODY_DOF],
    fixed: &[bool; WHOLE_BODY_DOF],
    limits: &ClikLimits,
) -> f64 {
    let ([xd, yd, td], arm) = split(qdot);
    let ([fx, _, ft], arm_fixed) = split_flags(fixed);
    let mut scale = 1.0_f64;
    let mut limit = |value: f64, max: f64| {
        if value > max {
            // A non-positive or NaN limit stops the joint: the ratio is taken as zero.
            let ratio = max / value;
            scale = scale.min(if ratio.is_finite() && ratio > 0.0 {
                ratio
            } else {
                0.0
            });
        }
    };
    if !fx {
        limit(xd.hypot(yd), limits.base.max_linear_speed);
    }
    if !ft {
        limit(td.abs(), limits.base.max_angular_speed);
    }
    for ((v, f), max) in arm.iter().zip(&arm_fixed).zip(&limits.arm.max_velocity) {
        if !f {
            limit(v.abs(), *max);
        }
    }
    scale
}

fn split_flags(f: &[bool; WHOLE_BODY_DOF]) -> ([bool; BASE_DOF], [bool; ARM_DOF]) {
    let [a, b, c, d, e, g, h, i, j, k] = *f;
    ([a, b, c], [d, e, g, h, i, j, k])
}

/// The rates that keep arm joint `q` (rad) inside `[lo, hi]` over `dt`, or moving toward it
/// when it is already outside: `(min rate, max rate)`, rad/s, an interval containing 0.
fn position_rate_bounds(q: f64, lo: f64, hi: f64, dt: f64) -> (f64, f64) {
    ((lo.min(q) - q) / dt, (hi.max(q) - q) / dt)
}

/// `value` brought into `[lo, hi]` without `f64::clamp`'s panic on a bad interval.
fn clamp(value: f64, lo: f64, hi: f64) -> f64 {
    value.max(lo).min(hi)
}

/// The closed-loop inverse kinematics of the whole body (Eq. 7) with its limits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Clik {
    config: ClikConfig,
    body: WholeBody,
    limits: ClikLimits,
    previous_qdot: [f64; WHOLE_BODY_DOF],
    /// The heading `theta` (rad) the previous rates were computed at: the base receives its
    /// rates as a twist in its own frame and limits the change of that twist.
    previous_heading: f64,
    /// Cycles since the SVD bases were last reset to the identity.
    warm_cycles: u32,
    /// The SVD bases of the previous cycle's solves, by solve: the Jacobian changes little in
    /// 1 ms and the same joints tend to stay fixed, so starting solve `k` from the basis of the
    /// previous cycle's solve `k` saves most Jacobi sweeps.
    bases: [[[f64; 6]; 6]; MAX_SOLVES],
}

impl Clik {
    /// A CLIK for `body` with `config` (validate it first) and `limits`, at rest.
    pub fn new(config: ClikConfig, body: WholeBody, limits: ClikLimits) -> Self {
        Clik {
            config,
            body,
            limits,
            previous_qdot: [0.0; WHOLE_BODY_DOF],
            previous_heading: 0.0,
            warm_cycles: 0,
            bases: [IDENTITY_6; MAX_SOLVES],
        }
    }

    /// Forgets the previous rates (the base acceleration limit then starts from rest); call
    /// on engagement.
    pub fn reset(&mut self) {
        self.previous_qdot = [0.0; WHOLE_BODY_DOF];
        self.previous_heading = 0.0;
        self.warm_cycles = 0;
        self.bases = [IDENTITY_6; MAX_SOLVES];
    }

    /// The previous base rates `[x_dot, y_dot, theta_dot]` as world rates at heading `theta`
    /// that give the base the same twist in its own frame: the previous planar rate turned by
    /// the heading change. The acceleration limit applies relative to these, so the twist
    /// the base receives changes no faster than it allows (`docs/controller.md` §4: base rates go to the
    /// base as a twist in the base frame; a base limits the change of that twist).
    fn base_reference(&self, theta: f64) -> [f64; BASE_DOF] {
        let ([px, py, pt], _) = split(&self.previous_qdot);
        let turn = theta - self.previous_heading;
        if !turn.is_finite() {
            return [px, py, pt];
        }
        let (s, c) = turn.sin_cos();
        [c * px - s * py, s * px + c * py, pt]
    }

    /// The whole-body kinematics.
    pub fn body(&self) -> &WholeBody {
        &self.body
    }

    /// The gains and options.
    pub fn config(&self) -> &ClikConfig {
        &self.config
    }

    /// The limits.
    pub fn limits(&self) -> &ClikLimits {
        &self.limits
    }

    /// The rates of the previous step (m/s, rad/s, world frame), zero after
    /// [`reset`](Self::reset).
    pub fn previous_qdot(&self) -> &[f64; WHOLE_BODY_DOF] {
        &self.previous_qdot
    }

    /// One CLIK cycle (Eq. 7) at joint positions `q` toward `target` over `dt` seconds, within
    /// every limit (module documentation, "Limits"). Remembers the rates for the next cycle's
    /// acceleration limit. A non-positive or non-finite `dt` holds the arm and keeps the base's
    /// twist. Never allocates, never panics.
    pub fn step(
        &mut self,
        q: &[f64; WHOLE_BODY_DOF],
        target: &ClikTarget,
        dt: f64,
    ) -> ClikSolution {
        let (tcp, jac) = self.body.jacobian_frame(q);
        let position_error = target.pose.translation.vector - tcp.translation;
        let r_d = target.pose.rotation.to_rotation_matrix().into_inner();
        let (e_o, l) = orientation_error(&tcp.rotation, &r_d);
        let v = target.linear_velocity + self.config.position_gain * position_error;
        let w = angular_command(
            &tcp.rotation,
            &r_d,
            &e_o,
            &l,
            &target.angular_velocity,
            self.config.orientation_gain,
        );
        let x = Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z);

        let mut solution = ClikSolution {
            qdot: [0.0; WHOLE_BODY_DOF],
            q_next: *q,
            tcp: tcp.to_isometry(),
            position_error,
            orientation_error: e_o,
            velocity_scale: 0.0,
            saturated: 0,
            rank: 0,
            smallest_singular_value: 0.0,
            solves: 0,
        };
        let ([_, _, theta], _) = split(q);
        let reference = self.base_reference(theta);
        if !(dt.is_finite() && dt > 0.0) {
            solution.qdot = crate::kinematics::join(reference, [0.0; ARM_DOF]);
            self.previous_qdot = solution.qdot;
            if theta.is_finite() {
                self.previous_heading = theta;
            }
            return solution;
        }

        // Rounding makes the accumulated bases drift from orthogonality by a random walk of
        // 1e-16 a rotation; a cold start now and then keeps that out of reach.
        self.warm_cycles = self.warm_cycles.wrapping_add(1);
        if self.warm_cycles >= COLD_START_PERIOD {
            self.warm_cycles = 0;
            self.bases = [IDENTITY_6; MAX_SOLVES];
        }
        let solved = self.limited_solve(q, &jac, &x, dt, &reference);
        solution.qdot = solved.qdot;
        solution.velocity_scale = solved.scale;
        solution.saturated = solved.saturated;
        solution.rank = solved.rank;
        solution.smallest_singular_value = solved.smallest;
        solution.solves = solved.solves;

        let margin = self.config.joint_position_margin;
        for (k, ((next, &qk), &rate)) in solution
            .q_next
            .iter_mut()
            .zip(q)
            .zip(&solution.qdot)
            .enumerate()
        {
            *next = qk + rate * dt;
            if let Some(arm_index) = k.checked_sub(BASE_DOF) {
                // Rounding of `q + ((bound - q) / dt) dt` must not step past the bound.
                let (lo, hi) = self.limits.arm.bounds(arm_index);
                *next = clamp(*next, (lo + margin).min(qk), (hi - margin).max(qk));
            }
        }
        self.previous_qdot = solution.qdot;
        if theta.is_finite() {
            self.previous_heading = theta;
        }
        solution
    }

    /// Eq. 7's right-hand side `x` solved with the limits; returns
    /// `(q_dot, velocity scale, saturated bits, rank, smallest singular value)`.
    fn limited_solve(
        &mut self,
        q: &[f64; WHOLE_BODY_DOF],
        jac: &SMatrix<f64, 6, WHOLE_BODY_DOF>,
        x: &Vector6<f64>,
        dt: f64,
        reference: &[f64; BASE_DOF],
    ) -> Solved {
        let limits = self.limits;
        let margin = self.config.joint_position_margin;
        let [px, py, pt] = *reference;
        let max_dv = limits.base.max_linear_acceleration * dt;
        let max_dw = limits.base.max_angular_acceleration * dt;
        let mut fixed = Fixed {
            fixed: [false; WHOLE_BODY_DOF],
            rate: [0.0; WHOLE_BODY_DOF],
        };
        let mut qdot = [0.0; WHOLE_BODY_DOF];
        let mut scale = 1.0;
        let mut saturated = 0u16;
        let mut rank = 0;
        let mut smallest = 0.0;

        let mut solves = 0;
        for basis in &mut self.bases {
            solves += 1;
            // Fixed components leave the Jacobian; their motion moves to the right-hand side.
            let mut masked = *jac;
            let mut fixed_rates = SVector::<f64, WHOLE_BODY_DOF>::zeros();
            for ((mut column, &f), (slot, &rate)) in masked
                .column_iter_mut()
                .zip(&fixed.fixed)
                .zip(fixed_rates.iter_mut().zip(&fixed.rate))
            {
                if f {
                    column.fill(0.0);
                    *slot = rate;
                }
            }
            let residual = x - jac * fixed_rates;
            let svd = JacobiSvd::warm(&masked, basis);
            // A non-finite state must not poison the next cycles' warm starts.
            *basis = if svd.basis().iter().flatten().all(|v| v.is_finite()) {
                *svd.basis()
            } else {
                IDENTITY_6
            };
            let (mut free, r, s) = svd.solve(&residual, &self.config.pseudoinverse);
            if self.config.posture_gain > 0.0 {
                // The secondary task, projected into the null space of the (masked) task:
                // (I - J+ J) z, with z zero on the base and on fixed joints.
                let mut z = SVector::<f64, WHOLE_BODY_DOF>::zeros();
                for (((zk, &f), &qk), &rest) in z
                    .iter_mut()
                    .zip(&fixed.fixed)
                    .zip(q)
                    .skip(BASE_DOF)
                    .zip(&self.config.rest_posture)
                {
                    if !f {
                        *zk = self.config.posture_gain * (rest - qk);
                    }
                }
                let (back, _, _) = svd.solve(&(masked * z), &self.config.pseudoinverse);
                free += z - back;
            }
            rank = r;
            smallest = s;
            for ((out, &f), (&rate, &solved)) in qdot
                .iter_mut()
                .zip(&fixed.fixed)
                .zip(fixed.rate.iter().zip(free.iter()))
            {
                *out = if f { rate } else { solved };
            }
            scale = speed_scale(&qdot, &fixed.fixed, &limits);
            for (out, &f) in qdot.iter_mut().zip(&fixed.fixed) {
                if !f {
                    *out *= scale;
                }
            }

            let mut changed = false;
            let [xd, yd, td, ..] = qdot;
            let [fx, fy, ft, ..] = &mut fixed.fixed;
            let [rx, ry, rt, ..] = &mut fixed.rate;
            if !*fx {
                let (dx, dy) = (xd - px, yd - py);
                let change = dx.hypot(dy);
                if change > max_dv {
                    // The nearest reachable rate along the change; between two rates within
                    // the speed limit, so within it too.
                    let k = if change > 0.0 {
                        max_dv.max(0.0) / change
                    } else {
                        0.0
                    };
                    (*rx, *ry) = (px + k * dx, py + k * dy);
                    (*fx, *fy) = (true, true);
                    changed = true;
                }
            }
            if !*ft {
                let change = td - pt;
                if change.abs() > max_dw {
                    *rt = pt + clamp(change, -max_dw.max(0.0), max_dw.max(0.0));
                    *ft = true;
                    changed = true;
                }
            }
            for (arm_index, ((f, rate), (&qk, &vk))) in fixed
                .fixed
                .iter_mut()
                .zip(fixed.rate.iter_mut())
                .zip(q.iter().zip(&qdot))
                .skip(BASE_DOF)
                .enumerate()
            {
                if *f {
                    continue;
                }
                let (lo, hi) = limits.arm.bounds(arm_index);
                let (min_rate, max_rate) = position_rate_bounds(qk, lo + margin, hi - margin, dt);
                if vk > max_rate || vk < min_rate {
                    *rate = clamp(vk, min_rate, max_rate);
                    *f = true;
                    saturated |= 1 << (arm_index + BASE_DOF);
                    changed = true;
                }
            }
            if !changed {
                break;
            }
            // Fixed rates found on the last allowed solve take effect without a re-solve.
            for ((out, &f), &rate) in qdot.iter_mut().zip(&fixed.fixed).zip(&fixed.rate) {
                if f {
                    *out = rate;
                }
            }
        }
        self.enforce(&mut qdot, q, dt, reference, &mut scale);
        Solved {
            qdot,
            scale,
            saturated,
            rank,
            smallest,
            solves,
        }
    }

    /// The last line of defence: every limit component by component (a no-op but for
    /// rounding when the solve loop finished), and a controlled stop on non-finite rates.
    fn enforce(
        &self,
        qdot: &mut [f64; WHOLE_BODY_DOF],
        q: &[f64; WHOLE_BODY_DOF],
        dt: f64,
        reference: &[f64; BASE_DOF],
        scale: &mut f64,
    ) {
        let limits = &self.limits;
        let margin = self.config.joint_position_margin;
        let [px, py, pt] = *reference;
        if !qdot.iter().all(|v| v.is_finite()) {
            // Decelerate the base as fast as allowed, stop the arm.
            let speed = px.hypot(py);
            let k = if speed > 0.0 {
                (1.0 - limits.base.max_linear_acceleration * dt / speed).max(0.0)
            } else {
                0.0
            };
            let wt = pt.signum() * (pt.abs() - limits.base.max_angular_acceleration * dt).max(0.0);
            *qdot = crate::kinematics::join([k * px, k * py, wt], [0.0; ARM_DOF]);
            *scale = 0.0;
            if !qdot.iter().all(|v| v.is_finite()) {
                *qdot = [0.0; WHOLE_BODY_DOF];
            }
            return;
        }
        let [xd, yd, td, ..] = qdot;
        let speed = xd.hypot(*yd);
        if speed > limits.base.max_linear_speed {
            let k = (limits.base.max_linear_speed / speed).max(0.0);
            *xd *= k;
            *yd *= k;
        }
        let max_dv = (limits.base.max_linear_acceleration * dt).max(0.0);
        let (dx, dy) = (*xd - px, *yd - py);
        let change = dx.hypot(dy);
        if change > max_dv {
            let k = max_dv / change;
            (*xd, *yd) = (px + k * dx, py + k * dy);
        }
        let max_w = limits.base.max_angular_speed.max(0.0);
        *td = clamp(*td, -max_w, max_w);
        let max_dw = (limits.base.max_angular_acceleration * dt).max(0.0);
        *td = pt + clamp(*td - pt, -max_dw, max_dw);
        for (arm_index, (v, &qk)) in qdot.iter_mut().zip(q).skip(BASE_DOF).enumerate() {
            let (lo, hi) = limits.arm.bounds(arm_index);
            let max_v = limits
                .arm
                .max_velocity
                .get(arm_index)
                .copied()
                .unwrap_or(0.0)
                .max(0.0);
            let (min_rate, max_rate) = position_rate_bounds(qk, lo + margin, hi - margin, dt);
            *v = clamp(*v, min_rate.max(-max_v), max_rate.min(max_v));
        }
    }

    /// One pseudo-inverse solution `q_dot = J+ twist` at `q` for a TCP twist `[v; w]` (m/s,
    /// rad/s, world frame), scaled uniformly into the speed limits; position and acceleration
    /// limits are not applied (for `tandem kin ik` and inspection).
    pub fn solve_velocity(
        &self,
        q: &[f64; WHOLE_BODY_DOF],
        twist: &SVector<f64, 6>,
    ) -> VelocitySolution {
        let (tcp, jac) = self.body.jacobian_frame(q);
        let (solution, rank, smallest) =
            JacobiSvd::new(&jac).solve(twist, &self.config.pseudoinverse);
        let mut qdot = [0.0; WHOLE_BODY_DOF];
        for (out, v) in qdot.iter_mut().zip(solution.iter()) {
            *out = *v;
        }
        let scale = speed_scale(&qdot, &[false; WHOLE_BODY_DOF], &self.limits);
        for v in &mut qdot {
            *v *= scale;
        }
        VelocitySolution {
            qdot,
            tcp: tcp.to_isometry(),
            velocity_scale: scale,
            rank,
            smallest_singular_value: smallest,
        }
    }

    /// The arm-only variant of [`solve_velocity`](Self::solve_velocity): joint rates (rad/s)
    /// for a TCP twist `[v; w]` (m/s, rad/s) in the arm base frame `0`, scaled uniformly into
    /// the arm's speed limits. Returns `(q_dot, rank, smallest singular value, scale)`.
    pub fn solve_arm_velocity(
        &self,
        q_arm: &[f64; ARM_DOF],
        twist: &SVector<f64, 6>,
    ) -> ([f64; ARM_DOF], usize, f64, f64) {
        let (_, jac) = self.body.arm_jacobian_frame(q_arm);
        let (solution, rank, smallest) =
            JacobiSvd::new(&jac).solve(twist, &self.config.pseudoinverse);
        let mut qdot = [0.0; ARM_DOF];
        for (out, v) in qdot.iter_mut().zip(solution.iter()) {
            *out = *v;
        }
        let mut scale = 1.0_f64;
        for (v, max) in qdot.iter().zip(&self.limits.arm.max_velocity) {
            if v.abs() > *max {
                let ratio = max / v.abs();
                scale = scale.min(if ratio.is_finite() && ratio > 0.0 {
                    ratio
                } else {
                    0.0
                });
            }
        }
        for v in &mut qdot {
            *v *= scale;
        }
        (qdot, rank, smallest, scale)
    }
}
