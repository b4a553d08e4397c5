//! The excitation motion: a joint-space finite Fourier series (Swevers, Ganseman, Tukel,
//! De Schutter and Van Brussel, "Optimal robot excitation and identification", IEEE T-RA
//! 13(5), 1997), optimised so that the identification's regressor is well conditioned.
//!
//! Per joint `i`, with the base angular frequency `w = 2 pi f0` and `N` harmonics:
//!
//! ```text
//! q_i(t)   = q0_i + sum_l [ a_il / (l w) sin(l w t) - b_il / (l w) cos(l w t) ]
//! qd_i(t)  =        sum_l [ a_il cos(l w t) + b_il sin(l w t) ]
//! qdd_i(t) =        sum_l l w [ -a_il sin(l w t) + b_il cos(l w t) ]
//! ```
//!
//! Periodic with `T = 1 / f0`; it starts and ends (after a whole number of periods) at the
//! centre pose `q0` at rest with zero acceleration when, per joint,
//! `sum_l a_il = 0` (velocity), `sum_l b_il / l = 0` (position) and `sum_l l b_il = 0`
//! (acceleration). These are met by construction: `a_i1` and `b_i1`, `b_i2` are solved from the
//! free coefficients `a_i2..a_iN`, `b_i3..b_iN` ([`FourierExcitation::from_free`]), the
//! standard constraint construction, so every candidate of the optimiser is a rest-to-rest
//! motion (`N >= 3`).
//!
//! Sampling ([`FourierExcitation::joint`]) evaluates like
//! [`crate::trajectory::Trajectory::joint`] (a [`JointRef`] or a [`TrajectoryError`]), is
//! pure in `t_s` and allocates nothing, so it can become a variant of the shared motion type
//! (issue 28) as it is. Past [`FourierExcitation::duration_s`] it holds the centre at rest.
//!
//! The optimiser ([`design_excitation`]) searches the free coefficients for the least
//! condition number of the column-scaled observation matrix `W` (the regressor `Y` of
//! [`crate::dynamics::DeltaModel::regressor`] plus the viscous and Coulomb columns, as the fit
//! builds it, [`super::fit::observation_rows`]) over one period: a seeded, deterministic random
//! search, then a (1+1) evolution strategy from the best candidate. Every candidate's amplitudes
//! are scaled per joint to use [`ExcitationDesignOptions::limit_margin`] of the speed and
//! acceleration limits (more excitation is better conditioned against noise), and the final
//! one is checked against every limit by [`check_excitation`], sampled at the control rate.

