//! The SDO client on golden frames (CiA 301, `docs/protocols/canopen.md` §2): expedited upload and
//! download of 1, 2, 3 and 4 bytes, segmented transfers with their toggles, aborts from both
//! sides with their names, timeouts, stray answers.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use core::time::Duration;

use tandem_canopen::sdo::{AbortedBy, command};
use tandem_canopen::{CanFrame, NodeId, SdoAbortCode, SdoClient, SdoError, SdoOutcome};
use tandem_hal::{Error, ErrorKind, MonoTime};

const NODE: u8 = 5;
const TIMEOUT: Duration = Duration::from_millis(100);

fn t(ms: u64) -> MonoTime {
    MonoTime::ZERO + Duration::from_millis(ms)
}

fn client() -> SdoClient {
    SdoClient::new(NodeId::new(NODE).unwrap(), TIMEOUT)
}

fn response(data: [u8; 8]) -> CanFrame {
    CanFrame::with_data8(0x580 + u16::from(NODE), data).unwrap()
}

fn request(data: [u8; 8]) -> CanFrame {
    CanFrame::with_data8(0x600 + u16::from(NODE), data).unwrap()
}

#[test]
fn expedited_upload_of_1_2_3_4_bytes() {
    let cases: [([u8; 8], &[u8]); 5] = [
        ([0x4F, 0x61, 0x60, 0x00, 0x09, 0xAA, 0xBB, 0xCC], &[0x09]),
        (
            [0x4B, 0x41, 0x60, 0x00, 0x37, 0x02, 0xBB, 0xCC],
            &[0x37, 0x02],
        ),
        ([0x47, 0x41, 0x60, 0x00, 0x01, 0x02, 0x03, 0xCC], &[1, 2, 3]),
        (
            [0x43, 0x41, 0x60, 0x00, 0x92, 0x01, 0x02, 0x00],
            &[0x92, 0x01, 0x02, 0x00],
        ),
        // e = 1, s = 0: expedited, size not indicated: all 4 bytes.
        ([0x42, 0x41, 0x60, 0x00, 1, 2, 3, 4], &[1, 2, 3, 4]),
    ];
    for (reply, value) in cases {
        let mut c = client();
        let index = u16::from_le_bytes([reply[1], reply[2]]);
        let req = c.upload(index, 0, t(0)).unwrap();
        assert_eq!(
            req,
            request([0x40, reply[1], reply[2], 0x00, 0, 0, 0, 0]),
            "{req}"
        );
        let step = c.handle(&response(reply), t(1));
        assert_eq!(step.send, None);
        let outcome = step.done.unwrap().unwrap();
        assert_eq!(outcome.data(), value, "{reply:02X?}");
        assert!(c.is_idle());
    }
    let mut c = client();
    c.upload(0x1000, 0, t(0)).unwrap();
    let outcome = c
        .handle(
            &response([0x43, 0x00, 0x10, 0x00, 0x92, 0x01, 0x02, 0x00]),
            t(1),
        )
        .done
        .unwrap()
        .unwrap();
    assert_eq!(outcome.as_u32(), Some(0x0002_0192));
}

#[test]
fn expedited_download_of_1_2_3_4_bytes() {
    let cases: [(&[u8], [u8; 8]); 4] = [
        (&[0x09], [0x2F, 0x60, 0x60, 0x00, 0x09, 0, 0, 0]),
        (&[0xE8, 0x03], [0x2B, 0x17, 0x10, 0x00, 0xE8, 0x03, 0, 0]),
        (&[1, 2, 3], [0x27, 0x17, 0x10, 0x00, 1, 2, 3, 0]),
        (
            &[0x85, 0x01, 0x00, 0x80],
            [0x23, 0x00, 0x14, 0x01, 0x85, 0x01, 0x00, 0x80],
        ),
    ];
    for (value, golden) in cases {
        let mut c = client();
        let index = u16::from_le_bytes([golden[1], golden[2]]);
        let req = c.download(index, golden[3], value, t(0)).unwrap();
        assert_eq!(req, request(golden), "{req}");
        let step = c.handle(
            &response([0x60, golden[1], golden[2], golden[3], 0, 0, 0, 0]),
            t(2),
        );
        assert_eq!(step.send, None);
        assert_eq!(
            step.done.unwrap().unwrap(),
            SdoOutcome::Downloaded {
                index,
                sub: golden[3]
            }
        );
    }
    assert_eq!(command::expedited_download(1), 0x2F);
    assert_eq!(command::expedited_upload(3), 0x47);
}

