//! One emulated EtherCAT SubDevice: a 64 KiB register/RAM image and the command rules of
//! `docs/protocols/ethercat.md` §3.1 (refused mailbox accesses included), the registers of 2.4,
//! SII EEPROM reads, writes and reload (§3.9), the FMMU mapping of 2.7, the sync-manager
//! mailbox handshake and repeat request of 2.6, the distributed-clock registers of
//! 1.4 / 2.4 and the AL state checks of 2.7.
//!
//! Ownership of the image follows a real ESC: the master cannot write the identity registers,
//! DL status, AL status, the sync-manager status and PDI-control bytes, the DC time registers
//! (writes there only latch or feed the time loop), a full write mailbox, or a sync manager
//! area the master only reads. The device side (the "PDI", [`crate::CsvDrive`]) uses
//! the `pdi_*` and `mailbox_*` methods.
//!
//! Decisions:
//! - Sync managers are single-buffered; the 3-buffer mode of SM2/SM3 is not modelled (the
//!   master cannot tell the difference when the device refreshes inputs before every datagram).
//! - A refused AL request leaves the current state with the error bit set (ETG.1000.6: the
//!   error indicator plus the state the device stays in) and the code in 0x0134; ethercrab then
//!   times out waiting for the state. Only a request carrying the error ack (bit 4), or one for
//!   INIT, is taken while the error bit is set.
//! - The process-data watchdog (`docs/protocols/ethercat.md` §3.8) runs on the local time of
//!   [`Esc::set_time`]: it expires when no master write reached a sync manager with the
//!   watchdog trigger enabled (control bit 6) for divider x time; 0x0440 bit 0 and the counter
//!   0x0442 report it. What a device does then is its application's business
//!   ([`crate::CsvDrive`] drops to SAFE-OP with AL status code 0x001B).
//! - The system-time loop is not modelled: a write of 0x0910 (FRMW from the reference) only
//!   stores the difference in 0x092C; local time is the `now` given by the caller.

use super::frame::{Command, EcatFrame, FrameError, PduMut};

/// Size of the register/RAM image, bytes.
pub const MEMORY_SIZE: usize = 0x1_0000;
/// Support flags register (`docs/protocols/ethercat.md` §3.3).
pub const REG_SUPPORT: u16 = 0x0008;
/// Configured station address register.
pub const REG_STATION: u16 = 0x0010;
/// Station alias register.
pub const REG_ALIAS: u16 = 0x0012;
/// DL status register.
pub const REG_DL_STATUS: u16 = 0x0110;
/// Watchdog divider (u16): the watchdog increment is (divider + 2) x 40 ns.
pub const REG_WD_DIVIDER: u16 = 0x0400;
/// Process-data watchdog time (u16), in watchdog increments; 0 disables it.
pub const REG_WD_TIME_PD: u16 = 0x0420;
/// Process-data watchdog status (u16, device-owned): bit 0 set while the watchdog is running
/// or disabled, clear once it expired.
pub const REG_WD_STATUS_PD: u16 = 0x0440;
/// Process-data watchdog counter (u8): expirations, saturating at 255; a master write clears it.
pub const REG_WD_COUNTER_PD: u16 = 0x0442;
/// The ESC's power-on watchdog divider: 2498, a 100 us increment.
pub const WD_DIVIDER_DEFAULT: u16 = 0x09C2;
/// The ESC's power-on process-data watchdog time: 1000 increments, 100 ms with the default
/// divider.
pub const WD_TIME_PD_DEFAULT: u16 = 0x03E8;
/// The tick the watchdog divider counts, ns (the ESC's 25 MHz clock).
pub const WD_TICK_NS: u64 = 40;
/// SM control bit 6: a master write to this SM's area triggers the process-data watchdog.
pub const SM_CONTROL_WATCHDOG: u8 = 0x40;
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
/// First sync-manager register block; SM n is at `0x0800 + 8 n`.
pub const REG_SM0: u16 = 0x0800;
/// Number of sync managers.
pub const SM_COUNT: u16 = 16;
/// DC receive time of port 0 (u32, latched by a write to it); ports 1..3 follow at +4.
pub const REG_DC_PORT0: u16 = 0x0900;
/// DC system time (u64): local time plus the offset 0x0920.
pub const REG_DC_SYSTEM_TIME: u16 = 0x0910;
/// DC receive time at the processing unit (u64, latched with the port times).
pub const REG_DC_RECEIVE_TIME: u16 = 0x0918;
/// DC system time offset (i64, written by the master).
pub const REG_DC_OFFSET: u16 = 0x0920;
/// DC system time delay (u32, written by the master).
pub const REG_DC_DELAY: u16 = 0x0928;
/// DC system time difference (u32: bits 0..30 magnitude, ns; bit 31 set when local is ahead).
pub const REG_DC_DIFF: u16 = 0x092C;
/// DC sync activation (u8; 0x03 = cyclic + SYNC0).
pub const REG_DC_ACTIVATION: u16 = 0x0981;
/// DC SYNC0 start time (u64 on 64-bit DC).
pub const REG_DC_START_TIME: u16 = 0x0990;
/// DC SYNC0 cycle time (u32, ns).
pub const REG_DC_SYNC0_CYCLE: u16 = 0x09A0;
/// AL status error bit (bit 4).
pub const AL_ERROR: u16 = 0x0010;
/// AL status code for a refused state request (`docs/protocols/ethercat.md` §3.6).
pub const AL_CODE_INVALID_STATE: u16 = 0x0011;
/// AL status code: unknown requested state (not 1, 2, 3, 4 or 8; ETG.1000.6 Table 11).
pub const AL_CODE_UNKNOWN_STATE: u16 = 0x0012;
/// AL status code: bootstrap not supported (BOOT requested of a device without a bootstrap
/// mailbox; ETG.1000.6 Table 11).
pub const AL_CODE_NO_BOOTSTRAP: u16 = 0x0013;
/// AL status code: invalid mailbox configuration for PRE-OP (ETG.1000.6 Table 11).
pub const AL_CODE_INVALID_MAILBOX: u16 = 0x0016;
/// AL status code: invalid output configuration (SM2 / output FMMU, `docs/protocols/ethercat.md` §3.6).
pub const AL_CODE_INVALID_OUTPUTS: u16 = 0x001D;
/// AL status code: invalid input configuration (SM3 / input FMMU, `docs/protocols/ethercat.md` §3.6).
pub const AL_CODE_INVALID_INPUTS: u16 = 0x001E;
/// AL status code: sync manager watchdog (ETG.1000.6 table 11): the process-data watchdog
/// expired in OP.
pub const AL_CODE_SM_WATCHDOG: u16 = 0x001B;
/// AL status code: invalid DC SYNC configuration (ETG.1000.6 table 11).
pub const AL_CODE_INVALID_DC_SYNC: u16 = 0x0030;
/// Support flag: DC supported (bit 2).
pub const SUPPORT_DC: u16 = 1 << 2;
/// Support flags of a 64-bit DC device with enhanced SYNC (`docs/protocols/ethercat.md` §3.3).
pub const SUPPORT_DC64_SYNC: u16 = 0x010C;
/// SM status bit 3: mailbox full.
pub const SM_STATUS_FULL: u8 = 0x08;

