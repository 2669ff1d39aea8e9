//! The emergency stop on the lockstep runtime: every device's stop output in the very cycle
//! that first sees the panel's E-stop, and a quick stop the base refused sent again until it
//! is accepted.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

mod common;

use std::sync::Arc;
use std::sync::atomic::{AtomicU32, Ordering};

use common::Rig;
use tandem_controller::config::ControllerConfig;
use tandem_controller::runtime::{Devices, OperatorPanel, Runtime};
use tandem_controller::supervisor::{EStopDroneAction, Mode, Transition};
use tandem_controller::teleop::{BaseCommand, DroneCommand, TeleopOutputs};
use tandem_hal::{BaseLimits, BaseState, ErrorType, MonoTime, OmniBase, Twist2, Vector3};
use tandem_sim::{SimError, SimOmniBase};

/// Engages the rig, flies the drone and moves the stylus so that every output is live, then
/// runs `tandem_controller::runtime::Runtime::run_observed` with the panel's E-stop set from
/// the pacer (between two cycles, as the key or serial thread would). Returns the outputs of
/// the last cycle before the E-stop and of the first cycle after it.
fn outputs_around_an_estop(config: ControllerConfig) -> (Rig, TeleopOutputs, TeleopOutputs) {
    let mut rig = Rig::with_config(41, config);
    assert_eq!(rig.engage().mode, Mode::Engaged);
    rig.run(6000);
    let mut drone = rig.drone.clone();
    assert!(
        tandem_hal::FlyingCamera::state(&mut drone)
            .unwrap()
            .flight
            .is_airborne()
    );
    // The stylus out of the bubble: the base drives and the stylus feels the boundary force.
    rig.hold(|s| s.position = Vector3::new(-0.07, 0.0, 0.0));
    rig.run(300);

    let panel = OperatorPanel::new();
    let mut seen: Vec<TeleopOutputs> = Vec::new();
    let mut waits = 0u32;
    {
        let Rig { world, runtime, .. } = &mut rig;
        let mut pacer = |deadline: MonoTime| {
            waits += 1;
            if waits == 20 {
                panel.set_estop(true);
            }
            if waits == 25 {
                panel.request_stop();
            }
            world.step(deadline.saturating_duration_since(world.now()));
        };
        runtime.run_observed(&mut pacer, &panel, None, |runtime| {
            seen.push(*runtime.last_outputs().unwrap());
        });
    }
    assert_eq!(seen.len(), 25);
    let (before, after) = (seen[19], seen[20]);
    (rig, before, after)
}

#[test]
fn the_cycle_after_the_panel_estop_stops_every_device() {
    let (mut rig, before, after) = outputs_around_an_estop(ControllerConfig::default());
    assert_eq!(before.mode, Mode::Engaged);
    assert!(matches!(before.base, BaseCommand::Twist(t) if t.linear_speed() > 0.0));
    assert!(before.force.norm() > 0.0, "{:?}", before.force);
    assert!(matches!(before.drone, DroneCommand::Velocity(_)));

    assert_eq!(after.mode, Mode::EStop);
    assert_eq!(after.diagnostics.transition, Transition::EStop);
    assert_eq!(after.base, BaseCommand::QuickStop);
    assert!(after.arm.is_some());
    assert_eq!(after.arm, before.arm, "the arm holds its last position");
    assert_eq!(after.drone, DroneCommand::Hover);
    assert_eq!(after.force, Vector3::zeros());
    // The base took the quick stop in that cycle.
    assert_eq!(rig.runtime.stats().command_errors, [0; 4]);
    rig.world.step(rig.dt);
    let state = rig.base.state().unwrap();
    assert!(state.drive.quick_stop, "{:?}", state.drive);
}

#[test]
fn the_cycle_after_the_panel_estop_lands_the_drone_when_configured_to() {
    let mut config = ControllerConfig::default();
    config.supervisor.estop_drone = EStopDroneAction::Land;
    let (_rig, before, after) = outputs_around_an_estop(config);
    assert_eq!(before.mode, Mode::Engaged);
    assert_eq!(after.mode, Mode::EStop);
    assert_eq!(after.base, BaseCommand::QuickStop);
    assert_eq!(after.arm, before.arm);
    assert_eq!(after.drone, DroneCommand::Land);
    assert_eq!(after.force, Vector3::zeros());
}

/// The simulated base, whose quick stop fails (`Disconnected`, as a lost frame does) the first
/// `failures` times it is asked for.
#[derive(Clone)]
struct RefusingBase {
    inner: SimOmniBase,
    failures: Arc<AtomicU32>,
    quick_stops: Arc<AtomicU32>,
}

impl ErrorType for RefusingBase {
    type Error = SimError;
}

