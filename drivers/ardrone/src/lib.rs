#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

pub mod at;
pub mod config_dump;
pub mod navdata;
pub mod pave;
