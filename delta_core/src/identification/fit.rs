//! The fit: Gautier and Khalil's least squares on the inverse dynamic model (Gautier and
//! Khalil, "Exciting trajectories for the identification of base inertial parameters of
//! robots", IJRR 11(4), 1992; Gautier, "Dynamic identification of robots with power model",
//! ICRA 1997), with the excitation of [`super::excitation`].
//!
//! The model per joint `i` and sample `k` (`Y` of [`DeltaModel::regressor`], MODEL.md):
//!
//! ```text
//! tau_i = Y_i(q, qd, qdd) Theta + b_i qd_i + c_i sign(qd_i),   Theta = [I_arm, m_tp, m_req]
//! ```
//!
//! nine parameters `[I_arm, m_tp, m_req, b_1, b_2, b_3, c_1, c_2, c_3]`, all joints' equations
//! stacked into `W x = tau` ([`observation_rows`]). No torque offset: the drives' torque is
//! what the plant applied, and an offset per joint would be collinear with gravity
//! (`g cos q_i` varies by a few percent over the excitation), so it would cost the conditioning
//! of `m_req` without a source of offset to explain.
//!
//! Steps ([`fit`]):
//! 1. Checks: finite samples, uniform sampling, at least [`MIN_FIT_DURATION_S`].
//! 2. `q` through the zero-phase Butterworth ([`super::filter`], `cutoff_hz`, order 4), then
//!    central differences for `qd`, `qdd`. The torque (held over each period, so centred half
//!    a period late) is moved to the sample instants (`(tau_{k-1} + tau_k) / 2`) and goes
//!    through the same filter: both sides of the equation see the same filter (Gautier's
//!    parallel filtering), so the filter's attenuation does not bias the fit.
//! 3. The first and last `edge_trim_s` are dropped; every `decimation`-th sample is kept
//!    (the filtered signals carry nothing above `cutoff_hz`); a joint's equation is dropped
//!    at samples where `|qd_i| < min_speed_rad_s`: near a speed reversal `sign(qd_i)` is not
//!    what the joint feels (the plant smooths it over 0.01 rad/s, a real drive has stiction
//!    and the Stribeck effect there) and the filtered `qd_i`'s sign is uncertain; those
//!    equations would be the largest model error, for a few percent of the data.
//! 4. Ordinary least squares by nalgebra's SVD on the column-scaled `W` (unit-norm columns:
//!    the condition number is that of the scaled matrix, the one that measures the
//!    excitation); then weighted least squares, each joint's equations weighted by the inverse
//!    of its OLS residual standard deviation (Gautier 1997).
//! 5. The identifiability check: a zero column, or a condition number above
//!    `max_condition_number`, is [`IdentError::NotIdentifiable`], naming the parameters of
//!    the smallest singular value's right singular vector.
//! 6. Statistics: `sigma^2 = |r_w|^2 / (m - p)`, `cov = sigma^2 (W_w^T W_w)^-1`, the
//!    standard deviation of each estimate (also in %), the residual RMS and `R^2` per joint,
//!    and the quality warnings ([`FitWarning`]).
//!
//! The standard deviations assume independent residuals; the filtered residuals are
//! correlated over about `1 / (2 cutoff_hz)`, which the decimation reduces but does not
//! remove: read them as a lower bound of the estimates' uncertainty.

use nalgebra::{DMatrix, DVector, Vector3};
use thiserror::Error;

use crate::config::ModelConfig;
use crate::dynamics::DeltaModel;
use crate::kinematics::KinematicsError;
use crate::params::{RobotParams, THETA_I_ARM, THETA_M_REQ, THETA_M_TP};

use super::filter::{Butterworth, FilterError, central_differences};

/// Columns of the observation matrix: `Theta` (3), viscous (3), Coulomb (3).
pub const N_COLUMNS: usize = 9;
/// First viscous column.
const VISCOUS: usize = 3;
/// First Coulomb column.
const COULOMB: usize = 6;
/// The shortest log the fit takes, s.
pub const MIN_FIT_DURATION_S: f64 = 1.0;
/// Fewest equations (rows) the fit solves with, per parameter.
pub const MIN_ROWS_PER_PARAMETER: usize = 10;
/// Samples whose interval differs from the mean period by more than this fraction are a
/// gap: the fit needs uniform sampling.
pub const SAMPLING_TOLERANCE: f64 = 0.01;
/// Below this `R^2` on a joint the fit warns that the model does not describe the robot.
/// A fit of the right model leaves the noise and the unmodelled dynamics, `R^2 > 0.99` on
/// the simulated plant; 0.9 leaves room for a real robot's flexibilities and cogging while
/// refusing a motor without the Delta's gravity and coupling.
pub const MIN_R_SQUARED: f64 = 0.9;
/// Above this condition number the fit warns that the motion excites the parameters poorly
/// (an estimate is then sensitive to the noise by this factor).
pub const WARN_CONDITION_NUMBER: f64 = 100.0;
/// Default of [`FitOptions::max_condition_number`]: above it the fit is an error.
pub const DEFAULT_MAX_CONDITION_NUMBER: f64 = 1e3;
/// An estimate of `I_arm`, `m_tp` or a friction coefficient this many standard deviations on
/// the wrong side of zero is not physical.
pub const PHYSICAL_SIGMAS: f64 = 3.0;
/// A column whose norm is below this fraction of the largest column's is not excited at all.
const ZERO_COLUMN_TOL: f64 = 1e-12;
/// Singular values below this fraction of the largest are treated as zero by the solver.
const SVD_EPS: f64 = 1e-14;

/// One parameter of the fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Parameter {
    /// `I_arm`, kg m^2.
    IArm,
    /// `m_tp`, kg.
    MTp,
    /// `m_req`, kg m.
    MReq,
    /// Viscous friction of a joint (0-based), N m s/rad.
    Viscous(u8),
    /// Coulomb friction of a joint (0-based), N m.
    Coulomb(u8),
}

