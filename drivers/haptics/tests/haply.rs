//! The Haply Inverse3 driver: golden service JSON, the driver against the emulated Inverse
//! Service over loopback, malformed input, disconnection on a manual clock, the hal contract.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use core::time::Duration;

use proptest::prelude::*;
use serde_json::json;
use tandem_hal::contract::{self, HapticOptions};
use tandem_hal::{Clock, Error as _, ErrorKind, HapticDevice, ManualClock, MonoTime, Vector3};
use tandem_haptics::haply::messages::{
    self, ClientMessage, FrameError, Vec3, parse_client_message, parse_service_frame,
};
use tandem_haptics::haply::{AxisMap, DeviceAxis, Haply, HaplyConfig, HaplyError};
use tandem_haptics_emulator::haply::{EmulatedInverse3, HaplyEmulatorConfig, HaplyServiceEmulator};

/// A failsafe for waits on conditions (wall time without progress), never a synchronisation.
const IDLE: Duration = Duration::from_secs(5);
const MS: Duration = Duration::from_millis(1);

// ---------------------------------------------------------------------------------------------
// Golden messages (docs.haply.co realtime/control-commands and websocket-protocol, `docs/protocols/haptics.md` §1.3)

#[test]
fn set_cursor_force_is_the_documented_shape() {
    let m = ClientMessage::cursor_force("049D", Vec3::new(0.0, 0.0, 1.5), None);
    let v: serde_json::Value = serde_json::from_str(&messages::to_json(&m).unwrap()).unwrap();
    assert_eq!(
        v,
        json!({
            "inverse3": [{
                "device_id": "049D",
                "commands": { "set_cursor_force": { "vector": { "x": 0.0, "y": 0.0, "z": 1.5 } } }
            }]
        })
    );
}

#[test]
fn first_message_carries_the_session_profile() {
    let m = ClientMessage::cursor_force("049D", Vec3::ZERO, Some("tandem"));
    let v: serde_json::Value = serde_json::from_str(&messages::to_json(&m).unwrap()).unwrap();
    assert_eq!(
        v,
        json!({
            "session": { "configure": { "profile": { "name": "tandem" } } },
            "inverse3": [{
                "device_id": "049D",
                "commands": { "set_cursor_force": { "vector": { "x": 0.0, "y": 0.0, "z": 0.0 } } }
            }]
        })
    );
    // And the emulator's parser reads it back.
    assert_eq!(
        parse_client_message(&messages::to_json(&m).unwrap()).unwrap(),
        m
    );
}

/// The inventory's shape from the websocket-protocol page, with fields the driver does not
/// read (and a VerseGrip) that must be ignored.
const INVENTORY: &str = r#"{
  "session_id": 7,
  "inverse3": [{
    "device_id": "049D",
    "config": {
      "type": "inverse3", "port": "COM12", "handedness": "right",
      "device_info": { "major_version": 7, "minor_version": 4, "id": "049D" },
      "gravity_compensation": { "enabled": true, "scaling_factor": 1.0 },
      "basis": { "permutation": "XYZ" },
      "filters": { "force_gate": { "gain": 0.3 }, "damping": { "scalar": 0.0 } }
    },
    "state": {
      "cursor_position": { "x": 0.0, "y": -0.12, "z": 0.15 },
      "cursor_velocity": { "x": 0.01, "y": 0.0, "z": -0.02 },
      "angular_position": { "a0": 0.0, "a1": 0.0, "a2": 0.0 },
      "angular_velocity": { "a0": 0.0, "a1": 0.0, "a2": 0.0 },
      "body_orientation": { "w": 1.0, "x": 0.0, "y": 0.0, "z": 0.0 },
      "current_cursor_force": { "x": 0.0, "y": 0.0, "z": 0.0 },
      "control_domain": "cartesian",
      "control_mode": "idle"
    },
    "status": { "calibrated": true, "in_use": false, "power_supply": true, "ready": true, "started": true }
  }],
  "verse_grip": [{ "device_id": "61548", "state": { "button": false } }]
}"#;

