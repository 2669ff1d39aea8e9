#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]
//! The drive-train core without a bus: CiA 402 state machines and wheel models stand in for
//! the drives.

mod common;

use core::time::Duration;

use common::{PERIOD, Rig, train};
use tandem_cia402::{DriveState, DriveStateMachine};
use tandem_drivetrain::{
    BaseGoal, DriveCommand, DriveInput, DriveTrainCore, MAX_FAULT_RESETS, Refused,
};
use tandem_hal::{Error as _, ErrorKind, Twist2};

#[test]
fn enable_resets_a_power_on_fault_once_and_walks_every_drive_to_operation() {
    let mut rig = Rig::new();
    rig.drives[2] = DriveStateMachine::in_state(DriveState::Fault);
    let rig = rig.enabled();
    for d in &rig.drives {
        assert_eq!(d.state(), DriveState::OperationEnabled);
    }
    assert_eq!(rig.core.drive(2).unwrap().fault_resets, 1);
    assert_eq!(rig.core.drive(0).unwrap().fault_resets, 0);
    assert!(rig.core.drive_status().fault.is_none());
}

#[test]
fn a_twist_becomes_wheel_speeds_through_the_layout_after_the_ramp() {
    let mut rig = Rig::new().enabled();
    let twist = Twist2::new(0.3, -0.2, 0.5);
    rig.core.set_twist(twist).unwrap();
    rig.run(1000);
    let t = train();
    let mut speeds = [0.0; 3];
    t.layout.wheel_speeds(&twist, &mut speeds);
    for (i, speed) in speeds.iter().enumerate() {
        assert_eq!(
            rig.core.command(i).unwrap().target_velocity,
            t.scaling.rad_s_to_counts(*speed)
        );
    }
    let state = rig.core.state();
    assert!(
        (state.twist.vx - twist.vx).abs() < 1e-3,
        "{:?}",
        state.twist
    );
    assert!(
        (state.twist.vy - twist.vy).abs() < 1e-3,
        "{:?}",
        state.twist
    );
    assert!(
        (state.twist.wz - twist.wz).abs() < 1e-3,
        "{:?}",
        state.twist
    );
    assert_eq!(state.commanded, twist);
}

#[test]
fn the_setpoint_ramps_at_the_acceleration_limit() {
    let mut rig = Rig::new().enabled();
    rig.core.set_twist(Twist2::new(0.5, 0.0, 0.0)).unwrap();
    let mut last = 0.0;
    for _ in 0..600 {
        rig.cycle();
        let vx = rig.core.setpoint().vx;
        assert!(
            vx - last <= 1.0 * PERIOD.as_secs_f64() + 1e-12,
            "{last} -> {vx}"
        );
        last = vx;
    }
    assert_eq!(rig.core.setpoint().vx, 0.5);
}

#[test]
fn odometry_integrates_the_encoders_travel() {
    let mut rig = Rig::new().enabled();
    rig.core.set_twist(Twist2::new(0.2, 0.0, 0.0)).unwrap();
    rig.run(1000);
    rig.core.set_twist(Twist2::ZERO).unwrap();
    rig.run(500);
    let p = rig.core.state().odometry;
    // 1 s at 0.2 m/s; the ramps' halves (0.2 s each at 1 m/s^2) cancel.
    assert!((p.x - 0.2).abs() < 2e-3, "{p:?}");
    assert!(p.y.abs() < 1e-4 && p.theta.abs() < 1e-4, "{p:?}");
}

