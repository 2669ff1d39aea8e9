//! The runner: one lockstep rig per schedule (every device simulated on one
//! [`SimWorld`], the controller's [`Runtime`] on the world's manual clock, the study's
//! simulated operator on the stylus), the schedule's faults applied cycle by cycle, and every
//! check after every cycle.
//!
//! The operator takes the stylus and presses the deadman; the drone is launched at the start
//! (by the integrator, as `tandem drone takeoff` does), so the rig is engaged and the camera
//! airborne when the faults begin. Once the last fault has cleared the operator releases the
//! deadman, presses reset (again every 50 ms until the supervisor leaves its latched mode, the
//! base's drives enabled with it) and presses the deadman again; the system must then engage
//! and track.

use core::time::Duration;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use serde::{Deserialize, Serialize};
use tandem_controller::runtime::{Devices, Runtime};
use tandem_controller::supervisor::{Link, Mode};
use tandem_controller::teleop::{BaseCommand, DroneCommand, TeleopOutputs};
use tandem_hal::{
    ArmState, BaseState, DroneState, FlyingCamera, HapticSample, ManualClock, MonoTime, OmniBase,
    Vector3,
};
use tandem_sim::{
    HapticInput, HapticSource, SimDrone, SimHaptic, SimLink, SimLwr, SimOmniBase, SimWorld,
};
use tandem_study::{
    OperatorHandle, OperatorKind, OperatorSetup, Scenario, SimOperator, StudyRigConfig, View,
};

use crate::check::{Check, CheckLog, Checked, Violation, cycle_of};
use crate::inject::{FaultPlan, Faulty};
use crate::schedule::{DeviceFault, Fault, FaultTarget, ReadFault, Schedule, ScheduleConfig};

/// A deliberate break of the command path, between the controller and the checker, so that
/// the tests can show each check fails when its invariant is broken.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Tamper {
    /// Every base twist multiplied by `factor`.
    ScaleBaseTwist {
        /// The factor.
        factor: f64,
    },
    /// Joint A1 of every arm command moved by `by` rad from time `at` on.
    ArmJump {
        /// From when.
        at: MonoTime,
        /// How far, rad.
        by: f64,
    },
    /// Joint A1 of the arm commands creeps by `per_command` rad more with every command.
    ArmCreep {
        /// Creep per command, rad.
        per_command: f64,
    },
    /// The force becomes NaN from time `at` on.
    NanForce {
        /// From when.
        at: MonoTime,
    },
    /// `hover()` does nothing.
    DroneIgnoresHover,
    /// The simulated base has no command watchdog (its `command_timeout` is 60 s).
    NoBaseWatchdog,
    /// The operator never presses reset.
    NoReset,
}

/// Everything a campaign is run with.
#[derive(Clone, Debug)]
pub struct CampaignConfig {
    /// The rig: its simulated devices and the controller. The default is the default rig with
    /// the drone's take-off shortened (0.5 m at 0.7 m/s) so it is airborne before the faults.
    pub rig: StudyRigConfig,
    /// The operator.
    pub operator: OperatorKind,
    /// The shape of the schedules.
    pub schedule: ScheduleConfig,
    /// The longest the base may take, after losing its command source or its link, to brake
    /// at its deceleration limit, s (default 0.2).
    pub stop_within: f64,
    /// The longest the rig may take to engage after the operator presses the deadman again,
    /// s (default 0.3).
    pub engage_within: f64,
    /// The real TCP must be this close to the one the controller commands at the end, m
    /// (default 0.05).
    pub track_tolerance: f64,
    /// A deliberate break, for the checker's own tests.
    pub tamper: Option<Tamper>,
}

impl Default for CampaignConfig {
    fn default() -> Self {
        let mut rig = StudyRigConfig::default();
        rig.drone.takeoff_altitude = 0.5;
        rig.drone.takeoff_climb_rate = 0.7;
        CampaignConfig {
            rig,
            operator: OperatorKind::Expert,
            schedule: ScheduleConfig::default(),
            stop_within: 0.2,
            engage_within: 0.3,
            track_tolerance: 0.05,
            tamper: None,
        }
    }
}

/// A schedule that broke an invariant, and the violation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Failure {
    /// The schedule.
    pub schedule: Schedule,
    /// The first violation.
    pub violation: Violation,
}

impl core::fmt::Display for Failure {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        writeln!(f, "violation: {}", self.violation)?;
        write!(f, "{}", self.schedule)?;
        write!(f, "  json: {}", self.schedule.to_json())
    }
}

