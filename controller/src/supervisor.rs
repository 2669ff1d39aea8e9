//! The safety supervisor (`docs/controller.md` §6): modes and per-link watchdogs on the injected
//! clock. The output limiters it applies are in [`crate::limits`].
//!
//! Everything here is pure and allocation-free: the supervisor sees the devices only through the
//! values the runtime read this cycle (`Result<State, ErrorKind>` per link), and its decisions are
//! plain enums. The stop path (any transition to a hold) is a match on `Copy` values; it cannot
//! panic or allocate.
//!
//! | mode | base | arm | drone | haptic |
//! |---|---|---|---|---|
//! | [`Mode::Disengaged`] | twist 0 | holds | hovers | no force |
//! | [`Mode::Engaged`] | CLIK base rates | CLIK joints | tracks the camera target | boundary force |
//! | [`Mode::Fault`] (latched) | twist 0 | holds | hovers | no force |
//! | [`Mode::EStop`] (latched) | quick stop | holds | per [`EStopDroneAction`] | no force |
//!
//! At start-up the supervisor waits, Disengaged, until every link has been healthy at once
//! (drivers connect at their own pace); from then on any device error or watchdog latches
//! [`Mode::Fault`], which the operator resets once the cause has cleared.

use core::fmt;
use core::time::Duration;

use serde::{Deserialize, Serialize};
use tandem_hal::config::{InvalidConfig, in_range, positive};
use tandem_hal::{
    ArmState, BaseLimits, BaseState, DroneState, ErrorKind, FlightState, HapticSample, JointLimits,
    LinkMode, LinkQuality, MonoTime,
};

pub use crate::limits::{limit_arm_step, limit_base_twist};

/// The supervisor's mode.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// The deadman is released: every device holds.
    #[default]
    Disengaged,
    /// The deadman is held and every link is healthy: the operator drives the system.
    Engaged,
    /// A device error or a watchdog fired: every device holds until a reset.
    Fault,
    /// An emergency stop: the base quick-stops, the arm holds, the drone hovers or lands;
    /// latched until the stop is released and a reset is requested.
    EStop,
}

impl Mode {
    /// A short lowercase name, as printed and recorded.
    pub const fn as_str(self) -> &'static str {
        match self {
            Mode::Disengaged => "disengaged",
            Mode::Engaged => "engaged",
            Mode::Fault => "fault",
            Mode::EStop => "estop",
        }
    }
}

impl fmt::Display for Mode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One of the four device links the supervisor watches.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Link {
    /// The haptic device.
    Haptic,
    /// The omni base.
    Base,
    /// The arm.
    Arm,
    /// The drone camera.
    Drone,
}

impl Link {
    /// Every link, in the order of [`Link::index`].
    pub const ALL: [Link; 4] = [Link::Haptic, Link::Base, Link::Arm, Link::Drone];

    /// The link's position in per-link arrays such as [`Health::ages`].
    pub const fn index(self) -> usize {
        match self {
            Link::Haptic => 0,
            Link::Base => 1,
            Link::Arm => 2,
            Link::Drone => 3,
        }
    }

    /// A short lowercase name.
    pub const fn as_str(self) -> &'static str {
        match self {
            Link::Haptic => "haptic",
            Link::Base => "base",
            Link::Arm => "arm",
            Link::Drone => "drone",
        }
    }
}