#[test]
fn wheel_positions_start_at_zero_and_count_through_the_counter_wrap() {
    let mut rig = Rig::new();
    for w in &mut rig.wheels {
        w.position = f64::from(i32::MAX) - 1000.0;
    }
    let mut rig = rig.enabled();
    let before = rig.core.state();
    for w in before.wheels.as_slice() {
        assert_eq!(w.position, 0.0);
    }
    rig.core.set_twist(Twist2::new(0.0, 0.0, 0.5)).unwrap();
    rig.run(2000);
    rig.core.set_twist(Twist2::ZERO).unwrap();
    rig.run(500);
    let after = rig.core.state();
    let t = train();
    for (i, w) in after.wheels.as_slice().iter().enumerate() {
        assert!(rig.wheels[i].position_counts() < 0, "wrapped");
        let travelled = rig.wheels[i].position - (f64::from(i32::MAX) - 1000.0);
        let expected = t.scaling.counts_to_rad(travelled.round() as i64);
        assert!((w.position - expected).abs() < 1e-3, "{w:?} vs {expected}");
        assert!(w.position > 1.0);
    }
    // 0.5 rad/s for 2 s less the ramp's 0.125 s * 0.5 / 2 each way, which cancel: 1 rad.
    assert!(
        (after.odometry.theta - 1.0).abs() < 1e-2,
        "{:?}",
        after.odometry
    );
}

#[test]
fn disable_ramps_to_rest_at_the_deceleration_then_quick_stops_then_disables() {
    let mut rig = Rig::new().enabled();
    rig.core.set_twist(Twist2::new(0.5, 0.0, 0.0)).unwrap();
    rig.run(800);
    rig.core.disable(rig.now);
    assert_eq!(rig.core.goal(), BaseGoal::Disabling);
    assert!(!rig.core.drive_status().enabled);
    let mut last = rig.core.setpoint().vx;
    let mut ramp_cycles = 0;
    let mut quick_stop_seen = false;
    for _ in 0..2000 {
        rig.cycle();
        let vx = rig.core.setpoint().vx;
        assert!(
            last - vx <= 1.0 * PERIOD.as_secs_f64() + 1e-12,
            "{last} -> {vx}"
        );
        if vx > 0.0 {
            ramp_cycles += 1;
            // The drives stay in operation while they ramp.
            assert_eq!(rig.core.command(1).unwrap().controlword, 0x000F);
        }
        if rig.commands.iter().all(|c| c.controlword == 0x0002) {
            quick_stop_seen = true;
            assert_eq!(vx, 0.0, "the quick stop comes after the ramp");
        }
        last = vx;
        if rig.core.goal() == BaseGoal::Disabled
            && rig
                .drives
                .iter()
                .all(|d| d.state() == DriveState::SwitchOnDisabled)
        {
            break;
        }
    }
    // 0.5 m/s at 1 m/s^2: 0.5 s.
    assert!((495..=501).contains(&ramp_cycles), "{ramp_cycles}");
    assert!(quick_stop_seen);
    assert_eq!(rig.core.goal(), BaseGoal::Disabled);
    for d in &rig.drives {
        assert_eq!(d.state(), DriveState::SwitchOnDisabled);
    }
    let status = rig.core.drive_status();
    assert!(!status.enabled && !status.quick_stop, "{status:?}");
    let refused = rig.core.set_twist(Twist2::new(0.1, 0.0, 0.0)).unwrap_err();
    assert_eq!(refused.kind(), ErrorKind::Rejected);
}

#[test]
fn disable_of_a_base_at_rest_switches_off_at_once() {
    let mut rig = Rig::new().enabled();
    rig.core.disable(rig.now);
    // Still in operation: the quick-stop step runs, then disabled.
    rig.run(10);
    assert_eq!(rig.core.goal(), BaseGoal::Disabled);
    for d in &rig.drives {
        assert_eq!(d.state(), DriveState::SwitchOnDisabled);
    }
    // Nothing in operation: straight to disabled.
    rig.core.disable(rig.now);
    assert_eq!(rig.core.goal(), BaseGoal::Disabled);
}

