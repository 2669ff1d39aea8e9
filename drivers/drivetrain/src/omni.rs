//! The omni base's cyclic logic on CiA 402 drives, without I/O and without a bus: fed each
//! cycle with every drive's feedback, it produces every drive's command for the next one.
//!
//! - `docs/protocols/cia402.md` §1.2: one [`DriveSequencer`] per drive walks it to the base's
//!   goal (fault reset as one rising edge, the enable sequence, quick stop, disable).
//! - §2.5: the commanded twist, ramped within the acceleration limits, becomes wheel speeds by
//!   [`WheelLayout::wheel_speeds`](tandem_hal::WheelLayout::wheel_speeds) and increments/s by
//!   [`Scaling`](tandem_cia402::Scaling); the measured wheel speeds (0x606C) become the
//!   measured twist by the pseudo-inverse; odometry applies the same pseudo-inverse to the
//!   encoders' travel between samples (0x6064 deltas, unwrapped across the 32-bit counter,
//!   §2.4) and rotates it into `odom` at the midpoint heading.
//! - §1.7: a drive whose statusword reports fault (or that the bus reports faulted, e.g. by a
//!   CANopen EMCY) holds the base: the command drops to zero, the other drives stay enabled at
//!   zero speed, and the faulted one is left in fault until [`enable`](DriveTrainCore::enable),
//!   whose fault reset is one rising edge of bit 7 per attempt; a fault that survives
//!   [`MAX_FAULT_RESETS`] resets is reported by the next `enable`.
//! - Command freshness: a base whose controller stops calling
//!   [`set_twist`](DriveTrainCore::set_twist) for the command timeout (a stalled or dead
//!   controller thread, whose own watchdogs stall with it) ramps to zero at its decelerations
//!   and holds there, [`command_stale`](DriveTrainCore::command_stale), until the next
//!   `set_twist`. The drives stay enabled: a fresh command resumes at once.
//! - §1.6: [`disable`](DriveTrainCore::disable) is a controlled stop: the setpoint ramps to
//!   zero at the base's decelerations, then every drive is quick-stopped at 0x6085 (it holds
//!   the wheel at rest), then disabled.

use core::time::Duration;

use tandem_cia402::{DriveSequencer, DriveState, Goal};
use tandem_hal::base::MAX_WHEELS;
use tandem_hal::{
    BaseLimits, BaseState, CommandError, DriveFault, DriveStatus, ErrorKind, MonoTime, Pose2,
    Twist2, WheelState, Wheels,
};

use crate::drivetrain::{DEFAULT_COMMAND_TIMEOUT, DriveTrain};
use crate::motion::advance_odometry;

/// Fault resets [`DriveTrainCore::enable`] waits for before it reports a fault that does not
/// reset (`docs/protocols/cia402.md` §1.7).
pub const MAX_FAULT_RESETS: u32 = 3;
/// The error code reported for a fault whose 0x603F is not known (CiA 301 generic error,
/// `docs/protocols/cia402.md` §1.7).
pub const GENERIC_ERROR: u16 = 0x1000;
/// Wheel speed below which a wheel counts as at rest in a controlled stop, rad/s.
pub const STOP_SPEED: f64 = 0.01;
/// Longest the ramp of a controlled stop may take before the drives are quick-stopped.
pub const DISABLE_TIMEOUT: Duration = Duration::from_secs(5);
/// Longest the quick-stop step of a controlled stop may take before the drives are disabled.
pub const QUICK_STOP_TIMEOUT: Duration = Duration::from_secs(1);
/// The longest ramp step, in nominal periods: a longer gap between cycles is a stall, and the
/// setpoint must not jump by what the stall would have allowed.
const MAX_RAMP_PERIODS: u32 = 4;

