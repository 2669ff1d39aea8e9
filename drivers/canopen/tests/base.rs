//! The base driver against three emulated CiA 402 drives on an in-memory bus, all on one
//! manual clock: configuration by SDO, NMT start, enable through a fault reset, wheel speeds
//! that follow a twist as `WheelLayout` says, odometry, quick stop, a drive fault and its
//! recovery, a lost heartbeat, reboots, and the hal contract.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use core::time::Duration;
use std::cell::RefCell;
use std::rc::Rc;

use tandem_canopen::{
    CanOpenBase, CanOpenBaseConfig, CanOpenError, MemBus, MemEndpoint, NmtState, NodePhase,
};
use tandem_canopen_emulator::{CanOpenDriveEmulator, DriveEmulatorConfig};
use tandem_cia402::{DriveState, Scaling};
use tandem_hal::contract::{self, BaseOptions};
use tandem_hal::{
    BaseLimits, BaseState, Clock, DriveFault, Error, ErrorKind, ErrorType, ManualClock, OmniBase,
    Twist2, WheelLayout,
};

const STEP: Duration = Duration::from_millis(1);
const NODES: [u8; 3] = [1, 2, 3];

struct Rig {
    clock: ManualClock,
    base: CanOpenBase<MemEndpoint, ManualClock>,
    drives: Vec<CanOpenDriveEmulator<MemEndpoint>>,
    _hub: MemBus,
}

impl Rig {
    fn new() -> Self {
        Self::with(CanOpenBaseConfig::default())
    }

    fn with(config: CanOpenBaseConfig) -> Self {
        let hub = MemBus::new();
        let clock = ManualClock::new();
        let base = CanOpenBase::connect(hub.endpoint(), clock.clone(), &config).unwrap();
        let drives = config
            .nodes
            .iter()
            .map(|&n| {
                CanOpenDriveEmulator::bind(hub.endpoint(), DriveEmulatorConfig::new(n)).unwrap()
            })
            .collect();
        Rig {
            clock,
            base,
            drives,
            _hub: hub,
        }
    }

    /// One millisecond: the twist is renewed (a controller streams it; a twist left alone goes
    /// stale after `command_timeout`), the base polls, then every drive steps.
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

    fn run(&mut self, d: Duration) {
        for _ in 0..d.as_millis() {
            self.step();
        }
    }

    /// Steps until `done` holds; the time it took, or a panic naming `what`.
    fn until(
        &mut self,
        what: &str,
        limit: Duration,
        mut done: impl FnMut(&mut Self) -> bool,
    ) -> Duration {
        let start = self.clock.now();
        loop {
            if done(self) {
                return self.clock.now() - start;
            }
            assert!(
                self.clock.now() - start <= limit,
                "{what} not within {limit:?}"
            );
            self.step();
        }
    }

    fn state(&mut self) -> BaseState {
        self.base.state().unwrap()
    }

    fn configured(mut self) -> Self {
        self.until("all drives operational", Duration::from_millis(500), |r| {
            r.base.session().all_operational()
        });
        self
    }

    fn enabled(mut self) -> Self {
        self = self.configured();
        self.base.enable().unwrap();
        self.until("enabled", Duration::from_millis(200), |r| {
            r.state().drive.enabled
        });
        self
    }
}

fn scaling() -> Scaling {
    Scaling::from_gear(4096.0, 20.0)
}

fn layout() -> WheelLayout {
    WheelLayout::three_wheel(0.35, 0.1).unwrap()
}

