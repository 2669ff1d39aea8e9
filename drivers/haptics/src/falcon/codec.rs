//! The Falcon's normal-mode packet codec (`docs/protocols/haptics.md` §1.2, "Normal-mode packet"): pure, no I/O,
//! no allocation.
//!
//! Both directions are 16 bytes framed `'<' … '>'`. Every payload byte carries one nibble
//! plus `0x41` (`'A'`), so a payload byte is never `'<'` (0x3C) or `'>'` (0x3E): a reader
//! that has lost sync finds the next packet start unambiguously ([`PacketReader`]).
//!
//! | Byte | Host → Falcon ([`FalconCommand`]) | Falcon → host ([`FalconStatus`]) |
//! |---|---|---|
//! | 0 | `'<'` | `'<'` |
//! | 1–4, 5–8, 9–12 | motor 1, 2, 3 command, `i16`, 4 nibbles LSB first | encoder 1, 2, 3, `i16`, same coding |
//! | 13 | info nibble: bit0 homing mode, 0x2 green, 0x4 blue, 0x8 red LED | `b − 0x41`: low nibble grip buttons, bits 4–6 homed flags |
//! | 14 | `0x41` | unused (ignored) |
//! | 15 | `'>'` | `'>'` |

/// The size of a packet in either direction, bytes.
pub const PACKET_SIZE: usize = 16;
/// The first byte of every packet.
pub const START: u8 = b'<';
/// The last byte of every packet.
pub const END: u8 = b'>';
/// The offset added to every nibble on the wire.
pub const NIBBLE_OFFSET: u8 = 0x41;

/// Why a 16-byte packet was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum CodecError {
    /// The slice is not 16 bytes long.
    #[error("falcon packet has {len} bytes, not 16")]
    Length {
        /// The length received.
        len: usize,
    },
    /// Byte 0 is not `'<'` or byte 15 is not `'>'`.
    #[error("falcon packet framing {first:#04x} … {last:#04x}, not '<' … '>'")]
    Framing {
        /// Byte 0.
        first: u8,
        /// Byte 15.
        last: u8,
    },
    /// A payload byte lies outside its nibble range.
    #[error("falcon packet byte {index} = {value:#04x} is not a nibble + 0x41")]
    Payload {
        /// Its index in the packet.
        index: usize,
        /// Its value.
        value: u8,
    },
}

/// The three LEDs of the Falcon (`docs/protocols/haptics.md` §1.2, byte 13 of the host packet).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Leds {
    /// The green LED (info bit 0x2).
    pub green: bool,
    /// The blue LED (info bit 0x4).
    pub blue: bool,
    /// The red LED (info bit 0x8).
    pub red: bool,
}

impl Leds {
    /// All LEDs off.
    pub const OFF: Leds = Leds {
        green: false,
        blue: false,
        red: false,
    };
}

/// The 4-button grip's buttons, as the bit set of byte 13 of the Falcon packet (`docs/protocols/haptics.md` §1.2,
/// `FalconGripFourButton.h`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct GripButtons(pub u8);

impl GripButtons {
    /// `BUTTON_1`, the "plus" button.
    pub const PLUS: GripButtons = GripButtons(0x1);
    /// `BUTTON_2`, the "forward" (lightning) button.
    pub const FORWARD: GripButtons = GripButtons(0x2);
    /// `BUTTON_3`, the centre button.
    pub const CENTER: GripButtons = GripButtons(0x4);
    /// `BUTTON_4`, the "minus" button.
    pub const MINUS: GripButtons = GripButtons(0x8);
    /// No button pressed.
    pub const NONE: GripButtons = GripButtons(0);

    /// Whether every button of `other` is pressed.
    pub const fn contains(self, other: GripButtons) -> bool {
        self.0 & other.0 == other.0
    }

    /// The union of both sets.
    #[must_use]
    pub const fn with(self, other: GripButtons) -> GripButtons {
        GripButtons(self.0 | other.0)
    }
}

/// A host → Falcon packet (`formatInput`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FalconCommand {
    /// Motor commands 1–3, device units (libnifalcon writes `−τ · 10000`, τ in N·m; see
    /// [`kinematics::motor_commands`](super::kinematics::motor_commands)).
    pub motor: [i16; 3],
    /// The LEDs.
    pub leds: Leds,
    /// Homing mode: the firmware looks for the encoder index marks while the user moves the grip.
    pub homing: bool,
}

