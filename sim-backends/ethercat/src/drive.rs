//! An emulated CiA 402 drive in cyclic synchronous velocity mode on EtherCAT: one [`Esc`], a
//! CoE object dictionary behind the [`SdoServer`], the [`DriveStateMachine`] and a
//! [`WheelModel`] (`docs/protocols/ethercat.md` §3.4-§3.6, `docs/protocols/cia402.md` §1).
//!
//! What it models, and the choices made:
//! - **SII** ([`CsvDriveConfig::eeprom`]): identity, the standard CoE mailbox (SM0 out
//!   0x1000/128, SM1 in 0x1080/128), General with the name as order string and CoE details
//!   SDO + SDO information + PDO assign + PDO config (0x0F), FMMUs [outputs, inputs, SM status], SM0..SM3
//!   (controls 0x26, 0x22, 0x64, 0x20; SM2 0x24 without [`CsvDriveConfig::sm_watchdog_trigger`]).
//!   Names are cut to 64 bytes, ethercrab's limit.
//! - **Object dictionary**: 0x1000, 0x1001, 0x1008 (the name), 0x1018:1-4, 0x1C00 = [4; 1, 2,
//!   3, 4], 0x1C12 / 0x1C13 (assign, up to 4 entries, only 0x1600 / 0x1A00), 0x1600 / 0x1A00
//!   (up to 8 entries, defaults [`CsvRxPdo::MAPPING`] / [`CsvTxPdo::MAPPING`]), 0x603F,
//!   0x6040, 0x6041, 0x6060 (0 or 9 only), 0x6061, 0x6064, 0x606C, 0x6077, 0x6080, 0x6085,
//!   0x60FF, 0x6502. Assignment and mapping change only in PRE-OP (else 0x08000022) and an
//!   entry only while sub 0 is 0 (0x06010003); mappable are 0x6040/16, 0x60FF/32, 0x6060/8
//!   (outputs), 0x6041/16, 0x6064/32, 0x606C/32, 0x603F/16, 0x6061/8, 0x6077/16 (inputs) and
//!   index-0 padding of whole bytes; at most 128 bytes per direction. SDO Information
//!   (`docs/protocols/ethercat.md` §3.10) lists and describes exactly these objects, with
//!   their CoE data types, object codes, access and PDO mappability.
//! - **AL**: the [`Esc`] refuses SAFE-OP unless SM2/SM3 and their FMMUs match the mapping
//!   (0x001D / 0x001E), and with [`CsvDriveConfig::sync0_required`] OP unless DC SYNC0 is
//!   configured (0x0030), see [`crate::esc::AlChecks`]. SYNC0 pulses themselves are
//!   not modelled: the drive cycles on each process-data write either way.
//! - **Process data**: outputs are taken only in OP, after each datagram that wrote SM2
//!   (controlword, target velocity, optionally the mode), and each such write runs one cycle of
//!   the state machine. Inputs (statusword, position, velocity ...) are written into SM3 before
//!   every datagram in SAFE-OP and OP. **Leaving OP** (an AL request down, or an error) acts
//!   like the CiA 402 abort-connection option "disable voltage": the state machine gets
//!   controlword 0 (to switch on disabled) and the stored controlword and target become 0.
//! - **SM watchdog** (`docs/protocols/ethercat.md` §3.8): once outputs have reached SM2 in OP,
//!   an expired process-data watchdog of the [`Esc`] (no output write for divider x time,
//!   100 ms at the power-on registers) drops the drive to SAFE-OP with the error bit and AL
//!   status code 0x001B, and leaves OP as above: the target is zeroed and the wheel brakes.
//!   The master acknowledges the error (AL control bit 4) to go back up.
//! - **Wheel**: follows 0x60FF (clamped to 0x6080) at `max_acceleration` in operation enabled
//!   with mode 9; brakes at 0x6085 in every other state (quick stop active included); it keeps
//!   integrating while the drive is disconnected from the chain.
//! - **Faults**: [`CsvDrive::inject_fault`] starts the fault reaction (statusword 0x000F) and
//!   the next cycle (or, outside OP, the next frame) reaches fault with 0x603F = the code and
//!   0x1001 = 0x21. No Emergency is sent (ethercrab panics on one, 2.6). A persistent fault
//!   faults again with the same code at once after a reset.

use tandem_cia402::objects as obj;
use tandem_cia402::{
    CsvRxPdo, CsvTxPdo, DriveState, DriveStateMachine, ModeOfOperation, WheelModel,
};
use tandem_hal::MonoTime;

use super::esc::{
    AL_CODE_SM_WATCHDOG, AlChecks, Esc, EscConfig, SM_CONTROL_WATCHDOG, SUPPORT_DC64_SYNC,
};
use super::frame::{Command, PduMut};
use super::mailbox::{
    EntryInfo, MailboxStats, ObjectDictionary, ObjectInfo, SdoAbort, SdoServer, access, object_code,
};
use super::sii::{
    COE_PDO_ASSIGN, COE_PDO_CONFIG, COE_SDO, COE_SDO_INFO, FMMU_INPUTS, FMMU_OUTPUTS,
    FMMU_SM_STATUS, SiiBuilder, SiiMailbox, SiiSyncManager,
};

/// 0x1008 manufacturer device name (visible string).
pub const DEVICE_NAME: u16 = 0x1008;
/// 0x1C00 sync manager communication types.
pub const SM_COMM_TYPES: u16 = 0x1C00;
/// 0x6080 max motor speed (u32, increments/s).
pub const MAX_MOTOR_SPEED: u16 = 0x6080;
/// The physical start of SM2 (outputs).
pub const SM2_START: u16 = 0x1100;
/// The physical start of SM3 (inputs).
pub const SM3_START: u16 = 0x1180;
/// The largest process image per direction, bytes.
pub const MAX_PD_LEN: usize = 128;
/// 0x1001 while faulted: generic error (bit 0) and device profile specific (bit 5).
const FAULT_REGISTER: u8 = 0x21;
/// Most entries of an assignment object (0x1C12 / 0x1C13).
const MAX_ASSIGN: usize = 4;
/// Most entries of a mapping object (0x1600 / 0x1A00).
const MAX_MAP: usize = 8;
/// The mailbox size, bytes (SM0 and SM1).
const MAILBOX_LEN: usize = 128;

