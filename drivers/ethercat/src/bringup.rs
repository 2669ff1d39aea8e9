//! Bring-up: discovery, the identity check, the CSV mapping by SDO in PRE-OP, each drive's SM
//! watchdog, DC SYNC0 and OP with process data running (`docs/protocols/ethercat.md` §3.2,
//! §3.8).

use ethercrab::subdevice_group::{DcConfiguration, HasDc, Op, PreOpPdi, SafeOp};
use ethercrab::{AlStatusCode, DcSupport, DcSync, MainDevice, RegisterAddress, SubDeviceState};
use tandem_cia402::objects as obj;
use tandem_cia402::{CsvRxPdo, CsvTxPdo, ModeOfOperation};
use tandem_hal::Clock;

use crate::config::{Settings, SyncMode, WATCHDOG_DIVIDER};
use crate::error::{EthercatError, bus};
use crate::transport::{Group, MAX_PDI, MAX_SUBDEVICES, WAIT_LOOP_DELAY};

/// The group in OP, in the synchronisation it was brought up with.
pub(crate) enum Running {
    FreeRun(Group<Op>),
    Sync0(Group<Op, HasDc>),
}

/// One SubDevice as discovery found it.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct SubDeviceInfo {
    /// Position in the chain, from 0.
    pub index: usize,
    /// Configured station address (0x1000 + index).
    pub address: u16,
    /// Station alias (0 = none).
    pub alias: u16,
    /// Vendor id (SII word 0x0008).
    pub vendor_id: u32,
    /// Product code.
    pub product_code: u32,
    /// Revision.
    pub revision: u32,
    /// Serial number.
    pub serial: u32,
    /// The SII name (General category's order string), or ethercrab's fallback.
    pub name: String,
    /// AL state after discovery ("PRE-OP" normally).
    pub state: String,
    /// Whether it supports distributed clocks (at least as a reference clock).
    pub dc: bool,
    /// Whether it can generate SYNC0 (enhanced DC sync in 0x0008), which `sync = "dc-sync0"`
    /// needs.
    pub dc_sync0: bool,
    /// Its sync-manager (process-data) watchdog as its registers hold it, ns: (0x0400 + 2) x
    /// 40 ns x 0x0420; `None` when 0x0420 is 0 (off) or the registers did not answer.
    pub sm_watchdog_ns: Option<u64>,
    /// Whether its output sync manager triggers that watchdog (control bit 6); `None` while no
    /// output sync manager is configured (after a scan, which stops in PRE-OP).
    pub sm_watchdog_trigger: Option<bool>,
}

