//! Tracking metrics of the paper (eq. 24-25), shared by the in-process simulation, the
//! supervisor's summary and the recorder's report, so that all three agree to the bit.

use nalgebra::Vector3;
use serde::Serialize;

use crate::motion::CycleMark;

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

/// The settle threshold at the place point, mm: the plate has settled once the norm of the
/// Cartesian error `|Xd - FK(q_meas)|` stays below it until the end of the place dwell.
/// 0.02 mm is twice the error floor at rest of the simulated robot (0.009-0.011 mm at the end
/// of the place dwell in a lockstep pick-and-place run: the encoders' quantisation seen
/// through the kinematics) and a small fraction of a gripper's positioning tolerance
/// (0.1-0.5 mm): below it, what remains is the loop's steady state, not the arrival's
/// transient (docs/MOTION.md).
pub const PLACE_SETTLE_TOL_MM: f64 = 0.02;

/// The figures of one cycle of a cyclic motion (pick-and-place), over the task's controller
/// states whose motion time falls in `[start_s, end_s)` of its [`CycleMark`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CycleFigures {
    /// 0-based cycle number.
    pub index: u32,
    /// The cycle as executed: from its first controller state to its last, plus one period,
    /// s (the plan's cycle time on the control grid: equal within one period).
    pub cycle_time_s: f64,
    /// RMSE of the Cartesian error over the cycle (eq. 24), mm.
    pub rmse_t_mm: f64,
    /// Largest norm of the Cartesian error in the cycle, mm.
    pub max_error_mm: f64,
    /// Norm of the Cartesian error at the end of the place dwell (the last state at or before
    /// the release), mm; `None` for a cycle without a place point.
    pub place_error_mm: Option<f64>,
    /// Settle time at the place point, s: from the arrival of the reference at the place
    /// point (`place_s`) until the error norm stays below [`PLACE_SETTLE_TOL_MM`] to the end
    /// of the place dwell (0: below from the arrival on); `None` when it is still above at
    /// the end of the dwell (not settled) or the cycle has no place point.
    pub settle_s: Option<f64>,
    /// Controller states counted.
    pub samples: u64,
}

/// One cycle's running sums.
#[derive(Debug, Clone, Copy, Default)]
struct CycleAcc {
    samples: u64,
    sum_sq_m2: f64,
    max_sq_m2: f64,
    first_t_s: f64,
    last_t_s: f64,
    /// Error norm of the last state in the place dwell, m.
    place_err_m: Option<f64>,
    /// Motion time of the last state in the place dwell above the settle threshold.
    last_above_s: Option<f64>,
}

/// Per-cycle figures of a cyclic motion, accumulated sample by sample: the storage is made
/// by [`CycleMetrics::new`] (one slot per cycle mark, before the loop) and
/// [`CycleMetrics::add`] never allocates (O(1) for states in time order, a binary search
/// otherwise). Shared by the supervisor's summary (the gate's statistics) and the recorder's
/// report, so that both give the same figures from the same states.
#[derive(Debug, Clone, Default)]
pub struct CycleMetrics {
    marks: Vec<CycleMark>,
    acc: Vec<CycleAcc>,
    period_s: f64,
    settle_tol_m: f64,
    cursor: usize,
}

/// Slack on time comparisons against the marks, s (the grid's `k x period` against the
/// planner's sums of segment times).
const T_EPS_S: f64 = 1e-9;

impl CycleMetrics {
    /// The accumulator of `marks` (empty: a motion without cycles; nothing is counted),
    /// sampled every `period_s`, with the settle threshold [`PLACE_SETTLE_TOL_MM`].
    pub fn new(marks: &[CycleMark], period_s: f64) -> Self {
        Self::with_settle_tol(marks, period_s, PLACE_SETTLE_TOL_MM)
    }

    /// As [`CycleMetrics::new`] with the settle threshold `settle_tol_mm`.
    pub fn with_settle_tol(marks: &[CycleMark], period_s: f64, settle_tol_mm: f64) -> Self {
        Self {
            marks: marks.to_vec(),
            acc: vec![CycleAcc::default(); marks.len()],
            period_s,
            settle_tol_m: settle_tol_mm * 1e-3,
            cursor: 0,
        }
    }

    /// The motion has cycles.
    pub fn is_cyclic(&self) -> bool {
        !self.marks.is_empty()
    }

    /// The cycle whose `[start_s, end_s)` holds `t_s`.
    fn cycle_of(&mut self, t_s: f64) -> Option<usize> {
        let inside = |m: &CycleMark| m.start_s - T_EPS_S <= t_s && t_s < m.end_s - T_EPS_S;
        for i in [self.cursor, self.cursor + 1] {
            if self.marks.get(i).is_some_and(inside) {
                self.cursor = i;
                return Some(i);
            }
        }
        let i = self.marks.partition_point(|m| m.end_s - T_EPS_S <= t_s);
        let found = self.marks.get(i).is_some_and(inside);
        if found {
            self.cursor = i;
        }
        found.then_some(i)
    }

