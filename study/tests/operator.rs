#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]
//! The simulated operator of the virtual user study (paper Sect. IV, `docs/controller.md` §8), driven
//! directly: the tests call [`SimOperator::input`] and [`SimOperator::observe`] at 1 kHz and
//! close the loop themselves with an ideal bubble mapping (the TCP exactly at
//! `p_so + R_so K_S tip`, the camera exactly at `T_so^s T_c^so`; Eqs. 1-3 and 6 with the
//! default gains where a test lets `so` move). No world, controller or device is involved.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use tandem_sim::HapticInput;
use tandem_study::{OperatorPhase, OperatorProfile, OperatorSetup, SimOperator, Sphere, View};
use tandem_test_support::{CountingAllocator, counted};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

/// The study's cycle, s.
const DT: f64 = 1e-3;
/// `K_S` of the default mapping, per axis (`docs/controller.md` §2).
const SCALE: f64 = 8.0;
/// The default bubble radius `R_V`, m.
const BUBBLE_RADIUS: f64 = 0.05;
/// The default rate gain `k_V` (Eq. 3), m/s.
const RATE_GAIN: f64 = 0.5;
/// The default yaw dead band `gamma_B` (Eq. 6), rad.
const YAW_DEADBAND: f64 = 0.35;
/// The default yaw rate gain `k_R` (Eq. 6), rad/s.
const YAW_RATE_GAIN: f64 = 0.6;
/// The simulated device's reach about the `mo` origin, m.
const HALF_EXTENTS: Vector3<f64> = Vector3::new(0.08, 0.08, 0.06);
/// The operator keeps the tip this far inside the reach, m.
const REACH_MARGIN: f64 = 0.002;
/// Where the tests place `so` in the world, m: off the axes, so no test passes by axis luck.
const P_SO: Vector3<f64> = Vector3::new(1.2, -0.7, 0.9);

// --- the setup and the ideal loop -----------------------------------------------------------

/// `T_c^so` as the study builds it from the default placement (`CameraPlacement`): 3 m behind
/// along +X and 5 m up, looking at the origin, optical Z toward it, X = Z x world-up
/// (horizontal: `mo`'s +Y, the operator's right), Y = Z x X (down in the image).
/// `face_towards` takes X = up x Z, so it is handed world *down* as its up.
fn camera_in_workspace() -> Isometry3<f64> {
    Isometry3::face_towards(
        &Point3::new(3.0, 0.0, 5.0),
        &Point3::origin(),
        &-Vector3::z(),
    )
}

fn setup() -> OperatorSetup {
    OperatorSetup {
        camera_in_workspace: camera_in_workspace(),
        scale: Vector3::repeat(SCALE),
        workspace_half_extents: HALF_EXTENTS,
        yaw_deadband: YAW_DEADBAND,
    }
}

fn expert() -> OperatorProfile {
    OperatorProfile::expert()
}

fn novice() -> OperatorProfile {
    OperatorProfile::novice()
}

/// `profile` with `edit` applied (the struct is non-exhaustive).
fn with(profile: OperatorProfile, edit: impl FnOnce(&mut OperatorProfile)) -> OperatorProfile {
    let mut profile = profile;
    edit(&mut profile);
    profile
}

/// `profile` without perception noise, direction error or tremor.
fn noiseless(profile: OperatorProfile) -> OperatorProfile {
    with(profile, |p| {
        p.perception_noise = 0.0;
        p.direction_error = 0.0;
        p.tremor_amplitude = 0.0;
    })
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

/// The still sphere whose goal (`centre + standoff * normal`) is `goal`, its spot at
/// `spot_yaw`.
fn sphere_with_goal(goal: Vector3<f64>, spot_yaw: f64, standoff: f64) -> Sphere {
    let normal = sphere_at(Vector3::zeros(), spot_yaw).spot_normal();
    sphere_at(goal - normal * standoff, spot_yaw)
}

/// The stylus yaw about `mo`'s Z (ZYX), rad, as the mapping reads it (Eq. 5).
fn stylus_yaw(input: &HapticInput) -> f64 {
    input.orientation.euler_angles().2
}

fn rz(angle: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), angle)
}

/// The operator in a closed loop with an ideal mapping: the TCP is exactly where the tip
/// commands it, the camera exactly at its nominal pose on `so`. `so` holds still unless
/// `rate_drive` (Eq. 3) or `yaw_drive` (Eq. 6) lets the tip move it.
struct Loop {
    operator: SimOperator,
    /// Cycles run; the time is `step * DT`.
    step: u64,
    p_so: Vector3<f64>,
    yaw_so: f64,
    sphere: Sphere,
    /// The force the device renders, N in `mo`.
    force: Vector3<f64>,
    rate_drive: bool,
    yaw_drive: bool,
    /// The stylus as last read.
    input: HapticInput,
}

