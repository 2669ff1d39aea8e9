//! The emulated rig against the real drivers, connected the way `tandem run --emulate` does.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use core::time::Duration;
use std::path::Path;

use tandem_ardrone::{ArDrone, LinkPhase};
use tandem_canopen::{CanOpenBase, UdpBus};
use tandem_ethercat::{EthercatBase, Transport};
use tandem_fri::FriRemote;
use tandem_hal::{
    FlightState, FlyingCamera as _, HapticDevice as _, JointArm as _, LinkMode, MonotonicClock,
    OmniBase as _, Twist2,
};
use tandem_haptics::falcon::Falcon;
use tandem_haptics::haply::Haply;
use tandem_rig::{ArmBackend, BaseBackend, HapticBackend, RigConfig};
use tandem_rig_emulator::{
    EmulateError, EmulateOptions, EmulatedLink, EmulatedRig, KRL_ACK_COMMAND, KRL_ACK_MONITOR,
    KRL_REQUEST_COMMAND, KRL_REQUEST_INDEX, KRL_REQUEST_MONITOR,
};

/// The longest any one condition is waited for.
const PATIENCE: Duration = Duration::from_secs(5);

fn example() -> RigConfig {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/examples/emulated-rig.toml");
    RigConfig::load(&path).unwrap()
}

#[test]
fn the_example_rig_runs_the_real_drivers_against_its_emulators() {
    let mut config = example();
    let mut rig = EmulatedRig::start(&mut config, &EmulateOptions::default()).unwrap();
    assert_eq!(
        rig.emulated(),
        [
            EmulatedLink::Haptic,
            EmulatedLink::Base,
            EmulatedLink::Arm,
            EmulatedLink::Drone
        ]
    );
    assert_eq!(config.base.ethercat.interface, "in-process");
    assert_eq!(config.arm.fri.krc_address.to_string(), "127.0.0.1");
    assert_ne!(config.arm.fri.krc_port, 0);
    assert_eq!(config.drone.ardrone.address.to_string(), "127.0.0.1");

    let clock = MonotonicClock::new();
    let arm = FriRemote::connect(&config.arm.fri, clock)
        .unwrap()
        .spawn()
        .unwrap();
    rig.attach_fri_remote(arm.local_addr());
    let mut drone = ArDrone::connect(&config.drone.ardrone, clock)
        .unwrap()
        .spawn()
        .unwrap();
    let transport = rig.take_ethercat_transport().expect("in-process transport");
    assert!(rig.take_ethercat_transport().is_none(), "given once");
    let mut base = EthercatBase::connect(transport, clock, &config.base.ethercat)
        .unwrap()
        .spawn()
        .unwrap();
    let mut haptic = Haply::connect(config.haptic.haply.clone(), clock).unwrap();

    // Arm: measurements flow, the driver mirrors the KRC in monitor mode.
    assert!(
        rig.wait_until(PATIENCE, || arm.link().mode == LinkMode::Monitor),
        "{}",
        rig.report()
    );
    // Drone: the handshake completes.
    assert!(
        rig.wait_until(PATIENCE, || drone.phase() == LinkPhase::Ready),
        "{}",
        rig.report()
    );
    // Base: enabled, then driven forward.
    base.enable().unwrap();
    assert!(
        rig.wait_until(PATIENCE, || base.state().is_ok_and(|s| s.drive.enabled)),
        "{}",
        rig.report()
    );
    base.set_twist(Twist2::new(0.2, 0.0, 0.0)).unwrap();
    // Streamed, as a controller does: a twist left alone goes stale.
    assert!(
        rig.wait_until(PATIENCE, || base
            .set_twist(Twist2::new(0.2, 0.0, 0.0))
            .is_ok()
            && rig.world_view().base_pose.is_some_and(|p| p.x > 0.02)),
        "{}",
        rig.report()
    );
    // Haptic: state frames answer the driver's messages.
    assert!(
        rig.wait_until(PATIENCE, || haptic.sample().is_ok()),
        "{}",
        rig.report()
    );

    let world = rig.world_view();
    let truth = world.arm_positions.expect("arm ground truth");
    let mut arm = arm;
    let measured = arm.state().unwrap().measured;
    for (t, m) in truth.iter().zip(measured) {
        assert!(
            (t - m).abs() < 1e-3,
            "truth {truth:?} measured {measured:?}"
        );
    }
    assert!(world.drone_camera.is_some());
    assert_eq!(world.drone_flight, Some(FlightState::Landed));
    assert_eq!(drone.state().unwrap().flight, FlightState::Landed);
    let pose = world.base_pose.unwrap();
    assert!(pose.y.abs() < 0.01 && pose.theta.abs() < 0.01, "{pose:?}");

    let report = rig.report();
    let a = report.arm.as_ref().unwrap();
    assert_eq!(a.state, "MON");
    assert!(a.powered && a.remote_sending, "{report}");
    assert!(
        a.datagrams_sent > 100 && a.datagrams_received > 100,
        "{report}"
    );
    let b = report.base.as_ref().unwrap();
    assert!(b.frames_sent > 100, "{report}");
    assert_eq!(b.drives.len(), 3);
    assert!(
        b.drives
            .iter()
            .all(|d| d.state == "operation enabled" && d.switched_on && !d.quick_stopped),
        "{report}"
    );
    let d = report.drone.as_ref().unwrap();
    assert_eq!(d.flight, "landed");
    assert!(d.at_commands > 0 && d.navdata_sent > 0, "{report}");
    let h = report.haptic.as_ref().unwrap();
    assert!(h.connected && h.received > 0 && h.sent > 0, "{report}");
    let json = serde_json::to_value(&report).unwrap();
    assert_eq!(json["arm"]["state"], "MON");
    let text = report.to_string();
    assert_eq!(text.lines().count(), 4, "{text}");

    base.set_twist(Twist2::new(0.0, 0.0, 0.0)).unwrap();
    drop(haptic);
    drop(base);
    drop(drone);
    drop(arm);
    let last = rig.stop();
    assert!(last.arm.is_some() && last.base.is_some());
}

