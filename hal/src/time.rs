//! Time, injected: drivers, the controller and simulated devices read a [`Clock`]
//! they are given and never the system time.

use core::fmt;
use core::ops::{Add, AddAssign, Sub};
use core::time::Duration;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

/// A point on a monotonic time line, in nanoseconds since the epoch of the [`Clock`] that
/// produced it. Two `MonoTime`s compare meaningfully only when they come from the same clock.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct MonoTime(u64);

impl MonoTime {
    /// The clock's epoch.
    pub const ZERO: MonoTime = MonoTime(0);

    /// A time `nanos` nanoseconds after the epoch.
    pub const fn from_nanos(nanos: u64) -> Self {
        MonoTime(nanos)
    }

    /// A time `secs` seconds after the epoch; negative or non-finite input gives the epoch and
    /// values beyond about 584 years saturate.
    pub fn from_secs_f64(secs: f64) -> Self {
        if secs.is_finite() && secs > 0.0 {
            // `as` saturates for out-of-range floats, which is the documented behaviour.
            MonoTime((secs * 1e9) as u64)
        } else {
            MonoTime::ZERO
        }
    }

    /// Nanoseconds since the epoch.
    pub const fn as_nanos(self) -> u64 {
        self.0
    }

    /// Seconds since the epoch.
    pub fn as_secs_f64(self) -> f64 {
        self.0 as f64 * 1e-9
    }

    /// The time elapsed since `earlier`, or `None` when `earlier` is later than `self`.
    pub fn checked_duration_since(self, earlier: MonoTime) -> Option<Duration> {
        self.0.checked_sub(earlier.0).map(Duration::from_nanos)
    }

    /// The time elapsed since `earlier`, or zero when `earlier` is later than `self`.
    pub fn saturating_duration_since(self, earlier: MonoTime) -> Duration {
        Duration::from_nanos(self.0.saturating_sub(earlier.0))
    }

    /// `self + d`, saturating at the end of the time line.
    pub fn saturating_add(self, d: Duration) -> MonoTime {
        MonoTime(self.0.saturating_add(duration_nanos(d)))
    }
}

fn duration_nanos(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

impl Add<Duration> for MonoTime {
    type Output = MonoTime;
    /// Saturating, never overflowing.
    fn add(self, rhs: Duration) -> MonoTime {
        self.saturating_add(rhs)
    }
}

impl AddAssign<Duration> for MonoTime {
    fn add_assign(&mut self, rhs: Duration) {
        *self = self.saturating_add(rhs);
    }
}

impl Sub for MonoTime {
    type Output = Duration;
    /// Saturating: zero when `rhs` is later than `self`.
    fn sub(self, rhs: MonoTime) -> Duration {
        self.saturating_duration_since(rhs)
    }
}

impl fmt::Display for MonoTime {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:.6} s", self.as_secs_f64())
    }
}

/// A source of monotonic time.
///
/// # For implementors
/// `now` must never go backwards and must be cheap (it is read several times per control
/// cycle).
///
/// # For users
/// ```
/// use core::time::Duration;
/// use tandem_hal::{Clock, ManualClock};
///
/// fn deadline_passed(clock: &impl Clock, since: tandem_hal::MonoTime) -> bool {
///     clock.now() - since > Duration::from_millis(50)
/// }
/// let clock = ManualClock::new();
/// let start = clock.now();
/// clock.advance(Duration::from_millis(60));
/// assert!(deadline_passed(&clock, start));
/// ```
pub trait Clock: Send + Sync {
    /// The current time.
    fn now(&self) -> MonoTime;
}

impl<C: Clock + ?Sized> Clock for &C {
    fn now(&self) -> MonoTime {
        (**self).now()
    }
}

impl<C: Clock + ?Sized> Clock for Arc<C> {
    fn now(&self) -> MonoTime {
        (**self).now()
    }
}

impl<C: Clock + ?Sized> Clock for Box<C> {
    fn now(&self) -> MonoTime {
        (**self).now()
    }
}

/// The hardware clock: the operating system's monotonic clock, with its epoch at construction.
#[derive(Clone, Copy, Debug)]
pub struct MonotonicClock {
    epoch: Instant,
}

impl MonotonicClock {
    /// A clock whose epoch is now.
    #[allow(clippy::disallowed_methods)] // The one place that reads the system clock (R7).
    pub fn new() -> Self {
        MonotonicClock {
            epoch: Instant::now(),
        }
    }
}

impl Default for MonotonicClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for MonotonicClock {
    #[allow(clippy::disallowed_methods)] // The one place that reads the system clock (R7).
    fn now(&self) -> MonoTime {
        MonoTime(duration_nanos(self.epoch.elapsed()))
    }
}

/// A clock that moves only when told to: for simulation and tests.
///
/// Clones share one time line, so a test, a simulated world and the controller can all hold
/// the same clock. It is lock-free (an atomic counter of nanoseconds).
#[derive(Clone, Debug, Default)]
pub struct ManualClock {
    nanos: Arc<AtomicU64>,
}

impl ManualClock {
    /// A clock at its epoch.
    pub fn new() -> Self {
        Self::default()
    }

    /// A clock at `t`.
    pub fn starting_at(t: MonoTime) -> Self {
        let clock = Self::new();
        clock.set(t);
        clock
    }

    /// Moves time forward by `d` (saturating at the end of the time line).
    pub fn advance(&self, d: Duration) {
        let step = duration_nanos(d);
        // fetch_update with a closure that always returns Some cannot fail.
        let _ = self
            .nanos
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |n| {
                Some(n.saturating_add(step))
            });
    }

    /// Sets the time to `t`, if `t` is not earlier than now: a monotonic clock never goes back.
    /// Returns whether the time was set.
    pub fn set(&self, t: MonoTime) -> bool {
        self.nanos.fetch_max(t.0, Ordering::AcqRel) <= t.0
    }
}

impl Clock for ManualClock {
    fn now(&self) -> MonoTime {
        MonoTime(self.nanos.load(Ordering::Acquire))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn manual_clock_is_shared_and_never_goes_back() {
        let a = ManualClock::new();
        let b = a.clone();
        a.advance(Duration::from_millis(3));
        assert_eq!(b.now(), MonoTime::from_nanos(3_000_000));
        assert!(!b.set(MonoTime::from_nanos(1)));
        assert_eq!(a.now().as_nanos(), 3_000_000);
        assert!(b.set(MonoTime::from_nanos(5_000_000)));
        assert_eq!(
            a.now() - MonoTime::from_nanos(1_000_000),
            Duration::from_millis(4)
        );
        a.advance(Duration::MAX);
        assert_eq!(a.now().as_nanos(), u64::MAX);
    }

    #[test]
    fn monotonic_clock_does_not_go_back() {
        let c = MonotonicClock::new();
        let t0 = c.now();
        let t1 = c.now();
        assert!(t1 >= t0);
    }

    #[test]
    fn mono_time_arithmetic_saturates() {
        let t = MonoTime::from_secs_f64(1.5);
        assert_eq!(t.as_nanos(), 1_500_000_000);
        assert_eq!(MonoTime::ZERO - t, Duration::ZERO);
        assert_eq!(t.checked_duration_since(MonoTime::from_secs_f64(2.0)), None);
        assert_eq!(MonoTime::from_secs_f64(f64::NAN), MonoTime::ZERO);
        assert_eq!(MonoTime::from_secs_f64(-1.0), MonoTime::ZERO);
        assert_eq!(t.to_string(), "1.500000 s");
    }
}
