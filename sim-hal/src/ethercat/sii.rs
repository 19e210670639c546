//! The Slave Information Interface (SII) EEPROM image of an emulated slave (ETG.1000.6,
//! ETG.2010): identity words, the mailbox words, then the categories SOEM reads to configure
//! a slave: strings, general (with the CoE details of a mailbox slave), FMMU, sync managers
//! (SM0/SM1 mailbox and SM2/SM3 process data for a mailbox slave, SM0/SM1 process data
//! otherwise), TxPDO and RxPDO.

use super::coe::CoeSpec;
use hal::ethercat::{Pdo, SlaveIdentity};

/// Category types (ETG.2010 table 2).
const CAT_STRINGS: u16 = 10;
const CAT_GENERAL: u16 = 30;
const CAT_FMMU: u16 = 40;
const CAT_SYNCM: u16 = 41;
const CAT_TXPDO: u16 = 50;
const CAT_RXPDO: u16 = 51;
const CAT_END: u16 = 0xFFFF;

/// FMMU usage codes of the FMMU category.
const FMMU_OUTPUTS: u8 = 0x01;
const FMMU_INPUTS: u8 = 0x02;
const FMMU_UNUSED: u8 = 0xFF;

/// Sync manager types of the SyncM category.
const SM_TYPE_UNUSED: u8 = 0;
const SM_TYPE_MBX_OUT: u8 = 1;
const SM_TYPE_MBX_IN: u8 = 2;
const SM_TYPE_OUTPUTS: u8 = 3;
const SM_TYPE_INPUTS: u8 = 4;

/// Mailbox protocols word (SII 0x1C): CoE.
pub const MBX_PROTO_COE: u16 = 0x0004;
/// CoE details of the general category: SDO, PDO assignment and PDO configuration
/// supported; no SDO information, no complete access.
pub const COE_DETAILS: u8 = 0x01 | 0x04 | 0x08;

/// A slave's mailbox: the SM0 area the master writes (the slave's receive mailbox) and the
/// SM1 area it reads (the send mailbox), and the CoE device behind them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MailboxSpec {
    /// SM0: start and length of the master-to-slave mailbox.
    pub receive: (u16, u16),
    /// SM1: start and length of the slave-to-master mailbox.
    pub send: (u16, u16),
    pub coe: CoeSpec,
}

/// A sync manager carrying process data: where it sits in the slave's memory and its PDO.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProcessSm {
    /// Physical start address in the slave's process RAM.
    pub start: u16,
    pub pdo: Pdo,
}

impl ProcessSm {
    /// Length in bytes.
    pub const fn bytes(&self) -> u16 {
        self.pdo.bytes() as u16
    }
}

/// What an emulated slave is: identity, name, mailbox and process data. With a mailbox the
/// sync managers are SM0/SM1 mailbox, SM2 outputs, SM3 inputs; without, the process data
/// take SM0 and SM1 in the order outputs, inputs.
///
/// `outputs` and `inputs` are the layout of the process image the emulator implements (and,
/// without a mailbox, what the SII describes); a mailbox slave's SII describes its CoE
/// power-on mapping ([`CoeSpec::rxpdo`], [`CoeSpec::txpdo`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SlaveSpec {
    pub identity: SlaveIdentity,
    pub revision: u32,
    pub name: &'static str,
    pub mailbox: Option<MailboxSpec>,
    pub outputs: Option<ProcessSm>,
    pub inputs: Option<ProcessSm>,
    /// Whether the slave has a distributed clock ([`super::dc`]), and whether it goes to
    /// SAFE-OP only with SYNC0 running (a drive in a cyclic synchronous mode; AL status code
    /// 0x0030 otherwise).
    pub dc: bool,
    pub sync0_required: bool,
}

impl SlaveSpec {
    /// The index of the outputs' sync manager, if any.
    pub fn output_sm(&self) -> Option<usize> {
        match self.mailbox {
            Some(_) => self.outputs.map(|_| 2),
            None => self.outputs.map(|_| 0),
        }
    }

    /// The index of the inputs' sync manager, if any.
    pub fn input_sm(&self) -> Option<usize> {
        match self.mailbox {
            Some(_) => self.inputs.map(|_| 3),
            None => self.inputs.map(|_| usize::from(self.outputs.is_some())),
        }
    }

    /// The PDOs the SII describes: the CoE power-on mapping of a mailbox slave, else the
    /// process image's.
    fn sii_pdos(&self) -> (Option<ProcessSm>, Option<ProcessSm>) {
        match self.mailbox {
            Some(m) => (
                self.outputs.map(|o| ProcessSm {
                    start: o.start,
                    pdo: m.coe.rxpdo,
                }),
                self.inputs.map(|i| ProcessSm {
                    start: i.start,
                    pdo: m.coe.txpdo,
                }),
            ),
            None => (self.outputs, self.inputs),
        }
    }

