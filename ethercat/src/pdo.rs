//! Where the driver finds its objects in a drive's process data: pure.
//!
//! The driver maps its own PDOs when the drive lets it ([`ProcessLayout::standard`]: RxPDO
//! 0x1600 = controlword 0x6040, target torque 0x6071, modes of operation 0x6060; TxPDO 0x1A00
//! = statusword 0x6041, position actual 0x6064, velocity actual 0x606C, torque actual
//! 0x6077). A drive with a fixed mapping, or one that refuses the mapping SDOs, keeps the PDOs
//! it assigns through 0x1C12 / 0x1C13: [`ProcessLayout::find`] reads those (the PDOs in
//! assignment order, their entries in mapping order, as the ESC lays them out in the process
//! data) and finds each object wherever it is. Needed: controlword, target torque,
//! statusword, position actual ([`NEEDED`]); the others are used when present (the mode is
//! then set by SDO only, velocity and torque actual are not read, the error code is read by
//! SDO on a fault).

use core::fmt;

use super::sii::PdoEntry;

/// One object the driver reads or writes in the process data.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PdObject {
    /// Its index (sub-index 0).
    pub index: u16,
    /// Its size, bits.
    pub bits: u8,
    /// Its CiA 402 name.
    pub name: &'static str,
    /// In an RxPDO (outputs) or a TxPDO (inputs).
    pub output: bool,
}

/// Controlword 0x6040 (RxPDO, needed).
pub const CONTROLWORD: PdObject = PdObject {
    index: 0x6040,
    bits: 16,
    name: "controlword",
    output: true,
};
/// Target torque 0x6071 (RxPDO, needed).
pub const TARGET_TORQUE: PdObject = PdObject {
    index: 0x6071,
    bits: 16,
    name: "target torque",
    output: true,
};
/// Modes of operation 0x6060 (RxPDO, optional: else set by SDO).
pub const MODE: PdObject = PdObject {
    index: 0x6060,
    bits: 8,
    name: "modes of operation",
    output: true,
};
/// Statusword 0x6041 (TxPDO, needed).
pub const STATUSWORD: PdObject = PdObject {
    index: 0x6041,
    bits: 16,
    name: "statusword",
    output: false,
};
/// Position actual value 0x6064 (TxPDO, needed).
pub const POSITION: PdObject = PdObject {
    index: 0x6064,
    bits: 32,
    name: "position actual value",
    output: false,
};
/// Velocity actual value 0x606C (TxPDO, optional).
pub const VELOCITY: PdObject = PdObject {
    index: 0x606C,
    bits: 32,
    name: "velocity actual value",
    output: false,
};
/// Torque actual value 0x6077 (TxPDO, optional).
pub const TORQUE_ACTUAL: PdObject = PdObject {
    index: 0x6077,
    bits: 16,
    name: "torque actual value",
    output: false,
};
/// Error code 0x603F (TxPDO, optional: else read by SDO on a fault).
pub const ERROR_CODE: PdObject = PdObject {
    index: 0x603F,
    bits: 16,
    name: "error code",
    output: false,
};

/// The objects without which the driver cannot run a drive.
pub const NEEDED: [PdObject; 4] = [CONTROLWORD, TARGET_TORQUE, STATUSWORD, POSITION];

/// The RxPDO 0x1600 entries the driver maps (index << 16 | sub << 8 | bits).
pub const RXPDO_ENTRIES: [u32; 3] = [0x6040_0010, 0x6071_0010, 0x6060_0008];
/// The TxPDO 0x1A00 entries the driver maps.
pub const TXPDO_ENTRIES: [u32; 4] = [0x6041_0010, 0x6064_0020, 0x606C_0020, 0x6077_0010];

/// A PDO assigned to a SyncManager (0x1C12 / 0x1C13 sub-index i) and its entries.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AssignedPdo {
    /// The PDO (0x16xx, 0x1Axx).
    pub index: u16,
    /// Its entries, in mapping order.
    pub entries: Vec<PdoEntry>,
}

impl AssignedPdo {
    /// A PDO of mapping values (`index << 16 | sub << 8 | bits`).
    pub fn of(index: u16, mapping: &[u32]) -> Self {
        Self {
            index,
            entries: mapping.iter().map(|v| PdoEntry::from_mapping(*v)).collect(),
        }
    }
}

impl fmt::Display for AssignedPdo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:#06x} [", self.index)?;
        for (i, e) in self.entries.iter().enumerate() {
            if i > 0 {
                write!(f, ", ")?;
            }
            write!(f, "{:#06x}:{}/{}", e.index, e.sub, e.bits)?;
        }
        write!(f, "]")
    }
}

