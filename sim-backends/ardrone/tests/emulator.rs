//! The AR.Drone 2.0 emulator over real loopback sockets, driven by a hand-advanced time.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use core::time::Duration;
use std::io::{ErrorKind, Read};
use std::net::{TcpStream, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};

use proptest::prelude::*;
use tandem_ardrone::at::{AtCommand, Datagram, PcmdFlags};
use tandem_ardrone::config_dump::ConfigDump;
use tandem_ardrone::navdata::{self, ControlState, DroneStateFlags, Navdata};
use tandem_ardrone::pave::{self, FrameType, PaveReader};
use tandem_ardrone_emulator::{ArDroneEmulator, ArDroneEmulatorConfig, EmulatorError};
use tandem_hal::{
    Clock as _, Error as _, FlightState, FlyingCamera, ManualClock, MonoTime, MonotonicClock,
};
use tandem_io::Woke;
use tandem_test_support::{CountingAllocator, counted};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

const MS: Duration = Duration::from_millis(1);
/// A failsafe for blocking reads, never a synchronisation.
const FAILSAFE: Duration = Duration::from_secs(2);
const FIXTURE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../drivers/ardrone/tests/fixtures/node-ar-drone_pave.bin"
);

fn config() -> ArDroneEmulatorConfig {
    ArDroneEmulatorConfig::default().ephemeral()
}

/// A client of the emulator on loopback, with the emulator's time in its hand.
struct Rig {
    emu: ArDroneEmulator,
    now: MonoTime,
    at: UdpSocket,
    nav: UdpSocket,
    seq: u32,
}

impl Rig {
    fn new() -> Rig {
        Rig::with(&config())
    }

    fn with(config: &ArDroneEmulatorConfig) -> Rig {
        let now = MonoTime::from_secs_f64(100.0);
        let emu = ArDroneEmulator::bind(config, now).unwrap();
        let at = UdpSocket::bind("127.0.0.1:0").unwrap();
        let nav = UdpSocket::bind("127.0.0.1:0").unwrap();
        nav.set_read_timeout(Some(FAILSAFE)).unwrap();
        Rig {
            emu,
            now,
            at,
            nav,
            seq: 0,
        }
    }

    /// Sends `commands` in one datagram, numbered from the next sequence number.
    fn send(&mut self, commands: &[AtCommand<'_>]) {
        let mut datagram = Datagram::new();
        for command in commands {
            self.seq += 1;
            datagram.push(self.seq, command).unwrap();
        }
        self.send_raw(datagram.as_bytes());
    }

    fn send_raw(&self, bytes: &[u8]) {
        self.at.send_to(bytes, self.emu.addresses().at).unwrap();
    }

    fn config(&mut self, key: &str, value: &str) {
        self.send(&[AtCommand::Config { key, value }]);
    }

    fn wake(&self) {
        self.nav
            .send_to(&[1], self.emu.addresses().navdata)
            .unwrap();
    }

    fn pump(&mut self, dt: Duration) {
        self.now += dt;
        self.emu.pump(self.now).unwrap();
    }

    /// Pumps every `step` for `total`, the navdata drained.
    fn idle(&mut self, total: Duration, step: Duration) -> Vec<Navdata> {
        let mut got = Vec::new();
        let end = self.now + total;
        while self.now < end {
            self.pump(step);
            got.extend(self.drain());
        }
        got
    }

    /// What a driver does: REF and PCMD every 30 ms, pumped every 10 ms, navdata drained.
    fn hold(
        &mut self,
        total: Duration,
        reference: AtCommand<'_>,
        pcmd: AtCommand<'_>,
    ) -> Vec<Navdata> {
        let mut got = Vec::new();
        let end = self.now + total;
        let mut tick = 0;
        while self.now < end {
            if tick % 3 == 0 {
                self.send(&[reference, pcmd]);
            }
            tick += 1;
            self.pump(10 * MS);
            got.extend(self.drain());
        }
        got
    }

    /// The next navdata packet, raw (blocking, with the failsafe timeout).
    fn recv_raw(&self) -> Vec<u8> {
        let mut buffer = [0u8; 4096];
        let (len, from) = self.nav.recv_from(&mut buffer).expect("a navdata packet");
        assert_eq!(from, self.emu.addresses().navdata);
        buffer[..len].to_vec()
    }

    fn recv(&self) -> Navdata {
        navdata::decode(&self.recv_raw()).unwrap()
    }

    /// Every navdata packet already received, decoded (checksums verified by `decode`).
    fn drain(&self) -> Vec<Navdata> {
        let mut got = Vec::new();
        let mut buffer = [0u8; 4096];
        self.nav.set_nonblocking(true).unwrap();
        loop {
            match self.nav.recv_from(&mut buffer) {
                Ok((len, _)) => got.push(navdata::decode(&buffer[..len]).unwrap()),
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                Err(e) => panic!("navdata socket: {e}"),
            }
        }
        self.nav.set_nonblocking(false).unwrap();
        got
    }

    fn flags(&self) -> DroneStateFlags {
        self.emu.state_flags()
    }

    fn flight(&self) -> FlightState {
        self.emu.drone().clone().state().unwrap().flight
    }

    fn altitude(&self) -> f64 {
        self.emu.drone().true_pose().translation.z
    }

    /// Takes off and waits for hovering, with demo navdata on.
    fn airborne(&mut self) {
        self.hold(Duration::from_secs(4), TAKEOFF, HOVER);
        assert_eq!(self.flight(), FlightState::Hovering);
    }
}

const TAKEOFF: AtCommand<'static> = AtCommand::Ref {
    takeoff: true,
    emergency: false,
};
const LAND: AtCommand<'static> = AtCommand::Ref {
    takeoff: false,
    emergency: false,
};
const HOVER: AtCommand<'static> = AtCommand::Pcmd {
    flags: PcmdFlags::HOVER,
    roll: 0.0,
    pitch: 0.0,
    gaz: 0.0,
    yaw: 0.0,
};

fn pcmd(roll: f32, pitch: f32, gaz: f32, yaw: f32) -> AtCommand<'static> {
    AtCommand::Pcmd {
        flags: PcmdFlags::PROGRESSIVE,
        roll,
        pitch,
        gaz,
        yaw,
    }
}

fn emergency(takeoff: bool) -> AtCommand<'static> {
    AtCommand::Ref {
        takeoff,
        emergency: true,
    }
}

