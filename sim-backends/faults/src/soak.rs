//! The soak: the lockstep rig run for a long simulated time without faults, checking every
//! cycle that no output is NaN and that the runtime's clock is the world's, and measuring the
//! process's resident memory.

use serde::Serialize;

use crate::check::{Check, Violation};
use crate::runner::{CampaignConfig, Rig, outputs_finite};

/// What a soak measured.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct SoakReport {
    /// Control cycles run.
    pub cycles: u64,
    /// The world's time at the end, s.
    pub world_time: f64,
    /// The runtime's last cycle time at the end, s.
    pub runtime_time: f64,
    /// Resident memory after `baseline_cycles`, bytes (0 where `/proc` is missing).
    pub rss_baseline: u64,
    /// Resident memory at the end, bytes.
    pub rss_end: u64,
    /// Cycles engaged.
    pub engaged_cycles: u64,
}

/// Resident memory of this process, bytes, from `/proc/self/statm` (resident pages) with the
/// page size taken from `/proc/self/status` (`VmRSS`, kB) at the same moment; `None` without
/// `/proc`.
pub fn resident_bytes() -> Option<u64> {
    let statm = std::fs::read_to_string("/proc/self/statm").ok()?;
    let pages: u64 = statm.split_whitespace().nth(1)?.parse().ok()?;
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let kb: u64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))?
        .split_whitespace()
        .next()?
        .parse()
        .ok()?;
    // Round the ratio to a power of two: the two files are read a moment apart.
    let page = (kb * 1024).checked_div(pages)?.max(1).next_power_of_two();
    Some(pages * page)
}

/// Runs the rig of `config` for `cycles` control cycles with `seed`, the memory baseline taken
/// after `baseline_cycles`.
///
/// # Errors
/// The first [`Violation`]: a non-finite output ([`Check::NonFiniteOutput`]), a runtime clock
/// that is not the world's ([`Check::ClockDrift`]), a command beyond a limit.
pub fn soak(
    config: &CampaignConfig,
    seed: u64,
    cycles: u64,
    baseline_cycles: u64,
) -> Result<SoakReport, Violation> {
    let mut rig = Rig::new(config, seed).map_err(|detail| Violation {
        check: Check::NoRecovery,
        cycle: 0,
        time: 0.0,
        detail,
    })?;
    let mut report = SoakReport::default();
    for k in 0..cycles {
        let outputs = rig.cycle(false, false);
        let now = rig.world.now();
        let at = |check, detail| Violation {
            check,
            cycle: k,
            time: now.as_secs_f64(),
            detail,
        };
        if let Some(v) = rig.log.with(|s| s.violation.take()) {
            return Err(v);
        }
        let Some(o) = outputs else { continue };
        if !outputs_finite(&o) {
            return Err(at(Check::NonFiniteOutput, format!("{o:?}")));
        }
        let expected = rig.dt.as_nanos().saturating_mul(u128::from(k + 1));
        if rig.runtime.last_cycle_start() != Some(now) || u128::from(now.as_nanos()) != expected {
            return Err(at(
                Check::ClockDrift,
                format!(
                    "runtime {:?}, world {now:?}, {expected} ns expected",
                    rig.runtime.last_cycle_start()
                ),
            ));
        }
        if o.mode == tandem_controller::supervisor::Mode::Engaged {
            report.engaged_cycles += 1;
        }
        if k + 1 == baseline_cycles {
            report.rss_baseline = resident_bytes().unwrap_or(0);
        }
    }
    report.cycles = cycles;
    report.world_time = rig.world.now().as_secs_f64();
    report.runtime_time = rig
        .runtime
        .last_cycle_start()
        .map_or(0.0, |t| t.as_secs_f64());
    report.rss_end = resident_bytes().unwrap_or(0);
    Ok(report)
}
