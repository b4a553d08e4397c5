//! [`EthercatError`]: why the EtherCAT hardware cannot start or go on, the one error of the
//! driver, its start-up steps and the commissioning commands (its own file: the driver and
//! its set-up steps both name it, and neither owns it).

use thiserror::Error;

use crate::identity::DriveId;
use crate::sync::{DcFault, Timing};
use crate::txrx;

/// Why the EtherCAT hardware cannot start or go on. Every variant about one drive names it
/// ([`DriveId`]: position, name, vendor, product).
#[derive(Debug, Error)]
pub enum EthercatError {
    /// The interface does not exist.
    #[error("EtherCAT: no network interface {0:?} (ip link)")]
    NoInterface(String),
    /// The raw socket cannot be opened (no CAP_NET_RAW: run as root).
    #[error(
        "EtherCAT: cannot open a raw socket on {interface:?}: {source} (needs root or CAP_NET_RAW)"
    )]
    Socket {
        /// The interface.
        interface: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// ethercrab failed at a step.
    #[error("EtherCAT: {step}: {source} ({})", txrx::COUNTERS.summary())]
    Bus {
        /// What was being done.
        step: &'static str,
        /// ethercrab's error.
        source: ethercrab::error::Error,
    },
    /// An SDO of a drive failed.
    #[error("EtherCAT: {drive}: SDO {index:#06x}:{sub}: {source}")]
    Sdo {
        /// The drive.
        drive: DriveId,
        /// Object.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// ethercrab's error.
        source: ethercrab::error::Error,
    },
    /// The SII of a drive could not be read or parsed.
    #[error("EtherCAT: {drive}: its SII (EEPROM): {why}")]
    Sii {
        /// The drive.
        drive: DriveId,
        /// What failed.
        why: String,
    },
    /// The configured drive is not on the bus (fewer drives than axes).
    #[error(
        "EtherCAT: no drive at position {position} (hardware.ethercat.axes[{axis}].slave_position): \
         the bus has {found} device(s){bus}"
    )]
    MissingDrive {
        /// The axis.
        axis: usize,
        /// Configured position.
        position: u16,
        /// Devices found.
        found: usize,
        /// The devices found, named (": drive at position 0 (...), ...").
        bus: String,
    },
    /// The device is not a CiA 402 drive.
    #[error("EtherCAT: {drive} is not a CiA 402 drive: {why}")]
    NotADrive {
        /// The device.
        drive: DriveId,
        /// Its device type or what it lacks.
        why: String,
    },
    /// The drive's process data lacks what the driver needs (its own mapping kept, or the
    /// driver's refused).
    #[error("EtherCAT: {drive}: its process data cannot run it: {detail}")]
    PdoLayout {
        /// The drive.
        drive: DriveId,
        /// What is missing or wrong, the PDOs it assigns, and the SDO of the driver's mapping
        /// it refused, if any.
        detail: String,
    },
    /// The drive's process data are not the sizes of its PDOs.
    #[error(
        "EtherCAT: {drive} maps {inputs} input and {outputs} output bytes, expected {expected_inputs} \
         and {expected_outputs} (its PDOs)"
    )]
    Mapping {
        /// The drive.
        drive: DriveId,
        /// Input bytes.
        inputs: usize,
        /// Output bytes.
        outputs: usize,
        /// Input bytes of its PDOs.
        expected_inputs: usize,
        /// Output bytes of its PDOs.
        expected_outputs: usize,
    },
    /// The drive's rated torque is not the configured one.
    #[error(
        "EtherCAT: {drive} reports rated torque 0x6076 = {drive_mnm} mN m, \
         hardware.ethercat.axes[{axis}].rated_torque_mnm = {configured_mnm} mN m: {:.1} % apart, \
         more than hardware.ethercat.rated_torque_tolerance_permille ({tolerance_permille} per \
         mille){}",
        diff_permille / 10.0,
        if *written { " after writing it (write_rated_torque = true): the drive did not take it" }
        else { ". Set rated_torque_mnm to the motor's (the drive's 0x6076); write_rated_torque = \
                true writes it instead (commissioning only)" }
    )]
    RatedTorque {
        /// The drive.
        drive: DriveId,
        /// The axis.
        axis: usize,
        /// 0x6076.
        drive_mnm: u32,
        /// `rated_torque_mnm`.
        configured_mnm: u32,
        /// How far apart, per mille of the configured.
        diff_permille: f64,
        /// `rated_torque_tolerance_permille`.
        tolerance_permille: u16,
        /// `write_rated_torque` was set.
        written: bool,
    },
    /// The forced torque limit object is absent.
    #[error(
        "EtherCAT: hardware.ethercat.axes[{axis}].torque_limit_object asks for {object}, but \
         {drive} has no such object (\"auto\" uses what it has)"
    )]
    TorqueLimitObject {
        /// The drive.
        drive: DriveId,
        /// The axis.
        axis: usize,
        /// The object asked for.
        object: &'static str,
    },
    /// The configured synchronisation cannot run.
    #[error("EtherCAT: {0}")]
    Sync(String),
    /// A drive that claims DC whose clock or SYNC0 does not run.
    #[error(
        "EtherCAT: {drive} claims DC ({modes}) but {fault}; the timing of \"{mode}\" cannot \
         hold on it: run it SM-synchronous (hardware.ethercat.sync_mode = \"sm\")"
    )]
    DcNotRunning {
        /// The drive.
        drive: DriveId,
        /// What its SII offers.
        modes: String,
        /// What was seen.
        fault: DcFault,
        /// The mode that was to run.
        mode: Timing,
    },
    /// A drive did not reach the EtherCAT state OP (its ESC refused it) in time.
    #[error(
        "EtherCAT: {drive} did not reach OP within {timeout_ms} ms: it is in {state} (AL status \
         code {al_status}); no torque was sent"
    )]
    NotOp {
        /// The drive.
        drive: DriveId,
        /// How long it was waited for (`hardware.ethercat.enable_timeout_ms`, or less when
        /// the start was stopped).
        timeout_ms: u64,
        /// Its EtherCAT state.
        state: String,
        /// Its AL status code (why, by the ESC).
        al_status: String,
    },
    /// The drives did not reach Operation enabled in time.
    #[error("EtherCAT: drives not in Operation enabled within {timeout_ms} ms: {states}")]
    EnableTimeout {
        /// The limit.
        timeout_ms: u64,
        /// Each drive and its last state.
        states: String,
    },
    /// A drive is in Fault at start: refused without a fault reset request, or the requested
    /// reset did not clear it.
    #[error("EtherCAT: {drive} is in Fault (error code {error_code}): {hint}")]
    DriveInFault {
        /// The drive.
        drive: DriveId,
        /// Its error code 0x603F, with its meaning, or why it is not known.
        error_code: String,
        /// What to do.
        hint: &'static str,
    },
    /// `PduStorage` was split already (one EtherCAT master per process).
    #[error("EtherCAT: the master can be opened once per process")]
    AlreadyOpen,
}

