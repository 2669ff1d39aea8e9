//! The [`FlyingCamera`] contract.

use core::time::Duration;

use super::{
    ContractReport, ContractResult, Harness, advance_until, ensure, ok, refused, stamps_advance,
};
use crate::camera::{CameraLimits, DroneVelocity, FlightState, FlyingCamera, yaw_of};
use crate::error::ErrorKind;
use crate::types::wrap_angle;

/// Tunables of the flying-camera contract.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraOptions {
    /// Device time per harness step (default 5 ms).
    pub step: Duration,
    /// How long take-off may take to reach hovering (default 10 s).
    pub takeoff_timeout: Duration,
    /// How long landing may take (default 15 s).
    pub landing_timeout: Duration,
    /// How long each test motion is flown (default 1.5 s).
    pub motion_time: Duration,
    /// How long the drone may take to settle after hover (default 5 s).
    pub settle_timeout: Duration,
    /// The test velocity as a fraction of the limits (default 0.3).
    pub fraction_of_limits: f64,
    /// How far the estimated position of a drone at rest may wander (noise), m (default 0.05).
    pub rest_tolerance: f64,
}

impl Default for CameraOptions {
    fn default() -> Self {
        CameraOptions {
            step: Duration::from_millis(5),
            takeoff_timeout: Duration::from_secs(10),
            landing_timeout: Duration::from_secs(15),
            motion_time: Duration::from_millis(1500),
            settle_timeout: Duration::from_secs(5),
            fraction_of_limits: 0.3,
            rest_tolerance: 0.05,
        }
    }
}

fn limits_are_sane(l: &CameraLimits) -> bool {
    [l.max_horizontal_speed, l.max_vertical_speed, l.max_yaw_rate]
        .iter()
        .all(|v| v.is_finite() && *v > 0.0)
}

fn steps(total: Duration, step: Duration) -> u32 {
    let n = total.as_nanos() / step.as_nanos().max(1);
    u32::try_from(n).unwrap_or(u32::MAX).max(1)
}

