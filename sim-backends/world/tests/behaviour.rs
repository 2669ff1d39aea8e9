//! Behaviour of the simulated devices beyond the generic contract.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use core::f64::consts::PI;
use core::time::Duration;

use tandem_hal::{
    Clock, DroneVelocity, Error, ErrorKind, FlightState, FlyingCamera, HapticDevice, JointArm,
    OmniBase, Twist2, Vector3,
};
use tandem_sim::{
    HapticInput, HapticRecording, RecordingError, SimBaseConfig, SimDroneConfig, SimHapticConfig,
    SimLink, SimLwrConfig, SimWorld, Still,
};

const MS: Duration = Duration::from_millis(1);

fn noisy_rig(seed: u64) -> (SimWorld, tandem_sim::SimOmniBase, tandem_sim::SimDrone) {
    let mut world = SimWorld::new(seed);
    let mut base_config = SimBaseConfig::default();
    base_config.odometry_position_noise = 0.05;
    base_config.odometry_heading_noise = 0.05;
    let mut drone_config = SimDroneConfig::default();
    drone_config.position_noise = 0.01;
    drone_config.position_drift = 0.05;
    drone_config.yaw_drift = 0.01;
    let base = world.add_base(&base_config).unwrap();
    let drone = world.add_drone(&drone_config).unwrap();
    (world, base, drone)
}

fn fly_and_drive(seed: u64) -> (tandem_hal::BaseState, tandem_hal::DroneState) {
    let (mut world, mut base, mut drone) = noisy_rig(seed);
    base.enable().unwrap();
    drone.takeoff().unwrap();
    world.run_for(Duration::from_secs(3), MS);
    base.set_twist(Twist2::new(0.4, 0.1, 0.3)).unwrap();
    drone
        .set_velocity(DroneVelocity {
            vx: 0.5,
            vy: 0.0,
            vz: 0.1,
            yaw_rate: 0.2,
        })
        .unwrap();
    world.run_for(Duration::from_secs(5), MS);
    (base.state().unwrap(), drone.state().unwrap())
}

#[test]
fn the_same_seed_gives_the_same_world_bit_for_bit() {
    let a = fly_and_drive(11);
    let b = fly_and_drive(11);
    assert_eq!(a, b);
    let c = fly_and_drive(12);
    assert_ne!(a.0.odometry, c.0.odometry);
    assert_ne!(a.1.pose, c.1.pose);
}

#[test]
fn world_clock_is_shared_and_steps_are_sub_divided() {
    let mut world = SimWorld::new(0);
    let clock = world.clock().clone();
    let mut arm = world.add_lwr(&SimLwrConfig::default()).unwrap();
    world.step(Duration::from_millis(35));
    assert_eq!(clock.now().as_nanos(), 35_000_000);
    assert_eq!(arm.state().unwrap().stamp, clock.now());
    world.run_for(Duration::from_millis(5), Duration::from_millis(2));
    assert_eq!(world.now().as_nanos(), 40_000_000);
    assert_eq!(world.device_count(), 1);
}

#[test]
fn base_drives_a_circle_back_to_its_start() {
    let mut world = SimWorld::new(0);
    let mut config = SimBaseConfig::default();
    config.initial_pose = [1.0, 2.0, 0.5];
    // One twist held for 15 s without repeating it.
    config.command_timeout = 30.0;
    let mut base = world.add_base(&config).unwrap();
    base.enable().unwrap();
    world.run_for(Duration::from_millis(30), MS);
    // Accelerate, drive exactly one turn at constant twist, then compare.
    base.set_twist(Twist2::new(0.5, 0.0, 0.5)).unwrap();
    world.run_for(Duration::from_secs(2), MS);
    let start = base.true_pose();
    let odometry_start = base.state().unwrap().odometry;
    world.run_for(
        Duration::from_secs_f64(2.0 * PI / 0.5),
        Duration::from_micros(500),
    );
    let end = base.true_pose();
    assert!(
        (end.x - start.x).hypot(end.y - start.y) < 2e-3,
        "{start:?} -> {end:?}"
    );
    let odometry_end = base.state().unwrap().odometry;
    assert!((odometry_end.x - odometry_start.x).hypot(odometry_end.y - odometry_start.y) < 2e-3);
    // Wheels agree with the twist through the layout.
    let state = base.state().unwrap();
    let speeds: Vec<f64> = state.wheels.as_slice().iter().map(|w| w.velocity).collect();
    let twist = base.layout().twist_from_wheel_speeds(&speeds);
    assert!(
        (twist.vx - 0.5).abs() < 1e-9 && (twist.wz - 0.5).abs() < 1e-9,
        "{twist:?}"
    );
    assert_eq!(state.wheels.len(), 3);
}

