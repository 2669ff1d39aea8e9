//! The AT-command codec of UDP port 5556 (`docs/protocols/ardrone.md` §2): pure, no I/O, no allocation.
//!
//! A command is `AT*NAME=<seq>[,arg...]\r` (section 2.1): integers in decimal, strings in double
//! quotes, floats as the decimal of the `i32` with the same IEEE-754 bits. Several commands
//! share a datagram of at most [`MAX_DATAGRAM`] bytes; a command is never split across two.
//! [`Datagram`] packs commands; [`parse`] reads a datagram back (the emulator's side), one
//! [`AtCommand`] or typed [`AtParseError`] per command, borrowing strings from the datagram.

use core::fmt;

/// Largest AT datagram payload, bytes (section 2.1: the SDK's `INTERNAL_BUFFER_SIZE`).
pub const MAX_DATAGRAM: usize = 1024;

/// The bits of `AT*REF` that the guide says to always set (section 2.3: 18, 20, 22, 24, 28).
pub const REF_BASE: i32 = 0x1154_0000;
/// `AT*REF` bit 9: take off (or stay flying) when set, land when clear (section 2.3).
pub const REF_TAKEOFF: i32 = 1 << 9;
/// `AT*REF` bit 8: toggle between normal and emergency (section 2.3).
pub const REF_EMERGENCY: i32 = 1 << 8;

/// The modes of `AT*CTRL` (section 2.5, `ARDRONE_CONTROL_MODE`).
pub mod control_mode {
    /// No control.
    pub const NO_CONTROL: i32 = 0;
    /// Dump the configuration on TCP 5559.
    pub const CFG_GET: i32 = 4;
    /// Acknowledge a CONFIG: clears navdata state bit 6.
    pub const ACK: i32 = 5;
    /// List the custom configuration ids on TCP 5559.
    pub const CUSTOM_CFG_GET: i32 = 6;
}

/// The flag argument of `AT*PCMD` and `AT*PCMD_MAG` (section 2.4,
/// `ARDRONE_PROGRESSIVE_CMD_FLAG`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct PcmdFlags(pub i32);

impl PcmdFlags {
    /// No bit: the arguments are ignored and the drone hovers on its own.
    pub const HOVER: PcmdFlags = PcmdFlags(0);
    /// Bit 0: use the four arguments.
    pub const PROGRESSIVE: PcmdFlags = PcmdFlags(1);
    /// Bit 1: combined yaw (bank and turn together).
    pub const COMBINED_YAW: PcmdFlags = PcmdFlags(1 << 1);
    /// Bit 2: absolute control with the host's compass heading (`AT*PCMD_MAG` only).
    pub const MAGNETO: PcmdFlags = PcmdFlags(1 << 2);

    /// Whether every bit of `other` is set.
    pub const fn contains(self, other: PcmdFlags) -> bool {
        self.0 & other.0 == other.0
    }

    /// Both sets of bits.
    #[must_use]
    pub const fn with(self, other: PcmdFlags) -> PcmdFlags {
        PcmdFlags(self.0 | other.0)
    }
}

