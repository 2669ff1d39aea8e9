//! The paper's virtual scenario and its task index (paper Sect. IV / Eq. 8, `docs/controller.md` §8).
//!
//! A sphere with a marked spot drifts through a walled arena, pulled by an attractive pole
//! (a position and a spot yaw) that is redrawn at random every few seconds and pushed back by
//! repulsive walls. The operator must keep the robot's TCP close to the sphere, on the spot's
//! side, while yawing the camera to keep the spot in view; [`task_index`] scores one sample and
//! [`ScoreAccumulator`] turns a trial's samples into its score.
//!
//! Everything here is pure: no I/O, no clock (time is the `dt` handed to [`Scenario::step`]), no
//! allocation in `step`, and the same trajectory bit for bit for a seed. All quantities are SI
//! (m, s, rad) in the world frame `s`, Z up.

use core::f64::consts::{FRAC_PI_2, PI, TAU};

use nalgebra::Vector3;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;
use tandem_hal::types::wrap_angle;

use tandem_hal::config::{InvalidConfig, in_range, positive};

/// The ChaCha8 stream the scenario draws its poles from. The simulated devices of a
/// [`SimWorld`](tandem_sim::SimWorld) use the streams 0, 1, 2, ... (one per device), so a scenario
/// and a world built from the same seed draw independent numbers.
pub const SCENARIO_STREAM: u64 = 0x5CE7_A210;

/// The longest interval, s, the scenario integrates in one go: [`Scenario::step`] splits a
/// longer `dt` into equal sub-steps no longer than this, so that a coarse caller sees the same
/// physics as a fine one.
pub const SCENARIO_SUBSTEP: f64 = 0.01;

/// The braking deceleration of the wall envelope, as a fraction of `max_acceleration`. At most
/// `1/sqrt(2)`, so that braking toward two walls at once (a corner) still fits the acceleration
/// bound.
const BRAKING_FRACTION: f64 = 0.5;

/// The envelope keeps the sphere this far inside the walls, m, so that rounding in the position
/// update can never carry it across one.
const WALL_INSET: f64 = 1e-9;

/// The smallest free distance, m, the wall repulsion divides by.
const MIN_WALL_DISTANCE: f64 = 1e-6;

/// The XY projection of (TCP - sphere centre) below which the TCP is on no side of the sphere,
/// m ([`task_index`]).
const MIN_HORIZONTAL_OFFSET: f64 = 1e-9;

