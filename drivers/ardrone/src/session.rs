//! The protocol session, without I/O: everything the driver decides, fed with navdata bytes
//! and the time, producing AT datagrams. [`ArDrone`](crate::ArDrone) adds the sockets.
//!
//! What it does, by spec section (`docs/protocols/ardrone.md`):
//! - 2.1: one datagram every `command_period` (30 ms), sequence numbers from 1, +1 per command,
//!   back to 1 after a reconnect; REF and PCMD in every datagram, whatever the teleoperation
//!   loop does (2.7: on its silence, hover).
//! - 2.3: take-off and landing by the level of REF bit 9; the emergency toggle on bit 8, held
//!   until navdata bit 31 shows the new state, then dropped.
//! - 2.5, 2.6: configuration one key at a time: `[CONFIG_IDS +] CONFIG`, wait for the ACK bit
//!   (6), `CTRL 5` until it clears; the multiconfiguration ids for the keys that need them.
//! - 2.7: `COMWDG` when navdata shows the watchdog bit (30), and the navdata sequence tracking
//!   reset then.
//! - 3.1: the wake-up until navdata flows; `general:navdata_demo` out of bootstrap; packets
//!   accepted only with a sequence above the last; silence beyond `stale_after` is a lost
//!   link, and the whole handshake starts again.

use std::collections::VecDeque;

use core::time::Duration;

use serde::Serialize;
use tandem_hal::types::wrap_angle;
use tandem_hal::{
    CameraLimits, DroneState, DroneVelocity, FlightState, Isometry3, MonoTime, Vector3,
};

use crate::at::{AtCommand, Datagram, PcmdFlags, control_mode};
use crate::config::{ArDroneConfig, GRAVITY};
use crate::error::ArDroneError;
use crate::navdata::{self, ControlState, DroneStateFlags, Navdata, NavdataError};

/// How long the emergency bit is held waiting for navdata to confirm the toggle, before it is
/// dropped for one tick and raised again (a new edge).
const EMERGENCY_HOLD: Duration = Duration::from_secs(1);
/// The longest navdata interval the dead reckoning integrates over, s (a longer gap is a lost
/// link, not motion to extrapolate).
const MAX_INTEGRATION_STEP: f64 = 0.2;
/// Time constant of the yaw-rate estimate's low-pass filter, s.
const YAW_RATE_FILTER: f64 = 0.1;
/// The hover PCMD: flag bit 0 clear, every argument 0 (`docs/protocols/ardrone.md` §2.4).
const HOVER: AtCommand<'static> = AtCommand::Pcmd {
    flags: PcmdFlags::HOVER,
    roll: 0.0,
    pitch: 0.0,
    gaz: 0.0,
    yaw: 0.0,
};

/// Where the link is in its life (`docs/protocols/ardrone.md` §3.1).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LinkPhase {
    /// No navdata (yet, or any more): sending the wake-up.
    #[default]
    Connecting,
    /// Navdata flows; the start-up configuration is being sent.
    Configuring,
    /// Navdata flows and the start-up configuration is done.
    Ready,
}

impl LinkPhase {
    /// A short name, as the CLI prints it.
    pub const fn as_str(self) -> &'static str {
        match self {
            LinkPhase::Connecting => "connecting",
            LinkPhase::Configuring => "configuring",
            LinkPhase::Ready => "ready",
        }
    }
}

/// What the link has done so far; counters since the driver started.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[non_exhaustive]
pub struct LinkStats {
    /// Navdata packets accepted.
    pub navdata_accepted: u64,
    /// Navdata packets dropped for a sequence number not above the last one.
    pub navdata_stale: u64,
    /// Navdata packets dropped as malformed (bad header, checksum, option sizes, or a demo
    /// value not finite or beyond physics, [`navdata::check_physics`]).
    pub navdata_malformed: u64,
    /// Datagrams dropped because they came from another address than the drone's navdata port.
    pub navdata_foreign: u64,
    /// Bootstrap packets among the accepted (state bit 11).
    pub bootstrap_packets: u64,
    /// AT datagrams sent.
    pub at_datagrams: u64,
    /// AT commands sent.
    pub at_commands: u64,
    /// Datagrams the operating system refused to send.
    pub send_errors: u64,
    /// Navdata wake-ups sent.
    pub wakeups: u64,
    /// Times the link was lost and the handshake started again.
    pub reconnects: u64,
    /// Configuration keys acknowledged by the drone.
    pub configs_acked: u64,
    /// Configuration keys given up after `config_attempts` without an ACK.
    pub configs_failed: u64,
    /// `AT*COMWDG` sent (navdata showed the communication watchdog bit).
    pub comwdg_sent: u64,
    /// PCMDs replaced by a hover because they failed the encoder's check (a value not
    /// finite); the drone is never left on its previous command (§2.7).
    pub pcmd_replaced: u64,
}