#[test]
fn segmented_upload_alternates_the_toggle() {
    let mut c = client();
    let name = b"tandem drive";
    c.upload(0x1008, 0, t(0)).unwrap();
    // Initiate response: segmented, size indicated (12 bytes).
    let step = c.handle(&response([0x41, 0x08, 0x10, 0x00, 12, 0, 0, 0]), t(1));
    assert_eq!(step.done, None);
    assert_eq!(step.send, Some(request([0x60, 0, 0, 0, 0, 0, 0, 0])));
    // First segment: toggle 0, 7 bytes, not last: 0x00.
    let mut seg = [0u8; 8];
    seg[1..].copy_from_slice(&name[..7]);
    let step = c.handle(&response(seg), t(2));
    assert_eq!(step.send, Some(request([0x70, 0, 0, 0, 0, 0, 0, 0])));
    // Second: toggle 1, 5 bytes (n = 2), last: 0x10 | 2 << 1 | 1 = 0x15.
    let mut seg = [0x15, 0, 0, 0, 0, 0, 0, 0];
    seg[1..6].copy_from_slice(&name[7..]);
    let step = c.handle(&response(seg), t(3));
    assert_eq!(step.send, None);
    assert_eq!(
        step.done.unwrap().unwrap(),
        SdoOutcome::Uploaded {
            index: 0x1008,
            sub: 0,
            data: name.to_vec()
        }
    );
    assert_eq!(command::segment(true, 5, true), 0x15);
    assert_eq!(c.stats().completed, 1);
}

#[test]
fn segmented_upload_without_size_ends_on_the_last_bit() {
    let mut c = client();
    c.upload(0x1009, 0, t(0)).unwrap();
    let step = c.handle(&response([0x40, 0x09, 0x10, 0x00, 0, 0, 0, 0]), t(1));
    assert_eq!(step.send, Some(request([0x60, 0, 0, 0, 0, 0, 0, 0])));
    // One segment of 3 bytes, last: n = 4: 0x09.
    let step = c.handle(&response([0x09, b'v', b'1', b'0', 0, 0, 0, 0]), t(2));
    assert_eq!(step.done.unwrap().unwrap().data(), b"v10");
}

#[test]
fn segmented_download_alternates_the_toggle() {
    let mut c = client();
    let data = b"0123456789";
    let req = c.download(0x2000, 0, data, t(0)).unwrap();
    assert_eq!(req, request([0x21, 0x00, 0x20, 0x00, 10, 0, 0, 0]));
    let step = c.handle(&response([0x60, 0x00, 0x20, 0x00, 0, 0, 0, 0]), t(1));
    // Segment 1: toggle 0, 7 bytes, not last.
    assert_eq!(
        step.send,
        Some(request([0x00, b'0', b'1', b'2', b'3', b'4', b'5', b'6']))
    );
    // The server answers with toggle 0.
    let step = c.handle(&response([0x20, 0, 0, 0, 0, 0, 0, 0]), t(2));
    // Segment 2: toggle 1, 3 bytes (n = 4), last: 0x10 | 4 << 1 | 1 = 0x19.
    assert_eq!(
        step.send,
        Some(request([0x19, b'7', b'8', b'9', 0, 0, 0, 0]))
    );
    assert_eq!(step.done, None);
    let step = c.handle(&response([0x30, 0, 0, 0, 0, 0, 0, 0]), t(3));
    assert_eq!(step.send, None);
    assert_eq!(
        step.done.unwrap().unwrap(),
        SdoOutcome::Downloaded {
            index: 0x2000,
            sub: 0
        }
    );
}

#[test]
fn segmented_download_of_a_multiple_of_seven_ends_on_a_full_segment() {
    let mut c = client();
    let data = [7u8; 14];
    c.download(0x2000, 0, &data, t(0)).unwrap();
    let s1 = c
        .handle(&response([0x60, 0x00, 0x20, 0x00, 0, 0, 0, 0]), t(1))
        .send
        .unwrap();
    assert_eq!(s1.data()[0], 0x00);
    let s2 = c
        .handle(&response([0x20, 0, 0, 0, 0, 0, 0, 0]), t(2))
        .send
        .unwrap();
    // toggle 1, 7 bytes, last.
    assert_eq!(s2.data()[0], 0x11);
    let done = c.handle(&response([0x30, 0, 0, 0, 0, 0, 0, 0]), t(3)).done;
    assert!(matches!(done, Some(Ok(SdoOutcome::Downloaded { .. }))));
}

