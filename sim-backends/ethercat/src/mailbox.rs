//! The CoE mailbox of an emulated SubDevice: an SDO server over the EtherCAT mailbox
//! (`docs/protocols/ethercat.md` §3.5).
//!
//! A request is the 6-byte mailbox header (`u16 length, u16 address, u8 channel/priority,
//! u8 type | counter << 4`), the 2-byte CoE header (`number | service << 12`) and the SDO
//! bytes (`cmd, u16 index, u8 sub, data`). The server answers:
//! - upload (0x40): expedited for values up to 4 bytes (`0x43 | (4 - n) << 2`), normal
//!   (`0x41`, u32 size, data) when the value fits the read mailbox, else segmented: the
//!   initiate response carries only the size and every byte comes in upload segments
//!   (`0x60 / 0x70` requests, ETG.1000.6 5.6.2.6) — ethercrab 0.7.1 copies no data from a
//!   segmented initiate response, so none is put there;
//! - download: expedited (`0x2F / 0x2B / 0x27 / 0x23`) and normal with the size indicated when
//!   the data fits one mailbox, answered with `0x60`;
//! - everything else with an abort (`0x80`, u32 code, CiA 301 / ETG.1000.6 codes). Complete
//!   access is refused with 0x06010004; segmented and block downloads with 0x05040001.
//!
//! Aborts go out with CoE service 2 (SDO request), as real devices send them (ethercrab's own
//! capture `error_not_found`); responses with service 3. An Emergency (service 1) is never put
//! into the mailbox: ethercrab 0.7.1 asserts on it (`docs/protocols/ethercat.md` §3.5). The response
//! echoes the request's mailbox counter.
//!
//! **SDO Information** (CoE service 8, ETG.1000.6 5.6.3, `docs/protocols/ethercat.md` §3.10)
//! is served from what [`ObjectDictionary::object_list`], [`ObjectDictionary::object_info`] and
//! [`ObjectDictionary::entry_info`] tell: Get OD List (list type 0: the five counts; 1 all
//! objects; 2 / 3 RxPDO / TxPDO mappable; 4 backup; 5 settings), Get Object Description and Get
//! Entry Description (no unit, default, minimum or maximum: value info 0 in the answer); an
//! unknown object or entry is answered with an SDO Info Error carrying the abort code
//! (0x06020000, 0x06090011). An answer longer than the read mailbox goes out in fragments:
//! the incomplete bit (0x80 of the opcode) and the fragments left after this one, each a
//! mailbox message of its own, posted by [`SdoServer::next_fragment`] as soon as the master
//! has read the one before (as SOEM reads them, without a new request). Other mailbox types
//! and CoE services are counted in [`MailboxStats::unsupported`] and not answered.

/// Mailbox header length, bytes.
pub const MAILBOX_HEADER_LEN: usize = 6;
/// Mailbox type: CoE.
pub const MAILBOX_TYPE_COE: u8 = 0x03;
/// CoE service: emergency (never sent by this server).
pub const COE_EMERGENCY: u8 = 1;
/// CoE service: SDO request.
pub const COE_SDO_REQUEST: u8 = 2;
/// CoE service: SDO response.
pub const COE_SDO_RESPONSE: u8 = 3;
/// CoE service: SDO Information.
pub const COE_SDO_INFO: u8 = 8;
/// The largest object value the server moves, bytes.
pub const MAX_OBJECT_LEN: usize = 512;
/// The largest SDO Information answer (before fragmentation), bytes: an OD list of 1023
/// indices.
pub const MAX_INFO_LEN: usize = 2048;
/// SDO Information opcodes (ETG.1000.6 Table 43), the low 7 bits of the first byte.
pub mod info_opcode {
    /// Get OD List request.
    pub const GET_OD_LIST_REQ: u8 = 0x01;
    /// Get OD List response.
    pub const GET_OD_LIST_RES: u8 = 0x02;
    /// Get Object Description request.
    pub const GET_OBJECT_DESC_REQ: u8 = 0x03;
    /// Get Object Description response.
    pub const GET_OBJECT_DESC_RES: u8 = 0x04;
    /// Get Entry Description request.
    pub const GET_ENTRY_DESC_REQ: u8 = 0x05;
    /// Get Entry Description response.
    pub const GET_ENTRY_DESC_RES: u8 = 0x06;
    /// SDO Info Error request (what the server answers a failed request with).
    pub const SDO_INFO_ERROR: u8 = 0x07;
    /// Bit 7 of the opcode byte: more fragments follow.
    pub const INCOMPLETE: u8 = 0x80;
}

