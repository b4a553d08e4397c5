//! The run's phases through the real processes (issue 21): a run that starts where the robot
//! stands. Each case is judged on the far side, by what the plant applied and where the robot
//! stood (the log's `/delta/sensor`, the plant's own reports), not by the gate's record.

use std::path::Path;
use std::time::Duration;

use delta_core::config::StackConfig;
use delta_core::phases::{PhasePlan, RunPhase};
use delta_tests::{
    LIMIT_NM, TempDir, assert_plant_stopped, config_file, record_run, recorder_report, run,
    send_signal, spawn_with_config, unique_instance, wait_for_phase,
};
use serde_json::Value;

/// The task's start pose (the default trajectory's).
fn start_pose() -> [f64; 3] {
    let s = PhasePlan::new(&StackConfig::default())
        .unwrap()
        .start_q_rad();
    [s[0], s[1], s[2]]
}

/// The phases of a summary or a report, as (name, cycles).
fn phases(j: &Value) -> Vec<(String, u64)> {
    j["phases"]
        .as_array()
        .unwrap_or_else(|| panic!("no phases in {j}"))
        .iter()
        .map(|p| {
            (
                p["phase"].as_str().unwrap().to_owned(),
                p["cycles"].as_u64().unwrap(),
            )
        })
        .collect()
}

/// The names of the phases of a summary or a report, in order.
fn phase_names(j: &Value) -> Vec<String> {
    phases(j).into_iter().map(|(n, _)| n).collect()
}

/// A run that ended clean: exit 0, finished, no fault.
fn assert_finished_clean(j: &Value, tag: &str) {
    assert_eq!(j["exit_code"], 0, "{tag}: {j}");
    assert_eq!(j["final_state"], "finished", "{tag}: {j}");
    assert!(j["faults"].as_array().unwrap().is_empty(), "{tag}: {j}");
}

/// The log's sensor samples (the plant's own reports) and the controller's phase per cycle.
fn plant_and_phases(log: &Path) -> (Vec<recorder::messages::SensorRecord>, Vec<(u64, u32)>) {
    let c = recorder::reader::read_log(log).expect("read the log");
    let mut phases: Vec<(u64, u32)> = c
        .controller_state
        .iter()
        .map(|s| (s.seq, s.phase))
        .collect();
    phases.sort_unstable();
    let mut sensor = c.sensor;
    sensor.sort_by_key(|s| s.seq);
    (sensor, phases)
}

/// A lockstep run recorded to `log` with the configuration `toml`.
fn lockstep_recorded(tag: &str, toml: &str, log: &Path, duration_s: &str) -> Value {
    let cfg = config_file(tag, toml);
    let inst = unique_instance(tag);
    let r = record_run(
        "lockstep",
        duration_s,
        &inst,
        log,
        &["--config", &cfg.path_str()],
    );
    assert!(r.json.is_some(), "{tag}: exit {} {}", r.code, r.stderr);
    r.summary().clone()
}

