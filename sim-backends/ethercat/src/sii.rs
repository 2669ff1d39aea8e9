//! SII EEPROM images for emulated SubDevices (`docs/protocols/ethercat.md` §3.4): a builder for the
//! identity, the standard mailbox words and the Strings (10), General (30), FMMU (40) and
//! SyncManager (41) categories, and a parser that reads the categories back (for tests and
//! diagnostics).
//!
//! Word addresses and layouts are those ethercrab 0.7.1 reads (`src/eeprom/types.rs`); the
//! General category uses only the CoE-detail bits 0x3F and the flag bits 0x1F, since ethercrab
//! rejects unknown bits.

/// Category type: Strings.
pub const CAT_STRINGS: u16 = 10;
/// Category type: General.
pub const CAT_GENERAL: u16 = 30;
/// Category type: FMMU usage.
pub const CAT_FMMU: u16 = 40;
/// Category type: SyncManager.
pub const CAT_SYNC_MANAGER: u16 = 41;
/// Category type: end marker.
pub const CAT_END: u16 = 0xFFFF;
/// Word address of the first category.
pub const FIRST_CATEGORY_WORD: usize = 0x0040;
/// Mailbox protocol bit: CoE (word 0x001C).
pub const MAILBOX_COE: u16 = 0x0004;
/// CoE details: SDO supported.
pub const COE_SDO: u8 = 0x01;
/// CoE details: SDO information supported.
pub const COE_SDO_INFO: u8 = 0x02;
/// CoE details: PDO assignment by SDO.
pub const COE_PDO_ASSIGN: u8 = 0x04;
/// CoE details: PDO configuration (mapping) by SDO.
pub const COE_PDO_CONFIG: u8 = 0x08;
/// FMMU usage byte: outputs.
pub const FMMU_OUTPUTS: u8 = 0x01;
/// FMMU usage byte: inputs.
pub const FMMU_INPUTS: u8 = 0x02;
/// FMMU usage byte: SM status.
pub const FMMU_SM_STATUS: u8 = 0x03;

/// The standard mailbox of words 0x0018..0x001C (`docs/protocols/ethercat.md` §3.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SiiMailbox {
    /// Master -> device (receive) mailbox offset, bytes in the ESC image.
    pub receive_offset: u16,
    /// Receive mailbox size, bytes.
    pub receive_size: u16,
    /// Device -> master (send) mailbox offset.
    pub send_offset: u16,
    /// Send mailbox size, bytes.
    pub send_size: u16,
    /// Supported protocols (bit 2 = CoE).
    pub protocols: u16,
}

impl SiiMailbox {
    /// SM0 out at 0x1000 and SM1 in at 0x1080, 128 bytes each, CoE (`docs/protocols/ethercat.md` §3.3).
    pub const STANDARD_COE: SiiMailbox = SiiMailbox {
        receive_offset: 0x1000,
        receive_size: 128,
        send_offset: 0x1080,
        send_size: 128,
        protocols: MAILBOX_COE,
    };
}

/// One entry of the SyncManager category (8 bytes, `docs/protocols/ethercat.md` §3.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SiiSyncManager {
    /// Physical start address.
    pub start: u16,
    /// Default length, bytes (0 for process data sized by the mapping).
    pub len: u16,
    /// Control byte (e.g. 0x26 mailbox out, 0x22 mailbox in, 0x64 outputs, 0x20 inputs).
    pub control: u8,
    /// Enable byte (bit 0 enable; only bits 0x0F are legal).
    pub enable: u8,
    /// Usage type: 1 mailbox out, 2 mailbox in, 3 outputs, 4 inputs.
    pub kind: u8,
}

impl SiiSyncManager {
    /// The 4 sync managers of a CoE device with process data: SM0 mailbox out 0x1000/128
    /// (0x26), SM1 mailbox in 0x1080/128 (0x22), SM2 outputs at 0x1100 (0x64), SM3 inputs at
    /// 0x1180 (0x20).
    pub const STANDARD: [SiiSyncManager; 4] = [
        SiiSyncManager {
            start: 0x1000,
            len: 128,
            control: 0x26,
            enable: 1,
            kind: 1,
        },
        SiiSyncManager {
            start: 0x1080,
            len: 128,
            control: 0x22,
            enable: 1,
            kind: 2,
        },
        SiiSyncManager {
            start: 0x1100,
            len: 0,
            control: 0x64,
            enable: 1,
            kind: 3,
        },
        SiiSyncManager {
            start: 0x1180,
            len: 0,
            control: 0x20,
            enable: 1,
            kind: 4,
        },
    ];
}

