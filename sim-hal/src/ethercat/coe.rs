//! CoE for the emulated slaves: each mailbox slave's object dictionary and its SDO server
//! (`hal::canopen::sdo::SdoServer`) behind the SM0/SM1 mailbox of [`super::esc::Esc`].
//!
//! [`CoeSlave::handle`] takes the bytes the master wrote into the SM0 mailbox and writes the
//! answer for SM1: sans-I/O, deterministic. A mailbox that is not CoE, or not an SDO service,
//! is answered with a mailbox error (type 0) naming why, as ETG.1000.4 has it.
//!
//! # Object dictionary of the emulated drive
//! | index | content | access |
//! |---|---|---|
//! | 0x1000 | device type (0x00020192: CiA 402 servo drive) | const |
//! | 0x1008 | device name (the SII name; longer than 7 bytes: a segmented upload) | const |
//! | 0x1009, 0x100A | hardware, software version strings | const |
//! | 0x1018:1..=4 | identity: vendor, product, revision, serial | const |
//! | 0x2000 | user tag, a VISIBLE_STRING of at most [`USER_TAG_BYTES`] (empty at power-on) | rw |
//! | 0x1600..=0x1603, 0x1A00..=0x1A03 | RxPDO and TxPDO mappings (sub 0: count, 1..: `0xIIIISSLL`); at power-on 0x1600 and 0x1A00 hold [`DriveDefaults`]' mapping, the others are empty | rw in PRE-OP |
//! | 0x1C00:1..=4 | sync manager types 1, 2, 3, 4 (mailbox out, in, outputs, inputs) | const |
//! | 0x1C12, 0x1C13 | RxPDO and TxPDO assignment of SM2, SM3 | rw in PRE-OP |
//! | 0x6040, 0x60FF, 0x6060 | controlword, target velocity, mode of operation (RxPDO objects) | rw |
//! | 0x6041, 0x6064, 0x606C, 0x6061, 0x603F, 0x6077 | statusword, position, velocity, mode display, error code, torque actual (TxPDO objects) | ro |
//!
//! A mode written to 0x6060 shows in 0x6061 at once (the emulated drive supports every mode
//! it is given). The mapping and assignment objects follow CiA 301's procedure: subindex 0
//! to 0 first, then the entries, then subindex 0 to the count, which validates the mapping
//! (objects exist and are mappable in that direction, lengths match their types, at most
//! [`MAX_PDO_BITS`]); outside PRE-OP they are read-only (0x08000022).
//!
//! The process image follows the mapping: [`DriveOd::codec`] gives the offset of each CiA
//! 402 object in the assigned PDOs, recomputed whenever a mapping or an assignment is
//! validated, and the segment reads the drive's outputs and writes its inputs through it.
//! The drive goes to SAFE-OP only when the master programmed SM2 and SM3 with the lengths of
//! the assigned PDOs (ESC AL status 0x001D/0x001E otherwise), as ETG.1000.6 has it. An object
//! the RxPDOs do not carry keeps its dictionary value (a mode of operation written over SDO
//! in PRE-OP). At power-on the drive has [`DriveDefaults`]' mapping, by default a vendor's
//! that is not the controller's: every master must remap it.

use hal::canopen::od::{
    Access, EntryInfo, MappingEntry, MappingLimits, ObjectAddr, ObjectDictionary, ObjectTable,
    PdoAssignment, PdoKind, PdoMapping, RXPDO_ASSIGN, SM_COMM_TYPE, TXPDO_ASSIGN, Value,
};
use hal::canopen::sdo::{AbortCode, SdoServer};
use hal::ethercat::coe::{self, CoeService, MAILBOX_HEADER, MailboxHeader, mailbox_type};
use hal::ethercat::profile::DRIVE_OBJECTS;
use hal::ethercat::{
    DRIVE_RXPDO, DRIVE_TXPDO, DriveCodec, Pdo, PdoEntry, SlaveIdentity, data_type,
};

/// The most bytes of the drive's user tag (0x2000).
pub const USER_TAG_BYTES: usize = 32;

/// The most bits one PDO of the emulated drive maps.
pub const MAX_PDO_BITS: u32 = 8 * 64;

