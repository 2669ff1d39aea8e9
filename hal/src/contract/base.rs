//! The [`OmniBase`] contract.

use core::time::Duration;

use super::{
    ContractReport, ContractResult, Harness, advance_until, ensure, fail, ok, refused,
    stamps_advance,
};
use crate::base::{BaseLimits, OmniBase};
use crate::error::ErrorKind;
use crate::types::Twist2;

/// Tunables of the base contract.
#[derive(Clone, Debug, PartialEq)]
pub struct BaseOptions {
    /// Device time per harness step (default 1 ms).
    pub step: Duration,
    /// How long `enable` may take to reach operation (default 2 s).
    pub enable_timeout: Duration,
    /// How long the base may take to reach a commanded twist or to stop (default 3 s).
    pub settle_timeout: Duration,
    /// The test twist as a fraction of the limits (default 0.2).
    pub fraction_of_limits: f64,
    /// Relative tolerance on reaching the commanded twist (default 0.05).
    pub tolerance: f64,
}

impl Default for BaseOptions {
    fn default() -> Self {
        BaseOptions {
            step: Duration::from_millis(1),
            enable_timeout: Duration::from_secs(2),
            settle_timeout: Duration::from_secs(3),
            fraction_of_limits: 0.2,
            tolerance: 0.05,
        }
    }
}

fn limits_are_sane(l: &BaseLimits) -> bool {
    [
        l.max_linear_speed,
        l.max_angular_speed,
        l.max_linear_acceleration,
        l.max_angular_acceleration,
    ]
    .iter()
    .all(|v| v.is_finite() && *v > 0.0)
}