use nalgebra::{DMatrix, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use thiserror::Error;

use crate::config::StackConfig;
use crate::dynamics::DeltaModel;
use crate::kinematics::{DeltaKinematics, KinematicsError};
use crate::params::RobotParams;
use crate::trajectory::{JointRef, TrajectoryError};

use super::fit::{N_COLUMNS, column_scaled_condition, observation_rows};

/// Most harmonics per joint of a [`FourierExcitation`] (fixed-size storage, no allocation).
pub const MAX_HARMONICS: usize = 8;
/// Fewest harmonics: the rest-to-rest constraints use three coefficients per joint.
pub const MIN_HARMONICS: usize = 3;
/// Default share of `safety.torque_limit_nm` the excitation's nominal inverse dynamics may use.
pub const DEFAULT_TORQUE_BUDGET_FRACTION: f64 = 0.5;
/// Tolerance of [`FourierExcitation::with_coefficients`]'s check of the rest-to-rest
/// constraints (on `sum a`, `sum b / l`, `sum l b`, relative to the largest coefficient).
const CONSTRAINT_TOL: f64 = 1e-9;

/// Why an excitation cannot be built or designed.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum ExcitationError {
    /// A parameter is out of its range (named).
    #[error("invalid excitation parameter: {0}")]
    InvalidParameter(&'static str),
    /// The coefficients given do not start and end at rest at the centre.
    #[error("the coefficients of joint {joint} do not start and end at rest at the centre pose")]
    NotRestToRest {
        /// 0-based joint.
        joint: usize,
    },
    /// The centre pose has no kinematics.
    #[error("the centre pose has no kinematics: {0}")]
    Centre(KinematicsError),
    /// The motion leaves a limit.
    #[error("the excitation is not feasible: {0}")]
    Infeasible(#[from] FeasibilityError),
    /// No candidate of the search was feasible within the limits.
    #[error("no feasible excitation found among {candidates} candidates")]
    NoFeasibleCandidate {
        /// Candidates tried.
        candidates: usize,
    },
}

/// A limit the motion leaves, where first (found by [`check_excitation`]).
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum FeasibilityError {
    /// A joint angle leaves the soft joint limits.
    #[error(
        "joint {joint} reaches {q_rad:.4} rad at t = {t_s:.3} s, outside [{min_rad}, {max_rad}] rad"
    )]
    JointLimit {
        /// 0-based joint.
        joint: usize,
        /// The angle, rad.
        q_rad: f64,
        /// The lower limit, rad.
        min_rad: f64,
        /// The upper limit, rad.
        max_rad: f64,
        /// When, s.
        t_s: f64,
    },
    /// A joint is faster than the limit.
    #[error("joint {joint} reaches {qd_rad_s:.4} rad/s at t = {t_s:.3} s, above {max_rad_s} rad/s")]
    Speed {
        /// 0-based joint.
        joint: usize,
        /// The speed, rad/s.
        qd_rad_s: f64,
        /// The limit, rad/s.
        max_rad_s: f64,
        /// When, s.
        t_s: f64,
    },
    /// A joint accelerates harder than the limit.
    #[error(
        "joint {joint} reaches {qdd_rad_s2:.4} rad/s^2 at t = {t_s:.3} s, above {max_rad_s2} rad/s^2"
    )]
    Acceleration {
        /// 0-based joint.
        joint: usize,
        /// The acceleration, rad/s^2.
        qdd_rad_s2: f64,
        /// The limit, rad/s^2.
        max_rad_s2: f64,
        /// When, s.
        t_s: f64,
    },
    /// The nominal inverse dynamics exceed the torque budget.
    #[error(
        "joint {joint} needs {tau_nm:.3} N m at t = {t_s:.3} s, above the budget of {budget_nm:.3} N m"
    )]
    Torque {
        /// 0-based joint.
        joint: usize,
        /// The torque, N m.
        tau_nm: f64,
        /// The budget, N m.
        budget_nm: f64,
        /// When, s.
        t_s: f64,
    },
    /// The motion passes a pose without kinematics (outside the workspace, singular).
    #[error("the motion leaves the workspace at t = {t_s:.3} s: {source}")]
    Workspace {
        /// When, s.
        t_s: f64,
        /// The kinematic failure.
        source: KinematicsError,
    },
}

/// The limits an excitation must stay within.
///
/// LOCAL CHECK (issue 29): the shared motion feasibility check of issue 28 replaces
/// [`check_excitation`] and this struct when it lands; both take the same limits from the
/// same keys.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExcitationLimits {
    /// Lower joint limits, rad (`safety.motion.q_min_rad`).
    pub q_min_rad: [f64; 3],
    /// Upper joint limits, rad (`safety.motion.q_max_rad`).
    pub q_max_rad: [f64; 3],
    /// Peak joint speed, rad/s (`approach.max_joint_speed_rad_s`).
    pub max_joint_speed_rad_s: f64,
    /// Peak joint acceleration, rad/s^2 (`approach.max_joint_accel_rad_s2`).
    pub max_joint_accel_rad_s2: f64,
    /// Budget of the nominal inverse dynamics per joint, N m (a fraction of
    /// `safety.torque_limit_nm`).
    pub torque_budget_nm: f64,
}

impl ExcitationLimits {
    /// The limits of `cfg`: the soft joint limits, the approach's speed and acceleration, and
    /// [`DEFAULT_TORQUE_BUDGET_FRACTION`] of the gate's torque limit.
    pub fn from_config(cfg: &StackConfig) -> Self {
        Self {
            q_min_rad: cfg.safety.motion.q_min_rad,
            q_max_rad: cfg.safety.motion.q_max_rad,
            max_joint_speed_rad_s: cfg.approach.max_joint_speed_rad_s,
            max_joint_accel_rad_s2: cfg.approach.max_joint_accel_rad_s2,
            torque_budget_nm: DEFAULT_TORQUE_BUDGET_FRACTION * cfg.safety.torque_limit_nm,
        }
    }
}

