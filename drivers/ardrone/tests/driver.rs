//! The driver on real sockets, against a drone played by two plain UDP sockets on loopback: what
//! goes out on the AT port when navdata or commands go wrong, and what a navdata flood does.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use core::net::{IpAddr, Ipv4Addr, SocketAddr};
use core::time::Duration;
use std::net::UdpSocket;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use tandem_ardrone::at::{self, AtCommand};
use tandem_ardrone::navdata::{self, ControlState, Demo, DroneStateFlags, Navdata};
use tandem_ardrone::{ArDrone, ArDroneConfig, MAX_DATAGRAMS_PER_PUMP};
use tandem_hal::{DroneVelocity, FlyingCamera, ManualClock, MonotonicClock};

const LOOPBACK: IpAddr = IpAddr::V4(Ipv4Addr::LOCALHOST);
/// How long any wait on the other side of a socket may take before the test fails.
const DEADLINE: Duration = Duration::from_secs(20);
const TICK: Duration = Duration::from_millis(30);

fn packet(sequence: u32, demo: Option<Demo>) -> Vec<u8> {
    let navdata = Navdata {
        state: DroneStateFlags::FLY.with(DroneStateFlags::NAVDATA_DEMO),
        sequence,
        demo,
        ..Navdata::default()
    };
    let mut out = vec![0; navdata::NAVDATA_MAX_SIZE];
    let len = navdata::encode(&navdata, &mut out).unwrap();
    out.truncate(len);
    out
}

fn flying(vx_mm_s: f32) -> Demo {
    Demo {
        control_state: ControlState::Flying,
        battery_percent: 80,
        altitude_mm: 2000,
        vx_mm_s,
        ..Demo::default()
    }
}

/// The drone: its AT port and its navdata port, each a plain socket.
struct FakeDrone {
    at: UdpSocket,
    navdata: UdpSocket,
    /// Where the driver's navdata socket is, learnt from its wake-up.
    driver: Option<SocketAddr>,
}

impl FakeDrone {
    fn new() -> Self {
        let at = UdpSocket::bind((LOOPBACK, 0)).unwrap();
        let navdata = UdpSocket::bind((LOOPBACK, 0)).unwrap();
        for socket in [&at, &navdata] {
            socket.set_read_timeout(Some(DEADLINE)).unwrap();
        }
        FakeDrone {
            at,
            navdata,
            driver: None,
        }
    }

    fn config(&self) -> ArDroneConfig {
        let mut config = ArDroneConfig::at_address(LOOPBACK);
        config.bind = LOOPBACK;
        config.at_port = self.at.local_addr().unwrap().port();
        config.navdata_port = self.navdata.local_addr().unwrap().port();
        config
    }

    fn await_wakeup(&mut self) {
        let mut buffer = [0u8; 64];
        let (len, from) = self.navdata.recv_from(&mut buffer).expect("a wake-up");
        assert_eq!(&buffer[..len], &1i32.to_le_bytes());
        self.driver = Some(from);
    }

    fn send(&self, bytes: &[u8]) {
        self.navdata.send_to(bytes, self.driver.unwrap()).unwrap();
    }

    /// The next AT datagram, as text.
    fn at_datagram(&self) -> String {
        let mut buffer = [0u8; 2048];
        let (len, _) = self.at.recv_from(&mut buffer).expect("an AT datagram");
        String::from_utf8(buffer[..len].to_vec()).unwrap()
    }

    /// The PCMD of the next AT datagram: its flags and whether every value is finite.
    fn pcmd(&self) -> (i32, bool) {
        let datagram = self.at_datagram();
        at::parse(datagram.as_bytes())
            .filter_map(Result::ok)
            .find_map(|(_, command)| match command {
                AtCommand::Pcmd { flags, .. } => Some((flags.0, command.floats_finite())),
                _ => None,
            })
            .unwrap_or_else(|| panic!("no PCMD in {datagram:?}"))
    }
}

