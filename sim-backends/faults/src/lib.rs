#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

pub mod check;
pub mod inject;
pub mod runner;
pub mod schedule;
pub mod soak;

pub use check::{Check, Violation};
pub use runner::{
    CampaignConfig, CampaignReport, Failure, Outcome, Tamper, run_campaign, run_schedule,
    schedule_seed,
};
pub use schedule::{DeviceFault, Fault, FaultTarget, ReadFault, Schedule, ScheduleConfig};
pub use soak::{SoakReport, soak};
