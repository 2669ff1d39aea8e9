//! The checker: [`Checked`] wraps each simulated device, on the actuator side of the fault
//! injection, and checks every command that reaches it against the device's limits as it
//! passes; the runner adds the checks that need ground truth over time (the base stops, the
//! arm holds, the drone hovers, the system recovers). The first violation is kept, with the
//! control cycle it happened in.

use std::sync::Arc;

use parking_lot::Mutex;
use serde::{Deserialize, Serialize};
use tandem_controller::supervisor::Link;
use tandem_hal::{
    ArmState, BaseLimits, BaseState, CameraLimits, Clock, DroneState, DroneVelocity, ErrorType,
    FlyingCamera, HapticDevice, HapticInfo, HapticSample, JointArm, JointLimits, ManualClock,
    MonoTime, OmniBase, Twist2, Vector3,
};

/// Relative slack on a limit, for the rounding of a value computed to land on it.
const SLACK: f64 = 1e-9;

/// Which invariant a violation breaks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Check {
    /// A command with a NaN or infinite value reached a device.
    NonFiniteCommand,
    /// A base twist beyond the base's limits reached it.
    BaseLimit,
    /// Arm positions outside the joint limits reached the arm.
    ArmLimit,
    /// Arm positions further from the arm's target than its joint speed allows since the
    /// previous command.
    ArmStep,
    /// A drone velocity beyond the camera's limits reached it.
    DroneLimit,
    /// A force beyond the haptic device's maximum reached it.
    ForceLimit,
    /// The controller's outputs were not finite.
    NonFiniteOutput,
    /// The base did not brake to a stop after losing its command source or its link.
    BaseDidNotStop,
    /// The arm's commands still moved a cycle after its watchdog.
    ArmDidNotHold,
    /// The drone was still told to fly after its watchdog.
    DroneDidNotHover,
    /// After the faults cleared and a reset, the system did not engage and track again.
    NoRecovery,
    /// The runtime's clock and the world's disagree.
    ClockDrift,
}

/// A broken invariant: which, when, and the values that show it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Violation {
    /// The invariant.
    pub check: Check,
    /// The control cycle of the schedule it was seen in.
    pub cycle: u64,
    /// The world's time then, s.
    pub time: f64,
    /// The values.
    pub detail: String,
}

impl core::fmt::Display for Violation {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "{:?} at cycle {} (t = {:.3} s): {}",
            self.check, self.cycle, self.time, self.detail
        )
    }
}

/// What the checked devices have seen, shared by them and the runner.
#[derive(Debug, Default)]
pub struct Seen {
    /// The first violation.
    pub violation: Option<Violation>,
    /// The last arm command that reached the arm, and when.
    pub arm_last: Option<(MonoTime, [f64; 7])>,
    /// The last drone command that reached the drone was a non-zero velocity.
    pub drone_moving: bool,
    period: f64,
}

/// The shared log of the checked devices; clones share it.
#[derive(Clone, Debug)]
pub struct CheckLog(Arc<Mutex<Seen>>);

impl CheckLog {
    /// A log for a rig cycling every `period` seconds.
    pub fn new(period: f64) -> Self {
        CheckLog(Arc::new(Mutex::new(Seen {
            period,
            ..Seen::default()
        })))
    }

    /// Runs `f` on what has been seen.
    pub fn with<R>(&self, f: impl FnOnce(&mut Seen) -> R) -> R {
        f(&mut self.0.lock())
    }

    /// Records a violation at `now` unless one was recorded before.
    pub fn violate(&self, now: MonoTime, check: Check, detail: impl FnOnce() -> String) {
        let mut seen = self.0.lock();
        if seen.violation.is_none() {
            let time = now.as_secs_f64();
            seen.violation = Some(Violation {
                check,
                cycle: cycle_of(time, seen.period),
                time,
                detail: detail(),
            });
        }
    }
}

/// The schedule's control cycle at world time `time` (s): the world steps once before cycle 0
/// runs, so cycle `k` runs at `(k + 1)` periods.
pub(crate) fn cycle_of(time: f64, period: f64) -> u64 {
    if period > 0.0 {
        ((time / period).round() as u64).saturating_sub(1)
    } else {
        0
    }
}

/// A simulated device with every command that reaches it checked.
#[derive(Debug)]
pub struct Checked<T> {
    inner: T,
    log: CheckLog,
    clock: ManualClock,
}

impl<T> Checked<T> {
    /// Wraps `inner`, logging to `log` at the times of `clock` (the world's).
    pub fn new(inner: T, log: CheckLog, clock: ManualClock) -> Self {
        Checked { inner, log, clock }
    }

    fn violate(&self, check: Check, detail: impl FnOnce() -> String) {
        self.log.violate(self.clock.now(), check, detail);
    }
}

impl<T: ErrorType> ErrorType for Checked<T> {
    type Error = T::Error;
}

fn within(value: f64, max: f64) -> bool {
    value <= max * (1.0 + SLACK) + SLACK
}

impl<T: HapticDevice> HapticDevice for Checked<T> {
    fn sample(&mut self) -> Result<HapticSample, Self::Error> {
        self.inner.sample()
    }

    fn set_force(&mut self, force: Vector3<f64>) -> Result<(), Self::Error> {
        let max = self.inner.info().max_force;
        if !force.iter().all(|v| v.is_finite()) {
            self.violate(Check::NonFiniteCommand, || {
                format!("{} force {force:?} N", Link::Haptic)
            });
        } else if !within(force.norm(), max) {
            self.violate(Check::ForceLimit, || {
                format!("|force| {:.6} N beyond {max} N", force.norm())
            });
        }
        self.inner.set_force(force)
    }

