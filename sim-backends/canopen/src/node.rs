//! The drive node without I/O: the CiA 402 state machine applied to the controlword, the wheel,
//! faults and their EMCYs (`docs/protocols/canopen.md` §1.4, §2.4; `docs/protocols/cia402.md`
//! §1.2, §1.6, §1.7), and the dispatch of received frames to the NMT slave, the SDO server and
//! the PDO engine.

use std::collections::VecDeque;

use tandem_cia402::{Controlword, DriveState, DriveStateMachine, ModeOfOperation, WheelModel};
use tandem_hal::{InvalidConfig, MonoTime};

use tandem_canopen::cob::Cob;
use tandem_canopen::emcy::Emcy;
use tandem_canopen::frame::{CanFrame, NodeId};
use tandem_canopen::nmt::NmtState;

use crate::config::DriveEmulatorConfig;
use crate::pdo::{PdoSlot, default_pdos};
use crate::sdo_server::ServerTransfer;

/// Error register bits set by an injected fault: generic (bit 0) and device profile (bit 5).
const FAULT_REGISTER: u8 = 0x21;
/// Error register bits set by a lost connection: generic (bit 0) and communication (bit 4).
const COMMUNICATION_REGISTER: u8 = 0x11;
/// Entries of the consumer heartbeat time 0x1016 (sub 1..=4).
pub const HEARTBEAT_CONSUMERS: usize = 4;

/// How an emulated drive lost its master (`docs/protocols/canopen.md` §2.8): it reacted by
/// 0x6007 and sent the EMCY of [`code`](ConnectionFault::code).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ConnectionFault {
    /// No heartbeat of `node` within its consumer heartbeat time (0x1016).
    HeartbeatLost {
        /// The node whose heartbeat stopped (the master's).
        node: u8,
    },
    /// No RPDO `pdo` (1..=4) within its event timer (0x1400 + pdo - 1 sub 5).
    RpdoTimeout {
        /// The RPDO number.
        pdo: u8,
    },
}

impl ConnectionFault {
    /// The EMCY error code (CiA 301): 0x8130 life guard or heartbeat error, 0x8250 RPDO
    /// timeout.
    pub const fn code(self) -> u16 {
        match self {
            ConnectionFault::HeartbeatLost { .. } => 0x8130,
            ConnectionFault::RpdoTimeout { .. } => 0x8250,
        }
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
    /// Malformed frames ignored (see the crate documentation).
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
    /// Connections lost (heartbeat consumer or RPDO timeouts), each reacted to by 0x6007.
    pub connection_faults: u64,
}

/// An emulated CiA 402 drive without I/O: feed it frames and the time, take the frames it
/// sends (see the crate documentation for what it models).
#[derive(Clone, Debug)]
pub struct DriveNode {
    pub(crate) config: DriveEmulatorConfig,
    pub(crate) node: NodeId,
    /// `None` until the boot-up message went out.
    pub(crate) nmt: Option<NmtState>,
    pub(crate) heartbeat_ms: u16,
    pub(crate) next_heartbeat: Option<MonoTime>,
    pub(crate) heartbeat_paused: bool,
    pub(crate) offline: bool,
    pub(crate) fault_persistent: bool,
    pub(crate) rpdo: [PdoSlot; 4],
    pub(crate) tpdo: [PdoSlot; 4],
    pub(crate) sm: DriveStateMachine,
    pub(crate) controlword: u16,
    pub(crate) target_velocity: i32,
    pub(crate) mode: i8,
    pub(crate) quick_stop_option: i16,
    pub(crate) abort_connection_option: i16,
    /// 0x1016 sub 1..=4: `node << 16 | time_ms`.
    pub(crate) heartbeat_consumers: [u32; HEARTBEAT_CONSUMERS],
    /// The last heartbeat of each consumed node; `None` until the first (CiA 301: monitoring
    /// starts with the first heartbeat received).
    pub(crate) consumer_seen: [Option<MonoTime>; HEARTBEAT_CONSUMERS],
    pub(crate) connection_fault: Option<ConnectionFault>,
    pub(crate) quick_stop_deceleration: u32,
    pub(crate) max_speed: u32,
    pub(crate) error_register: u8,
    pub(crate) user_data: Vec<u8>,
    /// The wheel (speed increments/s, position increments not wrapped; 0x6064 wraps it).
    pub(crate) wheel: WheelModel,
    pub(crate) last_step: Option<MonoTime>,
    pub(crate) server: ServerTransfer,
    pub(crate) outbox: VecDeque<CanFrame>,
    pub(crate) stats: EmulatorStats,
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
            heartbeat_consumers: [0; HEARTBEAT_CONSUMERS],
            consumer_seen: [None; HEARTBEAT_CONSUMERS],
            connection_fault: None,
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

