#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

mod config;
mod events;
mod kinematics;
mod quality;

use core::sync::atomic::{AtomicBool, Ordering};
use core::time::Duration;
use std::collections::VecDeque;
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::AsFd as _;
use tandem_io::DeadlineWait;
use tandem_io::net::{ignorable, would_block};

use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;
use tandem_fri::codec::{
    CMD_DATAGRAM_ID, CMD_SIZE, CmdData, CmdFlags, FriControl, FriDecodeError, FriQuality, FriState,
    Header, IntfState, IntfStatistics, KrlData, LBR_MNJ, MSR_SIZE, MsrData, RobotData, RobotState,
};
use tandem_hal::{ArmLink, Clock, JointArm as _, JointLimits, LinkMode, LinkQuality, MonoTime};

pub use config::{
    KRC_DEFAULT_PORT, KrcEmulatorConfig, MAX_CYCLE, MAX_WINDOW, MIN_CYCLE, MIN_WINDOW, QualityModel,
};
use events::EventLog;
pub use events::{DropCause, EVENT_LOG_CAPACITY, KrcError, KrcEvent, KrcEventKind, KrcMessage};
use quality::{Answer, Arrival, Window};
pub use tandem_io::{CHANGE_LOG_LEN, ChangeLog};
use tandem_sim::SimLwr;
use tandem_sim::SimWorld;

/// Largest datagram read, bytes: anything longer than a command is malformed anyway (and a
/// longer one is cut to this, which still has the wrong size).
const RECV_BUFFER: usize = 2048;

/// Most datagrams read per `pump`, so a flood cannot hold it forever.
const MAX_DATAGRAMS_PER_PUMP: usize = 128;

/// Most commands held back by an injected extra latency; more are dropped (counted).
const MAX_DELAYED: usize = 1024;

/// The longest `pump` may wait in OFF: the arm is stepped at least this often.
const HOUSEKEEPING: Duration = Duration::from_millis(20);

/// Longest wait of [`KrcEmulator::run`] for input, so that `stop` is seen promptly.
const MAX_WAIT: Duration = Duration::from_millis(50);

/// How far a command's jntPos may be from the setpoint at `friStart` and still count as
/// mirrored, rad: f32 rounding of `cmdJntPos + cmdJntPosFriOffset` is ~1e-6 (this project's
/// value; KUKA's is not public).
pub const MIRROR_TOLERANCE: f64 = 1e-4;

/// How far a command's cartPos (position and rotation entries) may be from the Cartesian
/// setpoint at `friStart` in Cartesian impedance, m or 1 (this project's value).
pub const CART_MIRROR_TOLERANCE: f64 = 1e-3;

/// Relative slack on the joint speed limits, so that a remote commanding exactly the limit
/// through f32 positions is not refused for rounding.
const SPEED_SLACK: f64 = 1e-3;

/// `robot.power` with all seven drives on (`docs/protocols/fri.md` §1.5).
pub const POWER_ON: u16 = 0x7F;

/// Drive temperature reported, degrees C.
const DRIVE_TEMPERATURE: f32 = 30.0;

/// Network faults injected on the commands the KRC receives from the remote (after the
/// foreign and malformed ones are set aside), drawn from the emulator's seeded generator.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct NetworkFaults {
    /// Probability that a command is lost, in [0, 1] (values outside act as the nearest).
    pub drop_probability: f64,
    /// The next this many commands are lost (counted down first, before the probability).
    pub drop_next: u32,
    /// Added to every command's arrival: it is handled at the first `pump` at or after its
    /// reading time + this, stamped with that time.
    pub extra_latency: Duration,
}

/// Counters since the emulator was bound.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, serde::Serialize)]
#[non_exhaustive]
pub struct KrcStats {
    /// Measurements sent to the remote.
    pub msr_sent: u64,
    /// Measurements the socket refused to send.
    pub msr_send_errors: u64,
    /// Well-formed commands from the remote handled (after the injected faults).
    pub cmd_received: u64,
    /// Commands that answered a measurement before the next one was due.
    pub cmd_on_time: u64,
    /// Commands that answered a measurement after the next one was due.
    pub cmd_late: u64,
    /// Commands reflecting no measurement still unanswered in the window (duplicates, too
    /// old, never sent); still handled as the newest command.
    pub cmd_stale: u64,
    /// Measurements without an answer before the next one was due.
    pub cmd_missed: u64,
    /// Datagrams the KRC refused, by cause (`docs/protocols/fri.md` §2.7).
    pub drops: DropStats,
    /// Commands lost to the injected faults (or beyond the delayed queue's room).
    pub cmd_dropped: u64,
    /// Falls from command to monitor mode forced by a check or the quality.
    pub fallbacks_to_monitor: u64,
}

/// Datagrams received and refused, by cause (`docs/protocols/fri.md` §2.7); each cause is
/// logged once, the first time ([`KrcEventKind::Dropped`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, serde::Serialize)]
#[non_exhaustive]
pub struct DropStats {
    /// From the remote, of a length other than a command's 376 bytes.
    pub wrong_size: u64,
    /// From the remote, a command's length but a datagramId other than 0x1005.
    pub wrong_id: u64,
    /// From the remote, a command's length and id but a header packetSize other than 376.
    pub wrong_packet_size: u64,
    /// Commands in command mode that answered a measurement after the next one was due: not
    /// executed (the KRC had moved on; they still count in the statistics as late).
    pub late: u64,
    /// From any address but the remote's.
    pub foreign: u64,
    /// From the remote while the interface was OFF.
    pub while_off: u64,
}

impl DropStats {
    /// The datagrams refused by the receive checks (size, id, packetSize).
    pub fn malformed(&self) -> u64 {
        self.wrong_size + self.wrong_id + self.wrong_packet_size
    }

