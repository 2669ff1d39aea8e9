#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]
//! The driver over a real raw socket: ethercrab's AF_PACKET task on one end of a veth pair, the
//! emulated chain on a raw socket at the other end, inside a network namespace. Needs root
//! (CI runs as root); where the machine forbids it the test says so in one line on stderr and
//! skips (a failure with `TANDEM_REQUIRE_NETNS=1`).

use core::time::Duration;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;

use parking_lot::Mutex;
use tandem_cia402::DriveState;
use tandem_ethercat::{EthercatBase, EthercatError, Transport};
use tandem_ethercat_emulator::{EmulatedChain, RawEthernet, RawServeStats, serve_raw};
use tandem_hal::{Clock, ManualClock, OmniBase, Twist2};
use tandem_test_support::netns::{VethNamespace, serial, veth_or_loud};

mod common;
use common::{assert_twist_reached, assert_wheels_follow, test_config};

const PERIOD: Duration = Duration::from_millis(1);

/// The chain answering on the namespace's end of the pair until `stop`; returns once its
/// socket is open, so that no frame of the master is lost.
fn serve_chain(
    ns: &VethNamespace,
    chain: Arc<Mutex<EmulatedChain>>,
    clock: ManualClock,
    stop: Arc<AtomicBool>,
) -> std::thread::JoinHandle<RawServeStats> {
    let iface = ns.device_iface().to_string();
    let (ready_tx, ready_rx) = mpsc::channel();
    let thread = ns
        .spawn_inside(move || {
            let mut link = RawEthernet::open(&iface, Duration::from_millis(20)).unwrap();
            ready_tx.send(()).unwrap();
            serve_raw(&mut link, &stop, |frame| {
                chain.lock().process(frame, clock.now())
            })
            .unwrap()
        })
        .unwrap();
    ready_rx.recv().unwrap();
    thread
}

#[test]
fn over_veth_the_driver_reaches_op_runs_ten_thousand_cycles_and_stops_on_a_lost_subdevice() {
    let _one_at_a_time = serial();
    let Some(ns) = veth_or_loud("ecat-drv") else {
        return;
    };
    let clock = ManualClock::new();
    let chain = Arc::new(Mutex::new(EmulatedChain::csv_drives(3)));
    let stop = Arc::new(AtomicBool::new(false));
    let emulator = serve_chain(&ns, Arc::clone(&chain), clock.clone(), Arc::clone(&stop));

    // Generous: a reply later than the PDU timeout is fatal to ethercrab's TX/RX task.
    let config = test_config(ns.master_iface(), 2.0);
    let mut base = EthercatBase::connect(
        Transport::Interface(ns.master_iface().to_string()),
        clock.clone(),
        &config,
    )
    .unwrap();
    assert_eq!(base.drives().len(), 3);
    let step = |base: &mut EthercatBase<ManualClock>| {
        clock.advance(PERIOD);
        base.cycle()
    };
    for _ in 0..5 {
        step(&mut base).unwrap();
    }
    base.enable().unwrap();
    for _ in 0..20 {
        step(&mut base).unwrap();
    }
    let twist = Twist2::new(0.15, -0.05, 0.2);
    for _ in 0..10_000 {
        // Streamed every cycle like the controller does: a twist not renewed goes stale.
        base.set_twist(twist).unwrap();
        step(&mut base).unwrap();
    }
    assert_twist_reached(&base.state().unwrap(), twist);
    assert_eq!(base.stats().working_counter_errors, 0);
    assert_wheels_follow(&chain.lock());

    chain.lock().disconnect_from(1);
    let err = step(&mut base).unwrap_err();
    assert!(
        matches!(
            err,
            EthercatError::WorkingCounter {
                got: 3,
                expected: 9
            }
        ),
        "{err}"
    );
    let _ = step(&mut base);
    assert_eq!(
        chain.lock().drive(0).unwrap().state(),
        DriveState::QuickStopActive
    );

    stop.store(true, Ordering::Release);
    let stats = emulator.join().unwrap();
    assert!(stats.served > 10_000, "{stats:?}");
    assert_eq!(stats.send_errors, 0, "{stats:?}");
}
