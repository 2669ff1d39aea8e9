//! The two-level error scheme: every driver has its own precise error enum, and each
//! of its values reports a generic [`ErrorKind`] that the controller acts on without knowing
//! the driver.
//!
//! # One table for every driver
//!
//! The same condition maps to the same kind in every driver and emulator
//! (`tests/tests/error_kinds.rs` checks the first three rows for each of them):
//!
//! | condition | kind | why |
//! |---|---|---|
//! | bad configuration: a value out of range or malformed ([`InvalidConfig`](crate::InvalidConfig)), or a file it names that cannot be read (firmware, capture) | [`Rejected`](ErrorKind::Rejected) | Nothing was applied and trying again cannot help: the input must change, as for a refused command. Not `Disconnected`: no link was lost, and reconnecting would fail the same way. Not `Other`: the cause is known. |
//! | I/O failure: a socket, serial port, network interface or I/O thread cannot be opened or used; a stream closed; a device unplugged; a peer silent past the driver's separate disconnect limit (`disconnect_after`, a lost CANopen heartbeat) | [`Disconnected`](ErrorKind::Disconnected) | The link is gone until it is opened again; tools give up on it (`tandem haptic` stops). |
//! | timeout: an awaited answer, handshake or sample later than its deadline, on the driver's clock (stale state, an unanswered SDO or bring-up step, a connect or first frame not in time) | [`Timeout`](ErrorKind::Timeout) | The link is kept (or re-opened by the driver itself) and a later call may succeed. |
//! | protocol violation or malformed data: a bad frame, checksum or id, an unexpected device on the bus | [`Protocol`](ErrorKind::Protocol) | The peer is not speaking what the driver expects; retrying the same exchange gives the same answer. |
//! | device fault: the device reports a fault of its own (drive fault that does not reset, motor cut-out) | [`Fault`](ErrorKind::Fault) | Only the device, or the operator, can clear it. |
//! | refused command: not valid in the device's state, or not a finite value | [`Rejected`](ErrorKind::Rejected) | Nothing was applied; the device keeps its previous command. |
//! | limit exceeded: a command beyond the device's documented limits | [`LimitExceeded`](ErrorKind::LimitExceeded) | Nothing was applied; the device keeps its previous command. |
//! | emergency stop active | [`EStop`](ErrorKind::EStop) | The supervisor latches its emergency stop. |
//!
//! The supervisor (`tandem_controller::supervisor`, `docs/controller.md` §6) latches
//! `Mode::Fault` on every kind but `EStop`, which latches `Mode::EStop`; the kind then tells
//! the operator, in the fault cause, what to do about it: fix the input (`Rejected`,
//! `LimitExceeded`), restore the link (`Disconnected`), wait or look at the link's load
//! (`Timeout`), or look at the device (`Protocol`, `Fault`). That is why a bad configuration
//! is `Rejected`: it must never latch an emergency stop, and only a change of the input clears
//! it.

use core::fmt;

/// An error of a device implementation.
///
/// Implement it for each driver's error enum. Generic code (the controller's supervisor, the
/// contract suite) only looks at [`kind`](Error::kind); the `Display` text and the `source`
/// chain are for people.
pub trait Error: std::error::Error + Send + Sync + 'static {
    /// The generic category of this error.
    fn kind(&self) -> ErrorKind;
}

/// What went wrong, in terms a controller can act on; the module documentation's table says
/// which condition maps to which kind.
///
/// The supervisor's policy, for reference: `EStop` latches the emergency stop; every other
/// kind holds the system and latches a fault. `Rejected` and `LimitExceeded` also mean the
/// command was not applied (a bug in the caller, a bad configuration or a device not ready).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum ErrorKind {
    /// A device did not answer or produce data within its deadline; the link is kept and a
    /// later call may succeed.
    Timeout,
    /// The link to the device is gone: an I/O failure (socket closed or not bindable, USB
    /// unplugged), or silence past the driver's disconnect limit.
    Disconnected,
    /// The device refused the command in its current state (not enabled, not in command mode,
    /// in emergency), the command was not a valid value (NaN, infinite), or the configuration
    /// is unusable. Nothing was applied.
    Rejected,
    /// The command lies beyond the device's documented limits. Nothing was applied; the
    /// device keeps its previous command.
    LimitExceeded,
    /// An emergency stop is active.
    EStop,
    /// The device spoke the protocol wrongly (malformed frame, bad checksum, wrong id).
    Protocol,
    /// The device reports a fault of its own (drive fault, motor cut-out).
    Fault,
    /// Anything else.
    Other,
}

