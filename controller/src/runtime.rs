//! The runtime: binds four `hal` devices to [`Teleop`] and runs it at a fixed rate (`docs/controller.md` §7).
//!
//! One [`Runtime::cycle`] reads every device's latest state (the traits never block), runs
//! [`Teleop::step`] with the time elapsed on the injected clock, and sends the outputs. A device
//! error never stops the loop: its [`ErrorKind`] goes into the next step's inputs, where the
//! supervisor latches a fault and every device holds. Device errors are reduced to their kind,
//! so the four devices may come from different drivers with different error types, and nothing is
//! allocated per cycle.
//!
//! [`Runtime::run`] paces cycles with a [`Pacer`]: [`SleepPacer`] for hardware (wall-clock
//! deadlines), or any closure-based pacer, for example one that steps a simulated world to the
//! deadline and advances a [`tandem_hal::ManualClock`], so the same loop runs in lockstep faster
//! than real time.

use core::sync::atomic::{AtomicBool, Ordering};
use core::time::Duration;

use tandem_hal::config::InvalidConfig;
use tandem_hal::{
    Clock, Error as _, ErrorKind, FlyingCamera, HapticDevice, JointArm, MonoTime, OmniBase,
};

use crate::config::ControllerConfig;
use crate::supervisor::{Link, Mode, Transition};
use crate::teleop::{BaseCommand, DeviceLimits, DroneCommand, Teleop, TeleopInputs, TeleopOutputs};

/// The four devices of a rig.
#[derive(Debug)]
pub struct Devices<H, B, A, D> {
    /// The haptic device.
    pub haptic: H,
    /// The omni base.
    pub base: B,
    /// The 7-joint arm.
    pub arm: A,
    /// The drone camera.
    pub drone: D,
}

/// Operator requests that come from outside the haptic device: an emergency-stop input, a
/// reset, and a request to stop the loop. Shared between threads (a signal handler, a UI).
#[derive(Debug, Default)]
pub struct OperatorPanel {
    estop: AtomicBool,
    reset: AtomicBool,
    stop: AtomicBool,
}

impl OperatorPanel {
    /// A panel with nothing asserted.
    pub const fn new() -> Self {
        OperatorPanel {
            estop: AtomicBool::new(false),
            reset: AtomicBool::new(false),
            stop: AtomicBool::new(false),
        }
    }

    /// Asserts or releases the emergency stop.
    pub fn set_estop(&self, asserted: bool) {
        self.estop.store(asserted, Ordering::SeqCst);
    }

    /// Whether the emergency stop is asserted.
    pub fn estop(&self) -> bool {
        self.estop.load(Ordering::SeqCst)
    }

    /// Requests one reset (consumed by the next cycle).
    pub fn request_reset(&self) {
        self.reset.store(true, Ordering::SeqCst);
    }

    /// Asks [`Runtime::run`] to put every device in hold and return.
    pub fn request_stop(&self) {
        self.stop.store(true, Ordering::SeqCst);
    }

    /// Whether a stop was requested.
    pub fn stop_requested(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }

    fn take_reset(&self) -> bool {
        self.reset.swap(false, Ordering::SeqCst)
    }
}

/// Waits for the next cycle's deadline.
pub trait Pacer {
    /// Returns at or after `deadline` on the runtime's clock (a simulation pacer makes the time
    /// pass instead of waiting for it).
    fn wait_until(&mut self, deadline: MonoTime);
}

impl<F: FnMut(MonoTime)> Pacer for F {
    fn wait_until(&mut self, deadline: MonoTime) {
        self(deadline)
    }
}

/// Paces a hardware loop against a real clock by sleeping until each deadline.
///
/// This is the only place in the controller that sleeps. On a stalling VM a sleep can overrun by
/// milliseconds; the runtime then integrates the real elapsed time (at most
/// [`crate::teleop::MAX_STEP`]) and counts the late cycle, and the watchdogs decide whether the
/// devices are still fresh.
#[derive(Debug)]
pub struct SleepPacer<C> {
    clock: C,
}

impl<C: Clock> SleepPacer<C> {
    /// A pacer on `clock` (use the runtime's clock).
    pub fn new(clock: C) -> Self {
        SleepPacer { clock }
    }
}

impl<C: Clock> Pacer for SleepPacer<C> {
    #[allow(clippy::disallowed_methods)] // the one sanctioned sleep: see the type's docs
    fn wait_until(&mut self, deadline: MonoTime) {
        let now = self.clock.now();
        if let Some(wait) = deadline.checked_duration_since(now)
            && !wait.is_zero()
        {
            std::thread::sleep(wait);
        }
    }
}

