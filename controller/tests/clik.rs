//! The CLIK of Eq. 7: the orientation error, the Jacobi SVD against nalgebra's, convergence to
//! reachable targets, and the limits it never exceeds whatever the target.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, Rotation3, SMatrix, SVector, Translation3,
    UnitQuaternion, Vector3,
};
use proptest::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tandem_controller::clik::{
    Clik, ClikConfig, ClikLimits, ClikTarget, MAX_SOLVES, Pseudoinverse, orientation_error,
};
use tandem_controller::kinematics::{
    ARM_DOF, WHOLE_BODY_DOF, WholeBody, WholeBodyConfig, base_twist, join,
};
use tandem_controller::svd::{JacobiSvd, pseudo_inverse_solve};
use tandem_hal::{BaseLimits, LWR4_LIMITS, Twist2};

const DT: f64 = 1e-3;

const BASE_LIMITS: BaseLimits = BaseLimits {
    max_linear_speed: 1.0,
    max_angular_speed: 1.0,
    max_linear_acceleration: 1.0,
    max_angular_acceleration: 2.0,
};

fn clik(pseudoinverse: Pseudoinverse) -> Clik {
    clik_with_posture(pseudoinverse, ClikConfig::default().posture_gain)
}

/// `posture_gain = 0` is the paper's Eq. 7 exactly.
fn clik_with_posture(pseudoinverse: Pseudoinverse, posture_gain: f64) -> Clik {
    let mut config = ClikConfig::default();
    config.pseudoinverse = pseudoinverse;
    config.posture_gain = posture_gain;
    config.validate().unwrap();
    Clik::new(
        config,
        WholeBody::from_config(&WholeBodyConfig::default()),
        ClikLimits::lwr4(BASE_LIMITS),
    )
}

fn damped() -> Pseudoinverse {
    Pseudoinverse::Damped { damping: 0.05 }
}

/// Arm joints drawn from the middle `fraction` of each joint's range.
fn random_arm(rng: &mut ChaCha8Rng, fraction: f64) -> [f64; ARM_DOF] {
    let mut q = [0.0; ARM_DOF];
    for (i, v) in q.iter_mut().enumerate() {
        let (lo, hi) = (LWR4_LIMITS.min_position[i], LWR4_LIMITS.max_position[i]);
        let (mid, half) = (0.5 * (lo + hi), 0.5 * (hi - lo) * fraction);
        *v = rng.random_range(mid - half..mid + half);
    }
    q
}

fn random_matrix<const C: usize>(rng: &mut ChaCha8Rng) -> SMatrix<f64, 6, C> {
    SMatrix::from_fn(|_, _| rng.random_range(-1.0..1.0))
}

fn random_vector<const N: usize>(rng: &mut ChaCha8Rng) -> SVector<f64, N> {
    SVector::from_fn(|_, _| rng.random_range(-1.0..1.0))
}

// ---------------------------------------------------------------------------------------------
// Orientation error

#[test]
fn equal_rotations_have_no_error_and_l_is_the_identity() {
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    for _ in 0..20 {
        let r = UnitQuaternion::from_euler_angles(
            rng.random_range(-3.0..3.0),
            rng.random_range(-1.5..1.5),
            rng.random_range(-3.0..3.0),
        )
        .to_rotation_matrix()
        .into_inner();
        let (e_o, l) = orientation_error(&r, &r);
        assert!(e_o.norm() < 1e-15);
        // -1/2 sum S(n) S(n) = -1/2 sum (n n^T - I) = -1/2 (I - 3 I) = I.
        assert!((l - Matrix3::identity()).norm() < 1e-14, "{l}");
    }
}

#[test]
fn a_small_rotation_gives_sin_angle_times_axis() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for _ in 0..20 {
        let r = UnitQuaternion::from_euler_angles(0.3, -0.4, 1.2);
        let axis = nalgebra::Unit::new_normalize(random_vector::<3>(&mut rng));
        let angle = rng.random_range(-0.3..0.3);
        // R_d = Rot(axis, angle) R: the error rotation is about a world axis.
        let r_d = UnitQuaternion::from_axis_angle(&axis, angle) * r;
        let (e_o, _) = orientation_error(
            &r.to_rotation_matrix().into_inner(),
            &r_d.to_rotation_matrix().into_inner(),
        );
        assert!((e_o - angle.sin() * axis.into_inner()).norm() < 1e-12);
    }
}

