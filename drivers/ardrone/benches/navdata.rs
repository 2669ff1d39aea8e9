//! Navdata codec throughput (`docs/protocols/ardrone.md` §3): decoding the full 2120-byte capture (200 Hz in full
//! mode) and the 500-byte demo-mode packet (15 Hz), and encoding a demo packet (the emulator).
#![allow(missing_docs, clippy::unwrap_used)]

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use tandem_ardrone::navdata::{Navdata, decode, encode};

const FULL: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/node-ar-drone_navdata.bin"
));
const DEMO: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/derived_demo_mode_500B.bin"
));

fn navdata(c: &mut Criterion) {
    let mut group = c.benchmark_group("navdata");

    group.throughput(Throughput::Bytes(FULL.len() as u64));
    group.bench_function("decode full 2120 B", |b| {
        b.iter(|| decode(black_box(FULL)).unwrap());
    });

    group.throughput(Throughput::Bytes(DEMO.len() as u64));
    group.bench_function("decode demo 500 B", |b| {
        b.iter(|| decode(black_box(DEMO)).unwrap());
    });

    // The demo option alone (vision_detect has no decoder, so it is not re-encoded).
    let demo: Navdata = decode(DEMO).unwrap();
    let mut out = [0_u8; 256];
    let len = encode(&demo, &mut out).unwrap();
    group.throughput(Throughput::Bytes(len as u64));
    group.bench_function("encode demo 172 B", |b| {
        b.iter(|| encode(black_box(&demo), &mut out).unwrap());
    });
    group.finish();
}

criterion_group!(benches, navdata);
criterion_main!(benches);
