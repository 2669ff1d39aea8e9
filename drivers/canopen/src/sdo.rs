//! The SDO client (CiA 301): expedited and segmented upload and download, the toggle bit, the
//! abort codes with their names, and a per-frame timeout on the injected clock. Sans-IO: it
//! makes request frames and takes response frames; the caller moves them
//! (`docs/protocols/canopen.md` §2).
//!
//! Requests go to COB-ID 0x600 + node, responses come from 0x580 + node, always 8 bytes:
//! `[command, index_lo, index_hi, sub, d0, d1, d2, d3]` for the initiate and abort messages,
//! `[command, seven data bytes]` for segments.

use core::fmt;
use core::time::Duration;

use tandem_hal::{ErrorKind, MonoTime};

use crate::cob;
use crate::frame::{CanFrame, NodeId};

/// The command bytes of CiA 301 SDO messages (the upper three bits are the command
/// specifier; `e` = expedited, `s` = size indicated, `n` = bytes without data, `t` = toggle,
/// `c` = last segment).
pub mod command {
    /// Initiate upload request (client).
    pub const UPLOAD_REQUEST: u8 = 0x40;
    /// Initiate upload response, segmented, size in d0..d3 (server).
    pub const UPLOAD_SEGMENTED: u8 = 0x41;
    /// Initiate download request, segmented, size in d0..d3 (client).
    pub const DOWNLOAD_SEGMENTED: u8 = 0x21;
    /// Initiate download response (server).
    pub const DOWNLOAD_RESPONSE: u8 = 0x60;
    /// Upload segment request, toggle 0 (client); toggle 1 is 0x70.
    pub const UPLOAD_SEGMENT_REQUEST: u8 = 0x60;
    /// Download segment response, toggle 0 (server); toggle 1 is 0x30.
    pub const DOWNLOAD_SEGMENT_RESPONSE: u8 = 0x20;
    /// Abort transfer (either side).
    pub const ABORT: u8 = 0x80;
    /// The toggle bit of segment messages.
    pub const TOGGLE: u8 = 0x10;

    /// The expedited download request for `n` = 1..=4 bytes: 0x2F, 0x2B, 0x27, 0x23.
    pub const fn expedited_download(n: usize) -> u8 {
        0x23 | (((4 - n) as u8 & 3) << 2)
    }

    /// The expedited upload response for `n` = 1..=4 bytes: 0x4F, 0x4B, 0x47, 0x43.
    pub const fn expedited_upload(n: usize) -> u8 {
        0x43 | (((4 - n) as u8 & 3) << 2)
    }

    /// A segment (download request or upload response) of `len` = 0..=7 data bytes.
    pub const fn segment(toggle: bool, len: usize, last: bool) -> u8 {
        ((toggle as u8) << 4) | ((((7 - len) as u8) & 7) << 1) | (last as u8)
    }
}

/// The largest object an upload accepts, bytes: enough for any string or domain a drive
/// holds, and a bound on a broken server's segment stream.
pub const MAX_UPLOAD: usize = 64 * 1024;

/// An SDO abort code (CiA 301 table 22), with its name.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum SdoAbortCode {
    /// 0x05030000.
    ToggleNotAlternated,
    /// 0x05040000.
    ProtocolTimeout,
    /// 0x05040001.
    BadCommand,
    /// 0x05040002.
    InvalidBlockSize,
    /// 0x05040003.
    InvalidSequenceNumber,
    /// 0x05040004.
    CrcError,
    /// 0x05040005.
    OutOfMemory,
    /// 0x06010000.
    UnsupportedAccess,
    /// 0x06010001.
    WriteOnly,
    /// 0x06010002.
    ReadOnly,
    /// 0x06020000.
    NoObject,
    /// 0x06040041.
    NotMappable,
    /// 0x06040042.
    MappingTooLong,
    /// 0x06040043.
    ParameterIncompatible,
    /// 0x06040047.
    InternalIncompatible,
    /// 0x06060000.
    HardwareError,
    /// 0x06070010.
    LengthMismatch,
    /// 0x06070012.
    LengthTooHigh,
    /// 0x06070013.
    LengthTooLow,
    /// 0x06090011.
    NoSubIndex,
    /// 0x06090030.
    InvalidValue,
    /// 0x06090031.
    ValueTooHigh,
    /// 0x06090032.
    ValueTooLow,
    /// 0x06090036.
    MaxBelowMin,
    /// 0x060A0023.
    ResourceNotAvailable,
    /// 0x08000000.
    General,
    /// 0x08000020.
    CannotStore,
    /// 0x08000021.
    CannotStoreLocalControl,
    /// 0x08000022.
    CannotStoreDeviceState,
    /// 0x08000023.
    NoObjectDictionary,
    /// 0x08000024.
    NoData,
    /// Any other code.
    Other(u32),
}

