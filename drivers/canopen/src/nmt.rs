//! Network management (CiA 301): NMT commands, node states, the heartbeat and boot-up
//! messages, and the heartbeat consumer (`docs/protocols/canopen.md` §2).

use core::time::Duration;

use tandem_hal::MonoTime;

use crate::cob;
use crate::frame::{CanFrame, NodeId};

/// An NMT command specifier (`[cs, node]` on COB-ID 0x000).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum NmtCommand {
    /// 0x01: to Operational.
    Start,
    /// 0x02: to Stopped.
    Stop,
    /// 0x80: to Pre-operational.
    EnterPreOperational,
    /// 0x81: reset the application (and communication), then boot-up.
    ResetNode,
    /// 0x82: reset the communication parameters, then boot-up.
    ResetCommunication,
}

impl NmtCommand {
    /// The command specifier byte.
    pub const fn cs(self) -> u8 {
        match self {
            NmtCommand::Start => 0x01,
            NmtCommand::Stop => 0x02,
            NmtCommand::EnterPreOperational => 0x80,
            NmtCommand::ResetNode => 0x81,
            NmtCommand::ResetCommunication => 0x82,
        }
    }

    /// The command of a specifier byte; `None` for an unknown one.
    pub const fn from_cs(cs: u8) -> Option<Self> {
        match cs {
            0x01 => Some(NmtCommand::Start),
            0x02 => Some(NmtCommand::Stop),
            0x80 => Some(NmtCommand::EnterPreOperational),
            0x81 => Some(NmtCommand::ResetNode),
            0x82 => Some(NmtCommand::ResetCommunication),
            _ => None,
        }
    }

    /// The NMT frame for `node` (`None`: all nodes, node id 0).
    pub fn frame(self, node: Option<NodeId>) -> CanFrame {
        let target = node.map_or(0, NodeId::get);
        nmt_frame(self.cs(), target)
    }

    /// A short name.
    pub const fn as_str(self) -> &'static str {
        match self {
            NmtCommand::Start => "start",
            NmtCommand::Stop => "stop",
            NmtCommand::EnterPreOperational => "enter pre-operational",
            NmtCommand::ResetNode => "reset node",
            NmtCommand::ResetCommunication => "reset communication",
        }
    }
}

fn nmt_frame(cs: u8, node: u8) -> CanFrame {
    // COB-ID 0 and two bytes: always a valid frame.
    CanFrame::new(cob::NMT, &[cs, node]).unwrap_or_default()
}

/// A decoded NMT command frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NmtRequest {
    /// The command.
    pub command: NmtCommand,
    /// The addressed node; `None` for all nodes (0).
    pub node: Option<NodeId>,
}

impl NmtRequest {
    /// Decodes the payload of a frame on COB-ID 0x000; `None` unless it is 2 bytes with a
    /// known command and a node id 0..=127.
    pub fn decode(data: &[u8]) -> Option<Self> {
        let [cs, node] = *data else {
            return None;
        };
        let command = NmtCommand::from_cs(cs)?;
        let node = match node {
            0 => None,
            n => Some(NodeId::new(n).ok()?),
        };
        Some(NmtRequest { command, node })
    }

    /// Whether this command addresses `node`.
    pub fn addresses(&self, node: NodeId) -> bool {
        self.node.is_none_or(|n| n == node)
    }
}

/// A node's NMT state, as its heartbeat reports it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum NmtState {
    /// 0x00: the boot-up message (the node has just (re)started and is now pre-operational).
    BootUp,
    /// 0x04.
    Stopped,
    /// 0x05.
    Operational,
    /// 0x7F.
    PreOperational,
    /// Any other value.
    Unknown(u8),
}

impl NmtState {
    /// The heartbeat byte.
    pub const fn byte(self) -> u8 {
        match self {
            NmtState::BootUp => 0x00,
            NmtState::Stopped => 0x04,
            NmtState::Operational => 0x05,
            NmtState::PreOperational => 0x7F,
            NmtState::Unknown(b) => b,
        }
    }

    /// The state of a heartbeat byte; bit 7 (the toggle of node guarding) is ignored.
    pub const fn from_byte(b: u8) -> Self {
        match b & 0x7F {
            0x00 => NmtState::BootUp,
            0x04 => NmtState::Stopped,
            0x05 => NmtState::Operational,
            0x7F => NmtState::PreOperational,
            other => NmtState::Unknown(other),
        }
    }

    /// The heartbeat (or boot-up) frame of `node` in this state.
    pub fn heartbeat(self, node: NodeId) -> CanFrame {
        CanFrame::new(node.cob(cob::HEARTBEAT), &[self.byte()]).unwrap_or_default()
    }

    /// A short name.
    pub const fn as_str(self) -> &'static str {
        match self {
            NmtState::BootUp => "boot-up",
            NmtState::Stopped => "stopped",
            NmtState::Operational => "operational",
            NmtState::PreOperational => "pre-operational",
            NmtState::Unknown(_) => "unknown",
        }
    }
}

/// What a [`HeartbeatConsumer`] knows of its node.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Liveness {
    /// Not watching (not armed yet).
    Unwatched,
    /// Heartbeats arrive in time; the last reported state.
    Alive(NmtState),
    /// No heartbeat for longer than the timeout.
    Lost {
        /// Time since the last heartbeat (or since arming, if none came).
        silent: Duration,
    },
}

/// The heartbeat consumer of one node (CiA 301 object 0x1016): the node counts as lost when
/// no heartbeat arrives for `timeout`, measured on the injected clock.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HeartbeatConsumer {
    node: NodeId,
    timeout: Duration,
    /// The last heartbeat, or when watching started.
    last: Option<MonoTime>,
    state: Option<NmtState>,
    boot_ups: u32,
    heartbeats: u64,
}