    /// Every datagram refused.
    pub fn total(&self) -> u64 {
        self.malformed() + self.late + self.foreign + self.while_off
    }

    fn count(&mut self, cause: &DropCause) -> u64 {
        let counter = match cause {
            DropCause::WrongSize { .. } => &mut self.wrong_size,
            DropCause::WrongId { .. } => &mut self.wrong_id,
            DropCause::WrongPacketSize { .. } => &mut self.wrong_packet_size,
            DropCause::Late { .. } => &mut self.late,
            DropCause::Foreign { .. } => &mut self.foreign,
            DropCause::WhileOff => &mut self.while_off,
        };
        *counter += 1;
        *counter
    }
}

/// A command held back by an injected latency.
#[derive(Clone, Copy, Debug)]
struct Delayed {
    arrival: Arrival,
    cmd: CmdData,
}

/// A KUKA KR C2 lr with an LWR 4+, as FRI 1.x shows it to a remote on UDP (`docs/protocols/fri.md` §1-§2), moving a [`SimLwr`], so the real FRI remote can be tested without a robot.
///
/// The KRL side is scripted by calling the KRL functions ([`fri_open`](Self::fri_open),
/// [`fri_start`](Self::fri_start), [`fri_stop`](Self::fri_stop),
/// [`fri_close`](Self::fri_close), [`set_control`](Self::set_control) for
/// `$stiffness.strategy`, [`set_power`](Self::set_power) for the drives,
/// [`krl_to_remote`](Self::krl_to_remote) for `$FRI_TO_*`). Time comes from the caller:
/// [`pump`](Self::pump) with a manual clock's time in tests, [`run`](Self::run) in real time.
///
/// # The model
/// - **States** (`docs/protocols/fri.md` §2.3, §2.4): OFF sends nothing and discards what arrives; MON sends
///   a measurement every cycle and reads the commands (statistics, KRL data) without executing
///   them; CMD executes them. `friOpen` OFF -> MON, `friStart` MON -> CMD, `friStop`
///   CMD -> MON, `friClose` any -> OFF.
/// - **Measurements** (1.6): only to `remote`; sendSeqCount +1 each (wrapping), reflSeqCount
///   the last command's sendSeqCount; `intf.timestamp` seconds since `bind` (f32), state,
///   quality, both desired sample times the cycle, `safetyLimits` 0, the statistics of the
///   window; `robot.power` 0x7F or 0, the control mode, no error or warning, drives at 30 C;
///   msrJntPos the arm's true positions; cmdJntPos the KRC's own command (where KRL holds the
///   arm) and cmdJntPosFriOffset the offset FRI accumulated in CMD, their sum the present
///   setpoint (the mirror rule, 2.3); msrCartPos and cmdCartPos the flange frame of the
///   measured positions and of the setpoint by the DH model of 4.1 (cmdCartPosFriOffset 0);
///   msrJntTrq the simulated arm's joint impedance torque; estExtJntTrq, estExtTcpFT,
///   jacobian, massMatrix and gravity are **zeros** (not modelled).
/// - **Commands**: datagrams from other addresses, of the wrong size, id or packetSize, or
///   arriving in OFF are dropped and counted by cause ([`DropStats`], the first of each cause
///   logged, `docs/protocols/fri.md` §2.7); the injected [`NetworkFaults`] apply to the rest.
///   In CMD a command later than its deadline is dropped too. In CMD
///   with the drives on, position and joint impedance move the arm to jntPos (impedance
///   parameters and additional torques are accepted but not modelled); Cartesian impedance
///   holds the arm (no inverse kinematics). In MON, or with the drives off, the arm holds.
/// - **The KRC's checks** in CMD, each an error event with the KRC's text (`docs/protocols/fri.md` §5) and a
///   fallback to MON with the arm held at the last accepted setpoint: cmdFlags other than at
///   `friStart` ("cmdFlags changed during cmd mode"); a flag the control mode needs missing
///   ("cmd.jntPos / cmd.cartPos / cmd.addJntTrq ... not properly initialized"); a jntPos
///   beyond the LWR 4+ position limits or not finite ("commanded joint position outside
///   limits"); a step from the setpoint faster than the arm's velocity limits (LWR 4+ times
///   `arm.velocity_scale`) over the
///   cycles between the two commands' reflSeqCounts ("excessive commanded joint speed").
///   `friStart` refuses, with an event, below quality OK, with the drives off, and when the
///   last command's jntPos is more than [`MIRROR_TOLERANCE`] from the setpoint ("FRI
///   interpolation error"; in Cartesian impedance, a cartPos off the Cartesian setpoint:
///   "cmd.cartPos not properly initialized").
/// - **Quality**: [`QualityModel`] (this project's model), over a span of time. In CMD,
///   below OK falls back to MON ("FRI quality below OK: back to monitor mode").
/// - **Timing**: measurements on the grid of `friOpen` (a late pump skips whole cycles and
///   never shifts the grid); [`run`](Self::run) and [`wait_for_datagram`](Self::wait_for_datagram)
///   wait on absolute deadlines (`docs/protocols/fri.md` §2.5).
/// - **Leaving CMD** keeps the offset; `friClose` folds it into the KRC's own command. Drives
///   switched off brake the arm where it is (the setpoint becomes the measured position).
///
/// Nothing is allocated per datagram or cycle after `bind` (the event log shifts in place).
///
/// ```
/// use core::time::Duration;
/// use tandem_fri::codec::{FriState, MsrData, MSR_SIZE};
/// use tandem_hal::MonoTime;
/// use tandem_krc_emulator::{KrcEmulator, KrcEmulatorConfig};
///
/// let remote = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
/// let mut config = KrcEmulatorConfig::default().ephemeral();
/// config.remote = remote.local_addr().unwrap();
/// let mut krc = KrcEmulator::bind(&config, MonoTime::ZERO).unwrap();
/// let now = MonoTime::from_secs_f64(0.001);
/// krc.fri_open(Duration::from_millis(1), now).unwrap();
/// krc.pump(now).unwrap();
/// let mut buf = [0u8; MSR_SIZE];
/// let (len, _) = remote.recv_from(&mut buf).unwrap();
/// let msr = MsrData::decode(&buf[..len]).unwrap();
/// assert_eq!(msr.intf.state, FriState::Monitor);
/// ```
pub struct KrcEmulator {
    socket: UdpSocket,
    local: SocketAddr,
    remote: SocketAddr,
    world: SimWorld,
    arm: SimLwr,
    limits: JointLimits<7>,
    started: MonoTime,
    /// The last pump's time (or KRL call's, when later).
    now: MonoTime,
    state: FriState,
    quality: FriQuality,
    control: FriControl,
    powered: bool,
    cycle: Duration,
    next_msr: MonoTime,
    send_seq: u16,
    last_cmd: Option<CmdData>,
    krl_to: KrlData,
    krl_from: KrlData,
    /// The KRC's own joint command (cmdJntPos), rad.
    krc_cmd: [f64; 7],
    /// The present setpoint (cmdJntPos + cmdJntPosFriOffset), rad: the arm's target.
    setpoint: [f64; 7],
    /// The cmdFlags at friStart.
    start_flags: CmdFlags,
    /// reflSeqCount of the last command executed (or of the last one at friStart).
    prev_refl: u16,
    window: Window,
    faults: NetworkFaults,
    rng: ChaCha8Rng,
    delayed: VecDeque<Delayed>,
    events: EventLog,
    stats: KrcStats,
    /// When a command with new jntPos arrived.
    command_changes: ChangeLog,
    /// How far (rad, any joint) a jntPos must move from the previous command's to count.
    command_change_threshold: f64,
    recv_buffer: Box<[u8; RECV_BUFFER]>,
    send_buffer: Box<[u8; MSR_SIZE]>,
    /// The socket still had datagrams when the per-pump limit was reached.
    input_backlog: bool,
    /// The last pump that found the socket empty: a datagram read later came after it.
    drained_at: MonoTime,
    /// The wait of `run` and `wait_for_datagram`, created once.
    wait: DeadlineWait,
}