    fn info(&self) -> HapticInfo {
        self.inner.info()
    }
}

impl<T: OmniBase> OmniBase for Checked<T> {
    fn set_twist(&mut self, twist: Twist2) -> Result<(), Self::Error> {
        let limits = self.inner.limits();
        if !twist.is_finite() {
            self.violate(Check::NonFiniteCommand, || format!("base twist {twist:?}"));
        } else if !within(twist.linear_speed(), limits.max_linear_speed)
            || !within(twist.wz.abs(), limits.max_angular_speed)
        {
            self.violate(Check::BaseLimit, || {
                format!("twist {twist:?} beyond {limits:?}")
            });
        }
        self.inner.set_twist(twist)
    }

    fn state(&mut self) -> Result<BaseState, Self::Error> {
        self.inner.state()
    }

    fn enable(&mut self) -> Result<(), Self::Error> {
        self.inner.enable()
    }

    fn disable(&mut self) -> Result<(), Self::Error> {
        self.inner.disable()
    }

    fn quick_stop(&mut self) -> Result<(), Self::Error> {
        self.inner.quick_stop()
    }

    fn limits(&self) -> BaseLimits {
        self.inner.limits()
    }
}

impl<T: JointArm<7>> JointArm<7> for Checked<T> {
    fn state(&mut self) -> Result<ArmState<7>, Self::Error> {
        self.inner.state()
    }

    fn command_positions(&mut self, positions: [f64; 7]) -> Result<(), Self::Error> {
        let limits = self.inner.limits();
        let now = self.clock.now();
        // The arm's own target now: what the step is measured from (it is where the arm's
        // controller is taking the arm, whoever set it).
        let target = self.inner.state().ok().map(|s| s.commanded);
        let last = self.log.with(|s| s.arm_last);
        let elapsed = last.map_or(0.0, |(t, _)| now.saturating_duration_since(t).as_secs_f64());
        let period = self.log.with(|s| s.period);
        if positions.iter().any(|q| !q.is_finite()) {
            self.violate(Check::NonFiniteCommand, || {
                format!("arm positions {positions:?}")
            });
        } else if let Some(i) = (0..7).find(|&i| {
            let (lo, hi) = limits.bounds(i);
            positions
                .get(i)
                .is_some_and(|q| *q < lo - SLACK || *q > hi + SLACK)
        }) {
            self.violate(Check::ArmLimit, || {
                format!(
                    "joint A{} at {positions:?} outside {:?}",
                    i + 1,
                    limits.bounds(i)
                )
            });
        } else if let Some(target) = target {
            let dt = elapsed.max(period);
            for (i, (q, t)) in positions.iter().zip(target).enumerate() {
                let vmax = limits.max_velocity.get(i).copied().unwrap_or(0.0);
                if !within((q - t).abs(), vmax * dt) {
                    self.violate(Check::ArmStep, || {
                        format!(
                            "joint A{} steps {:.6} rad from the arm's target in {dt:.4} s (limit {:.3} rad/s)",
                            i + 1,
                            (q - t).abs(),
                            vmax
                        )
                    });
                    break;
                }
            }
        }
        let result = self.inner.command_positions(positions);
        if result.is_ok() {
            self.log.with(|s| s.arm_last = Some((now, positions)));
        }
        result
    }

    fn limits(&self) -> JointLimits<7> {
        self.inner.limits()
    }
}

impl<T: FlyingCamera> FlyingCamera for Checked<T> {
    fn takeoff(&mut self) -> Result<(), Self::Error> {
        self.inner.takeoff()
    }

    fn land(&mut self) -> Result<(), Self::Error> {
        self.log.with(|s| s.drone_moving = false);
        self.inner.land()
    }

    fn hover(&mut self) -> Result<(), Self::Error> {
        let result = self.inner.hover();
        if result.is_ok() {
            self.log.with(|s| s.drone_moving = false);
        }
        result
    }

    fn emergency(&mut self) -> Result<(), Self::Error> {
        self.inner.emergency()
    }

    fn clear_emergency(&mut self) -> Result<(), Self::Error> {
        self.inner.clear_emergency()
    }

    fn set_velocity(&mut self, velocity: DroneVelocity) -> Result<(), Self::Error> {
        let limits = self.inner.limits();
        let v = velocity;
        if ![v.vx, v.vy, v.vz, v.yaw_rate].iter().all(|c| c.is_finite()) {
            self.violate(Check::NonFiniteCommand, || format!("drone velocity {v:?}"));
        } else if !within(v.horizontal_speed(), limits.max_horizontal_speed)
            || !within(v.vz.abs(), limits.max_vertical_speed)
            || !within(v.yaw_rate.abs(), limits.max_yaw_rate)
        {
            self.violate(Check::DroneLimit, || {
                format!("velocity {v:?} beyond {limits:?}")
            });
        }
        let result = self.inner.set_velocity(velocity);
        if result.is_ok() {
            self.log.with(|s| s.drone_moving = !velocity.is_zero());
        }
        result
    }

    fn state(&mut self) -> Result<DroneState, Self::Error> {
        self.inner.state()
    }

    fn limits(&self) -> CameraLimits {
        self.inner.limits()
    }
}