#[test]
fn bootstrap_packets_until_navdata_demo_is_configured() {
    let mut rig = Rig::new();
    rig.wake();
    rig.pump(MS);
    assert_eq!(
        rig.emu.navdata_client(),
        Some(rig.nav.local_addr().unwrap())
    );
    let first = rig.recv_raw();
    assert_eq!(first.len(), 24, "bootstrap: header and checksum only");
    let first = navdata::decode(&first).unwrap();
    assert_eq!(first.sequence, 1);
    assert!(first.state.contains(DroneStateFlags::NAVDATA_BOOTSTRAP));
    assert_eq!(first.demo, None);
    // Still bootstrap ~15 Hz, even with other commands and configuration.
    rig.config("control:altitude_max", "5000");
    let more = rig.idle(Duration::from_millis(500), 5 * MS);
    assert!((7..=8).contains(&more.len()), "{}", more.len());
    for (i, packet) in more.iter().enumerate() {
        assert_eq!(packet.sequence, 2 + i as u32);
        assert!(packet.state.contains(DroneStateFlags::NAVDATA_BOOTSTRAP));
        assert_eq!(packet.option_count, 0);
    }

    rig.config("general:navdata_demo", "TRUE");
    let demo = rig.idle(Duration::from_millis(200), 5 * MS);
    let last = demo.last().unwrap();
    assert!(!last.state.contains(DroneStateFlags::NAVDATA_BOOTSTRAP));
    assert!(last.state.contains(DroneStateFlags::NAVDATA_DEMO));
    let values = last.demo.unwrap();
    assert_eq!(values.control_state, ControlState::Landed);
    assert_eq!(values.battery_percent, 100);
    assert_eq!(values.altitude_mm, 0);
    assert_eq!(rig.emu.config_value("general:navdata_demo"), Some("TRUE"));
}

#[test]
fn a_new_wake_up_replaces_the_navdata_client() {
    let mut rig = Rig::new();
    rig.wake();
    rig.pump(MS);
    let other = UdpSocket::bind("127.0.0.1:0").unwrap();
    other.set_read_timeout(Some(FAILSAFE)).unwrap();
    other
        .send_to(&[1, 0, 0, 0], rig.emu.addresses().navdata)
        .unwrap();
    rig.drain();
    rig.pump(100 * MS);
    assert_eq!(rig.emu.navdata_client(), Some(other.local_addr().unwrap()));
    let mut buffer = [0u8; 64];
    let (len, _) = other.recv_from(&mut buffer).unwrap();
    assert_eq!(len, 24);
    rig.idle(Duration::from_millis(300), 10 * MS);
    assert!(rig.drain().is_empty(), "the old client gets nothing");
    assert_eq!(rig.emu.stats().navdata_wakeups, 2);
}

#[test]
fn config_sets_the_ack_bit_and_ctrl_5_clears_it() {
    let mut rig = Rig::new();
    assert!(!rig.flags().contains(DroneStateFlags::COMMAND_ACK));
    rig.config("general:navdata_demo", "TRUE");
    rig.pump(MS);
    assert!(rig.flags().contains(DroneStateFlags::COMMAND_ACK));
    rig.send(&[AtCommand::Ctrl {
        mode: 5,
        argument: 0,
    }]);
    rig.pump(MS);
    assert!(!rig.flags().contains(DroneStateFlags::COMMAND_ACK));
    // An ignored CONFIG is acknowledged too (conventions.md, multiconfig).
    rig.config("video:video_codec", "131");
    rig.pump(MS);
    assert!(rig.flags().contains(DroneStateFlags::COMMAND_ACK));
    assert_eq!(rig.emu.stats().configs_applied, 1);
    assert_eq!(rig.emu.stats().configs_ignored, 1);
}

/// Packets in one second of manual time, pumped every millisecond, the link kept alive.
fn packets_per_second(demo: &str) -> Vec<Navdata> {
    let mut rig = Rig::new();
    rig.wake();
    rig.config("general:navdata_demo", demo);
    rig.idle(Duration::from_millis(100), MS);
    let mut got = Vec::new();
    for ms in 0..1000 {
        if ms % 30 == 0 {
            rig.send(&[AtCommand::ComWdg, HOVER]);
        }
        rig.pump(MS);
        got.extend(rig.drain());
    }
    got
}

#[test]
fn demo_mode_is_15_hz_and_full_mode_200_hz_with_valid_checksums() {
    let demo = packets_per_second("TRUE");
    assert!((14..=16).contains(&demo.len()), "demo: {}", demo.len());
    for packet in &demo {
        assert!(packet.state.contains(DroneStateFlags::NAVDATA_DEMO));
        assert!(packet.demo.is_some());
        assert_eq!(packet.raw_measures, None);
    }
    let full = packets_per_second("FALSE");
    assert!((199..=201).contains(&full.len()), "full: {}", full.len());
    for pair in full.windows(2) {
        assert_eq!(pair[1].sequence, pair[0].sequence + 1);
    }
    let packet = full.last().unwrap();
    assert!(!packet.state.contains(DroneStateFlags::NAVDATA_DEMO));
    assert!(packet.demo.is_some());
    assert!(packet.time.is_some());
    assert!(packet.altitude.is_some());
    assert!(packet.pressure_raw.is_some());
    assert!(packet.magneto.is_some());
    assert!(packet.wind_speed.is_some());
    assert!(packet.wifi.is_some());
    assert!(packet.raw_measures.unwrap().vbat_raw_mv > 12_000);
}

/// A deterministic source of delays for pump times (xorshift64).
struct Jitter(u64);

impl Jitter {
    /// A delay drawn evenly from `0..=max`.
    fn upto(&mut self, max: Duration) -> Duration {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        let max_ns = max.as_nanos() as u64;
        Duration::from_nanos(self.0 % (max_ns + 1))
    }
}

/// How the pumps of [`navdata_over`] come late.
#[derive(Clone, Copy)]
enum Lateness {
    /// Each pump 0-300 us after the deadline the emulator named.
    Jitter,
    /// As `Jitter`, and one pump in 25 late by up to 4 ms.
    Stalls,
}

/// The navdata packets a client on loopback receives over `total` of manual time, the
/// emulator pumped as a real-time loop would pump it: at the deadline it names, a little
/// late, and also whenever an AT datagram arrives, which a driver sends every 30 ms.
/// Returns the packets and how many the emulator counted as sent over the same time.
fn navdata_over(rig: &mut Rig, total: Duration, lateness: Lateness) -> (Vec<Navdata>, u64) {
    let mut jitter = Jitter(0x5eed_1234_abcd_0001);
    let sent_before = rig.emu.stats().navdata_sent;
    let end = rig.now + total;
    let mut next_command = rig.now;
    let mut pumps = 0u64;
    let mut got = Vec::new();
    loop {
        let mut late = jitter.upto(Duration::from_micros(300));
        pumps += 1;
        if matches!(lateness, Lateness::Stalls) && pumps.is_multiple_of(25) {
            late += jitter.upto(4 * MS);
        }
        let due = rig.emu.next_deadline() + late;
        let at = if next_command <= due {
            // The datagram wakes the emulator's wait: it is pumped soon after.
            let sent_at = next_command;
            next_command += 30 * MS;
            rig.send(&[AtCommand::ComWdg, HOVER]);
            sent_at + jitter.upto(Duration::from_micros(100))
        } else {
            due
        };
        let at = at.max(rig.now);
        if at >= end {
            break;
        }
        rig.now = at;
        rig.emu.pump(rig.now).unwrap();
        got.extend(rig.drain());
    }
    rig.now = end;
    (got, rig.emu.stats().navdata_sent - sent_before)
}

