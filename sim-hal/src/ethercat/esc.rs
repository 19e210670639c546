//! One emulated EtherCAT slave controller (ESC): its register file and process RAM, the SII
//! EEPROM interface, the AL state machine, the FMMUs and the process-data watchdog.
//!
//! What is emulated is what a master touches while it configures and cycles a slave without a
//! mailbox (docs/design.md section 7): plain memory for every register it writes (station address,
//! FMMUs, sync managers, DC registers: DC itself is not offered, feature bit 2 is clear), the
//! read-only identity and link registers, EEPROM reads through 0x0502..0x050F (8 bytes per
//! read, never busy), AL control to AL status with the standard's transition rules and status
//! codes, and FMMUs that map byte-aligned logical ranges onto the sync managers' memory.
//! Bit-granular FMMUs, mailboxes and DC are not emulated.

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
    pub const UNKNOWN_STATE: u16 = 0x0012;
    pub const BOOTSTRAP_NOT_SUPPORTED: u16 = 0x0013;
    pub const SM_WATCHDOG: u16 = 0x001B;
    pub const INVALID_OUTPUT_CONFIG: u16 = 0x001D;
    pub const INVALID_INPUT_CONFIG: u16 = 0x001E;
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

/// One emulated slave controller. See the module docs.
#[derive(Debug, Clone)]
pub struct Esc {
    spec: SlaveSpec,
    mem: Box<[u8]>,
    sii: Vec<u16>,
    /// Bus time of the last process-data write into the outputs' sync manager, ns.
    last_output_ns: Option<u64>,
}

impl Esc {
    /// A slave at its power-on state (INIT), `last` if no slave follows it on the line.
    pub fn new(spec: SlaveSpec, last: bool) -> Self {
        let mut esc = Self {
            spec,
            mem: vec![0u8; MEM_BYTES].into_boxed_slice(),
            sii: spec.sii_words(),
            last_output_ns: None,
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
        esc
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

    /// Reads `buf.len()` bytes at `addr`; beyond the memory reads give 0.
    pub fn read(&self, addr: u16, buf: &mut [u8]) {
        for (k, b) in buf.iter_mut().enumerate() {
            *b = self.mem.get(usize::from(addr) + k).copied().unwrap_or(0);
        }
    }

    /// ORs the memory at `addr` into `buf` (BRD).
    pub fn read_or(&self, addr: u16, buf: &mut [u8]) {
        for (k, b) in buf.iter_mut().enumerate() {
            *b |= self.mem.get(usize::from(addr) + k).copied().unwrap_or(0);
        }
    }

    /// A master's write of `data` at `addr`: read-only registers keep their value, then the
    /// write's side effects (AL control, EEPROM commands) run.
    pub fn write(&mut self, addr: u16, data: &[u8]) {
        let start = usize::from(addr);
        for (k, &b) in data.iter().enumerate() {
            let a = start + k;
            if a < MEM_BYTES && writable(a) {
                self.mem[a] = b;
            }
        }
        let end = start + data.len();
        let touches = |r: u16| start <= usize::from(r) && usize::from(r) < end;
        if touches(reg::AL_CONTROL) {
            self.al_control(self.mem[usize::from(reg::AL_CONTROL)]);
        }
        if touches(reg::EEP_CONTROL) || touches(reg::EEP_CONTROL + 1) {
            self.eeprom_command();
        }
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

    /// The bytes of the outputs' sync manager, if the slave has outputs.
    pub fn outputs(&self) -> Option<&[u8]> {
        let o = self.spec.outputs?;
        let at = usize::from(o.start);
        Some(&self.mem[at..at + usize::from(o.bytes())])
    }

    /// Writes the device's inputs into the inputs' sync manager (the PDI side).
    pub fn set_inputs(&mut self, bytes: &[u8]) {
        if let Some(i) = self.spec.inputs {
            let at = usize::from(i.start);
            let n = usize::from(i.bytes()).min(bytes.len());
            self.mem[at..at + n].copy_from_slice(&bytes[..n]);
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
        if up
            && requested == al::SAFE_OP
            && let Some(code) = self.sm_mismatch()
        {
            return self.fail(current, code);
        }
        if requested == al::OP {
            self.last_output_ns = None;
        }
        self.put_u8(reg::AL_STATUS, requested);
        self.put_u16(reg::AL_STATUS_CODE, 0);
    }

    /// The AL status code if the master's sync manager set-up differs from the SII's.
    fn sm_mismatch(&self) -> Option<u16> {
        let check = |sm: Option<usize>, p: Option<super::sii::ProcessSm>| {
            let (Some(n), Some(p)) = (sm, p) else {
                return true;
            };
            let at = usize::from(reg::SM0) + 8 * n;
            let start = u16::from_le_bytes([self.mem[at], self.mem[at + 1]]);
            let len = u16::from_le_bytes([self.mem[at + 2], self.mem[at + 3]]);
            let enabled = self.mem[at + 6] & 1 == 1;
            start == p.start && len == p.bytes() && enabled
        };
        if !check(self.spec.output_sm(), self.spec.outputs) {
            return Some(al_code::INVALID_OUTPUT_CONFIG);
        }
        if !check(self.spec.input_sm(), self.spec.inputs) {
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
}

/// Whether a master may write the byte at `a`: not the identity registers, DL status, AL
/// status and code, or the watchdog status.
fn writable(a: usize) -> bool {
    !matches!(a, 0x0000..=0x000F | 0x0110..=0x0111 | 0x0130..=0x0135 | 0x0440..=0x0441)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hal::ethercat::SlaveIdentity;

    fn drive() -> Esc {
        Esc::new(crate::ethercat::drive_spec(), true)
    }

    fn program_sms(e: &mut Esc) {
        e.write(reg::SM0, &[0x00, 0x10, 8, 0, 0x64, 0, 1, 0]);
        e.write(reg::SM0 + 8, &[0x00, 0x11, 14, 0, 0x20, 0, 1, 0]);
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
        assert_eq!(e.al_status(), al::SAFE_OP);
        e.write(reg::AL_CONTROL, &[al::OP, 0]);
        assert!(e.operational());
        e.write(reg::AL_CONTROL, &[al::INIT, 0]);
        assert_eq!(e.al_status(), al::INIT, "down is always allowed");
        // Read-only registers keep their value.
        e.write(reg::AL_STATUS, &[al::OP]);
        assert_eq!(e.al_status(), al::INIT);
    }

    #[test]
    fn fmmus_map_logical_ranges_and_the_watchdog_drops_to_safe_op() {
        let mut e = drive();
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
