//! The transports: frames and the UDP framing (golden bytes of Python's
//! `struct.pack('<HB8s', ...)`), the in-memory broadcast bus, UdpBus on real loopback sockets
//! (port 0), SocketCanBus's typed error on a kernel without CAN.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use std::net::{SocketAddr, UdpSocket};

use std::time::Duration;
use tandem_canopen::bus::MEM_QUEUE_CAPACITY;
use tandem_canopen::frame::UDP_FRAME_LEN;

use tandem_canopen::{
    BusError, CanBus, CanFrame, FrameError, MemBus, SocketCanBus, UDP_MAX_SKIPPED_PER_RECV, UdpBus,
};
use tandem_hal::{Error, ErrorKind};

fn loopback() -> SocketAddr {
    "127.0.0.1:0".parse().unwrap()
}

/// Receives the next frame: loopback UDP delivers during `send_to`, but give the kernel a few
/// scheduler turns (no sleeping) before calling it lost.
fn recv(bus: &mut impl CanBus) -> Option<CanFrame> {
    for _ in 0..10_000 {
        if let Some(frame) = bus.try_recv().unwrap() {
            return Some(frame);
        }
        std::thread::yield_now();
    }
    None
}

#[test]
fn frames_are_validated() {
    let f = CanFrame::new(0x601, &[0x40, 0x00, 0x10, 0x00]).unwrap();
    assert_eq!(f.id(), 0x601);
    assert_eq!(f.len(), 4);
    assert_eq!(f.data(), &[0x40, 0x00, 0x10, 0x00]);
    assert_eq!(f.raw_data(), [0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0]);
    assert_eq!(f.to_string(), "601#40001000");
    assert_eq!(
        CanFrame::new(0x800, &[]),
        Err(FrameError::IdOutOfRange { id: 0x800 })
    );
    assert_eq!(
        CanFrame::new(0x100, &[0; 9]),
        Err(FrameError::TooLong { len: 9 })
    );
    assert!(CanFrame::new(0x7FF, &[0; 8]).is_ok());
    assert!(CanFrame::new(0x080, &[]).unwrap().is_empty());
    // Bytes beyond len are cleared, so equal payloads compare equal.
    let a = CanFrame::from_parts(0x181, 2, [1, 2, 3, 4, 5, 6, 7, 8]).unwrap();
    assert_eq!(a, CanFrame::new(0x181, &[1, 2]).unwrap());
    assert_eq!(
        CanFrame::from_parts(0x181, 9, [0; 8]),
        Err(FrameError::TooLong { len: 9 })
    );
    assert_eq!(FrameError::TooLong { len: 9 }.kind(), ErrorKind::Protocol);
}

#[test]
fn udp_framing_matches_python_struct_pack() {
    // struct.pack('<HB8s', 0x601, 8, bytes([0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0]))
    let f = CanFrame::new(0x601, &[0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0]).unwrap();
    assert_eq!(
        f.to_udp(),
        [
            0x01, 0x06, 0x08, 0x40, 0x00, 0x10, 0x00, 0x00, 0x00, 0x00, 0x00
        ]
    );
    // struct.pack('<HB8s', 0x080, 0, b'') - SYNC: the data padded with zeros.
    let sync = CanFrame::new(0x080, &[]).unwrap();
    assert_eq!(sync.to_udp(), [0x80, 0x00, 0x00, 0, 0, 0, 0, 0, 0, 0, 0]);
    // struct.pack('<HB8s', 0x705, 1, b'\x7f')
    let hb = [0x05, 0x07, 0x01, 0x7F, 0, 0, 0, 0, 0, 0, 0];
    assert_eq!(
        CanFrame::from_udp(&hb).unwrap(),
        CanFrame::new(0x705, &[0x7F]).unwrap()
    );
    for bad in [&hb[..10], &[0u8; 12][..], &[][..]] {
        assert_eq!(
            CanFrame::from_udp(bad),
            Err(FrameError::BadDatagramLength { len: bad.len() })
        );
    }
    let mut wide = hb;
    wide[1] = 0x08;
    assert_eq!(
        CanFrame::from_udp(&wide),
        Err(FrameError::IdOutOfRange { id: 0x805 })
    );
    let mut long = hb;
    long[2] = 9;
    assert_eq!(
        CanFrame::from_udp(&long),
        Err(FrameError::TooLong { len: 9 })
    );
}

