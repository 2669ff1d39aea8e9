//! The Falcon driver's error type.

use core::time::Duration;
use std::path::PathBuf;

use tandem_hal::{CommandError, ErrorKind, InvalidConfig};

use super::kinematics::KinematicsError;

/// A step of the bring-up sequence (`docs/protocols/haptics.md` §1.2, "Bring-up sequence").
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum BringUpStep {
    /// Steps 1–5: purge, latency timer, 9600 baud 8N1, modem lines.
    Configure,
    /// Step 6: `0x0A 0x43 0x0D` answered by `0x0A 0x44 0x2C 0x0D`.
    Handshake,
    /// Steps 7–8: firmware baud rate, `'A'` answered by `'A'`.
    FirmwareMode,
    /// Step 9: the firmware upload, each 62-byte chunk echoed.
    FirmwareUpload,
    /// Step 10 and the check: 1.5 Mbaud, the first valid normal-mode packet.
    NormalMode,
}

impl BringUpStep {
    /// A short name for messages.
    pub const fn as_str(self) -> &'static str {
        match self {
            BringUpStep::Configure => "configure the port",
            BringUpStep::Handshake => "handshake (0x0A 0x43 0x0D)",
            BringUpStep::FirmwareMode => "enter firmware mode ('A')",
            BringUpStep::FirmwareUpload => "upload the firmware",
            BringUpStep::NormalMode => "start normal mode",
        }
    }
}

/// An error of the Novint Falcon driver.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FalconError {
    /// The configuration is unusable.
    #[error("falcon configuration: {0}")]
    Config(#[from] InvalidConfig),
    /// The firmware file is missing or unreadable. It is Novint's and not shipped with tandem.
    #[error(
        "falcon firmware not readable at {path}: the Novint firmware is not shipped with tandem (its licence forbids it); copy the nVent firmware blob (nvent_firmware.bin, 8492 bytes) there or set `haptic.falcon.firmware`"
    )]
    FirmwareMissing {
        /// The configured path.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// The firmware file is empty.
    #[error("falcon firmware at {path} is empty")]
    FirmwareEmpty {
        /// The configured path.
        path: PathBuf,
    },
    /// The serial port cannot be opened (not plugged in, no udev rule, `ftdi_sio` not bound).
    #[error("falcon: cannot open the serial port {path}")]
    Open {
        /// The port path.
        path: String,
        /// The serial port error.
        #[source]
        source: serialport::Error,
    },
    /// The serial port failed while configuring it.
    #[error("falcon: {operation} on {path} failed")]
    Port {
        /// What the driver was doing.
        operation: &'static str,
        /// The port path.
        path: String,
        /// The serial port error.
        #[source]
        source: serialport::Error,
    },
    /// Reading or writing the port failed during the bring-up.
    #[error("falcon: i/o during `{}` on {path}", step.as_str())]
    Io {
        /// The bring-up step.
        step: BringUpStep,
        /// The port path.
        path: String,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// A bring-up step got no (or a wrong) answer within its attempts.
    #[error("falcon: `{}` got no valid answer after {attempts} attempts (last bytes {last:02x?})", step.as_str())]
    NoAnswer {
        /// The bring-up step.
        step: BringUpStep,
        /// Attempts made.
        attempts: u32,
        /// The last bytes received (at most 8).
        last: Vec<u8>,
    },
    /// The firmware echo differed from the chunk sent.
    #[error("falcon: firmware echo differs at byte {offset} (sent {sent:#04x}, got {got:#04x})")]
    FirmwareEcho {
        /// Offset in the firmware file.
        offset: usize,
        /// Byte sent.
        sent: u8,
        /// Byte echoed.
        got: u8,
    },
    /// The serial link failed while running: the device is unplugged or the port closed.
    #[error("falcon: serial link lost")]
    LinkLost {
        /// The operating system's error kind.
        kind: std::io::ErrorKind,
    },
    /// No valid packet for longer than `disconnect_after`.
    #[error("falcon: no valid packet for {silent:?} (limit {limit:?}); device gone")]
    Silent {
        /// Time since the last valid packet.
        silent: Duration,
        /// The configured `disconnect_after`.
        limit: Duration,
    },
    /// No valid packet for longer than `stale_after`.
    #[error("falcon: newest packet is {age:?} old (limit {limit:?})")]
    Stale {
        /// Time since the last valid packet.
        age: Duration,
        /// The configured `stale_after`.
        limit: Duration,
    },
    /// The device is not homed yet: positions are not absolute. Move the grip through its
    /// whole range with homing on.
    #[error("falcon: not homed yet (axes homed: {homed:?}); move the grip through its range")]
    NotHomed {
        /// Which axes have found their index mark.
        homed: [bool; 3],
    },
    /// The encoder angles have no kinematic solution (a bad encoder or a bad homing).
    #[error("falcon: kinematics")]
    Kinematics(#[from] KinematicsError),
    /// The force command was refused before it was queued.
    #[error("falcon: force command refused")]
    Command(#[from] CommandError),
}

impl tandem_hal::Error for FalconError {
    fn kind(&self) -> ErrorKind {
        match self {
            FalconError::Config(_)
            | FalconError::FirmwareMissing { .. }
            | FalconError::FirmwareEmpty { .. } => ErrorKind::Rejected,
            FalconError::Open { .. }
            | FalconError::Port { .. }
            | FalconError::Io { .. }
            | FalconError::LinkLost { .. }
            | FalconError::Silent { .. } => ErrorKind::Disconnected,
            FalconError::NoAnswer { .. } => ErrorKind::Timeout,
            FalconError::FirmwareEcho { .. } | FalconError::Kinematics(_) => ErrorKind::Protocol,
            FalconError::Stale { .. } => ErrorKind::Timeout,
            FalconError::NotHomed { .. } => ErrorKind::Rejected,
            FalconError::Command(source) => tandem_hal::Error::kind(source),
        }
    }
}