/// Builds an SII EEPROM image, words (`docs/protocols/ethercat.md` §3.4).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct SiiBuilder {
    identity: [u32; 4],
    alias: u16,
    mailbox: Option<SiiMailbox>,
    strings: Vec<String>,
    order_idx: u8,
    name_idx: u8,
    coe_details: u8,
    general: bool,
    fmmus: Vec<u8>,
    sync_managers: Vec<SiiSyncManager>,
}

impl SiiBuilder {
    /// An image with the identity words 0x0008..0x000F: vendor, product code, revision, serial.
    pub fn new(vendor_id: u32, product_code: u32, revision: u32, serial: u32) -> Self {
        SiiBuilder {
            identity: [vendor_id, product_code, revision, serial],
            ..Default::default()
        }
    }

    /// The station alias (word 0x0004).
    pub fn alias(mut self, alias: u16) -> Self {
        self.alias = alias;
        self
    }

    /// The standard mailbox words 0x0018..0x001C.
    pub fn mailbox(mut self, mailbox: SiiMailbox) -> Self {
        self.mailbox = Some(mailbox);
        self
    }

    /// Adds a General category whose order string (what ethercrab's `name()` returns) and
    /// name string (`description()`) are `name`; non-ASCII bytes read back as '?' in
    /// ethercrab. Longer than 255 bytes is cut.
    pub fn name(mut self, name: &str) -> Self {
        let mut s = name.to_owned();
        while s.len() > 255 {
            s.pop();
        }
        self.strings.push(s);
        let idx = u8::try_from(self.strings.len()).unwrap_or(u8::MAX);
        self.order_idx = idx;
        self.name_idx = idx;
        self.general = true;
        self
    }

    /// The CoE details byte of the General category; bits outside 0x3F are dropped.
    pub fn coe_details(mut self, details: u8) -> Self {
        self.coe_details = details & 0x3F;
        self.general = true;
        self
    }

    /// The FMMU category: one usage byte per FMMU (1 outputs, 2 inputs, 3 SM status).
    pub fn fmmus(mut self, usage: &[u8]) -> Self {
        self.fmmus = usage.to_vec();
        self
    }

    /// The SyncManager category.
    pub fn sync_managers(mut self, sms: &[SiiSyncManager]) -> Self {
        self.sync_managers = sms.to_vec();
        self
    }

    /// The image, little-endian words, ending with the 0xFFFF end marker.
    pub fn build(&self) -> Vec<u16> {
        let mut words = vec![0u16; FIRST_CATEGORY_WORD];
        let mut set = |w: usize, v: u16| {
            if let Some(slot) = words.get_mut(w) {
                *slot = v;
            }
        };
        set(0x0004, self.alias);
        for (k, v) in self.identity.iter().enumerate() {
            set(0x0008 + 2 * k, *v as u16);
            set(0x0009 + 2 * k, (*v >> 16) as u16);
        }
        if let Some(m) = self.mailbox {
            set(0x0018, m.receive_offset);
            set(0x0019, m.receive_size);
            set(0x001A, m.send_offset);
            set(0x001B, m.send_size);
            set(0x001C, m.protocols);
        }
        set(0x003F, 1);
        // Word 7: CRC-8 (poly 0x07, init 0xFF) over bytes 0..13 (`docs/protocols/ethercat.md` §3.4).
        let head: Vec<u8> = words.iter().take(7).flat_map(|w| w.to_le_bytes()).collect();
        if let Some(slot) = words.get_mut(7) {
            *slot = u16::from(crc8(&head));
        }

        if !self.strings.is_empty() {
            let mut data = vec![u8::try_from(self.strings.len()).unwrap_or(u8::MAX)];
            for s in &self.strings {
                data.push(u8::try_from(s.len()).unwrap_or(u8::MAX));
                data.extend_from_slice(s.as_bytes());
            }
            push_category(&mut words, CAT_STRINGS, &data);
        }
        if self.general {
            let mut g = [0u8; 32];
            g[2] = self.order_idx;
            g[3] = self.name_idx;
            g[5] = self.coe_details;
            // Ports 0 and 1 MII (informational).
            g[14] = 0x11;
            push_category(&mut words, CAT_GENERAL, &g);
        }
        if !self.fmmus.is_empty() {
            let mut data = self.fmmus.clone();
            if data.len() % 2 == 1 {
                data.push(0xFF);
            }
            push_category(&mut words, CAT_FMMU, &data);
        }
        if !self.sync_managers.is_empty() {
            let mut data = Vec::with_capacity(8 * self.sync_managers.len());
            for sm in &self.sync_managers {
                data.extend_from_slice(&sm.start.to_le_bytes());
                data.extend_from_slice(&sm.len.to_le_bytes());
                data.extend_from_slice(&[sm.control, 0, sm.enable & 0x0F, sm.kind]);
            }
            push_category(&mut words, CAT_SYNC_MANAGER, &data);
        }
        words.push(CAT_END);
        words.push(0);
        // Word 0x003E: size in kbit - 1 (128 bytes per kbit).
        let kbit = (words.len() * 2).div_ceil(128).max(1);
        if let Some(slot) = words.get_mut(0x003E) {
            *slot = u16::try_from(kbit - 1).unwrap_or(u16::MAX);
        }
        words
    }
}

