//! PaVE video framing (TCP 5555): header decoding and frame reassembly (`docs/protocols/ardrone.md` §4).
//!
//! The drone streams H.264 wrapped in PaVE ("Parrot Video Encapsulation") frames: a
//! little-endian header of `header_size` bytes (64, or 68 on later firmware) followed by
//! `payload_size` bytes of H.264 (Annex B, start codes included). This module only frames; it
//! never decodes video.
//!
//! - [`PaveHeader`] decodes and encodes one header (pure, no allocation).
//! - [`PaveReader`] reassembles frames from a TCP byte stream delivered in arbitrary pieces,
//!   with one buffer allocated at construction.
//! - [`frames`] walks a whole capture in memory, without copying.
//!
//! Both readers resync on garbage by scanning for `"PaVE"` (a TCP stream can begin mid-frame,
//! `docs/protocols/ardrone.md` §4), so one bad header costs the bytes up to the next signature and never
//! the rest of the stream.

/// The signature that opens every header (section 4: LE u32 0x45566150).
pub const SIGNATURE: [u8; 4] = *b"PaVE";

/// The fixed part of a header, bytes (section 4's table; `header_size` may add more).
pub const MIN_HEADER_SIZE: usize = 64;

/// The largest `header_size` accepted, bytes. Firmware sends 64 or 68; anything past this is a
/// corrupt header (or a false signature inside a payload), and the readers resync.
pub const MAX_HEADER_SIZE: usize = 128;

/// The default largest payload the readers accept, bytes (1 MiB). The drone's 720p IDR frames
/// are well under 100 KiB; a bigger `payload_size` is a corrupt header.
pub const DEFAULT_MAX_PAYLOAD: usize = 1 << 20;

/// `control` bit 0: an advertisement frame, announcing a frame without carrying its data
/// (section 4).
pub const CONTROL_ADVERTISEMENT: u8 = 1 << 0;
/// `control` bit 1: the last frame of the stream (section 4).
pub const CONTROL_LAST_FRAME: u8 = 1 << 1;

/// The kind of picture a frame carries (section 4, header byte 30).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize)]
pub enum FrameType {
    /// 1: an IDR frame, SPS and PPS first, then an I slice: decoding can start here.
    Idr,
    /// 2: an I frame (not IDR).
    I,
    /// 3: a P frame.
    P,
    /// 4: the SPS/PPS headers alone.
    Headers,
    /// Any other value, as sent.
    Unknown(u8),
}

impl FrameType {
    /// The type of a header byte 30.
    pub const fn from_u8(value: u8) -> FrameType {
        match value {
            1 => FrameType::Idr,
            2 => FrameType::I,
            3 => FrameType::P,
            4 => FrameType::Headers,
            other => FrameType::Unknown(other),
        }
    }

    /// The header byte 30 of this type.
    pub const fn as_u8(self) -> u8 {
        match self {
            FrameType::Idr => 1,
            FrameType::I => 2,
            FrameType::P => 3,
            FrameType::Headers => 4,
            FrameType::Unknown(other) => other,
        }
    }
}

impl From<u8> for FrameType {
    fn from(value: u8) -> Self {
        FrameType::from_u8(value)
    }
}

/// One PaVE header, every field of `parrot_video_encapsulation_t` (section 4's table;
/// `video_encapsulation.h`). All integers are little-endian on the wire. The reserved bytes
/// (46..48, 52..64, and any past 64) are not kept.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct PaveHeader {
    /// Offset 4: the encapsulation version (2).
    pub version: u8,
    /// Offset 5: the codec (4 = MPEG4-AVC / H.264; 1 VLIB, 2 P264, 3 MPEG4 visual).
    pub video_codec: u8,
    /// Offset 6: header length including the fixed 64 bytes, bytes (64 or 68).
    pub header_size: u16,
    /// Offset 8: payload length after the header, bytes.
    pub payload_size: u32,
    /// Offset 12: width of the encoded picture, pixels (640).
    pub encoded_width: u16,
    /// Offset 14: height of the encoded picture, pixels (368: a multiple of 16).
    pub encoded_height: u16,
    /// Offset 16: width to display, pixels (640).
    pub display_width: u16,
    /// Offset 18: height to display, pixels (360).
    pub display_height: u16,
    /// Offset 20: the frame's number in the stream, counting up.
    pub frame_number: u32,
    /// Offset 24: the drone's timestamp of the frame, milliseconds (drone clock).
    pub timestamp_ms: u32,
    /// Offset 28: how many chunks the frame is split into (1).
    pub total_chunks: u8,
    /// Offset 29: this chunk's index, from 0.
    pub chunk_index: u8,
    /// Offset 30: the picture type.
    pub frame_type: FrameType,
    /// Offset 31: control bits, [`CONTROL_ADVERTISEMENT`] and [`CONTROL_LAST_FRAME`].
    pub control: u8,
    /// Offsets 32 (low word) and 36 (high word): the position of the payload in the whole
    /// stream, bytes.
    pub stream_byte_position: u64,
    /// Offset 40: the stream's id (changes when the drone restarts the encoder).
    pub stream_id: u16,
    /// Offset 42: how many slices the frame has (1).
    pub total_slices: u8,
    /// Offset 43: this slice's index, from 0.
    pub slice_index: u8,
    /// Offset 44: length of the first header in the payload (the H.264 SPS), bytes; 0 if none.
    pub header1_size: u8,
    /// Offset 45: length of the second header in the payload (the H.264 PPS), bytes; 0 if none.
    pub header2_size: u8,
    /// Offset 48: the size the frame was advertised with, bytes.
    pub advertised_size: u32,
}

