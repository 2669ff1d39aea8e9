//! Emergency messages (CiA 301 EMCY, COB-ID 0x080 + node): a u16 error code (for a CiA 402
//! drive the same code as object 0x603F), the u8 error register (0x1001) and 5 manufacturer
//! bytes (`docs/protocols/canopen.md` §2).

use crate::cob;
use crate::frame::{CanFrame, NodeId};

/// One emergency message.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct Emcy {
    /// The error code; 0x0000 is "error reset or no error" (the node's errors are gone).
    pub code: u16,
    /// The error register (object 0x1001): bit 0 generic, 1 current, 2 voltage,
    /// 3 temperature, 4 communication, 5 device profile, 7 manufacturer.
    pub register: u8,
    /// Manufacturer-specific bytes.
    pub manufacturer: [u8; 5],
}

impl Emcy {
    /// Error code: error reset or no error.
    pub const NO_ERROR: u16 = 0x0000;

    /// Decodes an EMCY payload; `None` unless it is exactly 8 bytes.
    pub fn decode(data: &[u8]) -> Option<Self> {
        let bytes: [u8; 8] = data.try_into().ok()?;
        let [c0, c1, register, m0, m1, m2, m3, m4] = bytes;
        Some(Emcy {
            code: u16::from_le_bytes([c0, c1]),
            register,
            manufacturer: [m0, m1, m2, m3, m4],
        })
    }

    /// The 8-byte payload.
    pub fn encode(&self) -> [u8; 8] {
        let [c0, c1] = self.code.to_le_bytes();
        let [m0, m1, m2, m3, m4] = self.manufacturer;
        [c0, c1, self.register, m0, m1, m2, m3, m4]
    }

    /// The EMCY frame of `node`.
    pub fn frame(&self, node: NodeId) -> CanFrame {
        CanFrame::with_data8(node.cob(cob::EMCY), self.encode()).unwrap_or_default()
    }

    /// Whether this message reports an error (a code other than 0x0000).
    pub const fn is_error(&self) -> bool {
        self.code != Self::NO_ERROR
    }

    /// The name of the code's class (CiA 301 table 21, the high byte), for logs.
    pub const fn class_name(&self) -> &'static str {
        error_code_class(self.code)
    }
}

/// The class of an error code (CiA 301 table 21, CiA 402 uses the same classes).
pub const fn error_code_class(code: u16) -> &'static str {
    match code >> 8 {
        0x00 => "error reset or no error",
        0x10 => "generic error",
        0x20..=0x2F => "current",
        0x30..=0x3F => "voltage",
        0x40..=0x4F => "temperature",
        0x50..=0x5F => "device hardware",
        0x60..=0x6F => "device software",
        0x70..=0x7F => "additional modules",
        0x80 => "monitoring: communication",
        0x81 => "communication",
        0x82 => "protocol error",
        0x83..=0x8F => "monitoring",
        0x90..=0x9F => "external error",
        0xF0 => "additional functions",
        0xFF => "device specific",
        _ => "unknown",
    }
}
