//! Object dictionary types of CiA 301: object addresses, data types, typed values, the
//! [`ObjectDictionary`] an SDO server answers from, an in-memory [`ObjectTable`], and the PDO
//! mapping and assignment objects (0x1600.., 0x1A00.., 0x1C12, 0x1C13).
//!
//! Everything here is pure logic: no I/O, and nothing allocates except building an
//! [`ObjectTable`] (construction time, never the cyclic path).

use super::sdo::AbortCode;

/// One entry of an object dictionary: object index and subindex.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ObjectAddr {
    pub index: u16,
    pub sub: u8,
}

impl ObjectAddr {
    pub const fn new(index: u16, sub: u8) -> Self {
        Self { index, sub }
    }
}

impl core::fmt::Display for ObjectAddr {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{:#06x}:{:02x}", self.index, self.sub)
    }
}

/// The CiA 301 static data types an object can have (object dictionary indices 0x0001..).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DataType {
    Boolean,
    Integer8,
    Integer16,
    Integer32,
    Integer64,
    Unsigned8,
    Unsigned16,
    Unsigned32,
    Unsigned64,
    Real32,
    Real64,
    VisibleString,
    OctetString,
}

impl DataType {
    /// The data type's code (its object dictionary index, CiA 301 table 44).
    pub const fn code(self) -> u16 {
        match self {
            Self::Boolean => 0x0001,
            Self::Integer8 => 0x0002,
            Self::Integer16 => 0x0003,
            Self::Integer32 => 0x0004,
            Self::Unsigned8 => 0x0005,
            Self::Unsigned16 => 0x0006,
            Self::Unsigned32 => 0x0007,
            Self::Real32 => 0x0008,
            Self::VisibleString => 0x0009,
            Self::OctetString => 0x000A,
            Self::Real64 => 0x0011,
            Self::Integer64 => 0x0015,
            Self::Unsigned64 => 0x001B,
        }
    }

    /// The data type of a code, `None` for codes not listed here.
    pub const fn from_code(code: u16) -> Option<Self> {
        Some(match code {
            0x0001 => Self::Boolean,
            0x0002 => Self::Integer8,
            0x0003 => Self::Integer16,
            0x0004 => Self::Integer32,
            0x0005 => Self::Unsigned8,
            0x0006 => Self::Unsigned16,
            0x0007 => Self::Unsigned32,
            0x0008 => Self::Real32,
            0x0009 => Self::VisibleString,
            0x000A => Self::OctetString,
            0x0011 => Self::Real64,
            0x0015 => Self::Integer64,
            0x001B => Self::Unsigned64,
            _ => return None,
        })
    }

    /// Bytes of a value over SDO; `None` for the strings (their length is the value's).
    pub const fn size(self) -> Option<usize> {
        match self {
            Self::Boolean | Self::Integer8 | Self::Unsigned8 => Some(1),
            Self::Integer16 | Self::Unsigned16 => Some(2),
            Self::Integer32 | Self::Unsigned32 | Self::Real32 => Some(4),
            Self::Integer64 | Self::Unsigned64 | Self::Real64 => Some(8),
            Self::VisibleString | Self::OctetString => None,
        }
    }

    /// Bits of a value when mapped into a PDO (a BOOLEAN maps as one bit).
    pub const fn pdo_bits(self) -> Option<u16> {
        match (self, self.size()) {
            (Self::Boolean, _) => Some(1),
            (_, Some(n)) => Some(8 * n as u16),
            (_, None) => None,
        }
    }
}