#[test]
fn inventory_parses_with_unknown_fields_ignored() {
    let f = parse_service_frame(INVENTORY).unwrap();
    assert_eq!(f.session_id, Some(7));
    assert_eq!(f.inverse3.len(), 1);
    let d = f.device("049D").unwrap();
    let config = d.config.as_ref().unwrap();
    assert_eq!(config.device_type.as_deref(), Some("inverse3"));
    assert_eq!(config.handedness.as_deref(), Some("right"));
    assert_eq!(config.basis.as_ref().unwrap().permutation, "XYZ");
    let s = d.state.as_ref().unwrap();
    assert_eq!(s.cursor_position, Some(Vec3::new(0.0, -0.12, 0.15)));
    assert_eq!(s.cursor_velocity, Some(Vec3::new(0.01, 0.0, -0.02)));
    assert_eq!(s.control_mode.as_deref(), Some("idle"));
    assert_eq!(d.status.unwrap().calibrated, Some(true));
}

#[test]
fn state_update_without_config_parses() {
    let f = parse_service_frame(
        r#"{"inverse3":[{"device_id":"049D","state":{"cursor_position":{"x":1,"y":2,"z":3}}}]}"#,
    )
    .unwrap();
    assert_eq!(f.session_id, None);
    let d = f.device("049D").unwrap();
    assert!(d.config.is_none());
    assert_eq!(
        d.state.as_ref().unwrap().cursor_position,
        Some(Vec3::new(1.0, 2.0, 3.0))
    );
    assert!(f.device("0000").is_none());
}

#[test]
fn malformed_and_unknown_frames_are_classified() {
    for bad in [
        "",
        "not json",
        "{",
        r#"{"inverse3": 3}"#,
        r#"{"inverse3":[{"device_id":"049D","state":{"cursor_position":{"x":null,"y":0,"z":0}}}]}"#,
        r#"{"inverse3":[{"state":{}}]}"#,
    ] {
        assert!(
            matches!(parse_service_frame(bad), Err(FrameError::Malformed(_))),
            "{bad:?}"
        );
    }
    for unknown in ["{}", r#"{"verse_grip": []}"#, r#"{"event": "hello"}"#] {
        assert!(
            matches!(parse_service_frame(unknown), Err(FrameError::Unknown)),
            "{unknown:?}"
        );
    }
}

proptest! {
    #[test]
    fn parsing_arbitrary_text_never_panics(text in ".{0,200}") {
        let _ = parse_service_frame(&text);
        let _ = parse_client_message(&text);
    }
}

// ---------------------------------------------------------------------------------------------
// Configuration and the axis map

#[test]
fn config_reads_from_a_rig_section_with_defaults() {
    let rig: toml::Table = toml::from_str(
        r#"
        [haptic.haply]
        device_id = "049D"
        max_force = 3.0
        "#,
    )
    .unwrap();
    let section = rig["haptic"]["haply"].clone();
    let c: HaplyConfig = section.try_into().unwrap();
    c.validate().unwrap();
    assert_eq!(c.url, "ws://localhost:10001");
    assert_eq!(c.device_id.as_deref(), Some("049D"));
    assert_eq!(c.max_force, 3.0);
    assert_eq!(
        c.axes,
        [DeviceAxis::MinusY, DeviceAxis::PlusX, DeviceAxis::PlusZ]
    );
    assert_eq!(c.info().max_force, 3.0);
    assert!(!c.info().renders_torque);
}