/// A rig with a navdata client, `general:navdata_demo` set to `demo`, past the switch.
fn configured(demo: &str) -> Rig {
    let mut rig = Rig::new();
    rig.wake();
    rig.config("general:navdata_demo", demo);
    rig.hold(Duration::from_millis(300), LAND, HOVER);
    rig.drain();
    rig
}

#[test]
fn full_navdata_is_200_hz_over_10_s_of_jittered_pumps() {
    for lateness in [Lateness::Jitter, Lateness::Stalls] {
        let mut rig = configured("FALSE");
        let (got, sent) = navdata_over(&mut rig, Duration::from_secs(10), lateness);
        assert!(
            (1900..=2100).contains(&got.len()),
            "full mode: {} packets in 10 s",
            got.len()
        );
        assert_eq!(
            got.len() as u64,
            sent,
            "every packet sent arrives on loopback"
        );
        for pair in got.windows(2) {
            assert_eq!(pair[1].sequence, pair[0].sequence + 1);
        }
        assert!(got.iter().all(|p| p.raw_measures.is_some()));
    }
}

#[test]
fn demo_navdata_is_15_hz_over_10_s_of_jittered_pumps() {
    for lateness in [Lateness::Jitter, Lateness::Stalls] {
        let mut rig = configured("TRUE");
        let (got, sent) = navdata_over(&mut rig, Duration::from_secs(10), lateness);
        assert!(
            (143..=157).contains(&got.len()),
            "demo mode: {} packets in 10 s",
            got.len()
        );
        assert_eq!(got.len() as u64, sent);
        assert!(
            got.iter()
                .all(|p| p.state.contains(DroneStateFlags::NAVDATA_DEMO))
        );
    }
}

#[test]
fn the_rate_follows_navdata_demo_both_ways() {
    let mut rig = configured("TRUE");
    let (demo, _) = navdata_over(&mut rig, Duration::from_secs(2), Lateness::Jitter);
    assert!((29..=31).contains(&demo.len()), "demo: {}", demo.len());
    rig.config("general:navdata_demo", "FALSE");
    let (full, _) = navdata_over(&mut rig, Duration::from_secs(2), Lateness::Jitter);
    assert!((395..=401).contains(&full.len()), "full: {}", full.len());
    rig.config("general:navdata_demo", "TRUE");
    let (demo, _) = navdata_over(&mut rig, Duration::from_secs(2), Lateness::Jitter);
    assert!(
        (29..=31).contains(&demo.len()),
        "demo again: {}",
        demo.len()
    );
}

#[test]
fn a_late_pump_skips_the_missed_packets_and_keeps_the_grid() {
    let mut rig = configured("FALSE");
    // Pumped at its deadlines: one packet each, 5 ms apart.
    let grid = rig.emu.next_deadline();
    rig.now = grid;
    rig.emu.pump(rig.now).unwrap();
    assert_eq!(rig.drain().len(), 1);
    assert_eq!(rig.emu.next_deadline(), grid + 5 * MS);
    // 4 ms late: still one packet, and the next one on the grid, 1 ms later.
    rig.now = grid + 9 * MS;
    rig.emu.pump(rig.now).unwrap();
    assert_eq!(rig.drain().len(), 1);
    assert_eq!(rig.emu.next_deadline(), grid + 10 * MS);
    // 12 ms late: the two slots that passed are skipped, not sent in a burst.
    rig.now = grid + 22 * MS;
    rig.emu.pump(rig.now).unwrap();
    assert_eq!(rig.drain().len(), 1);
    assert_eq!(rig.emu.next_deadline(), grid + 25 * MS);
    rig.now = grid + 25 * MS;
    rig.emu.pump(rig.now).unwrap();
    assert_eq!(rig.drain().len(), 1);
}

#[test]
fn the_wait_wakes_for_input_on_every_port() {
    // The deadline is a minute of manual time away: only input can end these waits.
    let clock = ManualClock::starting_at(MonoTime::from_secs_f64(100.0));
    let far = clock.now() + Duration::from_secs(60);
    let mut rig = Rig::new();
    assert_eq!(
        rig.emu.wait_for_input(&clock, clock.now()).unwrap(),
        Woke::Deadline
    );

    rig.wake();
    assert_eq!(rig.emu.wait_for_input(&clock, far).unwrap(), Woke::Input);
    rig.pump(MS);
    assert_eq!(rig.emu.stats().navdata_wakeups, 1);

    rig.send(&[AtCommand::ComWdg]);
    assert_eq!(rig.emu.wait_for_input(&clock, far).unwrap(), Woke::Input);
    rig.pump(MS);
    assert_eq!(rig.emu.stats().at_datagrams, 1);

    let _video = TcpStream::connect(rig.emu.addresses().video).unwrap();
    assert_eq!(rig.emu.wait_for_input(&clock, far).unwrap(), Woke::Input);
    rig.pump(MS);
    assert_eq!(rig.emu.stats().video_clients, 1);

    let _control = TcpStream::connect(rig.emu.addresses().control).unwrap();
    assert_eq!(rig.emu.wait_for_input(&clock, far).unwrap(), Woke::Input);
    rig.pump(MS);
    assert_eq!(rig.emu.stats().control_clients, 1);

    // Everything read: a passed deadline ends the wait at once.
    rig.drain();
    assert_eq!(
        rig.emu.wait_for_input(&clock, clock.now()).unwrap(),
        Woke::Deadline
    );
}

#[test]
fn every_packet_checksum_is_valid_on_the_wire() {
    let mut rig = Rig::new();
    rig.wake();
    rig.config("general:navdata_demo", "FALSE");
    rig.pump(MS);
    rig.drain();
    for _ in 0..20 {
        rig.pump(5 * MS);
        let raw = rig.recv_raw();
        let body = raw.len() - 8;
        let sum = raw[..body]
            .iter()
            .fold(0u32, |s, &b| s.wrapping_add(u32::from(b)));
        assert_eq!(&raw[body..body + 4], &[0xFF, 0xFF, 8, 0]);
        assert_eq!(u32::from_le_bytes(raw[body + 4..].try_into().unwrap()), sum);
    }
}

#[test]
fn stale_sequence_numbers_are_ignored_and_counted_and_1_resets() {
    let mut rig = Rig::new();
    rig.send_raw(b"AT*CONFIG=10,\"control:altitude_max\",\"4000\"\r");
    rig.send_raw(b"AT*CONFIG=5,\"control:altitude_max\",\"2000\"\r");
    rig.send_raw(b"AT*CONFIG=10,\"control:altitude_max\",\"2500\"\r");
    rig.pump(MS);
    assert_eq!(rig.emu.config_value("control:altitude_max"), Some("4000"));
    assert_eq!(rig.emu.stats().stale_commands, 2);
    assert_eq!(rig.emu.stats().at_commands, 1);
    // 1 always resets the counter: 2 is then fresh.
    rig.send_raw(b"AT*CONFIG=1,\"control:altitude_max\",\"6000\"\rAT*CONFIG=2,\"control:altitude_max\",\"7000\"\r");
    rig.pump(MS);
    assert_eq!(rig.emu.config_value("control:altitude_max"), Some("7000"));
    assert_eq!(rig.emu.stats().stale_commands, 2);
    assert_eq!(rig.emu.stats().at_commands, 3);
    assert_eq!(rig.emu.stats().at_datagrams, 4);
}

