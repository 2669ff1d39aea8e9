//! The driver: the [`Session`] on real sockets, as a [`FlyingCamera`].

use core::net::SocketAddr;
use core::time::Duration;
use std::io::{ErrorKind as IoErrorKind, Read};
use std::net::{TcpStream, UdpSocket};
use std::os::fd::AsFd;
use std::sync::Arc;

use parking_lot::Mutex;
use tandem_hal::{
    CameraLimits, Clock, DroneState, DroneVelocity, ErrorType, FlyingCamera, MonoTime,
    MonotonicClock,
};
use tandem_io::{DeadlineWait, StopSignal, Worker};

use crate::at::Datagram;
use crate::config::ArDroneConfig;
use crate::config_dump::{ConfigDump, ConfigDumpReader};
use crate::error::ArDroneError;
use crate::navdata::{NAVDATA_MAX_SIZE, Navdata};
use crate::session::{LinkPhase, LinkStats, Session};

/// The navdata wake-up: the SDK's int32 1, unicast (`docs/protocols/ardrone.md` §3.1).
const WAKEUP: [u8; 4] = 1i32.to_le_bytes();
/// How long connecting to the control port may take.
const CONTROL_CONNECT_TIMEOUT: Duration = Duration::from_secs(2);
/// How long the configuration dump may take to arrive, on the driver's clock.
const CONFIG_DUMP_TIMEOUT: Duration = Duration::from_secs(3);
/// Most navdata datagrams one [`ArDrone::pump`] receives (or discards), as the emulators'
/// 128: a flood (200 Hz full navdata is 6 per AT period; anything far beyond is not the drone)
/// then waits in the socket, or is dropped by the kernel, instead of holding off the AT
/// stream the drone's watchdog needs every 50 ms (`docs/protocols/ardrone.md` §2.7).
pub const MAX_DATAGRAMS_PER_PUMP: usize = 128;
/// Most control-port reads of 1 KiB one [`ArDrone::pump`] makes (the dump is a few KiB).
const MAX_CONTROL_READS_PER_PUMP: usize = 64;
/// Longest wait of the I/O thread, so that a stop is seen promptly.
const IO_MAX_WAIT: Duration = Duration::from_millis(20);
/// Shortest wait of the I/O thread: a deadline `pump` left behind (on a clock that does not
/// move between steps) would otherwise spin the thread.
const IO_MIN_WAIT: Duration = Duration::from_micros(500);

/// A configuration dump being read from the control port (`docs/protocols/ardrone.md` §4).
struct ControlRead {
    stream: TcpStream,
    reader: ConfigDumpReader,
    deadline: MonoTime,
}

/// The AR.Drone 2.0 driver: a [`Session`] on UDP sockets (AT commands to `at_port`, navdata
/// from `navdata_port`) and, for configuration dumps, the TCP control port.
///
/// Nothing happens between calls of [`pump`](ArDrone::pump): it receives every pending
/// navdata datagram, sends the wake-up and the AT datagram when due, and reads the control
/// port. Call it at least every `command_period` (30 ms), or hand the driver to its own thread
/// with [`spawn`](ArDrone::spawn), as the controller does. The [`FlyingCamera`] calls only
/// record what to send; they never block.
///
/// Navdata from any address but the drone's navdata port is dropped and counted
/// ([`LinkStats::navdata_foreign`]).
pub struct ArDrone<C: Clock = MonotonicClock> {
    session: Session,
    /// Shared with the I/O thread, which waits on its deadlines without the driver's lock.
    clock: Arc<C>,
    at_socket: UdpSocket,
    navdata_socket: UdpSocket,
    drone_at: SocketAddr,
    drone_navdata: SocketAddr,
    control_address: SocketAddr,
    control: Option<ControlRead>,
    dump: Option<Result<ConfigDump, ArDroneError>>,
    buffer: Box<[u8]>,
    datagram: Datagram,
}

impl<C: Clock> core::fmt::Debug for ArDrone<C> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("ArDrone")
            .field("drone", &self.drone_at.ip())
            .field("phase", &self.session.phase())
            .field("flight", &self.session.flight())
            .finish_non_exhaustive()
    }
}

