//! The paper's virtual user study (paper Sect. IV, `docs/controller.md` §8): a rig of simulated devices,
//! the controller, the moving sphere and a simulated operator, stepped in lockstep on the
//! manual clock, scored with the index of Eq. 8.
//!
//! A trial has two parts. While the rig *settles*, the operator takes the stylus and presses
//! the deadman, the controller engages and the drone takes off and flies its camera to the
//! pose of Eq. 2; the sphere waits. The *scored* part starts once the camera is in place: the
//! sphere moves, the operator pursues its spot, and every control cycle is one sample of the
//! index. Nothing here reads the wall clock; [`SimRig::run_trial`] runs as fast as the
//! machine allows, and a [`TrialObserver`] can pace it (the CLI's `--realtime`).

use core::time::Duration;

use crate::operator::{OperatorHandle, OperatorProfile, OperatorSetup, SimOperator, View};
use crate::scenario::{
    IndexConfig, Scenario, ScenarioConfig, ScoreAccumulator, Sphere, TaskIndex, task_index,
};
use nalgebra::{Isometry3, Vector3};
use serde::{Deserialize, Serialize};
use tandem_controller::config::ControllerConfig;
use tandem_controller::mapping::{MappingMode, MappingOutput};
use tandem_controller::runtime::{DeviceCallError, Devices, Runtime};
use tandem_controller::supervisor::{FaultCause, Mode};
use tandem_hal::ManualClock;
use tandem_hal::camera::yaw_of;
use tandem_hal::config::InvalidConfig;
use tandem_hal::types::wrap_angle;
use tandem_sim::{
    SimBaseConfig, SimDrone, SimDroneConfig, SimHaptic, SimHapticConfig, SimLwr, SimLwrConfig,
    SimOmniBase, SimWorld,
};

/// Which simulated operator runs a trial.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum OperatorKind {
    /// `[study.novice]`.
    Novice,
    /// `[study.expert]` (the default).
    #[default]
    Expert,
}

impl OperatorKind {
    /// The name as written in files and on the command line.
    pub const fn as_str(self) -> &'static str {
        match self {
            OperatorKind::Novice => "novice",
            OperatorKind::Expert => "expert",
        }
    }
}

impl core::str::FromStr for OperatorKind {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "novice" => Ok(OperatorKind::Novice),
            "expert" => Ok(OperatorKind::Expert),
            other => Err(format!("unknown operator `{other}` (novice or expert)")),
        }
    }
}

/// Upper bounds of the study's settings: generous for a person at a desk and a sphere in a
/// room, so that they only refuse a slip (`1e30`, a unit mistake).
pub(crate) mod bounds {
    /// s: a trial, a settling phase or an operator's delay (a week, the longest run `tandem`
    /// accepts).
    pub const DURATION: f64 = 7.0 * 86_400.0;
    /// m: a distance in the arena (the arena itself is tens of metres).
    pub const DISTANCE: f64 = tandem_hal::config::bounds::PLACEMENT;
    /// m/s: the sphere's or the hand's speed.
    pub const SPEED: f64 = 10.0;
    /// m/s^2 or rad/s^2: the sphere's acceleration.
    pub const ACCELERATION: f64 = 100.0;
    /// rad/s: the sphere's yaw rate or the hand's twist rate.
    pub const YAW_RATE: f64 = 20.0;
    /// 1/s or 1/s^2: a gain of the sphere's or the hand's dynamics (1 ms time constant).
    pub const GAIN: f64 = 1000.0;
    /// m^4/s^2: the walls' repulsion.
    pub const WALL_GAIN: f64 = 1000.0;
    /// N/m: the hand's stiffness (an arm's muscles stiffen to a few kN/m).
    pub const HAND_STIFFNESS: f64 = 100_000.0;
    /// kg: the hand's effective mass.
    pub const HAND_MASS: f64 = 100.0;
    /// A damping ratio (1: critical).
    pub const DAMPING_RATIO: f64 = 100.0;
    /// m: a person's tremor or perception error.
    pub const HAND_ERROR: f64 = 1.0;
    /// Hz: a tremor frequency.
    pub const FREQUENCY: f64 = 1000.0;
    /// rad per rad: the twist per heading error.
    pub const RATIO: f64 = 100.0;
}

