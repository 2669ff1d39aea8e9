//! The bubble workspace mapping (`docs/controller.md` §2, paper Eqs. 1-6).
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use core::f64::consts::{FRAC_PI_2, PI};

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use tandem_controller::mapping::{
    CameraPlacement, MappingConfig, MappingMode, WorkspaceMapping, rate_speed, stylus_angles,
    yaw_rate,
};
use tandem_hal::types::wrap_angle;

const EPS: f64 = 1e-12;

fn tip(x: f64, y: f64, z: f64, yaw: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
    )
}

fn mapping() -> WorkspaceMapping {
    WorkspaceMapping::new(MappingConfig::default()).unwrap()
}

fn zero() -> Vector3<f64> {
    Vector3::zeros()
}

#[test]
fn defaults_are_designs_table() {
    let c = MappingConfig::default();
    assert_eq!(c.scale, [8.0; 3]);
    assert_eq!(c.bubble_radius, 0.05);
    assert_eq!(c.rate_gain, 0.5);
    assert_eq!(c.yaw_deadband, 0.35);
    assert_eq!(c.yaw_rate_gain, 0.6);
    assert_eq!(c.pitch_guard, None);
    assert_eq!(c.camera.position, [3.0, 0.0, 5.0]);
    assert_eq!(c.camera.look_at, [0.0; 3]);
    c.validate().unwrap();
}

#[test]
fn rate_speed_is_zero_at_the_wall_continuous_and_tends_to_the_gain() {
    let c = MappingConfig::default();
    let r = c.bubble_radius;
    assert_eq!(rate_speed(&c, r), 0.0);
    assert_eq!(rate_speed(&c, 0.0), 0.0);
    assert_eq!(rate_speed(&c, 0.5 * r), 0.0);
    // One-sided limits at the wall: both tend to 0.
    for h in [1e-3, 1e-6, 1e-9] {
        assert_eq!(rate_speed(&c, r - h), 0.0);
        let outside = rate_speed(&c, r + h);
        assert!(
            outside > 0.0 && outside < c.rate_gain * h / r * 1.0001,
            "{h}: {outside}"
        );
    }
    // Monotonic and bounded by k_V, approaching it far out.
    let mut last = 0.0;
    for i in 1..200 {
        let s = rate_speed(&c, r * (1.0 + 0.1 * f64::from(i)));
        assert!(s > last && s < c.rate_gain);
        last = s;
    }
    assert!((rate_speed(&c, 1e6) - c.rate_gain).abs() < 1e-6);
    assert_eq!(rate_speed(&c, f64::NAN), 0.0);
}

#[test]
fn yaw_rate_is_zero_at_the_dead_band_and_continuous() {
    let c = MappingConfig::default();
    let g = c.yaw_deadband;
    assert_eq!(yaw_rate(&c, g, 0.0), 0.0);
    assert_eq!(yaw_rate(&c, -g, 0.0), 0.0);
    assert_eq!(yaw_rate(&c, 0.0, 0.0), 0.0);
    for h in [1e-3, 1e-6, 1e-9] {
        assert_eq!(yaw_rate(&c, g - h, 0.0), 0.0);
        let above = yaw_rate(&c, g + h, 0.0);
        assert!(above > 0.0 && above < c.yaw_rate_gain * h / g * 1.0001);
        // Odd in gamma: a twist to the left turns so to the left.
        assert_eq!(yaw_rate(&c, -(g + h), 0.0), -above);
    }
    let expected = c.yaw_rate_gain * (1.0 - g / 1.0);
    assert!((yaw_rate(&c, 1.0, 0.0) - expected).abs() < EPS);
    assert_eq!(yaw_rate(&c, f64::NAN, 0.0), 0.0);
}

