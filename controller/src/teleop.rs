//! `Teleop::step`: one control cycle of the whole system (`docs/controller.md` §7), pure and deterministic.
//!
//! The step composes the supervisor, the workspace mapping, the whole-body CLIK, force feedback
//! and camera tracking. It reads only its inputs (the devices' latest states, as the runtime
//! obtained them) and its own state, never a clock or a socket, and it allocates nothing: the same
//! inputs give the same outputs bit for bit, and a simulation can run it faster than real time.
//!
//! Engaged, one cycle is (paper algorithm steps 1-7, then Eq. 7):
//! 1. map the stylus through the bubble: `T_si^s`, its twist, and `T_c^s` ([`WorkspaceMapping`]);
//! 2. one CLIK step from the integrated whole-body joints `q` toward `T_si^s` ([`Clik`]);
//! 3. base rates to a base-frame twist, arm joints to positions, both through the output
//!    limiters ([`limit_base_twist`], [`limit_arm_step`]);
//! 4. the boundary force in `mo` ([`boundary_force`]);
//! 5. the drone velocity that tracks `T_c^s` ([`CameraTracker`]).

use core::time::Duration;

use tandem_hal::config::InvalidConfig;
use tandem_hal::{
    ArmState, BaseLimits, BaseState, CameraLimits, DroneState, DroneVelocity, ErrorKind,
    FlightState, HapticInfo, HapticSample, JointLimits, MonoTime, Twist2, Vector3,
};

use crate::clik::{Clik, ClikLimits, ClikSolution, ClikTarget};
use crate::config::ControllerConfig;
use crate::feedback::boundary_force;
use crate::kinematics::{WHOLE_BODY_DOF, WholeBody, base_twist};
use crate::limits::{limit_arm_step, limit_base_twist};
use crate::mapping::{MappingOutput, WorkspaceMapping};
use crate::supervisor::{
    FaultCause, Health, Mode, OperatorRequests, Readings, Refusal, Supervisor, Transition,
    arm_commandable, assess,
};
use crate::tracking::CameraTracker;

/// The longest step integrated at once (s): after a longer stall the watchdogs fire anyway,
/// and integrating a huge step would move the target by a jump.
pub const MAX_STEP: f64 = 0.1;

/// Reading plausibility (`docs/controller.md` §6): a haptic tip may be at most this many times
/// its device's nominal half extents from the `mo` origin.
pub const HAPTIC_REACH_FACTOR: f64 = 2.0;

/// Reading plausibility: a measured base twist may be at most this many times the base's
/// speed limits (wheel slip, a shove).
pub const BASE_SPEED_FACTOR: f64 = 2.0;

/// Reading plausibility: a measured arm joint may be at most this far beyond its position
/// limits, rad (the hardware limit switches sit a few degrees beyond the software limits).
pub const ARM_LIMIT_MARGIN: f64 = 0.1;

/// Reading plausibility: the fastest a drone's estimated velocity may be, m/s (a free fall
/// from the 8 m altitude ceiling reaches 12.5 m/s), and its yaw rate, rad/s.
pub const DRONE_MAX_SPEED: f64 = 20.0;

/// Reading plausibility: the fastest a drone's estimated yaw rate may be, rad/s.
pub const DRONE_MAX_YAW_RATE: f64 = 10.0;

/// The devices' own limits, read once from the devices (`limits()`, `info()`) when the
/// controller is built.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DeviceLimits {
    /// The haptic device: workspace, maximum force (N), rate.
    pub haptic: HapticInfo,
    /// The base's speed and acceleration limits.
    pub base: BaseLimits,
    /// The arm's joint limits.
    pub arm: JointLimits<7>,
    /// The drone's velocity limits.
    pub camera: CameraLimits,
}

