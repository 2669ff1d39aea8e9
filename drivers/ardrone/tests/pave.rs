//! PaVE framing against the peers' captures and the values their tests assert (`docs/protocols/ardrone.md` §4 and §5.2), resync on garbage, chunked delivery, and hostile input.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use proptest::prelude::*;
use tandem_ardrone::pave::{
    CONTROL_ADVERTISEMENT, CONTROL_LAST_FRAME, DEFAULT_MAX_PAYLOAD, FrameType, MAX_HEADER_SIZE,
    MIN_HEADER_SIZE, PaveError, PaveHeader, PaveReader, SIGNATURE, frames,
};
use tandem_hal::{Error as _, ErrorKind};

macro_rules! fixture {
    ($name:literal) => {
        concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/", $name)
    };
}

const PAVE_64: &str = fixture!("node-ar-drone_pave.bin");
const PAVE_68: &str = fixture!("node-ar-drone_pave-68.bin");
const PYTHON: &str = fixture!("python-ardrone_ardrone2_video_example.capture");

fn read(path: &str) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// Frames as owned (header, payload) pairs, for comparing.
type Owned = Vec<(PaveHeader, Vec<u8>)>;

/// Every frame of a whole capture, as (header, payload), asserting no error.
fn all(bytes: &[u8]) -> Owned {
    frames(bytes)
        .map(|f| {
            let f = f.unwrap();
            (f.header, f.payload.to_vec())
        })
        .collect()
}

/// Push `bytes` in pieces of the given sizes (cycled), draining frames after each push.
/// Returns the frames, the errors, and the reader.
fn chunked(
    bytes: &[u8],
    sizes: &[usize],
    max_payload: usize,
) -> (Owned, Vec<PaveError>, PaveReader) {
    let mut reader = PaveReader::with_max_payload(max_payload);
    let mut out = Vec::new();
    let mut errors = Vec::new();
    let mut rest = bytes;
    let mut sizes = sizes.iter().copied().cycle();
    while !rest.is_empty() {
        let n = sizes.next().unwrap_or(rest.len()).clamp(1, rest.len());
        let mut piece = &rest[..n];
        rest = &rest[n..];
        loop {
            let taken = reader.push(piece);
            piece = &piece[taken..];
            while let Some(f) = reader.next_frame() {
                match f {
                    Ok(f) => out.push((f.header, f.payload.to_vec())),
                    Err(e) => errors.push(e),
                }
            }
            if piece.is_empty() {
                break;
            }
            assert!(taken > 0, "a drained reader must take bytes");
        }
    }
    (out, errors, reader)
}

fn count(frames: &[(PaveHeader, Vec<u8>)], t: FrameType) -> usize {
    frames.iter().filter(|(h, _)| h.frame_type == t).count()
}

fn assert_increasing(frames: &[(PaveHeader, Vec<u8>)]) {
    for pair in frames.windows(2) {
        assert!(
            pair[1].0.frame_number > pair[0].0.frame_number,
            "{} then {}",
            pair[0].0.frame_number,
            pair[1].0.frame_number
        );
    }
}

/// IDR payloads hold the SPS, the PPS and the IDR slice, at the offsets header1/2_size give;
/// P payloads open with a non-IDR slice (H.264 Annex B start codes, NAL types 7, 8, 5 and 1).
fn assert_h264_layout(frames: &[(PaveHeader, Vec<u8>)]) {
    for (h, payload) in frames {
        assert_eq!(payload.len(), h.payload_size as usize);
        match h.frame_type {
            FrameType::Idr => {
                let (sps, pps) = (usize::from(h.header1_size), usize::from(h.header2_size));
                assert_eq!((sps, pps), (14, 10));
                assert_eq!(payload[..5], [0, 0, 0, 1, 0x67], "SPS");
                assert_eq!(payload[sps..sps + 5], [0, 0, 0, 1, 0x68], "PPS");
                assert_eq!(payload[sps + pps..sps + pps + 5], [0, 0, 0, 1, 0x65], "IDR");
            }
            FrameType::P => {
                assert_eq!((h.header1_size, h.header2_size), (0, 0));
                assert_eq!(payload[..4], [0, 0, 0, 1]);
                assert_eq!(payload[4] & 0x1f, 1, "non-IDR slice");
            }
            other => panic!("unexpected {other:?}"),
        }
    }
}

