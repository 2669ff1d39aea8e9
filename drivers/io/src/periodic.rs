//! What a driver's own worker thread needs to run something every period on the injected
//! clock: the deadlines ([`Schedule`]) and a stop request it can sleep on ([`StopSignal`]).
//!
//! The EtherCAT cycle thread and the CANopen poll thread use both. A late cycle runs at once;
//! cycles missed by a stall (a virtual machine can stall for milliseconds) are skipped, not made up in a
//! burst, and counted.

use core::time::Duration;

use parking_lot::{Condvar, Mutex};

use tandem_hal::MonoTime;

/// The deadlines of a fixed-period loop, on the driver's clock.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Schedule {
    period: Duration,
    next: MonoTime,
}

/// What [`Schedule::after_cycle`] decided.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Pace {
    /// How long to wait before the next cycle (zero: run it at once).
    pub wait: Duration,
    /// Whether a whole period or more had been missed, so the schedule skipped ahead.
    pub skipped: bool,
}

impl Schedule {
    /// A schedule whose first cycle is due at `start`, then every `period`.
    pub fn new(start: MonoTime, period: Duration) -> Self {
        Schedule {
            period,
            next: start,
        }
    }

    /// The period.
    pub fn period(&self) -> Duration {
        self.period
    }

    /// The deadline of the next cycle.
    pub fn next(&self) -> MonoTime {
        self.next
    }

    /// Call after each cycle, with the clock's `now`: the next deadline is one period after the
    /// last, or `due` when the caller knows better (the DC SYNC0 phase, say). When `now` is a
    /// whole period or more past it, the missed cycles are dropped and the next runs at once.
    pub fn after_cycle(&mut self, now: MonoTime, due: Option<MonoTime>) -> Pace {
        self.next = due.unwrap_or_else(|| self.next.saturating_add(self.period));
        let skipped = now.saturating_duration_since(self.next) >= self.period;
        if skipped {
            self.next = now;
        }
        Pace {
            wait: self.next.saturating_duration_since(now),
            skipped,
        }
    }
}

/// A stop request that a worker thread sleeps on between its cycles: [`stop`](StopSignal::stop)
/// wakes it at once, so stopping never waits out a period.
#[derive(Debug, Default)]
pub struct StopSignal {
    stopped: Mutex<bool>,
    wake: Condvar,
}

impl StopSignal {
    /// Not stopped.
    pub fn new() -> Self {
        StopSignal::default()
    }

    /// Asks the worker to stop, waking it if it sleeps.
    pub fn stop(&self) {
        *self.stopped.lock() = true;
        self.wake.notify_all();
    }

    /// Whether a stop was asked for.
    pub fn is_stopped(&self) -> bool {
        *self.stopped.lock()
    }

    /// Sleeps for `wait` of real time at most, less when a stop comes; returns whether a stop
    /// was asked for. The sleep is the worker's timer: deadlines come from the injected clock
    /// through [`Schedule`], only the waiting is real.
    pub fn sleep(&self, wait: Duration) -> bool {
        let mut stopped = self.stopped.lock();
        if !*stopped && !wait.is_zero() {
            let _ = self.wake.wait_for(&mut stopped, wait);
        }
        *stopped
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    fn at(ms: u64) -> MonoTime {
        MonoTime::from_nanos(ms * 1_000_000)
    }

    #[test]
    fn cycles_keep_their_period_and_a_stall_skips_ahead() {
        let mut s = Schedule::new(at(0), MS);
        // A cycle that took 0.3 ms waits out the rest of its period.
        let pace = s.after_cycle(MonoTime::from_nanos(300_000), None);
        assert_eq!(
            pace,
            Pace {
                wait: Duration::from_micros(700),
                skipped: false
            }
        );
        assert_eq!(s.next(), at(1));
        // Late by less than a period: run at once, the grid is kept.
        let pace = s.after_cycle(MonoTime::from_nanos(2_500_000), None);
        assert_eq!(
            pace,
            Pace {
                wait: Duration::ZERO,
                skipped: false
            }
        );
        assert_eq!(s.next(), at(2));
        // A stall of several periods: skip to now instead of bursting.
        let pace = s.after_cycle(at(9), None);
        assert_eq!(
            pace,
            Pace {
                wait: Duration::ZERO,
                skipped: true
            }
        );
        assert_eq!(s.next(), at(9));
        assert_eq!(s.after_cycle(at(9), None).wait, MS);
    }

    #[test]
    fn a_known_deadline_replaces_the_period() {
        let mut s = Schedule::new(at(0), MS);
        let pace = s.after_cycle(at(0), Some(MonoTime::from_nanos(1_500_000)));
        assert_eq!(pace.wait, Duration::from_micros(1500));
        assert_eq!(s.next(), MonoTime::from_nanos(1_500_000));
        assert_eq!(s.period(), MS);
    }

    #[test]
    fn a_stop_ends_the_sleep_and_stays() {
        let signal = StopSignal::new();
        assert!(!signal.is_stopped());
        assert!(!signal.sleep(Duration::ZERO));
        signal.stop();
        assert!(signal.is_stopped());
        // Already stopped: no wait at all, however long the sleep asked for.
        assert!(signal.sleep(Duration::from_secs(3600)));
    }

    #[test]
    fn a_stop_wakes_a_sleeping_worker() {
        let signal = std::sync::Arc::new(StopSignal::new());
        let worker = {
            let signal = std::sync::Arc::clone(&signal);
            std::thread::spawn(move || signal.sleep(Duration::from_secs(60)))
        };
        signal.stop();
        // Whether the stop came before or during the sleep, the worker sees it (a lost wake-up
        // would make it sleep the whole minute and then report no stop).
        assert!(worker.join().unwrap_or(false));
    }
}
