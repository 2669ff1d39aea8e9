#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

mod drive;
pub mod objects;
mod pdo;
mod sequencer;
mod wheel;
mod words;

pub use drive::DriveStateMachine;
pub use pdo::{CsvRxPdo, CsvTxPdo, PdoError, Scaling};
pub use sequencer::{DriveSequencer, Goal};
pub use wheel::WheelModel;
pub use words::{Command, Controlword, DriveState, ModeOfOperation, Statusword};