#[test]
fn node_capture_has_20_frames_and_the_first_is_as_node_asserts() {
    let bytes = read(PAVE_64);
    assert_eq!(bytes.len(), 102747);
    let frames = all(&bytes);
    assert_eq!(frames.len(), 20);
    assert_eq!(count(&frames, FrameType::P), 18);
    assert_eq!(count(&frames, FrameType::Idr), 2);
    assert_eq!(
        frames[0].0,
        PaveHeader {
            version: 2,
            video_codec: 4,
            header_size: 64,
            payload_size: 2632,
            encoded_width: 640,
            encoded_height: 368,
            display_width: 640,
            display_height: 360,
            frame_number: 17368,
            timestamp_ms: 1792570814,
            total_chunks: 1,
            chunk_index: 0,
            frame_type: FrameType::P,
            control: 0,
            stream_byte_position: 72366960,
            stream_id: 5,
            total_slices: 1,
            slice_index: 0,
            header1_size: 0,
            header2_size: 0,
            advertised_size: 2632,
        }
    );
    assert!(frames.iter().all(|(h, _)| h.header_size == 64));
    assert_increasing(&frames);
    assert_h264_layout(&frames);
}

#[test]
fn node_68_capture_has_5_frames_and_the_first_is_as_node_asserts() {
    let bytes = read(PAVE_68);
    assert_eq!(bytes.len(), 24971);
    let frames = all(&bytes);
    assert_eq!(frames.len(), 5);
    let first = frames[0].0;
    assert_eq!(first.header_size, 68);
    assert_eq!(first.payload_size, 10180);
    assert_eq!(first.frame_number, 245401);
    assert_eq!(first.timestamp_ms, 8015353);
    assert_eq!(first.frame_type, FrameType::Idr);
    assert_eq!(first.stream_byte_position, 1009151980);
    assert_eq!(first.stream_id, 1);
    assert_eq!((first.header1_size, first.header2_size), (14, 10));
    assert_eq!(first.advertised_size, 10180);
    // The four bytes past 64 are not payload: the payload opens with the SPS start code.
    assert_eq!(frames[0].1[..5], [0, 0, 0, 1, 0x67]);
    assert!(frames.iter().all(|(h, _)| h.header_size == 68));
    assert_increasing(&frames);
    assert_h264_layout(&frames);
}

#[test]
fn python_capture_has_56_frames_and_a_pending_trailing_byte() {
    let bytes = read(PYTHON);
    assert_eq!(bytes.len(), 234860);
    let mut it = frames(&bytes);
    let frames: Vec<_> = it
        .by_ref()
        .map(|f| {
            let f = f.unwrap();
            (f.header, f.payload.to_vec())
        })
        .collect();
    assert_eq!(frames.len(), 56);
    assert!(frames.iter().all(|(h, _)| h.header_size == 68));
    assert_eq!(count(&frames, FrameType::Idr), 4);
    assert_eq!(count(&frames, FrameType::P), 52);
    let first_idr = frames
        .iter()
        .find(|(h, _)| h.frame_type == FrameType::Idr)
        .unwrap()
        .0;
    assert_eq!(first_idr.payload_size, 10253);
    assert_eq!(first_idr.frame_number, 190195);
    assert_eq!(first_idr.timestamp_ms, 6215152);
    assert_increasing(&frames);
    assert_h264_layout(&frames);
    // The partial tail is pending, neither skipped nor an error.
    assert_eq!(it.remainder().len(), 1);
    assert_eq!((it.skipped_bytes(), it.errors()), (0, 0));

    let (chunked, errors, reader) = chunked(&bytes, &[4096], DEFAULT_MAX_PAYLOAD);
    assert_eq!(chunked, frames);
    assert!(errors.is_empty());
    assert_eq!(reader.pending_bytes(), 1);
    assert_eq!((reader.skipped_bytes(), reader.errors()), (0, 0));
}

#[test]
fn the_reader_and_the_whole_file_iterator_agree_on_every_fixture() {
    for path in [PAVE_64, PAVE_68, PYTHON] {
        let bytes = read(path);
        let (frames, errors, _) = chunked(&bytes, &[bytes.len()], DEFAULT_MAX_PAYLOAD);
        assert!(errors.is_empty(), "{path}");
        assert_eq!(frames, all(&bytes), "{path}");
    }
}

#[test]
fn a_bad_signature_is_an_error() {
    let mut bytes = read(PAVE_68)[..68].to_vec();
    assert!(PaveHeader::decode(&bytes).is_ok());
    bytes[0] = b'X';
    let err = PaveHeader::decode(&bytes).unwrap_err();
    assert_eq!(err, PaveError::BadSignature { found: *b"XaVE" });
    assert_eq!(err.kind(), ErrorKind::Protocol);
    assert_eq!(err.to_string(), "bad PaVE signature [58, 61, 56, 45]");
    // A 68-byte block of anything else, too.
    assert!(matches!(
        PaveHeader::decode(&[0x55; 68]),
        Err(PaveError::BadSignature { .. })
    ));
}

