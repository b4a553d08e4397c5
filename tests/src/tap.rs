//! A live tap on a running stack: a subscriber of `sensor` and `torque` of an instance, on a
//! thread of the test, that keeps every sample it sees (the plant's samples with their flags,
//! the gate's torques with their modes) until the run is over.
//!
//! Why not the log: the recorder's `/delta/sensor` record has no `flags` (the plant's
//! `SENSOR_FLAG_HARDWARE_FAULT` is not in it), and the tests of the hardware faults are judged
//! by the first sample that carried that flag. The tap reads the samples as the gate does.
//!
//! Its node is a recorder's (`Role::Recorder`: the recorder's buffer, at least 256 samples,
//! so a test thread that is not scheduled for a while loses nothing; a loss would show as a
//! jump in `published`, which [`TapLog::contiguous`] checks). It is created once the
//! supervisor's node is alive (a node of the instance alive before `supervisor run` makes it
//! refuse the instance), subscribes to `sensor` and `torque` only once the gate runs its loop
//! (a subscriber there before the stack's own would be counted as one of them: the
//! publishers start on a subscriber count), so it misses the first cycles, and must live
//! until the stack has exited: a peer that leaves mid-run makes the others' iceoryx2 ports
//! allocate.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use delta_core::config::StackConfig;
use delta_ipc::{
    GatedTorque, Role, SENSOR_FLAG_HARDWARE_FAULT, SensorSample, StackNode, SupervisorMode,
    SupervisorState, Topic, TorqueMode,
};

/// One sample of `sensor`, as the tap received it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TapSample {
    /// The cycle.
    pub seq: u64,
    /// When the plant published it (CLOCK_MONOTONIC), ns.
    pub t_publish_ns: u64,
    /// When it was sampled (its identity in the commands that answer it), ns.
    pub t_sample_ns: u64,
    /// `SENSOR_FLAG_*`.
    pub flags: u32,
    /// The plant's count of samples published, this one included.
    pub published: u64,
    /// `TorqueMode` code of the torque in effect.
    pub mode: u32,
    /// The torque in effect, N m.
    pub tau_nm: [f64; 3],
    /// `gate_seq` of the torque in effect (the plant's acknowledgement).
    pub gate_seq: u64,
}

impl TapSample {
    /// The sample carries `SENSOR_FLAG_HARDWARE_FAULT`.
    pub fn hardware_fault(&self) -> bool {
        self.flags & SENSOR_FLAG_HARDWARE_FAULT != 0
    }
}

/// One message of `torque` (the gate's), as the tap received it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TapTorque {
    /// The sample it answers.
    pub seq: u64,
    /// The gate's message counter.
    pub gate_seq: u64,
    /// `TorqueMode` code.
    pub mode: u32,
    /// When the gate published it, ns.
    pub t_publish_ns: u64,
    /// `t_sample_ns` of the sample the controller's command answered (older than the cycle's
    /// own sample when the command was stale).
    pub t_sample_ns: u64,
}

/// What a [`Tap`] saw, in the order received.
#[derive(Debug, Clone, Default)]
pub struct TapLog {
    /// `sensor`.
    pub sensor: Vec<TapSample>,
    /// `torque`.
    pub torque: Vec<TapTorque>,
    /// Why the tap could not connect, if it could not.
    pub error: Option<String>,
}

impl TapLog {
    /// The first sample with `SENSOR_FLAG_HARDWARE_FAULT`.
    pub fn first_hardware_fault(&self) -> Option<&TapSample> {
        self.sensor.iter().find(|s| s.hardware_fault())
    }

    /// The last sample published before `t_ns`.
    pub fn last_before(&self, t_ns: u64) -> Option<&TapSample> {
        self.sensor.iter().rev().find(|s| s.t_publish_ns < t_ns)
    }

    /// True when the tap received every sample the plant published from `from` to `to`
    /// (their `published` counts; inclusive).
    pub fn contiguous(&self, from: u64, to: u64) -> bool {
        let seen: Vec<u64> = self
            .sensor
            .iter()
            .map(|s| s.published)
            .filter(|p| (from..=to).contains(p))
            .collect();
        seen.len() as u64 == to.saturating_sub(from) + 1
            && seen.windows(2).all(|w| w[1] == w[0] + 1)
    }

