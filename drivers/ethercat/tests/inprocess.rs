#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]
//! The driver against the in-process EtherCAT emulator: real ethercrab frames through
//! emulated ESCs (registers, SII, mailbox, FMMUs) of CiA 402 CSV drives, on one manual clock.

use core::time::Duration;
use std::cell::RefCell;
use std::rc::Rc;
use std::sync::Arc;

use parking_lot::Mutex;
use tandem_cia402::DriveState;
use tandem_ethercat::{
    EthercatBase, EthercatBaseConfig, EthercatError, ExpectedDrive, SyncMode, Transport,
};
use tandem_ethercat_emulator::esc::{REG_DC_START_TIME, REG_DC_SYNC0_CYCLE};
use tandem_ethercat_emulator::{CsvDriveConfig, EmulatedChain, InProcessLink};
use tandem_hal::contract::{self, BaseOptions};
use tandem_hal::{
    BaseLimits, BaseState, Clock as _, Error as _, ErrorKind, ErrorType, ManualClock, OmniBase,
    Twist2,
};

mod common;
use common::{assert_twist_reached, assert_wheels_follow, test_config};

const PERIOD: Duration = Duration::from_millis(1);

fn config() -> EthercatBaseConfig {
    // The emulator answers within one thread hop.
    test_config("in-process", 1.0)
}

struct Rig {
    clock: ManualClock,
    chain: Arc<Mutex<EmulatedChain>>,
    base: EthercatBase<ManualClock>,
    /// Whether a controller streams the commanded twist before every cycle, as the
    /// controller thread does; `false` is a controller that stalled.
    streaming: bool,
}

fn connect(chain: EmulatedChain, config: &EthercatBaseConfig) -> Result<Rig, EthercatError> {
    let clock = ManualClock::new();
    let chain = Arc::new(Mutex::new(chain));
    let transport = {
        let chain = Arc::clone(&chain);
        let clock = clock.clone();
        Transport::custom(move |tx, rx| {
            InProcessLink::spawn(tx, rx, chain, clock).map(|link| Box::new(link) as _)
        })
    };
    let base = EthercatBase::connect(transport, clock.clone(), config)?;
    Ok(Rig {
        clock,
        chain,
        base,
        streaming: true,
    })
}

impl Rig {
    fn new() -> Self {
        connect(EmulatedChain::csv_drives(3), &config()).unwrap()
    }

    fn step(&mut self) -> Result<(), EthercatError> {
        self.clock.advance(PERIOD);
        if self.streaming
            && let Ok(state) = self.base.state()
        {
            // Refusals are the test's to see on its own `set_twist`.
            let _ = self.base.set_twist(state.commanded);
        }
        self.base.cycle()
    }

    fn run(&mut self, cycles: usize) {
        for _ in 0..cycles {
            self.step().unwrap();
        }
    }

    fn enabled(mut self) -> Self {
        self.run(5);
        self.base.enable().unwrap();
        self.run(20);
        let state = self.base.state().unwrap();
        assert!(state.drive.enabled, "{:?}", state.drive);
        self
    }

    fn drive_state(&self, i: usize) -> DriveState {
        self.chain.lock().drive(i).unwrap().state()
    }
}

#[test]
fn the_chain_reaches_op_with_the_csv_mapping_and_the_expected_identities() {
    let rig = Rig::new();
    let drives = rig.base.drives();
    assert_eq!(drives.len(), 3);
    for (i, d) in drives.iter().enumerate() {
        assert_eq!(d.address, 0x1000 + u16::try_from(i).unwrap());
        assert_eq!(d.vendor_id, 0x9A);
        assert_eq!(d.serial, u32::try_from(i + 1).unwrap());
        assert_eq!(d.state, "OP");
        assert!(!d.name.is_empty());
    }
    let chain = rig.chain.lock();
    for i in 0..3 {
        let drive = chain.drive(i).unwrap();
        assert_eq!(drive.al_state(), 8, "drive {i} in OP");
        assert_eq!(
            drive.mode(),
            tandem_cia402::ModeOfOperation::CyclicSynchronousVelocity
        );
    }
}

