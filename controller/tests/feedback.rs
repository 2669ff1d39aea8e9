//! Force feedback at the bubble wall (`docs/controller.md` §3).
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use nalgebra::Vector3;
use proptest::prelude::*;
use tandem_controller::feedback::{FeedbackConfig, ForceLaw, boundary_force};
use tandem_controller::mapping::MappingConfig;

const OMNI_MAX: f64 = 3.3;

fn spring(stiffness: f64, damping: f64, max_force: f64) -> FeedbackConfig {
    FeedbackConfig::new(ForceLaw::SpringDamper { stiffness, damping }, max_force)
}

fn paper(gain: f64, damping: f64, max_force: f64) -> FeedbackConfig {
    FeedbackConfig::new(ForceLaw::Paper { gain, damping }, max_force)
}

#[test]
fn defaults() {
    let f = FeedbackConfig::default();
    assert_eq!(
        f.law,
        ForceLaw::SpringDamper {
            stiffness: 200.0,
            damping: 2.0
        }
    );
    assert_eq!(f.max_force, 3.3);
    assert_eq!(f.law.as_str(), "spring_damper");
    f.validate().unwrap();
}

#[test]
fn zero_inside_the_bubble() {
    let m = MappingConfig::default();
    for law in [FeedbackConfig::default(), paper(2.0, 0.1, 10.0)] {
        for p in [
            Vector3::zeros(),
            Vector3::new(0.03, -0.02, 0.1),
            Vector3::new(0.05, 0.0, -0.3),
            Vector3::new(0.0, -0.05, 0.0),
        ] {
            let f = boundary_force(&law, &m, &p, &Vector3::new(0.3, -0.2, 0.1), OMNI_MAX);
            assert_eq!(f, Vector3::zeros(), "{p}");
        }
    }
}

#[test]
fn outside_the_force_points_to_the_z_axis() {
    let m = MappingConfig::default();
    for law in [FeedbackConfig::default(), paper(0.2, 0.0, 10.0)] {
        for p in [
            Vector3::new(0.06, 0.0, 0.0),
            Vector3::new(-0.04, 0.04, 0.05),
            Vector3::new(0.0, -0.07, -0.02),
        ] {
            let f = boundary_force(&law, &m, &p, &Vector3::zeros(), OMNI_MAX);
            let inward = -Vector3::new(p.x, p.y, 0.0).normalize();
            assert!(f.norm() > 0.0);
            assert!((f.normalize() - inward).norm() < 1e-12, "{p}: {f}");
            assert_eq!(f.z, 0.0);
        }
    }
}

#[test]
fn spring_value_and_growth_with_penetration() {
    let m = MappingConfig::default();
    let f = boundary_force(
        &FeedbackConfig::default(),
        &m,
        &Vector3::new(0.0, 0.06, 0.0),
        &Vector3::zeros(),
        OMNI_MAX,
    );
    // 200 N/m * 0.01 m toward the axis.
    assert!((f - Vector3::new(0.0, -2.0, 0.0)).norm() < 1e-12, "{f}");
    let mut last = 0.0;
    for i in 1..10 {
        let p = Vector3::new(0.05 + 0.001 * f64::from(i), 0.0, 0.0);
        let n = boundary_force(&FeedbackConfig::default(), &m, &p, &Vector3::zeros(), 100.0).norm();
        assert!(n > last);
        last = n;
    }
    // Continuous at the wall.
    let just_out = boundary_force(
        &FeedbackConfig::default(),
        &m,
        &Vector3::new(0.05 + 1e-9, 0.0, 0.0),
        &Vector3::zeros(),
        OMNI_MAX,
    );
    assert!(just_out.norm() < 1e-6);
}

#[test]
fn saturates_at_the_smaller_cap() {
    let m = MappingConfig::default();
    let far = Vector3::new(0.5, 0.5, 0.0);
    let f = boundary_force(&spring(200.0, 2.0, 3.3), &m, &far, &Vector3::zeros(), 2.0);
    assert!((f.norm() - 2.0).abs() < 1e-12, "device cap");
    let f = boundary_force(&spring(200.0, 2.0, 1.0), &m, &far, &Vector3::zeros(), 3.3);
    assert!((f.norm() - 1.0).abs() < 1e-12, "configured cap");
    // Direction kept.
    assert!((f.normalize() + far.normalize()).norm() < 1e-12);
    // An unbounded device leaves the configured cap.
    let f = boundary_force(
        &spring(200.0, 2.0, 1.0),
        &m,
        &far,
        &Vector3::zeros(),
        f64::INFINITY,
    );
    assert!((f.norm() - 1.0).abs() < 1e-12);
    // A device that renders nothing gets nothing.
    let f = boundary_force(&spring(200.0, 2.0, 1.0), &m, &far, &Vector3::zeros(), 0.0);
    assert_eq!(f, Vector3::zeros());
}

#[test]
fn spring_damper_damps_radial_motion() {
    let m = MappingConfig::default();
    let law = spring(200.0, 2.0, 100.0);
    let p = Vector3::new(0.06, 0.0, 0.0);
    let at_rest = boundary_force(&law, &m, &p, &Vector3::zeros(), 100.0);
    let outward = Vector3::new(0.2, 0.0, 0.0);
    let leaving = boundary_force(&law, &m, &p, &outward, 100.0);
    let returning = boundary_force(&law, &m, &p, &-outward, 100.0);
    // Moving out, the force grows against the motion; drifting back, it eases (damping).
    assert!(leaving.dot(&outward) < at_rest.dot(&outward));
    assert!(returning.dot(&-outward) < at_rest.dot(&-outward));
    assert!((leaving - at_rest - Vector3::new(-0.4, 0.0, 0.0)).norm() < 1e-12);
    // Tangential motion is damped too (k_d v_XY), vertical motion is not.
    let sliding = boundary_force(&law, &m, &p, &Vector3::new(0.0, 0.1, 0.3), 100.0);
    assert!((sliding - at_rest - Vector3::new(0.0, -0.2, 0.0)).norm() < 1e-12);
}

