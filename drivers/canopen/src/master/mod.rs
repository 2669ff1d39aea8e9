//! The CANopen master of the omni base, without I/O: fed with received frames and the time,
//! it produces the frames to send ([`CanOpenBase`](crate::CanOpenBase) adds the bus).
//!
//! What it does, by spec section (`docs/protocols/canopen.md`):
//! - 2.7 start-up, per drive: NMT enter pre-operational, then by SDO: read 0x1000 (the low 16
//!   bits must be 402), read 0x1008 (the name, optional), 0x1017 = the heartbeat period (the
//!   heartbeat consumer starts then), 0x1016 sub 1 = the master's heartbeat and the consumer
//!   time, 0x6007 = 3 (§2.8), 0x6060 = 9 (CSV) checked through 0x6061, 0x6085 = the
//!   quick-stop deceleration, then the remap sequence for RPDO1 = {0x6040, 0x60FF}, TPDO1 =
//!   {0x6041, 0x606C} and TPDO2 = {0x6064, 0x603F}, all synchronous (type 1), then RPDO1's
//!   event timer (optional: skipped on an abort); then NMT start.
//! - 2.8 the master's own heartbeat, every `master_heartbeat_period` from the first poll.
//!   A failed step is retried from the start after `retry_delay`; a boot-up message starts
//!   the drive's configuration again.
//! - 5.2 every `sync_period`: one RPDO1 per drive (controlword, target velocity), then SYNC;
//!   the drives answer with TPDO1 and TPDO2.
//! - The omni base itself, once per SYNC cycle on the newest TPDOs, is the
//!   [`DriveTrainCore`] the EtherCAT master runs too (`docs/protocols/cia402.md` §1.2, §2.5):
//!   sequencing, the ramp, wheel speeds, odometry from the encoders' travel (0x6064 deltas),
//!   wheel positions from 0, the controlled disable, faults and their resets, the state.
//! - Faults: a drive whose statusword reports fault, or that sends an EMCY with an error
//!   code, holds the base until `enable` resets it (0x603F, else the EMCY code, is the
//!   fault's code). A drive whose heartbeat stops for `heartbeat_timeout` is lost: it is
//!   offline to the core, the base holds the same way and reports `Disconnected`.

use tandem_cia402::objects as obj;
use tandem_cia402::{DriveState, ModeOfOperation};
use tandem_drivetrain::{
    DriveCommand, DriveFeedback, DriveInput, DriveTrain, DriveTrainCore, Refused,
};
use tandem_hal::base::MAX_WHEELS;
use tandem_hal::{BaseLimits, BaseState, DriveStatus, MonoTime, Twist2};

mod pdo;
mod steps;
mod user_sdo;

use steps::{DEVICE_NAME, Step, configuration_steps};
use user_sdo::UserSdo;

use crate::cob::{self, Cob};
use crate::config::{CanOpenBaseConfig, Settings};
use crate::emcy::Emcy;
use crate::error::CanOpenError;
use crate::frame::{CanFrame, NodeId};
use crate::nmt::{
    HeartbeatConsumer, HeartbeatProducer, Liveness, NmtCommand, NmtState, SyncProducer,
};
use crate::sdo::{SdoClient, SdoError, SdoOutcome, SdoStep};

/// Where a drive's node is in its life, as the master sees it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum NodePhase {
    /// Being configured by SDO (pre-operational).
    Configuring,
    /// NMT start sent; waiting for its first TPDO or an operational heartbeat.
    Starting,
    /// Operational: PDOs flow.
    Operational,
    /// The configuration failed; it is retried after `retry_delay`.
    Failed,
    /// The heartbeat stopped.
    Lost,
}

impl NodePhase {
    /// A short name.
    pub const fn as_str(self) -> &'static str {
        match self {
            NodePhase::Configuring => "configuring",
            NodePhase::Starting => "starting",
            NodePhase::Operational => "operational",
            NodePhase::Failed => "failed",
            NodePhase::Lost => "lost",
        }
    }
}

