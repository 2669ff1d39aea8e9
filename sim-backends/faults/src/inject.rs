//! Fault-injecting wrappers around the four hal traits, between the controller's runtime and
//! the devices: they corrupt what the controller reads ([`ReadFault`]) and, for the tests that
//! show a check can fail, tamper with what it sends ([`Tamper`]). Faults of the devices
//! themselves (link loss, restarts, drive faults) are applied to the simulated devices by the
//! runner, so the devices feel them too.
//!
//! A [`FaultPlan`] is shared between the runner, which sets each link's active read fault
//! every cycle, and the wrappers. Nothing here allocates per call.

use core::time::Duration;
use std::sync::Arc;

use parking_lot::Mutex;
use tandem_controller::supervisor::Link;
use tandem_hal::{
    ArmState, BaseLimits, BaseState, CameraLimits, DroneState, DroneVelocity, ErrorKind, ErrorType,
    FlyingCamera, HapticDevice, HapticInfo, HapticSample, JointArm, JointLimits, MonoTime,
    OmniBase, Twist2, Vector3,
};

use crate::runner::Tamper;
use crate::schedule::ReadFault;

/// How many past samples a wrapper keeps for [`ReadFault::Delay`], one per read.
pub const HISTORY: usize = 64;

/// How far in the future a [`ReadFault::FutureStamp`] stamps its sample.
const FUTURE: Duration = Duration::from_secs(3600);

/// The value an [`ReadFault::OutOfRange`] writes into a sample (m, rad or m/s by field).
pub const OUT_OF_RANGE: f64 = 1e6;

/// An error of a wrapped device: injected, or the device's own.
#[derive(Debug, thiserror::Error)]
pub enum FaultError<E> {
    /// The wrapper failed the read on purpose ([`ReadFault::Drop`]).
    #[error("{link}: read dropped by fault injection")]
    Dropped {
        /// The link.
        link: Link,
    },
    /// The device's own error.
    #[error(transparent)]
    Device(E),
}

impl<E: tandem_hal::Error> tandem_hal::Error for FaultError<E> {
    fn kind(&self) -> ErrorKind {
        match self {
            FaultError::Dropped { .. } => ErrorKind::Timeout,
            FaultError::Device(e) => e.kind(),
        }
    }
}

#[derive(Debug, Default)]
struct PlanState {
    reads: [Option<ReadFault>; 4],
    tamper: Option<Tamper>,
    now: MonoTime,
}

/// The faults the wrappers apply now; clones share it.
#[derive(Clone, Debug, Default)]
pub struct FaultPlan(Arc<Mutex<PlanState>>);

impl FaultPlan {
    /// A plan with no fault and, if given, one deliberate break of the command path.
    pub fn new(tamper: Option<Tamper>) -> Self {
        FaultPlan(Arc::new(Mutex::new(PlanState {
            tamper,
            ..PlanState::default()
        })))
    }

    /// Sets the read fault of `link` (none: reads pass through).
    pub fn set_read(&self, link: Link, fault: Option<ReadFault>) {
        if let Some(slot) = self.0.lock().reads.get_mut(link.index()) {
            *slot = fault;
        }
    }

    /// Tells the wrappers the cycle's time (for tampering that starts at a time).
    pub fn set_now(&self, now: MonoTime) {
        self.0.lock().now = now;
    }

    fn read(&self, link: Link) -> Option<ReadFault> {
        self.0.lock().reads.get(link.index()).copied().flatten()
    }

    fn tamper(&self) -> (Option<Tamper>, MonoTime) {
        let s = self.0.lock();
        (s.tamper, s.now)
    }
}

/// A sample a read fault can corrupt.
pub trait Sample: Copy {
    /// The sample's stamp.
    fn stamp_mut(&mut self) -> &mut MonoTime;
    /// Writes `value` into one field (a position, a velocity) of the sample.
    fn corrupt(&mut self, value: f64);
}