/// One configuration key on its way to the drone.
#[derive(Clone, Debug, PartialEq, Eq)]
struct ConfigItem {
    key: String,
    value: String,
    with_ids: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum ConfigStep {
    Idle,
    AwaitingAck { sent_at: MonoTime, attempts: u8 },
    Clearing,
}

/// An emergency toggle in progress: `goal` is the emergency state wanted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct EmergencyToggle {
    goal: bool,
    raised_at: Option<MonoTime>,
}

/// The state estimate built from navdata.
#[derive(Clone, Copy, Debug, Default)]
struct Estimate {
    stamp: Option<MonoTime>,
    /// The drone's heading at the first navdata: `odom`'s X axis, rad (tandem's sign).
    yaw_offset: Option<f64>,
    position: Vector3<f64>,
    yaw: f64,
    velocity: Vector3<f64>,
    yaw_rate: f64,
}

/// The keys that belong to a session, profile or application (`docs/protocols/ardrone.md` §2.6): the drone
/// ignores them unless `AT*CONFIG_IDS` precedes the `AT*CONFIG`.
pub fn needs_config_ids(key: &str) -> bool {
    const KEYED: [&str; 9] = [
        "control:euler_angle_max",
        "control:control_vz_max",
        "control:control_yaw",
        "control:outdoor",
        "control:flight_without_shell",
        "general:navdata_options",
        "custom:session_id",
        "custom:profile_id",
        "custom:application_id",
    ];
    KEYED.contains(&key)
        || ["video:", "leds:", "detect:", "userbox:"]
            .iter()
            .any(|section| key.starts_with(section))
}

fn seconds(d: Duration) -> f64 {
    d.as_secs_f64()
}

fn bool_value(on: bool) -> &'static str {
    if on { "TRUE" } else { "FALSE" }
}

/// The AR.Drone's major control state as a tandem flight state (`docs/protocols/ardrone.md` §3.5); the
/// emergency bit (31) wins over it.
pub fn flight_state(flags: DroneStateFlags, control: ControlState) -> FlightState {
    if flags.contains(DroneStateFlags::EMERGENCY) {
        return FlightState::Emergency;
    }
    match control {
        ControlState::Landed => FlightState::Landed,
        ControlState::TakingOff => FlightState::TakingOff,
        ControlState::Hovering => FlightState::Hovering,
        ControlState::Flying | ControlState::GotoFix | ControlState::Looping => FlightState::Flying,
        ControlState::Landing => FlightState::Landing,
        _ => FlightState::Init,
    }
}

/// The protocol session of one drone (see the module documentation).
#[derive(Debug)]
pub struct Session {
    config: ArDroneConfig,
    limits: CameraLimits,
    camera_mount: Isometry3<f64>,
    period: Duration,
    stale_after: Duration,
    started: MonoTime,

    next_seq: u32,
    next_tick: MonoTime,
    last_tick: Option<MonoTime>,
    last_poll: Option<MonoTime>,

    phase: LinkPhase,
    last_navdata: Option<MonoTime>,
    last_navdata_seq: u32,
    next_wakeup: MonoTime,
    latest: Option<Navdata>,
    flags: DroneStateFlags,
    comwdg_due: bool,

    queue: VecDeque<ConfigItem>,
    startup_left: usize,
    step: ConfigStep,
    dump_requested: bool,
    last_failed_config: Option<String>,

    flight: FlightState,
    want_airborne: bool,
    left_ground: bool,
    emergency: Option<EmergencyToggle>,
    emergency_bit: bool,
    command: DroneVelocity,
    command_at: MonoTime,
    integral: [f64; 2],

    estimate: Estimate,
    stats: LinkStats,
}

impl Session {
    /// A session starting at `now`, connecting.
    ///
    /// # Errors
    /// [`ArDroneError::Config`] naming the first bad key.
    pub fn new(config: &ArDroneConfig, now: MonoTime) -> Result<Self, ArDroneError> {
        config.validate()?;
        let mut session = Session {
            config: config.clone(),
            limits: config.limits(),
            camera_mount: config.camera_mount(),
            period: ArDroneConfig::seconds(config.command_period),
            stale_after: ArDroneConfig::seconds(config.stale_after),
            started: now,
            next_seq: 1,
            next_tick: now,
            last_tick: None,
            last_poll: None,
            phase: LinkPhase::Connecting,
            last_navdata: None,
            last_navdata_seq: 0,
            next_wakeup: now,
            latest: None,
            flags: DroneStateFlags::default(),
            comwdg_due: false,
            queue: VecDeque::new(),
            startup_left: 0,
            step: ConfigStep::Idle,
            dump_requested: false,
            last_failed_config: None,
            flight: FlightState::Init,
            want_airborne: false,
            left_ground: false,
            emergency: None,
            emergency_bit: false,
            command: DroneVelocity::ZERO,
            command_at: now,
            integral: [0.0; 2],
            estimate: Estimate::default(),
            stats: LinkStats::default(),
        };
        session.queue_startup();
        Ok(session)
    }

