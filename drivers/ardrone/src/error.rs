//! The driver's error type.

use core::time::Duration;

use tandem_hal::{CommandError, ErrorKind, FlightState, InvalidConfig};

/// An error of the AR.Drone driver.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ArDroneError {
    /// The configuration is unusable.
    #[error("AR.Drone configuration: {0}")]
    Config(#[from] InvalidConfig),
    /// A socket could not be opened or used.
    #[error("AR.Drone: {operation} failed: {source}")]
    Io {
        /// What the driver was doing (`bind the navdata socket`, `connect to 192.168.1.1:5559`).
        operation: String,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// No navdata has arrived since the driver started: the drone is off, out of range, or at
    /// another address.
    #[error(
        "AR.Drone: no navdata from {address} yet (waited {waited:?}); is the drone on and this host on its network?"
    )]
    NotConnected {
        /// The drone's navdata address.
        address: core::net::SocketAddr,
        /// Time since the driver started.
        waited: Duration,
    },
    /// Navdata stopped: the drone's state is stale and the driver is reconnecting.
    #[error("AR.Drone: no navdata for {silent:?} (limit {limit:?}); reconnecting")]
    Stale {
        /// Time since the last accepted navdata.
        silent: Duration,
        /// The configured `stale_after`.
        limit: Duration,
    },
    /// The command value was refused before it was sent.
    #[error("AR.Drone: command refused")]
    Command(#[source] CommandError),
    /// The command makes no sense in the drone's current state.
    #[error("AR.Drone: `{command}` refused while {}{reason}", state.as_str())]
    NotReady {
        /// The command refused.
        command: &'static str,
        /// The flight state that refuses it.
        state: FlightState,
        /// More detail, starting with `: ` when present.
        reason: &'static str,
    },
    /// A configuration key or value the AT syntax cannot carry (a quote, CR or LF).
    #[error("AR.Drone: configuration `{key}` = `{value}` cannot be sent: {reason}")]
    BadConfigValue {
        /// The key.
        key: String,
        /// The value.
        value: String,
        /// Why.
        reason: &'static str,
    },
    /// The configuration dump did not arrive in time.
    #[error("AR.Drone: no configuration dump on the control port within {0:?}")]
    ConfigDumpTimeout(Duration),
    /// The configuration dump could not be read.
    #[error("AR.Drone: bad configuration dump: {0}")]
    ConfigDump(#[from] crate::config_dump::ConfigDumpError),
}

impl tandem_hal::Error for ArDroneError {
    fn kind(&self) -> ErrorKind {
        match self {
            ArDroneError::Config(_) | ArDroneError::BadConfigValue { .. } => ErrorKind::Rejected,
            ArDroneError::Io { .. } | ArDroneError::NotConnected { .. } => ErrorKind::Disconnected,
            ArDroneError::Stale { .. } | ArDroneError::ConfigDumpTimeout(_) => ErrorKind::Timeout,
            ArDroneError::Command(source) => tandem_hal::Error::kind(source),
            ArDroneError::NotReady { .. } => ErrorKind::Rejected,
            ArDroneError::ConfigDump(_) => ErrorKind::Protocol,
        }
    }
}

impl ArDroneError {
    pub(crate) fn io(operation: impl Into<String>) -> impl FnOnce(std::io::Error) -> ArDroneError {
        let operation = operation.into();
        move |source| ArDroneError::Io { operation, source }
    }
}