/// `[study]`: the virtual user study. In a study the simulated operator holds the stylus, so
/// the rig's `[haptic.sim.input]` is not used; the rest of the rig file is.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct StudyConfig {
    /// Scored length of a trial, s (default 60).
    pub duration: f64,
    /// The operator of a trial unless the command line says otherwise.
    pub operator: OperatorKind,
    /// Longest the rig may take to engage and bring the camera to its pose, s.
    pub settle_timeout: f64,
    /// The camera is in place once it is this close to its pose of Eq. 2, m.
    pub settle_distance: f64,
    /// ... and its heading this close, rad.
    pub settle_heading: f64,
    /// `[study.index]`: the constants of Eq. 8.
    pub index: IndexConfig,
    /// `[study.scenario]`: the arena and the moving sphere.
    pub scenario: ScenarioConfig,
    /// `[study.novice]`: the novice operator.
    pub novice: OperatorProfile,
    /// `[study.expert]`: the expert operator.
    pub expert: OperatorProfile,
}

impl Default for StudyConfig {
    fn default() -> Self {
        StudyConfig {
            duration: 60.0,
            operator: OperatorKind::Expert,
            settle_timeout: 40.0,
            settle_distance: 0.3,
            settle_heading: 0.1,
            index: IndexConfig::default(),
            scenario: ScenarioConfig::default(),
            novice: OperatorProfile::novice(),
            expert: OperatorProfile::expert(),
        }
    }
}

impl StudyConfig {
    /// Checks every value.
    ///
    /// # Errors
    /// [`InvalidConfig`] naming the key, relative to `[study]`.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        use tandem_hal::config::positive_at_most as pos;
        pos("duration", self.duration, bounds::DURATION, "s", "a trial")?;
        pos(
            "settle_timeout",
            self.settle_timeout,
            bounds::DURATION,
            "s",
            "a trial",
        )?;
        pos(
            "settle_distance",
            self.settle_distance,
            bounds::DISTANCE,
            "m",
            "the arena",
        )?;
        pos(
            "settle_heading",
            self.settle_heading,
            core::f64::consts::PI,
            "rad",
            "a heading",
        )?;
        self.index.validate().map_err(|e| e.within("index"))?;
        self.scenario.validate().map_err(|e| e.within("scenario"))?;
        self.novice.validate().map_err(|e| e.within("novice"))?;
        self.expert.validate().map_err(|e| e.within("expert"))
    }

    /// The profile of `kind`.
    pub fn profile(&self, kind: OperatorKind) -> &OperatorProfile {
        match kind {
            OperatorKind::Novice => &self.novice,
            OperatorKind::Expert => &self.expert,
        }
    }
}

/// Why a trial could not be run or scored.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrialError {
    /// The configuration cannot be used.
    #[error("invalid configuration: {0}")]
    Config(#[from] InvalidConfig),
    /// A simulated device refused to start.
    #[error("a simulated device did not start: {0}")]
    Start(#[from] DeviceCallError),
    /// The camera did not reach its pose in time.
    #[error(
        "the camera was not in place after {timeout} s (engaged: {engaged}; last distance {distance:.3} m, heading error {heading:.3} rad)"
    )]
    NotSettled {
        /// The timeout, s.
        timeout: f64,
        /// Whether the controller had engaged.
        engaged: bool,
        /// Camera position error at the timeout, m.
        distance: f64,
        /// Camera heading error at the timeout, rad.
        heading: f64,
    },
    /// The controller latched a fault.
    #[error("the controller faulted at {time:.3} s of the trial: {cause:?}")]
    Fault {
        /// Seconds since the start of the scored part (negative while settling).
        time: f64,
        /// The supervisor's cause.
        cause: Option<FaultCause>,
    },
}

/// One control cycle of the scored part of a trial.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    /// Seconds since the scored part began.
    pub time: f64,
    /// The tool centre point, m in the world frame `s` (ground truth).
    pub tcp: Vector3<f64>,
    /// The sphere and its spot, in `s`.
    pub sphere: Sphere,
    /// The real camera pose `T_c^s`.
    pub camera: Isometry3<f64>,
    /// The Eq. 8 index of this sample.
    pub index: TaskIndex,
    /// The supervisor's mode.
    pub mode: Mode,
    /// The mapping of this cycle while engaged: its mode, the TCP target, `so`, the stylus.
    pub mapping: Option<MappingOutput>,
}

