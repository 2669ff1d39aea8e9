//! The KUKA KRC emulator over real loopback sockets, driven by a hand-advanced time, against a
//! tiny remote written here with the FRI codec.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use core::time::Duration;
use std::io::ErrorKind;
use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use proptest::prelude::*;
use tandem_fri::codec::{
    CMD_SIZE, CmdData, CmdFlags, FriControl, FriQuality, FriState, Header, KrlData, MSR_SIZE,
    MsrData, RobotCommand,
};
use tandem_hal::{Error as _, ErrorKind as HalErrorKind, LWR4_LIMITS, MonoTime, MonotonicClock};
use tandem_krc_emulator::{KrcEmulator, KrcEmulatorConfig, KrcError, KrcEventKind, KrcMessage};
use tandem_sim::SimLwrConfig;
use tandem_test_support::{CountingAllocator, counted};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

const MS: Duration = Duration::from_millis(1);
/// A failsafe for blocking reads, never a synchronisation.
const FAILSAFE: Duration = Duration::from_secs(2);
const T0: f64 = 100.0;

/// The KRC emulator and a remote on loopback, with the time in the test's hand.
struct Rig {
    krc: KrcEmulator,
    remote: UdpSocket,
    now: MonoTime,
    /// Time between pumps.
    dt: Duration,
    /// The remote's sendSeqCount.
    seq: u16,
    /// The remote's cmdFlags.
    flags: CmdFlags,
    /// The remote's `$FRI_FRM_*`.
    krl: KrlData,
    /// The last measurement received.
    last: Option<MsrData>,
}

fn remote_socket() -> UdpSocket {
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    socket.set_read_timeout(Some(FAILSAFE)).unwrap();
    socket
}

impl Rig {
    fn new() -> Rig {
        Rig::with(|_| {})
    }

    fn with(tweak: impl FnOnce(&mut KrcEmulatorConfig)) -> Rig {
        let remote = remote_socket();
        let mut config = KrcEmulatorConfig::default().ephemeral();
        config.remote = remote.local_addr().unwrap();
        // A window of 100 measurements at 1 ms keeps these tests short; the default (1 s)
        // has tests of its own.
        config.quality.window = 0.1;
        tweak(&mut config);
        let now = MonoTime::from_secs_f64(T0);
        let krc = KrcEmulator::bind(&config, now).unwrap();
        Rig {
            krc,
            remote,
            now,
            dt: MS,
            seq: 0,
            flags: CmdFlags::POSITION,
            krl: KrlData::default(),
            last: None,
        }
    }

    fn open(&mut self, cycle: Duration) {
        self.dt = cycle;
        assert_eq!(
            self.krc.fri_open(cycle, self.now).unwrap(),
            FriState::Monitor
        );
    }

    /// The next measurement (blocking, with the failsafe).
    fn recv(&self) -> MsrData {
        let mut buf = [0u8; 2048];
        let (len, from) = self.remote.recv_from(&mut buf).expect("a measurement");
        assert_eq!(from, self.krc.local_addr());
        assert_eq!(len, MSR_SIZE);
        MsrData::decode(&buf[..len]).unwrap()
    }

    /// Advances by `dt` and pumps; returns the measurement sent, if one was.
    fn step(&mut self) -> Option<MsrData> {
        self.now += self.dt;
        let before = self.krc.stats().msr_sent;
        self.krc.pump(self.now).unwrap();
        let sent = self.krc.stats().msr_sent - before;
        assert!(sent <= 1, "one measurement per pump at most");
        if sent == 1 {
            let msr = self.recv();
            self.last = Some(msr);
            Some(msr)
        } else {
            None
        }
    }

    /// Answers the last measurement with `jnt_pos` (and the Cartesian setpoint mirrored).
    fn answer(&mut self, jnt_pos: [f32; 7]) {
        let msr = self.last.expect("a measurement to answer");
        self.answer_to(&msr, jnt_pos);
    }

    /// Answers `msr` (not necessarily the last) with `jnt_pos`.
    fn answer_to(&mut self, msr: &MsrData, jnt_pos: [f32; 7]) {
        self.seq = self.seq.wrapping_add(1);
        let mut cart_pos = msr.data.cmd_cart_pos;
        for (c, o) in cart_pos.iter_mut().zip(msr.data.cmd_cart_pos_fri_offset) {
            *c += o;
        }
        let cmd = CmdData {
            head: Header::cmd(self.seq, msr.head.send_seq),
            krl: self.krl,
            cmd: RobotCommand {
                flags: self.flags,
                jnt_pos,
                cart_pos,
                ..RobotCommand::default()
            },
        };
        let mut buf = [0u8; CMD_SIZE];
        cmd.encode(&mut buf);
        self.remote.send_to(&buf, self.krc.local_addr()).unwrap();
    }

    /// Answers with the mirror rule (`docs/protocols/fri.md` §2.3).
    fn mirror(&mut self) {
        let q = self.last.unwrap().commanded_joint_positions();
        self.answer(q);
    }

    /// `n` pumps, each measurement answered at once by mirroring.
    fn mirrored(&mut self, n: usize) {
        for _ in 0..n {
            if self.step().is_some() {
                self.mirror();
            }
        }
    }

    /// `n` pumps, each measurement answered at once with `f(k, measurement)`.
    fn commanded(&mut self, n: usize, mut f: impl FnMut(usize, &MsrData) -> [f32; 7]) {
        for k in 0..n {
            if let Some(msr) = self.step() {
                let q = f(k, &msr);
                self.answer(q);
            }
        }
    }

    /// `n` pumps without answering.
    fn silent(&mut self, n: usize) {
        for _ in 0..n {
            self.step();
        }
    }

    /// friOpen at 1 ms, a window of mirrored answers, friStart.
    fn commanding(&mut self) {
        self.open(MS);
        self.mirrored(110);
        assert_eq!(self.krc.quality(), FriQuality::Perfect);
        assert_eq!(self.krc.fri_start(self.now).unwrap(), FriState::Command);
        // The answer to the last MON measurement, then the first CMD measurement.
        self.mirrored(2);
        assert_eq!(self.last.unwrap().intf.state, FriState::Command);
    }

    fn positions(&self) -> [f64; 7] {
        self.krc.arm().true_positions()
    }

    /// The texts of the error events, in order.
    fn error_texts(&self) -> Vec<&'static str> {
        self.krc.events().iter().filter_map(|e| e.text()).collect()
    }

    fn fallbacks(&self) -> u64 {
        self.krc.stats().fallbacks_to_monitor
    }
}

fn f32s(q: [f64; 7]) -> [f32; 7] {
    q.map(|v| v as f32)
}

fn max_abs_diff(a: [f64; 7], b: [f64; 7]) -> f64 {
    a.iter()
        .zip(b.iter())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// Asserts that the last error is `text`, in CMD, and that the KRC is back in MON.
fn assert_fell_back(rig: &Rig, text: &str) {
    let error = rig.krc.last_error().expect("an error event");
    assert_eq!(error.text(), Some(text), "{error}");
    assert!(
        matches!(
            error.kind,
            KrcEventKind::Error {
                state: FriState::Command,
                ..
            }
        ),
        "{error}"
    );
    assert_eq!(rig.krc.state(), FriState::Monitor);
    assert_eq!(rig.fallbacks(), 1);
    let back = rig.krc.events().last().unwrap();
    assert_eq!(
        back.kind,
        KrcEventKind::State {
            from: FriState::Command,
            to: FriState::Monitor
        }
    );
}

// ---- states and measurements ----

#[test]
fn off_sends_nothing_and_discards_commands() {
    let mut rig = Rig::new();
    for _ in 0..200 {
        rig.step();
    }
    assert_eq!(rig.krc.stats().msr_sent, 0);
    rig.remote.set_nonblocking(true).unwrap();
    let mut buf = [0u8; 2048];
    let err = rig.remote.recv_from(&mut buf).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::WouldBlock);
    rig.remote.set_nonblocking(false).unwrap();

    // A command while OFF is read and thrown away.
    rig.last = Some(MsrData::default());
    rig.krl.int[0] = 7;
    rig.answer([0.0; 7]);
    rig.step();
    assert_eq!(rig.krc.stats().drops.while_off, 1);
    assert_eq!(rig.krc.stats().cmd_received, 0);
    assert_eq!(rig.krc.krl_from_remote().int[0], 0);

    // The first measurement after friOpen is the first ever.
    rig.open(MS);
    let first = rig.step().unwrap();
    assert_eq!(first.head.send_seq, 1);
    assert_eq!(first.intf.state, FriState::Monitor);
    assert_eq!(first.intf.quality, FriQuality::Unacceptable);
}