#[test]
fn ten_thousand_csv_cycles_with_the_wheels_following_the_commands() {
    let mut rig = Rig::new().enabled();
    let twists = [
        Twist2::new(0.2, 0.0, 0.0),
        Twist2::new(0.0, -0.15, 0.0),
        Twist2::new(0.1, 0.1, 0.3),
        Twist2::new(0.0, 0.0, -0.5),
        Twist2::ZERO,
    ];
    let mut cycles = 0;
    for twist in twists {
        rig.base.set_twist(twist).unwrap();
        rig.run(2000);
        cycles += 2000;
        // The ramp (1 m/s^2, 2 rad/s^2) and the drives' acceleration are done in 2 s.
        assert_twist_reached(&rig.base.state().unwrap(), twist);
        assert_wheels_follow(&rig.chain.lock());
    }
    assert!(cycles >= 10_000);
    let stats = rig.base.stats();
    assert_eq!(stats.working_counter_errors, 0, "{stats:?}");
    assert!(stats.cycles >= 10_000);
    let state = rig.base.state().unwrap();
    assert!(state.odometry.x > 0.2, "{:?}", state.odometry);
    assert_eq!(state.wheels.len(), 3);
}

#[test]
fn a_stalled_controller_lets_the_twist_go_stale_and_the_wheels_ramp_to_rest() {
    let mut rig = Rig::new().enabled();
    let twist = Twist2::new(0.2, 0.0, 0.3);
    rig.base.set_twist(twist).unwrap();
    rig.run(1000);
    assert_twist_reached(&rig.base.state().unwrap(), twist);
    rig.streaming = false;
    let mut cycles = 0;
    while !rig.base.command_stale() {
        assert!(
            cycles < 200,
            "still fresh after {cycles} cycles without a command"
        );
        rig.step().unwrap();
        cycles += 1;
    }
    // The default 0.1 s at 1 ms cycles.
    assert!((100..=102).contains(&cycles), "{cycles}");
    // The ramp at 1 m/s^2 and 2 rad/s^2 takes 0.2 s; the drives are at rest soon after.
    rig.run(400);
    let state = rig.base.state().unwrap();
    assert_eq!(state.commanded, Twist2::ZERO);
    assert_twist_reached(&state, Twist2::ZERO);
    assert!(state.drive.enabled, "{:?}", state.drive);
    assert!(rig.base.command_stale());
    assert_eq!(rig.base.stats().stale_commands, 1);
    {
        let chain = rig.chain.lock();
        for i in 0..3 {
            let d = chain.drive(i).unwrap();
            assert_eq!(d.target_velocity(), 0, "drive {i}");
            assert!(d.velocity().abs() < 1.0, "drive {i}: {}", d.velocity());
            assert_eq!(d.state(), DriveState::OperationEnabled, "drive {i}");
        }
    }
    // A fresh command resumes.
    rig.base.set_twist(twist).unwrap();
    rig.streaming = true;
    rig.run(1000);
    assert!(!rig.base.command_stale());
    assert_twist_reached(&rig.base.state().unwrap(), twist);
}