impl fmt::Display for Link {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Why the supervisor latched [`Mode::Fault`] (or, for `kind = EStop`, [`Mode::EStop`]).
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub enum FaultCause {
    /// The newest sample of a link is older than its watchdog allows.
    Stale {
        /// The link.
        link: Link,
        /// Age of its newest sample on the injected clock.
        age: Duration,
        /// The watchdog's limit.
        limit: Duration,
    },
    /// The newest sample of a link is stamped later than the cycle by more than its
    /// watchdog allows: a clock that jumped or a corrupt stamp, which would otherwise keep a
    /// frozen sample fresh for ever.
    FutureStamp {
        /// The link.
        link: Link,
        /// How far the stamp is ahead of the cycle's time on the injected clock.
        ahead: Duration,
        /// The watchdog's limit.
        limit: Duration,
    },
    /// The controller itself was not run for longer than the arm's watchdog while engaged:
    /// every device's command watchdog may have stopped it meanwhile, and the integrated
    /// joints no longer describe the robot. Attributed to the arm, the link with the shortest
    /// command watchdog.
    Overrun {
        /// The time since the previous cycle on the injected clock.
        interval: Duration,
        /// The arm's watchdog limit.
        limit: Duration,
    },
    /// Reading a link's state failed.
    ReadFailed {
        /// The link.
        link: Link,
        /// What kind of failure the driver reported.
        kind: ErrorKind,
    },
    /// Sending the previous cycle's command to a link failed.
    CommandFailed {
        /// The link.
        link: Link,
        /// What kind of failure the driver reported.
        kind: ErrorKind,
    },
    /// A sample carried a NaN or infinite value.
    NonFinite {
        /// The link.
        link: Link,
    },
    /// A sample carried a value no device of its kind can measure (beyond the bounds of
    /// `docs/controller.md` §6, reading plausibility): a corrupt reading, not physics.
    OutOfRange {
        /// The link.
        link: Link,
    },
    /// A wheel drive reports a fault (CiA 402 error code, object 0x603F).
    DriveFault {
        /// Wheel index in the layout.
        wheel: usize,
        /// The drive's error code.
        code: u16,
    },
    /// The arm left command mode (or its link quality fell below OK) while engaged.
    ArmLinkLost {
        /// The arm link's mode when it was lost.
        mode: LinkMode,
        /// The arm link's quality when it was lost.
        quality: LinkQuality,
    },
    /// The drone cut its motors (emergency state).
    DroneEmergency,
}

impl FaultCause {
    /// The link the fault belongs to.
    pub const fn link(&self) -> Link {
        match *self {
            FaultCause::Stale { link, .. }
            | FaultCause::FutureStamp { link, .. }
            | FaultCause::ReadFailed { link, .. }
            | FaultCause::CommandFailed { link, .. }
            | FaultCause::NonFinite { link }
            | FaultCause::OutOfRange { link } => link,
            FaultCause::DriveFault { .. } => Link::Base,
            FaultCause::Overrun { .. } => Link::Arm,
            FaultCause::ArmLinkLost { .. } => Link::Arm,
            FaultCause::DroneEmergency => Link::Drone,
        }
    }

    /// Whether the cause is an emergency stop reported by a device.
    pub fn is_estop(&self) -> bool {
        matches!(
            self,
            FaultCause::ReadFailed {
                kind: ErrorKind::EStop,
                ..
            } | FaultCause::CommandFailed {
                kind: ErrorKind::EStop,
                ..
            }
        )
    }
}

impl fmt::Display for FaultCause {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            FaultCause::Stale { link, age, limit } => write!(
                f,
                "{link} watchdog: newest sample is {:.1} ms old (limit {:.1} ms)",
                age.as_secs_f64() * 1e3,
                limit.as_secs_f64() * 1e3
            ),
            FaultCause::FutureStamp { link, ahead, limit } => write!(
                f,
                "{link} sample stamped {:.1} ms after the cycle (limit {:.1} ms)",
                ahead.as_secs_f64() * 1e3,
                limit.as_secs_f64() * 1e3
            ),
            FaultCause::Overrun { interval, limit } => write!(
                f,
                "controller overrun: {:.1} ms between cycles while engaged (limit {:.1} ms)",
                interval.as_secs_f64() * 1e3,
                limit.as_secs_f64() * 1e3
            ),
            FaultCause::ReadFailed { link, kind } => write!(f, "{link} state read failed: {kind}"),
            FaultCause::CommandFailed { link, kind } => write!(f, "{link} command failed: {kind}"),
            FaultCause::NonFinite { link } => write!(f, "{link} sample is not finite"),
            FaultCause::OutOfRange { link } => {
                write!(
                    f,
                    "{link} sample is outside anything the device can measure"
                )
            }
            FaultCause::DriveFault { wheel, code } => {
                write!(f, "wheel {wheel} drive fault, error code {code:#06x}")
            }
            FaultCause::ArmLinkLost { mode, quality } => write!(
                f,
                "arm left command mode while engaged (mode {mode:?}, quality {quality:?})"
            ),
            FaultCause::DroneEmergency => f.write_str("drone cut its motors (emergency)"),
        }
    }
}

/// Why a press of the deadman did not engage.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum Refusal {
    /// Not every link has delivered a healthy sample yet since start-up.
    LinksNotReady,
    /// The arm is not in command mode with quality OK or better (for FRI: run `friStart`).
    ArmNotCommandable,
    /// The base drives are not enabled, or quick stop is active.
    BaseNotEnabled,
    /// The stylus sits in its dock.
    StylusDocked,
    /// The deadman was already held when the supervisor left a hold mode: release and press
    /// again.
    DeadmanHeldThroughReset,
}