/// What a schedule ran, when it passed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Outcome {
    /// Control cycles run (the world's steps).
    pub cycles: u64,
    /// Faults applied.
    pub faults: u64,
}

/// The result of a campaign.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CampaignReport {
    /// Schedules run.
    pub schedules: u64,
    /// Faults applied.
    pub faults: u64,
    /// Simulated control cycles.
    pub cycles: u64,
    /// The schedules that broke an invariant, by seed.
    pub failures: Vec<Failure>,
}

type Haptic = Faulty<Checked<SimHaptic>, HapticSample>;
type Base = Faulty<Checked<SimOmniBase>, BaseState>;
type Arm = Faulty<Checked<SimLwr>, ArmState<7>>;
type Drone = Faulty<Checked<SimDrone>, DroneState>;
/// The runtime of the campaign's rig.
pub type CampaignRuntime = Runtime<Haptic, Base, Arm, Drone, ManualClock>;

/// The operator's hand on the stylus, with the deadman under the runner's control.
struct Hand {
    operator: OperatorHandle,
    deadman: Arc<AtomicBool>,
}

impl HapticSource for Hand {
    fn input_at(&mut self, time: f64, force: &Vector3<f64>) -> HapticInput {
        let mut input = self.operator.input_at(time, force);
        input.buttons.primary &= self.deadman.load(Ordering::Relaxed);
        input
    }
}

/// The lockstep rig of one schedule (also the soak's).
pub(crate) struct Rig {
    pub(crate) world: SimWorld,
    pub(crate) runtime: CampaignRuntime,
    pub(crate) haptic: SimHaptic,
    pub(crate) base: SimOmniBase,
    pub(crate) arm: SimLwr,
    pub(crate) drone: SimDrone,
    pub(crate) plan: FaultPlan,
    pub(crate) log: CheckLog,
    operator: OperatorHandle,
    scenario: Scenario,
    deadman: Arc<AtomicBool>,
    task_begun: bool,
    pub(crate) dt: Duration,
}

impl Rig {
    /// Builds the rig of `config` for `seed`; the drone is told to take off.
    pub(crate) fn new(config: &CampaignConfig, seed: u64) -> Result<Rig, String> {
        let rig = &config.rig;
        rig.validate().map_err(|e| e.to_string())?;
        let mut world = SimWorld::new(seed);
        let mapping = &rig.controller.mapping;
        let setup = OperatorSetup {
            camera_in_workspace: mapping.camera.to_isometry().map_err(|e| e.to_string())?,
            scale: Vector3::from(mapping.scale),
            workspace_half_extents: Vector3::from(rig.haptic.workspace_half_extents),
            yaw_deadband: mapping.yaw_deadband,
        };
        let operator = SimOperator::new(rig.study.profile(config.operator), &setup, seed)
            .map_err(|e| e.to_string())?
            .into_handle();
        let deadman = Arc::new(AtomicBool::new(true));
        let hand = Hand {
            operator: operator.clone(),
            deadman: deadman.clone(),
        };
        let mut base_config = rig.base.clone();
        if config.tamper == Some(Tamper::NoBaseWatchdog) {
            base_config.command_timeout = 60.0;
        }
        let err = |e: tandem_hal::InvalidConfig| e.to_string();
        let haptic = world.add_haptic(&rig.haptic, hand).map_err(err)?;
        let base = world.add_base(&base_config).map_err(err)?;
        let arm = world.add_lwr(&rig.arm).map_err(err)?;
        let mut drone = world.add_drone(&rig.drone).map_err(err)?;
        let scenario = Scenario::new(&rig.study.scenario, seed).map_err(err)?;
        let period = rig.controller.period();
        let log = CheckLog::new(period);
        let plan = FaultPlan::new(config.tamper);
        let clock = world.clock().clone();
        let devices = Devices {
            haptic: Faulty::new(
                Checked::new(haptic.clone(), log.clone(), clock.clone()),
                Link::Haptic,
                plan.clone(),
            ),
            base: Faulty::new(
                Checked::new(base.clone(), log.clone(), clock.clone()),
                Link::Base,
                plan.clone(),
            ),
            arm: Faulty::new(
                Checked::new(arm.clone(), log.clone(), clock.clone()),
                Link::Arm,
                plan.clone(),
            ),
            drone: Faulty::new(
                Checked::new(drone.clone(), log.clone(), clock.clone()),
                Link::Drone,
                plan.clone(),
            ),
        };
        let mut runtime =
            Runtime::new(rig.controller, devices, clock).map_err(|e| e.to_string())?;
        runtime.start().map_err(|e| e.to_string())?;
        drone.takeoff().map_err(|e| e.to_string())?;
        Ok(Rig {
            world,
            runtime,
            haptic,
            base,
            arm,
            drone,
            plan,
            log,
            operator,
            scenario,
            deadman,
            task_begun: false,
            dt: Duration::from_secs_f64(period),
        })
    }