#[test]
fn ref_takes_off_to_hovering_with_fly_set_and_lands() {
    let mut rig = Rig::new();
    rig.wake();
    rig.config("general:navdata_demo", "TRUE");
    rig.send(&[TAKEOFF]);
    let during = rig.hold(Duration::from_millis(500), TAKEOFF, HOVER);
    assert_eq!(rig.flight(), FlightState::TakingOff);
    assert!(rig.flags().contains(DroneStateFlags::FLY));
    assert_eq!(
        during.last().unwrap().demo.unwrap().control_state,
        ControlState::TakingOff
    );
    let got = rig.hold(Duration::from_secs(3), TAKEOFF, HOVER);
    let demo = got.last().unwrap().demo.unwrap();
    assert_eq!(demo.control_state, ControlState::Hovering);
    assert!(got.last().unwrap().state.contains(DroneStateFlags::FLY));
    assert!((demo.altitude_mm - 1000).abs() < 20, "{}", demo.altitude_mm);
    assert!((rig.altitude() - 1.0).abs() < 0.02);

    let landing = rig.hold(Duration::from_millis(500), LAND, HOVER);
    assert_eq!(
        landing.last().unwrap().demo.unwrap().control_state,
        ControlState::Landing
    );
    let landed = rig.hold(Duration::from_secs(4), LAND, HOVER);
    let last = landed.last().unwrap();
    assert_eq!(last.demo.unwrap().control_state, ControlState::Landed);
    assert!(!last.state.contains(DroneStateFlags::FLY));
    assert_eq!(rig.altitude(), 0.0);
}

#[test]
fn pcmd_moves_the_drone_with_the_conventions_signs() {
    let mut config = config();
    config.drone.initial_pose = [1.0, 2.0, 0.5];
    let mut rig = Rig::with(&config);
    rig.wake();
    rig.config("general:navdata_demo", "TRUE");
    rig.airborne();
    let heading = nalgebra::Vector2::new(0.5f64.cos(), 0.5f64.sin());
    let left = nalgebra::Vector2::new(-heading.y, heading.x);
    let position = |rig: &Rig| rig.emu.drone().true_pose().translation.vector.xy();

    // Pitch -0.5: nose down, forward.
    let start = position(&rig);
    let got = rig.hold(Duration::from_secs(2), TAKEOFF, pcmd(0.0, -0.5, 0.0, 0.0));
    let moved = position(&rig) - start;
    assert!(moved.dot(&heading) > 1.0, "{moved}");
    assert!(moved.dot(&left).abs() < 0.05, "{moved}");
    let demo = got.last().unwrap().demo.unwrap();
    assert!(demo.theta_mdeg < -5000.0, "{}", demo.theta_mdeg);
    assert!(demo.vx_mm_s > 800.0, "{}", demo.vx_mm_s);
    assert_eq!(demo.control_state, ControlState::Flying);
    // Steady speed of the tilt model: g tan(0.5 * euler_angle_max) / drag.
    let expected = 9.81 * (0.5f64 * 0.209_439_5).tan();
    assert!((rig.emu.drone().true_velocity().x - expected).abs() < 0.05);

    // Roll +0.5: bank right, moves right.
    rig.hold(Duration::from_secs(2), TAKEOFF, HOVER);
    let start = position(&rig);
    let got = rig.hold(Duration::from_secs(2), TAKEOFF, pcmd(0.5, 0.0, 0.0, 0.0));
    let moved = position(&rig) - start;
    assert!(moved.dot(&left) < -1.0, "{moved}");
    assert!(moved.dot(&heading).abs() < 0.1, "{moved}");
    let demo = got.last().unwrap().demo.unwrap();
    assert!(demo.phi_mdeg > 5000.0);
    assert!(demo.vy_mm_s > 800.0, "vy is to the right: {}", demo.vy_mm_s);

    // Gaz +0.5: climbs at 0.35 m/s.
    let z = rig.altitude();
    let got = rig.hold(Duration::from_secs(2), TAKEOFF, pcmd(0.0, 0.0, 0.5, 0.0));
    assert!(rig.altitude() - z > 0.5, "{}", rig.altitude());
    assert!(
        got.last().unwrap().demo.unwrap().vz_mm_s < -300.0,
        "vz is down"
    );

    // Yaw +0.5: clockwise, true yaw decreases and psi increases.
    let yaw = rig.emu.drone().true_pose().rotation.euler_angles().2;
    let psi = got.last().unwrap().demo.unwrap().psi_mdeg;
    let got = rig.hold(
        Duration::from_millis(500),
        TAKEOFF,
        pcmd(0.0, 0.0, 0.0, 0.5),
    );
    let turned = rig.emu.drone().true_pose().rotation.euler_angles().2 - yaw;
    assert!(turned < -0.2, "{turned}");
    assert!(got.last().unwrap().demo.unwrap().psi_mdeg > psi + 10_000.0);
}

#[test]
fn pcmd_flag_0_hovers() {
    let mut rig = Rig::new();
    rig.airborne();
    rig.hold(Duration::from_secs(1), TAKEOFF, pcmd(0.3, -0.8, 0.2, 0.4));
    assert_eq!(rig.flight(), FlightState::Flying);
    assert!(rig.emu.drone().true_velocity().norm() > 0.5);
    // Flag 0 with non-zero arguments: the arguments are ignored.
    let hover = AtCommand::Pcmd {
        flags: PcmdFlags::HOVER,
        roll: 1.0,
        pitch: -1.0,
        gaz: 1.0,
        yaw: 1.0,
    };
    rig.hold(Duration::from_secs(2), TAKEOFF, hover);
    assert_eq!(rig.flight(), FlightState::Hovering);
    assert!(rig.emu.drone().true_velocity().norm() < 0.01);
    assert!(rig.emu.drone().true_yaw_rate().abs() < 0.01);
}

#[test]
fn pcmd_mag_is_treated_like_pcmd() {
    let mut rig = Rig::new();
    rig.airborne();
    let mag = AtCommand::PcmdMag {
        flags: PcmdFlags::PROGRESSIVE.with(PcmdFlags::MAGNETO),
        roll: 0.0,
        pitch: -0.5,
        gaz: 0.0,
        yaw: 0.0,
        psi: 0.3,
        psi_accuracy: 0.1,
    };
    rig.hold(Duration::from_secs(2), TAKEOFF, mag);
    assert!(rig.emu.drone().true_velocity().x > 0.9);
}

