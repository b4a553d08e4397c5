//! Attribution of late and missed cycles: which stage of cycle k blew its budget.
//!
//! One pure function, [`attribute`], used by the supervisor's gate (online, every late or
//! missed cycle, for `supervisor run`'s summary and `bench-jitter`) and by `recorder report`
//! (offline, from the logged stamps). docs/BENCHMARKS.md, "Where the late and missed cycles
//! come from", explains the rule; in short:
//!
//! The cycle's critical path is cut into consecutive stages by its stamps:
//!
//! | stage | from | to |
//! |---|---|---|
//! | `plant_wake` | planned sampling instant `t_k` | sample published |
//! | `controller_wake` | planned controller wake-up `t_k + phase_offset` | controller awake |
//! | `sensor_hop` | the later of (sample published, controller awake) | sample received |
//! | `compute` | sample received | command published |
//! | `command_hop` | command published | command received by the gate |
//! | `gate_to_plant` | command received by the gate | gated torque received by the plant |
//! | `apply` | gated torque received by the plant | applied |
//!
//! (the plant's wake and the controller's run in parallel; the sensor hop starts when both
//! are done.) Each stage has a normal share ([`Shares`]); its *excess* is its duration minus
//! its share (0 if within). A cycle is attributed to the stage with the largest excess (a
//! tie goes to the earlier stage: the cause is upstream).
//!
//! A cycle whose chain is incomplete — its command never reached the gate (missed), or the
//! controller answered it without sample k (a stale command: `t_sensor_recv_ns` is `None`)
//! — is attributed from what is known: a known stage more than a quarter of the budget (the
//! deadline) over its share wins (a sample published 400 us late); otherwise the first stage
//! that never completed (no sample: the plant's wake; a sample but no reception: the hop if
//! the controller was awake in time, else the controller's wake; a reception but no
//! command: compute; a command that never reached the gate: the command hop). The sampling
//! instant is the planned `t_k` of cycle k (not a stale command's copy of an older one). Cycles never reached because the run ended first (fault, stop) are counted
//! [`Stage::RunEnded`] by the callers, not by this function.

use serde::Serialize;
use serde::ser::SerializeMap;

/// A stage of a cycle (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Stage {
    /// Planned sampling instant -> sample published (the plant woke or sampled late).
    PlantWake = 0,
    /// Planned controller wake-up -> controller awake.
    ControllerWake = 1,
    /// Sample published (and controller awake) -> received by the controller.
    SensorHop = 2,
    /// Sample received -> command published (law step and publication).
    Compute = 3,
    /// Command published -> received by the gate.
    CommandHop = 4,
    /// Command received by the gate -> gated torque received by the plant.
    GateToPlant = 5,
    /// Gated torque received by the plant -> applied.
    Apply = 6,
    /// Not reached: the run ended (fault, stop) before the cycle was commanded.
    RunEnded = 7,
}

/// Number of [`Stage`]s.
pub const STAGE_COUNT: usize = 8;

/// Every stage, in chain order.
pub const STAGES: [Stage; STAGE_COUNT] = [
    Stage::PlantWake,
    Stage::ControllerWake,
    Stage::SensorHop,
    Stage::Compute,
    Stage::CommandHop,
    Stage::GateToPlant,
    Stage::Apply,
    Stage::RunEnded,
];

impl Stage {
    /// The key in reports (`--json`).
    pub fn name(self) -> &'static str {
        match self {
            Self::PlantWake => "plant_wake",
            Self::ControllerWake => "controller_wake",
            Self::SensorHop => "sensor_hop",
            Self::Compute => "compute",
            Self::CommandHop => "command_hop",
            Self::GateToPlant => "gate_to_plant",
            Self::Apply => "apply",
            Self::RunEnded => "run_ended",
        }
    }

    /// What the stage is, for text reports.
    pub fn label(self) -> &'static str {
        match self {
            Self::PlantWake => "plant wake (sampling late)",
            Self::ControllerWake => "controller wake",
            Self::SensorHop => "sample->controller",
            Self::Compute => "compute",
            Self::CommandHop => "controller->gate",
            Self::GateToPlant => "gate->plant",
            Self::Apply => "apply",
            Self::RunEnded => "not reached (run ended)",
        }
    }

    /// The stage of a [`Stage::name`].
    pub fn from_name(name: &str) -> Option<Self> {
        STAGES.into_iter().find(|s| s.name() == name)
    }
}