impl SdoAbortCode {
    const TABLE: [(u32, SdoAbortCode, &'static str); 31] = [
        (
            0x0503_0000,
            SdoAbortCode::ToggleNotAlternated,
            "toggle bit not alternated",
        ),
        (
            0x0504_0000,
            SdoAbortCode::ProtocolTimeout,
            "SDO protocol timed out",
        ),
        (
            0x0504_0001,
            SdoAbortCode::BadCommand,
            "client/server command specifier not valid or unknown",
        ),
        (
            0x0504_0002,
            SdoAbortCode::InvalidBlockSize,
            "invalid block size",
        ),
        (
            0x0504_0003,
            SdoAbortCode::InvalidSequenceNumber,
            "invalid sequence number",
        ),
        (0x0504_0004, SdoAbortCode::CrcError, "CRC error"),
        (0x0504_0005, SdoAbortCode::OutOfMemory, "out of memory"),
        (
            0x0601_0000,
            SdoAbortCode::UnsupportedAccess,
            "unsupported access to an object",
        ),
        (
            0x0601_0001,
            SdoAbortCode::WriteOnly,
            "attempt to read a write-only object",
        ),
        (
            0x0601_0002,
            SdoAbortCode::ReadOnly,
            "attempt to write a read-only object",
        ),
        (
            0x0602_0000,
            SdoAbortCode::NoObject,
            "object does not exist in the object dictionary",
        ),
        (
            0x0604_0041,
            SdoAbortCode::NotMappable,
            "object cannot be mapped to the PDO",
        ),
        (
            0x0604_0042,
            SdoAbortCode::MappingTooLong,
            "the number and length of the objects to be mapped would exceed the PDO length",
        ),
        (
            0x0604_0043,
            SdoAbortCode::ParameterIncompatible,
            "general parameter incompatibility",
        ),
        (
            0x0604_0047,
            SdoAbortCode::InternalIncompatible,
            "general internal incompatibility in the device",
        ),
        (
            0x0606_0000,
            SdoAbortCode::HardwareError,
            "access failed due to a hardware error",
        ),
        (
            0x0607_0010,
            SdoAbortCode::LengthMismatch,
            "data type does not match: length of service parameter does not match",
        ),
        (
            0x0607_0012,
            SdoAbortCode::LengthTooHigh,
            "data type does not match: length of service parameter too high",
        ),
        (
            0x0607_0013,
            SdoAbortCode::LengthTooLow,
            "data type does not match: length of service parameter too low",
        ),
        (
            0x0609_0011,
            SdoAbortCode::NoSubIndex,
            "sub-index does not exist",
        ),
        (
            0x0609_0030,
            SdoAbortCode::InvalidValue,
            "invalid value for parameter",
        ),
        (
            0x0609_0031,
            SdoAbortCode::ValueTooHigh,
            "value of parameter written too high",
        ),
        (
            0x0609_0032,
            SdoAbortCode::ValueTooLow,
            "value of parameter written too low",
        ),
        (
            0x0609_0036,
            SdoAbortCode::MaxBelowMin,
            "maximum value is less than minimum value",
        ),
        (
            0x060A_0023,
            SdoAbortCode::ResourceNotAvailable,
            "resource not available: SDO connection",
        ),
        (0x0800_0000, SdoAbortCode::General, "general error"),
        (
            0x0800_0020,
            SdoAbortCode::CannotStore,
            "data cannot be transferred or stored to the application",
        ),
        (
            0x0800_0021,
            SdoAbortCode::CannotStoreLocalControl,
            "data cannot be transferred or stored because of local control",
        ),
        (
            0x0800_0022,
            SdoAbortCode::CannotStoreDeviceState,
            "data cannot be transferred or stored because of the present device state",
        ),
        (
            0x0800_0023,
            SdoAbortCode::NoObjectDictionary,
            "object dictionary dynamic generation failed or no object dictionary is present",
        ),
        (0x0800_0024, SdoAbortCode::NoData, "no data available"),
    ];

    /// The code of a raw value (unknown values are kept in [`SdoAbortCode::Other`]).
    pub fn from_raw(raw: u32) -> Self {
        Self::TABLE
            .iter()
            .find(|(r, _, _)| *r == raw)
            .map_or(SdoAbortCode::Other(raw), |(_, c, _)| *c)
    }

    /// The raw value sent on the wire (little-endian in d0..d3).
    pub fn raw(self) -> u32 {
        match self {
            SdoAbortCode::Other(raw) => raw,
            known => Self::TABLE
                .iter()
                .find(|(_, c, _)| *c == known)
                .map_or(0x0800_0000, |(r, _, _)| *r),
        }
    }

    /// The name of CiA 301 table 22 (`"unknown abort code"` for others).
    pub fn description(self) -> &'static str {
        Self::TABLE
            .iter()
            .find(|(_, c, _)| *c == self)
            .map_or("unknown abort code", |(_, _, d)| d)
    }
}

