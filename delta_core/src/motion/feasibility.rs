//! Feasible before any torque: every motion (the paper's ellipse too) is sampled at the
//! control period over its duration and checked against the robot's limits before the
//! processes start.
//!
//! At every sample `t_k = k period`:
//!
//! - **workspace**: the reference has an inverse kinematics and a regular Jacobian there;
//! - **position**: every joint within the soft joint limits (`safety.motion.q_min_rad`,
//!   `q_max_rad`: the gate's);
//! - **speed**, **acceleration**: every `|qdot_i|` within `motion.max_joint_speed_rad_s`,
//!   every `|qddot_i|` within `motion.max_joint_accel_rad_s2` (the task's bounds: the
//!   approach's, `approach.max_*`, are meant for a slow move and are ~100x too tight for a
//!   task; see `crate::config` `[motion]` for the figures);
//! - **torque**: the nominal inverse dynamics `tau = M(q) qddot + C(q, qdot) qdot + G(q)`
//!   (paper eq. 23, [`DeltaModel::inverse_dynamics`]) with the motion's payload at that time
//!   added to the plate's lumped mass `m_tp` (a point mass at the plate centre, as the
//!   model's plate), every `|tau_i|` within `motion.torque_budget x safety.torque_limit_nm`.
//!
//! The check is a function of a sampler (`t -> JointRef`) and a payload at time
//! (`t -> kg`), so any motion can use it (another engineer's excitation motion too). Its
//! [`FeasibilityReport`] has the peaks per joint against each limit and every violation:
//! consecutive samples beyond the same limit on the same joint form one violation (an
//! excursion), reported with its worst sample (time, Cartesian point, value) and its span.
//! What is checked is what the samples show: a peak between two samples is not seen (the
//! loop sees the same samples).
//!
//! [`fastest`] finds the shortest cycle that stays within the torque budget: the motion
//! time-scaled by `k` (`q(k t)`, `k qdot(k t)`, `k^2 qddot(k t)`: for a planned path the same
//! as planning under `v k`, `a k^2`, `j k^3`), bisected on `k`.

use std::fmt;

use super::{JointRef, MotionError, arr};
use crate::config::StackConfig;
use crate::dynamics::DeltaModel;
use crate::kinematics::KinematicsError;
use crate::params::THETA_M_TP;

/// The longest span the check samples of a motion that repeats or holds, s (the ellipse
/// over `run.duration_s` up to this; each stroke after it repeats one already checked, at
/// another phase of the sampling).
pub const MAX_REPEATING_CHECK_S: f64 = 60.0;

/// Most samples one check takes (a span beyond `MAX_CHECK_SAMPLES` periods is refused:
/// at about 1 us a sample, 10 million are 10 s of planning).
pub const MAX_CHECK_SAMPLES: u64 = 10_000_000;

/// Most violations a report keeps (the rest are counted in
/// [`FeasibilityReport::violations_omitted`]).
pub const MAX_REPORTED_VIOLATIONS: usize = 1000;

/// The bracket of [`fastest`]'s time scaling: from `1 / FASTEST_MAX_SCALE` to
/// `FASTEST_MAX_SCALE` times the motion's own speed.
pub const FASTEST_MAX_SCALE: f64 = 64.0;

/// [`fastest`] stops when the bracket of the scaling is this narrow (relative): the cycle
/// time to 0.01 %.
pub const FASTEST_REL_TOL: f64 = 1e-4;

/// The limits of the check.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeasibilityLimits {
    /// Soft lower joint limits, rad (`safety.motion.q_min_rad`).
    pub q_min_rad: [f64; 3],
    /// Soft upper joint limits, rad (`safety.motion.q_max_rad`).
    pub q_max_rad: [f64; 3],
    /// rad/s (`motion.max_joint_speed_rad_s`).
    pub max_joint_speed_rad_s: f64,
    /// rad/s^2 (`motion.max_joint_accel_rad_s2`).
    pub max_joint_accel_rad_s2: f64,
    /// The gate's torque limit, N m (`safety.torque_limit_nm`).
    pub torque_limit_nm: f64,
    /// The fraction of it the nominal inverse dynamics may use (`motion.torque_budget`).
    pub torque_budget: f64,
}

impl FeasibilityLimits {
    /// The limits of a (validated) configuration.
    pub fn from_config(cfg: &StackConfig) -> Self {
        Self {
            q_min_rad: cfg.safety.motion.q_min_rad,
            q_max_rad: cfg.safety.motion.q_max_rad,
            max_joint_speed_rad_s: cfg.motion.max_joint_speed_rad_s,
            max_joint_accel_rad_s2: cfg.motion.max_joint_accel_rad_s2,
            torque_limit_nm: cfg.safety.torque_limit_nm,
            torque_budget: cfg.motion.torque_budget,
        }
    }

    /// The torque the nominal inverse dynamics may use, N m.
    pub fn torque_allowed_nm(&self) -> f64 {
        self.torque_budget * self.torque_limit_nm
    }
}

