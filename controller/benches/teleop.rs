//! Benchmarks of the controller's cycle: `Teleop::step` alone (pure, on inputs captured from a
//! simulated rig), and a whole runtime cycle on the simulated devices (reads, step, sends) next
//! to the world step it runs beside.
#![allow(missing_docs, clippy::unwrap_used, clippy::expect_used)]

use core::time::Duration;
use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use tandem_controller::config::ControllerConfig;
use tandem_controller::runtime::{Devices, Runtime};
use tandem_controller::supervisor::Mode;
use tandem_controller::teleop::{DeviceLimits, Teleop, TeleopInputs};
use tandem_hal::{
    Buttons, Clock, ErrorKind, FlyingCamera, HapticDevice, JointArm, OmniBase, UnitQuaternion,
    Vector3,
};
use tandem_sim::{
    HapticInput, SimBaseConfig, SimDroneConfig, SimHapticConfig, SimLwrConfig, SimWorld,
};

/// A stylus pushing into the bubble's wall while twisting: the step's most expensive branch
/// (rate mode, camera yaw, tracking, force).
fn stylus(t: f64, _force: &Vector3<f64>) -> HapticInput {
    HapticInput {
        position: Vector3::new(-0.06 + 0.01 * t.sin(), 0.02 * t.cos(), 0.01),
        orientation: UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5 * (0.3 * t).sin()),
        buttons: Buttons {
            primary: true,
            ..Buttons::NONE
        },
    }
}

fn teleop(c: &mut Criterion) {
    let mut world = SimWorld::new(1);
    let mut haptic = world
        .add_haptic(&SimHapticConfig::default(), stylus)
        .unwrap();
    let mut base = world.add_base(&SimBaseConfig::default()).unwrap();
    let mut arm = world.add_lwr(&SimLwrConfig::default()).unwrap();
    // No battery drain: criterion runs far longer than a battery lasts, and a landed drone
    // would take the tracking branch out of the measurement.
    let mut drone_config = SimDroneConfig::default();
    drone_config.battery_drain_flying = 0.0;
    drone_config.battery_drain_landed = 0.0;
    let mut drone = world.add_drone(&drone_config).unwrap();
    let config = ControllerConfig::default();
    let dt = Duration::from_millis(1);
    let limits = DeviceLimits {
        haptic: haptic.info(),
        base: base.limits(),
        arm: arm.limits(),
        camera: drone.limits(),
    };
    base.enable().unwrap();
    drone.takeoff().unwrap();
    world.run_for(Duration::from_secs(6), dt);

    // Inputs captured once; the tip moves a little per iteration so nothing is constant.
    let inputs = TeleopInputs {
        now: world.now(),
        haptic: haptic.sample().map_err(|_| ErrorKind::Other),
        base: base.state().map_err(|_| ErrorKind::Other),
        arm: arm.state().map_err(|_| ErrorKind::Other),
        drone: drone.state().map_err(|_| ErrorKind::Other),
        command_errors: [None; 4],
        estop: false,
        reset: false,
    };
    let mut teleop = Teleop::new(config, limits).unwrap();
    assert_eq!(teleop.step(&inputs, 1e-3).mode, Mode::Engaged);
    let mut i = 0u32;
    c.bench_function("teleop/step_engaged_rate_mode", |b| {
        b.iter(|| {
            i = i.wrapping_add(1);
            let mut input = inputs;
            if let Ok(h) = input.haptic.as_mut() {
                h.pose.translation.vector.y += 1e-6 * f64::from(i % 1000);
            }
            black_box(teleop.step(black_box(&input), 1e-3))
        })
    });
    let last = teleop.step(&inputs, 1e-3);
    assert_eq!(last.mode, Mode::Engaged);
    assert_eq!(last.diagnostics.clik.map(|c| c.saturated), Some(0));

    let devices = Devices {
        haptic: haptic.clone(),
        base: base.clone(),
        arm: arm.clone(),
        drone: drone.clone(),
    };
    let mut runtime = Runtime::new(config, devices, world.clock().clone()).unwrap();
    runtime.start().unwrap();
    for _ in 0..100 {
        world.step(dt);
        runtime.cycle(false, false);
    }
    assert_eq!(runtime.last_outputs().map(|o| o.mode), Some(Mode::Engaged));
    c.bench_function("runtime/world_step_plus_cycle", |b| {
        b.iter(|| {
            world.step(dt);
            black_box(runtime.cycle(false, false).mode)
        })
    });
    // The whole measurement ran the engaged branch.
    assert_eq!(runtime.last_outputs().map(|o| o.mode), Some(Mode::Engaged));
    assert!(matches!(
        runtime.last_outputs().map(|o| o.drone),
        Some(tandem_controller::teleop::DroneCommand::Velocity(_))
    ));
    c.bench_function("runtime/world_step_alone", |b| {
        b.iter(|| {
            world.step(dt);
            black_box(world.clock().now())
        })
    });
}

criterion_group!(benches, teleop);
criterion_main!(benches);
