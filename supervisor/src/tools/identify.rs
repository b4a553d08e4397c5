//! `supervisor identify`: the robot's inverse dynamic model from a run (issue 29), with
//! [`delta_core::identification`].
//!
//! - `--from LOG.mcap`: fits a recorded run. The log is read in one pass
//!   ([`recorder::reader::stream_run`], as `supervisor replay` reads it): its configuration
//!   (`delta.run` metadata, `config_toml`: the robot's geometry, the period) and the sensor
//!   samples. The fit takes, per cycle `k`, the measured angles `q_rad` of sample `k` and the
//!   torque the plant applied over the period that follows (`tau_applied_nm` of sample
//!   `k + 1`), over the longest stretch of consecutive cycles in which the torque in effect
//!   was the controller's (`normal`: not the hold before the first torque, not the safe stop).
//! - `--excite`: the excitation (`design_excitation` for the configuration's limits, tracked
//!   by FF-ST-SMC) **in process, on the simulated plant** of `[plant]`
//!   ([`run_excitation_in_process`]), not through the stack's processes; it is written as a
//!   log of the recorder's layout (`--record FILE`, default `identify-excite.mcap`) and then
//!   fitted as `--from` that log.
//!
//! Output: the estimates with their standard deviations (also in %), the condition number,
//! the residual RMS and `R^2` per joint, the validation RMS per joint (on `--validate LOG`,
//! otherwise the paper's ellipse tracked by FF-ST-SMC on the simulated plant of the
//! configuration, in process), `LOG.model.toml` (the `[model]` snippet, which `--config`
//! takes as it is) and `LOG.torque_fit.svg` (measured against predicted torque per joint),
//! beside the log. Exit 0: fitted; 1: the fit does not describe a Delta robot (no snippet);
//! 2: bad input (missing file, a log without the sensor samples or the configuration, too
//! short, not exciting a parameter, non-finite samples).

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use delta_core::Vector3;
use delta_core::config::{ControllerKind, StackConfig};
use delta_core::identification::{
    ExcitationDesignOptions, ExcitationLimits, FitOptions, FitReport, IdentError, IdentSample,
    ValidationReport, default_centre_q_rad, design_excitation, fit, run_excitation_in_process,
    validate,
};
use delta_core::sim::{SimOptions, simulate_with};
use recorder::messages::{ModeRecord, SensorRecord};
use recorder::plots::{LineFigure, Series, render_lines};
use recorder::reader::{Decoded, Item, ReadOptions};
use serde::Serialize;

use crate::cli::ArgsIdentify;
use crate::outcome::{CommandError, CommandResult, Outcome, print_report};

/// Where `--excite` records when `--record` is not given.
pub const DEFAULT_EXCITE_LOG: &str = "identify-excite.mcap";

/// Length of the in-process validation on the paper's ellipse, s.
const VALIDATION_S: f64 = 10.0;

/// The report (`--json` prints it as one object).
#[derive(Debug, Clone, Serialize)]
pub struct IdentifyReport {
    /// The fitted log.
    pub log: String,
    /// `[I_arm (kg m^2), m_tp (kg), m_req (kg m)]`.
    pub theta: [f64; 3],
    /// Their standard deviations.
    pub theta_std: [f64; 3],
    /// Their standard deviations in % of the estimates.
    pub theta_std_percent: [f64; 3],
    /// Viscous friction per joint, N m s/rad.
    pub viscous_nms_per_rad: [f64; 3],
    /// Their standard deviations.
    pub viscous_nms_per_rad_std: [f64; 3],
    /// Coulomb friction per joint, N m.
    pub coulomb_nm: [f64; 3],
    /// Their standard deviations.
    pub coulomb_nm_std: [f64; 3],
    /// Condition number of the column-scaled observation matrix.
    pub condition_number: f64,
    /// Residual torque RMS per joint, N m.
    pub residual_rms_nm: [f64; 3],
    /// `R^2` per joint.
    pub r_squared: [f64; 3],
    /// Samples fitted.
    pub samples: usize,
    /// Validation: RMS of measured minus predicted torque per joint, N m.
    pub validation_rms_nm: [f64; 3],
    /// Validation: RMS of the measured torque per joint, N m.
    pub validation_torque_rms_nm: [f64; 3],
    /// What the validation ran on.
    pub validation: String,
    /// The fit's warnings.
    pub warnings: Vec<String>,
    /// The `[model]` snippet written (`None`: the fit does not describe the robot).
    pub snippet: Option<String>,
    /// The plot of measured against predicted torque.
    pub svg: Option<String>,
    /// `--excite`: how the excitation ran.
    pub excitation: Option<String>,
}