impl Parameter {
    /// The parameter of column `c` of the observation matrix.
    pub fn of_column(c: usize) -> Self {
        match c {
            THETA_I_ARM => Self::IArm,
            THETA_M_TP => Self::MTp,
            THETA_M_REQ => Self::MReq,
            c if c < COULOMB => Self::Viscous((c - VISCOUS) as u8),
            c => Self::Coulomb((c - COULOMB) as u8),
        }
    }

    /// Its name, as `[model]`'s keys spell it.
    pub fn name(self) -> &'static str {
        const VISC: [&str; 3] = [
            "viscous_nms_per_rad[0]",
            "viscous_nms_per_rad[1]",
            "viscous_nms_per_rad[2]",
        ];
        const COUL: [&str; 3] = ["coulomb_nm[0]", "coulomb_nm[1]", "coulomb_nm[2]"];
        match self {
            Self::IArm => "I_arm",
            Self::MTp => "m_tp",
            Self::MReq => "m_req",
            Self::Viscous(j) => VISC[usize::from(j).min(2)],
            Self::Coulomb(j) => COUL[usize::from(j).min(2)],
        }
    }
}

impl core::fmt::Display for Parameter {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// Why the fit (or the validation) cannot give estimates.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum IdentError {
    /// The log is too short.
    #[error(
        "the log is too short: {samples} samples over {duration_s:.3} s, the fit needs at least {MIN_FIT_DURATION_S} s"
    )]
    TooShort {
        /// Samples given.
        samples: usize,
        /// Their duration, s.
        duration_s: f64,
    },
    /// A sample is NaN or infinite.
    #[error("sample {index} has a non-finite {field}")]
    NonFinite {
        /// Index of the sample.
        index: usize,
        /// Which value (`t_s`, `q_rad`, `tau_nm`).
        field: &'static str,
    },
    /// The samples are not uniformly spaced (a gap, or times not increasing).
    #[error(
        "sample {index} comes {dt_s:.6} s after the one before, the log's period is {period_s:.6} s: the fit needs uniform sampling"
    )]
    NonUniformSampling {
        /// Index of the sample.
        index: usize,
        /// Its interval, s.
        dt_s: f64,
        /// The mean period, s.
        period_s: f64,
    },
    /// The filter cannot be designed or applied.
    #[error("filter: {0}")]
    Filter(#[from] FilterError),
    /// A filtered pose has no kinematics.
    #[error("the filtered motion has no kinematics at t = {t_s:.3} s: {source}")]
    Kinematics {
        /// When, s.
        t_s: f64,
        /// The failure.
        source: KinematicsError,
    },
    /// Too few equations remain (the robot hardly moved).
    #[error(
        "only {rows} equations with the joints moving faster than the Coulomb threshold; the fit needs {needed}"
    )]
    TooFewRows {
        /// Equations kept.
        rows: usize,
        /// Equations needed.
        needed: usize,
    },
    /// The motion does not excite a parameter (or tells two apart).
    #[error("{}", not_identifiable(*first, *second, *condition_number))]
    NotIdentifiable {
        /// The parameter with the largest share of the least excited direction.
        first: Parameter,
        /// The one with the next share, if it is comparable (they move together).
        second: Option<Parameter>,
        /// The condition number of the column-scaled observation matrix (infinite: a column
        /// is zero).
        condition_number: f64,
    },
    /// An option is out of its range (named).
    #[error("invalid fit option: {0}")]
    InvalidOption(&'static str),
    /// The fit does not describe the robot, or an estimate is not physical: no snippet.
    #[error("the fit does not describe a Delta robot ({0}): no [model] snippet is written")]
    NotDescribed(FitWarning),
}

fn not_identifiable(first: Parameter, second: Option<Parameter>, cond: f64) -> String {
    match second {
        None => {
            format!("{first} is not identifiable from this motion: condition number {cond:.1e}")
        }
        Some(s) => format!(
            "{first} and {s} are not identifiable from this motion (they are excited together): \
             condition number {cond:.1e}"
        ),
    }
}

/// A reason not to trust a fit.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum FitWarning {
    /// The model explains too little of a joint's torque.
    #[error(
        "joint {joint}: R^2 = {r_squared:.3} is below {MIN_R_SQUARED}: the model does not describe the measured torque"
    )]
    PoorFit {
        /// 0-based joint.
        joint: usize,
        /// Its `R^2`.
        r_squared: f64,
    },
    /// An estimate is on the wrong side of zero.
    #[error(
        "{parameter} = {value:.4e} +- {std:.1e} is not physical (a Delta robot has it > 0: no gravity or coupling through the plate?)"
    )]
    NotPhysical {
        /// The parameter.
        parameter: Parameter,
        /// Its estimate.
        value: f64,
        /// Its standard deviation.
        std: f64,
    },
    /// The excitation is poor (estimates sensitive to noise).
    #[error(
        "condition number {condition_number:.1} above {WARN_CONDITION_NUMBER}: the motion excites the parameters poorly"
    )]
    WeaklyExcited {
        /// The condition number.
        condition_number: f64,
    },
}

impl FitWarning {
    /// Whether the warning says the estimates do not describe the robot (as opposed to a
    /// poor excitation).
    pub fn is_disqualifying(&self) -> bool {
        !matches!(self, Self::WeaklyExcited { .. })
    }
}

/// One logged sample: the measured angles at `t_s` and the torque the plant applied from
/// `t_s` to the next sample (with the stack's `SensorSample`, the next sample's
/// `tau_applied_nm`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdentSample {
    /// Sampling time, s.
    pub t_s: f64,
    /// Measured joint angles, rad.
    pub q_rad: Vector3<f64>,
    /// Torque applied over the following period, N m.
    pub tau_nm: Vector3<f64>,
}