/// What the master knows of one drive.
#[derive(Clone, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub struct DriveInfo {
    /// The wheel, in configuration order.
    pub wheel: usize,
    /// The drive's node id.
    pub node: NodeId,
    /// The node's phase.
    pub phase: NodePhase,
    /// The NMT state its last heartbeat reported.
    pub nmt: Option<NmtState>,
    /// The CiA 402 state of its last statusword.
    pub drive_state: Option<DriveState>,
    /// The last statusword 0x6041.
    pub statusword: Option<u16>,
    /// The last controlword 0x6040 sent.
    pub controlword: u16,
    /// The last target velocity 0x60FF sent, increments/s.
    pub target_velocity: i32,
    /// The last velocity actual 0x606C, increments/s.
    pub velocity_actual: i32,
    /// The encoder's travel since the master started (0x6064 deltas, unwrapped), increments:
    /// 0 at start whatever the counter reads.
    pub position_actual: i64,
    /// The error code 0x603F of its last TPDO2.
    pub error_code: u16,
    /// Its last EMCY.
    pub last_emcy: Option<Emcy>,
    /// Its device name 0x1008, if it has one.
    pub device_name: Option<String>,
    /// Fault-reset edges its sequencer sent.
    pub fault_resets: u32,
    /// Configurations started (1 at start-up, +1 per retry or reboot).
    pub configurations: u32,
    /// Optional configuration writes it refused (an abort) in its last configuration: 1 for
    /// a drive without an RPDO event timer (0x1400 sub 5).
    pub optional_refused: u32,
}

/// Counters of the master.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[non_exhaustive]
pub struct MasterStats {
    /// SYNC cycles run.
    pub cycles: u64,
    /// Frames taken.
    pub frames: u64,
    /// TPDOs accepted.
    pub tpdos: u64,
    /// Frames of a drive that did not decode (short TPDO, EMCY, heartbeat).
    pub malformed: u64,
    /// EMCYs received.
    pub emcys: u64,
    /// Boot-up messages received.
    pub boot_ups: u64,
    /// Configurations that failed.
    pub configuration_failures: u64,
    /// Times a drive was lost.
    pub nodes_lost: u64,
}

#[derive(Debug)]
struct Drive {
    wheel: usize,
    node: NodeId,
    phase: NodePhase,
    steps: Vec<Step>,
    step: usize,
    sdo: SdoClient,
    heartbeat: HeartbeatConsumer,
    failure: Option<CanOpenError>,
    failed_at: MonoTime,
    /// The newest TPDO1 and TPDO2 values, for the next cycle.
    statusword: Option<u16>,
    velocity: i32,
    raw_position: Option<i32>,
    error_code: u16,
    last_emcy: Option<Emcy>,
    device_name: Option<String>,
    configurations: u32,
    /// A user transfer waiting for the SDO client.
    user_request: Option<UserSdo>,
    /// Whether the client runs the user's transfer.
    user_in_flight: bool,
    /// Optional configuration writes the drive refused in its last configuration.
    optional_refused: u32,
    /// The user's finished transfer.
    user_result: Option<Result<SdoOutcome, SdoError>>,
}

impl Drive {
    /// What the next cycle hands the core: the newest TPDOs once both have arrived.
    fn input(&self) -> DriveInput {
        if !self.exchanging() {
            return DriveInput::Offline;
        }
        match (self.statusword, self.raw_position) {
            (Some(statusword), Some(position)) => DriveInput::Fresh(DriveFeedback {
                statusword,
                position,
                velocity: self.velocity,
                error_code: Some(self.error_code),
            }),
            _ => DriveInput::Stale,
        }
    }

    fn exchanging(&self) -> bool {
        matches!(self.phase, NodePhase::Starting | NodePhase::Operational)
    }
}

/// The CANopen master of the omni base, without I/O (see the module documentation).
#[derive(Debug)]
pub struct Session {
    s: Settings,
    drives: Vec<Drive>,
    sync: SyncProducer,
    heartbeat: HeartbeatProducer,
    core: DriveTrainCore,
    last_poll: Option<MonoTime>,
    started: bool,
    stats: MasterStats,
}