/// Counters kept by the runtime.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RuntimeStats {
    /// Cycles run.
    pub cycles: u64,
    /// Cycles that started later than one period after their deadline.
    pub late_cycles: u64,
    /// Failed state reads, per link ([`Link::index`]).
    pub read_errors: [u64; 4],
    /// Failed commands, per link.
    pub command_errors: [u64; 4],
    /// The longest time between two cycles.
    pub max_interval: Duration,
    /// Deadlines [`Runtime::run`] skipped because they had passed when a cycle ended.
    pub skipped_deadlines: u64,
}

/// An error starting or stopping the rig, naming the device.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{link}: {operation} failed: {kind}")]
pub struct DeviceCallError {
    /// The device.
    pub link: Link,
    /// What was asked of it.
    pub operation: &'static str,
    /// What kind of failure its driver reported.
    pub kind: ErrorKind,
}

/// Logs a mode change (never a steady cycle): no subscriber, no cost.
fn log_transition(outputs: &TeleopOutputs) {
    match outputs.diagnostics.transition {
        Transition::Stay => {}
        Transition::Engage => tracing::info!("engaged"),
        Transition::Disengage => tracing::info!("disengaged: deadman released"),
        Transition::Fault(cause) => tracing::warn!(%cause, "fault latched: every device holds"),
        Transition::EStop => tracing::warn!("emergency stop"),
        Transition::Reset => tracing::info!("reset"),
        Transition::Refused(refusal) => {
            tracing::info!(reason = refusal.as_str(), "engagement refused");
        }
    }
}

/// Which kind of failure each link last reported, so that a driver's error is logged with its
/// full message once when it starts (or changes kind), and once more when the link recovers,
/// never every cycle.
#[derive(Debug)]
struct FailureLog {
    failing: [Option<ErrorKind>; 4],
    failed: &'static str,
    recovered: &'static str,
}

impl FailureLog {
    const fn new(failed: &'static str, recovered: &'static str) -> Self {
        FailureLog {
            failing: [None; 4],
            failed,
            recovered,
        }
    }

    /// Logs a change of `link`'s outcome and reduces the error to its kind.
    fn note<T, E: tandem_hal::Error>(
        &mut self,
        link: Link,
        result: Result<T, E>,
    ) -> Result<T, ErrorKind> {
        let Some(slot) = self.failing.get_mut(link.index()) else {
            return result.map_err(|e| e.kind());
        };
        match result {
            Ok(value) => {
                if let Some(kind) = slot.take() {
                    tracing::info!(
                        link = link.as_str(),
                        was = kind.as_str(),
                        "{}",
                        self.recovered
                    );
                }
                Ok(value)
            }
            Err(error) => {
                let kind = error.kind();
                if *slot != Some(kind) {
                    tracing::warn!(link = link.as_str(), kind = kind.as_str(), error = %error, "{}", self.failed);
                    *slot = Some(kind);
                }
                Err(kind)
            }
        }
    }
}

/// The fixed-rate loop around [`Teleop`]; see the module documentation.
#[derive(Debug)]
pub struct Runtime<H, B, A, D, C> {
    devices: Devices<H, B, A, D>,
    clock: C,
    teleop: Teleop,
    period: Duration,
    previous: Option<MonoTime>,
    command_errors: [Option<ErrorKind>; 4],
    read_failing: FailureLog,
    command_failing: FailureLog,
    last_drone: DroneCommand,
    quick_stopped: bool,
    inputs: Option<TeleopInputs>,
    outputs: Option<TeleopOutputs>,
    stats: RuntimeStats,
}

