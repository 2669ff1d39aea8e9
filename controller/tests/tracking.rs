//! Camera tracking of the drone (`docs/controller.md` §5).
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use core::f64::consts::{FRAC_PI_2, PI};
use core::time::Duration;

use nalgebra::{Isometry3, Vector3};
use tandem_controller::TransformConfig;
use tandem_controller::mapping::{MappingConfig, WorkspaceMapping};
use tandem_controller::tracking::{CameraTracker, TrackingConfig};
use tandem_hal::camera::yaw_of;
use tandem_hal::types::wrap_angle;
use tandem_hal::{CameraLimits, DroneState, DroneVelocity, FlightState, FlyingCamera, MonoTime};
use tandem_sim::{SimDroneConfig, SimWorld};

const WIDE: CameraLimits = CameraLimits {
    max_horizontal_speed: 10.0,
    max_vertical_speed: 10.0,
    max_yaw_rate: 10.0,
};

fn tracker() -> CameraTracker {
    CameraTracker::new(TrackingConfig::default()).unwrap()
}

/// A mount built like the simulated drone's, with the pitch exactly atan(5/3) (the sim's
/// default is that rounded to 1.0304) and 0.1 m forward.
fn sim_mount() -> Isometry3<f64> {
    let mut config = SimDroneConfig::default();
    config.camera_pitch = (5.0f64 / 3.0).atan();
    config.camera_mount()
}

fn drone_at(position: Vector3<f64>, yaw: f64) -> DroneState {
    DroneState {
        stamp: MonoTime::ZERO,
        flight: FlightState::Hovering,
        battery: 1.0,
        battery_low: false,
        pose: Isometry3::new(position, Vector3::z() * yaw),
        velocity: Vector3::zeros(),
        yaw_rate: 0.0,
        camera_mount: sim_mount(),
    }
}

/// The camera target that a drone at `position`, `yaw` sees exactly.
fn target_of(position: Vector3<f64>, yaw: f64) -> Isometry3<f64> {
    Isometry3::new(position, Vector3::z() * yaw) * sim_mount()
}

fn is_zero(v: &DroneVelocity) -> bool {
    v.vx.abs() < 1e-12 && v.vy.abs() < 1e-12 && v.vz.abs() < 1e-12 && v.yaw_rate.abs() < 1e-12
}

#[test]
fn defaults() {
    let c = TrackingConfig::default();
    assert_eq!((c.position_gain, c.yaw_gain), (1.0, 1.5));
    assert_eq!(
        (c.max_horizontal_speed, c.max_vertical_speed, c.max_yaw_rate),
        (1.0, 0.7, 1.5)
    );
    assert!(c.feed_forward);
    assert_eq!(c.drone_origin, TransformConfig::IDENTITY);
    let parsed: TrackingConfig = toml::from_str("").unwrap();
    assert_eq!(parsed, c);
    let parsed: TrackingConfig =
        toml::from_str("yaw_gain = 2.0\ndrone_origin = { translation = [1.0, 0.0, 0.0] }").unwrap();
    assert_eq!(parsed.yaw_gain, 2.0);
    assert_eq!(parsed.drone_origin.translation, [1.0, 0.0, 0.0]);
    assert!(toml::from_str::<TrackingConfig>("gain = 1.0").is_err());

    let mut bad = c;
    bad.max_yaw_rate = 0.0;
    assert_eq!(bad.validate().unwrap_err().key, "max_yaw_rate");
    let mut bad = c;
    bad.drone_origin.rpy[2] = f64::NAN;
    assert_eq!(CameraTracker::new(bad).unwrap_err().key, "drone_origin.rpy");
}

#[test]
fn default_placement_gives_yaw_pi_and_the_drone_camera_matches() {
    let mapping = WorkspaceMapping::new(MappingConfig::default()).unwrap();
    let camera = mapping
        .map(&Isometry3::identity(), &Vector3::zeros(), &Vector3::zeros())
        .camera;
    let t = tracker();
    let (p, yaw) = t.desired_drone_pose(&camera, &sim_mount());
    assert!((wrap_angle(yaw - PI)).abs() < 1e-12, "faces -x: {yaw}");
    // The drone sits 0.1 m behind the camera (its mount is 0.1 m forward), at the camera height.
    assert!((p - Vector3::new(3.1, 0.0, 5.0)).norm() < 1e-12, "{p}");
    let drone_camera = Isometry3::new(p, Vector3::z() * yaw) * sim_mount();
    assert!((drone_camera.translation.vector - camera.translation.vector).norm() < 1e-12);
    assert!(
        drone_camera.rotation.angle_to(&camera.rotation) < 1e-9,
        "the mount's pitch atan(5/3) is the placement's"
    );
    // At that pose, with no motion to follow, the drone is told to hold.
    let cmd = t.command(&drone_at(p, yaw), &camera, &Vector3::zeros(), 0.0, &WIDE);
    assert!(is_zero(&cmd), "{cmd:?}");
}