fn count_measurements(cycle: Duration, pump: Duration, total: Duration) -> (u64, Vec<MsrData>) {
    let mut rig = Rig::new();
    rig.open(cycle);
    // The first measurement goes at friOpen's time; count the ones after it.
    rig.krc.pump(rig.now).unwrap();
    rig.recv();
    rig.dt = pump;
    let end = rig.now + total;
    let mut got = Vec::new();
    while rig.now < end {
        if let Some(m) = rig.step() {
            got.push(m);
        }
    }
    (rig.krc.stats().msr_sent, got)
}

#[test]
fn fri_open_sends_a_measurement_every_cycle() {
    for (cycle, pump, expected) in [
        (MS, MS, 1000),
        (MS, Duration::from_micros(250), 1000),
        (10 * MS, MS, 100),
        (10 * MS, 10 * MS, 100),
    ] {
        let (sent, got) = count_measurements(cycle, pump, Duration::from_secs(1));
        assert_eq!(sent, expected + 1, "cycle {cycle:?} pumped every {pump:?}");
        assert_eq!(got.len() as u64, expected);
        let c = cycle.as_secs_f32();
        for pair in got.windows(2) {
            assert!(
                (pair[1].intf.timestamp - pair[0].intf.timestamp - c).abs() < 1e-5,
                "{} then {}",
                pair[0].intf.timestamp,
                pair[1].intf.timestamp
            );
        }
        let m = got.last().unwrap();
        assert_eq!(m.intf.desired_msr_sample_time, c);
        assert_eq!(m.intf.desired_cmd_sample_time, c);
    }
}

#[test]
fn a_late_pump_skips_measurements_instead_of_bursting() {
    let mut rig = Rig::new();
    rig.open(MS);
    rig.step();
    rig.dt = 50 * MS;
    assert!(rig.step().is_some());
    rig.dt = MS;
    rig.silent(10);
    assert_eq!(rig.krc.stats().msr_sent, 12);
    assert_eq!(rig.krc.next_deadline(), rig.now + MS);
}

#[test]
fn a_measurement_describes_the_krc_and_the_arm() {
    let mut rig = Rig::new();
    rig.open(2 * MS);
    let m = rig.step().unwrap();
    assert_eq!(m.head.packet_size as usize, MSR_SIZE);
    assert_eq!(m.head.datagram_id, 0x2006);
    assert_eq!(m.robot.power, 0x7F);
    assert_eq!(m.robot.control, FriControl::Position);
    assert_eq!((m.robot.error, m.robot.warning), (0, 0));
    assert!(m.robot.temperature.iter().all(|t| (20.0..40.0).contains(t)));
    let initial = SimLwrConfig::default().initial_positions;
    assert_eq!(m.data.msr_jnt_pos, f32s(initial));
    assert_eq!(m.data.cmd_jnt_pos, f32s(initial));
    assert_eq!(m.data.cmd_jnt_pos_fri_offset, [0.0; 7]);
    assert_eq!(m.commanded_joint_positions(), f32s(rig.krc.setpoint()));
    assert!((m.intf.timestamp - 0.002).abs() < 1e-6);
    // The flange frame: a rotation (unit rows) and a point within the arm's reach.
    let f = m.data.msr_cart_pos;
    for row in 0..3 {
        let n: f32 = (0..3).map(|j| f[4 * row + j].powi(2)).sum();
        assert!((n - 1.0).abs() < 1e-5, "{f:?}");
    }
    let reach = (f[3].powi(2) + f[7].powi(2) + (f[11] - 0.3105).powi(2)).sqrt();
    assert!(reach > 0.2 && reach < 0.87, "{f:?}");
    assert_eq!(m.data.cmd_cart_pos, f);
    // Not modelled, documented as zeros.
    assert_eq!(m.data.jacobian, [0.0; 42]);
    assert_eq!(m.data.mass_matrix, [0.0; 49]);
}

#[test]
fn header_counters_count_up_reflect_the_remote_and_wrap() {
    let mut rig = Rig::new();
    rig.open(MS);
    rig.seq = 65_530;
    let mut previous = rig.step().unwrap();
    rig.mirror();
    for _ in 0..20 {
        let m = rig.step().unwrap();
        assert_eq!(m.head.send_seq, previous.head.send_seq.wrapping_add(1));
        // The remote's sendSeqCount of the command answering the previous measurement.
        assert_eq!(m.head.refl_seq, rig.seq);
        previous = m;
        rig.mirror();
    }
    assert!(
        rig.seq < 20,
        "the remote's counter wrapped and is reflected"
    );

    // The KRC's own counter wraps after 65535 (65536 measurements in all).
    rig.silent(65_536 - 22);
    let m = rig.step().unwrap();
    assert_eq!(m.head.send_seq, 0, "65536th measurement");
    assert_eq!(rig.step().unwrap().head.send_seq, 1);
    assert_eq!(rig.krc.stats().msr_sent, 65_537);
}

// ---- quality ----

#[test]
fn fri_start_is_refused_at_low_quality_and_accepted_after_a_window_of_good_answers() {
    let mut rig = Rig::new();
    rig.open(MS);
    rig.mirrored(10);
    let err = rig.krc.fri_start(rig.now).unwrap_err();
    assert!(matches!(
        err.message(),
        Some(KrcMessage::StartQuality {
            quality: FriQuality::Unacceptable
        })
    ));
    assert_eq!(err.kind(), HalErrorKind::Rejected);
    assert_eq!(rig.krc.state(), FriState::Monitor);
    assert_eq!(
        rig.krc.last_error().unwrap().text(),
        Some("friStart refused: FRI quality below OK")
    );

    rig.mirrored(100);
    assert_eq!(rig.krc.quality(), FriQuality::Perfect);
    // The climb of the warm-up, as a KCP shows it.
    let climb: Vec<_> = rig
        .krc
        .events()
        .iter()
        .filter_map(|e| match e.kind {
            KrcEventKind::Quality { to, .. } => Some(to),
            _ => None,
        })
        .collect();
    assert_eq!(
        climb,
        [FriQuality::Bad, FriQuality::Ok, FriQuality::Perfect]
    );
    assert_eq!(rig.krc.fri_start(rig.now).unwrap(), FriState::Command);
    assert_eq!(rig.krc.state(), FriState::Command);
    assert_eq!(rig.step().unwrap().intf.state, FriState::Command);
}

#[test]
fn fri_start_is_refused_at_bad_quality() {
    let mut rig = Rig::new();
    rig.open(MS);
    rig.mirrored(110);
    rig.krc.faults().drop_next = 5;
    rig.mirrored(10);
    assert_eq!(rig.krc.quality(), FriQuality::Bad);
    let err = rig.krc.fri_start(rig.now).unwrap_err();
    assert_eq!(
        err.message(),
        Some(KrcMessage::StartQuality {
            quality: FriQuality::Bad
        })
    );
    assert_eq!(rig.krc.state(), FriState::Monitor);
}

