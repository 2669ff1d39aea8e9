//! What the KRC says: its messages (`docs/protocols/fri.md` §5), the event log and the errors.

use core::fmt;
use core::time::Duration;
use std::io;
use std::net::SocketAddr;

use tandem_fri::codec::{CmdFlags, FriControl, FriQuality, FriState};
use tandem_hal::arm::LWR4_JOINT_NAMES;
use tandem_hal::{ErrorKind, InvalidConfig, MonoTime};

/// Events kept by the log ([`KrcEmulator::events`](super::KrcEmulator::events)).
pub const EVENT_LOG_CAPACITY: usize = 256;

fn joint_name(joint: usize) -> &'static str {
    LWR4_JOINT_NAMES.get(joint).copied().unwrap_or("A?")
}

/// A message of the KRC: the result of one of its checks, or why a KRL call was refused.
///
/// [`text`](Self::text) is what a user reads on the KCP. The texts of the command checks are
/// the KRC's own as users report them (`docs/protocols/fri.md` §5); the others (refused KRL calls, the
/// quality fallback, the impedance fields by analogy) are this project's wording.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub enum KrcMessage {
    /// In command mode a command's cmdFlags differ from those at `friStart` (`docs/protocols/fri.md` §1.4:
    /// flags may only change in monitor mode).
    CmdFlagsChanged {
        /// The flags at `friStart`.
        expected: CmdFlags,
        /// The flags received.
        found: CmdFlags,
    },
    /// A commanded joint moves faster than the LWR 4+ allows (`docs/protocols/fri.md` §4.2): the step from
    /// the previous setpoint over the cycles between the two commands.
    ExcessiveJointSpeed {
        /// Joint index, 0 = A1.
        joint: usize,
        /// Commanded speed, rad/s.
        speed: f64,
        /// The joint's limit, rad/s.
        limit: f64,
    },
    /// A commanded joint position lies beyond the LWR 4+ position limits or is not finite.
    OutsideLimits {
        /// Joint index, 0 = A1.
        joint: usize,
        /// Commanded position, rad.
        position: f64,
    },
    /// A flag the control mode needs is missing from cmdFlags (position: JNT_POS; joint
    /// impedance: JNT_POS, JNT_TRQ, JNT_STIFF, JNT_DAMP; Cartesian impedance: CART_POS,
    /// TCP_FT, CART_STIFF, CART_DAMP), or in Cartesian impedance `friStart` found `cartPos`
    /// not mirroring the KRC's Cartesian setpoint.
    NotInitialized {
        /// The missing flag (one bit).
        flag: CmdFlags,
    },
    /// At `friStart` the last command's jntPos is not the present setpoint
    /// (`cmdJntPos + cmdJntPosFriOffset`): the remote did not mirror (`docs/protocols/fri.md` §2.3).
    InterpolationError {
        /// The joint that differs most, 0 = A1.
        joint: usize,
        /// How far, rad (infinite when no command was received).
        deviation: f64,
    },
    /// In command mode the quality fell below OK: back to monitor mode.
    QualityBelowOk {
        /// The new quality.
        quality: FriQuality,
    },
    /// `friStart` refused: the quality is below OK.
    StartQuality {
        /// The quality.
        quality: FriQuality,
    },
    /// `friStart` refused: the drives are not powered.
    PowerOff,
    /// The KRL call is not possible in this FRI state.
    WrongState {
        /// The state the call was made in.
        state: FriState,
    },
    /// `friOpen` refused: the cycle lies outside [1, 100] ms.
    InvalidCycle {
        /// The cycle asked for.
        cycle: Duration,
    },
    /// `$stiffness.strategy` refused: it may change in monitor mode only.
    StrategyInCommandMode,
    /// `$stiffness.strategy` refused: not a control mode FRI can command.
    InvalidStrategy {
        /// The control mode asked for.
        control: FriControl,
    },
}

