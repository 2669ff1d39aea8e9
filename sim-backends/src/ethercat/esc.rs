//! One emulated EtherCAT SubDevice: a 64 KiB register/RAM image and the command rules of
//! ethercat_canopen.md 2.2, the registers of 2.4, SII EEPROM reads of 2.5 and the FMMU
//! mapping of 2.7.

use super::frame::{Command, EcatFrame, FrameError, PduMut};

/// Size of the register/RAM image, bytes.
pub const MEMORY_SIZE: usize = 0x1_0000;
/// Support flags register (ethercat_canopen.md 2.4).
pub const REG_SUPPORT: u16 = 0x0008;
/// Configured station address register.
pub const REG_STATION: u16 = 0x0010;
/// Station alias register.
pub const REG_ALIAS: u16 = 0x0012;
/// DL status register.
pub const REG_DL_STATUS: u16 = 0x0110;
/// AL control register (written by the master).
pub const REG_AL_CONTROL: u16 = 0x0120;
/// AL status register.
pub const REG_AL_STATUS: u16 = 0x0130;
/// AL status code register.
pub const REG_AL_STATUS_CODE: u16 = 0x0134;
/// SII control/status register.
pub const REG_SII_CONTROL: u16 = 0x0502;
/// SII word address register.
pub const REG_SII_ADDRESS: u16 = 0x0504;
/// SII data register (8 bytes).
pub const REG_SII_DATA: u16 = 0x0508;
/// First FMMU register block; FMMU n is at `0x0600 + 16 n`.
pub const REG_FMMU0: u16 = 0x0600;
/// Number of FMMUs.
pub const FMMU_COUNT: u16 = 16;
/// AL status error bit (bit 4).
pub const AL_ERROR: u16 = 0x0010;
/// AL status code for a refused state request (ethercat_canopen.md 2.7).
pub const AL_CODE_INVALID_STATE: u16 = 0x0011;

/// DL status of the last device in a line: link on port 0 only (ethercat_canopen.md 2.4).
const DL_LAST: u16 = 0x0010;
/// DL status of any other device: link on ports 0 and 1, else ethercrab fails with Topology.
const DL_MIDDLE: u16 = 0x0030;
/// SII control bits: read command (8), read size 8 bytes (6), busy (15).
const SII_READ: u16 = 1 << 8;
const SII_READ_8: u16 = 1 << 6;
const SII_BUSY: u16 = 1 << 15;

/// How one SubDevice is built.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EscConfig {
    /// The SII EEPROM image, little-endian words (ethercat_canopen.md 2.5). Words beyond it read
    /// 0xFFFF, as a blank EEPROM does.
    pub eeprom: Vec<u16>,
    /// Support flags at 0x0008 (0x0000 = no DC).
    pub support_flags: u16,
    /// Whether this device is the last in the line (DL status 0x0010), else 0x0030.
    pub last_in_line: bool,
}

impl Default for EscConfig {
    fn default() -> Self {
        EscConfig {
            eeprom: Vec::new(),
            support_flags: 0,
            last_in_line: true,
        }
    }
}

/// One emulated EtherCAT SubDevice.
#[derive(Debug, Clone)]
pub struct Esc {
    mem: Box<[u8]>,
    eeprom: Vec<u16>,
}

impl Esc {
    /// A device in INIT with the registers of ethercat_canopen.md 2.4 preset.
    pub fn new(config: EscConfig) -> Esc {
        let mut esc = Esc {
            mem: vec![0u8; MEMORY_SIZE].into_boxed_slice(),
            eeprom: config.eeprom,
        };
        // Type 0x11, 16 FMMUs, 16 SMs, 60 kB RAM (informational, ethercat_canopen.md 2.4).
        esc.set_u8(0x0000, 0x11);
        esc.set_u8(0x0004, 16);
        esc.set_u8(0x0005, 16);
        esc.set_u8(0x0006, 60);
        esc.set_u16(REG_SUPPORT, config.support_flags);
        esc.set_u16(
            REG_DL_STATUS,
            if config.last_in_line {
                DL_LAST
            } else {
                DL_MIDDLE
            },
        );
        // The alias comes from EEPROM word 4 (ethercat_canopen.md 2.5).
        let alias = esc.eeprom_word(4);
        esc.set_u16(REG_ALIAS, if alias == 0xFFFF { 0 } else { alias });
        esc.set_u16(REG_AL_STATUS, 1);
        esc
    }

