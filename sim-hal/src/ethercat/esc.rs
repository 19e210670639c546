//! One emulated EtherCAT slave controller (ESC): its register file and process RAM, the SII
//! EEPROM interface, the AL state machine, the FMMUs and the process-data watchdog.
//!
//! What is emulated is what a master touches while it configures and cycles a slave (docs/design.md
//! section 7): plain memory for every register it writes (station address, FMMUs, sync
//! managers), the read-only identity and link registers, EEPROM reads through 0x0502..0x050F
//! (8 bytes per read, never busy), AL control to AL status with the standard's transition
//! rules and status codes, FMMUs that map byte-aligned logical ranges onto the sync managers'
//! memory, for a slave with a mailbox the SM0/SM1 mailbox sync managers with CoE behind them
//! ([`super::coe`]), and for a slave with a distributed clock its DC registers and SYNC0
//! ([`super::dc`]; feature bits 2 and 3 set). Bit-granular FMMUs are not emulated.
//!
//! # Mailbox (ETG.1000.4 6.7.2)
//! SM0 is the master's write mailbox, SM1 its read mailbox, both as the master programmed
//! them (INIT to PRE-OP checks they are the SII's, else AL status code 0x0016). They act as
//! mailboxes in PRE-OP, SAFE-OP and OP while enabled; in INIT the areas are plain memory and
//! any pending mailbox is dropped. A write that covers SM0's last byte fills it (status bit
//! 3); the slave consumes it at once, answers into SM1 and sets SM1's bit 3, which frees SM0.
//! A write to a full SM0, or to SM1, is not accepted (no working counter, memory unchanged);
//! a read of an empty SM1 is not accepted either; the read that covers SM1's last byte frees
//! it, and a request that waited for SM1 to be free is answered then. Toggling SM1's repeat
//! request (0x080E bit 1) puts the last answer in SM1 again and acknowledges in 0x080F bit 1.
//! Broadcast reads (BRD) see the memory without these effects.

use super::coe::CoeSlave;
use super::dc::{self, DcClock};
use super::sii::SlaveSpec;

/// Bytes of emulated memory: registers 0x0000..0x0FFF and 4 KiB of process RAM.
pub const MEM_BYTES: usize = 0x2000;

/// Register addresses (ETG.1000.4 / the ESC datasheets).
pub mod reg {
    pub const TYPE: u16 = 0x0000;
    pub const FMMU_COUNT: u16 = 0x0004;
    pub const SM_COUNT: u16 = 0x0005;
    pub const RAM_KB: u16 = 0x0006;
    pub const PORT_DESC: u16 = 0x0007;
    pub const FEATURES: u16 = 0x0008;
    pub const STATION_ADDRESS: u16 = 0x0010;
    pub const DL_STATUS: u16 = 0x0110;
    pub const AL_CONTROL: u16 = 0x0120;
    pub const AL_STATUS: u16 = 0x0130;
    pub const AL_STATUS_CODE: u16 = 0x0134;
    pub const PDI_CONTROL: u16 = 0x0140;
    pub const WD_DIVIDER: u16 = 0x0400;
    pub const WD_TIME_PD: u16 = 0x0420;
    pub const WD_STATUS_PD: u16 = 0x0440;
    pub const EEP_CONTROL: u16 = 0x0502;
    pub const EEP_ADDRESS: u16 = 0x0504;
    pub const EEP_DATA: u16 = 0x0508;
    pub const FMMU0: u16 = 0x0600;
    pub const SM0: u16 = 0x0800;
}

/// AL states (low nibble of AL control / AL status) and the error flag.
pub mod al {
    pub const INIT: u8 = 0x01;
    pub const PRE_OP: u8 = 0x02;
    pub const BOOT: u8 = 0x03;
    pub const SAFE_OP: u8 = 0x04;
    pub const OP: u8 = 0x08;
    pub const ERROR: u8 = 0x10;
}

/// AL status codes (ETG.1000.6 table 11).
pub mod al_code {
    pub const INVALID_STATE_CHANGE: u16 = 0x0011;
    pub const INVALID_MAILBOX_CONFIG: u16 = 0x0016;
    pub const UNKNOWN_STATE: u16 = 0x0012;
    pub const BOOTSTRAP_NOT_SUPPORTED: u16 = 0x0013;
    pub const SM_WATCHDOG: u16 = 0x001B;
    pub const INVALID_OUTPUT_CONFIG: u16 = 0x001D;
    pub const INVALID_INPUT_CONFIG: u16 = 0x001E;
    pub const INVALID_DC_SYNC_CONFIG: u16 = 0x0030;
}

const EEP_CMD_MASK: u16 = 0x0700;
const EEP_CMD_READ: u16 = 0x0100;
/// EEPROM status: reads give 8 bytes.
const EEP_READ_8: u16 = 0x0040;
/// EEPROM status: command error.
const EEP_ERR_CMD: u16 = 0x2000;

/// Which process-data areas a logical command touched in one slave.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Touched {
    pub read: bool,
    pub written: bool,
}

/// The most bytes of one mailbox the emulator handles.
const MAX_MAILBOX: usize = 512;
/// Mailbox status bit of an SM status register (0x0805 + 8n).
const SM_STATUS_FULL: u8 = 0x08;
/// Repeat request (activate register, 0x0806 + 8n) and repeat acknowledge (PDI control,
/// 0x0807 + 8n).
const SM_REPEAT: u8 = 0x02;

/// A slave's mailbox state: the CoE endpoint, the full flags and the last answer (for a
/// repeat request).
#[derive(Debug, Clone)]
struct Mailbox {
    coe: CoeSlave,
    receive_full: bool,
    send_full: bool,
    last: Box<[u8; MAX_MAILBOX]>,
    last_len: usize,
    /// Answers given, requests dropped because a mailbox was not as configured.
    answered: u64,
}

/// A mailbox sync manager's area as the master programmed it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Area {
    start: usize,
    len: usize,
}

impl Area {
    fn end(self) -> usize {
        self.start + self.len
    }
    fn overlaps(self, a: usize, b: usize) -> bool {
        a < self.end() && self.start < b
    }
    fn covers_last(self, a: usize, b: usize) -> bool {
        self.len > 0 && a < self.end() && self.end() <= b
    }
}

