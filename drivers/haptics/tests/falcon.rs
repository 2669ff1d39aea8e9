//! The Novint Falcon: golden packets, kinematics properties, and the driver against its
//! emulator over a pseudo-terminal, on a hand-advanced clock.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use core::time::Duration;
use std::cell::RefCell;
use std::path::PathBuf;
use std::rc::Rc;

use proptest::prelude::*;
use tandem_hal::contract::{self, HapticOptions};
use tandem_hal::{
    Clock, Error as _, ErrorKind, ErrorType, HapticDevice, HapticInfo, HapticSample, ManualClock,
    Vector3,
};
use tandem_haptics::falcon::kinematics::{self, WORKSPACE_CENTER};
use tandem_haptics::falcon::{
    BringUpStep, Falcon, FalconCommand, FalconConfig, FalconError, FalconStatus, GripButtons, Leds,
    PacketReader,
};
use tandem_haptics_emulator::falcon::{EmulatorPhase, FalconEmulator, FalconEmulatorConfig};

const MS: Duration = Duration::from_millis(1);
/// A failsafe for blocking reads, never a synchronisation.
const FAILSAFE: Duration = Duration::from_secs(2);

// ---------------------------------------------------------------- codec

#[test]
fn golden_command_packet() {
    let command = FalconCommand {
        motor: [1, -1, 0x1234],
        leds: Leds {
            green: true,
            blue: false,
            red: true,
        },
        homing: true,
    };
    let bytes = command.encode();
    assert_eq!(&bytes, b"<BAAAPPPPEDCBLA>");
    assert_eq!(FalconCommand::decode(&bytes).unwrap(), command);
    assert_eq!(&FalconCommand::default().encode(), b"<AAAAAAAAAAAAAA>");
    let blue = FalconCommand {
        leds: Leds {
            blue: true,
            ..Leds::OFF
        },
        ..FalconCommand::default()
    };
    assert_eq!(blue.encode()[13], 0x41 + 0x4);
}

#[test]
fn golden_status_packet() {
    let mut bytes = *b"<OPPPAABAPPPH_A>";
    bytes[13] = 0x41 + 0x74; // centre button, all three homed
    let status = FalconStatus::decode(&bytes).unwrap();
    assert_eq!(status.encoder, [-2, 0x0100, i16::MAX]);
    assert_eq!(status.buttons, GripButtons::CENTER);
    assert!(status.buttons.contains(GripButtons::CENTER));
    assert!(!status.buttons.contains(GripButtons::PLUS));
    assert_eq!(status.homed, [true, true, true]);
    assert!(status.is_homed());
    assert_eq!(status.encode(), bytes);
    // Byte 14 is unused on the device side: ignored.
    let mut other = bytes;
    other[14] = 0x7A;
    assert_eq!(FalconStatus::decode(&other).unwrap(), status);
    let partly = FalconStatus {
        homed: [true, false, true],
        buttons: GripButtons::PLUS.with(GripButtons::MINUS),
        ..status
    };
    assert_eq!(partly.encode()[13], 0x41 + 0x50 + 0x09);
    assert!(!partly.is_homed());
}

#[test]
fn bad_packets_are_refused_not_panicked_on() {
    use tandem_haptics::falcon::CodecError;
    let good = FalconStatus::default().encode();
    assert_eq!(
        FalconStatus::decode(&good[..15]),
        Err(CodecError::Length { len: 15 })
    );
    let mut framing = good;
    framing[15] = b'x';
    assert!(matches!(
        FalconStatus::decode(&framing),
        Err(CodecError::Framing { last: b'x', .. })
    ));
    let mut nibble = good;
    nibble[6] = 0x40;
    assert_eq!(
        FalconStatus::decode(&nibble),
        Err(CodecError::Payload {
            index: 6,
            value: 0x40
        })
    );
    let mut info = good;
    info[13] = 0xC1;
    assert!(FalconStatus::decode(&info).is_err());
    let mut command = FalconCommand::default().encode();
    command[13] = 0x51;
    assert!(FalconCommand::decode(&command).is_err());
}

