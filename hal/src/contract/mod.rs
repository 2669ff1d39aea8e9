//! The reusable contract suite: checks that any implementation of a device trait behaves as
//! the trait documents. The simulated devices run it in this repository's tests; each driver
//! runs it against its emulator (and, on the bench, against the real device).
//!
//! A check never panics: it returns a [`ContractFailure`] naming the check and what was seen,
//! so a test can `unwrap()` it and a bring-up tool can print it. The device's time is moved by
//! a [`Harness`] the caller provides: for a simulated device, stepping the simulated world on
//! a manual clock; for a driver against an emulator, advancing the manual clock and letting
//! I/O run.
//!
//! ```
//! use core::time::Duration;
//! use tandem_hal::contract::{self, Harness};
//! # use tandem_hal::{ErrorType, HapticDevice, HapticInfo, HapticSample, Isometry3, Vector3,
//! #     Buttons, ManualClock, Clock, CommandError};
//! # struct Still { clock: ManualClock, force: Vector3<f64> }
//! # impl ErrorType for Still { type Error = CommandError; }
//! # impl HapticDevice for Still {
//! #     fn sample(&mut self) -> Result<HapticSample, CommandError> {
//! #         Ok(HapticSample { stamp: self.clock.now(), pose: Isometry3::identity(),
//! #             velocity: Vector3::zeros(), angular_velocity: Vector3::zeros(),
//! #             buttons: Buttons::NONE })
//! #     }
//! #     fn set_force(&mut self, f: Vector3<f64>) -> Result<(), CommandError> {
//! #         tandem_hal::haptic::check_force(&f, 3.3)?; self.force = f; Ok(())
//! #     }
//! #     fn info(&self) -> HapticInfo {
//! #         HapticInfo { model: "still", workspace_half_extents: Vector3::repeat(0.1),
//! #             max_force: 3.3, renders_torque: false, rate_hz: 1000.0 }
//! #     }
//! # }
//! struct ClockHarness(ManualClock);
//! impl Harness for ClockHarness {
//!     fn advance(&mut self, dt: Duration) { self.0.advance(dt) }
//! }
//! let clock = ManualClock::new();
//! let mut device = Still { clock: clock.clone(), force: Vector3::zeros() };
//! let report = contract::haptic_device(&mut device, &mut ClockHarness(clock),
//!     &contract::HapticOptions::default()).unwrap();
//! assert!(report.checks > 0);
//! ```

mod arm;
mod base;
mod camera;
mod haptic;

pub use arm::{ArmOptions, joint_arm};
pub use base::{BaseOptions, omni_base};
pub use camera::{CameraOptions, flying_camera};
pub use haptic::{HapticOptions, haptic_device};

use core::fmt;
use core::time::Duration;

use crate::error::{Error, ErrorKind};
use crate::time::MonoTime;

/// Moves the device's time forward for the contract checks.
pub trait Harness {
    /// Lets `dt` of device time pass: step a simulated world, or advance a manual clock and let
    /// the driver's I/O run. Returns when the device's state reflects the new time.
    fn advance(&mut self, dt: Duration);
}

impl<F: FnMut(Duration) + ?Sized> Harness for F {
    fn advance(&mut self, dt: Duration) {
        self(dt)
    }
}

/// A contract check that did not hold.
#[derive(Clone, Debug, PartialEq)]
pub struct ContractFailure {
    /// The check's name, for example `base.rejects_twist_beyond_limits`.
    pub check: &'static str,
    /// What was expected and what was seen.
    pub detail: String,
}

impl fmt::Display for ContractFailure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "contract check `{}` failed: {}", self.check, self.detail)
    }
}

impl std::error::Error for ContractFailure {}

/// What a passing suite ran.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ContractReport {
    /// The names of the checks that passed, in order.
    pub passed: Vec<&'static str>,
    /// How many checks passed.
    pub checks: usize,
}

impl ContractReport {
    fn pass(&mut self, check: &'static str) {
        self.passed.push(check);
        self.checks += 1;
    }
}

/// The result of a contract suite.
pub type ContractResult = Result<ContractReport, ContractFailure>;

fn fail(check: &'static str, detail: impl Into<String>) -> ContractFailure {
    ContractFailure {
        check,
        detail: detail.into(),
    }
}

fn ensure(
    check: &'static str,
    condition: bool,
    detail: impl FnOnce() -> String,
) -> Result<(), ContractFailure> {
    if condition {
        Ok(())
    } else {
        Err(fail(check, detail()))
    }
}

/// A call that must succeed.
fn ok<T, E: Error>(check: &'static str, what: &str, r: Result<T, E>) -> Result<T, ContractFailure> {
    r.map_err(|e| fail(check, format!("{what} failed: {e} (kind {})", e.kind())))
}

/// A call that must fail with `kind`.
fn refused<T: fmt::Debug, E: Error>(
    check: &'static str,
    what: &str,
    kind: ErrorKind,
    r: Result<T, E>,
) -> Result<(), ContractFailure> {
    match r {
        Ok(v) => Err(fail(
            check,
            format!("{what} was accepted ({v:?}); expected a `{kind}` error"),
        )),
        Err(e) if e.kind() == kind => Ok(()),
        Err(e) => Err(fail(
            check,
            format!(
                "{what} failed with kind `{}` ({e}); expected `{kind}`",
                e.kind()
            ),
        )),
    }
}

/// Checks that stamps advanced across an [`Harness::advance`].
fn stamps_advance(
    check: &'static str,
    before: MonoTime,
    after: MonoTime,
) -> Result<(), ContractFailure> {
    ensure(check, after > before, || {
        format!("state stamp did not advance: {before} then {after}")
    })
}

/// Advances in `step`s until `done` holds or `timeout` of device time has passed; returns the
/// device time waited.
fn advance_until<H: Harness + ?Sized>(
    harness: &mut H,
    step: Duration,
    timeout: Duration,
    mut done: impl FnMut() -> Result<bool, ContractFailure>,
) -> Result<Option<Duration>, ContractFailure> {
    let mut waited = Duration::ZERO;
    loop {
        if done()? {
            return Ok(Some(waited));
        }
        if waited >= timeout {
            return Ok(None);
        }
        harness.advance(step);
        waited += step;
    }
}
