//! The virtual drive's object dictionary: the CiA 301 / ETG.1000.6 communication area and the
//! CiA 402 objects of a drive in cyclic synchronous torque mode, each with its data type, bit
//! length and access rights (ETG.1000.6 5.6.3.6: read/write per AL state, PDO mappable), as
//! the SDO server ([`super::coe`]) serves them and SDO information lists them.
//!
//! The values are bytes, little endian, of exactly the entry's size (strings: their length).
//! The drive's own state (statusword, position, velocity, torque, error code) is written into
//! its objects by the drive ([`super::Slave`]), so that an SDO upload and the process data
//! read the same value.
//!
//! The objects ([`Dictionary::cia402_drive`]):
//!
//! | index | object | access |
//! |---|---|---|
//! | 0x1000 | device type (0x00020192: servo drive, profile 402) | ro |
//! | 0x1001 | error register (bit 0 generic, bit 1 current) | ro, TxPDO |
//! | 0x1008 / 0x1009 / 0x100A | device name, hardware and software version (strings) | ro |
//! | 0x1018 | identity: vendor, product, revision, serial | ro |
//! | 0x1600 | RxPDO mapping (8 entries) | rw in PRE-OP |
//! | 0x1A00 | TxPDO mapping (8 entries) | rw in PRE-OP |
//! | 0x1C00 | SyncManager communication types (mailbox out/in, outputs, inputs) | ro |
//! | 0x1C12 / 0x1C13 | RxPDO / TxPDO assignment of SM2 / SM3 | rw in PRE-OP |
//! | 0x1C32 / 0x1C33 | SM output / input synchronisation parameters (ETG.1020) | sync mode rw in PRE-OP |
//! | 0x2000 | this virtual drive's configuration, as text | ro |
//! | 0x603F | error code | ro, TxPDO |
//! | 0x6040 / 0x6041 | controlword / statusword | rw, RxPDO / ro, TxPDO |
//! | 0x605A | quick stop option code (6: stop on the quick stop ramp, stay in Quick stop active) | ro |
//! | 0x6060 / 0x6061 | modes of operation (0 or 10, CST) / display | rw, RxPDO / ro, TxPDO |
//! | 0x6064 / 0x606C | position actual (counts) / velocity actual (counts/s) | ro, TxPDO |
//! | 0x6071 | target torque (per mille of rated) | rw, RxPDO |
//! | 0x6072 | max torque (per mille of rated) | rw, RxPDO |
//! | 0x6076 | motor rated torque (mN m) | rw |
//! | 0x6077 | torque actual (per mille of rated) | ro, TxPDO |
//! | 0x6502 | supported drive modes (bit 9: CST) | ro |

/// CoE data types (ETG.1000.6 Table 64, CiA 301 7.4.7).
pub mod data_type {
    /// BOOLEAN.
    pub const BOOLEAN: u16 = 0x0001;
    /// INTEGER8.
    pub const INTEGER8: u16 = 0x0002;
    /// INTEGER16.
    pub const INTEGER16: u16 = 0x0003;
    /// INTEGER32.
    pub const INTEGER32: u16 = 0x0004;
    /// UNSIGNED8.
    pub const UNSIGNED8: u16 = 0x0005;
    /// UNSIGNED16.
    pub const UNSIGNED16: u16 = 0x0006;
    /// UNSIGNED32.
    pub const UNSIGNED32: u16 = 0x0007;
    /// VISIBLE_STRING.
    pub const VISIBLE_STRING: u16 = 0x0009;
    /// PDO_MAPPING (a mapping record).
    pub const PDO_MAPPING: u16 = 0x0021;
    /// IDENTITY (0x1018's record).
    pub const IDENTITY: u16 = 0x0023;
    /// SM_SYNCHRONISATION (0x1C32 / 0x1C33's record).
    pub const SM_SYNCHRONISATION: u16 = 0x0029;
}

