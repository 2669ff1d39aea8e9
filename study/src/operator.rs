//! A simulated operator for the paper's virtual user study (paper Sect. IV, `docs/controller.md` §8): a model
//! of a person holding the stylus, watching the drone's camera, and trying to keep the tool on
//! the moving sphere's spot.
//!
//! The operator uses the haptic interface as a person does. It sees only what the camera
//! shows: the tool, the sphere and its spot, expressed in the camera frame `c`. It turns what
//! it sees into a hand motion through the hand-eye relation it has learned (the camera's
//! placement in the haptic workspace `T_c^so` and the scale `K_S`), with a reaction delay, a
//! misjudged depth along the optical axis, a slight misjudged direction, a pursuit gain, a
//! hand-speed limit and a physiological tremor. It drives the base by pushing the tip beyond
//! the bubble's wall (the goal lies out of reach), yields to the rendered boundary force like a
//! compliant hand, twists the stylus to turn the camera until the spot faces it, and holds the
//! deadman.
//!
//! Frames: `s` world, `c` camera (Z along the optical axis), `so` the placed haptic workspace,
//! `mo` the haptic device's workspace (the tip's frame of reference; its axes are those of `so`
//! scaled by `K_S`, Eq. 1). Units: m, rad, s, N.

use std::collections::VecDeque;
use std::sync::Arc;

use nalgebra::{Isometry3, Rotation3, UnitQuaternion, Vector3};
use parking_lot::Mutex;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal, Uniform};
use serde::Deserialize;
use tandem_hal::Buttons;
use tandem_hal::config::{InvalidConfig, in_range, non_negative, positive};
use tandem_hal::types::wrap_angle;

use crate::scenario::Sphere;
use tandem_sim::{HapticInput, HapticSource};

/// The noise stream of the operator (distinct from the devices' streams, which count from 0,
/// and from the scenario's).
const OPERATOR_STREAM: u64 = 0x0_9E7A_7012;

/// How a simulated operator perceives and moves (TOML `[study.novice]`,
/// `[study.expert]` of a rig file). Start from [`OperatorProfile::expert`] or
/// [`OperatorProfile::novice`]; the defaults are the expert.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct OperatorProfile {
    /// Time from what the camera shows to the hand's response, s (visuo-motor reaction time).
    pub reaction_delay: f64,
    /// Interval between the operator's updates of its plan, s (people correct in discrete
    /// steps, a few tens of times a second).
    pub perception_period: f64,
    /// Standard deviation of the misjudged position of the tool relative to its goal, m, per
    /// axis of the camera frame, drawn anew at every update.
    pub perception_noise: f64,
    /// Share of the error along the optical axis that the operator perceives (depth is hard
    /// to judge in a monocular image; 1 judges it perfectly).
    pub depth_perception: f64,
    /// Error of the operator's hand-eye relation, rad: image directions are taken as turned
    /// this much about the vertical.
    pub direction_error: f64,
    /// Gain of the hand's pursuit of its planned tip position, 1/s.
    pub hand_gain: f64,
    /// Fastest the hand moves the tip, m/s.
    pub max_hand_speed: f64,
    /// Stiffness of the hand holding the stylus, N/m: a steady rendered force `F` displaces the
    /// tip from where the hand means it to be by `F / hand_stiffness`.
    pub hand_stiffness: f64,
    /// Effective mass of the hand and stylus, kg: the hand yields to the force as a
    /// mass-spring-damper, not at once (an instant yield to a force that depends on the tip's
    /// velocity would oscillate at the sample rate).
    pub hand_mass: f64,
    /// Damping ratio of the hand's yield, 1 critically damped.
    pub hand_damping_ratio: f64,
    /// Amplitude of the physiological tremor, m, per axis.
    pub tremor_amplitude: f64,
    /// Frequency of the tremor, Hz (each axis draws its own in `[f, f + 2]`).
    pub tremor_frequency: f64,
    /// Heading error of the spot from the camera, rad, beyond which the operator twists the
    /// stylus (it stops once the error falls under half of this).
    pub yaw_tolerance: f64,
    /// Twist beyond the mapping's yaw deadband per radian of heading error, rad/rad.
    pub yaw_gain: f64,
    /// The largest twist the operator applies, rad (the wrist's comfortable range).
    pub max_twist: f64,
    /// How fast the wrist twists, rad/s.
    pub twist_rate: f64,
    /// Where the operator aims the tool: this far from the sphere's centre along the spot's
    /// normal, m (outside the sphere).
    pub standoff: f64,
    /// Time after the operator takes the stylus before it presses the deadman, s.
    pub engage_after: f64,
}

