//! CAN transports behind one trait: [`MemBus`] (in-process broadcast, for tests and
//! simulation), [`UdpBus`] (the 11-byte UDP framing of `docs/protocols/canopen.md` §1.3, for a Python
//! `canopen` peer or emulators in other processes) and [`SocketCanBus`] (Linux SocketCAN, the
//! real bus).
//!
//! Every transport is non-blocking: [`CanBus::try_recv`] returns `Ok(None)` when nothing
//! waits, and pacing is the caller's business (the injected clock).

use core::net::SocketAddr;
use std::collections::VecDeque;
use std::io::ErrorKind as IoErrorKind;
use std::net::UdpSocket;
use std::os::fd::{AsFd, BorrowedFd};
use std::sync::Arc;

use parking_lot::Mutex;
use tandem_hal::{Clock, ErrorKind, MonoTime};
use tandem_io::{DeadlineWait, Woke};

use crate::frame::{CanFrame, UDP_FRAME_LEN};

/// A CAN bus the master or an emulated node sits on: it sends frames, and receives the frames
/// the other nodes send (never its own).
pub trait CanBus {
    /// The transport's error.
    type Error: tandem_hal::Error;

    /// Sends one frame.
    ///
    /// # Errors
    /// The transport's error (kind `Disconnected` when the bus is gone).
    fn send(&mut self, frame: &CanFrame) -> Result<(), Self::Error>;

    /// The next received frame, without waiting; `Ok(None)` when none waits.
    ///
    /// # Errors
    /// The transport's error (kind `Disconnected` when the bus is gone).
    fn try_recv(&mut self) -> Result<Option<CanFrame>, Self::Error>;
}

impl<T: CanBus + ?Sized> CanBus for &mut T {
    type Error = T::Error;
    fn send(&mut self, frame: &CanFrame) -> Result<(), T::Error> {
        (**self).send(frame)
    }
    fn try_recv(&mut self) -> Result<Option<CanFrame>, T::Error> {
        (**self).try_recv()
    }
}

impl<T: CanBus + ?Sized> CanBus for Box<T> {
    type Error = T::Error;
    fn send(&mut self, frame: &CanFrame) -> Result<(), T::Error> {
        (**self).send(frame)
    }
    fn try_recv(&mut self) -> Result<Option<CanFrame>, T::Error> {
        (**self).try_recv()
    }
}

/// An error of a transport.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BusError {
    /// A socket operation failed.
    #[error("CAN bus: {operation} failed")]
    Io {
        /// What the transport was doing (`bind 127.0.0.1:0`, `send to 127.0.0.1:4000`).
        operation: String,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// A SocketCAN interface could not be opened. On a kernel without CAN support (no AF_CAN,
    /// no `vcan` module, as on this project's CI machines: `docs/protocols/canopen.md` §1.2) every
    /// interface fails so; use [`MemBus`] or [`UdpBus`] there.
    #[error(
        "SocketCAN interface `{interface}` cannot be opened (is it up, and does this kernel have CAN support?)"
    )]
    NoCanInterface {
        /// The interface name given.
        interface: String,
        /// The operating system's error (ENODEV: no such interface; EAFNOSUPPORT: no CAN).
        #[source]
        source: std::io::Error,
    },
    /// The [`MemEndpoint`] is unplugged.
    #[error("in-memory CAN endpoint {endpoint} is unplugged")]
    Unplugged {
        /// The endpoint's index on its hub.
        endpoint: usize,
    },
}

impl tandem_hal::Error for BusError {
    fn kind(&self) -> ErrorKind {
        match self {
            BusError::Io { source, .. } if source.kind() == IoErrorKind::WouldBlock => {
                ErrorKind::Timeout
            }
            _ => ErrorKind::Disconnected,
        }
    }
}

impl BusError {
    fn io(operation: impl Into<String>) -> impl FnOnce(std::io::Error) -> BusError {
        let operation = operation.into();
        move |source| BusError::Io { operation, source }
    }
}

