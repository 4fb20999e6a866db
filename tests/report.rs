//! `leuko report RUN.mcap`: report.json and cells.csv equal to the run's summary.json, valid
//! SVG/PNG charts, exit code 2 with one line for unusable files; and a panic during a run
//! (in an observer or a rayon worker) still leaves a finished, readable run.mcap.

use leuko::output::{report, McapLog};
use leuko::simulation::{Observer, Simulation, StepReport};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

mod common;
use common::leuko;

/// Two cells (one elastic), 5 steps at mesh level 3: a second or two in release.
const SCENE: &str = "name = 'report'\n[flow]\nviscosity_pa_s = 1e-3\nshear_rate_per_s = 100.0\n\
    [numerics]\nmesh_level = 3\n[time]\nduration_s = 0.01\ndt_max_s = 0.002\n\
    [[cells]]\nradius_um = 5.0\ncenter_um = [0.0, 0.0, 9.0]\nshear_modulus_pa = 5.0\n\
    [[cells]]\nradius_um = 4.0\ncenter_um = [0.0, 20.0, 12.0]\n";

fn tmp(name: &str) -> PathBuf {
    common::fresh_dir("report", name)
}

/// The folder of one `leuko run` of [`SCENE`] (run.mcap, summary.json), shared by the tests.
fn run_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tmp("run");
        let scene = dir.join("scene.toml");
        std::fs::write(&scene, SCENE).unwrap();
        let out = dir.join("out");
        let (code, _, err) = leuko(&[
            "run",
            scene.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(code, 0, "{err}");
        out
    })
}