/// Configuration of the virtual scenario (TOML section `[study.scenario]` of a rig file; paper Sect. IV, `docs/controller.md` §8). Positions are in the world frame `s`, SI units.
///
/// The defaults keep the sphere slower than the robot an operator drives: its 0.2 m/s top speed
/// stays under the 0.2-0.3 m/s an operator holds with the base in rate mode (the rate gain
/// `k_V` of the mapping approaches 0.5 m/s only far outside the bubble), and its 0.3 rad/s top
/// yaw rate under the ~0.4 rad/s at which the camera's yaw follows the stylus (the yaw rate gain
/// `k_R` is 0.6 rad/s). A faster sphere could not be followed, and no operator could score
/// (`docs/controller.md` §8 asks to start near 0.25 m/s and 0.3 rad/s).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct ScenarioConfig {
    /// Centre of the arena in the world XY plane, m (default `[0, 0]`).
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub centre: [f64; 2],
    /// Extent of the arena along world X and Y, m (default `[8, 8]`). The walls stand at
    /// `centre +- size / 2`.
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub size: [f64; 2],
    /// Radius of the sphere, m (default 0.15).
    pub sphere_radius: f64,
    /// Height of the sphere's centre above the world's XY plane, m (default 0.9, within the
    /// arm's reach from the base). The sphere moves in this horizontal plane only.
    pub height: f64,
    /// Starting position of the sphere's centre in world XY, m (default `[-1.5, 0]`). The whole
    /// sphere must lie inside the arena.
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub initial_position: [f64; 2],
    /// Starting heading of the spot's outward normal in world XY, rad from world X (default 0).
    pub initial_yaw: f64,
    /// A new pole is drawn after a uniform random time in `[min, max]`, s (default `[5, 8]`,
    /// the paper's 5-8 s).
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub pole_interval: [f64; 2],
    /// Poles are drawn at least this far inside the walls, measured from the sphere's surface,
    /// m (default 1.0, as far as the walls reach, so that a pole is never inside a wall's
    /// influence and the sphere comes to rest on it).
    pub pole_margin: f64,
    /// Largest speed of the sphere, m/s (default 0.2).
    pub max_speed: f64,
    /// Largest acceleration of the sphere, m/s^2 (default 0.2: top speed within 1 s).
    pub max_acceleration: f64,
    /// Largest yaw rate of the spot, rad/s (default 0.3).
    pub max_yaw_rate: f64,
    /// Largest yaw acceleration of the spot, rad/s^2 (default 0.3).
    pub max_yaw_acceleration: f64,
    /// Stiffness of the attractive pole: acceleration per metre of distance to it, 1/s^2
    /// (default 0.25).
    pub attraction: f64,
    /// Velocity damping, acceleration per m/s of speed, 1/s (default 1.0; with the default
    /// `attraction`, critically damped: the sphere settles on a pole without overshoot).
    pub damping: f64,
    /// The walls repel the sphere while its surface is closer than this to them, m (default
    /// 1.0).
    pub wall_influence: f64,
    /// Strength `k` of a wall's repulsion `k (1/d - 1/d_0) / d^2` (Khatib's form, `d` the free
    /// distance from the sphere's surface to the wall, `d_0` = `wall_influence`), capped at
    /// `max_acceleration` per wall, m^4/s^2 (default 0.02: 0.08 m/s^2 at 0.5 m, the cap from
    /// about 0.39 m). 0 turns the repulsion off; the sphere still never leaves the arena.
    pub wall_gain: f64,
    /// Stiffness of the spot's yaw toward the pole's yaw, 1/s^2 (default 0.25).
    pub yaw_attraction: f64,
    /// Yaw-rate damping, 1/s (default 1.0, critically damped with the default
    /// `yaw_attraction`).
    pub yaw_damping: f64,
}

impl Default for ScenarioConfig {
    fn default() -> Self {
        ScenarioConfig {
            centre: [0.0, 0.0],
            size: [8.0, 8.0],
            sphere_radius: 0.15,
            height: 0.9,
            initial_position: [-1.5, 0.0],
            initial_yaw: 0.0,
            pole_interval: [5.0, 8.0],
            pole_margin: 1.0,
            max_speed: 0.2,
            max_acceleration: 0.2,
            max_yaw_rate: 0.3,
            max_yaw_acceleration: 0.3,
            attraction: 0.25,
            damping: 1.0,
            wall_influence: 1.0,
            wall_gain: 0.02,
            yaw_attraction: 0.25,
            yaw_damping: 1.0,
        }
    }
}