/// Object codes of an object description (ETG.1000.6 Table 44).
pub mod object_code {
    /// A single value.
    pub const VAR: u8 = 7;
    /// Entries of one data type.
    pub const ARRAY: u8 = 8;
    /// Entries of different data types.
    pub const RECORD: u8 = 9;
}

/// The object access bits of an entry description (ETG.1000.6 Table 46).
pub mod access {
    /// Readable in PRE-OP, SAFE-OP and OP.
    pub const READ: u16 = 0x0007;
    /// Writable in PRE-OP.
    pub const WRITE_PRE_OP: u16 = 0x0008;
    /// Writable in PRE-OP, SAFE-OP and OP.
    pub const WRITE: u16 = 0x0038;
    /// Mappable into an RxPDO (outputs).
    pub const RXPDO: u16 = 0x0040;
    /// Mappable into a TxPDO (inputs).
    pub const TXPDO: u16 = 0x0080;
    /// Part of the backup.
    pub const BACKUP: u16 = 0x0100;
    /// Part of the settings.
    pub const SETTINGS: u16 = 0x0200;
}

/// What Get Object Description tells of one object (ETG.1000.6 5.6.3.5).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ObjectInfo {
    /// The data type index (0x0007 UNSIGNED32, 0x0023 IDENTITY ...); of the entries for an
    /// ARRAY.
    pub data_type: u16,
    /// The highest sub-index.
    pub max_sub: u8,
    /// [`object_code`]: VAR, ARRAY or RECORD.
    pub object_code: u8,
    /// The object's name.
    pub name: &'static str,
}

/// What Get Entry Description tells of one entry (ETG.1000.6 5.6.3.6).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EntryInfo {
    /// The data type index.
    pub data_type: u16,
    /// Length, bits.
    pub bit_len: u16,
    /// [`access`] bits.
    pub access: u16,
    /// The entry's name.
    pub name: &'static str,
}

/// An SDO abort (CiA 301 / ETG.1000.6 Table 41), with its 32-bit code.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, thiserror::Error)]
#[non_exhaustive]
pub enum SdoAbort {
    /// 0x05030000 toggle bit not alternated.
    #[error("toggle bit not alternated (0x05030000)")]
    ToggleBit,
    /// 0x05040001 command specifier not valid or unknown.
    #[error("unknown command specifier (0x05040001)")]
    InvalidCommand,
    /// 0x06010000 unsupported access to an object.
    #[error("unsupported access (0x06010000)")]
    UnsupportedAccess,
    /// 0x06010002 write to a read-only object.
    #[error("object is read-only (0x06010002)")]
    ReadOnly,
    /// 0x06010003 sub-index cannot be written, sub-index 0 must be 0 first.
    #[error("sub-index 0 must be 0 for write access (0x06010003)")]
    SubIndexZeroFirst,
    /// 0x06010004 complete access not supported.
    #[error("complete access not supported (0x06010004)")]
    NoCompleteAccess,
    /// 0x06010005 object length exceeds the mailbox size.
    #[error("object too large (0x06010005)")]
    ObjectTooLarge,
    /// 0x06020000 object does not exist.
    #[error("object does not exist (0x06020000)")]
    NoObject,
    /// 0x06040041 object cannot be mapped into the PDO.
    #[error("object cannot be mapped (0x06040041)")]
    CannotMap,
    /// 0x06040042 the mapped objects exceed the PDO length.
    #[error("pdo length exceeded (0x06040042)")]
    PdoTooLong,
    /// 0x06070012 length of service parameter too high.
    #[error("data too long (0x06070012)")]
    LengthTooHigh,
    /// 0x06070013 length of service parameter too low.
    #[error("data too short (0x06070013)")]
    LengthTooLow,
    /// 0x06090011 sub-index does not exist.
    #[error("sub-index does not exist (0x06090011)")]
    NoSubIndex,
    /// 0x06090030 value range of parameter exceeded.
    #[error("value out of range (0x06090030)")]
    ValueRange,
    /// 0x06090031 value written too high.
    #[error("value too high (0x06090031)")]
    ValueTooHigh,
    /// 0x06090032 value written too low.
    #[error("value too low (0x06090032)")]
    ValueTooLow,
    /// 0x08000000 general error.
    #[error("general error (0x08000000)")]
    General,
    /// 0x08000022 not possible in the present device state (e.g. remapping outside PRE-OP).
    #[error("not possible in the present device state (0x08000022)")]
    DeviceState,
}