impl<C: Clock> ArDrone<C> {
    /// Opens the sockets and starts connecting (the first [`pump`](ArDrone::pump) sends the
    /// wake-up). Does not wait for the drone.
    ///
    /// # Errors
    /// [`ArDroneError::Config`] for a bad configuration, [`ArDroneError::Io`] when a socket
    /// cannot be bound.
    pub fn connect(config: &ArDroneConfig, clock: C) -> Result<Self, ArDroneError> {
        let session = Session::new(config, clock.now())?;
        let local = SocketAddr::new(config.bind, 0);
        let at_socket = UdpSocket::bind(local)
            .map_err(ArDroneError::io(format!("bind the AT socket on {local}")))?;
        let navdata_local = SocketAddr::new(config.bind, config.local_navdata_port);
        let navdata_socket = UdpSocket::bind(navdata_local).map_err(ArDroneError::io(format!(
            "bind the navdata socket on {navdata_local}"
        )))?;
        for (socket, name) in [(&at_socket, "AT"), (&navdata_socket, "navdata")] {
            socket
                .set_nonblocking(true)
                .map_err(ArDroneError::io(format!(
                    "make the {name} socket non-blocking"
                )))?;
        }
        Ok(ArDrone {
            session,
            clock: Arc::new(clock),
            at_socket,
            navdata_socket,
            drone_at: SocketAddr::new(config.address, config.at_port),
            drone_navdata: SocketAddr::new(config.address, config.navdata_port),
            control_address: SocketAddr::new(config.address, config.control_port),
            control: None,
            dump: None,
            // One byte more than the largest packet, to see an oversized one as oversized.
            buffer: vec![0; NAVDATA_MAX_SIZE + 1].into_boxed_slice(),
            datagram: Datagram::new(),
        })
    }

    /// Does the pending I/O at the clock's time: receives navdata (at most
    /// [`MAX_DATAGRAMS_PER_PUMP`] datagrams), sends the wake-up and the AT datagram when due,
    /// reads the control port. Never blocks; does not allocate while no configuration dump is
    /// being read.
    pub fn pump(&mut self) {
        let now = self.clock.now();
        if self.session.poll_link(now) {
            self.discard_navdata();
        }
        self.receive_navdata(now);
        if self.session.poll_wakeup(now) {
            self.send_to_navdata_port();
        }
        if self.session.poll_transmit(now, &mut self.datagram) {
            let sent = self
                .at_socket
                .send_to(self.datagram.as_bytes(), self.drone_at);
            if sent.is_err() {
                self.session.count_send_error();
            }
        }
        self.read_control(now);
    }

    fn receive_navdata(&mut self, now: MonoTime) {
        for _ in 0..MAX_DATAGRAMS_PER_PUMP {
            match self.navdata_socket.recv_from(&mut self.buffer) {
                Ok((len, from)) => {
                    if from != self.drone_navdata {
                        self.session.count_foreign();
                        continue;
                    }
                    let packet = self.buffer.get(..len).unwrap_or(&[]);
                    // A malformed packet is counted by the session and changes nothing.
                    let _ = self.session.handle_navdata(packet, now);
                }
                Err(e) if e.kind() == IoErrorKind::WouldBlock => break,
                // ICMP errors (port unreachable while the drone boots) surface here; the
                // wake-up keeps trying.
                Err(_) => break,
            }
        }
    }

    /// Drops what waits in the navdata socket: packets from before a stall. Bounded like
    /// [`receive_navdata`](Self::receive_navdata); what is left of a flood is the next pump's.
    fn discard_navdata(&mut self) {
        for _ in 0..MAX_DATAGRAMS_PER_PUMP {
            if self.navdata_socket.recv_from(&mut self.buffer).is_err() {
                break;
            }
        }
    }

    fn send_to_navdata_port(&mut self) {
        if self
            .navdata_socket
            .send_to(&WAKEUP, self.drone_navdata)
            .is_err()
        {
            self.session.count_send_error();
        }
    }

    fn read_control(&mut self, now: MonoTime) {
        let Some(control) = self.control.as_mut() else {
            return;
        };
        let mut chunk = [0u8; 1024];
        let mut reads = 0;
        let outcome = loop {
            if reads >= MAX_CONTROL_READS_PER_PUMP {
                break None;
            }
            reads += 1;
            match control.stream.read(&mut chunk) {
                Ok(0) => break Some(false),
                Ok(n) => {
                    if control.reader.push(chunk.get(..n).unwrap_or(&[])) {
                        break Some(true);
                    }
                }
                Err(e) if e.kind() == IoErrorKind::WouldBlock => break None,
                Err(e) if e.kind() == IoErrorKind::Interrupted => {}
                Err(_) => break Some(false),
            }
        };
        let done = match outcome {
            Some(_) => true,
            None => now >= control.deadline,
        };
        if done && let Some(control) = self.control.take() {
            self.dump = Some(if outcome == Some(true) {
                control.reader.finish().map_err(ArDroneError::from)
            } else {
                Err(ArDroneError::ConfigDumpTimeout(CONFIG_DUMP_TIMEOUT))
            });
        }
    }