#[test]
fn config_refuses_unknown_keys_and_bad_values() {
    let unknown: Result<HaplyConfig, _> = toml::from_str("max_forse = 3.0");
    assert!(unknown.is_err());
    let axes: HaplyConfig = toml::from_str(r#"axes = ["+x", "+y", "+z"]"#).unwrap();
    axes.validate().unwrap();

    let cases: [(&str, &str); 6] = [
        ("device_id = \"049D\"\ndevice_index = 0", "device_id"),
        (r#"axes = ["+x", "+x", "+z"]"#, "axes"),
        (r#"axes = ["+y", "+x", "+z"]"#, "axes"),
        ("max_force = 0.0", "max_force"),
        ("url = \"http://localhost:10001\"", "url"),
        (
            "stale_after = 0.5\ndisconnect_after = 0.1",
            "disconnect_after",
        ),
    ];
    for (text, key) in cases {
        let c: HaplyConfig = toml::from_str(text).unwrap();
        assert_eq!(c.validate().unwrap_err().key, key, "{text}");
    }
}

#[test]
fn default_axis_map_puts_forward_away_from_the_operator() {
    let map = AxisMap::new(HaplyConfig::default().axes).unwrap();
    // Service +Y (forward, away from the operator) is mo -X (mo X points at the operator).
    assert_eq!(
        map.to_mo(Vector3::new(0.0, 1.0, 0.0)),
        Vector3::new(-1.0, 0.0, 0.0)
    );
    // Service +X (right) is mo +Y (the operator's right); up is up.
    assert_eq!(
        map.to_mo(Vector3::new(1.0, 0.0, 0.0)),
        Vector3::new(0.0, 1.0, 0.0)
    );
    assert_eq!(
        map.to_mo(Vector3::new(0.0, 0.0, 1.0)),
        Vector3::new(0.0, 0.0, 1.0)
    );
    let v = Vector3::new(0.3, -0.2, 0.1);
    assert!((map.to_device(map.to_mo(v)) - v).norm() < 1e-15);
}

// ---------------------------------------------------------------------------------------------
// The driver against the emulator

fn two_devices() -> HaplyEmulatorConfig {
    HaplyEmulatorConfig {
        devices: vec![
            EmulatedInverse3 {
                device_id: "04AA".into(),
                position: [0.0, -0.12, 0.15],
            },
            EmulatedInverse3 {
                device_id: "04BB".into(),
                position: [0.01, -0.10, 0.18],
            },
        ],
        rate_hz: 2000.0,
        ..HaplyEmulatorConfig::default()
    }
}

fn config_for(emu: &HaplyServiceEmulator) -> HaplyConfig {
    HaplyConfig {
        url: emu.url(),
        ..HaplyConfig::default()
    }
}

fn start() -> (HaplyServiceEmulator, ManualClock) {
    (
        HaplyServiceEmulator::bind(two_devices()).unwrap(),
        ManualClock::starting_at(MonoTime::from_secs_f64(1.0)),
    )
}

/// Waits until the driver holds a state stamped at the clock's current time.
fn fresh(dev: &Haply<ManualClock>, clock: &ManualClock) {
    assert!(dev.wait_for_state_at(clock.now(), IDLE));
}

#[test]
fn selects_the_first_device_by_default_and_samples_in_mo() {
    let (emu, clock) = start();
    let mut dev = Haply::connect(config_for(&emu), clock.clone()).unwrap();
    assert_eq!(dev.device_id(), "04AA");
    assert_eq!(dev.devices(), ["04AA".to_string(), "04BB".to_string()]);
    assert_eq!(dev.session_id(), Some(1));
    fresh(&dev, &clock);
    let s = dev.sample().unwrap();
    // The cursor sits at the default origin: the mo origin.
    assert!(s.pose.translation.vector.norm() < 1e-12, "{s:?}");
    assert_eq!(s.stamp, clock.now());
    assert_eq!(s.angular_velocity, Vector3::zeros());
}

#[test]
fn selects_by_id_and_by_index_and_converts_positions() {
    let (emu, clock) = start();
    let by_id = HaplyConfig {
        device_id: Some("04bb".into()),
        ..config_for(&emu)
    };
    let mut dev = Haply::connect(by_id, clock.clone()).unwrap();
    assert_eq!(dev.device_id(), "04BB");
    fresh(&dev, &clock);
    // 04BB sits at origin + (0.01, 0.02, 0.03) in the service frame (right, forward, up):
    // in mo that is 0.02 m away from the operator (-X), 0.01 m right (+Y), 0.03 m up (+Z).
    let p = dev.sample().unwrap().pose.translation.vector;
    assert!((p - Vector3::new(-0.02, 0.01, 0.03)).norm() < 1e-9, "{p:?}");
    drop(dev);

    let by_index = HaplyConfig {
        device_index: Some(1),
        ..config_for(&emu)
    };
    let dev = Haply::connect(by_index, clock.clone()).unwrap();
    assert_eq!(dev.device_id(), "04BB");
    assert_eq!(dev.session_id(), Some(2));
}

#[test]
fn a_missing_device_is_refused_with_the_list() {
    let (emu, clock) = start();
    for (config, wanted) in [
        (
            HaplyConfig {
                device_id: Some("0000".into()),
                ..config_for(&emu)
            },
            "id 0000",
        ),
        (
            HaplyConfig {
                device_index: Some(2),
                ..config_for(&emu)
            },
            "index 2",
        ),
    ] {
        let e = Haply::connect(config, clock.clone()).unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Disconnected);
        match e {
            HaplyError::DeviceNotFound {
                wanted: w,
                available,
            } => {
                assert_eq!(w, wanted);
                assert_eq!(available, ["04AA", "04BB"]);
            }
            other => panic!("{other:?}"),
        }
    }
}

#[test]
fn no_service_is_a_disconnect() {
    let emu = HaplyServiceEmulator::bind(HaplyEmulatorConfig::default()).unwrap();
    let url = emu.url();
    drop(emu); // nothing listens there any more
    let e = Haply::connect(
        HaplyConfig {
            url,
            ..HaplyConfig::default()
        },
        ManualClock::new(),
    )
    .unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Disconnected, "{e}");
}

#[test]
fn every_frame_is_answered_and_the_profile_sent_once() {
    let (emu, clock) = start();
    let dev = Haply::connect(config_for(&emu), clock).unwrap();
    assert!(emu.wait_until(IDLE, |s| s.messages_received >= 50));
    assert!(dev.wait_until(IDLE, |s| s.commands_sent >= 50));
    let e = emu.stats();
    assert_eq!(e.session_messages, 1);
    assert_eq!(e.malformed_received, 0);
    assert_eq!(e.unknown_device, 0);
    assert!(e.forces_applied >= 50);
    let d = dev.stats();
    assert_eq!(d.connections, 1);
    assert!(d.link_up);
    assert_eq!(d.malformed + d.unknown + d.missing_device, 0);
}

#[test]
fn forces_move_the_emulated_cursor_the_right_way() {
    let (emu, clock) = start();
    let mut dev = Haply::connect(config_for(&emu), clock.clone()).unwrap();
    let before = emu.cursor("04AA").unwrap().position;
    // 2 N toward the operator (mo +X) and up (mo +Z).
    dev.set_force(Vector3::new(2.0, 0.0, 1.0)).unwrap();
    let start = dev.stats().state_frames;
    assert!(dev.wait_until(IDLE, |s| s.state_frames >= start + 200));
    let after = emu.cursor("04AA").unwrap();
    // In the service frame that is -Y (toward the operator) and +Z.
    assert!(after.position.y < before.y - 1e-3, "{after:?}");
    assert!(after.position.z > before.z + 1e-4, "{after:?}");
    assert!((after.position.x - before.x).abs() < 1e-12, "{after:?}");
    assert_eq!(after.force, Vec3::new(0.0, -2.0, 1.0));
    // And the driver sees it in mo.
    clock.advance(MS);
    fresh(&dev, &clock);
    let s = dev.sample().unwrap();
    assert!(s.pose.translation.x > 1e-3, "{s:?}");
    assert!(s.velocity.x > 0.0 && s.velocity.z > 0.0, "{s:?}");
    assert!(s.velocity.y.abs() < 1e-12, "{s:?}");
}

#[test]
fn forces_beyond_the_limit_are_refused_and_the_previous_force_stays() {
    let (emu, clock) = start();
    let mut dev = Haply::connect(config_for(&emu), clock).unwrap();
    dev.set_force(Vector3::new(0.0, 1.0, 0.0)).unwrap();
    let e = dev.set_force(Vector3::new(0.0, 10.0, 0.0)).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::LimitExceeded);
    let e = dev.set_force(Vector3::new(f64::NAN, 0.0, 0.0)).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Rejected);
    let start = emu.stats().forces_applied;
    assert!(emu.wait_until(IDLE, |s| s.forces_applied >= start + 5));
    // mo +Y (the operator's right) is service +X.
    let f = emu.cursor("04AA").unwrap().force;
    assert_eq!(f, Vec3::new(1.0, 0.0, 0.0));
}

