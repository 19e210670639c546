//! A drive as the configuration describes it: its identity, the PDOs it is to carry, the
//! objects at which offsets ([`DriveCodec`]), and the SDOs written before the mapping.
//!
//! A real CiA 402 drive boots with its vendor's default mapping, which need not carry the
//! objects in the order, or even the set, the controller uses. The master therefore writes
//! the configured mapping over CoE in PRE-OP ([`super::master`]) and reads and writes each
//! drive's process data through a [`DriveCodec`]: the byte offset of each CiA 402 object in
//! the drive's RxPDO and TxPDO images, computed once from the mapping, so any order and any
//! extra entries (padding, objects the controller does not read) work. The emulated drives
//! (`sim_hal::ethercat`) build their codec from whatever mapping the master wrote, so both
//! ends agree only when the mapping really was written.
//!
//! # The objects
//! [`DRIVE_OBJECTS`] lists the CiA 402 objects the codec knows. The controller needs all
//! but 0x6077 torque actual ([`DriveCodec::missing`]); a mapping may carry any other object
//! too, with its bit length given, and the codec skips it.
//!
//! # Entry strings
//! The configuration and `vservo ethercat esi` write one PDO entry as a string:
//! `"0x6040:0:16"` (index, subindex, bits), `"0x6040:0"` for a [`DRIVE_OBJECTS`] entry (its
//! length is CiA 402's), `"pad:8"` for a gap. [`parse_entry`] reads them.

use super::{Pdo, SlaveIdentity};
use crate::canopen::od::{DataType, MappingEntry, ObjectAddr, PdoKind, PdoMapping};

/// A CiA 402 object the codec reads or writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriveObject {
    pub index: u16,
    pub name: &'static str,
    /// RxPDO (master to drive) or TxPDO (drive to master).
    pub kind: PdoKind,
    pub data_type: DataType,
    /// Whether the controller needs it mapped.
    pub required: bool,
}

const fn object(
    index: u16,
    name: &'static str,
    kind: PdoKind,
    data_type: DataType,
    required: bool,
) -> DriveObject {
    DriveObject {
        index,
        name,
        kind,
        data_type,
        required,
    }
}

/// The CiA 402 objects of a drive's process data (CiA 402-2, subindex 0 each).
pub const DRIVE_OBJECTS: [DriveObject; 9] = {
    use DataType::{Integer8, Integer16, Integer32, Unsigned16};
    use PdoKind::{Rx, Tx};
    [
        object(0x6040, "controlword", Rx, Unsigned16, true),
        object(0x60FF, "target velocity", Rx, Integer32, true),
        object(0x6060, "modes of operation", Rx, Integer8, true),
        object(0x6041, "statusword", Tx, Unsigned16, true),
        object(0x6064, "position actual value", Tx, Integer32, true),
        object(0x606C, "velocity actual value", Tx, Integer32, true),
        object(0x6061, "modes of operation display", Tx, Integer8, true),
        object(0x603F, "error code", Tx, Unsigned16, true),
        object(0x6077, "torque actual value", Tx, Integer16, false),
    ]
};

/// The [`DRIVE_OBJECTS`] entry of `index`.
pub fn drive_object(index: u16) -> Option<&'static DriveObject> {
    DRIVE_OBJECTS.iter().find(|o| o.index == index)
}

/// Why a PDO entry string, a mapping or a start-up SDO is refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ProfileError {
    #[error(
        "PDO entry {entry:?}: {why} (expected \"0xIIII:S:BITS\", \"0xIIII:S\" or \"pad:BITS\")"
    )]
    Entry { entry: String, why: String },
    #[error("{pdo}: {object:#06x} {name} is a {belongs} object, not a {pdo} one")]
    WrongDirection {
        pdo: &'static str,
        object: u16,
        name: &'static str,
        belongs: &'static str,
    },
    #[error(
        "{pdo}: {object:#06x}:{sub} {name} is mapped with {bits} bits, CiA 402 gives it {expected}"
    )]
    Length {
        pdo: &'static str,
        object: u16,
        sub: u8,
        name: &'static str,
        bits: u8,
        expected: u16,
    },
    #[error("{pdo}: {object:#06x} {name} starts at bit {bit}, not on a byte boundary")]
    NotAligned {
        pdo: &'static str,
        object: u16,
        name: &'static str,
        bit: u32,
    },
    #[error("{pdo}: {object:#06x} {name} is mapped twice")]
    Twice {
        pdo: &'static str,
        object: u16,
        name: &'static str,
    },
    #[error("the mapping lacks {0} (the controller needs every one of them)")]
    Missing(String),
    #[error("start-up SDO {object}: {why}")]
    Startup { object: ObjectAddr, why: String },
    #[error("{0}")]
    Pdo(String),
}

