//! The remote session without sockets: measurement datagrams in (made with the codec), answers
//! out (read back with the codec), on hand-set times.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]
#![allow(clippy::needless_range_loop)] // Joint-indexed loops read best here.

use core::time::Duration;

use tandem_fri::codec::{
    CMD_SIZE, CmdData, CmdFlags, FriControl, FriQuality, FriState, Header, MSR_SIZE, MsrData,
};
use tandem_fri::{FriRemoteConfig, Session};
use tandem_hal::{ErrorKind, LWR4_LIMITS, LinkMode, LinkQuality, MonoTime};

fn t(ms: u64) -> MonoTime {
    MonoTime::default() + Duration::from_millis(ms)
}

/// A scripted KRC: measurements with increasing sequence numbers.
struct Krc {
    msr: MsrData,
    session: Session,
    now_ms: u64,
    answer: [u8; CMD_SIZE],
}

impl Krc {
    fn new(state: FriState, quality: FriQuality) -> Self {
        let mut msr = MsrData::default();
        msr.head = Header::msr(0, 0);
        msr.intf.state = state;
        msr.intf.quality = quality;
        msr.intf.desired_msr_sample_time = 0.001;
        msr.intf.desired_cmd_sample_time = 0.001;
        msr.robot.power = 0x7f;
        msr.robot.control = FriControl::Position;
        msr.data.cmd_jnt_pos = [0.1, 0.2, 0.3, -0.4, 0.5, 0.6, 0.7];
        msr.data.cmd_jnt_pos_fri_offset = [0.01; 7];
        msr.data.msr_jnt_pos = [0.11, 0.21, 0.31, -0.39, 0.51, 0.61, 0.71];
        Krc {
            msr,
            session: Session::new(&FriRemoteConfig::default(), t(0)).unwrap(),
            now_ms: 0,
            answer: [0; CMD_SIZE],
        }
    }

    /// Sends the next measurement; returns the answer, if any.
    fn cycle(&mut self) -> Option<CmdData> {
        self.msr.head.send_seq = self.msr.head.send_seq.wrapping_add(1);
        self.resend()
    }

    fn resend(&mut self) -> Option<CmdData> {
        self.now_ms += 1;
        let mut bytes = [0; MSR_SIZE];
        self.msr.encode(&mut bytes);
        let now = t(self.now_ms);
        let answered = self
            .session
            .handle_measurement(&bytes, now, &mut self.answer)
            .unwrap();
        answered.then(|| CmdData::decode(&self.answer).unwrap())
    }

    /// Makes the KRC follow the answer, as its interpolator does in command mode.
    fn follow(&mut self, answer: &CmdData) {
        for i in 0..7 {
            self.msr.data.cmd_jnt_pos_fri_offset[i] =
                answer.cmd.jnt_pos[i] - self.msr.data.cmd_jnt_pos[i];
            self.msr.data.msr_jnt_pos[i] = answer.cmd.jnt_pos[i];
        }
    }
}

#[test]
fn every_measurement_is_answered_once_with_its_sequence_reflected() {
    let mut krc = Krc::new(FriState::Monitor, FriQuality::Perfect);
    let first = krc.cycle().unwrap();
    assert_eq!(first.head.refl_seq, 1);
    assert_eq!(first.head.send_seq, 1);
    assert_eq!(first.head.packet_size as usize, CMD_SIZE);
    assert_eq!(first.head.datagram_id, 0x1005);
    let second = krc.cycle().unwrap();
    assert_eq!((second.head.send_seq, second.head.refl_seq), (2, 2));
    // The same measurement again (a duplicated datagram) is not answered twice.
    assert!(krc.resend().is_none());
    assert_eq!(krc.session.stats().repeated, 1);
    // A lost measurement shows as a gap.
    krc.msr.head.send_seq += 1;
    let after_gap = krc.cycle().unwrap();
    assert_eq!(after_gap.head.refl_seq, 4);
    assert_eq!(krc.session.stats().lost, 1);
    assert_eq!(krc.session.stats().measurements, 3);
}

