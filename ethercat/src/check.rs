//! `supervisor ethercat check`: the first power-up check of the drives, one axis at a time.
//!
//! For each axis: the drive alone enabled (the others stay disabled), zero torque for
//! [`BASELINE`] (the drift without torque: gravity, a brake not released), then a torque
//! pulse of `+T` and one of `-T` (joint N m; default 5 % of the smaller of the gate's limit and
//! the drive's), each at most [`MAX_PULSE`] and stopped early once the joint moved
//! [`MAX_MOVE_RAD`], and braked after it (the torque against the motion until it reverses);
//! then quick stop and disable. The motion is measured in the drive's own
//! units (encoder counts, 0x6064; torque actual, 0x6077) and compared with the configuration
//! ([`evaluate`]):
//!
//! - **sign**: `+T` must accelerate the encoder the way `direction` says positive joint
//!   motion counts, and `-T` the other way (the driver takes one `direction` for torque and
//!   position: a drive whose torque and encoder disagree needs its polarity 0x607E set);
//! - **counts per radian**: the acceleration difference of the two pulses (gravity and a
//!   constant drift cancel) against `T / M_ii`, the model's joint inertia at the pose
//!   (`delta_core::dynamics`), gives the counts per joint radian, to compare with
//!   `counts_per_rev x gear_ratio / 2 pi` within [`COUNTS_TOLERANCE`];
//! - **torque actual**: 0x6077 during the pulses against the torque commanded, within
//!   [`TORQUE_TOLERANCE`] (or 2 per mille).
//!
//! A pulse during which the loop lost more than a period (a stall of the host, frames lost in
//! two periods in a row) is made again, at most [`PULSE_TRIES`] times. A lost frame is a
//! sample missing (the driver's rule, `ethercat::link`: a fault only for a dead link or
//! `safety.max_consecutive_misses` periods in a row with one). The accelerations are
//! least-squares fits of a parabola to the counts against the readings' times, so a missing
//! sample costs nothing but itself.

use std::time::Duration;

use delta_core::config::StackConfig;
use delta_core::dynamics::DeltaModel;
use delta_core::{Matrix3, Vector3};

use super::driver::EthercatHardware;
use super::error::EthercatError;
use super::identity::DriveId;
use delta_core::hardware::Hardware;

/// Zero torque before the pulses, to measure the drift without torque.
pub const BASELINE: Duration = Duration::from_millis(60);
/// Longest pulse.
pub const MAX_PULSE: Duration = Duration::from_millis(200);
/// A pulse ends once the joint moved this far from where it began, rad.
pub const MAX_MOVE_RAD: f64 = 0.05;
/// The default pulse: this share of the smaller of the gate's and the drive's torque limit.
pub const DEFAULT_TORQUE_SHARE: f64 = 0.05;
/// Counts per radian measured within this factor of the configured ones agree (the model's
/// inertia is not the robot's exactly; friction takes a little of each pulse).
pub const COUNTS_TOLERANCE: f64 = 1.5;
/// Torque actual within this share of the command agrees.
pub const TORQUE_TOLERANCE: f64 = 0.10;
/// Tries of a pulse a stall of the host disturbed.
pub const PULSE_TRIES: u32 = 3;
/// Samples at the start of a pulse left out of the torque-actual mean (the drive's pipeline).
const TORQUE_SETTLE_SAMPLES: usize = 3;
/// Fewest samples of a fit.
const MIN_FIT_SAMPLES: usize = 5;

/// What to check.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CheckRequest {
    /// One axis (none: the three, one after the other).
    pub axis: Option<usize>,
    /// The pulse, joint N m (none: the default share of the limit).
    pub torque_nm: Option<f64>,
}