    /// The configuration the session was made with.
    pub fn config(&self) -> &ArDroneConfig {
        &self.config
    }

    /// The start-up configuration (`docs/protocols/ardrone.md` §2.6, §3.1), in front of anything queued: the
    /// navdata mode first (it ends bootstrap), the altitude limit, the multiconfiguration ids
    /// (session first, as the SDK does), then the control limits the PCMD scaling relies on.
    fn queue_startup(&mut self) {
        let c = &self.config;
        let multiconfig = c.multiconfig;
        let mut items = vec![
            (
                "general:navdata_demo",
                bool_value(c.navdata_demo).to_string(),
            ),
            (
                "control:altitude_max",
                format!("{}", (c.altitude_max * 1000.0).round() as i64),
            ),
        ];
        if multiconfig {
            items.push(("custom:session_id", c.session_id.clone()));
            items.push(("custom:profile_id", c.profile_id.clone()));
            items.push(("custom:application_id", c.application_id.clone()));
        }
        items.extend([
            ("control:euler_angle_max", format!("{}", c.euler_angle_max)),
            (
                "control:control_vz_max",
                format!("{}", (c.control_vz_max * 1000.0).round() as i64),
            ),
            ("control:control_yaw", format!("{}", c.control_yaw)),
            ("control:outdoor", bool_value(c.outdoor).to_string()),
        ]);
        // Drop what is left of an earlier start-up; keep what the user queued.
        for _ in 0..self.startup_left {
            self.queue.pop_front();
        }
        self.startup_left = items.len();
        for (key, value) in items.into_iter().rev() {
            self.queue.push_front(ConfigItem {
                key: key.to_string(),
                value,
                with_ids: multiconfig && needs_config_ids(key),
            });
        }
        self.step = ConfigStep::Idle;
    }

    /// Queues a configuration key for the drone (sent after the start-up keys, one at a
    /// time, with multiconfiguration ids where the key needs them).
    ///
    /// # Errors
    /// [`ArDroneError::BadConfigValue`] when the AT syntax cannot carry the key or value, or
    /// the key has no `section:` part.
    pub fn queue_config(&mut self, key: &str, value: &str) -> Result<(), ArDroneError> {
        let bad = |reason| ArDroneError::BadConfigValue {
            key: key.to_string(),
            value: value.to_string(),
            reason,
        };
        if !key.contains(':') {
            return Err(bad("the key must be `section:name`"));
        }
        let unsafe_char = |s: &str| s.bytes().any(|b| matches!(b, b'"' | b'\r' | b'\n'));
        if unsafe_char(key) || unsafe_char(value) {
            return Err(bad("it holds a double quote, CR or LF"));
        }
        self.queue.push_back(ConfigItem {
            key: key.to_string(),
            value: value.to_string(),
            with_ids: self.config.multiconfig && needs_config_ids(key),
        });
        Ok(())
    }

    /// Configuration keys not yet acknowledged (start-up keys included).
    pub fn pending_configs(&self) -> usize {
        self.queue.len()
    }

    /// The last key given up without an ACK, if any.
    pub fn last_failed_config(&self) -> Option<&str> {
        self.last_failed_config.as_deref()
    }

    /// Asks for the configuration dump on the control port (`AT*CTRL=..,4,0`), sent once no
    /// configuration is waiting for its ACK (`docs/protocols/ardrone.md` §4).
    pub fn request_config_dump(&mut self) {
        self.dump_requested = true;
    }

    /// Whether a requested configuration dump is still to be sent.
    pub fn config_dump_pending(&self) -> bool {
        self.dump_requested
    }

    /// Where the link is.
    pub fn phase(&self) -> LinkPhase {
        self.phase
    }

    /// The counters.
    pub fn stats(&self) -> LinkStats {
        self.stats
    }

    /// Counts a datagram dropped by the transport for its source address.
    pub fn count_foreign(&mut self) {
        self.stats.navdata_foreign += 1;
    }

    /// Counts a datagram the transport failed to send.
    pub fn count_send_error(&mut self) {
        self.stats.send_errors += 1;
    }

    /// The newest accepted navdata packet.
    pub fn navdata(&self) -> Option<&Navdata> {
        self.latest.as_ref()
    }

    /// The drone's state bits from the newest accepted navdata.
    pub fn state_flags(&self) -> DroneStateFlags {
        self.flags
    }

    /// The flight state from the newest accepted navdata.
    pub fn flight(&self) -> FlightState {
        self.flight
    }

    /// The command limits.
    pub fn limits(&self) -> CameraLimits {
        self.limits
    }

    /// Time since the newest accepted navdata, or `None` before the first.
    pub fn navdata_age(&self, now: MonoTime) -> Option<Duration> {
        self.last_navdata.map(|t| now.saturating_duration_since(t))
    }

    fn is_fresh(&self, now: MonoTime) -> bool {
        self.navdata_age(now)
            .is_some_and(|age| age <= self.stale_after)
    }

