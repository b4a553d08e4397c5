//! The virtual drive's CoE server (ETG.1000.6 5.6): SDO upload and download over the object
//! dictionary ([`super::od`]), complete access, segmented upload, SDO information, and the abort
//! codes of CiA 301 / ETG.1000.6 Table 41.
//!
//! - Upload: an object of up to 4 bytes is expedited with its own size in the size bits; a
//!   bigger one is a normal upload (its size, then its data) when it fits in the mailbox, else
//!   a size-only initiate followed by segments (the master toggles bit 4, the last segment has
//!   bit 0 set and, when shorter than 7 bytes, its unused bytes in bits 1-3).
//! - Download: expedited (1-4 bytes) or normal (size, then data). The data must be the entry's
//!   size (0x06070010); the entry must be writable (0x06010002) in this AL state (0x08000022);
//!   a PDO mapping or assignment entry is written only while its sub-index 0 is 0
//!   (0x06010003), maps only objects mappable that way with their own bit length (0x06040041),
//!   at most [`PDO_CAPACITY_BITS`] (0x06040042); an assignment names an existing PDO of its
//!   direction (0x06090030); sub-index 0 counts at most the entries there are (0x06090031);
//!   the modes of operation are those the drive has (0x06090030). A segmented download needs
//!   an object bigger than the mailbox, and no writable object is: its initiate is refused by
//!   the size.
//! - Complete access (bit 4 of the command, sub-index 0 or 1): the entries from that sub-index
//!   to the count in sub-index 0, packed, sub-index 0 as 16 bits (8 of them padding).
//! - SDO information: the object list (all, or the RxPDO / TxPDO mappable ones, or the
//!   counts), fragmented over several mailboxes when it does not fit in one; the object
//!   description (data type, largest sub-index, object code, name); the entry description
//!   (data type, bit length, access, name; no optional value information). Errors: an SDO
//!   information error request with the abort code.
//! - A mailbox of another protocol, or a CoE service the drive does not serve, is answered
//!   with a mailbox error (ETG.1000.4 5.6: unsupported protocol, service not supported).
//!
//! Not sent: emergency messages (ethercrab 0.7 asserts no emergency comes in a mailbox answer,
//! `assert_ne!` in `mailbox_write_read`, so a drive that sent one would crash that master).

use super::PdoMode;
use super::od::{Dictionary, ObjectCode, SUPPORTED_MODES, access, data_type, missing};

/// SDO abort codes (CiA 301 7.2.4.3.17, ETG.1000.6 Table 41) the drive gives.
pub mod abort {
    /// Toggle bit not alternated.
    pub const TOGGLE: u32 = 0x0503_0000;
    /// Client/server command specifier not valid or unknown.
    pub const COMMAND: u32 = 0x0504_0001;
    /// Unsupported access to an object (complete access from a sub-index above 1).
    pub const UNSUPPORTED_ACCESS: u32 = 0x0601_0000;
    /// Attempt to write a read only object.
    pub const READ_ONLY: u32 = 0x0601_0002;
    /// Sub-index cannot be written, sub-index 0 must be 0 for write access.
    pub const SUB_INDEX_0_NOT_0: u32 = 0x0601_0003;
    /// The object does not exist.
    pub const NO_OBJECT: u32 = super::missing::OBJECT;
    /// The object cannot be mapped to the PDO.
    pub const NOT_MAPPABLE: u32 = 0x0604_0041;
    /// The number and length of the objects to be mapped would exceed the PDO length.
    pub const PDO_TOO_LONG: u32 = 0x0604_0042;
    /// Data type does not match, length of service parameter does not match.
    pub const LENGTH: u32 = 0x0607_0010;
    /// The sub-index does not exist.
    pub const NO_SUB_INDEX: u32 = super::missing::SUB_INDEX;
    /// Value range of parameter exceeded.
    pub const VALUE_RANGE: u32 = 0x0609_0030;
    /// Value of parameter written too high.
    pub const VALUE_TOO_HIGH: u32 = 0x0609_0031;
    /// Data cannot be transferred or stored because of the present device state.
    pub const DEVICE_STATE: u32 = 0x0800_0022;
}

/// Mailbox types (ETG.1000.4 Table 29).
pub mod mailbox_type {
    /// Mailbox error.
    pub const ERROR: u8 = 0x00;
    /// CANopen over EtherCAT.
    pub const COE: u8 = 0x03;
}

/// Mailbox error details (ETG.1000.4 Table 30).
mod mailbox_error {
    pub const UNSUPPORTED_PROTOCOL: u16 = 0x0002;
    pub const SERVICE_NOT_SUPPORTED: u16 = 0x0004;
    pub const SIZE_TOO_SHORT: u16 = 0x0006;
}

/// CoE services (ETG.1000.6 Table 29).
mod service {
    pub const SDO_REQUEST: u16 = 2;
    pub const SDO_RESPONSE: u16 = 3;
    pub const SDO_INFORMATION: u16 = 8;
}

