//! `tandem haptic`, run as a user runs it: `emulate` in one process, `check` in another.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

mod common;

use std::process::Stdio;
use std::time::Duration;

use common::{Running, tandem};
use nix::sys::signal::Signal;
use tandem_haptics::haply::messages::Vec3;
use tandem_haptics_emulator::haply::{HaplyEmulatorConfig, HaplyServiceEmulator};

/// A guard against a hung test, never a synchronisation.
const IDLE: Duration = Duration::from_secs(20);

/// Starts `tandem haptic emulate KIND` and returns it with the line it printed once ready.
/// The emulator is killed when the returned guard drops.
fn emulator(kind: &str) -> (Running, String) {
    let mut child = Running::spawn(
        tandem()
            .args(["haptic", "emulate", kind, "--for", "60"])
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    );
    let line = child
        .stderr()
        .next_line()
        .expect("the emulator's first line");
    (child, line)
}

/// The JSON samples `tandem haptic check` printed.
fn check(args: &[&str]) -> Vec<serde_json::Value> {
    let out = tandem()
        .args(["haptic", "check", "--for", "0.5", "--rate", "20", "--json"])
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn word_after<'a>(line: &'a str, marker: &str) -> &'a str {
    let at = line
        .find(marker)
        .unwrap_or_else(|| panic!("{marker} in {line}"));
    line[at..].split_whitespace().next().unwrap()
}

#[test]
fn check_reads_the_emulated_falcon_over_its_pseudo_terminal() {
    let (emu, line) = emulator("falcon");
    let port = word_after(&line, "/dev/");
    let firmware = line[line.find("--firmware ").unwrap() + 11..]
        .trim_end_matches([')', '\n'])
        .to_string();
    let samples = check(&[
        "--device",
        &format!("falcon:{port}"),
        "--firmware",
        &firmware,
    ]);
    drop(emu);
    assert!(!samples.is_empty());
    let p = &samples.last().unwrap()["position"];
    assert_eq!(p.as_array().unwrap().len(), 3);
}

#[test]
fn a_gentle_test_force_lifts_the_emulated_inverse3() {
    let (emu, line) = emulator("haply");
    let url = word_after(&line, "ws://");
    let samples = check(&["--device", &format!("haply:{url}"), "--test-force", "0.5"]);
    drop(emu);
    let first = samples.first().unwrap()["position"][2].as_f64().unwrap();
    let last = samples.last().unwrap()["position"][2].as_f64().unwrap();
    assert!(last > first, "+Z of mo: {first} -> {last}");
}

#[test]
fn check_reads_the_omni_through_a_rosbridge_emulator() {
    let (emu, line) = emulator("rosbridge");
    let url = word_after(&line, "ws://");
    let samples = check(&["--device", &format!("rosbridge:{url}")]);
    drop(emu);
    assert!(!samples.is_empty());
}

#[test]
fn the_errors_name_what_is_wrong() {
    let out = tandem()
        .args(["haptic", "check", "--device", "phantom:/dev/x"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("phantom"));
    let out = tandem()
        .args([
            "haptic",
            "check",
            "--device",
            "haply:ws://127.0.0.1:1",
            "--test-force",
            "5",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--test-force"));
    let out = tandem()
        .args(["haptic", "check", "--device", "falcon:/dev/no-such-tty"])
        .args(["--firmware", "/no/such/firmware.bin"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/no/such/firmware.bin"));
    let out = tandem()
        .args(["haptic", "list", "--json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let listed: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(listed["ports"].is_array() && listed["udev_names"].is_array());
}

/// Starts `check --test-force 0.5` against an in-process Inverse Service emulator and waits
/// until the emulator is being commanded the force (so the signal handlers are installed).
fn test_force_on(stdout: Stdio) -> (HaplyServiceEmulator, Running) {
    let emu = HaplyServiceEmulator::bind(HaplyEmulatorConfig::default()).unwrap();
    let child = Running::spawn(
        tandem()
            .args(["haptic", "check", "--for", "60", "--rate", "50", "--json"])
            .args(["--device", &format!("haply:{}", emu.url())])
            .args(["--test-force", "0.5"])
            .stdout(stdout)
            .stderr(Stdio::null()),
    );
    // mo +Z is the service's +Z.
    assert!(emu.wait_for_cursor("049D", IDLE, |c| c.commanded == Vec3::new(0.0, 0.0, 0.5)));
    (emu, child)
}

#[test]
fn sigterm_mid_test_force_leaves_the_device_at_zero_force() {
    let (emu, mut child) = test_force_on(Stdio::null());
    child.signal(Signal::SIGTERM);
    assert_eq!(child.wait(), Some(0));
    assert!(emu.wait_until(IDLE, |s| !s.connected));
    assert_eq!(
        emu.cursor("049D").unwrap().commanded,
        Vec3::ZERO,
        "{:?}",
        emu.stats()
    );
}

#[test]
fn a_closed_output_mid_test_force_leaves_the_device_at_zero_force() {
    let (emu, mut child) = test_force_on(Stdio::piped());
    // Read the first line on this thread, then close the pipe: `... | head -1`.
    let mut out = std::io::BufReader::new(child.child.stdout.take().unwrap());
    let mut line = String::new();
    std::io::BufRead::read_line(&mut out, &mut line).unwrap();
    assert!(line.contains("position"), "{line}");
    // The reader goes away: the next line fails.
    drop(out);
    assert_eq!(child.wait(), Some(74));
    assert!(emu.wait_until(IDLE, |s| !s.connected));
    assert_eq!(
        emu.cursor("049D").unwrap().commanded,
        Vec3::ZERO,
        "{:?}",
        emu.stats()
    );
}

#[test]
fn durations_and_rates_out_of_range_are_refused() {
    for arg in ["--rate=0", "--rate=1e9", "--for=-1", "--for=1e300"] {
        let out = tandem()
            .args(["haptic", "check", "--device", "haply:ws://127.0.0.1:1", arg])
            .output()
            .unwrap();
        assert!(!out.status.success(), "{arg}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("range"), "{arg}: {err}");
    }
}
