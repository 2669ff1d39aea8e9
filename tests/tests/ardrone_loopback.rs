//! The AR.Drone driver against the emulator over loopback UDP and TCP: both on one
//! manual clock, pumped in lockstep, so watchdogs and timeouts are exact and nothing waits on
//! the wall clock.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]
#![allow(clippy::disallowed_methods)] // One test runs the driver and the emulator on the wall clock.

use core::net::{IpAddr, Ipv4Addr};
use core::time::Duration;
use std::cell::RefCell;
use std::net::UdpSocket;
use std::rc::Rc;

use tandem_ardrone::navdata::{self, ControlState, Demo, DroneStateFlags, Navdata};
use tandem_ardrone::{ArDrone, ArDroneConfig, ArDroneError, LinkPhase};
use tandem_ardrone_emulator::{ArDroneEmulator, ArDroneEmulatorConfig};
use tandem_hal::camera::yaw_of;
use tandem_hal::contract::{self, CameraOptions};
use tandem_hal::{
    CameraLimits, Clock, DroneState, DroneVelocity, ErrorKind, ErrorType, FlightState,
    FlyingCamera, ManualClock,
};

const LOCALHOST: IpAddr = IpAddr::V4(Ipv4Addr::LOCALHOST);
const STEP: Duration = Duration::from_millis(5);

struct Loopback {
    clock: ManualClock,
    emulator: ArDroneEmulator,
    drone: ArDrone<ManualClock>,
    /// While false the driver is not pumped: its process "stalls".
    driver_running: bool,
}

impl Loopback {
    fn new() -> Self {
        Self::with(|_| {})
    }

    fn with(tweak: impl FnOnce(&mut ArDroneConfig)) -> Self {
        let clock = ManualClock::new();
        let mut emulator_config = ArDroneEmulatorConfig::default();
        emulator_config.bind = LOCALHOST;
        emulator_config.at_port = 0;
        emulator_config.navdata_port = 0;
        emulator_config.video_port = 0;
        emulator_config.control_port = 0;
        let emulator = ArDroneEmulator::bind(&emulator_config, clock.now()).unwrap();
        let a = emulator.addresses();
        let mut config = ArDroneConfig::at_address(LOCALHOST);
        config.bind = LOCALHOST;
        config.at_port = a.at.port();
        config.navdata_port = a.navdata.port();
        config.video_port = a.video.port();
        config.control_port = a.control.port();
        tweak(&mut config);
        let drone = ArDrone::connect(&config, clock.clone()).unwrap();
        Loopback {
            clock,
            emulator,
            drone,
            driver_running: true,
        }
    }

    fn step(&mut self) {
        self.clock.advance(STEP);
        self.emulator.pump(self.clock.now()).unwrap();
        if self.driver_running {
            self.drone.pump();
        }
    }

    fn run(&mut self, total: Duration) {
        let steps = total.as_micros() / STEP.as_micros();
        for _ in 0..steps {
            self.step();
        }
    }

    /// Steps until `done` holds, at most `limit` of manual time; whether it held.
    fn run_until(&mut self, limit: Duration, mut done: impl FnMut(&mut Self) -> bool) -> bool {
        let steps = limit.as_micros() / STEP.as_micros();
        for _ in 0..steps {
            if done(self) {
                return true;
            }
            self.step();
        }
        done(self)
    }

    fn connected() -> Self {
        let mut l = Self::new();
        assert!(
            l.run_until(Duration::from_secs(5), |l| l.drone.phase()
                == LinkPhase::Ready),
            "not ready: {:?}",
            l.drone.stats()
        );
        l
    }

    fn flight(&mut self) -> FlightState {
        self.drone.state().unwrap().flight
    }

    fn airborne() -> Self {
        let mut l = Self::connected();
        l.drone.takeoff().unwrap();
        assert!(
            l.run_until(Duration::from_secs(10), |l| l.flight()
                == FlightState::Hovering),
            "not hovering: {:?}",
            l.drone.state()
        );
        l
    }

    /// Holds `velocity` for `time`, re-sent every step as a teleoperation loop does.
    fn fly(&mut self, velocity: DroneVelocity, time: Duration) {
        let steps = time.as_micros() / STEP.as_micros();
        for _ in 0..steps {
            self.drone.set_velocity(velocity).unwrap();
            self.step();
        }
    }
}