#[test]
fn malformed_and_unknown_frames_are_counted_and_ignored() {
    let (emu, clock) = start();
    let mut dev = Haply::connect(config_for(&emu), clock.clone()).unwrap();
    emu.send_raw("this is not json");
    emu.send_raw(r#"{"inverse3":[{"device_id":"04AA","state":{"cursor_position":"up"}}]}"#);
    emu.send_raw(r#"{"event":"device_connected"}"#);
    emu.send_raw(r#"{"inverse3":[{"device_id":"9999","state":{}}]}"#);
    assert!(dev.wait_until(IDLE, |s| s.malformed >= 2
        && s.unknown >= 1
        && s.missing_device >= 1));
    // The loop keeps ticking after them and the driver still samples.
    let start = dev.stats().state_frames;
    assert!(dev.wait_until(IDLE, |s| s.state_frames >= start + 10));
    clock.advance(MS);
    fresh(&dev, &clock);
    dev.sample().unwrap();
    let s = dev.stats();
    assert_eq!((s.malformed, s.unknown, s.missing_device), (2, 1, 1));
    assert!(s.link_up);
}

#[test]
fn a_dropped_connection_is_disconnected_without_waiting_on_the_clock() {
    let (emu, clock) = start();
    let mut dev = Haply::connect(config_for(&emu), clock.clone()).unwrap();
    fresh(&dev, &clock);
    dev.sample().unwrap();
    // The first connection's handshake has arrived before the drop.
    assert!(emu.wait_until(IDLE, |s| s.session_messages >= 1));
    emu.drop_connection();
    assert!(dev.wait_until(IDLE, |s| !s.link_up));
    let e = dev.sample().unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Disconnected);
    assert!(matches!(e, HaplyError::LinkEnded { .. }), "{e:?}");
    // It stays so until reconnect().
    clock.advance(MS);
    assert_eq!(dev.sample().unwrap_err().kind(), ErrorKind::Disconnected);

    // Reconnection: a fresh inventory, the same device, a zero force to start with.
    dev.set_force(Vector3::new(1.0, 0.0, 0.0)).unwrap();
    dev.reconnect().unwrap();
    assert_eq!(dev.device_id(), "04AA");
    assert_eq!(dev.session_id(), Some(2));
    fresh(&dev, &clock);
    dev.sample().unwrap();
    assert_eq!(dev.stats().connections, 2);
    assert!(emu.wait_until(IDLE, |s| s.session_messages >= 2));
    assert_eq!(emu.cursor("04AA").unwrap().force, Vec3::ZERO);
}

#[test]
fn a_silent_service_is_stale_then_disconnected_on_the_manual_clock() {
    let (emu, clock) = start();
    let mut dev = Haply::connect(config_for(&emu), clock.clone()).unwrap();
    fresh(&dev, &clock);
    let sent = emu.pause();
    // Every frame sent before the pause has arrived: no state can come any more.
    assert!(dev.wait_until(IDLE, |s| s.frames_received >= sent));
    assert_eq!(dev.stats().frames_received, sent);
    dev.sample().unwrap();

    let config = dev.config().clone();
    clock.advance(config.stale_after() + MS);
    let e = dev.sample().unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Timeout, "{e:?}");

    // Disconnected within the configured bound of device time.
    clock.advance(config.disconnect_after() - config.stale_after());
    let e = dev.sample().unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Disconnected, "{e:?}");
    assert!(matches!(e, HaplyError::Silent { .. }));
    assert!(dev.stats().link_up);

    // The service answering again heals it (the socket never closed).
    emu.resume();
    fresh(&dev, &clock);
    dev.sample().unwrap();
}