/// SDO information opcodes (ETG.1000.6 Table 43).
mod info {
    pub const OD_LIST_REQ: u8 = 1;
    pub const OD_LIST_RESP: u8 = 2;
    pub const OD_REQ: u8 = 3;
    pub const OD_RESP: u8 = 4;
    pub const ED_REQ: u8 = 5;
    pub const ED_RESP: u8 = 6;
    pub const ERROR: u8 = 7;
}

/// Bits a PDO may carry (the process data SyncManager's buffer, 128 bytes).
pub const PDO_CAPACITY_BITS: u32 = 128 * 8;

/// Mailbox header bytes.
pub const MAILBOX_HEADER: usize = 6;

/// A reply: its mailbox type and its data (after the mailbox header).
pub type Reply = (u8, Vec<u8>);

/// The CoE server of one drive: the segmented upload in progress.
#[derive(Debug, Default)]
pub struct CoeServer {
    upload: Option<SegmentedUpload>,
}

#[derive(Debug)]
struct SegmentedUpload {
    data: Vec<u8>,
    sent: usize,
    toggle: bool,
}

/// The AL state's part in an access check.
fn may_write(access_bits: u16, al_state: u8) -> bool {
    match al_state {
        2 => access_bits & access::WRITE_PREOP != 0,
        4 => access_bits & access::WRITE_SAFEOP != 0,
        8 => access_bits & access::WRITE_OP != 0,
        _ => false,
    }
}

fn sdo_header(service: u16) -> Vec<u8> {
    (service << 12).to_le_bytes().to_vec()
}

/// An SDO response: the CoE header, `command`, index, sub-index, then `rest`.
fn sdo_reply(command: u8, index: u16, sub: u8, rest: &[u8]) -> Reply {
    let mut d = sdo_header(service::SDO_RESPONSE);
    d.push(command);
    d.extend_from_slice(&index.to_le_bytes());
    d.push(sub);
    d.extend_from_slice(rest);
    // The SDO part is at least 8 bytes (command, index, sub-index, 4 data).
    d.resize(d.len().max(10), 0);
    (mailbox_type::COE, d)
}

/// An abort transfer request (CoE service 2, command 0x80) with `code`.
fn abort_reply(index: u16, sub: u8, code: u32) -> Reply {
    let mut d = sdo_header(service::SDO_REQUEST);
    d.push(0x80);
    d.extend_from_slice(&index.to_le_bytes());
    d.push(sub);
    d.extend_from_slice(&code.to_le_bytes());
    (mailbox_type::COE, d)
}

fn mailbox_error_reply(detail: u16) -> Reply {
    let mut d = 0x0001u16.to_le_bytes().to_vec(); // type: mailbox command
    d.extend_from_slice(&detail.to_le_bytes());
    (mailbox_type::ERROR, d)
}

fn info_reply(opcode: u8, fragments_left: u16, data: &[u8]) -> Reply {
    let mut d = sdo_header(service::SDO_INFORMATION);
    d.push(opcode | if fragments_left > 0 { 0x80 } else { 0 });
    d.push(0);
    d.extend_from_slice(&fragments_left.to_le_bytes());
    d.extend_from_slice(data);
    (mailbox_type::COE, d)
}

