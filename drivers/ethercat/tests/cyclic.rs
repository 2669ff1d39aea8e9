#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]
//! The cyclic logic without a bus: three CiA 402 state machines stand in for the drives.

use core::time::Duration;

use tandem_cia402::{CsvTxPdo, DriveState, DriveStateMachine};
use tandem_ethercat::SyncMode;
use tandem_ethercat::{EthercatBaseConfig, EthercatError, Session};
use tandem_hal::{Error as _, ErrorKind, MonoTime, Twist2};

const PERIOD: Duration = Duration::from_millis(1);

struct Rig {
    core: Session,
    drives: Vec<DriveStateMachine>,
    velocity: Vec<i32>,
    position: Vec<f64>,
    now: MonoTime,
    /// Drives from this index on are unplugged.
    present: usize,
}

impl Rig {
    /// What a live controller sends between two bus cycles: its twist again.
    fn stream(&mut self) {
        let _ = self.core.set_twist(self.core.core().state().commanded);
    }
}

impl Rig {
    fn new() -> Self {
        let core = Session::from_config(&EthercatBaseConfig::default()).unwrap();
        Rig {
            core,
            drives: vec![DriveStateMachine::new(); 3],
            velocity: vec![0; 3],
            position: vec![0.0; 3],
            now: MonoTime::ZERO,
            present: 3,
        }
    }

    /// One cycle: the drives take the outputs of the previous cycle, then report.
    fn cycle(&mut self) -> u32 {
        self.now = self.now.saturating_add(PERIOD);
        let mut inputs = [None; 3];
        for (i, input) in inputs.iter_mut().enumerate().take(self.present) {
            let out = self.core.outputs(i).unwrap();
            self.drives[i].apply(out.controlword);
            self.velocity[i] = if self.drives[i].operation_enabled() {
                out.target_velocity
            } else {
                0
            };
            self.position[i] += f64::from(self.velocity[i]) * PERIOD.as_secs_f64();
            *input = Some(CsvTxPdo {
                statusword: self.drives[i].statusword(),
                // Wrapping like a drive's 32-bit counter.
                position_actual: self.position[i].round() as i64 as i32,
                velocity_actual: self.velocity[i],
            });
        }
        self.stream();
        let wkc = u16::try_from(3 * self.present).unwrap();
        self.core.exchange(self.now, Some(wkc), &inputs)
    }

    fn run(&mut self, cycles: usize) {
        for _ in 0..cycles {
            self.cycle();
        }
    }

    fn enabled(mut self) -> Self {
        self.run(3);
        self.core.enable().unwrap();
        self.run(10);
        assert!(
            self.core.drive_status().enabled,
            "{:?}",
            self.core.drive_status()
        );
        self
    }
}

#[test]
fn enable_walks_every_drive_to_operation_enabled() {
    let rig = Rig::new().enabled();
    for d in &rig.drives {
        assert_eq!(d.state(), DriveState::OperationEnabled);
    }
}

#[test]
fn a_twist_becomes_wheel_speeds_after_the_ramp() {
    let mut rig = Rig::new().enabled();
    rig.core.set_twist(Twist2::new(0.2, 0.0, 0.0)).unwrap();
    rig.run(1000);
    let state = rig.core.state().unwrap();
    assert!((state.twist.vx - 0.2).abs() < 1e-3, "{:?}", state.twist);
    assert!(state.twist.vy.abs() < 1e-3 && state.twist.wz.abs() < 1e-3);
    // 1 s at 0.2 m/s, less the ramp's 0.02 m: the encoders' travel, integrated.
    assert!(
        (state.odometry.x - 0.18).abs() < 5e-3,
        "{:?}",
        state.odometry
    );
    assert!(state.odometry.y.abs() < 1e-6 && state.odometry.theta.abs() < 1e-6);
}