impl Default for OperatorProfile {
    fn default() -> Self {
        Self::expert()
    }
}

impl OperatorProfile {
    /// A trained operator: quick, steady, with a good sense of depth.
    pub fn expert() -> Self {
        OperatorProfile {
            reaction_delay: 0.2,
            perception_period: 0.02,
            perception_noise: 0.01,
            depth_perception: 0.9,
            direction_error: 0.03,
            hand_gain: 6.0,
            max_hand_speed: 0.25,
            hand_stiffness: 400.0,
            hand_mass: 0.4,
            hand_damping_ratio: 0.8,
            tremor_amplitude: 0.0003,
            tremor_frequency: 9.0,
            yaw_tolerance: 0.15,
            yaw_gain: 1.0,
            max_twist: 1.2,
            twist_rate: 2.0,
            standoff: 0.25,
            engage_after: 0.5,
        }
    }

    /// A first-time operator: slower to react and to move, with a poorer sense of depth and
    /// direction, a shakier hand, and a reluctant wrist.
    pub fn novice() -> Self {
        OperatorProfile {
            reaction_delay: 0.4,
            perception_period: 0.05,
            perception_noise: 0.04,
            depth_perception: 0.5,
            direction_error: 0.25,
            hand_gain: 2.5,
            max_hand_speed: 0.08,
            hand_stiffness: 150.0,
            hand_mass: 0.4,
            hand_damping_ratio: 0.6,
            tremor_amplitude: 0.0015,
            tremor_frequency: 9.0,
            yaw_tolerance: 0.5,
            yaw_gain: 0.4,
            max_twist: 0.8,
            twist_rate: 0.8,
            standoff: 0.25,
            engage_after: 1.0,
        }
    }

    /// Checks every value.
    ///
    /// # Errors
    /// [`InvalidConfig`] naming the key.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        in_range("reaction_delay", self.reaction_delay, 0.0, 5.0)?;
        in_range("perception_period", self.perception_period, 0.001, 1.0)?;
        use crate::trial::bounds as b;
        use tandem_hal::config::{non_negative_at_most as nn, positive_at_most as pos};
        const HAND: &str = "a simulated operator";
        nn(
            "perception_noise",
            self.perception_noise,
            b::HAND_ERROR,
            "m",
            HAND,
        )?;
        pos("hand_gain", self.hand_gain, b::GAIN, "1/s", HAND)?;
        pos("max_hand_speed", self.max_hand_speed, b::SPEED, "m/s", HAND)?;
        pos(
            "hand_stiffness",
            self.hand_stiffness,
            b::HAND_STIFFNESS,
            "N/m",
            HAND,
        )?;
        pos("hand_mass", self.hand_mass, b::HAND_MASS, "kg", HAND)?;
        pos(
            "hand_damping_ratio",
            self.hand_damping_ratio,
            b::DAMPING_RATIO,
            "",
            HAND,
        )?;
        nn(
            "tremor_amplitude",
            self.tremor_amplitude,
            b::HAND_ERROR,
            "m",
            HAND,
        )?;
        nn(
            "tremor_frequency",
            self.tremor_frequency,
            b::FREQUENCY,
            "Hz",
            HAND,
        )?;
        nn(
            "yaw_tolerance",
            self.yaw_tolerance,
            core::f64::consts::PI,
            "rad",
            HAND,
        )?;
        nn("yaw_gain", self.yaw_gain, b::RATIO, "", HAND)?;
        pos("twist_rate", self.twist_rate, b::YAW_RATE, "rad/s", HAND)?;
        nn("standoff", self.standoff, b::DISTANCE, "m", HAND)?;
        nn("engage_after", self.engage_after, b::DURATION, "s", HAND)?;
        in_range("depth_perception", self.depth_perception, 0.0, 2.0)?;
        in_range(
            "direction_error",
            self.direction_error,
            -core::f64::consts::FRAC_PI_2,
            core::f64::consts::FRAC_PI_2,
        )?;
        in_range("max_twist", self.max_twist, 0.0, core::f64::consts::PI)?;
        Ok(())
    }
}

/// What the operator knows of the system it drives: the hand-eye relation a person learns in
/// training, and the device in its hand.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OperatorSetup {
    /// The camera's nominal placement in the haptic workspace, `T_c^so` (Eq. 2).
    pub camera_in_workspace: Isometry3<f64>,
    /// The scale `K_S` from `mo` to `so`, per axis (Eq. 1).
    pub scale: Vector3<f64>,
    /// Half extents of the device's reachable box around the `mo` origin, m.
    pub workspace_half_extents: Vector3<f64>,
    /// The twist at which the camera starts to turn, `gamma_B` (Eq. 6), rad.
    pub yaw_deadband: f64,
}