/// One drive's process data as the bus read it, in drive units (`docs/protocols/cia402.md`
/// §1.5), whatever the bus.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DriveFeedback {
    /// 0x6041 statusword.
    pub statusword: u16,
    /// 0x6064 position actual value, increments (a wrapping 32-bit counter).
    pub position: i32,
    /// 0x606C velocity actual value, increments/s.
    pub velocity: i32,
    /// 0x603F error code, when the bus maps it into its process data (CANopen TPDO2); `None`
    /// when it does not (the EtherCAT CSV mapping: read by SDO, see
    /// [`DriveTrainCore::set_error_code`]).
    pub error_code: Option<u16>,
}

/// What one cycle brings of one drive.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DriveInput {
    /// A sample of its process data.
    Fresh(DriveFeedback),
    /// No new sample (a lost frame, a short PDO): the drive is commanded from its last one.
    Stale,
    /// The drive exchanges no process data (being configured, or lost): it is not stepped,
    /// its command is the neutral one, and it keeps the base from counting as enabled.
    Offline,
}

/// One drive's process data to send, in drive units (`docs/protocols/cia402.md` §1.5).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DriveCommand {
    /// 0x6040 controlword.
    pub controlword: u16,
    /// 0x60FF target velocity, increments/s.
    pub target_velocity: i32,
}

/// What the base is asked to be.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BaseGoal {
    /// Disabled (the drives switched off).
    Disabled,
    /// In operation.
    Enabled,
    /// A controlled stop toward disabled: the ramp to zero, then the quick stop.
    Disabling,
    /// Quick stop: every drive brakes at its 0x6085.
    QuickStop,
}

/// Why the core refused a command. Each bus wraps it in its own error.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Refused {
    /// The twist is beyond the limits or not finite.
    #[error(transparent)]
    Command(#[from] CommandError),
    /// The command makes no sense in the base's state.
    #[error("`{command}` refused: {reason}")]
    NotReady {
        /// The command refused.
        command: &'static str,
        /// Why.
        reason: &'static str,
    },
    /// A drive stayed in fault through the resets since the previous `enable`.
    #[error("wheel {wheel} stayed in fault 0x{code:04X} through {attempts} fault resets")]
    FaultNotReset {
        /// The wheel, in configuration order.
        wheel: usize,
        /// Its error code (0x603F, else the bus's report, else [`GENERIC_ERROR`]).
        code: u16,
        /// Resets sent since the previous `enable`.
        attempts: u32,
    },
}

impl tandem_hal::Error for Refused {
    fn kind(&self) -> ErrorKind {
        match self {
            Refused::Command(source) => tandem_hal::Error::kind(source),
            Refused::NotReady { .. } => ErrorKind::Rejected,
            Refused::FaultNotReset { .. } => ErrorKind::Fault,
        }
    }
}

/// What the core knows of one drive.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub struct DriveView {
    /// Whether its last input was not [`DriveInput::Offline`].
    pub online: bool,
    /// The last statusword 0x6041 sampled.
    pub statusword: Option<u16>,
    /// The state that statusword encodes.
    pub state: Option<DriveState>,
    /// The command of the last cycle.
    pub command: DriveCommand,
    /// The last velocity actual 0x606C, increments/s.
    pub velocity: i32,
    /// The encoder's travel since the core started, increments (0x6064 deltas, unwrapped).
    pub position: i64,
    /// Its fault code while it is faulted.
    pub fault: Option<u16>,
    /// Fault-reset edges its sequencer sent (since the drive was last reset).
    pub fault_resets: u32,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    Disabled,
    Enabled,
    /// The controlled stop's ramp, since then.
    Ramping(MonoTime),
    /// The controlled stop's quick stop, since then.
    Stopping(MonoTime),
    QuickStop,
}

#[derive(Clone, Debug)]
struct Drive {
    sequencer: DriveSequencer,
    sign: f64,
    online: bool,
    statusword: Option<u16>,
    velocity: i32,
    position: i64,
    last_raw_position: Option<i32>,
    error_code: Option<u16>,
    reported_fault: Option<u16>,
    fault_seen: bool,
    resets_at_enable: u32,
    command: DriveCommand,
}

impl Drive {
    fn new(sign: f64) -> Self {
        Drive {
            sequencer: DriveSequencer::new(),
            sign,
            online: true,
            statusword: None,
            velocity: 0,
            position: 0,
            last_raw_position: None,
            error_code: None,
            reported_fault: None,
            fault_seen: false,
            resets_at_enable: 0,
            command: DriveCommand::default(),
        }
    }

