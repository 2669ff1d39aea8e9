//! The driver's per-packet and per-tick work without sockets: one demo navdata packet taken
//! (decode, sequence check, state, dead reckoning) and one 30 Hz datagram built (velocity loop,
//! REF, PCMD), on a session that is flying.
#![allow(missing_docs, clippy::unwrap_used, clippy::indexing_slicing)]

use core::time::Duration;
use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use tandem_ardrone::at::Datagram;
use tandem_ardrone::navdata::{self, ControlState, Demo, DroneStateFlags, Navdata};
use tandem_ardrone::{ArDroneConfig, Session};
use tandem_hal::{DroneVelocity, MonoTime};

fn packet(sequence: u32, control_state: ControlState, ack: bool) -> Vec<u8> {
    let mut state = DroneStateFlags::NAVDATA_DEMO.with(DroneStateFlags::FLY);
    state.set(DroneStateFlags::COMMAND_ACK, ack);
    let navdata = Navdata {
        state,
        sequence,
        demo: Some(Demo {
            control_state,
            battery_percent: 80,
            altitude_mm: 2000,
            vx_mm_s: 300.0,
            psi_mdeg: 12_000.0,
            ..Demo::default()
        }),
        ..Navdata::default()
    };
    let mut out = vec![0; navdata::NAVDATA_MAX_SIZE];
    let len = navdata::encode(&navdata, &mut out).unwrap();
    out.truncate(len);
    out
}

fn session(c: &mut Criterion) {
    let mut now = MonoTime::default();
    let mut session = Session::new(&ArDroneConfig::default(), now).unwrap();
    let mut datagram = Datagram::new();
    // Play a drone through the handshake, then take off and fly forward.
    let mut seq = 0;
    let mut ack = false;
    while session.phase() != tandem_ardrone::LinkPhase::Ready {
        seq += 1;
        now += Duration::from_millis(30);
        session
            .handle_navdata(&packet(seq, ControlState::Landed, ack), now)
            .unwrap();
        session.poll_transmit(now, &mut datagram);
        let text = String::from_utf8_lossy(datagram.as_bytes()).into_owned();
        ack = text.contains("AT*CONFIG=") || (ack && !text.contains(",5,0"));
    }
    session.takeoff(now).unwrap();
    seq += 1;
    session
        .handle_navdata(&packet(seq, ControlState::Flying, false), now)
        .unwrap();
    let flying = packet(seq + 1, ControlState::Flying, false);
    // Re-feeding one packet would be dropped as stale; rewrite its sequence and checksum.
    let mut moving = flying.clone();
    c.bench_function("session/navdata demo packet taken", |b| {
        b.iter(|| {
            seq += 1;
            now += Duration::from_millis(30);
            moving.clone_from(&flying);
            restamp(&mut moving, seq);
            black_box(session.handle_navdata(black_box(&moving), now).unwrap())
        });
    });
    let velocity = DroneVelocity {
        vx: 0.5,
        yaw_rate: 0.3,
        ..DroneVelocity::ZERO
    };
    // A tick needs fresh navdata (or it sends hover): each iteration takes one packet too, so
    // the tick alone costs this minus the packet above.
    c.bench_function("session/packet + tick (velocity loop, REF + PCMD)", |b| {
        b.iter(|| {
            seq += 1;
            now += Duration::from_millis(30);
            moving.clone_from(&flying);
            restamp(&mut moving, seq);
            session.handle_navdata(&moving, now).unwrap();
            session.set_velocity(black_box(velocity), now).unwrap();
            black_box(session.poll_transmit(now, &mut datagram))
        });
    });
}

/// Writes a new sequence number and the checksum that goes with it.
fn restamp(packet: &mut [u8], sequence: u32) {
    packet[8..12].copy_from_slice(&sequence.to_le_bytes());
    let end = packet.len() - 8;
    let sum = navdata::checksum(&packet[..end]);
    packet[end + 4..].copy_from_slice(&sum.to_le_bytes());
}

criterion_group!(benches, session);
criterion_main!(benches);
