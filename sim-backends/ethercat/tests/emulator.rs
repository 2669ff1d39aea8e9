#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]
//! The real ethercrab 0.7.1 MainDevice against emulated CiA 402 CSV drives, in process
//! (`docs/protocols/ethercat.md` §2.3, §3.2-§3.7, `docs/protocols/cia402.md` §1): init to PRE-OP, SDO mapping, OP, cyclic CSV data,
//! faults, cable cuts and refused AL transitions. Time for the drives is a ManualClock; the
//! ethercrab timeouts are generous so a stalled VM does not fail a test.

use std::sync::Arc;
use std::time::Duration;

use ethercrab::error::{Error, MailboxError};
use ethercrab::{
    AlStatusCode, MainDevice, MainDeviceConfig, PduStorage, SubDeviceGroup, Timeouts,
    subdevice_group::Op,
};
use futures_lite::future::block_on;
use parking_lot::Mutex;
use proptest::prelude::*;
use tandem_cia402::{CsvRxPdo, CsvTxPdo, DriveState};
use tandem_ethercat_emulator::esc::{DL_STATUS_LAST, DL_STATUS_MIDDLE};
use tandem_ethercat_emulator::{
    Command, CsvDriveConfig, EcatFrame, EmulatedChain, FrameBuilder, InProcessLink, physical,
};
use tandem_hal::{Clock, ManualClock, MonoTime};
use tandem_test_support::{CountingAllocator, counted};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

type Storage = PduStorage<16, { PduStorage::element_size(1100) }>;
type Md = &'static MainDevice<'static>;

const CYCLE: Duration = Duration::from_millis(10);

struct Rig {
    md: Md,
    chain: Arc<Mutex<EmulatedChain>>,
    clock: &'static ManualClock,
    _link: InProcessLink,
}

fn rig_with(chain: EmulatedChain, state_transition: Duration) -> Rig {
    let storage: &'static Storage = Box::leak(Box::new(Storage::new()));
    let (tx, rx, pdu_loop) = storage.try_split().expect("split once");
    let clock: &'static ManualClock = Box::leak(Box::new(ManualClock::starting_at(
        MonoTime::from_secs_f64(1.0),
    )));
    let chain = Arc::new(Mutex::new(chain));
    let link = InProcessLink::spawn(tx, rx, Arc::clone(&chain), clock.clone()).expect("pump");
    let md: Md = Box::leak(Box::new(MainDevice::new(
        pdu_loop,
        Timeouts {
            state_transition,
            pdu: Duration::from_secs(1),
            eeprom: Duration::from_secs(1),
            mailbox_echo: Duration::from_secs(2),
            mailbox_response: Duration::from_secs(2),
            ..Default::default()
        },
        MainDeviceConfig {
            dc_static_sync_iterations: 100,
            ..Default::default()
        },
    )));
    Rig {
        md,
        chain,
        clock,
        _link: link,
    }
}

fn rig(n: usize) -> Rig {
    rig_with(EmulatedChain::csv_drives(n), Duration::from_secs(20))
}

impl Rig {
    fn now(&self) -> impl Fn() -> u64 + Copy + 'static {
        let clock = self.clock;
        move || clock.now().as_nanos()
    }
}

