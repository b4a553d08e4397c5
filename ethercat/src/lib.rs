//! The EtherCAT driver: CiA 402 drives in cyclic synchronous torque mode, through `ethercrab`,
//! as [`delta_core::hardware::Hardware`] (issue 14); what real drives vary in is read, not
//! assumed (issue 22); and the commissioning commands' logic (`supervisor ethercat scan`,
//! `check`). Product code: the plant process (`plant_sim`) runs the driver, the supervisor
//! the commissioning commands. See docs/ETHERCAT.md.
//!
//! - [`cia402`]: the drive state machine, pure.
//! - [`units`]: counts <-> rad, per mille <-> N m, pure.
//! - [`sii`]: the SII (EEPROM) image parsed, pure.
//! - [`pdo`]: where the driver's objects are in a drive's process data, pure.
//! - [`identity`]: a drive as the messages name it; the error code 0x603F's meaning, pure.
//! - [`sync`]: the synchronisation mode and the DC checks, pure.
//! - [`probe`]: what is read of a drive by SDO and from its SII (start-up, the scan).
//! - [`setup`]: what the driver sets up on a drive: PDOs, rated torque, torque limit.
//! - [`bus`]: the group in OP, each joint's drive on it, the sizes and CiA 402 constants.
//! - [`startup`]: the bus from discovery to OP requested, one step per function.
//! - [`driver`]: [`EthercatHardware`], the drives through ethercrab: the cycle, the enable and
//!   the shutdown.
//! - [`error`]: [`EthercatError`], every way a start or a run on the drives fails.
//! - [`scan`]: `supervisor ethercat scan`, the bus read and what the driver would do.
//! - [`check`]: `supervisor ethercat check`, the first power-up check, one axis at a time.
//! - [`txrx`]: the frame pump (raw socket), tolerant of late replies.
//! - [`link`]: a lost frame as a missed cycle; the run of them and the dead link as faults.

pub mod bus;
pub mod check;
pub mod cia402;
pub mod driver;
pub mod error;
pub mod identity;
pub mod link;
pub mod pdo;
pub mod probe;
pub mod scan;
pub mod setup;
pub mod sii;
pub mod startup;
pub mod sync;
pub mod txrx;
pub mod units;

pub use driver::EthercatHardware;
pub use error::EthercatError;
