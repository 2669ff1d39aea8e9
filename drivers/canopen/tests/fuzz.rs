//! Random input never panics: random frames into the master, the emulated drive and the SDO
//! client in every phase, random datagrams into the UDP framing, and random frames injected on
//! a running bus while the base keeps working (proptest, fixed seeds).
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use core::time::Duration;

use proptest::prelude::*;
use proptest::test_runner::RngSeed;
use tandem_canopen::{
    CanBus, CanFrame, CanOpenBase, CanOpenBaseConfig, MemBus, NodeId, SdoClient, Session,
};
use tandem_canopen_emulator::CanOpenDriveEmulator;
use tandem_canopen_emulator::{DriveEmulatorConfig, DriveNode};
use tandem_hal::{Clock, ManualClock, MonoTime, OmniBase, Twist2};

fn t(ms: u64) -> MonoTime {
    MonoTime::ZERO + Duration::from_millis(ms)
}

/// Frames biased toward the ids the nodes listen to (NMT, SYNC, SDO, PDOs, heartbeats of
/// nodes 1..=3), with any payload.
fn frame() -> impl Strategy<Value = CanFrame> {
    let id = prop_oneof![
        Just(0x000u16),
        Just(0x080),
        (0x081u16..=0x083),
        (0x181u16..=0x183),
        (0x281u16..=0x283),
        (0x201u16..=0x203),
        (0x581u16..=0x583),
        (0x601u16..=0x603),
        (0x701u16..=0x703),
        0u16..=0x7FF,
    ];
    (id, proptest::collection::vec(any::<u8>(), 0..=8))
        .prop_map(|(id, data)| CanFrame::new(id, &data).unwrap())
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 256,
        rng_seed: RngSeed::Fixed(0x0402_0301),
        ..ProptestConfig::default()
    })]

    #[test]
    fn the_master_takes_any_frames(frames in proptest::collection::vec(frame(), 1..200)) {
        let mut master = Session::new(&CanOpenBaseConfig::default()).unwrap();
        let mut sent = 0usize;
        let mut out = |_f: CanFrame| sent += 1;
        for (i, f) in frames.iter().enumerate() {
            let now = t(i as u64);
            master.handle(f, now, &mut out);
            master.poll(now, &mut out);
            let _ = master.state();
            let _ = master.set_twist(Twist2::new(0.1, 0.0, 0.0));
            if i % 17 == 0 {
                let _ = master.enable();
            }
            if i % 41 == 0 {
                let _ = master.quick_stop();
            }
        }
        prop_assert!(sent > 0);
    }

    #[test]
    fn the_emulated_drive_takes_any_frames(frames in proptest::collection::vec(frame(), 0..300)) {
        let mut node = DriveNode::new(DriveEmulatorConfig::new(2)).unwrap();
        for (i, f) in frames.iter().enumerate() {
            node.step_with(std::slice::from_ref(f), t(i as u64), &mut |_| {});
            if i == 150 {
                node.inject_fault(0x3210);
            }
        }
        prop_assert!(node.stats().received as usize == frames.len());
    }

    #[test]
    fn the_sdo_client_takes_any_response(
        kind in 0u8..4,
        responses in proptest::collection::vec(any::<[u8; 8]>(), 1..40),
    ) {
        let mut c = SdoClient::new(NodeId::new(2).unwrap(), Duration::from_millis(100));
        let _ = match kind {
            0 => c.upload(0x1008, 0, t(0)),
            1 => c.download(0x2000, 0, &[7; 30], t(0)),
            2 => c.download(0x1017, 0, &[1, 0], t(0)),
            _ => c.upload(0x6041, 0, t(0)),
        };
        for (i, r) in responses.iter().enumerate() {
            let step = c.handle(&CanFrame::with_data8(0x582, *r).unwrap(), t(i as u64));
            if let Some(f) = step.send {
                prop_assert_eq!(f.id(), 0x602);
                prop_assert_eq!(f.len(), 8);
            }
            if step.done.is_some() {
                prop_assert!(c.is_idle());
            }
        }
        let _ = c.poll(t(10_000));
        prop_assert!(c.is_idle());
    }

    #[test]
    fn udp_datagrams_decode_or_refuse(bytes in proptest::collection::vec(any::<u8>(), 0..20)) {
        match CanFrame::from_udp(&bytes) {
            Ok(f) => {
                prop_assert_eq!(bytes.len(), 11);
                prop_assert!(f.id() <= 0x7FF && f.len() <= 8);
                prop_assert_eq!(&f.to_udp()[..3 + usize::from(f.len())], &bytes[..3 + usize::from(f.len())]);
            }
            Err(_) => prop_assert!(bytes.len() != 11 || bytes[2] > 8 || u16::from_le_bytes([bytes[0], bytes[1]]) > 0x7FF),
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 16,
        rng_seed: RngSeed::Fixed(0x0402_0302),
        ..ProptestConfig::default()
    })]

    /// Foreign frames on a running bus (other ids than the drives' own) never panic anything,
    /// and the base still reaches operation and drives.
    #[test]
    fn a_running_base_shrugs_off_foreign_frames(
        noise in proptest::collection::vec((0u16..=0x7FF, proptest::collection::vec(any::<u8>(), 0..=8)), 50..150),
    ) {
        let config = CanOpenBaseConfig::default();
        let hub = MemBus::new();
        let clock = ManualClock::new();
        let mut base = CanOpenBase::connect(hub.endpoint(), clock.clone(), &config).unwrap();
        let mut drives: Vec<_> = config
            .nodes
            .iter()
            .map(|&n| CanOpenDriveEmulator::bind(hub.endpoint(), DriveEmulatorConfig::new(n)).unwrap())
            .collect();
        // Ids the drives and the master own are left out: NMT, SYNC, and everything of
        // nodes 1..=3.
        let foreign: Vec<CanFrame> = noise
            .into_iter()
            .filter(|(id, _)| *id != 0 && *id != 0x80 && !(1..=3).contains(&(id & 0x7F)))
            .map(|(id, data)| CanFrame::new(id, &data).unwrap())
            .collect();
        let mut enabled = false;
        for i in 0..1500u64 {
            clock.advance(Duration::from_millis(1));
            if let Some(f) = foreign.get(i as usize % foreign.len().max(1)) {
                hub.inject(f);
            }
            base.pump().unwrap();
            for d in &mut drives {
                d.step(clock.now()).unwrap();
            }
            if i == 300 {
                base.enable().unwrap();
            }
            // Streamed, as a controller does: a twist left alone goes stale.
            if i >= 600 {
                base.set_twist(Twist2::new(0.2, 0.0, 0.0)).unwrap();
            }
            enabled |= base.state().unwrap().drive.enabled;
        }
        prop_assert!(enabled);
        prop_assert!((base.state().unwrap().twist.vx - 0.2).abs() < 1e-3);
        let mut probe = hub.endpoint();
        prop_assert!(probe.try_recv().unwrap().is_none());
    }
}
