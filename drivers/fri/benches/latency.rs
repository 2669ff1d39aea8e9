//! Round-trip latency of the FRI remote at 1 kHz over loopback, on the wall clock.
//!
//! A minimal KRC made with the codec sends a measurement every millisecond to a
//! [`FriRemote`] on its own I/O thread and waits for the answer; the round trip is from
//! `sendto` of the measurement to `recvfrom` of its answer. An answer that has not arrived when
//! one cycle after the measurement left is a miss (the KRC would count it). In the same run, the KRC's
//! own timer loop is measured bare (how late it wakes for each 1 ms deadline), so that what the
//! machine does to any 1 ms loop can be told apart from what the remote adds.
//!
//! Run: `cargo bench -p tandem-fri --bench latency` (60 s; `FRI_LATENCY_SECONDS=10` for less).
#![allow(
    missing_docs,
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing
)]
#![allow(clippy::disallowed_methods, clippy::print_stdout)] // A wall-clock benchmark.

use std::net::{IpAddr, Ipv4Addr, UdpSocket};
use std::time::{Duration, Instant};

use tandem_fri::codec::{
    CMD_SIZE, CmdData, FriControl, FriQuality, FriState, Header, MSR_SIZE, MsrData,
};
use tandem_fri::{FriRemote, FriRemoteConfig};
use tandem_hal::MonotonicClock;
use tandem_test_support::timing::{percentile, us, wait_until};

const CYCLE: Duration = Duration::from_millis(1);

fn main() {
    let seconds = tandem_test_support::timing::bench_seconds("FRI_LATENCY_SECONDS", 60);
    let localhost = IpAddr::V4(Ipv4Addr::LOCALHOST);
    let krc = UdpSocket::bind((localhost, 0)).unwrap();
    let mut config = FriRemoteConfig::for_krc(localhost);
    config.bind = localhost;
    config.port = 0;
    config.krc_port = krc.local_addr().unwrap().port();
    let remote = FriRemote::connect(&config, MonotonicClock::new())
        .unwrap()
        .spawn()
        .unwrap();
    let target = remote.local_addr();

    let mut msr = MsrData::default();
    msr.intf.state = FriState::Command;
    msr.intf.quality = FriQuality::Perfect;
    msr.intf.desired_msr_sample_time = CYCLE.as_secs_f32();
    msr.intf.desired_cmd_sample_time = CYCLE.as_secs_f32();
    msr.robot.power = 0x7f;
    msr.robot.control = FriControl::Position;
    let mut out = [0u8; MSR_SIZE];
    let mut answer = [0u8; CMD_SIZE + 1];

    let cycles = seconds * 1000;
    let mut round_trips = Vec::with_capacity(cycles as usize);
    let mut lateness = Vec::with_capacity(cycles as usize);
    let mut misses = 0u64;
    let mut wrong = 0u64;
    let start = Instant::now() + Duration::from_millis(100);
    for k in 0..cycles {
        let deadline = start + CYCLE * (k as u32);
        wait_until(deadline);
        lateness.push(Instant::now().saturating_duration_since(deadline));
        msr.head = Header::msr(k as u16, k.wrapping_sub(1) as u16);
        msr.encode(&mut out);
        let sent = Instant::now();
        krc.send_to(&out, target).unwrap();
        // Wait for the answer for one cycle after the send (a late wake-up of this loop is
        // the bare loop's figure, not the remote's miss).
        let next = sent + CYCLE;
        loop {
            let left = next.saturating_duration_since(Instant::now());
            if left.is_zero() {
                misses += 1;
                break;
            }
            krc.set_read_timeout(Some(left)).unwrap();
            match krc.recv_from(&mut answer) {
                Ok((len, _)) => match CmdData::decode(&answer[..len]) {
                    Ok(cmd) if cmd.head.refl_seq == k as u16 => {
                        round_trips.push(sent.elapsed());
                        break;
                    }
                    // A late answer to an earlier measurement: already counted as a miss.
                    _ => wrong += 1,
                },
                Err(_) => {
                    misses += 1;
                    break;
                }
            }
        }
    }
    round_trips.sort_unstable();
    lateness.sort_unstable();
    println!(
        "FRI round trip at 1 kHz over loopback, {seconds} s ({cycles} cycles), remote on its own thread"
    );
    println!(
        "round trip  p50 {} us  p99 {} us  p99.9 {} us  max {} us  misses {misses} ({:.4} %)  late answers {wrong}",
        us(percentile(&round_trips, 0.5)),
        us(percentile(&round_trips, 0.99)),
        us(percentile(&round_trips, 0.999)),
        us(round_trips.last().copied().unwrap_or_default()),
        misses as f64 * 100.0 / cycles as f64
    );
    println!(
        "bare loop   p50 {} us  p99 {} us  p99.9 {} us  max {} us  (how late the KRC loop itself woke)",
        us(percentile(&lateness, 0.5)),
        us(percentile(&lateness, 0.99)),
        us(percentile(&lateness, 0.999)),
        us(lateness.last().copied().unwrap_or_default())
    );
    println!("remote: {:?}", remote.stats());
}