#[test]
fn the_sequence_counters_wrap() {
    let mut krc = Krc::new(FriState::Monitor, FriQuality::Perfect);
    krc.msr.head.send_seq = u16::MAX - 1;
    assert_eq!(krc.cycle().unwrap().head.refl_seq, u16::MAX);
    assert_eq!(krc.cycle().unwrap().head.refl_seq, 0);
    assert_eq!(krc.session.stats().lost, 0);
    for _ in 0..70_000 {
        krc.cycle().unwrap();
    }
    assert_eq!(krc.session.stats().lost, 0);
}

#[test]
fn monitor_mode_mirrors_the_krc_setpoint() {
    let mut krc = Krc::new(FriState::Monitor, FriQuality::Perfect);
    let answer = krc.cycle().unwrap();
    let expected = krc.msr.commanded_joint_positions();
    assert_eq!(answer.cmd.jnt_pos, expected);
    assert_eq!(answer.cmd.cart_pos, krc.msr.data.cmd_cart_pos);
    assert_eq!(answer.cmd.flags, CmdFlags::POSITION);
    // A target is refused outside command mode, and the mirror goes on.
    let err = krc
        .session
        .command_positions([0.0; 7], t(krc.now_ms))
        .unwrap_err();
    assert_eq!(tandem_hal::Error::kind(&err), ErrorKind::Rejected);
    assert_eq!(krc.cycle().unwrap().cmd.jnt_pos, expected);
    let state = krc.session.state(t(krc.now_ms)).unwrap();
    assert_eq!(state.link.mode, LinkMode::Monitor);
    assert_eq!(state.link.quality, LinkQuality::Perfect);
    assert!(state.link.powered);
    assert!((state.commanded[0] - 0.11).abs() < 1e-6);
}

#[test]
fn drives_off_mirror_even_in_command_mode() {
    let mut krc = Krc::new(FriState::Command, FriQuality::Perfect);
    krc.msr.robot.power = 0;
    krc.cycle().unwrap();
    assert!(
        krc.session
            .command_positions([0.0; 7], t(krc.now_ms))
            .is_err()
    );
    let answer = krc.cycle().unwrap();
    assert_eq!(answer.cmd.jnt_pos, krc.msr.commanded_joint_positions());
}

#[test]
fn command_mode_steps_toward_the_target_within_the_speed_limits() {
    let mut krc = Krc::new(FriState::Command, FriQuality::Ok);
    let start = krc.cycle().unwrap().cmd.jnt_pos;
    assert_eq!(
        start,
        krc.msr.commanded_joint_positions(),
        "holds until a target"
    );
    let mut target = [0.0; 7];
    for (t, s) in target.iter_mut().zip(start) {
        *t = f64::from(s) + 0.5;
    }
    krc.session
        .command_positions(target, t(krc.now_ms))
        .unwrap();
    let limits = krc.session.limits();
    let mut previous = start;
    let mut reached = None;
    for cycle in 0..2000 {
        let answer = krc.cycle().unwrap();
        for j in 0..7 {
            let step = f64::from(answer.cmd.jnt_pos[j] - previous[j]).abs();
            assert!(
                step <= limits.max_velocity[j] * 0.001 * (1.0 + 1e-4) + 1e-6,
                "joint {j} stepped {step} rad in 1 ms"
            );
            assert!(limits.max_velocity[j] <= LWR4_LIMITS.max_velocity[j] * 0.9 + 1e-12);
        }
        previous = answer.cmd.jnt_pos;
        krc.follow(&answer);
        if reached.is_none()
            && answer
                .cmd
                .jnt_pos
                .iter()
                .zip(&target)
                .all(|(a, t)| (f64::from(*a) - t).abs() < 1e-5)
        {
            reached = Some(cycle);
        }
    }
    // The slowest joints (110 deg/s x 0.9 = 1.73 rad/s) need 0.29 s for 0.5 rad.
    let reached = reached.expect("target reached");
    assert!(
        (280..=300).contains(&reached),
        "reached after {reached} cycles"
    );
    assert!(krc.session.stats().speed_limited > 250);
    // The measured velocity is estimated from the positions.
    let v = krc.session.state(t(krc.now_ms)).unwrap().velocity;
    assert!(v.iter().all(|v| v.abs() < 1e-3), "{v:?}");
}

