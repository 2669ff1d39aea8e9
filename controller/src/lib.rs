#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

pub mod clik;
pub mod config;
pub mod feedback;
pub mod kinematics;
pub mod limits;
pub mod mapping;
pub mod runtime;
pub mod supervisor;
pub mod svd;
pub mod teleop;
pub mod tracking;
pub mod transform;

pub use transform::TransformConfig;