impl Loop {
    fn new(profile: &OperatorProfile, seed: u64, sphere: Sphere) -> Loop {
        Loop {
            operator: SimOperator::new(profile, &setup(), seed).unwrap(),
            step: 0,
            p_so: P_SO,
            yaw_so: 0.0,
            sphere,
            force: Vector3::zeros(),
            rate_drive: false,
            yaw_drive: false,
            input: HapticInput::rest(),
        }
    }

    fn time(&self) -> f64 {
        self.step as f64 * DT
    }

    fn so(&self) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::from(self.p_so), rz(self.yaw_so))
    }

    /// `p_so + R_so K_S p_mi` (Eq. 1).
    fn tcp(&self) -> Vector3<f64> {
        self.p_so + rz(self.yaw_so) * (self.input.position * SCALE)
    }

    /// `T_c^s = T_so^s T_c^so` (Eq. 2).
    fn camera(&self) -> Isometry3<f64> {
        self.so() * camera_in_workspace()
    }

    fn goal(&self) -> Vector3<f64> {
        self.sphere.centre + self.sphere.spot_normal() * self.operator.profile().standoff
    }

    fn distance(&self) -> f64 {
        (self.tcp() - self.goal()).norm()
    }

    /// The spot's heading from the direction from the sphere to the camera, rad in
    /// (-pi, pi], in the horizontal plane (ground truth).
    fn heading_error(&self) -> f64 {
        let to_camera = self.camera().translation.vector - self.sphere.centre;
        let error = self.sphere.spot_yaw - to_camera.y.atan2(to_camera.x);
        error.sin().atan2(error.cos())
    }

    /// One cycle in the study's order: the device reads the stylus (with the force rendered
    /// in the previous cycle), the mapping moves `so`, the sphere moves, and the operator
    /// looks at the camera.
    fn cycle(&mut self) -> HapticInput {
        self.step += 1;
        let time = self.time();
        self.input = self.operator.input(time, &self.force);
        let tip = self.input.position;
        if self.rate_drive {
            let d_v = tip.x.hypot(tip.y);
            if d_v > BUBBLE_RADIUS {
                let direction = Vector3::new(tip.x, tip.y, 0.0) / d_v;
                let speed = (1.0 - BUBBLE_RADIUS / d_v) * RATE_GAIN;
                self.p_so += rz(self.yaw_so) * direction * (speed * DT);
            }
        }
        if self.yaw_drive {
            let gamma = stylus_yaw(&self.input);
            if gamma.abs() > YAW_DEADBAND {
                let rate = gamma.signum() * YAW_RATE_GAIN * (1.0 - YAW_DEADBAND / gamma.abs());
                self.yaw_so += rate * DT;
            }
        }
        self.sphere.centre += self.sphere.velocity * DT;
        let view = View {
            camera: self.camera(),
            tcp: self.tcp(),
            sphere: self.sphere,
        };
        self.operator.observe(time, &view);
        self.input
    }

    /// Runs `seconds`, calling `each` after every cycle with the stylus it read.
    fn run_with(&mut self, seconds: f64, mut each: impl FnMut(&mut Loop, &HapticInput)) {
        for _ in 0..(seconds / DT).round() as u64 {
            let input = self.cycle();
            each(self, &input);
        }
    }

    fn run(&mut self, seconds: f64) {
        self.run_with(seconds, |_, _| {});
    }

    /// Runs until the operator holds the deadman, then begins the task.
    fn engage(&mut self) {
        let engage_after = self.operator.profile().engage_after;
        self.run(engage_after + 0.1);
        assert_eq!(self.operator.phase(), OperatorPhase::Holding);
        self.operator.begin_task();
    }
}

#[test]
fn the_setup_camera_looks_at_the_workspace_origin_with_a_level_image() {
    let camera = camera_in_workspace();
    let eye = camera.translation.vector;
    let axis = |i: usize| camera.rotation * Vector3::ith(i, 1.0);
    assert!((eye - Vector3::new(3.0, 0.0, 5.0)).norm() < 1e-15);
    assert!(
        (axis(2) - (-eye).normalize()).norm() < 1e-12,
        "Z at the origin"
    );
    assert!(
        (axis(0) - Vector3::y()).norm() < 1e-12,
        "X horizontal, mo's +Y"
    );
    assert!(axis(1).z < 0.0, "Y down in the image");
}

// --- deadman and rest -----------------------------------------------------------------------