#[test]
fn stylus_angles_are_zyx_with_the_minus_restored() {
    for (gamma, beta, alpha) in [(0.3, 0.2, 0.1), (-1.0, -0.7, 0.4), (2.5, 0.5, -1.2)] {
        // R = Rz(gamma) Ry(beta) Rx(alpha).
        let r = Rotation3::from_euler_angles(alpha, beta, gamma);
        let (g, b) = stylus_angles(&r);
        assert!((g - gamma).abs() < 1e-12, "{g} vs {gamma}");
        assert!(
            (b - beta).abs() < 1e-12,
            "{b} vs {beta}: the sign of r31 matters"
        );
    }
}

#[test]
fn pitch_guard_stops_the_yaw_rate_near_gimbal_lock() {
    let mut c = MappingConfig::default();
    assert!(yaw_rate(&c, 0.8, 1.2) > 0.0, "guard is off by default");
    c.pitch_guard = Some(1.0);
    c.validate().unwrap();
    assert_eq!(yaw_rate(&c, 0.8, 1.2), 0.0);
    assert_eq!(yaw_rate(&c, 0.8, -1.2), 0.0);
    assert!(yaw_rate(&c, 0.8, 0.9) > 0.0);

    // Through the step: a pitched stylus twisted beyond the dead band does not turn so.
    let mut m = WorkspaceMapping::new(c).unwrap();
    let pitched = Isometry3::from_parts(
        Translation3::new(0.0, 0.0, 0.0),
        UnitQuaternion::from_euler_angles(0.0, 1.2, 0.8),
    );
    let out = m.step(&pitched, &zero(), &zero(), 0.01);
    assert!(!out.yawing);
    assert_eq!(out.so_yaw_rate, 0.0);
    assert!((out.stylus_pitch - 1.2).abs() < 1e-12);
    assert_eq!(m.so_yaw(), 0.0);

    c.pitch_guard = Some(2.0);
    assert_eq!(c.validate().unwrap_err().key, "pitch_guard");
}

#[test]
fn default_camera_axes() {
    let t = CameraPlacement::default().to_isometry().unwrap();
    let r = t.rotation.to_rotation_matrix();
    let (x, y, z) = (
        r.matrix().column(0).into_owned(),
        r.matrix().column(1).into_owned(),
        r.matrix().column(2).into_owned(),
    );
    assert!((t.translation.vector - Vector3::new(3.0, 0.0, 5.0)).norm() < EPS);
    // X is mo's Y: right is right on the screen.
    assert!((x - Vector3::y()).norm() < EPS, "{x}");
    // Z toward the so origin.
    let toward = -Vector3::new(3.0, 0.0, 5.0).normalize();
    assert!((z - toward).norm() < EPS, "{z}");
    assert!((y - z.cross(&x)).norm() < EPS);
    // Y is down in the image: it has a downward world component.
    assert!(y.z < 0.0);
    // The origin projects onto the image centre.
    let origin = t.inverse() * Point3::origin();
    assert!(origin.x.abs() < EPS && origin.y.abs() < EPS && origin.z > 0.0);
}

#[test]
fn camera_placement_rejects_degenerate_views() {
    let down = CameraPlacement::new([0.0, 0.0, 5.0], [0.0; 3]);
    assert_eq!(down.to_isometry().unwrap_err().key, "look_at");
    let same = CameraPlacement::new([1.0, 2.0, 3.0], [1.0, 2.0, 3.0]);
    assert_eq!(same.to_isometry().unwrap_err().key, "look_at");
    let nan = CameraPlacement::new([f64::NAN, 0.0, 5.0], [0.0; 3]);
    assert_eq!(nan.to_isometry().unwrap_err().key, "position");

    let mut c = MappingConfig::default();
    c.camera = down;
    assert_eq!(c.validate().unwrap_err().key, "camera.look_at");
    assert_eq!(
        WorkspaceMapping::new(c).unwrap_err().key,
        "camera.look_at",
        "new validates"
    );
}