/// One emulated slave controller. See the module docs.
#[derive(Debug, Clone)]
pub struct Esc {
    spec: SlaveSpec,
    mem: Box<[u8]>,
    sii: Vec<u16>,
    /// Bus time of the last process-data write into the outputs' sync manager, ns.
    last_output_ns: Option<u64>,
    mailbox: Option<Mailbox>,
    /// The distributed clock, if the slave has one.
    dc: Option<DcClock>,
    /// Bus times the current frame passes port 0 and, on its way back, port 1.
    pass: (u64, u64),
    /// Whether no slave follows on the line (port 1 open).
    last: bool,
    /// The outputs as the last SYNC0 event latched them (while SYNC0 runs).
    latched: Vec<u8>,
}

impl Esc {
    /// A slave at its power-on state (INIT), `last` if no slave follows it on the line.
    pub fn new(spec: SlaveSpec, last: bool) -> Self {
        let mut esc = Self {
            spec,
            mem: vec![0u8; MEM_BYTES].into_boxed_slice(),
            sii: spec.sii_words(),
            last_output_ns: None,
            dc: None,
            pass: (0, 0),
            last,
            latched: Vec::new(),
            mailbox: spec.mailbox.map(|m| Mailbox {
                coe: CoeSlave::new(m.coe),
                receive_full: false,
                send_full: false,
                last: Box::new([0; MAX_MAILBOX]),
                last_len: 0,
                answered: 0,
            }),
        };
        esc.put_u8(reg::TYPE, 0x11);
        esc.put_u8(reg::FMMU_COUNT, 3);
        esc.put_u8(reg::SM_COUNT, 4);
        esc.put_u8(reg::RAM_KB, (MEM_BYTES / 1024 - 4) as u8);
        // Ports 0 and 1 are MII, 2 and 3 not implemented.
        esc.put_u8(reg::PORT_DESC, 0x0F);
        // DL status: PDI operational, link on port 0 (and 1 unless last); loop open with
        // communication on port 0 (and 1), closed on the others.
        let dl: u16 = if last { 0x5611 } else { 0x5A31 };
        esc.put_u16(reg::DL_STATUS, dl);
        esc.put_u8(reg::AL_STATUS, al::INIT);
        esc.put_u8(reg::PDI_CONTROL, 0x05);
        // Default SM watchdog: divider 2498 (100 us), process data 1000 (100 ms).
        esc.put_u16(reg::WD_DIVIDER, 2498);
        esc.put_u16(reg::WD_TIME_PD, 1000);
        esc.put_u16(reg::EEP_CONTROL, EEP_READ_8);
        esc.with_clock(0)
    }

    /// The slave's clock as at line position `k` (0-based): each starts at its own local
    /// time and drifts by its own rate, -30..=+30 ppm (a crystal's tolerance). No effect on a
    /// slave without DC.
    #[must_use]
    pub fn with_clock(mut self, k: usize) -> Self {
        if self.spec.dc {
            let k64 = k as u64;
            let drift_ppb = ((k % 5) as i64 - 2) * 15_000;
            self.dc = Some(DcClock::new((k64 + 1) * 1_234_567_891, drift_ppb));
            // Features: distributed clocks, 64-bit.
            self.put_u16(reg::FEATURES, 0x000C);
        }
        self
    }

    /// Sets when the current frame passes this slave (see [`super::dc`]).
    pub fn set_pass(&mut self, forward_ns: u64, back_ns: u64) {
        self.pass = (forward_ns, back_ns);
    }

    /// Bus time the last frame passed this slave (port 0), ns.
    pub fn passed_at(&self) -> u64 {
        self.pass.0
    }

    /// The distributed clock, if the slave has one.
    pub fn dc(&self) -> Option<&DcClock> {
        self.dc.as_ref()
    }

    /// The system time at bus time `t` (local time plus 0x0920), if the slave has a clock.
    pub fn system_time(&self, t: u64) -> Option<u64> {
        let c = self.dc.as_ref()?;
        Some(
            c.local(t)
                .wrapping_add(self.u64_at(dc::reg::SYSTEM_TIME_OFFSET)),
        )
    }

    /// SYNC0 at bus time `now_ns`: each event due latches the outputs' sync manager.
    pub fn dc_tick(&mut self, now_ns: u64) {
        let cycle = u64::from(self.u32_at(dc::reg::SYNC0_CYCLE));
        let Some(system) = self.system_time(now_ns) else {
            return;
        };
        let fired = self.dc.as_mut().map_or(0, |c| c.due_sync0(system, cycle));
        if fired > 0 {
            // Reuses the latch's buffer: no allocation once it has held one image.
            let mut latched = std::mem::take(&mut self.latched);
            latched.clear();
            latched.extend_from_slice(self.live_outputs().unwrap_or(&[]));
            self.latched = latched;
            let s = self.mem[usize::from(dc::reg::SYNC0_STATUS)] | 1;
            self.put_u8(dc::reg::SYNC0_STATUS, s);
        }
    }

