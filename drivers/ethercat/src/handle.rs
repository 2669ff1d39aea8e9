//! The base on its own cycle thread, and the handle that is its [`OmniBase`].

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use parking_lot::Mutex;
use tandem_hal::{BaseLimits, BaseState, Clock, ErrorType, OmniBase, Twist2};
use tandem_io::Worker;
use tandem_io::periodic::{Schedule, StopSignal};

use crate::base::EthercatBase;
use crate::cyclic::{CycleStats, Session};
use crate::error::EthercatError;

impl<C: Clock + 'static> EthercatBase<C> {
    /// Hands the base to its own thread, which runs [`cycle`](EthercatBase::cycle) every
    /// `cycle_period` on the injected clock (a late cycle runs at once; cycles missed by a
    /// stall are skipped, not made up). The handle is the [`OmniBase`].
    ///
    /// # Errors
    /// [`EthercatError::Stopped`] when the thread cannot start.
    pub fn spawn(self) -> Result<EthercatBaseHandle, EthercatError>
    where
        C: Send,
    {
        let limits = self.core.lock().limits();
        let shared = Arc::new(Cycled {
            core: Arc::clone(&self.core),
            overruns: AtomicU64::new(0),
        });
        // The base itself (transport, clock) moves to the thread; the handle shares its session.
        let worker = Worker::spawn("ethercat-cycle", shared, move |shared, stop| {
            run_cycles(self, stop, &shared.overruns);
        })
        .map_err(|e| EthercatError::Stopped {
            reason: format!("cannot start the cycle thread: {e}"),
        })?;
        Ok(EthercatBaseHandle { worker, limits })
    }
}

/// What the cycle thread shares with the handle.
#[derive(Debug)]
struct Cycled {
    core: Arc<Mutex<Session>>,
    overruns: AtomicU64,
}

fn run_cycles<C: Clock>(mut base: EthercatBase<C>, stop: &StopSignal, overruns: &AtomicU64) {
    let mut schedule = Schedule::new(base.clock.now(), base.cycle_period);
    loop {
        let started = base.clock.now();
        // Errors are in the state: the cyclic logic has already reacted to them.
        let _ = base.cycle();
        // With SYNC0, keep the phase the reference clock reports (`docs/protocols/ethercat.md` §2.4).
        let due = base
            .next_cycle_wait
            .map(|wait| started.saturating_add(wait));
        let pace = schedule.after_cycle(base.clock.now(), due);
        if pace.skipped {
            overruns.fetch_add(1, Ordering::Relaxed);
        }
        if stop.sleep(pace.wait) {
            return;
        }
    }
}

/// The base running on its own thread (from [`EthercatBase::spawn`]): the [`OmniBase`]
/// calls only record what the next cycle sends. Dropping it stops the thread.
#[derive(Debug)]
pub struct EthercatBaseHandle {
    worker: Worker<Cycled>,
    limits: BaseLimits,
}

impl EthercatBaseHandle {
    /// The counters of the cyclic exchange.
    pub fn stats(&self) -> CycleStats {
        self.core().stats()
    }

    /// Whether the command went stale: no `set_twist` within `command_timeout` while
    /// enabled, so the base ramped to zero and holds until the next `set_twist`.
    pub fn command_stale(&self) -> bool {
        self.core().command_stale()
    }

    /// Cycles the thread skipped because it woke a whole period late (VM or scheduler stalls).
    pub fn overruns(&self) -> u64 {
        self.worker.shared().overruns.load(Ordering::Relaxed)
    }

    /// Stops the cycle thread and waits for it.
    pub fn stop(mut self) {
        self.worker.stop();
    }

    /// The session the cycle thread runs.
    fn core(&self) -> parking_lot::MutexGuard<'_, Session> {
        self.worker.shared().core.lock()
    }

    /// A cycle thread that ended by itself (or panicked) no longer sends what is recorded.
    fn alive(&self) -> Result<(), EthercatError> {
        if !self.worker.is_finished() {
            Ok(())
        } else {
            Err(EthercatError::Stopped {
                reason: "the cycle thread ended".to_string(),
            })
        }
    }
}

impl ErrorType for EthercatBaseHandle {
    type Error = EthercatError;
}

impl OmniBase for EthercatBaseHandle {
    fn set_twist(&mut self, twist: Twist2) -> Result<(), EthercatError> {
        self.alive()?;
        self.core().set_twist(twist)
    }
    fn state(&mut self) -> Result<BaseState, EthercatError> {
        self.alive()?;
        self.core().state()
    }
    fn enable(&mut self) -> Result<(), EthercatError> {
        self.alive()?;
        self.core().enable()
    }
    fn disable(&mut self) -> Result<(), EthercatError> {
        self.core().disable();
        self.alive()
    }
    fn quick_stop(&mut self) -> Result<(), EthercatError> {
        self.core().quick_stop();
        self.alive()
    }
    fn limits(&self) -> BaseLimits {
        self.limits
    }
}