impl OperatorSetup {
    fn validate(&self) -> Result<(), InvalidConfig> {
        for (axis, k) in ["x", "y", "z"].iter().zip(self.scale.iter()) {
            positive("scale", *k)
                .map_err(|e| InvalidConfig::new(e.key, format!("{axis}: {}", e.reason)))?;
        }
        for (axis, h) in ["x", "y", "z"]
            .iter()
            .zip(self.workspace_half_extents.iter())
        {
            positive("workspace_half_extents", *h)
                .map_err(|e| InvalidConfig::new(e.key, format!("{axis}: {}", e.reason)))?;
        }
        non_negative("yaw_deadband", self.yaw_deadband)
    }
}

/// What the camera shows at one instant: ground truth of the simulation, which the operator
/// turns into camera-frame positions.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct View {
    /// The camera's real pose `T_c^s` (where the drone really is, not where it should be).
    pub camera: Isometry3<f64>,
    /// The tool centre point, m in `s`.
    pub tcp: Vector3<f64>,
    /// The sphere and its spot, in `s`.
    pub sphere: Sphere,
}

/// What the operator does with the stylus.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OperatorPhase {
    /// It holds the stylus at rest and waits to press the deadman.
    Waiting,
    /// It holds the deadman, the tip at rest, until the task begins.
    Holding,
    /// It pursues the spot.
    Tracking,
}

/// One glance at the camera image, kept until the reaction delay has passed.
#[derive(Clone, Copy, Debug)]
struct Percept {
    /// When it was seen, s.
    time: f64,
    /// The hand's tip when it was seen (the operator knows where its hand was), m in `mo`.
    tip: Vector3<f64>,
    /// The tip motion that would put the tool on its goal, as judged, m in `mo`.
    correction: Vector3<f64>,
    /// Heading of the spot's normal from the direction to the camera, rad, as seen (the
    /// heading is judged without noise: a spot turned away is plain to see).
    heading_error: f64,
}

/// The simulated operator (see the module documentation).
///
/// The simulation calls [`observe`](SimOperator::observe) with what the camera shows every
/// cycle, and the simulated haptic device reads the stylus through
/// [`input`](SimOperator::input) (an [`OperatorHandle`] is its [`HapticSource`]). Neither
/// allocates after construction.
#[derive(Clone, Debug)]
pub struct SimOperator {
    profile: OperatorProfile,
    setup: OperatorSetup,
    /// `R_so^c`: camera directions to workspace directions, with the operator's direction
    /// error.
    camera_to_workspace: Rotation3<f64>,
    rng: ChaCha8Rng,
    tremor_frequency: [f64; 3],
    tremor_phase: [f64; 3],
    phase: OperatorPhase,
    started: Option<f64>,
    last_input: Option<f64>,
    next_glance: f64,
    percepts: VecDeque<Percept>,
    /// The tip position the operator plans (m in `mo`), and the hand's commanded tip.
    plan: Vector3<f64>,
    hand: Vector3<f64>,
    twist_plan: f64,
    twist: f64,
    yawing: bool,
    /// Whether the operator presses the deadman (from `engage_after` on).
    deadman: bool,
    /// How far the rendered force has pushed the tip from the hand's command (m in `mo`), and
    /// how fast it moves (m/s).
    yield_offset: Vector3<f64>,
    yield_velocity: Vector3<f64>,
}

impl SimOperator {
    /// An operator with `profile`, knowing `setup`, drawing its noise from `seed`.
    ///
    /// # Errors
    /// [`InvalidConfig`] naming the first bad key of `profile` or `setup`.
    pub fn new(
        profile: &OperatorProfile,
        setup: &OperatorSetup,
        seed: u64,
    ) -> Result<Self, InvalidConfig> {
        profile.validate()?;
        setup.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(OPERATOR_STREAM);
        let mut tremor_frequency = [0.0; 3];
        let mut tremor_phase = [0.0; 3];
        let offset = Uniform::new(0.0, 2.0).map_err(|e| InvalidConfig::new("", e))?;
        let angle =
            Uniform::new(0.0, core::f64::consts::TAU).map_err(|e| InvalidConfig::new("", e))?;
        for (f, p) in tremor_frequency.iter_mut().zip(tremor_phase.iter_mut()) {
            *f = profile.tremor_frequency + offset.sample(&mut rng);
            *p = angle.sample(&mut rng);
        }
        // Which way the operator misjudges directions is its own.
        let sign = if angle.sample(&mut rng) < core::f64::consts::PI {
            1.0
        } else {
            -1.0
        };
        let camera_to_workspace =
            Rotation3::from_axis_angle(&Vector3::z_axis(), sign * profile.direction_error)
                * setup.camera_in_workspace.rotation.to_rotation_matrix();
        let capacity = (profile.reaction_delay / profile.perception_period).ceil() as usize + 2;
        Ok(SimOperator {
            profile: profile.clone(),
            setup: *setup,
            camera_to_workspace,
            rng,
            tremor_frequency,
            tremor_phase,
            phase: OperatorPhase::Waiting,
            started: None,
            last_input: None,
            next_glance: 0.0,
            percepts: VecDeque::with_capacity(capacity),
            plan: Vector3::zeros(),
            hand: Vector3::zeros(),
            twist_plan: 0.0,
            twist: 0.0,
            yawing: false,
            deadman: false,
            yield_offset: Vector3::zeros(),
            yield_velocity: Vector3::zeros(),
        })
    }

