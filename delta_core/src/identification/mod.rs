//! Identification of the robot's inverse dynamic model (issue 29): the lab's own robot
//! differs from the paper's in masses, inertias and friction; its lumped parameters
//! `Theta = [I_arm, m_tp, m_req]` and its actuators' friction are found from a run.
//!
//! - [`excitation`]: the motion, a rest-to-rest joint-space finite Fourier series (Swevers et
//!   al. 1997) optimised for a well-conditioned regressor, with its feasibility check (a local
//!   one until the shared motion check of issue 28 lands).
//! - [`filter`]: zero-phase Butterworth filtering (scipy's `sosfiltfilt`) and central
//!   differences, for `qd` and `qdd` from the measured angles.
//! - [`fit`]: Gautier and Khalil's (weighted) least squares on `tau = Y Theta + b qd +
//!   c sign(qd)`, the identifiability check, the statistics, the validation on a second
//!   motion, and the `[model]` snippet ([`crate::config::ModelConfig`]).
//! - [`closed_loop`]: the excitation tracked by a law on the simulated plant, in process (the
//!   offline evidence and the benches).
//!
//! Offline code: the fit allocates; sampling the excitation does not. The configuration
//! imports nothing from here.

pub mod closed_loop;
pub mod excitation;
pub mod filter;
pub mod fit;

pub use closed_loop::{ExcitationRun, run_excitation_in_process};
pub use excitation::{
    ExcitationDesign, ExcitationDesignOptions, ExcitationError, ExcitationLimits, ExcitationPeaks,
    FeasibilityError, FourierExcitation, check_excitation, default_centre_q_rad, design_excitation,
};
pub use filter::{Butterworth, FilterError};
pub use fit::{
    FilteredMotion, FitOptions, FitReport, FitWarning, IdentError, IdentSample, IdentifiedModel,
    Parameter, TorqueSample, ValidationReport, filter_motion, fit, fit_filtered, observation_rows,
    validate,
};