/// The result of one trial.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[non_exhaustive]
pub struct TrialSummary {
    /// The seed of the rig, the scenario and the operator.
    pub seed: u64,
    /// The operator.
    pub operator: OperatorKind,
    /// Scored time, s.
    pub duration: f64,
    /// Samples scored (control cycles).
    pub samples: u64,
    /// The trial's score, 100 x the mean index of Eq. 8.
    pub score: f64,
    /// Mean distance `D` from the TCP to the sphere's centre, m.
    pub mean_distance: f64,
    /// Mean angle `alpha` between the spot's normal and the TCP, rad.
    pub mean_alpha: f64,
    /// Share of the samples in position control (inside the bubble).
    pub position_share: f64,
    /// Share of the samples in rate control (beyond the bubble's wall).
    pub rate_share: f64,
    /// Distance the base travelled in the scored part, m (ground truth).
    pub base_distance: f64,
    /// Yaw the camera turned through in the scored part, rad (the sum of its changes).
    pub camera_yaw_travel: f64,
    /// Simulated time the rig took to settle before scoring, s.
    pub settle_time: f64,
}

/// Watches a trial as it runs: progress, recording, pacing.
pub trait TrialObserver {
    /// Called every cycle while the rig settles, with the simulated time since the start (s).
    fn settling(&mut self, _elapsed: f64) {}
    /// Called with every scored sample.
    fn sample(&mut self, _sample: &Sample) {}
}

impl TrialObserver for () {}

type SimRuntime = Runtime<SimHaptic, SimOmniBase, SimLwr, SimDrone, ManualClock>;

/// The part of a rig file a simulated trial uses: the simulated devices (the `sim` table of each
/// device section), the controller and `[study]`. `tandem_rig::RigConfig::study_rig` takes it
/// from a rig file; a library user can also fill it in directly.
#[derive(Clone, Debug, Default)]
#[non_exhaustive]
pub struct StudyRigConfig {
    /// The simulated haptic device (`[haptic.sim]`); its tip is moved by the simulated operator.
    pub haptic: SimHapticConfig,
    /// The simulated base (`[base.sim]`).
    pub base: SimBaseConfig,
    /// The simulated arm (`[arm.sim]`).
    pub arm: SimLwrConfig,
    /// The simulated drone (`[drone.sim]`).
    pub drone: SimDroneConfig,
    /// The controller (`[controller]`).
    pub controller: ControllerConfig,
    /// The scenario, the index and the operator profiles (`[study]`).
    pub study: StudyConfig,
}

impl StudyRigConfig {
    /// Checks every value, naming each bad one by its key in the rig file.
    ///
    /// # Errors
    /// The first [`InvalidConfig`], with its full dotted key (`haptic.sim.…`, `study.…`).
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        self.haptic.validate().map_err(|e| e.within("haptic.sim"))?;
        self.base.validate().map_err(|e| e.within("base.sim"))?;
        self.arm.validate().map_err(|e| e.within("arm.sim"))?;
        self.drone.validate().map_err(|e| e.within("drone.sim"))?;
        self.controller
            .validate()
            .map_err(|e| e.within("controller"))?;
        self.study.validate().map_err(|e| e.within("study"))
    }
}

/// The whole system on simulated devices, with the scenario and a simulated operator.
pub struct SimRig {
    world: SimWorld,
    runtime: SimRuntime,
    scenario: Scenario,
    operator: OperatorHandle,
    base: SimOmniBase,
    arm: SimLwr,
    drone: SimDrone,
    study: StudyConfig,
    kind: OperatorKind,
    seed: u64,
    dt: Duration,
}

impl core::fmt::Debug for SimRig {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("SimRig")
            .field("now", &self.world.now())
            .field("seed", &self.seed)
            .field("operator", &self.kind)
            .finish_non_exhaustive()
    }
}

