//! `leuko report RUN.mcap`: tables and charts of a run, read back from its MCAP log.
//!
//! Reads the `/cells` (`leuko.CellStates`) and `/solver` (`leuko.SolverStats`) messages and
//! writes into the output folder:
//! - `report.json`: per cell the samples, time range, initial/final/min/max height (centre
//!   z, um), mean velocity (displacement / duration, um/s), time-averaged, final and minimum
//!   aspect ratio, and for every further numeric cell field (e.g. bond counts or contact areas,
//!   once logged) its time average, min, max and final value; per run the steps, GMRES
//!   iterations (mean, max), rejected steps, step sizes and wall-clock seconds;
//! - `cells.csv`: one row per cell per sample, `time_s,step,cell` and then every numeric field
//!   the messages carry (vectors as `_x`, `_y`, `_z`; empty where a value is null);
//! - charts (`.svg` and `.png`, through [`crate::chart`]): height, x velocity and aspect ratio
//!   against time, the x-z trajectory, and every further numeric field against time.
//!
//! A truncated file (a killed run, a partial copy) is read up to its last complete chunk; the
//! report says so (`truncated` in `report.json`, [`ReportSummary::truncated`]).

use crate::chart::{line_chart_styled, Axes, Series, Style};
use serde_json::{json, Map, Value};
use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Cell columns in this order first (those the messages carry); any other field follows.
const KNOWN: [&str; 12] = [
    "position_um_x",
    "position_um_y",
    "position_um_z",
    "velocity_um_per_s_x",
    "velocity_um_per_s_y",
    "velocity_um_per_s_z",
    "angular_velocity_rad_per_s_x",
    "angular_velocity_rad_per_s_y",
    "angular_velocity_rad_per_s_z",
    "aspect_ratio",
    "orientation_deg",
    "wall_gap_um",
];

/// Longest series that still gets a dot per point in the charts.
const MARKED_POINTS: usize = 200;

/// What [`write()`] did.
#[derive(Debug, Clone)]
pub struct ReportSummary {
    /// Cells seen on `/cells`.
    pub cells: usize,
    /// `/cells` messages read (one per logged step).
    pub samples: usize,
    /// Rows of `cells.csv` (cells x samples when every message has every cell).
    pub rows: usize,
    /// Files written, `report.json` and `cells.csv` first.
    pub files: Vec<PathBuf>,
    /// Why reading stopped before the end of the file, if it did (the report covers what was
    /// read before).
    pub truncated: Option<String>,
}

/// The cells and solver messages of a run log.
struct Log {
    /// Column names of the cell fields (after `time_s,step,cell`).
    columns: Vec<String>,
    index: HashMap<String, usize>,
    /// `(time_s, step, cell id, values by column; NaN: absent or null)`.
    rows: Vec<(f64, u64, u64, Vec<f64>)>,
    samples: usize,
    solver: Vec<Map<String, Value>>,
    truncated: Option<String>,
}

impl Log {
    fn column(&mut self, name: String) -> usize {
        if let Some(&k) = self.index.get(&name) {
            return k;
        }
        self.columns.push(name.clone());
        self.index.insert(name, self.columns.len() - 1);
        self.columns.len() - 1
    }

    fn cell_row(&mut self, time_s: f64, step: u64, pos: usize, cell: &Value) -> Option<()> {
        let obj = cell.as_object()?;
        let id = obj.get("id").and_then(Value::as_u64).unwrap_or(pos as u64);
        let mut values = Vec::new();
        for (key, v) in obj {
            if key == "id" {
                continue;
            }
            let mut put = |log: &mut Log, name: String, x: f64| {
                let k = log.column(name);
                if values.len() <= k {
                    values.resize(k + 1, f64::NAN);
                }
                values[k] = x;
            };
            match v {
                Value::Number(n) => put(self, key.clone(), n.as_f64().unwrap_or(f64::NAN)),
                Value::Null => put(self, key.clone(), f64::NAN),
                Value::Object(parts) => {
                    for (axis, x) in parts {
                        if let Some(x) = x.as_f64() {
                            put(self, format!("{key}_{axis}"), x);
                        } else if x.is_null() {
                            put(self, format!("{key}_{axis}"), f64::NAN);
                        }
                    }
                }
                _ => {}
            }
        }
        self.rows.push((time_s, step, id, values));
        Some(())
    }
}

