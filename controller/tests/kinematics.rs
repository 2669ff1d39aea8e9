//! Whole-body kinematics: the LWR 4+ at its zero configuration, Jacobians against finite
//! differences of the forward kinematics, configuration parsing.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tandem_controller::TransformConfig;
use tandem_controller::kinematics::{
    ARM_DOF, ArmKinematics, LWR4_DH, WHOLE_BODY_DOF, WheelLayout, WholeBody, WholeBodyConfig,
    base_twist, join, split,
};
use tandem_hal::LWR4_LIMITS;

const H: f64 = 1e-6;

fn random_arm(rng: &mut ChaCha8Rng) -> [f64; ARM_DOF] {
    let mut q = [0.0; ARM_DOF];
    for (i, v) in q.iter_mut().enumerate() {
        *v = rng.random_range(LWR4_LIMITS.min_position[i]..LWR4_LIMITS.max_position[i]);
    }
    q
}

fn random_body(rng: &mut ChaCha8Rng) -> [f64; WHOLE_BODY_DOF] {
    let base = [
        rng.random_range(-2.0..2.0),
        rng.random_range(-2.0..2.0),
        rng.random_range(-3.1..3.1),
    ];
    join(base, random_arm(rng))
}

/// The twist `[v; w]` of `f` per unit `q_k`, by central differences: the linear part from the
/// position, the angular part from `log(R(q+h) R(q-h)^T) / 2h`.
fn numeric_column<const N: usize>(
    f: impl Fn(&[f64; N]) -> Isometry3<f64>,
    q: &[f64; N],
    k: usize,
) -> [f64; 6] {
    let mut plus = *q;
    let mut minus = *q;
    plus[k] += H;
    minus[k] -= H;
    let (tp, tm) = (f(&plus), f(&minus));
    let v = (tp.translation.vector - tm.translation.vector) / (2.0 * H);
    let w = (tp.rotation * tm.rotation.inverse()).scaled_axis() / (2.0 * H);
    [v.x, v.y, v.z, w.x, w.y, w.z]
}

fn test_body() -> WholeBody {
    let mount = Isometry3::from_parts(
        Translation3::new(0.12, -0.05, 0.55),
        UnitQuaternion::from_euler_angles(0.1, -0.2, 0.7),
    );
    let tool = Isometry3::from_parts(
        Translation3::new(0.02, 0.03, 0.15),
        UnitQuaternion::from_euler_angles(-0.3, 0.4, 1.1),
    );
    WholeBody::new(ArmKinematics::lwr4(), mount, tool)
}

#[test]
fn the_lwr4_stands_straight_up_at_zero() {
    let arm = ArmKinematics::lwr4();
    let flange = arm.forward(&[0.0; ARM_DOF]);
    assert!((flange.translation.vector - Vector3::new(0.0, 0.0, 1.1785)).norm() < 1e-12);
    // The flange Z axis points up as well: the alternating twists cancel.
    assert!((flange.rotation * Vector3::z() - Vector3::z()).norm() < 1e-12);
    let body = WholeBody::new(arm, Isometry3::identity(), Isometry3::identity());
    let tcp = body.arm_tcp(&[0.0; ARM_DOF]);
    assert!((tcp.translation.vector - Vector3::new(0.0, 0.0, 1.1785)).norm() < 1e-12);
    assert_eq!(arm.dh(), &LWR4_DH);
}

#[test]
fn the_default_body_puts_the_arm_base_055_m_up() {
    let body = WholeBody::from_config(&WholeBodyConfig::default());
    let tcp = body.tcp(&[0.0; WHOLE_BODY_DOF]);
    assert!((tcp.translation.vector - Vector3::new(0.0, 0.0, 0.55 + 1.1785)).norm() < 1e-12);
}

#[test]
fn frames_run_from_the_base_to_the_flange() {
    let arm = ArmKinematics::lwr4();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let q = random_arm(&mut rng);
    let frames = arm.frames(&q);
    assert_eq!(frames.len(), 8);
    assert!(frames[0].translation.vector.norm() < 1e-15);
    let flange = arm.forward(&q);
    assert!((frames[7].translation.vector - flange.translation.vector).norm() < 1e-12);
    assert!(frames[7].rotation.angle_to(&flange.rotation) < 1e-12);
    // Joint 2's axis passes through the shoulder 0.3105 m above the base.
    assert!((frames[1].translation.vector - Vector3::new(0.0, 0.0, 0.3105)).norm() < 1e-12);
}

/// Every column of `jac` equals the central finite difference of `fk` at `q` to 1e-6.
fn assert_matches_finite_differences<const N: usize>(
    jac: &nalgebra::SMatrix<f64, 6, N>,
    fk: impl Fn(&[f64; N]) -> Isometry3<f64> + Copy,
    q: &[f64; N],
) {
    for k in 0..N {
        let numeric = numeric_column(fk, q, k);
        for r in 0..6 {
            assert!(
                (jac[(r, k)] - numeric[r]).abs() < 1e-6,
                "q = {q:?}, row {r}, column {k}: {} vs {}",
                jac[(r, k)],
                numeric[r]
            );
        }
    }
}

