//! `[control]`: gains and options of the three control laws.

use serde::{Deserialize, Serialize};

use super::{ConfigError, finite_nonneg, finite_pos};

/// Longest prediction horizon `control.delay_compensation_periods` may be, periods.
pub const MAX_DELAY_COMPENSATION_PERIODS: f64 = 2.0;
/// Most periods `control.max_integration_step_periods` may be.
pub const MAX_INTEGRATION_STEP_PERIODS: u32 = 10_000;

/// How joint velocity is estimated from the measured (quantised) angle. The same estimate
/// feeds all three control laws.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", tag = "kind", deny_unknown_fields)]
pub enum VelocityEstimatorConfig {
    /// `(q_k - q_{k-1}) / dt`: lags by half a period.
    BackwardDifference,
    /// Backward difference of the tracking error, `e_dot = (e_k - e_{k-1}) / dt`, so the
    /// reference's own half-period lag cancels.
    ErrorDifference,
    /// The error difference (as `ErrorDifference`) through a first-order low-pass filter.
    Filtered {
        /// Cut-off frequency, Hz.
        cutoff_hz: f64,
    },
    /// Levant's robust exact differentiator (super-twisting family), first order, applied to
    /// the tracking error `e = qd - q` (`crate::control::VelocityEstimator`).
    Levant {
        /// Bound on the second derivative of the differentiated signal `e`, rad/s^2.
        lipschitz_radps2: f64,
    },
}

/// Gains of the standard ST-SMC (paper eq. 10). `k1`, `k2` multiply `M(q)`, so they are
/// accelerations (MODEL.md's pitfalls).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StSmcGains {
    /// `k1` of eq. 10, on `|s|^(1/2) sign(s)`, rad^(1/2) s^(-3/2).
    pub k1: f64,
    /// `k2` of eq. 10, on the integral of `sign(s)`, rad/s^3.
    pub k2: f64,
}

/// Gains of the feedforward laws (paper eq. 12-13, Table II).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FfStSmcGains {
    /// `K1` on `s`, N m s/rad.
    pub k1: f64,
    /// `K2` on `|s|^(1/2) sign(s)`, N m (s/rad)^(1/2).
    pub k2: f64,
    /// `K3`: `w_dot = K3 sign(s)`, N m/s.
    pub k3: f64,
}

/// Which parameters the adaptive law estimates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AdaptMode {
    /// Only `m_tp` (the paper's choice); the others stay at their nominal values.
    MTp,
    /// All of `[I_arm, m_tp, m_req]`, each with its own gain.
    All,
}

/// The adaptive law (paper eq. 15-16).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AffStSmcConfig {
    /// Feedback gains, as for FF-ST-SMC.
    pub gains: FfStSmcGains,
    /// Which parameters adapt.
    pub adapt: AdaptMode,
    /// Adaptation gains `Xi` for `[I_arm, m_tp, m_req]` (only `m_tp`'s is used in `m-tp` mode).
    pub xi: [f64; 3],
    /// Initial estimate of `m_tp`, kg; `None` (the default) starts from the nominal model's
    /// `m_tp`, the prior FF-ST-SMC uses too. The paper starts from 0 (`Some(0.0)`), a study
    /// variant: it costs a transient of several seconds at 2.5 G (docs/CONTROL_STUDY.md).
    pub m_tp_initial_kg: Option<f64>,
    /// Lower bounds of the estimates `[I_arm, m_tp, m_req]` (projection).
    pub theta_min: [f64; 3],
    /// Upper bounds of the estimates `[I_arm, m_tp, m_req]` (projection).
    pub theta_max: [f64; 3],
    /// Leakage (sigma-modification) rate towards the nominal values, 1/s; 0 disables it.
    pub leakage_per_s: f64,
}

/// Gains and options of the three control laws.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlConfig {
    /// `lambda` of the sliding surface `s = e_dot + lambda e`, 1/s; shared by all three laws.
    pub lambda_per_s: f64,
    /// The velocity estimate shared by all three laws.
    pub velocity: VelocityEstimatorConfig,
    /// Standard ST-SMC.
    pub st_smc: StSmcGains,
    /// FF-ST-SMC.
    pub ff_st_smc: FfStSmcGains,
    /// AFF-ST-SMC.
    pub aff_st_smc: AffStSmcConfig,
    /// Largest integration step of the laws' integral states (the super-twisting `w`, ST-SMC's
    /// `k2 int sign(s)`, the AFF-ST-SMC estimate), in control periods (at least 1). After a
    /// gap of `n` periods (the controller stalled, samples were lost) the states advance by
    /// `min(n, this) * period`; the velocity estimate always divides by the real elapsed time.
    /// The default, 1, keeps the discrete law's forward-Euler step at one period whatever the
    /// gap: a gap's error comes from the torque held while the controller was away, not from a
    /// perturbation or a parameter error, and integrating the post-gap `s` over the whole gap
    /// winds the states up (docs/CONTROL_STUDY.md, "After a controller stall"). Without gaps
    /// the value changes nothing.
    pub max_integration_step_periods: u32,
    /// Prediction horizon of the transport-delay compensation, in periods (0 to 2; 0, the
    /// default, leaves every law as the paper writes it). Above 0 the law is evaluated for
    /// the state this far ahead, predicted from the measurement, the velocity estimate and the
    /// nominal model under the torque commanded the cycle before (the one acting meanwhile),
    /// and for the reference at that instant. For drives that apply a torque periods after it
    /// was computed (EtherCAT CST at SYNC0, docs/ETHERCAT.md). The best horizon is shorter
    /// than the delay (the velocity estimate lags): docs/CONTROL_STUDY.md, "Compensating the
    /// transport delay".
    pub delay_compensation_periods: f64,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            lambda_per_s: 360.0,
            // The study's choice (docs/CONTROL_STUDY.md): differentiate the error, so the
            // backward difference's half-period lag of the reference cancels.
            velocity: VelocityEstimatorConfig::ErrorDifference,
            st_smc: StSmcGains::default(),
            ff_st_smc: FfStSmcGains::default(),
            aff_st_smc: AffStSmcConfig::default(),
            max_integration_step_periods: 1,
            delay_compensation_periods: 0.0,
        }
    }
}