/// Why a header cannot be decoded or encoded, or a stream cannot be framed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum PaveError {
    /// Fewer bytes than the fixed header (to decode), or than `header_size` (to encode).
    #[error("a PaVE header needs {needed} bytes, {got} are there")]
    Truncated {
        /// Bytes needed.
        needed: usize,
        /// Bytes there.
        got: usize,
    },
    /// The first four bytes are not `"PaVE"`.
    #[error("bad PaVE signature {found:02x?}")]
    BadSignature {
        /// The four bytes found.
        found: [u8; 4],
    },
    /// `header_size` is below [`MIN_HEADER_SIZE`] or above [`MAX_HEADER_SIZE`].
    #[error("PaVE header_size {header_size} is outside {MIN_HEADER_SIZE}..={MAX_HEADER_SIZE}")]
    BadHeaderSize {
        /// The size found, bytes.
        header_size: u16,
    },
    /// `payload_size` exceeds the reader's maximum; the reader skips this header and resyncs.
    #[error("PaVE payload_size {payload_size} exceeds the maximum of {max} bytes")]
    FrameTooLarge {
        /// The size found, bytes.
        payload_size: u32,
        /// The reader's maximum, bytes.
        max: usize,
    },
}

impl tandem_hal::Error for PaveError {
    fn kind(&self) -> tandem_hal::ErrorKind {
        match self {
            // Encoding into a short buffer is the caller's mistake, not the drone's.
            PaveError::Truncated { .. } => tandem_hal::ErrorKind::Rejected,
            _ => tandem_hal::ErrorKind::Protocol,
        }
    }
}

fn u8_at(bytes: &[u8; MIN_HEADER_SIZE], offset: usize) -> u8 {
    bytes.get(offset).copied().unwrap_or(0)
}

fn u16_at(bytes: &[u8; MIN_HEADER_SIZE], offset: usize) -> u16 {
    let mut word = [0; 2];
    if let Some(src) = bytes.get(offset..offset + 2) {
        word.copy_from_slice(src);
    }
    u16::from_le_bytes(word)
}

fn u32_at(bytes: &[u8; MIN_HEADER_SIZE], offset: usize) -> u32 {
    let mut word = [0; 4];
    if let Some(src) = bytes.get(offset..offset + 4) {
        word.copy_from_slice(src);
    }
    u32::from_le_bytes(word)
}

fn put(out: &mut [u8], offset: usize, value: &[u8]) {
    if let Some(dst) = out.get_mut(offset..offset + value.len()) {
        dst.copy_from_slice(value);
    }
}

fn header_size_ok(header_size: u16) -> bool {
    (MIN_HEADER_SIZE..=MAX_HEADER_SIZE).contains(&usize::from(header_size))
}

