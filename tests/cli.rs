//! The `leuko` command line: JSON output in physical units, and clear errors with exit code 2
//! for bad scenes (never a panic).

use std::f64::consts::PI;
use std::io::Write;

mod common;
use common::leuko;

fn scene_file(name: &str, text: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("leuko-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::File::create(&path)
        .unwrap()
        .write_all(text.as_bytes())
        .unwrap();
    path
}

const GOOD: &str = r#"
name = "drag"
[flow]
viscosity_pa_s = 1.0e-3
shear_rate_per_s = 0.0
wall = false
[numerics]
mesh_level = 4
[[cells]]
radius_um = 5.0
center_um = [0.0, 0.0, 0.0]
force_pn = [1.0, 0.0, 0.0]
torque_pn_um = [0.0, 0.0, 2.0]
"#;

/// U = F / (6 pi mu a) and Omega = T / (8 pi mu a^3) in um/s and rad/s.
#[test]
fn solve_prints_velocities_in_physical_units() {
    let path = scene_file("good.toml", GOOD);
    let (code, out, err) = leuko(&["solve", path.to_str().unwrap()]);
    assert_eq!(code, 0, "stderr: {err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).expect("one JSON object");
    let u = v["cells"][0]["velocity_um_per_s"][0].as_f64().unwrap();
    let w = v["cells"][0]["angular_velocity_rad_per_s"][2]
        .as_f64()
        .unwrap();
    // 1 pN / (6 pi 1e-3 Pa s 5 um) = 10.61 um/s; 2 pN um / (8 pi 1e-3 Pa s 125 um^3) = 0.6366 /s.
    let u_exact = 1e-12 / (6.0 * PI * 1e-3 * 5e-6) * 1e6;
    let w_exact = 2e-18 / (8.0 * PI * 1e-3 * 125e-18);
    assert!(
        (u - u_exact).abs() < 5e-3 * u_exact,
        "U = {u}, exact {u_exact}"
    );
    assert!(
        (w - w_exact).abs() < 5e-3 * w_exact,
        "Omega = {w}, exact {w_exact}"
    );
    assert_eq!(v["solver"]["unknowns"].as_u64(), Some(3 * 96));
    assert!(v["solver"]["residual"].as_f64().unwrap() <= 1e-8);
    assert!(v["solver"]["iterations"].as_u64().unwrap() > 0);
}

#[test]
fn included_scene_runs() {
    let (code, out, err) = leuko(&[
        "solve",
        concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/cases/single_sphere_shear.toml"
        ),
    ]);
    assert_eq!(code, 0, "stderr: {err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    // h/a = 1.5431: free sphere U / (shear h) = 0.9222 (from the exact Ft, Tt, Tr, Fs, Ts).
    let u = v["cells"][0]["velocity_um_per_s"][0].as_f64().unwrap();
    let expect = 0.9222 * 100.0 * 7.7155;
    assert!(
        (u - expect).abs() < 2e-3 * expect,
        "U = {u}, expected {expect}"
    );
}

/// Each bad scene gets exit code 2 and a one-line message naming the file and the problem.
#[test]
fn bad_scenes_are_rejected_with_a_clear_message() {
    const ADHESIVE: &str = "name = \"a\"\n[flow]\nviscosity_pa_s = 1.0e-3\nshear_rate_per_s = 100.0\n[numerics]\nmesh_level = 8\n[adhesion]\n[[cells]]\nradius_um = 5.0\ncenter_um = [0.0, 0.0, 5.225]\n";
    let cases: &[(&str, String, &str)] = &[
        (
            "missing_key",
            GOOD.replace("viscosity_pa_s = 1.0e-3\n", ""),
            "viscosity_pa_s",
        ),
        (
            "unknown_key",
            GOOD.replace("wall = false", "wall = false\nwal = true"),
            "unknown field `wal`",
        ),
        (
            "through_wall",
            GOOD.replace("wall = false", "wall = true"),
            "below the wall",
        ),
        (
            "negative_radius",
            GOOD.replace("radius_um = 5.0", "radius_um = -5.0"),
            "radius_um must be a positive",
        ),
        (
            // Found by fuzzing (tests/fuzz_scene.rs): a denormal radius passed `> 0` and
            // panicked in the surface set-up.
            "denormal_radius",
            GOOD.replace("radius_um = 5.0", "radius_um = 1e-320"),
            "radius_um must be between 0.01 and 1000 um",
        ),
        (
            "zero_viscosity",
            GOOD.replace("viscosity_pa_s = 1.0e-3", "viscosity_pa_s = 0.0"),
            "viscosity_pa_s must be a positive",
        ),
        (
            "nan_center",
            GOOD.replace("center_um = [0.0, 0.0, 0.0]", "center_um = [nan, 0.0, 0.0]"),
            "center_um must be finite",
        ),
        (
            "wrong_type",
            GOOD.replace("mesh_level = 4", "mesh_level = \"four\""),
            "mesh_level",
        ),
        (
            "huge_level",
            GOOD.replace("mesh_level = 4", "mesh_level = 100000"),
            "mesh_level must be between",
        ),
        (
            "bad_tolerance",
            GOOD.replace("[numerics]", "[numerics]\ngmres_tolerance = 2.0"),
            "gmres_tolerance",
        ),
        (
            "no_cells",
            GOOD[..GOOD.find("[[cells]]").unwrap()].to_string(),
            "cells",
        ),
        (
            "short_vector",
            GOOD.replace("force_pn = [1.0, 0.0, 0.0]", "force_pn = [1.0, 0.0]"),
            "force_pn",
        ),
        (
            "overlap",
            format!("{GOOD}\n[[cells]]\nradius_um = 5.0\ncenter_um = [9.0, 0.0, 0.0]\n"),
            "cells[0] and cells[1] overlap",
        ),
        (
            "adhesion_without_wall",
            format!("{GOOD}\n[adhesion]\n"),
            "[adhesion] needs the wall",
        ),
        (
            "adhesion_negative_spring",
            ADHESIVE.replace("[adhesion]", "[adhesion]\nspring_constant_pn_per_nm = -1.0"),
            "adhesion.spring_constant_pn_per_nm must be a positive",
        ),
        (
            "adhesion_on_rate_alone",
            ADHESIVE.replace("[adhesion]", "[adhesion]\non_rate_um2_per_s = 1.0"),
            "needs adhesion.ligand_density_per_um2",
        ),
        (
            "adhesion_two_on_rates",
            ADHESIVE.replace("[adhesion]", "[adhesion]\nk_f0_per_s = 1.0\non_rate_um2_per_s = 1.0\nligand_density_per_um2 = 10.0"),
            "not both",
        ),
        (
            "adhesion_coarse_mesh",
            ADHESIVE.replace("mesh_level = 8", "mesh_level = 4"),
            "use mesh_level >= 8",
        ),
        ("not_toml", "this is = = not toml".to_string(), "line 1"),
        ("empty", String::new(), "name"),
    ];
    for (name, text, expect) in cases {
        let path = scene_file(&format!("{name}.toml"), text);
        let (code, out, err) = leuko(&["solve", path.to_str().unwrap()]);
        assert_eq!(code, 2, "{name}: exit {code}, stderr {err}");
        assert!(out.is_empty(), "{name}: printed {out}");
        assert!(
            err.contains(path.to_str().unwrap()),
            "{name}: message does not name the file: {err}"
        );
        assert!(
            err.contains(expect),
            "{name}: expected '{expect}' in: {err}"
        );
        assert!(!err.contains("panicked"), "{name}: panic: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{name}: not one line: {err}");
    }
    let (code, _, err) = leuko(&["solve", "/nonexistent/scene.toml"]);
    assert_eq!(code, 2);
    assert!(err.contains("cannot read"), "{err}");
    let (code, _, _) = leuko(&["solve"]);
    assert_eq!(code, 2);
}

/// The same scene gives bitwise the same velocities with 1 and 2 threads.
#[test]
fn result_does_not_depend_on_the_thread_count() {
    let two = format!("{GOOD}\n[[cells]]\nradius_um = 4.0\ncenter_um = [11.0, 2.0, 1.0]\nforce_pn = [0.0, 1.0, 0.0]\n");
    let path = scene_file("threads.toml", &two);
    let cells = |threads: &str| {
        let (code, out, err) = leuko(&["--threads", threads, "solve", path.to_str().unwrap()]);
        assert_eq!(code, 0, "{err}");
        let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
        v["cells"].to_string()
    };
    assert_eq!(cells("1"), cells("2"));
}

/// `leuko run` writes the same summary.json byte for byte with 1 and 2 threads.
#[test]
fn run_summary_is_identical_for_one_and_two_threads() {
    let text = r#"
name = "determinism"
seed = 7
[flow]
viscosity_pa_s = 1.0e-3
shear_rate_per_s = 100.0
[numerics]
mesh_level = 3
[time]
duration_s = 0.02
dt_max_s = 0.002
[[cells]]
radius_um = 5.0
center_um = [0.0, 0.0, 8.0]
shear_modulus_pa = 2.0
[[cells]]
radius_um = 5.0
center_um = [-12.0, 15.0, 15.0]
"#;
    assert_thread_independent("determinism.toml", text);
    // Many-cell machinery: FMM operators, colloidal repulsion, gravity and implicit
    // lubrication (the first two cells start 0.3 um apart).
    let fmm = r#"
name = "determinism-fmm"
[flow]
viscosity_pa_s = 1.0e-3
shear_rate_per_s = 100.0
[numerics]
mesh_level = 3
gmres_tolerance = 1e-4
operator = "fmm"
far_field_points = "centre"
[forces]
[time]
duration_s = 0.002
dt_max_s = 0.0005
[[cells]]
radius_um = 5.0
center_um = [0.0, 0.0, 7.0]
shear_modulus_pa = 100.0
[[cells]]
radius_um = 5.0
center_um = [10.3, 0.0, 7.0]
[[cells]]
radius_um = 4.0
center_um = [-6.0, 12.0, 14.0]
shear_modulus_pa = 50.0
"#;
    assert_thread_independent("determinism-fmm.toml", fmm);
    // Adhesion: Monte Carlo bonds (one stream per cell), contact, the mobility map; two cells
    // so the map couples them. Parameters in the rolling regime, so bonds form and break.
    assert_thread_independent("determinism-adhesion.toml", common::ADHESIVE_PAIR);
}

fn assert_thread_independent(name: &str, text: &str) {
    let path = scene_file(name, text);
    let dir = path.parent().unwrap();
    let run = |threads: &str| {
        let out = dir.join(format!("det-{name}-{threads}"));
        let (code, _, err) = leuko(&[
            "--threads",
            threads,
            "run",
            path.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(code, 0, "{err}");
        std::fs::read(out.join("summary.json")).unwrap()
    };
    let (a, b) = (run("1"), run("2"));
    assert!(!a.is_empty());
    assert!(a == b, "summary.json differs between 1 and 2 threads");
}

/// `leuko fmm` on .npy files agrees with its own `--direct` sum, and rejects points on the wall.
#[test]
fn fmm_subcommand_matches_the_direct_sum() {
    use leuko::fmm::npy;
    let dir = std::env::temp_dir().join(format!("leuko-fmm-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let n = 3000;
    let mut state = 12345u64;
    let mut rnd = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let pts: Vec<f64> = (0..3 * n)
        .map(|i| if i % 3 == 2 { 0.05 + rnd() } else { rnd() })
        .collect();
    let f: Vec<f64> = (0..3 * n).map(|_| rnd() - 0.5).collect();
    let (s, q) = (dir.join("s.npy"), dir.join("q.npy"));
    npy::write(&s, &[n, 3], &pts).unwrap();
    npy::write(&q, &[n, 3], &f).unwrap();
    let run = |extra: &[&str], out: &str| {
        let o = dir.join(out);
        let mut args = vec![
            "fmm",
            "--kernel",
            "stokeslet",
            "--wall",
            "--sources",
            s.to_str().unwrap(),
            "--strengths",
            q.to_str().unwrap(),
            "--digits",
            "3",
            "--out",
            o.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        let (code, out, err) = leuko(&args);
        assert_eq!(code, 0, "{err}");
        let v: serde_json::Value = serde_json::from_str(out.trim()).expect("one JSON line");
        assert_eq!(v["n_sources"].as_u64(), Some(n as u64));
        npy::read(&o).unwrap().data
    };
    let (a, b) = (run(&[], "fmm.npy"), run(&["--direct"], "direct.npy"));
    let num: f64 = a.iter().zip(&b).map(|(x, y)| (x - y).powi(2)).sum();
    let den: f64 = b.iter().map(|y| y * y).sum();
    assert!(
        (num / den).sqrt() < 1e-3,
        "relative L2 error {}",
        (num / den).sqrt()
    );
    // A point on the wall is rejected.
    let mut bad = pts.clone();
    bad[2] = 0.0;
    npy::write(&s, &[n, 3], &bad).unwrap();
    let (code, _, err) = leuko(&[
        "fmm",
        "--kernel",
        "stokeslet",
        "--wall",
        "--sources",
        s.to_str().unwrap(),
        "--strengths",
        q.to_str().unwrap(),
        "--digits",
        "3",
        "--out",
        dir.join("x.npy").to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("z"), "{err}");
}