fn read(path: &Path) -> Result<Log, String> {
    let name = path.display();
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read {name}: {e}"))?;
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(format!(
            "{name} is not an MCAP file (it does not start with the MCAP magic bytes)"
        ));
    }
    let mut log = Log {
        columns: Vec::new(),
        index: HashMap::new(),
        rows: Vec::new(),
        samples: 0,
        solver: Vec::new(),
        truncated: None,
    };
    // Known columns first, in a fixed order, whatever order the JSON objects come in.
    for c in KNOWN {
        log.column(c.to_string());
    }
    let stream = mcap::MessageStream::new(&bytes).map_err(|e| format!("{name}: {e}"))?;
    for m in stream {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                log.truncated = Some(e.to_string());
                break;
            }
        };
        match m.channel.topic.as_str() {
            "/cells" => {
                let sample = log.samples;
                let bad = |why: &str| {
                    format!(
                        "{name}: /cells message {} (log time {} ns) is not a leuko.CellStates \
                         JSON object: {why}",
                        sample, m.log_time
                    )
                };
                let v: Value = serde_json::from_slice(&m.data).map_err(|e| bad(&e.to_string()))?;
                let time_s = v["time_s"].as_f64().unwrap_or(m.log_time as f64 * 1e-9);
                let step = v["step"].as_u64().unwrap_or(log.samples as u64);
                let cells = v["cells"].as_array().ok_or_else(|| bad("no cells array"))?;
                for (pos, c) in cells.iter().enumerate() {
                    log.cell_row(time_s, step, pos, c)
                        .ok_or_else(|| bad("a cell is not an object"))?;
                }
                log.samples += 1;
            }
            "/solver" => {
                if let Ok(Value::Object(o)) = serde_json::from_slice(&m.data) {
                    log.solver.push(o);
                }
            }
            _ => {}
        }
    }
    if log.samples == 0 {
        return Err(match &log.truncated {
            Some(why) => format!("{name}: truncated before any /cells message: {why}"),
            None => format!("{name}: no /cells channel or messages (not a `leuko run` log?)"),
        });
    }
    let width = log.columns.len();
    for r in &mut log.rows {
        r.3.resize(width, f64::NAN);
    }
    Ok(log)
}

/// Time average of `y(t)` by the trapezoid rule over the finite samples (the value itself
/// for a single sample; `None` for none).
fn time_mean(t: &[f64], y: &[f64]) -> Option<f64> {
    let pts: Vec<(f64, f64)> = t
        .iter()
        .zip(y)
        .filter(|(t, y)| t.is_finite() && y.is_finite())
        .map(|(t, y)| (*t, *y))
        .collect();
    let (first, last) = (pts.first()?, pts.last()?);
    let span = last.0 - first.0;
    if span <= 0.0 {
        return Some(pts.iter().map(|p| p.1).sum::<f64>() / pts.len() as f64);
    }
    let area: f64 = pts
        .windows(2)
        .map(|w| 0.5 * (w[0].1 + w[1].1) * (w[1].0 - w[0].0))
        .sum();
    Some(area / span)
}

fn finite(y: &[f64]) -> impl Iterator<Item = f64> + '_ {
    y.iter().copied().filter(|y| y.is_finite())
}

/// `{mean, min, max, final}` of a scalar series (JSON null where undefined).
fn scalar_stats(t: &[f64], y: &[f64]) -> Value {
    json!({
        "mean": time_mean(t, y),
        "min": finite(y).reduce(f64::min),
        "max": finite(y).reduce(f64::max),
        "final": finite(y).last(),
    })
}

struct Track {
    id: u64,
    t: Vec<f64>,
    /// Values by column.
    cols: Vec<Vec<f64>>,
}

fn tracks(log: &Log) -> Vec<Track> {
    let mut out: Vec<Track> = Vec::new();
    let mut at: HashMap<u64, usize> = HashMap::new();
    for (t, _, id, values) in &log.rows {
        let k = *at.entry(*id).or_insert_with(|| {
            out.push(Track {
                id: *id,
                t: Vec::new(),
                cols: vec![Vec::new(); log.columns.len()],
            });
            out.len() - 1
        });
        out[k].t.push(*t);
        for (c, v) in out[k].cols.iter_mut().zip(values) {
            c.push(*v);
        }
    }
    out
}

