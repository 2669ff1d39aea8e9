//! The drive emulator on its own, driven frame by frame with the SDO client and hand-made
//! NMT, SYNC and PDO frames: boot-up, heartbeat, the SDO server (expedited, segmented, every
//! abort it gives), PDO remapping, the CSV cycle, quick stop, faults and EMCY, bad input.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use core::time::Duration;

use tandem_canopen::pdo::{PdoConfig, PdoDirection, mapping_entry};
use tandem_canopen::{
    CanFrame, Emcy, NmtCommand, NmtState, NodeId, SdoAbortCode, SdoClient, SdoError, SdoOutcome,
};
use tandem_canopen_emulator::{
    ConnectionFault, DriveEmulatorConfig, DriveNode, USER_DATA, USER_DATA_MAX,
};
use tandem_cia402::{CsvRxPdo, DriveState};
use tandem_hal::MonoTime;

const ID: u8 = 4;

fn t(ms: u64) -> MonoTime {
    MonoTime::ZERO + Duration::from_millis(ms)
}

struct Bench {
    node: DriveNode,
    client: SdoClient,
    now: u64,
    /// Everything the node sent that the SDO helper did not consume.
    seen: Vec<CanFrame>,
}

impl Bench {
    fn new() -> Self {
        let mut node = DriveNode::new(DriveEmulatorConfig::new(ID)).unwrap();
        let mut seen = Vec::new();
        node.step_with(&[], t(0), &mut |f| seen.push(f));
        Bench {
            node,
            client: SdoClient::new(NodeId::new(ID).unwrap(), Duration::from_millis(50)),
            now: 0,
            seen,
        }
    }

    /// One step 1 ms later with `frames`; returns what the node sent.
    fn step(&mut self, frames: &[CanFrame]) -> Vec<CanFrame> {
        self.now += 1;
        let mut out = Vec::new();
        self.node
            .step_with(frames, t(self.now), &mut |f| out.push(f));
        out
    }

    fn transfer(&mut self, first: CanFrame) -> Result<SdoOutcome, SdoError> {
        let mut request = Some(first);
        for _ in 0..200 {
            let frames: Vec<CanFrame> = request.take().into_iter().collect();
            let out = self.step(&frames);
            for f in out {
                let step = self.client.handle(&f, t(self.now));
                if step.send.is_none() && step.done.is_none() {
                    self.seen.push(f);
                }
                if let Some(done) = step.done {
                    return done;
                }
                request = step.send;
            }
            let step = self.client.poll(t(self.now));
            if let Some(done) = step.done {
                return done;
            }
        }
        panic!("SDO transfer never ended");
    }

    fn read(&mut self, index: u16, sub: u8) -> Result<Vec<u8>, SdoError> {
        let req = self.client.upload(index, sub, t(self.now)).unwrap();
        self.transfer(req).map(|o| o.data().to_vec())
    }

    fn read_u32(&mut self, index: u16, sub: u8) -> u32 {
        let data = self.read(index, sub).unwrap();
        let mut b = [0u8; 4];
        b[..data.len()].copy_from_slice(&data);
        u32::from_le_bytes(b)
    }

    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoError> {
        let req = self.client.download(index, sub, data, t(self.now)).unwrap();
        self.transfer(req).map(|_| ())
    }

    fn abort_of(&mut self, r: Result<(), SdoError>) -> SdoAbortCode {
        r.unwrap_err().abort_code().unwrap()
    }

    fn nmt(&mut self, cmd: NmtCommand) -> Vec<CanFrame> {
        self.step(&[cmd.frame(Some(NodeId::new(ID).unwrap()))])
    }