    fn state(&self) -> Option<DriveState> {
        self.statusword.and_then(DriveState::from_statusword)
    }

    fn faulted(&self) -> bool {
        self.reported_fault.is_some() || self.state().is_some_and(DriveState::is_fault)
    }

    fn fault_code(&self) -> u16 {
        self.error_code
            .filter(|&code| code != 0)
            .or(self.reported_fault)
            .unwrap_or(GENERIC_ERROR)
    }

    fn operating(&self) -> bool {
        self.online && !self.faulted() && self.state() == Some(DriveState::OperationEnabled)
    }
}

/// The omni base's drive-train logic both field buses run (see the module documentation).
///
/// Call [`cycle`](Self::cycle) once per bus cycle with what the bus read; send the commands it
/// writes. The commands (`set_twist`, `enable`, `disable`, `quick_stop`) only record what the
/// next cycle does. Nothing allocates after [`new`](Self::new).
#[derive(Clone, Debug)]
pub struct DriveTrainCore {
    train: DriveTrain,
    period: Duration,
    drives: Vec<Drive>,
    phase: Phase,
    held: bool,
    quick_stop: bool,
    command: Twist2,
    setpoint: Twist2,
    measured: Twist2,
    odometry: Pose2,
    last_cycle: Option<MonoTime>,
    command_timeout: Duration,
    /// A command (`set_twist`, `enable`) came since the last cycle, which stamps it.
    command_pending: bool,
    /// The cycle that took the newest command.
    command_at: Option<MonoTime>,
    command_stale: bool,
}

impl DriveTrainCore {
    /// The logic for `train`, cycled every `period` (the ramp never steps more than four
    /// periods at once), with no drive seen yet, the base disabled and the command timeout
    /// [`DEFAULT_COMMAND_TIMEOUT`].
    pub fn new(train: DriveTrain, period: Duration) -> Self {
        let drives = (0..train.layout.len())
            .map(|i| Drive::new(train.signs.get(i).copied().unwrap_or(1.0)))
            .collect();
        DriveTrainCore {
            train,
            period,
            drives,
            phase: Phase::Disabled,
            held: false,
            quick_stop: false,
            command: Twist2::ZERO,
            setpoint: Twist2::ZERO,
            measured: Twist2::ZERO,
            odometry: Pose2::IDENTITY,
            last_cycle: None,
            command_timeout: DEFAULT_COMMAND_TIMEOUT,
            command_pending: false,
            command_at: None,
            command_stale: false,
        }
    }

    /// The same logic with another command timeout: how long a twist stands without a new
    /// [`set_twist`](Self::set_twist) (a configuration's checked `command_timeout`,
    /// [`DriveTrainSpec::command_timeout`](crate::DriveTrainSpec::command_timeout)).
    pub fn with_command_timeout(mut self, timeout: Duration) -> Self {
        self.command_timeout = timeout;
        self
    }

    /// How long a twist stands without a new [`set_twist`](Self::set_twist).
    pub fn command_timeout(&self) -> Duration {
        self.command_timeout
    }

