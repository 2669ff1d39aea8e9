#![doc = include_str!("../README.md")]
#![deny(missing_docs)]
//! The emulator: a CiA 402 drive node in cyclic synchronous velocity mode on any [`CanBus`](tandem_canopen::CanBus),
//! for tests and simulation of the CANopen omni base without hardware (`docs/protocols/canopen.md` §1.3,
//! "an in-process simulated CiA 402 CANopen node behind the `CanBus` trait").
//!
//! [`DriveNode`] is the node without I/O: it takes frames and the time and queues the frames it
//! answers with; [`CanOpenDriveEmulator`] puts it on a bus. What it models:
//!
//! - **NMT slave** (CiA 301): boot-up message (`0x700 + node`, `[0x00]`) on the first step and
//!   after every reset, then pre-operational; start, stop, enter pre-operational, reset node
//!   (every object back to its default) and reset communication (0x1000..=0x1FFF back); SDO
//!   only outside stopped, PDOs only in operational. Leaving operational while operation is
//!   enabled disables the voltage (the abort-connection option code 0x6007 = 2).
//! - **Heartbeat producer**: every 0x1017 ms (0: off) with the NMT state.
//! - **SDO server**: expedited and segmented upload and download, one transfer at a time, the
//!   toggle bit checked, and the abort codes of CiA 301 for unknown objects and sub-indices,
//!   read-only objects, wrong lengths, invalid values, mapping errors and unknown commands
//!   (block transfer included). Strings: 0x1008 device name, 0x1009, 0x100A; 0x2000 is a
//!   read-write domain of up to [`USER_DATA_MAX`] bytes.
//! - **PDOs**: RPDO1..4 and TPDO1..4 with their communication (0x1400/0x1800 + n) and mapping
//!   (0x1600/0x1A00 + n) parameters, remapped by SDO with the CiA 301 rules (mapping changes
//!   only while the PDO is invalid and sub 0 is 0; objects checked for mappability and
//!   length; at most 64 bits). Synchronous RPDOs (type 0..=240) take effect at the next SYNC,
//!   asynchronous ones (254, 255) at once; synchronous TPDOs go out on every n-th SYNC,
//!   asynchronous ones on their event timer (0x1800 + n sub 5, ms; 0: never).
//! - **CiA 402**: the [`DriveStateMachine`](tandem_cia402::DriveStateMachine) applied to the controlword at every SYNC and every
//!   step; mode 9 (CSV) only. Quick stop active is kept until commanded out (quick-stop
//!   option code 0x605A = 6 by default; the value is stored, the behaviour is always this). The wheel follows 0x60FF (increments/s) in operation enabled,
//!   limited by [`DriveEmulatorConfig::max_acceleration`]; it brakes to rest at the quick-stop
//!   deceleration 0x6085 in quick stop active and in every other state (a model choice: a
//!   disabled drive on a real base would coast).
//! - **Faults**: [`inject_fault`](DriveNode::inject_fault) sends the EMCY (code = 0x603F,
//!   register 0x1001 bit 0 and bit 5, device profile); the fault reset sends EMCY 0x0000,
//!   unless [`set_fault_persistent`](DriveNode::set_fault_persistent) keeps the drive in fault.
//! - **Bad input** (short SDO or NMT frames, unknown NMT commands, RPDOs shorter than their
//!   mapping, SYNC of more than one byte) is counted in [`EmulatorStats::malformed`] and
//!   otherwise ignored.

mod config;
mod dictionary;
mod emulator;
mod nmt;
mod node;
mod pdo;
mod sdo_server;

pub use config::DriveEmulatorConfig;
pub use dictionary::{
    ABORT_CONNECTION_OPTION, DEVICE_NAME, EMCY_COB_ID, HARDWARE_VERSION, MAX_MOTOR_SPEED,
    SOFTWARE_VERSION, USER_DATA, USER_DATA_MAX,
};
pub use emulator::CanOpenDriveEmulator;
pub use node::{DriveNode, EmulatorStats};