/// A typed value, borrowing the bytes of the strings (nothing allocates).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value<'a> {
    Boolean(bool),
    Integer8(i8),
    Integer16(i16),
    Integer32(i32),
    Integer64(i64),
    Unsigned8(u8),
    Unsigned16(u16),
    Unsigned32(u32),
    Unsigned64(u64),
    Real32(f32),
    Real64(f64),
    VisibleString(&'a str),
    OctetString(&'a [u8]),
}

impl<'a> Value<'a> {
    /// The value's data type.
    pub const fn data_type(&self) -> DataType {
        match self {
            Self::Boolean(_) => DataType::Boolean,
            Self::Integer8(_) => DataType::Integer8,
            Self::Integer16(_) => DataType::Integer16,
            Self::Integer32(_) => DataType::Integer32,
            Self::Integer64(_) => DataType::Integer64,
            Self::Unsigned8(_) => DataType::Unsigned8,
            Self::Unsigned16(_) => DataType::Unsigned16,
            Self::Unsigned32(_) => DataType::Unsigned32,
            Self::Unsigned64(_) => DataType::Unsigned64,
            Self::Real32(_) => DataType::Real32,
            Self::Real64(_) => DataType::Real64,
            Self::VisibleString(_) => DataType::VisibleString,
            Self::OctetString(_) => DataType::OctetString,
        }
    }

    /// Writes the value's little-endian wire form into `out`; returns its length.
    ///
    /// # Errors
    /// [`AbortCode::LENGTH_TOO_HIGH`] when `out` is too short for it.
    pub fn encode(&self, out: &mut [u8]) -> Result<usize, AbortCode> {
        let mut small = [0u8; 8];
        let bytes: &[u8] = match *self {
            Self::Boolean(b) => {
                small[0] = u8::from(b);
                &small[..1]
            }
            Self::Integer8(v) => put(&mut small, &v.to_le_bytes()),
            Self::Integer16(v) => put(&mut small, &v.to_le_bytes()),
            Self::Integer32(v) => put(&mut small, &v.to_le_bytes()),
            Self::Integer64(v) => put(&mut small, &v.to_le_bytes()),
            Self::Unsigned8(v) => put(&mut small, &v.to_le_bytes()),
            Self::Unsigned16(v) => put(&mut small, &v.to_le_bytes()),
            Self::Unsigned32(v) => put(&mut small, &v.to_le_bytes()),
            Self::Unsigned64(v) => put(&mut small, &v.to_le_bytes()),
            Self::Real32(v) => put(&mut small, &v.to_le_bytes()),
            Self::Real64(v) => put(&mut small, &v.to_le_bytes()),
            Self::VisibleString(s) => s.as_bytes(),
            Self::OctetString(b) => b,
        };
        let dst = out
            .get_mut(..bytes.len())
            .ok_or(AbortCode::LENGTH_TOO_HIGH)?;
        dst.copy_from_slice(bytes);
        Ok(bytes.len())
    }

    /// Reads a value of `data_type` from its wire form.
    ///
    /// # Errors
    /// [`AbortCode::TYPE_MISMATCH`] when `bytes` is not the type's size, or a VISIBLE_STRING
    /// is not UTF-8 (ISO 646 is its subset); [`AbortCode::VALUE_RANGE_EXCEEDED`] for a
    /// BOOLEAN other than 0 or 1.
    pub fn decode(data_type: DataType, bytes: &'a [u8]) -> Result<Self, AbortCode> {
        if let Some(n) = data_type.size()
            && bytes.len() != n
        {
            return Err(AbortCode::TYPE_MISMATCH);
        }
        let b8 = |b: &[u8]| {
            let mut a = [0u8; 8];
            a[..b.len()].copy_from_slice(b);
            a
        };
        let a = b8(bytes.get(..bytes.len().min(8)).unwrap_or(&[]));
        let [a0, a1, a2, a3, ..] = a;
        Ok(match data_type {
            DataType::Boolean => match a0 {
                0 => Self::Boolean(false),
                1 => Self::Boolean(true),
                _ => return Err(AbortCode::VALUE_RANGE_EXCEEDED),
            },
            DataType::Integer8 => Self::Integer8(i8::from_le_bytes([a0])),
            DataType::Integer16 => Self::Integer16(i16::from_le_bytes([a0, a1])),
            DataType::Integer32 => Self::Integer32(i32::from_le_bytes([a0, a1, a2, a3])),
            DataType::Integer64 => Self::Integer64(i64::from_le_bytes(a)),
            DataType::Unsigned8 => Self::Unsigned8(a0),
            DataType::Unsigned16 => Self::Unsigned16(u16::from_le_bytes([a0, a1])),
            DataType::Unsigned32 => Self::Unsigned32(u32::from_le_bytes([a0, a1, a2, a3])),
            DataType::Unsigned64 => Self::Unsigned64(u64::from_le_bytes(a)),
            DataType::Real32 => Self::Real32(f32::from_le_bytes([a0, a1, a2, a3])),
            DataType::Real64 => Self::Real64(f64::from_le_bytes(a)),
            DataType::VisibleString => Self::VisibleString(
                core::str::from_utf8(bytes).map_err(|_| AbortCode::TYPE_MISMATCH)?,
            ),
            DataType::OctetString => Self::OctetString(bytes),
        })
    }
}

fn put<'b>(small: &'b mut [u8; 8], bytes: &[u8]) -> &'b [u8] {
    small[..bytes.len()].copy_from_slice(bytes);
    &small[..bytes.len()]
}