/// One AT command without its sequence number (section 2.2). Strings borrow: from the caller
/// when encoding, from the datagram when parsing.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum AtCommand<'a> {
    /// `AT*REF`: take off / land, and the emergency toggle; [`REF_BASE`] is always added when
    /// encoding. Parsing keeps only bits 8 and 9 (the others are legacy pad bits).
    Ref {
        /// Bit 9: take off and stay flying (clear: land).
        takeoff: bool,
        /// Bit 8: toggle emergency.
        emergency: bool,
    },
    /// `AT*PCMD`: progressive command; each argument a fraction in [-1, 1] of its configured
    /// maximum (section 2.4): roll of `euler_angle_max` (+ right), pitch of `euler_angle_max`
    /// (- nose down, forward), gaz of `control_vz_max` (+ up), yaw of `control_yaw` (+
    /// clockwise).
    Pcmd {
        /// The flag bits.
        flags: PcmdFlags,
        /// Roll, fraction.
        roll: f32,
        /// Pitch, fraction.
        pitch: f32,
        /// Vertical speed, fraction.
        gaz: f32,
        /// Yaw rate, fraction.
        yaw: f32,
    },
    /// `AT*PCMD_MAG`: [`AtCommand::Pcmd`] plus the host's compass heading and its accuracy,
    /// both normalised to [-1, 1].
    PcmdMag {
        /// The flag bits.
        flags: PcmdFlags,
        /// Roll, fraction.
        roll: f32,
        /// Pitch, fraction.
        pitch: f32,
        /// Vertical speed, fraction.
        gaz: f32,
        /// Yaw rate, fraction.
        yaw: f32,
        /// Heading, normalised.
        psi: f32,
        /// Heading accuracy, normalised.
        psi_accuracy: f32,
    },
    /// `AT*FTRIM`: flat trim, on the ground only.
    Ftrim,
    /// `AT*CALIB`: calibrate a device (0: the magnetometer), in flight only.
    Calib {
        /// The device.
        device: i32,
    },
    /// `AT*CONFIG`: set `key` (`"section:name"`) to `value`.
    Config {
        /// `section:name`.
        key: &'a str,
        /// The value as text (`TRUE`/`FALSE`, decimal numbers).
        value: &'a str,
    },
    /// `AT*CONFIG_IDS`: the multiconfiguration ids the next CONFIG applies to (section 2.6),
    /// each eight hex digits.
    ConfigIds {
        /// Session id.
        session: &'a str,
        /// User (profile) id.
        profile: &'a str,
        /// Application id.
        application: &'a str,
    },
    /// `AT*COMWDG`: reset the communication watchdog (section 2.7).
    ComWdg,
    /// `AT*CTRL`: a control mode (see [`control_mode`]) and its argument (the SDK sends 0).
    Ctrl {
        /// The mode.
        mode: i32,
        /// Its argument.
        argument: i32,
    },
    /// Any other command (PMODE, MISC, LED, ANIM ...): its name and its arguments after the
    /// sequence number, as text (without the leading comma).
    Other {
        /// The name after `AT*`.
        name: &'a str,
        /// The arguments after the sequence number, comma-separated, as sent.
        arguments: &'a str,
    },
}

impl AtCommand<'_> {
    /// Whether every float argument is finite (PCMD and PCMD_MAG; true for the others). The
    /// bits of a NaN are a valid integer on the wire, so a receiver checks this before it
    /// uses the values, and the encoder refuses what fails it.
    pub fn floats_finite(&self) -> bool {
        match *self {
            AtCommand::Pcmd {
                roll,
                pitch,
                gaz,
                yaw,
                ..
            } => [roll, pitch, gaz, yaw].iter().all(|v| v.is_finite()),
            AtCommand::PcmdMag {
                roll,
                pitch,
                gaz,
                yaw,
                psi,
                psi_accuracy,
                ..
            } => [roll, pitch, gaz, yaw, psi, psi_accuracy]
                .iter()
                .all(|v| v.is_finite()),
            _ => true,
        }
    }

    /// The command's name, as after `AT*`.
    pub fn name(&self) -> &str {
        match self {
            AtCommand::Other { name, .. } => name,
            typed => static_name(typed),
        }
    }
}

/// An AT float: the decimal of the `i32` with the same bits (section 2.1).
pub fn float_bits(value: f32) -> i32 {
    i32::from_ne_bytes(value.to_bits().to_ne_bytes())
}

/// The float an AT integer argument stands for.
pub fn float_from_bits(value: i32) -> f32 {
    f32::from_bits(u32::from_ne_bytes(value.to_ne_bytes()))
}

