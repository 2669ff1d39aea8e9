//! The whole controller on simulated devices in lockstep: engagement, mapping through to the
//! robot, force feedback, camera tracking, and the supervisor's modes and watchdogs.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

mod common;

use common::Rig;
use tandem_controller::config::ControllerConfig;
use tandem_controller::supervisor::{FaultCause, Link, Mode, Refusal, Transition};
use tandem_controller::teleop::{
    BaseCommand, DeviceLimits, DroneCommand, Teleop, TeleopInputs, TeleopOutputs,
};
use tandem_hal::{
    ArmLink, Buttons, ErrorKind, FlightState, FlyingCamera, HapticDevice, JointArm, LinkMode,
    LinkQuality, MonoTime, OmniBase, Twist2, Vector3,
};
use tandem_sim::SimLink;

#[test]
fn engagement_causes_no_jump() {
    let mut rig = Rig::new(1);
    rig.hold(|s| {
        s.position = Vector3::new(0.02, -0.03, 0.01);
        s.rpy = [0.1, -0.2, 0.3];
    });
    let before = rig.run(100);
    assert_eq!(before.mode, Mode::Disengaged);
    let held = before.arm.unwrap();
    let tcp_before = rig.true_tcp();
    rig.hold(|s| s.deadman = true);
    let engaged = rig.cycle();
    assert_eq!(engaged.mode, Mode::Engaged);
    assert_eq!(engaged.diagnostics.transition, Transition::Engage);
    let mapping = engaged.diagnostics.mapping.unwrap();
    let clik = engaged.diagnostics.clik.unwrap();
    // The target is where the TCP is: no error for the CLIK to close.
    assert!(
        clik.position_error.norm() < 1e-9,
        "{:?}",
        clik.position_error
    );
    assert!(
        clik.orientation_error.norm() < 1e-9,
        "{:?}",
        clik.orientation_error
    );
    let tcp_cmd = rig.runtime.teleop().body().tcp(&engaged.diagnostics.q);
    assert!((tcp_cmd.translation.vector - tcp_before.translation.vector).norm() < 1e-3);
    assert!((mapping.target.translation.vector - tcp_cmd.translation.vector).norm() < 1e-6);
    let arm = engaged.arm.unwrap();
    for (a, h) in arm.iter().zip(held) {
        assert!((a - h).abs() < 1e-6, "arm jumped: {arm:?} vs {held:?}");
    }
    match engaged.base {
        BaseCommand::Twist(t) => assert!(t.linear_speed() < 1e-6 && t.wz.abs() < 1e-6),
        other => panic!("{other:?}"),
    }
    // Held still for a second: the robot stays where it was.
    rig.run(1000);
    let drift = (rig.true_tcp().translation.vector - tcp_before.translation.vector).norm();
    assert!(drift < 2e-3, "drifted {drift} m");
}

#[test]
fn stylus_motion_moves_the_tcp_by_the_scale() {
    let mut rig = Rig::new(2);
    rig.engage();
    let start = rig.true_tcp().translation.vector;
    // 2 cm to the operator's right (mo +Y), inside the bubble, over 0.2 s.
    for i in 1..=200 {
        rig.hold(|s| s.position = Vector3::new(0.0, 0.02 * f64::from(i) / 200.0, 0.0));
        rig.cycle();
    }
    let out = rig.run(1500);
    assert_eq!(out.mode, Mode::Engaged);
    let moved = rig.true_tcp().translation.vector - start;
    // K_S = 8 and R_so = I at the start: 0.16 m along world +Y.
    assert!((moved.y - 0.16).abs() < 0.01, "moved {moved:?}");
    assert!(
        moved.x.abs() < 0.01 && moved.z.abs() < 0.01,
        "moved {moved:?}"
    );
    assert!(
        out.force.norm() < 1e-12,
        "force inside the bubble: {:?}",
        out.force
    );
}