fn frame_or_default(id: u16, data: &[u8]) -> CanFrame {
    CanFrame::new(id, data).unwrap_or_default()
}

impl Session {
    fn refused(&self, refused: Refused) -> CanOpenError {
        match refused {
            Refused::Command(source) => CanOpenError::Command(source),
            Refused::NotReady { command, reason } => CanOpenError::NotReady { command, reason },
            Refused::FaultNotReset {
                wheel,
                code,
                attempts,
            } => match self.drives.get(wheel) {
                Some(d) => CanOpenError::FaultNotReset {
                    wheel,
                    node: d.node,
                    code,
                    attempts,
                },
                None => CanOpenError::NotReady {
                    command: "enable",
                    reason: "a fault does not reset",
                },
            },
            // `Refused` may grow; whatever it adds is a refusal.
            _ => CanOpenError::NotReady {
                command: "base",
                reason: "refused",
            },
        }
    }
}

impl Session {
    /// A master for `config`; the first [`poll`](Session::poll) starts configuring the drives.
    ///
    /// # Errors
    /// [`CanOpenError::Config`] naming the bad key.
    pub fn new(config: &CanOpenBaseConfig) -> Result<Self, CanOpenError> {
        let s = config.settings()?;
        let mut drives = Vec::with_capacity(s.nodes.len());
        for (wheel, &node) in s.nodes.iter().enumerate() {
            let quick_stop = s.quick_stop_counts.get(wheel).copied().unwrap_or(1);
            drives.push(Drive {
                wheel,
                node,
                phase: NodePhase::Configuring,
                steps: configuration_steps(&s, node, quick_stop)?,
                step: 0,
                sdo: SdoClient::new(node, s.sdo_timeout),
                heartbeat: HeartbeatConsumer::new(node, s.heartbeat_timeout),
                failure: None,
                failed_at: MonoTime::ZERO,
                statusword: None,
                velocity: 0,
                raw_position: None,
                error_code: 0,
                last_emcy: None,
                device_name: None,
                configurations: 0,
                user_request: None,
                user_in_flight: false,
                user_result: None,
                optional_refused: 0,
            });
        }
        let train = DriveTrain {
            layout: s.layout,
            signs: s.signs.clone(),
            scaling: s.scaling,
            limits: s.limits,
            quick_stop_counts: s.quick_stop_counts.clone(),
        };
        Ok(Session {
            sync: SyncProducer::new(s.sync_period),
            heartbeat: HeartbeatProducer::new(s.master_node, s.master_heartbeat),
            core: DriveTrainCore::new(train, s.sync_period).with_command_timeout(s.command_timeout),
            s,
            drives,
            last_poll: None,
            started: false,
            stats: MasterStats::default(),
        })
    }

    // -----------------------------------------------------------------------------------
    // I/O entry points

    /// Takes one received frame at `now`; frames to send in answer go to `out`.
    pub fn handle(&mut self, frame: &CanFrame, now: MonoTime, out: &mut impl FnMut(CanFrame)) {
        self.stats.frames += 1;
        let (node, kind) = match Cob::classify(frame.id()) {
            Cob::Heartbeat(n) => (n, Incoming::Heartbeat),
            Cob::SdoResponse(n) => (n, Incoming::Sdo),
            Cob::Tpdo(1, n) => (n, Incoming::Tpdo1),
            Cob::Tpdo(2, n) => (n, Incoming::Tpdo2),
            Cob::Emcy(n) => (n, Incoming::Emcy),
            _ => return,
        };
        let Some(i) = self.drives.iter().position(|d| d.node == node) else {
            return;
        };
        match kind {
            Incoming::Heartbeat => self.on_heartbeat(i, frame, now, out),
            Incoming::Sdo => {
                let Some(d) = self.drives.get_mut(i) else {
                    return;
                };
                let step = d.sdo.handle(frame, now);
                self.on_sdo_step(i, step, now, out);
            }
            Incoming::Tpdo1 | Incoming::Tpdo2 => self.on_tpdo(i, kind, frame),
            Incoming::Emcy => self.on_emcy(i, frame),
        }
    }