impl SubDeviceInfo {
    pub(crate) fn of<S>(index: usize, sd: &ethercrab::SubDeviceRef<'_, S>, state: String) -> Self
    where
        S: core::ops::Deref<Target = ethercrab::SubDevice>,
    {
        let identity = sd.identity();
        SubDeviceInfo {
            index,
            address: sd.configured_address(),
            alias: sd.alias_address(),
            vendor_id: identity.vendor_id,
            product_code: identity.product_id,
            revision: identity.revision,
            serial: identity.serial,
            name: sd.name().to_string(),
            state,
            dc: sd.dc_support().any(),
            dc_sync0: matches!(sd.dc_support(), DcSupport::Bits32 | DcSupport::Bits64),
            sm_watchdog_ns: None,
            sm_watchdog_trigger: None,
        }
    }

    /// Fills the watchdog fields from the SubDevice's registers.
    pub(crate) async fn read_watchdog<S>(&mut self, sd: &ethercrab::SubDeviceRef<'_, S>)
    where
        S: core::ops::Deref<Target = ethercrab::SubDevice>,
    {
        let divider = sd
            .register_read::<u16>(RegisterAddress::WatchdogDivider)
            .await;
        let time = sd
            .register_read::<u16>(RegisterAddress::SyncManagerWatchdog)
            .await;
        self.sm_watchdog_ns = match (divider, time) {
            (Ok(divider), Ok(time)) if time > 0 => Some(watchdog_ns(divider, time)),
            _ => None,
        };
        self.sm_watchdog_trigger = output_sm(sd)
            .await
            .ok()
            .flatten()
            .map(|sm| sm.control & SM_CONTROL_WATCHDOG != 0);
    }
}

/// The ESC's watchdog period for `divider` (0x0400) and `time` (0x0420), ns: `time`
/// increments of (`divider` + 2) ticks of 40 ns (`docs/protocols/ethercat.md` §3.8).
pub fn watchdog_ns(divider: u16, time: u16) -> u64 {
    (u64::from(divider) + 2) * 40 * u64::from(time)
}

/// SM control bit 6: writes to the sync manager's area trigger the process-data watchdog.
const SM_CONTROL_WATCHDOG: u8 = 0x40;
/// The registers of sync manager n start at 0x0800 + 8 n.
const SM_REGISTERS: u16 = 0x0800;
/// Sync managers searched for the output one (a CoE drive has four).
const SM_SEARCHED: u16 = 8;

/// One sync manager as the bring-up needs it.
#[derive(Clone, Copy, Debug)]
struct SmControl {
    /// The address of its registers.
    base: u16,
    /// Control byte (+4).
    control: u8,
    /// Activation byte (+6).
    enable: u8,
}

/// The output sync manager: enabled, buffered (control bits 0..1 = 0), written by the master
/// (bits 2..3 = 1), with a length; `None` when there is none.
async fn output_sm<S>(
    sd: &ethercrab::SubDeviceRef<'_, S>,
) -> Result<Option<SmControl>, ethercrab::error::Error>
where
    S: core::ops::Deref<Target = ethercrab::SubDevice>,
{
    for n in 0..SM_SEARCHED {
        let base = SM_REGISTERS + 8 * n;
        let len = sd.register_read::<u16>(base + 2).await?;
        let control = sd.register_read::<u8>(base + 4).await?;
        let enable = sd.register_read::<u8>(base + 6).await?;
        if enable & 1 != 0 && len > 0 && control & 0x0F == 0x04 {
            return Ok(Some(SmControl {
                base,
                control,
                enable,
            }));
        }
    }
    Ok(None)
}

/// The SM watchdog of one drive in PRE-OP with its process data mapped
/// (`docs/protocols/ethercat.md` §3.8): the divider for a 100 us increment, the watchdog
/// time, and the trigger bit of the output sync manager (set while the SM is disabled, as an
/// ESC takes a new control byte only then), each read back.
async fn configure_watchdog<S>(
    sd: &ethercrab::SubDeviceRef<'_, S>,
    wheel: usize,
    increments: u16,
) -> Result<(), EthercatError>
where
    S: core::ops::Deref<Target = ethercrab::SubDevice>,
{
    let refused = |reason: String| EthercatError::Watchdog {
        wheel,
        address: sd.configured_address(),
        name: sd.name().to_string(),
        reason,
    };
    sd.register_write(RegisterAddress::WatchdogDivider, WATCHDOG_DIVIDER)
        .await
        .map_err(bus("writing the watchdog divider 0x0400"))?;
    sd.register_write(RegisterAddress::SyncManagerWatchdog, increments)
        .await
        .map_err(bus("writing the SM watchdog time 0x0420"))?;
    let sm = output_sm(sd)
        .await
        .map_err(bus("reading the sync managers"))?
        .ok_or_else(|| refused("it has no output sync manager".to_string()))?;
    if sm.control & SM_CONTROL_WATCHDOG == 0 {
        let step = || bus("setting the output SM's watchdog trigger");
        sd.register_write(sm.base + 6, sm.enable & !1)
            .await
            .map_err(step())?;
        sd.register_write(sm.base + 4, sm.control | SM_CONTROL_WATCHDOG)
            .await
            .map_err(step())?;
        sd.register_write(sm.base + 6, sm.enable)
            .await
            .map_err(step())?;
    }
    let step = || bus("reading the watchdog back");
    let divider = sd
        .register_read::<u16>(RegisterAddress::WatchdogDivider)
        .await
        .map_err(step())?;
    let time = sd
        .register_read::<u16>(RegisterAddress::SyncManagerWatchdog)
        .await
        .map_err(step())?;
    let control = sd.register_read::<u8>(sm.base + 4).await.map_err(step())?;
    if divider != WATCHDOG_DIVIDER || time != increments {
        return Err(refused(format!(
            "0x0400/0x0420 read {divider}/{time} after {WATCHDOG_DIVIDER}/{increments} was written"
        )));
    }
    if control & SM_CONTROL_WATCHDOG == 0 {
        return Err(refused(format!(
            "the output SM at {:#06x} kept control {control:#04x} without the trigger bit",
            sm.base
        )));
    }
    Ok(())
}

pub(crate) fn state_name(state: ethercrab::SubDeviceState) -> String {
    use ethercrab::SubDeviceState as S;
    match state {
        S::None => "NONE".to_string(),
        S::Init => "INIT".to_string(),
        S::PreOp => "PRE-OP".to_string(),
        S::Bootstrap => "BOOT".to_string(),
        S::SafeOp => "SAFE-OP".to_string(),
        S::Op => "OP".to_string(),
        S::Other(raw) => format!("0x{raw:02x}"),
    }
}

pub(crate) async fn bring_up<C: Clock>(
    md: &MainDevice<'static>,
    clock: &C,
    s: &Settings,
) -> Result<(Running, Vec<SubDeviceInfo>), EthercatError> {
    let now = || clock.now().as_nanos();
    let mut group = md
        .init_single_group::<MAX_SUBDEVICES, MAX_PDI>(now)
        .await
        .map_err(bus("discovering the chain"))?;
    if group.len() != s.drives.len() {
        return Err(EthercatError::DriveCount {
            found: group.len(),
            expected: s.drives.len(),
        });
    }
    let mut drives = Vec::with_capacity(group.len());
    for ((index, sd), expected) in group.iter(md).enumerate().zip(&s.drives) {
        let id = sd.identity();
        if !expected.matches(id.vendor_id, id.product_id, id.revision, id.serial) {
            return Err(EthercatError::Identity {
                index,
                address: sd.configured_address(),
                name: sd.name().to_string(),
                vendor_id: id.vendor_id,
                product_code: id.product_id,
                revision: id.revision,
                serial: id.serial,
                expected: expected.clone(),
            });
        }
        drives.push(SubDeviceInfo::of(index, &sd, "PRE-OP".to_string()));
    }
    for ((wheel, sd), quick_stop) in group.iter(md).enumerate().zip(&s.quick_stop_counts) {
        map_csv(&sd, wheel, *quick_stop).await?;
    }
    let running = if use_sync0(s.sync, &drives)? {
        for mut sd in group.iter_mut(md) {
            sd.set_dc_sync(DcSync::Sync0);
        }
        let dc = DcConfiguration {
            start_delay: s.dc_start_delay,
            sync0_period: s.cycle_period,
            sync0_shift: s.sync0_shift,
        };
        let group = group
            .into_pre_op_pdi(md)
            .await
            .map_err(bus("mapping the process data"))?;
        watchdogs(&group, md, s, &mut drives).await?;
        let group = group
            .configure_dc_sync(md, dc)
            .await
            .map_err(bus("configuring DC SYNC0"))?
            .into_safe_op(md)
            .await
            .map_err(bus("PRE-OP to SAFE-OP"))?;
        Running::Sync0(into_op(group, md, s).await?)
    } else {
        let group = group
            .into_pre_op_pdi(md)
            .await
            .map_err(bus("mapping the process data"))?;
        watchdogs(&group, md, s, &mut drives).await?;
        let group = group
            .into_safe_op(md)
            .await
            .map_err(bus("PRE-OP to SAFE-OP"))?;
        Running::FreeRun(into_op(group, md, s).await?)
    };
    for d in &mut drives {
        d.state = "OP".to_string();
    }
    Ok((running, drives))
}

/// Every drive's SM watchdog, configured and read back into `drives`.
async fn watchdogs<DC>(
    group: &Group<PreOpPdi, DC>,
    md: &MainDevice<'static>,
    s: &Settings,
    drives: &mut [SubDeviceInfo],
) -> Result<(), EthercatError> {
    for ((wheel, sd), info) in group.iter(md).enumerate().zip(drives.iter_mut()) {
        configure_watchdog(&sd, wheel, s.sm_watchdog_increments).await?;
        info.read_watchdog(&sd).await;
    }
    Ok(())
}

/// Whether to run DC SYNC0, for the configured mode and the drives found.
fn use_sync0(mode: SyncMode, drives: &[SubDeviceInfo]) -> Result<bool, EthercatError> {
    let unable = drives.iter().find(|d| !d.dc_sync0);
    match (mode, unable) {
        (SyncMode::FreeRun, _) => Ok(false),
        (SyncMode::Auto, unable) => Ok(unable.is_none()),
        (SyncMode::DcSync0, None) => Ok(true),
        (SyncMode::DcSync0, Some(d)) => Err(EthercatError::NoSync0 {
            wheel: d.index,
            address: d.address,
            name: d.name.clone(),
        }),
    }
}

/// SAFE-OP to OP with process data running: the mapping checked, OP requested, then zeros
/// exchanged (controlword 0: no motion) until the whole group is there, since drives may want
/// valid process data, or SYNC0 running, before they enter OP (`docs/protocols/ethercat.md` §2.3).
async fn into_op<DC>(
    group: Group<SafeOp, DC>,
    md: &MainDevice<'static>,
    s: &Settings,
) -> Result<Group<Op, DC>, EthercatError> {
    for (wheel, sd) in group.iter(md).enumerate() {
        let (inputs, outputs) = (sd.inputs_raw().len(), sd.outputs_raw().len());
        if inputs != CsvTxPdo::LEN || outputs != CsvRxPdo::LEN {
            return Err(EthercatError::Mapping {
                wheel,
                inputs,
                outputs,
                want_inputs: CsvTxPdo::LEN,
                want_outputs: CsvRxPdo::LEN,
            });
        }
    }
    let group = group
        .request_into_op(md)
        .await
        .map_err(bus("requesting OP"))?;
    let mut attempts = 0u32;
    let limit = (s.state_timeout.as_secs_f64() / WAIT_LOOP_DELAY.as_secs_f64()).ceil() as u32;
    loop {
        let response = group.tx_rx(md).await.map_err(bus("SAFE-OP to OP"))?;
        if response.all_op() {
            return Ok(group);
        }
        // ethercrab's state checks drop the error indicator (0x0130 bit 4), so read it: once a
        // drive has refused, waiting is in vain.
        attempts += 1;
        if let Some(refused) = not_in_op(&group, md, attempts > limit).await {
            return Err(refused);
        }
        if attempts > limit {
            return Err(EthercatError::Bus {
                step: "SAFE-OP to OP",
                source: ethercrab::error::Error::StateTransition,
            });
        }
        async_io::Timer::after(WAIT_LOOP_DELAY).await;
    }
}

/// The state in an AL status word (0x0130), with the error indicator.
fn al_state_name(status: u16) -> String {
    let state = match status & 0x0F {
        0x01 => SubDeviceState::Init,
        0x02 => SubDeviceState::PreOp,
        0x03 => SubDeviceState::Bootstrap,
        0x04 => SubDeviceState::SafeOp,
        0x08 => SubDeviceState::Op,
        other => SubDeviceState::Other(other as u8),
    };
    let name = state_name(state);
    if status & u16::from(AL_ERROR_INDICATOR) != 0 {
        format!("{name} with the error indicator")
    } else {
        name
    }
}

/// The AL status error indicator bit of 0x0130.
const AL_ERROR_INDICATOR: u8 = 0x10;

/// The first drive that refused OP (the AL status error indicator), with its AL status code
/// (0x0134); with `any`, the first drive that is not in OP for whatever reason.
async fn not_in_op<DC>(
    group: &Group<Op, DC>,
    md: &MainDevice<'static>,
    any: bool,
) -> Option<EthercatError> {
    for (wheel, sd) in group.iter(md).enumerate() {
        let Ok(status) = sd.register_read::<u16>(RegisterAddress::AlStatus).await else {
            continue;
        };
        let refused = status & u16::from(AL_ERROR_INDICATOR) != 0;
        if !refused && (!any || status & 0x0F == 0x08) {
            continue;
        }
        let code = sd
            .register_read::<u16>(RegisterAddress::AlStatusCode)
            .await
            .unwrap_or(0);
        let meaning = sd
            .register_read::<AlStatusCode>(RegisterAddress::AlStatusCode)
            .await
            .map_or_else(|_| "unreadable".to_string(), |c| c.to_string());
        return Some(EthercatError::OpRefused {
            wheel,
            address: sd.configured_address(),
            name: sd.name().to_string(),
            state: al_state_name(status),
            code,
            meaning,
        });
    }
    None
}

/// The CSV mapping by SDO in PRE-OP (`docs/protocols/ethercat.md` §2.3 and `docs/protocols/cia402.md` §1.5).
async fn map_csv<S>(
    sd: &ethercrab::SubDeviceRef<'_, S>,
    wheel: usize,
    quick_stop_counts: u32,
) -> Result<(), EthercatError>
where
    S: core::ops::Deref<Target = ethercrab::SubDevice>,
{
    let step = |what: &'static str| bus(what);
    sd.sdo_write(obj::SM2_ASSIGN, 0, 0u8)
        .await
        .map_err(step("SDO 0x1C12:00 = 0"))?;
    sd.sdo_write(obj::RXPDO1_MAPPING, 0, 0u8)
        .await
        .map_err(step("SDO 0x1600:00 = 0"))?;
    for (sub, entry) in (1u8..).zip(CsvRxPdo::MAPPING) {
        sd.sdo_write(obj::RXPDO1_MAPPING, sub, entry)
            .await
            .map_err(step("SDO 0x1600 entries"))?;
    }
    sd.sdo_write(obj::RXPDO1_MAPPING, 0, 2u8)
        .await
        .map_err(step("SDO 0x1600:00 = 2"))?;
    sd.sdo_write_array(obj::SM2_ASSIGN, [obj::RXPDO1_MAPPING])
        .await
        .map_err(step("SDO 0x1C12 = [0x1600]"))?;
    sd.sdo_write(obj::SM3_ASSIGN, 0, 0u8)
        .await
        .map_err(step("SDO 0x1C13:00 = 0"))?;
    sd.sdo_write(obj::TXPDO1_MAPPING, 0, 0u8)
        .await
        .map_err(step("SDO 0x1A00:00 = 0"))?;
    for (sub, entry) in (1u8..).zip(CsvTxPdo::MAPPING) {
        sd.sdo_write(obj::TXPDO1_MAPPING, sub, entry)
            .await
            .map_err(step("SDO 0x1A00 entries"))?;
    }
    sd.sdo_write(obj::TXPDO1_MAPPING, 0, 3u8)
        .await
        .map_err(step("SDO 0x1A00:00 = 3"))?;
    sd.sdo_write_array(obj::SM3_ASSIGN, [obj::TXPDO1_MAPPING])
        .await
        .map_err(step("SDO 0x1C13 = [0x1A00]"))?;
    sd.sdo_write(
        obj::MODES_OF_OPERATION,
        0,
        ModeOfOperation::CyclicSynchronousVelocity.raw(),
    )
    .await
    .map_err(step("SDO 0x6060 = 9 (CSV)"))?;
    sd.sdo_write(obj::QUICK_STOP_DECELERATION, 0, quick_stop_counts)
        .await
        .map_err(step("SDO 0x6085 (quick-stop deceleration)"))?;
    let mode: i8 = sd
        .sdo_read(obj::MODES_OF_OPERATION_DISPLAY, 0)
        .await
        .map_err(step("SDO read 0x6061"))?;
    if mode != ModeOfOperation::CyclicSynchronousVelocity.raw() {
        return Err(EthercatError::ModeNotAccepted { wheel, mode });
    }
    Ok(())
}