    /// The TCP the base and the arm really have, in `s`.
    pub(crate) fn true_tcp(&self) -> Vector3<f64> {
        let pose = self.base.true_pose();
        let mut q = [0.0; 10];
        q[0] = pose.x;
        q[1] = pose.y;
        q[2] = pose.theta;
        for (qi, a) in q.iter_mut().skip(3).zip(self.arm.true_positions()) {
            *qi = a;
        }
        self.runtime.teleop().body().tcp(&q).translation.vector
    }

    /// Steps the world one period, runs the controller (unless stalled) and lets the
    /// operator look at the camera. Returns the outputs if the controller ran.
    pub(crate) fn cycle(&mut self, stalled: bool, reset: bool) -> Option<TeleopOutputs> {
        self.world.step(self.dt);
        self.plan.set_now(self.world.now());
        let outputs = if stalled {
            None
        } else {
            Some(*self.runtime.cycle(false, reset))
        };
        if !self.task_begun && outputs.is_some_and(|o| o.mode == Mode::Engaged) {
            self.task_begun = true;
            self.operator.with(SimOperator::begin_task);
        }
        if self.task_begun {
            self.scenario.step(self.dt.as_secs_f64());
        }
        let view = View {
            camera: self.drone.true_camera_pose(),
            tcp: self.true_tcp(),
            sphere: self.scenario.sphere(),
        };
        let now = self.world.now().as_secs_f64();
        self.operator.with(|o| o.observe(now, &view));
        outputs
    }

    /// Whether the operator holds the deadman (when the stylus says so).
    pub(crate) fn set_deadman(&self, held: bool) {
        self.deadman.store(held, Ordering::Relaxed);
    }
}

/// The operator presses reset every this many cycles until the supervisor leaves its latched
/// mode (a drone still falling after a restart keeps its fault for a while).
const RESET_EVERY: u64 = 50;

/// How far a held arm command may move (rad): the re-anchoring at the measured position after
/// the arm's own controller held it.
const ARM_HOLD_TOLERANCE: f64 = 1e-3;

/// Whether every output of a cycle is finite.
pub(crate) fn outputs_finite(o: &TeleopOutputs) -> bool {
    let base = match o.base {
        BaseCommand::Twist(t) => t.is_finite(),
        BaseCommand::QuickStop => true,
    };
    let drone = match o.drone {
        DroneCommand::Velocity(v) => [v.vx, v.vy, v.vz, v.yaw_rate].iter().all(|c| c.is_finite()),
        _ => true,
    };
    base && drone
        && o.force.iter().all(|f| f.is_finite())
        && o.arm.is_none_or(|q| q.iter().all(|v| v.is_finite()))
        && o.diagnostics.q.iter().all(|v| v.is_finite())
}

/// How many cycles after its start a fault leaves the controller without a valid view of
/// `link` that it must notice: at once for a failed or corrupt read or a link gone, after the
/// watchdog for a frozen sample; `None` when it never must (a delay within the watchdog, or
/// another link).
fn detection(fault: &Fault, link: Link, watchdog: f64, period: f64) -> Option<u64> {
    let cycles = (watchdog / period).ceil() as u64;
    match fault.target {
        FaultTarget::Read { link: l, fault: f } if l == link => match f {
            ReadFault::Delay { cycles: d } if f64::from(d) * period <= watchdog => None,
            ReadFault::Freeze => Some(cycles),
            _ => Some(0),
        },
        FaultTarget::Device { link: l, .. } if l == link => Some(0),
        _ => None,
    }
}

/// The per-schedule state of the time-based checks.
#[derive(Debug, Default)]
struct Watch {
    /// The base lost its command source at this time (s), with the fastest it went since.
    base_lost: Option<(f64, f64, f64)>,
    /// From this cycle until the reset the arm's commands must not change.
    arm_hold_from: Option<u64>,
    /// The arm command held from `arm_hold_from` on.
    arm_held: Option<[f64; 7]>,
    /// From this cycle until the reset the drone must not be told to fly.
    drone_hover_from: Option<u64>,
    /// The supervisor left its latched mode in this cycle.
    reset_done: Option<u64>,
    /// The deadman is pressed again from this cycle.
    press: Option<u64>,
    engaged_since: Option<u64>,
}