#[test]
fn base_drive_fault_stops_refuses_and_resets() {
    let mut world = SimWorld::new(0);
    let mut base = world.add_base(&SimBaseConfig::default()).unwrap();
    base.enable().unwrap();
    world.run_for(Duration::from_millis(30), MS);
    base.set_twist(Twist2::new(0.8, 0.0, 0.0)).unwrap();
    world.run_for(Duration::from_secs(1), MS);
    base.inject_fault(1, 0x7500);
    world.step(MS);
    let state = base.state().unwrap();
    assert_eq!(
        state.drive.fault.map(|f| (f.wheel, f.code)),
        Some((1, 0x7500))
    );
    assert_eq!(state.wheels.as_slice()[1].fault_code, Some(0x7500));
    assert!(!state.drive.enabled);
    let err = base.set_twist(Twist2::new(0.1, 0.0, 0.0)).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Fault);
    assert!(err.to_string().contains("0x7500"), "{err}");
    // Brakes at the quick-stop deceleration: 0.8 m/s at 2 m/s^2 takes 0.4 s.
    world.run_for(Duration::from_millis(420), MS);
    assert_eq!(base.true_twist(), Twist2::ZERO);
    base.enable().unwrap();
    world.run_for(Duration::from_millis(30), MS);
    let state = base.state().unwrap();
    assert!(state.drive.enabled && state.drive.fault.is_none());
    base.set_twist(Twist2::new(0.1, 0.0, 0.0)).unwrap();
}

#[test]
fn drone_lands_by_itself_on_low_battery_and_refuses_takeoff() {
    let mut world = SimWorld::new(0);
    let mut drone = world.add_drone(&SimDroneConfig::default()).unwrap();
    drone.takeoff().unwrap();
    world.run_for(Duration::from_secs(3), MS);
    assert_eq!(drone.state().unwrap().flight, FlightState::Hovering);
    drone.set_battery(0.1);
    world.step(MS);
    let state = drone.state().unwrap();
    assert!(state.battery_low);
    assert_eq!(state.flight, FlightState::Landing);
    world.run_for(Duration::from_secs(4), MS);
    assert_eq!(drone.state().unwrap().flight, FlightState::Landed);
    let err = drone.takeoff().unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Rejected);
    assert!(err.to_string().contains("battery"), "{err}");
}

#[test]
fn emergency_in_the_air_falls_and_latches_until_cleared_on_the_ground() {
    let mut world = SimWorld::new(0);
    let mut drone = world.add_drone(&SimDroneConfig::default()).unwrap();
    drone.takeoff().unwrap();
    world.run_for(Duration::from_secs(3), MS);
    drone.emergency().unwrap();
    drone.clear_emergency().unwrap();
    world.run_for(Duration::from_millis(100), MS);
    // Still falling: the clear waits for the ground.
    assert_eq!(drone.state().unwrap().flight, FlightState::Emergency);
    assert!(drone.true_pose().translation.z > 0.0);
    world.run_for(Duration::from_secs(1), MS);
    assert_eq!(drone.true_pose().translation.z, 0.0);
    assert_eq!(drone.state().unwrap().flight, FlightState::Landed);
    assert_eq!(drone.land().map_err(|e| e.kind()), Ok(()));
    drone.emergency().unwrap();
    assert_eq!(drone.land().unwrap_err().kind(), ErrorKind::Rejected);
}