/// Counters of a transport since it was made.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[non_exhaustive]
pub struct BusStats {
    /// Frames sent (for [`UdpBus`]: per frame, not per peer).
    pub sent: u64,
    /// Frames received and handed out.
    pub received: u64,
    /// Input dropped as malformed (a datagram not of the 11-byte framing, an id beyond 11 bits,
    /// a length above 8; for SocketCAN: remote, error and extended-id frames).
    pub malformed: u64,
    /// Frames lost because a receive queue was full ([`MemBus`]) or a peer refused them.
    pub dropped: u64,
    /// Datagrams dropped because their sender is not a peer ([`UdpBus`] without peer
    /// learning).
    pub foreign: u64,
}

// ---------------------------------------------------------------------------------------
// MemBus

/// Frames one [`MemEndpoint`] may hold unread before newer ones are dropped (and counted): a
/// stalled reader must not grow memory without bound.
pub const MEM_QUEUE_CAPACITY: usize = 4096;

#[derive(Debug, Default)]
struct Slot {
    queue: VecDeque<CanFrame>,
    attached: bool,
    unplugged: bool,
    stats: BusStats,
}

#[derive(Debug, Default)]
struct Hub {
    slots: Vec<Slot>,
    /// Frames sent by anyone, in order.
    sent: u64,
}

/// An in-process broadcast CAN bus: the hub. [`endpoint`](MemBus::endpoint) gives nodes; a
/// frame one endpoint sends reaches every other attached endpoint (not itself), in send
/// order, at once. Clones share the hub.
#[derive(Clone, Debug, Default)]
pub struct MemBus {
    hub: Arc<Mutex<Hub>>,
}

impl MemBus {
    /// An empty bus.
    pub fn new() -> Self {
        Self::default()
    }

    /// A new endpoint on the bus; it receives only frames sent after it was made.
    pub fn endpoint(&self) -> MemEndpoint {
        let mut hub = self.hub.lock();
        let index = hub.slots.len();
        hub.slots.push(Slot {
            attached: true,
            ..Slot::default()
        });
        MemEndpoint {
            hub: Arc::clone(&self.hub),
            index,
        }
    }

    /// Puts a frame on the bus as if a node outside the test sent it: every attached endpoint
    /// receives it.
    pub fn inject(&self, frame: &CanFrame) {
        self.hub.lock().broadcast(None, frame);
    }

    /// Frames sent on the bus so far, by all endpoints and [`inject`](MemBus::inject).
    pub fn frames_sent(&self) -> u64 {
        self.hub.lock().sent
    }
}

impl Hub {
    fn broadcast(&mut self, from: Option<usize>, frame: &CanFrame) {
        self.sent += 1;
        for (i, slot) in self.slots.iter_mut().enumerate() {
            if Some(i) == from || !slot.attached || slot.unplugged {
                continue;
            }
            if slot.queue.len() >= MEM_QUEUE_CAPACITY {
                slot.stats.dropped += 1;
            } else {
                slot.queue.push_back(*frame);
            }
        }
    }
}

/// One node's connection to a [`MemBus`]. Dropping it detaches it from the hub.
#[derive(Debug)]
pub struct MemEndpoint {
    hub: Arc<Mutex<Hub>>,
    index: usize,
}

impl MemEndpoint {
    /// The endpoint's index on its hub, in creation order.
    pub fn index(&self) -> usize {
        self.index
    }

    /// Unplugs (`true`) or plugs back (`false`) the endpoint: while unplugged, `send` and
    /// `try_recv` fail with [`BusError::Unplugged`] and frames sent by others are lost, as on
    /// a pulled connector.
    pub fn set_unplugged(&self, unplugged: bool) {
        let mut hub = self.hub.lock();
        if let Some(slot) = hub.slots.get_mut(self.index) {
            slot.unplugged = unplugged;
            slot.queue.clear();
        }
    }

    /// This endpoint's counters.
    pub fn stats(&self) -> BusStats {
        self.hub
            .lock()
            .slots
            .get(self.index)
            .map(|s| s.stats)
            .unwrap_or_default()
    }
}

