//! The drives' TPDOs (`docs/protocols/canopen.md` §2.7): TPDO1 carries the statusword and the
//! velocity actual, TPDO2 the position actual and the error code, as the configuration
//! steps map them.

use super::{Incoming, NodePhase, Session};
use crate::frame::CanFrame;

/// One decoded TPDO of a drive.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Tpdo {
    /// 0x6041 and 0x606C.
    Status { statusword: u16, velocity: i32 },
    /// 0x6064 and 0x603F.
    Position { position: i32, error_code: u16 },
}

/// The TPDO in `data`, or `None` when it is shorter than the 6 bytes both mappings fill.
fn decode(kind: Incoming, data: &[u8]) -> Option<Tpdo> {
    let &[a, b, c, e, f, g] = data.get(..6).and_then(|s| <&[u8; 6]>::try_from(s).ok())?;
    Some(match kind {
        Incoming::Tpdo1 => Tpdo::Status {
            statusword: u16::from_le_bytes([a, b]),
            velocity: i32::from_le_bytes([c, e, f, g]),
        },
        _ => Tpdo::Position {
            position: i32::from_le_bytes([a, b, c, e]),
            error_code: u16::from_le_bytes([f, g]),
        },
    })
}

impl Session {
    /// Keeps the newest TPDO values of drive `i` for the next cycle. TPDOs of a drive that is
    /// not exchanging process data are ignored: its values would be stale by the time it is.
    pub(super) fn on_tpdo(&mut self, i: usize, kind: Incoming, frame: &CanFrame) {
        let Some(d) = self.drives.get_mut(i) else {
            return;
        };
        if !d.exchanging() {
            return;
        }
        let Some(tpdo) = decode(kind, frame.data()) else {
            self.stats.malformed += 1;
            return;
        };
        self.stats.tpdos += 1;
        d.phase = NodePhase::Operational;
        match tpdo {
            Tpdo::Status {
                statusword,
                velocity,
            } => {
                d.statusword = Some(statusword);
                d.velocity = velocity;
            }
            Tpdo::Position {
                position,
                error_code,
            } => {
                d.raw_position = Some(position);
                d.error_code = error_code;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_mappings_decode_little_endian() {
        let data = [0x37, 0x02, 0x10, 0x00, 0x00, 0x00];
        assert_eq!(
            decode(Incoming::Tpdo1, &data),
            Some(Tpdo::Status {
                statusword: 0x0237,
                velocity: 16,
            })
        );
        let data = [0xFF, 0xFF, 0xFF, 0xFF, 0x10, 0x23];
        assert_eq!(
            decode(Incoming::Tpdo2, &data),
            Some(Tpdo::Position {
                position: -1,
                error_code: 0x2310,
            })
        );
    }

    #[test]
    fn a_short_tpdo_is_refused() {
        assert_eq!(
            decode(Incoming::Tpdo1, &[0x37, 0x02, 0x10, 0x00, 0x00]),
            None
        );
    }
}
