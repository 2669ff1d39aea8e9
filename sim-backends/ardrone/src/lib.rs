#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

mod machine;
mod options;
mod store;
mod tcp;
mod telemetry;
mod video;

use core::sync::atomic::{AtomicBool, Ordering};
use core::time::Duration;
use std::io;
use std::net::{SocketAddr, TcpListener, UdpSocket};
use std::os::fd::AsFd;
use std::path::PathBuf;
use tandem_io::net::{ignorable, would_block};
use tandem_io::{DeadlineWait, Woke};

use tandem_ardrone::at;
use tandem_ardrone::config_dump::write_config_dump;
use tandem_ardrone::navdata::{self, DroneStateFlags, NAVDATA_MAX_SIZE};
use tandem_hal::{Clock, ErrorKind, InvalidConfig, MonoTime};

use machine::Machine;
pub use options::ArDroneEmulatorConfig;
use tandem_sim::SimDrone;
use tcp::Clients;
use video::Video;

/// Largest datagram read from a UDP port, bytes: longer AT datagrams than
/// [`at::MAX_DATAGRAM`] are rejected whole anyway.
const RECV_BUFFER: usize = 2048;

/// Most datagrams read from one UDP socket per `pump`, so a flood cannot hold it forever.
const MAX_DATAGRAMS_PER_PUMP: usize = 128;

/// Most clients per TCP port.
const MAX_TCP_CLIENTS: usize = 8;

/// Bytes queued for a video client before it counts as too slow and is dropped.
const VIDEO_BACKLOG: usize = 2 << 20;

/// Bytes queued for a control client before it is dropped.
const CONTROL_BACKLOG: usize = 1 << 20;

/// The longest `pump` may wait for: the dynamics are stepped and TCP connections accepted at
/// least this often.
const HOUSEKEEPING: Duration = Duration::from_millis(20);

/// How soon to come back when a TCP client has bytes left to write.
const TCP_RETRY: Duration = Duration::from_millis(5);

/// Longest wait of [`ArDroneEmulator::run`] for input, so that `stop` is seen promptly.
const MAX_WAIT: Duration = Duration::from_millis(50);

/// The addresses the emulator's sockets are bound to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct EmulatorAddresses {
    /// AT commands, UDP (5556).
    pub at: SocketAddr,
    /// Navdata, UDP (5554).
    pub navdata: SocketAddr,
    /// Video, TCP (5555).
    pub video: SocketAddr,
    /// Control (configuration dump), TCP (5559).
    pub control: SocketAddr,
}

/// Counters of what the emulator received and sent since it was bound.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub struct EmulatorStats {
    /// Datagrams received on the AT port.
    pub at_datagrams: u64,
    /// AT commands accepted (well-formed and not stale).
    pub at_commands: u64,
    /// Well-formed AT commands dropped for a stale sequence number.
    pub stale_commands: u64,
    /// AT commands that could not be read (or carried a non-finite PCMD argument).
    pub malformed_commands: u64,
    /// CONFIGs stored.
    pub configs_applied: u64,
    /// CONFIGs of SESSION/APPLI/USER keys ignored for want of a matching CONFIG_IDS
    /// (multiconfig).
    pub configs_ignored: u64,
    /// CONFIGs ignored for a malformed key or a value not of the key's type.
    pub configs_invalid: u64,
    /// FTRIMs accepted (on the ground).
    pub flat_trims: u64,
    /// CALIBs accepted (in flight).
    pub calibrations: u64,
    /// Datagrams received on the navdata port (wake-ups).
    pub navdata_wakeups: u64,
    /// Navdata packets sent.
    pub navdata_sent: u64,
    /// Navdata packets that could not be sent (the socket refused them).
    pub navdata_send_errors: u64,
    /// Times COM_WATCHDOG (bit 30) was set.
    pub watchdog_trips: u64,
    /// Times the link was lost (COM_LOST, bit 13, set).
    pub links_lost: u64,
    /// Video clients accepted.
    pub video_clients: u64,
    /// Video clients dropped (closed, failed, or too slow).
    pub video_clients_dropped: u64,
    /// Frames queued to video clients (one per client and frame).
    pub video_frames_sent: u64,
    /// Control clients accepted.
    pub control_clients: u64,
    /// Configuration dumps queued to control clients (one per client and CTRL 4).
    pub control_dumps: u64,
    /// Custom id lists queued to control clients (one per client and CTRL 6).
    pub id_list_dumps: u64,
}

