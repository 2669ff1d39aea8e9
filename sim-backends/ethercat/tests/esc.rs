#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]
//! The emulated EtherCAT SubDevice against the wire rules of `docs/protocols/ethercat.md` §3.1-§3.6.

use proptest::prelude::*;
use tandem_ethercat_emulator::esc::{DL_STATUS_LAST, DL_STATUS_MIDDLE};
use tandem_ethercat_emulator::mailbox::MAX_OBJECT_LEN;
use tandem_ethercat_emulator::sii::{self, SiiBuilder, SiiMailbox, SiiSyncManager};
use tandem_ethercat_emulator::{
    Command, CsvDriveConfig, EcatFrame, Esc, EscConfig, FrameBuilder, FrameError, ObjectDictionary,
    SdoAbort, SdoServer, chain, physical,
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
    // DL status: ports 0 and 1 open in the middle, port 0 only at the end (§3.3).
    let mut f = frame(&[
        (Command::Fprd, physical(0x1000, 0x0110), &[0, 0]),
        (Command::Fprd, physical(0x1002, 0x0110), &[0, 0]),
    ]);
    chain(&mut devs, &mut f).unwrap();
    let p = pdus(&mut f);
    assert_eq!(p[0].1, DL_STATUS_MIDDLE.to_le_bytes().to_vec());
    assert_eq!(p[1].1, DL_STATUS_LAST.to_le_bytes().to_vec());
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
    // A skipped state (OP from INIT) on device 0x1001 sets the error bit and code 0x0011.
    let mut f = frame(&[(Command::Fpwr, physical(0x1001, 0x0120), &[8, 0])]);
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

// ---------------------------------------------------------------------------------------
// SII builder (2.5)

#[test]
fn sii_builder_round_trips_through_the_categories() {
    let words = CsvDriveConfig {
        serial: 7,
        ..CsvDriveConfig::default()
    }
    .eeprom();
    assert_eq!(sii::parse_identity(&words), [0x9A, 0x0003_0924, 1, 7]);
    // Standard mailbox: SM0 out 0x1000/128, SM1 in 0x1080/128, CoE.
    assert_eq!(&words[0x18..0x1D], &[0x1000, 128, 0x1080, 128, 0x0004]);
    // Header CRC over bytes 0..13 in word 7.
    let head: Vec<u8> = words[..7].iter().flat_map(|w| w.to_le_bytes()).collect();
    assert_eq!(words[7], u16::from(sii::crc8(&head)));
    assert!((usize::from(words[0x3E]) + 1) * 128 >= words.len() * 2);
    let cats = sii::parse_categories(&words);
    let kinds: Vec<u16> = cats.iter().map(|c| c.kind).collect();
    assert_eq!(kinds, vec![10, 30, 40, 41]);
    assert_eq!(sii::parse_strings(&cats[0].data), vec!["tandem CSV drive"]);
    let general = &cats[1].data;
    assert_eq!(general.len(), 32);
    assert_eq!(general[2], 1, "order string = the name");
    assert_eq!(
        general[5], 0x0F,
        "CoE: SDO, SDO info, PDO assign, PDO config"
    );
    assert_eq!(general[5] & !0x3F, 0, "only legal CoE bits");
    assert_eq!(general[11] & !0x1F, 0, "only legal flags");
    assert_eq!(cats[2].data, vec![1, 2, 3, 0xFF]);
    assert_eq!(
        sii::parse_sync_managers(&cats[3].data),
        SiiSyncManager::STANDARD.to_vec()
    );
    // The end marker follows.
    let end = 0x40 + cats.iter().map(|c| 2 + c.data.len() / 2).sum::<usize>();
    assert_eq!(words[end], 0xFFFF);
}

#[test]
fn sii_builder_odd_strings_and_alias() {
    let words = SiiBuilder::new(1, 2, 3, 4)
        .alias(0x0042)
        .mailbox(SiiMailbox::STANDARD_COE)
        .name("abc")
        .name("second")
        .fmmus(&[1])
        .build();
    assert_eq!(words[4], 0x0042);
    let cats = sii::parse_categories(&words);
    assert_eq!(sii::parse_strings(&cats[0].data), vec!["abc", "second"]);
    assert_eq!(cats[1].data[2], 2, "the last name is the order string");
    assert_eq!(cats[2].data, vec![1, 0xFF]);
    let esc = Esc::new(EscConfig {
        eeprom: words,
        ..EscConfig::default()
    });
    assert_eq!(esc.u16_at(0x0012), 0x0042, "alias register from word 4");
    assert!(sii::parse_categories(&[0u16; 10]).is_empty());
    assert!(sii::parse_strings(&[3, 10, b'a']).is_empty());
}

// ---------------------------------------------------------------------------------------
// DC registers (1.4, 2.4)

fn dc_line(n: usize) -> Vec<Esc> {
    let mut devs: Vec<Esc> = (0..n)
        .map(|i| {
            Esc::new(EscConfig {
                eeprom: vec![],
                support_flags: 0x010C,
                last_in_line: i + 1 == n,
            })
        })
        .collect();
    for (i, d) in devs.iter_mut().enumerate() {
        d.set_port_delays(100 * i as u32, (i + 1 < n).then_some(1000 - 100 * i as u32));
    }
    address(&mut devs);
    devs
}

fn u64_of(b: &[u8]) -> u64 {
    u64::from_le_bytes(b[..8].try_into().unwrap())
}

#[test]
fn dc_latch_system_time_offset_and_frmw() {
    let mut devs = dc_line(2);
    for d in devs.iter_mut() {
        d.set_time(1_000_000);
    }
    // BWR 0x0900 latches the port times and the processing-unit receive time.
    let mut f = frame(&[(Command::Bwr, physical(0, 0x0900), &[0; 4])]);
    chain(&mut devs, &mut f).unwrap();
    assert_eq!(pdus(&mut f)[0].0, 2);
    let mut f = frame(&[
        (Command::Fprd, physical(0x1000, 0x0900), &[0; 16]),
        (Command::Fprd, physical(0x1001, 0x0900), &[0; 16]),
        (Command::Fprd, physical(0x1001, 0x0918), &[0; 8]),
    ]);
    chain(&mut devs, &mut f).unwrap();
    let p = pdus(&mut f);
    let port = |d: &[u8], k: usize| u32::from_le_bytes(d[4 * k..4 * k + 4].try_into().unwrap());
    assert_eq!((port(&p[0].1, 0), port(&p[0].1, 1)), (1_000_000, 1_001_000));
    assert_eq!((port(&p[1].1, 0), port(&p[1].1, 1)), (1_000_100, 0));
    assert_eq!(u64_of(&p[2].1), 1_000_100);
    // The master cannot overwrite the latched times.
    let mut f = frame(&[(Command::Fpwr, physical(0x1000, 0x0918), &[0xAA; 8])]);
    chain(&mut devs, &mut f).unwrap();
    assert_eq!(devs[0].u64_at(0x0918), 1_000_000);

    // System time = local time + offset.
    let offset: i64 = -400_000;
    let mut f = frame(&[(
        Command::Fpwr,
        physical(0x1000, 0x0920),
        &offset.to_le_bytes(),
    )]);
    chain(&mut devs, &mut f).unwrap();
    let mut f = frame(&[(
        Command::Fpwr,
        physical(0x1001, 0x0920),
        &5_000i64.to_le_bytes(),
    )]);
    chain(&mut devs, &mut f).unwrap();
    for d in devs.iter_mut() {
        d.set_time(2_000_000);
    }
    let mut f = frame(&[(Command::Fprd, physical(0x1000, 0x0910), &[0; 8])]);
    chain(&mut devs, &mut f).unwrap();
    assert_eq!(u64_of(&pdus(&mut f)[0].1), 1_600_000);
    // FRMW: the reference (0x1000) reads its time, the next one receives it.
    let mut f = frame(&[(Command::Frmw, physical(0x1000, 0x0910), &[0; 8])]);
    chain(&mut devs, &mut f).unwrap();
    let p = pdus(&mut f);
    assert_eq!((p[0].0, u64_of(&p[0].1)), (2, 1_600_000));
    // Device 1 runs at 2_005_000: 405 us ahead of the reference, in 0x092C.
    assert_eq!(devs[1].u32_at(0x092C), 405_000 | 1 << 31);
    // Its own system time is not overwritten by the write.
    let mut f = frame(&[(Command::Fprd, physical(0x1001, 0x0910), &[0; 8])]);
    chain(&mut devs, &mut f).unwrap();
    assert_eq!(u64_of(&pdus(&mut f)[0].1), 2_005_000);
    // SYNC0 registers are plain storage.
    let mut f = frame(&[
        (Command::Fpwr, physical(0x1000, 0x0981), &[0x03]),
        (
            Command::Fpwr,
            physical(0x1000, 0x0990),
            &123_456_789u64.to_le_bytes(),
        ),
        (
            Command::Fpwr,
            physical(0x1000, 0x09A0),
            &1_000_000u32.to_le_bytes(),
        ),
    ]);
    chain(&mut devs, &mut f).unwrap();
    assert_eq!(devs[0].memory()[0x0981], 0x03);
    assert_eq!(devs[0].u64_at(0x0990), 123_456_789);
    assert_eq!(devs[0].u32_at(0x09A0), 1_000_000);
}

#[test]
fn no_dc_device_keeps_plain_memory() {
    let mut devs = line(1, vec![]);
    address(&mut devs);
    devs[0].set_time(5_000);
    let mut f = frame(&[
        (Command::Bwr, physical(0, 0x0900), &[0; 4]),
        (Command::Fprd, physical(0x1000, 0x0910), &[0; 8]),
    ]);
    chain(&mut devs, &mut f).unwrap();
    let p = pdus(&mut f);
    assert_eq!(u64_of(&p[1].1), 0);
    assert_eq!(devs[0].u32_at(0x0900), 0);
}

// ---------------------------------------------------------------------------------------
// SM mailbox handshake (2.6)

fn sm_block(start: u16, len: u16, control: u8) -> Vec<u8> {
    let mut b = vec![0u8; 8];
    b[0..2].copy_from_slice(&start.to_le_bytes());
    b[2..4].copy_from_slice(&len.to_le_bytes());
    b[4] = control;
    b[6] = 1;
    b
}

fn mailbox_device() -> Vec<Esc> {
    let mut devs = line(1, vec![]);
    address(&mut devs);
    let mut f = frame(&[
        (
            Command::Fpwr,
            physical(0x1000, 0x0800),
            &sm_block(0x1000, 128, 0x26),
        ),
        (
            Command::Fpwr,
            physical(0x1000, 0x0808),
            &sm_block(0x1080, 128, 0x22),
        ),
    ]);
    chain(&mut devs, &mut f).unwrap();
    devs
}

fn status(devs: &mut [Esc], reg: u16) -> u8 {
    let mut f = frame(&[(Command::Fprd, physical(0x1000, reg), &[0])]);
    chain(devs, &mut f).unwrap();
    pdus(&mut f)[0].1[0]
}

#[test]
fn mailbox_full_flags_follow_the_last_byte() {
    let mut devs = mailbox_device();
    assert_eq!(status(&mut devs, 0x0805), 0);
    // A write that stops short of the last byte does not fill the mailbox.
    let mut f = frame(&[(Command::Fpwr, physical(0x1000, 0x1000), &[1; 64])]);
    chain(&mut devs, &mut f).unwrap();
    assert_eq!(status(&mut devs, 0x0805), 0);
    let mut f = frame(&[(Command::Fpwr, physical(0x1000, 0x1000), &[2; 128])]);
    chain(&mut devs, &mut f).unwrap();
    assert_eq!(status(&mut devs, 0x0805), 0x08);
    // Full: the next write is dropped (the buffer is locked).
    let mut f = frame(&[(Command::Fpwr, physical(0x1000, 0x1000), &[3; 128])]);
    chain(&mut devs, &mut f).unwrap();
    let mut buf = [0u8; 128];
    assert_eq!(devs[0].mailbox_receive(0, &mut buf), Some(128));
    assert_eq!(buf, [2; 128]);
    assert_eq!(status(&mut devs, 0x0805), 0);
    assert_eq!(devs[0].mailbox_receive(0, &mut buf), None);
    // The master cannot set status bits itself.
    let mut f = frame(&[(Command::Fpwr, physical(0x1000, 0x080D), &[0x08])]);
    chain(&mut devs, &mut f).unwrap();
    assert_eq!(status(&mut devs, 0x080D), 0);
    // The device answers in SM1: full until the master has read the last byte.
    assert!(devs[0].mailbox_send(1, &[9; 10]));
    assert!(!devs[0].mailbox_send(1, &[8; 10]), "still full");
    assert_eq!(status(&mut devs, 0x080D), 0x08);
    let mut f = frame(&[(Command::Fprd, physical(0x1000, 0x1080), &[0; 64])]);
    chain(&mut devs, &mut f).unwrap();
    assert_eq!(status(&mut devs, 0x080D), 0x08);
    let mut f = frame(&[(Command::Fprd, physical(0x1000, 0x1080), &[0; 128])]);
    chain(&mut devs, &mut f).unwrap();
    let data = pdus(&mut f)[0].1.clone();
    assert_eq!(&data[..10], &[9; 10]);
    assert!(data[10..].iter().all(|b| *b == 0), "zero padded");
    assert_eq!(status(&mut devs, 0x080D), 0);
    // The master cannot write into the read mailbox.
    let mut f = frame(&[(Command::Fpwr, physical(0x1000, 0x1080), &[7; 4])]);
    chain(&mut devs, &mut f).unwrap();
    assert_eq!(&devs[0].memory()[0x1080..0x1084], &[9; 4]);
    // Writing the same configuration again changes nothing; disabling the SM empties it.
    assert!(devs[0].mailbox_send(1, &[1]));
    let mut f = frame(&[(
        Command::Fpwr,
        physical(0x1000, 0x0808),
        &sm_block(0x1080, 128, 0x22),
    )]);
    chain(&mut devs, &mut f).unwrap();
    assert_eq!(status(&mut devs, 0x080D), 0x08);
    let mut f = frame(&[(Command::Fpwr, physical(0x1000, 0x080E), &[0])]);
    chain(&mut devs, &mut f).unwrap();
    let mut f = frame(&[(Command::Fpwr, physical(0x1000, 0x080E), &[1])]);
    chain(&mut devs, &mut f).unwrap();
    assert_eq!(status(&mut devs, 0x080D), 0);
}

/// One FPRD/FPWR to device 0x1000: (wkc, data).
fn access(devs: &mut [Esc], cmd: Command, reg: u16, data: &[u8]) -> (u16, Vec<u8>) {
    let mut f = frame(&[(cmd, physical(0x1000, reg), data)]);
    chain(devs, &mut f).unwrap();
    let p = pdus(&mut f);
    (p[0].0, p[0].1.clone())
}

#[test]
fn a_repeat_request_posts_a_lost_reply_again() {
    let mut devs = mailbox_device();
    let reply: Vec<u8> = (1..=128).collect();
    assert!(devs[0].mailbox_send(1, &reply));
    // The master reads the reply, and the frame carrying it is lost on the way back.
    let (wkc, first) = access(&mut devs, Command::Fprd, 0x1080, &[0; 128]);
    assert_eq!((wkc, &first), (1, &reply));
    assert_eq!(status(&mut devs, 0x080D), 0, "read: empty");
    // ETG.1000.4: toggle the repeat request (activate bit 1), wait for the acknowledge (PDI
    // control bit 1) to follow, read again.
    assert_eq!(status(&mut devs, 0x080F) & 0x02, 0);
    let (wkc, _) = access(&mut devs, Command::Fpwr, 0x080E, &[0x03]);
    assert_eq!(wkc, 1);
    assert_eq!(
        status(&mut devs, 0x080F) & 0x02,
        0x02,
        "repeat acknowledged"
    );
    assert_eq!(
        status(&mut devs, 0x080D),
        0x08,
        "the last reply is posted again"
    );
    let (wkc, again) = access(&mut devs, Command::Fprd, 0x1080, &[0; 128]);
    assert_eq!((wkc, &again), (1, &reply), "identical");
    assert_eq!(devs[0].mailbox_repeats(), 1);
    // Toggling back asks again and is acknowledged again.
    access(&mut devs, Command::Fpwr, 0x080E, &[0x01]);
    assert_eq!(status(&mut devs, 0x080F) & 0x02, 0);
    assert_eq!(access(&mut devs, Command::Fprd, 0x1080, &[0; 128]).1, reply);
    // A write of the activate byte that toggles nothing neither clears nor refills.
    access(&mut devs, Command::Fpwr, 0x080E, &[0x01]);
    assert_eq!(status(&mut devs, 0x080D), 0);
    assert_eq!(devs[0].mailbox_repeats(), 2);
    // The master cannot write the acknowledge itself.
    access(&mut devs, Command::Fpwr, 0x080F, &[0x02]);
    assert_eq!(status(&mut devs, 0x080F) & 0x02, 0);
}

#[test]
fn an_empty_read_mailbox_and_a_full_write_mailbox_refuse_with_wkc_0() {
    let mut devs = mailbox_device();
    // Nothing posted: the read is not executed, the frame keeps its own bytes.
    let (wkc, data) = access(&mut devs, Command::Fprd, 0x1080, &[0xAA; 128]);
    assert_eq!((wkc, data), (0, vec![0xAA; 128]));
    // After a reply has been read, reading again does not give the old reply back.
    assert!(devs[0].mailbox_send(1, &[7; 16]));
    assert_eq!(access(&mut devs, Command::Fprd, 0x1080, &[0; 128]).0, 1);
    let (wkc, data) = access(&mut devs, Command::Fprd, 0x1080, &[0x55; 128]);
    assert_eq!((wkc, data), (0, vec![0x55; 128]));
    // A write that fills the write mailbox counts; the next one while it is full does not,
    // and leaves the first request in place.
    assert_eq!(access(&mut devs, Command::Fpwr, 0x1000, &[1; 128]).0, 1);
    assert_eq!(status(&mut devs, 0x0805), 0x08);
    assert_eq!(access(&mut devs, Command::Fpwr, 0x1000, &[2; 128]).0, 0);
    assert_eq!(&devs[0].memory()[0x1000..0x1080], &[1; 128]);
    assert_eq!(devs[0].mailbox_refusals(), 3);
    // Registers next to the mailboxes are not affected.
    assert_eq!(access(&mut devs, Command::Fprd, 0x080D, &[0]).0, 1);
}

/// Writes SII control + address (6 bytes, as ethercrab does) on device 0x1000.
fn sii_command(devs: &mut [Esc], control: u16, word: u16) -> u16 {
    let c = control.to_le_bytes();
    let w = word.to_le_bytes();
    let (wkc, _) = access(devs, Command::Fpwr, 0x0502, &[c[0], c[1], w[0], w[1], 0, 0]);
    assert_eq!(wkc, 1);
    let (_, status) = access(devs, Command::Fprd, 0x0502, &[0, 0]);
    u16::from_le_bytes([status[0], status[1]])
}

#[test]
fn an_sii_write_needs_write_enable_and_a_reload_loads_the_written_alias() {
    let image = SiiBuilder::new(0x9A, 1, 1, 1).alias(0x0007).build();
    let mut devs = line(1, image);
    address(&mut devs);
    assert_eq!(devs[0].u16_at(0x0012), 0x0007, "loaded at power-up");
    // A write command without the write enable bit: refused with the write-enable error.
    access(&mut devs, Command::Fpwr, 0x0508, &0x1234u16.to_le_bytes());
    let status = sii_command(&mut devs, 0x0200, 4);
    assert_eq!(status & 0x4000, 0x4000, "{status:#06x}");
    assert_eq!(status & 0x8200, 0, "not busy, no command left");
    assert_eq!(devs[0].eeprom()[4], 0x0007);
    assert_eq!(devs[0].sii_write_refusals(), 1);
    // The next write of the register clears the error.
    assert_eq!(sii_command(&mut devs, 0x0000, 0) & 0x7800, 0);
    // With write enable (bit 0) in the same write: stored. The alias needs its checksum too.
    assert_eq!(sii_command(&mut devs, 0x0201, 4) & 0x7800, 0);
    assert_eq!(devs[0].eeprom()[4], 0x1234);
    assert_eq!(devs[0].u16_at(0x0012), 0x0007, "0x0012 waits for a reload");
    // A reload with the old checksum fails and keeps the alias.
    assert_eq!(sii_command(&mut devs, 0x0400, 0) & 0x0800, 0x0800);
    assert_eq!(devs[0].u16_at(0x0012), 0x0007);
    let mut head = Vec::new();
    for w in &devs[0].eeprom()[..7] {
        head.extend_from_slice(&w.to_le_bytes());
    }
    access(
        &mut devs,
        Command::Fpwr,
        0x0508,
        &u16::from(sii::crc8(&head)).to_le_bytes(),
    );
    assert_eq!(sii_command(&mut devs, 0x0201, 7) & 0x7800, 0);
    assert_eq!(sii_command(&mut devs, 0x0400, 0) & 0x7800, 0);
    assert_eq!(devs[0].u16_at(0x0012), 0x1234, "reloaded");
    // Read back through the SII like any word.
    let status = sii_command(&mut devs, 0x0100, 4);
    assert_eq!(status & 0x7800, 0);
    assert_eq!(
        access(&mut devs, Command::Fprd, 0x0508, &[0, 0]).1,
        vec![0x34, 0x12]
    );
    // INIT keeps it.
    access(&mut devs, Command::Fpwr, 0x0120, &[2, 0]);
    access(&mut devs, Command::Fpwr, 0x0120, &[1, 0]);
    assert_eq!(devs[0].u16_at(0x0012), 0x1234);
    // Two commands at once, or an address past the EEPROM: command error.
    assert_eq!(sii_command(&mut devs, 0x0300, 0) & 0x2000, 0x2000);
    assert_eq!(sii_command(&mut devs, 0x0201, 0xF000) & 0x2000, 0x2000);
}

#[test]
fn init_leaves_an_error_without_acknowledge_and_boot_is_not_supported() {
    let mut devs = line(1, vec![]);
    address(&mut devs);
    access(&mut devs, Command::Fpwr, 0x0120, &[2, 0]);
    // BOOT: no bootstrap mailbox, 0x0013.
    access(&mut devs, Command::Fpwr, 0x0120, &[3, 0]);
    assert_eq!(devs[0].al_status(), 0x0012);
    assert_eq!(devs[0].al_status_code(), 0x0013);
    // SAFE-OP without the acknowledge is ignored while the error is set ...
    access(&mut devs, Command::Fpwr, 0x0120, &[4, 0]);
    assert_eq!(devs[0].al_status(), 0x0012);
    // ... INIT is taken and clears it.
    access(&mut devs, Command::Fpwr, 0x0120, &[1, 0]);
    assert_eq!(devs[0].al_status(), 0x0001);
    assert_eq!(devs[0].al_status_code(), 0);
    // A state that does not exist: 0x0012.
    access(&mut devs, Command::Fpwr, 0x0120, &[5, 0]);
    assert_eq!(devs[0].al_status(), 0x0011);
    assert_eq!(devs[0].al_status_code(), 0x0012);
    assert_eq!(devs[0].al_refusals(), 2);
}

// ---------------------------------------------------------------------------------------
// SDO server (2.6)

/// A small dictionary: 0x2000 u8 rw, 0x2001 u32 ro, 0x2002 a 20-byte string, 0x2003 a
/// 300-byte domain.
struct Od {
    byte: u8,
    long: Vec<u8>,
}

impl ObjectDictionary for Od {
    fn read(&self, index: u16, sub: u8, out: &mut [u8]) -> Result<usize, SdoAbort> {
        let v: &[u8] = match (index, sub) {
            (0x2000, 0) => &[self.byte],
            (0x2001, 0) => &[1, 2, 3, 4],
            (0x2002, 0) => b"twenty bytes of text",
            (0x2003, 0) => &self.long,
            (0x2000..=0x2003, _) => return Err(SdoAbort::NoSubIndex),
            _ => return Err(SdoAbort::NoObject),
        };
        out[..v.len()].copy_from_slice(v);
        Ok(v.len())
    }

    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoAbort> {
        match (index, sub) {
            (0x2000, 0) if data.len() == 1 => {
                self.byte = data[0];
                Ok(())
            }
            (0x2000, 0) => Err(SdoAbort::LengthTooHigh),
            (0x2001..=0x2003, 0) => Err(SdoAbort::ReadOnly),
            _ => Err(SdoAbort::NoObject),
        }
    }
}

fn od() -> Od {
    Od {
        byte: 5,
        long: (0..300).map(|i| i as u8).collect(),
    }
}

/// A CoE SDO request: mailbox header (length 10, counter), CoE header (service 2), SDO bytes.
fn sdo(counter: u8, cmd: u8, index: u16, sub: u8, data: [u8; 4]) -> Vec<u8> {
    let mut r = vec![0u8; 128];
    r[0] = 10;
    r[5] = 0x03 | counter << 4;
    r[7] = 0x20;
    r[8] = cmd;
    r[9..11].copy_from_slice(&index.to_le_bytes());
    r[11] = sub;
    r[12..16].copy_from_slice(&data);
    r
}

fn ask(server: &mut SdoServer, od: &mut Od, req: &[u8]) -> Option<Vec<u8>> {
    let mut resp = vec![0u8; 128];
    server
        .handle(req, od, &mut resp)
        .map(|n| resp[..n].to_vec())
}

fn abort_code(r: &[u8]) -> u32 {
    assert_eq!(r[8], 0x80);
    u32::from_le_bytes(r[12..16].try_into().unwrap())
}

#[test]
fn sdo_expedited_upload_and_download() {
    let (mut s, mut o) = (SdoServer::new(), od());
    let r = ask(&mut s, &mut o, &sdo(3, 0x40, 0x2000, 0, [0; 4])).unwrap();
    // Length 10, CoE counter echoed, SDO response service, 0x4F = expedited 1 byte.
    assert_eq!(
        &r[..12],
        &[10, 0, 0, 0, 0, 0x33, 0x00, 0x30, 0x4F, 0x00, 0x20, 0]
    );
    assert_eq!(r[12], 5);
    let r = ask(&mut s, &mut o, &sdo(4, 0x40, 0x2001, 0, [0; 4])).unwrap();
    assert_eq!(r[8], 0x43);
    assert_eq!(&r[12..16], &[1, 2, 3, 4]);
    // Download 1 byte: 0x2F.
    let r = ask(&mut s, &mut o, &sdo(5, 0x2F, 0x2000, 0, [42, 0, 0, 0])).unwrap();
    assert_eq!(r[8], 0x60);
    assert_eq!(o.byte, 42);
    // 2 bytes where 1 is expected: the dictionary's abort.
    let r = ask(&mut s, &mut o, &sdo(6, 0x2B, 0x2000, 0, [1, 2, 0, 0])).unwrap();
    assert_eq!(abort_code(&r), 0x0607_0012);
    assert_eq!(r[7] >> 4, 2, "aborts go out as SDO request service");
    let r = ask(&mut s, &mut o, &sdo(7, 0x23, 0x2001, 0, [0; 4])).unwrap();
    assert_eq!(abort_code(&r), 0x0601_0002);
    let r = ask(&mut s, &mut o, &sdo(1, 0x40, 0x3000, 0, [0; 4])).unwrap();
    assert_eq!(abort_code(&r), 0x0602_0000);
    let r = ask(&mut s, &mut o, &sdo(1, 0x40, 0x2000, 3, [0; 4])).unwrap();
    assert_eq!(abort_code(&r), 0x0609_0011);
    // Complete access is refused; an unknown command too.
    let r = ask(&mut s, &mut o, &sdo(1, 0x50, 0x2000, 0, [0; 4])).unwrap();
    assert_eq!(abort_code(&r), 0x0601_0004);
    let r = ask(&mut s, &mut o, &sdo(1, 0xC0, 0x2000, 0, [0; 4])).unwrap();
    assert_eq!(abort_code(&r), 0x0504_0001);
    let st = s.stats();
    assert_eq!((st.requests, st.responses, st.aborts), (9, 9, 6));
}

#[test]
fn sdo_normal_and_segmented_upload() {
    let (mut s, mut o) = (SdoServer::new(), od());
    // 20 bytes fit one 128-byte mailbox: normal upload, size then data.
    let r = ask(&mut s, &mut o, &sdo(1, 0x40, 0x2002, 0, [0; 4])).unwrap();
    assert_eq!(u16::from_le_bytes([r[0], r[1]]), 10 + 20);
    assert_eq!(r[8], 0x41);
    assert_eq!(u32::from_le_bytes(r[12..16].try_into().unwrap()), 20);
    assert_eq!(&r[16..36], b"twenty bytes of text");
    // 300 bytes: the initiate response carries only the size.
    let r = ask(&mut s, &mut o, &sdo(2, 0x40, 0x2003, 0, [0; 4])).unwrap();
    assert_eq!(u16::from_le_bytes([r[0], r[1]]), 10);
    assert_eq!(u32::from_le_bytes(r[12..16].try_into().unwrap()), 300);
    let mut got = Vec::new();
    let mut toggle = 0u8;
    loop {
        let mut req = sdo(3, 0x60 | toggle << 4, 0, 0, [0; 4]);
        req[9..16].fill(0);
        let r = ask(&mut s, &mut o, &req).unwrap();
        let len = usize::from(u16::from_le_bytes([r[0], r[1]]));
        let cmd = r[8];
        assert_eq!(cmd >> 5, 0, "upload segment response");
        assert_eq!((cmd >> 4) & 1, toggle);
        let n = len - 3 - usize::from((cmd >> 1) & 7);
        got.extend_from_slice(&r[9..9 + n]);
        if cmd & 1 != 0 {
            break;
        }
        toggle ^= 1;
        assert!(got.len() < MAX_OBJECT_LEN);
    }
    assert_eq!(got, o.long);
    // A wrong toggle aborts the transfer.
    ask(&mut s, &mut o, &sdo(2, 0x40, 0x2003, 0, [0; 4])).unwrap();
    let r = ask(&mut s, &mut o, &sdo(3, 0x70, 0, 0, [0; 4])).unwrap();
    assert_eq!(abort_code(&r), 0x0503_0000);
    // No transfer in progress.
    let r = ask(&mut s, &mut o, &sdo(3, 0x60, 0, 0, [0; 4])).unwrap();
    assert_eq!(abort_code(&r), 0x0504_0001);
}

#[test]
fn sdo_short_garbage_and_other_services_are_counted() {
    let (mut s, mut o) = (SdoServer::new(), od());
    assert!(ask(&mut s, &mut o, &[1, 2, 3]).is_none());
    let mut long = sdo(1, 0x40, 0x2000, 0, [0; 4]);
    long[0] = 200; // past the mailbox
    assert!(ask(&mut s, &mut o, &long).is_none());
    let mut eoe = sdo(1, 0x40, 0x2000, 0, [0; 4]);
    eoe[5] = 0x12; // EoE
    assert!(ask(&mut s, &mut o, &eoe).is_none());
    // SDO information with an opcode that is none of its services: an SDO Info Error.
    let mut info = sdo(1, 0x40, 0x2000, 0, [0; 4]);
    info[7] = 0x80;
    let r = ask(&mut s, &mut o, &info).unwrap();
    assert_eq!((r[7] >> 4, r[8]), (8, 0x07));
    assert_eq!(
        u32::from_le_bytes(r[12..16].try_into().unwrap()),
        0x0504_0001
    );
    // The master's abort ends a transfer silently.
    assert!(ask(&mut s, &mut o, &sdo(1, 0x80, 0x2000, 0, [0; 4])).is_none());
    let st = s.stats();
    assert_eq!((st.malformed, st.unsupported, st.responses), (2, 1, 1));
    assert_eq!(st.info_requests, 1);
}
