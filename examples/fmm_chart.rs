//! Speed-against-accuracy chart of the FMM beside FMM3D and the direct sum (plotters, SVG and
//! PNG): `cargo run --release --example fmm_chart -- fmm/docs/speed_accuracy_1e5.jsonl
//! fmm/docs/speed_accuracy_1e5.svg` (the PNG is written beside the SVG).
//!
//! Input: JSON lines `{"who", "points", "evaluate_seconds", "rel_err"}`: ours, FMM3D (2
//! threads) and our direct sum, all measured in one run of `fmm/scripts/compare_fmm3d.sh`
//! (`side_by_side_table.py RUNS.jsonl --chart fmm/docs/speed_accuracy_1e5.jsonl` picks the
//! N = 1e5 Stokeslet rows). Log-log: relative error (x) against evaluate seconds (y), one line
//! per library and point set (ours and FMM3D at 3, 6 and 9 digits).
use leuko::chart::{line_chart, Axes, Series};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

fn main() -> ExitCode {
    let a: Vec<String> = std::env::args().collect();
    let input = a
        .get(1)
        .map(String::as_str)
        .unwrap_or("fmm/docs/speed_accuracy_1e5.jsonl");
    let output = PathBuf::from(
        a.get(2)
            .map(String::as_str)
            .unwrap_or("fmm/docs/speed_accuracy_1e5.svg"),
    );
    match chart(Path::new(input), &output) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

fn chart(input: &Path, output: &Path) -> Result<(), String> {
    let text = std::fs::read_to_string(input)
        .map_err(|e| format!("cannot read {}: {e}", input.display()))?;
    let mut rows = Vec::new();
    for (i, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let r: serde_json::Value = serde_json::from_str(line)
            .map_err(|e| format!("{} line {}: {e}", input.display(), i + 1))?;
        let field = |k: &str| r[k].as_f64().filter(|v| v.is_finite() && *v > 0.0);
        let (who, points) = (r["who"].as_str(), r["points"].as_str());
        match (who, points, field("rel_err"), field("evaluate_seconds")) {
            (Some(w), Some(p), Some(e), Some(t)) => rows.push((w.to_string(), p.to_string(), e, t)),
            _ => {
                return Err(format!(
                    "{} line {}: needs \"who\", \"points\" and positive \"rel_err\" and \"evaluate_seconds\"",
                    input.display(),
                    i + 1
                ))
            }
        }
    }
    fn name(who: &str) -> &str {
        match who {
            "fmm3d-2threads" => "FMM3D (2 threads)",
            "direct" => "direct sum (ours)",
            other => other,
        }
    }
    // One series per (library, point set), in order of first appearance.
    let mut series: Vec<(String, String, Series)> = Vec::new();
    for (who, points, e, t) in &rows {
        let at = series.iter().position(|(w, p, _)| w == who && p == points);
        let s = match at {
            Some(k) => &mut series[k].2,
            None => {
                series.push((
                    who.clone(),
                    points.clone(),
                    Series {
                        name: format!("{}, {points}", name(who)),
                        points: Vec::new(),
                        dashed: false,
                    },
                ));
                &mut series.last_mut().expect("just pushed").2
            }
        };
        s.points.push((*e, *t));
    }
    let series: Vec<Series> = series
        .into_iter()
        .map(|(_, _, mut s)| {
            s.points.sort_by(|a, b| a.0.total_cmp(&b.0));
            s
        })
        .collect();
    if series.is_empty() {
        return Err(format!("{}: no rows", input.display()));
    }
    let axes = Axes {
        title: "Stokeslet, N = 1e5, targets = sources: error against time",
        x_label: "relative L2 error (measured)",
        y_label: "evaluate seconds (2 threads)",
        log_x: true,
        log_y: true,
    };
    line_chart(output, &axes, &series)?;
    line_chart(&output.with_extension("png"), &axes, &series)?;
    println!(
        "wrote {} and its PNG ({} series, {} rows)",
        output.display(),
        series.len(),
        rows.len()
    );
    Ok(())
}