/// Who may read and write an entry over SDO.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    ReadOnly,
    WriteOnly,
    ReadWrite,
    /// Read-only, and the value never changes (identity, device type).
    Const,
}

impl Access {
    pub const fn readable(self) -> bool {
        !matches!(self, Self::WriteOnly)
    }
    pub const fn writable(self) -> bool {
        matches!(self, Self::WriteOnly | Self::ReadWrite)
    }
}

/// What an SDO server needs to know of an entry before it reads or writes it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EntryInfo {
    pub data_type: DataType,
    pub access: Access,
    /// The most bytes a string entry holds (the type's size for the other types).
    pub capacity: usize,
}

/// An object dictionary as an SDO server sees it.
///
/// # Contract
/// - `info` fails with [`AbortCode::OBJECT_DOES_NOT_EXIST`] for an index the dictionary does
///   not have and [`AbortCode::SUBINDEX_DOES_NOT_EXIST`] for a missing subindex of one it has.
/// - `read` writes the entry's current wire form (little-endian) into `buf` and returns its
///   length; `buf` holds at least `info(addr).capacity` bytes.
/// - `write` is called with data whose length the server has checked against the entry's
///   type (fixed types: exactly their size; strings: at most `capacity`); it may still refuse
///   the value (range, device state) with the matching abort code. It must not change the
///   entry when it fails.
pub trait ObjectDictionary {
    /// The entry's type and access.
    ///
    /// # Errors
    /// See the trait's contract.
    fn info(&self, addr: ObjectAddr) -> Result<EntryInfo, AbortCode>;
    /// The entry's value.
    ///
    /// # Errors
    /// See the trait's contract.
    fn read(&self, addr: ObjectAddr, buf: &mut [u8]) -> Result<usize, AbortCode>;
    /// Sets the entry's value.
    ///
    /// # Errors
    /// See the trait's contract.
    fn write(&mut self, addr: ObjectAddr, data: &[u8]) -> Result<(), AbortCode>;
}

/// One entry of an [`ObjectTable`].
#[derive(Debug, Clone, PartialEq, Eq)]
struct TableEntry {
    addr: ObjectAddr,
    info: EntryInfo,
    value: Vec<u8>,
}

/// An object dictionary in memory: entries with their types, access and values, kept sorted
/// by address. Building it allocates; reads and writes do not (a string keeps its capacity).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ObjectTable {
    entries: Vec<TableEntry>,
}

impl ObjectTable {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds (or replaces) an entry with a fixed-size or string value; a string entry holds at
    /// most `capacity` bytes (at least the initial value's).
    pub fn insert(&mut self, addr: ObjectAddr, access: Access, value: Value<'_>, capacity: usize) {
        let data_type = value.data_type();
        let mut buf = [0u8; 8];
        let bytes: Vec<u8> = match value {
            Value::VisibleString(s) => s.as_bytes().to_vec(),
            Value::OctetString(b) => b.to_vec(),
            v => {
                let n = v.encode(&mut buf).unwrap_or(0);
                buf[..n].to_vec()
            }
        };
        let capacity = data_type.size().unwrap_or(capacity.max(bytes.len()));
        let mut value = Vec::with_capacity(capacity);
        value.extend_from_slice(&bytes);
        let e = TableEntry {
            addr,
            info: EntryInfo {
                data_type,
                access,
                capacity,
            },
            value,
        };
        match self.entries.binary_search_by_key(&addr, |e| e.addr) {
            Ok(k) => self.entries[k] = e,
            Err(k) => self.entries.insert(k, e),
        }
    }

    /// Builder form of [`ObjectTable::insert`] for fixed-size values.
    #[must_use]
    pub fn with(mut self, index: u16, sub: u8, access: Access, value: Value<'_>) -> Self {
        self.insert(ObjectAddr::new(index, sub), access, value, 0);
        self
    }

