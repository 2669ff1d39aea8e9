//! PDO configuration by SDO (CiA 301; the remap sequence of `docs/protocols/canopen.md` §2):
//! communication parameters at 0x1400 + n (RPDO) / 0x1800 + n (TPDO), mapping at 0x1600 + n /
//! 0x1A00 + n, entries `index << 16 | sub << 8 | bits`.

use core::fmt;

use crate::cob;
use crate::frame::NodeId;
pub use tandem_cia402::objects::{decode_mapping_entry, mapping_entry};

/// Bit 31 of a PDO COB-ID (sub 1 of the communication parameter): the PDO is invalid.
pub const COB_ID_INVALID: u32 = 0x8000_0000;
/// Transmission type: synchronous, every SYNC.
pub const TRANSMISSION_SYNC: u8 = 1;
/// Transmission type: event-driven, manufacturer specific.
pub const TRANSMISSION_EVENT_MANUFACTURER: u8 = 254;
/// Transmission type: event-driven, device profile.
pub const TRANSMISSION_EVENT_PROFILE: u8 = 255;
/// The most entries a mapping holds here (8 bytes of whole-byte objects).
pub const MAX_ENTRIES: usize = 8;

/// Which way a PDO goes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum PdoDirection {
    /// Receive PDO: master to node.
    Receive,
    /// Transmit PDO: node to master.
    Transmit,
}

/// Why a PDO configuration is not usable.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum PdoConfigError {
    /// The PDO number is not 1..=4 (only the predefined connection set is supported).
    #[error("PDO number {number} is not 1..=4")]
    BadNumber {
        /// The number given.
        number: u8,
    },
    /// No entries, or more than [`MAX_ENTRIES`].
    #[error("a PDO maps 1..=8 objects, got {count}")]
    BadCount {
        /// Entries given.
        count: usize,
    },
    /// An entry of zero bits or not a whole number of bytes.
    #[error("mapping entry 0x{entry:08X} is not a whole number of bytes")]
    BadEntry {
        /// The entry.
        entry: u32,
    },
    /// More than 64 bits in all.
    #[error("the mapped objects need {bits} bits; a CAN PDO holds 64")]
    TooLong {
        /// Bits mapped.
        bits: u32,
    },
}

impl tandem_hal::Error for PdoConfigError {
    fn kind(&self) -> tandem_hal::ErrorKind {
        tandem_hal::ErrorKind::Rejected
    }
}

/// One SDO download of at most 4 bytes (a configuration write).
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct SdoWrite {
    /// Object index.
    pub index: u16,
    /// Sub-index.
    pub sub: u8,
    bytes: [u8; 4],
    len: u8,
}

impl SdoWrite {
    /// Writes a u8.
    pub const fn u8(index: u16, sub: u8, value: u8) -> Self {
        SdoWrite {
            index,
            sub,
            bytes: [value, 0, 0, 0],
            len: 1,
        }
    }

    /// Writes an i8.
    pub const fn i8(index: u16, sub: u8, value: i8) -> Self {
        Self::u8(index, sub, value as u8)
    }

    /// Writes a u16 (little-endian).
    pub const fn u16(index: u16, sub: u8, value: u16) -> Self {
        let [a, b] = value.to_le_bytes();
        SdoWrite {
            index,
            sub,
            bytes: [a, b, 0, 0],
            len: 2,
        }
    }

    /// Writes an i16 (little-endian).
    pub const fn i16(index: u16, sub: u8, value: i16) -> Self {
        Self::u16(index, sub, value as u16)
    }

    /// Writes a u32 (little-endian).
    pub const fn u32(index: u16, sub: u8, value: u32) -> Self {
        SdoWrite {
            index,
            sub,
            bytes: value.to_le_bytes(),
            len: 4,
        }
    }

    /// The bytes to download.
    pub fn data(&self) -> &[u8] {
        self.bytes.get(..usize::from(self.len)).unwrap_or(&[])
    }
}

