//! The classic CAN 2.0A data frame (11-bit identifier, up to 8 data bytes), the node id of
//! CiA 301, and the 11-byte UDP framing of `docs/protocols/canopen.md` §1.3
//! (`struct.pack('<HB8s', id, len, data)`).

use core::fmt;

/// The largest 11-bit CAN identifier (CAN 2.0A).
pub const MAX_STANDARD_ID: u16 = 0x7FF;
/// Size of one frame in the UDP framing: u16 id (little-endian), u8 length, 8 data bytes
/// (`docs/protocols/canopen.md` §1.3).
pub const UDP_FRAME_LEN: usize = 11;

/// Why a frame, a datagram or a node id is not valid.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum FrameError {
    /// The identifier does not fit in 11 bits.
    #[error("CAN identifier 0x{id:X} is beyond the 11-bit range (max 0x7FF)")]
    IdOutOfRange {
        /// The identifier given.
        id: u32,
    },
    /// More than 8 data bytes.
    #[error("a CAN frame carries at most 8 data bytes, got {len}")]
    TooLong {
        /// The length given, bytes.
        len: usize,
    },
    /// A UDP datagram that is not exactly [`UDP_FRAME_LEN`] bytes.
    #[error("a CAN-over-UDP datagram is 11 bytes, got {len}")]
    BadDatagramLength {
        /// The datagram's length, bytes.
        len: usize,
    },
    /// A CANopen node id outside 1..=127 (CiA 301).
    #[error("CANopen node id {node} is outside 1..=127")]
    BadNodeId {
        /// The node id given.
        node: u8,
    },
}

impl tandem_hal::Error for FrameError {
    fn kind(&self) -> tandem_hal::ErrorKind {
        match self {
            FrameError::BadNodeId { .. } => tandem_hal::ErrorKind::Rejected,
            _ => tandem_hal::ErrorKind::Protocol,
        }
    }
}

/// A CAN 2.0A data frame: an 11-bit identifier (COB-ID) and 0..=8 data bytes. Bytes beyond
/// `len` are always zero, so two frames with the same payload compare equal.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct CanFrame {
    id: u16,
    len: u8,
    data: [u8; 8],
}

impl CanFrame {
    /// A frame with identifier `id` and payload `data`.
    ///
    /// # Errors
    /// [`FrameError::IdOutOfRange`] beyond 0x7FF, [`FrameError::TooLong`] beyond 8 bytes.
    pub fn new(id: u16, data: &[u8]) -> Result<Self, FrameError> {
        if id > MAX_STANDARD_ID {
            return Err(FrameError::IdOutOfRange { id: u32::from(id) });
        }
        let len = data.len();
        let mut bytes = [0u8; 8];
        let slot = bytes.get_mut(..len).ok_or(FrameError::TooLong { len })?;
        slot.copy_from_slice(data);
        Ok(CanFrame {
            id,
            // len <= 8 here.
            len: len as u8,
            data: bytes,
        })
    }

    /// A frame from an identifier, a length and all 8 data bytes (the shape of the UDP
    /// framing); bytes beyond `len` are cleared.
    ///
    /// # Errors
    /// As [`new`](CanFrame::new).
    pub fn from_parts(id: u16, len: u8, data: [u8; 8]) -> Result<Self, FrameError> {
        let payload = data.get(..usize::from(len)).ok_or(FrameError::TooLong {
            len: usize::from(len),
        })?;
        Self::new(id, payload)
    }

    /// A frame of 8 data bytes (SDO, EMCY).
    ///
    /// # Errors
    /// [`FrameError::IdOutOfRange`] beyond 0x7FF.
    pub fn with_data8(id: u16, data: [u8; 8]) -> Result<Self, FrameError> {
        Self::from_parts(id, 8, data)
    }

    /// The 11-bit identifier (the COB-ID of CiA 301).
    pub const fn id(&self) -> u16 {
        self.id
    }

    /// How many data bytes, 0..=8.
    pub const fn len(&self) -> u8 {
        self.len
    }

    /// Whether the frame carries no data (SYNC without counter, for example).
    pub const fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The payload: the first `len` data bytes.
    pub fn data(&self) -> &[u8] {
        self.data.get(..usize::from(self.len)).unwrap_or(&[])
    }

    /// All 8 data bytes, zero beyond `len`.
    pub const fn raw_data(&self) -> [u8; 8] {
        self.data
    }

    /// The frame in the UDP framing: id (u16 little-endian), len (u8), 8 data bytes
    /// (`docs/protocols/canopen.md` §1.3).
    pub fn to_udp(&self) -> [u8; UDP_FRAME_LEN] {
        let mut out = [0u8; UDP_FRAME_LEN];
        let (head, data) = out.split_at_mut(3);
        head.copy_from_slice(&[self.id.to_le_bytes()[0], self.id.to_le_bytes()[1], self.len]);
        data.copy_from_slice(&self.data);
        out
    }

    /// A frame from one datagram of the UDP framing. Data bytes beyond `len` are ignored
    /// (Python's `8s` pads with zeros; nothing else is promised).
    ///
    /// # Errors
    /// [`FrameError::BadDatagramLength`] unless exactly 11 bytes, then as
    /// [`from_parts`](CanFrame::from_parts).
    pub fn from_udp(datagram: &[u8]) -> Result<Self, FrameError> {
        let bytes: &[u8; UDP_FRAME_LEN] =
            datagram
                .try_into()
                .map_err(|_| FrameError::BadDatagramLength {
                    len: datagram.len(),
                })?;
        let [id_lo, id_hi, len, data @ ..] = *bytes;
        Self::from_parts(u16::from_le_bytes([id_lo, id_hi]), len, data)
    }
}

impl fmt::Debug for CanFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "CanFrame({:03X} [{}]", self.id, self.len)?;
        for b in self.data() {
            write!(f, " {b:02X}")?;
        }
        f.write_str(")")
    }
}

impl fmt::Display for CanFrame {
    /// candump style: `181#2700E8030000`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:03X}#", self.id)?;
        for b in self.data() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

/// A CANopen node id, 1..=127 (CiA 301; 0 addresses all nodes in NMT only).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct NodeId(u8);

impl NodeId {
    /// A node id.
    ///
    /// # Errors
    /// [`FrameError::BadNodeId`] outside 1..=127.
    pub const fn new(node: u8) -> Result<Self, FrameError> {
        if node >= 1 && node <= 127 {
            Ok(NodeId(node))
        } else {
            Err(FrameError::BadNodeId { node })
        }
    }

    /// The raw id.
    pub const fn get(self) -> u8 {
        self.0
    }

    /// `base + id` as a COB-ID (for example 0x580 + id, the SDO response).
    pub const fn cob(self, base: u16) -> u16 {
        base + self.0 as u16
    }
}

impl fmt::Display for NodeId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

impl TryFrom<u8> for NodeId {
    type Error = FrameError;
    fn try_from(node: u8) -> Result<Self, FrameError> {
        NodeId::new(node)
    }
}
