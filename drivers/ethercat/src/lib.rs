#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

pub mod config;
pub mod cyclic;
mod driver;
mod error;

pub use config::{EthercatBaseConfig, ExpectedDrive, SyncMode, WheelConfig};
pub use cyclic::{CycleStats, Session};
pub use driver::{
    EthercatBase, EthercatBaseHandle, MAX_PDI, MAX_SDO_DOWNLOAD, MAX_SDO_UPLOAD, MAX_SUBDEVICES,
    PduPump, PumpStarter, Storage, SubDeviceInfo, Transport, scan, sdo_download, sdo_upload,
};
pub use error::EthercatError;
