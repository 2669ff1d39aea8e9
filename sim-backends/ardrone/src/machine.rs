//! The drone's behaviour without its sockets: AT commands in, flight and state bits out
//! (`docs/protocols/ardrone.md` §2.1-§2.7). Times are the emulator's `now`; the dynamics are a [`SimDrone`] in a
//! world of its own, stepped in sub-steps of at most [`STEP`].

use core::time::Duration;

use tandem_ardrone::at::{AtCommand, AtParseError, PcmdFlags, control_mode};
use tandem_hal::{CameraLimits, DroneState, DroneVelocity, FlightState, FlyingCamera, MonoTime};

use super::EmulatorStats;
use super::options::ArDroneEmulatorConfig;
use super::store::{Outcome, Store};
use tandem_hal::config::InvalidConfig;
use tandem_sim::SimDrone;
use tandem_sim::SimWorld;

/// Longest sub-step of the dynamics and of the watchdogs, so a coarse `pump` sees the same
/// flight and trips the watchdogs within this much of their deadline.
pub(crate) const STEP: Duration = Duration::from_millis(10);

/// Silence after which state bit 30 (COM_WATCHDOG) is set (`docs/protocols/ardrone.md` §2.7).
pub(crate) const COM_WATCHDOG_DELAY: Duration = Duration::from_millis(50);

const GRAVITY: f64 = 9.81;

/// The largest tilt the tilt-to-speed model takes, rad: `tan` keeps its sign below pi/2 (the
/// speed is clamped to the dynamics' limits anyway).
const MAX_TILT: f64 = 1.5;

/// ardrone_state bits (`docs/protocols/ardrone.md` §3.3, `config.h`).
pub(crate) mod bits {
    /// 0: flying.
    pub(crate) const FLY: u32 = 1 << 0;
    /// 4: altitude control active.
    pub(crate) const ALTITUDE: u32 = 1 << 4;
    /// 6: a control command (CONFIG) was acknowledged.
    pub(crate) const COMMAND_ACK: u32 = 1 << 6;
    /// 7: camera ready.
    pub(crate) const CAMERA: u32 = 1 << 7;
    /// 10: demo navdata only.
    pub(crate) const NAVDATA_DEMO: u32 = 1 << 10;
    /// 11: bootstrap navdata (header and checksum only).
    pub(crate) const NAVDATA_BOOTSTRAP: u32 = 1 << 11;
    /// 13: communication lost.
    pub(crate) const COM_LOST: u32 = 1 << 13;
    /// 15: battery too low.
    pub(crate) const VBAT_LOW: u32 = 1 << 15;
    /// 23: PIC version OK (set in every captured packet, `docs/protocols/ardrone.md` §5.2).
    pub(crate) const PIC_VERSION: u32 = 1 << 23;
    /// 24-27: the AT codec, navdata, video and acquisition threads are on.
    pub(crate) const THREADS_ON: u32 = 0xF << 24;
    /// 30: communication watchdog: no command for 50 ms, send COMWDG.
    pub(crate) const COM_WATCHDOG: u32 = 1 << 30;
    /// 31: emergency (motors cut).
    pub(crate) const EMERGENCY: u32 = 1 << 31;
}

/// Major control states (`docs/protocols/ardrone.md` §3.5, `control_states.h`).
pub(crate) mod ctrl {
    pub(crate) const DEFAULT: u16 = 0;
    pub(crate) const INIT: u16 = 1;
    pub(crate) const LANDED: u16 = 2;
    pub(crate) const FLYING: u16 = 3;
    pub(crate) const HOVERING: u16 = 4;
    pub(crate) const TAKEOFF: u16 = 6;
    pub(crate) const LANDING: u16 = 8;
    /// Minor state of HOVERING: `HOVERING_LOST_COM` (ninth of the hovering minor states).
    pub(crate) const HOVERING_LOST_COM: u16 = 8;
}

/// What the navdata port sends (`docs/protocols/ardrone.md` §3.1).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum NavdataMode {
    /// `general:navdata_demo` not configured since start-up or the last link loss: 24-byte
    /// packets, NAVDATA_BOOTSTRAP set, 15 Hz.
    Bootstrap,
    /// `navdata_demo` TRUE: the demo option (and the supported ones of
    /// `general:navdata_options`), 15 Hz.
    Demo,
    /// `navdata_demo` FALSE: every supported option, 200 Hz.
    Full,
}