#[test]
fn at_the_desired_pose_only_the_feed_forward_remains() {
    let t = tracker();
    let (p, yaw) = (Vector3::new(1.0, -2.0, 3.0), FRAC_PI_2);
    let target = target_of(p, yaw);
    let cmd = t.command(&drone_at(p, yaw), &target, &Vector3::zeros(), 0.0, &WIDE);
    assert!(is_zero(&cmd), "{cmd:?}");
    // Feed-forward of a translating camera, rotated into the heading frame (yawed 90 degrees:
    // world +x is the drone's right, -y).
    let cmd = t.command(
        &drone_at(p, yaw),
        &target,
        &Vector3::new(0.3, 0.0, 0.1),
        0.0,
        &WIDE,
    );
    assert!(
        (cmd.vx).abs() < 1e-12 && (cmd.vy + 0.3).abs() < 1e-12,
        "{cmd:?}"
    );
    assert!((cmd.vz - 0.1).abs() < 1e-12 && cmd.yaw_rate.abs() < 1e-12);
    // Feed-forward of a yawing camera: the body swings about the camera origin.
    let cmd = t.command(&drone_at(p, yaw), &target, &Vector3::zeros(), 0.2, &WIDE);
    assert!((cmd.yaw_rate - 0.2).abs() < 1e-12);
    // The body is 0.1 m behind the camera; yawing about the camera origin swings it to the
    // right at 0.2 rad/s * 0.1 m.
    assert!(
        cmd.vx.abs() < 1e-12 && (cmd.vy + 0.02).abs() < 1e-12,
        "{cmd:?}"
    );
    // Without feed-forward, nothing.
    let mut c = TrackingConfig::default();
    c.feed_forward = false;
    let cmd = CameraTracker::new(c).unwrap().command(
        &drone_at(p, yaw),
        &target,
        &Vector3::new(0.3, 0.2, 0.1),
        0.2,
        &WIDE,
    );
    assert!(is_zero(&cmd));
}

#[test]
fn errors_give_the_right_signs_in_the_heading_frame() {
    let t = tracker();
    let (p, yaw) = (Vector3::new(0.5, 0.5, 2.0), FRAC_PI_2);
    let target = target_of(p, yaw);
    let command = |dp: Vector3<f64>, dyaw: f64| {
        t.command(
            &drone_at(p + dp, yaw + dyaw),
            &target,
            &Vector3::zeros(),
            0.0,
            &WIDE,
        )
    };
    // Heading frame yawed 90 degrees: forward is world +y, left is world -x.
    let behind = command(Vector3::new(0.0, -0.2, 0.0), 0.0);
    assert!(
        (behind.vx - 0.2).abs() < 1e-12 && behind.vy.abs() < 1e-12,
        "{behind:?}"
    );
    let right_of = command(Vector3::new(0.2, 0.0, 0.0), 0.0);
    assert!(
        (right_of.vy - 0.2).abs() < 1e-12 && right_of.vx.abs() < 1e-12,
        "{right_of:?}"
    );
    let low = command(Vector3::new(0.0, 0.0, -0.3), 0.0);
    assert!((low.vz - 0.3).abs() < 1e-12, "{low:?}");
    // Yawed clockwise of the target: turn counter-clockwise.
    let turned = command(Vector3::zeros(), -0.1);
    assert!((turned.yaw_rate - 0.15).abs() < 1e-12, "{turned:?}");
    assert!(turned.horizontal_speed() < 1e-12 && turned.vz.abs() < 1e-12);
}

