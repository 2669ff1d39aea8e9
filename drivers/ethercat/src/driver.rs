//! The EtherCAT master on ethercrab, as an [`OmniBase`].

use core::time::Duration;
use std::io;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;

use ethercrab::subdevice_group::{DcConfiguration, HasDc, NoDc, Op, PreOp, SafeOp};
use ethercrab::{
    AlStatusCode, DcSupport, DcSync, DefaultLock, MainDevice, MainDeviceConfig, PduRx, PduStorage,
    PduTx, RegisterAddress, RetryBehaviour, SubDeviceGroup, SubDeviceState, Timeouts,
};
use futures_lite::future::block_on;
use parking_lot::Mutex;
use tandem_cia402::objects as obj;
use tandem_cia402::{CsvRxPdo, CsvTxPdo, ModeOfOperation};
use tandem_hal::base::MAX_WHEELS;
use tandem_hal::{BaseLimits, BaseState, Clock, ErrorType, MonotonicClock, OmniBase, Twist2};
use tandem_io::periodic::{Schedule, StopSignal};

use crate::config::{EthercatBaseConfig, Settings, SyncMode};
use crate::cyclic::{CycleStats, Session};
use crate::error::{EthercatError, bus};

/// SubDevices one group holds at most (a power of two, `docs/protocols/ethercat.md` §2.1).
pub const MAX_SUBDEVICES: usize = 16;
/// Process-image bytes one group holds at most.
pub const MAX_PDI: usize = 512;
/// Frames in flight at most (a power of two below 256).
const FRAMES: usize = 16;
/// Ethernet frame bytes per frame slot: a standard 1500-byte MTU frame.
const FRAME_DATA: usize = PduStorage::element_size(1100);
/// ethercrab's PDU storage as this driver sizes it.
pub type Storage = PduStorage<FRAMES, FRAME_DATA>;
/// How often ethercrab polls a SubDevice while it waits for a state or the EEPROM.
const WAIT_LOOP_DELAY: Duration = Duration::from_millis(1);

type Group<S, DC = NoDc> = SubDeviceGroup<MAX_SUBDEVICES, MAX_PDI, DefaultLock, S, DC>;

/// The group in OP, in the synchronisation it was brought up with.
enum Running {
    FreeRun(Group<Op>),
    Sync0(Group<Op, HasDc>),
}

/// Something that keeps moving frames between ethercrab's PDU loop and the wire for as long
/// as it lives (a thread handle, an emulator link).
pub type PduPump = Box<dyn Send>;

/// Starts a PDU pump on the two ends of ethercrab's PDU loop.
pub type PumpStarter =
    Box<dyn FnOnce(PduTx<'static>, PduRx<'static>) -> io::Result<PduPump> + Send>;

/// Where the frames go.
pub enum Transport {
    /// A raw socket (AF_PACKET, EtherType 0x88A4) on this network interface, driven by
    /// ethercrab's `tx_rx_task` on its own thread. Needs root or CAP_NET_RAW.
    Interface(String),
    /// Any other pump, e.g. an in-process emulator (`docs/protocols/ethercat.md` §3.7 (1)).
    Custom(PumpStarter),
}

impl Transport {
    /// A custom pump from a closure.
    pub fn custom(
        start: impl FnOnce(PduTx<'static>, PduRx<'static>) -> io::Result<PduPump> + Send + 'static,
    ) -> Self {
        Transport::Custom(Box::new(start))
    }
}

impl core::fmt::Debug for Transport {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Transport::Interface(name) => f.debug_tuple("Interface").field(name).finish(),
            Transport::Custom(_) => f.write_str("Custom(..)"),
        }
    }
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
}

impl SubDeviceInfo {
    fn of<S>(index: usize, sd: &ethercrab::SubDeviceRef<'_, S>, state: String) -> Self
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
        }
    }
}

/// The ethercrab master and its PDU loop, the part discovery and the base share.
struct Master {
    md: Arc<MainDevice<'static>>,
    _pump: PduPump,
}