impl fmt::Debug for SdoWrite {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:04X}:{:02X} = ", self.index, self.sub)?;
        match self.len {
            1 => write!(f, "0x{:02X}", self.bytes[0]),
            2 => write!(
                f,
                "0x{:04X}",
                u16::from_le_bytes([self.bytes[0], self.bytes[1]])
            ),
            _ => write!(f, "0x{:08X}", u32::from_le_bytes(self.bytes)),
        }
    }
}

/// A PDO's communication parameter and mapping, to be written by SDO in Pre-operational.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct PdoConfig {
    /// Receive or transmit.
    pub direction: PdoDirection,
    /// PDO number, 1..=4.
    pub number: u8,
    /// The COB-ID (11-bit).
    pub cob_id: u16,
    /// Transmission type (1..=240: every n-th SYNC; 254/255: event-driven).
    pub transmission_type: u8,
    entries: [u32; MAX_ENTRIES],
    count: u8,
}

impl PdoConfig {
    /// PDO `number` of `node` in `direction`, on its default COB-ID of the predefined
    /// connection set, mapping `entries`.
    ///
    /// # Errors
    /// [`PdoConfigError`] for a bad number, count or entry, or more than 8 bytes.
    pub fn new(
        direction: PdoDirection,
        number: u8,
        node: NodeId,
        transmission_type: u8,
        entries: &[u32],
    ) -> Result<Self, PdoConfigError> {
        let cob_id = match direction {
            PdoDirection::Receive => cob::rpdo(number, node),
            PdoDirection::Transmit => cob::tpdo(number, node),
        }
        .ok_or(PdoConfigError::BadNumber { number })?;
        let count = entries.len();
        if count == 0 || count > MAX_ENTRIES {
            return Err(PdoConfigError::BadCount { count });
        }
        let mut bits = 0u32;
        let mut stored = [0u32; MAX_ENTRIES];
        for (slot, &entry) in stored.iter_mut().zip(entries) {
            let (_, _, b) = decode_mapping_entry(entry);
            if b == 0 || b % 8 != 0 {
                return Err(PdoConfigError::BadEntry { entry });
            }
            bits += u32::from(b);
            *slot = entry;
        }
        if bits > 64 {
            return Err(PdoConfigError::TooLong { bits });
        }
        Ok(PdoConfig {
            direction,
            number,
            cob_id,
            transmission_type,
            entries: stored,
            // count <= 8 here.
            count: count as u8,
        })
    }

    /// The mapping entries.
    pub fn entries(&self) -> &[u32] {
        self.entries.get(..usize::from(self.count)).unwrap_or(&[])
    }

    /// The PDO's length, bytes.
    pub fn byte_len(&self) -> usize {
        self.entries()
            .iter()
            .map(|e| usize::from(decode_mapping_entry(*e).2 / 8))
            .sum()
    }

    /// The communication parameter's index: 0x1400 + n - 1 or 0x1800 + n - 1.
    pub fn communication_index(&self) -> u16 {
        let base = match self.direction {
            PdoDirection::Receive => 0x1400,
            PdoDirection::Transmit => 0x1800,
        };
        base + u16::from(self.number.saturating_sub(1))
    }

    /// The mapping parameter's index: 0x1600 + n - 1 or 0x1A00 + n - 1.
    pub fn mapping_index(&self) -> u16 {
        self.communication_index() + 0x200
    }

    /// The remap sequence of `docs/protocols/canopen.md` §2, in order: COB-ID with bit 31 (invalid),
    /// transmission type, mapping :00 = 0, the entries, :00 = n, COB-ID without bit 31.
    pub fn remap_writes(&self) -> Vec<SdoWrite> {
        let comm = self.communication_index();
        let map = self.mapping_index();
        let cob = u32::from(self.cob_id);
        let mut writes = vec![
            SdoWrite::u32(comm, 1, cob | COB_ID_INVALID),
            SdoWrite::u8(comm, 2, self.transmission_type),
            SdoWrite::u8(map, 0, 0),
        ];
        for (i, entry) in self.entries().iter().enumerate() {
            // i < 8.
            writes.push(SdoWrite::u32(map, i as u8 + 1, *entry));
        }
        writes.push(SdoWrite::u8(map, 0, self.count));
        writes.push(SdoWrite::u32(comm, 1, cob));
        writes
    }
}