    /// Register writes with DC side effects (see [`super::dc`]), after the memory took them.
    fn dc_write(&mut self, touches: impl Fn(u16) -> bool) {
        let Some(clock) = self.dc.as_ref() else {
            return;
        };
        let (forward, back) = self.pass;
        if touches(dc::reg::RECEIVE_TIME_PORT0) {
            let a = clock.local(forward);
            let b = if self.last { 0 } else { clock.local(back) };
            self.put_u32(dc::reg::RECEIVE_TIME_PORT0, a as u32);
            self.put_u32(dc::reg::RECEIVE_TIME_PORT0 + 4, b as u32);
            self.put_u32(dc::reg::RECEIVE_TIME_PORT0 + 8, 0);
            self.put_u32(dc::reg::RECEIVE_TIME_PORT0 + 12, 0);
            self.put_u64(dc::reg::RECEIVE_TIME_UNIT, a);
        }
        if touches(dc::reg::SYSTEM_TIME) {
            let received = self.u64_at(dc::reg::SYSTEM_TIME);
            let delay = u64::from(self.u32_at(dc::reg::SYSTEM_TIME_DELAY));
            let own = self.system_time(forward).unwrap_or(0);
            let diff = own.wrapping_sub(received.wrapping_add(delay)) as i64;
            if let Some(c) = self.dc.as_mut() {
                c.compensate(forward, diff);
            }
            self.put_u32(dc::reg::SYSTEM_TIME_DIFF, dc::diff_register(diff));
        }
        if touches(dc::reg::SPEED_COUNTER_START) {
            if let Some(c) = self.dc.as_mut() {
                c.reset_loop(forward);
            }
            self.put_u32(dc::reg::SYSTEM_TIME_DIFF, 0);
        }
        if touches(dc::reg::ACTIVATION) || touches(dc::reg::SYNC0_CYCLE) {
            let act = self.mem[usize::from(dc::reg::ACTIVATION)];
            let on = act & (dc::ACTIVATE_CYCLIC | dc::ACTIVATE_SYNC0)
                == dc::ACTIVATE_CYCLIC | dc::ACTIVATE_SYNC0
                && self.u32_at(dc::reg::SYNC0_CYCLE) > 0;
            let start = self.u64_at(dc::reg::START_TIME);
            if let Some(c) = self.dc.as_mut() {
                c.set_sync0(on.then_some(start));
            }
            if !on {
                self.latched.clear();
            }
        }
    }

    /// Whether SYNC0 is configured the way a drive in a cyclic synchronous mode needs it.
    fn sync0_configured(&self) -> bool {
        self.dc.as_ref().is_some_and(DcClock::sync0_running)
    }

    /// What this slave is.
    pub fn spec(&self) -> &SlaveSpec {
        &self.spec
    }

    /// Configured station address (0x0010).
    pub fn station_address(&self) -> u16 {
        self.u16_at(reg::STATION_ADDRESS)
    }

    /// AL status (0x0130): state and error flag.
    pub fn al_status(&self) -> u8 {
        self.mem[usize::from(reg::AL_STATUS)]
    }

    /// AL status code (0x0134).
    pub fn al_status_code(&self) -> u16 {
        self.u16_at(reg::AL_STATUS_CODE)
    }

    /// True in OP without an error: the outputs are valid.
    pub fn operational(&self) -> bool {
        self.al_status() == al::OP
    }

    /// The slave's CoE endpoint (its object dictionary), if it has a mailbox.
    pub fn coe(&self) -> Option<&CoeSlave> {
        self.mailbox.as_ref().map(|m| &m.coe)
    }

    /// The CoE endpoint, to change its dictionary (fault injection).
    pub fn coe_mut(&mut self) -> Option<&mut CoeSlave> {
        self.mailbox.as_mut().map(|m| &mut m.coe)
    }

    /// Mailbox requests answered so far.
    pub fn mailbox_answers(&self) -> u64 {
        self.mailbox.as_ref().map_or(0, |m| m.answered)
    }

    /// A master's read of `buf.len()` bytes at `addr`; beyond the memory reads give 0.
    /// Returns whether the ESC accepted it (a read of an empty read mailbox is not, and
    /// leaves `buf` as it was); see the module docs for the mailbox's side effects.
    pub fn read(&mut self, addr: u16, buf: &mut [u8]) -> bool {
        let (a, b) = (usize::from(addr), usize::from(addr) + buf.len());
        let send = self.mailbox_area(1);
        let receive = self.mailbox_area(0);
        if let (Some(sm1), Some(mb)) = (send, &self.mailbox)
            && sm1.overlaps(a, b)
            && !mb.send_full
        {
            return false;
        }
        if receive.is_some_and(|sm0| sm0.overlaps(a, b)) {
            return false;
        }
        let st = usize::from(dc::reg::SYSTEM_TIME);
        if a < st + 8
            && st < b
            && let Some(t) = self.system_time(self.pass.0)
        {
            self.put_u64(dc::reg::SYSTEM_TIME, t);
        }
        for (k, v) in buf.iter_mut().enumerate() {
            *v = self.mem.get(a + k).copied().unwrap_or(0);
        }
        let status = usize::from(dc::reg::SYNC0_STATUS);
        if (a..b).contains(&status) {
            self.mem[status] = 0;
        }
        if let (Some(sm1), Some(mb)) = (send, &mut self.mailbox)
            && sm1.covers_last(a, b)
        {
            mb.send_full = false;
            self.sync_mailbox_status();
            self.serve_mailbox();
        }
        true
    }

    /// ORs the memory at `addr` into `buf` (BRD).
    pub fn read_or(&self, addr: u16, buf: &mut [u8]) {
        for (k, b) in buf.iter_mut().enumerate() {
            *b |= self.mem.get(usize::from(addr) + k).copied().unwrap_or(0);
        }
    }

    /// A master's write of `data` at `addr`: read-only registers keep their value, then the
    /// write's side effects (AL control, EEPROM commands, mailboxes) run. Returns whether the
    /// ESC accepted it (a write to a full write mailbox or to the read mailbox is not, and
    /// changes nothing).
    pub fn write(&mut self, addr: u16, data: &[u8]) -> bool {
        let start = usize::from(addr);
        let (a, b) = (start, start + data.len());
        let receive = self.mailbox_area(0);
        if let Some(sm0) = receive
            && sm0.overlaps(a, b)
            && self.mailbox.as_ref().is_some_and(|m| m.receive_full)
        {
            return false;
        }
        if self.mailbox_area(1).is_some_and(|sm1| sm1.overlaps(a, b)) {
            return false;
        }
        let repeat_before = self.mem[usize::from(reg::SM0) + 8 + 6] & SM_REPEAT;
        for (k, &b) in data.iter().enumerate() {
            let a = start + k;
            if a < MEM_BYTES && writable(a) {
                self.mem[a] = b;
            }
        }
        let end = start + data.len();
        let touches = |r: u16| start <= usize::from(r) && usize::from(r) < end;
        self.dc_write(touches);
        if touches(reg::AL_CONTROL) {
            self.al_control(self.mem[usize::from(reg::AL_CONTROL)]);
        }
        if touches(reg::EEP_CONTROL) || touches(reg::EEP_CONTROL + 1) {
            self.eeprom_command();
        }
        if touches(reg::SM0 + 8 + 6)
            && self.mem[usize::from(reg::SM0) + 8 + 6] & SM_REPEAT != repeat_before
        {
            self.repeat_mailbox();
        }
        if let (Some(sm0), Some(mb)) = (receive, &mut self.mailbox)
            && sm0.covers_last(a, b)
        {
            mb.receive_full = true;
            self.sync_mailbox_status();
            self.serve_mailbox();
        }
        true
    }