    fn link_error(&self, now: MonoTime) -> Option<ArDroneError> {
        match self.navdata_age(now) {
            None => Some(ArDroneError::NotConnected {
                address: core::net::SocketAddr::new(self.config.address, self.config.navdata_port),
                waited: now.saturating_duration_since(self.started),
            }),
            Some(silent) if silent > self.stale_after => Some(ArDroneError::Stale {
                silent,
                limit: self.stale_after,
            }),
            Some(_) => None,
        }
    }

    /// When [`poll_transmit`](Session::poll_transmit) or [`poll_wakeup`](Session::poll_wakeup)
    /// next has something to do.
    pub fn next_deadline(&self) -> MonoTime {
        if self.phase == LinkPhase::Connecting {
            self.next_tick.min(self.next_wakeup)
        } else {
            self.next_tick
        }
    }

    /// Checks the link at the start of a round of I/O, and returns whether it has just been
    /// declared lost. It is lost when navdata has been silent beyond `stale_after`, or when
    /// the caller itself has not been here for that long (a stalled process): then the navdata
    /// waiting in the socket is older than it looks, and the caller should discard it rather
    /// than hand it to [`handle_navdata`](Session::handle_navdata) as fresh.
    pub fn poll_link(&mut self, now: MonoTime) -> bool {
        let stalled = self
            .last_poll
            .is_some_and(|t| now.saturating_duration_since(t) > self.stale_after);
        self.last_poll = Some(now);
        if stalled {
            self.lose_link(now);
            return true;
        }
        let was = self.phase;
        self.check_link(now);
        was != LinkPhase::Connecting && self.phase == LinkPhase::Connecting
    }

    /// Whether a navdata wake-up (`docs/protocols/ardrone.md` §3.1) is to be sent now.
    pub fn poll_wakeup(&mut self, now: MonoTime) -> bool {
        self.check_link(now);
        if self.phase != LinkPhase::Connecting || now < self.next_wakeup {
            return false;
        }
        self.next_wakeup = now + ArDroneConfig::seconds(self.config.wakeup_period);
        self.stats.wakeups += 1;
        true
    }

    /// Detects a lost link: navdata silent beyond `stale_after` starts the handshake
    /// again (sequence back to 1, navdata tracking reset, start-up configuration again).
    fn check_link(&mut self, now: MonoTime) {
        if self.phase != LinkPhase::Connecting && !self.is_fresh(now) {
            self.lose_link(now);
        }
    }

    fn lose_link(&mut self, now: MonoTime) {
        if self.phase != LinkPhase::Connecting {
            self.stats.reconnects += 1;
        }
        self.phase = LinkPhase::Connecting;
        self.next_seq = 1;
        self.last_navdata_seq = 0;
        self.next_wakeup = now;
        self.comwdg_due = false;
        // The drone may have been restarted, moved or replaced meanwhile: dead reckoning
        // across the gap would be a guess, so odom starts again at the next navdata.
        self.estimate = Estimate::default();
        self.integral = [0.0; 2];
        self.queue_startup();
    }

    /// Takes one navdata datagram (already checked to come from the drone) received at `now`.
    /// Returns whether it was accepted (a stale sequence number is not).
    ///
    /// # Errors
    /// The packet's [`NavdataError`]; it is counted and changes nothing else.
    pub fn handle_navdata(&mut self, packet: &[u8], now: MonoTime) -> Result<bool, NavdataError> {
        // A value beyond physics is as malformed as a bad checksum: the estimate never sees it.
        let navdata =
            match navdata::decode(packet).and_then(|n| navdata::check_physics(&n).map(|()| n)) {
                Ok(navdata) => navdata,
                Err(error) => {
                    self.stats.navdata_malformed += 1;
                    return Err(error);
                }
            };
        let watchdog = navdata.state.contains(DroneStateFlags::COM_WATCHDOG);
        // Section 2.7 / 3.1: with the watchdog bit the drone restarts its numbering; the SDK
        // resets its tracking then, and answers with COMWDG.
        if watchdog {
            self.last_navdata_seq = 0;
            self.comwdg_due = true;
        }
        if navdata.sequence <= self.last_navdata_seq {
            self.stats.navdata_stale += 1;
            return Ok(false);
        }
        self.last_navdata_seq = navdata.sequence;
        self.stats.navdata_accepted += 1;
        let bootstrap = navdata.state.contains(DroneStateFlags::NAVDATA_BOOTSTRAP);
        if bootstrap {
            self.stats.bootstrap_packets += 1;
            if self.phase == LinkPhase::Ready {
                // The drone went back to bootstrap (it was restarted): configure it again.
                self.queue_startup();
            }
        }
        if self.phase == LinkPhase::Connecting {
            self.phase = LinkPhase::Configuring;
        }
        self.flags = navdata.state;
        if let Some(demo) = navdata.demo {
            self.flight = flight_state(navdata.state, demo.control_state);
            self.update_estimate(&demo, now);
        } else if navdata.state.contains(DroneStateFlags::EMERGENCY) {
            self.flight = FlightState::Emergency;
        }
        self.track_flight();
        self.last_navdata = Some(now);
        self.latest = Some(navdata);
        Ok(true)
    }

