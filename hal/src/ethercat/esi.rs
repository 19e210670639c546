//! EtherCAT Slave Information (ESI, ETG.2000): a vendor's XML description of its slaves, read
//! into [`EsiFile`], and the `[hal.ethercat.drive]` configuration section a CiA 402 drive needs
//! ([`drive_section`]).
//!
//! Start-up and tooling code: it allocates freely and reports every problem as an
//! [`EsiError`] that names the file, the line and the element path (such as
//! `Descriptions/Devices/Device[2]/TxPdo[1]/Entry[3]/BitLen`), the value found and what was
//! expected.
//!
//! # What of ETG.2000 is read
//! ```text
//! EtherCATInfo
//!   Vendor: Id (required), Name
//!   Descriptions/Devices/Device (one per product revision)
//!     Type: its text, attributes ProductCode (required) and RevisionNo
//!     Name (one per language, attribute LcId; 1033, English, is preferred)
//!     Profile/Dictionary/Objects/Object: Index, Name, Type, BitSize, Flags/PdoMapping
//!     RxPdo, TxPdo (attributes Fixed, Mandatory, Sm)
//!       Index (required), Name, Exclude (PDOs that cannot be assigned together with this one)
//!       Entry: Index (required, 0 for padding), SubIndex, BitLen (required), Name, DataType
//!     Mailbox: CoE, FoE, EoE, SoE (their presence)
//!     Dc/OpMode: Name, AssignActivate, CycleTimeSync0
//! ```
//! Everything else (groups, images, `Info`, `Sm` sizes, `Fmmu`, `Eeprom`, modules, the
//! dictionary's data types and default values, `CycleTimeSync0`'s `Factor`) is ignored.
//! RxPDOs go from the master to the slave (outputs), TxPDOs from the slave to the master
//! (inputs). Element names are matched without their namespace.
//!
//! Numbers come as `#x1A00`, `0x1A00` or `6656` (decimal), maybe with white space around
//! ([`parse_number`] reads all three everywhere, so a hexadecimal `BitLen` is accepted too).
//! Booleans are `1`, `0`, `true` or `false`. [`parse`] takes text: [`decode_text`] turns a
//! file's bytes into it, UTF-8 or ISO-8859-1 (Beckhoff's files are the latter).
//!
//! # The drive section: which PDOs
//! The controller drives each joint in cyclic synchronous velocity and needs, in the RxPDOs,
//! 0x6040 controlword (16 bits), 0x60FF target velocity (32) and 0x6060 modes of operation (8),
//! and in the TxPDOs 0x6041 statusword (16), 0x6064 position actual value (32), 0x606C velocity
//! actual value (32), 0x6061 modes of operation display (8) and 0x603F error code (16); 0x6077
//! torque actual value (16) is added when the device offers it. The choice, per direction:
//!
//! 1. A PDO is editable when the ESI does not mark it `Fixed` and the device has a CoE
//!    mailbox (the mapping is written over CoE). Where the device has one that no `Mandatory`
//!    PDO excludes, that PDO is used (a `Mandatory` one first, then one the ESI assigns to a
//!    sync manager by default, then the lowest index) and given exactly the needed entries, in
//!    the order and 16-bit alignment of [`DRIVE_RXPDO`] and [`DRIVE_TXPDO`] (so each PDO is a
//!    whole number of bytes), 0x6077 last. An object counts as offered when some PDO of that
//!    direction in the ESI carries it with the needed bit length, or when the device's
//!    dictionary lists it with that bit size and a `PdoMapping` flag for the direction (`R`
//!    for RxPDOs, `T` for TxPDOs). Needed objects that a kept `Mandatory` PDO already carries
//!    are left out of the editable one.
//! 2. Otherwise the needed objects must sit in fixed PDOs: the choice is the set of PDOs that
//!    together carry every needed object (each with the needed bit length), keeps every
//!    `Mandatory` PDO, never holds two PDOs of which one excludes the other (`Exclude` read
//!    both ways), and has the fewest bytes; among equals, the fewest PDOs, then the lowest
//!    indices. These PDOs are emitted with their own entries (`fixed = true` where the ESI
//!    marks them `Fixed`: the master then only assigns them and checks their mapping).
//!
//! A device that cannot carry a needed object (an I/O terminal, a drive whose ESI lacks
//! 0x603F) is refused with [`EsiError::MissingObjects`], naming every missing object of both
//! directions; one whose PDOs carry them all but only in combinations that exclude each other
//! with [`EsiError::NoPdoChoice`].

use std::borrow::Cow;
use std::fmt::Write as _;

use roxmltree::Node;

use super::{DRIVE_RXPDO, DRIVE_TXPDO, PdoEntry};

/// Why an ESI file could not be read, a device not found, or a drive section not made.
///
/// Parse errors name the file, the line and the element path below `EtherCATInfo`, with
/// 1-based positions among siblings of the same name (`Device[2]`) and `@` for attributes
/// (`Type/@ProductCode`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum EsiError {
    /// Not well-formed XML; `line` and `column` are roxmltree's position.
    #[error("{file}:{line}:{column}: not well-formed XML: {message}")]
    Xml {
        file: String,
        line: u32,
        column: u32,
        message: String,
    },
    /// The root element is not `<EtherCATInfo>`.
    #[error("{file}: the root element is <{found}>; expected <EtherCATInfo> (an ESI file)")]
    NotEsi { file: String, found: String },
    /// A required element or attribute is absent.
    #[error("{file}:{line}: {path} is missing; expected {expected}")]
    Missing {
        file: String,
        line: u32,
        path: String,
        expected: &'static str,
    },
    /// An element's text or an attribute does not hold what it must.
    #[error("{file}:{line}: {path} is \"{value}\"; expected {expected}")]
    Value {
        file: String,
        line: u32,
        path: String,
        value: String,
        expected: &'static str,
    },
    /// [`EsiFile::find`] found no device of that name or product code.
    #[error("{vendor}'s file has no device {wanted}; it describes: {}", .available.join(", "))]
    UnknownDevice {
        vendor: String,
        wanted: String,
        available: Vec<String>,
    },
    /// [`EsiFile::find`] found devices of more than one product.
    #[error("{wanted} matches more than one product: {}; name the product code too", .candidates.join(", "))]
    Ambiguous {
        wanted: String,
        candidates: Vec<String>,
    },
    /// The device cannot carry objects the drive section needs.
    #[error("{device} cannot carry what a drive needs: {}", .missing.join(", "))]
    MissingObjects {
        device: String,
        missing: Vec<String>,
    },
    /// The device carries every needed object, but no choice of its PDOs honours `Exclude`.
    #[error(
        "{device}: no choice of {direction}s carries {objects} without two PDOs that exclude each other"
    )]
    NoPdoChoice {
        device: String,
        direction: &'static str,
        objects: String,
    },
}

/// An ESI file: its vendor and the devices it describes.
#[derive(Debug, Clone, PartialEq)]
pub struct EsiFile {
    /// `Vendor/Id`, the ETG vendor id.
    pub vendor_id: u32,
    /// `Vendor/Name` (empty when absent).
    pub vendor_name: String,
    /// `Descriptions/Devices/Device`, in file order.
    pub devices: Vec<EsiDevice>,
}

/// One `Device`: a product in one revision.
#[derive(Debug, Clone, PartialEq)]
pub struct EsiDevice {
    /// The `Name` with `LcId="1033"`, else the first; the type's text when there is none.
    pub name: String,
    /// The `Type` element's text (the order code, such as `EL1008`), trimmed.
    pub type_name: String,
    /// `Type/@ProductCode`.
    pub product_code: u32,
    /// `Type/@RevisionNo` (0 when absent).
    pub revision: u32,
    /// `Mailbox`: which protocols; `None` for a device without a mailbox.
    pub mailbox: Option<EsiMailbox>,
    /// `Dc/OpMode`s, in file order (empty: no distributed clocks).
    pub dc: Vec<EsiDcMode>,
    /// `RxPdo`s (master to slave), in file order.
    pub rxpdos: Vec<EsiPdo>,
    /// `TxPdo`s (slave to master), in file order.
    pub txpdos: Vec<EsiPdo>,
    /// The dictionary's objects (`Profile/Dictionary/Objects/Object`), where the ESI has them.
    pub objects: Vec<EsiObject>,
}

/// A device's mailbox protocols.
#[derive(Debug, Clone, PartialEq)]
pub struct EsiMailbox {
    pub coe: bool,
    pub foe: bool,
    pub eoe: bool,
    pub soe: bool,
}

/// A distributed-clocks operation mode (`Dc/OpMode`).
#[derive(Debug, Clone, PartialEq)]
pub struct EsiDcMode {
    /// `Name`, such as `DC Sync`.
    pub name: String,
    /// `AssignActivate`, the value for ESC register 0x0980 (0 when absent).
    pub assign_activate: u16,
    /// `CycleTimeSync0` as written (its `Factor` attribute is not kept); `None` when absent.
    pub cycle_time_sync0: Option<u32>,
}

/// An `RxPdo` or a `TxPdo`.
#[derive(Debug, Clone, PartialEq)]
pub struct EsiPdo {
    /// `Index`, such as 0x1600.
    pub index: u16,
    /// `Name` (empty when absent).
    pub name: String,
    /// `@Fixed`: the mapping cannot be changed.
    pub fixed: bool,
    /// `@Mandatory`: the PDO must be assigned.
    pub mandatory: bool,
    /// `@Sm`: the sync manager the PDO is assigned to by default.
    pub sm: Option<u8>,
    /// `Exclude`: PDOs that cannot be assigned together with this one.
    pub excludes: Vec<u16>,
    /// `Entry`s, in wire order.
    pub entries: Vec<EsiEntry>,
}

impl EsiPdo {
    /// Bits of all entries.
    pub fn bits(&self) -> u32 {
        self.entries.iter().map(|e| u32::from(e.bits)).sum()
    }