#[test]
fn lockstep_answers_are_on_time_and_perfect() {
    let mut rig = Rig::new();
    rig.open(MS);
    rig.mirrored(300);
    let s = rig.krc.statistics();
    assert_eq!(rig.krc.quality(), FriQuality::Perfect);
    assert_eq!(s.answer_rate, 1.0);
    assert_eq!(s.miss_rate, 0.0);
    assert_eq!(s.miss_counter, 0);
    assert!((s.latency - 0.001).abs() < 1e-7, "{s:?}");
    assert!(s.jitter < 1e-7, "{s:?}");
    let stats = rig.krc.stats();
    assert_eq!(stats.cmd_received, 299, "the last answer is not read yet");
    assert_eq!(stats.cmd_on_time, 299);
    assert_eq!(
        (stats.cmd_late, stats.cmd_missed, stats.cmd_stale),
        (0, 0, 0)
    );
    // What the measurement carries is what the KRC reports.
    rig.mirror();
    let m = rig.step().unwrap();
    assert_eq!(m.intf.quality, FriQuality::Perfect);
    assert_eq!(m.intf.stat.answer_rate, 1.0);

    // Slower pumps than the cycle: the answer is read a pump later, still before the next
    // measurement.
    let mut rig = Rig::new();
    rig.open(10 * MS);
    rig.dt = MS;
    rig.mirrored(2000);
    assert_eq!(rig.krc.quality(), FriQuality::Perfect);
    assert!((rig.krc.statistics().latency - 0.001).abs() < 1e-7);
}

#[test]
fn a_silent_remote_stays_unacceptable_and_counts_misses() {
    let mut rig = Rig::new();
    rig.open(MS);
    rig.silent(150);
    assert_eq!(rig.krc.quality(), FriQuality::Unacceptable);
    let s = rig.krc.statistics();
    assert_eq!(s.miss_rate, 1.0);
    assert_eq!(s.answer_rate, 0.0);
    assert_eq!(s.miss_counter, 149);
    assert_eq!(rig.krc.stats().cmd_missed, 149);
}

#[test]
fn a_single_drop_lowers_the_quality_to_ok_for_a_window_without_a_fallback() {
    let mut rig = Rig::new();
    rig.commanding();
    rig.krc.faults().drop_next = 1;
    rig.mirrored(5);
    assert_eq!(rig.krc.quality(), FriQuality::Ok);
    assert_eq!(rig.krc.statistics().miss_counter, 1);
    assert_eq!(rig.krc.stats().cmd_dropped, 1);
    rig.mirrored(100);
    assert_eq!(rig.krc.quality(), FriQuality::Perfect);
    assert_eq!(rig.krc.state(), FriState::Command);
    assert_eq!(rig.fallbacks(), 0);
}

#[test]
fn injected_drops_lower_the_quality_and_fall_back_to_monitor() {
    let mut rig = Rig::with(|c| c.seed = 3);
    rig.commanding();
    rig.krc.faults().drop_probability = 0.1;
    let mut cycles = 0;
    while rig.krc.state() == FriState::Command {
        assert!(
            cycles < 100,
            "still commanding after a window of 10 % drops"
        );
        rig.mirrored(1);
        cycles += 1;
    }
    assert!(!matches!(
        rig.krc.quality(),
        FriQuality::Ok | FriQuality::Perfect
    ));
    assert_fell_back(&rig, "FRI quality below OK: back to monitor mode");
    assert!(rig.krc.stats().cmd_dropped >= 3);
    // The remote keeps mirroring, the drops stop: the quality recovers and CMD can resume.
    rig.krc.faults().drop_probability = 0.0;
    rig.mirrored(110);
    assert_eq!(rig.krc.quality(), FriQuality::Perfect);
    assert_eq!(rig.krc.fri_start(rig.now).unwrap(), FriState::Command);
}

#[test]
fn injected_latency_of_two_cycles_falls_back_to_monitor() {
    let mut rig = Rig::new();
    rig.commanding();
    rig.krc.faults().extra_latency = 2 * MS;
    let mut cycles = 0;
    while rig.krc.state() == FriState::Command {
        assert!(
            cycles < 100,
            "still commanding after a window of late answers"
        );
        rig.mirrored(1);
        cycles += 1;
    }
    assert_fell_back(&rig, "FRI quality below OK: back to monitor mode");
    rig.mirrored(200);
    let s = rig.krc.statistics();
    assert!((s.latency - 0.003).abs() < 1e-6, "{s:?}");
    assert_eq!(s.miss_rate, 1.0);
    assert!(s.answer_rate > 0.95, "{s:?}");
    assert_eq!(rig.krc.quality(), FriQuality::Unacceptable);
    assert!(rig.krc.stats().cmd_late > 200);
    assert!(rig.krc.next_deadline() <= rig.now + MS);
}

// ---- commanding ----

#[test]
fn a_command_with_new_joint_positions_is_logged_with_its_arrival() {
    let mut rig = Rig::new();
    rig.commanding();
    let log = *rig.krc.command_changes();
    // The mirrored answers repeat the setpoint: one change, the first command.
    assert_eq!(log.count(), 1);
    let held = rig.last.unwrap().commanded_joint_positions();
    rig.commanded(5, |_, _| held);
    assert_eq!(rig.krc.command_changes().count(), 1);
    // New positions: logged at the pump that reads them, once while they are repeated.
    let mut moved = held;
    moved[3] += 1e-3;
    rig.commanded(1, |_, _| moved);
    rig.step();
    let arrived = rig.now;
    rig.commanded(3, |_, _| moved);
    let log = *rig.krc.command_changes();
    assert_eq!(log.count(), 2);
    assert_eq!(log.last(), Some(arrived));
    assert_eq!(
        log.first_at_or_after(log.get(0).unwrap() + MS),
        Some(arrived)
    );
    assert_eq!(rig.krc.state(), FriState::Command);
}

#[test]
fn a_trajectory_moves_the_arm_in_command_mode_but_not_in_monitor() {
    let initial = SimLwrConfig::default().initial_positions;
    let wave = |k: usize, j: usize| {
        let t = k as f64 * 1e-3;
        initial[j] + 0.2 * (core::f64::consts::TAU * 0.5 * t).sin()
    };
    let mut rig = Rig::new();
    rig.open(MS);
    rig.commanded(500, |k, _| core::array::from_fn(|j| wave(k, j) as f32));
    assert_eq!(rig.positions(), initial, "monitor mode executes nothing");
    assert_eq!(rig.krc.setpoint(), initial);

    rig.mirrored(20);
    assert_eq!(rig.krc.fri_start(rig.now).unwrap(), FriState::Command);
    rig.mirrored(1);
    let mut last = [0.0f64; 7];
    rig.commanded(500, |k, _| {
        last = core::array::from_fn(|j| wave(k, j));
        f32s(last)
    });
    rig.step();
    let q = rig.positions();
    assert!(
        (q[0] - initial[0]).abs() > 0.15,
        "the arm moved: {q:?} from {initial:?}"
    );
    assert!(
        max_abs_diff(q, last) < 0.02,
        "it follows: {q:?} vs {last:?}"
    );
    // The mirror rule holds in CMD: cmdJntPos + offset is the setpoint, the last command.
    let m = rig.last.unwrap();
    assert!(max_abs_diff(m.commanded_joint_positions().map(f64::from), last) < 1e-5);
    assert_eq!(
        m.data.cmd_jnt_pos,
        f32s(initial),
        "the KRC's own command stays"
    );
    assert!(max_abs_diff(m.data.msr_jnt_pos.map(f64::from), q) < 1e-5);
    assert!(m.data.msr_jnt_trq.iter().any(|t| t.abs() > 0.01), "{m:?}");

    // friStop: held where FRI left it, commands no longer executed.
    assert_eq!(rig.krc.fri_stop().unwrap(), FriState::Monitor);
    rig.mirrored(50);
    let held = rig.positions();
    rig.commanded(100, |_, _| f32s(initial));
    assert!(max_abs_diff(rig.positions(), held) < 1e-4);
    assert!(max_abs_diff(rig.krc.setpoint(), last) < 1e-6);
}

