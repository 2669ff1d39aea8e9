//! The drone's configuration as the emulator keeps it: every key the TCP 5559 dump prints,
//! with its value as text (`docs/protocols/ardrone.md` §2.5, §2.6; defaults and categories from conventions.md).

/// How a key's value is checked before it is stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    /// `TRUE` or `FALSE` (stored upper case).
    Bool,
    /// A finite decimal number.
    Number,
    /// A finite decimal number > 0.
    Positive,
    /// A non-negative decimal integer that fits in 32 bits.
    Unsigned,
    /// Eight hexadecimal digits (a multiconfiguration id, `DEFAULT_CONFIG_ID` = `00000000`).
    Id,
    /// Any text the dump can carry.
    Text,
}

/// One key of the table.
#[derive(Debug)]
struct Entry {
    key: String,
    value: String,
    kind: Kind,
}

/// The keys the emulator knows, in dump order, with their defaults (conventions.md; a few more
/// from `config_keys.h` so that the dump looks like the drone's).
const DEFAULTS: &[(&str, &str, Kind)] = &[
    ("general:num_version_config", "1", Kind::Text),
    ("general:num_version_mb", "33", Kind::Text),
    ("general:num_version_soft", "2.4.8", Kind::Text),
    ("general:drone_serial", "000000000000", Kind::Text),
    ("general:ardrone_name", "tandem emulator", Kind::Text),
    ("general:navdata_demo", "FALSE", Kind::Bool),
    ("general:navdata_options", "65537", Kind::Unsigned),
    ("general:com_watchdog", "2", Kind::Positive),
    ("general:video_enable", "TRUE", Kind::Bool),
    ("general:vision_enable", "TRUE", Kind::Bool),
    ("control:altitude_max", "3000", Kind::Positive),
    ("control:altitude_min", "50", Kind::Number),
    ("control:euler_angle_max", "0.2094395", Kind::Positive),
    ("control:control_vz_max", "700", Kind::Positive),
    ("control:control_yaw", "1.745329", Kind::Positive),
    ("control:outdoor", "FALSE", Kind::Bool),
    ("control:flight_without_shell", "FALSE", Kind::Bool),
    ("control:flight_anim", "0,0", Kind::Text),
    ("control:flying_mode", "0", Kind::Unsigned),
    ("leds:leds_anim", "0,0,0", Kind::Text),
    ("video:video_codec", "129", Kind::Unsigned),
    ("video:max_bitrate", "4000", Kind::Unsigned),
    ("video:video_channel", "0", Kind::Unsigned),
    ("video:codec_fps", "30", Kind::Unsigned),
    ("custom:application_id", "00000000", Kind::Id),
    ("custom:profile_id", "00000000", Kind::Id),
    ("custom:session_id", "00000000", Kind::Id),
];

/// At most this many keys beyond [`DEFAULTS`] are stored: a client cannot grow the table
/// without bound (this project's model; the drone ignores keys it does not have).
const MAX_EXTRA_KEYS: usize = 64;

/// At most this many ids are listed per category by `AT*CTRL=..,6,..`.
const MAX_IDS: usize = 16;

/// Room reserved for each value, so that setting a value does not allocate.
const VALUE_CAPACITY: usize = 64;

/// What became of one CONFIG.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Outcome {
    /// Stored.
    Applied,
    /// A SESSION/APPLI/USER key without a matching CONFIG_IDS just before it: acknowledged,
    /// not stored (conventions.md, multiconfig).
    IgnoredMulticonfig,
    /// The key is not `section:name` or the value is not of the key's type.
    Invalid,
}

/// The configuration table.
#[derive(Debug)]
pub(crate) struct Store {
    entries: Vec<Entry>,
    /// The custom ids ever set, per category (application, profile, session), for CTRL 6.
    ids: [Vec<String>; 3],
}