/// A quantity the check bounds per joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Quantity {
    /// Joint angle against the soft limits.
    Position,
    /// `|qdot|`.
    Speed,
    /// `|qddot|`.
    Accel,
    /// `|tau|` of the nominal inverse dynamics.
    Torque,
}

impl Quantity {
    /// Its name in messages.
    pub fn name(self) -> &'static str {
        match self {
            Self::Position => "position",
            Self::Speed => "speed",
            Self::Accel => "acceleration",
            Self::Torque => "torque",
        }
    }

    /// Its unit.
    pub fn unit(self) -> &'static str {
        match self {
            Self::Position => "rad",
            Self::Speed => "rad/s",
            Self::Accel => "rad/s^2",
            Self::Torque => "N m",
        }
    }

    /// The configuration key of its limit.
    pub fn key(self) -> &'static str {
        match self {
            Self::Position => "safety.motion.q_min_rad / q_max_rad",
            Self::Speed => "motion.max_joint_speed_rad_s",
            Self::Accel => "motion.max_joint_accel_rad_s2",
            Self::Torque => "motion.torque_budget x safety.torque_limit_nm",
        }
    }
}

/// What a violation is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ViolationKind {
    /// The reference has no inverse kinematics (or a singular Jacobian).
    Workspace {
        /// What the kinematics said.
        reason: KinematicsError,
    },
    /// A joint's quantity beyond its limit.
    Limit {
        /// Which quantity.
        quantity: Quantity,
        /// 0-based joint.
        joint: usize,
        /// The worst value (signed: an angle, a speed, an acceleration, a torque).
        value: f64,
        /// The limit it crossed (for a position, the bound on its side; otherwise the
        /// magnitude allowed).
        limit: f64,
    },
}

/// One violation: consecutive samples beyond the same limit (or outside the workspace).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Violation {
    /// What is violated, by how much.
    pub kind: ViolationKind,
    /// Time of the worst sample, s (motion time).
    pub t_s: f64,
    /// The Cartesian reference point at `t_s`, m (world frame).
    pub x_m: [f64; 3],
    /// First violating sample, s.
    pub from_s: f64,
    /// Last violating sample, s.
    pub to_s: f64,
    /// How many samples.
    pub samples: u64,
}

impl fmt::Display for Violation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let [x, y, z] = self.x_m;
        write!(f, "t = {:.4} s at ({x:.4}, {y:.4}, {z:.4}) m: ", self.t_s)?;
        match self.kind {
            ViolationKind::Workspace { reason } => {
                write!(f, "outside the workspace ({reason})")?;
            }
            ViolationKind::Limit {
                quantity,
                joint,
                value,
                limit,
            } => {
                let u = quantity.unit();
                let what = if quantity == Quantity::Position {
                    if value < limit { "below" } else { "above" }
                } else {
                    "beyond"
                };
                write!(
                    f,
                    "joint {} {} {value:.4} {u} {what} the limit {}{limit:.4} {u} ({})",
                    joint + 1,
                    quantity.name(),
                    if quantity == Quantity::Position {
                        ""
                    } else {
                        "+-"
                    },
                    quantity.key()
                )?;
            }
        }
        if self.samples > 1 {
            write!(
                f,
                ", from {:.4} to {:.4} s ({} samples)",
                self.from_s, self.to_s, self.samples
            )?;
        }
        Ok(())
    }
}

/// A peak: the largest magnitude and when it happened.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Peak {
    /// The largest `|value|`.
    pub value: f64,
    /// Motion time of the first sample with it, s.
    pub t_s: f64,
}

impl Peak {
    fn update(&mut self, v: f64, t_s: f64) {
        if v.abs() > self.value {
            self.value = v.abs();
            self.t_s = t_s;
        }
    }
}

/// The check of the motion of a run of `cfg` ([`crate::motion::of_run`]) against the limits
/// of `cfg` ([`FeasibilityLimits::from_config`]), with the controllers' nominal model (the
/// identified one with a `[model]` section: `ModelConfig::delta_model`), sampled at the
/// control period over the motion (a repeating one over `run.duration_s`, at most
/// [`MAX_REPEATING_CHECK_S`]).
pub fn check_run(cfg: &StackConfig) -> Result<FeasibilityReport, MotionError> {
    let motion = crate::motion::of_run(cfg)?;
    let model = crate::dynamics::DeltaModel::new(&cfg.robot);
    motion.check_feasibility(
        cfg.run.duration_s,
        cfg.period_s(),
        &model,
        &FeasibilityLimits::from_config(cfg),
    )
}