#[test]
fn the_arm_jacobian_matches_finite_differences() {
    let arm = ArmKinematics::lwr4();
    let tool = Isometry3::from_parts(
        Translation3::new(0.01, -0.02, 0.12),
        UnitQuaternion::from_euler_angles(0.2, 0.1, -0.4),
    );
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for _ in 0..60 {
        let q = random_arm(&mut rng);
        let (tcp, jac) = arm.jacobian(&q, &tool);
        let fk = |q: &[f64; ARM_DOF]| arm.forward(q) * tool;
        assert!((tcp.translation.vector - fk(&q).translation.vector).norm() < 1e-12);
        assert_matches_finite_differences(&jac, fk, &q);
    }
}

#[test]
fn the_whole_body_jacobian_matches_finite_differences() {
    let body = test_body();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..60 {
        let q = random_body(&mut rng);
        let (tcp, jac) = body.jacobian(&q);
        assert!((tcp.translation.vector - body.tcp(&q).translation.vector).norm() < 1e-12);
        assert_matches_finite_differences(&jac, |q| body.tcp(q), &q);
    }
}

#[test]
fn the_arm_only_jacobian_is_the_arm_jacobian_with_the_tool() {
    let body = test_body();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for _ in 0..50 {
        let q = random_arm(&mut rng);
        let (tcp, jac) = body.arm_jacobian(&q);
        let (expected_tcp, expected) = body.arm().jacobian(&q, body.tool());
        assert!((jac - expected).norm() < 1e-12);
        assert!((tcp.translation.vector - expected_tcp.translation.vector).norm() < 1e-12);
        let arm_tcp = body.arm_tcp(&q);
        assert!((arm_tcp.translation.vector - tcp.translation.vector).norm() < 1e-12);
        for k in 0..ARM_DOF {
            let numeric = numeric_column(|q| body.arm_tcp(q), &q, k);
            for r in 0..6 {
                assert!((jac[(r, k)] - numeric[r]).abs() < 1e-6);
            }
        }
    }
}

#[test]
fn the_base_moves_the_whole_arm_rigidly() {
    let body = test_body();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let q = random_body(&mut rng);
    let (base, arm) = split(&q);
    let at_origin = body.tcp(&join([0.0; 3], arm));
    let moved = body.tcp(&q);
    let base_pose = Isometry3::from_parts(
        Translation3::new(base[0], base[1], 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), base[2]),
    );
    let expected = base_pose * at_origin;
    assert!((moved.translation.vector - expected.translation.vector).norm() < 1e-12);
    assert!(moved.rotation.angle_to(&expected.rotation) < 1e-12);
}

#[test]
fn split_and_join_are_inverse() {
    let q = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0];
    let (base, arm) = split(&q);
    assert_eq!(base, [1.0, 2.0, 3.0]);
    assert_eq!(arm, [4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0]);
    assert_eq!(join(base, arm), q);
}

#[test]
fn base_twist_is_the_world_rate_in_the_base_frame() {
    // Heading 90 degrees left: a world +Y motion is forward for the base.
    let t = base_twist(core::f64::consts::FRAC_PI_2, &[0.0, 0.5, 0.2]);
    assert!((t.vx - 0.5).abs() < 1e-12 && t.vy.abs() < 1e-12);
    assert_eq!(t.wz, 0.2);
    let r = Rotation3::from_axis_angle(&Vector3::z_axis(), 0.7);
    let world = r * Vector3::new(0.3, -0.1, 0.0);
    let t = base_twist(0.7, &[world.x, world.y, 0.0]);
    assert!((t.vx - 0.3).abs() < 1e-12 && (t.vy + 0.1).abs() < 1e-12);
}

#[test]
fn the_wheel_kinematics_are_re_exported() {
    let layout = WheelLayout::three_wheel(0.35, 0.1).unwrap();
    assert_eq!(layout.len(), 3);
}

#[test]
fn the_config_parses_from_toml_and_validates() {
    let config: WholeBodyConfig = toml::from_str(
        "mount = { translation = [0.1, 0.0, 0.6] }\ntool = { rpy = [0.0, 0.0, 1.0] }",
    )
    .unwrap();
    assert_eq!(config.mount.translation, [0.1, 0.0, 0.6]);
    assert_eq!(config.tool.rpy, [0.0, 0.0, 1.0]);
    config.validate().unwrap();
    let default: WholeBodyConfig = toml::from_str("").unwrap();
    assert_eq!(default, WholeBodyConfig::default());
    assert_eq!(default.mount.translation, [0.0, 0.0, 0.55]);
    assert_eq!(default.tool, TransformConfig::IDENTITY);
    assert!(toml::from_str::<WholeBodyConfig>("mounting = {}").is_err());

    let mut bad = WholeBodyConfig::default();
    bad.mount.rpy[1] = f64::INFINITY;
    assert_eq!(bad.validate().unwrap_err().key, "mount.rpy");
    let mut bad = WholeBodyConfig::default();
    bad.tool.translation[0] = f64::NAN;
    assert_eq!(bad.validate().unwrap_err().key, "tool.translation");
}
