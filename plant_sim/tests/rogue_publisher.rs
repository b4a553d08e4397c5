//! The plant's own check of the origin of each torque, independent of the service's publisher
//! limit: the `torque` service here allows a second publisher (the test-only
//! `fault_injection.torque_spare_publisher`), and a rogue thread publishes on it, with the
//! gate's layout and instance, while the lockstep loop of the plant (`run_lockstep`, the
//! library the `plant_sim` binary runs) is driven by a stand-in gate thread. Nothing the
//! rogue sends may change the robot: the result is bit-identical to the robot stepped with
//! the gate's torques alone. Each thread has its own iceoryx2 node (ports stay on one thread).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread;
use std::time::{Duration, Instant};

use delta_core::Vector3;
use delta_core::config::{ClockMode, StackConfig};
use delta_core::plant::Plant;
use delta_ipc::services::publish;
use delta_ipc::{
    GateIdentity, GateVerdictCode, GatedTorque, Peers, Role, SensorSample, StackNode, Topic,
    TorqueMode, open_plant_ports,
};
use plant_sim::SimHardware;
use plant_sim::lockstep::run_lockstep;

/// The rogue's torque on every joint, N m: within the limit, so that no clamp hides it.
const ROGUE_TAU_NM: f64 = 7.654_321;

/// A lockstep configuration of `cycles` periods on a fresh instance whose `torque` service
/// allows the rogue's publisher. The paper's protocol (`run.phases = false`): the plant's loop
/// runs exactly `cycles` periods, as many as the stand-in gate answers (there is no
/// controller here to run phases and end them).
fn config(tag: &str, cycles: u64) -> StackConfig {
    let mut cfg = StackConfig::default();
    cfg.run.phases = false;
    cfg.run.clock = ClockMode::Lockstep;
    cfg.run.instance = format!("ps{}-{tag}", std::process::id());
    cfg.run.duration_s = cycles as f64 * cfg.period_s();
    cfg.fault_injection.torque_spare_publisher = true;
    cfg.validate().unwrap();
    cfg
}

/// The gate's torque for sample k (small, smooth, different in every cycle).
fn gate_tau_nm(k: u64) -> [f64; 3] {
    let t = k as f64 * 1e-3;
    [0.3 * t.sin(), -0.2 + 0.1 * t, 0.05 * (3.0 * t).cos()]
}

/// A stand-in for the supervisor's gate (node `<instance>.supervisor`): answers sensor sample k
/// with torque k, `gate_seq` from `gate_seq_of(k)`, until `cycles` samples were answered.
fn spawn_gate(
    cfg: &StackConfig,
    cycles: u64,
    gate_seq_of: fn(u64) -> u64,
) -> thread::JoinHandle<()> {
    let settings = delta_rt::ipc_settings(cfg);
    thread::spawn(move || {
        let node = StackNode::new(&settings, Role::Supervisor).unwrap();
        let torque = node.open_topic::<GatedTorque>(Topic::Torque).unwrap();
        let publisher = node.publisher(&torque, Topic::Torque).unwrap();
        let ready = node.open_event(Topic::Torque).unwrap();
        let notifier = node.notifier(&ready, Topic::Torque).unwrap();
        let sensor = node.open_topic::<SensorSample>(Topic::Sensor).unwrap();
        // The plant waits for two sensor subscribers (controller and supervisor).
        let subs = [
            node.subscriber(&sensor, Topic::Sensor).unwrap(),
            node.subscriber(&sensor, Topic::Sensor).unwrap(),
        ];
        let start = Instant::now();
        let mut k = 0;
        while k < cycles && start.elapsed() < Duration::from_secs(60) {
            let mut got = None;
            for s in &subs {
                while let Ok(Some(sample)) = s.receive() {
                    got = Some(sample.seq);
                }
            }
            let Some(seq) = got else {
                std::thread::yield_now();
                continue;
            };
            let g = GatedTorque {
                seq,
                gate_seq: gate_seq_of(seq),
                t_sample_ns: seq * 1_000_000,
                tau_nm: gate_tau_nm(seq),
                mode: TorqueMode::Normal as u32,
                verdict: GateVerdictCode::Pass as u32,
                ..GatedTorque::default()
            };
            publish(&publisher, Some(&notifier), g).unwrap();
            k = seq + 1;
        }
    })
}

