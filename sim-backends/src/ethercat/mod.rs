//! Emulated EtherCAT SubDevices (ESCs), the pure core of the EtherCAT emulator that ethercrab
//! is tested against (ethercat_canopen.md 2.2-2.7).

pub mod esc;
pub mod frame;
pub mod raw;

pub use esc::{Esc, EscConfig, chain};
pub use frame::{Command, EcatFrame, FrameBuilder, FrameError, PduMut, physical};
pub use raw::{RawEthernet, RawLinkError, RawServeStats, serve_raw};
