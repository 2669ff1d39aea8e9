//! The PDO engine: RPDO1..4 and TPDO1..4, their communication and mapping parameters and the
//! CiA 301 remap rules, SYNC and event timers (`docs/protocols/canopen.md` §2.3, §2.6;
//! `docs/protocols/cia402.md` §1.5).

use core::time::Duration;

use tandem_cia402::ModeOfOperation;
use tandem_cia402::objects as obj;
use tandem_hal::MonoTime;

use tandem_canopen::cob;
use tandem_canopen::frame::{CanFrame, NodeId};
use tandem_canopen::nmt::NmtState;
use tandem_canopen::pdo::{COB_ID_INVALID, decode_mapping_entry};
use tandem_canopen::sdo::SdoAbortCode;

use crate::node::{ConnectionFault, DriveNode, next_on_grid};

/// One PDO's communication and mapping parameters.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct PdoSlot {
    pub(crate) cob_id: u32,
    pub(crate) transmission_type: u8,
    pub(crate) inhibit: u16,
    pub(crate) event_timer: u16,
    pub(crate) mapping: [u32; 8],
    pub(crate) count: u8,
    /// SYNCs since the last synchronous transmission.
    pub(crate) syncs: u8,
    /// Data of a synchronous RPDO waiting for the next SYNC.
    pub(crate) pending: Option<CanFrame>,
    /// A TPDO's next event-timer transmission; an RPDO's deadline (armed by each RPDO
    /// received while its event timer is set).
    pub(crate) next_event: Option<MonoTime>,
}

impl PdoSlot {
    fn new(cob_id: u32, transmission_type: u8, mapping: &[u32]) -> Self {
        let mut m = [0u32; 8];
        for (slot, e) in m.iter_mut().zip(mapping) {
            *slot = *e;
        }
        PdoSlot {
            cob_id,
            transmission_type,
            inhibit: 0,
            event_timer: 0,
            mapping: m,
            count: mapping.len().min(8) as u8,
            syncs: 0,
            pending: None,
            next_event: None,
        }
    }

    pub(crate) fn valid(&self) -> bool {
        self.cob_id & COB_ID_INVALID == 0
    }

    fn id(&self) -> u16 {
        (self.cob_id & 0x7FF) as u16
    }

    pub(crate) fn entries(&self) -> &[u32] {
        self.mapping.get(..usize::from(self.count)).unwrap_or(&[])
    }

    fn bits(&self) -> u32 {
        self.entries()
            .iter()
            .map(|e| u32::from(decode_mapping_entry(*e).2))
            .sum()
    }
}

/// The CiA 301 default communication parameters and the CiA 402 default mapping: RPDO1 =
/// controlword, TPDO1 = statusword, both valid and asynchronous; PDOs 2..4 invalid and empty.
pub(crate) fn default_pdos(node: NodeId, direction_receive: bool) -> [PdoSlot; 4] {
    let bases = if direction_receive {
        cob::RPDO
    } else {
        cob::TPDO
    };
    let first = if direction_receive {
        obj::mapping_entry(obj::CONTROLWORD, 0, 16)
    } else {
        obj::mapping_entry(obj::STATUSWORD, 0, 16)
    };
    let mut slots = [PdoSlot::new(0, 255, &[]); 4];
    for (i, (slot, base)) in slots.iter_mut().zip(bases).enumerate() {
        let id = u32::from(node.cob(base));
        *slot = if i == 0 {
            PdoSlot::new(id, 255, &[first])
        } else {
            PdoSlot::new(id | COB_ID_INVALID, 255, &[])
        };
    }
    slots
}

impl DriveNode {
    pub(crate) fn on_sync(&mut self, frame: &CanFrame) {
        if frame.len() > 1 {
            self.stats.malformed += 1;
            return;
        }
        if self.nmt != Some(NmtState::Operational) {
            return;
        }
        self.stats.syncs += 1;
        for i in 0..self.rpdo.len() {
            if let Some(pending) = self.rpdo.get_mut(i).and_then(|s| s.pending.take()) {
                self.apply_rpdo(i, &pending);
            }
        }
        // The drive acts on the new controlword at the SYNC, then samples its inputs.
        self.drive_cycle();
        for i in 0..self.tpdo.len() {
            let Some(slot) = self.tpdo.get_mut(i) else {
                continue;
            };
            if !slot.valid() || slot.transmission_type > 240 {
                continue;
            }
            let every = slot.transmission_type.max(1);
            slot.syncs = slot.syncs.saturating_add(1);
            if slot.syncs >= every {
                slot.syncs = 0;
                self.send_tpdo(i);
            }
        }
    }

