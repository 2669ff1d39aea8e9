//! The AF_PACKET front-end of the EtherCAT emulator: emulated SubDevices answering a real master
//! over a real (usually veth) interface (`docs/protocols/ethercat.md` §3.7 (2)).
//!
//! [`RawEthernet`] is a raw layer-2 socket bound to one interface, built on `pnet_datalink` so
//! that this crate stays free of `unsafe`. [`serve_raw`] loops on it and hands every EtherCAT
//! frame from a master to a frame processor (for example [`chain`](super::chain()) over a few
//! [`Esc`](super::Esc)s), sending the modified frame back.
//!
//! Decisions worth knowing:
//!
//! * `pnet_datalink` opens its `AF_PACKET` socket with `ETH_P_ALL`, not with EtherType 0x88A4 as
//!   ethercrab does (`docs/protocols/ethercat.md` §2.2), so it receives every frame on the interface, and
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
//! * Timeouts are passed to `poll(2)` in whole milliseconds; a timeout below 1 ms is raised to
//!   1 ms, since 0 would make every receive a busy poll. The receive loop wakes at least once per
//!   timeout, which is when [`serve_raw`] looks at its stop flag: no sleeps, no clock.
//! * [`RawEthernet::recv`] gives up after [`MAX_FILTERED_PER_RECV`] filtered frames and returns
//!   `None` as if it had timed out, so a flood of foreign traffic cannot keep it from returning
//!   (a clock-based deadline would need `Instant::now`, which the house rules keep out of library
//!   code).
//! * Opening needs `CAP_NET_RAW` (root, or `setcap cap_net_raw=pe` on the binary); without it
//!   [`RawEthernet::open`] returns [`RawLinkError::PermissionDenied`] saying so.

use core::time::Duration;
use std::io;
use std::sync::atomic::{AtomicBool, Ordering};

use pnet_datalink::{Channel, ChannelType, Config, DataLinkReceiver, DataLinkSender};
use thiserror::Error;

use super::frame::{ETH_HEADER_LEN, ETHERTYPE_ETHERCAT};

/// Largest Ethernet frame [`serve_raw`] accepts, bytes without FCS (1500-byte MTU + 14-byte
/// header + a VLAN tag's worth of slack). EtherCAT frames are at most 1514 bytes.
pub const MAX_FRAME_LEN: usize = 1518;

/// How many non-EtherCAT frames one [`RawEthernet::recv`] call skips before returning `None`.
pub const MAX_FILTERED_PER_RECV: u32 = 64;

/// pnet's own receive buffer, bytes: larger than any frame a 1500-MTU veth delivers, so that
/// `recvfrom` never truncates silently and [`RawLinkError::FrameTooLong`] can be reported.
const PNET_BUFFER_LEN: usize = 16 * 1024;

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
        "opening a raw AF_PACKET socket on {iface:?} was refused ({source}); it needs CAP_NET_RAW: \
         run as root or `setcap cap_net_raw=pe` on the binary"
    )]
    PermissionDenied {
        /// The interface being opened.
        iface: String,
        /// The OS error (EPERM or EACCES).
        source: io::Error,
    },
    /// Any other OS error.
    #[error("{operation} on {iface:?} failed: {source}")]
    Io {
        /// What was being done: "open", "recv" or "send".
        operation: &'static str,
        /// The interface.
        iface: String,
        /// The OS error.
        source: io::Error,
    },
    /// pnet returned a channel kind other than Ethernet (never on Linux).
    #[error("pnet_datalink returned a non-Ethernet channel for {iface:?}")]
    UnsupportedChannel {
        /// The interface.
        iface: String,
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
pub struct RawEthernet {
    iface: String,
    tx: Box<dyn DataLinkSender>,
    rx: Box<dyn DataLinkReceiver>,
    ignored_non_ethercat: u64,
}

impl core::fmt::Debug for RawEthernet {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("RawEthernet")
            .field("iface", &self.iface)
            .field("ignored_non_ethercat", &self.ignored_non_ethercat)
            .finish_non_exhaustive()
    }
}