    /// The CSV mapping of the base driver: RPDO1 {0x6040, 0x60FF}, TPDO1 {0x6041, 0x606C},
    /// TPDO2 {0x6064, 0x603F}, all on every SYNC; CSV mode; operational.
    fn configure_csv(&mut self) {
        let n = NodeId::new(ID).unwrap();
        let pdos = [
            PdoConfig::new(
                PdoDirection::Receive,
                1,
                n,
                1,
                &[mapping_entry(0x6040, 0, 16), mapping_entry(0x60FF, 0, 32)],
            )
            .unwrap(),
            PdoConfig::new(
                PdoDirection::Transmit,
                1,
                n,
                1,
                &[mapping_entry(0x6041, 0, 16), mapping_entry(0x606C, 0, 32)],
            )
            .unwrap(),
            PdoConfig::new(
                PdoDirection::Transmit,
                2,
                n,
                1,
                &[mapping_entry(0x6064, 0, 32), mapping_entry(0x603F, 0, 16)],
            )
            .unwrap(),
        ];
        for pdo in pdos {
            for w in pdo.remap_writes() {
                self.write(w.index, w.sub, w.data())
                    .unwrap_or_else(|e| panic!("{w:?}: {e}"));
            }
        }
        self.write(0x6060, 0, &[9]).unwrap();
        self.nmt(NmtCommand::Start);
        assert_eq!(self.node.nmt_state(), Some(NmtState::Operational));
    }

    /// One cycle as the master runs it: RPDO1 then SYNC; returns the TPDOs.
    fn cycle(&mut self, controlword: u16, target: i32) -> Vec<CanFrame> {
        let mut data = [0u8; 6];
        CsvRxPdo {
            controlword,
            target_velocity: target,
        }
        .encode(&mut data)
        .unwrap();
        let rpdo = CanFrame::new(0x200 + u16::from(ID), &data).unwrap();
        let sync = CanFrame::new(0x080, &[]).unwrap();
        self.step(&[rpdo, sync])
    }
}

fn tpdo1(frames: &[CanFrame]) -> (u16, i32) {
    let f = frames
        .iter()
        .find(|f| f.id() == 0x180 + u16::from(ID))
        .expect("TPDO1");
    let d = f.data();
    assert_eq!(d.len(), 6);
    (
        u16::from_le_bytes([d[0], d[1]]),
        i32::from_le_bytes([d[2], d[3], d[4], d[5]]),
    )
}

#[test]
fn boots_up_then_answers_expedited_and_segmented_uploads() {
    let mut b = Bench::new();
    assert_eq!(b.seen, [CanFrame::new(0x704, &[0x00]).unwrap()]);
    assert_eq!(b.node.nmt_state(), Some(NmtState::PreOperational));
    assert_eq!(b.read_u32(0x1000, 0), 0x0002_0192);
    assert_eq!(b.read_u32(0x1018, 0), 4);
    assert_eq!(b.read_u32(0x1018, 2), 0x402);
    assert_eq!(b.read_u32(0x1018, 4), u32::from(ID));
    assert_eq!(b.read_u32(0x1014, 0), 0x84);
    assert_eq!(b.read_u32(0x6502, 0), 1 << 8);
    // 0x1008 is longer than 4 bytes: a segmented upload.
    let name = b.read(0x1008, 0).unwrap();
    assert_eq!(name, b"tandem CiA 402 drive emulator");
    assert!(b.client.stats().completed >= 7);
}