impl Refusal {
    /// A short explanation for the operator.
    pub const fn as_str(self) -> &'static str {
        match self {
            Refusal::LinksNotReady => "waiting for every device to deliver data",
            Refusal::ArmNotCommandable => "arm not in command mode",
            Refusal::BaseNotEnabled => "base drives not enabled",
            Refusal::StylusDocked => "stylus docked",
            Refusal::DeadmanHeldThroughReset => "release the deadman and press it again",
        }
    }
}

/// Watchdog limits per link: the oldest a link's newest sample may be, on the injected clock
/// (s).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct WatchdogConfig {
    /// Haptic device (s). 50 ms tolerates a rosbridge-connected Omni; a native 1 kHz device
    /// can use less.
    pub haptic: f64,
    /// Omni base (s).
    pub base: f64,
    /// Arm (s). FRI at 1 ms: 20 ms is 20 missed packets, after which the KRC itself drops to
    /// monitor mode.
    pub arm: f64,
    /// Drone (s). Navdata demo packets come at 15 Hz.
    pub drone: f64,
}

impl Default for WatchdogConfig {
    fn default() -> Self {
        WatchdogConfig {
            haptic: 0.05,
            base: 0.05,
            arm: 0.02,
            drone: 0.5,
        }
    }
}

impl WatchdogConfig {
    /// The limit of one link.
    pub fn limit(&self, link: Link) -> Duration {
        Duration::from_secs_f64(self.limit_secs(link).max(0.0))
    }

    /// Every limit must be positive and at most 10 s.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        for link in Link::ALL {
            let secs = self.limit_secs(link);
            tandem_hal::config::positive_at_most(
                link.as_str(),
                secs,
                crate::config::MAX_WATCHDOG,
                "s",
                "a link's watchdog",
            )?;
        }
        Ok(())
    }

    fn limit_secs(&self, link: Link) -> f64 {
        match link {
            Link::Haptic => self.haptic,
            Link::Base => self.base,
            Link::Arm => self.arm,
            Link::Drone => self.drone,
        }
    }
}

/// What the drone does on an emergency stop.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EStopDroneAction {
    /// Hover where it is: the camera keeps watching the stopped robot.
    #[default]
    Hover,
    /// Land where it is.
    Land,
}

/// Caps on the commands leaving the controller, on top of each device's own limits (the
/// smaller of the two applies).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct OutputLimits {
    /// Base linear speed (m/s, base frame).
    pub base_linear_speed: f64,
    /// Base yaw rate (rad/s).
    pub base_angular_speed: f64,
    /// Base linear acceleration (m/s²).
    pub base_linear_acceleration: f64,
    /// Base angular acceleration (rad/s²).
    pub base_angular_acceleration: f64,
    /// Share of each arm joint's velocity limit the controller may use, in (0, 1].
    pub joint_speed_fraction: f64,
}

impl Default for OutputLimits {
    fn default() -> Self {
        OutputLimits {
            base_linear_speed: 0.5,
            base_angular_speed: 0.8,
            base_linear_acceleration: 1.0,
            base_angular_acceleration: 2.0,
            joint_speed_fraction: 1.0,
        }
    }
}

impl OutputLimits {
    /// Every cap must be positive; the joint fraction at most 1.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        use tandem_hal::config::{bounds as b, positive_at_most as pos};
        const BASE: &str = "an omni base";
        pos(
            "base_linear_speed",
            self.base_linear_speed,
            b::BASE_SPEED,
            "m/s",
            BASE,
        )?;
        pos(
            "base_angular_speed",
            self.base_angular_speed,
            b::BASE_ANGULAR_SPEED,
            "rad/s",
            BASE,
        )?;
        pos(
            "base_linear_acceleration",
            self.base_linear_acceleration,
            b::BASE_ACCELERATION,
            "m/s^2",
            BASE,
        )?;
        pos(
            "base_angular_acceleration",
            self.base_angular_acceleration,
            b::BASE_ANGULAR_ACCELERATION,
            "rad/s^2",
            BASE,
        )?;
        positive("joint_speed_fraction", self.joint_speed_fraction)?;
        in_range("joint_speed_fraction", self.joint_speed_fraction, 0.0, 1.0)
    }

    /// The base limits that apply: the smaller of these caps and the device's.
    pub fn base(&self, device: &BaseLimits) -> BaseLimits {
        BaseLimits {
            max_linear_speed: self.base_linear_speed.min(device.max_linear_speed),
            max_angular_speed: self.base_angular_speed.min(device.max_angular_speed),
            max_linear_acceleration: self
                .base_linear_acceleration
                .min(device.max_linear_acceleration),
            max_angular_acceleration: self
                .base_angular_acceleration
                .min(device.max_angular_acceleration),
        }
    }

    /// The arm limits that apply: the device's, with the velocity scaled by
    /// `joint_speed_fraction`.
    pub fn arm<const N: usize>(&self, device: &JointLimits<N>) -> JointLimits<N> {
        let mut limits = *device;
        for v in &mut limits.max_velocity {
            *v *= self.joint_speed_fraction;
        }
        limits
    }
}

