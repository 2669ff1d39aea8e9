#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]
//! The emulated EtherCAT SubDevice against the wire rules of ethercat_canopen.md 2.2-2.7.

use proptest::prelude::*;
use tandem_sim::ethercat::{
    Command, EcatFrame, Esc, EscConfig, FrameBuilder, FrameError, chain, physical,
};

const DST: [u8; 6] = [0xFF; 6];
const SRC: [u8; 6] = [0x10, 0x10, 0x10, 0x10, 0x10, 0x10];

/// One frame holding the given PDUs.
fn frame(pdus: &[(Command, u32, &[u8])]) -> Vec<u8> {
    let mut buf = vec![0u8; 1514];
    let mut b = FrameBuilder::new(&mut buf, DST, SRC).unwrap();
    for (i, (cmd, addr, data)) in pdus.iter().enumerate() {
        b.push(*cmd, i as u8, *addr, data).unwrap();
    }
    let n = b.finish();
    buf.truncate(n.max(60));
    buf
}

/// (wkc, data, adp) of every PDU.
fn pdus(buf: &mut [u8]) -> Vec<(u16, Vec<u8>, u16)> {
    let mut f = EcatFrame::parse(buf).unwrap();
    f.pdus()
        .map(|p| (p.wkc(), p.data().to_vec(), p.adp()))
        .collect()
}

fn line(n: usize, eeprom: Vec<u16>) -> Vec<Esc> {
    (0..n)
        .map(|i| {
            Esc::new(EscConfig {
                eeprom: eeprom.clone(),
                support_flags: 0,
                last_in_line: i + 1 == n,
            })
        })
        .collect()
}

/// Gives devices the station addresses 0x1000 + i, as ethercrab does (2.3 step 3).
fn address(devs: &mut [Esc]) {
    for i in 0..devs.len() {
        let adp = (i as u16).wrapping_neg();
        let v = (0x1000 + i as u16).to_le_bytes();
        let mut f = frame(&[(Command::Apwr, physical(adp, 0x0010), &v)]);
        chain(devs, &mut f).unwrap();
        assert_eq!(pdus(&mut f)[0].0, 1);
    }
}

#[test]
fn brd_counts_the_devices() {
    let mut devs = line(3, vec![]);
    let mut f = frame(&[(Command::Brd, physical(0, 0), &[0])]);
    chain(&mut devs, &mut f).unwrap();
    let p = pdus(&mut f);
    assert_eq!(p[0].0, 3);
    assert_eq!(p[0].1, vec![0x11]);
    assert_eq!(p[0].2, 3, "adp incremented by every device");
}

#[test]
fn apwr_sets_station_addresses_and_fprd_reaches_one_device() {
    let mut devs = line(3, vec![]);
    address(&mut devs);
    for (i, d) in devs.iter().enumerate() {
        assert_eq!(d.station_address(), 0x1000 + i as u16);
    }
    let mut f = frame(&[(Command::Fprd, physical(0x1001, 0x0010), &[0, 0])]);
    chain(&mut devs, &mut f).unwrap();
    let p = pdus(&mut f);
    assert_eq!(p[0].0, 1);
    assert_eq!(p[0].1, 0x1001u16.to_le_bytes().to_vec());
    // DL status: 0x0030 in the middle, 0x0010 at the end (2.4).
    let mut f = frame(&[
        (Command::Fprd, physical(0x1000, 0x0110), &[0, 0]),
        (Command::Fprd, physical(0x1002, 0x0110), &[0, 0]),
    ]);
    chain(&mut devs, &mut f).unwrap();
    let p = pdus(&mut f);
    assert_eq!(p[0].1, vec![0x30, 0]);
    assert_eq!(p[1].1, vec![0x10, 0]);
    // An address nobody has.
    let mut f = frame(&[(Command::Fprd, physical(0x2000, 0x0010), &[0, 0])]);
    chain(&mut devs, &mut f).unwrap();
    assert_eq!(pdus(&mut f)[0].0, 0);
}

#[test]
fn bwr_writes_to_all() {
    let mut devs = line(3, vec![]);
    let mut f = frame(&[(Command::Bwr, physical(0, 0x1000), &[1, 2, 3, 4])]);
    chain(&mut devs, &mut f).unwrap();
    assert_eq!(pdus(&mut f)[0].0, 3);
    for d in &devs {
        assert_eq!(&d.memory()[0x1000..0x1004], &[1, 2, 3, 4]);
    }
}