/// Mailbox error codes (ETG.1000.4 table 30).
mod mbx_error {
    pub const SERVICE_NOT_SUPPORTED: u16 = 0x0003;
    pub const INVALID_HEADER: u16 = 0x0004;
    pub const SIZE_TOO_SHORT: u16 = 0x0005;
}

/// The mapping objects of each direction: 0x1600.. and 0x1A00.., four each.
pub const PDOS_PER_DIRECTION: u16 = 4;

/// A vendor's default RxPDO: controlword and target velocity (6 bytes; the mode of operation
/// is left to an SDO).
pub const VENDOR_DRIVE_RXPDO: Pdo = Pdo {
    index: 0x1600,
    entries: &[
        PdoEntry {
            index: 0x6040,
            subindex: 0,
            data_type: data_type::UNSIGNED16,
            bits: 16,
        },
        PdoEntry {
            index: 0x60FF,
            subindex: 0,
            data_type: data_type::INTEGER32,
            bits: 32,
        },
    ],
};

/// A vendor's default TxPDO: statusword, position, torque actual, mode display, 8 bits of
/// padding (10 bytes, not `hal::ethercat`'s 14).
pub const VENDOR_DRIVE_TXPDO: Pdo = Pdo {
    index: 0x1A00,
    entries: &[
        PdoEntry {
            index: 0x6041,
            subindex: 0,
            data_type: data_type::UNSIGNED16,
            bits: 16,
        },
        PdoEntry {
            index: 0x6064,
            subindex: 0,
            data_type: data_type::INTEGER32,
            bits: 32,
        },
        PdoEntry {
            index: 0x6077,
            subindex: 0,
            data_type: 0x03,
            bits: 16,
        },
        PdoEntry {
            index: 0x6061,
            subindex: 0,
            data_type: data_type::INTEGER8,
            bits: 8,
        },
        PdoEntry {
            index: 0x0000,
            subindex: 0,
            data_type: data_type::PADDING,
            bits: 8,
        },
    ],
};

/// Which mapping an emulated drive has at power-on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DriveDefaults {
    /// A vendor's defaults ([`VENDOR_DRIVE_RXPDO`], [`VENDOR_DRIVE_TXPDO`]), as a real drive
    /// out of the box: neither is `hal::ethercat`'s layout, so a master must remap over CoE
    /// (0x1600/0x1A00, 0x1C12/0x1C13) to get the objects the controller needs.
    #[default]
    Vendor,
    /// `hal::ethercat`'s layout ([`DRIVE_RXPDO`], [`DRIVE_TXPDO`]): a master that maps what
    /// the slave reports gets the controller's objects without writing anything.
    HalLayout,
}

impl DriveDefaults {
    /// The power-on (RxPDO, TxPDO).
    pub const fn pdos(self) -> (Pdo, Pdo) {
        match self {
            Self::HalLayout => (DRIVE_RXPDO, DRIVE_TXPDO),
            Self::Vendor => (VENDOR_DRIVE_RXPDO, VENDOR_DRIVE_TXPDO),
        }
    }
}

/// What a CoE slave is at power-on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CoeSpec {
    pub identity: SlaveIdentity,
    pub revision: u32,
    pub serial: u32,
    pub name: &'static str,
    /// The power-on RxPDO and TxPDO mappings (index 0x1600 and 0x1A00).
    pub rxpdo: Pdo,
    pub txpdo: Pdo,
}

/// The AL states as the object dictionary needs them (mapping writable in PRE-OP only).
const AL_PRE_OP: u8 = 0x02;

/// A drive's object dictionary: an [`ObjectTable`] with CiA 301's rules for the mapping and
/// assignment objects. See the module docs.
#[derive(Debug, Clone)]
pub struct DriveOd {
    table: ObjectTable,
    spec: CoeSpec,
    /// The AL state the slave is in (set by the ESC before each request).
    al_state: u8,
    /// An injected fault: every SDO download to this object is aborted with this code.
    refused: Option<(ObjectAddr, AbortCode)>,
    /// Where the assigned PDOs carry each CiA 402 object; `None` while the assignment maps
    /// an object twice (the process image is then invalid and SAFE-OP refused).
    codec: Option<DriveCodec>,
}