#[test]
fn odometry_counts_through_the_position_counter_wrapping() {
    let mut rig = Rig::new();
    for p in &mut rig.position {
        *p = f64::from(i32::MAX) - 1000.0;
    }
    let mut rig = rig.enabled();
    let before = rig.core.state().unwrap();
    rig.core.set_twist(Twist2::new(0.0, 0.0, 0.5)).unwrap();
    rig.run(2000);
    let after = rig.core.state().unwrap();
    // Every counter has wrapped; the wheel angles and the heading went on smoothly.
    for (b, a) in before.wheels.as_slice().iter().zip(after.wheels.as_slice()) {
        assert!(a.position > b.position, "{b:?} -> {a:?}");
    }
    assert!(after.odometry.theta > 0.5, "{:?}", after.odometry);
}

#[test]
fn a_wrong_working_counter_quick_stops_the_drives_still_there_in_the_next_frame() {
    let mut rig = Rig::new().enabled();
    rig.core.set_twist(Twist2::new(0.1, 0.0, 0.0)).unwrap();
    rig.run(200);
    rig.present = 2;
    rig.cycle();
    // Detected in this cycle: the outputs for the next frame already carry quick stop.
    for i in 0..2 {
        let out = rig.core.outputs(i).unwrap();
        assert_eq!(out.controlword & 0x0006, 0x0002, "quick stop: {out:?}");
        assert_eq!(out.target_velocity, 0);
    }
    rig.cycle();
    for d in &rig.drives[..2] {
        assert_eq!(d.state(), DriveState::QuickStopActive);
    }
    let err = rig.core.state().unwrap_err();
    assert!(
        matches!(
            err,
            EthercatError::WorkingCounter {
                got: 6,
                expected: 9
            }
        ),
        "{err}"
    );
    assert_eq!(err.kind(), ErrorKind::Disconnected);
    assert!(rig.core.set_twist(Twist2::new(0.1, 0.0, 0.0)).is_err());
    assert_eq!(rig.core.stats().automatic_quick_stops, 1);
    // Plugged back: enable brings the base back.
    rig.present = 3;
    rig.cycle();
    rig.core.enable().unwrap();
    rig.run(10);
    assert!(rig.core.drive_status().enabled);
}

#[test]
fn a_drive_fault_holds_the_base_and_enable_resets_it() {
    let mut rig = Rig::new().enabled();
    rig.core.set_twist(Twist2::new(0.1, 0.0, 0.0)).unwrap();
    rig.run(50);
    rig.drives[1].inject_fault(0x7305);
    let new = rig.cycle();
    assert_eq!(new, 0b010, "wheel 1's fault is new");
    rig.core.set_fault_code(1, 0x7305);
    rig.run(2);
    let status = rig.core.drive_status();
    assert_eq!(status.fault.map(|f| (f.wheel, f.code)), Some((1, 0x7305)));
    assert!(!status.enabled);
    assert_eq!(rig.core.state().unwrap().commanded, Twist2::ZERO);
    // The others hold at zero speed, still enabled.
    assert_eq!(rig.drives[0].state(), DriveState::OperationEnabled);
    assert_eq!(rig.core.outputs(0).unwrap().target_velocity, 0);
    rig.core.enable().unwrap();
    rig.run(10);
    assert!(rig.core.drive_status().enabled);
    assert_eq!(rig.drives[1].state(), DriveState::OperationEnabled);
    assert!(rig.core.drive_status().fault.is_none());
}

#[test]
fn quick_stop_refuses_motion_until_enable() {
    let mut rig = Rig::new().enabled();
    rig.core.quick_stop();
    rig.run(3);
    assert!(rig.core.drive_status().quick_stop);
    let err = rig.core.set_twist(Twist2::new(0.1, 0.0, 0.0)).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Rejected);
    rig.core.enable().unwrap();
    rig.run(10);
    rig.core.set_twist(Twist2::new(0.1, 0.0, 0.0)).unwrap();
}

