//! The base: the group in OP, one process-data exchange per cycle and the cyclic logic on
//! it, as an [`OmniBase`].

use core::time::Duration;
use std::sync::Arc;

use ethercrab::subdevice_group::Op;
use ethercrab::{MainDevice, RegisterAddress};
use futures_lite::future::block_on;
use parking_lot::Mutex;
use tandem_cia402::CsvTxPdo;
use tandem_cia402::objects as obj;
use tandem_hal::base::MAX_WHEELS;
use tandem_hal::{BaseLimits, BaseState, Clock, ErrorType, MonotonicClock, OmniBase, Twist2};

use crate::bringup::{Running, SubDeviceInfo, bring_up};
use crate::config::{EthercatBaseConfig, SyncMode};
use crate::cyclic::{CycleStats, Session};
use crate::error::{EthercatError, bus};
use crate::transport::{Group, Master, Transport, start_master};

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
    pub(crate) core: Arc<Mutex<Session>>,
    pub(crate) clock: C,
    drives: Vec<SubDeviceInfo>,
    pub(crate) cycle_period: Duration,
    pub(crate) next_cycle_wait: Option<Duration>,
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
        if self.core.lock().take_op_recovery() {
            match &self.group {
                Running::FreeRun(group) => recover_op(group, md),
                Running::Sync0(group) => recover_op(group, md),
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

    /// Whether the command went stale: no `set_twist` within `command_timeout` while
    /// enabled, so the base ramped to zero and holds until the next `set_twist`.
    pub fn command_stale(&self) -> bool {
        self.core.lock().command_stale()
    }

    /// The configured cycle period.
    pub fn cycle_period(&self) -> Duration {
        self.cycle_period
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

/// Sends every SubDevice that is not in OP back there, acknowledging its error
/// (`docs/protocols/ethercat.md` §3.8): a drive whose SM watchdog expired waits in SAFE-OP
/// with the error bit until the master writes OP with the acknowledge bit (0x0018). A
/// SubDevice that does not answer is left to the working counter.
fn recover_op<DC>(group: &Group<Op, DC>, md: &MainDevice<'static>) {
    for sd in group.iter(md) {
        let Ok(status) = block_on(sd.register_read::<u16>(RegisterAddress::AlStatus)) else {
            continue;
        };
        if status & AL_STATE_MASK != AL_OP {
            let _ = block_on(sd.register_write(RegisterAddress::AlControl, AL_OP | AL_ERROR_ACK));
        }
    }
}

/// The state bits of AL status and AL control.
const AL_STATE_MASK: u16 = 0x000F;
/// AL state OP.
const AL_OP: u16 = 0x0008;
/// AL control bit 4: acknowledge the error indicator.
const AL_ERROR_ACK: u16 = 0x0010;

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