#[test]
fn deadman_waits_engage_after_and_the_tip_rests_until_the_task_begins() {
    for profile in [expert(), novice()] {
        let p = profile.clone();
        // A far goal with the spot turned away: whatever it sees, it must not move yet.
        let mut lp = Loop::new(
            &profile,
            3,
            sphere_at(P_SO + Vector3::new(-2.5, 2.0, 0.3), 2.0),
        );
        // The engage_after clock starts at the first `input`, not at time 0.
        lp.step = 250;
        let first = lp.time() + DT;
        let (mut released, mut pressed) = (0, 0);
        lp.run_with(3.0, |lp, input| {
            // The sphere moves and turns, far or near.
            let t = lp.time();
            lp.sphere.centre = P_SO + Vector3::new(1.5 * t.cos(), 1.5 * t.sin(), 0.2);
            lp.sphere.spot_yaw = (3.0 * t).sin() * 3.0;
            let since = lp.time() - first;
            if since < p.engage_after - 1e-9 {
                assert!(!input.buttons.primary, "pressed at {since} s");
                assert_eq!(lp.operator.phase(), OperatorPhase::Waiting);
                released += 1;
            } else if since > p.engage_after + 1e-9 {
                assert!(input.buttons.primary, "released at {since} s");
                assert_eq!(lp.operator.phase(), OperatorPhase::Holding);
                pressed += 1;
            }
            assert!(!input.buttons.secondary && !input.buttons.docked);
            for v in input.position.iter() {
                assert!(v.abs() <= p.tremor_amplitude + 1e-15, "{input:?}");
            }
            assert_eq!(stylus_yaw(input), 0.0);
            assert_eq!(lp.operator.planned_tip(), Vector3::zeros());
        });
        assert!(released > 0 && pressed > 0, "{released} {pressed}");
        lp.operator.begin_task();
        assert_eq!(lp.operator.phase(), OperatorPhase::Tracking);
        lp.run(1.5);
        assert!(lp.input.buttons.primary);
        assert!(lp.operator.planned_tip().norm() > 0.01, "it pursues now");
    }
}

#[test]
fn a_task_begun_early_still_waits_engage_after_for_the_deadman() {
    let profile = expert();
    let mut lp = Loop::new(
        &profile,
        3,
        sphere_at(P_SO + Vector3::new(0.3, 0.0, 0.0), 0.0),
    );
    lp.operator.begin_task();
    let first = lp.time() + DT;
    lp.run_with(1.0, |lp, input| {
        let since = lp.time() - first;
        if since < profile.engage_after - 1e-9 {
            assert!(!input.buttons.primary, "pressed at {since} s");
        } else if since > profile.engage_after + 1e-9 {
            assert!(input.buttons.primary, "released at {since} s");
        }
        assert_eq!(lp.operator.phase(), OperatorPhase::Tracking);
    });
}

// --- reaction delay -------------------------------------------------------------------------

/// The delay from the cycle that first shows a goal off to the side to the first change of
/// the plan, s, and the plan a second later.
fn reaction(profile: &OperatorProfile) -> (f64, Vector3<f64>) {
    let standoff = profile.standoff;
    let mut lp = Loop::new(profile, 5, sphere_with_goal(P_SO, 0.0, standoff));
    lp.engage();
    lp.run(1.0);
    assert!(
        lp.operator.planned_tip().norm() < 1e-12,
        "the goal is on the TCP"
    );
    // To the operator's right (so's +Y, the image's +X), 0.3 m: inside the bubble.
    lp.sphere = sphere_with_goal(P_SO + Vector3::new(0.0, 0.3, 0.0), 0.0, standoff);
    let shown = lp.time() + DT;
    let mut moved = None;
    lp.run_with(1.0, |lp, _| {
        if moved.is_none() && lp.operator.planned_tip().norm() > 1e-9 {
            moved = Some(lp.time());
        }
    });
    (
        moved.expect("the plan moved") - shown,
        lp.operator.planned_tip(),
    )
}

#[test]
fn the_plan_waits_the_reaction_delay_then_moves_toward_the_goal() {
    for profile in [expert(), novice()] {
        let profile = with(profile, |p| {
            p.perception_noise = 0.0;
            p.tremor_amplitude = 0.0;
        });
        let (delay, plan) = reaction(&profile);
        let d = profile.reaction_delay;
        let period = profile.perception_period;
        // Up to a period (and a cycle) to the first glance that sees the goal, and up to one
        // more to the first glance once the delay has passed.
        assert!(delay >= d - 1e-9, "moved after {delay} s, delay {d} s");
        assert!(
            delay <= d + 2.0 * (period + DT) + 1e-9,
            "moved after {delay} s, delay {d} s"
        );
        // 0.3 m / K_S to the right, turned by the direction error at most.
        let angle = profile.direction_error.abs() + 1e-9;
        assert!(plan.y > 0.3 / SCALE * angle.cos() - 1e-9, "{plan:?}");
        assert!(plan.x.abs() <= 0.3 / SCALE * angle.sin() + 1e-9, "{plan:?}");
    }
}

// --- pursuit inside the bubble --------------------------------------------------------------