#[test]
fn the_handshake_configures_the_drone() {
    let mut l = Loopback::connected();
    let stats = l.drone.stats();
    assert!(stats.bootstrap_packets > 0, "{stats:?}");
    assert_eq!(stats.configs_failed, 0, "{stats:?}");
    assert!(stats.configs_acked >= 8, "{stats:?}");
    let e = &l.emulator;
    assert_eq!(e.config_value("general:navdata_demo"), Some("TRUE"));
    assert_eq!(e.config_value("control:altitude_max"), Some("10000"));
    assert_eq!(e.config_value("custom:session_id"), Some("74616e64"));
    // Keyed keys applied: the multiconfiguration ids went with them.
    assert_eq!(e.config_value("control:control_vz_max"), Some("700"));
    assert_eq!(e.stats().configs_ignored, 0, "{:?}", e.stats());
    let flags = l.drone.session().state_flags();
    assert!(flags.contains(DroneStateFlags::NAVDATA_DEMO));
    assert!(!flags.contains(DroneStateFlags::NAVDATA_BOOTSTRAP));
    assert!(!flags.contains(DroneStateFlags::COMMAND_ACK));
    let state = l.drone.state().unwrap();
    assert_eq!(state.flight, FlightState::Landed);
    assert!(state.battery > 0.9, "{state:?}");
    // Demo navdata runs at about 15 Hz.
    let before = l.drone.stats().navdata_accepted;
    l.run(Duration::from_secs(2));
    let rate = (l.drone.stats().navdata_accepted - before) as f64 / 2.0;
    assert!((12.0..=18.0).contains(&rate), "{rate} Hz");
}

#[test]
fn full_navdata_arrives_at_200_hz_with_every_option() {
    let mut l = Loopback::with(|c| c.navdata_demo = false);
    assert!(l.run_until(Duration::from_secs(5), |l| l.drone.phase()
        == LinkPhase::Ready));
    let before = l.drone.stats().navdata_accepted;
    l.run(Duration::from_secs(1));
    let rate = l.drone.stats().navdata_accepted - before;
    assert!((150..=205).contains(&rate), "{rate} packets in 1 s");
    let n = l.drone.navdata().unwrap();
    assert!(n.demo.is_some() && n.time.is_some() && n.altitude.is_some());
    assert!(!n.state.contains(DroneStateFlags::NAVDATA_DEMO));
}

#[test]
fn takeoff_velocity_hover_and_land() {
    let mut l = Loopback::airborne();
    let start = l.emulator.drone().true_pose();
    assert!(start.translation.z > 0.5, "{start:?}");
    assert!(l.emulator.state_flags().contains(DroneStateFlags::FLY));

    // Forward: the true drone moves along its heading, and so does the estimate.
    let estimate_before = l.drone.state().unwrap().pose;
    l.fly(
        DroneVelocity {
            vx: 0.5,
            ..DroneVelocity::ZERO
        },
        Duration::from_secs(3),
    );
    let moved = l.emulator.drone().true_pose().translation.vector - start.translation.vector;
    let heading = yaw_of(&start);
    let along = moved.x * heading.cos() + moved.y * heading.sin();
    let across = -moved.x * heading.sin() + moved.y * heading.cos();
    assert!(along > 0.8, "moved {moved:?}");
    assert!(across.abs() < 0.2 * along, "moved {moved:?}");
    let true_speed = l.emulator.drone().true_velocity().x;
    assert!((true_speed - 0.5).abs() < 0.1, "true vx {true_speed}");
    let estimate = l.drone.state().unwrap();
    let est_moved = estimate.pose.translation.vector - estimate_before.translation.vector;
    assert!(
        (est_moved.x - along).abs() < 0.3,
        "estimate {est_moved:?}, true {along}"
    );
    assert!((estimate.velocity.x - 0.5).abs() < 0.15, "{estimate:?}");

    // Left, up, and a counter-clockwise turn.
    let before = l.emulator.drone().true_pose();
    l.fly(
        DroneVelocity {
            vy: 0.4,
            vz: 0.3,
            ..DroneVelocity::ZERO
        },
        Duration::from_secs(2),
    );
    let after = l.emulator.drone().true_pose();
    let d = after.translation.vector - before.translation.vector;
    let left = -d.x * heading.sin() + d.y * heading.cos();
    assert!(left > 0.4, "moved {d:?}");
    assert!(d.z > 0.3, "climbed {}", d.z);
    let yaw_before = yaw_of(&after);
    l.fly(
        DroneVelocity {
            yaw_rate: 0.5,
            ..DroneVelocity::ZERO
        },
        Duration::from_secs(2),
    );
    let turned =
        tandem_hal::types::wrap_angle(yaw_of(&l.emulator.drone().true_pose()) - yaw_before);
    assert!(turned > 0.6, "turned {turned}");
    let est_rate = l.drone.state().unwrap().yaw_rate;
    assert!(
        (est_rate - 0.5).abs() < 0.15,
        "estimated yaw rate {est_rate}"
    );

    // Hover: the drone stops.
    l.drone.hover().unwrap();
    l.run(Duration::from_secs(3));
    let v = l.emulator.drone().true_velocity();
    assert!(v.norm() < 0.05, "still moving {v:?}");
    assert_eq!(l.flight(), FlightState::Hovering);

    // Land.
    l.drone.land().unwrap();
    assert!(l.run_until(Duration::from_secs(20), |l| l.flight()
        == FlightState::Landed));
    assert!(l.emulator.drone().true_pose().translation.z < 0.05);
    assert!(!l.emulator.state_flags().contains(DroneStateFlags::FLY));
}