#[test]
fn default_camera_mount_looks_at_the_workspace_origin_from_the_default_placement() {
    // `docs/controller.md` §2: the camera 3 m behind (toward the operator, +X of `so`) and 5 m above the
    // origin, looking at it: a level drone there, facing -X, with the default mount.
    let mut config = SimDroneConfig::default();
    config.camera_offset = [0.0; 3];
    let mount = config.camera_mount();
    let drone = tandem_hal::Isometry3::new(Vector3::new(3.0, 0.0, 5.0), Vector3::z() * PI);
    let camera = drone * mount;
    let optical_axis = camera.rotation * Vector3::z();
    let to_origin = (-camera.translation.vector).normalize();
    assert!(
        (optical_axis - to_origin).norm() < 1e-4,
        "{optical_axis:?} vs {to_origin:?}"
    );
    // Image X is horizontal and to the right of the view: right on the screen is -Y of `so`
    // for a camera looking along -X... seen from behind the operator, +Y is the right.
    let image_right = camera.rotation * Vector3::x();
    assert!(image_right.z.abs() < 1e-12);
    assert!(
        (image_right - Vector3::y()).norm() < 1e-9,
        "{image_right:?}"
    );
}

#[test]
fn drone_estimate_is_exact_without_noise_and_drifts_with_it() {
    let mut world = SimWorld::new(5);
    let mut exact_config = SimDroneConfig::default();
    exact_config.initial_pose = [0.0, 0.0, 0.0];
    let mut exact = world.add_drone(&exact_config).unwrap();
    let mut drifting_config = exact_config.clone();
    drifting_config.position_drift = 0.05;
    drifting_config.yaw_drift = 0.02;
    let mut drifting = world.add_drone(&drifting_config).unwrap();
    for d in [&mut exact, &mut drifting] {
        d.takeoff().unwrap();
    }
    world.run_for(Duration::from_secs(3), MS);
    let v = DroneVelocity {
        vx: 0.6,
        vy: -0.2,
        vz: 0.0,
        yaw_rate: 0.3,
    };
    exact.set_velocity(v).unwrap();
    drifting.set_velocity(v).unwrap();
    world.run_for(Duration::from_secs(10), MS);
    let truth = exact.true_pose();
    let estimate = exact.state().unwrap().pose;
    assert!((truth.translation.vector - estimate.translation.vector).norm() < 1e-6);
    let off = (drifting.true_pose().translation.vector
        - drifting.state().unwrap().pose.translation.vector)
        .norm();
    assert!(off > 0.01, "drift {off}");
}

#[test]
fn frozen_and_disconnected_links_are_visible_to_a_watchdog() {
    let mut world = SimWorld::new(0);
    let mut base = world.add_base(&SimBaseConfig::default()).unwrap();
    let mut arm = world.add_lwr(&SimLwrConfig::default()).unwrap();
    let mut drone = world.add_drone(&SimDroneConfig::default()).unwrap();
    let mut haptic = world
        .add_haptic(&SimHapticConfig::default(), Still(HapticInput::rest()))
        .unwrap();
    world.step(MS);
    let frozen = SimLink {
        frozen: true,
        ..SimLink::default()
    };
    base.set_link(frozen);
    arm.set_link(frozen);
    drone.set_link(frozen);
    haptic.set_link(frozen);
    let stamp = world.now();
    world.run_for(Duration::from_millis(100), MS);
    assert_eq!(base.state().unwrap().stamp, stamp);
    assert_eq!(arm.state().unwrap().stamp, stamp);
    assert_eq!(drone.state().unwrap().stamp, stamp);
    assert_eq!(haptic.sample().unwrap().stamp, stamp);
    let cut = SimLink {
        disconnected: true,
        ..SimLink::default()
    };
    base.set_link(cut);
    arm.set_link(cut);
    drone.set_link(cut);
    haptic.set_link(cut);
    assert_eq!(base.state().unwrap_err().kind(), ErrorKind::Disconnected);
    assert_eq!(
        base.quick_stop().unwrap_err().kind(),
        ErrorKind::Disconnected
    );
    assert_eq!(arm.state().unwrap_err().kind(), ErrorKind::Disconnected);
    assert_eq!(
        drone.emergency().unwrap_err().kind(),
        ErrorKind::Disconnected
    );
    assert_eq!(haptic.sample().unwrap_err().kind(), ErrorKind::Disconnected);
    base.set_link(SimLink::default());
    world.step(MS);
    assert_eq!(base.state().unwrap().stamp, world.now());
}

