//! Errors of the EtherCAT base.

use tandem_hal::{CommandError, ErrorKind, InvalidConfig};

/// What went wrong with the EtherCAT base. Each variant carries the values that explain it.
#[derive(Debug, Clone, thiserror::Error)]
#[non_exhaustive]
pub enum EthercatError {
    /// The configuration is unusable.
    #[error("EtherCAT base configuration: {0}")]
    Config(#[from] InvalidConfig),
    /// The network interface could not be opened (missing, or no CAP_NET_RAW).
    #[error(
        "EtherCAT: cannot open interface `{interface}`: {reason} (raw sockets need root or CAP_NET_RAW)"
    )]
    Interface {
        /// The interface name.
        interface: String,
        /// The operating system's message.
        reason: String,
    },
    /// ethercrab failed during a step of the start-up or the cycle.
    #[error("EtherCAT: {step} failed: {source}")]
    Bus {
        /// What the master was doing.
        step: &'static str,
        /// ethercrab's error.
        source: ethercrab::error::Error,
    },
    /// The chain does not have the drives the configuration expects.
    #[error("EtherCAT: found {found} SubDevices, the configuration expects {expected} drives")]
    DriveCount {
        /// SubDevices found on the line.
        found: usize,
        /// Drives configured.
        expected: usize,
    },
    /// A SubDevice is not the drive the configuration names for its position.
    #[error(
        "EtherCAT: SubDevice {index} (address {address:#06x}, `{name}`) has vendor {vendor_id:#010x} product {product_code:#010x} revision {revision:#x} serial {serial:#x}, the configuration expects {expected:?}"
    )]
    Identity {
        /// Position in the chain (= wheel).
        index: usize,
        /// Configured station address.
        address: u16,
        /// Its SII name.
        name: String,
        /// Vendor id found.
        vendor_id: u32,
        /// Product code found.
        product_code: u32,
        /// Revision found.
        revision: u32,
        /// Serial number found.
        serial: u32,
        /// What was expected.
        expected: crate::config::ExpectedDrive,
    },
    /// A drive's process image is not the CSV layout after mapping.
    #[error(
        "EtherCAT: drive {wheel} maps {inputs} input and {outputs} output bytes, CSV needs {want_inputs} and {want_outputs}"
    )]
    Mapping {
        /// The wheel.
        wheel: usize,
        /// Input bytes mapped.
        inputs: usize,
        /// Output bytes mapped.
        outputs: usize,
        /// Input bytes needed (CsvTxPdo).
        want_inputs: usize,
        /// Output bytes needed (CsvRxPdo).
        want_outputs: usize,
    },
    /// A drive did not take CSV: 0x6061 shows another mode after 0x6060 = 9.
    #[error("EtherCAT: drive {wheel} shows mode {mode} in 0x6061 after 0x6060 = 9 (CSV)")]
    ModeNotAccepted {
        /// The wheel.
        wheel: usize,
        /// 0x6061 as read.
        mode: i8,
    },
    /// `sync = "dc-sync0"` but a drive cannot generate SYNC0 (no enhanced DC sync in 0x0008).
    #[error(
        "EtherCAT: drive {wheel} (address {address:#06x}, `{name}`) cannot run DC SYNC0; set `sync = \"free-run\"` or `\"auto\"`"
    )]
    NoSync0 {
        /// The wheel.
        wheel: usize,
        /// Configured station address.
        address: u16,
        /// Its SII name.
        name: String,
    },
    /// A drive did not enter OP: it refused (the AL status error indicator) or the state
    /// timeout ran out. The AL status code says why, e.g. 0x0030 (invalid DC SYNC
    /// configuration: the drive wants `sync = "dc-sync0"`), 0x001D/0x001E (process data).
    #[error(
        "EtherCAT: drive {wheel} (address {address:#06x}, `{name}`) did not enter OP: it is in {state}, AL status code {code:#06x} ({meaning})"
    )]
    OpRefused {
        /// The wheel.
        wheel: usize,
        /// Configured station address.
        address: u16,
        /// Its SII name.
        name: String,
        /// Its AL state.
        state: String,
        /// 0x0134.
        code: u16,
        /// ETG.1000.6's name for the code.
        meaning: String,
    },
    /// The SM watchdog could not be set up on a drive: it has no output sync manager, or
    /// the watchdog registers did not keep what was written.
    #[error(
        "EtherCAT: drive {wheel} (address {address:#06x}, `{name}`): the SM watchdog is not set up: {reason}"
    )]
    Watchdog {
        /// The wheel.
        wheel: usize,
        /// Configured station address.
        address: u16,
        /// Its SII name.
        name: String,
        /// What is missing.
        reason: String,
    },
    /// No SubDevice at the position asked for.
    #[error("EtherCAT: no SubDevice at position {position}: the chain has {found}")]
    NoSuchSubDevice {
        /// The position asked for, from 0.
        position: usize,
        /// SubDevices found.
        found: usize,
    },
    /// An SDO download of a length ethercrab cannot write.
    #[error("EtherCAT: an SDO download of {len} bytes; ethercrab writes 1, 2 or 4 (expedited)")]
    SdoLength {
        /// The length asked for.
        len: usize,
    },
    /// The working counter of the cyclic exchange was wrong: a SubDevice is gone or not in OP.
    /// The base quick-stops and refuses motion until `enable`.
    #[error("EtherCAT: working counter {got}, expected {expected}: a SubDevice is lost or left OP")]
    WorkingCounter {
        /// The working counter received (0 when the frame did not come back).
        got: u16,
        /// 3 per drive (LRW: read +1, write +2).
        expected: u16,
    },
    /// A twist was refused: beyond the limits or not finite.
    #[error("EtherCAT base: command refused")]
    Command(#[from] CommandError),
    /// A command is refused in the current state.
    #[error("EtherCAT base: `{command}` refused: {reason}")]
    NotReady {
        /// The command.
        command: &'static str,
        /// Why.
        reason: &'static str,
    },
    /// A drive stayed in fault through the fault resets since the previous `enable`.
    #[error("EtherCAT: drive {wheel} stays in fault {code:#06x} after {attempts} fault resets")]
    FaultNotReset {
        /// The wheel.
        wheel: usize,
        /// 0x603F.
        code: u16,
        /// Resets tried.
        attempts: u32,
    },
    /// The cyclic thread of a spawned base has stopped.
    #[error("EtherCAT: the cycle thread has stopped: {reason}")]
    Stopped {
        /// Why it stopped.
        reason: String,
    },
}

