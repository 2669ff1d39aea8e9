//! `tandem sim --faults N --seed S`: the fault campaign on the command line.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::process::{Command, Output};

fn tandem(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(args)
        .output()
        .expect("run tandem")
}

#[test]
fn a_short_campaign_reports_its_figures_and_no_violation() {
    let o = tandem(&["sim", "--faults", "4", "--seed", "3"]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{out}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        out.contains("fault campaign: 4 schedules from seed 3"),
        "{out}"
    );
    assert!(out.contains("violations:  0"), "{out}");
}

#[test]
fn the_campaign_prints_json_and_refuses_zero_schedules() {
    let o = tandem(&["sim", "--faults", "2", "--seed", "5", "--json"]);
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["schedules"], 2);
    assert_eq!(v["violations"], 0);
    assert!(v["first_violation"].is_null());
    let o = tandem(&["sim", "--faults", "0"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--faults"));
}