/// Why a check cannot run (before anything is enabled: bad input) or failed.
#[derive(Debug, thiserror::Error)]
pub enum CheckError {
    /// The request does not fit the configuration.
    #[error("{0}")]
    BadRequest(String),
    /// The bus or a drive refused.
    #[error(transparent)]
    Ethercat(#[from] EthercatError),
}

impl CheckError {
    /// Bad input (exit 2): the request, or a start-up refusal of the drives.
    pub fn is_bad_input(&self) -> bool {
        match self {
            Self::BadRequest(_) => true,
            Self::Ethercat(e) => e.is_bad_input(),
        }
    }
}

/// One pulse as measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pulse {
    /// The joint torque commanded, N m.
    pub torque_nm: f64,
    /// The target torque sent, per mille of rated.
    pub permille: i16,
    /// How long it lasted, s.
    pub duration_s: f64,
    /// Samples in it.
    pub samples: usize,
    /// Encoder counts moved.
    pub moved_counts: i64,
    /// The fitted acceleration, counts/s^2.
    pub accel_counts_s2: f64,
    /// The mean torque actual (0x6077) over the pulse, per mille (none: not mapped).
    pub torque_actual_permille: Option<f64>,
    /// Tries it took (a stall of the host disturbed the others).
    pub tries: u32,
}

/// One comparison of [`evaluate`].
#[derive(Debug, Clone, PartialEq)]
pub struct Finding {
    /// What was compared: `sign`, `counts_per_rad`, `torque_actual`.
    pub what: &'static str,
    /// It agrees with the configuration (none: not measurable here).
    pub agrees: Option<bool>,
    /// What was measured, and against what.
    pub detail: String,
    /// The configuration key to change when it disagrees.
    pub key: Option<String>,
}

/// One axis's check.
#[derive(Debug, Clone, PartialEq)]
pub struct AxisCheck {
    /// The axis.
    pub axis: usize,
    /// Its drive.
    pub drive: DriveId,
    /// The joint angle before the pulses, rad.
    pub q_start_rad: f64,
    /// The model's joint inertia `M_ii` there, kg m^2.
    pub inertia_kgm2: f64,
    /// The drift without torque, counts/s^2.
    pub baseline_counts_s2: f64,
    /// `+T` then `-T`.
    pub pulses: [Pulse; 2],
    /// The comparisons.
    pub findings: Vec<Finding>,
}

impl AxisCheck {
    /// Every finding that could be made agrees.
    pub fn agrees(&self) -> bool {
        self.findings.iter().all(|f| f.agrees != Some(false))
    }
}

/// The configuration's view of one axis, for [`evaluate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisModel {
    /// `direction`.
    pub direction: i8,
    /// `counts_per_rev x gear_ratio / 2 pi`.
    pub counts_per_rad: f64,
    /// `M_ii` at the pose, kg m^2.
    pub inertia_kgm2: f64,
}

