//! `tandem run` as a user runs it: the binary, its exit code, its JSON status and its
//! recording.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use common::{Lines, Running};

/// The JSON status objects of `tandem run --json-status` on `lines`, each waited for with the
/// tests' patience.
fn statuses(mut lines: Lines) -> impl Iterator<Item = serde_json::Value> {
    std::iter::from_fn(move || lines.next_line())
        .map(|l| serde_json::from_str::<serde_json::Value>(&l).unwrap())
}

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
        .args([
            "run",
            "--lockstep",
            "--duration",
            "9",
            "--quiet",
            "--config",
        ])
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
    let mut child = Running::spawn(
        common::tandem()
            .args(["run", "--json-status", "--duration", "60"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::null()),
    );
    let mut lines = statuses(child.stdout());
    // The first status object means the loop runs.
    let first = lines.next().expect("a first status");
    assert_eq!(first["mode"], "disengaged", "{first}");
    assert!(first["links"]["haptic"]["age_ms"].is_number(), "{first}");
    child.signal(nix::sys::signal::Signal::SIGINT);
    let last = lines.find(|v| v["final"] == true).expect("a final report");
    assert_eq!(child.wait(), Some(0), "{last}");
    let steps = last["stop"].as_array().unwrap();
    let names: Vec<&str> = steps.iter().map(|s| s["step"].as_str().unwrap()).collect();
    assert_eq!(names, ["disengage", "base", "arm", "drone"], "{last}");
    assert!(steps.iter().all(|s| s["ok"] == true), "{last}");
    assert!(last["fault"].is_null(), "{last}");
    assert!(last["duration"].as_f64().unwrap() < 60.0, "{last}");
}

/// A rig file in the scratch folder: the recorded stylus (it presses the deadman at 0.5 s, so
/// the rig engages and the drone takes off), the given backends, and watchdogs loose enough
/// that a loaded test machine cannot trip them (the tests assert behaviour, not timing).
fn rig_file(name: &str, backends: &str) -> PathBuf {
    let recording = root().join("config/examples/stylus-push.csv");
    let path = scratch(name);
    std::fs::write(
        &path,
        format!(
            "{backends}\n\
             [haptic.sim.input]\nsource = \"recording\"\nrecording = {recording:?}\nlooped = true\n\
             [base.ethercat]\ndc_sync_iterations = 200\n\
             [controller.supervisor.watchdog]\nhaptic = 0.5\nbase = 0.5\narm = 0.5\ndrone = 2.0\n"
        ),
    )
    .unwrap();
    path
}