/// The normal share of each timed stage, ns (the first seven stages, in chain order).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shares(pub [u64; 7]);

impl Shares {
    /// Allowances a little above each stage's median on the 2-vCPU dev VM (docs/BENCHMARKS.md):
    /// plant wake 10 us (sleep-then-spin), controller wake 10 us, sample->controller 10 us
    /// (busy-polled), compute 20 us, controller->gate 50 us (the one event wake-up),
    /// gate->plant 20 us (busy-polled), apply 20 us. They only break near ties: a late
    /// cycle at a 500 us deadline has one stage hundreds of us over.
    pub const DEFAULT: Self = Self([10_000, 10_000, 10_000, 20_000, 50_000, 20_000, 20_000]);

    /// The share of `stage` (0 for [`Stage::RunEnded`]).
    pub fn of(&self, stage: Stage) -> u64 {
        self.0.get(stage as usize).copied().unwrap_or(0)
    }
}

impl Default for Shares {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// What is known of one cycle, monotonic ns (`None`: not known / did not happen).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CycleStamps {
    /// The planned sampling instant `t_k = T0 + k period`.
    pub t_sample_ns: u64,
    /// The controller's planned wake-up after `t_k` (`realtime.phase_offset_us`), ns.
    pub controller_phase_ns: u64,
    /// Sample k published by the plant.
    pub t_sensor_publish_ns: Option<u64>,
    /// The controller woke up for cycle k.
    pub t_wake_ns: Option<u64>,
    /// The controller received sample k (`None` for a stale command: it never did).
    pub t_sensor_recv_ns: Option<u64>,
    /// Command k published.
    pub t_cmd_publish_ns: Option<u64>,
    /// Command k received by the gate (`None`: never came, the cycle is missed).
    pub t_gate_recv_ns: Option<u64>,
    /// Gated torque k received by the plant (not measured by the gate nor logged: `None`).
    pub t_plant_recv_ns: Option<u64>,
    /// Gated torque k applied.
    pub t_applied_ns: Option<u64>,
}

/// The verdict on one cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Attribution {
    /// The stage that blew the budget.
    pub stage: Stage,
    /// Its duration beyond its share, ns (0 for a stage that never completed).
    pub excess_ns: u64,
}

/// Durations of the timed stages that are known, ns, in chain order.
pub fn durations(s: &CycleStamps) -> [Option<u64>; 7] {
    let d = |a: Option<u64>, b: Option<u64>| match (a, b) {
        (Some(a), Some(b)) => Some(b.saturating_sub(a)),
        _ => None,
    };
    let planned_wake = s.t_sample_ns.saturating_add(s.controller_phase_ns);
    let hop_start = match (s.t_sensor_publish_ns, s.t_wake_ns) {
        (Some(p), Some(w)) => Some(p.max(w)),
        (p, _) => p,
    };
    [
        d(Some(s.t_sample_ns), s.t_sensor_publish_ns),
        d(Some(planned_wake), s.t_wake_ns),
        d(hop_start, s.t_sensor_recv_ns),
        d(s.t_sensor_recv_ns, s.t_cmd_publish_ns),
        d(s.t_cmd_publish_ns, s.t_gate_recv_ns),
        d(s.t_gate_recv_ns, s.t_plant_recv_ns),
        d(s.t_plant_recv_ns, s.t_applied_ns),
    ]
}