impl fmt::Display for SdoAbortCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "0x{:08X} ({})", self.raw(), self.description())
    }
}

/// Who aborted a transfer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum AbortedBy {
    /// The node's SDO server.
    Server,
    /// This client, on a response it could not accept.
    Client,
}

/// Why an SDO transfer failed.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum SdoError {
    /// The transfer was aborted with `code`.
    #[error("SDO {index:04X}:{sub:02X} of node {node}: aborted by the {} with {code}", by.as_str())]
    Aborted {
        /// The node.
        node: NodeId,
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// The abort code.
        code: SdoAbortCode,
        /// Which side aborted.
        by: AbortedBy,
    },
    /// No response within the timeout (this client then sent abort 0x05040000).
    #[error("SDO {index:04X}:{sub:02X} of node {node}: no response within {waited:?}")]
    Timeout {
        /// The node.
        node: NodeId,
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// The time waited for the last response.
        waited: Duration,
    },
    /// A transfer is already running on this client (one at a time per server, CiA 301).
    #[error("SDO client of node {node} is busy with {index:04X}:{sub:02X}")]
    Busy {
        /// The node.
        node: NodeId,
        /// Object index of the running transfer.
        index: u16,
        /// Sub-index of the running transfer.
        sub: u8,
    },
    /// A download of nothing, or of more than 2^32 - 1 bytes.
    #[error("SDO download of {len} bytes to {index:04X}:{sub:02X}: the length must be 1..=2^32-1")]
    BadLength {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Bytes given.
        len: usize,
    },
}

impl AbortedBy {
    /// A short name.
    pub const fn as_str(self) -> &'static str {
        match self {
            AbortedBy::Server => "server",
            AbortedBy::Client => "client",
        }
    }
}

impl tandem_hal::Error for SdoError {
    fn kind(&self) -> ErrorKind {
        match self {
            SdoError::Aborted {
                by: AbortedBy::Client,
                ..
            } => ErrorKind::Protocol,
            SdoError::Aborted { .. } | SdoError::Busy { .. } | SdoError::BadLength { .. } => {
                ErrorKind::Rejected
            }
            SdoError::Timeout { .. } => ErrorKind::Timeout,
        }
    }
}

impl SdoError {
    /// The abort code, when the transfer was aborted.
    pub fn abort_code(&self) -> Option<SdoAbortCode> {
        match self {
            SdoError::Aborted { code, .. } => Some(*code),
            _ => None,
        }
    }
}

