//! The virtual drive's SII (EEPROM) image, as ETG.1000.6 5.4 and ETG.2010 lay it out: the
//! ESC configuration area (words 0-7, word 7 its CRC-8), identity, the standard mailbox, the
//! mailbox protocols (CoE), the EEPROM size, then the categories: strings (10), general (30,
//! with the CoE details), FMMU (40), SyncManagers (41), TxPDO (50) and RxPDO (51) as the
//! dictionary assigns them, DC (60: one operation mode, SYNC0 and SYNC1), end (0xFFFF).

use super::od::{Dictionary, DriveIdentity};

/// The mailbox and process data SyncManagers (start address, bytes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    /// SM0, master to slave mailbox.
    pub mailbox_out: (u16, u16),
    /// SM1, slave to master mailbox.
    pub mailbox_in: (u16, u16),
    /// SM2 start, outputs.
    pub outputs: u16,
    /// SM3 start, inputs.
    pub inputs: u16,
}

/// CoE details of the general category (ETG.2010 Table 7).
pub mod coe_details {
    /// SDO supported.
    pub const SDO: u8 = 1 << 0;
    /// SDO information.
    pub const SDO_INFO: u8 = 1 << 1;
    /// PDO assignment by SDO.
    pub const PDO_ASSIGN: u8 = 1 << 2;
    /// PDO configuration (mapping) by SDO.
    pub const PDO_CONFIG: u8 = 1 << 3;
    /// SDO complete access.
    pub const COMPLETE_ACCESS: u8 = 1 << 5;
}

/// PDI control (word 0): SPI slave, a microcontroller behind the ESC, as most drives have.
pub const PDI_CONTROL: u16 = 0x0005;

/// The EEPROM's CRC-8 of the configuration area (words 0-6): polynomial x^8 + x^2 + x + 1,
/// initial value 0xFF (ETG.2010 2.2).
pub fn crc8(bytes: &[u8]) -> u8 {
    let mut crc = 0xFFu8;
    for b in bytes {
        crc ^= b;
        for _ in 0..8 {
            crc = if crc & 0x80 != 0 {
                (crc << 1) ^ 0x07
            } else {
                crc << 1
            };
        }
    }
    crc
}

/// The strings of the image, by index from 1.
const NAME: u8 = 1;
const GROUP: u8 = 2;
const ORDER: u8 = 3;
const RXPDO_NAME: u8 = 4;
const TXPDO_NAME: u8 = 5;
const DC_NAME: u8 = 6;