impl NavdataMode {
    /// Packet period.
    pub(crate) fn period(self) -> Duration {
        match self {
            // 1/15 s.
            NavdataMode::Bootstrap | NavdataMode::Demo => Duration::from_nanos(66_666_667),
            NavdataMode::Full => Duration::from_millis(5),
        }
    }
}

/// The numbers of the drone's configuration the behaviour reads, parsed once per CONFIG.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Settings {
    /// `control:euler_angle_max`, rad.
    pub(crate) euler_angle_max: f64,
    /// `control:control_vz_max`, m/s (the key is in mm/s).
    pub(crate) vz_max: f64,
    /// `control:control_yaw`, rad/s.
    pub(crate) yaw_max: f64,
    /// `control:altitude_max`, m (the key is in mm).
    pub(crate) altitude_max: f64,
    /// `general:com_watchdog`, the silence after which the link counts as lost.
    pub(crate) com_watchdog: Duration,
    /// `general:navdata_demo`.
    pub(crate) navdata_demo: bool,
    /// `general:navdata_options`, a mask of `1 << tag`.
    pub(crate) navdata_options: u32,
}

impl Settings {
    fn of(store: &Store) -> Self {
        let number = |key, default: f64| store.number(key).unwrap_or(default);
        let com_watchdog = number("general:com_watchdog", 2.0).clamp(1e-3, 1e6);
        Settings {
            euler_angle_max: number("control:euler_angle_max", 0.209_439_5),
            vz_max: number("control:control_vz_max", 700.0) / 1000.0,
            yaw_max: number("control:control_yaw", 1.745_329),
            altitude_max: number("control:altitude_max", 3000.0) / 1000.0,
            com_watchdog: Duration::from_secs_f64(com_watchdog),
            navdata_demo: store.flag("general:navdata_demo").unwrap_or(false),
            navdata_options: store
                .get("general:navdata_options")
                .and_then(|v| v.trim().parse().ok())
                .unwrap_or(65537),
        }
    }
}

/// The last progressive command with bit 0 set (fractions, clamped to [-1, 1]).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Progressive {
    roll: f64,
    pitch: f64,
    gaz: f64,
    yaw: f64,
}

/// The drone's behaviour.
pub(crate) struct Machine {
    world: SimWorld,
    drone: SimDrone,
    limits: CameraLimits,
    /// Gain of the altitude ceiling, 1/s: `vz <= gain * (altitude_max - z)`, critically damped
    /// with the vertical time constant (no overshoot of `control:altitude_max`).
    ceiling_gain: f64,
    tilt_drag: f64,
    lost_link_landing_delay: Duration,
    store: Store,
    settings: Settings,
    /// Time the world has been stepped to.
    last: MonoTime,
    /// The newest published state of the drone.
    state: DroneState,
    /// Time of the last accepted command (bind time before the first).
    last_command: MonoTime,
    /// A command was accepted since start-up or the last link loss.
    established: bool,
    /// COM_LOST.
    lost: bool,
    /// When the drone lands by itself after losing the link.
    land_at: Option<MonoTime>,
    /// The last accepted sequence number (0: none since start-up or the last link loss).
    last_seq: u32,
    /// COMMAND_ACK.
    ack: bool,
    /// COM_WATCHDOG.
    com_watchdog: bool,
    /// Bit 8 of the previous REF (the emergency toggle acts on its rising edge).
    emergency_held: bool,
    /// `None`: auto-hover (PCMD flag bit 0 clear, or no PCMD yet).
    progressive: Option<Progressive>,
    /// The session id of a CONFIG_IDS that was the last accepted command.
    ids_session: String,
    ids_pending: bool,
    /// `general:navdata_demo` was configured since start-up or the last link loss.
    navdata_configured: bool,
    /// CTRL 4 requests not yet served by the control port.
    pub(crate) dumps_requested: u32,
    /// CTRL 6 requests not yet served.
    pub(crate) id_lists_requested: u32,
    /// The link was lost since the socket layer last looked (it forgets the navdata client).
    pub(crate) link_lost_event: bool,
    /// Counters.
    pub(crate) stats: EmulatorStats,
}

impl core::fmt::Debug for Machine {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Machine")
            .field("flight", &self.state.flight)
            .field("lost", &self.lost)
            .field("last_seq", &self.last_seq)
            .finish_non_exhaustive()
    }
}

