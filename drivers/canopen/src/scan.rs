//! Finding the nodes on a bus: an SDO read of the device type (0x1000) sent to every node id at
//! once, then the identity (0x1018) and the device name (0x1008) of those that answer. Without
//! I/O, like the master; [`scan`] runs it on a bus.

use core::time::Duration;

use serde::Serialize;
use tandem_hal::{Clock, MonoTime};

use crate::bus::CanBus;
use crate::frame::{CanFrame, NodeId};
use crate::sdo::{SdoClient, SdoError, SdoOutcome, SdoStep};

/// What a scan learnt about one node.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
#[non_exhaustive]
pub struct NodeInfo {
    /// The node id.
    pub node: u8,
    /// 0x1000 device type (low 16 bits: the profile, 402 for a drive).
    pub device_type: u32,
    /// 0x1018 sub 1..4: vendor id, product code, revision, serial number (0 when not read).
    pub identity: [u32; 4],
    /// 0x1008 device name, when the node has one.
    pub name: Option<String>,
}

impl NodeInfo {
    /// The device profile: the low 16 bits of the device type.
    pub fn profile(&self) -> u16 {
        (self.device_type & 0xFFFF) as u16
    }
}

/// The reads a scan makes of a node that answered, in order.
const READS: [(u16, u8); 5] = [
    (0x1018, 1),
    (0x1018, 2),
    (0x1018, 3),
    (0x1018, 4),
    (0x1008, 0),
];

struct Probe {
    client: SdoClient,
    info: Option<NodeInfo>,
    /// The next of [`READS`] to make, once the device type answered.
    next: usize,
    finished: bool,
}

/// A scan in progress (sans-IO): frames out through `out`, frames in through
/// [`handle`](Scanner::handle).
pub struct Scanner {
    probes: Vec<Probe>,
}

impl core::fmt::Debug for Scanner {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Scanner")
            .field("found", &self.found().count())
            .field("done", &self.done())
            .finish()
    }
}

impl Scanner {
    /// A scan of every node id (1 to 127), each read waiting `timeout` for its answer.
    pub fn new(timeout: Duration) -> Self {
        let probes = (1..=127u8)
            .filter_map(|id| NodeId::new(id).ok())
            .map(|node| Probe {
                client: SdoClient::new(node, timeout),
                info: None,
                next: 0,
                finished: false,
            })
            .collect();
        Scanner { probes }
    }

    /// Sends the first read to every node.
    pub fn start(&mut self, now: MonoTime, out: &mut Vec<CanFrame>) {
        for probe in &mut self.probes {
            match probe.client.upload(0x1000, 0, now) {
                Ok(frame) => out.push(frame),
                Err(_) => probe.finished = true,
            }
        }
    }

    /// Takes a frame from the bus.
    pub fn handle(&mut self, frame: &CanFrame, now: MonoTime, out: &mut Vec<CanFrame>) {
        for probe in &mut self.probes {
            if probe.finished {
                continue;
            }
            let step = probe.client.handle(frame, now);
            probe.advance(step, now, out);
        }
    }

    /// Runs the timeouts.
    pub fn poll(&mut self, now: MonoTime, out: &mut Vec<CanFrame>) {
        for probe in &mut self.probes {
            if !probe.finished {
                let step = probe.client.poll(now);
                probe.advance(step, now, out);
            }
        }
    }

    /// Whether every node has answered or timed out.
    pub fn done(&self) -> bool {
        self.probes.iter().all(|p| p.finished)
    }

    /// The nodes that answered, by node id.
    pub fn found(&self) -> impl Iterator<Item = &NodeInfo> {
        self.probes.iter().filter_map(|p| p.info.as_ref())
    }
}

fn as_u32(data: &[u8]) -> u32 {
    let mut bytes = [0u8; 4];
    for (b, d) in bytes.iter_mut().zip(data) {
        *b = *d;
    }
    u32::from_le_bytes(bytes)
}

