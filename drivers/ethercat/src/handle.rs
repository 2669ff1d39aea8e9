//! The base on its own cycle thread, and the handle that is its [`OmniBase`].

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;

use parking_lot::Mutex;
use tandem_hal::{BaseLimits, BaseState, Clock, ErrorType, OmniBase, Twist2};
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
        let core = Arc::clone(&self.core);
        let limits = core.lock().limits();
        let stop = Arc::new(StopSignal::new());
        let overruns = Arc::new(AtomicU64::new(0));
        let running = Arc::new(AtomicBool::new(true));
        let thread = {
            let stop = Arc::clone(&stop);
            let overruns = Arc::clone(&overruns);
            let running = Arc::clone(&running);
            std::thread::Builder::new()
                .name("ethercat-cycle".to_string())
                .spawn(move || {
                    run_cycles(self, &stop, &overruns);
                    running.store(false, Ordering::Release);
                })
                .map_err(|e| EthercatError::Stopped {
                    reason: format!("cannot start the cycle thread: {e}"),
                })?
        };
        Ok(EthercatBaseHandle {
            core,
            limits,
            stop,
            overruns,
            running,
            thread: Some(thread),
        })
    }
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
    core: Arc<Mutex<Session>>,
    limits: BaseLimits,
    stop: Arc<StopSignal>,
    overruns: Arc<AtomicU64>,
    running: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl EthercatBaseHandle {
    /// The counters of the cyclic exchange.
    pub fn stats(&self) -> CycleStats {
        self.core.lock().stats()
    }

    /// Cycles the thread skipped because it woke a whole period late (VM or scheduler stalls).
    pub fn overruns(&self) -> u64 {
        self.overruns.load(Ordering::Relaxed)
    }

    /// Stops the cycle thread and waits for it.
    pub fn stop(mut self) {
        self.halt();
    }

    fn halt(&mut self) {
        self.stop.stop();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }

    fn alive(&self) -> Result<(), EthercatError> {
        if self.running.load(Ordering::Acquire) {
            Ok(())
        } else {
            Err(EthercatError::Stopped {
                reason: "the cycle thread ended".to_string(),
            })
        }
    }
}

impl Drop for EthercatBaseHandle {
    fn drop(&mut self) {
        self.halt();
    }
}

impl ErrorType for EthercatBaseHandle {
    type Error = EthercatError;
}

impl OmniBase for EthercatBaseHandle {
    fn set_twist(&mut self, twist: Twist2) -> Result<(), EthercatError> {
        self.alive()?;
        self.core.lock().set_twist(twist)
    }
    fn state(&mut self) -> Result<BaseState, EthercatError> {
        self.alive()?;
        self.core.lock().state()
    }
    fn enable(&mut self) -> Result<(), EthercatError> {
        self.alive()?;
        self.core.lock().enable()
    }
    fn disable(&mut self) -> Result<(), EthercatError> {
        self.core.lock().disable();
        self.alive()
    }
    fn quick_stop(&mut self) -> Result<(), EthercatError> {
        self.core.lock().quick_stop();
        self.alive()
    }
    fn limits(&self) -> BaseLimits {
        self.limits
    }
}
