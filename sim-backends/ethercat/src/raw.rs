//! The AF_PACKET front-end of the EtherCAT emulator: emulated SubDevices answering a real master
//! over a real (usually veth) interface (`docs/protocols/ethercat.md` §3.7 (2)).
//!
//! [`RawEthernet`] is a raw layer-2 socket bound to one interface. [`serve_raw`] loops on it and
//! hands every EtherCAT frame from a master to a frame processor (for example
//! [`chain`](super::chain()) over a few [`Esc`](super::Esc)s), sending the modified frame back;
//! [`serve_raw_idle`] also runs a periodic duty (the SM watchdog, the DC clock of
//! [`EmulatedChain::advance`](crate::EmulatedChain::advance)) on absolute deadlines.
//!
//! Decisions worth knowing:
//!
//! * The socket is opened here (`socket(AF_PACKET, SOCK_RAW | SOCK_NONBLOCK, ETH_P_ALL)`, bound
//!   to the interface, promiscuous membership), not through `pnet_datalink`: pnet waits in
//!   `poll(2)` with a timeout in whole milliseconds and exposes no descriptor, so a periodic
//!   duty between frames would run on that rounded timeout. Here the descriptor is waited on
//!   with [`tandem_io::DeadlineWait`] (a `timerfd` at an absolute `CLOCK_MONOTONIC` time, polled
//!   with the socket), so the loop wakes at the frame or at the deadline, whichever comes first.
//!   The few system calls without a safe wrapper in the dependencies (socket, bind, setsockopt,
//!   recv, send) sit in one private module, each with its safety argument.
//! * The socket listens with `ETH_P_ALL`, so it receives every frame on the interface, and
//!   also the frames **other sockets on the same interface send** (outgoing frames are tapped to
//!   every `ETH_P_ALL` socket but the sender; checked on a veth pair: a socket does not get its
//!   own transmissions back, a second socket on the same end does). [`RawEthernet::recv`]
//!   therefore keeps only EtherType 0x88A4 and counts the rest, and [`serve_raw`] additionally
//!   ignores frames whose source MAC has the locally administered bit (0x02 of the first byte)
//!   set: those are replies, because an emulator sets exactly that bit when it answers
//!   (`docs/protocols/ethercat.md` §1.3, §3.1), and a master (ethercrab sends from
//!   `10:10:10:10:10:10`) never sets it. Without that filter two emulators on one interface, or
//!   an emulator next to any other raw sender of replies, would answer each other's replies
//!   forever.
//! * [`RawEthernet::recv`] gives up after [`MAX_FILTERED_PER_RECV`] filtered frames and returns
//!   `None` as if it had timed out, so a flood of foreign traffic cannot keep it from returning.
//! * Opening needs `CAP_NET_RAW` (root, or `setcap cap_net_raw=pe` on the binary); without it
//!   [`RawEthernet::open`] returns [`RawLinkError::PermissionDenied`] saying so.

use core::time::Duration;
use std::io;
use std::os::fd::{AsFd, BorrowedFd, OwnedFd};
use std::sync::atomic::{AtomicBool, Ordering};

use tandem_hal::{Clock, MonoTime};
use tandem_io::{DeadlineWait, Woke};
use thiserror::Error;

use super::frame::{ETH_HEADER_LEN, ETHERTYPE_ETHERCAT};

/// Largest Ethernet frame [`serve_raw`] accepts, bytes without FCS (1500-byte MTU + 14-byte
/// header + a VLAN tag's worth of slack). EtherCAT frames are at most 1514 bytes.
pub const MAX_FRAME_LEN: usize = 1518;

/// How many non-EtherCAT frames one [`RawEthernet::recv`] call skips before returning `None`.
pub const MAX_FILTERED_PER_RECV: u32 = 64;

/// Bit of the source MAC's first byte that marks a reply (locally administered address,
/// `docs/protocols/ethercat.md` §3.1).
const REPLY_MAC_BIT: u8 = 0x02;

