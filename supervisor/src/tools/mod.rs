//! The user's tools beside the stack.
//!
//! - [`control`]: `supervisor stop|estop --instance X`, the control input of a running stack.
//! - [`doctor`]: `supervisor doctor`, is this PC ready for real time (gather, then evaluate).
//! - [`ethercat_scan`]: `supervisor ethercat scan`, the bus read and what the driver would do.
//! - [`ethercat_check`]: `supervisor ethercat check`, the first power-up check of the drives.
//! - [`identify`]: `supervisor identify`, the robot's model fitted from a run (issue 29).
//! - [`model`]: `supervisor model`, the robot model at one configuration.
//! - [`replay_command`]: `supervisor replay`, a recorded run's samples through the controller
//!   again: [`replay`] the engine and its report, in process;
//!   [`replay_processes`]: its `--through-processes`, the real `controller` process in lockstep.
//! - [`study`]: `supervisor study`, the in-process control-quality study.
pub mod control;
pub mod doctor;
pub mod ethercat_check;
pub mod ethercat_scan;
pub mod identify;
pub mod model;
pub mod replay;
pub mod replay_command;
pub mod replay_processes;
pub mod study;