impl ScenarioConfig {
    /// Checks every value, and that they fit together: the poles must have room inside the
    /// arena (`2 (sphere_radius + pole_margin) < size` on each axis) and the sphere must start
    /// wholly inside it.
    ///
    /// # Errors
    /// The first [`InvalidConfig`], naming the key.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        use crate::trial::bounds as b;
        use tandem_hal::config::{
            each_positive_at_most, each_within, non_negative_at_most as nn, positive_at_most as pos,
        };
        const ARENA: &str = "the arena";
        const SPHERE: &str = "the sphere's motion";
        each_within("centre", &self.centre, b::DISTANCE, "m", ARENA)?;
        each_positive_at_most("size", &self.size, b::DISTANCE, "m", ARENA)?;
        let [size_x, size_y] = self.size;
        pos("sphere_radius", self.sphere_radius, b::DISTANCE, "m", ARENA)?;
        each_within("height", &[self.height], b::DISTANCE, "m", ARENA)?;
        nn("pole_margin", self.pole_margin, b::DISTANCE, "m", ARENA)?;
        each_within(
            "initial_position",
            &self.initial_position,
            b::DISTANCE,
            "m",
            ARENA,
        )?;
        each_within(
            "initial_yaw",
            &[self.initial_yaw],
            tandem_hal::config::bounds::ANGLE,
            "rad",
            ARENA,
        )?;
        each_positive_at_most(
            "pole_interval",
            &self.pole_interval,
            b::DURATION,
            "s",
            SPHERE,
        )?;
        pos("max_speed", self.max_speed, b::SPEED, "m/s", SPHERE)?;
        pos(
            "max_acceleration",
            self.max_acceleration,
            b::ACCELERATION,
            "m/s^2",
            SPHERE,
        )?;
        pos(
            "max_yaw_rate",
            self.max_yaw_rate,
            b::YAW_RATE,
            "rad/s",
            SPHERE,
        )?;
        pos(
            "max_yaw_acceleration",
            self.max_yaw_acceleration,
            b::ACCELERATION,
            "rad/s^2",
            SPHERE,
        )?;
        pos("attraction", self.attraction, b::GAIN, "1/s^2", SPHERE)?;
        nn("damping", self.damping, b::GAIN, "1/s", SPHERE)?;
        pos(
            "wall_influence",
            self.wall_influence,
            b::DISTANCE,
            "m",
            ARENA,
        )?;
        nn("wall_gain", self.wall_gain, b::WALL_GAIN, "m^4/s^2", SPHERE)?;
        pos(
            "yaw_attraction",
            self.yaw_attraction,
            b::GAIN,
            "1/s^2",
            SPHERE,
        )?;
        nn("yaw_damping", self.yaw_damping, b::GAIN, "1/s", SPHERE)?;
        let room = 2.0 * (self.sphere_radius + self.pole_margin);
        if !(room < size_x && room < size_y) {
            return Err(InvalidConfig::new(
                "pole_margin",
                format!(
                    "leaves no room for poles: 2 (sphere_radius + pole_margin) = {room} m must be \
                     less than each size, {size_x} and {size_y} m"
                ),
            ));
        }
        let [x, y] = self.initial_position;
        if !inside_arena(self.centre, self.size, x, y, self.sphere_radius) {
            return Err(InvalidConfig::new(
                "initial_position",
                format!(
                    "puts the sphere (radius {} m) outside the arena, got [{x}, {y}] m",
                    self.sphere_radius
                ),
            ));
        }
        let [min_interval, max_interval] = self.pole_interval;
        positive("pole_interval", min_interval)?;
        if !(max_interval.is_finite() && max_interval >= min_interval) {
            return Err(InvalidConfig::new(
                "pole_interval",
                format!("must be [min, max] with min <= max, got [{min_interval}, {max_interval}]"),
            ));
        }
        Ok(())
    }
}

/// An attractive pole of the potential field (paper Sect. IV, `docs/controller.md` §8).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pole {
    /// Where it pulls the sphere's centre, world XY, m.
    pub position: [f64; 2],
    /// The heading it turns the spot's outward normal to, rad from world X in (-pi, pi].
    pub yaw: f64,
    /// Scenario time at which it was drawn, s.
    pub since: f64,
}

/// The sphere's state in the world frame `s`, SI units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sphere {
    /// Centre, m. Its Z is the configured `height`.
    pub centre: Vector3<f64>,
    /// Velocity of the centre, m/s (Z is 0).
    pub velocity: Vector3<f64>,
    /// The acceleration applied over the last sub-step, m/s^2 (Z is 0): the change of
    /// `velocity` over that sub-step divided by its length, so it respects `max_acceleration`.
    pub acceleration: Vector3<f64>,
    /// Radius, m.
    pub radius: f64,
    /// Heading of the spot's outward normal, rad from world X in (-pi, pi].
    pub spot_yaw: f64,
    /// Rate of `spot_yaw`, rad/s (positive counter-clockwise seen from above).
    pub spot_yaw_rate: f64,
    /// The yaw acceleration applied over the last sub-step, rad/s^2.
    pub spot_yaw_acceleration: f64,
}

impl Sphere {
    /// The spot's outward normal: the unit horizontal vector `(cos yaw, sin yaw, 0)` in `s`.
    pub fn spot_normal(&self) -> Vector3<f64> {
        let (s, c) = self.spot_yaw.sin_cos();
        Vector3::new(c, s, 0.0)
    }
}