#[test]
fn a_silent_teleoperation_loop_leaves_the_drone_hovering() {
    let mut l = Loopback::airborne();
    l.fly(
        DroneVelocity {
            vx: 0.6,
            ..DroneVelocity::ZERO
        },
        Duration::from_secs(2),
    );
    // No more set_velocity: after command_timeout the driver sends hover by itself.
    l.run(Duration::from_secs(3));
    let v = l.emulator.drone().true_velocity();
    assert!(v.norm() < 0.05, "still moving {v:?}");
}

#[test]
fn the_drone_is_recovered_after_a_pause_that_trips_its_watchdogs() {
    let mut l = Loopback::airborne();
    let reconnects = l.drone.stats().reconnects;
    l.driver_running = false;
    l.run(Duration::from_millis(100));
    assert!(
        l.emulator
            .state_flags()
            .contains(DroneStateFlags::COM_WATCHDOG)
    );
    l.run(Duration::from_millis(2500));
    assert!(
        l.emulator.stats().links_lost >= 1,
        "{:?}",
        l.emulator.stats()
    );
    assert!(l.emulator.navdata_client().is_none());
    // The stalled driver knows its state is stale.
    let stale = l.drone.state().unwrap_err();
    assert_eq!(tandem_hal::Error::kind(&stale), ErrorKind::Timeout);

    // The first round of I/O after the stall sees it, discards the old navdata waiting in the
    // socket and starts the handshake again.
    l.driver_running = true;
    l.step();
    assert_eq!(l.drone.phase(), LinkPhase::Connecting);
    assert_eq!(l.drone.stats().reconnects, reconnects + 1);
    assert!(
        l.run_until(Duration::from_secs(5), |l| l.drone.phase()
            == LinkPhase::Ready),
        "no recovery: {:?}",
        l.drone.stats()
    );
    assert_eq!(l.drone.stats().reconnects, reconnects + 1);
    assert!(!l.emulator.state_flags().contains(DroneStateFlags::COM_LOST));
    // Still in the air (it hovered meanwhile), and under control again.
    assert!(l.flight().is_airborne(), "{:?}", l.drone.state());
    let before = l.emulator.drone().true_pose();
    l.fly(
        DroneVelocity {
            vx: 0.5,
            ..DroneVelocity::ZERO
        },
        Duration::from_secs(2),
    );
    let moved =
        (l.emulator.drone().true_pose().translation.vector - before.translation.vector).norm();
    assert!(moved > 0.4, "moved {moved}");
}

