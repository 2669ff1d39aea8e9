//! The object dictionary: the CiA 301 and CiA 402 objects, their defaults, lengths and access
//! rights (`docs/protocols/canopen.md` §2.5, §2.6; `docs/protocols/cia402.md` §1.4).

use tandem_cia402::objects as obj;
use tandem_cia402::{DriveStateMachine, ModeOfOperation};

use tandem_canopen::cob;
use tandem_canopen::sdo::SdoAbortCode;

use crate::node::{DriveNode, HEARTBEAT_CONSUMERS, consumer_entry};
use crate::pdo::default_pdos;
use crate::sdo_server::ServerTransfer;

/// The largest value of the user-data domain 0x2000, bytes.
pub const USER_DATA_MAX: usize = 256;
/// Index of the read-write user-data domain (manufacturer range).
pub const USER_DATA: u16 = 0x2000;
/// 0x1008 Manufacturer device name (visible string).
pub const DEVICE_NAME: u16 = 0x1008;
/// 0x1009 Manufacturer hardware version (visible string).
pub const HARDWARE_VERSION: u16 = 0x1009;
/// 0x100A Manufacturer software version (visible string).
pub const SOFTWARE_VERSION: u16 = 0x100A;
/// 0x1014 COB-ID EMCY.
pub const EMCY_COB_ID: u16 = 0x1014;
/// 0x6007 Abort connection option code.
pub const ABORT_CONNECTION_OPTION: u16 = obj::ABORT_CONNECTION_OPTION;
/// 0x6080 Max motor speed (u32, increments/s).
pub const MAX_MOTOR_SPEED: u16 = 0x6080;

/// A value read from the object dictionary.
pub(crate) enum Value<'a> {
    /// A number of 1..=4 bytes, little-endian.
    Small([u8; 4], usize),
    /// A string or domain.
    Bytes(&'a [u8]),
}

impl DriveNode {
    /// NMT reset communication: the communication objects (0x1000..=0x1FFF) back to their
    /// defaults, and any SDO transfer dropped.
    pub(crate) fn reset_communication(&mut self) {
        self.heartbeat_ms = self.config.heartbeat_ms;
        self.next_heartbeat = None;
        self.heartbeat_consumers = [0; HEARTBEAT_CONSUMERS];
        self.consumer_seen = [None; HEARTBEAT_CONSUMERS];
        self.connection_fault = None;
        self.rpdo = default_pdos(self.node, true);
        self.tpdo = default_pdos(self.node, false);
        self.server = ServerTransfer::Idle;
    }

    /// NMT reset node and power cycle: every object back to its default, the drive state
    /// machine new.
    pub(crate) fn reset_application(&mut self) {
        self.reset_communication();
        let fault = self.sm.state().is_fault();
        self.sm = DriveStateMachine::new();
        if fault {
            self.send_error_reset();
        }
        self.controlword = 0;
        self.target_velocity = 0;
        self.mode = 0;
        self.quick_stop_option = 6;
        self.abort_connection_option = 2;
        self.quick_stop_deceleration = self.config.quick_stop_deceleration;
        self.max_speed = self.config.max_speed;
        self.error_register = 0;
        self.user_data.clear();
    }