impl KrcMessage {
    /// The KRC's text (`docs/protocols/fri.md` §5 for the command checks).
    pub fn text(&self) -> &'static str {
        match self {
            KrcMessage::CmdFlagsChanged { .. } => "cmdFlags changed during cmd mode",
            KrcMessage::ExcessiveJointSpeed { .. } => "excessive commanded joint speed",
            KrcMessage::OutsideLimits { .. } => "commanded joint position outside limits",
            KrcMessage::NotInitialized { flag } => not_initialized_text(*flag),
            KrcMessage::InterpolationError { .. } => "FRI interpolation error",
            KrcMessage::QualityBelowOk { .. } => "FRI quality below OK: back to monitor mode",
            KrcMessage::StartQuality { .. } => "friStart refused: FRI quality below OK",
            KrcMessage::PowerOff => "friStart refused: drives not powered",
            KrcMessage::WrongState { .. } => "not possible in this FRI state",
            KrcMessage::InvalidCycle { .. } => "friOpen refused: cycle time outside 1..100 ms",
            KrcMessage::StrategyInCommandMode => {
                "$stiffness.strategy may only change in monitor mode"
            }
            KrcMessage::InvalidStrategy { .. } => "invalid $stiffness.strategy for FRI",
        }
    }

    /// Whether this is one of the KRC's checks of the commands (not a refused KRL call).
    pub fn is_command_check(&self) -> bool {
        matches!(
            self,
            KrcMessage::CmdFlagsChanged { .. }
                | KrcMessage::ExcessiveJointSpeed { .. }
                | KrcMessage::OutsideLimits { .. }
                | KrcMessage::NotInitialized { .. }
                | KrcMessage::InterpolationError { .. }
                | KrcMessage::QualityBelowOk { .. }
        )
    }
}

fn not_initialized_text(flag: CmdFlags) -> &'static str {
    if flag.contains(CmdFlags::JNT_POS) {
        "cmd.jntPos not properly initialized"
    } else if flag.contains(CmdFlags::CART_POS) {
        "cmd.cartPos not properly initialized"
    } else if flag.contains(CmdFlags::JNT_TRQ) {
        "cmd.addJntTrq not properly initialized"
    } else if flag.contains(CmdFlags::TCP_FT) {
        "cmd.addTcpFT not properly initialized"
    } else if flag.contains(CmdFlags::JNT_STIFF) {
        "cmd.jntStiffness not properly initialized"
    } else if flag.contains(CmdFlags::JNT_DAMP) {
        "cmd.jntDamping not properly initialized"
    } else if flag.contains(CmdFlags::CART_STIFF) {
        "cmd.cartStiffness not properly initialized"
    } else {
        "cmd.cartDamping not properly initialized"
    }
}

impl fmt::Display for KrcMessage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.text())?;
        match *self {
            KrcMessage::CmdFlagsChanged { expected, found } => {
                write!(
                    f,
                    " ({:#06x} at friStart, {:#06x} now)",
                    expected.0, found.0
                )
            }
            KrcMessage::ExcessiveJointSpeed {
                joint,
                speed,
                limit,
            } => write!(
                f,
                " ({}: {speed:.3} rad/s, limit {limit:.3} rad/s)",
                joint_name(joint)
            ),
            KrcMessage::OutsideLimits { joint, position } => {
                write!(f, " ({}: {position} rad)", joint_name(joint))
            }
            KrcMessage::InterpolationError { joint, deviation } => {
                write!(
                    f,
                    " ({} off the setpoint by {deviation} rad)",
                    joint_name(joint)
                )
            }
            KrcMessage::QualityBelowOk { quality } | KrcMessage::StartQuality { quality } => {
                write!(f, " (quality {})", quality.as_str())
            }
            KrcMessage::WrongState { state } => write!(f, " ({})", state.as_str()),
            KrcMessage::InvalidCycle { cycle } => write!(f, " ({cycle:?})"),
            KrcMessage::InvalidStrategy { control } => write!(f, " ({})", control.as_str()),
            KrcMessage::NotInitialized { .. }
            | KrcMessage::PowerOff
            | KrcMessage::StrategyInCommandMode => Ok(()),
        }
    }
}