/// A finished transfer.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum SdoOutcome {
    /// An upload (read) and the bytes read.
    Uploaded {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// The object's value, as sent (little-endian for numbers).
        data: Vec<u8>,
    },
    /// A download (write) the server confirmed.
    Downloaded {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
    },
}

impl SdoOutcome {
    /// The uploaded bytes (empty for a download).
    pub fn data(&self) -> &[u8] {
        match self {
            SdoOutcome::Uploaded { data, .. } => data,
            SdoOutcome::Downloaded { .. } => &[],
        }
    }

    /// The uploaded value as an unsigned little-endian number of 1..=4 bytes.
    pub fn as_u32(&self) -> Option<u32> {
        let data = self.data();
        if data.is_empty() || data.len() > 4 {
            return None;
        }
        let mut bytes = [0u8; 4];
        bytes.get_mut(..data.len())?.copy_from_slice(data);
        Some(u32::from_le_bytes(bytes))
    }
}

/// What taking a frame or polling did: a frame to send, and the end of the transfer.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
#[must_use]
pub struct SdoStep {
    /// The next request (a segment, or an abort), to send now.
    pub send: Option<CanFrame>,
    /// The transfer's end, if it ended.
    pub done: Option<Result<SdoOutcome, SdoError>>,
}

impl SdoStep {
    fn send(frame: CanFrame) -> Self {
        SdoStep {
            send: Some(frame),
            done: None,
        }
    }

    fn done(result: Result<SdoOutcome, SdoError>) -> Self {
        SdoStep {
            send: None,
            done: Some(result),
        }
    }
}

/// Counters of an [`SdoClient`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[non_exhaustive]
pub struct SdoStats {
    /// Transfers finished successfully.
    pub completed: u64,
    /// Transfers aborted (by either side).
    pub aborted: u64,
    /// Transfers timed out.
    pub timeouts: u64,
    /// Response frames ignored: not 8 bytes, no transfer running, or an initiate or abort for
    /// another object (a late answer to an earlier, abandoned request).
    pub ignored: u64,
}

#[derive(Clone, Debug, PartialEq, Eq)]
enum Phase {
    /// Waiting for the initiate-upload response.
    UploadInitiate,
    /// Uploading segments.
    UploadSegments {
        toggle: bool,
        size: Option<u32>,
        data: Vec<u8>,
    },
    /// Waiting for the expedited download's response.
    DownloadExpedited,
    /// Waiting for the initiate response of a segmented download.
    DownloadInitiate { data: Vec<u8> },
    /// Downloading segments: `offset` bytes sent, the last segment had `toggle`.
    DownloadSegments {
        data: Vec<u8>,
        offset: usize,
        toggle: bool,
    },
}

#[derive(Clone, Debug, PartialEq, Eq)]
struct Transfer {
    index: u16,
    sub: u8,
    phase: Phase,
    /// When the last request went out.
    sent_at: MonoTime,
}

/// The SDO client of one node's default server (CiA 301: one transfer at a time).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SdoClient {
    node: NodeId,
    timeout: Duration,
    transfer: Option<Transfer>,
    stats: SdoStats,
}

fn frame8(id: u16, data: [u8; 8]) -> CanFrame {
    // SDO COB-IDs are 0x580/0x600 + node <= 0x67F: always valid.
    CanFrame::with_data8(id, data).unwrap_or_default()
}

/// An initiate or abort message: `[cmd, index_lo, index_hi, sub, d0..d3]`.
pub fn initiate_bytes(cmd: u8, index: u16, sub: u8, d: [u8; 4]) -> [u8; 8] {
    let [lo, hi] = index.to_le_bytes();
    let [d0, d1, d2, d3] = d;
    [cmd, lo, hi, sub, d0, d1, d2, d3]
}

/// The abort message for `index:sub` with `code`.
pub fn abort_bytes(index: u16, sub: u8, code: SdoAbortCode) -> [u8; 8] {
    initiate_bytes(command::ABORT, index, sub, code.raw().to_le_bytes())
}