/// How one emulated drive is built. Units: increments, increments/s, increments/s^2.
#[derive(Debug, Clone, PartialEq)]
pub struct CsvDriveConfig {
    /// Vendor id (SII word 0x0008, 0x1018:1); default 0x0000_009A (Elmo).
    pub vendor_id: u32,
    /// Product code (0x1018:2); default 0x0003_0924 (Elmo Gold).
    pub product_code: u32,
    /// Revision (0x1018:3); default 1.
    pub revision: u32,
    /// Serial number (0x1018:4); default 0 (the chain constructors number them 1..=n).
    pub serial: u32,
    /// The SII General order string, what ethercrab's `name()` returns, and 0x1008; default
    /// "tandem CSV drive". Cut to 64 bytes.
    pub name: String,
    /// The acceleration the wheel follows 0x60FF with, increments/s^2 (default 2_000_000).
    pub max_acceleration: f64,
    /// 0x6085 quick stop deceleration, increments/s^2 (default 4_000_000).
    pub quick_stop_deceleration: u32,
    /// 0x6080 max motor speed, increments/s (default 10_000_000).
    pub max_speed: u32,
    /// Whether 0x0008 advertises 64-bit DC with SYNC support (0x010C; default true).
    pub dc: bool,
    /// Whether the drive refuses OP unless DC SYNC0 is configured (AL status code 0x0030), as
    /// drives that run their cyclic synchronous modes on the SYNC0 interrupt do; default
    /// false. Needs `dc`.
    pub sync0_required: bool,
    /// Whether the SII's SM2 control byte enables the watchdog trigger (bit 6: 0x64, the
    /// default true) or leaves it to the master (0x24).
    pub sm_watchdog_trigger: bool,
}

impl Default for CsvDriveConfig {
    fn default() -> Self {
        CsvDriveConfig {
            vendor_id: 0x0000_009A,
            product_code: 0x0003_0924,
            revision: 1,
            serial: 0,
            name: "tandem CSV drive".to_owned(),
            max_acceleration: 2_000_000.0,
            quick_stop_deceleration: 4_000_000,
            max_speed: 10_000_000,
            dc: true,
            sync0_required: false,
            sm_watchdog_trigger: true,
        }
    }
}

impl CsvDriveConfig {
    /// The name as it goes into the SII: at most 64 bytes, cut at a character boundary.
    pub fn sii_name(&self) -> &str {
        let mut end = self.name.len().min(64);
        while !self.name.is_char_boundary(end) {
            end -= 1;
        }
        self.name.get(..end).unwrap_or_default()
    }

    /// The SII EEPROM image of this drive (see the module docs).
    pub fn eeprom(&self) -> Vec<u16> {
        SiiBuilder::new(
            self.vendor_id,
            self.product_code,
            self.revision,
            self.serial,
        )
        .mailbox(SiiMailbox::STANDARD_COE)
        .name(self.sii_name())
        .coe_details(COE_SDO | COE_SDO_INFO | COE_PDO_ASSIGN | COE_PDO_CONFIG)
        .fmmus(&[FMMU_OUTPUTS, FMMU_INPUTS, FMMU_SM_STATUS])
        .sync_managers(&self.sync_managers())
        .build()
    }

    /// The SII's sync managers: [`SiiSyncManager::STANDARD`], SM2 without the watchdog
    /// trigger unless [`sm_watchdog_trigger`](Self::sm_watchdog_trigger).
    fn sync_managers(&self) -> [SiiSyncManager; 4] {
        let mut sms = SiiSyncManager::STANDARD;
        if !self.sm_watchdog_trigger
            && let Some(sm2) = sms.get_mut(2)
        {
            sm2.control &= !SM_CONTROL_WATCHDOG;
        }
        sms
    }
}

/// Counters of one drive.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DriveStats {
    /// The SDO server's counters.
    pub mailbox: MailboxStats,
    /// Responses lost because the master had not read the previous one.
    pub mailbox_overruns: u64,
    /// Output writes taken in OP (cycles of the state machine).
    pub output_cycles: u64,
    /// Output writes ignored outside OP.
    pub outputs_ignored: u64,
    /// Times the SM watchdog took the drive out of OP (AL status code 0x001B).
    pub watchdog_trips: u64,
}

/// A PDO assignment (0x1C12 / 0x1C13).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Assign {
    count: u8,
    entries: [u16; MAX_ASSIGN],
}

/// A PDO mapping (0x1600 / 0x1A00).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Mapping {
    count: u8,
    entries: [u32; MAX_MAP],
}

impl Mapping {
    fn new(defaults: &[u32]) -> Self {
        let mut entries = [0u32; MAX_MAP];
        for (e, d) in entries.iter_mut().zip(defaults) {
            *e = *d;
        }
        Mapping {
            count: u8::try_from(defaults.len()).unwrap_or(0),
            entries,
        }
    }

    fn active(&self) -> &[u32] {
        self.entries
            .get(..usize::from(self.count))
            .unwrap_or_default()
    }

    /// Total length, bytes (entries are whole bytes).
    fn len_bytes(&self) -> usize {
        self.active()
            .iter()
            .map(|e| usize::from(obj::decode_mapping_entry(*e).2) / 8)
            .sum()
    }
}

/// The object values of one drive (the CoE object dictionary).
#[derive(Debug, Clone)]
struct Objects {
    identity: [u32; 4],
    name: String,
    sm: DriveStateMachine,
    controlword: u16,
    target_velocity: i32,
    mode: i8,
    quick_stop_deceleration: u32,
    max_speed: u32,
    error_register: u8,
    wheel: WheelModel,
    rx_assign: Assign,
    tx_assign: Assign,
    rx_map: Mapping,
    tx_map: Mapping,
    /// The AL state the dictionary is accessed in (mapping changes need PRE-OP).
    al_state: u8,
}