#[test]
fn l_has_cos_angle_along_the_axis_and_is_singular_at_90_degrees() {
    let axis = nalgebra::Unit::new_normalize(Vector3::new(0.2, -0.5, 0.8));
    for angle in [0.1, 0.7, 1.2, core::f64::consts::FRAC_PI_2, 2.0, 3.0] {
        let r = Rotation3::from_euler_angles(0.5, 0.1, -0.9);
        let r_d = Rotation3::from_axis_angle(&axis, angle) * r;
        let (e_o, l) = orientation_error(r.matrix(), r_d.matrix());
        assert!((e_o - angle.sin() * axis.into_inner()).norm() < 1e-12);
        assert!((l * axis.into_inner() - angle.cos() * axis.into_inner()).norm() < 1e-12);
        let expected_det = angle.cos() * (0.5 * angle).cos().powi(2);
        assert!((l.determinant() - expected_det).abs() < 1e-12);
    }
}

#[test]
fn l_is_the_sensitivity_of_the_error_to_the_angular_velocity() {
    // e_o_dot = L^T w_d - L w (Caccavale et al.): check -L w by a finite step of R.
    let r = Rotation3::from_euler_angles(0.5, 0.1, -0.9);
    let r_d = Rotation3::from_euler_angles(-0.2, 0.6, 0.4);
    let w = Vector3::new(0.3, -0.7, 0.2);
    let h = 1e-6;
    let (e0, l) = orientation_error(r.matrix(), r_d.matrix());
    let r_next = Rotation3::new(w * h) * r;
    let (e1, _) = orientation_error(r_next.matrix(), r_d.matrix());
    assert!(((e1 - e0) / h + l * w).norm() < 1e-5);
    let r_d_next = Rotation3::new(w * h) * r_d;
    let (e2, _) = orientation_error(r.matrix(), r_d_next.matrix());
    assert!(((e2 - e0) / h - l.transpose() * w).norm() < 1e-5);
}

// ---------------------------------------------------------------------------------------------
// Jacobi SVD

/// Singular values (largest first) and the truncated pseudo-inverse of `j` from nalgebra's
/// symmetric eigen-decomposition of `[[0, J], [J^T, 0]]`, whose eigenvalues are `+-sigma_i`
/// with eigenvectors `(u_i, +-v_i) / sqrt(2)`. Unlike `J J^T` it does not square the condition
/// number, and unlike nalgebra's SVD of a wide 6 x 10 matrix (off by up to 1e-3 on some
/// rank-deficient ones, 1e-4 for the tall transpose) it is reliable on rank-deficient input.
fn reference<const C: usize>(j: &SMatrix<f64, 6, C>, threshold: f64) -> (Vec<f64>, DMatrix<f64>) {
    let dynamic = DMatrix::from_column_slice(6, C, j.as_slice());
    let n = 6 + C;
    let mut augmented = DMatrix::<f64>::zeros(n, n);
    augmented.view_mut((0, 6), (6, C)).copy_from(&dynamic);
    augmented
        .view_mut((6, 0), (C, 6))
        .copy_from(&dynamic.transpose());
    let eigen = augmented.symmetric_eigen();
    let mut sigma: Vec<f64> = eigen.eigenvalues.iter().map(|l| l.max(0.0)).collect();
    sigma.sort_by(|a, b| b.total_cmp(a));
    sigma.truncate(6);
    let mut pinv = DMatrix::<f64>::zeros(C, 6);
    for (lambda, vector) in eigen
        .eigenvalues
        .iter()
        .zip(eigen.eigenvectors.column_iter())
    {
        if *lambda > threshold {
            let u = vector.rows(0, 6);
            let v = vector.rows(6, C);
            pinv += 2.0 * v * u.transpose() / *lambda;
        }
    }
    (sigma, pinv)
}