impl Machine {
    /// A landed drone at `now`, its configuration at the defaults.
    pub(crate) fn new(
        config: &ArDroneEmulatorConfig,
        now: MonoTime,
    ) -> Result<Self, InvalidConfig> {
        let mut world = SimWorld::new(config.seed);
        let mut drone = world
            .add_drone(&config.drone)
            .map_err(|e| e.within("drone"))?;
        let state = drone.state().map_err(|e| InvalidConfig::new("drone", e))?;
        let store = Store::new();
        let settings = Settings::of(&store);
        Ok(Machine {
            world,
            limits: config.drone.limits(),
            ceiling_gain: 1.0 / (4.0 * config.drone.vertical_time_constant),
            tilt_drag: config.tilt_drag,
            lost_link_landing_delay: Duration::from_secs_f64(config.lost_link_landing_delay),
            drone,
            store,
            settings,
            last: now,
            state,
            last_command: now,
            established: false,
            lost: false,
            land_at: None,
            last_seq: 0,
            ack: false,
            com_watchdog: false,
            emergency_held: false,
            progressive: None,
            ids_session: String::with_capacity(16),
            ids_pending: false,
            navdata_configured: false,
            dumps_requested: 0,
            id_lists_requested: 0,
            link_lost_event: false,
            stats: EmulatorStats::default(),
        })
    }

    /// The simulated drone (ground truth).
    pub(crate) fn drone(&self) -> &SimDrone {
        &self.drone
    }

    /// The newest published state.
    pub(crate) fn state(&self) -> &DroneState {
        &self.state
    }

    /// The configuration.
    pub(crate) fn store(&self) -> &Store {
        &self.store
    }

    /// The parsed configuration numbers.
    pub(crate) fn settings(&self) -> &Settings {
        &self.settings
    }

    /// Time the world has been stepped to.
    pub(crate) fn now(&self) -> MonoTime {
        self.last
    }

    /// What the navdata port sends now.
    pub(crate) fn navdata_mode(&self) -> NavdataMode {
        if !self.navdata_configured {
            NavdataMode::Bootstrap
        } else if self.settings.navdata_demo {
            NavdataMode::Demo
        } else {
            NavdataMode::Full
        }
    }

    /// The commanded tilt `(pitch, roll)`, rad, + nose up and + right wing down (conventions.md
    /// theta and phi); zero unless airborne under a progressive command.
    pub(crate) fn commanded_tilt(&self) -> (f64, f64) {
        match self.progressive {
            Some(p) if self.state.flight.is_airborne() => (
                tilt(p.pitch, self.settings.euler_angle_max),
                tilt(p.roll, self.settings.euler_angle_max),
            ),
            _ => (0.0, 0.0),
        }
    }

    /// Major and minor control state (`docs/protocols/ardrone.md` §3.5; in emergency Landed on the ground and
    /// Default while falling, conventions.md).
    pub(crate) fn control_state(&self) -> (u16, u16) {
        match self.state.flight {
            FlightState::Landed => (ctrl::LANDED, 0),
            FlightState::TakingOff => (ctrl::TAKEOFF, 0),
            FlightState::Hovering if self.lost => (ctrl::HOVERING, ctrl::HOVERING_LOST_COM),
            FlightState::Hovering => (ctrl::HOVERING, 0),
            FlightState::Flying => (ctrl::FLYING, 0),
            FlightState::Landing => (ctrl::LANDING, 0),
            FlightState::Emergency if self.state.pose.translation.z <= 0.0 => (ctrl::LANDED, 0),
            FlightState::Emergency => (ctrl::DEFAULT, 0),
            _ => (ctrl::INIT, 0),
        }
    }

    /// The ardrone_state word (`docs/protocols/ardrone.md` §3.3, conventions.md).
    pub(crate) fn state_bits(&self) -> u32 {
        let mut word = bits::ALTITUDE | bits::CAMERA | bits::PIC_VERSION | bits::THREADS_ON;
        let flight = self.state.flight;
        let set = |word: &mut u32, bit: u32, on: bool| {
            if on {
                *word |= bit;
            }
        };
        set(
            &mut word,
            bits::FLY,
            matches!(
                flight,
                FlightState::TakingOff
                    | FlightState::Hovering
                    | FlightState::Flying
                    | FlightState::Landing
            ),
        );
        set(&mut word, bits::COMMAND_ACK, self.ack);
        set(&mut word, bits::COM_LOST, self.lost);
        set(&mut word, bits::VBAT_LOW, self.state.battery_low);
        set(&mut word, bits::COM_WATCHDOG, self.com_watchdog);
        set(&mut word, bits::EMERGENCY, flight == FlightState::Emergency);
        // The captured bootstrap packet has both 10 and 11 set (`docs/protocols/ardrone.md` §5.2).
        word |= match self.navdata_mode() {
            NavdataMode::Bootstrap => bits::NAVDATA_DEMO | bits::NAVDATA_BOOTSTRAP,
            NavdataMode::Demo => bits::NAVDATA_DEMO,
            NavdataMode::Full => 0,
        };
        word
    }