impl SdoAbort {
    /// The 32-bit abort code.
    pub const fn code(self) -> u32 {
        match self {
            SdoAbort::ToggleBit => 0x0503_0000,
            SdoAbort::InvalidCommand => 0x0504_0001,
            SdoAbort::UnsupportedAccess => 0x0601_0000,
            SdoAbort::ReadOnly => 0x0601_0002,
            SdoAbort::SubIndexZeroFirst => 0x0601_0003,
            SdoAbort::NoCompleteAccess => 0x0601_0004,
            SdoAbort::ObjectTooLarge => 0x0601_0005,
            SdoAbort::NoObject => 0x0602_0000,
            SdoAbort::CannotMap => 0x0604_0041,
            SdoAbort::PdoTooLong => 0x0604_0042,
            SdoAbort::LengthTooHigh => 0x0607_0012,
            SdoAbort::LengthTooLow => 0x0607_0013,
            SdoAbort::NoSubIndex => 0x0609_0011,
            SdoAbort::ValueRange => 0x0609_0030,
            SdoAbort::ValueTooHigh => 0x0609_0031,
            SdoAbort::ValueTooLow => 0x0609_0032,
            SdoAbort::General => 0x0800_0000,
            SdoAbort::DeviceState => 0x0800_0022,
        }
    }
}

impl tandem_hal::Error for SdoAbort {
    fn kind(&self) -> tandem_hal::ErrorKind {
        tandem_hal::ErrorKind::Rejected
    }
}

/// The objects an SDO server serves.
pub trait ObjectDictionary {
    /// Reads `index:sub` into `out` (at most [`MAX_OBJECT_LEN`] bytes) and returns its length.
    fn read(&self, index: u16, sub: u8, out: &mut [u8]) -> Result<usize, SdoAbort>;
    /// Writes `data` to `index:sub`.
    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoAbort>;
    /// The object indices, ascending, into `out`; returns how many (at most `out.len()`).
    /// Default: none (SDO Information then lists nothing).
    fn object_list(&self, out: &mut [u16]) -> usize {
        let _ = out;
        0
    }
    /// The description of object `index`, `None` when it does not exist.
    fn object_info(&self, index: u16) -> Option<ObjectInfo> {
        let _ = index;
        None
    }
    /// The description of entry `index:sub`, `None` when it does not exist.
    fn entry_info(&self, index: u16, sub: u8) -> Option<EntryInfo> {
        let _ = (index, sub);
        None
    }
}

/// Counters of a mailbox server.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MailboxStats {
    /// Requests taken from the write mailbox.
    pub requests: u64,
    /// Responses produced (aborts included).
    pub responses: u64,
    /// Aborts sent.
    pub aborts: u64,
    /// Requests too short or with a length past the mailbox.
    pub malformed: u64,
    /// Requests of another mailbox type or CoE service (not answered).
    pub unsupported: u64,
    /// SDO Information requests answered (errors included).
    pub info_requests: u64,
    /// SDO Information fragments sent after the first.
    pub info_fragments: u64,
}

/// An SDO Information answer being sent in fragments.
#[derive(Clone, Copy, Debug)]
struct InfoTransfer {
    /// The response opcode (without the incomplete bit).
    opcode: u8,
    /// The answer's length, bytes (in [`SdoServer::info`]).
    len: usize,
    /// Bytes already sent.
    offset: usize,
    /// The mailbox counter of the last fragment.
    counter: u8,
}

#[derive(Clone, Debug, Default)]
struct SegmentedUpload {
    len: usize,
    offset: usize,
    toggle: bool,
}

/// An SDO server over the CoE mailbox (see the module docs).
#[derive(Clone, Debug)]
pub struct SdoServer {
    /// The value of a segmented upload in progress (allocated once, [`MAX_OBJECT_LEN`]).
    value: Vec<u8>,
    upload: Option<SegmentedUpload>,
    /// The SDO Information answer being sent (allocated once, [`MAX_INFO_LEN`]).
    info: Vec<u8>,
    info_transfer: Option<InfoTransfer>,
    stats: MailboxStats,
}