/// The TCP's distance to a still goal at `offset` (in `so`) at the start, and its mean and
/// largest distance over the last second of 5 s of pursuit, m.
fn pursuit(profile: &OperatorProfile, yaw_so: f64, offset: Vector3<f64>, seed: u64) -> [f64; 3] {
    let goal = P_SO + rz(yaw_so) * offset;
    // The spot faces the camera (which sits on so's +X side).
    let sphere = sphere_with_goal(goal, yaw_so, profile.standoff);
    let mut lp = Loop::new(profile, seed, sphere);
    lp.yaw_so = yaw_so;
    lp.engage();
    let start = lp.distance();
    lp.run(4.0);
    let (mut sum, mut max, mut n) = (0.0, 0.0_f64, 0.0);
    lp.run_with(1.0, |lp, _| {
        let d = lp.distance();
        sum += d;
        max = max.max(d);
        n += 1.0;
    });
    [start, sum / n, max]
}

/// Goals inside the bubble, `so` frame, m: every direction of the image and of depth.
const GOALS: [[f64; 3]; 7] = [
    [0.3, 0.0, 0.0],
    [-0.3, 0.0, 0.0],
    [0.0, 0.3, 0.0],
    [0.0, -0.3, 0.0],
    [0.0, 0.0, 0.3],
    [0.0, 0.0, -0.3],
    [-0.2, 0.25, 0.15],
];

#[test]
fn the_tcp_converges_on_a_still_goal_within_reach() {
    let steady = with(expert(), |p| {
        p.perception_noise = 0.0;
        p.direction_error = 0.0;
    });
    for yaw_so in [0.0, 0.6] {
        for goal in GOALS {
            let offset = Vector3::from(goal);
            // Without noise, direction error or tremor the loop's fixed point is the goal.
            let [start, _, max] = pursuit(&noiseless(expert()), yaw_so, offset, 1);
            assert!((start - offset.norm()).abs() < 1e-9);
            assert!(
                max < 1e-6,
                "noiseless, yaw {yaw_so}, goal {goal:?}: {max} m"
            );
            // The tremor (0.3 mm at the tip, times K_S) leaves millimetres.
            let [_, mean_steady, max_steady] = pursuit(&steady, yaw_so, offset, 1);
            assert!(max_steady < 0.01, "tremor, goal {goal:?}: {max_steady} m");
            // With the default expert's noise and direction error (about 5 mm, 10 mm here).
            let [_, mean, max] = pursuit(&expert(), yaw_so, offset, 1);
            assert!(mean < 0.02, "expert, goal {goal:?}: {mean} m");
            assert!(max < 0.04, "expert, goal {goal:?}: {max} m");
            assert!(mean_steady < mean, "noise costs accuracy");
        }
    }
}

// --- rate drive -----------------------------------------------------------------------------

#[test]
fn a_far_goal_puts_the_tip_at_the_edge_of_the_reach() {
    for profile in [expert(), novice()] {
        // 3 m away, behind and to the right of the workspace.
        let offset = Vector3::new(-2.4, 1.8, 0.0);
        let sphere = sphere_with_goal(P_SO + offset, 0.0, profile.standoff);
        let mut lp = Loop::new(&profile, 2, sphere);
        lp.engage();
        let tremor = profile.tremor_amplitude;
        let inside = |v: &Vector3<f64>, slack: f64| {
            v.iter()
                .zip(HALF_EXTENTS.iter())
                .all(|(v, h)| v.abs() <= h - REACH_MARGIN + slack + 1e-12)
        };
        lp.run_with(4.0, |lp, input| {
            let plan = lp.operator.planned_tip();
            assert!(inside(&plan, 0.0), "{plan:?}");
            assert!(inside(&input.position, tremor), "{input:?}");
        });
        let plan = lp.operator.planned_tip();
        let tip = lp.input.position;
        for v in [plan, tip] {
            assert!(v.x.hypot(v.y) > 0.07, "well beyond the bubble: {v:?}");
            assert!(v.x < -0.05 && v.y > 0.05, "toward the goal: {v:?}");
        }
        // The plan sits on the reach's corner.
        assert!(
            (plan.x + HALF_EXTENTS.x - REACH_MARGIN).abs() < 1e-12,
            "{plan:?}"
        );
        assert!(
            (plan.y - HALF_EXTENTS.y + REACH_MARGIN).abs() < 1e-12,
            "{plan:?}"
        );
    }
}

#[test]
fn driving_the_base_brings_the_tcp_to_a_far_goal() {
    for profile in [expert(), novice()] {
        let offset = Vector3::new(-2.4, 1.8, 0.0);
        let sphere = sphere_with_goal(P_SO + offset, 0.0, profile.standoff);
        let mut lp = Loop::new(&profile, 2, sphere);
        lp.rate_drive = true;
        lp.engage();
        lp.run(25.0);
        let tip = lp.input.position;
        assert!(lp.distance() < 0.1, "{} m", lp.distance());
        assert!(
            tip.x.hypot(tip.y) <= BUBBLE_RADIUS + 0.005,
            "back near the bubble: {tip:?}"
        );
        assert!((lp.p_so - P_SO).norm() > 2.0, "so travelled");
    }
}