/// The peaks of an excitation, sampled at the control rate by [`check_excitation`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExcitationPeaks {
    /// Lowest angle per joint, rad.
    pub q_min_rad: [f64; 3],
    /// Highest angle per joint, rad.
    pub q_max_rad: [f64; 3],
    /// Peak `|qd|` per joint, rad/s.
    pub qd_max_rad_s: [f64; 3],
    /// Peak `|qdd|` per joint, rad/s^2.
    pub qdd_max_rad_s2: [f64; 3],
    /// Peak `|tau|` of the nominal inverse dynamics per joint, N m.
    pub tau_max_nm: [f64; 3],
}

/// A rest-to-rest, periodic joint-space Fourier series (see the module's doc). `Copy`, fixed
/// size; sampling allocates nothing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FourierExcitation {
    kin: DeltaKinematics,
    centre_q_rad: Vector3<f64>,
    base_frequency_hz: f64,
    harmonics: usize,
    periods: u32,
    /// `a_il`, rad/s (velocity amplitudes of the cosines).
    a_rad_s: [[f64; MAX_HARMONICS]; 3],
    /// `b_il`, rad/s (velocity amplitudes of the sines).
    b_rad_s: [[f64; MAX_HARMONICS]; 3],
}

/// Free coefficients per joint for `harmonics` harmonics: `a_2..a_N`, `b_3..b_N`.
pub fn free_coefficients_per_joint(harmonics: usize) -> usize {
    (2 * harmonics).saturating_sub(3)
}

impl FourierExcitation {
    fn check_shape(
        kin: &DeltaKinematics,
        centre_q_rad: &Vector3<f64>,
        base_frequency_hz: f64,
        harmonics: usize,
        periods: u32,
    ) -> Result<(), ExcitationError> {
        if !(base_frequency_hz.is_finite() && base_frequency_hz > 0.0) {
            return Err(ExcitationError::InvalidParameter("base_frequency_hz"));
        }
        if !(MIN_HARMONICS..=MAX_HARMONICS).contains(&harmonics) {
            return Err(ExcitationError::InvalidParameter("harmonics (3 to 8)"));
        }
        if periods == 0 {
            return Err(ExcitationError::InvalidParameter("periods"));
        }
        kin.forward(centre_q_rad).map_err(ExcitationError::Centre)?;
        Ok(())
    }

    /// The excitation whose free coefficients (per joint `a_2..a_N` then `b_3..b_N`, joint
    /// after joint, rad/s: `3 x` [`free_coefficients_per_joint`] values) are `free`; `a_1`,
    /// `b_1`, `b_2` follow from the rest-to-rest constraints.
    pub fn from_free(
        robot: &RobotParams,
        centre_q_rad: Vector3<f64>,
        base_frequency_hz: f64,
        harmonics: usize,
        periods: u32,
        free: &[f64],
    ) -> Result<Self, ExcitationError> {
        let kin = DeltaKinematics::new(robot);
        Self::check_shape(&kin, &centre_q_rad, base_frequency_hz, harmonics, periods)?;
        let per_joint = free_coefficients_per_joint(harmonics);
        if free.len() != 3 * per_joint {
            return Err(ExcitationError::InvalidParameter(
                "number of free coefficients",
            ));
        }
        if free.iter().any(|v| !v.is_finite()) {
            return Err(ExcitationError::InvalidParameter(
                "free coefficients (not finite)",
            ));
        }
        let n = harmonics;
        let mut a = [[0.0; MAX_HARMONICS]; 3];
        let mut b = [[0.0; MAX_HARMONICS]; 3];
        for j in 0..3 {
            let f = &free[j * per_joint..(j + 1) * per_joint];
            // a_2..a_N, then a_1 = -sum.
            a[j][1..n].copy_from_slice(&f[..n - 1]);
            a[j][0] = -a[j][1..n].iter().sum::<f64>();
            // b_3..b_N, then b_1 + b_2 / 2 = s1, b_1 + 2 b_2 = s2.
            b[j][2..n].copy_from_slice(&f[n - 1..]);
            let s1: f64 = -(2..n).map(|l| b[j][l] / (l + 1) as f64).sum::<f64>();
            let s2: f64 = -(2..n).map(|l| (l + 1) as f64 * b[j][l]).sum::<f64>();
            b[j][1] = (s2 - s1) / 1.5;
            b[j][0] = s1 - 0.5 * b[j][1];
        }
        Ok(Self {
            kin,
            centre_q_rad,
            base_frequency_hz,
            harmonics,
            periods,
            a_rad_s: a,
            b_rad_s: b,
        })
    }

