//! NMT commands, heartbeats, the heartbeat consumer, the SYNC producer, EMCY and the COB-ID
//! classification, on golden frames and hand-set times (CiA 301, `docs/protocols/canopen.md` §2).
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use core::time::Duration;

use tandem_canopen::cob::{self, Cob};
use tandem_canopen::nmt::NmtRequest;
use tandem_canopen::pdo::{PdoConfig, PdoConfigError, PdoDirection, mapping_entry};
use tandem_canopen::{
    CanFrame, Emcy, HeartbeatConsumer, Liveness, NmtCommand, NmtState, NodeId, SyncProducer,
};
use tandem_hal::MonoTime;

fn t(ms: u64) -> MonoTime {
    MonoTime::ZERO + Duration::from_millis(ms)
}

fn node(n: u8) -> NodeId {
    NodeId::new(n).unwrap()
}

#[test]
fn nmt_command_frames() {
    let cases = [
        (NmtCommand::Start, Some(5), "000#0105"),
        (NmtCommand::Stop, Some(5), "000#0205"),
        (NmtCommand::EnterPreOperational, None, "000#8000"),
        (NmtCommand::ResetNode, Some(127), "000#817F"),
        (NmtCommand::ResetCommunication, None, "000#8200"),
    ];
    for (command, target, golden) in cases {
        let frame = command.frame(target.map(node));
        assert_eq!(frame.to_string(), golden);
        let req = NmtRequest::decode(frame.data()).unwrap();
        assert_eq!(req.command, command);
        assert_eq!(req.node, target.map(node));
        assert_eq!(NmtCommand::from_cs(command.cs()), Some(command));
    }
    let all = NmtRequest::decode(&[0x01, 0x00]).unwrap();
    assert!(all.addresses(node(3)));
    let one = NmtRequest::decode(&[0x01, 0x04]).unwrap();
    assert!(!one.addresses(node(3)) && one.addresses(node(4)));
    for bad in [
        &[0x01][..],
        &[0x03, 0x01],
        &[0x01, 0x80],
        &[0x01, 0x01, 0x00],
    ] {
        assert_eq!(NmtRequest::decode(bad), None, "{bad:02X?}");
    }
    assert!(NodeId::new(0).is_err() && NodeId::new(128).is_err());
}

#[test]
fn heartbeat_frames_and_states() {
    assert_eq!(NmtState::BootUp.heartbeat(node(3)).to_string(), "703#00");
    assert_eq!(
        NmtState::PreOperational.heartbeat(node(3)).to_string(),
        "703#7F"
    );
    assert_eq!(
        NmtState::Operational.heartbeat(node(3)).to_string(),
        "703#05"
    );
    assert_eq!(NmtState::Stopped.heartbeat(node(3)).to_string(), "703#04");
    // Bit 7 (the node-guarding toggle) is ignored.
    assert_eq!(NmtState::from_byte(0x85), NmtState::Operational);
    assert_eq!(NmtState::from_byte(0x12), NmtState::Unknown(0x12));
}

#[test]
fn heartbeat_consumer_loses_a_silent_node_after_the_timeout() {
    let mut hb = HeartbeatConsumer::new(node(2), Duration::from_millis(150));
    assert_eq!(hb.check(t(10_000)), Liveness::Unwatched);
    hb.arm(t(0));
    assert_eq!(hb.check(t(150)), Liveness::Alive(NmtState::Unknown(0xFF)));
    assert_eq!(
        hb.check(t(151)),
        Liveness::Lost {
            silent: Duration::from_millis(151)
        }
    );
    // Another node's heartbeat and a malformed one do not count.
    assert_eq!(
        hb.handle(&NmtState::Operational.heartbeat(node(3)), t(100)),
        None
    );
    assert_eq!(
        hb.handle(&CanFrame::new(0x702, &[5, 5]).unwrap(), t(100)),
        None
    );
    assert_eq!(
        hb.handle(&NmtState::Operational.heartbeat(node(2)), t(200)),
        Some(NmtState::Operational)
    );
    assert_eq!(hb.check(t(350)), Liveness::Alive(NmtState::Operational));
    assert!(matches!(hb.check(t(351)), Liveness::Lost { .. }));
    let _ = hb.handle(&NmtState::BootUp.heartbeat(node(2)), t(400));
    assert_eq!(hb.boot_ups(), 1);
    assert_eq!(hb.heartbeats(), 2);
    hb.disarm();
    assert_eq!(hb.check(t(10_000)), Liveness::Unwatched);
}

