//! The `leuko fmm` command: outputs equal the direct sum, bad inputs give clear errors.
mod common;
use common::*;
use leuko_fmm::cli::{run, CliKernel, CliNear, FmmArgs};
use leuko_fmm::npy;
use std::path::PathBuf;

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("leuko-fmm-cli-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn args(d: &std::path::Path, kernel: CliKernel) -> FmmArgs {
    FmmArgs {
        kernel,
        wall: false,
        sources: d.join("s.npy"),
        strengths: d.join("q.npy"),
        normals: Some(d.join("n.npy")),
        targets: None,
        target_normals: None,
        digits: 6,
        out: d.join("u.npy"),
        direct: false,
        order: None,
        max_leaf: Some(100),
        check_order: false,
        near: CliNear::Auto,
    }
}

#[test]
fn cli_fmm_matches_direct_and_reports_json() {
    let d = dir("ok");
    let (p, n) = cube(1500, 3);
    let flat: Vec<f64> = p.iter().flatten().copied().collect();
    let nf: Vec<f64> = n.iter().flatten().copied().collect();
    let q = random_density(p.len(), 3, 4);
    npy::write(&d.join("s.npy"), &[p.len(), 3], &flat).unwrap();
    npy::write(&d.join("n.npy"), &[p.len(), 3], &nf).unwrap();
    npy::write(&d.join("q.npy"), &[p.len(), 3], &q).unwrap();
    for (kernel, wall, digits) in [
        (CliKernel::Stokeslet, true, 3),
        (CliKernel::Stresslet, false, 6),
    ] {
        let mut a = args(&d, kernel);
        a.wall = wall;
        a.digits = digits;
        let line = run(&a).unwrap();
        let j: serde_json::Value = serde_json::from_str(&line).unwrap();
        assert_eq!(j["n_sources"], 1500);
        assert_eq!(j["n_targets"], 1500);
        assert!(j["evaluate_seconds"].as_f64().unwrap() > 0.0);
        let u = npy::read(&a.out).unwrap();
        assert_eq!(u.shape, vec![1500, 3]);
        a.direct = true;
        a.out = d.join("ud.npy");
        run(&a).unwrap();
        let ud = npy::read(&a.out).unwrap();
        let num: f64 = u
            .data
            .iter()
            .zip(&ud.data)
            .map(|(x, y)| (x - y).powi(2))
            .sum();
        let den: f64 = ud.data.iter().map(|y| y * y).sum();
        let tol = 10f64.powi(-(digits as i32));
        assert!(
            (num / den).sqrt() < tol,
            "{kernel:?}: {:.2e}",
            (num / den).sqrt()
        );
    }
}

#[test]
fn cli_rejects_bad_input_clearly() {
    let d = dir("bad");
    let mut p = cube(50, 1).0;
    p[4][2] = -0.5;
    let flat: Vec<f64> = p.iter().flatten().copied().collect();
    npy::write(&d.join("s.npy"), &[50, 3], &flat).unwrap();
    npy::write(&d.join("q.npy"), &[50, 3], &vec![1.0; 150]).unwrap();
    let mut a = args(&d, CliKernel::Stokeslet);
    a.wall = true;
    let e = run(&a).unwrap_err();
    assert!(
        e.contains("s.npy") && e.contains("row 4") && e.contains("z > 0"),
        "{e}"
    );
    npy::write(&d.join("q.npy"), &[49, 3], &vec![1.0; 147]).unwrap();
    let e = run(&args(&d, CliKernel::Stokeslet)).unwrap_err();
    assert!(e.contains("q.npy") && e.contains("(50, 3)"), "{e}");
    let e = run(&args(&d, CliKernel::Laplace)).unwrap_err();
    assert!(e.contains("(50,)"), "{e}");
    let mut a = args(&d, CliKernel::Stresslet);
    a.normals = None;
    npy::write(&d.join("q.npy"), &[50, 3], &vec![1.0; 150]).unwrap();
    assert!(run(&a).unwrap_err().contains("--normals"));
    let mut a = args(&d, CliKernel::Stokeslet);
    a.sources = d.join("missing.npy");
    assert!(run(&a).unwrap_err().contains("missing.npy"));
    std::fs::write(d.join("junk.npy"), b"not numpy").unwrap();
    a.sources = d.join("junk.npy");
    assert!(run(&a).unwrap_err().contains("junk.npy"));
}