#[test]
fn arm_lags_its_target_and_refuses_commands_outside_command_mode() {
    let mut world = SimWorld::new(0);
    let config = SimLwrConfig::default();
    let mut arm = world.add_lwr(&config).unwrap();
    let mut target = config.initial_positions;
    target[0] += 0.01;
    arm.command_positions(target).unwrap();
    world.run_for(Duration::from_millis(10), MS);
    // One time constant: 1 - 1/e of the way (within the velocity limit here).
    let moved = arm.true_positions()[0] - config.initial_positions[0];
    assert!(
        (moved / 0.01 - (1.0 - (-1.0f64).exp())).abs() < 1e-6,
        "{moved}"
    );
    let state = arm.state().unwrap();
    assert!(state.torque[0] > 0.0, "torque follows the tracking error");
    assert_eq!(state.commanded, target);
    arm.set_arm_link(tandem_hal::ArmLink {
        mode: tandem_hal::LinkMode::Monitor,
        ..state.link
    });
    let err = arm.command_positions(config.initial_positions).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Rejected);
    assert!(err.to_string().contains("monitor"), "{err}");
}

#[test]
fn haptic_velocity_is_the_finite_difference_of_the_script() {
    let mut world = SimWorld::new(0);
    let mut haptic = world
        .add_haptic(&SimHapticConfig::default(), |t: f64, _: &Vector3<f64>| {
            HapticInput {
                position: Vector3::new(0.01 * t, -0.02 * t, 0.0),
                orientation: tandem_hal::UnitQuaternion::from_euler_angles(0.0, 0.0, 0.1 * t),
                buttons: tandem_hal::Buttons {
                    primary: t > 0.5,
                    ..tandem_hal::Buttons::NONE
                },
            }
        })
        .unwrap();
    world.run_for(Duration::from_secs(1), MS);
    let s = haptic.sample().unwrap();
    assert!(
        (s.velocity - Vector3::new(0.01, -0.02, 0.0)).norm() < 1e-9,
        "{:?}",
        s.velocity
    );
    assert!((s.angular_velocity - Vector3::new(0.0, 0.0, 0.1)).norm() < 1e-9);
    assert!(s.buttons.primary);
    // Forces beyond the maximum are refused and the previous force stays.
    haptic.set_force(Vector3::new(1.0, 0.0, 0.0)).unwrap();
    assert_eq!(
        haptic
            .set_force(Vector3::new(4.0, 0.0, 0.0))
            .unwrap_err()
            .kind(),
        ErrorKind::LimitExceeded
    );
    assert_eq!(haptic.force(), Vector3::new(1.0, 0.0, 0.0));
}

const RECORDING: &str = "\
# a stylus pushed right, then twisted, holding the deadman
t, x, y, z, yaw, primary
0.0, 0.00, 0.00, 0.0, 0.0, 0
1.0, 0.00, 0.04, 0.0, 0.0, 1
2.0, 0.00, 0.04, 0.0, 0.5, true
";

#[test]
fn haptic_recording_interpolates_and_holds() {
    let recording = HapticRecording::parse(RECORDING).unwrap();
    assert_eq!(recording.duration(), 2.0);
    let mid = recording.input_after(0.5);
    assert!((mid.position.y - 0.02).abs() < 1e-12);
    assert!(!mid.buttons.primary);
    let twist = recording.input_after(1.5);
    assert!((twist.orientation.euler_angles().2 - 0.25).abs() < 1e-9);
    assert!(twist.buttons.primary);
    assert_eq!(recording.input_after(10.0), recording.input_after(2.0));
    let looped = recording.clone().looped(true);
    assert!((looped.input_after(2.5).position.y - 0.02).abs() < 1e-12);

    // Replayed by the device from when it is added to the world.
    let mut world = SimWorld::new(0);
    world.step(Duration::from_secs(7));
    let mut haptic = world
        .add_haptic(&SimHapticConfig::default(), recording)
        .unwrap();
    world.run_for(Duration::from_millis(1500), MS);
    let s = haptic.sample().unwrap();
    assert!((s.pose.translation.y - 0.04).abs() < 1e-9);
    assert!(s.buttons.primary);
}