#[test]
fn sync_producer_keeps_its_period_without_bursts() {
    let mut sync = SyncProducer::new(Duration::from_millis(10));
    assert_eq!(sync.poll(t(0)).unwrap().to_string(), "080#");
    assert_eq!(sync.poll(t(9)), None);
    assert!(sync.poll(t(10)).is_some());
    // Polled 3 ms late: the schedule keeps its phase.
    assert!(sync.poll(t(23)).is_some());
    assert_eq!(sync.next_due(), Some(t(30)));
    // Polled 50 ms late: one SYNC, not five, and the schedule restarts from now.
    assert!(sync.poll(t(80)).is_some());
    assert_eq!(sync.poll(t(81)), None);
    assert_eq!(sync.next_due(), Some(t(90)));
    assert_eq!(sync.sent(), 4);

    let mut counted = SyncProducer::new(Duration::from_millis(1)).with_counter(3);
    let counters: Vec<u8> = (0..7)
        .map(|i| counted.poll(t(i)).unwrap().data()[0])
        .collect();
    assert_eq!(counters, [1, 2, 3, 1, 2, 3, 1]);
}

#[test]
fn emcy_encodes_and_decodes() {
    let e = Emcy {
        code: 0x2310,
        register: 0x03,
        manufacturer: [1, 2, 3, 4, 5],
    };
    let frame = e.frame(node(1));
    assert_eq!(frame.to_string(), "081#1023030102030405");
    assert_eq!(Emcy::decode(frame.data()), Some(e));
    assert!(e.is_error());
    assert_eq!(e.class_name(), "current");
    assert!(!Emcy::default().is_error());
    assert_eq!(Emcy::decode(&[0; 7]), None);
}

#[test]
fn cob_ids_are_classified() {
    let n = node(5);
    assert_eq!(Cob::classify(0x000), Cob::Nmt);
    assert_eq!(Cob::classify(0x080), Cob::Sync);
    assert_eq!(Cob::classify(0x085), Cob::Emcy(n));
    assert_eq!(Cob::classify(0x100), Cob::Time);
    assert_eq!(Cob::classify(0x185), Cob::Tpdo(1, n));
    assert_eq!(Cob::classify(0x485), Cob::Tpdo(4, n));
    assert_eq!(Cob::classify(0x205), Cob::Rpdo(1, n));
    assert_eq!(Cob::classify(0x585), Cob::SdoResponse(n));
    assert_eq!(Cob::classify(0x605), Cob::SdoRequest(n));
    assert_eq!(Cob::classify(0x705), Cob::Heartbeat(n));
    assert_eq!(Cob::classify(0x7E5), Cob::Lss);
    assert_eq!(Cob::classify(0x180), Cob::Other(0x180));
    assert_eq!(Cob::classify(0x680), Cob::Other(0x680));
    assert_eq!(cob::tpdo(2, n), Some(0x285));
    assert_eq!(cob::rpdo(5, n), None);
}

#[test]
fn pdo_remap_follows_the_spec_sequence() {
    let rpdo = PdoConfig::new(
        PdoDirection::Receive,
        1,
        node(3),
        1,
        &[mapping_entry(0x6040, 0, 16), mapping_entry(0x60FF, 0, 32)],
    )
    .unwrap();
    assert_eq!(rpdo.byte_len(), 6);
    let writes: Vec<String> = rpdo
        .remap_writes()
        .iter()
        .map(|w| format!("{w:?}"))
        .collect();
    assert_eq!(
        writes,
        [
            "1400:01 = 0x80000203",
            "1400:02 = 0x01",
            "1600:00 = 0x00",
            "1600:01 = 0x60400010",
            "1600:02 = 0x60FF0020",
            "1600:00 = 0x02",
            "1400:01 = 0x00000203",
        ]
    );
    let tpdo = PdoConfig::new(
        PdoDirection::Transmit,
        2,
        node(3),
        1,
        &[mapping_entry(0x6064, 0, 32)],
    )
    .unwrap();
    assert_eq!(tpdo.communication_index(), 0x1801);
    assert_eq!(tpdo.mapping_index(), 0x1A01);
    assert_eq!(tpdo.cob_id, 0x283);
    assert_eq!(
        PdoConfig::new(PdoDirection::Transmit, 1, node(3), 1, &[0x6064_0020; 3]),
        Err(PdoConfigError::TooLong { bits: 96 })
    );
    assert_eq!(
        PdoConfig::new(PdoDirection::Transmit, 1, node(3), 1, &[0x6064_0001]),
        Err(PdoConfigError::BadEntry { entry: 0x6064_0001 })
    );
    assert_eq!(
        PdoConfig::new(PdoDirection::Transmit, 0, node(3), 1, &[0x6064_0020]),
        Err(PdoConfigError::BadNumber { number: 0 })
    );
    assert_eq!(
        PdoConfig::new(PdoDirection::Transmit, 1, node(3), 1, &[]),
        Err(PdoConfigError::BadCount { count: 0 })
    );
}