/// Checks the Jacobi SVD of `j` to 1e-9 against nalgebra ([`reference`], and for full-rank
/// `j` its SVD as well): singular values, truncated pseudo-inverse products, the Moore-Penrose
/// conditions, and the damped solution against `J^T (J J^T + lambda^2 I)^-1`.
fn assert_svd_matches<const C: usize>(
    j: &SMatrix<f64, 6, C>,
    rng: &mut ChaCha8Rng,
    full_rank: bool,
) {
    let ours = JacobiSvd::new(j);
    let sigma = ours.singular_values();
    let threshold = 1e-3;
    let (expected, pinv) = reference(j, threshold);
    for (a, b) in sigma.iter().zip(&expected) {
        assert!((a - b).abs() < 1e-9, "{sigma:?} vs {expected:?}");
    }
    if full_rank {
        let svd = DMatrix::from_column_slice(6, C, j.as_slice()).svd(true, true);
        let mut theirs: Vec<f64> = svd.singular_values.iter().copied().collect();
        theirs.sort_by(|a, b| b.total_cmp(a));
        for (a, b) in sigma.iter().zip(&theirs) {
            assert!((a - b).abs() < 1e-9, "{sigma:?} vs {theirs:?}");
        }
        let their_pinv = svd.pseudo_inverse(threshold).unwrap();
        assert!((&their_pinv - &pinv).norm() < 1e-9);
    }

    let mode = Pseudoinverse::Truncated {
        min_singular_value: threshold,
    };
    let kept = sigma.iter().filter(|s| **s > threshold).count();
    // The truncated pseudo-inverse as a matrix, column by column.
    let mut x_matrix = SMatrix::<f64, C, 6>::zeros();
    for (k, mut column) in x_matrix.column_iter_mut().enumerate() {
        let (solution, ..) = ours.solve(&SVector::<f64, 6>::ith(k, 1.0), &mode);
        column.copy_from(&solution);
    }
    if sigma.iter().all(|s| *s > 1e-6 || *s < 1e-12) {
        // Moore-Penrose: J X J = J, X J X = X, J X and X J symmetric.
        assert!((j * x_matrix * j - j).norm() < 1e-9);
        assert!((x_matrix * j * x_matrix - x_matrix).norm() < 1e-9);
        let jx = j * x_matrix;
        assert!((jx - jx.transpose()).norm() < 1e-9);
        let xj = x_matrix * j;
        assert!((xj - xj.transpose()).norm() < 1e-9);
    }
    for _ in 0..5 {
        let x = random_vector::<6>(rng);
        let (solution, rank, smallest) = ours.solve(&x, &mode);
        let expected_solution = &pinv * DVector::from_column_slice(x.as_slice());
        assert!(
            solution
                .iter()
                .zip(expected_solution.iter())
                .all(|(a, b)| (a - b).abs() < 1e-9)
        );
        assert!((solution - x_matrix * x).norm() < 1e-12);
        assert_eq!(rank, kept);
        if kept > 0 {
            assert!((smallest - sigma[kept - 1]).abs() < 1e-15);
        }
        let (same, ..) = pseudo_inverse_solve(j, &x, &mode);
        assert_eq!(same, solution);
        let lambda = 0.05;
        let dls = j.transpose()
            * (j * j.transpose() + lambda * lambda * SMatrix::<f64, 6, 6>::identity())
                .try_inverse()
                .unwrap()
            * x;
        let (damped, _, smallest) = ours.solve(&x, &Pseudoinverse::Damped { damping: lambda });
        assert!((damped - dls).norm() < 1e-9);
        assert!((smallest - sigma[5]).abs() < 1e-15);
    }
}

#[test]
fn jacobi_svd_matches_nalgebra_on_random_matrices() {
    let mut rng = ChaCha8Rng::seed_from_u64(20);
    for _ in 0..100 {
        let j = random_matrix::<10>(&mut rng);
        assert_svd_matches(&j, &mut rng, true);
        let j = random_matrix::<7>(&mut rng);
        assert_svd_matches(&j, &mut rng, true);
    }
}

#[test]
fn jacobi_svd_matches_nalgebra_on_rank_deficient_matrices() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    for rank in 0..6 {
        for _ in 0..20 {
            let mut j = SMatrix::<f64, 6, 10>::zeros();
            for _ in 0..rank {
                j += random_vector::<6>(&mut rng) * random_vector::<10>(&mut rng).transpose();
            }
            assert_svd_matches(&j, &mut rng, false);
            let svd = JacobiSvd::new(&j);
            let numerical_rank = svd.singular_values().iter().filter(|s| **s > 1e-9).count();
            assert_eq!(numerical_rank, rank);
        }
    }
    // Zeroed columns (joints held at a limit) and a zero row (a direction no joint moves).
    for _ in 0..20 {
        let mut j = random_matrix::<10>(&mut rng);
        j.column_mut(3).fill(0.0);
        j.column_mut(7).fill(0.0);
        assert_svd_matches(&j, &mut rng, true);
        j.row_mut(2).fill(0.0);
        assert_svd_matches(&j, &mut rng, false);
    }
}

