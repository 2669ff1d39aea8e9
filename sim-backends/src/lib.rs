#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

mod ardrone;
mod arm;
mod base;
mod config;
mod drone;
mod error;
pub mod ethercat;
pub mod fri;
mod haptic;
mod net;
pub mod noise;
mod operator;
mod scenario;
mod world;

pub use ardrone::{
    ArDroneEmulator, ArDroneEmulatorConfig, EmulatorAddresses, EmulatorError, EmulatorStats,
};
pub use arm::{SimArm, SimLwr, SimLwrConfig};
pub use base::{SimBaseConfig, SimOmniBase, WheelConfig};
pub use drone::{SimDrone, SimDroneConfig};
pub use error::SimError;
pub use fri::{
    CART_MIRROR_TOLERANCE, EVENT_LOG_CAPACITY, KRC_DEFAULT_PORT, KrcEmulator, KrcEmulatorConfig,
    KrcError, KrcEvent, KrcEventKind, KrcMessage, KrcStats, MAX_CYCLE, MAX_WINDOW, MIN_CYCLE,
    MIRROR_TOLERANCE, NetworkFaults, POWER_ON, QualityModel,
};
pub use haptic::{
    HapticInput, HapticInputConfig, HapticRecording, HapticSource, InputSource, RecordingError,
    SimHaptic, SimHapticConfig, Still,
};
pub use operator::{
    OperatorHandle, OperatorPhase, OperatorProfile, OperatorSetup, SimOperator, View,
};
pub use scenario::{
    IndexConfig, Pole, SCENARIO_STREAM, SCENARIO_SUBSTEP, Scenario, ScenarioConfig,
    ScoreAccumulator, Sphere, TaskIndex, task_index,
};
pub use tandem_hal::InvalidConfig;
pub use world::{MAX_SUBSTEP, SimLink, SimWorld};