impl Default for SdoServer {
    fn default() -> Self {
        Self::new()
    }
}

fn u16_at(b: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_le_bytes([*b.get(at)?, *b.get(at + 1)?]))
}

impl SdoServer {
    /// A server with no transfer in progress.
    pub fn new() -> Self {
        SdoServer {
            value: vec![0; MAX_OBJECT_LEN],
            upload: None,
            info: vec![0; MAX_INFO_LEN],
            info_transfer: None,
            stats: MailboxStats::default(),
        }
    }

    /// The counters.
    pub fn stats(&self) -> MailboxStats {
        self.stats
    }

    /// Handles one request (the whole write mailbox, padding allowed) and writes the answer
    /// into `response` (the read mailbox, at least 16 bytes; the rest is left for the caller to
    /// pad). Returns the answer's length, bytes, or `None` when nothing is answered.
    pub fn handle(
        &mut self,
        request: &[u8],
        od: &mut impl ObjectDictionary,
        response: &mut [u8],
    ) -> Option<usize> {
        self.stats.requests += 1;
        let (Some(len), Some(&kind)) = (u16_at(request, 0), request.get(5)) else {
            self.stats.malformed += 1;
            return None;
        };
        let len = usize::from(len);
        if len < 3 || MAILBOX_HEADER_LEN + len > request.len() || response.len() < 16 {
            self.stats.malformed += 1;
            return None;
        }
        let counter = (kind >> 4) & 0x07;
        let service = u16_at(request, 6).map_or(0, |c| (c >> 12) as u8);
        if kind & 0x0F == MAILBOX_TYPE_COE && service == COE_SDO_INFO {
            let body = request.get(MAILBOX_HEADER_LEN..MAILBOX_HEADER_LEN + len)?;
            return self.info_request(body, counter, od, response);
        }
        if kind & 0x0F != MAILBOX_TYPE_COE || service != COE_SDO_REQUEST {
            self.stats.unsupported += 1;
            return None;
        }
        let body = request.get(MAILBOX_HEADER_LEN..MAILBOX_HEADER_LEN + len)?;
        let cmd = body.get(2).copied().unwrap_or(0);
        let index = u16_at(body, 3).unwrap_or(0);
        let sub = body.get(5).copied().unwrap_or(0);
        let answer = match cmd >> 5 {
            2 => self.initiate_upload(cmd, index, sub, od, response),
            3 => self.upload_segment(cmd, response),
            1 => Self::initiate_download(cmd, index, sub, body, od, response),
            4 => {
                // The master aborts: drop the transfer, no answer.
                self.upload = None;
                return None;
            }
            _ => Err(SdoAbort::InvalidCommand),
        };
        let n = match answer {
            Ok(n) => n,
            Err(abort) => {
                self.upload = None;
                self.stats.aborts += 1;
                Self::abort(index, sub, abort, response)
            }
        };
        if let Some(b) = response.get_mut(5) {
            *b = MAILBOX_TYPE_COE | (counter << 4);
        }
        self.stats.responses += 1;
        Some(n)
    }

    /// Whether an SDO Information answer has fragments left to send.
    pub fn fragment_pending(&self) -> bool {
        self.info_transfer.is_some()
    }

    /// The next fragment of an SDO Information answer into `response` (the read mailbox, whose
    /// last message the master has read); `None` when none is pending. Returns its length,
    /// bytes.
    pub fn next_fragment(&mut self, response: &mut [u8]) -> Option<usize> {
        let n = self.info_fragment(response)?;
        self.stats.info_fragments += 1;
        Some(n)
    }