fn le16(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn le32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

/// The complete access image of `index` from `sub` (0 or 1): the entries to the count in
/// sub-index 0, packed; sub-index 0 as 16 bits.
fn complete_image(od: &Dictionary, index: u16, sub: u8) -> Result<Vec<u8>, u32> {
    let o = od.object(index).ok_or(missing::OBJECT)?;
    if sub > 1 {
        return Err(abort::UNSUPPORTED_ACCESS);
    }
    let count = if o.code == ObjectCode::Var {
        0
    } else {
        o.entries[0].value[0].min(o.max_sub())
    };
    let mut out = Vec::new();
    if sub == 0 {
        out.extend_from_slice(&o.entries[0].value);
        if o.code != ObjectCode::Var {
            out.push(0);
        }
    }
    for k in 1..=count {
        out.extend_from_slice(&o.entries[usize::from(k)].value);
    }
    Ok(out)
}

impl CoeServer {
    /// Answers the mailbox of type `ty` holding `data` (after the mailbox header); replies fit
    /// in `capacity` bytes of mailbox data each. `al_state` is the AL state (1, 2, 4, 8),
    /// `pdo_mode` how the drive takes writes to its PDO configuration.
    pub fn serve(
        &mut self,
        od: &mut Dictionary,
        ty: u8,
        data: &[u8],
        capacity: usize,
        al_state: u8,
        pdo_mode: PdoMode,
    ) -> Vec<Reply> {
        if ty != mailbox_type::COE {
            return vec![mailbox_error_reply(mailbox_error::UNSUPPORTED_PROTOCOL)];
        }
        if data.len() < 2 {
            return vec![mailbox_error_reply(mailbox_error::SIZE_TOO_SHORT)];
        }
        match le16(data, 0) >> 12 {
            service::SDO_REQUEST if data.len() >= 10 => self
                .sdo(od, data, capacity, al_state, pdo_mode)
                .into_iter()
                .collect(),
            service::SDO_INFORMATION if data.len() >= 6 => sdo_information(od, data, capacity),
            service::SDO_REQUEST | service::SDO_INFORMATION => {
                vec![mailbox_error_reply(mailbox_error::SIZE_TOO_SHORT)]
            }
            _ => vec![mailbox_error_reply(mailbox_error::SERVICE_NOT_SUPPORTED)],
        }
    }

    fn sdo(
        &mut self,
        od: &mut Dictionary,
        data: &[u8],
        capacity: usize,
        al_state: u8,
        pdo_mode: PdoMode,
    ) -> Option<Reply> {
        // The master aborts the transfer: it ends, unanswered.
        if data[2] >> 5 == 4 {
            self.upload = None;
            return None;
        }
        Some(self.sdo_answer(od, data, capacity, al_state, pdo_mode))
    }

    /// The answer to one SDO request.
    fn sdo_answer(
        &mut self,
        od: &mut Dictionary,
        data: &[u8],
        capacity: usize,
        al_state: u8,
        pdo_mode: PdoMode,
    ) -> Reply {
        let cmd = data[2];
        let (index, sub) = (le16(data, 3), data[5]);
        let ca = cmd & 0x10 != 0;
        match cmd >> 5 {
            // Initiate upload.
            2 => {
                self.upload = None;
                let value = if ca {
                    complete_image(od, index, sub)
                } else {
                    od.entry(index, sub).map(|e| e.value.clone())
                };
                let value = match value {
                    Ok(v) => v,
                    Err(code) => return abort_reply(index, sub, code),
                };
                let ca_bit = if ca { 0x10 } else { 0 };
                if !value.is_empty() && value.len() <= 4 && !ca {
                    let cmd = 0x43 | (((4 - value.len()) as u8) << 2);
                    return sdo_reply(cmd, index, sub, &value);
                }
                let size = (value.len() as u32).to_le_bytes();
                // A normal upload carries the data after the size; the headers take 10 bytes.
                if value.len() + 10 <= capacity {
                    let mut rest = size.to_vec();
                    rest.extend_from_slice(&value);
                    return sdo_reply(0x41 | ca_bit, index, sub, &rest);
                }
                self.upload = Some(SegmentedUpload {
                    data: value,
                    sent: 0,
                    toggle: false,
                });
                sdo_reply(0x41 | ca_bit, index, sub, &size)
            }
            // Upload segment.
            3 => {
                let Some(up) = self.upload.as_mut() else {
                    return abort_reply(index, sub, abort::COMMAND);
                };
                let toggle = cmd & 0x10 != 0;
                if toggle != up.toggle {
                    self.upload = None;
                    return abort_reply(0, 0, abort::TOGGLE);
                }
                // CoE header, the command byte, then the segment's data.
                let room = capacity - 3;
                let chunk = (up.data.len() - up.sent).min(room);
                let seg = up.data[up.sent..up.sent + chunk].to_vec();
                up.sent += chunk;
                up.toggle = !up.toggle;
                let last = up.sent == up.data.len();
                let unused = 7usize.saturating_sub(chunk) as u8;
                let cmd = (u8::from(toggle) << 4) | (unused << 1) | u8::from(last);
                if last {
                    self.upload = None;
                }
                let mut d = sdo_header(service::SDO_RESPONSE);
                d.push(cmd);
                d.extend_from_slice(&seg);
                d.resize(d.len().max(10), 0);
                (mailbox_type::COE, d)
            }
            // Initiate download.
            1 => {
                self.upload = None;
                let payload: &[u8] = if cmd & 0x02 != 0 {
                    let n = if cmd & 0x01 != 0 {
                        4 - usize::from((cmd >> 2) & 3)
                    } else {
                        4
                    };
                    &data[6..6 + n]
                } else {
                    let size = le32(data, 6) as usize;
                    let have = data.len().saturating_sub(10);
                    if size > have {
                        // The rest would come in segments: no writable object is that big.
                        let code = match od.entry(index, sub) {
                            Ok(_) => abort::LENGTH,
                            Err(code) => code,
                        };
                        return abort_reply(index, sub, code);
                    }
                    &data[10..10 + size]
                };
                let result = if ca {
                    download_complete(od, index, sub, payload, al_state, pdo_mode)
                } else {
                    download(od, index, sub, payload, al_state, pdo_mode)
                };
                match result {
                    Ok(()) => sdo_reply(0x60, index, sub, &[]),
                    Err(code) => abort_reply(index, sub, code),
                }
            }
            _ => abort_reply(index, sub, abort::COMMAND),
        }
    }
}

/// Checks and writes one entry (module docs for the rules).
pub fn download(
    od: &mut Dictionary,
    index: u16,
    sub: u8,
    bytes: &[u8],
    al_state: u8,
    pdo_mode: PdoMode,
) -> Result<(), u32> {
    check_download(od, index, sub, bytes, al_state, pdo_mode, true)?;
    if !(is_pdo_configuration(index) && pdo_mode == PdoMode::Fixed) {
        od.set(index, sub, bytes);
    }
    Ok(())
}

/// A PDO mapping or assignment object.
fn is_pdo_configuration(index: u16) -> bool {
    matches!(index, 0x1600..=0x17FF | 0x1A00..=0x1BFF | 0x1C12 | 0x1C13)
}

fn check_download(
    od: &Dictionary,
    index: u16,
    sub: u8,
    bytes: &[u8],
    al_state: u8,
    pdo_mode: PdoMode,
    single: bool,
) -> Result<(), u32> {
    let e = od.entry(index, sub)?;
    if e.access & access::WRITE == 0 || (is_pdo_configuration(index) && pdo_mode.refuses_writes()) {
        return Err(abort::READ_ONLY);
    }
    if !may_write(e.access, al_state) {
        return Err(abort::DEVICE_STATE);
    }
    if e.data_type != data_type::VISIBLE_STRING && bytes.len() != e.value.len() {
        return Err(abort::LENGTH);
    }
    // A drive that keeps its own mapping takes any such write (and ignores it).
    if is_pdo_configuration(index) && pdo_mode == PdoMode::Fixed {
        return Ok(());
    }
    let value = {
        let mut b = [0u8; 4];
        let n = bytes.len().min(4);
        b[..n].copy_from_slice(&bytes[..n]);
        u32::from_le_bytes(b)
    };
    let o = od.object(index).ok_or(missing::OBJECT)?;
    match index {
        0x1600..=0x17FF | 0x1A00..=0x1BFF => {
            if sub == 0 {
                if value > u32::from(o.max_sub()) {
                    return Err(abort::VALUE_TOO_HIGH);
                }
                let bits: u32 = (1..=value as u8)
                    .map(|k| od.uint(index, k) as u32 & 0xFF)
                    .sum();
                if bits > PDO_CAPACITY_BITS {
                    return Err(abort::PDO_TOO_LONG);
                }
                // Every entry it counts must map a mappable object of its size.
                for k in 1..=value as u8 {
                    check_mapping_entry(od, index, od.uint(index, k) as u32)?;
                }
            } else {
                if single && od.uint(index, 0) != 0 {
                    return Err(abort::SUB_INDEX_0_NOT_0);
                }
                check_mapping_entry(od, index, value)?;
            }
        }
        0x1C12 | 0x1C13 => {
            let range = if index == 0x1C12 {
                0x1600..=0x17FF
            } else {
                0x1A00..=0x1BFF
            };
            if sub == 0 {
                if value > u32::from(o.max_sub()) {
                    return Err(abort::VALUE_TOO_HIGH);
                }
            } else {
                if single && od.uint(index, 0) != 0 {
                    return Err(abort::SUB_INDEX_0_NOT_0);
                }
                let pdo = value as u16;
                if !range.contains(&pdo) || od.object(pdo).is_none() {
                    return Err(abort::VALUE_RANGE);
                }
            }
        }
        0x6060 if !SUPPORTED_MODES.contains(&(value as u8 as i8)) => {
            return Err(abort::VALUE_RANGE);
        }
        _ => {}
    }
    Ok(())
}

/// `entry` (index << 16 | sub << 8 | bits) may go in the PDO mapping object `pdo`.
fn check_mapping_entry(od: &Dictionary, pdo: u16, entry: u32) -> Result<(), u32> {
    let (index, sub, bits) = ((entry >> 16) as u16, (entry >> 8) as u8, entry as u8);
    let direction = if pdo < 0x1A00 {
        access::RXPDO
    } else {
        access::TXPDO
    };
    match od.entry(index, sub) {
        Ok(e) if e.access & direction != 0 && e.bits() == u16::from(bits) => Ok(()),
        _ => Err(abort::NOT_MAPPABLE),
    }
}

/// A complete access download of `index` from `sub` (0: sub-index 0 first, as 16 bits): the
/// entries in order, as many as `bytes` holds (whole entries only, 0x06070010).
fn download_complete(
    od: &mut Dictionary,
    index: u16,
    sub: u8,
    bytes: &[u8],
    al_state: u8,
    pdo_mode: PdoMode,
) -> Result<(), u32> {
    let o = od.object(index).ok_or(missing::OBJECT)?;
    if sub > 1 {
        return Err(abort::UNSUPPORTED_ACCESS);
    }
    if o.code == ObjectCode::Var {
        return download(od, index, 0, bytes, al_state, pdo_mode);
    }
    let mut writes: Vec<(u8, Vec<u8>)> = Vec::new();
    let mut at = 0;
    if sub == 0 {
        if bytes.len() < 2 {
            return Err(abort::LENGTH);
        }
        writes.push((0, vec![bytes[0]]));
        at = 2;
    }
    let mut k = 1u8;
    while at < bytes.len() {
        let e = o.entry(k).ok_or(abort::LENGTH)?;
        let n = e.value.len();
        if at + n > bytes.len() {
            return Err(abort::LENGTH);
        }
        writes.push((k, bytes[at..at + n].to_vec()));
        at += n;
        k += 1;
    }
    // The entries first, sub-index 0 last (its checks read the new entries).
    let mut staged = od.clone();
    for (k, v) in writes.iter().filter(|(k, _)| *k != 0) {
        check_download(&staged, index, *k, v, al_state, pdo_mode, false)?;
        staged.set(index, *k, v);
    }
    if let Some((_, v)) = writes.iter().find(|(k, _)| *k == 0) {
        check_download(&staged, index, 0, v, al_state, pdo_mode, false)?;
        staged.set(index, 0, v);
    }
    if !(is_pdo_configuration(index) && pdo_mode == PdoMode::Fixed) {
        *od = staged;
    }
    Ok(())
}

/// Answers an SDO information request (module docs).
fn sdo_information(od: &Dictionary, data: &[u8], capacity: usize) -> Vec<Reply> {
    let opcode = data[2] & 0x7F;
    let body = &data[6..];
    let error = |code: u32| vec![info_reply(info::ERROR, 0, &code.to_le_bytes())];
    match opcode {
        info::OD_LIST_REQ if body.len() >= 2 => {
            let list = le16(body, 0);
            let pick = |bit: u16| -> Vec<u16> {
                od.objects()
                    .iter()
                    .filter(|o| bit == 0 || o.entries.iter().any(|e| e.access & bit != 0))
                    .map(|o| o.index)
                    .collect()
            };
            let words: Vec<u16> = match list {
                0 => {
                    let n = |bit| pick(bit).len() as u16;
                    vec![n(0), n(access::RXPDO), n(access::TXPDO), 0, 0]
                }
                1 => pick(0),
                2 => pick(access::RXPDO),
                3 => pick(access::TXPDO),
                // Stored for device replacement, startup parameters: none.
                4 | 5 => Vec::new(),
                _ => return error(abort::VALUE_RANGE),
            };
            let mut bytes = list.to_le_bytes().to_vec();
            for w in words {
                bytes.extend_from_slice(&w.to_le_bytes());
            }
            // CoE header and the information header take 6 bytes of each fragment.
            let per = (capacity - 6) & !1;
            let chunks: Vec<&[u8]> = bytes.chunks(per).collect();
            let n = chunks.len();
            chunks
                .iter()
                .enumerate()
                .map(|(k, c)| info_reply(info::OD_LIST_RESP, (n - 1 - k) as u16, c))
                .collect()
        }
        info::OD_REQ if body.len() >= 2 => {
            let index = le16(body, 0);
            let Some(o) = od.object(index) else {
                return error(abort::NO_OBJECT);
            };
            let mut d = index.to_le_bytes().to_vec();
            d.extend_from_slice(&o.data_type.to_le_bytes());
            d.push(o.max_sub());
            d.push(o.code as u8);
            let room = capacity - 6 - d.len();
            d.extend_from_slice(&o.name.as_bytes()[..o.name.len().min(room)]);
            vec![info_reply(info::OD_RESP, 0, &d)]
        }
        info::ED_REQ if body.len() >= 4 => {
            let (index, sub) = (le16(body, 0), body[2]);
            let e = match od.entry(index, sub) {
                Ok(e) => e,
                Err(code) => return error(code),
            };
            let mut d = index.to_le_bytes().to_vec();
            d.push(sub);
            d.push(0); // no optional value information
            d.extend_from_slice(&e.data_type.to_le_bytes());
            d.extend_from_slice(&e.bits().to_le_bytes());
            d.extend_from_slice(&e.access.to_le_bytes());
            let room = capacity - 6 - d.len();
            d.extend_from_slice(&e.name.as_bytes()[..e.name.len().min(room)]);
            vec![info_reply(info::ED_RESP, 0, &d)]
        }
        _ => error(abort::COMMAND),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::od::DriveIdentity;

    const PRE_OP: u8 = 2;
    const SAFE_OP: u8 = 4;
    /// Mailbox data bytes of the drives' 128-byte mailbox.
    const CAPACITY: usize = 122;

    fn od() -> Dictionary {
        Dictionary::cia402_drive(&DriveIdentity {
            vendor_id: 0x0ECA,
            product_code: 0x0402,
            revision: 1,
            serial: 7,
            name: "drive",
            rated_torque_mnm: 2390,
            max_torque_permille: 1000,
            configuration: "x".repeat(150),
        })
    }

    /// An SDO request: command, index, sub-index, then `rest` (4 bytes at least).
    fn request(cmd: u8, index: u16, sub: u8, rest: &[u8]) -> Vec<u8> {
        let mut d = vec![0x00, 0x20, cmd];
        d.extend_from_slice(&index.to_le_bytes());
        d.push(sub);
        d.extend_from_slice(rest);
        d.resize(d.len().max(10), 0);
        d
    }

    fn one(sut: &mut CoeServer, od: &mut Dictionary, data: &[u8], state: u8) -> Vec<u8> {
        let mut r = sut.serve(
            od,
            mailbox_type::COE,
            data,
            CAPACITY,
            state,
            PdoMode::Configurable,
        );
        assert_eq!(r.len(), 1, "one reply");
        let (ty, d) = r.remove(0);
        assert_eq!(ty, mailbox_type::COE);
        d
    }

    fn upload(sut: &mut CoeServer, od: &mut Dictionary, index: u16, sub: u8) -> Vec<u8> {
        one(sut, od, &request(0x40, index, sub, &[]), PRE_OP)
    }

    /// The abort code of a reply, checking it is an abort transfer request (CoE service 2,
    /// command 0x80).
    fn abort_of(reply: &[u8]) -> Option<u32> {
        (reply[1] >> 4 == 2 && reply[2] == 0x80).then(|| le32(reply, 6))
    }

    fn download(od: &mut Dictionary, index: u16, sub: u8, data: &[u8], state: u8) -> Option<u32> {
        let mut sut = CoeServer::default();
        let cmd = 0x23 | (((4 - data.len()) as u8) << 2);
        abort_of(&one(&mut sut, od, &request(cmd, index, sub, data), state))
    }

    #[test]
    fn when_objects_of_up_to_4_bytes_are_uploaded_expect_expedited_answers_of_their_own_size() {
        let (mut sut, mut od) = (CoeServer::default(), od());
        for (index, sub, cmd, len) in [
            (0x6041u16, 0u8, 0x4B, 2),
            (0x6060, 0, 0x4F, 1),
            (0x1018, 1, 0x43, 4),
            (0x1018, 0, 0x4F, 1),
            (0x1C12, 1, 0x4B, 2),
            (0x1A00, 4, 0x43, 4),
        ] {
            let r = upload(&mut sut, &mut od, index, sub);
            assert_eq!(r[1] >> 4, 3, "an SDO response");
            assert_eq!((r[2], le16(&r, 3), r[5]), (cmd, index, sub));
            assert_eq!(&r[6..6 + len], od.value(index, sub).unwrap());
            assert_eq!(r.len(), 10);
        }
    }

    #[test]
    fn when_a_longer_object_fits_the_mailbox_expect_a_normal_upload_with_its_size() {
        let (mut sut, mut od) = (CoeServer::default(), od());
        let r = upload(&mut sut, &mut od, 0x1008, 0);
        assert_eq!(r[2], 0x41, "normal, size indicated");
        assert_eq!(le32(&r, 6), 5);
        assert_eq!(&r[10..], b"drive");
    }

    #[test]
    fn when_an_object_exceeds_the_mailbox_expect_segments_with_the_toggle_and_the_last_flag() {
        let (mut sut, mut od) = (CoeServer::default(), od());
        let r = upload(&mut sut, &mut od, 0x2000, 0);
        assert_eq!(
            (r[2], le32(&r, 6), r.len()),
            (0x41, 150, 10),
            "size-only initiate"
        );
        let mut got = Vec::new();
        let mut toggle = 0u8;
        loop {
            let r = one(
                &mut sut,
                &mut od,
                &request(0x60 | toggle, 0x2000, 0, &[]),
                PRE_OP,
            );
            assert_eq!(r[1] >> 4, 3);
            assert_eq!(r[2] & 0xE0, 0, "upload segment response");
            assert_eq!(r[2] & 0x10, toggle, "the toggle echoed");
            let last = r[2] & 1 != 0;
            let unused = usize::from((r[2] >> 1) & 7);
            got.extend_from_slice(&r[3..r.len() - unused]);
            if last {
                break;
            }
            toggle ^= 0x10;
        }
        assert_eq!(got, od.value(0x2000, 0).unwrap());
        // No transfer going on: a segment request is out of place.
        let r = one(&mut sut, &mut od, &request(0x60, 0x2000, 0, &[]), PRE_OP);
        assert_eq!(abort_of(&r), Some(abort::COMMAND));
        // The toggle not alternated.
        let _ = upload(&mut sut, &mut od, 0x2000, 0);
        let _ = one(&mut sut, &mut od, &request(0x60, 0x2000, 0, &[]), PRE_OP);
        let r = one(&mut sut, &mut od, &request(0x60, 0x2000, 0, &[]), PRE_OP);
        assert_eq!(abort_of(&r), Some(abort::TOGGLE));
    }

    #[test]
    fn when_the_object_or_sub_index_is_missing_expect_the_abort_request_with_its_code() {
        let (mut sut, mut od) = (CoeServer::default(), od());
        let r = upload(&mut sut, &mut od, 0x7000, 0);
        assert_eq!(abort_of(&r), Some(0x0602_0000));
        assert_eq!((le16(&r, 3), r[5], r.len()), (0x7000, 0, 10));
        assert_eq!(
            abort_of(&upload(&mut sut, &mut od, 0x1018, 5)),
            Some(0x0609_0011)
        );
        let r = one(&mut sut, &mut od, &request(0xE0, 0x1000, 0, &[]), PRE_OP);
        assert_eq!(abort_of(&r), Some(abort::COMMAND), "an unknown command");
    }

    #[test]
    fn when_writes_break_the_rules_expect_each_its_abort_code_and_nothing_written() {
        let mut od = od();
        // (index, sub-index, data, AL state, the abort expected)
        type Case<'a> = (u16, u8, &'a [u8], u8, Option<u32>);
        let cases: [Case; 12] = [
            (0x1000, 0, &[0, 0, 0, 0], PRE_OP, Some(0x0601_0002)),
            (0x6040, 0, &[0, 0, 0, 0], PRE_OP, Some(0x0607_0010)),
            (0x6040, 0, &[6], PRE_OP, Some(0x0607_0010)),
            (0x6060, 0, &[8], PRE_OP, Some(0x0609_0030)),
            (
                0x1600,
                1,
                &0x6040_0010u32.to_le_bytes(),
                PRE_OP,
                Some(0x0601_0003),
            ),
            (0x1C12, 0, &[0], SAFE_OP, Some(0x0800_0022)),
            (0x1600, 0, &[9], PRE_OP, Some(0x0609_0031)),
            (0x1600, 0, &[0], PRE_OP, None),
            (
                0x1600,
                1,
                &0x1000_0020u32.to_le_bytes(),
                PRE_OP,
                Some(0x0604_0041),
            ),
            (
                0x1600,
                1,
                &0x6041_0010u32.to_le_bytes(),
                PRE_OP,
                Some(0x0604_0041),
            ),
            (
                0x1600,
                1,
                &0x6040_0008u32.to_le_bytes(),
                PRE_OP,
                Some(0x0604_0041),
            ),
            (0x1600, 1, &0x6072_0010u32.to_le_bytes(), PRE_OP, None),
        ];
        for (index, sub, data, state, want) in cases {
            let before = od.value(index, sub).map(<[u8]>::to_vec);
            let got = download(&mut od, index, sub, data, state);
            assert_eq!(got, want, "{index:#06x}:{sub} <- {data:02x?} in {state}");
            if want.is_some() {
                assert_eq!(od.value(index, sub).map(<[u8]>::to_vec), before);
            } else {
                assert_eq!(od.value(index, sub), Some(data));
            }
        }
        // An assignment names a PDO of its direction.
        assert_eq!(download(&mut od, 0x1C12, 0, &[0], PRE_OP), None);
        let tx = 0x1A00u16.to_le_bytes();
        assert_eq!(download(&mut od, 0x1C12, 1, &tx, PRE_OP), Some(0x0609_0030));
        assert_eq!(
            download(&mut od, 0x1C12, 1, &0x1600u16.to_le_bytes(), PRE_OP),
            None
        );
    }

    #[test]
    fn when_the_mapping_is_fixed_or_read_only_expect_writes_ignored_or_refused() {
        let mut od = od();
        let mut sut = CoeServer::default();
        let write = |sut: &mut CoeServer, od: &mut Dictionary, mode| {
            let req = request(0x2F, 0x1C12, 0, &[0]);
            let mut r = sut.serve(od, mailbox_type::COE, &req, CAPACITY, PRE_OP, mode);
            abort_of(&r.remove(0).1)
        };
        assert_eq!(write(&mut sut, &mut od, PdoMode::Fixed), None);
        assert_eq!(od.uint(0x1C12, 0), 1, "accepted, not taken");
        assert_eq!(write(&mut sut, &mut od, PdoMode::Refuse), Some(0x0601_0002));
        assert_eq!(write(&mut sut, &mut od, PdoMode::Configurable), None);
        assert_eq!(od.uint(0x1C12, 0), 0);
    }

    #[test]
    fn when_uploading_with_complete_access_expect_sub_index_0_padded_then_the_entries() {
        let (mut sut, mut od) = (CoeServer::default(), od());
        let r = one(&mut sut, &mut od, &request(0x50, 0x1018, 0, &[]), PRE_OP);
        assert_eq!(r[2], 0x51, "normal, complete access echoed");
        assert_eq!(le32(&r, 6), 18);
        assert_eq!(&r[10..14], &[4, 0, 0xCA, 0x0E]);
        assert_eq!(&r[24..28], &7u32.to_le_bytes(), "the serial last");
        let r = one(&mut sut, &mut od, &request(0x50, 0x1C13, 1, &[]), PRE_OP);
        assert_eq!(
            &r[6..12],
            &[2, 0, 0, 0, 0x00, 0x1A],
            "from sub-index 1: one entry"
        );
        let r = one(&mut sut, &mut od, &request(0x50, 0x1018, 2, &[]), PRE_OP);
        assert_eq!(abort_of(&r), Some(abort::UNSUPPORTED_ACCESS));
    }

    #[test]
    fn when_downloading_with_complete_access_expect_the_entries_then_sub_index_0_checked() {
        let (mut sut, mut od) = (CoeServer::default(), od());
        // 0x1A00 := statusword, position (two entries), normal transfer with complete access.
        let mut image = vec![2, 0];
        image.extend_from_slice(&0x6041_0010u32.to_le_bytes());
        image.extend_from_slice(&0x6064_0020u32.to_le_bytes());
        let mut rest = (image.len() as u32).to_le_bytes().to_vec();
        rest.extend_from_slice(&image);
        let r = one(&mut sut, &mut od, &request(0x31, 0x1A00, 0, &rest), PRE_OP);
        assert_eq!(abort_of(&r), None, "{r:02x?}");
        assert_eq!(od.mapped(0x1A00), [0x6041_0010, 0x6064_0020]);
        // An entry that cannot be mapped: nothing written.
        let mut bad = rest.clone();
        bad[10..14].copy_from_slice(&0x6040_0010u32.to_le_bytes());
        let r = one(&mut sut, &mut od, &request(0x31, 0x1A00, 0, &bad), PRE_OP);
        assert_eq!(abort_of(&r), Some(abort::NOT_MAPPABLE));
        assert_eq!(od.mapped(0x1A00), [0x6041_0010, 0x6064_0020]);
        // Half an entry.
        let mut short = (7u32).to_le_bytes().to_vec();
        short.extend_from_slice(&image[..7]);
        let r = one(&mut sut, &mut od, &request(0x31, 0x1A00, 0, &short), PRE_OP);
        assert_eq!(abort_of(&r), Some(abort::LENGTH));
    }

    fn info(opcode: u8, body: &[u8], capacity: usize) -> Vec<Reply> {
        let mut d = vec![0x00, 0x80, opcode, 0, 0, 0];
        d.extend_from_slice(body);
        let mut od = od();
        CoeServer::default().serve(
            &mut od,
            mailbox_type::COE,
            &d,
            capacity,
            PRE_OP,
            PdoMode::Configurable,
        )
    }

    #[test]
    fn when_listing_the_objects_expect_every_index_in_fragments_that_fit_the_mailbox() {
        let od = od();
        let all: Vec<u16> = od.objects().iter().map(|o| o.index).collect();
        for capacity in [CAPACITY, 20] {
            let replies = info(1, &1u16.to_le_bytes(), capacity);
            let mut got = Vec::new();
            for (k, (_, r)) in replies.iter().enumerate() {
                assert!(r.len() <= capacity);
                assert_eq!(r[1] >> 4, 8, "SDO information");
                let left = le16(r, 4);
                assert_eq!(usize::from(left), replies.len() - 1 - k);
                assert_eq!(r[2] & 0x80 != 0, left > 0, "incomplete while more follow");
                assert_eq!(r[2] & 0x7F, 2);
                let body = if k == 0 { &r[8..] } else { &r[6..] };
                got.extend(body.chunks(2).map(|c| u16::from_le_bytes([c[0], c[1]])));
            }
            assert_eq!(got, all, "capacity {capacity}");
            assert_eq!(replies.len() > 1, capacity == 20);
        }
        let (_, r) = &info(1, &0u16.to_le_bytes(), CAPACITY)[0];
        assert_eq!(le16(r, 8), all.len() as u16, "the counts: all");
        let (_, r) = &info(1, &3u16.to_le_bytes(), CAPACITY)[0];
        assert!(
            r[8..].chunks(2).any(|c| c == 0x6041u16.to_le_bytes()),
            "TxPDO mappable"
        );
    }

    #[test]
    fn when_describing_objects_and_entries_expect_type_size_access_and_name() {
        let (_, r) = &info(3, &0x1018u16.to_le_bytes(), CAPACITY)[0];
        assert_eq!(r[2], 4);
        assert_eq!(le16(r, 6), 0x1018);
        assert_eq!(le16(r, 8), data_type::IDENTITY);
        assert_eq!((r[10], r[11]), (4, 9), "max sub-index, RECORD");
        assert_eq!(&r[12..], b"Identity");
        let (_, r) = &info(5, &[0x41, 0x60, 0, 0], CAPACITY)[0];
        assert_eq!(r[2], 6);
        assert_eq!((le16(r, 6), r[8]), (0x6041, 0));
        assert_eq!(le16(r, 10), data_type::UNSIGNED16);
        assert_eq!(le16(r, 12), 16, "bits");
        assert_eq!(le16(r, 14), access::RO | access::TXPDO);
        assert_eq!(&r[16..], b"Statusword");
        let (_, r) = &info(5, &[0x18, 0x10, 5, 0], CAPACITY)[0];
        assert_eq!((r[2], le32(r, 6)), (7, 0x0609_0011), "an information error");
        let (_, r) = &info(3, &0x7000u16.to_le_bytes(), CAPACITY)[0];
        assert_eq!((r[2], le32(r, 6)), (7, 0x0602_0000));
    }

    #[test]
    fn when_a_mailbox_is_not_coe_expect_a_mailbox_error() {
        let mut od = od();
        let r = CoeServer::default().serve(
            &mut od,
            4,
            &[0; 10],
            CAPACITY,
            PRE_OP,
            PdoMode::Configurable,
        );
        assert_eq!(r, vec![(mailbox_type::ERROR, vec![1, 0, 2, 0])]);
    }
}