/// The CSV mapping sequence of `docs/protocols/ethercat.md` §2.3 / `docs/protocols/cia402.md` §1.5, then mode 9.
async fn write_csv_mapping<S>(sd: &ethercrab::SubDeviceRef<'_, S>) -> Result<(), Error>
where
    S: core::ops::Deref<Target = ethercrab::SubDevice>,
{
    sd.sdo_write(0x1c12, 0, 0u8).await?;
    sd.sdo_write(0x1600, 0, 0u8).await?;
    sd.sdo_write(0x1600, 1, 0x6040_0010u32).await?;
    sd.sdo_write(0x1600, 2, 0x60ff_0020u32).await?;
    sd.sdo_write(0x1600, 0, 2u8).await?;
    sd.sdo_write_array(0x1c12, [0x1600u16]).await?;
    sd.sdo_write(0x1c13, 0, 0u8).await?;
    sd.sdo_write(0x1a00, 0, 0u8).await?;
    sd.sdo_write(0x1a00, 1, 0x6041_0010u32).await?;
    sd.sdo_write(0x1a00, 2, 0x6064_0020u32).await?;
    sd.sdo_write(0x1a00, 3, 0x606c_0020u32).await?;
    sd.sdo_write(0x1a00, 0, 3u8).await?;
    sd.sdo_write_array(0x1c13, [0x1a00u16]).await?;
    sd.sdo_write(0x6060, 0, 9i8).await?;
    Ok(())
}

type Group = SubDeviceGroup<8, 64, ethercrab::DefaultLock, Op>;

/// Init, the CSV mapping on every drive, OP.
fn to_op(rig: &Rig) -> Group {
    let md = rig.md;
    let group = block_on(md.init_single_group::<8, 64>(rig.now())).expect("init");
    for sd in group.iter(md) {
        block_on(write_csv_mapping(&sd)).expect("mapping");
    }
    block_on(group.into_op(md)).expect("into_op")
}

/// One cycle: the clock moves by CYCLE, then `outputs` gives each drive's RxPDO from its
/// TxPDO, then one tx_rx. Returns the working counter.
fn cycle(rig: &Rig, group: &Group, mut outputs: impl FnMut(usize, CsvTxPdo) -> CsvRxPdo) -> u16 {
    rig.clock.advance(CYCLE);
    for (i, sd) in group.iter(rig.md).enumerate() {
        let mut io = sd.io_raw_mut();
        let tx = CsvTxPdo::decode(io.inputs()).unwrap();
        outputs(i, tx).encode(io.outputs()).unwrap();
    }
    block_on(group.tx_rx(rig.md))
        .expect("tx_rx")
        .working_counter
}

fn inputs(rig: &Rig, group: &Group, i: usize) -> CsvTxPdo {
    let sd = group.subdevice(rig.md, i).unwrap();
    CsvTxPdo::decode(sd.io_raw().inputs()).unwrap()
}

/// The enable sequence of `docs/protocols/cia402.md` §1.2, one step per cycle.
fn enable_step(sw: u16, target: i32) -> CsvRxPdo {
    let controlword = if sw & 0x4F == 0x08 {
        0x0080
    } else {
        match sw & 0x6F {
            0x21 => 0x0007,
            0x23 | 0x27 => 0x000F,
            _ => 0x0006,
        }
    };
    let target_velocity = if sw & 0x6F == 0x27 { target } else { 0 };
    CsvRxPdo {
        controlword,
        target_velocity,
    }
}

fn enable_all(rig: &Rig, group: &Group, n: usize) {
    for _ in 0..20 {
        let wkc = cycle(rig, group, |_, tx| enable_step(tx.statusword, 0));
        assert_eq!(wkc, 3 * n as u16);
        if (0..n).all(|i| inputs(rig, group, i).statusword & 0x6F == 0x27) {
            return;
        }
    }
    panic!("drives did not reach operation enabled");
}

#[test]
fn one_drive_reaches_pre_op_with_identity_and_name() {
    let rig = rig(1);
    let group = block_on(rig.md.init_single_group::<2, 32>(rig.now())).expect("init");
    assert_eq!(group.len(), 1);
    let sd = group.subdevice(rig.md, 0).unwrap();
    assert_eq!(sd.name(), "tandem CSV drive");
    let id = sd.identity();
    assert_eq!(
        (id.vendor_id, id.product_id, id.revision, id.serial),
        (0x9A, 0x0003_0924, 1, 1)
    );
    assert_eq!(sd.configured_address(), 0x1000);
    assert_eq!(rig.chain.lock().drive(0).unwrap().al_state(), 2);
    // The identity object and the name by SDO (a normal, non-expedited upload of 16 bytes).
    let serial: u32 = block_on(sd.sdo_read(0x1018, 4)).unwrap();
    assert_eq!(serial, 1);
    let name: [u8; 16] = block_on(sd.sdo_read(0x1008, 0)).unwrap();
    assert_eq!(&name, b"tandem CSV drive");
    let device_type: u32 = block_on(sd.sdo_read(0x1000, 0)).unwrap();
    assert_eq!(device_type & 0xFFFF, 402);
    let sm_types: u8 = block_on(sd.sdo_read(0x1C00, 3)).unwrap();
    assert_eq!(sm_types, 3);
}

#[test]
fn three_drives_identities_in_line_order() {
    let rig = rig(3);
    let group = block_on(rig.md.init_single_group::<4, 64>(rig.now())).expect("init");
    assert_eq!(group.len(), 3);
    for (i, sd) in group.iter(rig.md).enumerate() {
        assert_eq!(sd.identity().serial, i as u32 + 1);
        assert_eq!(sd.configured_address(), 0x1000 + i as u16);
        assert_eq!(sd.name(), "tandem CSV drive");
    }
    // The DC latch models 500 ns per hop, so the measured delays grow along the line.
    let delays: Vec<u32> = group
        .iter(rig.md)
        .map(|sd| sd.propagation_delay())
        .collect();
    assert!(delays[0] < delays[1] && delays[1] < delays[2], "{delays:?}");
    for i in 0..3 {
        assert_eq!(rig.chain.lock().drive(i).unwrap().al_state(), 2);
    }
}

#[test]
fn csv_mapping_by_sdo_reads_back() {
    let rig = rig(1);
    let group = block_on(rig.md.init_single_group::<2, 32>(rig.now())).expect("init");
    let sd = group.subdevice(rig.md, 0).unwrap();
    block_on(write_csv_mapping(&sd)).unwrap();
    let rx: u8 = block_on(sd.sdo_read(0x1600, 0)).unwrap();
    let rx1: u32 = block_on(sd.sdo_read(0x1600, 1)).unwrap();
    let rx2: u32 = block_on(sd.sdo_read(0x1600, 2)).unwrap();
    assert_eq!((rx, [rx1, rx2]), (2, CsvRxPdo::MAPPING));
    let tx3: u32 = block_on(sd.sdo_read(0x1a00, 3)).unwrap();
    assert_eq!(tx3, CsvTxPdo::MAPPING[2]);
    let assign: u16 = block_on(sd.sdo_read(0x1c13, 1)).unwrap();
    assert_eq!(assign, 0x1a00);
    let mode: i8 = block_on(sd.sdo_read(0x6060, 0)).unwrap();
    assert_eq!(mode, 9);
    let chain = rig.chain.lock();
    let d = chain.drive(0).unwrap();
    assert_eq!(
        d.mode(),
        tandem_cia402::ModeOfOperation::CyclicSynchronousVelocity
    );
    assert_eq!(d.process_data_len(), (6, 10));
}

#[test]
fn sdo_errors_come_back_as_aborts() {
    let rig = rig(1);
    let group = block_on(rig.md.init_single_group::<2, 32>(rig.now())).expect("init");
    let sd = group.subdevice(rig.md, 0).unwrap();
    let aborted = |r: Result<(), Error>| match r {
        Err(Error::Mailbox(MailboxError::Aborted { code, .. })) => u32::from(code),
        other => panic!("expected an abort, got {other:?}"),
    };
    let read = |index: u16, sub: u8| block_on(sd.sdo_read::<u32>(index, sub)).map(|_| ());
    assert_eq!(aborted(read(0x2000, 0)), 0x0602_0000);
    assert_eq!(aborted(read(0x1018, 9)), 0x0609_0011);
    assert_eq!(
        aborted(block_on(sd.sdo_write(0x6041, 0, 0u16))),
        0x0601_0002
    );
    assert_eq!(
        aborted(block_on(sd.sdo_write(0x6060, 0, 9u32))),
        0x0607_0012
    );
    assert_eq!(aborted(block_on(sd.sdo_write(0x6060, 0, 3i8))), 0x0609_0030);
    // An entry only while sub 0 is 0; only mappable objects.
    assert_eq!(
        aborted(block_on(sd.sdo_write(0x1600, 1, 0x6041_0010u32))),
        0x0601_0003
    );
    block_on(sd.sdo_write(0x1600, 0, 0u8)).unwrap();
    assert_eq!(
        aborted(block_on(sd.sdo_write(0x1600, 1, 0x6041_0010u32))),
        0x0604_0041
    );
    let stats = rig.chain.lock().stats();
    assert_eq!(stats.sdo_aborts, 7);
    assert!(stats.mailbox_requests >= 8);
}

#[test]
fn the_frame_that_brings_a_new_target_velocity_is_logged_with_its_time() {
    let rig = rig(3);
    let group = to_op(&rig);
    enable_all(&rig, &group, 3);
    // Enabling sent 0x60FF = 0, its initial value: no change yet.
    assert_eq!(rig.chain.lock().target_changes().count(), 0);
    assert_eq!(
        rig.chain
            .lock()
            .drive(1)
            .unwrap()
            .target_velocity_changed_at(),
        None
    );
    let hold = |target: i32| {
        move |i: usize, _| CsvRxPdo {
            controlword: 0x000F,
            target_velocity: if i == 1 { target } else { 0 },
        }
    };
    cycle(&rig, &group, hold(0));
    // A new target for drive 1: the frame's time is logged, once.
    cycle(&rig, &group, hold(5_000));
    let first = rig.clock.now();
    for _ in 0..3 {
        cycle(&rig, &group, hold(5_000));
    }
    {
        let chain = rig.chain.lock();
        assert_eq!(chain.target_changes().count(), 1);
        assert_eq!(chain.target_changes().last(), Some(first));
        let d = chain.drive(1).unwrap();
        assert_eq!(d.target_velocity_changed_at(), Some(first));
        assert_eq!(d.target_velocity_changes(), 1);
        assert_eq!(chain.drive(0).unwrap().target_velocity_changed_at(), None);
    }
    // Back to 0: a second change, found as the first one after a time between the two.
    cycle(&rig, &group, hold(0));
    let second = rig.clock.now();
    let chain = rig.chain.lock();
    assert_eq!(chain.target_changes().count(), 2);
    assert_eq!(
        chain.target_changes().first_at_or_after(first + CYCLE),
        Some(second)
    );
    assert_eq!(chain.target_changes().first_at_or_after(first), Some(first));
    assert_eq!(
        chain.drive(1).unwrap().target_velocity_changed_at(),
        Some(second)
    );
    drop(chain);
    // With a threshold, a step of 50 inc/s does not count; one of 5000 does (the drive sees both).
    rig.chain.lock().set_target_change_threshold(100);
    cycle(&rig, &group, hold(50));
    assert_eq!(rig.chain.lock().target_changes().count(), 2);
    assert_eq!(
        rig.chain.lock().drive(1).unwrap().target_velocity_changes(),
        3
    );
    cycle(&rig, &group, hold(5_050));
    assert_eq!(rig.chain.lock().target_changes().count(), 3);
    assert_eq!(
        rig.chain.lock().target_changes().last(),
        Some(rig.clock.now())
    );
}

#[test]
fn three_drives_run_csv_to_operation_enabled_and_follow() {
    let rig = rig(3);
    let group = to_op(&rig);
    for i in 0..3 {
        assert_eq!(rig.chain.lock().drive(i).unwrap().al_state(), 8);
    }
    // Before enabling: switch on disabled (0x0240 with remote), WKC 3 per drive.
    let wkc = cycle(&rig, &group, |_, _| CsvRxPdo::default());
    assert_eq!(wkc, 9);
    let wkc = cycle(&rig, &group, |_, _| CsvRxPdo::default());
    assert_eq!(wkc, 9);
    assert_eq!(inputs(&rig, &group, 0).statusword & 0x4F, 0x40);
    enable_all(&rig, &group, 3);
    for i in 0..3 {
        assert_eq!(
            rig.chain.lock().drive(i).unwrap().state(),
            DriveState::OperationEnabled
        );
    }
    // Targets: 2e6 inc/s^2 reaches 100 000 inc/s in 50 ms; run 300 ms.
    let targets = [100_000, -50_000, 20_000];
    for _ in 0..30 {
        let wkc = cycle(&rig, &group, |i, _| CsvRxPdo {
            controlword: 0x000F,
            target_velocity: targets[i],
        });
        assert_eq!(wkc, 9);
    }
    // One more cycle so the inputs show the state after the last outputs.
    cycle(&rig, &group, |i, _| CsvRxPdo {
        controlword: 0x000F,
        target_velocity: targets[i],
    });
    for (i, target) in targets.iter().enumerate() {
        let tx = inputs(&rig, &group, i);
        assert_eq!(tx.velocity_actual, *target, "drive {i}");
        assert_eq!(tx.position_actual.signum(), target.signum(), "drive {i}");
        let chain = rig.chain.lock();
        let d = chain.drive(i).unwrap();
        assert_eq!(d.target_velocity(), *target);
        assert_eq!(d.velocity(), f64::from(*target));
        assert_eq!(d.controlword(), 0x000F);
    }

    // Cut the cable behind drive 0: only its 3 WKC remain; its wheel goes on.
    rig.chain.lock().disconnect_from(1);
    let wkc = cycle(&rig, &group, |i, _| CsvRxPdo {
        controlword: 0x000F,
        target_velocity: targets[i],
    });
    assert_eq!(wkc, 3);
    let before = rig.chain.lock().drive(2).unwrap().position();
    cycle(&rig, &group, |i, _| CsvRxPdo {
        controlword: 0x000F,
        target_velocity: targets[i],
    });
    let after = rig.chain.lock().drive(2).unwrap().position();
    assert!(after > before, "a disconnected wheel keeps moving");
    rig.chain.lock().reconnect();
    let wkc = cycle(&rig, &group, |i, _| CsvRxPdo {
        controlword: 0x000F,
        target_velocity: targets[i],
    });
    assert_eq!(wkc, 9);

    // Quick stop (0x0002) brakes at 0x6085 = 4e6 inc/s^2: at rest within 30 ms.
    for _ in 0..6 {
        cycle(&rig, &group, |_, _| CsvRxPdo {
            controlword: 0x0002,
            target_velocity: 0,
        });
    }
    for i in 0..3 {
        let chain = rig.chain.lock();
        let d = chain.drive(i).unwrap();
        assert_eq!(d.state(), DriveState::QuickStopActive);
        assert_eq!(d.velocity(), 0.0);
    }
    assert!(rig.chain.lock().stats().lrw > 40);
}

#[test]
fn injected_fault_shows_in_statusword_and_error_code() {
    let rig = rig(1);
    let group = to_op(&rig);
    enable_all(&rig, &group, 1);
    rig.chain.lock().drive_mut(0).unwrap().inject_fault(0x2310);
    cycle(&rig, &group, |_, _| CsvRxPdo {
        controlword: 0x000F,
        target_velocity: 0,
    });
    cycle(&rig, &group, |_, _| CsvRxPdo {
        controlword: 0x000F,
        target_velocity: 0,
    });
    assert_eq!(inputs(&rig, &group, 0).statusword & 0x4F, 0x08);
    let sd = group.subdevice(rig.md, 0).unwrap();
    let code: u16 = block_on(sd.sdo_read(0x603F, 0)).unwrap();
    assert_eq!(code, 0x2310);
    let register: u8 = block_on(sd.sdo_read(0x1001, 0)).unwrap();
    assert_eq!(register, 0x21);
    // Fault reset on the rising edge of bit 7, then the enable sequence again.
    enable_all(&rig, &group, 1);
    let code: u16 = block_on(sd.sdo_read(0x603F, 0)).unwrap();
    assert_eq!(code, 0);

    // A persistent fault comes back at once after the reset.
    {
        let mut chain = rig.chain.lock();
        let d = chain.drive_mut(0).unwrap();
        d.set_fault_persistent(true);
        d.inject_fault(0x7500);
    }
    for _ in 0..6 {
        cycle(&rig, &group, |_, tx| enable_step(tx.statusword, 0));
    }
    let chain = rig.chain.lock();
    let d = chain.drive(0).unwrap();
    assert!(d.state().is_fault());
    assert_eq!(d.error_code(), 0x7500);
}

#[test]
fn leaving_op_disables_the_drive() {
    let rig = rig(1);
    let group = to_op(&rig);
    enable_all(&rig, &group, 1);
    let sd = group.subdevice(rig.md, 0).unwrap();
    // Straight to SAFE-OP through the AL control register.
    block_on(sd.register_write(0x0120u16, 0x0004u16)).unwrap();
    {
        let chain = rig.chain.lock();
        let d = chain.drive(0).unwrap();
        assert_eq!(d.al_state(), 4);
        assert_eq!(d.state(), DriveState::SwitchOnDisabled);
        assert_eq!(d.controlword(), 0);
    }
    // In SAFE-OP the outputs are ignored, the inputs still report.
    for _ in 0..5 {
        cycle(&rig, &group, |_, tx| enable_step(tx.statusword, 500));
    }
    assert_eq!(inputs(&rig, &group, 0).statusword & 0x4F, 0x40);
    let chain = rig.chain.lock();
    let d = chain.drive(0).unwrap();
    assert_eq!(d.state(), DriveState::SwitchOnDisabled);
    assert_eq!(d.velocity(), 0.0);
    assert!(d.stats().outputs_ignored >= 5);
}

fn pre_op_pdi_then_poke(register: u16, value: u16, expected: AlStatusCode, code: u16) {
    let rig = rig_with(EmulatedChain::csv_drives(1), Duration::from_secs(2));
    let group = block_on(rig.md.init_single_group::<2, 32>(rig.now())).expect("init");
    let group = block_on(group.into_pre_op_pdi(rig.md)).expect("pdi");
    let sd = group.subdevice(rig.md, 0).unwrap();
    block_on(sd.register_write(register, value)).unwrap();
    block_on(sd.register_write(0x0120u16, 0x0004u16)).unwrap();
    match block_on(sd.status()) {
        Err(Error::SubDevice(c)) => assert_eq!(c, expected),
        other => panic!("expected an AL error, got {other:?}"),
    }
    {
        let chain = rig.chain.lock();
        let esc = chain.drive(0).unwrap().esc();
        assert_eq!(esc.al_status(), 0x0012);
        assert_eq!(esc.al_status_code(), code);
    }
    // ethercrab's own transition is refused the same way: it times out.
    assert!(block_on(group.into_safe_op(rig.md)).is_err());
    assert_eq!(rig.chain.lock().drive(0).unwrap().al_state(), 2);
    assert!(rig.chain.lock().stats().al_refusals >= 1);
}

#[test]
fn wrong_output_sm_length_refuses_safe_op() {
    // SM2 length 4 instead of the 6 bytes of the mapping.
    pre_op_pdi_then_poke(0x0812, 4, AlStatusCode::InvalidOutputConfiguration, 0x001D);
}

#[test]
fn wrong_input_sm_length_refuses_safe_op() {
    pre_op_pdi_then_poke(0x081A, 2, AlStatusCode::InvalidInputConfiguration, 0x001E);
}

#[test]
fn invalid_transition_is_refused_and_acknowledged() {
    let rig = rig(1);
    let group = block_on(rig.md.init_single_group::<2, 32>(rig.now())).expect("init");
    let sd = group.subdevice(rig.md, 0).unwrap();
    // PRE-OP -> OP skips SAFE-OP: 0x0011.
    block_on(sd.register_write(0x0120u16, 0x0008u16)).unwrap();
    match block_on(sd.status()) {
        Err(Error::SubDevice(c)) => assert_eq!(c, AlStatusCode::InvalidRequestedStateChange),
        other => panic!("expected an AL error, got {other:?}"),
    }
    // The error ack (bit 4) with PRE-OP clears it.
    block_on(sd.register_write(0x0120u16, 0x0012u16)).unwrap();
    let (state, code) = block_on(sd.status()).unwrap();
    assert_eq!(state, ethercrab::SubDeviceState::PreOp);
    assert_eq!(code, AlStatusCode::NoError);
}

#[test]
fn a_different_mapping_sizes_the_process_data() {
    let rig = rig(2);
    let md = rig.md;
    let group = block_on(md.init_single_group::<2, 64>(rig.now())).expect("init");
    for sd in group.iter(md) {
        block_on(async {
            // Outputs: controlword, target velocity, mode (7 bytes); inputs: statusword,
            // velocity, error code (8 bytes).
            sd.sdo_write(0x1c12, 0, 0u8).await?;
            sd.sdo_write(0x1600, 0, 0u8).await?;
            sd.sdo_write(0x1600, 1, 0x6040_0010u32).await?;
            sd.sdo_write(0x1600, 2, 0x60ff_0020u32).await?;
            sd.sdo_write(0x1600, 3, 0x6060_0008u32).await?;
            sd.sdo_write(0x1600, 0, 3u8).await?;
            sd.sdo_write_array(0x1c12, [0x1600u16]).await?;
            sd.sdo_write(0x1c13, 0, 0u8).await?;
            sd.sdo_write(0x1a00, 0, 0u8).await?;
            sd.sdo_write(0x1a00, 1, 0x6041_0010u32).await?;
            sd.sdo_write(0x1a00, 2, 0x606c_0020u32).await?;
            sd.sdo_write(0x1a00, 3, 0x603f_0010u32).await?;
            sd.sdo_write(0x1a00, 0, 3u8).await?;
            sd.sdo_write_array(0x1c13, [0x1a00u16]).await
        })
        .unwrap();
    }
    let group = block_on(group.into_op(md)).expect("into_op");
    for sd in group.iter(md) {
        let io = sd.io_raw();
        assert_eq!((io.outputs().len(), io.inputs().len()), (7, 8));
    }
    // Mode 9 through the PDO, then the enable sequence with the mapped layout.
    let mut wkc = 0;
    for _ in 0..12 {
        rig.clock.advance(CYCLE);
        for sd in group.iter(md) {
            let mut io = sd.io_raw_mut();
            let sw = u16::from_le_bytes([io.inputs()[0], io.inputs()[1]]);
            let rx = enable_step(sw, 1000);
            let out = io.outputs();
            out[..2].copy_from_slice(&rx.controlword.to_le_bytes());
            out[2..6].copy_from_slice(&rx.target_velocity.to_le_bytes());
            out[6] = 9;
        }
        wkc = block_on(group.tx_rx(md)).unwrap().working_counter;
    }
    assert_eq!(wkc, 6);
    let chain = rig.chain.lock();
    for i in 0..2 {
        let d = chain.drive(i).unwrap();
        assert_eq!(d.state(), DriveState::OperationEnabled);
        assert_eq!(d.target_velocity(), 1000);
        assert_eq!(d.velocity(), 1000.0);
    }
    let sd = group.subdevice(md, 1).unwrap();
    let io = sd.io_raw();
    let v = i32::from_le_bytes(io.inputs()[2..6].try_into().unwrap());
    assert_eq!(v, 1000);
}

#[test]
fn dc_sync0_configuration_and_tx_rx_dc() {
    use ethercrab::DcSync;
    use ethercrab::subdevice_group::DcConfiguration;
    let rig = rig(2);
    let md = rig.md;
    let mut group = block_on(md.init_single_group::<2, 64>(rig.now())).expect("init");
    for mut sd in group.iter_mut(md) {
        sd.set_dc_sync(DcSync::Sync0);
    }
    let group = block_on(async {
        group
            .into_pre_op_pdi(md)
            .await?
            .configure_dc_sync(
                md,
                DcConfiguration {
                    start_delay: Duration::from_millis(100),
                    sync0_period: Duration::from_millis(1),
                    sync0_shift: Duration::from_micros(500),
                },
            )
            .await?
            .request_into_op(md)
            .await
    })
    .expect("dc to op");
    let mut all_op = false;
    for _ in 0..50 {
        rig.clock.advance(Duration::from_millis(1));
        let r = block_on(group.tx_rx_dc(md)).expect("tx_rx_dc");
        // The LRW's working counter: 3 per drive (the FRMW's is not summed in).
        assert_eq!(r.working_counter, 6);
        assert!(r.extra.dc_system_time > 0);
        if r.all_op() {
            all_op = true;
            break;
        }
    }
    assert!(all_op);
    let chain = rig.chain.lock();
    for i in 0..2 {
        let esc = chain.drive(i).unwrap().esc();
        assert_eq!(esc.memory()[0x0981], 0x03, "cyclic + SYNC0");
        assert_eq!(esc.u32_at(0x09A0), 1_000_000);
        assert_eq!(esc.u64_at(0x0990) % 1_000_000, 0, "start on a whole cycle");
        assert!(esc.u64_at(0x0990) > 0);
    }
}

#[test]
fn the_cyclic_and_mailbox_paths_do_not_allocate() {
    let rig = rig(1);
    let group = to_op(&rig);
    enable_all(&rig, &group, 1);
    // One drive: inputs at logical 0 (10 bytes), outputs at 10 (6 bytes), as ethercrab maps.
    let mut pdi = [0u8; 16];
    CsvRxPdo {
        controlword: 0x000F,
        target_velocity: 1000,
    }
    .encode(&mut pdi[10..])
    .unwrap();
    let mut template = vec![0u8; 1514];
    let mut b = FrameBuilder::new(&mut template, [0xFF; 6], [0x10; 6]).unwrap();
    b.push(Command::Lrw, 0x40, 0, &pdi).unwrap();
    b.push(Command::Fprd, 0x41, physical(0x1000, 0x0130), &[0; 2])
        .unwrap();
    let n = b.finish();
    template.truncate(n);
    // An SDO upload of 0x6041 through the mailbox, then the read of the response.
    let mut request = [0u8; 128];
    request[..12].copy_from_slice(&[10, 0, 0, 0, 0, 0x13, 0x00, 0x20, 0x40, 0x41, 0x60, 0]);
    let mut sdo = vec![0u8; 1514];
    let mut b = FrameBuilder::new(&mut sdo, [0xFF; 6], [0x10; 6]).unwrap();
    b.push(Command::Fpwr, 0x42, physical(0x1000, 0x1000), &request)
        .unwrap();
    b.push(Command::Fprd, 0x43, physical(0x1000, 0x1080), &[0; 128])
        .unwrap();
    let n = b.finish();
    sdo.truncate(n);
    let mut chain = rig.chain.lock();
    let mut t = rig.clock.now();
    let mut frame = template.clone();
    let mut mailbox = sdo.clone();
    let (wkcs, allocations) = counted(|| {
        let mut wkcs = 0u32;
        for _ in 0..200 {
            t += CYCLE;
            frame.copy_from_slice(&template);
            assert!(chain.process(&mut frame, t));
            mailbox.copy_from_slice(&sdo);
            assert!(chain.process(&mut mailbox, t));
            let mut f = EcatFrame::parse(&mut frame).unwrap();
            wkcs += u32::from(f.pdus().next().unwrap().wkc());
        }
        wkcs
    });
    assert_eq!(allocations, 0);
    assert_eq!(wkcs, 3 * 200);
    let d = chain.drive(0).unwrap();
    assert_eq!(d.velocity(), 1000.0);
    // The last response: expedited 2 bytes (0x4B) of 0x6041, operation enabled.
    let mut f = EcatFrame::parse(&mut mailbox).unwrap();
    let resp = f.pdus().nth(1).unwrap().data().to_vec();
    assert_eq!(resp[8], 0x4B);
    assert_eq!(u16::from_le_bytes([resp[12], resp[13]]) & 0x6F, 0x27);
}

// ---------------------------------------------------------------------------------------
// The chain on raw frames

const SRC: [u8; 6] = [0x10; 6];

fn brd_frame() -> Vec<u8> {
    let mut buf = vec![0u8; 64];
    let mut b = FrameBuilder::new(&mut buf, [0xFF; 6], SRC).unwrap();
    b.push(Command::Brd, 0, physical(0, 0), &[0]).unwrap();
    let n = b.finish();
    buf.truncate(n.max(60));
    buf
}

#[test]
fn foreign_malformed_and_own_frames_are_counted() {
    let mut chain = EmulatedChain::csv_drives(2);
    let t = MonoTime::from_secs_f64(1.0);
    let mut good = brd_frame();
    assert!(chain.process(&mut good, t));
    assert_eq!(good[6], 0x12);
    // The WKC of the BRD counts the drives.
    let wkc_at = 14 + 2 + 10 + 1;
    assert_eq!(u16::from_le_bytes([good[wkc_at], good[wkc_at + 1]]), 2);
    // The reply itself, seen again, is ignored.
    assert!(!chain.process(&mut good, t));
    let mut ipv4 = brd_frame();
    ipv4[12..14].copy_from_slice(&0x0800u16.to_be_bytes());
    let before = ipv4.clone();
    assert!(!chain.process(&mut ipv4, t));
    assert_eq!(ipv4, before);
    let mut truncated = brd_frame();
    truncated[14] = 0xFF; // payload length far beyond the frame
    assert!(!chain.process(&mut truncated, t));
    let mut tiny = vec![0u8; 10];
    assert!(!chain.process(&mut tiny, t));
    chain.disconnect_from(0);
    let mut lost = brd_frame();
    assert!(!chain.process(&mut lost, t));
    let s = chain.stats();
    assert_eq!(
        (
            s.frames,
            s.replies,
            s.own_replies,
            s.not_ethercat,
            s.malformed,
            s.lost
        ),
        (6, 1, 1, 2, 1, 1)
    );
}

#[test]
fn disconnect_makes_the_cut_drive_the_line_end() {
    let mut chain = EmulatedChain::csv_drives(3);
    assert_eq!(
        chain.drive(0).unwrap().esc().u16_at(0x0110),
        DL_STATUS_MIDDLE
    );
    assert_eq!(chain.drive(2).unwrap().esc().u16_at(0x0110), DL_STATUS_LAST);
    chain.disconnect_from(1);
    assert_eq!(chain.drive(0).unwrap().esc().u16_at(0x0110), DL_STATUS_LAST);
    let mut f = brd_frame();
    assert!(chain.process(&mut f, MonoTime::from_secs_f64(1.0)));
    let wkc_at = 14 + 2 + 10 + 1;
    assert_eq!(u16::from_le_bytes([f[wkc_at], f[wkc_at + 1]]), 1);
    chain.reconnect();
    assert_eq!(chain.connected(), 3);
    assert_eq!(
        chain.drive(0).unwrap().esc().u16_at(0x0110),
        DL_STATUS_MIDDLE
    );
}

#[test]
fn drive_config_defaults_follow_the_note() {
    let c = CsvDriveConfig::default();
    assert_eq!(
        (c.vendor_id, c.product_code, c.revision, c.serial),
        (0x9A, 0x0003_0924, 1, 0)
    );
    assert_eq!(c.name, "tandem CSV drive");
    assert_eq!(
        (
            c.max_acceleration,
            c.quick_stop_deceleration,
            c.max_speed,
            c.dc
        ),
        (2_000_000.0, 4_000_000, 10_000_000, true)
    );
    let long = CsvDriveConfig {
        name: "x".repeat(100),
        ..c
    };
    assert_eq!(long.sii_name().len(), 64);
}

proptest! {
    #[test]
    fn random_frames_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..300),
                                 ethercat in any::<bool>()) {
        let mut chain = EmulatedChain::csv_drives(2);
        let mut frame = bytes;
        if ethercat && frame.len() >= 14 {
            frame[12] = 0x88;
            frame[13] = 0xA4;
            frame[6] &= !0x02;
        }
        let _ = chain.process(&mut frame, MonoTime::from_secs_f64(1.0));
        prop_assert_eq!(chain.stats().frames, 1);
    }
}