fn natural_len(index: u16, sub: u8) -> Option<usize> {
    Some(match (index, sub) {
        (obj::DEVICE_TYPE, 0) => 4,
        (obj::ERROR_REGISTER, 0) => 1,
        (obj::IDENTITY, 0) => 1,
        (obj::IDENTITY, 1..=4) => 4,
        (SM_COMM_TYPES, 0..=4) => 1,
        (obj::SM2_ASSIGN | obj::SM3_ASSIGN, 0) => 1,
        (obj::SM2_ASSIGN | obj::SM3_ASSIGN, 1..=4) => 2,
        (obj::RXPDO1_MAPPING | obj::TXPDO1_MAPPING, 0) => 1,
        (obj::RXPDO1_MAPPING | obj::TXPDO1_MAPPING, 1..=8) => 4,
        (obj::ERROR_CODE | obj::CONTROLWORD | obj::STATUSWORD | obj::TORQUE_ACTUAL, 0) => 2,
        (obj::MODES_OF_OPERATION | obj::MODES_OF_OPERATION_DISPLAY, 0) => 1,
        (obj::POSITION_ACTUAL | obj::VELOCITY_ACTUAL | obj::TARGET_VELOCITY, 0) => 4,
        (MAX_MOTOR_SPEED | obj::QUICK_STOP_DECELERATION | obj::SUPPORTED_DRIVE_MODES, 0) => 4,
        _ => return None,
    })
}

fn has_index(index: u16) -> bool {
    natural_len(index, 0).is_some() || index == DEVICE_NAME
}

/// CoE data type indices (ETG.1000.6 Table 63).
const INT8: u16 = 0x0002;
const INT16: u16 = 0x0003;
const INT32: u16 = 0x0004;
const UINT8: u16 = 0x0005;
const UINT16: u16 = 0x0006;
const UINT32: u16 = 0x0007;
const VISIBLE_STRING: u16 = 0x0009;
const PDO_MAPPING: u16 = 0x0021;
const IDENTITY_TYPE: u16 = 0x0023;

/// One object of the dictionary as SDO Information describes it: index, object code, data
/// type, highest sub-index, name, and the data type, access and name of the entries (sub 0 of
/// an ARRAY or RECORD is the UINT8 count, read-only unless the entries are configured).
struct ObjectEntry {
    index: u16,
    code: u8,
    data_type: u16,
    max_sub: u8,
    name: &'static str,
    entry_type: u16,
    access: u16,
    entry_name: &'static str,
}

const RO: u16 = access::READ;
const RW: u16 = access::READ | access::WRITE;
const RW_PRE_OP: u16 = access::READ | access::WRITE_PRE_OP;

const fn var(index: u16, data_type: u16, access: u16, name: &'static str) -> ObjectEntry {
    ObjectEntry {
        index,
        code: object_code::VAR,
        data_type,
        max_sub: 0,
        name,
        entry_type: data_type,
        access,
        entry_name: name,
    }
}

/// The objects of `CsvDrive`'s dictionary, ascending (the module docs list them).
const OBJECTS: [ObjectEntry; 21] = [
    var(obj::DEVICE_TYPE, UINT32, RO, "Device type"),
    var(obj::ERROR_REGISTER, UINT8, RO, "Error register"),
    var(DEVICE_NAME, VISIBLE_STRING, RO, "Manufacturer device name"),
    ObjectEntry {
        index: obj::IDENTITY,
        code: object_code::RECORD,
        data_type: IDENTITY_TYPE,
        max_sub: 4,
        name: "Identity",
        entry_type: UINT32,
        access: RO,
        entry_name: "",
    },
    ObjectEntry {
        index: obj::RXPDO1_MAPPING,
        code: object_code::RECORD,
        data_type: PDO_MAPPING,
        max_sub: MAX_MAP as u8,
        name: "RxPDO 1 mapping",
        entry_type: UINT32,
        access: RW_PRE_OP,
        entry_name: "Mapped object",
    },
    ObjectEntry {
        index: obj::TXPDO1_MAPPING,
        code: object_code::RECORD,
        data_type: PDO_MAPPING,
        max_sub: MAX_MAP as u8,
        name: "TxPDO 1 mapping",
        entry_type: UINT32,
        access: RW_PRE_OP,
        entry_name: "Mapped object",
    },
    ObjectEntry {
        index: SM_COMM_TYPES,
        code: object_code::ARRAY,
        data_type: UINT8,
        max_sub: 4,
        name: "Sync manager communication type",
        entry_type: UINT8,
        access: RO,
        entry_name: "Communication type",
    },
    ObjectEntry {
        index: obj::SM2_ASSIGN,
        code: object_code::ARRAY,
        data_type: UINT16,
        max_sub: MAX_ASSIGN as u8,
        name: "Sync manager 2 PDO assignment",
        entry_type: UINT16,
        access: RW_PRE_OP,
        entry_name: "Assigned PDO",
    },
    ObjectEntry {
        index: obj::SM3_ASSIGN,
        code: object_code::ARRAY,
        data_type: UINT16,
        max_sub: MAX_ASSIGN as u8,
        name: "Sync manager 3 PDO assignment",
        entry_type: UINT16,
        access: RW_PRE_OP,
        entry_name: "Assigned PDO",
    },
    var(obj::ERROR_CODE, UINT16, RO | access::TXPDO, "Error code"),
    var(obj::CONTROLWORD, UINT16, RW | access::RXPDO, "Controlword"),
    var(obj::STATUSWORD, UINT16, RO | access::TXPDO, "Statusword"),
    var(
        obj::MODES_OF_OPERATION,
        INT8,
        RW | access::RXPDO,
        "Modes of operation",
    ),
    var(
        obj::MODES_OF_OPERATION_DISPLAY,
        INT8,
        RO | access::TXPDO,
        "Modes of operation display",
    ),
    var(
        obj::POSITION_ACTUAL,
        INT32,
        RO | access::TXPDO,
        "Position actual value",
    ),
    var(
        obj::VELOCITY_ACTUAL,
        INT32,
        RO | access::TXPDO,
        "Velocity actual value",
    ),
    var(
        obj::TORQUE_ACTUAL,
        INT16,
        RO | access::TXPDO,
        "Torque actual value",
    ),
    var(MAX_MOTOR_SPEED, UINT32, RW, "Max motor speed"),
    var(
        obj::QUICK_STOP_DECELERATION,
        UINT32,
        RW,
        "Quick stop deceleration",
    ),
    var(
        obj::TARGET_VELOCITY,
        INT32,
        RW | access::RXPDO,
        "Target velocity",
    ),
    var(
        obj::SUPPORTED_DRIVE_MODES,
        UINT32,
        RO,
        "Supported drive modes",
    ),
];

