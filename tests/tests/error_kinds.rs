//! Every driver reports a bad configuration, an I/O failure and a timeout with the same
//! [`ErrorKind`], the table of `tandem_hal::error`: `Rejected`, `Disconnected` and `Timeout`.
//!
//! Each error is provoked through the driver's public API where that is cheap and
//! deterministic (an invalid value, a port already bound or no longer listening, a deadline
//! passed on a manual clock); the rest are built from their variants, with a real
//! `std::io::Error` where they carry one.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use core::net::{IpAddr, Ipv4Addr, SocketAddr};
use core::time::Duration;
use std::net::{TcpListener, UdpSocket};
use std::sync::Arc;

use tandem_hal::{Error, ErrorKind, InvalidConfig, ManualClock, MonoTime};

const LOCALHOST: IpAddr = IpAddr::V4(Ipv4Addr::LOCALHOST);

/// A loopback UDP socket that stays bound, so that binding its port again fails.
fn taken_udp_port() -> (UdpSocket, u16) {
    let socket = UdpSocket::bind((LOCALHOST, 0)).unwrap();
    let port = socket.local_addr().unwrap().port();
    (socket, port)
}

/// A loopback TCP port nothing listens on any more: connecting to it is refused.
fn closed_tcp_port() -> u16 {
    let listener = TcpListener::bind((LOCALHOST, 0)).unwrap();
    listener.local_addr().unwrap().port()
}

/// A real operating-system error: binding a port that is already bound.
fn addr_in_use() -> std::io::Error {
    let (_socket, port) = taken_udp_port();
    UdpSocket::bind((LOCALHOST, port)).unwrap_err()
}

fn invalid() -> InvalidConfig {
    InvalidConfig::new("period", "must be a positive number, got -1")
}

#[track_caller]
fn expect_kind(driver: &str, condition: &str, error: &dyn Error, want: ErrorKind) {
    assert_eq!(
        error.kind(),
        want,
        "{driver}: {condition} must map to {want:?} (error: {error})"
    );
}

fn bad_config(driver: &str, error: &dyn Error) {
    expect_kind(driver, "a bad configuration", error, ErrorKind::Rejected);
}

fn io_failure(driver: &str, error: &dyn Error) {
    expect_kind(driver, "an I/O failure", error, ErrorKind::Disconnected);
}

fn timeout(driver: &str, error: &dyn Error) {
    expect_kind(driver, "a timeout", error, ErrorKind::Timeout);
}

#[test]
fn ardrone() {
    use tandem_ardrone::navdata::{self, Navdata};
    use tandem_ardrone::{ArDrone, ArDroneConfig, ArDroneError, Session};

    let mut config = ArDroneConfig::default();
    config.address = LOCALHOST;
    config.bind = LOCALHOST;

    let mut bad = config.clone();
    bad.stale_after = -1.0;
    let e = ArDrone::connect(&bad, ManualClock::new()).err().unwrap();
    assert!(matches!(e, ArDroneError::Config(_)), "{e:?}");
    bad_config("ardrone", &e);

    let (_taken, port) = taken_udp_port();
    let mut in_use = config.clone();
    in_use.local_navdata_port = port;
    let e = ArDrone::connect(&in_use, ManualClock::new()).err().unwrap();
    assert!(matches!(e, ArDroneError::Io { .. }), "{e:?}");
    io_failure("ardrone", &e);

    let t0 = MonoTime::from_secs_f64(1.0);
    let mut session = Session::new(&config, t0).unwrap();
    let mut packet = [0_u8; navdata::NAVDATA_MAX_SIZE];
    let first = Navdata {
        sequence: 1,
        ..Navdata::default()
    };
    let len = navdata::encode(&first, &mut packet).unwrap();
    assert!(session.handle_navdata(&packet[..len], t0).unwrap());
    let late = t0 + Duration::from_secs_f64(config.stale_after) + Duration::from_millis(1);
    let e = session.state(late).unwrap_err();
    assert!(matches!(e, ArDroneError::Stale { .. }), "{e:?}");
    timeout("ardrone", &e);
    timeout(
        "ardrone",
        &ArDroneError::ConfigDumpTimeout(Duration::from_secs(1)),
    );
}