#[test]
fn configures_every_drive_by_sdo_and_starts_it() {
    let mut rig = Rig::new();
    let took = rig.until("all drives operational", Duration::from_millis(500), |r| {
        r.base.session().all_operational()
    });
    assert!(took < Duration::from_millis(200), "{took:?}");
    for (wheel, d) in rig.drives.iter().enumerate() {
        let n = d.node();
        assert_eq!(n.nmt_state(), Some(NmtState::Operational));
        assert_eq!(n.mode().raw(), 9);
        assert_eq!(n.heartbeat_ms(), 50);
        assert_eq!(
            n.rpdo_mapping(1),
            Some((true, vec![0x6040_0010, 0x60FF_0020]))
        );
        assert_eq!(
            n.tpdo_mapping(1),
            Some((true, vec![0x6041_0010, 0x606C_0020]))
        );
        assert_eq!(
            n.tpdo_mapping(2),
            Some((true, vec![0x6064_0020, 0x603F_0010]))
        );
        assert_eq!(n.tpdo_transmission_type(1), Some(1));
        assert_eq!(n.tpdo_transmission_type(2), Some(1));
        assert_eq!(n.heartbeat_consumers()[0], 127 << 16 | 100);
        assert_eq!(n.abort_connection_option(), 3);
        assert_eq!(n.rpdo_event_timer(1), Some(100));
        let info = rig.base.drive(wheel).unwrap();
        assert_eq!(info.node.get(), NODES[wheel]);
        assert_eq!(info.phase, NodePhase::Operational);
        assert_eq!(
            info.device_name.as_deref(),
            Some("tandem CiA 402 drive emulator")
        );
        assert_eq!(info.configurations, 1);
        assert_eq!(info.drive_state, Some(DriveState::SwitchOnDisabled));
    }
    // Heartbeats flow and SYNC runs every 10 ms.
    rig.run(Duration::from_millis(200));
    let info = rig.base.drive(0).unwrap();
    assert_eq!(info.nmt, Some(NmtState::Operational));
    let stats = rig.base.stats();
    assert!(stats.tpdos >= 2 * 3 * 19, "{stats:?}");
    assert_eq!(stats.configuration_failures, 0);
    let syncs = rig.drives[0].node().stats().syncs;
    assert!((20..=22).contains(&syncs), "{syncs}");
    let state = rig.state();
    assert!(!state.drive.enabled);
    assert_eq!(state.drive.fault, None);
    assert_eq!(state.wheels.len(), 3);
}

#[test]
fn enable_walks_the_drives_to_operation_enabled_and_disable_back() {
    let mut rig = Rig::new().configured();
    rig.base.enable().unwrap();
    let took = rig.until("enabled", Duration::from_millis(200), |r| {
        r.state().drive.enabled
    });
    // Shutdown, switch on, enable operation: three SYNC cycles, plus the TPDO's way back.
    assert!(took <= Duration::from_millis(50), "{took:?}");
    for d in &rig.drives {
        assert_eq!(d.node().drive_state(), DriveState::OperationEnabled);
        assert_eq!(d.node().controlword(), 0x000F);
    }
    rig.base.disable().unwrap();
    assert!(!rig.state().drive.enabled, "disabling is not enabled");
    rig.until("disabled", Duration::from_millis(200), |r| {
        r.drives
            .iter()
            .all(|d| d.node().drive_state() == DriveState::SwitchOnDisabled)
    });
    assert_eq!(
        rig.base
            .set_twist(Twist2::new(0.1, 0.0, 0.0))
            .unwrap_err()
            .kind(),
        ErrorKind::Rejected
    );
}

#[test]
fn enable_resets_a_fault_first() {
    let mut rig = Rig::new().configured();
    rig.drives[2].node_mut().inject_fault(0x7500);
    rig.run(Duration::from_millis(30));
    let state = rig.state();
    assert_eq!(
        state.drive.fault,
        Some(DriveFault {
            wheel: 2,
            code: 0x7500
        })
    );
    assert_eq!(state.wheels.as_slice()[2].fault_code, Some(0x7500));
    assert_eq!(state.wheels.as_slice()[0].fault_code, None);
    rig.base.enable().unwrap();
    rig.until("enabled", Duration::from_millis(200), |r| {
        r.state().drive.enabled
    });
    assert_eq!(rig.state().drive.fault, None);
    assert_eq!(rig.base.drive(2).unwrap().fault_resets, 1);
    assert_eq!(rig.base.drive(0).unwrap().fault_resets, 0);
    assert_eq!(rig.drives[2].node().error_code(), 0);
}

