#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]
//! The EtherCAT emulator behind a real interface: emulated ESCs served by `serve_raw` on the
//! device end of a veth pair inside a network namespace, driven from the master end by a
//! hand-built frame and by the real ethercrab master (`docs/protocols/ethercat.md` §3.7 (2)).
//!
//! These tests need root (veth + netns); without it they skip with one line on stderr, unless
//! `TANDEM_REQUIRE_NETNS=1` (see `tandem_test_support::netns::veth_or_loud`). Each holds
//! `netns::serial()`, so no test's frames leak into another's master-end socket.

use core::time::Duration;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;

use ethercrab::{MainDevice, MainDeviceConfig, PduStorage, RetryBehaviour, Timeouts};
use tandem_ethercat_emulator::{
    Command, EcatFrame, Esc, EscConfig, FrameBuilder, RawEthernet, RawLinkError, RawServeStats,
    chain, physical, serve_raw,
};
use tandem_test_support::netns::{VethNamespace, serial, veth_or_loud};

const BROADCAST: [u8; 6] = [0xFF; 6];
/// ethercrab's source MAC (`docs/protocols/ethercat.md` §1.3).
const MASTER_MAC: [u8; 6] = [0x10; 6];
/// How long a receive blocks before it returns None; only bounds how quickly loops notice things.
const TIMEOUT: Duration = Duration::from_millis(50);
/// Receive attempts before a test gives up waiting for a reply (a bound, not a timing check).
const ATTEMPTS: usize = 200;

/// An identity EEPROM: words 0x0008..0x000F vendor, product, revision, serial; no mailbox, no
/// categories (word 0x0040 reads 0xFFFF = end), `docs/protocols/ethercat.md` §3.4.
fn identity_eeprom(vendor: u32, product: u32, revision: u32, serial: u32) -> Vec<u16> {
    let mut words = vec![0u16; 0x40];
    for (i, v) in [vendor, product, revision, serial].into_iter().enumerate() {
        words[0x08 + 2 * i] = v as u16;
        words[0x09 + 2 * i] = (v >> 16) as u16;
    }
    words
}

const VENDOR: u32 = 0x0000_009A;
const PRODUCT: u32 = 0x0003_0924;

/// A line of `n` ESCs with serials 1..=n; the last one ends the line.
fn line(n: usize) -> Vec<Esc> {
    (0..n)
        .map(|i| {
            Esc::new(EscConfig {
                eeprom: identity_eeprom(VENDOR, PRODUCT, 1, i as u32 + 1),
                support_flags: 0,
                last_in_line: i + 1 == n,
            })
        })
        .collect()
}

/// The emulator thread: inside the namespace, opens the device end and serves `escs` until
/// `stop`; returns its stats and the devices. Returns once the socket is open, so nothing the
/// caller sends afterwards is lost.
struct Emulator {
    stop: Arc<AtomicBool>,
    thread: JoinHandle<(Result<RawServeStats, RawLinkError>, Vec<Esc>)>,
}

impl Emulator {
    fn start(ns: &VethNamespace, mut escs: Vec<Esc>) -> Emulator {
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = mpsc::channel();
        let device = ns.device_iface().to_owned();
        let thread = {
            let stop = stop.clone();
            ns.spawn_inside(move || {
                let mut link = match RawEthernet::open(&device, TIMEOUT) {
                    Ok(link) => link,
                    Err(e) => {
                        let msg = e.to_string();
                        ready_tx.send(Err(msg)).unwrap();
                        return (Err(e), escs);
                    }
                };
                ready_tx.send(Ok(())).unwrap();
                let stats = serve_raw(&mut link, &stop, |frame| chain(&mut escs, frame).is_ok());
                (stats, escs)
            })
            .unwrap()
        };
        ready_rx.recv().unwrap().expect("emulator socket");
        Emulator { stop, thread }
    }

    fn stop(self) -> (RawServeStats, Vec<Esc>) {
        self.stop.store(true, Ordering::Release);
        let (stats, escs) = self.thread.join().unwrap();
        (stats.unwrap(), escs)
    }
}

fn brd_frame(idx: u8) -> Vec<u8> {
    let mut buf = vec![0u8; 128];
    let mut b = FrameBuilder::new(&mut buf, BROADCAST, MASTER_MAC).unwrap();
    b.push(Command::Brd, idx, physical(0, 0x0000), &[0])
        .unwrap();
    let n = b.finish();
    buf.truncate(n.max(60));
    buf
}

