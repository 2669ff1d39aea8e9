//! The remote on a UDP socket, as a [`JointArm<7>`].

use core::net::SocketAddr;
use core::time::Duration;
use std::io::ErrorKind as IoErrorKind;
use std::net::UdpSocket;
use std::os::fd::AsFd as _;
use std::sync::Arc;

use parking_lot::Mutex;
use tandem_hal::{ArmLink, ArmState, Clock, ErrorType, JointArm, JointLimits, MonotonicClock};
use tandem_io::{DeadlineWait, StopSignal, Worker};

use crate::codec::{CMD_SIZE, KrlData, MSR_SIZE};
use crate::config::FriRemoteConfig;
use crate::error::FriError;
use crate::session::{RemoteStats, Session};

/// How long the I/O thread waits for a measurement at most, so that it sees a stop promptly
/// (a `ppoll` on the socket and a timer, `tandem_io::DeadlineWait`: a socket read timeout is
/// rounded up to the kernel's tick).
const RECEIVE_WAIT: Duration = Duration::from_millis(20);

/// The most datagrams one [`FriRemote::pump`] reads, so that a flood on the port cannot keep
/// it from returning to its caller (as the emulators bound theirs).
pub const MAX_DATAGRAMS_PER_PUMP: usize = 128;

/// The FRI remote: a [`Session`] on the UDP port the KRC sends to.
///
/// The KRC clocks the loop: every measurement is answered as soon as it is read. Either call
/// [`pump`](FriRemote::pump) (non-blocking: answers whatever has arrived; for tests and
/// single-threaded loops), or hand the remote to its own I/O thread with
/// [`spawn`](FriRemote::spawn), which blocks on the socket and answers each measurement the
/// moment it lands (what a 1 ms cycle needs). Datagrams from any address but the KRC's are
/// dropped and counted, and so are those from any other port of it once the KRC's port is
/// known (configured, or pinned from the first valid measurement).
pub struct FriRemote<C: Clock = MonotonicClock> {
    session: Session,
    clock: C,
    socket: UdpSocket,
    buffer: [u8; MSR_SIZE + 1],
    answer: [u8; CMD_SIZE],
}

impl<C: Clock> core::fmt::Debug for FriRemote<C> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("FriRemote")
            .field("krc", &self.session.config().krc_address)
            .field("stats", &self.session.stats())
            .finish_non_exhaustive()
    }
}

impl<C: Clock> FriRemote<C> {
    /// Binds the configured port. Does not wait for the KRC.
    ///
    /// # Errors
    /// [`FriError::Config`] for a bad configuration, [`FriError::Io`] when the port cannot
    /// be bound (another remote running?).
    pub fn connect(config: &FriRemoteConfig, clock: C) -> Result<Self, FriError> {
        let session = Session::new(config, clock.now())?;
        let local = SocketAddr::new(config.bind, config.port);
        let socket = UdpSocket::bind(local).map_err(FriError::io(format!("bind {local}")))?;
        socket
            .set_nonblocking(true)
            .map_err(FriError::io("make the FRI socket non-blocking"))?;
        Ok(FriRemote {
            session,
            clock,
            socket,
            buffer: [0; MSR_SIZE + 1],
            answer: [0; CMD_SIZE],
        })
    }

    /// The local address measurements are received on.
    ///
    /// # Errors
    /// [`FriError::Io`] if the operating system cannot say.
    pub fn local_addr(&self) -> Result<SocketAddr, FriError> {
        self.socket
            .local_addr()
            .map_err(FriError::io("read the FRI socket's address"))
    }

    /// Answers the measurements that have arrived, reading at most
    /// [`MAX_DATAGRAMS_PER_PUMP`] datagrams (the rest wait for the next call). Never blocks;
    /// does not allocate.
    pub fn pump(&mut self) {
        for _ in 0..MAX_DATAGRAMS_PER_PUMP {
            match self.socket.recv_from(&mut self.buffer) {
                Ok((len, from)) => {
                    let now = self.clock.now();
                    answer_one(
                        &mut self.session,
                        &self.socket,
                        self.buffer.get(..len).unwrap_or(&[]),
                        from,
                        now,
                        &mut self.answer,
                    );
                }
                Err(e) if e.kind() == IoErrorKind::Interrupted => {}
                // WouldBlock: nothing more; anything else (ICMP errors) is not the KRC's.
                Err(_) => break,
            }
        }
    }

    /// The protocol session (link, statistics, KRL data, counters).
    pub fn session(&self) -> &Session {
        &self.session
    }

    /// The protocol session, to set the KRL data sent.
    pub fn session_mut(&mut self) -> &mut Session {
        &mut self.session
    }

    /// The counters.
    pub fn stats(&self) -> RemoteStats {
        self.session.stats()
    }

    /// The link, as the newest measurement reports it.
    pub fn link(&self) -> ArmLink {
        self.session.link(self.clock.now())
    }

    /// The KRL data sent in every answer.
    pub fn krl_out(&mut self) -> &mut KrlData {
        self.session.krl_out()
    }
}

/// Decodes and answers one datagram (the shared path of `pump` and the I/O thread).
fn answer_one(
    session: &mut Session,
    socket: &UdpSocket,
    datagram: &[u8],
    from: SocketAddr,
    now: tandem_hal::MonoTime,
    answer: &mut [u8; CMD_SIZE],
) {
    if !session.is_from_krc(from) {
        session.count_foreign();
        return;
    }
    // A malformed datagram is counted by the session and not answered, and pins nothing.
    if let Ok(answered) = session.handle_measurement(datagram, now, answer) {
        session.pin_krc_port(from.port());
        if answered && socket.send_to(answer, from).is_err() {
            session.count_send_error();
        }
    }
}