/// Options of the fit and of the validation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitOptions {
    /// Cut-off of the zero-phase low-pass on the angles before they are differentiated, Hz.
    /// Default 20 Hz: twice the parallel cut-off, so that the motion passes it undistorted
    /// where the parallel filter still passes it (gain 0.996 at 10 Hz), while the 17-bit
    /// encoder's quantisation (4.8e-5 rad) leaves about 0.02 rad/s^2 of noise on `qdd`
    /// against about 1 rad/s^2 of signal (the noise power grows as `fc^5` twice
    /// differentiated).
    pub cutoff_hz: f64,
    /// Cut-off of the parallel low-pass on the observation rows and the torque, Hz (Gautier's
    /// parallel filtering: the same filter on both sides of the equation). Default 10 Hz,
    /// 10 times the default excitation's top harmonic (1 Hz, where the forward-backward gain
    /// is `1 - 1e-8`): it keeps the motion and removes the law's high-frequency torque (the
    /// super-twisting terms) that the model cannot follow. Measured on the simulated plant:
    /// with 10 Hz for both the viscous estimates were off by up to 12 % without the parallel
    /// filter on the rows (the Coulomb step, smeared in the torque, met a sharp `sign(qd)`),
    /// within 3 % with it; 20 Hz for both leaves more of the law's torque (I_arm +0.3 %).
    pub parallel_cutoff_hz: f64,
    /// Order of the Butterworths (even). Default 4.
    pub filter_order: usize,
    /// A joint's equation is dropped where its filtered speed is below this, rad/s.
    /// Default 0.05 (5 times the plant's Coulomb smoothing, 10 % of the default excitation's
    /// peak speed).
    pub min_speed_rad_s: f64,
    /// Dropped at both ends of the log (the filter's edges), s. Default 0.25.
    pub edge_trim_s: f64,
    /// Every `decimation`-th sample is kept after filtering. Default 10 (100 Hz at 1 kHz,
    /// 5 times the default cut-off).
    pub decimation: usize,
    /// Weighted least squares (per joint, by the inverse of the OLS residual deviation).
    /// Default true.
    pub weighted: bool,
    /// Above this condition number the fit is an error. Default
    /// [`DEFAULT_MAX_CONDITION_NUMBER`].
    pub max_condition_number: f64,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            cutoff_hz: 20.0,
            parallel_cutoff_hz: 10.0,
            filter_order: 4,
            min_speed_rad_s: 0.05,
            edge_trim_s: 0.25,
            decimation: 10,
            weighted: true,
            max_condition_number: DEFAULT_MAX_CONDITION_NUMBER,
        }
    }
}

impl FitOptions {
    fn validate(&self) -> Result<(), IdentError> {
        let bad = |m| Err(IdentError::InvalidOption(m));
        if !(self.cutoff_hz.is_finite() && self.cutoff_hz > 0.0) {
            return bad("cutoff_hz");
        }
        if !(self.parallel_cutoff_hz.is_finite() && self.parallel_cutoff_hz > 0.0) {
            return bad("parallel_cutoff_hz");
        }
        if !(self.min_speed_rad_s.is_finite() && self.min_speed_rad_s >= 0.0) {
            return bad("min_speed_rad_s");
        }
        if !(self.edge_trim_s.is_finite() && self.edge_trim_s >= 0.0) {
            return bad("edge_trim_s");
        }
        if self.decimation == 0 {
            return bad("decimation");
        }
        if self.max_condition_number.is_nan() || self.max_condition_number <= 1.0 {
            return bad("max_condition_number");
        }
        Ok(())
    }
}

/// The identified model: `Theta` and the friction per joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdentifiedModel {
    /// `[I_arm (kg m^2), m_tp (kg), m_req (kg m)]`.
    pub theta: Vector3<f64>,
    /// Viscous friction per joint, N m s/rad.
    pub viscous_nms_per_rad: [f64; 3],
    /// Coulomb friction per joint, N m.
    pub coulomb_nm: [f64; 3],
}

impl IdentifiedModel {
    /// The model of a `[model]` section, with `robot`'s theta and no friction where unset.
    pub fn from_model_config(cfg: &ModelConfig, robot: &RobotParams) -> Self {
        Self {
            theta: cfg.theta_or_nominal(robot),
            viscous_nms_per_rad: cfg.viscous_nms_per_rad.unwrap_or([0.0; 3]),
            coulomb_nm: cfg.coulomb_nm.unwrap_or([0.0; 3]),
        }
    }

    /// The `[model]` section of this model (every key set).
    pub fn to_model_config(&self) -> ModelConfig {
        ModelConfig {
            theta: Some(self.theta.into()),
            viscous_nms_per_rad: Some(self.viscous_nms_per_rad),
            coulomb_nm: Some(self.coulomb_nm),
        }
    }

    /// The nine parameters in the order of the observation matrix.
    pub fn as_vector(&self) -> [f64; N_COLUMNS] {
        let (t, b, c) = (self.theta, self.viscous_nms_per_rad, self.coulomb_nm);
        [t[0], t[1], t[2], b[0], b[1], b[2], c[0], c[1], c[2]]
    }

    fn from_vector(x: &[f64]) -> Self {
        Self {
            theta: Vector3::new(x[0], x[1], x[2]),
            viscous_nms_per_rad: [x[3], x[4], x[5]],
            coulomb_nm: [x[6], x[7], x[8]],
        }
    }

    /// The torque the model predicts at `(q, qd, qdd)` for `robot`'s geometry (the fitted
    /// model's form: `sign(qd)` for Coulomb), N m.
    pub fn predict_nm(
        &self,
        robot_model: &DeltaModel,
        q_rad: &Vector3<f64>,
        qd_rad_s: &Vector3<f64>,
        qdd_rad_s2: &Vector3<f64>,
    ) -> Result<Vector3<f64>, KinematicsError> {
        let rows = observation_rows(robot_model, q_rad, qd_rad_s, qdd_rad_s2)?;
        let x = self.as_vector();
        Ok(Vector3::from_fn(|i, _| {
            rows[i].iter().zip(&x).map(|(w, p)| w * p).sum()
        }))
    }
}

