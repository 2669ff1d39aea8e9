//! The node scan against emulated drives on an in-memory bus, on a manual clock.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use core::time::Duration;

use tandem_canopen::{CanBus, CanOpenDriveEmulator, DriveEmulatorConfig, MemBus, Scanner};
use tandem_hal::{Clock, ManualClock};

#[test]
fn the_scan_finds_each_drive_with_its_identity_and_name() {
    let hub = MemBus::new();
    let mut master = hub.endpoint();
    let mut drives: Vec<_> = [3u8, 5, 9]
        .into_iter()
        .map(|node| {
            CanOpenDriveEmulator::new(hub.endpoint(), DriveEmulatorConfig::new(node)).unwrap()
        })
        .collect();
    let clock = ManualClock::new();
    // Let the drives boot.
    for drive in &mut drives {
        drive.step(clock.now()).unwrap();
    }
    while master.try_recv().unwrap().is_some() {}

    let mut scanner = Scanner::new(Duration::from_millis(20));
    let mut out = Vec::new();
    scanner.start(clock.now(), &mut out);
    let mut cycles = 0;
    while !scanner.done() {
        for frame in out.drain(..) {
            master.send(&frame).unwrap();
        }
        clock.advance(Duration::from_millis(1));
        for drive in &mut drives {
            drive.step(clock.now()).unwrap();
        }
        while let Some(frame) = master.try_recv().unwrap() {
            scanner.handle(&frame, clock.now(), &mut out);
        }
        scanner.poll(clock.now(), &mut out);
        cycles += 1;
        assert!(cycles < 1000, "the scan never ends");
    }
    let found: Vec<_> = scanner.found().cloned().collect();
    assert_eq!(found.iter().map(|n| n.node).collect::<Vec<_>>(), [3, 5, 9]);
    for node in &found {
        assert_eq!(node.profile(), 402, "{node:?}");
        assert_eq!(
            node.identity[3],
            u32::from(node.node),
            "serial = node id: {node:?}"
        );
        assert_eq!(node.name.as_deref(), Some("tandem CiA 402 drive emulator"));
    }
    // The empty ids time out once: the whole scan takes about one timeout per read.
    assert!(cycles < 200, "{cycles} ms");
}

#[test]
fn an_empty_bus_gives_an_empty_scan() {
    let hub = MemBus::new();
    let mut master = hub.endpoint();
    let clock = ManualClock::new();
    let mut scanner = Scanner::new(Duration::from_millis(10));
    let mut out = Vec::new();
    scanner.start(clock.now(), &mut out);
    assert_eq!(out.len(), 127);
    for frame in out.drain(..) {
        master.send(&frame).unwrap();
    }
    clock.advance(Duration::from_millis(11));
    scanner.poll(clock.now(), &mut out);
    assert!(scanner.done());
    assert_eq!(scanner.found().count(), 0);
}