fn start_master(transport: Transport, s: &Settings) -> Result<Master, EthercatError> {
    // The PDU loop borrows its storage for as long as the master lives; leaking one storage
    // (about 18 KiB) per master gives it the 'static lifetime ethercrab's threads need.
    let storage: &'static Storage = Box::leak(Box::new(Storage::new()));
    let (tx, rx, pdu_loop) = storage.try_split().map_err(|()| EthercatError::Stopped {
        reason: "the PDU storage was split twice".to_string(),
    })?;
    let pump = match transport {
        Transport::Interface(interface) => spawn_raw_socket(&interface, tx, rx)?,
        Transport::Custom(start) => start(tx, rx).map_err(|e| EthercatError::Interface {
            interface: "custom transport".to_string(),
            reason: e.to_string(),
        })?,
    };
    let timeouts = Timeouts {
        state_transition: s.state_timeout,
        pdu: s.pdu_timeout,
        wait_loop_delay: WAIT_LOOP_DELAY,
        mailbox_response: s.mailbox_timeout,
        ..Timeouts::default()
    };
    let config = MainDeviceConfig {
        dc_static_sync_iterations: s.dc_sync_iterations,
        retry_behaviour: RetryBehaviour::None,
    };
    Ok(Master {
        md: Arc::new(MainDevice::new(pdu_loop, timeouts, config)),
        _pump: pump,
    })
}

/// ethercrab's raw-socket task on its own thread. The thread stays parked after the master
/// is dropped (ethercrab stops it only through its unsafe `release`); it ends with the
/// process.
fn spawn_raw_socket(
    interface: &str,
    tx: PduTx<'static>,
    rx: PduRx<'static>,
) -> Result<PduPump, EthercatError> {
    let open_error = |e: io::Error| EthercatError::Interface {
        interface: interface.to_string(),
        reason: e.to_string(),
    };
    let task = ethercrab::std::tx_rx_task(interface, tx, rx).map_err(open_error)?;
    let thread = std::thread::Builder::new()
        .name(format!("ethercat-{interface}"))
        .spawn(move || {
            let _ = block_on(task);
        })
        .map_err(open_error)?;
    Ok(Box::new(thread))
}