    /// The reaction to a hardware fault in the plant's samples (the tap): the first sample that
    /// carried `SENSOR_FLAG_HARDWARE_FAULT` is at most `within` samples the plant published after
    /// the last one published before `t_ns` (the injection's instant), the gate latched the fault
    /// for that very sample (`fault_cycle`), forwarded no normal torque answering it or a later
    /// sample, nor any after its first other torque, and the plant took the torque off (its samples under the
    /// gate's torque-off message).
    /// Returns (the last sample before, the flagged sample, samples published in between + 1).
    pub fn assert_flagged_within(
        &self,
        t_ns: u64,
        within: u64,
        fault_cycle: u64,
        label: &str,
    ) -> (TapSample, TapSample, u64) {
        let before = *self
            .last_before(t_ns)
            .unwrap_or_else(|| panic!("{label}: the tap saw no sample before the injection"));
        let flagged = *self
            .first_hardware_fault()
            .unwrap_or_else(|| panic!("{label}: no sample carried the hardware fault flag"));
        assert!(
            self.contiguous(before.published, flagged.published),
            "{label}: the tap lost samples between #{} and #{}: {}",
            before.published,
            flagged.published,
            self.around(flagged.seq, 5)
        );
        let n = flagged.published - before.published;
        assert!(
            (1..=within).contains(&n),
            "{label}: the first flagged sample (cycle {}) is the {n}th the plant published after \
             the injection, not within {within}: {}",
            flagged.seq,
            self.around(flagged.seq, 5)
        );
        assert_eq!(
            flagged.seq,
            fault_cycle,
            "{label}: the fault is not latched for the first flagged sample: {}",
            self.around(flagged.seq, 3)
        );
        // No normal torque answering the flagged sample or any later one, and none after the
        // gate's first other torque from the flagged cycle on. The one normal torque allowed
        // for the flagged cycle is its stale command: when a sample is late, the controller
        // answers the last one it has, and the gate may forward that in the microseconds
        // before the late, flagged sample reaches it (CI saw it 2 us before: the publish
        // instants of two processes order nothing). The gate reads the samples before each
        // command, so once it has the flagged sample it forwards nothing normal again: the
        // torques' own order (gate_seq) says so, not the clocks.
        let normal = TorqueMode::Normal as u32;
        let first_other = self
            .torque
            .iter()
            .filter(|g| g.mode != normal && g.seq >= flagged.seq)
            .map(|g| g.gate_seq)
            .min()
            .unwrap_or(u64::MAX);
        let forwarded: Vec<_> = self
            .torque
            .iter()
            .filter(|g| {
                g.mode == normal
                    && (g.seq > flagged.seq
                        || (g.seq == flagged.seq && g.t_sample_ns >= flagged.t_sample_ns)
                        || g.gate_seq > first_other)
            })
            .collect();
        assert!(
            forwarded.is_empty(),
            "{label}: normal torques forwarded after the flagged sample {}: {forwarded:?}; \
             samples {:?}; torques {:?}",
            flagged.seq,
            self.sensor
                .iter()
                .filter(|s| s.seq + 3 >= flagged.seq && s.seq <= flagged.seq + 3)
                .collect::<Vec<_>>(),
            self.torque
                .iter()
                .filter(|g| g.seq + 3 >= flagged.seq && g.seq <= flagged.seq + 3)
                .collect::<Vec<_>>()
        );
        let off = self
            .torque
            .iter()
            .find(|g| g.mode == TorqueMode::Off as u32 && g.seq >= flagged.seq)
            .unwrap_or_else(|| panic!("{label}: the tap saw no torque off"));
        assert!(
            self.sensor
                .iter()
                .any(|s| s.mode == TorqueMode::Off as u32 && s.gate_seq >= off.gate_seq),
            "{label}: the plant never took the torque off (gate_seq {}): {}",
            off.gate_seq,
            self.around(flagged.seq, 5)
        );
        (before, flagged, n)
    }

    /// A compact view of the samples around `seq` (for the messages).
    pub fn around(&self, seq: u64, n: u64) -> String {
        self.sensor
            .iter()
            .filter(|s| s.seq + n >= seq && s.seq <= seq + n)
            .map(|s| {
                format!(
                    "{}(#{} flags {:#x} mode {})",
                    s.seq, s.published, s.flags, s.mode
                )
            })
            .collect::<Vec<_>>()
            .join(" ")
    }
}

/// A running tap; [`Tap::finish`] stops it and returns what it saw.
#[derive(Debug)]
pub struct Tap {
    stop: Arc<AtomicBool>,
    samples: Arc<AtomicU64>,
    /// Every `SENSOR_FLAG_*` seen so far.
    flags: Arc<AtomicU32>,
    thread: Option<JoinHandle<TapLog>>,
}