impl PaveHeader {
    /// Decode the header at the start of `bytes`, which needs at least [`MIN_HEADER_SIZE`]
    /// bytes (the bytes past 64 that `header_size` announces are not read). Checks the
    /// signature and that `header_size` is within [`MIN_HEADER_SIZE`]..=[`MAX_HEADER_SIZE`];
    /// every other field is taken as sent.
    pub fn decode(bytes: &[u8]) -> Result<PaveHeader, PaveError> {
        let fixed: &[u8; MIN_HEADER_SIZE] = bytes.first_chunk().ok_or(PaveError::Truncated {
            needed: MIN_HEADER_SIZE,
            got: bytes.len(),
        })?;
        let signature = [
            u8_at(fixed, 0),
            u8_at(fixed, 1),
            u8_at(fixed, 2),
            u8_at(fixed, 3),
        ];
        if signature != SIGNATURE {
            return Err(PaveError::BadSignature { found: signature });
        }
        let header_size = u16_at(fixed, 6);
        if !header_size_ok(header_size) {
            return Err(PaveError::BadHeaderSize { header_size });
        }
        Ok(PaveHeader {
            version: u8_at(fixed, 4),
            video_codec: u8_at(fixed, 5),
            header_size,
            payload_size: u32_at(fixed, 8),
            encoded_width: u16_at(fixed, 12),
            encoded_height: u16_at(fixed, 14),
            display_width: u16_at(fixed, 16),
            display_height: u16_at(fixed, 18),
            frame_number: u32_at(fixed, 20),
            timestamp_ms: u32_at(fixed, 24),
            total_chunks: u8_at(fixed, 28),
            chunk_index: u8_at(fixed, 29),
            frame_type: FrameType::from_u8(u8_at(fixed, 30)),
            control: u8_at(fixed, 31),
            stream_byte_position: u64::from(u32_at(fixed, 32))
                | (u64::from(u32_at(fixed, 36)) << 32),
            stream_id: u16_at(fixed, 40),
            total_slices: u8_at(fixed, 42),
            slice_index: u8_at(fixed, 43),
            header1_size: u8_at(fixed, 44),
            header2_size: u8_at(fixed, 45),
            advertised_size: u32_at(fixed, 48),
        })
    }

    /// Encode the header into the start of `out`: `header_size` bytes, the reserved ones and
    /// those past 64 zero. Returns `header_size`. Fails if `header_size` is out of range or
    /// `out` is shorter than it; `out` is then untouched.
    pub fn encode(&self, out: &mut [u8]) -> Result<usize, PaveError> {
        if !header_size_ok(self.header_size) {
            return Err(PaveError::BadHeaderSize {
                header_size: self.header_size,
            });
        }
        let len = usize::from(self.header_size);
        let got = out.len();
        let out = out
            .get_mut(..len)
            .ok_or(PaveError::Truncated { needed: len, got })?;
        out.fill(0);
        put(out, 0, &SIGNATURE);
        put(out, 4, &[self.version, self.video_codec]);
        put(out, 6, &self.header_size.to_le_bytes());
        put(out, 8, &self.payload_size.to_le_bytes());
        put(out, 12, &self.encoded_width.to_le_bytes());
        put(out, 14, &self.encoded_height.to_le_bytes());
        put(out, 16, &self.display_width.to_le_bytes());
        put(out, 18, &self.display_height.to_le_bytes());
        put(out, 20, &self.frame_number.to_le_bytes());
        put(out, 24, &self.timestamp_ms.to_le_bytes());
        put(
            out,
            28,
            &[
                self.total_chunks,
                self.chunk_index,
                self.frame_type.as_u8(),
                self.control,
            ],
        );
        put(out, 32, &self.stream_byte_position.to_le_bytes());
        put(out, 40, &self.stream_id.to_le_bytes());
        put(
            out,
            42,
            &[
                self.total_slices,
                self.slice_index,
                self.header1_size,
                self.header2_size,
            ],
        );
        put(out, 48, &self.advertised_size.to_le_bytes());
        Ok(len)
    }

    /// `control` bit 0: an advertisement, announcing a frame without its data.
    pub const fn is_advertisement(&self) -> bool {
        self.control & CONTROL_ADVERTISEMENT != 0
    }

    /// `control` bit 1: the last frame of the stream.
    pub const fn is_last_frame(&self) -> bool {
        self.control & CONTROL_LAST_FRAME != 0
    }

    /// Header plus payload, bytes: the frame's length on the wire.
    pub const fn frame_len(&self) -> usize {
        self.header_size as usize + self.payload_size as usize
    }
}

/// One reassembled frame: its header and its H.264 payload (Annex B, exactly `payload_size`
/// bytes), borrowed from the reader's buffer or the capture.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Frame<'a> {
    /// The header.
    pub header: PaveHeader,
    /// The payload, `header.payload_size` bytes.
    pub payload: &'a [u8],
}

