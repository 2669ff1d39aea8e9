#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

mod config;
mod dictionary;
mod emulator;
mod nmt;
mod node;
mod pdo;
mod sdo_server;
mod udp;

pub use config::DriveEmulatorConfig;
pub use dictionary::{
    ABORT_CONNECTION_OPTION, DEVICE_NAME, EMCY_COB_ID, HARDWARE_VERSION, MAX_MOTOR_SPEED,
    SOFTWARE_VERSION, USER_DATA, USER_DATA_MAX,
};
pub use emulator::CanOpenDriveEmulator;
pub use node::{ConnectionFault, DriveNode, EmulatorStats, HEARTBEAT_CONSUMERS};
pub use udp::{MAX_FRAMES_PER_PUMP, UdpDrives, UdpDrivesError};