/// Parses one entry string (module docs).
///
/// # Errors
/// [`ProfileError::Entry`] naming the string and what is wrong with it.
pub fn parse_entry(s: &str) -> Result<MappingEntry, ProfileError> {
    let bad = |why: &str| ProfileError::Entry {
        entry: s.to_owned(),
        why: why.to_owned(),
    };
    let bits_of = |t: &str| -> Result<u8, ProfileError> {
        match t.trim().parse::<u8>() {
            Ok(0) | Err(_) => Err(bad("the bit length must be 1..=255")),
            Ok(b) => Ok(b),
        }
    };
    let parts: Vec<&str> = s.split(':').collect();
    if let [pad, bits] = parts[..]
        && pad.trim().eq_ignore_ascii_case("pad")
    {
        return Ok(MappingEntry::gap(bits_of(bits)?));
    }
    let (index, sub, bits) = match parts[..] {
        [i, s] => (i, s, None),
        [i, s, b] => (i, s, Some(b)),
        _ => return Err(bad("not index:subindex[:bits]")),
    };
    let ObjectAddr { index, sub } = index_sub(index, sub).map_err(bad)?;
    if index == 0 {
        return Err(bad("index 0 is a gap: write \"pad:BITS\""));
    }
    let bits = match (bits, drive_object(index)) {
        (Some(b), _) => bits_of(b)?,
        (None, Some(o)) if sub == 0 => o.data_type.pdo_bits().map_or(0, |b| b as u8),
        (None, _) => {
            return Err(bad(
                "the bit length is needed for an object outside CiA 402's drive objects",
            ));
        }
    };
    Ok(MappingEntry::new(index, sub, bits))
}

/// Parses an object address `"0xIIII:S"` (index hexadecimal, subindex decimal).
///
/// # Errors
/// [`ProfileError::Entry`] naming the string.
pub fn parse_object(s: &str) -> Result<ObjectAddr, ProfileError> {
    let bad = |why: &str| ProfileError::Entry {
        entry: s.to_owned(),
        why: why.to_owned(),
    };
    let (index, sub) = s.split_once(':').ok_or_else(|| bad("not index:subindex"))?;
    index_sub(index, sub).map_err(bad)
}

/// The index (hexadecimal with 0x) and subindex (decimal) of an entry or object string, or
/// what is wrong with them.
fn index_sub(index: &str, sub: &str) -> Result<ObjectAddr, &'static str> {
    let hex = index
        .trim()
        .strip_prefix("0x")
        .or_else(|| index.trim().strip_prefix("0X"))
        .ok_or("the index must be hexadecimal with 0x")?;
    let index = u16::from_str_radix(hex, 16).map_err(|_| "the index is not a 16-bit hex number")?;
    let sub = sub
        .trim()
        .parse::<u8>()
        .map_err(|_| "the subindex must be 0..=255 (decimal)")?;
    Ok(ObjectAddr::new(index, sub))
}

/// An entry as its string (module docs): the inverse of [`parse_entry`].
pub fn entry_string(e: MappingEntry) -> String {
    if e.is_gap() {
        format!("pad:{}", e.bits)
    } else {
        format!("{:#06x}:{}:{}", e.index, e.sub, e.bits)
    }
}

/// One PDO of a drive's assignment: its mapping object and entries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConfiguredPdo {
    /// Mapping object, 0x1600..=0x17FF (RxPDO) or 0x1A00..=0x1BFF (TxPDO).
    pub index: u16,
    /// A PDO whose mapping the device fixes (ESI `Fixed`): the master assigns it and reads
    /// its mapping back, it does not write it.
    pub fixed: bool,
    pub mapping: PdoMapping,
}