/// What the bytes at the front of a stream hold: the single framing rule both readers share.
enum Step {
    /// `skip` bytes of garbage, then a whole frame of `len` bytes.
    Frame {
        skip: usize,
        header: PaveHeader,
        len: usize,
    },
    /// `skip` bytes of garbage, then a signature whose header is bad: skip it too (one byte)
    /// and scan again.
    Bad { skip: usize, error: PaveError },
    /// `skip` bytes of garbage, then the start of a frame (or of a signature) still incomplete.
    Pending { skip: usize },
}

fn step(bytes: &[u8], max_payload: usize) -> Step {
    // A byte is judged only once the four bytes from it are there, so a signature split
    // across two pushes is still found (and a tail under four bytes stays pending).
    let Some(skip) = bytes.windows(SIGNATURE.len()).position(|w| w == SIGNATURE) else {
        return Step::Pending {
            skip: bytes.len().saturating_sub(SIGNATURE.len() - 1),
        };
    };
    let at = bytes.get(skip..).unwrap_or(&[]);
    if at.len() < MIN_HEADER_SIZE {
        return Step::Pending { skip };
    }
    let header = match PaveHeader::decode(at) {
        Ok(header) => header,
        Err(error) => return Step::Bad { skip, error },
    };
    if header.payload_size as usize > max_payload {
        return Step::Bad {
            skip,
            error: PaveError::FrameTooLarge {
                payload_size: header.payload_size,
                max: max_payload,
            },
        };
    }
    let len = header.frame_len();
    if at.len() < len {
        return Step::Pending { skip };
    }
    Step::Frame { skip, header, len }
}

/// Reassembles PaVE frames from a TCP byte stream delivered in pieces of any size (section 4).
///
/// Push what the socket gave with [`PaveReader::push`], then take frames with
/// [`PaveReader::next_frame`] until it returns `None`. The buffer is allocated once, at
/// construction: `2 * (MAX_HEADER_SIZE + max_payload)` bytes, so that once `next_frame` has
/// returned `None` a push of up to `MAX_HEADER_SIZE + max_payload` bytes is always taken
/// whole. Garbage (a stream starting mid-frame, a corrupt header) is skipped up to the next
/// `"PaVE"`; every byte pushed ends up in exactly one of: a frame, [`PaveReader::skipped_bytes`],
/// or [`PaveReader::pending_bytes`].
#[derive(Clone)]
pub struct PaveReader {
    buf: Box<[u8]>,
    start: usize,
    end: usize,
    max_payload: usize,
    skipped: u64,
    errors: u64,
}

impl core::fmt::Debug for PaveReader {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("PaveReader")
            .field("pending", &self.pending_bytes())
            .field("capacity", &self.buf.len())
            .field("max_payload", &self.max_payload)
            .field("skipped", &self.skipped)
            .field("errors", &self.errors)
            .finish()
    }
}

impl Default for PaveReader {
    fn default() -> Self {
        Self::new()
    }
}

impl PaveReader {
    /// A reader accepting payloads up to [`DEFAULT_MAX_PAYLOAD`] bytes.
    pub fn new() -> Self {
        Self::with_max_payload(DEFAULT_MAX_PAYLOAD)
    }

    /// A reader accepting payloads up to `max_payload` bytes; a header announcing more is a
    /// [`PaveError::FrameTooLarge`] and is skipped. Allocates the whole buffer now.
    pub fn with_max_payload(max_payload: usize) -> Self {
        let frame_max = MAX_HEADER_SIZE.saturating_add(max_payload);
        PaveReader {
            buf: vec![0; frame_max.saturating_mul(2)].into_boxed_slice(),
            start: 0,
            end: 0,
            max_payload,
            skipped: 0,
            errors: 0,
        }
    }

    /// The largest payload accepted, bytes.
    pub fn max_payload(&self) -> usize {
        self.max_payload
    }

    /// Append stream bytes; returns how many were taken, all of them unless the buffer is
    /// full. The rest must be pushed again after taking frames with
    /// [`PaveReader::next_frame`] (see the type's doc for when a push is always taken whole).
    #[must_use = "bytes beyond the buffer's room are not taken"]
    pub fn push(&mut self, bytes: &[u8]) -> usize {
        if self.buf.len() - self.end < bytes.len() && self.start > 0 {
            // Move the pending bytes to the front: at most one partial frame, once per push.
            self.buf.copy_within(self.start..self.end, 0);
            self.end -= self.start;
            self.start = 0;
        }
        let room = self.buf.len() - self.end;
        let taken = bytes.len().min(room);
        if let (Some(dst), Some(src)) = (
            self.buf.get_mut(self.end..self.end + taken),
            bytes.get(..taken),
        ) {
            dst.copy_from_slice(src);
            self.end += taken;
        }
        taken
    }