#[test]
fn golden_frames_of_the_sdo_server() {
    let mut b = Bench::new();
    let req = |d: [u8; 8]| CanFrame::with_data8(0x604, d).unwrap();
    let resp = |d: [u8; 8]| CanFrame::with_data8(0x584, d).unwrap();
    // Expedited upload of the 2-byte heartbeat time: 0x4B.
    let out = b.step(&[req([0x40, 0x17, 0x10, 0x00, 0, 0, 0, 0])]);
    assert_eq!(out, [resp([0x4B, 0x17, 0x10, 0x00, 0, 0, 0, 0])]);
    // Expedited download of 2 bytes (0x2B) -> 0x60.
    let out = b.step(&[req([0x2B, 0x17, 0x10, 0x00, 0x64, 0x00, 0, 0])]);
    assert_eq!(out, [resp([0x60, 0x17, 0x10, 0x00, 0, 0, 0, 0])]);
    assert_eq!(b.node.heartbeat_ms(), 100);
    // Size not indicated (0x22): the object's own length.
    let out = b.step(&[req([0x22, 0x17, 0x10, 0x00, 0x32, 0x00, 0xFF, 0xFF])]);
    assert_eq!(out, [resp([0x60, 0x17, 0x10, 0x00, 0, 0, 0, 0])]);
    assert_eq!(b.node.heartbeat_ms(), 50);
    // 1-byte upload: 0x4F.
    let out = b.step(&[req([0x40, 0x01, 0x10, 0x00, 0, 0, 0, 0])]);
    assert_eq!(out, [resp([0x4F, 0x01, 0x10, 0x00, 0, 0, 0, 0])]);
    // Segmented upload of "emulated" (8 bytes): 0x41 size 8, then 0x00 + 7, then 0x1D + 1.
    let out = b.step(&[req([0x40, 0x09, 0x10, 0x00, 0, 0, 0, 0])]);
    assert_eq!(out, [resp([0x41, 0x09, 0x10, 0x00, 8, 0, 0, 0])]);
    let out = b.step(&[req([0x60, 0, 0, 0, 0, 0, 0, 0])]);
    assert_eq!(
        out,
        [resp([0x00, b'e', b'm', b'u', b'l', b'a', b't', b'e'])]
    );
    let out = b.step(&[req([0x70, 0, 0, 0, 0, 0, 0, 0])]);
    assert_eq!(out, [resp([0x1D, b'd', 0, 0, 0, 0, 0, 0])]);
    // A repeated toggle is aborted: 0x05030000.
    b.step(&[req([0x40, 0x09, 0x10, 0x00, 0, 0, 0, 0])]);
    b.step(&[req([0x60, 0, 0, 0, 0, 0, 0, 0])]);
    let out = b.step(&[req([0x60, 0, 0, 0, 0, 0, 0, 0])]);
    assert_eq!(
        out,
        [resp([0x80, 0x09, 0x10, 0x00, 0x00, 0x00, 0x03, 0x05])]
    );
    // A segment with no transfer: bad command, multiplexer 0.
    let out = b.step(&[req([0x60, 0, 0, 0, 0, 0, 0, 0])]);
    assert_eq!(out, [resp([0x80, 0, 0, 0, 0x01, 0x00, 0x04, 0x05])]);
    // Block upload (0xA0) is not supported: bad command.
    let out = b.step(&[req([0xA0, 0x08, 0x10, 0x00, 0, 0, 0, 0])]);
    assert_eq!(
        out,
        [resp([0x80, 0x08, 0x10, 0x00, 0x01, 0x00, 0x04, 0x05])]
    );
    // The client's abort gets no answer.
    let out = b.step(&[req([0x80, 0x08, 0x10, 0x00, 0, 0, 0, 0x08])]);
    assert_eq!(out, []);
}

#[test]
fn segmented_download_round_trips_through_the_user_domain() {
    let mut b = Bench::new();
    let data: Vec<u8> = (0..40).collect();
    b.write(USER_DATA, 0, &data).unwrap();
    assert_eq!(b.read(USER_DATA, 0).unwrap(), data);
    // Short values are expedited both ways.
    b.write(USER_DATA, 0, &[1, 2, 3]).unwrap();
    assert_eq!(b.read(USER_DATA, 0).unwrap(), [1, 2, 3]);
    let too_long = vec![0u8; USER_DATA_MAX + 1];
    let r = b.write(USER_DATA, 0, &too_long);
    assert_eq!(b.abort_of(r), SdoAbortCode::LengthTooHigh);
}