    /// Keeps the take-off request honest: a drone that came down by itself (low battery, lost
    /// link, emergency) is not sent up again by a REF bit 9 still held from before.
    fn track_flight(&mut self) {
        match self.flight {
            FlightState::TakingOff
            | FlightState::Hovering
            | FlightState::Flying
            | FlightState::Landing
                if self.want_airborne =>
            {
                self.left_ground = true;
            }
            FlightState::Landed if self.left_ground => {
                self.want_airborne = false;
                self.left_ground = false;
            }
            FlightState::Emergency => {
                self.want_airborne = false;
                self.left_ground = false;
            }
            _ => {}
        }
    }

    /// Dead reckoning on the demo option (conventions: body x forward, y right, z down;
    /// psi clockwise; tandem's heading frame is x forward, y left, z up, yaw
    /// counter-clockwise).
    fn update_estimate(&mut self, demo: &navdata::Demo, now: MonoTime) {
        let e = &mut self.estimate;
        let drone_yaw = -f64::from(demo.psi_mdeg).to_radians() / 1000.0;
        let offset = *e.yaw_offset.get_or_insert(drone_yaw);
        let yaw = wrap_angle(drone_yaw - offset);
        let velocity = Vector3::new(
            f64::from(demo.vx_mm_s),
            -f64::from(demo.vy_mm_s),
            -f64::from(demo.vz_mm_s),
        ) / 1000.0;
        let dt = e
            .stamp
            .map_or(0.0, |t| seconds(now.saturating_duration_since(t)))
            .min(MAX_INTEGRATION_STEP);
        if dt > 0.0 {
            let turn = wrap_angle(yaw - e.yaw);
            let rate = turn / dt;
            e.yaw_rate += (rate - e.yaw_rate) * dt / (YAW_RATE_FILTER + dt);
            if self.flight.is_airborne()
                || matches!(self.flight, FlightState::TakingOff | FlightState::Landing)
            {
                // The midpoint heading keeps a turning drone's track on its arc.
                let (s, c) = (e.yaw + 0.5 * turn).sin_cos();
                e.position.x += (c * velocity.x - s * velocity.y) * dt;
                e.position.y += (s * velocity.x + c * velocity.y) * dt;
            }
        }
        e.position.z = f64::from(demo.altitude_mm.max(0)) / 1000.0;
        e.yaw = yaw;
        e.velocity = if self.flight.is_airborne() {
            velocity
        } else {
            Vector3::zeros()
        };
        e.stamp = Some(now);
    }

    /// The state, as [`FlyingCamera::state`](tandem_hal::FlyingCamera::state) reports it.
    ///
    /// # Errors
    /// [`ArDroneError::NotConnected`] before the first navdata, [`ArDroneError::Stale`] when it
    /// stopped.
    pub fn state(&self, now: MonoTime) -> Result<DroneState, ArDroneError> {
        if let Some(error) = self.link_error(now) {
            return Err(error);
        }
        let e = &self.estimate;
        let demo = self.latest.as_ref().and_then(|n| n.demo);
        let battery = demo.map_or(0.0, |d| f64::from(d.battery_percent.min(100)) / 100.0);
        Ok(DroneState {
            stamp: self.last_navdata.unwrap_or(now),
            flight: self.flight,
            battery,
            battery_low: self.flags.contains(DroneStateFlags::VBAT_LOW),
            pose: Isometry3::new(e.position, Vector3::z() * e.yaw),
            velocity: e.velocity,
            yaw_rate: e.yaw_rate,
            camera_mount: self.camera_mount,
        })
    }

    fn refuse(&self, command: &'static str, reason: &'static str) -> ArDroneError {
        ArDroneError::NotReady {
            command,
            state: self.flight,
            reason,
        }
    }

    /// Requests take-off (REF bit 9 from the next datagram on).
    ///
    /// # Errors
    /// The link errors of [`state`](Session::state); `NotReady` unless landed, or with the
    /// battery too low.
    pub fn takeoff(&mut self, now: MonoTime) -> Result<(), ArDroneError> {
        if let Some(error) = self.link_error(now) {
            return Err(error);
        }
        if self.flight != FlightState::Landed || self.want_airborne {
            return Err(self.refuse("takeoff", ""));
        }
        if self.flags.contains(DroneStateFlags::VBAT_LOW) {
            return Err(self.refuse("takeoff", ": the battery is too low"));
        }
        self.want_airborne = true;
        self.left_ground = false;
        self.command = DroneVelocity::ZERO;
        Ok(())
    }

