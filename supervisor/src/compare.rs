//! `supervisor compare`: the paper's table (Tables III and IV) through the real processes in
//! lockstep, beside the paper's own figures and the in-process simulation's.

use delta_core::config::{ClockMode, ControllerKind, ScenarioKind, StackConfig};
use serde::Serialize;

use crate::outcome::{CommandError, CommandResult, Outcome, print_report};
use crate::run::{RunError, RunOptions, run_stack};

/// `supervisor compare`: the three laws on the scenario, through the processes; prints the
/// table (or one JSON object). [`Outcome::Failure`] unless every run was clean and matched the
/// in-process simulation bit for bit.
pub fn command(args: &crate::cli::CompareArgs) -> CommandResult {
    let mut cfg = crate::cli::load_config(&args.config).map_err(CommandError::bad_input)?;
    if let Some(s) = args.scenario {
        cfg.run.scenario = s.into();
    }
    if let Some(d) = args.duration_s {
        cfg.run.duration_s = d;
    }
    if cfg.run.scenario == ScenarioKind::Hold {
        return Err(CommandError::bad_input(
            "supervisor compare: the hold scenario has no task motion to compare (use \
             nominal, high-speed or payload-step)",
        ));
    }
    // The paper's protocol, whatever the configuration says of the phases: the robot at rest
    // at the start point, the task only (README, "Control quality").
    cfg.run.phases = false;
    cfg.plant.initial_q_rad = None;
    cfg.validate().map_err(CommandError::bad_input)?;
    crate::launch::preflight::check_fault_injection(&cfg, false)
        .map_err(CommandError::bad_input)?;
    let r = compare(&cfg).map_err(CommandError::failed)?;
    print_report(args.json, &r, CompareReport::to_text)?;
    Ok(Outcome::success_if(r.all_clean && r.all_match_sim))
}

/// One row of the table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CompareRow {
    /// Control law.
    pub controller: String,
    /// RMSE_T through the processes, mm.
    pub rmse_t_mm: Option<f64>,
    /// RMSE_J through the processes, deg.
    pub rmse_j_deg: Option<f64>,
    /// Largest forwarded |tau|, N m.
    pub max_abs_torque_nm: f64,
    /// The in-process simulation's RMSE_T, mm (`None` if it failed).
    pub sim_rmse_t_mm: Option<f64>,
    /// The in-process simulation's RMSE_J, deg.
    pub sim_rmse_j_deg: Option<f64>,
    /// Processes and simulation agree bit for bit (RMSE_T, RMSE_J, max |tau|).
    pub matches_sim: bool,
    /// The paper's RMSE_T, mm (Tables III/IV; none for payload-step).
    pub paper_rmse_t_mm: Option<f64>,
    /// The paper's RMSE_J, deg.
    pub paper_rmse_j_deg: Option<f64>,
    /// Exit code of the run.
    pub exit_code: i32,
    /// Wall time, s.
    pub wall_s: f64,
}

/// The whole comparison.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CompareReport {
    /// Scenario.
    pub scenario: String,
    /// Robot time per run, s.
    pub duration_s: f64,
    /// Rows in the paper's order (ST-SMC, FF-ST-SMC, AFF-ST-SMC).
    pub rows: Vec<CompareRow>,
    /// Improvement of AFF-ST-SMC w.r.t. ST-SMC, % [RMSE_T, RMSE_J].
    pub improvement_vs_st_smc_pct: [Option<f64>; 2],
    /// Improvement of AFF-ST-SMC w.r.t. FF-ST-SMC, % [RMSE_T, RMSE_J].
    pub improvement_vs_ff_st_smc_pct: [Option<f64>; 2],
    /// The paper's improvements w.r.t. ST-SMC, %.
    pub paper_improvement_vs_st_smc_pct: Option<[f64; 2]>,
    /// The paper's improvements w.r.t. FF-ST-SMC, %.
    pub paper_improvement_vs_ff_st_smc_pct: Option<[f64; 2]>,
    /// Every row matches the in-process simulation.
    pub all_match_sim: bool,
    /// Every run ended cleanly.
    pub all_clean: bool,
}

/// The paper's table: `[RMSE_T mm, RMSE_J deg]` per controller (ST, FF, AFF), then the
/// improvements of AFF w.r.t. ST-SMC and w.r.t. FF-ST-SMC, %.
pub type PaperTable = ([[f64; 2]; 3], [f64; 2], [f64; 2]);

/// The paper's figures (Table III nominal, Table IV high speed).
pub fn paper_figures(s: ScenarioKind) -> Option<PaperTable> {
    match s {
        ScenarioKind::Nominal => Some((
            [[0.5278, 0.1297], [0.1031, 0.025], [0.089, 0.0216]],
            [83.14, 83.35],
            [13.68, 13.6],
        )),
        ScenarioKind::HighSpeed => Some((
            [[0.8205, 0.2136], [0.2053, 0.0545], [0.193, 0.0514]],
            [76.48, 75.94],
            [6.0, 5.69],
        )),
        ScenarioKind::PayloadStep | ScenarioKind::Hold | ScenarioKind::PickPlace => None,
    }
}

fn improvement(base: Option<f64>, new: Option<f64>) -> Option<f64> {
    match (base, new) {
        (Some(b), Some(n)) if b > 0.0 => Some(100.0 * (b - n) / b),
        _ => None,
    }
}

