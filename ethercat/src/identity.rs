//! Which drive a message is about ([`DriveId`]: its position and its SII identity), and what a
//! drive's error code 0x603F means ([`error_code_text`]): pure.

use core::fmt;

/// A drive as every start-up and fault message names it: its position on the bus and its
/// identity (SII words 0x08-0x0F, the device name of its general category).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct DriveId {
    /// Position on the bus (0 = the first after the master).
    pub position: u16,
    /// Vendor ID.
    pub vendor_id: u32,
    /// Product code.
    pub product_code: u32,
    /// Revision number.
    pub revision: u32,
    /// Serial number.
    pub serial: u32,
    /// The device name (SII), possibly empty.
    pub name: String,
}

impl fmt::Display for DriveId {
    /// `drive at position 1 (EVS-NET-01, vendor 0x0000029c, product 0x03b11002)`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let name = if self.name.is_empty() {
            "no name"
        } else {
            &self.name
        };
        write!(
            f,
            "drive at position {} ({name}, vendor {:#010x}, product {:#010x})",
            self.position, self.vendor_id, self.product_code
        )
    }
}

/// The meaning of an error code 0x603F (the emergency error codes of CiA 301 and the drive
/// codes of CiA 402 / IEC 61800-7-201), as far as the code's class says; the vendor's manual
/// has the rest. `0x0000` is no error.
pub fn error_code_text(code: u16) -> String {
    let exact = match code {
        0x0000 => Some("no error"),
        0x2110 => Some("short circuit / earth leakage (input)"),
        0x2220 => Some("continuous over-current (device internal)"),
        0x2310 => Some("continuous over-current"),
        0x2320 => Some("short circuit / earth leakage (motor side)"),
        0x2330 => Some("earth leakage (motor side)"),
        0x3110 => Some("mains over-voltage"),
        0x3120 => Some("mains under-voltage"),
        0x3210 => Some("DC link over-voltage"),
        0x3220 => Some("DC link under-voltage"),
        0x4210 => Some("excess temperature (device)"),
        0x4310 => Some("excess temperature (drive)"),
        0x5113 => Some("supply voltage (5 V) low"),
        0x5530 => Some("data storage (EEPROM / flash) fault"),
        0x6010 => Some("software reset (watchdog)"),
        0x7121 => Some("motor blocked"),
        0x7305 => Some("incremental sensor 1 fault"),
        0x7310 => Some("speed sensor / encoder fault"),
        0x7320 => Some("position sensor fault"),
        0x8110 => Some("CAN / communication overrun"),
        0x8611 => Some("following error"),
        0x8612 => Some("reference limit"),
        0x8700 => Some("sync controller (DC synchronisation) fault"),
        _ => None,
    };
    let class = match code >> 12 {
        0x0 => "error reset or no error",
        0x1 => "generic error",
        0x2 => "current",
        0x3 => "voltage",
        0x4 => "temperature",
        0x5 => "device hardware",
        0x6 => "device software",
        0x7 => "additional modules (motor, sensors, brake)",
        0x8 => "monitoring (communication, control)",
        0x9 => "external error",
        0xF => match code >> 8 {
            0xFF => "device specific (the vendor's manual)",
            _ => "additional functions",
        },
        _ => "unknown class",
    };
    match exact {
        Some(e) => format!("{code:#06x} ({class}: {e})"),
        None => format!("{code:#06x} ({class})"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_a_drive_is_named_expect_position_name_vendor_and_product() {
        let sut = DriveId {
            position: 1,
            vendor_id: 0x029C,
            product_code: 0x03B1_1002,
            revision: 0x0005_0005,
            serial: 0,
            name: "EVS-NET-01".into(),
        };
        assert_eq!(
            sut.to_string(),
            "drive at position 1 (EVS-NET-01, vendor 0x0000029c, product 0x03b11002)"
        );
        let unnamed = DriveId::default();
        assert!(unnamed.to_string().contains("(no name,"), "{unnamed}");
    }

    #[test]
    fn when_an_error_code_is_known_expect_its_class_and_meaning() {
        assert_eq!(
            error_code_text(0x2310),
            "0x2310 (current: continuous over-current)"
        );
        assert_eq!(
            error_code_text(0x8611),
            "0x8611 (monitoring (communication, control): following error)"
        );
        assert_eq!(error_code_text(0x4321), "0x4321 (temperature)");
        assert_eq!(
            error_code_text(0xFF01),
            "0xff01 (device specific (the vendor's manual))"
        );
        assert_eq!(
            error_code_text(0),
            "0x0000 (error reset or no error: no error)"
        );
    }
}
