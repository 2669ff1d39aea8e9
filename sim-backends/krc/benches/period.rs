//! The emulated KRC's measurement period on the wall clock, at FRI cycles of 1 and 2 ms.
//!
//! `KrcEmulator::run_with` runs on its own thread, with the KRL program `friStart` once the
//! quality allows it. A minimal codec remote on the benchmark's thread answers every
//! measurement at once with the mirror (what `FriRemote` does; this one also stamps each
//! arrival with `Instant::now()`, so the interval is taken where a remote sees it). The
//! quality and state each measurement carries give the share of time spent commanding at OK
//! or better and back in monitor mode. Next to it, in the same run, `bare_deadline_loop` of
//! the same period: what the machine does to any loop of that period.
//!
//! Run: `cargo bench -p tandem-krc-emulator --bench period` (20 s per cycle;
//! `KRC_PERIOD_SECONDS=5` for less). `--test`/`--list` (what `cargo test --benches` passes)
//! runs a 1 s smoke.
#![allow(
    missing_docs,
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing
)]
#![allow(clippy::disallowed_methods, clippy::print_stdout)] // A wall-clock benchmark.

use std::net::UdpSocket;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use tandem_fri::codec::{CMD_SIZE, CmdData, CmdFlags, FriQuality, FriState, Header, MsrData};
use tandem_hal::{Clock as _, MonotonicClock};
use tandem_krc_emulator::{KrcEmulator, KrcEmulatorConfig, KrcStats};
use tandem_test_support::timing::{Periods, bare_deadline_loop};

/// What the remote saw of one run.
struct Seen {
    periods: Periods,
    /// Measurements in command mode at quality OK or better.
    commanding: u64,
    /// Measurements in monitor mode after the first in command mode (fallbacks).
    monitor_after_start: u64,
    /// Measurements below OK after the first in command mode.
    below_ok_after_start: u64,
    after_start: u64,
    stats: KrcStats,
}

fn run(cycle: Duration, total: Duration) -> Seen {
    let remote = UdpSocket::bind("127.0.0.1:0").unwrap();
    remote
        .set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let mut config = KrcEmulatorConfig::default().ephemeral();
    config.remote = remote.local_addr().unwrap();
    config.cycle = cycle.as_secs_f64();
    let clock = MonotonicClock::new();
    let mut krc = KrcEmulator::bind(&config, clock.now()).unwrap();
    krc.fri_open(cycle, clock.now()).unwrap();
    let addr = krc.local_addr();
    let stop = Arc::new(AtomicBool::new(false));
    let thread = {
        let stop = Arc::clone(&stop);
        std::thread::spawn(move || {
            let clock = MonotonicClock::new();
            krc.run_with(&clock, &stop, |krc, now| {
                if krc.state() == FriState::Monitor && krc.quality().at_least(FriQuality::Ok) {
                    let _ = krc.fri_start(now);
                }
            })
            .unwrap();
            krc.stats()
        })
    };
    let cycles = (total.as_nanos() / cycle.as_nanos()) as usize;
    let mut arrivals = Vec::with_capacity(cycles + 16);
    let mut buf = [0u8; 2048];
    let mut out = [0u8; CMD_SIZE];
    let (mut seq, mut commanding, mut after_start, mut monitor, mut below) = (0u16, 0, 0, 0, 0);
    let mut started = false;
    let end = Instant::now() + total;
    while Instant::now() < end {
        let Ok((len, _)) = remote.recv_from(&mut buf) else {
            continue;
        };
        let at = Instant::now();
        let Ok(msr) = MsrData::decode(&buf[..len]) else {
            continue;
        };
        // Answer first, as a remote must (`docs/protocols/fri.md` §2.2): the mirror, which in
        // command mode holds the arm where it is.
        seq = seq.wrapping_add(1);
        let mut cmd = CmdData {
            head: Header::cmd(seq, msr.head.send_seq),
            ..CmdData::default()
        };
        cmd.cmd.flags = CmdFlags::POSITION;
        cmd.cmd.jnt_pos = msr.commanded_joint_positions();
        cmd.encode(&mut out);
        let _ = remote.send_to(&out, addr);
        arrivals.push(at);
        started |= msr.intf.state == FriState::Command;
        if started {
            after_start += 1;
            let ok = msr.intf.quality.at_least(FriQuality::Ok);
            match msr.intf.state {
                FriState::Command if ok => commanding += 1,
                FriState::Monitor => monitor += 1,
                _ => {}
            }
            if !ok {
                below += 1;
            }
        }
    }
    stop.store(true, Ordering::Release);
    let stats = thread.join().unwrap();
    Seen {
        periods: Periods::of(&arrivals),
        commanding,
        monitor_after_start: monitor,
        below_ok_after_start: below,
        after_start,
        stats,
    }
}

fn pct(part: u64, whole: u64) -> f64 {
    if whole == 0 {
        0.0
    } else {
        part as f64 * 100.0 / whole as f64
    }
}

fn main() {
    let seconds = tandem_test_support::timing::bench_seconds("KRC_PERIOD_SECONDS", 20);
    let total = Duration::from_secs(seconds);
    println!("emulated KRC measurement period on the wall clock, {seconds} s per row");
    for ms in [1u64, 2] {
        let cycle = Duration::from_millis(ms);
        let seen = run(cycle, total);
        let bare = Periods::of(&bare_deadline_loop(cycle, total));
        println!("cycle {ms} ms");
        println!("  emulator run (as the remote receives): {}", seen.periods);
        println!("  bare deadline loop, same period:       {bare}");
        println!(
            "  after friStart: {:.3} % of measurements in command mode at OK or better, {:.3} % in monitor mode, {:.3} % below OK ({} measurements)",
            pct(seen.commanding, seen.after_start),
            pct(seen.monitor_after_start, seen.after_start),
            pct(seen.below_ok_after_start, seen.after_start),
            seen.after_start
        );
        let s = seen.stats;
        println!(
            "  KRC: sent {} on time {} late {} missed {} fallbacks {} dropped {:?}",
            s.msr_sent, s.cmd_on_time, s.cmd_late, s.cmd_missed, s.fallbacks_to_monitor, s.drops
        );
    }
}