impl core::fmt::Debug for KrcEmulator {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("KrcEmulator")
            .field("local", &self.local)
            .field("remote", &self.remote)
            .field("state", &self.state)
            .field("quality", &self.quality)
            .field("control", &self.control)
            .field("powered", &self.powered)
            .field("cycle", &self.cycle)
            .finish_non_exhaustive()
    }
}

/// The quality the KRC commands at (KUKA's sample remote treats >= OK as good, `docs/protocols/fri.md` §2.5; the header would allow BAD).
fn at_least_ok(q: FriQuality) -> bool {
    q.at_least(FriQuality::Ok)
}

fn link_mode(state: FriState) -> LinkMode {
    match state {
        FriState::Monitor => LinkMode::Monitor,
        FriState::Command => LinkMode::Command,
        _ => LinkMode::Off,
    }
}

fn link_quality(q: FriQuality) -> LinkQuality {
    match q {
        FriQuality::Perfect => LinkQuality::Perfect,
        FriQuality::Ok => LinkQuality::Ok,
        FriQuality::Bad => LinkQuality::Bad,
        _ => LinkQuality::Unacceptable,
    }
}

/// Which receive check a command failed (`docs/protocols/fri.md` §1.6).
fn drop_cause(e: FriDecodeError) -> DropCause {
    match e {
        FriDecodeError::WrongId { found, .. } => DropCause::WrongId {
            found,
            expected: CMD_DATAGRAM_ID,
        },
        FriDecodeError::PacketSizeMismatch { field, len } => {
            DropCause::WrongPacketSize { field, len }
        }
        FriDecodeError::WrongSize { len, .. } => DropCause::WrongSize {
            len,
            expected: CMD_SIZE,
        },
        // The codec's error is non-exhaustive: a check added there is a malformed datagram.
        _ => DropCause::WrongSize {
            len: 0,
            expected: CMD_SIZE,
        },
    }
}

fn joint_mode(control: FriControl) -> bool {
    matches!(control, FriControl::Position | FriControl::JointImpedance)
}

/// The flags a control mode needs, in the order their absence is reported.
const NEEDED_ORDER: [CmdFlags; 8] = [
    CmdFlags::JNT_POS,
    CmdFlags::CART_POS,
    CmdFlags::JNT_TRQ,
    CmdFlags::TCP_FT,
    CmdFlags::JNT_STIFF,
    CmdFlags::JNT_DAMP,
    CmdFlags::CART_STIFF,
    CmdFlags::CART_DAMP,
];

fn to_f32(q: &[f64; 7]) -> [f32; LBR_MNJ] {
    q.map(|v| v as f32)
}