#[test]
fn a_wrong_toggle_is_aborted_by_the_client() {
    let mut c = client();
    c.upload(0x1008, 0, t(0)).unwrap();
    let _ = c.handle(&response([0x41, 0x08, 0x10, 0x00, 20, 0, 0, 0]), t(1));
    // The server answers the first segment request with toggle 1.
    let step = c.handle(&response([0x10, 1, 2, 3, 4, 5, 6, 7]), t(2));
    assert_eq!(
        step.send,
        Some(request([0x80, 0x08, 0x10, 0x00, 0x00, 0x00, 0x03, 0x05]))
    );
    let err = step.done.unwrap().unwrap_err();
    assert_eq!(err.abort_code(), Some(SdoAbortCode::ToggleNotAlternated));
    assert!(matches!(
        err,
        SdoError::Aborted {
            by: AbortedBy::Client,
            ..
        }
    ));
    assert_eq!(err.kind(), ErrorKind::Protocol);
    assert!(c.is_idle());

    // A download whose segment response carries the wrong toggle.
    let mut c = client();
    c.download(0x2000, 0, &[1; 20], t(0)).unwrap();
    let _ = c.handle(&response([0x60, 0x00, 0x20, 0x00, 0, 0, 0, 0]), t(1));
    let step = c.handle(&response([0x30, 0, 0, 0, 0, 0, 0, 0]), t(2));
    assert_eq!(
        step.done.unwrap().unwrap_err().abort_code(),
        Some(SdoAbortCode::ToggleNotAlternated)
    );
}

#[test]
fn a_server_abort_is_decoded_with_its_name() {
    let mut c = client();
    c.download(0x2001, 0, &[1, 2], t(0)).unwrap();
    let step = c.handle(
        &response([0x80, 0x01, 0x20, 0x00, 0x00, 0x00, 0x02, 0x06]),
        t(1),
    );
    assert_eq!(step.send, None);
    let err = step.done.unwrap().unwrap_err();
    assert_eq!(
        err,
        SdoError::Aborted {
            node: NodeId::new(NODE).unwrap(),
            index: 0x2001,
            sub: 0,
            code: SdoAbortCode::NoObject,
            by: AbortedBy::Server,
        }
    );
    assert_eq!(err.kind(), ErrorKind::Rejected);
    assert_eq!(
        err.to_string(),
        "SDO 2001:00 of node 5: aborted by the server with 0x06020000 (object does not exist in the object dictionary)"
    );
}

#[test]
fn abort_codes_round_trip_and_keep_unknown_values() {
    let named = [
        (0x0503_0000, SdoAbortCode::ToggleNotAlternated),
        (0x0504_0000, SdoAbortCode::ProtocolTimeout),
        (0x0504_0001, SdoAbortCode::BadCommand),
        (0x0601_0002, SdoAbortCode::ReadOnly),
        (0x0602_0000, SdoAbortCode::NoObject),
        (0x0604_0041, SdoAbortCode::NotMappable),
        (0x0604_0042, SdoAbortCode::MappingTooLong),
        (0x0607_0010, SdoAbortCode::LengthMismatch),
        (0x0609_0011, SdoAbortCode::NoSubIndex),
        (0x0609_0030, SdoAbortCode::InvalidValue),
        (0x0800_0000, SdoAbortCode::General),
        (0x0800_0022, SdoAbortCode::CannotStoreDeviceState),
    ];
    for (raw, code) in named {
        assert_eq!(SdoAbortCode::from_raw(raw), code);
        assert_eq!(code.raw(), raw);
        assert_ne!(code.description(), "unknown abort code");
    }
    assert_eq!(
        SdoAbortCode::from_raw(0x1234_5678),
        SdoAbortCode::Other(0x1234_5678)
    );
    assert_eq!(SdoAbortCode::Other(0x1234_5678).raw(), 0x1234_5678);
    assert_eq!(
        SdoAbortCode::ReadOnly.to_string(),
        "0x06010002 (attempt to write a read-only object)"
    );
}

