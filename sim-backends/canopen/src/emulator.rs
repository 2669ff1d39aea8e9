//! A [`DriveNode`] on a [`CanBus`]: the bus's frames in, the node's frames out, once per step.

use tandem_canopen::bus::CanBus;
use tandem_hal::{InvalidConfig, MonoTime};

use crate::config::DriveEmulatorConfig;
use crate::node::DriveNode;

/// Frames one step reads at most; the rest wait for the next step.
const MAX_FRAMES_PER_STEP: usize = 1024;

/// An emulated CiA 402 drive ([`DriveNode`]) on a [`CanBus`]; [`step`](Self::step) does one
/// cycle at the time it is given.
#[derive(Debug)]
pub struct CanOpenDriveEmulator<B: CanBus> {
    node: DriveNode,
    bus: B,
}

impl<B: CanBus> CanOpenDriveEmulator<B> {
    /// A drive on `bus`; it boots (boot-up message) on the first step.
    ///
    /// # Errors
    /// [`InvalidConfig`] naming the bad key.
    pub fn bind(bus: B, config: DriveEmulatorConfig) -> Result<Self, InvalidConfig> {
        Ok(CanOpenDriveEmulator {
            node: DriveNode::new(config)?,
            bus,
        })
    }

    /// One cycle at `now`: integrate the wheel to `now`, take every waiting frame (at most
    /// 1024), run the drive cycle and the heartbeat, send what the node has to send.
    ///
    /// # Errors
    /// The bus's error; the node's state stays consistent (what could not be sent is lost,
    /// as on a bus-off).
    pub fn step(&mut self, now: MonoTime) -> Result<(), B::Error> {
        self.node.advance(now);
        let mut result = Ok(());
        for _ in 0..MAX_FRAMES_PER_STEP {
            match self.bus.try_recv() {
                Ok(Some(frame)) => self.node.handle(&frame, now),
                Ok(None) => break,
                Err(e) => {
                    result = Err(e);
                    break;
                }
            }
        }
        self.node.finish(now);
        while let Some(frame) = self.node.pop_output() {
            if let Err(e) = self.bus.send(&frame)
                && result.is_ok()
            {
                result = Err(e);
            }
        }
        result
    }

    /// The node (state, counters).
    pub fn node(&self) -> &DriveNode {
        &self.node
    }

    /// The node, mutable (fault injection, heartbeat pause, offline, power cycle).
    pub fn node_mut(&mut self) -> &mut DriveNode {
        &mut self.node
    }

    /// The bus.
    pub fn bus(&self) -> &B {
        &self.bus
    }

    /// The bus, mutable.
    pub fn bus_mut(&mut self) -> &mut B {
        &mut self.bus
    }
}