impl tandem_hal::Error for EthercatError {
    fn kind(&self) -> ErrorKind {
        match self {
            EthercatError::Config(_)
            | EthercatError::NotReady { .. }
            | EthercatError::NoSuchSubDevice { .. }
            | EthercatError::SdoLength { .. } => ErrorKind::Rejected,
            EthercatError::Interface { .. } | EthercatError::Stopped { .. } => {
                ErrorKind::Disconnected
            }
            EthercatError::Bus { source, .. } => match source {
                ethercrab::error::Error::Timeout(_) => ErrorKind::Timeout,
                ethercrab::error::Error::WorkingCounter { .. }
                | ethercrab::error::Error::SendFrame
                | ethercrab::error::Error::ReceiveFrame
                | ethercrab::error::Error::PartialSend { .. } => ErrorKind::Disconnected,
                _ => ErrorKind::Protocol,
            },
            EthercatError::DriveCount { .. }
            | EthercatError::Identity { .. }
            | EthercatError::Mapping { .. }
            | EthercatError::ModeNotAccepted { .. }
            | EthercatError::NoSync0 { .. }
            | EthercatError::OpRefused { .. }
            | EthercatError::Watchdog { .. } => ErrorKind::Protocol,
            EthercatError::WorkingCounter { .. } => ErrorKind::Disconnected,
            EthercatError::Command(source) => tandem_hal::Error::kind(source),
            EthercatError::FaultNotReset { .. } => ErrorKind::Fault,
        }
    }
}

pub(crate) fn bus(step: &'static str) -> impl FnOnce(ethercrab::error::Error) -> EthercatError {
    move |source| EthercatError::Bus { step, source }
}