impl SimRig {
    /// Builds the rig of `config` (its `[study]` section included) for one trial of `kind`,
    /// with `seed` for the devices' noise, the scenario and the operator.
    ///
    /// # Errors
    /// [`TrialError::Config`] naming the key, or [`TrialError::Start`].
    pub fn new(config: &StudyRigConfig, kind: OperatorKind, seed: u64) -> Result<Self, TrialError> {
        config.validate()?;
        let study = config.study.clone();
        let mut world = SimWorld::new(seed);
        let mapping = &config.controller.mapping;
        let setup = OperatorSetup {
            camera_in_workspace: mapping
                .camera
                .to_isometry()
                .map_err(|e| e.within("controller.mapping.camera"))?,
            scale: Vector3::from(mapping.scale),
            workspace_half_extents: Vector3::from(config.haptic.workspace_half_extents),
            yaw_deadband: mapping.yaw_deadband,
        };
        let operator = SimOperator::new(study.profile(kind), &setup, seed)
            .map_err(|e| e.within(&format!("study.{}", kind.as_str())))?
            .into_handle();
        let haptic = world
            .add_haptic(&config.haptic, operator.clone())
            .map_err(|e| e.within("haptic.sim"))?;
        let base = world
            .add_base(&config.base)
            .map_err(|e| e.within("base.sim"))?;
        let arm = world
            .add_lwr(&config.arm)
            .map_err(|e| e.within("arm.sim"))?;
        let drone = world
            .add_drone(&config.drone)
            .map_err(|e| e.within("drone.sim"))?;
        let scenario =
            Scenario::new(&study.scenario, seed).map_err(|e| e.within("study.scenario"))?;
        let devices = Devices {
            haptic,
            base: base.clone(),
            arm: arm.clone(),
            drone: drone.clone(),
        };
        let dt = Duration::from_secs_f64(config.controller.period());
        let mut runtime = Runtime::new(config.controller, devices, world.clock().clone())
            .map_err(|e| e.within("controller"))?;
        runtime.start()?;
        Ok(SimRig {
            world,
            runtime,
            scenario,
            operator,
            base,
            arm,
            drone,
            study,
            kind,
            seed,
            dt,
        })
    }

    /// The simulated world.
    pub fn world(&self) -> &SimWorld {
        &self.world
    }

    /// The scenario.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The controller's runtime.
    pub fn runtime(&self) -> &SimRuntime {
        &self.runtime
    }

    /// The TCP the base and the arm really have, in `s`.
    pub fn true_tcp(&self) -> Isometry3<f64> {
        let pose = self.base.true_pose();
        let mut q = [0.0; 10];
        let (base, arm) = q.split_at_mut(3);
        base.copy_from_slice(&[pose.x, pose.y, pose.theta]);
        arm.copy_from_slice(&self.arm.true_positions());
        self.runtime.teleop().body().tcp(&q)
    }

    /// One lockstep cycle: the devices advance one period, the controller runs, the sphere
    /// moves (once scoring), and the operator looks at the camera image.
    fn cycle(&mut self, scoring: bool) -> (Mode, Option<MappingOutput>, View) {
        self.world.step(self.dt);
        let outputs = self.runtime.cycle(false, false);
        let mode = outputs.mode;
        let mapping = outputs.diagnostics.mapping;
        if scoring {
            self.scenario.step(self.dt.as_secs_f64());
        }
        let view = View {
            camera: self.drone.true_camera_pose(),
            tcp: self.true_tcp().translation.vector,
            sphere: self.scenario.sphere(),
        };
        let now = self.world.now().as_secs_f64();
        self.operator.with(|o| o.observe(now, &view));
        (mode, mapping, view)
    }

    /// Runs one trial: settles, then scores `[study] duration` of pursuit.
    ///
    /// # Errors
    /// [`TrialError::NotSettled`] or [`TrialError::Fault`].
    pub fn run_trial(
        &mut self,
        observer: &mut impl TrialObserver,
    ) -> Result<TrialSummary, TrialError> {
        let mut scorer = TrialScorer::new(&self.study, self.kind, self.seed, self.dt);
        loop {
            let (mode, mapping, view) = self.cycle(scorer.scoring());
            let cycle = ScoredCycle {
                mode,
                mapping,
                fault: self
                    .runtime
                    .last_outputs()
                    .and_then(|o| o.diagnostics.fault),
                view,
                base: self.base.true_pose(),
            };
            if let TrialProgress::Done(summary) =
                scorer.observe(&cycle, &self.operator, observer)?
            {
                return Ok(summary);
            }
        }
    }
}

