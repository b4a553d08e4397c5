//! `recorder report --plots DIR`: SVG figures like the paper's Fig. 5-12, written by hand
//! (no plotting library, no system libraries).
//!
//! - `cartesian_errors.svg`: e_x, e_y, e_z (mm) against time (Fig. 5 / 9);
//! - `cartesian_errors_zoom.svg`: the same within [5.5, 6.5] s (Fig. 6 / 10);
//! - `estimated_mass.svg`: the estimated plate mass m_tp (kg) (Fig. 7 / 11);
//! - `torques.svg`: applied torques (N m) against the +/- limit (Fig. 8 / 12);
//! - `latency_histogram.svg`: wake-up latency and sensor-to-torque latency (us).
//!
//! Long series are reduced to the minimum and maximum per horizontal pixel, so the envelope
//! (and every spike) survives and the file stays small. The series are gathered as the log is
//! read ([`PlotData`], filled by the report's one pass): each keeps the first, lowest, highest
//! and last point of at most [`SERIES_BUCKETS`] time buckets, which double in width as the run
//! grows, so their memory does not grow with the log.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::hist::Hist;
use crate::messages::GatedTorqueRecord;

/// Errors of writing the figures.
#[derive(Debug, Error)]
pub enum PlotError {
    /// The directory or a file could not be written.
    #[error("cannot write {path}: {source}")]
    Io {
        /// Path.
        path: String,
        /// Underlying error.
        source: std::io::Error,
    },
}

const WIDTH: f64 = 960.0;
const HEIGHT: f64 = 540.0;
const LEFT: f64 = 90.0;
const RIGHT: f64 = 30.0;
const TOP: f64 = 50.0;
const BOTTOM: f64 = 70.0;
const COLORS: [&str; 4] = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd"];

/// One line of a figure.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend.
    pub name: String,
    /// Points `(x, y)`.
    pub points: Vec<(f64, f64)>,
}

/// A horizontal reference line (a limit).
#[derive(Debug, Clone)]
pub struct HLine {
    /// Value on the y axis.
    pub y: f64,
    /// Legend.
    pub name: String,
}

/// A line figure.
#[derive(Debug, Clone)]
pub struct LineFigure {
    /// Title.
    pub title: String,
    /// Label of the x axis, with its unit.
    pub x_label: String,
    /// Label of the y axis, with its unit.
    pub y_label: String,
    /// The lines.
    pub series: Vec<Series>,
    /// Dashed reference lines.
    pub hlines: Vec<HLine>,
    /// Shown x range; the data's range if `None`.
    pub x_range: Option<(f64, f64)>,
}

/// "Nice" tick positions covering `[lo, hi]`.
pub fn ticks(lo: f64, hi: f64, target: usize) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite()) || hi <= lo {
        return vec![lo];
    }
    let raw = (hi - lo) / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() * step;
    let mut v = Vec::new();
    let mut t = first;
    while t <= hi + step * 1e-9 && v.len() < 100 {
        v.push(if t.abs() < step * 1e-9 { 0.0 } else { t });
        t += step;
    }
    v
}

fn fmt_tick(v: f64) -> String {
    let s = format!("{v:.6}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".into() } else { s.into() }
}

