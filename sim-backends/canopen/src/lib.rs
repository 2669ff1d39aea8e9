#![doc = include_str!("../README.md")]
#![deny(missing_docs)]
//! The emulator: a CiA 402 drive node in cyclic synchronous velocity mode on any [`CanBus`],
//! for tests and simulation of the CANopen omni base without hardware (`docs/protocols/canopen.md` §1.3,
//! "an in-process simulated CiA 402 CANopen node behind the `CanBus` trait").
//!
//! [`DriveNode`] is the node without I/O: it takes frames and the time and queues the frames it
//! answers with; [`CanOpenDriveEmulator`] puts it on a bus. What it models:
//!
//! - **NMT slave** (CiA 301): boot-up message (`0x700 + node`, `[0x00]`) on the first step and
//!   after every reset, then pre-operational; start, stop, enter pre-operational, reset node
//!   (every object back to its default) and reset communication (0x1000..=0x1FFF back); SDO
//!   only outside stopped, PDOs only in operational. Leaving operational while operation is
//!   enabled disables the voltage (the abort-connection option code 0x6007 = 2).
//! - **Heartbeat producer**: every 0x1017 ms (0: off) with the NMT state.
//! - **SDO server**: expedited and segmented upload and download, one transfer at a time, the
//!   toggle bit checked, and the abort codes of CiA 301 for unknown objects and sub-indices,
//!   read-only objects, wrong lengths, invalid values, mapping errors and unknown commands
//!   (block transfer included). Strings: 0x1008 device name, 0x1009, 0x100A; 0x2000 is a
//!   read-write domain of up to [`USER_DATA_MAX`] bytes.
//! - **PDOs**: RPDO1..4 and TPDO1..4 with their communication (0x1400/0x1800 + n) and mapping
//!   (0x1600/0x1A00 + n) parameters, remapped by SDO with the CiA 301 rules (mapping changes
//!   only while the PDO is invalid and sub 0 is 0; objects checked for mappability and
//!   length; at most 64 bits). Synchronous RPDOs (type 0..=240) take effect at the next SYNC,
//!   asynchronous ones (254, 255) at once; synchronous TPDOs go out on every n-th SYNC,
//!   asynchronous ones on their event timer (0x1800 + n sub 5, ms; 0: never).
//! - **CiA 402**: the [`DriveStateMachine`] applied to the controlword at every SYNC and every
//!   step; mode 9 (CSV) only. Quick stop active is kept until commanded out (quick-stop
//!   option code 0x605A = 6 by default; the value is stored, the behaviour is always this). The wheel follows 0x60FF (increments/s) in operation enabled,
//!   limited by [`DriveEmulatorConfig::max_acceleration`]; it brakes to rest at the quick-stop
//!   deceleration 0x6085 in quick stop active and in every other state (a model choice: a
//!   disabled drive on a real base would coast).
//! - **Faults**: [`inject_fault`](DriveNode::inject_fault) sends the EMCY (code = 0x603F,
//!   register 0x1001 bit 0 and bit 5, device profile); the fault reset sends EMCY 0x0000,
//!   unless [`set_fault_persistent`](DriveNode::set_fault_persistent) keeps the drive in fault.
//! - **Bad input** (short SDO or NMT frames, unknown NMT commands, RPDOs shorter than their
//!   mapping, SYNC of more than one byte) is counted in [`EmulatorStats::malformed`] and
//!   otherwise ignored.

use core::time::Duration;
use std::collections::VecDeque;

use tandem_cia402::objects as obj;
use tandem_cia402::{DriveState, DriveStateMachine, ModeOfOperation, WheelModel};
use tandem_hal::{InvalidConfig, MonoTime};

use tandem_canopen::bus::CanBus;
use tandem_canopen::cob::{self, Cob};
use tandem_canopen::emcy::Emcy;
use tandem_canopen::frame::{CanFrame, NodeId};
use tandem_canopen::nmt::{NmtCommand, NmtRequest, NmtState};
use tandem_canopen::pdo::{COB_ID_INVALID, decode_mapping_entry};
use tandem_canopen::sdo::{SdoAbortCode, abort_bytes, command, initiate_bytes, multiplexer};

/// The largest value of the user-data domain 0x2000, bytes.
pub const USER_DATA_MAX: usize = 256;
/// Index of the read-write user-data domain (manufacturer range).
pub const USER_DATA: u16 = 0x2000;
/// 0x1008 Manufacturer device name (visible string).
pub const DEVICE_NAME: u16 = 0x1008;
/// 0x1009 Manufacturer hardware version (visible string).
pub const HARDWARE_VERSION: u16 = 0x1009;
/// 0x100A Manufacturer software version (visible string).
pub const SOFTWARE_VERSION: u16 = 0x100A;
/// 0x1014 COB-ID EMCY.
pub const EMCY_COB_ID: u16 = 0x1014;
/// 0x6007 Abort connection option code.
pub const ABORT_CONNECTION_OPTION: u16 = 0x6007;
/// 0x6080 Max motor speed (u32, increments/s).
pub const MAX_MOTOR_SPEED: u16 = 0x6080;
/// Error register bits set by an injected fault: generic (bit 0) and device profile (bit 5).
const FAULT_REGISTER: u8 = 0x21;
/// Frames one step reads at most; the rest wait for the next step.
const MAX_FRAMES_PER_STEP: usize = 1024;

/// Configuration of an emulated drive.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub struct DriveEmulatorConfig {
    /// Node id, 1..=127.
    pub node: u8,
    /// 0x1008 device name (default "tandem CiA 402 drive emulator").
    pub device_name: String,
    /// 0x1009 hardware version (default "emulated").
    pub hardware_version: String,
    /// 0x100A software version (default the crate version).
    pub software_version: String,
    /// 0x1018 sub 1..4: vendor id, product code, revision, serial number (default an
    /// unassigned vendor 0x0000_0000, product 0x402, revision 1, serial = node id).
    pub identity: [u32; 4],
    /// 0x1017 heartbeat period at boot, ms (default 0: off until the master sets it).
    pub heartbeat_ms: u16,
    /// The wheel's acceleration limit while following the target, increments/s^2 (default
    /// 2 000 000).
    pub max_acceleration: f64,
    /// 0x6085 quick-stop deceleration at boot, increments/s^2 (default 4 000 000).
    pub quick_stop_deceleration: u32,
    /// 0x6080 max motor speed: the target velocity is clamped to it, increments/s (default
    /// 10 000 000).
    pub max_speed: u32,
}

impl DriveEmulatorConfig {
    /// The defaults for node `node`.
    pub fn new(node: u8) -> Self {
        DriveEmulatorConfig {
            node,
            device_name: "tandem CiA 402 drive emulator".to_string(),
            hardware_version: "emulated".to_string(),
            software_version: env!("CARGO_PKG_VERSION").to_string(),
            identity: [0, 0x402, 1, u32::from(node)],
            heartbeat_ms: 0,
            max_acceleration: 2_000_000.0,
            quick_stop_deceleration: 4_000_000,
            max_speed: 10_000_000,
        }
    }