fn cell_report(log: &Log, tr: &Track) -> Value {
    let col = |name: &str| log.index.get(name).map(|&k| tr.cols[k].as_slice());
    let first_last = |y: &[f64]| -> Option<(f64, f64, f64, f64)> {
        let pts: Vec<(f64, f64)> =
            tr.t.iter()
                .zip(y)
                .filter(|(_, y)| y.is_finite())
                .map(|(t, y)| (*t, *y))
                .collect();
        Some((pts.first()?.0, pts.first()?.1, pts.last()?.0, pts.last()?.1))
    };
    let mut o = Map::new();
    o.insert("id".into(), json!(tr.id));
    o.insert("samples".into(), json!(tr.t.len()));
    o.insert(
        "time_s".into(),
        json!([tr.t.first().copied(), tr.t.last().copied()]),
    );
    if let Some(z) = col("position_um_z").filter(|z| finite(z).next().is_some()) {
        let (_, z0, _, z1) = first_last(z).expect("a finite height");
        o.insert(
            "height_um".into(),
            json!({"initial": z0, "final": z1, "min": finite(z).reduce(f64::min), "max": finite(z).reduce(f64::max)}),
        );
    }
    let axes = ["x", "y", "z"];
    let mean_v: Vec<Value> = axes
        .iter()
        .map(|a| {
            col(&format!("position_um_{a}"))
                .and_then(first_last)
                .filter(|(t0, _, t1, _)| t1 > t0)
                .map(|(t0, x0, t1, x1)| json!((x1 - x0) / (t1 - t0)))
                .unwrap_or(Value::Null)
        })
        .collect();
    o.insert("mean_velocity_um_per_s".into(), Value::Array(mean_v));
    if let Some(a) = col("aspect_ratio") {
        o.insert("aspect_ratio".into(), scalar_stats(&tr.t, a));
    }
    let mut extra = Map::new();
    for (k, name) in log.columns.iter().enumerate() {
        if !KNOWN.contains(&name.as_str()) && finite(&tr.cols[k]).next().is_some() {
            extra.insert(name.clone(), scalar_stats(&tr.t, &tr.cols[k]));
        }
    }
    if !extra.is_empty() {
        o.insert("fields".into(), Value::Object(extra));
    }
    Value::Object(o)
}

fn solver_report(solver: &[Map<String, Value>]) -> Value {
    let field = |name: &str| -> Vec<f64> {
        solver
            .iter()
            .filter_map(|m| m.get(name).and_then(Value::as_f64))
            .collect()
    };
    let mut o = Map::new();
    o.insert("messages".into(), json!(solver.len()));
    for name in ["mobility_iterations", "traction_iterations"] {
        let v = field(name);
        if !v.is_empty() {
            o.insert(
                name.into(),
                json!({"mean": v.iter().sum::<f64>() / v.len() as f64, "max": v.iter().copied().reduce(f64::max)}),
            );
        }
    }
    let rejected = field("rejected_steps");
    if !rejected.is_empty() {
        o.insert(
            "rejected_steps".into(),
            json!(rejected.iter().sum::<f64>() as u64),
        );
    }
    // The initial state's message has dt = 0 (no step yet).
    let dt: Vec<f64> = field("dt_s").into_iter().filter(|d| *d > 0.0).collect();
    if !dt.is_empty() {
        o.insert(
            "dt_s".into(),
            json!({"min": dt.iter().copied().reduce(f64::min), "max": dt.iter().copied().reduce(f64::max)}),
        );
    }
    let wall = field("step_wall_seconds");
    if !wall.is_empty() {
        o.insert("wall_seconds".into(), json!(wall.iter().sum::<f64>()));
        // The first message is the initial state; the first step builds the operators and
        // starts GMRES from zero, so the median over the steps is the cost of a step.
        let mut steps = wall[1..].to_vec();
        steps.sort_by(f64::total_cmp);
        let median = (!steps.is_empty()).then(|| steps[steps.len() / 2]);
        o.insert(
            "step_wall_seconds".into(),
            json!({"first_step": wall.get(1), "median": median, "max": steps.last()}),
        );
    }
    Value::Object(o)
}

/// Shortest text that reads back as the same f64; exponent form for tiny and huge values.
fn csv_number(s: &mut String, x: f64) {
    if x.is_finite() {
        if x == 0.0 || (1e-4..1e15).contains(&x.abs()) {
            let _ = write!(s, "{x}");
        } else {
            let _ = write!(s, "{x:e}");
        }
    }
}

fn write_csv(path: &Path, log: &Log) -> Result<(), String> {
    let mut s = String::from("time_s,step,cell");
    for c in &log.columns {
        s.push(',');
        s.push_str(c);
    }
    s.push('\n');
    for (t, step, id, values) in &log.rows {
        csv_number(&mut s, *t);
        let _ = write!(s, ",{step},{id}");
        for x in values {
            s.push(',');
            csv_number(&mut s, *x);
        }
        s.push('\n');
    }
    write_file(path, s.as_bytes())
}

