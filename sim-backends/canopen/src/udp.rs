//! Emulated drives on an in-memory bus bridged to one [`UdpBus`] (`docs/protocols/canopen.md`
//! §1.3, §1.4), with the loop's wait: the run loop of `tandem canopen emulate` and of the
//! rig's CANopen base.

use tandem_canopen::bus::{BusError, CanBus, MemBus, MemEndpoint, UdpBus};
use tandem_hal::{Clock, InvalidConfig, MonoTime};
use tandem_io::{DeadlineWait, Woke};

use crate::config::DriveEmulatorConfig;
use crate::emulator::CanOpenDriveEmulator;

/// Datagrams (and bridged frames) one [`pump`](UdpDrives::pump) moves at most each way, so
/// that a flood cannot hold the drives' steps; the rest wait for the next pump, which the wait
/// makes at once (input is waiting).
pub const MAX_FRAMES_PER_PUMP: usize = 128;

/// Rounds of drive steps one pump makes at most at the same instant, so that a frame one
/// drive sends reaches the others in the same pump (they would otherwise see it at the next
/// deadline only).
const MAX_ROUNDS: usize = 4;

/// An error of [`UdpDrives`].
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum UdpDrivesError {
    /// A drive's configuration is invalid.
    #[error("node {node}: {source}")]
    Config {
        /// The node id of the configuration.
        node: u8,
        /// What is wrong with it.
        #[source]
        source: InvalidConfig,
    },
    /// The loop's timer cannot be created.
    #[error("the emulator's timer cannot be created")]
    Timer(#[source] std::io::Error),
    /// The UDP bus (or the in-memory bus behind it) failed.
    #[error("the emulator's bus failed")]
    Bus(#[from] BusError),
}

/// Emulated drives, one [`CanOpenDriveEmulator`] each on a shared [`MemBus`], and the bridge
/// between that bus and a [`UdpBus`]. The loop around it is
/// `loop { drives.pump(clock.now())?; drives.wait(&clock, limit)?; }`: a pump at every
/// frame and at every deadline of the drives (heartbeat, event-timer TPDOs, the master's
/// deadlines), each on its grid of absolute deadlines.
#[derive(Debug)]
pub struct UdpDrives {
    /// Keeps the hub alive with its endpoints.
    _hub: MemBus,
    bridge: MemEndpoint,
    drives: Vec<CanOpenDriveEmulator<MemEndpoint>>,
    udp: UdpBus,
    wait: DeadlineWait,
}

impl UdpDrives {
    /// The drives of `configs` behind `udp` (whose peers, or learning, the caller set).
    ///
    /// # Errors
    /// [`UdpDrivesError::Config`] naming the node and the key, [`UdpDrivesError::Timer`].
    pub fn new(
        udp: UdpBus,
        configs: impl IntoIterator<Item = DriveEmulatorConfig>,
    ) -> Result<Self, UdpDrivesError> {
        let hub = MemBus::new();
        let bridge = hub.endpoint();
        let mut drives = Vec::new();
        for config in configs {
            let node = config.node;
            drives.push(
                CanOpenDriveEmulator::bind(hub.endpoint(), config)
                    .map_err(|source| UdpDrivesError::Config { node, source })?,
            );
        }
        Ok(UdpDrives {
            _hub: hub,
            bridge,
            drives,
            udp,
            wait: DeadlineWait::new().map_err(UdpDrivesError::Timer)?,
        })
    }

    /// Everything due at `now` (on the clock the drives run on): the datagrams waiting onto
    /// the drives' bus, a step of every drive, and their frames out to the UDP peers.
    ///
    /// # Errors
    /// [`UdpDrivesError::Bus`] when the UDP socket or a drive's bus fails. A datagram the peer
    /// refused is not an error (the bus counts it; before the first frame from a learned
    /// master there is nobody to send to).
    pub fn pump(&mut self, now: MonoTime) -> Result<(), UdpDrivesError> {
        for _ in 0..MAX_FRAMES_PER_PUMP {
            match self.udp.try_recv()? {
                // Through the bridge's endpoint, so that it is not sent back where it came from.
                Some(frame) => self.bridge.send(&frame)?,
                None => break,
            }
        }
        for _ in 0..MAX_ROUNDS {
            let sent_before = self.frames_sent();
            for drive in &mut self.drives {
                drive.step(now)?;
            }
            if self.frames_sent() == sent_before {
                break;
            }
        }
        for _ in 0..MAX_FRAMES_PER_PUMP {
            match self.bridge.try_recv()? {
                Some(frame) => {
                    let _ = self.udp.send(&frame);
                }
                None => break,
            }
        }
        Ok(())
    }

    /// The earliest deadline of the drives (`None`: only a frame can change anything).
    pub fn next_deadline(&self) -> Option<MonoTime> {
        self.drives
            .iter()
            .filter_map(|d| d.node().next_deadline())
            .min()
    }

    /// Blocks until a datagram waits or the drives' next deadline comes, whichever is first,
    /// and no later than `limit` (the caller's own deadline: a report, a stop check); all on
    /// `clock`, the clock of the pumps. Returns why it woke.
    ///
    /// # Errors
    /// [`UdpDrivesError::Bus`] when the socket or the timer fails.
    pub fn wait(&mut self, clock: &dyn Clock, limit: MonoTime) -> Result<Woke, UdpDrivesError> {
        let deadline = self.next_deadline().map_or(limit, |d| d.min(limit));
        Ok(self.udp.wait_until(&mut self.wait, clock, deadline)?)
    }

    /// The drives, in the order of their configurations.
    pub fn drives(&self) -> &[CanOpenDriveEmulator<MemEndpoint>] {
        &self.drives
    }

    /// The drives, mutable (fault injection, heartbeat pause, offline, power cycle).
    pub fn drives_mut(&mut self) -> &mut [CanOpenDriveEmulator<MemEndpoint>] {
        &mut self.drives
    }

    /// The UDP side (its address, peers, counters).
    pub fn udp(&self) -> &UdpBus {
        &self.udp
    }

    /// The UDP side, mutable (peers, learning).
    pub fn udp_mut(&mut self) -> &mut UdpBus {
        &mut self.udp
    }

    fn frames_sent(&self) -> u64 {
        self.drives.iter().map(|d| d.node().stats().sent).sum()
    }
}