/// The command.
pub fn run(args: &ArgsIdentify) -> CommandResult {
    let (log, excitation) = match (&args.from, args.excite) {
        (Some(_), true) => {
            return Err(CommandError::bad_input(
                "give either --from LOG or --excite, not both",
            ));
        }
        (None, false) => {
            return Err(CommandError::bad_input(
                "give --from LOG.mcap (fit a recorded run) or --excite (run the excitation)",
            ));
        }
        (Some(p), false) => {
            if args.duration_s.is_some() || args.record.is_some() {
                return Err(CommandError::bad_input(
                    "--duration-s and --record go with --excite",
                ));
            }
            (p.clone(), None)
        }
        (None, true) => {
            let (path, what) = excite(args)?;
            (path, Some(what))
        }
    };
    let overlay = if excitation.is_some() {
        None
    } else {
        args.config.as_deref()
    };
    let (cfg, samples) = read_samples(&log, overlay)?;
    let opts = FitOptions::default();
    let report = fit(&cfg.robot, &samples, &opts).map_err(|e| fit_error(&log, &e))?;
    let (validation, v) = match &args.validate {
        Some(p) => {
            let (vcfg, vs) = read_samples(p, overlay)?;
            let v =
                validate(&vcfg.robot, &report.model, &vs, &opts).map_err(|e| fit_error(p, &e))?;
            (format!("the recorded run {}", p.display()), v)
        }
        None => (
            format!(
                "the paper's ellipse (nominal, {VALIDATION_S} s), FF-ST-SMC on the simulated \
                 plant of the configuration, in process"
            ),
            validate_on_ellipse(&cfg, &report, &opts)?,
        ),
    };
    let svg_path = side_path(&log, "torque_fit.svg");
    std::fs::write(&svg_path, torque_svg(&report))
        .map_err(|e| CommandError::failed(format!("{}: {e}", svg_path.display())))?;
    let snippet = match report.to_toml_snippet() {
        Ok(text) => {
            let p = side_path(&log, "model.toml");
            std::fs::write(&p, text)
                .map_err(|e| CommandError::failed(format!("{}: {e}", p.display())))?;
            Some(p.display().to_string())
        }
        Err(_) => None,
    };
    let described = snippet.is_some();
    let out = IdentifyReport {
        log: log.display().to_string(),
        theta: report.model.theta.into(),
        theta_std: report.theta_std(),
        theta_std_percent: std::array::from_fn(|i| report.std_percent()[i]),
        viscous_nms_per_rad: report.model.viscous_nms_per_rad,
        viscous_nms_per_rad_std: report.viscous_std(),
        coulomb_nm: report.model.coulomb_nm,
        coulomb_nm_std: report.coulomb_std(),
        condition_number: report.condition_number,
        residual_rms_nm: report.residual_rms_nm,
        r_squared: report.r_squared,
        samples: report.samples,
        validation_rms_nm: v.rms_error_nm,
        validation_torque_rms_nm: v.torque_rms_nm,
        validation,
        warnings: report.warnings.iter().map(|w| w.to_string()).collect(),
        snippet,
        svg: Some(svg_path.display().to_string()),
        excitation,
    };
    print_report(args.json, &out, |r| render_text(r, &report))?;
    Ok(Outcome::success_if(described))
}

/// A fit's error: bad input (the log does not allow a fit), naming the log.
fn fit_error(log: &Path, e: &IdentError) -> CommandError {
    CommandError::bad_input(format!("{}: {e}", log.display()))
}

