//! The controller's answers to the faults the fault campaign (`tandem-fault-campaign`) found:
//! each test fails without its fix.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

mod common;

use core::time::Duration;

use common::Rig;
use tandem_controller::config::ControllerConfig;
use tandem_controller::supervisor::{FaultCause, Link, Mode};
use tandem_controller::teleop::{DeviceLimits, DroneCommand, Teleop, TeleopInputs};
use tandem_hal::{
    Buttons, ErrorKind, FlightState, FlyingCamera, HapticDevice, JointArm, MonoTime, OmniBase,
    Twist2,
};

const DT: f64 = 1e-3;

/// A controller engaged on fresh inputs read from a simulated rig (drone airborne), and the
/// inputs, stamped at their `now`.
fn engaged() -> (Teleop, TeleopInputs) {
    let mut rig = Rig::new(21);
    rig.drone.takeoff().unwrap();
    rig.run(3000);
    let limits = DeviceLimits {
        haptic: rig.haptic.info(),
        base: rig.base.limits(),
        arm: rig.arm.limits(),
        camera: rig.drone.limits(),
    };
    let now = MonoTime::from_secs_f64(10.0);
    let mut haptic = rig.haptic.clone().sample().unwrap();
    haptic.buttons = Buttons {
        primary: true,
        ..Buttons::NONE
    };
    let mut inputs = TeleopInputs {
        now,
        haptic: Ok(haptic),
        base: rig.base.clone().state().map_err(|_| ErrorKind::Other),
        arm: rig.arm.clone().state().map_err(|_| ErrorKind::Other),
        drone: rig.drone.clone().state().map_err(|_| ErrorKind::Other),
        command_errors: [None; 4],
        estop: false,
        reset: false,
    };
    inputs.haptic.as_mut().unwrap().stamp = now;
    inputs.base.as_mut().unwrap().stamp = now;
    inputs.arm.as_mut().unwrap().stamp = now;
    inputs.drone.as_mut().unwrap().stamp = now;
    assert!(inputs.drone.as_ref().unwrap().flight.is_airborne());
    let mut teleop = Teleop::new(ControllerConfig::default(), limits).unwrap();
    assert_eq!(teleop.step(&inputs, DT).mode, Mode::Engaged);
    (teleop, inputs)
}

fn later(inputs: &TeleopInputs, by: Duration) -> TeleopInputs {
    let mut next = *inputs;
    next.now = inputs.now + by;
    next.haptic.as_mut().unwrap().stamp = next.now;
    next.base.as_mut().unwrap().stamp = next.now;
    next.arm.as_mut().unwrap().stamp = next.now;
    next.drone.as_mut().unwrap().stamp = next.now;
    next
}

#[test]
fn a_sample_stamped_in_the_future_is_a_fault_not_fresh_for_ever() {
    let config = ControllerConfig::default();
    for link in Link::ALL {
        let limit = config.supervisor.watchdog.limit(link);
        for (ahead, faults) in [(limit, false), (limit + Duration::from_nanos(1), true)] {
            let (mut teleop, inputs) = engaged();
            let mut next = later(&inputs, Duration::from_millis(1));
            let stamp = next.now + ahead;
            match link {
                Link::Haptic => next.haptic.as_mut().unwrap().stamp = stamp,
                Link::Base => next.base.as_mut().unwrap().stamp = stamp,
                Link::Arm => next.arm.as_mut().unwrap().stamp = stamp,
                Link::Drone => next.drone.as_mut().unwrap().stamp = stamp,
            }
            let out = teleop.step(&next, DT);
            if faults {
                assert_eq!(out.mode, Mode::Fault, "{link} {ahead:?} ahead");
                assert!(
                    matches!(out.diagnostics.fault, Some(FaultCause::FutureStamp { link: l, .. }) if l == link),
                    "{link}: {:?}",
                    out.diagnostics.fault
                );
            } else {
                assert_eq!(out.mode, Mode::Engaged, "{link} {ahead:?} ahead");
            }
        }
    }
}

#[test]
fn a_reading_no_device_can_measure_is_a_fault() {
    for link in Link::ALL {
        let (mut teleop, inputs) = engaged();
        let mut next = later(&inputs, Duration::from_millis(1));
        match link {
            Link::Haptic => next.haptic.as_mut().unwrap().pose.translation.vector.x = 1e6,
            Link::Base => next.base.as_mut().unwrap().twist.vx = 1e6,
            Link::Arm => next.arm.as_mut().unwrap().measured[3] = 1e6,
            Link::Drone => next.drone.as_mut().unwrap().velocity.x = 1e6,
        }
        let out = teleop.step(&next, DT);
        assert_eq!(out.mode, Mode::Fault, "{link}");
        assert_eq!(
            out.diagnostics.fault,
            Some(FaultCause::OutOfRange { link }),
            "{link}"
        );
        if link == Link::Arm {
            // The hold does not anchor at the reading either.
            let arm = out.arm.unwrap();
            assert!(arm.iter().all(|q| q.abs() < 3.0), "{arm:?}");
        }
    }
}