    /// Requests landing (REF bit 9 cleared). Redundant requests are no-ops.
    ///
    /// # Errors
    /// `NotReady` in emergency; the request is still recorded when the link is down, and the
    /// link error returned.
    pub fn land(&mut self, now: MonoTime) -> Result<(), ArDroneError> {
        if self.flight == FlightState::Emergency {
            return Err(self.refuse("land", ""));
        }
        self.want_airborne = false;
        self.command = DroneVelocity::ZERO;
        self.link_error(now).map_or(Ok(()), Err)
    }

    /// Holds position: PCMD with the hover flag from the next datagram on.
    ///
    /// # Errors
    /// The link error (the hover is still recorded and sent).
    pub fn hover(&mut self, now: MonoTime) -> Result<(), ArDroneError> {
        self.command = DroneVelocity::ZERO;
        self.command_at = now;
        self.link_error(now).map_or(Ok(()), Err)
    }

    /// Cuts the motors: the emergency toggle, held until navdata shows the emergency bit.
    ///
    /// # Errors
    /// The link error (the toggle is still sent).
    pub fn emergency(&mut self, now: MonoTime) -> Result<(), ArDroneError> {
        self.want_airborne = false;
        self.command = DroneVelocity::ZERO;
        if !self.flags.contains(DroneStateFlags::EMERGENCY) {
            self.emergency = Some(EmergencyToggle {
                goal: true,
                raised_at: None,
            });
        }
        self.link_error(now).map_or(Ok(()), Err)
    }

    /// Leaves emergency: the toggle, held while navdata shows the emergency bit, dropped as
    /// soon as it clears (`docs/protocols/ardrone.md` §2.3). A no-op outside emergency.
    ///
    /// # Errors
    /// The link error.
    pub fn clear_emergency(&mut self, now: MonoTime) -> Result<(), ArDroneError> {
        if let Some(error) = self.link_error(now) {
            return Err(error);
        }
        if self.flags.contains(DroneStateFlags::EMERGENCY) {
            self.emergency = Some(EmergencyToggle {
                goal: false,
                raised_at: None,
            });
        }
        Ok(())
    }

    /// Sets the velocity command (heading frame; ignored on the ground).
    ///
    /// # Errors
    /// [`ArDroneError::Command`] beyond the limits or not finite: the command becomes a hover
    /// (the previous one does not stay); the link error.
    pub fn set_velocity(
        &mut self,
        velocity: DroneVelocity,
        now: MonoTime,
    ) -> Result<(), ArDroneError> {
        if let Err(error) = self.limits.check(&velocity) {
            // A refused command must not leave the drone flying the previous one.
            self.command = DroneVelocity::ZERO;
            self.command_at = now;
            return Err(ArDroneError::Command(error));
        }
        if let Some(error) = self.link_error(now) {
            return Err(error);
        }
        self.command = if self.flight.is_airborne() {
            velocity
        } else {
            DroneVelocity::ZERO
        };
        self.command_at = now;
        Ok(())
    }

    /// Packs the next datagram into `out` when one is due at `now` (every `command_period`):
    /// `COMWDG` if the watchdog bit was seen, the configuration step, `REF`, `PCMD`. Returns
    /// whether `out` is to be sent. Does not allocate.
    pub fn poll_transmit(&mut self, now: MonoTime, out: &mut Datagram) -> bool {
        self.check_link(now);
        if now < self.next_tick {
            return false;
        }
        // Keep the cadence; after a stall, restart it rather than send a burst.
        self.next_tick += self.period;
        if self.next_tick <= now {
            self.next_tick = now + self.period;
        }
        out.clear();
        let fresh = self.is_fresh(now);
        if self.comwdg_due && fresh {
            if self.push(out, &AtCommand::ComWdg) {
                self.stats.comwdg_sent += 1;
            }
            self.comwdg_due = false;
        }
        if fresh {
            self.configuration_step(now, out);
        }
        let emergency = self.emergency_bit(now, fresh);
        self.push(
            out,
            &AtCommand::Ref {
                takeoff: self.want_airborne,
                emergency,
            },
        );
        let pcmd = self.pcmd(now, fresh);
        // §2.7: a datagram without a PCMD leaves the drone on its last one; whatever stops
        // this one (a value the encoder refuses), the hover takes its place.
        if !self.push(out, &pcmd) && self.push(out, &HOVER) {
            self.stats.pcmd_replaced += 1;
        }
        self.last_tick = Some(now);
        if !out.is_empty() {
            self.stats.at_datagrams += 1;
        }
        !out.is_empty()
    }

    /// Appends a command with the next sequence number; a command that does not fit waits
    /// for the next datagram.
    fn push(&mut self, out: &mut Datagram, command: &AtCommand<'_>) -> bool {
        if out.push(self.next_seq, command).is_ok() {
            self.next_seq = self.next_seq.wrapping_add(1).max(1);
            self.stats.at_commands += 1;
            true
        } else {
            false
        }
    }

