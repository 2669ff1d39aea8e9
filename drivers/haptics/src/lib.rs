#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

#[cfg(feature = "falcon")]
pub mod falcon;
#[cfg(feature = "haply")]
pub mod haply;
#[cfg(feature = "rosbridge")]
pub mod rosbridge;