impl ConfiguredPdo {
    /// One of [`super`]'s fixed-layout PDOs as a writable one.
    pub fn of(pdo: &Pdo) -> Self {
        Self {
            index: pdo.index,
            fixed: false,
            mapping: PdoMapping::of(pdo),
        }
    }
}

/// An SDO the master writes in PRE-OP before the mapping, and reads back.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StartupSdo {
    pub object: ObjectAddr,
    /// The type's name as the configuration gives it (`i8`, `u16`, ...).
    pub type_name: &'static str,
    /// The value's little-endian bytes.
    pub data: Vec<u8>,
}

/// The type names of start-up SDO values, with their data types.
pub const SDO_TYPES: [(&str, DataType); 8] = [
    ("i8", DataType::Integer8),
    ("u8", DataType::Unsigned8),
    ("i16", DataType::Integer16),
    ("u16", DataType::Unsigned16),
    ("i32", DataType::Integer32),
    ("u32", DataType::Unsigned32),
    ("i64", DataType::Integer64),
    ("u64", DataType::Unsigned64),
];

impl StartupSdo {
    /// `value` as `type_name` (one of [`SDO_TYPES`]).
    ///
    /// # Errors
    /// [`ProfileError::Startup`] for an unknown type or a value outside it.
    pub fn typed(object: ObjectAddr, type_name: &str, value: i128) -> Result<Self, ProfileError> {
        let err = |why: String| ProfileError::Startup { object, why };
        let Some(&(name, ty)) = SDO_TYPES.iter().find(|(n, _)| *n == type_name) else {
            let names: Vec<&str> = SDO_TYPES.iter().map(|(n, _)| *n).collect();
            return Err(err(format!(
                "type {type_name:?}, expected one of {}",
                names.join(", ")
            )));
        };
        let bytes = ty.size().unwrap_or(8);
        let signed = name.starts_with('i');
        let (lo, hi) = if signed {
            let half = 1i128 << (8 * bytes - 1);
            (-half, half - 1)
        } else {
            (0, (1i128 << (8 * bytes)) - 1)
        };
        if value < lo || value > hi {
            return Err(err(format!(
                "value {value} is outside {name} ({lo}..={hi})"
            )));
        }
        Ok(Self {
            object,
            type_name: name,
            data: value.to_le_bytes()[..bytes].to_vec(),
        })
    }
}

/// Everything the master needs to know about the drives of a line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DriveProfile {
    pub identity: SlaveIdentity,
    /// Accepted revision numbers (SII word 0x0C), inclusive.
    pub revisions: (u32, u32),
    /// The RxPDOs (master to drive) assigned to SM2, in order.
    pub rxpdos: Vec<ConfiguredPdo>,
    /// The TxPDOs (drive to master) assigned to SM3, in order.
    pub txpdos: Vec<ConfiguredPdo>,
    /// Written in PRE-OP, in order, before the mapping.
    pub startup: Vec<StartupSdo>,
}

impl DriveProfile {
    /// The simulator's drive with [`super`]'s layout, any revision, no start-up SDOs.
    pub fn sim() -> Self {
        Self {
            identity: SlaveIdentity::SIM_DRIVE,
            revisions: (0, u32::MAX),
            rxpdos: vec![ConfiguredPdo::of(&super::DRIVE_RXPDO)],
            txpdos: vec![ConfiguredPdo::of(&super::DRIVE_TXPDO)],
            startup: Vec::new(),
        }
    }

