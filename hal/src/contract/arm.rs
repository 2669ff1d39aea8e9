//! The [`JointArm`] contract.

use core::time::Duration;

use super::{
    ContractReport, ContractResult, Harness, advance_until, ensure, fail, ok, refused,
    stamps_advance,
};
use crate::arm::{JointArm, JointLimits, LinkMode, joint_component};
use crate::error::ErrorKind;

/// Tunables of the arm contract.
#[derive(Clone, Debug, PartialEq)]
pub struct ArmOptions {
    /// Device time per harness step (default 1 ms, the FRI cycle).
    pub step: Duration,
    /// The step each joint is moved toward the middle of its range, rad (default 0.1).
    pub probe_step: f64,
    /// How long the arm may take to reach the probe target (default 3 s).
    pub settle_timeout: Duration,
    /// Position tolerance on reaching the target, rad (default 1e-3).
    pub tolerance: f64,
    /// Relative tolerance on the observed joint speed against `max_velocity` (default 0.02).
    pub velocity_tolerance: f64,
}

impl Default for ArmOptions {
    fn default() -> Self {
        ArmOptions {
            step: Duration::from_millis(1),
            probe_step: 0.1,
            settle_timeout: Duration::from_secs(3),
            tolerance: 1e-3,
            velocity_tolerance: 0.02,
        }
    }
}

fn limits_are_sane<const N: usize>(l: &JointLimits<N>) -> bool {
    (0..N).all(|i| {
        let (min, max) = l.bounds(i);
        let v = l.max_velocity.get(i).copied().unwrap_or(0.0);
        min.is_finite() && max.is_finite() && min < max && v.is_finite() && v > 0.0
    })
}

/// Runs the arm contract (the link must be in command mode): sane limits; measured positions
/// within limits and stamps advancing; holding the measured position accepted; targets out of
/// range refused with `LimitExceeded` and non-finite with `Rejected`; a step on every joint
/// toward the middle of its range reached within tolerance, with the observed joint speed
/// never above `max_velocity` and the positions never outside the limits.
///
/// # Errors
/// The first [`super::ContractFailure`].
pub fn joint_arm<const N: usize, A, H>(
    arm: &mut A,
    harness: &mut H,
    options: &ArmOptions,
) -> ContractResult
where
    A: JointArm<N> + ?Sized,
    H: Harness + ?Sized,
{
    let mut report = ContractReport::default();
    let limits = arm.limits();

    let check = "arm.limits_are_sane";
    ensure(check, limits_are_sane(&limits), || {
        format!("limits {limits:?}")
    })?;
    report.pass(check);

    let check = "arm.link_in_command_mode";
    let first = ok(check, "state()", arm.state())?;
    ensure(check, first.link.mode == LinkMode::Command, || {
        format!("the contract needs command mode; link is {:?}", first.link)
    })?;
    report.pass(check);

    let check = "arm.state_within_limits_and_stamps_advance";
    ensure(
        check,
        limits.check_positions(&first.measured).is_ok(),
        || format!("measured {:?} outside limits", first.measured),
    )?;
    ok(
        check,
        "command_positions(measured)",
        arm.command_positions(first.measured),
    )?;
    harness.advance(options.step);
    let second = ok(check, "state()", arm.state())?;
    stamps_advance(check, first.stamp, second.stamp)?;
    report.pass(check);

    let check = "arm.rejects_targets_beyond_limits";
    for i in 0..N {
        let mut q = second.measured;
        let (_, max) = limits.bounds(i);
        if let Some(qi) = q.get_mut(i) {
            *qi = max + 0.1;
        }
        refused(
            check,
            &format!("{} beyond its upper limit", joint_component(i)),
            ErrorKind::LimitExceeded,
            arm.command_positions(q),
        )?;
    }
    report.pass(check);

    let check = "arm.rejects_non_finite_targets";
    let mut q = second.measured;
    if let Some(q0) = q.first_mut() {
        *q0 = f64::NAN;
    }
    refused(
        check,
        "NaN target",
        ErrorKind::Rejected,
        arm.command_positions(q),
    )?;
    report.pass(check);

    let check = "arm.tracks_targets_within_velocity_limits";
    let mut target = second.measured;
    for (i, qi) in target.iter_mut().enumerate() {
        let (min, max) = limits.bounds(i);
        let middle = 0.5 * (min + max);
        *qi += if *qi < middle {
            options.probe_step
        } else {
            -options.probe_step
        };
    }
    ok(
        check,
        "command_positions(target)",
        arm.command_positions(target),
    )?;
    let mut previous = second;
    let mut violation: Option<String> = None;
    let waited = advance_until(harness, options.step, options.settle_timeout, || {
        // Re-send each cycle as a controller would.
        ok(
            check,
            "command_positions(target)",
            arm.command_positions(target),
        )?;
        let s = ok(check, "state()", arm.state())?;
        let dt = (s.stamp - previous.stamp).as_secs_f64();
        if dt > 0.0 {
            for i in 0..N {
                let dq = s.measured.get(i).copied().unwrap_or(0.0)
                    - previous.measured.get(i).copied().unwrap_or(0.0);
                let vmax = limits.max_velocity.get(i).copied().unwrap_or(0.0);
                if (dq / dt).abs() > vmax * (1.0 + options.velocity_tolerance) + 1e-9 {
                    violation.get_or_insert_with(|| {
                        format!(
                            "{} moved at {:.4} rad/s, limit {vmax:.4}",
                            joint_component(i),
                            dq / dt
                        )
                    });
                }
            }
            previous = s;
        }
        if limits.check_positions(&s.measured).is_err() {
            violation.get_or_insert_with(|| format!("measured {:?} outside limits", s.measured));
        }
        Ok(s.measured
            .iter()
            .zip(target.iter())
            .all(|(m, t)| (m - t).abs() <= options.tolerance))
    })?;
    if let Some(v) = violation {
        return Err(fail(check, v));
    }
    ensure(check, waited.is_some(), || {
        format!(
            "target {target:?} not reached within {:?}; at {:?}",
            options.settle_timeout, previous.measured
        )
    })?;
    report.pass(check);

    Ok(report)
}