    /// One cycle at `now`: takes `inputs` (one per drive, in wheel order; a missing entry
    /// changes nothing about its drive), updates the measurements and the odometry, advances
    /// the ramp and the sequencers, and writes every drive's command into `outputs` (one per
    /// drive; an offline drive gets the neutral command 0x0000 at zero speed). Returns the
    /// drives whose fault appeared in this cycle as a bit set (bit i = wheel i), so the bus
    /// can fetch their 0x603F.
    pub fn cycle(
        &mut self,
        now: MonoTime,
        inputs: &[DriveInput],
        outputs: &mut [DriveCommand],
    ) -> u32 {
        let dt = self
            .last_cycle
            .map_or(Duration::ZERO, |last| {
                now.saturating_duration_since(last)
                    .min(self.period.saturating_mul(MAX_RAMP_PERIODS))
            })
            .as_secs_f64();
        self.last_cycle = Some(now);

        let mut travel = [0.0; MAX_WHEELS];
        let scaling = self.train.scaling;
        for ((d, input), turned) in self.drives.iter_mut().zip(inputs).zip(&mut travel) {
            match *input {
                DriveInput::Fresh(sample) => {
                    d.online = true;
                    d.statusword = Some(sample.statusword);
                    let delta = d
                        .last_raw_position
                        .map_or(0, |last| i64::from(sample.position.wrapping_sub(last)));
                    d.position = d.position.saturating_add(delta);
                    d.last_raw_position = Some(sample.position);
                    d.velocity = sample.velocity;
                    if sample.error_code.is_some() {
                        d.error_code = sample.error_code;
                    }
                    *turned = scaling.counts_to_rad(delta) * d.sign;
                }
                DriveInput::Stale => d.online = true,
                DriveInput::Offline => d.online = false,
            }
        }
        let new_faults = self.check_faults();
        self.measure();
        let n = self.drives.len();
        if travel.iter().any(|&t| t != 0.0) {
            // Odometry from the encoders' travel, not the sampled speeds: what the wheels
            // turned between two samples, whatever their speed did in between.
            let moved = self
                .train
                .layout
                .twist_from_wheel_speeds(travel.get(..n).unwrap_or(&[]));
            self.odometry = advance_odometry(self.odometry, moved);
        }
        self.advance_disable(now);
        self.check_freshness(now);
        if self.phase == Phase::Enabled && !self.held && !self.quick_stop && !self.enabled() {
            // A drive dropped out of operation: no motion until it is back.
            self.command = Twist2::ZERO;
        }
        self.plan(dt, outputs);
        new_faults
    }

    /// Stamps the newest command with this cycle's time; drops an enabled base's command once
    /// it is older than the timeout, so that the ramp takes the setpoint to zero.
    fn check_freshness(&mut self, now: MonoTime) {
        if self.command_pending {
            self.command_pending = false;
            self.command_at = Some(now);
        }
        let at = *self.command_at.get_or_insert(now);
        if self.phase == Phase::Enabled
            && !self.command_stale
            && now.saturating_duration_since(at) > self.command_timeout
        {
            self.command_stale = true;
            self.command = Twist2::ZERO;
        }
    }

    fn measure(&mut self) {
        let mut speeds = [0.0; MAX_WHEELS];
        for (speed, d) in speeds.iter_mut().zip(&self.drives) {
            *speed = self.train.scaling.counts_s_to_rad_s(d.velocity) * d.sign;
        }
        self.measured = self
            .train
            .layout
            .twist_from_wheel_speeds(speeds.get(..self.drives.len()).unwrap_or(&[]));
    }

    fn at_rest(&self) -> bool {
        self.drives.iter().all(|d| {
            !d.online
                || !d.sequencer.enabled()
                || self.train.scaling.counts_s_to_rad_s(d.velocity).abs() < STOP_SPEED
        })
    }

    /// The controlled stop's steps: the ramp until the setpoint is zero and the wheels are at
    /// rest, then the quick stop until no drive is in operation and the wheels are at rest,
    /// then disabled; each step bounded in time.
    fn advance_disable(&mut self, now: MonoTime) {
        match self.phase {
            Phase::Ramping(since) => {
                let stopped = self.setpoint == Twist2::ZERO && self.at_rest();
                if stopped || now.saturating_duration_since(since) > DISABLE_TIMEOUT {
                    self.phase = Phase::Stopping(now);
                }
            }
            Phase::Stopping(since) => {
                let stopped = self.at_rest()
                    && self
                        .drives
                        .iter()
                        .all(|d| !d.online || d.state() != Some(DriveState::OperationEnabled));
                if stopped || now.saturating_duration_since(since) > QUICK_STOP_TIMEOUT {
                    self.phase = Phase::Disabled;
                }
            }
            Phase::Disabled | Phase::Enabled | Phase::QuickStop => {}
        }
    }