#[test]
fn a_short_stall_sets_the_watchdog_bit_and_comwdg_clears_it() {
    let mut l = Loopback::connected();
    l.driver_running = false;
    l.run(Duration::from_millis(150));
    assert!(
        l.emulator
            .state_flags()
            .contains(DroneStateFlags::COM_WATCHDOG)
    );
    l.driver_running = true;
    assert!(l.run_until(Duration::from_secs(1), |l| {
        !l.emulator
            .state_flags()
            .contains(DroneStateFlags::COM_WATCHDOG)
    }));
    assert!(l.drone.stats().comwdg_sent >= 1, "{:?}", l.drone.stats());
    assert_eq!(l.emulator.stats().links_lost, 0);
}

#[test]
fn emergency_cuts_the_motors_and_its_reset_lands_the_drone() {
    let mut l = Loopback::airborne();
    l.drone.emergency().unwrap();
    assert!(l.run_until(Duration::from_secs(2), |l| l.flight()
        == FlightState::Emergency));
    assert!(
        l.emulator
            .state_flags()
            .contains(DroneStateFlags::EMERGENCY)
    );
    l.run(Duration::from_secs(3));
    assert!(
        l.emulator.drone().true_pose().translation.z < 0.05,
        "did not fall"
    );
    let refused = l.drone.takeoff().unwrap_err();
    assert_eq!(tandem_hal::Error::kind(&refused), ErrorKind::Rejected);
    // Still latched: the toggle is not repeated while the bit shows emergency.
    l.run(Duration::from_secs(2));
    assert_eq!(l.flight(), FlightState::Emergency);

    l.drone.clear_emergency().unwrap();
    assert!(l.run_until(Duration::from_secs(2), |l| l.flight()
        == FlightState::Landed));
    l.run(Duration::from_secs(2));
    assert_eq!(l.flight(), FlightState::Landed, "the toggle was repeated");
    l.drone.takeoff().unwrap();
    assert!(l.run_until(Duration::from_secs(10), |l| l.flight()
        == FlightState::Hovering));
}

fn fake_navdata(battery: u32) -> Vec<u8> {
    let navdata = Navdata {
        state: DroneStateFlags::default().with(DroneStateFlags::NAVDATA_DEMO),
        sequence: u32::MAX - 1,
        demo: Some(Demo {
            control_state: ControlState::Flying,
            battery_percent: battery,
            altitude_mm: 3000,
            ..Demo::default()
        }),
        ..Navdata::default()
    };
    let mut out = vec![0; navdata::NAVDATA_MAX_SIZE];
    let len = navdata::encode(&navdata, &mut out).unwrap();
    out.truncate(len);
    out
}

#[test]
fn navdata_from_a_foreign_address_is_ignored_and_counted() {
    let mut l = Loopback::connected();
    let target = l.drone.local_navdata_address().unwrap();
    let intruder = UdpSocket::bind((LOCALHOST, 0)).unwrap();
    intruder.send_to(&fake_navdata(7), target).unwrap();
    l.step();
    l.run(Duration::from_millis(200));
    assert_eq!(l.drone.stats().navdata_foreign, 1);
    let state = l.drone.state().unwrap();
    assert_eq!(state.flight, FlightState::Landed);
    assert!(state.battery > 0.9, "{state:?}");
    // A malformed datagram from the drone's own address would be counted as malformed; a
    // valid packet from the right address is what moves the state (the emulator's).
    assert!(l.drone.stats().navdata_accepted > 0);
}

#[test]
fn the_configuration_dump_is_read_from_the_control_port() {
    let mut l = Loopback::connected();
    l.drone.start_config_dump().unwrap();
    let mut dump = None;
    assert!(l.run_until(Duration::from_secs(3), |l| {
        dump = l.drone.take_config_dump();
        dump.is_some()
    }));
    let dump = dump.unwrap().unwrap();
    assert_eq!(dump.get("control:altitude_max"), Some("10000"));
    assert_eq!(dump.get("general:navdata_demo"), Some("TRUE"));
    assert!(dump.len() >= 10, "{} keys", dump.len());
}

#[test]
fn a_user_configuration_key_is_acknowledged_and_applied() {
    let mut l = Loopback::connected();
    l.drone.set_config("video:video_codec", "131").unwrap();
    assert!(l.run_until(
        Duration::from_secs(3),
        |l| l.drone.session().pending_configs() == 0
    ));
    assert_eq!(l.emulator.config_value("video:video_codec"), Some("131"));
    assert_eq!(l.drone.stats().configs_failed, 0);
}

