#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

pub mod kin;
pub mod sdo_value;