    /// The first instant at which [`advance`](Self::advance) changes something other than the
    /// dynamics: a watchdog or the lost-link landing.
    pub(crate) fn next_timer(&self) -> Option<MonoTime> {
        let mut next: Option<MonoTime> = None;
        let mut consider = |t: MonoTime| next = Some(next.map_or(t, |n| n.min(t)));
        if !self.com_watchdog {
            consider(self.last_command + COM_WATCHDOG_DELAY + Duration::from_nanos(1));
        }
        if self.established && !self.lost {
            consider(self.last_command + self.settings.com_watchdog + Duration::from_nanos(1));
        }
        if let Some(t) = self.land_at {
            consider(t);
        }
        next
    }

    /// One command of a datagram, received at `at` (`docs/protocols/ardrone.md` §2.1: stale sequence numbers
    /// are dropped, 1 resets the counter; a malformed command does not hide the others).
    pub(crate) fn command(
        &mut self,
        parsed: Result<(u32, AtCommand<'_>), AtParseError>,
        at: MonoTime,
    ) {
        let Ok((seq, command)) = parsed else {
            self.stats.malformed_commands += 1;
            return;
        };
        if !command.floats_finite() {
            self.stats.malformed_commands += 1;
            return;
        }
        if seq != 1 && seq <= self.last_seq {
            self.stats.stale_commands += 1;
            return;
        }
        self.last_seq = seq;
        self.stats.at_commands += 1;
        self.last_command = self.last_command.max(at);
        self.established = true;
        if self.lost {
            // Any command after a link loss clears COM_LOST and cancels the landing.
            self.lost = false;
            self.land_at = None;
        }
        let ids_pending = core::mem::take(&mut self.ids_pending);
        match command {
            AtCommand::Ref { takeoff, emergency } => self.reference(takeoff, emergency),
            AtCommand::Pcmd {
                flags,
                roll,
                pitch,
                gaz,
                yaw,
            }
            | AtCommand::PcmdMag {
                flags,
                roll,
                pitch,
                gaz,
                yaw,
                ..
            } => {
                self.progressive = flags.contains(PcmdFlags::PROGRESSIVE).then(|| Progressive {
                    roll: fraction(roll),
                    pitch: fraction(pitch),
                    gaz: fraction(gaz),
                    yaw: fraction(yaw),
                });
            }
            AtCommand::Ftrim => {
                if self.state.flight == FlightState::Landed {
                    self.stats.flat_trims += 1;
                }
            }
            AtCommand::Calib { .. } => {
                if self.state.flight.is_airborne() {
                    self.stats.calibrations += 1;
                }
            }
            AtCommand::Config { key, value } => {
                let session = ids_pending.then_some(self.ids_session.as_str());
                match self.store.apply(key, value, session) {
                    Outcome::Applied => {
                        self.stats.configs_applied += 1;
                        self.settings = Settings::of(&self.store);
                        if key == "general:navdata_demo" {
                            self.navdata_configured = true;
                        }
                    }
                    Outcome::IgnoredMulticonfig => self.stats.configs_ignored += 1,
                    Outcome::Invalid => self.stats.configs_invalid += 1,
                }
                // Every CONFIG is acknowledged, applied or not (`docs/protocols/ardrone.md` §2.5, conventions.md).
                self.ack = true;
            }
            AtCommand::ConfigIds { session, .. } => {
                self.ids_session.clear();
                self.ids_session.push_str(session);
                self.ids_pending = true;
            }
            AtCommand::ComWdg => self.com_watchdog = false,
            AtCommand::Ctrl { mode, .. } => match mode {
                control_mode::CFG_GET => {
                    self.dumps_requested = self.dumps_requested.saturating_add(1)
                }
                control_mode::ACK => self.ack = false,
                control_mode::CUSTOM_CFG_GET => {
                    self.id_lists_requested = self.id_lists_requested.saturating_add(1);
                }
                _ => {}
            },
            // PMODE, MISC, LED, ANIM ...: accepted, no effect here.
            AtCommand::Other { .. } => {}
        }
    }

    /// AT*REF (`docs/protocols/ardrone.md` §2.3): bit 8 toggles emergency on its rising edge; bit 9 is
    /// level-triggered, take off when landed and set, land when airborne and clear.
    fn reference(&mut self, takeoff: bool, emergency: bool) {
        let rising = emergency && !self.emergency_held;
        self.emergency_held = emergency;
        if rising {
            // SimDrone refuses nothing here but a severed SimLink: nothing to do then.
            let _ = if self.state.flight == FlightState::Emergency {
                self.drone.clear_emergency()
            } else {
                self.progressive = None;
                self.drone.emergency()
            };
            self.refresh_state();
        }
        match self.state.flight {
            FlightState::Landed if takeoff => {
                // Refused with a low battery, as the drone does.
                let _ = self.drone.takeoff();
            }
            FlightState::TakingOff | FlightState::Hovering | FlightState::Flying if !takeoff => {
                let _ = self.drone.land();
            }
            _ => {}
        }
        self.refresh_state();
    }

    /// Flies the drone and runs the watchdogs up to `now`.
    pub(crate) fn advance(&mut self, now: MonoTime) {
        while self.last < now {
            let step = (now - self.last).min(STEP);
            self.steer();
            self.world.step(step);
            self.last += step;
            self.refresh_state();
            self.timers(self.last);
        }
        self.timers(now);
    }

    fn refresh_state(&mut self) {
        // Fails only when a test severs the SimDrone's link: keep the last state then.
        if let Ok(state) = self.drone.state() {
            self.state = state;
        }
    }

    /// The watchdogs (`docs/protocols/ardrone.md` §2.7) and the lost-link landing (this project's model).
    fn timers(&mut self, t: MonoTime) {
        let quiet = t - self.last_command;
        if !self.com_watchdog && quiet > COM_WATCHDOG_DELAY {
            self.com_watchdog = true;
            self.stats.watchdog_trips += 1;
        }
        if self.established && !self.lost && quiet > self.settings.com_watchdog {
            self.lose_link(t);
        }
        if let Some(land_at) = self.land_at
            && t >= land_at
        {
            self.land_at = None;
            if matches!(
                self.state.flight,
                FlightState::TakingOff | FlightState::Hovering | FlightState::Flying
            ) {
                let _ = self.drone.land();
                self.refresh_state();
            }
        }
    }

    /// COM_LOST: hover, back to bootstrap, sequence counter reset; land after the delay.
    fn lose_link(&mut self, t: MonoTime) {
        self.lost = true;
        self.established = false;
        self.stats.links_lost += 1;
        self.progressive = None;
        self.last_seq = 0;
        self.navdata_configured = false;
        self.emergency_held = false;
        self.ids_pending = false;
        self.land_at = Some(t + self.lost_link_landing_delay);
        self.link_lost_event = true;
    }

    /// The velocity command for the next sub-step: the progressive command through the tilt
    /// model (conventions.md), under the `control:altitude_max` ceiling.
    fn steer(&mut self) {
        if !self.state.flight.is_airborne() {
            return;
        }
        let s = self.settings;
        let mut v = match self.progressive {
            Some(p) => DroneVelocity {
                // pitch - = nose down = forward; roll + = bank right = moves right (hal -y).
                vx: GRAVITY * (-tilt(p.pitch, s.euler_angle_max)).tan() / self.tilt_drag,
                vy: -GRAVITY * tilt(p.roll, s.euler_angle_max).tan() / self.tilt_drag,
                vz: p.gaz * s.vz_max,
                // yaw + = clockwise; hal yaw rate is counter-clockwise.
                yaw_rate: -p.yaw * s.yaw_max,
            },
            None => DroneVelocity::ZERO,
        };
        let z = self.drone.true_pose().translation.z;
        let ceiling = self.ceiling_gain * (s.altitude_max - z);
        if v.vz > ceiling {
            v.vz = ceiling;
        }
        let v = self.limits.clamp(v);
        // Within the limits and finite, so only a severed SimLink refuses it.
        let _ = self.drone.set_velocity(v);
    }
}

/// A tilt angle, rad: `fraction` of `max`, kept below [`MAX_TILT`].
fn tilt(fraction: f64, max: f64) -> f64 {
    (fraction * max).clamp(-MAX_TILT, MAX_TILT)
}

/// A PCMD argument as a fraction in [-1, 1] (`docs/protocols/ardrone.md` §2.4).
fn fraction(value: f32) -> f64 {
    f64::from(value).clamp(-1.0, 1.0)
}
