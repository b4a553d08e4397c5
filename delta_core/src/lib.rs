//! delta_core: everything about the robot and its control that needs no I/O.
//!
//! Layers, bottom up (nothing here reads a clock, allocates in a step, or touches IPC):
//! - [`params`]: every physical constant, one struct.
//! - [`kinematics`]: IK (elbow out), FK (closed form), Jacobian `J` (`Xdot = J qdot`), `Jdot`.
//! - [`dynamics`]: `M(q)`, `C(q, qdot) qdot`, `G(q)`, the regressor `Y`, forward dynamics.
//! - [`trajectory`]: the semi-elliptic pick-and-place reference, in Cartesian and joint space.
//! - [`motion`]: the motion a run executes (the ellipse, a held pose, a planned waypoint path
//!   or pick-and-place cycle), the path file's parser, the planner, the feasibility check.
//! - [`control`]: velocity estimation and the three laws (ST-SMC, FF-ST-SMC, AFF-ST-SMC).
//! - [`plant`]: the simulated robot (mismatch, friction, encoders, RK4 substeps).
//! - [`hardware`]: the [`hardware::Hardware`] trait a drive implements (read, write, end of a
//!   period, limits, faults, enable, disable), and the simulated robot behind it.
//! - [`safety`]: the supervisor's safety decisions, pure: the torque limiter
//!   ([`safety::limiter`]) and the safety monitor ([`safety::Monitor`]: deadlines, liveness,
//!   the latch, the safe stop).
//! - [`sim`]: the in-process closed loop (trajectory + law + monitor + plant) and its metrics.
//! - [`identification`]: the robot's dynamic model from an excitation run (issue 29):
//!   excitation, zero-phase filtering, least squares, the `[model]` snippet.
//! - [`config`]: the serde configuration tree shared by every process.

pub mod config;
pub mod control;
pub mod dynamics;
pub mod hardware;
pub mod identification;
pub mod kinematics;
pub mod metrics;
pub mod motion;
pub mod params;
pub mod phases;
pub mod plant;
pub mod safety;
pub mod sim;
pub mod trajectory;

pub use nalgebra::{Matrix3, Vector3};

/// The limiter's former path (`delta_core::gate`), kept so that crates not yet moved to
/// [`safety::limiter`] (delta_ipc, recorder) build unchanged.
pub use safety::limiter as gate;