fn push_category(words: &mut Vec<u16>, kind: u16, data: &[u8]) {
    let len_words = data.len().div_ceil(2);
    words.push(kind);
    words.push(u16::try_from(len_words).unwrap_or(u16::MAX));
    for pair in data.chunks(2) {
        let lo = pair.first().copied().unwrap_or(0);
        let hi = pair.get(1).copied().unwrap_or(0);
        words.push(u16::from_le_bytes([lo, hi]));
    }
}

/// CRC-8, polynomial 0x07, initial value 0xFF (the SII header checksum).
pub fn crc8(bytes: &[u8]) -> u8 {
    let mut crc = 0xFFu8;
    for b in bytes {
        crc ^= b;
        for _ in 0..8 {
            crc = if crc & 0x80 != 0 {
                (crc << 1) ^ 0x07
            } else {
                crc << 1
            };
        }
    }
    crc
}

/// One category read back from an image.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SiiCategory {
    /// Category type (10 Strings, 30 General, 40 FMMU, 41 SyncManager, ...).
    pub kind: u16,
    /// The category's data, bytes (an even number: whole words).
    pub data: Vec<u8>,
}

/// The categories of `eeprom` from word 0x0040 up to the end marker (or the end of the image;
/// a category running past the image is cut there).
pub fn parse_categories(eeprom: &[u16]) -> Vec<SiiCategory> {
    let mut out = Vec::new();
    let mut w = FIRST_CATEGORY_WORD;
    while let (Some(&kind), Some(&len)) = (eeprom.get(w), eeprom.get(w + 1)) {
        if kind == CAT_END {
            break;
        }
        let start = w + 2;
        let end = (start + usize::from(len)).min(eeprom.len());
        let data = eeprom
            .get(start..end)
            .unwrap_or_default()
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        out.push(SiiCategory { kind, data });
        w = start + usize::from(len);
    }
    out
}

/// The strings of a Strings category's data (index 1 first); stops at a truncated string.
pub fn parse_strings(data: &[u8]) -> Vec<String> {
    let mut out = Vec::new();
    let Some((&count, mut rest)) = data.split_first() else {
        return out;
    };
    for _ in 0..count {
        let Some((&len, tail)) = rest.split_first() else {
            break;
        };
        let Some((s, tail)) = tail.split_at_checked(usize::from(len)) else {
            break;
        };
        out.push(String::from_utf8_lossy(s).into_owned());
        rest = tail;
    }
    out
}

/// The sync managers of a SyncManager category's data.
pub fn parse_sync_managers(data: &[u8]) -> Vec<SiiSyncManager> {
    data.chunks_exact(8)
        .map(|c| {
            let b = |i: usize| c.get(i).copied().unwrap_or(0);
            SiiSyncManager {
                start: u16::from_le_bytes([b(0), b(1)]),
                len: u16::from_le_bytes([b(2), b(3)]),
                control: b(4),
                enable: b(6),
                kind: b(7),
            }
        })
        .collect()
}

/// The identity words 0x0008..0x000F: vendor, product code, revision, serial.
pub fn parse_identity(eeprom: &[u16]) -> [u32; 4] {
    let mut id = [0u32; 4];
    for (k, v) in id.iter_mut().enumerate() {
        let lo = eeprom.get(0x0008 + 2 * k).copied().unwrap_or(0);
        let hi = eeprom.get(0x0009 + 2 * k).copied().unwrap_or(0);
        *v = u32::from(lo) | (u32::from(hi) << 16);
    }
    id
}