/// The image of a drive `id` with the SyncManagers of `layout`, the CoE details `coe`, and
/// the PDOs `od` assigns (flagged fixed content when `fixed`).
pub fn image(
    id: &DriveIdentity,
    layout: &Layout,
    coe: u8,
    od: &Dictionary,
    fixed: bool,
) -> Vec<u8> {
    let mut w = [0u16; 0x40];
    w[0x00] = PDI_CONTROL;
    let put32 = |w: &mut [u16; 0x40], at: usize, v: u32| {
        w[at] = v as u16;
        w[at + 1] = (v >> 16) as u16;
    };
    put32(&mut w, 0x08, id.vendor_id);
    put32(&mut w, 0x0A, id.product_code);
    put32(&mut w, 0x0C, id.revision);
    put32(&mut w, 0x0E, id.serial);
    w[0x18] = layout.mailbox_out.0;
    w[0x19] = layout.mailbox_out.1;
    w[0x1A] = layout.mailbox_in.0;
    w[0x1B] = layout.mailbox_in.1;
    w[0x1C] = 0x0004; // mailbox protocols: CoE
    w[0x3F] = 1; // version
    let mut b: Vec<u8> = w.iter().flat_map(|v| v.to_le_bytes()).collect();
    b[14] = crc8(&b[..14]);
    let mut cat = |ty: u16, data: &[u8]| {
        let mut d = data.to_vec();
        if d.len() % 2 == 1 {
            d.push(0);
        }
        b.extend_from_slice(&ty.to_le_bytes());
        b.extend_from_slice(&((d.len() / 2) as u16).to_le_bytes());
        b.extend_from_slice(&d);
    };
    let strings = [
        id.name,
        "Drives",
        "VD-402",
        "RxPDO 1",
        "TxPDO 1",
        "DC SYNC0 outputs, SYNC1 inputs",
    ];
    let mut s = vec![strings.len() as u8];
    for t in strings {
        s.push(t.len() as u8);
        s.extend_from_slice(t.as_bytes());
    }
    cat(10, &s);
    let mut general = [0u8; 32];
    general[0] = GROUP;
    general[2] = ORDER;
    general[3] = NAME;
    general[5] = coe;
    general[14] = GROUP;
    general[16] = 0x11; // ports 0 and 1: MII
    cat(30, &general);
    cat(40, &[1, 2, 3, 0]); // FMMU0 outputs, FMMU1 inputs, FMMU2 SyncManager status
    let (rx, tx) = (pdos(od, 0x1C12), pdos(od, 0x1C13));
    let bytes_of = |p: &[(u16, Vec<u32>)]| -> u16 {
        p.iter()
            .flat_map(|(_, e)| e.iter())
            .map(|e| (e & 0xFF) as u16)
            .sum::<u16>()
            / 8
    };
    let sm = |start: u16, len: u16, control: u8, ty: u8| {
        let mut e = start.to_le_bytes().to_vec();
        e.extend_from_slice(&len.to_le_bytes());
        e.extend_from_slice(&[control, 0, 1, ty]);
        e
    };
    let mut sms = Vec::new();
    sms.extend(sm(layout.mailbox_out.0, layout.mailbox_out.1, 0x26, 1));
    sms.extend(sm(layout.mailbox_in.0, layout.mailbox_in.1, 0x22, 2));
    sms.extend(sm(layout.outputs, bytes_of(&rx), 0x64, 3));
    sms.extend(sm(layout.inputs, bytes_of(&tx), 0x20, 4));
    cat(41, &sms);
    // TxPDO (50, SM3) and RxPDO (51, SM2): each PDO, then its entries.
    for (ty, list, sm_index, name) in [(50u16, &tx, 3u8, TXPDO_NAME), (51, &rx, 2, RXPDO_NAME)] {
        let mut d = Vec::new();
        for (index, entries) in list.iter() {
            d.extend_from_slice(&index.to_le_bytes());
            d.extend_from_slice(&[entries.len() as u8, sm_index, 0, name]);
            let flags: u16 = if fixed { 0x0010 } else { 0 }; // fixed content
            d.extend_from_slice(&flags.to_le_bytes());
            for e in entries {
                let (i, s, bits) = ((e >> 16) as u16, (e >> 8) as u8, *e as u8);
                let ty = od.entry(i, s).map_or(0, |x| x.data_type as u8);
                d.extend_from_slice(&i.to_le_bytes());
                d.extend_from_slice(&[s, 0, ty, bits, 0, 0]);
            }
        }
        if !d.is_empty() {
            cat(ty, &d);
        }
    }
    // DC: SYNC0 and SYNC1 (assign activate 0x0700: cyclic operation, SYNC0, SYNC1), the
    // cycle times set by the master (0), SYNC0 every cycle (factor 1).
    let mut dc = [0u8; 24];
    dc[0x0E..0x10].copy_from_slice(&0x0700u16.to_le_bytes());
    dc[0x10..0x12].copy_from_slice(&1i16.to_le_bytes());
    dc[0x12] = DC_NAME;
    cat(60, &dc);
    b.extend_from_slice(&0xFFFFu16.to_le_bytes());
    // The EEPROM: the smallest power of two of at least 2 kbit that holds it, erased (0xFF)
    // past the image; word 0x3E is its size in kbit minus 1.
    let size = b.len().next_power_of_two().max(256);
    b.resize(size, 0xFF);
    let kbit = (size * 8 / 1024) as u16;
    b[0x7C..0x7E].copy_from_slice(&(kbit - 1).to_le_bytes());
    b
}

/// The PDOs `assign` (0x1C12 / 0x1C13) assigns, with their entries.
fn pdos(od: &Dictionary, assign: u16) -> Vec<(u16, Vec<u32>)> {
    let n = od.uint(assign, 0) as u8;
    (1..=n)
        .map(|k| {
            let pdo = od.uint(assign, k) as u16;
            (pdo, od.mapped(pdo))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_computing_the_configuration_crc_expect_the_escs_algorithm() {
        // x^8 + x^2 + x + 1, initial 0xFF, not reflected (KickCAT's `computeInfoCRC` and
        // ethercrab's `ECAT_CRC_ALGORITHM` are this one): its value over "123456789".
        assert_eq!(crc8(b"123456789"), 0xFB);
        assert_eq!(crc8(&[]), 0xFF);
    }
}