/// The XY limits of the sphere's centre: the walls moved inward by the radius, m.
#[derive(Clone, Copy, Debug)]
struct Bounds {
    x_min: f64,
    x_max: f64,
    y_min: f64,
    y_max: f64,
}

/// The virtual scenario of the paper's user study (paper Sect. IV, `docs/controller.md` §8): a sphere moved
/// by a potential field in a walled arena.
///
/// The field pulls the sphere toward its current [`Pole`] with a spring
/// (`attraction (pole - p) - damping v`) and pushes it away from each wall within
/// `wall_influence` of its surface; the result is clamped to `max_acceleration`, the speed to
/// `max_speed`. The spot's yaw follows the pole's yaw the same way (the shortest way round),
/// within `max_yaw_acceleration` and `max_yaw_rate`. A new pole, uniform in the arena shrunk by
/// `sphere_radius + pole_margin` with a uniform yaw, is drawn every `pole_interval` (uniform).
///
/// The sphere never leaves the arena, whatever the gains, without any clamp on its position:
/// a braking envelope limits the velocity toward each wall to `sqrt(2 a_b d)`, `d` the free
/// distance left and `a_b` half of `max_acceleration` (so two walls at once, in a corner, still
/// fit the bound), solved for the position at the end of the sub-step, so the sphere can always
/// stop before the wall.
///
/// ```
/// use tandem_study::{Scenario, ScenarioConfig};
///
/// let mut scenario = Scenario::new(&ScenarioConfig::default(), 7).unwrap();
/// for _ in 0..6000 {
///     scenario.step(0.01); // s
/// }
/// let sphere = scenario.sphere();
/// assert!((scenario.time() - 60.0).abs() < 1e-6);
/// assert!(scenario.contains(&sphere));
/// assert!(sphere.velocity.norm() <= 0.2 + 1e-9); // m/s
/// assert!(scenario.poles_drawn() >= 8); // one every 5-8 s
/// ```
#[derive(Clone, Debug)]
pub struct Scenario {
    config: ScenarioConfig,
    rng: ChaCha8Rng,
    bounds: Bounds,
    time: f64,
    /// Centre in world XY, m.
    position: [f64; 2],
    /// m/s.
    velocity: [f64; 2],
    /// m/s^2, applied over the last sub-step.
    acceleration: [f64; 2],
    /// rad in (-pi, pi].
    yaw: f64,
    /// rad/s.
    yaw_rate: f64,
    /// rad/s^2, applied over the last sub-step.
    yaw_acceleration: f64,
    pole: Pole,
    next_pole_at: f64,
    poles_drawn: u64,
}

impl Scenario {
    /// A scenario at time 0: the sphere at rest at `initial_position` with its spot at
    /// `initial_yaw`, the first pole drawn, and the time of the next one. The poles come from
    /// ChaCha8 seeded with `seed` on stream [`SCENARIO_STREAM`].
    ///
    /// # Errors
    /// [`InvalidConfig`] from [`ScenarioConfig::validate`].
    pub fn new(config: &ScenarioConfig, seed: u64) -> Result<Scenario, InvalidConfig> {
        config.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(SCENARIO_STREAM);
        let [cx, cy] = config.centre;
        let [sx, sy] = config.size;
        let r = config.sphere_radius;
        let bounds = Bounds {
            x_min: cx - 0.5 * sx + r,
            x_max: cx + 0.5 * sx - r,
            y_min: cy - 0.5 * sy + r,
            y_max: cy + 0.5 * sy - r,
        };
        let yaw = wrap_angle(config.initial_yaw);
        let mut scenario = Scenario {
            config: config.clone(),
            rng,
            bounds,
            time: 0.0,
            position: config.initial_position,
            velocity: [0.0; 2],
            acceleration: [0.0; 2],
            yaw,
            yaw_rate: 0.0,
            yaw_acceleration: 0.0,
            pole: Pole {
                position: config.initial_position,
                yaw,
                since: 0.0,
            },
            next_pole_at: 0.0,
            poles_drawn: 0,
        };
        scenario.draw_pole(0.0);
        Ok(scenario)
    }