/// Compares two measured pulses (`+T`, `-T`) and the drift `baseline` (counts/s^2) with the
/// configuration of axis `axis` (module docs).
pub fn evaluate(axis: usize, m: &AxisModel, baseline: f64, pulses: &[Pulse; 2]) -> Vec<Finding> {
    let key = |k: &str| format!("hardware.ethercat.axes[{axis}].{k}");
    let dir = if m.direction < 0 { -1.0 } else { 1.0 };
    // Joint accelerations, counts/s^2 signed as joint motion, less the drift.
    let up = dir * (pulses[0].accel_counts_s2 - baseline);
    let down = dir * (pulses[1].accel_counts_s2 - baseline);
    let mut out = Vec::new();
    let sign = if up > 0.0 && down < 0.0 {
        Finding {
            what: "sign",
            agrees: Some(true),
            detail: format!(
                "+{:.3} N m accelerated the joint positive, -{:.3} N m negative (direction {})",
                pulses[0].torque_nm.abs(),
                pulses[1].torque_nm.abs(),
                m.direction
            ),
            key: None,
        }
    } else if up < 0.0 && down > 0.0 {
        Finding {
            what: "sign",
            agrees: Some(false),
            detail: format!(
                "+{:.3} N m accelerated the joint negative and -{:.3} N m positive: the drive's \
                 torque and its encoder count in opposite directions (direction {} applies to \
                 both): set the drive's polarity 0x607E so that a positive torque counts up, or \
                 swap the motor's phases",
                pulses[0].torque_nm.abs(),
                pulses[1].torque_nm.abs(),
                m.direction
            ),
            key: Some(key("direction")),
        }
    } else {
        Finding {
            what: "sign",
            agrees: Some(false),
            detail: format!(
                "both pulses accelerated the joint the same way ({up:.0} and {down:.0} counts/s^2 \
                 as joint motion): the joint is held (brake, stop) or the load exceeds the \
                 pulse; give a larger --torque-nm"
            ),
            key: None,
        }
    };
    let signs_agree = sign.agrees == Some(true);
    out.push(sign);
    let t = (pulses[0].torque_nm.abs() + pulses[1].torque_nm.abs()) / 2.0;
    if signs_agree && t > 0.0 && m.inertia_kgm2 > 0.0 {
        let expected_radps2 = t / m.inertia_kgm2;
        let measured = (up - down) / 2.0 / expected_radps2;
        let ratio = measured / m.counts_per_rad;
        let agrees = (1.0 / COUNTS_TOLERANCE..=COUNTS_TOLERANCE).contains(&ratio);
        out.push(Finding {
            what: "counts_per_rad",
            agrees: Some(agrees),
            detail: format!(
                "{measured:.0} counts per joint radian measured ({:.0} counts/s^2 for {t:.3} N m on \
                 the model's {:.4} kg m^2), {:.0} configured (counts_per_rev x gear_ratio / 2 pi): \
                 ratio {ratio:.2}",
                (up - down) / 2.0,
                m.inertia_kgm2,
                m.counts_per_rad
            ),
            key: (!agrees).then(|| {
                format!(
                    "{} and {} (counts per joint revolution measured {:.0})",
                    key("counts_per_rev"),
                    key("gear_ratio"),
                    measured * std::f64::consts::TAU
                )
            }),
        });
    }
    for p in pulses {
        let Some(actual) = p.torque_actual_permille else {
            out.push(Finding {
                what: "torque_actual",
                agrees: None,
                detail: "torque actual 0x6077 is not in the drive's process data".to_string(),
                key: None,
            });
            break;
        };
        let cmd = f64::from(p.permille);
        let agrees = (actual - cmd).abs() <= (TORQUE_TOLERANCE * cmd.abs()).max(2.0);
        out.push(Finding {
            what: "torque_actual",
            agrees: Some(agrees),
            detail: format!(
                "torque actual 0x6077 {actual:.1} per mille for {cmd:.0} commanded ({:+.3} N m)",
                p.torque_nm
            ),
            key: (!agrees).then(|| {
                format!(
                    "{} (the drive's torque unit is per mille of its rated torque 0x6076)",
                    key("rated_torque_mnm")
                )
            }),
        });
    }
    out
}

/// Least-squares acceleration of `x(t) = a + b t + c t^2` through `(t_s, x)`: `2 c`.
pub fn fit_accel(samples: &[(f64, f64)]) -> Option<f64> {
    if samples.len() < MIN_FIT_SAMPLES {
        return None;
    }
    let t0 = samples[0].0;
    let x0 = samples[0].1;
    // Normal equations of the quadratic fit, centred for conditioning.
    let mut s = [0.0f64; 5];
    let mut r = [0.0f64; 3];
    for (t, x) in samples {
        let t = t - t0;
        let x = x - x0;
        let mut p = 1.0;
        for (k, v) in s.iter_mut().enumerate() {
            *v += p;
            if k < 3 {
                r[k] += p * x;
            }
            p *= t;
        }
    }
    let a = Matrix3::new(s[0], s[1], s[2], s[1], s[2], s[3], s[2], s[3], s[4]);
    let c = a.lu().solve(&Vector3::new(r[0], r[1], r[2]))?;
    c.iter().all(|v| v.is_finite()).then_some(2.0 * c[2])
}

/// One sample of a phase: time s, counts, torque actual per mille.
type Sample = (f64, i32, Option<i16>);