impl Drop for MemEndpoint {
    fn drop(&mut self) {
        if let Some(slot) = self.hub.lock().slots.get_mut(self.index) {
            slot.attached = false;
            slot.queue = VecDeque::new();
        }
    }
}

impl CanBus for MemEndpoint {
    type Error = BusError;

    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        let mut hub = self.hub.lock();
        match hub.slots.get_mut(self.index) {
            Some(slot) if !slot.unplugged => slot.stats.sent += 1,
            _ => {
                return Err(BusError::Unplugged {
                    endpoint: self.index,
                });
            }
        }
        hub.broadcast(Some(self.index), frame);
        Ok(())
    }

    fn try_recv(&mut self) -> Result<Option<CanFrame>, BusError> {
        let mut hub = self.hub.lock();
        match hub.slots.get_mut(self.index) {
            Some(slot) if !slot.unplugged => {
                let frame = slot.queue.pop_front();
                if frame.is_some() {
                    slot.stats.received += 1;
                }
                Ok(frame)
            }
            _ => Err(BusError::Unplugged {
                endpoint: self.index,
            }),
        }
    }
}

// ---------------------------------------------------------------------------------------
// UdpBus

/// Datagrams one [`UdpBus::try_recv`] reads and drops at most (malformed, foreign or refused)
/// before it returns `Ok(None)`: a flood must not hold the caller's loop, whose SYNC, RPDOs and
/// heartbeat are due (`docs/protocols/canopen.md` §1.3).
pub const UDP_MAX_SKIPPED_PER_RECV: usize = 16;

/// CAN over UDP: each frame is one 11-byte datagram `struct.pack('<HB8s', id, len, data)`
/// (`docs/protocols/canopen.md` §1.3), sent to every peer; only datagrams from a peer are
/// received unless [`learn_peers`](UdpBus::learn_peers) is on (others are counted in
/// [`BusStats::foreign`] and dropped). Malformed datagrams are counted
/// ([`BusStats::malformed`]) and dropped. Meant for loopback
/// (a Python `canopen.Network` subclass as the peer, or emulators in other processes); UDP
/// may drop or reorder frames elsewhere, which CANopen does not expect.
#[derive(Debug)]
pub struct UdpBus {
    socket: UdpSocket,
    peers: Vec<SocketAddr>,
    learn_peers: bool,
    stats: BusStats,
}

impl UdpBus {
    /// Binds a non-blocking socket to `local` (port 0: any free port), with no peers yet.
    ///
    /// # Errors
    /// [`BusError::Io`] when the socket cannot be bound.
    pub fn bind(local: SocketAddr) -> Result<Self, BusError> {
        let socket = UdpSocket::bind(local).map_err(BusError::io(format!("bind {local}")))?;
        socket
            .set_nonblocking(true)
            .map_err(BusError::io("make the UDP socket non-blocking"))?;
        Ok(UdpBus {
            socket,
            peers: Vec::new(),
            learn_peers: false,
            stats: BusStats::default(),
        })
    }

    /// Binds like [`bind`](UdpBus::bind) and adds `peers`.
    ///
    /// # Errors
    /// As [`bind`](UdpBus::bind).
    pub fn with_peers(local: SocketAddr, peers: &[SocketAddr]) -> Result<Self, BusError> {
        let mut bus = Self::bind(local)?;
        for peer in peers {
            bus.add_peer(*peer);
        }
        Ok(bus)
    }

    /// Adds a peer every frame is sent to (once, however often it is added).
    pub fn add_peer(&mut self, peer: SocketAddr) {
        if !self.peers.contains(&peer) {
            self.peers.push(peer);
        }
    }

    /// Makes every sender of a valid frame a peer from then on (an emulator that answers
    /// whoever talks to it, so the other side may bind any free port). Off by default: only
    /// the peers given are heard.
    pub fn learn_peers(&mut self, on: bool) {
        self.learn_peers = on;
    }