    pub(crate) fn event_tpdo(&mut self, i: usize, now: MonoTime) {
        let Some(slot) = self.tpdo.get_mut(i) else {
            return;
        };
        if !slot.valid() || slot.transmission_type < 254 || slot.event_timer == 0 {
            return;
        }
        let period = Duration::from_millis(u64::from(slot.event_timer));
        let due = *slot.next_event.get_or_insert(now);
        if now < due {
            return;
        }
        // The event timer keeps its grid (`canopen.md` §2.6), as the heartbeat does.
        slot.next_event = Some(next_on_grid(due, period, now));
        self.send_tpdo(i);
    }

    fn send_tpdo(&mut self, i: usize) {
        let Some(slot) = self.tpdo.get(i) else {
            return;
        };
        let id = slot.id();
        let entries = slot.mapping;
        let count = usize::from(slot.count);
        let mut data = [0u8; 8];
        let mut at = 0usize;
        for entry in entries.iter().take(count) {
            let (index, sub, bits) = decode_mapping_entry(*entry);
            let len = usize::from(bits / 8);
            let value = self.mapped_value(index, sub).unwrap_or(0).to_le_bytes();
            if let (Some(dst), Some(src)) = (data.get_mut(at..at + len), value.get(..len)) {
                dst.copy_from_slice(src);
            }
            at += len;
        }
        if let Ok(frame) = CanFrame::new(id, data.get(..at).unwrap_or(&[])) {
            self.push(frame);
            self.stats.tpdos += 1;
        }
    }

    pub(crate) fn on_maybe_rpdo(&mut self, frame: &CanFrame, now: MonoTime) {
        if self.nmt != Some(NmtState::Operational) {
            return;
        }
        let Some(i) = self
            .rpdo
            .iter()
            .position(|s| s.valid() && s.id() == frame.id())
        else {
            return;
        };
        let Some(slot) = self.rpdo.get_mut(i) else {
            return;
        };
        if usize::from(frame.len()) * 8 < slot.bits() as usize {
            self.stats.malformed += 1;
            return;
        }
        self.stats.rpdos += 1;
        // CiA 301 RPDO deadline monitoring: each RPDO is due within the event timer of the
        // previous one (`canopen.md` §2.8).
        slot.next_event = (slot.event_timer > 0)
            .then(|| now + Duration::from_millis(u64::from(slot.event_timer)));
        if slot.transmission_type <= 240 {
            slot.pending = Some(*frame);
        } else {
            self.apply_rpdo(i, frame);
        }
        self.regain_connection(ConnectionFault::RpdoTimeout { pdo: i as u8 + 1 });
    }

    fn apply_rpdo(&mut self, i: usize, frame: &CanFrame) {
        let Some(slot) = self.rpdo.get(i) else {
            return;
        };
        let entries = slot.mapping;
        let count = usize::from(slot.count);
        let mut at = 0usize;
        for entry in entries.iter().take(count) {
            let (index, sub, bits) = decode_mapping_entry(*entry);
            let len = usize::from(bits / 8);
            if let Some(bytes) = frame.data().get(at..at + len) {
                let mut raw = [0u8; 4];
                if let Some(dst) = raw.get_mut(..len) {
                    dst.copy_from_slice(bytes);
                }
                self.set_mapped(index, sub, u32::from_le_bytes(raw));
            }
            at += len;
        }
    }

    /// The value of a TPDO-mappable object (sign-extended values are truncated to their
    /// length by the caller).
    fn mapped_value(&self, index: u16, sub: u8) -> Option<u32> {
        if sub != 0 {
            return None;
        }
        Some(match index {
            obj::STATUSWORD => u32::from(self.sm.statusword()),
            obj::POSITION_ACTUAL => self.position_counts() as u32,
            obj::VELOCITY_ACTUAL => self.velocity_counts() as u32,
            obj::ERROR_CODE => u32::from(self.sm.error_code()),
            obj::MODES_OF_OPERATION_DISPLAY => u32::from(self.mode as u8),
            obj::TORQUE_ACTUAL => 0,
            obj::ERROR_REGISTER => u32::from(self.error_register),
            _ => return None,
        })
    }

    fn set_mapped(&mut self, index: u16, sub: u8, raw: u32) {
        if sub != 0 {
            return;
        }
        match index {
            obj::CONTROLWORD => self.controlword = raw as u16,
            obj::TARGET_VELOCITY => self.target_velocity = raw as i32,
            obj::MODES_OF_OPERATION
                if raw as u8 as i8 == ModeOfOperation::CyclicSynchronousVelocity.raw() =>
            {
                self.mode = raw as u8 as i8;
            }
            _ => {}
        }
    }