/// The observation rows of one sample, one per joint: `[Y_i | qd_i e_i | sign(qd_i) e_i]`
/// (columns `[I_arm, m_tp, m_req, b_1, b_2, b_3, c_1, c_2, c_3]`), `sign(0) = 0`.
/// `model` gives the geometry (its `theta` is not used).
pub fn observation_rows(
    model: &DeltaModel,
    q_rad: &Vector3<f64>,
    qd_rad_s: &Vector3<f64>,
    qdd_rad_s2: &Vector3<f64>,
) -> Result<[[f64; N_COLUMNS]; 3], KinematicsError> {
    let y = model.regressor(q_rad, qd_rad_s, qdd_rad_s2)?;
    let mut rows = [[0.0; N_COLUMNS]; 3];
    for (i, row) in rows.iter_mut().enumerate() {
        for c in 0..3 {
            row[c] = y[(i, c)];
        }
        let v = qd_rad_s[i];
        row[VISCOUS + i] = v;
        row[COULOMB + i] = if v > 0.0 {
            1.0
        } else if v < 0.0 {
            -1.0
        } else {
            0.0
        };
    }
    Ok(rows)
}

/// Column 2-norms of `w`.
fn column_norms(w: &DMatrix<f64>) -> Vec<f64> {
    w.column_iter().map(|c| c.norm()).collect()
}

/// The condition number of `w` with its columns scaled to unit norm; `None` for a zero
/// column or an empty matrix (infinite).
pub(crate) fn column_scaled_condition(w: &DMatrix<f64>) -> Option<f64> {
    let norms = column_norms(w);
    let top = norms.iter().copied().fold(0.0, f64::max);
    if w.nrows() < w.ncols()
        || norms
            .iter()
            .any(|n| n.is_nan() || *n <= ZERO_COLUMN_TOL * top)
    {
        return None;
    }
    let mut scaled = w.clone();
    for (c, n) in norms.iter().enumerate() {
        scaled.column_mut(c).unscale_mut(*n);
    }
    let s = scaled.singular_values();
    let (max, min) = (s.max(), s.min());
    (min > 0.0).then_some(max / min)
}

/// The least-squares solution of the stacked equations and what is needed for its
/// statistics.
#[derive(Debug, Clone, PartialEq)]
pub struct LeastSquares {
    /// The estimate.
    pub x: Vec<f64>,
    /// Its covariance `sigma^2 (W^T W)^-1` (of the weighted problem).
    pub covariance: DMatrix<f64>,
    /// Condition number of the column-scaled (weighted) matrix.
    pub condition_number: f64,
}

/// Solves `w x = b` by the SVD of the column-scaled `w`, with the identifiability check
/// (`max_condition_number`); `sigma^2 = |r|^2 / (m - p)`.
pub fn solve_least_squares(
    w: &DMatrix<f64>,
    b: &DVector<f64>,
    max_condition_number: f64,
) -> Result<LeastSquares, IdentError> {
    let (m, p) = (w.nrows(), w.ncols());
    let needed = MIN_ROWS_PER_PARAMETER * p;
    if m < needed || b.len() != m {
        return Err(IdentError::TooFewRows { rows: m, needed });
    }
    let norms = column_norms(w);
    let top = norms.iter().copied().fold(0.0, f64::max);
    if let Some(c) = norms
        .iter()
        .position(|n| n.is_nan() || *n <= ZERO_COLUMN_TOL * top)
    {
        return Err(IdentError::NotIdentifiable {
            first: Parameter::of_column(c),
            second: None,
            condition_number: f64::INFINITY,
        });
    }
    let mut scaled = w.clone();
    for (c, n) in norms.iter().enumerate() {
        scaled.column_mut(c).unscale_mut(*n);
    }
    let svd = scaled.svd(true, true);
    let s = &svd.singular_values;
    let smax = s.max();
    let (imin, smin) = s.argmin();
    let condition_number = if smin > 0.0 {
        smax / smin
    } else {
        f64::INFINITY
    };
    let v_t = svd
        .v_t
        .as_ref()
        .ok_or(IdentError::InvalidOption("SVD without V"))?;
    if condition_number.is_nan() || condition_number > max_condition_number {
        // The least excited direction: the right singular vector of the smallest singular
        // value, in the scaled parameters. Its largest components name the parameters.
        let v = v_t.row(imin);
        let mut order: Vec<usize> = (0..p).collect();
        order.sort_by(|&i, &j| v[j].abs().total_cmp(&v[i].abs()));
        let (first, second) = (order[0], order[1]);
        let comparable = v[second].abs() >= 0.5 * v[first].abs();
        return Err(IdentError::NotIdentifiable {
            first: Parameter::of_column(first),
            second: comparable.then(|| Parameter::of_column(second)),
            condition_number,
        });
    }
    let xs = svd
        .solve(b, SVD_EPS * smax)
        .map_err(|_| IdentError::InvalidOption("SVD solve"))?;
    let x: Vec<f64> = (0..p).map(|c| xs[c] / norms[c]).collect();
    let r = b - w * DVector::from_column_slice(&x);
    let sigma2 = r.norm_squared() / (m - p) as f64;
    // (W^T W)^-1 = D^-1 V S^-2 V^T D^-1 with W = U S V^T D (D: the column norms).
    let mut cov = DMatrix::zeros(p, p);
    for i in 0..p {
        for j in 0..p {
            let mut acc = 0.0;
            for k in 0..p {
                acc += v_t[(k, i)] * v_t[(k, j)] / (s[k] * s[k]);
            }
            cov[(i, j)] = sigma2 * acc / (norms[i] * norms[j]);
        }
    }
    Ok(LeastSquares {
        x,
        covariance: cov,
        condition_number,
    })
}