/// The result of a check: the peaks against each limit, every violation.
#[derive(Debug, Clone, PartialEq)]
pub struct FeasibilityReport {
    /// The span sampled, s.
    pub duration_s: f64,
    /// The sampling period, s.
    pub period_s: f64,
    /// Samples taken.
    pub samples: u64,
    /// The limits checked against.
    pub limits: FeasibilityLimits,
    /// Lowest angle per joint, rad (`value` holds the angle itself, signed).
    pub q_low_rad: [Peak; 3],
    /// Highest angle per joint, rad (signed).
    pub q_high_rad: [Peak; 3],
    /// Peak `|qdot|` per joint, rad/s.
    pub speed_rad_s: [Peak; 3],
    /// Peak `|qddot|` per joint, rad/s^2.
    pub accel_rad_s2: [Peak; 3],
    /// Peak `|tau|` per joint, N m.
    pub torque_nm: [Peak; 3],
    /// Every violation, in time order (at most [`MAX_REPORTED_VIOLATIONS`]).
    pub violations: Vec<Violation>,
    /// Violations beyond [`MAX_REPORTED_VIOLATIONS`], counted only.
    pub violations_omitted: u64,
}

impl FeasibilityReport {
    /// No violation.
    pub fn feasible(&self) -> bool {
        self.violations.is_empty() && self.violations_omitted == 0
    }

    /// Whether the only violations are of the joint speed or acceleration bounds (what
    /// [`fastest`] does not bound).
    fn within_torque_and_workspace(&self) -> bool {
        self.violations_omitted == 0
            && self.violations.iter().all(|v| {
                matches!(
                    v.kind,
                    ViolationKind::Limit {
                        quantity: Quantity::Speed | Quantity::Accel,
                        ..
                    }
                )
            })
    }

    /// The refusal of an infeasible motion: one line per violation (time, point, joint,
    /// quantity, value, limit); `None` when feasible.
    pub fn refusal(&self) -> Option<String> {
        if self.feasible() {
            return None;
        }
        let mut s = format!(
            "the motion is not feasible: {} violation{} in {:.3} s sampled every {} s",
            self.violations.len() as u64 + self.violations_omitted,
            if self.violations.len() == 1 { "" } else { "s" },
            self.duration_s,
            self.period_s
        );
        for v in &self.violations {
            s.push_str("\n  ");
            s.push_str(&v.to_string());
        }
        if self.violations_omitted > 0 {
            s.push_str(&format!(
                "\n  ... and {} more (the first {MAX_REPORTED_VIOLATIONS} are listed)",
                self.violations_omitted
            ));
        }
        Some(s)
    }
}

impl fmt::Display for FeasibilityReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let l = &self.limits;
        writeln!(
            f,
            "{:.3} s, {} samples every {} s: {}",
            self.duration_s,
            self.samples,
            self.period_s,
            if self.feasible() {
                "feasible"
            } else {
                "NOT feasible"
            }
        )?;
        for j in 0..3 {
            writeln!(
                f,
                "  joint {}: q [{:.3}, {:.3}] rad of [{}, {}]; speed {:.2} of {} rad/s; \
                 accel {:.1} of {} rad/s^2; torque {:.2} of {:.2} N m",
                j + 1,
                self.q_low_rad[j].value,
                self.q_high_rad[j].value,
                l.q_min_rad[j],
                l.q_max_rad[j],
                self.speed_rad_s[j].value,
                l.max_joint_speed_rad_s,
                self.accel_rad_s2[j].value,
                l.max_joint_accel_rad_s2,
                self.torque_nm[j].value,
                l.torque_allowed_nm()
            )?;
        }
        if let Some(r) = self.refusal() {
            writeln!(f, "{r}")?;
        }
        Ok(())
    }
}

/// An excursion being followed: one per (quantity, joint) and one for the workspace.
#[derive(Debug, Clone, Copy)]
struct Open {
    v: Violation,
    /// The magnitude by which the worst sample exceeds its limit (to pick the worst).
    excess: f64,
}

/// The slots of [`Open`]: the workspace, then `quantity x joint`.
const SLOTS: usize = 1 + 4 * 3;

fn slot(q: Quantity, joint: usize) -> usize {
    let base = match q {
        Quantity::Position => 0,
        Quantity::Speed => 1,
        Quantity::Accel => 2,
        Quantity::Torque => 3,
    };
    1 + base * 3 + joint
}

/// Collects excursions into violations.
struct Collector {
    open: [Option<Open>; SLOTS],
    done: Vec<Violation>,
    omitted: u64,
}

impl Collector {
    fn new() -> Self {
        Self {
            open: [None; SLOTS],
            done: Vec::new(),
            omitted: 0,
        }
    }

    /// This sample violates `slot` (`excess` > 0 how far).
    fn hit(&mut self, slot: usize, kind: ViolationKind, excess: f64, t_s: f64, x_m: [f64; 3]) {
        match &mut self.open[slot] {
            Some(o) => {
                o.v.to_s = t_s;
                o.v.samples += 1;
                if excess > o.excess {
                    o.excess = excess;
                    o.v.kind = kind;
                    o.v.t_s = t_s;
                    o.v.x_m = x_m;
                }
            }
            None => {
                self.open[slot] = Some(Open {
                    v: Violation {
                        kind,
                        t_s,
                        x_m,
                        from_s: t_s,
                        to_s: t_s,
                        samples: 1,
                    },
                    excess,
                });
            }
        }
    }