    /// An SDO Information request (`body` from the CoE header on): the whole answer into
    /// [`SdoServer::info`], then its first fragment into `response`.
    fn info_request(
        &mut self,
        body: &[u8],
        counter: u8,
        od: &impl ObjectDictionary,
        response: &mut [u8],
    ) -> Option<usize> {
        self.stats.info_requests += 1;
        self.info_transfer = None;
        let opcode = body.get(2).copied().unwrap_or(0) & !info_opcode::INCOMPLETE;
        let data = body.get(6..).unwrap_or_default();
        let answer = match opcode {
            info_opcode::GET_OD_LIST_REQ => self.od_list(data, od),
            info_opcode::GET_OBJECT_DESC_REQ => self.object_description(data, od),
            info_opcode::GET_ENTRY_DESC_REQ => self.entry_description(data, od),
            _ => Err(SdoAbort::InvalidCommand),
        };
        let (opcode, len) = match answer {
            Ok(answer) => answer,
            Err(abort) => {
                if let Some(d) = self.info.get_mut(..4) {
                    d.copy_from_slice(&abort.code().to_le_bytes());
                }
                self.stats.aborts += 1;
                (info_opcode::SDO_INFO_ERROR, 4)
            }
        };
        self.info_transfer = Some(InfoTransfer {
            opcode,
            len,
            offset: 0,
            counter,
        });
        let n = self.info_fragment(response)?;
        self.stats.responses += 1;
        Some(n)
    }

    /// Writes the next fragment of the pending answer: mailbox header (the counter moves on
    /// from the request's, 1..7), CoE header (service 8), opcode with the incomplete bit while
    /// fragments follow, reserved byte, u16 fragments left, data.
    fn info_fragment(&mut self, response: &mut [u8]) -> Option<usize> {
        let mut t = self.info_transfer?;
        let room = response.len().checked_sub(MAILBOX_HEADER_LEN + 6)?;
        if room == 0 {
            self.info_transfer = None;
            return None;
        }
        let remaining = t.len.saturating_sub(t.offset);
        let chunk = remaining.min(room);
        let left_after = (remaining - chunk).div_ceil(room);
        let src = self.info.get(t.offset..t.offset + chunk)?;
        let total = Self::headers(response, 6 + chunk, COE_SDO_INFO);
        let counter = if t.offset == 0 {
            t.counter
        } else {
            t.counter % 7 + 1
        };
        if let Some(b) = response.get_mut(5) {
            *b = MAILBOX_TYPE_COE | (counter << 4);
        }
        let incomplete = if left_after > 0 {
            info_opcode::INCOMPLETE
        } else {
            0
        };
        let left = u16::try_from(left_after).unwrap_or(u16::MAX).to_le_bytes();
        if let Some(h) = response.get_mut(8..12) {
            h.copy_from_slice(&[t.opcode | incomplete, 0, left[0], left[1]]);
        }
        if let Some(d) = response.get_mut(12..12 + chunk) {
            d.copy_from_slice(src);
        }
        t.offset += chunk;
        t.counter = counter;
        self.info_transfer = (left_after > 0).then_some(t);
        Some(total)
    }

    /// Get OD List: u16 list type, then the five counts (type 0) or the indices.
    fn od_list(
        &mut self,
        data: &[u8],
        od: &impl ObjectDictionary,
    ) -> Result<(u8, usize), SdoAbort> {
        let list_type = u16_at(data, 0).ok_or(SdoAbort::LengthTooLow)?;
        if list_type > 5 {
            return Err(SdoAbort::ValueRange);
        }
        let mut indices = [0u16; (MAX_INFO_LEN - 2) / 2];
        let n = od.object_list(&mut indices).min(indices.len());
        let all = indices.get(..n).unwrap_or_default();
        let in_list = |index: u16, t: u16| -> bool {
            let bit = match t {
                1 => return true,
                2 => access::RXPDO,
                3 => access::TXPDO,
                4 => access::BACKUP,
                _ => access::SETTINGS,
            };
            let max_sub = od.object_info(index).map_or(0, |o| o.max_sub);
            (0..=max_sub).any(|sub| {
                od.entry_info(index, sub)
                    .is_some_and(|e| e.access & bit != 0)
            })
        };
        let out = &mut self.info;
        if let Some(d) = out.get_mut(..2) {
            d.copy_from_slice(&list_type.to_le_bytes());
        }
        let mut at = 2;
        let mut put = |v: u16, at: &mut usize| {
            if let Some(d) = out.get_mut(*at..*at + 2) {
                d.copy_from_slice(&v.to_le_bytes());
                *at += 2;
            }
        };
        if list_type == 0 {
            for t in 1..=5u16 {
                let count = all.iter().filter(|i| in_list(**i, t)).count();
                put(u16::try_from(count).unwrap_or(u16::MAX), &mut at);
            }
        } else {
            for &index in all.iter().filter(|i| in_list(**i, list_type)) {
                put(index, &mut at);
            }
        }
        Ok((info_opcode::GET_OD_LIST_RES, at))
    }