#[test]
fn wheel_speeds_follow_a_twist_as_the_layout_says() {
    let mut rig = Rig::new().enabled();
    let twist = Twist2::new(0.3, -0.2, 0.5);
    rig.base.set_twist(twist).unwrap();
    rig.run(Duration::from_millis(800));
    let mut speeds = [0.0; 3];
    layout().wheel_speeds(&twist, &mut speeds);
    let scaling = scaling();
    for (d, speed) in rig.drives.iter().zip(speeds) {
        let expected = scaling.rad_s_to_counts(speed);
        assert_eq!(d.node().target_velocity(), expected);
        assert!(
            (d.node().velocity() - f64::from(expected)).abs() < 1e-6,
            "{} vs {expected}",
            d.node().velocity()
        );
    }
    let state = rig.state();
    for (w, speed) in state.wheels.as_slice().iter().zip(speeds) {
        assert!(
            (w.velocity - speed).abs() < 1e-3,
            "{} vs {speed}",
            w.velocity
        );
    }
    assert!(
        (state.twist.vx - twist.vx).abs() < 1e-4,
        "{:?}",
        state.twist
    );
    assert!(
        (state.twist.vy - twist.vy).abs() < 1e-4,
        "{:?}",
        state.twist
    );
    assert!(
        (state.twist.wz - twist.wz).abs() < 1e-4,
        "{:?}",
        state.twist
    );
    assert_eq!(state.commanded, twist);
}

#[test]
fn the_ramp_keeps_the_measured_twist_within_the_acceleration_limit() {
    let mut rig = Rig::new().enabled();
    rig.base.set_twist(Twist2::new(0.8, 0.0, 0.0)).unwrap();
    let mut last = rig.state().twist.vx;
    let mut peak_step: f64 = 0.0;
    for _ in 0..1200 {
        rig.step();
        let vx = rig.state().twist.vx;
        peak_step = peak_step.max(vx - last);
        last = vx;
    }
    assert!((last - 0.8).abs() < 1e-3, "{last}");
    // 1 m/s^2 at a 10 ms cycle: 0.01 m/s per cycle at most (plus quantisation).
    assert!(peak_step <= 0.0105, "{peak_step}");
}

#[test]
fn odometry_integrates_the_measured_twist() {
    let mut rig = Rig::new().enabled();
    let start = rig.state();
    rig.base.set_twist(Twist2::new(0.2, 0.0, 0.0)).unwrap();
    rig.run(Duration::from_millis(2000));
    rig.base.set_twist(Twist2::ZERO).unwrap();
    rig.run(Duration::from_millis(500));
    let end = rig.state();
    // 2 s at 0.2 m/s, less the ramps' halves (0.2 s each at 1 m/s^2) which cancel: ~0.4 m.
    let dx = end.odometry.x - start.odometry.x;
    assert!((dx - 0.4).abs() < 0.01, "{dx}");
    assert!(
        end.odometry.y.abs() < 1e-3 && end.odometry.theta.abs() < 1e-3,
        "{:?}",
        end.odometry
    );
    assert!(end.stamp > start.stamp);

    // A quarter turn in place: 0.5 rad/s for pi seconds plus the ramps.
    let before: Vec<f64> = rig
        .state()
        .wheels
        .as_slice()
        .iter()
        .map(|w| w.position)
        .collect();
    rig.base.set_twist(Twist2::new(0.0, 0.0, 0.5)).unwrap();
    rig.run(Duration::from_millis(3142));
    rig.base.set_twist(Twist2::ZERO).unwrap();
    rig.run(Duration::from_millis(600));
    let turned = rig.state().odometry;
    assert!(
        (turned.theta - core::f64::consts::FRAC_PI_2).abs() < 0.02,
        "{turned:?}"
    );
    assert!((turned.x - end.odometry.x).abs() < 1e-3, "{turned:?}");
    // Wheel positions: a pure rotation turns every wheel the same way.
    // pi/2 of base rotation turns each wheel by pi/2 * 0.35 / 0.1 rad.
    let w = rig.state().wheels;
    for (now, was) in w.as_slice().iter().zip(before) {
        let turned = now.position - was;
        assert!(
            (turned - core::f64::consts::FRAC_PI_2 * 3.5).abs() < 0.07,
            "{turned}"
        );
    }
}