    /// Bytes on the wire (the bits rounded up).
    pub fn bytes(&self) -> u32 {
        self.bits().div_ceil(8)
    }
}

/// A PDO `Entry`; a padding entry has index 0.
#[derive(Debug, Clone, PartialEq)]
pub struct EsiEntry {
    pub index: u16,
    /// `SubIndex` (0 when absent).
    pub subindex: u8,
    /// `BitLen`.
    pub bits: u16,
    /// `Name` (empty when absent).
    pub name: String,
    /// `DataType`'s text, such as `UINT` (empty when absent).
    pub data_type: String,
}

/// An object of the device's dictionary.
#[derive(Debug, Clone, PartialEq)]
pub struct EsiObject {
    pub index: u16,
    /// `Name` (empty when absent).
    pub name: String,
    /// `Type`, such as `UINT` or a `DT…` structure (empty when absent).
    pub data_type: String,
    /// `BitSize` (0 when absent).
    pub bits: u16,
    /// `Flags/PdoMapping`: `R` (RxPDO), `T` (TxPDO), `RT`…, empty when not mappable.
    pub pdo_mapping: String,
}

/// Reads an ESI number: `#x1A00` or `0x1A00` (hexadecimal, either case) or `6656`
/// (decimal), with white space around allowed. `None` for anything else (signs included).
pub fn parse_number(text: &str) -> Option<u64> {
    let t = text.trim();
    let hex = ["#x", "#X", "0x", "0X"]
        .iter()
        .find_map(|p| t.strip_prefix(p));
    let (digits, radix) = match hex {
        Some(h) => (h, 16),
        None => (t, 10),
    };
    if digits.is_empty() || !digits.chars().all(|c| c.is_digit(radix)) {
        return None;
    }
    u64::from_str_radix(digits, radix).ok()
}

/// The text of an ESI file's bytes: UTF-8 (a byte-order mark dropped) when they are valid
/// UTF-8, else ISO-8859-1, each byte one character (the encoding Beckhoff's files declare).
pub fn decode_text(bytes: &[u8]) -> Cow<'_, str> {
    let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    match std::str::from_utf8(bytes) {
        Ok(s) => Cow::Borrowed(s),
        Err(_) => Cow::Owned(bytes.iter().map(|&b| char::from(b)).collect()),
    }
}

/// Reads the ESI XML `xml`; `file` names it in messages.
///
/// # Errors
/// [`EsiError::Xml`] for malformed XML, [`EsiError::NotEsi`] for another root element,
/// [`EsiError::Missing`] when `Vendor/Id`, `Descriptions/Devices`, a device's `Type` or its
/// `ProductCode`, a PDO's `Index`, an entry's `Index` or `BitLen` or a dictionary object's
/// `Index` is absent, [`EsiError::Value`] for a number, boolean or `LcId` that does not parse
/// or does not fit its field.
pub fn parse(xml: &str, file: &str) -> Result<EsiFile, EsiError> {
    let doc = roxmltree::Document::parse(xml).map_err(|e| {
        let pos = e.pos();
        EsiError::Xml {
            file: file.to_owned(),
            line: pos.row,
            column: pos.col,
            message: e.to_string(),
        }
    })?;
    let root = doc.root_element();
    if root.tag_name().name() != "EtherCATInfo" {
        return Err(EsiError::NotEsi {
            file: file.to_owned(),
            found: root.tag_name().name().to_owned(),
        });
    }
    let cx = Cx { file, doc: &doc };

    let vendor = cx.required_child(root, "", "Vendor", "the vendor (Id, Name)")?;
    let id = cx.required_child(vendor, "Vendor", "Id", "the ETG vendor id")?;
    let vendor_id = cx.number::<u32>(id, "Vendor/Id", U32)?;
    let vendor_name = child(vendor, "Name").map(text).unwrap_or_default();

    let descriptions = cx.required_child(root, "", "Descriptions", "the device descriptions")?;
    let devices_el = cx.required_child(
        descriptions,
        "Descriptions",
        "Devices",
        "the device descriptions",
    )?;
    let devices = children(devices_el, "Device")
        .enumerate()
        .map(|(k, d)| cx.device(d, &format!("Descriptions/Devices/Device[{}]", k + 1)))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(EsiFile {
        vendor_id,
        vendor_name,
        devices,
    })
}

const U8: &str = "a number from 0 to 255 (#x.., 0x.. or decimal)";
const U16: &str = "a number from 0 to 65535 (#x.., 0x.. or decimal)";
const U32: &str = "a number from 0 to 4294967295 (#x.., 0x.. or decimal)";
const BOOL: &str = "1, 0, true or false";

/// The first child element named `tag` (namespace ignored).
fn child<'a, 'i>(n: Node<'a, 'i>, tag: &str) -> Option<Node<'a, 'i>> {
    n.children()
        .find(|c| c.is_element() && c.tag_name().name() == tag)
}

/// The child elements named `tag` (namespace ignored).
fn children<'a, 'i>(n: Node<'a, 'i>, tag: &'a str) -> impl Iterator<Item = Node<'a, 'i>> {
    n.children()
        .filter(move |c| c.is_element() && c.tag_name().name() == tag)
}

/// An element's own text (CDATA included), trimmed.
fn text(n: Node<'_, '_>) -> String {
    let s: String = n
        .children()
        .filter(|c| c.is_text())
        .filter_map(|c| c.text())
        .collect();
    s.trim().to_owned()
}

fn join(parent: &str, name: &str) -> String {
    if parent.is_empty() {
        name.to_owned()
    } else {
        format!("{parent}/{name}")
    }
}

/// The parse context: the file's name and document, for messages.
struct Cx<'d, 'i> {
    file: &'d str,
    doc: &'d roxmltree::Document<'i>,
}

impl Cx<'_, '_> {
    fn line(&self, n: Node<'_, '_>) -> u32 {
        self.doc.text_pos_at(n.range().start).row
    }

    fn missing(&self, at: Node<'_, '_>, path: String, expected: &'static str) -> EsiError {
        EsiError::Missing {
            file: self.file.to_owned(),
            line: self.line(at),
            path,
            expected,
        }
    }

    fn value(
        &self,
        at: Node<'_, '_>,
        path: String,
        value: &str,
        expected: &'static str,
    ) -> EsiError {
        EsiError::Value {
            file: self.file.to_owned(),
            line: self.line(at),
            path,
            value: value.to_owned(),
            expected,
        }
    }

    fn required_child<'a, 'i>(
        &self,
        n: Node<'a, 'i>,
        path: &str,
        tag: &str,
        expected: &'static str,
    ) -> Result<Node<'a, 'i>, EsiError> {
        child(n, tag).ok_or_else(|| self.missing(n, join(path, tag), expected))
    }

    /// A number in `s` that fits `T`; `at` and `path` locate it for messages.
    fn parse_as<T: TryFrom<u64>>(
        &self,
        s: &str,
        at: Node<'_, '_>,
        path: &str,
        expected: &'static str,
    ) -> Result<T, EsiError> {
        parse_number(s)
            .and_then(|v| T::try_from(v).ok())
            .ok_or_else(|| self.value(at, path.to_owned(), s.trim(), expected))
    }

    /// The number in element `n`'s text.
    fn number<T: TryFrom<u64>>(
        &self,
        n: Node<'_, '_>,
        path: &str,
        expected: &'static str,
    ) -> Result<T, EsiError> {
        self.parse_as(&text(n), n, path, expected)
    }

    /// The number in the child element `tag`, if there is one.
    fn opt_child_number<T: TryFrom<u64>>(
        &self,
        n: Node<'_, '_>,
        path: &str,
        tag: &str,
        expected: &'static str,
    ) -> Result<Option<T>, EsiError> {
        child(n, tag)
            .map(|c| self.number(c, &join(path, tag), expected))
            .transpose()
    }

    /// The number in the required child element `tag`.
    fn child_number<T: TryFrom<u64>>(
        &self,
        n: Node<'_, '_>,
        path: &str,
        tag: &str,
        what: &'static str,
        expected: &'static str,
    ) -> Result<T, EsiError> {
        let c = self.required_child(n, path, tag, what)?;
        self.number(c, &join(path, tag), expected)
    }

    /// The number in attribute `name`, if present.
    fn opt_attr_number<T: TryFrom<u64>>(
        &self,
        n: Node<'_, '_>,
        path: &str,
        name: &str,
        expected: &'static str,
    ) -> Result<Option<T>, EsiError> {
        n.attribute(name)
            .map(|v| self.parse_as(v, n, &format!("{path}/@{name}"), expected))
            .transpose()
    }

    /// The boolean attribute `name` (false when absent).
    fn attr_bool(&self, n: Node<'_, '_>, path: &str, name: &str) -> Result<bool, EsiError> {
        match n.attribute(name).map(str::trim) {
            None | Some("0" | "false") => Ok(false),
            Some("1" | "true") => Ok(true),
            Some(v) => Err(self.value(n, format!("{path}/@{name}"), v, BOOL)),
        }
    }