/// Runs the flying-camera contract (the drone must start landed): sane limits and battery;
/// take-off reaches hovering and climbs; velocities beyond the limits refused with
/// `LimitExceeded` and non-finite with `Rejected`; a forward velocity moves the estimated
/// position along the heading; a positive yaw rate turns counter-clockwise; hover brings the
/// velocity down; landing reaches landed on the ground; emergency latches, refuses take-off
/// with `Rejected`, and clears back to landed.
///
/// # Errors
/// The first [`super::ContractFailure`].
pub fn flying_camera<D, H>(
    drone: &mut D,
    harness: &mut H,
    options: &CameraOptions,
) -> ContractResult
where
    D: FlyingCamera + ?Sized,
    H: Harness + ?Sized,
{
    let mut report = ContractReport::default();
    let limits = drone.limits();

    let check = "camera.limits_and_state_are_sane";
    ensure(check, limits_are_sane(&limits), || {
        format!("limits {limits:?}")
    })?;
    let first = ok(check, "state()", drone.state())?;
    ensure(check, (0.0..=1.0).contains(&first.battery), || {
        format!("battery {} outside [0, 1]", first.battery)
    })?;
    ensure(check, first.flight == FlightState::Landed, || {
        format!(
            "the contract needs a landed drone; it is {:?}",
            first.flight
        )
    })?;
    harness.advance(options.step);
    let second = ok(check, "state()", drone.state())?;
    stamps_advance(check, first.stamp, second.stamp)?;
    report.pass(check);

    let check = "camera.takeoff_reaches_hovering";
    ok(check, "takeoff()", drone.takeoff())?;
    let waited = advance_until(harness, options.step, options.takeoff_timeout, || {
        Ok(ok(check, "state()", drone.state())?.flight == FlightState::Hovering)
    })?;
    ensure(check, waited.is_some(), || {
        format!("not hovering {:?} after takeoff()", options.takeoff_timeout)
    })?;
    let hovering = ok(check, "state()", drone.state())?;
    ensure(
        check,
        hovering.pose.translation.z > first.pose.translation.z + 0.1,
        || {
            format!(
                "did not climb: z {} then {}",
                first.pose.translation.z, hovering.pose.translation.z
            )
        },
    )?;
    refused(
        check,
        "takeoff() while hovering",
        ErrorKind::Rejected,
        drone.takeoff(),
    )?;
    report.pass(check);

    let check = "camera.rejects_velocity_beyond_limits";
    let too_fast = DroneVelocity {
        vx: 1.5 * limits.max_horizontal_speed,
        ..DroneVelocity::ZERO
    };
    refused(
        check,
        "vx 1.5 max",
        ErrorKind::LimitExceeded,
        drone.set_velocity(too_fast),
    )?;
    let too_steep = DroneVelocity {
        vz: -1.5 * limits.max_vertical_speed,
        ..DroneVelocity::ZERO
    };
    refused(
        check,
        "vz 1.5 max",
        ErrorKind::LimitExceeded,
        drone.set_velocity(too_steep),
    )?;
    let too_quick = DroneVelocity {
        yaw_rate: 1.5 * limits.max_yaw_rate,
        ..DroneVelocity::ZERO
    };
    refused(
        check,
        "yaw rate 1.5 max",
        ErrorKind::LimitExceeded,
        drone.set_velocity(too_quick),
    )?;
    let nan = DroneVelocity {
        vy: f64::NAN,
        ..DroneVelocity::ZERO
    };
    refused(
        check,
        "NaN vy",
        ErrorKind::Rejected,
        drone.set_velocity(nan),
    )?;
    report.pass(check);

    let check = "camera.forward_velocity_moves_along_heading";
    let start = ok(check, "state()", drone.state())?;
    let heading = yaw_of(&start.pose);
    let forward = DroneVelocity {
        vx: options.fraction_of_limits * limits.max_horizontal_speed,
        ..DroneVelocity::ZERO
    };
    for _ in 0..steps(options.motion_time, options.step) {
        ok(check, "set_velocity(forward)", drone.set_velocity(forward))?;
        harness.advance(options.step);
    }
    let moved = ok(check, "state()", drone.state())?;
    let d = moved.pose.translation.vector - start.pose.translation.vector;
    let along = d.x * heading.cos() + d.y * heading.sin();
    let across = -d.x * heading.sin() + d.y * heading.cos();
    ensure(check, along > 0.05 && along > 2.0 * across.abs(), || {
        format!(
            "moved {d:?} for heading {heading:.3} rad (along {along:.3} m, across {across:.3} m)"
        )
    })?;
    ensure(check, moved.flight == FlightState::Flying, || {
        format!("flight state {:?} while flying a velocity", moved.flight)
    })?;
    report.pass(check);

    let check = "camera.positive_yaw_rate_turns_counter_clockwise";
    let before = yaw_of(&ok(check, "state()", drone.state())?.pose);
    let turn = DroneVelocity {
        yaw_rate: options.fraction_of_limits * limits.max_yaw_rate,
        ..DroneVelocity::ZERO
    };
    for _ in 0..steps(options.motion_time, options.step) {
        ok(check, "set_velocity(turn)", drone.set_velocity(turn))?;
        harness.advance(options.step);
    }
    let after = yaw_of(&ok(check, "state()", drone.state())?.pose);
    let turned = wrap_angle(after - before);
    ensure(check, turned > 0.02, || {
        format!("yaw went from {before:.4} to {after:.4} rad")
    })?;
    report.pass(check);

    let check = "camera.hover_settles";
    ok(check, "hover()", drone.hover())?;
    let waited =
        advance_until(harness, options.step, options.settle_timeout, || {
            let s = ok(check, "state()", drone.state())?;
            Ok(s.flight == FlightState::Hovering
                && s.velocity.norm() < 0.05
                && s.yaw_rate.abs() < 0.05)
        })?;
    ensure(check, waited.is_some(), || {
        "velocity did not settle after hover()".to_string()
    })?;
    report.pass(check);

    let check = "camera.land_reaches_ground";
    ok(check, "land()", drone.land())?;
    let waited = advance_until(harness, options.step, options.landing_timeout, || {
        Ok(ok(check, "state()", drone.state())?.flight == FlightState::Landed)
    })?;
    ensure(check, waited.is_some(), || {
        format!("not landed {:?} after land()", options.landing_timeout)
    })?;
    let landed = ok(check, "state()", drone.state())?;
    ensure(
        check,
        (landed.pose.translation.z - first.pose.translation.z).abs() < 0.1,
        || {
            format!(
                "landed at z {} (started at {})",
                landed.pose.translation.z, first.pose.translation.z
            )
        },
    )?;
    ok(
        check,
        "set_velocity on the ground",
        drone.set_velocity(forward),
    )?;
    harness.advance(options.step * 20);
    let still = ok(check, "state()", drone.state())?;
    ensure(
        check,
        (still.pose.translation.vector - landed.pose.translation.vector).norm()
            < options.rest_tolerance,
        || "a landed drone moved under set_velocity".to_string(),
    )?;
    report.pass(check);

    let check = "camera.emergency_latches_and_clears";
    ok(check, "emergency()", drone.emergency())?;
    harness.advance(options.step);
    let s = ok(check, "state()", drone.state())?;
    ensure(check, s.flight == FlightState::Emergency, || {
        format!("flight {:?} after emergency()", s.flight)
    })?;
    refused(
        check,
        "takeoff() in emergency",
        ErrorKind::Rejected,
        drone.takeoff(),
    )?;
    ok(check, "clear_emergency()", drone.clear_emergency())?;
    let waited = advance_until(harness, options.step, options.settle_timeout, || {
        Ok(ok(check, "state()", drone.state())?.flight == FlightState::Landed)
    })?;
    ensure(check, waited.is_some(), || {
        "clear_emergency() did not return to landed".to_string()
    })?;
    report.pass(check);

    Ok(report)
}
