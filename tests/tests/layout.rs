//! The layout rule, checked on the dependency graph `cargo metadata` resolves: the HAL, the
//! controller and the simulated world depend (through normal dependencies, transitively) on no
//! driver, no emulator, no EtherCAT master, no async runtime and no transport crate; every
//! simulated thing lives under `sim-backends/`, one crate each; driver crates hold no emulator.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

/// Crates that make a crate a driver, an emulator or a transport.
const FORBIDDEN: &[&str] = &[
    "tandem-io",
    "tandem-cia402",
    "tandem-ardrone",
    "tandem-fri",
    "tandem-canopen",
    "tandem-ethercat",
    "tandem-haptics",
    "tandem-ardrone-emulator",
    "tandem-krc-emulator",
    "tandem-ethercat-emulator",
    "tandem-canopen-emulator",
    "tandem-haptics-emulator",
    "tandem-rig-emulator",
    "tandem-rig",
    "tandem-study",
    "tandem-cli",
    "ethercrab",
    "tokio",
    "tokio-tungstenite",
    "tungstenite",
    "socketcan",
    "serialport",
    "pnet_datalink",
    "async-io",
];

/// The crates that must stay free of them.
const PURE: &[&str] = &["tandem-hal", "tandem-controller", "tandem-sim"];

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn metadata() -> Value {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .current_dir(workspace_root())
        .output()
        .expect("run cargo metadata");
    assert!(
        out.status.success(),
        "cargo metadata failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// Package name -> manifest path, for every workspace member.
fn packages(meta: &Value) -> BTreeMap<String, PathBuf> {
    meta["packages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            (
                p["name"].as_str().unwrap().to_owned(),
                PathBuf::from(p["manifest_path"].as_str().unwrap()),
            )
        })
        .collect()
}

/// Package name -> the crates it names as normal (not dev, not build) dependencies, on any
/// platform.
fn normal_edges(meta: &Value) -> BTreeMap<String, Vec<String>> {
    meta["packages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            let deps = p["dependencies"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|d| d["kind"].is_null())
                .map(|d| d["name"].as_str().unwrap().to_owned())
                .collect();
            (p["name"].as_str().unwrap().to_owned(), deps)
        })
        .collect()
}

/// Every crate `root` reaches through normal dependencies of workspace members, with the path
/// that reaches it. Third-party crates are leaves: the forbidden ones are named directly by the
/// workspace's own manifests, which is where a layout mistake would add them.
fn closure(root: &str, edges: &BTreeMap<String, Vec<String>>) -> BTreeMap<String, Vec<String>> {
    let mut seen: BTreeMap<String, Vec<String>> = BTreeMap::new();
    let mut stack = vec![(root.to_owned(), vec![root.to_owned()])];
    while let Some((name, path)) = stack.pop() {
        for dep in edges.get(&name).into_iter().flatten() {
            if !seen.contains_key(dep) {
                let mut p = path.clone();
                p.push(dep.clone());
                seen.insert(dep.clone(), p.clone());
                stack.push((dep.clone(), p));
            }
        }
    }
    seen
}

#[test]
fn hal_controller_and_the_world_depend_on_no_driver_or_transport() {
    let meta = metadata();
    let names = packages(&meta);
    let edges = normal_edges(&meta);
    for pure in PURE {
        assert!(
            names.contains_key(*pure),
            "{pure} is missing from the workspace"
        );
        for (dep, path) in closure(pure, &edges) {
            assert!(
                !FORBIDDEN.contains(&dep.as_str()),
                "{pure} must not depend on {dep}, but does through {}",
                path.join(" -> ")
            );
        }
    }
}

#[test]
fn the_rule_catches_a_forbidden_dependency_through_another_crate() {
    let edges: BTreeMap<String, Vec<String>> = [
        ("tandem-controller", vec!["tandem-hal", "helper"]),
        ("helper", vec!["ethercrab"]),
        ("tandem-hal", vec!["nalgebra"]),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_owned(), v.into_iter().map(str::to_owned).collect()))
    .collect();
    let reached = closure("tandem-controller", &edges);
    assert_eq!(
        reached["ethercrab"],
        ["tandem-controller", "helper", "ethercrab"]
    );
    assert!(reached.contains_key("nalgebra"));
}

#[test]
fn every_simulated_thing_is_a_crate_under_sim_backends_and_drivers_hold_none() {
    let meta = metadata();
    let root = workspace_root().canonicalize().unwrap();
    for (name, manifest) in packages(&meta) {
        let Ok(relative) = manifest
            .canonicalize()
            .unwrap()
            .strip_prefix(&root)
            .map(Path::to_path_buf)
        else {
            continue;
        };
        let dir = relative.parent().unwrap().to_string_lossy().into_owned();
        let simulated = name == "tandem-sim" || name.ends_with("-emulator");
        if simulated {
            assert!(
                dir.starts_with("sim-backends/"),
                "{name} is simulated but lives in {dir}, not under sim-backends/"
            );
        }
        if dir.starts_with("drivers/") {
            let src = root.join(&dir).join("src");
            for file in rust_files(&src) {
                let stem = file.file_stem().unwrap().to_string_lossy().into_owned();
                assert!(
                    !(stem.contains("emulator") || stem == "mock"),
                    "driver crate {name} holds {}: emulators live under sim-backends/",
                    file.display()
                );
            }
        }
    }
}

fn rust_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let Ok(entries) = std::fs::read_dir(dir) else {
        return out;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        if path.is_dir() {
            out.extend(rust_files(&path));
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
    out
}

/// Every file of the repository a user's clone has (not `target/`, not `.git/`).
fn repository_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let name = entry.file_name();
        if name == "target" || name == ".git" {
            continue;
        }
        if path.is_dir() {
            repository_files(&path, out);
        } else {
            out.push(path);
        }
    }
}

#[test]
fn nothing_in_the_repository_refers_outside_it() {
    let root = workspace_root().canonicalize().unwrap();
    let mut files = Vec::new();
    repository_files(&root, &mut files);
    assert!(files.len() > 100, "walked only {} files", files.len());
    // Spelled in two halves so this file does not match itself.
    let outside = ["../", "shared"].concat();
    for file in files {
        let Ok(text) = std::fs::read_to_string(&file) else {
            continue; // binary captures
        };
        if let Some(line) = text.lines().position(|l| l.contains(&outside)) {
            panic!(
                "{}:{} refers to `{outside}`, which a clone does not have",
                file.display(),
                line + 1
            );
        }
    }
}
