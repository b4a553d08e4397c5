//! What the driver and `supervisor ethercat scan` read of a drive before using it: its SII,
//! its objects by SDO (absent objects told apart from failures), its PDO assignment. Start-up
//! only (allocates, blocks on the bus); never writes.

use core::ops::Deref;

use ethercrab::error::{CoeAbortCode, Error, MailboxError};
use ethercrab::{EtherCrabWireReadSized, MainDevice, SubDevice, SubDeviceRef};
use futures_lite::future::block_on;

use super::identity::DriveId;
use super::pdo::{AssignedPdo, Assignment};
use super::sii::{CATEGORIES_WORD, PdoEntry, category};

/// Largest SII image read, bytes (categories beyond are not looked at).
pub const MAX_SII_BYTES: usize = 16 * 1024;
/// Most PDOs per assignment object and entries per PDO read.
pub const MAX_PDO_ENTRIES: u8 = 64;

/// The drive's identity and position, as every message names it.
pub fn drive_id<S: Deref<Target = SubDevice>>(position: u16, sd: &SubDeviceRef<'_, S>) -> DriveId {
    let i = sd.identity();
    // ethercrab names a device without a name in its SII "manu. 0x..., device 0x..., serial
    // 0x...": the identity says that already.
    let name = sd.name();
    DriveId {
        position,
        vendor_id: i.vendor_id,
        product_code: i.product_id,
        revision: i.revision,
        serial: i.serial,
        name: if name.starts_with("manu. ") {
            String::new()
        } else {
            name.to_string()
        },
    }
}

/// The abort code of an SDO that was aborted.
pub fn abort_code(e: &Error) -> Option<CoeAbortCode> {
    match e {
        Error::Mailbox(MailboxError::Aborted { code, .. }) => Some(*code),
        _ => None,
    }
}

/// The drive answered that the object or sub-index does not exist.
pub fn is_absent(e: &Error) -> bool {
    matches!(
        abort_code(e),
        Some(CoeAbortCode::NotFound | CoeAbortCode::SubIndexNotFound)
    )
}

/// An SDO read that failed: where, and why.
#[derive(Debug)]
pub struct SdoFailure {
    /// Object.
    pub index: u16,
    /// Sub-index.
    pub sub: u8,
    /// ethercrab's error.
    pub source: Error,
}

/// Reads object `index:sub`: `Ok(None)` when the drive says it does not exist.
pub fn read_object<S, T>(
    sd: &SubDeviceRef<'_, S>,
    index: u16,
    sub: u8,
) -> Result<Option<T>, SdoFailure>
where
    S: Deref<Target = SubDevice>,
    T: EtherCrabWireReadSized,
{
    match block_on(sd.sdo_read::<T>(index, sub)) {
        Ok(v) => Ok(Some(v)),
        Err(e) if is_absent(&e) => Ok(None),
        Err(source) => Err(SdoFailure { index, sub, source }),
    }
}

/// Reads object `index:sub`, which must exist.
pub fn read_required<S, T>(sd: &SubDeviceRef<'_, S>, index: u16, sub: u8) -> Result<T, SdoFailure>
where
    S: Deref<Target = SubDevice>,
    T: EtherCrabWireReadSized,
{
    block_on(sd.sdo_read::<T>(index, sub)).map_err(|source| SdoFailure { index, sub, source })
}

/// Reads the PDOs assigned by 0x1C12 (RxPDOs) and 0x1C13 (TxPDOs) and their entries.
pub fn read_assignment<S: Deref<Target = SubDevice>>(
    sd: &SubDeviceRef<'_, S>,
) -> Result<Assignment, SdoFailure> {
    let list = |assign: u16| -> Result<Vec<AssignedPdo>, SdoFailure> {
        let n: u8 = read_required(sd, assign, 0)?;
        let mut pdos = Vec::new();
        for i in 1..=n.min(MAX_PDO_ENTRIES) {
            let index: u16 = read_required(sd, assign, i)?;
            let count: u8 = read_required(sd, index, 0)?;
            let mut entries = Vec::new();
            for k in 1..=count.min(MAX_PDO_ENTRIES) {
                let v: u32 = read_required(sd, index, k)?;
                entries.push(PdoEntry::from_mapping(v));
            }
            pdos.push(AssignedPdo { index, entries });
        }
        Ok(pdos)
    };
    Ok(Assignment {
        rx: list(0x1C12)?,
        tx: list(0x1C13)?,
    })
}

/// Reads the SII image up to its last category (at most [`MAX_SII_BYTES`]); with `only`,
/// the data of the other categories is not read (left zero: each costs a frame per 4 or 8
/// bytes, and a drive's strings run to kilobytes).
pub fn read_sii(
    md: &MainDevice<'_>,
    sd: &SubDevice,
    only: Option<&[u16]>,
) -> Result<Vec<u8>, Error> {
    let mut image = vec![0u8; usize::from(CATEGORIES_WORD) * 2];
    block_on(sd.eeprom_read_raw(md, 0, &mut image))?;
    let mut word = CATEGORIES_WORD;
    while image.len() + 4 <= MAX_SII_BYTES {
        let mut head = [0u8; 4];
        block_on(sd.eeprom_read_raw(md, word, &mut head))?;
        image.extend_from_slice(&head);
        let ty = u16::from_le_bytes([head[0], head[1]]);
        let len_words = u16::from_le_bytes([head[2], head[3]]);
        if ty == category::END
            || ty == 0
            || image.len() + usize::from(len_words) * 2 > MAX_SII_BYTES
        {
            break;
        }
        let mut data = vec![0u8; usize::from(len_words) * 2];
        if !data.is_empty() && only.is_none_or(|c| c.contains(&ty)) {
            block_on(sd.eeprom_read_raw(md, word + 2, &mut data))?;
        }
        image.extend_from_slice(&data);
        word = word.saturating_add(2).saturating_add(len_words);
    }
    Ok(image)
}