    /// This sample is outside the workspace: a workspace violation, and no joint quantity
    /// to continue an excursion with (they end).
    fn outside(&mut self, kind: ViolationKind, t_s: f64, x_m: [f64; 3]) {
        self.hit(0, kind, 1.0, t_s, x_m);
        for s in 1..SLOTS {
            self.clear(s);
        }
    }

    /// This sample does not violate `slot`: an excursion there ends.
    fn clear(&mut self, slot: usize) {
        if let Some(o) = self.open[slot].take() {
            self.push(o.v);
        }
    }

    fn push(&mut self, v: Violation) {
        if self.done.len() < MAX_REPORTED_VIOLATIONS {
            self.done.push(v);
        } else {
            self.omitted += 1;
        }
    }

    fn finish(mut self) -> (Vec<Violation>, u64) {
        for s in 0..SLOTS {
            self.clear(s);
        }
        self.done
            .sort_by(|a, b| a.from_s.total_cmp(&b.from_s).then(a.t_s.total_cmp(&b.t_s)));
        (self.done, self.omitted)
    }
}

/// Checks the motion sampled by `sample` (`t_s -> JointRef`; an
/// [`MotionError::OutOfWorkspace`] is a workspace violation, any other error is returned),
/// carrying `payload_kg_at(t_s)` on the plate, every `period_s` from 0 to `duration_s`
/// (both included), against `limits` with the nominal `model`.
pub fn check<S, P>(
    mut sample: S,
    mut payload_kg_at: P,
    duration_s: f64,
    period_s: f64,
    model: &DeltaModel,
    limits: &FeasibilityLimits,
) -> Result<FeasibilityReport, MotionError>
where
    S: FnMut(f64) -> Result<JointRef, MotionError>,
    P: FnMut(f64) -> f64,
{
    if !(period_s.is_finite() && period_s > 0.0) {
        return Err(MotionError::InvalidParameter {
            key: "period_s",
            reason: "must be a finite number > 0",
        });
    }
    if !(duration_s.is_finite() && duration_s >= 0.0) {
        return Err(MotionError::InvalidParameter {
            key: "duration_s",
            reason: "must be a finite number >= 0",
        });
    }
    let steps = (duration_s / period_s).ceil();
    if steps >= MAX_CHECK_SAMPLES as f64 {
        return Err(MotionError::InvalidParameter {
            key: "duration_s",
            reason: "too many samples for the feasibility check (see MAX_CHECK_SAMPLES)",
        });
    }
    let steps = steps as u64;
    let tau_allowed = limits.torque_allowed_nm();
    let mut c = Collector::new();
    let mut r = FeasibilityReport {
        duration_s,
        period_s,
        samples: 0,
        limits: *limits,
        q_low_rad: [Peak {
            value: f64::INFINITY,
            t_s: 0.0,
        }; 3],
        q_high_rad: [Peak {
            value: f64::NEG_INFINITY,
            t_s: 0.0,
        }; 3],
        speed_rad_s: [Peak::default(); 3],
        accel_rad_s2: [Peak::default(); 3],
        torque_nm: [Peak::default(); 3],
        violations: Vec::new(),
        violations_omitted: 0,
    };
    for k in 0..=steps {
        let t_s = (k as f64 * period_s).min(duration_s);
        r.samples += 1;
        let j = match sample(t_s) {
            Ok(j) => j,
            Err(MotionError::OutOfWorkspace { x_m, reason, .. }) => {
                c.outside(ViolationKind::Workspace { reason }, t_s, x_m);
                continue;
            }
            Err(e) => return Err(e),
        };
        let x_m = arr(&j.x_m);
        let mut m = *model;
        m.theta[THETA_M_TP] += payload_kg_at(t_s);
        let tau = match m.inverse_dynamics(&j.q_rad, &j.qd_radps, &j.qdd_radps2) {
            Ok(tau) => tau,
            Err(reason) => {
                c.outside(ViolationKind::Workspace { reason }, t_s, x_m);
                continue;
            }
        };
        c.clear(0);
        for i in 0..3 {
            let q = j.q_rad[i];
            if q < r.q_low_rad[i].value {
                r.q_low_rad[i] = Peak { value: q, t_s };
            }
            if q > r.q_high_rad[i].value {
                r.q_high_rad[i] = Peak { value: q, t_s };
            }
            r.speed_rad_s[i].update(j.qd_radps[i], t_s);
            r.accel_rad_s2[i].update(j.qdd_radps2[i], t_s);
            r.torque_nm[i].update(tau[i], t_s);

            let (lo, hi) = (limits.q_min_rad[i], limits.q_max_rad[i]);
            let position = if q < lo {
                Some((lo, lo - q))
            } else if q > hi {
                Some((hi, q - hi))
            } else {
                None
            };
            let checks = [
                (Quantity::Position, q, position),
                (
                    Quantity::Speed,
                    j.qd_radps[i],
                    beyond(j.qd_radps[i], limits.max_joint_speed_rad_s),
                ),
                (
                    Quantity::Accel,
                    j.qdd_radps2[i],
                    beyond(j.qdd_radps2[i], limits.max_joint_accel_rad_s2),
                ),
                (Quantity::Torque, tau[i], beyond(tau[i], tau_allowed)),
            ];
            for (quantity, value, over) in checks {
                let s = slot(quantity, i);
                match over {
                    Some((limit, excess)) => c.hit(
                        s,
                        ViolationKind::Limit {
                            quantity,
                            joint: i,
                            value,
                            limit,
                        },
                        excess,
                        t_s,
                        x_m,
                    ),
                    None => c.clear(s),
                }
            }
        }
    }
    // A motion with no regular sample has no peaks: report zeros, not infinities.
    for i in 0..3 {
        for p in [&mut r.q_low_rad[i], &mut r.q_high_rad[i]] {
            if !p.value.is_finite() {
                p.value = 0.0;
            }
        }
    }
    (r.violations, r.violations_omitted) = c.finish();
    Ok(r)
}