/// `LOG.<suffix>` beside the log (`run.mcap` -> `run.model.toml`).
pub fn side_path(log: &Path, suffix: &str) -> PathBuf {
    let stem = log.file_stem().map_or_else(
        || "identify".to_owned(),
        |s| s.to_string_lossy().into_owned(),
    );
    log.with_file_name(format!("{stem}.{suffix}"))
}

/// `--excite`: the designed excitation on the simulated plant, in process, recorded.
fn excite(args: &ArgsIdentify) -> Result<(PathBuf, String), CommandError> {
    let cfg = match &args.config {
        Some(p) => StackConfig::from_file(p).map_err(CommandError::bad_input)?,
        None => StackConfig::default(),
    };
    cfg.validate().map_err(CommandError::bad_input)?;
    let centre = default_centre_q_rad(&cfg.robot).map_err(CommandError::bad_input)?;
    let design = design_excitation(
        &cfg.robot,
        centre,
        &ExcitationLimits::from_config(&cfg),
        &ExcitationDesignOptions::default(),
    )
    .map_err(CommandError::bad_input)?;
    let mut exc = design.excitation;
    if let Some(d) = args.duration_s {
        if !(d.is_finite() && d > 0.0) {
            return Err(CommandError::bad_input(format!(
                "--duration-s must be a positive number of seconds, got {d}"
            )));
        }
        let periods = (d / exc.period_s()).ceil().max(1.0) as u32;
        exc = exc.with_periods(periods);
    }
    let run = run_excitation_in_process(&cfg, &exc, ControllerKind::FfStSmc)
        .map_err(CommandError::failed)?;
    let path = args
        .record
        .clone()
        .unwrap_or_else(|| PathBuf::from(DEFAULT_EXCITE_LOG));
    write_log(&path, &cfg, &run.samples)?;
    let what = format!(
        "in process on the simulated plant (not through the stack's processes): {} periods \
         of {:.1} s ({:.1} s), condition number of the design {:.1}, FF-ST-SMC, max |tau| \
         {:.2} N m, clamped cycles {}, recorded to {}",
        exc.periods(),
        exc.period_s(),
        exc.duration_s(),
        design.condition_number,
        run.max_abs_torque_nm,
        run.clamped_cycles,
        path.display()
    );
    Ok((path, what))
}

/// Writes `samples` as a log of the recorder's layout: the `delta.run` metadata (with the
/// configuration) and one `/delta/sensor` record per cycle (`tau_applied_nm` of cycle `k`:
/// the torque applied over the period before it, as the plant reports it).
fn write_log(path: &Path, cfg: &StackConfig, samples: &[IdentSample]) -> Result<(), CommandError> {
    let err = |e: &dyn std::fmt::Display| CommandError::failed(format!("{}: {e}", path.display()));
    let clock = recorder::writer::LogClock::virtual_from_now(cfg.run.period_ns);
    let mut w =
        recorder::writer::LogWriter::create(path, &cfg.recorder, clock).map_err(|e| err(&e))?;
    let mut meta = BTreeMap::new();
    meta.insert("controller".into(), "ff-st-smc".into());
    meta.insert("scenario".into(), "identify-excite".into());
    meta.insert("payload_types".into(), recorder::convert::payload_types());
    meta.insert("config_toml".into(), cfg.to_toml_string());
    w.write_metadata(recorder::writer::METADATA_RUN, meta)
        .map_err(|e| err(&e))?;
    let period_ns = cfg.run.period_ns;
    for (k, s) in samples.iter().enumerate() {
        let (applied, mode, applied_seq) = match k.checked_sub(1) {
            Some(prev) => (samples[prev].tau_nm, ModeRecord::Normal, prev as u64),
            None => (Vector3::zeros(), ModeRecord::Off, u64::MAX),
        };
        let t = k as u64 * period_ns;
        w.write_record(&SensorRecord {
            seq: k as u64,
            t_sample_ns: t,
            t_publish_ns: t,
            q_rad: s.q_rad.into(),
            tau_applied_nm: applied.into(),
            tau_applied_seq: applied_seq,
            tau_applied_gate_seq: applied_seq,
            tau_applied_mode: mode,
            watchdog_tripped: false,
            torque_non_finite: false,
            torque_gaps: 0,
            refused_torques: 0,
            published: k as u64 + 1,
        })
        .map_err(|e| err(&e))?;
    }
    w.finish().map_err(|e| err(&e))?;
    Ok(())
}