#[test]
fn a_short_header_or_an_absurd_header_size_is_an_error() {
    let bytes = read(PAVE_64);
    assert_eq!(
        PaveHeader::decode(&bytes[..63]),
        Err(PaveError::Truncated {
            needed: 64,
            got: 63
        })
    );
    assert!(PaveHeader::decode(&bytes[..64]).is_ok());
    for size in [0_u16, 63, 129, 0xffff] {
        let mut header = bytes[..64].to_vec();
        header[6..8].copy_from_slice(&size.to_le_bytes());
        assert_eq!(
            PaveHeader::decode(&header),
            Err(PaveError::BadHeaderSize { header_size: size })
        );
    }
}

#[test]
fn a_64_byte_header_encodes_back_to_its_bytes() {
    // The 64-byte firmware leaves every reserved byte zero, so encode reproduces it exactly.
    let bytes = read(PAVE_64);
    for f in frames(&bytes) {
        let f = f.unwrap();
        let offset = f.payload.as_ptr() as usize - bytes.as_ptr() as usize - 64;
        let mut out = [0xaa; 64];
        assert_eq!(f.header.encode(&mut out), Ok(64));
        assert_eq!(out[..], bytes[offset..offset + 64]);
    }
}

#[test]
fn encode_checks_its_buffer_and_zeroes_the_extra_bytes() {
    let header = PaveHeader::decode(&read(PAVE_68)).unwrap();
    let mut short = [0xaa; 67];
    assert_eq!(
        header.encode(&mut short),
        Err(PaveError::Truncated {
            needed: 68,
            got: 67
        })
    );
    assert_eq!(short, [0xaa; 67], "untouched");
    let mut out = [0xaa; 80];
    assert_eq!(header.encode(&mut out), Ok(68));
    assert_eq!(out[64..68], [0; 4]);
    assert_eq!(out[68..], [0xaa; 12], "nothing past header_size");
    assert_eq!(PaveHeader::decode(&out), Ok(header));
    let bad = PaveHeader {
        header_size: 60,
        ..header
    };
    assert_eq!(
        bad.encode(&mut out),
        Err(PaveError::BadHeaderSize { header_size: 60 })
    );
}

#[test]
fn control_bits_and_frame_types() {
    let header = PaveHeader::decode(&read(PAVE_64)).unwrap();
    assert!(!header.is_advertisement() && !header.is_last_frame());
    let ad = PaveHeader {
        control: CONTROL_ADVERTISEMENT,
        ..header
    };
    assert!(ad.is_advertisement() && !ad.is_last_frame());
    let last = PaveHeader {
        control: CONTROL_LAST_FRAME,
        ..header
    };
    assert!(!last.is_advertisement() && last.is_last_frame());
    for (byte, t) in [
        (1, FrameType::Idr),
        (2, FrameType::I),
        (3, FrameType::P),
        (4, FrameType::Headers),
        (0, FrameType::Unknown(0)),
        (9, FrameType::Unknown(9)),
    ] {
        assert_eq!(FrameType::from(byte), t);
        assert_eq!(t.as_u8(), byte);
    }
}

#[test]
fn a_stream_starting_mid_frame_resyncs_at_the_next_signature() {
    let bytes = read(PAVE_64);
    let whole = all(&bytes);
    let first_len = whole[0].0.frame_len();
    let start = 100;
    let mut it = frames(&bytes[start..]);
    let rest: Vec<_> = it.by_ref().map(|f| f.unwrap().header).collect();
    assert_eq!(rest.len(), 19);
    assert_eq!(rest[0], whole[1].0);
    assert_eq!(it.skipped_bytes(), (first_len - start) as u64);
    assert_eq!(it.errors(), 0);

    let (frames, errors, reader) = chunked(&bytes[start..], &[7, 1000, 3], DEFAULT_MAX_PAYLOAD);
    assert!(errors.is_empty());
    assert_eq!(frames, whole[1..]);
    assert_eq!(reader.skipped_bytes(), (first_len - start) as u64);
    assert_eq!(reader.pending_bytes(), 0);
}