#[test]
fn a_poor_link_holds_instead_of_commanding() {
    let mut krc = Krc::new(FriState::Command, FriQuality::Perfect);
    let hold = krc.cycle().unwrap().cmd.jnt_pos;
    krc.session
        .command_positions([0.0; 7], t(krc.now_ms))
        .unwrap();
    krc.msr.intf.quality = FriQuality::Bad;
    let answer = krc.cycle().unwrap();
    assert_eq!(answer.cmd.jnt_pos, hold);
    let err = krc
        .session
        .command_positions([0.0; 7], t(krc.now_ms))
        .unwrap_err();
    assert_eq!(tandem_hal::Error::kind(&err), ErrorKind::Rejected);
    assert!(err.to_string().contains("Bad"), "{err}");
}

#[test]
fn flags_follow_the_control_mode_only_in_monitor_mode() {
    let mut krc = Krc::new(FriState::Monitor, FriQuality::Perfect);
    krc.msr.robot.control = FriControl::JointImpedance;
    let answer = krc.cycle().unwrap();
    assert_eq!(answer.cmd.flags, CmdFlags::JOINT_IMPEDANCE);
    assert_eq!(answer.cmd.jnt_stiffness, [1000.0; 7]);
    assert_eq!(answer.cmd.jnt_damping, [0.7; 7]);
    krc.msr.intf.state = FriState::Command;
    krc.cycle().unwrap();
    // The KRC reports another mode while commanding: the flags stay.
    krc.msr.robot.control = FriControl::Position;
    assert_eq!(krc.cycle().unwrap().cmd.flags, CmdFlags::JOINT_IMPEDANCE);
    krc.msr.intf.state = FriState::Monitor;
    assert_eq!(krc.cycle().unwrap().cmd.flags, CmdFlags::POSITION);
}

#[test]
fn a_target_does_not_survive_leaving_command_mode() {
    let mut krc = Krc::new(FriState::Command, FriQuality::Perfect);
    krc.cycle().unwrap();
    krc.session
        .command_positions([0.0; 7], t(krc.now_ms))
        .unwrap();
    let answer = krc.cycle().unwrap();
    krc.follow(&answer);
    krc.msr.intf.state = FriState::Monitor;
    krc.cycle().unwrap();
    krc.msr.intf.state = FriState::Command;
    let hold = krc.cycle().unwrap().cmd.jnt_pos;
    assert_eq!(
        hold,
        krc.msr.commanded_joint_positions(),
        "no jump to the old target"
    );
    assert_eq!(krc.cycle().unwrap().cmd.jnt_pos, hold);
}

#[test]
fn krl_data_goes_both_ways() {
    let mut krc = Krc::new(FriState::Monitor, FriQuality::Perfect);
    krc.msr.krl.int[1] = 42;
    krc.msr.krl.set_bool(3, true);
    krc.session.krl_out().real[15] = 2.5;
    krc.session.krl_out().int[15] = 10;
    let answer = krc.cycle().unwrap();
    assert_eq!(answer.krl.real[15], 2.5);
    assert_eq!(answer.krl.int[15], 10);
    let seen = krc.session.krl_in().unwrap();
    assert_eq!(seen.int[1], 42);
    assert!(seen.bool(3));
}

#[test]
fn malformed_datagrams_are_counted_and_not_answered() {
    let mut krc = Krc::new(FriState::Monitor, FriQuality::Perfect);
    let mut out = [0; CMD_SIZE];
    for bad in [
        &[0u8; 10][..],
        &[0u8; MSR_SIZE + 1][..],
        &[0u8; MSR_SIZE][..],
    ] {
        assert!(krc.session.handle_measurement(bad, t(0), &mut out).is_err());
    }
    assert_eq!(krc.session.stats().malformed, 3);
    assert_eq!(krc.session.stats().measurements, 0);
    let err = krc.session.state(t(5)).unwrap_err();
    assert_eq!(tandem_hal::Error::kind(&err), ErrorKind::Disconnected);
}