#[test]
fn joint_impedance_with_every_flag_moves_the_arm() {
    let mut rig = Rig::new();
    rig.krc.set_control(FriControl::JointImpedance).unwrap();
    rig.flags = CmdFlags::JOINT_IMPEDANCE;
    rig.commanding();
    let start = rig.krc.setpoint();
    rig.commanded(200, |k, _| {
        let mut q = start;
        q[3] += 0.5e-3 * k as f64;
        f32s(q)
    });
    assert_eq!(rig.krc.state(), FriState::Command);
    assert!(rig.positions()[3] - start[3] > 0.08);
    assert_eq!(rig.last.unwrap().robot.control, FriControl::JointImpedance);
}

#[test]
fn cmd_flags_changed_during_cmd_mode_falls_back() {
    let mut rig = Rig::new();
    rig.commanding();
    rig.mirrored(10);
    assert_eq!(rig.krc.state(), FriState::Command);
    rig.flags = CmdFlags::POSITION.with(CmdFlags::JNT_TRQ);
    rig.mirrored(3);
    assert_fell_back(&rig, "cmdFlags changed during cmd mode");
    assert!(matches!(
        rig.krc.last_error().unwrap().message(),
        Some(KrcMessage::CmdFlagsChanged { expected, found })
            if expected == CmdFlags::POSITION && found.contains(CmdFlags::JNT_TRQ)
    ));
}

#[test]
fn excessive_commanded_joint_speed_falls_back_and_holds_the_arm() {
    let mut rig = Rig::new();
    rig.commanding();
    let start = rig.krc.setpoint();
    let limit = LWR4_LIMITS.max_velocity[0];
    // 90 % of A1's limit is accepted...
    rig.commanded(100, |k, _| {
        let mut q = start;
        q[0] += 0.9 * limit * 1e-3 * (k + 1) as f64;
        f32s(q)
    });
    assert_eq!(rig.krc.state(), FriState::Command);
    rig.step();
    let before = rig.krc.setpoint();
    assert!(before[0] - start[0] > 0.9 * limit * 0.099);
    // ... a step of 5 ms of the limit in one cycle is not.
    let mut jump = before;
    jump[0] += 5.0 * limit * 1e-3;
    rig.answer(f32s(jump));
    rig.step();
    assert_fell_back(&rig, "excessive commanded joint speed");
    assert!(matches!(
        rig.krc.last_error().unwrap().message(),
        Some(KrcMessage::ExcessiveJointSpeed { joint: 0, speed, .. }) if speed > 4.0 * limit
    ));
    assert_eq!(
        rig.krc.setpoint(),
        before,
        "held at the last accepted setpoint"
    );
    rig.silent(200);
    assert!(max_abs_diff(rig.positions(), before) < 1e-6);
}

#[test]
fn commanded_joint_position_outside_limits_falls_back() {
    let a1_max = LWR4_LIMITS.max_position[0];
    let mut rig = Rig::with(|c| c.arm.initial_positions[0] = a1_max - 0.01);
    rig.commanding();
    let start = rig.krc.setpoint();
    rig.commanded(100, |k, _| {
        let mut q = start;
        q[0] += 0.5e-3 * (k + 1) as f64;
        f32s(q)
    });
    rig.step();
    assert_fell_back(&rig, "commanded joint position outside limits");
    assert!(rig.positions()[0] <= a1_max);
    assert!(rig.krc.setpoint()[0] <= a1_max);
    assert!(
        rig.krc.setpoint()[0] > a1_max - 0.001,
        "it went up to the limit"
    );
}

#[test]
fn a_non_finite_position_is_outside_the_limits() {
    let mut rig = Rig::new();
    rig.commanding();
    let mut q = f32s(rig.krc.setpoint());
    q[5] = f32::NAN;
    rig.answer(q);
    rig.step();
    assert_fell_back(&rig, "commanded joint position outside limits");
}

#[test]
fn missing_flags_fall_back_with_the_field_not_initialized() {
    for (control, flags, text) in [
        (
            FriControl::Position,
            CmdFlags(0),
            "cmd.jntPos not properly initialized",
        ),
        (
            FriControl::JointImpedance,
            CmdFlags::POSITION,
            "cmd.addJntTrq not properly initialized",
        ),
        (
            FriControl::CartesianImpedance,
            CmdFlags::POSITION,
            "cmd.cartPos not properly initialized",
        ),
    ] {
        let mut rig = Rig::new();
        rig.krc.set_control(control).unwrap();
        rig.flags = flags;
        rig.commanding_until_first_command();
        assert_fell_back(&rig, text);
    }
}

impl Rig {
    /// friOpen, a window of mirrored answers, friStart, and the first command in CMD.
    fn commanding_until_first_command(&mut self) {
        self.open(MS);
        self.mirrored(110);
        assert_eq!(self.krc.fri_start(self.now).unwrap(), FriState::Command);
        self.mirrored(1);
    }
}

#[test]
fn cartesian_impedance_with_every_flag_commands_and_holds_the_arm() {
    let mut rig = Rig::new();
    rig.krc.set_control(FriControl::CartesianImpedance).unwrap();
    rig.flags = CmdFlags::CARTESIAN_IMPEDANCE;
    rig.commanding();
    let start = rig.positions();
    rig.mirrored(100);
    assert_eq!(rig.krc.state(), FriState::Command);
    assert_eq!(
        rig.positions(),
        start,
        "no inverse kinematics: the arm holds"
    );
}

#[test]
fn fri_start_without_mirroring_is_an_interpolation_error() {
    let mut rig = Rig::new();
    rig.open(MS);
    let mut q = rig.krc.setpoint();
    q[2] += 0.01;
    rig.commanded(110, |_, _| f32s(q));
    assert_eq!(rig.krc.quality(), FriQuality::Perfect);
    let err = rig.krc.fri_start(rig.now).unwrap_err();
    assert!(
        matches!(
            err.message(),
            Some(KrcMessage::InterpolationError { joint: 2, deviation })
                if (deviation - 0.01).abs() < 1e-6
        ),
        "{err}"
    );
    assert!(err.to_string().contains("FRI interpolation error"), "{err}");
    assert_eq!(rig.krc.state(), FriState::Monitor);
    let error = rig.krc.last_error().unwrap();
    assert_eq!(error.text(), Some("FRI interpolation error"));
    assert!(matches!(
        error.kind,
        KrcEventKind::Error {
            state: FriState::Monitor,
            ..
        }
    ));
    // Within the tolerance it is accepted.
    let mut q = rig.krc.setpoint();
    q[2] += 0.5 * tandem_krc_emulator::MIRROR_TOLERANCE;
    rig.commanded(3, |_, _| f32s(q));
    assert_eq!(rig.krc.fri_start(rig.now).unwrap(), FriState::Command);
}

