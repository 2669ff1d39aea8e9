//! The NMT slave and the heartbeat producer (`docs/protocols/canopen.md` §2.2).

use core::time::Duration;

use tandem_hal::MonoTime;

use tandem_canopen::frame::CanFrame;
use tandem_canopen::nmt::{NmtCommand, NmtRequest, NmtState};

use crate::node::{DriveNode, next_on_grid};

impl DriveNode {
    pub(crate) fn boot(&mut self, now: MonoTime) {
        self.nmt = Some(NmtState::PreOperational);
        self.push(NmtState::BootUp.heartbeat(self.node));
        self.stats.boot_ups += 1;
        self.next_heartbeat = self.heartbeat_period().map(|p| now + p);
    }

    fn heartbeat_period(&self) -> Option<Duration> {
        (self.heartbeat_ms > 0).then(|| Duration::from_millis(u64::from(self.heartbeat_ms)))
    }

    pub(crate) fn produce_heartbeat(&mut self, now: MonoTime) {
        let (Some(state), Some(period)) = (self.nmt, self.heartbeat_period()) else {
            return;
        };
        let next = *self.next_heartbeat.get_or_insert(now + period);
        if now < next {
            return;
        }
        // On the grid of the first deadline (`canopen.md` §2.2): a late step sends one
        // heartbeat, and periods missed whole are skipped, not sent in a burst.
        self.next_heartbeat = Some(next_on_grid(next, period, now));
        if !self.heartbeat_paused {
            self.push(state.heartbeat(self.node));
            self.stats.heartbeats += 1;
        }
    }

    pub(crate) fn on_nmt(&mut self, frame: &CanFrame, now: MonoTime) {
        let Some(req) = NmtRequest::decode(frame.data()) else {
            self.stats.malformed += 1;
            return;
        };
        if !req.addresses(self.node) {
            return;
        }
        let before = self.nmt;
        match req.command {
            NmtCommand::Start => self.nmt = Some(NmtState::Operational),
            NmtCommand::Stop => self.nmt = Some(NmtState::Stopped),
            NmtCommand::EnterPreOperational => self.nmt = Some(NmtState::PreOperational),
            NmtCommand::ResetNode => {
                self.reset_application();
                self.boot(now);
            }
            NmtCommand::ResetCommunication => {
                self.reset_communication();
                self.boot(now);
            }
        }
        if before == Some(NmtState::Operational)
            && self.nmt != Some(NmtState::Operational)
            && self.sm.operation_enabled()
        {
            // The process data stop: the reaction of 0x6007 (`canopen.md` §2.8), with the
            // communication error code of CiA 301 for a fault.
            self.abort_connection(0x8100);
        }
        if before != self.nmt {
            // RPDO deadlines run in operational only, from the first RPDO there.
            for slot in &mut self.rpdo {
                slot.next_event = None;
            }
        }
        if self.nmt == Some(NmtState::Operational) && before != self.nmt {
            for slot in &mut self.tpdo {
                slot.syncs = 0;
                slot.next_event = None;
            }
        }
    }
}
