//! The drives' periodic output over a real UDP bus on loopback, pumped at the times of a
//! `ManualClock`: heartbeats and event-timer TPDOs stay on the grid of their first deadline
//! when pumps come late (one frame per late pump, missed periods skipped, never a burst or a
//! shifted phase), and the loop's wait ends at the drives' next deadline or at a frame.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use core::time::Duration;
use std::net::SocketAddr;

use tandem_canopen::{CanBus, CanFrame, NmtState, NodeId, UdpBus};
use tandem_canopen_emulator::{DriveEmulatorConfig, UdpDrives};
use tandem_hal::{Clock, ManualClock, MonoTime, MonotonicClock};
use tandem_io::Woke;

const ID: u8 = 3;
const PERIOD_MS: u64 = 10;

fn loopback() -> SocketAddr {
    "127.0.0.1:0".parse().unwrap()
}

fn ms(t: u64) -> MonoTime {
    MonoTime::from_nanos(t * 1_000_000)
}

/// A master's UDP bus and the drives' (node `ID`, heartbeat every `PERIOD_MS`), each the
/// other's peer.
fn bench() -> (UdpBus, UdpDrives) {
    let mut master = UdpBus::bind(loopback()).unwrap();
    let udp = UdpBus::with_peers(loopback(), &[master.local_addr().unwrap()]).unwrap();
    master.add_peer(udp.local_addr().unwrap());
    let mut config = DriveEmulatorConfig::new(ID);
    config.heartbeat_ms = PERIOD_MS as u16;
    (master, UdpDrives::new(udp, [config]).unwrap())
}

/// Every frame the master has been sent until `total` have arrived (loopback delivers at
/// once, but the wait costs nothing when it has).
fn receive(master: &mut UdpBus, total: usize, into: &mut Vec<CanFrame>) {
    let clock = MonotonicClock::new();
    let give_up = clock.now() + Duration::from_secs(5);
    while into.len() < total && clock.now() < give_up {
        match master.try_recv().unwrap() {
            Some(f) => into.push(f),
            None => master.wait_readable(Duration::from_millis(50)).unwrap(),
        }
    }
}

/// Pumps at each of `times` (ms); returns, per pump, the heartbeats the drive sent there.
fn pump_at(drives: &mut UdpDrives, times: &[u64]) -> Vec<(u64, u64)> {
    let mut sent = Vec::new();
    for &t in times {
        let before = drives.drives()[0].node().stats().heartbeats;
        drives.pump(ms(t)).unwrap();
        let n = drives.drives()[0].node().stats().heartbeats - before;
        if n > 0 {
            sent.push((t, n));
        }
    }
    sent
}

/// Pumps every ms with stalls: 1 s of simulated time, a pump every 1 ms except three gaps of
/// 25, 37 and 10.5 ms; the pumps within 1 ms after a grid point are exactly on the grid.
fn late_pumps() -> Vec<u64> {
    let mut times = Vec::new();
    let mut t = 0;
    while t <= 1000 {
        times.push(t);
        t += match t {
            203 => 25,
            504 => 37,
            // Lands at 790, then 791.. as usual: a stall ending right on a deadline.
            780 => 10,
            _ => 1,
        };
    }
    times
}

#[test]
fn heartbeats_keep_their_grid_when_pumps_come_late() {
    let (mut master, mut drives) = bench();
    let times = late_pumps();
    let sent = pump_at(&mut drives, &times);
    // Boot at 0, heartbeats due at 10, 20, ... 1000: 100 deadlines. The stall 203 -> 228
    // swallows 210 and 220 into one heartbeat (at 228), 504 -> 541 swallows 510..540 (one at
    // 541): 100 - 1 - 3 = 96 heartbeats, one per late pump and never more.
    assert!(sent.iter().all(|&(_, n)| n == 1), "a burst: {sent:?}");
    assert_eq!(sent.len(), 96, "{sent:?}");
    let late: Vec<u64> = sent
        .iter()
        .map(|&(t, _)| t)
        .filter(|t| t % PERIOD_MS != 0)
        .collect();
    assert_eq!(
        late,
        [228, 541],
        "only the pumps ending a stall are off the grid"
    );
    // After each stall the grid resumes where it was: 230 and 550, not 238 or 551.
    let at = |t| sent.iter().any(|&(s, _)| s == t);
    assert!(at(230) && at(550) && at(790) && at(800), "{sent:?}");

    // Every one of them went over UDP: the boot-up and the 96 heartbeats.
    let mut frames = Vec::new();
    receive(&mut master, 97, &mut frames);
    let node = NodeId::new(ID).unwrap();
    assert_eq!(frames.first(), Some(&NmtState::BootUp.heartbeat(node)));
    let heartbeats = frames
        .iter()
        .filter(|f| **f == NmtState::PreOperational.heartbeat(node))
        .count();
    assert_eq!(heartbeats, 96);
    assert_eq!(frames.len(), 97);
    assert_eq!(drives.udp().stats().sent, 97);
}