#[test]
fn mem_bus_broadcasts_to_every_other_endpoint_in_order() {
    let hub = MemBus::new();
    let mut a = hub.endpoint();
    let mut b = hub.endpoint();
    let mut c = hub.endpoint();
    let f1 = CanFrame::new(0x000, &[0x01, 0x00]).unwrap();
    let f2 = CanFrame::new(0x080, &[]).unwrap();
    a.send(&f1).unwrap();
    b.send(&f2).unwrap();
    assert_eq!(a.try_recv().unwrap(), Some(f2), "a sees b's frame only");
    assert_eq!(a.try_recv().unwrap(), None);
    assert_eq!(b.try_recv().unwrap(), Some(f1));
    assert_eq!(b.try_recv().unwrap(), None);
    assert_eq!(c.try_recv().unwrap(), Some(f1));
    assert_eq!(c.try_recv().unwrap(), Some(f2));
    assert_eq!(c.try_recv().unwrap(), None);
    assert_eq!(hub.frames_sent(), 2);
    assert_eq!(a.stats().sent, 1);
    assert_eq!(c.stats().received, 2);

    // A late endpoint sees only later frames; a dropped one no longer receives.
    let mut d = hub.endpoint();
    drop(c);
    hub.inject(&f1);
    assert_eq!(d.try_recv().unwrap(), Some(f1));
    assert_eq!(a.try_recv().unwrap(), Some(f1), "inject reaches everyone");
}

#[test]
fn mem_bus_unplugged_endpoints_fail_and_lose_frames() {
    let hub = MemBus::new();
    let mut a = hub.endpoint();
    let mut b = hub.endpoint();
    let f = CanFrame::new(0x181, &[1]).unwrap();
    b.set_unplugged(true);
    a.send(&f).unwrap();
    let err = b.try_recv().unwrap_err();
    assert!(matches!(err, BusError::Unplugged { endpoint: 1 }));
    assert_eq!(err.kind(), ErrorKind::Disconnected);
    assert!(b.send(&f).is_err());
    b.set_unplugged(false);
    assert_eq!(
        b.try_recv().unwrap(),
        None,
        "frames sent meanwhile are lost"
    );
    a.send(&f).unwrap();
    assert_eq!(b.try_recv().unwrap(), Some(f));
}

#[test]
fn mem_bus_queues_are_bounded() {
    let hub = MemBus::new();
    let mut a = hub.endpoint();
    let mut b = hub.endpoint();
    let f = CanFrame::new(0x181, &[1]).unwrap();
    for _ in 0..MEM_QUEUE_CAPACITY + 10 {
        a.send(&f).unwrap();
    }
    assert_eq!(b.stats().dropped, 10);
    let mut n = 0;
    while b.try_recv().unwrap().is_some() {
        n += 1;
    }
    assert_eq!(n, MEM_QUEUE_CAPACITY);
}

#[test]
fn udp_bus_carries_frames_between_loopback_sockets() {
    let mut a = UdpBus::bind(loopback()).unwrap();
    let mut b = UdpBus::bind(loopback()).unwrap();
    let mut c = UdpBus::bind(loopback()).unwrap();
    a.add_peer(b.local_addr().unwrap());
    a.add_peer(c.local_addr().unwrap());
    a.add_peer(c.local_addr().unwrap());
    assert_eq!(a.peers().len(), 2);
    b.add_peer(a.local_addr().unwrap());
    c.add_peer(a.local_addr().unwrap());

    let frames = [
        CanFrame::new(0x601, &[0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0]).unwrap(),
        CanFrame::new(0x080, &[]).unwrap(),
        CanFrame::new(0x7FF, &[1, 2, 3]).unwrap(),
    ];
    for f in &frames {
        a.send(f).unwrap();
    }
    for f in &frames {
        assert_eq!(recv(&mut b).as_ref(), Some(f));
        assert_eq!(recv(&mut c).as_ref(), Some(f));
    }
    assert_eq!(b.try_recv().unwrap(), None);
    b.send(&frames[2]).unwrap();
    assert_eq!(recv(&mut a), Some(frames[2]));
    assert_eq!(c.try_recv().unwrap(), None, "c is not b's peer");
    assert_eq!(a.stats().sent, 3);
    assert_eq!(b.stats().received, 3);
}

