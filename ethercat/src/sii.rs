//! The slave information interface (SII, the ESC's EEPROM) as ETG.2010 lays it out, parsed
//! from its bytes: pure (no I/O), for the driver's start-up and `supervisor ethercat scan`.
//!
//! Words 0x08-0x0F: vendor ID, product code, revision, serial number (u32 each); 0x18-0x1B:
//! the standard mailbox (receive offset and size, send offset and size); 0x1C: the mailbox
//! protocols (bit 0 AoE, 1 EoE, 2 CoE, 3 FoE, 4 SoE, 5 VoE). From word 0x40 the categories,
//! each a type word, a length in words and its data, up to the type 0xFFFF:
//!
//! | type | category | what is read |
//! |---|---|---|
//! | 10 | strings | a count, then per string its length and bytes (index 1 first) |
//! | 30 | general | the name's string index, the CoE details (SDO, SDO info, PDO assign, PDO config, upload, complete access) |
//! | 41 | SyncM | per SyncManager: start, length, control, enable, type |
//! | 50 / 51 | TxPDO / RxPDO | per PDO: index, entry count, SyncManager, flags; its entries (index, sub-index, bit length) |
//! | 60 | DC | per op mode (24 bytes): SYNC0 cycle, shifts, `AssignActivate`, name |
//!
//! `AssignActivate` (register 0x0980 as the master writes it): 0x0000 free run /
//! SM-synchronous, 0x0300 SYNC0, 0x0700 SYNC0 and SYNC1 (bit 8 cyclic operation, bit 9
//! SYNC0, bit 10 SYNC1).
//!
//! Every bound is checked: a short or malformed image gives [`SiiError`], never a panic (the
//! fuzz target of issue 23 calls [`Sii::parse`] on arbitrary bytes).

use core::fmt;

/// Category types (ETG.2010 table 6).
pub mod category {
    /// Strings.
    pub const STRINGS: u16 = 10;
    /// General.
    pub const GENERAL: u16 = 30;
    /// FMMU usage.
    pub const FMMU: u16 = 40;
    /// SyncManagers.
    pub const SYNC_MANAGER: u16 = 41;
    /// TxPDOs (the slave's inputs).
    pub const TXPDO: u16 = 50;
    /// RxPDOs (the slave's outputs).
    pub const RXPDO: u16 = 51;
    /// Distributed clocks op modes.
    pub const DC: u16 = 60;
    /// The end of the categories.
    pub const END: u16 = 0xFFFF;
}

/// The first word of the categories.
pub const CATEGORIES_WORD: u16 = 0x40;

/// `AssignActivate` bits (0x0980): SYNC0 generation.
pub const ASSIGN_SYNC0: u16 = 0x0200;
/// `AssignActivate` bits (0x0980): SYNC1 generation.
pub const ASSIGN_SYNC1: u16 = 0x0400;

/// Why an SII image could not be parsed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SiiError {
    /// The image ends before the fixed header (word 0x40).
    TooShort {
        /// Bytes in the image.
        len: usize,
    },
    /// A category's length runs past the end of the image.
    Truncated {
        /// The category's type.
        category: u16,
        /// Its byte offset in the image.
        offset: usize,
    },
}

impl fmt::Display for SiiError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::TooShort { len } => write!(
                f,
                "the SII has {len} bytes, fewer than its fixed header ({} bytes)",
                CATEGORIES_WORD * 2
            ),
            Self::Truncated { category, offset } => write!(
                f,
                "the SII category {category} at byte {offset:#06x} runs past the end of the image"
            ),
        }
    }
}

impl core::error::Error for SiiError {}

/// The mailbox protocols of word 0x1C.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MailboxProtocols(pub u16);

impl MailboxProtocols {
    /// CANopen over EtherCAT (SDOs).
    pub fn coe(self) -> bool {
        self.0 & 0x04 != 0
    }

    /// The protocols' names, in bit order.
    pub fn names(self) -> Vec<&'static str> {
        ["AoE", "EoE", "CoE", "FoE", "SoE", "VoE"]
            .into_iter()
            .enumerate()
            .filter(|(i, _)| self.0 & (1 << i) != 0)
            .map(|(_, n)| n)
            .collect()
    }
}