#[test]
fn the_krl_handshake_takes_the_real_remote_to_command_mode_and_back() {
    let mut config = RigConfig::default();
    config.arm.backend = ArmBackend::Fri;
    let mut rig = EmulatedRig::start(&mut config, &EmulateOptions::default()).unwrap();
    assert_eq!(rig.emulated(), [EmulatedLink::Arm]);
    let arm = FriRemote::connect(&config.arm.fri, MonotonicClock::new())
        .unwrap()
        .spawn()
        .unwrap();
    rig.attach_fri_remote(arm.local_addr());
    let ack = |arm: &tandem_fri::FriRemoteHandle| {
        arm.with(|s| s.krl_in().map(|k| k.int[KRL_REQUEST_INDEX]))
    };
    assert!(
        rig.wait_until(PATIENCE, || arm.link().mode == LinkMode::Monitor
            && ack(&arm) == Some(KRL_ACK_MONITOR)),
        "{}",
        rig.report()
    );

    arm.with(|s| s.krl_out().int[KRL_REQUEST_INDEX] = KRL_REQUEST_COMMAND);
    assert!(
        rig.wait_until(PATIENCE, || arm.link().mode == LinkMode::Command
            && ack(&arm) == Some(KRL_ACK_COMMAND)),
        "{}",
        rig.report()
    );
    let report = rig.report();
    let a = report.arm.as_ref().unwrap();
    assert_eq!((a.state, a.starts), ("CMD", 1), "{report}");

    arm.with(|s| s.krl_out().int[KRL_REQUEST_INDEX] = KRL_REQUEST_MONITOR);
    assert!(
        rig.wait_until(PATIENCE, || arm.link().mode == LinkMode::Monitor
            && ack(&arm) == Some(KRL_ACK_MONITOR)),
        "{}",
        rig.report()
    );
    let report = rig.stop();
    let a = report.arm.as_ref().unwrap();
    assert_eq!((a.state, a.stops, a.fallbacks), ("MON", 1, 0), "{report}");
}

