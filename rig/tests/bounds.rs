//! Every number of the default rig has a physical bound: set to a huge or a hugely negative
//! value one at a time, loading fails naming that very key.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use std::path::Path;

use tandem_rig::{DEFAULT_RIG, RigConfig};
use toml::Value;

/// Keys where any huge value is meaningful. Each is bounded by its type or means nothing
/// physical.
const UNBOUNDED: &[(&str, &str)] = &[
    // A seed: every u64 is a valid seed.
    ("rig.seed", "a seed"),
];

/// The dotted path of every numeric leaf, arrays indexed as `key[i]`.
fn numeric_leaves(prefix: &str, value: &Value, out: &mut Vec<String>) {
    match value {
        Value::Table(table) => {
            for (key, value) in table {
                let path = if prefix.is_empty() {
                    key.clone()
                } else {
                    format!("{prefix}.{key}")
                };
                numeric_leaves(&path, value, out);
            }
        }
        Value::Array(items) => {
            for (i, item) in items.iter().enumerate() {
                numeric_leaves(&format!("{prefix}[{i}]"), item, out);
            }
        }
        Value::Integer(_) | Value::Float(_) => out.push(prefix.to_string()),
        _ => {}
    }
}

/// The value at `path`, for writing.
fn leaf<'a>(root: &'a mut Value, path: &str) -> &'a mut Value {
    let mut at = root;
    for part in path.split('.') {
        let (name, indices) = match part.find('[') {
            Some(i) => (&part[..i], &part[i..]),
            None => (part, ""),
        };
        at = at.get_mut(name).unwrap();
        for index in indices.split(['[', ']']).filter(|s| !s.is_empty()) {
            at = at.get_mut(index.parse::<usize>().unwrap()).unwrap();
        }
    }
    at
}

/// Whether an error about `error_key` names the key at `path`: the same key, with or without
/// the array index (`scale[1]` is reported at `scale`).
fn names(error_key: &str, path: &str) -> bool {
    let plain = path.split('[').next().unwrap_or(path);
    error_key == path || error_key == plain || error_key.starts_with(&format!("{path}."))
}

fn check(huge: fn(&Value) -> Value, what: &str) {
    let default: Value = toml::from_str(DEFAULT_RIG).unwrap();
    let mut paths = Vec::new();
    numeric_leaves("", &default, &mut paths);
    assert!(paths.len() > 100, "{} numeric keys", paths.len());
    let mut open = Vec::new();
    for path in &paths {
        if UNBOUNDED.iter().any(|(key, _)| key == path) {
            continue;
        }
        let mut rig = default.clone();
        let at = leaf(&mut rig, path);
        *at = huge(at);
        let text = toml::to_string(&rig).unwrap();
        match RigConfig::parse(&text, Path::new("rig.toml")) {
            Ok(_) => open.push(format!("{path}: accepted")),
            Err(e) => {
                let key = e.key().unwrap_or("").to_string();
                if !names(&key, path) {
                    open.push(format!("{path}: refused naming `{key}`: {e}"));
                }
            }
        }
    }
    assert!(
        open.is_empty(),
        "{} keys take {what}:\n{}",
        open.len(),
        open.join("\n")
    );
}

fn huge_positive(v: &Value) -> Value {
    match v {
        Value::Integer(_) => Value::Integer(i64::MAX),
        _ => Value::Float(1e30),
    }
}

fn huge_negative(v: &Value) -> Value {
    match v {
        Value::Integer(_) => Value::Integer(i64::MIN),
        _ => Value::Float(-1e30),
    }
}

#[test]
fn every_number_refuses_a_huge_value_naming_its_key() {
    check(huge_positive, "1e30");
}

#[test]
fn every_number_refuses_a_hugely_negative_value_naming_its_key() {
    check(huge_negative, "-1e30");
}

fn refused_at(text: &str, key: &str) -> String {
    let e = RigConfig::parse(text, Path::new("rig.toml")).expect_err(text);
    assert_eq!(e.key(), Some(key), "{e}");
    e.to_string()
}

#[test]
fn keys_the_default_leaves_unset_are_bounded_too() {
    refused_at(
        "[controller.mapping]\npitch_guard = 1e30\n",
        "controller.mapping.pitch_guard",
    );
    refused_at("[runtime]\npriority = 100\n", "runtime.priority");
    refused_at("[runtime]\ncpu = 4096\n", "runtime.cpu");
    refused_at(
        "[base.canopen]\nudp_peer = \"127.0.0.1:0\"\n",
        "base.canopen.udp_peer",
    );
    let wheels = "wheels = [\n  \
                  { position = [0.35, 0.0], drive_direction = [0.0, 1.0], radius = 0.1 },\n  \
                  { position = [-0.175, 1e30], drive_direction = [-0.87, -0.5], radius = 0.1 },\n  \
                  { position = [-0.175, -0.3], drive_direction = [0.87, -0.5], radius = 0.1 },\n]\n";
    for section in ["sim", "canopen", "ethercat"] {
        refused_at(
            &format!("[base.{section}]\n{wheels}"),
            &format!("base.{section}.wheels[1].position"),
        );
    }
}