/// The multiplexer (index, sub) of an initiate or abort message.
pub fn multiplexer(data: &[u8; 8]) -> (u16, u8) {
    let [_, lo, hi, sub, ..] = *data;
    (u16::from_le_bytes([lo, hi]), sub)
}

/// How an initiate message's command byte frames its data (`docs/protocols/canopen.md` §2): `None`
/// for a segmented transfer, `Some(Some(n))` for an expedited one with `n` bytes (1 to 4),
/// `Some(None)` for an expedited one whose size is not indicated.
pub fn expedited_len(cmd: u8) -> Option<Option<usize>> {
    let expedited = cmd & 0x02 != 0;
    let sized = cmd & 0x01 != 0;
    expedited.then(|| sized.then(|| 4 - usize::from((cmd >> 2) & 3)))
}

impl SdoClient {
    /// The client of `node`'s server; a transfer fails when a response takes longer than
    /// `timeout` (per frame, not per transfer).
    pub fn new(node: NodeId, timeout: Duration) -> Self {
        SdoClient {
            node,
            timeout,
            transfer: None,
            stats: SdoStats::default(),
        }
    }

    /// The node.
    pub fn node(&self) -> NodeId {
        self.node
    }

    /// Whether no transfer is running.
    pub fn is_idle(&self) -> bool {
        self.transfer.is_none()
    }

    /// The counters.
    pub fn stats(&self) -> SdoStats {
        self.stats
    }

    /// The running transfer's object, if any.
    pub fn current(&self) -> Option<(u16, u8)> {
        self.transfer.as_ref().map(|t| (t.index, t.sub))
    }

    /// Abandons the running transfer without a word to the server (the node restarted).
    pub fn reset(&mut self) {
        self.transfer = None;
    }

    fn request(&self, data: [u8; 8]) -> CanFrame {
        frame8(self.node.cob(cob::SDO_RX), data)
    }

    fn busy(&self) -> Result<(), SdoError> {
        match &self.transfer {
            Some(t) => Err(SdoError::Busy {
                node: self.node,
                index: t.index,
                sub: t.sub,
            }),
            None => Ok(()),
        }
    }

    /// Starts reading `index:sub`; returns the request to send.
    ///
    /// # Errors
    /// [`SdoError::Busy`] while another transfer runs.
    pub fn upload(&mut self, index: u16, sub: u8, now: MonoTime) -> Result<CanFrame, SdoError> {
        self.busy()?;
        self.transfer = Some(Transfer {
            index,
            sub,
            phase: Phase::UploadInitiate,
            sent_at: now,
        });
        Ok(self.request(initiate_bytes(command::UPLOAD_REQUEST, index, sub, [0; 4])))
    }

    /// Starts writing `data` (little-endian for numbers) to `index:sub`: expedited for 1..=4
    /// bytes, segmented with the size indicated beyond. Returns the request to send.
    ///
    /// # Errors
    /// [`SdoError::Busy`] while another transfer runs; [`SdoError::BadLength`] for no data.
    pub fn download(
        &mut self,
        index: u16,
        sub: u8,
        data: &[u8],
        now: MonoTime,
    ) -> Result<CanFrame, SdoError> {
        self.busy()?;
        let len = data.len();
        let size = u32::try_from(len)
            .ok()
            .filter(|_| len > 0)
            .ok_or(SdoError::BadLength { index, sub, len })?;
        let (phase, bytes) = if len <= 4 {
            let mut d = [0u8; 4];
            d.get_mut(..len)
                .ok_or(SdoError::BadLength { index, sub, len })?
                .copy_from_slice(data);
            (
                Phase::DownloadExpedited,
                initiate_bytes(command::expedited_download(len), index, sub, d),
            )
        } else {
            (
                Phase::DownloadInitiate {
                    data: data.to_vec(),
                },
                initiate_bytes(command::DOWNLOAD_SEGMENTED, index, sub, size.to_le_bytes()),
            )
        };
        self.transfer = Some(Transfer {
            index,
            sub,
            phase,
            sent_at: now,
        });
        Ok(self.request(bytes))
    }