#[test]
fn aborts_name_what_is_wrong() {
    let mut b = Bench::new();
    let cases: [(u16, u8, &[u8], SdoAbortCode); 12] = [
        (0x5555, 0, &[1], SdoAbortCode::NoObject),
        (0x1018, 9, &[1, 0, 0, 0], SdoAbortCode::NoSubIndex),
        (0x6041, 0, &[0, 0], SdoAbortCode::ReadOnly),
        (0x1008, 0, b"renamed drive", SdoAbortCode::ReadOnly),
        (0x1017, 0, &[1, 0, 0, 0], SdoAbortCode::LengthTooHigh),
        (0x60FF, 0, &[1, 0], SdoAbortCode::LengthTooLow),
        (0x6060, 0, &[3], SdoAbortCode::InvalidValue),
        (0x6085, 0, &[0, 0, 0, 0], SdoAbortCode::ValueTooLow),
        // The mapping of a valid PDO cannot change.
        (0x1600, 0, &[0], SdoAbortCode::CannotStoreDeviceState),
        // The id of a valid PDO cannot change.
        (0x1400, 1, &[0x05, 0x03, 0, 0], SdoAbortCode::InvalidValue),
        // Transmission types 241..=251 are reserved.
        (0x1800, 2, &[245], SdoAbortCode::InvalidValue),
        (0x1800, 4, &[0], SdoAbortCode::NoSubIndex),
    ];
    for (index, sub, data, code) in cases {
        let r = b.write(index, sub, data);
        assert_eq!(b.abort_of(r), code, "{index:04X}:{sub:02X}");
    }
    assert_eq!(
        b.read(0x5555, 0).unwrap_err().abort_code(),
        Some(SdoAbortCode::NoObject)
    );
    assert_eq!(
        b.read(0x1A00, 9).unwrap_err().abort_code(),
        Some(SdoAbortCode::NoSubIndex)
    );

    // Mapping rules once the PDO is invalid.
    b.write(0x1800, 1, &0x8000_0184u32.to_le_bytes()).unwrap();
    // Entries only while sub 0 is 0.
    let r = b.write(0x1A00, 1, &0x6041_0010u32.to_le_bytes());
    assert_eq!(b.abort_of(r), SdoAbortCode::CannotStoreDeviceState);
    b.write(0x1A00, 0, &[0]).unwrap();
    // Not mappable: a receive object, a wrong length, an unknown object.
    for entry in [0x6040_0010u32, 0x6041_0020, 0x1234_0008] {
        let r = b.write(0x1A00, 1, &entry.to_le_bytes());
        assert_eq!(b.abort_of(r), SdoAbortCode::NotMappable, "{entry:08X}");
    }
    for sub in 1..=3 {
        b.write(0x1A00, sub, &0x6064_0020u32.to_le_bytes()).unwrap();
    }
    let r = b.write(0x1A00, 0, &[3]);
    assert_eq!(b.abort_of(r), SdoAbortCode::MappingTooLong);
    let r = b.write(0x1A00, 0, &[9]);
    assert_eq!(b.abort_of(r), SdoAbortCode::ValueTooHigh);
    b.write(0x1A00, 0, &[2]).unwrap();
    assert_eq!(
        b.node.tpdo_mapping(1),
        Some((false, vec![0x6064_0020, 0x6064_0020]))
    );
    assert!(b.node.stats().sdo_aborts >= 19);
}

#[test]
fn heartbeat_follows_0x1017_and_reports_the_nmt_state() {
    let mut b = Bench::new();
    for _ in 0..200 {
        assert!(b.step(&[]).is_empty(), "no heartbeat before 0x1017 is set");
    }
    b.write(0x1017, 0, &20u16.to_le_bytes()).unwrap();
    let mut beats = Vec::new();
    for _ in 0..100 {
        beats.extend(b.step(&[]));
    }
    assert_eq!(beats.len(), 5, "{beats:?}");
    assert!(beats.iter().all(|f| f.to_string() == "704#7F"));
    b.nmt(NmtCommand::Start);
    let beats: Vec<CanFrame> = (0..20).flat_map(|_| b.step(&[])).collect();
    assert_eq!(
        beats,
        [NmtState::Operational.heartbeat(NodeId::new(ID).unwrap())]
    );
    b.node.pause_heartbeat(true);
    assert!((0..100).flat_map(|_| b.step(&[])).next().is_none());
    b.node.pause_heartbeat(false);
    assert_eq!((0..20).flat_map(|_| b.step(&[])).count(), 1);
}

