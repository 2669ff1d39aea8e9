//! Property tests: whatever is commanded, in whatever order, no simulated device ever exceeds a
//! limit it documents.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::needless_range_loop
)]

use core::time::Duration;

use proptest::prelude::*;
use tandem_hal::{
    DroneVelocity, FlightState, FlyingCamera, HapticDevice, JointArm, OmniBase, Twist2, Vector3,
};
use tandem_sim::{
    HapticInput, SimBaseConfig, SimDroneConfig, SimHapticConfig, SimLwrConfig, SimWorld,
};

const EPS: f64 = 1e-9;

/// A fixed seed: the suite explores the same cases on every run (set `PROPTEST_CASES` to explore
/// more locally).
fn config() -> ProptestConfig {
    ProptestConfig {
        cases: 128,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x7a4d_e11a),
        ..ProptestConfig::default()
    }
}

fn step_ms() -> impl Strategy<Value = u64> {
    prop_oneof![1u64..=3, 4u64..=60]
}

#[derive(Clone, Debug)]
enum BaseOp {
    Twist(f64, f64, f64),
    Enable,
    Disable,
    QuickStop,
    Fault(usize),
    Step(u64),
}

fn base_op() -> impl Strategy<Value = BaseOp> {
    prop_oneof![
        4 => (-2.0..2.0f64, -2.0..2.0f64, -2.0..2.0f64).prop_map(|(a, b, c)| BaseOp::Twist(a, b, c)),
        1 => Just(BaseOp::Enable),
        1 => Just(BaseOp::Disable),
        1 => Just(BaseOp::QuickStop),
        1 => (0usize..4).prop_map(BaseOp::Fault),
        6 => step_ms().prop_map(BaseOp::Step),
    ]
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn base_never_exceeds_speed_or_acceleration(seed in any::<u64>(), ops in prop::collection::vec(base_op(), 1..80)) {
        let mut config = SimBaseConfig::default();
        config.odometry_position_noise = 0.02;
        config.odometry_heading_noise = 0.02;
        let limits = config.limits();
        let stop_rate = config.quick_stop_deceleration.max(limits.max_linear_acceleration);
        let stop_angular = config.quick_stop_angular_deceleration.max(limits.max_angular_acceleration);
        let mut world = SimWorld::new(seed);
        let mut base = world.add_base(&config).unwrap();
        base.enable().unwrap();
        for op in ops {
            match op {
                BaseOp::Twist(vx, vy, wz) => {
                    let t = Twist2::new(vx, vy, wz);
                    let result = base.set_twist(t);
                    if limits.check(&t).is_err() {
                        prop_assert!(result.is_err(), "twist beyond limits accepted: {t:?}");
                    }
                }
                BaseOp::Enable => base.enable().unwrap(),
                BaseOp::Disable => base.disable().unwrap(),
                BaseOp::QuickStop => base.quick_stop().unwrap(),
                BaseOp::Fault(w) => base.inject_fault(w, 0x2310),
                BaseOp::Step(ms) => {
                    let before = base.true_twist();
                    let drive_before = base.state().unwrap().drive;
                    let dt = Duration::from_millis(ms);
                    world.step(dt);
                    let after = base.true_twist();
                    let state = base.state().unwrap();
                    let normal = drive_before.enabled && !drive_before.quick_stop && drive_before.fault.is_none()
                        && state.drive.enabled && !state.drive.quick_stop && state.drive.fault.is_none();
                    let (lin, ang) = if normal {
                        (limits.max_linear_acceleration, limits.max_angular_acceleration)
                    } else {
                        (stop_rate, stop_angular)
                    };
                    let secs = dt.as_secs_f64();
                    prop_assert!(after.linear_speed() <= limits.max_linear_speed + EPS, "{after:?}");
                    prop_assert!(after.wz.abs() <= limits.max_angular_speed + EPS, "{after:?}");
                    let dv = (after.vx - before.vx).hypot(after.vy - before.vy);
                    prop_assert!(dv <= lin * secs + EPS, "planar acceleration {} > {lin}", dv / secs);
                    prop_assert!((after.wz - before.wz).abs() <= ang * secs + EPS);
                    prop_assert!(state.odometry.x.is_finite() && state.odometry.theta.abs() <= core::f64::consts::PI);
                    prop_assert_eq!(state.twist, after);
                }
            }
        }
    }
}

#[derive(Clone, Debug)]
enum ArmOp {
    Command(Vec<f64>),
    Step(u64),
}

fn arm_op() -> impl Strategy<Value = ArmOp> {
    prop_oneof![
        2 => prop::collection::vec(prop_oneof![9 => -3.5..3.5f64, 1 => Just(f64::NAN)], 7).prop_map(ArmOp::Command),
        3 => step_ms().prop_map(ArmOp::Step),
    ]
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn arm_never_leaves_its_limits(ops in prop::collection::vec(arm_op(), 1..80), time_constant in 0.0..0.05f64) {
        let mut config = SimLwrConfig::default();
        config.tracking_time_constant = time_constant;
        let limits = config.limits();
        let mut world = SimWorld::new(0);
        let mut arm = world.add_lwr(&config).unwrap();
        for op in ops {
            match op {
                ArmOp::Command(q) => {
                    let q: [f64; 7] = q.try_into().unwrap();
                    let result = arm.command_positions(q);
                    prop_assert_eq!(result.is_ok(), limits.check_positions(&q).is_ok());
                }
                ArmOp::Step(ms) => {
                    let before = arm.true_positions();
                    let dt = Duration::from_millis(ms);
                    world.step(dt);
                    let after = arm.state().unwrap();
                    prop_assert!(limits.check_positions(&after.measured).is_ok(), "{:?}", after.measured);
                    for i in 0..7 {
                        let speed = (after.measured[i] - before[i]).abs() / dt.as_secs_f64();
                        prop_assert!(speed <= limits.max_velocity[i] * (1.0 + 1e-9) + EPS, "joint {i} at {speed} rad/s");
                        prop_assert!(after.velocity[i].abs() <= limits.max_velocity[i] * (1.0 + 1e-9) + EPS);
                        prop_assert!(after.torque[i].abs() <= limits.max_torque[i]);
                    }
                }
            }
        }
    }
}