    /// Advances the scenario by `dt`, s, in equal sub-steps of at most [`SCENARIO_SUBSTEP`]
    /// (the cost grows with `dt`). A pole is drawn at the end of the sub-step that reaches its
    /// time (and pulls from the next sub-step on); at most one pole is drawn per sub-step. A
    /// `dt` that is not a positive finite number does nothing. Does not allocate.
    pub fn step(&mut self, dt: f64) {
        if !(dt.is_finite() && dt > 0.0) {
            return;
        }
        let count = (dt / SCENARIO_SUBSTEP).ceil().max(1.0);
        let h = dt / count;
        // `count` is a positive whole number; the cast saturates for an absurd `dt`.
        for _ in 0..count as u64 {
            self.substep(h);
        }
    }

    /// Time since the start, s.
    pub fn time(&self) -> f64 {
        self.time
    }

    /// The sphere now, in the world frame `s`.
    pub fn sphere(&self) -> Sphere {
        let [x, y] = self.position;
        let [vx, vy] = self.velocity;
        let [ax, ay] = self.acceleration;
        Sphere {
            centre: Vector3::new(x, y, self.config.height),
            velocity: Vector3::new(vx, vy, 0.0),
            acceleration: Vector3::new(ax, ay, 0.0),
            radius: self.config.sphere_radius,
            spot_yaw: self.yaw,
            spot_yaw_rate: self.yaw_rate,
            spot_yaw_acceleration: self.yaw_acceleration,
        }
    }

    /// The pole pulling the sphere now.
    pub fn pole(&self) -> Pole {
        self.pole
    }

    /// Scenario time at which the next pole is drawn, s.
    pub fn next_pole_at(&self) -> f64 {
        self.next_pole_at
    }

    /// How many poles have been drawn, the first one (at time 0) included.
    pub fn poles_drawn(&self) -> u64 {
        self.poles_drawn
    }

    /// The configuration it runs.
    pub fn config(&self) -> &ScenarioConfig {
        &self.config
    }

    /// Whether the whole of `sphere` (its centre +- its radius along world X and Y) lies within
    /// this scenario's arena, walls included. False for a non-finite centre or radius.
    pub fn contains(&self, sphere: &Sphere) -> bool {
        inside_arena(
            self.config.centre,
            self.config.size,
            sphere.centre.x,
            sphere.centre.y,
            sphere.radius,
        )
    }

    /// Draws the pole due at `at`, s, and the time of the next one. Uniform draws in [0, 1)
    /// scaled into the (validated, non-empty) ranges: no panicking path.
    fn draw_pole(&mut self, at: f64) {
        let c = &self.config;
        let inset = c.pole_margin;
        let b = self.bounds;
        let (x_lo, x_hi) = (b.x_min + inset, b.x_max - inset);
        let (y_lo, y_hi) = (b.y_min + inset, b.y_max - inset);
        let [min_interval, max_interval] = c.pole_interval;
        let ux: f64 = self.rng.random();
        let uy: f64 = self.rng.random();
        let uyaw: f64 = self.rng.random();
        let ut: f64 = self.rng.random();
        self.pole = Pole {
            position: [x_lo + ux * (x_hi - x_lo), y_lo + uy * (y_hi - y_lo)],
            // PI - [0, 2 pi) is (-pi, pi]; wrapped against rounding onto -pi.
            yaw: wrap_angle(PI - uyaw * TAU),
            since: at,
        };
        self.next_pole_at = at + min_interval + ut * (max_interval - min_interval);
        self.poles_drawn = self.poles_drawn.saturating_add(1);
    }

    /// One sub-step of `h` s (0 < h <= [`SCENARIO_SUBSTEP`]), semi-implicit Euler.
    fn substep(&mut self, h: f64) {
        self.translate(h);
        self.turn(h);
        self.time += h;
        if self.time >= self.next_pole_at {
            self.draw_pole(self.next_pole_at);
        }
    }

    /// The field's acceleration at the current state, before any limit, m/s^2.
    fn field(&self) -> [f64; 2] {
        let c = &self.config;
        let b = self.bounds;
        let [x, y] = self.position;
        let [vx, vy] = self.velocity;
        let [px, py] = self.pole.position;
        let wall = |d: f64| wall_repulsion(d, c.wall_influence, c.wall_gain, c.max_acceleration);
        [
            c.attraction * (px - x) - c.damping * vx + wall(x - b.x_min) - wall(b.x_max - x),
            c.attraction * (py - y) - c.damping * vy + wall(y - b.y_min) - wall(b.y_max - y),
        ]
    }