    /// Adds the task's controller state at motion time `t_s` (s) with the Cartesian error
    /// `e_x_m` (m). States outside every cycle (after the last one) are not counted.
    /// Allocation-free.
    pub fn add(&mut self, t_s: f64, e_x_m: &[f64; 3]) {
        if !t_s.is_finite() {
            return;
        }
        let Some(i) = self.cycle_of(t_s) else { return };
        let m = self.marks[i];
        let tol = self.settle_tol_m;
        let a = &mut self.acc[i];
        let sq = e_x_m[0] * e_x_m[0] + e_x_m[1] * e_x_m[1] + e_x_m[2] * e_x_m[2];
        if a.samples == 0 {
            a.first_t_s = t_s;
        }
        a.samples += 1;
        a.sum_sq_m2 += sq;
        if sq > a.max_sq_m2 || sq.is_nan() {
            a.max_sq_m2 = sq;
        }
        a.last_t_s = a.last_t_s.max(t_s);
        if let (Some(place), Some(release)) = (m.place_s, m.place_dwell_end_s)
            && t_s >= place - T_EPS_S
            && t_s <= release + T_EPS_S
        {
            let norm = sq.sqrt();
            a.place_err_m = Some(norm);
            if norm >= tol || norm.is_nan() {
                a.last_above_s = Some(t_s);
            }
        }
    }

    /// The figures of every cycle the states covered to its end (a cycle cut short by the
    /// end of the run or a fault is left out), in cycle order.
    pub fn figures(&self) -> Vec<CycleFigures> {
        let p = self.period_s;
        self.marks
            .iter()
            .zip(&self.acc)
            .filter(|(m, a)| a.samples > 0 && a.last_t_s >= m.end_s - p - T_EPS_S)
            .map(|(m, a)| {
                let settle_s = match (m.place_s, a.place_err_m) {
                    (Some(place), Some(last)) if last < self.settle_tol_m => {
                        Some(a.last_above_s.map_or(0.0, |t| (t + p - place).max(0.0)))
                    }
                    _ => None,
                };
                CycleFigures {
                    index: m.index,
                    cycle_time_s: a.last_t_s - a.first_t_s + p,
                    rmse_t_mm: (a.sum_sq_m2 / a.samples as f64).sqrt() * 1e3,
                    max_error_mm: a.max_sq_m2.sqrt() * 1e3,
                    place_error_mm: a.place_err_m.map(|e| e * 1e3),
                    settle_s,
                    samples: a.samples,
                }
            })
            .collect()
    }
}

/// The median and the worst of the per-cycle figures (the summary's and the report's
/// lines); `None` without cycles.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CycleStats {
    /// Cycles counted.
    pub cycles: usize,
    /// Median and largest cycle time, s.
    pub cycle_time_s: [f64; 2],
    /// Median and largest RMSE_T, mm.
    pub rmse_t_mm: [f64; 2],
    /// Median and largest max error, mm.
    pub max_error_mm: [f64; 2],
    /// Median and largest place error, mm (`None`: no cycle has one).
    pub place_error_mm: Option<[f64; 2]>,
    /// Median and largest settle time over the settled cycles, s (`None`: none settled).
    pub settle_s: Option<[f64; 2]>,
    /// Cycles not settled by the end of the place dwell.
    pub not_settled: usize,
}

/// The median (the mean of the two middle values for an even count) and the largest of `v`;
/// `None` when empty.
pub fn median_and_max(v: impl IntoIterator<Item = f64>) -> Option<[f64; 2]> {
    let mut v: Vec<f64> = v.into_iter().collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let median = if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    };
    Some([median, v[n - 1]])
}

impl CycleStats {
    /// The statistics of `figures`; `None` when empty.
    pub fn of(figures: &[CycleFigures]) -> Option<Self> {
        let mm = |f: fn(&CycleFigures) -> Option<f64>| median_and_max(figures.iter().filter_map(f));
        Some(Self {
            cycles: figures.len(),
            cycle_time_s: mm(|c| Some(c.cycle_time_s))?,
            rmse_t_mm: mm(|c| Some(c.rmse_t_mm))?,
            max_error_mm: mm(|c| Some(c.max_error_mm))?,
            place_error_mm: mm(|c| c.place_error_mm),
            settle_s: mm(|c| c.settle_s),
            not_settled: figures
                .iter()
                .filter(|c| c.place_error_mm.is_some() && c.settle_s.is_none())
                .count(),
        })
    }