/// The PDOs a drive assigns: RxPDOs (0x1C12, outputs) and TxPDOs (0x1C13, inputs).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Assignment {
    /// 0x1C12: the outputs.
    pub rx: Vec<AssignedPdo>,
    /// 0x1C13: the inputs.
    pub tx: Vec<AssignedPdo>,
}

impl Assignment {
    /// The driver's own mapping.
    pub fn standard() -> Self {
        Self {
            rx: vec![AssignedPdo::of(0x1600, &RXPDO_ENTRIES)],
            tx: vec![AssignedPdo::of(0x1A00, &TXPDO_ENTRIES)],
        }
    }
}

impl fmt::Display for Assignment {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let list = |f: &mut fmt::Formatter<'_>, v: &[AssignedPdo]| {
            if v.is_empty() {
                return write!(f, "none");
            }
            for (i, p) in v.iter().enumerate() {
                if i > 0 {
                    write!(f, " ")?;
                }
                write!(f, "{p}")?;
            }
            Ok(())
        };
        write!(f, "RxPDO (0x1C12) ")?;
        list(f, &self.rx)?;
        write!(f, "; TxPDO (0x1C13) ")?;
        list(f, &self.tx)
    }
}

/// Why a drive's process data cannot carry what the driver needs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LayoutError {
    /// Needed objects in no assigned PDO.
    Missing(Vec<PdObject>),
    /// An object mapped with another size than its type's.
    WrongSize {
        /// The object.
        object: PdObject,
        /// The bits it is mapped with.
        bits: u8,
    },
    /// An object that does not start on a byte.
    Unaligned {
        /// The object.
        object: PdObject,
        /// Its bit offset in the process data.
        bit: usize,
    },
}

impl fmt::Display for LayoutError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Missing(objects) => {
                for (i, o) in objects.iter().enumerate() {
                    if i > 0 {
                        write!(f, ", ")?;
                    }
                    let dir = if o.output { "RxPDO" } else { "TxPDO" };
                    write!(f, "{:#06x} {} ({dir})", o.index, o.name)?;
                }
                let verb = if objects.len() == 1 { "is" } else { "are" };
                write!(f, " {verb} in no assigned PDO")
            }
            Self::WrongSize { object, bits } => write!(
                f,
                "{:#06x} {} is mapped with {bits} bits, not {}",
                object.index, object.name, object.bits
            ),
            Self::Unaligned { object, bit } => write!(
                f,
                "{:#06x} {} starts at bit {bit} of the process data, not on a byte",
                object.index, object.name
            ),
        }
    }
}

impl core::error::Error for LayoutError {}

/// The byte offsets of the driver's objects in one drive's outputs and inputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProcessLayout {
    /// Bytes of the outputs (RxPDOs).
    pub out_len: usize,
    /// Bytes of the inputs (TxPDOs).
    pub in_len: usize,
    /// 0x6040.
    pub controlword: usize,
    /// 0x6071.
    pub target_torque: usize,
    /// 0x6060, if mapped.
    pub mode: Option<usize>,
    /// 0x6041.
    pub statusword: usize,
    /// 0x6064.
    pub position: usize,
    /// 0x606C, if mapped.
    pub velocity: Option<usize>,
    /// 0x6077, if mapped.
    pub torque_actual: Option<usize>,
    /// 0x603F, if mapped.
    pub error_code: Option<usize>,
}

/// The inputs of one drive.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DriveInputs {
    /// 0x6041.
    pub statusword: u16,
    /// 0x6064, counts.
    pub position: i32,
    /// 0x606C, counts/s (none: not mapped).
    pub velocity: Option<i32>,
    /// 0x6077, per mille of rated (none: not mapped).
    pub torque: Option<i16>,
    /// 0x603F (none: not mapped).
    pub error_code: Option<u16>,
}

/// Where each object starts in a list of PDOs, bits (the first mapping of it).
fn offsets(pdos: &[AssignedPdo]) -> (Vec<(PdoEntry, usize)>, usize) {
    let mut at = 0usize;
    let mut out = Vec::new();
    for p in pdos {
        for e in &p.entries {
            out.push((*e, at));
            at += usize::from(e.bits);
        }
    }
    (out, at)
}

impl ProcessLayout {
    /// The layout of the driver's own mapping ([`RXPDO_ENTRIES`], [`TXPDO_ENTRIES`]).
    pub fn standard() -> Self {
        Self::find(&Assignment::standard()).expect("the driver's own mapping has every object")
    }