    /// The translation over one sub-step (paper Sect. IV, `docs/controller.md` §8).
    ///
    /// 1. Brake: clamp each velocity component into the wall envelope for this sub-step. The
    ///    envelope left the previous velocity at most `a_b h` outside on each axis, so this
    ///    costs at most `sqrt(2) a_b h <= max_acceleration h`.
    /// 2. Add the field's acceleration, clamped to what is left of `max_acceleration`.
    /// 3. Clamp into the envelope again, then the speed to `max_speed`. Both are projections
    ///    onto convex sets holding the braked velocity, so they do not move the velocity further
    ///    from it: the total change stays within `max_acceleration h`.
    fn translate(&mut self, h: f64) {
        let c = &self.config;
        let a_max = c.max_acceleration;
        let a_brake = BRAKING_FRACTION * a_max;
        let b = self.bounds;
        let [x, y] = self.position;
        let [vx, vy] = self.velocity;
        let (x_lo, x_hi) = (
            -envelope(x - (b.x_min + WALL_INSET), a_brake, h),
            envelope((b.x_max - WALL_INSET) - x, a_brake, h),
        );
        let (y_lo, y_hi) = (
            -envelope(y - (b.y_min + WALL_INSET), a_brake, h),
            envelope((b.y_max - WALL_INSET) - y, a_brake, h),
        );
        let braked = [clamp(vx, x_lo, x_hi), clamp(vy, y_lo, y_hi)];
        let [bx, by] = braked;
        let budget = (a_max - (bx - vx).hypot(by - vy) / h).max(0.0);
        let [fx, fy] = clamp_norm(self.field(), budget);
        let free = [
            clamp(bx + fx * h, x_lo, x_hi),
            clamp(by + fy * h, y_lo, y_hi),
        ];
        let [nvx, nvy] = clamp_norm(free, c.max_speed);
        // (v' - v) / h is within the bound up to rounding; the clamp only guards the report.
        self.acceleration = clamp_norm([(nvx - vx) / h, (nvy - vy) / h], a_max);
        self.velocity = [nvx, nvy];
        self.position = [x + nvx * h, y + nvy * h];
    }

    /// The spot's yaw over one sub-step: the same spring toward the pole's yaw, the shortest
    /// way round.
    fn turn(&mut self, h: f64) {
        let c = &self.config;
        let error = wrap_angle(self.pole.yaw - self.yaw);
        let wanted = clamp_abs(
            c.yaw_attraction * error - c.yaw_damping * self.yaw_rate,
            c.max_yaw_acceleration,
        );
        let rate = clamp_abs(self.yaw_rate + wanted * h, c.max_yaw_rate);
        self.yaw_acceleration = clamp_abs((rate - self.yaw_rate) / h, c.max_yaw_acceleration);
        self.yaw_rate = rate;
        self.yaw = wrap_angle(self.yaw + rate * h);
    }
}

/// Whether a sphere of radius `r` centred at `(x, y)` lies wholly in the arena of `centre` and
/// `size` (m, world XY), walls included; false for any non-finite input.
fn inside_arena(centre: [f64; 2], size: [f64; 2], x: f64, y: f64, r: f64) -> bool {
    let [cx, cy] = centre;
    let [sx, sy] = size;
    r >= 0.0
        && x - r >= cx - 0.5 * sx
        && x + r <= cx + 0.5 * sx
        && y - r >= cy - 0.5 * sy
        && y + r <= cy + 0.5 * sy
}

/// The largest speed toward a wall, m/s, at free distance `d` (m) from it, such that after a
/// sub-step of `h` s at that speed the speed is still within `sqrt(2 a d')` of the new free
/// distance `d' = d - u h`: the positive root of `u^2 + 2 a h u - 2 a d = 0`. Never negative,
/// and 0 at (or beyond) the wall.
fn envelope(d: f64, a: f64, h: f64) -> f64 {
    let ah = a * h;
    ((ah * ah + 2.0 * a * d.max(0.0)).sqrt() - ah).max(0.0)
}