    /// Checks the timeout at `now`: when the running transfer has waited longer than the
    /// timeout, it ends with [`SdoError::Timeout`] and the abort (0x05040000) to send.
    pub fn poll(&mut self, now: MonoTime) -> SdoStep {
        let Some(t) = &self.transfer else {
            return SdoStep::default();
        };
        let waited = now.saturating_duration_since(t.sent_at);
        if waited <= self.timeout {
            return SdoStep::default();
        }
        let (index, sub) = (t.index, t.sub);
        self.transfer = None;
        self.stats.timeouts += 1;
        SdoStep {
            send: Some(self.request(abort_bytes(index, sub, SdoAbortCode::ProtocolTimeout))),
            done: Some(Err(SdoError::Timeout {
                node: self.node,
                index,
                sub,
                waited,
            })),
        }
    }

    /// Takes a received frame. Frames other than this node's SDO responses are ignored (an
    /// empty step).
    pub fn handle(&mut self, frame: &CanFrame, now: MonoTime) -> SdoStep {
        if frame.id() != self.node.cob(cob::SDO_TX) {
            return SdoStep::default();
        }
        let Ok(data) = <[u8; 8]>::try_from(frame.data()) else {
            self.stats.ignored += 1;
            return SdoStep::default();
        };
        let Some(mut t) = self.transfer.take() else {
            self.stats.ignored += 1;
            return SdoStep::default();
        };
        let cmd = data[0];
        let initiate_like = matches!(t.phase, Phase::UploadInitiate)
            || matches!(
                t.phase,
                Phase::DownloadExpedited | Phase::DownloadInitiate { .. }
            );
        if (cmd == command::ABORT || initiate_like) && multiplexer(&data) != (t.index, t.sub) {
            // An answer about another object: a late answer to an abandoned request.
            self.stats.ignored += 1;
            self.transfer = Some(t);
            return SdoStep::default();
        }
        if cmd == command::ABORT {
            let [_, _, _, _, c0, c1, c2, c3] = data;
            self.stats.aborted += 1;
            return SdoStep::done(Err(SdoError::Aborted {
                node: self.node,
                index: t.index,
                sub: t.sub,
                code: SdoAbortCode::from_raw(u32::from_le_bytes([c0, c1, c2, c3])),
                by: AbortedBy::Server,
            }));
        }
        t.sent_at = now;
        let step = match core::mem::replace(&mut t.phase, Phase::UploadInitiate) {
            Phase::UploadInitiate => self.upload_initiated(&mut t, &data),
            Phase::UploadSegments {
                toggle,
                size,
                data: got,
            } => self.upload_segment(&mut t, &data, toggle, size, got),
            Phase::DownloadExpedited => {
                if cmd == command::DOWNLOAD_RESPONSE {
                    Ok(SdoStep::done(Ok(SdoOutcome::Downloaded {
                        index: t.index,
                        sub: t.sub,
                    })))
                } else {
                    Err(SdoAbortCode::BadCommand)
                }
            }
            Phase::DownloadInitiate { data: bytes } => {
                if cmd == command::DOWNLOAD_RESPONSE {
                    Ok(self.next_segment(&mut t, bytes, 0, false))
                } else {
                    Err(SdoAbortCode::BadCommand)
                }
            }
            Phase::DownloadSegments {
                data: bytes,
                offset,
                toggle,
            } => {
                if cmd & 0xE0 != command::DOWNLOAD_SEGMENT_RESPONSE {
                    Err(SdoAbortCode::BadCommand)
                } else if (cmd & command::TOGGLE != 0) != toggle {
                    Err(SdoAbortCode::ToggleNotAlternated)
                } else if offset >= bytes.len() {
                    Ok(SdoStep::done(Ok(SdoOutcome::Downloaded {
                        index: t.index,
                        sub: t.sub,
                    })))
                } else {
                    Ok(self.next_segment(&mut t, bytes, offset, !toggle))
                }
            }
        };
        match step {
            Ok(step) => {
                if step.done.is_some() {
                    self.stats.completed += 1;
                } else {
                    self.transfer = Some(t);
                }
                step
            }
            Err(code) => {
                self.stats.aborted += 1;
                SdoStep {
                    send: Some(self.request(abort_bytes(t.index, t.sub, code))),
                    done: Some(Err(SdoError::Aborted {
                        node: self.node,
                        index: t.index,
                        sub: t.sub,
                        code,
                        by: AbortedBy::Client,
                    })),
                }
            }
        }
    }

