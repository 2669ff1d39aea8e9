//! A line of emulated CSV drives that processes EtherCAT frames in place
//! (`docs/protocols/ethercat.md` §3.1, §3.7 (1)).
//!
//! A frame goes through the connected drives in line order, each applying every PDU (the order
//! of a real line: device-major); the reply carries the source MAC with bit 0x02 of its first
//! byte set, as the first ESC's port 0 sets it. Decisions:
//! - Frames already carrying that bit are replies (a raw socket can see them) and are ignored;
//!   non-EtherCAT frames are counted apart from malformed EtherCAT frames.
//! - [`EmulatedChain::disconnect_from`]`(i)` closes the line behind drive `i - 1` (its DL
//!   status becomes "last", 0x0010); with `i = 0` no frame comes back at all.
//! - DC port receive times model 500 ns per hop: drive `i` of a line of `n` latches port 0 at
//!   `i * 500` ns and port 1 at `(2 n - 2 - i) * 500` ns after the local time, so ethercrab
//!   measures the propagation delays of a real line.
//! - Every drive's wheel moves to `now` at every frame, connected or not.
//! - [`EmulatedChain::target_changes`] logs the `now` of every frame that gave at least one
//!   drive a new target velocity 0x60FF, by more than
//!   [`EmulatedChain::set_target_change_threshold`] (default 0: any change); a latency hook:
//!   when a new setpoint reached the line.

use tandem_hal::MonoTime;

use super::drive::{CsvDrive, CsvDriveConfig};
use super::frame::{Command, ETH_HEADER_LEN, ETHERTYPE_ETHERCAT, EcatFrame};
use tandem_io::ChangeLog;

/// DC delay per hop (cable plus forwarding) of the model, ns.
const HOP_NS: u32 = 500;

/// Counters of an [`EmulatedChain`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ChainStats {
    /// Frames given to [`EmulatedChain::process`].
    pub frames: u64,
    /// Frames answered.
    pub replies: u64,
    /// EtherCAT frames that did not parse (truncated, bad header, PDUs past the end).
    pub malformed: u64,
    /// Frames of another EtherType (or too short for an Ethernet header).
    pub not_ethercat: u64,
    /// Frames ignored because their source MAC already has bit 0x02 (replies).
    pub own_replies: u64,
    /// Frames lost because the line is cut before the first drive.
    pub lost: u64,
    /// LRW PDUs seen.
    pub lrw: u64,
    /// Mailbox requests taken, all drives.
    pub mailbox_requests: u64,
    /// SDO aborts sent, all drives.
    pub sdo_aborts: u64,
    /// AL requests refused, all drives.
    pub al_refusals: u64,
}

/// A line of emulated CiA 402 CSV drives (see the module docs).
#[derive(Debug, Clone)]
pub struct EmulatedChain {
    drives: Vec<CsvDrive>,
    connected: usize,
    stats: ChainStats,
    target_changes: ChangeLog,
    target_change_threshold: u32,
}

impl EmulatedChain {
    /// A line of the given drives, in order: the last one has DL status 0x0010, the others
    /// 0x0030.
    pub fn new(drives: Vec<CsvDriveConfig>) -> Self {
        let drives: Vec<CsvDrive> = drives.into_iter().map(CsvDrive::new).collect();
        let connected = drives.len();
        let mut chain = EmulatedChain {
            drives,
            connected,
            stats: ChainStats::default(),
            target_changes: ChangeLog::new(),
            target_change_threshold: 0,
        };
        chain.wire();
        chain
    }

    /// `n` default drives with serials 1..=n.
    pub fn csv_drives(n: usize) -> Self {
        Self::new(
            (1..=n)
                .map(|i| CsvDriveConfig {
                    serial: u32::try_from(i).unwrap_or(u32::MAX),
                    ..CsvDriveConfig::default()
                })
                .collect(),
        )
    }

    /// Sets DL status and DC port delays from the line as connected now.
    fn wire(&mut self) {
        let n = self.connected;
        for (i, d) in self.drives.iter_mut().enumerate() {
            let last = i + 1 >= n;
            let hops = |k: usize| u32::try_from(k).unwrap_or(u32::MAX).saturating_mul(HOP_NS);
            let port1 = (!last).then(|| hops((2 * n).saturating_sub(2 + i)));
            let esc = d.esc_mut();
            esc.set_last_in_line(last);
            esc.set_port_delays(hops(i), port1);
        }
    }