impl Tap {
    /// Taps the stack of `cfg` (its `run.instance`, clock and recorder buffer), connecting
    /// within `timeout` once its supervisor runs.
    pub fn start(cfg: &StackConfig, timeout: Duration) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let samples = Arc::new(AtomicU64::new(0));
        let flags = Arc::new(AtomicU32::new(0));
        let settings = delta_rt::ipc_settings(cfg);
        let supervisor = format!("{}.supervisor", cfg.run.instance);
        let thread = {
            let (stop, samples, flags) =
                (Arc::clone(&stop), Arc::clone(&samples), Arc::clone(&flags));
            std::thread::spawn(move || {
                let mut log = TapLog::default();
                let end = Instant::now() + timeout;
                let node = loop {
                    if stop.load(Ordering::Relaxed) || Instant::now() >= end {
                        log.error = Some(format!("{supervisor} did not come up"));
                        return log;
                    }
                    if crate::node_alive(&supervisor)
                        && let Ok(n) = StackNode::new(&settings, Role::Recorder)
                    {
                        break n;
                    }
                    std::thread::sleep(Duration::from_millis(2));
                };
                // Not a peer of the start: the publishers of sensor and torque begin once their
                // subscribers are the stack's (`delta_ipc::Peers`, a count), so a subscriber
                // that came first would stand in for one (in lockstep the stack then waits
                // for ever). The tap subscribes to them only once the gate runs its loop (its
                // state, a topic no publisher waits for), and drains that topic all along.
                let states = match delta_ipc::ports::incoming::<SupervisorState>(
                    &node,
                    Topic::SupervisorState,
                ) {
                    Ok(s) => s,
                    Err(e) => {
                        log.error = Some(format!("the tap's supervisor_state port: {e}"));
                        return log;
                    }
                };
                let starting = SupervisorMode::Starting as u32;
                let mut running = false;
                while !running {
                    if stop.load(Ordering::Relaxed) || Instant::now() >= end {
                        log.error = Some(format!("{supervisor} never ran its loop"));
                        return log;
                    }
                    while let Ok(Some(s)) = states.subscriber.receive() {
                        running |= s.state != starting;
                    }
                    std::thread::sleep(Duration::from_micros(200));
                }
                let ports = delta_ipc::ports::incoming::<SensorSample>(&node, Topic::Sensor)
                    .and_then(|s| {
                        delta_ipc::ports::incoming::<GatedTorque>(&node, Topic::Torque)
                            .map(|t| (s, t))
                    });
                let (sensor, torque) = match ports {
                    Ok(p) => p,
                    Err(e) => {
                        log.error = Some(format!("the tap's ports: {e}"));
                        return log;
                    }
                };
                log.sensor.reserve(100_000);
                log.torque.reserve(100_000);
                loop {
                    // Drained once more after the stop: nothing published before it is lost.
                    let stopping = stop.load(Ordering::Relaxed);
                    while let Ok(Some(s)) = sensor.subscriber.receive() {
                        let s: SensorSample = *s;
                        log.sensor.push(TapSample {
                            seq: s.seq,
                            t_publish_ns: s.t_publish_ns,
                            t_sample_ns: s.t_sample_ns,
                            flags: s.flags,
                            published: s.published,
                            mode: s.tau_applied_mode,
                            tau_nm: s.tau_applied_nm,
                            gate_seq: s.tau_applied_gate_seq,
                        });
                        samples.fetch_add(1, Ordering::Relaxed);
                        flags.fetch_or(s.flags, Ordering::Relaxed);
                    }
                    while let Ok(Some(_)) = states.subscriber.receive() {}
                    while let Ok(Some(g)) = torque.subscriber.receive() {
                        let g: GatedTorque = *g;
                        log.torque.push(TapTorque {
                            seq: g.seq,
                            gate_seq: g.gate_seq,
                            mode: g.mode,
                            t_publish_ns: g.t_gate_publish_ns,
                            t_sample_ns: g.t_sample_ns,
                        });
                    }
                    if stopping {
                        return log;
                    }
                    std::thread::sleep(Duration::from_micros(500));
                }
            })
        };
        Self {
            stop,
            samples,
            flags,
            thread: Some(thread),
        }
    }

    /// Samples received so far.
    pub fn samples(&self) -> u64 {
        self.samples.load(Ordering::Relaxed)
    }

    /// Waits (at most `timeout`) until the tap has received a sample; true if so.
    pub fn wait_for_samples(&self, timeout: Duration) -> bool {
        crate::eventually(timeout, || self.samples() > 0 || self.stopped()) && self.samples() > 0
    }

    /// The tap's thread has ended (it could not connect: [`TapLog::error`] says why).
    pub fn stopped(&self) -> bool {
        self.thread.as_ref().is_none_or(JoinHandle::is_finished)
    }

    /// Waits (at most `timeout`) until a sample with `flag` (`SENSOR_FLAG_*`) came; true if
    /// one did.
    pub fn wait_for_flag(&self, flag: u32, timeout: Duration) -> bool {
        crate::eventually(timeout, || self.flags.load(Ordering::Relaxed) & flag != 0)
    }

    /// Stops the tap (call it once the stack has exited) and returns what it saw.
    pub fn finish(mut self) -> TapLog {
        self.stop.store(true, Ordering::Relaxed);
        self.thread
            .take()
            .expect("the tap's thread")
            .join()
            .expect("the tap's thread panicked")
    }
}

impl Drop for Tap {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