/// Spawns `tandem run --json-status` with `extra` and returns the child and its status lines.
fn spawn_run(
    config: &Path,
    extra: &[&str],
) -> (Running, impl Iterator<Item = serde_json::Value> + use<>) {
    let mut child = Running::spawn(
        common::tandem()
            .args([
                "run",
                "--json-status",
                "--connect-timeout",
                "30",
                "--config",
            ])
            .arg(config)
            .args(extra)
            .args(["--fri-cycle-ms", "10"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit()),
    );
    let lines = statuses(child.stdout());
    (child, lines)
}

#[test]
fn a_mixed_rig_runs_the_real_fri_and_ardrone_drivers_on_their_emulators() {
    let config = rig_file(
        "mixed.toml",
        "[arm]\nbackend = \"fri\"\n[drone]\nbackend = \"ardrone\"\n",
    );
    let (mut child, lines) = spawn_run(&config, &["--emulate", "--duration", "5"]);
    let last = lines.last().expect("a final report");
    assert_eq!(child.wait(), Some(0), "{last}");
    assert_eq!(last["final"], true, "{last}");
    assert!(last["fault"].is_null(), "{last}");
    assert!(last["engagements"].as_u64().unwrap() >= 1, "{last}");
    for link in ["arm", "drone"] {
        let traffic = &last["traffic"][link];
        assert!(traffic["sent"].as_u64().unwrap() > 50, "{link}: {last}");
        assert!(traffic["received"].as_u64().unwrap() > 50, "{link}: {last}");
        assert_eq!(traffic["malformed"], 0, "{link}: {last}");
    }
    // Simulated devices count no traffic, and were not emulated.
    assert_eq!(last["traffic"]["base"]["sent"], 0, "{last}");
    assert!(last["emulators"]["base"].is_null(), "{last}");
    let arm = &last["emulators"]["arm"];
    assert_eq!(
        arm["state"], "MON",
        "the KRC is back in monitor mode: {last}"
    );
    assert!(arm["starts"].as_u64().unwrap() >= 1, "{last}");
    assert!(
        last["stop"]
            .as_array()
            .unwrap()
            .iter()
            .all(|s| s["ok"] == true),
        "{last}"
    );
}

#[test]
fn sigint_on_the_emulated_rig_quick_stops_the_drives_returns_the_krc_to_monitor_and_lands() {
    let config = rig_file(
        "wire.toml",
        "[base]\nbackend = \"ethercat\"\n[arm]\nbackend = \"fri\"\n[drone]\nbackend = \"ardrone\"\n",
    );
    let (mut child, mut lines) = spawn_run(&config, &["--emulate", "--duration", "60"]);
    // Wait until the rig is engaged and the camera drone airborne.
    let flying = lines
        .by_ref()
        .find(|s| {
            s["mode"] == "engaged" && matches!(s["drone"].as_str(), Some("Hovering" | "Flying"))
        })
        .expect("engaged with the drone in the air");
    for link in ["base", "arm", "drone"] {
        assert!(
            flying["links"][link]["received"].as_u64().unwrap() > 0,
            "{link}: {flying}"
        );
    }
    child.signal(nix::sys::signal::Signal::SIGINT);
    let last = lines.last().expect("a final report");
    assert_eq!(child.wait(), Some(0), "{last}");
    assert!(last["fault"].is_null(), "{last}");
    let steps = last["stop"].as_array().unwrap();
    assert!(steps.iter().all(|s| s["ok"] == true), "{last}");
    let drives = last["emulators"]["base"]["drives"].as_array().unwrap();
    assert_eq!(drives.len(), 3, "{last}");
    assert!(
        drives.iter().all(|d| d["quick_stopped"] == true),
        "the drives end quick-stopped: {last}"
    );
    assert_eq!(last["emulators"]["arm"]["state"], "MON", "{last}");
    assert_eq!(last["emulators"]["drone"]["flight"], "landed", "{last}");
}

#[test]
fn a_killed_emulator_faults_the_supervisor_and_the_rest_stops_safely() {
    let config = rig_file(
        "killed.toml",
        "[base]\nbackend = \"ethercat\"\n[arm]\nbackend = \"fri\"\n[drone]\nbackend = \"ardrone\"\n",
    );
    let log = scratch("killed.log");
    let (mut child, lines) = spawn_run(
        &config,
        &[
            "--emulate",
            "--duration",
            "12",
            "--kill-emulator",
            "arm:4",
            "--log-file",
            log.to_str().unwrap(),
        ],
    );
    let statuses: Vec<serde_json::Value> = lines.collect();
    let last = statuses.last().expect("a final report");
    assert_eq!(child.wait(), Some(3), "a fault exits 3: {last}");
    let fault = &last["fault"];
    let cause = fault["cause"].as_str().unwrap();
    assert!(cause.contains("arm"), "{fault}");
    // After the kill (at 4 s), before the run's end: the watchdog caught it.
    let at = fault["t"].as_f64().unwrap();
    assert!((4.0..12.0).contains(&at), "faulted at {at} s");
    let steps = last["stop"].as_array().unwrap();
    let step = |name: &str| steps.iter().find(|s| s["step"] == name).unwrap();
    assert_eq!(step("base")["ok"], true, "{last}");
    assert_eq!(step("drone")["ok"], true, "{last}");
    let drives = last["emulators"]["base"]["drives"].as_array().unwrap();
    assert!(drives.iter().all(|d| d["quick_stopped"] == true), "{last}");
    assert_eq!(last["emulators"]["drone"]["flight"], "landed", "{last}");
    assert_eq!(last["emulators"]["arm"]["killed"], true, "{last}");
    // The driver's error is logged with its full message, not only its kind.
    let log = std::fs::read_to_string(&log).unwrap();
    let line = log
        .lines()
        .find(|l| l.contains("read failed") && l.contains("link=\"arm\""))
        .unwrap_or_else(|| panic!("no arm read failure in the log:\n{log}"));
    assert!(line.contains("FRI:"), "{line}");
}

#[test]
fn the_keys_on_a_terminal_latch_the_estop_reset_it_and_stop_safely() {
    use std::io::Write;
    // A pseudo-terminal as standard input: `tandem run` reads keys only from a terminal.
    let pty = nix::pty::openpty(None, None).unwrap();
    let mut keys = std::fs::File::from(pty.master);
    let mut child = Running::spawn(
        common::tandem()
            .args(["run", "--json-status", "--duration", "60"])
            .stdin(Stdio::from(pty.slave))
            .stdout(Stdio::piped())
            .stderr(Stdio::null()),
    );
    let mut statuses = statuses(child.stdout());
    let mut wait_for = |mode: &str| {
        statuses
            .by_ref()
            .find(|s| s["mode"] == mode || s["final"] == true)
            .unwrap_or_else(|| panic!("no status in mode {mode}"))
    };
    assert_eq!(wait_for("disengaged")["mode"], "disengaged");
    keys.write_all(b" ").unwrap();
    let estop = wait_for("estop");
    assert_eq!(estop["mode"], "estop", "space latches the E-stop");
    assert_eq!(estop["estop"]["latched"], true, "{estop}");
    // No `[estop] serial`: no button to report.
    assert!(estop["estop"]["button"].is_null(), "{estop}");
    keys.write_all(b"r").unwrap();
    assert_eq!(wait_for("disengaged")["mode"], "disengaged", "r resets it");
    keys.write_all(b"q").unwrap();
    let last = statuses
        .find(|s| s["final"] == true)
        .expect("a final report");
    assert_eq!(child.wait(), Some(0), "{last}");
    assert_eq!(last["estops"], 1, "{last}");
    assert!(
        last["stop"]
            .as_array()
            .unwrap()
            .iter()
            .all(|s| s["ok"] == true),
        "{last}"
    );
}

#[test]
fn start_up_names_the_device_that_is_missing_and_what_to_check() {
    // An FRI remote on loopback with no KRC sending to it.
    let config = scratch("no-krc.toml");
    std::fs::write(
        &config,
        "[arm]\nbackend = \"fri\"\n[arm.fri]\nbind = \"127.0.0.1\"\nport = 0\nkrc_address = \"127.0.0.1\"\n",
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(["run", "--connect-timeout", "0.5", "--config"])
        .arg(&config)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("arm (fri) not ready after"), "{stderr}");
    assert!(
        stderr.contains("is the KRL program running friOpen"),
        "{stderr}"
    );
    // The devices that did come up were brought to rest.
    assert!(stderr.contains("start-up failed; safe stop:"), "{stderr}");
}

#[test]
fn a_hardware_estop_port_that_does_not_exist_refuses_the_start_naming_the_key_and_the_path() {
    let config = scratch("estop-missing.toml");
    std::fs::write(&config, "[estop]\nserial = \"/nonexistent\"\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(["run", "--duration", "1", "--config"])
        .arg(&config)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("`estop.serial`"), "{stderr}");
    assert!(stderr.contains("/nonexistent"), "{stderr}");
    // Refused before any device was started: nothing to stop.
    assert!(!stderr.contains("safe stop"), "{stderr}");
}

#[test]
fn a_closed_stdout_ends_the_json_status_quietly_and_the_run_still_stops_safely() {
    let mut child = Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(["run", "--json-status", "--duration", "2"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The reader goes away before the first status line.
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(stderr.contains("safe stop:"), "{stderr}");
    assert!(!stderr.contains("FAIL"), "{stderr}");
    // The final report could not be written either: the output error's exit code.
    assert_eq!(out.status.code(), Some(74), "{stderr}");
    assert!(
        stderr.contains("cannot write to standard output"),
        "{stderr}"
    );
}

#[test]
fn duration_flags_out_of_range_are_refused_with_the_range() {
    for (flag, value) in [
        ("--duration", "-1"),
        ("--duration", "1e300"),
        ("--connect-timeout", "nan"),
        ("--connect-timeout", "7200"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_tandem"))
            .args(["run", &format!("{flag}={value}")])
            .stdin(Stdio::null())
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{flag} {value}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(flag), "{flag} {value}: {stderr}");
        assert!(!stderr.contains("panicked"), "{flag} {value}: {stderr}");
    }
    let out = Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(["run", "--emulate", "--kill-emulator", "arm:-3"])
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("--kill-emulator"), "{stderr}");
}
