//! Per-cycle timing seen by the supervisor, and the timing part of the run summary.
//!
//! The payloads carry per-stage timestamps (`delta_ipc::payload`), so the gate can time the
//! controller's wake-up and compute time (`ControllerState`), the sensor -> controller hop
//! (`SensorSample::t_publish_ns` -> `TorqueCmd::t_sensor_recv_ns`), the controller ->
//! supervisor hop (`TorqueCmd::t_publish_ns` -> arrival at the gate) and the deadline slack.
//! The supervisor -> plant hop and the sample -> applied torque latency are measured by the
//! plant (`delta_rt::timing::PlantTiming`) and come back in its end-of-run report.
//! Every histogram is preallocated; recording never allocates.

use delta_ipc::{ControllerState, SensorSample, TorqueCmd};
use delta_rt::timing::{StageHist, StageStats};
use serde::Serialize;

/// Sensor publication times remembered to match commands with their sample.
const SENSOR_RING: usize = 16;

/// The supervisor's stage histograms.
#[derive(Debug, Clone)]
pub struct StackTiming {
    /// Controller wake-up latency (realtime).
    pub wake_latency: StageHist,
    /// Control law compute time.
    pub compute: StageHist,
    /// Sensor published -> received by the controller.
    pub hop_sensor_controller: StageHist,
    /// Command published -> received by the gate.
    pub hop_controller_supervisor: StageHist,
    /// Deadline minus arrival of the command at the gate (realtime; 0 when late).
    pub deadline_slack: StageHist,
    sensor_ring: [(u64, u64); SENSOR_RING],
}

impl StackTiming {
    /// Preallocated histograms for `period_ns`.
    pub fn new(period_ns: u64) -> Self {
        Self {
            wake_latency: StageHist::new(period_ns),
            compute: StageHist::new(period_ns),
            hop_sensor_controller: StageHist::new(period_ns),
            hop_controller_supervisor: StageHist::new(period_ns),
            deadline_slack: StageHist::new(period_ns),
            sensor_ring: [(u64::MAX, 0); SENSOR_RING],
        }
    }

    /// A sensor sample seen by the supervisor.
    pub fn on_sensor(&mut self, s: &SensorSample) {
        self.sensor_ring[(s.seq % SENSOR_RING as u64) as usize] = (s.seq, s.t_publish_ns);
    }

    /// A controller state (realtime: the wake-up latency counts too).
    pub fn on_state(&mut self, s: &ControllerState, realtime: bool) {
        if realtime {
            self.wake_latency.record_ns(s.wake_latency_ns);
        }
        if s.compute_ns > 0 {
            self.compute.record_ns(s.compute_ns);
        }
    }

    /// A command that reached the gate at `t_recv_ns`; `deadline_ns` (realtime) is the
    /// deadline after the sampling instant.
    pub fn on_cmd(&mut self, cmd: &TorqueCmd, t_recv_ns: u64, deadline_ns: Option<u64>) {
        self.hop_controller_supervisor
            .record_ns(t_recv_ns.saturating_sub(cmd.t_publish_ns));
        let (seq, t_pub) = self.sensor_ring[(cmd.seq % SENSOR_RING as u64) as usize];
        if seq == cmd.seq {
            self.hop_sensor_controller
                .record_ns(cmd.t_sensor_recv_ns.saturating_sub(t_pub));
        }
        if let Some(d) = deadline_ns {
            self.deadline_slack
                .record_ns((cmd.t_sample_ns + d).saturating_sub(t_recv_ns));
        }
    }

    /// The report, with the plant's stages (from its end-of-run report) added.
    pub fn report(&self, plant: Option<&delta_rt::child_report::ChildReport>) -> TimingReport {
        let stage = |name: &str| plant.and_then(|p| p.stages.get(name).copied());
        TimingReport {
            wake_latency_us: self.wake_latency.stats(),
            compute_us: self.compute.stats(),
            hop_sensor_controller_us: self.hop_sensor_controller.stats(),
            hop_controller_supervisor_us: self.hop_controller_supervisor.stats(),
            hop_supervisor_plant_us: stage("hop_supervisor_plant"),
            sample_to_applied_us: stage("sample_to_applied"),
            deadline_slack_us: self.deadline_slack.stats(),
        }
    }
}

/// Per-stage statistics of a run, us (`null`: not measured in this clock mode or the plant's
/// report is missing). See `delta_rt::timing` for the definitions.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct TimingReport {
    /// Controller wake-up latency (realtime only).
    pub wake_latency_us: Option<StageStats>,
    /// Control law compute time.
    pub compute_us: Option<StageStats>,
    /// Sensor published -> received by the controller (realtime: includes the controller's
    /// `phase_offset_us` and its own wake-up, since it polls after waking).
    pub hop_sensor_controller_us: Option<StageStats>,
    /// Command published -> received by the gate.
    pub hop_controller_supervisor_us: Option<StageStats>,
    /// Gated torque published -> received by the plant.
    pub hop_supervisor_plant_us: Option<StageStats>,
    /// Sensor sampling instant -> gated torque received by the plant (lockstep: from the
    /// sample's publication).
    pub sample_to_applied_us: Option<StageStats>,
    /// Deadline minus the command's arrival at the gate (realtime; late commands record 0).
    pub deadline_slack_us: Option<StageStats>,
}

impl TimingReport {
    /// `(name, stats)` in report order.
    pub fn stages(&self) -> [(&'static str, Option<StageStats>); 7] {
        [
            ("wake latency", self.wake_latency_us),
            ("compute", self.compute_us),
            ("sensor->controller", self.hop_sensor_controller_us),
            ("controller->supervisor", self.hop_controller_supervisor_us),
            ("supervisor->plant", self.hop_supervisor_plant_us),
            ("sample->applied", self.sample_to_applied_us),
            ("deadline slack", self.deadline_slack_us),
        ]
    }

    /// One line per stage.
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        for (name, st) in self.stages() {
            s += &format!(
                "    {name:<24}{}\n",
                st.map_or("n/a".to_string(), |x| x.line())
            );
        }
        s
    }
}

/// Allocations counted on each process's loop thread after start-up (`null`: not counted).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct LoopAllocations {
    /// The controller's loop.
    pub controller: Option<u64>,
    /// The plant's loop.
    pub plant: Option<u64>,
    /// The supervisor's gate loop.
    pub supervisor: Option<u64>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_command_matches_a_seen_sample_expect_both_hops_recorded() {
        let mut sut = StackTiming::new(1_000_000);
        let s = SensorSample {
            seq: 3,
            t_publish_ns: 1_000,
            ..Default::default()
        };
        sut.on_sensor(&s);
        let cmd = TorqueCmd {
            seq: 3,
            t_sample_ns: 500,
            t_sensor_recv_ns: 3_000,
            t_publish_ns: 10_000,
            ..Default::default()
        };
        sut.on_cmd(&cmd, 12_000, Some(900_000));
        let r = sut.report(None);
        assert!((r.hop_sensor_controller_us.unwrap().p50_us - 2.0).abs() < 0.01);
        assert!((r.hop_controller_supervisor_us.unwrap().p50_us - 2.0).abs() < 0.01);
        assert!(r.deadline_slack_us.unwrap().p50_us > 800.0);
        assert!(r.hop_supervisor_plant_us.is_none());
    }

    #[test]
    fn when_sample_was_not_seen_expect_no_sensor_hop() {
        let mut sut = StackTiming::new(1_000_000);
        sut.on_cmd(&TorqueCmd::default(), 10, None);
        assert!(sut.report(None).hop_sensor_controller_us.is_none());
    }
}