/// Waits for a reply (source MAC bit 0x02 set) on `link`, skipping anything else it sees.
fn next_reply(link: &mut RawEthernet) -> Vec<u8> {
    let mut buf = vec![0u8; 1518];
    for _ in 0..ATTEMPTS {
        if let Some(n) = link.recv(&mut buf).unwrap()
            && buf[6] & 0x02 != 0
        {
            return buf[..n].to_vec();
        }
    }
    panic!("no reply within {ATTEMPTS} receive timeouts");
}

#[test]
fn a_hand_built_brd_is_answered_by_three_escs_and_foreign_frames_are_counted() {
    // Other tests' frames must not reach this test's master-end sockets (netns docs).
    let _serial = serial();
    let Some(ns) = veth_or_loud("ecraw-brd") else {
        return;
    };
    let emulator = Emulator::start(&ns, line(3));
    let mut master = RawEthernet::open(ns.master_iface(), TIMEOUT).unwrap();

    // Not EtherCAT (IPv4 EtherType): ignored and counted, no reply.
    let mut ipv4 = brd_frame(0);
    ipv4[12..14].copy_from_slice(&0x0800u16.to_be_bytes());
    master.send(&ipv4).unwrap();
    // An EtherCAT frame that is already a reply (source MAC bit 0x02): ignored.
    let mut reply_like = brd_frame(1);
    reply_like[6] |= 0x02;
    master.send(&reply_like).unwrap();
    // Another EtherType (IEEE local experimental 0x88B5): foreign too.
    let mut experimental = brd_frame(2);
    experimental[12..14].copy_from_slice(&0x88B5u16.to_be_bytes());
    master.send(&experimental).unwrap();

    let sent = brd_frame(0x5A);
    master.send(&sent).unwrap();
    let mut reply = next_reply(&mut master);
    assert_eq!(reply.len(), sent.len());
    // The source MAC's first byte gets 0x02 (`docs/protocols/ethercat.md` §3.1), the rest is unchanged.
    assert_eq!(reply[6], MASTER_MAC[0] | 0x02);
    assert_eq!(reply[7..12], MASTER_MAC[1..]);
    assert_eq!(reply[..6], BROADCAST);
    let mut f = EcatFrame::parse(&mut reply).unwrap();
    let pdus: Vec<(u8, u16, u16)> = f.pdus().map(|p| (p.idx(), p.wkc(), p.adp())).collect();
    // One WKC per device (the device count ethercrab reads), ADP incremented by each of them.
    assert_eq!(pdus, vec![(0x5A, 3, 3)]);

    // A second request proves the loop keeps serving; the reply is the same.
    master.send(&brd_frame(0x5B)).unwrap();
    let mut reply = next_reply(&mut master);
    let mut f = EcatFrame::parse(&mut reply).unwrap();
    let pdus: Vec<(u8, u16)> = f.pdus().map(|p| (p.idx(), p.wkc())).collect();
    assert_eq!(pdus, vec![(0x5B, 3)]);

    let (stats, escs) = emulator.stop();
    assert_eq!(stats.served, 2, "{stats:?}");
    assert_eq!(stats.declined, 0, "{stats:?}");
    assert_eq!(stats.oversized, 0, "{stats:?}");
    assert_eq!(stats.send_errors, 0, "{stats:?}");
    assert_eq!(stats.ignored_replies, 1, "{stats:?}");
    // IPv6 is off on the pair, so normally exactly our two; anything else the kernel sends on
    // the link is foreign too and would only add to it.
    assert!(stats.ignored_non_ethercat >= 2, "{stats:?}");
    assert_eq!(
        stats.frames_seen,
        stats.served
            + stats.declined
            + stats.ignored_non_ethercat
            + stats.ignored_replies
            + stats.oversized,
        "{stats:?}"
    );
    // BRD is a read: the devices are untouched and still in INIT.
    assert!(escs.iter().all(|e| e.al_status() == 1));
    assert!(master.ignored_non_ethercat() <= stats.ignored_non_ethercat);
}