#[test]
fn pushing_the_boundary_drives_the_base_and_pushes_back() {
    let mut rig = Rig::new(3);
    rig.engage();
    let base_start = rig.base.true_pose();
    // Into the screen (mo -X), beyond R_V = 0.05 m.
    rig.hold(|s| s.position = Vector3::new(-0.07, 0.0, 0.0));
    let out = rig.run(3000);
    assert_eq!(out.mode, Mode::Engaged);
    let mapping = out.diagnostics.mapping.unwrap();
    assert_eq!(mapping.mode.as_str(), "rate");
    let base_end = rig.base.true_pose();
    assert!(
        base_end.x - base_start.x < -0.3,
        "base did not follow: {base_start:?} -> {base_end:?}"
    );
    // Force toward the bubble's axis: +X in mo, saturated at 3.3 N at most.
    assert!(out.force.x > 0.5, "{:?}", out.force);
    assert!(out.force.norm() <= 3.3 + 1e-9);
    assert!((rig.haptic.force() - out.force).norm() < 1e-12);
}

#[test]
fn twisting_the_stylus_yaws_the_camera_around_the_scene() {
    let mut rig = Rig::new(4);
    rig.engage();
    rig.hold(|s| s.rpy = [0.0, 0.0, 0.6]);
    let out = rig.run(2000);
    let mapping = out.diagnostics.mapping.unwrap();
    assert!(mapping.yawing);
    let yaw = tandem_hal::camera::yaw_of(&mapping.so);
    // (1 - 0.35/0.6) * 0.6 rad/s for about 2 s.
    assert!(yaw > 0.4 && yaw < 0.6, "so yaw {yaw}");
}

#[test]
fn the_drone_takes_off_and_tracks_the_camera_target() {
    let mut rig = Rig::new(5);
    let first = rig.engage();
    assert_eq!(first.drone, DroneCommand::TakeOff);
    let out = rig.run(12_000);
    assert!(
        matches!(out.drone, DroneCommand::Velocity(_)),
        "{:?}",
        out.drone
    );
    let target = out.diagnostics.mapping.unwrap().camera;
    let camera = rig.drone.true_camera_pose();
    let error = (camera.translation.vector - target.translation.vector).norm();
    assert!(error < 0.3, "camera {camera:?} target {target:?}");
    let axis = camera.rotation * Vector3::z();
    let wanted = target.rotation * Vector3::z();
    assert!(axis.dot(&wanted) > 0.98, "optical axes {axis:?} {wanted:?}");
}

#[test]
fn releasing_the_deadman_holds_everything() {
    let mut rig = Rig::new(6);
    rig.engage();
    rig.hold(|s| s.position = Vector3::new(-0.07, 0.0, 0.0));
    let engaged = rig.run(500);
    rig.hold(|s| s.deadman = false);
    let out = rig.cycle();
    assert_eq!(out.mode, Mode::Disengaged);
    assert_eq!(out.diagnostics.transition, Transition::Disengage);
    assert_eq!(out.base, BaseCommand::Twist(Twist2::ZERO));
    assert_eq!(out.arm, engaged.arm, "the arm holds its last command");
    assert_eq!(out.force, Vector3::zeros());
}

#[test]
fn each_watchdog_forces_the_hold_outputs_within_one_cycle() {
    let config = ControllerConfig::default();
    for link in Link::ALL {
        let mut rig = Rig::new(7);
        rig.engage();
        rig.hold(|s| s.position = Vector3::new(-0.07, 0.01, 0.0));
        let engaged = rig.run(200);
        assert_eq!(engaged.mode, Mode::Engaged);
        let frozen = SimLink {
            frozen: true,
            ..SimLink::default()
        };
        match link {
            Link::Haptic => rig.haptic.set_link(frozen),
            Link::Base => rig.base.set_link(frozen),
            Link::Arm => rig.arm.set_link(frozen),
            Link::Drone => rig.drone.set_link(frozen),
        }
        let limit = config.supervisor.watchdog.limit(link);
        let frozen_at = rig.world.now();
        let mut last = engaged;
        loop {
            let out = rig.cycle();
            let age = rig.world.now().saturating_duration_since(frozen_at);
            if out.mode != Mode::Engaged {
                // The first cycle at which the newest sample is older than the limit.
                assert!(age > limit, "{link}: fired early at {age:?}");
                assert!(age <= limit + 2 * rig.dt, "{link}: fired late at {age:?}");
                assert_eq!(out.mode, Mode::Fault);
                assert!(
                    matches!(out.diagnostics.fault, Some(FaultCause::Stale { link: l, .. }) if l == link),
                    "{link}: {:?}",
                    out.diagnostics.fault
                );
                assert_eq!(out.base, BaseCommand::Twist(Twist2::ZERO), "{link}");
                assert_eq!(out.arm, last.arm, "{link}: the arm holds");
                assert_eq!(out.force, Vector3::zeros(), "{link}");
                assert!(
                    matches!(out.drone, DroneCommand::Hover | DroneCommand::Idle),
                    "{link}: {:?}",
                    out.drone
                );
                break;
            }
            assert!(age <= limit + rig.dt, "{link}: did not fire by {age:?}");
            last = out;
        }
    }
}

