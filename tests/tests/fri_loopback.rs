//! The FRI remote against the KRC emulator over loopback UDP, both on one manual
//! clock at a 1 ms cycle: the KRC sends a measurement, the remote answers it, the KRC reads
//! the answer at its next cycle, as on the wire, with no wall clock anywhere.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]
#![allow(clippy::needless_range_loop)] // Joint-indexed loops read best here.

use core::net::{IpAddr, Ipv4Addr, SocketAddr};
use core::time::Duration;
use std::cell::RefCell;
use std::net::UdpSocket;
use std::rc::Rc;

use tandem_fri::codec::{FriQuality, FriState, Header, MSR_SIZE, MsrData};
use tandem_fri::{FriError, FriRemote, FriRemoteConfig};
use tandem_hal::contract::{self, ArmOptions};
use tandem_hal::{
    ArmState, Clock, ErrorKind, ErrorType, JointArm, JointLimits, LinkMode, LinkQuality,
    ManualClock,
};
use tandem_krc_emulator::{KrcEmulator, KrcEmulatorConfig};

const LOCALHOST: IpAddr = IpAddr::V4(Ipv4Addr::LOCALHOST);
const CYCLE: Duration = Duration::from_millis(1);

struct Loopback {
    clock: ManualClock,
    krc: KrcEmulator,
    remote: FriRemote<ManualClock>,
}

impl Loopback {
    fn new() -> Self {
        let clock = ManualClock::new();
        let mut config = KrcEmulatorConfig::default();
        config.bind = LOCALHOST;
        config.port = 0;
        config.cycle = CYCLE.as_secs_f64();
        let mut krc = KrcEmulator::bind(&config, clock.now()).unwrap();
        let mut remote_config = FriRemoteConfig::for_krc(LOCALHOST);
        remote_config.bind = LOCALHOST;
        remote_config.port = 0;
        remote_config.krc_port = krc.local_addr().port();
        let remote = FriRemote::connect(&remote_config, clock.clone()).unwrap();
        krc.set_remote(remote.local_addr().unwrap());
        Loopback { clock, krc, remote }
    }

    fn cycle(&mut self) {
        self.clock.advance(CYCLE);
        self.krc.pump(self.clock.now()).unwrap();
        self.remote.pump();
    }

    fn run(&mut self, cycles: u32) {
        for _ in 0..cycles {
            self.cycle();
        }
    }

    fn run_until(&mut self, cycles: u32, mut done: impl FnMut(&mut Self) -> bool) -> bool {
        for _ in 0..cycles {
            if done(self) {
                return true;
            }
            self.cycle();
        }
        done(self)
    }

    fn monitoring() -> Self {
        let mut l = Self::new();
        l.krc.fri_open(CYCLE, l.clock.now()).unwrap();
        assert!(l.run_until(1500, |l| l.krc.quality() == FriQuality::Perfect));
        assert_eq!(l.krc.state(), FriState::Monitor);
        l
    }

    fn commanding() -> Self {
        let mut l = Self::monitoring();
        let now = l.clock.now();
        assert_eq!(l.krc.fri_start(now).unwrap(), FriState::Command);
        l.run(5);
        let link = l.remote.state().unwrap().link;
        assert_eq!(link.mode, LinkMode::Command);
        assert!(link.powered);
        l
    }
}

#[test]
fn off_sends_nothing_and_the_remote_says_so() {
    let mut l = Loopback::new();
    l.run(50);
    let err = l.remote.state().unwrap_err();
    assert_eq!(tandem_hal::Error::kind(&err), ErrorKind::Disconnected);
    assert!(err.to_string().contains("friOpen"), "{err}");
    assert_eq!(l.remote.stats().measurements, 0);
}

#[test]
fn monitor_mode_is_mirrored_and_refuses_commands() {
    let mut l = Loopback::monitoring();
    let state = l.remote.state().unwrap();
    assert_eq!(state.link.mode, LinkMode::Monitor);
    assert_eq!(state.link.quality, LinkQuality::Perfect);
    let err = l.remote.command_positions(state.measured).unwrap_err();
    assert_eq!(tandem_hal::Error::kind(&err), ErrorKind::Rejected);
    // friStart is accepted only because the remote mirrors the KRC's setpoint.
    let now = l.clock.now();
    assert_eq!(l.krc.fri_start(now).unwrap(), FriState::Command);
    assert!(l.krc.last_error().is_none(), "{:?}", l.krc.last_error());
}