    /// Checks every value.
    ///
    /// # Errors
    /// The first [`InvalidConfig`], naming the key.
    pub fn validate(&self) -> Result<NodeId, InvalidConfig> {
        let node = NodeId::new(self.node).map_err(|e| InvalidConfig::new("node", e.to_string()))?;
        tandem_hal::config::positive("max_acceleration", self.max_acceleration)?;
        if self.quick_stop_deceleration == 0 {
            return Err(InvalidConfig::new(
                "quick_stop_deceleration",
                "must be positive",
            ));
        }
        if self.max_speed == 0 || self.max_speed > i32::MAX as u32 {
            return Err(InvalidConfig::new(
                "max_speed",
                format!("must lie in 1..={}", i32::MAX),
            ));
        }
        Ok(node)
    }
}

/// Counters of an emulated node.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[non_exhaustive]
pub struct EmulatorStats {
    /// Frames received (every frame on the bus, for this node or not).
    pub received: u64,
    /// Frames sent.
    pub sent: u64,
    /// Malformed frames ignored (see the module documentation).
    pub malformed: u64,
    /// SDO requests received in pre-operational or operational (answered with a response or
    /// an abort, except the client's own aborts).
    pub sdo_requests: u64,
    /// SDO aborts sent.
    pub sdo_aborts: u64,
    /// SYNCs received in operational.
    pub syncs: u64,
    /// RPDOs accepted.
    pub rpdos: u64,
    /// TPDOs sent.
    pub tpdos: u64,
    /// EMCYs sent.
    pub emcys: u64,
    /// Heartbeats sent (boot-up messages not counted).
    pub heartbeats: u64,
    /// Boot-up messages sent.
    pub boot_ups: u64,
}

/// One PDO's communication and mapping parameters.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct PdoSlot {
    cob_id: u32,
    transmission_type: u8,
    inhibit: u16,
    event_timer: u16,
    mapping: [u32; 8],
    count: u8,
    /// SYNCs since the last synchronous transmission.
    syncs: u8,
    /// Data of a synchronous RPDO waiting for the next SYNC.
    pending: Option<CanFrame>,
    next_event: Option<MonoTime>,
}

impl PdoSlot {
    fn new(cob_id: u32, transmission_type: u8, mapping: &[u32]) -> Self {
        let mut m = [0u32; 8];
        for (slot, e) in m.iter_mut().zip(mapping) {
            *slot = *e;
        }
        PdoSlot {
            cob_id,
            transmission_type,
            inhibit: 0,
            event_timer: 0,
            mapping: m,
            count: mapping.len().min(8) as u8,
            syncs: 0,
            pending: None,
            next_event: None,
        }
    }

    fn valid(&self) -> bool {
        self.cob_id & COB_ID_INVALID == 0
    }

    fn id(&self) -> u16 {
        (self.cob_id & 0x7FF) as u16
    }

    fn entries(&self) -> &[u32] {
        self.mapping.get(..usize::from(self.count)).unwrap_or(&[])
    }

    fn bits(&self) -> u32 {
        self.entries()
            .iter()
            .map(|e| u32::from(decode_mapping_entry(*e).2))
            .sum()
    }
}

/// The CiA 301 default communication parameters and the CiA 402 default mapping: RPDO1 =
/// controlword, TPDO1 = statusword, both valid and asynchronous; PDOs 2..4 invalid and empty.
fn default_pdos(node: NodeId, direction_receive: bool) -> [PdoSlot; 4] {
    let bases = if direction_receive {
        cob::RPDO
    } else {
        cob::TPDO
    };
    let first = if direction_receive {
        obj::mapping_entry(obj::CONTROLWORD, 0, 16)
    } else {
        obj::mapping_entry(obj::STATUSWORD, 0, 16)
    };
    let mut slots = [PdoSlot::new(0, 255, &[]); 4];
    for (i, (slot, base)) in slots.iter_mut().zip(bases).enumerate() {
        let id = u32::from(node.cob(base));
        *slot = if i == 0 {
            PdoSlot::new(id, 255, &[first])
        } else {
            PdoSlot::new(id | COB_ID_INVALID, 255, &[])
        };
    }
    slots
}

#[derive(Clone, Debug, PartialEq, Eq)]
enum ServerTransfer {
    Idle,
    Upload {
        index: u16,
        sub: u8,
        data: Vec<u8>,
        offset: usize,
        toggle: bool,
    },
    Download {
        index: u16,
        sub: u8,
        size: Option<u32>,
        data: Vec<u8>,
        toggle: bool,
    },
}

/// A value read from the object dictionary.
enum Value<'a> {
    /// A number of 1..=4 bytes, little-endian.
    Small([u8; 4], usize),
    /// A string or domain.
    Bytes(&'a [u8]),
}

/// An emulated CiA 402 drive without I/O: feed it frames and the time, take the frames it
/// sends (see the module documentation for what it models).
#[derive(Clone, Debug)]
pub struct DriveNode {
    config: DriveEmulatorConfig,
    node: NodeId,
    /// `None` until the boot-up message went out.
    nmt: Option<NmtState>,
    heartbeat_ms: u16,
    next_heartbeat: Option<MonoTime>,
    heartbeat_paused: bool,
    offline: bool,
    fault_persistent: bool,
    rpdo: [PdoSlot; 4],
    tpdo: [PdoSlot; 4],
    sm: DriveStateMachine,
    controlword: u16,
    target_velocity: i32,
    mode: i8,
    quick_stop_option: i16,
    abort_connection_option: i16,
    quick_stop_deceleration: u32,
    max_speed: u32,
    error_register: u8,
    user_data: Vec<u8>,
    /// The wheel (speed increments/s, position increments not wrapped; 0x6064 wraps it).
    wheel: WheelModel,
    last_step: Option<MonoTime>,
    server: ServerTransfer,
    outbox: VecDeque<CanFrame>,
    stats: EmulatorStats,
}

impl DriveNode {
    /// A node that boots on its first [`step`](DriveNode::advance).
    ///
    /// # Errors
    /// [`InvalidConfig`] naming the bad key.
    pub fn new(config: DriveEmulatorConfig) -> Result<Self, InvalidConfig> {
        let node = config.validate()?;
        let mut n = DriveNode {
            node,
            nmt: None,
            heartbeat_ms: config.heartbeat_ms,
            next_heartbeat: None,
            heartbeat_paused: false,
            offline: false,
            fault_persistent: false,
            rpdo: default_pdos(node, true),
            tpdo: default_pdos(node, false),
            sm: DriveStateMachine::new(),
            controlword: 0,
            target_velocity: 0,
            mode: 0,
            quick_stop_option: 6,
            abort_connection_option: 2,
            quick_stop_deceleration: config.quick_stop_deceleration,
            max_speed: config.max_speed,
            error_register: 0,
            user_data: Vec::new(),
            wheel: WheelModel::new(),
            last_step: None,
            server: ServerTransfer::Idle,
            outbox: VecDeque::new(),
            stats: EmulatorStats::default(),
            config,
        };
        n.reset_application();
        Ok(n)
    }