#[test]
fn quick_stop_brakes_every_drive_and_latches() {
    let mut rig = Rig::new().enabled();
    rig.base.set_twist(Twist2::new(0.5, 0.0, 0.0)).unwrap();
    rig.run(Duration::from_millis(800));
    rig.base.quick_stop().unwrap();
    let took = rig.until("at rest", Duration::from_millis(1000), |r| {
        let t = r.state().twist;
        t.linear_speed() < 1e-6 && t.wz.abs() < 1e-6
    });
    // 2 m/s^2 at the rims from 0.5 m/s (wheel 0 is slower): about 0.25 s, plus a cycle.
    assert!(took <= Duration::from_millis(300), "{took:?}");
    for d in &rig.drives {
        assert_eq!(d.node().drive_state(), DriveState::QuickStopActive);
    }
    let state = rig.state();
    assert!(state.drive.quick_stop && !state.drive.enabled);
    assert_eq!(state.commanded, Twist2::ZERO);
    let refused = rig.base.set_twist(Twist2::new(0.1, 0.0, 0.0)).unwrap_err();
    assert!(
        matches!(refused, CanOpenError::NotReady { .. }),
        "{refused}"
    );
    rig.base.set_twist(Twist2::ZERO).unwrap();
    rig.base.quick_stop().unwrap();
    rig.base.enable().unwrap();
    rig.until("enabled again", Duration::from_millis(200), |r| {
        let d = r.state().drive;
        d.enabled && !d.quick_stop
    });
    rig.base.set_twist(Twist2::new(0.1, 0.0, 0.0)).unwrap();
}

#[test]
fn a_drive_fault_holds_the_base_until_enable_resets_it() {
    let mut rig = Rig::new().enabled();
    rig.base.set_twist(Twist2::new(0.3, 0.1, 0.0)).unwrap();
    rig.run(Duration::from_millis(600));
    rig.drives[1].node_mut().inject_fault(0x2310);
    rig.until("fault reported", Duration::from_millis(30), |r| {
        r.state().drive.fault.is_some()
    });
    let state = rig.state();
    assert_eq!(
        state.drive.fault,
        Some(DriveFault {
            wheel: 1,
            code: 0x2310
        })
    );
    assert!(!state.drive.enabled);
    assert_eq!(state.commanded, Twist2::ZERO);
    assert_eq!(rig.base.drive(1).unwrap().last_emcy.unwrap().code, 0x2310);
    let refused = rig.base.set_twist(Twist2::new(0.1, 0.0, 0.0)).unwrap_err();
    assert_eq!(refused.kind(), ErrorKind::Rejected);
    // The base stops; the faulted drive stays in fault (no reset without enable).
    rig.run(Duration::from_millis(1000));
    let state = rig.state();
    assert!(state.twist.linear_speed() < 1e-6, "{:?}", state.twist);
    assert_eq!(rig.drives[1].node().drive_state(), DriveState::Fault);
    assert_eq!(rig.base.drive(1).unwrap().fault_resets, 0);
    for i in [0, 2] {
        assert_eq!(
            rig.drives[i].node().drive_state(),
            DriveState::OperationEnabled
        );
        assert_eq!(rig.drives[i].node().target_velocity(), 0);
    }
    // enable: fault reset, then the sequence.
    rig.base.enable().unwrap();
    rig.until("enabled after the fault", Duration::from_millis(200), |r| {
        r.state().drive.enabled
    });
    assert_eq!(rig.state().drive.fault, None);
    assert_eq!(rig.base.drive(1).unwrap().fault_resets, 1);
    assert_eq!(rig.base.drive(1).unwrap().last_emcy.unwrap().code, 0);
    rig.base.set_twist(Twist2::new(0.1, 0.0, 0.0)).unwrap();
    rig.run(Duration::from_millis(500));
    assert!((rig.state().twist.vx - 0.1).abs() < 1e-3);
}

