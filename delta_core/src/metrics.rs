//! Tracking metrics of the paper (eq. 24-25), shared by the in-process simulation, the
//! supervisor's summary and the recorder's report, so that all three agree to the bit.

use nalgebra::Vector3;

/// Accumulates squared tracking errors; RMSE_T in mm (eq. 24) and RMSE_J in degrees (eq. 25).
///
/// Both are the root of the mean, over samples, of the squared Euclidean norm of the error
/// vector (`e_x^2 + e_y^2 + e_z^2`, and `e_q1^2 + e_q2^2 + e_q3^2`), as the paper defines them.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct TrackingMetrics {
    samples: u64,
    sum_sq_x_m2: f64,
    sum_sq_q_rad2: f64,
}

impl TrackingMetrics {
    /// An empty accumulator.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one sample: Cartesian error `xd - FK(q_meas)` (m) and joint error `qd - q_meas`
    /// (rad).
    pub fn add(&mut self, e_x_m: &Vector3<f64>, e_q_rad: &Vector3<f64>) {
        self.samples += 1;
        self.sum_sq_x_m2 += e_x_m.norm_squared();
        self.sum_sq_q_rad2 += e_q_rad.norm_squared();
    }

    /// Adds one sample given as plain arrays (as they arrive over IPC or from a log).
    pub fn add_arrays(&mut self, e_x_m: &[f64; 3], e_q_rad: &[f64; 3]) {
        self.add(&Vector3::from(*e_x_m), &Vector3::from(*e_q_rad));
    }

    /// Number of samples.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// RMSE_T (eq. 24), mm; `None` before the first sample.
    pub fn rmse_t_mm(&self) -> Option<f64> {
        (self.samples > 0).then(|| (self.sum_sq_x_m2 / self.samples as f64).sqrt() * 1e3)
    }

    /// RMSE_J (eq. 25), degrees; `None` before the first sample.
    pub fn rmse_j_deg(&self) -> Option<f64> {
        (self.samples > 0).then(|| {
            (self.sum_sq_q_rad2 / self.samples as f64)
                .sqrt()
                .to_degrees()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_empty_expect_none() {
        assert_eq!(TrackingMetrics::new().rmse_t_mm(), None);
    }

    #[test]
    fn rmse_uses_the_norm_of_the_error_vector() {
        let mut sut = TrackingMetrics::new();
        sut.add(
            &Vector3::new(3e-3, 4e-3, 0.0),
            &Vector3::new(0.0, 0.0, 1.0f64.to_radians()),
        );
        sut.add(
            &Vector3::new(0.0, 0.0, 5e-3),
            &Vector3::new(1.0f64.to_radians(), 0.0, 0.0),
        );
        assert!((sut.rmse_t_mm().unwrap() - 5.0).abs() < 1e-12);
        assert!((sut.rmse_j_deg().unwrap() - 1.0).abs() < 1e-12);
        assert_eq!(sut.samples(), 2);
    }
}