    /// Finds the driver's objects in the PDOs `a` assigns (module docs).
    pub fn find(a: &Assignment) -> Result<Self, LayoutError> {
        let (outs, out_bits) = offsets(&a.rx);
        let (ins, in_bits) = offsets(&a.tx);
        let locate = |o: PdObject| -> Result<Option<usize>, LayoutError> {
            let list = if o.output { &outs } else { &ins };
            let Some((e, bit)) = list.iter().find(|(e, _)| e.index == o.index && e.sub == 0) else {
                return Ok(None);
            };
            if e.bits != o.bits {
                return Err(LayoutError::WrongSize {
                    object: o,
                    bits: e.bits,
                });
            }
            if bit % 8 != 0 {
                return Err(LayoutError::Unaligned {
                    object: o,
                    bit: *bit,
                });
            }
            Ok(Some(bit / 8))
        };
        let missing: Vec<PdObject> = NEEDED
            .iter()
            .copied()
            .filter(|o| locate(*o).is_ok_and(|at| at.is_none()))
            .collect();
        if !missing.is_empty() {
            return Err(LayoutError::Missing(missing));
        }
        let need = |o: PdObject| locate(o).map(|at| at.unwrap_or_default());
        Ok(Self {
            out_len: out_bits.div_ceil(8),
            in_len: in_bits.div_ceil(8),
            controlword: need(CONTROLWORD)?,
            target_torque: need(TARGET_TORQUE)?,
            mode: locate(MODE)?,
            statusword: need(STATUSWORD)?,
            position: need(POSITION)?,
            velocity: locate(VELOCITY)?,
            torque_actual: locate(TORQUE_ACTUAL)?,
            error_code: locate(ERROR_CODE)?,
        })
    }

    /// The objects of [`ProcessLayout::find`]'s optional ones this layout lacks.
    pub fn unmapped(&self) -> Vec<PdObject> {
        [
            (MODE, self.mode),
            (VELOCITY, self.velocity),
            (TORQUE_ACTUAL, self.torque_actual),
            (ERROR_CODE, self.error_code),
        ]
        .into_iter()
        .filter(|(_, at)| at.is_none())
        .map(|(o, _)| o)
        .collect()
    }

    /// Writes the controlword, the target torque and the mode (if mapped) into `out`; the
    /// other bytes are left as they are (zero from the start). Too short: nothing.
    pub fn encode(&self, out: &mut [u8], controlword: u16, torque_permille: i16, mode: i8) {
        if out.len() < self.out_len {
            return;
        }
        out[self.controlword..self.controlword + 2].copy_from_slice(&controlword.to_le_bytes());
        self.encode_torque(out, torque_permille);
        if let Some(m) = self.mode {
            out[m] = mode as u8;
        }
    }

    /// Writes the target torque into `out` (too short: nothing).
    pub fn encode_torque(&self, out: &mut [u8], torque_permille: i16) {
        if out.len() < self.out_len {
            return;
        }
        out[self.target_torque..self.target_torque + 2]
            .copy_from_slice(&torque_permille.to_le_bytes());
    }

    /// Reads the inputs (little endian); none when `b` is shorter than the layout.
    pub fn decode(&self, b: &[u8]) -> Option<DriveInputs> {
        if b.len() < self.in_len {
            return None;
        }
        let u16_at = |at: usize| u16::from_le_bytes([b[at], b[at + 1]]);
        let i32_at = |at: usize| i32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]]);
        Some(DriveInputs {
            statusword: u16_at(self.statusword),
            position: i32_at(self.position),
            velocity: self.velocity.map(i32_at),
            torque: self.torque_actual.map(|at| u16_at(at) as i16),
            error_code: self.error_code.map(u16_at),
        })
    }
}