/// What one raw receive produced.
enum Received {
    /// Nothing arrived within the timeout.
    Timeout,
    /// An EtherCAT frame of this many bytes is at the start of the buffer.
    EtherCat(usize),
    /// A frame with another EtherType (or too short to have one) was dropped.
    Other,
}

impl RawEthernet {
    /// Opens `iface` (looked up in the calling thread's network namespace) with `read_timeout`
    /// as the longest one [`recv`](Self::recv) or [`send`](Self::send) blocks (rounded down to
    /// whole milliseconds, at least 1 ms).
    pub fn open(iface: &str, read_timeout: Duration) -> Result<RawEthernet, RawLinkError> {
        let interfaces = pnet_datalink::interfaces();
        let Some(interface) = interfaces.iter().find(|i| i.name == iface) else {
            return Err(RawLinkError::InterfaceNotFound {
                iface: iface.to_owned(),
                available: interfaces.into_iter().map(|i| i.name).collect(),
            });
        };
        let timeout = read_timeout.max(Duration::from_millis(1));
        let config = Config {
            write_buffer_size: PNET_BUFFER_LEN,
            read_buffer_size: PNET_BUFFER_LEN,
            read_timeout: Some(timeout),
            write_timeout: Some(timeout),
            channel_type: ChannelType::Layer2,
            // Promiscuous: an emulator must see frames addressed to any MAC (ethercrab
            // broadcasts, other masters may not).
            promiscuous: true,
            ..Config::default()
        };
        match pnet_datalink::channel(interface, config) {
            Ok(Channel::Ethernet(tx, rx)) => Ok(RawEthernet {
                iface: iface.to_owned(),
                tx,
                rx,
                ignored_non_ethercat: 0,
            }),
            Ok(_) => Err(RawLinkError::UnsupportedChannel {
                iface: iface.to_owned(),
            }),
            Err(source) if source.kind() == io::ErrorKind::PermissionDenied => {
                Err(RawLinkError::PermissionDenied {
                    iface: iface.to_owned(),
                    source,
                })
            }
            Err(source) => Err(RawLinkError::Io {
                operation: "open",
                iface: iface.to_owned(),
                source,
            }),
        }
    }

    /// The interface name this link was opened on.
    pub fn iface(&self) -> &str {
        &self.iface
    }

    /// Frames with another EtherType (or shorter than an Ethernet header) dropped so far.
    pub fn ignored_non_ethercat(&self) -> u64 {
        self.ignored_non_ethercat
    }

    /// Waits up to the read timeout for an EtherCAT frame and copies it to the start of `buf`:
    /// `Some(length in bytes)`, or `None` on timeout (or after [`MAX_FILTERED_PER_RECV`] dropped
    /// foreign frames). Includes frames other sockets on the interface send, not this one's own
    /// (module docs). A frame longer
    /// than `buf` is dropped with [`RawLinkError::FrameTooLong`]; the link stays usable.
    pub fn recv(&mut self, buf: &mut [u8]) -> Result<Option<usize>, RawLinkError> {
        for _ in 0..MAX_FILTERED_PER_RECV {
            match self.recv_one(buf)? {
                Received::Timeout => return Ok(None),
                Received::EtherCat(n) => return Ok(Some(n)),
                Received::Other => {}
            }
        }
        Ok(None)
    }