#[test]
fn fri() {
    use tandem_fri::{FriError, FriRemote, FriRemoteConfig};

    let mut config = FriRemoteConfig::default();
    config.bind = LOCALHOST;
    config.port = 0;
    config.krc_address = LOCALHOST;

    let mut bad = config.clone();
    bad.stale_after = -1.0;
    let e = FriRemote::connect(&bad, ManualClock::new()).err().unwrap();
    assert!(matches!(e, FriError::Config(_)), "{e:?}");
    bad_config("fri", &e);

    let (_taken, port) = taken_udp_port();
    let mut in_use = config;
    in_use.port = port;
    let e = FriRemote::connect(&in_use, ManualClock::new())
        .err()
        .unwrap();
    assert!(matches!(e, FriError::Io { .. }), "{e:?}");
    io_failure("fri", &e);

    timeout(
        "fri",
        &FriError::Stale {
            silent: Duration::from_millis(200),
            limit: Duration::from_millis(100),
        },
    );
}

#[test]
fn canopen() {
    use tandem_canopen::{
        BusError, CanOpenBaseConfig, CanOpenError, NodeId, SdoClient, SdoError, Session, UdpBus,
    };

    let mut bad = CanOpenBaseConfig::default();
    bad.sdo_timeout = -1.0;
    let e = Session::new(&bad).err().unwrap();
    assert!(matches!(e, CanOpenError::Config(_)), "{e:?}");
    bad_config("canopen", &e);

    let (_taken, port) = taken_udp_port();
    let e = UdpBus::bind(SocketAddr::new(LOCALHOST, port))
        .err()
        .unwrap();
    assert!(matches!(e, BusError::Io { .. }), "{e:?}");
    io_failure("canopen bus", &e);
    let e = CanOpenError::Bus {
        operation: "sending",
        kind: e.kind(),
        source: Arc::new(e),
    };
    io_failure("canopen", &e);

    let node = NodeId::new(5).unwrap();
    let mut client = SdoClient::new(node, Duration::from_millis(100));
    let t0 = MonoTime::ZERO;
    client.upload(0x1000, 0, t0).unwrap();
    let step = client.poll(t0 + Duration::from_millis(101));
    let e = step.done.unwrap().unwrap_err();
    assert!(matches!(e, SdoError::Timeout { .. }), "{e:?}");
    timeout("canopen sdo", &e);
    let e = CanOpenError::Configuration {
        wheel: 0,
        node,
        step: "read 0x1000 device type",
        source: e,
    };
    timeout("canopen", &e);
}

#[test]
fn ethercat() {
    use ethercrab::error::{Error as EthercrabError, TimeoutError};
    use tandem_ethercat::{EthercatBase, EthercatBaseConfig, EthercatError, Transport};

    let mut bad = EthercatBaseConfig::default();
    bad.wheel_radius = -1.0;
    let transport = Transport::custom(|_, _| panic!("a bad configuration opens no transport"));
    let e = EthercatBase::connect(transport, ManualClock::new(), &bad)
        .err()
        .unwrap();
    assert!(matches!(e, EthercatError::Config(_)), "{e:?}");
    bad_config("ethercat", &e);

    let transport = Transport::custom(|_, _| Err(addr_in_use()));
    let e = EthercatBase::connect(
        transport,
        ManualClock::new(),
        &EthercatBaseConfig::default(),
    )
    .err()
    .unwrap();
    assert!(matches!(e, EthercatError::Interface { .. }), "{e:?}");
    io_failure("ethercat", &e);
    for source in [
        EthercrabError::SendFrame,
        EthercrabError::ReceiveFrame,
        EthercrabError::PartialSend { len: 60, sent: 0 },
    ] {
        io_failure(
            "ethercat",
            &EthercatError::Bus {
                step: "cycle",
                source,
            },
        );
    }

    timeout(
        "ethercat",
        &EthercatError::Bus {
            step: "cycle",
            source: EthercrabError::Timeout(TimeoutError::Pdu),
        },
    );
}