// --- the hand -------------------------------------------------------------------------------

#[test]
fn the_hand_never_moves_the_tip_faster_than_its_limit() {
    for profile in [expert(), novice()] {
        let profile = with(profile, |p| p.tremor_amplitude = 0.0);
        let limit = profile.max_hand_speed;
        let sphere = sphere_with_goal(P_SO + Vector3::new(0.0, 3.0, 0.0), 0.0, profile.standoff);
        let mut lp = Loop::new(&profile, 8, sphere);
        lp.engage();
        let mut previous = lp.input.position;
        let mut fastest = 0.0_f64;
        lp.run_with(12.0, |lp, input| {
            // The goal jumps from far right to far left and back every 3 s.
            let side = if ((lp.time() / 3.0) as u64).is_multiple_of(2) {
                3.0
            } else {
                -3.0
            };
            lp.sphere = sphere_with_goal(
                P_SO + Vector3::new(0.0, side, 0.4),
                0.0,
                lp.operator.profile().standoff,
            );
            let speed = (input.position - previous).norm() / DT;
            assert!(speed <= limit * (1.0 + 1e-9), "{speed} m/s > {limit} m/s");
            fastest = fastest.max(speed);
            previous = input.position;
        });
        assert!(
            fastest > 0.99 * limit,
            "the limit was reached: {fastest} m/s"
        );
    }
}

/// The tip over `seconds` of holding still (before the task) with `force` (N in `mo`) rendered.
fn held_against(profile: &OperatorProfile, force: Vector3<f64>, seconds: f64) -> Vec<Vector3<f64>> {
    let mut lp = Loop::new(profile, 4, sphere_with_goal(P_SO, 0.0, profile.standoff));
    lp.force = force;
    let mut tips = Vec::new();
    lp.run_with(seconds, |_, input| tips.push(input.position));
    tips
}

/// The samples at which successive differences of `values` change sign (differences under
/// `floor` skipped: a settled value moves by rounding only).
fn turns(values: &[f64], floor: f64) -> Vec<usize> {
    let mut last = 0.0_f64;
    let mut turns = Vec::new();
    for (i, w) in values.windows(2).enumerate() {
        let d = w[1] - w[0];
        if d.abs() <= floor {
            continue;
        }
        if d * last < 0.0 {
            turns.push(i);
        }
        last = d;
    }
    turns
}

/// `values` turn rarely and never on successive samples: the motion of a damped hand, not a
/// ringing at the sample rate.
fn assert_smooth(values: &[f64], what: &str) {
    let turns = turns(values, 1e-12);
    assert!(turns.len() <= 10, "{what}: {} turns", turns.len());
    for w in turns.windows(2) {
        assert!(w[1] - w[0] >= 50, "{what}: turns at samples {turns:?}");
    }
}

#[test]
fn the_hand_yields_to_a_steady_force_by_force_over_stiffness_without_ringing() {
    for profile in [expert(), novice()] {
        let profile = with(profile, |p| p.tremor_amplitude = 0.0);
        let force = Vector3::new(2.0, 0.0, 0.0);
        let tips = held_against(&profile, force, 2.0);
        let expected = force / profile.hand_stiffness;
        let last = tips[tips.len() - 1];
        assert!(
            (last.x / expected.x - 1.0).abs() < 0.02,
            "{} m, expected {} m",
            last.x,
            expected.x
        );
        assert!(last.y.abs() < 1e-15 && last.z.abs() < 1e-15, "{last:?}");
        // The damped second-order response overshoots a little and turns at its natural
        // half-period (~0.17 s); it never flips every sample.
        let xs: Vec<f64> = tips.iter().map(|t| t.x).collect();
        assert_smooth(&xs, "yield");
        let peak = xs.iter().fold(0.0_f64, |a, &b| a.max(b));
        assert!(peak < 1.1 * expected.x, "overshoot to {peak} m");
        // It moves at all only after the force: the first sample (dt = 0) does not yield.
        assert_eq!(tips[0], Vector3::zeros());
    }
}