    /// The excitation of the full coefficients `a`, `b` (rad/s; the first `harmonics` of each
    /// row are used): a documented set. They must meet the rest-to-rest constraints.
    pub fn with_coefficients(
        robot: &RobotParams,
        centre_q_rad: Vector3<f64>,
        base_frequency_hz: f64,
        harmonics: usize,
        periods: u32,
        a_rad_s: [[f64; MAX_HARMONICS]; 3],
        b_rad_s: [[f64; MAX_HARMONICS]; 3],
    ) -> Result<Self, ExcitationError> {
        let kin = DeltaKinematics::new(robot);
        Self::check_shape(&kin, &centre_q_rad, base_frequency_hz, harmonics, periods)?;
        let n = harmonics;
        for j in 0..3 {
            let (a, b) = (&a_rad_s[j][..n], &b_rad_s[j][..n]);
            if a.iter().chain(b).any(|v| !v.is_finite()) {
                return Err(ExcitationError::InvalidParameter(
                    "coefficients (not finite)",
                ));
            }
            let scale = a.iter().chain(b).fold(1e-12, |m: f64, v| m.max(v.abs()));
            let l = |i: usize| (i + 1) as f64;
            let c_v: f64 = a.iter().sum();
            let c_q: f64 = b.iter().enumerate().map(|(i, v)| v / l(i)).sum();
            let c_a: f64 = b.iter().enumerate().map(|(i, v)| v * l(i)).sum();
            if c_v.abs().max(c_q.abs()).max(c_a.abs()) > CONSTRAINT_TOL * scale * n as f64 {
                return Err(ExcitationError::NotRestToRest { joint: j });
            }
        }
        let mut a = [[0.0; MAX_HARMONICS]; 3];
        let mut b = [[0.0; MAX_HARMONICS]; 3];
        for j in 0..3 {
            a[j][..n].copy_from_slice(&a_rad_s[j][..n]);
            b[j][..n].copy_from_slice(&b_rad_s[j][..n]);
        }
        Ok(Self {
            kin,
            centre_q_rad,
            base_frequency_hz,
            harmonics,
            periods,
            a_rad_s: a,
            b_rad_s: b,
        })
    }

    /// The same motion with joint `j`'s amplitudes multiplied by `scale[j]` (still rest to
    /// rest: the constraints are linear).
    pub fn scaled(&self, scale: [f64; 3]) -> Self {
        let mut out = *self;
        for (j, s) in scale.iter().enumerate() {
            for l in 0..MAX_HARMONICS {
                out.a_rad_s[j][l] *= s;
                out.b_rad_s[j][l] *= s;
            }
        }
        out
    }

    /// The same motion repeated `periods` times (at least 1).
    pub fn with_periods(&self, periods: u32) -> Self {
        Self {
            periods: periods.max(1),
            ..*self
        }
    }

    /// The centre pose (start and end, at rest), rad.
    pub fn start_q_rad(&self) -> Vector3<f64> {
        self.centre_q_rad
    }

    /// The whole motion: `periods / f0`, s.
    pub fn duration_s(&self) -> f64 {
        f64::from(self.periods) * self.period_s()
    }

    /// One period, `1 / f0`, s.
    pub fn period_s(&self) -> f64 {
        1.0 / self.base_frequency_hz
    }

    /// The base frequency `f0`, Hz.
    pub fn base_frequency_hz(&self) -> f64 {
        self.base_frequency_hz
    }

    /// The highest harmonic `N f0`, Hz.
    pub fn top_frequency_hz(&self) -> f64 {
        self.harmonics as f64 * self.base_frequency_hz
    }

    /// Harmonics per joint, `N`.
    pub fn harmonics(&self) -> usize {
        self.harmonics
    }

    /// Periods of the whole motion.
    pub fn periods(&self) -> u32 {
        self.periods
    }

    /// The coefficients `(a, b)`, rad/s (the first [`FourierExcitation::harmonics`] of each
    /// row; the rest are zero).
    pub fn coefficients(&self) -> ([[f64; MAX_HARMONICS]; 3], [[f64; MAX_HARMONICS]; 3]) {
        (self.a_rad_s, self.b_rad_s)
    }