/// An expedited SDO download of a u16 (CiA 301: 0x2B).
fn sdo_u16(index: u16, sub: u8, value: u16) -> CanFrame {
    let [il, ih] = index.to_le_bytes();
    let [vl, vh] = value.to_le_bytes();
    CanFrame::new(0x600 + u16::from(ID), &[0x2B, il, ih, sub, vl, vh, 0, 0]).unwrap()
}

#[test]
fn event_timer_tpdos_keep_their_grid_when_pumps_come_late() {
    let (mut master, mut drives) = bench();
    let mut frames = Vec::new();
    drives.pump(ms(0)).unwrap();
    receive(&mut master, 1, &mut frames);
    // TPDO1 (statusword, asynchronous) every PERIOD_MS, no heartbeat, then operational: all
    // by the master's frames over UDP.
    master.send(&sdo_u16(0x1800, 5, PERIOD_MS as u16)).unwrap();
    master.send(&sdo_u16(0x1017, 0, 0)).unwrap();
    master
        .send(&CanFrame::new(0, &[0x01, ID]).unwrap())
        .unwrap();
    let clock = ManualClock::new();
    clock.set(ms(1));
    // The frames are on their way through loopback: the wait ends when they are seen (a
    // wait that ends at the drives' heartbeat deadline, 9 ms of real time on, is retried).
    let woke = (0..100)
        .map(|_| drives.wait(&clock, ms(1_000)).unwrap())
        .find(|w| *w == Woke::Input);
    assert_eq!(woke, Some(Woke::Input));
    drives.pump(ms(1)).unwrap();
    assert_eq!(drives.drives()[0].node().stats().sdo_requests, 2);
    assert_eq!(
        drives.drives()[0].node().nmt_state(),
        Some(NmtState::Operational)
    );
    // The first TPDO goes at once (1 ms), then every PERIOD_MS from there.
    let mut times: Vec<u64> = late_pumps().into_iter().filter(|&t| t > 1).collect();
    times.retain(|t| t % 7 != 3);
    let before = drives.drives()[0].node().stats().tpdos;
    let mut sent = Vec::new();
    for &t in &times {
        let n = drives.drives()[0].node().stats().tpdos;
        drives.pump(ms(t)).unwrap();
        let d = drives.drives()[0].node().stats().tpdos - n;
        assert!(d <= 1, "a burst of {d} at {t}");
        if d == 1 {
            sent.push(t);
        }
    }
    // Deadlines at 11, 21, ... 991 (99); the stalls swallow 211, 221 (one at 228) and
    // 511..541 (one at 541), and 781 goes at 790 with 791 on time the ms after.
    assert_eq!(sent.len(), 99 - 1 - 3, "{sent:?}");
    for &t in &sent {
        // On the grid (11 mod 10), a ms late when that pump was left out (t - 1 = 3 mod 7),
        // or the pump ending a stall; never a grid restarted from a late pump.
        let on_grid = t % PERIOD_MS == 1;
        let pump_left_out = t % PERIOD_MS == 2 && (t - 1) % 7 == 3;
        assert!(
            on_grid || pump_left_out || [228, 541, 790].contains(&t),
            "{t} in {sent:?}"
        );
    }
    let tpdos = drives.drives()[0].node().stats().tpdos - before;
    let total = 1 + 2 + 1 + tpdos as usize; // boot-up, 2 SDO answers, the TPDO at 1 ms
    receive(&mut master, total, &mut frames);
    let statusword = frames
        .iter()
        .filter(|f| f.id() == 0x180 + u16::from(ID))
        .count();
    assert_eq!(statusword as u64, tpdos + 1);
}

#[test]
fn the_wait_ends_at_the_drives_next_deadline() {
    let (_master, mut drives) = bench();
    let clock = ManualClock::new();
    drives.pump(clock.now()).unwrap();
    // Booted at 0: the next heartbeat is due at PERIOD_MS.
    assert_eq!(drives.next_deadline(), Some(ms(PERIOD_MS)));
    // The clock past that deadline: the wait only looks, even with a later limit.
    clock.set(ms(PERIOD_MS));
    assert_eq!(drives.wait(&clock, ms(60_000)).unwrap(), Woke::Deadline);
    // A limit earlier than the deadline ends it first.
    clock.set(ms(0));
    let limit_passed = drives.wait(&clock, ms(0)).unwrap();
    assert_eq!(limit_passed, Woke::Deadline);
    drives.pump(ms(PERIOD_MS)).unwrap();
    assert_eq!(drives.next_deadline(), Some(ms(2 * PERIOD_MS)));
}