#[test]
fn udp_bus_counts_and_drops_malformed_datagrams() {
    let mut bus = UdpBus::bind(loopback()).unwrap();
    let to = bus.local_addr().unwrap();
    let raw = UdpSocket::bind(loopback()).unwrap();
    bus.add_peer(raw.local_addr().unwrap());
    let good = CanFrame::new(0x285, &[9, 8, 7, 6]).unwrap();
    let mut wide = good.to_udp();
    wide[1] = 0xF0;
    let mut long = good.to_udp();
    long[2] = 12;
    let bad: [&[u8]; 5] = [&[], &[1, 2, 3], &[0; UDP_FRAME_LEN + 1], &wide, &long];
    for datagram in bad {
        raw.send_to(datagram, to).unwrap();
    }
    raw.send_to(&good.to_udp(), to).unwrap();
    assert_eq!(recv(&mut bus), Some(good));
    assert_eq!(bus.stats().malformed, 5);
    assert_eq!(bus.try_recv().unwrap(), None);
}

#[test]
fn udp_bus_hears_only_its_peers_unless_it_learns() {
    let mut bus = UdpBus::bind(loopback()).unwrap();
    let to = bus.local_addr().unwrap();
    let peer = UdpSocket::bind(loopback()).unwrap();
    let stranger = UdpSocket::bind(loopback()).unwrap();
    bus.add_peer(peer.local_addr().unwrap());
    let frame = CanFrame::new(0x601, &[0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0]).unwrap();
    stranger.send_to(&frame.to_udp(), to).unwrap();
    stranger.send_to(&frame.to_udp(), to).unwrap();
    peer.send_to(&frame.to_udp(), to).unwrap();
    assert_eq!(recv(&mut bus), Some(frame));
    assert_eq!(bus.stats().foreign, 2);
    assert_eq!(bus.stats().received, 1);
    assert_eq!(bus.peers(), [peer.local_addr().unwrap()]);

    // Learning: the stranger is heard and becomes a peer.
    bus.learn_peers(true);
    stranger.send_to(&frame.to_udp(), to).unwrap();
    assert_eq!(recv(&mut bus), Some(frame));
    assert_eq!(bus.stats().foreign, 2);
    assert!(bus.peers().contains(&stranger.local_addr().unwrap()));
}

#[test]
fn a_udp_flood_is_read_a_bounded_number_at_a_time() {
    let mut bus = UdpBus::bind(loopback()).unwrap();
    let to = bus.local_addr().unwrap();
    let stranger = UdpSocket::bind(loopback()).unwrap();
    let flood = 4 * UDP_MAX_SKIPPED_PER_RECV;
    let frame = CanFrame::new(0x080, &[]).unwrap();
    for _ in 0..flood {
        stranger.send_to(&frame.to_udp(), to).unwrap();
    }
    bus.wait_readable(Duration::from_secs(5)).unwrap();
    // One call reads at most the bound, then hands control back.
    assert_eq!(bus.try_recv().unwrap(), None);
    let read = bus.stats().foreign;
    assert!(
        (1..=UDP_MAX_SKIPPED_PER_RECV as u64).contains(&read),
        "{read} datagrams in one call"
    );
    // The rest is read by later calls.
    let mut calls = 1;
    while bus.stats().foreign < flood as u64 {
        bus.wait_readable(Duration::from_secs(5)).unwrap();
        let _ = bus.try_recv().unwrap();
        calls += 1;
        assert!(calls < 10 * flood, "the flood was lost");
    }
}

#[test]
fn socketcan_open_fails_with_a_typed_error_without_kernel_can() {
    // This kernel has no AF_CAN and no vcan (`docs/protocols/canopen.md` §1.2): opening must fail with
    // a typed, explained error rather than panic. On a machine with vcan0 up it opens.
    match SocketCanBus::open("vcan0") {
        Ok(bus) => assert_eq!(bus.interface(), "vcan0"),
        Err(err) => {
            assert!(
                matches!(&err, BusError::NoCanInterface { interface, .. } if interface == "vcan0"),
                "{err:?}"
            );
            assert_eq!(err.kind(), ErrorKind::Disconnected);
            assert!(err.to_string().contains("vcan0"), "{err}");
            assert!(std::error::Error::source(&err).is_some());
        }
    }
    assert!(matches!(
        SocketCanBus::open("no-such-can-interface"),
        Err(BusError::NoCanInterface { .. })
    ));
}
