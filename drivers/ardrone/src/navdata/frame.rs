//! The packet framing: header constants, the checksum and the walk over the raw options.

use super::{DroneStateFlags, NavdataError};

/// The navdata magic, first `u32` of every packet (`docs/protocols/ardrone.md` §3.2).
/// [`decode`](super::decode) also accepts [`NAVDATA_HEADER_ALT`]; [`encode`](super::encode) always
/// writes this one.
pub const NAVDATA_HEADER: u32 = 0x5566_7788;
/// The other magic node-ar-drone accepts (`docs/protocols/ardrone.md` §3.2).
pub const NAVDATA_HEADER_ALT: u32 = 0x5566_7789;
/// Largest navdata packet, bytes (SDK `NAVDATA_MAX_SIZE`, `docs/protocols/ardrone.md` §3.2).
pub const NAVDATA_MAX_SIZE: usize = 4096;
/// Tag of the checksum option, always the last option (`docs/protocols/ardrone.md` §3.2).
pub const CHECKSUM_TAG: u16 = 0xFFFF;
/// Bytes of the packet header: magic, state, sequence, vision flag (`docs/protocols/ardrone.md` §3.2).
pub const HEADER_LEN: usize = 16;
/// Bytes of the checksum option, its 4-byte option header included (`docs/protocols/ardrone.md` §3.2).
pub const CHECKSUM_LEN: usize = 8;
/// Bytes of every option header: `u16 tag, u16 size` (`docs/protocols/ardrone.md` §3.2).
pub const OPTION_HEADER_LEN: usize = 4;

/// The wrapping `u32` sum of `bytes` (`docs/protocols/ardrone.md` §3.2, `ardrone_navdata_compute_cks`); a packet's
/// checksum is that of its bytes before the checksum option.
pub fn checksum(bytes: &[u8]) -> u32 {
    // Sum in u64 chunks of u8 (no overflow for any chunk below 2^56 bytes), then wrap: the
    // wrapping u32 sum is the low 32 bits of the exact sum.
    let sum: u64 = bytes.iter().map(|&b| u64::from(b)).sum();
    sum as u32
}

/// One option of a packet, as [`options`] yields it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RawOption<'a> {
    /// The option's tag (see [`tag`](super::tag)).
    pub tag: u16,
    /// Its offset from the start of the packet, bytes.
    pub offset: usize,
    /// Its bytes, the 4-byte option header included (so `bytes.len()` is its size field).
    pub bytes: &'a [u8],
}

impl<'a> RawOption<'a> {
    /// The size field: option header included, bytes.
    pub fn size(&self) -> usize {
        self.bytes.len()
    }

    /// The bytes after the 4-byte option header.
    pub fn data(&self) -> &'a [u8] {
        self.bytes.get(OPTION_HEADER_LEN..).unwrap_or(&[])
    }
}

/// The options of a verified packet, in packet order, the checksum option excluded; from
/// [`options`].
#[derive(Clone, Debug)]
pub struct Options<'a> {
    packet: &'a [u8],
    /// Offset of the next option.
    pos: usize,
    /// Offset of the checksum option.
    end: usize,
    checksum: u32,
}

impl<'a> Options<'a> {
    /// The packet's state bits.
    pub fn state(&self) -> DroneStateFlags {
        DroneStateFlags(read_u32(self.packet, 4))
    }

    /// The packet's sequence number.
    pub fn sequence(&self) -> u32 {
        read_u32(self.packet, 8)
    }

    /// The packet's vision flag word.
    pub fn vision_flag(&self) -> u32 {
        read_u32(self.packet, 12)
    }

    /// The packet's (verified) checksum.
    pub fn checksum(&self) -> u32 {
        self.checksum
    }

    /// Offset of the checksum option: the length summed by the checksum.
    pub fn checksum_offset(&self) -> usize {
        self.end
    }
}

impl<'a> Iterator for Options<'a> {
    type Item = RawOption<'a>;

    fn next(&mut self) -> Option<RawOption<'a>> {
        if self.pos >= self.end {
            return None;
        }
        // The framing was verified by `options`: every header below `end` is whole and its size
        // in range. Stop quietly should that ever not hold.
        let offset = self.pos;
        let tag = u16::from_le_bytes(*self.packet.get(offset..)?.first_chunk::<2>()?);
        let size = u16::from_le_bytes(*self.packet.get(offset + 2..)?.first_chunk::<2>()?);
        let bytes = self.packet.get(offset..offset + usize::from(size))?;
        self.pos = offset + usize::from(size);
        Some(RawOption { tag, offset, bytes })
    }
}

fn read_u32(bytes: &[u8], offset: usize) -> u32 {
    bytes
        .get(offset..)
        .and_then(<[u8]>::first_chunk::<4>)
        .map_or(0, |b| u32::from_le_bytes(*b))
}

/// Verifies a packet's framing (`docs/protocols/ardrone.md` §3.2: length, header, option sizes, the checksum
/// option last) and its checksum, and returns its options but the checksum, for tools that list
/// tags. [`decode`](super::decode) uses it.
pub fn options(packet: &[u8]) -> Result<Options<'_>, NavdataError> {
    let len = packet.len();
    if len > NAVDATA_MAX_SIZE {
        return Err(NavdataError::TooLong { len });
    }
    let Some(magic) = packet.first_chunk::<4>() else {
        return Err(NavdataError::TooShort { len });
    };
    if len < HEADER_LEN {
        return Err(NavdataError::TooShort { len });
    }
    let found = u32::from_le_bytes(*magic);
    if found != NAVDATA_HEADER && found != NAVDATA_HEADER_ALT {
        return Err(NavdataError::BadHeader { found });
    }
    let mut offset = HEADER_LEN;
    loop {
        if offset == len {
            return Err(NavdataError::MissingChecksum);
        }
        let Some(header) = packet
            .get(offset..)
            .and_then(<[u8]>::first_chunk::<OPTION_HEADER_LEN>)
        else {
            return Err(NavdataError::OptionHeaderTruncated { offset, len });
        };
        let [t0, t1, s0, s1] = *header;
        let tag = u16::from_le_bytes([t0, t1]);
        let size = u16::from_le_bytes([s0, s1]);
        if usize::from(size) < OPTION_HEADER_LEN {
            return Err(NavdataError::OptionTooSmall { tag, size, offset });
        }
        let next = offset + usize::from(size);
        if next > len {
            return Err(NavdataError::OptionOverrun {
                tag,
                size,
                offset,
                len,
            });
        }
        if tag == CHECKSUM_TAG {
            if usize::from(size) != CHECKSUM_LEN {
                return Err(NavdataError::OptionLayout {
                    tag,
                    size,
                    needed: CHECKSUM_LEN as u16,
                });
            }
            if next != len {
                return Err(NavdataError::ChecksumNotLast { offset, len });
            }
            let expected = read_u32(packet, offset + OPTION_HEADER_LEN);
            let computed = packet.get(..offset).map_or(0, checksum);
            if expected != computed {
                return Err(NavdataError::BadChecksum { expected, computed });
            }
            return Ok(Options {
                packet,
                pos: HEADER_LEN,
                end: offset,
                checksum: expected,
            });
        }
        offset = next;
    }
}