#[test]
fn the_bring_up_sets_each_drives_sm_watchdog_and_a_silent_master_trips_it() {
    // A drive whose SII leaves the watchdog trigger to the master.
    let chain = drives(|d| d.sm_watchdog_trigger = false);
    let mut config = config();
    config.sm_watchdog = 0.05;
    let rig = connect(chain, &config).unwrap();
    for (i, d) in rig.base.drives().iter().enumerate() {
        assert_eq!(d.sm_watchdog_ns, Some(50_000_000), "drive {i}");
        assert_eq!(d.sm_watchdog_trigger, Some(true), "drive {i}");
    }
    {
        let chain = rig.chain.lock();
        for i in 0..3 {
            let esc = chain.drive(i).unwrap().esc();
            assert_eq!(esc.u16_at(0x0400), 2498);
            assert_eq!(esc.u16_at(0x0420), 500);
            assert_ne!(
                esc.sm(2).control & 0x40,
                0,
                "drive {i}: SM2 triggers the watchdog"
            );
            assert_eq!(esc.pd_watchdog_ns(), Some(50_000_000));
        }
    }
    let mut rig = rig.enabled();
    let twist = Twist2::new(0.2, 0.0, 0.0);
    rig.base.set_twist(twist).unwrap();
    rig.run(1000);
    assert_wheels_follow(&rig.chain.lock());
    // The master stops sending (a dead process, a pulled cable): the drives' time runs on.
    let mut silent_ms = 0;
    while rig.chain.lock().drive(0).unwrap().al_state() == 8 {
        assert!(
            silent_ms < 1000,
            "still in OP after {silent_ms} ms of silence"
        );
        rig.clock.advance(PERIOD);
        rig.chain.lock().advance(rig.clock.now());
        silent_ms += 1;
    }
    assert!((50..=51).contains(&silent_ms), "{silent_ms} ms");
    for _ in 0..500 {
        rig.clock.advance(PERIOD);
        rig.chain.lock().advance(rig.clock.now());
    }
    {
        let chain = rig.chain.lock();
        for i in 0..3 {
            let d = chain.drive(i).unwrap();
            assert_eq!(d.esc().al_status(), 0x0014, "drive {i}: SAFE-OP, error bit");
            assert_eq!(d.esc().al_status_code(), 0x001B, "drive {i}");
            assert_eq!(d.target_velocity(), 0, "drive {i}");
            assert_eq!(d.velocity(), 0.0, "drive {i}");
        }
    }
    // The master back: its drives are out of operation; enable acknowledges and recovers.
    rig.run(5);
    assert!(!rig.base.state().unwrap().drive.enabled);
    rig.base.enable().unwrap();
    rig.run(20);
    assert!(rig.base.state().unwrap().drive.enabled);
    assert_eq!(rig.chain.lock().drive(1).unwrap().al_state(), 8);
    rig.base.set_twist(twist).unwrap();
    rig.run(1000);
    assert_twist_reached(&rig.base.state().unwrap(), twist);
}

#[test]
fn a_subdevice_removed_mid_run_gives_a_working_counter_fault_and_a_quick_stop_within_one_cycle() {
    let mut rig = Rig::new().enabled();
    rig.base.set_twist(Twist2::new(0.2, 0.0, 0.0)).unwrap();
    rig.run(500);
    rig.chain.lock().disconnect_from(2);
    let err = rig.step().unwrap_err();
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
    // The next frame carries the quick stop to the drives still there.
    let _ = rig.step();
    assert_eq!(rig.drive_state(0), DriveState::QuickStopActive);
    assert_eq!(rig.drive_state(1), DriveState::QuickStopActive);
    assert!(matches!(
        rig.base.state(),
        Err(EthercatError::WorkingCounter { .. })
    ));
    assert!(rig.base.set_twist(Twist2::new(0.1, 0.0, 0.0)).is_err());
    // The wheels brake on the quick-stop ramp.
    for _ in 0..500 {
        let _ = rig.step();
    }
    assert!(rig.chain.lock().drive(0).unwrap().velocity().abs() < 1.0);
    // Cut off from the master for 0.5 s, the last drive's SM watchdog took it to SAFE-OP.
    {
        let chain = rig.chain.lock();
        let cut = chain.drive(2).unwrap();
        assert_eq!(cut.esc().al_status(), 0x0014);
        assert_eq!(cut.esc().al_status_code(), 0x001B);
    }
    // Plugged back in, enable acknowledges that and brings the base back.
    rig.chain.lock().reconnect();
    rig.run(2);
    rig.base.enable().unwrap();
    rig.run(20);
    assert!(rig.base.state().unwrap().drive.enabled);
}

#[test]
fn a_drive_fault_is_reported_with_its_error_code_and_goes_through_the_fault_reset_path() {
    let mut rig = Rig::new().enabled();
    rig.base.set_twist(Twist2::new(0.1, 0.0, 0.0)).unwrap();
    rig.run(300);
    rig.chain.lock().drive_mut(1).unwrap().inject_fault(0x2310);
    rig.run(5);
    let state = rig.base.state().unwrap();
    let fault = state.drive.fault.expect("a fault");
    assert_eq!((fault.wheel, fault.code), (1, 0x2310), "read from 0x603F");
    assert_eq!(state.wheels.as_slice()[1].fault_code, Some(0x2310));
    assert!(!state.drive.enabled);
    assert_eq!(state.commanded, Twist2::ZERO);
    assert_eq!(rig.drive_state(1), DriveState::Fault);
    // The others hold at zero speed.
    assert_eq!(rig.drive_state(0), DriveState::OperationEnabled);
    rig.base.enable().unwrap();
    rig.run(20);
    assert_eq!(rig.drive_state(1), DriveState::OperationEnabled);
    let state = rig.base.state().unwrap();
    assert!(
        state.drive.enabled && state.drive.fault.is_none(),
        "{:?}",
        state.drive
    );
}