#[test]
fn nmt_states_gate_sdo_and_pdo_and_resets_restore_defaults() {
    let mut b = Bench::new();
    b.write(0x1017, 0, &10u16.to_le_bytes()).unwrap();
    b.write(USER_DATA, 0, b"kept until reset node").unwrap();
    b.nmt(NmtCommand::Stop);
    assert_eq!(b.node.nmt_state(), Some(NmtState::Stopped));
    // No SDO in stopped: the client times out.
    let r = b.read(0x1000, 0);
    assert!(matches!(r, Err(SdoError::Timeout { .. })), "{r:?}");
    b.nmt(NmtCommand::EnterPreOperational);
    assert_eq!(b.read_u32(0x1017, 0), 10);
    // Reset communication: 0x1017 back to 0, boot-up, the user domain kept.
    let out = b.nmt(NmtCommand::ResetCommunication);
    assert!(
        out.contains(&CanFrame::new(0x704, &[0]).unwrap()),
        "{out:?}"
    );
    assert_eq!(b.read_u32(0x1017, 0), 0);
    assert_eq!(b.read(USER_DATA, 0).unwrap(), b"kept until reset node");
    // Reset node: everything back.
    b.write(0x6060, 0, &[9]).unwrap();
    let out = b.step(&[NmtCommand::ResetNode.frame(None)]);
    assert!(out.contains(&CanFrame::new(0x704, &[0]).unwrap()));
    assert!(b.read(USER_DATA, 0).unwrap().is_empty());
    assert_eq!(b.read_u32(0x6060, 0), 0);
    // Commands for another node are not for this one.
    b.step(&[NmtCommand::Start.frame(Some(NodeId::new(ID + 1).unwrap()))]);
    assert_eq!(b.node.nmt_state(), Some(NmtState::PreOperational));
}

#[test]
fn csv_cycle_enables_follows_the_target_and_quick_stops() {
    let mut b = Bench::new();
    b.configure_csv();
    let (sw, _) = tpdo1(&b.cycle(0x0000, 0));
    assert_eq!(
        DriveState::from_statusword(sw),
        Some(DriveState::SwitchOnDisabled)
    );
    let (sw, _) = tpdo1(&b.cycle(0x0006, 0));
    assert_eq!(
        DriveState::from_statusword(sw),
        Some(DriveState::ReadyToSwitchOn)
    );
    let (sw, _) = tpdo1(&b.cycle(0x0007, 0));
    assert_eq!(
        DriveState::from_statusword(sw),
        Some(DriveState::SwitchedOn)
    );
    let out = b.cycle(0x000F, 0);
    let (sw, _) = tpdo1(&out);
    assert_eq!(
        DriveState::from_statusword(sw),
        Some(DriveState::OperationEnabled)
    );
    // TPDO2: position and error code.
    let tpdo2 = out.iter().find(|f| f.id() == 0x284).unwrap();
    assert_eq!(tpdo2.len(), 6);

    // 2 000 000 inc/s^2 from 0 to 100 000 inc/s: 50 ms, then steady.
    let mut speeds = Vec::new();
    for _ in 0..100 {
        speeds.push(tpdo1(&b.cycle(0x000F, 100_000)).1);
    }
    for w in speeds.windows(2) {
        assert!(w[1] >= w[0] && w[1] - w[0] <= 2_001, "{w:?}");
    }
    assert_eq!(*speeds.last().unwrap(), 100_000);
    assert!((b.node.velocity() - 100_000.0).abs() < 1e-6);
    let pos = b.node.position();
    // 50 ms of ramp (2500 inc) and 50 ms at full speed (5000 inc), one step each 1 ms.
    assert!((pos - 7_500.0).abs() < 200.0, "{pos}");

    // Quick stop: 4 000 000 inc/s^2, 25 ms to rest, and stays in quick stop active.
    let mut state = None;
    for _ in 0..30 {
        let (sw, v) = tpdo1(&b.cycle(0x0002, 100_000));
        state = DriveState::from_statusword(sw);
        assert!(v <= 100_000);
    }
    assert_eq!(state, Some(DriveState::QuickStopActive));
    assert_eq!(b.node.velocity(), 0.0);
    // Disable voltage, then the sequence again.
    let (sw, _) = tpdo1(&b.cycle(0x0000, 0));
    assert_eq!(
        DriveState::from_statusword(sw),
        Some(DriveState::SwitchOnDisabled)
    );
}