fn mapping_object(kind: PdoKind) -> u16 {
    match kind {
        PdoKind::Rx => 0x1600,
        PdoKind::Tx => 0x1A00,
    }
}

impl DriveOd {
    /// The object dictionary at power-on. See the module docs.
    pub fn new(spec: CoeSpec) -> Self {
        let mut t = ObjectTable::new()
            .with(0x1000, 0, Access::Const, Value::Unsigned32(0x0002_0192))
            .with(0x1018, 0, Access::Const, Value::Unsigned8(4))
            .with(
                0x1018,
                1,
                Access::Const,
                Value::Unsigned32(spec.identity.vendor_id),
            )
            .with(
                0x1018,
                2,
                Access::Const,
                Value::Unsigned32(spec.identity.product_code),
            )
            .with(0x1018, 3, Access::Const, Value::Unsigned32(spec.revision))
            .with(0x1018, 4, Access::Const, Value::Unsigned32(spec.serial))
            .with(SM_COMM_TYPE, 0, Access::Const, Value::Unsigned8(4))
            .with(0x6040, 0, Access::ReadWrite, Value::Unsigned16(0))
            .with(0x60FF, 0, Access::ReadWrite, Value::Integer32(0))
            .with(0x6060, 0, Access::ReadWrite, Value::Integer8(0))
            .with(0x6041, 0, Access::ReadOnly, Value::Unsigned16(0))
            .with(0x6064, 0, Access::ReadOnly, Value::Integer32(0))
            .with(0x606C, 0, Access::ReadOnly, Value::Integer32(0))
            .with(0x6061, 0, Access::ReadOnly, Value::Integer8(0))
            .with(0x603F, 0, Access::ReadOnly, Value::Unsigned16(0))
            .with(0x6077, 0, Access::ReadOnly, Value::Integer16(0));
        for (k, ty) in [1u8, 2, 3, 4].iter().enumerate() {
            t.insert(
                ObjectAddr::new(SM_COMM_TYPE, k as u8 + 1),
                Access::Const,
                Value::Unsigned8(*ty),
                0,
            );
        }
        let text = |t: &mut ObjectTable, index: u16, s: &str| {
            t.insert(
                ObjectAddr::new(index, 0),
                Access::Const,
                Value::VisibleString(s),
                s.len(),
            );
        };
        text(&mut t, 0x1008, spec.name);
        text(&mut t, 0x1009, "sim-1");
        text(&mut t, 0x100A, env!("CARGO_PKG_VERSION"));
        t.insert(
            ObjectAddr::new(0x2000, 0),
            Access::ReadWrite,
            Value::VisibleString(""),
            USER_TAG_BYTES,
        );
        for (kind, pdo) in [(PdoKind::Rx, spec.rxpdo), (PdoKind::Tx, spec.txpdo)] {
            let index = mapping_object(kind);
            for object in index..index + PDOS_PER_DIRECTION {
                let m = if object == index {
                    PdoMapping::of(&pdo)
                } else {
                    PdoMapping::default()
                };
                t.insert(
                    ObjectAddr::new(object, 0),
                    Access::ReadWrite,
                    Value::Unsigned8(m.len() as u8),
                    0,
                );
                for k in 0..hal::canopen::od::MAX_MAPPED {
                    let v = m.entries().get(k).map_or(0, |e| e.to_u32());
                    t.insert(
                        ObjectAddr::new(object, k as u8 + 1),
                        Access::ReadWrite,
                        Value::Unsigned32(v),
                        0,
                    );
                }
            }
            let assign = kind.assign_index();
            t.insert(
                ObjectAddr::new(assign, 0),
                Access::ReadWrite,
                Value::Unsigned8(1),
                0,
            );
            for k in 1..=hal::canopen::od::MAX_ASSIGNED as u8 {
                t.insert(
                    ObjectAddr::new(assign, k),
                    Access::ReadWrite,
                    Value::Unsigned16(if k == 1 { index } else { 0 }),
                    0,
                );
            }
        }
        let mut od = Self {
            table: t,
            spec,
            al_state: 0x01,
            refused: None,
            codec: None,
        };
        od.codec = od.assigned_codec();
        od
    }

