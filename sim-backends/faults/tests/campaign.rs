//! The fault campaign: 2000 seeded schedules on the lockstep rig break no invariant, and each
//! check reports a violation, with its schedule and cycle, when its invariant is broken on
//! purpose.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::print_stderr
)]
// The wall time is printed for docs/reliability.md, never asserted.
#![allow(clippy::disallowed_methods)]

use tandem_controller::supervisor::Link;
use tandem_fault_campaign::{
    CampaignConfig, Check, DeviceFault, Fault, FaultTarget, ReadFault, Schedule, Tamper,
    run_campaign, run_schedule, schedule_seed,
};
use tandem_hal::MonoTime;

/// The number of schedules `cargo test` runs.
const SCHEDULES: u64 = 2000;

#[test]
fn two_thousand_schedules_break_no_invariant() {
    let config = CampaignConfig::default();
    let started = std::time::Instant::now();
    let report = run_campaign(&config, 1, SCHEDULES, 2);
    eprintln!(
        "campaign: {} schedules, {} faults, {} cycles, {} violations in {:.1} s",
        report.schedules,
        report.faults,
        report.cycles,
        report.failures.len(),
        started.elapsed().as_secs_f64()
    );
    assert_eq!(report.schedules, SCHEDULES);
    if let Some(first) = report.failures.first() {
        panic!("{} violations; the first:\n{first}", report.failures.len());
    }
}

#[test]
fn the_results_do_not_depend_on_the_thread_count() {
    let config = CampaignConfig {
        tamper: Some(Tamper::ArmCreep { per_command: 1e-5 }),
        ..CampaignConfig::default()
    };
    let one = run_campaign(&config, 9, 12, 1);
    let three = run_campaign(&config, 9, 12, 3);
    assert_eq!(one, three);
    assert!(!one.failures.is_empty());
}

fn schedule(faults: &[(FaultTarget, u64, u64)]) -> Schedule {
    let faults: Vec<Fault> = faults
        .iter()
        .map(|&(target, start, clear)| Fault {
            target,
            start,
            clear,
        })
        .collect();
    let last = faults.iter().map(|f| f.clear).max().unwrap_or(900);
    Schedule {
        seed: 3,
        faults,
        reset: last + 50,
        press: last + 100,
        cycles: last + 600,
    }
}

fn violation(config: &CampaignConfig, schedule: &Schedule) -> tandem_fault_campaign::Failure {
    let failure = run_schedule(config, schedule).expect_err("the broken invariant is reported");
    let text = failure.to_string();
    assert!(text.contains("schedule seed 3"), "{text}");
    assert!(text.contains("json: {"), "{text}");
    failure
}

fn tampered(tamper: Tamper) -> CampaignConfig {
    CampaignConfig {
        tamper: Some(tamper),
        ..CampaignConfig::default()
    }
}

#[test]
fn a_schedule_runs_clean_and_prints_itself() {
    let config = CampaignConfig::default();
    let s = schedule(&[(FaultTarget::Stall, 900, 1100)]);
    run_schedule(&config, &s).unwrap();
    let drawn = Schedule::generate(schedule_seed(1, 0), &config.schedule);
    run_schedule(&config, &drawn).unwrap();
}

#[test]
fn a_base_twist_beyond_the_limits_is_caught() {
    let config = tampered(Tamper::ScaleBaseTwist { factor: 2.5 });
    let f = violation(&config, &schedule(&[(FaultTarget::Stall, 1500, 1510)]));
    assert_eq!(f.violation.check, Check::BaseLimit, "{f}");
}

#[test]
fn an_arm_jump_is_caught() {
    let config = tampered(Tamper::ArmJump {
        at: MonoTime::from_secs_f64(1.0),
        by: 0.05,
    });
    let f = violation(&config, &schedule(&[(FaultTarget::Stall, 1500, 1510)]));
    assert_eq!(f.violation.check, Check::ArmStep, "{f}");
    assert!((999..=1001).contains(&f.violation.cycle), "{f}");
}

#[test]
fn a_nan_force_is_caught() {
    let config = tampered(Tamper::NanForce {
        at: MonoTime::from_secs_f64(1.2),
    });
    let f = violation(&config, &schedule(&[(FaultTarget::Stall, 1500, 1510)]));
    assert_eq!(f.violation.check, Check::NonFiniteCommand, "{f}");
}

#[test]
fn an_arm_that_creeps_through_a_hold_is_caught() {
    let config = tampered(Tamper::ArmCreep { per_command: 1e-5 });
    let read = FaultTarget::Read {
        link: Link::Arm,
        fault: ReadFault::Drop,
    };
    let f = violation(&config, &schedule(&[(read, 900, 1200)]));
    assert_eq!(f.violation.check, Check::ArmDidNotHold, "{f}");
}

#[test]
fn a_drone_that_ignores_hover_is_caught() {
    let config = tampered(Tamper::DroneIgnoresHover);
    let read = FaultTarget::Read {
        link: Link::Drone,
        fault: ReadFault::Freeze,
    };
    let f = violation(&config, &schedule(&[(read, 900, 1600)]));
    assert_eq!(f.violation.check, Check::DroneDidNotHover, "{f}");
    // The watchdog is 0.5 s: the drone must hover one cycle after it.
    assert_eq!(f.violation.cycle, 900 + 500 + 1, "{f}");
}

#[test]
fn a_base_without_a_command_watchdog_is_caught_on_a_stall_and_a_link_loss() {
    let config = tampered(Tamper::NoBaseWatchdog);
    for target in [
        FaultTarget::Stall,
        FaultTarget::Device {
            link: Link::Base,
            fault: DeviceFault::LinkLoss,
        },
    ] {
        let f = violation(&config, &schedule(&[(target, 1300, 1700)]));
        assert_eq!(f.violation.check, Check::BaseDidNotStop, "{f}");
        assert!(f.violation.cycle > 1500, "{f}");
    }
}

#[test]
fn no_reset_is_caught_as_no_recovery() {
    let config = tampered(Tamper::NoReset);
    let read = FaultTarget::Read {
        link: Link::Base,
        fault: ReadFault::NotFinite,
    };
    let f = violation(&config, &schedule(&[(read, 900, 950)]));
    assert_eq!(f.violation.check, Check::NoRecovery, "{f}");
}