#[test]
fn a_fault_latches_until_reset_and_reengagement_needs_a_new_press() {
    let mut rig = Rig::new(8);
    rig.engage();
    rig.arm.set_link(SimLink {
        disconnected: true,
        ..SimLink::default()
    });
    let out = rig.cycle();
    assert_eq!(out.mode, Mode::Fault);
    assert_eq!(
        out.diagnostics.fault,
        Some(FaultCause::ReadFailed {
            link: Link::Arm,
            kind: ErrorKind::Disconnected
        })
    );
    // A reset while the arm is still gone changes nothing.
    let out = rig.cycle_with(false, true);
    assert_eq!(out.mode, Mode::Fault);
    rig.arm.set_link(SimLink::default());
    rig.cycle();
    // Reset with the stylus's second button, deadman still held: resets, does not engage.
    rig.hold(|s| {
        s.deadman = false;
        s.secondary = true;
    });
    let out = rig.cycle();
    assert_eq!(out.mode, Mode::Disengaged, "{:?}", out.diagnostics);
    assert_eq!(out.diagnostics.transition, Transition::Reset);
    rig.hold(|s| s.secondary = false);
    rig.cycle();
    rig.hold(|s| s.deadman = true);
    let out = rig.cycle();
    assert_eq!(out.mode, Mode::Engaged);
}

#[test]
fn a_drive_fault_and_an_arm_leaving_command_mode_latch_faults() {
    let mut rig = Rig::new(9);
    rig.engage();
    rig.base.inject_fault(1, 0x2310);
    let out = rig.run(3);
    assert_eq!(out.mode, Mode::Fault);
    assert_eq!(
        out.diagnostics.fault,
        Some(FaultCause::DriveFault {
            wheel: 1,
            code: 0x2310
        })
    );

    let mut rig = Rig::new(9);
    rig.engage();
    rig.arm.set_arm_link(ArmLink {
        mode: LinkMode::Monitor,
        quality: LinkQuality::Bad,
        powered: true,
    });
    let out = rig.run(3);
    assert_eq!(out.mode, Mode::Fault);
    assert!(matches!(
        out.diagnostics.fault,
        Some(FaultCause::ArmLinkLost {
            mode: LinkMode::Monitor,
            ..
        })
    ));
    assert_eq!(
        out.arm, None,
        "an arm that does not execute commands is not commanded"
    );
}

#[test]
fn engagement_is_refused_while_the_arm_is_not_commandable() {
    let mut rig = Rig::new(10);
    rig.arm.set_arm_link(ArmLink {
        mode: LinkMode::Monitor,
        quality: LinkQuality::Perfect,
        powered: true,
    });
    let out = rig.engage();
    assert_eq!(out.mode, Mode::Disengaged);
    assert_eq!(
        out.diagnostics.transition,
        Transition::Refused(Refusal::ArmNotCommandable)
    );
    // Holding the deadman does not engage once the arm becomes commandable: a new press does.
    rig.arm.set_arm_link(ArmLink {
        mode: LinkMode::Command,
        quality: LinkQuality::Perfect,
        powered: true,
    });
    assert_eq!(rig.run(5).mode, Mode::Disengaged);
    rig.hold(|s| s.deadman = false);
    rig.cycle();
    rig.hold(|s| s.deadman = true);
    assert_eq!(rig.cycle().mode, Mode::Engaged);
}

