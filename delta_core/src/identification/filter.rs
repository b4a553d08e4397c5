//! Zero-phase low-pass filtering and numerical differentiation of measured joint angles
//! (offline: it allocates).
//!
//! - [`Butterworth`]: a digital Butterworth low-pass of even order as a cascade of
//!   second-order sections, designed as `scipy.signal.butter(N, fc, fs=fs, output='sos')`
//!   does: the analog prototype's conjugate pole pairs (`Q_k = 1 / (2 sin((2k - 1) pi /
//!   (2N)))`), the bilinear transform with the cut-off prewarped
//!   (`K = tan(pi fc / fs)`), each section normalised to unit DC gain. Its magnitude at `fc`
//!   is `1 / sqrt(2)` exactly.
//! - [`Butterworth::filtfilt`]: the forward-backward filter of `scipy.signal.sosfiltfilt`
//!   (`padtype='odd'`, its default `padlen = 3 (2 n_sections + 1)`): odd extension at both
//!   ends, each pass started from the steady state of its first input (`sosfilt_zi`), so a
//!   signal at rest at its ends has no start transient. Zero phase, magnitude `|H|^2`
//!   (one half at `fc`). Checked against scipy's values in the tests.
//! - [`central_differences`]: `qd_k = (q_{k+1} - q_{k-1}) / 2h`,
//!   `qdd_k = (q_{k+1} - 2 q_k + q_{k-1}) / h^2` (second-order one-sided formulas at the two
//!   ends); exact in phase, magnitude error `(w h)^2 / 6`, `1.3e-4` at 10 Hz and 1 kHz.
//!
//! Why filter before differentiating (Gautier 1997, "Dynamic identification of robots with
//! power model"; Swevers et al. 1997): a 17-bit encoder's quantum is 4.8e-5 rad; twice
//! differentiated at 1 kHz that is +-96 rad/s^2 of noise, against accelerations of a few
//! rad/s^2 in the excitation. The zero-phase filter removes the noise above the cut-off
//! without shifting the signal in time, which would bias the inertial parameters.
//!
//! Why not a crate: `sci-rs` (0.4) has `sosfiltfilt_dyn` but brings a second `nalgebra`
//! (0.33), `ndarray`, `lstsq` and a Kalman crate for 100 lines, and panics on an empty
//! input; `butterworth` (0.1) filters in transfer-function form (ill-conditioned for
//! `fc / fs = 0.01` at order 4) with one maintainer release; `biquad` (0.6) has the section
//! but no way to set its state (needed for the steady-state start). The design and the
//! filter here are 80 lines, verified against scipy 1.17's numbers.

use thiserror::Error;

/// Highest Butterworth order offered (four sections).
pub const MAX_BUTTERWORTH_ORDER: usize = 8;

/// Why a filter cannot be designed or applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum FilterError {
    /// The order is not even, or not within 2 to [`MAX_BUTTERWORTH_ORDER`].
    #[error("Butterworth order must be even, 2 to {MAX_BUTTERWORTH_ORDER}, got {0}")]
    Order(usize),
    /// The cut-off is not within `(0, fs / 2)` (or a frequency is not finite).
    #[error("the cut-off must be finite, above 0 and below half the sampling rate")]
    Cutoff,
    /// The signal is not longer than the padding the forward-backward filter needs.
    #[error(
        "the signal has {samples} samples; the forward-backward filter needs more than {needed}"
    )]
    TooShort {
        /// Samples given.
        samples: usize,
        /// Samples needed (more than this).
        needed: usize,
    },
}

/// One second-order section in direct form II transposed: `y = b0 x + z0`,
/// `z0' = b1 x - a1 y + z1`, `z1' = b2 x - a2 y` (scipy's `lfilter` realisation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Section {
    /// Numerator `[b0, b1, b2]`.
    pub b: [f64; 3],
    /// Denominator `[a1, a2]` (`a0 = 1`).
    pub a: [f64; 2],
}

impl Section {
    /// The state of the section at rest with input (and output) `x` (unit DC gain):
    /// scipy's `lfilter_zi` times `x`.
    fn steady_state(&self, x: f64) -> [f64; 2] {
        let z1 = self.b[2] - self.a[1];
        [(self.b[1] - self.a[0] + z1) * x, z1 * x]
    }