/// Write then rename, so a reader never sees half a file.
fn write_file(path: &Path, data: &[u8]) -> Result<(), String> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, data)
        .and_then(|_| std::fs::rename(&tmp, path))
        .map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// One chart per quantity, both as SVG and PNG; returns the files.
fn charts(out: &Path, log: &Log, tracks: &[Track]) -> Result<Vec<PathBuf>, String> {
    let series = |x: Option<&str>, y: &str| -> Vec<Series> {
        let Some(&ky) = log.index.get(y) else {
            return Vec::new();
        };
        let kx = x.and_then(|x| log.index.get(x).copied());
        tracks
            .iter()
            .map(|tr| Series {
                name: format!("cell {}", tr.id),
                points: (0..tr.t.len())
                    .map(|i| (kx.map_or(tr.t[i], |k| tr.cols[k][i]), tr.cols[ky][i]))
                    .filter(|p| p.0.is_finite() && p.1.is_finite())
                    .collect(),
                dashed: false,
            })
            .filter(|s| !s.points.is_empty())
            .collect()
    };
    let mut plots: Vec<(String, String, &str, String, Vec<Series>)> = vec![
        (
            "height_vs_time".into(),
            "Centre height above the wall".into(),
            "time (s)",
            "height z (um)".into(),
            series(None, "position_um_z"),
        ),
        (
            "velocity_x_vs_time".into(),
            "Velocity along the flow".into(),
            "time (s)",
            "velocity x (um/s)".into(),
            series(None, "velocity_um_per_s_x"),
        ),
        (
            "trajectory_xz".into(),
            "Trajectory in the shear plane".into(),
            "x (um)",
            "z (um)".into(),
            series(Some("position_um_x"), "position_um_z"),
        ),
        (
            "aspect_ratio_vs_time".into(),
            "Aspect ratio (shortest / longest axis)".into(),
            "time (s)",
            "aspect ratio".into(),
            series(None, "aspect_ratio"),
        ),
    ];
    for name in log.columns.iter().filter(|c| !KNOWN.contains(&c.as_str())) {
        plots.push((
            format!("{name}_vs_time"),
            name.clone(),
            "time (s)",
            name.clone(),
            series(None, name),
        ));
    }
    let style = Style {
        max_marked_points: MARKED_POINTS,
    };
    let mut files = Vec::new();
    for (file, title, x_label, y_label, s) in plots {
        if s.is_empty() {
            continue;
        }
        for ext in ["svg", "png"] {
            let path = out.join(format!("{file}.{ext}"));
            let axes = Axes {
                title: &title,
                x_label,
                y_label: &y_label,
                log_x: false,
                log_y: false,
            };
            line_chart_styled(&path, &axes, &s, &style)?;
            files.push(path);
        }
    }
    Ok(files)
}

/// The default output folder of `leuko report RUN.mcap`: the folder of the MCAP file.
pub fn default_out_dir(mcap_path: &Path) -> PathBuf {
    match mcap_path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Read `mcap_path` (a `leuko run` log) and write `report.json`, `cells.csv` and the charts
/// into `out_dir` (created if missing). Errors (unreadable, not MCAP, no `/cells` messages,
/// undecodable messages, unwritable output) are one line; a truncated file is reported in
/// [`ReportSummary::truncated`] after writing what could be read.
pub fn write(mcap_path: &Path, out_dir: &Path) -> Result<ReportSummary, String> {
    let log = read(mcap_path)?;
    std::fs::create_dir_all(out_dir)
        .map_err(|e| format!("cannot create {}: {e}", out_dir.display()))?;
    let tracks = tracks(&log);
    let (t0, t1) = log
        .rows
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), r| {
            (a.min(r.0), b.max(r.0))
        });
    let report = json!({
        "source": mcap_path.display().to_string(),
        "truncated": log.truncated,
        "samples": log.samples,
        "steps": log.rows.iter().map(|r| r.1).max(),
        "time_s": [t0, t1],
        "solver": solver_report(&log.solver),
        "cells": tracks.iter().map(|tr| cell_report(&log, tr)).collect::<Vec<_>>(),
    });
    let mut files = vec![out_dir.join("report.json"), out_dir.join("cells.csv")];
    let text = serde_json::to_string_pretty(&report).expect("finite numbers or null serialise");
    write_file(&files[0], text.as_bytes())?;
    write_csv(&files[1], &log)?;
    files.extend(charts(out_dir, &log, &tracks)?);
    Ok(ReportSummary {
        cells: tracks.len(),
        samples: log.samples,
        rows: log.rows.len(),
        files,
        truncated: log.truncated,
    })
}