#[test]
fn pushing_beyond_the_wall_against_the_rendered_force_settles_smoothly() {
    // The default spring-damper at the bubble wall (200 N/m on the penetration, 2 N s/m on
    // the tip's planar velocity, capped at 3.3 N), from the tip of the previous cycle.
    let stiffness = 200.0;
    let damping = 2.0;
    let max_force = 3.3;
    for profile in [expert(), novice()] {
        let profile = noiseless(profile);
        let sphere = sphere_with_goal(P_SO + Vector3::new(0.0, 3.0, 0.0), 0.0, profile.standoff);
        let mut lp = Loop::new(&profile, 6, sphere);
        lp.engage();
        let mut previous = lp.input.position;
        let mut ys = Vec::new();
        lp.run_with(4.0, |lp, input| {
            let tip = input.position;
            let velocity = (tip - previous) / DT;
            previous = tip;
            let d_v = tip.x.hypot(tip.y);
            lp.force = if d_v > BUBBLE_RADIUS {
                let u = Vector3::new(tip.x, tip.y, 0.0) / d_v;
                let f = -u * (stiffness * (d_v - BUBBLE_RADIUS))
                    - Vector3::new(velocity.x, velocity.y, 0.0) * damping;
                f * (max_force / f.norm()).min(1.0)
            } else {
                Vector3::zeros()
            };
            ys.push(tip.y);
        });
        // The hand holds at the reach's edge; the tip settles where the hand's spring
        // balances the wall's (or the force's cap).
        let hand = HALF_EXTENTS.y - REACH_MARGIN;
        let (k_h, k_w) = (profile.hand_stiffness, stiffness);
        let balanced = (k_h * hand + k_w * BUBBLE_RADIUS) / (k_h + k_w);
        let settled = if k_w * (balanced - BUBBLE_RADIUS) > max_force {
            hand - max_force / k_h
        } else {
            balanced
        };
        let last = ys[ys.len() - 1];
        assert!(
            (last - settled).abs() < 0.02 * (settled - BUBBLE_RADIUS),
            "{last} m, expected {settled} m"
        );
        // The tip gives way by the rendered force over the hand's stiffness.
        let yielded = hand - last;
        assert!((yielded * k_h / lp.force.norm() - 1.0).abs() < 0.02);
        assert!(lp.force.y < 0.0, "the wall pulls back: {:?}", lp.force);
        assert_smooth(&ys, "against the wall");
    }
}

// --- twist ----------------------------------------------------------------------------------

/// The still sphere at `so`'s origin, its spot turned `error` (rad) from the direction to the
/// camera.
fn turned_spot(lp: &Loop, error: f64) -> Sphere {
    let centre = lp.p_so;
    let to_camera = lp.camera().translation.vector - centre;
    sphere_at(centre, to_camera.y.atan2(to_camera.x) + error)
}

/// Runs `seconds` with the spot turned `error` from the camera; checks the twist rate and
/// range on every sample; returns the stylus yaw at the end.
fn twist_for(lp: &mut Loop, error: f64, seconds: f64) -> f64 {
    lp.sphere = turned_spot(lp, error);
    assert!((lp.heading_error() - error).abs() < 1e-12);
    let p = lp.operator.profile().clone();
    let mut previous = stylus_yaw(&lp.input);
    lp.run_with(seconds, |_, input| {
        let yaw = stylus_yaw(input);
        assert!((yaw - previous).abs() <= p.twist_rate * DT * (1.0 + 1e-9) + 1e-15);
        assert!(yaw.abs() <= p.max_twist + 1e-12, "{yaw} rad");
        previous = yaw;
    });
    previous
}

#[test]
fn a_turned_spot_twists_the_stylus_toward_it_within_the_wrist_limits() {
    for profile in [expert(), novice()] {
        let p = profile.clone();
        let mut lp = Loop::new(&profile, 11, sphere_at(P_SO, 0.0));
        lp.engage();
        assert_eq!(twist_for(&mut lp, 0.0, 1.0), 0.0);
        // Turned counter-clockwise away from the camera: a positive twist, beyond the dead band.
        let start = lp.time();
        let mut reached = None;
        lp.sphere = turned_spot(&lp, 0.8);
        lp.run_with(3.0, |lp, input| {
            if reached.is_none() && stylus_yaw(input) > YAW_DEADBAND {
                reached = Some(lp.time());
            }
        });
        let yaw = stylus_yaw(&lp.input);
        assert!(
            yaw > YAW_DEADBAND && yaw <= p.max_twist + 1e-12,
            "{yaw} rad"
        );
        // Not before the reaction delay, and no faster than the wrist turns.
        let reached = reached.unwrap() - start;
        assert!(reached >= p.reaction_delay + YAW_DEADBAND / p.twist_rate - 1e-9);
        // Within half the tolerance it stops and the wrist returns to level.
        let error = 0.4 * p.yaw_tolerance;
        assert_eq!(twist_for(&mut lp, error, 3.0), 0.0);
        // Between half the tolerance and the tolerance it does not start (hysteresis) ...
        let error = 0.75 * p.yaw_tolerance;
        assert_eq!(twist_for(&mut lp, error, 3.0), 0.0);
        // ... clockwise the twist is negative ...
        let yaw = twist_for(&mut lp, -0.8, 3.0);
        assert!(yaw < -YAW_DEADBAND, "{yaw} rad");
        // ... and once twisting it keeps on until the error is under half the tolerance.
        let yaw = twist_for(&mut lp, -0.75 * p.yaw_tolerance, 3.0);
        assert!(yaw < -YAW_DEADBAND, "{yaw} rad");
        // A large error saturates at the wrist's range.
        let yaw = twist_for(&mut lp, 2.0, 3.0);
        assert!((yaw - p.max_twist).abs() < 1e-12, "{yaw} rad");
    }
}

