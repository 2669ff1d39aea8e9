//! EtherCAT frames on Ethernet: parsing in place, PDU views and a test builder
//! (`docs/protocols/ethercat.md` §3.1). Pure, no allocation.

/// The EtherType of EtherCAT frames (`docs/protocols/ethercat.md` §3.1).
pub const ETHERTYPE_ETHERCAT: u16 = 0x88A4;
/// Length of the Ethernet header (dst, src, EtherType), bytes.
pub const ETH_HEADER_LEN: usize = 14;
/// Length of the EtherCAT header, bytes.
pub const ECAT_HEADER_LEN: usize = 2;
/// Length of a PDU header (cmd, idx, address, len, irq), bytes.
pub const PDU_HEADER_LEN: usize = 10;
/// Length of a PDU's working counter, bytes.
pub const WKC_LEN: usize = 2;
/// The EtherCAT header type of frames carrying PDUs (`docs/protocols/ethercat.md` §3.1).
pub const HEADER_TYPE_PDU: u8 = 1;
/// Largest length an 11-bit length field holds, bytes.
pub const MAX_LEN_11: usize = 0x07FF;

/// Bit 14 of a PDU's length field: the frame has circulated (`docs/protocols/ethercat.md` §3.1).
const CIRCULATING: u16 = 1 << 14;
/// Bit 15 of a PDU's length field: another PDU follows (`docs/protocols/ethercat.md` §3.1).
const MORE_FOLLOWS: u16 = 1 << 15;

/// An EtherCAT command (`docs/protocols/ethercat.md` §3.1 command table, ETG.1000.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Command {
    /// No operation (code 0): no device touches the PDU.
    Nop,
    /// Auto-increment physical read (1).
    Aprd,
    /// Auto-increment physical write (2).
    Apwr,
    /// Auto-increment physical read-write (3).
    Aprw,
    /// Configured-address physical read (4).
    Fprd,
    /// Configured-address physical write (5).
    Fpwr,
    /// Configured-address physical read-write (6).
    Fprw,
    /// Broadcast read (7).
    Brd,
    /// Broadcast write (8).
    Bwr,
    /// Broadcast read-write (9).
    Brw,
    /// Logical read (10).
    Lrd,
    /// Logical write (11).
    Lwr,
    /// Logical read-write (12).
    Lrw,
    /// Auto-increment read, multiple write (13).
    Armw,
    /// Configured-address read, multiple write (14).
    Frmw,
}

impl Command {
    /// The command of a wire code, `None` for codes above 14.
    pub const fn from_code(code: u8) -> Option<Command> {
        Some(match code {
            0 => Command::Nop,
            1 => Command::Aprd,
            2 => Command::Apwr,
            3 => Command::Aprw,
            4 => Command::Fprd,
            5 => Command::Fpwr,
            6 => Command::Fprw,
            7 => Command::Brd,
            8 => Command::Bwr,
            9 => Command::Brw,
            10 => Command::Lrd,
            11 => Command::Lwr,
            12 => Command::Lrw,
            13 => Command::Armw,
            14 => Command::Frmw,
            _ => return None,
        })
    }

    /// The wire code of the command.
    pub const fn code(self) -> u8 {
        match self {
            Command::Nop => 0,
            Command::Aprd => 1,
            Command::Apwr => 2,
            Command::Aprw => 3,
            Command::Fprd => 4,
            Command::Fpwr => 5,
            Command::Fprw => 6,
            Command::Brd => 7,
            Command::Bwr => 8,
            Command::Brw => 9,
            Command::Lrd => 10,
            Command::Lwr => 11,
            Command::Lrw => 12,
            Command::Armw => 13,
            Command::Frmw => 14,
        }
    }

    /// Whether the command carries a 32-bit logical address instead of `adp`/`ado`.
    pub const fn is_logical(self) -> bool {
        matches!(self, Command::Lrd | Command::Lwr | Command::Lrw)
    }
}