    /// The summary's lines (medians and worst), each indented by two spaces.
    pub fn to_text(&self) -> String {
        let o = |v: Option<[f64; 2]>, d: usize, unit: &str| {
            v.map_or("n/a".to_string(), |[m, w]| {
                format!("{m:.d$} / {w:.d$} {unit}")
            })
        };
        let mut s = format!("  cycles (median / worst of {})\n", self.cycles);
        s += &format!(
            "    cycle time     {}\n    RMSE_T         {}\n    max error      {}\n",
            o(Some(self.cycle_time_s), 4, "s"),
            o(Some(self.rmse_t_mm), 4, "mm"),
            o(Some(self.max_error_mm), 4, "mm"),
        );
        s += &format!(
            "    place error    {}\n    settle         {} (below {PLACE_SETTLE_TOL_MM} mm; not settled {})\n",
            o(self.place_error_mm, 4, "mm"),
            o(self.settle_s, 4, "s"),
            self.not_settled
        );
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mark(index: u32, start_s: f64) -> CycleMark {
        CycleMark {
            index,
            start_s,
            end_s: start_s + 1.0,
            pick_s: Some(start_s + 0.1),
            place_s: Some(start_s + 0.5),
            place_dwell_end_s: Some(start_s + 0.6),
        }
    }

    /// Two cycles of 1 s sampled every 10 ms (100 states each), a settle threshold of 0.05 mm,
    /// known errors: cycle 0 at
    /// 0.02 mm everywhere except 0.3 mm on the two states 0.5 and 0.52 s after its start (in
    /// the place dwell); cycle 1 at 0.02 mm except 0.1 mm at its last dwell state.
    #[test]
    fn when_errors_are_known_expect_the_cycle_figures() {
        let p = 0.01;
        let marks = [mark(0, 0.0), mark(1, 1.0)];
        let mut sut = CycleMetrics::with_settle_tol(&marks, p, 0.05);
        assert!(sut.is_cyclic());
        for k in 0..250u32 {
            let t = f64::from(k) * p;
            let e_mm = match k {
                50 | 52 => 0.3,
                160 => 0.1,
                _ => 0.02,
            };
            // Along a diagonal: the norm is e_mm.
            let c = e_mm * 1e-3 / 3f64.sqrt();
            sut.add(t, &[c, -c, c]);
        }
        let f = sut.figures();
        assert_eq!(f.len(), 2, "{f:?}");
        let rms0 = ((98.0 * 0.02f64.powi(2) + 2.0 * 0.09) / 100.0).sqrt();
        assert_eq!(f[0].index, 0);
        assert_eq!(f[0].samples, 100);
        assert!((f[0].cycle_time_s - 1.0).abs() < 1e-9, "{f:?}");
        assert!((f[0].rmse_t_mm - rms0).abs() < 1e-12, "{f:?}");
        assert!((f[0].max_error_mm - 0.3).abs() < 1e-12, "{f:?}");
        assert!((f[0].place_error_mm.unwrap() - 0.02).abs() < 1e-12, "{f:?}");
        // Last above at 0.52 s: below from 0.53 s on, 0.03 s after the arrival at 0.5 s.
        assert!((f[0].settle_s.unwrap() - 0.03).abs() < 1e-9, "{f:?}");
        // Cycle 1: above at its last dwell state (1.60 s): not settled.
        assert!((f[1].place_error_mm.unwrap() - 0.1).abs() < 1e-12, "{f:?}");
        assert_eq!(f[1].settle_s, None);
        assert!((f[1].max_error_mm - 0.1).abs() < 1e-12, "{f:?}");
        let st = CycleStats::of(&f).unwrap();
        assert_eq!(st.cycles, 2);
        assert_eq!(st.not_settled, 1);
        assert!((st.place_error_mm.unwrap()[1] - 0.1).abs() < 1e-12);
        assert!((st.settle_s.unwrap()[0] - 0.03).abs() < 1e-9);
        assert!(st.to_text().contains("not settled 1"), "{}", st.to_text());
    }

    #[test]
    fn when_the_error_is_below_from_the_arrival_expect_settle_zero() {
        let marks = [mark(0, 0.0)];
        let mut sut = CycleMetrics::new(&marks, 0.01);
        for k in 0..100u32 {
            sut.add(f64::from(k) * 0.01, &[1e-5, 0.0, 0.0]);
        }
        let f = sut.figures();
        assert_eq!(f[0].settle_s, Some(0.0));
        assert!((f[0].rmse_t_mm - 0.01).abs() < 1e-12);
    }

    #[test]
    fn when_a_cycle_is_cut_short_expect_it_left_out() {
        let marks = [mark(0, 0.0), mark(1, 1.0)];
        let mut sut = CycleMetrics::new(&marks, 0.01);
        for k in 0..150u32 {
            sut.add(f64::from(k) * 0.01, &[1e-5, 0.0, 0.0]);
        }
        assert_eq!(sut.figures().len(), 1);
        assert!(CycleMetrics::new(&[], 0.01).figures().is_empty());
        assert!(CycleStats::of(&[]).is_none());
    }

    #[test]
    fn median_of_an_even_count_is_the_mean_of_the_middle_two() {
        assert_eq!(median_and_max([4.0, 1.0, 3.0, 2.0]), Some([2.5, 4.0]));
        assert_eq!(median_and_max([5.0, 1.0, 3.0]), Some([3.0, 5.0]));
        assert_eq!(median_and_max(Vec::<f64>::new()), None);
    }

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