    /// The fixed length of an object, bytes; `None` for strings, domains and unknown objects.
    pub(crate) fn natural_len(index: u16, sub: u8) -> Option<usize> {
        Some(match (index, sub) {
            (obj::DEVICE_TYPE, 0) | (EMCY_COB_ID, 0) => 4,
            (obj::ERROR_REGISTER, 0) => 1,
            (obj::HEARTBEAT_PRODUCER, 0) => 2,
            (obj::HEARTBEAT_CONSUMER, 0) => 1,
            (obj::HEARTBEAT_CONSUMER, 1..=4) => 4,
            (obj::IDENTITY, 0) => 1,
            (obj::IDENTITY, 1..=4) => 4,
            (0x1400..=0x1403 | 0x1600..=0x1603 | 0x1800..=0x1803 | 0x1A00..=0x1A03, 0) => 1,
            (0x1400..=0x1403 | 0x1800..=0x1803, 1) => 4,
            (0x1400..=0x1403 | 0x1800..=0x1803, 2) => 1,
            (0x1800..=0x1803, 3) | (0x1400..=0x1403 | 0x1800..=0x1803, 5) => 2,
            (0x1600..=0x1603 | 0x1A00..=0x1A03, 1..=8) => 4,
            (ABORT_CONNECTION_OPTION, 0) => 2,
            (obj::ERROR_CODE | obj::CONTROLWORD | obj::STATUSWORD, 0) => 2,
            (obj::QUICK_STOP_OPTION | obj::TORQUE_ACTUAL, 0) => 2,
            (obj::MODES_OF_OPERATION | obj::MODES_OF_OPERATION_DISPLAY, 0) => 1,
            (obj::POSITION_ACTUAL | obj::VELOCITY_ACTUAL | obj::TARGET_VELOCITY, 0) => 4,
            (obj::QUICK_STOP_DECELERATION | MAX_MOTOR_SPEED, 0) => 4,
            (obj::SUPPORTED_DRIVE_MODES, 0) => 4,
            _ => return None,
        })
    }

    fn has_index(index: u16) -> bool {
        matches!(
            index,
            obj::DEVICE_TYPE
                | obj::ERROR_REGISTER
                | DEVICE_NAME
                | HARDWARE_VERSION
                | SOFTWARE_VERSION
                | EMCY_COB_ID
                | obj::HEARTBEAT_CONSUMER
                | obj::HEARTBEAT_PRODUCER
                | obj::IDENTITY
                | 0x1400..=0x1403
                | 0x1600..=0x1603
                | 0x1800..=0x1803
                | 0x1A00..=0x1A03
                | USER_DATA
                | ABORT_CONNECTION_OPTION
                | obj::ERROR_CODE
                | obj::CONTROLWORD
                | obj::STATUSWORD
                | obj::QUICK_STOP_OPTION
                | obj::MODES_OF_OPERATION
                | obj::MODES_OF_OPERATION_DISPLAY
                | obj::POSITION_ACTUAL
                | obj::VELOCITY_ACTUAL
                | obj::TORQUE_ACTUAL
                | MAX_MOTOR_SPEED
                | obj::QUICK_STOP_DECELERATION
                | obj::TARGET_VELOCITY
                | obj::SUPPORTED_DRIVE_MODES
        )
    }

    fn missing(index: u16) -> SdoAbortCode {
        if Self::has_index(index) {
            SdoAbortCode::NoSubIndex
        } else {
            SdoAbortCode::NoObject
        }
    }