#[test]
fn reader_resynchronises_after_garbage() {
    let packet = FalconStatus {
        encoder: [10, -20, 30],
        ..FalconStatus::default()
    }
    .encode();
    let mut stream = Vec::new();
    stream.extend_from_slice(b"\x00\xffzz"); // noise
    stream.extend_from_slice(&packet[..9]); // a packet cut short
    stream.extend_from_slice(&packet); // a whole one
    let mut bad = packet;
    bad[15] = b'<'; // a broken end that starts the next one
    stream.extend_from_slice(&bad[..15]);
    stream.push(b'!');
    stream.extend_from_slice(&packet);
    let mut reader = PacketReader::status();
    let mut found = Vec::new();
    reader.push_all(&stream, |p| found.push(p));
    assert_eq!(found.len(), 2);
    assert!(found.iter().all(|p| p.encoder == [10, -20, 30]));
    let stats = reader.stats();
    assert_eq!(stats.packets, 2);
    assert_eq!(stats.malformed, 2);
    assert_eq!(stats.skipped_bytes, 4 + 9 + 15 + 1);
}

proptest! {
    #[test]
    fn codec_round_trips(
        motor in any::<[i16; 3]>(), bits in 0u8..16, encoder in any::<[i16; 3]>(), info in 0u8..0x80
    ) {
        let command = FalconCommand {
            motor,
            leds: Leds { green: bits & 2 != 0, blue: bits & 4 != 0, red: bits & 8 != 0 },
            homing: bits & 1 != 0,
        };
        prop_assert_eq!(FalconCommand::decode(&command.encode()).unwrap(), command);
        let status = FalconStatus {
            encoder,
            buttons: GripButtons(info & 0xF),
            homed: [info & 0x10 != 0, info & 0x20 != 0, info & 0x40 != 0],
        };
        prop_assert_eq!(FalconStatus::decode(&status.encode()).unwrap(), status);
    }

    #[test]
    fn reader_survives_any_bytes_and_finds_packets_between_garbage(
        garbage in proptest::collection::vec(any::<u8>(), 0..200),
        encoder in any::<[i16; 3]>(),
    ) {
        let packet = FalconStatus { encoder, ..FalconStatus::default() }.encode();
        let mut reader = PacketReader::status();
        reader.push_all(&garbage, |_| {});
        // However the garbage left the reader, a start byte resynchronises it.
        let mut found = Vec::new();
        reader.push_all(&packet, |p| found.push(p));
        reader.push_all(&packet, |p| found.push(p));
        prop_assert!(!found.is_empty());
        prop_assert!(found.iter().all(|p| p.encoder == encoder));
    }
}

// ---------------------------------------------------------------- kinematics

fn cube() -> impl Strategy<Value = Vector3<f64>> {
    let h = 0.035;
    (-h..h, -h..h, -h..h).prop_map(|(x, y, z)| WORKSPACE_CENTER + Vector3::new(x, y, z))
}

proptest! {
    #[test]
    fn forward_inverts_inverse(p in cube()) {
        let theta = kinematics::inverse(&p).unwrap();
        let back = kinematics::forward(&theta).unwrap();
        prop_assert!((back - p).norm() < 1e-9, "{p:?} -> {theta:?} -> {back:?}");
    }

    #[test]
    fn jacobian_matches_finite_differences(p in cube()) {
        let j = kinematics::jacobian(&p).unwrap();
        let theta = kinematics::inverse(&p).unwrap();
        let h = 1e-6;
        for i in 0..3 {
            let mut plus = theta;
            let mut minus = theta;
            plus[i] += h;
            minus[i] -= h;
            let column = (kinematics::forward_from(&plus, &p).unwrap()
                - kinematics::forward_from(&minus, &p).unwrap())
                / (2.0 * h);
            let error = (column - j.column(i)).norm();
            prop_assert!(error < 1e-5 * (1.0 + column.norm()), "column {i}: {column:?} vs {:?}", j.column(i));
        }
    }

    #[test]
    fn torques_are_the_jacobian_transpose(p in cube(), f in (-8.0..8.0, -8.0..8.0, -8.0..8.0)) {
        let force = Vector3::new(f.0, f.1, f.2);
        let tau = kinematics::torques(&p, &force).unwrap();
        // Virtual work: τ · dθ = F · dp for any small motion.
        let j = kinematics::jacobian(&p).unwrap();
        let dtheta = Vector3::new(1e-3, -2e-3, 0.5e-3);
        prop_assert!((tau.dot(&dtheta) - force.dot(&(j * dtheta))).abs() < 1e-9);
        let back = kinematics::force_from_torques(&p, &tau).unwrap();
        prop_assert!((back - force).norm() < 1e-6);
    }

    #[test]
    fn encoder_angles_round_trip(count in any::<i16>()) {
        prop_assert_eq!(kinematics::angle_to_encoder(kinematics::encoder_to_angle(count)), count);
    }
}