#[test]
fn a_silent_drive_is_disconnected_within_the_heartbeat_timeout() {
    let mut rig = Rig::new().enabled();
    rig.base.set_twist(Twist2::new(0.2, 0.0, 0.0)).unwrap();
    rig.run(Duration::from_millis(300));
    // Align on a heartbeat of node 3, then stop it.
    let beats = rig.drives[2].node().stats().heartbeats;
    rig.until("a heartbeat", Duration::from_millis(60), |r| {
        r.drives[2].node().stats().heartbeats > beats
    });
    rig.step();
    let silent_from = rig.clock.now();
    rig.drives[2].node_mut().pause_heartbeat(true);
    let took = rig.until("lost", Duration::from_millis(300), |r| {
        r.base.state().is_err()
    });
    let err = rig.base.state().unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Disconnected);
    assert!(
        matches!(err, CanOpenError::NodeLost { wheel: 2, .. }),
        "{err}"
    );
    // Lost after the 150 ms timeout since the last heartbeat, and not before.
    let since_last = rig.clock.now() - silent_from;
    assert!(
        (Duration::from_millis(150)..=Duration::from_millis(153)).contains(&since_last),
        "{since_last:?} ({took:?})"
    );
    assert_eq!(rig.base.drive(2).unwrap().phase, NodePhase::Lost);
    assert_eq!(
        rig.base.enable().unwrap_err().kind(),
        ErrorKind::Disconnected
    );
    assert_eq!(
        rig.base.quick_stop().unwrap_err().kind(),
        ErrorKind::Disconnected
    );
    // The heartbeat comes back: the drive is operational again, and enable resumes.
    rig.drives[2].node_mut().pause_heartbeat(false);
    rig.until("back", Duration::from_millis(100), |r| {
        r.base.state().is_ok()
    });
    rig.base.enable().unwrap();
    rig.until("enabled again", Duration::from_millis(300), |r| {
        r.state().drive.enabled
    });
    assert_eq!(rig.base.stats().nodes_lost, 1);
}

#[test]
fn a_rebooted_drive_is_configured_again() {
    let mut rig = Rig::new().enabled();
    rig.drives[0].node_mut().power_cycle();
    rig.until("reconfigured", Duration::from_millis(300), |r| {
        r.base.drive(0).unwrap().configurations == 2 && r.base.session().all_operational()
    });
    assert_eq!(rig.drives[0].node().mode().raw(), 9);
    assert!(!rig.state().drive.enabled, "held until enable");
    rig.base.enable().unwrap();
    rig.until("enabled", Duration::from_millis(200), |r| {
        r.state().drive.enabled
    });
    assert_eq!(rig.base.stats().boot_ups, 4);
}

#[test]
fn a_missing_drive_fails_its_configuration_and_is_retried() {
    let mut config = CanOpenBaseConfig::default();
    config.nodes = vec![1, 2, 3];
    let mut rig = Rig::with(config);
    rig.drives[1].node_mut().set_offline(true);
    rig.run(Duration::from_millis(150));
    let err = rig.base.state().unwrap_err();
    assert!(
        matches!(
            err,
            CanOpenError::Configuration {
                wheel: 1,
                step: "read 0x1000 device type",
                ..
            }
        ),
        "{err}"
    );
    // The master retries the configuration by itself: late, not gone.
    assert_eq!(err.kind(), ErrorKind::Timeout);
    rig.drives[1].node_mut().set_offline(false);
    rig.until(
        "retried and operational",
        Duration::from_millis(1500),
        |r| r.base.session().all_operational(),
    );
    assert_eq!(rig.base.drive(1).unwrap().configurations, 2);
}

#[test]
fn bad_configurations_name_the_key() {
    type Breakage = fn(&mut CanOpenBaseConfig);
    let cases: [(Breakage, &str); 8] = [
        (|c| c.nodes = vec![1, 2], "nodes"),
        (|c| c.nodes = vec![1, 2, 200], "nodes[2]"),
        (|c| c.nodes = vec![1, 2, 1], "nodes[2]"),
        (|c| c.gear_ratio = 0.0, "gear_ratio"),
        (|c| c.sync_period = -1.0, "sync_period"),
        (|c| c.heartbeat_timeout = 0.05, "heartbeat_timeout"),
        (|c| c.heartbeat_period = 0.0005, "heartbeat_period"),
        (|c| c.invert = vec![true], "invert"),
    ];
    for (breakage, key) in cases {
        let mut config = CanOpenBaseConfig::default();
        breakage(&mut config);
        let err = config.validate().unwrap_err();
        assert_eq!(err.key, key, "{err}");
    }
    let mut config = CanOpenBaseConfig::default();
    config.wheel_radius = -0.1;
    assert_eq!(config.validate().unwrap_err().key, "wheel_radius");
    let parsed: CanOpenBaseConfig =
        toml::from_str("nodes = [4, 5, 6, 7]\nsync_period = 0.005").unwrap();
    assert!(parsed.validate().is_ok());
    assert!(toml::from_str::<CanOpenBaseConfig>("node = [1]").is_err());
}

