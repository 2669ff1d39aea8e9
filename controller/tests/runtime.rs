//! The runtime's fixed-rate loop, paced in lockstep by a simulated world, and its operator
//! panel.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

mod common;

use std::time::Duration;

use common::Rig;
use tandem_controller::runtime::{OperatorPanel, Pacer, SleepPacer};
use tandem_controller::supervisor::Mode;
use tandem_controller::teleop::BaseCommand;
use tandem_hal::{Clock, MonoTime, MonotonicClock, OmniBase, Twist2, Vector3};

#[test]
fn run_keeps_absolute_deadlines_and_stops_in_hold() {
    let Rig {
        mut world,
        mut runtime,
        stylus,
        base,
        ..
    } = Rig::new(31);
    let panel = OperatorPanel::new();
    let start = world.now();
    let mut calls = 0u32;
    {
        let mut pacer = |deadline: MonoTime| {
            calls += 1;
            if calls == 50 {
                let mut s = stylus.lock().unwrap();
                s.deadman = true;
                s.position = Vector3::new(-0.07, 0.0, 0.0);
            }
            // A stalled cycle: the pacer overshoots one deadline by 5 ms.
            let overshoot = if calls == 300 {
                Duration::from_millis(5)
            } else {
                Duration::ZERO
            };
            world.step(deadline.saturating_duration_since(world.now()) + overshoot);
        };
        runtime.run(&mut pacer, &panel, Some(1000));
    }
    let stats = *runtime.stats();
    assert_eq!(stats.cycles, 1000);
    // Deadlines are absolute: the stall did not shift the ones after it, and the five it
    // overran were skipped, not run back to back.
    assert_eq!(
        world.now().saturating_duration_since(start),
        Duration::from_millis(1005)
    );
    assert_eq!(stats.skipped_deadlines, 5);
    assert_eq!(stats.late_cycles, 1);
    assert_eq!(stats.max_interval, Duration::from_millis(6));
    assert_eq!(stats.read_errors, [0; 4]);
    assert_eq!(stats.command_errors, [0; 4]);
    let last = runtime.last_outputs().unwrap();
    assert_eq!(last.mode, Mode::Engaged);
    assert!(matches!(last.base, BaseCommand::Twist(t) if t.linear_speed() > 0.0));
    // The loop ends with every device told to hold.
    let mut base = base;
    assert_eq!(base.state().unwrap().commanded, Twist2::ZERO);
}

#[test]
fn the_panel_stops_the_loop_and_asserts_the_emergency_stop() {
    let Rig {
        mut world,
        mut runtime,
        ..
    } = Rig::new(32);
    let panel = OperatorPanel::new();
    let mut n = 0;
    {
        let mut pacer = |deadline: MonoTime| {
            n += 1;
            match n {
                100 => panel.set_estop(true),
                200 => panel.request_stop(),
                _ => {}
            }
            world.step(deadline.saturating_duration_since(world.now()));
        };
        runtime.run(&mut pacer, &panel, None);
    }
    assert_eq!(runtime.stats().cycles, 200);
    assert!(panel.estop() && panel.stop_requested());
    assert_eq!(runtime.last_outputs().unwrap().mode, Mode::EStop);
    assert_eq!(runtime.last_outputs().unwrap().base, BaseCommand::QuickStop);
    // Released and reset from the panel: back to Disengaged.
    panel.set_estop(false);
    panel.request_reset();
    world.step(Duration::from_millis(1));
    let out = runtime.cycle(panel.estop(), true);
    assert_eq!(out.mode, Mode::Disengaged);
}

#[test]
fn the_sleep_pacer_returns_at_or_after_the_deadline() {
    let clock = MonotonicClock::new();
    let mut pacer = SleepPacer::new(clock);
    let deadline = clock.now() + Duration::from_millis(2);
    pacer.wait_until(deadline);
    assert!(clock.now() >= deadline);
    // A deadline in the past returns at once (no sleep, no panic).
    pacer.wait_until(MonoTime::ZERO);
}

/// A haptic driver with its own error type, to bind beside the simulated devices: the runtime
/// needs no common error type, only each error's kind.
struct FlakyHaptic {
    inner: Box<dyn tandem_hal::HapticDevice<Error = tandem_sim::SimError>>,
    fail: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

#[derive(Debug, thiserror::Error)]
#[error("flaky haptic timed out")]
struct FlakyError;

impl tandem_hal::Error for FlakyError {
    fn kind(&self) -> tandem_hal::ErrorKind {
        tandem_hal::ErrorKind::Timeout
    }
}

impl tandem_hal::ErrorType for FlakyHaptic {
    type Error = FlakyError;
}

impl tandem_hal::HapticDevice for FlakyHaptic {
    fn sample(&mut self) -> Result<tandem_hal::HapticSample, FlakyError> {
        if self.fail.load(std::sync::atomic::Ordering::SeqCst) {
            return Err(FlakyError);
        }
        self.inner.sample().map_err(|_| FlakyError)
    }
    fn set_force(&mut self, force: Vector3<f64>) -> Result<(), FlakyError> {
        self.inner.set_force(force).map_err(|_| FlakyError)
    }
    fn info(&self) -> tandem_hal::HapticInfo {
        self.inner.info()
    }
}

#[test]
fn devices_with_different_error_types_bind_as_trait_objects() {
    use tandem_controller::config::ControllerConfig;
    use tandem_controller::runtime::{Devices, Runtime};
    use tandem_controller::supervisor::{FaultCause, Link};
    use tandem_hal::{ErrorKind, FlyingCamera, JointArm};
    use tandem_sim::SimError;

    let rig = Rig::new(33);
    let fail = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let devices = Devices {
        haptic: FlakyHaptic {
            inner: Box::new(rig.haptic.clone()),
            fail: fail.clone(),
        },
        base: Box::new(rig.base.clone()) as Box<dyn OmniBase<Error = SimError>>,
        arm: Box::new(rig.arm.clone()) as Box<dyn JointArm<7, Error = SimError>>,
        drone: Box::new(rig.drone.clone()) as Box<dyn FlyingCamera<Error = SimError>>,
    };
    let mut world = rig.world;
    let mut runtime =
        Runtime::new(ControllerConfig::default(), devices, world.clock().clone()).unwrap();
    runtime.start().unwrap();
    rig.stylus.lock().unwrap().deadman = true;
    for _ in 0..100 {
        world.step(rig.dt);
        runtime.cycle(false, false);
    }
    // The deadman was held from the start, before the base was enabled: release and press.
    rig.stylus.lock().unwrap().deadman = false;
    world.step(rig.dt);
    runtime.cycle(false, false);
    rig.stylus.lock().unwrap().deadman = true;
    world.step(rig.dt);
    assert_eq!(runtime.cycle(false, false).mode, Mode::Engaged);
    fail.store(true, std::sync::atomic::Ordering::SeqCst);
    world.step(rig.dt);
    let out = runtime.cycle(false, false);
    assert_eq!(out.mode, Mode::Fault);
    assert_eq!(
        out.diagnostics.fault,
        Some(FaultCause::ReadFailed {
            link: Link::Haptic,
            kind: ErrorKind::Timeout
        })
    );
    assert_eq!(runtime.stats().read_errors, [1, 0, 0, 0]);
}
