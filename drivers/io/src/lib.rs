#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

pub mod changes;
pub mod deadline;
pub mod net;
pub mod periodic;
pub mod realtime;
pub mod wait;
pub mod worker;

pub use changes::{CHANGE_LOG_LEN, ChangeLog};
pub use deadline::{DeadlineWait, Woke};
pub use periodic::{Pace, Schedule, StopSignal};
pub use realtime::{RealtimeConfig, RealtimeWarning};
pub use worker::Worker;