#[test]
fn the_yaw_error_wraps() {
    let t = tracker();
    let p = Vector3::new(0.0, 0.0, 2.0);
    // Target at pi - 0.05, drone at -pi + 0.05: 0.1 rad clockwise, not 2 pi - 0.1 the other way.
    let target = target_of(p, PI - 0.05);
    let cmd = t.command(
        &drone_at(p, -PI + 0.05),
        &target,
        &Vector3::zeros(),
        0.0,
        &WIDE,
    );
    assert!((cmd.yaw_rate + 0.15).abs() < 1e-9, "{cmd:?}");
    assert!(cmd.horizontal_speed() < 1e-12);
}

#[test]
fn saturates_at_the_smaller_limits() {
    let t = tracker();
    let target = target_of(Vector3::new(0.0, 0.0, 3.0), 0.0);
    let far = drone_at(Vector3::new(-10.0, 10.0, 10.0), 3.0);
    let cmd = t.command(&far, &target, &Vector3::zeros(), 0.0, &WIDE);
    assert!(
        (cmd.horizontal_speed() - 1.0).abs() < 1e-12,
        "config: {cmd:?}"
    );
    assert!((cmd.vz + 0.7).abs() < 1e-12);
    assert!((cmd.yaw_rate.abs() - 1.5).abs() < 1e-12);
    let tight = CameraLimits {
        max_horizontal_speed: 0.4,
        max_vertical_speed: 0.2,
        max_yaw_rate: 0.5,
    };
    let cmd = t.command(&far, &target, &Vector3::zeros(), 0.0, &tight);
    assert!(
        (cmd.horizontal_speed() - 0.4).abs() < 1e-12,
        "device: {cmd:?}"
    );
    assert!((cmd.vz + 0.2).abs() < 1e-12);
    assert!((cmd.yaw_rate.abs() - 0.5).abs() < 1e-12);
    tight.check(&cmd).unwrap();
    // Direction kept: world (+10, -10) from a drone yawed 3 rad.
    let world = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), 3.0)
        * Vector3::new(cmd.vx, cmd.vy, 0.0);
    assert!((world.normalize() - Vector3::new(1.0, -1.0, 0.0).normalize()).norm() < 1e-9);
}

#[test]
fn never_nan() {
    let t = tracker();
    let target = target_of(Vector3::new(0.0, 0.0, 3.0), 0.0);
    let mut drone = drone_at(Vector3::new(f64::NAN, 0.0, 1.0), 0.0);
    assert_eq!(
        t.command(&drone, &target, &Vector3::zeros(), 0.0, &WIDE),
        DroneVelocity::ZERO
    );
    drone = drone_at(Vector3::new(0.0, 0.0, 1.0), 0.0);
    let cmd = t.command(
        &drone,
        &target,
        &Vector3::new(f64::INFINITY, 0.0, 0.0),
        f64::NAN,
        &WIDE,
    );
    assert_eq!(cmd, DroneVelocity::ZERO);
    let nan_limits = CameraLimits {
        max_horizontal_speed: f64::NAN,
        max_vertical_speed: -1.0,
        max_yaw_rate: f64::NAN,
    };
    let cmd = t.command(&drone, &target, &Vector3::zeros(), 0.0, &nan_limits);
    assert!(cmd.vx.is_finite() && cmd.vy.is_finite() && cmd.yaw_rate.is_finite());
    assert_eq!(cmd.vz, 0.0);
}

#[test]
fn odometry_frame_is_placed_by_drone_origin() {
    let mut c = TrackingConfig::default();
    c.drone_origin = TransformConfig::new([1.0, 2.0, 0.0], [0.0, 0.0, FRAC_PI_2]);
    let t = CameraTracker::new(c).unwrap();
    // The drone at its odometry origin is at (1, 2, z) in s, facing world +y.
    let target = target_of(Vector3::new(1.0, 2.0, 1.5), FRAC_PI_2);
    let drone = drone_at(Vector3::new(0.0, 0.0, 1.5), 0.0);
    let cmd = t.command(&drone, &target, &Vector3::zeros(), 0.0, &WIDE);
    assert!(is_zero(&cmd), "{cmd:?}");
}

