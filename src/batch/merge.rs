//! The merge: `results.csv` (one row per realization, in index order, so any split of the
//! work gives the same bytes) and `summary.json` (per parameter point: capture probability
//! with its Wilson 95% interval, means with standard errors), plus charts.

use super::run::Record;
use super::{realization_path, write_atomic, Plan};
use crate::chart::{line_chart, Axes, Series};
use serde::Serialize;
use std::path::Path;

/// Wilson score interval for `k` successes in `n` trials at `z` (1.96: 95%).
pub fn wilson(k: usize, n: usize, z: f64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let (k, n) = (k as f64, n as f64);
    let p = k / n;
    let d = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / d;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / d;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// Mean and standard error of the mean (NaN error below two values).
pub fn mean_se(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let m = v.iter().sum::<f64>() / n;
    if v.len() < 2 {
        return (m, f64::NAN);
    }
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0);
    (m, (var / n).sqrt())
}

/// The records of every realization, if all are done (`Err` names how many are missing).
pub fn records(plan: &Plan, dir: &Path) -> Result<Vec<Record>, String> {
    let mut out = Vec::with_capacity(plan.len());
    let mut missing = 0;
    for i in 0..plan.len() {
        match std::fs::read_to_string(realization_path(dir, i)) {
            Ok(t) => out.push(
                serde_json::from_str(&t)
                    .map_err(|e| format!("realization {i} is unreadable: {e}"))?,
            ),
            Err(_) => missing += 1,
        }
    }
    if missing > 0 {
        return Err(format!(
            "{missing} of {} realizations are not done",
            plan.len()
        ));
    }
    Ok(out)
}

fn num(v: f64) -> String {
    if v.is_finite() {
        format!("{v}")
    } else {
        String::new()
    }
}

#[derive(Serialize)]
struct PointSummary {
    parameters: Vec<(String, f64)>,
    realizations: usize,
    captured: usize,
    failed: usize,
    capture_probability: f64,
    capture_probability_wilson_95: (f64, f64),
    mean_rolling_velocity_um_per_s: (f64, f64),
    mean_bonds: (f64, f64),
    capture_position_diameters: (f64, f64),
}

/// Write `results.csv`, `summary.json` and the charts into `dir`.
pub fn merge(plan: &Plan, dir: &Path) -> Result<(), String> {
    let records = records(plan, dir)?;
    let names: Vec<String> = plan
        .swept
        .iter()
        .cloned()
        .chain(plan.random.iter().map(|r| r.0.clone()))
        .collect();
    let mut csv = String::from("index,point,replicate,seed");
    for n in &names {
        csv.push(',');
        csv.push_str(n);
    }
    csv.push_str(",captured,capture_time_s,capture_position_diameters,mean_rolling_velocity_um_per_s,mean_bonds,final_x_um,failed\n");
    for r in &records {
        let (z, o) = (&r.realization, &r.outcome);
        csv.push_str(&format!(
            "{},{},{},{}",
            z.index, z.point, z.replicate, z.seed
        ));
        for (_, v) in &z.parameters {
            csv.push_str(&format!(",{}", num(*v)));
        }
        csv.push_str(&format!(
            ",{},{},{},{},{},{},{}\n",
            o.captured as u8,
            o.capture_time_s.map(num).unwrap_or_default(),
            o.capture_position_diameters.map(num).unwrap_or_default(),
            num(o.mean_rolling_velocity_um_per_s),
            num(o.mean_bonds),
            num(o.final_x_um),
            o.failed.as_deref().unwrap_or("").replace([',', '\n'], ";")
        ));
    }
    write_atomic(&dir.join("results.csv"), &csv).map_err(|e| e.to_string())?;
    let mut points = Vec::new();
    for p in 0..plan.points.len() {
        let rs: Vec<&Record> = records
            .iter()
            .filter(|r| r.realization.point == p)
            .collect();
        let n = rs.len();
        let k = rs.iter().filter(|r| r.outcome.captured).count();
        let vel: Vec<f64> = rs
            .iter()
            .map(|r| r.outcome.mean_rolling_velocity_um_per_s)
            .collect();
        let bonds: Vec<f64> = rs.iter().map(|r| r.outcome.mean_bonds).collect();
        let pos: Vec<f64> = rs
            .iter()
            .filter_map(|r| r.outcome.capture_position_diameters)
            .collect();
        points.push(PointSummary {
            parameters: plan
                .swept
                .iter()
                .cloned()
                .zip(plan.points[p].iter().cloned())
                .collect(),
            realizations: n,
            captured: k,
            failed: rs.iter().filter(|r| r.outcome.failed.is_some()).count(),
            capture_probability: k as f64 / n.max(1) as f64,
            capture_probability_wilson_95: wilson(k, n, 1.96),
            mean_rolling_velocity_um_per_s: mean_se(&vel),
            mean_bonds: mean_se(&bonds),
            capture_position_diameters: mean_se(&pos),
        });
    }
    let json = serde_json::to_string_pretty(&serde_json::json!({
        "realizations": records.len(),
        "base_seed": plan.base_seed,
        "outcome": plan.outcome,
        "points": points,
    }))
    .map_err(|e| e.to_string())?;
    write_atomic(&dir.join("summary.json"), &json).map_err(|e| e.to_string())?;
    charts(plan, dir, &records, &points)
}

