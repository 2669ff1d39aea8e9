#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

pub mod bus;
pub mod cob;
mod config;
mod driver;
pub mod emcy;
mod error;
pub mod frame;
pub mod master;
pub mod nmt;
pub mod pdo;
pub mod scan;
pub mod sdo;

pub use bus::{
    BusError, BusStats, CanBus, MemBus, MemEndpoint, SocketCanBus, UDP_MAX_SKIPPED_PER_RECV, UdpBus,
};
pub use config::{CanOpenBaseConfig, WheelConfig};
pub use driver::{CanOpenBase, CanOpenBaseHandle, MAX_FRAMES_PER_PUMP};
pub use emcy::Emcy;
pub use error::CanOpenError;
pub use frame::{CanFrame, FrameError, NodeId};
pub use master::{DriveInfo, MasterStats, NodePhase, Session};
pub use nmt::{HeartbeatConsumer, HeartbeatProducer, Liveness, NmtCommand, NmtState, SyncProducer};
pub use scan::{NodeInfo, Scanner, read_object, scan, write_object};
pub use sdo::{SdoAbortCode, SdoClient, SdoError, SdoOutcome, SdoStep};