/// A wall's repulsion away from it, m/s^2, at free distance `d` (m) from the sphere's surface:
/// Khatib's `gain (1/d - 1/influence) / d^2` inside `influence`, capped at `cap`.
fn wall_repulsion(d: f64, influence: f64, gain: f64, cap: f64) -> f64 {
    if d >= influence || gain <= 0.0 {
        return 0.0;
    }
    let d = d.max(MIN_WALL_DISTANCE);
    (gain * (1.0 / d - 1.0 / influence) / (d * d)).min(cap)
}

/// `value` limited to `[lo, hi]` (with `lo <= hi`); unlike `f64::clamp`, never panics.
fn clamp(value: f64, lo: f64, hi: f64) -> f64 {
    value.max(lo).min(hi)
}

/// `value` limited to `[-limit, limit]`.
fn clamp_abs(value: f64, limit: f64) -> f64 {
    clamp(value, -limit, limit)
}

/// The vector scaled down to a norm of at most `limit` (`limit >= 0`).
fn clamp_norm(v: [f64; 2], limit: f64) -> [f64; 2] {
    let [x, y] = v;
    let norm = x.hypot(y);
    if norm > limit {
        let k = limit / norm;
        [x * k, y * k]
    } else {
        v
    }
}

/// The constants of the task index of Eq. 8 (TOML section `[study.index]`; paper Sect. IV / Eq. 8,
/// `docs/controller.md` §8).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct IndexConfig {
    /// The angle `alpha_0` from the spot's normal beyond which the TCP scores nothing, rad in
    /// (0, pi] (default pi/2: the TCP must be on the spot's half of the sphere).
    pub alpha_0: f64,
    /// The distance `D_0` from the sphere's centre within which the TCP scores fully, m
    /// (default 0.4).
    pub d_0: f64,
}

impl Default for IndexConfig {
    fn default() -> Self {
        IndexConfig {
            alpha_0: FRAC_PI_2,
            d_0: 0.4,
        }
    }
}

impl IndexConfig {
    /// Checks every value.
    ///
    /// # Errors
    /// The first [`InvalidConfig`], naming the key.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        positive("alpha_0", self.alpha_0)?;
        in_range("alpha_0", self.alpha_0, 0.0, PI)?;
        tandem_hal::config::positive_at_most(
            "d_0",
            self.d_0,
            crate::trial::bounds::DISTANCE,
            "m",
            "the index's distance (Eq. 8)",
        )
    }
}

/// One sample of the task index (paper Eq. 8).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TaskIndex {
    /// Angle between the spot's outward normal and the horizontal direction from the sphere's
    /// centre to the TCP, rad in [0, pi].
    pub alpha: f64,
    /// Distance `D` from the sphere's centre to the TCP, m.
    pub distance: f64,
    /// The index, in [0, 1].
    pub value: f64,
}

