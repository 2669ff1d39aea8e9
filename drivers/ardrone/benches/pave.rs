//! PaVE framing of the node-ar-drone capture (20 frames, 102747 bytes): whole, and pushed in
//! 1460-byte TCP segments through the reader.
#![allow(missing_docs, clippy::unwrap_used)]

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use tandem_ardrone::pave::{PaveReader, frames};

const FIXTURE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/node-ar-drone_pave.bin"
);

fn pave(c: &mut Criterion) {
    let bytes = std::fs::read(FIXTURE).unwrap();
    let mut group = c.benchmark_group("pave");
    group.throughput(Throughput::Bytes(bytes.len() as u64));
    group.bench_function("frames of a capture", |b| {
        b.iter(|| frames(black_box(&bytes)).filter(Result::is_ok).count());
    });
    let mut reader = PaveReader::new();
    group.bench_function("reader, 1460-byte segments", |b| {
        b.iter(|| {
            reader.reset();
            let mut count = 0;
            for segment in black_box(&bytes).chunks(1460) {
                assert_eq!(reader.push(segment), segment.len());
                while let Some(frame) = reader.next_frame() {
                    count += usize::from(frame.is_ok());
                }
            }
            count
        });
    });
    group.finish();
}

criterion_group!(benches, pave);
criterion_main!(benches);