#[test]
fn cartesian_impedance_needs_cart_pos_mirrored_at_fri_start() {
    let mut rig = Rig::new();
    rig.krc.set_control(FriControl::CartesianImpedance).unwrap();
    rig.flags = CmdFlags::CARTESIAN_IMPEDANCE;
    rig.open(MS);
    // The remote sends the measured frame shifted by 5 cm.
    for _ in 0..110 {
        let msr = rig.step().unwrap();
        let mut cmd = CmdData {
            head: Header::cmd(rig.seq, msr.head.send_seq),
            ..CmdData::default()
        };
        cmd.cmd.flags = rig.flags;
        cmd.cmd.cart_pos = msr.data.cmd_cart_pos;
        cmd.cmd.cart_pos[3] += 0.05;
        let mut buf = [0u8; CMD_SIZE];
        cmd.encode(&mut buf);
        rig.remote.send_to(&buf, rig.krc.local_addr()).unwrap();
    }
    let err = rig.krc.fri_start(rig.now).unwrap_err();
    assert!(
        err.to_string()
            .contains("cmd.cartPos not properly initialized"),
        "{err}"
    );
    rig.mirrored(3);
    assert_eq!(rig.krc.fri_start(rig.now).unwrap(), FriState::Command);
}

#[test]
fn drives_off_refuse_fri_start_and_hold_the_arm_in_command_mode() {
    let mut rig = Rig::new();
    rig.open(MS);
    rig.mirrored(110);
    rig.krc.set_power(false);
    let m = rig.step().unwrap();
    assert_eq!(m.robot.power, 0);
    rig.mirror();
    let err = rig.krc.fri_start(rig.now).unwrap_err();
    assert_eq!(err.message(), Some(KrcMessage::PowerOff));
    rig.krc.set_power(true);
    rig.mirrored(2);
    assert_eq!(rig.krc.fri_start(rig.now).unwrap(), FriState::Command);
    rig.mirrored(2);

    // In CMD with the drives off, commands are read but not executed.
    rig.krc.set_power(false);
    let held = rig.positions();
    let start = rig.krc.setpoint();
    rig.commanded(100, |k, _| {
        let mut q = start;
        q[0] += 1e-3 * k as f64;
        f32s(q)
    });
    assert_eq!(rig.positions(), held);
    assert_eq!(rig.krc.state(), FriState::Command);
    // Drives on again and the remote mirrors: commanding resumes.
    rig.mirrored(2);
    rig.krc.set_power(true);
    rig.mirrored(2);
    let start = rig.krc.setpoint();
    rig.commanded(100, |k, _| {
        let mut q = start;
        q[0] += 1e-3 * k as f64;
        f32s(q)
    });
    assert_eq!(rig.krc.state(), FriState::Command);
    assert!(rig.positions()[0] - held[0] > 0.05);
}

// ---- the KRL calls ----

#[test]
fn fri_stop_and_fri_close() {
    let mut rig = Rig::new();
    assert!(rig.krc.fri_stop().is_err(), "friStop while OFF");
    assert!(rig.krc.fri_start(rig.now).is_err(), "friStart while OFF");
    rig.commanding();
    assert!(rig.krc.fri_open(MS, rig.now).is_err(), "friOpen while open");
    let err = rig.krc.set_control(FriControl::JointImpedance).unwrap_err();
    assert_eq!(err.message(), Some(KrcMessage::StrategyInCommandMode));
    let start = rig.krc.setpoint();
    rig.commanded(100, |k, _| {
        let mut q = start;
        q[1] += 1e-3 * k as f64;
        f32s(q)
    });
    assert_eq!(rig.krc.fri_stop().unwrap(), FriState::Monitor);
    assert_eq!(rig.krc.fri_stop().unwrap(), FriState::Monitor);
    assert_eq!(rig.fallbacks(), 0, "friStop is no fallback");
    rig.mirrored(10);
    let m = rig.last.unwrap();
    assert_eq!(m.intf.state, FriState::Monitor);
    assert!(
        m.data.cmd_jnt_pos_fri_offset[1] > 0.09,
        "the offset stays in MON"
    );
    let setpoint = rig.krc.setpoint();

    assert_eq!(rig.krc.fri_close().unwrap(), FriState::Off);
    assert_eq!(rig.krc.quality(), FriQuality::Unacceptable);
    let sent = rig.krc.stats().msr_sent;
    rig.silent(100);
    assert_eq!(rig.krc.stats().msr_sent, sent, "OFF sends nothing");
    assert!(rig.krc.set_control(FriControl::JointImpedance).is_ok());

    // A new session starts its statistics afresh, at its own cycle; the offset became the
    // KRC's command.
    rig.open(10 * MS);
    let m = rig.step().unwrap();
    assert_eq!(m.intf.quality, FriQuality::Unacceptable);
    assert_eq!(m.intf.stat.miss_counter, 0);
    assert_eq!(m.data.cmd_jnt_pos, f32s(setpoint));
    assert_eq!(m.data.cmd_jnt_pos_fri_offset, [0.0; 7]);
    assert_eq!(m.robot.control, FriControl::JointImpedance);
    rig.mirror();
    rig.mirrored(110);
    assert_eq!(
        rig.krc.quality(),
        FriQuality::Perfect,
        "latency in the new cycles"
    );

    let states: Vec<_> = rig
        .krc
        .events()
        .iter()
        .filter_map(|e| match e.kind {
            KrcEventKind::State { to, .. } => Some(to),
            _ => None,
        })
        .collect();
    use FriState::{Command, Monitor, Off};
    assert_eq!(states, [Monitor, Command, Monitor, Off, Monitor]);
}

#[test]
fn fri_open_checks_the_cycle_and_strategy_checks_the_mode() {
    let mut rig = Rig::new();
    for bad in [Duration::ZERO, Duration::from_micros(500), 101 * MS] {
        let err = rig.krc.fri_open(bad, rig.now).unwrap_err();
        assert_eq!(err.message(), Some(KrcMessage::InvalidCycle { cycle: bad }));
        assert_eq!(rig.krc.state(), FriState::Off);
    }
    assert!(rig.krc.fri_open(100 * MS, rig.now).is_ok());
    assert!(rig.krc.set_control(FriControl::Other).is_err());
    assert_eq!(rig.krc.control(), FriControl::Position);
}

#[test]
fn krl_data_flows_both_ways() {
    let mut rig = Rig::new();
    rig.open(MS);
    {
        let krl = rig.krc.krl_to_remote();
        krl.real[0] = 1.5;
        krl.int[15] = 20;
        krl.set_bool(3, true);
    }
    let m = rig.step().unwrap();
    assert_eq!(m.krl.real[0], 1.5);
    assert_eq!(m.krl.int[15], 20);
    assert!(m.krl.bool(3) && !m.krl.bool(2));

    rig.krl.int[15] = 10;
    rig.krl.int[14] = 30;
    rig.krl.real[7] = -2.25;
    rig.krl.set_bool(15, true);
    rig.mirror();
    rig.step();
    let from = rig.krc.krl_from_remote();
    assert_eq!(from.int[15], 10);
    assert_eq!(from.int[14], 30);
    assert_eq!(from.real[7], -2.25);
    assert!(from.bool(15));
    // A KRL handshake scripted by the test: the KRL side acknowledges.
    rig.krc.krl_to_remote().int[15] = from.int[15] + 10;
    assert_eq!(rig.step().unwrap().krl.int[15], 20);
}

// ---- bad input ----