    /// Moves every drive to `now` without a frame: the wheels, and the SM watchdog that a
    /// master gone silent lets expire (`docs/protocols/ethercat.md` §3.8). A server calls it when
    /// no frame came for a while.
    pub fn advance(&mut self, now: MonoTime) {
        for d in &mut self.drives {
            d.advance(now);
        }
    }

    /// One Ethernet frame in place at `now`: `true` = reply (frame modified, source MAC's
    /// first byte |= 0x02); `false` = not for us or malformed (counted in [`ChainStats`]; the
    /// frame is then untouched).
    pub fn process(&mut self, frame: &mut [u8], now: MonoTime) -> bool {
        self.stats.frames += 1;
        let ethertype = frame.get(12..ETH_HEADER_LEN).map(|t| {
            u16::from_be_bytes([
                t.first().copied().unwrap_or(0),
                t.get(1).copied().unwrap_or(0),
            ])
        });
        if ethertype != Some(ETHERTYPE_ETHERCAT) {
            self.stats.not_ethercat += 1;
            return false;
        }
        let lrw = match EcatFrame::parse(frame) {
            Ok(mut f) => {
                if f.src().first().is_some_and(|b| b & 0x02 != 0) {
                    self.stats.own_replies += 1;
                    return false;
                }
                f.pdus()
                    .filter(|p| p.command() == Some(Command::Lrw))
                    .count() as u64
            }
            Err(_) => {
                self.stats.malformed += 1;
                return false;
            }
        };
        self.stats.lrw += lrw;
        for d in &mut self.drives {
            d.advance(now);
        }
        if self.connected == 0 {
            self.stats.lost += 1;
            return false;
        }
        for d in self.drives.iter_mut().take(self.connected) {
            let Ok(mut f) = EcatFrame::parse(frame) else {
                break;
            };
            for mut pdu in f.pdus() {
                d.process_pdu(&mut pdu);
            }
        }
        let threshold = self.target_change_threshold;
        if self
            .drives
            .iter()
            .any(|d| d.frame_target_step() > threshold)
        {
            self.target_changes.record(now);
        }
        let Ok(mut f) = EcatFrame::parse(frame) else {
            self.stats.malformed += 1;
            return false;
        };
        if let Some(b) = f.src_mut().first_mut() {
            *b |= 0x02;
        }
        self.stats.replies += 1;
        true
    }

    /// Only a step of a drive's target velocity of more than `counts_per_s` (from its value
    /// before the frame) counts in [`EmulatedChain::target_changes`] (default 0: any change);
    /// a measurement sets it to tell a new setpoint from the last digits of one converging.
    pub fn set_target_change_threshold(&mut self, counts_per_s: u32) {
        self.target_change_threshold = counts_per_s;
    }

    /// The frames that gave at least one drive a new target velocity 0x60FF (by more than
    /// [`EmulatedChain::set_target_change_threshold`]): their `now`
    /// (the time given to [`EmulatedChain::process`]), the latest [`crate::CHANGE_LOG_LEN`]
    /// kept. With the in-process link this is when the master's frame reached the emulated
    /// line; a latency hook for measuring when a new wheel setpoint left the master.
    pub fn target_changes(&self) -> &ChangeLog {
        &self.target_changes
    }

    /// The number of drives.
    pub fn len(&self) -> usize {
        self.drives.len()
    }

    /// Whether the chain has no drives.
    pub fn is_empty(&self) -> bool {
        self.drives.is_empty()
    }

    /// Drive `i` (0 = next to the master).
    pub fn drive(&self, i: usize) -> Option<&CsvDrive> {
        self.drives.get(i)
    }

    /// Drive `i`, mutable.
    pub fn drive_mut(&mut self, i: usize) -> Option<&mut CsvDrive> {
        self.drives.get_mut(i)
    }

    /// Unplugs the cable in front of drive `i`: drives `i..` stop answering (their WKC share
    /// vanishes), their wheels keep integrating. `i` beyond the line changes nothing.
    pub fn disconnect_from(&mut self, i: usize) {
        self.connected = i.min(self.drives.len());
        self.wire();
    }

    /// Plugs every drive back in.
    pub fn reconnect(&mut self) {
        self.connected = self.drives.len();
        self.wire();
    }

    /// How many drives answer (those before the cut).
    pub fn connected(&self) -> usize {
        self.connected
    }

    /// The counters, with the drives' mailbox and AL counters summed.
    pub fn stats(&self) -> ChainStats {
        let mut s = self.stats;
        for d in &self.drives {
            let ds = d.stats();
            s.mailbox_requests += ds.mailbox.requests;
            s.sdo_aborts += ds.mailbox.aborts;
            s.al_refusals += d.esc().al_refusals();
        }
        s
    }
}
