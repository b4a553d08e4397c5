//! `[plant]`: the simulated robot.

use serde::{Deserialize, Serialize};

use super::{ConfigError, NS_PER_S, Unit, duration_ns, finite_nonneg, finite_pos, validated_ns};

/// Most periods `plant.watchdog_periods` may be.
pub const MAX_WATCHDOG_PERIODS: u64 = 10_000;
/// Longest time `plant.watchdog_periods` may be, ns (10 s: a robot held on its last torque
/// for longer is not watched).
pub const MAX_WATCHDOG_NS: u64 = 10 * NS_PER_S;

/// How the simulated robot differs from the controller's nominal model (MODEL.md, "The plant
/// is not the nominal model"), and how it is integrated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantConfig {
    /// Payload on the plate unknown to the nominal model, kg.
    pub payload_kg: f64,
    /// Factor on the nominal `I_arm`.
    pub i_arm_scale: f64,
    /// Factor on the nominal `m_req`.
    pub m_req_scale: f64,
    /// Viscous friction at each actuator, N m s/rad.
    pub viscous_friction_nms_per_rad: f64,
    /// Coulomb friction at each actuator, N m.
    pub coulomb_friction_nm: f64,
    /// Encoder resolution, bits per turn; 0 means no quantisation.
    pub encoder_bits: u32,
    /// Standard deviation of white measurement noise on the angles, rad; 0 disables it.
    pub noise_std_rad: f64,
    /// Seed of the noise generator (runs are deterministic for a given seed).
    pub noise_seed: u64,
    /// RK4 substeps per control period.
    pub substeps: u32,
    /// Actuator torque saturation, N m.
    pub actuator_limit_nm: f64,
    /// Initial Cartesian offset of the plate from the trajectory's start point, m (with
    /// `initial_q_rad` unset).
    pub initial_offset_m: [f64; 3],
    /// Where the simulated robot (and `virtual_drive`'s robot, unless its
    /// `--start-pose` says otherwise) starts, at rest: joint angles, rad. `None` (the
    /// default): the trajectory's start point plus `initial_offset_m`.
    pub initial_q_rad: Option<[f64; 3]>,
    /// No fresh gated torque for this many periods: the plant's watchdog turns torque off.
    /// Must exceed `safety.max_consecutive_misses`, so that the supervisor (which can stop
    /// gracefully) reacts first; the watchdog is the last line when the supervisor is gone.
    /// At most [`MAX_WATCHDOG_PERIODS`] and [`MAX_WATCHDOG_NS`].
    pub watchdog_periods: u32,
    /// Lower mechanical stop of every rear arm, rad (q positive upward). The default, -0.96
    /// rad (-55 deg), is 20 deg below the lowest angle of the nominal and 10 G references
    /// (-34.6 deg); with every joint in `[q_min_rad, q_max_rad]` the plate is far from both
    /// singularities (cond(M) <= 2.7 over the whole box), so a robot that falls with torque
    /// off comes to rest on the stops instead of reaching a singular configuration.
    pub q_min_rad: f64,
    /// Upper mechanical stop of every rear arm, rad. The default, 0.61 rad (35 deg), is 34 deg
    /// above the highest reference angle (1.1 deg).
    pub q_max_rad: f64,
    /// Stiffness of the stops, N m/rad: beyond a stop by `p` rad the joint feels
    /// `-stop_stiffness p - stop_damping q_dot`, and never a pull (the stop only pushes). The
    /// default, 1e4 N m/rad, lets gravity press a joint about 1e-4 rad into its stop and keeps
    /// the contact frequency (about 1 kHz with the arm inertia) well inside the RK4 substep's
    /// accuracy; 0 disables the stops.
    pub stop_stiffness_nm_per_rad: f64,
    /// Damping of the stops while in contact, N m s/rad (default 10: about 0.25 to 0.5 of
    /// critical damping with the arm inertia, so an impact does not bounce forever).
    pub stop_damping_nms_per_rad: f64,
}

