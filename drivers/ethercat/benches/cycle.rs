//! Cycles per second of the EtherCAT base against the in-process emulator with three CSV
//! drives: one `cycle()` is a real ethercrab LRW frame through the PDU loop, the emulated
//! chain (three ESCs mapping the frame through their FMMUs, three CiA 402 drives), back into
//! the PDU loop, then the cyclic logic and the outputs for the next frame.
//!
//! Run: `cargo bench -p tandem-ethercat --bench cycle`.
#![allow(missing_docs, clippy::unwrap_used, clippy::expect_used)]

use core::time::Duration;
use std::hint::black_box;
use std::sync::Arc;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use parking_lot::Mutex;
use tandem_ethercat::{EthercatBase, EthercatBaseConfig, Transport};
use tandem_ethercat_emulator::{EmulatedChain, InProcessLink};
use tandem_hal::{ManualClock, OmniBase, Twist2};

fn in_process(c: &mut Criterion) {
    let clock = ManualClock::new();
    let chain = Arc::new(Mutex::new(EmulatedChain::csv_drives(3)));
    let transport = {
        let chain = Arc::clone(&chain);
        let clock = clock.clone();
        Transport::custom(move |tx, rx| {
            InProcessLink::spawn(tx, rx, chain, clock).map(|link| Box::new(link) as _)
        })
    };
    let mut config = EthercatBaseConfig::default();
    config.pdu_timeout = 1.0;
    config.dc_sync_iterations = 50;
    let mut base = EthercatBase::connect(transport, clock.clone(), &config).unwrap();
    for _ in 0..5 {
        clock.advance(Duration::from_millis(1));
        base.cycle().unwrap();
    }
    base.enable().unwrap();
    for _ in 0..20 {
        clock.advance(Duration::from_millis(1));
        base.cycle().unwrap();
    }
    base.set_twist(Twist2::new(0.2, 0.0, 0.1)).unwrap();

    let mut group = c.benchmark_group("ethercat");
    group.throughput(Throughput::Elements(1));
    group.bench_function("cycle_in_process_3_drives", |b| {
        b.iter(|| {
            clock.advance(Duration::from_millis(1));
            black_box(base.cycle()).unwrap();
        });
    });
    group.bench_function("emulated_chain_lrw_only_3_drives", |b| {
        // The emulator's share: the same LRW frame processed by the chain alone.
        let template = lrw_frame(&chain);
        let mut frame = template.clone();
        // Only a frame the FMMUs map is worth timing: 3 drives x (read 1 + write 2).
        assert!(
            chain
                .lock()
                .process(&mut frame, tandem_hal::Clock::now(&clock))
        );
        let wkc = {
            let mut parsed = tandem_ethercat_emulator::EcatFrame::parse(&mut frame).unwrap();
            let mut pdus = parsed.pdus();
            pdus.next().unwrap().wkc()
        };
        assert_eq!(wkc, 9, "the LRW must hit every drive's FMMUs");
        b.iter(|| {
            // A fresh request each time: a processed frame is a reply, which the chain ignores.
            frame.copy_from_slice(&template);
            clock.advance(Duration::from_millis(1));
            assert!(
                chain
                    .lock()
                    .process(&mut frame, tandem_hal::Clock::now(&clock))
            );
        });
    });
    group.finish();
}

/// An LRW of the group's 48-byte image (3 x (10 in + 6 out)) at logical address 0.
fn lrw_frame(_chain: &Arc<Mutex<EmulatedChain>>) -> Vec<u8> {
    let mut buf = vec![0u8; 128];
    let len = {
        let mut builder =
            tandem_ethercat_emulator::FrameBuilder::new(&mut buf, [0xff; 6], [0x10; 6]).unwrap();
        builder
            .push(tandem_ethercat_emulator::Command::Lrw, 0, 0, &[0u8; 48])
            .unwrap();
        builder.finish()
    };
    buf.truncate(len);
    buf
}

criterion_group!(benches, in_process);
criterion_main!(benches);
