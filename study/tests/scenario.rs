#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]
//! The paper's virtual scenario (paper Sect. IV / Eq. 8, `docs/controller.md` §8): the index of Eq. 8 branch
//! by branch, the score, and the potential field's guarantees (the sphere never leaves the
//! arena, every limit holds, the same seed gives the same trajectory).

use core::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

use nalgebra::Vector3;
use proptest::prelude::*;
use serde::Deserialize;
use serde::de::IntoDeserializer;
use serde::de::value::{Error as ValueError, MapDeserializer};
use tandem_study::{
    IndexConfig, Scenario, ScenarioConfig, ScoreAccumulator, Sphere, TaskIndex, task_index,
};
use tandem_test_support::{CountingAllocator, counted};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

const EPS: f64 = 1e-9;

/// One change to a configuration, for tables of bad values.
type Edit<T> = fn(&mut T);

/// The default scenario configuration with `edit` applied (the struct is non-exhaustive).
fn scenario_with(edit: impl FnOnce(&mut ScenarioConfig)) -> ScenarioConfig {
    let mut config = ScenarioConfig::default();
    edit(&mut config);
    config
}

/// The default index constants with `edit` applied.
fn index_with(edit: impl FnOnce(&mut IndexConfig)) -> IndexConfig {
    let mut config = IndexConfig::default();
    edit(&mut config);
    config
}

fn sphere_at(centre: Vector3<f64>, spot_yaw: f64) -> Sphere {
    Sphere {
        centre,
        velocity: Vector3::zeros(),
        acceleration: Vector3::zeros(),
        radius: 0.15,
        spot_yaw,
        spot_yaw_rate: 0.0,
        spot_yaw_acceleration: 0.0,
    }
}

/// A sphere away from the origin with its spot turned, so that no test passes by axis luck.
fn test_sphere() -> Sphere {
    sphere_at(Vector3::new(1.2, -0.7, 0.9), 0.7)
}

/// The TCP at horizontal angle `alpha` from the spot's normal (counter-clockwise), horizontal
/// distance `horizontal` and height `dz` above the centre.
fn tcp_at(sphere: &Sphere, alpha: f64, horizontal: f64, dz: f64) -> Vector3<f64> {
    let heading = sphere.spot_yaw + alpha;
    sphere.centre + Vector3::new(horizontal * heading.cos(), horizontal * heading.sin(), dz)
}

fn index(tcp: &Vector3<f64>, sphere: &Sphere) -> TaskIndex {
    task_index(&IndexConfig::default(), tcp, sphere)
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-12
}

// --- Eq. 8 --------------------------------------------------------------------------------

#[test]
fn index_within_d0_falls_linearly_with_alpha() {
    let s = test_sphere();
    // 45 degrees, D = 0.2 m: 1 - (pi/4) / (pi/2) = 0.5.
    let i = index(&tcp_at(&s, FRAC_PI_4, 0.2, 0.0), &s);
    assert!(close(i.alpha, FRAC_PI_4), "{i:?}");
    assert!(close(i.distance, 0.2), "{i:?}");
    assert!(close(i.value, 0.5), "{i:?}");
    // The other side of the normal scores the same.
    let j = index(&tcp_at(&s, -FRAC_PI_4, 0.2, 0.0), &s);
    assert!(close(j.alpha, FRAC_PI_4) && close(j.value, 0.5), "{j:?}");
    // On the normal: full marks.
    let k = index(&tcp_at(&s, 0.0, 0.3, 0.0), &s);
    assert!(close(k.alpha, 0.0) && close(k.value, 1.0), "{k:?}");
    // 30 degrees: 1 - 1/3.
    let l = index(&tcp_at(&s, PI / 6.0, 0.1, 0.0), &s);
    assert!(close(l.value, 2.0 / 3.0), "{l:?}");
}