    /// The codec of the configured mapping, with every object the controller needs.
    ///
    /// # Errors
    /// As [`DriveCodec::new`], and [`ProfileError::Missing`].
    pub fn codec(&self) -> Result<DriveCodec, ProfileError> {
        for (kind, pdos) in [(PdoKind::Rx, &self.rxpdos), (PdoKind::Tx, &self.txpdos)] {
            for p in pdos {
                if !kind.is_mapping_object(p.index) {
                    return Err(ProfileError::Pdo(format!(
                        "{} {:#06x} is not a mapping object of {}",
                        pdo_name(kind),
                        p.index,
                        match kind {
                            PdoKind::Rx => "0x1600..=0x17FF",
                            PdoKind::Tx => "0x1A00..=0x1BFF",
                        }
                    )));
                }
            }
        }
        let rx: Vec<PdoMapping> = self.rxpdos.iter().map(|p| p.mapping).collect();
        let tx: Vec<PdoMapping> = self.txpdos.iter().map(|p| p.mapping).collect();
        let codec = DriveCodec::new(&rx, &tx)?;
        let missing = codec.missing();
        if !missing.is_empty() {
            return Err(ProfileError::Missing(missing.join(", ")));
        }
        Ok(codec)
    }
}

const fn pdo_name(kind: PdoKind) -> &'static str {
    match kind {
        PdoKind::Rx => "RxPDO",
        PdoKind::Tx => "TxPDO",
    }
}

/// Where each [`DRIVE_OBJECTS`] entry sits in a drive's process images: a byte offset, or
/// `None` when the mapping does not carry it. `Copy`, no allocation: the hard loop reads and
/// writes every drive's PDOs through it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DriveCodec {
    /// Bytes of the RxPDO image (the drive's outputs) and the TxPDO image (its inputs).
    pub output_bytes: usize,
    pub input_bytes: usize,
    /// Offsets, in [`DRIVE_OBJECTS`]' order.
    at: [Option<u16>; 9],
}

impl DriveCodec {
    /// The offsets of `rx` (the assigned RxPDOs in order) and `tx` (the TxPDOs).
    ///
    /// # Errors
    /// A [`DRIVE_OBJECTS`] entry in the other direction, mapped with another length, not on
    /// a byte boundary, or twice.
    pub fn new(rx: &[PdoMapping], tx: &[PdoMapping]) -> Result<Self, ProfileError> {
        let mut codec = Self::default();
        for (kind, pdos) in [(PdoKind::Rx, rx), (PdoKind::Tx, tx)] {
            let pdo = pdo_name(kind);
            let mut bit = 0u32;
            for e in pdos.iter().flat_map(PdoMapping::entries) {
                if let Some(k) = DRIVE_OBJECTS.iter().position(|o| o.index == e.index)
                    && !e.is_gap()
                {
                    let o = &DRIVE_OBJECTS[k];
                    if o.kind != kind {
                        return Err(ProfileError::WrongDirection {
                            pdo,
                            object: o.index,
                            name: o.name,
                            belongs: pdo_name(o.kind),
                        });
                    }
                    let expected = o.data_type.pdo_bits().unwrap_or(0);
                    if e.sub != 0 || u16::from(e.bits) != expected {
                        return Err(ProfileError::Length {
                            pdo,
                            object: o.index,
                            sub: e.sub,
                            name: o.name,
                            bits: e.bits,
                            expected,
                        });
                    }
                    if !bit.is_multiple_of(8) {
                        return Err(ProfileError::NotAligned {
                            pdo,
                            object: o.index,
                            name: o.name,
                            bit,
                        });
                    }
                    if codec.at[k].is_some() {
                        return Err(ProfileError::Twice {
                            pdo,
                            object: o.index,
                            name: o.name,
                        });
                    }
                    codec.at[k] = Some((bit / 8) as u16);
                }
                bit += u32::from(e.bits);
            }
            let bytes = bit.div_ceil(8) as usize;
            match kind {
                PdoKind::Rx => codec.output_bytes = bytes,
                PdoKind::Tx => codec.input_bytes = bytes,
            }
        }
        Ok(codec)
    }

    /// The codec of [`super`]'s fixed layout (the simulator's default).
    pub fn sim() -> Self {
        // The fixed layout is valid by construction (its unit test checks it).
        Self::new(
            &[PdoMapping::of(&super::DRIVE_RXPDO)],
            &[PdoMapping::of(&super::DRIVE_TXPDO)],
        )
        .unwrap_or_default()
    }