impl ErrorKind {
    /// A short lowercase name, as used in logs and JSON output.
    pub const fn as_str(self) -> &'static str {
        match self {
            ErrorKind::Timeout => "timeout",
            ErrorKind::Disconnected => "disconnected",
            ErrorKind::Rejected => "rejected",
            ErrorKind::LimitExceeded => "limit exceeded",
            ErrorKind::EStop => "emergency stop",
            ErrorKind::Protocol => "protocol",
            ErrorKind::Fault => "fault",
            ErrorKind::Other => "other",
        }
    }
}

impl fmt::Display for ErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl Error for core::convert::Infallible {
    fn kind(&self) -> ErrorKind {
        match *self {}
    }
}

/// Gives a device trait its associated error type (the embedded-hal `ErrorType` shape).
pub trait ErrorType {
    /// The error this device returns.
    type Error: Error;
}

impl<T: ErrorType + ?Sized> ErrorType for &mut T {
    type Error = T::Error;
}

impl<T: ErrorType + ?Sized> ErrorType for Box<T> {
    type Error = T::Error;
}

/// Why a command value was refused before it reached the device; a building block that
/// drivers and simulated devices wrap in their own error enums.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CommandError {
    /// A component of the command is NaN or infinite.
    #[error("command component `{component}` is not finite ({value})")]
    NotFinite {
        /// Which component (for example `vx` or `q3`).
        component: &'static str,
        /// The value received.
        value: f64,
    },
    /// A component of the command lies beyond its limit.
    #[error("command component `{component}` = {value} exceeds its limit {limit}")]
    LimitExceeded {
        /// Which component (for example `vx` or `q3`).
        component: &'static str,
        /// The value received, in the command's unit.
        value: f64,
        /// The limit it exceeds, in the same unit (a magnitude, or the bound crossed).
        limit: f64,
    },
}

impl Error for CommandError {
    fn kind(&self) -> ErrorKind {
        match self {
            CommandError::NotFinite { .. } => ErrorKind::Rejected,
            CommandError::LimitExceeded { .. } => ErrorKind::LimitExceeded,
        }
    }
}

/// Checks that `value` is finite and `|value| <= limit` (with a relative tolerance of 1e-9 so
/// that a value clamped to the limit passes).
///
/// # Errors
/// [`CommandError::NotFinite`] or [`CommandError::LimitExceeded`].
pub fn check_magnitude(
    component: &'static str,
    value: f64,
    limit: f64,
) -> Result<(), CommandError> {
    check_finite(component, value)?;
    if value.abs() > limit * (1.0 + 1e-9) {
        return Err(CommandError::LimitExceeded {
            component,
            value,
            limit,
        });
    }
    Ok(())
}

/// Checks that `min <= value <= max` (with an absolute tolerance of 1e-12).
///
/// # Errors
/// [`CommandError::NotFinite`] or [`CommandError::LimitExceeded`] naming the bound crossed.
pub fn check_range(
    component: &'static str,
    value: f64,
    min: f64,
    max: f64,
) -> Result<(), CommandError> {
    check_finite(component, value)?;
    if value < min - 1e-12 {
        return Err(CommandError::LimitExceeded {
            component,
            value,
            limit: min,
        });
    }
    if value > max + 1e-12 {
        return Err(CommandError::LimitExceeded {
            component,
            value,
            limit: max,
        });
    }
    Ok(())
}

/// Checks that `value` is finite.
///
/// # Errors
/// [`CommandError::NotFinite`].
pub fn check_finite(component: &'static str, value: f64) -> Result<(), CommandError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(CommandError::NotFinite { component, value })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn command_errors_map_to_their_kinds() {
        let nan = check_magnitude("vx", f64::NAN, 1.0).unwrap_err();
        assert_eq!(nan.kind(), ErrorKind::Rejected);
        let big = check_magnitude("vx", 1.5, 1.0).unwrap_err();
        assert_eq!(big.kind(), ErrorKind::LimitExceeded);
        assert_eq!(
            big.to_string(),
            "command component `vx` = 1.5 exceeds its limit 1"
        );
        assert!(check_magnitude("vx", -1.0, 1.0).is_ok());
        assert!(check_range("q1", -2.0, -1.0, 1.0).is_err());
        assert!(check_range("q1", 1.0, -1.0, 1.0).is_ok());
        assert!(check_range("q1", f64::INFINITY, -1.0, 1.0).is_err());
    }
}