/// The names of the identity record's entries (0x1018:1..4).
const IDENTITY_NAMES: [&str; 4] = [
    "Vendor ID",
    "Product code",
    "Revision number",
    "Serial number",
];

fn object_entry(index: u16) -> Option<&'static ObjectEntry> {
    OBJECTS.iter().find(|o| o.index == index)
}

fn bit_len(data_type: u16) -> u16 {
    match data_type {
        INT8 | UINT8 => 8,
        INT16 | UINT16 => 16,
        _ => 32,
    }
}

/// The bit length `index:sub` maps with in the given direction (`outputs` = RxPDO).
fn mappable(index: u16, sub: u8, outputs: bool) -> Option<u8> {
    if sub != 0 {
        return None;
    }
    match (outputs, index) {
        (true, obj::CONTROLWORD) => Some(16),
        (true, obj::TARGET_VELOCITY) => Some(32),
        (true, obj::MODES_OF_OPERATION) => Some(8),
        (false, obj::STATUSWORD | obj::ERROR_CODE | obj::TORQUE_ACTUAL) => Some(16),
        (false, obj::POSITION_ACTUAL | obj::VELOCITY_ACTUAL) => Some(32),
        (false, obj::MODES_OF_OPERATION_DISPLAY) => Some(8),
        _ => None,
    }
}

impl Objects {
    fn statusword(&self) -> u16 {
        self.sm.statusword()
    }

    fn out_len(&self) -> usize {
        self.assigned_len(true)
    }

    fn in_len(&self) -> usize {
        self.assigned_len(false)
    }

    fn assigned_len(&self, outputs: bool) -> usize {
        let (assign, map) = if outputs {
            (&self.rx_assign, &self.rx_map)
        } else {
            (&self.tx_assign, &self.tx_map)
        };
        if assign.count == 0 {
            0
        } else {
            // Only one PDO per direction exists, so every assignment names it.
            map.len_bytes()
        }
    }

    /// The value of a mappable object as little-endian bytes.
    fn pdo_value(&self, index: u16) -> u32 {
        match index {
            obj::STATUSWORD => u32::from(self.statusword()),
            obj::ERROR_CODE => u32::from(self.sm.error_code()),
            obj::POSITION_ACTUAL => self.wheel.position_counts() as u32,
            obj::VELOCITY_ACTUAL => self.wheel.velocity_counts() as u32,
            obj::MODES_OF_OPERATION_DISPLAY | obj::MODES_OF_OPERATION => u32::from(self.mode as u8),
            obj::CONTROLWORD => u32::from(self.controlword),
            obj::TARGET_VELOCITY => self.target_velocity as u32,
            _ => 0,
        }
    }

    fn set_from_pdo(&mut self, index: u16, v: u32) {
        match index {
            obj::CONTROLWORD => self.controlword = v as u16,
            obj::TARGET_VELOCITY => self.target_velocity = v as i32,
            obj::MODES_OF_OPERATION => {
                let m = v as u8 as i8;
                // The PDO carries the mode only where the SDO would take it.
                if m == 0 || m == ModeOfOperation::CyclicSynchronousVelocity.raw() {
                    self.mode = m;
                }
            }
            _ => {}
        }
    }

    fn check_len(index: u16, sub: u8, len: usize) -> Result<(), SdoAbort> {
        match natural_len(index, sub) {
            Some(n) if len > n => Err(SdoAbort::LengthTooHigh),
            Some(n) if len < n => Err(SdoAbort::LengthTooLow),
            _ => Ok(()),
        }
    }

    fn write_assign(&mut self, index: u16, sub: u8, v: u32) -> Result<(), SdoAbort> {
        if self.al_state != 2 {
            return Err(SdoAbort::DeviceState);
        }
        let outputs = index == obj::SM2_ASSIGN;
        let pdo = if outputs {
            obj::RXPDO1_MAPPING
        } else {
            obj::TXPDO1_MAPPING
        };
        let a = if outputs {
            &mut self.rx_assign
        } else {
            &mut self.tx_assign
        };
        if sub == 0 {
            let n = usize::try_from(v).unwrap_or(usize::MAX);
            if n > MAX_ASSIGN {
                return Err(SdoAbort::ValueTooHigh);
            }
            if a.entries.iter().take(n).any(|e| *e != pdo) {
                return Err(SdoAbort::ValueRange);
            }
            a.count = n as u8;
            return Ok(());
        }
        if a.count != 0 {
            return Err(SdoAbort::SubIndexZeroFirst);
        }
        if v != u32::from(pdo) {
            return Err(SdoAbort::ValueRange);
        }
        let slot = a
            .entries
            .get_mut(usize::from(sub) - 1)
            .ok_or(SdoAbort::NoSubIndex)?;
        *slot = pdo;
        Ok(())
    }