/// Reads a log's configuration (with `--config`'s overlay) and its samples as the fit takes
/// them (module doc).
pub fn read_samples(
    log: &Path,
    overlay: Option<&Path>,
) -> Result<(StackConfig, Vec<IdentSample>), CommandError> {
    let name = log.display().to_string();
    if !log.exists() {
        return Err(CommandError::bad_input(format!("{name}: no such file")));
    }
    let overlay_text = match overlay {
        Some(p) => Some(
            std::fs::read_to_string(p)
                .map_err(|e| CommandError::bad_input(format!("{}: {e}", p.display())))?,
        ),
        None => None,
    };
    let mut meta = crate::tools::replay::Metadata::new();
    let mut sensor: Vec<SensorRecord> = Vec::new();
    let read = recorder::reader::stream_run(log, ReadOptions::LENIENT, |item| {
        match item {
            Item::Metadata(m) => {
                meta.entry(m.name.clone())
                    .or_default()
                    .extend(m.metadata.clone());
            }
            Item::Message(_, Decoded::Sensor(s)) => sensor.push(*s),
            _ => {}
        }
        ControlFlow::Continue(())
    })
    .map_err(|e| CommandError::bad_input(format!("{name}: {e}")))?;
    if read.files.iter().all(|f| f.read.is_none()) {
        return Err(CommandError::bad_input(format!(
            "{name}: unreadable: {}",
            read.problems().join("; ")
        )));
    }
    let Some(run_meta) = meta.get(recorder::writer::METADATA_RUN) else {
        return Err(CommandError::bad_input(format!(
            "{name}: no delta.run metadata (not a log of delta-rt's recorder)"
        )));
    };
    if let Some(logged) = run_meta.get("payload_types")
        && *logged != recorder::convert::payload_types()
    {
        return Err(CommandError::bad_input(format!(
            "{name}: the log's message layout ({logged}) is not this build's ({})",
            recorder::convert::payload_types()
        )));
    }
    let cfg = crate::tools::replay::config_of(&name, &meta, overlay_text.as_deref())
        .map_err(CommandError::bad_input)?;
    if sensor.is_empty() {
        return Err(CommandError::bad_input(format!(
            "{name}: no /delta/sensor samples: the fit needs the measured angles and the \
             applied torque"
        )));
    }
    let samples = samples_of(&mut sensor, cfg.period_s());
    let n = samples.len();
    let duration_s = n.saturating_sub(1) as f64 * cfg.period_s();
    if duration_s < delta_core::identification::fit::MIN_FIT_DURATION_S {
        return Err(CommandError::bad_input(format!(
            "{name}: too short: {n} consecutive cycles under the controller's torque \
             ({duration_s:.3} s); the fit needs at least {} s",
            delta_core::identification::fit::MIN_FIT_DURATION_S
        )));
    }
    Ok((cfg, samples))
}

/// The longest stretch of consecutive cycles `k` with the controller's torque in effect over
/// the period after `k`: `(t = k period, q_k, tau_applied of k + 1)`.
fn samples_of(sensor: &mut [SensorRecord], period_s: f64) -> Vec<IdentSample> {
    sensor.sort_by_key(|s| s.seq);
    let usable = |a: &SensorRecord, b: &SensorRecord| {
        b.seq == a.seq + 1 && b.tau_applied_mode == ModeRecord::Normal
    };
    let (mut best, mut start) = ((0, 0), 0);
    for i in 0..sensor.len() {
        let extends = i + 1 < sensor.len() && usable(&sensor[i], &sensor[i + 1]);
        if !extends {
            // Samples start..=i-... : those with a usable successor are start..i.
            if i - start > best.1 - best.0 {
                best = (start, i);
            }
            start = i + 1;
        }
    }
    (best.0..best.1)
        .map(|i| IdentSample {
            t_s: sensor[i].seq as f64 * period_s,
            q_rad: Vector3::from(sensor[i].q_rad),
            tau_nm: Vector3::from(sensor[i + 1].tau_applied_nm),
        })
        .collect()
}