/// The log after filtering: `q`, `qd`, `qdd` from the zero-phase low-pass of the angles,
/// and the observation rows and the torque at the sample instants through the same parallel
/// low-pass.
#[derive(Debug, Clone, PartialEq)]
pub struct FilteredMotion {
    /// Sample times, s.
    pub t_s: Vec<f64>,
    /// Filtered angles, rad.
    pub q_rad: Vec<Vector3<f64>>,
    /// Their derivative, rad/s.
    pub qd_rad_s: Vec<Vector3<f64>>,
    /// Their second derivative, rad/s^2.
    pub qdd_rad_s2: Vec<Vector3<f64>>,
    /// The observation rows of each sample ([`observation_rows`] of the above), through the
    /// parallel filter.
    pub rows: Vec<[[f64; N_COLUMNS]; 3]>,
    /// The applied torque at the sample instants, through the parallel filter, N m.
    pub tau_nm: Vec<Vector3<f64>>,
    /// The sampling period, s.
    pub period_s: f64,
}

/// Checks the samples, filters and differentiates them, and builds the parallel-filtered
/// observation rows (steps 1 and 2 of the module's doc) for `robot`'s geometry.
pub fn filter_motion(
    robot: &RobotParams,
    samples: &[IdentSample],
    opts: &FitOptions,
) -> Result<FilteredMotion, IdentError> {
    opts.validate()?;
    for (index, s) in samples.iter().enumerate() {
        if !s.t_s.is_finite() {
            return Err(IdentError::NonFinite {
                index,
                field: "t_s",
            });
        }
        if s.q_rad.iter().any(|v| !v.is_finite()) {
            return Err(IdentError::NonFinite {
                index,
                field: "q_rad",
            });
        }
        if s.tau_nm.iter().any(|v| !v.is_finite()) {
            return Err(IdentError::NonFinite {
                index,
                field: "tau_nm",
            });
        }
    }
    let n = samples.len();
    let duration_s = match (samples.first(), samples.last()) {
        (Some(a), Some(b)) => b.t_s - a.t_s,
        _ => 0.0,
    };
    if n < 4 || duration_s.is_nan() || duration_s < MIN_FIT_DURATION_S {
        return Err(IdentError::TooShort {
            samples: n,
            duration_s,
        });
    }
    let period_s = duration_s / (n - 1) as f64;
    for index in 1..n {
        let dt_s = samples[index].t_s - samples[index - 1].t_s;
        if (dt_s - period_s).abs() > SAMPLING_TOLERANCE * period_s {
            return Err(IdentError::NonUniformSampling {
                index,
                dt_s,
                period_s,
            });
        }
    }
    let fs = 1.0 / period_s;
    let pre = Butterworth::low_pass(opts.filter_order, opts.cutoff_hz, fs)?;
    let parallel = Butterworth::low_pass(opts.filter_order, opts.parallel_cutoff_hz, fs)?;
    let mut q = vec![Vector3::zeros(); n];
    let mut qd = vec![Vector3::zeros(); n];
    let mut qdd = vec![Vector3::zeros(); n];
    let mut tau = vec![Vector3::zeros(); n];
    for j in 0..3 {
        let raw: Vec<f64> = samples.iter().map(|s| s.q_rad[j]).collect();
        let qf = pre.filtfilt(&raw)?;
        let (d1, d2) = central_differences(&qf, period_s);
        // The torque held over [t_{k-1}, t_k) and [t_k, t_{k+1}): its value at t_k.
        let centred: Vec<f64> = (0..n)
            .map(|k| {
                let now = samples[k].tau_nm[j];
                if k == 0 {
                    now
                } else {
                    0.5 * (samples[k - 1].tau_nm[j] + now)
                }
            })
            .collect();
        let tf = parallel.filtfilt(&centred)?;
        for k in 0..n {
            q[k][j] = qf[k];
            qd[k][j] = d1[k];
            qdd[k][j] = d2[k];
            tau[k][j] = tf[k];
        }
    }
    let geometry = DeltaModel::new(robot);
    let mut rows = Vec::with_capacity(n);
    for k in 0..n {
        rows.push(
            observation_rows(&geometry, &q[k], &qd[k], &qdd[k]).map_err(|source| {
                IdentError::Kinematics {
                    t_s: samples[k].t_s,
                    source,
                }
            })?,
        );
    }
    // Gautier's parallel filtering: every column through the filter the torque went
    // through, so a torque that steps with sign(qd) meets a column that steps alike.
    // Row i's friction columns are zero but for joint i's: those stay zero.
    let mut series = vec![0.0; n];
    for i in 0..3 {
        for c in [0, 1, 2, VISCOUS + i, COULOMB + i] {
            for (v, r) in series.iter_mut().zip(&rows) {
                *v = r[i][c];
            }
            let f = parallel.filtfilt(&series)?;
            for (r, v) in rows.iter_mut().zip(&f) {
                r[i][c] = *v;
            }
        }
    }
    Ok(FilteredMotion {
        t_s: samples.iter().map(|s| s.t_s).collect(),
        q_rad: q,
        qd_rad_s: qd,
        qdd_rad_s2: qdd,
        rows,
        tau_nm: tau,
        period_s,
    })
}

/// The stacked equations of a filtered motion (step 3 of the module's doc): `W`, `tau`, the
/// joint of each row, and the kept sample indices.
struct Equations {
    w: DMatrix<f64>,
    b: DVector<f64>,
    joint: Vec<usize>,
    kept: Vec<usize>,
}

