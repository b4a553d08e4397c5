//! The table of docs/CONTROL_STUDY.md, "Compensating one period of transport": RMSE_T over
//! 10 s (the study's runs) of the three laws, the torque applied `d` periods late
//! (`SimOptions::torque_delay_cycles`), with a prediction horizon of `h` periods
//! (`control.delay_compensation_periods`; 0: none). Deterministic.
//!
//! `cargo run --release -p delta_core --example delay_compensation`

use delta_core::config::{ControllerKind, ScenarioKind, StackConfig};
use delta_core::sim::{SimOptions, simulate_with};

fn cell(kind: ControllerKind, scenario: ScenarioKind, delay: u32, horizon: f64) -> String {
    let mut cfg = StackConfig::default();
    cfg.run.controller = kind;
    cfg.run.scenario = scenario;
    cfg.run.duration_s = 10.0;
    cfg.control.delay_compensation_periods = horizon;
    let opts = SimOptions {
        torque_delay_cycles: delay,
        transient_s: 2.0,
        ..SimOptions::default()
    };
    match simulate_with(&cfg, &opts) {
        Ok(r) => format!("{:.4}", r.rmse_t_mm),
        Err(e) => format!("stopped: {e}"),
    }
}

fn main() {
    let columns = [
        (0, 0.0),
        (1, 0.0),
        (1, 0.5),
        (1, 1.0),
        (2, 0.0),
        (2, 1.0),
        (2, 1.5),
    ];
    println!(
        "| scenario | law | {} |",
        columns
            .iter()
            .map(|(d, h)| format!("delay {d}, horizon {h}"))
            .collect::<Vec<_>>()
            .join(" | ")
    );
    println!("|---|---|{}", "---|".repeat(columns.len()));
    for scenario in [ScenarioKind::Nominal, ScenarioKind::HighSpeed] {
        for kind in [
            ControllerKind::StSmc,
            ControllerKind::FfStSmc,
            ControllerKind::AffStSmc,
        ] {
            let cells: Vec<String> = columns
                .iter()
                .map(|(d, h)| cell(kind, scenario, *d, *h))
                .collect();
            println!(
                "| {} | {} | {} |",
                scenario.as_str(),
                kind.as_str(),
                cells.join(" | ")
            );
        }
    }
}
