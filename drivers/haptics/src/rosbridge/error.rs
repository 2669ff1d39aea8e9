//! The rosbridge driver's error type.

use core::time::Duration;

use tandem_hal::{CommandError, ErrorKind, InvalidConfig};

/// Why the WebSocket to rosbridge closed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum CloseCause {
    /// The server sent a close frame (its code, if it gave one).
    ClosedByServer {
        /// The WebSocket close code.
        code: Option<u16>,
    },
    /// The stream ended without a close frame (server killed, connection dropped).
    EndOfStream,
    /// Reading failed (reset, protocol violation).
    ReadFailed,
    /// Sending failed.
    WriteFailed,
    /// The driver was shut down.
    Shutdown,
}

/// An error of [`RosbridgeOmni`](super::RosbridgeOmni).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RosbridgeError {
    /// The configuration is unusable.
    #[error("rosbridge configuration: {0}")]
    Config(#[from] InvalidConfig),
    /// The I/O thread or its runtime could not be started.
    #[error("rosbridge: {operation} failed")]
    Io {
        /// What the driver was doing.
        operation: &'static str,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// The WebSocket handshake failed.
    #[error("rosbridge: cannot connect to {url}")]
    Connect {
        /// The server's URL.
        url: String,
        /// The WebSocket error.
        #[source]
        source: Box<tokio_tungstenite::tungstenite::Error>,
    },
    /// The WebSocket handshake did not finish in time.
    #[error("rosbridge: no answer from {url} within {waited:?}")]
    ConnectTimeout {
        /// The server's URL.
        url: String,
        /// The configured `connect_timeout`.
        waited: Duration,
    },
    /// Connected, but no pose has arrived yet (is the Omni node running, and the pose topic
    /// right?).
    #[error("rosbridge: no pose yet, {waited:?} after connecting")]
    NoPose {
        /// Time since the connection opened, on the driver's clock.
        waited: Duration,
    },
    /// The newest pose is too old.
    #[error("rosbridge: newest pose is {age:?} old (limit {limit:?})")]
    Stale {
        /// Its age on the driver's clock.
        age: Duration,
        /// The configured `stale_after`.
        limit: Duration,
    },
    /// No pose for so long that the link is taken as gone.
    #[error("rosbridge: no pose for {silent:?} (limit {limit:?})")]
    Silent {
        /// Time since the newest pose (or since connecting), on the driver's clock.
        silent: Duration,
        /// The configured `disconnect_after`.
        limit: Duration,
    },
    /// The WebSocket is closed.
    #[error("rosbridge: connection closed ({cause:?})")]
    Closed {
        /// Why.
        cause: CloseCause,
    },
    /// The force was refused before it was sent.
    #[error("rosbridge: force refused")]
    Command(#[source] CommandError),
}

impl tandem_hal::Error for RosbridgeError {
    fn kind(&self) -> ErrorKind {
        match self {
            RosbridgeError::Config(_) => ErrorKind::Rejected,
            RosbridgeError::Io { .. }
            | RosbridgeError::Connect { .. }
            | RosbridgeError::Silent { .. }
            | RosbridgeError::Closed { .. } => ErrorKind::Disconnected,
            RosbridgeError::ConnectTimeout { .. }
            | RosbridgeError::NoPose { .. }
            | RosbridgeError::Stale { .. } => ErrorKind::Timeout,
            RosbridgeError::Command(source) => tandem_hal::Error::kind(source),
        }
    }
}
