//! Benchmarks of the per-cycle paths of the mapping, the force feedback and the camera tracker,
//! each run once per 1 kHz control cycle (`docs/controller.md` §2, §3, §5).
#![allow(missing_docs, clippy::unwrap_used)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Isometry3, Vector3};
use tandem_controller::feedback::{FeedbackConfig, boundary_force};
use tandem_controller::mapping::{MappingConfig, WorkspaceMapping};
use tandem_controller::tracking::{CameraTracker, TrackingConfig};
use tandem_hal::{CameraLimits, DroneState, FlightState, MonoTime};

fn mapping_step(c: &mut Criterion) {
    let mut mapping = WorkspaceMapping::new(MappingConfig::default()).unwrap();
    // Outside the bubble and twisted beyond the dead band: every branch of the step runs.
    let tip = Isometry3::new(
        Vector3::new(0.07, -0.02, 0.03),
        Vector3::new(0.1, -0.2, 0.5),
    );
    let v = Vector3::new(0.01, 0.02, -0.01);
    let w = Vector3::new(0.0, 0.1, 0.2);
    c.bench_function("mapping/step", |b| {
        b.iter(|| mapping.step(black_box(&tip), black_box(&v), black_box(&w), 0.001))
    });
}

fn feedback(c: &mut Criterion) {
    let feedback = FeedbackConfig::default();
    let mapping = MappingConfig::default();
    let p = Vector3::new(0.06, 0.01, 0.0);
    let v = Vector3::new(0.05, -0.02, 0.01);
    c.bench_function("feedback/spring_damper", |b| {
        b.iter(|| {
            boundary_force(
                black_box(&feedback),
                black_box(&mapping),
                black_box(&p),
                black_box(&v),
                3.3,
            )
        })
    });
}

fn tracking(c: &mut Criterion) {
    let tracker = CameraTracker::new(TrackingConfig::default()).unwrap();
    let mapping = WorkspaceMapping::new(MappingConfig::default()).unwrap();
    let camera = mapping
        .map(&Isometry3::identity(), &Vector3::zeros(), &Vector3::zeros())
        .camera;
    let mount = tandem_sim::SimDroneConfig::default().camera_mount();
    let drone = DroneState {
        stamp: MonoTime::ZERO,
        flight: FlightState::Flying,
        battery: 0.9,
        battery_low: false,
        pose: Isometry3::new(Vector3::new(2.5, 0.3, 4.0), Vector3::z() * 2.9),
        velocity: Vector3::new(0.1, 0.0, 0.0),
        yaw_rate: 0.05,
        camera_mount: mount,
    };
    let limits = CameraLimits {
        max_horizontal_speed: 2.0,
        max_vertical_speed: 0.7,
        max_yaw_rate: 1.745,
    };
    let v = Vector3::new(0.1, 0.05, 0.0);
    c.bench_function("tracking/command", |b| {
        b.iter(|| {
            tracker.command(
                black_box(&drone),
                black_box(&camera),
                black_box(&v),
                black_box(0.05),
                &limits,
            )
        })
    });
}

criterion_group!(benches, mapping_step, feedback, tracking);
criterion_main!(benches);