#[test]
fn the_emergency_stop_quick_stops_and_latches() {
    let mut rig = Rig::new(11);
    rig.engage();
    rig.hold(|s| s.position = Vector3::new(-0.07, 0.0, 0.0));
    let engaged = rig.run(3000);
    let out = rig.cycle_with(true, false);
    assert_eq!(out.mode, Mode::EStop);
    assert_eq!(out.base, BaseCommand::QuickStop);
    assert_eq!(out.arm, engaged.arm);
    assert_eq!(out.force, Vector3::zeros());
    assert!(matches!(
        out.drone,
        DroneCommand::Hover | DroneCommand::Idle
    ));
    // Still asserted: a reset does nothing.
    assert_eq!(rig.cycle_with(true, true).mode, Mode::EStop);
    // Released, but not reset: still stopped.
    assert_eq!(rig.cycle_with(false, false).mode, Mode::EStop);
    let out = rig.cycle_with(false, true);
    assert_eq!(out.mode, Mode::Disengaged);
    // The deadman was held throughout: no engagement without a new press.
    assert_eq!(rig.run(10).mode, Mode::Disengaged);
}

#[test]
fn the_same_seed_gives_the_same_run_bit_for_bit() {
    fn trial(seed: u64) -> Vec<(u64, [u64; 7], u64)> {
        let mut rig = Rig::new(seed);
        rig.engage();
        let mut trace = Vec::new();
        for i in 0..3000u32 {
            let t = f64::from(i) * 1e-3;
            rig.hold(|s| {
                s.position = Vector3::new(-0.06 * (t * 2.0).sin(), 0.03 * t.cos(), 0.01);
                s.rpy = [0.0, 0.0, 0.5 * (t * 0.7).sin()];
            });
            let out = rig.cycle();
            let arm = out.arm.unwrap().map(f64::to_bits);
            trace.push((out.diagnostics.q[0].to_bits(), arm, out.force.x.to_bits()));
        }
        trace
    }
    assert_eq!(trial(12), trial(12));
}

/// The pure step, with inputs built by hand: each link's stamp exactly at and just past its
/// watchdog limit.
#[test]
fn the_pure_step_applies_each_watchdog_limit_exactly() {
    let mut rig = Rig::new(13);
    rig.run(100);
    let limits = DeviceLimits {
        haptic: rig.haptic.info(),
        base: rig.base.limits(),
        arm: rig.arm.limits(),
        camera: rig.drone.limits(),
    };
    let config = ControllerConfig::default();
    let now = MonoTime::from_secs_f64(10.0);
    let mut haptic = rig.haptic.clone().sample().unwrap();
    haptic.buttons = Buttons {
        primary: true,
        ..Buttons::NONE
    };
    let fresh = TeleopInputs {
        now,
        haptic: Ok(haptic),
        base: rig.base.clone().state().map_err(|_| ErrorKind::Other),
        arm: rig.arm.clone().state().map_err(|_| ErrorKind::Other),
        drone: rig.drone.clone().state().map_err(|_| ErrorKind::Other),
        command_errors: [None; 4],
        estop: false,
        reset: false,
    };
    let mut fresh = fresh;
    fresh.haptic.as_mut().unwrap().stamp = now;
    fresh.base.as_mut().unwrap().stamp = now;
    fresh.arm.as_mut().unwrap().stamp = now;
    fresh.drone.as_mut().unwrap().stamp = now;
    for link in Link::ALL {
        let limit = config.supervisor.watchdog.limit(link);
        for (age, expect_fault) in [
            (limit, false),
            (limit + std::time::Duration::from_nanos(1), true),
        ] {
            let mut teleop = Teleop::new(config, limits).unwrap();
            let engaged = teleop.step(&fresh, 1e-3);
            assert_eq!(engaged.mode, Mode::Engaged);
            let mut stale = fresh;
            stale.now = now + std::time::Duration::from_millis(1);
            let stamp =
                MonoTime::from_nanos(stale.now.as_nanos() - u64::try_from(age.as_nanos()).unwrap());
            match link {
                Link::Haptic => stale.haptic.as_mut().unwrap().stamp = stamp,
                Link::Base => stale.base.as_mut().unwrap().stamp = stamp,
                Link::Arm => stale.arm.as_mut().unwrap().stamp = stamp,
                Link::Drone => stale.drone.as_mut().unwrap().stamp = stamp,
            }
            for l in Link::ALL.iter().filter(|l| **l != link) {
                match l {
                    Link::Haptic => stale.haptic.as_mut().unwrap().stamp = stale.now,
                    Link::Base => stale.base.as_mut().unwrap().stamp = stale.now,
                    Link::Arm => stale.arm.as_mut().unwrap().stamp = stale.now,
                    Link::Drone => stale.drone.as_mut().unwrap().stamp = stale.now,
                }
            }
            let out: TeleopOutputs = teleop.step(&stale, 1e-3);
            if expect_fault {
                assert_eq!(out.mode, Mode::Fault, "{link} at {age:?}");
                assert_eq!(out.base, BaseCommand::Twist(Twist2::ZERO));
                assert_eq!(out.arm, engaged.arm);
                assert_eq!(out.force, Vector3::zeros());
            } else {
                assert_eq!(out.mode, Mode::Engaged, "{link} at {age:?}");
            }
        }
    }
}