/// The CoE details of the general category (byte 5).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CoeDetails(pub u8);

impl CoeDetails {
    /// PDO assignment (0x1C12 / 0x1C13) may be written.
    pub fn pdo_assign(self) -> bool {
        self.0 & 0x04 != 0
    }

    /// PDO mapping (0x16xx / 0x1Axx) may be written.
    pub fn pdo_config(self) -> bool {
        self.0 & 0x08 != 0
    }

    /// The names of the set bits.
    pub fn names(self) -> Vec<&'static str> {
        [
            "SDO",
            "SDO info",
            "PDO assign",
            "PDO config",
            "upload at start-up",
            "complete access",
        ]
        .into_iter()
        .enumerate()
        .filter(|(i, _)| self.0 & (1 << i) != 0)
        .map(|(_, n)| n)
        .collect()
    }
}

/// One SyncManager of the SyncM category.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SyncManager {
    /// Start address in the ESC's memory.
    pub start: u16,
    /// Default length, bytes.
    pub length: u16,
    /// Control register.
    pub control: u8,
    /// Enable byte.
    pub enable: u8,
    /// 0 unused, 1 mailbox out, 2 mailbox in, 3 process data out, 4 process data in.
    pub kind: u8,
}

/// One PDO entry (of the SII, or of a mapping object 0x16xx / 0x1Axx).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PdoEntry {
    /// The object mapped (0: a gap).
    pub index: u16,
    /// Its sub-index.
    pub sub: u8,
    /// Bits.
    pub bits: u8,
}

impl PdoEntry {
    /// From a mapping object's value (`index << 16 | sub << 8 | bits`).
    pub fn from_mapping(v: u32) -> Self {
        Self {
            index: (v >> 16) as u16,
            sub: (v >> 8) as u8,
            bits: v as u8,
        }
    }

    /// As a mapping object's value.
    pub fn mapping(self) -> u32 {
        u32::from(self.index) << 16 | u32::from(self.sub) << 8 | u32::from(self.bits)
    }
}

impl fmt::Display for PdoEntry {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:#06x}:{} ({} bits)", self.index, self.sub, self.bits)
    }
}

/// One PDO of the TxPDO or RxPDO category.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SiiPdo {
    /// Its index (0x16xx, 0x1Axx).
    pub index: u16,
    /// The SyncManager it is assigned to by default (0xFF: none).
    pub sync_manager: u8,
    /// Flags (bit 4: fixed content).
    pub flags: u16,
    /// Its entries.
    pub entries: Vec<PdoEntry>,
}

/// One op mode of the DC category.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DcOpMode {
    /// Its name (string of the SII).
    pub name: String,
    /// `AssignActivate`: the value of 0x0980 for this mode.
    pub assign_activate: u16,
    /// SYNC0 cycle time, ns (0: the master's cycle).
    pub sync0_cycle_ns: u32,
}

impl DcOpMode {
    /// The mode generates SYNC0.
    pub fn sync0(&self) -> bool {
        self.assign_activate & ASSIGN_SYNC0 != 0
    }

    /// The mode generates SYNC1.
    pub fn sync1(&self) -> bool {
        self.assign_activate & ASSIGN_SYNC1 != 0
    }

    /// `"DCSync" 0x0300`, or the value alone without a name.
    pub fn describe(&self) -> String {
        if self.name.is_empty() {
            format!("{:#06x}", self.assign_activate)
        } else {
            format!("{:?} {:#06x}", self.name, self.assign_activate)
        }
    }
}

