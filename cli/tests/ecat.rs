//! `tandem ecat`, run as a user runs it: `emulate` in a network namespace on one end of a veth
//! pair, `scan` on the other end. Needs root (CI runs as root); where the kernel forbids it
//! the test says so in one line on stderr and skips (a failure with `TANDEM_REQUIRE_NETNS=1`).
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

mod common;

use std::process::{Command, Stdio};

use common::{Running, tandem};
use tandem_test_support::netns::{serial, veth_or_loud};

/// Runs `work` on the master end of a veth pair whose other end, in a namespace, has
/// `tandem ecat emulate ARGS` answering; `None` (the test skips) where the machine forbids
/// namespaces and `TANDEM_REQUIRE_NETNS` is not `1`.
fn with_emulator<T>(name: &str, args: &[&str], work: impl FnOnce(&str) -> T) -> Option<T> {
    let _one_at_a_time = serial();
    let ns = veth_or_loud(name)?;
    let mut emulator = Running::spawn(
        Command::new("ip")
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
            .stderr(Stdio::piped()),
    );
    // The emulator says so once its socket is open; its stderr stays read while it runs.
    let mut stderr = emulator.stderr();
    let line = stderr.next_line().expect("the emulator's first line");
    assert!(line.contains("emulated CiA 402 CSV drives"), "{line}");
    let result = work(ns.master_iface());
    drop(emulator);
    Some(result)
}

/// `tandem ARGS`, which must succeed; its standard output.
fn tandem_ok(args: &[&str]) -> String {
    let out = tandem().args(args).output().unwrap();
    assert!(
        out.status.success(),
        "tandem {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// `tandem ecat emulate ARGS` in a namespace, `tandem ecat scan --json` across the veth pair.
fn emulate_and_scan(name: &str, args: &[&str]) -> Option<Vec<serde_json::Value>> {
    with_emulator(name, args, |master| {
        let out = tandem_ok(&[
            "ecat",
            "scan",
            "--iface",
            master,
            "--json",
            "--timeout-ms",
            "2000",
        ]);
        let found: serde_json::Value = serde_json::from_str(&out).unwrap();
        assert_eq!(found["iface"], master);
        assert_eq!(found["link"]["operstate"], "up", "{out}");
        found["subdevices"].as_array().unwrap().clone()
    })
}

#[test]
fn sdo_read_and_write_reach_one_emulated_drive() {
    with_emulator("ecat-sdo", &["--drives", "2"], |master| {
        let sdo = |op: &str, rest: &[&str]| {
            let mut args = vec!["ecat", "sdo", op, "--iface", master, "--timeout-ms", "2000"];
            args.extend_from_slice(rest);
            args.iter().map(|a| (*a).to_string()).collect::<Vec<_>>()
        };
        let run = |args: Vec<String>| {
            let args: Vec<&str> = args.iter().map(String::as_str).collect();
            tandem_ok(&args)
        };
        let product = run(sdo("read", &["0x1018:2", "--type", "u32"]));
        assert_eq!(product.trim(), "0x1018:02 = 198948 (0x00030924)");
        run(sdo(
            "write",
            &["--position", "1", "0x6085", "--type", "u32", "1234"],
        ));
        let json = run(sdo(
            "read",
            &["--position", "1", "0x6085:0", "--type", "u32", "--json"],
        ));
        let report: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!(report["position"], 1);
        assert_eq!(report["index"], 0x6085);
        assert_eq!(report["value"], "1234 (0x000004d2)");
        assert_eq!(report["raw"], "d2 04 00 00");
        let name = run(sdo("read", &["0x1008", "--type", "string"]));
        assert!(name.contains("tandem CSV drive"), "{name}");

        let args = sdo("read", &["0x2345"]);
        let out = tandem().args(&args).output().unwrap();
        assert!(!out.status.success());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            stderr.contains("0x2345") && stderr.contains("aborted"),
            "{stderr}"
        );
        let args = sdo("read", &["--position", "2", "0x1000"]);
        let out = tandem().args(&args).output().unwrap();
        assert!(!out.status.success());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains("no SubDevice at position 2"), "{stderr}");
    });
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
        // The power-on watchdog registers; no output SM yet in PRE-OP.
        assert_eq!(d["sm_watchdog_ns"], 100_000_000);
        assert_eq!(d["sm_watchdog_trigger"], serde_json::Value::Null);
    }
}

#[test]
fn scan_shows_each_subdevices_sm_watchdog() {
    let Some(out) = with_emulator("ecat-wd", &["--drives", "2"], |master| {
        tandem_ok(&["ecat", "scan", "--iface", master, "--timeout-ms", "2000"])
    }) else {
        return;
    };
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), 2, "{out}");
    for line in lines {
        assert!(line.contains("SM watchdog 100.0 ms"), "{line}");
    }
}

#[test]
fn scan_of_a_line_with_nothing_on_it_says_so() {
    let _one_at_a_time = serial();
    let Some(ns) = veth_or_loud("ecat-empty") else {
        return;
    };
    let out = tandem()
        .args([
            "ecat",
            "scan",
            "--iface",
            ns.master_iface(),
            "--timeout-ms",
            "200",
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    // The interface, its link as the kernel sees it (the peer is up in its namespace), and
    // no timeout of any kind: an empty line is an answer, not an error.
    assert_eq!(
        stdout.trim(),
        format!(
            "no SubDevice answered on {} (link up, carrier)",
            ns.master_iface()
        ),
        "{stderr}"
    );
    assert!(!stderr.to_lowercase().contains("timeout"), "{stderr}");
    let out = tandem()
        .args([
            "ecat",
            "scan",
            "--iface",
            ns.master_iface(),
            "--timeout-ms",
            "200",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(out.status.success());
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["iface"], ns.master_iface());
    assert_eq!(report["link"]["operstate"], "up");
    assert_eq!(report["link"]["carrier"], true);
    assert_eq!(report["subdevices"], serde_json::json!([]));
    assert!(
        !String::from_utf8_lossy(&out.stderr)
            .to_lowercase()
            .contains("timeout")
    );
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
    for args in [
        ["ecat", "emulate", "--iface", "lo", "--for", "0"],
        ["ecat", "scan", "--iface", "lo", "--timeout-ms", "0"],
    ] {
        let out = tandem().args(args).output().unwrap();
        assert!(!out.status.success());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(args[4]), "{args:?}: {stderr}");
    }
    let out = tandem()
        .args(["ecat", "emulate", "--iface", "lo", "--vendor-id", "0xZZ"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("0xZZ"));
    // SDO arguments are checked before any interface is opened.
    for (args, named) in [
        (
            vec!["ecat", "sdo", "read", "--iface", "lo", "0x1018:300"],
            "0xFF",
        ),
        (
            vec![
                "ecat", "sdo", "write", "--iface", "lo", "0x6060", "--type", "i8", "200",
            ],
            "200",
        ),
    ] {
        let out = tandem().args(&args).output().unwrap();
        assert!(!out.status.success());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(named), "{args:?}: {stderr}");
    }
}