    /// Get Object Description: u16 index, u16 data type, u8 max sub-index, u8 object code,
    /// name.
    fn object_description(
        &mut self,
        data: &[u8],
        od: &impl ObjectDictionary,
    ) -> Result<(u8, usize), SdoAbort> {
        let index = u16_at(data, 0).ok_or(SdoAbort::LengthTooLow)?;
        let o = od.object_info(index).ok_or(SdoAbort::NoObject)?;
        let name = o.name.as_bytes();
        let len = (6 + name.len()).min(self.info.len());
        let [i0, i1] = index.to_le_bytes();
        let [t0, t1] = o.data_type.to_le_bytes();
        if let Some(d) = self.info.get_mut(..6) {
            d.copy_from_slice(&[i0, i1, t0, t1, o.max_sub, o.object_code]);
        }
        if let (Some(d), Some(src)) = (self.info.get_mut(6..len), name.get(..len - 6)) {
            d.copy_from_slice(src);
        }
        Ok((info_opcode::GET_OBJECT_DESC_RES, len))
    }

    /// Get Entry Description: u16 index, u8 sub-index, u8 value info, u16 data type, u16 bit
    /// length, u16 object access, name.
    fn entry_description(
        &mut self,
        data: &[u8],
        od: &impl ObjectDictionary,
    ) -> Result<(u8, usize), SdoAbort> {
        let index = u16_at(data, 0).ok_or(SdoAbort::LengthTooLow)?;
        let sub = data.get(2).copied().ok_or(SdoAbort::LengthTooLow)?;
        if od.object_info(index).is_none() {
            return Err(SdoAbort::NoObject);
        }
        let e = od.entry_info(index, sub).ok_or(SdoAbort::NoSubIndex)?;
        let name = e.name.as_bytes();
        let len = (10 + name.len()).min(self.info.len());
        let [i0, i1] = index.to_le_bytes();
        let [t0, t1] = e.data_type.to_le_bytes();
        let [b0, b1] = e.bit_len.to_le_bytes();
        let [a0, a1] = e.access.to_le_bytes();
        if let Some(d) = self.info.get_mut(..10) {
            d.copy_from_slice(&[i0, i1, sub, 0, t0, t1, b0, b1, a0, a1]);
        }
        if let (Some(d), Some(src)) = (self.info.get_mut(10..len), name.get(..len - 10)) {
            d.copy_from_slice(src);
        }
        Ok((info_opcode::GET_ENTRY_DESC_RES, len))
    }

    /// Writes the mailbox and CoE headers for a body of `body_len` bytes (CoE header
    /// included) and returns the whole length.
    fn headers(response: &mut [u8], body_len: usize, service: u8) -> usize {
        let len = u16::try_from(body_len).unwrap_or(u16::MAX).to_le_bytes();
        if let Some(h) = response.get_mut(..8) {
            h.copy_from_slice(&[len[0], len[1], 0, 0, 0, MAILBOX_TYPE_COE, 0, service << 4]);
        }
        MAILBOX_HEADER_LEN + body_len
    }

    fn sdo_head(response: &mut [u8], cmd: u8, index: u16, sub: u8) {
        let [i0, i1] = index.to_le_bytes();
        if let Some(h) = response.get_mut(8..12) {
            h.copy_from_slice(&[cmd, i0, i1, sub]);
        }
    }

    fn abort(index: u16, sub: u8, abort: SdoAbort, response: &mut [u8]) -> usize {
        let n = Self::headers(response, 10, COE_SDO_REQUEST);
        Self::sdo_head(response, 0x80, index, sub);
        if let Some(d) = response.get_mut(12..16) {
            d.copy_from_slice(&abort.code().to_le_bytes());
        }
        n
    }