/// The supervisor's configuration.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct SupervisorConfig {
    /// Watchdog limits per link.
    pub watchdog: WatchdogConfig,
    /// Command caps.
    pub limits: OutputLimits,
    /// What the drone does on an emergency stop.
    pub estop_drone: EStopDroneAction,
    /// Whether a drone fault (error, stale navdata, emergency) faults the whole system. Off,
    /// the robot stays drivable without its camera (the fault is still reported).
    pub require_drone: bool,
    /// Take the drone off when the operator first engages with the drone on the ground.
    pub auto_takeoff: bool,
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        SupervisorConfig {
            watchdog: WatchdogConfig::default(),
            limits: OutputLimits::default(),
            estop_drone: EStopDroneAction::default(),
            require_drone: true,
            auto_takeoff: true,
        }
    }
}

impl SupervisorConfig {
    /// Validates every section, naming the key.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        self.watchdog.validate().map_err(|e| e.within("watchdog"))?;
        self.limits.validate().map_err(|e| e.within("limits"))
    }
}

/// One cycle's readings of the four links, as the runtime obtained them.
#[derive(Clone, Copy, Debug)]
pub struct Readings<'a> {
    /// The haptic sample, or the kind of error reading it.
    pub haptic: &'a Result<HapticSample, ErrorKind>,
    /// The base state.
    pub base: &'a Result<BaseState, ErrorKind>,
    /// The arm state.
    pub arm: &'a Result<ArmState<7>, ErrorKind>,
    /// The drone state.
    pub drone: &'a Result<DroneState, ErrorKind>,
    /// Errors sending the previous cycle's commands, per link (index [`Link::index`]).
    pub command_errors: &'a [Option<ErrorKind>; 4],
}

/// The health of every link this cycle.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Health {
    /// The first fault found, in link order, if any (drone faults only when the drone is
    /// required).
    pub fault: Option<FaultCause>,
    /// A drone fault while the drone is not required: reported, not acted on.
    pub drone_warning: Option<FaultCause>,
    /// Age of each link's newest sample (index [`Link::index`]); zero for a failed read.
    pub ages: [Duration; 4],
    /// The drone reports a low battery (it lands by itself; no take-off is attempted).
    pub drone_battery_low: bool,
    /// Whether the deadman engagement preconditions hold, or why not.
    pub engage: Option<Refusal>,
}