#[test]
fn jacobi_svd_of_real_jacobians_matches_and_warm_starts_converge_fast() {
    let body = WholeBody::from_config(&WholeBodyConfig::default());
    let mut rng = ChaCha8Rng::seed_from_u64(22);
    for _ in 0..50 {
        let q = join([0.3, -0.2, 0.4], random_arm(&mut rng, 1.0));
        let (_, j) = body.jacobian(&q);
        assert_svd_matches(&j, &mut rng, true);
        let cold = JacobiSvd::new(&j);
        assert!(cold.sweeps() < 12, "{} sweeps", cold.sweeps());
        // One millisecond later at full joint speed.
        let mut q2 = q;
        for v in q2.iter_mut().skip(3) {
            *v += 2e-3;
        }
        let (_, j2) = body.jacobian(&q2);
        let warm = JacobiSvd::warm(&j2, cold.basis());
        let fresh = JacobiSvd::new(&j2);
        assert!(warm.sweeps() <= fresh.sweeps());
        for (a, b) in warm.singular_values().iter().zip(fresh.singular_values()) {
            assert!((a - b).abs() < 1e-12);
        }
    }
}

#[test]
fn the_arm_only_solution_reproduces_a_twist() {
    let clik = clik(Pseudoinverse::default());
    let q_arm = [0.3, 0.5, -0.2, -1.1, 0.4, 0.6, 0.1];
    let twist = SVector::<f64, 6>::new(0.01, -0.02, 0.03, 0.05, 0.0, -0.04);
    let (qdot, rank, smallest, scale) = clik.solve_arm_velocity(&q_arm, &twist);
    assert_eq!(rank, 6);
    assert!(smallest > 1e-3);
    assert_eq!(scale, 1.0);
    let (_, j) = clik.body().arm_jacobian(&q_arm);
    assert!((j * SVector::<f64, 7>::from(qdot) - twist).norm() < 1e-12);
    // A large twist is scaled into the joint speed limits, direction kept.
    let (fast, _, _, scale) = clik.solve_arm_velocity(&q_arm, &(twist * 1000.0));
    assert!(scale < 1.0);
    for (v, max) in fast.iter().zip(&LWR4_LIMITS.max_velocity) {
        assert!(v.abs() <= max * (1.0 + 1e-12));
    }
    assert!((j * SVector::<f64, 7>::from(fast) - twist * 1000.0 * scale).norm() < 1e-9);
}

#[test]
fn the_whole_body_velocity_solution_reproduces_a_twist() {
    let clik = clik(Pseudoinverse::default());
    let q = join([0.5, 0.2, 0.3], [0.3, 0.5, -0.2, -1.1, 0.4, 0.6, 0.1]);
    let twist = SVector::<f64, 6>::new(0.05, -0.02, 0.03, 0.0, 0.1, -0.04);
    let solution = clik.solve_velocity(&q, &twist);
    assert_eq!(solution.rank, 6);
    assert_eq!(solution.velocity_scale, 1.0);
    let (tcp, j) = clik.body().jacobian(&q);
    assert_eq!(solution.tcp, tcp);
    assert!((j * SVector::<f64, 10>::from(solution.qdot) - twist).norm() < 1e-12);
}

#[test]
fn step_realises_eq_7_exactly_when_no_limit_binds() {
    // J q_dot = [p_dot_d + K_P e_p; L^-1 (L^T w_d + K_o e_o)], computed here independently.
    let mut clik = clik(Pseudoinverse::default());
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let mut checked = 0;
    for _ in 0..50 {
        clik.reset();
        let q = join([0.1, -0.2, 0.3], random_arm(&mut rng, 0.8));
        let (tcp, j) = clik.body().jacobian(&q);
        let offset = random_vector::<3>(&mut rng) * 0.002;
        let turn = random_vector::<3>(&mut rng) * 0.002;
        let target = ClikTarget {
            pose: Isometry3::from_parts(
                Translation3::from(tcp.translation.vector + offset),
                UnitQuaternion::new(turn) * tcp.rotation,
            ),
            linear_velocity: random_vector::<3>(&mut rng) * 0.01,
            angular_velocity: random_vector::<3>(&mut rng) * 0.01,
        };
        let s = clik.step(&q, &target, DT);
        if s.velocity_scale < 1.0 || s.saturated != 0 {
            continue;
        }
        let r = tcp.rotation.to_rotation_matrix().into_inner();
        let r_d = target.pose.rotation.to_rotation_matrix().into_inner();
        let (e_o, l) = orientation_error(&r, &r_d);
        let v = target.linear_velocity + 20.0 * offset;
        let w = l.try_inverse().unwrap() * (l.transpose() * target.angular_velocity + 20.0 * e_o);
        let achieved = j * SVector::<f64, 10>::from(s.qdot);
        let expected = SVector::<f64, 6>::new(v.x, v.y, v.z, w.x, w.y, w.z);
        assert!(
            (achieved - expected).norm() < 1e-9,
            "{achieved} vs {expected}"
        );
        assert!((s.position_error - offset).norm() < 1e-12);
        checked += 1;
    }
    assert!(checked > 40, "{checked}");
}