#[test]
fn a_fault_sends_emcy_and_a_reset_clears_it() {
    let mut b = Bench::new();
    b.configure_csv();
    for cw in [0x0006, 0x0007, 0x000F] {
        b.cycle(cw, 0);
    }
    for _ in 0..20 {
        b.cycle(0x000F, 50_000);
    }
    b.node.inject_fault(0x2310);
    let out = b.cycle(0x000F, 50_000);
    let emcy = out.iter().find(|f| f.id() == 0x084).unwrap();
    assert_eq!(
        Emcy::decode(emcy.data()),
        Some(Emcy {
            code: 0x2310,
            register: 0x21,
            manufacturer: [0; 5]
        })
    );
    let (sw, _) = tpdo1(&out);
    assert_eq!(DriveState::from_statusword(sw), Some(DriveState::Fault));
    let tpdo2 = out.iter().find(|f| f.id() == 0x284).unwrap();
    assert_eq!(&tpdo2.data()[4..6], &0x2310u16.to_le_bytes());
    assert_eq!(b.read_u32(0x603F, 0), 0x2310);
    assert_eq!(b.read_u32(0x1001, 0), 0x21);
    // The wheel brakes while faulted, the target is ignored.
    for _ in 0..50 {
        b.cycle(0x0000, 50_000);
    }
    assert_eq!(b.node.velocity(), 0.0);
    // Fault reset (rising edge of bit 7): switch on disabled and EMCY 0x0000.
    let out = b.cycle(0x0080, 0);
    let (sw, _) = tpdo1(&out);
    assert_eq!(
        DriveState::from_statusword(sw),
        Some(DriveState::SwitchOnDisabled)
    );
    let reset = out.iter().find(|f| f.id() == 0x084).unwrap();
    assert_eq!(Emcy::decode(reset.data()), Some(Emcy::default()));
    assert_eq!(b.node.error_code(), 0);
}

#[test]
fn leaving_operational_disables_the_drive() {
    let mut b = Bench::new();
    b.configure_csv();
    for cw in [0x0006, 0x0007, 0x000F] {
        b.cycle(cw, 0);
    }
    assert_eq!(b.node.drive_state(), DriveState::OperationEnabled);
    b.nmt(NmtCommand::EnterPreOperational);
    assert_eq!(b.node.drive_state(), DriveState::SwitchOnDisabled);
    // No PDOs outside operational.
    let out = b.cycle(0x0006, 0);
    assert!(out.iter().all(|f| f.id() != 0x184), "{out:?}");
}

#[test]
fn bad_input_is_counted_and_ignored() {
    let mut b = Bench::new();
    b.configure_csv();
    let before = b.node.stats().malformed;
    let bad = [
        CanFrame::new(0x604, &[0x40, 0x00, 0x10]).unwrap(),
        CanFrame::new(0x000, &[0x01]).unwrap(),
        CanFrame::new(0x000, &[0x07, 0x04]).unwrap(),
        CanFrame::new(0x080, &[1, 2]).unwrap(),
        // RPDO1 of 4 bytes for a 6-byte mapping.
        CanFrame::new(0x204, &[0x0F, 0x00, 0x10, 0x27]).unwrap(),
    ];
    let out = b.step(&bad);
    assert!(out.is_empty(), "{out:?}");
    assert_eq!(b.node.stats().malformed - before, 5);
    assert_eq!(b.node.controlword(), 0);
    assert_eq!(b.node.nmt_state(), Some(NmtState::Operational));
}

