//! Wall-clock helpers for the real-time benchmarks (never for tests: tests assert behaviour on
//! the manual clock).
// Benchmarks measure the wall clock on purpose.
#![allow(clippy::disallowed_methods)]

use std::time::{Duration, Instant};

/// The `p` quantile (0..=1) of sorted samples, nearest rank; zero for none.
pub fn percentile(sorted: &[Duration], p: f64) -> Duration {
    if sorted.is_empty() {
        return Duration::ZERO;
    }
    let last = sorted.len() - 1;
    let i = ((last as f64 * p).round() as usize).min(last);
    sorted.get(i).copied().unwrap_or(Duration::ZERO)
}

/// A duration in microseconds with one decimal, for tables.
pub fn us(d: Duration) -> String {
    format!("{:.1}", d.as_secs_f64() * 1e6)
}

/// Waits until `deadline`: sleeps to 300 us before it, then spins (what a cyclic loop on a
/// general-purpose kernel does).
pub fn wait_until(deadline: Instant) {
    let now = Instant::now();
    if deadline > now + Duration::from_micros(300) {
        std::thread::sleep(deadline - now - Duration::from_micros(300));
    }
    while Instant::now() < deadline {
        std::hint::spin_loop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentile_is_the_nearest_rank() {
        let samples: Vec<Duration> = (0..=100).map(Duration::from_micros).collect();
        assert_eq!(percentile(&samples, 0.5), Duration::from_micros(50));
        assert_eq!(percentile(&samples, 0.99), Duration::from_micros(99));
        assert_eq!(percentile(&samples, 1.0), Duration::from_micros(100));
        assert_eq!(percentile(&[], 0.5), Duration::ZERO);
    }
}
