//! One simulated hour on the lockstep rig (3.6 million cycles at 1 kHz): no NaN in any output,
//! the runtime's clock the world's to the nanosecond, resident memory flat. Its own test
//! binary, so no other test allocates in the process while it measures.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::print_stderr
)]
// The wall time is printed for docs/reliability.md, never asserted.
#![allow(clippy::disallowed_methods)]

use tandem_fault_campaign::{CampaignConfig, soak};

const HOUR: u64 = 3_600_000;
const MINUTE: u64 = 60_000;

#[test]
fn one_simulated_hour_without_nan_drift_or_growth() {
    let config = CampaignConfig::default();
    let started = std::time::Instant::now();
    let report = soak(&config, 1, HOUR, MINUTE).unwrap_or_else(|v| panic!("{v}"));
    eprintln!(
        "soak: {} cycles ({:.0} s simulated) in {:.1} s; {} engaged; RSS {} -> {} bytes",
        report.cycles,
        report.world_time,
        started.elapsed().as_secs_f64(),
        report.engaged_cycles,
        report.rss_baseline,
        report.rss_end
    );
    assert_eq!(report.cycles, HOUR);
    assert_eq!(report.world_time, 3600.0);
    assert_eq!(report.runtime_time, report.world_time);
    assert!(report.engaged_cycles > HOUR / 2, "{report:?}");
    assert!(report.rss_baseline > 0, "no /proc/self/statm");
    assert!(
        report.rss_end <= report.rss_baseline + 1024 * 1024,
        "resident memory grew from {} to {} bytes",
        report.rss_baseline,
        report.rss_end
    );
}