    /// Sync manager `n`'s area if the slave has a mailbox, `n` is 0 or 1, the master enabled
    /// it in mailbox mode and the slave is in PRE-OP or above.
    fn mailbox_area(&self, n: usize) -> Option<Area> {
        self.mailbox.as_ref()?;
        let state = self.al_status() & 0x0F;
        if n > 1 || !matches!(state, al::PRE_OP | al::SAFE_OP | al::OP) {
            return None;
        }
        let at = usize::from(reg::SM0) + 8 * n;
        let start = usize::from(u16::from_le_bytes([self.mem[at], self.mem[at + 1]]));
        let len = usize::from(u16::from_le_bytes([self.mem[at + 2], self.mem[at + 3]]));
        let mailbox_mode = self.mem[at + 4] & 0x03 == 0x02;
        let enabled = self.mem[at + 6] & 1 == 1;
        (mailbox_mode && enabled && len > 0 && len <= MAX_MAILBOX && start + len <= MEM_BYTES)
            .then_some(Area { start, len })
    }

    /// Mirrors the full flags into the SM status registers (bit 3).
    fn sync_mailbox_status(&mut self) {
        let Some(mb) = &self.mailbox else {
            return;
        };
        let (r, s) = (mb.receive_full, mb.send_full);
        for (n, full) in [(0usize, r), (1, s)] {
            let at = usize::from(reg::SM0) + 8 * n + 5;
            self.mem[at] = (self.mem[at] & !SM_STATUS_FULL) | if full { SM_STATUS_FULL } else { 0 };
        }
    }

    /// The slave's side: a full write mailbox is answered into a free read mailbox.
    fn serve_mailbox(&mut self) {
        let (Some(sm0), Some(sm1)) = (self.mailbox_area(0), self.mailbox_area(1)) else {
            return;
        };
        let state = self.al_status() & 0x0F;
        let Some(mb) = &mut self.mailbox else {
            return;
        };
        if !mb.receive_full || mb.send_full {
            return;
        }
        let mut request = [0u8; MAX_MAILBOX];
        request[..sm0.len].copy_from_slice(&self.mem[sm0.start..sm0.end()]);
        mb.receive_full = false;
        let reply = &mut self.mem[sm1.start..sm1.end()];
        if mb.coe.handle(&request[..sm0.len], reply, state) {
            mb.last[..sm1.len].copy_from_slice(reply);
            mb.last_len = sm1.len;
            mb.send_full = true;
            mb.answered += 1;
        }
        self.sync_mailbox_status();
    }

    /// A repeat request: the last answer in the read mailbox again, and the acknowledge.
    fn repeat_mailbox(&mut self) {
        let ack_at = usize::from(reg::SM0) + 8 + 7;
        let request = self.mem[usize::from(reg::SM0) + 8 + 6] & SM_REPEAT;
        self.mem[ack_at] = (self.mem[ack_at] & !SM_REPEAT) | request;
        let Some(sm1) = self.mailbox_area(1) else {
            return;
        };
        let Some(mb) = &mut self.mailbox else {
            return;
        };
        if mb.last_len == sm1.len {
            self.mem[sm1.start..sm1.end()].copy_from_slice(&mb.last[..sm1.len]);
            mb.send_full = true;
        }
        self.sync_mailbox_status();
    }

    /// Drops any mailbox content (back in INIT).
    fn reset_mailbox(&mut self) {
        if let Some(mb) = &mut self.mailbox {
            mb.receive_full = false;
            mb.send_full = false;
            mb.last_len = 0;
        }
        self.sync_mailbox_status();
    }

    /// A logical command over `[logical, logical + data.len())` at bus time `now_ns`: input
    /// FMMUs copy memory into `data` (when `read`), output FMMUs copy `data` into memory (when
    /// `write`).
    pub fn logical(
        &mut self,
        logical: u32,
        data: &mut [u8],
        read: bool,
        write: bool,
        now_ns: u64,
    ) -> Touched {
        let mut t = Touched::default();
        let lo = u64::from(logical);
        let hi = lo + data.len() as u64;
        for f in 0..usize::from(self.mem[usize::from(reg::FMMU_COUNT)]) {
            let at = usize::from(reg::FMMU0) + 16 * f;
            let fm = &self.mem[at..at + 16];
            let log_start = u64::from(u32::from_le_bytes([fm[0], fm[1], fm[2], fm[3]]));
            let log_len = u64::from(u16::from_le_bytes([fm[4], fm[5]]));
            let phys = usize::from(u16::from_le_bytes([fm[8], fm[9]]));
            let kind = fm[11];
            let active = fm[12] & 1 == 1;
            let (a, b) = (lo.max(log_start), hi.min(log_start + log_len));
            if !active || a >= b {
                continue;
            }
            let n = (b - a) as usize;
            let in_frame = (a - lo) as usize;
            let in_mem = phys + (a - log_start) as usize;
            if in_mem + n > MEM_BYTES {
                continue;
            }
            match kind {
                1 if read => {
                    data[in_frame..in_frame + n].copy_from_slice(&self.mem[in_mem..in_mem + n]);
                    t.read = true;
                }
                2 if write => {
                    self.mem[in_mem..in_mem + n].copy_from_slice(&data[in_frame..in_frame + n]);
                    t.written = true;
                }
                _ => {}
            }
        }
        if t.written && self.spec.outputs.is_some() {
            self.last_output_ns = Some(now_ns);
        }
        t
    }