#[test]
fn a_dropped_driver_closes_its_socket() {
    let (emu, clock) = start();
    let dev = Haply::connect(config_for(&emu), clock).unwrap();
    assert!(emu.wait_until(IDLE, |s| s.connected));
    drop(dev);
    assert!(emu.wait_until(IDLE, |s| !s.connected));
}

#[test]
fn passes_the_hal_haptic_contract() {
    let (emu, clock) = start();
    let mut dev = Haply::connect(config_for(&emu), clock.clone()).unwrap();
    fresh(&dev, &clock);
    let monitor = dev.monitor();
    // One harness step: device time passes, then the driver holds a state of the new time.
    let mut harness = |dt: Duration| {
        clock.advance(dt);
        assert!(monitor.wait_for_state_at(clock.now(), IDLE));
    };
    let report =
        contract::haptic_device(&mut dev, &mut harness, &HapticOptions::default()).unwrap();
    assert!(!report.passed.is_empty(), "{report:?}");
    assert!(emu.stats().forces_applied > 0);
}

// ---------------------------------------------------------------------------------------------
// Force freshness and the emulator's bounds

#[test]
fn a_force_not_renewed_within_command_timeout_goes_to_zero_and_a_fresh_one_resumes() {
    let (emu, clock) = start();
    let mut dev = Haply::connect(config_for(&emu), clock.clone()).unwrap();
    let timeout = dev.config().command_timeout();
    assert_eq!(timeout, Duration::from_millis(50));
    // mo +Z is service +Z.
    dev.set_force(Vector3::new(0.0, 0.0, 2.0)).unwrap();
    assert!(emu.wait_for_cursor("04AA", IDLE, |c| c.commanded == Vec3::new(0.0, 0.0, 2.0)));
    // Exactly the timeout is still fresh: the service keeps getting the force.
    clock.advance(timeout);
    let sent = dev.stats().commands_sent;
    assert!(dev.wait_until(IDLE, |s| s.commands_sent >= sent + 5));
    assert_eq!(
        emu.cursor("04AA").unwrap().commanded,
        Vec3::new(0.0, 0.0, 2.0)
    );
    assert_eq!(dev.stats().force_timeouts, 0);
    // The controller stalls past it: the I/O thread sends zero on its own.
    clock.advance(MS);
    assert!(emu.wait_for_cursor("04AA", IDLE, |c| c.commanded == Vec3::ZERO));
    let s = dev.stats();
    assert_eq!(s.force_timeouts, 1, "{s:?}");
    assert!(s.force_expired);
    // A fresh force resumes.
    dev.set_force(Vector3::new(0.0, 0.0, 1.0)).unwrap();
    assert!(emu.wait_for_cursor("04AA", IDLE, |c| c.commanded == Vec3::new(0.0, 0.0, 1.0)));
    assert!(!dev.stats().force_expired);
    assert_eq!(dev.stats().force_timeouts, 1);
}

