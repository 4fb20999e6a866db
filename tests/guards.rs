//! Guards: each fires on a scene built to trip it, at the step it happens, naming the cell,
//! time and quantity; the run exits 3 (bad input is 2) with its summary and a valid, closed
//! MCAP log. `guards.on_failure = "stop"` stops at the first failure, "retry" (default) halves
//! the step down to dt_min first.

mod common;
use common::leuko;
use std::path::PathBuf;

fn dir(name: &str) -> PathBuf {
    common::fresh_dir("guard", name)
}

/// Run `text`; (exit code, stderr, the log's messages on `/log`), after checking that the log
/// reads to its end and summary.json parses.
fn run(name: &str, text: &str) -> (i32, String, Vec<String>) {
    let d = dir(name);
    let scene = d.join("scene.toml");
    std::fs::write(&scene, text).unwrap();
    let out = d.join("out");
    let (code, _, err) = leuko(&[
        "run",
        scene.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!err.contains("panicked"), "{name}: {err}");
    let bytes = std::fs::read(out.join("run.mcap")).unwrap();
    // A closed file: the summary section is there, so the indexed reader opens it.
    mcap::Summary::read(&bytes)
        .unwrap()
        .expect("a finished MCAP file has a summary section");
    let logs = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.expect("the log reads to its end"))
        .filter(|m| m.channel.topic == "/log")
        .map(|m| {
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            v["message"].as_str().unwrap().to_string()
        })
        .collect();
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    assert!(summary["steps"].is_u64());
    (code, err, logs)
}

fn scene(body: &str, guards: &str) -> String {
    format!(
        "name = \"guard\"\n[flow]\nviscosity_pa_s = 1.0e-3\nshear_rate_per_s = 100.0\n[numerics]\nmesh_level = 3\n{body}\n[guards]\n{guards}\n"
    )
}

/// A soft cell (G = 0.5 Pa, strain ~0.28 in this flow) with the strain limit at 0.05.
const SOFT: &str = "[time]\nduration_s = 0.05\ndt_max_s = 0.005\ndt_min_s = 1e-5\n[[cells]]\nradius_um = 5.0\ncenter_um = [0.0, 0.0, 8.0]\nshear_modulus_pa = 0.5\n";

/// A rigid cell 3 um off the wall pushed into it by 2000 pN, with no colloidal repulsion to
/// stop it: the gap limit slows the approach, and the first step that would cross the
/// resolvable gap (0.31 radii at mesh level 3) fails.
const PUSHED: &str = "[time]\nduration_s = 0.05\ndt_max_s = 0.005\ndt_min_s = 1e-6\n[[cells]]\nradius_um = 5.0\ncenter_um = [0.0, 0.0, 8.0]\nforce_pn = [0.0, 0.0, -2000.0]\n";

fn assert_stopped(what: &str, code: i32, err: &str, logs: &[String], expect: &[&str]) {
    assert_eq!(code, 3, "{what}: {err}");
    for e in expect {
        assert!(err.contains(e), "{what}: expected {e:?} in: {err}");
    }
    assert!(err.contains("at t = "), "{what}: the time: {err}");
    assert!(
        logs.iter()
            .any(|m| m.contains("run stopped") && m.contains(expect[0])),
        "{what}: the reason is in the log: {logs:?}"
    );
}

#[test]
fn the_strain_guard_stops_or_retries_to_dt_min() {
    let (code, err, logs) = run(
        "strain-stop",
        &scene(SOFT, "on_failure = \"stop\"\nmax_strain = 0.05"),
    );
    assert_stopped(
        "strain, stop",
        code,
        &err,
        &logs,
        &[
            "the strain guard fired",
            "cells[0] is strained",
            "max_strain = 0.05",
        ],
    );
    let (code, err, logs) = run("strain-retry", &scene(SOFT, "max_strain = 0.05"));
    assert_stopped(
        "strain, retry",
        code,
        &err,
        &logs,
        &[
            "fell below dt_min",
            "the strain guard",
            "cells[0] is strained",
        ],
    );
    // The default limit lets the same cell run to the end.
    let (code, err, _) = run("strain-default", &scene(SOFT, ""));
    assert_eq!(code, 0, "{err}");
}

#[test]
fn the_overlap_guard_fires_at_the_wall() {
    let (code, err, logs) = run("overlap", &scene(PUSHED, "on_failure = \"stop\""));
    assert_stopped(
        "overlap, stop",
        code,
        &err,
        &logs,
        &[
            "the overlap guard fired",
            "cells[0] would come within",
            "of the wall",
        ],
    );
    assert!(
        !err.contains("initial state"),
        "the cell starts clear: {err}"
    );
    // Retrying halves the step until it is below dt_min, and says why.
    let (code, err, logs) = run("overlap-retry", &scene(PUSHED, ""));
    assert_stopped(
        "overlap, retry",
        code,
        &err,
        &logs,
        &["fell below dt_min", "the overlap guard", "cells[0]"],
    );
}

#[test]
fn the_solver_guard_fires_when_gmres_runs_out_of_iterations() {
    let body = format!("gmres_tolerance = 1e-10\ngmres_max_iterations = 2\n{SOFT}");
    let (code, err, logs) = run("gmres", &scene(&body, "on_failure = \"stop\""));
    assert_stopped(
        "gmres",
        code,
        &err,
        &logs,
        &[
            "the solver guard fired",
            "GMRES did not converge",
            "after 2 iterations",
        ],
    );
}

#[test]
fn the_non_finite_guard_names_the_cell() {
    use leuko::scene::Scene;
    use leuko::simulation::{Guard, RunError, Simulation};
    let text = scene(SOFT, "on_failure = \"stop\"");
    let sim = Simulation::from_scene(&Scene::parse(&text).unwrap()).unwrap();
    let (run, _) = sim.start().unwrap();
    let mut saved = run.snapshot().clone();
    saved.state_mut().cells[0].displacement[7] = f64::NAN;
    let mut run = sim.resume(saved).unwrap();
    match run.step() {
        Err(RunError::Guard {
            guard,
            detail,
            step,
            ..
        }) => {
            assert_eq!(guard, Guard::NonFinite);
            assert!(detail.contains("cells[0]"), "{detail}");
            assert_eq!(step, 1);
        }
        other => panic!("expected the non-finite guard, got {:?}", other.map(|_| ())),
    }
}

#[test]
fn guard_settings_are_checked() {
    for (bad, expect) in [
        (
            "max_strain = -1.0",
            "guards.max_strain must be a positive number",
        ),
        ("on_failure = \"sometimes\"", "on_failure"),
        ("limit = 3", "unknown field"),
    ] {
        let d = dir("bad-guards");
        let p = d.join("scene.toml");
        std::fs::write(&p, scene(SOFT, bad)).unwrap();
        let (code, _, err) = leuko(&["run", p.to_str().unwrap(), "--out", d.to_str().unwrap()]);
        assert_eq!(code, 2, "{bad}: {err}");
        assert!(err.contains(expect), "{bad}: {err}");
    }
}