    /// The process-data watchdog at bus time `now_ns`: in OP with outputs, no output write for
    /// longer than 0x0420 x (0x0400 + 2) x 40 ns drops the slave to SAFE-OP with error
    /// 0x001B, as a real ESC's SM watchdog does. Returns true when it expired now.
    pub fn watchdog(&mut self, now_ns: u64) -> bool {
        if !self.operational() || self.spec.outputs.is_none() {
            return false;
        }
        let div = u64::from(self.u16_at(reg::WD_DIVIDER));
        let time = u64::from(self.u16_at(reg::WD_TIME_PD));
        if time == 0 {
            return false;
        }
        let budget_ns = time * (div + 2) * 40;
        let last = *self.last_output_ns.get_or_insert(now_ns);
        if now_ns.saturating_sub(last) <= budget_ns {
            self.put_u16(reg::WD_STATUS_PD, 1);
            return false;
        }
        self.put_u16(reg::WD_STATUS_PD, 0);
        self.fail(al::SAFE_OP, al_code::SM_WATCHDOG);
        true
    }

    /// The length the master programmed into sync manager `n`.
    fn sm_len(&self, n: usize) -> usize {
        let at = usize::from(reg::SM0) + 8 * n + 2;
        usize::from(u16::from_le_bytes([self.mem[at], self.mem[at + 1]]))
    }

    /// The outputs the device applies: while SYNC0 runs, those the last SYNC0 event latched
    /// (none before the first), else the outputs' sync manager as written.
    pub fn outputs(&self) -> Option<&[u8]> {
        if self.sync0_configured() {
            self.spec.outputs?;
            return Some(&self.latched);
        }
        self.live_outputs()
    }

    /// The bytes of the outputs' sync manager as the master programmed its length, if the
    /// slave has outputs.
    fn live_outputs(&self) -> Option<&[u8]> {
        let o = self.spec.outputs?;
        let at = usize::from(o.start);
        let len = self.spec.output_sm().map_or(0, |n| self.sm_len(n));
        self.mem.get(at..at + len)
    }

    /// Writes the device's inputs into the inputs' sync manager (the PDI side), at most its
    /// programmed length.
    pub fn set_inputs(&mut self, bytes: &[u8]) {
        if let Some(i) = self.spec.inputs {
            let at = usize::from(i.start);
            let len = self.spec.input_sm().map_or(0, |n| self.sm_len(n));
            let n = len.min(bytes.len());
            if let Some(dst) = self.mem.get_mut(at..at + n) {
                dst.copy_from_slice(&bytes[..n]);
            }
        }
    }

    /// Where a drive's CiA 402 objects sit in its process image: from the mapping the
    /// master wrote over CoE, or, without a mailbox, the SII's fixed PDOs.
    pub fn drive_codec(&self) -> Option<hal::ethercat::DriveCodec> {
        match &self.mailbox {
            Some(m) => m.coe.od().codec(),
            None => {
                let of = |p: Option<super::sii::ProcessSm>| {
                    p.map(|p| hal::canopen::od::PdoMapping::of(&p.pdo))
                        .into_iter()
                        .collect::<Vec<_>>()
                };
                hal::ethercat::DriveCodec::new(&of(self.spec.outputs), &of(self.spec.inputs)).ok()
            }
        }
    }

    fn al_control(&mut self, ctrl: u8) {
        let requested = ctrl & 0x0F;
        let ack = ctrl & al::ERROR != 0;
        let status = self.al_status();
        let current = status & 0x0F;
        if status & al::ERROR != 0 {
            if !ack {
                return;
            }
            self.put_u8(reg::AL_STATUS, current);
            self.put_u16(reg::AL_STATUS_CODE, 0);
        }
        match requested {
            al::INIT | al::PRE_OP | al::SAFE_OP | al::OP => {}
            al::BOOT => return self.fail(current, al_code::BOOTSTRAP_NOT_SUPPORTED),
            _ => return self.fail(current, al_code::UNKNOWN_STATE),
        }
        if requested == current {
            return;
        }
        let up = match (current, requested) {
            (al::INIT, al::PRE_OP) | (al::PRE_OP, al::SAFE_OP) | (al::SAFE_OP, al::OP) => true,
            (_, r) if r < current => false,
            _ => return self.fail(current, al_code::INVALID_STATE_CHANGE),
        };
        if up && requested == al::PRE_OP && !self.mailbox_configured() {
            return self.fail(current, al_code::INVALID_MAILBOX_CONFIG);
        }
        if up
            && requested == al::SAFE_OP
            && let Some(code) = self.sm_mismatch()
        {
            return self.fail(current, code);
        }
        if up && requested == al::SAFE_OP && self.spec.sync0_required && !self.sync0_configured() {
            return self.fail(current, al_code::INVALID_DC_SYNC_CONFIG);
        }
        if requested == al::INIT {
            self.put_u8(reg::AL_STATUS, al::INIT);
            self.reset_mailbox();
        }
        if requested == al::OP {
            self.last_output_ns = None;
        }
        self.put_u8(reg::AL_STATUS, requested);
        self.put_u16(reg::AL_STATUS_CODE, 0);
    }

    /// Whether SM0 and SM1 are the SII's mailboxes, enabled, in mailbox mode (always true
    /// for a slave without a mailbox).
    fn mailbox_configured(&self) -> bool {
        let Some(m) = self.spec.mailbox else {
            return true;
        };
        [(0usize, m.receive), (1, m.send)]
            .iter()
            .all(|&(n, (start, len))| {
                let at = usize::from(reg::SM0) + 8 * n;
                u16::from_le_bytes([self.mem[at], self.mem[at + 1]]) == start
                    && u16::from_le_bytes([self.mem[at + 2], self.mem[at + 3]]) == len
                    && self.mem[at + 4] & 0x03 == 0x02
                    && self.mem[at + 6] & 1 == 1
            })
    }

    /// The AL status code if the master's sync manager set-up differs from the SII's (with
    /// CoE: the start from the SII, the length the assigned PDOs' bytes).
    fn sm_mismatch(&self) -> Option<u16> {
        let coe = self.mailbox.as_ref().map(|m| m.coe.od());
        let check = |sm: Option<usize>, p: Option<super::sii::ProcessSm>, kind| {
            let (Some(n), Some(p)) = (sm, p) else {
                return true;
            };
            let at = usize::from(reg::SM0) + 8 * n;
            let start = u16::from_le_bytes([self.mem[at], self.mem[at + 1]]);
            let len = u16::from_le_bytes([self.mem[at + 2], self.mem[at + 3]]);
            let enabled = self.mem[at + 6] & 1 == 1;
            let length = match coe {
                Some(od) => {
                    od.codec().is_some() && u32::from(len) == od.process_bits(kind).div_ceil(8)
                }
                None => len == p.bytes(),
            };
            start == p.start && enabled && length
        };
        use hal::canopen::od::PdoKind;
        if !check(self.spec.output_sm(), self.spec.outputs, PdoKind::Rx) {
            return Some(al_code::INVALID_OUTPUT_CONFIG);
        }
        if !check(self.spec.input_sm(), self.spec.inputs, PdoKind::Tx) {
            return Some(al_code::INVALID_INPUT_CONFIG);
        }
        None
    }