/// The driver shared between the contract (which commands it) and the harness (which pumps
/// it as its I/O thread would).
struct SharedDrone(Rc<RefCell<ArDrone<ManualClock>>>);

impl ErrorType for SharedDrone {
    type Error = ArDroneError;
}

impl FlyingCamera for SharedDrone {
    fn takeoff(&mut self) -> Result<(), ArDroneError> {
        self.0.borrow_mut().takeoff()
    }
    fn land(&mut self) -> Result<(), ArDroneError> {
        self.0.borrow_mut().land()
    }
    fn hover(&mut self) -> Result<(), ArDroneError> {
        self.0.borrow_mut().hover()
    }
    fn emergency(&mut self) -> Result<(), ArDroneError> {
        self.0.borrow_mut().emergency()
    }
    fn clear_emergency(&mut self) -> Result<(), ArDroneError> {
        self.0.borrow_mut().clear_emergency()
    }
    fn set_velocity(&mut self, velocity: DroneVelocity) -> Result<(), ArDroneError> {
        self.0.borrow_mut().set_velocity(velocity)
    }
    fn state(&mut self) -> Result<DroneState, ArDroneError> {
        self.0.borrow_mut().state()
    }
    fn limits(&self) -> CameraLimits {
        self.0.borrow().limits()
    }
}

#[test]
fn the_driver_passes_the_flying_camera_contract_against_the_emulator() {
    let Loopback {
        clock,
        mut emulator,
        drone,
        ..
    } = Loopback::connected();
    let shared = Rc::new(RefCell::new(drone));
    let mut drone = SharedDrone(Rc::clone(&shared));
    let mut harness = |d: Duration| {
        let steps = (d.as_micros() / STEP.as_micros()).max(1);
        for _ in 0..steps {
            clock.advance(STEP);
            emulator.pump(clock.now()).unwrap();
            shared.borrow_mut().pump();
        }
    };
    // Demo navdata comes at 15 Hz: a harness step of 100 ms sees a new state every step.
    let options = CameraOptions {
        step: Duration::from_millis(100),
        ..CameraOptions::default()
    };
    let report = contract::flying_camera(&mut drone, &mut harness, &options)
        .unwrap_or_else(|failure| panic!("{failure}"));
    assert!(report.checks >= 8, "{report:?}");
}

/// The emulator pumped on its own thread (its manual clock running as fast as it can), so
/// that a blocking client can read from it; stopped when dropped.
struct EmulatorThread {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
    addresses: tandem_ardrone_emulator::EmulatorAddresses,
}

impl EmulatorThread {
    fn start(config: ArDroneEmulatorConfig) -> Self {
        use std::sync::atomic::Ordering;
        let clock = ManualClock::new();
        let mut emulator = ArDroneEmulator::bind(&config.ephemeral(), clock.now()).unwrap();
        let addresses = emulator.addresses();
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = std::sync::Arc::clone(&stop);
        let thread = std::thread::spawn(move || {
            while !flag.load(Ordering::Acquire) {
                clock.advance(STEP);
                emulator.pump(clock.now()).unwrap();
                std::thread::yield_now();
            }
        });
        EmulatorThread {
            stop,
            thread: Some(thread),
            addresses,
        }
    }
}

impl Drop for EmulatorThread {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Release);
        if let Some(thread) = self.thread.take() {
            thread.join().unwrap();
        }
    }
}

fn emulator_config() -> ArDroneEmulatorConfig {
    let mut config = ArDroneEmulatorConfig::default();
    config.bind = LOCALHOST;
    config
}

#[test]
fn the_video_stream_hands_out_synthetic_h264_frames() {
    let emulator = EmulatorThread::start(emulator_config());
    let mut video =
        tandem_ardrone::VideoStream::connect(emulator.addresses.video, Duration::from_secs(5))
            .unwrap();
    let mut payload = Vec::new();
    let mut numbers = Vec::new();
    let mut idr = 0;
    for _ in 0..65 {
        let header = video.read_frame(&mut payload).unwrap();
        assert_eq!(payload.len(), header.payload_size as usize);
        assert!(payload.starts_with(&[0, 0, 0, 1]), "{:02x?}", &payload[..8]);
        if header.frame_type == tandem_ardrone::pave::FrameType::Idr {
            idr += 1;
            // SPS first, then the PPS at header1_size.
            assert_eq!(payload[4] & 0x1f, 7);
            assert_eq!(payload[usize::from(header.header1_size) + 4] & 0x1f, 8);
        }
        numbers.push(header.frame_number);
    }
    assert!(numbers.windows(2).all(|w| w[1] == w[0] + 1), "{numbers:?}");
    assert!((2..=3).contains(&idr), "{idr} IDR frames in 65");
    assert_eq!(video.errors(), 0);
}

