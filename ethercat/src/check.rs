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
//! Every torque the check sends and every reading it gets pass through the gate's own limits
//! ([`GateLimits`], the rules of `delta_core::safety::limiter` the monitor applies in a run):
//! the torque limiter, the torque rate, the soft joint limits and the joint rate. A pulse or a
//! motion beyond them turns the torque off and stops the check, naming the limit and its key
//! ([`CheckError::Limit`], exit 1).
//!
//! A pulse during which the loop lost more than a period (a stall of the host, frames lost in
//! two periods in a row) is made again, at most [`PULSE_TRIES`] times. A lost frame is a
//! sample missing (the driver's rule, `ethercat::link`: a fault only for a dead link or
//! `safety.max_consecutive_misses` periods in a row with one). The accelerations are
//! least-squares fits of a parabola to the counts against the readings' times, so a missing
//! sample costs nothing but itself.

use std::time::Duration;

use delta_core::config::{MotionLimitsConfig, StackConfig};
use delta_core::dynamics::DeltaModel;
use delta_core::safety::limiter::{
    FaultReason, Gate, GateVerdict, joint_outside_soft_limits, joint_too_fast, torque_too_fast,
};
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
    /// A pulse, or the motion it made, broke one of the gate's own limits ([`GateLimits`]):
    /// the torque was turned off, the check stopped.
    #[error("the check stopped: {0} (the gate's limit, as in a run)")]
    Limit(String),
    /// The bus or a drive refused.
    #[error(transparent)]
    Ethercat(#[from] EthercatError),
}

impl CheckError {
    /// Bad input (exit 2): the request, or a start-up refusal of the drives.
    pub fn is_bad_input(&self) -> bool {
        match self {
            Self::BadRequest(_) => true,
            Self::Limit(_) => false,
            Self::Ethercat(e) => e.is_bad_input(),
        }
    }
}

/// The gate's limits, as a run's gate enforces them, on every torque the check sends and
/// every reading it gets (`delta_core::safety::limiter`: the same rules the monitor applies):
/// the torque limiter (a torque beyond `safety.torque_limit_nm` plus its tolerance, or not
/// finite, refused), the torque rate (`safety.motion.torque_rate_max_nm_per_s`), the soft
/// joint limits and the joint rate (`safety.motion`). A torque within the limit but above it
/// less the tolerance is clamped, as the gate clamps it.
#[derive(Debug, Clone)]
pub struct GateLimits {
    gate: Gate,
    motion: MotionLimitsConfig,
    /// The last torque sent and when, ns.
    last_tau: Option<(u64, [f64; 3])>,
    /// The last reading and its time, ns.
    last_q: Option<(u64, [f64; 3])>,
}

impl GateLimits {
    /// The limits of `cfg` (`[safety]`).
    pub fn of(cfg: &StackConfig) -> Self {
        Self {
            gate: Gate::new(&cfg.safety),
            motion: cfg.safety.motion,
            last_tau: None,
            last_q: None,
        }
    }

    /// The torque limit, N m.
    pub fn limit_nm(&self) -> f64 {
        self.gate.limit_nm()
    }

    /// The torque limiter's tolerance above the limit, N m.
    pub fn gate_tolerance(&self) -> f64 {
        self.gate.tolerance_nm()
    }

    /// `tau_nm` to be sent at `t_ns`: what the gate would forward, or why it would not.
    pub fn torque(&mut self, tau_nm: &Vector3<f64>, t_ns: u64) -> Result<Vector3<f64>, String> {
        let out = self.gate.check(tau_nm);
        if let GateVerdict::Fault { reason, joint } = out.verdict {
            return Err(format!(
                "{reason}: joint {joint} commanded {} N m (safety.torque_limit_nm {} N m)",
                tau_nm[usize::from(joint)],
                self.gate.limit_nm()
            ));
        }
        let tau = [out.tau_nm[0], out.tau_nm[1], out.tau_nm[2]];
        if let Some((t0, tau0)) = self.last_tau
            && t_ns > t0
            && let Some((joint, rate)) =
                torque_too_fast(&tau0, &tau, (t_ns - t0) as f64 * 1e-9, &self.motion)
        {
            return Err(format!(
                "{}: joint {joint}'s torque changed at {rate:.0} N m/s \
                 (safety.motion.torque_rate_max_nm_per_s {})",
                FaultReason::TorqueRateLimit,
                self.motion.torque_rate_max_nm_per_s
            ));
        }
        self.last_tau = Some((t_ns, tau));
        Ok(out.tau_nm)
    }