#[test]
fn a_fault_that_does_not_reset_is_reported_by_enable() {
    let mut rig = Rig::new().enabled();
    {
        let mut chain = rig.chain.lock();
        let drive = chain.drive_mut(0).unwrap();
        drive.set_fault_persistent(true);
        drive.inject_fault(0x4310);
    }
    rig.run(5);
    rig.base.enable().unwrap();
    rig.run(50);
    let err = rig.base.enable().unwrap_err();
    assert!(
        matches!(
            err,
            EthercatError::FaultNotReset {
                wheel: 0,
                code: 0x4310,
                ..
            }
        ),
        "{err}"
    );
    assert_eq!(err.kind(), ErrorKind::Fault);
}

#[test]
fn a_chain_with_the_wrong_drive_is_refused_before_anything_is_written() {
    let mut drives: Vec<CsvDriveConfig> = (1..=3)
        .map(|serial| CsvDriveConfig {
            serial,
            ..CsvDriveConfig::default()
        })
        .collect();
    drives[2].product_code = 0x0BAD;
    let err = connect(EmulatedChain::new(drives), &config())
        .err()
        .expect("refused");
    match &err {
        EthercatError::Identity {
            index,
            product_code,
            ..
        } => assert_eq!((*index, *product_code), (2, 0x0BAD)),
        other => panic!("{other}"),
    }
    assert_eq!(err.kind(), ErrorKind::Protocol);

    let err = connect(EmulatedChain::csv_drives(4), &config())
        .err()
        .expect("refused");
    assert!(
        matches!(
            err,
            EthercatError::DriveCount {
                found: 4,
                expected: 3
            }
        ),
        "{err}"
    );

    let mut pinned = config();
    pinned.drives[1] = ExpectedDrive {
        serial: Some(7),
        ..ExpectedDrive::default()
    };
    let err = connect(EmulatedChain::csv_drives(3), &pinned)
        .err()
        .expect("refused");
    assert!(
        matches!(
            err,
            EthercatError::Identity {
                index: 1,
                serial: 2,
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn scan_lists_identity_name_and_state() {
    let clock = ManualClock::new();
    let chain = Arc::new(Mutex::new(EmulatedChain::csv_drives(2)));
    let transport = {
        let chain = Arc::clone(&chain);
        let clock = clock.clone();
        Transport::custom(move |tx, rx| {
            InProcessLink::spawn(tx, rx, chain, clock).map(|link| Box::new(link) as _)
        })
    };
    let found = tandem_ethercat::scan(transport, &clock, &config()).unwrap();
    assert_eq!(found.len(), 2);
    assert_eq!(found[1].address, 0x1001);
    assert_eq!(found[1].serial, 2);
    assert_eq!(found[0].state, "PRE-OP");
    assert_eq!(found[0].name, CsvDriveConfig::default().name);
}

fn in_process(chain: &Arc<Mutex<EmulatedChain>>, clock: &ManualClock) -> Transport {
    let chain = Arc::clone(chain);
    let clock = clock.clone();
    Transport::custom(move |tx, rx| {
        InProcessLink::spawn(tx, rx, chain, clock).map(|link| Box::new(link) as _)
    })
}

#[test]
fn sdo_upload_and_download_reach_one_drive_of_the_chain() {
    use tandem_ethercat::{sdo_download, sdo_upload};
    let clock = ManualClock::new();
    let chain = Arc::new(Mutex::new(EmulatedChain::csv_drives(3)));
    let upload = |position, index, sub| {
        sdo_upload(
            in_process(&chain, &clock),
            &clock,
            &config(),
            position,
            index,
            sub,
        )
    };
    // Expedited: the identity object.
    assert_eq!(upload(0, 0x1018, 1).unwrap(), 0x9Au32.to_le_bytes());
    assert_eq!(upload(2, 0x1018, 4).unwrap(), 3u32.to_le_bytes());
    // Normal: the name.
    assert_eq!(
        upload(1, 0x1008, 0).unwrap(),
        CsvDriveConfig::default().name.as_bytes()
    );
    // Download, read back on the drive written and only there.
    sdo_download(
        in_process(&chain, &clock),
        &clock,
        &config(),
        1,
        0x6085,
        0,
        &123_456u32.to_le_bytes(),
    )
    .unwrap();
    assert_eq!(upload(1, 0x6085, 0).unwrap(), 123_456u32.to_le_bytes());
    assert_ne!(upload(0, 0x6085, 0).unwrap(), 123_456u32.to_le_bytes());

    let err = upload(0, 0x2345, 0).unwrap_err();
    let text = err.to_string();
    assert!(
        text.contains("0x2345") && text.contains("SDO upload"),
        "{text}"
    );
    let err = upload(3, 0x1000, 0).unwrap_err();
    assert!(
        matches!(
            err,
            EthercatError::NoSuchSubDevice {
                position: 3,
                found: 3
            }
        ),
        "{err}"
    );
    assert_eq!(err.kind(), ErrorKind::Rejected);
    let err = sdo_download(
        in_process(&chain, &clock),
        &clock,
        &config(),
        0,
        0x6085,
        0,
        &[1, 2, 3],
    )
    .unwrap_err();
    assert!(matches!(err, EthercatError::SdoLength { len: 3 }), "{err}");
}

/// The base shared between the contract (which commands it) and the harness (which runs
/// its cycles on the manual clock).
struct SharedBase(Rc<RefCell<Rig>>);

impl ErrorType for SharedBase {
    type Error = EthercatError;
}

impl OmniBase for SharedBase {
    fn set_twist(&mut self, twist: Twist2) -> Result<(), EthercatError> {
        self.0.borrow_mut().base.set_twist(twist)
    }
    fn state(&mut self) -> Result<BaseState, EthercatError> {
        self.0.borrow_mut().base.state()
    }
    fn enable(&mut self) -> Result<(), EthercatError> {
        self.0.borrow_mut().base.enable()
    }
    fn disable(&mut self) -> Result<(), EthercatError> {
        self.0.borrow_mut().base.disable()
    }
    fn quick_stop(&mut self) -> Result<(), EthercatError> {
        self.0.borrow_mut().base.quick_stop()
    }
    fn limits(&self) -> BaseLimits {
        self.0.borrow().base.limits()
    }
}

#[test]
fn the_base_passes_the_hal_contract_against_emulated_drives() {
    let shared = Rc::new(RefCell::new(Rig::new()));
    let mut base = SharedBase(Rc::clone(&shared));
    let mut harness = |d: Duration| {
        for _ in 0..d.as_millis().max(1) {
            shared.borrow_mut().step().unwrap();
        }
    };
    let report = contract::omni_base(&mut base, &mut harness, &BaseOptions::default())
        .unwrap_or_else(|failure| panic!("{failure}"));
    assert!(report.checks >= 7, "{report:?}");
}

#[test]
#[allow(clippy::disallowed_methods)] // A bound on the wait, not a timing assertion.
fn the_spawned_base_runs_its_own_cycles() {
    // Wall-clock pacing: only behaviour is asserted (it cycles, it enables), never timing.
    let clock = tandem_hal::MonotonicClock::new();
    let chain = Arc::new(Mutex::new(EmulatedChain::csv_drives(3)));
    let transport = {
        let chain = Arc::clone(&chain);
        Transport::custom(move |tx, rx| {
            InProcessLink::spawn(tx, rx, chain, clock).map(|link| Box::new(link) as _)
        })
    };
    let base = EthercatBase::connect(transport, clock, &config()).unwrap();
    let mut handle = base.spawn().unwrap();
    handle.enable().unwrap();
    let mut enabled = false;
    let began = std::time::Instant::now();
    while began.elapsed() < Duration::from_secs(30) {
        if handle.state().is_ok_and(|s| s.drive.enabled) {
            enabled = true;
            break;
        }
        std::thread::yield_now();
    }
    assert!(enabled, "{:?}", handle.state());
    assert!(handle.stats().cycles > 0);
    handle.stop();
}

fn drives(tweak: impl Fn(&mut CsvDriveConfig)) -> EmulatedChain {
    EmulatedChain::new(
        (1..=3)
            .map(|serial| {
                let mut drive = CsvDriveConfig {
                    serial,
                    ..CsvDriveConfig::default()
                };
                tweak(&mut drive);
                drive
            })
            .collect(),
    )
}

fn with_sync(sync: SyncMode) -> EthercatBaseConfig {
    let mut config = config();
    config.sync = sync;
    config
}

#[test]
fn auto_runs_dc_sync0_at_the_cycle_period_and_the_cycles_lock_onto_its_phase() {
    let mut rig = Rig::new();
    assert_eq!(rig.base.sync_mode(), SyncMode::DcSync0);
    assert!(rig.base.drives().iter().all(|d| d.dc && d.dc_sync0));
    {
        let chain = rig.chain.lock();
        let first_pulse = chain.drive(0).unwrap().esc().u32_at(REG_DC_START_TIME);
        for i in 0..3 {
            let esc = chain.drive(i).unwrap().esc();
            assert!(esc.sync0_active(), "drive {i}");
            assert_eq!(esc.u32_at(REG_DC_SYNC0_CYCLE), 1_000_000, "drive {i}");
            // One start time for all: the pulses of every drive coincide.
            assert_eq!(esc.u32_at(REG_DC_START_TIME), first_pulse, "drive {i}");
        }
    }
    assert_eq!(rig.base.next_cycle_wait(), None);

    // Off phase: the next cycle is due sync0_shift after the next pulse.
    rig.clock.advance(Duration::from_micros(300));
    rig.base.cycle().unwrap();
    let shift = Duration::from_micros(500);
    let wait = rig.base.next_cycle_wait().expect("DC cycle info");
    assert!(wait > shift && wait <= PERIOD + shift, "{wait:?}");
    // Starting cycles when it says puts every frame sync0_shift after a pulse: from then on
    // the wait is one whole period.
    for _ in 0..50 {
        let wait = rig.base.next_cycle_wait().unwrap();
        rig.clock.advance(wait);
        rig.base.cycle().unwrap();
        assert_eq!(rig.base.next_cycle_wait(), Some(PERIOD));
    }
    let mut rig = rig.enabled();
    let twist = Twist2 {
        vx: 0.2,
        vy: -0.1,
        wz: 0.3,
    };
    rig.base.set_twist(twist).unwrap();
    rig.run(1500);
    assert_twist_reached(&rig.base.state().unwrap(), twist);
    assert_wheels_follow(&rig.chain.lock());
}

#[test]
fn a_drive_that_needs_sync0_refuses_op_in_free_run_and_the_error_names_the_al_code() {
    let needs_sync0 = || drives(|d| d.sync0_required = true);
    let err = connect(needs_sync0(), &with_sync(SyncMode::FreeRun))
        .err()
        .expect("refused");
    match &err {
        EthercatError::OpRefused {
            wheel, code, state, ..
        } => {
            assert_eq!((*wheel, *code), (0, 0x0030), "{err}");
            assert!(state.starts_with("SAFE-OP"), "{err}");
        }
        other => panic!("{other}"),
    }
    assert!(err.to_string().contains("Invalid DC SYNC"), "{err}");
    assert_eq!(err.kind(), ErrorKind::Protocol);

    let rig = connect(needs_sync0(), &with_sync(SyncMode::DcSync0)).unwrap();
    assert_eq!(rig.base.sync_mode(), SyncMode::DcSync0);
    let rig = rig.enabled();
    assert_eq!(rig.base.stats().working_counter_errors, 0);
}

#[test]
fn drives_without_sync0_run_free_under_auto_and_are_refused_under_dc_sync0() {
    let reference_only = || drives(|d| d.dc = false);
    let mut rig = connect(reference_only(), &config()).unwrap();
    assert_eq!(rig.base.sync_mode(), SyncMode::FreeRun);
    assert!(rig.base.drives().iter().all(|d| !d.dc_sync0));
    rig.run(10);
    assert_eq!(rig.base.next_cycle_wait(), None);
    let mut rig = rig.enabled();
    rig.base
        .set_twist(Twist2 {
            vx: 0.1,
            vy: 0.0,
            wz: 0.0,
        })
        .unwrap();
    rig.run(500);
    assert_wheels_follow(&rig.chain.lock());

    let err = connect(reference_only(), &with_sync(SyncMode::DcSync0))
        .err()
        .expect("refused");
    assert!(
        matches!(
            err,
            EthercatError::NoSync0 {
                wheel: 0,
                address: 0x1000,
                ..
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("free-run"), "{err}");
}
