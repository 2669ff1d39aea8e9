//! The remote on a real loopback socket, against a KRC played from plain UDP sockets with the
//! codec: whom it answers, and that a flood does not hold `pump` hostage.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use std::net::{IpAddr, Ipv4Addr, SocketAddr, UdpSocket};
use std::time::Duration;

use tandem_fri::codec::{
    CMD_SIZE, CmdData, FriControl, FriQuality, FriState, Header, MSR_SIZE, MsrData,
};
use tandem_fri::{FriRemote, FriRemoteConfig, MAX_DATAGRAMS_PER_PUMP};
use tandem_hal::{Clock, JointArm, ManualClock, MonotonicClock};

const LOOPBACK: IpAddr = IpAddr::V4(Ipv4Addr::LOCALHOST);
/// How long a test waits for a datagram before it fails (a bound, not a pace).
const PATIENCE: Duration = Duration::from_secs(5);

fn remote() -> FriRemote<ManualClock> {
    let mut config = FriRemoteConfig::for_krc(LOOPBACK);
    config.bind = LOOPBACK;
    config.port = 0;
    FriRemote::connect(&config, ManualClock::new()).unwrap()
}

/// A KRC on its own socket: numbered measurements in command mode, drives on.
struct Krc {
    socket: UdpSocket,
    msr: MsrData,
}

impl Krc {
    fn on(ip: IpAddr) -> Krc {
        let socket = UdpSocket::bind(SocketAddr::new(ip, 0)).unwrap();
        socket.set_read_timeout(Some(PATIENCE)).unwrap();
        let mut msr = MsrData::default();
        msr.head = Header::msr(0, 0);
        msr.intf.state = FriState::Command;
        msr.intf.quality = FriQuality::Perfect;
        msr.intf.desired_msr_sample_time = 0.001;
        msr.intf.desired_cmd_sample_time = 0.001;
        msr.robot.power = 0x7f;
        msr.robot.control = FriControl::Position;
        msr.data.cmd_jnt_pos = [0.1, 0.2, 0.3, -0.4, 0.5, 0.6, 0.7];
        msr.data.msr_jnt_pos = msr.data.cmd_jnt_pos;
        Krc { socket, msr }
    }

    fn send_to(&mut self, remote: SocketAddr) {
        self.msr.head.send_seq = self.msr.head.send_seq.wrapping_add(1);
        let mut bytes = [0; MSR_SIZE];
        self.msr.encode(&mut bytes);
        self.socket.send_to(&bytes, remote).unwrap();
    }

    /// The next answer, waiting at most [`PATIENCE`].
    fn answer(&self) -> CmdData {
        let mut bytes = [0; CMD_SIZE + 1];
        let (len, _) = self.socket.recv_from(&mut bytes).unwrap();
        CmdData::decode(&bytes[..len]).unwrap()
    }

    /// Whether an answer is waiting, without waiting.
    fn has_answer(&self) -> bool {
        self.socket.set_nonblocking(true).unwrap();
        let mut bytes = [0; CMD_SIZE + 1];
        let got = self.socket.recv_from(&mut bytes).is_ok();
        self.socket.set_nonblocking(false).unwrap();
        got
    }
}

/// Pumps until `done` holds; fails after [`PATIENCE`] of wall-clock time (the remote's own
/// clock is the manual one and does not move).
fn pump_until(
    remote: &mut FriRemote<ManualClock>,
    mut done: impl FnMut(&FriRemote<ManualClock>) -> bool,
) {
    let wall = MonotonicClock::new();
    let deadline = wall.now() + PATIENCE;
    while !done(remote) {
        assert!(wall.now() < deadline, "gave up: {:?}", remote.stats());
        remote.pump();
    }
}

#[test]
fn with_krc_port_0_the_first_valid_measurement_pins_the_port() {
    let mut remote = remote();
    let to = remote.local_addr().unwrap();
    let mut krc = Krc::on(LOOPBACK);
    let mut other = Krc::on(LOOPBACK);
    // Garbage from another port of the KRC's address pins nothing.
    other.socket.send_to(&[0u8; 7], to).unwrap();
    pump_until(&mut remote, |r| r.stats().malformed == 1);
    assert_eq!(remote.session().krc_port(), None);
    krc.send_to(to);
    pump_until(&mut remote, |r| r.stats().measurements == 1);
    assert_eq!(krc.answer().head.refl_seq, 1);
    assert_eq!(
        remote.session().krc_port(),
        Some(krc.socket.local_addr().unwrap().port())
    );
    // A valid measurement from the other port is now foreign: dropped, counted, unanswered.
    other.send_to(to);
    pump_until(&mut remote, |r| r.stats().foreign == 1);
    assert!(!other.has_answer());
    assert_eq!(remote.stats().measurements, 1);
    // So is one from another address.
    let mut stranger = Krc::on(IpAddr::V4(Ipv4Addr::new(127, 0, 0, 2)));
    stranger.send_to(to);
    pump_until(&mut remote, |r| r.stats().foreign == 2);
    assert!(!stranger.has_answer());
    // The KRC itself is still answered.
    krc.send_to(to);
    pump_until(&mut remote, |r| r.stats().measurements == 2);
    assert_eq!(krc.answer().head.refl_seq, 2);
}

#[test]
fn a_configured_krc_port_is_kept() {
    let krc = Krc::on(LOOPBACK);
    let mut config = FriRemoteConfig::for_krc(LOOPBACK);
    config.bind = LOOPBACK;
    config.port = 0;
    config.krc_port = krc.socket.local_addr().unwrap().port();
    let mut remote = FriRemote::connect(&config, ManualClock::new()).unwrap();
    assert_eq!(remote.session().krc_port(), Some(config.krc_port));
    let to = remote.local_addr().unwrap();
    let mut other = Krc::on(LOOPBACK);
    other.send_to(to);
    pump_until(&mut remote, |r| r.stats().foreign == 1);
    assert_eq!(remote.session().krc_port(), Some(config.krc_port));
}

#[test]
fn a_flood_does_not_keep_pump_from_returning_and_the_krc_is_still_answered() {
    let mut remote = remote();
    let to = remote.local_addr().unwrap();
    let mut krc = Krc::on(LOOPBACK);
    krc.send_to(to);
    pump_until(&mut remote, |r| r.stats().measurements == 1);
    let held = krc.answer().cmd.jnt_pos;
    // A flood from another port, queued ahead of the KRC's next measurement.
    let flooder = UdpSocket::bind(SocketAddr::new(LOOPBACK, 0)).unwrap();
    let flood = MAX_DATAGRAMS_PER_PUMP + 40;
    for _ in 0..flood {
        flooder.send_to(&[0xff], to).unwrap();
    }
    krc.send_to(to);
    // One pump reads its share and returns; the caller's cycle goes on.
    remote.pump();
    assert_eq!(remote.stats().foreign, MAX_DATAGRAMS_PER_PUMP as u64);
    let target = held.map(|q| f64::from(q) + 0.001);
    remote.command_positions(target).unwrap();
    // Later pumps reach the KRC's measurement, and the answer carries the command.
    pump_until(&mut remote, |r| r.stats().measurements == 2);
    assert!(remote.stats().foreign <= flood as u64);
    let answer = krc.answer();
    assert_eq!(answer.head.refl_seq, 2);
    assert_ne!(answer.cmd.jnt_pos, held);
    assert_eq!(remote.stats().commanded, 1);
}