// ---------------------------------------------------------------------------------------------
// Convergence

/// Runs the CLIK from `start` toward `target` until within 1 mm and 0.01 rad; the steps taken.
fn run_to(
    clik: &mut Clik,
    start: [f64; WHOLE_BODY_DOF],
    target: &Isometry3<f64>,
    max_steps: usize,
) -> Option<usize> {
    let target = ClikTarget::at(*target);
    let mut q = start;
    clik.reset();
    for step in 0..max_steps {
        let s = clik.step(&q, &target, DT);
        let angle = s.tcp.rotation.angle_to(&target.pose.rotation);
        if s.position_error.norm() < 1e-3 && angle < 0.01 {
            return Some(step);
        }
        q = s.q_next;
    }
    None
}

fn reaches_reachable_targets(pseudoinverse: Pseudoinverse, seed: u64) {
    let mut clik = clik(pseudoinverse);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut worst = 0;
    for case in 0..20 {
        let goal = join(
            [
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.5..0.5),
                rng.random_range(-1.0..1.0),
            ],
            random_arm(&mut rng, 0.8),
        );
        let target = clik.body().tcp(&goal);
        let mut start = goal;
        start[0] += rng.random_range(-0.3..0.3);
        start[1] += rng.random_range(-0.3..0.3);
        start[2] += rng.random_range(-0.5..0.5);
        for v in start.iter_mut().skip(3) {
            *v += rng.random_range(-0.4..0.4);
        }
        let steps = run_to(&mut clik, start, &target, 5000)
            .unwrap_or_else(|| panic!("case {case}: {goal:?} not reached from {start:?}"));
        worst = worst.max(steps);
    }
    assert!(worst > 0);
}

#[test]
fn reaches_reachable_targets_with_the_truncated_pseudo_inverse() {
    reaches_reachable_targets(Pseudoinverse::default(), 30);
}

#[test]
fn reaches_reachable_targets_with_the_damped_pseudo_inverse() {
    reaches_reachable_targets(damped(), 31);
}

#[test]
fn turns_the_right_way_for_errors_beyond_90_degrees() {
    // The base can yaw without bound, so a target turned by nearly 180 degrees about the
    // vertical is reachable; Eq. 7 taken as printed would stall at 180 degrees.
    for pseudoinverse in [Pseudoinverse::default(), damped()] {
        let mut clik = clik(pseudoinverse);
        for turn in [1.7, 2.5, 3.1, core::f64::consts::PI] {
            let start = join([0.0, 0.0, 0.0], [0.2, 0.6, 0.0, -1.2, 0.0, 0.5, 0.0]);
            let mut goal = start;
            goal[2] += turn;
            let target = clik.body().tcp(&goal);
            assert!(
                run_to(&mut clik, start, &target, 10_000).is_some(),
                "turn {turn}"
            );
        }
    }
}

#[test]
fn follows_a_moving_target_with_the_feed_forward() {
    let mut clik = clik(Pseudoinverse::default());
    let q0 = join([0.0; 3], [0.2, 0.6, 0.0, -1.2, 0.0, 0.5, 0.0]);
    let start = clik.body().tcp(&q0);
    let v = Vector3::new(0.05, 0.02, -0.01);
    let w = Vector3::new(0.0, 0.0, 0.1);
    let mut q = q0;
    let mut last_error = f64::INFINITY;
    for k in 0..2000 {
        let t = k as f64 * DT;
        let pose = Isometry3::from_parts(
            Translation3::from(start.translation.vector + v * t),
            UnitQuaternion::new(w * t) * start.rotation,
        );
        let target = ClikTarget {
            pose,
            linear_velocity: v,
            angular_velocity: w,
        };
        let s = clik.step(&q, &target, DT);
        q = s.q_next;
        last_error = s.position_error.norm() + s.orientation_error.norm();
    }
    // With the feed-forward the lag is first order in dt, not v / K.
    assert!(last_error < 1e-3, "{last_error}");
}