    fn device(&self, d: Node<'_, '_>, path: &str) -> Result<EsiDevice, EsiError> {
        let ty = self.required_child(d, path, "Type", "the device type with its ProductCode")?;
        let ty_path = join(path, "Type");
        let type_name = text(ty);
        let product_code = self
            .opt_attr_number::<u32>(ty, &ty_path, "ProductCode", U32)?
            .ok_or_else(|| {
                self.missing(ty, format!("{ty_path}/@ProductCode"), "the product code")
            })?;
        let revision = self
            .opt_attr_number::<u32>(ty, &ty_path, "RevisionNo", U32)?
            .unwrap_or(0);

        // The English name (LcId 1033), else the first.
        let mut name = None;
        for (k, n) in children(d, "Name").enumerate() {
            let lcid = self.opt_attr_number::<u32>(
                n,
                &format!("{path}/Name[{}]", k + 1),
                "LcId",
                "a language id such as 1033",
            )?;
            if lcid == Some(1033) {
                name = Some(text(n));
                break;
            }
            if name.is_none() {
                name = Some(text(n));
            }
        }
        let name = name.unwrap_or_else(|| type_name.clone());

        let mailbox = child(d, "Mailbox").map(|m| EsiMailbox {
            coe: child(m, "CoE").is_some(),
            foe: child(m, "FoE").is_some(),
            eoe: child(m, "EoE").is_some(),
            soe: child(m, "SoE").is_some(),
        });

        let mut dc = Vec::new();
        if let Some(dc_el) = child(d, "Dc") {
            for (k, m) in children(dc_el, "OpMode").enumerate() {
                let p = format!("{path}/Dc/OpMode[{}]", k + 1);
                dc.push(EsiDcMode {
                    name: child(m, "Name").map(text).unwrap_or_default(),
                    assign_activate: self
                        .opt_child_number(m, &p, "AssignActivate", U16)?
                        .unwrap_or(0),
                    cycle_time_sync0: self.opt_child_number(m, &p, "CycleTimeSync0", U32)?,
                });
            }
        }

        let pdos = |tag: &'static str| {
            children(d, tag)
                .enumerate()
                .map(|(k, p)| self.pdo(p, &format!("{path}/{tag}[{}]", k + 1)))
                .collect::<Result<Vec<_>, _>>()
        };
        let rxpdos = pdos("RxPdo")?;
        let txpdos = pdos("TxPdo")?;

        let mut objects = Vec::new();
        for (pk, profile) in children(d, "Profile").enumerate() {
            let Some(objs) = child(profile, "Dictionary").and_then(|x| child(x, "Objects")) else {
                continue;
            };
            for (k, o) in children(objs, "Object").enumerate() {
                let p = format!(
                    "{path}/Profile[{}]/Dictionary/Objects/Object[{}]",
                    pk + 1,
                    k + 1
                );
                objects.push(self.object(o, &p)?);
            }
        }

        Ok(EsiDevice {
            name,
            type_name,
            product_code,
            revision,
            mailbox,
            dc,
            rxpdos,
            txpdos,
            objects,
        })
    }

    fn pdo(&self, p: Node<'_, '_>, path: &str) -> Result<EsiPdo, EsiError> {
        let index = self.child_number(p, path, "Index", "the PDO's index", U16)?;
        let excludes = children(p, "Exclude")
            .enumerate()
            .map(|(k, x)| self.number(x, &format!("{path}/Exclude[{}]", k + 1), U16))
            .collect::<Result<Vec<_>, _>>()?;
        let entries = children(p, "Entry")
            .enumerate()
            .map(|(k, e)| {
                let ep = format!("{path}/Entry[{}]", k + 1);
                Ok(EsiEntry {
                    index: self.child_number(
                        e,
                        &ep,
                        "Index",
                        "the entry's object index (0 for padding)",
                        U16,
                    )?,
                    subindex: self.opt_child_number(e, &ep, "SubIndex", U8)?.unwrap_or(0),
                    bits: self.child_number(e, &ep, "BitLen", "the entry's bit length", U16)?,
                    name: child(e, "Name").map(text).unwrap_or_default(),
                    data_type: child(e, "DataType").map(text).unwrap_or_default(),
                })
            })
            .collect::<Result<Vec<_>, EsiError>>()?;
        Ok(EsiPdo {
            index,
            name: child(p, "Name").map(text).unwrap_or_default(),
            fixed: self.attr_bool(p, path, "Fixed")?,
            mandatory: self.attr_bool(p, path, "Mandatory")?,
            sm: self.opt_attr_number(p, path, "Sm", U8)?,
            excludes,
            entries,
        })
    }

    fn object(&self, o: Node<'_, '_>, path: &str) -> Result<EsiObject, EsiError> {
        Ok(EsiObject {
            index: self.child_number(o, path, "Index", "the object's index", U16)?,
            name: child(o, "Name").map(text).unwrap_or_default(),
            data_type: child(o, "Type").map(text).unwrap_or_default(),
            bits: self.opt_child_number(o, path, "BitSize", U16)?.unwrap_or(0),
            pdo_mapping: child(o, "Flags")
                .and_then(|f| child(f, "PdoMapping"))
                .map(text)
                .unwrap_or_default(),
        })
    }
}

impl EsiDevice {
    /// Whether the device has a CoE mailbox.
    pub fn has_coe(&self) -> bool {
        self.mailbox.as_ref().is_some_and(|m| m.coe)
    }

    /// `name`, product code and revision, for lists and messages.
    fn label(&self) -> String {
        format!(
            "{} (product 0x{:08x}, revision 0x{:08x})",
            self.name, self.product_code, self.revision
        )
    }
}

impl EsiFile {
    /// The device named `name` (its `Name` or `Type` text, case-insensitive) and/or with
    /// product code `product` (with neither, every device matches). Where several revisions
    /// of one product match, the highest revision.
    ///
    /// # Errors
    /// [`EsiError::UnknownDevice`], listing the devices the file describes, when none
    /// matches; [`EsiError::Ambiguous`] when devices of several products match.
    pub fn find(&self, name: Option<&str>, product: Option<u32>) -> Result<&EsiDevice, EsiError> {
        let matches: Vec<&EsiDevice> = self
            .devices
            .iter()
            .filter(|d| {
                name.is_none_or(|n| {
                    let n = n.trim().to_lowercase();
                    d.name.to_lowercase() == n || d.type_name.to_lowercase() == n
                })
            })
            .filter(|d| product.is_none_or(|p| d.product_code == p))
            .collect();
        let wanted = match (name, product) {
            (Some(n), Some(p)) => format!("'{n}' with product code 0x{p:08x}"),
            (Some(n), None) => format!("'{n}'"),
            (None, Some(p)) => format!("with product code 0x{p:08x}"),
            (None, None) => "(any)".to_owned(),
        };
        let Some(first) = matches.first() else {
            let mut available: Vec<String> = Vec::new();
            for d in &self.devices {
                let s = format!(
                    "{} ({}, product 0x{:08x})",
                    d.name, d.type_name, d.product_code
                );
                if !available.contains(&s) {
                    available.push(s);
                }
            }
            return Err(EsiError::UnknownDevice {
                vendor: self.vendor_name.clone(),
                wanted,
                available,
            });
        };
        if matches.iter().any(|d| d.product_code != first.product_code) {
            return Err(EsiError::Ambiguous {
                wanted,
                candidates: matches.iter().map(|d| d.label()).collect(),
            });
        }
        Ok(matches
            .iter()
            .copied()
            .max_by_key(|d| d.revision)
            .unwrap_or(first))
    }
}

/// One line per device: name, type, product code, revision, RxPDO and TxPDO counts, CoE,
/// distributed-clocks modes.
pub fn device_list(file: &EsiFile) -> String {
    let mut s = String::new();
    for d in &file.devices {
        let dc = if d.dc.is_empty() {
            "none".to_owned()
        } else {
            d.dc.iter()
                .map(|m| format!("{} 0x{:04x}", m.name, m.assign_activate))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let _ = writeln!(
            s,
            "{} ({}): product 0x{:08x}, revision 0x{:08x}, {} RxPDO, {} TxPDO, CoE {}, DC: {}",
            one_line(&d.name),
            one_line(&d.type_name),
            d.product_code,
            d.revision,
            d.rxpdos.len(),
            d.txpdos.len(),
            yes_no(d.has_coe()),
            dc
        );
    }
    s
}

fn yes_no(b: bool) -> &'static str {
    if b { "yes" } else { "no" }
}

/// `s` with control characters (line breaks) as spaces, for comments.
fn one_line(s: &str) -> String {
    s.chars()
        .map(|c| if c.is_control() { ' ' } else { c })
        .collect()
}

/// PDO direction: which list of the device, which dictionary flag, which template.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Dir {
    Rx,
    Tx,
}

impl Dir {
    fn label(self) -> &'static str {
        match self {
            Dir::Rx => "RxPDO",
            Dir::Tx => "TxPDO",
        }
    }

    fn pdos(self, dev: &EsiDevice) -> &[EsiPdo] {
        match self {
            Dir::Rx => &dev.rxpdos,
            Dir::Tx => &dev.txpdos,
        }
    }

    /// The dictionary's `PdoMapping` letter for this direction.
    fn flag(self) -> char {
        match self {
            Dir::Rx => 'r',
            Dir::Tx => 't',
        }
    }

    /// The controller's layout: the needed objects with their padding, in wire order.
    fn template(self) -> &'static [PdoEntry] {
        match self {
            Dir::Rx => DRIVE_RXPDO.entries,
            Dir::Tx => DRIVE_TXPDO.entries,
        }
    }

    /// Objects added when the device offers them.
    fn optional(self) -> &'static [Obj] {
        match self {
            Dir::Rx => &[],
            Dir::Tx => &[TORQUE_ACTUAL],
        }
    }
}

/// A needed object: index, subindex, bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Obj {
    index: u16,
    subindex: u8,
    bits: u16,
}

/// 0x6077 torque actual value, 16 bits.
const TORQUE_ACTUAL: Obj = Obj {
    index: 0x6077,
    subindex: 0,
    bits: 16,
};

impl Obj {
    fn of(e: &PdoEntry) -> Self {
        Self {
            index: e.index,
            subindex: e.subindex,
            bits: u16::from(e.bits),
        }
    }

    fn carried_by(self, pdo: &EsiPdo) -> bool {
        pdo.entries
            .iter()
            .any(|e| e.index == self.index && e.subindex == self.subindex && e.bits == self.bits)
    }