#[test]
fn foreign_datagrams_are_counted_and_ignored() {
    let mut rig = Rig::new();
    rig.open(MS);
    let stranger = remote_socket();
    for _ in 0..200 {
        let msr = rig.step().unwrap();
        // A stranger answers first, with a command that would not mirror and other KRL data.
        let mut cmd = CmdData {
            head: Header::cmd(1, msr.head.send_seq),
            ..CmdData::default()
        };
        cmd.krl.int[0] = 99;
        cmd.cmd.flags = CmdFlags::POSITION;
        let mut buf = [0u8; CMD_SIZE];
        cmd.encode(&mut buf);
        stranger.send_to(&buf, rig.krc.local_addr()).unwrap();
        rig.mirror();
    }
    rig.step();
    assert_eq!(rig.krc.stats().drops.foreign, 200);
    assert_eq!(rig.krc.stats().cmd_received, 200);
    assert_eq!(rig.krc.stats().cmd_stale, 0);
    assert_eq!(rig.krc.krl_from_remote().int[0], 0);
    assert_eq!(rig.krc.quality(), FriQuality::Perfect);
    assert!(
        rig.krc.fri_start(rig.now).is_ok(),
        "the stranger's jntPos was not taken"
    );
    // Measurements never went to the stranger.
    stranger.set_nonblocking(true).unwrap();
    let mut buf = [0u8; 2048];
    assert_eq!(
        stranger.recv_from(&mut buf).unwrap_err().kind(),
        ErrorKind::WouldBlock
    );

    // friSetup to the stranger: measurements go there, the old remote is now foreign.
    rig.krc.set_remote(stranger.local_addr().unwrap());
    let before = rig.krc.stats().drops.foreign;
    rig.mirror();
    rig.now += MS;
    rig.krc.pump(rig.now).unwrap();
    assert_eq!(rig.krc.stats().drops.foreign, before + 1);
    stranger.set_nonblocking(false).unwrap();
    stranger.set_read_timeout(Some(FAILSAFE)).unwrap();
    let (len, _) = stranger.recv_from(&mut buf).unwrap();
    assert_eq!(len, MSR_SIZE);
}

fn valid_command_bytes(send: u16, refl: u16) -> [u8; CMD_SIZE] {
    let mut cmd = CmdData {
        head: Header::cmd(send, refl),
        ..CmdData::default()
    };
    cmd.cmd.flags = CmdFlags::POSITION;
    let mut buf = [0u8; CMD_SIZE];
    cmd.encode(&mut buf);
    buf
}

#[test]
fn malformed_datagrams_are_counted_and_dropped() {
    let mut rig = Rig::new();
    rig.open(MS);
    rig.mirrored(110);
    let good = valid_command_bytes(1, rig.last.unwrap().head.send_seq);
    let mut wrong_id = good;
    wrong_id[6..8].copy_from_slice(&0x2006u16.to_le_bytes());
    let mut wrong_size_field = good;
    wrong_size_field[4..6].copy_from_slice(&375u16.to_le_bytes());
    let long = [0u8; 3000];
    let bad: [&[u8]; 7] = [
        &[],
        &[1],
        &good[..CMD_SIZE - 1],
        &wrong_id,
        &wrong_size_field,
        &long,
        &[0u8; MSR_SIZE],
    ];
    for _ in 0..20 {
        for datagram in bad {
            rig.remote.send_to(datagram, rig.krc.local_addr()).unwrap();
        }
        rig.mirrored(1);
    }
    rig.mirrored(1);
    assert_eq!(rig.krc.stats().drops.malformed(), 20 * bad.len() as u64);
    assert_eq!(rig.krc.quality(), FriQuality::Perfect);
    assert_eq!(rig.krc.stats().cmd_stale, 0);
    assert!(rig.krc.fri_start(rig.now).is_ok());
}

#[test]
fn a_flood_is_read_over_several_pumps() {
    let mut rig = Rig::new();
    rig.open(MS);
    rig.step();
    for _ in 0..200 {
        rig.remote.send_to(&[0u8; 8], rig.krc.local_addr()).unwrap();
    }
    rig.now += MS;
    rig.krc.pump(rig.now).unwrap();
    assert_eq!(rig.krc.stats().drops.malformed(), 128);
    assert_eq!(rig.krc.next_deadline(), rig.now, "come back at once");
    rig.krc.pump(rig.now).unwrap();
    rig.krc.pump(rig.now).unwrap();
    assert_eq!(rig.krc.stats().drops.malformed(), 200);
    assert!(rig.krc.next_deadline() > rig.now);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn random_datagrams_never_panic(
        datagrams in prop::collection::vec(prop::collection::vec(any::<u8>(), 0..600), 1..8),
        flips in prop::collection::vec((0..CMD_SIZE, any::<u8>()), 0..6),
        cut in 0..=CMD_SIZE,
    ) {
        let mut rig = Rig::new();
        rig.commanding();
        let mut mutated = valid_command_bytes(rig.seq.wrapping_add(1), rig.last.unwrap().head.send_seq);
        for (i, b) in flips {
            mutated[i] ^= b;
        }
        let before = rig.krc.stats();
        let mut sent = 0u64;
        for d in &datagrams {
            rig.remote.send_to(d, rig.krc.local_addr()).unwrap();
            sent += 1;
        }
        rig.remote.send_to(&mutated[..cut], rig.krc.local_addr()).unwrap();
        sent += 1;
        rig.mirrored(3);
        let s = rig.krc.stats();
        prop_assert_eq!(
            s.drops.malformed() + s.cmd_received - before.drops.malformed() - before.cmd_received,
            // The answer left from commanding(), and two of the three answers here.
            sent + 3
        );
        prop_assert!(matches!(rig.krc.state(), FriState::Command | FriState::Monitor));
    }
}

// ---- configuration ----

#[test]
fn the_configuration_names_the_bad_key() {
    let remote: SocketAddr = "127.0.0.1:49938".parse().unwrap();
    type Tweak = fn(&mut KrcEmulatorConfig);
    let cases: [(&str, Tweak); 7] = [
        ("cycle", |c| c.cycle = 0.2),
        ("cycle", |c| c.cycle = 0.0005),
        ("arm.velocity_scale", |c| c.arm.velocity_scale = 2.0),
        ("quality.window", |c| c.quality.window = 0.0),
        ("quality.bad_max_miss_rate", |c| {
            c.quality.bad_max_miss_rate = 0.01
        }),
        ("quality.ok_max_latency", |c| c.quality.ok_max_latency = 0.5),
        ("remote", |c| c.remote = "127.0.0.1:0".parse().unwrap()),
    ];
    for (key, tweak) in cases {
        let mut config = KrcEmulatorConfig::default().ephemeral();
        config.remote = remote;
        tweak(&mut config);
        let err = config.validate().unwrap_err();
        assert_eq!(err.key, key, "{err}");
        assert!(matches!(
            KrcEmulator::bind(&config, MonoTime::ZERO),
            Err(KrcError::Config(_))
        ));
    }
    assert!(KrcEmulatorConfig::default().validate().is_ok());
}

#[test]
fn the_configuration_reads_from_toml() {
    let config: KrcEmulatorConfig = toml::from_str(
        r#"
        port = 0
        remote = "127.0.0.1:40000"
        cycle = 0.002
        seed = 5
        [arm]
        velocity_scale = 0.5
        [quality]
        window = 0.5
        ok_max_miss_rate = 0.04
        "#,
    )
    .unwrap();
    config.validate().unwrap();
    assert_eq!(config.cycle_duration(), 2 * MS);
    assert_eq!(config.quality.window, 0.5);
    assert_eq!(config.quality.bad_max_miss_rate, 0.10);
    assert_eq!(config.arm.velocity_scale, 0.5);
    let defaults = KrcEmulatorConfig::default();
    assert_eq!(defaults.port, 49939);
    assert_eq!(defaults.remote.port(), 49938);
    assert!(toml::from_str::<KrcEmulatorConfig>("cycel = 0.002").is_err());
}

#[test]
fn the_quality_window_is_configurable() {
    let mut rig = Rig::with(|c| c.quality.window = 0.02);
    rig.open(MS);
    rig.mirrored(15);
    assert_ne!(rig.krc.quality(), FriQuality::Perfect);
    rig.mirrored(7);
    assert_eq!(rig.krc.quality(), FriQuality::Perfect);
}

// ---- the event log ----