#[test]
fn a_joint_trajectory_is_followed_for_five_thousand_cycles() {
    let mut l = Loopback::commanding();
    let start = l.remote.state().unwrap().measured;
    let limits = l.remote.limits();
    let mut worst = 0.0f64;
    let mut previous = l.krc.arm().true_positions();
    for k in 0..6000u32 {
        let t = f64::from(k) * 1e-3;
        let mut target = start;
        for (j, q) in target.iter_mut().enumerate() {
            // 0.2 rad at 0.5 Hz: 0.63 rad/s, inside every joint's limit.
            *q +=
                0.2 * (core::f64::consts::TAU * 0.5 * t + j as f64).sin() - 0.2 * (j as f64).sin();
        }
        l.remote.command_positions(target).unwrap();
        l.cycle();
        let truth = l.krc.arm().true_positions();
        for j in 0..7 {
            let speed = (truth[j] - previous[j]).abs() / 1e-3;
            assert!(
                speed <= limits.max_velocity[j] * 1.001,
                "joint {j} at {speed} rad/s"
            );
        }
        previous = truth;
        if k > 500 {
            for j in 0..7 {
                worst = worst.max((truth[j] - target[j]).abs());
            }
        }
    }
    assert!(worst < 0.03, "tracking error {worst} rad");
    assert_eq!(l.krc.state(), FriState::Command);
    assert_eq!(l.krc.quality(), FriQuality::Perfect);
    let stats = l.krc.stats();
    assert_eq!(stats.cmd_missed, 0, "{stats:?}");
    assert_eq!(stats.fallbacks_to_monitor, 0);
    let remote = l.remote.stats();
    assert!(remote.measurements > 6000, "{remote:?}");
    assert_eq!((remote.lost, remote.malformed, remote.foreign), (0, 0, 0));
    assert!(l.krc.last_error().is_none(), "{:?}", l.krc.last_error());
}

#[test]
fn a_far_target_is_approached_within_the_speed_limits() {
    let mut l = Loopback::commanding();
    let mut target = l.remote.state().unwrap().measured;
    target[0] += 1.0;
    target[4] -= 1.0;
    let mut previous = l.krc.arm().true_positions();
    let limits = l.remote.limits();
    for _ in 0..1500 {
        l.remote.command_positions(target).unwrap();
        l.cycle();
        let truth = l.krc.arm().true_positions();
        for j in 0..7 {
            assert!((truth[j] - previous[j]).abs() <= limits.max_velocity[j] * 1e-3 * 1.001);
        }
        previous = truth;
    }
    let truth = l.krc.arm().true_positions();
    assert!((truth[0] - target[0]).abs() < 0.01, "{truth:?}");
    assert!(l.krc.last_error().is_none(), "{:?}", l.krc.last_error());
}

#[test]
fn delayed_answers_lower_the_quality_and_the_krc_falls_back_to_monitor() {
    let mut l = Loopback::commanding();
    l.krc.faults().extra_latency = 3 * CYCLE;
    assert!(
        l.run_until(1000, |l| l.krc.state() == FriState::Monitor),
        "quality {:?}",
        l.krc.quality()
    );
    assert!(!l.krc.quality().at_least(FriQuality::Ok));
    assert_eq!(l.krc.stats().fallbacks_to_monitor, 1);
    l.run(3);
    let state = l.remote.state().unwrap();
    assert_eq!(state.link.mode, LinkMode::Monitor);
    assert!(state.link.quality < LinkQuality::Ok);
    let err = l.remote.command_positions(state.measured).unwrap_err();
    assert_eq!(tandem_hal::Error::kind(&err), ErrorKind::Rejected);
    // friStart is refused until the link is good again.
    let now = l.clock.now();
    assert!(l.krc.fri_start(now).is_err());
    l.krc.faults().extra_latency = Duration::ZERO;
    assert!(l.run_until(2000, |l| l.krc.quality() == FriQuality::Perfect));
    let now = l.clock.now();
    assert_eq!(l.krc.fri_start(now).unwrap(), FriState::Command);
}