/// Pumps `drone` until `done` holds: the datagram on its way through loopback.
#[allow(clippy::disallowed_methods)] // A bound on the wait, not a timing assertion.
fn pump_until(
    drone: &mut ArDrone<ManualClock>,
    mut done: impl FnMut(&ArDrone<ManualClock>) -> bool,
) {
    let start = Instant::now();
    while !done(drone) {
        assert!(start.elapsed() < DEADLINE, "{:?}", drone.stats());
        drone.pump();
        std::thread::yield_now();
    }
}

/// A driver on a manual clock, its navdata flowing from `fake`, the drone flying: the first AT
/// datagram (before any navdata) already read.
fn flying_driver(fake: &mut FakeDrone) -> (ArDrone<ManualClock>, ManualClock) {
    let clock = ManualClock::new();
    let mut drone = ArDrone::connect(&fake.config(), clock.clone()).unwrap();
    drone.pump();
    fake.await_wakeup();
    fake.at_datagram();
    fake.send(&packet(1, Some(flying(0.0))));
    pump_until(&mut drone, |d| d.stats().navdata_accepted == 1);
    (drone, clock)
}

#[test]
fn a_refused_velocity_goes_out_as_a_hover_on_the_wire() {
    let mut fake = FakeDrone::new();
    let (mut drone, clock) = flying_driver(&mut fake);
    let forward = DroneVelocity {
        vx: 1.0,
        ..DroneVelocity::ZERO
    };
    drone.set_velocity(forward).unwrap();
    clock.advance(TICK);
    drone.pump();
    assert_eq!(fake.pcmd(), (1, true));
    let nan = DroneVelocity {
        vx: f64::NAN,
        ..DroneVelocity::ZERO
    };
    assert!(drone.set_velocity(nan).is_err());
    clock.advance(TICK);
    drone.pump();
    assert_eq!(fake.pcmd(), (0, true), "the hover, not the last command");
}

#[test]
fn a_nan_in_navdata_is_dropped_and_the_pcmd_stream_goes_on() {
    let mut fake = FakeDrone::new();
    let (mut drone, clock) = flying_driver(&mut fake);
    let forward = DroneVelocity {
        vx: 1.0,
        ..DroneVelocity::ZERO
    };
    drone.set_velocity(forward).unwrap();
    clock.advance(TICK);
    drone.pump();
    assert_eq!(fake.pcmd(), (1, true));
    let before = drone.state().unwrap();
    // A valid checksum around a NaN velocity.
    fake.send(&packet(2, Some(flying(f32::NAN))));
    pump_until(&mut drone, |d| d.stats().navdata_malformed == 1);
    assert_eq!(drone.state().unwrap().velocity, before.velocity);
    drone.set_velocity(forward).unwrap();
    for _ in 0..3 {
        clock.advance(TICK);
        drone.pump();
        assert_eq!(fake.pcmd(), (1, true), "a finite PCMD in every datagram");
    }
    // The next sound packet is taken as usual.
    fake.send(&packet(3, Some(flying(800.0))));
    pump_until(&mut drone, |d| d.stats().navdata_accepted == 2);
    assert!((drone.state().unwrap().velocity.x - 0.8).abs() < 1e-6);
}

#[test]
fn one_pump_takes_a_bounded_number_of_datagrams_and_still_sends() {
    let mut fake = FakeDrone::new();
    let (mut drone, clock) = flying_driver(&mut fake);
    // More than one pump takes, small enough for the socket's receive buffer.
    let queued = MAX_DATAGRAMS_PER_PUMP as u32 + 32;
    for seq in 0..queued {
        fake.send(&packet(2 + seq, None));
    }
    clock.advance(TICK);
    drone.pump();
    assert_eq!(
        drone.stats().navdata_accepted,
        1 + MAX_DATAGRAMS_PER_PUMP as u64
    );
    assert!(fake.pcmd().1, "the AT datagram went out in the same pump");
    pump_until(&mut drone, |d| {
        d.stats().navdata_accepted == 1 + u64::from(queued)
    });
}