/// What one control cycle showed, for [`TrialScorer::observe`]: the controller's mode and
/// mapping, and the ground truth of the rig.
#[derive(Clone, Copy, Debug)]
pub struct ScoredCycle {
    /// The supervisor's mode after the cycle.
    pub mode: Mode,
    /// The mapping of the cycle (engaged only).
    pub mapping: Option<MappingOutput>,
    /// The latched fault, if any.
    pub fault: Option<FaultCause>,
    /// What the operator sees: the real camera pose, the real TCP, the sphere (world frame `s`).
    pub view: View,
    /// The base's real pose in `s`.
    pub base: tandem_hal::Pose2,
}

/// Where a trial is after a cycle.
#[derive(Clone, Debug, PartialEq)]
pub enum TrialProgress {
    /// Waiting for the controller to engage and the camera to reach its pose.
    Settling,
    /// Scoring: the sphere moves.
    Scoring,
    /// The scored part is over.
    Done(TrialSummary),
}

/// The scoring of one trial, cycle by cycle, whatever runs the rig: the simulated devices in
/// lockstep ([`SimRig`]) or real drivers on emulators in real time. The caller runs a cycle,
/// moves the sphere while [`TrialScorer::scoring`], shows the operator the view, and passes
/// what the cycle showed to [`TrialScorer::observe`].
#[derive(Clone, Debug)]
pub struct TrialScorer {
    study: StudyConfig,
    kind: OperatorKind,
    seed: u64,
    dt: f64,
    period: Duration,
    /// Cycles run while settling.
    settle_cycles: u64,
    /// While settling: engaged, last distance, last heading error.
    last: (bool, f64, f64),
    settle_time: Option<f64>,
    cycles: u64,
    n: u64,
    score: ScoreAccumulator,
    position: u64,
    rate: u64,
    base_distance: f64,
    camera_yaw_travel: f64,
    base_before: tandem_hal::Pose2,
    yaw_before: f64,
}

impl TrialScorer {
    /// The scoring of a trial of `study` for `kind` and `seed`, at one cycle per `dt`.
    pub fn new(study: &StudyConfig, kind: OperatorKind, seed: u64, period: Duration) -> Self {
        let dt = period.as_secs_f64();
        TrialScorer {
            study: study.clone(),
            kind,
            seed,
            dt,
            period,
            settle_cycles: 0,
            last: (false, f64::INFINITY, f64::INFINITY),
            settle_time: None,
            cycles: (study.duration / dt).round() as u64,
            n: 0,
            score: ScoreAccumulator::default(),
            position: 0,
            rate: 0,
            base_distance: 0.0,
            camera_yaw_travel: 0.0,
            base_before: tandem_hal::Pose2::default(),
            yaw_before: 0.0,
        }
    }

    /// Whether the scored part has begun (the sphere moves from the next cycle on).
    pub fn scoring(&self) -> bool {
        self.settle_time.is_some()
    }

    /// Takes one cycle into account; `operator` is told when the task begins, `observer` sees
    /// the progress and every scored sample.
    ///
    /// # Errors
    /// [`TrialError::NotSettled`] after `[study] settle_timeout`, [`TrialError::Fault`] when
    /// the controller latched a fault.
    pub fn observe(
        &mut self,
        cycle: &ScoredCycle,
        operator: &OperatorHandle,
        observer: &mut impl TrialObserver,
    ) -> Result<TrialProgress, TrialError> {
        match self.settle_time {
            None => self.settling(cycle, operator, observer),
            Some(settle_time) => self.scored(cycle, settle_time, observer),
        }
    }