    /// The required objects the mapping lacks, as `"0x60ff target velocity"`.
    pub fn missing(&self) -> Vec<String> {
        DRIVE_OBJECTS
            .iter()
            .zip(self.at)
            .filter(|(o, at)| o.required && at.is_none())
            .map(|(o, _)| format!("{:#06x} {}", o.index, o.name))
            .collect()
    }

    /// The byte offset of object `index`, if mapped.
    pub fn offset(&self, index: u16) -> Option<usize> {
        let k = DRIVE_OBJECTS.iter().position(|o| o.index == index)?;
        self.at[k].map(usize::from)
    }

    #[inline]
    pub(crate) fn at(&self, k: usize) -> Option<usize> {
        self.at[k].map(usize::from)
    }
}

/// Indices into [`DRIVE_OBJECTS`] (and [`DriveCodec`]'s offsets).
pub(crate) mod slot {
    pub const CONTROLWORD: usize = 0;
    pub const TARGET_VELOCITY: usize = 1;
    pub const MODE: usize = 2;
    pub const STATUSWORD: usize = 3;
    pub const POSITION: usize = 4;
    pub const VELOCITY: usize = 5;
    pub const MODE_DISPLAY: usize = 6;
    pub const ERROR_CODE: usize = 7;
    pub const TORQUE: usize = 8;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_object_table_lines_up_with_the_slots() {
        use slot::*;
        let idx = |k: usize| DRIVE_OBJECTS[k].index;
        assert_eq!(
            [
                idx(CONTROLWORD),
                idx(TARGET_VELOCITY),
                idx(MODE),
                idx(STATUSWORD),
                idx(POSITION),
                idx(VELOCITY),
                idx(MODE_DISPLAY),
                idx(ERROR_CODE),
                idx(TORQUE),
            ],
            [
                0x6040, 0x60FF, 0x6060, 0x6041, 0x6064, 0x606C, 0x6061, 0x603F, 0x6077
            ]
        );
    }

    #[test]
    fn entry_strings_parse_and_print_back() {
        assert_eq!(
            parse_entry("0x6040:0:16"),
            Ok(MappingEntry::new(0x6040, 0, 16))
        );
        assert_eq!(
            parse_entry("0x60ff:0"),
            Ok(MappingEntry::new(0x60FF, 0, 32))
        );
        assert_eq!(parse_entry("pad:8"), Ok(MappingEntry::gap(8)));
        assert_eq!(
            parse_entry("0x60FD:0:32"),
            Ok(MappingEntry::new(0x60FD, 0, 32))
        );
        for s in ["0x6040:0:16", "0x60fd:0:32", "pad:4", "0x6000:3:1"] {
            assert_eq!(entry_string(parse_entry(s).expect(s)), s);
        }
        assert_eq!(parse_object("0x6060:0"), Ok(ObjectAddr::new(0x6060, 0)));
        assert!(parse_object("0x6060").is_err() && parse_object("6060:0").is_err());
        for (s, why) in [
            ("6040:0:16", "hexadecimal with 0x"),
            ("0x60FD:0", "bit length is needed"),
            ("0x6040:x:16", "subindex"),
            ("0x6040:0:0", "1..=255"),
            ("pad:300", "1..=255"),
            ("0x0:0:8", "pad:BITS"),
            ("0x6040", "index:subindex"),
        ] {
            let e = parse_entry(s).expect_err(s).to_string();
            assert!(e.contains(why) && e.contains(s), "{s}: {e}");
        }
    }

    #[test]
    fn the_sim_codec_is_the_documented_layout() {
        let c = DriveCodec::sim();
        assert_eq!((c.output_bytes, c.input_bytes), (8, 14));
        assert_eq!(c.offset(0x6040), Some(0));
        assert_eq!(c.offset(0x60FF), Some(2));
        assert_eq!(c.offset(0x6060), Some(6));
        assert_eq!(c.offset(0x6041), Some(0));
        assert_eq!(c.offset(0x6064), Some(2));
        assert_eq!(c.offset(0x606C), Some(6));
        assert_eq!(c.offset(0x6061), Some(10));
        assert_eq!(c.offset(0x603F), Some(12));
        assert_eq!(c.offset(0x6077), None);
        assert!(c.missing().is_empty());
        assert_eq!(DriveProfile::sim().codec(), Ok(c));
    }