impl OmniBase for RefusingBase {
    fn set_twist(&mut self, twist: Twist2) -> Result<(), SimError> {
        self.inner.set_twist(twist)
    }
    fn state(&mut self) -> Result<BaseState, SimError> {
        self.inner.state()
    }
    fn enable(&mut self) -> Result<(), SimError> {
        self.inner.enable()
    }
    fn disable(&mut self) -> Result<(), SimError> {
        self.inner.disable()
    }
    fn quick_stop(&mut self) -> Result<(), SimError> {
        self.quick_stops.fetch_add(1, Ordering::SeqCst);
        let refused = self
            .failures
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| n.checked_sub(1))
            .is_ok();
        if refused {
            return Err(SimError::Disconnected {
                device: "refusing base",
            });
        }
        self.inner.quick_stop()
    }
    fn limits(&self) -> BaseLimits {
        self.inner.limits()
    }
}

#[test]
fn a_refused_quick_stop_is_sent_again_every_cycle_until_accepted() {
    const FAILURES: u32 = 3;
    let rig = Rig::new(42);
    let failures = Arc::new(AtomicU32::new(FAILURES));
    let quick_stops = Arc::new(AtomicU32::new(0));
    let base = RefusingBase {
        inner: rig.base.clone(),
        failures: Arc::clone(&failures),
        quick_stops: Arc::clone(&quick_stops),
    };
    let devices = Devices {
        haptic: rig.haptic.clone(),
        base,
        arm: rig.arm.clone(),
        drone: rig.drone.clone(),
    };
    let mut world = rig.world;
    let mut runtime =
        Runtime::new(ControllerConfig::default(), devices, world.clock().clone()).unwrap();
    runtime.start().unwrap();
    for _ in 0..100 {
        world.step(rig.dt);
        runtime.cycle(false, false);
    }
    assert_eq!(quick_stops.load(Ordering::SeqCst), 0);

    for cycle in 1..=FAILURES + 5 {
        world.step(rig.dt);
        let out = *runtime.cycle(true, false);
        assert_eq!(out.mode, Mode::EStop, "cycle {cycle}");
        assert_eq!(out.base, BaseCommand::QuickStop, "cycle {cycle}");
        // One call per cycle while refused; the accepted one is the last.
        assert_eq!(
            quick_stops.load(Ordering::SeqCst),
            cycle.min(FAILURES + 1),
            "cycle {cycle}"
        );
    }
    assert_eq!(failures.load(Ordering::SeqCst), 0);
    assert_eq!(
        runtime.stats().command_errors,
        [0, u64::from(FAILURES), 0, 0]
    );
    let mut base = rig.base.clone();
    world.step(rig.dt);
    assert!(base.state().unwrap().drive.quick_stop);
    // The refusals reached the supervisor as command errors of the base, and the E-stop stays
    // latched through them.
    assert_eq!(runtime.last_outputs().unwrap().mode, Mode::EStop);

    // Reset, engage-free: the next E-stop is a new edge and quick-stops again.
    world.step(rig.dt);
    assert_eq!(runtime.cycle(false, true).mode, Mode::Disengaged);
    world.step(rig.dt);
    runtime.cycle(true, false);
    assert_eq!(quick_stops.load(Ordering::SeqCst), FAILURES + 2);
}

#[test]
fn an_estop_asserted_with_the_stop_request_is_latched_before_the_loop_returns() {
    let mut rig = Rig::new(43);
    rig.run(100);
    let panel = OperatorPanel::new();
    let mut waits = 0u32;
    {
        let Rig { world, runtime, .. } = &mut rig;
        let mut pacer = |deadline: MonoTime| {
            waits += 1;
            if waits == 10 {
                panel.set_estop(true);
                panel.request_stop();
            }
            world.step(deadline.saturating_duration_since(world.now()));
        };
        runtime.run(&mut pacer, &panel, None);
    }
    assert_eq!(rig.runtime.stats().cycles, 100 + 11);
    let last = rig.runtime.last_outputs().unwrap();
    assert_eq!(last.mode, Mode::EStop);
    assert_eq!(last.base, BaseCommand::QuickStop);
    rig.world.step(rig.dt);
    assert!(rig.base.state().unwrap().drive.quick_stop);
}

#[test]
fn a_reset_after_an_estop_enables_the_base_again_and_the_operator_can_engage() {
    let mut rig = Rig::new(44);
    assert_eq!(rig.engage().mode, Mode::Engaged);
    rig.run(200);
    assert_eq!(rig.cycle_with(true, false).mode, Mode::EStop);
    rig.run(50);
    rig.world.step(rig.dt);
    assert!(rig.base.state().unwrap().drive.quick_stop);

    // The deadman released, the E-stop released, then the reset.
    rig.hold(|s| s.deadman = false);
    rig.run(5);
    assert_eq!(rig.cycle_with(false, true).mode, Mode::Disengaged);
    // The simulated drives take their enable time, as CiA 402 drives walk their state machine.
    rig.run(1000);
    let drive = rig.base.state().unwrap().drive;
    assert!(drive.enabled && !drive.quick_stop, "{drive:?}");
    assert_eq!(rig.engage().mode, Mode::Engaged);
}