#[test]
fn garbage_between_frames_is_skipped_and_counted() {
    let bytes = read(PAVE_68);
    let whole = all(&bytes);
    // Junk holding partial signatures, before the first frame and between the first two.
    let junk = b"PaV\0PPaVPa garbage P";
    let split = whole[0].0.frame_len();
    let mut stream = junk.to_vec();
    stream.extend_from_slice(&bytes[..split]);
    stream.extend_from_slice(junk);
    stream.extend_from_slice(&bytes[split..]);
    let (frames, errors, reader) = chunked(&stream, &[1, 2, 3, 5, 8, 13], DEFAULT_MAX_PAYLOAD);
    assert!(errors.is_empty());
    assert_eq!(frames, whole);
    assert_eq!(reader.skipped_bytes(), 2 * junk.len() as u64);
}

#[test]
fn a_corrupt_header_costs_its_frame_only() {
    let bytes = read(PAVE_64);
    let whole = all(&bytes);
    let offset: usize = whole[..5].iter().map(|(h, _)| h.frame_len()).sum();
    let mut corrupt = bytes.clone();
    corrupt[offset + 6..offset + 8].copy_from_slice(&1000_u16.to_le_bytes());
    let mut it = frames(&corrupt);
    let mut got = Vec::new();
    let mut errors = Vec::new();
    for f in it.by_ref() {
        match f {
            Ok(f) => got.push(f.header),
            Err(e) => errors.push(e),
        }
    }
    assert_eq!(errors, [PaveError::BadHeaderSize { header_size: 1000 }]);
    assert_eq!(it.errors(), 1);
    assert_eq!(got.len(), 19);
    assert_eq!(got[5], whole[6].0);
    assert_eq!(it.skipped_bytes(), whole[5].0.frame_len() as u64);
}

#[test]
fn a_payload_beyond_the_maximum_is_a_typed_error_and_the_reader_resyncs() {
    let bytes = read(PAVE_64);
    let whole = all(&bytes);
    let max = 10_000;
    let (frames, errors, reader) = chunked(&bytes, &[1460], max);
    let small: Vec<_> = whole
        .iter()
        .filter(|(h, _)| h.payload_size as usize <= max)
        .cloned()
        .collect();
    assert_eq!(small.len(), 18);
    assert_eq!(frames, small);
    assert_eq!(
        errors,
        [
            PaveError::FrameTooLarge {
                payload_size: 18800,
                max
            },
            PaveError::FrameTooLarge {
                payload_size: 19107,
                max
            }
        ]
    );
    assert_eq!(reader.errors(), 2);
    assert_eq!(errors[0].kind(), ErrorKind::Protocol);
}

#[test]
fn the_buffer_is_bounded_and_a_full_push_is_taken_in_part() {
    let bytes = read(PAVE_64);
    let max = 20_000;
    let capacity = 2 * (MAX_HEADER_SIZE + max);
    let mut reader = PaveReader::with_max_payload(max);
    assert_eq!(reader.max_payload(), max);
    let taken = reader.push(&bytes);
    assert_eq!(taken, capacity);
    assert_eq!(reader.push(&bytes[taken..]), 0, "full until drained");
    let mut n = 0;
    while let Some(f) = reader.next_frame() {
        f.unwrap();
        n += 1;
    }
    assert!(n > 0);
    // Once drained, a push of a whole maximal frame is always taken.
    let rest = &bytes[taken..];
    let piece = &rest[..rest.len().min(MAX_HEADER_SIZE + max)];
    assert_eq!(reader.push(piece), piece.len());
}

#[test]
fn an_encoded_stream_is_read_back() {
    // What the emulator does: encode headers in front of payloads.
    let template = PaveHeader::decode(&read(PAVE_68)).unwrap();
    let mut stream = Vec::new();
    let mut sent = Vec::new();
    for i in 0..10_u32 {
        let payload: Vec<u8> = (0..(i * 37 % 500)).map(|b| b as u8).collect();
        let header = PaveHeader {
            header_size: if i % 2 == 0 { 64 } else { 68 },
            payload_size: payload.len() as u32,
            frame_number: 1000 + i,
            frame_type: if i % 5 == 0 {
                FrameType::Idr
            } else {
                FrameType::P
            },
            ..template
        };
        let mut buf = [0; MAX_HEADER_SIZE];
        let n = header.encode(&mut buf).unwrap();
        stream.extend_from_slice(&buf[..n]);
        stream.extend_from_slice(&payload);
        sent.push((header, payload));
    }
    let (frames, errors, reader) = chunked(&stream, &[99], DEFAULT_MAX_PAYLOAD);
    assert!(errors.is_empty());
    assert_eq!(frames, sent);
    assert_eq!(reader.pending_bytes(), 0);
}