    fn fail(&mut self, state: u8, code: u16) {
        self.put_u8(reg::AL_STATUS, state | al::ERROR);
        self.put_u16(reg::AL_STATUS_CODE, code);
    }

    fn eeprom_command(&mut self) {
        let ctl = self.u16_at(reg::EEP_CONTROL);
        let status = match ctl & EEP_CMD_MASK {
            0 => EEP_READ_8,
            EEP_CMD_READ => {
                let word = self.u16_at(reg::EEP_ADDRESS) as usize;
                for k in 0..4 {
                    let w = self.sii.get(word + k).copied().unwrap_or(0xFFFF);
                    self.put_u16(reg::EEP_DATA + 2 * k as u16, w);
                }
                EEP_READ_8
            }
            // Writes and reloads are refused: the emulated EEPROM is read-only.
            _ => EEP_READ_8 | EEP_ERR_CMD,
        };
        self.put_u16(reg::EEP_CONTROL, status);
    }

    fn u16_at(&self, r: u16) -> u16 {
        let a = usize::from(r);
        u16::from_le_bytes([self.mem[a], self.mem[a + 1]])
    }

    fn put_u8(&mut self, r: u16, v: u8) {
        self.mem[usize::from(r)] = v;
    }

    fn put_u16(&mut self, r: u16, v: u16) {
        let a = usize::from(r);
        self.mem[a..a + 2].copy_from_slice(&v.to_le_bytes());
    }

    fn u32_at(&self, r: u16) -> u32 {
        let a = usize::from(r);
        u32::from_le_bytes([
            self.mem[a],
            self.mem[a + 1],
            self.mem[a + 2],
            self.mem[a + 3],
        ])
    }

    fn put_u32(&mut self, r: u16, v: u32) {
        let a = usize::from(r);
        self.mem[a..a + 4].copy_from_slice(&v.to_le_bytes());
    }

    fn u64_at(&self, r: u16) -> u64 {
        let a = usize::from(r);
        let mut b = [0u8; 8];
        b.copy_from_slice(&self.mem[a..a + 8]);
        u64::from_le_bytes(b)
    }

    fn put_u64(&mut self, r: u16, v: u64) {
        let a = usize::from(r);
        self.mem[a..a + 8].copy_from_slice(&v.to_le_bytes());
    }
}

/// Whether a master may write the byte at `a`: not the identity registers, DL status, AL
/// status and code, or the watchdog status.
/// Neither may it write a sync manager's status (0x0805 + 8n) or PDI control (0x0807 + 8n).
/// Nor the distributed clock's latched receive times, its processing unit's receive time,
/// the system time difference or the SYNC0 status ([`super::dc`]).
fn writable(a: usize) -> bool {
    let sm_ro = (0x0800..0x0880).contains(&a) && matches!(a % 8, 5 | 7);
    !sm_ro
        && !matches!(
            a,
            0x0000..=0x000F
                | 0x0110..=0x0111
                | 0x0130..=0x0135
                | 0x0440..=0x0441
                | 0x0900..=0x090F
                | 0x0918..=0x091F
                | 0x092C..=0x092F
                | 0x098E
        )
}

#[cfg(test)]
mod tests {
    use super::*;
    use hal::ethercat::SlaveIdentity;

    fn drive() -> Esc {
        Esc::new(
            crate::ethercat::drive_spec_with(crate::ethercat::DriveDefaults::HalLayout),
            true,
        )
    }

    /// SM0/SM1 as the drive's SII mailboxes, as SOEM writes them (one datagram, INIT).
    fn program_mailbox(e: &mut Esc) {
        assert!(e.write(
            reg::SM0,
            &[
                0x00, 0x18, 128, 0, 0x26, 0, 1, 0, 0x80, 0x18, 128, 0, 0x22, 0, 1, 0
            ]
        ));
    }

    fn program_sms(e: &mut Esc) {
        e.write(reg::SM0 + 16, &[0x00, 0x10, 8, 0, 0x64, 0, 1, 0]);
        e.write(reg::SM0 + 24, &[0x00, 0x11, 14, 0, 0x20, 0, 1, 0]);
    }

    fn sm_status(e: &mut Esc, n: u16) -> u8 {
        let mut b = [0u8];
        assert!(e.read(reg::SM0 + 8 * n + 5, &mut b));
        b[0]
    }