    // -----------------------------------------------------------------------------------
    // Inspection and fault injection

    /// The node id.
    pub fn node(&self) -> NodeId {
        self.node
    }

    /// The NMT state; `None` before the boot-up message.
    pub fn nmt_state(&self) -> Option<NmtState> {
        self.nmt
    }

    /// The CiA 402 state.
    pub fn drive_state(&self) -> DriveState {
        self.sm.state()
    }

    /// The statusword 0x6041.
    pub fn statusword(&self) -> u16 {
        self.sm.statusword()
    }

    /// The last controlword 0x6040 received.
    pub fn controlword(&self) -> u16 {
        self.controlword
    }

    /// The target velocity 0x60FF, increments/s.
    pub fn target_velocity(&self) -> i32 {
        self.target_velocity
    }

    /// The mode of operation 0x6060.
    pub fn mode(&self) -> ModeOfOperation {
        ModeOfOperation::from_raw(self.mode)
    }

    /// The wheel's speed, increments/s (unrounded).
    pub fn velocity(&self) -> f64 {
        self.wheel.velocity
    }

    /// The wheel's position, increments (unrounded, not wrapped).
    pub fn position(&self) -> f64 {
        self.wheel.position
    }

    /// The heartbeat period 0x1017, ms.
    pub fn heartbeat_ms(&self) -> u16 {
        self.heartbeat_ms
    }

    /// The error code 0x603F.
    pub fn error_code(&self) -> u16 {
        self.sm.error_code()
    }

    /// The counters.
    pub fn stats(&self) -> EmulatorStats {
        self.stats
    }

    /// The mapping entries of RPDO `n` (1..=4) and whether it is valid; `None` for another n.
    pub fn rpdo_mapping(&self, n: usize) -> Option<(bool, Vec<u32>)> {
        let slot = self.rpdo.get(n.checked_sub(1)?)?;
        Some((slot.valid(), slot.entries().to_vec()))
    }

    /// The mapping entries of TPDO `n` (1..=4) and whether it is valid; `None` for another n.
    pub fn tpdo_mapping(&self, n: usize) -> Option<(bool, Vec<u32>)> {
        let slot = self.tpdo.get(n.checked_sub(1)?)?;
        Some((slot.valid(), slot.entries().to_vec()))
    }

    /// The transmission type of TPDO `n` (1..=4).
    pub fn tpdo_transmission_type(&self, n: usize) -> Option<u8> {
        Some(self.tpdo.get(n.checked_sub(1)?)?.transmission_type)
    }

    /// A drive fault with CiA 402 error `code` (0x603F): fault reaction active, then fault;
    /// the EMCY goes out on the next step. Ignored while already faulted.
    pub fn inject_fault(&mut self, code: u16) {
        if self.sm.state().is_fault() {
            return;
        }
        self.sm.inject_fault(code);
        self.error_register = FAULT_REGISTER;
        let emcy = Emcy {
            code,
            register: self.error_register,
            manufacturer: [0; 5],
        };
        self.push(emcy.frame(self.node));
        self.stats.emcys += 1;
    }

    /// Makes faults persistent (`true`): a fault reset finds the cause still there and the
    /// drive faults again at once with the same code (no EMCY), as a drive with a lasting
    /// hardware fault does.
    pub fn set_fault_persistent(&mut self, persistent: bool) {
        self.fault_persistent = persistent;
    }

    /// Stops (`true`) or resumes the heartbeat, everything else unchanged.
    pub fn pause_heartbeat(&mut self, paused: bool) {
        self.heartbeat_paused = paused;
    }

    /// Takes the node off the bus (`true`): it neither reads nor sends, as with a pulled
    /// cable; the wheel's physics go on. Back on the bus (`false`) it carries on where it was.
    pub fn set_offline(&mut self, offline: bool) {
        self.offline = offline;
        if offline {
            self.outbox.clear();
        }
    }

    /// A power cycle: every object back to its default, the drive state machine new, and a
    /// boot-up message on the next step. The wheel keeps its motion and brakes.
    pub fn power_cycle(&mut self) {
        self.reset_application();
        self.nmt = None;
    }

    // -----------------------------------------------------------------------------------
    // The cycle

    /// Moves to `now`: boots if it has not, and integrates the wheel. Call before feeding
    /// the frames received at `now`.
    pub fn advance(&mut self, now: MonoTime) {
        if self.nmt.is_none() {
            self.boot(now);
        }
        let dt = self.last_step.map_or(0.0, |last| {
            now.saturating_duration_since(last).as_secs_f64()
        });
        self.last_step = Some(now);
        self.integrate(dt);
    }

    /// Takes one received frame.
    pub fn handle(&mut self, frame: &CanFrame, now: MonoTime) {
        if self.offline {
            return;
        }
        self.stats.received += 1;
        match Cob::classify(frame.id()) {
            Cob::Nmt => self.on_nmt(frame, now),
            Cob::Sync => self.on_sync(frame),
            Cob::SdoRequest(n) if n == self.node => self.on_sdo(frame, now),
            _ => self.on_maybe_rpdo(frame),
        }
    }

    /// Ends the step at `now`: the drive cycle (the state machine on the current
    /// controlword), the heartbeat and the event-timer TPDOs.
    pub fn finish(&mut self, now: MonoTime) {
        self.drive_cycle();
        if self.offline {
            return;
        }
        self.produce_heartbeat(now);
        if self.nmt == Some(NmtState::Operational) {
            for i in 0..self.tpdo.len() {
                self.event_tpdo(i, now);
            }
        }
    }

    /// The next frame the node sends.
    pub fn pop_output(&mut self) -> Option<CanFrame> {
        let frame = self.outbox.pop_front();
        if frame.is_some() {
            self.stats.sent += 1;
        }
        frame
    }

    /// One whole step with the frames given: [`advance`](Self::advance), every frame,
    /// [`finish`](Self::finish); the frames it sends go to `out`.
    pub fn step_with(
        &mut self,
        frames: &[CanFrame],
        now: MonoTime,
        out: &mut impl FnMut(CanFrame),
    ) {
        self.advance(now);
        for f in frames {
            self.handle(f, now);
        }
        self.finish(now);
        while let Some(f) = self.pop_output() {
            out(f);
        }
    }

    fn push(&mut self, frame: CanFrame) {
        if !self.offline {
            self.outbox.push_back(frame);
        }
    }

    fn boot(&mut self, now: MonoTime) {
        self.nmt = Some(NmtState::PreOperational);
        self.push(NmtState::BootUp.heartbeat(self.node));
        self.stats.boot_ups += 1;
        self.next_heartbeat = self.heartbeat_period().map(|p| now + p);
    }

    fn heartbeat_period(&self) -> Option<Duration> {
        (self.heartbeat_ms > 0).then(|| Duration::from_millis(u64::from(self.heartbeat_ms)))
    }