/// Why the emulator cannot start or go on.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EmulatorError {
    /// A configuration value cannot be used.
    #[error(transparent)]
    Config(#[from] InvalidConfig),
    /// A socket cannot be bound (port in use, address not local).
    #[error("cannot bind the {socket} socket to {addr}")]
    Bind {
        /// Which port: `at`, `navdata`, `video` or `control`.
        socket: &'static str,
        /// The address asked for.
        addr: SocketAddr,
        /// Why.
        #[source]
        source: io::Error,
    },
    /// A bound socket failed beyond one datagram or one connection.
    #[error("the {socket} socket on {addr} failed")]
    Io {
        /// Which port: `at`, `navdata`, `video` or `control`.
        socket: &'static str,
        /// Its address.
        addr: SocketAddr,
        /// Why.
        #[source]
        source: io::Error,
    },
    /// The video capture cannot be read.
    #[error("cannot read the video capture {}", path.display())]
    VideoRead {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: io::Error,
    },
    /// The video capture holds no whole PaVE frame.
    #[error("the video capture {} holds no PaVE frame", path.display())]
    VideoEmpty {
        /// The file.
        path: PathBuf,
    },
    /// The real-time wait failed: its deadline timer cannot be made or armed, or the poll of
    /// the sockets failed.
    #[error("the emulator's real-time wait (deadline timer and poll) failed")]
    Timer(#[source] io::Error),
}

impl tandem_hal::Error for EmulatorError {
    fn kind(&self) -> ErrorKind {
        match self {
            // The capture is a file the configuration names: a setting to fix, not a link.
            EmulatorError::Config(_) | EmulatorError::VideoRead { .. } => ErrorKind::Rejected,
            EmulatorError::Bind { .. } | EmulatorError::Io { .. } => ErrorKind::Disconnected,
            EmulatorError::VideoEmpty { .. } => ErrorKind::Protocol,
            EmulatorError::Timer(_) => ErrorKind::Other,
        }
    }
}

/// An AR.Drone 2.0 on loopback: the drone's four ports, speaking its protocol, flying a
/// [`SimDrone`] (`docs/protocols/ardrone.md` §2-§4), so the real driver can be tested without hardware.
///
/// | port (default) | protocol | what the emulator does |
/// | --- | --- | --- |
/// | 5556 UDP | AT commands | parses every datagram ([`tandem_ardrone::at::parse`]), drops stale sequence numbers, applies REF, PCMD, CONFIG, CTRL, COMWDG ... |
/// | 5554 UDP | navdata | a datagram registers its sender as the navdata client; bootstrap, demo (15 Hz) or full (200 Hz) packets go to it |
/// | 5555 TCP | video | PaVE frames at 30 fps to every client: a capture replayed in a loop, or synthetic frames |
/// | 5559 TCP | control | `AT*CTRL=..,4,..` writes the configuration dump to every client; `..,6,..` the custom id lists |
///
/// The emulator is driven by [`ArDroneEmulator::pump`] with the time of a clock the caller
/// owns (a `ManualClock` in tests), or by [`ArDroneEmulator::run`] in real time. It never
/// blocks in `pump`.
///
/// Behaviour the spec only infers is this project's model and says so below: the lost-link
/// landing, the tilt-to-speed model, the navdata sequence restarting at 1 after a lost link.
///
/// # The model, in short
/// - **Sequence** (`docs/protocols/ardrone.md` §2.1): a command is accepted when its sequence number is greater
///   than the last accepted one, or is 1 (which resets the counter); others are stale,
///   counted and ignored. A lost link resets the counter.
/// - **REF** (2.3): bit 9 level-triggered (landed and set: take off; taking off or airborne
///   and clear: land); bit 8 toggles emergency on each rising edge between successive REFs.
/// - **PCMD / PCMD_MAG** (2.4): flag bit 0 set: roll and pitch fractions of
///   `control:euler_angle_max` give a tilt `a`, held as the speed `g tan(a) / tilt_drag`
///   (conventions.md; this project's model); gaz of `control:control_vz_max`, yaw of
///   `control:control_yaw` (+ clockwise); clamped to the dynamics' limits, and no climb above
///   `control:altitude_max` (a ceiling `vz <= (altitude_max - z) / (4 tau_z)`, which also
///   brings the drone down to a lowered ceiling). Flag bit 0 clear: hover.
/// - **CONFIG** (2.5, 2.6): typed values (booleans `TRUE`/`FALSE`, numbers, 8-hex-digit ids);
///   SESSION/APPLI/USER keys only right after a CONFIG_IDS naming the current
///   `custom:session_id` (conventions.md); every CONFIG sets COMMAND_ACK, CTRL 5 clears it.
///   Unknown keys are stored as text (at most 64 of them).
/// - **Watchdogs** (2.7): 50 ms without an accepted command sets COM_WATCHDOG until COMWDG;
///   `general:com_watchdog` s without one (once a command was accepted) loses the link:
///   COM_LOST, hover, navdata stops (the client is forgotten), bootstrap again, sequence
///   counter reset; the drone lands after `lost_link_landing_delay` unless a command comes
///   first (this project's model). Any accepted command clears COM_LOST.
/// - **Navdata** (3.1-3.5): bootstrap (header + checksum, bits 10 and 11 set as in the
///   captured packet) at 15 Hz until `general:navdata_demo` is configured; then demo (15 Hz,
///   the demo option and the supported ones of `general:navdata_options`) or full (200 Hz:
///   demo, time, raw_measures, euler_angles, pwm, altitude, pressure_raw, magneto,
///   wind_speed, kalman_pressure, wifi). The sequence starts at 1 and restarts at 1 after a
///   lost link (this project's model). At most one packet per `pump`, on a grid of the period
///   (3.7). VISION_DETECT (tag 16, in the default `navdata_options`) is not sent: the codec
///   has no layout for it, so a default demo packet is 172 bytes, not the drone's 500.
/// - **Demo values** (conventions.md): control state from the flight (in emergency Landed on
///   the ground, Default while falling; HOVERING_LOST_COM as the minor state while hovering
///   without a link), battery %, theta/phi from the commanded tilt (mdeg, + nose up, + right
///   wing down), psi (mdeg, + clockwise, from the drone's yaw estimate), altitude mm, body
///   velocities mm/s (x forward, y right, z down). State bits: FLY from take-off to
///   touch-down, VBAT_LOW from the battery, EMERGENCY, COMMAND_ACK, COM_LOST, COM_WATCHDOG,
///   NAVDATA_DEMO/BOOTSTRAP, and ALTITUDE, CAMERA, PIC_VERSION and the four thread bits always.
/// - **FTRIM / CALIB**: counted when on the ground / in flight, otherwise ignored; other
///   commands (PMODE, MISC, LED, ANIM ...) are accepted without effect.
/// - **TCP**: at most 8 clients per port; writes are non-blocking, a client with more than
///   2 MiB (video) or 1 MiB (control) queued, or that closed, is dropped.
///
/// Inputs read by a `pump` are taken as received at the time of the previous `pump` (the
/// world has been stepped to it), then the world is stepped to `now`.
///
/// ```
/// use tandem_hal::MonoTime;
/// use tandem_ardrone_emulator::{ArDroneEmulator, ArDroneEmulatorConfig};
///
/// let config = ArDroneEmulatorConfig::default().ephemeral();
/// let mut drone = ArDroneEmulator::bind(&config, MonoTime::ZERO).unwrap();
/// let at = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
/// at.send_to(b"AT*REF=1,290718208\r", drone.addresses().at).unwrap();
/// drone.pump(MonoTime::from_secs_f64(0.01)).unwrap();
/// drone.pump(MonoTime::from_secs_f64(5.0)).unwrap();
/// assert!(drone.drone().true_pose().translation.z > 0.5);
/// ```
pub struct ArDroneEmulator {
    at: UdpSocket,
    navdata: UdpSocket,
    video_clients: Clients,
    control_clients: Clients,
    addresses: EmulatorAddresses,
    machine: Machine,
    /// Bind time: the drone's boot for its clock option and video timestamps.
    started: MonoTime,
    navdata_client: Option<SocketAddr>,
    /// The last navdata sequence number sent (0: none since start-up or the last lost link).
    navdata_sequence: u32,
    next_navdata: MonoTime,
    /// The mode of the last packet sent, to start a faster mode without waiting a slow period.
    navdata_mode: machine::NavdataMode,
    video: Video,
    next_frame: MonoTime,
    recv_buffer: Box<[u8]>,
    send_buffer: Box<[u8]>,
    /// A UDP socket still had datagrams when the per-pump limit was reached.
    input_backlog: bool,
    /// The real-time wait on every socket, made once at bind.
    wait: DeadlineWait,
}

impl core::fmt::Debug for ArDroneEmulator {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("ArDroneEmulator")
            .field("addresses", &self.addresses)
            .field("machine", &self.machine)
            .field("navdata_client", &self.navdata_client)
            .finish_non_exhaustive()
    }
}