    fn describe(self, dir: Dir) -> String {
        let what = match self.index {
            0x6040 => "controlword",
            0x60FF => "target velocity",
            0x6060 => "modes of operation",
            0x6041 => "statusword",
            0x6064 => "position actual value",
            0x606C => "velocity actual value",
            0x6061 => "modes of operation display",
            0x603F => "error code",
            0x6077 => "torque actual value",
            _ => "object",
        };
        format!(
            "0x{:04x}:{} {what} ({} bits, {})",
            self.index,
            self.subindex,
            self.bits,
            dir.label()
        )
    }
}

/// The needed (non-padding) objects of a direction.
fn needed(dir: Dir) -> Vec<Obj> {
    dir.template()
        .iter()
        .filter(|e| e.index != 0)
        .map(Obj::of)
        .collect()
}

/// One PDO of the section.
#[derive(Debug, Clone, PartialEq)]
struct Chosen {
    index: u16,
    fixed: bool,
    /// `(index, subindex, bits)`; index 0 is padding.
    entries: Vec<(u16, u8, u16)>,
    /// For the comment: the ESI's name and how the PDO was chosen.
    note: String,
}

impl Chosen {
    fn as_is(p: &EsiPdo, why: &str) -> Self {
        Self {
            index: p.index,
            fixed: p.fixed,
            entries: p
                .entries
                .iter()
                .map(|e| (e.index, e.subindex, e.bits))
                .collect(),
            note: format!("{}, {why}", one_line(&p.name)),
        }
    }
}

/// The outcome of one direction's choice.
enum Choice {
    Pdos(Vec<Chosen>),
    Missing(Vec<Obj>),
    /// Every object is carried, but only by PDOs that exclude each other.
    Conflict,
}

/// Whether `a` and `b` cannot be assigned together (either's `Exclude` names the other).
fn excluded(a: &EsiPdo, b: &EsiPdo) -> bool {
    a.excludes.contains(&b.index) || b.excludes.contains(&a.index)
}

fn choose(dev: &EsiDevice, dir: Dir) -> Choice {
    let pdos = dir.pdos(dev);
    let mandatory: Vec<&EsiPdo> = pdos.iter().filter(|p| p.mandatory).collect();
    let conflicting_mandatory = mandatory
        .iter()
        .enumerate()
        .any(|(k, a)| mandatory[k + 1..].iter().any(|b| excluded(a, b)));
    if conflicting_mandatory {
        return Choice::Conflict;
    }
    let editable = pdos
        .iter()
        .filter(|p| !p.fixed && dev.has_coe())
        .filter(|p| {
            mandatory
                .iter()
                .all(|m| m.index == p.index || !excluded(m, p))
        })
        .min_by_key(|p| (!p.mandatory, p.sm.is_none(), p.index));
    match editable {
        Some(e) => choose_editable(dev, dir, e, &mandatory),
        None => choose_fixed(dir, pdos, &mandatory),
    }
}

/// Whether the device offers `o` for mapping in direction `dir`: some PDO of that direction
/// carries it, or the dictionary lists it as mappable there.
fn offered(dev: &EsiDevice, dir: Dir, o: Obj) -> bool {
    dir.pdos(dev).iter().any(|p| o.carried_by(p))
        || (o.subindex == 0
            && dev.objects.iter().any(|x| {
                x.index == o.index
                    && x.bits == o.bits
                    && x.pdo_mapping.to_lowercase().contains(dir.flag())
            }))
}

fn choose_editable(dev: &EsiDevice, dir: Dir, pdo: &EsiPdo, mandatory: &[&EsiPdo]) -> Choice {
    let missing: Vec<Obj> = needed(dir)
        .into_iter()
        .filter(|&o| !offered(dev, dir, o))
        .collect();
    if !missing.is_empty() {
        return Choice::Missing(missing);
    }
    let others: Vec<&EsiPdo> = mandatory
        .iter()
        .copied()
        .filter(|m| m.index != pdo.index)
        .collect();
    let elsewhere = |o: Obj| others.iter().any(|m| o.carried_by(m));

    // The template, less what a kept mandatory PDO carries (with the padding that follows
    // it), then the optional objects the device offers.
    let mut entries = Vec::new();
    let mut kept_previous = false;
    for e in dir.template() {
        if e.index == 0 {
            if kept_previous {
                entries.push((0, 0, u16::from(e.bits)));
            }
            continue;
        }
        kept_previous = !elsewhere(Obj::of(e));
        if kept_previous {
            entries.push((e.index, e.subindex, u16::from(e.bits)));
        }
    }
    for &o in dir.optional() {
        if offered(dev, dir, o) && !elsewhere(o) {
            entries.push((o.index, o.subindex, o.bits));
        }
    }
    let bits: u32 = entries.iter().map(|e| u32::from(e.2)).sum();
    if !bits.is_multiple_of(8) {
        // Not with the templates above; kept for a whole byte per PDO whatever they hold.
        let pad = 8 - (bits % 8);
        entries.push((0, 0, u16::try_from(pad).unwrap_or(0)));
    }

    let mut out: Vec<Chosen> = others
        .iter()
        .map(|m| Chosen::as_is(m, "mandatory"))
        .collect();
    if !entries.is_empty() {
        out.push(Chosen {
            index: pdo.index,
            fixed: false,
            entries,
            note: format!("{}, editable: mapped as listed", one_line(&pdo.name)),
        });
    }
    out.sort_by_key(|c| c.index);
    Choice::Pdos(out)
}

fn choose_fixed(dir: Dir, pdos: &[EsiPdo], mandatory: &[&EsiPdo]) -> Choice {
    let need = needed(dir);
    let missing: Vec<Obj> = need
        .iter()
        .copied()
        .filter(|&o| !pdos.iter().any(|p| o.carried_by(p)))
        .collect();
    if !missing.is_empty() {
        return Choice::Missing(missing);
    }
    let optional: Vec<Obj> = dir
        .optional()
        .iter()
        .copied()
        .filter(|&o| pdos.iter().any(|p| o.carried_by(p)))
        .collect();
    let with_optional: Vec<Obj> = need.iter().chain(&optional).copied().collect();
    let best = cover(pdos, mandatory, &with_optional).or_else(|| {
        if optional.is_empty() {
            None
        } else {
            cover(pdos, mandatory, &need)
        }
    });
    match best {
        None => Choice::Conflict,
        Some(set) => {
            let mut out: Vec<Chosen> = set
                .iter()
                .map(|&k| {
                    let p = &pdos[k];
                    let why = match (p.mandatory, p.fixed) {
                        (true, _) => "mandatory",
                        (false, true) => "fixed",
                        (false, false) => "default mapping",
                    };
                    Chosen::as_is(p, why)
                })
                .collect();
            out.sort_by_key(|c| c.index);
            Choice::Pdos(out)
        }
    }
}

/// The best set of `pdos` (indices into it) that holds every mandatory PDO, carries every
/// object of `need` and holds no two PDOs that exclude each other: fewest bytes, then fewest
/// PDOs, then the lowest indices. `None` when there is none.
///
/// An exact branch and bound: the first object not yet carried is carried by one of the
/// PDOs that carry it, each tried in turn; a branch stops once it has more bytes than the
/// best set so far. Its depth is at most the number of needed objects.
fn cover(pdos: &[EsiPdo], mandatory: &[&EsiPdo], need: &[Obj]) -> Option<Vec<usize>> {
    struct Search<'a> {
        pdos: &'a [EsiPdo],
        need: &'a [Obj],
        best: Option<(u32, usize, Vec<u16>, Vec<usize>)>,
    }
    impl Search<'_> {
        fn key(&self, set: &[usize]) -> (u32, usize, Vec<u16>) {
            let bytes = set.iter().map(|&k| self.pdos[k].bytes()).sum();
            let mut idx: Vec<u16> = set.iter().map(|&k| self.pdos[k].index).collect();
            idx.sort_unstable();
            (bytes, set.len(), idx)
        }

        fn run(&mut self, set: &mut Vec<usize>) {
            let key = self.key(set);
            if let Some(b) = &self.best
                && key.0 > b.0
            {
                return;
            }
            let uncovered = self
                .need
                .iter()
                .find(|o| !set.iter().any(|&k| o.carried_by(&self.pdos[k])));
            let Some(&o) = uncovered else {
                let better = self
                    .best
                    .as_ref()
                    .is_none_or(|b| (key.0, key.1, &key.2) < (b.0, b.1, &b.2));
                if better {
                    self.best = Some((key.0, key.1, key.2, set.clone()));
                }
                return;
            };
            for k in 0..self.pdos.len() {
                let p = &self.pdos[k];
                if set.contains(&k)
                    || !o.carried_by(p)
                    || set.iter().any(|&s| excluded(&self.pdos[s], p))
                {
                    continue;
                }
                set.push(k);
                self.run(set);
                set.pop();
            }
        }
    }

    let mut set: Vec<usize> = (0..pdos.len())
        .filter(|&k| mandatory.iter().any(|m| m.index == pdos[k].index))
        .collect();
    let mut search = Search {
        pdos,
        need,
        best: None,
    };
    search.run(&mut set);
    search.best.map(|b| b.3)
}