fn state_name(state: ethercrab::SubDeviceState) -> String {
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

/// Discovers the chain on `transport` and lists every SubDevice (`docs/protocols/ethercat.md` §3.2
/// steps 1-8: they end in PRE-OP). Uses the timeouts of `config`; its drive list is not
/// checked.
///
/// # Errors
/// [`EthercatError::Interface`] when the transport does not open, [`EthercatError::Bus`]
/// when discovery fails.
pub fn scan<C: Clock>(
    transport: Transport,
    clock: &C,
    config: &EthercatBaseConfig,
) -> Result<Vec<SubDeviceInfo>, EthercatError> {
    with_discovered(transport, clock, config, async |md, group| {
        let mut found = Vec::with_capacity(group.len());
        for (index, sd) in group.iter(md).enumerate() {
            let state = sd
                .status()
                .await
                .map_or_else(|e| format!("unknown ({e})"), |(st, _)| state_name(st));
            found.push(SubDeviceInfo::of(index, &sd, state));
        }
        Ok(found)
    })
}

/// Discovers the chain on `transport` (to PRE-OP) with the timeouts of `config`, whatever
/// drives it lists, and runs `work` on the group: what the bring-up tools share.
fn with_discovered<C: Clock, T>(
    transport: Transport,
    clock: &C,
    config: &EthercatBaseConfig,
    work: impl AsyncFnOnce(&MainDevice<'static>, &Group<PreOp>) -> Result<T, EthercatError>,
) -> Result<T, EthercatError> {
    let mut relaxed = config.clone();
    if relaxed.drives.len() < 3 {
        relaxed.drives = vec![crate::ExpectedDrive::default(); 3];
    }
    let s = relaxed.settings()?;
    let master = start_master(transport, &s)?;
    let md = &*master.md;
    let now = || clock.now().as_nanos();
    block_on(async {
        let group = md
            .init_single_group::<MAX_SUBDEVICES, MAX_PDI>(now)
            .await
            .map_err(bus("discovering the chain"))?;
        work(md, &group).await
    })
}

/// The largest value [`sdo_upload`] returns, bytes.
pub const MAX_SDO_UPLOAD: usize = 512;
/// The largest value [`sdo_download`] writes, bytes: ethercrab 0.7.1 writes expedited
/// transfers only (`docs/protocols/ethercat.md` §2.3).
pub const MAX_SDO_DOWNLOAD: usize = 4;

/// One SDO on one SubDevice of a discovered chain, for bring-up: discovery brings the line to
/// PRE-OP (as [`scan`] does), then `work` runs on the SubDevice at `position`.
fn with_subdevice<C: Clock, T>(
    transport: Transport,
    clock: &C,
    config: &EthercatBaseConfig,
    position: usize,
    work: impl AsyncFnOnce(
        &ethercrab::SubDeviceRef<'_, &ethercrab::SubDevice>,
    ) -> Result<T, EthercatError>,
) -> Result<T, EthercatError> {
    with_discovered(transport, clock, config, async |md, group| {
        let found = group.len();
        let sd = group
            .iter(md)
            .nth(position)
            .ok_or(EthercatError::NoSuchSubDevice { position, found })?;
        work(&sd).await
    })
}

/// Reads object `index`:`sub` of the SubDevice at `position` (from 0, chain order) by CoE
/// SDO upload (expedited, normal or segmented), after discovering the chain on `transport`.
/// For bring-up (`tandem ecat sdo read`); the drives stay in PRE-OP.
///
/// # Errors
/// [`EthercatError::NoSuchSubDevice`], [`EthercatError::Bus`] with ethercrab's mailbox error
/// (an SDO abort names the object and the abort code; a value longer than
/// [`MAX_SDO_UPLOAD`] is "too long").
pub fn sdo_upload<C: Clock>(
    transport: Transport,
    clock: &C,
    config: &EthercatBaseConfig,
    position: usize,
    index: u16,
    sub: u8,
) -> Result<Vec<u8>, EthercatError> {
    with_subdevice(transport, clock, config, position, async |sd| {
        let value: heapless::Vec<u8, MAX_SDO_UPLOAD> = sd
            .sdo_read(index, sub)
            .await
            .map_err(bus("the SDO upload"))?;
        Ok(value.to_vec())
    })
}

/// Writes `data` (1 to [`MAX_SDO_DOWNLOAD`] bytes, little-endian as CoE is) to object
/// `index`:`sub` of the SubDevice at `position` by expedited SDO download, after discovering
/// the chain on `transport`. For bring-up (`tandem ecat sdo write`); the drives stay in
/// PRE-OP, where drives accept their configuration.
///
/// # Errors
/// [`EthercatError::SdoLength`] for an empty or longer value,
/// [`EthercatError::NoSuchSubDevice`], [`EthercatError::Bus`] (an SDO abort names the object
/// and the abort code).
pub fn sdo_download<C: Clock>(
    transport: Transport,
    clock: &C,
    config: &EthercatBaseConfig,
    position: usize,
    index: u16,
    sub: u8,
    data: &[u8],
) -> Result<(), EthercatError> {
    let written = match *data {
        [a] => Expedited::One(a),
        [a, b] => Expedited::Two(u16::from_le_bytes([a, b])),
        [a, b, c, d] => Expedited::Four(u32::from_le_bytes([a, b, c, d])),
        _ => return Err(EthercatError::SdoLength { len: data.len() }),
    };
    with_subdevice(transport, clock, config, position, async |sd| {
        let result = match written {
            Expedited::One(v) => sd.sdo_write(index, sub, v).await,
            Expedited::Two(v) => sd.sdo_write(index, sub, v).await,
            Expedited::Four(v) => sd.sdo_write(index, sub, v).await,
        };
        result.map_err(bus("the SDO download"))
    })
}

/// The sizes an expedited download carries (3 bytes is a legal CoE size that ethercrab's
/// typed writes cannot express).
#[derive(Clone, Copy)]
enum Expedited {
    One(u8),
    Two(u16),
    Four(u32),
}

/// The EtherCAT omni base: one CiA 402 drive per wheel, in CSV (`docs/protocols/ethercat.md` §2.3,§3.2, `docs/protocols/cia402.md` §1).
///
/// [`connect`](EthercatBase::connect) discovers the chain, checks every SubDevice's
/// identity against the configuration before writing anything, maps the CSV PDOs by SDO in
/// PRE-OP (0x1C12/0x1C13 cleared, 0x1600 = {0x6040, 0x60FF}, 0x1A00 = {0x6041, 0x6064,
/// 0x606C}, assigned again), sets 0x6060 = 9 (checked through 0x6061) and 0x6085, and
/// brings the group to OP with process data running. With DC SYNC0 (`sync`, the default
/// when every drive can) each drive's SYNC0 runs at the cycle period, and every cycle also
/// carries the reference clock's system time to the others (drift compensation) and tells
/// when the next cycle should start, [`next_cycle_wait`](EthercatBase::next_cycle_wait).
/// Each [`cycle`](EthercatBase::cycle) exchanges the process image once and runs the
/// [`Session`] logic on it. Call it every `cycle_period` yourself, or hand the base to
/// [`spawn`](EthercatBase::spawn).
pub struct EthercatBase<C: Clock = MonotonicClock> {
    master: Master,
    group: Running,
    core: Arc<Mutex<Session>>,
    clock: C,
    drives: Vec<SubDeviceInfo>,
    cycle_period: Duration,
    next_cycle_wait: Option<Duration>,
}

impl<C: Clock> core::fmt::Debug for EthercatBase<C> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("EthercatBase")
            .field("drives", &self.drives)
            .field("cycle_period", &self.cycle_period)
            .finish_non_exhaustive()
    }
}