#[test]
fn encoder_scale_is_libnifalcons() {
    assert!((kinematics::DEGREES_PER_COUNT - 0.036_43).abs() < 1e-4);
    assert!((kinematics::encoder_to_angle(0).to_degrees() - 35.0).abs() < 1e-12);
}

#[test]
fn motor_commands_keep_direction_and_saturate() {
    let tau = Vector3::new(0.1, -0.2, 0.05);
    assert_eq!(kinematics::motor_commands(&tau), [-1000, 2000, -500]);
    // Far beyond an i16: scaled together, the largest at the limit, the ratios kept.
    let big = kinematics::motor_commands(&Vector3::new(10.0, -20.0, 5.0));
    assert_eq!(big[1], i16::MAX);
    assert_eq!(big[0], -(i16::MAX / 2) - 1);
    assert!((i32::from(big[2]) + i32::from(i16::MAX) / 4).abs() <= 1);
    assert_eq!(
        kinematics::motor_commands(&Vector3::new(f64::NAN, 0.0, 0.0))[1],
        0
    );
    assert_eq!(kinematics::saturate_i16(1e9), i16::MAX);
    assert_eq!(kinematics::saturate_i16(-1e9), i16::MIN);
    let back = kinematics::torques_from_motor(&[-1000, 2000, -500]);
    assert!((back - tau).norm() < 1e-12);
}

#[test]
fn out_of_reach_is_an_error() {
    let far = WORKSPACE_CENTER + Vector3::new(0.0, 0.0, 0.2);
    assert!(matches!(
        kinematics::inverse(&far),
        Err(kinematics::KinematicsError::Unreachable { .. })
    ));
}

// ---------------------------------------------------------------- configuration

#[test]
fn config_defaults_parse_and_validate() {
    let config = FalconConfig::default();
    assert_eq!(config.port, "/dev/tandem-falcon");
    assert!(config.validate().is_ok());
    #[derive(Debug, serde::Deserialize)]
    struct Rig {
        haptic: Haptic,
    }
    #[derive(Debug, serde::Deserialize)]
    struct Haptic {
        falcon: FalconConfig,
    }
    let rig: Rig = toml::from_str(
        "[haptic.falcon]\nport = \"/dev/ttyUSB3\"\nfirmware = \"/opt/fw.bin\"\nmax_force = 5.0\n",
    )
    .unwrap();
    assert_eq!(rig.haptic.falcon.port, "/dev/ttyUSB3");
    assert_eq!(rig.haptic.falcon.max_force, 5.0);
    assert_eq!(rig.haptic.falcon.stale_after, 0.02);
    let unknown = toml::from_str::<Rig>("[haptic.falcon]\nbaud = 9600\n");
    assert!(unknown.unwrap_err().to_string().contains("baud"));
    let mut bad = FalconConfig::default();
    bad.max_force = 20.0;
    assert_eq!(bad.validate().unwrap_err().key, "max_force");
    let mut bad = FalconConfig::default();
    bad.disconnect_after = 0.001;
    assert_eq!(bad.validate().unwrap_err().key, "disconnect_after");
}