/// Why a byte buffer is not a well-formed EtherCAT frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// The buffer ends before a header that must be there.
    #[error("frame truncated: {need} bytes needed, {have} present")]
    Truncated {
        /// Bytes needed, counted from the start of the frame.
        need: usize,
        /// Bytes present.
        have: usize,
    },
    /// The EtherType is not 0x88A4.
    #[error("EtherType {0:#06x} is not EtherCAT (0x88a4)")]
    BadEtherType(u16),
    /// The EtherCAT header type is not 1 (PDUs).
    #[error("EtherCAT header type {0} is not 1 (PDUs)")]
    BadHeaderType(u8),
    /// A PDU's data and working counter reach past the EtherCAT payload.
    #[error("PDU at offset {offset} with {len} data bytes goes past the {available}-byte payload")]
    PduBeyondFrame {
        /// Offset of the PDU header from the start of the frame, bytes.
        offset: usize,
        /// The PDU's data length, bytes.
        len: usize,
        /// Bytes of payload left from the PDU header on, bytes.
        available: usize,
    },
    /// A builder's buffer is too small, or a PDU's data is longer than 11 bits can say.
    #[error("no room in the frame buffer: {need} bytes needed, {have} available")]
    NoRoom {
        /// Bytes needed.
        need: usize,
        /// Bytes available.
        have: usize,
    },
}

impl tandem_hal::Error for FrameError {
    fn kind(&self) -> tandem_hal::ErrorKind {
        tandem_hal::ErrorKind::Protocol
    }
}

fn u16_le(b: &[u8], at: usize) -> u16 {
    match b.get(at..at + 2) {
        Some(&[lo, hi]) => u16::from_le_bytes([lo, hi]),
        _ => 0,
    }
}

/// Checks the Ethernet and EtherCAT headers and walks every PDU header; returns the payload
/// range (after the EtherCAT header, `len` bytes long).
fn validate(frame: &[u8]) -> Result<(usize, usize), FrameError> {
    let hdr_end = ETH_HEADER_LEN + ECAT_HEADER_LEN;
    if frame.len() < hdr_end {
        return Err(FrameError::Truncated {
            need: hdr_end,
            have: frame.len(),
        });
    }
    let ethertype = match frame.get(12..14) {
        Some(&[hi, lo]) => u16::from_be_bytes([hi, lo]),
        _ => 0,
    };
    if ethertype != ETHERTYPE_ETHERCAT {
        return Err(FrameError::BadEtherType(ethertype));
    }
    let header = u16_le(frame, ETH_HEADER_LEN);
    let kind = (header >> 12) as u8;
    if kind != HEADER_TYPE_PDU {
        return Err(FrameError::BadHeaderType(kind));
    }
    let payload_len = usize::from(header) & MAX_LEN_11;
    if frame.len() < hdr_end + payload_len {
        return Err(FrameError::Truncated {
            need: hdr_end + payload_len,
            have: frame.len(),
        });
    }
    let mut at = 0usize;
    loop {
        let offset = hdr_end + at;
        if at + PDU_HEADER_LEN > payload_len {
            return Err(FrameError::Truncated {
                need: offset + PDU_HEADER_LEN,
                have: hdr_end + payload_len,
            });
        }
        let lenf = u16_le(frame, offset + 6);
        let len = usize::from(lenf) & MAX_LEN_11;
        let total = PDU_HEADER_LEN + len + WKC_LEN;
        if at + total > payload_len {
            return Err(FrameError::PduBeyondFrame {
                offset,
                len,
                available: payload_len - at,
            });
        }
        at += total;
        if lenf & MORE_FOLLOWS == 0 {
            return Ok((hdr_end, payload_len));
        }
    }
}

/// A validated EtherCAT frame borrowed mutably, so devices can process it in place.
#[derive(Debug)]
pub struct EcatFrame<'a> {
    eth: &'a mut [u8],
    payload: &'a mut [u8],
}