/// A rogue on the same instance and layout (node `<instance>.probe`): until `done`, publishes
/// its torque as the gate's next messages (`gate_seq` 0, 1, 2, ... and the cycle it guesses)
/// and with every counter and stamp at `u64::MAX`. Counts what it sent in `sent`.
fn spawn_rogue(
    cfg: &StackConfig,
    done: Arc<AtomicBool>,
    sent: Arc<AtomicU64>,
) -> thread::JoinHandle<()> {
    let settings = delta_rt::ipc_settings(cfg);
    thread::spawn(move || {
        let node = StackNode::new(&settings, Role::Probe).unwrap();
        let torque = node.open_topic::<GatedTorque>(Topic::Torque).unwrap();
        let publisher = node.publisher(&torque, Topic::Torque).unwrap();
        let ready = node.open_event(Topic::Torque).unwrap();
        let notifier = node.notifier(&ready, Topic::Torque).unwrap();
        let mut i = 0u64;
        while !done.load(Ordering::Relaxed) {
            let guess = GatedTorque {
                seq: i,
                gate_seq: i,
                t_gate_publish_ns: delta_ipc::time::monotonic_ns(),
                tau_nm: [ROGUE_TAU_NM; 3],
                mode: TorqueMode::Normal as u32,
                verdict: GateVerdictCode::Pass as u32,
                ..GatedTorque::default()
            };
            let max = GatedTorque {
                seq: u64::MAX,
                gate_seq: u64::MAX,
                t_sample_ns: u64::MAX,
                t_cmd_publish_ns: u64::MAX,
                t_gate_recv_ns: u64::MAX,
                t_gate_publish_ns: u64::MAX,
                ..guess
            };
            for g in [guess, max] {
                if publish(&publisher, Some(&notifier), g).is_ok() {
                    sent.fetch_add(1, Ordering::Relaxed);
                }
            }
            i += 1;
            std::thread::sleep(Duration::from_micros(200));
        }
    })
}

/// Runs the plant's lockstep loop of `cfg` against the stand-in gate and the rogue; returns
/// the report, the hardware and how many torques the rogue sent.
fn run_with_rogue(
    cfg: &StackConfig,
    gate_seq_of: fn(u64) -> u64,
) -> (plant_sim::PlantReport, SimHardware, u64) {
    let cycles = cfg.cycles();
    let done = Arc::new(AtomicBool::new(false));
    let sent = Arc::new(AtomicU64::new(0));
    let gate = spawn_gate(cfg, cycles, gate_seq_of);
    let node = StackNode::new(&delta_rt::ipc_settings(cfg), Role::Plant).unwrap();
    let ports = open_plant_ports(&node).unwrap();
    // The rogue is there before the plant's first period and talks all along.
    let rogue = spawn_rogue(cfg, done.clone(), sent.clone());
    while sent.load(Ordering::Relaxed) == 0 {
        std::thread::yield_now();
    }
    let mut hw = SimHardware::new(cfg).unwrap();
    let me = GateIdentity::of_instance(&cfg.run.instance).in_process(std::process::id());
    let report = run_lockstep(&mut hw, cfg, &ports, Peers { recorder: false }, &me).unwrap();
    done.store(true, Ordering::Relaxed);
    // Keep draining until the rogue stopped: its lockstep publisher waits for room.
    while !rogue.is_finished() {
        while let Ok(Some(_)) = ports.torque.subscriber.receive() {}
        std::thread::yield_now();
    }
    drop(ports);
    gate.join().unwrap();
    rogue.join().unwrap();
    (report, hw, sent.load(Ordering::Relaxed))
}

#[test]
fn when_a_second_publisher_gets_through_expect_nothing_it_sent_applied_bit_for_bit() {
    let cfg = config("rogue-applied", 400);
    let (report, hw, sent) = run_with_rogue(&cfg, |k| k);

    assert!(sent > 0 && report.torques_refused > 0, "{report:?}");
    assert!(report.torques_refused <= sent, "{report:?} sent {sent}");
    assert_eq!(report.torques_applied, cfg.cycles(), "{report:?}");
    assert_eq!(
        report.torque_gaps, 0,
        "the rogue's seqs are not counted: {report:?}"
    );
    assert_eq!(report.watchdog_tripped_at, None, "{report:?}");
    // The robot as if the rogue had never been there.
    let mut reference = Plant::new(&cfg).unwrap();
    for k in 0..cfg.cycles() {
        reference.step(&Vector3::from(gate_tau_nm(k))).unwrap();
    }
    assert_eq!(hw.plant().q_rad(), reference.q_rad());
    assert_eq!(hw.plant().qd_radps(), reference.qd_radps());
    println!(
        "ROGUE in-process: {sent} torques sent, {} refused, {} of the gate's applied, the robot \
         bit-identical to the gate's torques alone",
        report.torques_refused, report.torques_applied
    );
}

#[test]
fn when_the_gate_only_repeats_itself_and_a_rogue_sends_max_stamps_expect_the_lockstep_watchdog_trips()
 {
    // Fresh torques up to cycle 99, then the gate answers with gate_seq 99 again (stale): in
    // virtual time the watchdog trips in cycle 99 + plant.watchdog_periods, whatever the
    // rogue's u64::MAX stamps and seqs say.
    const LAST: u64 = 99;
    let cfg = config("rogue-watchdog", 300);
    let (report, hw, sent) = run_with_rogue(&cfg, |k| k.min(LAST));
    let w = u64::from(cfg.plant.watchdog_periods);
    assert!(sent > 0 && report.torques_refused > 0, "{report:?}");
    assert_eq!(report.last_gate_torque_cycle, Some(LAST), "{report:?}");
    assert_eq!(report.watchdog_tripped_at, Some(LAST + w), "{report:?}");
    assert_eq!(hw.plant().applied_torque_nm(), Vector3::zeros());
}