/// A valid packet of the largest size the drone sends: the demo option, then an option of a
/// tag the decoder skips, padding it to 4096 bytes (the most work per datagram for the driver).
fn largest_packet(sequence: u32) -> Vec<u8> {
    let mut p = packet(sequence, Some(flying(0.0)));
    p.truncate(p.len() - navdata::CHECKSUM_LEN);
    let size = navdata::NAVDATA_MAX_SIZE - p.len() - navdata::CHECKSUM_LEN;
    p.extend_from_slice(&0x7777u16.to_le_bytes());
    p.extend_from_slice(&(size as u16).to_le_bytes());
    p.extend((0..size - 4).map(|i| i as u8));
    let sum = navdata::checksum(&p);
    p.extend_from_slice(&navdata::CHECKSUM_TAG.to_le_bytes());
    p.extend_from_slice(&8u16.to_le_bytes());
    p.extend_from_slice(&sum.to_le_bytes());
    assert_eq!(p.len(), navdata::NAVDATA_MAX_SIZE);
    p
}

/// Navdata from the drone's own address as fast as three threads can send it, at a driver on
/// its I/O thread: the AT stream keeps coming.
#[test]
fn a_navdata_flood_does_not_starve_the_at_stream() {
    let mut fake = FakeDrone::new();
    let drone = ArDrone::connect(&fake.config(), MonotonicClock::new())
        .unwrap()
        .spawn()
        .unwrap();
    fake.await_wakeup();
    let stop = Arc::new(AtomicBool::new(false));
    let flooders: Vec<_> = (0..3u32)
        .map(|k| {
            let socket = fake.navdata.try_clone().unwrap();
            let to = fake.driver.unwrap();
            let stop = Arc::clone(&stop);
            // Made before the flood starts, so that sending is all the threads do.
            let packets: Vec<Vec<u8>> = (0..64).map(|i| largest_packet(1 + k * 64 + i)).collect();
            std::thread::spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    for p in &packets {
                        // The kernel drops what the driver's buffer cannot hold.
                        let _ = socket.send_to(p, to);
                    }
                }
            })
        })
        .collect();
    // What the driver sent before the flood is not evidence: drop it, then wait for more,
    // each with a deadline (a starved driver holds its lock, so only the socket is asked).
    fake.at.set_nonblocking(true).unwrap();
    while fake.at.recv_from(&mut [0u8; 2048]).is_ok() {}
    fake.at.set_nonblocking(false).unwrap();
    fake.at
        .set_read_timeout(Some(Duration::from_secs(2)))
        .unwrap();
    let mut arrived = 0;
    while arrived < 20 && fake.at.recv_from(&mut [0u8; 2048]).is_ok() {
        arrived += 1;
    }
    stop.store(true, Ordering::Relaxed);
    for flooder in flooders {
        flooder.join().unwrap();
    }
    let stats = drone.stats();
    assert_eq!(
        arrived, 20,
        "the AT stream stopped under the flood: {stats:?}"
    );
    assert!(stats.navdata_accepted > 1, "{stats:?}");
}

/// The I/O thread waits on the driver's own clock: on a manual clock it sends one AT datagram
/// per 30 ms the clock is moved, however long the moves take in real time, and it handles
/// navdata as it arrives, the socket left non-blocking for the driver (`pump` through the
/// handle returns).
#[test]
#[allow(clippy::disallowed_methods)] // A bound on the wait, not a timing assertion.
fn the_io_thread_keeps_to_the_drivers_clock_and_handles_navdata() {
    let mut fake = FakeDrone::new();
    let clock = ManualClock::new();
    let drone = ArDrone::connect(&fake.config(), clock.clone())
        .unwrap()
        .spawn()
        .unwrap();
    fake.await_wakeup();
    fake.at_datagram();
    for k in 1..=10u64 {
        clock.advance(TICK);
        fake.at_datagram();
        assert_eq!(drone.stats().at_datagrams, 1 + k);
    }
    for sequence in 1..=5u32 {
        fake.send(&packet(sequence, Some(flying(0.0))));
        let start = Instant::now();
        while drone.stats().navdata_accepted < u64::from(sequence) {
            assert!(start.elapsed() < DEADLINE, "{:?}", drone.stats());
            std::thread::yield_now();
        }
    }
    drone.with(|d| d.pump());
    assert_eq!(drone.stats().navdata_accepted, 5);
}
