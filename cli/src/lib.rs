#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

pub mod config;
pub mod kin;
pub mod report;
pub mod sdo_value;
pub mod study;
