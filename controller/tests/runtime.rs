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