#[test]
fn the_event_log_is_bounded_and_keeps_the_last_error() {
    let mut rig = Rig::new();
    rig.open(MS);
    assert!(rig.krc.fri_open(MS, rig.now).is_err());
    for i in 0..400 {
        rig.krc.set_power(i % 2 == 1);
    }
    assert_eq!(
        rig.krc.events().len(),
        tandem_krc_emulator::EVENT_LOG_CAPACITY
    );
    assert!(matches!(
        rig.krc.events().last().unwrap().kind,
        KrcEventKind::Power { on: true }
    ));
    let error = rig.krc.last_error().unwrap();
    assert!(matches!(
        error.message(),
        Some(KrcMessage::WrongState {
            state: FriState::Monitor
        })
    ));
    assert!(
        error.to_string().contains("not possible in this FRI state"),
        "{error}"
    );
    assert_eq!(error.at, MonoTime::from_secs_f64(T0));
    assert!(rig.error_texts().is_empty(), "the error left the log");
}

// ---- resources and real time ----

#[test]
fn commanding_does_not_allocate() {
    let mut rig = Rig::new();
    rig.commanding();
    rig.krc.faults().extra_latency = Duration::ZERO;
    let start = rig.krc.setpoint();
    let addr = rig.krc.local_addr();
    let mut buf = [0u8; 2048];
    let mut out = [0u8; CMD_SIZE];
    let mut seq = rig.seq;
    let ((), allocations) = counted(|| {
        for k in 0..2000 {
            rig.now += MS;
            rig.krc.pump(rig.now).unwrap();
            let (len, _) = rig.remote.recv_from(&mut buf).unwrap();
            let msr = MsrData::decode(&buf[..len]).unwrap();
            seq = seq.wrapping_add(1);
            let mut cmd = CmdData {
                head: Header::cmd(seq, msr.head.send_seq),
                ..CmdData::default()
            };
            cmd.cmd.flags = CmdFlags::POSITION;
            let mut q = start;
            q[0] += 0.2 * (k as f64 * 1e-3).sin();
            cmd.cmd.jnt_pos = f32s(q);
            cmd.encode(&mut out);
            rig.remote.send_to(&out, addr).unwrap();
            // Foreign-free bad input on the way does not allocate either.
            if k % 100 == 0 {
                rig.remote.send_to(&out[..10], addr).unwrap();
            }
        }
    });
    assert_eq!(rig.krc.state(), FriState::Command);
    assert_eq!(allocations, 0, "allocations in 2000 cycles");
    let (_, check) = counted(|| Box::new(1u8));
    assert_eq!(check, 1, "the counter counts");
}

#[test]
fn waiting_for_a_datagram_leaves_it_for_the_pump() {
    let mut rig = Rig::new();
    rig.open(MS);
    rig.step();
    rig.mirror();
    // Returns at once for the waiting answer (the failsafe would fail the test by time only).
    let clock = MonotonicClock::new();
    rig.krc
        .wait_for_datagram(&clock, tandem_hal::Clock::now(&clock) + FAILSAFE)
        .unwrap();
    rig.step();
    assert_eq!(rig.krc.stats().cmd_received, 1);
}

#[test]
fn run_with_a_krl_program_serves_a_remote_in_real_time_until_stopped() {
    let remote = remote_socket();
    let mut config = KrcEmulatorConfig::default().ephemeral();
    config.remote = remote.local_addr().unwrap();
    let clock = Arc::new(MonotonicClock::new());
    let mut krc = KrcEmulator::bind(&config, tandem_hal::Clock::now(&*clock)).unwrap();
    krc.fri_open(2 * MS, tandem_hal::Clock::now(&*clock))
        .unwrap();
    let addr = krc.local_addr();
    let stop = Arc::new(AtomicBool::new(false));
    let thread = {
        let stop = Arc::clone(&stop);
        let clock = Arc::clone(&clock);
        std::thread::spawn(move || {
            // The KRL program: friStart once the quality allows (real time on a shared
            // machine may miss an answer, so OK is enough here).
            krc.run_with(&*clock, &stop, |krc, now| {
                if krc.state() == FriState::Monitor && krc.quality().at_least(FriQuality::Ok) {
                    let _ = krc.fri_start(now);
                }
            })
            .unwrap();
            krc
        })
    };
    let mut buf = [0u8; 2048];
    let mut out = [0u8; CMD_SIZE];
    let mut previous: Option<u16> = None;
    let mut commanded = false;
    for i in 0..5000u16 {
        let (len, _) = remote
            .recv_from(&mut buf)
            .expect("a measurement in real time");
        let msr = MsrData::decode(&buf[..len]).unwrap();
        if let Some(p) = previous {
            assert_eq!(msr.head.send_seq, p.wrapping_add(1));
        }
        previous = Some(msr.head.send_seq);
        if msr.intf.state == FriState::Command {
            commanded = true;
            break;
        }
        let mut cmd = CmdData {
            head: Header::cmd(i, msr.head.send_seq),
            ..CmdData::default()
        };
        cmd.cmd.flags = CmdFlags::POSITION;
        cmd.cmd.jnt_pos = msr.commanded_joint_positions();
        cmd.encode(&mut out);
        remote.send_to(&out, addr).unwrap();
    }
    stop.store(true, Ordering::Release);
    let krc = thread.join().unwrap();
    assert!(commanded, "the KRL program entered command mode");
    let stats = krc.stats();
    assert!(stats.msr_sent >= 100);
    assert!(stats.cmd_received >= 99, "{stats:?}");
    assert_eq!(
        stats.drops.malformed() + stats.drops.foreign,
        0,
        "{stats:?}"
    );
}

// ---- the measurement grid ----

#[test]
fn late_pumps_keep_the_measurement_grid() {
    let mut rig = Rig::new();
    let opened = rig.now;
    rig.open(MS);
    // Every pump late in its cycle by a different amount, up to 0.9 ms: one measurement per
    // cycle, each stamped when it went, the next always due on the grid of friOpen.
    let mut stamps = Vec::new();
    for k in 1..=1000u64 {
        let late = Duration::from_micros((k * 7919) % 900);
        rig.now = opened + Duration::from_millis(k) + late;
        rig.krc.pump(rig.now).unwrap();
        let m = rig.recv();
        stamps.push(m.intf.timestamp);
        assert_eq!(
            rig.krc.next_deadline(),
            opened + Duration::from_millis(k + 1),
            "cycle {k}"
        );
    }
    assert_eq!(rig.krc.stats().msr_sent, 1000);
    // A stall of 7.5 ms skips the seven whole cycles it spans and resumes on the grid.
    rig.now = opened + Duration::from_micros(1_007_500);
    rig.krc.pump(rig.now).unwrap();
    rig.recv();
    assert_eq!(
        rig.krc.next_deadline(),
        opened + Duration::from_millis(1008)
    );
    rig.now = opened + Duration::from_millis(1008);
    rig.krc.pump(rig.now).unwrap();
    rig.recv();
    assert_eq!(rig.krc.stats().msr_sent, 1002);
    // The stamps: seconds since bind (the rig binds at friOpen's time), each in its cycle.
    for (k, t) in stamps.iter().enumerate() {
        let cycle_start = (k + 1) as f32 * 1e-3;
        assert!(
            (cycle_start - 1e-6..cycle_start + 0.9e-3 + 1e-6).contains(t),
            "measurement {k} stamped {t}"
        );
    }
}

// ---- quality over a span of time ----

/// friOpen at 1 ms with the default window (1 s), mirrored answers until PERFECT, friStart.
fn commanding_with_the_default_window() -> Rig {
    let mut rig = Rig::with(|c| c.quality = Default::default());
    rig.open(MS);
    rig.mirrored(999);
    assert_ne!(rig.krc.quality(), FriQuality::Perfect, "still warming up");
    rig.mirrored(10);
    assert_eq!(rig.krc.quality(), FriQuality::Perfect);
    assert_eq!(rig.krc.fri_start(rig.now).unwrap(), FriState::Command);
    rig.mirrored(2);
    rig
}