    fn plan(&mut self, dt: f64, outputs: &mut [DriveCommand]) {
        let motion = matches!(self.phase, Phase::Enabled | Phase::Ramping(_))
            && !self.held
            && !self.quick_stop;
        self.setpoint = if motion {
            let target = if self.phase == Phase::Enabled {
                self.command
            } else {
                Twist2::ZERO
            };
            self.train.limits.ramp(self.setpoint, target, dt)
        } else {
            Twist2::ZERO
        };
        let mut speeds = [0.0; MAX_WHEELS];
        self.train.layout.wheel_speeds(&self.setpoint, &mut speeds);
        let (phase, held, scaling) = (self.phase, self.held, self.train.scaling);
        for ((d, speed), out) in self.drives.iter_mut().zip(speeds).zip(outputs.iter_mut()) {
            let goal = match phase {
                Phase::Disabled => Goal::SwitchedOff,
                Phase::QuickStop | Phase::Stopping(_) => Goal::QuickStop,
                // Leave a faulted or restarted drive alone until `enable`.
                Phase::Enabled | Phase::Ramping(_) if held && !d.operating() => Goal::SwitchedOff,
                Phase::Enabled | Phase::Ramping(_) => Goal::OperationEnabled,
            };
            d.sequencer.set_goal(goal);
            d.command = match d.statusword {
                Some(statusword) if d.online => {
                    let controlword = d.sequencer.next(statusword).bits();
                    let target_velocity = if d.sequencer.enabled() && motion {
                        scaling.rad_s_to_counts(speed * d.sign)
                    } else {
                        0
                    };
                    DriveCommand {
                        controlword,
                        target_velocity,
                    }
                }
                _ => DriveCommand::default(),
            };
            *out = d.command;
        }
    }

    /// Newly faulted drives hold the base at once; returns them as a bit set.
    fn check_faults(&mut self) -> u32 {
        let mut new_faults = 0u32;
        for (i, d) in self.drives.iter_mut().enumerate() {
            let faulted = d.faulted();
            if faulted && !d.fault_seen {
                new_faults |= 1u32
                    .checked_shl(u32::try_from(i).unwrap_or(u32::MAX))
                    .unwrap_or(0);
            }
            if !faulted {
                d.error_code = None;
            }
            d.fault_seen = faulted;
        }
        if new_faults != 0 {
            self.hold();
        }
        new_faults
    }

    /// Holds the base after a fault or a lost drive: the command and the setpoint drop to
    /// zero, and motion waits for [`enable`](Self::enable). The buses call it for their own
    /// reasons (a CANopen heartbeat that stopped); faults in the feedback hold by themselves.
    pub fn hold(&mut self) {
        if matches!(
            self.phase,
            Phase::Enabled | Phase::Ramping(_) | Phase::Stopping(_)
        ) {
            self.held = true;
        }
        self.command = Twist2::ZERO;
        self.setpoint = Twist2::ZERO;
    }

    /// Records the 0x603F error code of a faulted `wheel` read outside the process data (the
    /// EtherCAT master reads it by SDO); forgotten once the drive is out of fault.
    pub fn set_error_code(&mut self, wheel: usize, code: u16) {
        if let Some(d) = self.drives.get_mut(wheel) {
            d.error_code = Some(code);
        }
    }

    /// A fault of `wheel` the bus reports outside the statusword (a CANopen EMCY with an
    /// error code; `None` for an EMCY that clears it): the drive counts as faulted, and holds
    /// the base, until the next [`enable`](Self::enable).
    pub fn report_fault(&mut self, wheel: usize, code: Option<u16>) {
        if let Some(d) = self.drives.get_mut(wheel) {
            d.reported_fault = code;
        }
        self.check_faults();
    }

    /// Forgets what was sampled of `wheel` (its statusword, speed and position baseline) and
    /// starts its sequencer afresh, keeping its travel: for a drive the bus configures again
    /// (a reboot) whose counter may restart anywhere.
    pub fn reset_drive(&mut self, wheel: usize) {
        if let Some(d) = self.drives.get_mut(wheel) {
            d.sequencer = DriveSequencer::new();
            d.resets_at_enable = 0;
            d.statusword = None;
            d.velocity = 0;
            d.last_raw_position = None;
            d.command = DriveCommand::default();
        }
    }