/// What the SII says of a device.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Sii {
    /// Vendor ID.
    pub vendor_id: u32,
    /// Product code.
    pub product_code: u32,
    /// Revision number.
    pub revision: u32,
    /// Serial number.
    pub serial: u32,
    /// Standard receive mailbox (master to slave): offset and size.
    pub mailbox_out: (u16, u16),
    /// Standard send mailbox (slave to master): offset and size.
    pub mailbox_in: (u16, u16),
    /// Mailbox protocols.
    pub mailbox: MailboxProtocols,
    /// The strings, index 1 first (index 0 is the empty string).
    pub strings: Vec<String>,
    /// The device name (general category's name index), if any.
    pub name: Option<String>,
    /// CoE details of the general category (0 without one).
    pub coe: CoeDetails,
    /// The SyncManagers.
    pub sync_managers: Vec<SyncManager>,
    /// The TxPDOs (inputs).
    pub tx_pdos: Vec<SiiPdo>,
    /// The RxPDOs (outputs).
    pub rx_pdos: Vec<SiiPdo>,
    /// The DC op modes (none: no DC category).
    pub dc_modes: Vec<DcOpMode>,
}

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

impl Sii {
    /// Parses an SII image (from byte 0). Categories after the last complete one, and
    /// malformed elements inside one, are ignored; an image shorter than the fixed header or
    /// a category that runs past the end is an error.
    pub fn parse(b: &[u8]) -> Result<Self, SiiError> {
        let head = usize::from(CATEGORIES_WORD) * 2;
        if b.len() < head {
            return Err(SiiError::TooShort { len: b.len() });
        }
        let mut sii = Self {
            vendor_id: u32_at(b, 0x10),
            product_code: u32_at(b, 0x14),
            revision: u32_at(b, 0x18),
            serial: u32_at(b, 0x1C),
            mailbox_out: (u16_at(b, 0x30), u16_at(b, 0x32)),
            mailbox_in: (u16_at(b, 0x34), u16_at(b, 0x36)),
            mailbox: MailboxProtocols(u16_at(b, 0x38)),
            ..Self::default()
        };
        let mut at = head;
        let mut name_index = None;
        while at + 4 <= b.len() {
            let ty = u16_at(b, at);
            if ty == category::END {
                break;
            }
            let len = usize::from(u16_at(b, at + 2)) * 2;
            let data_at = at + 4;
            let Some(data) = b.get(data_at..data_at + len) else {
                return Err(SiiError::Truncated {
                    category: ty,
                    offset: at,
                });
            };
            match ty {
                category::STRINGS => sii.strings = parse_strings(data),
                category::GENERAL if data.len() >= 6 => {
                    name_index = Some(data[3]);
                    sii.coe = CoeDetails(data[5]);
                }
                category::SYNC_MANAGER => {
                    sii.sync_managers = data
                        .chunks_exact(8)
                        .map(|c| SyncManager {
                            start: u16_at(c, 0),
                            length: u16_at(c, 2),
                            control: c[4],
                            enable: c[6],
                            kind: c[7],
                        })
                        .collect();
                }
                // A device may give each PDO a category of its own.
                category::TXPDO => sii.tx_pdos.extend(parse_pdos(data)),
                category::RXPDO => sii.rx_pdos.extend(parse_pdos(data)),
                category::DC => {
                    sii.dc_modes = data
                        .chunks_exact(24)
                        .map(|c| DcOpMode {
                            name: c[0x12].to_string(),
                            assign_activate: u16_at(c, 0x0E),
                            sync0_cycle_ns: u32_at(c, 0),
                        })
                        .collect();
                }
                _ => {}
            }
            at = data_at + len;
        }
        // The DC modes' names are string indices until the strings are known.
        let names: Vec<String> = sii
            .dc_modes
            .iter()
            .map(|m| {
                sii.string(m.name.parse().unwrap_or(0))
                    .unwrap_or_default()
                    .to_string()
            })
            .collect();
        for (m, name) in sii.dc_modes.iter_mut().zip(names) {
            m.name = name;
        }
        sii.name = name_index.and_then(|i| sii.string(i)).map(str::to_string);
        Ok(sii)
    }

    /// The string of index `i` (1-based; 0 and out of range: none).
    pub fn string(&self, i: u8) -> Option<&str> {
        let i = usize::from(i);
        (i > 0)
            .then(|| self.strings.get(i - 1))
            .flatten()
            .map(String::as_str)
    }

