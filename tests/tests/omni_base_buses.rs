#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]
//! One behaviour suite for the omni base on both field buses: the EtherCAT base on the
//! in-process emulated chain and the CANopen base on emulated drives over an in-memory bus,
//! each on its own manual clock, stepped one millisecond at a time. Both run the drive-train
//! core, so the same twist must give the same wheel motion, the same motion the same odometry,
//! and `disable` the same controlled stop (`docs/protocols/cia402.md` §2.5).

use core::time::Duration;
use std::sync::Arc;

use parking_lot::Mutex;
use tandem_canopen::{CanOpenBase, CanOpenBaseConfig, MemBus, MemEndpoint};
use tandem_canopen_emulator::{CanOpenDriveEmulator, DriveEmulatorConfig};
use tandem_cia402::{DriveState, Scaling};
use tandem_ethercat::{EthercatBase, EthercatBaseConfig, Transport};
use tandem_ethercat_emulator::{EmulatedChain, InProcessLink};
use tandem_hal::{BaseState, Clock, ManualClock, OmniBase, Twist2, WheelLayout};

const STEP: Duration = Duration::from_millis(1);
/// The base's linear acceleration limit in both default configurations, m/s^2.
const ACCELERATION: f64 = 1.0;

/// What an emulated drive shows: its state, the controlword and target it last received, its
/// speed (increments/s).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Emulated {
    state: DriveState,
    controlword: u16,
    target: i32,
    velocity: f64,
}

/// A base on one bus with its emulated drives and its manual clock.
trait Bus: Sized {
    const NAME: &'static str;
    /// Connected, configured, drives not yet enabled.
    fn new() -> Self;
    /// One millisecond: the clock advances, the base and the drives run.
    fn step(&mut self);
    fn base(&mut self) -> &mut dyn OmniBaseDyn;
    fn emulated(&self) -> Vec<Emulated>;

    fn run(&mut self, d: Duration) {
        for _ in 0..d.as_millis() {
            self.step();
        }
    }

    fn state(&mut self) -> BaseState {
        self.base().state_dyn()
    }

    fn enabled(mut self) -> Self {
        self.base().enable_dyn();
        for _ in 0..500 {
            if self.state().drive.enabled {
                return self;
            }
            self.step();
        }
        panic!("{}: not enabled within 0.5 s", Self::NAME);
    }
}

/// Sends the commanded twist again, as a controller streams it every cycle: a twist left alone
/// for `command_timeout` goes stale and the base ramps to rest.
fn renew_twist(base: &mut impl OmniBase) {
    if let Ok(state) = base.state() {
        let _ = base.set_twist(state.commanded);
    }
}

/// The `OmniBase` calls the suite makes, without the bus's error type.
trait OmniBaseDyn {
    fn state_dyn(&mut self) -> BaseState;
    fn set_twist_dyn(&mut self, twist: Twist2);
    fn enable_dyn(&mut self);
    fn disable_dyn(&mut self);
}

impl<B: OmniBase> OmniBaseDyn for B {
    fn state_dyn(&mut self) -> BaseState {
        self.state().unwrap()
    }
    fn set_twist_dyn(&mut self, twist: Twist2) {
        self.set_twist(twist).unwrap();
    }
    fn enable_dyn(&mut self) {
        self.enable().unwrap();
    }
    fn disable_dyn(&mut self) {
        self.disable().unwrap();
    }
}

struct Ethercat {
    clock: ManualClock,
    chain: Arc<Mutex<EmulatedChain>>,
    base: EthercatBase<ManualClock>,
}

impl Bus for Ethercat {
    const NAME: &'static str = "EtherCAT";

    fn new() -> Self {
        let clock = ManualClock::new();
        let chain = Arc::new(Mutex::new(EmulatedChain::csv_drives(3)));
        let transport = {
            let chain = Arc::clone(&chain);
            let clock = clock.clone();
            Transport::custom(move |tx, rx| {
                InProcessLink::spawn(tx, rx, chain, clock).map(|link| Box::new(link) as _)
            })
        };
        let mut config = EthercatBaseConfig::default();
        config.interface = "in-process".to_string();
        config.pdu_timeout = 1.0;
        config.state_timeout = 10.0;
        config.mailbox_timeout = 2.0;
        config.dc_sync_iterations = 50;
        let base = EthercatBase::connect(transport, clock.clone(), &config).unwrap();
        let mut bus = Ethercat { clock, chain, base };
        bus.run(Duration::from_millis(5));
        bus
    }

    fn step(&mut self) {
        renew_twist(&mut self.base);
        self.clock.advance(STEP);
        self.base.cycle().unwrap();
    }

    fn base(&mut self) -> &mut dyn OmniBaseDyn {
        &mut self.base
    }

    fn emulated(&self) -> Vec<Emulated> {
        let chain = self.chain.lock();
        (0..chain.len())
            .map(|i| {
                let d = chain.drive(i).unwrap();
                Emulated {
                    state: d.state(),
                    controlword: d.controlword(),
                    target: d.target_velocity(),
                    velocity: d.velocity(),
                }
            })
            .collect()
    }
}

