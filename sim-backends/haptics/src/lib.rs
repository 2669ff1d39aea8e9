#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

pub mod falcon;
pub mod haply;
pub mod rosbridge;
mod ticks;