    fn produce_heartbeat(&mut self, now: MonoTime) {
        let (Some(state), Some(period)) = (self.nmt, self.heartbeat_period()) else {
            return;
        };
        let next = *self.next_heartbeat.get_or_insert(now + period);
        if now < next {
            return;
        }
        // Late steps do not produce a burst: the schedule restarts from now.
        self.next_heartbeat = Some(if now.saturating_duration_since(next) < period {
            next + period
        } else {
            now + period
        });
        if !self.heartbeat_paused {
            self.push(state.heartbeat(self.node));
            self.stats.heartbeats += 1;
        }
    }

    fn reset_communication(&mut self) {
        self.heartbeat_ms = self.config.heartbeat_ms;
        self.next_heartbeat = None;
        self.rpdo = default_pdos(self.node, true);
        self.tpdo = default_pdos(self.node, false);
        self.server = ServerTransfer::Idle;
    }

    fn reset_application(&mut self) {
        self.reset_communication();
        let fault = self.sm.state().is_fault();
        self.sm = DriveStateMachine::new();
        if fault {
            self.send_error_reset();
        }
        self.controlword = 0;
        self.target_velocity = 0;
        self.mode = 0;
        self.quick_stop_option = 6;
        self.abort_connection_option = 2;
        self.quick_stop_deceleration = self.config.quick_stop_deceleration;
        self.max_speed = self.config.max_speed;
        self.error_register = 0;
        self.user_data.clear();
    }

    fn send_error_reset(&mut self) {
        self.error_register = 0;
        self.push(Emcy::default().frame(self.node));
        self.stats.emcys += 1;
    }

    /// The state machine on the current controlword; the EMCY "error reset" when a fault
    /// was reset.
    fn drive_cycle(&mut self) {
        let was_fault = self.sm.state().is_fault();
        let code = self.sm.error_code();
        self.sm.apply(self.controlword);
        if was_fault && !self.sm.state().is_fault() {
            if self.fault_persistent {
                // The cause is still there: the drive faults again at once.
                self.sm.inject_fault(code);
            } else {
                self.send_error_reset();
            }
        }
    }

    fn integrate(&mut self, dt: f64) {
        if dt <= 0.0 {
            return;
        }
        let max = f64::from(self.max_speed);
        let csv = self.mode == ModeOfOperation::CyclicSynchronousVelocity.raw();
        let (target, rate) = if self.sm.operation_enabled() && csv {
            (
                f64::from(self.target_velocity).clamp(-max, max),
                self.config.max_acceleration,
            )
        } else {
            (0.0, f64::from(self.quick_stop_deceleration))
        };
        self.wheel.step(dt, target, rate);
    }

    // -----------------------------------------------------------------------------------
    // NMT

    fn on_nmt(&mut self, frame: &CanFrame, now: MonoTime) {
        let Some(req) = NmtRequest::decode(frame.data()) else {
            self.stats.malformed += 1;
            return;
        };
        if !req.addresses(self.node) {
            return;
        }
        let before = self.nmt;
        match req.command {
            NmtCommand::Start => self.nmt = Some(NmtState::Operational),
            NmtCommand::Stop => self.nmt = Some(NmtState::Stopped),
            NmtCommand::EnterPreOperational => self.nmt = Some(NmtState::PreOperational),
            NmtCommand::ResetNode => {
                self.reset_application();
                self.boot(now);
            }
            NmtCommand::ResetCommunication => {
                self.reset_communication();
                self.boot(now);
            }
        }
        if before == Some(NmtState::Operational)
            && self.nmt != Some(NmtState::Operational)
            && self.sm.operation_enabled()
            && self.abort_connection_option == 2
        {
            // 0x6007 = 2: disable voltage.
            self.controlword = 0;
            self.sm.apply(0);
        }
        if self.nmt == Some(NmtState::Operational) && before != self.nmt {
            for slot in &mut self.tpdo {
                slot.syncs = 0;
                slot.next_event = None;
            }
        }
    }

    // -----------------------------------------------------------------------------------
    // PDOs

    fn on_sync(&mut self, frame: &CanFrame) {
        if frame.len() > 1 {
            self.stats.malformed += 1;
            return;
        }
        if self.nmt != Some(NmtState::Operational) {
            return;
        }
        self.stats.syncs += 1;
        for i in 0..self.rpdo.len() {
            if let Some(pending) = self.rpdo.get_mut(i).and_then(|s| s.pending.take()) {
                self.apply_rpdo(i, &pending);
            }
        }
        // The drive acts on the new controlword at the SYNC, then samples its inputs.
        self.drive_cycle();
        for i in 0..self.tpdo.len() {
            let Some(slot) = self.tpdo.get_mut(i) else {
                continue;
            };
            if !slot.valid() || slot.transmission_type > 240 {
                continue;
            }
            let every = slot.transmission_type.max(1);
            slot.syncs = slot.syncs.saturating_add(1);
            if slot.syncs >= every {
                slot.syncs = 0;
                self.send_tpdo(i);
            }
        }
    }

    fn event_tpdo(&mut self, i: usize, now: MonoTime) {
        let Some(slot) = self.tpdo.get_mut(i) else {
            return;
        };
        if !slot.valid() || slot.transmission_type < 254 || slot.event_timer == 0 {
            return;
        }
        let period = Duration::from_millis(u64::from(slot.event_timer));
        let due = *slot.next_event.get_or_insert(now);
        if now < due {
            return;
        }
        slot.next_event = Some(now + period);
        self.send_tpdo(i);
    }

    fn send_tpdo(&mut self, i: usize) {
        let Some(slot) = self.tpdo.get(i) else {
            return;
        };
        let id = slot.id();
        let entries = slot.mapping;
        let count = usize::from(slot.count);
        let mut data = [0u8; 8];
        let mut at = 0usize;
        for entry in entries.iter().take(count) {
            let (index, sub, bits) = decode_mapping_entry(*entry);
            let len = usize::from(bits / 8);
            let value = self.mapped_value(index, sub).unwrap_or(0).to_le_bytes();
            if let (Some(dst), Some(src)) = (data.get_mut(at..at + len), value.get(..len)) {
                dst.copy_from_slice(src);
            }
            at += len;
        }
        if let Ok(frame) = CanFrame::new(id, data.get(..at).unwrap_or(&[])) {
            self.push(frame);
            self.stats.tpdos += 1;
        }
    }

    fn on_maybe_rpdo(&mut self, frame: &CanFrame) {
        if self.nmt != Some(NmtState::Operational) {
            return;
        }
        let Some(i) = self
            .rpdo
            .iter()
            .position(|s| s.valid() && s.id() == frame.id())
        else {
            return;
        };
        let Some(slot) = self.rpdo.get_mut(i) else {
            return;
        };
        if usize::from(frame.len()) * 8 < slot.bits() as usize {
            self.stats.malformed += 1;
            return;
        }
        self.stats.rpdos += 1;
        if slot.transmission_type <= 240 {
            slot.pending = Some(*frame);
        } else {
            self.apply_rpdo(i, frame);
        }
    }