impl EthercatError {
    pub(crate) fn bus(step: &'static str) -> impl FnOnce(ethercrab::error::Error) -> Self {
        move |source| Self::Bus { step, source }
    }

    /// A start-up refusal of the drive itself or the configuration against it (bad input:
    /// exit 2 for the tools), as opposed to the bus failing.
    pub fn is_bad_input(&self) -> bool {
        matches!(
            self,
            Self::NoInterface(_)
                | Self::MissingDrive { .. }
                | Self::NotADrive { .. }
                | Self::PdoLayout { .. }
                | Self::RatedTorque { .. }
                | Self::TorqueLimitObject { .. }
                | Self::Sync(_)
                | Self::DcNotRunning { .. }
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::identity::error_code_text;

    #[test]
    fn when_a_drive_is_refused_expect_the_message_to_name_position_name_vendor_and_product() {
        let drive = DriveId {
            position: 2,
            vendor_id: 0x029C,
            product_code: 0x03B1_1002,
            name: "EVS-NET-01".into(),
            ..DriveId::default()
        };
        let named = "drive at position 2 (EVS-NET-01, vendor 0x0000029c, product 0x03b11002)";
        let errors = [
            EthercatError::NotADrive {
                drive: drive.clone(),
                why: "device type 0x00020191, not profile 402".into(),
            },
            EthercatError::RatedTorque {
                drive: drive.clone(),
                axis: 2,
                drive_mnm: 1000,
                configured_mnm: 2390,
                diff_permille: 581.6,
                tolerance_permille: 10,
                written: false,
            },
            EthercatError::TorqueLimitObject {
                drive: drive.clone(),
                axis: 2,
                object: "0x6072",
            },
            EthercatError::DriveInFault {
                drive: drive.clone(),
                error_code: error_code_text(0x2310),
                hint: "clear it",
            },
            EthercatError::NotOp {
                drive: drive.clone(),
                timeout_ms: 3000,
                state: "Safe-Operational".into(),
                al_status: "0x001d".into(),
            },
        ];
        for e in &errors {
            assert!(e.to_string().contains(named), "{e}");
        }
        let m = errors[1].to_string();
        for part in [
            "0x6076 = 1000 mN m",
            "hardware.ethercat.axes[2].rated_torque_mnm = 2390 mN m",
            "58.2 %",
            "rated_torque_tolerance_permille (10 per mille)",
            "write_rated_torque",
        ] {
            assert!(m.contains(part), "{part}: {m}");
        }
        assert!(
            errors[3].to_string().contains("0x2310 (current"),
            "{}",
            errors[3]
        );
        assert!(errors[0].is_bad_input() && !errors[4].is_bad_input());
    }
}