/// Why a command cannot be encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum AtEncodeError {
    /// The command does not fit in what is left of the datagram; send it and start a new one.
    #[error("the {command} command needs {needed} bytes, {remaining} are left in the datagram")]
    DatagramFull {
        /// The command's name.
        command: &'static str,
        /// Its encoded length, bytes.
        needed: usize,
        /// Room left, bytes.
        remaining: usize,
    },
    /// A string argument holds a character the AT syntax cannot carry (a double quote, a
    /// carriage return or a line feed): the drone would misread the command.
    #[error("a string argument of the {command} command holds a `\"`, `\\r` or `\\n`")]
    UnencodableString {
        /// The command's name.
        command: &'static str,
    },
    /// A float argument is NaN or infinite.
    #[error("a float argument of the {command} command is not finite")]
    NotFinite {
        /// The command's name.
        command: &'static str,
    },
    /// An `Other` command's name or arguments would break the framing.
    #[error("the name or the arguments of a raw command would break the AT framing")]
    BadRaw,
}

impl tandem_hal::Error for AtEncodeError {
    fn kind(&self) -> tandem_hal::ErrorKind {
        tandem_hal::ErrorKind::Rejected
    }
}

/// A datagram of AT commands being packed: at most [`MAX_DATAGRAM`] bytes, whole commands only.
/// Fixed-size, no allocation.
#[derive(Clone)]
pub struct Datagram {
    bytes: [u8; MAX_DATAGRAM],
    len: usize,
}

impl Default for Datagram {
    fn default() -> Self {
        Self::new()
    }
}

impl fmt::Debug for Datagram {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_tuple("Datagram")
            .field(&String::from_utf8_lossy(self.as_bytes()))
            .finish()
    }
}

impl Datagram {
    /// An empty datagram.
    pub const fn new() -> Self {
        Datagram {
            bytes: [0; MAX_DATAGRAM],
            len: 0,
        }
    }

    /// The bytes to send.
    pub fn as_bytes(&self) -> &[u8] {
        self.bytes.get(..self.len).unwrap_or(&[])
    }

    /// Bytes packed so far.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether nothing is packed.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Empties the datagram for the next send.
    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// Appends `command` with sequence number `seq`. On error nothing is appended.
    ///
    /// # Errors
    /// [`AtEncodeError::DatagramFull`] when the command does not fit (send this datagram and
    /// push it again into an empty one), or the command cannot be encoded at all.
    pub fn push(&mut self, seq: u32, command: &AtCommand<'_>) -> Result<(), AtEncodeError> {
        check(command)?;
        let start = self.len;
        let room = self.bytes.get_mut(start..).unwrap_or(&mut []);
        let remaining = room.len();
        let mut cursor = Cursor {
            buffer: room,
            len: 0,
            overflow: 0,
        };
        // A write failure here is only the cursor running out of room, counted in `overflow`.
        let _ = write_command(&mut cursor, seq, command);
        if cursor.overflow > 0 {
            return Err(AtEncodeError::DatagramFull {
                command: static_name(command),
                needed: cursor.len + cursor.overflow,
                remaining,
            });
        }
        self.len = start + cursor.len;
        Ok(())
    }
}

/// Writes into a byte slice, counting what does not fit.
struct Cursor<'b> {
    buffer: &'b mut [u8],
    len: usize,
    overflow: usize,
}

impl fmt::Write for Cursor<'_> {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        let bytes = s.as_bytes();
        match self.buffer.get_mut(self.len..self.len + bytes.len()) {
            Some(slot) if self.overflow == 0 => {
                slot.copy_from_slice(bytes);
                self.len += bytes.len();
                Ok(())
            }
            _ => {
                self.overflow += bytes.len();
                Err(fmt::Error)
            }
        }
    }
}