    pub(crate) fn read(&self, index: u16, sub: u8) -> Result<Value<'_>, SdoAbortCode> {
        let small = |v: u32, len: usize| Ok(Value::Small(v.to_le_bytes(), len));
        match (index, sub) {
            (obj::DEVICE_TYPE, 0) => small(0x0002_0000 | u32::from(obj::DEVICE_PROFILE_402), 4),
            (obj::ERROR_REGISTER, 0) => small(u32::from(self.error_register), 1),
            (DEVICE_NAME, 0) => Ok(Value::Bytes(self.config.device_name.as_bytes())),
            (HARDWARE_VERSION, 0) => Ok(Value::Bytes(self.config.hardware_version.as_bytes())),
            (SOFTWARE_VERSION, 0) => Ok(Value::Bytes(self.config.software_version.as_bytes())),
            (EMCY_COB_ID, 0) => small(u32::from(self.node.cob(cob::EMCY)), 4),
            (obj::HEARTBEAT_PRODUCER, 0) => small(u32::from(self.heartbeat_ms), 2),
            (obj::HEARTBEAT_CONSUMER, 0) => small(HEARTBEAT_CONSUMERS as u32, 1),
            (obj::HEARTBEAT_CONSUMER, 1..=4) => small(
                self.heartbeat_consumers
                    .get(usize::from(sub) - 1)
                    .copied()
                    .unwrap_or(0),
                4,
            ),
            (obj::IDENTITY, 0) => small(4, 1),
            (obj::IDENTITY, 1..=4) => small(
                self.config
                    .identity
                    .get(usize::from(sub) - 1)
                    .copied()
                    .unwrap_or(0),
                4,
            ),
            (0x1400..=0x1403 | 0x1800..=0x1803, _) => {
                let (slot, receive) = self.pdo_slot(index).ok_or(SdoAbortCode::NoObject)?;
                match (sub, receive) {
                    (0, true) => small(5, 1),
                    (0, false) => small(5, 1),
                    (1, _) => small(slot.cob_id, 4),
                    (2, _) => small(u32::from(slot.transmission_type), 1),
                    (3, false) => small(u32::from(slot.inhibit), 2),
                    (5, _) => small(u32::from(slot.event_timer), 2),
                    _ => Err(SdoAbortCode::NoSubIndex),
                }
            }
            (0x1600..=0x1603 | 0x1A00..=0x1A03, _) => {
                let (slot, _) = self.pdo_slot(index).ok_or(SdoAbortCode::NoObject)?;
                match sub {
                    0 => small(u32::from(slot.count), 1),
                    1..=8 => small(
                        slot.mapping.get(usize::from(sub) - 1).copied().unwrap_or(0),
                        4,
                    ),
                    _ => Err(SdoAbortCode::NoSubIndex),
                }
            }
            (USER_DATA, 0) => Ok(Value::Bytes(&self.user_data)),
            (ABORT_CONNECTION_OPTION, 0) => small(self.abort_connection_option as u16 as u32, 2),
            (obj::ERROR_CODE, 0) => small(u32::from(self.sm.error_code()), 2),
            (obj::CONTROLWORD, 0) => small(u32::from(self.controlword), 2),
            (obj::STATUSWORD, 0) => small(u32::from(self.sm.statusword()), 2),
            (obj::QUICK_STOP_OPTION, 0) => small(self.quick_stop_option as u16 as u32, 2),
            (obj::MODES_OF_OPERATION, 0) => small(u32::from(self.mode as u8), 1),
            (obj::MODES_OF_OPERATION_DISPLAY, 0) => small(u32::from(self.mode as u8), 1),
            (obj::POSITION_ACTUAL, 0) => small(self.position_counts() as u32, 4),
            (obj::VELOCITY_ACTUAL, 0) => small(self.velocity_counts() as u32, 4),
            (obj::TORQUE_ACTUAL, 0) => small(0, 2),
            (MAX_MOTOR_SPEED, 0) => small(self.max_speed, 4),
            (obj::QUICK_STOP_DECELERATION, 0) => small(self.quick_stop_deceleration, 4),
            (obj::TARGET_VELOCITY, 0) => small(self.target_velocity as u32, 4),
            // Bit 8: cyclic synchronous velocity (CiA 402 0x6502).
            (obj::SUPPORTED_DRIVE_MODES, 0) => small(1 << 8, 4),
            _ => Err(Self::missing(index)),
        }
    }

    /// Whether `index:sub` takes a write of `len` bytes (`None`: not known yet).
    pub(crate) fn check_writable(
        &self,
        index: u16,
        sub: u8,
        len: Option<usize>,
    ) -> Result<(), SdoAbortCode> {
        match (index, sub) {
            (USER_DATA, 0) => {
                return match len {
                    Some(n) if n > USER_DATA_MAX => Err(SdoAbortCode::LengthTooHigh),
                    _ => Ok(()),
                };
            }
            (obj::HEARTBEAT_PRODUCER, 0)
            | (obj::HEARTBEAT_CONSUMER, 1..=4)
            | (ABORT_CONNECTION_OPTION, 0)
            | (obj::CONTROLWORD, 0)
            | (obj::QUICK_STOP_OPTION, 0)
            | (obj::MODES_OF_OPERATION, 0)
            | (MAX_MOTOR_SPEED, 0)
            | (obj::QUICK_STOP_DECELERATION, 0)
            | (obj::TARGET_VELOCITY, 0)
            | (0x1400..=0x1403 | 0x1800..=0x1803, 1 | 2)
            | (0x1800..=0x1803, 3)
            | (0x1400..=0x1403 | 0x1800..=0x1803, 5)
            | (0x1600..=0x1603 | 0x1A00..=0x1A03, 0..=8) => {}
            _ => {
                // Readable means it exists: read-only; otherwise it is missing.
                return match self.read(index, sub) {
                    Ok(_) => Err(SdoAbortCode::ReadOnly),
                    Err(code) => Err(code),
                };
            }
        }
        match (Self::natural_len(index, sub), len) {
            (Some(n), Some(l)) if l > n => Err(SdoAbortCode::LengthTooHigh),
            (Some(n), Some(l)) if l < n => Err(SdoAbortCode::LengthTooLow),
            _ => Ok(()),
        }
    }

    pub(crate) fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoAbortCode> {
        self.check_writable(index, sub, Some(data.len()))?;
        let mut raw = [0u8; 4];
        if let Some(dst) = raw.get_mut(..data.len().min(4)) {
            dst.copy_from_slice(data.get(..dst.len()).unwrap_or(&[]));
        }
        let v = u32::from_le_bytes(raw);
        match (index, sub) {
            (USER_DATA, 0) => {
                self.user_data.clear();
                self.user_data.extend_from_slice(data);
            }
            (obj::HEARTBEAT_PRODUCER, 0) => {
                self.heartbeat_ms = v as u16;
                self.next_heartbeat = None;
            }
            (obj::HEARTBEAT_CONSUMER, 1..=4) => {
                let i = usize::from(sub) - 1;
                let (node, ms) = consumer_entry(v);
                // CiA 301: bits 31..24 are reserved, and one node is consumed once.
                if v >> 24 != 0 || (ms > 0 && node == 0) {
                    return Err(SdoAbortCode::InvalidValue);
                }
                let twice = self.heartbeat_consumers.iter().enumerate().any(|(j, e)| {
                    let (other, other_ms) = consumer_entry(*e);
                    j != i && ms > 0 && other_ms > 0 && other == node
                });
                if twice {
                    return Err(SdoAbortCode::ParameterIncompatible);
                }
                if let (Some(entry), Some(seen)) = (
                    self.heartbeat_consumers.get_mut(i),
                    self.consumer_seen.get_mut(i),
                ) {
                    *entry = v;
                    *seen = None;
                }
            }
            (ABORT_CONNECTION_OPTION, 0) => {
                let option = v as u16 as i16;
                if !(0..=3).contains(&option) {
                    return Err(SdoAbortCode::InvalidValue);
                }
                self.abort_connection_option = option;
            }
            (obj::CONTROLWORD, 0) => self.controlword = v as u16,
            (obj::QUICK_STOP_OPTION, 0) => {
                let option = v as u16 as i16;
                // This drive stays in quick stop active (options 5..=8) or leaves it for
                // switch on disabled (1, 2); the state machine implements the former.
                if !(0..=8).contains(&option) {
                    return Err(SdoAbortCode::InvalidValue);
                }
                self.quick_stop_option = option;
            }
            (obj::MODES_OF_OPERATION, 0) => {
                let mode = v as u8 as i8;
                if mode != ModeOfOperation::CyclicSynchronousVelocity.raw() {
                    return Err(SdoAbortCode::InvalidValue);
                }
                self.mode = mode;
            }
            (MAX_MOTOR_SPEED, 0) => {
                if v == 0 || v > i32::MAX as u32 {
                    return Err(SdoAbortCode::InvalidValue);
                }
                self.max_speed = v;
            }
            (obj::QUICK_STOP_DECELERATION, 0) => {
                if v == 0 {
                    return Err(SdoAbortCode::ValueTooLow);
                }
                self.quick_stop_deceleration = v;
            }
            (obj::TARGET_VELOCITY, 0) => self.target_velocity = v as i32,
            (0x1400..=0x1403 | 0x1800..=0x1803, _) => self.write_pdo_comm(index, sub, v)?,
            (0x1600..=0x1603 | 0x1A00..=0x1A03, _) => self.write_pdo_mapping(index, sub, v)?,
            _ => return Err(SdoAbortCode::ReadOnly),
        }
        Ok(())
    }
}