#[test]
fn altitude_max_caps_the_climb_and_raising_it_lets_it_climb() {
    let mut rig = Rig::new();
    rig.config("control:altitude_max", "1500");
    rig.airborne();
    let mut highest: f64 = 0.0;
    for _ in 0..100 {
        rig.hold(Duration::from_millis(60), TAKEOFF, pcmd(0.0, 0.0, 1.0, 0.0));
        highest = highest.max(rig.altitude());
    }
    assert!(highest <= 1.5 + 1e-3, "{highest}");
    assert!(rig.altitude() > 1.45, "{}", rig.altitude());

    rig.config("control:altitude_max", "3000");
    rig.hold(Duration::from_secs(1), TAKEOFF, pcmd(0.0, 0.0, 1.0, 0.0));
    assert!(rig.altitude() > 1.9, "{}", rig.altitude());
    rig.hold(Duration::from_secs(10), TAKEOFF, pcmd(0.0, 0.0, 1.0, 0.0));
    assert!(rig.altitude() <= 3.0 + 1e-3 && rig.altitude() > 2.95);
}

#[test]
fn the_50_ms_watchdog_sets_bit_30_until_comwdg() {
    let mut rig = Rig::new();
    rig.send(&[AtCommand::ComWdg]);
    rig.pump(MS);
    rig.pump(40 * MS);
    assert!(!rig.flags().contains(DroneStateFlags::COM_WATCHDOG));
    rig.pump(20 * MS);
    assert!(rig.flags().contains(DroneStateFlags::COM_WATCHDOG));
    assert_eq!(rig.emu.stats().watchdog_trips, 1);
    // Another command does not clear it; COMWDG does.
    rig.send(&[HOVER]);
    rig.pump(MS);
    assert!(rig.flags().contains(DroneStateFlags::COM_WATCHDOG));
    rig.send(&[AtCommand::ComWdg]);
    rig.pump(MS);
    assert!(!rig.flags().contains(DroneStateFlags::COM_WATCHDOG));
    // Commands every 30 ms keep it clear.
    rig.hold(Duration::from_secs(1), LAND, HOVER);
    assert!(!rig.flags().contains(DroneStateFlags::COM_WATCHDOG));
    assert_eq!(rig.emu.stats().watchdog_trips, 1);
    assert!(!rig.flags().contains(DroneStateFlags::COM_LOST));
}

#[test]
fn two_seconds_of_silence_lose_the_link_and_a_new_handshake_recovers() {
    let mut rig = Rig::new();
    rig.wake();
    rig.config("general:navdata_demo", "TRUE");
    rig.airborne();
    let before = rig.drain();
    assert!(before.is_empty() || before.iter().all(|p| p.demo.is_some()));

    // 1.9 s of silence: navdata still flows.
    let quiet = rig.idle(Duration::from_millis(1900), 10 * MS);
    assert!(quiet.len() > 20);
    assert!(!rig.flags().contains(DroneStateFlags::COM_LOST));
    // Past 2 s: COM_LOST, the drone hovers, navdata stops, the client is forgotten.
    let last = rig.idle(Duration::from_millis(200), 10 * MS);
    assert!(rig.flags().contains(DroneStateFlags::COM_LOST));
    assert_eq!(rig.emu.stats().links_lost, 1);
    assert_eq!(rig.emu.navdata_client(), None);
    assert!(last.len() <= 2, "{}", last.len());
    assert!(rig.idle(Duration::from_secs(1), 10 * MS).is_empty());
    assert_eq!(rig.flight(), FlightState::Hovering);

    // A new client: wake-up, then commands numbered from 5, below the last accepted one
    // but fresh: the counter was reset.
    assert!(rig.seq > 100);
    rig.seq = 4;
    rig.wake();
    rig.send(&[AtCommand::ComWdg, TAKEOFF, HOVER]);
    rig.pump(MS);
    assert!(!rig.flags().contains(DroneStateFlags::COM_LOST));
    assert_eq!(rig.emu.stats().stale_commands, 0);
    let packet = rig.recv();
    assert_eq!(packet.sequence, 1, "a new navdata session");
    assert!(packet.state.contains(DroneStateFlags::NAVDATA_BOOTSTRAP));
    rig.config("general:navdata_demo", "TRUE");
    let got = rig.hold(Duration::from_secs(6), TAKEOFF, HOVER);
    assert!(got.last().unwrap().demo.is_some());
    assert_eq!(
        rig.flight(),
        FlightState::Hovering,
        "the landing was cancelled"
    );
    assert_eq!(rig.emu.stats().links_lost, 1);
}

#[test]
fn a_lost_link_lands_the_drone_after_the_delay() {
    let mut config = config();
    config.lost_link_landing_delay = 3.0;
    let mut rig = Rig::with(&config);
    rig.airborne();
    rig.idle(Duration::from_millis(2100), 10 * MS);
    assert!(rig.flags().contains(DroneStateFlags::COM_LOST));
    rig.idle(Duration::from_millis(2800), 10 * MS);
    assert_eq!(rig.flight(), FlightState::Hovering);
    rig.idle(Duration::from_millis(300), 10 * MS);
    assert_eq!(rig.flight(), FlightState::Landing);
    rig.idle(Duration::from_secs(4), 10 * MS);
    assert_eq!(rig.flight(), FlightState::Landed);
    assert!(!rig.flags().contains(DroneStateFlags::FLY));
}

#[test]
fn emergency_toggles_on_rising_edges_of_bit_8() {
    let mut rig = Rig::new();
    rig.wake();
    rig.config("general:navdata_demo", "TRUE");
    rig.airborne();
    // Rising edge: motors cut, the drone falls.
    rig.send(&[emergency(true)]);
    rig.pump(MS);
    assert!(rig.flags().contains(DroneStateFlags::EMERGENCY));
    assert!(!rig.flags().contains(DroneStateFlags::FLY));
    let falling = rig.hold(Duration::from_millis(100), emergency(true), HOVER);
    assert_eq!(
        falling.last().unwrap().demo.unwrap().control_state,
        ControlState::Default
    );
    // Holding bit 8 does not toggle again, in the air or on the ground.
    let mut down = Vec::new();
    for _ in 0..70 {
        down.extend(rig.hold(Duration::from_millis(30), emergency(true), HOVER));
        assert!(rig.flags().contains(DroneStateFlags::EMERGENCY));
        assert_eq!(rig.flight(), FlightState::Emergency);
    }
    assert_eq!(rig.altitude(), 0.0);
    assert_eq!(
        down.last().unwrap().demo.unwrap().control_state,
        ControlState::Landed
    );
    // Release, then a new rising edge clears the emergency: landed.
    rig.hold(Duration::from_millis(100), LAND, HOVER);
    assert!(rig.flags().contains(DroneStateFlags::EMERGENCY));
    rig.hold(Duration::from_millis(200), emergency(false), HOVER);
    assert!(!rig.flags().contains(DroneStateFlags::EMERGENCY));
    assert_eq!(rig.flight(), FlightState::Landed);
    // And it can fly again.
    rig.hold(Duration::from_secs(4), TAKEOFF, HOVER);
    assert_eq!(rig.flight(), FlightState::Hovering);
}