impl<C: Clock> EthercatBase<C> {
    /// Brings the chain on `transport` to OP as described on [`EthercatBase`]. Blocks until
    /// it is there (a few hundred milliseconds with DC drift compensation on real drives).
    ///
    /// # Errors
    /// [`EthercatError::Config`], [`EthercatError::Interface`], [`EthercatError::DriveCount`]
    /// and [`EthercatError::Identity`] for the wrong chain, [`EthercatError::Mapping`] when
    /// the process image is not CSV after mapping, [`EthercatError::Bus`] for a failed step
    /// (an SDO abort names the object).
    pub fn connect(
        transport: Transport,
        clock: C,
        config: &EthercatBaseConfig,
    ) -> Result<Self, EthercatError> {
        let s = config.settings()?;
        let master = start_master(transport, &s)?;
        let (group, drives) = block_on(bring_up(&master.md, &clock, &s))?;
        let cycle_period = s.cycle_period;
        Ok(EthercatBase {
            master,
            group,
            core: Arc::new(Mutex::new(Session::new(s))),
            clock,
            drives,
            cycle_period,
            next_cycle_wait: None,
        })
    }

    /// How the drives are synchronised: [`SyncMode::DcSync0`] or [`SyncMode::FreeRun`] (what
    /// `auto` chose).
    pub fn sync_mode(&self) -> SyncMode {
        match self.group {
            Running::FreeRun(_) => SyncMode::FreeRun,
            Running::Sync0(_) => SyncMode::DcSync0,
        }
    }

    /// With DC SYNC0: how long after the start of the last [`cycle`](EthercatBase::cycle) the
    /// next should start, so that frames keep `sync0_shift` after the pulse (ethercrab's
    /// `CycleInfo::next_cycle_wait`, from the reference clock's system time). `None` in free
    /// run or before the first cycle.
    pub fn next_cycle_wait(&self) -> Option<Duration> {
        self.next_cycle_wait
    }

    /// The SubDevices driving the wheels, in wheel order.
    pub fn drives(&self) -> &[SubDeviceInfo] {
        &self.drives
    }