#[test]
fn device_axes_map_into_mo() {
    let t = FalconConfig::default().device_in_mo();
    let c = nalgebra::Point3::from(WORKSPACE_CENTER);
    let at = |d: Vector3<f64>| (t * (c + d)).coords;
    assert!(at(Vector3::zeros()).norm() < 1e-12);
    // Device z (toward the user) is mo X, device x (right) is mo Y, device y (up) is mo Z.
    assert!((at(Vector3::new(0.0, 0.0, 0.01)) - Vector3::new(0.01, 0.0, 0.0)).norm() < 1e-12);
    assert!((at(Vector3::new(0.01, 0.0, 0.0)) - Vector3::new(0.0, 0.01, 0.0)).norm() < 1e-12);
    assert!((at(Vector3::new(0.0, 0.01, 0.0)) - Vector3::new(0.0, 0.0, 0.01)).norm() < 1e-12);
    let mut turned = FalconConfig::default();
    turned.yaw_deg = 90.0;
    let t = turned.device_in_mo();
    let toward_user = (t * (c + Vector3::new(0.0, 0.0, 0.01))).coords;
    assert!((toward_user - Vector3::new(0.0, 0.01, 0.0)).norm() < 1e-12);
}

// ---------------------------------------------------------------- driver against the emulator

fn firmware_blob(len: usize, seed: u32) -> Vec<u8> {
    // A deterministic stand-in for Novint's blob (never shipped): an LCG's bytes.
    let mut x = seed;
    (0..len)
        .map(|_| {
            x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (x >> 24) as u8
        })
        .collect()
}

fn firmware_file(name: &str, blob: &[u8]) -> PathBuf {
    let path =
        std::env::temp_dir().join(format!("tandem-falcon-{}-{name}.bin", std::process::id()));
    std::fs::write(&path, blob).unwrap();
    path
}

struct Rig {
    emulator: FalconEmulator,
    falcon: Falcon<ManualClock>,
    clock: ManualClock,
}

fn rig(name: &str) -> Rig {
    rig_with(name, |_| {})
}

fn rig_with(name: &str, tweak: impl FnOnce(&mut FalconConfig)) -> Rig {
    let blob = firmware_blob(8492, 7);
    let path = firmware_file(name, &blob);
    let emulator = FalconEmulator::bind(FalconEmulatorConfig::new(blob)).unwrap();
    let mut config = FalconConfig::new(emulator.path(), &path);
    config.reply_timeout = FAILSAFE.as_secs_f64();
    tweak(&mut config);
    let clock = ManualClock::new();
    let falcon = Falcon::connect(&config, clock.clone()).unwrap();
    std::fs::remove_file(&path).unwrap();
    Rig {
        emulator,
        falcon,
        clock,
    }
}

impl Rig {
    /// One millisecond: the clock moves, then one packet goes out and its answer comes back.
    fn step(&mut self) {
        self.clock.advance(MS);
        assert!(
            self.falcon.exchange(FAILSAFE),
            "no answer from the emulator"
        );
    }

    fn steps(&mut self, n: usize) {
        for _ in 0..n {
            self.step();
        }
    }

    fn home(&mut self) {
        for _ in 0..100 {
            if self.falcon.is_homed() {
                // One more so the first homed packet is followed by a homed command.
                self.step();
                return;
            }
            self.step();
        }
        panic!("not homed after 100 packets");
    }
}

#[test]
fn bring_up_uploads_the_firmware_and_reaches_normal_mode() {
    let rig = rig("bringup");
    let report = rig.falcon.bring_up_report();
    assert_eq!(report.firmware_bytes, 8492);
    assert_eq!(report.firmware_attempts, 1);
    assert_eq!(report.handshake_attempts, 1);
    assert_eq!(report.normal_mode_attempts, 1);
    // A pseudo-terminal has neither modem lines nor a latency timer.
    assert!(!report.modem_lines);
    assert!(!report.latency_timer);
    let state = rig.emulator.state();
    assert_eq!(state.phase, EmulatorPhase::Normal);
    assert_eq!(state.handshakes, 1);
    assert!(state.firmware_ok);
    assert_eq!(state.firmware_received, 8492);
    assert_eq!(state.packets, 1);
    assert_eq!(rig.falcon.stats().received, 1);
}