    /// The entry's value as a typed [`Value`], `None` if there is no such entry.
    pub fn get(&self, addr: ObjectAddr) -> Option<Value<'_>> {
        let e = self.find(addr).ok()?;
        Value::decode(e.info.data_type, &e.value).ok()
    }

    /// Sets an entry's value regardless of its access (the device's own side).
    ///
    /// # Errors
    /// As [`ObjectDictionary::write`] for a value of the wrong type or length.
    pub fn set(&mut self, addr: ObjectAddr, value: Value<'_>) -> Result<(), AbortCode> {
        let k = self.position(addr)?;
        if value.data_type() != self.entries[k].info.data_type {
            return Err(AbortCode::TYPE_MISMATCH);
        }
        let mut buf = [0u8; 8];
        let bytes: &[u8] = match value {
            Value::VisibleString(s) => s.as_bytes(),
            Value::OctetString(b) => b,
            v => {
                let n = v.encode(&mut buf)?;
                &buf[..n]
            }
        };
        self.store(k, bytes)
    }

    fn store(&mut self, k: usize, bytes: &[u8]) -> Result<(), AbortCode> {
        let e = &mut self.entries[k];
        if bytes.len() > e.info.capacity {
            return Err(AbortCode::LENGTH_TOO_HIGH);
        }
        e.value.clear();
        e.value.extend_from_slice(bytes);
        Ok(())
    }

    fn position(&self, addr: ObjectAddr) -> Result<usize, AbortCode> {
        self.entries
            .binary_search_by_key(&addr, |e| e.addr)
            .map_err(|k| {
                // Sorted by (index, sub): another subindex of the index sits next to `k`.
                let near = |i: usize| {
                    self.entries
                        .get(i)
                        .is_some_and(|e| e.addr.index == addr.index)
                };
                if near(k) || k.checked_sub(1).is_some_and(near) {
                    AbortCode::SUBINDEX_DOES_NOT_EXIST
                } else {
                    AbortCode::OBJECT_DOES_NOT_EXIST
                }
            })
    }

    fn find(&self, addr: ObjectAddr) -> Result<&TableEntry, AbortCode> {
        self.position(addr).map(|k| &self.entries[k])
    }
}

impl ObjectDictionary for ObjectTable {
    fn info(&self, addr: ObjectAddr) -> Result<EntryInfo, AbortCode> {
        self.find(addr).map(|e| e.info)
    }

    fn read(&self, addr: ObjectAddr, buf: &mut [u8]) -> Result<usize, AbortCode> {
        let e = self.find(addr)?;
        let dst = buf
            .get_mut(..e.value.len())
            .ok_or(AbortCode::LENGTH_TOO_HIGH)?;
        dst.copy_from_slice(&e.value);
        Ok(e.value.len())
    }

    fn write(&mut self, addr: ObjectAddr, data: &[u8]) -> Result<(), AbortCode> {
        let k = self.position(addr)?;
        let info = self.entries[k].info;
        if !info.access.writable() {
            return Err(AbortCode::WRITE_READ_ONLY);
        }
        // Validates the type (a BOOLEAN of 2, a VISIBLE_STRING that is not text).
        Value::decode(info.data_type, data)?;
        self.store(k, data)
    }
}

/// The first RxPDO mapping object (master to device).
pub const RXPDO_MAPPING_BASE: u16 = 0x1600;
/// The first TxPDO mapping object (device to master).
pub const TXPDO_MAPPING_BASE: u16 = 0x1A00;
/// The sync manager communication types object (ETG.1000.6): 1 mailbox out, 2 mailbox in,
/// 3 outputs, 4 inputs.
pub const SM_COMM_TYPE: u16 = 0x1C00;
/// The RxPDO assignment of SM2 (ETG.1000.6).
pub const RXPDO_ASSIGN: u16 = 0x1C12;
/// The TxPDO assignment of SM3 (ETG.1000.6).
pub const TXPDO_ASSIGN: u16 = 0x1C13;

/// The most entries one PDO maps (CiA 301: subindices 1..=64).
pub const MAX_MAPPED: usize = 64;
/// The most PDOs one assignment object lists here.
pub const MAX_ASSIGNED: usize = 8;

/// One mapped object of a PDO mapping, the CiA 301 u32 `0xIIIISSLL`: index, subindex, bit
/// length. Index 0 (or a data type index 0x0001..=0x0007, CiA 301 "dummy mapping") is a gap.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct MappingEntry {
    pub index: u16,
    pub sub: u8,
    pub bits: u8,
}

impl MappingEntry {
    pub const fn new(index: u16, sub: u8, bits: u8) -> Self {
        Self { index, sub, bits }
    }

