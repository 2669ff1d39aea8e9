//! Cycle-period jitter of the EtherCAT base at 1 kHz over a veth pair, on the wall clock.
//!
//! ethercrab's raw-socket task drives one end of a veth pair; three emulated CSV drives answer
//! on a raw socket at the other end, inside a network namespace. The loop calls `cycle()` on a
//! 1 ms deadline (sleep to 300 us before it, then spin) with the drives enabled and a twist
//! commanded. Measured: the period between cycle starts, and the cycle's own duration (the
//! round trip plus the logic). Before it, in the same run, the same deadline loop runs bare
//! (no EtherCAT) so that what the machine does to any 1 ms loop can be told apart from what
//! the driver adds.
//!
//! Run as root: `cargo bench -p tandem-ethercat --bench jitter` (60 s with the driver after 20 s
//! bare; `ECAT_JITTER_SECONDS=10` for less).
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
use tandem_ethercat_emulator::{EmulatedChain, RawEthernet, serve_raw};
use tandem_hal::{Clock, MonotonicClock, OmniBase, Twist2};
use tandem_test_support::netns::VethNamespace;
use tandem_test_support::timing::{percentile, us, wait_until};

const CYCLE: Duration = Duration::from_millis(1);

fn report(name: &str, periods: &mut [Duration], busy: &mut [Duration]) {
    periods.sort_unstable();
    busy.sort_unstable();
    let late = periods.iter().filter(|p| **p >= CYCLE * 2).count();
    println!(
        "{name:>10}: {} cycles; period p50 {} us, p99 {} us, p99.9 {} us, max {} us; \
         cycle time p50 {} us, p99 {} us, max {} us; periods >= 2 ms: {late}",
        periods.len(),
        us(percentile(periods, 0.5)),
        us(percentile(periods, 0.99)),
        us(percentile(periods, 0.999)),
        us(percentile(periods, 1.0)),
        us(percentile(busy, 0.5)),
        us(percentile(busy, 0.99)),
        us(percentile(busy, 1.0)),
    );
}

/// A 1 ms deadline loop running `work` for `seconds`; returns (periods, work durations).
fn deadline_loop(seconds: u64, mut work: impl FnMut()) -> (Vec<Duration>, Vec<Duration>) {
    let cycles = usize::try_from(seconds * 1000).unwrap();
    let mut periods = Vec::with_capacity(cycles);
    let mut busy = Vec::with_capacity(cycles);
    let start = Instant::now();
    let mut last = start;
    for k in 1..=cycles {
        wait_until(start + CYCLE * u32::try_from(k).unwrap());
        let began = Instant::now();
        periods.push(began - last);
        last = began;
        work();
        busy.push(began.elapsed());
    }
    (periods, busy)
}

fn main() {
    let seconds = tandem_test_support::timing::bench_seconds("ECAT_JITTER_SECONDS", 60);
    let ns = match VethNamespace::create("ecat-jit") {
        Ok(ns) => ns,
        Err(e) => {
            println!("EtherCAT jitter benchmark NOT RUN: a veth pair in a netns needs root: {e}");
            return;
        }
    };
    let clock = MonotonicClock::new();
    let chain = Arc::new(Mutex::new(EmulatedChain::csv_drives(3)));
    let stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = mpsc::channel();
    let emulator = {
        let iface = ns.device_iface().to_string();
        let chain = Arc::clone(&chain);
        let stop = Arc::clone(&stop);
        ns.spawn_inside(move || {
            let mut link = RawEthernet::open(&iface, Duration::from_millis(20)).unwrap();
            ready_tx.send(()).unwrap();
            serve_raw(&mut link, &stop, |f| chain.lock().process(f, clock.now())).unwrap()
        })
        .unwrap()
    };
    ready_rx.recv().unwrap();

    let bare_seconds = (seconds / 3).max(1);
    let (mut bare_periods, mut bare_busy) = deadline_loop(bare_seconds, || {});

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
    let mut failures = 0u64;
    let (mut periods, mut busy) = deadline_loop(seconds, || {
        if base.cycle().is_err() {
            failures += 1;
        }
    });
    stop.store(true, Ordering::Release);
    let served = emulator.join().unwrap();

    println!(
        "1 kHz deadline loop, {bare_seconds} s bare then {seconds} s with the EtherCAT base (3 CSV drives over veth, {}):",
        base.sync_mode()
    );
    report("bare", &mut bare_periods, &mut bare_busy);
    report("ethercat", &mut periods, &mut busy);
    println!(
        "cycles with a wrong working counter or a lost frame: {failures}; emulator {served:?}; base {:?}",
        base.stats()
    );
}
