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

/// `tandem canopen emulate ARGS` in its own process, and the UDP address it prints.
fn emulator(args: &[&str]) -> (std::process::Child, String) {
    let mut emulator = tandem()
        .args(["canopen", "emulate", "--for", "30"])
        .args(args)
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
    (emulator, address)
}

#[test]
fn scan_finds_the_emulated_drives() {
    let (mut emulator, address) = emulator(&["--nodes", "2,7"]);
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
fn sdo_read_and_write_reach_one_emulated_node() {
    let (mut emulator, address) = emulator(&["--nodes", "2,7"]);
    let sdo = |op: &str, rest: &[&str]| {
        tandem()
            .args([
                "canopen",
                "sdo",
                op,
                "--udp-peer",
                &address,
                "--timeout-ms",
                "2000",
            ])
            .args(rest)
            .output()
            .unwrap()
    };
    let ok = |out: std::process::Output| {
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8(out.stdout).unwrap()
    };
    let serial = ok(sdo("read", &["--node", "7", "0x1018:4", "--type", "u32"]));
    let name = ok(sdo("read", &["--node", "2", "0x1008", "--type", "string"]));
    ok(sdo(
        "write",
        &["--node", "7", "0x6085", "--type", "u32", "0x1234"],
    ));
    let back = ok(sdo(
        "read",
        &["--node", "7", "0x6085", "--type", "u32", "--json"],
    ));
    let missing = sdo("read", &["--node", "2", "0x2345:1"]);
    let _ = emulator.kill();
    let _ = emulator.wait();
    assert_eq!(serial.trim(), "0x1018:04 = 7 (0x00000007)");
    assert_eq!(name.trim(), "0x1008:00 = tandem CiA 402 drive emulator");
    let back: serde_json::Value = serde_json::from_str(&back).unwrap();
    assert_eq!(back["node"], 7);
    assert_eq!(back["raw"], "34 12 00 00");
    assert!(!missing.status.success());
    let stderr = String::from_utf8_lossy(&missing.stderr);
    assert!(
        stderr.contains("0x2345:01") && stderr.contains("node 2"),
        "{stderr}"
    );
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