/// Runs one phase of axis `i` with joint torque `tau_nm` for at most `max`, until the joint
/// moved `max_move_rad` (none: the whole time); returns its samples and whether the loop
/// lost more than a period in it.
fn phase(
    hw: &mut EthercatHardware,
    i: usize,
    tau_nm: f64,
    max: Duration,
    max_move_rad: Option<f64>,
    period_ns: u64,
) -> Result<(Vec<Sample>, bool), EthercatError> {
    let mut tau = Vector3::zeros();
    tau[i] = tau_nm;
    let start_ns = delta_rt::clock::monotonic_ns();
    let mut t_next = start_ns;
    let mut samples = Vec::new();
    let mut q_start = None;
    let mut disturbed = false;
    let mut last_t = None;
    loop {
        let now = delta_rt::clock::monotonic_ns();
        if now < t_next {
            std::thread::sleep(Duration::from_nanos(t_next - now));
        }
        let Some(r) = hw.read(t_next)? else {
            // The sampling frame was lost: no sample this period, the pulse goes on (a run of
            // lost frames latches the driver's fault, and the read then gives a reading).
            hw.write(&tau, t_next)?;
            if Duration::from_nanos(t_next.saturating_sub(start_ns)) >= max {
                break;
            }
            t_next += period_ns;
            continue;
        };
        hw.write(&tau, t_next)?;
        let t_ns = r.t_valid_ns;
        if last_t.is_some_and(|l: u64| t_ns.saturating_sub(l) > 2 * period_ns) {
            disturbed = true;
        }
        last_t = Some(t_ns);
        let inp = hw.inputs()[i];
        samples.push((
            t_ns.saturating_sub(start_ns) as f64 * 1e-9,
            inp.position,
            inp.torque,
        ));
        let q0 = *q_start.get_or_insert(r.q_rad[i]);
        let moved = max_move_rad.is_some_and(|m| (r.q_rad[i] - q0).abs() >= m);
        if moved || Duration::from_nanos(t_ns.saturating_sub(start_ns)) >= max {
            break;
        }
        t_next = t_next.max(t_ns) + period_ns;
    }
    Ok((samples, disturbed))
}

/// Brakes axis `i` with `torque_nm` against its motion until its velocity changes sign (or
/// [`MAX_PULSE`]), then zero torque: a pulse leaves the joint moving, and a drive's quick
/// stop is not to be relied on (KickCAT's drive has none: it coasts).
fn brake(
    hw: &mut EthercatHardware,
    i: usize,
    torque_nm: f64,
    period_ns: u64,
) -> Result<(), EthercatError> {
    let dir = if hw.scales()[i].direction < 0 {
        -1.0
    } else {
        1.0
    };
    let start_ns = delta_rt::clock::monotonic_ns();
    let mut t_next = start_ns;
    let mut last: Option<(u64, i32)> = None;
    let mut first_sign = None;
    loop {
        let now = delta_rt::clock::monotonic_ns();
        if now < t_next {
            std::thread::sleep(Duration::from_nanos(t_next - now));
        }
        let Some(r) = hw.read(t_next)? else {
            // A lost sampling frame: the torque in effect stays one more period.
            if Duration::from_nanos(t_next.saturating_sub(start_ns)) >= MAX_PULSE {
                hw.write(&Vector3::zeros(), t_next)?;
                return Ok(());
            }
            t_next += period_ns;
            continue;
        };
        let inp = hw.inputs()[i];
        // Counts/s: the drive's velocity, else the position's difference.
        let v = inp.velocity.map(f64::from).or_else(|| {
            last.filter(|(t, _)| r.t_valid_ns > *t)
                .map(|(t, c)| f64::from(inp.position - c) / ((r.t_valid_ns - t) as f64 * 1e-9))
        });
        last = Some((r.t_valid_ns, inp.position));
        let mut tau = Vector3::zeros();
        if let Some(v) = v {
            let sign = v.signum();
            let s0 = *first_sign.get_or_insert(sign);
            if sign != s0 || v == 0.0 {
                hw.write(&tau, t_next)?;
                return Ok(());
            }
            tau[i] = -s0 * dir * torque_nm;
        }
        hw.write(&tau, t_next)?;
        if Duration::from_nanos(r.t_valid_ns.saturating_sub(start_ns)) >= MAX_PULSE {
            hw.write(&Vector3::zeros(), t_next)?;
            return Ok(());
        }
        t_next = t_next.max(r.t_valid_ns) + period_ns;
    }
}

/// A reading now, the lost sampling frames read again a period later: bounded, since
/// `safety.max_consecutive_misses` periods in a row with a lost frame latch the driver's fault,
/// and the read then gives the last reading (flagged).
fn read_now(
    hw: &mut EthercatHardware,
    period_ns: u64,
) -> Result<delta_core::hardware::Reading, EthercatError> {
    loop {
        if let Some(r) = hw.read(delta_rt::clock::monotonic_ns())? {
            return Ok(r);
        }
        std::thread::sleep(Duration::from_nanos(period_ns));
    }
}