    /// One raw receive, counting a foreign frame.
    fn recv_one(&mut self, buf: &mut [u8]) -> Result<Received, RawLinkError> {
        let frame = match self.rx.next() {
            Ok(frame) => frame,
            // pnet reports a poll timeout as TimedOut; a signal is as good as a timeout to a
            // caller that loops anyway.
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::TimedOut | io::ErrorKind::Interrupted
                ) =>
            {
                return Ok(Received::Timeout);
            }
            Err(source) => {
                return Err(RawLinkError::Io {
                    operation: "recv",
                    iface: self.iface.clone(),
                    source,
                });
            }
        };
        let ethertype = frame
            .get(ETH_HEADER_LEN - 2..ETH_HEADER_LEN)
            .and_then(|t| <[u8; 2]>::try_from(t).ok())
            .map(u16::from_be_bytes);
        if ethertype != Some(ETHERTYPE_ETHERCAT) {
            self.ignored_non_ethercat = self.ignored_non_ethercat.saturating_add(1);
            return Ok(Received::Other);
        }
        let len = frame.len();
        let Some(dst) = buf.get_mut(..len) else {
            return Err(RawLinkError::FrameTooLong {
                len,
                capacity: buf.len(),
            });
        };
        dst.copy_from_slice(frame);
        Ok(Received::EtherCat(len))
    }

    /// Sends one complete Ethernet frame (headers included, no FCS), blocking at most the
    /// timeout given to [`open`](Self::open) for room in the socket buffer.
    pub fn send(&mut self, frame: &[u8]) -> Result<(), RawLinkError> {
        match self.tx.send_to(frame, None) {
            Some(Ok(())) => Ok(()),
            Some(Err(source)) => Err(RawLinkError::Io {
                operation: "send",
                iface: self.iface.clone(),
                source,
            }),
            None => Err(RawLinkError::Io {
                operation: "send",
                iface: self.iface.clone(),
                source: io::Error::other("pnet_datalink refused the frame (buffer too small)"),
            }),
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
}

/// Serves frames until `stop` is set: each EtherCAT frame from a master (source MAC bit 0x02
/// clear, module docs) goes through `process`, which modifies it in place; when it returns true
/// the modified frame is sent back on the same link (`docs/protocols/ethercat.md` §3.1). `stop` is checked
/// after every frame and every receive timeout, so the loop ends within one read timeout of it
/// being set. A failed send is counted and serving goes on; a failed receive ends the loop with
/// the error. One frame buffer is allocated up front, none per frame.
pub fn serve_raw(
    link: &mut RawEthernet,
    stop: &AtomicBool,
    process: impl FnMut(&mut [u8]) -> bool,
) -> Result<RawServeStats, RawLinkError> {
    serve_raw_idle(link, stop, process, || {})
}

/// [`serve_raw`], calling `idle` after every receive timeout: where a chain moves on without
/// frames ([`EmulatedChain::advance`](crate::EmulatedChain::advance), so that the SM watchdog
/// of a master gone silent expires).
pub fn serve_raw_idle(
    link: &mut RawEthernet,
    stop: &AtomicBool,
    mut process: impl FnMut(&mut [u8]) -> bool,
    mut idle: impl FnMut(),
) -> Result<RawServeStats, RawLinkError> {
    let mut stats = RawServeStats::default();
    let mut buf = vec![0u8; MAX_FRAME_LEN];
    while !stop.load(Ordering::Acquire) {
        let len = match link.recv_one(&mut buf) {
            Ok(Received::Timeout) => {
                idle();
                continue;
            }
            Ok(Received::Other) => {
                stats.frames_seen += 1;
                stats.ignored_non_ethercat += 1;
                continue;
            }
            Ok(Received::EtherCat(len)) => len,
            Err(RawLinkError::FrameTooLong { .. }) => {
                stats.frames_seen += 1;
                stats.oversized += 1;
                continue;
            }
            Err(e) => return Err(e),
        };
        stats.frames_seen += 1;
        let Some(frame) = buf.get_mut(..len) else {
            continue;
        };
        // Source MAC starts at byte 6; the EtherType check above guarantees 14 bytes.
        if frame.get(6).is_some_and(|b| b & REPLY_MAC_BIT != 0) {
            stats.ignored_replies += 1;
            continue;
        }
        if !process(frame) {
            stats.declined += 1;
            continue;
        }
        match link.send(frame) {
            Ok(()) => stats.served += 1,
            Err(_) => stats.send_errors += 1,
        }
    }
    Ok(stats)
}
