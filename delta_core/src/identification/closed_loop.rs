//! The excitation run in process: the simulated plant tracking a [`FourierExcitation`] with
//! one of the laws, logged as the fit takes it ([`IdentSample`]). Offline evidence and
//! benches; the stack runs the same motion through its processes (`supervisor identify`).
//!
//! Per cycle `k` (the order of [`crate::sim`]): `y = plant.measure()`, the excitation's
//! reference at `t = k period`, the shared velocity estimate, the law on the nominal model of
//! `[robot]` (as `ControllerCore`), the torque clamped to `safety.torque_limit_nm` (the gate),
//! `plant.step`; the sample is `(t, y, the torque the plant applied)`. The plant starts at
//! rest at the excitation's centre (the end of a settled approach).

use nalgebra::Vector3;

use crate::config::{ControllerKind, StackConfig};
use crate::control::{ControlError, ControlLaw, LawInput, VelocityEstimator};
use crate::dynamics::DeltaModel;
use crate::plant::Plant;
use crate::sim::SimError;

use super::excitation::FourierExcitation;
use super::fit::IdentSample;

/// A simulated excitation run.
#[derive(Debug, Clone, PartialEq)]
pub struct ExcitationRun {
    /// One sample per control period, as the fit takes them.
    pub samples: Vec<IdentSample>,
    /// Cycles in which the torque was clamped at `safety.torque_limit_nm`.
    pub clamped_cycles: u64,
    /// Largest applied torque on any joint, N m.
    pub max_abs_torque_nm: f64,
    /// RMS of the joint tracking error over the run, rad.
    pub tracking_rms_rad: f64,
}

/// Runs `exc` on the plant of `cfg` (its `[plant]` mismatch, noise and encoder) with the law
/// `kind` and `cfg`'s gains; `[plant]`'s start pose is replaced by the excitation's centre.
pub fn run_excitation_in_process(
    cfg: &StackConfig,
    exc: &FourierExcitation,
    kind: ControllerKind,
) -> Result<ExcitationRun, SimError> {
    let mut plant_cfg = cfg.clone();
    plant_cfg.plant.initial_q_rad = Some(exc.start_q_rad().into());
    plant_cfg.plant.initial_offset_m = [0.0; 3];
    let mut plant = Plant::new(&plant_cfg).map_err(SimError::PlantSetup)?;
    let model = DeltaModel::new(&cfg.robot);
    let mut law = ControlLaw::new(kind, &cfg.control, &model.theta);
    let mut estimator = VelocityEstimator::new(&cfg.control.velocity);
    let period_s = cfg.period_s();
    let lambda = cfg.control.lambda_per_s;
    let limit = cfg.safety.torque_limit_nm;
    let cycles = (exc.duration_s() / period_s).round() as u64;
    let mut samples = Vec::with_capacity(cycles as usize);
    let (mut clamped_cycles, mut max_abs, mut sq) = (0, 0.0f64, 0.0);
    for k in 0..cycles {
        let t_s = k as f64 * period_s;
        let y = plant.measure();
        let reference = exc.joint(t_s).map_err(|e| SimError::Control {
            cycle: k,
            source: ControlError::Trajectory(e),
        })?;
        let qdot = estimator.update(&y, &reference.q_rad, &reference.qd_radps, period_s);
        let e_rad = reference.q_rad - y;
        let e_dot_radps = reference.qd_radps - qdot;
        let input = LawInput {
            q_meas_rad: y,
            reference,
            e_rad,
            e_dot_radps,
            s_radps: e_dot_radps + lambda * e_rad,
            lambda_per_s: lambda,
            dt_s: period_s,
            adapt: true,
        };
        let out = law
            .step(&model, &input)
            .map_err(|source| SimError::Control { cycle: k, source })?;
        let tau: Vector3<f64> = out.tau_nm.map(|v| v.clamp(-limit, limit));
        clamped_cycles += u64::from(tau != out.tau_nm);
        plant
            .step(&tau)
            .map_err(|source| SimError::Plant { cycle: k, source })?;
        let applied = plant.applied_torque_nm();
        max_abs = max_abs.max(applied.amax());
        sq += e_rad.norm_squared();
        samples.push(IdentSample {
            t_s,
            q_rad: y,
            tau_nm: applied,
        });
    }
    Ok(ExcitationRun {
        samples,
        clamped_cycles,
        max_abs_torque_nm: max_abs,
        tracking_rms_rad: (sq / (3 * cycles.max(1)) as f64).sqrt(),
    })
}