#[test]
fn the_twist_turns_the_camera_until_the_spot_faces_it() {
    for profile in [expert(), novice()] {
        let p = profile.clone();
        let mut lp = Loop::new(&profile, 12, sphere_at(P_SO, 0.8));
        lp.yaw_drive = true;
        lp.engage();
        let before = lp.heading_error();
        assert!((before - 0.8).abs() < 1e-12, "{before}");
        let mut worst = 0.0_f64;
        lp.run_with(15.0, |lp, _| worst = worst.max(lp.heading_error().abs()));
        // Positive twist turned so (and the camera with it) counter-clockwise: the error fell.
        assert!(lp.yaw_so > 0.0);
        assert!(worst <= before + 1e-9, "the error grew to {worst}");
        // It stopped within half its tolerance (the wrist's return turns a little further).
        let after = lp.heading_error();
        assert!(after.abs() < 0.5 * p.yaw_tolerance, "{after} rad left");
        assert_eq!(stylus_yaw(&lp.input), 0.0, "the wrist is level again");
    }
}

// --- determinism ----------------------------------------------------------------------------

/// Every sample of 10 s with the default expert chasing a moving sphere, as bits.
fn inputs_bits(seed: u64) -> Vec<[u64; 8]> {
    let profile = expert();
    let mut sphere = sphere_with_goal(P_SO + Vector3::new(0.1, 0.2, 0.0), 0.3, profile.standoff);
    sphere.velocity = Vector3::new(0.05, 0.08, 0.0);
    let mut lp = Loop::new(&profile, seed, sphere);
    lp.rate_drive = true;
    lp.yaw_drive = true;
    let mut bits = Vec::new();
    let mut record = |_: &mut Loop, input: &HapticInput| {
        let p = input.position;
        let q = input.orientation.coords;
        bits.push([
            p.x.to_bits(),
            p.y.to_bits(),
            p.z.to_bits(),
            q.x.to_bits(),
            q.y.to_bits(),
            q.z.to_bits(),
            q.w.to_bits(),
            u64::from(input.buttons.primary),
        ]);
    };
    lp.run_with(1.0, &mut record);
    lp.operator.begin_task();
    lp.run_with(9.0, &mut record);
    bits
}

#[test]
fn same_seed_same_inputs_bit_for_bit_other_seeds_differ() {
    let a = inputs_bits(21);
    assert_eq!(a.len(), 10_000);
    assert!(a == inputs_bits(21));
    let b = inputs_bits(22);
    // The tremor phases differ from the first samples, before any glance counts.
    let first_second = |v: &[[u64; 8]]| {
        v[..1000]
            .iter()
            .map(|s| s[..3].to_vec())
            .collect::<Vec<_>>()
    };
    assert_ne!(first_second(&a), first_second(&b));
    // At the very first sample only the tremor's phases count.
    assert_ne!(a[0][..3], b[0][..3]);
    // So does the pursuit (noise, tremor, direction error).
    assert_ne!(a[1000..], b[1000..]);
}

// --- validation -----------------------------------------------------------------------------

type Edit<T> = fn(&mut T);