    fn upload_initiated(&self, t: &mut Transfer, data: &[u8; 8]) -> Result<SdoStep, SdoAbortCode> {
        let cmd = data[0];
        if cmd & 0xE0 != 0x40 {
            return Err(SdoAbortCode::BadCommand);
        }
        let [_, _, _, _, d @ ..] = *data;
        if let Some(size) = expedited_len(cmd) {
            let len = size.unwrap_or(4);
            let value = d.get(..len).unwrap_or(&[]).to_vec();
            return Ok(SdoStep::done(Ok(SdoOutcome::Uploaded {
                index: t.index,
                sub: t.sub,
                data: value,
            })));
        }
        // Segmented: bit 0 says whether d holds the total size.
        let sized = cmd & 0x01 != 0;
        let size = sized.then(|| u32::from_le_bytes(d));
        if size.is_some_and(|s| s as usize > MAX_UPLOAD) {
            return Err(SdoAbortCode::OutOfMemory);
        }
        t.phase = Phase::UploadSegments {
            toggle: false,
            size,
            data: Vec::with_capacity(size.map_or(0, |s| s as usize)),
        };
        Ok(SdoStep::send(self.request([
            command::UPLOAD_SEGMENT_REQUEST,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        ])))
    }

    fn upload_segment(
        &self,
        t: &mut Transfer,
        data: &[u8; 8],
        toggle: bool,
        size: Option<u32>,
        mut got: Vec<u8>,
    ) -> Result<SdoStep, SdoAbortCode> {
        let cmd = data[0];
        if cmd & 0xE0 != 0x00 {
            return Err(SdoAbortCode::BadCommand);
        }
        if (cmd & command::TOGGLE != 0) != toggle {
            return Err(SdoAbortCode::ToggleNotAlternated);
        }
        let len = 7 - usize::from((cmd >> 1) & 7);
        let last = cmd & 0x01 != 0;
        let [_, segment @ ..] = *data;
        got.extend_from_slice(segment.get(..len).unwrap_or(&[]));
        let limit = size.map_or(MAX_UPLOAD, |s| s as usize);
        if got.len() > limit {
            return Err(if size.is_some() {
                SdoAbortCode::LengthTooHigh
            } else {
                SdoAbortCode::OutOfMemory
            });
        }
        if last {
            if size.is_some_and(|s| s as usize != got.len()) {
                return Err(SdoAbortCode::LengthTooLow);
            }
            return Ok(SdoStep::done(Ok(SdoOutcome::Uploaded {
                index: t.index,
                sub: t.sub,
                data: got,
            })));
        }
        let toggle = !toggle;
        t.phase = Phase::UploadSegments {
            toggle,
            size,
            data: got,
        };
        let cmd = command::UPLOAD_SEGMENT_REQUEST | if toggle { command::TOGGLE } else { 0 };
        Ok(SdoStep::send(self.request([cmd, 0, 0, 0, 0, 0, 0, 0])))
    }

    /// Sends the segment at `offset` with `toggle` (the first has toggle 0).
    fn next_segment(
        &self,
        t: &mut Transfer,
        bytes: Vec<u8>,
        offset: usize,
        toggle: bool,
    ) -> SdoStep {
        let rest = bytes.get(offset..).unwrap_or(&[]);
        let len = rest.len().min(7);
        let last = offset + len >= bytes.len();
        let mut frame = [0u8; 8];
        frame[0] = command::segment(toggle, len, last);
        if let (Some(dst), Some(src)) = (frame.get_mut(1..1 + len), rest.get(..len)) {
            dst.copy_from_slice(src);
        }
        t.phase = Phase::DownloadSegments {
            data: bytes,
            offset: offset + len,
            toggle,
        };
        SdoStep::send(self.request(frame))
    }
}