struct CanOpen {
    clock: ManualClock,
    base: CanOpenBase<MemEndpoint, ManualClock>,
    drives: Vec<CanOpenDriveEmulator<MemEndpoint>>,
    _hub: MemBus,
}

impl Bus for CanOpen {
    const NAME: &'static str = "CANopen";

    fn new() -> Self {
        let config = CanOpenBaseConfig::default();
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
        let mut bus = CanOpen {
            clock,
            base,
            drives,
            _hub: hub,
        };
        for _ in 0..500 {
            if bus.base.session().all_operational() {
                // One more SYNC cycle, so that every drive's TPDOs have reached the core.
                bus.run(Duration::from_millis(20));
                return bus;
            }
            bus.step();
        }
        panic!("CANopen: drives not operational within 0.5 s");
    }

    fn step(&mut self) {
        renew_twist(&mut self.base);
        self.clock.advance(STEP);
        self.base.pump().unwrap();
        let now = self.clock.now();
        for d in &mut self.drives {
            d.step(now).unwrap();
        }
    }

    fn base(&mut self) -> &mut dyn OmniBaseDyn {
        &mut self.base
    }

    fn emulated(&self) -> Vec<Emulated> {
        self.drives
            .iter()
            .map(|d| {
                let n = d.node();
                Emulated {
                    state: n.drive_state(),
                    controlword: n.controlword(),
                    target: n.target_velocity(),
                    velocity: n.velocity(),
                }
            })
            .collect()
    }
}

fn scaling() -> Scaling {
    Scaling::from_gear(4096.0, 20.0)
}

fn layout() -> WheelLayout {
    WheelLayout::three_wheel(0.35, 0.1).unwrap()
}

/// Wheel positions, rad, from the state.
fn positions(state: &BaseState) -> Vec<f64> {
    state.wheels.as_slice().iter().map(|w| w.position).collect()
}

fn positions_start_at_zero<B: Bus>() {
    let mut bus = B::new().enabled();
    let state = bus.state();
    assert_eq!(state.wheels.len(), 3);
    assert_eq!(positions(&state), vec![0.0; 3], "{}", B::NAME);
    assert_eq!(state.odometry.x, 0.0);
}

/// After a twist held for a second: the wheel targets the layout gives, followed by the
/// drives; the measured twist is the command. Returns the targets.
fn same_wheel_motion<B: Bus>() -> Vec<i32> {
    let mut bus = B::new().enabled();
    let twist = Twist2::new(0.3, -0.2, 0.5);
    bus.base().set_twist_dyn(twist);
    bus.run(Duration::from_millis(1000));
    let mut speeds = [0.0; 3];
    layout().wheel_speeds(&twist, &mut speeds);
    let emulated = bus.emulated();
    for (d, speed) in emulated.iter().zip(speeds) {
        let expected = scaling().rad_s_to_counts(speed);
        assert_eq!(d.target, expected, "{}", B::NAME);
        assert!(
            (d.velocity - f64::from(expected)).abs() < 1.0,
            "{}: {d:?}",
            B::NAME
        );
    }
    let state = bus.state();
    for (w, speed) in state.wheels.as_slice().iter().zip(speeds) {
        assert!((w.velocity - speed).abs() < 1e-3, "{}: {w:?}", B::NAME);
    }
    let t = state.twist;
    assert!((t.vx - twist.vx).abs() < 1e-3, "{}: {t:?}", B::NAME);
    assert!((t.vy - twist.vy).abs() < 1e-3, "{}: {t:?}", B::NAME);
    assert!((t.wz - twist.wz).abs() < 1e-3, "{}: {t:?}", B::NAME);
    emulated.iter().map(|d| d.target).collect()
}

/// A straight run and a quarter turn in place; returns the odometry and the wheel positions
/// after each.
fn same_odometry<B: Bus>() -> Vec<f64> {
    let mut bus = B::new().enabled();
    bus.base().set_twist_dyn(Twist2::new(0.2, 0.0, 0.0));
    bus.run(Duration::from_millis(1000));
    bus.base().set_twist_dyn(Twist2::ZERO);
    bus.run(Duration::from_millis(500));
    let straight = bus.state();
    // 1 s at 0.2 m/s; the ramps' halves (0.2 s each at 1 m/s^2) cancel.
    let p = straight.odometry;
    assert!((p.x - 0.2).abs() < 3e-3, "{}: {p:?}", B::NAME);
    assert!(
        p.y.abs() < 1e-3 && p.theta.abs() < 1e-3,
        "{}: {p:?}",
        B::NAME
    );
    // Forward motion leaves the first wheel still and turns the others opposite ways.
    let w = positions(&straight);
    assert!(w[0].abs() < 1e-3, "{}: {w:?}", B::NAME);
    assert!((w[1] + w[2]).abs() < 1e-3, "{}: {w:?}", B::NAME);

    bus.base().set_twist_dyn(Twist2::new(0.0, 0.0, 0.5));
    bus.run(Duration::from_millis(3142));
    bus.base().set_twist_dyn(Twist2::ZERO);
    bus.run(Duration::from_millis(600));
    let turned = bus.state();
    let q = turned.odometry;
    assert!(
        (q.theta - core::f64::consts::FRAC_PI_2).abs() < 0.01,
        "{}: {q:?}",
        B::NAME
    );
    assert!((q.x - p.x).abs() < 1e-3, "{}: {q:?}", B::NAME);
    // pi/2 of base rotation turns each wheel by pi/2 * 0.35 / 0.1 rad.
    for (now, was) in positions(&turned).iter().zip(&w) {
        let d = now - was;
        assert!(
            (d - core::f64::consts::FRAC_PI_2 * 3.5).abs() < 0.04,
            "{}: {d}",
            B::NAME
        );
    }
    let mut out = vec![p.x, p.y, p.theta, q.x, q.y, q.theta];
    out.extend(positions(&turned));
    out
}