/// DL status of the last device in a line (`docs/protocols/ethercat.md` §3.3): PDI operational
/// and PDI watchdog fine (bits 0, 1), link on port 0 (bit 4) with communication (bit 9), ports
/// 1..3 closed (loop bits 10, 12, 14).
pub const DL_STATUS_LAST: u16 = 0x5613;
/// DL status of any other device: port 1 open as well, with link (bit 5) and communication
/// (bit 11); without its link bit ethercrab fails with `Error::Topology`.
pub const DL_STATUS_MIDDLE: u16 = 0x5A33;
/// SII control/status (0x0502) bits, ETG.1000.4 Table 46 (`docs/protocols/ethercat.md` §3.9):
/// write enable (0), read size 8 bytes (6), read / write / reload commands (8, 9, 10),
/// checksum error (11), command error (13), write-enable error (14), busy (15).
pub const SII_WRITE_ENABLE: u16 = 1 << 0;
/// SII control: read size 8 bytes (a status bit).
pub const SII_READ_8: u16 = 1 << 6;
/// SII control: read command.
pub const SII_READ: u16 = 1 << 8;
/// SII control: write command (one word from 0x0508 to the word address).
pub const SII_WRITE: u16 = 1 << 9;
/// SII control: reload command (the ESC configuration area, the alias among it).
pub const SII_RELOAD: u16 = 1 << 10;
/// SII status: checksum error in the configuration area (words 0..6 against word 7).
pub const SII_CHECKSUM_ERROR: u16 = 1 << 11;
/// SII status: command error (more than one command, or an address past the EEPROM).
pub const SII_COMMAND_ERROR: u16 = 1 << 13;
/// SII status: a write command without the write enable bit in the same access.
pub const SII_WRITE_ENABLE_ERROR: u16 = 1 << 14;
/// SM activate byte (+6) bit 1, written by the master: repeat request (toggled).
pub const SM_ACTIVATE_REPEAT: u8 = 0x02;
/// SM PDI control byte (+7) bit 1, device-owned: repeat acknowledge (follows the request once
/// the last read-mailbox content is posted again).
pub const SM_PDI_REPEAT_ACK: u8 = 0x02;
/// Where the sync-manager register blocks end.
const REG_SM_END: usize = 0x0880;

/// How one SubDevice is built.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EscConfig {
    /// The SII EEPROM image, little-endian words (`docs/protocols/ethercat.md` §3.4). Words beyond it read
    /// 0xFFFF, as a blank EEPROM does.
    pub eeprom: Vec<u16>,
    /// Support flags at 0x0008 (0x0000 = no DC).
    pub support_flags: u16,
    /// Whether this device is the last in the line ([`DL_STATUS_LAST`]), else
    /// [`DL_STATUS_MIDDLE`].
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

/// One sync manager's registers (0x0800 + 8 n, `docs/protocols/ethercat.md` §3.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SyncManagerRegs {
    /// Physical start address in the ESC image.
    pub start: u16,
    /// Length, bytes.
    pub len: u16,
    /// Control byte: bits 0..1 mode (0 buffered, 2 mailbox), bits 2..3 direction (0 master
    /// reads, 1 master writes).
    pub control: u8,
    /// Status byte (device-owned); bit 3 mailbox full.
    pub status: u8,
    /// Enable bit (bit 0 of byte 6).
    pub enabled: bool,
}

impl SyncManagerRegs {
    /// Whether the SM runs in mailbox mode (control bits 0..1 = 2).
    pub fn is_mailbox(&self) -> bool {
        self.control & 0x03 == 0x02
    }

    /// Whether the master writes this SM's area (direction bits 2..3 = 1).
    pub fn master_writes(&self) -> bool {
        self.control & 0x0C == 0x04
    }

    /// Whether the master reads this SM's area (direction bits 2..3 = 0).
    pub fn master_reads(&self) -> bool {
        self.control & 0x0C == 0x00
    }

    /// Whether byte `a` lies in the SM's area.
    fn covers(&self, a: usize) -> bool {
        let s = usize::from(self.start);
        self.enabled && self.len > 0 && s <= a && a < s + usize::from(self.len)
    }

    /// The last byte of the area, if it has one.
    fn last_byte(&self) -> Option<usize> {
        (self.enabled && self.len > 0).then(|| usize::from(self.start) + usize::from(self.len) - 1)
    }
}

/// One FMMU's registers (0x0600 + 16 n, `docs/protocols/ethercat.md` §3.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FmmuRegs {
    /// Logical start address.
    pub logical_start: u32,
    /// Length, bytes.
    pub len: u16,
    /// Physical start address.
    pub physical_start: u16,
    /// Whether logical reads map (type bit 0).
    pub read: bool,
    /// Whether logical writes map (type bit 1).
    pub write: bool,
    /// Enable bit.
    pub enabled: bool,
}

/// What the device checks before it takes an AL state (`docs/protocols/ethercat.md` §3.6): the mailbox
/// sync managers for PRE-OP and the process-data sync managers and FMMUs for SAFE-OP.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AlChecks {
    /// SM0 (master -> device mailbox) start and length the device expects, bytes.
    pub mailbox_out: (u16, u16),
    /// SM1 (device -> master mailbox) start and length, bytes.
    pub mailbox_in: (u16, u16),
    /// SM2 (outputs) start and the length the current RxPDO mapping needs, bytes (0: none).
    pub outputs: (u16, u16),
    /// SM3 (inputs) start and the length the current TxPDO mapping needs, bytes (0: none).
    pub inputs: (u16, u16),
    /// Whether OP needs DC SYNC0 running (0x0981 = cyclic + SYNC0 and a SYNC0 cycle time in
    /// 0x09A0), as drives whose cyclic synchronous modes run on the SYNC0 interrupt do; refused
    /// with code 0x0030.
    pub sync0_required: bool,
}