#[test]
fn reopening_runs_the_bring_up_again() {
    let rig = rig("reopen");
    let Rig {
        emulator, falcon, ..
    } = rig;
    drop(falcon);
    let blob = firmware_blob(8492, 7);
    let path = firmware_file("reopen2", &blob);
    let mut config = FalconConfig::new(emulator.path(), &path);
    config.reply_timeout = FAILSAFE.as_secs_f64();
    let falcon = Falcon::connect(&config, ManualClock::new()).unwrap();
    std::fs::remove_file(&path).unwrap();
    assert_eq!(emulator.state().handshakes, 2);
    assert!(emulator.state().firmware_ok);
    drop(falcon);
}

#[test]
fn missing_firmware_names_the_path() {
    let emulator = FalconEmulator::bind(FalconEmulatorConfig::new(vec![1, 2, 3])).unwrap();
    let config = FalconConfig::new(emulator.path(), "/nonexistent/tandem/falcon_fw.bin");
    let error = Falcon::connect(&config, ManualClock::new()).unwrap_err();
    assert!(matches!(error, FalconError::FirmwareMissing { .. }));
    let message = error.to_string();
    assert!(
        message.contains("/nonexistent/tandem/falcon_fw.bin"),
        "{message}"
    );
    assert!(message.contains("not shipped"), "{message}");
    assert_eq!(error.kind(), ErrorKind::Rejected);
    // Nothing reached the device.
    assert_eq!(emulator.state().handshakes, 0);
}

#[test]
fn missing_port_is_disconnected() {
    let path = firmware_file("noport", &[1, 2, 3]);
    let config = FalconConfig::new("/dev/tandem-falcon-does-not-exist", &path);
    let error = Falcon::connect(&config, ManualClock::new()).unwrap_err();
    std::fs::remove_file(&path).unwrap();
    assert!(matches!(error, FalconError::Open { .. }));
    assert_eq!(error.kind(), ErrorKind::Disconnected);
}

#[test]
fn a_silent_device_fails_the_handshake_after_its_attempts() {
    // The emulator answers nothing before its handshake; a wrong one here: no emulator at all
    // on the other end of a pair we hold open.
    let (_master, slave) = serialport::TTYPort::pair().unwrap();
    use serialport::SerialPort as _;
    let path = firmware_file("silent", &[1, 2, 3]);
    let mut config = FalconConfig::new(slave.name().unwrap(), &path);
    config.reply_timeout = 0.002;
    config.handshake_attempts = 3;
    config.firmware_attempts = 2;
    let error = Falcon::connect(&config, ManualClock::new()).unwrap_err();
    std::fs::remove_file(&path).unwrap();
    assert!(
        matches!(
            error,
            FalconError::NoAnswer {
                step: BringUpStep::Handshake,
                attempts: 3,
                ..
            }
        ),
        "{error:?}"
    );
    assert_eq!(error.kind(), ErrorKind::Timeout);
}

#[test]
fn homing_then_samples_in_mo() {
    let mut rig = rig("homing");
    // Before homing: refused, homing bit and the red LED on.
    let error = rig.falcon.sample().unwrap_err();
    assert!(matches!(error, FalconError::NotHomed { .. }), "{error:?}");
    assert_eq!(error.kind(), ErrorKind::Rejected);
    rig.step();
    let state = rig.emulator.state();
    assert!(state.homing);
    assert!(state.leds.red && !state.leds.green);
    rig.home();
    let state = rig.emulator.state();
    assert!(state.homed);
    assert!(!state.homing, "homing bit still set once homed");
    assert!(state.leds.green && !state.leds.red);

    // The hand holds the grip at the workspace centre: the mo origin.
    let sample = rig.falcon.sample().unwrap();
    assert!(sample.pose.translation.vector.norm() < 2e-4, "{sample:?}");
    assert_eq!(sample.stamp, rig.clock.now());

    // Device right (+x) is mo +Y, device up (+y) is mo +Z, toward the user (+z) is mo +X.
    for (device, mo) in [
        (Vector3::new(0.02, 0.0, 0.0), Vector3::new(0.0, 0.02, 0.0)),
        (Vector3::new(0.0, 0.02, 0.0), Vector3::new(0.0, 0.0, 0.02)),
        (Vector3::new(0.0, 0.0, 0.02), Vector3::new(0.02, 0.0, 0.0)),
        (
            Vector3::new(-0.01, 0.015, -0.02),
            Vector3::new(-0.02, -0.01, 0.015),
        ),
    ] {
        rig.emulator.set_anchor(WORKSPACE_CENTER + device);
        let mut moving = Vector3::zeros();
        for i in 0..600 {
            rig.step();
            if i == 20 {
                moving = rig.falcon.sample().unwrap().velocity;
            }
        }
        let sample = rig.falcon.sample().unwrap();
        let error = (sample.pose.translation.vector - mo).norm();
        assert!(error < 3e-4, "anchor {device:?}: {sample:?}");
        // Early on, the tip moves toward the new anchor.
        assert!(moving.dot(&mo) > 0.0, "velocity {moving:?} toward {mo:?}");
        assert!(
            sample.velocity.norm() < 0.02,
            "still moving: {:?}",
            sample.velocity
        );
        rig.emulator.set_anchor(WORKSPACE_CENTER);
        rig.steps(600);
    }
}