    /// The complex response at normalised angular frequency `w` (rad/sample), as
    /// `(re, im)`.
    fn response(&self, w: f64) -> (f64, f64) {
        // H = (b0 + b1 e^-jw + b2 e^-2jw) / (1 + a1 e^-jw + a2 e^-2jw).
        let (s1, c1) = w.sin_cos();
        let (s2, c2) = (2.0 * w).sin_cos();
        let (nr, ni) = (
            self.b[0] + self.b[1] * c1 + self.b[2] * c2,
            -(self.b[1] * s1 + self.b[2] * s2),
        );
        let (dr, di) = (
            1.0 + self.a[0] * c1 + self.a[1] * c2,
            -(self.a[0] * s1 + self.a[1] * s2),
        );
        let d2 = dr * dr + di * di;
        ((nr * dr + ni * di) / d2, (ni * dr - nr * di) / d2)
    }
}

/// A digital Butterworth low-pass as second-order sections (see the module's doc).
#[derive(Debug, Clone, PartialEq)]
pub struct Butterworth {
    sections: Vec<Section>,
    cutoff_hz: f64,
    sample_rate_hz: f64,
}

impl Butterworth {
    /// The low-pass of `order` (even, 2 to [`MAX_BUTTERWORTH_ORDER`]) with its -3 dB point at
    /// `cutoff_hz`, for samples at `sample_rate_hz`.
    pub fn low_pass(
        order: usize,
        cutoff_hz: f64,
        sample_rate_hz: f64,
    ) -> Result<Self, FilterError> {
        if !(2..=MAX_BUTTERWORTH_ORDER).contains(&order) || !order.is_multiple_of(2) {
            return Err(FilterError::Order(order));
        }
        if !(cutoff_hz.is_finite()
            && sample_rate_hz.is_finite()
            && cutoff_hz > 0.0
            && cutoff_hz < 0.5 * sample_rate_hz)
        {
            return Err(FilterError::Cutoff);
        }
        let k = (std::f64::consts::PI * cutoff_hz / sample_rate_hz).tan();
        let k2 = k * k;
        let sections = (1..=order / 2)
            .map(|i| {
                let angle = (2 * i - 1) as f64 * std::f64::consts::PI / (2 * order) as f64;
                let q = 1.0 / (2.0 * angle.sin());
                let a0 = 1.0 + k / q + k2;
                Section {
                    b: [k2 / a0, 2.0 * k2 / a0, k2 / a0],
                    a: [2.0 * (k2 - 1.0) / a0, (1.0 - k / q + k2) / a0],
                }
            })
            .collect();
        Ok(Self {
            sections,
            cutoff_hz,
            sample_rate_hz,
        })
    }

    /// The sections, in the order they are applied.
    pub fn sections(&self) -> &[Section] {
        &self.sections
    }

    /// The cut-off (-3 dB of one pass, -6 dB forward-backward), Hz.
    pub fn cutoff_hz(&self) -> f64 {
        self.cutoff_hz
    }

    /// scipy's default padding of `sosfiltfilt`: `3 (2 n_sections + 1)` samples.
    pub fn default_padlen(&self) -> usize {
        3 * (2 * self.sections.len() + 1)
    }

    /// `|H(f)|` of one pass at `f_hz`.
    pub fn magnitude(&self, f_hz: f64) -> f64 {
        let w = 2.0 * std::f64::consts::PI * f_hz / self.sample_rate_hz;
        self.sections
            .iter()
            .map(|s| {
                let (re, im) = s.response(w);
                (re * re + im * im).sqrt()
            })
            .product()
    }

    /// One pass over `x` in place, each section started at rest at `x[0]`'s level.
    fn pass(&self, x: &mut [f64]) {
        let Some(&x0) = x.first() else { return };
        for s in &self.sections {
            // Every section has unit DC gain: its input at rest is x0 too.
            let mut z = s.steady_state(x0);
            for v in x.iter_mut() {
                let y = s.b[0] * *v + z[0];
                z[0] = s.b[1] * *v - s.a[0] * y + z[1];
                z[1] = s.b[2] * *v - s.a[1] * y;
                *v = y;
            }
        }
    }

    /// The zero-phase forward-backward filter of `x` with scipy's default padding
    /// (`sosfiltfilt(sos, x)`).
    pub fn filtfilt(&self, x: &[f64]) -> Result<Vec<f64>, FilterError> {
        self.filtfilt_with_padlen(x, self.default_padlen())
    }

