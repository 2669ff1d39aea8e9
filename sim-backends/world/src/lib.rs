#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

mod arm;
mod base;
mod config;
mod drone;
mod error;
mod haptic;
pub mod noise;
mod world;

pub use arm::{SimArm, SimLwr, SimLwrConfig};
pub use base::{SimBaseConfig, SimOmniBase, WheelConfig};
pub use drone::{SimDrone, SimDroneConfig};
pub use error::SimError;
pub use haptic::{
    HapticInput, HapticInputConfig, HapticRecording, HapticSource, InputSource, RecordingError,
    SimHaptic, SimHapticConfig, Still,
};
pub use tandem_hal::InvalidConfig;
pub use world::{MAX_SUBSTEP, SimLink, SimWorld};