#[test]
fn multiconfig_keys_need_config_ids_of_the_current_session() {
    let mut rig = Rig::new();
    rig.config("control:euler_angle_max", "0.1");
    rig.pump(MS);
    assert_eq!(
        rig.emu.config_value("control:euler_angle_max"),
        Some("0.2094395")
    );
    assert_eq!(rig.emu.stats().configs_ignored, 1);

    let ids = |session| AtCommand::ConfigIds {
        session,
        profile: "00000000",
        application: "00000000",
    };
    let euler = AtCommand::Config {
        key: "control:euler_angle_max",
        value: "0.1",
    };
    rig.send(&[ids("00000000"), euler]);
    rig.pump(MS);
    assert_eq!(rig.emu.config_value("control:euler_angle_max"), Some("0.1"));
    assert_eq!(rig.emu.stats().configs_applied, 1);

    // A new session (a COMMON key), then only its ids count.
    rig.config("custom:session_id", "1a2b3c4d");
    rig.send(&[
        ids("00000000"),
        AtCommand::Config {
            key: "video:video_codec",
            value: "131",
        },
    ]);
    rig.pump(MS);
    assert_eq!(rig.emu.config_value("video:video_codec"), Some("129"));
    // The ids must come immediately before: a command in between voids them.
    rig.send(&[
        ids("1a2b3c4d"),
        AtCommand::ComWdg,
        AtCommand::Config {
            key: "video:video_codec",
            value: "131",
        },
    ]);
    rig.pump(MS);
    assert_eq!(rig.emu.config_value("video:video_codec"), Some("129"));
    // In the previous datagram counts as immediately before.
    rig.send(&[ids("1a2b3c4d")]);
    rig.send(&[AtCommand::Config {
        key: "video:video_codec",
        value: "131",
    }]);
    rig.pump(MS);
    assert_eq!(rig.emu.config_value("video:video_codec"), Some("131"));
    let stats = rig.emu.stats();
    assert_eq!(stats.configs_ignored, 3);
    assert_eq!(stats.configs_applied, 3);
}

#[test]
fn euler_angle_max_scales_the_tilt() {
    let mut rig = Rig::new();
    rig.send(&[
        AtCommand::ConfigIds {
            session: "00000000",
            profile: "00000000",
            application: "00000000",
        },
        AtCommand::Config {
            key: "control:euler_angle_max",
            value: "0.1",
        },
    ]);
    rig.airborne();
    rig.hold(Duration::from_secs(3), TAKEOFF, pcmd(0.0, -0.5, 0.0, 0.0));
    let expected = 9.81 * 0.05f64.tan();
    assert!((rig.emu.drone().true_velocity().x - expected).abs() < 0.02);
}

/// Reads from `stream` until a NUL (or the failsafe).
fn read_dump(stream: &mut TcpStream) -> Vec<u8> {
    stream.set_read_timeout(Some(FAILSAFE)).unwrap();
    let mut dump = Vec::new();
    let mut buffer = [0u8; 1024];
    while !dump.contains(&0) {
        let n = stream.read(&mut buffer).expect("dump bytes");
        assert!(n > 0, "the control port closed");
        dump.extend_from_slice(&buffer[..n]);
    }
    dump
}

#[test]
fn ctrl_4_writes_the_configuration_dump_to_control_clients() {
    let mut rig = Rig::new();
    let mut control = TcpStream::connect(rig.emu.addresses().control).unwrap();
    rig.pump(MS);
    assert_eq!(rig.emu.control_clients().count(), 1);
    rig.config("control:altitude_max", "10000");
    rig.send(&[AtCommand::Ctrl {
        mode: 4,
        argument: 0,
    }]);
    rig.pump(MS);
    let dump = read_dump(&mut control);
    assert_eq!(dump.last(), Some(&0));
    let dump = ConfigDump::parse(&dump);
    assert_eq!(dump.malformed_lines(), 0);
    assert_eq!(dump.get("control:altitude_max"), Some("10000"));
    assert_eq!(dump.get("general:navdata_demo"), Some("FALSE"));
    assert_eq!(dump.get("general:navdata_options"), Some("65537"));
    assert_eq!(dump.get("general:num_version_soft"), Some("2.4.8"));
    assert_eq!(dump.get("control:euler_angle_max"), Some("0.2094395"));
    assert_eq!(dump.get("custom:session_id"), Some("00000000"));
    assert_eq!(dump.get("video:video_codec"), Some("129"));
    assert_eq!(rig.emu.stats().control_dumps, 1);

    // CTRL 6: the id lists.
    rig.config("custom:session_id", "0badcafe");
    rig.send(&[AtCommand::Ctrl {
        mode: 6,
        argument: 0,
    }]);
    rig.pump(MS);
    let ids = read_dump(&mut control);
    let text = String::from_utf8(ids).unwrap();
    assert!(text.contains("custom:session_id = 00000000\n"), "{text}");
    assert!(text.contains("custom:session_id = 0badcafe\n"), "{text}");
    assert!(
        text.contains("custom:application_id = 00000000\n"),
        "{text}"
    );
    assert_eq!(rig.emu.stats().id_list_dumps, 1);
}

/// Pumps at 30 fps until `count` frames were read from `stream`: after each pump that queued
/// a frame, reads (blocking, with the failsafe) until that frame is whole.
fn watch(rig: &mut Rig, stream: &mut TcpStream, count: usize) -> Vec<(pave::PaveHeader, Vec<u8>)> {
    stream.set_read_timeout(Some(FAILSAFE)).unwrap();
    let mut reader = PaveReader::new();
    let mut frames = Vec::new();
    let mut buffer = [0u8; 8192];
    let mut pumps = 0;
    while frames.len() < count {
        let queued = rig.emu.stats().video_frames_sent;
        rig.pump(Duration::from_nanos(33_333_334));
        pumps += 1;
        assert!(pumps < 3 * count + 10, "frames stopped coming");
        let expected = frames.len() + (rig.emu.stats().video_frames_sent - queued) as usize;
        while frames.len() < expected {
            match reader.next_frame() {
                Some(frame) => {
                    let frame = frame.unwrap();
                    frames.push((frame.header, frame.payload.to_vec()));
                }
                None => {
                    let n = stream.read(&mut buffer).expect("video bytes");
                    assert!(n > 0, "the video port closed");
                    assert_eq!(reader.push(&buffer[..n]), n);
                }
            }
        }
    }
    assert_eq!(reader.errors(), 0);
    assert_eq!(reader.skipped_bytes(), 0);
    frames
}