    /// One process-data exchange: the outputs computed by the previous cycle go out, the
    /// inputs come back and run the [`Session`] logic (a newly faulted drive's 0x603F is read
    /// by SDO in the same call), whose outputs wait for the next cycle. Blocks for one round
    /// trip. Does not allocate.
    ///
    /// # Errors
    /// [`EthercatError::WorkingCounter`] when the working counter is wrong (the base has
    /// quick-stopped), [`EthercatError::Bus`] when the frame did not come back (treated the
    /// same way).
    pub fn cycle(&mut self) -> Result<(), EthercatError> {
        let md = &*self.master.md;
        let result = match &self.group {
            Running::FreeRun(group) => block_on(group.tx_rx(md)).map(|r| (r.working_counter, None)),
            Running::Sync0(group) => block_on(group.tx_rx_dc(md))
                .map(|r| (r.working_counter, Some(r.extra.next_cycle_wait))),
        };
        let now = self.clock.now();
        let (working_counter, failure) = match result {
            Ok((working_counter, next_cycle_wait)) => {
                self.next_cycle_wait = next_cycle_wait;
                (Some(working_counter), None)
            }
            Err(e) => (None, Some(bus("the cyclic exchange")(e))),
        };
        let mut inputs = [None; MAX_WHEELS];
        if working_counter.is_some() {
            match &self.group {
                Running::FreeRun(group) => read_inputs(group, md, &mut inputs),
                Running::Sync0(group) => read_inputs(group, md, &mut inputs),
            }
        }
        let count = self.drives.len().min(MAX_WHEELS);
        let (new_faults, expected) = {
            let mut core = self.core.lock();
            let new = core.exchange(now, working_counter, inputs.get(..count).unwrap_or(&[]));
            (new, core.expected_working_counter())
        };
        if new_faults != 0 {
            match &self.group {
                Running::FreeRun(group) => read_fault_codes(group, md, &self.core, new_faults),
                Running::Sync0(group) => read_fault_codes(group, md, &self.core, new_faults),
            }
        }
        {
            let core = self.core.lock();
            match &self.group {
                Running::FreeRun(group) => write_outputs(group, md, &core),
                Running::Sync0(group) => write_outputs(group, md, &core),
            }
        }
        if let Some(failure) = failure {
            return Err(failure);
        }
        match working_counter {
            Some(got) if got != expected => Err(EthercatError::WorkingCounter { got, expected }),
            _ => Ok(()),
        }
    }

    /// The counters of the cyclic exchange.
    pub fn stats(&self) -> CycleStats {
        self.core.lock().stats()
    }

    /// The last statusword of `wheel`'s drive.
    pub fn statusword(&self, wheel: usize) -> Option<u16> {
        self.core.lock().statusword(wheel)
    }

    /// The configured cycle period.
    pub fn cycle_period(&self) -> Duration {
        self.cycle_period
    }
}

impl<C: Clock + 'static> EthercatBase<C> {
    /// Hands the base to its own thread, which runs [`cycle`](EthercatBase::cycle) every
    /// `cycle_period` on the injected clock (a late cycle runs at once; cycles missed by a
    /// stall are skipped, not made up). The handle is the [`OmniBase`].
    ///
    /// # Errors
    /// [`EthercatError::Stopped`] when the thread cannot start.
    pub fn spawn(self) -> Result<EthercatBaseHandle, EthercatError>
    where
        C: Send,
    {
        let core = Arc::clone(&self.core);
        let limits = core.lock().limits();
        let stop = Arc::new(StopSignal::new());
        let overruns = Arc::new(AtomicU64::new(0));
        let running = Arc::new(AtomicBool::new(true));
        let thread = {
            let stop = Arc::clone(&stop);
            let overruns = Arc::clone(&overruns);
            let running = Arc::clone(&running);
            std::thread::Builder::new()
                .name("ethercat-cycle".to_string())
                .spawn(move || {
                    run_cycles(self, &stop, &overruns);
                    running.store(false, Ordering::Release);
                })
                .map_err(|e| EthercatError::Stopped {
                    reason: format!("cannot start the cycle thread: {e}"),
                })?
        };
        Ok(EthercatBaseHandle {
            core,
            limits,
            stop,
            overruns,
            running,
            thread: Some(thread),
        })
    }
}

fn read_inputs<DC>(
    group: &Group<Op, DC>,
    md: &MainDevice<'static>,
    inputs: &mut [Option<CsvTxPdo>; MAX_WHEELS],
) {
    for (slot, sd) in inputs.iter_mut().zip(group.iter(md)) {
        *slot = CsvTxPdo::decode(&sd.inputs_raw()).ok();
    }
}

fn write_outputs<DC>(group: &Group<Op, DC>, md: &MainDevice<'static>, core: &Session) {
    for (i, sd) in group.iter(md).enumerate() {
        if let Some(pdo) = core.outputs(i) {
            let _ = pdo.encode(&mut sd.outputs_raw_mut());
        }
    }
}

/// 0x603F of the newly faulted `wheels` (a bit per wheel), by SDO.
fn read_fault_codes<DC>(
    group: &Group<Op, DC>,
    md: &MainDevice<'static>,
    core: &Mutex<Session>,
    wheels: u32,
) {
    for (i, sd) in group.iter(md).enumerate() {
        if wheels & (1 << i) == 0 {
            continue;
        }
        if let Ok(code) = block_on(sd.sdo_read::<u16>(obj::ERROR_CODE, 0)) {
            core.lock().set_fault_code(i, code);
        }
    }
}