/// `disable` from 0.5 m/s: the measured speed falls at the base's deceleration while the
/// drives stay in operation, then every drive is quick-stopped, then switched off. Returns
/// how long the speed took to fall below 1 mm/s.
fn same_disable_ramp<B: Bus>() -> Duration {
    let mut bus = B::new().enabled();
    let v0 = 0.5;
    bus.base().set_twist_dyn(Twist2::new(v0, 0.0, 0.0));
    bus.run(Duration::from_millis(1500));
    bus.base().disable_dyn();
    let mut at_rest = None;
    let mut quick_stop_at = None;
    let mut elapsed = Duration::ZERO;
    while elapsed < Duration::from_secs(3) {
        bus.step();
        elapsed += STEP;
        let state = bus.state();
        assert!(
            !state.drive.enabled,
            "{}: disabling is not enabled",
            B::NAME
        );
        let vx = state.twist.vx;
        // Never faster than the deceleration (one 10 ms CANopen cycle of slack), never a jump.
        let floor = v0 - ACCELERATION * (elapsed.as_secs_f64() + 0.02);
        assert!(vx >= floor - 1e-3, "{}: {vx} at {elapsed:?}", B::NAME);
        let emulated = bus.emulated();
        if vx > 0.05 {
            for d in &emulated {
                assert_eq!(d.state, DriveState::OperationEnabled, "{}", B::NAME);
            }
        }
        if at_rest.is_none() && vx.abs() < 1e-3 {
            at_rest = Some(elapsed);
        }
        if quick_stop_at.is_none() && emulated.iter().all(|d| d.controlword == 0x0002) {
            quick_stop_at = Some(elapsed);
            assert!(at_rest.is_some(), "{}: quick stop before rest", B::NAME);
        }
        if quick_stop_at.is_some()
            && emulated
                .iter()
                .all(|d| d.state == DriveState::SwitchOnDisabled)
        {
            break;
        }
    }
    let at_rest = at_rest.unwrap_or_else(|| panic!("{}: never at rest", B::NAME));
    assert!(quick_stop_at.is_some(), "{}: no quick stop", B::NAME);
    for d in bus.emulated() {
        assert_eq!(d.state, DriveState::SwitchOnDisabled, "{}: {d:?}", B::NAME);
    }
    let status = bus.state().drive;
    assert!(
        !status.enabled && !status.quick_stop,
        "{}: {status:?}",
        B::NAME
    );
    // 0.5 m/s at 1 m/s^2: 0.5 s, plus the bus's latency.
    let ramp = Duration::from_secs_f64(v0 / ACCELERATION);
    assert!(
        at_rest >= ramp - Duration::from_millis(10) && at_rest <= ramp + Duration::from_millis(40),
        "{}: at rest after {at_rest:?}",
        B::NAME
    );
    at_rest
}

macro_rules! suite {
    ($name:ident, $bus:ty) => {
        mod $name {
            use super::*;

            #[test]
            fn wheel_positions_start_at_zero() {
                positions_start_at_zero::<$bus>();
            }

            #[test]
            fn a_twist_moves_the_wheels_as_the_layout_says() {
                same_wheel_motion::<$bus>();
            }

            #[test]
            fn odometry_follows_the_encoders_travel() {
                same_odometry::<$bus>();
            }

            #[test]
            fn disable_ramps_then_quick_stops_then_switches_off() {
                same_disable_ramp::<$bus>();
            }
        }
    };
}

suite!(ethercat, Ethercat);
suite!(canopen, CanOpen);

#[test]
fn both_buses_move_the_same_and_count_the_same() {
    assert_eq!(
        same_wheel_motion::<Ethercat>(),
        same_wheel_motion::<CanOpen>()
    );
    let (e, c) = (same_odometry::<Ethercat>(), same_odometry::<CanOpen>());
    for (a, b) in e.iter().zip(&c) {
        assert!((a - b).abs() < 5e-3, "EtherCAT {e:?} vs CANopen {c:?}");
    }
    let (e, c) = (
        same_disable_ramp::<Ethercat>(),
        same_disable_ramp::<CanOpen>(),
    );
    let gap = e.abs_diff(c);
    assert!(
        gap <= Duration::from_millis(30),
        "EtherCAT {e:?} vs CANopen {c:?}"
    );
}