    /// The profile.
    pub fn profile(&self) -> &OperatorProfile {
        &self.profile
    }

    /// What the operator is doing.
    pub fn phase(&self) -> OperatorPhase {
        self.phase
    }

    /// Starts the task: from now on the operator pursues the spot. Before this it holds the
    /// tip at rest. Either way it presses the deadman once `engage_after` has passed since its
    /// first [`input`](SimOperator::input).
    pub fn begin_task(&mut self) {
        self.phase = OperatorPhase::Tracking;
    }

    /// The operator's planned tip position, m in `mo`.
    pub fn planned_tip(&self) -> Vector3<f64> {
        self.plan
    }

    /// Looks at the camera image at `time` (s). The operator takes a glance every
    /// `perception_period`; in between this does nothing.
    pub fn observe(&mut self, time: f64, view: &View) {
        if !time.is_finite() || time < self.next_glance {
            return;
        }
        // On the glance grid, so that rounding of the callers' times does not stretch the
        // period; a caller that skipped ahead restarts the grid.
        self.next_glance += self.profile.perception_period;
        if self.next_glance <= time {
            self.next_glance = time + self.profile.perception_period;
        }
        let Some(percept) = self.perceive(time, view) else {
            return;
        };
        if self.percepts.len() == self.percepts.capacity() {
            self.percepts.pop_front();
        }
        self.percepts.push_back(percept);
        self.react(time);
    }

    /// Turns a view into what the operator judges it must do.
    fn perceive(&mut self, time: f64, view: &View) -> Option<Percept> {
        let normal = view.sphere.spot_normal();
        let goal = view.sphere.centre + normal * self.profile.standoff;
        let to_camera = view.camera.inverse();
        // Positions as the camera shows them (frame c).
        let mut error = to_camera.rotation * (goal - view.tcp);
        let noise = self.profile.perception_noise;
        for v in error.iter_mut() {
            *v += noise * self.gaussian();
        }
        error.z *= self.profile.depth_perception;
        let correction = (self.camera_to_workspace * error).component_div(&self.setup.scale);
        // The spot's heading against the direction from the sphere to the camera, both seen
        // in the image and judged in the workspace's horizontal plane.
        let centre_in_camera = to_camera * nalgebra::Point3::from(view.sphere.centre);
        let toward_camera = self.camera_to_workspace * (-centre_in_camera.coords);
        let normal_seen = self.camera_to_workspace * (to_camera.rotation * normal);
        let heading_error =
            wrap_angle(normal_seen.y.atan2(normal_seen.x) - toward_camera.y.atan2(toward_camera.x));
        let finite = correction.iter().all(|v| v.is_finite()) && heading_error.is_finite();
        finite.then_some(Percept {
            time,
            tip: self.hand,
            correction,
            heading_error,
        })
    }

    /// Updates the plan from the newest glance older than the reaction delay.
    fn react(&mut self, time: f64) {
        if self.phase != OperatorPhase::Tracking {
            return;
        }
        let seen_before = time - self.profile.reaction_delay;
        while self
            .percepts
            .get(1)
            .is_some_and(|next| next.time <= seen_before)
        {
            self.percepts.pop_front();
        }
        let Some(percept) = self.percepts.front().copied() else {
            return;
        };
        if percept.time > seen_before {
            return;
        }
        // Where the tip should have gone when the image was taken; the tip stays inside the
        // device's reach (a person stops at the mechanism's end). A goal beyond the bubble
        // puts the tip past its wall, which drives the base (rate control, Eq. 3).
        let margin = 0.002;
        let target = percept.tip + percept.correction;
        self.plan = target.zip_map(&self.setup.workspace_half_extents, |v, h| {
            v.clamp(-(h - margin).max(0.0), (h - margin).max(0.0))
        });
        let error = percept.heading_error;
        let tolerance = self.profile.yaw_tolerance;
        if error.abs() > tolerance {
            self.yawing = true;
        } else if error.abs() < 0.5 * tolerance {
            self.yawing = false;
        }
        // Beyond the deadband gamma_B, the camera turns at a rate growing with the twist (Eq.
        // 6); a positive twist turns it counter-clockwise, which turns the spot's heading
        // error toward zero.
        self.twist_plan = if self.yawing {
            error.signum()
                * (self.setup.yaw_deadband + self.profile.yaw_gain * error.abs())
                    .min(self.profile.max_twist)
        } else {
            0.0
        };
    }