/// A Falcon → host packet (`formatOutput`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FalconStatus {
    /// Encoders 1–3, counts (about 0.0364° of arm angle per count, see
    /// [`kinematics::encoder_to_angle`](super::kinematics::encoder_to_angle)).
    pub encoder: [i16; 3],
    /// The grip's buttons.
    pub buttons: GripButtons,
    /// Which axes have found their index mark (`ENCODER_n_HOMED`); positions are absolute only
    /// when all three are set.
    pub homed: [bool; 3],
}

impl FalconStatus {
    /// Whether all three axes are homed (libnifalcon `isHomed`).
    pub fn is_homed(&self) -> bool {
        self.homed.iter().all(|h| *h)
    }
}

fn put_i16(out: &mut [u8; PACKET_SIZE], at: usize, value: i16) {
    let bits = u16::from_ne_bytes(value.to_ne_bytes());
    for k in 0..4 {
        if let Some(b) = out.get_mut(at + k) {
            // The mask keeps the nibble below 16, so the sum stays below 0x51.
            *b = ((bits >> (4 * k)) & 0xF) as u8 + NIBBLE_OFFSET;
        }
    }
}

fn nibble(bytes: &[u8], index: usize) -> Result<u16, CodecError> {
    let value = bytes.get(index).copied().unwrap_or(0);
    match value.checked_sub(NIBBLE_OFFSET) {
        Some(n) if n < 16 => Ok(u16::from(n)),
        _ => Err(CodecError::Payload { index, value }),
    }
}

fn get_i16(bytes: &[u8], at: usize) -> Result<i16, CodecError> {
    let mut bits = 0u16;
    for k in 0..4 {
        bits |= nibble(bytes, at + k)? << (4 * k);
    }
    Ok(i16::from_ne_bytes(bits.to_ne_bytes()))
}

fn check_frame(bytes: &[u8]) -> Result<(), CodecError> {
    if bytes.len() != PACKET_SIZE {
        return Err(CodecError::Length { len: bytes.len() });
    }
    let first = bytes.first().copied().unwrap_or(0);
    let last = bytes.last().copied().unwrap_or(0);
    if first != START || last != END {
        return Err(CodecError::Framing { first, last });
    }
    Ok(())
}

impl FalconCommand {
    /// The 16 wire bytes.
    pub fn encode(&self) -> [u8; PACKET_SIZE] {
        let mut out = [NIBBLE_OFFSET; PACKET_SIZE];
        out[0] = START;
        out[PACKET_SIZE - 1] = END;
        for (i, m) in self.motor.iter().enumerate() {
            put_i16(&mut out, 1 + 4 * i, *m);
        }
        let info = u8::from(self.homing)
            | (u8::from(self.leds.green) << 1)
            | (u8::from(self.leds.blue) << 2)
            | (u8::from(self.leds.red) << 3);
        out[13] = info + NIBBLE_OFFSET;
        out
    }

    /// Parses a host packet (for the emulator).
    ///
    /// # Errors
    /// [`CodecError`] for a wrong length, framing or nibble.
    pub fn decode(bytes: &[u8]) -> Result<FalconCommand, CodecError> {
        check_frame(bytes)?;
        let motor = [get_i16(bytes, 1)?, get_i16(bytes, 5)?, get_i16(bytes, 9)?];
        let info = nibble(bytes, 13)?;
        Ok(FalconCommand {
            motor,
            leds: Leds {
                green: info & 0x2 != 0,
                blue: info & 0x4 != 0,
                red: info & 0x8 != 0,
            },
            homing: info & 0x1 != 0,
        })
    }
}

impl FalconStatus {
    /// The 16 wire bytes (for the emulator).
    pub fn encode(&self) -> [u8; PACKET_SIZE] {
        let mut out = [NIBBLE_OFFSET; PACKET_SIZE];
        out[0] = START;
        out[PACKET_SIZE - 1] = END;
        for (i, e) in self.encoder.iter().enumerate() {
            put_i16(&mut out, 1 + 4 * i, *e);
        }
        let homed = self
            .homed
            .iter()
            .enumerate()
            .fold(0u8, |acc, (i, h)| acc | (u8::from(*h) << (4 + i)));
        out[13] = ((self.buttons.0 & 0xF) | homed) + NIBBLE_OFFSET;
        out
    }