    /// A gap of `bits` bits.
    pub const fn gap(bits: u8) -> Self {
        Self::new(0, 0, bits)
    }

    /// The CiA 301 encoding `0xIIIISSLL`.
    pub const fn to_u32(self) -> u32 {
        (self.index as u32) << 16 | (self.sub as u32) << 8 | self.bits as u32
    }

    /// Decodes `0xIIIISSLL` (every u32 is an entry; validity is [`PdoMapping::validate`]'s).
    pub const fn from_u32(v: u32) -> Self {
        Self {
            index: (v >> 16) as u16,
            sub: (v >> 8) as u8,
            bits: v as u8,
        }
    }

    /// Whether the entry is a gap (index 0 or a dummy-mapping data type index).
    pub const fn is_gap(self) -> bool {
        self.index <= 0x0007
    }

    pub const fn addr(self) -> ObjectAddr {
        ObjectAddr::new(self.index, self.sub)
    }
}

impl From<crate::ethercat::PdoEntry> for MappingEntry {
    fn from(e: crate::ethercat::PdoEntry) -> Self {
        Self::new(e.index, e.subindex, e.bits)
    }
}

/// Why a PDO mapping or assignment is refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum MappingError {
    #[error("PDO mapping: more than {max} entries")]
    TooManyEntries { max: usize },
    #[error("PDO mapping: {bits} bits, at most {max_bits} fit")]
    TooLong { bits: u32, max_bits: u32 },
    #[error("PDO mapping: entry {position} ({entry:#010x}) has a length of 0 bits")]
    ZeroLength { position: usize, entry: u32 },
    #[error("PDO mapping: entry {position} ({entry:#010x}) is not a whole number of bytes")]
    NotByteAligned { position: usize, entry: u32 },
    #[error("PDO assignment: {pdo:#06x} is not a {kind} mapping object ({range})")]
    WrongPdoIndex {
        pdo: u16,
        kind: &'static str,
        range: &'static str,
    },
    #[error("PDO assignment: more than {max} PDOs")]
    TooManyPdos { max: usize },
}

impl MappingError {
    /// The SDO abort code a device answers a write with that makes the mapping invalid.
    pub const fn abort_code(&self) -> AbortCode {
        match self {
            Self::TooManyEntries { .. } | Self::TooManyPdos { .. } => {
                AbortCode::VALUE_RANGE_EXCEEDED
            }
            Self::TooLong { .. } => AbortCode::PDO_LENGTH_EXCEEDED,
            Self::ZeroLength { .. } | Self::NotByteAligned { .. } => {
                AbortCode::PARAMETER_INCOMPATIBILITY
            }
            Self::WrongPdoIndex { .. } => AbortCode::OBJECT_CANNOT_BE_MAPPED,
        }
    }
}

/// Limits a device puts on a PDO mapping.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MappingLimits {
    /// The most bits of one PDO (CiA 301 on CAN: 64; EtherCAT devices allow more).
    pub max_bits: u32,
    /// Every entry a whole number of bytes (so every entry starts on a byte boundary), as
    /// the byte-granular process data of this stack requires.
    pub byte_aligned: bool,
}

impl MappingLimits {
    /// CAN's 8-byte frames.
    pub const CAN: Self = Self {
        max_bits: 64,
        byte_aligned: false,
    };
}

/// One PDO's mapping (the entries of a 0x16xx or 0x1Axx object), fixed capacity.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PdoMapping {
    entries: [MappingEntry; MAX_MAPPED],
    len: u8,
}

impl Default for PdoMapping {
    fn default() -> Self {
        Self {
            entries: [MappingEntry::gap(0); MAX_MAPPED],
            len: 0,
        }
    }
}

impl PdoMapping {
    /// A mapping of `entries`.
    ///
    /// # Errors
    /// [`MappingError::TooManyEntries`] past [`MAX_MAPPED`].
    pub fn from_entries(entries: &[MappingEntry]) -> Result<Self, MappingError> {
        let mut m = Self::default();
        for &e in entries {
            m.push(e)?;
        }
        Ok(m)
    }

    /// The mapping of one of [`crate::ethercat`]'s fixed PDOs.
    pub fn of(pdo: &crate::ethercat::Pdo) -> Self {
        let mut m = Self::default();
        for (slot, e) in m.entries.iter_mut().zip(pdo.entries) {
            *slot = (*e).into();
        }
        m.len = pdo.entries.len().min(MAX_MAPPED) as u8;
        m
    }

