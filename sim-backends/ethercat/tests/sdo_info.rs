#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]
//! CoE SDO Information (`docs/protocols/ethercat.md` §3.10): golden request/response pairs of
//! each service against the emulated drive, a walk over its whole dictionary, and the
//! fragmentation of an answer longer than the mailbox.

use tandem_ethercat_emulator::mailbox::{EntryInfo, ObjectInfo, access, object_code};
use tandem_ethercat_emulator::{
    Command, EcatFrame, EmulatedChain, FrameBuilder, ObjectDictionary, SdoAbort, SdoServer,
    physical,
};
use tandem_hal::MonoTime;

const DST: [u8; 6] = [0xFF; 6];
const SRC: [u8; 6] = [0x10; 6];

/// One APWR/APRD to the first drive (position 0): (wkc, data).
fn ap(chain: &mut EmulatedChain, cmd: Command, reg: u16, data: &[u8]) -> (u16, Vec<u8>) {
    let mut buf = vec![0u8; 1514];
    let mut b = FrameBuilder::new(&mut buf, DST, SRC).unwrap();
    b.push(cmd, 0, physical(0, reg), data).unwrap();
    let n = b.finish();
    buf.truncate(n.max(60));
    assert!(chain.process(&mut buf, MonoTime::ZERO));
    let mut f = EcatFrame::parse(&mut buf).unwrap();
    let p = f.pdus().next().unwrap();
    (p.wkc(), p.data().to_vec())
}

fn sm_block(start: u16, len: u16, control: u8) -> Vec<u8> {
    let mut b = vec![0u8; 8];
    b[0..2].copy_from_slice(&start.to_le_bytes());
    b[2..4].copy_from_slice(&len.to_le_bytes());
    b[4] = control;
    b[6] = 1;
    b
}

/// One drive with its mailbox sync managers configured as the SII says.
fn drive() -> EmulatedChain {
    let mut chain = EmulatedChain::csv_drives(1);
    ap(
        &mut chain,
        Command::Apwr,
        0x0800,
        &sm_block(0x1000, 128, 0x26),
    );
    ap(
        &mut chain,
        Command::Apwr,
        0x0808,
        &sm_block(0x1080, 128, 0x22),
    );
    chain
}

/// Sends `request` (a whole mailbox message) and reads every message that comes back until
/// the last fragment; returns each message cut to its mailbox length.
fn exchange(chain: &mut EmulatedChain, request: &[u8]) -> Vec<Vec<u8>> {
    let mut padded = request.to_vec();
    padded.resize(128, 0);
    assert_eq!(ap(chain, Command::Apwr, 0x1000, &padded).0, 1);
    let mut out = Vec::new();
    loop {
        assert_eq!(
            ap(chain, Command::Aprd, 0x080D, &[0]).1[0] & 0x08,
            0x08,
            "reply posted"
        );
        let (wkc, m) = ap(chain, Command::Aprd, 0x1080, &[0; 128]);
        assert_eq!(wkc, 1);
        let len = usize::from(u16::from_le_bytes([m[0], m[1]]));
        let m = m[..6 + len].to_vec();
        let incomplete = m[8] & 0x80 != 0;
        out.push(m);
        if !incomplete {
            return out;
        }
    }
}

/// An SDO Information request: mailbox header (counter 1), CoE header (service 8), opcode,
/// reserved, fragments left 0, data.
fn info(opcode: u8, data: &[u8]) -> Vec<u8> {
    let len = (2 + 4 + data.len()) as u16;
    let mut m = vec![
        len as u8,
        (len >> 8) as u8,
        0,
        0,
        0,
        0x13,
        0x00,
        0x80,
        opcode,
        0,
        0,
        0,
    ];
    m.extend_from_slice(data);
    m
}

fn golden(name: &[u8], head: &[u8]) -> Vec<u8> {
    let mut v = head.to_vec();
    v.extend_from_slice(name);
    v
}