#[test]
fn when_the_robot_starts_0_2_rad_away_expect_every_phase_and_the_tracking_of_a_start_at_the_start()
{
    let dir = TempDir::new("phases-away");
    let s = start_pose();
    let away = format!(
        "[plant]\ninitial_q_rad = [{}, {}, {}]\n",
        s[0] + 0.2,
        s[1] + 0.2,
        s[2] + 0.2
    );
    let (log_at, log_away) = (dir.path("at.mcap"), dir.path("away.mcap"));
    let at = lockstep_recorded("ph-at", "", &log_at, "4");
    let j = lockstep_recorded("ph-away", &away, &log_away, "4");
    assert_finished_clean(&at, "at the start");
    assert_finished_clean(&j, "0.2 rad away");
    // Every phase, in order; the task's 4 s; the approach's length follows from the 0.2 rad.
    let p = phases(&j);
    assert_eq!(
        phase_names(&j),
        ["hold", "approach", "settle", "task", "park"],
        "{j}"
    );
    assert_eq!(p[0].1, 500, "run.hold_s");
    assert_eq!(p[3].1, 4000, "the task is run.duration_s");
    // 0.2 rad within 0.5 rad/s and 2 rad/s^2: the speed bound needs 15 x 0.2 / (8 x 0.5) =
    // 0.75 s, the acceleration bound sqrt(10 / sqrt(3) x 0.2 / 2) = 0.76 s; on the 50 ms grid
    // 0.8 s.
    assert_eq!(p[1].1, 800, "{p:?}");
    assert_eq!(j["metric_samples"], 4000, "the figures are the task's");
    // The report of the log says the same.
    let rep = recorder_report(&log_away);
    assert_eq!(phases(&rep), p, "{rep}");
    assert_eq!(rep["rmse_t_mm"], j["rmse_t_mm"], "{rep}");

    // Where it stood: off the start at first, at the start (within the settle tolerance) when
    // the task began.
    let (sensor, ctrl) = plant_and_phases(&log_away);
    let q0 = sensor.first().unwrap().q_rad;
    assert!((0..3).all(|i| (q0[i] - s[i] - 0.2).abs() < 1e-3), "{q0:?}");
    let k_task = ctrl
        .iter()
        .find(|(_, ph)| *ph == RunPhase::Task.code())
        .map(|(k, _)| *k)
        .expect("a task phase");
    let at_task = sensor.iter().find(|x| x.seq == k_task).unwrap().q_rad;
    let tol = StackConfig::default().approach.settle_tol_rad;
    assert!(
        (0..3).all(|i| (at_task[i] - s[i]).abs() <= tol),
        "{at_task:?} vs {s:?}"
    );
    // What the plant applied: never above the limit; the run ends in the category-1 stop
    // (the safe stop, then zero torque).
    assert_plant_stopped(&log_away, LIMIT_NM, true, "0.2 rad away");

    // The task's tracking: within 1.2x of the run started at the start point.
    let (rmse_away, rmse_at) = (
        j["rmse_t_mm"].as_f64().unwrap(),
        at["rmse_t_mm"].as_f64().unwrap(),
    );
    assert!(
        rmse_away <= 1.2 * rmse_at,
        "RMSE_T {rmse_away} mm away vs {rmse_at} mm at the start"
    );
}