impl KrcEmulator {
    /// Binds the KRC's UDP socket (non-blocking) and boots the controller at `now`: FRI OFF,
    /// drives on, position control, the arm at `config.arm.initial_positions`.
    ///
    /// # Errors
    /// [`KrcError::Config`] naming a bad key, [`KrcError::Bind`].
    pub fn bind(config: &KrcEmulatorConfig, now: MonoTime) -> Result<Self, KrcError> {
        config.validate()?;
        let addr = SocketAddr::new(config.bind, config.port);
        let bind_error = |source| KrcError::Bind { addr, source };
        let socket = UdpSocket::bind(addr).map_err(bind_error)?;
        socket.set_nonblocking(true).map_err(bind_error)?;
        let local = socket.local_addr().map_err(bind_error)?;
        let mut world =
            SimWorld::with_clock(config.seed, tandem_hal::ManualClock::starting_at(now));
        let arm = world
            .add_lwr(&config.arm)
            .map_err(|e| KrcError::Config(e.within("arm")))?;
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        // A stream of its own, apart from the world's noise streams.
        rng.set_stream(u64::MAX);
        let cycle = config.cycle_duration();
        let mut window = Window::new(&config.quality);
        window.reset(cycle, now);
        let wait = DeadlineWait::new().map_err(|source| KrcError::Io {
            addr: local,
            source,
        })?;
        let krc = KrcEmulator {
            socket,
            local,
            remote: config.remote,
            world,
            arm,
            limits: config.arm.limits(),
            started: now,
            now,
            state: FriState::Off,
            quality: FriQuality::Unacceptable,
            control: FriControl::Position,
            powered: true,
            cycle,
            next_msr: now,
            send_seq: 0,
            last_cmd: None,
            krl_to: KrlData::default(),
            krl_from: KrlData::default(),
            krc_cmd: config.arm.initial_positions,
            setpoint: config.arm.initial_positions,
            start_flags: CmdFlags(0),
            prev_refl: 0,
            window,
            faults: NetworkFaults::default(),
            rng,
            delayed: VecDeque::with_capacity(MAX_DELAYED),
            events: EventLog::new(),
            stats: KrcStats::default(),
            command_changes: ChangeLog::new(),
            command_change_threshold: 0.0,
            recv_buffer: Box::new([0; RECV_BUFFER]),
            send_buffer: Box::new([0; MSR_SIZE]),
            input_backlog: false,
            drained_at: now,
            wait,
        };
        krc.sync_arm_link();
        Ok(krc)
    }

    /// The address the KRC's socket is bound to (the ephemeral port resolved): where the
    /// remote sends its commands.
    pub fn local_addr(&self) -> SocketAddr {
        self.local
    }

    /// Where measurements go (`friSetup`); commands are accepted from this address only.
    pub fn set_remote(&mut self, remote: SocketAddr) {
        self.remote = remote;
    }

    /// Where measurements go.
    pub fn remote(&self) -> SocketAddr {
        self.remote
    }

    // ---- the KRL functions (`docs/protocols/fri.md` §2.4) ----

    /// `friOpen(cycle)`: OFF -> MON; a measurement is sent at every `cycle` from `now` on (the
    /// first at the first `pump` at or after `now`), the statistics start afresh.
    ///
    /// # Errors
    /// [`KrcError::Refused`] when not OFF or the cycle is outside [1, 100] ms.
    pub fn fri_open(&mut self, cycle: Duration, now: MonoTime) -> Result<FriState, KrcError> {
        self.advance_to(now);
        if self.state != FriState::Off {
            return Err(self.refuse("friOpen", KrcMessage::WrongState { state: self.state }));
        }
        let ms = cycle.as_secs_f64();
        if !(MIN_CYCLE - 1e-12..=MAX_CYCLE + 1e-12).contains(&ms) {
            return Err(self.refuse("friOpen", KrcMessage::InvalidCycle { cycle }));
        }
        self.cycle = cycle;
        self.window.reset(cycle, now);
        // The measurement grid: every cycle from here on (`docs/protocols/fri.md` §2.5).
        self.next_msr = now;
        self.set_state(FriState::Monitor);
        Ok(self.state)
    }

    /// `friStart()`: MON -> CMD, the commands are executed from the next one on.
    ///
    /// # Errors
    /// [`KrcError::Refused`] (and an error event) when not in MON, with the drives off, below
    /// quality OK, or when the last command does not mirror the setpoint ("FRI interpolation
    /// error"; in Cartesian impedance "cmd.cartPos not properly initialized").
    pub fn fri_start(&mut self, now: MonoTime) -> Result<FriState, KrcError> {
        self.advance_to(now);
        if self.state != FriState::Monitor {
            return Err(self.refuse("friStart", KrcMessage::WrongState { state: self.state }));
        }
        if !self.powered {
            return Err(self.refuse("friStart", KrcMessage::PowerOff));
        }
        if !at_least_ok(self.quality) {
            return Err(self.refuse(
                "friStart",
                KrcMessage::StartQuality {
                    quality: self.quality,
                },
            ));
        }
        let Some(last) = self.last_cmd else {
            return Err(self.refuse(
                "friStart",
                KrcMessage::InterpolationError {
                    joint: 0,
                    deviation: f64::INFINITY,
                },
            ));
        };
        if let Err(message) = self.check_mirrored(&last) {
            return Err(self.refuse("friStart", message));
        }
        self.start_flags = last.cmd.flags;
        self.prev_refl = last.head.refl_seq;
        self.set_state(FriState::Command);
        Ok(self.state)
    }

    /// `friStop()`: CMD -> MON, the arm held at the setpoint; in MON nothing changes.
    ///
    /// # Errors
    /// [`KrcError::Refused`] when OFF.
    pub fn fri_stop(&mut self) -> Result<FriState, KrcError> {
        match self.state {
            FriState::Command => {
                self.set_state(FriState::Monitor);
                Ok(self.state)
            }
            FriState::Monitor => Ok(self.state),
            state => Err(self.refuse("friStop", KrcMessage::WrongState { state })),
        }
    }