    /// Queues a twist (base frame, m/s and rad/s).
    ///
    /// # Errors
    /// [`Refused::Command`] beyond the limits or not finite; [`Refused::NotReady`] for a
    /// non-zero twist while the base is not enabled (or in quick stop, held, or its drives not
    /// yet in operation).
    pub fn set_twist(&mut self, twist: Twist2) -> Result<(), Refused> {
        self.train.limits.check(&twist)?;
        if twist != Twist2::ZERO
            && let Some(reason) = self.not_ready_reason()
        {
            return Err(Refused::NotReady {
                command: "set_twist",
                reason,
            });
        }
        self.command = twist;
        self.fresh_command();
        Ok(())
    }

    /// A command arrived: the timeout starts again at the next cycle, and a stale base takes
    /// commands again.
    fn fresh_command(&mut self) {
        self.command_pending = true;
        self.command_stale = false;
    }

    /// Why a non-zero twist would be refused now, if it would.
    pub fn not_ready_reason(&self) -> Option<&'static str> {
        if self.quick_stop {
            Some("a quick stop is latched until enable")
        } else if self.drives.iter().any(Drive::faulted) {
            Some("a drive fault holds the base until enable")
        } else if self.held {
            Some("held after a fault or a lost drive until enable")
        } else if self.phase != Phase::Enabled {
            Some("the base is not enabled")
        } else if !self.enabled() {
            Some("the drives are not in operation yet")
        } else {
            None
        }
    }

    /// Requests operation: clears a quick stop, the hold of a fault and the faults the bus
    /// reported, and lets the sequencers reset faults and enable the drives.
    ///
    /// # Errors
    /// [`Refused::FaultNotReset`] when a drive stayed in fault through [`MAX_FAULT_RESETS`]
    /// resets since the previous `enable` (the request stands all the same).
    pub fn enable(&mut self) -> Result<(), Refused> {
        let mut stuck = None;
        for (wheel, d) in self.drives.iter_mut().enumerate() {
            let resets = d.sequencer.fault_resets();
            let attempts = resets.saturating_sub(d.resets_at_enable);
            if self.phase == Phase::Enabled
                && d.faulted()
                && attempts >= MAX_FAULT_RESETS
                && stuck.is_none()
            {
                stuck = Some(Refused::FaultNotReset {
                    wheel,
                    code: d.fault_code(),
                    attempts,
                });
            }
            d.resets_at_enable = resets;
            d.reported_fault = None;
        }
        self.phase = Phase::Enabled;
        self.held = false;
        self.quick_stop = false;
        self.command = Twist2::ZERO;
        self.fresh_command();
        stuck.map_or(Ok(()), Err)
    }

    /// Requests the drives to leave operation after a controlled stop (the setpoint ramps to
    /// zero within the acceleration limits, then a quick stop holds the wheels, then the
    /// drives are disabled), from `now` on. Straight to disabled when no drive is in
    /// operation. A latched quick stop stays latched until `enable`.
    pub fn disable(&mut self, now: MonoTime) {
        self.command = Twist2::ZERO;
        let moving = self.drives.iter().any(|d| d.sequencer.enabled());
        self.phase = match self.phase {
            Phase::Enabled if moving => Phase::Ramping(now),
            phase @ (Phase::Ramping(_) | Phase::Stopping(_)) if moving => phase,
            _ => Phase::Disabled,
        };
    }

    /// Quick stop: every drive brakes at its quick-stop deceleration (0x6085) and the base
    /// refuses motion until the next [`enable`](Self::enable).
    pub fn quick_stop(&mut self) {
        self.quick_stop = true;
        self.phase = Phase::QuickStop;
        self.command = Twist2::ZERO;
        self.setpoint = Twist2::ZERO;
    }

    /// Whether every drive is online and in operation and the base accepts twists.
    pub fn enabled(&self) -> bool {
        self.phase == Phase::Enabled
            && !self.held
            && !self.quick_stop
            && self.drives.iter().all(Drive::operating)
    }

    /// The newest state, stamped with the time of the last cycle: wheel angles (rad, from 0
    /// at start) and speeds (rad/s) along each wheel's drive direction, odometry (`odom`), the
    /// measured and the commanded twist (base frame).
    pub fn state(&self) -> BaseState {
        let mut wheels = Wheels::from_slice(&[WheelState::default(); MAX_WHEELS]);
        let scaling = self.train.scaling;
        for (slot, d) in wheels.as_mut_slice().iter_mut().zip(&self.drives) {
            *slot = WheelState {
                position: scaling.counts_to_rad(d.position) * d.sign,
                velocity: scaling.counts_s_to_rad_s(d.velocity) * d.sign,
                torque: 0.0,
                fault_code: d.faulted().then(|| d.fault_code()),
            };
        }
        let wheels = Wheels::from_slice(wheels.as_slice().get(..self.drives.len()).unwrap_or(&[]));
        BaseState {
            stamp: self.last_cycle.unwrap_or(MonoTime::ZERO),
            odometry: self.odometry,
            twist: self.measured,
            commanded: self.command,
            wheels,
            drive: self.drive_status(),
        }
    }

    /// The drives' state as the HAL reports it: enabled, the latched quick stop, the first
    /// faulted wheel with its code.
    pub fn drive_status(&self) -> DriveStatus {
        DriveStatus {
            enabled: self.enabled(),
            quick_stop: self.quick_stop,
            fault: self
                .drives
                .iter()
                .enumerate()
                .find(|(_, d)| d.faulted())
                .map(|(wheel, d)| DriveFault {
                    wheel,
                    code: d.fault_code(),
                }),
        }
    }

    /// What the core knows of the drive of `wheel`.
    pub fn drive(&self, wheel: usize) -> Option<DriveView> {
        let d = self.drives.get(wheel)?;
        Some(DriveView {
            online: d.online,
            statusword: d.statusword,
            state: d.state(),
            command: d.command,
            velocity: d.velocity,
            position: d.position,
            fault: d.faulted().then(|| d.fault_code()),
            fault_resets: d.sequencer.fault_resets(),
        })
    }

    /// The command of `wheel` computed by the last [`cycle`](Self::cycle).
    pub fn command(&self, wheel: usize) -> Option<DriveCommand> {
        self.drives.get(wheel).map(|d| d.command)
    }

    /// When the last [`cycle`](Self::cycle) ran.
    pub fn last_cycle(&self) -> Option<MonoTime> {
        self.last_cycle
    }

    /// What the base is asked to be.
    pub fn goal(&self) -> BaseGoal {
        match self.phase {
            Phase::Disabled => BaseGoal::Disabled,
            Phase::Enabled => BaseGoal::Enabled,
            Phase::Ramping(_) | Phase::Stopping(_) => BaseGoal::Disabling,
            Phase::QuickStop => BaseGoal::QuickStop,
        }
    }

    /// Whether the command went stale: the base is enabled but no
    /// [`set_twist`](Self::set_twist) (nor `enable`) came for longer than the command timeout,
    /// so it ramped to zero and holds there until the next `set_twist`. The drives stay
    /// enabled, and [`state`](Self::state) reports the commanded twist as zero.
    pub fn command_stale(&self) -> bool {
        self.command_stale
    }

    /// Whether a fault or a lost drive holds the base until `enable`.
    pub fn held(&self) -> bool {
        self.held
    }

    /// The twist setpoint after the acceleration ramp, base frame (m/s, rad/s).
    pub fn setpoint(&self) -> Twist2 {
        self.setpoint
    }

    /// The base's limits.
    pub fn limits(&self) -> BaseLimits {
        self.train.limits
    }

    /// The drive train it runs.
    pub fn train(&self) -> &DriveTrain {
        &self.train
    }

    /// How many drives.
    pub fn drive_count(&self) -> usize {
        self.drives.len()
    }
}