#[test]
fn buttons_reach_the_sample() {
    let mut rig = rig("buttons");
    rig.home();
    assert!(!rig.falcon.sample().unwrap().buttons.primary);
    rig.emulator
        .set_buttons(GripButtons::CENTER.with(GripButtons::MINUS));
    rig.step();
    let buttons = rig.falcon.sample().unwrap().buttons;
    assert!(buttons.primary && !buttons.secondary && !buttons.docked);
    assert!(rig.falcon.grip_buttons().contains(GripButtons::MINUS));
    rig.emulator.set_buttons(GripButtons::FORWARD);
    rig.step();
    let buttons = rig.falcon.sample().unwrap().buttons;
    assert!(!buttons.primary && buttons.secondary);
}

#[test]
fn forces_move_the_tip_the_right_way() {
    // Each force is held for 800 steps of 1 ms without renewal: longer than the default
    // command_timeout.
    let mut rig = rig_with("forces", |c| c.command_timeout = 1.0);
    // No force before homing: the kinematics would be wrong.
    rig.falcon.set_force(Vector3::new(3.0, 0.0, 0.0)).unwrap();
    rig.step();
    assert_eq!(rig.emulator.state().motor, [0, 0, 0]);
    rig.falcon.set_force(Vector3::zeros()).unwrap();
    rig.home();
    rig.steps(50);
    let stiffness = 150.0; // the emulator's hand
    for force in [
        Vector3::new(3.0, 0.0, 0.0),
        Vector3::new(0.0, -3.0, 0.0),
        Vector3::new(0.0, 0.0, 3.0),
        Vector3::new(1.5, 2.0, -1.0),
    ] {
        rig.falcon.set_force(force).unwrap();
        rig.steps(800);
        assert_ne!(rig.emulator.state().motor, [0, 0, 0]);
        let at = rig.falcon.sample().unwrap().pose.translation.vector;
        // At rest the hand's spring balances the force: x = F / k, in mo.
        let expected = force / stiffness;
        assert!(
            (at - expected).norm() < 0.1 * expected.norm() + 3e-4,
            "force {force:?}: tip at {at:?}, expected {expected:?}"
        );
        rig.falcon.set_force(Vector3::zeros()).unwrap();
        rig.steps(800);
    }
    // The limits of the trait.
    let beyond = rig
        .falcon
        .set_force(Vector3::new(0.0, 0.0, 9.0))
        .unwrap_err();
    assert_eq!(beyond.kind(), ErrorKind::LimitExceeded);
    let nan = rig
        .falcon
        .set_force(Vector3::new(f64::NAN, 0.0, 0.0))
        .unwrap_err();
    assert_eq!(nan.kind(), ErrorKind::Rejected);
    assert_eq!(rig.falcon.session().force(), Vector3::zeros());
}