    /// `(q, qd, qdd)` of the series at `t_s` (any time: periodic; no kinematics).
    pub fn series(&self, t_s: f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        let w = 2.0 * std::f64::consts::PI * self.base_frequency_hz;
        let mut q = self.centre_q_rad;
        let mut qd = Vector3::zeros();
        let mut qdd = Vector3::zeros();
        for l in 0..self.harmonics {
            let lw = (l + 1) as f64 * w;
            let (s, c) = (lw * t_s).sin_cos();
            for j in 0..3 {
                let (a, b) = (self.a_rad_s[j][l], self.b_rad_s[j][l]);
                q[j] += (a * s - b * c) / lw;
                qd[j] += a * c + b * s;
                qdd[j] += lw * (b * c - a * s);
            }
        }
        (q, qd, qdd)
    }

    /// The reference at `t_s` (from the excitation's start): the series, and `x_m = FK(q)`;
    /// after [`FourierExcitation::duration_s`] the centre at rest. Errors as
    /// [`crate::trajectory::Trajectory::joint`]: `InvalidTime` for a negative or non-finite
    /// time, `Kinematics` where the pose has no forward kinematics. Allocation-free.
    pub fn joint(&self, t_s: f64) -> Result<JointRef, TrajectoryError> {
        if !(t_s.is_finite() && t_s >= 0.0) {
            return Err(TrajectoryError::InvalidTime);
        }
        let (q, qd, qdd) = if t_s >= self.duration_s() {
            (self.centre_q_rad, Vector3::zeros(), Vector3::zeros())
        } else {
            self.series(t_s)
        };
        let x_m = self.kin.forward(&q)?;
        Ok(JointRef {
            q_rad: q,
            qd_radps: qd,
            qdd_radps2: qdd,
            x_m,
        })
    }

    /// The condition number of the column-scaled observation matrix over one period, at
    /// `samples` instants: `Y` of the robot's regressor plus the friction columns (as the fit
    /// builds it). `None` if a sample has no regressor (outside the workspace).
    pub fn condition_number(&self, model: &DeltaModel, samples: usize) -> Option<f64> {
        let samples = samples.max(N_COLUMNS);
        let mut w = DMatrix::zeros(3 * samples, N_COLUMNS);
        let h = self.period_s() / samples as f64;
        for k in 0..samples {
            let (q, qd, qdd) = self.series(k as f64 * h);
            let rows = observation_rows(model, &q, &qd, &qdd).ok()?;
            for (i, row) in rows.iter().enumerate() {
                for (c, v) in row.iter().enumerate() {
                    w[(3 * k + i, c)] = *v;
                }
            }
        }
        column_scaled_condition(&w)
    }
}

/// Checks `exc` against `limits` at every control period `period_s` of one period of the
/// motion (it is periodic): joint limits, speed, acceleration, the workspace (FK, `J` and
/// `Jdot` defined) and the nominal inverse dynamics of `model` within the torque budget.
///
/// LOCAL CHECK (issue 29), to be replaced by the shared motion feasibility check of issue 28.
pub fn check_excitation(
    exc: &FourierExcitation,
    model: &DeltaModel,
    limits: &ExcitationLimits,
    period_s: f64,
) -> Result<ExcitationPeaks, FeasibilityError> {
    let mut peaks = ExcitationPeaks {
        q_min_rad: [f64::INFINITY; 3],
        q_max_rad: [f64::NEG_INFINITY; 3],
        qd_max_rad_s: [0.0; 3],
        qdd_max_rad_s2: [0.0; 3],
        tau_max_nm: [0.0; 3],
    };
    let steps = (exc.period_s() / period_s).ceil().max(1.0) as usize;
    for k in 0..=steps {
        let t_s = k as f64 * exc.period_s() / steps as f64;
        let (q, qd, qdd) = exc.series(t_s);
        let tau = model
            .inverse_dynamics(&q, &qd, &qdd)
            .map_err(|source| FeasibilityError::Workspace { t_s, source })?;
        for j in 0..3 {
            let (lo, hi) = (limits.q_min_rad[j], limits.q_max_rad[j]);
            if q[j] < lo || q[j] > hi {
                return Err(FeasibilityError::JointLimit {
                    joint: j,
                    q_rad: q[j],
                    min_rad: lo,
                    max_rad: hi,
                    t_s,
                });
            }
            if qd[j].abs() > limits.max_joint_speed_rad_s {
                return Err(FeasibilityError::Speed {
                    joint: j,
                    qd_rad_s: qd[j],
                    max_rad_s: limits.max_joint_speed_rad_s,
                    t_s,
                });
            }
            if qdd[j].abs() > limits.max_joint_accel_rad_s2 {
                return Err(FeasibilityError::Acceleration {
                    joint: j,
                    qdd_rad_s2: qdd[j],
                    max_rad_s2: limits.max_joint_accel_rad_s2,
                    t_s,
                });
            }
            if tau[j].abs() > limits.torque_budget_nm {
                return Err(FeasibilityError::Torque {
                    joint: j,
                    tau_nm: tau[j],
                    budget_nm: limits.torque_budget_nm,
                    t_s,
                });
            }
            peaks.q_min_rad[j] = peaks.q_min_rad[j].min(q[j]);
            peaks.q_max_rad[j] = peaks.q_max_rad[j].max(q[j]);
            peaks.qd_max_rad_s[j] = peaks.qd_max_rad_s[j].max(qd[j].abs());
            peaks.qdd_max_rad_s2[j] = peaks.qdd_max_rad_s2[j].max(qdd[j].abs());
            peaks.tau_max_nm[j] = peaks.tau_max_nm[j].max(tau[j].abs());
        }
    }
    Ok(peaks)
}

