#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

pub mod bus;
pub mod cob;
pub mod emcy;
pub mod emulator;
pub mod frame;
pub mod nmt;
pub mod pdo;
pub mod sdo;

pub use bus::{BusError, BusStats, CanBus, MemBus, MemEndpoint, SocketCanBus, UdpBus};
pub use emcy::Emcy;
pub use frame::{CanFrame, FrameError, NodeId};
pub use nmt::{HeartbeatConsumer, Liveness, NmtCommand, NmtState, SyncProducer};
pub use sdo::{SdoAbortCode, SdoClient, SdoError, SdoOutcome, SdoStep};