    /// The DC op mode that generates SYNC0 and SYNC1, else SYNC0 alone (none: the SII
    /// offers neither).
    pub fn best_dc_mode(&self) -> Option<&DcOpMode> {
        self.dc_modes
            .iter()
            .find(|m| m.sync0() && m.sync1())
            .or_else(|| self.dc_modes.iter().find(|m| m.sync0()))
    }
}

fn parse_strings(data: &[u8]) -> Vec<String> {
    let Some((&n, mut rest)) = data.split_first() else {
        return Vec::new();
    };
    let mut out = Vec::with_capacity(usize::from(n));
    for _ in 0..n {
        let Some((&len, tail)) = rest.split_first() else {
            break;
        };
        let Some(s) = tail.get(..usize::from(len)) else {
            break;
        };
        out.push(String::from_utf8_lossy(s).into_owned());
        rest = &tail[usize::from(len)..];
    }
    out
}

fn parse_pdos(data: &[u8]) -> Vec<SiiPdo> {
    let mut out = Vec::new();
    let mut at = 0;
    while at + 8 <= data.len() {
        let n = usize::from(data[at + 2]);
        let mut pdo = SiiPdo {
            index: u16_at(data, at),
            sync_manager: data[at + 3],
            flags: u16_at(data, at + 6),
            entries: Vec::with_capacity(n),
        };
        at += 8;
        for _ in 0..n {
            let Some(e) = data.get(at..at + 8) else {
                break;
            };
            pdo.entries.push(PdoEntry {
                index: u16_at(e, 0),
                sub: e[2],
                bits: e[5],
            });
            at += 8;
        }
        out.push(pdo);
    }
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// An SII image: identity, CoE mailbox, strings, general, SyncM, one RxPDO and one
    /// TxPDO, and the DC op modes of Ingenia's EVS-NET-01 ESI (free run 0x0000, SYNC0 0x0300).
    pub(crate) fn image(dc: &[(u16, u8)]) -> Vec<u8> {
        let mut w = [0u16; 0x40];
        (w[0x08], w[0x09]) = (0x029C, 0);
        (w[0x0A], w[0x0B]) = (0x1002, 0x03B1);
        (w[0x0C], w[0x0D]) = (0x0005, 0x0005);
        (w[0x0E], w[0x0F]) = (0x1234, 0);
        (w[0x18], w[0x19], w[0x1A], w[0x1B]) = (0x1000, 128, 0x1400, 128);
        w[0x1C] = 0x000E; // EoE, CoE, FoE
        let mut b: Vec<u8> = w.iter().flat_map(|v| v.to_le_bytes()).collect();
        let mut cat = |ty: u16, mut d: Vec<u8>| {
            if d.len() % 2 == 1 {
                d.push(0);
            }
            b.extend_from_slice(&ty.to_le_bytes());
            b.extend_from_slice(&((d.len() / 2) as u16).to_le_bytes());
            b.extend_from_slice(&d);
        };
        let mut strings = vec![3u8];
        for s in ["EVS-NET-01", "Synchron", "DCSync"] {
            strings.push(s.len() as u8);
            strings.extend_from_slice(s.as_bytes());
        }
        cat(category::STRINGS, strings);
        let mut general = vec![0u8; 32];
        general[3] = 1;
        general[5] = 0x2F; // SDO, info, assign, config, complete access
        cat(category::GENERAL, general);
        cat(
            category::SYNC_MANAGER,
            [
                0x00u8, 0x18, 11, 0, 0x64, 0, 1, 3, 0x00, 0x1C, 11, 0, 0x20, 0, 1, 4,
            ]
            .to_vec(),
        );
        let pdo = |index: u16, sm: u8, entries: &[(u16, u8, u8)]| {
            let mut d = Vec::new();
            d.extend_from_slice(&index.to_le_bytes());
            d.extend_from_slice(&[entries.len() as u8, sm, 0, 0, 0, 0]);
            for (i, s, bits) in entries {
                d.extend_from_slice(&i.to_le_bytes());
                d.extend_from_slice(&[*s, 0, 0, *bits, 0, 0]);
            }
            d
        };
        cat(
            category::RXPDO,
            pdo(0x1600, 2, &[(0x6040, 0, 16), (0x607A, 0, 32)]),
        );
        cat(category::TXPDO, pdo(0x1A00, 3, &[(0x6041, 0, 16)]));
        cat(category::TXPDO, pdo(0x1A01, 0xFF, &[(0x6064, 0, 32)]));
        let mut modes = Vec::new();
        for (assign, name) in dc {
            let mut m = [0u8; 24];
            m[0x0E..0x10].copy_from_slice(&assign.to_le_bytes());
            m[0x12] = *name;
            modes.extend_from_slice(&m);
        }
        if !dc.is_empty() {
            cat(category::DC, modes);
        }
        b.extend_from_slice(&category::END.to_le_bytes());
        b
    }

    #[test]
    fn when_an_image_has_every_category_expect_identity_name_pdos_and_dc_modes() {
        let sut = Sii::parse(&image(&[(0x0000, 2), (0x0300, 3)])).unwrap();
        assert_eq!(
            (sut.vendor_id, sut.product_code, sut.revision, sut.serial),
            (0x029C, 0x03B1_1002, 0x0005_0005, 0x1234)
        );
        assert_eq!(sut.name.as_deref(), Some("EVS-NET-01"));
        assert_eq!(sut.mailbox.names(), ["EoE", "CoE", "FoE"]);
        assert!(sut.mailbox.coe());
        assert!(sut.coe.pdo_assign() && sut.coe.pdo_config());
        assert_eq!(sut.sync_managers.len(), 2);
        assert_eq!(sut.sync_managers[1].kind, 4);
        assert_eq!(sut.rx_pdos[0].index, 0x1600);
        assert_eq!(
            sut.rx_pdos[0].entries[1],
            PdoEntry {
                index: 0x607A,
                sub: 0,
                bits: 32
            }
        );
        assert_eq!(sut.tx_pdos[0].sync_manager, 3);
        assert_eq!(sut.tx_pdos[1].index, 0x1A01, "one category per PDO");
        assert_eq!(sut.dc_modes[1].name, "DCSync");
        let best = sut.best_dc_mode().expect("SYNC0");
        assert!(best.sync0() && !best.sync1());
        assert_eq!(best.assign_activate, 0x0300);
    }

    #[test]
    fn when_sync0_and_sync1_are_offered_expect_that_mode_best() {
        let sut = Sii::parse(&image(&[(0x0300, 2), (0x0700, 3)])).unwrap();
        assert_eq!(sut.best_dc_mode().map(|m| m.assign_activate), Some(0x0700));
        let none = Sii::parse(&image(&[(0x0000, 2)])).unwrap();
        assert_eq!(none.best_dc_mode(), None);
        assert!(Sii::parse(&image(&[])).unwrap().dc_modes.is_empty());
    }

    #[test]
    fn when_an_image_is_short_or_a_category_overruns_expect_an_error_not_a_panic() {
        assert_eq!(Sii::parse(&[0; 10]), Err(SiiError::TooShort { len: 10 }));
        let mut b = image(&[]);
        let end = b.len() - 2;
        // A category claiming 100 words at the end.
        b.truncate(end);
        b.extend_from_slice(&[0x1E, 0, 100, 0, 1, 2]);
        assert!(matches!(
            Sii::parse(&b),
            Err(SiiError::Truncated { category: 30, .. })
        ));
        // Every prefix of a valid image parses or errs; none panics.
        let full = image(&[(0x0300, 3)]);
        for n in 0..full.len() {
            let _ = Sii::parse(&full[..n]);
        }
    }

    #[test]
    fn when_a_mapping_value_is_split_expect_index_sub_and_bits() {
        let e = PdoEntry::from_mapping(0x6071_0010);
        assert_eq!((e.index, e.sub, e.bits), (0x6071, 0, 16));
        assert_eq!(e.mapping(), 0x6071_0010);
        assert_eq!(e.to_string(), "0x6071:0 (16 bits)");
    }
}
