//! Haply Inverse3 (in progress).

mod config;
mod driver;
mod emulator;
mod error;
pub mod messages;

pub use config::{AxisMap, DEFAULT_URL, DeviceAxis, HaplyConfig};
pub use driver::{Haply, HaplyStats};
pub use emulator::{
    EmulatedCursor, EmulatedInverse3, EmulatorStats, HaplyEmulatorConfig, HaplyServiceEmulator,
};
pub use error::{EmulatorError, HaplyError, LinkEnd};