#[test]
fn synthetic_video_frames_decode_with_idr_every_30() {
    let mut rig = Rig::new();
    let mut video = TcpStream::connect(rig.emu.addresses().video).unwrap();
    let frames = watch(&mut rig, &mut video, 61);
    let first = frames[0].0.frame_number;
    for (i, (header, payload)) in frames.iter().enumerate() {
        let number = header.frame_number;
        assert_eq!(number, first + i as u32);
        assert_eq!(header.video_codec, 4);
        assert_eq!(header.payload_size as usize, payload.len());
        assert_eq!(&payload[..4], &[0, 0, 0, 1]);
        let idr = number % 30 == 0;
        assert_eq!(header.frame_type == FrameType::Idr, idr, "frame {number}");
        if idr {
            assert_eq!(payload[4] & 0x1F, 7, "the SPS first");
            assert!(header.header1_size > 0 && header.header2_size > 0);
        }
    }
    assert!(
        frames
            .iter()
            .filter(|f| f.0.frame_type == FrameType::Idr)
            .count()
            >= 2
    );
    assert!(rig.emu.stats().video_frames_sent >= 61);
}

#[test]
fn a_pave_capture_is_replayed_in_a_loop() {
    let capture = std::fs::read(FIXTURE).unwrap();
    let expected: Vec<_> = pave::frames(&capture).map(|f| f.unwrap()).collect();
    assert_eq!(expected.len(), 20);
    let mut config = config();
    config.video = Some(FIXTURE.into());
    let mut rig = Rig::with(&config);
    let mut video = TcpStream::connect(rig.emu.addresses().video).unwrap();
    let frames = watch(&mut rig, &mut video, 45);
    // The client connected before the first frame: it sees the capture from its start, twice.
    for (i, (header, payload)) in frames.iter().enumerate() {
        let original = &expected[i % expected.len()];
        assert_eq!(*header, original.header, "frame {i}");
        assert_eq!(payload.as_slice(), original.payload, "frame {i}");
    }
    assert_eq!(frames[0].0.frame_number, 17368);
}

#[test]
fn a_closed_video_client_is_dropped() {
    let mut rig = Rig::new();
    let video = TcpStream::connect(rig.emu.addresses().video).unwrap();
    rig.pump(MS);
    assert_eq!(rig.emu.video_clients().count(), 1);
    drop(video);
    for _ in 0..10 {
        rig.pump(Duration::from_millis(34));
    }
    assert_eq!(rig.emu.video_clients().count(), 0);
    assert_eq!(rig.emu.stats().video_clients_dropped, 1);
}

#[test]
fn malformed_commands_are_counted_and_the_good_ones_applied() {
    let mut rig = Rig::new();
    rig.send_raw(
        b"AT*CONFIG=1,\"control:altitude_max\",\"4500\"\rGARBAGE\rAT*PCMD=2,1,x,0,0,0\r\
          AT*PCMD=3,1,2143289344,0,0,0\rAT*REF=4\rAT*CONFIG=5,\"general:navdata_demo\",\"TRUE\"\rAT*COMWDG=6",
    );
    rig.send_raw(&[0xFF, 0xFE, b'\r']);
    rig.send_raw(&[b'A'; 1500]);
    rig.pump(MS);
    let stats = rig.emu.stats();
    assert_eq!(stats.at_datagrams, 3);
    assert_eq!(stats.at_commands, 2);
    // GARBAGE, a bad int, a NaN pitch, REF without its argument, the unterminated COMWDG,
    // the non-UTF-8 datagram and the over-long one.
    assert_eq!(stats.malformed_commands, 7);
    assert_eq!(rig.emu.config_value("control:altitude_max"), Some("4500"));
    assert_eq!(rig.emu.config_value("general:navdata_demo"), Some("TRUE"));
}

#[test]
fn a_low_battery_sets_vbat_low_lands_and_refuses_take_off() {
    let mut rig = Rig::new();
    rig.wake();
    rig.config("general:navdata_demo", "TRUE");
    rig.airborne();
    assert!(!rig.flags().contains(DroneStateFlags::VBAT_LOW));
    rig.emu.drone().set_battery(0.1);
    let got = rig.hold(Duration::from_millis(100), TAKEOFF, HOVER);
    assert!(rig.flags().contains(DroneStateFlags::VBAT_LOW));
    let last = got.last().unwrap();
    assert!(last.state.contains(DroneStateFlags::VBAT_LOW));
    assert_eq!(last.demo.unwrap().battery_percent, 10);
    assert_eq!(last.demo.unwrap().control_state, ControlState::Landing);
    rig.hold(Duration::from_secs(5), TAKEOFF, HOVER);
    assert_eq!(rig.flight(), FlightState::Landed);
}

#[test]
fn navdata_options_add_options_to_demo_packets() {
    let mut rig = Rig::new();
    rig.wake();
    rig.config("general:navdata_demo", "TRUE");
    let mask = (1u32 | 1 << 1 | 1 << 26).to_string();
    rig.send(&[
        AtCommand::ConfigIds {
            session: "00000000",
            profile: "00000000",
            application: "00000000",
        },
        AtCommand::Config {
            key: "general:navdata_options",
            value: &mask,
        },
    ]);
    rig.pump(MS);
    rig.drain();
    let got = rig.idle(Duration::from_millis(200), 10 * MS);
    let packet = got.last().unwrap();
    assert!(packet.state.contains(DroneStateFlags::NAVDATA_DEMO));
    assert!(packet.demo.is_some() && packet.time.is_some() && packet.wifi.is_some());
    assert_eq!(packet.raw_measures, None);
    assert_eq!(packet.option_count, 3);
    // The drone's clock counts from start-up.
    assert!((packet.time.unwrap().as_secs_f64() - 0.2).abs() < 0.1);
}

#[test]
fn ftrim_on_the_ground_and_calib_in_flight_are_accepted() {
    let mut rig = Rig::new();
    rig.send(&[AtCommand::Ftrim, AtCommand::Calib { device: 0 }]);
    rig.pump(MS);
    assert_eq!(rig.emu.stats().flat_trims, 1);
    assert_eq!(rig.emu.stats().calibrations, 0);
    rig.airborne();
    rig.send(&[AtCommand::Ftrim, AtCommand::Calib { device: 0 }]);
    rig.pump(MS);
    assert_eq!(rig.emu.stats().flat_trims, 1);
    assert_eq!(rig.emu.stats().calibrations, 1);
}

#[test]
fn next_deadline_names_the_next_packet_and_watchdog() {
    let mut rig = Rig::new();
    let start = rig.now;
    // Nothing connected: the 50 ms watchdog (not yet tripped) and the 20 ms housekeeping.
    assert!(rig.emu.next_deadline() <= start + Duration::from_millis(20));
    rig.wake();
    rig.config("general:navdata_demo", "FALSE");
    rig.pump(MS);
    let deadline = rig.emu.next_deadline();
    assert!(
        deadline > rig.now && deadline <= rig.now + 5 * MS,
        "{deadline}"
    );
}

#[test]
fn a_flood_of_datagrams_is_read_over_several_pumps() {
    let mut rig = Rig::new();
    // 200 small datagrams fit in a loopback socket's default receive buffer.
    for _ in 0..200 {
        rig.send(&[AtCommand::ComWdg]);
    }
    rig.pump(MS);
    assert_eq!(rig.emu.stats().at_datagrams, 128);
    assert_eq!(rig.emu.next_deadline(), rig.now, "come back at once");
    rig.pump(MS);
    assert_eq!(rig.emu.stats().at_datagrams, 200);
    assert_eq!(rig.emu.stats().at_commands, 200);
    assert!(rig.emu.next_deadline() > rig.now);
}