    #[test]
    fn the_mailbox_fills_answers_and_frees_as_etg_1000_4_has_it() {
        use hal::ethercat::coe::{self, CoeService};
        let mut e = drive();
        program_mailbox(&mut e);
        let mut req = [0u8; 128];
        coe::encode(
            &mut req,
            1,
            CoeService::SdoRequest,
            &[0x40, 0x18, 0x10, 0x02, 0, 0, 0, 0],
        )
        .expect("fits");
        // In INIT the areas are plain memory: nothing is answered.
        assert!(e.write(0x1800, &req));
        assert_eq!(sm_status(&mut e, 1) & SM_STATUS_FULL, 0);
        e.write(reg::AL_CONTROL, &[al::PRE_OP, 0]);
        assert_eq!(e.al_status(), al::PRE_OP);
        let mut reply = [0u8; 128];
        assert!(
            !e.read(0x1880, &mut reply),
            "an empty read mailbox is not readable"
        );
        // A write that stops short of SM0's last byte does not fill it.
        assert!(e.write(0x1800, &req[..64]));
        assert_eq!(sm_status(&mut e, 0) & SM_STATUS_FULL, 0);
        assert!(e.write(0x1800, &req));
        assert_eq!(
            sm_status(&mut e, 1) & SM_STATUS_FULL,
            SM_STATUS_FULL,
            "answered"
        );
        assert_eq!(sm_status(&mut e, 0) & SM_STATUS_FULL, 0, "consumed");
        // The next request waits in SM0 while SM1 holds the answer: SM0 full, no more
        // writes accepted.
        assert!(e.write(0x1800, &req));
        assert_eq!(sm_status(&mut e, 0) & SM_STATUS_FULL, SM_STATUS_FULL);
        assert!(
            !e.write(0x1800, &req),
            "a full write mailbox refuses a write"
        );
        assert!(
            !e.write(0x1880, &req),
            "the read mailbox is not the master's to write"
        );
        assert!(e.read(0x1880, &mut reply));
        let m = coe::decode(&reply).expect("CoE");
        assert_eq!(m.coe.service, CoeService::SdoResponse);
        assert_eq!(m.payload[..4], [0x43, 0x18, 0x10, 0x02]);
        assert_eq!(
            m.payload[4..8],
            SlaveIdentity::SIM_DRIVE.product_code.to_le_bytes()
        );
        // Reading SM1's last byte freed it and the waiting request was answered.
        assert_eq!(sm_status(&mut e, 0) & SM_STATUS_FULL, 0);
        assert_eq!(sm_status(&mut e, 1) & SM_STATUS_FULL, SM_STATUS_FULL);
        assert!(e.read(0x1880, &mut reply));
        assert_eq!(e.mailbox_answers(), 2);
        // A lost read: the repeat request puts the answer back and is acknowledged.
        assert!(!e.read(0x1880, &mut reply));
        e.write(reg::SM0 + 8 + 6, &[0x01 | SM_REPEAT]);
        assert_eq!(sm_status(&mut e, 1) & SM_STATUS_FULL, SM_STATUS_FULL);
        let mut ack = [0u8];
        e.read(reg::SM0 + 8 + 7, &mut ack);
        assert_eq!(ack[0] & SM_REPEAT, SM_REPEAT);
        let mut again = [0u8; 128];
        assert!(e.read(0x1880, &mut again));
        assert_eq!(again, reply);
        // Status registers are the ESC's: a master's write leaves them.
        e.write(reg::SM0 + 5, &[0xFF]);
        assert_eq!(sm_status(&mut e, 0) & SM_STATUS_FULL, 0);
        // Back in INIT the mailbox is dropped.
        assert!(e.write(0x1800, &req));
        e.write(reg::AL_CONTROL, &[al::INIT, 0]);
        assert_eq!(sm_status(&mut e, 1) & SM_STATUS_FULL, 0);
    }

    #[test]
    fn eeprom_reads_give_the_sii_words_eight_bytes_at_a_time() {
        let mut e = drive();
        // Command read at word address 0x0008 in one write, as SOEM sends it.
        e.write(reg::EEP_CONTROL, &[0x00, 0x01, 0x08, 0x00, 0x00, 0x00]);
        let mut d = [0u8; 8];
        e.read(reg::EEP_DATA, &mut d);
        let vendor = u32::from_le_bytes([d[0], d[1], d[2], d[3]]);
        assert_eq!(vendor, SlaveIdentity::SIM_DRIVE.vendor_id);
        let mut st = [0u8; 2];
        e.read(reg::EEP_CONTROL, &mut st);
        assert_eq!(
            u16::from_le_bytes(st),
            EEP_READ_8,
            "done, not busy, no error"
        );
        // Past the image: an erased EEPROM.
        e.write(reg::EEP_CONTROL, &[0x00, 0x01, 0xFF, 0x0F, 0x00, 0x00]);
        e.read(reg::EEP_DATA, &mut d);
        assert_eq!(d, [0xFF; 8]);
    }

    #[test]
    fn the_al_state_machine_follows_the_standard() {
        let mut e = drive();
        e.write(reg::AL_CONTROL, &[al::OP, 0]);
        assert_eq!(
            e.al_status(),
            al::INIT | al::ERROR,
            "INIT to OP is not allowed"
        );
        assert_eq!(e.al_status_code(), al_code::INVALID_STATE_CHANGE);
        e.write(reg::AL_CONTROL, &[al::PRE_OP, 0]);
        assert_eq!(
            e.al_status(),
            al::INIT | al::ERROR,
            "an error waits for its ack"
        );
        e.write(reg::AL_CONTROL, &[al::PRE_OP | al::ERROR, 0]);
        assert_eq!(
            e.al_status(),
            al::INIT | al::ERROR,
            "the mailbox sync managers are not set up"
        );
        assert_eq!(e.al_status_code(), al_code::INVALID_MAILBOX_CONFIG);
        program_mailbox(&mut e);
        e.write(reg::AL_CONTROL, &[al::PRE_OP | al::ERROR, 0]);
        assert_eq!(e.al_status(), al::PRE_OP);
        e.write(reg::AL_CONTROL, &[al::SAFE_OP, 0]);
        assert_eq!(
            e.al_status(),
            al::PRE_OP | al::ERROR,
            "sync managers not set up"
        );
        assert_eq!(e.al_status_code(), al_code::INVALID_OUTPUT_CONFIG);
        program_sms(&mut e);
        e.write(reg::AL_CONTROL, &[al::SAFE_OP | al::ERROR, 0]);
        assert_eq!(
            e.al_status(),
            al::PRE_OP | al::ERROR,
            "SYNC0 is not running"
        );
        assert_eq!(e.al_status_code(), al_code::INVALID_DC_SYNC_CONFIG);
        program_sync0(&mut e, 1_000_000);
        e.write(reg::AL_CONTROL, &[al::SAFE_OP | al::ERROR, 0]);
        assert_eq!(e.al_status(), al::SAFE_OP);
        e.write(reg::AL_CONTROL, &[al::OP, 0]);
        assert!(e.operational());
        e.write(reg::AL_CONTROL, &[al::INIT, 0]);
        assert_eq!(e.al_status(), al::INIT, "down is always allowed");
        // Read-only registers keep their value.
        e.write(reg::AL_STATUS, &[al::OP]);
        assert_eq!(e.al_status(), al::INIT);
    }