/// The name of a typed command; `raw` for [`AtCommand::Other`] (whose name is its own).
fn static_name(command: &AtCommand<'_>) -> &'static str {
    match command {
        AtCommand::Ref { .. } => "REF",
        AtCommand::Pcmd { .. } => "PCMD",
        AtCommand::PcmdMag { .. } => "PCMD_MAG",
        AtCommand::Ftrim => "FTRIM",
        AtCommand::Calib { .. } => "CALIB",
        AtCommand::Config { .. } => "CONFIG",
        AtCommand::ConfigIds { .. } => "CONFIG_IDS",
        AtCommand::ComWdg => "COMWDG",
        AtCommand::Ctrl { .. } => "CTRL",
        AtCommand::Other { .. } => "raw",
    }
}

fn unencodable(s: &str) -> bool {
    s.contains(['"', '\r', '\n'])
}

fn check(command: &AtCommand<'_>) -> Result<(), AtEncodeError> {
    let name = static_name(command);
    if !command.floats_finite() {
        return Err(AtEncodeError::NotFinite { command: name });
    }
    let strings_ok = |values: &[&str]| {
        if values.iter().any(|s| unencodable(s)) {
            Err(AtEncodeError::UnencodableString { command: name })
        } else {
            Ok(())
        }
    };
    match *command {
        AtCommand::Config { key, value } => strings_ok(&[key, value]),
        AtCommand::ConfigIds {
            session,
            profile,
            application,
        } => strings_ok(&[session, profile, application]),
        AtCommand::Other { name, arguments } => {
            let bad_name = name.is_empty()
                || !name
                    .bytes()
                    .all(|b| b.is_ascii_uppercase() || b.is_ascii_digit() || b == b'_');
            if bad_name || arguments.contains(['\r', '\n']) {
                Err(AtEncodeError::BadRaw)
            } else {
                Ok(())
            }
        }
        _ => Ok(()),
    }
}

fn write_command(w: &mut impl fmt::Write, seq: u32, command: &AtCommand<'_>) -> fmt::Result {
    match *command {
        AtCommand::Ref { takeoff, emergency } => {
            let mut bits = REF_BASE;
            if takeoff {
                bits |= REF_TAKEOFF;
            }
            if emergency {
                bits |= REF_EMERGENCY;
            }
            write!(w, "AT*REF={seq},{bits}\r")
        }
        AtCommand::Pcmd {
            flags,
            roll,
            pitch,
            gaz,
            yaw,
        } => write!(
            w,
            "AT*PCMD={seq},{},{},{},{},{}\r",
            flags.0,
            float_bits(roll),
            float_bits(pitch),
            float_bits(gaz),
            float_bits(yaw)
        ),
        AtCommand::PcmdMag {
            flags,
            roll,
            pitch,
            gaz,
            yaw,
            psi,
            psi_accuracy,
        } => write!(
            w,
            "AT*PCMD_MAG={seq},{},{},{},{},{},{},{}\r",
            flags.0,
            float_bits(roll),
            float_bits(pitch),
            float_bits(gaz),
            float_bits(yaw),
            float_bits(psi),
            float_bits(psi_accuracy)
        ),
        AtCommand::Ftrim => write!(w, "AT*FTRIM={seq}\r"),
        AtCommand::Calib { device } => write!(w, "AT*CALIB={seq},{device}\r"),
        AtCommand::Config { key, value } => write!(w, "AT*CONFIG={seq},\"{key}\",\"{value}\"\r"),
        AtCommand::ConfigIds {
            session,
            profile,
            application,
        } => write!(
            w,
            "AT*CONFIG_IDS={seq},\"{session}\",\"{profile}\",\"{application}\"\r"
        ),
        AtCommand::ComWdg => write!(w, "AT*COMWDG={seq}\r"),
        AtCommand::Ctrl { mode, argument } => write!(w, "AT*CTRL={seq},{mode},{argument}\r"),
        AtCommand::Other { name, arguments } => {
            if arguments.is_empty() {
                write!(w, "AT*{name}={seq}\r")
            } else {
                write!(w, "AT*{name}={seq},{arguments}\r")
            }
        }
    }
}

/// Why one command of a datagram could not be read.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum AtParseError {
    /// The command does not start with `AT*` or has no `=`.
    #[error("not an AT command: {start:?}")]
    NotAt {
        /// Its first bytes (at most 16).
        start: String,
    },
    /// The bytes are not text.
    #[error("an AT command is not UTF-8")]
    NotText,
    /// The last command has no `\r` (a truncated datagram).
    #[error("the last AT command is not terminated by \\r")]
    Unterminated,
    /// The sequence number is missing or not a number.
    #[error("AT*{command}: bad sequence number {text:?}")]
    BadSequence {
        /// The command's name.
        command: String,
        /// What stood there.
        text: String,
    },
    /// The command has the wrong number of arguments.
    #[error("AT*{command}: {found} arguments after the sequence number, expected {expected}")]
    ArgumentCount {
        /// The command's name.
        command: String,
        /// Arguments found.
        found: usize,
        /// Arguments expected.
        expected: usize,
    },
    /// An argument is not what its position needs (an integer, or a quoted string).
    #[error("AT*{command}: argument {position} is not {expected}: {text:?}")]
    BadArgument {
        /// The command's name.
        command: String,
        /// 1-based position after the sequence number.
        position: usize,
        /// What it should be.
        expected: &'static str,
        /// What stood there.
        text: String,
    },
    /// The datagram is longer than [`MAX_DATAGRAM`].
    #[error("an AT datagram of {len} bytes exceeds {MAX_DATAGRAM}")]
    TooLong {
        /// Its length, bytes.
        len: usize,
    },
}