#[test]
fn malformed_bytes_are_counted_and_ignored() {
    let mut rig = rig("malformed");
    rig.home();
    let before = rig.falcon.stats();
    rig.emulator.inject(b"\x00\x01garbage<AAAA"); // noise and a packet cut short
    rig.step();
    let mut broken = FalconStatus::default().encode();
    broken[4] = 0x20;
    rig.emulator.inject(&broken);
    rig.step();
    let stats = rig.falcon.stats();
    assert_eq!(stats.malformed - before.malformed, 2, "{stats:?}");
    assert!(stats.skipped_bytes - before.skipped_bytes >= 9 + 5 + 16);
    assert_eq!(stats.received - before.received, 2);
    assert!(rig.falcon.sample().unwrap().pose.translation.vector.norm() < 2e-4);
}

#[test]
fn unplugged_emulator_is_disconnected_at_once() {
    let mut rig = rig("unplug");
    rig.home();
    rig.falcon.sample().unwrap();
    let Rig {
        emulator,
        mut falcon,
        clock,
    } = rig;
    emulator.disconnect();
    clock.advance(MS);
    falcon.pump();
    let error = falcon.sample().unwrap_err();
    assert!(matches!(error, FalconError::LinkLost { .. }), "{error:?}");
    assert_eq!(error.kind(), ErrorKind::Disconnected);
    // Latched.
    assert_eq!(falcon.pump(), 0);
    assert!(!falcon.exchange(MS));
    assert_eq!(falcon.sample().unwrap_err().kind(), ErrorKind::Disconnected);
}

#[test]
fn silent_emulator_is_stale_then_disconnected_within_the_timeout() {
    let mut rig = rig("silent");
    rig.home();
    rig.emulator.set_silent(true);
    // Stale after stale_after (20 ms), disconnected after disconnect_after (100 ms), on the
    // manual clock; pump never blocks meanwhile.
    let mut kinds = Vec::new();
    for _ in 0..101 {
        rig.clock.advance(MS);
        rig.falcon.pump();
        kinds.push(rig.falcon.sample().map(|_| ()).map_err(|e| e.kind()));
    }
    assert!(kinds[..20].iter().all(Result::is_ok), "{kinds:?}");
    assert!(
        kinds[20..100].iter().all(|k| *k == Err(ErrorKind::Timeout)),
        "{kinds:?}"
    );
    assert_eq!(kinds[100], Err(ErrorKind::Disconnected));
    let stats = rig.falcon.stats();
    assert!(stats.resent > 0, "{stats:?}");
    // It comes back when the device answers again.
    rig.emulator.set_silent(false);
    rig.step();
    rig.falcon.sample().unwrap();
}

#[test]
fn pump_is_host_driven() {
    let mut rig = rig("pump");
    rig.home();
    // A device that does not answer: one packet out, then nothing until resend_after.
    rig.emulator.set_silent(true);
    let before = rig.falcon.stats();
    rig.falcon.pump();
    rig.falcon.pump();
    assert_eq!(rig.falcon.stats().sent, before.sent + 1);
    rig.clock.advance(Duration::from_millis(4));
    rig.falcon.pump();
    assert_eq!(rig.falcon.stats().sent, before.sent + 1);
    rig.clock.advance(MS);
    rig.falcon.pump();
    let after = rig.falcon.stats();
    assert_eq!(after.sent, before.sent + 2);
    assert_eq!(after.resent, before.resent + 1);
}

/// The driver shared between the contract's device and its harness.
struct Shared(Rc<RefCell<Falcon<ManualClock>>>);

impl ErrorType for Shared {
    type Error = FalconError;
}

impl HapticDevice for Shared {
    fn sample(&mut self) -> Result<HapticSample, FalconError> {
        self.0.borrow_mut().sample()
    }
    fn set_force(&mut self, force: Vector3<f64>) -> Result<(), FalconError> {
        self.0.borrow_mut().set_force(force)
    }
    fn info(&self) -> HapticInfo {
        self.0.borrow().info()
    }
}

#[test]
fn falcon_passes_the_hal_contract() {
    let mut rig = rig("contract");
    rig.home();
    let Rig {
        emulator,
        falcon,
        clock,
    } = rig;
    let falcon = Rc::new(RefCell::new(falcon));
    let mut device = Shared(Rc::clone(&falcon));
    let mut harness = |dt: Duration| {
        clock.advance(dt);
        assert!(falcon.borrow_mut().exchange(FAILSAFE));
    };
    let report =
        contract::haptic_device(&mut device, &mut harness, &HapticOptions::default()).unwrap();
    assert_eq!(report.checks, 6, "{:?}", report.passed);
    assert_eq!(falcon.borrow().session().force(), Vector3::zeros());
    let info = device.info();
    assert_eq!(info.model, "Novint Falcon");
    assert!(!info.renders_torque);
    drop(emulator);
}