    /// One step of the CONFIG / ACK / CTRL 5 handshake (`docs/protocols/ardrone.md` §2.5).
    fn configuration_step(&mut self, now: MonoTime, out: &mut Datagram) {
        let ack = self.flags.contains(DroneStateFlags::COMMAND_ACK);
        let ack_timeout = ArDroneConfig::seconds(self.config.ack_timeout);
        match self.step {
            ConfigStep::Idle => {
                if ack {
                    // An ACK left over (from another client, or our last one): clear it first.
                    self.push_ack(out);
                } else if !self.queue.is_empty() {
                    if self.send_front(out) {
                        self.step = ConfigStep::AwaitingAck {
                            sent_at: now,
                            attempts: 1,
                        };
                    }
                } else if self.dump_requested
                    && self.push(
                        out,
                        &AtCommand::Ctrl {
                            mode: control_mode::CFG_GET,
                            argument: 0,
                        },
                    )
                {
                    self.dump_requested = false;
                }
            }
            ConfigStep::AwaitingAck { sent_at, attempts } => {
                if ack {
                    self.pop_front();
                    self.stats.configs_acked += 1;
                    self.push_ack(out);
                    self.step = ConfigStep::Clearing;
                } else if now.saturating_duration_since(sent_at) > ack_timeout {
                    if attempts >= self.config.config_attempts {
                        self.last_failed_config = self.queue.front().map(|i| i.key.clone());
                        self.pop_front();
                        self.stats.configs_failed += 1;
                        self.step = ConfigStep::Idle;
                    } else if self.send_front(out) {
                        self.step = ConfigStep::AwaitingAck {
                            sent_at: now,
                            attempts: attempts + 1,
                        };
                    }
                }
            }
            ConfigStep::Clearing => {
                if ack {
                    self.push_ack(out);
                } else {
                    // Cleared: the next key (or the dump request) goes in this datagram.
                    self.step = ConfigStep::Idle;
                    self.configuration_step(now, out);
                    return;
                }
            }
        }
        if self.phase == LinkPhase::Configuring
            && self.startup_left == 0
            && self.step == ConfigStep::Idle
            && !self.flags.contains(DroneStateFlags::COMMAND_ACK)
        {
            self.phase = LinkPhase::Ready;
        }
    }

    fn pop_front(&mut self) {
        self.queue.pop_front();
        self.startup_left = self.startup_left.saturating_sub(1);
    }

    fn push_ack(&mut self, out: &mut Datagram) {
        self.push(
            out,
            &AtCommand::Ctrl {
                mode: control_mode::ACK,
                argument: 0,
            },
        );
    }

    /// Sends the front configuration key: `CONFIG_IDS` right before `CONFIG` when it needs the
    /// ids (`docs/protocols/ardrone.md` §2.6, as the SDK's `ardrone_at_set_toy_configuration_ids`).
    fn send_front(&mut self, out: &mut Datagram) -> bool {
        let Some(item) = self.queue.front() else {
            return false;
        };
        let ids = AtCommand::ConfigIds {
            session: &self.config.session_id,
            profile: &self.config.profile_id,
            application: &self.config.application_id,
        };
        let config = AtCommand::Config {
            key: &item.key,
            value: &item.value,
        };
        // Both or neither: the ids must come right before their CONFIG.
        let mut probe = out.clone();
        let seq = self.next_seq;
        let mut next = seq;
        if item.with_ids {
            if probe.push(next, &ids).is_err() {
                return false;
            }
            next = next.wrapping_add(1).max(1);
        }
        if probe.push(next, &config).is_err() {
            return false;
        }
        let commands = if item.with_ids { 2 } else { 1 };
        *out = probe;
        self.next_seq = next.wrapping_add(1).max(1);
        self.stats.at_commands += commands;
        true
    }

    /// The REF emergency bit for this datagram (`docs/protocols/ardrone.md` §2.3).
    fn emergency_bit(&mut self, now: MonoTime, fresh: bool) -> bool {
        let Some(toggle) = self.emergency else {
            self.emergency_bit = false;
            return false;
        };
        let in_emergency = self.flags.contains(DroneStateFlags::EMERGENCY);
        let bit = if fresh && in_emergency == toggle.goal {
            self.emergency = None;
            false
        } else {
            match toggle.raised_at {
                None => {
                    self.emergency = Some(EmergencyToggle {
                        raised_at: Some(now),
                        ..toggle
                    });
                    true
                }
                Some(t) if now.saturating_duration_since(t) < EMERGENCY_HOLD => true,
                Some(_) => {
                    // Unconfirmed: drop the bit for one datagram, so that raising it again is a
                    // new edge; without navdata there is nothing to confirm, so stop there.
                    self.emergency = fresh.then_some(EmergencyToggle {
                        raised_at: None,
                        ..toggle
                    });
                    false
                }
            }
        };
        self.emergency_bit = bit;
        bit
    }