    fn apply_rpdo(&mut self, i: usize, frame: &CanFrame) {
        let Some(slot) = self.rpdo.get(i) else {
            return;
        };
        let entries = slot.mapping;
        let count = usize::from(slot.count);
        let mut at = 0usize;
        for entry in entries.iter().take(count) {
            let (index, sub, bits) = decode_mapping_entry(*entry);
            let len = usize::from(bits / 8);
            if let Some(bytes) = frame.data().get(at..at + len) {
                let mut raw = [0u8; 4];
                if let Some(dst) = raw.get_mut(..len) {
                    dst.copy_from_slice(bytes);
                }
                self.set_mapped(index, sub, u32::from_le_bytes(raw));
            }
            at += len;
        }
    }

    /// The value of a TPDO-mappable object (sign-extended values are truncated to their
    /// length by the caller).
    fn mapped_value(&self, index: u16, sub: u8) -> Option<u32> {
        if sub != 0 {
            return None;
        }
        Some(match index {
            obj::STATUSWORD => u32::from(self.sm.statusword()),
            obj::POSITION_ACTUAL => self.position_counts() as u32,
            obj::VELOCITY_ACTUAL => self.velocity_counts() as u32,
            obj::ERROR_CODE => u32::from(self.sm.error_code()),
            obj::MODES_OF_OPERATION_DISPLAY => u32::from(self.mode as u8),
            obj::TORQUE_ACTUAL => 0,
            obj::ERROR_REGISTER => u32::from(self.error_register),
            _ => return None,
        })
    }

    fn set_mapped(&mut self, index: u16, sub: u8, raw: u32) {
        if sub != 0 {
            return;
        }
        match index {
            obj::CONTROLWORD => self.controlword = raw as u16,
            obj::TARGET_VELOCITY => self.target_velocity = raw as i32,
            obj::MODES_OF_OPERATION
                if raw as u8 as i8 == ModeOfOperation::CyclicSynchronousVelocity.raw() =>
            {
                self.mode = raw as u8 as i8;
            }
            _ => {}
        }
    }

    /// The bit length of an object mappable in the given direction.
    fn mappable(index: u16, sub: u8, receive: bool) -> Option<u8> {
        if sub != 0 {
            return None;
        }
        match (receive, index) {
            (true, obj::CONTROLWORD) => Some(16),
            (true, obj::TARGET_VELOCITY) => Some(32),
            (true, obj::MODES_OF_OPERATION) => Some(8),
            (false, obj::STATUSWORD | obj::ERROR_CODE | obj::TORQUE_ACTUAL) => Some(16),
            (false, obj::POSITION_ACTUAL | obj::VELOCITY_ACTUAL) => Some(32),
            (false, obj::MODES_OF_OPERATION_DISPLAY | obj::ERROR_REGISTER) => Some(8),
            _ => None,
        }
    }

    fn position_counts(&self) -> i32 {
        // 0x6064 wraps like a 32-bit counter.
        self.wheel.position_counts()
    }

    fn velocity_counts(&self) -> i32 {
        self.wheel.velocity_counts()
    }

    // -----------------------------------------------------------------------------------
    // SDO server

    fn sdo_reply(&mut self, data: [u8; 8]) {
        let id = self.node.cob(cob::SDO_TX);
        if let Ok(f) = CanFrame::with_data8(id, data) {
            self.push(f);
        }
    }

    fn sdo_abort(&mut self, index: u16, sub: u8, code: SdoAbortCode) {
        self.server = ServerTransfer::Idle;
        self.stats.sdo_aborts += 1;
        self.sdo_reply(abort_bytes(index, sub, code));
    }

    fn on_sdo(&mut self, frame: &CanFrame, _now: MonoTime) {
        let Ok(data) = <[u8; 8]>::try_from(frame.data()) else {
            self.stats.malformed += 1;
            return;
        };
        if !matches!(
            self.nmt,
            Some(NmtState::PreOperational | NmtState::Operational)
        ) {
            return;
        }
        self.stats.sdo_requests += 1;
        let cmd = data[0];
        let (index, sub) = multiplexer(&data);
        match cmd >> 5 {
            // Initiate download.
            1 => self.initiate_download(cmd, index, sub, &data),
            // Download segment.
            0 => self.download_segment(cmd, &data),
            // Initiate upload.
            2 => self.initiate_upload(index, sub),
            // Upload segment.
            3 => self.upload_segment(cmd),
            // Abort: the transfer ends, no answer.
            4 => self.server = ServerTransfer::Idle,
            // Block transfers and anything else.
            _ => self.sdo_abort(index, sub, SdoAbortCode::BadCommand),
        }
    }

    fn initiate_download(&mut self, cmd: u8, index: u16, sub: u8, data: &[u8; 8]) {
        let [_, _, _, _, d @ ..] = *data;
        if let Some(size) = tandem_canopen::sdo::expedited_len(cmd) {
            // Size not indicated: the object's own length.
            let len = size.unwrap_or_else(|| Self::natural_len(index, sub).unwrap_or(4).min(4));
            let value = d.get(..len).unwrap_or(&[]);
            match self.write(index, sub, value) {
                Ok(()) => {
                    self.server = ServerTransfer::Idle;
                    self.sdo_reply(initiate_bytes(
                        command::DOWNLOAD_RESPONSE,
                        index,
                        sub,
                        [0; 4],
                    ));
                }
                Err(code) => self.sdo_abort(index, sub, code),
            }
            return;
        }
        // Segmented: check the object can take it before accepting.
        // Segmented: bit 0 says whether d holds the total size.
        let sized = cmd & 0x01 != 0;
        let size = sized.then(|| u32::from_le_bytes(d));
        if let Err(code) = self.check_writable(index, sub, size.map(|s| s as usize)) {
            self.sdo_abort(index, sub, code);
            return;
        }
        self.server = ServerTransfer::Download {
            index,
            sub,
            size,
            data: Vec::new(),
            toggle: false,
        };
        self.sdo_reply(initiate_bytes(
            command::DOWNLOAD_RESPONSE,
            index,
            sub,
            [0; 4],
        ));
    }