    /// The register/RAM image (64 KiB), read-only.
    pub fn memory(&self) -> &[u8] {
        &self.mem
    }

    /// The register/RAM image (64 KiB), mutable: the device side (PDI) writes inputs here.
    pub fn memory_mut(&mut self) -> &mut [u8] {
        &mut self.mem
    }

    /// Reads a little-endian u16 register at `addr` (0 beyond the image).
    pub fn u16_at(&self, addr: u16) -> u16 {
        let a = usize::from(addr);
        u16::from_le_bytes([self.byte(a), self.byte(a + 1)])
    }

    /// The configured station address (0x0010).
    pub fn station_address(&self) -> u16 {
        self.u16_at(REG_STATION)
    }

    /// The AL status (0x0130): state in the low nibble, bit 4 error.
    pub fn al_status(&self) -> u16 {
        self.u16_at(REG_AL_STATUS)
    }

    fn byte(&self, a: usize) -> u8 {
        self.mem.get(a).copied().unwrap_or(0)
    }

    fn set_u8(&mut self, addr: u16, v: u8) {
        if let Some(b) = self.mem.get_mut(usize::from(addr)) {
            *b = v;
        }
    }

    fn set_u16(&mut self, addr: u16, v: u16) {
        let a = usize::from(addr);
        if let Some(s) = self.mem.get_mut(a..a + 2) {
            s.copy_from_slice(&v.to_le_bytes());
        }
    }

    fn eeprom_word(&self, word: u32) -> u16 {
        usize::try_from(word)
            .ok()
            .and_then(|w| self.eeprom.get(w).copied())
            .unwrap_or(0xFFFF)
    }

    /// Whether the master may write byte `a`; the device owns identity, DL status and AL status
    /// (ethercat_canopen.md 2.4).
    fn master_writable(a: usize) -> bool {
        !matches!(a, 0x0000..=0x000F | 0x0110..=0x0111 | 0x0130..=0x0135)
    }

    /// Copies memory at `addr..` into `data`, ORing when `or` (BRD).
    fn read_into(&self, addr: usize, data: &mut [u8], or: bool) {
        for (i, d) in data.iter_mut().enumerate() {
            let v = self.byte(addr + i);
            *d = if or { *d | v } else { v };
        }
    }

    /// Writes `data` to memory at `addr..`, skipping device-owned bytes, then runs side effects.
    fn write_from(&mut self, addr: usize, data: &[u8]) {
        for (i, d) in data.iter().enumerate() {
            let a = addr + i;
            if Self::master_writable(a)
                && let Some(b) = self.mem.get_mut(a)
            {
                *b = *d;
            }
        }
        self.after_write(addr, data.len());
    }

    /// Read and write in one pass: `data` gets the old contents, memory the new ones.
    fn swap(&mut self, addr: usize, data: &mut [u8]) {
        for (i, d) in data.iter_mut().enumerate() {
            let a = addr + i;
            let old = self.byte(a);
            if Self::master_writable(a)
                && let Some(b) = self.mem.get_mut(a)
            {
                *b = *d;
            }
            *d = old;
        }
        self.after_write(addr, data.len());
    }

    fn after_write(&mut self, addr: usize, len: usize) {
        let touches = |reg: u16| {
            let r = usize::from(reg);
            addr <= r && r < addr + len
        };
        if touches(REG_AL_CONTROL) {
            self.al_request();
        }
        if touches(REG_SII_CONTROL) || touches(REG_SII_CONTROL + 1) {
            self.sii_command();
        }
    }