impl Default for PlantConfig {
    /// The default mismatch of the model issue.
    fn default() -> Self {
        Self {
            payload_kg: 0.05,
            i_arm_scale: 1.10,
            m_req_scale: 1.10,
            viscous_friction_nms_per_rad: 0.02,
            coulomb_friction_nm: 0.05,
            encoder_bits: 17,
            noise_std_rad: 0.0,
            noise_seed: 1,
            substeps: 10,
            actuator_limit_nm: 23.0,
            initial_offset_m: [0.0, 0.0, 0.0],
            initial_q_rad: None,
            watchdog_periods: 30,
            q_min_rad: -0.96,
            q_max_rad: 0.61,
            stop_stiffness_nm_per_rad: 1e4,
            stop_damping_nms_per_rad: 10.0,
        }
    }
}

impl PlantConfig {
    /// Checks `[plant]` with the control period `period_ns` (`run.period_ns`, the unit of
    /// `watchdog_periods`); the message names the key. The bounds of `watchdog_periods` by
    /// `safety.max_consecutive_misses` and of `safety.torque_limit_nm` by
    /// `actuator_limit_nm` are cross-section checks ([`super::StackConfig::validate`]).
    pub(super) fn validate(&self, period_ns: u64) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        finite_nonneg("plant.payload_kg", self.payload_kg)?;
        finite_pos("plant.i_arm_scale", self.i_arm_scale)?;
        finite_pos("plant.m_req_scale", self.m_req_scale)?;
        finite_nonneg(
            "plant.viscous_friction_nms_per_rad",
            self.viscous_friction_nms_per_rad,
        )?;
        finite_nonneg("plant.coulomb_friction_nm", self.coulomb_friction_nm)?;
        if self.encoder_bits > 32 {
            return bad(format!(
                "plant.encoder_bits must be 0 (off) to 32, got {}",
                self.encoder_bits
            ));
        }
        finite_nonneg("plant.noise_std_rad", self.noise_std_rad)?;
        if !(1..=1000).contains(&self.substeps) {
            return bad(format!(
                "plant.substeps must be 1 to 1000, got {}",
                self.substeps
            ));
        }
        finite_pos("plant.actuator_limit_nm", self.actuator_limit_nm)?;
        if self.initial_offset_m.iter().any(|v| !v.is_finite()) {
            return bad("plant.initial_offset_m must be finite".into());
        }
        if let Some(q) = self.initial_q_rad {
            if q.iter().any(|v| !v.is_finite()) {
                return bad(format!(
                    "plant.initial_q_rad must be three finite joint angles (rad), got {q:?}"
                ));
            }
            if self.initial_offset_m != [0.0; 3] {
                return bad(
                    "plant.initial_q_rad and plant.initial_offset_m both set the start: give \
                     one"
                    .into(),
                );
            }
        }
        let watchdog_ns = duration_ns(
            "plant.watchdog_periods",
            u64::from(self.watchdog_periods),
            Unit::Periods { period_ns },
            1,
            MAX_WATCHDOG_PERIODS,
        )?;
        if watchdog_ns > MAX_WATCHDOG_NS {
            return bad(format!(
                "plant.watchdog_periods ({}) of run.period_ns ({period_ns} ns) must be at most \
                 {} s",
                self.watchdog_periods,
                MAX_WATCHDOG_NS / NS_PER_S
            ));
        }
        if !(self.q_min_rad.is_finite()
            && self.q_max_rad.is_finite()
            && self.q_min_rad < self.q_max_rad)
        {
            return bad(format!(
                "plant.q_min_rad ({}) must be finite and below plant.q_max_rad ({})",
                self.q_min_rad, self.q_max_rad
            ));
        }
        finite_nonneg(
            "plant.stop_stiffness_nm_per_rad",
            self.stop_stiffness_nm_per_rad,
        )?;
        finite_nonneg(
            "plant.stop_damping_nms_per_rad",
            self.stop_damping_nms_per_rad,
        )?;
        Ok(())
    }

    /// The watchdog's limit, ns: `watchdog_periods` periods of `period_ns` (exact for a
    /// validated configuration).
    pub fn watchdog_ns(&self, period_ns: u64) -> u64 {
        validated_ns(u64::from(self.watchdog_periods), period_ns)
    }
}