#[test]
fn power_cycle_boots_again_with_defaults() {
    let mut b = Bench::new();
    b.configure_csv();
    b.node.power_cycle();
    let out = b.step(&[]);
    assert_eq!(out, [CanFrame::new(0x704, &[0]).unwrap()]);
    assert_eq!(b.node.nmt_state(), Some(NmtState::PreOperational));
    assert_eq!(b.node.rpdo_mapping(1), Some((true, vec![0x6040_0010])));
    assert_eq!(b.node.drive_state(), DriveState::SwitchOnDisabled);
    b.node.set_offline(true);
    assert!(b.step(&[NmtCommand::Start.frame(None)]).is_empty());
    assert_eq!(b.node.nmt_state(), Some(NmtState::PreOperational));
}

/// The master's heartbeat (node 127, operational).
fn master_heartbeat() -> CanFrame {
    NmtState::Operational.heartbeat(NodeId::new(127).unwrap())
}

/// A bench in operation enabled at 50 000 inc/s, consuming node 127's heartbeat within 100 ms
/// and reacting to a lost connection by 0x6007 = `option`.
fn watching(option: i16) -> Bench {
    let mut b = Bench::new();
    b.configure_csv();
    b.write(0x1016, 1, &(127u32 << 16 | 100).to_le_bytes())
        .unwrap();
    b.write(0x6007, 0, &option.to_le_bytes()).unwrap();
    for cw in [0x0006, 0x0007, 0x000F] {
        b.cycle(cw, 0);
    }
    for _ in 0..40 {
        b.step(&[master_heartbeat()]);
        b.cycle(0x000F, 50_000);
    }
    assert_eq!(b.node.drive_state(), DriveState::OperationEnabled);
    assert!(b.node.velocity() > 0.0);
    b
}

fn emcy_of(frames: &[CanFrame]) -> Option<Emcy> {
    frames
        .iter()
        .find(|f| f.id() == 0x080 + u16::from(ID))
        .and_then(|f| Emcy::decode(f.data()))
}

#[test]
fn the_consumer_heartbeat_time_is_an_array_of_node_and_time() {
    let mut b = Bench::new();
    assert_eq!(b.read_u32(0x1016, 0), 4);
    assert_eq!(b.read_u32(0x1016, 1), 0);
    b.write(0x1016, 1, &(127u32 << 16 | 100).to_le_bytes())
        .unwrap();
    assert_eq!(b.read_u32(0x1016, 1), 127 << 16 | 100);
    assert_eq!(b.node.heartbeat_consumers()[0], 127 << 16 | 100);
    // One node in two active entries, reserved bits, node 0 with a time: refused.
    let twice = b.write(0x1016, 2, &(127u32 << 16 | 50).to_le_bytes());
    assert_eq!(b.abort_of(twice), SdoAbortCode::ParameterIncompatible);
    let reserved = b.write(0x1016, 2, &(1u32 << 24 | 5 << 16 | 50).to_le_bytes());
    assert_eq!(b.abort_of(reserved), SdoAbortCode::InvalidValue);
    let nobody = b.write(0x1016, 2, &50u32.to_le_bytes());
    assert_eq!(b.abort_of(nobody), SdoAbortCode::InvalidValue);
    let sub0 = b.write(0x1016, 0, &[2]);
    assert_eq!(b.abort_of(sub0), SdoAbortCode::ReadOnly);
    // 0x6007 takes 0..=3; the RPDO event timer is sub 5 of 0x1400.
    b.write(0x6007, 0, &3i16.to_le_bytes()).unwrap();
    assert_eq!(b.node.abort_connection_option(), 3);
    let bad = b.write(0x6007, 0, &4i16.to_le_bytes());
    assert_eq!(b.abort_of(bad), SdoAbortCode::InvalidValue);
    assert_eq!(b.read_u32(0x1400, 0), 5);
    b.write(0x1400, 5, &100u16.to_le_bytes()).unwrap();
    assert_eq!(b.node.rpdo_event_timer(1), Some(100));
    // Reset communication forgets them.
    b.nmt(NmtCommand::ResetCommunication);
    assert_eq!(b.node.heartbeat_consumers(), [0; 4]);
    assert_eq!(b.node.rpdo_event_timer(1), Some(0));
}