    fn download_segment(&mut self, cmd: u8, data: &[u8; 8]) {
        let ServerTransfer::Download {
            index,
            sub,
            size,
            data: mut got,
            toggle,
        } = core::mem::replace(&mut self.server, ServerTransfer::Idle)
        else {
            self.sdo_abort(0, 0, SdoAbortCode::BadCommand);
            return;
        };
        if (cmd & command::TOGGLE != 0) != toggle {
            self.sdo_abort(index, sub, SdoAbortCode::ToggleNotAlternated);
            return;
        }
        let len = 7 - usize::from((cmd >> 1) & 7);
        let last = cmd & 0x01 != 0;
        let [_, segment @ ..] = *data;
        got.extend_from_slice(segment.get(..len).unwrap_or(&[]));
        let limit = size.map_or(USER_DATA_MAX, |s| s as usize);
        if got.len() > limit {
            self.sdo_abort(index, sub, SdoAbortCode::LengthTooHigh);
            return;
        }
        if last {
            if size.is_some_and(|s| s as usize != got.len()) {
                self.sdo_abort(index, sub, SdoAbortCode::LengthMismatch);
                return;
            }
            if let Err(code) = self.write(index, sub, &got) {
                self.sdo_abort(index, sub, code);
                return;
            }
        } else {
            self.server = ServerTransfer::Download {
                index,
                sub,
                size,
                data: got,
                toggle: !toggle,
            };
        }
        let t = if toggle { command::TOGGLE } else { 0 };
        self.sdo_reply([command::DOWNLOAD_SEGMENT_RESPONSE | t, 0, 0, 0, 0, 0, 0, 0]);
    }

    fn initiate_upload(&mut self, index: u16, sub: u8) {
        let value = match self.read(index, sub) {
            Ok(Value::Small(bytes, len)) => Ok((bytes, len, None)),
            Ok(Value::Bytes(b)) if b.len() <= 4 => {
                let mut bytes = [0u8; 4];
                if let Some(dst) = bytes.get_mut(..b.len()) {
                    dst.copy_from_slice(b);
                }
                Ok((bytes, b.len(), None))
            }
            Ok(Value::Bytes(b)) => Ok(([0; 4], b.len(), Some(b.to_vec()))),
            Err(code) => Err(code),
        };
        match value {
            Err(code) => self.sdo_abort(index, sub, code),
            Ok((bytes, len, None)) if len > 0 => {
                self.server = ServerTransfer::Idle;
                self.sdo_reply(initiate_bytes(
                    command::expedited_upload(len),
                    index,
                    sub,
                    bytes,
                ));
            }
            Ok((_, len, long)) => {
                // Segmented (also for an empty domain: size 0, one empty last segment).
                let size = u32::try_from(len).unwrap_or(u32::MAX);
                self.server = ServerTransfer::Upload {
                    index,
                    sub,
                    data: long.unwrap_or_default(),
                    offset: 0,
                    toggle: false,
                };
                self.sdo_reply(initiate_bytes(
                    command::UPLOAD_SEGMENTED,
                    index,
                    sub,
                    size.to_le_bytes(),
                ));
            }
        }
    }

    fn upload_segment(&mut self, cmd: u8) {
        let ServerTransfer::Upload {
            index,
            sub,
            data,
            offset,
            toggle,
        } = core::mem::replace(&mut self.server, ServerTransfer::Idle)
        else {
            self.sdo_abort(0, 0, SdoAbortCode::BadCommand);
            return;
        };
        if (cmd & command::TOGGLE != 0) != toggle {
            self.sdo_abort(index, sub, SdoAbortCode::ToggleNotAlternated);
            return;
        }
        let rest = data.get(offset..).unwrap_or(&[]);
        let len = rest.len().min(7);
        let last = offset + len >= data.len();
        let mut out = [0u8; 8];
        out[0] = command::segment(toggle, len, last);
        if let (Some(dst), Some(src)) = (out.get_mut(1..1 + len), rest.get(..len)) {
            dst.copy_from_slice(src);
        }
        if !last {
            self.server = ServerTransfer::Upload {
                index,
                sub,
                data,
                offset: offset + len,
                toggle: !toggle,
            };
        }
        self.sdo_reply(out);
    }

    // -----------------------------------------------------------------------------------
    // Object dictionary

    /// The fixed length of an object, bytes; `None` for strings, domains and unknown objects.
    fn natural_len(index: u16, sub: u8) -> Option<usize> {
        Some(match (index, sub) {
            (obj::DEVICE_TYPE, 0) | (EMCY_COB_ID, 0) => 4,
            (obj::ERROR_REGISTER, 0) => 1,
            (obj::HEARTBEAT_PRODUCER, 0) => 2,
            (obj::IDENTITY, 0) => 1,
            (obj::IDENTITY, 1..=4) => 4,
            (0x1400..=0x1403 | 0x1600..=0x1603 | 0x1800..=0x1803 | 0x1A00..=0x1A03, 0) => 1,
            (0x1400..=0x1403 | 0x1800..=0x1803, 1) => 4,
            (0x1400..=0x1403 | 0x1800..=0x1803, 2) => 1,
            (0x1800..=0x1803, 3 | 5) => 2,
            (0x1600..=0x1603 | 0x1A00..=0x1A03, 1..=8) => 4,
            (ABORT_CONNECTION_OPTION, 0) => 2,
            (obj::ERROR_CODE | obj::CONTROLWORD | obj::STATUSWORD, 0) => 2,
            (obj::QUICK_STOP_OPTION | obj::TORQUE_ACTUAL, 0) => 2,
            (obj::MODES_OF_OPERATION | obj::MODES_OF_OPERATION_DISPLAY, 0) => 1,
            (obj::POSITION_ACTUAL | obj::VELOCITY_ACTUAL | obj::TARGET_VELOCITY, 0) => 4,
            (obj::QUICK_STOP_DECELERATION | MAX_MOTOR_SPEED, 0) => 4,
            (obj::SUPPORTED_DRIVE_MODES, 0) => 4,
            _ => return None,
        })
    }

    fn has_index(index: u16) -> bool {
        matches!(
            index,
            obj::DEVICE_TYPE
                | obj::ERROR_REGISTER
                | DEVICE_NAME
                | HARDWARE_VERSION
                | SOFTWARE_VERSION
                | EMCY_COB_ID
                | obj::HEARTBEAT_PRODUCER
                | obj::IDENTITY
                | 0x1400..=0x1403
                | 0x1600..=0x1603
                | 0x1800..=0x1803
                | 0x1A00..=0x1A03
                | USER_DATA
                | ABORT_CONNECTION_OPTION
                | obj::ERROR_CODE
                | obj::CONTROLWORD
                | obj::STATUSWORD
                | obj::QUICK_STOP_OPTION
                | obj::MODES_OF_OPERATION
                | obj::MODES_OF_OPERATION_DISPLAY
                | obj::POSITION_ACTUAL
                | obj::VELOCITY_ACTUAL
                | obj::TORQUE_ACTUAL
                | MAX_MOTOR_SPEED
                | obj::QUICK_STOP_DECELERATION
                | obj::TARGET_VELOCITY
                | obj::SUPPORTED_DRIVE_MODES
        )
    }

    fn missing(index: u16) -> SdoAbortCode {
        if Self::has_index(index) {
            SdoAbortCode::NoSubIndex
        } else {
            SdoAbortCode::NoObject
        }
    }

    fn pdo_slot(&self, index: u16) -> Option<(&PdoSlot, bool)> {
        let i = usize::from(index & 0x3);
        match index & 0xFFFC {
            0x1400 | 0x1600 => self.rpdo.get(i).map(|s| (s, true)),
            0x1800 | 0x1A00 => self.tpdo.get(i).map(|s| (s, false)),
            _ => None,
        }
    }

