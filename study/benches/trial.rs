//! The main job's speed: one whole trial of the virtual user study in lockstep (settling plus
//! 60 s scored: about 70,000 control cycles of the devices, the controller, the scenario, the
//! operator and the Eq. 8 index), as `tandem sim` runs it.
#![allow(missing_docs, clippy::unwrap_used, clippy::expect_used)]

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use tandem_rig::RigConfig;
use tandem_study::{OperatorKind, run_trial};

fn trial(c: &mut Criterion) {
    let config = RigConfig::embedded_default().unwrap().study_rig();
    let mut group = c.benchmark_group("trial");
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(8));
    for kind in [OperatorKind::Expert, OperatorKind::Novice] {
        let mut seed = 0;
        group.bench_function(format!("60 s {}", kind.as_str()), |b| {
            b.iter(|| {
                seed += 1;
                black_box(run_trial(&config, kind, seed, &mut ()).unwrap().score)
            });
        });
    }
    group.finish();
}

criterion_group!(benches, trial);
criterion_main!(benches);