    /// Parses a Falcon packet.
    ///
    /// # Errors
    /// [`CodecError`] for a wrong length, framing or nibble.
    pub fn decode(bytes: &[u8]) -> Result<FalconStatus, CodecError> {
        check_frame(bytes)?;
        let encoder = [get_i16(bytes, 1)?, get_i16(bytes, 5)?, get_i16(bytes, 9)?];
        let value = bytes.get(13).copied().unwrap_or(0);
        let info = match value.checked_sub(NIBBLE_OFFSET) {
            Some(n) if n < 0x80 => n,
            _ => return Err(CodecError::Payload { index: 13, value }),
        };
        Ok(FalconStatus {
            encoder,
            buttons: GripButtons(info & 0xF),
            homed: [info & 0x10 != 0, info & 0x20 != 0, info & 0x40 != 0],
        })
    }
}

/// Counters of a [`PacketReader`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ReaderStats {
    /// Packets accepted.
    pub packets: u64,
    /// Candidate packets (starting with `'<'`) refused by the codec.
    pub malformed: u64,
    /// Bytes dropped while looking for a packet start.
    pub skipped_bytes: u64,
}

/// Finds packets in a byte stream and resynchronises after garbage (`docs/protocols/haptics.md` §1.2: malformed
/// packets are dropped and the unconsumed tail is kept). Fixed-size, allocation-free.
#[derive(Clone, Debug)]
pub struct PacketReader<P> {
    buf: [u8; PACKET_SIZE],
    len: usize,
    stats: ReaderStats,
    parse: fn(&[u8]) -> Result<P, CodecError>,
}

impl PacketReader<FalconStatus> {
    /// A reader of Falcon → host packets (the driver's).
    pub fn status() -> Self {
        PacketReader::new(FalconStatus::decode)
    }
}

impl PacketReader<FalconCommand> {
    /// A reader of host → Falcon packets (the emulator's).
    pub fn command() -> Self {
        PacketReader::new(FalconCommand::decode)
    }
}

impl<P> PacketReader<P> {
    fn new(parse: fn(&[u8]) -> Result<P, CodecError>) -> Self {
        PacketReader {
            buf: [0; PACKET_SIZE],
            len: 0,
            stats: ReaderStats::default(),
            parse,
        }
    }

    /// The counters so far.
    pub fn stats(&self) -> ReaderStats {
        self.stats
    }

    /// Forgets a partial packet (after a purge); counters stay.
    pub fn reset(&mut self) {
        self.len = 0;
    }

    /// Feeds one byte; returns a packet when this byte completes a valid one.
    pub fn push(&mut self, byte: u8) -> Option<P> {
        if self.len == 0 && byte != START {
            self.stats.skipped_bytes += 1;
            return None;
        }
        if byte == START && self.len > 0 {
            // A start inside a candidate: the candidate was cut short.
            self.stats.malformed += 1;
            self.stats.skipped_bytes += self.len as u64;
            self.len = 0;
        }
        if let Some(slot) = self.buf.get_mut(self.len) {
            *slot = byte;
            self.len += 1;
        }
        if self.len < PACKET_SIZE {
            return None;
        }
        self.len = 0;
        match (self.parse)(&self.buf) {
            Ok(packet) => {
                self.stats.packets += 1;
                Some(packet)
            }
            Err(_) => {
                self.stats.malformed += 1;
                self.stats.skipped_bytes += PACKET_SIZE as u64;
                None
            }
        }
    }

    /// Feeds bytes; calls `on_packet` for each valid packet completed, in order.
    pub fn push_all(&mut self, bytes: &[u8], mut on_packet: impl FnMut(P)) {
        for b in bytes {
            if let Some(p) = self.push(*b) {
                on_packet(p);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_command_is_all_a() {
        let bytes = FalconCommand::default().encode();
        assert_eq!(&bytes, b"<AAAAAAAAAAAAAA>");
    }
}