#[test]
fn golden_bytes_of_each_service() {
    let mut chain = drive();
    // Get OD List, list type 0: the five counts (all, RxPDO, TxPDO, backup, settings).
    assert_eq!(
        exchange(&mut chain, &info(0x01, &[0x00, 0x00])),
        vec![vec![
            18, 0, 0, 0, 0, 0x13, 0x00, 0x80, 0x02, 0, 0, 0, 0x00, 0x00, 21, 0, 3, 0, 6, 0, 0, 0,
            0, 0
        ]]
    );
    // Get OD List, list type 2: the RxPDO-mappable objects.
    assert_eq!(
        exchange(&mut chain, &info(0x01, &[0x02, 0x00])),
        vec![vec![
            14, 0, 0, 0, 0, 0x13, 0x00, 0x80, 0x02, 0, 0, 0, 0x02, 0x00, 0x40, 0x60, 0x60, 0x60,
            0xFF, 0x60
        ]]
    );
    // Get Object Description 0x6041: UNSIGNED16 (0x0006), max sub 0, VAR (7), the name.
    assert_eq!(
        exchange(&mut chain, &info(0x03, &[0x41, 0x60])),
        vec![golden(
            b"Statusword",
            &[
                22, 0, 0, 0, 0, 0x13, 0x00, 0x80, 0x04, 0, 0, 0, 0x41, 0x60, 0x06, 0x00, 0, 7
            ]
        )]
    );
    // Get Entry Description 0x1018:1: value info 0, UNSIGNED32, 32 bits, read in every state.
    assert_eq!(
        exchange(&mut chain, &info(0x05, &[0x18, 0x10, 0x01, 0x00])),
        vec![golden(
            b"Vendor ID",
            &[
                25, 0, 0, 0, 0, 0x13, 0x00, 0x80, 0x06, 0, 0, 0, 0x18, 0x10, 0x01, 0x00, 0x07,
                0x00, 0x20, 0x00, 0x07, 0x00
            ]
        )]
    );
    // An unknown object: SDO Info Error with abort code 0x06020000.
    assert_eq!(
        exchange(&mut chain, &info(0x03, &[0x00, 0x20])),
        vec![vec![
            10, 0, 0, 0, 0, 0x13, 0x00, 0x80, 0x07, 0, 0, 0, 0x00, 0x00, 0x02, 0x06
        ]]
    );
    // An unknown entry of a known object: 0x06090011.
    assert_eq!(
        exchange(&mut chain, &info(0x05, &[0x18, 0x10, 0x05, 0x00]))[0][12..],
        [0x11, 0x00, 0x09, 0x06]
    );
    let stats = chain.drive(0).unwrap().stats().mailbox;
    assert_eq!(stats.info_requests, 6);
    assert_eq!(stats.unsupported, 0);
}

#[test]
fn every_listed_object_and_entry_is_described_and_reads_as_described() {
    let mut chain = drive();
    let list = exchange(&mut chain, &info(0x01, &[0x01, 0x00]));
    assert_eq!(list.len(), 1);
    let m = &list[0];
    assert_eq!(&m[8..14], &[0x02, 0, 0, 0, 0x01, 0x00]);
    let indices: Vec<u16> = m[14..]
        .chunks(2)
        .map(|c| u16::from_le_bytes([c[0], c[1]]))
        .collect();
    assert_eq!(indices.len(), 21);
    assert!(indices.windows(2).all(|w| w[0] < w[1]), "ascending");
    let mut entries = 0;
    for index in indices {
        let [i0, i1] = index.to_le_bytes();
        let d = &exchange(&mut chain, &info(0x03, &[i0, i1]))[0];
        assert_eq!(d[8], 0x04, "{index:#06x}: object description");
        assert_eq!(&d[12..14], &[i0, i1]);
        let max_sub = d[16];
        let code = d[17];
        assert!(matches!(code, 7..=9), "{index:#06x}");
        assert!(!d[18..].is_empty(), "{index:#06x} has a name");
        for sub in 0..=max_sub {
            let e = &exchange(&mut chain, &info(0x05, &[i0, i1, sub, 0]))[0];
            assert_eq!(e[8], 0x06, "{index:#06x}:{sub}");
            assert_eq!(&e[12..15], &[i0, i1, sub]);
            let bits = u16::from_le_bytes([e[18], e[19]]);
            let access = u16::from_le_bytes([e[20], e[21]]);
            assert_eq!(access & 0x0007, 0x0007, "readable in every state");
            assert!(!e[22..].is_empty(), "{index:#06x}:{sub} has a name");
            // An upload of the entry gives as many bytes as the description says.
            let up = sdo_upload(&mut chain, index, sub);
            assert_eq!(up * 8, usize::from(bits), "{index:#06x}:{sub}");
            entries += 1;
        }
        // One past the last entry does not exist.
        let e = &exchange(&mut chain, &info(0x05, &[i0, i1, max_sub + 1, 0]))[0];
        assert_eq!(e[8], 0x07, "{index:#06x}:{}", max_sub + 1);
    }
    assert!(entries > 40, "{entries}");
}

