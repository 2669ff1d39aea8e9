//! `tandem base jog` on the simulated base, with keys fed on a pipe.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use std::io::Write;
use std::process::{Command, Stdio};

fn jog(keys: &[u8], extra: &[&str]) -> (String, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(["base", "jog", "--for", "10"])
        .args(extra)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(keys).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    (
        String::from_utf8(out.stdout).unwrap(),
        String::from_utf8(out.stderr).unwrap(),
    )
}

fn final_pose(stdout: &str) -> (f64, f64, f64) {
    let numbers: Vec<f64> = stdout
        .split_whitespace()
        .filter_map(|w| w.parse().ok())
        .collect();
    (numbers[0], numbers[1], numbers[2])
}

#[test]
fn a_held_key_moves_the_base_and_its_release_stops_it() {
    // One press, held for the first-hold time, then released (end of input).
    let (stdout, stderr) = jog(b"w", &["--first-hold", "1.0"]);
    assert!(stderr.contains("moving w"), "{stderr}");
    assert!(stderr.contains("quick stop"), "{stderr}");
    let (x, y, theta) = final_pose(&stdout);
    // 0.1 m/s for most of a second: a lower bound only (the clock is the wall's).
    assert!(x > 0.03, "{stdout}");
    assert!(y.abs() < 0.01 && theta.abs() < 0.01, "{stdout}");
}

#[test]
fn the_keys_map_to_their_directions() {
    let (stdout, _) = jog(b"d", &["--first-hold", "1.0"]);
    let (x, y, _) = final_pose(&stdout);
    assert!(y < -0.03 && x.abs() < 0.01, "right moves to -y: {stdout}");
    let (stdout, _) = jog(b"q", &["--first-hold", "1.0"]);
    let (_, _, theta) = final_pose(&stdout);
    assert!(theta > 0.05, "q turns counter-clockwise: {stdout}");
    // x quits at once, without moving.
    let (stdout, stderr) = jog(b"x", &[]);
    assert!(!stderr.contains("moving"), "{stderr}");
    assert!(final_pose(&stdout).0.abs() < 1e-9);
}
