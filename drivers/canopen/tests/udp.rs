//! The same driver over UdpBus: the base and three emulated drives on real loopback sockets
//! (port 0), one manual clock, a shorter run: configure, enable, drive, quick stop.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use core::time::Duration;
use std::net::SocketAddr;

use tandem_canopen::{CanOpenBase, CanOpenBaseConfig, UdpBus};
use tandem_canopen_emulator::{CanOpenDriveEmulator, ConnectionFault, DriveEmulatorConfig};
use tandem_cia402::DriveState;
use tandem_hal::{Clock, ManualClock, OmniBase, Twist2};

const STEP: Duration = Duration::from_millis(1);

fn loopback() -> SocketAddr {
    "127.0.0.1:0".parse().unwrap()
}

/// The master's bus and one emulated drive per configured node, each on its own loopback
/// socket (port 0), peered with the master.
fn drives_on_udp(config: &CanOpenBaseConfig) -> (UdpBus, Vec<CanOpenDriveEmulator<UdpBus>>) {
    let mut master_bus = UdpBus::bind(loopback()).unwrap();
    let master_addr = master_bus.local_addr().unwrap();
    let drives = config
        .nodes
        .iter()
        .map(|&n| {
            let bus = UdpBus::with_peers(loopback(), &[master_addr]).unwrap();
            master_bus.add_peer(bus.local_addr().unwrap());
            CanOpenDriveEmulator::bind(bus, DriveEmulatorConfig::new(n)).unwrap()
        })
        .collect();
    (master_bus, drives)
}

struct Rig {
    clock: ManualClock,
    base: CanOpenBase<UdpBus, ManualClock>,
    drives: Vec<CanOpenDriveEmulator<UdpBus>>,
}

impl Rig {
    fn new() -> Self {
        Self::with(CanOpenBaseConfig::default())
    }

    fn with(config: CanOpenBaseConfig) -> Self {
        let (master_bus, drives) = drives_on_udp(&config);
        let clock = ManualClock::new();
        let base = CanOpenBase::connect(master_bus, clock.clone(), &config).unwrap();
        Rig {
            clock,
            base,
            drives,
        }
    }

    /// One millisecond: the twist renewed (a controller streams it; one left alone goes stale
    /// after `command_timeout`), the base polls, then every drive steps.
    fn step(&mut self) {
        if let Ok(state) = self.base.state() {
            let _ = self.base.set_twist(state.commanded);
        }
        self.clock.advance(STEP);
        self.base.pump().unwrap();
        let now = self.clock.now();
        for d in &mut self.drives {
            d.step(now).unwrap();
        }
    }

    fn until(&mut self, what: &str, limit: Duration, mut done: impl FnMut(&mut Self) -> bool) {
        let start = self.clock.now();
        while !done(self) {
            assert!(
                self.clock.now() - start <= limit,
                "{what} not within {limit:?}"
            );
            self.step();
        }
    }
}

#[test]
fn the_base_drives_emulated_drives_over_udp() {
    let mut rig = Rig::new();
    rig.until("operational", Duration::from_millis(1000), |r| {
        r.base.session().all_operational()
    });
    rig.base.enable().unwrap();
    rig.until("enabled", Duration::from_millis(500), |r| {
        r.base.state().unwrap().drive.enabled
    });
    let twist = Twist2::new(0.2, 0.1, -0.3);
    rig.base.set_twist(twist).unwrap();
    rig.until("at speed", Duration::from_millis(1000), |r| {
        let t = r.base.state().unwrap().twist;
        (t.vx - twist.vx).abs() < 1e-3
            && (t.vy - twist.vy).abs() < 1e-3
            && (t.wz - twist.wz).abs() < 1e-3
    });
    let moved = rig.base.state().unwrap().odometry;
    assert!(
        moved.x > 0.0 && moved.y > 0.0 && moved.theta < 0.0,
        "{moved:?}"
    );
    rig.base.quick_stop().unwrap();
    rig.until("stopped", Duration::from_millis(1000), |r| {
        r.base.state().unwrap().twist.linear_speed() < 1e-6
    });
    for d in &rig.drives {
        assert_eq!(d.node().drive_state(), DriveState::QuickStopActive);
        assert_eq!(d.bus().stats().malformed, 0);
    }
    assert_eq!(rig.base.bus().stats().malformed, 0);
    assert!(rig.base.stats().tpdos > 100);
}

/// A rig driving at speed, every drive turning.
fn moving(config: CanOpenBaseConfig) -> Rig {
    let mut rig = Rig::with(config);
    rig.until("operational", Duration::from_millis(1000), |r| {
        r.base.session().all_operational()
    });
    rig.base.enable().unwrap();
    rig.until("enabled", Duration::from_millis(500), |r| {
        r.base.state().unwrap().drive.enabled
    });
    rig.base.set_twist(Twist2::new(0.2, 0.1, -0.3)).unwrap();
    rig.until("at speed", Duration::from_millis(1000), |r| {
        (r.base.state().unwrap().twist.vx - 0.2).abs() < 1e-3
    });
    rig
}

