//! delta_core: everything about the robot and its control that needs no I/O.
//!
//! Layers, bottom up (nothing here reads a clock, allocates in a step, or touches IPC):
//! - [`params`]: every physical constant, one struct.
//! - [`kinematics`]: IK (elbow out), FK (closed form), Jacobian `J` (`Xdot = J qdot`), `Jdot`.
//! - [`dynamics`]: `M(q)`, `C(q, qdot) qdot`, `G(q)`, the regressor `Y`, forward dynamics.
//! - [`trajectory`]: the semi-elliptic pick-and-place reference, in Cartesian and joint space.
//! - [`control`]: velocity estimation and the three laws (ST-SMC, FF-ST-SMC, AFF-ST-SMC).
//! - [`plant`]: the simulated robot (mismatch, friction, encoders, RK4 substeps).
//! - [`gate`]: the supervisor's torque gate (limits, finite values) as a pure function.
//! - [`sim`]: the in-process closed loop (trajectory + law + gate + plant) and its metrics.
//! - [`config`]: the serde configuration tree shared by every process.

pub mod config;
pub mod control;
pub mod dynamics;
pub mod gate;
pub mod kinematics;
pub mod metrics;
pub mod params;
pub mod plant;
pub mod sim;
pub mod trajectory;

pub use nalgebra::{Matrix3, Vector3};