#[test]
fn config_validation_names_keys() {
    let mut c = MappingConfig::default();
    c.bubble_radius = 0.0;
    assert_eq!(c.validate().unwrap_err().key, "bubble_radius");
    let mut c = MappingConfig::default();
    c.scale[1] = -1.0;
    assert_eq!(c.validate().unwrap_err().key, "scale");
    let mut c = MappingConfig::default();
    c.rate_gain = f64::NAN;
    assert_eq!(c.validate().unwrap_err().key, "rate_gain");
    let mut c = MappingConfig::default();
    c.yaw_deadband = -0.1;
    assert_eq!(c.validate().unwrap_err().key, "yaw_deadband");
}

#[test]
fn config_from_toml() {
    let c: MappingConfig = toml::from_str(
        r#"
        scale = [4.0, 4.0, 2.0]
        pitch_guard = 1.2
        [camera]
        position = [2.0, 1.0, 3.0]
        "#,
    )
    .unwrap();
    assert_eq!(c.scale, [4.0, 4.0, 2.0]);
    assert_eq!(c.pitch_guard, Some(1.2));
    assert_eq!(c.camera.position, [2.0, 1.0, 3.0]);
    assert_eq!(c.camera.look_at, [0.0; 3]);
    assert_eq!(c.bubble_radius, 0.05);
    let empty: MappingConfig = toml::from_str("").unwrap();
    assert_eq!(empty, MappingConfig::default());
    assert!(toml::from_str::<MappingConfig>("radius = 1.0").is_err());
    assert_eq!(MappingMode::Rate.as_str(), "rate");
    assert_eq!(MappingMode::Position.as_str(), "position");
}

/// The target's coordinates in the camera frame (optical: X right, Y down, Z depth).
fn in_camera(out: &tandem_controller::mapping::MappingOutput) -> Point3<f64> {
    out.camera.inverse() * Point3::from(out.target.translation.vector)
}

#[test]
fn into_the_screen_is_away_from_the_camera_and_right_is_right() {
    let m = mapping();
    let centre = in_camera(&m.map(&tip(0.0, 0.0, 0.0, 0.0), &zero(), &zero()));
    assert!(centre.x.abs() < EPS && centre.y.abs() < EPS);

    // Into the screen: -X of mo.
    let pushed = m.map(&tip(-0.03, 0.0, 0.0, 0.0), &zero(), &zero());
    let p = in_camera(&pushed);
    assert!(p.z > centre.z, "deeper: {} vs {}", p.z, centre.z);
    let cam = pushed.camera.translation.vector;
    assert!((pushed.target.translation.vector - cam).norm() > cam.norm());

    // To the operator's right: +Y of mo is to the right of the image.
    let right = in_camera(&m.map(&tip(0.0, 0.03, 0.0, 0.0), &zero(), &zero()));
    assert!(right.x / right.z > 0.01, "{right}");
    assert!(right.y.abs() < EPS);

    // Up (+Z of mo) is up in the image (negative image Y).
    let up = in_camera(&m.map(&tip(0.0, 0.0, 0.03, 0.0), &zero(), &zero()));
    assert!(up.y / up.z < -0.01, "{up}");
}

#[test]
fn position_control_inside_the_bubble() {
    let mut m = mapping();
    m.set_so(Vector3::new(1.0, 2.0, 0.0), FRAC_PI_2);
    let t = tip(0.02, -0.01, 0.03, 0.1);
    let out = m.step(&t, &zero(), &zero(), 0.001);
    assert_eq!(out.mode, MappingMode::Position);
    assert!(!out.yawing);
    assert_eq!(out.so_linear_velocity, zero());
    // Eq. 1 with R_so = Rz(pi/2): (0.16, -0.08, 0.24) becomes (0.08, 0.16, 0.24).
    let expected = Vector3::new(1.0 + 0.08, 2.0 + 0.16, 0.24);
    assert!((out.target.translation.vector - expected).norm() < 1e-12);
    assert!((out.radial_distance - 0.02f64.hypot(0.01)).abs() < EPS);
    assert!((m.so().translation.vector - Vector3::new(1.0, 2.0, 0.0)).norm() < EPS);
}

