//! Why a packet cannot be decoded or encoded.

/// Why a packet cannot be decoded (`docs/protocols/ardrone.md` §3.2). Every variant carries the values that
/// explain it; offsets are from the start of the packet.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum NavdataError {
    /// Shorter than the 16-byte header.
    #[error("navdata packet of {len} bytes is shorter than its 16-byte header")]
    TooShort {
        /// Packet length, bytes.
        len: usize,
    },
    /// Longer than [`NAVDATA_MAX_SIZE`](super::NAVDATA_MAX_SIZE).
    #[error("navdata packet of {len} bytes is longer than the 4096 the drone sends")]
    TooLong {
        /// Packet length, bytes.
        len: usize,
    },
    /// The first word is neither [`NAVDATA_HEADER`](super::NAVDATA_HEADER) nor
    /// [`NAVDATA_HEADER_ALT`](super::NAVDATA_HEADER_ALT).
    #[error("navdata header is {found:#010x}, expected 0x55667788")]
    BadHeader {
        /// The word found.
        found: u32,
    },
    /// Fewer than 4 bytes remain where an option header should start.
    #[error("navdata option header at offset {offset} is cut off by the packet end at {len}")]
    OptionHeaderTruncated {
        /// Where the option would start.
        offset: usize,
        /// Packet length, bytes.
        len: usize,
    },
    /// An option's size is below its own 4-byte header (0 included: the SDK stops there).
    #[error("navdata option {tag} at offset {offset} has size {size}, below its 4-byte header")]
    OptionTooSmall {
        /// The option's tag.
        tag: u16,
        /// Its size field, bytes.
        size: u16,
        /// Its offset.
        offset: usize,
    },
    /// An option's size runs past the end of the packet.
    #[error(
        "navdata option {tag} at offset {offset} of size {size} runs past the packet end at {len}"
    )]
    OptionOverrun {
        /// The option's tag.
        tag: u16,
        /// Its size field, bytes.
        size: u16,
        /// Its offset.
        offset: usize,
        /// Packet length, bytes.
        len: usize,
    },
    /// The options end with the packet without a checksum option.
    #[error("navdata packet has no checksum option")]
    MissingChecksum,
    /// Bytes follow the checksum option (it is always last).
    #[error("navdata checksum option at offset {offset} is not the last, the packet ends at {len}")]
    ChecksumNotLast {
        /// The checksum option's offset.
        offset: usize,
        /// Packet length, bytes.
        len: usize,
    },
    /// The checksum in the packet is not the sum of the bytes before it.
    #[error("navdata checksum is {expected} in the packet, the bytes sum to {computed}")]
    BadChecksum {
        /// The value in the packet's checksum option.
        expected: u32,
        /// The wrapping sum of the bytes before the checksum option.
        computed: u32,
    },
    /// A known option is shorter than its layout (the checksum option included: 8 bytes).
    #[error("navdata option {tag} has size {size}, its layout needs {needed}")]
    OptionLayout {
        /// The option's tag.
        tag: u16,
        /// Its size field, bytes.
        size: u16,
        /// Bytes its layout needs, option header included.
        needed: u16,
    },
    /// A demo value the driver reads is not finite, or beyond what the drone can do
    /// (`docs/protocols/ardrone.md` §3.5, the bounds table): the packet is framed well but its
    /// content cannot be true.
    #[error("navdata demo `{field}` is {value} {unit}, outside physics (at most {limit} {unit})")]
    Implausible {
        /// The demo field (`altitude`, `vx` ...).
        field: &'static str,
        /// Its value as sent, in `unit`.
        value: f64,
        /// The largest magnitude accepted, in `unit`.
        limit: f64,
        /// The wire unit (`mm`, `mm/s`, `mdeg`).
        unit: &'static str,
    },
}

impl tandem_hal::Error for NavdataError {
    fn kind(&self) -> tandem_hal::ErrorKind {
        tandem_hal::ErrorKind::Protocol
    }
}

/// Why a [`Navdata`](super::Navdata) cannot be encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum NavdataEncodeError {
    /// The output buffer is too small for the packet.
    #[error("navdata packet needs {needed} bytes, the buffer has {available}")]
    BufferTooSmall {
        /// The packet's length, bytes.
        needed: usize,
        /// The buffer's length, bytes.
        available: usize,
    },
}

impl tandem_hal::Error for NavdataEncodeError {
    fn kind(&self) -> tandem_hal::ErrorKind {
        tandem_hal::ErrorKind::Rejected
    }
}
