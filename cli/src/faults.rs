//! `tandem sim --faults N`: the seeded fault campaign on the lockstep rig
//! (`tandem-fault-campaign`, `docs/reliability.md`).

use anyhow::bail;
use tandem_fault_campaign::{CampaignConfig, run_campaign};
use tandem_study::StudyRigConfig;

use crate::out::outln;

/// Runs `count` fault schedules seeded from `seed` on the simulated devices of `rig`, prints
/// the figures and the first violation with its schedule; JSON with `json`.
///
/// # Errors
/// When a schedule broke an invariant (the exit code is then non-zero), or stdout failed.
pub fn run(rig: StudyRigConfig, count: u64, seed: u64, json: bool) -> anyhow::Result<()> {
    if count == 0 {
        bail!("--faults: must be at least 1");
    }
    let defaults = CampaignConfig::default();
    let mut config = CampaignConfig {
        rig,
        ..defaults.clone()
    };
    // The drone must be airborne before the first fault, as in the campaign's default rig.
    config.rig.drone.takeoff_altitude = defaults.rig.drone.takeoff_altitude;
    config.rig.drone.takeoff_climb_rate = defaults.rig.drone.takeoff_climb_rate;
    let threads = std::thread::available_parallelism().map_or(1, usize::from);
    let report = run_campaign(&config, seed, count, threads);
    let simulated = report.cycles as f64 * config.rig.controller.period();
    if json {
        let first = report.failures.first();
        let value = serde_json::json!({
            "seed": seed,
            "schedules": report.schedules,
            "faults": report.faults,
            "cycles": report.cycles,
            "simulated_seconds": simulated,
            "violations": report.failures.len(),
            "first_violation": first,
        });
        outln!("{value}")?;
    } else {
        outln!(
            "fault campaign: {} schedules from seed {seed}, {} faults, {} cycles ({simulated:.0} s simulated)",
            report.schedules,
            report.faults,
            report.cycles
        )?;
        outln!("violations:  {}", report.failures.len())?;
        if let Some(first) = report.failures.first() {
            outln!("first {first}")?;
        }
    }
    if !report.failures.is_empty() {
        bail!(
            "{} of {} schedules broke an invariant",
            report.failures.len(),
            report.schedules
        );
    }
    Ok(())
}