    /// Runs the master at `now`: starts the configuration on the first call, checks SDO and
    /// heartbeat timeouts, retries failed configurations, and every `sync_period` sends the
    /// RPDOs and the SYNC, after running the drive-train core on the newest TPDOs. Frames to
    /// send go to `out`.
    pub fn poll(&mut self, now: MonoTime, out: &mut impl FnMut(CanFrame)) {
        // First, so that a drive's consumer sees the master before it is configured to.
        if let Some(heartbeat) = self.heartbeat.poll(now, NmtState::Operational) {
            out(heartbeat);
        }
        if !self.started {
            self.started = true;
            for i in 0..self.drives.len() {
                self.configure(i, now, out);
            }
        }
        for i in 0..self.drives.len() {
            self.check_drive(i, now, out);
            self.issue_user_sdo(i, now, out);
        }
        if self.drives.iter().any(Drive::exchanging)
            && let Some(sync) = self.sync.poll(now)
        {
            self.cycle(now, out);
            out(sync);
        }
        self.last_poll = Some(now);
    }

    // -----------------------------------------------------------------------------------
    // The base's commands

    /// Queues a twist (base frame, m/s and rad/s), as [`OmniBase::set_twist`](
    /// tandem_hal::OmniBase::set_twist).
    ///
    /// # Errors
    /// [`CanOpenError::Command`] beyond the limits or not finite; [`CanOpenError::NotReady`]
    /// for a non-zero twist while the base is not enabled.
    pub fn set_twist(&mut self, twist: Twist2) -> Result<(), CanOpenError> {
        self.s.limits.check(&twist).map_err(CanOpenError::Command)?;
        if twist != Twist2::ZERO && self.drives.iter().any(|d| d.phase == NodePhase::Lost) {
            return Err(CanOpenError::NotReady {
                command: "set_twist",
                reason: "a drive is lost",
            });
        }
        self.core.set_twist(twist).map_err(|e| self.refused(e))
    }

    /// Requests operation: clears a quick stop and the hold of a fault or a lost drive, and
    /// lets the sequencers reset faults and enable the drives.
    ///
    /// # Errors
    /// [`CanOpenError::NodeLost`] or [`CanOpenError::Configuration`] when a drive is not
    /// there (the request stands), [`CanOpenError::FaultNotReset`] when a drive stayed in
    /// fault through the resets since the previous `enable`.
    pub fn enable(&mut self) -> Result<(), CanOpenError> {
        let result = self.core.enable();
        self.presence()?;
        result.map_err(|e| self.refused(e))
    }

    /// Requests the drives to leave operation after a controlled stop at `now` (the setpoint
    /// ramps to zero within the acceleration limits, then a quick stop holds the wheels, then
    /// the drives are disabled).
    ///
    /// # Errors
    /// [`CanOpenError::NodeLost`] or [`CanOpenError::Configuration`] when a drive is not
    /// there (the request stands).
    pub fn disable(&mut self, now: MonoTime) -> Result<(), CanOpenError> {
        self.core.disable(now);
        self.presence()
    }

    /// Quick stop: every drive brakes at its quick-stop deceleration (0x6085) and the base
    /// refuses motion until the next [`enable`](Session::enable).
    ///
    /// # Errors
    /// [`CanOpenError::NodeLost`] or [`CanOpenError::Configuration`] when a drive is not
    /// there (the others stop all the same).
    pub fn quick_stop(&mut self) -> Result<(), CanOpenError> {
        self.core.quick_stop();
        self.presence()
    }

    /// The newest state, stamped with the time of the last SYNC cycle.
    ///
    /// # Errors
    /// [`CanOpenError::NodeLost`] when a drive's heartbeat stopped;
    /// [`CanOpenError::Configuration`] or [`CanOpenError::NotADrive`] while a drive's
    /// configuration has failed.
    pub fn state(&self) -> Result<BaseState, CanOpenError> {
        self.presence()?;
        Ok(self.core.state())
    }

    /// The drives' state as the HAL reports it.
    pub fn drive_status(&self) -> DriveStatus {
        self.core.drive_status()
    }