    /// The next whole frame, a bad header (counted in [`PaveReader::errors`], skipped; call
    /// again), or `None` until more bytes are pushed.
    pub fn next_frame(&mut self) -> Option<Result<Frame<'_>, PaveError>> {
        let pending = self.buf.get(self.start..self.end).unwrap_or(&[]);
        match step(pending, self.max_payload) {
            Step::Pending { skip } => {
                self.skip(skip);
                if self.start == self.end {
                    // Nothing pending: start over at the front, so pushes never move bytes.
                    self.start = 0;
                    self.end = 0;
                }
                None
            }
            Step::Bad { skip, error } => {
                self.skip(skip + 1);
                self.errors += 1;
                Some(Err(error))
            }
            Step::Frame { skip, header, len } => {
                self.skip(skip);
                let at = self.start + usize::from(header.header_size);
                self.start += len;
                let payload = self.buf.get(at..self.start).unwrap_or(&[]);
                Some(Ok(Frame { header, payload }))
            }
        }
    }

    fn skip(&mut self, n: usize) {
        self.start += n;
        self.skipped += n as u64;
    }

    /// Bytes skipped so far while looking for a signature (garbage, the tail of a frame the
    /// stream started in, and the first byte of each bad header).
    pub fn skipped_bytes(&self) -> u64 {
        self.skipped
    }

    /// Bad headers met so far (each also returned once as an `Err`).
    pub fn errors(&self) -> u64 {
        self.errors
    }

    /// Bytes pushed and not yet framed or skipped: a partial frame waiting for the rest.
    pub fn pending_bytes(&self) -> usize {
        self.end - self.start
    }

    /// Drop the pending bytes and the counters, keeping the buffer (for a new connection).
    pub fn reset(&mut self) {
        self.start = 0;
        self.end = 0;
        self.skipped = 0;
        self.errors = 0;
    }
}

/// The frames of a whole capture held in memory (a file), without copying; the same framing
/// and resync as [`PaveReader`], with payloads up to [`DEFAULT_MAX_PAYLOAD`].
pub fn frames(bytes: &[u8]) -> Frames<'_> {
    Frames::with_max_payload(bytes, DEFAULT_MAX_PAYLOAD)
}

/// The iterator of [`frames`]: each frame, or a bad header (skipped; iteration goes on). It
/// ends when no whole frame is left; [`Frames::remainder`] is then the partial tail.
#[derive(Clone, Debug)]
pub struct Frames<'a> {
    rest: &'a [u8],
    max_payload: usize,
    skipped: u64,
    errors: u64,
}

impl<'a> Frames<'a> {
    /// The frames of `bytes`, accepting payloads up to `max_payload` bytes.
    pub fn with_max_payload(bytes: &'a [u8], max_payload: usize) -> Self {
        Frames {
            rest: bytes,
            max_payload,
            skipped: 0,
            errors: 0,
        }
    }

    /// Bytes skipped so far while looking for a signature.
    pub fn skipped_bytes(&self) -> u64 {
        self.skipped
    }

    /// Bad headers met so far.
    pub fn errors(&self) -> u64 {
        self.errors
    }

    /// The bytes not yet framed or skipped; after the last frame, the partial tail.
    pub fn remainder(&self) -> &'a [u8] {
        self.rest
    }

    fn skip(&mut self, n: usize) {
        self.rest = self.rest.get(n..).unwrap_or(&[]);
        self.skipped += n as u64;
    }
}

impl<'a> Iterator for Frames<'a> {
    type Item = Result<Frame<'a>, PaveError>;

    fn next(&mut self) -> Option<Self::Item> {
        match step(self.rest, self.max_payload) {
            Step::Pending { skip } => {
                self.skip(skip);
                None
            }
            Step::Bad { skip, error } => {
                self.skip(skip + 1);
                self.errors += 1;
                Some(Err(error))
            }
            Step::Frame { skip, header, len } => {
                self.skip(skip);
                let (frame, rest) = self.rest.split_at_checked(len)?;
                self.rest = rest;
                let payload = frame.get(usize::from(header.header_size)..).unwrap_or(&[]);
                Some(Ok(Frame { header, payload }))
            }
        }
    }
}