#[test]
fn dropped_answers_lower_the_quality_and_the_remote_reports_it() {
    let mut l = Loopback::commanding();
    l.krc.faults().drop_probability = 0.3;
    assert!(l.run_until(1000, |l| l.krc.state() == FriState::Monitor));
    l.run(3);
    let stats = l.remote.session().statistics().unwrap();
    assert!(stats.miss_counter > 0, "{stats:?}");
    assert!(
        stats.answer_rate < 1.0 && stats.miss_rate > 0.0,
        "{stats:?}"
    );
    assert_eq!(l.remote.state().unwrap().link.mode, LinkMode::Monitor);
}

#[test]
fn a_datagram_from_a_foreign_address_is_ignored_and_counted() {
    let mut l = Loopback::monitoring();
    let intruder = UdpSocket::bind((LOCALHOST, 0)).unwrap();
    let mut fake = MsrData {
        head: Header::msr(9, 0),
        ..MsrData::default()
    };
    fake.intf.state = FriState::Command;
    fake.robot.power = 0x7f;
    let mut bytes = [0u8; MSR_SIZE];
    fake.encode(&mut bytes);
    let target: SocketAddr = l.remote.local_addr().unwrap();
    intruder.send_to(&bytes, target).unwrap();
    l.run(3);
    assert_eq!(l.remote.stats().foreign, 1);
    assert_eq!(l.remote.state().unwrap().link.mode, LinkMode::Monitor);
    // The intruder got no answer.
    intruder.set_nonblocking(true).unwrap();
    let mut buf = [0u8; 512];
    assert!(intruder.recv_from(&mut buf).is_err());
}

#[test]
fn krl_data_travels_both_ways_through_the_krc() {
    let mut l = Loopback::monitoring();
    l.krc.krl_to_remote().int[1] = 7;
    l.remote.krl_out().int[15] = 10;
    l.run(5);
    assert_eq!(l.remote.session().krl_in().unwrap().int[1], 7);
    assert_eq!(l.krc.krl_from_remote().int[15], 10);
}

#[test]
fn fri_stop_and_close_are_seen_by_the_remote() {
    let mut l = Loopback::commanding();
    l.krc.fri_stop().unwrap();
    l.run(3);
    assert_eq!(l.remote.state().unwrap().link.mode, LinkMode::Monitor);
    l.krc.fri_close().unwrap();
    l.run(150);
    let err = l.remote.state().unwrap_err();
    assert_eq!(tandem_hal::Error::kind(&err), ErrorKind::Timeout);
}

/// The remote shared between the contract (which commands it) and the harness (which pumps
/// it, as its I/O thread would).
struct SharedRemote(Rc<RefCell<FriRemote<ManualClock>>>);

impl ErrorType for SharedRemote {
    type Error = FriError;
}

impl JointArm<7> for SharedRemote {
    fn state(&mut self) -> Result<ArmState<7>, FriError> {
        self.0.borrow_mut().state()
    }
    fn command_positions(&mut self, positions: [f64; 7]) -> Result<(), FriError> {
        self.0.borrow_mut().command_positions(positions)
    }
    fn limits(&self) -> JointLimits<7> {
        self.0.borrow().limits()
    }
}

#[test]
fn the_remote_passes_the_joint_arm_contract_against_the_krc() {
    let Loopback {
        clock,
        mut krc,
        remote,
    } = Loopback::commanding();
    let shared = Rc::new(RefCell::new(remote));
    let mut arm = SharedRemote(Rc::clone(&shared));
    let mut harness = |d: Duration| {
        let cycles = (d.as_micros() / CYCLE.as_micros()).max(1);
        for _ in 0..cycles {
            clock.advance(CYCLE);
            krc.pump(clock.now()).unwrap();
            shared.borrow_mut().pump();
        }
    };
    let report = contract::joint_arm(&mut arm, &mut harness, &ArmOptions::default())
        .unwrap_or_else(|failure| panic!("{failure}"));
    assert!(report.checks >= 5, "{report:?}");
}
