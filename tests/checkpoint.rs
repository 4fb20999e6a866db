//! Checkpoints: a resumed run is bitwise the uninterrupted one (summary.json and the MCAP
//! values), a damaged checkpoint is refused by name, and SIGINT leaves a valid log, summary and
//! checkpoint to resume from.

use std::path::{Path, PathBuf};
use std::process::Command;

mod common;
use common::leuko;

fn dir(name: &str) -> PathBuf {
    common::fresh_dir("ckpt", name)
}

/// Two cells near the wall (one elastic), colloidal and lubrication forces, gravity.
const PLAIN: &str = r#"
name = "resume-plain"
seed = 3
[flow]
viscosity_pa_s = 1.0e-3
shear_rate_per_s = 100.0
[numerics]
mesh_level = 3
[forces]
[time]
duration_s = 0.03
dt_max_s = 0.002
[[cells]]
radius_um = 5.0
center_um = [0.0, 0.0, 6.0]
shear_modulus_pa = 2.0
[[cells]]
radius_um = 5.0
center_um = [-12.0, 14.0, 12.0]
"#;

fn write_scene(d: &Path, text: &str) -> PathBuf {
    let p = d.join("scene.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn run_ok(args: &[&str]) {
    let (code, _, err) = leuko(args);
    assert_eq!(code, 0, "leuko {args:?}: {err}");
}

/// The data messages of a log, per topic in order, without wall-clock fields: (topic, log
/// time, JSON).
fn log_values(path: &Path) -> Vec<(String, u64, serde_json::Value)> {
    let bytes = std::fs::read(path).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.expect("a complete, valid MCAP file"))
        .filter(|m| m.channel.topic != "/log")
        .map(|m| {
            let mut v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            if let Some(o) = v.as_object_mut() {
                o.remove("step_wall_seconds");
            }
            (m.channel.topic.clone(), m.log_time, v)
        })
        .collect()
}

fn assert_resume_is_exact(name: &str, text: &str, every: &str) {
    let d = dir(name);
    let scene = write_scene(&d, text);
    let (a, b) = (d.join("a"), d.join("b"));
    let s = scene.to_str().unwrap();
    run_ok(&["run", s, "--out", a.to_str().unwrap()]);
    run_ok(&[
        "run",
        s,
        "--out",
        b.to_str().unwrap(),
        "--checkpoint-every",
        every,
    ]);
    // Resume from the last checkpoint written (mid-run): the steps after it run again.
    let c = leuko::output::checkpoint::load(&b.join("checkpoint.bin")).unwrap();
    let (done, total) = (c.run.step(), c.summary.steps);
    assert!(done > 0 && done == total, "checkpoint at step {done}");
    std::fs::remove_file(b.join("summary.json")).unwrap();
    run_ok(&["run", "--resume", b.to_str().unwrap()]);
    let (sa, sb) = (
        std::fs::read(a.join("summary.json")).unwrap(),
        std::fs::read(b.join("summary.json")).unwrap(),
    );
    let steps = serde_json::from_slice::<serde_json::Value>(&sa).unwrap()["steps"]
        .as_u64()
        .unwrap() as usize;
    assert!(done < steps, "resumed from step {done} of {steps}");
    assert!(sa == sb, "{name}: summary.json differs after resume");
    let (la, lb) = (
        log_values(&a.join("run.mcap")),
        log_values(&b.join("run.mcap")),
    );
    assert!(la.len() > 10);
    assert_eq!(la.len(), lb.len(), "{name}: message counts differ");
    assert!(la == lb, "{name}: the log's values differ after resume");
    assert!(!b.join("run.mcap.partial").exists());
}

/// Eight elastic cells on the FMM operator: own-cell blocks reused from earlier steps, which
/// a checkpoint keeps as the shapes they were computed on.
fn many_cells() -> String {
    let mut text = String::from(
        "name = \"resume-fmm\"\n[flow]\nviscosity_pa_s = 1.0e-3\nshear_rate_per_s = 100.0\n\
         [numerics]\nmesh_level = 3\ngmres_tolerance = 1e-4\noperator = \"fmm\"\n\
         [time]\nduration_s = 0.003\ndt_max_s = 0.0005\n",
    );
    for k in 0..8 {
        let (x, y, z) = (12.0 * (k % 4) as f64, 14.0 * (k / 4) as f64, 6.0 + k as f64);
        text += &format!(
            "[[cells]]\nradius_um = 4.0\ncenter_um = [{x}, {y}, {z}]\nshear_modulus_pa = 1000.0\n"
        );
    }
    text
}

