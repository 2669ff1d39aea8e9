//! The Novint Falcon over its FTDI USB-serial port (haptics.md 1.2), as a
//! [`tandem_hal::HapticDevice`] in `mo`. Work in progress (issue 8).

pub mod codec;
mod config;
mod driver;
mod emulator;
mod error;
pub mod kinematics;
mod session;

pub use codec::{CodecError, FalconCommand, FalconStatus, GripButtons, Leds, PacketReader};
pub use config::{DEFAULT_FIRMWARE, DEFAULT_PORT, FalconConfig};
pub use driver::{BringUpReport, Falcon, FalconHandle};
pub use emulator::{EmulatorPhase, EmulatorState, FalconEmulator, FalconEmulatorConfig};
pub use error::{BringUpStep, FalconError};
pub use session::{FalconSession, FalconStats, RATE_HZ, WORKSPACE_HALF_EXTENT};