#[test]
fn a_drive_fault_holds_the_base_and_enable_resets_it() {
    let mut rig = Rig::new().enabled();
    rig.core.set_twist(Twist2::new(0.1, 0.0, 0.0)).unwrap();
    rig.run(50);
    rig.drives[1].inject_fault(0x7305);
    let mut new = 0;
    for _ in 0..3 {
        new |= rig.cycle();
    }
    assert_eq!(new, 0b010, "wheel 1's fault is new");
    let status = rig.core.drive_status();
    assert_eq!(status.fault.map(|f| (f.wheel, f.code)), Some((1, 0x7305)));
    assert!(!status.enabled);
    assert_eq!(rig.core.state().commanded, Twist2::ZERO);
    assert_eq!(
        rig.core.state().wheels.as_slice()[1].fault_code,
        Some(0x7305)
    );
    let refused = rig.core.set_twist(Twist2::new(0.1, 0.0, 0.0)).unwrap_err();
    assert!(matches!(refused, Refused::NotReady { .. }), "{refused}");
    rig.run(100);
    // The others hold at zero speed, still enabled; the faulted one is left alone.
    assert_eq!(rig.drives[0].state(), DriveState::OperationEnabled);
    assert_eq!(rig.core.command(0).unwrap().target_velocity, 0);
    assert_eq!(rig.drives[1].state(), DriveState::Fault);
    assert_eq!(rig.core.drive(1).unwrap().fault_resets, 0);
    rig.core.enable().unwrap();
    rig.run(10);
    assert!(rig.core.enabled());
    assert_eq!(rig.core.drive(1).unwrap().fault_resets, 1);
    assert!(rig.core.drive_status().fault.is_none());
}

#[test]
fn a_fault_that_survives_the_resets_is_reported_by_the_next_enable() {
    let mut rig = Rig::new().enabled();
    rig.persistent_fault[0] = Some(0x4310);
    rig.drives[0].inject_fault(0x4310);
    rig.run(5);
    rig.core.enable().unwrap();
    rig.run(50);
    let err = rig.core.enable().unwrap_err();
    match err {
        Refused::FaultNotReset {
            wheel,
            code,
            attempts,
        } => {
            assert_eq!((wheel, code), (0, 0x4310));
            assert!(attempts >= MAX_FAULT_RESETS, "{attempts}");
        }
        other => panic!("{other}"),
    }
    assert_eq!(err.kind(), ErrorKind::Fault);
}

#[test]
fn a_fault_the_bus_reports_holds_at_once_and_enable_clears_it() {
    let mut rig = Rig::new().enabled();
    rig.core.set_twist(Twist2::new(0.1, 0.0, 0.0)).unwrap();
    rig.run(50);
    rig.core.report_fault(2, Some(0x8130));
    let status = rig.core.drive_status();
    assert_eq!(status.fault.map(|f| (f.wheel, f.code)), Some((2, 0x8130)));
    assert_eq!(rig.core.state().commanded, Twist2::ZERO);
    assert!(rig.core.held());
    rig.core.enable().unwrap();
    rig.run(10);
    assert!(rig.core.enabled());
}

#[test]
fn quick_stop_latches_through_disable_until_enable() {
    let mut rig = Rig::new().enabled();
    rig.core.set_twist(Twist2::new(0.3, 0.0, 0.0)).unwrap();
    rig.run(400);
    rig.core.quick_stop();
    rig.run(300);
    for d in &rig.drives {
        assert_eq!(d.state(), DriveState::QuickStopActive);
    }
    assert!(rig.core.state().twist.linear_speed() < 1e-6);
    rig.core.disable(rig.now);
    rig.run(5);
    assert!(rig.core.drive_status().quick_stop);
    assert!(rig.core.set_twist(Twist2::new(0.1, 0.0, 0.0)).is_err());
    rig.core.enable().unwrap();
    rig.run(10);
    assert!(rig.core.enabled() && !rig.core.drive_status().quick_stop);
}