    /// The omni-base core (the drives as it sees them, the goal, the setpoint).
    pub fn core(&self) -> &DriveTrainCore {
        &self.core
    }

    /// The base's limits.
    pub fn limits(&self) -> BaseLimits {
        self.s.limits
    }

    /// What the master knows of the drive of `wheel`.
    pub fn drive(&self, wheel: usize) -> Option<DriveInfo> {
        let d = self.drives.get(wheel)?;
        let core = self.core.drive(wheel)?;
        Some(DriveInfo {
            wheel: d.wheel,
            node: d.node,
            phase: d.phase,
            nmt: d.heartbeat.state(),
            drive_state: d.statusword.and_then(DriveState::from_statusword),
            statusword: d.statusword,
            controlword: core.command.controlword,
            target_velocity: core.command.target_velocity,
            velocity_actual: d.velocity,
            position_actual: core.position,
            error_code: d.error_code,
            last_emcy: d.last_emcy,
            device_name: d.device_name.clone(),
            fault_resets: core.fault_resets,
            configurations: d.configurations,
            optional_refused: d.optional_refused,
        })
    }

    /// How many drives.
    pub fn drive_count(&self) -> usize {
        self.drives.len()
    }

    /// Whether every drive is operational (configured, started, PDOs flowing).
    pub fn all_operational(&self) -> bool {
        self.drives
            .iter()
            .all(|d| d.phase == NodePhase::Operational)
    }

    /// The master's own heartbeat producer (its node id, period, heartbeats sent).
    pub fn heartbeat_producer(&self) -> &HeartbeatProducer {
        &self.heartbeat
    }

    /// When the next SYNC is due (`None` before the first).
    pub fn next_sync(&self) -> Option<MonoTime> {
        self.sync.next_due()
    }

    /// The counters.
    pub fn stats(&self) -> MasterStats {
        self.stats
    }

    /// The twist setpoint after the acceleration ramp, base frame (m/s, rad/s).
    pub fn setpoint(&self) -> Twist2 {
        self.core.setpoint()
    }

    // -----------------------------------------------------------------------------------
    // State

    /// The first drive that is not there, as an error.
    fn presence(&self) -> Result<(), CanOpenError> {
        let now = self.last_poll.unwrap_or(MonoTime::ZERO);
        for d in &self.drives {
            match d.phase {
                NodePhase::Lost => {
                    let silent = match d.heartbeat.check(now) {
                        Liveness::Lost { silent } => silent,
                        _ => d.heartbeat.timeout(),
                    };
                    return Err(CanOpenError::NodeLost {
                        wheel: d.wheel,
                        node: d.node,
                        silent,
                        timeout: d.heartbeat.timeout(),
                    });
                }
                NodePhase::Failed => {
                    if let Some(e) = &d.failure {
                        return Err(e.clone());
                    }
                }
                _ => {}
            }
        }
        Ok(())
    }

    // -----------------------------------------------------------------------------------
    // Configuration

    fn configure(&mut self, i: usize, now: MonoTime, out: &mut impl FnMut(CanFrame)) {
        let Some(d) = self.drives.get_mut(i) else {
            return;
        };
        d.phase = NodePhase::Configuring;
        d.step = 0;
        d.sdo.reset();
        d.heartbeat.disarm();
        d.statusword = None;
        d.velocity = 0;
        d.raw_position = None;
        d.failure = None;
        d.configurations += 1;
        d.user_in_flight = false;
        d.optional_refused = 0;
        let node = d.node;
        self.core.reset_drive(i);
        out(NmtCommand::EnterPreOperational.frame(Some(node)));
        self.issue(i, now, out);
    }

    fn issue(&mut self, i: usize, now: MonoTime, out: &mut impl FnMut(CanFrame)) {
        let Some(d) = self.drives.get_mut(i) else {
            return;
        };
        let Some(step) = d.steps.get(d.step).copied() else {
            return;
        };
        let request = match step {
            Step::ReadDeviceType => d.sdo.upload(obj::DEVICE_TYPE, 0, now),
            Step::ReadDeviceName => d.sdo.upload(DEVICE_NAME, 0, now),
            Step::ReadModeDisplay => d.sdo.upload(obj::MODES_OF_OPERATION_DISPLAY, 0, now),
            Step::Write(w, _) | Step::OptionalWrite(w, _) => {
                d.sdo.download(w.index, w.sub, w.data(), now)
            }
        };
        match request {
            Ok(frame) => out(frame),
            Err(e) => self.fail(i, step.what(), e, now),
        }
    }