#[test]
fn command_timeout_is_a_checked_key() {
    let c: HaplyConfig = toml::from_str("command_timeout = 0.2").unwrap();
    c.validate().unwrap();
    assert_eq!(c.command_timeout(), Duration::from_millis(200));
    for bad in [
        "command_timeout = 0.0",
        "command_timeout = 1.5",
        "command_timeout = -1.0",
    ] {
        let c: HaplyConfig = toml::from_str(bad).unwrap();
        assert_eq!(c.validate().unwrap_err().key, "command_timeout", "{bad}");
    }
}

#[test]
fn a_dropped_driver_leaves_the_service_a_zero_force() {
    let (emu, clock) = start();
    let mut dev = Haply::connect(config_for(&emu), clock).unwrap();
    dev.set_force(Vector3::new(0.0, 0.0, 2.0)).unwrap();
    assert!(emu.wait_for_cursor("04AA", IDLE, |c| c.commanded.z == 2.0));
    drop(dev);
    assert!(emu.wait_until(IDLE, |s| !s.connected));
    assert_eq!(emu.cursor("04AA").unwrap().commanded, Vec3::ZERO);
}

/// Opens a raw WebSocket to the emulator and reads its inventory.
fn raw_client(
    emu: &HaplyServiceEmulator,
) -> tokio_tungstenite::tungstenite::WebSocket<
    tokio_tungstenite::tungstenite::stream::MaybeTlsStream<std::net::TcpStream>,