    /// The peers, in the order added.
    pub fn peers(&self) -> &[SocketAddr] {
        &self.peers
    }

    /// The local address (with the port the system chose for port 0).
    ///
    /// # Errors
    /// [`BusError::Io`] if the operating system cannot say.
    pub fn local_addr(&self) -> Result<SocketAddr, BusError> {
        self.socket
            .local_addr()
            .map_err(BusError::io("read the UDP socket's address"))
    }

    /// The counters.
    pub fn stats(&self) -> BusStats {
        self.stats
    }

    /// Blocks until a datagram is waiting (it is left for the next
    /// [`try_recv`](CanBus::try_recv)) or `deadline` on `clock` comes: the wait of a loop
    /// around the bus with deadlines of its own (heartbeat, SYNC, TPDO event timers). `wait` is
    /// the loop's reusable timer; the deadline is absolute, so time lost before the call
    /// shortens the wait instead of shifting the loop's grid.
    ///
    /// # Errors
    /// [`BusError::Io`] when the socket or the timer fails.
    pub fn wait_until(
        &self,
        wait: &mut DeadlineWait,
        clock: &dyn Clock,
        deadline: MonoTime,
    ) -> Result<Woke, BusError> {
        wait.until(&[self.socket.as_fd()], clock, deadline)
            .map_err(BusError::io("wait for a frame"))
    }

    /// Blocks until a datagram is waiting (it is left for the next
    /// [`try_recv`](CanBus::try_recv)) or `wait` has passed (at least 50 us): a one-shot wait
    /// with no deadline to keep (a test waiting for an answer). A loop with deadlines uses
    /// [`wait_until`](Self::wait_until).
    ///
    /// # Errors
    /// [`BusError::Io`] when the socket fails.
    pub fn wait_readable(&self, wait: core::time::Duration) -> Result<(), BusError> {
        tandem_io::net::wait_readable(&self.socket, wait, core::time::Duration::from_micros(50))
            .map_err(BusError::io("wait for a frame"))
    }
}

/// The socket, for a loop that waits on it together with other inputs
/// ([`DeadlineWait`] with several fds).
impl AsFd for UdpBus {
    fn as_fd(&self) -> BorrowedFd<'_> {
        self.socket.as_fd()
    }
}

impl CanBus for UdpBus {
    type Error = BusError;

    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        let datagram = frame.to_udp();
        let mut first_error = None;
        for peer in &self.peers {
            if let Err(e) = self.socket.send_to(&datagram, peer) {
                self.stats.dropped += 1;
                if first_error.is_none() {
                    first_error = Some(BusError::Io {
                        operation: format!("send a frame to {peer}"),
                        source: e,
                    });
                }
            }
        }
        self.stats.sent += 1;
        first_error.map_or(Ok(()), Err)
    }

    fn try_recv(&mut self) -> Result<Option<CanFrame>, BusError> {
        // One byte more than a frame, to see an oversized datagram as oversized.
        let mut buffer = [0u8; UDP_FRAME_LEN + 1];
        for _ in 0..UDP_MAX_SKIPPED_PER_RECV {
            match self.socket.recv_from(&mut buffer) {
                Ok((_, from)) if !self.learn_peers && !self.peers.contains(&from) => {
                    self.stats.foreign += 1;
                }
                Ok((len, from)) => {
                    let datagram = buffer.get(..len).unwrap_or(&[]);
                    match CanFrame::from_udp(datagram) {
                        Ok(frame) => {
                            self.stats.received += 1;
                            if self.learn_peers {
                                self.add_peer(from);
                            }
                            return Ok(Some(frame));
                        }
                        Err(_) => self.stats.malformed += 1,
                    }
                }
                Err(e) if e.kind() == IoErrorKind::WouldBlock => return Ok(None),
                Err(e) if e.kind() == IoErrorKind::Interrupted => {}
                // An ICMP port-unreachable from a peer that is not up yet: not our input.
                Err(e)
                    if matches!(
                        e.kind(),
                        IoErrorKind::ConnectionRefused | IoErrorKind::ConnectionReset
                    ) =>
                {
                    self.stats.dropped += 1;
                }
                Err(e) => {
                    return Err(BusError::Io {
                        operation: "receive a frame".to_string(),
                        source: e,
                    });
                }
            }
        }
        // The rest waits for the next call.
        Ok(None)
    }
}