#[test]
fn silence_makes_the_state_stale() {
    let mut krc = Krc::new(FriState::Command, FriQuality::Perfect);
    krc.cycle().unwrap();
    assert!(krc.session.state(t(krc.now_ms + 100)).is_ok());
    let err = krc.session.state(t(krc.now_ms + 101)).unwrap_err();
    assert_eq!(tandem_hal::Error::kind(&err), ErrorKind::Timeout);
    assert_eq!(krc.session.link(t(krc.now_ms + 101)).mode, LinkMode::Off);
    assert!(
        krc.session
            .command_positions([0.0; 7], t(krc.now_ms + 101))
            .is_err()
    );
}

#[test]
fn out_of_range_targets_name_the_joint() {
    let mut krc = Krc::new(FriState::Command, FriQuality::Perfect);
    krc.cycle().unwrap();
    let mut q = [0.0; 7];
    q[4] = 3.1;
    let err = krc.session.command_positions(q, t(krc.now_ms)).unwrap_err();
    assert_eq!(tandem_hal::Error::kind(&err), ErrorKind::LimitExceeded);
    q[4] = f64::NAN;
    let err = krc.session.command_positions(q, t(krc.now_ms)).unwrap_err();
    assert_eq!(tandem_hal::Error::kind(&err), ErrorKind::Rejected);
    let mut config = FriRemoteConfig::default();
    config.velocity_scale = 1.5;
    let err = Session::new(&config, t(0)).unwrap_err();
    assert!(err.to_string().contains("velocity_scale"), "{err}");
}

/// The largest step of any joint between `a` and `b`, relative to its speed limit: the time
/// in s that step takes at the limit.
fn step_seconds(limits: &tandem_hal::JointLimits<7>, a: [f32; 7], b: [f32; 7]) -> f64 {
    (0..7)
        .map(|j| f64::from(b[j] - a[j]).abs() / limits.max_velocity[j])
        .fold(0.0, f64::max)
}

#[test]
fn the_step_never_spans_more_than_the_configured_cycle() {
    for reported in [f32::INFINITY, f32::NAN, 0.0, -0.01, 0.05, 1e30] {
        let mut krc = Krc::new(FriState::Command, FriQuality::Perfect);
        let start = krc.cycle().unwrap().cmd.jnt_pos;
        let target = start.map(|q| f64::from(q) + 0.46);
        krc.session
            .command_positions(target, t(krc.now_ms))
            .unwrap();
        krc.msr.intf.desired_cmd_sample_time = reported;
        let limits = krc.session.limits();
        let mut previous = start;
        for _ in 0..3 {
            let answer = krc.cycle().unwrap();
            let span = step_seconds(&limits, previous, answer.cmd.jnt_pos);
            // The configured cycle (0.01 s by default), never what the KRC claims beyond it.
            assert!(
                span <= 0.01 * (1.0 + 1e-4) + 1e-6,
                "KRC sample time {reported}: one answer stepped {span} s of motion"
            );
            assert!(
                span > 0.0,
                "KRC sample time {reported}: the arm still moves"
            );
            previous = answer.cmd.jnt_pos;
            krc.follow(&answer);
        }
    }
}

#[test]
fn a_shorter_krc_sample_time_is_used_and_the_cycle_key_is_checked() {
    let mut krc = Krc::new(FriState::Command, FriQuality::Perfect);
    let start = krc.cycle().unwrap().cmd.jnt_pos;
    krc.session
        .command_positions(start.map(|q| f64::from(q) + 0.3), t(krc.now_ms))
        .unwrap();
    let limits = krc.session.limits();
    let span = step_seconds(&limits, start, krc.cycle().unwrap().cmd.jnt_pos);
    assert!(span <= 0.001 * (1.0 + 1e-4) + 1e-6, "{span}");
    for bad in [0.0, 0.2, f64::NAN] {
        let mut config = FriRemoteConfig::default();
        config.cycle = bad;
        let error = Session::new(&config, t(0)).unwrap_err();
        assert!(error.to_string().contains("cycle"), "{error}");
    }
}