/// Runs the three controllers through the processes (lockstep) and the simulation.
pub fn compare(cfg: &StackConfig) -> Result<CompareReport, RunError> {
    let paper = paper_figures(cfg.run.scenario);
    let mut rows = Vec::new();
    for (i, kind) in ControllerKind::ALL.iter().enumerate() {
        let mut c = cfg.clone();
        c.run.clock = ClockMode::Lockstep;
        c.run.controller = *kind;
        c.run.instance = format!("{}-cmp{}", truncate(&cfg.run.instance, 40), i);
        let s = run_stack(&c, &RunOptions::default())?;
        let sim = delta_core::sim::simulate(&c).ok();
        let matches_sim = sim.as_ref().is_some_and(|r| {
            s.rmse_t_mm.map(f64::to_bits) == Some(r.rmse_t_mm.to_bits())
                && s.rmse_j_deg.map(f64::to_bits) == Some(r.rmse_j_deg.to_bits())
                && s.max_abs_torque_nm.to_bits() == r.max_abs_torque_nm.to_bits()
        });
        rows.push(CompareRow {
            controller: kind.as_str().into(),
            rmse_t_mm: s.rmse_t_mm,
            rmse_j_deg: s.rmse_j_deg,
            max_abs_torque_nm: s.max_abs_torque_nm,
            sim_rmse_t_mm: sim.as_ref().map(|r| r.rmse_t_mm),
            sim_rmse_j_deg: sim.as_ref().map(|r| r.rmse_j_deg),
            matches_sim,
            paper_rmse_t_mm: paper.map(|p| p.0[i][0]),
            paper_rmse_j_deg: paper.map(|p| p.0[i][1]),
            exit_code: s.exit_code,
            wall_s: s.wall_s,
        });
        if delta_rt::signal::stop_requested() {
            break;
        }
    }
    let get = |i: usize| rows.get(i).map(|r| (r.rmse_t_mm, r.rmse_j_deg));
    let (st, ff, aff) = (get(0), get(1), get(2));
    let imp = |b: Option<(Option<f64>, Option<f64>)>| match (b, aff) {
        (Some(b), Some(a)) => [improvement(b.0, a.0), improvement(b.1, a.1)],
        _ => [None, None],
    };
    Ok(CompareReport {
        scenario: cfg.run.scenario.as_str().into(),
        duration_s: cfg.run.duration_s,
        improvement_vs_st_smc_pct: imp(st),
        improvement_vs_ff_st_smc_pct: imp(ff),
        paper_improvement_vs_st_smc_pct: paper.map(|p| p.1),
        paper_improvement_vs_ff_st_smc_pct: paper.map(|p| p.2),
        all_match_sim: rows.len() == 3 && rows.iter().all(|r| r.matches_sim),
        all_clean: rows.len() == 3 && rows.iter().all(|r| r.exit_code == 0),
        rows,
    })
}

fn truncate(s: &str, n: usize) -> &str {
    &s[..s.len().min(n)]
}

impl CompareReport {
    /// The table as text.
    pub fn to_text(&self) -> String {
        let f = |v: Option<f64>, d: usize| v.map_or("-".to_string(), |x| format!("{x:.d$}"));
        let mut s = format!(
            "Scenario {} ({} s per controller, lockstep through the processes)\n\n",
            self.scenario, self.duration_s
        );
        s += &format!(
            "{:<28} {:>12} {:>12} {:>12} {:>12} {:>10} {:>10}\n",
            "", "RMSE_T [mm]", "RMSE_J [deg]", "paper T", "paper J", "max|tau|", "= sim"
        );
        for r in &self.rows {
            s += &format!(
                "{:<28} {:>12} {:>12} {:>12} {:>12} {:>10.3} {:>10}\n",
                r.controller,
                f(r.rmse_t_mm, 4),
                f(r.rmse_j_deg, 4),
                f(r.paper_rmse_t_mm, 4),
                f(r.paper_rmse_j_deg, 4),
                r.max_abs_torque_nm,
                if r.matches_sim { "yes" } else { "NO" }
            );
        }
        let p = |v: Option<[f64; 2]>, i: usize| v.map(|a| a[i]);
        s += &format!(
            "{:<28} {:>11}% {:>11}% {:>11}% {:>11}%\n",
            "Improvements w.r.t ST-SMC",
            f(self.improvement_vs_st_smc_pct[0], 2),
            f(self.improvement_vs_st_smc_pct[1], 2),
            f(p(self.paper_improvement_vs_st_smc_pct, 0), 2),
            f(p(self.paper_improvement_vs_st_smc_pct, 1), 2),
        );
        s += &format!(
            "{:<28} {:>11}% {:>11}% {:>11}% {:>11}%\n",
            "Improvements w.r.t FF-ST-SMC",
            f(self.improvement_vs_ff_st_smc_pct[0], 2),
            f(self.improvement_vs_ff_st_smc_pct[1], 2),
            f(p(self.paper_improvement_vs_ff_st_smc_pct, 0), 2),
            f(p(self.paper_improvement_vs_ff_st_smc_pct, 1), 2),
        );
        s += &format!(
            "\nprocesses vs in-process simulation: {}\n",
            if self.all_match_sim {
                "identical (bit for bit)"
            } else {
                "DIFFERENT"
            }
        );
        s
    }
}