fn bind_error(socket: &'static str, addr: SocketAddr) -> impl FnOnce(io::Error) -> EmulatorError {
    move |source| EmulatorError::Bind {
        socket,
        addr,
        source,
    }
}

impl ArDroneEmulator {
    /// Binds the four sockets (non-blocking) and boots a landed drone at `now`, its
    /// configuration at the defaults (conventions.md).
    ///
    /// # Errors
    /// [`EmulatorError::Config`] naming a bad key, [`EmulatorError::Bind`], or the video
    /// capture's errors.
    pub fn bind(config: &ArDroneEmulatorConfig, now: MonoTime) -> Result<Self, EmulatorError> {
        config.validate()?;
        let wait = DeadlineWait::new().map_err(EmulatorError::Timer)?;
        let video = Video::open(config.video.as_deref())?;
        let machine = Machine::new(config, now)?;
        let addr = |port| SocketAddr::new(config.bind, port);

        let at_addr = addr(config.at_port);
        let at = UdpSocket::bind(at_addr).map_err(bind_error("at", at_addr))?;
        at.set_nonblocking(true)
            .map_err(bind_error("at", at_addr))?;
        let navdata_addr = addr(config.navdata_port);
        let navdata = UdpSocket::bind(navdata_addr).map_err(bind_error("navdata", navdata_addr))?;
        navdata
            .set_nonblocking(true)
            .map_err(bind_error("navdata", navdata_addr))?;
        let listen = |socket: &'static str, port| {
            let a = addr(port);
            let listener = TcpListener::bind(a).map_err(bind_error(socket, a))?;
            listener
                .set_nonblocking(true)
                .map_err(bind_error(socket, a))?;
            Ok::<_, EmulatorError>(listener)
        };
        let video_clients = Clients::new(
            listen("video", config.video_port)?,
            MAX_TCP_CLIENTS,
            VIDEO_BACKLOG,
            64 * 1024,
        );
        let control_clients = Clients::new(
            listen("control", config.control_port)?,
            MAX_TCP_CLIENTS,
            CONTROL_BACKLOG,
            4 * 1024,
        );
        let addresses = EmulatorAddresses {
            at: at.local_addr().map_err(bind_error("at", at_addr))?,
            navdata: navdata
                .local_addr()
                .map_err(bind_error("navdata", navdata_addr))?,
            video: video_clients
                .local_addr()
                .map_err(bind_error("video", addr(config.video_port)))?,
            control: control_clients
                .local_addr()
                .map_err(bind_error("control", addr(config.control_port)))?,
        };
        let navdata_mode = machine.navdata_mode();
        Ok(ArDroneEmulator {
            at,
            navdata,
            video_clients,
            control_clients,
            addresses,
            machine,
            started: now,
            navdata_client: None,
            navdata_sequence: 0,
            next_navdata: now,
            navdata_mode,
            video,
            next_frame: now,
            recv_buffer: vec![0; RECV_BUFFER].into_boxed_slice(),
            send_buffer: vec![0; NAVDATA_MAX_SIZE].into_boxed_slice(),
            input_backlog: false,
            wait,
        })
    }

    /// The addresses actually bound (the ephemeral ports resolved).
    pub fn addresses(&self) -> EmulatorAddresses {
        self.addresses
    }

    /// Handles everything pending without blocking: accepts TCP clients, reads the navdata
    /// wake-ups and the AT datagrams (as received at the previous `pump`), serves CTRL 4 and 6,
    /// flies the drone to `now` (sub-steps of 10 ms) running the watchdogs, sends the navdata
    /// packet if one is due, queues the video frame if one is due, and writes what the TCP
    /// sockets take.
    ///
    /// # Errors
    /// [`EmulatorError::Io`] when a socket fails beyond one datagram or connection; malformed
    /// input, refused sends and misbehaving clients are counted or dropped, never errors.
    pub fn pump(&mut self, now: MonoTime) -> Result<(), EmulatorError> {
        let received_at = self.machine.now();
        self.accept_clients()?;
        let wakeups_left = self.receive_wakeups(received_at)?;
        let commands_left = self.receive_commands(received_at)?;
        self.input_backlog = wakeups_left || commands_left;
        self.serve_control();
        self.machine.advance(now);
        if core::mem::take(&mut self.machine.link_lost_event) {
            // `docs/protocols/ardrone.md` §2.7: navdata stops; the client must redo the handshake.
            self.navdata_client = None;
            self.navdata_sequence = 0;
        }
        self.send_navdata(now);
        self.stream_video(now);
        self.machine.stats.video_clients_dropped += self.video_clients.service();
        self.control_clients.service();
        Ok(())
    }

    /// The latest time [`pump`](Self::pump) must run again: the next navdata packet, video
    /// frame, watchdog deadline or TCP retry, and at most 20 ms after the last `pump`; the
    /// last `pump`'s time itself when it left datagrams unread (at most 128 per socket and
    /// `pump`, so a flood cannot hold it).
    pub fn next_deadline(&self) -> MonoTime {
        let now = self.machine.now();
        if self.input_backlog {
            return now;
        }
        let mut deadline = now + HOUSEKEEPING;
        if self.navdata_client.is_some() {
            deadline = deadline.min(self.next_navdata);
        }
        if let Some(t) = self.machine.next_timer() {
            deadline = deadline.min(t);
        }
        if !self.video_clients.is_empty() {
            deadline = deadline.min(self.next_frame);
        }
        if self.video_clients.has_backlog() || self.control_clients.has_backlog() {
            deadline = deadline.min(now + TCP_RETRY);
        }
        deadline
    }

    /// Runs in real time on `clock` until `stop` is set: `pump`, then
    /// [`wait_for_input`](Self::wait_for_input) until the next deadline (at most 50 ms ahead,
    /// so that `stop` is seen promptly).
    ///
    /// # Errors
    /// The first error of [`pump`](Self::pump) or of the wait.
    pub fn run(&mut self, clock: &dyn Clock, stop: &AtomicBool) -> Result<(), EmulatorError> {
        while !stop.load(Ordering::Acquire) {
            self.pump(clock.now())?;
            let deadline = self.next_deadline().min(self.machine.now() + MAX_WAIT);
            self.wait_for_input(clock, deadline)?;
        }
        Ok(())
    }

    /// Blocks until input waits on one of the emulator's sockets (an AT datagram, a navdata
    /// wake-up, a connection to the video or control port; it is left for the next `pump`) or
    /// until `deadline` on `clock`, whichever is first: the wait of a loop of its own around
    /// [`pump`](Self::pump), where `run` does not fit (one that publishes the ground truth
    /// after every `pump`). The deadline is absolute (`docs/protocols/ardrone.md` §3.7): a
    /// caller preempted before the call waits less, not later. A passed deadline only looks.
    ///
    /// # Errors
    /// [`EmulatorError::Timer`] when the wait itself fails.
    pub fn wait_for_input(
        &mut self,
        clock: &dyn Clock,
        deadline: MonoTime,
    ) -> Result<Woke, EmulatorError> {
        let inputs = [
            self.at.as_fd(),
            self.navdata.as_fd(),
            self.video_clients.listener_fd(),
            self.control_clients.listener_fd(),
        ];
        self.wait
            .until(&inputs, clock, deadline)
            .map_err(EmulatorError::Timer)
    }

    /// The simulated drone: ground truth for tests (`true_pose`, `true_velocity`, ...).
    pub fn drone(&self) -> &SimDrone {
        self.machine.drone()
    }

    /// The counters.
    pub fn stats(&self) -> EmulatorStats {
        self.machine.stats
    }

    /// The flight state the drone reports (the newest published state: landed, taking off,
    /// hovering, ...).
    pub fn flight(&self) -> tandem_hal::FlightState {
        self.machine.state().flight
    }

    /// The ardrone_state word the next navdata packet carries (`docs/protocols/ardrone.md` §3.3).
    pub fn state_flags(&self) -> DroneStateFlags {
        DroneStateFlags(self.machine.state_bits())
    }

    /// The drone's configuration value of `key` (`section:name`), as the dump prints it.
    pub fn config_value(&self, key: &str) -> Option<&str> {
        self.machine.store().get(key)
    }

    /// The address navdata goes to: the source of the last wake-up since start-up or the last
    /// lost link.
    pub fn navdata_client(&self) -> Option<SocketAddr> {
        self.navdata_client
    }

    fn accept_clients(&mut self) -> Result<(), EmulatorError> {
        let addresses = self.addresses;
        self.machine.stats.video_clients +=
            self.video_clients
                .accept()
                .map_err(|source| EmulatorError::Io {
                    socket: "video",
                    addr: addresses.video,
                    source,
                })?;
        self.machine.stats.control_clients +=
            self.control_clients
                .accept()
                .map_err(|source| EmulatorError::Io {
                    socket: "control",
                    addr: addresses.control,
                    source,
                })?;
        Ok(())
    }

    /// Navdata wake-ups (`docs/protocols/ardrone.md` §3.1): any datagram (the SDK sends int32 1, node-ar-drone
    /// one byte 1) registers its source as the client, replacing the previous one.
    /// Returns whether datagrams were left unread.
    fn receive_wakeups(&mut self, at: MonoTime) -> Result<bool, EmulatorError> {
        for _ in 0..MAX_DATAGRAMS_PER_PUMP {
            let mut probe = [0u8; 16];
            match self.navdata.recv_from(&mut probe) {
                Ok((_, from)) => {
                    self.machine.stats.navdata_wakeups += 1;
                    if self.navdata_client != Some(from) {
                        self.navdata_client = Some(from);
                        self.next_navdata = at;
                    }
                }
                Err(e) if would_block(&e) => return Ok(false),
                Err(e) if ignorable(&e) => {}
                Err(source) => {
                    return Err(EmulatorError::Io {
                        socket: "navdata",
                        addr: self.addresses.navdata,
                        source,
                    });
                }
            }
        }
        Ok(true)
    }

    /// Every AT datagram (at most [`MAX_DATAGRAMS_PER_PUMP`]); returns whether some were left
    /// unread.
    fn receive_commands(&mut self, at: MonoTime) -> Result<bool, EmulatorError> {
        for _ in 0..MAX_DATAGRAMS_PER_PUMP {
            match self.at.recv_from(&mut self.recv_buffer) {
                Ok((len, _)) => {
                    self.machine.stats.at_datagrams += 1;
                    let datagram = self.recv_buffer.get(..len).unwrap_or(&[]);
                    for command in at::parse(datagram) {
                        self.machine.command(command, at);
                    }
                }
                Err(e) if would_block(&e) => return Ok(false),
                Err(e) if ignorable(&e) => {}
                Err(source) => {
                    return Err(EmulatorError::Io {
                        socket: "at",
                        addr: self.addresses.at,
                        source,
                    });
                }
            }
        }
        Ok(true)
    }

    /// CTRL 4 and 6 (`docs/protocols/ardrone.md` §2.5, §4): the dump, `section:key = value` lines and a NUL, to
    /// every control client connected.
    fn serve_control(&mut self) {
        for _ in 0..core::mem::take(&mut self.machine.dumps_requested) {
            let store = self.machine.store();
            let sent = self.control_clients.broadcast_with(|out| {
                // Every stored key and value is writable (the store checks them).
                let _ = write_config_dump(store.iter(), out);
            });
            self.machine.stats.control_dumps += sent;
        }
        for _ in 0..core::mem::take(&mut self.machine.id_lists_requested) {
            let store = self.machine.store();
            let sent = self.control_clients.broadcast_with(|out| {
                let _ = write_config_dump(store.id_lists(), out);
            });
            self.machine.stats.id_list_dumps += sent;
        }
    }

    fn send_navdata(&mut self, now: MonoTime) {
        let Some(client) = self.navdata_client else {
            return;
        };
        let mode = self.machine.navdata_mode();
        if mode != self.navdata_mode {
            // A new mode starts now, not one old period later.
            self.navdata_mode = mode;
            self.next_navdata = self.next_navdata.min(now);
        }
        if now < self.next_navdata {
            return;
        }
        self.navdata_sequence = self.navdata_sequence.wrapping_add(1).max(1);
        let packet = telemetry::packet(&self.machine, self.navdata_sequence, now - self.started);
        match navdata::encode(&packet, &mut self.send_buffer) {
            Ok(len) => {
                let bytes = self.send_buffer.get(..len).unwrap_or(&[]);
                match self.navdata.send_to(bytes, client) {
                    Ok(_) => self.machine.stats.navdata_sent += 1,
                    Err(_) => self.machine.stats.navdata_send_errors += 1,
                }
            }
            // Every packet built fits NAVDATA_MAX_SIZE.
            Err(_) => self.machine.stats.navdata_send_errors += 1,
        }
        // `docs/protocols/ardrone.md` §3.7: the packets keep to a grid, so a late pump
        // costs no rate; a pump later than a whole period skips the periods it missed.
        self.next_navdata = next_on_grid(self.next_navdata, mode.period(), now);
    }

    /// One frame every 1/30 s of `now` to every video client (`docs/protocols/ardrone.md` §4).
    fn stream_video(&mut self, now: MonoTime) {
        if now < self.next_frame {
            return;
        }
        if self.video_clients.is_empty() {
            self.video.skip_frame();
        } else {
            let timestamp_ms =
                u32::try_from((now - self.started).as_millis() % (1 << 32)).unwrap_or(0);
            let frame = self.video.next_frame(timestamp_ms);
            self.machine.stats.video_frames_sent += self.video_clients.broadcast(frame);
        }
        let period = Duration::from_nanos(1_000_000_000 / u64::from(video::FPS));
        self.next_frame = next_on_grid(self.next_frame, period, now);
    }

    /// The addresses of the connected video clients.
    pub fn video_clients(&self) -> impl Iterator<Item = SocketAddr> + '_ {
        self.video_clients.peers()
    }

    /// The addresses of the connected control clients.
    pub fn control_clients(&self) -> impl Iterator<Item = SocketAddr> + '_ {
        self.control_clients.peers()
    }
}

