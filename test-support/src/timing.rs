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

/// How many seconds a wall-clock benchmark measures: `var` from the environment when it parses,
/// else `full` under `cargo bench` (which passes `--bench`) and 1 s otherwise (`cargo test
/// --benches` passes nothing to a harness-less target, `--test` or `--list` when asked): a
/// short smoke run everywhere but a benchmark run.
pub fn bench_seconds(var: &str, full: u64) -> u64 {
    let args: Vec<String> = std::env::args().collect();
    let quick =
        !args.iter().any(|a| a == "--bench") || args.iter().any(|a| a == "--test" || a == "--list");
    std::env::var(var)
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(if quick { 1 } else { full })
}

/// The spacing of a periodic output: the intervals between successive arrivals, summarised.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Periods {
    /// Intervals measured (one fewer than the arrivals).
    pub count: usize,
    /// Median interval.
    pub p50: Duration,
    /// 99th percentile interval.
    pub p99: Duration,
    /// Longest interval.
    pub max: Duration,
    /// Arrivals per second over the whole span, in Hz.
    pub rate_hz: f64,
}

impl Periods {
    /// The intervals between successive `arrivals` (in time order).
    pub fn of(arrivals: &[Instant]) -> Periods {
        let mut gaps: Vec<Duration> = arrivals.windows(2).map(|w| w[1] - w[0]).collect();
        gaps.sort_unstable();
        let span = match (arrivals.first(), arrivals.last()) {
            (Some(a), Some(b)) if b > a => (*b - *a).as_secs_f64(),
            _ => 0.0,
        };
        Periods {
            count: gaps.len(),
            p50: percentile(&gaps, 0.5),
            p99: percentile(&gaps, 0.99),
            max: percentile(&gaps, 1.0),
            rate_hz: if span > 0.0 {
                gaps.len() as f64 / span
            } else {
                0.0
            },
        }
    }
}

impl std::fmt::Display for Periods {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} periods: p50 {} us, p99 {} us, max {} us; {:.1} per s",
            self.count,
            us(self.p50),
            us(self.p99),
            us(self.max),
            self.rate_hz
        )
    }
}

/// The bare loop a periodic emulator is measured next to: wakes on absolute deadlines every
/// `period` for `total` with the very wait the emulators use (`tandem_io::DeadlineWait`, a
/// `timerfd` polled by `ppoll`), doing nothing; returns the wake-up instants. What it shows is
/// what the machine does to any loop of that period in the same run.
pub fn bare_deadline_loop(period: Duration, total: Duration) -> Vec<Instant> {
    use tandem_hal::{Clock, MonotonicClock};
    let clock = MonotonicClock::new();
    let Ok(mut wait) = tandem_io::DeadlineWait::new() else {
        return Vec::new();
    };
    let cycles = (total.as_nanos() / period.as_nanos().max(1)) as u64;
    let mut arrivals = Vec::with_capacity(cycles as usize + 1);
    let start = clock.now();
    for k in 1..=cycles {
        let deadline = start + period.saturating_mul(k as u32);
        while clock.now() < deadline {
            if wait.until(&[], &clock, deadline).is_err() {
                return arrivals;
            }
        }
        arrivals.push(Instant::now());
    }
    arrivals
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

    #[test]
    fn periods_summarise_the_gaps() {
        let t0 = Instant::now();
        let arrivals: Vec<Instant> = [0u64, 5, 10, 15, 25]
            .iter()
            .map(|ms| t0 + Duration::from_millis(*ms))
            .collect();
        let p = Periods::of(&arrivals);
        assert_eq!(p.count, 4);
        assert_eq!(p.p50, Duration::from_millis(5));
        assert_eq!(p.max, Duration::from_millis(10));
        assert!((p.rate_hz - 160.0).abs() < 1e-9, "{p}");
        assert_eq!(Periods::of(&[]).count, 0);
    }
}