    /// When `pump` next has something to send, on the driver's clock.
    pub fn next_deadline(&self) -> MonoTime {
        self.session.next_deadline()
    }

    /// The protocol session (flight state, navdata, counters).
    pub fn session(&self) -> &Session {
        &self.session
    }

    /// The counters.
    pub fn stats(&self) -> LinkStats {
        self.session.stats()
    }

    /// Where the link is.
    pub fn phase(&self) -> LinkPhase {
        self.session.phase()
    }

    /// The newest accepted navdata packet.
    pub fn navdata(&self) -> Option<&Navdata> {
        self.session.navdata()
    }

    /// The driver's clock.
    pub fn clock(&self) -> &C {
        &self.clock
    }

    /// The local address navdata arrives on.
    ///
    /// # Errors
    /// [`ArDroneError::Io`] if the operating system cannot say.
    pub fn local_navdata_address(&self) -> Result<SocketAddr, ArDroneError> {
        self.navdata_socket
            .local_addr()
            .map_err(ArDroneError::io("read the navdata socket's address"))
    }

    /// The local address AT commands leave from.
    ///
    /// # Errors
    /// [`ArDroneError::Io`] if the operating system cannot say.
    pub fn local_at_address(&self) -> Result<SocketAddr, ArDroneError> {
        self.at_socket
            .local_addr()
            .map_err(ArDroneError::io("read the AT socket's address"))
    }

    /// Queues a configuration key (see [`Session::queue_config`]).
    ///
    /// # Errors
    /// [`ArDroneError::BadConfigValue`].
    pub fn set_config(&mut self, key: &str, value: &str) -> Result<(), ArDroneError> {
        self.session.queue_config(key, value)
    }

    /// Connects to the control port and asks for the configuration dump; later
    /// [`pump`](ArDrone::pump)s read it, and [`take_config_dump`](ArDrone::take_config_dump)
    /// hands it out. Blocks only while connecting (at most 2 s).
    ///
    /// # Errors
    /// [`ArDroneError::Io`] when the control port does not accept the connection.
    pub fn start_config_dump(&mut self) -> Result<(), ArDroneError> {
        let address = self.control_address;
        let stream = TcpStream::connect_timeout(&address, CONTROL_CONNECT_TIMEOUT).map_err(
            ArDroneError::io(format!("connect to the control port {address}")),
        )?;
        stream
            .set_nonblocking(true)
            .map_err(ArDroneError::io("make the control socket non-blocking"))?;
        self.control = Some(ControlRead {
            stream,
            reader: ConfigDumpReader::new(),
            deadline: self.clock.now() + CONFIG_DUMP_TIMEOUT,
        });
        self.dump = None;
        self.session.request_config_dump();
        Ok(())
    }

    /// The configuration dump, once it has arrived (or failed).
    pub fn take_config_dump(&mut self) -> Option<Result<ConfigDump, ArDroneError>> {
        self.dump.take()
    }
}

impl<C: Clock + 'static> ArDrone<C> {
    /// Moves the driver to its own I/O thread, which pumps it whenever navdata arrives and at
    /// every deadline: the keep-alive of `docs/protocols/ardrone.md` §2.7, independent of the caller's loop.
    ///
    /// # Errors
    /// [`ArDroneError::Io`] when the thread, its wait socket or its deadline timer cannot be
    /// made.
    pub fn spawn(self) -> Result<ArDroneHandle<C>, ArDroneError> {
        let wait_socket = self
            .navdata_socket
            .try_clone()
            .map_err(ArDroneError::io("clone the navdata socket"))?;
        let mut wait =
            DeadlineWait::new().map_err(ArDroneError::io("create the I/O thread's timer"))?;
        let clock = Arc::clone(&self.clock);
        let worker = Worker::spawn(
            "ardrone-io",
            Arc::new(Mutex::new(self)),
            move |shared, stop| io_loop(shared, stop, &wait_socket, &*clock, &mut wait),
        )
        .map_err(ArDroneError::io("start the AR.Drone I/O thread"))?;
        Ok(ArDroneHandle { worker })
    }
}

