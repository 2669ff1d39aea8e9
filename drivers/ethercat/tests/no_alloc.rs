#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]
//! The cyclic path allocates nothing once running: one `cycle()` (the ethercrab exchange and
//! the logic) and the `OmniBase` calls of a control loop, counted on the calling thread (the
//! emulator's thread is not the driver's).

use core::time::Duration;
use std::sync::Arc;

use parking_lot::Mutex;
use tandem_ethercat::{EthercatBase, EthercatBaseConfig, Transport};
use tandem_ethercat_emulator::{EmulatedChain, InProcessLink};
use tandem_hal::{ManualClock, OmniBase, Twist2};
use tandem_test_support::{CountingAllocator, counted};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn a_cycle_and_the_control_calls_do_not_allocate() {
    let clock = ManualClock::new();
    let chain = Arc::new(Mutex::new(EmulatedChain::csv_drives(3)));
    let transport = {
        let chain = Arc::clone(&chain);
        let clock = clock.clone();
        Transport::custom(move |tx, rx| {
            InProcessLink::spawn(tx, rx, chain, clock).map(|link| Box::new(link) as _)
        })
    };
    let mut config = EthercatBaseConfig::default();
    config.pdu_timeout = 1.0;
    config.dc_sync_iterations = 10;
    let mut base = EthercatBase::connect(transport, clock.clone(), &config).unwrap();
    let step = |base: &mut EthercatBase<ManualClock>| {
        clock.advance(Duration::from_millis(1));
        base.cycle().unwrap();
    };
    for _ in 0..5 {
        step(&mut base);
    }
    base.enable().unwrap();
    for _ in 0..20 {
        step(&mut base);
    }
    let ((), allocations) = counted(|| {
        for i in 0..500 {
            let twist = Twist2::new(0.1 + f64::from(i) * 1e-4, 0.0, 0.05);
            base.set_twist(twist).unwrap();
            step(&mut base);
            let state = base.state().unwrap();
            assert!(state.drive.enabled);
        }
    });
    assert_eq!(allocations, 0);
}
