//! The CSV process data (`docs/protocols/cia402.md` §1.5): the layout both buses map, little-endian,
//! and the unit conversion between drive increments and wheel radians.

use crate::objects::{
    CONTROLWORD, POSITION_ACTUAL, STATUSWORD, TARGET_VELOCITY, VELOCITY_ACTUAL, mapping_entry,
};

/// Why process data could not be encoded or decoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum PdoError {
    /// The buffer is shorter than the PDO.
    #[error("the pdo needs {needed} bytes, the buffer has {len}")]
    TooShort {
        /// The PDO's length, bytes.
        needed: usize,
        /// The buffer's length, bytes.
        len: usize,
    },
}

impl tandem_hal::Error for PdoError {
    fn kind(&self) -> tandem_hal::ErrorKind {
        tandem_hal::ErrorKind::Protocol
    }
}

fn head<const N: usize>(bytes: &[u8]) -> Result<[u8; N], PdoError> {
    bytes
        .get(..N)
        .and_then(|head| head.try_into().ok())
        .ok_or(PdoError::TooShort {
            needed: N,
            len: bytes.len(),
        })
}

fn head_mut<const N: usize>(out: &mut [u8]) -> Result<&mut [u8; N], PdoError> {
    let len = out.len();
    out.get_mut(..N)
        .and_then(|head| head.try_into().ok())
        .ok_or(PdoError::TooShort { needed: N, len })
}

/// The CSV RxPDO (master to drive, `docs/protocols/cia402.md` §1.5, 0x1600): controlword then target
/// velocity, 6 bytes little-endian.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct CsvRxPdo {
    /// 0x6040 Controlword (4.1).
    pub controlword: u16,
    /// 0x60FF Target velocity, increments/s (drive units).
    pub target_velocity: i32,
}

impl CsvRxPdo {
    /// Encoded length, bytes.
    pub const LEN: usize = 6;
    /// The mapping entries of 0x1600 subs 1 and 2: 0x60400010, 0x60FF0020 (4.5).
    pub const MAPPING: [u32; 2] = [
        mapping_entry(CONTROLWORD, 0, 16),
        mapping_entry(TARGET_VELOCITY, 0, 32),
    ];

    /// Write the PDO into the first [`LEN`](Self::LEN) bytes of `out` (the rest untouched).
    pub fn encode(&self, out: &mut [u8]) -> Result<(), PdoError> {
        let out = head_mut::<{ Self::LEN }>(out)?;
        let [c0, c1] = self.controlword.to_le_bytes();
        let [v0, v1, v2, v3] = self.target_velocity.to_le_bytes();
        *out = [c0, c1, v0, v1, v2, v3];
        Ok(())
    }

    /// Read the PDO from the first [`LEN`](Self::LEN) bytes of `bytes` (more are ignored: a
    /// CAN frame may carry padding).
    pub fn decode(bytes: &[u8]) -> Result<Self, PdoError> {
        let [c0, c1, v0, v1, v2, v3] = head::<{ Self::LEN }>(bytes)?;
        Ok(CsvRxPdo {
            controlword: u16::from_le_bytes([c0, c1]),
            target_velocity: i32::from_le_bytes([v0, v1, v2, v3]),
        })
    }
}

/// The CSV TxPDO (drive to master, `docs/protocols/cia402.md` §1.5, 0x1A00): statusword, position
/// actual, velocity actual, 10 bytes little-endian.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct CsvTxPdo {
    /// 0x6041 Statusword (4.2).
    pub statusword: u16,
    /// 0x6064 Position actual value, increments.
    pub position_actual: i32,
    /// 0x606C Velocity actual value, increments/s (drive units).
    pub velocity_actual: i32,
}

impl CsvTxPdo {
    /// Encoded length, bytes.
    pub const LEN: usize = 10;
    /// The mapping entries of 0x1A00 subs 1 to 3: 0x60410010, 0x60640020, 0x606C0020 (4.5).
    pub const MAPPING: [u32; 3] = [
        mapping_entry(STATUSWORD, 0, 16),
        mapping_entry(POSITION_ACTUAL, 0, 32),
        mapping_entry(VELOCITY_ACTUAL, 0, 32),
    ];

    /// Write the PDO into the first [`LEN`](Self::LEN) bytes of `out` (the rest untouched).
    pub fn encode(&self, out: &mut [u8]) -> Result<(), PdoError> {
        let out = head_mut::<{ Self::LEN }>(out)?;
        let [s0, s1] = self.statusword.to_le_bytes();
        let [p0, p1, p2, p3] = self.position_actual.to_le_bytes();
        let [v0, v1, v2, v3] = self.velocity_actual.to_le_bytes();
        *out = [s0, s1, p0, p1, p2, p3, v0, v1, v2, v3];
        Ok(())
    }

    /// Read the PDO from the first [`LEN`](Self::LEN) bytes of `bytes` (more are ignored).
    pub fn decode(bytes: &[u8]) -> Result<Self, PdoError> {
        let [s0, s1, p0, p1, p2, p3, v0, v1, v2, v3] = head::<{ Self::LEN }>(bytes)?;
        Ok(CsvTxPdo {
            statusword: u16::from_le_bytes([s0, s1]),
            position_actual: i32::from_le_bytes([p0, p1, p2, p3]),
            velocity_actual: i32::from_le_bytes([v0, v1, v2, v3]),
        })
    }
}

/// Drive increments to wheel angles: `counts_per_wheel_rev` increments per revolution of the
/// wheel (the encoder's increments per motor revolution times the gear ratio).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Scaling {
    /// Increments per wheel revolution; finite and positive for the conversions to mean
    /// anything (0 gives 0 counts/s and infinite radians).
    pub counts_per_wheel_rev: f64,
}

impl Scaling {
    /// From the encoder's increments per motor revolution and the gear ratio (motor
    /// revolutions per wheel revolution).
    pub fn from_gear(increments_per_motor_rev: f64, gear_ratio: f64) -> Self {
        Scaling {
            counts_per_wheel_rev: increments_per_motor_rev * gear_ratio,
        }
    }

    /// Wheel speed, rad/s, to the target velocity, increments/s: rounded to the nearest,
    /// saturating to the `i32` range; NaN gives 0.
    pub fn rad_s_to_counts(&self, rad_s: f64) -> i32 {
        // `as` saturates and maps NaN to 0 (the Rust reference, numeric casts).
        (rad_s * self.counts_per_wheel_rev / core::f64::consts::TAU).round() as i32
    }

    /// Increments/s (velocity actual) to wheel speed, rad/s.
    pub fn counts_s_to_rad_s(&self, counts_s: i32) -> f64 {
        f64::from(counts_s) * core::f64::consts::TAU / self.counts_per_wheel_rev
    }

    /// Increments (position actual, unwrapped by the caller into an `i64` if it counts past the
    /// `i32` wrap) to the wheel angle, rad.
    pub fn counts_to_rad(&self, counts: i64) -> f64 {
        // i64 -> f64 rounds above 2^53 increments, far beyond any wheel's travel.
        counts as f64 * core::f64::consts::TAU / self.counts_per_wheel_rev
    }
}