#[test]
fn the_video_stream_replays_a_capture() {
    let capture = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../drivers/ardrone/tests/fixtures/node-ar-drone_pave.bin"
    );
    let expected: Vec<(u32, usize)> =
        tandem_ardrone::pave::frames(&std::fs::read(capture).unwrap())
            .map(|f| {
                let f = f.unwrap();
                (f.header.frame_number, f.payload.len())
            })
            .collect();
    let mut config = emulator_config();
    config.video = Some(capture.into());
    let emulator = EmulatorThread::start(config);
    let mut video =
        tandem_ardrone::VideoStream::connect(emulator.addresses.video, Duration::from_secs(5))
            .unwrap();
    let mut payload = Vec::new();
    let mut got = Vec::new();
    for _ in 0..expected.len() {
        let header = video.read_frame(&mut payload).unwrap();
        got.push((header.frame_number, payload.len()));
    }
    // Sizes in capture order (the replay may start anywhere in its loop).
    let start = expected.iter().position(|e| e.1 == got[0].1).unwrap();
    let rotated: Vec<usize> = expected[start..]
        .iter()
        .chain(&expected[..start])
        .map(|e| e.1)
        .collect();
    assert_eq!(got.iter().map(|g| g.1).collect::<Vec<_>>(), rotated);
}

#[test]
fn the_driver_on_its_own_thread_flies_the_emulator_in_real_time() {
    use tandem_hal::MonotonicClock;
    let emulator = EmulatorThreadRealtime::start();
    let a = emulator.addresses;
    let mut config = ArDroneConfig::at_address(LOCALHOST);
    config.bind = LOCALHOST;
    config.at_port = a.at.port();
    config.navdata_port = a.navdata.port();
    config.control_port = a.control.port();
    let mut drone = ArDrone::connect(&config, MonotonicClock::new())
        .unwrap()
        .spawn()
        .unwrap();
    // Generous bounds: only a failure to connect or to fly fails this, never slowness.
    let wait = |drone: &mut tandem_ardrone::ArDroneHandle,
                what: &dyn Fn(&mut tandem_ardrone::ArDroneHandle) -> bool| {
        let limit = std::time::Instant::now() + Duration::from_secs(30);
        while std::time::Instant::now() < limit {
            if what(drone) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        false
    };
    assert!(
        wait(&mut drone, &|d| d.phase() == LinkPhase::Ready),
        "{:?}",
        drone.stats()
    );
    drone.takeoff().unwrap();
    assert!(wait(&mut drone, &|d| d
        .state()
        .is_ok_and(|s| s.flight == FlightState::Hovering)));
    drone.land().unwrap();
    assert!(wait(&mut drone, &|d| d
        .state()
        .is_ok_and(|s| s.flight == FlightState::Landed)));
    assert_eq!(drone.stats().configs_failed, 0);
}

/// The emulator on the wall clock, as `tandem drone emulate` runs it.
struct EmulatorThreadRealtime {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
    addresses: tandem_ardrone_emulator::EmulatorAddresses,
}

impl EmulatorThreadRealtime {
    fn start() -> Self {
        let clock = tandem_hal::MonotonicClock::new();
        let mut emulator =
            ArDroneEmulator::bind(&emulator_config().ephemeral(), clock.now()).unwrap();
        let addresses = emulator.addresses();
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = std::sync::Arc::clone(&stop);
        let thread = std::thread::spawn(move || emulator.run(&clock, &flag).unwrap());
        EmulatorThreadRealtime {
            stop,
            thread: Some(thread),
            addresses,
        }
    }
}

impl Drop for EmulatorThreadRealtime {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Release);
        if let Some(thread) = self.thread.take() {
            thread.join().unwrap();
        }
    }
}
