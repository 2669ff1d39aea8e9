#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

pub mod codec;
mod config;
mod driver;
mod error;
pub mod handshake;
pub mod session;

pub use config::FriRemoteConfig;
pub use driver::{FriRemote, FriRemoteHandle, MAX_DATAGRAMS_PER_PUMP};
pub use error::FriError;
pub use session::{RemoteStats, Session};