impl<'a> EcatFrame<'a> {
    /// Validates `frame` (Ethernet header, EtherCAT header, every PDU header and length) and
    /// borrows it. Padding after the EtherCAT payload is allowed and ignored.
    pub fn parse(frame: &'a mut [u8]) -> Result<EcatFrame<'a>, FrameError> {
        let (start, len) = validate(frame)?;
        let (eth, rest) = frame
            .split_at_mut_checked(start)
            .ok_or(FrameError::Truncated {
                need: start,
                have: 0,
            })?;
        let (payload, _padding) = rest
            .split_at_mut_checked(len)
            .ok_or(FrameError::Truncated {
                need: start + len,
                have: start,
            })?;
        Ok(EcatFrame { eth, payload })
    }

    fn mac(&self, at: usize) -> [u8; 6] {
        let mut m = [0u8; 6];
        if let Some(s) = self.eth.get(at..at + 6) {
            m.copy_from_slice(s);
        }
        m
    }

    /// Destination MAC address.
    pub fn dst(&self) -> [u8; 6] {
        self.mac(0)
    }

    /// Source MAC address.
    pub fn src(&self) -> [u8; 6] {
        self.mac(6)
    }

    /// Mutable source MAC address (a real ESC ORs 0x02 into its first byte on port 0,
    /// `docs/protocols/ethercat.md` §3.1).
    pub fn src_mut(&mut self) -> &mut [u8] {
        self.eth.get_mut(6..12).unwrap_or_default()
    }

    /// Length of the PDU payload from the EtherCAT header, bytes.
    pub fn payload_len(&self) -> usize {
        self.payload.len()
    }

    /// Iterates the PDUs as mutable views, in wire order.
    pub fn pdus(&mut self) -> PduIter<'_> {
        PduIter {
            rest: &mut self.payload[..],
            done: false,
        }
    }
}

/// Iterator over a validated frame's PDUs.
#[derive(Debug)]
pub struct PduIter<'a> {
    rest: &'a mut [u8],
    done: bool,
}

impl<'a> Iterator for PduIter<'a> {
    type Item = PduMut<'a>;

    fn next(&mut self) -> Option<PduMut<'a>> {
        if self.done {
            return None;
        }
        let rest = core::mem::take(&mut self.rest);
        let (header, rest) = rest.split_at_mut_checked(PDU_HEADER_LEN)?;
        let header: &mut [u8; PDU_HEADER_LEN] = header.try_into().ok()?;
        let lenf = u16::from_le_bytes([header[6], header[7]]);
        let len = usize::from(lenf) & MAX_LEN_11;
        let (data, rest) = rest.split_at_mut_checked(len)?;
        let (wkc, rest) = rest.split_at_mut_checked(WKC_LEN)?;
        let wkc: &mut [u8; WKC_LEN] = wkc.try_into().ok()?;
        self.rest = rest;
        self.done = lenf & MORE_FOLLOWS == 0;
        Some(PduMut { header, data, wkc })
    }
}

/// A mutable view of one PDU inside a frame.
#[derive(Debug)]
pub struct PduMut<'a> {
    header: &'a mut [u8; PDU_HEADER_LEN],
    data: &'a mut [u8],
    wkc: &'a mut [u8; WKC_LEN],
}

impl PduMut<'_> {
    /// The raw command code.
    pub fn cmd_code(&self) -> u8 {
        self.header[0]
    }

    /// The command, `None` for an unknown code (devices pass such PDUs on untouched).
    pub fn command(&self) -> Option<Command> {
        Command::from_code(self.header[0])
    }

    /// The index the master uses to match replies.
    pub fn idx(&self) -> u8 {
        self.header[1]
    }

    /// The address position (`adp`): auto-increment position or station address.
    pub fn adp(&self) -> u16 {
        u16::from_le_bytes([self.header[2], self.header[3]])
    }

    /// Sets `adp`.
    pub fn set_adp(&mut self, adp: u16) {
        self.header[2..4].copy_from_slice(&adp.to_le_bytes());
    }

    /// The register offset (`ado`) of a physical command.
    pub fn ado(&self) -> u16 {
        u16::from_le_bytes([self.header[4], self.header[5]])
    }

    /// The 32-bit logical address of LRD/LWR/LRW (the same bytes as `adp`/`ado`).
    pub fn logical(&self) -> u32 {
        u32::from_le_bytes([
            self.header[2],
            self.header[3],
            self.header[4],
            self.header[5],
        ])
    }

    fn len_field(&self) -> u16 {
        u16::from_le_bytes([self.header[6], self.header[7]])
    }

    /// The data length, bytes.
    pub fn len(&self) -> usize {
        self.data.len()
    }

    /// Whether the data is empty.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// The circulating bit (bit 14 of the length field).
    pub fn circulating(&self) -> bool {
        self.len_field() & CIRCULATING != 0
    }

    /// The more-follows bit (bit 15 of the length field).
    pub fn more_follows(&self) -> bool {
        self.len_field() & MORE_FOLLOWS != 0
    }

    /// The interrupt field.
    pub fn irq(&self) -> u16 {
        u16::from_le_bytes([self.header[8], self.header[9]])
    }

    /// The data.
    pub fn data(&self) -> &[u8] {
        self.data
    }

    /// The data, mutable.
    pub fn data_mut(&mut self) -> &mut [u8] {
        self.data
    }

    /// The working counter.
    pub fn wkc(&self) -> u16 {
        u16::from_le_bytes(*self.wkc)
    }

    /// Sets the working counter.
    pub fn set_wkc(&mut self, wkc: u16) {
        *self.wkc = wkc.to_le_bytes();
    }
}