// ---------------------------------------------------------------------------------------
// SocketCanBus

/// Linux SocketCAN (the `socketcan` crate, `docs/protocols/canopen.md` §1.1), non-blocking, classic
/// frames with 11-bit ids. Remote, error and extended-id frames are counted as malformed and
/// skipped.
///
/// It compiles everywhere this workspace builds but needs a kernel with CAN: on the project's
/// CI machines there is neither AF_CAN nor `vcan`, so [`open`](SocketCanBus::open) fails with
/// [`BusError::NoCanInterface`] and only that is tested.
#[derive(Debug)]
pub struct SocketCanBus {
    socket: socketcan::CanSocket,
    interface: String,
    stats: BusStats,
}

impl SocketCanBus {
    /// Opens `interface` (for example `can0` or `vcan0`) and makes it non-blocking.
    ///
    /// # Errors
    /// [`BusError::NoCanInterface`] when the interface does not exist or the kernel has no
    /// CAN; [`BusError::Io`] when the socket cannot be made non-blocking.
    pub fn open(interface: &str) -> Result<Self, BusError> {
        use socketcan::Socket;
        let socket =
            socketcan::CanSocket::open(interface).map_err(|source| BusError::NoCanInterface {
                interface: interface.to_string(),
                source,
            })?;
        socket
            .set_nonblocking(true)
            .map_err(BusError::io(format!("make {interface} non-blocking")))?;
        Ok(SocketCanBus {
            socket,
            interface: interface.to_string(),
            stats: BusStats::default(),
        })
    }

    /// The interface name.
    pub fn interface(&self) -> &str {
        &self.interface
    }

    /// The counters.
    pub fn stats(&self) -> BusStats {
        self.stats
    }
}

impl CanBus for SocketCanBus {
    type Error = BusError;

    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        use socketcan::{EmbeddedFrame, Socket, StandardId};
        // `CanFrame` holds a valid 11-bit id and at most 8 bytes, so both conversions succeed;
        // a failure would be a bug, reported rather than panicking.
        let invalid = || BusError::Io {
            operation: format!("build the SocketCAN frame for {frame}"),
            source: std::io::Error::from(IoErrorKind::InvalidInput),
        };
        let id = StandardId::new(frame.id()).ok_or_else(invalid)?;
        let out = socketcan::CanFrame::new(id, frame.data()).ok_or_else(invalid)?;
        self.socket
            .write_frame(&out)
            .map_err(BusError::io(format!("write {frame} to {}", self.interface)))?;
        self.stats.sent += 1;
        Ok(())
    }

    fn try_recv(&mut self) -> Result<Option<CanFrame>, BusError> {
        use socketcan::{EmbeddedFrame, Id, Socket};
        loop {
            match self.socket.read_frame() {
                Ok(socketcan::CanFrame::Data(data)) => {
                    let frame = match data.id() {
                        Id::Standard(id) => CanFrame::new(id.as_raw(), data.data()).ok(),
                        Id::Extended(_) => None,
                    };
                    match frame {
                        Some(frame) => {
                            self.stats.received += 1;
                            return Ok(Some(frame));
                        }
                        None => self.stats.malformed += 1,
                    }
                }
                Ok(_) => self.stats.malformed += 1,
                Err(e) if e.kind() == IoErrorKind::WouldBlock => return Ok(None),
                Err(e) if e.kind() == IoErrorKind::Interrupted => {}
                Err(e) => {
                    return Err(BusError::Io {
                        operation: format!("read from {}", self.interface),
                        source: e,
                    });
                }
            }
        }
    }
}