/// Why the KRC refused a datagram (`docs/protocols/fri.md` §2.7): each is counted in
/// [`DropStats`](super::DropStats) and logged the first time it happens.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum DropCause {
    /// The datagram's length is not a command's.
    WrongSize {
        /// Its length, bytes (a longer one as read, cut to the receive buffer).
        len: usize,
        /// A command's, 376 bytes.
        expected: usize,
    },
    /// The header's datagramId is not a command's.
    WrongId {
        /// The id received.
        found: u16,
        /// A command's, 0x1005.
        expected: u16,
    },
    /// The header's packetSize disagrees with the datagram's length.
    WrongPacketSize {
        /// The header's packetSize, bytes.
        field: u16,
        /// The datagram's length, bytes.
        len: usize,
    },
    /// In command mode, a command answered its measurement after the next was due.
    Late {
        /// The measurement it answered (its reflSeqCount).
        seq: u16,
        /// From that measurement's sending to the command's arrival.
        latency: Duration,
        /// The cycle: the latency an answer may have.
        cycle: Duration,
    },
    /// From an address that is not the remote's.
    Foreign {
        /// The sender.
        from: SocketAddr,
        /// The remote's address (`friSetup`).
        remote: SocketAddr,
    },
    /// From the remote while the interface is OFF.
    WhileOff,
}

impl DropCause {
    /// The KRC-like text, without the values (this project's wording: KUKA's own texts for
    /// these are not public).
    pub fn text(&self) -> &'static str {
        match self {
            DropCause::WrongSize { .. } => "FRI: wrong datagram size",
            DropCause::WrongId { .. } => "FRI: wrong datagram id",
            DropCause::WrongPacketSize { .. } => "FRI: wrong packet size in header",
            DropCause::Late { .. } => "FRI: command too late",
            DropCause::Foreign { .. } => "FRI: datagram from unknown sender",
            DropCause::WhileOff => "FRI: datagram while interface closed",
        }
    }

    /// The counter's name ([`DropStats`](super::DropStats)), for status lines.
    pub fn name(&self) -> &'static str {
        match self {
            DropCause::WrongSize { .. } => "wrong_size",
            DropCause::WrongId { .. } => "wrong_id",
            DropCause::WrongPacketSize { .. } => "wrong_packet_size",
            DropCause::Late { .. } => "late",
            DropCause::Foreign { .. } => "foreign",
            DropCause::WhileOff => "while_off",
        }
    }
}

impl fmt::Display for DropCause {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.text())?;
        match *self {
            DropCause::WrongSize { len, expected } => {
                write!(f, " ({len} bytes, expected {expected})")
            }
            DropCause::WrongId { found, expected } => {
                write!(f, " ({found:#06x}, expected {expected:#06x})")
            }
            DropCause::WrongPacketSize { field, len } => {
                write!(f, " (packetSize {field}, datagram of {len} bytes)")
            }
            DropCause::Late {
                seq,
                latency,
                cycle,
            } => write!(
                f,
                " (answer to measurement {seq} after {:.3} ms, cycle {:.3} ms)",
                latency.as_secs_f64() * 1e3,
                cycle.as_secs_f64() * 1e3
            ),
            DropCause::Foreign { from, remote } => write!(f, " ({from}, expected {remote})"),
            DropCause::WhileOff => Ok(()),
        }?;
        f.write_str(", dropped")
    }
}

/// What happened.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub enum KrcEventKind {
    /// `$FriState` changed.
    State {
        /// Before.
        from: FriState,
        /// After.
        to: FriState,
    },
    /// `$FriQuality` changed.
    Quality {
        /// Before.
        from: FriQuality,
        /// After.
        to: FriQuality,
    },
    /// The drives were switched on or off.
    Power {
        /// On.
        on: bool,
    },
    /// `$stiffness.strategy` changed.
    Control {
        /// Before.
        from: FriControl,
        /// After.
        to: FriControl,
    },
    /// A check failed or a KRL call was refused, in `state`.
    Error {
        /// The KRC's message.
        message: KrcMessage,
        /// The FRI state when it happened (before any fallback).
        state: FriState,
    },
    /// The first datagram refused for `cause` (later ones are only counted).
    Dropped {
        /// Why, with the values of the first.
        cause: DropCause,
    },
}