fn fit(samples: &[Sample]) -> f64 {
    let pts: Vec<(f64, f64)> = samples
        .iter()
        .map(|(t, c, _)| (*t, f64::from(*c)))
        .collect();
    fit_accel(&pts).unwrap_or(0.0)
}

/// Checks the axes of `req` on the bus of `cfg` (module docs). Enables one drive at a time.
pub fn check(cfg: &StackConfig, req: &CheckRequest) -> Result<Vec<AxisCheck>, CheckError> {
    let e = &cfg.hardware.ethercat;
    if let Some(a) = req.axis
        && a > 2
    {
        return Err(CheckError::BadRequest(format!(
            "--axis {a}: the robot has axes 0, 1 and 2"
        )));
    }
    let limit_nm = e
        .axes
        .iter()
        .map(|a| a.max_joint_torque_nm())
        .fold(cfg.safety.torque_limit_nm, f64::min);
    let torque_nm = req.torque_nm.unwrap_or(DEFAULT_TORQUE_SHARE * limit_nm);
    if !(torque_nm.is_finite() && torque_nm > 0.0 && torque_nm <= limit_nm) {
        return Err(CheckError::BadRequest(format!(
            "--torque-nm {torque_nm}: must be above 0 and at most {limit_nm} N m (the smaller of \
             safety.torque_limit_nm and the drives' maximum)"
        )));
    }
    let mut hw = EthercatHardware::open(cfg)?;
    let model = DeltaModel::new(&cfg.robot);
    let period_ns = cfg.run.period_ns;
    let axes: Vec<usize> = req.axis.map_or_else(|| vec![0, 1, 2], |a| vec![a]);
    let mut out = Vec::new();
    for i in axes {
        let mut active = [false; 3];
        active[i] = true;
        hw.set_active(active);
        let t_enable = delta_rt::clock::monotonic_ns() + 4 * period_ns;
        hw.enable(t_enable)?;
        let (base, _) = phase(&mut hw, i, 0.0, BASELINE, None, period_ns)?;
        let q = read_now(&mut hw, period_ns)?.q_rad;
        let inertia = model.mass_matrix(&q).map(|m| m[(i, i)]).unwrap_or(0.0);
        let scale = hw.scales()[i];
        let mut pulses = Vec::new();
        for sign in [1.0, -1.0] {
            let tau = sign * torque_nm;
            let mut tries = 0;
            let samples = loop {
                tries += 1;
                let (s, disturbed) =
                    phase(&mut hw, i, tau, MAX_PULSE, Some(MAX_MOVE_RAD), period_ns)?;
                brake(&mut hw, i, torque_nm, period_ns)?;
                if !disturbed || tries >= PULSE_TRIES {
                    break s;
                }
            };
            let torques: Vec<f64> = samples
                .iter()
                .skip(TORQUE_SETTLE_SAMPLES)
                .filter_map(|(_, _, t)| t.map(f64::from))
                .collect();
            pulses.push(Pulse {
                torque_nm: tau,
                permille: scale.nm_to_permille(tau),
                duration_s: samples.last().map_or(0.0, |s| s.0) - samples[0].0,
                samples: samples.len(),
                moved_counts: i64::from(samples.last().map_or(0, |s| s.1))
                    - i64::from(samples[0].1),
                accel_counts_s2: fit(&samples),
                torque_actual_permille: (!torques.is_empty())
                    .then(|| torques.iter().sum::<f64>() / torques.len() as f64),
                tries,
            });
        }
        hw.shutdown_drives();
        let pulses = [pulses[0], pulses[1]];
        let a = &e.axes[i];
        let m = AxisModel {
            direction: a.direction,
            counts_per_rad: 1.0 / scale.rad_per_count(),
            inertia_kgm2: inertia,
        };
        let baseline = fit(&base);
        let mut findings = evaluate(i, &m, baseline, &pulses);
        let fault = hw.status().fault_code;
        if fault != 0 {
            findings.push(Finding {
                what: "fault",
                agrees: Some(false),
                detail: hw.describe_fault().join("; "),
                key: None,
            });
        }
        out.push(AxisCheck {
            axis: i,
            drive: hw.ids()[i].clone(),
            q_start_rad: q[i],
            inertia_kgm2: inertia,
            baseline_counts_s2: baseline,
            pulses,
            findings,
        });
    }
    hw.disable();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pulse(torque_nm: f64, permille: i16, accel: f64, actual: Option<f64>) -> Pulse {
        Pulse {
            torque_nm,
            permille,
            duration_s: 0.04,
            samples: 40,
            moved_counts: 0,
            accel_counts_s2: accel,
            torque_actual_permille: actual,
            tries: 1,
        }
    }

    /// 2^20 counts per motor revolution, gear 10: 1 668 792 counts per joint radian; 1.15 N m
    /// on 0.0189 kg m^2: 60.8 rad/s^2.
    fn model(direction: i8) -> AxisModel {
        AxisModel {
            direction,
            counts_per_rad: f64::from(1u32 << 20) * 10.0 / std::f64::consts::TAU,
            inertia_kgm2: 0.0189,
        }
    }

    #[test]
    fn when_the_pulses_move_as_configured_expect_every_finding_to_agree() {
        let m = model(1);
        let a = 1.15 / 0.0189 * m.counts_per_rad;
        let f = evaluate(
            0,
            &m,
            -0.1 * a,
            &[
                pulse(1.15, 115, 0.9 * a, Some(115.0)),
                pulse(-1.15, -115, -1.1 * a, Some(-114.0)),
            ],
        );
        assert!(f.iter().all(|f| f.agrees == Some(true)), "{f:#?}");
        assert_eq!(f.len(), 4);
    }

    #[test]
    fn when_the_encoder_counts_against_the_torque_expect_the_sign_to_disagree_naming_the_key() {
        let m = model(1);
        let a = 1.15 / 0.0189 * m.counts_per_rad;
        let f = evaluate(
            1,
            &m,
            0.0,
            &[pulse(1.15, 115, -a, None), pulse(-1.15, -115, a, None)],
        );
        assert_eq!(f[0].agrees, Some(false));
        assert_eq!(
            f[0].key.as_deref(),
            Some("hardware.ethercat.axes[1].direction")
        );
        assert!(f[0].detail.contains("0x607E"), "{}", f[0].detail);
        // Torque actual not mapped: not measurable, not a disagreement.
        assert_eq!(f.last().unwrap().agrees, None);
    }

    #[test]
    fn when_the_counts_per_radian_are_off_by_two_expect_the_keys_named() {
        let mut m = model(-1);
        let a = 1.15 / 0.0189 * m.counts_per_rad;
        // Configured twice the counts the motion shows.
        m.counts_per_rad *= 2.0;
        let f = evaluate(
            2,
            &m,
            0.0,
            &[pulse(1.15, -115, -a, None), pulse(-1.15, 115, a, None)],
        );
        assert_eq!(f[0].agrees, Some(true), "{f:#?}");
        assert_eq!(f[1].what, "counts_per_rad");
        assert_eq!(f[1].agrees, Some(false));
        let key = f[1].key.as_deref().unwrap();
        assert!(
            key.contains("axes[2].counts_per_rev") && key.contains("gear_ratio"),
            "{key}"
        );
    }

    #[test]
    fn when_the_torque_actual_is_off_expect_the_rated_torque_named() {
        let m = model(1);
        let a = 1.15 / 0.0189 * m.counts_per_rad;
        let f = evaluate(
            0,
            &m,
            0.0,
            &[
                pulse(1.15, 115, a, Some(48.0)),
                pulse(-1.15, -115, -a, Some(-48.0)),
            ],
        );
        let t = f.iter().find(|f| f.what == "torque_actual").unwrap();
        assert_eq!(t.agrees, Some(false));
        assert!(t.key.as_deref().unwrap().contains("rated_torque_mnm"));
    }

    #[test]
    fn when_fitting_a_parabola_expect_its_acceleration() {
        let pts: Vec<(f64, f64)> = (0..40)
            .map(|k| {
                let t = 0.001 * f64::from(k) + 5.0;
                (
                    t,
                    7.0 + 300.0 * (t - 5.0) + 0.5 * 1.0e8 * (t - 5.0) * (t - 5.0),
                )
            })
            .collect();
        let a = fit_accel(&pts).unwrap();
        assert!((a - 1.0e8).abs() < 1e3, "{a}");
        assert_eq!(fit_accel(&pts[..3]), None);
    }
}