    /// AL control -> AL status (ethercat_canopen.md 2.4, 2.7): accept INIT/PRE-OP/SAFE-OP/OP at
    /// once; an unknown state sets the error bit and code 0x0011; with the error bit set, only a
    /// request carrying the error ack (bit 4) changes state.
    fn al_request(&mut self) {
        let control = self.u16_at(REG_AL_CONTROL);
        let requested = control & 0x000F;
        let ack = control & AL_ERROR != 0;
        let status = self.al_status();
        let in_error = status & AL_ERROR != 0;
        if matches!(requested, 1 | 2 | 4 | 8) {
            if !in_error || ack {
                self.set_u16(REG_AL_STATUS, requested);
                self.set_u16(REG_AL_STATUS_CODE, 0);
            }
        } else {
            self.set_u16(REG_AL_STATUS, (status & 0x000F) | AL_ERROR);
            self.set_u16(REG_AL_STATUS_CODE, AL_CODE_INVALID_STATE);
        }
    }

    /// SII read (ethercat_canopen.md 2.4): on a read command, load 4 words at the word address
    /// into 0x0508 and report 8-byte reads (bit 6), busy, read and error bits clear.
    fn sii_command(&mut self) {
        let control = self.u16_at(REG_SII_CONTROL);
        if control & SII_READ != 0 {
            let a = usize::from(REG_SII_ADDRESS);
            let word = u32::from_le_bytes([
                self.byte(a),
                self.byte(a + 1),
                self.byte(a + 2),
                self.byte(a + 3),
            ]);
            for k in 0..4u16 {
                let w = self.eeprom_word(word.wrapping_add(u32::from(k)));
                self.set_u16(REG_SII_DATA + 2 * k, w);
            }
        }
        let kept = control & !(SII_READ | SII_BUSY | 0x7800);
        self.set_u16(REG_SII_CONTROL, kept | SII_READ_8);
    }

    /// Applies every PDU of `frame` as this device would, in place (ethercat_canopen.md 2.2).
    /// A malformed frame is left untouched.
    pub fn process(&mut self, frame: &mut [u8]) -> Result<(), FrameError> {
        let mut f = EcatFrame::parse(frame)?;
        for mut pdu in f.pdus() {
            self.process_pdu(&mut pdu);
        }
        Ok(())
    }

    fn process_pdu(&mut self, pdu: &mut PduMut<'_>) {
        let Some(cmd) = pdu.command() else { return };
        let adp = pdu.adp();
        let ado = usize::from(pdu.ado());
        let station = self.station_address();
        let wkc = pdu.wkc();
        match cmd {
            Command::Nop => {}
            Command::Aprd | Command::Apwr | Command::Aprw | Command::Armw => {
                pdu.set_adp(adp.wrapping_add(1));
                self.physical(cmd, adp == 0, ado, pdu, wkc);
            }
            Command::Fprd | Command::Fpwr | Command::Fprw | Command::Frmw => {
                self.physical(cmd, adp == station, ado, pdu, wkc);
            }
            Command::Brd | Command::Bwr | Command::Brw => {
                pdu.set_adp(adp.wrapping_add(1));
                self.physical(cmd, true, ado, pdu, wkc);
            }
            Command::Lrd | Command::Lwr | Command::Lrw => self.logical(cmd, pdu, wkc),
        }
    }

    fn physical(
        &mut self,
        cmd: Command,
        addressed: bool,
        ado: usize,
        pdu: &mut PduMut<'_>,
        wkc: u16,
    ) {
        let inc = match cmd {
            // Read-multiple-write: the addressed device reads, every other one writes.
            Command::Armw | Command::Frmw => {
                if addressed {
                    self.read_into(ado, pdu.data_mut(), false);
                } else {
                    self.write_from(ado, pdu.data());
                }
                1
            }
            _ if !addressed => 0,
            Command::Aprd | Command::Fprd => {
                self.read_into(ado, pdu.data_mut(), false);
                1
            }
            Command::Brd => {
                self.read_into(ado, pdu.data_mut(), true);
                1
            }
            Command::Apwr | Command::Fpwr | Command::Bwr => {
                self.write_from(ado, pdu.data());
                1
            }
            Command::Aprw | Command::Fprw => {
                self.swap(ado, pdu.data_mut());
                3
            }
            // ethercat_canopen.md 2.2: "+1 each" for the broadcast commands.
            Command::Brw => {
                self.swap(ado, pdu.data_mut());
                1
            }
            _ => 0,
        };
        pdu.set_wkc(wkc.wrapping_add(inc));
    }

