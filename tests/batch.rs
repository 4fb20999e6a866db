//! `leuko batch`: the merged results do not depend on how the work was split (threads,
//! shards, an interrupted and resumed run), and bad batch files get clear errors.

use std::path::{Path, PathBuf};

mod common;
use common::leuko;

const BASE: &str = r#"
name = "batch test"
seed = 3
[flow]
viscosity_pa_s = 1.0e-3
shear_rate_per_s = 100.0
[numerics]
mesh_level = 8
[forces]
[adhesion]
r0_nm = 0.01
k_r0_per_s = 1.0
k_f0_per_s = 3650.0
[time]
duration_s = 0.01
output_interval_s = 0.0005
[[cells]]
radius_um = 5.0
center_um = [0.0, 0.0, 5.225]
"#;

const BATCH: &str = r#"
scene = "base.toml"
realizations = 2
[sweep]
"flow.shear_rate_per_s" = [50.0, 100.0]
[random]
"adhesion.k_r0_per_s" = [0.5, 2.0]
[outcome]
cell = 0
reference_cell = 0
velocity_um_per_s = 100.0
duration_s = 0.001
"#;

fn setup(name: &str, batch: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("base.toml"), BASE).unwrap();
    std::fs::write(dir.join("batch.toml"), batch).unwrap();
    dir
}

fn csv(dir: &Path) -> String {
    std::fs::read_to_string(dir.join("results.csv")).expect("results.csv")
}

#[test]
fn results_do_not_depend_on_threads_shards_or_resumption() {
    let dir = setup("batch-split", BATCH);
    let b = dir.join("batch.toml");
    let b = b.to_str().unwrap();
    let out = |n: &str| dir.join(n).to_str().unwrap().to_string();
    let (code, _, err) = leuko(&["--threads", "1", "batch", b, "--out", &out("one")]);
    assert_eq!(code, 0, "{err}");
    let reference = csv(&dir.join("one"));
    assert_eq!(reference.lines().count(), 1 + 4, "{reference}");
    let (code, _, err) = leuko(&["batch", b, "--out", &out("two"), "--threads", "2"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(csv(&dir.join("two")), reference, "1 vs 2 threads");
    // Three shards into one folder: the last to finish merges.
    for i in 0..3 {
        let (code, _, err) = leuko(&[
            "batch",
            b,
            "--out",
            &out("shards"),
            "--shard",
            &format!("{i}/3"),
        ]);
        assert_eq!(code, 0, "{err}");
        assert_eq!(
            dir.join("shards/results.csv").exists(),
            i == 2,
            "merged after shard {i}"
        );
    }
    assert_eq!(csv(&dir.join("shards")), reference, "3 shards vs none");
    // Interrupted: two realizations lost (never written); the rerun does only those.
    for i in [1usize, 2] {
        std::fs::remove_file(dir.join(format!("one/realizations/{i:08}.json"))).unwrap();
    }
    std::fs::remove_file(dir.join("one/results.csv")).unwrap();
    let (code, _, err) = leuko(&["batch", b, "--out", &out("one")]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("2 realizations run (2 already done)"), "{err}");
    assert_eq!(csv(&dir.join("one")), reference, "resumed vs uninterrupted");
    // And `merge` rewrites the same file.
    let (code, _, err) = leuko(&["batch", "merge", &out("one")]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(csv(&dir.join("one")), reference);
    // Seeds follow the index, not the split, and differ between realizations.
    let seeds: std::collections::BTreeSet<&str> = reference
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(3).unwrap())
        .collect();
    assert_eq!(seeds.len(), 4);
    // summary.json: the Wilson interval brackets the probability of each point.
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("one/summary.json")).unwrap())
            .unwrap();
    for p in s["points"].as_array().unwrap() {
        let (pr, w) = (
            p["capture_probability"].as_f64().unwrap(),
            &p["capture_probability_wilson_95"],
        );
        assert!(
            w[0].as_f64().unwrap() <= pr && pr <= w[1].as_f64().unwrap(),
            "{p}"
        );
        assert_eq!(p["realizations"], 2);
    }
}

#[test]
fn bad_batches_are_rejected_with_a_clear_message() {
    for (name, batch, expect) in [
        (
            "no-such-key",
            BATCH.replace("\"flow.shear_rate_per_s\"", "\"flow.shear_rate\""),
            "the scene has no \"flow.shear_rate\"",
        ),
        (
            "zero",
            BATCH.replace("realizations = 2", "realizations = 0"),
            "realizations must be at least 1",
        ),
        (
            "bad-range",
            BATCH.replace("[0.5, 2.0]", "[2.0, 0.5]"),
            "lo <= hi",
        ),
        (
            "bad-cell",
            BATCH.replace("cell = 0\nreference", "cell = 7\nreference"),
            "below the scene's 1 cells",
        ),
        (
            "bad-value",
            BATCH.replace("[50.0, 100.0]", "[50.0, nan]"),
            "non-empty list of numbers",
        ),
        (
            "invalid-point",
            BATCH.replace(
                "\"flow.shear_rate_per_s\" = [50.0, 100.0]",
                "\"flow.viscosity_pa_s\" = [1e-3, -1.0]",
            ),
            "viscosity_pa_s must be a positive",
        ),
    ] {
        let dir = setup(&format!("batch-bad-{name}"), &batch);
        let b = dir.join("batch.toml");
        let (code, _, err) = leuko(&[
            "batch",
            b.to_str().unwrap(),
            "--out",
            dir.join("o").to_str().unwrap(),
        ]);
        assert_eq!(code, 2, "{name}: {err}");
        assert!(err.contains(expect), "{name}: expected {expect:?} in {err}");
        assert!(!err.contains("panicked"), "{name}: {err}");
    }
    let dir = setup("batch-bad-shard", BATCH);
    let b = dir.join("batch.toml");
    let (code, _, err) = leuko(&["batch", b.to_str().unwrap(), "--shard", "3/3"]);
    assert_eq!(code, 2);
    assert!(err.contains("--shard must be i/n"), "{err}");
    let (code, _, err) = leuko(&["batch", "merge", dir.to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(err.contains("plan.json"), "{err}");
}
