#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]
//! The core's cycle and the control calls allocate nothing once built, through enable,
//! motion, a fault, the controlled disable and a quick stop.

mod common;

use common::Rig;
use tandem_hal::Twist2;
use tandem_test_support::{CountingAllocator, counted};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn the_cycle_and_the_control_calls_do_not_allocate() {
    let mut rig = Rig::new();
    rig.run(3);
    let ((), allocations) = counted(|| {
        rig.core.enable().unwrap();
        rig.run(10);
        for i in 0..500 {
            let twist = Twist2::new(0.1 + f64::from(i) * 1e-4, 0.0, 0.05);
            rig.core.set_twist(twist).unwrap();
            rig.cycle();
            let state = rig.core.state();
            assert!(state.drive.enabled);
        }
        rig.drives[1].inject_fault(0x2310);
        rig.run(5);
        assert!(rig.core.drive_status().fault.is_some());
        rig.core.enable().unwrap();
        rig.run(10);
        rig.core.disable(rig.now);
        rig.run(600);
        rig.core.quick_stop();
        rig.run(5);
        let _ = rig.core.state();
    });
    assert_eq!(allocations, 0);
}