#[test]
fn index_beyond_d0_falls_as_d0_over_d() {
    let s = test_sphere();
    // 45 degrees, D = 0.8 m: 0.5 x 0.4 / 0.8 = 0.25.
    let i = index(&tcp_at(&s, FRAC_PI_4, 0.8, 0.0), &s);
    assert!(close(i.distance, 0.8) && close(i.value, 0.25), "{i:?}");
    // On the normal, 2 m out: 0.4 / 2 = 0.2.
    let j = index(&tcp_at(&s, 0.0, 2.0, 0.0), &s);
    assert!(close(j.value, 0.2), "{j:?}");
}

#[test]
fn index_distance_is_three_dimensional() {
    let s = test_sphere();
    // 0.3 m out along the normal and 0.4 m up: D = 0.5 m, alpha = 0, value 0.4 / 0.5.
    let i = index(&tcp_at(&s, 0.0, 0.3, 0.4), &s);
    assert!(close(i.alpha, 0.0), "{i:?}");
    assert!(close(i.distance, 0.5), "{i:?}");
    assert!(close(i.value, 0.8), "{i:?}");
}

#[test]
fn index_is_zero_off_the_spot_side() {
    let s = test_sphere();
    let i = index(&tcp_at(&s, 100f64.to_radians(), 0.2, 0.0), &s);
    assert!(close(i.alpha, 100f64.to_radians()), "{i:?}");
    assert_eq!(i.value, 0.0);
    // Exactly at alpha_0.
    let j = index(&tcp_at(&s, FRAC_PI_2, 0.2, 0.0), &s);
    assert_eq!(j.value, 0.0, "{j:?}");
    // Right behind: alpha = pi.
    let k = index(&tcp_at(&s, PI, 0.2, 0.0), &s);
    assert!(close(k.alpha, PI) && k.value == 0.0, "{k:?}");
}

#[test]
fn index_straight_above_or_below_is_on_no_side() {
    let s = test_sphere();
    for dz in [0.3, -0.3] {
        let i = index(&(s.centre + Vector3::new(0.0, 0.0, dz)), &s);
        assert_eq!(i.alpha, FRAC_PI_2, "{i:?}");
        assert!(close(i.distance, 0.3));
        assert_eq!(i.value, 0.0);
    }
    // At the centre itself.
    let c = index(&s.centre, &s);
    assert_eq!((c.alpha, c.distance, c.value), (FRAC_PI_2, 0.0, 0.0));
    // With alpha_0 = pi, pi/2 scores half.
    let wide = index_with(|c| c.alpha_0 = PI);
    let w = task_index(&wide, &(s.centre + Vector3::new(0.0, 0.0, 0.3)), &s);
    assert!(close(w.value, 0.5), "{w:?}");
}

#[test]
fn index_is_continuous_at_d0_and_alpha0() {
    let s = test_sphere();
    let d0 = IndexConfig::default().d_0;
    let at = index(&tcp_at(&s, 0.4, d0, 0.0), &s).value;
    let below = index(&tcp_at(&s, 0.4, d0 - 1e-7, 0.0), &s).value;
    let above = index(&tcp_at(&s, 0.4, d0 + 1e-7, 0.0), &s).value;
    assert!(close(at, 1.0 - 0.4 / FRAC_PI_2));
    assert!((at - below).abs() < 1e-6 && (at - above).abs() < 1e-6);
    assert!(above < at);
    for d in [0.2, 1.0] {
        let inside = index(&tcp_at(&s, FRAC_PI_2 - 1e-7, d, 0.0), &s).value;
        assert!(inside > 0.0 && inside < 1e-6, "{inside}");
    }
}