    /// `friClose()`: any state -> OFF, no more measurements; the FRI offset becomes the
    /// KRC's own command.
    ///
    /// # Errors
    /// None today (the signature leaves room for the KRC's refusals).
    pub fn fri_close(&mut self) -> Result<FriState, KrcError> {
        if self.state != FriState::Off {
            self.set_state(FriState::Off);
            self.krc_cmd = self.setpoint;
            self.delayed.clear();
            self.window.reset(self.cycle, self.now);
            self.update_quality(FriQuality::Unacceptable);
        }
        Ok(self.state)
    }

    /// `$stiffness.strategy = 10 * control; $stiffness.commit = TRUE` (`docs/protocols/fri.md` §1.4): the
    /// control mode, in OFF or MON only.
    ///
    /// # Errors
    /// [`KrcError::Refused`] in CMD, or for a mode FRI cannot command (`Other`, unknown).
    pub fn set_control(&mut self, control: FriControl) -> Result<(), KrcError> {
        if self.state == FriState::Command {
            return Err(self.refuse("$stiffness.strategy", KrcMessage::StrategyInCommandMode));
        }
        if !matches!(
            control,
            FriControl::Position | FriControl::JointImpedance | FriControl::CartesianImpedance
        ) {
            return Err(self.refuse(
                "$stiffness.strategy",
                KrcMessage::InvalidStrategy { control },
            ));
        }
        if control != self.control {
            self.log(KrcEventKind::Control {
                from: self.control,
                to: control,
            });
            self.control = control;
        }
        Ok(())
    }

    /// Switches the drives on (`robot.power` 0x7F) or off (0; the brakes hold the arm where
    /// it is and commands are not executed, in any state).
    pub fn set_power(&mut self, on: bool) {
        if on == self.powered {
            return;
        }
        self.powered = on;
        self.log(KrcEventKind::Power { on });
        if on {
            // The speed check measures from the last command, not from the power-off.
            if let Some(last) = self.last_cmd {
                self.prev_refl = last.head.refl_seq;
            }
        } else {
            let held = self.arm.true_positions();
            self.set_target(held);
        }
        self.sync_arm_link();
    }

    // ---- the cycle ----

    /// Handles everything pending without blocking: reads every waiting datagram (at most 128)
    /// stamped `now` plus the injected latency, handles the commands due (statistics, KRL
    /// data, execution in CMD), moves the arm to `now`, rates the measurements whose answer
    /// time is over, updates the quality (falling back to MON below OK), and sends the
    /// measurement if one is due (one at most: a late pump skips, it does not burst). A `now`
    /// earlier than the last pump's is taken as the last pump's.
    ///
    /// # Errors
    /// [`KrcError::Io`] when the socket fails beyond one datagram; malformed or foreign input
    /// and refused sends are counted, never errors.
    pub fn pump(&mut self, now: MonoTime) -> Result<(), KrcError> {
        let now = now.max(self.now);
        self.now = now;
        self.input_backlog = self.receive(now)?;
        self.deliver(now);
        self.step_arm(now);
        if self.state != FriState::Off {
            self.stats.cmd_missed += u64::from(self.window.rate_due(now));
            self.window.evaluate(now);
            self.update_quality(self.window.quality());
            if now >= self.next_msr {
                self.send_measurement(now);
            }
        }
        Ok(())
    }

    /// The latest time [`pump`](Self::pump) must run again: the next measurement or delayed
    /// command, at most 20 ms after the last `pump`; the last `pump`'s time itself when it
    /// left datagrams unread.
    pub fn next_deadline(&self) -> MonoTime {
        if self.input_backlog {
            return self.now;
        }
        let mut deadline = self.now + HOUSEKEEPING;
        if self.state != FriState::Off {
            deadline = deadline.min(self.next_msr);
        }
        if let Some(d) = self.delayed.front() {
            deadline = deadline.min(d.arrival.read);
        }
        deadline
    }

    /// Runs in real time on `clock` until `stop` is set: `pump`, then wait for a datagram
    /// until the next deadline (at most 50 ms ahead, to see `stop`), on an absolute deadline
    /// (`tandem_io::DeadlineWait`): a datagram wakes it at once, a late wake shortens the next
    /// wait and never moves the measurement grid.
    ///
    /// # Errors
    /// The first error of [`pump`](Self::pump), or [`KrcError::Io`] when waiting fails.
    pub fn run(&mut self, clock: &dyn Clock, stop: &AtomicBool) -> Result<(), KrcError> {
        self.run_with(clock, stop, |_, _| {})
    }

    /// [`run`](Self::run) with a KRL program: `krl(self, now)` is called after every `pump`,
    /// to call the KRL functions as a KRC script would (for example `friStart` once the
    /// quality is PERFECT, or a handshake on the KRL arrays, `docs/protocols/fri.md` §2.4).
    ///
    /// # Errors
    /// As [`run`](Self::run).
    pub fn run_with(
        &mut self,
        clock: &dyn Clock,
        stop: &AtomicBool,
        mut krl: impl FnMut(&mut KrcEmulator, MonoTime),
    ) -> Result<(), KrcError> {
        while !stop.load(Ordering::Acquire) {
            let now = clock.now();
            self.pump(now)?;
            krl(self, now);
            let deadline = self.next_deadline().min(now + MAX_WAIT);
            self.wait_for_datagram(clock, deadline)?;
        }
        Ok(())
    }

