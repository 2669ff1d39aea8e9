//! Errors of the Inverse3 driver and its service emulator.

use core::time::Duration;

use tandem_hal::{CommandError, ErrorKind, InvalidConfig};

/// Why the WebSocket link ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LinkEnd {
    /// The service closed the socket (close frame or end of stream).
    Closed,
    /// A read or write on the socket failed.
    Failed,
    /// The driver stopped the link (drop or reconnect).
    Stopped,
}

/// An error of [`Haply`](super::Haply).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum HaplyError {
    /// The configuration is invalid.
    #[error("invalid [haptic.haply] configuration: {0}")]
    Config(#[from] InvalidConfig),
    /// The WebSocket to the service could not be opened.
    #[error("cannot reach the Inverse Service at {url}")]
    Connect {
        /// The URL tried.
        url: String,
        /// What tungstenite reported.
        #[source]
        source: Box<tokio_tungstenite::tungstenite::Error>,
    },
    /// No inventory frame arrived within the connect timeout (wall time).
    #[error("no inventory from {url} within {waited:?}")]
    NoInventory {
        /// The URL tried.
        url: String,
        /// How long the driver waited.
        waited: Duration,
    },
    /// The service's inventory has no Inverse3 matching the configured selection.
    #[error("no Inverse3 {wanted} among {available:?}")]
    DeviceNotFound {
        /// The selection (`id 049D` or `index 2`).
        wanted: String,
        /// The device ids the service listed.
        available: Vec<String>,
    },
    /// The socket ended; `sample()` keeps returning this until `reconnect()` succeeds.
    #[error("link to the Inverse Service ended ({end:?})")]
    LinkEnded {
        /// How it ended.
        end: LinkEnd,
    },
    /// No state frame for the selected device for longer than `disconnect_after`, on the
    /// injected clock.
    #[error("no Inverse3 state for {silent_for:?} (limit {limit:?})")]
    Silent {
        /// Time since the newest state frame.
        silent_for: Duration,
        /// The configured limit.
        limit: Duration,
    },
    /// The newest state is older than `stale_after`, on the injected clock.
    #[error("Inverse3 state is {age:?} old (limit {limit:?})")]
    Stale {
        /// Age of the newest state.
        age: Duration,
        /// The configured limit.
        limit: Duration,
    },
    /// A force command was refused (not finite, or beyond `max_force`).
    #[error(transparent)]
    Command(#[from] CommandError),
    /// The I/O thread or its runtime could not be started.
    #[error("cannot start the Haply I/O thread")]
    Thread(#[source] std::io::Error),
}

impl tandem_hal::Error for HaplyError {
    fn kind(&self) -> ErrorKind {
        match self {
            HaplyError::Config(_) => ErrorKind::Rejected,
            HaplyError::Thread(_)
            | HaplyError::Connect { .. }
            | HaplyError::DeviceNotFound { .. }
            | HaplyError::LinkEnded { .. }
            | HaplyError::Silent { .. } => ErrorKind::Disconnected,
            HaplyError::NoInventory { .. } | HaplyError::Stale { .. } => ErrorKind::Timeout,
            HaplyError::Command(e) => tandem_hal::Error::kind(e),
        }
    }
}