#[test]
fn a_killed_krc_goes_silent_and_the_remote_sees_it() {
    let mut config = RigConfig::default();
    config.arm.backend = ArmBackend::Fri;
    let mut rig = EmulatedRig::start(&mut config, &EmulateOptions::default()).unwrap();
    let mut arm = FriRemote::connect(&config.arm.fri, MonotonicClock::new())
        .unwrap()
        .spawn()
        .unwrap();
    rig.attach_fri_remote(arm.local_addr());
    assert!(rig.wait_until(PATIENCE, || arm.state().is_ok()));
    rig.kill(EmulatedLink::Arm);
    // Stale after `stale_after` (0.1 s) without a measurement.
    assert!(
        rig.wait_until(PATIENCE, || arm.state().is_err()),
        "{}",
        rig.report()
    );
    let report = rig.report();
    let a = report.arm.as_ref().unwrap();
    assert!(a.killed, "{report}");
    assert!(report.to_string().contains("(killed)"));
    // The ground truth stays at its last value.
    assert!(rig.world_view().arm_positions.is_some());
}

#[test]
fn the_canopen_base_is_reached_over_udp_and_moves_its_emulated_wheels() {
    let mut config = RigConfig::default();
    config.base.backend = BaseBackend::Canopen;
    let rig = EmulatedRig::start(&mut config, &EmulateOptions::default()).unwrap();
    let peer = config.base.canopen.udp_peer.expect("udp_peer set");
    let mut bus = UdpBus::bind("127.0.0.1:0".parse().unwrap()).unwrap();
    bus.add_peer(peer);
    let mut base = CanOpenBase::connect(bus, MonotonicClock::new(), &config.base.canopen)
        .unwrap()
        .spawn(Duration::from_millis(1))
        .unwrap();
    base.enable().unwrap();
    assert!(
        rig.wait_until(PATIENCE, || base.state().is_ok_and(|s| s.drive.enabled)),
        "{}",
        rig.report()
    );
    base.set_twist(Twist2::new(0.0, 0.0, 0.5)).unwrap();
    // Streamed, as a controller does: a twist left alone goes stale.
    assert!(
        rig.wait_until(PATIENCE, || base
            .set_twist(Twist2::new(0.0, 0.0, 0.5))
            .is_ok()
            && rig.world_view().base_pose.is_some_and(|p| p.theta > 0.05)),
        "{}",
        rig.report()
    );
    let report = rig.report();
    let b = report.base.as_ref().unwrap();
    assert_eq!(b.drives.len(), config.base.canopen.nodes.len());
    assert!(b.frames_received > 0 && b.frames_sent > 0, "{report}");
    assert!(
        b.drives.iter().all(|d| d.state == "operation enabled"),
        "{report}"
    );
    base.set_twist(Twist2::new(0.0, 0.0, 0.0)).unwrap();
}

#[test]
fn the_falcon_is_reached_on_its_terminal_with_its_firmware_file() {
    let mut config = RigConfig::default();
    config.haptic.backend = HapticBackend::Falcon;
    let rig = EmulatedRig::start(&mut config, &EmulateOptions::default()).unwrap();
    let firmware = config.haptic.falcon.firmware.clone();
    assert!(firmware.exists());
    let mut falcon = Falcon::connect(&config.haptic.falcon, MonotonicClock::new())
        .unwrap()
        .spawn()
        .unwrap();
    assert!(
        rig.wait_until(PATIENCE, || falcon.sample().is_ok()),
        "{}",
        rig.report()
    );
    drop(falcon);
    let report = rig.stop();
    let h = report.haptic.as_ref().unwrap();
    assert!(h.received > 0 && h.sent > 0, "{report}");
    assert!(!firmware.exists(), "the firmware file is removed on stop");
}

#[test]
fn a_sim_rig_emulates_nothing_and_a_failure_names_the_device() {
    let mut config = RigConfig::default();
    let rig = EmulatedRig::start(&mut config, &EmulateOptions::default()).unwrap();
    assert!(rig.emulated().is_empty());
    assert_eq!(config, RigConfig::default());
    assert_eq!(rig.world_view(), Default::default());
    assert_eq!(rig.stop().to_string(), "no device emulated\n");

    let mut config = RigConfig::default();
    config.base.backend = BaseBackend::Ethercat;
    let options = EmulateOptions {
        ecat_iface: Some("tandem-no-such-if0".to_string()),
        ..EmulateOptions::default()
    };
    let error = EmulatedRig::start(&mut config, &options).unwrap_err();
    assert_eq!(error.link(), EmulatedLink::Base);
    assert!(matches!(error, EmulateError::Start { .. }));
    assert!(error.to_string().contains("tandem-no-such-if0"), "{error}");
}

