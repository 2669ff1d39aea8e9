//! Benchmarks of the simulated world's hot path: one 1 ms lockstep of every device, as the
//! simulated rig runs it a thousand times per simulated second.
#![allow(missing_docs, clippy::unwrap_used)]

use core::time::Duration;
use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use tandem_hal::wheels::WheelLayout;
use tandem_hal::{DroneVelocity, FlyingCamera, HapticDevice, JointArm, OmniBase, Twist2, Vector3};
use tandem_sim::{
    HapticInput, SimBaseConfig, SimDroneConfig, SimHapticConfig, SimLwrConfig, SimWorld,
};

fn world_step(c: &mut Criterion) {
    let mut world = SimWorld::new(1);
    let mut haptic = world
        .add_haptic(&SimHapticConfig::default(), |t: f64, _: &Vector3<f64>| {
            HapticInput {
                position: Vector3::new(0.03 * t.sin(), 0.03 * t.cos(), 0.0),
                ..HapticInput::rest()
            }
        })
        .unwrap();
    let mut base_config = SimBaseConfig::default();
    base_config.odometry_position_noise = 0.01;
    let mut base = world.add_base(&base_config).unwrap();
    let mut arm = world.add_lwr(&SimLwrConfig::default()).unwrap();
    let mut drone_config = SimDroneConfig::default();
    drone_config.position_noise = 0.01;
    drone_config.position_drift = 0.01;
    let mut drone = world.add_drone(&drone_config).unwrap();
    base.enable().unwrap();
    drone.takeoff().unwrap();
    world.run_for(Duration::from_secs(3), Duration::from_millis(1));
    base.set_twist(Twist2::new(0.3, 0.1, 0.2)).unwrap();
    drone
        .set_velocity(DroneVelocity {
            vx: 0.3,
            vy: 0.0,
            vz: 0.0,
            yaw_rate: 0.1,
        })
        .unwrap();
    let mut target = arm.state().unwrap().measured;

    c.bench_function("sim_world_step_1ms_four_devices", |b| {
        b.iter(|| world.step(black_box(Duration::from_millis(1))))
    });

    c.bench_function("sim_world_step_and_io_1ms_four_devices", |b| {
        b.iter(|| {
            world.step(Duration::from_millis(1));
            let s = haptic.sample().unwrap();
            haptic.set_force(-10.0 * s.pose.translation.vector).unwrap();
            black_box(base.state().unwrap());
            target[0] = (target[0] + 1e-5).min(1.0);
            arm.command_positions(target).unwrap();
            black_box(drone.state().unwrap());
        })
    });
}

fn wheel_kinematics(c: &mut Criterion) {
    let layout = WheelLayout::three_wheel(0.35, 0.1).unwrap();
    let mut speeds = [0.0; 3];
    c.bench_function("wheel_speeds_and_odometry_three_wheels", |b| {
        b.iter(|| {
            layout.wheel_speeds(black_box(&Twist2::new(0.3, -0.1, 0.4)), &mut speeds);
            black_box(layout.twist_from_wheel_speeds(&speeds))
        })
    });
}

criterion_group!(benches, world_step, wheel_kinematics);
criterion_main!(benches);