impl Sample for HapticSample {
    fn stamp_mut(&mut self) -> &mut MonoTime {
        &mut self.stamp
    }
    fn corrupt(&mut self, value: f64) {
        self.pose.translation.vector.x = value;
    }
}

impl Sample for BaseState {
    fn stamp_mut(&mut self) -> &mut MonoTime {
        &mut self.stamp
    }
    fn corrupt(&mut self, value: f64) {
        self.twist.vx = value;
    }
}

impl Sample for ArmState<7> {
    fn stamp_mut(&mut self) -> &mut MonoTime {
        &mut self.stamp
    }
    fn corrupt(&mut self, value: f64) {
        self.measured[3] = value;
    }
}

impl Sample for DroneState {
    fn stamp_mut(&mut self) -> &mut MonoTime {
        &mut self.stamp
    }
    fn corrupt(&mut self, value: f64) {
        self.velocity.x = value;
    }
}

/// A device whose reads go through a [`FaultPlan`]; `S` is the sample type of its trait.
#[derive(Debug)]
pub struct Faulty<T, S> {
    inner: T,
    link: Link,
    plan: FaultPlan,
    history: [Option<S>; HISTORY],
    next: usize,
    active: Option<ReadFault>,
    frozen: Option<S>,
    creep: f64,
}

impl<T, S: Sample> Faulty<T, S> {
    /// Wraps `inner`, the device of `link`, under `plan`.
    pub fn new(inner: T, link: Link, plan: FaultPlan) -> Self {
        Faulty {
            inner,
            link,
            plan,
            history: [None; HISTORY],
            next: 0,
            active: None,
            frozen: None,
            creep: 0.0,
        }
    }

    /// The wrapped device.
    pub fn inner(&self) -> &T {
        &self.inner
    }

    /// The wrapped device, mutably.
    pub fn inner_mut(&mut self) -> &mut T {
        &mut self.inner
    }

    /// The sample `back` reads ago (0: this read's), the oldest kept if there are fewer.
    fn past(&self, back: usize) -> Option<S> {
        let back = back.min(HISTORY - 1);
        (0..=back).rev().find_map(|b| {
            let i = (self.next + HISTORY - 1 - b) % HISTORY;
            self.history.get(i).copied().flatten()
        })
    }

    fn read<E>(&mut self, live: Result<S, E>) -> Result<S, FaultError<E>> {
        let fault = self.plan.read(self.link);
        if fault != self.active {
            self.active = fault;
            self.frozen = None;
        }
        if let Ok(s) = &live {
            if let Some(slot) = self.history.get_mut(self.next) {
                *slot = Some(*s);
            }
            self.next = (self.next + 1) % HISTORY;
        }
        let Some(fault) = fault else {
            return live.map_err(FaultError::Device);
        };
        match fault {
            ReadFault::Drop => Err(FaultError::Dropped { link: self.link }),
            ReadFault::Freeze | ReadFault::FutureStamp => {
                if self.frozen.is_none() {
                    self.frozen = self.past(0).map(|mut s| {
                        if fault == ReadFault::FutureStamp {
                            let stamp = s.stamp_mut();
                            *stamp = stamp.saturating_add(FUTURE);
                        }
                        s
                    });
                }
                self.frozen.ok_or(FaultError::Dropped { link: self.link })
            }
            ReadFault::Delay { cycles } => {
                let back = usize::try_from(cycles).unwrap_or(HISTORY);
                match live {
                    Ok(_) => self
                        .past(back)
                        .ok_or(FaultError::Dropped { link: self.link }),
                    Err(e) => Err(FaultError::Device(e)),
                }
            }
            ReadFault::NotFinite | ReadFault::OutOfRange => {
                let value = if fault == ReadFault::NotFinite {
                    f64::NAN
                } else {
                    OUT_OF_RANGE
                };
                live.map(|mut s| {
                    s.corrupt(value);
                    s
                })
                .map_err(FaultError::Device)
            }
        }
    }
}

impl<T: ErrorType, S> ErrorType for Faulty<T, S> {
    type Error = FaultError<T::Error>;
}