/// The task index of one sample (paper Sect. IV / Eq. 8, `docs/controller.md` §8): how well the TCP, at
/// `tcp` (world frame `s`, m), sits close to `sphere` on its spot's side.
///
/// This is tandem's reading of Eq. 8. The repository does not hold the paper's typeset
/// equation: `docs/controller.md` §8 fixes its quantities, `alpha`, `D`, `alpha_0` and `D_0`, and this
/// piecewise form, continuous in `alpha` and `D`, is the reading implemented here:
///
/// - `D = |TCP - centre|` (3-D), m;
/// - `alpha` is the angle between the spot's outward normal (horizontal) and the XY projection
///   of `TCP - centre`, in [0, pi]; if that projection is shorter than 1e-9 m (the TCP straight
///   above or below the centre, on no side), `alpha = pi/2`;
/// - `value = 0` if `alpha >= alpha_0` (the TCP is not on the spot's side);
/// - else `value = 1 - alpha / alpha_0` if `D <= D_0`;
/// - else `value = (1 - alpha / alpha_0) D_0 / D`.
///
/// Non-finite inputs give a value of 0 (with `alpha` and `distance` as computed); this never
/// panics.
///
/// ```
/// use nalgebra::Vector3;
/// use tandem_study::{IndexConfig, Scenario, ScenarioConfig, task_index};
///
/// let sphere = Scenario::new(&ScenarioConfig::default(), 1).unwrap().sphere();
/// let normal = sphere.spot_normal();
/// // 0.2 m out along the spot's normal: full marks.
/// let i = task_index(&IndexConfig::default(), &(sphere.centre + 0.2 * normal), &sphere);
/// assert!((i.value - 1.0).abs() < 1e-12);
/// // 0.8 m out: D_0 / D = 0.5.
/// let i = task_index(&IndexConfig::default(), &(sphere.centre + 0.8 * normal), &sphere);
/// assert!((i.value - 0.5).abs() < 1e-12);
/// // Behind the sphere: nothing.
/// let i = task_index(&IndexConfig::default(), &(sphere.centre - 0.2 * normal), &sphere);
/// assert_eq!(i.value, 0.0);
/// ```
pub fn task_index(config: &IndexConfig, tcp: &Vector3<f64>, sphere: &Sphere) -> TaskIndex {
    let offset = tcp - sphere.centre;
    let distance = offset.norm();
    let horizontal = offset.x.hypot(offset.y);
    let alpha = if horizontal < MIN_HORIZONTAL_OFFSET {
        FRAC_PI_2
    } else {
        let (s, c) = sphere.spot_yaw.sin_cos();
        let along = c * offset.x + s * offset.y;
        let across = c * offset.y - s * offset.x;
        across.abs().atan2(along)
    };
    let (alpha_0, d_0) = (config.alpha_0, config.d_0);
    let value = if !(alpha.is_finite() && distance.is_finite()) || alpha >= alpha_0 {
        0.0
    } else if distance <= d_0 {
        1.0 - alpha / alpha_0
    } else {
        (1.0 - alpha / alpha_0) * d_0 / distance
    };
    TaskIndex {
        alpha,
        distance,
        value: if value.is_finite() {
            clamp(value, 0.0, 1.0)
        } else {
            0.0
        },
    }
}

/// The running means of a trial's task-index samples (paper Sect. IV, `docs/controller.md` §8): the trial
/// score is 100 times the mean index. Fixed size, no allocation.
///
/// ```
/// use tandem_study::{ScoreAccumulator, TaskIndex};
///
/// let mut score = ScoreAccumulator::default();
/// score.add(&TaskIndex { alpha: 0.0, distance: 0.2, value: 1.0 });
/// score.add(&TaskIndex { alpha: 1.0, distance: 0.6, value: 0.5 });
/// assert_eq!(score.samples(), 2);
/// assert_eq!(score.score(), 75.0);
/// assert_eq!(score.mean_distance(), 0.4); // m
/// ```
#[derive(Clone, Copy, Debug, Default)]
pub struct ScoreAccumulator {
    samples: u64,
    value_sum: f64,
    distance_sum: f64,
    alpha_sum: f64,
}

impl ScoreAccumulator {
    /// Adds one sample. A non-finite `distance` or `alpha` (from a non-finite TCP) makes the
    /// matching mean non-finite too; `value` is always finite.
    pub fn add(&mut self, sample: &TaskIndex) {
        self.samples = self.samples.saturating_add(1);
        self.value_sum += sample.value;
        self.distance_sum += sample.distance;
        self.alpha_sum += sample.alpha;
    }

    /// How many samples were added.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// The mean index, in [0, 1] (0 with no samples).
    pub fn mean_index(&self) -> f64 {
        self.mean(self.value_sum)
    }

    /// The trial score: 100 times the mean index, in [0, 100] (0 with no samples).
    pub fn score(&self) -> f64 {
        100.0 * self.mean_index()
    }

    /// The mean distance `D` from the sphere's centre to the TCP, m (0 with no samples).
    pub fn mean_distance(&self) -> f64 {
        self.mean(self.distance_sum)
    }

    /// The mean angle `alpha` from the spot's normal, rad (0 with no samples).
    pub fn mean_alpha(&self) -> f64 {
        self.mean(self.alpha_sum)
    }

    fn mean(&self, sum: f64) -> f64 {
        if self.samples == 0 {
            0.0
        } else {
            sum / self.samples as f64
        }
    }
}
