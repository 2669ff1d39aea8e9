#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

pub mod arm;
pub mod base;
pub mod camera;
pub mod config;
#[cfg(feature = "contract")]
pub mod contract;
pub mod error;
pub mod haptic;
pub mod time;
pub mod types;
pub mod wheels;

pub use arm::{ArmLink, ArmState, JointArm, JointLimits, LWR4_LIMITS, LinkMode, LinkQuality};
pub use base::{BaseLimits, BaseState, DriveFault, DriveStatus, OmniBase, WheelState, Wheels};
pub use camera::{CameraLimits, DroneState, DroneVelocity, FlightState, FlyingCamera};
pub use config::InvalidConfig;
pub use error::{CommandError, Error, ErrorKind, ErrorType};
pub use haptic::{HapticDevice, HapticInfo, HapticSample};
pub use time::{Clock, ManualClock, MonoTime, MonotonicClock};
pub use types::{Buttons, Isometry3, Pose2, Translation3, Twist2, UnitQuaternion, Vector3};
pub use wheels::{Wheel, WheelLayout};

// Compile-time contract: the value types cross threads (drivers own their I/O threads).
const _: () = {
    const fn check<T: Send + Sync + Copy>() {}
    check::<HapticSample>();
    check::<BaseState>();
    check::<ArmState<7>>();
    check::<DroneState>();
    check::<MonoTime>();
};