#[test]
fn the_error_states_the_value_the_limit_and_the_unit() {
    let text = refused_at(
        "[base.canopen]\nmax_linear_speed = 1e30\n",
        "base.canopen.max_linear_speed",
    );
    assert!(
        text.ends_with(
            "`base.canopen.max_linear_speed`: 1e30 m/s is above the 5 m/s limit for an omni base"
        ),
        "{text}"
    );
}

#[test]
fn a_negative_wheel_distance_is_refused() {
    for section in ["sim", "canopen", "ethercat"] {
        let key = format!("base.{section}.wheel_distance");
        let text = refused_at(&format!("[base.{section}]\nwheel_distance = -0.35\n"), &key);
        assert!(
            text.contains("must be a positive number, got -0.35"),
            "{text}"
        );
    }
}

#[test]
fn arrays_of_the_wrong_length_are_refused_naming_both_lengths() {
    for (section, key, value, expected) in [
        ("drone.sim", "camera_offset", "[0.1, 0.0, 0.0, 5.0]", 3),
        (
            "arm.fri",
            "joint_damping",
            "[0.7, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7]",
            7,
        ),
        (
            "arm.sim",
            "initial_positions",
            "[0, 0, 0, 0, 0, 0, 0, 0]",
            7,
        ),
        (
            "controller.clik",
            "rest_posture",
            "[0, 0, 0, 0, 0, 0, 0, 0]",
            7,
        ),
        ("controller.mapping", "scale", "[1.0, 1.0, 1.0, 1.0]", 3),
        ("controller.body.mount", "rpy", "[0.0, 0.0, 0.0, 0.0]", 3),
        (
            "haptic.sim",
            "workspace_half_extents",
            "[0.1, 0.1, 0.1, 0.1]",
            3,
        ),
        ("haptic.haply", "origin", "[0.0, 0.0, 0.0, 0.0]", 3),
        ("haptic.falcon", "origin", "[0.0, 0.0, 0.0, 0.0]", 3),
        ("haptic.rosbridge", "tip_rpy", "[0.0, 0.0, 0.0, 0.0]", 3),
        ("drone.ardrone", "camera_offset", "[0.2, 0.0, 0.0, 0.0]", 3),
        ("study.scenario", "size", "[8.0, 8.0, 8.0]", 2),
    ] {
        let full = format!("{section}.{key}");
        let text = refused_at(&format!("[{section}]\n{key} = {value}\n"), &full);
        let got = value.matches(',').count() + 1;
        assert!(
            text.contains(&format!(
                "invalid length {got}, expected an array of length {expected}"
            )),
            "{text}"
        );
    }
}

#[test]
fn an_explicit_wheel_with_an_extra_coordinate_is_refused() {
    let wheel = |position: &str| {
        format!("{{ position = {position}, drive_direction = [0.0, 1.0], radius = 0.1 }}")
    };
    let text = format!(
        "[base.sim]\nwheels = [{}, {}, {}]\n",
        wheel("[0.3, 0.0, 0.5]"),
        wheel("[-0.15, 0.26]"),
        wheel("[-0.15, -0.26]")
    );
    let e = RigConfig::parse(&text, Path::new("rig.toml")).expect_err(&text);
    let message = e.to_string();
    assert!(
        message.contains("base.sim.wheels") && message.contains("position"),
        "{message}"
    );
    assert!(
        message.contains("invalid length 3, expected an array of length 2"),
        "{message}"
    );
}

#[test]
fn a_remote_port_of_zero_is_refused_and_a_local_one_allowed() {
    for key in ["at_port", "navdata_port", "video_port", "control_port"] {
        refused_at(
            &format!("[drone.ardrone]\n{key} = 0\n"),
            &format!("drone.ardrone.{key}"),
        );
    }
    // 0: the driver binds any free local port (an emulated KRC learns it from the first
    // datagram), or takes datagrams from any KRC port.
    RigConfig::parse(
        "[drone.ardrone]\nlocal_navdata_port = 0\n[arm.fri]\nport = 0\nkrc_port = 0\n",
        Path::new("x"),
    )
    .unwrap();
}

#[test]
fn every_example_rig_loads_and_builds() {
    let folder = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/examples");
    let mut seen = 0;
    for entry in std::fs::read_dir(&folder).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let config = RigConfig::load(&path).unwrap_or_else(|e| panic!("{e}"));
            config
                .check_buildable()
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            seen += 1;
        }
    }
    assert!(seen >= 2, "{seen} example rigs");
}