    /// Blocks until a datagram is waiting (it is left for the next `pump`) or `deadline` on
    /// `clock` comes (a passed one only looks), on a timer armed at the absolute deadline and
    /// polled with the socket: the wait of a loop of its own around [`pump`](Self::pump),
    /// where `run` does not fit (a CLI reading KRL calls). Returns at once on a signal.
    ///
    /// # Errors
    /// [`KrcError::Io`] when the timer or the poll fails.
    pub fn wait_for_datagram(
        &mut self,
        clock: &dyn Clock,
        deadline: MonoTime,
    ) -> Result<(), KrcError> {
        let addr = self.local;
        self.wait
            .until(&[self.socket.as_fd()], clock, deadline)
            .map(|_| ())
            .map_err(|source| KrcError::Io { addr, source })
    }

    // ---- what tests and the CLI look at ----

    /// `$FriState`.
    pub fn state(&self) -> FriState {
        self.state
    }

    /// `$FriQuality` (this project's model, [`QualityModel`]).
    pub fn quality(&self) -> FriQuality {
        self.quality
    }

    /// The statistics the next measurement carries (`intf.stat`).
    pub fn statistics(&self) -> IntfStatistics {
        self.window.statistics()
    }

    /// The control mode (`robot.control`).
    pub fn control(&self) -> FriControl {
        self.control
    }

    /// Whether the drives are on.
    pub fn powered(&self) -> bool {
        self.powered
    }

    /// The cycle of the session (of the last `friOpen`; the configured one before).
    pub fn cycle(&self) -> Duration {
        self.cycle
    }

    /// The present joint setpoint, rad: `cmdJntPos + cmdJntPosFriOffset`, the arm's target.
    pub fn setpoint(&self) -> [f64; 7] {
        self.setpoint
    }

    /// The simulated arm: ground truth (`true_positions`).
    pub fn arm(&self) -> &SimLwr {
        &self.arm
    }

    /// `$FRI_TO_REA[]`, `$FRI_TO_INT[]`, `$FRI_TO_BOOL[]`: sent in every measurement.
    pub fn krl_to_remote(&mut self) -> &mut KrlData {
        &mut self.krl_to
    }

    /// `$FRI_FRM_REA[]`, `$FRI_FRM_INT[]`, `$FRI_FRM_BOOL[]` of the last command received.
    pub fn krl_from_remote(&self) -> KrlData {
        self.krl_from
    }

    /// The last command handled (after the injected faults).
    pub fn last_command(&self) -> Option<&CmdData> {
        self.last_cmd.as_ref()
    }

    /// The network faults applied to the commands received, to change at will.
    pub fn faults(&mut self) -> &mut NetworkFaults {
        &mut self.faults
    }

    /// The last [`EVENT_LOG_CAPACITY`] events, oldest first.
    pub fn events(&self) -> &[KrcEvent] {
        self.events.events()
    }

    /// The last error event (kept when the log has moved past it).
    pub fn last_error(&self) -> Option<&KrcEvent> {
        self.events.last_error()
    }

    /// The counters.
    pub fn stats(&self) -> KrcStats {
        self.stats
    }

    /// Only a command whose jntPos moved more than `rad` in some joint from the previous
    /// command's counts in [`command_changes`](Self::command_changes) (default 0: any
    /// difference); a measurement sets it to tell a new target from the last digits of a
    /// converging one.
    pub fn set_command_change_threshold(&mut self, rad: f64) {
        self.command_change_threshold = rad;
    }

    /// The commands whose jntPos differs from the previous command's (the first command
    /// counts; by more than [`set_command_change_threshold`](Self::set_command_change_threshold)
    /// in some joint): the time each arrived, the latest [`CHANGE_LOG_LEN`] kept. A command arrives at
    /// the [`pump`](Self::pump) that reads it (plus [`NetworkFaults::extra_latency`]), in any
    /// state, before the checks. A latency hook: when new joint positions reached the KRC.
    pub fn command_changes(&self) -> &ChangeLog {
        &self.command_changes
    }

    // ---- internals ----

    fn log(&mut self, kind: KrcEventKind) {
        self.events.push(KrcEvent { at: self.now, kind });
    }

    /// Logs a refused KRL call and builds its error.
    fn refuse(&mut self, call: &'static str, message: KrcMessage) -> KrcError {
        self.log(KrcEventKind::Error {
            message,
            state: self.state,
        });
        KrcError::Refused {
            call,
            state: self.state,
            message,
        }
    }

    fn set_state(&mut self, to: FriState) {
        if to != self.state {
            self.log(KrcEventKind::State {
                from: self.state,
                to,
            });
            self.state = to;
            self.sync_arm_link();
        }
    }

    fn update_quality(&mut self, quality: FriQuality) {
        if quality != self.quality {
            self.log(KrcEventKind::Quality {
                from: self.quality,
                to: quality,
            });
            self.quality = quality;
            self.sync_arm_link();
        }
        if self.state == FriState::Command && !at_least_ok(quality) {
            self.fall_back(KrcMessage::QualityBelowOk { quality });
        }
    }

    /// A check failed: the event, and in CMD the fall to MON with the arm held.
    fn fall_back(&mut self, message: KrcMessage) {
        self.log(KrcEventKind::Error {
            message,
            state: self.state,
        });
        if self.state == FriState::Command {
            self.stats.fallbacks_to_monitor += 1;
            self.set_state(FriState::Monitor);
        }
    }

    fn sync_arm_link(&self) {
        self.arm.set_arm_link(ArmLink {
            mode: link_mode(self.state),
            quality: link_quality(self.quality),
            powered: self.powered,
        });
    }

    /// Sets the arm's target (the arm refuses targets outside command mode, so the link is
    /// switched for the call).
    fn set_target(&mut self, q: [f64; 7]) {
        self.setpoint = q;
        self.arm.set_arm_link(ArmLink {
            mode: LinkMode::Command,
            quality: LinkQuality::Perfect,
            powered: true,
        });
        let mut arm = self.arm.clone();
        // The setpoint has passed the limit checks; a refusal would leave the old target.
        let _ = arm.command_positions(q);
        self.sync_arm_link();
    }