/// One emulated EtherCAT SubDevice.
#[derive(Debug, Clone)]
pub struct Esc {
    mem: Box<[u8]>,
    eeprom: Vec<u16>,
    /// Local time, ns, as last given to [`Esc::set_time`].
    local_ns: u64,
    /// Extra delay to add to the port receive times latched at 0x0900, ns: port 0 (arrival
    /// from upstream) and port 1 (the return from downstream, `None` when nothing is behind).
    port_delays: (u32, Option<u32>),
    al_checks: Option<AlChecks>,
    /// Bit n set when the master wrote into SM n's area since the last
    /// [`take_sm_written`](Esc::take_sm_written).
    sm_written: u16,
    /// AL requests refused since construction.
    al_refusals: u64,
    /// Local time of the last process-data watchdog trigger (or restart), ns.
    wd_triggered_ns: u64,
    /// Read mailboxes posted again on a repeat request.
    repeats: u64,
    /// Datagrams refused with WKC 0 by a mailbox (an empty one read, a full one written).
    mailbox_refusals: u64,
    /// SII write commands refused for want of the write enable bit.
    sii_write_refusals: u64,
}

impl Esc {
    /// A device in INIT with the registers of `docs/protocols/ethercat.md` §3.3 preset.
    pub fn new(config: EscConfig) -> Esc {
        let mut esc = Esc {
            mem: vec![0u8; MEMORY_SIZE].into_boxed_slice(),
            eeprom: config.eeprom,
            local_ns: 0,
            port_delays: (0, None),
            al_checks: None,
            sm_written: 0,
            al_refusals: 0,
            wd_triggered_ns: 0,
            repeats: 0,
            mailbox_refusals: 0,
            sii_write_refusals: 0,
        };
        // Type 0x11, 16 FMMUs, 16 SMs, 60 kB RAM (informational, `docs/protocols/ethercat.md` §3.3).
        esc.set_u8(0x0000, 0x11);
        esc.set_u8(0x0004, 16);
        esc.set_u8(0x0005, 16);
        esc.set_u8(0x0006, 60);
        esc.set_u16(REG_SUPPORT, config.support_flags);
        esc.set_last_in_line(config.last_in_line);
        // The alias comes from EEPROM word 4 (`docs/protocols/ethercat.md` §3.4).
        let alias = esc.eeprom_word(4);
        esc.set_u16(REG_ALIAS, if alias == 0xFFFF { 0 } else { alias });
        esc.set_u16(REG_AL_STATUS, 1);
        esc.set_u16(REG_WD_DIVIDER, WD_DIVIDER_DEFAULT);
        esc.set_u16(REG_WD_TIME_PD, WD_TIME_PD_DEFAULT);
        esc.set_u16(REG_WD_STATUS_PD, 1);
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

    /// The SII EEPROM image, words.
    pub fn eeprom(&self) -> &[u16] {
        &self.eeprom
    }

    /// Reads a little-endian u16 register at `addr` (0 beyond the image).
    pub fn u16_at(&self, addr: u16) -> u16 {
        let a = usize::from(addr);
        u16::from_le_bytes([self.byte(a), self.byte(a + 1)])
    }

    /// Reads a little-endian u32 register at `addr` (0 beyond the image).
    pub fn u32_at(&self, addr: u16) -> u32 {
        let a = usize::from(addr);
        u32::from_le_bytes([
            self.byte(a),
            self.byte(a + 1),
            self.byte(a + 2),
            self.byte(a + 3),
        ])
    }

    /// Reads a little-endian u64 register at `addr` (0 beyond the image).
    pub fn u64_at(&self, addr: u16) -> u64 {
        u64::from(self.u32_at(addr)) | (u64::from(self.u32_at(addr.wrapping_add(4))) << 32)
    }

    /// The configured station address (0x0010).
    pub fn station_address(&self) -> u16 {
        self.u16_at(REG_STATION)
    }

    /// The AL status (0x0130): state in the low nibble, bit 4 error.
    pub fn al_status(&self) -> u16 {
        self.u16_at(REG_AL_STATUS)
    }

    /// The AL status code (0x0134), 0 when the last request was taken.
    pub fn al_status_code(&self) -> u16 {
        self.u16_at(REG_AL_STATUS_CODE)
    }

    /// The AL state, 1 INIT, 2 PRE-OP, 4 SAFE-OP, 8 OP (the low nibble of 0x0130).
    pub fn al_state(&self) -> u8 {
        (self.al_status() & 0x000F) as u8
    }

    /// AL requests refused so far (error bit set by a request).
    pub fn al_refusals(&self) -> u64 {
        self.al_refusals
    }

    /// Read mailboxes posted again because the master toggled the repeat request
    /// (`docs/protocols/ethercat.md` §3.5).
    pub fn mailbox_repeats(&self) -> u64 {
        self.repeats
    }

    /// Datagrams a mailbox refused (WKC not incremented, data untouched): reads of an empty
    /// read mailbox and writes into a full write mailbox (`docs/protocols/ethercat.md` §3.1).
    pub fn mailbox_refusals(&self) -> u64 {
        self.mailbox_refusals
    }

    /// SII write commands refused because the write enable bit (0x0502 bit 0) was not in the
    /// same write (`docs/protocols/ethercat.md` §3.9).
    pub fn sii_write_refusals(&self) -> u64 {
        self.sii_write_refusals
    }

    /// Whether the support flags (0x0008) advertise distributed clocks.
    pub fn has_dc(&self) -> bool {
        self.u16_at(REG_SUPPORT) & SUPPORT_DC != 0
    }

    /// Whether SYNC0 is configured to run: 0x0981 has cyclic operation and SYNC0 on and 0x09A0
    /// holds a cycle time.
    pub fn sync0_active(&self) -> bool {
        let activation = self.byte(usize::from(REG_DC_ACTIVATION));
        activation & 0x03 == 0x03 && self.u32_at(REG_DC_SYNC0_CYCLE) != 0
    }

    /// Sets the local time, ns on the caller's clock: DC registers read and latch it, and the
    /// process-data watchdog runs on it.
    pub fn set_time(&mut self, local_ns: u64) {
        self.local_ns = local_ns;
        self.update_watchdog();
    }

    /// The process-data watchdog's period, ns: (divider + 2) x 40 ns x time; `None` while it
    /// is disabled (time 0) or no enabled sync manager triggers it (control bit 6).
    pub fn pd_watchdog_ns(&self) -> Option<u64> {
        let time = u64::from(self.u16_at(REG_WD_TIME_PD));
        let triggered = (0..SM_COUNT).any(|n| {
            let sm = self.sm(n);
            sm.enabled && sm.len > 0 && sm.control & SM_CONTROL_WATCHDOG != 0
        });
        let increment = (u64::from(self.u16_at(REG_WD_DIVIDER)) + 2) * WD_TICK_NS;
        (time > 0 && triggered).then_some(increment * time)
    }

    /// Whether the process-data watchdog expired (0x0440 bit 0 clear).
    pub fn pd_watchdog_expired(&self) -> bool {
        self.u16_at(REG_WD_STATUS_PD) & 1 == 0
    }

    /// Expirations of the process-data watchdog (0x0442).
    pub fn pd_watchdog_count(&self) -> u8 {
        self.byte(usize::from(REG_WD_COUNTER_PD))
    }

    /// Device side: the AL state `state` with the error bit and `code` in 0x0134, as an
    /// application that leaves a state on its own reports it (ETG.1000.6).
    pub fn pdi_al_error(&mut self, state: u16, code: u16) {
        self.set_u16(REG_AL_STATUS, (state & 0x000F) | AL_ERROR);
        self.set_u16(REG_AL_STATUS_CODE, code);
    }

    /// Restarts the process-data watchdog from the local time.
    fn trigger_watchdog(&mut self) {
        self.wd_triggered_ns = self.local_ns;
        self.update_watchdog();
    }

    /// 0x0440 and 0x0442 at the local time.
    fn update_watchdog(&mut self) {
        let expired = self
            .pd_watchdog_ns()
            .is_some_and(|period| self.local_ns.saturating_sub(self.wd_triggered_ns) > period);
        let was_expired = self.pd_watchdog_expired();
        if expired && !was_expired {
            let count = self.pd_watchdog_count().saturating_add(1);
            self.set_u8(REG_WD_COUNTER_PD, count);
        }
        self.set_u16(REG_WD_STATUS_PD, u16::from(!expired));
    }

    /// The local time, ns, last given to [`set_time`](Esc::set_time).
    pub fn local_time(&self) -> u64 {
        self.local_ns
    }

    /// The delays the DC latch adds to the local time for port 0 and port 1 receive times, ns
    /// (a chain sets them from the device's position so ethercrab measures plausible
    /// propagation delays, `docs/protocols/ethercat.md` §3.3).
    pub fn set_port_delays(&mut self, port0: u32, port1: Option<u32>) {
        self.port_delays = (port0, port1);
    }

    /// Sets the DL status for the last device in a line ([`DL_STATUS_LAST`]) or a middle one
    /// ([`DL_STATUS_MIDDLE`]).
    pub fn set_last_in_line(&mut self, last: bool) {
        self.set_u16(
            REG_DL_STATUS,
            if last {
                DL_STATUS_LAST
            } else {
                DL_STATUS_MIDDLE
            },
        );
    }

    /// Turns the AL checks of `docs/protocols/ethercat.md` §3.6 on (`Some`) or off (`None`: every valid
    /// transition is taken). The device updates them when its PDO mapping changes.
    pub fn set_al_checks(&mut self, checks: Option<AlChecks>) {
        self.al_checks = checks;
    }

    /// The AL checks in force.
    pub fn al_checks(&self) -> Option<AlChecks> {
        self.al_checks
    }

    /// Sync manager `n`'s registers (all zero for `n` >= 16).
    pub fn sm(&self, n: u16) -> SyncManagerRegs {
        if n >= SM_COUNT {
            return SyncManagerRegs::default();
        }
        let base = REG_SM0 + 8 * n;
        SyncManagerRegs {
            start: self.u16_at(base),
            len: self.u16_at(base + 2),
            control: self.byte(usize::from(base + 4)),
            status: self.byte(usize::from(base + 5)),
            enabled: self.byte(usize::from(base + 6)) & 1 != 0,
        }
    }

    /// FMMU `n`'s registers (all zero for `n` >= 16).
    pub fn fmmu(&self, n: u16) -> FmmuRegs {
        if n >= FMMU_COUNT {
            return FmmuRegs::default();
        }
        let base = REG_FMMU0 + 16 * n;
        let kind = self.byte(usize::from(base + 11));
        FmmuRegs {
            logical_start: self.u32_at(base),
            len: self.u16_at(base + 4),
            physical_start: self.u16_at(base + 8),
            read: kind & 1 != 0,
            write: kind & 2 != 0,
            enabled: self.byte(usize::from(base + 12)) & 1 != 0,
        }
    }

    /// Which sync manager areas the master wrote since the last call (bit n = SM n), cleared.
    pub fn take_sm_written(&mut self) -> u16 {
        core::mem::take(&mut self.sm_written)
    }

    /// Device side: copies the image at `addr..` into `out` (zeros beyond the image).
    pub fn pdi_read(&self, addr: u16, out: &mut [u8]) {
        self.read_into(usize::from(addr), out, false);
    }

    /// Device side: writes `data` at `addr..`, whoever owns it (beyond the image: dropped).
    pub fn pdi_write(&mut self, addr: u16, data: &[u8]) {
        let a = usize::from(addr);
        let end = (a + data.len()).min(MEMORY_SIZE);
        if let (Some(dst), Some(src)) = (self.mem.get_mut(a..end), data.get(..end - a)) {
            dst.copy_from_slice(src);
        }
    }

    /// Device side: takes the request in the write mailbox `sm` (SM0) if it is full: copies its
    /// area into `out` (up to `out.len()` bytes), clears full and returns the bytes copied
    /// (`docs/protocols/ethercat.md` §3.5).
    pub fn mailbox_receive(&mut self, sm: u16, out: &mut [u8]) -> Option<usize> {
        let regs = self.sm(sm);
        if !regs.enabled || !regs.is_mailbox() || regs.status & SM_STATUS_FULL == 0 {
            return None;
        }
        let n = usize::from(regs.len).min(out.len());
        let dst = out.get_mut(..n)?;
        self.read_into(usize::from(regs.start), dst, false);
        self.set_sm_status(sm, regs.status & !SM_STATUS_FULL);
        Some(n)
    }

    /// Device side: puts `data` into the read mailbox `sm` (SM1), zero-padded to its length,
    /// and sets full; `false` (nothing written) while it is still full or not configured.
    pub fn mailbox_send(&mut self, sm: u16, data: &[u8]) -> bool {
        let regs = self.sm(sm);
        if !regs.enabled || !regs.is_mailbox() || regs.status & SM_STATUS_FULL != 0 {
            return false;
        }
        let start = usize::from(regs.start);
        let len = usize::from(regs.len);
        for i in 0..len {
            let v = data.get(i).copied().unwrap_or(0);
            if let Some(b) = self.mem.get_mut(start + i) {
                *b = v;
            }
        }
        self.set_sm_status(sm, regs.status | SM_STATUS_FULL);
        true
    }

    /// Whether the read mailbox `sm` holds a response the master has not read yet.
    pub fn mailbox_full(&self, sm: u16) -> bool {
        self.sm(sm).status & SM_STATUS_FULL != 0
    }

    fn set_sm_status(&mut self, sm: u16, status: u8) {
        if sm < SM_COUNT {
            self.set_u8(REG_SM0 + 8 * sm + 5, status);
        }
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
        self.pdi_write(addr, &v.to_le_bytes());
    }

    fn set_u32(&mut self, addr: u16, v: u32) {
        self.pdi_write(addr, &v.to_le_bytes());
    }

    fn set_u64(&mut self, addr: u16, v: u64) {
        self.pdi_write(addr, &v.to_le_bytes());
    }

    fn eeprom_word(&self, word: u32) -> u16 {
        usize::try_from(word)
            .ok()
            .and_then(|w| self.eeprom.get(w).copied())
            .unwrap_or(0xFFFF)
    }

    /// Whether the master may write byte `a` (see the module docs).
    fn master_writable(&self, a: usize) -> bool {
        let register_owned = matches!(
            a,
            0x0000..=0x000F
                | 0x0110..=0x0111
                | 0x0130..=0x0135
                | 0x0440..=0x0441
                | 0x0900..=0x091F
        );
        // SM status (byte 5) and PDI control (byte 7) of every SM block.
        let sm_owned = (0x0800..0x0880).contains(&a) && matches!((a - 0x0800) % 8, 5 | 7);
        if register_owned || sm_owned {
            return false;
        }
        if a < 0x1000 {
            return true;
        }
        // A full write mailbox is locked; an area the master only reads is not writable.
        (0..SM_COUNT).all(|n| {
            let sm = self.sm(n);
            !sm.covers(a)
                || (sm.master_writes() && !(sm.is_mailbox() && sm.status & SM_STATUS_FULL != 0))
        })
    }

    /// The system time (0x0910): local time plus the offset 0x0920 (two's complement).
    fn system_time(&self) -> u64 {
        self.local_ns.wrapping_add(self.u64_at(REG_DC_OFFSET))
    }

    /// Refreshes the live DC registers a read at `addr..addr+len` would see.
    fn before_read(&mut self, addr: usize, len: usize) {
        let r = usize::from(REG_DC_SYSTEM_TIME);
        if self.has_dc() && addr < r + 8 && r < addr + len {
            let t = self.system_time();
            self.set_u64(REG_DC_SYSTEM_TIME, t);
        }
    }

    /// Read side effects: reading the last byte of a full read mailbox empties it (2.6).
    fn after_read(&mut self, addr: usize, len: usize) {
        for n in 0..SM_COUNT {
            let sm = self.sm(n);
            if sm.is_mailbox()
                && sm.master_reads()
                && sm.status & SM_STATUS_FULL != 0
                && sm
                    .last_byte()
                    .is_some_and(|last| addr <= last && last < addr + len)
            {
                self.set_sm_status(n, sm.status & !SM_STATUS_FULL);
            }
        }
    }

    /// Copies memory at `addr..` into `data`, ORing when `or` (BRD).
    fn read_into(&self, addr: usize, data: &mut [u8], or: bool) {
        for (i, d) in data.iter_mut().enumerate() {
            let v = self.byte(addr + i);
            *d = if or { *d | v } else { v };
        }
    }

    /// A master read: live registers refreshed, data copied, read side effects run.
    fn master_read(&mut self, addr: usize, data: &mut [u8], or: bool) {
        self.before_read(addr, data.len());
        self.read_into(addr, data, or);
        self.after_read(addr, data.len());
    }

    /// Writes `data` to memory at `addr..`, skipping device-owned bytes, then runs side effects.
    fn write_from(&mut self, addr: usize, data: &[u8]) {
        let full_before = self.full_write_mailboxes();
        let sm_before = self.sm_block();
        for (i, d) in data.iter().enumerate() {
            let a = addr + i;
            if self.master_writable(a)
                && let Some(b) = self.mem.get_mut(a)
            {
                *b = *d;
            }
        }
        self.after_write(addr, data, full_before, &sm_before);
    }

    /// Read and write in one pass: `data` gets the old contents, memory the new ones.
    fn swap(&mut self, addr: usize, data: &mut [u8]) {
        self.before_read(addr, data.len());
        let full_before = self.full_write_mailboxes();
        let sm_before = self.sm_block();
        for (i, d) in data.iter_mut().enumerate() {
            let a = addr + i;
            let old = self.byte(a);
            if self.master_writable(a)
                && let Some(b) = self.mem.get_mut(a)
            {
                *b = *d;
            }
            *d = old;
        }
        self.after_read(addr, data.len());
        // The written values are gone from `data` (it holds the old ones now); the side effects
        // that need values read them back from memory.
        self.after_write_regs(addr, data.len(), &sm_before);
        self.after_write_areas(addr, data.len(), full_before);
    }

    /// The sync-manager register blocks as they are, to tell a reconfiguration from a repeat
    /// request after a write.
    fn sm_block(&self) -> [u8; REG_SM_END - REG_SM0 as usize] {
        let mut block = [0u8; REG_SM_END - REG_SM0 as usize];
        self.read_into(usize::from(REG_SM0), &mut block, false);
        block
    }

    /// Bit n set for each write mailbox SM n that is full (locked) right now.
    fn full_write_mailboxes(&self) -> u16 {
        (0..SM_COUNT).fold(0u16, |acc, n| {
            let sm = self.sm(n);
            if sm.enabled
                && sm.is_mailbox()
                && sm.master_writes()
                && sm.status & SM_STATUS_FULL != 0
            {
                acc | (1 << n)
            } else {
                acc
            }
        })
    }

    fn after_write(&mut self, addr: usize, data: &[u8], full_before: u16, sm_before: &[u8]) {
        let len = data.len();
        self.dc_time_write(addr, data);
        self.after_write_regs(addr, len, sm_before);
        self.after_write_areas(addr, len, full_before);
    }

    /// Register side effects of a master write at `addr..addr+len`.
    fn after_write_regs(&mut self, addr: usize, len: usize, sm_before: &[u8]) {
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
        if self.has_dc() && (0..4).any(|k| touches(REG_DC_PORT0 + k)) {
            self.dc_latch();
        }
        let mut watchdog_changed = false;
        for n in 0..SM_COUNT {
            let base = usize::from(REG_SM0 + 8 * n);
            if addr < base + 8 && base < addr + len {
                watchdog_changed |= self.sm_written_regs(n, sm_before);
            }
        }
        if touches(REG_WD_COUNTER_PD) {
            self.set_u8(REG_WD_COUNTER_PD, 0);
        }
        // A new watchdog configuration starts it afresh.
        watchdog_changed |= [REG_WD_DIVIDER, REG_WD_TIME_PD]
            .iter()
            .any(|&reg| touches(reg) || touches(reg + 1));
        if watchdog_changed {
            self.trigger_watchdog();
        }
    }

    /// A master write reached SM `n`'s registers (`docs/protocols/ethercat.md` §3.5, §3.9): a
    /// new start, length, control byte or enable bit starts the SM afresh, empty; a toggled
    /// repeat request (activate bit 1) alone posts the read mailbox's last content again (it is
    /// still in the area: only the device writes there) and acknowledges in PDI control bit 1.
    /// A write that changes nothing leaves the mailbox alone. Returns whether the SM was
    /// reconfigured.
    fn sm_written_regs(&mut self, n: u16, sm_before: &[u8]) -> bool {
        let off = usize::from(8 * n);
        let base = usize::from(REG_SM0) + off;
        let (Some(old), Some(now)) = (
            sm_before.get(off..off + 8),
            self.mem.get(base..base + 8).map(|b| {
                let mut a = [0u8; 8];
                a.copy_from_slice(b);
                a
            }),
        ) else {
            return false;
        };
        let (old_activate, new_activate) = (old.get(6).copied(), now.get(6).copied());
        let reconfigured = old.get(..5) != now.get(..5)
            || old_activate.map(|a| a & 1) != new_activate.map(|a| a & 1);
        let pdi = REG_SM0 + 8 * n + 7;
        let request = new_activate.unwrap_or(0) & SM_ACTIVATE_REPEAT;
        if reconfigured {
            self.set_sm_status(n, 0);
            // A fresh SM has no repeat pending: the acknowledge matches the request.
            let pdi_control = self.byte(usize::from(pdi)) & !SM_PDI_REPEAT_ACK;
            self.set_u8(pdi, pdi_control | request);
            return true;
        }
        let toggled = (old_activate.unwrap_or(0) ^ new_activate.unwrap_or(0)) & SM_ACTIVATE_REPEAT;
        if toggled != 0 {
            let sm = self.sm(n);
            if sm.enabled && sm.is_mailbox() && sm.master_reads() {
                self.set_sm_status(n, sm.status | SM_STATUS_FULL);
                self.repeats += 1;
            }
            let pdi_control = self.byte(usize::from(pdi)) & !SM_PDI_REPEAT_ACK;
            self.set_u8(pdi, pdi_control | request);
        }
        false
    }

    /// Sync-manager area side effects: written flags, and a write mailbox becomes full when its
    /// last byte is written (`docs/protocols/ethercat.md` §3.5).
    fn after_write_areas(&mut self, addr: usize, len: usize, full_before: u16) {
        if addr + len <= 0x1000 {
            return;
        }
        for n in 0..SM_COUNT {
            let sm = self.sm(n);
            let Some(last) = sm.last_byte() else { continue };
            let start = usize::from(sm.start);
            if addr > last || start >= addr + len || !sm.master_writes() {
                continue;
            }
            if full_before & (1 << n) != 0 {
                // Locked: the write was dropped.
                continue;
            }
            self.sm_written |= 1 << n;
            if sm.control & SM_CONTROL_WATCHDOG != 0 {
                self.trigger_watchdog();
            }
            if sm.is_mailbox() && addr <= last && last < addr + len {
                self.set_sm_status(n, sm.status | SM_STATUS_FULL);
            }
        }
    }

    /// DC latch on a write to 0x0900 (`docs/protocols/ethercat.md` §2.4): port receive times and the
    /// processing-unit receive time from the local time plus the port delays.
    fn dc_latch(&mut self) {
        let (d0, d1) = self.port_delays;
        let t0 = self.local_ns.wrapping_add(u64::from(d0));
        self.set_u32(REG_DC_PORT0, t0 as u32);
        let t1 = d1.map_or(0, |d| self.local_ns.wrapping_add(u64::from(d)) as u32);
        self.set_u32(REG_DC_PORT0 + 4, t1);
        self.set_u32(REG_DC_PORT0 + 8, 0);
        self.set_u32(REG_DC_PORT0 + 12, 0);
        self.set_u64(REG_DC_RECEIVE_TIME, t0);
    }

    /// A master write of the whole system time (FRMW from the reference): store the difference
    /// to the local system time in 0x092C.
    fn dc_time_write(&mut self, addr: usize, data: &[u8]) {
        let r = usize::from(REG_DC_SYSTEM_TIME);
        if !self.has_dc() || addr > r || addr + data.len() < r + 8 {
            return;
        }
        let Some(bytes) = data.get(r - addr..r - addr + 8) else {
            return;
        };
        let mut raw = [0u8; 8];
        raw.copy_from_slice(bytes);
        let received = u64::from_le_bytes(raw);
        let local = self.system_time();
        let (mag, ahead) = if local >= received {
            (local - received, true)
        } else {
            (received - local, false)
        };
        let mag = u32::try_from(mag.min(0x7FFF_FFFF)).unwrap_or(0x7FFF_FFFF);
        self.set_u32(REG_DC_DIFF, mag | if ahead { 1 << 31 } else { 0 });
    }

    /// AL control -> AL status (`docs/protocols/ethercat.md` §3.3, §3.6). Valid transitions: INIT <->
    /// PRE-OP <-> SAFE-OP <-> OP and any state back down; others set the error bit and code
    /// 0x0011. With [`AlChecks`], PRE-OP needs the mailbox SMs and SAFE-OP the process-data SMs
    /// and FMMUs of the current mapping (codes 0x0016, 0x001D, 0x001E), and OP running SYNC0
    /// where the checks ask for it (0x0030). BOOT is refused with 0x0013 (no bootstrap
    /// mailbox), a state that does not exist with 0x0012. While the error bit is set, only a
    /// request carrying the error ack (bit 4), or one for INIT, changes state.
    fn al_request(&mut self) {
        let control = self.u16_at(REG_AL_CONTROL);
        let requested = control & 0x000F;
        let ack = control & AL_ERROR != 0;
        let status = self.al_status();
        let current = status & 0x000F;
        let in_error = status & AL_ERROR != 0;
        // INIT needs no acknowledge: it is the way out of any error (ETG.1000.6, AL control).
        if in_error && !ack && requested != 1 {
            return;
        }
        let verdict = match requested {
            1 | 2 | 4 | 8 => self.transition_check(current, requested),
            // No bootstrap mailbox (SII words 0x0014..0x0017) in any emulated device.
            3 => Err(AL_CODE_NO_BOOTSTRAP),
            _ => Err(AL_CODE_UNKNOWN_STATE),
        };
        match verdict {
            Ok(()) => {
                self.set_u16(REG_AL_STATUS, requested);
                self.set_u16(REG_AL_STATUS_CODE, 0);
            }
            Err(code) => {
                self.al_refusals += 1;
                self.set_u16(REG_AL_STATUS, current | AL_ERROR);
                self.set_u16(REG_AL_STATUS_CODE, code);
            }
        }
    }

    fn transition_check(&self, current: u16, requested: u16) -> Result<(), u16> {
        let going_up = requested > current;
        let valid = requested == current
            || !going_up
            || matches!((current, requested), (1, 2) | (2, 4) | (4, 8));
        if !valid {
            return Err(AL_CODE_INVALID_STATE);
        }
        let Some(checks) = self.al_checks else {
            return Ok(());
        };
        if requested >= 2 && current < 2 {
            let ok = |n: u16, (start, len): (u16, u16), writes: bool| {
                let sm = self.sm(n);
                sm.enabled
                    && sm.is_mailbox()
                    && sm.start == start
                    && sm.len == len
                    && if writes {
                        sm.master_writes()
                    } else {
                        sm.master_reads()
                    }
            };
            if !ok(0, checks.mailbox_out, true) || !ok(1, checks.mailbox_in, false) {
                return Err(AL_CODE_INVALID_MAILBOX);
            }
        }
        if requested >= 4 && current < 4 {
            if !self.pd_ok(2, checks.outputs, true) {
                return Err(AL_CODE_INVALID_OUTPUTS);
            }
            if !self.pd_ok(3, checks.inputs, false) {
                return Err(AL_CODE_INVALID_INPUTS);
            }
        }
        if requested == 8 && current < 8 && checks.sync0_required && !self.sync0_active() {
            return Err(AL_CODE_INVALID_DC_SYNC);
        }
        Ok(())
    }

    /// Whether SM `n` and an FMMU serve `len` bytes at `start` in the right direction (2.7).
    fn pd_ok(&self, n: u16, (start, len): (u16, u16), outputs: bool) -> bool {
        let sm = self.sm(n);
        if len == 0 {
            return !sm.enabled || sm.len == 0;
        }
        let direction = if outputs {
            sm.master_writes()
        } else {
            sm.master_reads()
        };
        let sm_ok =
            sm.enabled && !sm.is_mailbox() && direction && sm.start == start && sm.len == len;
        let fmmu_ok = (0..FMMU_COUNT).any(|k| {
            let f = self.fmmu(k);
            f.enabled
                && f.physical_start == start
                && f.len == len
                && if outputs { f.write } else { f.read }
        });
        sm_ok && fmmu_ok
    }

    /// A master write of SII control (ETG.1000.4 Table 46, `docs/protocols/ethercat.md` §3.3,
    /// §3.9): one command of read (4 words from the word address into 0x0508), write (the word
    /// at 0x0508 into the image at the word address, only with the write enable bit in the same
    /// write, else the write-enable error) or reload (the configuration area: the alias of word
    /// 4 into 0x0012 when the checksum of word 7 holds, else the checksum error). More than one
    /// command, or an address past the EEPROM, is a command error. The write enable clears
    /// itself; the error bits stay until the next write of the register. The emulated EEPROM is
    /// never busy.
    fn sii_command(&mut self) {
        let control = self.u16_at(REG_SII_CONTROL);
        let command = control & (SII_READ | SII_WRITE | SII_RELOAD);
        let word = self.u32_at(REG_SII_ADDRESS);
        let error = match command {
            0 => 0,
            SII_READ => {
                for k in 0..4u16 {
                    let w = self.eeprom_word(word.wrapping_add(u32::from(k)));
                    self.set_u16(REG_SII_DATA + 2 * k, w);
                }
                0
            }
            SII_WRITE if control & SII_WRITE_ENABLE == 0 => {
                self.sii_write_refusals += 1;
                SII_WRITE_ENABLE_ERROR
            }
            SII_WRITE => {
                let value = self.u16_at(REG_SII_DATA);
                if self.eeprom_store(word, value) {
                    0
                } else {
                    SII_COMMAND_ERROR
                }
            }
            SII_RELOAD => {
                if self.load_config_area() {
                    0
                } else {
                    SII_CHECKSUM_ERROR
                }
            }
            _ => SII_COMMAND_ERROR,
        };
        self.set_u16(REG_SII_CONTROL, SII_READ_8 | error);
    }

    /// Stores `value` at EEPROM word `word`: within the size word 0x003E gives (kbit - 1), or
    /// the image's length where that word is blank; a blank EEPROM grows with 0xFFFF words up
    /// to it. `false` past the end.
    fn eeprom_store(&mut self, word: u32, value: u16) -> bool {
        let size_word = self.eeprom_word(0x003E);
        let capacity = if size_word == 0xFFFF {
            self.eeprom.len()
        } else {
            (usize::from(size_word) + 1) * 1024 / 16
        };
        let Ok(w) = usize::try_from(word) else {
            return false;
        };
        if w >= capacity.max(self.eeprom.len()) {
            return false;
        }
        if self.eeprom.len() <= w {
            self.eeprom.resize(w + 1, 0xFFFF);
        }
        if let Some(slot) = self.eeprom.get_mut(w) {
            *slot = value;
        }
        true
    }

    /// Loads the ESC configuration area as a reload does: the alias (word 4) into 0x0012 when
    /// the CRC of words 0..6 matches word 7 (`docs/protocols/ethercat.md` §3.4). `false` (0x0012
    /// kept) on a checksum mismatch.
    fn load_config_area(&mut self) -> bool {
        let mut head = [0u8; 14];
        for (k, pair) in head.chunks_exact_mut(2).enumerate() {
            pair.copy_from_slice(&self.eeprom_word(k as u32).to_le_bytes());
        }
        if u16::from(crate::sii::crc8(&head)) != self.eeprom_word(7) & 0x00FF {
            return false;
        }
        let alias = self.eeprom_word(4);
        self.set_u16(REG_ALIAS, alias);
        true
    }

    /// Applies every PDU of `frame` as this device would, in place (`docs/protocols/ethercat.md` §3.1).
    /// A malformed frame is left untouched.
    pub fn process(&mut self, frame: &mut [u8]) -> Result<(), FrameError> {
        let mut f = EcatFrame::parse(frame)?;
        for mut pdu in f.pdus() {
            self.process_pdu(&mut pdu);
        }
        Ok(())
    }

    /// Applies one PDU as this device would (`docs/protocols/ethercat.md` §3.1): addressing, data and
    /// working counter. Returns whether the PDU addressed this device.
    pub fn process_pdu(&mut self, pdu: &mut PduMut<'_>) -> bool {
        let Some(cmd) = pdu.command() else {
            return false;
        };
        let adp = pdu.adp();
        let ado = usize::from(pdu.ado());
        let station = self.station_address();
        let wkc = pdu.wkc();
        match cmd {
            Command::Nop => false,
            Command::Aprd | Command::Apwr | Command::Aprw | Command::Armw => {
                pdu.set_adp(adp.wrapping_add(1));
                self.physical(cmd, adp == 0, ado, pdu, wkc)
            }
            Command::Fprd | Command::Fpwr | Command::Fprw | Command::Frmw => {
                self.physical(cmd, adp == station, ado, pdu, wkc)
            }
            Command::Brd | Command::Bwr | Command::Brw => {
                pdu.set_adp(adp.wrapping_add(1));
                self.physical(cmd, true, ado, pdu, wkc)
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
    ) -> bool {
        if addressed && self.mailbox_refuses(cmd, ado, pdu.len()) {
            self.mailbox_refusals += 1;
            return false;
        }
        let inc = match cmd {
            // Read-multiple-write: the addressed device reads, every other one writes.
            Command::Armw | Command::Frmw => {
                if addressed {
                    self.master_read(ado, pdu.data_mut(), false);
                } else {
                    self.write_from(ado, pdu.data());
                }
                1
            }
            _ if !addressed => 0,
            Command::Aprd | Command::Fprd => {
                self.master_read(ado, pdu.data_mut(), false);
                1
            }
            Command::Brd => {
                self.master_read(ado, pdu.data_mut(), true);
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
            // `docs/protocols/ethercat.md` §3.1: "+1 each" for the broadcast commands.
            Command::Brw => {
                self.swap(ado, pdu.data_mut());
                1
            }
            _ => 0,
        };
        pdu.set_wkc(wkc.wrapping_add(inc));
        inc > 0
    }

    /// Whether a mailbox refuses this access (ETG.1000.4, the sync manager's mailbox mode): a
    /// read reaching an empty read mailbox, or a write reaching a full write mailbox, is not
    /// executed and leaves the working counter as it was, so that the master tells "nothing
    /// there yet" from a reply.
    fn mailbox_refuses(&self, cmd: Command, ado: usize, len: usize) -> bool {
        let (reads, writes) = match cmd {
            Command::Aprd | Command::Fprd | Command::Brd => (true, false),
            Command::Apwr | Command::Fpwr | Command::Bwr => (false, true),
            Command::Aprw | Command::Fprw | Command::Brw => (true, true),
            _ => (false, false),
        };
        if ado + len <= 0x1000 || len == 0 {
            return false;
        }
        (0..SM_COUNT).any(|n| {
            let sm = self.sm(n);
            let Some(last) = sm.last_byte() else {
                return false;
            };
            let overlaps = ado <= last && usize::from(sm.start) < ado + len;
            let full = sm.status & SM_STATUS_FULL != 0;
            overlaps
                && sm.is_mailbox()
                && ((reads && sm.master_reads() && !full) || (writes && sm.master_writes() && full))
        })
    }

    /// LRD/LWR/LRW through the enabled FMMUs (`docs/protocols/ethercat.md` §3.6), byte granular: writes
    /// first (datagram -> RAM, write bit), then reads (RAM -> datagram, read bit).
    fn logical(&mut self, cmd: Command, pdu: &mut PduMut<'_>, wkc: u16) -> bool {
        let laddr = u64::from(pdu.logical());
        let len = pdu.len() as u64;
        let mut read_hit = false;
        let mut write_hit = false;
        for pass_write in [true, false] {
            for n in 0..FMMU_COUNT {
                let f = self.fmmu(n);
                let want = if pass_write { f.write } else { f.read };
                if !f.enabled || !want {
                    continue;
                }
                let lstart = u64::from(f.logical_start);
                let lo = lstart.max(laddr);
                let hi = (lstart + u64::from(f.len)).min(laddr + len);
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
                let p0 = (u64::from(f.physical_start) + (lo - lstart)) as usize;
                let n_bytes = (hi - lo) as usize;
                let Some(chunk) = pdu.data_mut().get_mut(d0..d0 + n_bytes) else {
                    continue;
                };
                if pass_write {
                    write_hit = true;
                    self.write_from(p0, chunk);
                } else {
                    read_hit = true;
                    self.master_read(p0, chunk, false);
                }
            }
        }
        let inc = match cmd {
            Command::Lrw => u16::from(read_hit) + 2 * u16::from(write_hit),
            Command::Lrd => u16::from(read_hit),
            _ => u16::from(write_hit),
        };
        pdu.set_wkc(wkc.wrapping_add(inc));
        inc > 0
    }
}

/// Passes `frame` through `devices` in line order, then ORs 0x02 into the source MAC's first
/// byte, as a real ESC does on port 0 (`docs/protocols/ethercat.md` §3.1).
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