#[test]
fn index_with_custom_constants() {
    let s = test_sphere();
    let config = index_with(|c| {
        c.alpha_0 = PI / 3.0;
        c.d_0 = 0.5;
    });
    // 30 degrees of 60, D = 1 m: 0.5 x 0.5 / 1.
    let i = task_index(&config, &tcp_at(&s, PI / 6.0, 1.0, 0.0), &s);
    assert!(close(i.value, 0.25), "{i:?}");
    // 30 degrees of 60, D = 0.45 m <= D_0: 0.5.
    let j = task_index(&config, &tcp_at(&s, PI / 6.0, 0.45, 0.0), &s);
    assert!(close(j.value, 0.5), "{j:?}");
    // 70 degrees is beyond 60.
    let k = task_index(&config, &tcp_at(&s, 70f64.to_radians(), 0.2, 0.0), &s);
    assert_eq!(k.value, 0.0);
}

#[test]
fn index_of_non_finite_inputs_is_zero() {
    let s = test_sphere();
    for tcp in [
        Vector3::new(f64::NAN, 0.0, 0.9),
        Vector3::new(f64::INFINITY, -0.7, 0.9),
        Vector3::new(1.5, -0.7, f64::NEG_INFINITY),
    ] {
        let i = index(&tcp, &s);
        assert_eq!(i.value, 0.0, "{tcp:?}: {i:?}");
    }
    let broken = sphere_at(s.centre, f64::NAN);
    assert_eq!(index(&tcp_at(&s, 0.0, 0.2, 0.0), &broken).value, 0.0);
    let nowhere = sphere_at(Vector3::new(f64::NAN, 0.0, 0.0), 0.0);
    assert_eq!(index(&Vector3::zeros(), &nowhere).value, 0.0);
}

#[test]
fn index_config_validation_names_the_key() {
    assert!(IndexConfig::default().validate().is_ok());
    let cases: [(Edit<IndexConfig>, &str); 4] = [
        (|c| c.alpha_0 = 0.0, "alpha_0"),
        (|c| c.alpha_0 = 3.5, "alpha_0"),
        (|c| c.d_0 = -0.1, "d_0"),
        (|c| c.d_0 = f64::NAN, "d_0"),
    ];
    for (edit, key) in cases {
        let config = index_with(edit);
        assert_eq!(config.validate().unwrap_err().key, key, "{config:?}");
    }
}