impl tandem_hal::Error for AtParseError {
    fn kind(&self) -> tandem_hal::ErrorKind {
        tandem_hal::ErrorKind::Protocol
    }
}

/// The commands of a datagram, in order, each with its sequence number or the reason it
/// cannot be read. A bad command does not hide the good ones around it (the drone also rejects
/// only the bad line). An empty datagram yields nothing; a datagram over [`MAX_DATAGRAM`]
/// yields one [`AtParseError::TooLong`] and nothing else.
pub fn parse(datagram: &[u8]) -> Commands<'_> {
    Commands {
        rest: datagram,
        too_long: datagram.len() > MAX_DATAGRAM,
    }
}

/// The iterator of [`parse`].
#[derive(Clone, Debug)]
pub struct Commands<'a> {
    rest: &'a [u8],
    too_long: bool,
}

impl<'a> Iterator for Commands<'a> {
    type Item = Result<(u32, AtCommand<'a>), AtParseError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.too_long {
            self.too_long = false;
            let len = self.rest.len();
            self.rest = &[];
            return Some(Err(AtParseError::TooLong { len }));
        }
        if self.rest.is_empty() {
            return None;
        }
        let Some(end) = self.rest.iter().position(|&b| b == b'\r') else {
            self.rest = &[];
            return Some(Err(AtParseError::Unterminated));
        };
        let (line, rest) = self.rest.split_at(end);
        self.rest = rest.get(1..).unwrap_or(&[]);
        Some(parse_line(line))
    }
}

fn parse_line(line: &[u8]) -> Result<(u32, AtCommand<'_>), AtParseError> {
    let text = core::str::from_utf8(line).map_err(|_| AtParseError::NotText)?;
    // A stray line feed before a command (a client terminating with \r\n) is not part of it.
    let text = text.trim_start_matches('\n');
    let not_at = || AtParseError::NotAt {
        start: text.chars().take(16).collect(),
    };
    let body = text.strip_prefix("AT*").ok_or_else(not_at)?;
    let (name, arguments) = body.split_once('=').ok_or_else(not_at)?;
    let (seq_text, rest) = match arguments.split_once(',') {
        Some((seq, rest)) => (seq, Some(rest)),
        None => (arguments, None),
    };
    let seq = seq_text
        .parse::<u32>()
        .map_err(|_| AtParseError::BadSequence {
            command: name.to_string(),
            text: seq_text.to_string(),
        })?;
    let args = Args {
        name,
        rest,
        position: 0,
    };
    let command = match name {
        "REF" => {
            let [bits] = args.ints()?;
            AtCommand::Ref {
                takeoff: bits & REF_TAKEOFF != 0,
                emergency: bits & REF_EMERGENCY != 0,
            }
        }
        "PCMD" => {
            let [flags, roll, pitch, gaz, yaw] = args.ints()?;
            AtCommand::Pcmd {
                flags: PcmdFlags(flags),
                roll: float_from_bits(roll),
                pitch: float_from_bits(pitch),
                gaz: float_from_bits(gaz),
                yaw: float_from_bits(yaw),
            }
        }
        "PCMD_MAG" => {
            let [flags, roll, pitch, gaz, yaw, psi, psi_accuracy] = args.ints()?;
            AtCommand::PcmdMag {
                flags: PcmdFlags(flags),
                roll: float_from_bits(roll),
                pitch: float_from_bits(pitch),
                gaz: float_from_bits(gaz),
                yaw: float_from_bits(yaw),
                psi: float_from_bits(psi),
                psi_accuracy: float_from_bits(psi_accuracy),
            }
        }
        "FTRIM" => {
            let [] = args.ints()?;
            AtCommand::Ftrim
        }
        "COMWDG" => {
            let [] = args.ints()?;
            AtCommand::ComWdg
        }
        "CALIB" => {
            let [device] = args.ints()?;
            AtCommand::Calib { device }
        }
        "CTRL" => {
            // node-ar-drone and the SDK send the argument; accept a bare mode too.
            match args.count() {
                1 => {
                    let [mode] = args.ints()?;
                    AtCommand::Ctrl { mode, argument: 0 }
                }
                _ => {
                    let [mode, argument] = args.ints()?;
                    AtCommand::Ctrl { mode, argument }
                }
            }
        }
        "CONFIG" => {
            let [key, value] = args.strings()?;
            AtCommand::Config { key, value }
        }
        "CONFIG_IDS" => {
            let [session, profile, application] = args.strings()?;
            AtCommand::ConfigIds {
                session,
                profile,
                application,
            }
        }
        _ => AtCommand::Other {
            name,
            arguments: rest.unwrap_or(""),
        },
    };
    Ok((seq, command))
}