    /// LRD/LWR/LRW through the enabled FMMUs (ethercat_canopen.md 2.7), byte granular: writes
    /// first (datagram -> RAM, write bit), then reads (RAM -> datagram, read bit).
    fn logical(&mut self, cmd: Command, pdu: &mut PduMut<'_>, wkc: u16) {
        let laddr = u64::from(pdu.logical());
        let len = pdu.len() as u64;
        let mut read_hit = false;
        let mut write_hit = false;
        for pass_write in [true, false] {
            for n in 0..FMMU_COUNT {
                let base = usize::from(REG_FMMU0 + 16 * n);
                let lstart = u64::from(u32::from_le_bytes([
                    self.byte(base),
                    self.byte(base + 1),
                    self.byte(base + 2),
                    self.byte(base + 3),
                ]));
                let flen = u64::from(self.u16_at((base + 4) as u16));
                let phys = u64::from(self.u16_at((base + 8) as u16));
                let kind = self.byte(base + 11);
                let enabled = self.byte(base + 12) & 1 != 0;
                let want = if pass_write {
                    kind & 2 != 0
                } else {
                    kind & 1 != 0
                };
                if !enabled || !want {
                    continue;
                }
                let lo = lstart.max(laddr);
                let hi = (lstart + flen).min(laddr + len);
                if lo >= hi {
                    continue;
                }
                let allowed = if pass_write {
                    matches!(cmd, Command::Lwr | Command::Lrw)
                } else {
                    matches!(cmd, Command::Lrd | Command::Lrw)
                };
                if !allowed {
                    continue;
                }
                let d0 = (lo - laddr) as usize;
                let p0 = (phys + (lo - lstart)) as usize;
                let n_bytes = (hi - lo) as usize;
                let Some(chunk) = pdu.data_mut().get_mut(d0..d0 + n_bytes) else {
                    continue;
                };
                if pass_write {
                    write_hit = true;
                    let mut tmp = [0u8; 64];
                    // Copy through a small stack buffer so the side effects run once per FMMU.
                    let mut off = 0;
                    while off < chunk.len() {
                        let end = (off + tmp.len()).min(chunk.len());
                        let part = chunk.get(off..end).unwrap_or_default();
                        let t = tmp.get_mut(..part.len()).unwrap_or_default();
                        t.copy_from_slice(part);
                        self.write_from(p0 + off, t);
                        off = end;
                    }
                } else {
                    read_hit = true;
                    self.read_into(p0, chunk, false);
                }
            }
        }
        let inc = match cmd {
            Command::Lrw => u16::from(read_hit) + 2 * u16::from(write_hit),
            Command::Lrd => u16::from(read_hit),
            _ => u16::from(write_hit),
        };
        pdu.set_wkc(wkc.wrapping_add(inc));
    }
}

/// Passes `frame` through `devices` in line order, then ORs 0x02 into the source MAC's first
/// byte, as a real ESC does on port 0 (ethercat_canopen.md 2.2).
pub fn chain(devices: &mut [Esc], frame: &mut [u8]) -> Result<(), FrameError> {
    EcatFrame::parse(frame)?;
    for d in devices.iter_mut() {
        d.process(frame)?;
    }
    let mut f = EcatFrame::parse(frame)?;
    if let Some(b) = f.src_mut().first_mut() {
        *b |= 0x02;
    }
    Ok(())
}
