//! `tandem ecat`, run as a user runs it: `emulate` in a network namespace on one end of a veth
//! pair, `scan` on the other end. Needs root (CI runs as root); where the kernel forbids it
//! the test fails loudly, or with `TANDEM_NETNS_OPTIONAL=1` says so on stderr.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

use tandem_test_support::netns::{serial, veth_or_loud};

fn tandem() -> Command {
    Command::new(env!("CARGO_BIN_EXE_tandem"))
}

/// `tandem ecat emulate ARGS` in a namespace, `tandem ecat scan --json` across the veth pair;
/// `None` where the kernel forbids namespaces and `TANDEM_NETNS_OPTIONAL=1` allows skipping.
fn emulate_and_scan(name: &str, args: &[&str]) -> Option<Vec<serde_json::Value>> {
    let _one_at_a_time = serial();
    let ns = veth_or_loud(name)?;
    let mut emulator = Command::new("ip")
        .args([
            "netns",
            "exec",
            ns.namespace(),
            env!("CARGO_BIN_EXE_tandem"),
        ])
        .args([
            "ecat",
            "emulate",
            "--iface",
            ns.device_iface(),
            "--for",
            "60",
        ])
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The emulator says so once its socket is open.
    let mut line = String::new();
    BufReader::new(emulator.stderr.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert!(line.contains("emulated CiA 402 CSV drives"), "{line}");
    let out = tandem()
        .args(["ecat", "scan", "--iface", ns.master_iface(), "--json"])
        .args(["--timeout-ms", "2000"])
        .output()
        .unwrap();
    let _ = emulator.kill();
    let _ = emulator.wait();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let found: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    Some(found.as_array().unwrap().clone())
}

#[test]
fn scan_lists_the_drives_emulated_across_a_veth_pair() {
    let Some(found) = emulate_and_scan(
        "ecat-cli",
        &[
            "--drives",
            "3",
            "--product-code",
            "0x1234",
            "--sync0-required",
        ],
    ) else {
        return;
    };
    assert_eq!(found.len(), 3);
    for (i, d) in found.iter().enumerate() {
        assert_eq!(d["index"], i);
        assert_eq!(d["address"], 0x1000 + i);
        assert_eq!(d["vendor_id"], 0x9A);
        assert_eq!(d["product_code"], 0x1234);
        assert_eq!(d["serial"], i + 1);
        assert_eq!(d["state"], "PRE-OP");
        assert_eq!(d["dc"], true);
        assert_eq!(d["dc_sync0"], true);
        assert!(!d["name"].as_str().unwrap().is_empty());
    }
}

#[test]
fn scan_shows_drives_without_a_distributed_clock() {
    let Some(found) = emulate_and_scan("ecat-nodc", &["--drives", "2", "--no-dc"]) else {
        return;
    };
    assert_eq!(found.len(), 2);
    for d in &found {
        assert_eq!(d["dc"], false);
        assert_eq!(d["dc_sync0"], false);
    }
}

#[test]
fn the_errors_name_what_is_wrong() {
    let out = tandem()
        .args(["ecat", "scan", "--iface", "no-such-nic0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no-such-nic0"));
    let out = tandem()
        .args(["ecat", "emulate", "--iface", "lo", "--drives", "0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--drives"));
    let out = tandem()
        .args(["ecat", "emulate", "--iface", "lo", "--vendor-id", "0xZZ"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("0xZZ"));
}