    fn write_mapping(&mut self, index: u16, sub: u8, v: u32) -> Result<(), SdoAbort> {
        if self.al_state != 2 {
            return Err(SdoAbort::DeviceState);
        }
        let outputs = index == obj::RXPDO1_MAPPING;
        let m = if outputs {
            &mut self.rx_map
        } else {
            &mut self.tx_map
        };
        if sub == 0 {
            let n = usize::try_from(v).unwrap_or(usize::MAX);
            if n > MAX_MAP {
                return Err(SdoAbort::ValueTooHigh);
            }
            let entries = m.entries.get(..n).unwrap_or_default();
            if entries.contains(&0) {
                return Err(SdoAbort::CannotMap);
            }
            let bytes: usize = entries
                .iter()
                .map(|e| usize::from(obj::decode_mapping_entry(*e).2) / 8)
                .sum();
            if bytes > MAX_PD_LEN {
                return Err(SdoAbort::PdoTooLong);
            }
            m.count = n as u8;
            return Ok(());
        }
        if m.count != 0 {
            return Err(SdoAbort::SubIndexZeroFirst);
        }
        let (i, s, bits) = obj::decode_mapping_entry(v);
        let ok = if i == 0 {
            // Padding: a gap of whole bytes.
            s == 0 && bits > 0 && bits % 8 == 0
        } else {
            mappable(i, s, outputs) == Some(bits)
        };
        if !ok {
            return Err(SdoAbort::CannotMap);
        }
        let slot = m
            .entries
            .get_mut(usize::from(sub) - 1)
            .ok_or(SdoAbort::NoSubIndex)?;
        *slot = v;
        Ok(())
    }
}

impl ObjectDictionary for Objects {
    fn read(&self, index: u16, sub: u8, out: &mut [u8]) -> Result<usize, SdoAbort> {
        let mut put = |v: u32, len: usize| -> Result<usize, SdoAbort> {
            let bytes = v.to_le_bytes();
            let dst = out.get_mut(..len).ok_or(SdoAbort::ObjectTooLarge)?;
            dst.copy_from_slice(bytes.get(..len).ok_or(SdoAbort::General)?);
            Ok(len)
        };
        let missing = || {
            if has_index(index) {
                SdoAbort::NoSubIndex
            } else {
                SdoAbort::NoObject
            }
        };
        match (index, sub) {
            (DEVICE_NAME, 0) => {
                let name = self.name.as_bytes();
                let dst = out.get_mut(..name.len()).ok_or(SdoAbort::ObjectTooLarge)?;
                dst.copy_from_slice(name);
                Ok(name.len())
            }
            (obj::DEVICE_TYPE, 0) => put(0x0002_0000 | u32::from(obj::DEVICE_PROFILE_402), 4),
            (obj::ERROR_REGISTER, 0) => put(u32::from(self.error_register), 1),
            (obj::IDENTITY, 0) => put(4, 1),
            (obj::IDENTITY, 1..=4) => put(
                self.identity
                    .get(usize::from(sub) - 1)
                    .copied()
                    .unwrap_or(0),
                4,
            ),
            // Sub n: the communication type of SM n-1: mailbox out, mailbox in, outputs, inputs.
            (SM_COMM_TYPES, 0) => put(4, 1),
            (SM_COMM_TYPES, 1..=4) => put(u32::from(sub), 1),
            (obj::SM2_ASSIGN | obj::SM3_ASSIGN, _) => {
                let a = if index == obj::SM2_ASSIGN {
                    &self.rx_assign
                } else {
                    &self.tx_assign
                };
                match sub {
                    0 => put(u32::from(a.count), 1),
                    1..=4 => put(
                        u32::from(a.entries.get(usize::from(sub) - 1).copied().unwrap_or(0)),
                        2,
                    ),
                    _ => Err(missing()),
                }
            }
            (obj::RXPDO1_MAPPING | obj::TXPDO1_MAPPING, _) => {
                let m = if index == obj::RXPDO1_MAPPING {
                    &self.rx_map
                } else {
                    &self.tx_map
                };
                match sub {
                    0 => put(u32::from(m.count), 1),
                    1..=8 => put(m.entries.get(usize::from(sub) - 1).copied().unwrap_or(0), 4),
                    _ => Err(missing()),
                }
            }
            (obj::ERROR_CODE, 0) => put(u32::from(self.sm.error_code()), 2),
            (obj::CONTROLWORD, 0) => put(u32::from(self.controlword), 2),
            (obj::STATUSWORD, 0) => put(u32::from(self.statusword()), 2),
            (obj::MODES_OF_OPERATION | obj::MODES_OF_OPERATION_DISPLAY, 0) => {
                put(u32::from(self.mode as u8), 1)
            }
            (obj::POSITION_ACTUAL | obj::VELOCITY_ACTUAL, 0) => put(self.pdo_value(index), 4),
            (obj::TORQUE_ACTUAL, 0) => put(0, 2),
            (obj::TARGET_VELOCITY, 0) => put(self.target_velocity as u32, 4),
            (MAX_MOTOR_SPEED, 0) => put(self.max_speed, 4),
            (obj::QUICK_STOP_DECELERATION, 0) => put(self.quick_stop_deceleration, 4),
            // Bit 8: cyclic synchronous velocity (CiA 402 0x6502).
            (obj::SUPPORTED_DRIVE_MODES, 0) => put(1 << 8, 4),
            _ => Err(missing()),
        }
    }

    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoAbort> {
        let writable = matches!(
            (index, sub),
            (obj::SM2_ASSIGN | obj::SM3_ASSIGN, 0..=4)
                | (obj::RXPDO1_MAPPING | obj::TXPDO1_MAPPING, 0..=8)
                | (obj::CONTROLWORD, 0)
                | (obj::MODES_OF_OPERATION, 0)
                | (obj::TARGET_VELOCITY, 0)
                | (MAX_MOTOR_SPEED, 0)
                | (obj::QUICK_STOP_DECELERATION, 0)
        );
        if !writable {
            // Readable means it exists: read-only; otherwise it is missing.
            let mut scratch = [0u8; 64];
            return match self.read(index, sub, &mut scratch) {
                Ok(_) | Err(SdoAbort::ObjectTooLarge) => Err(SdoAbort::ReadOnly),
                Err(e) => Err(e),
            };
        }
        Self::check_len(index, sub, data.len())?;
        let mut raw = [0u8; 4];
        for (r, d) in raw.iter_mut().zip(data) {
            *r = *d;
        }
        let v = u32::from_le_bytes(raw);
        match index {
            obj::SM2_ASSIGN | obj::SM3_ASSIGN => self.write_assign(index, sub, v),
            obj::RXPDO1_MAPPING | obj::TXPDO1_MAPPING => self.write_mapping(index, sub, v),
            obj::CONTROLWORD => {
                self.controlword = v as u16;
                Ok(())
            }
            obj::TARGET_VELOCITY => {
                self.target_velocity = v as i32;
                Ok(())
            }
            obj::MODES_OF_OPERATION => {
                let m = v as u8 as i8;
                if m != 0 && m != ModeOfOperation::CyclicSynchronousVelocity.raw() {
                    return Err(SdoAbort::ValueRange);
                }
                self.mode = m;
                Ok(())
            }
            MAX_MOTOR_SPEED => {
                if v == 0 || v > i32::MAX as u32 {
                    return Err(SdoAbort::ValueRange);
                }
                self.max_speed = v;
                Ok(())
            }
            obj::QUICK_STOP_DECELERATION => {
                if v == 0 {
                    return Err(SdoAbort::ValueTooLow);
                }
                self.quick_stop_deceleration = v;
                Ok(())
            }
            _ => Err(SdoAbort::ReadOnly),
        }
    }