/// The I/O thread: pump, then wait for navdata or the next deadline, whichever is first
/// (`docs/protocols/ardrone.md` §3.7). The wait polls a clone of the navdata socket (non-blocking,
/// as it stays) with a timer armed at the deadline, absolute on the driver's clock: arriving
/// navdata wakes it at once, and the time the thread spends outside the wait comes off the
/// wait instead of delaying the next AT datagram. The lock is not held while waiting.
fn io_loop<C: Clock>(
    shared: &Mutex<ArDrone<C>>,
    stop: &StopSignal,
    wait_socket: &UdpSocket,
    clock: &C,
    wait: &mut DeadlineWait,
) {
    while !stop.is_stopped() {
        let deadline = {
            let mut drone = shared.lock();
            drone.pump();
            let now = drone.clock.now();
            drone
                .next_deadline()
                .clamp(now + IO_MIN_WAIT, now + IO_MAX_WAIT)
        };
        if wait.until(&[wait_socket.as_fd()], clock, deadline).is_err() {
            // The wait cannot fail on a valid socket and timer; if it does, stop the thread
            // rather than spin: the drone's own watchdog then lands it, and the handle's state
            // goes stale.
            return;
        }
    }
}

/// An [`ArDrone`] running on its own I/O thread; the thread stops when the handle is dropped.
pub struct ArDroneHandle<C: Clock + 'static = MonotonicClock> {
    worker: Worker<Mutex<ArDrone<C>>>,
}

impl<C: Clock + 'static> core::fmt::Debug for ArDroneHandle<C> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_tuple("ArDroneHandle")
            .field(&*self.worker.shared().lock())
            .finish()
    }
}

impl<C: Clock + 'static> ArDroneHandle<C> {
    /// Runs `f` on the driver, with the I/O thread held off meanwhile (keep it short). There
    /// is no need to call [`ArDrone::pump`] through it: the I/O thread pumps.
    pub fn with<R>(&self, f: impl FnOnce(&mut ArDrone<C>) -> R) -> R {
        f(&mut self.worker.shared().lock())
    }

    /// The counters.
    pub fn stats(&self) -> LinkStats {
        self.with(|d| d.stats())
    }

    /// Where the link is.
    pub fn phase(&self) -> LinkPhase {
        self.with(|d| d.phase())
    }
}

impl<C: Clock> ErrorType for ArDrone<C> {
    type Error = ArDroneError;
}

impl<C: Clock> FlyingCamera for ArDrone<C> {
    fn takeoff(&mut self) -> Result<(), ArDroneError> {
        let now = self.clock.now();
        self.session.takeoff(now)
    }

    fn land(&mut self) -> Result<(), ArDroneError> {
        let now = self.clock.now();
        self.session.land(now)
    }

    fn hover(&mut self) -> Result<(), ArDroneError> {
        let now = self.clock.now();
        self.session.hover(now)
    }

    fn emergency(&mut self) -> Result<(), ArDroneError> {
        let now = self.clock.now();
        self.session.emergency(now)
    }

    fn clear_emergency(&mut self) -> Result<(), ArDroneError> {
        let now = self.clock.now();
        self.session.clear_emergency(now)
    }

    fn set_velocity(&mut self, velocity: DroneVelocity) -> Result<(), ArDroneError> {
        let now = self.clock.now();
        self.session.set_velocity(velocity, now)
    }

    fn state(&mut self) -> Result<DroneState, ArDroneError> {
        self.session.state(self.clock.now())
    }

    fn limits(&self) -> CameraLimits {
        self.session.limits()
    }
}

impl<C: Clock + 'static> ErrorType for ArDroneHandle<C> {
    type Error = ArDroneError;
}

impl<C: Clock + 'static> FlyingCamera for ArDroneHandle<C> {
    fn takeoff(&mut self) -> Result<(), ArDroneError> {
        self.with(|d| d.takeoff())
    }

    fn land(&mut self) -> Result<(), ArDroneError> {
        self.with(|d| d.land())
    }

    fn hover(&mut self) -> Result<(), ArDroneError> {
        self.with(|d| d.hover())
    }

    fn emergency(&mut self) -> Result<(), ArDroneError> {
        self.with(|d| d.emergency())
    }

    fn clear_emergency(&mut self) -> Result<(), ArDroneError> {
        self.with(|d| d.clear_emergency())
    }

    fn set_velocity(&mut self, velocity: DroneVelocity) -> Result<(), ArDroneError> {
        self.with(|d| d.set_velocity(velocity))
    }

    fn state(&mut self) -> Result<DroneState, ArDroneError> {
        self.with(|d| d.state())
    }

    fn limits(&self) -> CameraLimits {
        self.with(|d| d.limits())
    }
}
