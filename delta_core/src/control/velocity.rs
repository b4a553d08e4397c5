//! Joint-velocity estimation from the measured (quantised, possibly noisy) angle.
//!
//! The same estimate feeds all three control laws (MODEL.md, "Known pitfalls": at 10 G the
//! velocity estimate matters more than anything else). The laws need the error rate
//! `e_dot = qd_dot - q_dot`; every estimator here returns `q_dot_hat`, and the laws form
//! `e_dot = qd_dot(t_k) - q_dot_hat`.
//!
//! - [`VelocityEstimatorConfig::BackwardDifference`]: `q_dot_hat = (q_k - q_{k-1}) / dt`. It
//!   is the velocity at `t_k - dt/2`, so compared with `qd_dot(t_k)` it lags by half a period.
//! - [`VelocityEstimatorConfig::ErrorDifference`]: differentiate the error instead,
//!   `e_dot_hat = (e_k - e_{k-1}) / dt`, `q_dot_hat = qd_dot(t_k) - e_dot_hat`. The
//!   reference's own half-period lag cancels; what is left is the lag of the (small) error.
//! - [`VelocityEstimatorConfig::Filtered`]: the error difference through a first-order
//!   low-pass (`alpha = dt / (dt + 1 / (2 pi f_c))`), then `q_dot_hat = qd_dot - e_dot_hat`.
//! - [`VelocityEstimatorConfig::Levant`]: Levant's first-order robust exact differentiator
//!   (Levant 1998/2003) applied to the error `e`, discretised with explicit Euler:
//!   `v = -1.5 L^(1/2) |z0 - e|^(1/2) sign(z0 - e) + z1`, `z0 += dt v`,
//!   `z1 += -1.1 L sign(z0 - e) dt`; `e_dot_hat = v` (evaluated before the update).
//!
//! The filtered and Levant estimators work on the error, not on `q`, because the error's
//! second derivative (the Lipschitz constant the differentiator needs) is orders of magnitude
//! smaller than `q`'s along a 10 G reference, and the reference's derivative is known exactly.

use nalgebra::Vector3;

use crate::config::VelocityEstimatorConfig;

/// Levant's differentiator gain on `|z0 - f|^(1/2)` (standard value 1.5).
const LEVANT_LAMBDA1: f64 = 1.5;
/// Levant's differentiator gain on `sign(z0 - f)` (standard value 1.1).
const LEVANT_LAMBDA0: f64 = 1.1;

/// `sign(x)` with `sign(0) = 0`.
pub(crate) fn sign(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// `|x|^(1/2) sign(x)`, component-wise.
pub(crate) fn sqrt_sign(v: &Vector3<f64>) -> Vector3<f64> {
    v.map(|x| x.abs().sqrt() * sign(x))
}

/// `sign(x)`, component-wise.
pub(crate) fn sign_v(v: &Vector3<f64>) -> Vector3<f64> {
    v.map(sign)
}

/// The state of the configured velocity estimator, per joint. Allocation-free.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VelocityEstimator {
    cfg: VelocityEstimatorConfig,
    initialised: bool,
    q_prev_rad: Vector3<f64>,
    e_prev_rad: Vector3<f64>,
    /// Filter state (filtered error rate) or Levant's `z1`, rad/s.
    rate_radps: Vector3<f64>,
    /// Levant's `z0`, rad.
    z0_rad: Vector3<f64>,
}