impl Probe {
    fn advance(&mut self, step: SdoStep, now: MonoTime, out: &mut Vec<CanFrame>) {
        if let Some(frame) = step.send {
            out.push(frame);
        }
        let Some(result) = step.done else {
            return;
        };
        match (result, self.info.as_mut()) {
            // The device type: the node exists.
            (Ok(SdoOutcome::Uploaded { data, .. }), None) => {
                self.info = Some(NodeInfo {
                    node: self.client.node().get(),
                    device_type: as_u32(&data),
                    ..NodeInfo::default()
                });
            }
            // No answer to the device type: nobody there.
            (Err(_), None) => {
                self.finished = true;
                return;
            }
            (Ok(SdoOutcome::Uploaded { index, sub, data }), Some(info)) => match (index, sub) {
                (0x1018, s @ 1..=4) => {
                    if let Some(slot) = info.identity.get_mut(usize::from(s) - 1) {
                        *slot = as_u32(&data);
                    }
                }
                (0x1008, _) => {
                    let text = String::from_utf8_lossy(&data);
                    info.name = Some(text.trim_end_matches('\0').to_string());
                }
                _ => {}
            },
            // An optional object the node lacks (abort) or a download: go on.
            _ => {}
        }
        match READS.get(self.next) {
            Some(&(index, sub)) => {
                self.next += 1;
                match self.client.upload(index, sub, now) {
                    Ok(frame) => out.push(frame),
                    Err(_) => self.finished = true,
                }
            }
            None => self.finished = true,
        }
    }
}

/// Scans `bus` on `clock`, each read waiting `timeout`; spins on the bus until every node
/// answered or timed out (at most about six timeouts in all).
///
/// # Errors
/// The bus's error.
pub fn scan<B: CanBus, C: Clock>(
    bus: &mut B,
    clock: &C,
    timeout: Duration,
) -> Result<Vec<NodeInfo>, B::Error> {
    let mut scanner = Scanner::new(timeout);
    let mut out = Vec::new();
    scanner.start(clock.now(), &mut out);
    while !scanner.done() {
        for frame in out.drain(..) {
            bus.send(&frame)?;
        }
        while let Some(frame) = bus.try_recv()? {
            scanner.handle(&frame, clock.now(), &mut out);
        }
        scanner.poll(clock.now(), &mut out);
        std::hint::spin_loop();
    }
    Ok(scanner.found().cloned().collect())
}

/// One SDO transfer with `node`, blocking: sends `request` and spins on `bus` until the
/// answer (segments included) or the client's timeout. For bring-up tools
/// (`tandem canopen sdo`), never for a control loop.
fn transfer<B: CanBus, C: Clock>(
    bus: &mut B,
    clock: &C,
    client: &mut SdoClient,
    request: CanFrame,
) -> Result<Result<SdoOutcome, SdoError>, B::Error> {
    bus.send(&request)?;
    loop {
        while let Some(frame) = bus.try_recv()? {
            let step = client.handle(&frame, clock.now());
            if let Some(next) = &step.send {
                bus.send(next)?;
            }
            if let Some(done) = step.done {
                return Ok(done);
            }
        }
        let step = client.poll(clock.now());
        if let Some(abort) = &step.send {
            bus.send(abort)?;
        }
        if let Some(done) = step.done {
            return Ok(done);
        }
        std::hint::spin_loop();
    }
}

/// Reads object `index`:`sub` of `node` by SDO upload (expedited or segmented), waiting at
/// most `timeout` for each answer. Blocking, for bring-up tools.
///
/// # Errors
/// The bus's error outside; inside, the [`SdoError`] (an abort with its code, a timeout).
pub fn read_object<B: CanBus, C: Clock>(
    bus: &mut B,
    clock: &C,
    node: NodeId,
    index: u16,
    sub: u8,
    timeout: Duration,
) -> Result<Result<Vec<u8>, SdoError>, B::Error> {
    let mut client = SdoClient::new(node, timeout);
    let request = match client.upload(index, sub, clock.now()) {
        Ok(request) => request,
        Err(e) => return Ok(Err(e)),
    };
    Ok(transfer(bus, clock, &mut client, request)?.map(|outcome| outcome.data().to_vec()))
}

/// Writes `data` (little-endian for numbers) to object `index`:`sub` of `node` by SDO
/// download (expedited up to 4 bytes, segmented beyond), waiting at most `timeout` for each
/// answer. Blocking, for bring-up tools.
///
/// # Errors
/// The bus's error outside; inside, the [`SdoError`] (an abort with its code, a timeout, no
/// data).
pub fn write_object<B: CanBus, C: Clock>(
    bus: &mut B,
    clock: &C,
    node: NodeId,
    index: u16,
    sub: u8,
    data: &[u8],
    timeout: Duration,
) -> Result<Result<(), SdoError>, B::Error> {
    let mut client = SdoClient::new(node, timeout);
    let request = match client.download(index, sub, data, clock.now()) {
        Ok(request) => request,
        Err(e) => return Ok(Err(e)),
    };
    Ok(transfer(bus, clock, &mut client, request)?.map(|_| ()))
}