#[test]
fn a_master_that_stops_sending_lets_the_sm_watchdog_drop_the_drives_to_safe_op() {
    let rig = rig(3);
    let group = to_op(&rig);
    enable_all(&rig, &group, 3);
    for _ in 0..50 {
        cycle(&rig, &group, |_, tx| enable_step(tx.statusword, 200_000));
    }
    {
        let chain = rig.chain.lock();
        for i in 0..3 {
            let d = chain.drive(i).unwrap();
            assert_eq!(d.state(), DriveState::OperationEnabled);
            assert!(d.velocity() > 100_000.0, "drive {i}: {}", d.velocity());
            // The power-on watchdog: 2498 + 2 ticks of 40 ns, 1000 times: 100 ms.
            assert_eq!(d.esc().pd_watchdog_ns(), Some(100_000_000));
            assert!(!d.esc().pd_watchdog_expired());
        }
    }
    // The master goes silent: no frame at all, the drives' time runs on.
    let silent = rig.clock.now();
    let mut tripped_after = None;
    for ms in 1..=1000u64 {
        rig.clock.advance(Duration::from_millis(1));
        let mut chain = rig.chain.lock();
        chain.advance(rig.clock.now());
        if (0..3).all(|i| chain.drive(i).unwrap().al_state() == 4) {
            tripped_after = Some(ms);
            break;
        }
    }
    let tripped_after = tripped_after.expect("the watchdog never expired");
    assert!((100..=101).contains(&tripped_after), "{tripped_after} ms");
    assert!(rig.clock.now() > silent);
    // Braking at 0x6085 (4e6 increments/s^2) from 200 000 increments/s: 50 ms.
    for _ in 0..100 {
        rig.clock.advance(Duration::from_millis(1));
        rig.chain.lock().advance(rig.clock.now());
    }
    {
        let chain = rig.chain.lock();
        for i in 0..3 {
            let d = chain.drive(i).unwrap();
            let esc = d.esc();
            assert_eq!(
                esc.al_status(),
                0x0014,
                "drive {i}: SAFE-OP with the error bit"
            );
            assert_eq!(esc.al_status_code(), 0x001B, "drive {i}");
            assert!(esc.pd_watchdog_expired());
            assert_eq!(esc.u16_at(0x0440) & 1, 0);
            assert_eq!(esc.pd_watchdog_count(), 1);
            assert_eq!(d.target_velocity(), 0);
            assert_eq!(d.velocity(), 0.0, "drive {i}");
            assert_eq!(d.state(), DriveState::SwitchOnDisabled);
            assert_eq!(d.stats().watchdog_trips, 1);
        }
    }
    // What the master sees when it comes back: SAFE-OP, the error bit and the code.
    let sd = group.subdevice(rig.md, 1).unwrap();
    let status: u16 = block_on(sd.register_read(0x0130u16)).unwrap();
    assert_eq!(status, 0x0014);
    let code: AlStatusCode = block_on(sd.register_read(0x0134u16)).unwrap();
    assert_eq!(code, AlStatusCode::SyncManagerWatchdog);
}