#[test]
fn a_controller_that_ran_late_while_engaged_latches_an_overrun() {
    let config = ControllerConfig::default();
    let limit = config.supervisor.watchdog.limit(Link::Arm);
    let (mut teleop, inputs) = engaged();
    let next = later(&inputs, limit);
    let held = teleop.step(&next, limit.as_secs_f64());
    assert_eq!(
        held.mode,
        Mode::Engaged,
        "an interval of the limit is on time"
    );
    let gap = limit + Duration::from_millis(1);
    let next = later(&next, gap);
    let out = teleop.step(&next, gap.as_secs_f64());
    assert_eq!(out.mode, Mode::Fault);
    assert!(
        matches!(out.diagnostics.fault, Some(FaultCause::Overrun { interval, .. }) if interval == gap),
        "{:?}",
        out.diagnostics.fault
    );
    assert_eq!(out.arm, held.arm, "the arm holds");
}

#[test]
fn a_flying_drone_whose_state_cannot_be_read_is_told_to_hover() {
    let (mut teleop, inputs) = engaged();
    let mut next = later(&inputs, Duration::from_millis(1));
    next.drone = Err(ErrorKind::Timeout);
    let out = teleop.step(&next, DT);
    assert_eq!(out.mode, Mode::Fault);
    assert_eq!(out.drone, DroneCommand::Hover);
    let mut next = later(&inputs, Duration::from_millis(2));
    next.drone = Err(ErrorKind::Timeout);
    assert_eq!(teleop.step(&next, DT).drone, DroneCommand::Hover);
}

#[test]
fn a_landed_drone_whose_state_cannot_be_read_is_left_alone() {
    let (mut teleop, inputs) = engaged();
    let mut next = later(&inputs, Duration::from_millis(1));
    next.drone.as_mut().unwrap().flight = FlightState::Landed;
    teleop.step(&next, DT);
    let mut next = later(&next, Duration::from_millis(1));
    next.drone = Err(ErrorKind::Timeout);
    assert_eq!(teleop.step(&next, DT).drone, DroneCommand::Idle);
}

#[test]
fn engaging_while_the_base_still_brakes_continues_from_its_twist() {
    let mut rig = Rig::new(5);
    rig.engage();
    // Push against the bubble's wall until the base drives, then release the deadman.
    rig.hold(|s| s.position = tandem_hal::Vector3::new(-0.07, 0.0, 0.0));
    rig.run(1500);
    rig.hold(|s| s.deadman = false);
    rig.run(50);
    let moving = rig.base.true_twist();
    assert!(moving.linear_speed() > 0.1, "{moving:?}");
    rig.hold(|s| s.deadman = true);
    let out = rig.cycle();
    assert_eq!(out.mode, Mode::Engaged);
    let tandem_controller::teleop::BaseCommand::Twist(first) = out.base else {
        panic!("{:?}", out.base);
    };
    // Within one cycle's acceleration of the twist the base has, not from rest.
    let limits = rig.base.limits();
    let dv = (first.vx - moving.vx).hypot(first.vy - moving.vy);
    assert!(
        dv <= limits.max_linear_acceleration * 2.0 * rig.dt.as_secs_f64() + 1e-9,
        "{first:?} after {moving:?}"
    );
    assert_ne!(first, Twist2::ZERO);
}

#[test]
fn the_hold_after_the_arm_held_itself_keeps_its_controller_s_target() {
    let mut rig = Rig::new(9);
    rig.engage();
    rig.hold(|s| s.position = tandem_hal::Vector3::new(0.03, 0.02, 0.01));
    rig.run(100);
    // The arm's controller takes over (monitor mode) while the arm still moves, then gives
    // it back: the hold continues from the target it held, not from the lagging measurement.
    rig.arm.set_arm_link(tandem_hal::ArmLink {
        mode: tandem_hal::LinkMode::Monitor,
        quality: tandem_hal::LinkQuality::Perfect,
        powered: true,
    });
    rig.cycle();
    let target = rig.arm.clone().state().unwrap().commanded;
    assert_ne!(target, rig.arm.true_positions(), "the arm still moves");
    rig.arm.set_arm_link(tandem_hal::ArmLink {
        mode: tandem_hal::LinkMode::Command,
        quality: tandem_hal::LinkQuality::Perfect,
        powered: true,
    });
    let out = rig.cycle();
    assert_eq!(out.mode, Mode::Fault);
    assert_eq!(out.arm, Some(target));
}
