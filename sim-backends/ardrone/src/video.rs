//! What the video port streams (`docs/protocols/ardrone.md` §4): a PaVE capture replayed in a loop, or
//! synthetic frames. The H.264 payload is never decoded.

use std::path::{Path, PathBuf};

use tandem_ardrone::pave::{self, FrameType, PaveHeader};

use super::EmulatorError;

/// Frames per second of the stream (the drone's default `video:codec_fps`).
pub(crate) const FPS: u32 = 30;

/// An IDR frame every this many synthetic frames (one per second at 30 fps).
const IDR_INTERVAL: u32 = 30;

/// A PaVE header of 64 bytes (`docs/protocols/ardrone.md` §4: 64 or 68).
const HEADER_SIZE: u16 = 64;

/// Annex B of a dummy SPS (header1), PPS (header2), IDR slice and P slice: start codes and NAL
/// types a parser can recognise; the picture itself is not decodable.
const SPS: &[u8] = &[
    0, 0, 0, 1, 0x67, 0x42, 0x80, 0x1E, 0xDA, 0x02, 0x80, 0xBF, 0xE5,
];
const PPS: &[u8] = &[0, 0, 0, 1, 0x68, 0xCE, 0x3C, 0x80];
const IDR_SLICE: &[u8] = &[0, 0, 0, 1, 0x65, 0x88, 0x84, 0x00, 0x33, 0xFF, 0xA0, 0x00];
const P_SLICE: &[u8] = &[0, 0, 0, 1, 0x41, 0x9A, 0x02, 0x04, 0x5C, 0x00];

/// The source of frames.
#[derive(Debug)]
pub(crate) enum Video {
    /// Frames made up on the fly.
    Synthetic {
        /// The next frame's number.
        frame_number: u32,
        /// Payload bytes streamed so far (the header's stream byte position).
        stream_position: u64,
        /// The frame being built (reused: no allocation after the first).
        frame: Vec<u8>,
    },
    /// A capture: its bytes and the `(offset, length)` of each whole frame in them.
    Capture {
        bytes: Vec<u8>,
        frames: Vec<(usize, usize)>,
        next: usize,
    },
}

impl Video {
    /// Synthetic frames when `path` is `None`, else the capture at `path` (read whole, framed
    /// once; bad headers and a partial tail are skipped).
    ///
    /// # Errors
    /// [`EmulatorError::VideoRead`] when the file cannot be read, [`EmulatorError::VideoEmpty`]
    /// when it holds no whole PaVE frame.
    pub(crate) fn open(path: Option<&Path>) -> Result<Self, EmulatorError> {
        let Some(path) = path else {
            return Ok(Video::Synthetic {
                frame_number: 0,
                stream_position: 0,
                frame: Vec::with_capacity(
                    usize::from(HEADER_SIZE) + SPS.len() + PPS.len() + IDR_SLICE.len(),
                ),
            });
        };
        let bytes = std::fs::read(path).map_err(|source| EmulatorError::VideoRead {
            path: PathBuf::from(path),
            source,
        })?;
        let mut frames = Vec::new();
        let mut walk = pave::frames(&bytes);
        while let Some(item) = walk.next() {
            if let Ok(frame) = item {
                // The frame ends where the rest of the capture begins.
                let end = bytes.len() - walk.remainder().len();
                let len = frame.header.frame_len();
                frames.push((end.saturating_sub(len), len));
            }
        }
        if frames.is_empty() {
            return Err(EmulatorError::VideoEmpty {
                path: PathBuf::from(path),
            });
        }
        Ok(Video::Capture {
            bytes,
            frames,
            next: 0,
        })
    }

    /// The next frame, header and payload; `timestamp_ms` stamps synthetic frames (a capture
    /// keeps its own headers).
    pub(crate) fn next_frame(&mut self, timestamp_ms: u32) -> &[u8] {
        match self {
            Video::Synthetic {
                frame_number,
                stream_position,
                frame,
            } => {
                let number = *frame_number;
                *frame_number = frame_number.wrapping_add(1);
                let idr = number % IDR_INTERVAL == 0;
                let payload_size = if idr {
                    SPS.len() + PPS.len() + IDR_SLICE.len()
                } else {
                    P_SLICE.len()
                };
                let header = PaveHeader {
                    version: 2,
                    video_codec: 4,
                    header_size: HEADER_SIZE,
                    payload_size: payload_size as u32,
                    encoded_width: 640,
                    encoded_height: 368,
                    display_width: 640,
                    display_height: 360,
                    frame_number: number,
                    timestamp_ms,
                    total_chunks: 1,
                    chunk_index: 0,
                    frame_type: if idr { FrameType::Idr } else { FrameType::P },
                    control: 0,
                    stream_byte_position: *stream_position,
                    stream_id: 1,
                    total_slices: 1,
                    slice_index: 0,
                    header1_size: if idr { SPS.len() as u8 } else { 0 },
                    header2_size: if idr { PPS.len() as u8 } else { 0 },
                    advertised_size: payload_size as u32,
                };
                *stream_position += payload_size as u64;
                frame.clear();
                frame.resize(usize::from(HEADER_SIZE), 0);
                // The header is well-formed and the buffer exactly its size: this cannot fail.
                if header.encode(frame).is_err() {
                    frame.clear();
                    return frame;
                }
                if idr {
                    frame.extend_from_slice(SPS);
                    frame.extend_from_slice(PPS);
                    frame.extend_from_slice(IDR_SLICE);
                } else {
                    frame.extend_from_slice(P_SLICE);
                }
                frame
            }
            Video::Capture {
                bytes,
                frames,
                next,
            } => {
                let (start, len) = frames.get(*next).copied().unwrap_or((0, 0));
                *next = (*next + 1) % frames.len().max(1);
                bytes.get(start..start + len).unwrap_or(&[])
            }
        }
    }

    /// Skips a frame nobody watches (the stream runs on while no client is connected).
    pub(crate) fn skip_frame(&mut self) {
        match self {
            Video::Synthetic { frame_number, .. } => *frame_number = frame_number.wrapping_add(1),
            Video::Capture { frames, next, .. } => *next = (*next + 1) % frames.len().max(1),
        }
    }
}
