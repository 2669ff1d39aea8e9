#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

mod base;
mod bringup;
pub mod config;
pub mod cyclic;
mod error;
mod handle;
mod tools;
mod transport;

pub use base::EthercatBase;
pub use bringup::SubDeviceInfo;
pub use config::{EthercatBaseConfig, ExpectedDrive, SyncMode, WheelConfig};
pub use cyclic::{CycleStats, Session};
pub use error::EthercatError;
pub use handle::EthercatBaseHandle;
pub use tools::{MAX_SDO_DOWNLOAD, MAX_SDO_UPLOAD, scan, sdo_download, sdo_upload};
pub use transport::{MAX_PDI, MAX_SUBDEVICES, PduPump, PumpStarter, Storage, Transport};