impl<C: Clock + 'static> FriRemote<C> {
    /// Moves the remote to its own I/O thread: a wait on the socket that answers each
    /// measurement the moment it lands (`docs/protocols/fri.md` §2.2), the session shared
    /// with the handle.
    ///
    /// # Errors
    /// [`FriError::Io`] when the wait's timer cannot be created or the thread not started.
    pub fn spawn(self) -> Result<FriRemoteHandle<C>, FriError> {
        let FriRemote {
            session,
            clock,
            socket,
            ..
        } = self;
        let mut wait = DeadlineWait::new().map_err(FriError::io("create the FRI wait's timer"))?;
        let local = socket
            .local_addr()
            .map_err(FriError::io("read the FRI socket's address"))?;
        let shared = Arc::new(Shared {
            session: Mutex::new(session),
            clock,
        });
        let worker = Worker::spawn("fri-remote", shared, move |shared, stop| {
            io_loop(shared, stop, &socket, &mut wait);
        })
        .map_err(FriError::io("start the FRI I/O thread"))?;
        Ok(FriRemoteHandle { worker, local })
    }
}

struct Shared<C> {
    session: Mutex<Session>,
    clock: C,
}

/// The I/O thread: the KRC clocks it, so there is no deadline of its own, only the longest
/// wait before looking at `stop`; every datagram waiting is answered before waiting again.
fn io_loop<C: Clock>(
    shared: &Shared<C>,
    stop: &StopSignal,
    socket: &UdpSocket,
    wait: &mut DeadlineWait,
) {
    let mut buffer = [0u8; MSR_SIZE + 1];
    let mut answer = [0u8; CMD_SIZE];
    while !stop.is_stopped() {
        // A wait that fails (it cannot, short of a closed descriptor) ends the thread rather
        // than spin: the KRC then misses answers and falls back, as when the handle drops.
        if wait.for_at_most(&[socket.as_fd()], RECEIVE_WAIT).is_err() {
            break;
        }
        for _ in 0..MAX_DATAGRAMS_PER_PUMP {
            match socket.recv_from(&mut buffer) {
                Ok((len, from)) => {
                    let now = shared.clock.now();
                    let mut session = shared.session.lock();
                    answer_one(
                        &mut session,
                        socket,
                        buffer.get(..len).unwrap_or(&[]),
                        from,
                        now,
                        &mut answer,
                    );
                }
                Err(e) if e.kind() == IoErrorKind::Interrupted => {}
                // WouldBlock: all answered; ICMP errors are not the KRC's.
                Err(e) if e.kind() == IoErrorKind::WouldBlock => break,
                Err(_) => {}
            }
        }
    }
}

/// A [`FriRemote`] on its own I/O thread; the thread stops when the handle is dropped (the
/// KRC then misses answers and falls back to monitor mode by itself).
pub struct FriRemoteHandle<C: Clock + 'static = MonotonicClock> {
    worker: Worker<Shared<C>>,
    local: SocketAddr,
}

impl<C: Clock + 'static> core::fmt::Debug for FriRemoteHandle<C> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("FriRemoteHandle")
            .field("local", &self.local)
            .field("stats", &self.stats())
            .finish_non_exhaustive()
    }
}

impl<C: Clock + 'static> FriRemoteHandle<C> {
    /// Runs `f` on the session, with the I/O thread held off meanwhile (keep it short: a
    /// measurement waits for it).
    pub fn with<R>(&self, f: impl FnOnce(&mut Session) -> R) -> R {
        f(&mut self.worker.shared().session.lock())
    }

    /// The counters.
    pub fn stats(&self) -> RemoteStats {
        self.with(|s| s.stats())
    }

    /// The link, as the newest measurement reports it.
    pub fn link(&self) -> ArmLink {
        let now = self.worker.shared().clock.now();
        self.with(|s| s.link(now))
    }

    /// The local address measurements are received on.
    pub fn local_addr(&self) -> SocketAddr {
        self.local
    }
}

impl<C: Clock> ErrorType for FriRemote<C> {
    type Error = FriError;
}

impl<C: Clock> JointArm<7> for FriRemote<C> {
    fn state(&mut self) -> Result<ArmState<7>, FriError> {
        self.session.state(self.clock.now())
    }

    fn command_positions(&mut self, positions: [f64; 7]) -> Result<(), FriError> {
        let now = self.clock.now();
        self.session.command_positions(positions, now)
    }

    fn limits(&self) -> JointLimits<7> {
        self.session.limits()
    }
}

impl<C: Clock + 'static> ErrorType for FriRemoteHandle<C> {
    type Error = FriError;
}

impl<C: Clock + 'static> JointArm<7> for FriRemoteHandle<C> {
    fn state(&mut self) -> Result<ArmState<7>, FriError> {
        let now = self.worker.shared().clock.now();
        self.with(|s| s.state(now))
    }

    fn command_positions(&mut self, positions: [f64; 7]) -> Result<(), FriError> {
        let now = self.worker.shared().clock.now();
        self.with(|s| s.command_positions(positions, now))
    }

    fn limits(&self) -> JointLimits<7> {
        self.with(|s| s.limits())
    }
}