/// Why a raw link operation failed.
#[derive(Debug, Error)]
pub enum RawLinkError {
    /// No interface of that name exists in the calling thread's network namespace.
    #[error("network interface {iface:?} not found (available: {available:?})")]
    InterfaceNotFound {
        /// The name asked for.
        iface: String,
        /// The interfaces that do exist, to spot a typo or a wrong namespace.
        available: Vec<String>,
    },
    /// The kernel refused the raw socket.
    #[error(
        "opening a raw AF_PACKET socket on {iface:?} was refused; it needs CAP_NET_RAW: \
         run as root or `setcap cap_net_raw=pe` on the binary"
    )]
    PermissionDenied {
        /// The interface being opened.
        iface: String,
        /// The OS error (EPERM or EACCES).
        source: io::Error,
    },
    /// Any other OS error.
    #[error("{operation} on {iface:?} failed")]
    Io {
        /// What was being done: "open", "wait", "recv" or "send".
        operation: &'static str,
        /// The interface.
        iface: String,
        /// The OS error.
        source: io::Error,
    },
    /// A received EtherCAT frame does not fit the caller's buffer; it was dropped.
    #[error("received a {len}-byte frame into a {capacity}-byte buffer; dropped")]
    FrameTooLong {
        /// The frame's length, bytes.
        len: usize,
        /// The buffer's length, bytes.
        capacity: usize,
    },
}

/// A raw layer-2 socket on one network interface, keeping only EtherCAT frames (EtherType
/// 0x88A4) on receive. See the module docs for what it sees.
#[derive(Debug)]
pub struct RawEthernet {
    iface: String,
    socket: OwnedFd,
    wait: DeadlineWait,
    read_timeout: Duration,
    ignored_non_ethercat: u64,
}

/// What one raw receive produced.
enum Received {
    /// Nothing is waiting on the socket.
    Nothing,
    /// An EtherCAT frame of this many bytes is at the start of the buffer.
    EtherCat(usize),
    /// A frame with another EtherType (or too short to have one) was dropped.
    Other,
}