    fn object_list(&self, out: &mut [u16]) -> usize {
        for (slot, o) in out.iter_mut().zip(&OBJECTS) {
            *slot = o.index;
        }
        out.len().min(OBJECTS.len())
    }

    fn object_info(&self, index: u16) -> Option<ObjectInfo> {
        object_entry(index).map(|o| ObjectInfo {
            data_type: o.data_type,
            max_sub: o.max_sub,
            object_code: o.code,
            name: o.name,
        })
    }

    fn entry_info(&self, index: u16, sub: u8) -> Option<EntryInfo> {
        let o = object_entry(index)?;
        if sub > o.max_sub {
            return None;
        }
        if o.code != object_code::VAR && sub == 0 {
            // The count: written (to 0 and back) where the entries are configured.
            return Some(EntryInfo {
                data_type: UINT8,
                bit_len: 8,
                access: o.access & !(access::RXPDO | access::TXPDO),
                name: "Number of entries",
            });
        }
        let bit_len = if index == DEVICE_NAME {
            u16::try_from(self.name.len() * 8).unwrap_or(u16::MAX)
        } else {
            bit_len(o.entry_type)
        };
        let name = if index == obj::IDENTITY {
            IDENTITY_NAMES
                .get(usize::from(sub).saturating_sub(1))
                .copied()
                .unwrap_or("")
        } else {
            o.entry_name
        };
        Some(EntryInfo {
            data_type: o.entry_type,
            bit_len,
            access: o.access,
            name,
        })
    }
}

/// One emulated CiA 402 CSV drive: an ESC, a CoE object dictionary, the drive state machine
/// and a wheel (see the module docs).
#[derive(Debug, Clone)]
pub struct CsvDrive {
    config: CsvDriveConfig,
    esc: Esc,
    od: Objects,
    sdo: SdoServer,
    /// Request and response buffers of the mailbox, [`MAILBOX_LEN`] bytes each.
    mbx_request: Vec<u8>,
    mbx_response: Vec<u8>,
    fault_persistent: bool,
    last_time: Option<MonoTime>,
    /// The `now` of the last [`CsvDrive::advance`] (the frame being processed).
    frame_time: MonoTime,
    /// 0x60FF as it was after the last PDU, to see it change.
    seen_target: i32,
    /// When 0x60FF took a new value (by PDO or SDO), on the frames' clock.
    target_changed_at: Option<MonoTime>,
    /// How many times 0x60FF took a new value.
    target_changes: u64,
    /// The largest step of 0x60FF in the frame being processed, increments/s.
    frame_target_step: u32,
    last_al_state: u8,
    /// Outputs reached SM2 since the drive entered OP: from then on the SM watchdog counts.
    outputs_in_op: bool,
    stats: DriveStats,
}

impl CsvDrive {
    /// A drive in INIT, last in its line, its state machine in switch on disabled (the
    /// automatic transition 1 has run), the wheel at rest at 0.
    pub fn new(config: CsvDriveConfig) -> Self {
        let esc = Esc::new(EscConfig {
            eeprom: config.eeprom(),
            support_flags: if config.dc { SUPPORT_DC64_SYNC } else { 0 },
            last_in_line: true,
        });
        let mut sm = DriveStateMachine::new();
        sm.apply(0);
        let od = Objects {
            identity: [
                config.vendor_id,
                config.product_code,
                config.revision,
                config.serial,
            ],
            name: config.sii_name().to_owned(),
            sm,
            controlword: 0,
            target_velocity: 0,
            mode: 0,
            quick_stop_deceleration: config.quick_stop_deceleration,
            max_speed: config.max_speed,
            error_register: 0,
            wheel: WheelModel::new(),
            rx_assign: Assign {
                count: 1,
                entries: [obj::RXPDO1_MAPPING, 0, 0, 0],
            },
            tx_assign: Assign {
                count: 1,
                entries: [obj::TXPDO1_MAPPING, 0, 0, 0],
            },
            rx_map: Mapping::new(&CsvRxPdo::MAPPING),
            tx_map: Mapping::new(&CsvTxPdo::MAPPING),
            al_state: 1,
        };
        let mut d = CsvDrive {
            config,
            esc,
            od,
            sdo: SdoServer::new(),
            mbx_request: vec![0; MAILBOX_LEN],
            mbx_response: vec![0; MAILBOX_LEN],
            fault_persistent: false,
            last_time: None,
            frame_time: MonoTime::ZERO,
            seen_target: 0,
            target_changed_at: None,
            target_changes: 0,
            frame_target_step: 0,
            last_al_state: 1,
            outputs_in_op: false,
            stats: DriveStats::default(),
        };
        d.update_al_checks();
        d
    }