fn json(path: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

fn close(a: &Value, b: &Value, what: &str) {
    let scale = a.as_f64().unwrap().abs().max(b.as_f64().unwrap().abs());
    close_within(a, b, scale, what);
}

/// `a` and `b` agree to 1e-12 of `scale`.
fn close_within(a: &Value, b: &Value, scale: f64, what: &str) {
    let (a, b) = (a.as_f64().unwrap(), b.as_f64().unwrap());
    assert!(
        (a - b).abs() <= 1e-12 * scale.max(1e-300),
        "{what}: report {a} vs summary {b} (scale {scale})"
    );
}

fn assert_png(path: &Path) {
    let b = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(
        b.starts_with(b"\x89PNG\r\n\x1a\n") && b.len() > 1000,
        "{} is not a PNG",
        path.display()
    );
}

fn assert_svg(path: &Path) {
    let s = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let body = match s.trim_start().strip_prefix("<?xml") {
        Some(rest) => rest.split_once("?>").expect("XML declaration closes").1,
        None => &s,
    };
    let body = body.trim();
    assert!(
        body.starts_with("<svg") && body.ends_with("</svg>") && s.contains("<text"),
        "{} is not an SVG with text",
        path.display()
    );
    let start = &body[..body.find('>').expect("start tag closes")];
    assert!(
        start.contains("xmlns=\"http://www.w3.org/2000/svg\""),
        "{start}"
    );
}

#[test]
fn report_equals_the_summary_and_writes_valid_charts() {
    let out = run_dir();
    // Default output folder: the MCAP file's folder.
    let (code, _, err) = leuko(&["report", out.join("run.mcap").to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let summary = json(&out.join("summary.json"));
    let rep = json(&out.join("report.json"));
    assert!(rep["truncated"].is_null());
    let steps = summary["steps"].as_u64().unwrap();
    assert_eq!(rep["steps"].as_u64(), Some(steps));
    let samples = steps as usize + 1;
    assert_eq!(rep["samples"].as_u64(), Some(samples as u64));
    assert_eq!(rep["solver"]["messages"].as_u64(), Some(samples as u64));
    assert_eq!(rep["solver"]["rejected_steps"], summary["rejected_steps"]);
    assert!(
        rep["solver"]["mobility_iterations"]["max"]
            .as_f64()
            .unwrap()
            >= 1.0
    );
    assert!(rep["solver"]["wall_seconds"].as_f64().unwrap() > 0.0);
    let per_step = &rep["solver"]["step_wall_seconds"];
    let (median, max) = (
        per_step["median"].as_f64().unwrap(),
        per_step["max"].as_f64().unwrap(),
    );
    assert!(median > 0.0 && median <= max, "{per_step}");
    let cells = summary["cells"].as_array().unwrap();
    assert_eq!(cells.len(), 2);
    assert_eq!(rep["cells"].as_array().unwrap().len(), 2);
    for (c, s) in cells.iter().enumerate() {
        let r = &rep["cells"][c];
        let series = &s["series"];
        let n = series["time_s"].as_array().unwrap().len();
        assert_eq!(n, samples, "this short run keeps every step in the summary");
        assert_eq!(r["samples"].as_u64(), Some(n as u64));
        close(&r["time_s"][1], &summary["final_time_s"], "final time");
        close(
            &r["height_um"]["initial"],
            &series["position_um"][0][2],
            "z0",
        );
        close(
            &r["height_um"]["final"],
            &s["final_position_um"][2],
            "final z",
        );
        let z: Vec<f64> = (0..n)
            .map(|k| series["position_um"][k][2].as_f64().unwrap())
            .collect();
        let min = z.iter().copied().fold(f64::INFINITY, f64::min);
        let max = z.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        close(&r["height_um"]["min"], &min.into(), "min z");
        close(&r["height_um"]["max"], &max.into(), "max z");
        // The velocity's components to 1e-12 of its magnitude: a small component is the
        // difference of large sums (the report and the summary average in different orders).
        let (rv, sv) = (&r["mean_velocity_um_per_s"], &s["mean_velocity_um_per_s"]);
        let scale = (0..3)
            .map(|k| sv[k].as_f64().unwrap().powi(2))
            .sum::<f64>()
            .sqrt();
        for k in 0..3 {
            close_within(&rv[k], &sv[k], scale, &format!("mean velocity {k}"));
        }
        close(
            &r["aspect_ratio"]["final"],
            &s["final_aspect_ratio"],
            "final aspect ratio",
        );
        close(
            &r["aspect_ratio"]["min"],
            &s["min_aspect_ratio"],
            "min aspect ratio",
        );
        let mean = r["aspect_ratio"]["mean"].as_f64().unwrap();
        assert!(mean >= min_of(&series["aspect_ratio"]) && mean <= 1.0 + 1e-12);
    }
    assert!(
        rep["cells"][0]["aspect_ratio"]["min"].as_f64().unwrap() < 1.0,
        "the elastic cell deforms"
    );
    // cells.csv: a header and one row per cell per sample, values equal to the summary's.
    let csv = std::fs::read_to_string(out.join("cells.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    for col in [
        "time_s",
        "step",
        "cell",
        "position_um_x",
        "position_um_z",
        "velocity_um_per_s_x",
        "aspect_ratio",
        "wall_gap_um",
    ] {
        assert!(header.contains(&col), "{col} in {header:?}");
    }
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 2 * samples, "cells x samples rows");
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    for (i, row) in rows.iter().enumerate() {
        assert_eq!(row.len(), header.len());
        let (k, c) = (i / 2, i % 2);
        assert_eq!(row[col("cell")], c.to_string());
        assert_eq!(row[col("step")], k.to_string());
        let x: f64 = row[col("position_um_x")].parse().unwrap();
        close(
            &x.into(),
            &cells[c]["series"]["position_um"][k][0],
            "csv position x",
        );
        let v: f64 = row[col("velocity_um_per_s_x")].parse().unwrap();
        close(
            &v.into(),
            &cells[c]["series"]["velocity_um_per_s"][k][0],
            "csv velocity x",
        );
    }
    for chart in [
        "height_vs_time",
        "velocity_x_vs_time",
        "trajectory_xz",
        "aspect_ratio_vs_time",
    ] {
        assert_svg(&out.join(format!("{chart}.svg")));
        assert_png(&out.join(format!("{chart}.png")));
    }
    // The library call writes the same tables elsewhere.
    let other = tmp("lib");
    let r = report::write(&out.join("run.mcap"), &other).unwrap();
    assert_eq!((r.cells, r.samples, r.rows), (2, samples, 2 * samples));
    assert!(r.truncated.is_none());
    assert_eq!(r.files.len(), 2 + 2 * 4);
    assert_eq!(
        std::fs::read_to_string(other.join("cells.csv")).unwrap(),
        csv
    );
}

fn min_of(v: &Value) -> f64 {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .fold(f64::INFINITY, f64::min)
}

/// An MCAP with `samples` `/cells` messages of one cell carrying extra fields (as adhesion
/// will), in small chunks so that a cut keeps the first ones readable; and a `/log` message.
fn synthetic_mcap(path: &Path, samples: usize, with_cells: bool) {
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .chunk_size(Some(1024))
        .create(file)
        .unwrap();
    let log_schema = w.add_schema("foxglove.Log", "jsonschema", b"{}").unwrap();
    let log = w
        .add_channel(log_schema, "/log", "json", &Default::default())
        .unwrap();
    let cells_schema = w
        .add_schema("leuko.CellStates", "jsonschema", b"{}")
        .unwrap();
    let cells = w
        .add_channel(cells_schema, "/cells", "json", &Default::default())
        .unwrap();
    let header = |channel_id, k: usize| mcap::records::MessageHeader {
        channel_id,
        sequence: k as u32,
        log_time: k as u64 * 1_000_000,
        publish_time: k as u64 * 1_000_000,
    };
    w.write_to_known_channel(&header(log, 0), br#"{"message": "run started"}"#)
        .unwrap();
    if with_cells {
        for k in 0..samples {
            let t = k as f64 * 1e-3;
            let m = serde_json::json!({"step": k, "time_s": t, "cells": [{"id": 0,
                "position_um": {"x": 100.0 * t, "y": 0.0, "z": 6.0 + t}, "velocity_um_per_s": {"x": 100.0, "y": 0.0, "z": 1.0},
                "angular_velocity_rad_per_s": {"x": 0.0, "y": -50.0, "z": 0.0}, "aspect_ratio": 1.0, "orientation_deg": 0.0,
                "wall_gap_um": null, "bonds": k % 7, "contact_area_um2": 0.5 * (k % 3) as f64}]});
            w.write_to_known_channel(&header(cells, k), &serde_json::to_vec(&m).unwrap())
                .unwrap();
        }
    }
    w.finish().unwrap();
}

#[test]
fn fields_beyond_the_known_ones_get_columns_means_and_charts() {
    let dir = tmp("extra");
    let path = dir.join("run.mcap");
    synthetic_mcap(&path, 30, true);
    let r = report::write(&path, &dir).unwrap();
    assert_eq!((r.cells, r.samples, r.rows), (1, 30, 30));
    let rep = json(&dir.join("report.json"));
    let f = &rep["cells"][0]["fields"];
    assert_eq!(f["bonds"]["max"].as_f64(), Some(6.0));
    assert_eq!(f["contact_area_um2"]["max"].as_f64(), Some(1.0));
    assert!(f["bonds"]["mean"].as_f64().unwrap() > 0.0);
    // The mean velocity is displacement / duration.
    close(
        &rep["cells"][0]["mean_velocity_um_per_s"][0],
        &100.0.into(),
        "mean vx",
    );
    let csv = std::fs::read_to_string(dir.join("cells.csv")).unwrap();
    let header = csv.lines().next().unwrap();
    assert!(header.ends_with(",bonds,contact_area_um2"), "{header}");
    assert!(
        csv.lines().nth(1).unwrap().contains(",,"),
        "null wall gap is an empty field"
    );
    for chart in ["bonds_vs_time", "contact_area_um2_vs_time"] {
        assert_svg(&dir.join(format!("{chart}.svg")));
        assert_png(&dir.join(format!("{chart}.png")));
    }
}

#[test]
fn unusable_files_exit_with_code_2_and_one_line() {
    let dir = tmp("errors");
    let not_mcap = dir.join("not.mcap");
    std::fs::write(&not_mcap, "name = 'a scene, not a log'\n").unwrap();
    let empty = dir.join("empty.mcap");
    std::fs::write(&empty, "").unwrap();
    let no_cells = dir.join("no_cells.mcap");
    synthetic_mcap(&no_cells, 0, false);
    // The real run's log cut in the middle of its only chunk: nothing readable.
    let bytes = std::fs::read(run_dir().join("run.mcap")).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let missing = dir.join("missing.mcap");
    for (path, expect) in [
        (&missing, "cannot read"),
        (&not_mcap, "not an MCAP file"),
        (&empty, "not an MCAP file"),
        (&no_cells, "no /cells"),
        (&cut, "truncated"),
    ] {
        let out = dir.join("out");
        let (code, _, err) = leuko(&[
            "report",
            path.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(code, 2, "{}: {err}", path.display());
        assert_eq!(err.trim().lines().count(), 1, "one line: {err}");
        assert!(
            err.starts_with("error: ") && err.contains(expect),
            "{}: {err}",
            path.display()
        );
        assert!(!err.contains("panicked"), "{err}");
        assert!(!out.join("report.json").exists());
    }
}

#[test]
fn a_truncated_log_is_reported_up_to_the_cut_with_exit_code_2() {
    let dir = tmp("truncated");
    let full = dir.join("full.mcap");
    synthetic_mcap(&full, 200, true);
    let bytes = std::fs::read(&full).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();
    let out = dir.join("out");
    let (code, _, err) = leuko(&[
        "report",
        cut.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert_eq!(err.trim().lines().count(), 1, "one line: {err}");
    assert!(err.contains("truncated"), "{err}");
    let rep = json(&out.join("report.json"));
    assert!(rep["truncated"].is_string());
    let n = rep["samples"].as_u64().unwrap() as usize;
    assert!(n > 50 && n < 200, "{n} samples read before the cut");
    // The samples read are the first n, complete.
    assert_eq!(rep["steps"].as_u64(), Some(n as u64 - 1));
    let csv = std::fs::read_to_string(out.join("cells.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + n);
    assert!(err.contains(&format!("{n} samples")), "{err}");
}

/// Panics at `step`, directly or inside a rayon parallel loop (on a worker thread).
struct PanicAt {
    step: usize,
    in_rayon: bool,
}

impl Observer for PanicAt {
    fn observe(&mut self, r: &StepReport) {
        if r.step < self.step {
            return;
        }
        if self.in_rayon {
            use rayon::prelude::*;
            (0..8).into_par_iter().for_each(|i| {
                if i == 5 {
                    assert!(rayon::current_thread_index().is_some());
                    panic!("test panic in a rayon worker at step {}", r.step);
                }
            });
        }
        panic!("test panic in an observer at step {}", r.step);
    }
}

#[test]
fn a_panic_during_a_run_leaves_a_finished_readable_log() {
    let scene = leuko::scene::Scene::parse(
        "name = 'panic'\n[flow]\nviscosity_pa_s = 1e-3\nshear_rate_per_s = 100.0\n\
         [numerics]\nmesh_level = 2\n[time]\nduration_s = 0.1\ndt_max_s = 0.002\n\
         [[cells]]\nradius_um = 5.0\ncenter_um = [0.0, 0.0, 12.0]\n",
    )
    .unwrap();
    let sim = Simulation::from_scene(&scene).unwrap();
    let dir = tmp("panic");
    for in_rayon in [true, false] {
        let path = dir.join(format!("rayon_{in_rayon}.mcap"));
        let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            // Owned inside the unwinding frame, like `leuko run`'s log.
            let mut log = McapLog::create(&path, "panic", "", vec![None], true).unwrap();
            let mut bomb = PanicAt { step: 3, in_rayon };
            let stop = std::sync::atomic::AtomicBool::new(false);
            let r = sim.run_until(&mut [&mut log, &mut bomb], &stop);
            panic!("the run ended without the test panic: {:?}", r.err());
        }));
        let why = result.expect_err("the observer panics");
        let why = why
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| why.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_default();
        assert!(
            why.contains(if in_rayon { "rayon worker" } else { "observer" }),
            "{why}"
        );
        // A finished file: end magic, footer and summary section, and every message to step 3.
        let bytes = std::fs::read(&path).unwrap();
        assert!(bytes.ends_with(mcap::MAGIC), "the file was finished");
        assert!(mcap::Summary::read(&bytes).unwrap().is_some());
        let steps: Vec<u64> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(|m| m.expect("no read error"))
            .filter(|m| m.channel.topic == "/cells")
            .map(|m| {
                serde_json::from_slice::<Value>(&m.data).unwrap()["step"]
                    .as_u64()
                    .unwrap()
            })
            .collect();
        assert_eq!(steps, [0, 1, 2, 3]);
        let out = dir.join(format!("report_{in_rayon}"));
        let r = report::write(&path, &out).unwrap();
        assert_eq!((r.samples, r.rows), (4, 4));
        assert!(r.truncated.is_none());
    }
}
