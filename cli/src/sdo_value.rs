//! Object addresses and typed values for the SDO commands (`tandem ecat sdo`): what the user
//! types in, the little-endian bytes CoE carries (ETG.1000.6, CiA 301 data types), and back.

use core::fmt::Write as _;

/// An object dictionary entry: index and sub-index.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ObjectAddress {
    /// The index (0x1000..=0xFFFF in practice).
    pub index: u16,
    /// The sub-index.
    pub sub: u8,
}

impl core::fmt::Display for ObjectAddress {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{:#06x}:{:02x}", self.index, self.sub)
    }
}

fn parse_number(text: &str) -> Result<u64, String> {
    let parsed = match text.strip_prefix("0x").or_else(|| text.strip_prefix("0X")) {
        Some(hex) => u64::from_str_radix(hex, 16),
        None => text.parse(),
    };
    parsed.map_err(|e| format!("`{text}` is not a number: {e}"))
}

impl core::str::FromStr for ObjectAddress {
    type Err = String;

    /// `INDEX[:SUB]`, each decimal or 0x-hexadecimal (`0x6061`, `0x1018:2`, `0x1A00:0x01`).
    fn from_str(text: &str) -> Result<Self, String> {
        let (index, sub) = text.split_once(':').unwrap_or((text, "0"));
        let index = u16::try_from(parse_number(index)?)
            .map_err(|_| format!("index `{index}` is beyond 0xFFFF"))?;
        let sub = u8::try_from(parse_number(sub)?)
            .map_err(|_| format!("sub-index `{sub}` is beyond 0xFF"))?;
        Ok(ObjectAddress { index, sub })
    }
}

/// How to read or write an object's bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SdoType {
    /// UNSIGNED8.
    U8,
    /// INTEGER8.
    I8,
    /// UNSIGNED16.
    U16,
    /// INTEGER16.
    I16,
    /// UNSIGNED32.
    U32,
    /// INTEGER32.
    I32,
    /// UNSIGNED64.
    U64,
    /// INTEGER64.
    I64,
    /// REAL32.
    F32,
    /// VISIBLE_STRING.
    String,
    /// The raw bytes, in hexadecimal.
    Hex,
}

impl SdoType {
    /// The byte length of the type, `None` for the variable-length ones.
    pub fn byte_len(self) -> Option<usize> {
        match self {
            SdoType::U8 | SdoType::I8 => Some(1),
            SdoType::U16 | SdoType::I16 => Some(2),
            SdoType::U32 | SdoType::I32 | SdoType::F32 => Some(4),
            SdoType::U64 | SdoType::I64 => Some(8),
            SdoType::String | SdoType::Hex => None,
        }
    }

    /// The bytes `value` stands for (little-endian, as CoE carries them).
    ///
    /// # Errors
    /// A message naming the value and the type when it does not parse or does not fit.
    pub fn encode(self, value: &str) -> Result<Vec<u8>, String> {
        let value = value.trim();
        let out_of_range = || format!("`{value}` does not fit {self:?}");
        let signed = || -> Result<i64, String> {
            if let Some(magnitude) = value.strip_prefix('-') {
                let m = parse_number(magnitude)?;
                if m > i64::MIN.unsigned_abs() {
                    return Err(out_of_range());
                }
                Ok(0i64.wrapping_sub_unsigned(m))
            } else {
                i64::try_from(parse_number(value)?).map_err(|_| out_of_range())
            }
        };
        Ok(match self {
            SdoType::U8 => u8::try_from(parse_number(value)?)
                .map_err(|_| out_of_range())?
                .to_le_bytes()
                .to_vec(),
            SdoType::U16 => u16::try_from(parse_number(value)?)
                .map_err(|_| out_of_range())?
                .to_le_bytes()
                .to_vec(),
            SdoType::U32 => u32::try_from(parse_number(value)?)
                .map_err(|_| out_of_range())?
                .to_le_bytes()
                .to_vec(),
            SdoType::U64 => parse_number(value)?.to_le_bytes().to_vec(),
            SdoType::I8 => i8::try_from(signed()?)
                .map_err(|_| out_of_range())?
                .to_le_bytes()
                .to_vec(),
            SdoType::I16 => i16::try_from(signed()?)
                .map_err(|_| out_of_range())?
                .to_le_bytes()
                .to_vec(),
            SdoType::I32 => i32::try_from(signed()?)
                .map_err(|_| out_of_range())?
                .to_le_bytes()
                .to_vec(),
            SdoType::I64 => signed()?.to_le_bytes().to_vec(),
            SdoType::F32 => {
                let v: f32 = value
                    .parse()
                    .map_err(|e| format!("`{value}` is not a number: {e}"))?;
                v.to_le_bytes().to_vec()
            }
            SdoType::String => value.as_bytes().to_vec(),
            SdoType::Hex => {
                let digits: String = value.chars().filter(|c| !c.is_whitespace()).collect();
                let digits = digits.strip_prefix("0x").unwrap_or(&digits);
                if digits.is_empty() || !digits.len().is_multiple_of(2) {
                    return Err(format!("`{value}` is not whole bytes of hexadecimal"));
                }
                (0..digits.len())
                    .step_by(2)
                    .map(|i| {
                        digits
                            .get(i..i + 2)
                            .and_then(|pair| u8::from_str_radix(pair, 16).ok())
                            .ok_or_else(|| format!("`{value}` is not hexadecimal"))
                    })
                    .collect::<Result<_, _>>()?
            }
        })
    }