impl Default for StSmcGains {
    /// The fair-baseline rule of docs/CONTROL_STUDY.md, "equal feedback": the standard
    /// ST-SMC gets the same super-twisting gains *in torque units* as FF-/AFF-ST-SMC (Table
    /// II's `K2 = 1.5`, `K3 = 2`) at the start point of the path, where the nominal mass
    /// matrix has the mean diagonal `m = 0.0191 kg m^2`: `k1 = K2 / m = 78.6`,
    /// `k2 = K3 / m = 104.7` (eq. 10 multiplies them by `M(q)`). Table II's printed "K2 =
    /// 0.05, K3 = 1.5" are not usable in SI units (RMSE_T > 100 mm in simulation). The
    /// alternative rule from super-twisting theory (`k1 = 1.5 sqrt(L)`, `k2 = 1.1 L`, `L` the
    /// bound of the perturbation's rate, [`crate::control::rule_gains`]) gives about
    /// `k1 = 99`, `k2 = 4834` at 10 G and makes ST-SMC the best of the three in this
    /// rigid, delay-free simulation; the study reports both.
    fn default() -> Self {
        Self {
            k1: 78.6,
            k2: 104.7,
        }
    }
}

impl Default for FfStSmcGains {
    /// The paper's Table II in SI units.
    fn default() -> Self {
        Self {
            k1: 0.25,
            k2: 1.5,
            k3: 2.0,
        }
    }
}

impl Default for AffStSmcConfig {
    /// Table II's feedback gains, adapting `m_tp` only (the paper's law), starting from the
    /// nominal `m_tp` (the prior FF-ST-SMC has; the paper's start from 0 is a study variant
    /// that costs a 4-6 s transient at 2.5 G and doubles the whole-run RMSE_T), with
    /// `Xi(m_tp) = 0.3` kg s/(N m rad) instead of Table II's 0.1 (docs/CONTROL_STUDY.md):
    /// 0.1 is too slow (payload step: 0.38 of the 0.44 kg reached after 5 s); above 0.3 the
    /// estimate no longer settles at 10 G (it keeps wandering by more than 5 %, while the
    /// tracking improves by at most 0.007 mm), and from 0 the 10 G run faults at Xi = 1, a
    /// factor 3 above. Bounds keep the estimates physical.
    fn default() -> Self {
        Self {
            gains: FfStSmcGains::default(),
            adapt: AdaptMode::MTp,
            xi: [0.0, 0.3, 0.0],
            m_tp_initial_kg: None,
            theta_min: [0.0, 0.0, 0.0],
            theta_max: [0.1, 2.0, 0.2],
            leakage_per_s: 0.0,
        }
    }
}

impl ControlConfig {
    /// Checks `[control]`; the message names the key.
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        finite_pos("control.lambda_per_s", self.lambda_per_s)?;
        match self.velocity {
            VelocityEstimatorConfig::Filtered { cutoff_hz } => {
                finite_pos("control.velocity.cutoff_hz", cutoff_hz)?
            }
            VelocityEstimatorConfig::Levant { lipschitz_radps2 } => {
                finite_pos("control.velocity.lipschitz_radps2", lipschitz_radps2)?
            }
            _ => {}
        }
        if !(1..=MAX_INTEGRATION_STEP_PERIODS).contains(&self.max_integration_step_periods) {
            return bad(format!(
                "control.max_integration_step_periods must be 1 to \
                 {MAX_INTEGRATION_STEP_PERIODS} periods, got {}",
                self.max_integration_step_periods
            ));
        }
        if !(0.0..=MAX_DELAY_COMPENSATION_PERIODS).contains(&self.delay_compensation_periods) {
            return bad(format!(
                "control.delay_compensation_periods must be 0 to \
                 {MAX_DELAY_COMPENSATION_PERIODS} periods, got {}",
                self.delay_compensation_periods
            ));
        }
        finite_nonneg("control.st_smc.k1", self.st_smc.k1)?;
        finite_nonneg("control.st_smc.k2", self.st_smc.k2)?;
        for (name, g) in [
            ("control.ff_st_smc", self.ff_st_smc),
            ("control.aff_st_smc.gains", self.aff_st_smc.gains),
        ] {
            finite_nonneg(&format!("{name}.k1"), g.k1)?;
            finite_nonneg(&format!("{name}.k2"), g.k2)?;
            finite_nonneg(&format!("{name}.k3"), g.k3)?;
        }
        let aff = &self.aff_st_smc;
        for i in 0..3 {
            finite_nonneg(&format!("control.aff_st_smc.xi[{i}]"), aff.xi[i])?;
            if !(aff.theta_min[i].is_finite()
                && aff.theta_max[i].is_finite()
                && aff.theta_min[i] <= aff.theta_max[i])
            {
                return bad(format!(
                    "control.aff_st_smc.theta_min[{i}] must be finite and <= theta_max[{i}]"
                ));
            }
        }
        if aff.m_tp_initial_kg.is_some_and(|m| !m.is_finite()) {
            return bad("control.aff_st_smc.m_tp_initial_kg must be finite".into());
        }
        finite_nonneg("control.aff_st_smc.leakage_per_s", aff.leakage_per_s)?;
        Ok(())
    }
}