/// Drops the master mid-motion, without a stop, and steps the drives alone until they are
/// at rest; returns the time from the master's last pump to the drives' reaction (the
/// latest of the three) and to rest.
fn lose_the_master(rig: Rig) -> (Vec<CanOpenDriveEmulator<UdpBus>>, Duration, Duration) {
    let Rig {
        clock,
        base,
        mut drives,
    } = rig;
    drop(base);
    let gone = clock.now();
    let mut reacted = None;
    loop {
        clock.advance(STEP);
        let now = clock.now();
        for d in &mut drives {
            d.step(now).unwrap();
        }
        if reacted.is_none() && drives.iter().all(|d| d.node().connection_fault().is_some()) {
            reacted = Some(now - gone);
        }
        if drives.iter().all(|d| d.node().velocity() == 0.0) {
            break;
        }
        assert!(now - gone < Duration::from_secs(5), "the drives still turn");
    }
    let rest = clock.now() - gone;
    (drives, reacted.expect("every drive reacted"), rest)
}

/// The braking time from the drives' speed at the rim's quick-stop deceleration, s.
fn braking_time(config: &CanOpenBaseConfig, speed_counts: f64) -> Duration {
    let counts_per_metre = config.encoder_counts_per_rev * config.gear_ratio
        / (2.0 * core::f64::consts::PI * config.wheel_radius);
    Duration::from_secs_f64(speed_counts / (config.quick_stop_deceleration * counts_per_metre))
}

#[test]
fn the_drives_consume_the_masters_heartbeat_and_keep_running_while_it_beats() {
    let config = CanOpenBaseConfig::default();
    let mut rig = moving(config.clone());
    for d in &rig.drives {
        let node = d.node();
        assert_eq!(node.heartbeat_consumers()[0], 127 << 16 | 100);
        assert_eq!(node.abort_connection_option(), 3);
        assert_eq!(node.rpdo_event_timer(1), Some(100));
    }
    // Ten consumer times at speed: the master's heartbeat and RPDOs keep the drives running.
    for _ in 0..1000 {
        rig.step();
    }
    for d in &rig.drives {
        assert_eq!(d.node().connection_fault(), None);
        assert_eq!(d.node().drive_state(), DriveState::OperationEnabled);
        assert!(d.node().velocity().abs() > 100.0, "{}", d.node().velocity());
        assert_eq!(d.node().stats().connection_faults, 0);
    }
    assert!(rig.base.state().is_ok());
    assert!(rig.base.session().heartbeat_producer().sent() >= 50);
}

#[test]
fn a_lost_master_heartbeat_quick_stops_every_drive() {
    // The RPDO deadline later than the heartbeat's, to see the heartbeat consumer act.
    let mut config = CanOpenBaseConfig::default();
    config.rpdo_timeout = 1.0;
    let rig = moving(config.clone());
    let fastest = rig
        .drives
        .iter()
        .map(|d| d.node().velocity().abs())
        .fold(0.0, f64::max);
    let (drives, reacted, rest) = lose_the_master(rig);
    let consumer = Duration::from_millis(100);
    // Within the consumer time of the last heartbeat (sent at most one period before).
    assert!(reacted <= consumer + STEP, "{reacted:?}");
    assert!(
        rest <= consumer + STEP + braking_time(&config, fastest) + STEP,
        "{rest:?}"
    );
    for d in &drives {
        let node = d.node();
        assert_eq!(
            node.connection_fault(),
            Some(ConnectionFault::HeartbeatLost { node: 127 })
        );
        assert_eq!(node.drive_state(), DriveState::QuickStopActive);
        assert_eq!(node.stats().connection_faults, 1);
    }
}

#[test]
fn a_lost_rpdo_stream_quick_stops_every_drive() {
    let mut config = CanOpenBaseConfig::default();
    config.consumer_heartbeat_time = 5.0;
    let rig = moving(config.clone());
    let (drives, reacted, _) = lose_the_master(rig);
    assert!(reacted <= Duration::from_millis(100) + STEP, "{reacted:?}");
    for d in &drives {
        assert_eq!(
            d.node().connection_fault(),
            Some(ConnectionFault::RpdoTimeout { pdo: 1 })
        );
        assert_eq!(d.node().drive_state(), DriveState::QuickStopActive);
    }
}