    /// The CiA 402 state.
    pub fn state(&self) -> DriveState {
        self.od.sm.state()
    }

    /// The statusword 0x6041.
    pub fn statusword(&self) -> u16 {
        self.od.statusword()
    }

    /// The controlword 0x6040 last received (0 after leaving OP).
    pub fn controlword(&self) -> u16 {
        self.od.controlword
    }

    /// The target velocity 0x60FF last received, increments/s.
    pub fn target_velocity(&self) -> i32 {
        self.od.target_velocity
    }

    /// When the target velocity 0x60FF last took a new value (a PDO, an SDO download, or 0 on
    /// leaving OP): the time of the frame that carried it, as given to [`CsvDrive::advance`]
    /// (the chain advances every drive to the frame's time before its PDUs). `None` while it
    /// has kept its initial 0. A latency hook: when a new setpoint reached the drive.
    pub fn target_velocity_changed_at(&self) -> Option<MonoTime> {
        self.target_changed_at
    }

    /// How many times the target velocity 0x60FF took a new value.
    pub fn target_velocity_changes(&self) -> u64 {
        self.target_changes
    }

    /// The largest step of the target velocity 0x60FF, increments/s, since the last
    /// [`CsvDrive::advance`] (the frame being or last processed); 0 when it did not change.
    pub fn frame_target_step(&self) -> u32 {
        self.frame_target_step
    }

    /// The wheel's speed, increments/s (unrounded).
    pub fn velocity(&self) -> f64 {
        self.od.wheel.velocity
    }

    /// The wheel's position, increments (unrounded, not wrapped; 0x6064 wraps it to i32).
    pub fn position(&self) -> f64 {
        self.od.wheel.position
    }

    /// The mode of operation 0x6060 as written (by SDO or a mapped output).
    pub fn mode(&self) -> ModeOfOperation {
        ModeOfOperation::from_raw(self.od.mode)
    }

    /// The error code 0x603F (0 without a fault).
    pub fn error_code(&self) -> u16 {
        self.od.sm.error_code()
    }

    /// A drive fault with error `code` (0x603F): fault reaction active, then fault on the
    /// next cycle. Ignored while already faulted.
    pub fn inject_fault(&mut self, code: u16) {
        if self.od.sm.state().is_fault() {
            return;
        }
        self.od.sm.inject_fault(code);
        self.od.error_register = FAULT_REGISTER;
    }

    /// Makes faults persistent (`true`): a fault reset finds the cause still there and the
    /// drive faults again at once with the same code.
    pub fn set_fault_persistent(&mut self, persistent: bool) {
        self.fault_persistent = persistent;
    }

    /// The AL state: 1 INIT, 2 PRE-OP, 4 SAFE-OP, 8 OP.
    pub fn al_state(&self) -> u8 {
        self.esc.al_state()
    }

    /// The ESC (registers, SII, AL status).
    pub fn esc(&self) -> &Esc {
        &self.esc
    }

    /// The ESC, mutable (tests poke registers; the chain sets the line position).
    pub fn esc_mut(&mut self) -> &mut Esc {
        &mut self.esc
    }

    /// How the drive was built.
    pub fn config(&self) -> &CsvDriveConfig {
        &self.config
    }

    /// The counters.
    pub fn stats(&self) -> DriveStats {
        DriveStats {
            mailbox: self.sdo.stats(),
            ..self.stats
        }
    }

    /// The active RxPDO mapping entries (0x1600:1..n).
    pub fn rx_mapping(&self) -> &[u32] {
        self.od.rx_map.active()
    }

    /// The active TxPDO mapping entries (0x1A00:1..n).
    pub fn tx_mapping(&self) -> &[u32] {
        self.od.tx_map.active()
    }

    /// Output and input process data lengths of the current assignment and mapping, bytes.
    pub fn process_data_len(&self) -> (usize, usize) {
        (self.od.out_len(), self.od.in_len())
    }

    /// Moves the drive to `now`: the ESC's local time, the wheel, and outside OP the automatic
    /// fault transition (14). Time going back counts as no time.
    pub fn advance(&mut self, now: MonoTime) {
        self.frame_time = now;
        self.frame_target_step = 0;
        self.esc.set_time(now.as_nanos());
        let dt = self.last_time.map_or(0.0, |last| {
            now.saturating_duration_since(last).as_secs_f64()
        });
        if self.last_time.is_none_or(|last| now > last) {
            self.last_time = Some(now);
        }
        self.check_watchdog();
        if self.esc.al_state() != 8 && self.od.sm.state() == DriveState::FaultReactionActive {
            self.od.sm.apply(0);
        }
        let csv = self.od.mode == ModeOfOperation::CyclicSynchronousVelocity.raw();
        let max = f64::from(self.od.max_speed);
        let (target, rate) = if self.od.sm.operation_enabled() && csv {
            (
                f64::from(self.od.target_velocity).clamp(-max, max),
                self.config.max_acceleration,
            )
        } else {
            (0.0, f64::from(self.od.quick_stop_deceleration))
        };
        self.od.wheel.step(dt, target, rate);
    }

    /// Processes one PDU as this drive: inputs refreshed before it, the ESC rules, then the
    /// device side (AL change, mailbox, outputs). Returns whether the PDU addressed the drive.
    pub fn process_pdu(&mut self, pdu: &mut PduMut<'_>) -> bool {
        let reads_inputs = matches!(
            pdu.command(),
            Some(
                Command::Lrd
                    | Command::Lrw
                    | Command::Aprd
                    | Command::Fprd
                    | Command::Brd
                    | Command::Aprw
                    | Command::Fprw
                    | Command::Brw
                    | Command::Frmw
                    | Command::Armw
            )
        );
        if reads_inputs {
            self.write_inputs();
        }
        let hit = self.esc.process_pdu(pdu);
        if hit {
            self.after_pdu();
            if self.od.target_velocity != self.seen_target {
                let step = self.od.target_velocity.abs_diff(self.seen_target);
                self.frame_target_step = self.frame_target_step.max(step);
                self.seen_target = self.od.target_velocity;
                self.target_changed_at = Some(self.frame_time);
                self.target_changes += 1;
            }
        }
        hit
    }

