//! The [`HapticDevice`] contract.

use core::time::Duration;

use super::{ContractReport, ContractResult, Harness, ensure, ok, refused, stamps_advance};
use crate::error::ErrorKind;
use crate::haptic::{HapticDevice, HapticSample};
use crate::types::Vector3;

/// Tunables of the haptic contract.
#[derive(Clone, Debug, PartialEq)]
pub struct HapticOptions {
    /// Device time per harness step (default 1 ms, the servo period).
    pub step: Duration,
    /// Samples taken to check stamps and values (default 50).
    pub samples: usize,
}

impl Default for HapticOptions {
    fn default() -> Self {
        HapticOptions {
            step: Duration::from_millis(1),
            samples: 50,
        }
    }
}

fn sample_is_sane(s: &HapticSample) -> bool {
    let t = s.pose.translation.vector;
    let q = s.pose.rotation.quaternion();
    t.iter().all(|v| v.is_finite())
        && (q.norm() - 1.0).abs() < 1e-6
        && s.velocity.iter().all(|v| v.is_finite())
        && s.angular_velocity.iter().all(|v| v.is_finite())
}

/// Runs the haptic contract: sane info; samples finite with advancing stamps; forces within
/// the maximum accepted; beyond it refused with `LimitExceeded`; non-finite refused with
/// `Rejected`; the clamped variant accepts any finite force; a zero force at the end.
///
/// # Errors
/// The first [`super::ContractFailure`].
pub fn haptic_device<D, H>(
    device: &mut D,
    harness: &mut H,
    options: &HapticOptions,
) -> ContractResult
where
    D: HapticDevice + ?Sized,
    H: Harness + ?Sized,
{
    let mut report = ContractReport::default();

    let info = device.info();
    let check = "haptic.info_is_sane";
    ensure(
        check,
        info.max_force.is_finite() && info.max_force > 0.0,
        || format!("max_force {} N is not positive and finite", info.max_force),
    )?;
    ensure(
        check,
        info.workspace_half_extents
            .iter()
            .all(|h| h.is_finite() && *h > 0.0),
        || {
            format!(
                "workspace half extents {:?} m are not positive",
                info.workspace_half_extents
            )
        },
    )?;
    ensure(
        check,
        info.rate_hz.is_finite() && info.rate_hz > 0.0,
        || format!("rate {} Hz is not positive", info.rate_hz),
    )?;
    report.pass(check);

    let check = "haptic.samples_are_finite_and_stamps_advance";
    let mut previous = ok(check, "sample()", device.sample())?;
    ensure(check, sample_is_sane(&previous), || {
        format!("first sample is not sane: {previous:?}")
    })?;
    for _ in 0..options.samples {
        harness.advance(options.step);
        let sample = ok(check, "sample()", device.sample())?;
        stamps_advance(check, previous.stamp, sample.stamp)?;
        ensure(check, sample_is_sane(&sample), || {
            format!("sample is not sane: {sample:?}")
        })?;
        previous = sample;
    }
    report.pass(check);

    let check = "haptic.accepts_forces_within_max";
    let within = Vector3::new(0.5, -0.3, 0.2).normalize() * (0.9 * info.max_force);
    ok(check, "set_force(0.9 max)", device.set_force(within))?;
    harness.advance(options.step);
    ok(check, "set_force(0)", device.set_force(Vector3::zeros()))?;
    report.pass(check);

    let check = "haptic.rejects_force_beyond_max";
    let beyond = Vector3::new(0.0, 0.0, 1.5 * info.max_force);
    refused(
        check,
        "set_force(1.5 max)",
        ErrorKind::LimitExceeded,
        device.set_force(beyond),
    )?;
    report.pass(check);

    let check = "haptic.rejects_non_finite_force";
    refused(
        check,
        "set_force(NaN)",
        ErrorKind::Rejected,
        device.set_force(Vector3::new(f64::NAN, 0.0, 0.0)),
    )?;
    refused(
        check,
        "set_force(inf)",
        ErrorKind::Rejected,
        device.set_force(Vector3::new(0.0, f64::INFINITY, 0.0)),
    )?;
    report.pass(check);

    let check = "haptic.clamped_force_is_accepted";
    ok(
        check,
        "set_force_clamped(10 max)",
        device.set_force_clamped(beyond * 10.0),
    )?;
    harness.advance(options.step);
    ok(check, "set_force(0)", device.set_force(Vector3::zeros()))?;
    report.pass(check);

    Ok(report)
}