#[test]
fn a_bad_dt_or_state_neither_panics_nor_moves_the_arm() {
    let mut clik = clik(Pseudoinverse::default());
    let q = join([0.0; 3], [0.2, 0.6, 0.0, -1.2, 0.0, 0.5, 0.0]);
    let target = ClikTarget::at(Isometry3::translation(0.5, 0.0, 1.0));
    for dt in [0.0, -1e-3, f64::NAN, f64::INFINITY] {
        let s = clik.step(&q, &target, dt);
        assert_eq!(s.q_next, q);
        assert!(s.qdot.iter().all(|v| *v == 0.0));
    }
    let mut bad = q;
    bad[5] = f64::NAN;
    let s = clik.step(&bad, &target, DT);
    assert!(s.qdot.iter().all(|v| v.is_finite()));
    assert!(s.qdot.iter().skip(3).all(|v| *v == 0.0));
    let s = clik.step(
        &q,
        &ClikTarget::at(Isometry3::translation(f64::NAN, 0.0, 0.0)),
        DT,
    );
    assert!(s.qdot.iter().all(|v| v.is_finite()));
    // One bad cycle does not poison the next ones (the SVD warm start).
    let s = clik.step(&q, &target, DT);
    assert!(s.qdot.iter().skip(3).any(|v| *v != 0.0));
    assert_eq!(s.rank, 6);
}

// ---------------------------------------------------------------------------------------------
// Limits

#[test]
fn a_joint_outside_the_margin_only_moves_back_inward() {
    let mut clik = clik(Pseudoinverse::default());
    let margin = clik.config().joint_position_margin;
    // A2 just inside its hard limit, outside the margin band.
    let mut q = join([0.0; 3], [0.2, 0.6, 0.0, -1.2, 0.0, 0.5, 0.0]);
    q[4] = LWR4_LIMITS.max_position[1] - 0.3 * margin;
    // Ask for a pose that needs A2 further out.
    let mut further = q;
    further[4] = LWR4_LIMITS.max_position[1] + 0.3;
    let target = ClikTarget::at(clik.body().tcp(&further));
    for _ in 0..500 {
        let s = clik.step(&q, &target, DT);
        assert!(s.q_next[4] <= q[4] + 1e-15, "{} -> {}", q[4], s.q_next[4]);
        q = s.q_next;
    }
}

#[test]
fn a_saturated_joint_is_reported_and_the_rest_make_up_for_it() {
    // Without the posture task, which would pull A1 away from its limit by itself.
    let mut clik = clik_with_posture(Pseudoinverse::default(), 0.0);
    let margin = clik.config().joint_position_margin;
    let hi = LWR4_LIMITS.max_position[0] - margin;
    let mut q = join([0.0; 3], [hi - 1e-4, 0.6, 0.0, -1.2, 0.0, 0.5, 0.0]);
    // A small motion A1 would make most of, toward its limit.
    let mut goal = q;
    goal[3] += 0.02;
    let target = ClikTarget::at(clik.body().tcp(&goal));
    let mut saw_saturation = false;
    for _ in 0..3000 {
        let s = clik.step(&q, &target, DT);
        assert!(s.q_next[3] <= hi + 1e-15);
        saw_saturation |= s.saturated & (1 << 3) != 0;
        q = s.q_next;
    }
    assert!(saw_saturation);
    let tcp = clik.body().tcp(&q);
    assert!((tcp.translation.vector - target.pose.translation.vector).norm() < 1e-3);
}

#[test]
fn the_config_parses_from_toml_and_validates() {
    let config: ClikConfig = toml::from_str(
        "position_gain = 10.0\npseudoinverse = { kind = \"damped\", damping = 0.02 }",
    )
    .unwrap();
    assert_eq!(config.position_gain, 10.0);
    assert_eq!(config.orientation_gain, 20.0);
    assert_eq!(
        config.pseudoinverse,
        Pseudoinverse::Damped { damping: 0.02 }
    );
    config.validate().unwrap();
    let default: ClikConfig = toml::from_str("").unwrap();
    assert_eq!(default, ClikConfig::default());
    assert_eq!(
        default.pseudoinverse,
        Pseudoinverse::Truncated {
            min_singular_value: 1e-3
        }
    );
    assert_eq!(default.joint_position_margin, 0.0175);
    assert!(toml::from_str::<ClikConfig>("gain = 1.0").is_err());
    assert!(
        toml::from_str::<ClikConfig>("pseudoinverse = { kind = \"damped\", lambda = 1.0 }")
            .is_err()
    );

    let mut bad = ClikConfig::default();
    bad.pseudoinverse = Pseudoinverse::Damped { damping: -1.0 };
    assert_eq!(bad.validate().unwrap_err().key, "pseudoinverse.damping");
    let mut bad = ClikConfig::default();
    bad.position_gain = 0.0;
    assert_eq!(bad.validate().unwrap_err().key, "position_gain");
    let mut bad = ClikConfig::default();
    bad.joint_position_margin = f64::NAN;
    assert_eq!(bad.validate().unwrap_err().key, "joint_position_margin");
}