/// The arguments after the sequence number of one command.
#[derive(Clone, Copy)]
struct Args<'a> {
    name: &'a str,
    rest: Option<&'a str>,
    position: usize,
}

impl<'a> Args<'a> {
    fn count(&self) -> usize {
        self.rest.map_or(0, |r| r.split(',').count())
    }

    fn wrong_count(&self, expected: usize) -> AtParseError {
        AtParseError::ArgumentCount {
            command: self.name.to_string(),
            found: self.count(),
            expected,
        }
    }

    fn ints<const N: usize>(self) -> Result<[i32; N], AtParseError> {
        if self.count() != N {
            return Err(self.wrong_count(N));
        }
        let mut out = [0; N];
        for (position, (slot, text)) in out
            .iter_mut()
            .zip(self.rest.unwrap_or("").split(','))
            .enumerate()
        {
            *slot = text.parse().map_err(|_| AtParseError::BadArgument {
                command: self.name.to_string(),
                position: self.position + position + 1,
                expected: "a decimal int32",
                text: text.to_string(),
            })?;
        }
        Ok(out)
    }

    /// `N` quoted strings; the quotes are removed. Commas inside quotes are part of the string
    /// (`control:flight_anim` values are `"id,duration"`).
    fn strings<const N: usize>(self) -> Result<[&'a str; N], AtParseError> {
        let mut out = [""; N];
        let mut rest = self.rest.unwrap_or("");
        let mut found = 0;
        for (position, slot) in out.iter_mut().enumerate() {
            let bad = |text: &str| AtParseError::BadArgument {
                command: self.name.to_string(),
                position: position + 1,
                expected: "a quoted string",
                text: text.to_string(),
            };
            if rest.is_empty() && position > 0 {
                break;
            }
            let inner = rest.strip_prefix('"').ok_or_else(|| bad(rest))?;
            let close = inner.find('"').ok_or_else(|| bad(rest))?;
            let (value, after) = inner.split_at(close);
            *slot = value;
            found += 1;
            let after = after.get(1..).unwrap_or("");
            rest = match after.strip_prefix(',') {
                Some(next) if position + 1 < N => next,
                Some(_) => return Err(self.wrong_count(N)),
                None if after.is_empty() => "",
                None => return Err(bad(after)),
            };
        }
        if found != N || !rest.is_empty() {
            return Err(AtParseError::ArgumentCount {
                command: self.name.to_string(),
                found,
                expected: N,
            });
        }
        Ok(out)
    }
}
