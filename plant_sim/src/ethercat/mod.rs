//! EtherCAT drives as [`crate::Hardware`] (issue 14): CiA 402 drives in cyclic synchronous
//! torque mode, through `ethercrab`. See docs/ETHERCAT.md.
//!
//! - [`cia402`]: the drive state machine, pure.
//! - [`units`]: counts <-> rad, per mille <-> N m, pure.
//! - [`driver`]: [`EthercatHardware`], the drives through ethercrab.
//! - [`txrx`]: the frame pump (raw socket), tolerant of late replies.

pub mod cia402;
pub mod driver;
pub mod txrx;
pub mod units;

pub use driver::{EthercatError, EthercatHardware};