/// `Some((limit, excess))` when `|v| > limit`.
fn beyond(v: f64, limit: f64) -> Option<(f64, f64)> {
    (v.abs() > limit).then_some((limit, v.abs() - limit))
}

/// The answer of [`fastest`].
#[derive(Debug, Clone, PartialEq)]
pub struct Fastest {
    /// The time scaling found: the motion runs `scale` times faster than planned.
    pub scale: f64,
    /// The cycle as planned, s.
    pub cycle_s: f64,
    /// The shortest cycle within the torque budget, s (`cycle_s / scale`).
    pub fastest_cycle_s: f64,
    /// The check of the motion at that scaling (over one cycle): within the torque budget
    /// and the workspace; whether it is also within the joint speed and acceleration bounds
    /// it says.
    pub report: FeasibilityReport,
}

/// The search of [`fastest`] over any family of motions indexed by a speed-up `k > 0`:
/// `check_at(k)` checks the motion run `k` times faster (time-scaled, or planned again under
/// scaled limits). Returns the largest `k` within the torque budget and the workspace (a
/// report with joint speed or acceleration violations counts as within: those bounds are
/// the configuration's, and the report says whether they hold too), and its report.
/// Doubling (or halving) from `k = 1` brackets it within
/// `[1 / FASTEST_MAX_SCALE, FASTEST_MAX_SCALE]`, then bisection to [`FASTEST_REL_TOL`]; it
/// assumes the torque grows with the speed (true where the inertial torque dominates
/// gravity's). Errors: the motion leaves the workspace or the soft joint limits at `k = 1`
/// (no scaling changes that), or it is beyond the budget even `FASTEST_MAX_SCALE` times
/// slower.
pub fn fastest_by<F>(mut check_at: F) -> Result<(f64, FeasibilityReport), MotionError>
where
    F: FnMut(f64) -> Result<FeasibilityReport, MotionError>,
{
    let first = check_at(1.0)?;
    let static_bad = first.violations.iter().any(|v| {
        matches!(
            v.kind,
            ViolationKind::Workspace { .. }
                | ViolationKind::Limit {
                    quantity: Quantity::Position,
                    ..
                }
        )
    });
    if static_bad {
        return Err(MotionError::InvalidParameter {
            key: "motion",
            reason: "leaves the workspace or the soft joint limits: no time scaling helps",
        });
    }
    let (mut lo, mut hi, mut lo_report) = if first.within_torque_and_workspace() {
        let (mut lo, mut lo_report) = (1.0, first);
        let mut k = 2.0;
        loop {
            let r = check_at(k)?;
            if !r.within_torque_and_workspace() {
                break (lo, k, lo_report);
            }
            (lo, lo_report) = (k, r);
            if k >= FASTEST_MAX_SCALE {
                break (lo, k, lo_report);
            }
            k *= 2.0;
        }
    } else {
        let (mut k, mut hi) = (0.5, 1.0);
        loop {
            let r = check_at(k)?;
            if r.within_torque_and_workspace() {
                break (k, hi, r);
            }
            if k <= 1.0 / FASTEST_MAX_SCALE {
                return Err(MotionError::InvalidParameter {
                    key: "motion.torque_budget",
                    reason: "exceeded even at 1/64 of the motion's speed",
                });
            }
            hi = k;
            k *= 0.5;
        }
    };
    while hi - lo > FASTEST_REL_TOL * lo && lo < FASTEST_MAX_SCALE {
        let mid = 0.5 * (lo + hi);
        let r = check_at(mid)?;
        if r.within_torque_and_workspace() {
            lo = mid;
            lo_report = r;
        } else {
            hi = mid;
        }
    }
    Ok((lo, lo_report))
}