    fn step_arm(&mut self, to: MonoTime) {
        if let Some(dt) = to.checked_duration_since(self.world.now())
            && !dt.is_zero()
        {
            self.world.step(dt);
        }
    }

    /// Moves the arm and the emulator's time to `now` for a KRL call.
    fn advance_to(&mut self, now: MonoTime) {
        self.step_arm(now);
        self.now = self.now.max(now);
    }

    /// Reads the waiting datagrams; returns whether some were left unread.
    fn receive(&mut self, now: MonoTime) -> Result<bool, KrcError> {
        let arrival = Arrival {
            read: now,
            earliest: self.drained_at.min(now),
        };
        for _ in 0..MAX_DATAGRAMS_PER_PUMP {
            match self.socket.recv_from(&mut self.recv_buffer[..]) {
                Ok((len, from)) => self.datagram(len, from, arrival),
                Err(e) if would_block(&e) => {
                    self.drained_at = now;
                    return Ok(false);
                }
                Err(e) if ignorable(&e) => {}
                Err(source) => {
                    return Err(KrcError::Io {
                        addr: self.local,
                        source,
                    });
                }
            }
        }
        Ok(true)
    }

    /// A datagram refused: counted by cause, logged the first time of each cause.
    fn drop_datagram(&mut self, cause: DropCause) {
        if self.stats.drops.count(&cause) == 1 {
            self.log(KrcEventKind::Dropped { cause });
        }
    }

    /// One datagram of `len` bytes in the receive buffer (the receive checks,
    /// `docs/protocols/fri.md` §1.6 and §2.7).
    fn datagram(&mut self, len: usize, from: SocketAddr, arrival: Arrival) {
        if from != self.remote {
            self.drop_datagram(DropCause::Foreign {
                from,
                remote: self.remote,
            });
            return;
        }
        if self.state == FriState::Off {
            self.drop_datagram(DropCause::WhileOff);
            return;
        }
        let bytes = self.recv_buffer.get(..len).unwrap_or(&[]);
        let cmd = match CmdData::decode(bytes) {
            Ok(cmd) => cmd,
            Err(e) => {
                self.drop_datagram(drop_cause(e));
                return;
            }
        };
        let now = arrival.read;
        let faults = self.faults;
        if faults.drop_next > 0 {
            self.faults.drop_next -= 1;
            self.stats.cmd_dropped += 1;
            return;
        }
        if faults.drop_probability > 0.0 && self.rng.random::<f64>() < faults.drop_probability {
            self.stats.cmd_dropped += 1;
            return;
        }
        if self.delayed.len() >= MAX_DELAYED {
            self.stats.cmd_dropped += 1;
            return;
        }
        self.delayed.push_back(Delayed {
            arrival: Arrival {
                read: now.saturating_add(faults.extra_latency),
                earliest: arrival.earliest.saturating_add(faults.extra_latency),
            },
            cmd,
        });
    }

    /// Handles the commands whose (delayed) arrival is at or before `now`, in order.
    fn deliver(&mut self, now: MonoTime) {
        while let Some(d) = self.delayed.front().copied() {
            if d.arrival.read > now {
                break;
            }
            self.delayed.pop_front();
            self.command(&d.cmd, d.arrival);
        }
    }

    /// One command arrived.
    fn command(&mut self, cmd: &CmdData, arrival: Arrival) {
        let at = arrival.read;
        self.stats.cmd_received += 1;
        let (answer, latency) = self.window.answer(cmd.head.refl_seq, arrival);
        match answer {
            Answer::OnTime => self.stats.cmd_on_time += 1,
            Answer::Late => self.stats.cmd_late += 1,
            Answer::Stale => self.stats.cmd_stale += 1,
        }
        if answer == Answer::Late && self.state == FriState::Command {
            // Command mode needs real-time answers (`docs/protocols/fri.md` §2.2): the KRC
            // has moved on to the next measurement and does not execute an old one.
            self.drop_datagram(DropCause::Late {
                seq: cmd.head.refl_seq,
                latency: latency.unwrap_or_default(),
                cycle: self.cycle,
            });
            return;
        }
        self.krl_from = cmd.krl;
        let threshold = self.command_change_threshold;
        let moved = |last: &CmdData| {
            last.cmd
                .jnt_pos
                .iter()
                .zip(cmd.cmd.jnt_pos.iter())
                .any(|(a, b)| {
                    let step = f64::from(*b - *a).abs();
                    a != b && (step > threshold || step.is_nan())
                })
        };
        if self.last_cmd.as_ref().is_none_or(moved) {
            self.command_changes.record(at);
        }
        self.last_cmd = Some(*cmd);
        if self.state == FriState::Command && self.powered {
            self.step_arm(at);
            match self.check(cmd) {
                Ok(Some(target)) => self.set_target(target),
                Ok(None) => {}
                Err(message) => {
                    self.fall_back(message);
                    return;
                }
            }
            self.prev_refl = cmd.head.refl_seq;
        }
    }