#[test]
fn a_long_drive_while_turning_keeps_the_base_limits() {
    // Far targets, so the base runs at full speed and turns at the same time: the twist the
    // base receives in its own frame changes no faster than it allows.
    let mut clik = clik(Pseudoinverse::default());
    let mut q = join([0.0; 3], [0.2, 0.6, 0.0, -1.2, 0.0, 0.5, 0.0]);
    let mut previous = Twist2::ZERO;
    let mut fastest = 0.0_f64;
    for k in 0..4000 {
        let side = if k < 2000 { 1.0 } else { -1.0 };
        let target = ClikTarget::at(Isometry3::from_parts(
            Translation3::new(4.0 * side, 3.0, 1.2),
            UnitQuaternion::from_euler_angles(0.0, 1.5, 2.5 * side),
        ));
        let s = clik.step(&q, &target, DT);
        let twist = base_twist(q[2], &[s.qdot[0], s.qdot[1], s.qdot[2]]);
        let dv = (twist.vx - previous.vx).hypot(twist.vy - previous.vy);
        assert!(dv <= BASE_LIMITS.max_linear_acceleration * DT * (1.0 + 1e-9) + 1e-15);
        assert!(
            (twist.wz - previous.wz).abs()
                <= BASE_LIMITS.max_angular_acceleration * DT * (1.0 + 1e-9) + 1e-15
        );
        assert!(twist.linear_speed() <= BASE_LIMITS.max_linear_speed * (1.0 + 1e-12));
        assert!(twist.wz.abs() <= BASE_LIMITS.max_angular_speed * (1.0 + 1e-12));
        fastest = fastest.max(twist.linear_speed());
        previous = twist;
        q = s.q_next;
    }
    assert!(fastest > 0.9, "{fastest}");
}

fn proptest_config() -> ProptestConfig {
    ProptestConfig {
        cases: 48,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x0c11_c5e7),
        ..ProptestConfig::default()
    }
}

/// A start: base anywhere, arm joints anywhere inside the hard limits (some outside the
/// margin band).
fn start_strategy() -> impl Strategy<Value = [f64; WHOLE_BODY_DOF]> {
    (
        (-3.0..3.0f64, -3.0..3.0f64, -4.0..4.0f64),
        proptest::array::uniform7(0.0..1.0f64),
    )
        .prop_map(|((x, y, theta), fractions)| {
            let mut arm = [0.0; ARM_DOF];
            for (i, (v, f)) in arm.iter_mut().zip(fractions).enumerate() {
                let (lo, hi) = (LWR4_LIMITS.min_position[i], LWR4_LIMITS.max_position[i]);
                *v = lo + f * (hi - lo);
            }
            join([x, y, theta], arm)
        })
}

/// Targets anywhere, reachable or not (up to 3 m high, 6 m away), with velocities.
fn target_strategy() -> impl Strategy<Value = ClikTarget> {
    (
        (-6.0..6.0f64, -6.0..6.0f64, -1.0..3.0f64),
        (-3.2..3.2f64, -1.6..1.6f64, -3.2..3.2f64),
        (-2.0..2.0f64, -2.0..2.0f64, -2.0..2.0f64),
        (-2.0..2.0f64, -2.0..2.0f64, -2.0..2.0f64),
    )
        .prop_map(|(p, r, v, w)| ClikTarget {
            pose: Isometry3::from_parts(
                Translation3::new(p.0, p.1, p.2),
                UnitQuaternion::from_euler_angles(r.0, r.1, r.2),
            ),
            linear_velocity: Vector3::new(v.0, v.1, v.2),
            angular_velocity: Vector3::new(w.0, w.1, w.2),
        })
}