#[test]
fn bad_configuration_names_the_key() {
    let config: EthercatBaseConfig = toml::from_str("cycle_period = 0.5").unwrap();
    let err = config.validate().unwrap_err();
    assert!(err.to_string().contains("cycle_period"), "{err}");
    let config: EthercatBaseConfig = toml::from_str("drives = [{ vendor_id = 0x9A }]").unwrap();
    assert!(
        config
            .validate()
            .unwrap_err()
            .to_string()
            .contains("drives")
    );
    assert!(toml::from_str::<EthercatBaseConfig>("cycle = 1").is_err());
    let config: EthercatBaseConfig = toml::from_str(
        "interface = \"ecm0\"\n[[drives]]\nserial = 1\n[[drives]]\nserial = 2\n[[drives]]\nproduct_code = 0x1234\n",
    )
    .unwrap();
    config.validate().unwrap();
    assert_eq!(config.drives[0].vendor_id, 0x9A);
    assert_eq!(config.drives[2].product_code, 0x1234);
}

#[test]
fn the_sync_keys_parse_and_are_checked() {
    let names = |text: &str| {
        toml::from_str::<EthercatBaseConfig>(text)
            .unwrap()
            .validate()
            .map_err(|e| e.to_string())
    };
    for (text, mode) in [
        ("", SyncMode::Auto),
        ("sync = \"auto\"", SyncMode::Auto),
        ("sync = \"dc-sync0\"", SyncMode::DcSync0),
        ("sync = \"free-run\"", SyncMode::FreeRun),
    ] {
        let config: EthercatBaseConfig = toml::from_str(text).unwrap();
        assert_eq!(config.sync, mode, "{text}");
        assert_eq!(mode.to_string(), mode.name());
    }
    let err = toml::from_str::<EthercatBaseConfig>("sync = \"sync0\"").unwrap_err();
    assert!(err.to_string().contains("dc-sync0"), "{err}");
    names("sync0_shift = 0.0").unwrap();
    names("sync0_shift = 0.0009").unwrap();
    for bad in ["sync0_shift = 0.001", "sync0_shift = -0.0001"] {
        assert!(names(bad).unwrap_err().contains("sync0_shift"), "{bad}");
    }
    names("cycle_period = 0.002\nsync0_shift = 0.0015").unwrap();
    for bad in ["dc_start_delay = 0.0", "dc_start_delay = 5.0"] {
        assert!(names(bad).unwrap_err().contains("dc_start_delay"), "{bad}");
    }
}

#[test]
fn the_fail_safe_keys_default_and_are_checked() {
    let config: EthercatBaseConfig = toml::from_str("interface = \"ecm0\"").unwrap();
    assert_eq!(config.command_timeout, 0.1);
    assert_eq!(config.sm_watchdog, 0.1);
    config.validate().unwrap();
    for text in [
        "command_timeout = 0.0",
        "command_timeout = 1.5",
        "sm_watchdog = 0.0",
        "sm_watchdog = 7.0",
        // Two 1 ms cycles or less: every late frame would trip it.
        "sm_watchdog = 0.002",
    ] {
        let config: EthercatBaseConfig = toml::from_str(text).unwrap();
        let err = config.validate().unwrap_err().to_string();
        let key = text.split(' ').next().unwrap();
        assert!(err.contains(key), "{text}: {err}");
    }
    let config: EthercatBaseConfig = toml::from_str("sm_watchdog = 6.5535").unwrap();
    config.validate().unwrap();
}

#[test]
fn a_stalled_controller_is_counted_once_per_stale_command() {
    let mut rig = Rig::new().enabled();
    rig.core.set_twist(Twist2::new(0.1, 0.0, 0.0)).unwrap();
    rig.run(50);
    assert!(!rig.core.command_stale());
    // Exchanges with no set_twist between them: the controller stalled.
    let mut cycles = 0;
    while !rig.core.command_stale() {
        assert!(cycles < 200);
        rig.now = rig.now.saturating_add(PERIOD);
        let inputs = [None; 3];
        rig.core.exchange(rig.now, Some(9), &inputs);
        cycles += 1;
    }
    assert!((100..=102).contains(&cycles), "{cycles}");
    assert_eq!(rig.core.stats().stale_commands, 1);
    assert_eq!(rig.core.core().state().commanded, Twist2::ZERO);
}