    fn read(&self, index: u16, sub: u8) -> Result<Value<'_>, SdoAbortCode> {
        let small = |v: u32, len: usize| Ok(Value::Small(v.to_le_bytes(), len));
        match (index, sub) {
            (obj::DEVICE_TYPE, 0) => small(0x0002_0000 | u32::from(obj::DEVICE_PROFILE_402), 4),
            (obj::ERROR_REGISTER, 0) => small(u32::from(self.error_register), 1),
            (DEVICE_NAME, 0) => Ok(Value::Bytes(self.config.device_name.as_bytes())),
            (HARDWARE_VERSION, 0) => Ok(Value::Bytes(self.config.hardware_version.as_bytes())),
            (SOFTWARE_VERSION, 0) => Ok(Value::Bytes(self.config.software_version.as_bytes())),
            (EMCY_COB_ID, 0) => small(u32::from(self.node.cob(cob::EMCY)), 4),
            (obj::HEARTBEAT_PRODUCER, 0) => small(u32::from(self.heartbeat_ms), 2),
            (obj::IDENTITY, 0) => small(4, 1),
            (obj::IDENTITY, 1..=4) => small(
                self.config
                    .identity
                    .get(usize::from(sub) - 1)
                    .copied()
                    .unwrap_or(0),
                4,
            ),
            (0x1400..=0x1403 | 0x1800..=0x1803, _) => {
                let (slot, receive) = self.pdo_slot(index).ok_or(SdoAbortCode::NoObject)?;
                match (sub, receive) {
                    (0, true) => small(2, 1),
                    (0, false) => small(5, 1),
                    (1, _) => small(slot.cob_id, 4),
                    (2, _) => small(u32::from(slot.transmission_type), 1),
                    (3, false) => small(u32::from(slot.inhibit), 2),
                    (5, false) => small(u32::from(slot.event_timer), 2),
                    _ => Err(SdoAbortCode::NoSubIndex),
                }
            }
            (0x1600..=0x1603 | 0x1A00..=0x1A03, _) => {
                let (slot, _) = self.pdo_slot(index).ok_or(SdoAbortCode::NoObject)?;
                match sub {
                    0 => small(u32::from(slot.count), 1),
                    1..=8 => small(
                        slot.mapping.get(usize::from(sub) - 1).copied().unwrap_or(0),
                        4,
                    ),
                    _ => Err(SdoAbortCode::NoSubIndex),
                }
            }
            (USER_DATA, 0) => Ok(Value::Bytes(&self.user_data)),
            (ABORT_CONNECTION_OPTION, 0) => small(self.abort_connection_option as u16 as u32, 2),
            (obj::ERROR_CODE, 0) => small(u32::from(self.sm.error_code()), 2),
            (obj::CONTROLWORD, 0) => small(u32::from(self.controlword), 2),
            (obj::STATUSWORD, 0) => small(u32::from(self.sm.statusword()), 2),
            (obj::QUICK_STOP_OPTION, 0) => small(self.quick_stop_option as u16 as u32, 2),
            (obj::MODES_OF_OPERATION, 0) => small(u32::from(self.mode as u8), 1),
            (obj::MODES_OF_OPERATION_DISPLAY, 0) => small(u32::from(self.mode as u8), 1),
            (obj::POSITION_ACTUAL, 0) => small(self.position_counts() as u32, 4),
            (obj::VELOCITY_ACTUAL, 0) => small(self.velocity_counts() as u32, 4),
            (obj::TORQUE_ACTUAL, 0) => small(0, 2),
            (MAX_MOTOR_SPEED, 0) => small(self.max_speed, 4),
            (obj::QUICK_STOP_DECELERATION, 0) => small(self.quick_stop_deceleration, 4),
            (obj::TARGET_VELOCITY, 0) => small(self.target_velocity as u32, 4),
            // Bit 8: cyclic synchronous velocity (CiA 402 0x6502).
            (obj::SUPPORTED_DRIVE_MODES, 0) => small(1 << 8, 4),
            _ => Err(Self::missing(index)),
        }
    }

    /// Whether `index:sub` takes a write of `len` bytes (`None`: not known yet).
    fn check_writable(&self, index: u16, sub: u8, len: Option<usize>) -> Result<(), SdoAbortCode> {
        match (index, sub) {
            (USER_DATA, 0) => {
                return match len {
                    Some(n) if n > USER_DATA_MAX => Err(SdoAbortCode::LengthTooHigh),
                    _ => Ok(()),
                };
            }
            (obj::HEARTBEAT_PRODUCER, 0)
            | (ABORT_CONNECTION_OPTION, 0)
            | (obj::CONTROLWORD, 0)
            | (obj::QUICK_STOP_OPTION, 0)
            | (obj::MODES_OF_OPERATION, 0)
            | (MAX_MOTOR_SPEED, 0)
            | (obj::QUICK_STOP_DECELERATION, 0)
            | (obj::TARGET_VELOCITY, 0)
            | (0x1400..=0x1403 | 0x1800..=0x1803, 1 | 2)
            | (0x1800..=0x1803, 3 | 5)
            | (0x1600..=0x1603 | 0x1A00..=0x1A03, 0..=8) => {}
            _ => {
                // Readable means it exists: read-only; otherwise it is missing.
                return match self.read(index, sub) {
                    Ok(_) => Err(SdoAbortCode::ReadOnly),
                    Err(code) => Err(code),
                };
            }
        }
        match (Self::natural_len(index, sub), len) {
            (Some(n), Some(l)) if l > n => Err(SdoAbortCode::LengthTooHigh),
            (Some(n), Some(l)) if l < n => Err(SdoAbortCode::LengthTooLow),
            _ => Ok(()),
        }
    }

    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoAbortCode> {
        self.check_writable(index, sub, Some(data.len()))?;
        let mut raw = [0u8; 4];
        if let Some(dst) = raw.get_mut(..data.len().min(4)) {
            dst.copy_from_slice(data.get(..dst.len()).unwrap_or(&[]));
        }
        let v = u32::from_le_bytes(raw);
        match (index, sub) {
            (USER_DATA, 0) => {
                self.user_data.clear();
                self.user_data.extend_from_slice(data);
            }
            (obj::HEARTBEAT_PRODUCER, 0) => {
                self.heartbeat_ms = v as u16;
                self.next_heartbeat = None;
            }
            (ABORT_CONNECTION_OPTION, 0) => {
                let option = v as u16 as i16;
                if !(0..=3).contains(&option) {
                    return Err(SdoAbortCode::InvalidValue);
                }
                self.abort_connection_option = option;
            }
            (obj::CONTROLWORD, 0) => self.controlword = v as u16,
            (obj::QUICK_STOP_OPTION, 0) => {
                let option = v as u16 as i16;
                // This drive stays in quick stop active (options 5..=8) or leaves it for
                // switch on disabled (1, 2); the state machine implements the former.
                if !(0..=8).contains(&option) {
                    return Err(SdoAbortCode::InvalidValue);
                }
                self.quick_stop_option = option;
            }
            (obj::MODES_OF_OPERATION, 0) => {
                let mode = v as u8 as i8;
                if mode != ModeOfOperation::CyclicSynchronousVelocity.raw() {
                    return Err(SdoAbortCode::InvalidValue);
                }
                self.mode = mode;
            }
            (MAX_MOTOR_SPEED, 0) => {
                if v == 0 || v > i32::MAX as u32 {
                    return Err(SdoAbortCode::InvalidValue);
                }
                self.max_speed = v;
            }
            (obj::QUICK_STOP_DECELERATION, 0) => {
                if v == 0 {
                    return Err(SdoAbortCode::ValueTooLow);
                }
                self.quick_stop_deceleration = v;
            }
            (obj::TARGET_VELOCITY, 0) => self.target_velocity = v as i32,
            (0x1400..=0x1403 | 0x1800..=0x1803, _) => self.write_pdo_comm(index, sub, v)?,
            (0x1600..=0x1603 | 0x1A00..=0x1A03, _) => self.write_pdo_mapping(index, sub, v)?,
            _ => return Err(SdoAbortCode::ReadOnly),
        }
        Ok(())
    }

    fn slot_mut(&mut self, index: u16) -> Option<(&mut PdoSlot, bool)> {
        let i = usize::from(index & 0x3);
        match index & 0xFFFC {
            0x1400 | 0x1600 => self.rpdo.get_mut(i).map(|s| (s, true)),
            0x1800 | 0x1A00 => self.tpdo.get_mut(i).map(|s| (s, false)),
            _ => None,
        }
    }

    fn write_pdo_comm(&mut self, index: u16, sub: u8, v: u32) -> Result<(), SdoAbortCode> {
        let (slot, receive) = self.slot_mut(index).ok_or(SdoAbortCode::NoObject)?;
        match sub {
            1 => {
                // Bit 29 (extended frame) and ids beyond 11 bits are not supported; the id
                // of a valid PDO may not change (CiA 301: invalidate first).
                if v & 0x2000_0000 != 0 || v & 0x1FFF_F800 != 0 {
                    return Err(SdoAbortCode::InvalidValue);
                }
                let changes_id = (v & 0x7FF) != (slot.cob_id & 0x7FF);
                if slot.valid() && v & COB_ID_INVALID == 0 && changes_id {
                    return Err(SdoAbortCode::InvalidValue);
                }
                slot.cob_id = v;
                slot.pending = None;
            }
            2 => {
                let t = v as u8;
                let ok = t <= 240 || t >= 254 || (!receive && (252..=253).contains(&t));
                if !ok {
                    return Err(SdoAbortCode::InvalidValue);
                }
                slot.transmission_type = t;
                slot.syncs = 0;
            }
            3 if !receive => {
                if slot.valid() {
                    return Err(SdoAbortCode::CannotStoreDeviceState);
                }
                slot.inhibit = v as u16;
            }
            5 if !receive => {
                slot.event_timer = v as u16;
                slot.next_event = None;
            }
            _ => return Err(SdoAbortCode::NoSubIndex),
        }
        Ok(())
    }

    fn write_pdo_mapping(&mut self, index: u16, sub: u8, v: u32) -> Result<(), SdoAbortCode> {
        let (slot, receive) = self.slot_mut(index).ok_or(SdoAbortCode::NoObject)?;
        // CiA 301: the mapping changes only while the PDO is invalid.
        if slot.valid() {
            return Err(SdoAbortCode::CannotStoreDeviceState);
        }
        match sub {
            0 => {
                let n = v as u8;
                if n > 8 {
                    return Err(SdoAbortCode::ValueTooHigh);
                }
                let mut bits = 0u32;
                for entry in slot.mapping.iter().take(usize::from(n)) {
                    let (i, s, b) = decode_mapping_entry(*entry);
                    if Self::mappable(i, s, receive) != Some(b) {
                        return Err(SdoAbortCode::NotMappable);
                    }
                    bits += u32::from(b);
                }
                if bits > 64 {
                    return Err(SdoAbortCode::MappingTooLong);
                }
                slot.count = n;
            }
            1..=8 => {
                // Entries change only while sub 0 is 0.
                if slot.count != 0 {
                    return Err(SdoAbortCode::CannotStoreDeviceState);
                }
                let (i, s, b) = decode_mapping_entry(v);
                if Self::mappable(i, s, receive) != Some(b) {
                    return Err(SdoAbortCode::NotMappable);
                }
                if let Some(e) = slot.mapping.get_mut(usize::from(sub) - 1) {
                    *e = v;
                }
            }
            _ => return Err(SdoAbortCode::NoSubIndex),
        }
        Ok(())
    }
}