#[test]
fn when_the_simulated_robot_would_start_outside_the_soft_limits_expect_exit_2_before_anything_starts()
 {
    let cfg = config_file(
        "ph-outside",
        "[plant]\ninitial_q_rad = [-0.3, -0.9, 0.0]\n\
         [safety.motion]\nq_min_rad = [-0.8, -0.8, -0.8]\n",
    );
    let inst = unique_instance("ph-outside");
    let r = run(&[
        "run",
        "--clock",
        "lockstep",
        "--config",
        &cfg.path_str(),
        "--instance",
        &inst,
        "--json",
    ]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(
        r.stderr.contains("plant.initial_q_rad")
            && r.stderr.contains("joint 1")
            && r.stderr.contains("-0.9000")
            && r.stderr.contains("-0.8000"),
        "{}",
        r.stderr
    );
    assert!(
        !delta_tests::node_alive(&format!("{inst}.plant")),
        "a plant started"
    );
}

#[test]
fn when_a_payload_the_hold_cannot_carry_is_on_the_plate_expect_not_settled_and_the_category_1_stop()
{
    let dir = TempDir::new("phases-heavy");
    let log = dir.path("heavy.mcap");
    let s = start_pose();
    // 8 kg on the plate, the robot 0.05 rad from the start: the law's integrators (K3 = 2
    // N m/s) do not bring it to the start pose within approach.settle_timeout_s (2 s).
    let toml = format!(
        "[plant]\npayload_kg = 8.0\ninitial_q_rad = [{}, {}, {}]\n",
        s[0] + 0.05,
        s[1] + 0.05,
        s[2] + 0.05
    );
    let j = lockstep_recorded("ph-heavy", &toml, &log, "1");
    assert_eq!(j["exit_code"], 1, "{j}");
    let f = &j["faults"][0];
    assert_eq!(f["reason"], "not-settled", "{j}");
    assert_eq!(
        phase_names(&j),
        ["hold", "approach", "settle"],
        "no task: {j}"
    );
    // Far side: the robot stood away from the start pose at the fault, and the plant applied
    // the safe stop, then zero torque, never more than the limit.
    let (sensor, ctrl) = plant_and_phases(&log);
    assert!(ctrl.iter().all(|(_, p)| *p != RunPhase::Task.code()));
    let cycle = f["cycle"].as_u64().unwrap();
    let q = sensor.iter().find(|x| x.seq == cycle).unwrap().q_rad;
    let tol = StackConfig::default().approach.settle_tol_rad;
    assert!((0..3).any(|i| (q[i] - s[i]).abs() > tol), "{q:?}");
    assert_plant_stopped(&log, LIMIT_NM, true, "heavy payload");
}

#[test]
fn when_ctrl_c_comes_during_the_approach_expect_the_park_then_a_category_1_stop() {
    let dir = TempDir::new("phases-ctrlc");
    let log = dir.path("ctrlc.mcap");
    let s = start_pose();
    // A very slow approach of 0.4 rad after a long hold: the test sees the approach begin on
    // the supervisor's state and interrupts it there. At 0.004 rad/s the quintic lasts 15 x
    // 0.4 / (8 x 0.004) = 187.5 s of robot time, seconds of wall time even in lockstep: a
    // SIGINT the test (or this VM's host) delays by that much still comes in the approach.
    // The stop is judged from where the park began (the log), not from when the signal came.
    let speed = 0.004;
    let toml = format!(
        "[run]\nhold_s = 5.0\n[approach]\nmax_joint_speed_rad_s = {speed}\n\
         [plant]\ninitial_q_rad = [{}, {}, {}]\n",
        s[0] + 0.4,
        s[1],
        s[2]
    );
    let inst = unique_instance("ph-ctrlc");
    let log_s = log.to_str().unwrap().to_owned();
    let (sup, _cfg) = spawn_with_config(
        &inst,
        &toml,
        &[
            "--clock",
            "lockstep",
            "--duration-s",
            "2",
            "--record",
            &log_s,
        ],
    );
    let mut cfg = StackConfig::from_toml_str(&toml, None).unwrap();
    cfg.run.instance = inst.clone();
    cfg.run.clock = delta_core::config::ClockMode::Lockstep;
    assert!(
        wait_for_phase(&cfg, RunPhase::Approach, Duration::from_secs(60)),
        "the approach never began"
    );
    send_signal(sup.pid(), libc::SIGINT);
    let r = sup.wait_result();
    let j = r.summary();
    assert_eq!(r.code, 130, "{j}");
    assert!(j["faults"].as_array().unwrap().is_empty(), "{j}");
    assert_eq!(phase_names(j), ["hold", "approach", "park"], "{j}");
    // Far side: the robot came to rest between where it stood and the start pose (it did not
    // finish the approach), then the safe stop and zero torque.
    let (sensor, ctrl) = plant_and_phases(&log);
    let k_park = ctrl
        .iter()
        .find(|(_, p)| *p == RunPhase::Park.code())
        .map(|(k, _)| *k)
        .expect("a park phase");
    let last_parked = ctrl
        .iter()
        .rev()
        .find(|(_, p)| *p == RunPhase::Park.code())
        .map(|(k, _)| *k)
        .unwrap();
    let q_end = sensor.iter().find(|x| x.seq == last_parked).unwrap().q_rad;
    // Where the park began: still on the approach, far from the start pose.
    let q_park = sensor.iter().find(|x| x.seq == k_park).unwrap().q_rad;
    let tol = StackConfig::default().approach.settle_tol_rad;
    assert!(
        q_park[0] > s[0] + 0.01 && q_park[0] < s[0] + 0.4 + tol,
        "the park began at {q_park:?}, not on the approach (start {s:?})"
    );
    // It came to rest where it was when the park began: from at most the approach's speed,
    // the stop covers far less than a hundredth of a radian.
    assert!(
        (0..3).all(|i| (q_end[i] - q_park[i]).abs() < 0.01),
        "stood at {q_end:?}, the park began at {q_park:?}"
    );
    assert!(
        q_end[0] > s[0] + 0.01 && q_end[0] < s[0] + 0.4 + tol,
        "stood at {q_end:?} (start {s:?})"
    );
    println!(
        "PHASES CTRL-C: the park began in cycle {k_park} at {q_park:?} (approach at {speed} \
         rad/s from {:.4} to {:.4}), came to rest at {q_end:?}",
        s[0] + 0.4,
        s[0]
    );
    let q_prev = sensor
        .iter()
        .find(|x| x.seq == last_parked - 50)
        .unwrap()
        .q_rad;
    assert!(
        (q_end[0] - q_prev[0]).abs() < 1e-3,
        "still moving at the park's end: {q_prev:?} -> {q_end:?}"
    );
    assert!(k_park > 5000, "{k_park}");
    assert_plant_stopped(&log, LIMIT_NM, true, "ctrl-c in the approach");
}

#[test]
fn when_a_phased_run_goes_through_the_processes_expect_the_in_process_simulation_bit_for_bit() {
    let s = start_pose();
    let toml = format!(
        "[plant]\ninitial_q_rad = [{}, {}, {}]\n",
        s[0] - 0.1,
        s[1] + 0.15,
        s[2]
    );
    let cfg_file = config_file("ph-sim", &toml);
    let inst = unique_instance("ph-sim");
    let r = run(&[
        "run",
        "--clock",
        "lockstep",
        "--duration-s",
        "2",
        "--config",
        &cfg_file.path_str(),
        "--instance",
        &inst,
        "--json",
    ]);
    let j = r.summary();
    assert_eq!(j["exit_code"], 0, "{j}");
    let mut cfg = StackConfig::from_toml_str(&toml, None).unwrap();
    cfg.run.duration_s = 2.0;
    let sim = delta_core::sim::simulate(&cfg).expect("in-process run");
    assert_eq!(
        j["rmse_t_mm"].as_f64().map(f64::to_bits),
        Some(sim.rmse_t_mm.to_bits()),
        "{j} vs {sim:?}"
    );
    assert_eq!(
        j["rmse_j_deg"].as_f64().map(f64::to_bits),
        Some(sim.rmse_j_deg.to_bits())
    );
    let p = phases(j);
    for (i, (name, cycles)) in p.iter().enumerate() {
        assert_eq!(
            (name.as_str(), *cycles),
            (RunPhase::ALL[i].as_str(), sim.phase_cycles[i]),
            "{p:?} vs {:?}",
            sim.phase_cycles
        );
    }
}

#[test]
fn when_the_hold_scenario_runs_expect_the_start_pose_held_then_the_park() {
    let dir = TempDir::new("phases-hold");
    let log = dir.path("hold.mcap");
    let s = start_pose();
    let toml = format!(
        "[plant]\ninitial_q_rad = [{}, {}, {}]\n",
        s[0] + 0.1,
        s[1] + 0.1,
        s[2] + 0.1
    );
    let cfg = config_file("ph-hold", &toml);
    let inst = unique_instance("ph-hold");
    let r = record_run(
        "lockstep",
        "1.5",
        &inst,
        &log,
        &["--scenario", "hold", "--config", &cfg.path_str()],
    );
    let j = r.summary();
    assert_eq!(j["exit_code"], 0, "{j}");
    assert_eq!(j["scenario"], "hold");
    assert_eq!(
        phase_names(j),
        ["hold", "approach", "settle", "task", "park"],
        "{j}"
    );
    // Held at the start pose through the task (where it stood, from the plant's samples).
    let (sensor, ctrl) = plant_and_phases(&log);
    let tol = StackConfig::default().approach.settle_tol_rad;
    let task: Vec<u64> = ctrl
        .iter()
        .filter(|(_, p)| *p == RunPhase::Task.code())
        .map(|(k, _)| *k)
        .collect();
    assert_eq!(task.len(), 1500);
    for x in sensor.iter().filter(|x| task.binary_search(&x.seq).is_ok()) {
        assert!(
            (0..3).all(|i| (x.q_rad[i] - s[i]).abs() <= 2.0 * tol),
            "cycle {}: {:?}",
            x.seq,
            x.q_rad
        );
    }
    assert_plant_stopped(&log, LIMIT_NM, true, "hold scenario");
}

/// `approach.park_pose` set to the parked pose: at the task's end the robot comes to rest,
/// moves there within the approach's speed bound, and is held there until the category-1 stop.
/// Judged by where the plant stood (its samples) and what it applied.
#[test]
fn when_a_park_pose_is_set_expect_the_robot_moved_there_and_held_then_the_category_1_stop() {
    let dir = TempDir::new("phases-park-pose");
    let log = dir.path("park.mcap");
    let p = delta_core::params::PARKED_Q_RAD;
    let toml = format!("[approach]\npark_pose = [{}, {}, {}]\n", p[0], p[1], p[2]);
    let j = lockstep_recorded("ph-park", &toml, &log, "1");
    assert_finished_clean(&j, "park pose");
    let ph = phases(&j);
    assert_eq!(
        phase_names(&j),
        ["hold", "approach", "settle", "task", "park"],
        "{j}"
    );
    let cfg = StackConfig::default();
    let hold_cycles = (cfg.run.park_hold_s * 1e9 / cfg.run.period_ns as f64).round() as u64;
    // The park holds for park_hold_s after a move of at least 0.1 s.
    assert!(ph[4].1 >= hold_cycles + 100, "{ph:?}");

    let (sensor, ctrl) = plant_and_phases(&log);
    let k_of = |phase: RunPhase| {
        ctrl.iter()
            .find(|(_, ph)| *ph == phase.code())
            .map(|(k, _)| *k)
            .unwrap_or_else(|| panic!("no {phase:?} in the log"))
    };
    let (k_task, k_park) = (k_of(RunPhase::Task), k_of(RunPhase::Park));
    let k_last = ctrl
        .iter()
        .rfind(|(_, ph)| *ph == RunPhase::Park.code())
        .unwrap()
        .0;
    let q_at = |k: u64| sensor.iter().find(|x| x.seq == k).unwrap().q_rad;
    // The park as planned from what the log says (the run's first sample, its task and park
    // cycles): to rest at the stroke's end, the move to the park pose, the hold.
    let with_pose = StackConfig::from_toml_str(&toml, None).unwrap();
    let plan = PhasePlan::new(&with_pose).unwrap();
    let mut tl = plan
        .begin(&delta_core::Vector3::from(sensor[0].q_rad))
        .unwrap();
    tl.start_task(k_task);
    tl.start_park(&plan, k_park).unwrap();
    let pk = *tl.park().unwrap();
    let mv = pk.park_move.expect("a move to the park pose");
    assert!(pk.k_hold > pk.k_rest + 100, "{pk:?}");
    assert_eq!(pk.k_done, k_last + 1, "the park ends as planned: {pk:?}");
    let dist = |q: [f64; 3]| (0..3).map(|i| (q[i] - p[i]).abs()).fold(0.0, f64::max);
    // Away from the park pose when the move began, there through the final hold.
    assert!(dist(q_at(pk.k_rest)) > 0.1, "{:?}", q_at(pk.k_rest));
    let tol = 2.0 * cfg.approach.settle_tol_rad;
    for k in pk.k_hold + 100..=k_last {
        assert!(dist(q_at(k)) <= tol, "cycle {k}: {:?} vs {p:?}", q_at(k));
    }
    // The move within the approach's speed bound: 20 ms differences of the measured angles,
    // 10 % for the tracking error and the encoder's steps.
    let v_max = cfg.approach.max_joint_speed_rad_s;
    let mut v_peak: f64 = 0.0;
    for k in (pk.k_rest..pk.k_hold - 20).step_by(5) {
        let (a, b) = (q_at(k), q_at(k + 20));
        let v = (0..3)
            .map(|i| (b[i] - a[i]).abs() / 0.02)
            .fold(0.0, f64::max);
        v_peak = v_peak.max(v);
        assert!(v <= 1.1 * v_max, "cycle {k}: {v} rad/s");
    }
    // It moved as planned: a quintic's peak speed, 15 d / (8 T) for its largest joint distance
    // d over its duration T (20 ms differences read a little under the peak).
    let d = (mv.q1_rad - pk.q_rest_rad).abs().max();
    let t_move_s = (pk.k_hold - pk.k_rest) as f64 * plan.period_s();
    let v_plan = 15.0 * d / (8.0 * t_move_s);
    assert!(v_plan <= v_max + 1e-9, "{v_plan} rad/s planned");
    assert!(
        v_peak >= 0.9 * v_plan,
        "{v_peak} rad/s measured, {v_plan} planned"
    );
    assert_plant_stopped(&log, LIMIT_NM, true, "park pose");
}
