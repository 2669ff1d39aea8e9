//! The `tandem` binary, run as a user runs it.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn tandem(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(args)
        .output()
        .expect("run tandem")
}

fn stdout(o: &Output) -> String {
    String::from_utf8(o.stdout.clone()).unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8(o.stderr.clone()).unwrap()
}

/// A scratch folder unique to this test process and test.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("tandem-cli-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn repo_root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap()
}

#[test]
fn version_names_the_binary_and_the_crate_version() {
    let out = tandem(&["--version"]);
    assert!(out.status.success());
    assert_eq!(
        stdout(&out).trim(),
        format!("tandem {}", env!("CARGO_PKG_VERSION"))
    );
}

#[test]
fn print_default_round_trips_through_check() {
    let out = tandem(&["config", "print-default"]);
    assert!(out.status.success());
    let text = stdout(&out);
    assert!(text.contains("[drone.sim]"));
    let file = scratch("default").join("rig.toml");
    std::fs::write(&file, &text).unwrap();
    let check = tandem(&["config", "check", file.to_str().unwrap(), "--build"]);
    assert!(check.status.success(), "{}", stderr(&check));
    assert!(
        stdout(&check).contains("ok: rig `bmm1-sim`"),
        "{}",
        stdout(&check)
    );
}

#[test]
fn a_bad_key_is_named_with_the_file_and_line() {
    let file = scratch("bad-key").join("rig.toml");
    std::fs::write(
        &file,
        "[drone.sim]\nmax_yaw_rate = 1.0\ncamera_tilt = 0.5\n",
    )
    .unwrap();
    let out = tandem(&["config", "check", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert!(
        err.contains(&format!(
            "{}:3:1: `drone.sim.camera_tilt`: unknown field `camera_tilt`",
            file.display()
        )),
        "{err}"
    );
}

#[test]
fn a_bad_value_is_named_with_the_file() {
    let file = scratch("bad-value").join("rig.toml");
    std::fs::write(&file, "[arm.sim]\nvelocity_scale = 1.5\n").unwrap();
    let out = tandem(&["config", "check", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert!(
        err.contains(&format!(
            "{}: `arm.sim.velocity_scale`: must lie in",
            file.display()
        )),
        "{err}"
    );
}

#[test]
fn a_missing_file_says_so() {
    let out = tandem(&["config", "check", "/nonexistent/tandem/rig.toml"]);
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert!(
        err.contains("/nonexistent/tandem/rig.toml: cannot read the configuration"),
        "{err}"
    );
    assert!(err.contains("caused by:"), "{err}");
}

#[test]
fn the_example_rig_builds_with_its_recording() {
    let example = repo_root().join("config/examples/recorded-stylus.toml");
    let out = tandem(&["config", "check", example.to_str().unwrap(), "--build"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("bmm1-sim-recorded"));
}

#[test]
fn a_missing_recording_is_named_at_build() {
    let dir = scratch("missing-recording");
    let file = dir.join("rig.toml");
    std::fs::write(
        &file,
        "[haptic.sim.input]\nsource = \"recording\"\nrecording = \"gone.csv\"\n",
    )
    .unwrap();
    let plain = tandem(&["config", "check", file.to_str().unwrap()]);
    assert!(plain.status.success(), "{}", stderr(&plain));
    let built = tandem(&["config", "check", file.to_str().unwrap(), "--build"]);
    assert_eq!(built.status.code(), Some(1));
    let err = stderr(&built);
    assert!(err.contains("`haptic.sim.input.recording`"), "{err}");
    assert!(
        err.contains(&dir.join("gone.csv").display().to_string()),
        "{err}"
    );
}

#[test]
fn no_subcommand_prints_usage_and_fails() {
    let out = tandem(&[]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("Usage: tandem"));
}

#[test]
fn sim_prints_a_summary_by_default() {
    let out = tandem(&["sim", "--duration", "3"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    for line in [
        "trial: expert operator, seed 1, 3.0 s scored",
        "score:",
        "mean D:",
        "mean alpha:",
        "position control:",
        "rate control:",
        "base distance:",
        "camera yaw turned:",
    ] {
        assert!(text.contains(line), "`{line}` missing from\n{text}");
    }
    // Standard error is not a terminal here: no progress bar.
    assert!(stderr(&out).is_empty(), "{}", stderr(&out));
}

#[test]
fn sim_json_has_one_entry_per_trial_and_the_statistics() {
    let out = tandem(&[
        "sim",
        "--duration",
        "2",
        "--trials",
        "2",
        "--seed",
        "5",
        "--operator",
        "novice",
        "--json",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let report: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
    assert_eq!(report["operator"], "novice");
    let trials = report["trials"].as_array().unwrap();
    assert_eq!(trials.len(), 2);
    assert_eq!(trials[0]["seed"], 5);
    assert_eq!(trials[1]["seed"], 6);
    for t in trials {
        assert_eq!(t["samples"], 2000);
        assert_eq!(t["operator"], "novice");
        for key in [
            "score",
            "mean_distance",
            "mean_alpha",
            "position_share",
            "rate_share",
            "base_distance",
            "camera_yaw_travel",
            "settle_time",
        ] {
            assert!(t[key].is_number(), "{key} in {t}");
        }
    }
    let scores: Vec<f64> = trials
        .iter()
        .map(|t| t["score"].as_f64().unwrap())
        .collect();
    let mean = (scores[0] + scores[1]) / 2.0;
    assert!((report["mean_score"].as_f64().unwrap() - mean).abs() < 1e-9);
    let std = ((scores[0] - mean).powi(2) + (scores[1] - mean).powi(2)).sqrt();
    assert!((report["std_score"].as_f64().unwrap() - std).abs() < 1e-9);
}

#[test]
fn sim_with_several_trials_prints_a_line_each_and_the_mean() {
    let out = tandem(&["sim", "--duration", "1", "--trials", "3"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 5, "{text}");
    assert!(lines[0].starts_with("trial   seed  score"), "{text}");
    assert!(lines[1].trim_start().starts_with("1      1 "), "{text}");
    assert!(lines[3].trim_start().starts_with("3      3 "), "{text}");
    assert!(
        lines[4].starts_with("3 trials, expert operator: score "),
        "{text}"
    );
}

#[test]
fn sim_records_every_sample_to_csv() {
    let dir = scratch("sim-record");
    let file = dir.join("trial.csv");
    let out = tandem(&[
        "sim",
        "--duration",
        "1.5",
        "--record",
        file.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = std::fs::read_to_string(&file).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    for column in [
        "t",
        "tcp_x",
        "tcp_y",
        "tcp_z",
        "sphere_x",
        "sphere_y",
        "spot_yaw",
        "camera_x",
        "camera_yaw",
        "index",
        "mode",
        "mapping",
    ] {
        assert!(header.contains(&column), "{column} missing: {header:?}");
    }
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 1500);
    let t = header.iter().position(|c| *c == "t").unwrap();
    let index = header.iter().position(|c| *c == "index").unwrap();
    let mode = header.iter().position(|c| *c == "mode").unwrap();
    assert_eq!(rows[0][t], "0.001");
    assert_eq!(rows[1499][t], "1.500");
    for row in &rows {
        assert_eq!(row.len(), header.len());
        let value: f64 = row[index].parse().unwrap();
        assert!((0.0..=1.0).contains(&value), "{row:?}");
        assert_eq!(row[mode], "engaged");
    }
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn sim_rejects_bad_arguments_with_the_flag_named() {
    let out = tandem(&["sim", "--operator", "pilot"]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("unknown operator `pilot`"),
        "{}",
        stderr(&out)
    );
    let out = tandem(&["sim", "--trials", "0"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("--trials"), "{}", stderr(&out));
    let out = tandem(&["sim", "--duration", "-1"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("--duration"), "{}", stderr(&out));
    let out = tandem(&[
        "sim",
        "--record",
        "/nonexistent-folder/x.csv",
        "--duration",
        "1",
    ]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("--record"), "{}", stderr(&out));
}

#[test]
fn sim_names_a_bad_study_key_of_the_config_file() {
    let dir = scratch("sim-config");
    let file = dir.join("rig.toml");
    std::fs::write(&file, "[study.expert]\nreaction_delay = -0.2\n").unwrap();
    let out = tandem(&["sim", "--config", file.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(err.contains("rig.toml"), "{err}");
    assert!(err.contains("study.expert.reaction_delay"), "{err}");
    std::fs::write(&file, "[study.scenario]\nspeed = 1.0\n").unwrap();
    let out = tandem(&["sim", "--config", file.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("study.scenario.speed"),
        "{}",
        stderr(&out)
    );
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn sim_draws_a_progress_bar_on_a_terminal() {
    // util-linux `script` runs the binary on a real pseudo-terminal.
    let command = format!("{} sim --duration 2", env!("CARGO_BIN_EXE_tandem"));
    let out = Command::new("script")
        .args(["-qec", &command, "/dev/null"])
        .output()
        .expect("`script` (util-linux, package bsdutils) must be installed for this test");
    assert!(out.status.success(), "{}", stderr(&out));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("trial 1/1: settling (camera to its pose)"),
        "{text}"
    );
    assert!(text.contains("trial 1/1: ["), "{text}");
    assert!(text.contains("/2.0 s"), "{text}");
    // The bar is erased before the summary.
    assert!(text.contains("\r\x1b[2Ktrial: expert operator"), "{text:?}");
    // --quiet: no bar even on a terminal.
    let command = format!("{} sim --duration 1 --quiet", env!("CARGO_BIN_EXE_tandem"));
    let out = Command::new("script")
        .args(["-qec", &command, "/dev/null"])
        .output()
        .unwrap();
    assert!(!String::from_utf8_lossy(&out.stdout).contains("settling"));
}

#[test]
#[allow(clippy::disallowed_methods)] // The wall clock is what --realtime paces to.
fn sim_realtime_does_not_run_ahead_of_the_wall_clock() {
    let started = std::time::Instant::now();
    let out = tandem(&["sim", "--duration", "0.5", "--realtime", "--json"]);
    let wall = started.elapsed().as_secs_f64();
    assert!(out.status.success(), "{}", stderr(&out));
    let report: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
    let simulated = report["trials"][0]["settle_time"].as_f64().unwrap() + 0.5;
    // A lower bound only: paced, the run cannot finish before the simulated time has passed
    // (unpaced it takes a small fraction of it); how much later it finishes is the machine's.
    assert!(
        wall >= simulated - 0.02,
        "{wall} s wall for {simulated} s simulated"
    );
}

#[test]
fn a_full_disk_on_stdout_exits_74_with_a_message_and_no_panic() {
    let full = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/full")
        .expect("/dev/full");
    let out = Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(["config", "print-default"])
        .stdout(full)
        .output()
        .unwrap();
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(74), "{err}");
    assert!(err.contains("cannot write to standard output"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn a_closed_pipe_on_stdout_exits_74_and_does_not_panic() {
    // The reading end is closed before tandem starts, as `| head -c1` has closed it by the
    // time a long output reaches its second write.
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let out = Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(["kin", "fk", "--q", "0,0,0,0,0.5,0,-1.5,0,1,0"])
        .stdout(writer)
        .output()
        .unwrap();
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(74), "{err}");
    assert!(err.contains("cannot write to standard output"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn sim_refuses_a_huge_duration_with_the_range() {
    for huge in ["1e30", "1e300", "inf", "604801"] {
        let out = tandem(&["sim", "--duration", huge]);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{huge}: {err}");
        assert!(err.contains("--duration"), "{err}");
        assert!(err.contains("at most 604800 s"), "{err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[test]
fn check_build_refuses_a_rest_posture_the_arm_cannot_take() {
    let dir = scratch("rest-posture");
    let file = dir.join("rig.toml");
    // A3 (the fourth joint) of the LWR 4+ stops at 120 deg = 2.094 rad.
    std::fs::write(
        &file,
        "[controller.clik]\nrest_posture = [0.0, 0.5, 0.0, 2.5, 0.0, 1.0, 0.0]\n",
    )
    .unwrap();
    let built = tandem(&["config", "check", file.to_str().unwrap(), "--build"]);
    assert_eq!(built.status.code(), Some(1));
    let err = stderr(&built);
    assert!(err.contains("`controller.clik.rest_posture`"), "{err}");
    // `tandem sim` refuses the same file for the same key.
    let sim = tandem(&["sim", "--config", file.to_str().unwrap(), "--duration", "1"]);
    assert!(!sim.status.success());
    assert!(
        stderr(&sim).contains("controller.clik.rest_posture"),
        "{}",
        stderr(&sim)
    );
    std::fs::remove_dir_all(dir).unwrap();
}