#[test]
fn al_state_requests_and_error_bit() {
    let mut devs = line(2, vec![]);
    address(&mut devs);
    let read = |devs: &mut [Esc]| {
        let mut f = frame(&[(Command::Brd, physical(0, 0x0130), &[0, 0])]);
        chain(devs, &mut f).unwrap();
        let p = pdus(&mut f);
        assert_eq!(p[0].0, devs.len() as u16);
        u16::from_le_bytes([p[0].1[0], p[0].1[1]])
    };
    assert_eq!(read(&mut devs), 1);
    for state in [2u16, 4, 8, 1] {
        let mut f = frame(&[(Command::Bwr, physical(0, 0x0120), &state.to_le_bytes())]);
        chain(&mut devs, &mut f).unwrap();
        assert_eq!(read(&mut devs), state);
    }
    // An invalid state (3) on device 0x1001 sets the error bit and code 0x0011.
    let mut f = frame(&[(Command::Fpwr, physical(0x1001, 0x0120), &[3, 0])]);
    chain(&mut devs, &mut f).unwrap();
    assert_eq!(devs[1].al_status(), 0x0011);
    assert_eq!(devs[1].u16_at(0x0134), 0x0011);
    assert_eq!(devs[0].al_status(), 0x0001);
    // Without the ack the error stays; with it the request is taken.
    let mut f = frame(&[(Command::Fpwr, physical(0x1001, 0x0120), &[2, 0])]);
    chain(&mut devs, &mut f).unwrap();
    assert_eq!(devs[1].al_status(), 0x0011);
    let mut f = frame(&[(Command::Fpwr, physical(0x1001, 0x0120), &[0x12, 0])]);
    chain(&mut devs, &mut f).unwrap();
    assert_eq!(devs[1].al_status(), 0x0002);
    // The master cannot write AL status itself.
    let mut f = frame(&[(Command::Bwr, physical(0, 0x0130), &[8, 0])]);
    chain(&mut devs, &mut f).unwrap();
    assert_eq!(devs[1].al_status(), 0x0002);
}

#[test]
fn eeprom_read_gives_identity() {
    let mut eeprom = vec![0u16; 0x40];
    // vendor 0x9A, product 0x00030924, revision 0x00010002, serial 0x12345678 (2.5).
    eeprom[8..16].copy_from_slice(&[0x009A, 0, 0x0924, 0x0003, 0x0002, 0x0001, 0x5678, 0x1234]);
    let mut devs = line(1, eeprom);
    address(&mut devs);
    let mut words = Vec::new();
    for start in [0x0008u16, 0x000C] {
        let a = start.to_le_bytes();
        let mut f = frame(&[(
            Command::Fpwr,
            physical(0x1000, 0x0502),
            &[0x00, 0x01, a[0], a[1], 0, 0],
        )]);
        chain(&mut devs, &mut f).unwrap();
        assert_eq!(pdus(&mut f)[0].0, 1);
        let mut f = frame(&[
            (Command::Fprd, physical(0x1000, 0x0502), &[0, 0]),
            (Command::Fprd, physical(0x1000, 0x0508), &[0; 8]),
        ]);
        chain(&mut devs, &mut f).unwrap();
        let p = pdus(&mut f);
        let status = u16::from_le_bytes([p[0].1[0], p[0].1[1]]);
        assert_eq!(status & 0x8000, 0, "busy clear");
        assert_eq!(status & 0x0100, 0, "read bit clear");
        assert_eq!(status & 0x5800, 0, "error bits clear");
        assert_eq!(status & 0x0040, 0x0040, "8-byte reads");
        for c in p[1].1.chunks(2) {
            words.push(u16::from_le_bytes([c[0], c[1]]));
        }
    }
    assert_eq!(
        words,
        vec![0x009A, 0, 0x0924, 0x0003, 0x0002, 0x0001, 0x5678, 0x1234]
    );
}