/// The shortest cycle that stays within the torque budget, by time scaling: the largest
/// `k` ([`fastest_by`]) such that the motion (`sample`, `payload_kg_at`) over one cycle of
/// `cycle_s`, run as `q(k t)`, `k qdot(k t)`, `k^2 qddot(k t)` and sampled every
/// `period_s`, is within the torque budget and the workspace. Every time scales, a dwell's
/// too (`crate::motion::Motion::fastest` plans a path again instead, keeping its dwells).
pub fn fastest<S, P>(
    mut sample: S,
    mut payload_kg_at: P,
    cycle_s: f64,
    period_s: f64,
    model: &DeltaModel,
    limits: &FeasibilityLimits,
) -> Result<Fastest, MotionError>
where
    S: FnMut(f64) -> Result<JointRef, MotionError>,
    P: FnMut(f64) -> f64,
{
    if !(cycle_s.is_finite() && cycle_s > 0.0) {
        return Err(MotionError::InvalidParameter {
            key: "cycle_s",
            reason: "must be a finite number > 0",
        });
    }
    let (scale, report) = fastest_by(|k| {
        check(
            |t| {
                sample(k * t).map(|j| JointRef {
                    qd_radps: j.qd_radps * k,
                    qdd_radps2: j.qdd_radps2 * (k * k),
                    ..j
                })
            },
            |t| payload_kg_at(k * t),
            cycle_s / k,
            period_s,
            model,
            limits,
        )
    })?;
    Ok(Fastest {
        scale,
        cycle_s,
        fastest_cycle_s: cycle_s / scale,
        report,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{ScenarioKind, StackConfig};
    use crate::motion::Motion;
    use crate::params::RobotParams;

    fn cfg() -> StackConfig {
        StackConfig::default()
    }

    fn ellipse(scenario: ScenarioKind) -> Motion {
        let c = cfg();
        Motion::paper(&c.trajectory, scenario, &c.robot).unwrap()
    }

    fn report(m: &Motion, limits: &FeasibilityLimits) -> FeasibilityReport {
        let model = DeltaModel::new(&RobotParams::paper());
        m.check_feasibility(2.0, 1e-3, &model, limits).unwrap()
    }

    fn limit_violations(r: &FeasibilityReport, q: Quantity) -> Vec<(Violation, usize, f64, f64)> {
        r.violations
            .iter()
            .filter_map(|v| match v.kind {
                ViolationKind::Limit {
                    quantity,
                    joint,
                    value,
                    limit,
                } if quantity == q => Some((*v, joint, value, limit)),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn when_the_papers_ellipse_runs_at_2_5_g_or_10_g_with_the_defaults_expect_feasible() {
        let limits = FeasibilityLimits::from_config(&cfg());
        for scenario in [ScenarioKind::Nominal, ScenarioKind::HighSpeed] {
            let sut = report(&ellipse(scenario), &limits);
            assert!(sut.feasible(), "{scenario:?}: {sut}");
            assert_eq!(sut.refusal(), None);
            assert_eq!(sut.samples, 2001);
            // Joint 2 and 3 are the busy ones (the ellipse lies in the x-z plane).
            assert!(sut.torque_nm[1].value > 1.0 && sut.speed_rad_s[1].value > 1.0);
        }
        // At 10 G: about 13 rad/s, 530 rad/s^2 and 6.8 N m (config/motion.rs's figures).
        let r = report(&ellipse(ScenarioKind::HighSpeed), &limits);
        assert!((12.0..14.0).contains(&r.speed_rad_s[1].value), "{r}");
        assert!((500.0..550.0).contains(&r.accel_rad_s2[1].value), "{r}");
        assert!((6.0..7.5).contains(&r.torque_nm[1].value), "{r}");
    }

    #[test]
    fn when_a_joint_speed_limit_is_exceeded_expect_every_excursion_with_its_fields() {
        let mut limits = FeasibilityLimits::from_config(&cfg());
        limits.max_joint_speed_rad_s = 10.0;
        let m = ellipse(ScenarioKind::HighSpeed);
        let sut = report(&m, &limits);
        assert!(!sut.feasible());
        let v = limit_violations(&sut, Quantity::Speed);
        // Every stroke of 0.165 s in 2 s crosses it on joints 2 and 3.
        assert!(v.len() >= 20, "{}", v.len());
        for (viol, joint, value, limit) in v {
            assert!(joint == 1 || joint == 2);
            assert_eq!(limit, 10.0);
            assert!(value.abs() > 10.0);
            assert!(viol.from_s <= viol.t_s && viol.t_s <= viol.to_s);
            // The point is the reference's at that time, the value the reference's speed.
            let at = m.joint(viol.t_s).unwrap();
            assert_eq!(viol.x_m, arr(&at.x_m));
            assert_eq!(value, at.qd_radps[joint]);
            assert_eq!(
                sut.speed_rad_s[joint].value,
                sut.speed_rad_s[joint].value.abs()
            );
            assert!(value.abs() <= sut.speed_rad_s[joint].value);
        }
        let msg = sut.refusal().unwrap();
        let first = sut.violations[0];
        assert!(msg.contains(&format!("t = {:.4} s", first.t_s)), "{msg}");
        assert!(
            msg.contains("joint 2 speed") || msg.contains("joint 3 speed"),
            "{msg}"
        );
        assert!(
            msg.contains("+-10.0000 rad/s (motion.max_joint_speed_rad_s)"),
            "{msg}"
        );
        assert!(msg.contains("samples)"), "{msg}");
        assert_eq!(msg.lines().count(), sut.violations.len() + 1);
    }

    #[test]
    fn when_the_acceleration_or_torque_is_beyond_its_limit_expect_that_quantity_named() {
        let m = ellipse(ScenarioKind::HighSpeed);
        let mut limits = FeasibilityLimits::from_config(&cfg());
        limits.max_joint_accel_rad_s2 = 300.0;
        let sut = report(&m, &limits);
        let v = limit_violations(&sut, Quantity::Accel);
        assert!(!v.is_empty() && v.iter().all(|x| x.3 == 300.0 && x.2.abs() > 300.0));
        assert!(
            sut.refusal()
                .unwrap()
                .contains("motion.max_joint_accel_rad_s2")
        );

        let mut limits = FeasibilityLimits::from_config(&cfg());
        limits.torque_budget = 0.2;
        let sut = report(&m, &limits);
        let v = limit_violations(&sut, Quantity::Torque);
        assert!(!v.is_empty(), "{sut}");
        for (_, _, value, limit) in v {
            assert!((limit - 0.2 * 23.0).abs() < 1e-12 && value.abs() > limit);
        }
        assert!(limit_violations(&sut, Quantity::Speed).is_empty());
    }

    #[test]
    fn when_a_joint_leaves_its_soft_limits_expect_the_bound_on_its_side() {
        let mut limits = FeasibilityLimits::from_config(&cfg());
        limits.q_max_rad[1] = 0.0;
        limits.q_min_rad[2] = -0.5;
        let sut = report(&ellipse(ScenarioKind::Nominal), &limits);
        let v = limit_violations(&sut, Quantity::Position);
        assert!(v.iter().any(|x| x.1 == 1 && x.3 == 0.0 && x.2 > 0.0));
        assert!(v.iter().any(|x| x.1 == 2 && x.3 == -0.5 && x.2 < -0.5));
        let msg = sut.refusal().unwrap();
        assert!(msg.contains("above the limit 0.0000 rad"), "{msg}");
        assert!(msg.contains("below the limit -0.5000 rad"), "{msg}");
    }

    #[test]
    fn when_the_sampler_leaves_the_workspace_expect_one_violation_for_the_span() {
        let m = ellipse(ScenarioKind::Nominal);
        let model = DeltaModel::new(&RobotParams::paper());
        let limits = FeasibilityLimits::from_config(&cfg());
        let sut = check(
            |t| {
                if (0.5..=0.6).contains(&t) {
                    Err(MotionError::OutOfWorkspace {
                        t_s: t,
                        x_m: [0.9, 0.0, -0.4],
                        reason: KinematicsError::Unreachable { arm: 1 },
                    })
                } else {
                    m.joint(t)
                }
            },
            |_| 0.0,
            1.0,
            1e-3,
            &model,
            &limits,
        )
        .unwrap();
        assert_eq!(sut.violations.len(), 1, "{sut}");
        let v = sut.violations[0];
        assert!(matches!(v.kind, ViolationKind::Workspace { .. }));
        assert_eq!(v.x_m, [0.9, 0.0, -0.4]);
        assert!((v.from_s - 0.5).abs() < 1e-9 && (v.to_s - 0.6).abs() < 1e-9);
        assert!(v.samples >= 100);
        assert!(sut.refusal().unwrap().contains("outside the workspace"));
        // Any other error is the caller's.
        let e = check(
            |_| Err(MotionError::InvalidTime),
            |_| 0.0,
            1.0,
            1e-3,
            &model,
            &limits,
        );
        assert_eq!(e, Err(MotionError::InvalidTime));
    }

    #[test]
    fn when_a_payload_is_carried_expect_it_in_the_torque() {
        let m = ellipse(ScenarioKind::HighSpeed);
        let robot = RobotParams::paper();
        let model = DeltaModel::new(&robot);
        let limits = FeasibilityLimits::from_config(&cfg());
        let run = |kg: f64| check(|t| m.joint(t), |_| kg, 0.33, 1e-3, &model, &limits).unwrap();
        let (light, heavy) = (run(0.0), run(0.5));
        // By hand at the peak: the model with m_tp + 0.5 kg.
        let t = heavy.torque_nm[1].t_s;
        let j = m.joint(t).unwrap();
        let mut loaded = model;
        loaded.theta[THETA_M_TP] += 0.5;
        let tau = loaded
            .inverse_dynamics(&j.q_rad, &j.qd_radps, &j.qdd_radps2)
            .unwrap();
        assert_eq!(heavy.torque_nm[1].value, tau[1].abs());
        assert!(heavy.torque_nm[1].value > 1.5 * light.torque_nm[1].value);
    }

    #[test]
    fn when_violations_are_many_expect_the_list_capped_and_the_rest_counted() {
        let m = ellipse(ScenarioKind::Nominal);
        let model = DeltaModel::new(&RobotParams::paper());
        let limits = FeasibilityLimits::from_config(&cfg());
        let n = 2 * MAX_REPORTED_VIOLATIONS + 200;
        let sut = check(
            |t| {
                let k = (t * 1e3).round() as u64;
                if k.is_multiple_of(2) {
                    Err(MotionError::OutOfWorkspace {
                        t_s: t,
                        x_m: [1.0, 0.0, 0.0],
                        reason: KinematicsError::Singular,
                    })
                } else {
                    m.joint(t)
                }
            },
            |_| 0.0,
            n as f64 * 1e-3,
            1e-3,
            &model,
            &limits,
        )
        .unwrap();
        assert_eq!(sut.violations.len(), MAX_REPORTED_VIOLATIONS);
        assert_eq!(
            sut.violations.len() as u64 + sut.violations_omitted,
            n as u64 / 2 + 1
        );
        assert!(
            sut.refusal()
                .unwrap()
                .contains("more (the first 1000 are listed)")
        );
    }

    #[test]
    fn when_the_check_is_asked_the_impossible_expect_an_error_not_a_panic() {
        let m = ellipse(ScenarioKind::Nominal);
        let model = DeltaModel::new(&RobotParams::paper());
        let limits = FeasibilityLimits::from_config(&cfg());
        for (d, p) in [
            (1.0, 0.0),
            (1.0, f64::NAN),
            (f64::INFINITY, 1e-3),
            (-1.0, 1e-3),
            (1e9, 1e-3),
        ] {
            assert!(
                check(|t| m.joint(t), |_| 0.0, d, p, &model, &limits).is_err(),
                "{d} {p}"
            );
        }
    }

    #[test]
    fn when_the_fastest_cycle_is_found_expect_the_torque_budget_just_reached() {
        let model = DeltaModel::new(&RobotParams::paper());
        let limits = FeasibilityLimits::from_config(&cfg());
        let allowed = limits.torque_allowed_nm();
        for m in [
            ellipse(ScenarioKind::Nominal),
            Motion::pick_place(&cfg().motion, &RobotParams::paper()).unwrap(),
        ] {
            let sut = m.fastest(1e-3, &model, &limits).unwrap().unwrap();
            let peak = sut
                .report
                .torque_nm
                .iter()
                .map(|p| p.value)
                .fold(0.0, f64::max);
            assert!(
                peak <= allowed && peak > allowed * (1.0 - 1e-2),
                "{}: {peak}",
                m.name()
            );
            assert!(sut.scale > 1.0 && sut.fastest_cycle_s < sut.cycle_s);
            assert!(sut.report.within_torque_and_workspace());
        }
        // The two 10 G and 2.5 G ellipses are the same path: the same fastest period.
        let a = ellipse(ScenarioKind::Nominal)
            .fastest(1e-3, &model, &limits)
            .unwrap()
            .unwrap();
        let b = ellipse(ScenarioKind::HighSpeed)
            .fastest(1e-3, &model, &limits)
            .unwrap()
            .unwrap();
        assert!((a.fastest_cycle_s / b.fastest_cycle_s - 1.0).abs() < 1e-2);
    }

    #[test]
    fn when_a_path_is_planned_faster_expect_the_same_as_time_scaling_it() {
        // Without dwells, planning under v k, a k^2, j k^3 is the path time-scaled by k.
        let mut c = cfg();
        c.motion.pick_place.dwell_s = 0.0;
        c.motion.pick_place.payload_kg = 0.0;
        let m = Motion::pick_place(&c.motion, &c.robot).unwrap();
        let model = DeltaModel::new(&c.robot);
        let limits = FeasibilityLimits::from_config(&c);
        let replanned = m.fastest(1e-3, &model, &limits).unwrap().unwrap();
        let cycle = m.cycles()[0].cycle_time_s();
        let scaled = fastest(|t| m.joint(t), |_| 0.0, cycle, 1e-3, &model, &limits).unwrap();
        assert!(
            (replanned.scale / scaled.scale - 1.0).abs() < 5e-3,
            "{replanned:?} {scaled:?}"
        );
        assert!((replanned.fastest_cycle_s / scaled.fastest_cycle_s - 1.0).abs() < 5e-3);
    }

    #[test]
    fn when_the_motion_leaves_the_soft_limits_expect_no_fastest() {
        let model = DeltaModel::new(&RobotParams::paper());
        let mut limits = FeasibilityLimits::from_config(&cfg());
        limits.q_max_rad = [0.0; 3];
        assert!(
            ellipse(ScenarioKind::Nominal)
                .fastest(1e-3, &model, &limits)
                .unwrap()
                .is_err()
        );
    }
}
