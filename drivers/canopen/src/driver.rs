//! The driver: the [`Session`] on a [`CanBus`] with an injected clock, as an [`OmniBase`].

use core::time::Duration;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use parking_lot::Mutex;
use tandem_hal::{
    BaseLimits, BaseState, Clock, ErrorType, MonoTime, MonotonicClock, OmniBase, Twist2,
};
use tandem_io::Worker;
use tandem_io::periodic::{Schedule, StopSignal};

use crate::bus::CanBus;
use crate::config::CanOpenBaseConfig;
use crate::error::CanOpenError;
use crate::frame::CanFrame;
use crate::master::{DriveInfo, MasterStats, Session};
use crate::sdo::{SdoError, SdoOutcome};

/// Frames one [`pump`](CanOpenBase::pump) reads at most; the rest wait for the next pump (a
/// babbling node must not stall the caller's loop, nor the SYNC, RPDOs and heartbeat it sends).
pub const MAX_FRAMES_PER_PUMP: usize = 128;

/// The CANopen omni base: one CiA 402 drive per wheel on a CAN bus.
///
/// Nothing happens between calls of [`pump`](CanOpenBase::pump): it reads every waiting
/// frame, then runs the [`Session`] at the clock's time (configuration, timeouts, and every
/// `sync_period` the RPDOs and the SYNC). Call it at least every `sync_period` (10 ms by
/// default) from the control loop. The [`OmniBase`] calls only record what to send; they
/// never block and do no I/O. Or hand the base to [`spawn`](CanOpenBase::spawn), which pumps
/// it on its own thread.
#[derive(Debug)]
pub struct CanOpenBase<B: CanBus, C: Clock = MonotonicClock> {
    session: Session,
    bus: B,
    clock: C,
    outbox: Vec<CanFrame>,
    bus_error: Option<CanOpenError>,
}

fn bus_error<E: tandem_hal::Error>(operation: &'static str, e: E) -> CanOpenError {
    CanOpenError::Bus {
        operation,
        kind: e.kind(),
        source: Arc::new(e),
    }
}

impl<B: CanBus, C: Clock> CanOpenBase<B, C> {
    /// A base on `bus` with the drives of `config`; the first [`pump`](CanOpenBase::pump)
    /// starts configuring them. Does not wait for the drives.
    ///
    /// # Errors
    /// [`CanOpenError::Config`] for a bad configuration.
    pub fn connect(bus: B, clock: C, config: &CanOpenBaseConfig) -> Result<Self, CanOpenError> {
        Ok(CanOpenBase {
            session: Session::new(config)?,
            bus,
            clock,
            outbox: Vec::with_capacity(64),
            bus_error: None,
        })
    }

    /// Does the pending I/O at the clock's time: receives the waiting frames (at most
    /// [`MAX_FRAMES_PER_PUMP`]), runs the session, sends what it produced. Never blocks; does
    /// not allocate once running.
    ///
    /// # Errors
    /// [`CanOpenError::Bus`] when the transport fails; [`state`](OmniBase::state) reports it
    /// too until a pump succeeds.
    pub fn pump(&mut self) -> Result<(), CanOpenError> {
        let now = self.clock.now();
        let mut failure = None;
        for _ in 0..MAX_FRAMES_PER_PUMP {
            match self.bus.try_recv() {
                Ok(Some(frame)) => {
                    let outbox = &mut self.outbox;
                    self.session.handle(&frame, now, &mut |f| outbox.push(f));
                }
                Ok(None) => break,
                Err(e) => {
                    failure = Some(bus_error("receiving", e));
                    break;
                }
            }
        }
        let outbox = &mut self.outbox;
        self.session.poll(now, &mut |f| outbox.push(f));
        for frame in self.outbox.drain(..) {
            if let Err(e) = self.bus.send(&frame)
                && failure.is_none()
            {
                failure = Some(bus_error("sending", e));
            }
        }
        self.bus_error.clone_from(&failure);
        failure.map_or(Ok(()), Err)
    }

