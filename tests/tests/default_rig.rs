//! The embedded default rig, built from its configuration text through the CLI's composition
//! root, passes the hal contract suite on every device, all stepped by one world.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use core::time::Duration;

use tandem_hal::contract::{self, ArmOptions, BaseOptions, CameraOptions, HapticOptions};
use tandem_hal::{Clock, FlightState, FlyingCamera, HapticDevice, JointArm, OmniBase};
use tandem_rig::RigConfig;

#[test]
fn every_device_of_the_default_rig_passes_the_contract_suite() {
    let config = RigConfig::embedded_default().unwrap();
    let mut rig = config.build_sim().unwrap();
    let world = &mut rig.world;
    let mut step = |dt: Duration| world.step(dt);

    let haptic =
        contract::haptic_device(&mut rig.haptic, &mut step, &HapticOptions::default()).unwrap();
    let base = contract::omni_base(&mut rig.base, &mut step, &BaseOptions::default()).unwrap();
    let arm = contract::joint_arm(&mut rig.arm, &mut step, &ArmOptions::default()).unwrap();
    let drone =
        contract::flying_camera(&mut rig.drone, &mut step, &CameraOptions::default()).unwrap();
    let total = haptic.checks + base.checks + arm.checks + drone.checks;
    assert_eq!(
        total,
        6 + 8 + 6 + 8,
        "{haptic:?} {base:?} {arm:?} {drone:?}"
    );
}

#[test]
fn one_clock_stamps_every_device_of_the_rig() {
    let mut rig = RigConfig::embedded_default().unwrap().build_sim().unwrap();
    rig.world
        .run_for(Duration::from_millis(250), Duration::from_millis(1));
    let now = rig.world.clock().now();
    assert_eq!(now.as_nanos(), 250_000_000);
    assert_eq!(rig.haptic.sample().unwrap().stamp, now);
    assert_eq!(rig.base.state().unwrap().stamp, now);
    assert_eq!(rig.arm.state().unwrap().stamp, now);
    let drone = rig.drone.state().unwrap();
    assert_eq!(drone.stamp, now);
    assert_eq!(drone.flight, FlightState::Landed);
}

#[test]
fn the_recorded_example_rig_replays_its_stylus() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../config/examples/recorded-stylus.toml");
    let mut rig = RigConfig::load(&path).unwrap().build_sim().unwrap();
    // The recording holds the deadman from 0.5 s and pushes right to y = 0.065 m by 2.5 s.
    rig.world
        .run_for(Duration::from_secs(3), Duration::from_millis(1));
    let s = rig.haptic.sample().unwrap();
    assert!(s.buttons.primary);
    assert!(
        (s.pose.translation.y - 0.065).abs() < 1e-4,
        "{:?}",
        s.pose.translation
    );
}