#[test]
fn a_resumed_run_is_bitwise_the_uninterrupted_one() {
    assert_resume_is_exact("plain", PLAIN, "0.011s");
    assert_resume_is_exact("fmm", &many_cells(), "0.0012s");
    // Bonds, contact and the Monte Carlo streams, with both cells rigid: the elastic state is
    // the plain case's, and the elastic map of the adhesive pair takes 20 s to build.
    let rigid = common::ADHESIVE_PAIR.replace("shear_modulus_pa = 508.0\n", "");
    assert!(rigid != common::ADHESIVE_PAIR);
    assert_resume_is_exact("adhesive", &rigid, "0.006s");
}

#[test]
fn damaged_checkpoints_are_refused_by_name() {
    let d = dir("damaged");
    let scene = write_scene(&d, PLAIN);
    let good = d.join("good");
    run_ok(&[
        "run",
        scene.to_str().unwrap(),
        "--out",
        good.to_str().unwrap(),
        "--checkpoint-every",
        "5",
        "--no-log",
    ]);
    let bytes = std::fs::read(good.join("checkpoint.bin")).unwrap();
    let mut flipped = bytes.clone();
    let k = bytes.len() / 2;
    flipped[k] ^= 0x10;
    let mut version = bytes.clone();
    version[8] = 99;
    let mut magic = bytes.clone();
    magic[0] = b'X';
    let cases: [(&str, Vec<u8>, &str); 5] = [
        (
            "truncated",
            bytes[..bytes.len() - 100].to_vec(),
            "truncated",
        ),
        ("flipped", flipped, "corrupted: checksum"),
        ("version", version, "format version 99"),
        ("magic", magic, "not a leuko checkpoint"),
        ("empty", Vec::new(), "not a leuko checkpoint"),
    ];
    for (name, data, expect) in cases {
        let case = d.join(name);
        std::fs::create_dir_all(&case).unwrap();
        std::fs::write(case.join("checkpoint.bin"), data).unwrap();
        let (code, _, err) = leuko(&["run", "--resume", case.to_str().unwrap()]);
        assert_eq!(code, 2, "{name}: {err}");
        assert!(
            err.contains(expect) && err.contains("checkpoint.bin"),
            "{name}: {err}"
        );
        assert!(!err.contains("panicked"), "{name}: {err}");
        // Nothing was written from a refused checkpoint.
        assert!(!case.join("summary.json").exists(), "{name}");
    }
    // Another scene than the checkpoint's.
    let other = d.join("other.toml");
    std::fs::write(&other, PLAIN.replace("seed = 3", "seed = 4")).unwrap();
    let (code, _, err) = leuko(&[
        "run",
        other.to_str().unwrap(),
        "--resume",
        good.to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("is not the scene of the checkpoint"), "{err}");
    // No checkpoint at all.
    let (code, _, err) = leuko(&["run", "--resume", d.join("nowhere").to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("cannot read"), "{err}");
    for bad in ["0", "-1", "1.5", "xs", "0s"] {
        let arg = format!("--checkpoint-every={bad}");
        let (code, _, err) = leuko(&["run", scene.to_str().unwrap(), &arg]);
        assert_eq!(code, 2, "{bad}: {err}");
        assert!(err.contains("--checkpoint-every"), "{bad}: {err}");
    }
}

/// SIGINT mid-run: the step finishes, a checkpoint is written, summary.json and run.mcap are
/// closed and readable (every reported step in the log), the exit code is 130 with a message;
/// resuming then gives the uninterrupted run's summary byte for byte.
#[test]
fn sigint_checkpoints_and_the_resumed_run_matches() {
    let d = dir("sigint");
    let scene = concat!(env!("CARGO_MANIFEST_DIR"), "/cases/fig4_tumbling_soft.toml");
    let (a, b) = (d.join("a"), d.join("b"));
    let child = Command::new(env!("CARGO_BIN_EXE_leuko"))
        .args(["run", scene, "--out", b.to_str().unwrap()])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_secs(5));
    let ok = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(ok.success());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{err}");
    assert!(
        err.contains("interrupted") && err.contains("--resume"),
        "{err}"
    );
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(b.join("summary.json")).unwrap()).unwrap();
    let steps = summary["steps"].as_u64().unwrap() as usize;
    assert!(steps > 0 && summary["final_time_s"].as_f64().unwrap() < 0.1);
    let cells = log_values(&b.join("run.mcap"))
        .iter()
        .filter(|m| m.0 == "/cells")
        .count();
    assert_eq!(cells, steps + 1, "every reported step is in the log");
    let c = leuko::output::checkpoint::load(&b.join("checkpoint.bin")).unwrap();
    assert_eq!(c.run.step(), steps, "the checkpoint is at the last step");
    run_ok(&["run", "--resume", b.to_str().unwrap()]);
    run_ok(&["run", scene, "--out", a.to_str().unwrap()]);
    assert!(
        std::fs::read(a.join("summary.json")).unwrap()
            == std::fs::read(b.join("summary.json")).unwrap(),
        "summary.json after SIGINT and resume differs from the uninterrupted run"
    );
    assert!(log_values(&a.join("run.mcap")) == log_values(&b.join("run.mcap")));
}