    /// Appends an entry.
    ///
    /// # Errors
    /// [`MappingError::TooManyEntries`] past [`MAX_MAPPED`].
    pub fn push(&mut self, e: MappingEntry) -> Result<(), MappingError> {
        let slot = self
            .entries
            .get_mut(usize::from(self.len))
            .ok_or(MappingError::TooManyEntries { max: MAX_MAPPED })?;
        *slot = e;
        self.len += 1;
        Ok(())
    }

    pub fn entries(&self) -> &[MappingEntry] {
        &self.entries[..usize::from(self.len)]
    }

    pub fn len(&self) -> usize {
        usize::from(self.len)
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Total bits mapped.
    pub fn bits(&self) -> u32 {
        self.entries().iter().map(|e| u32::from(e.bits)).sum()
    }

    /// Checks the mapping against a device's limits.
    ///
    /// # Errors
    /// The first [`MappingError`] found: a 0-bit entry, an entry not a whole number of bytes
    /// (with `byte_aligned`), then the total length.
    pub fn validate(&self, limits: MappingLimits) -> Result<(), MappingError> {
        for (position, e) in self.entries().iter().enumerate() {
            let entry = e.to_u32();
            if e.bits == 0 {
                return Err(MappingError::ZeroLength { position, entry });
            }
            if limits.byte_aligned && e.bits % 8 != 0 {
                return Err(MappingError::NotByteAligned { position, entry });
            }
        }
        let bits = self.bits();
        if bits > limits.max_bits {
            return Err(MappingError::TooLong {
                bits,
                max_bits: limits.max_bits,
            });
        }
        Ok(())
    }

    /// The SDO downloads that set this mapping into object `pdo` the CiA 301 way: subindex 0
    /// to 0 (the mapping invalid), each entry, then subindex 0 to the entry count.
    pub fn downloads(&self, pdo: u16) -> impl Iterator<Item = (ObjectAddr, [u8; 4], usize)> + '_ {
        let n = self.len;
        core::iter::once((ObjectAddr::new(pdo, 0), [0u8; 4], 1))
            .chain(self.entries().iter().enumerate().map(move |(k, e)| {
                (
                    ObjectAddr::new(pdo, k as u8 + 1),
                    e.to_u32().to_le_bytes(),
                    4,
                )
            }))
            .chain(core::iter::once((ObjectAddr::new(pdo, 0), [n, 0, 0, 0], 1)))
    }
}

/// Which direction a PDO carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PdoKind {
    /// Master to device (outputs), mapping objects 0x1600..=0x17FF, assigned in 0x1C12.
    Rx,
    /// Device to master (inputs), mapping objects 0x1A00..=0x1BFF, assigned in 0x1C13.
    Tx,
}

impl PdoKind {
    /// The assignment object of the kind's sync manager (SM2 outputs, SM3 inputs).
    pub const fn assign_index(self) -> u16 {
        match self {
            Self::Rx => RXPDO_ASSIGN,
            Self::Tx => TXPDO_ASSIGN,
        }
    }

    /// Whether `index` is a mapping object of this kind.
    pub const fn is_mapping_object(self, index: u16) -> bool {
        match self {
            Self::Rx => index >= 0x1600 && index <= 0x17FF,
            Self::Tx => index >= 0x1A00 && index <= 0x1BFF,
        }
    }

    const fn names(self) -> (&'static str, &'static str) {
        match self {
            Self::Rx => ("RxPDO", "0x1600..=0x17FF"),
            Self::Tx => ("TxPDO", "0x1A00..=0x1BFF"),
        }
    }
}

/// The PDOs a sync manager carries (the entries of 0x1C12 or 0x1C13), fixed capacity.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PdoAssignment {
    kind: PdoKind,
    pdos: [u16; MAX_ASSIGNED],
    len: u8,
}

impl PdoAssignment {
    /// An empty assignment of `kind`.
    pub const fn new(kind: PdoKind) -> Self {
        Self {
            kind,
            pdos: [0; MAX_ASSIGNED],
            len: 0,
        }
    }

    /// An assignment of `pdos`.
    ///
    /// # Errors
    /// As [`PdoAssignment::push`].
    pub fn from_pdos(kind: PdoKind, pdos: &[u16]) -> Result<Self, MappingError> {
        let mut a = Self::new(kind);
        for &p in pdos {
            a.push(p)?;
        }
        Ok(a)
    }