/// Object access bits (ETG.1000.6 5.6.3.6.2, the entry description's "object access").
pub mod access {
    /// Readable in PRE-OP.
    pub const READ_PREOP: u16 = 1 << 0;
    /// Readable in SAFE-OP.
    pub const READ_SAFEOP: u16 = 1 << 1;
    /// Readable in OP.
    pub const READ_OP: u16 = 1 << 2;
    /// Writable in PRE-OP.
    pub const WRITE_PREOP: u16 = 1 << 3;
    /// Writable in SAFE-OP.
    pub const WRITE_SAFEOP: u16 = 1 << 4;
    /// Writable in OP.
    pub const WRITE_OP: u16 = 1 << 5;
    /// Mappable in an RxPDO (outputs).
    pub const RXPDO: u16 = 1 << 6;
    /// Mappable in a TxPDO (inputs).
    pub const TXPDO: u16 = 1 << 7;
    /// Read only, in every state.
    pub const RO: u16 = READ_PREOP | READ_SAFEOP | READ_OP;
    /// Read and write, in every state.
    pub const RW: u16 = RO | WRITE_PREOP | WRITE_SAFEOP | WRITE_OP;
    /// Readable always, writable in PRE-OP only (the PDO configuration).
    pub const RW_PREOP: u16 = RO | WRITE_PREOP;
    /// Any write bit.
    pub const WRITE: u16 = WRITE_PREOP | WRITE_SAFEOP | WRITE_OP;
}

/// The object code of an object (ETG.1000.5 6.1.4.2.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObjectCode {
    /// A single value (sub-index 0 only).
    Var = 7,
    /// Entries of one type, sub-index 0 their count.
    Array = 8,
    /// Entries of several types, sub-index 0 their count.
    Record = 9,
}

/// One sub-index of an object.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Entry {
    /// Its sub-index.
    pub sub: u8,
    /// Its name (SDO information).
    pub name: &'static str,
    /// Its data type ([`data_type`]).
    pub data_type: u16,
    /// Its access ([`access`]).
    pub access: u16,
    /// Its value, little endian, of the entry's size.
    pub value: Vec<u8>,
}

impl Entry {
    /// Its size in bits (a string's: its bytes).
    pub fn bits(&self) -> u16 {
        (8 * self.value.len()) as u16
    }
}

/// An object: its index, name, code, data type and entries (sub-index 0 first, contiguous).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Object {
    /// Its index.
    pub index: u16,
    /// Its name (SDO information).
    pub name: &'static str,
    /// VAR, ARRAY or RECORD.
    pub code: ObjectCode,
    /// The data type of a VAR or of an ARRAY's elements; a RECORD's structure type.
    pub data_type: u16,
    /// The entries, by sub-index from 0.
    pub entries: Vec<Entry>,
}

impl Object {
    /// Its largest sub-index.
    pub fn max_sub(&self) -> u8 {
        self.entries.last().map_or(0, |e| e.sub)
    }

    /// The entry `sub`.
    pub fn entry(&self, sub: u8) -> Option<&Entry> {
        self.entries.get(usize::from(sub))
    }
}

/// Why an object or entry is not there: its SDO abort code.
pub mod missing {
    /// 0x06020000: the object does not exist in the object dictionary.
    pub const OBJECT: u32 = 0x0602_0000;
    /// 0x06090011: the sub-index does not exist.
    pub const SUB_INDEX: u32 = 0x0609_0011;
}

/// The dictionary: objects by index.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Dictionary {
    objects: Vec<Object>,
}

/// What a drive's dictionary says of it ([`Dictionary::cia402_drive`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DriveIdentity {
    /// Vendor id (0x1018:1, SII).
    pub vendor_id: u32,
    /// Product code (0x1018:2, SII).
    pub product_code: u32,
    /// Revision (0x1018:3, SII).
    pub revision: u32,
    /// Serial number (0x1018:4, SII).
    pub serial: u32,
    /// Device name (0x1008, the SII's name).
    pub name: &'static str,
    /// Motor rated torque, mN m (0x6076).
    pub rated_torque_mnm: u32,
    /// Max torque, per mille of rated (0x6072).
    pub max_torque_permille: u16,
    /// 0x2000: the virtual drive's configuration, as text.
    pub configuration: String,
}

/// The largest number of entries of a PDO mapping object.
pub const MAX_PDO_ENTRIES: u8 = 8;

fn var(index: u16, name: &'static str, ty: u16, access: u16, value: Vec<u8>) -> Object {
    Object {
        index,
        name,
        code: ObjectCode::Var,
        data_type: ty,
        entries: vec![Entry {
            sub: 0,
            name,
            data_type: ty,
            access,
            value,
        }],
    }
}

