//! The simulated world: one manual clock, one seed, every simulated device stepped together.

use core::time::Duration;
use std::sync::Arc;

use parking_lot::Mutex;
use tandem_hal::{Clock, ManualClock, MonoTime};

use crate::noise::Noise;

/// A simulated device's physics, stepped by the world.
pub(crate) trait Model: Send {
    /// Advances the model to `now` (the world has already moved the clock).
    fn step_to(&mut self, now: MonoTime);
}

/// The longest interval a model is integrated over in one go; longer world steps are split so
/// that a coarse caller still sees the same physics as a 1 kHz one.
pub const MAX_SUBSTEP: Duration = Duration::from_millis(10);

/// One deterministic world holding every simulated device.
///
/// Devices are added with `add_*` and returned as handles implementing the `tandem_hal`
/// traits; the world keeps a second handle to step them. [`step`](SimWorld::step) advances the
/// world's [`ManualClock`] and integrates every device to the new time, in the order they
/// were added. Each device draws its noise from its own seeded stream, so a world is the same
/// bit for bit for a seed.
///
/// ```
/// use core::time::Duration;
/// use tandem_hal::{FlyingCamera, FlightState};
/// use tandem_sim::{SimDroneConfig, SimWorld};
///
/// let mut world = SimWorld::new(7);
/// let mut drone = world.add_drone(&SimDroneConfig::default()).unwrap();
/// drone.takeoff().unwrap();
/// world.run_for(Duration::from_secs(5), Duration::from_millis(1));
/// assert_eq!(drone.state().unwrap().flight, FlightState::Hovering);
/// ```
pub struct SimWorld {
    clock: ManualClock,
    seed: u64,
    models: Vec<Arc<Mutex<dyn Model>>>,
}

impl core::fmt::Debug for SimWorld {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("SimWorld")
            .field("now", &self.clock.now())
            .field("seed", &self.seed)
            .field("devices", &self.models.len())
            .finish()
    }
}

impl SimWorld {
    /// An empty world on a new manual clock at its epoch.
    pub fn new(seed: u64) -> Self {
        Self::with_clock(seed, ManualClock::new())
    }

    /// An empty world on `clock` (shared with the controller and the test).
    pub fn with_clock(seed: u64, clock: ManualClock) -> Self {
        SimWorld {
            clock,
            seed,
            models: Vec::new(),
        }
    }

    /// The world's clock; clones share its time line.
    pub fn clock(&self) -> &ManualClock {
        &self.clock
    }

    /// The world's time.
    pub fn now(&self) -> MonoTime {
        self.clock.now()
    }

    /// The seed.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// How many devices the world steps.
    pub fn device_count(&self) -> usize {
        self.models.len()
    }

    /// Advances the clock by `dt` and integrates every device to the new time (in sub-steps
    /// of at most [`MAX_SUBSTEP`]). Does not allocate.
    pub fn step(&mut self, dt: Duration) {
        let mut remaining = dt;
        while !remaining.is_zero() {
            let sub = remaining.min(MAX_SUBSTEP);
            remaining -= sub;
            self.clock.advance(sub);
            let now = self.clock.now();
            for model in &self.models {
                model.lock().step_to(now);
            }
        }
    }

    /// Steps the world `total` of time in steps of `dt` (the last step shortened to land on
    /// `total` exactly). A zero `dt` does nothing.
    pub fn run_for(&mut self, total: Duration, dt: Duration) {
        if dt.is_zero() {
            return;
        }
        let mut remaining = total;
        while !remaining.is_zero() {
            let d = remaining.min(dt);
            self.step(d);
            remaining -= d;
        }
    }

    /// Registers a model to be stepped from now on, after the models added before it.
    pub(crate) fn register<M: Model + 'static>(&mut self, model: &Arc<Mutex<M>>) {
        let erased: Arc<Mutex<dyn Model>> = model.clone();
        self.models.push(erased);
    }

    /// The noise stream for the next device to be added.
    pub(crate) fn next_noise(&self) -> Noise {
        Noise::new(self.seed, self.models.len() as u64)
    }
}

/// Fault injection shared by every simulated device: sever the link, or freeze its data.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SimLink {
    /// Every call fails with `ErrorKind::Disconnected`.
    pub disconnected: bool,
    /// The device keeps moving but its published state stops updating (stale stamps), as when
    /// a driver's I/O thread stalls: for testing watchdogs.
    pub frozen: bool,
}

impl SimLink {
    /// `Disconnected` for `device` while the link is severed.
    pub(crate) fn check(&self, device: &'static str) -> Result<(), crate::SimError> {
        if self.disconnected {
            Err(crate::SimError::Disconnected { device })
        } else {
            Ok(())
        }
    }
}

/// Seconds from `earlier` to `later` (0 when `later` is not later).
pub(crate) fn seconds_between(earlier: MonoTime, later: MonoTime) -> f64 {
    later.saturating_duration_since(earlier).as_secs_f64()
}
