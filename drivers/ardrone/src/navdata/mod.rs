//! The navdata codec of UDP port 5554 (`docs/protocols/ardrone.md` §3): pure, no I/O, no allocation.
//!
//! A packet is a 16-byte header (magic [`NAVDATA_HEADER`], the drone's state bits, a sequence
//! number, the vision flag; section 3.2) followed by options, each `u16 tag, u16 size` where the
//! size counts the 4-byte option header, packed and unaligned, and always ending with the
//! checksum option (tag [`CHECKSUM_TAG`], 8 bytes): the wrapping `u32` sum of every byte before
//! it. All integers and floats are little-endian.
//!
//! [`decode`] verifies the framing and the checksum, then decodes the options it knows into a
//! [`Navdata`] (a plain `Copy` value: decoding never allocates); unknown tags, and tag 27 in a
//! layout it does not know, are skipped by their size and counted. [`encode`] writes a
//! [`Navdata`] back (the emulator's side), [`options`] walks the raw options of a packet and
//! [`checksum`] is the sum itself. Every value keeps the unit it has on the wire (millidegrees,
//! millimetres, mm/s ...), named in the field; conversions are left to the driver.
//!
//! ```
//! use tandem_ardrone::navdata::{decode, DroneStateFlags};
//!
//! // The bootstrap packet a fresh drone sends (`docs/protocols/ardrone.md` §3.1, fixture
//! // `bootstrap_navdata_forum4546.bin`): header, state, sequence 1, no vision, checksum.
//! let packet = [
//!     0x88, 0x77, 0x66, 0x55, 0x10, 0x0c, 0x80, 0x4f, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00,
//!     0x00, 0x00, 0xff, 0xff, 0x08, 0x00, 0xa6, 0x02, 0x00, 0x00,
//! ];
//! let navdata = decode(&packet).unwrap();
//! assert_eq!(navdata.state.bits(), 0x4F80_0C10);
//! assert!(navdata.state.contains(DroneStateFlags::NAVDATA_BOOTSTRAP));
//! assert_eq!(navdata.sequence, 1);
//! assert_eq!(navdata.checksum, 678);
//! assert_eq!(navdata.option_count, 0);
//! assert!(navdata.demo.is_none());

mod decode;
mod encode;
mod error;
mod frame;
mod option_types;
mod physics;
mod state;
pub mod tag;
mod wire;

pub use decode::decode;
pub use encode::{encode, encoded_len};
pub use error::{NavdataEncodeError, NavdataError};
pub use frame::{
    CHECKSUM_LEN, CHECKSUM_TAG, HEADER_LEN, NAVDATA_HEADER, NAVDATA_HEADER_ALT, NAVDATA_MAX_SIZE,
    OPTION_HEADER_LEN, Options, RawOption, checksum, options,
};
pub use option_types::{
    Altitude, Demo, DroneTime, EulerAngles, Gps, GpsChannel, GpsFix, GpsFw247, GyrosOffsets,
    KalmanPressure, Magneto, Navdata, PhysMeasures, PressureRaw, Pwm, RawMeasures, Watchdog, Wifi,
    WindSpeed,
};
pub use physics::{
    MAX_ALTITUDE_MM, MAX_ANGLE_MDEG, MAX_HORIZONTAL_SPEED_MM_S, MAX_VERTICAL_SPEED_MM_S,
    check_physics,
};
pub use state::{ControlState, DroneStateFlags};