    /// The TxPDO into SM3 in SAFE-OP and OP (2.7).
    fn write_inputs(&mut self) {
        if self.esc.al_state() < 4 {
            return;
        }
        let sm3 = self.esc.sm(3);
        if !sm3.enabled || sm3.len == 0 {
            return;
        }
        let mut buf = [0u8; MAX_PD_LEN];
        let len = if self.od.tx_map.active() == CsvTxPdo::MAPPING {
            let pdo = CsvTxPdo {
                statusword: self.od.statusword(),
                position_actual: self.od.wheel.position_counts(),
                velocity_actual: self.od.wheel.velocity_counts(),
            };
            if pdo.encode(&mut buf).is_err() {
                return;
            }
            CsvTxPdo::LEN
        } else {
            let mut at = 0usize;
            for e in self.od.tx_map.active() {
                let (index, _, bits) = obj::decode_mapping_entry(*e);
                let n = usize::from(bits) / 8;
                let v = self.od.pdo_value(index).to_le_bytes();
                if let Some(dst) = buf.get_mut(at..at + n) {
                    for (k, b) in dst.iter_mut().enumerate() {
                        *b = v.get(k).copied().unwrap_or(0);
                    }
                }
                at += n;
            }
            at
        };
        let len = len.min(usize::from(sm3.len));
        if let Some(src) = buf.get(..len) {
            self.esc.pdi_write(sm3.start, src);
        }
    }

    /// An expired SM watchdog in OP, once outputs flowed: SAFE-OP with 0x001B (module docs).
    fn check_watchdog(&mut self) {
        if self.esc.al_state() == 8 && self.outputs_in_op && self.esc.pd_watchdog_expired() {
            self.esc.pdi_al_error(4, AL_CODE_SM_WATCHDOG);
            self.stats.watchdog_trips += 1;
            self.follow_al_state();
        }
    }

    /// Takes the ESC's AL state: leaving OP is abort-connection "disable voltage" (module
    /// docs).
    fn follow_al_state(&mut self) {
        let al = self.esc.al_state();
        if self.last_al_state == 8 && al != 8 {
            self.od.controlword = 0;
            self.od.target_velocity = 0;
            self.outputs_in_op = false;
            self.drive_cycle();
        }
        self.last_al_state = al;
        self.od.al_state = al;
    }

    fn after_pdu(&mut self) {
        self.follow_al_state();
        let al = self.esc.al_state();
        if let Some(n) = self.esc.mailbox_receive(0, &mut self.mbx_request) {
            let request = self.mbx_request.get(..n).unwrap_or_default();
            self.mbx_response.fill(0);
            if let Some(len) = self
                .sdo
                .handle(request, &mut self.od, &mut self.mbx_response)
            {
                let response = self.mbx_response.get(..len).unwrap_or_default();
                if !self.esc.mailbox_send(1, response) {
                    self.stats.mailbox_overruns += 1;
                }
            }
            self.update_al_checks();
        }
        if self.sdo.fragment_pending() && !self.esc.mailbox_full(1) {
            self.mbx_response.fill(0);
            if let Some(len) = self.sdo.next_fragment(&mut self.mbx_response) {
                let response = self.mbx_response.get(..len).unwrap_or_default();
                if !self.esc.mailbox_send(1, response) {
                    self.stats.mailbox_overruns += 1;
                }
            }
        }
        let written = self.esc.take_sm_written();
        if written & (1 << 2) != 0 {
            if al == 8 {
                self.outputs_in_op = true;
                self.read_outputs();
                self.drive_cycle();
                self.stats.output_cycles += 1;
            } else {
                self.stats.outputs_ignored += 1;
            }
        }
    }

    /// The RxPDO out of SM2.
    fn read_outputs(&mut self) {
        let sm2 = self.esc.sm(2);
        let mut buf = [0u8; MAX_PD_LEN];
        let len = usize::from(sm2.len).min(MAX_PD_LEN);
        if let Some(dst) = buf.get_mut(..len) {
            self.esc.pdi_read(sm2.start, dst);
        }
        if self.od.rx_map.active() == CsvRxPdo::MAPPING {
            if let Ok(pdo) = CsvRxPdo::decode(buf.get(..len).unwrap_or_default()) {
                self.od.controlword = pdo.controlword;
                self.od.target_velocity = pdo.target_velocity;
            }
            return;
        }
        let mut at = 0usize;
        let entries = self.od.rx_map.entries;
        for e in entries.iter().take(usize::from(self.od.rx_map.count)) {
            let (index, _, bits) = obj::decode_mapping_entry(*e);
            let n = usize::from(bits) / 8;
            if at + n > len {
                break;
            }
            let mut raw = [0u8; 4];
            for (k, r) in raw.iter_mut().enumerate().take(n) {
                *r = buf.get(at + k).copied().unwrap_or(0);
            }
            self.od.set_from_pdo(index, u32::from_le_bytes(raw));
            at += n;
        }
    }

    /// One cycle of the state machine on the current controlword; a reset of a persistent
    /// fault faults again.
    fn drive_cycle(&mut self) {
        let was_fault = self.od.sm.state().is_fault();
        let code = self.od.sm.error_code();
        self.od.sm.apply(self.od.controlword);
        if was_fault && !self.od.sm.state().is_fault() {
            if self.fault_persistent {
                self.od.sm.inject_fault(code);
            } else {
                self.od.error_register = 0;
            }
        }
    }

    fn update_al_checks(&mut self) {
        let (outputs, inputs) = self.process_data_len();
        self.esc.set_al_checks(Some(AlChecks {
            mailbox_out: (0x1000, 128),
            mailbox_in: (0x1080, 128),
            outputs: (SM2_START, u16::try_from(outputs).unwrap_or(0)),
            inputs: (SM3_START, u16::try_from(inputs).unwrap_or(0)),
            sync0_required: self.config.sync0_required && self.config.dc,
        }));
    }
}