/// Options of [`design_excitation`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExcitationDesignOptions {
    /// Base frequency `f0`, Hz (one period is `1 / f0`).
    pub base_frequency_hz: f64,
    /// Harmonics per joint, `N` (3 to [`MAX_HARMONICS`]).
    pub harmonics: usize,
    /// Periods of the whole motion.
    pub periods: u32,
    /// Candidates of the random search.
    pub candidates: usize,
    /// Steps of the (1+1) evolution strategy after it.
    pub refinement_steps: usize,
    /// Seed of the search (the design is deterministic for a seed).
    pub seed: u64,
    /// Share of the speed and acceleration limits the amplitudes are scaled to (below 1:
    /// the margin for the tracking error of the closed loop around the reference).
    pub limit_margin: f64,
    /// Instants per period at which the condition number is evaluated.
    pub condition_samples: usize,
    /// The control period at which [`check_excitation`] samples the motion, s.
    pub check_period_s: f64,
}

impl Default for ExcitationDesignOptions {
    /// `f0 = 0.2 Hz` (a 5 s period), 5 harmonics (up to 1 Hz), 12 periods (60 s), 300
    /// candidates and 300 refinement steps, seed 29, 90 % of the limits, 200 instants per
    /// period, checked at 1 kHz. With the default limits (0.5 rad/s, 2 rad/s^2) the top
    /// harmonic's acceleration bound is reached at 0.05 rad of its amplitude: a higher `f0`
    /// would excite only the inertia, a lower one would take longer for each period.
    fn default() -> Self {
        Self {
            base_frequency_hz: 0.2,
            harmonics: 5,
            periods: 12,
            candidates: 300,
            refinement_steps: 300,
            seed: 29,
            limit_margin: 0.9,
            condition_samples: 200,
            check_period_s: 1e-3,
        }
    }
}

/// The result of [`design_excitation`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExcitationDesign {
    /// The motion.
    pub excitation: FourierExcitation,
    /// Its condition number (column-scaled observation matrix over one period).
    pub condition_number: f64,
    /// Its peaks at the control rate.
    pub peaks: ExcitationPeaks,
    /// Candidates evaluated (search and refinement).
    pub evaluated: usize,
}

/// Per joint, the amplitude factors that bring the motion's peak speed and acceleration (on a
/// grid of 64 instants per period of the top harmonic) to `margin` of the limits.
fn limit_scale(exc: &FourierExcitation, limits: &ExcitationLimits, margin: f64) -> [f64; 3] {
    let samples = 64 * exc.harmonics;
    let mut v = [0.0f64; 3];
    let mut a = [0.0f64; 3];
    for k in 0..samples {
        let (_, qd, qdd) = exc.series(k as f64 * exc.period_s() / samples as f64);
        for j in 0..3 {
            v[j] = v[j].max(qd[j].abs());
            a[j] = a[j].max(qdd[j].abs());
        }
    }
    std::array::from_fn(|j| {
        let s = (limits.max_joint_speed_rad_s / v[j]).min(limits.max_joint_accel_rad_s2 / a[j]);
        if s.is_finite() { margin * s } else { 0.0 }
    })
}