    /// A reading `q_rad` at `t_ns`: inside the soft joint limits, slower than the joint rate
    /// limit.
    pub fn reading(&mut self, q_rad: &Vector3<f64>, t_ns: u64) -> Result<(), String> {
        let q = [q_rad[0], q_rad[1], q_rad[2]];
        if let Some((joint, q_j)) = joint_outside_soft_limits(&q, &self.motion) {
            return Err(format!(
                "{}: joint {joint} at {q_j:.4} rad, outside the soft limits \
                 (safety.motion.q_min_rad[{joint}] {}, safety.motion.q_max_rad[{joint}] {})",
                FaultReason::JointPositionLimit,
                self.motion.q_min_rad[usize::from(joint)],
                self.motion.q_max_rad[usize::from(joint)]
            ));
        }
        if let Some((t0, q0)) = self.last_q
            && t_ns > t0
            && let Some((joint, rate)) =
                joint_too_fast(&q0, &q, (t_ns - t0) as f64 * 1e-9, &self.motion)
        {
            return Err(format!(
                "{}: joint {joint} moved at {rate:.2} rad/s (safety.motion.qdot_max_radps {})",
                FaultReason::JointVelocityLimit,
                self.motion.qdot_max_radps
            ));
        }
        self.last_q = Some((t_ns, q));
        Ok(())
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

/// The drives through the gate's limits: every torque the check sends and every reading it
/// gets is judged by [`GateLimits`]; a torque or a reading beyond them turns the torque off
/// and stops the check ([`CheckError::Limit`]).
struct Guarded<'a> {
    hw: &'a mut EthercatHardware,
    limits: GateLimits,
}

impl Guarded<'_> {
    /// The reading of `t_ns` (none: its frame was lost), within the soft limits and the joint
    /// rate limit.
    fn read(&mut self, t_ns: u64) -> Result<Option<delta_core::hardware::Reading>, CheckError> {
        let r = self.hw.read(t_ns)?;
        if let Some(r) = &r
            && let Err(why) = self.limits.reading(&r.q_rad, r.t_valid_ns)
        {
            return Err(self.stop(t_ns, why));
        }
        Ok(r)
    }

    /// Sends `tau_nm` at `t_ns` as the gate would forward it, or refuses it.
    fn write(&mut self, tau_nm: &Vector3<f64>, t_ns: u64) -> Result<(), CheckError> {
        match self.limits.torque(tau_nm, t_ns) {
            Ok(tau) => Ok(self.hw.write(&tau, t_ns)?),
            Err(why) => Err(self.stop(t_ns, why)),
        }
    }

    /// Zero torque at once, and the reason.
    fn stop(&mut self, t_ns: u64, why: String) -> CheckError {
        let _ = self.hw.write(&Vector3::zeros(), t_ns);
        CheckError::Limit(why)
    }
}