    /// The offsets of the CiA 402 objects in the assigned PDOs (module docs); `None` while
    /// the assignment is not a valid process image.
    pub fn codec(&self) -> Option<DriveCodec> {
        self.codec
    }

    fn assigned_codec(&self) -> Option<DriveCodec> {
        let of = |kind| -> Vec<PdoMapping> {
            self.assignment(kind)
                .pdos()
                .iter()
                .map(|&p| self.mapping(p))
                .collect()
        };
        DriveCodec::new(&of(PdoKind::Rx), &of(PdoKind::Tx)).ok()
    }

    /// A fault for tests and drills: from now on every SDO download to `addr` is aborted with
    /// `code` (a drive that refuses, say, a mapping entry it cannot map).
    pub fn refuse_downloads(&mut self, addr: ObjectAddr, code: AbortCode) {
        self.refused = Some((addr, code));
    }

    /// Sets the AL state the next requests see.
    pub fn set_al_state(&mut self, state: u8) {
        self.al_state = state & 0x0F;
    }

    /// The typed value of an entry (the device side).
    pub fn get(&self, addr: ObjectAddr) -> Option<Value<'_>> {
        self.table.get(addr)
    }

    fn u8_of(&self, index: u16, sub: u8) -> u8 {
        match self.table.get(ObjectAddr::new(index, sub)) {
            Some(Value::Unsigned8(v)) => v,
            _ => 0,
        }
    }

    fn u32_of(&self, index: u16, sub: u8) -> u32 {
        match self.table.get(ObjectAddr::new(index, sub)) {
            Some(Value::Unsigned32(v)) => v,
            Some(Value::Unsigned16(v)) => u32::from(v),
            _ => 0,
        }
    }

    /// The current mapping of PDO object `index` (its first sub-0 entries).
    pub fn mapping(&self, index: u16) -> PdoMapping {
        let n = self.u8_of(index, 0);
        let mut m = PdoMapping::default();
        for k in 1..=n {
            let _ = m.push(MappingEntry::from_u32(self.u32_of(index, k)));
        }
        m
    }

    /// The current assignment of `kind`.
    pub fn assignment(&self, kind: PdoKind) -> PdoAssignment {
        let index = kind.assign_index();
        let mut a = PdoAssignment::new(kind);
        for k in 1..=self.u8_of(index, 0) {
            let _ = a.push(self.u32_of(index, k) as u16);
        }
        a
    }

    /// The mapped bits of `kind`'s assigned PDOs.
    pub fn process_bits(&self, kind: PdoKind) -> u32 {
        self.assignment(kind)
            .pdos()
            .iter()
            .map(|&p| self.mapping(p).bits())
            .sum()
    }

    /// The identity the dictionary was built for.
    pub fn spec(&self) -> &CoeSpec {
        &self.spec
    }

    /// Validates the `n` entries of mapping object `index` as its sub 0 is set to `n`.
    fn validate_mapping(&self, index: u16, n: u8) -> Result<(), AbortCode> {
        let kind = if PdoKind::Rx.is_mapping_object(index) {
            PdoKind::Rx
        } else {
            PdoKind::Tx
        };
        let mut m = PdoMapping::default();
        for k in 1..=n {
            let e = MappingEntry::from_u32(self.u32_of(index, k));
            if !e.is_gap() {
                let Some(o) = DRIVE_OBJECTS
                    .iter()
                    .find(|o| o.index == e.index && e.sub == 0)
                else {
                    return Err(match self.table.info(e.addr()) {
                        Err(code) => code,
                        Ok(_) => AbortCode::OBJECT_CANNOT_BE_MAPPED,
                    });
                };
                if o.kind != kind {
                    return Err(AbortCode::OBJECT_CANNOT_BE_MAPPED);
                }
                if o.data_type.pdo_bits() != Some(u16::from(e.bits)) {
                    return Err(AbortCode::PARAMETER_INCOMPATIBILITY);
                }
            }
            m.push(e).map_err(|e| e.abort_code())?;
        }
        m.validate(MappingLimits {
            max_bits: MAX_PDO_BITS,
            byte_aligned: true,
        })
        .map_err(|e| e.abort_code())
    }

    /// Validates the `n` PDOs of assignment object `index` as its sub 0 is set to `n`.
    fn validate_assignment(&self, index: u16, n: u8) -> Result<(), AbortCode> {
        let kind = if index == RXPDO_ASSIGN {
            PdoKind::Rx
        } else {
            PdoKind::Tx
        };
        let mut a = PdoAssignment::new(kind);
        for k in 1..=n {
            let pdo = self.u32_of(index, k) as u16;
            a.push(pdo).map_err(|e| e.abort_code())?;
            if self.table.info(ObjectAddr::new(pdo, 0)).is_err() {
                return Err(AbortCode::OBJECT_CANNOT_BE_MAPPED);
            }
        }
        Ok(())
    }

    /// CiA 301's rules for the mapping (`0x1600`, `0x1A00`) and assignment objects.
    fn write_pdo_config(&mut self, addr: ObjectAddr, data: &[u8]) -> Result<(), AbortCode> {
        if self.al_state != AL_PRE_OP {
            return Err(AbortCode::CANNOT_TRANSFER_DEVICE_STATE);
        }
        let assignment = matches!(addr.index, RXPDO_ASSIGN | TXPDO_ASSIGN);
        if addr.sub == 0 {
            let n = data.first().copied().unwrap_or(0);
            let cap = if assignment {
                hal::canopen::od::MAX_ASSIGNED
            } else {
                hal::canopen::od::MAX_MAPPED
            };
            if usize::from(n) > cap {
                return Err(AbortCode::VALUE_RANGE_EXCEEDED);
            }
            if assignment {
                self.validate_assignment(addr.index, n)?;
            } else {
                self.validate_mapping(addr.index, n)?;
            }
        } else {
            if self.u8_of(addr.index, 0) != 0 {
                return Err(AbortCode::SUBINDEX_CANNOT_BE_WRITTEN);
            }
            if assignment && usize::from(addr.sub) > hal::canopen::od::MAX_ASSIGNED {
                return Err(AbortCode::SUBINDEX_DOES_NOT_EXIST);
            }
        }
        self.table.write(addr, data)?;
        if addr.sub == 0 {
            self.codec = self.assigned_codec();
        }
        Ok(())
    }
}