proptest! {
    #![proptest_config(proptest_config())]

    #[test]
    fn no_limit_is_ever_exceeded(
        start in start_strategy(),
        targets in proptest::collection::vec(target_strategy(), 1..4),
        damped_option in any::<bool>(),
        steps in 50usize..300,
    ) {
        let mut clik = clik(if damped_option { damped() } else { Pseudoinverse::default() });
        let margin = clik.config().joint_position_margin;
        let mut q = start;
        let mut previous_twist = Twist2::ZERO;
        for (k, target) in (0..steps).zip(targets.iter().cycle().flat_map(|t| std::iter::repeat_n(t, 80))) {
            let s = clik.step(&q, target, DT);
            let speed = s.qdot[0].hypot(s.qdot[1]);
            prop_assert!(speed <= BASE_LIMITS.max_linear_speed * (1.0 + 1e-12), "step {k}: speed {speed}");
            prop_assert!(s.qdot[2].abs() <= BASE_LIMITS.max_angular_speed * (1.0 + 1e-12));
            // The base limits the change of the twist in its own frame.
            let twist = base_twist(q[2], &[s.qdot[0], s.qdot[1], s.qdot[2]]);
            let dv = (twist.vx - previous_twist.vx).hypot(twist.vy - previous_twist.vy);
            prop_assert!(dv <= BASE_LIMITS.max_linear_acceleration * DT * (1.0 + 1e-9) + 1e-15, "step {k}: dv {dv}");
            let dw = (twist.wz - previous_twist.wz).abs();
            prop_assert!(dw <= BASE_LIMITS.max_angular_acceleration * DT * (1.0 + 1e-9), "step {k}: dw {dw}");
            for i in 0..ARM_DOF {
                let (qi, next, rate) = (q[3 + i], s.q_next[3 + i], s.qdot[3 + i]);
                prop_assert!(rate.abs() <= LWR4_LIMITS.max_velocity[i] * (1.0 + 1e-12), "step {k}: joint {i} rate {rate}");
                prop_assert!(next >= LWR4_LIMITS.min_position[i] && next <= LWR4_LIMITS.max_position[i]);
                let lo = (LWR4_LIMITS.min_position[i] + margin).min(qi);
                let hi = (LWR4_LIMITS.max_position[i] - margin).max(qi);
                prop_assert!(next >= lo && next <= hi, "step {k}: joint {i} {qi} -> {next}");
                prop_assert!((next - (qi + rate * DT)).abs() < 1e-12);
            }
            prop_assert!(s.velocity_scale > 0.0 && s.velocity_scale <= 1.0);
            prop_assert!(s.solves >= 1 && s.solves <= MAX_SOLVES);
            previous_twist = twist;
            q = s.q_next;
        }
    }
}

/// A target turning about the vertical for a minute (the camera yawed around the scene): with
/// the null-space posture task no joint winds into its limit and the TCP keeps up; Eq. 7 alone
/// lets A1 take its share of every turn.
#[test]
fn a_sustained_turn_does_not_wind_the_arm_into_its_limits() {
    fn turn(posture_gain: f64) -> (f64, f64, u16) {
        let mut clik = clik_with_posture(Pseudoinverse::default(), posture_gain);
        let mut q = join([0.0; 3], [0.0, 0.6, 0.0, -1.4, 0.0, 1.0, 0.0]);
        let start = clik.body().tcp(&q);
        let rate = 0.3;
        let mut worst_error: f64 = 0.0;
        let mut saturated = 0;
        // 5 ms steps: a minute of turning in 12 000 steps keeps the test quick in debug builds.
        let dt = 0.005;
        for i in 1..=12_000 {
            let angle = rate * f64::from(i) * dt;
            let turn = nalgebra::Isometry3::rotation(nalgebra::Vector3::z() * angle);
            let pose = turn * start;
            let target = ClikTarget {
                pose,
                linear_velocity: nalgebra::Vector3::z().cross(&pose.translation.vector) * rate,
                angular_velocity: nalgebra::Vector3::z() * rate,
            };
            let s = clik.step(&q, &target, dt);
            worst_error = worst_error.max(s.position_error.norm());
            saturated |= s.saturated;
            q = s.q_next;
        }
        (q[3].abs(), worst_error, saturated)
    }
    let (a1, error, saturated) = turn(ClikConfig::default().posture_gain);
    assert_eq!(saturated, 0);
    assert!(a1 < 0.5, "A1 at {a1} rad");
    assert!(error < 0.01, "TCP error {error} m");
    let (a1_paper, _, _) = turn(0.0);
    assert!(
        a1_paper > 2.0 * a1 && a1_paper > 1.0,
        "A1 at {a1_paper} rad without the posture task"
    );
}