/// The validation on the paper's ellipse: FF-ST-SMC on the simulated plant of `cfg`, in
/// process, with the torque the plant applied.
fn validate_on_ellipse(
    cfg: &StackConfig,
    report: &FitReport,
    opts: &FitOptions,
) -> Result<ValidationReport, CommandError> {
    let mut sim_cfg = StackConfig::paper_protocol();
    sim_cfg.robot = cfg.robot;
    sim_cfg.plant = cfg.plant.clone();
    sim_cfg.plant.initial_q_rad = None;
    sim_cfg.run.duration_s = VALIDATION_S;
    let run = simulate_with(
        &sim_cfg,
        &SimOptions {
            controller: Some(ControllerKind::FfStSmc),
            trace_decimation: Some(1),
            ..SimOptions::default()
        },
    )
    .map_err(|e| CommandError::failed(format!("the validation run on the ellipse: {e}")))?;
    let samples: Vec<IdentSample> = run
        .trace
        .unwrap_or_default()
        .iter()
        .map(|s| IdentSample {
            t_s: s.t_s,
            q_rad: s.q_meas_rad,
            tau_nm: s.tau_nm,
        })
        .collect();
    validate(&sim_cfg.robot, &report.model, &samples, opts)
        .map_err(|e| CommandError::failed(format!("the validation on the ellipse: {e}")))
}

/// Measured against predicted torque, one figure per joint stacked in one SVG (the report's
/// figures, `recorder::plots`).
pub fn torque_svg(report: &FitReport) -> String {
    let figures: Vec<String> = (0..3)
        .map(|j| {
            let pts = |f: &dyn Fn(&delta_core::identification::TorqueSample) -> f64| {
                report.trace.iter().map(|s| (s.t_s, f(s))).collect()
            };
            render_lines(&LineFigure {
                title: format!(
                    "Joint {}: measured and predicted torque (R^2 {:.4}, residual RMS {:.4} N m)",
                    j + 1,
                    report.r_squared[j],
                    report.residual_rms_nm[j]
                ),
                x_label: "time (s)".into(),
                y_label: "torque (N m)".into(),
                series: vec![
                    Series {
                        name: format!("measured tau_{}", j + 1),
                        points: pts(&|s| s.measured_nm[j]),
                    },
                    Series {
                        name: format!("predicted tau_{}", j + 1),
                        points: pts(&|s| s.predicted_nm[j]),
                    },
                ],
                hlines: vec![],
                x_range: None,
            })
        })
        .collect();
    stack_svgs(&figures)
}

/// The figures one below the other in one SVG (each keeps its own size).
fn stack_svgs(figures: &[String]) -> String {
    let attr = |svg: &str, key: &str| -> f64 {
        let head = &svg[..svg.find('>').unwrap_or(svg.len())];
        let pat = format!(" {key}=\"");
        head.find(&pat)
            .and_then(|i| {
                let rest = &head[i + pat.len()..];
                rest[..rest.find('"')?].parse().ok()
            })
            .unwrap_or(0.0)
    };
    let width = figures.iter().map(|f| attr(f, "width")).fold(0.0, f64::max);
    let mut y = 0.0;
    let mut body = String::new();
    for f in figures {
        let h = attr(f, "height");
        let inner = f.trim_start().strip_prefix("<svg").unwrap_or(f);
        body.push_str(&format!("<svg y=\"{y}\"{inner}\n"));
        y += h;
    }
    format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{y}\" \
         viewBox=\"0 0 {width} {y}\">\n{body}</svg>\n"
    )
}