/// Builds, scales and scores one candidate; `None` if it leaves the joint limits or the
/// workspace on the coarse grid of the condition number.
fn score(
    robot: &RobotParams,
    model: &DeltaModel,
    centre: Vector3<f64>,
    limits: &ExcitationLimits,
    opts: &ExcitationDesignOptions,
    free: &[f64],
) -> Option<(FourierExcitation, f64)> {
    let raw = FourierExcitation::from_free(
        robot,
        centre,
        opts.base_frequency_hz,
        opts.harmonics,
        opts.periods,
        free,
    )
    .ok()?;
    let exc = raw.scaled(limit_scale(&raw, limits, opts.limit_margin));
    let n = opts.condition_samples;
    for k in 0..n {
        let (q, _, _) = exc.series(k as f64 * exc.period_s() / n as f64);
        if (0..3).any(|j| q[j] < limits.q_min_rad[j] || q[j] > limits.q_max_rad[j]) {
            return None;
        }
    }
    let cond = exc.condition_number(model, n)?;
    Some((exc, cond))
}

/// Designs the excitation around `centre_q_rad` for `robot` (its nominal model's regressor)
/// within `limits` (see the module's doc): the least condition number found by the seeded
/// search, checked by [`check_excitation`]. Deterministic for `opts.seed`.
pub fn design_excitation(
    robot: &RobotParams,
    centre_q_rad: Vector3<f64>,
    limits: &ExcitationLimits,
    opts: &ExcitationDesignOptions,
) -> Result<ExcitationDesign, ExcitationError> {
    if !(opts.limit_margin > 0.0 && opts.limit_margin <= 1.0) {
        return Err(ExcitationError::InvalidParameter("limit_margin (0 to 1]"));
    }
    if !(opts.check_period_s.is_finite() && opts.check_period_s > 0.0) {
        return Err(ExcitationError::InvalidParameter("check_period_s"));
    }
    if !(limits.max_joint_speed_rad_s > 0.0 && limits.max_joint_accel_rad_s2 > 0.0) {
        return Err(ExcitationError::InvalidParameter(
            "speed and acceleration limits",
        ));
    }
    let model = DeltaModel::new(robot);
    // Validates the shape (and the centre) once, with zero amplitudes.
    let dim = 3 * free_coefficients_per_joint(opts.harmonics);
    FourierExcitation::from_free(
        robot,
        centre_q_rad,
        opts.base_frequency_hz,
        opts.harmonics,
        opts.periods,
        &vec![0.0; dim],
    )?;
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let mut best: Option<(Vec<f64>, FourierExcitation, f64)> = None;
    let mut evaluated = 0;
    for _ in 0..opts.candidates {
        let free: Vec<f64> = (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        evaluated += 1;
        if let Some((exc, cond)) = score(robot, &model, centre_q_rad, limits, opts, &free)
            && best.as_ref().is_none_or(|b| cond < b.2)
        {
            best = Some((free, exc, cond));
        }
    }
    let Some((mut x, mut exc, mut cond)) = best else {
        return Err(ExcitationError::NoFeasibleCandidate {
            candidates: evaluated,
        });
    };
    // (1+1) evolution strategy with the 1/5 success rule (Rechenberg): a step of `sigma`
    // per coefficient, widened on success, narrowed on failure.
    let mut sigma = 0.3;
    for _ in 0..opts.refinement_steps {
        let trial: Vec<f64> = x
            .iter()
            .map(|v| v + sigma * (rng.random_range(-1.0..1.0) + rng.random_range(-1.0..1.0)))
            .collect();
        evaluated += 1;
        match score(robot, &model, centre_q_rad, limits, opts, &trial) {
            Some((e, c)) if c < cond => {
                (x, exc, cond) = (trial, e, c);
                sigma *= 1.5;
            }
            _ => sigma *= 0.9,
        }
        sigma = sigma.clamp(1e-3, 1.0);
    }
    // The grid of `limit_scale` may miss a peak by a little: shrink until the control-rate
    // check passes (at most 20 steps of 2 %), then report.
    let mut last_err = None;
    for _ in 0..20 {
        match check_excitation(&exc, &model, limits, opts.check_period_s) {
            Ok(peaks) => {
                let condition_number = exc
                    .condition_number(&model, opts.condition_samples)
                    .unwrap_or(cond);
                return Ok(ExcitationDesign {
                    excitation: exc,
                    condition_number,
                    peaks,
                    evaluated,
                });
            }
            Err(e) => {
                last_err = Some(e);
                exc = exc.scaled([0.98; 3]);
            }
        }
    }
    Err(last_err.map_or(
        ExcitationError::NoFeasibleCandidate {
            candidates: evaluated,
        },
        ExcitationError::Infeasible,
    ))
}

/// The centre pose of the default excitation: the plate at the centre of the work area,
/// `IK(0, 0, z_home)`, rad (the middle of the pick-and-place task).
pub fn default_centre_q_rad(robot: &RobotParams) -> Result<Vector3<f64>, ExcitationError> {
    DeltaKinematics::new(robot)
        .inverse(&Vector3::new(0.0, 0.0, robot.z_home_m))
        .map_err(ExcitationError::Centre)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sut() -> FourierExcitation {
        let robot = RobotParams::paper();
        let centre = default_centre_q_rad(&robot).unwrap();
        let free: Vec<f64> = (0..21).map(|i| 0.05 * ((i as f64) * 1.7).sin()).collect();
        FourierExcitation::from_free(&robot, centre, 0.2, 5, 2, &free).unwrap()
    }

    #[test]
    fn when_built_from_free_coefficients_expect_rest_at_the_centre_at_both_ends() {
        let sut = sut();
        for t in [0.0, sut.period_s(), sut.duration_s()] {
            let (q, qd, qdd) = sut.series(t);
            assert!((q - sut.start_q_rad()).norm() < 1e-12, "t = {t}: {q}");
            assert!(
                qd.norm() < 1e-12 && qdd.norm() < 1e-12,
                "t = {t}: {qd} {qdd}"
            );
        }
        assert_eq!(
            sut.joint(sut.duration_s() + 1.0).unwrap().q_rad,
            sut.start_q_rad()
        );
        let (a, b) = sut.coefficients();
        assert!(
            FourierExcitation::with_coefficients(
                &RobotParams::paper(),
                sut.start_q_rad(),
                0.2,
                5,
                2,
                a,
                b
            )
            .is_ok()
        );
    }

    #[test]
    fn when_differentiated_numerically_expect_the_series_derivatives() {
        let sut = sut();
        let h = 1e-6;
        for i in 1..30 {
            let t = 0.31 * i as f64;
            let (q0, qd0, qdd0) = sut.series(t);
            let (qp, qdp, _) = sut.series(t + h);
            let (qm, qdm, _) = sut.series(t - h);
            assert!(((qp - qm) / (2.0 * h) - qd0).norm() < 1e-7, "t = {t}");
            assert!(((qdp - qdm) / (2.0 * h) - qdd0).norm() < 1e-6, "t = {t}");
            let r = sut.joint(t).unwrap();
            assert_eq!((r.q_rad, r.qd_radps, r.qdd_radps2), (q0, qd0, qdd0));
        }
    }

    #[test]
    fn when_time_is_negative_or_nan_expect_invalid_time() {
        assert_eq!(sut().joint(-1e-3), Err(TrajectoryError::InvalidTime));
        assert_eq!(sut().joint(f64::NAN), Err(TrajectoryError::InvalidTime));
    }

    #[test]
    fn when_coefficients_do_not_rest_at_the_ends_expect_an_error() {
        let mut a = [[0.0; MAX_HARMONICS]; 3];
        a[1][0] = 0.1;
        let b = [[0.0; MAX_HARMONICS]; 3];
        let robot = RobotParams::paper();
        let centre = default_centre_q_rad(&robot).unwrap();
        assert_eq!(
            FourierExcitation::with_coefficients(&robot, centre, 0.2, 5, 1, a, b),
            Err(ExcitationError::NotRestToRest { joint: 1 })
        );
    }

    #[test]
    fn when_a_limit_is_exceeded_expect_the_check_to_name_it() {
        let fast = sut().scaled([20.0; 3]);
        let model = DeltaModel::new(&RobotParams::paper());
        let limits = ExcitationLimits::from_config(&StackConfig::default());
        let err = check_excitation(&fast, &model, &limits, 1e-3).unwrap_err();
        assert!(
            matches!(
                err,
                FeasibilityError::Speed { .. } | FeasibilityError::Acceleration { .. }
            ),
            "{err}"
        );
        let tight = ExcitationLimits {
            torque_budget_nm: 0.1,
            ..limits
        };
        let err = check_excitation(&sut(), &model, &tight, 1e-3).unwrap_err();
        assert!(matches!(err, FeasibilityError::Torque { .. }), "{err}");
    }
}