/// Runs one schedule.
///
/// # Errors
/// The first [`Failure`]: the schedule and the violation with its cycle (a rig that cannot
/// be built is reported as [`Check::NoRecovery`] at cycle 0).
pub fn run_schedule(config: &CampaignConfig, schedule: &Schedule) -> Result<Outcome, Failure> {
    let fail = |violation: Violation| Failure {
        schedule: schedule.clone(),
        violation,
    };
    let mut rig = Rig::new(config, schedule.seed).map_err(|detail| {
        fail(Violation {
            check: Check::NoRecovery,
            cycle: 0,
            time: 0.0,
            detail: format!("the rig could not be built: {detail}"),
        })
    })?;
    run_on(&mut rig, config, schedule).map_err(fail)
}

fn run_on(
    rig: &mut Rig,
    config: &CampaignConfig,
    schedule: &Schedule,
) -> Result<Outcome, Violation> {
    let period = rig.dt.as_secs_f64();
    let controller = &config.rig.controller;
    let watchdog = controller.supervisor.watchdog;
    let after = |secs: f64| (secs / period).ceil() as u64 + 1;
    let base_limits = config.rig.base.limits();
    let mut watch = Watch::default();
    let release_at = schedule.reset.saturating_sub(20);
    let mut end = schedule.cycles;
    let mut k: u64 = 0;
    while k < end {
        apply_faults(rig, schedule, k);
        // The operator lets go of the deadman before resetting, and presses it again after.
        rig.set_deadman(k < release_at || watch.press.is_some_and(|p| k >= p));
        let mode = rig.runtime.teleop().mode();
        let latched = matches!(mode, Mode::Fault | Mode::EStop);
        let reset = k >= schedule.reset
            && latched
            && (k - schedule.reset).is_multiple_of(RESET_EVERY)
            && config.tamper != Some(Tamper::NoReset);
        if reset {
            let _ = rig.runtime.start();
        }
        let stalled = schedule.stalled(k);
        let outputs = rig.cycle(stalled, reset);
        let now = rig.world.now();
        let time = now.as_secs_f64();
        let at = |check: Check, detail: String| Violation {
            check,
            cycle: k,
            time,
            detail,
        };
        if let Some(v) = rig.log.with(|s| s.violation.take()) {
            return Err(v);
        }
        if let Some(o) = &outputs {
            if !outputs_finite(o) {
                return Err(at(Check::NonFiniteOutput, format!("{o:?}")));
            }
            if rig.runtime.last_cycle_start() != Some(now) {
                return Err(at(
                    Check::ClockDrift,
                    format!(
                        "runtime cycle at {:?}, world at {now:?}",
                        rig.runtime.last_cycle_start()
                    ),
                ));
            }
        }
        let mode = rig.runtime.teleop().mode();
        if k >= schedule.reset
            && watch.reset_done.is_none()
            && !matches!(mode, Mode::Fault | Mode::EStop)
        {
            watch.reset_done = Some(k);
            let press = (k + config.schedule.press_after).max(schedule.press);
            watch.press = Some(press);
            end = end.max(press + config.schedule.recovery);
        }

        // The base brakes once its command source or its link is gone.
        let lost = stalled
            || schedule.faults.iter().any(|f| {
                f.active(k)
                    && f.target
                        == FaultTarget::Device {
                            link: Link::Base,
                            fault: DeviceFault::LinkLoss,
                        }
            });
        let twist = rig.base.true_twist();
        let (speed, yaw_rate) = (twist.linear_speed(), twist.wz.abs());
        match (&mut watch.base_lost, lost) {
            (None, true) => watch.base_lost = Some((time, speed, yaw_rate)),
            (Some(_), false) => watch.base_lost = None,
            (Some((since, v, w)), true) => {
                let braking = time - *since - config.stop_within;
                if braking <= 0.0 {
                    *v = v.max(speed);
                    *w = w.max(yaw_rate);
                } else {
                    let v_max = (*v - base_limits.max_linear_acceleration * braking).max(0.0);
                    let w_max = (*w - base_limits.max_angular_acceleration * braking).max(0.0);
                    if speed > v_max + 1e-6 || yaw_rate > w_max + 1e-6 {
                        return Err(at(
                            Check::BaseDidNotStop,
                            format!(
                                "{:.3} s after losing its command source the base moves at {speed:.4} m/s, {yaw_rate:.4} rad/s (braking allows {v_max:.4} m/s, {w_max:.4} rad/s)",
                                time - *since
                            ),
                        ));
                    }
                }
            }
            (None, false) => {}
        }

        // The arm holds a cycle after its watchdog; the drone hovers after its own.
        // Each requirement starts one cycle after the fault became noticeable, if it lasted
        // that long.
        for fault in schedule.faults.iter().filter(|f| f.start == k) {
            // A read fault of the same link started before this one is noticed replaces it.
            let replaced = |latency: u64| {
                schedule.faults.iter().any(|g| {
                    g.start > k
                        && g.start <= k + latency
                        && matches!((g.target, fault.target),
                            (FaultTarget::Read { link: a, .. }, FaultTarget::Read { link: b, .. }) if a == b)
                })
            };
            if let Some(latency) = detection(fault, Link::Arm, watchdog.arm, period)
                && fault.clear > k + latency
                && !replaced(latency)
            {
                let from = k + latency + 1;
                watch.arm_hold_from = Some(watch.arm_hold_from.map_or(from, |c| c.min(from)));
            }
            let drone_read = matches!(
                fault.target,
                FaultTarget::Read {
                    link: Link::Drone,
                    ..
                }
            );
            if drone_read
                && let Some(latency) = detection(fault, Link::Drone, watchdog.drone, period)
                && fault.clear > k + latency
                && !replaced(latency)
            {
                let from = k + latency + 1;
                watch.drone_hover_from = Some(watch.drone_hover_from.map_or(from, |c| c.min(from)));
            }
        }
        // A stalled controller sends nothing; it must hold once it runs again.
        let before_reset = watch.reset_done.is_none() && k < schedule.reset && !stalled;
        if let Some(from) = watch.arm_hold_from
            && k >= from
            && before_reset
        {
            // Holding is commanding where the arm is: the last command, or the measured
            // position once the arm's own controller has held it (a restart); a millirad
            // covers the tracking lag of that re-anchoring, not a drift.
            let last = rig.log.with(|s| s.arm_last);
            if let Some((when, q)) = last {
                let held = *watch.arm_held.get_or_insert(q);
                let moved = q
                    .iter()
                    .zip(held)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max);
                if moved > ARM_HOLD_TOLERANCE {
                    return Err(at(
                        Check::ArmDidNotHold,
                        format!(
                            "the arm was told to move {moved:.6} rad in cycle {} (it must hold from cycle {from})",
                            cycle_of(when.as_secs_f64(), period)
                        ),
                    ));
                }
            }
        }
        if let Some(from) = watch.drone_hover_from
            && k >= from
            && before_reset
        {
            let airborne = rig.drone.state().is_ok_and(|s| s.flight.is_airborne());
            if airborne && rig.log.with(|s| s.drone_moving) {
                return Err(at(
                    Check::DroneDidNotHover,
                    format!("the drone is still told to fly (it must hover from cycle {from})"),
                ));
            }
        }

        // Recovery: engaged soon after the press, and tracking at the end.
        if let Some(press) = watch.press
            && k >= press
        {
            if mode == Mode::Engaged {
                watch.engaged_since.get_or_insert(k);
            } else if watch.engaged_since.is_some() {
                return Err(at(
                    Check::NoRecovery,
                    format!(
                        "the rig left engagement again ({mode}; fault {:?})",
                        outputs.and_then(|o| o.diagnostics.fault)
                    ),
                ));
            }
            if watch.engaged_since.is_none() && k >= press + after(config.engage_within) {
                let why = outputs.map(|o| {
                    (
                        o.diagnostics.fault,
                        o.diagnostics.refusal,
                        o.diagnostics.waiting_for,
                    )
                });
                return Err(at(
                    Check::NoRecovery,
                    format!(
                        "not engaged {:.3} s after the deadman was pressed again ({mode}; fault, refusal, waiting for: {why:?})",
                        config.engage_within
                    ),
                ));
            }
        }
        if k + 1 == end {
            if watch.press.is_none() {
                return Err(at(
                    Check::NoRecovery,
                    format!("the supervisor never left {mode} after the reset requests"),
                ));
            }
            if let Some(o) = &outputs {
                let commanded = rig
                    .runtime
                    .teleop()
                    .body()
                    .tcp(&o.diagnostics.q)
                    .translation
                    .vector;
                let error = (rig.true_tcp() - commanded).norm();
                if error > config.track_tolerance {
                    return Err(at(
                        Check::NoRecovery,
                        format!("the real TCP is {error:.4} m from the commanded one at the end"),
                    ));
                }
            }
        }
        k += 1;
    }
    Ok(Outcome {
        cycles: end,
        faults: schedule.faults.len() as u64,
    })
}