impl Store {
    /// The defaults.
    pub(crate) fn new() -> Self {
        let mut entries = Vec::with_capacity(DEFAULTS.len() + MAX_EXTRA_KEYS);
        for &(key, value, kind) in DEFAULTS {
            let mut stored = String::with_capacity(VALUE_CAPACITY);
            stored.push_str(value);
            entries.push(Entry {
                key: key.to_owned(),
                value: stored,
                kind,
            });
        }
        let default_ids = || {
            let mut v = Vec::with_capacity(MAX_IDS);
            v.push("00000000".to_owned());
            v
        };
        Store {
            entries,
            ids: [default_ids(), default_ids(), default_ids()],
        }
    }

    /// The value of `key` (`section:name`), as text.
    pub(crate) fn get(&self, key: &str) -> Option<&str> {
        self.entries
            .iter()
            .find(|e| e.key == key)
            .map(|e| e.value.as_str())
    }

    /// Every `(key, value)`, in dump order.
    pub(crate) fn iter(&self) -> impl Iterator<Item = (&str, &str)> + '_ {
        self.entries
            .iter()
            .map(|e| (e.key.as_str(), e.value.as_str()))
    }

    /// The id lists for CTRL 6, as `(key, id)` pairs: every application, profile and session
    /// id ever set, the default `00000000` first (this project's format; the SDK's
    /// `CUSTOM_CFG_GET` reply is not documented in `docs/protocols/ardrone.md`).
    pub(crate) fn id_lists(&self) -> impl Iterator<Item = (&str, &str)> + '_ {
        const KEYS: [&str; 3] = [
            "custom:application_id",
            "custom:profile_id",
            "custom:session_id",
        ];
        KEYS.into_iter()
            .zip(self.ids.iter())
            .flat_map(|(key, ids)| ids.iter().map(move |id| (key as &str, id.as_str())))
    }

    /// Applies `AT*CONFIG=..,"key","value"`. `ids_session` is the session id of the
    /// CONFIG_IDS immediately before it, if there was one (conventions.md: a
    /// SESSION/APPLI/USER key takes effect only when that equals `custom:session_id`).
    pub(crate) fn apply(&mut self, key: &str, value: &str, ids_session: Option<&str>) -> Outcome {
        if !key_ok(key) || value.contains(['\n', '\r', '\0']) {
            return Outcome::Invalid;
        }
        if needs_ids(key) && ids_session.is_none_or(|s| Some(s) != self.get("custom:session_id")) {
            return Outcome::IgnoredMulticonfig;
        }
        let index = match self.entries.iter().position(|e| e.key == key) {
            Some(index) => index,
            None if self.entries.len() < DEFAULTS.len() + MAX_EXTRA_KEYS => {
                self.entries.push(Entry {
                    key: key.to_owned(),
                    value: String::with_capacity(VALUE_CAPACITY),
                    kind: Kind::Text,
                });
                self.entries.len() - 1
            }
            None => return Outcome::Invalid,
        };
        let Some(entry) = self.entries.get_mut(index) else {
            return Outcome::Invalid;
        };
        if !value_ok(entry.kind, value) {
            return Outcome::Invalid;
        }
        entry.value.clear();
        if entry.kind == Kind::Bool {
            entry.value.push_str(if value.eq_ignore_ascii_case("TRUE") {
                "TRUE"
            } else {
                "FALSE"
            });
        } else {
            entry.value.push_str(value);
        }
        let category = match key {
            "custom:application_id" => Some(0),
            "custom:profile_id" => Some(1),
            "custom:session_id" => Some(2),
            _ => None,
        };
        if let Some(list) = category.and_then(|c| self.ids.get_mut(c))
            && list.len() < MAX_IDS
            && !list.iter().any(|id| id.eq_ignore_ascii_case(value))
        {
            list.push(value.to_owned());
        }
        Outcome::Applied
    }

    /// `key` as a number (`None` when absent or not a number).
    pub(crate) fn number(&self, key: &str) -> Option<f64> {
        self.get(key)
            .and_then(|v| v.trim().parse::<f64>().ok())
            .filter(|v| v.is_finite())
    }

    /// `key` as a boolean (`TRUE`/`FALSE`).
    pub(crate) fn flag(&self, key: &str) -> Option<bool> {
        match self.get(key) {
            Some("TRUE") => Some(true),
            Some("FALSE") => Some(false),
            _ => None,
        }
    }
}