#[test]
fn spawned_driver_samples_and_stops() {
    let rig = rig_with("spawn", |c| c.require_homing = false);
    let Rig {
        emulator,
        falcon,
        clock,
    } = rig;
    let mut handle = falcon.spawn().unwrap();
    // The I/O thread runs the loop; the manual clock stands still, so the data stays fresh.
    let sample = handle.sample().unwrap();
    assert!(sample.pose.translation.vector.iter().all(|v| v.is_finite()));
    handle.set_force(Vector3::new(1.0, 0.0, 0.0)).unwrap();
    assert_eq!(handle.info().max_force, 8.0);
    emulator.disconnect();
    // The thread sees the hang-up and latches it; until it does, the clock bounds the wait.
    clock.advance(Duration::from_millis(101));
    assert_eq!(handle.sample().unwrap_err().kind(), ErrorKind::Disconnected);
    drop(handle);
}

// ---------------------------------------------------------------- force freshness

#[test]
fn a_force_not_renewed_within_command_timeout_is_zeroed_and_a_fresh_one_resumes() {
    let mut rig = rig("freshness");
    rig.home();
    assert_eq!(rig.falcon.session().config().command_timeout, 0.05);
    rig.falcon.set_force(Vector3::new(3.0, 0.0, 0.0)).unwrap();
    // 50 ms of packets without a new set_force: still fresh.
    rig.steps(50);
    assert_ne!(rig.emulator.state().motor, [0, 0, 0]);
    assert_eq!(rig.falcon.stats().force_timeouts, 0);
    // One more millisecond: the packet carries zero motor commands.
    rig.step();
    assert_eq!(rig.emulator.state().motor, [0, 0, 0]);
    assert_eq!(rig.falcon.stats().force_timeouts, 1);
    assert!(rig.falcon.session().force_expired());
    assert_eq!(rig.falcon.session().force(), Vector3::zeros());
    rig.steps(10);
    assert_eq!(rig.falcon.stats().force_timeouts, 1);
    // A fresh force resumes.
    rig.falcon.set_force(Vector3::new(3.0, 0.0, 0.0)).unwrap();
    rig.step();
    assert_ne!(rig.emulator.state().motor, [0, 0, 0]);
    assert!(!rig.falcon.session().force_expired());
}

#[test]
fn the_io_thread_zeroes_a_stale_force_and_leaves_zero_when_dropped() {
    let rig = rig_with("thread-freshness", |c| c.require_homing = false);
    let Rig {
        emulator,
        falcon,
        clock,
    } = rig;
    let mut handle = falcon.spawn().unwrap();
    handle.set_force(Vector3::new(2.0, 0.0, 0.0)).unwrap();
    assert!(emulator.wait_until(FAILSAFE, |s| s.motor != [0, 0, 0]));
    // The controller stalls: nobody calls set_force, the thread sees the clock pass.
    clock.advance(Duration::from_millis(51));
    assert!(emulator.wait_until(FAILSAFE, |s| s.motor == [0, 0, 0]));
    assert_eq!(handle.stats().force_timeouts, 1);
    assert!(handle.with(|s| s.force_expired()));
    handle.set_force(Vector3::new(2.0, 0.0, 0.0)).unwrap();
    assert!(emulator.wait_until(FAILSAFE, |s| s.motor != [0, 0, 0]));
    drop(handle);
    assert!(emulator.wait_until(FAILSAFE, |s| s.motor == [0, 0, 0]));
}

#[test]
fn command_timeout_is_a_checked_key() {
    let mut c = FalconConfig::default();
    c.validate().unwrap();
    for bad in [0.0, -1.0, 1.5, f64::NAN] {
        c.command_timeout = bad;
        assert_eq!(c.validate().unwrap_err().key, "command_timeout", "{bad}");
    }
}