/// The text report.
fn render_text(r: &IdentifyReport, fit: &FitReport) -> String {
    let mut s = format!("delta-rt identify: {}\n", r.log);
    if let Some(e) = &r.excitation {
        s.push_str(&format!("  excitation       {e}\n"));
    }
    s.push_str(&format!(
        "  samples          {} (rows per joint {:?})\n",
        r.samples, fit.rows_per_joint
    ));
    let pct = fit.std_percent();
    let x = fit.model.as_vector();
    let names = [
        "I_arm (kg m^2)",
        "m_tp (kg)",
        "m_req (kg m)",
        "b_1 (N m s/rad)",
        "b_2 (N m s/rad)",
        "b_3 (N m s/rad)",
        "c_1 (N m)",
        "c_2 (N m)",
        "c_3 (N m)",
    ];
    for (c, n) in names.iter().enumerate() {
        s.push_str(&format!(
            "  {n:16} {:>12.6e}  std {:.2e} ({:.2} %)\n",
            x[c], fit.std[c], pct[c]
        ));
    }
    let v3 = |v: &[f64; 3]| format!("[{:.4}, {:.4}, {:.4}]", v[0], v[1], v[2]);
    s.push_str(&format!(
        "  condition number {:.1}\n  residual RMS     {} N m   R^2 [{:.4}, {:.4}, {:.4}]\n",
        r.condition_number,
        v3(&r.residual_rms_nm),
        r.r_squared[0],
        r.r_squared[1],
        r.r_squared[2]
    ));
    s.push_str(&format!(
        "  validation RMS   {} N m (of torque RMS {} N m) on {}\n",
        v3(&r.validation_rms_nm),
        v3(&r.validation_torque_rms_nm),
        r.validation
    ));
    for w in &r.warnings {
        s.push_str(&format!("  warning          {w}\n"));
    }
    match &r.snippet {
        Some(p) => s.push_str(&format!("  [model] snippet  {p} (use it with --config)\n")),
        None => s.push_str("  [model] snippet  none: the fit does not describe a Delta robot\n"),
    }
    if let Some(p) = &r.svg {
        s.push_str(&format!("  plot             {p}\n"));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_the_log_is_named_expect_the_outputs_beside_it() {
        assert_eq!(
            side_path(Path::new("/tmp/runs/a.mcap"), "model.toml"),
            PathBuf::from("/tmp/runs/a.model.toml")
        );
    }

    #[test]
    fn when_figures_are_stacked_expect_one_svg_of_their_heights() {
        let f = "<svg xmlns=\"x\" width=\"900\" height=\"400\" viewBox=\"0 0 900 400\"><g/></svg>"
            .to_owned();
        let s = stack_svgs(&[f.clone(), f]);
        assert!(
            s.starts_with("<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"900\" height=\"800\"")
        );
        assert!(s.contains("<svg y=\"400\" xmlns"));
    }

    #[test]
    fn when_the_torque_is_off_at_the_ends_expect_the_stretch_between() {
        let rec = |seq: u64, mode: ModeRecord| SensorRecord {
            seq,
            t_sample_ns: 0,
            t_publish_ns: 0,
            q_rad: [seq as f64; 3],
            tau_applied_nm: [seq as f64 * 10.0; 3],
            tau_applied_seq: 0,
            tau_applied_gate_seq: 0,
            tau_applied_mode: mode,
            watchdog_tripped: false,
            torque_non_finite: false,
            torque_gaps: 0,
            refused_torques: 0,
            published: 0,
        };
        use ModeRecord::{Normal, Off};
        let mut s = vec![
            rec(0, Off),
            rec(1, Normal),
            rec(2, Normal),
            rec(3, Normal),
            rec(4, Off),
            rec(6, Normal),
            rec(7, Normal),
        ];
        let got = samples_of(&mut s, 0.001);
        assert_eq!(got.len(), 3);
        assert_eq!(got[0].q_rad[0], 0.0);
        assert_eq!(got[0].tau_nm[0], 10.0);
        assert_eq!(got[2].q_rad[0], 2.0);
        assert_eq!(got[2].tau_nm[0], 30.0);
    }
}