    fn fail(&mut self, i: usize, step: &'static str, source: SdoError, now: MonoTime) {
        let Some(d) = self.drives.get_mut(i) else {
            return;
        };
        let error = CanOpenError::Configuration {
            wheel: d.wheel,
            node: d.node,
            step,
            source,
        };
        self.fail_with(i, error, now);
    }

    fn fail_with(&mut self, i: usize, error: CanOpenError, now: MonoTime) {
        let Some(d) = self.drives.get_mut(i) else {
            return;
        };
        d.phase = NodePhase::Failed;
        d.failure = Some(error);
        d.failed_at = now;
        d.sdo.reset();
        self.stats.configuration_failures += 1;
    }

    fn on_sdo_step(
        &mut self,
        i: usize,
        step: SdoStep,
        now: MonoTime,
        out: &mut impl FnMut(CanFrame),
    ) {
        if let Some(frame) = step.send {
            out(frame);
        }
        let Some(done) = step.done else {
            return;
        };
        let Some(d) = self.drives.get_mut(i) else {
            return;
        };
        if d.user_in_flight {
            d.user_in_flight = false;
            d.user_result = Some(done);
            return;
        }
        if d.phase != NodePhase::Configuring {
            return;
        }
        let Some(current) = d.steps.get(d.step).copied() else {
            return;
        };
        match (current, done) {
            (Step::ReadDeviceType, Ok(outcome)) => {
                let value = outcome.as_u32().unwrap_or(0);
                if value & 0xFFFF != u32::from(obj::DEVICE_PROFILE_402) {
                    let error = CanOpenError::NotADrive {
                        wheel: d.wheel,
                        node: d.node,
                        what: "device type 0x1000",
                        value,
                    };
                    self.fail_with(i, error, now);
                    return;
                }
            }
            (Step::ReadDeviceName, Ok(outcome)) => {
                d.device_name = Some(String::from_utf8_lossy(outcome.data()).into_owned());
            }
            // A drive without a name is still a drive.
            (Step::ReadDeviceName, Err(SdoError::Aborted { .. })) => d.device_name = None,
            (Step::ReadModeDisplay, Ok(outcome)) => {
                let value = outcome.as_u32().unwrap_or(0);
                if value as u8 as i8 != ModeOfOperation::CyclicSynchronousVelocity.raw() {
                    let error = CanOpenError::NotADrive {
                        wheel: d.wheel,
                        node: d.node,
                        what: "mode display 0x6061",
                        value,
                    };
                    self.fail_with(i, error, now);
                    return;
                }
            }
            (Step::Write(w, _), Ok(SdoOutcome::Downloaded { .. })) => {
                if w.index == obj::HEARTBEAT_PRODUCER {
                    // The producer runs from now: the first heartbeat is due within the timeout.
                    d.heartbeat.arm(now);
                }
            }
            // A drive without the object: it runs without that monitoring.
            (Step::OptionalWrite(..), Err(SdoError::Aborted { .. })) => {
                d.optional_refused += 1;
            }
            (step, Ok(_)) => {
                // An upload answer to a download or the reverse cannot happen: the client
                // matches answers to its request.
                let _ = step;
            }
            (step, Err(e)) => {
                self.fail(i, step.what(), e, now);
                return;
            }
        }
        let Some(d) = self.drives.get_mut(i) else {
            return;
        };
        d.step += 1;
        if d.step >= d.steps.len() {
            d.phase = NodePhase::Starting;
            out(NmtCommand::Start.frame(Some(d.node)));
        } else {
            self.issue(i, now, out);
        }
    }