#[test]
fn a_declined_frame_gets_no_reply_and_stop_ends_an_idle_loop() {
    // Other tests' frames must not reach this test's master-end sockets (netns docs).
    let _serial = serial();
    let Some(ns) = veth_or_loud("ecraw-decline") else {
        return;
    };
    let stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = mpsc::channel();
    let device = ns.device_iface().to_owned();
    let server = {
        let stop = stop.clone();
        ns.spawn_inside(move || {
            let mut link = RawEthernet::open(&device, TIMEOUT).unwrap();
            ready_tx.send(()).unwrap();
            let mut seen = Vec::new();
            // Declines everything, remembering the first PDU index (Ethernet 14 + EtherCAT header 2 +
            // cmd 1).
            let stats = serve_raw(&mut link, &stop, |frame| {
                seen.push(frame[17]);
                false
            });
            (stats, seen)
        })
        .unwrap()
    };
    ready_rx.recv().unwrap();
    let mut master = RawEthernet::open(ns.master_iface(), TIMEOUT).unwrap();
    master.send(&brd_frame(7)).unwrap();
    // Nothing comes back: every receive times out (bounded by a few timeouts).
    let mut buf = [0u8; 1518];
    for _ in 0..3 {
        match master.recv(&mut buf).unwrap() {
            None => {}
            Some(n) => assert_eq!(buf[6] & 0x02, 0, "unexpected reply of {n} bytes"),
        }
    }
    stop.store(true, Ordering::Release);
    let (stats, seen) = server.join().unwrap();
    let stats = stats.unwrap();
    assert_eq!(seen, vec![7]);
    assert_eq!((stats.declined, stats.served), (1, 0), "{stats:?}");
}

#[test]
fn opening_a_missing_interface_names_it() {
    let err = RawEthernet::open("tandem-nope0", TIMEOUT).unwrap_err();
    match &err {
        RawLinkError::InterfaceNotFound { iface, available } => {
            assert_eq!(iface, "tandem-nope0");
            assert!(available.iter().any(|i| i == "lo"), "{available:?}");
        }
        other => panic!("{other:?}"),
    }
    assert!(err.to_string().contains("tandem-nope0"));
}

/// The real proof: ethercrab 0.7.1's own `tx_rx_task` on the master end brings three emulated
/// ESCs to OP over the veth pair (`docs/protocols/ethercat.md` §1.2, §3.2).
#[test]
fn ethercrab_enumerates_three_escs_over_veth_and_reaches_op() {
    static PDU_STORAGE: PduStorage<16, { PduStorage::element_size(1100) }> = PduStorage::new();

    // Other tests' frames must not reach this test's master-end sockets (netns docs).
    let _serial = serial();
    let Some(ns) = veth_or_loud("ecraw-crab") else {
        return;
    };
    let emulator = Emulator::start(&ns, line(3));

    let (tx, rx, pdu_loop) = PDU_STORAGE.try_split().expect("split once");
    let master_iface = ns.master_iface().to_owned();
    // The TX/RX future returns only when the MainDevice releases it (an unsafe call this test
    // avoids) or the link fails: the thread is left behind, it ends when the pair is deleted or
    // the test binary exits.
    let task = ethercrab::std::tx_rx_task(&master_iface, tx, rx).expect("open master socket");
    let txrx = std::thread::spawn(move || futures_lite::future::block_on(task).map(drop));

    // Generous timeouts: a loaded CI machine must not fail the test (no timing assertions).
    let md = MainDevice::new(
        pdu_loop,
        Timeouts {
            state_transition: Duration::from_secs(10),
            // A reply later than this kills ethercrab 0.7.1's TX/RX task (a late frame matches
            // no waiting PDU), so it is long enough for any scheduling hiccup.
            pdu: Duration::from_secs(2),
            eeprom: Duration::from_secs(2),
            wait_loop_delay: Duration::from_millis(1),
            mailbox_echo: Duration::from_secs(1),
            mailbox_response: Duration::from_secs(5),
        },
        MainDeviceConfig {
            dc_static_sync_iterations: 0,
            retry_behaviour: RetryBehaviour::Count(3),
        },
    );

    let outcome = futures_lite::future::block_on(async {
        let group = md
            .init_single_group::<4, 64>(ethercrab::std::ethercat_now)
            .await?;
        assert_eq!(md.num_subdevices(), 3);
        assert_eq!(group.len(), 3);
        let identities: Vec<_> = group
            .iter(&md)
            .map(|s| {
                let id = s.identity();
                (id.vendor_id, id.product_id, id.revision, id.serial)
            })
            .collect();
        assert_eq!(
            identities,
            vec![
                (VENDOR, PRODUCT, 1, 1),
                (VENDOR, PRODUCT, 1, 2),
                (VENDOR, PRODUCT, 1, 3)
            ]
        );
        let addresses: Vec<u16> = group.iter(&md).map(|s| s.configured_address()).collect();
        assert_eq!(addresses, vec![0x1000, 0x1001, 0x1002]);

        let group = group.into_op(&md).await?;
        md.wait_for_state(ethercrab::SubDeviceState::Op).await?;
        // One cyclic exchange: no PDI (no PDOs), but the AL status of every device rides along.
        let response = group.tx_rx(&md).await?;
        assert!(response.all_op(), "{response:?}");
        Ok::<(), ethercrab::error::Error>(())
    });

    let (stats, escs) = emulator.stop();
    let states: Vec<(u16, u16)> = escs
        .iter()
        .map(|e| (e.station_address(), e.al_status()))
        .collect();
    if let Err(e) = outcome {
        let task = if txrx.is_finished() {
            format!("ended with {:?}", txrx.join())
        } else {
            "still running".to_owned()
        };
        panic!(
            "ethercrab: {e:?}; its TX/RX task {task}; emulator {stats:?}, (station, AL status) \
             {states:?}"
        );
    }
    assert!(escs.iter().all(|e| e.al_status() == 8), "{states:?}");
    let addresses: Vec<u16> = escs.iter().map(Esc::station_address).collect();
    assert_eq!(addresses, vec![0x1000, 0x1001, 0x1002]);
    assert!(stats.served > 10, "{stats:?}");
    assert_eq!((stats.declined, stats.send_errors), (0, 0), "{stats:?}");
}