impl fmt::Display for ProcessLayout {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let opt = |at: Option<usize>| at.map_or_else(|| "-".to_string(), |a| a.to_string());
        write!(
            f,
            "outputs {} bytes (controlword @{}, target torque @{}, mode @{}), inputs {} bytes \
             (statusword @{}, position @{}, velocity @{}, torque actual @{}, error code @{})",
            self.out_len,
            self.controlword,
            self.target_torque,
            opt(self.mode),
            self.in_len,
            self.statusword,
            self.position,
            opt(self.velocity),
            opt(self.torque_actual),
            opt(self.error_code),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_the_driver_maps_its_own_pdos_expect_the_standard_offsets() {
        let sut = ProcessLayout::standard();
        assert_eq!((sut.out_len, sut.in_len), (5, 12));
        assert_eq!(
            (sut.controlword, sut.target_torque, sut.mode),
            (0, 2, Some(4))
        );
        assert_eq!(
            (
                sut.statusword,
                sut.position,
                sut.velocity,
                sut.torque_actual
            ),
            (0, 2, Some(6), Some(10))
        );
        assert_eq!(sut.error_code, None);
        let mut out = [0u8; 5];
        sut.encode(&mut out, 0x000F, -300, 10);
        assert_eq!(out, [0x0F, 0, 0xD4, 0xFE, 10]);
        let b = [
            0x27, 0x02, 1, 0, 0, 0x80, 0xFF, 0xFF, 0xFF, 0xFF, 0x10, 0x00,
        ];
        assert_eq!(
            sut.decode(&b),
            Some(DriveInputs {
                statusword: 0x0227,
                position: i32::MIN + 1,
                velocity: Some(-1),
                torque: Some(16),
                error_code: None,
            })
        );
        assert_eq!(sut.decode(&b[..11]), None);
    }

    #[test]
    fn when_a_fixed_mapping_puts_the_objects_elsewhere_expect_them_found_there() {
        // Ingenia's default RxPDO (controlword, target position, target velocity, mode) and
        // a second one with the target torque; a TxPDO with a gap and the error code.
        let a = Assignment {
            rx: vec![
                AssignedPdo::of(
                    0x1600,
                    &[0x6040_0010, 0x607A_0020, 0x60FF_0020, 0x6060_0008],
                ),
                AssignedPdo::of(0x1601, &[0x6071_0010]),
            ],
            tx: vec![AssignedPdo::of(
                0x1A01,
                &[
                    0x603F_0010,
                    0x0000_0008,
                    0x0000_0008,
                    0x6064_0020,
                    0x6041_0010,
                ],
            )],
        };
        let sut = ProcessLayout::find(&a).unwrap();
        assert_eq!((sut.out_len, sut.in_len), (13, 10));
        assert_eq!(
            (sut.controlword, sut.mode, sut.target_torque),
            (0, Some(10), 11)
        );
        assert_eq!(
            (sut.error_code, sut.position, sut.statusword),
            (Some(0), 4, 8)
        );
        assert_eq!(sut.unmapped(), [VELOCITY, TORQUE_ACTUAL]);
        let mut out = [0u8; 13];
        sut.encode(&mut out, 0x0006, 5, 10);
        assert_eq!(out, [6, 0, 0, 0, 0, 0, 0, 0, 0, 0, 10, 5, 0]);
        let inputs = sut
            .decode(&[0x10, 0x23, 0, 0, 7, 0, 0, 0, 0x08, 0x00])
            .unwrap();
        assert_eq!(inputs.error_code, Some(0x2310));
        assert_eq!((inputs.position, inputs.statusword), (7, 0x0008));
        assert_eq!((inputs.velocity, inputs.torque), (None, None));
    }

    #[test]
    fn when_a_needed_object_is_in_no_pdo_expect_each_missing_one_named() {
        let a = Assignment {
            rx: vec![AssignedPdo::of(
                0x1600,
                &[0x6040_0010, 0x607A_0020, 0x60FF_0020, 0x6060_0008],
            )],
            tx: vec![AssignedPdo::of(0x1A00, &[0x6041_0010, 0x606C_0020])],
        };
        let err = ProcessLayout::find(&a).unwrap_err();
        assert_eq!(err, LayoutError::Missing(vec![TARGET_TORQUE, POSITION]));
        assert_eq!(
            err.to_string(),
            "0x6071 target torque (RxPDO), 0x6064 position actual value (TxPDO) are in no \
             assigned PDO"
        );
        let empty = ProcessLayout::find(&Assignment::default()).unwrap_err();
        assert_eq!(empty, LayoutError::Missing(NEEDED.to_vec()));
    }

    #[test]
    fn when_an_object_has_the_wrong_size_or_is_not_on_a_byte_expect_refused_naming_it() {
        let mut a = Assignment::standard();
        a.tx[0].entries[1].bits = 16;
        assert_eq!(
            ProcessLayout::find(&a).unwrap_err().to_string(),
            "0x6064 position actual value is mapped with 16 bits, not 32"
        );
        let mut a = Assignment::standard();
        a.rx[0]
            .entries
            .insert(0, PdoEntry::from_mapping(0x0000_0004));
        assert!(matches!(
            ProcessLayout::find(&a),
            Err(LayoutError::Unaligned { bit: 4, .. })
        ));
    }
}