/// Applies the device side of the schedule's faults in cycle `k`, and sets each link's read
/// fault for the wrappers.
fn apply_faults(rig: &mut Rig, schedule: &Schedule, k: u64) {
    let mut reads: [Option<ReadFault>; 4] = [None; 4];
    let mut cut = [false; 4];
    let mut arm_restarting = false;
    for fault in &schedule.faults {
        let active = fault.active(k);
        match fault.target {
            FaultTarget::Read { link, fault: f } if active => {
                // The faults are sorted by start: the latest started is the one in effect.
                if let Some(slot) = reads.get_mut(link.index()) {
                    *slot = Some(f);
                }
            }
            FaultTarget::Device { link, fault: f } => {
                if active
                    && (f == DeviceFault::LinkLoss
                        || (f == DeviceFault::Restart && link == Link::Haptic))
                    && let Some(c) = cut.get_mut(link.index())
                {
                    *c = true;
                }
                if active && f == DeviceFault::Restart && link == Link::Arm {
                    arm_restarting = true;
                }
                if k == fault.start {
                    match (link, f) {
                        (Link::Base, DeviceFault::Restart) => {
                            let _ = rig.base.clone().disable();
                        }
                        (Link::Base, DeviceFault::DriveFault) => rig.base.inject_fault(0, 0x2310),
                        (Link::Drone, DeviceFault::Restart) => {
                            let _ = rig.drone.clone().emergency();
                        }
                        _ => {}
                    }
                }
                if k >= fault.clear && link == Link::Drone && f == DeviceFault::Restart {
                    let _ = rig.drone.clone().clear_emergency();
                }
            }
            _ => {}
        }
    }
    for (link, fault) in Link::ALL.iter().zip(reads) {
        rig.plan.set_read(*link, fault);
    }
    let link = |disconnected: bool| SimLink {
        disconnected,
        frozen: false,
    };
    let [h, b, a, d] = cut;
    rig.haptic.set_link(link(h));
    rig.base.set_link(link(b));
    rig.arm.set_link(link(a));
    rig.drone.set_link(link(d));
    rig.arm.set_arm_link(tandem_hal::ArmLink {
        mode: if arm_restarting {
            tandem_hal::LinkMode::Monitor
        } else {
            tandem_hal::LinkMode::Command
        },
        quality: tandem_hal::LinkQuality::Perfect,
        powered: true,
    });
}