#[test]
fn spot_normal_is_the_horizontal_unit_heading() {
    let s = sphere_at(Vector3::zeros(), FRAC_PI_2);
    let n = s.spot_normal();
    assert!((n - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-15);
    assert!((test_sphere().spot_normal().norm() - 1.0).abs() < 1e-15);
}

// --- the score ----------------------------------------------------------------------------

#[test]
fn score_accumulator_means() {
    let empty = ScoreAccumulator::default();
    assert_eq!(empty.samples(), 0);
    assert_eq!(
        (
            empty.mean_index(),
            empty.score(),
            empty.mean_distance(),
            empty.mean_alpha()
        ),
        (0.0, 0.0, 0.0, 0.0)
    );

    let mut acc = ScoreAccumulator::default();
    for (alpha, distance, value) in [(0.0, 0.25, 1.0), (0.5, 0.5, 0.5), (1.0, 1.0, 0.0)] {
        acc.add(&TaskIndex {
            alpha,
            distance,
            value,
        });
    }
    assert_eq!(acc.samples(), 3);
    assert_eq!(acc.mean_index(), 0.5);
    assert_eq!(acc.score(), 50.0);
    assert_eq!(acc.mean_distance(), 0.5833333333333334);
    assert_eq!(acc.mean_alpha(), 0.5);

    // A trial on a real scenario: scores lie in [0, 100].
    let mut scenario = Scenario::new(&ScenarioConfig::default(), 3).unwrap();
    let mut trial = ScoreAccumulator::default();
    let tcp = Vector3::new(-1.2, 0.0, 0.9);
    for _ in 0..2000 {
        scenario.step(0.01);
        trial.add(&index(&tcp, &scenario.sphere()));
    }
    assert_eq!(trial.samples(), 2000);
    assert!((0.0..=100.0).contains(&trial.score()));
    assert!((0.0..=PI).contains(&trial.mean_alpha()));
}

// --- configuration ------------------------------------------------------------------------

#[test]
fn scenario_config_validation_names_the_key() {
    assert!(ScenarioConfig::default().validate().is_ok());
    let cases: [(Edit<ScenarioConfig>, &str); 24] = [
        (|c| c.centre = [f64::NAN, 0.0], "centre"),
        (|c| c.size = [8.0, 0.0], "size"),
        (|c| c.size = [-8.0, 8.0], "size"),
        (|c| c.sphere_radius = 0.0, "sphere_radius"),
        (|c| c.height = f64::INFINITY, "height"),
        (|c| c.pole_margin = -0.1, "pole_margin"),
        // 2 (0.15 + 3.85) = 8: no room left for poles.
        (|c| c.pole_margin = 3.85, "pole_margin"),
        (|c| c.size = [8.0, 2.0], "pole_margin"),
        // The sphere would stick out of the wall at x = -4.
        (|c| c.initial_position = [-3.9, 0.0], "initial_position"),
        (|c| c.initial_position = [0.0, 5.0], "initial_position"),
        (|c| c.initial_yaw = f64::NAN, "initial_yaw"),
        (|c| c.pole_interval = [0.0, 8.0], "pole_interval"),
        (|c| c.pole_interval = [8.0, 5.0], "pole_interval"),
        (|c| c.pole_interval = [5.0, f64::INFINITY], "pole_interval"),
        (|c| c.max_speed = 0.0, "max_speed"),
        (|c| c.max_acceleration = f64::NAN, "max_acceleration"),
        (|c| c.max_yaw_rate = -1.0, "max_yaw_rate"),
        (|c| c.max_yaw_acceleration = 0.0, "max_yaw_acceleration"),
        (|c| c.attraction = 0.0, "attraction"),
        (|c| c.damping = -1.0, "damping"),
        (|c| c.wall_influence = 0.0, "wall_influence"),
        (|c| c.wall_gain = -0.01, "wall_gain"),
        (|c| c.yaw_attraction = 0.0, "yaw_attraction"),
        (|c| c.yaw_damping = f64::NAN, "yaw_damping"),
    ];
    for (edit, key) in cases {
        let config = scenario_with(edit);
        assert_eq!(config.validate().unwrap_err().key, key, "{config:?}");
        assert_eq!(Scenario::new(&config, 1).unwrap_err().key, key);
    }
    // Touching a wall is inside; equal interval bounds are fine.
    let edge = scenario_with(|c| {
        c.initial_position = [-3.85, 3.85];
        c.pole_interval = [6.0, 6.0];
    });
    assert!(edge.validate().is_ok());
}

fn from_map<T: for<'de> Deserialize<'de>>(entries: &[(&'static str, f64)]) -> Result<T, String> {
    let map = MapDeserializer::<_, ValueError>::new(
        entries.iter().map(|&(k, v)| (k, v.into_deserializer())),
    );
    T::deserialize(map).map_err(|e| e.to_string())
}

#[test]
fn configs_deserialise_with_defaults_and_reject_unknown_keys() {
    let c: ScenarioConfig = from_map(&[("max_speed", 0.25), ("height", 1.0)]).unwrap();
    assert_eq!(
        c,
        scenario_with(|c| {
            c.max_speed = 0.25;
            c.height = 1.0;
        })
    );
    let err = from_map::<ScenarioConfig>(&[("max_sped", 0.25)]).unwrap_err();
    assert!(err.contains("max_sped"), "{err}");
    let i: IndexConfig = from_map(&[("d_0", 0.5)]).unwrap();
    assert_eq!((i.alpha_0, i.d_0), (FRAC_PI_2, 0.5));
    assert!(from_map::<IndexConfig>(&[("d0", 0.5)]).is_err());
}

// --- the scenario -------------------------------------------------------------------------

#[test]
fn starts_at_rest_with_a_first_pole() {
    let config = scenario_with(|c| c.initial_yaw = 3.0 * PI);
    let s = Scenario::new(&config, 11).unwrap();
    assert_eq!(s.time(), 0.0);
    assert_eq!(s.poles_drawn(), 1);
    assert_eq!(s.pole().since, 0.0);
    assert!((5.0..=8.0).contains(&s.next_pole_at()));
    let sphere = s.sphere();
    assert_eq!(sphere.centre, Vector3::new(-1.5, 0.0, 0.9));
    assert_eq!(sphere.velocity, Vector3::zeros());
    assert_eq!(sphere.radius, 0.15);
    assert!((sphere.spot_yaw - PI).abs() < 1e-12, "wrapped: {sphere:?}");
    assert_eq!(s.config(), &config);
}

#[test]
fn bad_steps_do_nothing() {
    let mut s = Scenario::new(&ScenarioConfig::default(), 2).unwrap();
    s.step(1.0);
    let before = (s.time(), s.sphere(), s.pole());
    for dt in [0.0, -0.01, f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        s.step(dt);
    }
    assert_eq!((s.time(), s.sphere(), s.pole()), before);
}

#[test]
fn contains_checks_the_whole_sphere() {
    let s = Scenario::new(&ScenarioConfig::default(), 2).unwrap();
    let mut sphere = s.sphere();
    assert!(s.contains(&sphere));
    sphere.centre.x = 3.85; // touching the wall at x = 4
    assert!(s.contains(&sphere));
    sphere.centre.x = 3.86;
    assert!(!s.contains(&sphere));
    sphere.centre.x = 0.0;
    sphere.centre.y = -3.9;
    assert!(!s.contains(&sphere));
    sphere.centre.y = f64::NAN;
    assert!(!s.contains(&sphere));
}

#[test]
fn coarse_steps_follow_the_same_physics() {
    let config = ScenarioConfig::default();
    let mut fine = Scenario::new(&config, 5).unwrap();
    let mut coarse = fine.clone();
    for _ in 0..3000 {
        fine.step(0.01);
    }
    for _ in 0..300 {
        coarse.step(0.1);
    }
    let (a, b) = (fine.sphere(), coarse.sphere());
    assert!((fine.time() - coarse.time()).abs() < 1e-9);
    assert_eq!(fine.poles_drawn(), coarse.poles_drawn());
    assert!((a.centre - b.centre).norm() < 1e-6, "{a:?} {b:?}");
    assert!((a.spot_yaw - b.spot_yaw).abs() < 1e-6);
}

/// Every value of a 120 s run, as bits.
fn trajectory_bits(seed: u64) -> Vec<u64> {
    let mut s = Scenario::new(&ScenarioConfig::default(), seed).unwrap();
    let mut bits = Vec::new();
    for _ in 0..12_000 {
        s.step(0.01);
        let sphere = s.sphere();
        let pole = s.pole();
        bits.extend(
            sphere
                .centre
                .iter()
                .chain(sphere.velocity.iter())
                .chain(sphere.acceleration.iter())
                .chain(&[
                    sphere.spot_yaw,
                    sphere.spot_yaw_rate,
                    sphere.spot_yaw_acceleration,
                    pole.position[0],
                    pole.position[1],
                    pole.yaw,
                    pole.since,
                    s.next_pole_at(),
                    s.time(),
                ])
                .map(|v| v.to_bits()),
        );
        bits.push(s.poles_drawn());
    }
    bits
}

#[test]
fn same_seed_same_trajectory_bit_for_bit() {
    let a = trajectory_bits(42);
    assert_eq!(a, trajectory_bits(42));
    assert_ne!(a, trajectory_bits(43));
    // And a clone carries on identically.
    let mut s = Scenario::new(&ScenarioConfig::default(), 9).unwrap();
    s.step(12.345);
    let mut t = s.clone();
    s.step(30.0);
    t.step(30.0);
    assert_eq!(s.sphere(), t.sphere());
    assert_eq!(s.pole(), t.pole());
}

#[test]
fn poles_come_every_five_to_eight_seconds_inside_the_shrunk_arena() {
    let config = ScenarioConfig::default();
    // Centre limits shrunk by radius + margin: 4 - 0.15 - 1.0.
    let half = 4.0 - 0.15 - 1.0;
    for seed in 0..4 {
        let mut s = Scenario::new(&config, seed).unwrap();
        let mut poles = vec![s.pole()];
        let mut due = s.next_pole_at();
        while s.time() < 600.0 {
            s.step(0.01);
            if s.pole() != *poles.last().unwrap() {
                let pole = s.pole();
                assert_eq!(pole.since, due, "a pole comes at its drawn time");
                assert!(
                    s.time() - pole.since <= 0.01 + 1e-9,
                    "and at most a step late"
                );
                poles.push(pole);
                due = s.next_pole_at();
            }
        }
        assert_eq!(poles.len() as u64, s.poles_drawn());
        assert!(poles.len() >= 600 / 8, "{}", poles.len());
        for pair in poles.windows(2) {
            let gap = pair[1].since - pair[0].since;
            assert!((5.0..=8.0).contains(&gap), "{gap}");
        }
        for p in &poles {
            let [x, y] = p.position;
            assert!(x.abs() <= half && y.abs() <= half, "{p:?}");
            assert!(p.yaw > -PI && p.yaw <= PI, "{p:?}");
        }
        // The draws spread over the range.
        let xs: Vec<f64> = poles.iter().map(|p| p.position[0]).collect();
        assert!(xs.iter().any(|&x| x > 1.5) && xs.iter().any(|&x| x < -1.5));
        assert!(poles.iter().any(|p| p.yaw > 2.0) && poles.iter().any(|p| p.yaw < -2.0));
    }
}

#[test]
fn the_sphere_heads_for_its_pole() {
    let config = ScenarioConfig::default();
    let mut far = 0;
    for seed in 0..8 {
        let mut s = Scenario::new(&config, seed).unwrap();
        let mut last = s.poles_drawn();
        while s.time() < 300.0 {
            s.step(0.01);
            if s.poles_drawn() != last {
                last = s.poles_drawn();
                let pole = Vector3::new(s.pole().position[0], s.pole().position[1], 0.0);
                let gap = |s: &Scenario| (s.sphere().centre.xy() - pole.xy()).norm();
                let start = gap(&s);
                if start > 2.0 {
                    // Held at least 5 s: after 4 s the sphere is clearly closer.
                    far += 1;
                    let mut probe = s.clone();
                    probe.step(4.0);
                    assert_eq!(probe.poles_drawn(), last);
                    assert!(gap(&probe) < start - 0.3, "{start} -> {}", gap(&probe));
                }
            }
        }
    }
    assert!(far >= 10, "only {far} far poles");
}

#[test]
fn a_held_pole_is_reached_without_overshoot_of_the_limits() {
    let config = scenario_with(|c| c.pole_interval = [1000.0, 1000.0]);
    for seed in 0..4 {
        let mut s = Scenario::new(&config, seed).unwrap();
        s.step(120.0);
        let pole = s.pole();
        let sphere = s.sphere();
        let [px, py] = pole.position;
        assert!(
            (sphere.centre.x - px).hypot(sphere.centre.y - py) < 1e-3,
            "{sphere:?} {pole:?}"
        );
        assert!(sphere.velocity.norm() < 1e-3);
        assert!(
            (sphere.spot_yaw - pole.yaw).abs() < 1e-3,
            "{sphere:?} {pole:?}"
        );
        assert_eq!(s.poles_drawn(), 1);
    }
}

#[test]
fn stepping_does_not_allocate() {
    let mut s = Scenario::new(&ScenarioConfig::default(), 4).unwrap();
    let config = IndexConfig::default();
    let mut acc = ScoreAccumulator::default();
    let tcp = Vector3::new(0.0, 0.0, 0.9);
    let ((), allocations) = counted(|| {
        for _ in 0..5000 {
            s.step(0.01);
            acc.add(&task_index(&config, &tcp, &s.sphere()));
        }
        s.step(3.7);
    });
    assert_eq!(allocations, 0);
    assert_eq!(acc.samples(), 5000);
}

// --- the guarantees, over many seeds and configurations ------------------------------------

/// A fixed proptest seed: the suite explores the same cases on every run (set
/// `PROPTEST_CASES` to explore more locally).
fn proptest_config(cases: u32) -> ProptestConfig {
    ProptestConfig {
        cases,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x5ce7_a210),
        ..ProptestConfig::default()
    }
}

/// A centre coordinate a fraction `f` of the way between the walls `lo` and `hi` (m) for a
/// sphere of radius `r`, exactly touching the wall at 0 and 1, moved in by an ulp or two where
/// rounding would put the sphere's surface beyond a wall.
fn inside(lo: f64, hi: f64, r: f64, f: f64) -> f64 {
    let mut x = (lo + r) + f * ((hi - r) - (lo + r));
    while x - r < lo {
        x = x.next_up();
    }
    while x + r > hi {
        x = x.next_down();
    }
    x
}

/// Valid configurations, from gentle to violent: zero damping and no wall repulsion leave only
/// the braking envelope between the sphere and the walls.
fn any_config() -> impl Strategy<Value = ScenarioConfig> {
    (
        (
            -5.0..5.0f64,
            -5.0..5.0f64,
            3.0..12.0f64,
            3.0..12.0f64,
            0.05..0.3f64,
            0.0..1.0f64,
            prop_oneof![Just(0.0), Just(1.0), 0.0..1.0f64],
            prop_oneof![Just(0.0), Just(1.0), 0.0..1.0f64],
        ),
        (
            0.05..1.5f64,
            0.05..2.0f64,
            0.05..4.0f64,
            prop_oneof![Just(0.0), 0.0..3.0f64],
            0.1..2.0f64,
            prop_oneof![Just(0.0), 0.0..0.1f64],
        ),
        (
            0.05..1.0f64,
            0.05..1.0f64,
            0.05..4.0f64,
            prop_oneof![Just(0.0), 0.0..3.0f64],
            0.5..6.0f64,
            0.0..4.0f64,
            -4.0..4.0f64,
        ),
    )
        .prop_map(
            |(
                (cx, cy, sx, sy, radius, margin, fx, fy),
                (speed, accel, attraction, damping, influence, wall_gain),
                (yaw_rate, yaw_accel, yaw_attraction, yaw_damping, interval, spread, yaw),
            )| {
                let r = radius;
                scenario_with(|c| {
                    c.centre = [cx, cy];
                    c.size = [sx, sy];
                    c.sphere_radius = r;
                    c.initial_position = [
                        inside(cx - 0.5 * sx, cx + 0.5 * sx, r, fx),
                        inside(cy - 0.5 * sy, cy + 0.5 * sy, r, fy),
                    ];
                    c.initial_yaw = yaw;
                    c.pole_interval = [interval, interval + spread];
                    c.pole_margin = margin;
                    c.max_speed = speed;
                    c.max_acceleration = accel;
                    c.max_yaw_rate = yaw_rate;
                    c.max_yaw_acceleration = yaw_accel;
                    c.attraction = attraction;
                    c.damping = damping;
                    c.wall_influence = influence;
                    c.wall_gain = wall_gain;
                    c.yaw_attraction = yaw_attraction;
                    c.yaw_damping = yaw_damping;
                })
            },
        )
}

/// Runs `duration` s in steps of `dt` s and checks every bound at every step.
fn check_run(
    config: &ScenarioConfig,
    seed: u64,
    dt: f64,
    duration: f64,
) -> Result<(), TestCaseError> {
    let mut s = Scenario::new(config, seed).unwrap();
    let single = dt <= 0.01;
    let mut previous = s.sphere();
    prop_assert!(s.contains(&previous));
    let steps = (duration / dt).round() as u64;
    for k in 0..steps {
        s.step(dt);
        let now = s.sphere();
        let t = s.time();
        prop_assert!(s.contains(&now), "left the arena at {t} s: {now:?}");
        prop_assert_eq!(now.centre.z, config.height);
        prop_assert_eq!(now.velocity.z, 0.0);
        prop_assert!(
            now.velocity.norm() <= config.max_speed + EPS,
            "speed {now:?}"
        );
        prop_assert!(
            now.acceleration.norm() <= config.max_acceleration + EPS,
            "acceleration at {t} s: {now:?}"
        );
        let fd = (now.velocity - previous.velocity) / dt;
        prop_assert!(
            fd.norm() <= config.max_acceleration + 1e-8,
            "velocity jumped at {t} s: {} > {}",
            fd.norm(),
            config.max_acceleration
        );
        if single {
            // One sub-step: the reported acceleration is the velocity's change.
            prop_assert!((fd - now.acceleration).norm() < 1e-8, "{fd:?} {now:?}");
        }
        prop_assert!(now.spot_yaw_rate.abs() <= config.max_yaw_rate + EPS);
        prop_assert!(now.spot_yaw_acceleration.abs() <= config.max_yaw_acceleration + EPS);
        let yaw_fd = (now.spot_yaw_rate - previous.spot_yaw_rate) / dt;
        prop_assert!(
            yaw_fd.abs() <= config.max_yaw_acceleration + 1e-8,
            "{yaw_fd}"
        );
        prop_assert!(now.spot_yaw > -PI && now.spot_yaw <= PI, "{now:?}");
        prop_assert!(now.centre.iter().all(|v| v.is_finite()));
        if k % 1000 == 0 {
            let pole = s.pole();
            prop_assert!(pole.yaw > -PI && pole.yaw <= PI);
        }
        previous = now;
    }
    Ok(())
}

proptest! {
    #![proptest_config(proptest_config(32))]

    #[test]
    fn default_scenario_stays_inside_and_within_limits(seed in any::<u64>()) {
        check_run(&ScenarioConfig::default(), seed, 0.01, 600.0)?;
    }

    #[test]
    fn any_scenario_stays_inside_and_within_limits(config in any_config(), seed in any::<u64>()) {
        check_run(&config, seed, 0.01, 600.0)?;
    }

    #[test]
    fn fine_steps_stay_inside_and_within_limits(config in any_config(), seed in any::<u64>()) {
        check_run(&config, seed, 0.001, 60.0)?;
    }

    #[test]
    fn coarse_steps_stay_inside_and_within_limits(config in any_config(), seed in any::<u64>()) {
        check_run(&config, seed, 0.037, 600.0)?;
    }
}

/// The braking envelope alone keeps a violent sphere in: no damping, no wall repulsion, a stiff
/// pole right at the wall's margin and a top speed it cannot shed quickly.
#[test]
fn the_envelope_alone_keeps_a_violent_sphere_inside() {
    let config = scenario_with(|c| {
        c.size = [3.0, 3.0];
        c.initial_position = [0.0, 0.0];
        c.pole_margin = 0.0;
        c.max_speed = 1.5;
        c.max_acceleration = 0.1;
        c.attraction = 4.0;
        c.damping = 0.0;
        c.wall_gain = 0.0;
        c.pole_interval = [0.5, 1.0];
    });
    for seed in 0..4 {
        check_run(&config, seed, 0.01, 600.0).unwrap();
    }
}