> {
    let (mut ws, _) = tokio_tungstenite::tungstenite::connect(emu.url()).unwrap();
    let inventory = ws.read().unwrap();
    assert!(inventory.is_text());
    ws
}

#[test]
fn a_huge_force_is_clamped_so_later_clients_still_get_finite_states() {
    let (emu, clock) = start();
    let mut ws = raw_client(&emu);
    let huge = r#"{"inverse3":[{"device_id":"04AA","commands":{"set_cursor_force":{"vector":{"x":1e308,"y":-1e308,"z":1e308}}}}]}"#;
    for _ in 0..20 {
        ws.send(tokio_tungstenite::tungstenite::Message::text(huge))
            .unwrap();
        let frame = ws.read().unwrap();
        let frame = parse_service_frame(frame.to_text().unwrap()).unwrap();
        let p = frame
            .device("04AA")
            .unwrap()
            .state
            .as_ref()
            .unwrap()
            .cursor_position
            .unwrap();
        assert!(
            p.x.is_finite() && p.y.is_finite() && p.z.is_finite(),
            "{p:?}"
        );
    }
    let stats = emu.stats();
    assert_eq!(stats.forces_clamped, 20, "{stats:?}");
    let c = emu.cursor("04AA").unwrap();
    let max = HaplyEmulatorConfig::default().max_force;
    let norm = (c.commanded.x.powi(2) + c.commanded.y.powi(2) + c.commanded.z.powi(2)).sqrt();
    assert!((norm - max).abs() < 1e-9, "{c:?}");
    // Direction kept.
    assert!(c.commanded.x > 0.0 && c.commanded.y < 0.0 && c.commanded.z > 0.0);
    // Out-of-range numbers are no JSON number at all: counted as malformed, still answered.
    ws.send(tokio_tungstenite::tungstenite::Message::text(
        r#"{"inverse3":[{"device_id":"04AA","commands":{"set_cursor_force":{"vector":{"x":1e400,"y":0,"z":0}}}}]}"#,
    ))
    .unwrap();
    ws.read().unwrap();
    assert_eq!(emu.stats().malformed_received, 1);
    ws.close(None).unwrap();
    drop(ws);
    assert!(emu.wait_until(IDLE, |s| !s.connected));

    // The next client gets a working device.
    let mut dev = Haply::connect(config_for(&emu), clock.clone()).unwrap();
    fresh(&dev, &clock);
    let s = dev.sample().unwrap();
    assert!(
        s.pose.translation.vector.iter().all(|v| v.is_finite()),
        "{s:?}"
    );
    assert_eq!(dev.stats().malformed, 0);
}