fn run_cycles<C: Clock>(mut base: EthercatBase<C>, stop: &StopSignal, overruns: &AtomicU64) {
    let mut schedule = Schedule::new(base.clock.now(), base.cycle_period);
    loop {
        let started = base.clock.now();
        // Errors are in the state: the cyclic logic has already reacted to them.
        let _ = base.cycle();
        // With SYNC0, keep the phase the reference clock reports (`docs/protocols/ethercat.md` §2.4).
        let due = base
            .next_cycle_wait
            .map(|wait| started.saturating_add(wait));
        let pace = schedule.after_cycle(base.clock.now(), due);
        if pace.skipped {
            overruns.fetch_add(1, Ordering::Relaxed);
        }
        if stop.sleep(pace.wait) {
            return;
        }
    }
}

async fn bring_up<C: Clock>(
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
            .map_err(bus("mapping the process data"))?
            .configure_dc_sync(md, dc)
            .await
            .map_err(bus("configuring DC SYNC0"))?
            .into_safe_op(md)
            .await
            .map_err(bus("PRE-OP to SAFE-OP"))?;
        Running::Sync0(into_op(group, md, s).await?)
    } else {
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

/// The base running on its own thread (from [`EthercatBase::spawn`]): the [`OmniBase`]
/// calls only record what the next cycle sends. Dropping it stops the thread.
#[derive(Debug)]
pub struct EthercatBaseHandle {
    core: Arc<Mutex<Session>>,
    limits: BaseLimits,
    stop: Arc<StopSignal>,
    overruns: Arc<AtomicU64>,
    running: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl EthercatBaseHandle {
    /// The counters of the cyclic exchange.
    pub fn stats(&self) -> CycleStats {
        self.core.lock().stats()
    }

    /// Cycles the thread skipped because it woke a whole period late (VM or scheduler stalls).
    pub fn overruns(&self) -> u64 {
        self.overruns.load(Ordering::Relaxed)
    }

    /// Stops the cycle thread and waits for it.
    pub fn stop(mut self) {
        self.halt();
    }

    fn halt(&mut self) {
        self.stop.stop();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }

    fn alive(&self) -> Result<(), EthercatError> {
        if self.running.load(Ordering::Acquire) {
            Ok(())
        } else {
            Err(EthercatError::Stopped {
                reason: "the cycle thread ended".to_string(),
            })
        }
    }
}

impl Drop for EthercatBaseHandle {
    fn drop(&mut self) {
        self.halt();
    }
}

impl<C: Clock> ErrorType for EthercatBase<C> {
    type Error = EthercatError;
}

impl<C: Clock> OmniBase for EthercatBase<C> {
    fn set_twist(&mut self, twist: Twist2) -> Result<(), EthercatError> {
        self.core.lock().set_twist(twist)
    }
    fn state(&mut self) -> Result<BaseState, EthercatError> {
        self.core.lock().state()
    }
    fn enable(&mut self) -> Result<(), EthercatError> {
        self.core.lock().enable()
    }
    fn disable(&mut self) -> Result<(), EthercatError> {
        self.core.lock().disable();
        Ok(())
    }
    fn quick_stop(&mut self) -> Result<(), EthercatError> {
        self.core.lock().quick_stop();
        Ok(())
    }
    fn limits(&self) -> BaseLimits {
        self.core.lock().limits()
    }
}

impl ErrorType for EthercatBaseHandle {
    type Error = EthercatError;
}

impl OmniBase for EthercatBaseHandle {
    fn set_twist(&mut self, twist: Twist2) -> Result<(), EthercatError> {
        self.alive()?;
        self.core.lock().set_twist(twist)
    }
    fn state(&mut self) -> Result<BaseState, EthercatError> {
        self.alive()?;
        self.core.lock().state()
    }
    fn enable(&mut self) -> Result<(), EthercatError> {
        self.alive()?;
        self.core.lock().enable()
    }
    fn disable(&mut self) -> Result<(), EthercatError> {
        self.core.lock().disable();
        self.alive()
    }
    fn quick_stop(&mut self) -> Result<(), EthercatError> {
        self.core.lock().quick_stop();
        self.alive()
    }
    fn limits(&self) -> BaseLimits {
        self.limits
    }
}