fn header_strategy() -> impl Strategy<Value = PaveHeader> {
    (
        (
            any::<u8>(),
            any::<u8>(),
            MIN_HEADER_SIZE as u16..=MAX_HEADER_SIZE as u16,
            any::<u32>(),
            any::<[u16; 4]>(),
            any::<u32>(),
            any::<u32>(),
        ),
        (
            any::<[u8; 4]>(),
            any::<u64>(),
            any::<u16>(),
            any::<[u8; 4]>(),
            any::<u32>(),
        ),
    )
        .prop_map(
            |(
                (version, video_codec, header_size, payload_size, dims, frame_number, ts),
                (bytes28, position, stream_id, bytes42, advertised),
            )| PaveHeader {
                version,
                video_codec,
                header_size,
                payload_size,
                encoded_width: dims[0],
                encoded_height: dims[1],
                display_width: dims[2],
                display_height: dims[3],
                frame_number,
                timestamp_ms: ts,
                total_chunks: bytes28[0],
                chunk_index: bytes28[1],
                frame_type: FrameType::from(bytes28[2]),
                control: bytes28[3],
                stream_byte_position: position,
                stream_id,
                total_slices: bytes42[0],
                slice_index: bytes42[1],
                header1_size: bytes42[2],
                header2_size: bytes42[3],
                advertised_size: advertised,
            },
        )
}

/// Frames, skipped and pending account for every byte pushed.
fn assert_accounted(total: usize, frames: &[(PaveHeader, Vec<u8>)], reader: &PaveReader) {
    let framed: usize = frames.iter().map(|(h, _)| h.frame_len()).sum();
    assert_eq!(
        framed as u64 + reader.skipped_bytes() + reader.pending_bytes() as u64,
        total as u64
    );
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn any_chunking_yields_the_same_frames(
        fixture in 0..3_usize,
        sizes in proptest::collection::vec(1..3000_usize, 1..40),
    ) {
        let bytes = read([PAVE_64, PAVE_68, PYTHON][fixture]);
        let (frames, errors, reader) = chunked(&bytes, &sizes, DEFAULT_MAX_PAYLOAD);
        prop_assert!(errors.is_empty());
        prop_assert_eq!(&frames, &all(&bytes));
        assert_accounted(bytes.len(), &frames, &reader);
    }

    #[test]
    fn mutated_captures_never_panic_and_every_byte_is_accounted(
        flips in proptest::collection::vec((0..24971_usize, any::<u8>()), 1..20),
        sizes in proptest::collection::vec(1..2000_usize, 1..10),
        max in prop_oneof![Just(DEFAULT_MAX_PAYLOAD), 0..20000_usize],
    ) {
        let mut bytes = read(PAVE_68);
        for (at, value) in flips {
            bytes[at] = value;
        }
        let (frames, _, reader) = chunked(&bytes, &sizes, max);
        assert_accounted(bytes.len(), &frames, &reader);
        let whole: Vec<_> = frames_of(&bytes, max);
        prop_assert_eq!(&frames, &whole);
    }

    #[test]
    fn random_bytes_never_panic(
        bytes in proptest::collection::vec(any::<u8>(), 0..4000),
        sig_at in proptest::collection::vec(0..4000_usize, 0..8),
        sizes in proptest::collection::vec(1..500_usize, 1..10),
    ) {
        // Plant signatures, so that headers (mostly bad ones) get decoded.
        let mut bytes = bytes;
        for at in sig_at {
            if at + 4 <= bytes.len() {
                bytes[at..at + 4].copy_from_slice(&SIGNATURE);
            }
        }
        let _ = PaveHeader::decode(&bytes);
        let (frames, _, reader) = chunked(&bytes, &sizes, 1000);
        assert_accounted(bytes.len(), &frames, &reader);
        prop_assert_eq!(&frames, &frames_of(&bytes, 1000));
    }

    #[test]
    fn headers_round_trip(header in header_strategy(), fill in any::<u8>()) {
        let mut out = [fill; MAX_HEADER_SIZE + 8];
        let n = header.encode(&mut out).unwrap();
        prop_assert_eq!(n, usize::from(header.header_size));
        prop_assert_eq!(&out[..4], &SIGNATURE);
        prop_assert!(out[64..n].iter().all(|&b| b == 0));
        prop_assert!(out[n..].iter().all(|&b| b == fill));
        prop_assert_eq!(PaveHeader::decode(&out[..n]), Ok(header));
    }
}

fn frames_of(bytes: &[u8], max: usize) -> Owned {
    tandem_ardrone::pave::Frames::with_max_payload(bytes, max)
        .filter_map(Result::ok)
        .map(|f| (f.header, f.payload.to_vec()))
        .collect()
}