    /// The PCMD for this datagram: hover unless airborne, fresh and commanded; otherwise the
    /// velocity loop (tilt feed-forward from the tilt model, plus PI on the navdata velocity
    /// error) for the horizontal axes, and the drone's own vertical-speed and yaw-rate loops
    /// scaled by their configured maxima (`docs/protocols/ardrone.md` §2.4; signs per the conventions).
    fn pcmd(&mut self, now: MonoTime, fresh: bool) -> AtCommand<'static> {
        let hover = HOVER;
        let timeout = ArDroneConfig::seconds(self.config.command_timeout);
        let silent = now.saturating_duration_since(self.command_at) > timeout;
        if !fresh || !self.flight.is_airborne() || silent || self.command.is_zero() {
            self.integral = [0.0; 2];
            return hover;
        }
        let c = &self.config;
        let dt = self
            .last_tick
            .map_or(0.0, |t| seconds(now.saturating_duration_since(t)))
            .min(MAX_INTEGRATION_STEP);
        let max_tilt = c.euler_angle_max;
        let integral_bound = GRAVITY * (0.5 * max_tilt).tan();
        let commanded = [self.command.vx, self.command.vy];
        let measured = [self.estimate.velocity.x, self.estimate.velocity.y];
        let mut fraction = [0.0; 2];
        for axis in 0..2 {
            let (Some(v), Some(m), Some(i), Some(f)) = (
                commanded.get(axis),
                measured.get(axis),
                self.integral.get_mut(axis),
                fraction.get_mut(axis),
            ) else {
                continue;
            };
            let error = v - m;
            *i =
                (*i + c.velocity_integral_gain * error * dt).clamp(-integral_bound, integral_bound);
            let acceleration = c.tilt_drag * v + c.velocity_gain * error + *i;
            let tilt = (acceleration / GRAVITY).atan();
            *f = (tilt / max_tilt).clamp(-1.0, 1.0);
        }
        let [forward, left] = fraction;
        let pcmd = AtCommand::Pcmd {
            flags: PcmdFlags::PROGRESSIVE,
            roll: -left as f32,
            pitch: -forward as f32,
            gaz: (self.command.vz / c.control_vz_max).clamp(-1.0, 1.0) as f32,
            yaw: (-self.command.yaw_rate / c.control_yaw).clamp(-1.0, 1.0) as f32,
        };
        if pcmd.floats_finite() {
            pcmd
        } else {
            // A NaN in the loop would stay in the integral for good: start it again.
            self.integral = [0.0; 2];
            hover
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::indexing_slicing)]

    use super::*;
    use crate::navdata::{Demo, encode};

    fn t(ms: u64) -> MonoTime {
        MonoTime::default() + Duration::from_millis(ms)
    }

    fn packet(sequence: u32, state: DroneStateFlags, control_state: ControlState) -> Vec<u8> {
        let navdata = Navdata {
            state,
            sequence,
            demo: Some(Demo {
                control_state,
                battery_percent: 80,
                altitude_mm: 1000,
                ..Demo::default()
            }),
            ..Navdata::default()
        };
        let mut out = vec![0; navdata::NAVDATA_MAX_SIZE];
        let len = encode(&navdata, &mut out).unwrap();
        out.truncate(len);
        out
    }

    /// No navdata can make the velocity loop produce a NaN any more (`check_physics`), so the
    /// estimate is poisoned from inside: whatever makes a PCMD unsendable, a hover goes out.
    #[test]
    fn a_pcmd_the_encoder_refuses_goes_out_as_a_hover() {
        let mut session = Session::new(&ArDroneConfig::default(), t(0)).unwrap();
        session.phase = LinkPhase::Ready;
        session.startup_left = 0;
        session.queue.clear();
        let flying = DroneStateFlags::FLY.with(DroneStateFlags::NAVDATA_DEMO);
        session
            .handle_navdata(&packet(1, flying, ControlState::Flying), t(0))
            .unwrap();
        session
            .set_velocity(
                DroneVelocity {
                    vx: 1.0,
                    ..DroneVelocity::ZERO
                },
                t(0),
            )
            .unwrap();
        session.estimate.velocity.x = f64::NAN;
        let mut datagram = Datagram::new();
        assert!(session.poll_transmit(t(0), &mut datagram));
        let text = core::str::from_utf8(datagram.as_bytes()).unwrap();
        let pcmd = text
            .split('\r')
            .find(|c| c.starts_with("AT*PCMD="))
            .unwrap();
        assert!(pcmd.ends_with(",0,0,0,0,0"), "{text}");
        assert_eq!(
            session.stats().pcmd_replaced,
            0,
            "the loop itself saw the NaN"
        );
        // The integral is not left poisoned for the next tick either.
        session.estimate.velocity.x = 0.0;
        assert!(session.poll_transmit(t(30), &mut datagram));
        let text = core::str::from_utf8(datagram.as_bytes()).unwrap();
        assert!(text.contains(",1,"), "progressive again: {text}");
    }
}