#[test]
fn haptic_recording_errors_name_the_line_and_column() {
    let bad_number = "t,x,y,z\n0,0,0,0\n0.1,0,zero,0\n";
    match HapticRecording::parse(bad_number).unwrap_err() {
        RecordingError::Row { line, column, .. } => assert_eq!((line, column.as_str()), (3, "y")),
        other => panic!("{other}"),
    }
    let backwards = "t,x,y,z\n0.5,0,0,0\n0.2,0,0,0\n";
    let err = HapticRecording::parse(backwards).unwrap_err();
    assert_eq!(
        err.to_string(),
        "line 3, column `t`: time 0.2 s does not increase (previous 0.5 s)"
    );
    let missing = "t,x,y\n0,0,0\n";
    assert!(
        HapticRecording::parse(missing)
            .unwrap_err()
            .to_string()
            .contains("`z`")
    );
    let unknown = "t,x,y,z,w\n";
    assert!(
        HapticRecording::parse(unknown)
            .unwrap_err()
            .to_string()
            .contains("unknown column `w`")
    );
    assert!(matches!(
        HapticRecording::parse("t,x,y,z\n"),
        Err(RecordingError::Empty)
    ));
    let path = std::env::temp_dir().join(format!("tandem-missing-{}.csv", std::process::id()));
    assert!(matches!(
        HapticRecording::from_file(&path),
        Err(RecordingError::Io { .. })
    ));
    let file = std::env::temp_dir().join(format!("tandem-recording-{}.csv", std::process::id()));
    std::fs::write(&file, RECORDING).unwrap();
    assert_eq!(HapticRecording::from_file(&file).unwrap().duration(), 2.0);
    std::fs::remove_file(&file).unwrap();
}

#[test]
fn configs_name_the_bad_key() {
    let mut world = SimWorld::new(0);
    let mut base = SimBaseConfig::default();
    base.max_linear_speed = -1.0;
    assert_eq!(world.add_base(&base).unwrap_err().key, "max_linear_speed");
    let mut base = SimBaseConfig::default();
    base.wheel_count = 2;
    let err = world.add_base(&base).unwrap_err();
    assert_eq!(err.key, "wheel_count");
    assert!(err.reason.contains("at least 3"), "{err}");
    let mut drone = SimDroneConfig::default();
    drone.takeoff_climb_rate = 2.0;
    assert_eq!(
        world.add_drone(&drone).unwrap_err().key,
        "takeoff_climb_rate"
    );
    let mut arm = SimLwrConfig::default();
    arm.initial_positions[1] = 3.0;
    let err = world.add_lwr(&arm).unwrap_err();
    assert_eq!(err.key, "initial_positions");
    assert!(err.reason.contains("q2"), "{err}");
    let mut haptic = SimHapticConfig::default();
    haptic.workspace_half_extents[2] = 0.0;
    let err = world
        .add_haptic(&haptic, Still(HapticInput::rest()))
        .unwrap_err();
    assert_eq!(
        err.to_string(),
        "`workspace_half_extents`: z: must be a positive number, got 0"
    );
    assert_eq!(
        err.within("haptic.sim").key,
        "haptic.sim.workspace_half_extents"
    );
    assert_eq!(world.device_count(), 0);
}

#[test]
fn base_without_fresh_twists_ramps_to_zero_at_its_limit_and_holds() {
    let mut world = SimWorld::new(0);
    let config = SimBaseConfig::default();
    let limits = config.limits();
    let mut base = world.add_base(&config).unwrap();
    base.enable().unwrap();
    world.run_for(Duration::from_millis(30), MS);
    // Repeated every cycle, the twist is reached and kept.
    let twist = Twist2::new(0.8, 0.0, 0.5);
    for _ in 0..2000 {
        base.set_twist(twist).unwrap();
        world.step(MS);
    }
    assert_eq!(base.true_twist(), twist);
    // Not repeated: held for `command_timeout`, then braked at the acceleration limits.
    // The last twist came one step ago.
    let timeout = Duration::from_secs_f64(config.command_timeout);
    world.run_for(timeout - MS, MS);
    assert_eq!(base.true_twist(), twist);
    let mut previous = base.true_twist();
    let mut stopped_after = None;
    for i in 1..=2000 {
        world.step(MS);
        let now = base.true_twist();
        let dv = (now.vx - previous.vx).hypot(now.vy - previous.vy);
        assert!(
            dv <= limits.max_linear_acceleration * 1e-3 + 1e-12,
            "{previous:?} -> {now:?}"
        );
        assert!((now.wz - previous.wz).abs() <= limits.max_angular_acceleration * 1e-3 + 1e-12);
        assert!(now.linear_speed() <= previous.linear_speed() + 1e-12);
        if now == Twist2::ZERO && stopped_after.is_none() {
            stopped_after = Some(i);
        }
        previous = now;
    }
    // 0.8 m/s at 1 m/s^2: 0.8 s; then it stays stopped.
    let stopped_after = stopped_after.unwrap();
    assert!((799..=801).contains(&stopped_after), "{stopped_after} ms");
    assert_eq!(base.true_twist(), Twist2::ZERO);
    assert_eq!(base.state().unwrap().commanded, twist);
    // A fresh command is obeyed again.
    for _ in 0..100 {
        base.set_twist(Twist2::new(0.1, 0.0, 0.0)).unwrap();
        world.step(MS);
    }
    assert!((base.true_twist().vx - 0.1).abs() < 1e-12);
}