#[test]
fn rate_control_moves_so_along_the_rotated_direction() {
    let mut m = mapping();
    m.set_so(Vector3::zeros(), FRAC_PI_2);
    // 0.1 m out along mo's X: speed (1 - 0.05/0.1) 0.5 = 0.25 m/s along R_so X = world Y.
    let out = m.step(&tip(0.1, 0.0, 0.0, 0.0), &zero(), &zero(), 0.01);
    assert_eq!(out.mode, MappingMode::Rate);
    assert!((out.so_linear_velocity - Vector3::new(0.0, 0.25, 0.0)).norm() < 1e-12);
    assert!((m.so().translation.vector - Vector3::new(0.0, 0.0025, 0.0)).norm() < 1e-12);
    // Height does not count: the bubble is a vertical cylinder.
    let high = m.map(&tip(0.01, 0.0, 0.5, 0.0), &zero(), &zero());
    assert_eq!(high.mode, MappingMode::Position);
}

#[test]
fn map_does_not_integrate() {
    let mut m = mapping();
    let before = m.so();
    let out = m.map(&tip(0.2, 0.1, 0.0, 1.0), &Vector3::x(), &zero());
    assert_eq!(m.so(), before);
    assert_eq!(out.mode, MappingMode::Rate);
    assert!(out.yawing);
    assert_eq!(out.so_linear_velocity, zero());
    assert_eq!(out.so_yaw_rate, 0.0);
    assert!((out.target_linear_velocity - Vector3::new(8.0, 0.0, 0.0)).norm() < EPS);
    // A zero or invalid dt integrates nothing either.
    for dt in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        m.step(&tip(0.2, 0.1, 0.0, 1.0), &zero(), &zero(), dt);
        assert_eq!(m.so(), before);
    }
}

#[test]
fn engagement_causes_no_jump() {
    let mut m = mapping();
    m.set_so(Vector3::new(-1.0, 0.5, 0.0), 0.7);
    let tcp = Isometry3::from_parts(
        Translation3::new(0.6, -0.2, 0.9),
        UnitQuaternion::from_euler_angles(0.3, -1.1, 2.0),
    );
    // A tip outside the bubble and twisted beyond the dead band: the worst case.
    let t = Isometry3::from_parts(
        Translation3::new(0.07, -0.02, 0.04),
        UnitQuaternion::from_euler_angles(-0.2, 0.4, 0.5),
    );
    m.engage(&t, &tcp);
    let now = m.map(&t, &zero(), &zero());
    assert!((now.target.translation.vector - tcp.translation.vector).norm() < 1e-12);
    assert!(now.target.rotation.angle_to(&tcp.rotation) < 1e-9);
    assert!((m.so_yaw() - 0.7).abs() < EPS, "engagement keeps the view");

    // The next step moves the target by the rate terms only.
    let dt = 0.001;
    let next = m.step(&t, &zero(), &zero(), dt);
    let moved = (next.target.translation.vector - tcp.translation.vector).norm();
    let lever = (next.target.translation.vector - next.so.translation.vector).norm();
    let bound = next.so_linear_velocity.norm() * dt + next.so_yaw_rate.abs() * dt * lever;
    assert!(moved <= bound + 1e-12, "{moved} > {bound}");
    assert!(next.target.rotation.angle_to(&tcp.rotation) <= next.so_yaw_rate.abs() * dt + 1e-9);

    // Inside the bubble and untwisted, nothing moves at all.
    let inside = tip(0.01, 0.0, 0.0, 0.1);
    m.engage(&inside, &tcp);
    let after = m.step(&inside, &zero(), &zero(), dt);
    assert!((after.target.translation.vector - tcp.translation.vector).norm() < 1e-12);
    assert!(after.target.rotation.angle_to(&tcp.rotation) < 1e-9);
}

