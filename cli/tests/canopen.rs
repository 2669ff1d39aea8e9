//! `tandem canopen`, run as a user runs it: `emulate` in one process, `scan` in another, over
//! the UDP-encapsulated bus on loopback.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

fn tandem() -> Command {
    Command::new(env!("CARGO_BIN_EXE_tandem"))
}

#[test]
fn scan_finds_the_emulated_drives() {
    let mut emulator = tandem()
        .args(["canopen", "emulate", "--nodes", "2,7", "--for", "30"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(emulator.stderr.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let at = line.find("UDP ").unwrap_or_else(|| panic!("{line}")) + 4;
    let address: String = line[at..]
        .chars()
        .take_while(|c| !c.is_whitespace())
        .collect();
    let out = tandem()
        .args(["canopen", "scan", "--udp-peer", &address, "--json"])
        .output()
        .unwrap();
    let _ = emulator.kill();
    let _ = emulator.wait();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let nodes: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let ids: Vec<u64> = nodes
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n["node"].as_u64().unwrap())
        .collect();
    assert_eq!(ids, [2, 7]);
    assert_eq!(nodes[0]["device_type"].as_u64().unwrap() & 0xffff, 402);
    assert_eq!(nodes[1]["identity"][3], 7);
}

#[test]
fn the_errors_say_what_is_missing() {
    let out = tandem().args(["canopen", "scan"]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--can IFACE or --udp-peer"));
    // This kernel has no CAN: the error says so instead of hanging.
    let out = tandem()
        .args(["canopen", "scan", "--can", "vcan0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("vcan0"));
    let out = tandem()
        .args(["canopen", "emulate", "--nodes", "1,200", "--for", "0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("200"));
}