#[test]
fn falcon() {
    use tandem_haptics::falcon::{BringUpStep, Falcon, FalconConfig, FalconError};

    let mut bad = FalconConfig::default();
    bad.max_force = -1.0;
    let e = Falcon::connect(&bad, ManualClock::new()).err().unwrap();
    assert!(matches!(e, FalconError::Config(_)), "{e:?}");
    bad_config("falcon", &e);

    // Any non-empty file passes as firmware here: the port fails before it is sent.
    let mut no_port = FalconConfig::default();
    no_port.port = "/nonexistent/tandem-falcon".into();
    no_port.firmware = concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.toml").into();
    let e = Falcon::connect(&no_port, ManualClock::new()).err().unwrap();
    assert!(matches!(e, FalconError::Open { .. }), "{e:?}");
    io_failure("falcon", &e);

    timeout(
        "falcon",
        &FalconError::NoAnswer {
            step: BringUpStep::Handshake,
            attempts: 3,
            last: Vec::new(),
        },
    );
    timeout(
        "falcon",
        &FalconError::Stale {
            age: Duration::from_millis(60),
            limit: Duration::from_millis(50),
        },
    );
}

#[test]
fn haply() {
    use tandem_haptics::haply::{Haply, HaplyConfig, HaplyError};
    use tandem_haptics_emulator::haply::EmulatorError;

    let bad = HaplyConfig {
        max_force: -1.0,
        ..HaplyConfig::default()
    };
    let e = Haply::connect(bad, ManualClock::new()).err().unwrap();
    assert!(matches!(e, HaplyError::Config(_)), "{e:?}");
    bad_config("haply", &e);
    bad_config("haply emulator", &EmulatorError::Config(invalid()));

    let refused = HaplyConfig {
        url: format!("ws://127.0.0.1:{}", closed_tcp_port()),
        ..HaplyConfig::default()
    };
    let e = Haply::connect(refused, ManualClock::new()).err().unwrap();
    assert!(matches!(e, HaplyError::Connect { .. }), "{e:?}");
    io_failure("haply", &e);
    io_failure("haply", &HaplyError::Thread(addr_in_use()));
    io_failure("haply emulator", &EmulatorError::Io(addr_in_use()));

    timeout(
        "haply",
        &HaplyError::NoInventory {
            url: "ws://127.0.0.1:10001".into(),
            waited: Duration::from_secs(2),
        },
    );
    timeout(
        "haply",
        &HaplyError::Stale {
            age: Duration::from_millis(60),
            limit: Duration::from_millis(50),
        },
    );
}

#[test]
fn rosbridge() {
    use tandem_haptics::rosbridge::{RosbridgeError, RosbridgeOmni, RosbridgeOmniConfig, Session};

    let mut bad = RosbridgeOmniConfig::default();
    bad.url = "not a url".into();
    let e = RosbridgeOmni::connect(&bad, ManualClock::new())
        .err()
        .unwrap();
    assert!(matches!(e, RosbridgeError::Config(_)), "{e:?}");
    bad_config("rosbridge", &e);

    let mut refused = RosbridgeOmniConfig::default();
    refused.url = format!("ws://127.0.0.1:{}", closed_tcp_port());
    let e = RosbridgeOmni::connect(&refused, ManualClock::new())
        .err()
        .unwrap();
    assert!(matches!(e, RosbridgeError::Connect { .. }), "{e:?}");
    io_failure("rosbridge", &e);
    io_failure(
        "rosbridge",
        &RosbridgeError::Io {
            operation: "start the I/O thread",
            source: addr_in_use(),
        },
    );

    let mut session = Session::new(&RosbridgeOmniConfig::default()).unwrap();
    let t0 = MonoTime::from_secs_f64(1.0);
    session.on_open(t0);
    let e = session.sample(t0).unwrap_err();
    assert!(matches!(e, RosbridgeError::NoPose { .. }), "{e:?}");
    timeout("rosbridge", &e);
    timeout(
        "rosbridge",
        &RosbridgeError::ConnectTimeout {
            url: "ws://127.0.0.1:9090".into(),
            waited: Duration::from_secs(2),
        },
    );
}

#[test]
fn emulators() {
    use tandem_ardrone_emulator::EmulatorError;
    use tandem_krc_emulator::KrcError;

    let addr = SocketAddr::new(LOCALHOST, 5554);
    bad_config("ardrone emulator", &EmulatorError::Config(invalid()));
    io_failure(
        "ardrone emulator",
        &EmulatorError::Bind {
            socket: "navdata",
            addr,
            source: addr_in_use(),
        },
    );
    io_failure(
        "ardrone emulator",
        &EmulatorError::Io {
            socket: "navdata",
            addr,
            source: addr_in_use(),
        },
    );
    bad_config("fri emulator", &KrcError::Config(invalid()));
    io_failure(
        "fri emulator",
        &KrcError::Bind {
            addr,
            source: addr_in_use(),
        },
    );
}