    /// SYNC0 every `cycle_ns` from system time 0, as SOEM's `ecx_dcsync0` writes it.
    fn program_sync0(e: &mut Esc, cycle_ns: u32) {
        e.write(dc::reg::ACTIVATION, &[0]);
        e.write(dc::reg::START_TIME, &0u64.to_le_bytes());
        e.write(dc::reg::SYNC0_CYCLE, &cycle_ns.to_le_bytes());
        e.write(
            dc::reg::ACTIVATION,
            &[dc::ACTIVATE_CYCLIC | dc::ACTIVATE_SYNC0],
        );
    }

    #[test]
    fn distributed_clock_latches_compares_and_syncs_the_outputs() {
        let mut e = drive();
        let c = e.dc().expect("a clock").clone();
        assert_eq!(
            e.u16_at(reg::FEATURES) & 0x0004,
            0x0004,
            "DC in the features"
        );
        // A write to 0x0900 latches the local receive times (port 1 closed: the last slave).
        e.set_pass(10_000, 10_500);
        e.write(dc::reg::RECEIVE_TIME_PORT0, &[0; 4]);
        let mut b = [0u8; 8];
        e.read(dc::reg::RECEIVE_TIME_UNIT, &mut b);
        assert_eq!(u64::from_le_bytes(b), c.local(10_000));
        e.read(dc::reg::RECEIVE_TIME_PORT0 + 4, &mut b[..4]);
        assert_eq!(&b[..4], &[0; 4], "port 1 is open on the last slave");
        // The offset makes system time; a read gives it as the frame passes.
        let offset = 5_000_000_000u64.wrapping_sub(c.local(10_000));
        e.write(dc::reg::SYSTEM_TIME_OFFSET, &offset.to_le_bytes());
        e.set_pass(1_010_000, 1_010_500);
        e.read(dc::reg::SYSTEM_TIME, &mut b);
        let own = u64::from_le_bytes(b);
        assert_eq!(own, e.system_time(1_010_000).expect("clock"));
        // A reference time 300 ns ahead of the own copy: the difference register says so.
        e.write(dc::reg::SYSTEM_TIME, &(own + 300).to_le_bytes());
        let mut d = [0u8; 4];
        e.read(dc::reg::SYSTEM_TIME_DIFF, &mut d);
        assert_eq!(dc::diff_from_register(u32::from_le_bytes(d)), -300);
        // The latched registers are read-only.
        e.write(dc::reg::SYSTEM_TIME_DIFF, &[0; 4]);
        e.read(dc::reg::SYSTEM_TIME_DIFF, &mut d);
        assert_eq!(dc::diff_from_register(u32::from_le_bytes(d)), -300);
        // SYNC0 latches the outputs at its events, not when they are written.
        program_mailbox(&mut e);
        program_sms(&mut e);
        let start = e.system_time(2_000_000).expect("clock") + 500_000;
        e.write(dc::reg::START_TIME, &start.to_le_bytes());
        e.write(dc::reg::SYNC0_CYCLE, &1_000_000u32.to_le_bytes());
        e.write(dc::reg::ACTIVATION, &[3]);
        assert_eq!(
            e.outputs(),
            Some(&[][..]),
            "nothing applied before the first event"
        );
        e.mem[0x1000..0x1008].copy_from_slice(&[1, 2, 3, 4, 5, 6, 7, 8]);
        e.dc_tick(2_000_000);
        assert_eq!(e.outputs(), Some(&[][..]));
        e.dc_tick(2_600_000);
        assert_eq!(e.outputs(), Some(&[1, 2, 3, 4, 5, 6, 7, 8][..]));
        e.mem[0x1000] = 9;
        e.dc_tick(3_400_000);
        assert_eq!(
            e.outputs().map(|o| o[0]),
            Some(1),
            "held until the next event"
        );
        e.dc_tick(3_600_000);
        assert_eq!(e.outputs().map(|o| o[0]), Some(9));
        assert_eq!(e.dc().expect("clock").sync0_events, 2);
        let mut st = [0u8];
        e.read(dc::reg::SYNC0_STATUS, &mut st);
        assert_eq!(st[0] & 1, 1);
        e.read(dc::reg::SYNC0_STATUS, &mut st);
        assert_eq!(st[0] & 1, 0, "cleared by reading");
    }

    #[test]
    fn fmmus_map_logical_ranges_and_the_watchdog_drops_to_safe_op() {
        // Without DC: the outputs are those written, as soon as written.
        let mut spec = crate::ethercat::drive_spec_with(crate::ethercat::DriveDefaults::HalLayout);
        spec.dc = false;
        spec.sync0_required = false;
        let mut e = Esc::new(spec, true);
        program_mailbox(&mut e);
        program_sms(&mut e);
        // FMMU0: logical 0..8 -> 0x1000, write; FMMU1: logical 8..22 <- 0x1100, read.
        e.write(
            reg::FMMU0,
            &[0, 0, 0, 0, 8, 0, 0, 7, 0x00, 0x10, 0, 2, 1, 0, 0, 0],
        );
        e.write(
            reg::FMMU0 + 16,
            &[8, 0, 0, 0, 14, 0, 0, 7, 0x00, 0x11, 0, 1, 1, 0, 0, 0],
        );
        for s in [al::PRE_OP, al::SAFE_OP, al::OP] {
            e.write(reg::AL_CONTROL, &[s, 0]);
        }
        assert!(e.operational());
        e.set_inputs(&[7u8; 14]);
        let mut frame = [1u8; 22];
        let t = e.logical(0, &mut frame, true, true, 1_000);
        assert_eq!(
            t,
            Touched {
                read: true,
                written: true
            }
        );
        assert_eq!(e.outputs().expect("outputs"), &[1u8; 8]);
        assert_eq!(&frame[8..], &[7u8; 14]);
        assert_eq!(
            &frame[..8],
            &[1u8; 8],
            "outputs are not overwritten by a read"
        );
        // 100 ms without outputs: SAFE-OP + error, code 0x001B.
        assert!(!e.watchdog(50_000_000));
        assert!(e.watchdog(200_000_000));
        assert_eq!(e.al_status(), al::SAFE_OP | al::ERROR);
        assert_eq!(e.al_status_code(), al_code::SM_WATCHDOG);
    }
}
