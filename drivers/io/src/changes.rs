//! [`ChangeLog`]: when a value last changed, and the times of the changes before, kept in a
//! fixed ring (no allocation), for latency measurements against an emulator (which EtherCAT
//! frame or FRI command first carried a new value, on the clock the emulator runs on).

use tandem_hal::MonoTime;

/// How many change times a [`ChangeLog`] keeps.
pub const CHANGE_LOG_LEN: usize = 32;

/// The times of the latest [`CHANGE_LOG_LEN`] changes of a value, and how many there were,
/// on the clock of whoever records them. Copy, no allocation: it can be read under a lock and
/// copied out in a control cycle.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ChangeLog {
    times: [MonoTime; CHANGE_LOG_LEN],
    count: u64,
}

impl Default for ChangeLog {
    fn default() -> Self {
        Self::new()
    }
}

impl ChangeLog {
    /// No change yet.
    pub const fn new() -> Self {
        ChangeLog {
            times: [MonoTime::ZERO; CHANGE_LOG_LEN],
            count: 0,
        }
    }

    /// A change at `at` (times are expected in order; one earlier than the last is kept as
    /// given).
    pub fn record(&mut self, at: MonoTime) {
        let slot = (self.count % CHANGE_LOG_LEN as u64) as usize;
        if let Some(t) = self.times.get_mut(slot) {
            *t = at;
        }
        self.count += 1;
    }

    /// How many changes were recorded.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Change `n` (0 = the first ever recorded), while it is among the last
    /// [`CHANGE_LOG_LEN`].
    pub fn get(&self, n: u64) -> Option<MonoTime> {
        if n >= self.count || self.count - n > CHANGE_LOG_LEN as u64 {
            return None;
        }
        self.times
            .get((n % CHANGE_LOG_LEN as u64) as usize)
            .copied()
    }

    /// When the value last changed.
    pub fn last(&self) -> Option<MonoTime> {
        self.count.checked_sub(1).and_then(|n| self.get(n))
    }

    /// The first change at or after `t`. `None` when there is none, or when the oldest change
    /// kept is already after `t` and older ones were overwritten (the first one may be lost).
    pub fn first_at_or_after(&self, t: MonoTime) -> Option<MonoTime> {
        let oldest = self.count.saturating_sub(CHANGE_LOG_LEN as u64);
        let (n, at) = (oldest..self.count)
            .filter_map(|n| self.get(n).map(|at| (n, at)))
            .find(|&(_, at)| at >= t)?;
        // The change before the oldest kept one may also have been at or after `t`.
        if n == oldest && oldest > 0 && at > t {
            return None;
        }
        Some(at)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(n: u64) -> MonoTime {
        MonoTime::from_nanos(n * 1_000_000)
    }

    #[test]
    fn keeps_the_last_changes_and_finds_the_first_after_a_time() {
        let mut log = ChangeLog::new();
        assert_eq!(log.last(), None);
        assert_eq!(log.first_at_or_after(MonoTime::ZERO), None);
        for n in 1..=10 {
            log.record(ms(10 * n));
        }
        assert_eq!(log.count(), 10);
        assert_eq!(log.last(), Some(ms(100)));
        assert_eq!(log.get(0), Some(ms(10)));
        assert_eq!(log.first_at_or_after(ms(35)), Some(ms(40)));
        assert_eq!(log.first_at_or_after(ms(40)), Some(ms(40)));
        assert_eq!(log.first_at_or_after(ms(101)), None);
        // Past the ring: the oldest are gone, and a time before the oldest kept is ambiguous.
        for n in 11..=40 {
            log.record(ms(10 * n));
        }
        assert_eq!(log.get(0), None);
        assert_eq!(log.get(8), Some(ms(90)));
        assert_eq!(log.first_at_or_after(ms(5)), None);
        assert_eq!(log.first_at_or_after(ms(95)), Some(ms(100)));
        assert_eq!(log.last(), Some(ms(400)));
    }
}