#[test]
fn the_keys_of_the_masters_watch_are_checked() {
    type Breakage = fn(&mut CanOpenBaseConfig);
    let cases: [(Breakage, &str); 7] = [
        (|c| c.master_node = 0, "master_node"),
        (|c| c.master_node = 2, "master_node"),
        (
            |c| c.master_heartbeat_period = 0.0205,
            "master_heartbeat_period",
        ),
        (
            |c| c.consumer_heartbeat_time = 0.02,
            "consumer_heartbeat_time",
        ),
        (
            |c| c.consumer_heartbeat_time = 70.0,
            "consumer_heartbeat_time",
        ),
        (|c| c.rpdo_timeout = 0.01, "rpdo_timeout"),
        (|c| c.rpdo_timeout = -1.0, "rpdo_timeout"),
    ];
    for (breakage, key) in cases {
        let mut config = CanOpenBaseConfig::default();
        breakage(&mut config);
        let err = config.validate().unwrap_err();
        assert_eq!(err.key, key, "{err}");
    }
    // A rig file without the keys keeps loading, with the defaults.
    let parsed: CanOpenBaseConfig = toml::from_str("nodes = [1, 2, 3]").unwrap();
    assert_eq!(parsed.master_node, 127);
    assert_eq!(parsed.master_heartbeat_period, 0.02);
    assert_eq!(parsed.consumer_heartbeat_time, 0.1);
    assert_eq!(parsed.rpdo_timeout, 0.1);
    let parsed: CanOpenBaseConfig = toml::from_str(
        "master_node = 100
consumer_heartbeat_time = 0.25",
    )
    .unwrap();
    assert!(parsed.validate().is_ok());
}

/// The base shared between the contract (which commands it) and the harness (which polls
/// it and steps the drives).
struct SharedBase(Rc<RefCell<CanOpenBase<MemEndpoint, ManualClock>>>);

impl ErrorType for SharedBase {
    type Error = CanOpenError;
}

impl OmniBase for SharedBase {
    fn set_twist(&mut self, twist: Twist2) -> Result<(), CanOpenError> {
        self.0.borrow_mut().set_twist(twist)
    }
    fn state(&mut self) -> Result<BaseState, CanOpenError> {
        self.0.borrow_mut().state()
    }
    fn enable(&mut self) -> Result<(), CanOpenError> {
        self.0.borrow_mut().enable()
    }
    fn disable(&mut self) -> Result<(), CanOpenError> {
        self.0.borrow_mut().disable()
    }
    fn quick_stop(&mut self) -> Result<(), CanOpenError> {
        self.0.borrow_mut().quick_stop()
    }
    fn limits(&self) -> BaseLimits {
        self.0.borrow().limits()
    }
}

#[test]
fn the_base_passes_the_hal_contract_against_emulated_drives() {
    let Rig {
        clock,
        base,
        mut drives,
        _hub,
    } = Rig::new();
    let shared = Rc::new(RefCell::new(base));
    let mut base = SharedBase(Rc::clone(&shared));
    let mut harness = |d: Duration| {
        for _ in 0..d.as_millis().max(1) {
            clock.advance(STEP);
            shared.borrow_mut().pump().unwrap();
            let now = clock.now();
            for drive in &mut drives {
                drive.step(now).unwrap();
            }
        }
    };
    let report = contract::omni_base(&mut base, &mut harness, &BaseOptions::default())
        .unwrap_or_else(|failure| panic!("{failure}"));
    assert!(report.checks >= 7, "{report:?}");
}