    /// The SII image, in 16-bit words. Reads past its end give 0xFFFF (an erased EEPROM).
    pub fn sii_words(&self) -> Vec<u16> {
        let mut b = vec![0u8; 0x80];
        put_u32(&mut b, 0x08 * 2, self.identity.vendor_id);
        put_u32(&mut b, 0x0A * 2, self.identity.product_code);
        put_u32(&mut b, 0x0C * 2, self.revision);
        put_u32(&mut b, 0x0E * 2, 1);
        // Words 0x18..=0x1B: receive (SM0) and send (SM1) mailbox offset and size, 0x1C: the
        // mailbox protocols; all 0 without a mailbox. Word 0x3E: size (1 = 2 Kbit), 0x3F: SII
        // version 1.
        if let Some(m) = self.mailbox {
            put_u16(&mut b, 0x18 * 2, m.receive.0);
            put_u16(&mut b, 0x19 * 2, m.receive.1);
            put_u16(&mut b, 0x1A * 2, m.send.0);
            put_u16(&mut b, 0x1B * 2, m.send.1);
            put_u16(&mut b, 0x1C * 2, MBX_PROTO_COE);
        }
        put_u16(&mut b, 0x3E * 2, 1);
        put_u16(&mut b, 0x3F * 2, 1);

        // Strings: index 1 is the device name.
        let mut s = vec![1u8, self.name.len() as u8];
        s.extend_from_slice(self.name.as_bytes());
        category(&mut b, CAT_STRINGS, &s);

        // General: name string index 1, CoE details (none without a mailbox), no
        // FoE/EoE/SoE, LRW allowed, no E-bus current.
        let mut g = vec![0u8; 32];
        g[3] = 1;
        if self.mailbox.is_some() {
            g[5] = COE_DETAILS;
        }
        category(&mut b, CAT_GENERAL, &g);
        let (outputs, inputs) = self.sii_pdos();

        let mut f = Vec::new();
        if self.outputs.is_some() {
            f.push(FMMU_OUTPUTS);
        }
        if self.inputs.is_some() {
            f.push(FMMU_INPUTS);
        }
        while f.len() < 4 {
            f.push(FMMU_UNUSED);
        }
        category(&mut b, CAT_FMMU, &f);

        let mut sm = Vec::new();
        // Control byte: mailbox out "mailbox, ECAT writes, PDI interrupt", mailbox in
        // "mailbox, ECAT reads, PDI interrupt"; outputs "buffered, ECAT writes, PDI
        // interrupt, watchdog"; inputs "buffered, ECAT reads". Enable bit set.
        if let Some(m) = self.mailbox {
            sm_raw(&mut sm, m.receive.0, m.receive.1, 0x26, 1, SM_TYPE_MBX_OUT);
            sm_raw(&mut sm, m.send.0, m.send.1, 0x22, 1, SM_TYPE_MBX_IN);
            match outputs {
                Some(o) => sm_entry(&mut sm, o, 0x64, SM_TYPE_OUTPUTS),
                None => sm_raw(&mut sm, 0, 0, 0, 0, SM_TYPE_UNUSED),
            }
        } else if let Some(o) = outputs {
            sm_entry(&mut sm, o, 0x64, SM_TYPE_OUTPUTS);
        }
        if let Some(i) = inputs {
            sm_entry(&mut sm, i, 0x20, SM_TYPE_INPUTS);
        }
        category(&mut b, CAT_SYNCM, &sm);

        if let (Some(i), Some(n)) = (inputs, self.input_sm()) {
            category(&mut b, CAT_TXPDO, &pdo_bytes(&i.pdo, n as u8));
        }
        if let (Some(o), Some(n)) = (outputs, self.output_sm()) {
            category(&mut b, CAT_RXPDO, &pdo_bytes(&o.pdo, n as u8));
        }
        b.extend_from_slice(&CAT_END.to_le_bytes());
        b.chunks(2)
            .map(|c| u16::from_le_bytes([c[0], c.get(1).copied().unwrap_or(0)]))
            .collect()
    }
}

fn put_u16(b: &mut [u8], at: usize, v: u16) {
    b[at..at + 2].copy_from_slice(&v.to_le_bytes());
}

fn put_u32(b: &mut [u8], at: usize, v: u32) {
    b[at..at + 4].copy_from_slice(&v.to_le_bytes());
}