    /// The protocol session (drive states, counters).
    pub fn session(&self) -> &Session {
        &self.session
    }

    /// What the master knows of the drive of `wheel`.
    pub fn drive(&self, wheel: usize) -> Option<DriveInfo> {
        self.session.drive(wheel)
    }

    /// Queues an SDO read from the drive of `wheel` (see [`Session::sdo_upload`]); later pumps
    /// run it and [`take_sdo_result`](CanOpenBase::take_sdo_result) hands out the outcome.
    ///
    /// # Errors
    /// As [`Session::sdo_upload`].
    pub fn sdo_upload(&mut self, wheel: usize, index: u16, sub: u8) -> Result<(), CanOpenError> {
        self.session.sdo_upload(wheel, index, sub)
    }

    /// Queues an SDO write to the drive of `wheel` (see [`Session::sdo_download`]).
    ///
    /// # Errors
    /// As [`Session::sdo_download`].
    pub fn sdo_download(
        &mut self,
        wheel: usize,
        index: u16,
        sub: u8,
        data: &[u8],
    ) -> Result<(), CanOpenError> {
        self.session.sdo_download(wheel, index, sub, data)
    }

    /// The outcome of the user SDO transfer of `wheel`, once it has ended.
    pub fn take_sdo_result(&mut self, wheel: usize) -> Option<Result<SdoOutcome, SdoError>> {
        self.session.take_sdo_result(wheel)
    }

    /// The master's counters.
    pub fn stats(&self) -> MasterStats {
        self.session.stats()
    }

    /// When the next SYNC is due, on the driver's clock.
    pub fn next_sync(&self) -> Option<MonoTime> {
        self.session.next_sync()
    }

    /// The bus.
    pub fn bus(&self) -> &B {
        &self.bus
    }

    /// The bus, mutable.
    pub fn bus_mut(&mut self) -> &mut B {
        &mut self.bus
    }

    /// The driver's clock.
    pub fn clock(&self) -> &C {
        &self.clock
    }
}

impl<B, C> CanOpenBase<B, C>
where
    B: CanBus + Send + 'static,
    C: Clock + Send + 'static,
{
    /// Hands the base to its own thread, which runs [`pump`](CanOpenBase::pump) every
    /// `pump_period` on the injected clock (a late pump runs at once; pumps missed by a stall
    /// are skipped, not made up). Keep `pump_period` well under `sync_period` (1 ms is a good
    /// choice): received frames wait up to one period. The handle is the [`OmniBase`].
    ///
    /// # Errors
    /// [`CanOpenError::Stopped`] when the thread cannot start or `pump_period` is zero.
    pub fn spawn(self, pump_period: Duration) -> Result<CanOpenBaseHandle<B, C>, CanOpenError> {
        if pump_period.is_zero() {
            return Err(CanOpenError::Stopped {
                reason: "the pump period is zero".to_string(),
            });
        }
        let limits = self.session.limits();
        let shared = Arc::new(Pumped {
            base: Mutex::new(self),
            overruns: AtomicU64::new(0),
        });
        let worker = Worker::spawn("canopen-pump", shared, move |shared, stop| {
            run_pumps(&shared.base, pump_period, stop, &shared.overruns);
        })
        .map_err(|e| CanOpenError::Stopped {
            reason: format!("cannot start the pump thread: {e}"),
        })?;
        Ok(CanOpenBaseHandle { worker, limits })
    }
}

/// What the pump thread shares with the handle.
#[derive(Debug)]
struct Pumped<B: CanBus, C: Clock> {
    base: Mutex<CanOpenBase<B, C>>,
    overruns: AtomicU64,
}