fn equations(m: &FilteredMotion, opts: &FitOptions) -> Equations {
    let n = m.t_s.len();
    let trim = (opts.edge_trim_s / m.period_s).round() as usize;
    let kept: Vec<usize> = (trim..n.saturating_sub(trim))
        .step_by(opts.decimation)
        .collect();
    let mut data: Vec<f64> = Vec::with_capacity(3 * kept.len() * N_COLUMNS);
    let mut b = Vec::with_capacity(3 * kept.len());
    let mut joint = Vec::with_capacity(3 * kept.len());
    for &k in &kept {
        for (i, row) in m.rows[k].iter().enumerate() {
            if m.qd_rad_s[k][i].abs() < opts.min_speed_rad_s {
                continue;
            }
            data.extend_from_slice(row);
            b.push(m.tau_nm[k][i]);
            joint.push(i);
        }
    }
    let rows = b.len();
    Equations {
        w: DMatrix::from_row_slice(rows, N_COLUMNS, &data),
        b: DVector::from_vec(b),
        joint,
        kept,
    }
}

/// Residual RMS, torque RMS and `R^2` per joint of the rows of `eq` under `x`.
fn joint_statistics(eq: &Equations, x: &[f64]) -> ([f64; 3], [f64; 3], [f64; 3], [usize; 3]) {
    let r = &eq.b - &eq.w * DVector::from_column_slice(x);
    let mut count = [0usize; 3];
    let mut sum_b = [0.0; 3];
    for (row, &j) in eq.joint.iter().enumerate() {
        count[j] += 1;
        sum_b[j] += eq.b[row];
    }
    let mean: [f64; 3] = std::array::from_fn(|j| sum_b[j] / count[j].max(1) as f64);
    let (mut ss_res, mut ss_tot, mut ss_b) = ([0.0; 3], [0.0; 3], [0.0; 3]);
    for (row, &j) in eq.joint.iter().enumerate() {
        ss_res[j] += r[row] * r[row];
        ss_tot[j] += (eq.b[row] - mean[j]).powi(2);
        ss_b[j] += eq.b[row] * eq.b[row];
    }
    let per = |s: [f64; 3]| -> [f64; 3] {
        std::array::from_fn(|j| (s[j] / count[j].max(1) as f64).sqrt())
    };
    let r2 = std::array::from_fn(|j| {
        if ss_tot[j] > 0.0 {
            1.0 - ss_res[j] / ss_tot[j]
        } else {
            0.0
        }
    });
    (per(ss_res), per(ss_b), r2, count)
}

/// Measured against predicted torque at one kept sample (for plots).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TorqueSample {
    /// Time, s.
    pub t_s: f64,
    /// The filtered applied torque, N m.
    pub measured_nm: Vector3<f64>,
    /// The model's torque, N m.
    pub predicted_nm: Vector3<f64>,
}

/// Everything the fit found.
#[derive(Debug, Clone, PartialEq)]
pub struct FitReport {
    /// The estimates.
    pub model: IdentifiedModel,
    /// Standard deviation of each estimate (order of [`IdentifiedModel::as_vector`]).
    pub std: [f64; N_COLUMNS],
    /// Condition number of the column-scaled (weighted) observation matrix.
    pub condition_number: f64,
    /// Residual torque RMS per joint, N m.
    pub residual_rms_nm: [f64; 3],
    /// RMS of the measured torque per joint (over the same equations), N m.
    pub torque_rms_nm: [f64; 3],
    /// `R^2` per joint.
    pub r_squared: [f64; 3],
    /// Equations used per joint.
    pub rows_per_joint: [usize; 3],
    /// Samples of the log.
    pub samples: usize,
    /// Reasons not to trust the estimates (empty: none).
    pub warnings: Vec<FitWarning>,
    /// Measured and predicted torque at every kept sample (for the plot).
    pub trace: Vec<TorqueSample>,
}

impl FitReport {
    /// The standard deviation of each estimate in % of its value (infinite for a zero
    /// estimate).
    pub fn std_percent(&self) -> [f64; N_COLUMNS] {
        let x = self.model.as_vector();
        std::array::from_fn(|c| {
            if x[c] != 0.0 {
                100.0 * self.std[c] / x[c].abs()
            } else {
                f64::INFINITY
            }
        })
    }

    /// `theta`'s standard deviations.
    pub fn theta_std(&self) -> [f64; 3] {
        [self.std[0], self.std[1], self.std[2]]
    }

    /// The viscous coefficients' standard deviations.
    pub fn viscous_std(&self) -> [f64; 3] {
        [
            self.std[VISCOUS],
            self.std[VISCOUS + 1],
            self.std[VISCOUS + 2],
        ]
    }

    /// The Coulomb coefficients' standard deviations.
    pub fn coulomb_std(&self) -> [f64; 3] {
        [
            self.std[COULOMB],
            self.std[COULOMB + 1],
            self.std[COULOMB + 2],
        ]
    }

    /// Whether the estimates describe the robot: no disqualifying warning.
    pub fn describes_model(&self) -> bool {
        !self.warnings.iter().any(FitWarning::is_disqualifying)
    }

    /// The `[model]` snippet that `--config` takes as it is: a comment with the fit's figures
    /// and the section with every key. Refused ([`IdentError::NotDescribed`]) when a
    /// disqualifying warning stands: no estimate of a model that does not fit is presented
    /// as good.
    pub fn to_toml_snippet(&self) -> Result<String, IdentError> {
        if let Some(w) = self.warnings.iter().find(|w| w.is_disqualifying()) {
            return Err(IdentError::NotDescribed(*w));
        }
        #[derive(serde::Serialize)]
        struct Snippet {
            model: ModelConfig,
        }
        let body = toml::to_string(&Snippet {
            model: self.model.to_model_config(),
        })
        .map_err(|_| IdentError::InvalidOption("TOML serialisation"))?;
        let pct = self.std_percent();
        let mut head = String::from(
            "# [model] identified by delta-rt (Gautier-Khalil least squares on a Swevers \
             excitation).\n",
        );
        head.push_str(&format!(
            "# condition number {:.1}; std % theta [{:.2}, {:.2}, {:.2}], viscous [{:.1}, {:.1}, \
             {:.1}], coulomb [{:.1}, {:.1}, {:.1}]\n",
            self.condition_number,
            pct[0],
            pct[1],
            pct[2],
            pct[3],
            pct[4],
            pct[5],
            pct[6],
            pct[7],
            pct[8]
        ));
        head.push_str(&format!(
            "# residual RMS [{:.4}, {:.4}, {:.4}] N m, R^2 [{:.4}, {:.4}, {:.4}]\n",
            self.residual_rms_nm[0],
            self.residual_rms_nm[1],
            self.residual_rms_nm[2],
            self.r_squared[0],
            self.r_squared[1],
            self.r_squared[2]
        ));
        Ok(head + &body)
    }
}