#[test]
fn the_drone_lands_on_an_estop_when_configured_to() {
    let mut config = ControllerConfig::default();
    config.supervisor.estop_drone = tandem_controller::supervisor::EStopDroneAction::Land;
    let mut rig = Rig::with_config(14, config);
    rig.engage();
    rig.run(6000);
    assert!(rig.drone.clone().state().unwrap().flight.is_airborne());
    let out = rig.cycle_with(true, false);
    assert_eq!(out.drone, DroneCommand::Land);
    rig.world.step(std::time::Duration::from_secs(1));
    let state = rig.drone.clone().state().unwrap();
    assert!(
        matches!(state.flight, FlightState::Landing | FlightState::Landed),
        "{:?}",
        state.flight
    );
}

#[test]
fn a_drone_landing_on_low_battery_is_not_taken_off_again() {
    let mut rig = Rig::new(15);
    rig.engage();
    rig.run(6000);
    assert!(rig.drone.clone().state().unwrap().flight.is_airborne());
    rig.drone.set_battery(0.1);
    let out = rig.run(20_000);
    let state = rig.drone.clone().state().unwrap();
    assert_eq!(state.flight, FlightState::Landed);
    assert_eq!(out.mode, Mode::Engaged, "{:?}", out.diagnostics.fault);
    assert!(out.diagnostics.drone_battery_low);
    assert_eq!(out.drone, DroneCommand::Idle);
    assert_eq!(rig.runtime.stats().command_errors, [0; 4]);
}

#[test]
fn a_device_that_is_not_streaming_at_start_up_is_waited_for_not_latched() {
    let mut rig = Rig::new(16);
    rig.drone.set_link(SimLink {
        disconnected: true,
        ..SimLink::default()
    });
    let out = rig.engage();
    assert_eq!(out.mode, Mode::Disengaged);
    assert_eq!(
        out.diagnostics.transition,
        Transition::Refused(Refusal::LinksNotReady)
    );
    assert_eq!(
        out.diagnostics.waiting_for,
        Some(FaultCause::ReadFailed {
            link: Link::Drone,
            kind: ErrorKind::Disconnected
        })
    );
    assert_eq!(out.diagnostics.fault, None);
    // The drone comes up: no reset needed, a new press engages.
    rig.drone.set_link(SimLink::default());
    rig.hold(|s| s.deadman = false);
    rig.run(10);
    rig.hold(|s| s.deadman = true);
    let out = rig.cycle();
    assert_eq!(out.mode, Mode::Engaged);
    assert_eq!(out.diagnostics.waiting_for, None);
    // Once running, the same loss is a latched fault.
    rig.drone.set_link(SimLink {
        disconnected: true,
        ..SimLink::default()
    });
    assert_eq!(rig.cycle().mode, Mode::Fault);
}

#[test]
fn a_bad_configuration_names_its_key() {
    let rig = Rig::new(17);
    let limits = DeviceLimits {
        haptic: rig.haptic.info(),
        base: rig.base.limits(),
        arm: rig.arm.limits(),
        camera: rig.drone.limits(),
    };
    let mut config = ControllerConfig::default();
    config.clik.rest_posture[1] = 3.0;
    let e = Teleop::new(config, limits).unwrap_err();
    assert_eq!(e.key, "clik.rest_posture");
    assert!(
        e.reason.contains("q2") && e.reason.contains("exceeds"),
        "{e}"
    );
    let mut config = ControllerConfig::default();
    config.mapping.camera.look_at = config.mapping.camera.position;
    let e = Teleop::new(config, limits).unwrap_err();
    assert!(e.key.starts_with("mapping.camera"), "{e}");
    let mut config = ControllerConfig::default();
    config.supervisor.watchdog.arm = 0.0;
    assert_eq!(
        Teleop::new(config, limits).unwrap_err().key,
        "supervisor.watchdog.arm"
    );
}