#[test]
fn ten_minutes_of_answers_on_time_keep_the_quality_through_rare_stalls() {
    let mut rig = commanding_with_the_default_window();
    let cycles = 600_000u64;
    let mut worst = FriQuality::Perfect;
    let mut worst_after_krc_stall = FriQuality::Perfect;
    let mut krc_stall_at: Option<MonoTime> = None;
    let mut queued: Vec<MsrData> = Vec::new();
    let mut krc_stalls = 0;
    let mut remote_stalls = 0;
    let mut remote_asleep_until = MonoTime::ZERO;
    for k in 1..=cycles {
        // The emulator's own thread wakes 8 ms late every 30 s.
        rig.dt = if k.is_multiple_of(30_000) {
            krc_stalls += 1;
            krc_stall_at = Some(rig.now);
            9 * MS
        } else {
            MS
        };
        // The remote's thread sleeps 6 ms every 30 s, 15 s apart from the emulator's stalls;
        // then answers what piled up, late.
        if k % 30_000 == 15_000 {
            remote_stalls += 1;
            remote_asleep_until = rig.now + 6 * MS;
        }
        if let Some(msr) = rig.step() {
            queued.push(msr);
        }
        if rig.now >= remote_asleep_until {
            for msr in queued.drain(..) {
                let q = msr.commanded_joint_positions();
                rig.answer_to(&msr, q);
            }
        }
        let q = rig.krc.quality();
        if !q.at_least(worst) {
            worst = q;
        }
        if krc_stall_at.is_some_and(|t| rig.now <= t + 2 * Duration::from_secs(1))
            && !q.at_least(worst_after_krc_stall)
        {
            worst_after_krc_stall = q;
        }
    }
    assert_eq!((krc_stalls, remote_stalls), (20, 20));
    assert_eq!(rig.krc.state(), FriState::Command);
    assert_eq!(rig.fallbacks(), 0);
    assert!(worst.at_least(FriQuality::Ok), "fell to {worst:?}");
    assert_eq!(
        worst_after_krc_stall,
        FriQuality::Perfect,
        "the emulator's own late wakes cost the remote nothing"
    );
    let stats = rig.krc.stats();
    // The remote's stalls are real misses: counted, and their answers refused as late.
    assert!(
        stats.cmd_missed >= 20 && stats.cmd_missed <= 20 * 7,
        "{stats:?}"
    );
    assert_eq!(stats.drops.late, stats.cmd_late, "{stats:?}");
    assert!(stats.msr_sent > 599_000, "{stats:?}");
}

#[test]
fn a_remote_missing_one_answer_in_ten_falls_back_and_stays_back() {
    let mut rig = commanding_with_the_default_window();
    let mut k = 0u64;
    let mut fallen_after = None;
    for _ in 0..3000 {
        k += 1;
        if rig.step().is_some() && !k.is_multiple_of(10) {
            rig.mirror();
        }
        if fallen_after.is_none() && rig.krc.state() == FriState::Monitor {
            fallen_after = Some(k);
            assert_fell_back(&rig, "FRI quality below OK: back to monitor mode");
        }
        // The KRL program tries again; the quality keeps refusing it.
        if fallen_after.is_some() && k.is_multiple_of(100) {
            assert!(rig.krc.fri_start(rig.now).is_err());
        }
    }
    let k = fallen_after.expect("fell back to monitor mode");
    assert!(k < 1000, "fell back after {k} cycles");
    assert_eq!(rig.fallbacks(), 1);
    assert_eq!(rig.krc.state(), FriState::Monitor);
    let s = rig.krc.statistics();
    assert!((s.miss_rate - 0.1).abs() < 0.01, "{s:?}");
    assert!(!rig.krc.quality().at_least(FriQuality::Ok));
}

#[test]
fn three_late_answers_in_a_second_lower_the_quality_without_a_fallback() {
    let mut rig = commanding_with_the_default_window();
    for _ in 0..3 {
        let msr = rig.step().unwrap();
        rig.step();
        rig.mirror();
        rig.answer_to(&msr, msr.commanded_joint_positions());
        rig.mirrored(50);
    }
    assert_eq!(rig.krc.quality(), FriQuality::Ok);
    assert_eq!(rig.krc.stats().cmd_late, 3);
    assert_eq!(rig.krc.state(), FriState::Command);
    rig.mirrored(1100);
    assert_eq!(rig.krc.quality(), FriQuality::Perfect);
}

// ---- drops by cause ----

#[test]
fn every_refused_datagram_is_counted_by_cause_and_logged_once() {
    let mut rig = Rig::new();
    let krc = rig.krc.local_addr();
    let stranger = remote_socket();
    let good = valid_command_bytes(1, 0);
    // OFF: the interface is closed.
    for _ in 0..2 {
        rig.remote.send_to(&good, krc).unwrap();
    }
    rig.step();
    rig.commanding();
    let seq = rig.last.unwrap().head.send_seq;
    let mut wrong_id = valid_command_bytes(rig.seq.wrapping_add(1), seq);
    wrong_id[6..8].copy_from_slice(&0x2006u16.to_le_bytes());
    let mut wrong_packet_size = valid_command_bytes(rig.seq.wrapping_add(1), seq);
    wrong_packet_size[4..6].copy_from_slice(&375u16.to_le_bytes());
    for _ in 0..2 {
        rig.remote.send_to(&good[..CMD_SIZE - 1], krc).unwrap();
        rig.remote.send_to(&wrong_id, krc).unwrap();
        rig.remote.send_to(&wrong_packet_size, krc).unwrap();
        stranger.send_to(&good, krc).unwrap();
        rig.mirrored(1);
    }
    // Late in command mode: an answer to a measurement after the next one went.
    for _ in 0..2 {
        let old = rig.step().unwrap();
        rig.step();
        rig.mirror();
        rig.answer_to(&old, old.commanded_joint_positions());
        rig.mirrored(2);
    }
    let d = rig.krc.stats().drops;
    assert_eq!(
        (
            d.wrong_size,
            d.wrong_id,
            d.wrong_packet_size,
            d.late,
            d.foreign,
            d.while_off
        ),
        (2, 2, 2, 2, 2, 2),
        "{d:?}"
    );
    assert_eq!(d.total(), 12);
    assert_eq!(rig.krc.state(), FriState::Command, "no fallback for a drop");
    let logged: Vec<String> = rig
        .krc
        .events()
        .iter()
        .filter(|e| matches!(e.kind, KrcEventKind::Dropped { .. }))
        .map(ToString::to_string)
        .collect();
    assert_eq!(logged.len(), 6, "{logged:#?}");
    let expect = [
        "FRI: datagram while interface closed",
        "FRI: wrong datagram size (375 bytes, expected 376)",
        "FRI: wrong datagram id (0x2006, expected 0x1005)",
        "FRI: wrong packet size in header (packetSize 375, datagram of 376 bytes)",
        &format!(
            "FRI: datagram from unknown sender ({}, expected {})",
            stranger.local_addr().unwrap(),
            rig.remote.local_addr().unwrap()
        ),
        "FRI: command too late (answer to measurement",
    ];
    for (line, text) in logged.iter().zip(expect.iter()) {
        assert!(line.contains(text), "{line} lacks {text}");
        assert!(line.contains("dropped"), "{line}");
    }
    assert!(logged[5].contains("cycle 1.000 ms"), "{}", logged[5]);
    // The drops are not the KRC's errors: the last error is untouched.
    assert!(rig.krc.last_error().is_none());
}