/// Whether `index` is one of the drive's mapping objects.
fn is_mapping_object(index: u16) -> bool {
    (0x1600..0x1600 + PDOS_PER_DIRECTION).contains(&index)
        || (0x1A00..0x1A00 + PDOS_PER_DIRECTION).contains(&index)
}

impl ObjectDictionary for DriveOd {
    fn info(&self, addr: ObjectAddr) -> Result<EntryInfo, AbortCode> {
        self.table.info(addr)
    }

    fn read(&self, addr: ObjectAddr, buf: &mut [u8]) -> Result<usize, AbortCode> {
        self.table.read(addr, buf)
    }

    fn write(&mut self, addr: ObjectAddr, data: &[u8]) -> Result<(), AbortCode> {
        if let Some((a, code)) = self.refused
            && a == addr
        {
            return Err(code);
        }
        match addr.index {
            i if is_mapping_object(i) || i == RXPDO_ASSIGN || i == TXPDO_ASSIGN => {
                self.write_pdo_config(addr, data)
            }
            0x6060 => {
                self.table.write(addr, data)?;
                let mode = i8::from_le_bytes([data[0]]);
                self.table
                    .set(ObjectAddr::new(0x6061, 0), Value::Integer8(mode))
            }
            _ => self.table.write(addr, data),
        }
    }
}

/// The bytes one reply may take in the send mailbox (SM1) besides its headers: the emulator
/// answers in 8-byte SDO frames, the CiA 301 form every CoE master takes.
const SDO_REPLY: usize = hal::canopen::sdo::SDO_FRAME;

/// A slave's CoE endpoint: its object dictionary, SDO server and mailbox counter.
#[derive(Debug, Clone)]
pub struct CoeSlave {
    od: DriveOd,
    server: SdoServer,
    counter: u8,
}