#[test]
fn serve_raw_idle_runs_the_duty_on_the_clock_s_ticks_and_answers_between_them() {
    let _serial = serial();
    let Some(ns) = veth_or_loud("ecraw-idle") else {
        return;
    };
    let clock = tandem_hal::ManualClock::new();
    let tick = Duration::from_millis(1);
    let stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = mpsc::channel();
    let (idle_tx, idle_rx) = mpsc::channel();
    let device = ns.device_iface().to_owned();
    let server = {
        let stop = stop.clone();
        let clock = clock.clone();
        ns.spawn_inside(move || {
            let mut link = RawEthernet::open(&device, TIMEOUT).unwrap();
            let mut escs = line(1);
            ready_tx.send(()).unwrap();
            tandem_ethercat_emulator::serve_raw_idle(
                &mut link,
                &stop,
                &clock,
                tick,
                |frame| chain(&mut escs, frame).is_ok(),
                |now| idle_tx.send(now).unwrap(),
            )
        })
        .unwrap()
    };
    ready_rx.recv().unwrap();
    // A frame is answered while the manual clock stands still; its reply also shows that the
    // loop (and its first deadline, a tick after the start) is running.
    let mut master = RawEthernet::open(ns.master_iface(), TIMEOUT).unwrap();
    master.send(&brd_frame(3)).unwrap();
    let reply = next_reply(&mut master);
    assert_eq!(reply[17], 3);
    let t0 = tandem_hal::Clock::now(&clock);
    // One tick of manual time: one duty, at that time.
    clock.advance(tick);
    assert_eq!(idle_rx.recv().unwrap(), t0 + tick);
    // Ten ticks at once: one duty, not a burst of ten; the next deadline is a tick later.
    clock.advance(tick * 10);
    assert_eq!(idle_rx.recv().unwrap(), t0 + tick * 11);
    clock.advance(tick);
    assert_eq!(idle_rx.recv().unwrap(), t0 + tick * 12);
    stop.store(true, Ordering::Release);
    // The server sees the stop at its next wake (the tick's wait on the wall clock).
    let stats = server.join().unwrap().unwrap();
    assert_eq!(stats.ticks, 3, "{stats:?}");
    assert_eq!(stats.served, 1, "{stats:?}");
    assert!(idle_rx.try_recv().is_err(), "no duty without manual time");
}
