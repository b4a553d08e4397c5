//! `supervisor ethercat check --interface IF --workspace-clear [--axis N] [--torque-nm T]
//! [--config FILE] [--json]`: the first power-up check (`ethercat::check`), printed
//! per axis. A real robot moves during it: without `--workspace-clear` it refuses (exit 2),
//! before the bus is opened. Exit 0 when every finding agrees with the configuration, 1 when
//! one disagrees (the key to change is named), 2 bad input (nothing enabled).

use ethercat::check::{self, AxisCheck, CheckRequest};
use serde_json::{Value, json};

use crate::cli::{ArgsEthercatCheck, ethercat_config};
use crate::outcome::{CommandError, CommandResult, Outcome};

/// Runs the check and prints it.
pub fn run(args: &ArgsEthercatCheck) -> CommandResult {
    if !args.workspace_clear {
        return Err(CommandError::bad_input(
            "the check enables each drive and moves its axis (a torque pulse each way, up to \
             0.05 rad): make sure the robot's workspace is clear and the e-stop in reach, then \
             give --workspace-clear. Nothing was started",
        ));
    }
    let cfg = ethercat_config(args.config.as_deref(), &args.interface)
        .map_err(CommandError::bad_input)?;
    let req = CheckRequest {
        axis: args.axis,
        torque_nm: args.torque_nm,
    };
    let axes = check::check(&cfg, &req).map_err(|e| {
        if e.is_bad_input() {
            CommandError::bad_input(e)
        } else {
            CommandError::failed(e)
        }
    })?;
    let agrees = axes.iter().all(AxisCheck::agrees);
    if args.json {
        println!(
            "{}",
            json!({
                "interface": args.interface,
                "agrees": agrees,
                "axes": axes.iter().map(axis_json).collect::<Vec<_>>(),
            })
        );
    } else {
        print!("{}", to_text(&axes));
    }
    Ok(Outcome::success_if(agrees))
}

fn axis_json(a: &AxisCheck) -> Value {
    json!({
        "axis": a.axis,
        "drive": a.drive.to_string(),
        "q_start_rad": a.q_start_rad,
        "inertia_kgm2": a.inertia_kgm2,
        "baseline_counts_s2": a.baseline_counts_s2,
        "pulses": a.pulses.iter().map(|p| json!({
            "torque_nm": p.torque_nm,
            "permille": p.permille,
            "duration_s": p.duration_s,
            "samples": p.samples,
            "moved_counts": p.moved_counts,
            "accel_counts_s2": p.accel_counts_s2,
            "torque_actual_permille": p.torque_actual_permille,
            "tries": p.tries,
        })).collect::<Vec<_>>(),
        "findings": a.findings.iter().map(|f| json!({
            "what": f.what,
            "agrees": f.agrees,
            "detail": f.detail,
            "key": f.key,
        })).collect::<Vec<_>>(),
        "agrees": a.agrees(),
    })
}

fn to_text(axes: &[AxisCheck]) -> String {
    let mut s = String::new();
    for a in axes {
        s += &format!(
            "axis {}: {} at q = {:.4} rad (model inertia {:.4} kg m^2)\n",
            a.axis, a.drive, a.q_start_rad, a.inertia_kgm2
        );
        for p in &a.pulses {
            s += &format!(
                "  pulse {:+.3} N m ({:+} per mille): {:.0} ms, {} samples, moved {} counts, \
                 {:.3e} counts/s^2{}\n",
                p.torque_nm,
                p.permille,
                p.duration_s * 1e3,
                p.samples,
                p.moved_counts,
                p.accel_counts_s2,
                if p.tries > 1 {
                    format!(" ({} tries: the host stalled)", p.tries)
                } else {
                    String::new()
                }
            );
        }
        for f in &a.findings {
            let verdict = match f.agrees {
                Some(true) => "agrees",
                Some(false) => "DISAGREES",
                None => "not measured",
            };
            s += &format!("  {:<15} {verdict}: {}\n", f.what, f.detail);
            if let Some(k) = &f.key {
                s += &format!("  {:<15} change {k}\n", "");
            }
        }
    }
    s
}
