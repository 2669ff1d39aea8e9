//! `tandem run` as a user runs it: the binary, its exit code, its JSON status and its
//! recording.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("tandem-run-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn lockstep_recording(csv: &Path) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(["run", "--lockstep", "--duration", "9", "--quiet", "--config"])
        .arg(root().join("config/examples/recorded-stylus.toml"))
        .arg("--record")
        .arg(csv)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "{stderr}");
    stderr
}

#[test]
fn lockstep_replays_the_recorded_stylus_to_the_same_bits_twice() {
    let (a, b) = (scratch("lockstep-a.csv"), scratch("lockstep-b.csv"));
    let stderr = lockstep_recording(&a);
    lockstep_recording(&b);
    let (first, second) = (std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    assert_eq!(first, second, "two lockstep runs differ");
    let text = String::from_utf8(first).unwrap();
    let rows: Vec<&str> = text.lines().skip(1).collect();
    // 9 s at 1 kHz, one row per cycle.
    assert_eq!(rows.len(), 9000, "{stderr}");
    // The recording presses the deadman at 0.5 s and pushes beyond the bubble from ~2 s.
    let engaged = rows.iter().filter(|r| r.contains(",engaged,")).count();
    let rate = rows.iter().filter(|r| r.contains(",rate,")).count();
    assert!(engaged > 7000, "{engaged} engaged cycles");
    assert!(rate > 1500, "{rate} rate-control cycles");
    assert!(stderr.contains("engaged"), "{stderr}");
    assert!(stderr.contains("safe stop"), "{stderr}");
}

#[test]
fn lockstep_refuses_a_rig_with_real_devices() {
    let config = scratch("real-arm.toml");
    std::fs::write(&config, "[arm]\nbackend = \"fri\"\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(["run", "--lockstep", "--duration", "1", "--config"])
        .arg(&config)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("lockstep needs every device simulated, but the arm uses `fri`"),
        "{stderr}"
    );
}

#[test]
fn sigint_mid_run_stops_every_device_safely_and_exits_zero() {
    let mut child = Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(["run", "--json-status", "--duration", "60"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    // The first status object means the loop runs.
    let first: serde_json::Value = serde_json::from_str(&lines.next().unwrap().unwrap()).unwrap();
    assert_eq!(first["mode"], "disengaged", "{first}");
    assert!(first["links"]["haptic"]["age_ms"].is_number(), "{first}");
    let pid = nix::unistd::Pid::from_raw(i32::try_from(child.id()).unwrap());
    nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGINT).unwrap();
    let last: serde_json::Value = lines
        .map(|l| serde_json::from_str::<serde_json::Value>(&l.unwrap()).unwrap())
        .find(|v| v["final"] == true)
        .expect("a final report");
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(0), "{last}");
    let steps = last["stop"].as_array().unwrap();
    let names: Vec<&str> = steps.iter().map(|s| s["step"].as_str().unwrap()).collect();
    assert_eq!(names, ["disengage", "base", "arm", "drone"], "{last}");
    assert!(steps.iter().all(|s| s["ok"] == true), "{last}");
    assert!(last["fault"].is_null(), "{last}");
    assert!(last["duration"].as_f64().unwrap() < 60.0, "{last}");
}