#[test]
fn process_data_keeps_the_sm_watchdog_from_expiring_and_its_registers_set_its_period() {
    let rig = rig(1);
    let md = rig.md;
    let group = block_on(md.init_single_group::<8, 64>(rig.now())).expect("init");
    for sd in group.iter(md) {
        block_on(write_csv_mapping(&sd)).expect("mapping");
        // 20 ms: 200 increments of 100 us.
        block_on(sd.register_write(0x0420u16, 200u16)).unwrap();
    }
    let group = block_on(group.into_op(md)).expect("into_op");
    enable_all(&rig, &group, 1);
    // 10 ms cycles keep a 20 ms watchdog fed for as long as they run.
    for _ in 0..100 {
        cycle(&rig, &group, |_, tx| enable_step(tx.statusword, 1000));
    }
    {
        let chain = rig.chain.lock();
        let d = chain.drive(0).unwrap();
        assert_eq!(d.esc().pd_watchdog_ns(), Some(20_000_000));
        assert_eq!(d.al_state(), 8);
        assert_eq!(d.stats().watchdog_trips, 0);
    }
    // One gap of 30 ms: the next frame finds it expired before its outputs land.
    rig.clock.advance(Duration::from_millis(30));
    cycle(&rig, &group, |_, tx| enable_step(tx.statusword, 1000));
    let chain = rig.chain.lock();
    let d = chain.drive(0).unwrap();
    assert_eq!(d.al_state(), 4);
    assert_eq!(d.esc().al_status_code(), 0x001B);
}