/// An ARRAY or RECORD: sub-index 0 (UNSIGNED8, `count_access`) holds `count`, then `entries`
/// from sub-index 1.
fn compound(
    index: u16,
    name: &'static str,
    code: ObjectCode,
    ty: u16,
    count: u8,
    count_access: u16,
    entries: Vec<(&'static str, u16, u16, Vec<u8>)>,
) -> Object {
    let mut all = vec![Entry {
        sub: 0,
        name: "Number of entries",
        data_type: data_type::UNSIGNED8,
        access: count_access,
        value: vec![count],
    }];
    for (k, (name, ty, access, value)) in entries.into_iter().enumerate() {
        all.push(Entry {
            sub: k as u8 + 1,
            name,
            data_type: ty,
            access,
            value,
        });
    }
    Object {
        index,
        name,
        code,
        data_type: ty,
        entries: all,
    }
}

/// A PDO mapping object (0x1600 / 0x1A00) holding `entries` (index << 16 | sub << 8 | bits).
fn mapping(index: u16, name: &'static str, entries: &[u32]) -> Object {
    let slots = (0..MAX_PDO_ENTRIES)
        .map(|k| {
            let v = entries.get(usize::from(k)).copied().unwrap_or(0);
            (
                "Mapped object",
                data_type::UNSIGNED32,
                access::RW_PREOP,
                v.to_le_bytes().to_vec(),
            )
        })
        .collect();
    let mut o = compound(
        index,
        name,
        ObjectCode::Record,
        data_type::UNSIGNED32,
        entries.len() as u8,
        access::RW_PREOP,
        slots,
    );
    o.data_type = data_type::PDO_MAPPING;
    o
}

/// A PDO assignment object (0x1C12 / 0x1C13) assigning `pdo` (none: 0 entries).
fn assignment(index: u16, name: &'static str, pdo: Option<u16>) -> Object {
    compound(
        index,
        name,
        ObjectCode::Array,
        data_type::UNSIGNED16,
        u8::from(pdo.is_some()),
        access::RW_PREOP,
        vec![(
            "Assigned PDO",
            data_type::UNSIGNED16,
            access::RW_PREOP,
            pdo.unwrap_or(0).to_le_bytes().to_vec(),
        )],
    )
}

/// An SM synchronisation object (0x1C32 / 0x1C33, ETG.1020 Table 86/87).
fn sm_sync(index: u16, name: &'static str) -> Object {
    use data_type::{UNSIGNED16 as U16, UNSIGNED32 as U32};
    let ro = access::RO;
    let mut o = compound(
        index,
        name,
        ObjectCode::Record,
        U16,
        10,
        ro,
        vec![
            ("Sync mode", U16, access::RW_PREOP, vec![0; 2]),
            ("Cycle time", U32, ro, vec![0; 4]),
            ("Shift time", U32, ro, vec![0; 4]),
            // Free run, DC SYNC0 (bit 2) and SYNC1 (bit 3).
            (
                "Sync modes supported",
                U16,
                ro,
                0x000Du16.to_le_bytes().to_vec(),
            ),
            (
                "Minimum cycle time",
                U32,
                ro,
                MIN_CYCLE_NS.to_le_bytes().to_vec(),
            ),
            ("Calc and copy time", U32, ro, vec![0; 4]),
            ("Minimum delay time", U32, ro, vec![0; 4]),
            ("Get cycle time", U16, access::RW_PREOP, vec![0; 2]),
            ("Delay time", U32, ro, vec![0; 4]),
            ("Sync0 cycle time", U32, ro, vec![0; 4]),
        ],
    );
    o.data_type = data_type::SM_SYNCHRONISATION;
    o
}

/// The shortest cycle the drive supports (0x1C32:5), ns.
pub const MIN_CYCLE_NS: u32 = 125_000;

/// Device type (0x1000): servo drive (bits 16-23 = 0x02), profile 402.
pub const DEVICE_TYPE_SERVO_402: u32 = 0x0002_0192;

/// The default RxPDO 0x1600: controlword, target torque, modes of operation (the driver's).
pub const DEFAULT_RXPDO: [u32; 3] = [0x6040_0010, 0x6071_0010, 0x6060_0008];
/// The default TxPDO 0x1A00: statusword, position, velocity, torque actual, error code.
pub const DEFAULT_TXPDO: [u32; 5] = [
    0x6041_0010,
    0x6064_0020,
    0x606C_0020,
    0x6077_0010,
    0x603F_0010,
];

/// Modes of operation (0x6060) the drive accepts: none (0) and cyclic synchronous torque (10).
pub const SUPPORTED_MODES: [i8; 2] = [0, 10];

impl Dictionary {
    /// The dictionary of a CiA 402 drive in CST (module docs), with the default mapping
    /// ([`DEFAULT_RXPDO`], [`DEFAULT_TXPDO`]).
    pub fn cia402_drive(id: &DriveIdentity) -> Self {
        use access::{RO, RW, RXPDO, TXPDO};
        use data_type as t;
        let s = |v: &str| v.as_bytes().to_vec();
        let u32v = |v: u32| v.to_le_bytes().to_vec();
        let objects = vec![
            var(
                0x1000,
                "Device type",
                t::UNSIGNED32,
                RO,
                u32v(DEVICE_TYPE_SERVO_402),
            ),
            var(0x1001, "Error register", t::UNSIGNED8, RO | TXPDO, vec![0]),
            var(0x1008, "Device name", t::VISIBLE_STRING, RO, s(id.name)),
            var(
                0x1009,
                "Hardware version",
                t::VISIBLE_STRING,
                RO,
                s("virtual"),
            ),
            var(
                0x100A,
                "Software version",
                t::VISIBLE_STRING,
                RO,
                s(env!("CARGO_PKG_VERSION")),
            ),
            {
                let mut o = compound(
                    0x1018,
                    "Identity",
                    ObjectCode::Record,
                    t::UNSIGNED32,
                    4,
                    RO,
                    vec![
                        ("Vendor ID", t::UNSIGNED32, RO, u32v(id.vendor_id)),
                        ("Product code", t::UNSIGNED32, RO, u32v(id.product_code)),
                        ("Revision", t::UNSIGNED32, RO, u32v(id.revision)),
                        ("Serial number", t::UNSIGNED32, RO, u32v(id.serial)),
                    ],
                );
                o.data_type = t::IDENTITY;
                o
            },
            mapping(0x1600, "RxPDO 1 mapping", &DEFAULT_RXPDO),
            mapping(0x1A00, "TxPDO 1 mapping", &DEFAULT_TXPDO),
            compound(
                0x1C00,
                "Sync manager type",
                ObjectCode::Array,
                t::UNSIGNED8,
                4,
                RO,
                [1u8, 2, 3, 4]
                    .iter()
                    .map(|&ty| ("Communication type", t::UNSIGNED8, RO, vec![ty]))
                    .collect(),
            ),
            assignment(0x1C12, "RxPDO assign", Some(0x1600)),
            assignment(0x1C13, "TxPDO assign", Some(0x1A00)),
            sm_sync(0x1C32, "SM output parameter"),
            sm_sync(0x1C33, "SM input parameter"),
            var(
                0x2000,
                "Virtual drive configuration",
                t::VISIBLE_STRING,
                RO,
                s(&id.configuration),
            ),
            var(0x603F, "Error code", t::UNSIGNED16, RO | TXPDO, vec![0; 2]),
            var(0x6040, "Controlword", t::UNSIGNED16, RW | RXPDO, vec![0; 2]),
            var(0x6041, "Statusword", t::UNSIGNED16, RO | TXPDO, vec![0; 2]),
            var(
                0x605A,
                "Quick stop option code",
                t::INTEGER16,
                RO,
                6i16.to_le_bytes().to_vec(),
            ),
            var(
                0x6060,
                "Modes of operation",
                t::INTEGER8,
                RW | RXPDO,
                vec![0],
            ),
            var(
                0x6061,
                "Modes of operation display",
                t::INTEGER8,
                RO | TXPDO,
                vec![0],
            ),
            var(
                0x6064,
                "Position actual value",
                t::INTEGER32,
                RO | TXPDO,
                vec![0; 4],
            ),
            var(
                0x606C,
                "Velocity actual value",
                t::INTEGER32,
                RO | TXPDO,
                vec![0; 4],
            ),
            var(
                0x6071,
                "Target torque",
                t::INTEGER16,
                RW | RXPDO,
                vec![0; 2],
            ),
            var(
                0x6072,
                "Max torque",
                t::UNSIGNED16,
                RW | RXPDO,
                id.max_torque_permille.to_le_bytes().to_vec(),
            ),
            var(
                0x6076,
                "Motor rated torque",
                t::UNSIGNED32,
                RW,
                u32v(id.rated_torque_mnm),
            ),
            var(
                0x6077,
                "Torque actual value",
                t::INTEGER16,
                RO | TXPDO,
                vec![0; 2],
            ),
            var(
                0x6502,
                "Supported drive modes",
                t::UNSIGNED32,
                RO,
                u32v(1 << 9),
            ),
        ];
        debug_assert!(objects.windows(2).all(|w| w[0].index < w[1].index));
        Self { objects }
    }

    /// Every object, by index.
    pub fn objects(&self) -> &[Object] {
        &self.objects
    }

    /// The object `index`.
    pub fn object(&self, index: u16) -> Option<&Object> {
        self.objects
            .binary_search_by_key(&index, |o| o.index)
            .ok()
            .map(|i| &self.objects[i])
    }

    fn object_mut(&mut self, index: u16) -> Option<&mut Object> {
        self.objects
            .binary_search_by_key(&index, |o| o.index)
            .ok()
            .map(|i| &mut self.objects[i])
    }

    /// The entry `index:sub`, or the abort code saying what is missing ([`missing`]).
    pub fn entry(&self, index: u16, sub: u8) -> Result<&Entry, u32> {
        self.object(index)
            .ok_or(missing::OBJECT)?
            .entry(sub)
            .ok_or(missing::SUB_INDEX)
    }

    /// The value of `index:sub`.
    pub fn value(&self, index: u16, sub: u8) -> Option<&[u8]> {
        self.entry(index, sub).ok().map(|e| e.value.as_slice())
    }

    /// Sets `index:sub` to `bytes` (no access check: the drive's own writes, and the SDO server
    /// once it checked them). A string takes the new length; any other entry keeps its size
    /// (`bytes` is cut or zero-padded to it).
    pub fn set(&mut self, index: u16, sub: u8, bytes: &[u8]) {
        let Some(e) = self
            .object_mut(index)
            .and_then(|o| o.entries.get_mut(usize::from(sub)))
        else {
            return;
        };
        if e.data_type == data_type::VISIBLE_STRING {
            e.value.clear();
            e.value.extend_from_slice(bytes);
        } else {
            let n = e.value.len().min(bytes.len());
            e.value[..n].copy_from_slice(&bytes[..n]);
            e.value[n..].fill(0);
        }
    }

    /// The value of `index:sub` as an unsigned integer (little endian; 0 when missing).
    pub fn uint(&self, index: u16, sub: u8) -> u64 {
        let mut b = [0u8; 8];
        if let Some(v) = self.value(index, sub) {
            let n = v.len().min(8);
            b[..n].copy_from_slice(&v[..n]);
        }
        u64::from_le_bytes(b)
    }

    /// The entries a PDO mapping object maps now (sub-index 0 of them), raw.
    pub fn mapped(&self, pdo: u16) -> Vec<u32> {
        let n = self.uint(pdo, 0) as u8;
        (1..=n).map(|k| self.uint(pdo, k) as u32).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sut() -> Dictionary {
        Dictionary::cia402_drive(&DriveIdentity {
            vendor_id: 1,
            product_code: 2,
            revision: 3,
            serial: 4,
            name: "drive",
            rated_torque_mnm: 2390,
            max_torque_permille: 1000,
            configuration: "cfg".into(),
        })
    }

    #[test]
    fn when_an_object_or_sub_index_is_missing_expect_its_abort_code() {
        let od = sut();
        assert_eq!(
            od.entry(0x1018, 4).map(|e| e.value.clone()),
            Ok(vec![4, 0, 0, 0])
        );
        assert_eq!(od.entry(0x1018, 5), Err(missing::SUB_INDEX));
        assert_eq!(od.entry(0x1234, 0), Err(missing::OBJECT));
    }

    #[test]
    fn when_listing_the_objects_expect_contiguous_sub_indices_and_each_type_its_size() {
        for o in sut().objects() {
            for (k, e) in o.entries.iter().enumerate() {
                assert_eq!(usize::from(e.sub), k, "{:#06x}", o.index);
                let bits = match e.data_type {
                    data_type::INTEGER8 | data_type::UNSIGNED8 | data_type::BOOLEAN => 8,
                    data_type::INTEGER16 | data_type::UNSIGNED16 => 16,
                    data_type::INTEGER32 | data_type::UNSIGNED32 => 32,
                    data_type::VISIBLE_STRING => e.bits(),
                    other => panic!("{:#06x}:{k}: type {other:#x}", o.index),
                };
                assert_eq!(e.bits(), bits, "{:#06x}:{k}", o.index);
            }
            if o.code != ObjectCode::Var {
                assert_eq!(
                    o.entries[0].data_type,
                    data_type::UNSIGNED8,
                    "{:#06x}",
                    o.index
                );
            }
        }
    }

    #[test]
    fn when_the_drive_is_new_expect_the_default_mapping_assigned() {
        let od = sut();
        assert_eq!(od.mapped(0x1600), DEFAULT_RXPDO);
        assert_eq!(od.mapped(0x1A00), DEFAULT_TXPDO);
        assert_eq!(od.uint(0x1C12, 1), 0x1600);
        assert_eq!(od.uint(0x1C13, 1), 0x1A00);
    }
}