impl<T: HapticDevice> HapticDevice for Faulty<T, HapticSample> {
    fn sample(&mut self) -> Result<HapticSample, Self::Error> {
        let live = self.inner.sample();
        self.read(live)
    }

    fn set_force(&mut self, force: Vector3<f64>) -> Result<(), Self::Error> {
        let force = match self.plan.tamper() {
            (Some(Tamper::NanForce { at }), now) if now >= at => Vector3::new(f64::NAN, 0.0, 0.0),
            _ => force,
        };
        self.inner.set_force(force).map_err(FaultError::Device)
    }

    fn info(&self) -> HapticInfo {
        self.inner.info()
    }
}

impl<T: OmniBase> OmniBase for Faulty<T, BaseState> {
    fn set_twist(&mut self, twist: Twist2) -> Result<(), Self::Error> {
        let twist = match self.plan.tamper() {
            (Some(Tamper::ScaleBaseTwist { factor }), _) => {
                Twist2::new(twist.vx * factor, twist.vy * factor, twist.wz * factor)
            }
            _ => twist,
        };
        self.inner.set_twist(twist).map_err(FaultError::Device)
    }

    fn state(&mut self) -> Result<BaseState, Self::Error> {
        let live = self.inner.state();
        self.read(live)
    }

    fn enable(&mut self) -> Result<(), Self::Error> {
        self.inner.enable().map_err(FaultError::Device)
    }

    fn disable(&mut self) -> Result<(), Self::Error> {
        self.inner.disable().map_err(FaultError::Device)
    }

    fn quick_stop(&mut self) -> Result<(), Self::Error> {
        self.inner.quick_stop().map_err(FaultError::Device)
    }

    fn limits(&self) -> BaseLimits {
        self.inner.limits()
    }
}

impl<T: JointArm<7>> JointArm<7> for Faulty<T, ArmState<7>> {
    fn state(&mut self) -> Result<ArmState<7>, Self::Error> {
        let live = self.inner.state();
        self.read(live)
    }

    fn command_positions(&mut self, mut positions: [f64; 7]) -> Result<(), Self::Error> {
        match self.plan.tamper() {
            (Some(Tamper::ArmJump { at, by }), now) if now >= at => {
                if let Some(q) = positions.first_mut() {
                    *q += by;
                }
            }
            (Some(Tamper::ArmCreep { per_command }), _) => {
                self.creep += per_command;
                if let Some(q) = positions.first_mut() {
                    *q += self.creep;
                }
            }
            _ => {}
        }
        self.inner
            .command_positions(positions)
            .map_err(FaultError::Device)
    }

    fn limits(&self) -> JointLimits<7> {
        self.inner.limits()
    }
}

impl<T: FlyingCamera> FlyingCamera for Faulty<T, DroneState> {
    fn takeoff(&mut self) -> Result<(), Self::Error> {
        self.inner.takeoff().map_err(FaultError::Device)
    }

    fn land(&mut self) -> Result<(), Self::Error> {
        self.inner.land().map_err(FaultError::Device)
    }

    fn hover(&mut self) -> Result<(), Self::Error> {
        if let (Some(Tamper::DroneIgnoresHover), _) = self.plan.tamper() {
            return Ok(());
        }
        self.inner.hover().map_err(FaultError::Device)
    }

    fn emergency(&mut self) -> Result<(), Self::Error> {
        self.inner.emergency().map_err(FaultError::Device)
    }

    fn clear_emergency(&mut self) -> Result<(), Self::Error> {
        self.inner.clear_emergency().map_err(FaultError::Device)
    }

    fn set_velocity(&mut self, velocity: DroneVelocity) -> Result<(), Self::Error> {
        self.inner
            .set_velocity(velocity)
            .map_err(FaultError::Device)
    }

    fn state(&mut self) -> Result<DroneState, Self::Error> {
        let live = self.inner.state();
        self.read(live)
    }

    fn limits(&self) -> CameraLimits {
        self.inner.limits()
    }
}