#[test]
fn a_lost_master_heartbeat_quick_stops_with_emcy_0x8130_until_it_is_back() {
    let mut b = watching(3);
    // The RPDOs go on; only the heartbeat stops. 100 ms after the last one (the step before
    // the last cycle): the event.
    let last = b.now - 1;
    let mut emcy = None;
    while emcy.is_none() {
        emcy = emcy_of(&b.cycle(0x000F, 50_000));
        assert!(b.now - last <= 101, "no heartbeat event");
    }
    assert!(b.now - last > 100);
    assert_eq!(
        emcy,
        Some(Emcy {
            code: 0x8130,
            register: 0x11,
            manufacturer: [0; 5]
        })
    );
    assert_eq!(
        b.node.connection_fault(),
        Some(ConnectionFault::HeartbeatLost { node: 127 })
    );
    assert_eq!(b.node.drive_state(), DriveState::QuickStopActive);
    assert_eq!(b.node.controlword(), 0x0002);
    // Braking at 0x6085 (4 000 000 inc/s^2) from 50 000 inc/s: 12.5 ms.
    for _ in 0..14 {
        b.step(&[]);
    }
    assert_eq!(b.node.velocity(), 0.0);
    assert_eq!(b.node.stats().connection_faults, 1);
    // The master is back: EMCY "no error", the fault cleared; the drive stays stopped until
    // commanded.
    let out = b.step(&[master_heartbeat()]);
    assert_eq!(emcy_of(&out), Some(Emcy::default()));
    assert_eq!(b.node.connection_fault(), None);
    assert_eq!(b.node.drive_state(), DriveState::QuickStopActive);
}

#[test]
fn a_healthy_master_heartbeat_keeps_the_drive_running() {
    let mut b = watching(3);
    for _ in 0..500 {
        if b.now.is_multiple_of(20) {
            b.step(&[master_heartbeat()]);
        }
        assert_eq!(emcy_of(&b.cycle(0x000F, 50_000)), None);
    }
    assert_eq!(b.node.connection_fault(), None);
    assert_eq!(b.node.drive_state(), DriveState::OperationEnabled);
}

#[test]
fn an_rpdo_timeout_sends_emcy_0x8250_and_reacts_by_0x6007() {
    for (option, state) in [
        (1, DriveState::Fault),
        (2, DriveState::SwitchOnDisabled),
        (3, DriveState::QuickStopActive),
        (0, DriveState::OperationEnabled),
    ] {
        let mut b = watching(option);
        b.write(0x1400, 5, &50u16.to_le_bytes()).unwrap();
        b.cycle(0x000F, 50_000);
        let last = b.now;
        // The heartbeat goes on; the RPDOs stop.
        let mut emcy = None;
        while emcy.is_none() {
            emcy = emcy_of(&b.step(&[master_heartbeat()]));
            assert!(b.now - last <= 51, "no RPDO timeout (option {option})");
        }
        assert_eq!(emcy.unwrap().code, 0x8250, "option {option}");
        assert_eq!(
            b.node.connection_fault(),
            Some(ConnectionFault::RpdoTimeout { pdo: 1 })
        );
        b.step(&[master_heartbeat()]);
        assert_eq!(b.node.drive_state(), state, "option {option}");
    }
}
