//! The node scan against emulated drives on an in-memory bus, on a manual clock.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use core::time::Duration;

use tandem_canopen::{CanBus, MemBus, Scanner};
use tandem_canopen_emulator::{CanOpenDriveEmulator, DriveEmulatorConfig};
use tandem_hal::{Clock, ManualClock};

#[test]
fn the_scan_finds_each_drive_with_its_identity_and_name() {
    let hub = MemBus::new();
    let mut master = hub.endpoint();
    let mut drives: Vec<_> = [3u8, 5, 9]
        .into_iter()
        .map(|node| {
            CanOpenDriveEmulator::bind(hub.endpoint(), DriveEmulatorConfig::new(node)).unwrap()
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

/// The master's end of an in-memory bus that, each time it finds nothing to receive, moves the
/// manual clock on by 1 ms and lets the emulated drives run: the blocking bring-up helpers
/// then run deterministically against them.
struct SteppedBus {
    master: tandem_canopen::MemEndpoint,
    drives: Vec<CanOpenDriveEmulator<tandem_canopen::MemEndpoint>>,
    clock: ManualClock,
}

impl CanBus for SteppedBus {
    type Error = tandem_canopen::BusError;
    fn send(&mut self, frame: &tandem_canopen::CanFrame) -> Result<(), Self::Error> {
        self.master.send(frame)
    }
    fn try_recv(&mut self) -> Result<Option<tandem_canopen::CanFrame>, Self::Error> {
        if let Some(frame) = self.master.try_recv()? {
            return Ok(Some(frame));
        }
        self.clock.advance(Duration::from_millis(1));
        for drive in &mut self.drives {
            drive.step(self.clock.now()).unwrap();
        }
        self.master.try_recv()
    }
}

fn stepped(nodes: &[u8]) -> SteppedBus {
    let hub = MemBus::new();
    let mut bus = SteppedBus {
        master: hub.endpoint(),
        drives: nodes
            .iter()
            .map(|&n| {
                CanOpenDriveEmulator::bind(hub.endpoint(), DriveEmulatorConfig::new(n)).unwrap()
            })
            .collect(),
        clock: ManualClock::new(),
    };
    // Let the drives boot; drop their boot-up messages.
    while bus.try_recv().unwrap().is_some() {}
    bus
}

#[test]
fn objects_are_read_and_written_one_at_a_time() {
    use tandem_canopen::{NodeId, SdoAbortCode, SdoError, read_object, write_object};
    let mut bus = stepped(&[2, 4]);
    let clock = bus.clock.clone();
    let timeout = Duration::from_millis(50);
    let node = |n| NodeId::new(n).unwrap();
    // Expedited: the serial number (the node id in the emulator).
    let serial = read_object(&mut bus, &clock, node(4), 0x1018, 4, timeout).unwrap();
    assert_eq!(serial.unwrap(), 4u32.to_le_bytes());
    // Segmented: the name.
    let name = read_object(&mut bus, &clock, node(2), 0x1008, 0, timeout).unwrap();
    assert_eq!(name.unwrap(), b"tandem CiA 402 drive emulator");
    // A write, read back on that drive only.
    write_object(
        &mut bus,
        &clock,
        node(2),
        0x6085,
        0,
        &777u32.to_le_bytes(),
        timeout,
    )
    .unwrap()
    .unwrap();
    let back = read_object(&mut bus, &clock, node(2), 0x6085, 0, timeout).unwrap();
    assert_eq!(back.unwrap(), 777u32.to_le_bytes());
    let other = read_object(&mut bus, &clock, node(4), 0x6085, 0, timeout).unwrap();
    assert_ne!(other.unwrap(), 777u32.to_le_bytes());
    // An object the drive does not have: its abort.
    let missing = read_object(&mut bus, &clock, node(2), 0x2345, 0, timeout).unwrap();
    let e = missing.unwrap_err();
    assert_eq!(e.abort_code(), Some(SdoAbortCode::NoObject), "{e}");
    // Nobody at node 9: a timeout, on the manual clock.
    let before = clock.now();
    let absent = read_object(&mut bus, &clock, node(9), 0x1000, 0, timeout).unwrap();
    assert!(
        matches!(absent, Err(SdoError::Timeout { .. })),
        "{absent:?}"
    );
    assert!(clock.now() - before >= timeout);
    let empty = write_object(&mut bus, &clock, node(2), 0x6085, 0, &[], timeout).unwrap();
    assert!(
        matches!(empty, Err(SdoError::BadLength { .. })),
        "{empty:?}"
    );
}