/// Tick label of a log10 count axis: the count itself at the decades (1, 10, 100...), no
/// label between them.
fn log_count_tick(v: f64) -> String {
    if (v - v.round()).abs() < 1e-9 && (0.0..=15.0).contains(&v) {
        format!("{}", 10u64.pow(v.round() as u32))
    } else {
        String::new()
    }
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// Keeps the first, minimum, maximum and last point of each of `buckets` x intervals.
pub fn decimate(points: &[(f64, f64)], x0: f64, x1: f64, buckets: usize) -> Vec<(f64, f64)> {
    if points.len() <= 4 * buckets || x1 <= x0 {
        return points
            .iter()
            .copied()
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .collect();
    }
    let mut out = Vec::with_capacity(4 * buckets);
    let mut current: Option<(usize, [(f64, f64); 4])> = None;
    let flush = |b: Option<(usize, [(f64, f64); 4])>, out: &mut Vec<(f64, f64)>| {
        if let Some((_, [first, min, max, last])) = b {
            let mut pts = [first, min, max, last];
            pts.sort_by(|a, b| a.0.total_cmp(&b.0));
            for p in pts {
                if out.last() != Some(&p) {
                    out.push(p);
                }
            }
        }
    };
    for &(x, y) in points {
        if !(x.is_finite() && y.is_finite()) {
            continue;
        }
        let b = (((x - x0) / (x1 - x0)) * buckets as f64).floor().max(0.0) as usize;
        match &mut current {
            Some((cb, acc)) if *cb == b => {
                if y < acc[1].1 {
                    acc[1] = (x, y);
                }
                if y > acc[2].1 {
                    acc[2] = (x, y);
                }
                acc[3] = (x, y);
            }
            _ => {
                flush(current.take(), &mut out);
                current = Some((b, [(x, y); 4]));
            }
        }
    }
    flush(current, &mut out);
    out
}

fn frame(
    s: &mut String,
    title: &str,
    x_label: &str,
    y_label: &str,
    (x0, x1): (f64, f64),
    (y0, y1): (f64, f64),
    y_tick: fn(f64) -> String,
) {
    let pw = WIDTH - LEFT - RIGHT;
    let ph = HEIGHT - TOP - BOTTOM;
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{HEIGHT}" viewBox="0 0 {WIDTH} {HEIGHT}" font-family="sans-serif" font-size="13">"#
    );
    let _ = writeln!(s, r#"<rect width="100%" height="100%" fill="white"/>"#);
    let _ = writeln!(
        s,
        r#"<text x="{}" y="28" text-anchor="middle" font-size="16">{}</text>"#,
        WIDTH / 2.0,
        escape(title)
    );
    let sx = |x: f64| LEFT + (x - x0) / (x1 - x0) * pw;
    let sy = |y: f64| TOP + ph - (y - y0) / (y1 - y0) * ph;
    for t in ticks(x0, x1, 10) {
        let x = sx(t);
        let _ = writeln!(
            s,
            r##"<line x1="{x:.1}" y1="{TOP}" x2="{x:.1}" y2="{:.1}" stroke="#e0e0e0"/><text x="{x:.1}" y="{:.1}" text-anchor="middle">{}</text>"##,
            TOP + ph,
            TOP + ph + 18.0,
            fmt_tick(t)
        );
    }
    for t in ticks(y0, y1, 8) {
        let y = sy(t);
        let _ = writeln!(
            s,
            r##"<line x1="{LEFT}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#e0e0e0"/><text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"##,
            LEFT + pw,
            LEFT - 6.0,
            y + 4.0,
            y_tick(t)
        );
    }
    let _ = writeln!(
        s,
        r#"<rect x="{LEFT}" y="{TOP}" width="{pw}" height="{ph}" fill="none" stroke="black"/>"#
    );
    let _ = writeln!(
        s,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
        LEFT + pw / 2.0,
        HEIGHT - 20.0,
        escape(x_label)
    );
    let _ = writeln!(
        s,
        r#"<text x="22" y="{:.1}" text-anchor="middle" transform="rotate(-90 22 {:.1})">{}</text>"#,
        TOP + ph / 2.0,
        TOP + ph / 2.0,
        escape(y_label)
    );
}

fn legend(s: &mut String, entries: &[(String, &str, bool)]) {
    // Sized to the longest label (about 7.5 px per character at 13 px), inside the frame, on
    // a white box so that it never hides behind (or is crossed by) the data.
    let chars = entries
        .iter()
        .map(|(n, _, _)| n.chars().count())
        .max()
        .unwrap_or(0);
    let box_w = 30.0 + 7.5 * chars as f64 + 12.0;
    let x = WIDTH - RIGHT - box_w - 8.0;
    let shown = entries.iter().filter(|(n, _, _)| !n.is_empty()).count();
    if shown > 0 {
        let _ = writeln!(
            s,
            r##"<rect x="{:.1}" y="{:.1}" width="{box_w:.1}" height="{:.1}" fill="white" fill-opacity="0.9" stroke="#b0b0b0"/>"##,
            x - 6.0,
            TOP + 4.0,
            18.0 * shown as f64 + 6.0
        );
    }
    for (i, (name, color, dashed)) in entries.iter().filter(|(n, _, _)| !n.is_empty()).enumerate() {
        let y = TOP + 16.0 + 18.0 * i as f64;
        let dash = if *dashed {
            r#" stroke-dasharray="6 4""#
        } else {
            ""
        };
        let _ = writeln!(
            s,
            r#"<line x1="{x}" y1="{y}" x2="{}" y2="{y}" stroke="{color}" stroke-width="2"{dash}/><text x="{}" y="{}">{}</text>"#,
            x + 24.0,
            x + 30.0,
            y + 4.0,
            escape(name)
        );
    }
}

/// Renders a line figure as SVG text.
pub fn render_lines(fig: &LineFigure) -> String {
    let all = fig.series.iter().flat_map(|s| s.points.iter());
    let (mut x0, mut x1) = (f64::INFINITY, f64::NEG_INFINITY);
    for &(x, _) in all.clone() {
        if x.is_finite() {
            x0 = x0.min(x);
            x1 = x1.max(x);
        }
    }
    if let Some(r) = fig.x_range {
        (x0, x1) = r;
    }
    if !(x0.is_finite() && x1.is_finite()) || x1 <= x0 {
        (x0, x1) = (0.0, 1.0);
    }
    let (mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY);
    for &(x, y) in all {
        if y.is_finite() && x >= x0 && x <= x1 {
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    for h in &fig.hlines {
        y0 = y0.min(h.y);
        y1 = y1.max(h.y);
    }
    if !(y0.is_finite() && y1.is_finite()) {
        (y0, y1) = (-1.0, 1.0);
    }
    if y1 - y0 < 1e-12 {
        (y0, y1) = (y0 - 1.0, y1 + 1.0);
    }
    let pad = 0.05 * (y1 - y0);
    let (y0, y1) = (y0 - pad, y1 + pad);
    let mut s = String::new();
    frame(
        &mut s,
        &fig.title,
        &fig.x_label,
        &fig.y_label,
        (x0, x1),
        (y0, y1),
        fmt_tick,
    );
    let pw = WIDTH - LEFT - RIGHT;
    let ph = HEIGHT - TOP - BOTTOM;
    let sx = |x: f64| LEFT + (x - x0) / (x1 - x0) * pw;
    let sy = |y: f64| TOP + ph - (y - y0) / (y1 - y0) * ph;
    let _ = writeln!(
        s,
        r#"<clipPath id="plot"><rect x="{LEFT}" y="{TOP}" width="{pw}" height="{ph}"/></clipPath><g clip-path="url(#plot)">"#
    );
    let mut entries = Vec::new();
    for (i, series) in fig.series.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        let inside: Vec<(f64, f64)> = series
            .points
            .iter()
            .copied()
            .filter(|&(x, _)| x >= x0 && x <= x1)
            .collect();
        let pts = decimate(&inside, x0, x1, pw as usize);
        let mut d = String::with_capacity(pts.len() * 16);
        for (x, y) in pts {
            let _ = write!(d, "{:.1},{:.1} ", sx(x), sy(y));
        }
        let _ = writeln!(
            s,
            r#"<polyline fill="none" stroke="{color}" stroke-width="1.2" points="{d}"/>"#
        );
        entries.push((series.name.clone(), color, false));
    }
    for h in &fig.hlines {
        let y = sy(h.y);
        let _ = writeln!(
            s,
            r##"<line x1="{LEFT}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#000000" stroke-width="1.5" stroke-dasharray="6 4"/>"##,
            LEFT + pw
        );
    }
    if let Some(h) = fig.hlines.first() {
        entries.push((h.name.clone(), "#000000", true));
    }
    let _ = writeln!(s, "</g>");
    legend(&mut s, &entries);
    let _ = writeln!(s, "</svg>");
    s
}

/// Renders a histogram of values (us) as SVG: `bins` equal bins from 0 to the 99.9th
/// percentile, plus an overflow bin; counts on a log scale. `sets`: each a legend and its
/// values as `(value us, count)`.
pub fn render_histogram(title: &str, x_label: &str, sets: &[(String, Vec<(f64, u64)>)]) -> String {
    let bins = 60usize;
    let mut all: Vec<(f64, u64)> = sets
        .iter()
        .flat_map(|(_, v)| v.iter().copied())
        .filter(|(v, _)| v.is_finite())
        .collect();
    all.sort_by(|a, b| a.0.total_cmp(&b.0));
    let total: u64 = all.iter().map(|v| v.1).sum();
    let hi = if total == 0 {
        1.0
    } else {
        let rank = ((0.999 * total as f64).ceil() as u64).clamp(1, total);
        let mut seen = 0;
        let at = all
            .iter()
            .find(|(_, n)| {
                seen += n;
                seen >= rank
            })
            .map_or(1.0, |v| v.0);
        at.max(all[0].0 + 1e-3)
    };
    let lo = all.first().map_or(0.0, |v| v.0).min(0.0);
    let width = (hi - lo) / bins as f64;
    let mut counts: Vec<Vec<u64>> = Vec::new();
    let mut max_count = 1u64;
    for (_, v) in sets {
        let mut c = vec![0u64; bins + 1];
        for &(x, n) in v.iter().filter(|(x, _)| x.is_finite()) {
            let b = (((x - lo) / width).floor().max(0.0) as usize).min(bins);
            c[b] += n;
        }
        max_count = max_count.max(c.iter().copied().max().unwrap_or(0));
        counts.push(c);
    }
    let y1 = (max_count as f64).log10().ceil().max(1.0);
    let mut s = String::new();
    let x1 = lo + width * (bins + 1) as f64;
    frame(
        &mut s,
        title,
        &format!("{x_label} (last bin: above the 99.9th percentile)"),
        "count (log scale)",
        (lo, x1),
        (0.0, y1),
        log_count_tick,
    );
    let pw = WIDTH - LEFT - RIGHT;
    let ph = HEIGHT - TOP - BOTTOM;
    let sx = |x: f64| LEFT + (x - lo) / (x1 - lo) * pw;
    let sy = |y: f64| TOP + ph - y / y1 * ph;
    let mut entries = Vec::new();
    for (k, c) in counts.iter().enumerate() {
        let color = COLORS[k % COLORS.len()];
        for (b, &n) in c.iter().enumerate() {
            if n == 0 {
                continue;
            }
            let h = ((n as f64).log10() + 0.05).min(y1);
            let xa = sx(lo + width * b as f64);
            let xb = sx(lo + width * (b + 1) as f64);
            let _ = writeln!(
                s,
                r#"<rect x="{xa:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="{color}" fill-opacity="0.5" stroke="{color}"/>"#,
                sy(h),
                (xb - xa).max(0.5),
                sy(0.0) - sy(h)
            );
        }
        entries.push((sets[k].0.clone(), color, false));
    }
    legend(&mut s, &entries);
    let _ = writeln!(s, "</svg>");
    s
}

fn write_file(dir: &Path, name: &str, text: &str) -> Result<PathBuf, PlotError> {
    let path = dir.join(name);
    std::fs::write(&path, text).map_err(|source| PlotError::Io {
        path: path.display().to_string(),
        source,
    })?;
    Ok(path)
}

/// Most time buckets a [`Series`] of [`PlotData`] keeps (about twice the plot's width in
/// pixels, so the decimation to the width still sees every extreme).
pub const SERIES_BUCKETS: usize = 2048;

/// One bucket of a gathered series: its first, lowest, highest and last point `(ns, y)`.
#[derive(Debug, Clone, Copy)]
struct Bucket([(u64, f64); 4]);

impl Bucket {
    fn new(p: (u64, f64)) -> Self {
        Self([p; 4])
    }

    fn add(&mut self, p: (u64, f64)) {
        if p.1 < self.0[1].1 {
            self.0[1] = p;
        }
        if p.1 > self.0[2].1 {
            self.0[2] = p;
        }
        self.0[3] = p;
    }

    fn merge(&mut self, later: &Bucket) {
        let [_, min, max, last] = later.0;
        self.add(min);
        self.add(max);
        self.0[3] = last;
    }
}

/// A series gathered in time buckets (see the module's documentation).
#[derive(Debug, Clone, Default)]
struct Gathered {
    origin_ns: Option<u64>,
    width_ns: u64,
    buckets: Vec<Option<Bucket>>,
}

impl Gathered {
    fn push(&mut self, t_ns: u64, y: f64) {
        if !y.is_finite() {
            return;
        }
        let origin = *self.origin_ns.get_or_insert(t_ns);
        if self.width_ns == 0 {
            self.width_ns = 1_000_000;
        }
        let mut i = (t_ns.saturating_sub(origin) / self.width_ns) as usize;
        while i >= SERIES_BUCKETS {
            // Twice as wide: pairs merged.
            let old = std::mem::take(&mut self.buckets);
            for pair in old.chunks(2) {
                let merged = match (pair[0], pair.get(1).copied().flatten()) {
                    (Some(mut a), Some(b)) => {
                        a.merge(&b);
                        Some(a)
                    }
                    (a, b) => a.or(b),
                };
                self.buckets.push(merged);
            }
            self.width_ns *= 2;
            i = (t_ns.saturating_sub(origin) / self.width_ns) as usize;
        }
        if self.buckets.len() <= i {
            self.buckets.resize(i + 1, None);
        }
        match &mut self.buckets[i] {
            Some(b) => b.add((t_ns, y)),
            slot => *slot = Some(Bucket::new((t_ns, y))),
        }
    }

    /// The points kept, in time order, as `(s since t0, y)`.
    fn points(&self, t0_ns: u64) -> Vec<(f64, f64)> {
        let mut out: Vec<(f64, f64)> = Vec::new();
        for b in self.buckets.iter().flatten() {
            let mut pts = b.0;
            pts.sort_by_key(|p| p.0);
            for (t, y) in pts {
                let p = (t.saturating_sub(t0_ns) as f64 * 1e-9, y);
                if out.last() != Some(&p) {
                    out.push(p);
                }
            }
        }
        out
    }
}

/// Seconds of the zoom figure ([5.5, 6.5] s), kept at full resolution, and a margin.
const ZOOM_S: (f64, f64) = (5.4, 6.6);

/// The figures' data, gathered as the log is read (see the module's documentation).
#[derive(Debug, Clone, Default)]
pub struct PlotData {
    /// The earliest sample time of the states and torques, ns.
    t0_ns: Option<u64>,
    /// The last controller state's sample time, ns.
    last_state_ns: Option<u64>,
    /// The sample time of the first state at or after the first latched fault, ns.
    fault_ns: Option<u64>,
    errors: [Gathered; 3],
    mass: Gathered,
    torques: [Gathered; 3],
    /// The errors within [`ZOOM_S`], every point.
    zoom: [Vec<(u64, f64)>; 3],
}

impl PlotData {
    fn seen(&mut self, t_ns: u64) {
        self.t0_ns = Some(self.t0_ns.map_or(t_ns, |t| t.min(t_ns)));
    }

    /// A gated torque (the torque figure shows the whole run).
    pub fn torque(&mut self, r: &GatedTorqueRecord) {
        self.seen(r.t_sample_ns);
        for i in 0..3 {
            self.torques[i].push(r.t_sample_ns, r.tau_nm[i]);
        }
    }

    /// A controller state of cycle `seq` (`fault`: the first latched fault's cycle, if known).
    pub fn state(&mut self, seq: u64, t_sample_ns: u64, fault: Option<u64>) {
        self.seen(t_sample_ns);
        self.last_state_ns = Some(t_sample_ns);
        if self.fault_ns.is_none() && fault.is_some_and(|f| seq >= f) {
            self.fault_ns = Some(t_sample_ns);
        }
    }

    /// A controller state's tracking figures (before the fault, as the RMSE).
    pub fn tracking(&mut self, t_sample_ns: u64, e_x_mm: &[f64; 3], m_tp_hat_kg: f64) {
        let t0 = self.t0_ns.unwrap_or(t_sample_ns);
        let s = t_sample_ns.saturating_sub(t0) as f64 * 1e-9;
        for (i, &e) in e_x_mm.iter().enumerate() {
            self.errors[i].push(t_sample_ns, e);
            if (ZOOM_S.0..=ZOOM_S.1).contains(&s) {
                self.zoom[i].push((t_sample_ns, e));
            }
        }
        self.mass.push(t_sample_ns, m_tp_hat_kg);
    }
}

/// Writes the figures of a log into `dir` (created if needed): `data` from the report's pass,
/// `wake` and `loop_latency` its histograms; returns their paths.
pub fn write_plots(
    dir: &Path,
    data: &PlotData,
    wake: &Hist,
    loop_latency: &Hist,
    torque_limit_nm: f64,
) -> Result<Vec<PathBuf>, PlotError> {
    std::fs::create_dir_all(dir).map_err(|source| PlotError::Io {
        path: dir.display().to_string(),
        source,
    })?;
    let t0 = data.t0_ns.unwrap_or(0);
    let t = |ns: u64| ns.saturating_sub(t0) as f64 * 1e-9;
    // Tracking figures stop at the latched fault, as the RMSE does (after it the robot is
    // stopping, not tracking); the titles say so.
    let fault_t = data.fault_ns.map(t);
    let until = fault_t.map_or(String::new(), |f| format!(", until the fault at {f:.2} s"));
    let axis = ["x", "y", "z"];
    let err_series = |zoom: bool| -> Vec<Series> {
        (0..3)
            .map(|i| Series {
                name: format!("e_{}", axis[i]),
                points: if zoom {
                    data.zoom[i].iter().map(|&(ns, y)| (t(ns), y)).collect()
                } else {
                    data.errors[i].points(t0)
                },
            })
            .collect()
    };
    let mut out = Vec::new();
    out.push(write_file(
        dir,
        "cartesian_errors.svg",
        &render_lines(&LineFigure {
            title: format!("Cartesian tracking errors (cf. paper Fig. 5 / 9){until}"),
            x_label: "time (s)".into(),
            y_label: "tracking error (mm)".into(),
            series: err_series(false),
            hlines: vec![],
            x_range: None,
        }),
    )?);
    let span = data.last_state_ns.map_or(0.0, t);
    let zoom_title = if span >= 6.5 {
        "Cartesian tracking errors, zoom [5.5, 6.5] s (cf. Fig. 6 / 10)".to_owned()
    } else {
        format!("Cartesian tracking errors, zoom [5.5, 6.5] s: the run lasts only {span:.2} s")
    };
    out.push(write_file(
        dir,
        "cartesian_errors_zoom.svg",
        &render_lines(&LineFigure {
            title: zoom_title,
            x_label: "time (s)".into(),
            y_label: "tracking error (mm)".into(),
            series: err_series(true),
            hlines: vec![],
            x_range: Some((5.5, 6.5)),
        }),
    )?);
    out.push(write_file(
        dir,
        "estimated_mass.svg",
        &render_lines(&LineFigure {
            title: format!("Estimated moving-platform mass (cf. Fig. 7 / 11){until}"),
            x_label: "time (s)".into(),
            y_label: "estimated m_tp (kg)".into(),
            series: vec![Series {
                name: "m_tp estimate".into(),
                points: data.mass.points(t0),
            }],
            hlines: vec![],
            x_range: None,
        }),
    )?);
    out.push(write_file(
        dir,
        "torques.svg",
        &render_lines(&LineFigure {
            title: format!(
                "Applied torques (cf. Fig. 8 / 12){}",
                fault_t.map_or(String::new(), |f| format!(", fault at {f:.2} s"))
            ),
            x_label: "time (s)".into(),
            y_label: "torque (N m)".into(),
            series: (0..3)
                .map(|i| Series {
                    name: format!("tau_{}", i + 1),
                    points: data.torques[i].points(t0),
                })
                .collect(),
            hlines: vec![
                HLine {
                    y: torque_limit_nm,
                    name: format!("+/- {torque_limit_nm} N m limit"),
                },
                HLine {
                    y: -torque_limit_nm,
                    name: String::new(),
                },
            ],
            x_range: None,
        }),
    )?);
    let us = |h: &Hist| -> Vec<(f64, u64)> {
        h.buckets()
            .into_iter()
            .map(|(ns, n)| (ns as f64 / 1000.0, n))
            .collect()
    };
    out.push(write_file(
        dir,
        "latency_histogram.svg",
        &render_histogram(
            "Latency histogram",
            "latency (us)",
            &[
                ("controller wake-up latency".into(), us(wake)),
                ("sensor sample to applied torque".into(), us(loop_latency)),
            ],
        ),
    )?);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_range_is_0_to_1_expect_ticks_every_tenth() {
        let t = ticks(0.0, 1.0, 10);
        assert_eq!(t.len(), 11);
        assert!((t[3] - 0.3).abs() < 1e-12);
    }

    #[test]
    fn when_series_is_long_expect_decimated_keeping_extremes() {
        let pts: Vec<(f64, f64)> = (0..100_000)
            .map(|i| (i as f64, if i == 54_321 { 100.0 } else { 0.0 }))
            .collect();
        let d = decimate(&pts, 0.0, 100_000.0, 500);
        assert!(d.len() <= 4 * 500);
        assert!(d.iter().any(|p| p.1 == 100.0));
    }

    #[test]
    fn when_a_long_series_is_gathered_expect_bounded_buckets_keeping_the_spike() {
        let mut sut = Gathered::default();
        for k in 0..1_000_000u64 {
            sut.push(k * 1_000_000, if k == 654_321 { 100.0 } else { 0.0 });
        }
        assert!(sut.buckets.len() <= SERIES_BUCKETS);
        let pts = sut.points(0);
        assert!(pts.iter().any(|p| p.1 == 100.0));
        assert!(pts.windows(2).all(|w| w[0].0 <= w[1].0));
    }

    #[test]
    fn when_figure_is_rendered_expect_labels_in_svg() {
        let svg = render_lines(&LineFigure {
            title: "t".into(),
            x_label: "time (s)".into(),
            y_label: "torque (N m)".into(),
            series: vec![Series {
                name: "a".into(),
                points: vec![(0.0, 1.0), (1.0, 2.0)],
            }],
            hlines: vec![HLine {
                y: 23.0,
                name: "limit".into(),
            }],
            x_range: None,
        });
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert!(svg.contains("time (s)") && svg.contains("torque (N m)"));
    }
}