/// The stage of cycle `s` that consumed the most of the budget beyond its normal share;
/// `budget_ns` is the deadline (sample -> command at the gate). See the module documentation.
pub fn attribute(s: &CycleStamps, shares: &Shares, budget_ns: u64) -> Attribution {
    let durs = durations(s);
    // (excess, duration) of the known stages; the first maximum wins (upstream first).
    let mut best: Option<(Stage, u64, u64)> = None;
    for (i, d) in durs.iter().enumerate() {
        if let Some(d) = *d {
            let stage = STAGES[i];
            let excess = d.saturating_sub(shares.of(stage));
            if best.is_none_or(|(_, e, dd)| (excess, d) > (e, dd)) {
                best = Some((stage, excess, d));
            }
        }
    }
    let incomplete =
        s.t_gate_recv_ns.is_none() || s.t_sensor_recv_ns.is_none() || s.t_cmd_publish_ns.is_none();
    if incomplete {
        // Missed (or a stale command: the sample never reached the controller): a known
        // stage more than a quarter of the budget over its share wins, else the first
        // stage that never completed.
        if let Some((stage, excess, _)) = best
            && excess > budget_ns / 4
        {
            return Attribution {
                stage,
                excess_ns: excess,
            };
        }
        let stage = if s.t_sensor_recv_ns.is_none() {
            if s.t_sensor_publish_ns.is_none() {
                Stage::PlantWake
            } else if s.t_wake_ns.is_some_and(|w| w <= s.t_sample_ns + budget_ns) {
                // Awake in time and the sample published: it did not reach the controller.
                Stage::SensorHop
            } else {
                Stage::ControllerWake
            }
        } else if s.t_cmd_publish_ns.is_none() {
            Stage::Compute
        } else {
            Stage::CommandHop
        };
        return Attribution {
            stage,
            excess_ns: 0,
        };
    }
    match best {
        Some((stage, excess_ns, _)) => Attribution { stage, excess_ns },
        // Nothing but the gate's reception known (cannot happen with a sample time).
        None => Attribution {
            stage: Stage::CommandHop,
            excess_ns: 0,
        },
    }
}

/// Late and missed cycles counted per stage. Serialises as `{"plant_wake": n, ...}` (every
/// stage, chain order).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StageCounts(pub [u64; STAGE_COUNT]);

impl StageCounts {
    /// Counts one cycle for `stage`.
    pub fn add(&mut self, stage: Stage) {
        self.add_n(stage, 1);
    }

    /// Counts `n` cycles for `stage`.
    pub fn add_n(&mut self, stage: Stage, n: u64) {
        self.0[stage as usize] += n;
    }

    /// The count of `stage`.
    pub fn get(&self, stage: Stage) -> u64 {
        self.0[stage as usize]
    }

    /// Cycles counted.
    pub fn total(&self) -> u64 {
        self.0.iter().sum()
    }

    /// The stage with the most cycles (the first in chain order on a tie), `None` if empty.
    pub fn dominant(&self) -> Option<(Stage, u64)> {
        STAGES
            .into_iter()
            .map(|s| (s, self.get(s)))
            .filter(|&(_, n)| n > 0)
            .fold(None, |b: Option<(Stage, u64)>, x| match b {
                Some(b) if b.1 >= x.1 => Some(b),
                _ => Some(x),
            })
    }

    /// One line: `controller wake 12, compute 1, ... (most: controller wake)`, or `none`.
    pub fn line(&self) -> String {
        let parts: Vec<String> = STAGES
            .into_iter()
            .filter(|&s| self.get(s) > 0)
            .map(|s| format!("{} {}", s.label(), self.get(s)))
            .collect();
        match self.dominant() {
            None => "none".to_owned(),
            Some((d, n)) => format!(
                "{} (most: {}, {} of {})",
                parts.join(", "),
                d.label(),
                n,
                self.total()
            ),
        }
    }

    /// A table, one indented row per stage (`indent` before each).
    pub fn table(&self, indent: &str) -> String {
        let mut s = String::new();
        for stage in STAGES {
            s += &format!("{indent}{:<28}{:>8}\n", stage.label(), self.get(stage));
        }
        s += &format!("{indent}{:<28}{:>8}\n", "total", self.total());
        s
    }
}

