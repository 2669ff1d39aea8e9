//! The base driver's error type.

use core::time::Duration;
use std::sync::Arc;

use tandem_hal::{CommandError, ErrorKind, InvalidConfig};

use crate::frame::NodeId;
use crate::sdo::SdoError;

/// An error of the CANopen omni base.
#[derive(Debug, Clone, thiserror::Error)]
#[non_exhaustive]
pub enum CanOpenError {
    /// The configuration is unusable.
    #[error("CANopen base configuration: {0}")]
    Config(#[from] InvalidConfig),
    /// The poll thread of a spawned base could not start.
    #[error("CANopen base: the poll thread: {reason}")]
    Stopped {
        /// Why.
        reason: String,
    },
    /// The transport failed.
    #[error("CANopen base: the CAN bus failed while {operation}")]
    Bus {
        /// What the driver was doing (`sending`, `receiving`).
        operation: &'static str,
        /// The transport's error kind.
        kind: ErrorKind,
        /// The transport's error.
        #[source]
        source: Arc<dyn std::error::Error + Send + Sync>,
    },
    /// The twist was refused before it was sent.
    #[error("CANopen base: command refused")]
    Command(#[source] CommandError),
    /// The command makes no sense in the base's state.
    #[error("CANopen base: `{command}` refused: {reason}")]
    NotReady {
        /// The command refused.
        command: &'static str,
        /// Why (`not enabled`, `quick stop latched`, `drive fault`, ...).
        reason: &'static str,
    },
    /// A drive's heartbeat stopped.
    #[error(
        "CANopen base: the drive of wheel {wheel} (node {node}) sent no heartbeat for {silent:?} (limit {timeout:?})"
    )]
    NodeLost {
        /// The wheel, in configuration order.
        wheel: usize,
        /// Its node id.
        node: NodeId,
        /// Time since its last heartbeat.
        silent: Duration,
        /// The configured heartbeat timeout.
        timeout: Duration,
    },
    /// A drive's SDO configuration failed; it is retried after the configured delay.
    #[error(
        "CANopen base: configuring the drive of wheel {wheel} (node {node}) failed at `{step}`"
    )]
    Configuration {
        /// The wheel.
        wheel: usize,
        /// Its node id.
        node: NodeId,
        /// The configuration step (`read 0x1000 device type`, `map TPDO1`, ...).
        step: &'static str,
        /// The SDO error.
        #[source]
        source: SdoError,
    },
    /// A node is not a CiA 402 drive (device type 0x1000 low 16 bits not 402), or does not
    /// take mode 9 (CSV).
    #[error(
        "CANopen base: node {node} of wheel {wheel} is not a CiA 402 CSV drive: {what} = 0x{value:08X}"
    )]
    NotADrive {
        /// The wheel.
        wheel: usize,
        /// Its node id.
        node: NodeId,
        /// What was read (`device type 0x1000`, `mode display 0x6061`).
        what: &'static str,
        /// The value read.
        value: u32,
    },
    /// A drive stays in fault through repeated fault resets.
    #[error(
        "CANopen base: the drive of wheel {wheel} (node {node}) stays in fault 0x{code:04X} after {attempts} fault resets"
    )]
    FaultNotReset {
        /// The wheel.
        wheel: usize,
        /// Its node id.
        node: NodeId,
        /// The error code (0x603F or EMCY).
        code: u16,
        /// Fault resets sent since the previous `enable`.
        attempts: u32,
    },
}

impl tandem_hal::Error for CanOpenError {
    fn kind(&self) -> ErrorKind {
        match self {
            CanOpenError::Config(_) | CanOpenError::NotReady { .. } => ErrorKind::Rejected,
            CanOpenError::Bus { kind, .. } => *kind,
            CanOpenError::Command(source) => tandem_hal::Error::kind(source),
            CanOpenError::NodeLost { .. } | CanOpenError::Stopped { .. } => ErrorKind::Disconnected,
            CanOpenError::Configuration { source, .. } => match source {
                SdoError::Timeout { .. } => ErrorKind::Timeout,
                _ => ErrorKind::Protocol,
            },
            CanOpenError::NotADrive { .. } => ErrorKind::Protocol,
            CanOpenError::FaultNotReset { .. } => ErrorKind::Fault,
        }
    }
}