    fn initiate_upload(
        &mut self,
        cmd: u8,
        index: u16,
        sub: u8,
        od: &impl ObjectDictionary,
        response: &mut [u8],
    ) -> Result<usize, SdoAbort> {
        if cmd & 0x10 != 0 {
            return Err(SdoAbort::NoCompleteAccess);
        }
        self.upload = None;
        let n = od.read(index, sub, &mut self.value)?.min(self.value.len());
        let value = self.value.get(..n).unwrap_or_default();
        if n <= 4 {
            let out = Self::headers(response, 10, COE_SDO_RESPONSE);
            // Expedited, size indicated, 4 - n unused bytes.
            let cmd = 0x43 | (((4 - n) as u8) << 2);
            Self::sdo_head(response, cmd, index, sub);
            let mut data = [0u8; 4];
            if let Some(d) = data.get_mut(..n) {
                d.copy_from_slice(value);
            }
            if let Some(d) = response.get_mut(12..16) {
                d.copy_from_slice(&data);
            }
            return Ok(out);
        }
        let size = u32::try_from(n).unwrap_or(u32::MAX).to_le_bytes();
        Self::sdo_head(response, 0x41, index, sub);
        if let Some(d) = response.get_mut(12..16) {
            d.copy_from_slice(&size);
        }
        if 16 + n <= response.len() {
            // Normal upload: the whole value in this response.
            if let Some(d) = response.get_mut(16..16 + n) {
                d.copy_from_slice(value);
            }
            return Ok(Self::headers(response, 10 + n, COE_SDO_RESPONSE));
        }
        self.upload = Some(SegmentedUpload {
            len: n,
            offset: 0,
            toggle: false,
        });
        Ok(Self::headers(response, 10, COE_SDO_RESPONSE))
    }

    fn upload_segment(&mut self, cmd: u8, response: &mut [u8]) -> Result<usize, SdoAbort> {
        let Some(up) = self.upload.as_mut() else {
            return Err(SdoAbort::InvalidCommand);
        };
        let toggle = cmd & 0x10 != 0;
        if toggle != up.toggle {
            return Err(SdoAbort::ToggleBit);
        }
        let room = response.len().saturating_sub(9);
        let remaining = up.len.saturating_sub(up.offset);
        let chunk = remaining.min(room);
        let last = chunk == remaining;
        let src = self
            .value
            .get(up.offset..up.offset + chunk)
            .ok_or(SdoAbort::General)?;
        // At least 7 data bytes; the unused ones are counted in bits 1..3.
        let padded = chunk.max(7);
        let unused = (padded - chunk) as u8;
        let seg_cmd = (u8::from(toggle) << 4) | (unused << 1) | u8::from(last);
        if let Some(b) = response.get_mut(8) {
            *b = seg_cmd;
        }
        if let Some(d) = response.get_mut(9..9 + padded) {
            d.fill(0);
            if let Some(d) = d.get_mut(..chunk) {
                d.copy_from_slice(src);
            }
        }
        up.offset += chunk;
        up.toggle = !up.toggle;
        if last {
            self.upload = None;
        }
        Ok(Self::headers(response, 3 + padded, COE_SDO_RESPONSE))
    }

    fn initiate_download(
        cmd: u8,
        index: u16,
        sub: u8,
        body: &[u8],
        od: &mut impl ObjectDictionary,
        response: &mut [u8],
    ) -> Result<usize, SdoAbort> {
        if cmd & 0x10 != 0 {
            return Err(SdoAbort::NoCompleteAccess);
        }
        let expedited = cmd & 0x02 != 0;
        let size_indicated = cmd & 0x01 != 0;
        let data = if expedited {
            let n = if size_indicated {
                4 - usize::from((cmd >> 2) & 0x03)
            } else {
                4
            };
            body.get(6..6 + n).ok_or(SdoAbort::LengthTooLow)?
        } else {
            if !size_indicated {
                return Err(SdoAbort::InvalidCommand);
            }
            let size = body
                .get(6..10)
                .and_then(|s| <[u8; 4]>::try_from(s).ok())
                .map(u32::from_le_bytes)
                .ok_or(SdoAbort::LengthTooLow)?;
            let size = usize::try_from(size).map_err(|_| SdoAbort::ObjectTooLarge)?;
            // Only what fits one mailbox: segmented downloads are not served.
            body.get(10..10 + size).ok_or(SdoAbort::InvalidCommand)?
        };
        od.write(index, sub, data)?;
        let n = Self::headers(response, 10, COE_SDO_RESPONSE);
        Self::sdo_head(response, 0x60, index, sub);
        if let Some(d) = response.get_mut(12..16) {
            d.fill(0);
        }
        Ok(n)
    }
}