impl CoeSlave {
    pub fn new(spec: CoeSpec) -> Self {
        Self {
            od: DriveOd::new(spec),
            server: SdoServer::new(),
            counter: 0,
        }
    }

    pub fn od(&self) -> &DriveOd {
        &self.od
    }

    pub fn od_mut(&mut self) -> &mut DriveOd {
        &mut self.od
    }

    /// Answers the mailbox `request` (the SM0 area) into `reply` (the SM1 area, cleared
    /// first) in AL state `al_state`. Returns whether there is a reply to send (a client's
    /// SDO abort gets none).
    pub fn handle(&mut self, request: &[u8], reply: &mut [u8], al_state: u8) -> bool {
        reply.fill(0);
        self.od.set_al_state(al_state);
        let msg = match coe::decode(request) {
            Ok(m) => m,
            Err(coe::CoeError::NotCoe(_)) => {
                return self.mailbox_error(reply, mbx_error::SERVICE_NOT_SUPPORTED);
            }
            Err(coe::CoeError::Short { .. }) => {
                return self.mailbox_error(reply, mbx_error::SIZE_TOO_SHORT);
            }
            Err(coe::CoeError::Length { .. }) => {
                return self.mailbox_error(reply, mbx_error::INVALID_HEADER);
            }
        };
        if msg.coe.service != CoeService::SdoRequest {
            return self.mailbox_error(reply, mbx_error::SERVICE_NOT_SUPPORTED);
        }
        if msg.payload.len() < hal::canopen::sdo::SDO_FRAME {
            return self.mailbox_error(reply, mbx_error::SIZE_TOO_SHORT);
        }
        let mut sdo = [0u8; SDO_REPLY];
        let n = self.server.handle(&mut self.od, msg.payload, &mut sdo);
        if n == 0 {
            return false;
        }
        self.counter = coe::next_counter(self.counter);
        let service = coe::sdo_service(sdo[0], true);
        coe::encode(reply, self.counter, service, &sdo[..n]).is_ok()
    }