    /// Appends a PDO.
    ///
    /// # Errors
    /// [`MappingError::WrongPdoIndex`] for an object that is not a mapping object of the
    /// assignment's kind, [`MappingError::TooManyPdos`] past [`MAX_ASSIGNED`].
    pub fn push(&mut self, pdo: u16) -> Result<(), MappingError> {
        if !self.kind.is_mapping_object(pdo) {
            let (kind, range) = self.kind.names();
            return Err(MappingError::WrongPdoIndex { pdo, kind, range });
        }
        let slot = self
            .pdos
            .get_mut(usize::from(self.len))
            .ok_or(MappingError::TooManyPdos { max: MAX_ASSIGNED })?;
        *slot = pdo;
        self.len += 1;
        Ok(())
    }

    pub const fn kind(&self) -> PdoKind {
        self.kind
    }

    pub fn pdos(&self) -> &[u16] {
        &self.pdos[..usize::from(self.len)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_mapping_entry_is_index_sub_length() {
        let e = MappingEntry::new(0x6041, 0x00, 16);
        assert_eq!(e.to_u32(), 0x6041_0010);
        assert_eq!(
            MappingEntry::from_u32(0x6000_0320),
            MappingEntry::new(0x6000, 3, 32)
        );
        assert!(MappingEntry::gap(8).is_gap());
        assert!(!e.is_gap());
    }

    #[test]
    fn the_fixed_drive_pdos_are_valid_mappings_of_their_sizes() {
        let limits = MappingLimits {
            max_bits: 8 * 32,
            byte_aligned: true,
        };
        let rx = PdoMapping::of(&crate::ethercat::DRIVE_RXPDO);
        assert_eq!(rx.bits(), 64);
        rx.validate(limits).expect("valid");
        let tx = PdoMapping::of(&crate::ethercat::DRIVE_TXPDO);
        assert_eq!(tx.bits() / 8, crate::ethercat::DRIVE_INPUT_BYTES as u32);
        assert_eq!(tx.entries()[0].to_u32(), 0x6041_0010);
    }

    #[test]
    fn mappings_past_the_limits_are_refused_with_their_abort_codes() {
        let m = PdoMapping::from_entries(&[MappingEntry::new(0x6064, 0, 32); 3]).expect("3");
        let e = m.validate(MappingLimits::CAN).expect_err("96 bits on CAN");
        assert_eq!(
            e,
            MappingError::TooLong {
                bits: 96,
                max_bits: 64
            }
        );
        assert_eq!(e.abort_code(), AbortCode::PDO_LENGTH_EXCEEDED);
        let m = PdoMapping::from_entries(&[
            MappingEntry::new(0x6040, 0, 16),
            MappingEntry::new(0x2000, 1, 1),
        ])
        .expect("2");
        m.validate(MappingLimits::CAN)
            .expect("bits are fine on CAN");
        let aligned = MappingLimits {
            max_bits: 1024,
            byte_aligned: true,
        };
        let e = m.validate(aligned).expect_err("one bit");
        assert_eq!(
            e,
            MappingError::NotByteAligned {
                position: 1,
                entry: 0x2000_0101
            }
        );
        assert!(e.to_string().contains("0x20000101"), "{e}");
        let m = PdoMapping::from_entries(&[MappingEntry::new(0x6040, 0, 0)]).expect("1");
        assert!(matches!(
            m.validate(aligned),
            Err(MappingError::ZeroLength { .. })
        ));
        let mut m = PdoMapping::default();
        for _ in 0..MAX_MAPPED {
            m.push(MappingEntry::gap(8)).expect("room");
        }
        assert_eq!(
            m.push(MappingEntry::gap(8)),
            Err(MappingError::TooManyEntries { max: 64 })
        );
    }

    #[test]
    fn assignments_take_only_mapping_objects_of_their_kind() {
        let a = PdoAssignment::from_pdos(PdoKind::Tx, &[0x1A00, 0x1A01]).expect("tx");
        assert_eq!(a.pdos(), &[0x1A00, 0x1A01]);
        let e = PdoAssignment::from_pdos(PdoKind::Rx, &[0x1A00]).expect_err("a TxPDO");
        assert_eq!(e.abort_code(), AbortCode::OBJECT_CANNOT_BE_MAPPED);
        assert!(e.to_string().contains("0x1a00 is not a RxPDO"), "{e}");
        assert_eq!(PdoKind::Rx.assign_index(), 0x1C12);
    }

    #[test]
    fn the_download_sequence_invalidates_then_sets_the_count() {
        let m = PdoMapping::from_entries(&[
            MappingEntry::new(0x6040, 0, 16),
            MappingEntry::new(0x60FF, 0, 32),
        ])
        .expect("2");
        let d: Vec<_> = m.downloads(0x1600).collect();
        assert_eq!(d.len(), 4);
        assert_eq!(d[0], (ObjectAddr::new(0x1600, 0), [0, 0, 0, 0], 1));
        assert_eq!(
            d[2],
            (ObjectAddr::new(0x1600, 2), 0x60FF_0020u32.to_le_bytes(), 4)
        );
        assert_eq!(d[3], (ObjectAddr::new(0x1600, 0), [2, 0, 0, 0], 1));
    }

    #[test]
    fn the_table_tells_a_missing_object_from_a_missing_subindex() {
        let mut t = ObjectTable::new()
            .with(0x1018, 0, Access::Const, Value::Unsigned8(4))
            .with(0x1018, 1, Access::Const, Value::Unsigned32(7))
            .with(0x6060, 0, Access::ReadWrite, Value::Integer8(0));
        assert_eq!(
            t.info(ObjectAddr::new(0x1018, 5)),
            Err(AbortCode::SUBINDEX_DOES_NOT_EXIST)
        );
        assert_eq!(
            t.info(ObjectAddr::new(0x1017, 0)),
            Err(AbortCode::OBJECT_DOES_NOT_EXIST)
        );
        assert_eq!(
            t.info(ObjectAddr::new(0x6061, 0)),
            Err(AbortCode::OBJECT_DOES_NOT_EXIST)
        );
        assert_eq!(
            t.write(ObjectAddr::new(0x1018, 1), &[1, 2, 3, 4]),
            Err(AbortCode::WRITE_READ_ONLY)
        );
        t.write(ObjectAddr::new(0x6060, 0), &[9]).expect("rw");
        assert_eq!(t.get(ObjectAddr::new(0x6060, 0)), Some(Value::Integer8(9)));
        t.insert(
            ObjectAddr::new(0x1008, 0),
            Access::ReadWrite,
            Value::VisibleString("abc"),
            5,
        );
        assert_eq!(
            t.write(ObjectAddr::new(0x1008, 0), b"abcdef"),
            Err(AbortCode::LENGTH_TOO_HIGH)
        );
        t.write(ObjectAddr::new(0x1008, 0), b"abcde").expect("fits");
        assert_eq!(
            t.get(ObjectAddr::new(0x1008, 0)),
            Some(Value::VisibleString("abcde"))
        );
    }

    #[test]
    fn data_types_have_their_codes_and_sizes() {
        for t in [
            DataType::Boolean,
            DataType::Integer8,
            DataType::Integer16,
            DataType::Integer32,
            DataType::Integer64,
            DataType::Unsigned8,
            DataType::Unsigned16,
            DataType::Unsigned32,
            DataType::Unsigned64,
            DataType::Real32,
            DataType::Real64,
            DataType::VisibleString,
            DataType::OctetString,
        ] {
            assert_eq!(DataType::from_code(t.code()), Some(t));
        }
        assert_eq!(DataType::Integer64.size(), Some(8));
        assert_eq!(DataType::Boolean.pdo_bits(), Some(1));
        assert_eq!(DataType::VisibleString.size(), None);
        assert_eq!(
            Value::decode(DataType::Unsigned16, &[1]),
            Err(AbortCode::TYPE_MISMATCH)
        );
        assert_eq!(
            Value::decode(DataType::Real32, &1.5f32.to_le_bytes()),
            Ok(Value::Real32(1.5))
        );
    }

    proptest! {
        #[test]
        fn mapping_entries_round_trip(v in any::<u32>()) {
            prop_assert_eq!(MappingEntry::from_u32(v).to_u32(), v);
        }

        #[test]
        fn values_round_trip_and_decoding_never_panics(code in 0u16..0x20, bytes in proptest::collection::vec(any::<u8>(), 0..12)) {
            if let Some(t) = DataType::from_code(code)
                && let Ok(v) = Value::decode(t, &bytes)
            {
                let mut out = [0u8; 16];
                let n = v.encode(&mut out).expect("fits");
                prop_assert_eq!(&out[..n], &bytes[..]);
            }
        }
    }
}