/// One entry of the KRC's log.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KrcEvent {
    /// When, on the emulator's clock (the `now` of the pump or KRL call; a call without a
    /// time is stamped with the last pump's).
    pub at: MonoTime,
    /// What.
    pub kind: KrcEventKind,
}

impl KrcEvent {
    /// The message when this is an error.
    pub fn message(&self) -> Option<KrcMessage> {
        match self.kind {
            KrcEventKind::Error { message, .. } => Some(message),
            _ => None,
        }
    }

    /// The KRC's text of an error (`None` for the other events).
    pub fn text(&self) -> Option<&'static str> {
        self.message().map(|m| m.text())
    }
}

impl fmt::Display for KrcEvent {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:.3} s: ", self.at.as_secs_f64())?;
        match self.kind {
            KrcEventKind::State { from, to } => {
                write!(f, "state {} -> {}", from.as_str(), to.as_str())
            }
            KrcEventKind::Quality { from, to } => {
                write!(f, "quality {} -> {}", from.as_str(), to.as_str())
            }
            KrcEventKind::Power { on } => write!(f, "drives {}", if on { "on" } else { "off" }),
            KrcEventKind::Control { from, to } => {
                write!(f, "control {} -> {}", from.as_str(), to.as_str())
            }
            KrcEventKind::Error { message, state } => {
                write!(f, "error in {}: {message}", state.as_str())
            }
            KrcEventKind::Dropped { cause } => {
                write!(f, "{cause} (first; further ones counted)")
            }
        }
    }
}

/// The last [`EVENT_LOG_CAPACITY`] events, in order, and the last error; allocated once.
#[derive(Debug)]
pub(super) struct EventLog {
    events: Vec<KrcEvent>,
    last_error: Option<KrcEvent>,
}

impl EventLog {
    pub(super) fn new() -> Self {
        EventLog {
            events: Vec::with_capacity(EVENT_LOG_CAPACITY),
            last_error: None,
        }
    }

    pub(super) fn push(&mut self, event: KrcEvent) {
        if self.events.len() >= EVENT_LOG_CAPACITY {
            // Events are rare (transitions, not cycles): the shift costs nothing that matters
            // and keeps the log one slice without allocating.
            self.events.remove(0);
        }
        if matches!(event.kind, KrcEventKind::Error { .. }) {
            self.last_error = Some(event);
        }
        self.events.push(event);
    }

    pub(super) fn events(&self) -> &[KrcEvent] {
        &self.events
    }

    pub(super) fn last_error(&self) -> Option<&KrcEvent> {
        self.last_error.as_ref()
    }
}

/// An error of the KRC emulator.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum KrcError {
    /// A configuration value cannot be used.
    #[error(transparent)]
    Config(#[from] InvalidConfig),
    /// The UDP socket cannot be bound (port in use, address not local).
    #[error("cannot bind the KRC's FRI socket to {addr}")]
    Bind {
        /// The address asked for.
        addr: SocketAddr,
        /// Why.
        #[source]
        source: io::Error,
    },
    /// The bound socket failed beyond one datagram.
    #[error("the KRC's FRI socket on {addr} failed")]
    Io {
        /// Its address.
        addr: SocketAddr,
        /// Why.
        #[source]
        source: io::Error,
    },
    /// A KRL call was refused; the state is unchanged.
    #[error("{call} refused in {}: {message}", state.as_str())]
    Refused {
        /// The KRL function: `friOpen`, `friStart`, `friStop`, `friClose` or
        /// `$stiffness.strategy`.
        call: &'static str,
        /// The FRI state it was called in.
        state: FriState,
        /// The KRC's message.
        message: KrcMessage,
    },
}

impl KrcError {
    /// The KRC's message of a refused call.
    pub fn message(&self) -> Option<KrcMessage> {
        match self {
            KrcError::Refused { message, .. } => Some(*message),
            _ => None,
        }
    }
}

impl tandem_hal::Error for KrcError {
    fn kind(&self) -> ErrorKind {
        match self {
            KrcError::Config(_) | KrcError::Refused { .. } => ErrorKind::Rejected,
            KrcError::Bind { .. } | KrcError::Io { .. } => ErrorKind::Disconnected,
        }
    }
}