#[test]
fn validation_names_the_key() {
    assert!(SimOperator::new(&expert(), &setup(), 0).is_ok());
    assert!(SimOperator::new(&novice(), &setup(), 0).is_ok());
    assert!(expert().validate().is_ok() && novice().validate().is_ok());
    let cases: [(Edit<OperatorProfile>, &str); 24] = [
        (|p| p.reaction_delay = -0.1, "reaction_delay"),
        (|p| p.reaction_delay = f64::NAN, "reaction_delay"),
        (|p| p.perception_period = 0.0, "perception_period"),
        (|p| p.perception_noise = -0.01, "perception_noise"),
        (|p| p.depth_perception = 2.5, "depth_perception"),
        (|p| p.direction_error = 2.0, "direction_error"),
        (|p| p.hand_gain = 0.0, "hand_gain"),
        (|p| p.max_hand_speed = f64::INFINITY, "max_hand_speed"),
        (|p| p.hand_stiffness = 0.0, "hand_stiffness"),
        (|p| p.hand_mass = 0.0, "hand_mass"),
        (|p| p.hand_mass = f64::NAN, "hand_mass"),
        (|p| p.hand_damping_ratio = -1.0, "hand_damping_ratio"),
        (|p| p.tremor_amplitude = -0.001, "tremor_amplitude"),
        (|p| p.tremor_frequency = f64::NAN, "tremor_frequency"),
        (|p| p.yaw_tolerance = -0.1, "yaw_tolerance"),
        (|p| p.yaw_gain = -1.0, "yaw_gain"),
        (|p| p.max_twist = -0.1, "max_twist"),
        (|p| p.max_twist = 3.5, "max_twist"),
        (|p| p.twist_rate = 0.0, "twist_rate"),
        (|p| p.standoff = -0.25, "standoff"),
        (|p| p.engage_after = -1.0, "engage_after"),
        (|p| p.engage_after = f64::INFINITY, "engage_after"),
        (|p| p.reaction_delay = 6.0, "reaction_delay"),
        (|p| p.perception_period = 2.0, "perception_period"),
    ];
    for (edit, key) in cases {
        let profile = with(expert(), edit);
        let error = SimOperator::new(&profile, &setup(), 0).unwrap_err();
        assert_eq!(error.key, key, "{profile:?}");
        assert_eq!(profile.validate().unwrap_err().key, key);
    }
    let cases: [(Edit<OperatorSetup>, &str, &str); 5] = [
        (|s| s.scale.y = 0.0, "scale", "y:"),
        (|s| s.scale.z = f64::NAN, "scale", "z:"),
        (
            |s| s.workspace_half_extents.x = -0.08,
            "workspace_half_extents",
            "x:",
        ),
        (|s| s.yaw_deadband = -0.1, "yaw_deadband", ""),
        (|s| s.yaw_deadband = f64::NAN, "yaw_deadband", ""),
    ];
    for (edit, key, axis) in cases {
        let mut s = setup();
        edit(&mut s);
        let error = SimOperator::new(&expert(), &s, 0).unwrap_err();
        assert_eq!(error.key, key, "{s:?}");
        assert!(error.reason.starts_with(axis), "{}", error.reason);
    }
}

// --- allocation -----------------------------------------------------------------------------

#[test]
fn observing_and_reading_the_stylus_do_not_allocate() {
    let profile = novice();
    let mut sphere = sphere_at(P_SO + Vector3::new(-2.0, 1.0, 0.0), 1.5);
    sphere.velocity = Vector3::new(0.1, 0.0, 0.0);
    let mut lp = Loop::new(&profile, 13, sphere);
    lp.rate_drive = true;
    lp.yaw_drive = true;
    lp.force = Vector3::new(1.0, -0.5, 0.2);
    let ((), allocations) = counted(|| {
        // Waiting, holding (the glances pile up to the queue's capacity), then tracking,
        // twisting and pushing, far and near.
        lp.run(2.0);
        lp.operator.begin_task();
        lp.run(10.0);
        // Odd callers: repeated, backward and non-finite times, a non-finite force.
        let view = View {
            camera: lp.camera(),
            tcp: lp.tcp(),
            sphere: lp.sphere,
        };
        for time in [12.0, 12.0, 11.0, f64::NAN, f64::INFINITY, 13.0] {
            lp.operator.observe(time, &view);
            let _ = lp.operator.input(time, &Vector3::new(f64::NAN, 0.0, 0.0));
        }
    });
    assert_eq!(allocations, 0, "allocations in 12 s");
    let (_, check) = counted(|| Box::new(1u8));
    assert_eq!(check, 1, "the counter counts");
}

// --- novice and expert ----------------------------------------------------------------------

/// The TCP's mean distance from the goal of a sphere crossing the image at 0.1 m/s, over 20 s
/// of pursuit with the base driven by the bubble (Eq. 3), m.
fn mean_distance_chasing(profile: &OperatorProfile, seed: u64) -> f64 {
    // The goal starts on the TCP and sets off to the right (across the image) once the task
    // begins.
    let sphere = sphere_with_goal(P_SO, 0.0, profile.standoff);
    let mut lp = Loop::new(profile, seed, sphere);
    lp.rate_drive = true;
    lp.engage();
    lp.sphere.velocity = Vector3::new(0.0, 0.1, 0.0);
    let (mut sum, mut n) = (0.0, 0.0);
    lp.run_with(20.0, |lp, _| {
        sum += lp.distance();
        n += 1.0;
    });
    sum / n
}

#[test]
fn the_expert_follows_a_moving_sphere_closer_than_the_novice() {
    for seed in 1..=3 {
        let expert = mean_distance_chasing(&expert(), seed);
        let novice = mean_distance_chasing(&novice(), seed);
        assert!(
            expert < novice,
            "seed {seed}: expert {expert} m, novice {novice} m"
        );
    }
}