/// The 32-bit address field of a physical command: `adp` in the low half, `ado` in the high.
pub const fn physical(adp: u16, ado: u16) -> u32 {
    (adp as u32) | ((ado as u32) << 16)
}

/// Builds an EtherCAT frame into a caller's buffer (for tests and masters).
#[derive(Debug)]
pub struct FrameBuilder<'a> {
    buf: &'a mut [u8],
    at: usize,
    last_len_at: Option<usize>,
}

impl<'a> FrameBuilder<'a> {
    /// Starts a frame with the given MAC addresses in `buf`.
    pub fn new(buf: &'a mut [u8], dst: [u8; 6], src: [u8; 6]) -> Result<Self, FrameError> {
        let need = ETH_HEADER_LEN + ECAT_HEADER_LEN;
        let have = buf.len();
        let head: &mut [u8; ETH_HEADER_LEN + ECAT_HEADER_LEN] = buf
            .get_mut(..need)
            .and_then(|h| h.try_into().ok())
            .ok_or(FrameError::NoRoom { need, have })?;
        head[..6].copy_from_slice(&dst);
        head[6..12].copy_from_slice(&src);
        head[12..14].copy_from_slice(&ETHERTYPE_ETHERCAT.to_be_bytes());
        head[14..16].fill(0);
        Ok(FrameBuilder {
            buf,
            at: need,
            last_len_at: None,
        })
    }

    /// Appends a PDU. `address` is the logical address, or [`physical`]`(adp, ado)`.
    pub fn push(
        &mut self,
        cmd: Command,
        idx: u8,
        address: u32,
        data: &[u8],
    ) -> Result<&mut Self, FrameError> {
        let total = PDU_HEADER_LEN + data.len() + WKC_LEN;
        let need = self.at + total;
        let have = self.buf.len();
        if data.len() > MAX_LEN_11 || need - ETH_HEADER_LEN - ECAT_HEADER_LEN > MAX_LEN_11 {
            return Err(FrameError::NoRoom {
                need,
                have: MAX_LEN_11,
            });
        }
        let len_u16 = u16::try_from(data.len()).map_err(|_| FrameError::NoRoom { need, have })?;
        if let Some(prev) = self.last_len_at
            && let Some(b) = self.buf.get_mut(prev + 1)
        {
            *b |= (MORE_FOLLOWS >> 8) as u8;
        }
        let pdu = self
            .buf
            .get_mut(self.at..need)
            .ok_or(FrameError::NoRoom { need, have })?;
        let (head, rest) = pdu
            .split_at_mut_checked(PDU_HEADER_LEN)
            .ok_or(FrameError::NoRoom { need, have })?;
        let head: &mut [u8; PDU_HEADER_LEN] = head
            .try_into()
            .map_err(|_| FrameError::NoRoom { need, have })?;
        head[0] = cmd.code();
        head[1] = idx;
        head[2..6].copy_from_slice(&address.to_le_bytes());
        head[6..8].copy_from_slice(&len_u16.to_le_bytes());
        head[8..10].fill(0);
        let (d, w) = rest
            .split_at_mut_checked(data.len())
            .ok_or(FrameError::NoRoom { need, have })?;
        d.copy_from_slice(data);
        w.fill(0);
        self.last_len_at = Some(self.at + 6);
        self.at = need;
        Ok(self)
    }

    /// Writes the EtherCAT header and returns the frame length, bytes (no padding added).
    pub fn finish(self) -> usize {
        let payload = (self.at - ETH_HEADER_LEN - ECAT_HEADER_LEN) as u16;
        let header = (payload & MAX_LEN_11 as u16) | (u16::from(HEADER_TYPE_PDU) << 12);
        if let Some(h) = self.buf.get_mut(ETH_HEADER_LEN..ETH_HEADER_LEN + 2) {
            h.copy_from_slice(&header.to_le_bytes());
        }
        self.at
    }
}