/// One cycle's inputs: what the runtime read from each device, and the operator's requests.
#[derive(Clone, Copy, Debug)]
pub struct TeleopInputs {
    /// The time of the cycle on the injected clock.
    pub now: MonoTime,
    /// The haptic sample (pose of `mi` in `mo`), or the kind of error reading it.
    pub haptic: Result<HapticSample, ErrorKind>,
    /// The base state (odometry in `s`), or the kind of error reading it.
    pub base: Result<BaseState, ErrorKind>,
    /// The arm state (joint positions, rad), or the kind of error reading it.
    pub arm: Result<ArmState<7>, ErrorKind>,
    /// The drone state (pose in the drone's odometry frame), or the kind of error reading it.
    pub drone: Result<DroneState, ErrorKind>,
    /// Errors sending the previous cycle's commands, per link ([`crate::supervisor::Link::index`]).
    pub command_errors: [Option<ErrorKind>; 4],
    /// An emergency stop is asserted (held by the operator or a panel).
    pub estop: bool,
    /// A reset of a latched fault or stop is requested (acted on at its rising edge). The
    /// stylus's secondary button, pressed while the deadman is released, also requests one.
    pub reset: bool,
}

/// What the base is told this cycle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BaseCommand {
    /// A twist in the base frame (m/s, rad/s).
    Twist(Twist2),
    /// Decelerate to a stop on the drives' quick-stop ramp (emergency stop).
    QuickStop,
}

/// What the drone is told this cycle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DroneCommand {
    /// Nothing: the drone is on the ground, taking off or landing.
    Idle,
    /// Hold position in the air.
    Hover,
    /// Fly at this velocity (heading frame, m/s and rad/s).
    Velocity(DroneVelocity),
    /// Take off (sent once).
    TakeOff,
    /// Land.
    Land,
}

/// What happened inside the step, for displays, recordings and tests.
#[derive(Clone, Copy, Debug)]
pub struct Diagnostics {
    /// The supervisor's transition this cycle.
    pub transition: Transition,
    /// The latched fault, if any.
    pub fault: Option<FaultCause>,
    /// Before every link has been healthy once (start-up), the first problem waited for; not
    /// latched.
    pub waiting_for: Option<FaultCause>,
    /// A fault of the drone while the drone is not required.
    pub drone_warning: Option<FaultCause>,
    /// Why the last deadman press was refused (cleared on engagement).
    pub refusal: Option<Refusal>,
    /// Age of each link's newest sample.
    pub ages: [Duration; 4],
    /// The drone reports a low battery.
    pub drone_battery_low: bool,
    /// The mapping of this cycle (engaged only).
    pub mapping: Option<MappingOutput>,
    /// The CLIK solution of this cycle (engaged only).
    pub clik: Option<ClikSolution>,
    /// The integrated whole-body joints `[x, y, theta, q1..q7]` (m, rad; world frame `s`).
    pub q: [f64; WHOLE_BODY_DOF],
}

/// One cycle's outputs.
#[derive(Clone, Copy, Debug)]
pub struct TeleopOutputs {
    /// The supervisor's mode after this cycle.
    pub mode: Mode,
    /// The base command.
    pub base: BaseCommand,
    /// Joint positions for the arm (rad), or `None` while the arm does not execute commands
    /// (the arm's own controller holds it).
    pub arm: Option<[f64; 7]>,
    /// The drone command.
    pub drone: DroneCommand,
    /// The force to render on the stylus, in `mo` (N).
    pub force: Vector3<f64>,
    /// What happened.
    pub diagnostics: Diagnostics,
}

/// The commands of one cycle, before the diagnostics are attached.
struct Commands {
    base: BaseCommand,
    arm: Option<[f64; 7]>,
    drone: DroneCommand,
    force: Vector3<f64>,
}