    /// The value `bytes` hold, as text (integers in decimal, with the hexadecimal of the
    /// unsigned ones).
    ///
    /// # Errors
    /// A message when the length is not the type's, or a string is not UTF-8.
    pub fn decode(self, bytes: &[u8]) -> Result<String, String> {
        if let Some(len) = self.byte_len()
            && bytes.len() != len
        {
            return Err(format!(
                "the object holds {} bytes ({}), {self:?} is {len}",
                bytes.len(),
                hex(bytes)
            ));
        }
        let array = |n: usize| {
            let mut raw = [0u8; 8];
            if let (Some(dst), Some(src)) = (raw.get_mut(..n), bytes.get(..n)) {
                dst.copy_from_slice(src);
            }
            raw
        };
        let raw = array(bytes.len().min(8));
        Ok(match self {
            SdoType::U8 => format!("{} ({:#04x})", raw[0], raw[0]),
            SdoType::U16 => {
                let v = u16::from_le_bytes([raw[0], raw[1]]);
                format!("{v} ({v:#06x})")
            }
            SdoType::U32 => {
                let v = u32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]]);
                format!("{v} ({v:#010x})")
            }
            SdoType::U64 => {
                let v = u64::from_le_bytes(raw);
                format!("{v} ({v:#018x})")
            }
            SdoType::I8 => i8::from_le_bytes([raw[0]]).to_string(),
            SdoType::I16 => i16::from_le_bytes([raw[0], raw[1]]).to_string(),
            SdoType::I32 => i32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]]).to_string(),
            SdoType::I64 => i64::from_le_bytes(raw).to_string(),
            SdoType::F32 => f32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]]).to_string(),
            SdoType::String => core::str::from_utf8(bytes)
                .map_err(|e| format!("not UTF-8 ({e}): {}", hex(bytes)))?
                .trim_end_matches('\0')
                .to_string(),
            SdoType::Hex => hex(bytes),
        })
    }
}

/// `sdo read|write` of a bus, with the bus's own way of naming the object (`T`: the interface
/// and position on EtherCAT, the bus and node on CANopen).
#[derive(Debug, clap::Subcommand)]
pub enum SdoCommand<T: clap::Args> {
    /// Upload (read) an object.
    Read {
        /// Which object of which device.
        #[command(flatten)]
        target: T,
        /// How to show the bytes.
        #[arg(long = "type", value_enum, default_value = "hex")]
        value_type: SdoType,
        /// Print JSON: the device, object, type, value and the raw bytes.
        #[arg(long)]
        json: bool,
    },
    /// Download (write) an object.
    Write {
        /// Which object of which device.
        #[command(flatten)]
        target: T,
        /// How to read VALUE.
        #[arg(long = "type", value_enum)]
        value_type: SdoType,
        /// The value, in the given type (integers decimal or 0x-hexadecimal).
        #[arg(allow_hyphen_values = true)]
        value: String,
    },
}

impl<T: clap::Args> SdoCommand<T> {
    /// The device and object addressed.
    pub fn target(&self) -> &T {
        match self {
            SdoCommand::Read { target, .. } | SdoCommand::Write { target, .. } => target,
        }
    }
}