/// Fits the model to `samples` of a robot of `robot`'s geometry (see the module's doc).
pub fn fit(
    robot: &RobotParams,
    samples: &[IdentSample],
    opts: &FitOptions,
) -> Result<FitReport, IdentError> {
    let motion = filter_motion(robot, samples, opts)?;
    fit_filtered(&motion, opts, samples.len())
}

/// [`fit`] from an already filtered motion ([`filter_motion`]).
pub fn fit_filtered(
    motion: &FilteredMotion,
    opts: &FitOptions,
    samples: usize,
) -> Result<FitReport, IdentError> {
    opts.validate()?;
    let eq = equations(motion, opts);
    let ols = solve_least_squares(&eq.w, &eq.b, opts.max_condition_number)?;
    let ls = if opts.weighted {
        let (res, _, _, _) = joint_statistics(&eq, &ols.x);
        let weights: [f64; 3] =
            std::array::from_fn(|j| if res[j] > 0.0 { 1.0 / res[j] } else { 1.0 });
        let mut ww = eq.w.clone();
        let mut bw = eq.b.clone();
        for (row, &j) in eq.joint.iter().enumerate() {
            ww.row_mut(row).scale_mut(weights[j]);
            bw[row] *= weights[j];
        }
        // The statistics below are of the unweighted equations.
        solve_least_squares(&ww, &bw, opts.max_condition_number)?
    } else {
        ols
    };
    let (residual_rms_nm, torque_rms_nm, r_squared, rows_per_joint) = joint_statistics(&eq, &ls.x);
    let model = IdentifiedModel::from_vector(&ls.x);
    let std: [f64; N_COLUMNS] = std::array::from_fn(|c| ls.covariance[(c, c)].max(0.0).sqrt());

    let mut warnings = Vec::new();
    for (joint, r2) in r_squared.iter().enumerate() {
        if r2.is_nan() || *r2 < MIN_R_SQUARED {
            warnings.push(FitWarning::PoorFit {
                joint,
                r_squared: *r2,
            });
        }
    }
    let x = model.as_vector();
    for c in [THETA_I_ARM, THETA_M_TP]
        .into_iter()
        .chain(VISCOUS..N_COLUMNS)
    {
        let must_be_positive = c < VISCOUS;
        let wrong = if must_be_positive {
            // I_arm and m_tp: significantly above zero.
            x[c].is_nan() || x[c] <= PHYSICAL_SIGMAS * std[c]
        } else {
            // Friction: not significantly below zero.
            x[c] < -PHYSICAL_SIGMAS * std[c]
        };
        if wrong {
            warnings.push(FitWarning::NotPhysical {
                parameter: Parameter::of_column(c),
                value: x[c],
                std: std[c],
            });
        }
    }
    if ls.condition_number > WARN_CONDITION_NUMBER {
        warnings.push(FitWarning::WeaklyExcited {
            condition_number: ls.condition_number,
        });
    }
    let trace = eq
        .kept
        .iter()
        .map(|&k| TorqueSample {
            t_s: motion.t_s[k],
            measured_nm: motion.tau_nm[k],
            predicted_nm: Vector3::from_fn(|i, _| {
                motion.rows[k][i].iter().zip(&x).map(|(w, p)| w * p).sum()
            }),
        })
        .collect();
    Ok(FitReport {
        model,
        std,
        condition_number: ls.condition_number,
        residual_rms_nm,
        torque_rms_nm,
        r_squared,
        rows_per_joint,
        samples,
        warnings,
        trace,
    })
}

/// How well a model predicts the torque of another log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValidationReport {
    /// RMS of measured minus predicted torque per joint, N m.
    pub rms_error_nm: [f64; 3],
    /// RMS of the measured torque per joint, N m.
    pub torque_rms_nm: [f64; 3],
    /// `R^2` per joint.
    pub r_squared: [f64; 3],
    /// Equations compared per joint.
    pub rows_per_joint: [usize; 3],
}