    fn check_drive(&mut self, i: usize, now: MonoTime, out: &mut impl FnMut(CanFrame)) {
        let Some(d) = self.drives.get_mut(i) else {
            return;
        };
        let step = d.sdo.poll(now);
        if step.send.is_some() || step.done.is_some() {
            self.on_sdo_step(i, step, now, out);
        }
        let Some(d) = self.drives.get_mut(i) else {
            return;
        };
        match d.phase {
            NodePhase::Failed => {
                if now.saturating_duration_since(d.failed_at) >= self.s.retry_delay {
                    self.configure(i, now, out);
                }
            }
            NodePhase::Lost => {}
            NodePhase::Configuring | NodePhase::Starting | NodePhase::Operational => {
                if let Liveness::Lost { .. } = d.heartbeat.check(now) {
                    d.phase = NodePhase::Lost;
                    d.sdo.reset();
                    self.stats.nodes_lost += 1;
                    self.core.hold();
                }
            }
        }
    }

    // -----------------------------------------------------------------------------------
    // Received frames

    fn on_heartbeat(
        &mut self,
        i: usize,
        frame: &CanFrame,
        now: MonoTime,
        out: &mut impl FnMut(CanFrame),
    ) {
        let Some(d) = self.drives.get_mut(i) else {
            return;
        };
        let Some(state) = d.heartbeat.handle(frame, now) else {
            self.stats.malformed += 1;
            return;
        };
        let restart = match (d.phase, state) {
            // The node booted while its configuration had only just begun (at start-up the
            // master and the node start together): it is pre-operational now and answers
            // the request in flight; an SDO timeout covers a request it lost.
            (NodePhase::Configuring, NmtState::BootUp) if d.step == 0 => {
                self.stats.boot_ups += 1;
                false
            }
            (_, NmtState::BootUp) => {
                self.stats.boot_ups += 1;
                true
            }
            (NodePhase::Lost, NmtState::Operational) => {
                d.phase = NodePhase::Operational;
                false
            }
            (NodePhase::Lost, _) => true,
            // Someone else took the node out of operational: PDOs stopped; configure again.
            (NodePhase::Operational, NmtState::PreOperational | NmtState::Stopped) => true,
            // The start was lost, or this heartbeat left before it arrived: start again
            // (idempotent).
            (NodePhase::Starting, NmtState::PreOperational) => {
                out(NmtCommand::Start.frame(Some(d.node)));
                false
            }
            _ => false,
        };
        if restart && d.phase != NodePhase::Failed {
            self.configure(i, now, out);
        }
    }

    fn on_emcy(&mut self, i: usize, frame: &CanFrame) {
        let Some(d) = self.drives.get_mut(i) else {
            return;
        };
        let Some(emcy) = Emcy::decode(frame.data()) else {
            self.stats.malformed += 1;
            return;
        };
        self.stats.emcys += 1;
        d.last_emcy = Some(emcy);
        self.core
            .report_fault(i, emcy.is_error().then_some(emcy.code));
    }

    // -----------------------------------------------------------------------------------
    // The cycle

    fn cycle(&mut self, now: MonoTime, out: &mut impl FnMut(CanFrame)) {
        self.stats.cycles += 1;
        let mut inputs = [DriveInput::Offline; MAX_WHEELS];
        for (input, d) in inputs.iter_mut().zip(&self.drives) {
            *input = d.input();
        }
        let mut commands = [DriveCommand::default(); MAX_WHEELS];
        let n = self.drives.len().min(MAX_WHEELS);
        self.core.cycle(
            now,
            inputs.get(..n).unwrap_or(&[]),
            commands.get_mut(..n).unwrap_or(&mut []),
        );
        for (d, command) in self.drives.iter().zip(commands) {
            if !d.exchanging() {
                continue;
            }
            let mut data = [0u8; tandem_cia402::CsvRxPdo::LEN];
            let pdo = tandem_cia402::CsvRxPdo {
                controlword: command.controlword,
                target_velocity: command.target_velocity,
            };
            if pdo.encode(&mut data).is_ok() {
                out(frame_or_default(d.node.cob(cob::RPDO[0]), &data));
            }
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Incoming {
    Heartbeat,
    Sdo,
    Tpdo1,
    Tpdo2,
    Emcy,
}