/// Checks every link: read errors, command errors, watchdogs, non-finite values, drive faults,
/// drone emergency, and the engagement preconditions.
pub fn assess(config: &SupervisorConfig, now: MonoTime, readings: &Readings<'_>) -> Health {
    let mut health = Health::default();
    let mut faults: [Option<FaultCause>; 4] = [None; 4];

    let mut watch =
        |link: Link, stamp: MonoTime, finite: bool, faults: &mut [Option<FaultCause>; 4]| {
            let age = now.saturating_duration_since(stamp);
            // The age alone saturates at zero for a stamp ahead of the cycle; a frozen sample
            // stamped in the future would never go stale.
            let ahead = stamp.saturating_duration_since(now);
            if let Some(slot) = health.ages.get_mut(link.index()) {
                *slot = age;
            }
            let limit = config.watchdog.limit(link);
            let cause = if !finite {
                Some(FaultCause::NonFinite { link })
            } else if ahead > limit {
                Some(FaultCause::FutureStamp { link, ahead, limit })
            } else if age > limit {
                Some(FaultCause::Stale { link, age, limit })
            } else {
                None
            };
            set_first(faults, link, cause);
        };

    match readings.haptic {
        Ok(s) => watch(Link::Haptic, s.stamp, haptic_finite(s), &mut faults),
        Err(kind) => set_first(
            &mut faults,
            Link::Haptic,
            Some(read_failed(Link::Haptic, *kind)),
        ),
    }
    match readings.base {
        Ok(s) => {
            watch(Link::Base, s.stamp, base_finite(s), &mut faults);
            if let Some(fault) = s.drive.fault {
                set_first(
                    &mut faults,
                    Link::Base,
                    Some(FaultCause::DriveFault {
                        wheel: fault.wheel,
                        code: fault.code,
                    }),
                );
            }
        }
        Err(kind) => set_first(
            &mut faults,
            Link::Base,
            Some(read_failed(Link::Base, *kind)),
        ),
    }
    match readings.arm {
        Ok(s) => watch(
            Link::Arm,
            s.stamp,
            s.measured.iter().all(|q| q.is_finite()),
            &mut faults,
        ),
        Err(kind) => set_first(&mut faults, Link::Arm, Some(read_failed(Link::Arm, *kind))),
    }
    match readings.drone {
        Ok(s) => {
            watch(Link::Drone, s.stamp, drone_finite(s), &mut faults);
            health.drone_battery_low = s.battery_low;
            if s.flight == FlightState::Emergency {
                set_first(&mut faults, Link::Drone, Some(FaultCause::DroneEmergency));
            }
        }
        Err(kind) => set_first(
            &mut faults,
            Link::Drone,
            Some(read_failed(Link::Drone, *kind)),
        ),
    }
    for (link, kind) in Link::ALL.iter().zip(readings.command_errors) {
        if let Some(kind) = kind {
            set_first(
                &mut faults,
                *link,
                Some(FaultCause::CommandFailed {
                    link: *link,
                    kind: *kind,
                }),
            );
        }
    }

    let [haptic, base, arm, drone] = faults;
    let drone_fault = drone;
    health.fault = haptic.or(base).or(arm).or(if config.require_drone {
        drone_fault
    } else {
        None
    });
    // An emergency stop reported by any device wins over other faults, even the optional
    // drone's: the operator must see the stop.
    if let Some(estop) = faults_estop(&[haptic, base, arm, drone_fault]) {
        health.fault = Some(estop);
    }
    if !config.require_drone {
        health.drone_warning = drone_fault;
    }
    health.engage = engage_refusal(readings);
    health
}

fn set_first(faults: &mut [Option<FaultCause>; 4], link: Link, cause: Option<FaultCause>) {
    if let Some(slot) = faults.get_mut(link.index())
        && slot.is_none()
    {
        *slot = cause;
    }
}

fn faults_estop(faults: &[Option<FaultCause>; 4]) -> Option<FaultCause> {
    faults.iter().flatten().find(|f| f.is_estop()).copied()
}

fn read_failed(link: Link, kind: ErrorKind) -> FaultCause {
    FaultCause::ReadFailed { link, kind }
}

fn haptic_finite(s: &HapticSample) -> bool {
    s.pose.translation.vector.iter().all(|v| v.is_finite())
        && s.pose.rotation.coords.iter().all(|v| v.is_finite())
        && s.velocity.iter().all(|v| v.is_finite())
        && s.angular_velocity.iter().all(|v| v.is_finite())
}

fn base_finite(s: &BaseState) -> bool {
    [
        s.odometry.x,
        s.odometry.y,
        s.odometry.theta,
        s.twist.vx,
        s.twist.vy,
        s.twist.wz,
    ]
    .iter()
    .all(|v| v.is_finite())
}

fn drone_finite(s: &DroneState) -> bool {
    s.pose.translation.vector.iter().all(|v| v.is_finite())
        && s.pose.rotation.coords.iter().all(|v| v.is_finite())
        && s.velocity.iter().all(|v| v.is_finite())
        && s.yaw_rate.is_finite()
}

fn engage_refusal(readings: &Readings<'_>) -> Option<Refusal> {
    if let Ok(h) = readings.haptic
        && h.buttons.docked
    {
        return Some(Refusal::StylusDocked);
    }
    match readings.arm {
        Ok(a) if arm_commandable(a) => {}
        _ => return Some(Refusal::ArmNotCommandable),
    }
    match readings.base {
        Ok(b) if b.drive.enabled && !b.drive.quick_stop => None,
        _ => Some(Refusal::BaseNotEnabled),
    }
}