/// Runs one phase of axis `i` with joint torque `tau_nm` for at most `max`, until the joint
/// moved `max_move_rad` (none: the whole time); returns its samples and whether the loop
/// lost more than a period in it.
fn phase(
    hw: &mut Guarded<'_>,
    i: usize,
    tau_nm: f64,
    max: Duration,
    max_move_rad: Option<f64>,
    period_ns: u64,
) -> Result<(Vec<Sample>, bool), CheckError> {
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
        let inp = hw.hw.inputs()[i];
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
fn brake(hw: &mut Guarded<'_>, i: usize, torque_nm: f64, period_ns: u64) -> Result<(), CheckError> {
    let dir = if hw.hw.scales()[i].direction < 0 {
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
        let inp = hw.hw.inputs()[i];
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
    hw: &mut Guarded<'_>,
    period_ns: u64,
) -> Result<delta_core::hardware::Reading, CheckError> {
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
    let axes: Vec<usize> = req.axis.map_or_else(|| vec![0, 1, 2], |a| vec![a]);
    let mut out = Vec::new();
    for i in axes {
        out.push(check_axis(cfg, &mut hw, i, torque_nm)?);
    }
    hw.disable();
    Ok(out)
}

/// Axis `i` alone enabled, through the gate's limits: the drift without torque, a pulse of
/// `+torque_nm` and one of `-torque_nm`, each braked; then quick stop and disable, and the
/// findings.
fn check_axis(
    cfg: &StackConfig,
    hw: &mut EthercatHardware,
    i: usize,
    torque_nm: f64,
) -> Result<AxisCheck, CheckError> {
    let period_ns = cfg.run.period_ns;
    let mut active = [false; 3];
    active[i] = true;
    hw.set_active(active);
    hw.enable(delta_rt::clock::monotonic_ns() + 4 * period_ns)?;
    let mut g = Guarded {
        hw,
        limits: GateLimits::of(cfg),
    };
    let (base, _) = phase(&mut g, i, 0.0, BASELINE, None, period_ns)?;
    let q = read_now(&mut g, period_ns)?.q_rad;
    let inertia = DeltaModel::new(&cfg.robot)
        .mass_matrix(&q)
        .map(|m| m[(i, i)])
        .unwrap_or(0.0);
    let pulses = [
        pulse(&mut g, i, torque_nm, torque_nm, period_ns)?,
        pulse(&mut g, i, -torque_nm, torque_nm, period_ns)?,
    ];
    let hw = g.hw;
    hw.shutdown_drives();
    let scale = hw.scales()[i];
    let a = &cfg.hardware.ethercat.axes[i];
    let m = AxisModel {
        direction: a.direction,
        counts_per_rad: 1.0 / scale.rad_per_count(),
        inertia_kgm2: inertia,
    };
    let baseline = fit(&base);
    let mut findings = evaluate(i, &m, baseline, &pulses);
    if hw.status().fault_code != 0 {
        findings.push(Finding {
            what: "fault",
            agrees: Some(false),
            detail: hw.describe_fault().join("; "),
            key: None,
        });
    }
    Ok(AxisCheck {
        axis: i,
        drive: hw.ids()[i].clone(),
        q_start_rad: q[i],
        inertia_kgm2: inertia,
        baseline_counts_s2: baseline,
        pulses,
        findings,
    })
}

/// One pulse of `tau` on axis `i`, braked with `brake_nm` after it, made again (at most
/// [`PULSE_TRIES`]) while a stall of the host disturbed it.
fn pulse(
    g: &mut Guarded<'_>,
    i: usize,
    tau: f64,
    brake_nm: f64,
    period_ns: u64,
) -> Result<Pulse, CheckError> {
    let mut tries = 0;
    let samples = loop {
        tries += 1;
        let (s, disturbed) = phase(g, i, tau, MAX_PULSE, Some(MAX_MOVE_RAD), period_ns)?;
        brake(g, i, brake_nm, period_ns)?;
        if !disturbed || tries >= PULSE_TRIES {
            break s;
        }
    };
    let torques: Vec<f64> = samples
        .iter()
        .skip(TORQUE_SETTLE_SAMPLES)
        .filter_map(|(_, _, t)| t.map(f64::from))
        .collect();
    Ok(Pulse {
        torque_nm: tau,
        permille: g.hw.scales()[i].nm_to_permille(tau),
        duration_s: samples.last().map_or(0.0, |s| s.0) - samples.first().map_or(0.0, |s| s.0),
        samples: samples.len(),
        moved_counts: i64::from(samples.last().map_or(0, |s| s.1))
            - i64::from(samples.first().map_or(0, |s| s.1)),
        accel_counts_s2: fit(&samples),
        torque_actual_permille: (!torques.is_empty())
            .then(|| torques.iter().sum::<f64>() / torques.len() as f64),
        tries,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn limits(edit: impl FnOnce(&mut StackConfig)) -> GateLimits {
        let mut cfg = StackConfig::default();
        edit(&mut cfg);
        GateLimits::of(&cfg)
    }

    #[test]
    fn when_a_pulse_is_beyond_the_gates_torque_limit_expect_it_refused_naming_the_key() {
        let mut sut = limits(|_| {});
        let err = sut
            .torque(&Vector3::new(30.0, 0.0, 0.0), 0)
            .expect_err("30 N m is beyond 23 N m");
        assert!(err.contains("safety.torque_limit_nm"), "{err}");
        assert!(err.contains("joint 0"), "{err}");
        let err = sut
            .torque(&Vector3::new(0.0, f64::NAN, 0.0), MS)
            .expect_err("not finite");
        assert!(err.contains("joint 1"), "{err}");
    }

    #[test]
    fn when_a_pulse_is_within_the_tolerance_above_the_limit_expect_it_clamped_as_the_gate_does() {
        let mut sut = limits(|_| {});
        let tau = sut
            .torque(
                &Vector3::new(23.0 + 0.5 * sut.gate_tolerance(), 0.0, 0.0),
                0,
            )
            .expect("within the tolerance");
        assert_eq!(tau[0], sut.limit_nm());
    }

    #[test]
    fn when_a_pulse_steps_faster_than_the_torque_rate_limit_expect_it_refused_naming_the_key() {
        let mut sut = limits(|c| c.safety.motion.torque_rate_max_nm_per_s = 1000.0);
        sut.torque(&Vector3::zeros(), 0).expect("zero");
        // 1.15 N m in one period: 1150 N m/s.
        let err = sut
            .torque(&Vector3::new(1.15, 0.0, 0.0), MS)
            .expect_err("1150 N m/s above 1000");
        assert!(
            err.contains("safety.motion.torque_rate_max_nm_per_s"),
            "{err}"
        );
        // The default (20 000 N m/s) lets the check's default pulse through.
        let mut sut = limits(|_| {});
        sut.torque(&Vector3::zeros(), 0).expect("zero");
        sut.torque(&Vector3::new(1.15, 0.0, 0.0), MS)
            .expect("the default pulse");
    }

    #[test]
    fn when_a_pulse_takes_a_joint_past_a_soft_limit_or_too_fast_expect_the_check_stopped() {
        let mut sut = limits(|c| c.safety.motion.q_max_rad = [0.5; 3]);
        sut.reading(&Vector3::new(0.4, 0.0, 0.0), 0)
            .expect("inside");
        let err = sut
            .reading(&Vector3::new(0.6, 0.0, 0.0), MS)
            .expect_err("past 0.5 rad");
        assert!(err.contains("safety.motion.q_max_rad[0]"), "{err}");
        let mut sut = limits(|_| {});
        sut.reading(&Vector3::zeros(), 0).expect("at rest");
        let err = sut
            .reading(&Vector3::new(0.0, 0.05, 0.0), MS)
            .expect_err("50 rad/s above 40");
        assert!(err.contains("safety.motion.qdot_max_radps"), "{err}");
    }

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