impl VelocityEstimator {
    /// A fresh estimator; the first update returns the reference's velocity (zero error rate),
    /// or zero for the backward difference.
    pub fn new(cfg: &VelocityEstimatorConfig) -> Self {
        Self {
            cfg: *cfg,
            initialised: false,
            q_prev_rad: Vector3::zeros(),
            e_prev_rad: Vector3::zeros(),
            rate_radps: Vector3::zeros(),
            z0_rad: Vector3::zeros(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &VelocityEstimatorConfig {
        &self.cfg
    }

    /// One sample: the measured angle `q_meas_rad`, the reference `qd_rad`, `qd_dot_radps` at
    /// the same instant, and the time `dt_s > 0` since the previous sample. Returns
    /// `q_dot_hat`, rad/s.
    pub fn update(
        &mut self,
        q_meas_rad: &Vector3<f64>,
        qd_rad: &Vector3<f64>,
        qd_dot_radps: &Vector3<f64>,
        dt_s: f64,
    ) -> Vector3<f64> {
        let e = qd_rad - q_meas_rad;
        if !self.initialised {
            self.initialised = true;
            self.q_prev_rad = *q_meas_rad;
            self.e_prev_rad = e;
            self.rate_radps = Vector3::zeros();
            self.z0_rad = e;
            return match self.cfg {
                VelocityEstimatorConfig::BackwardDifference => Vector3::zeros(),
                _ => *qd_dot_radps,
            };
        }
        let out = match self.cfg {
            VelocityEstimatorConfig::BackwardDifference => (q_meas_rad - self.q_prev_rad) / dt_s,
            VelocityEstimatorConfig::ErrorDifference => qd_dot_radps - (e - self.e_prev_rad) / dt_s,
            VelocityEstimatorConfig::Filtered { cutoff_hz } => {
                let raw = (e - self.e_prev_rad) / dt_s;
                let tau_s = 1.0 / (2.0 * std::f64::consts::PI * cutoff_hz);
                let alpha = dt_s / (dt_s + tau_s);
                self.rate_radps += alpha * (raw - self.rate_radps);
                qd_dot_radps - self.rate_radps
            }
            VelocityEstimatorConfig::Levant { lipschitz_radps2 } => {
                let l = lipschitz_radps2;
                let d = self.z0_rad - e;
                let v = -LEVANT_LAMBDA1 * l.sqrt() * sqrt_sign(&d) + self.rate_radps;
                self.z0_rad += dt_s * v;
                self.rate_radps -= LEVANT_LAMBDA0 * l * dt_s * sign_v(&d);
                qd_dot_radps - v
            }
        };
        self.q_prev_rad = *q_meas_rad;
        self.e_prev_rad = e;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Tracks `q = A sin(w t)` with the reference `qd = 0` (so `e = -q`), returns the worst
    /// error after a settling time.
    fn worst_error_on_sine(cfg: VelocityEstimatorConfig, with_ref: bool) -> f64 {
        let mut sut = VelocityEstimator::new(&cfg);
        let (a, w, dt) = (0.5, 2.0 * std::f64::consts::PI * 2.0, 1e-3);
        let mut worst: f64 = 0.0;
        for k in 0..3000 {
            let t = k as f64 * dt;
            let q = Vector3::repeat(a * (w * t).sin());
            let q_dot = a * w * (w * t).cos();
            // With the reference: qd = q + small offset sine, so e is small and slow.
            let (qd, qd_dot) = if with_ref {
                let off = 1e-3 * (3.0 * t).sin();
                (
                    q + Vector3::repeat(off),
                    Vector3::repeat(q_dot + 3e-3 * (3.0 * t).cos()),
                )
            } else {
                (Vector3::zeros(), Vector3::zeros())
            };
            let est = sut.update(&q, &qd, &qd_dot, dt);
            if t > 0.5 {
                worst = worst.max((est.x - q_dot).abs());
            }
        }
        worst
    }

    #[test]
    fn when_backward_difference_on_a_sine_expect_half_period_lag_error() {
        let worst = worst_error_on_sine(VelocityEstimatorConfig::BackwardDifference, false);
        // a w^2 dt / 2 = 0.5 * 157.9 * 1e-3 / 2 ~ 0.039 rad/s.
        assert!(worst < 0.05 && worst > 0.02, "{worst}");
    }

    #[test]
    fn when_error_difference_with_known_reference_expect_small_error() {
        let worst = worst_error_on_sine(VelocityEstimatorConfig::ErrorDifference, true);
        assert!(worst < 1e-4, "{worst}");
    }

    #[test]
    fn when_filtered_expect_bounded_error() {
        let cfg = VelocityEstimatorConfig::Filtered { cutoff_hz: 100.0 };
        let worst = worst_error_on_sine(cfg, true);
        assert!(worst < 1e-3, "{worst}");
    }

    #[test]
    fn when_levant_on_a_sine_expect_the_derivative() {
        let cfg = VelocityEstimatorConfig::Levant {
            lipschitz_radps2: 100.0,
        };
        // Without a reference the differentiator sees the full sine (|q''| <= 79 rad/s^2).
        let worst = worst_error_on_sine(cfg, false);
        assert!(worst < 0.5, "{worst}");
    }

    #[test]
    fn when_first_sample_expect_reference_velocity() {
        let mut sut = VelocityEstimator::new(&VelocityEstimatorConfig::ErrorDifference);
        let v = Vector3::new(1.0, 2.0, 3.0);
        assert_eq!(
            sut.update(&Vector3::zeros(), &Vector3::zeros(), &v, 1e-3),
            v
        );
    }
}