    /// The abort connection option code 0x6007 (CiA 402: 0 none, 1 fault, 2 disable voltage,
    /// 3 quick stop).
    pub fn abort_connection_option(&self) -> i16 {
        self.abort_connection_option
    }

    /// The consumer heartbeat time entries 0x1016 sub 1..=4 (`node << 16 | time_ms`).
    pub fn heartbeat_consumers(&self) -> [u32; HEARTBEAT_CONSUMERS] {
        self.heartbeat_consumers
    }

    /// The event timer of RPDO `n` (1..=4), ms (0: no deadline monitoring).
    pub fn rpdo_event_timer(&self, n: usize) -> Option<u16> {
        Some(self.rpdo.get(n.checked_sub(1)?)?.event_timer)
    }

    /// The lost connection the drive reacted to, until the master is back (its heartbeat
    /// or the RPDO again, with the EMCY "no error") or a reset.
    pub fn connection_fault(&self) -> Option<ConnectionFault> {
        self.connection_fault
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
            Cob::Heartbeat(n) => self.on_consumed_heartbeat(n, frame, now),
            _ => self.on_maybe_rpdo(frame, now),
        }
    }

    /// Ends the step at `now`: the drive cycle (the state machine on the current
    /// controlword), the heartbeat and the event-timer TPDOs.
    pub fn finish(&mut self, now: MonoTime) {
        self.watch_connection(now);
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

    /// The earliest time at which a step has something to do without a frame coming in (boot,
    /// heartbeat, event-timer TPDO, or a deadline of the master's heartbeat or RPDOs running
    /// out, `canopen.md` §2.2, §2.6, §2.8), on the clock of the steps; `None` when only a frame
    /// can change anything. The loop around the node waits for a frame until then.
    pub fn next_deadline(&self) -> Option<MonoTime> {
        let Some(state) = self.nmt else {
            // The boot-up message is due at the first step.
            return Some(MonoTime::ZERO);
        };
        let mut earliest: Option<MonoTime> = None;
        let mut consider = |t: MonoTime| {
            earliest = Some(earliest.map_or(t, |e| e.min(t)));
        };
        // A deadline "lost after more than t" is passed one nanosecond after t.
        let past = |t: MonoTime| t + core::time::Duration::from_nanos(1);
        for (entry, seen) in self.heartbeat_consumers.iter().zip(&self.consumer_seen) {
            let (_, ms) = consumer_entry(*entry);
            if let Some(last) = *seen
                && ms > 0
            {
                consider(past(
                    last + core::time::Duration::from_millis(u64::from(ms)),
                ));
            }
        }
        if !self.offline
            && self.heartbeat_ms > 0
            && let Some(next) = self.next_heartbeat
        {
            consider(next);
        }
        if state == NmtState::Operational {
            for slot in &self.rpdo {
                if let Some(deadline) = slot.next_event
                    && slot.valid()
                    && slot.event_timer > 0
                {
                    consider(past(deadline));
                }
            }
            if !self.offline {
                for slot in &self.tpdo {
                    if let Some(due) = slot.next_event
                        && slot.valid()
                        && slot.transmission_type >= 254
                        && slot.event_timer > 0
                    {
                        consider(due);
                    }
                }
            }
        }
        earliest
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

    pub(crate) fn push(&mut self, frame: CanFrame) {
        if !self.offline {
            self.outbox.push_back(frame);
        }
    }

    pub(crate) fn send_error_reset(&mut self) {
        self.error_register = 0;
        self.push(Emcy::default().frame(self.node));
        self.stats.emcys += 1;
    }

    /// Checks the heartbeat consumers and the RPDO deadlines at `now` (`canopen.md` §2.8).
    /// An offline node checks them too: a pulled cable is a lost master.
    fn watch_connection(&mut self, now: MonoTime) {
        if self.nmt.is_none() {
            return;
        }
        let mut lost = None;
        for (entry, seen) in self.heartbeat_consumers.iter().zip(&mut self.consumer_seen) {
            let (node, ms) = consumer_entry(*entry);
            let Some(last) = *seen else {
                continue;
            };
            if ms > 0
                && now.saturating_duration_since(last)
                    > core::time::Duration::from_millis(u64::from(ms))
            {
                // Monitoring stops until the next heartbeat of that node.
                *seen = None;
                lost = lost.or(Some(ConnectionFault::HeartbeatLost { node }));
            }
        }
        if self.nmt == Some(NmtState::Operational) {
            for (i, slot) in self.rpdo.iter_mut().enumerate() {
                if let Some(deadline) = slot.next_event
                    && slot.valid()
                    && slot.event_timer > 0
                    && now > deadline
                {
                    slot.next_event = None;
                    lost = lost.or(Some(ConnectionFault::RpdoTimeout { pdo: i as u8 + 1 }));
                }
            }
        }
        if let Some(fault) = lost {
            self.lose_connection(fault);
        }
    }

    /// The reaction to a lost master: the EMCY of the fault (once per loss), then 0x6007
    /// (CiA 402): 1 fault, 2 disable voltage, 3 quick stop. The controlword is replaced so
    /// that the drive keeps the reaction until the master commands again.
    fn lose_connection(&mut self, fault: ConnectionFault) {
        if self.connection_fault.is_some() {
            return;
        }
        self.connection_fault = Some(fault);
        self.stats.connection_faults += 1;
        self.error_register |= COMMUNICATION_REGISTER;
        let emcy = Emcy {
            code: fault.code(),
            register: self.error_register,
            manufacturer: [0; 5],
        };
        self.push(emcy.frame(self.node));
        self.stats.emcys += 1;
        self.abort_connection(fault.code());
    }

    /// The reaction of 0x6007 to a lost connection (CiA 402): 1 fault with `code`, 2 disable
    /// voltage, 3 quick stop, anything else none.
    pub(crate) fn abort_connection(&mut self, code: u16) {
        match self.abort_connection_option {
            1 => self.sm.inject_fault(code),
            2 => {
                self.controlword = Controlword::DISABLE_VOLTAGE.bits();
                self.sm.apply(self.controlword);
            }
            3 => {
                self.controlword = Controlword::QUICK_STOP.bits();
                self.sm.apply(self.controlword);
            }
            _ => {}
        }
    }

    /// The master is back (`fault` cleared): the EMCY "no error" unless a drive fault
    /// remains.
    pub(crate) fn regain_connection(&mut self, fault: ConnectionFault) {
        if self.connection_fault != Some(fault) {
            return;
        }
        self.connection_fault = None;
        if self.sm.state().is_fault() {
            self.error_register = FAULT_REGISTER;
        } else {
            self.send_error_reset();
        }
    }

    fn on_consumed_heartbeat(&mut self, node: NodeId, frame: &CanFrame, now: MonoTime) {
        if frame.len() != 1 {
            self.stats.malformed += 1;
            return;
        }
        for (entry, seen) in self.heartbeat_consumers.iter().zip(&mut self.consumer_seen) {
            let (consumed, ms) = consumer_entry(*entry);
            if ms > 0 && consumed == node.get() {
                *seen = Some(now);
            }
        }
        self.regain_connection(ConnectionFault::HeartbeatLost { node: node.get() });
    }

    /// The state machine on the current controlword; the EMCY "error reset" when a fault
    /// was reset.
    pub(crate) fn drive_cycle(&mut self) {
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

    pub(crate) fn position_counts(&self) -> i32 {
        // 0x6064 wraps like a 32-bit counter.
        self.wheel.position_counts()
    }

    pub(crate) fn velocity_counts(&self) -> i32 {
        self.wheel.velocity_counts()
    }
}

/// The first deadline after `now` on the grid `due + k * period` (`due <= now`): the periods
/// missed whole are skipped, and the phase of the grid is kept.
pub(crate) fn next_on_grid(due: MonoTime, period: core::time::Duration, now: MonoTime) -> MonoTime {
    let period_ns = u64::try_from(period.as_nanos()).unwrap_or(u64::MAX).max(1);
    let late_ns = now.as_nanos().saturating_sub(due.as_nanos());
    let periods = late_ns / period_ns + 1;
    MonoTime::from_nanos(
        due.as_nanos()
            .saturating_add(periods.saturating_mul(period_ns)),
    )
}

/// The node and the time (ms) of a 0x1016 entry (bits 23..16 and 15..0; CiA 301).
pub(crate) const fn consumer_entry(entry: u32) -> (u8, u16) {
    (((entry >> 16) & 0xFF) as u8, (entry & 0xFFFF) as u16)
}
