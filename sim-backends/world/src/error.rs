//! The simulated devices' error type.

use tandem_hal::{CommandError, ErrorKind};

/// An error of a simulated device.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SimError {
    /// The command value was refused (not finite, or beyond the device's limits).
    #[error("{device}: command refused")]
    Command {
        /// Which simulated device.
        device: &'static str,
        /// Why.
        #[source]
        source: CommandError,
    },
    /// The device is not in a state that accepts this command.
    #[error("{device}: `{command}` refused while {state}")]
    NotReady {
        /// Which simulated device.
        device: &'static str,
        /// The command refused.
        command: &'static str,
        /// The state that refuses it.
        state: &'static str,
    },
    /// A drive fault was injected and not yet reset.
    #[error("{device}: drive of wheel {wheel} in fault (error code {code:#06x})")]
    DriveFault {
        /// Which simulated device.
        device: &'static str,
        /// The faulted wheel.
        wheel: usize,
        /// The injected CiA 402 error code.
        code: u16,
    },
    /// The link was severed by [`SimLink::disconnect`](crate::SimLink) fault injection.
    #[error("{device}: disconnected")]
    Disconnected {
        /// Which simulated device.
        device: &'static str,
    },
}

impl tandem_hal::Error for SimError {
    fn kind(&self) -> ErrorKind {
        match self {
            SimError::Command { source, .. } => tandem_hal::Error::kind(source),
            SimError::NotReady { .. } => ErrorKind::Rejected,
            SimError::DriveFault { .. } => ErrorKind::Fault,
            SimError::Disconnected { .. } => ErrorKind::Disconnected,
        }
    }
}

impl SimError {
    pub(crate) fn command(device: &'static str) -> impl FnOnce(CommandError) -> SimError {
        move |source| SimError::Command { device, source }
    }
}