/// The `[hal.ethercat.drive]` section for `dev` of `file` (see the module docs for the
/// choice of PDOs); `source` names the ESI file in the header comment.
///
/// # Errors
/// [`EsiError::MissingObjects`] when the device cannot carry a needed object (every missing
/// one of both directions is named), [`EsiError::NoPdoChoice`] when its PDOs carry them but
/// only in sets that `Exclude` forbids.
pub fn drive_section(file: &EsiFile, dev: &EsiDevice, source: &str) -> Result<String, EsiError> {
    let rx = choose(dev, Dir::Rx);
    let tx = choose(dev, Dir::Tx);
    let mut missing = Vec::new();
    for (choice, dir) in [(&rx, Dir::Rx), (&tx, Dir::Tx)] {
        if let Choice::Missing(objs) = choice {
            missing.extend(objs.iter().map(|o| o.describe(dir)));
        }
    }
    if !missing.is_empty() {
        return Err(EsiError::MissingObjects {
            device: dev.label(),
            missing,
        });
    }
    let pick = |choice: Choice, dir: Dir| match choice {
        Choice::Pdos(p) => Ok(p),
        Choice::Missing(_) | Choice::Conflict => Err(EsiError::NoPdoChoice {
            device: dev.label(),
            direction: dir.label(),
            objects: needed(dir)
                .iter()
                .map(|o| format!("0x{:04x}", o.index))
                .collect::<Vec<_>>()
                .join(", "),
        }),
    };
    let rx = pick(rx, Dir::Rx)?;
    let tx = pick(tx, Dir::Tx)?;

    let mailbox = match &dev.mailbox {
        None => "none".to_owned(),
        Some(m) => format!(
            "CoE {}, FoE {}, EoE {}, SoE {}",
            yes_no(m.coe),
            yes_no(m.foe),
            yes_no(m.eoe),
            yes_no(m.soe)
        ),
    };
    let dc = if dev.dc.is_empty() {
        "none".to_owned()
    } else {
        dev.dc
            .iter()
            .map(|m| {
                let sync0 = m
                    .cycle_time_sync0
                    .map_or_else(|| "not given".to_owned(), |c| c.to_string());
                format!(
                    "{} (AssignActivate 0x{:04x}, Sync0 cycle {sync0})",
                    one_line(&m.name),
                    m.assign_activate
                )
            })
            .collect::<Vec<_>>()
            .join(", ")
    };

    let mut s = String::new();
    let _ = writeln!(
        s,
        "# {} ({}), product 0x{:08x}, revision 0x{:08x}, from {}",
        one_line(&dev.name),
        one_line(&file.vendor_name),
        dev.product_code,
        dev.revision,
        one_line(source)
    );
    let _ = writeln!(s, "# mailbox: {mailbox}; distributed clocks: {dc}");
    let _ = writeln!(s, "[hal.ethercat.drive]");
    let _ = writeln!(s, "vendor_id = 0x{:08x}", file.vendor_id);
    let _ = writeln!(s, "product_code = 0x{:08x}", dev.product_code);
    let _ = writeln!(
        s,
        "revision = [0x{:08x}, 0x{:08x}]   # accepted revision range, inclusive",
        dev.revision, dev.revision
    );
    for (key, pdos) in [("rxpdo", &rx), ("txpdo", &tx)] {
        let _ = writeln!(s, "{key} = [");
        for p in pdos {
            let entries = p
                .entries
                .iter()
                .map(|&(index, sub, bits)| {
                    if index == 0 {
                        format!("\"pad:{bits}\"")
                    } else {
                        format!("\"0x{index:04x}:{sub}:{bits}\"")
                    }
                })
                .collect::<Vec<_>>()
                .join(", ");
            let fixed = if p.fixed { ", fixed = true" } else { "" };
            let _ = writeln!(
                s,
                "  {{ index = 0x{:04x}{fixed}, entries = [{entries}] }},   # {}",
                p.index, p.note
            );
        }
        let _ = writeln!(s, "]");
    }
    let _ = writeln!(s, "startup_sdos = [");
    let _ = writeln!(
        s,
        "  {{ object = \"0x6060:0\", type = \"i8\", value = 9 }},   # cyclic synchronous velocity"
    );
    let _ = writeln!(s, "]");
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    const ELMO: &str = include_str!("../../tests/fixtures/esi/elmo_gold_ecat_00010420_v11.xml");
    const INGENIA: &str = include_str!("../../tests/fixtures/esi/ingenia_evs_net_01.xml");
    /// ISO-8859-1, as Beckhoff ships it (the EL1252's name has a 'µ'): read through
    /// [`decode_text`], so `include_bytes!` rather than `include_str!`.
    const BECKHOFF: &[u8] = include_bytes!("../../tests/fixtures/esi/beckhoff_el1xxx.xml");

    fn elmo() -> EsiFile {
        parse(ELMO, "elmo_gold_ecat_00010420_v11.xml").unwrap()
    }

    fn ingenia() -> EsiFile {
        parse(INGENIA, "ingenia_evs_net_01.xml").unwrap()
    }

    fn beckhoff() -> EsiFile {
        parse(&decode_text(BECKHOFF), "beckhoff_el1xxx.xml").unwrap()
    }

    fn entry(index: u16, subindex: u8, bits: u16, name: &str, data_type: &str) -> EsiEntry {
        EsiEntry {
            index,
            subindex,
            bits,
            name: name.to_owned(),
            data_type: data_type.to_owned(),
        }
    }

    fn pad(bits: u16) -> EsiEntry {
        entry(0, 0, bits, "", "")
    }

    /// A parsed entry string: `(Some((index, subindex)), bits)`, `None` for padding.
    type Entry = (Option<(u16, u8)>, u16);
    /// A parsed PDO line: index, `fixed = true`, entries.
    type PdoLine = (u16, bool, Vec<Entry>);

    /// Reads an entry string of a drive section (`0xIIII:S:BITS`, `pad:BITS`), checking the
    /// index is four lowercase hex digits.
    fn parse_entry(s: &str) -> Entry {
        let parts: Vec<&str> = s.split(':').collect();
        match parts.as_slice() {
            ["pad", bits] => (None, bits.parse().unwrap()),
            [index, sub, bits] => {
                let hex = index.strip_prefix("0x").unwrap();
                assert_eq!(hex.len(), 4, "{s}: four hex digits");
                assert_eq!(hex, hex.to_lowercase(), "{s}: lowercase hex");
                (
                    Some((u16::from_str_radix(hex, 16).unwrap(), sub.parse().unwrap())),
                    bits.parse().unwrap(),
                )
            }
            _ => panic!("not an entry string: {s}"),
        }
    }

    /// A section's PDO lines under `key`: `(index, fixed, entries)`.
    fn pdo_lines(section: &str, key: &str) -> Vec<PdoLine> {
        let mut out = Vec::new();
        let mut lines = section.lines().skip_while(|l| *l != format!("{key} = ["));
        assert!(lines.next().is_some(), "no {key} array");
        for l in lines.take_while(|l| *l != "]") {
            let l = l.trim();
            let body = l.strip_prefix("{ index = 0x").unwrap();
            let index = u16::from_str_radix(&body[..4], 16).unwrap();
            let fixed = body[4..].starts_with(", fixed = true");
            let list = &l[l.find("entries = [").unwrap() + 11..l.find("] }").unwrap()];
            let entries = list
                .split(", ")
                .map(|e| parse_entry(e.trim_matches('"')))
                .collect();
            out.push((index, fixed, entries));
        }
        out
    }

    /// Every object of a section's PDOs under `key`, with its bits.
    fn objects_of(section: &str, key: &str) -> Vec<(u16, u16)> {
        pdo_lines(section, key)
            .into_iter()
            .flat_map(|(_, _, e)| e)
            .filter_map(|(o, bits)| o.map(|(i, _)| (i, bits)))
            .collect()
    }

    const RX_NEEDED: [(u16, u16); 3] = [(0x6040, 16), (0x60FF, 32), (0x6060, 8)];
    const TX_NEEDED: [(u16, u16); 5] = [
        (0x6041, 16),
        (0x6064, 32),
        (0x606C, 32),
        (0x6061, 8),
        (0x603F, 16),
    ];

    #[test]
    fn numbers_come_in_three_forms() {
        assert_eq!(parse_number("#x1A00"), Some(0x1A00));
        assert_eq!(parse_number("#x1a00"), Some(0x1A00));
        assert_eq!(parse_number("0x1A00"), Some(0x1A00));
        assert_eq!(parse_number("0X1a00"), Some(0x1A00));
        assert_eq!(parse_number("6656"), Some(6656));
        assert_eq!(parse_number("  #x0300 \n"), Some(0x300));
        assert_eq!(parse_number(" 61935618\t"), Some(61_935_618));
        assert_eq!(parse_number("0"), Some(0));
        for bad in [
            "", "#x", "0x", "1A00", "x1A00", "-1", "+1", "#x-1", "1 2", "#xG0",
        ] {
            assert_eq!(parse_number(bad), None, "{bad:?}");
        }
    }

    #[test]
    fn text_decodes_as_utf8_or_latin1() {
        assert_eq!(decode_text(b"\xEF\xBB\xBF<a/>"), "<a/>");
        assert_eq!(decode_text("1µs".as_bytes()), "1µs");
        assert_eq!(decode_text(b"1\xB5s"), "1µs");
    }

    #[test]
    fn elmo_gold_drive_is_read_as_written() {
        let f = elmo();
        assert_eq!(f.vendor_id, 0x9A);
        assert_eq!(f.vendor_name, "Elmo Motion Control");
        assert_eq!(f.devices.len(), 3);
        let d = &f.devices[2];
        assert_eq!(d.name, "Gold EtherCAT GCON Drive Rev:0x00010420");
        assert_eq!(d.type_name, "Elmo Drive");
        assert_eq!((d.product_code, d.revision), (0x0003_0924, 0x0001_0420));
        assert_eq!(
            d.mailbox,
            Some(EsiMailbox {
                coe: true,
                foe: true,
                eoe: true,
                soe: false
            })
        );
        assert_eq!(
            d.dc,
            vec![
                EsiDcMode {
                    name: "DC Sync".into(),
                    assign_activate: 0x0300,
                    cycle_time_sync0: Some(0)
                },
                EsiDcMode {
                    name: "DC Off".into(),
                    assign_activate: 0,
                    cycle_time_sync0: None
                },
            ]
        );
        assert_eq!((d.rxpdos.len(), d.txpdos.len()), (31, 35));

        let r = &d.rxpdos[0];
        assert_eq!((r.index, r.name.as_str()), (0x1600, "Outputs"));
        assert!(r.fixed && !r.mandatory);
        assert_eq!(r.sm, Some(2));
        assert_eq!(
            r.excludes,
            vec![0x1601, 0x1602, 0x1603, 0x1604, 0x1605, 0x1606]
        );
        assert_eq!(
            r.entries,
            vec![
                entry(0x607A, 0, 32, "Target Position", "DINT"),
                entry(0x60FE, 1, 32, "Digital Outputs", "UDINT"),
                entry(0x6040, 0, 16, "Control word", "UINT"),
            ]
        );
        // 0x1605 ends in an 8-bit gap written without a SubIndex.
        let r5 = d.rxpdos.iter().find(|p| p.index == 0x1605).unwrap();
        assert_eq!(r5.entries.len(), 7);
        assert_eq!(
            r5.entries[5],
            entry(0x6060, 0, 8, "Mode of operation", "SINT")
        );
        assert_eq!(r5.entries[6], pad(8));
        assert_eq!(r5.bytes(), 16);
        // The two editable PDOs have no entries.
        let editable: Vec<u16> = d
            .rxpdos
            .iter()
            .filter(|p| !p.fixed)
            .map(|p| p.index)
            .collect();
        assert_eq!(editable, vec![0x1607, 0x1608]);
        assert!(
            d.rxpdos
                .iter()
                .filter(|p| !p.fixed)
                .all(|p| p.entries.is_empty())
        );

        let t = d.txpdos.iter().find(|p| p.index == 0x1A02).unwrap();
        assert_eq!(t.sm, None);
        assert_eq!(t.excludes, vec![0x1A00, 0x1A01, 0x1A03, 0x1A04]);
        assert_eq!(
            t.entries,
            vec![
                entry(0x6064, 0, 32, "Position actual value", "DINT"),
                entry(0x6077, 0, 16, "Torque actual value", "INT"),
                entry(0x6041, 0, 16, "Status word", "UINT"),
                entry(0x6061, 0, 8, "Mode of operation display", "SINT"),
                pad(8),
            ]
        );
        let last = d.txpdos.last().unwrap();
        assert_eq!(last.index, 0x1A26);
        assert_eq!(
            last.entries,
            vec![entry(0x603F, 0, 16, "Error Code", "UINT")]
        );

        // The four dictionary objects kept in the fixture.
        let idx: Vec<u16> = d.objects.iter().map(|o| o.index).collect();
        assert_eq!(idx, vec![0x603F, 0x6040, 0x6041, 0x6077]);
        assert_eq!(
            d.objects[1],
            EsiObject {
                index: 0x6040,
                name: "Controlword".into(),
                data_type: "UINT".into(),
                bits: 16,
                pdo_mapping: "R".into()
            }
        );

        // The boot loader's description: one fixed PDO a side, no dictionary here.
        let boot = &f.devices[0];
        assert_eq!(boot.name, "Gold EtherCAT GCON Boot Rev:0x00000001");
        assert_eq!((boot.product_code, boot.revision), (0x0003_0924, 1));
        assert_eq!(boot.rxpdos[0].index, 0x1600);
        assert_eq!(
            boot.txpdos[0].entries[2],
            entry(0x6041, 0, 16, "Status word", "UINT")
        );
        assert!(boot.objects.is_empty());
    }

    #[test]
    fn ingenia_drive_is_read_as_written() {
        let f = ingenia();
        assert_eq!((f.vendor_id, f.vendor_name.as_str()), (0x29C, "Ingenia"));
        let [d] = f.devices.as_slice() else {
            panic!("one device")
        };
        // Only a German-tagged (1031) name: the first is taken.
        assert_eq!(
            (d.name.as_str(), d.type_name.as_str()),
            ("EVS-NET-01", "EVS-NET-01")
        );
        // Decimal ProductCode and RevisionNo.
        assert_eq!((d.product_code, d.revision), (61_935_618, 327_685));
        assert_eq!((d.product_code, d.revision), (0x03B1_1002, 0x0005_0005));
        let mb = d.mailbox.as_ref().unwrap();
        assert!(mb.coe && mb.eoe && mb.foe && !mb.soe);
        assert_eq!(
            d.dc.iter()
                .map(|m| (m.name.as_str(), m.assign_activate, m.cycle_time_sync0))
                .collect::<Vec<_>>(),
            vec![("Synchron", 0, Some(0)), ("DCSync", 0x300, Some(0))]
        );
        assert_eq!((d.rxpdos.len(), d.txpdos.len()), (3, 3));
        let r = &d.rxpdos[0];
        assert_eq!(
            (r.index, r.name.as_str(), r.fixed, r.mandatory, r.sm),
            (0x1600, "RPDO 1 mapping parameter", false, false, Some(2))
        );
        assert_eq!(r.excludes, vec![0x1601, 0x1602]);
        assert_eq!(
            r.entries,
            vec![
                entry(0x6040, 0, 16, "Control Word", "UINT"),
                entry(0x607A, 0, 32, "Position set-point", "DINT"),
                entry(0x60FF, 0, 32, "Velocity set-point", "DINT"),
                entry(0x6060, 0, 8, "Operation mode", "SINT"),
            ]
        );
        assert_eq!(d.rxpdos[1].sm, None);
        let t = &d.txpdos[2];
        assert_eq!(
            (t.index, t.excludes.clone()),
            (0x1A02, vec![0x1A00, 0x1A01])
        );
        assert_eq!(
            t.entries,
            vec![
                entry(0x6041, 0, 16, "Status Word", "UINT"),
                entry(0x606C, 0, 32, "Actual velocity", "DINT"),
            ]
        );
        let torque = d.objects.iter().find(|o| o.index == 0x6077).unwrap();
        assert_eq!(
            (torque.name.as_str(), torque.data_type.as_str(), torque.bits),
            ("Torque actual value", "INT", 16)
        );
        assert_eq!(torque.pdo_mapping, "t");
    }

    #[test]
    fn beckhoff_terminals_are_read_as_written() {
        let f = beckhoff();
        assert_eq!(f.vendor_id, 2);
        assert_eq!(f.vendor_name, "Beckhoff Automation GmbH & Co. KG");
        let ids: Vec<(&str, u32, u32)> = f
            .devices
            .iter()
            .map(|d| (d.type_name.as_str(), d.product_code, d.revision))
            .collect();
        assert_eq!(
            ids,
            vec![
                ("EL1002", 0x03EA_3052, 0x0012_0000),
                ("EL1008", 0x03F0_3052, 0x0011_0000),
                ("EL1008", 0x03F0_3052, 0x0012_0000),
                ("EL1252", 0x04E4_3052, 0x0016_0000),
            ]
        );
        // The English name is preferred over the German one.
        let el1008 = &f.devices[2];
        assert_eq!(el1008.name, "EL1008 8Ch. Dig. Input 24V, 3ms");
        assert_eq!(el1008.mailbox, None);
        assert!(el1008.dc.is_empty() && el1008.rxpdos.is_empty());
        assert_eq!(el1008.txpdos.len(), 8);
        for (k, p) in el1008.txpdos.iter().enumerate() {
            let k16 = u16::try_from(k).unwrap();
            assert_eq!(p.index, 0x1A00 + k16);
            assert_eq!(p.name, format!("Channel {}", k + 1));
            assert!(p.fixed && p.mandatory);
            assert_eq!(p.sm, Some(0));
            assert_eq!(
                p.entries,
                vec![entry(0x6000 + 0x10 * k16, 1, 1, "Input", "BOOL")]
            );
        }

        let el1252 = &f.devices[3];
        assert_eq!(
            el1252.name,
            "EL1252 2Ch. Fast Dig. Input 24V, 1µs, DC Latch"
        );
        assert_eq!(
            el1252.dc,
            vec![EsiDcMode {
                name: "DcLatch".into(),
                assign_activate: 0x0100,
                cycle_time_sync0: Some(0)
            }]
        );
        let t = &el1252.txpdos;
        assert_eq!(
            t[1].entries,
            vec![entry(0x6000, 2, 1, "Input", "BOOL"), pad(6)]
        );
        assert_eq!((t[2].name.as_str(), t[2].entries.len()), ("Reserved", 0));
        assert_eq!(t[3].index, 0x1A10);
        assert_eq!(t[3].entries[1], entry(0x1D09, 0xAF, 8, "Status2", "USINT"));
        assert_eq!(t[6].sm, Some(1));
        assert_eq!(t[6].entries.len(), 6);
    }

    #[test]
    fn elmo_drive_section_maps_the_editable_pdos() {
        let f = elmo();
        let d = f.find(Some("Elmo Drive"), Some(0x0003_0924)).unwrap();
        let s = drive_section(&f, d, "Elmo ECAT 00010420 V11.xml").unwrap();
        assert!(s.starts_with(
            "# Gold EtherCAT GCON Drive Rev:0x00010420 (Elmo Motion Control), product \
             0x00030924, revision 0x00010420, from Elmo ECAT 00010420 V11.xml\n"
        ));
        assert!(s.contains(
            "# mailbox: CoE yes, FoE yes, EoE yes, SoE no; distributed clocks: DC Sync \
             (AssignActivate 0x0300, Sync0 cycle 0), DC Off (AssignActivate 0x0000, Sync0 \
             cycle not given)\n"
        ));
        assert!(s.contains("\n[hal.ethercat.drive]\nvendor_id = 0x0000009a\n"));
        assert!(s.contains("\nproduct_code = 0x00030924\n"));
        assert!(s.contains("\nrevision = [0x00010420, 0x00010420]"));
        assert!(s.contains("\n  { object = \"0x6060:0\", type = \"i8\", value = 9 },"));
        assert_eq!(
            pdo_lines(&s, "rxpdo"),
            vec![(
                0x1607,
                false,
                vec![
                    (Some((0x6040, 0)), 16),
                    (Some((0x60FF, 0)), 32),
                    (Some((0x6060, 0)), 8),
                    (None, 8)
                ]
            )]
        );
        assert_eq!(
            pdo_lines(&s, "txpdo"),
            vec![(
                0x1A07,
                false,
                vec![
                    (Some((0x6041, 0)), 16),
                    (Some((0x6064, 0)), 32),
                    (Some((0x606C, 0)), 32),
                    (Some((0x6061, 0)), 8),
                    (None, 8),
                    (Some((0x603F, 0)), 16),
                    (Some((0x6077, 0)), 16)
                ]
            )]
        );
        assert!(s.contains(
            "  { index = 0x1607, entries = [\"0x6040:0:16\", \"0x60ff:0:32\", \"0x6060:0:8\", \"pad:8\"] },"
        ));
        // The layout the master maps (hal::ethercat): the same entries, torque appended.
        let rx: Vec<(u16, u16)> = DRIVE_RXPDO
            .entries
            .iter()
            .filter(|e| e.index != 0)
            .map(|e| (e.index, u16::from(e.bits)))
            .collect();
        assert_eq!(objects_of(&s, "rxpdo"), rx);
    }

    #[test]
    fn elmo_fixed_pdos_are_chosen_by_fewest_bytes_honouring_exclude() {
        let f = elmo();
        let mut d = f.find(None, Some(0x0003_0924)).unwrap().clone();
        d.rxpdos.retain(|p| p.fixed);
        d.txpdos.retain(|p| p.fixed);
        let s = drive_section(&f, &d, "fixed only").unwrap();
        let rx = pdo_lines(&s, "rxpdo");
        // 0x1601 (target velocity, controlword: 6 bytes) and 0x160B (mode and a gap: 2):
        // 8 bytes in two PDOs, where 0x160A + 0x160B + 0x161C is 8 bytes in three and 0x1605
        // alone 16.
        assert_eq!(
            rx.iter().map(|p| p.0).collect::<Vec<_>>(),
            vec![0x1601, 0x160B]
        );
        assert!(rx.iter().all(|p| p.1), "fixed = true on fixed PDOs");
        assert_eq!(
            rx[0].2,
            vec![(Some((0x60FF, 0)), 32), (Some((0x6040, 0)), 16)]
        );
        let tx = pdo_lines(&s, "txpdo");
        // 0x1A02 (position, torque, statusword, mode display: 10 bytes), 0x1A11 (velocity: 4)
        // and 0x1A26 (error code: 2): 16 bytes, torque included.
        assert_eq!(
            tx.iter().map(|p| p.0).collect::<Vec<_>>(),
            vec![0x1A02, 0x1A11, 0x1A26]
        );
        let mut got = objects_of(&s, "txpdo");
        got.sort_unstable();
        let mut want = TX_NEEDED.to_vec();
        want.push((0x6077, 16));
        want.sort_unstable();
        assert_eq!(got, want);
        assert!(s.contains("  { index = 0x1a26, fixed = true, entries = [\"0x603f:0:16\"] },"));

        // A mandatory 0x1605 is kept, and its Exclude keeps 0x1601 out: 0x1605 alone carries
        // target velocity, controlword and mode.
        let mut m = d.clone();
        m.rxpdos
            .iter_mut()
            .find(|p| p.index == 0x1605)
            .unwrap()
            .mandatory = true;
        let s = drive_section(&f, &m, "mandatory").unwrap();
        assert_eq!(
            pdo_lines(&s, "rxpdo")
                .iter()
                .map(|p| p.0)
                .collect::<Vec<_>>(),
            vec![0x1605]
        );

        // Two mandatory PDOs that exclude each other leave no choice.
        m.rxpdos
            .iter_mut()
            .find(|p| p.index == 0x1601)
            .unwrap()
            .mandatory = true;
        let e = drive_section(&f, &m, "conflict").unwrap_err();
        assert!(
            matches!(
                e,
                EsiError::NoPdoChoice {
                    direction: "RxPDO",
                    ..
                }
            ),
            "{e}"
        );

        // Without the single-object error-code PDO nothing carries 0x603F.
        let mut n = d.clone();
        n.txpdos.retain(|p| p.index != 0x1A26);
        let e = drive_section(&f, &n, "no error code").unwrap_err();
        let EsiError::MissingObjects { missing, .. } = &e else {
            panic!("{e}")
        };
        assert_eq!(
            missing,
            &vec!["0x603f:0 error code (16 bits, TxPDO)".to_owned()]
        );
    }

    #[test]
    fn a_drive_without_coe_is_not_remapped() {
        let f = elmo();
        let mut d = f.find(None, Some(0x0003_0924)).unwrap().clone();
        d.mailbox = None;
        let s = drive_section(&f, &d, "no CoE").unwrap();
        // The editable 0x1607 and 0x1A07 cannot be written: the fixed choice as above.
        assert_eq!(
            pdo_lines(&s, "rxpdo")
                .iter()
                .map(|p| p.0)
                .collect::<Vec<_>>(),
            vec![0x1601, 0x160B]
        );
        assert!(s.contains("# mailbox: none;"));
    }

    #[test]
    fn ingenia_drive_without_an_error_code_is_refused() {
        let f = ingenia();
        let d = f.find(Some("evs-net-01"), None).unwrap();
        let e = drive_section(&f, d, "ingenia_esi.xml").unwrap_err();
        let EsiError::MissingObjects { device, missing } = &e else {
            panic!("{e}")
        };
        assert!(device.starts_with("EVS-NET-01 (product 0x03b11002"));
        assert_eq!(
            missing,
            &vec!["0x603f:0 error code (16 bits, TxPDO)".to_owned()]
        );
        assert!(e.to_string().contains("0x603f"), "{e}");

        // Given 0x603F in its dictionary, its editable PDOs are mapped, torque included
        // (the dictionary marks 0x6077 TxPDO-mappable), and the default-assigned 0x1600
        // and 0x1A00 are the ones used.
        let mut d = d.clone();
        d.objects.push(EsiObject {
            index: 0x603F,
            name: "Error code".into(),
            data_type: "UINT".into(),
            bits: 16,
            pdo_mapping: "t".into(),
        });
        let s = drive_section(&f, &d, "ingenia_esi.xml").unwrap();
        let rx = pdo_lines(&s, "rxpdo");
        let tx = pdo_lines(&s, "txpdo");
        assert_eq!((rx.len(), rx[0].0, rx[0].1), (1, 0x1600, false));
        assert_eq!((tx.len(), tx[0].0, tx[0].1), (1, 0x1A00, false));
        assert_eq!(objects_of(&s, "rxpdo"), RX_NEEDED.to_vec());
        let mut want = TX_NEEDED.to_vec();
        want.push((0x6077, 16));
        assert_eq!(objects_of(&s, "txpdo"), want);
        assert!(s.contains(
            "# mailbox: CoE yes, FoE yes, EoE yes, SoE no; distributed clocks: Synchron \
             (AssignActivate 0x0000, Sync0 cycle 0), DCSync (AssignActivate 0x0300, Sync0 cycle 0)"
        ));

        // A wrong bit size in the dictionary does not count.
        let last = d.objects.last_mut().unwrap();
        last.bits = 32;
        assert!(matches!(
            drive_section(&f, &d, "x"),
            Err(EsiError::MissingObjects { .. })
        ));
    }

    #[test]
    fn every_section_line_is_well_formed() {
        let f = elmo();
        let d = f.find(None, Some(0x0003_0924)).unwrap();
        let s = drive_section(&f, d, "a\nb").unwrap();
        // The source's line break does not break the comment.
        assert!(s.lines().next().unwrap().ends_with("from a b"));
        for l in s.lines() {
            let ok = l.starts_with('#')
                || l == "[hal.ethercat.drive]"
                || l == "]"
                || l.starts_with("  { ")
                || l.split_once(" = ").is_some();
            assert!(ok, "{l}");
        }
        for key in ["rxpdo", "txpdo"] {
            for (_, _, entries) in pdo_lines(&s, key) {
                let bits: u16 = entries.iter().map(|e| e.1).sum();
                assert!(bits.is_multiple_of(8), "whole bytes per PDO");
            }
        }
    }

    #[test]
    fn io_terminals_refuse_a_drive_section() {
        let f = beckhoff();
        let d = f.find(Some("EL1008"), None).unwrap();
        let e = drive_section(&f, d, "Beckhoff EL1xxx.xml").unwrap_err();
        let EsiError::MissingObjects { device, missing } = &e else {
            panic!("{e}")
        };
        assert_eq!(
            device,
            "EL1008 8Ch. Dig. Input 24V, 3ms (product 0x03f03052, revision 0x00120000)"
        );
        let got: Vec<&str> = missing
            .iter()
            .map(|m| m.split(' ').next().unwrap())
            .collect();
        assert_eq!(
            got,
            vec![
                "0x6040:0", "0x60ff:0", "0x6060:0", "0x6041:0", "0x6064:0", "0x606c:0", "0x6061:0",
                "0x603f:0"
            ]
        );
        assert!(
            e.to_string()
                .contains("0x6040:0 controlword (16 bits, RxPDO)"),
            "{e}"
        );

        // The Elmo boot loader: controlword and statusword, not the rest.
        let f = elmo();
        let boot = &f.devices[0];
        let e = drive_section(&f, boot, "x").unwrap_err();
        let EsiError::MissingObjects { missing, .. } = &e else {
            panic!("{e}")
        };
        let got: Vec<&str> = missing
            .iter()
            .map(|m| m.split(' ').next().unwrap())
            .collect();
        assert_eq!(
            got,
            vec!["0x60ff:0", "0x6060:0", "0x606c:0", "0x6061:0", "0x603f:0"]
        );
    }

    #[test]
    fn find_by_name_type_or_product() {
        let f = beckhoff();
        // Several revisions: the highest.
        let d = f.find(Some("el1008"), None).unwrap();
        assert_eq!((d.product_code, d.revision), (0x03F0_3052, 0x0012_0000));
        assert_eq!(f.find(None, Some(0x03F0_3052)).unwrap(), d);
        assert_eq!(
            f.find(Some("EL1008 8ch. dig. input 24v, 3ms"), None)
                .unwrap(),
            d
        );
        assert_eq!(
            f.find(Some(" EL1252 "), Some(0x04E4_3052))
                .unwrap()
                .revision,
            0x0016_0000
        );

        let e = f.find(Some("EL3102"), None).unwrap_err();
        let EsiError::UnknownDevice { available, .. } = &e else {
            panic!("{e}")
        };
        assert_eq!(available.len(), 3);
        let msg = e.to_string();
        for name in ["EL1002", "EL1008", "EL1252"] {
            assert!(msg.contains(name), "{msg}");
        }
        assert!(msg.contains("'EL3102'"), "{msg}");
        // Name and product must both match.
        assert!(matches!(
            f.find(Some("EL1008"), Some(0x03EA_3052)),
            Err(EsiError::UnknownDevice { .. })
        ));
        assert!(matches!(
            f.find(None, Some(0x1234)),
            Err(EsiError::UnknownDevice { .. })
        ));

        // Elmo's Type text "Elmo Drive" covers two products.
        let f = elmo();
        let e = f.find(Some("elmo drive"), None).unwrap_err();
        let EsiError::Ambiguous { candidates, .. } = &e else {
            panic!("{e}")
        };
        assert_eq!(candidates.len(), 3);
        assert_eq!(
            f.find(Some("Elmo Drive"), Some(0x0003_0924))
                .unwrap()
                .revision,
            0x0001_0420
        );
        assert_eq!(
            f.find(
                Some("Gold EtherCAT GCON Boot Rev:0x00000001"),
                Some(0x0003_0925)
            )
            .unwrap()
            .product_code,
            0x0003_0925
        );
        // The only device of a file needs no name.
        assert_eq!(ingenia().find(None, None).unwrap().type_name, "EVS-NET-01");
        assert!(matches!(
            f.find(None, None),
            Err(EsiError::Ambiguous { .. })
        ));
    }

    #[test]
    fn device_list_has_one_line_per_device() {
        let list = device_list(&elmo());
        let lines: Vec<&str> = list.lines().collect();
        assert_eq!(lines.len(), 3);
        assert_eq!(
            lines[2],
            "Gold EtherCAT GCON Drive Rev:0x00010420 (Elmo Drive): product 0x00030924, \
             revision 0x00010420, 31 RxPDO, 35 TxPDO, CoE yes, DC: DC Sync 0x0300, DC Off 0x0000"
        );
        let list = device_list(&beckhoff());
        assert_eq!(
            list.lines().nth(1).unwrap(),
            "EL1008 8Ch. Dig. Input 24V, 3ms (EL1008): product 0x03f03052, revision 0x00110000, \
             0 RxPDO, 8 TxPDO, CoE no, DC: none"
        );
        assert!(
            list.lines()
                .nth(3)
                .unwrap()
                .ends_with("CoE no, DC: DcLatch 0x0100")
        );
    }

    const MINI: &str = r##"<?xml version="1.0"?>
<EtherCATInfo>
  <Vendor><Id>#x00000002</Id><Name>V</Name></Vendor>
  <Descriptions><Devices>
    <Device><Type ProductCode="#x1" RevisionNo="0x2">A</Type></Device>
    <Device>
      <Type ProductCode="3" RevisionNo="4">B</Type>
      <TxPdo Fixed="true"><Index>#x1a00</Index>
        <Entry><Index>#x6041</Index><BitLen>16</BitLen></Entry>
        <Entry><Index>0</Index><BitLen>8</BitLen></Entry>
        <Entry><Index>#x6061</Index><SubIndex>0</SubIndex><BitLen>8</BitLen></Entry>
      </TxPdo>
    </Device>
  </Devices></Descriptions>
</EtherCATInfo>"##;

    #[test]
    fn a_small_file_reads_and_defaults() {
        let f = parse(MINI, "mini.xml").unwrap();
        assert_eq!((f.vendor_id, f.devices.len()), (2, 2));
        let a = &f.devices[0];
        assert_eq!((a.name.as_str(), a.product_code, a.revision), ("A", 1, 2));
        assert!(a.mailbox.is_none() && a.rxpdos.is_empty() && a.objects.is_empty());
        let b = &f.devices[1];
        assert_eq!((b.product_code, b.revision), (3, 4));
        assert!(b.txpdos[0].fixed && !b.txpdos[0].mandatory);
        assert_eq!(b.txpdos[0].entries[1], pad(8));
        assert_eq!(b.txpdos[0].bytes(), 4);
    }

    #[test]
    fn a_broken_bit_length_names_its_path_and_value() {
        let xml = MINI.replace(
            "<SubIndex>0</SubIndex><BitLen>8</BitLen>",
            "<SubIndex>0</SubIndex><BitLen>8 bits</BitLen>",
        );
        let e = parse(&xml, "mini.xml").unwrap_err();
        assert_eq!(
            e,
            EsiError::Value {
                file: "mini.xml".into(),
                line: 11,
                path: "Descriptions/Devices/Device[2]/TxPdo[1]/Entry[3]/BitLen".into(),
                value: "8 bits".into(),
                expected: U16,
            }
        );
        assert_eq!(
            e.to_string(),
            "mini.xml:11: Descriptions/Devices/Device[2]/TxPdo[1]/Entry[3]/BitLen is \"8 bits\"; \
             expected a number from 0 to 65535 (#x.., 0x.. or decimal)"
        );

        // In a real file: Ingenia's first entry.
        let xml = INGENIA.replacen("<BitLen>16</BitLen>", "<BitLen>#x1OO</BitLen>", 1);
        let e = parse(&xml, "ingenia.xml").unwrap_err();
        let EsiError::Value { path, value, .. } = &e else {
            panic!("{e}")
        };
        assert_eq!(
            path,
            "Descriptions/Devices/Device[1]/RxPdo[1]/Entry[1]/BitLen"
        );
        assert_eq!(value, "#x1OO");

        // Too large for its field.
        let xml = MINI.replace("<Index>#x1a00</Index>", "<Index>#x11a00</Index>");
        let e = parse(&xml, "mini.xml").unwrap_err();
        assert!(
            e.to_string().contains(
                "Device[2]/TxPdo[1]/Index is \"#x11a00\"; expected a number from 0 to 65535"
            ),
            "{e}"
        );
        // A boolean that is not one.
        let xml = MINI.replace("Fixed=\"true\"", "Fixed=\"yes\"");
        let e = parse(&xml, "mini.xml").unwrap_err();
        assert!(
            e.to_string()
                .contains("TxPdo[1]/@Fixed is \"yes\"; expected 1, 0, true or false"),
            "{e}"
        );
    }

    #[test]
    fn missing_required_parts_are_named() {
        let xml = MINI.replace(
            "<Type ProductCode=\"3\" RevisionNo=\"4\">",
            "<Type RevisionNo=\"4\">",
        );
        let e = parse(&xml, "mini.xml").unwrap_err();
        assert_eq!(
            e,
            EsiError::Missing {
                file: "mini.xml".into(),
                line: 7,
                path: "Descriptions/Devices/Device[2]/Type/@ProductCode".into(),
                expected: "the product code",
            }
        );
        let xml = MINI.replace(
            "<Entry><Index>#x6041</Index><BitLen>16</BitLen>",
            "<Entry><Index>#x6041</Index>",
        );
        let e = parse(&xml, "mini.xml").unwrap_err();
        assert!(
            e.to_string()
                .contains("Descriptions/Devices/Device[2]/TxPdo[1]/Entry[1]/BitLen is missing"),
            "{e}"
        );
        let xml = MINI.replace("<Id>#x00000002</Id>", "");
        let e = parse(&xml, "mini.xml").unwrap_err();
        assert!(
            e.to_string()
                .starts_with("mini.xml:3: Vendor/Id is missing"),
            "{e}"
        );
        let xml = MINI.replace("<Index>#x1a00</Index>", "");
        let e = parse(&xml, "mini.xml").unwrap_err();
        assert!(
            e.to_string()
                .contains("Device[2]/TxPdo[1]/Index is missing"),
            "{e}"
        );
        let xml = MINI.replace(
            "<Vendor><Id>#x00000002</Id><Name>V</Name></Vendor>",
            "<Vendor><Id>two</Id></Vendor>",
        );
        let e = parse(&xml, "mini.xml").unwrap_err();
        assert!(e.to_string().contains("Vendor/Id is \"two\""), "{e}");

        // In a real file: the Elmo drive's ProductCode.
        let xml = ELMO.replacen(
            "ProductCode=\"#x00030924\" RevisionNo=\"#x00010420\"",
            "RevisionNo=\"#x00010420\"",
            1,
        );
        let e = parse(&xml, "elmo.xml").unwrap_err();
        assert!(
            e.to_string()
                .contains("Descriptions/Devices/Device[3]/Type/@ProductCode is missing"),
            "{e}"
        );
    }

    #[test]
    fn malformed_xml_names_the_file_and_position() {
        let cut = &ELMO[..ELMO.find("<TxPdo Fixed=\"1\" Sm=\"3\">").unwrap() + 300];
        let e = parse(cut, "elmo.xml").unwrap_err();
        assert!(
            matches!(e, EsiError::Xml { ref file, .. } if file == "elmo.xml"),
            "{e}"
        );
        let e = parse(
            "<EtherCATInfo>\n  <Vendor><Id>1</Vendor>\n</EtherCATInfo>",
            "bad.xml",
        )
        .unwrap_err();
        let EsiError::Xml { line, .. } = &e else {
            panic!("{e}")
        };
        assert_eq!(*line, 2);
        assert!(e.to_string().starts_with("bad.xml:2:"), "{e}");
        let e = parse("<robot name=\"r\"/>", "r.urdf").unwrap_err();
        assert_eq!(
            e.to_string(),
            "r.urdf: the root element is <robot>; expected <EtherCATInfo> (an ESI file)"
        );
    }
}