#[test]
fn paper_law_hand_computed() {
    let m = MappingConfig::default();
    // Tip at (0.1, 0, 0), moving (0, 0.2, 0): u = (1, 0, 0), 1 - R_V/D_V = 0.5,
    // du/dt = (0, 0.2, 0) / 0.1 = (0, 2, 0), K_S u = (8, 0, 0).
    // F = -0.5 * 0.2 * ((8, 0, 0) - 0.1 * (0, 2, 0)) = (-0.8, 0.02, 0).
    let f = boundary_force(
        &paper(0.2, 0.1, 10.0),
        &m,
        &Vector3::new(0.1, 0.0, 0.0),
        &Vector3::new(0.0, 0.2, 0.0),
        10.0,
    );
    assert!((f - Vector3::new(-0.8, 0.02, 0.0)).norm() < 1e-12, "{f}");
    // As printed, the K_d term pushes along the tangential motion (+y here) ...
    assert!(f.y > 0.0);
    // ... and does nothing against radial motion: du/dt = 0 when moving along u.
    let rest = boundary_force(
        &paper(0.2, 0.1, 10.0),
        &m,
        &Vector3::new(0.1, 0.0, 0.0),
        &Vector3::zeros(),
        10.0,
    );
    let radial = boundary_force(
        &paper(0.2, 0.1, 10.0),
        &m,
        &Vector3::new(0.1, 0.0, 0.0),
        &Vector3::new(0.5, 0.0, 0.0),
        10.0,
    );
    assert!((radial - rest).norm() < 1e-12);
    // An anisotropic K_S weighs the axes.
    let mut aniso = MappingConfig::default();
    aniso.scale = [2.0, 4.0, 1.0];
    let s = 0.5f64.sqrt();
    let f = boundary_force(
        &paper(1.0, 0.0, 10.0),
        &aniso,
        &Vector3::new(0.1 * s, 0.1 * s, 0.0),
        &Vector3::zeros(),
        10.0,
    );
    assert!((f - Vector3::new(-s, -2.0 * s, 0.0)).norm() < 1e-12, "{f}");
}

#[test]
fn config_validation_and_toml() {
    let c: FeedbackConfig = toml::from_str(
        r#"
        max_force = 2.5
        law = { kind = "paper", gain = 1.5, damping = 0.01 }
        "#,
    )
    .unwrap();
    assert_eq!(
        c.law,
        ForceLaw::Paper {
            gain: 1.5,
            damping: 0.01
        }
    );
    assert_eq!(c.max_force, 2.5);
    assert_eq!(c.law.as_str(), "paper");
    let d: FeedbackConfig = toml::from_str("").unwrap();
    assert_eq!(d, FeedbackConfig::default());
    assert!(toml::from_str::<FeedbackConfig>("law = { kind = \"spring\" }").is_err());
    assert!(
        toml::from_str::<FeedbackConfig>(
            "law = { kind = \"spring_damper\", stiffness = 1.0, damping = 0.0, gain = 1.0 }"
        )
        .is_err()
    );
    assert_eq!(
        spring(-1.0, 2.0, 3.3).validate().unwrap_err().key,
        "law.stiffness"
    );
    assert_eq!(
        paper(1.0, f64::NAN, 3.3).validate().unwrap_err().key,
        "law.damping"
    );
    assert_eq!(
        spring(1.0, 1.0, 0.0).validate().unwrap_err().key,
        "max_force"
    );
}

fn special() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => -0.3..0.3f64,
        1 => Just(0.0),
        1 => Just(0.05),
        1 => Just(-0.05),
        1 => Just(1e-300),
        1 => Just(1e300),
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
    ]
}

fn vector() -> impl Strategy<Value = Vector3<f64>> {
    (special(), special(), special()).prop_map(|(x, y, z)| Vector3::new(x, y, z))
}

fn law() -> impl Strategy<Value = FeedbackConfig> {
    prop_oneof![
        (0.0..1e4f64, 0.0..100.0f64, 0.1..10.0f64).prop_map(|(k, d, m)| spring(k, d, m)),
        (0.0..100.0f64, 0.0..10.0f64, 0.1..10.0f64).prop_map(|(k, d, m)| paper(k, d, m)),
    ]
}

fn config() -> ProptestConfig {
    ProptestConfig {
        cases: 512,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x0fee_dbac),
        ..ProptestConfig::default()
    }
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn always_finite_and_within_the_caps(
        feedback in law(),
        p in vector(),
        v in vector(),
        device in prop_oneof![0.0..10.0f64, Just(f64::NAN), Just(f64::INFINITY), Just(-1.0)],
    ) {
        let m = MappingConfig::default();
        let f = boundary_force(&feedback, &m, &p, &v, device);
        prop_assert!(f.iter().all(|c| c.is_finite()), "{f}");
        let cap = feedback.max_force.min(device).max(0.0);
        prop_assert!(f.norm() <= cap * (1.0 + 1e-12), "{} > {cap}", f.norm());
        prop_assert_eq!(f.z, 0.0);
    }
}
