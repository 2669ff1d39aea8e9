//! The controller on the rigs the CLI builds: the recorded example rig's stylus, replayed in
//! lockstep through the runtime, drives the base through the bubble's boundary and yaws the
//! camera, with noisy sensors and no fault.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use core::time::Duration;
use std::path::Path;

use tandem_controller::mapping::MappingMode;
use tandem_controller::runtime::{Devices, Runtime};
use tandem_controller::supervisor::Mode;
use tandem_hal::camera::yaw_of;
use tandem_rig::RigConfig;

#[test]
fn the_recorded_example_rig_drives_the_base_and_yaws_the_camera() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let config = RigConfig::load(&root.join("config/examples/recorded-stylus.toml")).unwrap();
    let sim = config.build_sim().unwrap();
    let mut world = sim.world;
    let base = sim.base.clone();
    let devices = Devices {
        haptic: sim.haptic,
        base: sim.base,
        arm: sim.arm,
        drone: sim.drone,
    };
    let dt = Duration::from_secs_f64(config.controller.period());
    let mut runtime = Runtime::new(config.controller, devices, world.clock().clone()).unwrap();
    runtime.start().unwrap();

    let mut engaged_at = None;
    let mut rate_cycles = 0;
    let mut max_so_yaw: f64 = 0.0;
    for i in 0..8900 {
        world.step(dt);
        let out = *runtime.cycle(false, false);
        assert_ne!(out.mode, Mode::Fault, "{:?}", out.diagnostics.fault);
        if out.mode == Mode::Engaged {
            engaged_at.get_or_insert(i);
            let mapping = out.diagnostics.mapping.unwrap();
            rate_cycles += usize::from(mapping.mode == MappingMode::Rate);
            max_so_yaw = max_so_yaw.max(yaw_of(&mapping.so));
        }
    }
    // The deadman goes down at 0.5 s.
    let engaged_at = engaged_at.unwrap();
    assert!(
        (495..520).contains(&engaged_at),
        "engaged at cycle {engaged_at}"
    );
    // From about 2 s to 5 s the stylus is beyond R_V = 0.05 m to the right.
    assert!(rate_cycles > 2000, "{rate_cycles} cycles in rate mode");
    let pose = base.true_pose();
    assert!(pose.y > 0.15, "the base did not drive right: {pose:?}");
    // Twisted 0.6 rad for 2 s: (1 - 0.35/0.6) * 0.6 rad/s.
    assert!(max_so_yaw > 0.4, "so yawed {max_so_yaw} rad");
    // Released at 9 s.
    world.step(Duration::from_millis(200));
    assert_eq!(runtime.cycle(false, false).mode, Mode::Disengaged);
    assert_eq!(runtime.stats().command_errors, [0; 4]);
}
