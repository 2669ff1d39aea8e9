//! The EtherCAT emulator: emulated SubDevices (ESCs) and CiA 402 CSV drives that the real
//! ethercrab MainDevice brings to OP and exchanges process data with
//! (`docs/protocols/ethercat.md` §3.1-§3.7, `docs/protocols/cia402.md` §1).
//!
//! - [`frame`]: EtherCAT frames parsed in place, and a builder for tests.
//! - [`esc`]: one ESC: registers, addressing, WKC (refused mailbox accesses included), AL
//!   states and checks, SII reads, writes and reload, FMMUs, SM mailbox handshake and repeat,
//!   DL status, DC registers.
//! - [`sii`]: SII EEPROM images (builder and parser).
//! - [`mailbox`]: the CoE SDO server and SDO Information.
//! - [`drive`]: [`CsvDrive`], an ESC with a CiA 402 object dictionary, state machine and wheel.
//! - [`chain`](mod@chain): [`EmulatedChain`], a line of drives processing whole frames.
//! - [`inprocess`]: [`InProcessLink`], the pump between ethercrab's PduTx/PduRx and a chain.
//! - [`raw`]: [`RawEthernet`] and [`serve_raw`], a chain behind an AF_PACKET socket on a
//!   network interface (one end of a veth pair).

#![deny(missing_docs)]

pub mod chain;
pub mod drive;
pub mod esc;
pub mod frame;
pub mod inprocess;
pub mod mailbox;
pub mod raw;
pub mod sii;

pub use chain::{ChainStats, EmulatedChain};
pub use drive::{CsvDrive, CsvDriveConfig, DriveStats};
pub use esc::{AlChecks, Esc, EscConfig, FmmuRegs, SyncManagerRegs, chain};
pub use frame::{Command, EcatFrame, FrameBuilder, FrameError, PduMut, physical};
pub use inprocess::InProcessLink;
pub use mailbox::{MailboxStats, ObjectDictionary, SdoAbort, SdoServer};
pub use raw::{RawEthernet, RawLinkError, RawServeStats, serve_raw, serve_raw_idle};
pub use sii::{SiiBuilder, SiiCategory, SiiMailbox, SiiSyncManager};
pub use tandem_io::{CHANGE_LOG_LEN, ChangeLog};
