//! The simulated world's step, and the trait calls a controller cycle makes, do not allocate:
//! counted by a global allocator that counts on the measuring thread only.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use core::time::Duration;

use tandem_hal::{DroneVelocity, FlyingCamera, HapticDevice, JointArm, OmniBase, Twist2, Vector3};
use tandem_sim::{
    HapticInput, HapticRecording, SimBaseConfig, SimDroneConfig, SimHapticConfig, SimLwrConfig,
    SimWorld,
};
use tandem_test_support::{CountingAllocator, counted};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn stepping_the_world_and_cycling_through_the_traits_does_not_allocate() {
    let mut world = SimWorld::new(9);
    let recording = HapticRecording::parse("t,x,y,z,primary\n0,0,0,0,1\n1,0,0.05,0,1\n")
        .unwrap()
        .looped(true);
    let mut haptic = world
        .add_haptic(&SimHapticConfig::default(), recording)
        .unwrap();
    let mut base_config = SimBaseConfig::default();
    base_config.odometry_position_noise = 0.01;
    let mut base = world.add_base(&base_config).unwrap();
    let mut arm = world.add_lwr(&SimLwrConfig::default()).unwrap();
    let mut drone_config = SimDroneConfig::default();
    drone_config.position_noise = 0.01;
    drone_config.yaw_drift = 0.01;
    let mut drone = world.add_drone(&drone_config).unwrap();
    base.enable().unwrap();
    drone.takeoff().unwrap();
    world.run_for(Duration::from_secs(3), Duration::from_millis(1));
    let mut target = arm.state().unwrap().measured;

    let ((), allocations) = counted(|| {
        for i in 0..2000 {
            world.step(Duration::from_millis(1));
            let s = haptic.sample().unwrap();
            haptic
                .set_force_clamped(-50.0 * s.pose.translation.vector)
                .unwrap();
            let _ = haptic.info();
            base.set_twist_clamped(Twist2::new(0.2, 0.0, 0.1)).unwrap();
            let _ = base.state().unwrap();
            target[0] = 0.1 * (i as f64 * 1e-3).sin();
            arm.command_positions(target).unwrap();
            let _ = arm.state().unwrap();
            drone
                .set_velocity(DroneVelocity {
                    vx: 0.2,
                    vy: 0.0,
                    vz: 0.0,
                    yaw_rate: 0.1,
                })
                .unwrap();
            let _ = drone.state().unwrap();
            // Refusals build their error values without allocating too.
            assert!(haptic.set_force(Vector3::new(10.0, 0.0, 0.0)).is_err());
        }
    });
    assert_eq!(allocations, 0, "allocations in 2000 cycles");
    let (_, check) = counted(|| Box::new(1u8));
    assert_eq!(check, 1, "the counter counts");
    let _ = HapticInput::rest();
}