/// Whether `key` is of the SESSION/APPLI/USER categories, which need CONFIG_IDS
/// (conventions.md, multiconfig; `docs/protocols/ardrone.md` §2.6).
pub(crate) fn needs_ids(key: &str) -> bool {
    matches!(
        key,
        "control:euler_angle_max"
            | "control:control_vz_max"
            | "control:control_yaw"
            | "control:outdoor"
            | "control:flight_without_shell"
            | "general:navdata_options"
            | "custom:profile_id"
            | "custom:application_id"
    ) || key.starts_with("video:")
}

/// `section:name`, both non-empty, of letters, digits and `_` only: what the dump can print
/// and read back.
fn key_ok(key: &str) -> bool {
    let word = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_');
    key.split_once(':')
        .is_some_and(|(section, name)| word(section) && word(name))
}

fn value_ok(kind: Kind, value: &str) -> bool {
    let number = || value.trim().parse::<f64>().ok().filter(|v| v.is_finite());
    match kind {
        Kind::Bool => value.eq_ignore_ascii_case("TRUE") || value.eq_ignore_ascii_case("FALSE"),
        Kind::Number => number().is_some(),
        Kind::Positive => number().is_some_and(|v| v > 0.0),
        Kind::Unsigned => value.trim().parse::<u32>().is_ok(),
        Kind::Id => value.len() == 8 && value.bytes().all(|b| b.is_ascii_hexdigit()),
        Kind::Text => true,
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn defaults_are_those_of_the_conventions() {
        let store = Store::new();
        assert_eq!(store.get("general:navdata_demo"), Some("FALSE"));
        assert_eq!(store.get("general:navdata_options"), Some("65537"));
        assert_eq!(store.number("control:altitude_max"), Some(3000.0));
        assert_eq!(store.get("custom:session_id"), Some("00000000"));
        assert_eq!(store.get("nothing:here"), None);
    }

    #[test]
    fn multiconfig_needs_the_current_session() {
        let mut store = Store::new();
        assert_eq!(
            store.apply("video:video_codec", "131", None),
            Outcome::IgnoredMulticonfig
        );
        assert_eq!(
            store.apply("custom:session_id", "abcdef01", None),
            Outcome::Applied
        );
        assert_eq!(
            store.apply("video:video_codec", "131", Some("00000000")),
            Outcome::IgnoredMulticonfig
        );
        assert_eq!(
            store.apply("video:video_codec", "131", Some("abcdef01")),
            Outcome::Applied
        );
        assert_eq!(store.get("video:video_codec"), Some("131"));
        let ids: Vec<_> = store.id_lists().collect();
        assert!(ids.contains(&("custom:session_id", "abcdef01")));
    }

    #[test]
    fn values_are_checked_by_type() {
        let mut store = Store::new();
        assert_eq!(
            store.apply("general:navdata_demo", "yes", None),
            Outcome::Invalid
        );
        assert_eq!(
            store.apply("general:navdata_demo", "true", None),
            Outcome::Applied
        );
        assert_eq!(store.flag("general:navdata_demo"), Some(true));
        assert_eq!(
            store.apply("control:altitude_max", "-1", None),
            Outcome::Invalid
        );
        assert_eq!(store.apply("bad key", "1", None), Outcome::Invalid);
        assert_eq!(store.apply("a:b", "x\ny", None), Outcome::Invalid);
        assert_eq!(
            store.apply("userbox:userbox_cmd", "0", None),
            Outcome::Applied
        );
        assert_eq!(store.get("userbox:userbox_cmd"), Some("0"));
    }

    #[test]
    fn the_table_does_not_grow_without_bound() {
        let mut store = Store::new();
        for i in 0..(2 * MAX_EXTRA_KEYS) {
            let _ = store.apply(&format!("extra:key_{i}"), "1", None);
        }
        assert_eq!(store.iter().count(), DEFAULTS.len() + MAX_EXTRA_KEYS);
    }
}
