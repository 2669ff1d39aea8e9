#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

pub mod drivetrain;
pub mod motion;
mod omni;

pub use drivetrain::{
    DEFAULT_COMMAND_TIMEOUT, DriveTrain, DriveTrainSpec, MAX_COMMAND_TIMEOUT,
    default_command_timeout,
};
pub use omni::{
    BaseGoal, DISABLE_TIMEOUT, DriveCommand, DriveFeedback, DriveInput, DriveTrainCore, DriveView,
    GENERIC_ERROR, MAX_FAULT_RESETS, QUICK_STOP_TIMEOUT, Refused, STOP_SPEED,
};