#[test]
fn yaw_integration_is_exact() {
    let mut m = mapping();
    let t = tip(0.0, 0.0, 0.0, 1.0);
    let rate = yaw_rate(m.config(), 1.0, 0.0);
    let dt = 0.001;
    let n = 20_000;
    for _ in 0..n {
        let out = m.step(&t, &zero(), &zero(), dt);
        assert!(out.yawing);
        assert!((out.so_yaw_rate - rate).abs() < EPS);
    }
    let expected = wrap_angle(rate * dt * f64::from(n));
    assert!(
        (wrap_angle(m.so_yaw() - expected)).abs() < 1e-9,
        "{} vs {expected}",
        m.so_yaw()
    );
    let r = m.so().rotation.to_rotation_matrix().into_inner();
    assert!((r.transpose() * r - nalgebra::Matrix3::identity()).norm() < 1e-12);
    assert!((r.determinant() - 1.0).abs() < 1e-12);
    // Yaw about world Z only.
    assert!((r * Vector3::z() - Vector3::z()).norm() < 1e-12);
    assert!(m.so_yaw().abs() <= PI);
}

#[test]
fn eq4_velocity_matches_the_finite_difference() {
    let mut m = mapping();
    m.set_so(Vector3::new(0.3, -0.4, 0.0), 0.4);
    // Outside the bubble and twisted: so translates and yaws while the tip moves.
    let p0 = Vector3::new(0.08, 0.03, 0.02);
    let v = Vector3::new(-0.05, 0.04, 0.03);
    let w = Vector3::new(0.0, 0.0, 0.2);
    let q0 = UnitQuaternion::from_euler_angles(0.1, -0.2, 0.9);
    let dt = 1e-5;
    let at = |k: f64| {
        Isometry3::from_parts(
            Translation3::from(p0 + v * (k * dt)),
            UnitQuaternion::from_scaled_axis(w * (k * dt)) * q0,
        )
    };
    // w is about mo's Z and tip rotations compose on the left, so w_mi = w in mo.
    let first = m.step(&at(0.0), &v, &w, dt);
    let second = m.step(&at(1.0), &v, &w, dt);
    let fd = (second.target.translation.vector - first.target.translation.vector) / dt;
    let err = (fd - second.target_linear_velocity).norm();
    assert!(
        err < 1e-3,
        "fd {fd} vs eq4 {}",
        second.target_linear_velocity
    );

    // The transport term the paper omits is what closes the gap.
    let offset = second.target.translation.vector - second.so.translation.vector;
    let transport = Vector3::z().cross(&offset) * second.so_yaw_rate;
    assert!(transport.norm() > 0.05, "the case exercises the term");
    assert!((fd - (second.target_linear_velocity - transport)).norm() > 10.0 * err);

    // Angular velocity: w_so + R_so w_mi.
    let dq = second.target.rotation * first.target.rotation.inverse();
    let fd_w = dq.scaled_axis() / dt;
    assert!((fd_w - second.target_angular_velocity).norm() < 1e-3);

    // The camera rides with so (Eq. 2) and its velocity matches too.
    assert!(
        (second.camera.translation.vector - (second.so * m.camera_in_so()).translation.vector)
            .norm()
            < EPS
    );
    let fd_c = (second.camera.translation.vector - first.camera.translation.vector) / dt;
    assert!((fd_c - second.camera_linear_velocity).norm() < 1e-3);
    assert_eq!(second.camera_yaw_rate, second.so_yaw_rate);
}

#[test]
fn degenerate_tips_do_not_poison_the_state() {
    let mut m = mapping();
    let before = m.so();
    let bad = Isometry3::from_parts(
        Translation3::new(f64::NAN, 0.0, 0.0),
        UnitQuaternion::identity(),
    );
    m.step(&bad, &zero(), &zero(), 0.001);
    assert_eq!(m.so(), before);
    m.engage(&bad, &Isometry3::identity());
    assert_eq!(m.so(), before);
    m.set_so(Vector3::new(f64::INFINITY, 0.0, 0.0), f64::NAN);
    assert_eq!(m.so(), before);
    // The tip exactly on the axis: no direction, no rate, no NaN.
    let out = m.step(&tip(0.0, 0.0, 0.0, 0.0), &zero(), &zero(), 0.001);
    assert!(out.target.translation.vector.iter().all(|v| v.is_finite()));
}