#[test]
fn a_datagram_flood_does_not_stop_the_command_stream() {
    use std::net::UdpSocket;
    let mut rig = moving(CanOpenBaseConfig::default());
    let master = rig.base.bus().local_addr().unwrap();
    let stranger = UdpSocket::bind(loopback()).unwrap();
    // A forged EMCY of node 1 (over-current): heard, it would fault the base.
    let forged = tandem_canopen::CanFrame::new(0x081, &[0x10, 0x23, 0x01, 0, 0, 0, 0, 0])
        .unwrap()
        .to_udp();
    let cycles = rig.base.stats().cycles;
    // 200 ms of a flood of 8 foreign datagrams per millisecond (a flood beyond what a pump
    // reads fills the socket's buffer and the kernel drops the drives' frames too: UDP).
    for _ in 0..200 {
        for _ in 0..8 {
            stranger.send_to(&forged, master).unwrap();
        }
        rig.step();
    }
    assert_eq!(rig.base.stats().emcys, 0);
    let state = rig.base.state();
    assert!(
        state
            .as_ref()
            .is_ok_and(|s| (s.twist.vx - 0.2).abs() < 1e-3),
        "{state:?}"
    );
    // SYNC cycles went on every 10 ms and the drives kept their master.
    assert!(
        rig.base.stats().cycles >= cycles + 19,
        "{:?}",
        rig.base.stats()
    );
    assert!(rig.base.bus().stats().foreign > 0);
    for d in &rig.drives {
        assert_eq!(d.node().connection_fault(), None);
        assert_eq!(d.node().drive_state(), DriveState::OperationEnabled);
    }
}

#[test]
fn a_learning_bus_answers_whoever_talks_to_it() {
    use tandem_canopen::{CanBus, CanFrame};
    let mut listener = UdpBus::bind(loopback()).unwrap();
    listener.learn_peers(true);
    let mut talker = UdpBus::with_peers(loopback(), &[listener.local_addr().unwrap()]).unwrap();
    assert!(listener.peers().is_empty());
    let hello = CanFrame::new(0x601, &[0x40, 0x00, 0x10, 0x00]).unwrap();
    talker.send(&hello).unwrap();
    let mut got = None;
    for _ in 0..1000 {
        got = listener.try_recv().unwrap();
        if got.is_some() {
            break;
        }
    }
    assert_eq!(got, Some(hello));
    assert_eq!(listener.peers(), [talker.local_addr().unwrap()]);
    // Without learning, nobody is added.
    let mut deaf = UdpBus::bind(loopback()).unwrap();
    let mut other = UdpBus::with_peers(loopback(), &[deaf.local_addr().unwrap()]).unwrap();
    other.send(&hello).unwrap();
    for _ in 0..1000 {
        if deaf.try_recv().unwrap().is_some() {
            break;
        }
    }
    assert!(deaf.peers().is_empty());
}

#[test]
#[allow(clippy::disallowed_methods)] // A bound on the wait, not a timing assertion.
fn the_spawned_base_polls_itself() {
    // Wall-clock pacing: only behaviour is asserted (it configures, enables, drives, stops),
    // never timing.
    let clock = tandem_hal::MonotonicClock::new();
    let mut config = CanOpenBaseConfig::default();
    // The drives are stepped by this thread on the wall clock: a loaded machine's stall must
    // not look like a lost master.
    config.consumer_heartbeat_time = 10.0;
    config.rpdo_timeout = 10.0;
    let (master_bus, mut drives) = drives_on_udp(&config);
    let mut handle = CanOpenBase::connect(master_bus, clock, &config)
        .unwrap()
        .spawn(Duration::from_millis(1))
        .unwrap();
    let began = std::time::Instant::now();
    // The drives are stepped here; the base polls on its own thread.
    let mut until = |what: &str, done: &mut dyn FnMut() -> bool| {
        while !done() {
            assert!(began.elapsed() < Duration::from_secs(60), "{what}");
            for d in &mut drives {
                d.step(clock.now()).unwrap();
            }
            std::thread::yield_now();
        }
    };
    until("operational", &mut || {
        handle.with(|b| b.session().all_operational())
    });
    handle.enable().unwrap();
    until("enabled", &mut || {
        handle.state().is_ok_and(|s| s.drive.enabled)
    });
    let twist = Twist2::new(0.2, 0.0, 0.1);
    handle.set_twist(twist).unwrap();
    until("at speed", &mut || {
        // Streamed, as a controller does: a twist left alone goes stale.
        let _ = handle.set_twist(twist);
        handle.state().is_ok_and(|s| {
            (s.twist.vx - twist.vx).abs() < 1e-3 && (s.twist.wz - twist.wz).abs() < 1e-3
        })
    });
    handle.quick_stop().unwrap();
    until("stopped", &mut || {
        handle
            .state()
            .is_ok_and(|s| s.twist.linear_speed() < 1e-6 && s.drive.quick_stop)
    });
    assert!(handle.stats().tpdos > 0);
    let mut base = handle.stop().expect("the base back");
    assert!(base.state().is_ok());
}

#[test]
fn spawning_with_no_pump_period_is_refused() {
    let bus = tandem_canopen::MemBus::new().endpoint();
    let base =
        CanOpenBase::connect(bus, ManualClock::new(), &CanOpenBaseConfig::default()).unwrap();
    let err = base.spawn(Duration::ZERO).unwrap_err();
    assert!(err.to_string().contains("pump period"), "{err}");
}