fn run_pumps<B: CanBus, C: Clock>(
    base: &Mutex<CanOpenBase<B, C>>,
    period: Duration,
    stop: &StopSignal,
    overruns: &AtomicU64,
) {
    let mut schedule = Schedule::new(base.lock().clock.now(), period);
    loop {
        let now = {
            let mut base = base.lock();
            // Errors are in the state: state() reports a failed bus until a pump succeeds.
            let _ = base.pump();
            base.clock.now()
        };
        let pace = schedule.after_cycle(now, None);
        if pace.skipped {
            overruns.fetch_add(1, Ordering::Relaxed);
        }
        if stop.sleep(pace.wait) {
            return;
        }
    }
}

/// The base pumped on its own thread (from [`CanOpenBase::spawn`]): the [`OmniBase`] calls
/// take the base's lock for as long as a [`CanOpenBase`] call takes (they do no I/O).
/// Dropping it stops the thread.
#[derive(Debug)]
pub struct CanOpenBaseHandle<B: CanBus, C: Clock> {
    worker: Worker<Pumped<B, C>>,
    limits: BaseLimits,
}

impl<B: CanBus, C: Clock> CanOpenBaseHandle<B, C> {
    /// Runs `f` on the base between two pumps (SDO access, the master's view, the bus).
    pub fn with<R>(&self, f: impl FnOnce(&mut CanOpenBase<B, C>) -> R) -> R {
        f(&mut self.worker.shared().base.lock())
    }

    /// The master's counters.
    pub fn stats(&self) -> MasterStats {
        self.worker.shared().base.lock().stats()
    }

    /// Pumps the thread skipped because it woke a whole period late (VM or scheduler stalls).
    pub fn overruns(&self) -> u64 {
        self.worker.shared().overruns.load(Ordering::Relaxed)
    }

    /// Stops the pump thread, waits for it, and gives the base back.
    pub fn stop(self) -> Option<CanOpenBase<B, C>> {
        Arc::into_inner(self.worker.into_shared()).map(|pumped| pumped.base.into_inner())
    }
}

impl<B: CanBus, C: Clock> ErrorType for CanOpenBaseHandle<B, C> {
    type Error = CanOpenError;
}

impl<B: CanBus, C: Clock> OmniBase for CanOpenBaseHandle<B, C> {
    fn set_twist(&mut self, twist: Twist2) -> Result<(), CanOpenError> {
        self.worker.shared().base.lock().set_twist(twist)
    }

    fn state(&mut self) -> Result<BaseState, CanOpenError> {
        self.worker.shared().base.lock().state()
    }

    fn enable(&mut self) -> Result<(), CanOpenError> {
        self.worker.shared().base.lock().enable()
    }

    fn disable(&mut self) -> Result<(), CanOpenError> {
        self.worker.shared().base.lock().disable()
    }

    fn quick_stop(&mut self) -> Result<(), CanOpenError> {
        self.worker.shared().base.lock().quick_stop()
    }

    fn limits(&self) -> BaseLimits {
        self.limits
    }
}

impl<B: CanBus, C: Clock> ErrorType for CanOpenBase<B, C> {
    type Error = CanOpenError;
}

impl<B: CanBus, C: Clock> OmniBase for CanOpenBase<B, C> {
    fn set_twist(&mut self, twist: Twist2) -> Result<(), CanOpenError> {
        self.session.set_twist(twist)
    }

    fn state(&mut self) -> Result<BaseState, CanOpenError> {
        if let Some(e) = &self.bus_error {
            return Err(e.clone());
        }
        self.session.state()
    }

    fn enable(&mut self) -> Result<(), CanOpenError> {
        self.session.enable()
    }

    fn disable(&mut self) -> Result<(), CanOpenError> {
        let now = self.clock.now();
        self.session.disable(now)
    }

    fn quick_stop(&mut self) -> Result<(), CanOpenError> {
        self.session.quick_stop()
    }

    fn limits(&self) -> BaseLimits {
        self.session.limits()
    }
}
