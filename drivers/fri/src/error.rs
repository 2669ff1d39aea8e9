//! The remote's error type.

use core::time::Duration;

use tandem_hal::{CommandError, ErrorKind, InvalidConfig, LinkMode, LinkQuality};

/// An error of the FRI remote.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FriError {
    /// The configuration is unusable.
    #[error("FRI configuration: {0}")]
    Config(#[from] InvalidConfig),
    /// A socket could not be opened or used.
    #[error("FRI: {operation} failed: {source}")]
    Io {
        /// What the remote was doing.
        operation: String,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// No measurement has arrived yet: the KRC has not opened FRI (`friOpen`) towards this
    /// host and port.
    #[error(
        "FRI: no measurement from the KRC at {krc} yet (waited {waited:?}); has KRL called friOpen with this host and port?"
    )]
    NotConnected {
        /// The configured KRC address.
        krc: core::net::IpAddr,
        /// Time since the remote started.
        waited: Duration,
    },
    /// Measurements stopped.
    #[error("FRI: no measurement for {silent:?} (limit {limit:?})")]
    Stale {
        /// Time since the last measurement.
        silent: Duration,
        /// The configured `stale_after`.
        limit: Duration,
    },
    /// The target was refused before it was sent.
    #[error("FRI: command refused")]
    Command(#[source] CommandError),
    /// The KRC does not execute commands now.
    #[error("FRI: commands are not executed: link {mode:?}, quality {quality:?}, drives {}", if *powered { "on" } else { "off" })]
    NotCommanding {
        /// The interface state.
        mode: LinkMode,
        /// The KRC's rating of the link.
        quality: LinkQuality,
        /// Whether the drives are powered.
        powered: bool,
    },
}

impl tandem_hal::Error for FriError {
    fn kind(&self) -> ErrorKind {
        match self {
            FriError::Config(_) | FriError::NotCommanding { .. } => ErrorKind::Rejected,
            FriError::Io { .. } | FriError::NotConnected { .. } => ErrorKind::Disconnected,
            FriError::Stale { .. } => ErrorKind::Timeout,
            FriError::Command(source) => tandem_hal::Error::kind(source),
        }
    }
}

impl FriError {
    pub(crate) fn io(operation: impl Into<String>) -> impl FnOnce(std::io::Error) -> FriError {
        let operation = operation.into();
        move |source| FriError::Io { operation, source }
    }
}
