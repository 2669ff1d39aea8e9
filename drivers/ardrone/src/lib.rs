#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

pub mod at;
mod config;
pub mod config_dump;
mod driver;
mod error;
pub mod navdata;
pub mod pave;
pub mod session;
mod video;

pub use config::{ArDroneConfig, GRAVITY};
pub use driver::{ArDrone, ArDroneHandle, MAX_DATAGRAMS_PER_PUMP};
pub use error::ArDroneError;
pub use session::{LinkPhase, LinkStats, Session};
pub use video::VideoStream;
