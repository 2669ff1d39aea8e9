//! Object dictionary indices of the CiA 402 profile and the CiA 301 communication objects the
//! CSV process data needs (`docs/protocols/cia402.md` §1.4 and §1.5), and the PDO mapping-entry encoder.
//!
//! Indices are `u16`; sub-indices are 0 unless the name says otherwise.

/// 0x1000 Device type (u32): the low 16 bits are the profile number, 402 (4.4).
pub const DEVICE_TYPE: u16 = 0x1000;
/// The profile number in the low 16 bits of [`DEVICE_TYPE`] for a CiA 402 drive (4.4).
pub const DEVICE_PROFILE_402: u16 = 402;
/// 0x1001 Error register (u8).
pub const ERROR_REGISTER: u16 = 0x1001;
/// 0x1016 Consumer heartbeat time (CiA 301, array of u32): sub 0 the entry count, each entry
/// `node << 16 | time_ms` (`canopen.md` §2.2).
pub const HEARTBEAT_CONSUMER: u16 = 0x1016;
/// 0x1017 Producer heartbeat time (u16, ms; CiA 301).
pub const HEARTBEAT_PRODUCER: u16 = 0x1017;
/// 0x1018 Identity (record: vendor, product, revision, serial).
pub const IDENTITY: u16 = 0x1018;
/// 0x1400 RPDO1 communication parameter (CiA 301: COB-ID, transmission type).
pub const RPDO1_COMM: u16 = 0x1400;
/// 0x1600 RxPDO1 mapping (4.5): sub 0 the entry count, subs 1.. the [`mapping_entry`] values.
pub const RXPDO1_MAPPING: u16 = 0x1600;
/// 0x1800 TPDO1 communication parameter (CiA 301: COB-ID, transmission type).
pub const TPDO1_COMM: u16 = 0x1800;
/// 0x1A00 TxPDO1 mapping (4.5): sub 0 the entry count, subs 1.. the [`mapping_entry`] values.
pub const TXPDO1_MAPPING: u16 = 0x1A00;
/// 0x1C12 SM2 (RxPDO) assignment, EtherCAT CoE (4.5).
pub const SM2_ASSIGN: u16 = 0x1C12;
/// 0x1C13 SM3 (TxPDO) assignment, EtherCAT CoE (4.5).
pub const SM3_ASSIGN: u16 = 0x1C13;
/// 0x603F Error code (u16): the last fault, CiA 402 or manufacturer code (4.4).
pub const ERROR_CODE: u16 = 0x603F;
/// 0x6007 Abort connection option code (i16): what the drive does when its connection to the
/// master is lost (§1.4): 0 nothing, 1 fault, 2 disable voltage, 3 quick stop.
pub const ABORT_CONNECTION_OPTION: u16 = 0x6007;
/// [`ABORT_CONNECTION_OPTION`] value 3: the drive executes a quick stop.
pub const ABORT_CONNECTION_QUICK_STOP: i16 = 3;
/// 0x6040 Controlword (u16, RxPDO; 4.1).
pub const CONTROLWORD: u16 = 0x6040;
/// 0x6041 Statusword (u16, TxPDO; 4.2).
pub const STATUSWORD: u16 = 0x6041;
/// 0x605A Quick stop option code (i16; 4.4).
pub const QUICK_STOP_OPTION: u16 = 0x605A;
/// 0x6060 Modes of operation (i8, write; 4.3).
pub const MODES_OF_OPERATION: u16 = 0x6060;
/// 0x6061 Modes of operation display (i8, read back; 4.3).
pub const MODES_OF_OPERATION_DISPLAY: u16 = 0x6061;
/// 0x6064 Position actual value (i32, increments).
pub const POSITION_ACTUAL: u16 = 0x6064;
/// 0x606C Velocity actual value (i32, increments/s, drive-dependent units).
pub const VELOCITY_ACTUAL: u16 = 0x606C;
/// 0x6071 Target torque (i16, per mille of rated torque).
pub const TARGET_TORQUE: u16 = 0x6071;
/// 0x6072 Max torque (u16, per mille of rated torque).
pub const MAX_TORQUE: u16 = 0x6072;
/// 0x6077 Torque actual value (i16, per mille of rated torque).
pub const TORQUE_ACTUAL: u16 = 0x6077;
/// 0x607A Target position (i32, increments; CSP/PP).
pub const TARGET_POSITION: u16 = 0x607A;
/// 0x6083 Profile acceleration (u32; PV/PP).
pub const PROFILE_ACCELERATION: u16 = 0x6083;
/// 0x6084 Profile deceleration (u32; PV/PP).
pub const PROFILE_DECELERATION: u16 = 0x6084;
/// 0x6085 Quick stop deceleration (u32).
pub const QUICK_STOP_DECELERATION: u16 = 0x6085;
/// 0x608F Position encoder resolution (unit conversion).
pub const POSITION_ENCODER_RESOLUTION: u16 = 0x608F;
/// 0x6091 Gear ratio (unit conversion).
pub const GEAR_RATIO: u16 = 0x6091;
/// 0x60B1 Velocity offset (i32, increments/s; CSP/CSV feed-forward).
pub const VELOCITY_OFFSET: u16 = 0x60B1;
/// 0x60B2 Torque offset (i16, per mille; CSP/CSV feed-forward).
pub const TORQUE_OFFSET: u16 = 0x60B2;
/// 0x60FD Digital inputs (u32).
pub const DIGITAL_INPUTS: u16 = 0x60FD;
/// 0x60FF Target velocity (i32, increments/s; CSV/PV).
pub const TARGET_VELOCITY: u16 = 0x60FF;
/// 0x6502 Supported drive modes (u32 bitmask; 4.3).
pub const SUPPORTED_DRIVE_MODES: u16 = 0x6502;

/// A PDO mapping entry, `index << 16 | sub << 8 | bits` (4.5): `mapping_entry(0x60FF, 0, 32)`
/// is 0x60FF0020, object 0x60FF sub 0, 32 bits long.
pub const fn mapping_entry(index: u16, sub: u8, bits: u8) -> u32 {
    (index as u32) << 16 | (sub as u32) << 8 | bits as u32
}

/// A mapping entry's `(index, sub, bits)`, the inverse of [`mapping_entry`] (4.5).
pub fn decode_mapping_entry(entry: u32) -> (u16, u8, u8) {
    let [index_hi, index_lo, sub, bits] = entry.to_be_bytes();
    (u16::from_be_bytes([index_hi, index_lo]), sub, bits)
}