/// The first instant of the grid `due + k * period` (k >= 1) after `now`: the next slot of a
/// periodic stream whose slot `due` was just served at `now`. Slots that passed while the
/// caller was late are skipped whole, never sent in a burst, and the grid never slides.
fn next_on_grid(due: MonoTime, period: Duration, now: MonoTime) -> MonoTime {
    let period_ns = u64::try_from(period.as_nanos()).unwrap_or(u64::MAX).max(1);
    let behind_ns =
        u64::try_from(now.saturating_duration_since(due).as_nanos()).unwrap_or(u64::MAX);
    let slots = behind_ns / period_ns + 1;
    MonoTime::from_nanos(
        due.as_nanos()
            .saturating_add(slots.saturating_mul(period_ns)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    fn at_ms(ms: u64) -> MonoTime {
        MonoTime::from_nanos(ms * 1_000_000)
    }

    #[test]
    fn the_grid_keeps_its_phase_and_skips_missed_slots_whole() {
        // On time, or late by less than a period: the next slot of the grid.
        assert_eq!(next_on_grid(at_ms(10), 5 * MS, at_ms(10)), at_ms(15));
        assert_eq!(next_on_grid(at_ms(10), 5 * MS, at_ms(14)), at_ms(15));
        // Late by a whole period or more: the slots that passed are skipped, the phase kept.
        assert_eq!(next_on_grid(at_ms(10), 5 * MS, at_ms(15)), at_ms(20));
        assert_eq!(next_on_grid(at_ms(10), 5 * MS, at_ms(27)), at_ms(30));
        // Early (a slot served before it was due, as a new mode's first packet is).
        assert_eq!(next_on_grid(at_ms(10), 5 * MS, at_ms(8)), at_ms(15));
        // A zero period cannot loop forever; the end of the time line saturates.
        assert_eq!(
            next_on_grid(at_ms(10), Duration::ZERO, at_ms(10)),
            MonoTime::from_nanos(10_000_001)
        );
        assert_eq!(
            next_on_grid(
                MonoTime::from_nanos(u64::MAX - 1),
                5 * MS,
                MonoTime::from_nanos(u64::MAX)
            ),
            MonoTime::from_nanos(u64::MAX)
        );
    }
}