/// An emulated CiA 402 drive ([`DriveNode`]) on a [`CanBus`]; [`step`](Self::step) does one
/// cycle at the time it is given.
#[derive(Debug)]
pub struct CanOpenDriveEmulator<B: CanBus> {
    node: DriveNode,
    bus: B,
}

impl<B: CanBus> CanOpenDriveEmulator<B> {
    /// A drive on `bus`; it boots (boot-up message) on the first step.
    ///
    /// # Errors
    /// [`InvalidConfig`] naming the bad key.
    pub fn new(bus: B, config: DriveEmulatorConfig) -> Result<Self, InvalidConfig> {
        Ok(CanOpenDriveEmulator {
            node: DriveNode::new(config)?,
            bus,
        })
    }

    /// One cycle at `now`: integrate the wheel to `now`, take every waiting frame (at most
    /// 1024), run the drive cycle and the heartbeat, send what the node has to send.
    ///
    /// # Errors
    /// The bus's error; the node's state stays consistent (what could not be sent is lost,
    /// as on a bus-off).
    pub fn step(&mut self, now: MonoTime) -> Result<(), B::Error> {
        self.node.advance(now);
        let mut result = Ok(());
        for _ in 0..MAX_FRAMES_PER_STEP {
            match self.bus.try_recv() {
                Ok(Some(frame)) => self.node.handle(&frame, now),
                Ok(None) => break,
                Err(e) => {
                    result = Err(e);
                    break;
                }
            }
        }
        self.node.finish(now);
        while let Some(frame) = self.node.pop_output() {
            if let Err(e) = self.bus.send(&frame)
                && result.is_ok()
            {
                result = Err(e);
            }
        }
        result
    }

    /// The node (state, counters).
    pub fn node(&self) -> &DriveNode {
        &self.node
    }

    /// The node, mutable (fault injection, heartbeat pause, offline, power cycle).
    pub fn node_mut(&mut self) -> &mut DriveNode {
        &mut self.node
    }

    /// The bus.
    pub fn bus(&self) -> &B {
        &self.bus
    }

    /// The bus, mutable.
    pub fn bus_mut(&mut self) -> &mut B {
        &mut self.bus
    }
}