impl RawEthernet {
    /// Opens `iface` (looked up in the calling thread's network namespace) with `read_timeout`
    /// as the longest one [`recv`](Self::recv) waits (any length: the wait is a timer, not a
    /// poll timeout in milliseconds).
    ///
    /// # Errors
    /// [`RawLinkError::InterfaceNotFound`], [`RawLinkError::PermissionDenied`] without
    /// `CAP_NET_RAW`, or [`RawLinkError::Io`] for any other refusal.
    pub fn open(iface: &str, read_timeout: Duration) -> Result<RawEthernet, RawLinkError> {
        let Some(ifindex) = sys::ifindex(iface) else {
            return Err(RawLinkError::InterfaceNotFound {
                iface: iface.to_owned(),
                available: pnet_datalink::interfaces()
                    .into_iter()
                    .map(|i| i.name)
                    .collect(),
            });
        };
        let io_error = |operation: &'static str| {
            move |source: io::Error| {
                if source.kind() == io::ErrorKind::PermissionDenied {
                    RawLinkError::PermissionDenied {
                        iface: iface.to_owned(),
                        source,
                    }
                } else {
                    RawLinkError::Io {
                        operation,
                        iface: iface.to_owned(),
                        source,
                    }
                }
            }
        };
        // Promiscuous: an emulator must see frames addressed to any MAC (ethercrab
        // broadcasts, other masters may not).
        let socket = sys::packet_socket(ifindex).map_err(io_error("open"))?;
        let wait = DeadlineWait::new().map_err(io_error("open"))?;
        Ok(RawEthernet {
            iface: iface.to_owned(),
            socket,
            wait,
            read_timeout,
            ignored_non_ethercat: 0,
        })
    }

    /// The interface name this link was opened on.
    pub fn iface(&self) -> &str {
        &self.iface
    }

    /// The socket, to wait on together with other inputs (readable when a frame is waiting).
    pub fn as_fd(&self) -> BorrowedFd<'_> {
        self.socket.as_fd()
    }

    /// Frames with another EtherType (or shorter than an Ethernet header) dropped so far.
    pub fn ignored_non_ethercat(&self) -> u64 {
        self.ignored_non_ethercat
    }

    /// Waits up to the read timeout for an EtherCAT frame and copies it to the start of `buf`:
    /// `Some(length in bytes)`, or `None` on timeout (or after [`MAX_FILTERED_PER_RECV`] dropped
    /// foreign frames). Includes frames other sockets on the interface send, not this one's own
    /// (module docs).
    ///
    /// # Errors
    /// A frame longer than `buf` is dropped with [`RawLinkError::FrameTooLong`] (the link
    /// stays usable); a failed wait or receive is [`RawLinkError::Io`].
    pub fn recv(&mut self, buf: &mut [u8]) -> Result<Option<usize>, RawLinkError> {
        let mut waited = false;
        let mut filtered = 0u32;
        while filtered < MAX_FILTERED_PER_RECV {
            match self.recv_one(buf)? {
                Received::EtherCat(n) => return Ok(Some(n)),
                Received::Other => filtered += 1,
                Received::Nothing if waited => return Ok(None),
                Received::Nothing => {
                    let fd = self.socket.as_fd();
                    let woke = self
                        .wait
                        .for_at_most(&[fd], self.read_timeout)
                        .map_err(|source| self.io("wait", source))?;
                    // A signal counts as the timeout: the caller loops anyway.
                    if woke != Woke::Input {
                        return Ok(None);
                    }
                    waited = true;
                }
            }
        }
        Ok(None)
    }

    fn io(&self, operation: &'static str, source: io::Error) -> RawLinkError {
        RawLinkError::Io {
            operation,
            iface: self.iface.clone(),
            source,
        }
    }

    /// One non-blocking receive, counting a foreign frame.
    fn recv_one(&mut self, buf: &mut [u8]) -> Result<Received, RawLinkError> {
        let len = match sys::recv(self.socket.as_fd(), buf) {
            Ok(len) => len,
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted
                ) =>
            {
                return Ok(Received::Nothing);
            }
            Err(source) => return Err(self.io("recv", source)),
        };
        let ethertype = buf
            .get(ETH_HEADER_LEN - 2..ETH_HEADER_LEN)
            .filter(|_| len >= ETH_HEADER_LEN)
            .and_then(|t| <[u8; 2]>::try_from(t).ok())
            .map(u16::from_be_bytes);
        if ethertype != Some(ETHERTYPE_ETHERCAT) {
            self.ignored_non_ethercat = self.ignored_non_ethercat.saturating_add(1);
            return Ok(Received::Other);
        }
        if len > buf.len() {
            return Err(RawLinkError::FrameTooLong {
                len,
                capacity: buf.len(),
            });
        }
        Ok(Received::EtherCat(len))
    }

    /// Sends one complete Ethernet frame (headers included, no FCS), without blocking.
    ///
    /// # Errors
    /// [`RawLinkError::Io`] when the kernel refuses it (a full socket buffer included).
    pub fn send(&mut self, frame: &[u8]) -> Result<(), RawLinkError> {
        match sys::send(self.socket.as_fd(), frame) {
            Ok(n) if n == frame.len() => Ok(()),
            Ok(n) => Err(self.io(
                "send",
                io::Error::other(format!("{n} of {} bytes sent", frame.len())),
            )),
            Err(source) => Err(self.io("send", source)),
        }
    }
}

/// What [`serve_raw`] did, frame counts since it started.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RawServeStats {
    /// Every frame received from the interface, foreign ones included.
    pub frames_seen: u64,
    /// EtherCAT frames from a master that `process` answered and that were sent back.
    pub served: u64,
    /// EtherCAT frames from a master that `process` declined (returned false); nothing sent.
    pub declined: u64,
    /// Frames with another EtherType, or too short for an Ethernet header.
    pub ignored_non_ethercat: u64,
    /// EtherCAT frames whose source MAC has bit 0x02 set: replies (sent by another socket on the
    /// same interface, or by a master that should not have set the bit), never answered.
    pub ignored_replies: u64,
    /// EtherCAT frames longer than [`MAX_FRAME_LEN`], dropped.
    pub oversized: u64,
    /// Replies whose send failed (the loop keeps serving).
    pub send_errors: u64,
    /// Periodic duties run by [`serve_raw_idle`].
    pub ticks: u64,
}