#[test]
fn the_rig_can_be_moved_to_another_thread() {
    fn send<T: Send>() {}
    send::<EmulatedRig>();
}

#[test]
fn the_ethercat_drives_are_served_on_a_raw_interface() {
    // Other tests' frames must not reach this test's master-end sockets.
    let _serial = tandem_test_support::netns::serial();
    let Some(ns) = tandem_test_support::netns::veth_or_loud("rigemu-ec") else {
        return;
    };
    let mut config = RigConfig::default();
    config.base.backend = BaseBackend::Ethercat;
    config.base.ethercat.interface = ns.master_iface().to_owned();
    // A reply later than this ends ethercrab's raw TX/RX task: generous on a loaded machine.
    config.base.ethercat.pdu_timeout = 1.0;
    config.base.ethercat.dc_sync_iterations = 100;
    let options = EmulateOptions {
        ecat_iface: Some(ns.device_iface().to_owned()),
        ..EmulateOptions::default()
    };
    // The emulator's socket is opened in the namespace, where the device end lives.
    let (rig, config) = ns
        .spawn_inside(move || {
            let rig = EmulatedRig::start(&mut config, &options);
            (rig, config)
        })
        .unwrap()
        .join()
        .unwrap();
    let mut rig = rig.unwrap();
    assert!(rig.take_ethercat_transport().is_none());
    assert_eq!(
        config.base.ethercat.interface,
        ns.master_iface(),
        "left as set"
    );
    let transport = Transport::Interface(config.base.ethercat.interface.clone());
    let mut base = EthercatBase::connect(transport, MonotonicClock::new(), &config.base.ethercat)
        .unwrap()
        .spawn()
        .unwrap();
    base.enable().unwrap();
    assert!(
        rig.wait_until(PATIENCE, || base.state().is_ok_and(|s| s.drive.enabled)),
        "{}",
        rig.report()
    );
    base.set_twist(Twist2::new(0.0, 0.2, 0.0)).unwrap();
    // Streamed, as a controller does: a twist left alone goes stale.
    assert!(
        rig.wait_until(PATIENCE, || base
            .set_twist(Twist2::new(0.0, 0.2, 0.0))
            .is_ok()
            && rig.world_view().base_pose.is_some_and(|p| p.y > 0.02)),
        "{}",
        rig.report()
    );
    let report = rig.report();
    assert!(
        report
            .base
            .as_ref()
            .unwrap()
            .bus
            .contains(ns.device_iface()),
        "{report}"
    );
    base.set_twist(Twist2::new(0.0, 0.0, 0.0)).unwrap();
    drop(base);
    let report = rig.stop();
    assert!(report.base.unwrap().error.is_none());
}

#[test]
fn the_rosbridge_omni_is_reached_and_a_killed_drone_goes_silent() {
    let mut config = RigConfig::default();
    config.haptic.backend = HapticBackend::Rosbridge;
    config.drone.backend = tandem_rig::DroneBackend::Ardrone;
    let mut rig = EmulatedRig::start(&mut config, &EmulateOptions::default()).unwrap();
    let clock = MonotonicClock::new();
    let mut omni =
        tandem_haptics::rosbridge::RosbridgeOmni::connect(&config.haptic.rosbridge, clock).unwrap();
    let drone = ArDrone::connect(&config.drone.ardrone, clock)
        .unwrap()
        .spawn()
        .unwrap();
    assert!(
        rig.wait_until(PATIENCE, || omni.sample().is_ok()
            && drone.phase() == LinkPhase::Ready),
        "{}",
        rig.report()
    );
    let sent = rig.report().drone.unwrap().navdata_sent;
    rig.kill(EmulatedLink::Drone);
    assert!(
        rig.wait_until(PATIENCE, || drone.phase() != LinkPhase::Ready),
        "{}",
        rig.report()
    );
    let report = rig.stop();
    let d = report.drone.as_ref().unwrap();
    assert!(d.killed && d.navdata_sent >= sent, "{report}");
    assert!(report.haptic.as_ref().unwrap().sent > 0, "{report}");
}