#[test]
fn a_fault_that_does_not_reset_is_reported_by_enable() {
    let mut rig = Rig::new().enabled();
    rig.drives[0].node_mut().set_fault_persistent(true);
    rig.drives[0].node_mut().inject_fault(0x4310);
    rig.run(Duration::from_millis(50));
    let state = rig.state();
    assert_eq!(
        state.drive.fault,
        Some(DriveFault {
            wheel: 0,
            code: 0x4310
        })
    );
    assert_eq!(rig.base.drive(0).unwrap().fault_resets, 0, "held: no reset");
    // enable resets it, every second cycle, and it stays in fault.
    rig.base.enable().unwrap();
    rig.run(Duration::from_millis(100));
    assert!(rig.base.drive(0).unwrap().fault_resets >= 3);
    assert!(!rig.state().drive.enabled);
    let err = rig.base.enable().unwrap_err();
    assert!(
        matches!(
            err,
            CanOpenError::FaultNotReset {
                wheel: 0,
                code: 0x4310,
                ..
            }
        ),
        "{err}"
    );
    assert_eq!(err.kind(), ErrorKind::Fault);
    // Once the cause is gone, enable succeeds.
    rig.drives[0].node_mut().set_fault_persistent(false);
    rig.until("enabled", Duration::from_millis(200), |r| {
        r.state().drive.enabled
    });
}

#[test]
fn a_failing_bus_is_reported() {
    let hub = MemBus::new();
    let clock = ManualClock::new();
    let endpoint = hub.endpoint();
    let mut base =
        CanOpenBase::connect(endpoint, clock.clone(), &CanOpenBaseConfig::default()).unwrap();
    base.pump().unwrap();
    base.bus().set_unplugged(true);
    clock.advance(STEP);
    let err = base.pump().unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Disconnected);
    assert!(
        matches!(
            err,
            CanOpenError::Bus {
                operation: "receiving",
                ..
            }
        ),
        "{err}"
    );
    assert_eq!(base.state().unwrap_err().kind(), ErrorKind::Disconnected);
    base.bus().set_unplugged(false);
    clock.advance(STEP);
    base.pump().unwrap();
    assert!(base.state().is_ok());
}

#[test]
fn drivers_and_emulators_cross_threads() {
    const fn check<T: Send>() {}
    check::<CanOpenBase<MemEndpoint, ManualClock>>();
    check::<CanOpenBase<tandem_canopen::UdpBus, tandem_hal::MonotonicClock>>();
    check::<CanOpenBase<tandem_canopen::SocketCanBus, tandem_hal::MonotonicClock>>();
    check::<CanOpenDriveEmulator<MemEndpoint>>();
    check::<CanOpenError>();
    const fn check_sync<T: Sync>() {}
    check_sync::<CanOpenError>();
}

#[test]
fn user_sdo_transfers_run_beside_the_cycle() {
    let mut rig = Rig::new().enabled();
    rig.base.set_twist(Twist2::new(0.1, 0.0, 0.0)).unwrap();
    rig.base.sdo_upload(1, 0x1008, 0).unwrap();
    assert!(rig.base.sdo_upload(1, 0x1000, 0).is_err(), "one at a time");
    rig.until("name read", Duration::from_millis(50), |r| {
        r.base.session().stats().cycles > 0 && {
            if let Some(result) = r.base.take_sdo_result(1) {
                assert_eq!(result.unwrap().data(), b"tandem CiA 402 drive emulator");
                true
            } else {
                false
            }
        }
    });
    let blob: Vec<u8> = (0..30).collect();
    rig.base.sdo_download(2, 0x2000, 0, &blob).unwrap();
    rig.until("written", Duration::from_millis(50), |r| {
        r.base.take_sdo_result(2).is_some()
    });
    rig.base.sdo_upload(2, 0x2000, 0).unwrap();
    let mut read = None;
    rig.until("read back", Duration::from_millis(50), |r| {
        read = r.base.take_sdo_result(2);
        read.is_some()
    });
    assert_eq!(read.unwrap().unwrap().data(), blob);
    rig.base.sdo_upload(0, 0x5555, 0).unwrap();
    let mut aborted = None;
    rig.until("aborted", Duration::from_millis(50), |r| {
        aborted = r.base.take_sdo_result(0);
        aborted.is_some()
    });
    assert_eq!(
        aborted.unwrap().unwrap_err().abort_code(),
        Some(tandem_canopen::SdoAbortCode::NoObject)
    );
    assert!(rig.state().drive.enabled, "the cycle went on");
    assert!(rig.base.sdo_upload(7, 0x1000, 0).is_err());
}