    fn settling(
        &mut self,
        cycle: &ScoredCycle,
        operator: &OperatorHandle,
        observer: &mut impl TrialObserver,
    ) -> Result<TrialProgress, TrialError> {
        let elapsed = self
            .period
            .saturating_mul(u32::try_from(self.settle_cycles).unwrap_or(u32::MAX))
            .as_secs_f64();
        self.settle_cycles += 1;
        if elapsed > self.study.settle_timeout {
            return Err(TrialError::NotSettled {
                timeout: self.study.settle_timeout,
                engaged: self.last.0,
                distance: self.last.1,
                heading: self.last.2,
            });
        }
        observer.settling(elapsed);
        if cycle.mode == Mode::Fault {
            return Err(TrialError::Fault {
                time: -elapsed,
                cause: cycle.fault,
            });
        }
        self.last.0 = cycle.mode == Mode::Engaged;
        if let Some(target) = cycle.mapping.map(|m| m.camera) {
            let camera = cycle.view.camera;
            let distance = (camera.translation.vector - target.translation.vector).norm();
            let heading = wrap_angle(yaw_of(&camera) - yaw_of(&target)).abs();
            self.last.1 = distance;
            self.last.2 = heading;
            if distance <= self.study.settle_distance && heading <= self.study.settle_heading {
                self.settle_time = Some(elapsed);
                operator.with(SimOperator::begin_task);
                self.base_before = cycle.base;
                self.yaw_before = yaw_of(&camera);
                return Ok(TrialProgress::Scoring);
            }
        }
        Ok(TrialProgress::Settling)
    }

    fn scored(
        &mut self,
        cycle: &ScoredCycle,
        settle_time: f64,
        observer: &mut impl TrialObserver,
    ) -> Result<TrialProgress, TrialError> {
        self.n += 1;
        let time = self.n as f64 * self.dt;
        if cycle.mode == Mode::Fault {
            return Err(TrialError::Fault {
                time,
                cause: cycle.fault,
            });
        }
        let View {
            camera,
            tcp,
            sphere,
        } = cycle.view;
        let index = task_index(&self.study.index, &tcp, &sphere);
        self.score.add(&index);
        match cycle.mapping.map(|m| m.mode) {
            Some(MappingMode::Position) => self.position += 1,
            Some(MappingMode::Rate) => self.rate += 1,
            None => {}
        }
        let base_now = cycle.base;
        self.base_distance +=
            (base_now.x - self.base_before.x).hypot(base_now.y - self.base_before.y);
        self.base_before = base_now;
        let yaw_now = yaw_of(&camera);
        self.camera_yaw_travel += wrap_angle(yaw_now - self.yaw_before).abs();
        self.yaw_before = yaw_now;
        observer.sample(&Sample {
            time,
            tcp,
            sphere,
            camera,
            index,
            mode: cycle.mode,
            mapping: cycle.mapping,
        });
        if self.n < self.cycles {
            return Ok(TrialProgress::Scoring);
        }
        let cycles = self.cycles;
        let share = |n: u64| {
            if cycles == 0 {
                0.0
            } else {
                n as f64 / cycles as f64
            }
        };
        Ok(TrialProgress::Done(TrialSummary {
            seed: self.seed,
            operator: self.kind,
            duration: cycles as f64 * self.dt,
            samples: self.score.samples(),
            score: self.score.score(),
            mean_distance: self.score.mean_distance(),
            mean_alpha: self.score.mean_alpha(),
            position_share: share(self.position),
            rate_share: share(self.rate),
            base_distance: self.base_distance,
            camera_yaw_travel: self.camera_yaw_travel,
            settle_time,
        }))
    }
}

/// Runs one trial of `kind` with `seed` on the rig of `config`.
///
/// # Errors
/// As [`SimRig::new`] and [`SimRig::run_trial`].
pub fn run_trial(
    config: &StudyRigConfig,
    kind: OperatorKind,
    seed: u64,
    observer: &mut impl TrialObserver,
) -> Result<TrialSummary, TrialError> {
    SimRig::new(config, kind, seed)?.run_trial(observer)
}

/// The mean and the sample standard deviation of the trials' scores (0 for fewer than two).
pub fn score_statistics(trials: &[TrialSummary]) -> (f64, f64) {
    let n = trials.len() as f64;
    if trials.is_empty() {
        return (0.0, 0.0);
    }
    let mean = trials.iter().map(|t| t.score).sum::<f64>() / n;
    let std = if trials.len() < 2 {
        0.0
    } else {
        (trials.iter().map(|t| (t.score - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
    };
    (mean, std)
}
