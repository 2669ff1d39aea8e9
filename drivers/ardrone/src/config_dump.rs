//! The configuration dump of the control port (TCP 5559, `docs/protocols/ardrone.md` §4).
//!
//! After `AT*CTRL=seq,4,0` the drone writes its whole configuration as text lines
//! `section:key = value\n` and ends the dump with one NUL byte (SDK
//! `ardrone_control_configuration.c`, which trims the spaces around `=`). [`ConfigDumpReader`]
//! collects the bytes as they arrive, bounded, and [`ConfigDumpReader::finish`] parses them
//! into a [`ConfigDump`]; [`write_config_dump`] writes the drone's side (for the emulator).
//!
//! This runs once per connection, not per frame, so it allocates freely.

/// The default largest dump accepted, bytes (64 KiB; a real dump is about 5 KiB).
pub const DEFAULT_MAX_DUMP: usize = 64 * 1024;

/// Why a dump cannot be read or written.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigDumpError {
    /// More bytes than the reader's limit arrived before the NUL.
    #[error("the configuration dump exceeds {limit} bytes without its NUL terminator")]
    TooLarge {
        /// The reader's limit, bytes.
        limit: usize,
    },
    /// The reader was finished before the NUL arrived (the connection closed mid-dump).
    #[error("the configuration dump ended after {received} bytes without its NUL terminator")]
    Unterminated {
        /// Bytes received, all kept.
        received: usize,
    },
    /// An entry cannot be written in the dump format: its key is not `section:name`, or holds
    /// `=`, or either side holds a line break or a NUL.
    #[error("the configuration entry {key:?} cannot be written as a dump line")]
    Unwritable {
        /// The entry's key.
        key: String,
    },
}

impl tandem_hal::Error for ConfigDumpError {
    fn kind(&self) -> tandem_hal::ErrorKind {
        match self {
            ConfigDumpError::Unwritable { .. } => tandem_hal::ErrorKind::Rejected,
            ConfigDumpError::Unterminated { .. } => tandem_hal::ErrorKind::Disconnected,
            ConfigDumpError::TooLarge { .. } => tandem_hal::ErrorKind::Protocol,
        }
    }
}

/// One configuration entry: `key` is `section:name` (`"control:altitude_max"`), `value` the
/// text after `=`, both trimmed of surrounding whitespace. Values keep their own units (for
/// example `control:altitude_max` in millimetres, `control:euler_angle_max` in radians).
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct ConfigEntry {
    /// `section:name`.
    pub key: String,
    /// The value, as text.
    pub value: String,
}

impl ConfigEntry {
    /// The part of the key before the first `:` (`"control"`).
    pub fn section(&self) -> &str {
        self.key.split_once(':').map_or("", |(section, _)| section)
    }

    /// The part of the key after the first `:` (`"altitude_max"`).
    pub fn name(&self) -> &str {
        self.key.split_once(':').map_or(&self.key, |(_, name)| name)
    }
}

/// A parsed configuration dump: the entries in the drone's order, and how many lines were
/// malformed (no `=`, a key without `:`, not UTF-8) and skipped.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct ConfigDump {
    entries: Vec<ConfigEntry>,
    malformed: usize,
}

impl ConfigDump {
    /// Parse dump text: lines ended by `\n`, each `section:key = value`, split at the first
    /// `=`, both sides trimmed of whitespace (which drops the `\r` of a CRLF). Blank lines are
    /// ignored; malformed lines are counted and skipped. Reading stops at a NUL, if any.
    pub fn parse(text: &[u8]) -> ConfigDump {
        let text = text.split(|&b| b == 0).next().unwrap_or(&[]);
        let mut dump = ConfigDump::default();
        for line in text.split(|&b| b == b'\n') {
            if line.iter().all(u8::is_ascii_whitespace) {
                continue;
            }
            match parse_line(line) {
                Some(entry) => dump.entries.push(entry),
                None => dump.malformed += 1,
            }
        }
        dump
    }

    /// The value of `key` (`"control:altitude_max"`); if the key repeats, the last one, as a
    /// later line overrides an earlier one.
    pub fn get(&self, key: &str) -> Option<&str> {
        self.entries
            .iter()
            .rev()
            .find(|e| e.key == key)
            .map(|e| e.value.as_str())
    }