#[test]
fn vertical_optical_axis_falls_back_to_image_x() {
    let t = tracker();
    // A camera looking straight down, image X along world -x (rotated pi about world Z from a
    // down-looking camera with X along +x).
    let down = Isometry3::new(Vector3::new(0.0, 0.0, 4.0), Vector3::x() * PI);
    let mount = Isometry3::new(Vector3::zeros(), Vector3::x() * PI);
    let turned = Isometry3::new(Vector3::zeros(), Vector3::z() * 0.7) * down;
    let (_, yaw) = t.desired_drone_pose(&turned, &mount);
    assert!((yaw - 0.7).abs() < 1e-9, "{yaw}");
}

/// Closed loop on the simulated drone: it converges to the camera target of a mapping that
/// places `so` away from the origin.
#[test]
fn closed_loop_on_the_simulated_drone() {
    let mut world = SimWorld::new(7);
    let mut drone = world.add_drone(&SimDroneConfig::default()).unwrap();
    drone.takeoff().unwrap();
    world.run_for(Duration::from_secs(3), Duration::from_millis(10));
    assert!(drone.state().unwrap().flight.is_airborne());

    let mut mapping = WorkspaceMapping::new(MappingConfig::default()).unwrap();
    mapping.set_so(Vector3::new(-1.0, 0.5, 0.0), 0.6);
    let target = mapping
        .map(&Isometry3::identity(), &Vector3::zeros(), &Vector3::zeros())
        .camera;
    let t = tracker();
    let limits = drone.limits();
    // 30 Hz, as the AR.Drone is commanded; 40 s of simulated time.
    for _ in 0..1200 {
        let state = drone.state().unwrap();
        let cmd = t.command(&state, &target, &Vector3::zeros(), 0.0, &limits);
        drone.set_velocity(cmd).unwrap();
        world.run_for(Duration::from_micros(33_333), Duration::from_millis(1));
    }
    let camera = drone.true_camera_pose();
    let err = (camera.translation.vector - target.translation.vector).norm();
    assert!(err < 0.02, "position error {err}");
    assert!(camera.rotation.angle_to(&target.rotation) < 0.01);
    assert!((wrap_angle(yaw_of(&drone.true_pose()) - (0.6 + PI))).abs() < 0.01);
}

/// Tracks a camera target moved by the mapping's rate control and yaw at 1 kHz, commanding
/// the simulated drone at 30 Hz; returns the final camera position error, m.
fn follow_moving_target(feed_forward: bool) -> f64 {
    let mut world = SimWorld::new(11);
    let mut drone = world.add_drone(&SimDroneConfig::default()).unwrap();
    drone.takeoff().unwrap();
    world.run_for(Duration::from_secs(3), Duration::from_millis(10));
    let mut mapping = WorkspaceMapping::new(MappingConfig::default()).unwrap();
    let hold = Isometry3::identity();
    let zero = Vector3::zeros();
    let start = mapping.map(&hold, &zero, &zero);
    // Settle on the still target first.
    let t = tracker();
    let limits = drone.limits();
    for _ in 0..900 {
        let cmd = t.command(&drone.state().unwrap(), &start.camera, &zero, 0.0, &limits);
        drone.set_velocity(cmd).unwrap();
        world.run_for(Duration::from_micros(33_333), Duration::from_millis(1));
    }
    let mut c = TrackingConfig::default();
    c.feed_forward = feed_forward;
    let t = CameraTracker::new(c).unwrap();
    // Out of the bubble and twisted: so moves at ~0.19 m/s and yaws at 0.075 rad/s.
    let tip = Isometry3::new(Vector3::new(0.08, 0.0, 0.0), Vector3::z() * 0.4);
    let mut out = start;
    for _ in 0..600 {
        let cmd = t.command(
            &drone.state().unwrap(),
            &out.camera,
            &out.camera_linear_velocity,
            out.camera_yaw_rate,
            &limits,
        );
        drone.set_velocity(cmd).unwrap();
        for _ in 0..33 {
            out = mapping.step(&tip, &zero, &zero, 0.001);
            world.step(Duration::from_millis(1));
        }
    }
    assert!(out.so_linear_velocity.norm() > 0.1 && out.so_yaw_rate > 0.05);
    (drone.true_camera_pose().translation.vector - out.camera.translation.vector).norm()
}

#[test]
fn feed_forward_cuts_the_lag_behind_a_moving_target() {
    let with = follow_moving_target(true);
    let without = follow_moving_target(false);
    assert!(with < 0.1 * without, "with {with} m, without {without} m");
    assert!(with < 0.02, "{with}");
}