#[test]
fn a_silent_server_times_out_and_is_told() {
    let mut c = client();
    c.upload(0x6041, 0, t(0)).unwrap();
    let step = c.poll(t(100));
    assert_eq!(step, Default::default(), "not before the timeout");
    let step = c.poll(t(101));
    assert_eq!(
        step.send,
        Some(request([0x80, 0x41, 0x60, 0x00, 0x00, 0x00, 0x04, 0x05]))
    );
    let err = step.done.unwrap().unwrap_err();
    assert!(matches!(err, SdoError::Timeout { index: 0x6041, .. }));
    assert_eq!(err.kind(), ErrorKind::Timeout);
    assert!(c.is_idle());
    assert_eq!(c.stats().timeouts, 1);
}

#[test]
fn the_timeout_is_per_frame() {
    let mut c = client();
    c.upload(0x1008, 0, t(0)).unwrap();
    let _ = c.handle(&response([0x41, 0x08, 0x10, 0x00, 20, 0, 0, 0]), t(90));
    assert_eq!(c.poll(t(180)).done, None);
    assert!(c.poll(t(191)).done.is_some());
}

#[test]
fn one_transfer_at_a_time_and_strays_are_ignored() {
    let mut c = client();
    c.upload(0x6041, 0, t(0)).unwrap();
    let busy = c.download(0x6040, 0, &[6, 0], t(0)).unwrap_err();
    assert!(matches!(busy, SdoError::Busy { index: 0x6041, .. }));
    assert_eq!(busy.kind(), ErrorKind::Rejected);
    // A late answer about another object, an abort about another object, a short frame, a
    // frame of another node: all ignored.
    for frame in [
        response([0x4B, 0x40, 0x60, 0x00, 6, 0, 0, 0]),
        response([0x80, 0x40, 0x60, 0x00, 0, 0, 0, 8]),
        CanFrame::new(0x585, &[0x4B, 0x41, 0x60]).unwrap(),
        CanFrame::with_data8(0x586, [0x4B, 0x41, 0x60, 0x00, 1, 2, 0, 0]).unwrap(),
    ] {
        let step = c.handle(&frame, t(1));
        assert_eq!(step, Default::default(), "{frame}");
    }
    assert_eq!(c.stats().ignored, 3);
    let done = c.handle(&response([0x4B, 0x41, 0x60, 0x00, 0x37, 0x02, 0, 0]), t(2));
    assert_eq!(done.done.unwrap().unwrap().as_u32(), Some(0x0237));
    // No transfer: responses are ignored.
    assert_eq!(
        c.handle(&response([0x60, 0x40, 0x60, 0x00, 0, 0, 0, 0]), t(3)),
        Default::default()
    );
}

#[test]
fn bad_responses_are_aborted_with_bad_command() {
    let mut c = client();
    c.upload(0x6041, 0, t(0)).unwrap();
    // A download response to an upload.
    let step = c.handle(&response([0x60, 0x41, 0x60, 0x00, 0, 0, 0, 0]), t(1));
    assert_eq!(
        step.send,
        Some(request([0x80, 0x41, 0x60, 0x00, 0x01, 0x00, 0x04, 0x05]))
    );
    assert_eq!(
        step.done.unwrap().unwrap_err().abort_code(),
        Some(SdoAbortCode::BadCommand)
    );
    // A segmented upload announcing more than the client accepts.
    c.upload(0x1008, 0, t(2)).unwrap();
    let step = c.handle(&response([0x41, 0x08, 0x10, 0x00, 0, 0, 0, 1]), t(3));
    assert_eq!(
        step.done.unwrap().unwrap_err().abort_code(),
        Some(SdoAbortCode::OutOfMemory)
    );
    // Segments beyond the announced size.
    c.upload(0x1008, 0, t(4)).unwrap();
    let _ = c.handle(&response([0x41, 0x08, 0x10, 0x00, 3, 0, 0, 0]), t(5));
    let step = c.handle(&response([0x00, 1, 2, 3, 4, 5, 6, 7]), t(6));
    assert_eq!(
        step.done.unwrap().unwrap_err().abort_code(),
        Some(SdoAbortCode::LengthTooHigh)
    );
    // An empty download is refused before anything is sent.
    assert!(matches!(
        c.download(0x2000, 0, &[], t(7)),
        Err(SdoError::BadLength { len: 0, .. })
    ));
}