/// Predicts the torque of `samples` (a second motion) with `model` and compares it with the
/// applied torque, on the equations the fit would use (same filter, trim, decimation and
/// speed threshold: `sign(qd)` is the model's form of Coulomb friction).
pub fn validate(
    robot: &RobotParams,
    model: &IdentifiedModel,
    samples: &[IdentSample],
    opts: &FitOptions,
) -> Result<ValidationReport, IdentError> {
    let motion = filter_motion(robot, samples, opts)?;
    let eq = equations(&motion, opts);
    if eq.b.len() < N_COLUMNS {
        return Err(IdentError::TooFewRows {
            rows: eq.b.len(),
            needed: N_COLUMNS,
        });
    }
    let (rms_error_nm, torque_rms_nm, r_squared, rows_per_joint) =
        joint_statistics(&eq, &model.as_vector());
    Ok(ValidationReport {
        rms_error_nm,
        torque_rms_nm,
        r_squared,
        rows_per_joint,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A synthetic, well-conditioned system with a known solution.
    fn synthetic(rows: usize) -> (DMatrix<f64>, DVector<f64>, Vec<f64>) {
        let truth: Vec<f64> = (0..N_COLUMNS).map(|c| 0.5 + c as f64).collect();
        let w = DMatrix::from_fn(rows, N_COLUMNS, |r, c| {
            ((r * (c + 3)) as f64 * 0.37 + c as f64).sin()
        });
        let b = &w * DVector::from_column_slice(&truth);
        (w, b, truth)
    }

    #[test]
    fn when_the_equations_are_exact_expect_the_solution_and_zero_deviation() {
        let (w, b, truth) = synthetic(200);
        let sut = solve_least_squares(&w, &b, 1e3).unwrap();
        for (c, want) in truth.iter().enumerate() {
            assert!((sut.x[c] - want).abs() < 1e-9, "{c}: {}", sut.x[c]);
            assert!(sut.covariance[(c, c)] < 1e-18);
        }
        assert!(sut.condition_number < 10.0, "{}", sut.condition_number);
    }

    #[test]
    fn when_noise_is_added_expect_the_covariance_of_ordinary_least_squares() {
        // Equal weights: cov = sigma^2 (W^T W)^-1, checked against the normal equations.
        let (w, mut b, _) = synthetic(500);
        for r in 0..b.len() {
            b[r] += 0.01 * ((r as f64) * 12.9898).sin();
        }
        let sut = solve_least_squares(&w, &b, 1e3).unwrap();
        let wtw_inv = (w.transpose() * &w).try_inverse().unwrap();
        let x = DVector::from_column_slice(&sut.x);
        let sigma2 = (&b - &w * &x).norm_squared() / (500 - N_COLUMNS) as f64;
        let want = wtw_inv * sigma2;
        assert!((sut.covariance.clone() - &want).norm() < 1e-9 * want.norm());
    }

    #[test]
    fn when_two_columns_are_collinear_expect_not_identifiable_naming_them() {
        let (mut w, b, _) = synthetic(200);
        let col = w.column(THETA_M_TP).clone_owned() * 2.0;
        w.set_column(THETA_M_REQ, &col);
        let err = solve_least_squares(&w, &b, 1e3).unwrap_err();
        match err {
            IdentError::NotIdentifiable {
                first,
                second,
                condition_number,
            } => {
                let named = [Some(first), second];
                assert!(named.contains(&Some(Parameter::MReq)), "{err}");
                assert!(named.contains(&Some(Parameter::MTp)), "{err}");
                assert!(condition_number > 1e3);
            }
            other => panic!("{other}"),
        }
    }

    #[test]
    fn when_a_column_is_nearly_dependent_expect_the_message_to_name_it_with_the_number() {
        let (mut w, b, _) = synthetic(200);
        // m_req = a combination of the others plus a trace: one parameter badly excited.
        for r in 0..w.nrows() {
            let mix = w[(r, 0)] + w[(r, 3)] - w[(r, 5)] + w[(r, 7)];
            w[(r, THETA_M_REQ)] = mix + 1e-9 * ((r as f64) * 0.7).cos();
        }
        let err = solve_least_squares(&w, &b, 1e3).unwrap_err().to_string();
        assert!(
            err.contains("not identifiable from this motion: condition number"),
            "{err}"
        );
        assert!(err.contains("e"), "{err}");
    }

    #[test]
    fn when_a_column_is_zero_expect_it_named_with_an_infinite_condition_number() {
        let (mut w, b, _) = synthetic(200);
        w.column_mut(COULOMB + 2).fill(0.0);
        assert_eq!(
            solve_least_squares(&w, &b, 1e3),
            Err(IdentError::NotIdentifiable {
                first: Parameter::Coulomb(2),
                second: None,
                condition_number: f64::INFINITY
            })
        );
        assert_eq!(
            IdentError::NotIdentifiable {
                first: Parameter::MReq,
                second: None,
                condition_number: 3e9
            }
            .to_string(),
            "m_req is not identifiable from this motion: condition number 3.0e9"
        );
    }

    #[test]
    fn when_too_few_equations_expect_an_error() {
        let (w, b, _) = synthetic(20);
        assert_eq!(
            solve_least_squares(&w, &b, 1e3),
            Err(IdentError::TooFewRows {
                rows: 20,
                needed: 90
            })
        );
    }

    fn still_samples(n: usize) -> Vec<IdentSample> {
        (0..n)
            .map(|k| IdentSample {
                t_s: k as f64 * 1e-3,
                q_rad: Vector3::repeat(-0.3),
                tau_nm: Vector3::repeat(0.5),
            })
            .collect()
    }

    #[test]
    fn when_a_sample_is_not_finite_expect_an_error_naming_it() {
        let mut s = still_samples(2000);
        s[700].tau_nm[1] = f64::NAN;
        assert_eq!(
            fit(&RobotParams::paper(), &s, &FitOptions::default()),
            Err(IdentError::NonFinite {
                index: 700,
                field: "tau_nm"
            })
        );
        let mut s = still_samples(2000);
        s[3].q_rad[0] = f64::INFINITY;
        assert_eq!(
            fit(&RobotParams::paper(), &s, &FitOptions::default()),
            Err(IdentError::NonFinite {
                index: 3,
                field: "q_rad"
            })
        );
    }

    #[test]
    fn when_the_log_is_too_short_or_has_a_gap_expect_an_error() {
        let err = fit(
            &RobotParams::paper(),
            &still_samples(500),
            &FitOptions::default(),
        );
        assert!(
            matches!(err, Err(IdentError::TooShort { samples: 500, .. })),
            "{err:?}"
        );
        assert!(matches!(
            fit(&RobotParams::paper(), &[], &FitOptions::default()),
            Err(IdentError::TooShort { samples: 0, .. })
        ));
        let mut s = still_samples(3000);
        s.remove(1500);
        let err = fit(&RobotParams::paper(), &s, &FitOptions::default());
        assert!(
            matches!(err, Err(IdentError::NonUniformSampling { index: 1500, .. })),
            "{err:?}"
        );
    }

    #[test]
    fn when_the_robot_stands_still_expect_too_few_equations() {
        let err = fit(
            &RobotParams::paper(),
            &still_samples(3000),
            &FitOptions::default(),
        );
        assert!(
            matches!(err, Err(IdentError::TooFewRows { rows: 0, .. })),
            "{err:?}"
        );
    }
}