#[test]
fn an_offline_drive_gets_no_command_and_keeps_the_base_from_enabling() {
    let mut rig = Rig::new().enabled();
    rig.offline[2] = true;
    rig.cycle();
    assert!(!rig.core.enabled());
    assert!(!rig.core.drive(2).unwrap().online);
    assert_eq!(rig.core.command(2).unwrap(), DriveCommand::default());
    assert!(rig.core.set_twist(Twist2::new(0.1, 0.0, 0.0)).is_err());
    rig.offline[2] = false;
    rig.run(3);
    assert!(rig.core.enabled());
}

#[test]
fn stale_inputs_still_carry_a_quick_stop() {
    let mut rig = Rig::new().enabled();
    rig.core.quick_stop();
    let mut commands = rig.commands;
    rig.core.cycle(
        rig.now.saturating_add(PERIOD),
        &[DriveInput::Stale; 3],
        &mut commands,
    );
    for c in commands {
        assert_eq!(c.controlword, 0x0002);
        assert_eq!(c.target_velocity, 0);
    }
}

#[test]
fn a_twist_not_renewed_within_the_timeout_ramps_to_zero_and_holds_until_the_next() {
    let mut rig = Rig::new().enabled();
    let twist = Twist2::new(0.3, 0.0, 0.0);
    rig.core.set_twist(twist).unwrap();
    rig.run(500);
    assert_eq!(rig.core.setpoint(), twist);
    assert!(!rig.core.command_stale());
    // The controller stalls: the twist stands for the timeout, then goes.
    rig.streaming = false;
    rig.run(100);
    assert!(!rig.core.command_stale());
    assert_eq!(rig.core.setpoint(), twist);
    let mut last = rig.core.setpoint().vx;
    let mut went_stale_at = None;
    for cycle in 0..1000 {
        rig.cycle();
        let vx = rig.core.setpoint().vx;
        // Down at the deceleration limit, not a step.
        assert!(
            last - vx <= 1.0 * PERIOD.as_secs_f64() + 1e-12,
            "{last} -> {vx}"
        );
        last = vx;
        if rig.core.command_stale() && went_stale_at.is_none() {
            went_stale_at = Some(cycle);
        }
    }
    assert!(went_stale_at.is_some_and(|c| c <= 2), "{went_stale_at:?}");
    assert_eq!(rig.core.setpoint(), Twist2::ZERO);
    assert!(rig.core.state().twist.linear_speed() < 1e-6);
    let state = rig.core.state();
    assert_eq!(state.commanded, Twist2::ZERO);
    // The drives hold at zero, still in operation: a fresh twist resumes.
    assert!(state.drive.enabled && rig.core.enabled());
    for d in &rig.drives {
        assert_eq!(d.state(), DriveState::OperationEnabled);
    }
    rig.core.set_twist(twist).unwrap();
    assert!(!rig.core.command_stale());
    rig.streaming = true;
    rig.run(500);
    assert_eq!(rig.core.setpoint(), twist);
    assert!(!rig.core.command_stale());
}

#[test]
fn zero_twists_keep_the_command_fresh_and_enable_restarts_the_timeout() {
    let mut rig = Rig::new().enabled();
    rig.streaming = false;
    for _ in 0..300 {
        rig.core.set_twist(Twist2::ZERO).unwrap();
        rig.cycle();
    }
    assert!(!rig.core.command_stale());
    rig.run(150);
    assert!(rig.core.command_stale());
    rig.core.enable().unwrap();
    assert!(!rig.core.command_stale());
    rig.run(50);
    assert!(!rig.core.command_stale());
}

#[test]
fn the_timeout_is_the_configured_one() {
    let mut rig = Rig::new();
    rig.core = DriveTrainCore::new(train(), PERIOD).with_command_timeout(Duration::from_millis(20));
    let mut rig = rig.enabled();
    rig.core.set_twist(Twist2::new(0.1, 0.0, 0.0)).unwrap();
    rig.streaming = false;
    rig.run(15);
    assert!(!rig.core.command_stale());
    rig.run(10);
    assert!(rig.core.command_stale());
}