#[test]
fn a_bad_setpoint_is_not_mirrored_the_last_good_one_is_held() {
    let mut krc = Krc::new(FriState::Monitor, FriQuality::Perfect);
    let good = krc.cycle().unwrap().cmd.jnt_pos;
    assert_eq!(good, krc.msr.commanded_joint_positions());
    let mut count = 0;
    for bad in [f32::NAN, f32::INFINITY, 3.5, -3.5] {
        krc.msr.data.cmd_jnt_pos[3] = bad;
        let answer = krc.cycle().unwrap();
        count += 1;
        assert_eq!(answer.cmd.jnt_pos, good, "setpoint {bad} echoed");
        assert_eq!(krc.session.stats().bad_setpoints, count);
    }
    // An offset that takes a good setpoint out of the limits is as bad.
    krc.msr.data.cmd_jnt_pos[3] = -0.4;
    krc.msr.data.cmd_jnt_pos_fri_offset[1] = 2.5;
    assert_eq!(krc.cycle().unwrap().cmd.jnt_pos, good);
    assert_eq!(krc.session.stats().bad_setpoints, count + 1);
    krc.msr.data.cmd_jnt_pos_fri_offset[1] = 0.02;
    let answer = krc.cycle().unwrap();
    assert_eq!(answer.cmd.jnt_pos, krc.msr.commanded_joint_positions());
}

#[test]
fn no_answer_until_a_good_setpoint_is_known() {
    let mut krc = Krc::new(FriState::Monitor, FriQuality::Perfect);
    krc.msr.data.cmd_jnt_pos[0] = f32::NAN;
    assert!(krc.cycle().is_none());
    assert_eq!(krc.session.stats().bad_setpoints, 1);
    assert_eq!(krc.session.stats().measurements, 0);
    krc.msr.data.cmd_jnt_pos[0] = 0.1;
    let answer = krc.cycle().unwrap();
    assert_eq!(answer.cmd.jnt_pos, krc.msr.commanded_joint_positions());
    assert_eq!(answer.head.send_seq, 1);
}

#[test]
fn a_nan_on_entering_command_mode_is_not_held_and_the_hold_recovers() {
    // Straight into command mode with a NaN setpoint: nothing good to hold, nothing sent.
    let mut krc = Krc::new(FriState::Command, FriQuality::Perfect);
    krc.msr.data.cmd_jnt_pos[2] = f32::NAN;
    assert!(krc.cycle().is_none());
    // The next finite setpoint becomes the hold, and stays it.
    krc.msr.data.cmd_jnt_pos[2] = 0.3;
    let expected = krc.msr.commanded_joint_positions();
    for _ in 0..3 {
        let answer = krc.cycle().unwrap();
        assert_eq!(answer.cmd.jnt_pos, expected);
        assert!(answer.cmd.jnt_pos.iter().all(|q| q.is_finite()));
    }
    // From monitor mode into command mode with a NaN: the last mirrored position is held.
    let mut krc = Krc::new(FriState::Monitor, FriQuality::Perfect);
    let mirrored = krc.cycle().unwrap().cmd.jnt_pos;
    krc.msr.intf.state = FriState::Command;
    krc.msr.data.cmd_jnt_pos[5] = f32::NAN;
    assert_eq!(krc.cycle().unwrap().cmd.jnt_pos, mirrored);
    krc.msr.data.cmd_jnt_pos[5] = 0.6;
    assert_eq!(krc.cycle().unwrap().cmd.jnt_pos, mirrored);
    // A target is approached from the held position, finite all the way.
    let target = mirrored.map(|q| f64::from(q) + 0.01);
    krc.session
        .command_positions(target, t(krc.now_ms))
        .unwrap();
    let answer = krc.cycle().unwrap();
    assert!(answer.cmd.jnt_pos.iter().all(|q| q.is_finite()));
    assert_ne!(answer.cmd.jnt_pos, mirrored);
}