/// Appends a category: type, length in words, data padded to a whole word.
fn category(b: &mut Vec<u8>, kind: u16, data: &[u8]) {
    let words = data.len().div_ceil(2);
    b.extend_from_slice(&kind.to_le_bytes());
    b.extend_from_slice(&(words as u16).to_le_bytes());
    b.extend_from_slice(data);
    if data.len() % 2 == 1 {
        b.push(0);
    }
}

fn sm_entry(b: &mut Vec<u8>, sm: ProcessSm, control: u8, kind: u8) {
    sm_raw(b, sm.start, sm.bytes(), control, 1, kind);
}

/// One SyncM entry: start, length, control byte, status (0), enable, type.
fn sm_raw(b: &mut Vec<u8>, start: u16, len: u16, control: u8, enable: u8, kind: u8) {
    b.extend_from_slice(&start.to_le_bytes());
    b.extend_from_slice(&len.to_le_bytes());
    b.extend_from_slice(&[control, 0, enable, kind]);
}

/// A PDO as the TxPDO/RxPDO categories hold it: index, entry count, sync manager,
/// synchronisation, name index, flags, then 8 bytes per entry.
fn pdo_bytes(pdo: &Pdo, sm: u8) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend_from_slice(&pdo.index.to_le_bytes());
    b.extend_from_slice(&[pdo.entries.len() as u8, sm, 0, 0]);
    b.extend_from_slice(&0u16.to_le_bytes());
    for e in pdo.entries {
        b.extend_from_slice(&e.index.to_le_bytes());
        b.extend_from_slice(&[e.subindex, 0, e.data_type, e.bits]);
        b.extend_from_slice(&0u16.to_le_bytes());
    }
    b
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drive() -> SlaveSpec {
        crate::ethercat::drive_spec_with(crate::ethercat::DriveDefaults::HalLayout)
    }

    /// Walks the categories as a master does (SOEM's `ecx_siifind`).
    fn find(words: &[u16], kind: u16) -> Option<(usize, usize)> {
        let mut w = 0x40;
        loop {
            let k = *words.get(w)?;
            if k == CAT_END {
                return None;
            }
            let len = usize::from(words[w + 1]);
            if k == kind {
                return Some((w + 2, len));
            }
            w += 2 + len;
        }
    }

    #[test]
    fn identity_words_and_categories_are_where_a_master_reads_them() {
        let w = drive().sii_words();
        assert_eq!(
            u32::from(w[0x08]) | u32::from(w[0x09]) << 16,
            SlaveIdentity::SIM_DRIVE.vendor_id
        );
        assert_eq!(
            u32::from(w[0x0A]) | u32::from(w[0x0B]) << 16,
            SlaveIdentity::SIM_DRIVE.product_code
        );
        let m = drive().mailbox.expect("the drive has a mailbox");
        assert_eq!(
            w[0x18..0x1D],
            [m.receive.0, m.receive.1, m.send.0, m.send.1, MBX_PROTO_COE]
        );
        let ft = crate::ethercat::ft_spec().sii_words();
        assert_eq!(ft[0x18..0x1D], [0; 5], "the sensor has no mailbox");
        for kind in [
            CAT_STRINGS,
            CAT_GENERAL,
            CAT_FMMU,
            CAT_SYNCM,
            CAT_TXPDO,
            CAT_RXPDO,
        ] {
            assert!(find(&w, kind).is_some(), "category {kind}");
        }
        let (at, len) = find(&w, CAT_SYNCM).expect("syncm");
        assert_eq!(len, 16, "four sync managers of 4 words");
        assert_eq!((w[at], w[at + 1]), m.receive);
        assert_eq!(w[at + 3] >> 8, u16::from(SM_TYPE_MBX_OUT));
        assert_eq!((w[at + 4], w[at + 5]), m.send);
        assert_eq!(w[at + 7] >> 8, u16::from(SM_TYPE_MBX_IN));
        assert_eq!((w[at + 8], w[at + 9]), (0x1000, 8));
        assert_eq!((w[at + 12], w[at + 13]), (0x1100, 14));
        let (at, _) = find(&w, CAT_GENERAL).expect("general");
        assert_eq!(
            w[at + 2] >> 8,
            u16::from(COE_DETAILS),
            "CoE details, byte 5"
        );
        let (at, len) = find(&ft, CAT_SYNCM).expect("syncm");
        assert_eq!((len, ft[at], ft[at + 1]), (4, 0x1100, 32));
        // The TxPDO's entries add up to the input sync manager's length.
        let (at, len) = find(&w, CAT_TXPDO).expect("txpdo");
        let n = usize::from(w[at + 1] & 0xFF);
        assert_eq!(len, 4 + 4 * n);
        let bits: usize = (0..n)
            .map(|k| usize::from(w[at + 4 + 4 * k + 2] >> 8))
            .sum();
        assert_eq!(bits, 14 * 8);
    }
}