/// Serves frames until `stop` is set: each EtherCAT frame from a master (source MAC bit 0x02
/// clear, module docs) goes through `process`, which modifies it in place; when it returns true
/// the modified frame is sent back on the same link (`docs/protocols/ethercat.md` §3.1). `stop`
/// is checked after every frame and at least once per read timeout. A failed send is counted
/// and serving goes on; a failed receive ends the loop with the error. One frame buffer is
/// allocated up front, none per frame.
///
/// # Errors
/// The first failed wait or receive ([`RawLinkError::Io`]).
pub fn serve_raw(
    link: &mut RawEthernet,
    stop: &AtomicBool,
    mut process: impl FnMut(&mut [u8]) -> bool,
) -> Result<RawServeStats, RawLinkError> {
    let mut stats = RawServeStats::default();
    let mut buf = vec![0u8; MAX_FRAME_LEN];
    while !stop.load(Ordering::Acquire) {
        if !serve_one(link, &mut buf, &mut stats, &mut process)? {
            let timeout = link.read_timeout;
            let fd = link.socket.as_fd();
            link.wait
                .for_at_most(&[fd], timeout)
                .map_err(|source| link.io("wait", source))?;
        }
    }
    Ok(stats)
}

/// [`serve_raw`], and `idle(now)` every `tick` on `clock`, at absolute deadlines (start + k x
/// tick; a deadline missed by more than a tick is skipped, not run in a burst): where a chain
/// moves on without frames ([`EmulatedChain::advance`](crate::EmulatedChain::advance)), so that
/// the SM watchdog of a master gone silent expires within one tick of its period
/// (`docs/protocols/ethercat.md` §3.8). The loop waits for the socket and the next deadline
/// together ([`DeadlineWait`]), so neither a frame nor a deadline waits for the other. `stop`
/// is checked at every frame and every tick.
///
/// # Errors
/// The first failed wait or receive ([`RawLinkError::Io`]).
pub fn serve_raw_idle(
    link: &mut RawEthernet,
    stop: &AtomicBool,
    clock: &dyn Clock,
    tick: Duration,
    mut process: impl FnMut(&mut [u8]) -> bool,
    mut idle: impl FnMut(MonoTime),
) -> Result<RawServeStats, RawLinkError> {
    let mut stats = RawServeStats::default();
    let mut buf = vec![0u8; MAX_FRAME_LEN];
    let tick = tick.max(Duration::from_micros(1));
    let mut next = clock.now() + tick;
    while !stop.load(Ordering::Acquire) {
        // Every frame waiting first, then the duty if its deadline came.
        while serve_one(link, &mut buf, &mut stats, &mut process)? {
            if stop.load(Ordering::Acquire) {
                return Ok(stats);
            }
        }
        let now = clock.now();
        if now >= next {
            idle(now);
            next += tick;
            if now >= next {
                next = now + tick;
            }
            stats.ticks += 1;
        }
        let fd = link.socket.as_fd();
        link.wait
            .until(&[fd], clock, next)
            .map_err(|source| link.io("wait", source))?;
    }
    Ok(stats)
}

/// Receives and serves at most one frame without blocking; `false` when none was waiting.
fn serve_one(
    link: &mut RawEthernet,
    buf: &mut [u8],
    stats: &mut RawServeStats,
    process: &mut impl FnMut(&mut [u8]) -> bool,
) -> Result<bool, RawLinkError> {
    let len = match link.recv_one(buf) {
        Ok(Received::Nothing) => return Ok(false),
        Ok(Received::Other) => {
            stats.frames_seen += 1;
            stats.ignored_non_ethercat += 1;
            return Ok(true);
        }
        Ok(Received::EtherCat(len)) => len,
        Err(RawLinkError::FrameTooLong { .. }) => {
            stats.frames_seen += 1;
            stats.oversized += 1;
            return Ok(true);
        }
        Err(e) => return Err(e),
    };
    stats.frames_seen += 1;
    let Some(frame) = buf.get_mut(..len) else {
        return Ok(true);
    };
    // Source MAC starts at byte 6; the EtherType check guarantees 14 bytes.
    if frame.get(6).is_some_and(|b| b & REPLY_MAC_BIT != 0) {
        stats.ignored_replies += 1;
        return Ok(true);
    }
    if !process(frame) {
        stats.declined += 1;
        return Ok(true);
    }
    match link.send(frame) {
        Ok(()) => stats.served += 1,
        Err(_) => stats.send_errors += 1,
    }
    Ok(true)
}

/// The system calls of the raw socket that the dependencies wrap in no safe function.
#[allow(unsafe_code)]
mod sys {
    use std::ffi::CString;
    use std::io;
    use std::os::fd::{AsRawFd, BorrowedFd, FromRawFd, OwnedFd};