/// Whether the arm executes commands: command mode, link quality OK or better, powered.
pub fn arm_commandable(arm: &ArmState<7>) -> bool {
    arm.link.mode == LinkMode::Command && arm.link.quality >= LinkQuality::Ok && arm.link.powered
}

/// What changed in one supervisor update.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Transition {
    /// No change.
    Stay,
    /// Disengaged -> Engaged: the caller re-anchors the mapping and resets the CLIK.
    Engage,
    /// Engaged -> Disengaged: the deadman was released.
    Disengage,
    /// -> Fault, with its cause.
    Fault(FaultCause),
    /// -> EStop.
    EStop,
    /// Fault or EStop -> Disengaged.
    Reset,
    /// A deadman press was refused, with the reason.
    Refused(Refusal),
}

/// The operator's requests this cycle.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct OperatorRequests {
    /// The deadman (stylus button) is held.
    pub deadman: bool,
    /// An emergency stop is asserted (held).
    pub estop: bool,
    /// A reset is requested (acted on at its rising edge).
    pub reset: bool,
}

/// The mode state machine of `docs/controller.md` §6.
#[derive(Clone, Copy, Debug, Default)]
pub struct Supervisor {
    mode: Mode,
    fault: Option<FaultCause>,
    previous_deadman: bool,
    previous_reset: bool,
    ready: bool,
}

impl Supervisor {
    /// A supervisor in [`Mode::Disengaged`].
    pub fn new() -> Self {
        Supervisor::default()
    }

    /// The current mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The latched fault, while in [`Mode::Fault`] or a device-reported [`Mode::EStop`].
    pub fn fault(&self) -> Option<FaultCause> {
        self.fault
    }

    /// Whether every link has been healthy at once since the supervisor started. Until then a
    /// link that is not streaming yet (a driver still connecting) is waited for, not latched
    /// as a fault, and the deadman is refused ([`Refusal::LinksNotReady`]).
    pub fn ready(&self) -> bool {
        self.ready
    }

    /// One update: emergency stop first, then faults, then the operator's deadman and reset.
    ///
    /// Engagement needs a rising edge of the deadman, so a deadman held through a reset or a
    /// refused press never engages by itself.
    pub fn update(&mut self, health: &Health, requests: &OperatorRequests) -> Transition {
        let deadman_pressed = requests.deadman && !self.previous_deadman;
        let reset_pressed = requests.reset && !self.previous_reset;
        self.previous_deadman = requests.deadman;
        self.previous_reset = requests.reset;

        let device_estop = health.fault.filter(FaultCause::is_estop);
        if requests.estop || device_estop.is_some() {
            if self.mode == Mode::EStop {
                return Transition::Stay;
            }
            self.mode = Mode::EStop;
            self.fault = device_estop;
            return Transition::EStop;
        }
        if !self.ready {
            if health.fault.is_some() {
                return if deadman_pressed {
                    Transition::Refused(Refusal::LinksNotReady)
                } else {
                    Transition::Stay
                };
            }
            self.ready = true;
        }
        match self.mode {
            Mode::EStop | Mode::Fault => {
                if reset_pressed && health.fault.is_none() {
                    self.mode = Mode::Disengaged;
                    self.fault = None;
                    Transition::Reset
                } else {
                    Transition::Stay
                }
            }
            Mode::Disengaged | Mode::Engaged => {
                if let Some(cause) = health.fault {
                    self.mode = Mode::Fault;
                    self.fault = Some(cause);
                    return Transition::Fault(cause);
                }
                if self.mode == Mode::Engaged {
                    if requests.deadman {
                        Transition::Stay
                    } else {
                        self.mode = Mode::Disengaged;
                        Transition::Disengage
                    }
                } else if deadman_pressed {
                    match health.engage {
                        None => {
                            self.mode = Mode::Engaged;
                            Transition::Engage
                        }
                        Some(refusal) => Transition::Refused(refusal),
                    }
                } else {
                    Transition::Stay
                }
            }
        }
    }

    /// Latches a fault found outside [`Supervisor::update`] (for example the arm dropping out
    /// of command mode while engaged). An active emergency stop stays.
    pub fn latch(&mut self, cause: FaultCause) {
        if self.mode != Mode::EStop {
            self.mode = Mode::Fault;
            self.fault = Some(cause);
        }
    }
}