    fn mapping(entries: &[&str]) -> PdoMapping {
        let e: Vec<MappingEntry> = entries.iter().map(|s| parse_entry(s).expect(s)).collect();
        PdoMapping::from_entries(&e).expect("fits")
    }

    #[test]
    fn any_order_over_several_pdos_gives_the_offsets() {
        let rx = [
            mapping(&["0x6060:0", "pad:8", "0x6040:0"]),
            mapping(&["0x60FF:0"]),
        ];
        let tx = [
            mapping(&["0x6041:0", "0x6077:0", "0x60FD:0:32"]),
            mapping(&["0x6064:0", "0x606C:0", "0x603F:0", "0x6061:0", "pad:8"]),
        ];
        let c = DriveCodec::new(&rx, &tx).expect("valid");
        assert_eq!((c.output_bytes, c.input_bytes), (8, 20));
        assert_eq!(
            [c.offset(0x6060), c.offset(0x6040), c.offset(0x60FF)],
            [Some(0), Some(2), Some(4)]
        );
        assert_eq!(c.offset(0x6077), Some(2));
        assert_eq!(c.offset(0x6064), Some(8));
        assert_eq!(c.offset(0x6061), Some(18));
        assert!(c.missing().is_empty());
    }

    #[test]
    fn a_wrong_mapping_is_named() {
        let ok_tx = mapping(&[
            "0x6041:0", "0x6064:0", "0x606C:0", "0x6061:0", "pad:8", "0x603F:0",
        ]);
        let cases: [(&[&str], &str); 4] = [
            (
                &["0x6041:0", "0x60FF:0", "0x6060:0"],
                "0x6041 statusword is a TxPDO object",
            ),
            (
                &["0x6040:0:8", "0x60FF:0", "0x6060:0"],
                "mapped with 8 bits, CiA 402 gives it 16",
            ),
            (
                &["pad:4", "0x6040:0", "0x60FF:0", "0x6060:0"],
                "starts at bit 4",
            ),
            (
                &["0x6040:0", "0x6040:0", "0x60FF:0", "0x6060:0"],
                "mapped twice",
            ),
        ];
        for (rx, why) in cases {
            let e = DriveCodec::new(&[mapping(rx)], &[ok_tx])
                .expect_err(why)
                .to_string();
            assert!(e.contains(why), "{e}");
        }
        let mut p = DriveProfile::sim();
        p.txpdos = vec![ConfiguredPdo {
            index: 0x1A00,
            fixed: false,
            mapping: mapping(&["0x6041:0", "0x6064:0"]),
        }];
        let e = p.codec().expect_err("incomplete").to_string();
        assert!(
            e.contains("0x606c velocity actual value") && e.contains("0x603f error code"),
            "{e}"
        );
        let mut p = DriveProfile::sim();
        p.rxpdos[0].index = 0x1A00;
        let e = p.codec().expect_err("wrong index").to_string();
        assert!(
            e.contains("RxPDO 0x1a00") && e.contains("0x1600..=0x17FF"),
            "{e}"
        );
    }

    #[test]
    fn startup_values_fit_their_type() {
        let o = ObjectAddr::new(0x6060, 0);
        assert_eq!(StartupSdo::typed(o, "i8", 9).expect("fits").data, vec![9]);
        assert_eq!(
            StartupSdo::typed(o, "i8", -1).expect("fits").data,
            vec![0xFF]
        );
        assert_eq!(
            StartupSdo::typed(o, "u32", 0x0102_0304).expect("fits").data,
            vec![4, 3, 2, 1]
        );
        let e = StartupSdo::typed(o, "i8", 200)
            .expect_err("too big")
            .to_string();
        assert!(e.contains("200") && e.contains("-128..=127"), "{e}");
        let e = StartupSdo::typed(o, "int", 1)
            .expect_err("no such type")
            .to_string();
        assert!(e.contains("\"int\"") && e.contains("i8, u8"), "{e}");
    }
}