    /// `ETH_P_ALL` in network byte order, as `socket` and `sockaddr_ll` take it.
    const ETH_P_ALL_BE: u16 = (libc::ETH_P_ALL as u16).to_be();

    /// The index of interface `name` in the calling thread's network namespace.
    pub(super) fn ifindex(name: &str) -> Option<u32> {
        let name = CString::new(name).ok()?;
        // SAFETY: `name` is a valid NUL-terminated string that outlives the call.
        let index = unsafe { libc::if_nametoindex(name.as_ptr()) };
        (index != 0).then_some(index)
    }

    /// A non-blocking `AF_PACKET` raw socket for every protocol, bound to `ifindex`, in
    /// promiscuous membership.
    pub(super) fn packet_socket(ifindex: u32) -> io::Result<OwnedFd> {
        // SAFETY: plain system call with constant arguments; a negative result is checked.
        let fd = unsafe {
            libc::socket(
                libc::AF_PACKET,
                libc::SOCK_RAW | libc::SOCK_NONBLOCK | libc::SOCK_CLOEXEC,
                libc::c_int::from(ETH_P_ALL_BE),
            )
        };
        if fd < 0 {
            return Err(io::Error::last_os_error());
        }
        // SAFETY: `fd` was just returned by `socket` and is owned by nothing else.
        let socket = unsafe { OwnedFd::from_raw_fd(fd) };
        let ifindex = libc::c_int::try_from(ifindex)
            .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "interface index"))?;
        // SAFETY: an all-zero `sockaddr_ll` is a valid value of this plain C struct.
        let mut addr: libc::sockaddr_ll = unsafe { core::mem::zeroed() };
        addr.sll_family = libc::AF_PACKET as libc::c_ushort;
        addr.sll_protocol = ETH_P_ALL_BE;
        addr.sll_ifindex = ifindex;
        // SAFETY: `addr` is a valid `sockaddr_ll` and the length passed is its size.
        let rc = unsafe {
            libc::bind(
                socket.as_raw_fd(),
                (&raw const addr).cast::<libc::sockaddr>(),
                core::mem::size_of::<libc::sockaddr_ll>() as libc::socklen_t,
            )
        };
        if rc != 0 {
            return Err(io::Error::last_os_error());
        }
        // SAFETY: an all-zero `packet_mreq` is a valid value of this plain C struct.
        let mut mreq: libc::packet_mreq = unsafe { core::mem::zeroed() };
        mreq.mr_ifindex = ifindex;
        mreq.mr_type = libc::PACKET_MR_PROMISC as libc::c_ushort;
        // SAFETY: `mreq` is a valid `packet_mreq` and the length passed is its size.
        let rc = unsafe {
            libc::setsockopt(
                socket.as_raw_fd(),
                libc::SOL_PACKET,
                libc::PACKET_ADD_MEMBERSHIP,
                (&raw const mreq).cast::<libc::c_void>(),
                core::mem::size_of::<libc::packet_mreq>() as libc::socklen_t,
            )
        };
        if rc != 0 {
            return Err(io::Error::last_os_error());
        }
        Ok(socket)
    }

    /// One non-blocking receive into `buf`: the frame's whole length (`MSG_TRUNC`), which is
    /// more than `buf.len()` when it was cut.
    pub(super) fn recv(fd: BorrowedFd<'_>, buf: &mut [u8]) -> io::Result<usize> {
        // SAFETY: `buf` is valid for writes of `buf.len()` bytes for the whole call.
        let n = unsafe {
            libc::recv(
                fd.as_raw_fd(),
                buf.as_mut_ptr().cast::<libc::c_void>(),
                buf.len(),
                libc::MSG_TRUNC | libc::MSG_DONTWAIT,
            )
        };
        usize::try_from(n).map_err(|_| io::Error::last_os_error())
    }

    /// One non-blocking send of `frame` on the bound interface.
    pub(super) fn send(fd: BorrowedFd<'_>, frame: &[u8]) -> io::Result<usize> {
        // SAFETY: `frame` is valid for reads of `frame.len()` bytes for the whole call.
        let n = unsafe {
            libc::send(
                fd.as_raw_fd(),
                frame.as_ptr().cast::<libc::c_void>(),
                frame.len(),
                libc::MSG_DONTWAIT,
            )
        };
        usize::try_from(n).map_err(|_| io::Error::last_os_error())
    }
}