    /// The entries as `(key, value)`, in the drone's order.
    pub fn iter(&self) -> impl Iterator<Item = (&str, &str)> + '_ {
        self.entries
            .iter()
            .map(|e| (e.key.as_str(), e.value.as_str()))
    }

    /// The entries, in the drone's order.
    pub fn entries(&self) -> &[ConfigEntry] {
        &self.entries
    }

    /// Number of entries (malformed lines not included).
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether there is no entry.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Lines skipped as malformed.
    pub fn malformed_lines(&self) -> usize {
        self.malformed
    }
}

fn parse_line(line: &[u8]) -> Option<ConfigEntry> {
    let line = core::str::from_utf8(line).ok()?;
    let (key, value) = line.split_once('=')?;
    let key = key.trim();
    let (section, name) = key.split_once(':')?;
    if section.is_empty() || name.is_empty() {
        return None;
    }
    Some(ConfigEntry {
        key: key.to_owned(),
        value: value.trim().to_owned(),
    })
}

/// Collects a dump from the control port as it arrives, up to a limit (section 4).
#[derive(Clone, Debug)]
pub struct ConfigDumpReader {
    bytes: Vec<u8>,
    limit: usize,
    terminated: bool,
    too_large: bool,
}

impl Default for ConfigDumpReader {
    fn default() -> Self {
        Self::new()
    }
}

impl ConfigDumpReader {
    /// A reader accepting dumps up to [`DEFAULT_MAX_DUMP`] bytes.
    pub fn new() -> Self {
        Self::with_limit(DEFAULT_MAX_DUMP)
    }

    /// A reader accepting dumps up to `limit` bytes, the NUL not counted.
    pub fn with_limit(limit: usize) -> Self {
        ConfigDumpReader {
            bytes: Vec::new(),
            limit,
            terminated: false,
            too_large: false,
        }
    }

    /// Append bytes read from the socket. Returns true once reading should stop and
    /// [`ConfigDumpReader::finish`] be called: the NUL arrived (bytes after it are ignored),
    /// or the limit was passed (`finish` then fails).
    pub fn push(&mut self, bytes: &[u8]) -> bool {
        if self.is_done() {
            return true;
        }
        let (text, terminated) = match bytes.iter().position(|&b| b == 0) {
            Some(nul) => (bytes.get(..nul).unwrap_or(&[]), true),
            None => (bytes, false),
        };
        if text.len() > self.limit - self.bytes.len() {
            self.too_large = true;
            return true;
        }
        self.bytes.extend_from_slice(text);
        self.terminated = terminated;
        terminated
    }

    /// Whether the NUL arrived or the limit was passed.
    pub fn is_done(&self) -> bool {
        self.terminated || self.too_large
    }

    /// Bytes kept so far, the NUL not counted.
    pub fn received(&self) -> usize {
        self.bytes.len()
    }

    /// Parse what arrived (see [`ConfigDump::parse`]). Fails if the limit was passed or the
    /// NUL never arrived; [`ConfigDump::parse`] can still read the bytes of an unterminated
    /// dump if the caller wants them.
    pub fn finish(self) -> Result<ConfigDump, ConfigDumpError> {
        if self.too_large {
            return Err(ConfigDumpError::TooLarge { limit: self.limit });
        }
        if !self.terminated {
            return Err(ConfigDumpError::Unterminated {
                received: self.bytes.len(),
            });
        }
        Ok(ConfigDump::parse(&self.bytes))
    }
}

/// Append a dump as the drone writes it (section 4): one `key = value\n` line per entry, then
/// the NUL terminator. Fails, leaving `out` as it was, if an entry cannot be read back: a key
/// that is not `section:name` or holds `=`, or a line break or NUL on either side. Whitespace
/// around a value is legal but is trimmed when read.
pub fn write_config_dump<'a>(
    entries: impl IntoIterator<Item = (&'a str, &'a str)>,
    out: &mut Vec<u8>,
) -> Result<(), ConfigDumpError> {
    let start = out.len();
    for (key, value) in entries {
        if !writable(key, value) {
            out.truncate(start);
            return Err(ConfigDumpError::Unwritable {
                key: key.to_owned(),
            });
        }
        out.extend_from_slice(key.as_bytes());
        out.extend_from_slice(b" = ");
        out.extend_from_slice(value.as_bytes());
        out.push(b'\n');
    }
    out.push(0);
    Ok(())
}

fn writable(key: &str, value: &str) -> bool {
    let breaks = |s: &str| s.contains(['\n', '\r', '\0']);
    let key_ok = key.trim() == key
        && !key.contains('=')
        && key
            .split_once(':')
            .is_some_and(|(section, name)| !section.is_empty() && !name.is_empty());
    key_ok && !breaks(key) && !breaks(value)
}