#[derive(Clone, Debug)]
enum DroneOp {
    Takeoff,
    Land,
    Hover,
    Emergency,
    Clear,
    Velocity(f64, f64, f64, f64),
    Battery(f64),
    Step(u64),
}

fn drone_op() -> impl Strategy<Value = DroneOp> {
    prop_oneof![
        1 => Just(DroneOp::Takeoff),
        1 => Just(DroneOp::Land),
        1 => Just(DroneOp::Hover),
        1 => Just(DroneOp::Emergency),
        1 => Just(DroneOp::Clear),
        1 => (0.0..1.0f64).prop_map(DroneOp::Battery),
        5 => (-4.0..4.0f64, -4.0..4.0f64, -1.5..1.5f64, -3.5..3.5f64)
            .prop_map(|(a, b, c, d)| DroneOp::Velocity(a, b, c, d)),
        8 => prop_oneof![1u64..=20, 100u64..=2000].prop_map(DroneOp::Step),
    ]
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn drone_never_exceeds_its_limits(seed in any::<u64>(), ops in prop::collection::vec(drone_op(), 1..80)) {
        let mut config = SimDroneConfig::default();
        config.position_noise = 0.01;
        config.position_drift = 0.01;
        config.yaw_drift = 0.01;
        let limits = config.limits();
        let mut world = SimWorld::new(seed);
        let mut drone = world.add_drone(&config).unwrap();
        for op in ops {
            match op {
                DroneOp::Takeoff => { let _ = drone.takeoff(); }
                DroneOp::Land => { let _ = drone.land(); }
                DroneOp::Hover => drone.hover().unwrap(),
                DroneOp::Emergency => drone.emergency().unwrap(),
                DroneOp::Clear => drone.clear_emergency().unwrap(),
                DroneOp::Battery(b) => drone.set_battery(b),
                DroneOp::Velocity(vx, vy, vz, yaw_rate) => {
                    let v = DroneVelocity { vx, vy, vz, yaw_rate };
                    let result = drone.set_velocity(v);
                    prop_assert_eq!(result.is_ok(), limits.check(&v).is_ok());
                }
                DroneOp::Step(ms) => {
                    world.step(Duration::from_millis(ms));
                    let state = drone.state().unwrap();
                    let v = drone.true_velocity();
                    prop_assert!(v.x.hypot(v.y) <= limits.max_horizontal_speed + EPS, "{v:?}");
                    if state.flight != FlightState::Emergency {
                        prop_assert!(v.z.abs() <= limits.max_vertical_speed + EPS, "{v:?} in {:?}", state.flight);
                    }
                    prop_assert!(drone.true_yaw_rate().abs() <= limits.max_yaw_rate + EPS);
                    let z = drone.true_pose().translation.z;
                    prop_assert!((0.0..=config.max_altitude).contains(&z), "z = {z}");
                    prop_assert!((0.0..=1.0).contains(&state.battery));
                    if state.battery_low {
                        prop_assert!(!matches!(state.flight, FlightState::Flying | FlightState::Hovering | FlightState::TakingOff));
                    }
                    if state.flight == FlightState::Landed {
                        prop_assert!(z == 0.0);
                    }
                }
            }
        }
    }

    #[test]
    fn haptic_tip_stays_in_the_workspace_and_forces_within_max(
        positions in prop::collection::vec((prop_oneof![9 => -1.0..1.0f64, 1 => Just(f64::NAN)], -1.0..1.0f64, -1.0..1.0f64), 1..60),
        forces in prop::collection::vec((-10.0..10.0f64, -10.0..10.0f64, -10.0..10.0f64), 1..60),
    ) {
        let config = SimHapticConfig::default();
        let half = Vector3::from(config.workspace_half_extents);
        let mut world = SimWorld::new(3);
        let script = positions.clone();
        let mut haptic = world
            .add_haptic(&config, move |t: f64, _: &Vector3<f64>| {
                let i = ((t * 1000.0).round() as usize) % script.len();
                let (x, y, z) = script[i];
                HapticInput { position: Vector3::new(x, y, z), ..HapticInput::rest() }
            })
            .unwrap();
        for (fx, fy, fz) in forces {
            let f = Vector3::new(fx, fy, fz);
            let accepted = haptic.set_force(f).is_ok();
            prop_assert_eq!(accepted, f.norm() <= config.max_force);
            prop_assert!(haptic.force().norm() <= config.max_force + EPS);
            world.step(Duration::from_millis(1));
            let s = haptic.sample().unwrap();
            let p = s.pose.translation.vector;
            for k in 0..3 {
                prop_assert!(p[k].abs() <= half[k] + EPS, "{p:?}");
            }
            prop_assert!(s.velocity.iter().all(|v| v.is_finite()));
        }
    }
}