#[test]
fn run_serves_in_real_time_until_stopped() {
    let stop = AtomicBool::new(true);
    let mut emu = ArDroneEmulator::bind(&config(), MonoTime::ZERO).unwrap();
    emu.run(&MonotonicClock::new(), &stop).unwrap();

    let stop = AtomicBool::new(false);
    let navdata = emu.addresses().navdata;
    let client = UdpSocket::bind("127.0.0.1:0").unwrap();
    client.set_read_timeout(Some(FAILSAFE)).unwrap();
    std::thread::scope(|scope| {
        let server = scope.spawn(|| emu.run(&MonotonicClock::new(), &stop));
        client.send_to(&[1, 0, 0, 0], navdata).unwrap();
        let mut buffer = [0u8; 64];
        let got = client.recv_from(&mut buffer);
        stop.store(true, Ordering::Release);
        server.join().unwrap().unwrap();
        let (len, _) = got.expect("a bootstrap packet in real time");
        assert_eq!(len, 24);
    });
}

#[test]
fn the_configuration_is_validated_and_deserialised_with_named_keys() {
    let mut bad = config();
    bad.tilt_drag = 0.0;
    let EmulatorError::Config(e) = ArDroneEmulator::bind(&bad, MonoTime::ZERO).unwrap_err() else {
        panic!("a configuration error");
    };
    assert_eq!(e.key, "tilt_drag");
    let mut bad = config();
    bad.drone.max_altitude = -1.0;
    assert_eq!(bad.validate().unwrap_err().key, "drone.max_altitude");
    let mut bad = config();
    bad.video = Some("/nonexistent/capture.bin".into());
    let error = ArDroneEmulator::bind(&bad, MonoTime::ZERO).unwrap_err();
    assert!(matches!(error, EmulatorError::VideoRead { .. }), "{error}");
    assert_eq!(error.kind(), tandem_hal::ErrorKind::Rejected);

    let parsed: ArDroneEmulatorConfig = toml::from_str(
        "bind = \"127.0.0.1\"\nat_port = 0\ntilt_drag = 2.0\n[drone]\nmax_altitude = 12.0\n",
    )
    .unwrap();
    assert_eq!(parsed.tilt_drag, 2.0);
    assert_eq!(parsed.drone.max_altitude, 12.0);
    assert_eq!(parsed.navdata_port, 5554);
    assert!(toml::from_str::<ArDroneEmulatorConfig>("tilt = 1.0").is_err());
}

#[test]
fn a_port_in_use_is_a_named_bind_error() {
    let first = ArDroneEmulator::bind(&config(), MonoTime::ZERO).unwrap();
    let mut clash = config();
    clash.at_port = first.addresses().at.port();
    let error = ArDroneEmulator::bind(&clash, MonoTime::ZERO).unwrap_err();
    assert!(
        matches!(error, EmulatorError::Bind { socket: "at", .. }),
        "{error}"
    );
}

#[test]
fn the_per_datagram_path_does_not_allocate_after_start_up() {
    let mut rig = Rig::new();
    rig.wake();
    rig.config("general:navdata_demo", "FALSE");
    rig.airborne();
    let mut buffer = [0u8; 4096];
    let at = rig.emu.addresses().at;
    let mut flight = |rig: &mut Rig, i: u32| {
        let mut datagram = Datagram::new();
        let seq = 10_000 + 5 * i;
        datagram.push(seq, &TAKEOFF).unwrap();
        datagram.push(seq + 1, &pcmd(0.1, -0.2, 0.1, 0.3)).unwrap();
        datagram.push(seq + 2, &AtCommand::ComWdg).unwrap();
        let config = AtCommand::Config {
            key: "control:altitude_max",
            value: if i.is_multiple_of(2) { "5000" } else { "6000" },
        };
        datagram.push(seq + 3, &config).unwrap();
        datagram
            .push(
                seq + 4,
                &AtCommand::Ctrl {
                    mode: 5,
                    argument: 0,
                },
            )
            .unwrap();
        rig.at.send_to(datagram.as_bytes(), at).unwrap();
        rig.now += 5 * MS;
        rig.emu.pump(rig.now).unwrap();
        let (len, _) = rig.nav.recv_from(&mut buffer).unwrap();
        assert!(len > 24);
    };
    rig.drain();
    for i in 0..20 {
        flight(&mut rig, i);
    }
    let ((), allocations) = counted(|| {
        for i in 20..400 {
            flight(&mut rig, i);
        }
    });
    assert_eq!(allocations, 0);
    assert_eq!(rig.emu.stats().malformed_commands, 0);
    assert_eq!(rig.emu.config_value("control:altitude_max"), Some("6000"));
}

/// A datagram of good commands, damaged ones, or noise.
fn datagram() -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        proptest::collection::vec(any::<u8>(), 0..1200),
        (any::<u32>(), any::<i32>(), any::<i32>()).prop_map(|(seq, a, b)| {
            format!("AT*PCMD={seq},{a},{b},{a},{b},{a}\rAT*REF={seq},{b}\rAT*CTRL={seq},{a},{b}\r")
                .into_bytes()
        }),
        ("[ -~]{0,40}", "[ -~]{0,40}", any::<u32>()).prop_map(|(key, value, seq)| {
            format!("AT*CONFIG={seq},\"{key}\",\"{value}\"\rAT*CONFIG_IDS={seq},\"{key}\"\r")
                .into_bytes()
        }),
        proptest::collection::vec(
            prop_oneof![
                Just(b"AT*".to_vec()),
                Just(b"\r".to_vec()),
                Just(b",".to_vec()),
                Just(b"\"".to_vec()),
                Just(b"=".to_vec()),
                Just(b"REF".to_vec()),
                Just(b"1".to_vec()),
                Just(b"-".to_vec()),
                Just(b"CONFIG".to_vec())
            ],
            0..60,
        )
        .prop_map(|parts| parts.concat()),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn random_datagrams_never_break_the_emulator(datagrams in proptest::collection::vec(datagram(), 1..12)) {
        let mut rig = Rig::new();
        rig.wake();
        for bytes in &datagrams {
            rig.send_raw(bytes);
            rig.pump(7 * MS);
        }
        rig.idle(Duration::from_millis(100), 10 * MS);
        let stats = rig.emu.stats();
        prop_assert_eq!(stats.at_datagrams, datagrams.len() as u64);
        // Every command is counted once: accepted, stale or malformed.
        let commands: u64 = datagrams
            .iter()
            .map(|d| tandem_ardrone::at::parse(d).count() as u64)
            .sum();
        prop_assert_eq!(stats.at_commands + stats.stale_commands + stats.malformed_commands, commands);
        prop_assert!(rig.emu.drone().true_pose().translation.z.is_finite());
        prop_assert!(stats.navdata_sent > 0);
    }
}
