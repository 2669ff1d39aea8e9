//! Benchmarks of the kinematics and the CLIK step (`docs/controller.md` §4), the 1 kHz hot path of the
//! whole-body controller, and of the Jacobi SVD against nalgebra's.
#![allow(missing_docs, clippy::unwrap_used)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3, Vector6};
use tandem_controller::clik::{Clik, ClikConfig, ClikLimits, ClikTarget, Pseudoinverse};
use tandem_controller::kinematics::{WHOLE_BODY_DOF, WholeBody, WholeBodyConfig, join};
use tandem_controller::svd::JacobiSvd;
use tandem_hal::BaseLimits;

const BASE_LIMITS: BaseLimits = BaseLimits {
    max_linear_speed: 1.0,
    max_angular_speed: 1.0,
    max_linear_acceleration: 1.0,
    max_angular_acceleration: 2.0,
};

fn start() -> [f64; WHOLE_BODY_DOF] {
    join([0.2, -0.1, 0.3], [0.3, 0.6, -0.2, -1.2, 0.4, 0.5, 0.1])
}

fn kinematics(c: &mut Criterion) {
    let body = WholeBody::from_config(&WholeBodyConfig::default());
    let q = start();
    c.bench_function("kinematics/whole_body_tcp", |b| {
        b.iter(|| body.tcp(black_box(&q)))
    });
    c.bench_function("kinematics/whole_body_jacobian", |b| {
        b.iter(|| body.jacobian(black_box(&q)))
    });
}

/// A CLIK cycle as the controller runs it: the target moves on a circle (0.1 m radius, about
/// 0.1 m/s, turning at 0.3 rad/s), the state follows the previous solution, so the SVD warm
/// start sees a realistic change from cycle to cycle.
fn step_bench(c: &mut Criterion, name: &str, pseudoinverse: Pseudoinverse) {
    let mut config = ClikConfig::default();
    config.pseudoinverse = pseudoinverse;
    let body = WholeBody::from_config(&WholeBodyConfig::default());
    let mut clik = Clik::new(config, body, ClikLimits::lwr4(BASE_LIMITS));
    let q0 = start();
    // The circle starts at the TCP, so the bench measures steady tracking, not a transient.
    let mut centre = body.tcp(&q0);
    centre.translation.vector -= Vector3::new(0.1, 0.0, 0.0);
    let mut q = q0;
    let mut k = 0u64;
    c.bench_function(name, |b| {
        b.iter(|| {
            k += 1;
            let t = (k % 20_000) as f64 * 1e-3;
            if k.is_multiple_of(20_000) {
                q = q0;
                clik.reset();
            }
            let offset = Vector3::new(0.1 * t.cos(), 0.1 * t.sin(), 0.05 * (0.5 * t).sin());
            let target = ClikTarget {
                pose: Isometry3::from_parts(
                    Translation3::from(centre.translation.vector + offset),
                    UnitQuaternion::from_euler_angles(0.2 * t.sin(), 0.0, 0.3 * t)
                        * centre.rotation,
                ),
                linear_velocity: Vector3::new(
                    -0.1 * t.sin(),
                    0.1 * t.cos(),
                    0.025 * (0.5 * t).cos(),
                ),
                angular_velocity: Vector3::new(0.0, 0.0, 0.3),
            };
            let s = clik.step(black_box(&q), black_box(&target), 1e-3);
            q = s.q_next;
            s.rank
        })
    });
}

fn clik_step(c: &mut Criterion) {
    step_bench(c, "clik/step_10dof_svd", Pseudoinverse::default());
    step_bench(
        c,
        "clik/step_10dof_damped",
        Pseudoinverse::Damped { damping: 0.05 },
    );
    let body = WholeBody::from_config(&WholeBodyConfig::default());
    let clik = Clik::new(ClikConfig::default(), body, ClikLimits::lwr4(BASE_LIMITS));
    let twist = Vector6::new(0.1, 0.0, -0.05, 0.0, 0.2, 0.0);
    c.bench_function("clik/solve_velocity_10dof_cold", |b| {
        b.iter(|| clik.solve_velocity(black_box(&start()), black_box(&twist)))
    });
}

fn svd(c: &mut Criterion) {
    let body = WholeBody::from_config(&WholeBodyConfig::default());
    let (_, j) = body.jacobian(&start());
    let x = Vector6::new(0.1, 0.0, -0.05, 0.0, 0.2, 0.0);
    let mode = Pseudoinverse::default();
    c.bench_function("svd/jacobi_6x10", |b| {
        b.iter(|| JacobiSvd::new(black_box(&j)).solve(&x, &mode))
    });
    let warm = *JacobiSvd::new(&j).basis();
    c.bench_function("svd/jacobi_6x10_warm", |b| {
        b.iter(|| JacobiSvd::warm(black_box(&j), &warm).solve(&x, &mode))
    });
    c.bench_function("svd/nalgebra_6x10", |b| {
        b.iter(|| {
            let svd = black_box(&j).svd(true, true);
            svd.solve(&x, 1e-3).unwrap()
        })
    });
}

criterion_group!(benches, kinematics, clik_step, svd);
criterion_main!(benches);