impl HeartbeatConsumer {
    /// A consumer of `node`'s heartbeat, not yet armed.
    pub const fn new(node: NodeId, timeout: Duration) -> Self {
        HeartbeatConsumer {
            node,
            timeout,
            last: None,
            state: None,
            boot_ups: 0,
            heartbeats: 0,
        }
    }

    /// Starts watching at `now` (the producer has just been configured): the first heartbeat
    /// is due within the timeout.
    pub fn arm(&mut self, now: MonoTime) {
        self.last = Some(now);
    }

    /// Stops watching.
    pub fn disarm(&mut self) {
        self.last = None;
    }

    /// Takes a frame; returns the state it reports when it is this node's heartbeat (0x700 +
    /// node, 1 byte). A heartbeat arms the consumer.
    pub fn handle(&mut self, frame: &CanFrame, now: MonoTime) -> Option<NmtState> {
        if frame.id() != self.node.cob(cob::HEARTBEAT) {
            return None;
        }
        let [byte] = *frame.data() else {
            return None;
        };
        let state = NmtState::from_byte(byte);
        if state == NmtState::BootUp {
            self.boot_ups += 1;
        }
        self.heartbeats += 1;
        self.state = Some(state);
        self.last = Some(now);
        Some(state)
    }

    /// The node's liveness at `now`.
    pub fn check(&self, now: MonoTime) -> Liveness {
        let Some(last) = self.last else {
            return Liveness::Unwatched;
        };
        let silent = now.saturating_duration_since(last);
        if silent > self.timeout {
            Liveness::Lost { silent }
        } else {
            Liveness::Alive(self.state.unwrap_or(NmtState::Unknown(0xFF)))
        }
    }

    /// The last reported state.
    pub fn state(&self) -> Option<NmtState> {
        self.state
    }

    /// How many boot-up messages arrived.
    pub fn boot_ups(&self) -> u32 {
        self.boot_ups
    }

    /// How many heartbeat (and boot-up) messages arrived.
    pub fn heartbeats(&self) -> u64 {
        self.heartbeats
    }

    /// The timeout.
    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    /// The watched node.
    pub fn node(&self) -> NodeId {
        self.node
    }
}

/// The heartbeat producer of the master itself (CiA 301 0x1017 on the master's side,
/// `docs/protocols/canopen.md` §2.8): its NMT state every `period` on the injected clock, on
/// 0x700 + its node id, for the drives' heartbeat consumers (0x1016) to watch.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HeartbeatProducer {
    node: NodeId,
    period: Duration,
    next: Option<MonoTime>,
    sent: u64,
}

impl HeartbeatProducer {
    /// A producer for `node` every `period`.
    pub const fn new(node: NodeId, period: Duration) -> Self {
        HeartbeatProducer {
            node,
            period,
            next: None,
            sent: 0,
        }
    }

    /// The heartbeat reporting `state` when one is due at `now` (the first at once); late
    /// polls do not produce a burst.
    pub fn poll(&mut self, now: MonoTime, state: NmtState) -> Option<CanFrame> {
        if self.next.is_some_and(|next| now < next) {
            return None;
        }
        self.next = Some(match self.next {
            Some(next) if now.saturating_duration_since(next) < self.period => next + self.period,
            _ => now + self.period,
        });
        self.sent += 1;
        Some(state.heartbeat(self.node))
    }

    /// The producing node.
    pub fn node(&self) -> NodeId {
        self.node
    }

    /// The period.
    pub fn period(&self) -> Duration {
        self.period
    }

    /// Heartbeats produced.
    pub fn sent(&self) -> u64 {
        self.sent
    }
}

/// The SYNC producer (CiA 301 objects 0x1005/0x1006): one SYNC every `period` on the injected
/// clock, with an optional counter (1..=overflow, CiA 301 0x1019).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SyncProducer {
    period: Duration,
    next: Option<MonoTime>,
    overflow: u8,
    counter: u8,
    sent: u64,
}

impl SyncProducer {
    /// A producer of period `period`, without a counter (a 0-byte SYNC).
    pub const fn new(period: Duration) -> Self {
        SyncProducer {
            period,
            next: None,
            overflow: 0,
            counter: 0,
            sent: 0,
        }
    }

    /// With a counter that runs 1..=`overflow` (2..=240; 0 or 1: no counter).
    #[must_use]
    pub const fn with_counter(mut self, overflow: u8) -> Self {
        self.overflow = if overflow >= 2 && overflow <= 240 {
            overflow
        } else {
            0
        };
        self
    }

    /// The SYNC frame when one is due at `now` (the first at once); late polls do not
    /// produce a burst: the schedule moves on from `now` when more than a period was missed.
    pub fn poll(&mut self, now: MonoTime) -> Option<CanFrame> {
        if self.next.is_some_and(|next| now < next) {
            return None;
        }
        let next = match self.next {
            Some(next) if now.saturating_duration_since(next) < self.period => next + self.period,
            _ => now + self.period,
        };
        self.next = Some(next);
        self.sent += 1;
        let frame = if self.overflow == 0 {
            CanFrame::new(cob::SYNC, &[])
        } else {
            self.counter = if self.counter >= self.overflow {
                1
            } else {
                self.counter + 1
            };
            CanFrame::new(cob::SYNC, &[self.counter])
        };
        frame.ok()
    }

    /// When the next SYNC is due (`None` before the first).
    pub fn next_due(&self) -> Option<MonoTime> {
        self.next
    }

    /// The period.
    pub fn period(&self) -> Duration {
        self.period
    }

    /// SYNCs produced.
    pub fn sent(&self) -> u64 {
        self.sent
    }
}