/// FMMU n register block (2.4): logical start, length, bits, phys start, type, enable.
fn fmmu(logical: u32, len: u16, phys: u16, kind: u8) -> Vec<u8> {
    let mut b = vec![0u8; 16];
    b[0..4].copy_from_slice(&logical.to_le_bytes());
    b[4..6].copy_from_slice(&len.to_le_bytes());
    b[7] = 7;
    b[8..10].copy_from_slice(&phys.to_le_bytes());
    b[11] = kind;
    b[12] = 1;
    b
}

#[test]
fn lrw_through_an_fmmu_pair() {
    let mut devs = line(2, vec![]);
    address(&mut devs);
    // Device i: outputs (write FMMU0) at logical 0x100 + 4i -> 0x1100; inputs (read FMMU1)
    // at logical 0x108 + 4i <- 0x1180.
    for i in 0..2u16 {
        let out = fmmu(0x100 + 4 * u32::from(i), 4, 0x1100, 2);
        let inp = fmmu(0x108 + 4 * u32::from(i), 4, 0x1180, 1);
        let mut f = frame(&[
            (Command::Fpwr, physical(0x1000 + i, 0x0600), &out),
            (Command::Fpwr, physical(0x1000 + i, 0x0610), &inp),
        ]);
        chain(&mut devs, &mut f).unwrap();
        devs[usize::from(i)].memory_mut()[0x1180..0x1184].copy_from_slice(&[
            0xA0 + i as u8,
            0xB0,
            0xC0,
            0xD0,
        ]);
    }
    let image: Vec<u8> = (1..=16).collect();
    let mut f = frame(&[(Command::Lrw, 0x100, &image)]);
    chain(&mut devs, &mut f).unwrap();
    let p = pdus(&mut f);
    assert_eq!(p[0].0, 6, "+3 per device with inputs and outputs");
    assert_eq!(&devs[0].memory()[0x1100..0x1104], &[1, 2, 3, 4]);
    assert_eq!(&devs[1].memory()[0x1100..0x1104], &[5, 6, 7, 8]);
    assert_eq!(&p[0].1[8..12], &[0xA0, 0xB0, 0xC0, 0xD0]);
    assert_eq!(&p[0].1[12..16], &[0xA1, 0xB0, 0xC0, 0xD0]);
    assert_eq!(&p[0].1[0..8], &[1, 2, 3, 4, 5, 6, 7, 8]);
    // LRD reads only (+1 per device), LWR writes only.
    let mut f = frame(&[(Command::Lrd, 0x100, &[0; 16])]);
    chain(&mut devs, &mut f).unwrap();
    assert_eq!(pdus(&mut f)[0].0, 2);
    let mut f = frame(&[(Command::Lwr, 0x100, &[9; 16])]);
    chain(&mut devs, &mut f).unwrap();
    let p = pdus(&mut f);
    assert_eq!(p[0].0, 2);
    assert_eq!(&devs[1].memory()[0x1100..0x1104], &[9; 4]);
    // Outside every FMMU: no hit.
    let mut f = frame(&[(Command::Lrw, 0x4000, &[0; 4])]);
    chain(&mut devs, &mut f).unwrap();
    assert_eq!(pdus(&mut f)[0].0, 0);
}

#[test]
fn frmw_reference_reads_others_write() {
    let mut devs = line(3, vec![]);
    address(&mut devs);
    devs[0].memory_mut()[0x1000..0x1004].copy_from_slice(&[7, 7, 7, 7]);
    let mut f = frame(&[(Command::Frmw, physical(0x1000, 0x1000), &[0; 4])]);
    chain(&mut devs, &mut f).unwrap();
    let p = pdus(&mut f);
    assert_eq!(p[0].1, vec![7; 4]);
    assert_eq!(p[0].0, 3);
    assert_eq!(&devs[2].memory()[0x1000..0x1004], &[7; 4]);
}

#[test]
fn source_mac_bit_and_index_kept() {
    let mut devs = line(2, vec![]);
    let mut f = frame(&[
        (Command::Brd, physical(0, 0), &[0]),
        (Command::Nop, 0, &[0]),
    ]);
    chain(&mut devs, &mut f).unwrap();
    let mut parsed = EcatFrame::parse(&mut f).unwrap();
    assert_eq!(parsed.src()[0], 0x12);
    assert_eq!(parsed.dst(), DST);
    let idx: Vec<u8> = parsed.pdus().map(|p| p.idx()).collect();
    assert_eq!(idx, vec![0, 1]);
    let wkc: Vec<u16> = parsed.pdus().map(|p| p.wkc()).collect();
    assert_eq!(wkc, vec![2, 0]);
}