    /// The stylus at `time` (s), with `force` the force the device renders (N in `mo`): the
    /// hand moves toward its plan since the last call.
    pub fn input(&mut self, time: f64, force: &Vector3<f64>) -> HapticInput {
        let started = *self.started.get_or_insert(time);
        let dt = self
            .last_input
            .map_or(0.0, |last| (time - last).clamp(0.0, 0.1));
        self.last_input = Some(time);
        if !self.deadman && time - started >= self.profile.engage_after {
            self.deadman = true;
            if self.phase == OperatorPhase::Waiting {
                self.phase = OperatorPhase::Holding;
            }
        }
        if dt > 0.0 {
            let wanted = self.plan - self.hand;
            let mut velocity = wanted * self.profile.hand_gain;
            let speed = velocity.norm();
            if speed > self.profile.max_hand_speed {
                velocity *= self.profile.max_hand_speed / speed;
            }
            let step = velocity * dt;
            // Never past the plan in one step (a coarse caller's dt).
            self.hand += if step.norm() > wanted.norm() {
                wanted
            } else {
                step
            };
            let max_turn = self.profile.twist_rate * dt;
            self.twist += (self.twist_plan - self.twist).clamp(-max_turn, max_turn);
        }
        let elapsed = time - started;
        let tremor = Vector3::from_fn(|i, _| {
            let (f, p) = match (self.tremor_frequency.get(i), self.tremor_phase.get(i)) {
                (Some(f), Some(p)) => (*f, *p),
                _ => (0.0, 0.0),
            };
            self.profile.tremor_amplitude * (core::f64::consts::TAU * f * elapsed + p).sin()
        });
        let force = if force.iter().all(|v| v.is_finite()) {
            *force
        } else {
            Vector3::zeros()
        };
        self.yield_to(&force, dt);
        HapticInput {
            position: self.hand + tremor + self.yield_offset,
            orientation: UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.twist),
            buttons: Buttons {
                primary: self.deadman,
                secondary: false,
                docked: false,
            },
        }
    }

    /// The hand's yield to `force` (N in `mo`) over `dt` seconds: `m x'' + b x' + k x = F`,
    /// integrated semi-implicitly in steps of at most 1 ms (stable for the profiles' ranges).
    fn yield_to(&mut self, force: &Vector3<f64>, dt: f64) {
        let k = self.profile.hand_stiffness;
        let m = self.profile.hand_mass;
        let b = 2.0 * self.profile.hand_damping_ratio * (k * m).sqrt();
        let mut remaining = dt;
        while remaining > 0.0 {
            let h = remaining.min(0.001);
            remaining -= h;
            let acceleration = (force - self.yield_velocity * b - self.yield_offset * k) / m;
            self.yield_velocity += acceleration * h;
            self.yield_offset += self.yield_velocity * h;
        }
    }

    /// Shares the operator between the simulation, which shows it the camera image, and the
    /// simulated haptic device, which reads its hand.
    pub fn into_handle(self) -> OperatorHandle {
        OperatorHandle(Arc::new(Mutex::new(self)))
    }

    fn gaussian(&mut self) -> f64 {
        let z: f64 = StandardNormal.sample(&mut self.rng);
        z
    }
}

/// A shared [`SimOperator`]: clones refer to the same operator. It is the
/// [`HapticSource`] of a [`SimHaptic`](tandem_sim::SimHaptic).
#[derive(Clone, Debug)]
pub struct OperatorHandle(Arc<Mutex<SimOperator>>);

impl OperatorHandle {
    /// Runs `f` on the operator.
    pub fn with<R>(&self, f: impl FnOnce(&mut SimOperator) -> R) -> R {
        f(&mut self.0.lock())
    }
}

impl HapticSource for OperatorHandle {
    fn input_at(&mut self, time: f64, force: &Vector3<f64>) -> HapticInput {
        self.0.lock().input(time, force)
    }
}