    /// A mailbox error reply (type 0: service 1, then the detail code).
    fn mailbox_error(&mut self, reply: &mut [u8], detail: u16) -> bool {
        if reply.len() < MAILBOX_HEADER + 4 {
            return false;
        }
        let h = MailboxHeader {
            length: 4,
            address: 0,
            channel: 0,
            priority: 0,
            mailbox_type: mailbox_type::ERROR,
            counter: 0,
        };
        if h.encode(reply).is_err() {
            return false;
        }
        reply[6..8].copy_from_slice(&1u16.to_le_bytes());
        reply[8..10].copy_from_slice(&detail.to_le_bytes());
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(defaults: DriveDefaults) -> CoeSpec {
        let (rxpdo, txpdo) = defaults.pdos();
        CoeSpec {
            identity: SlaveIdentity::SIM_DRIVE,
            revision: 1,
            serial: 7,
            name: "vservo sim CiA402 drive",
            rxpdo,
            txpdo,
        }
    }

    #[test]
    fn the_vendor_default_is_not_the_hal_layout() {
        let od = DriveOd::new(spec(DriveDefaults::HalLayout));
        assert_eq!(od.process_bits(PdoKind::Rx), 64);
        assert_eq!(od.process_bits(PdoKind::Tx), 14 * 8);
        assert_eq!(od.codec(), Some(DriveCodec::sim()));
        let od = DriveOd::new(spec(DriveDefaults::default()));
        assert_eq!(od.process_bits(PdoKind::Rx), 6 * 8);
        assert_eq!(od.process_bits(PdoKind::Tx), 10 * 8);
        let c = od.codec().expect("a valid image");
        assert_eq!((c.output_bytes, c.input_bytes), (6, 10));
        assert_eq!(c.offset(0x6077), Some(6));
        assert_eq!(
            c.missing(),
            [
                "0x6060 modes of operation",
                "0x606c velocity actual value",
                "0x603f error code"
            ]
        );
    }

    #[test]
    fn remapping_follows_cia_301_and_only_in_pre_op() {
        let mut od = DriveOd::new(spec(DriveDefaults::Vendor));
        let a = |sub| ObjectAddr::new(0x1A00, sub);
        od.set_al_state(0x04);
        assert_eq!(
            od.write(a(0), &[0]),
            Err(AbortCode::CANNOT_TRANSFER_DEVICE_STATE)
        );
        od.set_al_state(AL_PRE_OP);
        assert_eq!(
            od.write(a(1), &0x6041_0010u32.to_le_bytes()),
            Err(AbortCode::SUBINDEX_CANNOT_BE_WRITTEN),
            "sub 0 must be 0 first"
        );
        for (d, sub, n) in PdoMapping::of(&DRIVE_TXPDO)
            .downloads(0x1A00)
            .map(|(a, d, n)| (d, a.sub, n))
            .collect::<Vec<_>>()
        {
            od.write(a(sub), &d[..n]).expect("CiA 301 sequence");
        }
        assert_eq!(od.codec().map(|c| c.input_bytes), Some(14));
        assert_eq!(od.codec().and_then(|c| c.offset(0x603F)), Some(12));
        // An RxPDO object in a TxPDO, a wrong length, an unknown object.
        od.write(a(0), &[0]).expect("invalidate");
        od.write(a(1), &0x6040_0010u32.to_le_bytes())
            .expect("entry");
        assert_eq!(
            od.write(a(0), &[1]),
            Err(AbortCode::OBJECT_CANNOT_BE_MAPPED)
        );
        od.write(a(1), &0x6041_0020u32.to_le_bytes())
            .expect("entry");
        assert_eq!(
            od.write(a(0), &[1]),
            Err(AbortCode::PARAMETER_INCOMPATIBILITY)
        );
        od.write(a(1), &0x2222_0010u32.to_le_bytes())
            .expect("entry");
        assert_eq!(od.write(a(0), &[1]), Err(AbortCode::OBJECT_DOES_NOT_EXIST));
        assert_eq!(od.write(a(0), &[65]), Err(AbortCode::VALUE_RANGE_EXCEEDED));
        // The assignment takes mapping objects of its kind only.
        let s = |sub| ObjectAddr::new(TXPDO_ASSIGN, sub);
        od.write(s(0), &[0]).expect("invalidate");
        od.write(s(1), &0x1600u16.to_le_bytes()).expect("entry");
        assert_eq!(
            od.write(s(0), &[1]),
            Err(AbortCode::OBJECT_CANNOT_BE_MAPPED)
        );
    }

    #[test]
    fn a_mode_written_shows_in_the_display() {
        let mut od = DriveOd::new(spec(DriveDefaults::HalLayout));
        od.write(ObjectAddr::new(0x6060, 0), &[9]).expect("rw");
        assert_eq!(od.get(ObjectAddr::new(0x6061, 0)), Some(Value::Integer8(9)));
    }

    #[test]
    fn a_mailbox_that_is_not_coe_gets_a_mailbox_error() {
        let mut c = CoeSlave::new(spec(DriveDefaults::HalLayout));
        let mut req = [0u8; 32];
        coe::encode(
            &mut req,
            1,
            CoeService::SdoRequest,
            &[0x40, 0x00, 0x10, 0, 0, 0, 0, 0],
        )
        .expect("fits");
        let mut reply = [0u8; 32];
        assert!(c.handle(&req, &mut reply, AL_PRE_OP));
        let m = coe::decode(&reply).expect("CoE");
        assert_eq!(m.coe.service, CoeService::SdoResponse);
        assert_eq!(m.payload[0], 0x43, "expedited, 4 bytes");
        assert_eq!(&m.payload[4..8], &0x0002_0192u32.to_le_bytes());
        req[5] = (req[5] & 0xF0) | mailbox_type::FOE;
        assert!(c.handle(&req, &mut reply, AL_PRE_OP));
        assert_eq!(reply[5] & 0x0F, mailbox_type::ERROR);
        assert_eq!(
            u16::from_le_bytes([reply[8], reply[9]]),
            mbx_error::SERVICE_NOT_SUPPORTED
        );
    }
}