#[test]
fn malformed_frames_give_typed_errors() {
    let mut esc = Esc::new(EscConfig::default());
    let mut short = vec![0u8; 10];
    assert!(matches!(
        esc.process(&mut short),
        Err(FrameError::Truncated { .. })
    ));
    let mut good = frame(&[(Command::Brd, physical(0, 0), &[0])]);
    let mut bad = good.clone();
    bad[12] = 0x08;
    bad[13] = 0x00;
    assert_eq!(esc.process(&mut bad), Err(FrameError::BadEtherType(0x0800)));
    let mut bad = good.clone();
    bad[15] = (bad[15] & 0x0F) | 0x20;
    assert_eq!(esc.process(&mut bad), Err(FrameError::BadHeaderType(2)));
    let mut bad = good.clone();
    // PDU length 0x40 with a payload length unchanged.
    bad[16 + 6] = 0x40;
    assert!(matches!(
        esc.process(&mut bad),
        Err(FrameError::PduBeyondFrame { .. })
    ));
    // A malformed frame is not touched.
    let before = bad.clone();
    let _ = chain(&mut [esc.clone()], &mut bad);
    assert_eq!(bad, before);
    assert!(esc.process(&mut good).is_ok());
}

proptest! {
    #[test]
    fn random_bytes_never_panic(mut bytes in proptest::collection::vec(any::<u8>(), 0..200),
                                etherct in any::<bool>()) {
        if etherct && bytes.len() >= 16 {
            bytes[12] = 0x88;
            bytes[13] = 0xA4;
            bytes[15] = (bytes[15] & 0x0F) | 0x10;
        }
        let mut devs = line(2, vec![1, 2, 3]);
        let _ = chain(&mut devs, &mut bytes);
    }
}

#[test]
fn brd_ors_the_devices_data() {
    let mut devs = line(3, vec![]);
    devs[0].memory_mut()[0x2000] = 0x01;
    devs[2].memory_mut()[0x2000] = 0x80;
    devs[1].memory_mut()[0x2001] = 0x10;
    let mut f = frame(&[(Command::Brd, physical(0, 0x2000), &[0, 0])]);
    chain(&mut devs, &mut f).unwrap();
    let p = pdus(&mut f);
    assert_eq!(p[0].1, vec![0x81, 0x10]);
    assert_eq!(p[0].0, 3);
}

#[test]
fn more_follows_links_the_pdus() {
    let mut f = frame(&[
        (Command::Fprd, physical(1, 2), &[0; 3]),
        (Command::Lrw, 0x0102_0304, &[5; 2]),
    ]);
    {
        let mut parsed = EcatFrame::parse(&mut f).unwrap();
        let v: Vec<_> = parsed
            .pdus()
            .map(|p| {
                (
                    p.command(),
                    p.more_follows(),
                    p.circulating(),
                    p.len(),
                    p.irq(),
                )
            })
            .collect();
        assert_eq!(
            v,
            vec![
                (Some(Command::Fprd), true, false, 3, 0),
                (Some(Command::Lrw), false, false, 2, 0)
            ]
        );
        let mut it = parsed.pdus();
        let first = it.next().unwrap();
        assert_eq!((first.adp(), first.ado()), (1, 2));
        assert_eq!(it.next().unwrap().logical(), 0x0102_0304);
    }
    // Clearing more-follows on the first PDU hides the second; setting it on the last one
    // asks for a PDU that is not there.
    let mut one = f.clone();
    one[16 + 7] &= 0x7F;
    assert_eq!(EcatFrame::parse(&mut one).unwrap().pdus().count(), 1);
    let mut missing = f.clone();
    missing[16 + 15 + 7] |= 0x80;
    assert!(matches!(
        EcatFrame::parse(&mut missing),
        Err(FrameError::Truncated { .. })
    ));
    for code in 0..=14u8 {
        assert_eq!(Command::from_code(code).unwrap().code(), code);
    }
    assert_eq!(Command::from_code(15), None);
}