    /// The bit length of an object mappable in the given direction.
    fn mappable(index: u16, sub: u8, receive: bool) -> Option<u8> {
        if sub != 0 {
            return None;
        }
        match (receive, index) {
            (true, obj::CONTROLWORD) => Some(16),
            (true, obj::TARGET_VELOCITY) => Some(32),
            (true, obj::MODES_OF_OPERATION) => Some(8),
            (false, obj::STATUSWORD | obj::ERROR_CODE | obj::TORQUE_ACTUAL) => Some(16),
            (false, obj::POSITION_ACTUAL | obj::VELOCITY_ACTUAL) => Some(32),
            (false, obj::MODES_OF_OPERATION_DISPLAY | obj::ERROR_REGISTER) => Some(8),
            _ => None,
        }
    }

    pub(crate) fn pdo_slot(&self, index: u16) -> Option<(&PdoSlot, bool)> {
        let i = usize::from(index & 0x3);
        match index & 0xFFFC {
            0x1400 | 0x1600 => self.rpdo.get(i).map(|s| (s, true)),
            0x1800 | 0x1A00 => self.tpdo.get(i).map(|s| (s, false)),
            _ => None,
        }
    }

    fn slot_mut(&mut self, index: u16) -> Option<(&mut PdoSlot, bool)> {
        let i = usize::from(index & 0x3);
        match index & 0xFFFC {
            0x1400 | 0x1600 => self.rpdo.get_mut(i).map(|s| (s, true)),
            0x1800 | 0x1A00 => self.tpdo.get_mut(i).map(|s| (s, false)),
            _ => None,
        }
    }

    pub(crate) fn write_pdo_comm(
        &mut self,
        index: u16,
        sub: u8,
        v: u32,
    ) -> Result<(), SdoAbortCode> {
        let (slot, receive) = self.slot_mut(index).ok_or(SdoAbortCode::NoObject)?;
        match sub {
            1 => {
                // Bit 29 (extended frame) and ids beyond 11 bits are not supported; the id
                // of a valid PDO may not change (CiA 301: invalidate first).
                if v & 0x2000_0000 != 0 || v & 0x1FFF_F800 != 0 {
                    return Err(SdoAbortCode::InvalidValue);
                }
                let changes_id = (v & 0x7FF) != (slot.cob_id & 0x7FF);
                if slot.valid() && v & COB_ID_INVALID == 0 && changes_id {
                    return Err(SdoAbortCode::InvalidValue);
                }
                slot.cob_id = v;
                slot.pending = None;
            }
            2 => {
                let t = v as u8;
                let ok = t <= 240 || t >= 254 || (!receive && (252..=253).contains(&t));
                if !ok {
                    return Err(SdoAbortCode::InvalidValue);
                }
                slot.transmission_type = t;
                slot.syncs = 0;
            }
            3 if !receive => {
                if slot.valid() {
                    return Err(SdoAbortCode::CannotStoreDeviceState);
                }
                slot.inhibit = v as u16;
            }
            5 => {
                slot.event_timer = v as u16;
                slot.next_event = None;
            }
            _ => return Err(SdoAbortCode::NoSubIndex),
        }
        Ok(())
    }

    pub(crate) fn write_pdo_mapping(
        &mut self,
        index: u16,
        sub: u8,
        v: u32,
    ) -> Result<(), SdoAbortCode> {
        let (slot, receive) = self.slot_mut(index).ok_or(SdoAbortCode::NoObject)?;
        // CiA 301: the mapping changes only while the PDO is invalid.
        if slot.valid() {
            return Err(SdoAbortCode::CannotStoreDeviceState);
        }
        match sub {
            0 => {
                let n = v as u8;
                if n > 8 {
                    return Err(SdoAbortCode::ValueTooHigh);
                }
                let mut bits = 0u32;
                for entry in slot.mapping.iter().take(usize::from(n)) {
                    let (i, s, b) = decode_mapping_entry(*entry);
                    if Self::mappable(i, s, receive) != Some(b) {
                        return Err(SdoAbortCode::NotMappable);
                    }
                    bits += u32::from(b);
                }
                if bits > 64 {
                    return Err(SdoAbortCode::MappingTooLong);
                }
                slot.count = n;
            }
            1..=8 => {
                // Entries change only while sub 0 is 0.
                if slot.count != 0 {
                    return Err(SdoAbortCode::CannotStoreDeviceState);
                }
                let (i, s, b) = decode_mapping_entry(v);
                if Self::mappable(i, s, receive) != Some(b) {
                    return Err(SdoAbortCode::NotMappable);
                }
                if let Some(e) = slot.mapping.get_mut(usize::from(sub) - 1) {
                    *e = v;
                }
            }
            _ => return Err(SdoAbortCode::NoSubIndex),
        }
        Ok(())
    }
}