impl<H, B, A, D, C> Runtime<H, B, A, D, C>
where
    H: HapticDevice,
    B: OmniBase,
    A: JointArm<7>,
    D: FlyingCamera,
    C: Clock,
{
    /// Binds the devices to a controller with this configuration; the devices' limits are read
    /// once here.
    ///
    /// # Errors
    /// The configuration's first invalid value, naming its key.
    pub fn new(
        config: ControllerConfig,
        devices: Devices<H, B, A, D>,
        clock: C,
    ) -> Result<Self, InvalidConfig> {
        let limits = DeviceLimits {
            haptic: devices.haptic.info(),
            base: devices.base.limits(),
            arm: devices.arm.limits(),
            camera: devices.drone.limits(),
        };
        let teleop = Teleop::new(config, limits)?;
        Ok(Runtime {
            period: Duration::from_secs_f64(config.period()),
            devices,
            clock,
            teleop,
            previous: None,
            command_errors: [None; 4],
            read_failing: FailureLog::new("read failed", "read recovered"),
            command_failing: FailureLog::new("command failed", "command recovered"),
            last_drone: DroneCommand::Idle,
            quick_stopped: false,
            inputs: None,
            outputs: None,
            stats: RuntimeStats::default(),
        })
    }

    /// Enables the base drives (the other devices need no start: the arm's controller and the
    /// drone are brought up by their own tools, and the drone takes off on first engagement when
    /// configured to).
    ///
    /// # Errors
    /// The base's failure to enable.
    pub fn start(&mut self) -> Result<(), DeviceCallError> {
        self.devices.base.enable().map_err(|e| DeviceCallError {
            link: Link::Base,
            operation: "enable",
            kind: e.kind(),
        })
    }

    /// One cycle: read, step, send. Returns the outputs sent.
    pub fn cycle(&mut self, estop: bool, reset: bool) -> &TeleopOutputs {
        let now = self.clock.now();
        let dt = match self.previous {
            Some(previous) => {
                let interval = now.saturating_duration_since(previous);
                self.stats.max_interval = self.stats.max_interval.max(interval);
                if interval > self.period * 2 {
                    self.stats.late_cycles += 1;
                }
                interval.as_secs_f64()
            }
            None => 0.0,
        };
        self.previous = Some(now);

        let haptic = self.devices.haptic.sample();
        let haptic = self.read_failing.note(Link::Haptic, haptic);
        let base = self.devices.base.state();
        let base = self.read_failing.note(Link::Base, base);
        let arm = self.devices.arm.state();
        let arm = self.read_failing.note(Link::Arm, arm);
        let drone = self.devices.drone.state();
        let drone = self.read_failing.note(Link::Drone, drone);
        let inputs = TeleopInputs {
            now,
            haptic,
            base,
            arm,
            drone,
            command_errors: self.command_errors,
            estop,
            reset,
        };
        for (count, failed) in self.stats.read_errors.iter_mut().zip([
            inputs.haptic.is_err(),
            inputs.base.is_err(),
            inputs.arm.is_err(),
            inputs.drone.is_err(),
        ]) {
            *count += u64::from(failed);
        }
        let outputs = self.teleop.step(&inputs, dt);
        self.inputs = Some(inputs);
        log_transition(&outputs);
        self.send(&outputs);
        self.stats.cycles += 1;
        self.outputs.insert(outputs)
    }

    fn send(&mut self, outputs: &TeleopOutputs) {
        let mut errors = [None; 4];
        // A reset is the operator's acknowledgement: the base leaves its quick stop (or fault)
        // and is enabled again, standing still, so that the next engagement is not refused for
        // drives left disabled (`docs/controller.md` §7.1).
        let reenable = if outputs.diagnostics.transition == Transition::Reset {
            self.quick_stopped = false;
            self.command_failing
                .note(Link::Base, self.devices.base.enable())
                .err()
        } else {
            None
        };
        let base = match outputs.base {
            BaseCommand::Twist(t) => {
                self.quick_stopped = false;
                self.command_failing
                    .note(Link::Base, self.devices.base.set_twist(t))
                    .err()
            }
            // Once a quick stop is accepted the drives ramp down and latch by themselves, so it
            // is not repeated; one that failed (a lost frame, a bus error) is sent again every
            // cycle until the base accepts it.
            BaseCommand::QuickStop if self.quick_stopped => None,
            BaseCommand::QuickStop => {
                let result = self
                    .command_failing
                    .note(Link::Base, self.devices.base.quick_stop());
                self.quick_stopped = result.is_ok();
                result.err()
            }
        };
        let base = base.or(reenable);
        let arm = match outputs.arm {
            Some(q) => self
                .command_failing
                .note(Link::Arm, self.devices.arm.command_positions(q))
                .err(),
            None => None,
        };
        let drone = match outputs.drone {
            DroneCommand::Idle => None,
            DroneCommand::Hover => self
                .command_failing
                .note(Link::Drone, self.devices.drone.hover())
                .err(),
            DroneCommand::Velocity(v) => self
                .command_failing
                .note(Link::Drone, self.devices.drone.set_velocity(v))
                .err(),
            // Take-off and landing are edges: repeating them would be refused mid-manoeuvre.
            c if c == self.last_drone => None,
            DroneCommand::TakeOff => self
                .command_failing
                .note(Link::Drone, self.devices.drone.takeoff())
                .err(),
            DroneCommand::Land => self
                .command_failing
                .note(Link::Drone, self.devices.drone.land())
                .err(),
        };
        self.last_drone = outputs.drone;
        let force = self.devices.haptic.set_force(outputs.force);
        let haptic = self.command_failing.note(Link::Haptic, force).err();
        for (i, e) in [haptic, base, arm, drone].into_iter().enumerate() {
            if let (Some(slot), Some(kind)) = (errors.get_mut(i), e) {
                *slot = Some(kind);
                if let Some(count) = self.stats.command_errors.get_mut(i) {
                    *count += 1;
                }
            }
        }
        self.command_errors = errors;
    }

    /// Runs cycles at the configured rate until the panel requests a stop or `max_cycles` have
    /// run, then puts every device in hold ([`Runtime::hold_all`]). An E-stop the panel asserts
    /// is acted on by the next cycle to start; one asserted with the stop request gets one
    /// last cycle, so that it is latched and its stop outputs sent before the hold. Deadlines are absolute
    /// (`start + n * period`), so a late cycle does not shift the ones after it; deadlines that
    /// already passed when a cycle ends are skipped (counted in
    /// [`RuntimeStats::skipped_deadlines`]) rather than run back to back.
    pub fn run(&mut self, pacer: &mut impl Pacer, panel: &OperatorPanel, max_cycles: Option<u64>) {
        self.run_observed(pacer, panel, max_cycles, |_| {});
    }

    /// [`Runtime::run`], calling `observe` after every cycle (before waiting for the next
    /// deadline) with the runtime itself: its last outputs, its counters and its devices, for
    /// a status display or a recording. `observe` runs on the control thread; keep it short.
    pub fn run_observed(
        &mut self,
        pacer: &mut impl Pacer,
        panel: &OperatorPanel,
        max_cycles: Option<u64>,
        mut observe: impl FnMut(&mut Self),
    ) {
        let start = self.clock.now();
        let period = self.period.as_nanos().max(1);
        let mut index: u128 = 0;
        let mut cycles: u64 = 0;
        while !panel.stop_requested() && max_cycles.is_none_or(|max| cycles < max) {
            let reset = panel.take_reset();
            self.cycle(panel.estop(), reset);
            observe(self);
            cycles += 1;
            index += 1;
            let elapsed = self.clock.now().saturating_duration_since(start).as_nanos();
            let due = elapsed / period + 1;
            if due > index {
                self.stats.skipped_deadlines += u64::try_from(due - index).unwrap_or(u64::MAX);
                index = due;
            }
            let offset = u64::try_from(index.saturating_mul(period)).unwrap_or(u64::MAX);
            pacer.wait_until(MonoTime::from_nanos(
                start.as_nanos().saturating_add(offset),
            ));
        }
        // An E-stop asserted together with the stop request has not been seen by any cycle:
        // one more cycle latches it, so the base quick-stops rather than only holding.
        if panel.estop() && self.teleop.mode() != Mode::EStop {
            self.cycle(true, false);
            observe(self);
        }
        self.hold_all();
    }

    /// Sends the hold commands directly: zero twist, zero force, hover (if flying). Errors are
    /// counted, never raised: this is the stop path.
    pub fn hold_all(&mut self) {
        let results = [
            self.devices
                .haptic
                .set_force(tandem_hal::Vector3::zeros())
                .is_err(),
            self.devices
                .base
                .set_twist(tandem_hal::Twist2::ZERO)
                .is_err(),
            false,
            matches!(
                self.last_drone,
                DroneCommand::Velocity(_) | DroneCommand::Hover
            ) && self.devices.drone.hover().is_err(),
        ];
        for (count, failed) in self.stats.command_errors.iter_mut().zip(results) {
            *count += u64::from(failed);
        }
        self.last_drone = DroneCommand::Idle;
    }

    /// When the last cycle started, on the runtime's clock: the time it read before the
    /// devices' states (its `now`). For latency and jitter measurements.
    pub fn last_cycle_start(&self) -> Option<MonoTime> {
        self.previous
    }

    /// What the last cycle read from the devices (their states, or the kinds of error), for
    /// displays and recordings that must not read the devices a second time.
    pub fn last_inputs(&self) -> Option<&TeleopInputs> {
        self.inputs.as_ref()
    }

    /// The outputs of the last cycle.
    pub fn last_outputs(&self) -> Option<&TeleopOutputs> {
        self.outputs.as_ref()
    }

    /// The controller.
    pub fn teleop(&self) -> &Teleop {
        &self.teleop
    }

    /// The devices.
    pub fn devices(&self) -> &Devices<H, B, A, D> {
        &self.devices
    }

    /// The devices, mutably (for device tools running beside the loop).
    pub fn devices_mut(&mut self) -> &mut Devices<H, B, A, D> {
        &mut self.devices
    }

    /// The counters.
    pub fn stats(&self) -> &RuntimeStats {
        &self.stats
    }

    /// The clock.
    pub fn clock(&self) -> &C {
        &self.clock
    }
}
