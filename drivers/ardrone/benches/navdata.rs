//! Navdata codec throughput (filled in after the API commit).
#![allow(missing_docs)]

use criterion::{Criterion, criterion_group, criterion_main};

fn navdata(_c: &mut Criterion) {}

criterion_group!(benches, navdata);
criterion_main!(benches);