impl Serialize for StageCounts {
    fn serialize<S: serde::Serializer>(&self, ser: S) -> Result<S::Ok, S::Error> {
        let mut m = ser.serialize_map(Some(STAGE_COUNT))?;
        for s in STAGES {
            m.serialize_entry(s.name(), &self.get(s))?;
        }
        m.end()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const US: u64 = 1_000;
    const T: u64 = 1_000_000_000;
    const BUDGET: u64 = 500 * US;

    /// A normal cycle: every stage within its share, the command at the gate after 20 us.
    fn normal() -> CycleStamps {
        CycleStamps {
            t_sample_ns: T,
            controller_phase_ns: 0,
            t_sensor_publish_ns: Some(T + US),
            t_wake_ns: Some(T + US / 10),
            t_sensor_recv_ns: Some(T + 2 * US),
            t_cmd_publish_ns: Some(T + 5 * US),
            t_gate_recv_ns: Some(T + 20 * US),
            t_plant_recv_ns: None,
            t_applied_ns: None,
        }
    }

    /// Delays every stamp from `stage` on by `by` ns.
    fn delayed(stage: Stage, by: u64) -> CycleStamps {
        let mut s = normal();
        let shift = |v: &mut Option<u64>| *v = v.map(|t| t + by);
        match stage {
            Stage::PlantWake => {
                shift(&mut s.t_sensor_publish_ns);
                shift(&mut s.t_sensor_recv_ns);
            }
            Stage::ControllerWake => {
                shift(&mut s.t_wake_ns);
                shift(&mut s.t_sensor_recv_ns);
            }
            Stage::SensorHop => shift(&mut s.t_sensor_recv_ns),
            _ => {}
        }
        if stage <= Stage::Compute {
            shift(&mut s.t_cmd_publish_ns);
        }
        if stage <= Stage::CommandHop {
            shift(&mut s.t_gate_recv_ns);
        }
        s
    }

    #[test]
    fn when_one_stage_is_late_expect_it_named() {
        for stage in [
            Stage::PlantWake,
            Stage::ControllerWake,
            Stage::SensorHop,
            Stage::Compute,
            Stage::CommandHop,
        ] {
            let a = attribute(&delayed(stage, 700 * US), &Shares::DEFAULT, BUDGET);
            assert_eq!(a.stage, stage);
            assert!(a.excess_ns > 600 * US, "{stage:?}: {a:?}");
        }
    }

    #[test]
    fn when_the_plant_side_is_known_and_late_expect_gate_to_plant_or_apply() {
        let mut s = normal();
        s.t_plant_recv_ns = Some(T + 900 * US);
        s.t_applied_ns = Some(T + 901 * US);
        assert_eq!(
            attribute(&s, &Shares::DEFAULT, BUDGET).stage,
            Stage::GateToPlant
        );
        s.t_plant_recv_ns = Some(T + 21 * US);
        assert_eq!(attribute(&s, &Shares::DEFAULT, BUDGET).stage, Stage::Apply);
    }

    #[test]
    fn when_a_stage_is_long_but_within_its_share_expect_the_one_beyond_its_share() {
        // Command hop 45 us (share 50), compute 30 us (share 20): compute is the excess.
        let mut s = normal();
        s.t_cmd_publish_ns = Some(T + 32 * US);
        s.t_gate_recv_ns = Some(T + 77 * US);
        assert_eq!(
            attribute(&s, &Shares::DEFAULT, BUDGET).stage,
            Stage::Compute
        );
    }

    #[test]
    fn when_the_controller_wakes_before_the_sample_expect_the_hop_from_the_publication() {
        // Published 300 us late, the controller awake on time and polling: the plant's wake,
        // not the hop.
        let mut s = normal();
        s.t_sensor_publish_ns = Some(T + 600 * US);
        s.t_sensor_recv_ns = Some(T + 601 * US);
        s.t_cmd_publish_ns = Some(T + 604 * US);
        s.t_gate_recv_ns = Some(T + 620 * US);
        assert_eq!(
            attribute(&s, &Shares::DEFAULT, BUDGET).stage,
            Stage::PlantWake
        );
    }

    #[test]
    fn when_the_phase_offset_is_planned_expect_no_wake_blame() {
        let mut s = delayed(Stage::ControllerWake, 300 * US);
        s.controller_phase_ns = 300 * US;
        s.t_gate_recv_ns = Some(T + 320 * US + 60 * US); // command hop 60 us
        assert_eq!(
            attribute(&s, &Shares::DEFAULT, BUDGET).stage,
            Stage::CommandHop
        );
    }

    #[test]
    fn when_missed_without_a_sample_expect_plant_wake() {
        let s = CycleStamps {
            t_sample_ns: T,
            ..Default::default()
        };
        assert_eq!(
            attribute(&s, &Shares::DEFAULT, BUDGET),
            Attribution {
                stage: Stage::PlantWake,
                excess_ns: 0
            }
        );
    }

    #[test]
    fn when_missed_with_a_sample_in_time_but_no_controller_expect_controller_wake() {
        let s = CycleStamps {
            t_sample_ns: T,
            t_sensor_publish_ns: Some(T + US),
            ..Default::default()
        };
        assert_eq!(
            attribute(&s, &Shares::DEFAULT, BUDGET).stage,
            Stage::ControllerWake
        );
    }

    #[test]
    fn when_missed_with_the_controller_awake_but_no_reception_expect_sensor_hop() {
        let s = CycleStamps {
            t_sample_ns: T,
            t_sensor_publish_ns: Some(T + US),
            t_wake_ns: Some(T + 2 * US),
            ..Default::default()
        };
        assert_eq!(
            attribute(&s, &Shares::DEFAULT, BUDGET).stage,
            Stage::SensorHop
        );
    }

    #[test]
    fn when_missed_with_a_command_that_never_reached_the_gate_expect_command_hop() {
        let mut s = normal();
        s.t_gate_recv_ns = None;
        assert_eq!(
            attribute(&s, &Shares::DEFAULT, BUDGET).stage,
            Stage::CommandHop
        );
        s.t_cmd_publish_ns = None;
        assert_eq!(
            attribute(&s, &Shares::DEFAULT, BUDGET).stage,
            Stage::Compute
        );
    }

    #[test]
    fn when_missed_after_a_sample_far_too_late_expect_plant_wake() {
        // Published 3 ms late, then the controller answered a newer sample.
        let s = CycleStamps {
            t_sample_ns: T,
            t_sensor_publish_ns: Some(T + 3_000 * US),
            ..Default::default()
        };
        let a = attribute(&s, &Shares::DEFAULT, BUDGET);
        assert_eq!(a.stage, Stage::PlantWake);
        assert!(a.excess_ns > BUDGET);
    }

    #[test]
    fn when_a_stale_command_follows_a_late_sample_expect_plant_wake_else_the_hop() {
        // Sample k published 400 us late; the controller gave up after 300 us and answered
        // with the old sample (the gate counts it late: its sample time is the old one's).
        let mut s = normal();
        s.t_sensor_publish_ns = Some(T + 400 * US);
        s.t_sensor_recv_ns = None;
        s.t_cmd_publish_ns = Some(T + 303 * US);
        s.t_gate_recv_ns = Some(T + 320 * US);
        assert_eq!(
            attribute(&s, &Shares::DEFAULT, BUDGET).stage,
            Stage::PlantWake
        );
        // Published on time but never received: the hop.
        s.t_sensor_publish_ns = Some(T + US);
        assert_eq!(
            attribute(&s, &Shares::DEFAULT, BUDGET).stage,
            Stage::SensorHop
        );
    }

    #[test]
    fn when_counted_expect_total_dominant_and_every_key_in_json() {
        let mut c = StageCounts::default();
        c.add(Stage::Compute);
        c.add_n(Stage::ControllerWake, 3);
        c.add_n(Stage::RunEnded, 2);
        assert_eq!(c.total(), 6);
        assert_eq!(c.dominant(), Some((Stage::ControllerWake, 3)));
        assert!(
            c.line().contains("most: controller wake, 3 of 6"),
            "{}",
            c.line()
        );
        let j = serde_json::to_value(c).unwrap();
        assert_eq!(j.as_object().unwrap().len(), STAGE_COUNT);
        assert_eq!(j["controller_wake"], 3);
        assert_eq!(Stage::from_name("command_hop"), Some(Stage::CommandHop));
        assert_eq!(StageCounts::default().line(), "none");
    }
}