/// What an SDO read prints: `OBJECT = VALUE`, or with `json` an object with `owner` (the
/// key and number naming the device: `("position", 0)`, `("node", 2)`), the object, the type,
/// the value and the raw bytes.
///
/// # Errors
/// As [`SdoType::decode`], prefixed with the object.
pub fn show_read(
    owner: (&str, u64),
    object: ObjectAddress,
    value_type: SdoType,
    bytes: &[u8],
    json: bool,
) -> Result<String, String> {
    let value = value_type
        .decode(bytes)
        .map_err(|e| format!("{object}: {e}"))?;
    if !json {
        return Ok(format!("{object} = {value}"));
    }
    let mut report = serde_json::Map::new();
    report.insert(owner.0.to_string(), owner.1.into());
    report.insert("index".into(), object.index.into());
    report.insert("sub".into(), object.sub.into());
    report.insert(
        "type".into(),
        format!("{value_type:?}").to_lowercase().into(),
    );
    report.insert("value".into(), value.into());
    report.insert("raw".into(), hex(bytes).into());
    serde_json::to_string_pretty(&report).map_err(|e| e.to_string())
}

/// Bytes as space-separated hexadecimal pairs.
pub fn hex(bytes: &[u8]) -> String {
    let mut out = String::with_capacity(bytes.len() * 3);
    for (i, b) in bytes.iter().enumerate() {
        if i > 0 {
            out.push(' ');
        }
        let _ = write!(out, "{b:02x}");
    }
    out
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::indexing_slicing)]
    use super::*;

    #[test]
    fn addresses_parse_with_and_without_a_sub_index() {
        let a: ObjectAddress = "0x1018:2".parse().unwrap();
        assert_eq!((a.index, a.sub), (0x1018, 2));
        assert_eq!(a.to_string(), "0x1018:02");
        let a: ObjectAddress = "0x6061".parse().unwrap();
        assert_eq!((a.index, a.sub), (0x6061, 0));
        let a: ObjectAddress = "24672:0x01".parse().unwrap();
        assert_eq!((a.index, a.sub), (0x6060, 1));
        assert!(
            "0x10000"
                .parse::<ObjectAddress>()
                .unwrap_err()
                .contains("0xFFFF")
        );
        assert!(
            "0x1018:256"
                .parse::<ObjectAddress>()
                .unwrap_err()
                .contains("0xFF")
        );
        assert!(
            "speed"
                .parse::<ObjectAddress>()
                .unwrap_err()
                .contains("speed")
        );
    }

    #[test]
    fn values_round_trip_little_endian() {
        for (ty, text, bytes) in [
            (SdoType::U8, "9", vec![9]),
            (SdoType::I8, "-3", vec![0xFD]),
            (SdoType::U16, "0x1234", vec![0x34, 0x12]),
            (SdoType::I16, "-32768", vec![0x00, 0x80]),
            (SdoType::U32, "4000000", 4_000_000u32.to_le_bytes().to_vec()),
            (SdoType::I32, "-1", vec![0xFF; 4]),
            (SdoType::U64, "1", 1u64.to_le_bytes().to_vec()),
            (
                SdoType::I64,
                "-9223372036854775808",
                i64::MIN.to_le_bytes().to_vec(),
            ),
            (SdoType::F32, "1.5", 1.5f32.to_le_bytes().to_vec()),
            (SdoType::String, "drive", b"drive".to_vec()),
            (SdoType::Hex, "0a 0B", vec![0x0A, 0x0B]),
        ] {
            assert_eq!(ty.encode(text).unwrap(), bytes, "{ty:?} {text}");
            let shown = ty.decode(&bytes).unwrap();
            let first = shown.split(' ').next().unwrap();
            let again = ty
                .encode(if ty == SdoType::Hex { &shown } else { first })
                .unwrap();
            assert_eq!(again, bytes, "{ty:?}: {shown}");
        }
        assert_eq!(
            SdoType::U32.decode(&[0x24, 0x09, 0x03, 0]).unwrap(),
            "198948 (0x00030924)"
        );
    }

    #[test]
    fn bad_values_are_named() {
        assert!(SdoType::U8.encode("256").unwrap_err().contains("256"));
        assert!(SdoType::I8.encode("-129").unwrap_err().contains("-129"));
        assert!(SdoType::U16.encode("-1").unwrap_err().contains("-1"));
        assert!(SdoType::F32.encode("fast").unwrap_err().contains("fast"));
        assert!(SdoType::Hex.encode("abc").unwrap_err().contains("abc"));
        assert!(SdoType::Hex.encode("zz").unwrap_err().contains("zz"));
        let e = SdoType::U32.decode(&[1, 2]).unwrap_err();
        assert!(e.contains("2 bytes") && e.contains("01 02"), "{e}");
        assert!(
            SdoType::String
                .decode(&[0xFF])
                .unwrap_err()
                .contains("UTF-8")
        );
        assert_eq!(SdoType::String.decode(b"name\0\0").unwrap(), "name");
    }
}