/// The controller's state across cycles; see the module documentation.
#[derive(Clone, Debug)]
pub struct Teleop {
    config: ControllerConfig,
    devices: DeviceLimits,
    clik_limits: ClikLimits,
    mapping: WorkspaceMapping,
    clik: Clik,
    tracker: CameraTracker,
    supervisor: Supervisor,
    q: [f64; WHOLE_BODY_DOF],
    base_output: Twist2,
    arm_output: Option<[f64; 7]>,
    previous_secondary: bool,
    takeoff_sent: bool,
    refusal: Option<Refusal>,
    /// The drone was airborne at its last successful read.
    drone_airborne: bool,
}

impl Teleop {
    /// A controller for devices with these limits. Output caps are the smaller of the
    /// configuration's and the devices'.
    ///
    /// # Errors
    /// The configuration's first invalid value, naming its key.
    pub fn new(config: ControllerConfig, devices: DeviceLimits) -> Result<Self, InvalidConfig> {
        config.validate()?;
        // The posture the CLIK pulls toward must be one the arm can take.
        devices
            .arm
            .check_positions(&config.clik.rest_posture)
            .map_err(|e| InvalidConfig::new("clik.rest_posture", e))?;
        let clik_limits = ClikLimits {
            base: config.supervisor.limits.base(&devices.base),
            arm: config.supervisor.limits.arm(&devices.arm),
        };
        let body = WholeBody::from_config(&config.body);
        Ok(Teleop {
            mapping: WorkspaceMapping::new(config.mapping)?,
            clik: Clik::new(config.clik, body, clik_limits),
            tracker: CameraTracker::new(config.tracking)?,
            supervisor: Supervisor::new(),
            q: [0.0; WHOLE_BODY_DOF],
            base_output: Twist2::ZERO,
            arm_output: None,
            previous_secondary: false,
            takeoff_sent: false,
            refusal: None,
            drone_airborne: false,
            clik_limits,
            config,
            devices,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ControllerConfig {
        &self.config
    }

    /// The limits the outputs respect (the smaller of configuration and device).
    pub fn limits(&self) -> &ClikLimits {
        &self.clik_limits
    }

    /// The current mode.
    pub fn mode(&self) -> Mode {
        self.supervisor.mode()
    }

    /// The workspace mapping (its `T_so^s` state).
    pub fn mapping(&self) -> &WorkspaceMapping {
        &self.mapping
    }

    /// The whole-body kinematics.
    pub fn body(&self) -> &WholeBody {
        self.clik.body()
    }

    /// One control cycle of `dt` seconds (the time since the previous cycle; a non-positive or
    /// non-finite `dt` integrates nothing, and at most [`MAX_STEP`] is integrated).
    pub fn step(&mut self, inputs: &TeleopInputs, dt: f64) -> TeleopOutputs {
        let interval = dt;
        let dt = if dt.is_finite() && dt > 0.0 {
            dt.min(MAX_STEP)
        } else {
            0.0
        };
        let readings = Readings {
            haptic: &inputs.haptic,
            base: &inputs.base,
            arm: &inputs.arm,
            drone: &inputs.drone,
            command_errors: &inputs.command_errors,
        };
        let mut health = assess(&self.config.supervisor, inputs.now, &readings);
        if let Some(cause) = implausible(&self.devices, inputs) {
            if cause.link() == crate::supervisor::Link::Drone
                && !self.config.supervisor.require_drone
            {
                health.drone_warning = health.drone_warning.or(Some(cause));
            } else {
                health.fault = health.fault.or(Some(cause));
            }
        }
        if let Ok(drone) = &inputs.drone {
            self.drone_airborne = drone.flight.is_airborne();
        }
        let (deadman, secondary) = match &inputs.haptic {
            Ok(s) => (s.buttons.primary, s.buttons.secondary),
            Err(_) => (false, false),
        };
        // The stylus's second button resets a latched fault, but only with the deadman
        // released, so one hand cannot reset and engage in the same gesture.
        let stylus_reset = secondary && !self.previous_secondary && !deadman;
        self.previous_secondary = secondary;
        let requests = OperatorRequests {
            deadman,
            estop: inputs.estop,
            reset: inputs.reset || stylus_reset,
        };
        let mut transition = self.supervisor.update(&health, &requests);
        match transition {
            Transition::Engage if !self.engage(inputs) => {
                // The supervisor engages only when every read succeeded, so this cannot happen;
                // if it did, engaging without an anchor would make the robot jump: latch.
                let cause = FaultCause::ReadFailed {
                    link: crate::supervisor::Link::Arm,
                    kind: ErrorKind::Other,
                };
                self.supervisor.latch(cause);
                transition = Transition::Fault(cause);
            }
            Transition::Refused(refusal) => self.refusal = Some(refusal),
            _ => {}
        }
        // Fresh samples after a stall do not make the controller's own state fresh.
        let limit = self
            .config
            .supervisor
            .watchdog
            .limit(crate::supervisor::Link::Arm);
        if self.supervisor.mode() == Mode::Engaged
            && interval.is_finite()
            && interval > limit.as_secs_f64()
        {
            let cause = FaultCause::Overrun {
                interval: Duration::from_secs_f64(interval.min(3600.0)),
                limit,
            };
            self.supervisor.latch(cause);
            transition = Transition::Fault(cause);
        }
        if self.supervisor.mode() == Mode::Engaged
            && let Ok(arm) = &inputs.arm
            && !arm_commandable(arm)
        {
            let cause = FaultCause::ArmLinkLost {
                mode: arm.link.mode,
                quality: arm.link.quality,
            };
            self.supervisor.latch(cause);
            transition = Transition::Fault(cause);
        }

        let mut diagnostics = Diagnostics {
            transition,
            fault: self.supervisor.fault(),
            waiting_for: if self.supervisor.ready() {
                None
            } else {
                health.fault
            },
            drone_warning: health.drone_warning,
            refusal: self.refusal,
            ages: health.ages,
            drone_battery_low: health.drone_battery_low,
            mapping: None,
            clik: None,
            q: self.q,
        };
        let mode = self.supervisor.mode();
        let commands = match (mode, &inputs.haptic) {
            (Mode::Engaged, Ok(haptic)) => {
                self.engaged(inputs, haptic, &health, dt, &mut diagnostics)
            }
            _ => self.hold(inputs, mode),
        };
        diagnostics.q = self.q;
        TeleopOutputs {
            mode,
            base: commands.base,
            arm: commands.arm,
            drone: commands.drone,
            force: commands.force,
            diagnostics,
        }
    }

    /// Re-anchors the mapping and the CLIK at the measured state. Returns false if a needed
    /// reading is missing.
    fn engage(&mut self, inputs: &TeleopInputs) -> bool {
        let (Ok(haptic), Ok(base), Ok(arm)) = (&inputs.haptic, &inputs.base, &inputs.arm) else {
            return false;
        };
        let mut q = [0.0; WHOLE_BODY_DOF];
        q[0] = base.odometry.x;
        q[1] = base.odometry.y;
        q[2] = base.odometry.theta;
        // The arm continues from what it was last told to hold if that is known (it is where
        // the arm is heading); the measured position otherwise.
        let arm_start = self.arm_output.unwrap_or(arm.measured);
        for (qi, a) in q.iter_mut().skip(3).zip(arm_start) {
            *qi = a;
        }
        self.q = q;
        let tcp = self.clik.body().tcp(&self.q);
        self.mapping.engage(&haptic.pose, &tcp);
        self.clik.reset();
        // The base may still be braking from before (a hold ramps it down at its own rate):
        // the commands continue from the twist it has, or the integrated base pose would
        // part from the real one.
        self.base_output = if base.twist.is_finite() {
            self.clik_limits.base.clamp(base.twist)
        } else {
            Twist2::ZERO
        };
        self.arm_output = Some(arm_start);
        self.takeoff_sent = false;
        self.refusal = None;
        true
    }

    fn engaged(
        &mut self,
        inputs: &TeleopInputs,
        haptic: &HapticSample,
        health: &Health,
        dt: f64,
        diagnostics: &mut Diagnostics,
    ) -> Commands {
        // Paper algorithm steps 1-6 (Eqs. 1-6).
        let mapped =
            self.mapping
                .step(&haptic.pose, &haptic.velocity, &haptic.angular_velocity, dt);
        // Eq. 7: one CLIK step toward T_si^s.
        let target = ClikTarget {
            pose: mapped.target,
            linear_velocity: mapped.target_linear_velocity,
            angular_velocity: mapped.target_angular_velocity,
        };
        let solution = self.clik.step(&self.q, &target, dt);

        // Base rates (world frame) to a base-frame twist (`docs/controller.md` §4), through the limiter;
        // the integrated base pose follows what was actually commanded.
        let theta = self.q[2];
        let (s, c) = theta.sin_cos();
        let wanted = base_twist(
            theta,
            &[solution.qdot[0], solution.qdot[1], solution.qdot[2]],
        );
        let twist = limit_base_twist(wanted, self.base_output, &self.clik_limits.base, dt);
        self.base_output = twist;
        let mut q_next = solution.q_next;
        q_next[0] = self.q[0] + (c * twist.vx - s * twist.vy) * dt;
        q_next[1] = self.q[1] + (s * twist.vx + c * twist.vy) * dt;
        q_next[2] = self.q[2] + twist.wz * dt;

        let mut arm_wanted = [0.0; 7];
        for (a, qn) in arm_wanted.iter_mut().zip(q_next.iter().skip(3)) {
            *a = *qn;
        }
        let arm_previous = self.arm_output.unwrap_or(arm_wanted);
        let arm = limit_arm_step(&arm_wanted, &arm_previous, &self.clik_limits.arm, dt);
        for (qn, a) in q_next.iter_mut().skip(3).zip(arm) {
            *qn = a;
        }
        self.q = q_next;
        self.arm_output = Some(arm);

        let force = boundary_force(
            &self.config.feedback,
            &self.config.mapping,
            &haptic.pose.translation.vector,
            &haptic.velocity,
            self.devices.haptic.max_force,
        );

        let drone = self.drone_engaged(inputs, health, &mapped);
        diagnostics.mapping = Some(mapped);
        diagnostics.clik = Some(solution);
        Commands {
            base: BaseCommand::Twist(twist),
            arm: Some(arm),
            drone,
            force,
        }
    }

    fn drone_engaged(
        &mut self,
        inputs: &TeleopInputs,
        health: &Health,
        mapped: &MappingOutput,
    ) -> DroneCommand {
        let Ok(drone) = &inputs.drone else {
            return self.hover_if_was_airborne();
        };
        if health.drone_warning.is_some() {
            return hover_if_airborne(drone);
        }
        match drone.flight {
            f if f.is_airborne() => DroneCommand::Velocity(self.tracker.command(
                drone,
                &mapped.camera,
                &mapped.camera_linear_velocity,
                mapped.camera_yaw_rate,
                &self.devices.camera,
            )),
            FlightState::Landed
                if self.config.supervisor.auto_takeoff
                    && !self.takeoff_sent
                    && !health.drone_battery_low =>
            {
                self.takeoff_sent = true;
                DroneCommand::TakeOff
            }
            _ => DroneCommand::Idle,
        }
    }

    /// The hold outputs of Disengaged, Fault and EStop (`docs/controller.md` §6). Only `Copy` values and
    /// matches: this path cannot panic or allocate.
    fn hold(&mut self, inputs: &TeleopInputs, mode: Mode) -> Commands {
        self.base_output = Twist2::ZERO;
        let base = if mode == Mode::EStop {
            BaseCommand::QuickStop
        } else {
            BaseCommand::Twist(Twist2::ZERO)
        };
        let arm = match &inputs.arm {
            // An arm that does not execute commands is held by its own controller; follow it
            // so that a later engagement starts where it really is.
            Ok(a) if !arm_commandable(a) => {
                self.arm_output = None;
                None
            }
            // Held where its own controller holds it (after it held the arm itself, as the
            // arm's controller does outside command mode: nothing jumps), unless the reading
            // is no position at all.
            Ok(a) if arm_in_range(&self.devices.arm, a) => {
                Some(*self.arm_output.get_or_insert(a.commanded))
            }
            _ => self.arm_output,
        };
        let drone = match &inputs.drone {
            Ok(d)
                if mode == Mode::EStop
                    && self.config.supervisor.estop_drone
                        == crate::supervisor::EStopDroneAction::Land
                    && d.flight != FlightState::Landed =>
            {
                DroneCommand::Land
            }
            Ok(d) => hover_if_airborne(d),
            // No state, but a drone that was flying keeps its last velocity unless told.
            Err(_) => self.hover_if_was_airborne(),
        };
        Commands {
            base,
            arm,
            drone,
            force: Vector3::zeros(),
        }
    }
}

impl Teleop {
    /// Hover if the drone was airborne at its last successful read, for a cycle without one.
    fn hover_if_was_airborne(&self) -> DroneCommand {
        if self.drone_airborne {
            DroneCommand::Hover
        } else {
            DroneCommand::Idle
        }
    }
}

/// Whether every measured and commanded joint lies within the limits widened by
/// [`ARM_LIMIT_MARGIN`].
fn arm_in_range(limits: &JointLimits<7>, arm: &ArmState<7>) -> bool {
    arm.measured
        .iter()
        .chain(&arm.commanded)
        .enumerate()
        .all(|(i, q)| {
            let i = i % 7;
            let (lo, hi) = limits.bounds(i);
            *q >= lo - ARM_LIMIT_MARGIN && *q <= hi + ARM_LIMIT_MARGIN
        })
}

/// The first reading, in link order, with a finite value beyond what its device can measure
/// (`docs/controller.md` §6, reading plausibility); non-finite values are the supervisor's
/// [`FaultCause::NonFinite`].
pub fn implausible(devices: &DeviceLimits, inputs: &TeleopInputs) -> Option<FaultCause> {
    use crate::supervisor::Link;
    let beyond = |v: f64, max: f64| v.is_finite() && v.abs() > max;
    if let Ok(h) = &inputs.haptic {
        let p = h.pose.translation.vector;
        let reach = devices.haptic.workspace_half_extents * HAPTIC_REACH_FACTOR;
        if p.iter().zip(reach.iter()).any(|(v, r)| beyond(*v, *r)) {
            return Some(FaultCause::OutOfRange { link: Link::Haptic });
        }
    }
    if let Ok(b) = &inputs.base
        && (beyond(
            b.twist.linear_speed(),
            devices.base.max_linear_speed * BASE_SPEED_FACTOR,
        ) || beyond(
            b.twist.wz,
            devices.base.max_angular_speed * BASE_SPEED_FACTOR,
        ))
    {
        return Some(FaultCause::OutOfRange { link: Link::Base });
    }
    if let Ok(a) = &inputs.arm
        && a.measured.iter().chain(&a.commanded).all(|q| q.is_finite())
        && !arm_in_range(&devices.arm, a)
    {
        return Some(FaultCause::OutOfRange { link: Link::Arm });
    }
    if let Ok(d) = &inputs.drone
        && (beyond(d.velocity.norm(), DRONE_MAX_SPEED) || beyond(d.yaw_rate, DRONE_MAX_YAW_RATE))
    {
        return Some(FaultCause::OutOfRange { link: Link::Drone });
    }
    None
}

fn hover_if_airborne(drone: &DroneState) -> DroneCommand {
    if drone.flight.is_airborne() {
        DroneCommand::Hover
    } else {
        DroneCommand::Idle
    }
}
