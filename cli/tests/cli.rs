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
