//! The period of the frames the EtherCAT emulator answers, stamped on the emulator's side,
//! with the master cycling at 1 kHz over a veth pair; next to the bare deadline loop of the
//! same run (`docs/performance.md`, "EtherCAT emulator: period of the answered frames").
//!
//! The project's `EthercatBase` (ethercrab's raw-socket task on one veth end) cycles on 1 ms
//! absolute deadlines (`tandem_io::DeadlineWait`) with three enabled drives and a twist;
//! three emulated CSV drives answer through `serve_raw_idle` on the other end, inside a network
//! namespace, with their time moved on every 1 ms tick between frames. Each answered frame is
//! stamped when the emulator has processed it. What the emulator adds shows as the difference
//! between its periods and the bare loop's.
//!
//! Run as root: `cargo bench -p tandem-ethercat --bench emulator_period` (20 s bare, 20 s
//! with the line; `ECAT_PERIOD_SECONDS=N` for another length). Without root it prints NOT
//! RUN; `--test` / `--list` (as `cargo test --benches` passes) run one second.
#![allow(
    missing_docs,
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing
)]
#![allow(clippy::disallowed_methods, clippy::print_stdout)] // A wall-clock benchmark.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use parking_lot::Mutex;
use tandem_ethercat::{EthercatBase, EthercatBaseConfig, Transport};
use tandem_ethercat_emulator::{EmulatedChain, RawEthernet, serve_raw_idle};
use tandem_hal::{Clock, MonotonicClock, OmniBase, Twist2};
use tandem_io::DeadlineWait;
use tandem_test_support::netns::VethNamespace;
use tandem_test_support::timing::{Periods, bare_deadline_loop};

const CYCLE: Duration = Duration::from_millis(1);

fn main() {
    let seconds = tandem_test_support::timing::bench_seconds("ECAT_PERIOD_SECONDS", 20);
    let ns = match VethNamespace::create("ecat-per") {
        Ok(ns) => ns,
        Err(e) => {
            println!(
                "EtherCAT emulator period benchmark NOT RUN: a veth pair in a netns needs root: {e}"
            );
            return;
        }
    };
    let clock = MonotonicClock::new();
    let chain = Arc::new(Mutex::new(EmulatedChain::csv_drives(3)));
    let stop = Arc::new(AtomicBool::new(false));
    let measuring = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = mpsc::channel();
    let emulator = {
        let iface = ns.device_iface().to_string();
        let chain = Arc::clone(&chain);
        let stop = Arc::clone(&stop);
        let measuring = Arc::clone(&measuring);
        ns.spawn_inside(move || {
            let mut link = RawEthernet::open(&iface, Duration::from_millis(20)).unwrap();
            let mut stamps: Vec<Instant> =
                Vec::with_capacity(usize::try_from(seconds * 2000 + 1000).unwrap());
            ready_tx.send(()).unwrap();
            let stats = serve_raw_idle(
                &mut link,
                &stop,
                &clock,
                CYCLE,
                |f| {
                    let answered = chain.lock().process(f, clock.now());
                    if answered && measuring.load(Ordering::Relaxed) {
                        stamps.push(Instant::now());
                    }
                    answered
                },
                |now| chain.lock().advance(now),
            )
            .unwrap();
            (stats, stamps)
        })
        .unwrap()
    };
    ready_rx.recv().unwrap();

    let mut config = EthercatBaseConfig::default();
    config.interface = ns.master_iface().to_string();
    config.pdu_timeout = 1.0;
    config.dc_sync_iterations = 1000;
    let mut base = EthercatBase::connect(
        Transport::Interface(ns.master_iface().to_string()),
        clock,
        &config,
    )
    .unwrap();
    for _ in 0..5 {
        base.cycle().unwrap();
    }
    base.enable().unwrap();
    for _ in 0..50 {
        base.cycle().unwrap();
    }
    base.set_twist(Twist2::new(0.2, 0.0, 0.1)).unwrap();

    let total = Duration::from_secs(seconds);
    let bare = Periods::of(&bare_deadline_loop(CYCLE, total));

    let mut wait = DeadlineWait::new().unwrap();
    let cycles = seconds * 1000;
    let mut failures = 0u64;
    measuring.store(true, Ordering::Relaxed);
    let start = clock.now();
    for k in 1..=cycles {
        let deadline = start + CYCLE * u32::try_from(k).unwrap();
        wait.until(&[], &clock, deadline).unwrap();
        if base.cycle().is_err() {
            failures += 1;
        }
    }
    measuring.store(false, Ordering::Relaxed);
    stop.store(true, Ordering::Release);
    let (stats, stamps) = emulator.join().unwrap();
    let answered = Periods::of(&stamps);

    println!(
        "1 ms cycle, {seconds} s each, 3 emulated CSV drives over veth ({}):",
        base.sync_mode()
    );
    println!("  bare deadline loop        : {bare}");
    println!("  frames the emulator answers: {answered}");
    println!("cycles with a wrong working counter or a lost frame: {failures}; emulator {stats:?}");
}