/// Runs the base contract: sane limits; a non-zero twist refused while disabled but a zero
/// one accepted; enable reaches operation; twists beyond the limits refused with
/// `LimitExceeded`, non-finite with `Rejected`; a small forward twist is reached within
/// tolerance and moves the odometry forward, without the measured twist ever exceeding the
/// limits; quick stop brings the base to rest and refuses twists until the next enable;
/// disable at the end.
///
/// # Errors
/// The first [`super::ContractFailure`].
pub fn omni_base<B, H>(base: &mut B, harness: &mut H, options: &BaseOptions) -> ContractResult
where
    B: OmniBase + ?Sized,
    H: Harness + ?Sized,
{
    let mut report = ContractReport::default();
    let limits = base.limits();

    let check = "base.limits_are_sane";
    ensure(check, limits_are_sane(&limits), || {
        format!("limits {limits:?}")
    })?;
    report.pass(check);

    let probe = Twist2::new(
        options.fraction_of_limits * limits.max_linear_speed,
        0.0,
        0.0,
    );

    let check = "base.refuses_motion_while_disabled";
    ok(check, "disable()", base.disable())?;
    harness.advance(options.step);
    refused(
        check,
        "set_twist while disabled",
        ErrorKind::Rejected,
        base.set_twist(probe),
    )?;
    ok(
        check,
        "set_twist(ZERO) while disabled",
        base.set_twist(Twist2::ZERO),
    )?;
    report.pass(check);

    let check = "base.enable_reaches_operation";
    ok(check, "enable()", base.enable())?;
    let waited = advance_until(harness, options.step, options.enable_timeout, || {
        Ok(ok(check, "state()", base.state())?.drive.enabled)
    })?;
    ensure(check, waited.is_some(), || {
        format!("drives not enabled after {:?}", options.enable_timeout)
    })?;
    report.pass(check);

    let check = "base.rejects_twist_beyond_limits";
    let fast = Twist2::new(1.5 * limits.max_linear_speed, 0.0, 0.0);
    refused(
        check,
        "set_twist(1.5 max linear)",
        ErrorKind::LimitExceeded,
        base.set_twist(fast),
    )?;
    let spin = Twist2::new(0.0, 0.0, -1.5 * limits.max_angular_speed);
    refused(
        check,
        "set_twist(1.5 max angular)",
        ErrorKind::LimitExceeded,
        base.set_twist(spin),
    )?;
    let diagonal = Twist2::new(
        0.8 * limits.max_linear_speed,
        0.8 * limits.max_linear_speed,
        0.0,
    );
    refused(
        check,
        "set_twist(diagonal beyond max)",
        ErrorKind::LimitExceeded,
        base.set_twist(diagonal),
    )?;
    report.pass(check);

    let check = "base.rejects_non_finite_twist";
    refused(
        check,
        "set_twist(NaN)",
        ErrorKind::Rejected,
        base.set_twist(Twist2::new(f64::NAN, 0.0, 0.0)),
    )?;
    report.pass(check);

    let check = "base.reaches_commanded_twist_within_limits";
    let start = ok(check, "state()", base.state())?;
    ok(check, "set_twist(probe)", base.set_twist(probe))?;
    let mut last_stamp = start.stamp;
    let mut over_limit = None;
    // The twist is streamed, as a controller does: a base may let a twist that is not renewed
    // go stale and ramp to rest.
    let waited = advance_until(harness, options.step, options.settle_timeout, || {
        ok(check, "set_twist(probe)", base.set_twist(probe))?;
        let s = ok(check, "state()", base.state())?;
        if s.twist.linear_speed() > limits.max_linear_speed * (1.0 + options.tolerance)
            || s.twist.wz.abs() > limits.max_angular_speed * (1.0 + options.tolerance)
        {
            over_limit = Some(s.twist);
        }
        last_stamp = s.stamp;
        Ok(
            (s.twist.vx - probe.vx).abs() <= options.tolerance * probe.vx
                && s.twist.vy.abs() <= options.tolerance * probe.vx
                && s.twist.wz.abs() <= options.tolerance * limits.max_angular_speed,
        )
    })?;
    if let Some(t) = over_limit {
        return Err(fail(
            check,
            format!("measured twist {t:?} exceeded the limits {limits:?}"),
        ));
    }
    ensure(check, waited.is_some(), || {
        format!(
            "measured twist did not reach {probe:?} within {:?}",
            options.settle_timeout
        )
    })?;
    // Drive a little longer so odometry shows the motion.
    for _ in 0..100 {
        ok(check, "set_twist(probe)", base.set_twist(probe))?;
        harness.advance(options.step);
    }
    let moving = ok(check, "state()", base.state())?;
    stamps_advance(check, start.stamp, moving.stamp)?;
    let dx = moving.odometry.x - start.odometry.x;
    let dy = moving.odometry.y - start.odometry.y;
    let (s, c) = start.odometry.theta.sin_cos();
    let forward = dx * c + dy * s;
    ensure(check, forward > 0.0, || {
        format!(
            "odometry did not move forward: from {:?} to {:?}",
            start.odometry, moving.odometry
        )
    })?;
    ensure(check, moving.commanded == probe, || {
        format!(
            "state reports commanded {:?}, sent {probe:?}",
            moving.commanded
        )
    })?;
    report.pass(check);

    let check = "base.quick_stop_stops_and_latches";
    ok(check, "quick_stop()", base.quick_stop())?;
    let waited = advance_until(harness, options.step, options.settle_timeout, || {
        let s = ok(check, "state()", base.state())?;
        Ok(s.twist.linear_speed() <= 1e-3 && s.twist.wz.abs() <= 1e-3)
    })?;
    ensure(check, waited.is_some(), || {
        format!(
            "base still moving {:?} after quick stop",
            options.settle_timeout
        )
    })?;
    let stopped = ok(check, "state()", base.state())?;
    ensure(check, stopped.drive.quick_stop, || {
        format!("quick stop not reported latched: {:?}", stopped.drive)
    })?;
    refused(
        check,
        "set_twist in quick stop",
        ErrorKind::Rejected,
        base.set_twist(probe),
    )?;
    ok(check, "quick_stop() again", base.quick_stop())?;
    ok(check, "enable() after quick stop", base.enable())?;
    let waited = advance_until(harness, options.step, options.enable_timeout, || {
        let s = ok(check, "state()", base.state())?;
        Ok(s.drive.enabled && !s.drive.quick_stop)
    })?;
    ensure(check, waited.is_some(), || {
        "enable() did not clear the quick stop".to_string()
    })?;
    ok(check, "set_twist after re-enable", base.set_twist(probe))?;
    ok(check, "set_twist(ZERO)", base.set_twist(Twist2::ZERO))?;
    report.pass(check);

    let check = "base.disable_stops";
    ok(check, "disable()", base.disable())?;
    let waited = advance_until(harness, options.step, options.settle_timeout, || {
        let s = ok(check, "state()", base.state())?;
        Ok(!s.drive.enabled && s.twist.linear_speed() <= 1e-3 && s.twist.wz.abs() <= 1e-3)
    })?;
    ensure(check, waited.is_some(), || {
        "base not disabled and at rest after disable()".to_string()
    })?;
    report.pass(check);

    Ok(report)
}