    /// [`Butterworth::filtfilt`] with `padlen` samples of odd extension at each end
    /// (`sosfiltfilt(sos, x, padlen=padlen)`); `x` must be longer than `padlen`.
    pub fn filtfilt_with_padlen(&self, x: &[f64], padlen: usize) -> Result<Vec<f64>, FilterError> {
        let n = x.len();
        if n <= padlen || n < 2 {
            return Err(FilterError::TooShort {
                samples: n,
                needed: padlen.max(1),
            });
        }
        let (first, last) = (x[0], x[n - 1]);
        let mut ext = Vec::with_capacity(n + 2 * padlen);
        ext.extend((1..=padlen).rev().map(|i| 2.0 * first - x[i]));
        ext.extend_from_slice(x);
        ext.extend((1..=padlen).map(|i| 2.0 * last - x[n - 1 - i]));
        self.pass(&mut ext);
        ext.reverse();
        self.pass(&mut ext);
        ext.reverse();
        Ok(ext[padlen..padlen + n].to_vec())
    }
}

/// First and second derivatives of `x` sampled every `h_s` seconds by central differences
/// (second-order one-sided formulas at the ends). `x` needs at least 4 samples, `h_s > 0`
/// (else two empty vectors).
pub fn central_differences(x: &[f64], h_s: f64) -> (Vec<f64>, Vec<f64>) {
    let n = x.len();
    if n < 4 || !(h_s.is_finite() && h_s > 0.0) {
        return (Vec::new(), Vec::new());
    }
    let mut d1 = vec![0.0; n];
    let mut d2 = vec![0.0; n];
    for k in 1..n - 1 {
        d1[k] = (x[k + 1] - x[k - 1]) / (2.0 * h_s);
        d2[k] = (x[k + 1] - 2.0 * x[k] + x[k - 1]) / (h_s * h_s);
    }
    d1[0] = (-3.0 * x[0] + 4.0 * x[1] - x[2]) / (2.0 * h_s);
    d1[n - 1] = (3.0 * x[n - 1] - 4.0 * x[n - 2] + x[n - 3]) / (2.0 * h_s);
    d2[0] = (2.0 * x[0] - 5.0 * x[1] + 4.0 * x[2] - x[3]) / (h_s * h_s);
    d2[n - 1] = (2.0 * x[n - 1] - 5.0 * x[n - 2] + 4.0 * x[n - 3] - x[n - 4]) / (h_s * h_s);
    (d1, d2)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `scipy.signal.butter(4, 10.0, fs=1000.0, output='sos')` (scipy 1.17.1): the gain is in
    /// the first section there, so compare the product of the numerators' gains and the
    /// denominators.
    const SCIPY_SOS_4_10HZ: [[f64; 6]; 2] = [
        [
            8.984_861_463_970_648e-7,
            1.796_972_292_794_129_6e-6,
            8.984_861_463_970_648e-7,
            1.0,
            -1.886_609_582_621_506_4,
            0.890_339_736_284_024_2,
        ],
        [
            1.0,
            2.0,
            1.0,
            1.0,
            -1.949_215_958_025_841_7,
            0.953_069_895_327_890_9,
        ],
    ];

    /// The test signal of the scipy references: `sin(2 pi 3 k / 1000) + 0.5 sin(2 pi 80 k /
    /// 1000) + 0.002 k + 0.3`, `k = 0..300`.
    fn test_signal() -> Vec<f64> {
        (0..300)
            .map(|k| {
                let t = k as f64 / 1000.0;
                (2.0 * std::f64::consts::PI * 3.0 * t).sin()
                    + 0.5 * (2.0 * std::f64::consts::PI * 80.0 * t).sin()
                    + 0.002 * k as f64
                    + 0.3
            })
            .collect()
    }

    #[test]
    fn when_designed_expect_scipys_denominators_and_overall_gain() {
        let sut = Butterworth::low_pass(4, 10.0, 1000.0).unwrap();
        // The sections come in the other order in scipy (lowest Q first).
        let mut mine: Vec<[f64; 2]> = sut.sections().iter().map(|s| s.a).collect();
        mine.sort_by(|x, y| x[0].total_cmp(&y[0]));
        let mut theirs: Vec<[f64; 2]> = SCIPY_SOS_4_10HZ.iter().map(|r| [r[4], r[5]]).collect();
        theirs.sort_by(|x, y| x[0].total_cmp(&y[0]));
        for (m, t) in mine.iter().zip(&theirs) {
            assert!(
                (m[0] - t[0]).abs() < 1e-14 && (m[1] - t[1]).abs() < 1e-14,
                "{m:?} {t:?}"
            );
        }
        let gain: f64 = sut.sections().iter().map(|s| s.b[0]).product();
        let want = SCIPY_SOS_4_10HZ[0][0] * SCIPY_SOS_4_10HZ[1][0];
        assert!((gain / want - 1.0).abs() < 1e-12, "{gain} vs {want}");
    }

    #[test]
    fn when_evaluated_at_the_cutoff_expect_minus_3_db_and_unit_dc_gain() {
        for order in [2, 4, 6, 8] {
            let sut = Butterworth::low_pass(order, 10.0, 1000.0).unwrap();
            assert!(
                (sut.magnitude(10.0) - 0.5f64.sqrt()).abs() < 1e-12,
                "{order}"
            );
            assert!((sut.magnitude(0.0) - 1.0).abs() < 1e-12, "{order}");
            // Butterworth: |H|^2 = 1 / (1 + (tan(pi f / fs) / tan(pi fc / fs))^(2N)).
            let r = (std::f64::consts::PI * 0.04).tan() / (std::f64::consts::PI * 0.01).tan();
            let want = 1.0 / (1.0 + r.powi(2 * order as i32)).sqrt();
            assert!((sut.magnitude(40.0) - want).abs() < 1e-12, "{order}");
        }
    }

    #[test]
    fn when_filtered_forward_backward_expect_scipys_sosfiltfilt_values() {
        // scipy.signal.sosfiltfilt(butter(N, 10, fs=1000, output='sos'), x), scipy 1.17.1.
        let refs: [(usize, [(usize, f64); 8]); 2] = [
            (
                4,
                [
                    (0, 0.209_773_953_702_514_84),
                    (1, 0.234_221_788_237_195_72),
                    (7, 0.381_900_391_379_681_4),
                    (50, 1.229_728_976_165_995_3),
                    (149, 0.929_483_354_107_960_1),
                    (150, 0.913_548_889_308_534),
                    (298, -0.079_999_141_153_098_13),
                    (299, -0.079_838_441_029_387_38),
                ],
            ),
            (
                2,
                [
                    (0, 0.497_743_540_830_447_36),
                    (1, 0.502_887_154_191_780_6),
                    (7, 0.546_363_623_698_323_1),
                    (50, 1.175_664_190_476_933_4),
                    (149, 0.922_116_318_103_531_5),
                    (150, 0.906_399_174_645_559_5),
                    (298, 0.030_089_598_720_246_028),
                    (299, 0.030_846_207_101_605_84),
                ],
            ),
        ];
        let x = test_signal();
        for (order, values) in refs {
            let y = Butterworth::low_pass(order, 10.0, 1000.0)
                .unwrap()
                .filtfilt(&x)
                .unwrap();
            assert_eq!(y.len(), x.len());
            for (k, want) in values {
                assert!(
                    (y[k] - want).abs() < 1e-10,
                    "order {order}, y[{k}] = {} vs {want}",
                    y[k]
                );
            }
        }
    }

    #[test]
    fn when_the_signal_is_shorter_than_the_padding_expect_an_error() {
        let sut = Butterworth::low_pass(4, 10.0, 1000.0).unwrap();
        assert_eq!(
            sut.filtfilt(&[1.0; 15]),
            Err(FilterError::TooShort {
                samples: 15,
                needed: 15
            })
        );
        assert!(sut.filtfilt(&[1.0; 16]).is_ok());
        assert_eq!(
            sut.filtfilt(&[]),
            Err(FilterError::TooShort {
                samples: 0,
                needed: 15
            })
        );
    }

    #[test]
    fn when_order_or_cutoff_is_invalid_expect_an_error() {
        assert_eq!(
            Butterworth::low_pass(3, 10.0, 1000.0),
            Err(FilterError::Order(3))
        );
        assert_eq!(
            Butterworth::low_pass(10, 10.0, 1000.0),
            Err(FilterError::Order(10))
        );
        assert_eq!(
            Butterworth::low_pass(4, 500.0, 1000.0),
            Err(FilterError::Cutoff)
        );
        assert_eq!(
            Butterworth::low_pass(4, f64::NAN, 1000.0),
            Err(FilterError::Cutoff)
        );
    }

    #[test]
    fn when_differentiating_a_sine_expect_its_derivatives_within_the_stated_error() {
        let (h, w) = (1e-3, 2.0 * std::f64::consts::PI * 2.0);
        let x: Vec<f64> = (0..1000).map(|k| (w * k as f64 * h).sin()).collect();
        let (d1, d2) = central_differences(&x, h);
        for k in [0, 1, 500, 998, 999] {
            let t = k as f64 * h;
            assert!((d1[k] - w * (w * t).cos()).abs() < 1e-3 * w, "d1[{k}]");
            assert!(
                (d2[k] + w * w * (w * t).sin()).abs() < 2e-2 * w * w,
                "d2[{k}]"
            );
        }
        assert_eq!(central_differences(&x[..3], h), (Vec::new(), Vec::new()));
    }
}
