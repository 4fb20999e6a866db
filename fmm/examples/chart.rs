//! Speed-against-accuracy chart (SVG, hand-written: no plotting dependency):
//! `cargo run --release -p leuko-fmm --example chart -- fmm/docs/speed_accuracy_1e5.jsonl fmm/docs/speed_accuracy_1e5.svg`.
//!
//! Input: JSON lines `{"who", "points", "evaluate_seconds", "rel_err"}`: ours, FMM3D (2
//! threads) and our direct sum, all measured in one run of `fmm/scripts/compare_fmm3d.sh`
//! (`side_by_side_table.py RUNS.jsonl --chart fmm/docs/speed_accuracy_1e5.jsonl` picks the
//! N = 1e5 Stokeslet rows). Log-log: relative error (x) against evaluate seconds (y).
use std::fmt::Write;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let input = a
        .get(1)
        .map(String::as_str)
        .unwrap_or("fmm/docs/speed_accuracy_1e5.jsonl");
    let output = a
        .get(2)
        .map(String::as_str)
        .unwrap_or("fmm/docs/speed_accuracy_1e5.svg");
    let text = std::fs::read_to_string(input).unwrap_or_else(|e| panic!("{input}: {e}"));
    let rows: Vec<serde_json::Value> = text
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).expect("bad JSON line"))
        .collect();
    let (w, h, m) = (720.0, 480.0, 70.0);
    let (ex0, ex1) = (-16.0f64, -2.0f64); // log10 error range
    let (ty0, ty1) = (-1.0f64, 2.0f64); // log10 seconds range
    let px = |e: f64| m + (e.max(1e-16).log10() - ex0) / (ex1 - ex0) * (w - 2.0 * m);
    let py = |t: f64| h - m - (t.log10() - ty0) / (ty1 - ty0) * (h - 2.0 * m);
    let mut s = String::new();
    writeln!(s, r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12">"#).unwrap();
    writeln!(s, r#"<rect width="100%" height="100%" fill="white"/>"#).unwrap();
    for k in (ex0 as i32)..=(ex1 as i32) {
        let x = px(10f64.powi(k));
        writeln!(s, r##"<line x1="{x}" y1="{}" x2="{x}" y2="{}" stroke="#ddd"/><text x="{x}" y="{}" text-anchor="middle">1e{k}</text>"##, m, h - m, h - m + 16.0).unwrap();
    }
    for k in (ty0 as i32)..=(ty1 as i32) {
        let y = py(10f64.powi(k));
        writeln!(s, r##"<line x1="{m}" y1="{y}" x2="{}" y2="{y}" stroke="#ddd"/><text x="{}" y="{}" text-anchor="end">{}</text>"##, w - m, m - 6.0, y + 4.0, 10f64.powi(k)).unwrap();
    }
    writeln!(
        s,
        r#"<text x="{}" y="{}" text-anchor="middle">relative L2 error (measured)</text>"#,
        w / 2.0,
        h - 20.0
    )
    .unwrap();
    writeln!(s, r#"<text x="18" y="{}" transform="rotate(-90 18 {})" text-anchor="middle">evaluate seconds (2 threads)</text>"#, h / 2.0, h / 2.0).unwrap();
    writeln!(s, r#"<text x="{}" y="24" text-anchor="middle" font-size="14">Stokeslet, N = 1e5, targets = sources</text>"#, w / 2.0).unwrap();
    let series = [
        ("leuko-fmm", "#d62728"),
        ("fmm3d-2threads", "#1f77b4"),
        ("direct", "#2ca02c"),
    ];
    for (li, (who, color)) in series.iter().enumerate() {
        for (gi, (geom, dash)) in [("cube", ""), ("spheres", "5,3")].iter().enumerate() {
            let mut pts: Vec<(f64, f64)> = rows
                .iter()
                .filter(|r| r["who"] == *who && r["points"] == *geom)
                .map(|r| {
                    (
                        r["rel_err"].as_f64().unwrap(),
                        r["evaluate_seconds"].as_f64().unwrap(),
                    )
                })
                .collect();
            pts.sort_by(|a, b| a.0.partial_cmp(&b.0).unwrap());
            let path: Vec<String> = pts
                .iter()
                .map(|&(e, t)| format!("{:.1},{:.1}", px(e), py(t)))
                .collect();
            if pts.len() > 1 {
                writeln!(s, r#"<polyline points="{}" fill="none" stroke="{color}" stroke-width="2" stroke-dasharray="{dash}"/>"#, path.join(" ")).unwrap();
            }
            for &(e, t) in &pts {
                let (x, y) = (px(e), py(t));
                if gi == 0 {
                    writeln!(
                        s,
                        r#"<circle cx="{x:.1}" cy="{y:.1}" r="4" fill="{color}"/>"#
                    )
                    .unwrap();
                } else {
                    writeln!(s, r#"<rect x="{:.1}" y="{:.1}" width="8" height="8" fill="none" stroke="{color}" stroke-width="2"/>"#, x - 4.0, y - 4.0).unwrap();
                }
            }
            let ly = 44.0 + 16.0 * (2 * li + gi) as f64;
            writeln!(s, r#"<line x1="{}" y1="{ly}" x2="{}" y2="{ly}" stroke="{color}" stroke-width="2" stroke-dasharray="{dash}"/><text x="{}" y="{}">{who}, {geom}</text>"#, w - m - 200.0, w - m - 170.0, w - m - 164.0, ly + 4.0).unwrap();
        }
    }
    writeln!(s, "</svg>").unwrap();
    std::fs::write(output, s).unwrap_or_else(|e| panic!("{output}: {e}"));
    println!("wrote {output}");
}