fn charts(
    plan: &Plan,
    dir: &Path,
    records: &[Record],
    points: &[PointSummary],
) -> Result<(), String> {
    if let Some(name) = plan.swept.first() {
        let pts = |f: &dyn Fn(&PointSummary) -> f64| -> Vec<(f64, f64)> {
            let mut v: Vec<(f64, f64)> = points.iter().map(|p| (p.parameters[0].1, f(p))).collect();
            v.sort_by(|a, b| a.0.total_cmp(&b.0));
            v
        };
        let series = vec![
            Series {
                name: "capture probability".into(),
                points: pts(&|p| p.capture_probability),
                dashed: false,
            },
            Series {
                name: "Wilson 95% low".into(),
                points: pts(&|p| p.capture_probability_wilson_95.0),
                dashed: true,
            },
            Series {
                name: "Wilson 95% high".into(),
                points: pts(&|p| p.capture_probability_wilson_95.1),
                dashed: true,
            },
        ];
        for ext in ["svg", "png"] {
            line_chart(
                &dir.join(format!("capture_probability.{ext}")),
                &Axes {
                    title: "Capture probability",
                    x_label: name,
                    y_label: "P(capture)",
                    log_x: false,
                    log_y: false,
                },
                &series,
            )?;
        }
    }
    // Histogram of capture positions, 0.5-diameter bins, drawn as steps.
    let pos: Vec<f64> = records
        .iter()
        .filter_map(|r| r.outcome.capture_position_diameters)
        .collect();
    if !pos.is_empty() {
        let w = 0.5;
        let lo = (pos.iter().cloned().fold(f64::INFINITY, f64::min) / w).floor() * w;
        let hi = (pos.iter().cloned().fold(f64::NEG_INFINITY, f64::max) / w).floor() * w + w;
        let bins = ((hi - lo) / w).round().max(1.0) as usize;
        let mut count = vec![0usize; bins];
        for p in &pos {
            count[(((p - lo) / w) as usize).min(bins - 1)] += 1;
        }
        let mut steps = vec![(lo, 0.0)];
        for (b, c) in count.iter().enumerate() {
            let x = lo + b as f64 * w;
            steps.push((x, *c as f64));
            steps.push((x + w, *c as f64));
        }
        steps.push((hi, 0.0));
        for ext in ["svg", "png"] {
            line_chart(
                &dir.join(format!("capture_positions.{ext}")),
                &Axes {
                    title: "Capture positions relative to the reference cell",
                    x_label: "x (cell diameters, downstream > 0)",
                    y_label: "captures",
                    log_x: false,
                    log_y: false,
                },
                &[Series {
                    name: format!("{} captures", pos.len()),
                    points: steps.clone(),
                    dashed: false,
                }],
            )?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_interval_matches_published_values() {
        // Newcombe (1998), Table I: 0/10 -> (0, 0.2775); 5/10 -> (0.2366, 0.7634);
        // 81/263 -> (0.2553, 0.3662).
        for (k, n, lo, hi) in [
            (0, 10, 0.0, 0.2775),
            (5, 10, 0.2366, 0.7634),
            (81, 263, 0.2553, 0.3662),
        ] {
            let (a, b) = wilson(k, n, 1.959964);
            assert!(
                (a - lo).abs() < 6e-5 && (b - hi).abs() < 6e-5,
                "{k}/{n}: ({a}, {b})"
            );
        }
    }
}