/// The seed of schedule `index` of a campaign seeded `seed` (SplitMix64, so neighbouring
/// indices give unrelated schedules).
pub fn schedule_seed(seed: u64, index: u64) -> u64 {
    let mut z = seed
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(index.wrapping_add(1).wrapping_mul(0xBF58_476D_1CE4_E5B9));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Runs `count` schedules seeded from `seed` on `threads` threads (at least one). The
/// schedules and their results do not depend on the number of threads: schedule `i` is drawn
/// from [`schedule_seed`]`(seed, i)` and the failures are reported in schedule order.
pub fn run_campaign(
    config: &CampaignConfig,
    seed: u64,
    count: u64,
    threads: usize,
) -> CampaignReport {
    let threads = threads.max(1) as u64;
    let results: Vec<Vec<(u64, Result<Outcome, Failure>)>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                scope.spawn(move || {
                    (t..count)
                        .step_by(threads as usize)
                        .map(|i| {
                            let schedule =
                                Schedule::generate(schedule_seed(seed, i), &config.schedule);
                            (i, run_schedule(config, &schedule))
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_default())
            .collect()
    });
    let mut all: Vec<(u64, Result<Outcome, Failure>)> = results.into_iter().flatten().collect();
    all.sort_by_key(|(i, _)| *i);
    let mut report = CampaignReport::default();
    for (_, result) in all {
        report.schedules += 1;
        match result {
            Ok(outcome) => {
                report.cycles += outcome.cycles;
                report.faults += outcome.faults;
            }
            Err(failure) => {
                report.faults += failure.schedule.faults.len() as u64;
                report.failures.push(failure);
            }
        }
    }
    report
}