    /// The KRC's checks of a command in CMD (`docs/protocols/fri.md` §5); the new joint target in the
    /// joint modes.
    fn check(&self, cmd: &CmdData) -> Result<Option<[f64; 7]>, KrcMessage> {
        let flags = cmd.cmd.flags;
        if flags != self.start_flags {
            return Err(KrcMessage::CmdFlagsChanged {
                expected: self.start_flags,
                found: flags,
            });
        }
        let needed = CmdFlags::for_control(self.control);
        if let Some(&flag) = NEEDED_ORDER
            .iter()
            .find(|&&f| needed.contains(f) && !flags.contains(f))
        {
            return Err(KrcMessage::NotInitialized { flag });
        }
        if !joint_mode(self.control) {
            return Ok(None);
        }
        let target = cmd.cmd.jnt_pos.map(f64::from);
        for (joint, &position) in target.iter().enumerate() {
            let (min, max) = self.limits.bounds(joint);
            if !(position.is_finite() && (min..=max).contains(&position)) {
                return Err(KrcMessage::OutsideLimits { joint, position });
            }
        }
        let cycles = cmd.head.refl_seq.wrapping_sub(self.prev_refl).max(1);
        let dt = self.cycle.as_secs_f64() * f64::from(cycles);
        for (joint, (&q, &from)) in target.iter().zip(self.setpoint.iter()).enumerate() {
            let speed = (q - from).abs() / dt;
            let limit = self.limits.max_velocity.get(joint).copied().unwrap_or(0.0);
            if speed > limit * (1.0 + SPEED_SLACK) {
                return Err(KrcMessage::ExcessiveJointSpeed {
                    joint,
                    speed,
                    limit,
                });
            }
        }
        Ok(Some(target))
    }

    /// friStart's check that the remote mirrors the setpoint (`docs/protocols/fri.md` §2.3).
    fn check_mirrored(&self, last: &CmdData) -> Result<(), KrcMessage> {
        if self.control == FriControl::CartesianImpedance {
            if last.cmd.flags.contains(CmdFlags::CART_POS) {
                let frame = kinematics::flange_frame(&self.setpoint);
                let off = last.cmd.cart_pos.iter().zip(frame.iter()).any(|(a, b)| {
                    let d = f64::from(*a - *b).abs();
                    d.is_nan() || d > CART_MIRROR_TOLERANCE
                });
                if off {
                    return Err(KrcMessage::NotInitialized {
                        flag: CmdFlags::CART_POS,
                    });
                }
            }
            return Ok(());
        }
        let mut worst = (0, 0.0);
        for (joint, (&q, &s)) in last
            .cmd
            .jnt_pos
            .iter()
            .zip(self.setpoint.iter())
            .enumerate()
        {
            let deviation = (f64::from(q) - s).abs();
            let deviation = if deviation.is_nan() {
                f64::INFINITY
            } else {
                deviation
            };
            if deviation > worst.1 {
                worst = (joint, deviation);
            }
        }
        if worst.1 > MIRROR_TOLERANCE {
            return Err(KrcMessage::InterpolationError {
                joint: worst.0,
                deviation: worst.1,
            });
        }
        Ok(())
    }

    fn send_measurement(&mut self, now: MonoTime) {
        self.send_seq = self.send_seq.wrapping_add(1);
        // On the grid of `friOpen` (`docs/protocols/fri.md` §2.5): a late pump skips the
        // whole cycles it missed, it neither bursts nor shifts the grid.
        let mut next = self.next_msr + self.cycle;
        if next <= now {
            let cycle_ns = self.cycle.as_nanos().max(1);
            let behind = now.saturating_duration_since(next).as_nanos() / cycle_ns + 1;
            let skip = u64::try_from(behind.saturating_mul(cycle_ns)).unwrap_or(u64::MAX);
            next = next.saturating_add(Duration::from_nanos(skip));
        }
        self.next_msr = next;
        let msr = self.measurement(now);
        msr.encode(&mut self.send_buffer);
        match self.socket.send_to(&self.send_buffer[..], self.remote) {
            Ok(_) => self.stats.msr_sent += 1,
            Err(_) => self.stats.msr_send_errors += 1,
        }
        // Rated whether or not the socket took it: the KRC sent it.
        self.stats.cmd_missed += u64::from(self.window.sent(self.send_seq, now, next));
    }

    fn measurement(&mut self, now: MonoTime) -> MsrData {
        let refl = self.last_cmd.map_or(0, |c| c.head.send_seq);
        let mut arm = self.arm.clone();
        let torque = arm.state().map(|s| s.torque).unwrap_or([0.0; 7]);
        let measured = self.arm.true_positions();
        let mut offset = [0.0f32; 7];
        for ((o, &s), &k) in offset
            .iter_mut()
            .zip(self.setpoint.iter())
            .zip(self.krc_cmd.iter())
        {
            *o = (s - k) as f32;
        }
        let cycle = self.cycle.as_secs_f64() as f32;
        MsrData {
            head: Header::msr(self.send_seq, refl),
            krl: self.krl_to,
            intf: IntfState {
                timestamp: now.saturating_duration_since(self.started).as_secs_f64() as f32,
                state: self.state,
                quality: self.quality,
                desired_msr_sample_time: cycle,
                desired_cmd_sample_time: cycle,
                safety_limits: 0.0,
                stat: self.window.statistics(),
            },
            robot: RobotState {
                power: if self.powered { POWER_ON } else { 0 },
                control: self.control,
                error: 0,
                warning: 0,
                temperature: [DRIVE_TEMPERATURE; 7],
            },
            data: RobotData {
                msr_jnt_pos: to_f32(&measured),
                msr_cart_pos: kinematics::flange_frame(&measured),
                cmd_jnt_pos: to_f32(&self.krc_cmd),
                cmd_jnt_pos_fri_offset: offset,
                cmd_cart_pos: kinematics::flange_frame(&self.setpoint),
                cmd_cart_pos_fri_offset: [0.0; 12],
                msr_jnt_trq: to_f32(&torque),
                est_ext_jnt_trq: [0.0; 7],
                est_ext_tcp_ft: [0.0; 6],
                jacobian: [0.0; 42],
                mass_matrix: [0.0; 49],
                gravity: [0.0; 7],
            },
        }
    }
}