#[test]
fn haptic_without_fresh_forces_renders_zero() {
    let mut world = SimWorld::new(0);
    let config = SimHapticConfig::default();
    let mut haptic = world
        .add_haptic(&config, Still(HapticInput::rest()))
        .unwrap();
    let force = Vector3::new(0.0, 1.0, 0.5);
    for _ in 0..100 {
        haptic.set_force(force).unwrap();
        world.step(MS);
    }
    assert_eq!(haptic.force(), force);
    // The last force came one step ago.
    world.run_for(Duration::from_secs_f64(config.command_timeout) - MS, MS);
    assert_eq!(haptic.force(), force);
    world.step(MS);
    assert_eq!(haptic.force(), Vector3::zeros());
    assert_eq!(haptic.commanded_force(), force);
    world.run_for(Duration::from_secs(1), MS);
    assert_eq!(haptic.force(), Vector3::zeros());
    haptic.set_force(force).unwrap();
    assert_eq!(haptic.force(), force);
}

#[test]
fn command_timeouts_are_validated_and_default_when_absent() {
    let base: SimBaseConfig = toml::from_str("max_linear_speed = 1.0").unwrap();
    assert_eq!(base.command_timeout, 0.1);
    let haptic: SimHapticConfig = toml::from_str("max_force = 3.0").unwrap();
    assert_eq!(haptic.command_timeout, 0.05);
    let mut world = SimWorld::new(0);
    let mut base = SimBaseConfig::default();
    base.command_timeout = 0.0;
    assert_eq!(world.add_base(&base).unwrap_err().key, "command_timeout");
    let mut haptic = SimHapticConfig::default();
    haptic.command_timeout = f64::NAN;
    let err = world
        .add_haptic(&haptic, Still(HapticInput::rest()))
        .unwrap_err();
    assert_eq!(err.key, "command_timeout");
}

#[test]
fn drone_without_fresh_commands_hovers() {
    let mut world = SimWorld::new(0);
    let config = SimDroneConfig::default();
    let mut drone = world.add_drone(&config).unwrap();
    drone.takeoff().unwrap();
    world.run_for(Duration::from_secs(5), MS);
    assert!(drone.state().unwrap().flight.is_airborne());
    let v = DroneVelocity {
        vx: 0.5,
        vy: 0.0,
        vz: 0.0,
        yaw_rate: 0.2,
    };
    for _ in 0..2000 {
        drone.set_velocity(v).unwrap();
        world.step(MS);
    }
    let flying = drone.state().unwrap();
    assert!(flying.velocity.x > 0.45, "{:?}", flying.velocity);
    // Unrenewed: obeyed for `command_timeout`, then the drone brakes to a hover.
    world.run_for(Duration::from_secs_f64(config.command_timeout) - MS, MS);
    assert!(drone.state().unwrap().velocity.x > 0.4);
    world.run_for(Duration::from_secs(3), MS);
    let hovering = drone.state().unwrap();
    assert!(hovering.velocity.norm() < 1e-2, "{:?}", hovering.velocity);
    assert!(hovering.yaw_rate.abs() < 1e-2, "{}", hovering.yaw_rate);
    assert!(hovering.flight.is_airborne());
    // A fresh command is obeyed again.
    for _ in 0..2000 {
        drone.set_velocity(v).unwrap();
        world.step(MS);
    }
    assert!(drone.state().unwrap().velocity.x > 0.45);

    let parsed: SimDroneConfig = toml::from_str("max_horizontal_speed = 2.0").unwrap();
    assert_eq!(parsed.command_timeout, 0.3);
    let mut bad = SimDroneConfig::default();
    bad.command_timeout = 0.0;
    assert_eq!(world.add_drone(&bad).unwrap_err().key, "command_timeout");
}
