//! `tandem sim --wire`: the paper's trial in real time through the real drivers, each on its
//! emulator in the process, scored on the emulators' ground truth.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use std::process::{Command, Stdio};

#[test]
fn a_wire_trial_completes_without_a_fault_with_traffic_on_all_four_links() {
    // Loose watchdogs and a 10 ms FRI cycle: a loaded test machine must not make the link
    // late (the test asserts behaviour, not timing).
    let config = std::env::temp_dir().join(format!("tandem-sim-wire-{}.toml", std::process::id()));
    std::fs::write(
        &config,
        "[controller.supervisor.watchdog]\nhaptic = 0.5\nbase = 0.5\narm = 0.5\ndrone = 2.0\n",
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args([
            "sim",
            "--wire",
            "--duration",
            "8",
            "--json",
            "--quiet",
            "--fri-cycle-ms",
            "10",
        ])
        .arg("--config")
        .arg(&config)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let trial = &report["trials"][0];
    assert_eq!(trial["samples"], 8000, "{trial}");
    assert!(trial["score"].as_f64().unwrap() > 0.0, "{trial}");
    for link in ["haptic", "base", "arm", "drone"] {
        let l = &trial["links"][link];
        for key in ["sent", "received", "malformed", "late", "max_age_ms"] {
            assert!(l[key].is_number(), "{link}.{key}: {trial}");
        }
        assert!(l["sent"].as_u64().unwrap() > 0, "{link}: {trial}");
        assert!(l["received"].as_u64().unwrap() > 0, "{link}: {trial}");
        assert_eq!(l["malformed"], 0, "{link}: {trial}");
    }
    // The emulated rig ends at rest: the drives quick-stopped, the KRC in monitor mode, the
    // drone landed.
    let emulators = &trial["emulators"];
    assert_eq!(emulators["arm"]["state"], "MON", "{emulators}");
    assert_eq!(emulators["drone"]["flight"], "landed", "{emulators}");
    let drives = emulators["base"]["drives"].as_array().unwrap();
    assert!(
        drives.iter().all(|d| d["quick_stopped"] == true),
        "{emulators}"
    );
}