/// An SDO upload of `index:sub`; returns the value's length, bytes.
fn sdo_upload(chain: &mut EmulatedChain, index: u16, sub: u8) -> usize {
    let [i0, i1] = index.to_le_bytes();
    let req = [
        10, 0, 0, 0, 0, 0x13, 0x00, 0x20, 0x40, i0, i1, sub, 0, 0, 0, 0,
    ];
    let r = &exchange(chain, &req)[0];
    assert_eq!(
        r[7] >> 4,
        3,
        "{index:#06x}:{sub}: SDO response, not an abort"
    );
    match r[8] {
        c if c & 0x03 == 0x03 => 4 - usize::from((c >> 2) & 0x03),
        0x41 => u32::from_le_bytes([r[12], r[13], r[14], r[15]]) as usize,
        c => panic!("{index:#06x}:{sub}: command {c:#04x}"),
    }
}

/// A dictionary of 100 UNSIGNED8 objects at 0x2000.., for an OD list that needs fragments.
struct Wide;

impl ObjectDictionary for Wide {
    fn read(&self, _: u16, _: u8, _: &mut [u8]) -> Result<usize, SdoAbort> {
        Err(SdoAbort::NoObject)
    }
    fn write(&mut self, _: u16, _: u8, _: &[u8]) -> Result<(), SdoAbort> {
        Err(SdoAbort::NoObject)
    }
    fn object_list(&self, out: &mut [u16]) -> usize {
        for (k, slot) in out.iter_mut().take(100).enumerate() {
            *slot = 0x2000 + k as u16;
        }
        100
    }
    fn object_info(&self, index: u16) -> Option<ObjectInfo> {
        (0x2000..0x2064).contains(&index).then_some(ObjectInfo {
            data_type: 0x0005,
            max_sub: 0,
            object_code: object_code::VAR,
            name: "wide",
        })
    }
    fn entry_info(&self, index: u16, sub: u8) -> Option<EntryInfo> {
        (self.object_info(index).is_some() && sub == 0).then_some(EntryInfo {
            data_type: 0x0005,
            bit_len: 8,
            access: access::READ,
            name: "wide",
        })
    }
}

#[test]
fn an_od_list_longer_than_the_mailbox_comes_in_fragments() {
    let mut server = SdoServer::new();
    let mut od = Wide;
    let mut request = info(0x01, &[0x01, 0x00]);
    request.resize(128, 0);
    let mut response = vec![0u8; 128];
    // 2 + 200 bytes of list; 116 fit one 128-byte mailbox after the three headers.
    let n = server.handle(&request, &mut od, &mut response).unwrap();
    assert_eq!(n, 128);
    assert_eq!(
        &response[..12],
        &[122, 0, 0, 0, 0, 0x13, 0x00, 0x80, 0x82, 0, 1, 0]
    );
    let mut list = response[12..n].to_vec();
    assert!(server.fragment_pending());
    let mut response = vec![0u8; 128];
    let n = server.next_fragment(&mut response).unwrap();
    assert_eq!(n, 12 + 86);
    // The last fragment: no incomplete bit, none left, the next mailbox counter.
    assert_eq!(
        &response[..12],
        &[92, 0, 0, 0, 0, 0x23, 0x00, 0x80, 0x02, 0, 0, 0]
    );
    list.extend_from_slice(&response[12..n]);
    assert!(!server.fragment_pending());
    assert_eq!(server.next_fragment(&mut response), None);
    assert_eq!(&list[..2], &[0x01, 0x00]);
    let indices: Vec<u16> = list[2..]
        .chunks(2)
        .map(|c| u16::from_le_bytes([c[0], c[1]]))
        .collect();
    assert_eq!(indices, (0x2000..0x2064).collect::<Vec<u16>>());
    assert_eq!(server.stats().info_fragments, 1);
    // A new request drops what was left of an earlier answer.
    server.handle(&request, &mut od, &mut response).unwrap();
    assert!(server.fragment_pending());
    let mut small = info(0x03, &[0x00, 0x20]);
    small.resize(128, 0);
    server.handle(&small, &mut od, &mut response).unwrap();
    assert!(!server.fragment_pending());
}
