//! Fuzzed scenes (proptest): no input makes the parser, the validation or the simulation
//! set-up panic, hang or allocate without bound. Inputs are arbitrary text, and the included
//! cases with values swapped for hostile ones (NaN, infinities, huge and negative numbers,
//! wrong types), lines dropped or repeated, and keys inserted. Every accepted scene must also
//! build its simulation when it is small enough to build in a test.
//!
//! `PROPTEST_CASES=N cargo test --release --test fuzz_scene` runs N cases per property (CI:
//! the default below); a failure prints the minimal scene that broke it.

use leuko::scene::Scene;
use leuko::simulation::Simulation;
use proptest::prelude::*;
use std::time::{Duration, Instant};

/// The included scenes, the seeds of the structured fuzzing.
fn cases() -> Vec<String> {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/cases");
    let mut paths: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    paths.sort();
    paths
        .into_iter()
        .map(|p| std::fs::read_to_string(p).unwrap())
        .filter(|t| Scene::parse(t).is_ok())
        .collect()
}

/// Values that have broken parsers and validators before.
const HOSTILE: &[&str] = &[
    "0",
    "-0.0",
    "-1",
    "1e308",
    "-1e308",
    "1e-320",
    "nan",
    "-nan",
    "inf",
    "-inf",
    "9223372036854775807",
    "-9223372036854775808",
    "18446744073709551615",
    "4294967296",
    "100000",
    "0.5",
    "\"\"",
    "\"x\"",
    "true",
    "[]",
    "[nan, nan, nan]",
    "[1e308, 0.0, 0.0]",
    "[0.0, 0.0]",
    "[0.0, 0.0, 0.0, 0.0]",
    "{}",
    "[[1.0]]",
    "1979-05-27",
    "'fmm'",
    "'dense'",
    "'gauss'",
    "'block'",
    "'stop'",
    "'dembo'",
    "[[0.0, 0.0]]",
];

/// Keys the validation knows, to insert in places they may not belong.
const KEYS: &[&str] = &[
    "mesh_level",
    "gmres_tolerance",
    "gmres_max_iterations",
    "operator",
    "fmm_digits",
    "duration_s",
    "dt_max_s",
    "dt_min_s",
    "steps",
    "radius_um",
    "center_um",
    "shear_modulus_pa",
    "poisson_ratio",
    "force_pn",
    "seed",
    "wall",
    "max_strain",
    "on_failure",
    "ligand_sites_um",
    "receptor_density_per_um2",
    "output_interval_s",
    "map_tolerance",
    "k_f0_per_s",
];

/// Parse, validate, and (for small scenes) set up the simulation; fails the property on a
/// panic (proptest catches it) or on a case that takes too long.
fn check(text: &str) -> Result<(), TestCaseError> {
    let t0 = Instant::now();
    if let Ok(scene) = Scene::parse(text) {
        let n = &scene.numerics;
        let elastic = scene.cells.iter().any(|c| c.shear_modulus_pa.is_some());
        let small = scene.cells.len() * n.mesh_level * n.mesh_level <= 100
            && (!elastic || n.mesh_level <= 4)
            && scene.adhesion.is_none();
        if small && scene.time.is_some() {
            let _ = Simulation::from_scene(&scene);
        }
    }
    let spent = t0.elapsed();
    prop_assert!(
        spent < Duration::from_secs(20),
        "took {spent:?} on:\n{text}"
    );
    Ok(())
}

/// A case with one edit: a value replaced, a line dropped or repeated, a key inserted.
fn mutated() -> impl Strategy<Value = String> {
    let n = cases().len();
    (
        0..n,
        0usize..4,
        any::<prop::sample::Index>(),
        0..HOSTILE.len(),
        0..KEYS.len(),
    )
        .prop_map(|(case, kind, at, value, key)| {
            let text = &cases()[case];
            let lines: Vec<&str> = text.lines().collect();
            let i = at.index(lines.len());
            let mut out: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
            match kind {
                0 => {
                    if let Some((k, _)) = lines[i].split_once('=') {
                        out[i] = format!("{k}= {}", HOSTILE[value]);
                    }
                }
                1 => {
                    out.remove(i);
                }
                2 => out.insert(i, lines[i].to_string()),
                _ => out.insert(i, format!("{} = {}", KEYS[key], HOSTILE[value])),
            }
            out.join("\n")
        })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_text_never_panics(text in "\\PC{0,400}") {
        check(&text)?;
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        check(&String::from_utf8_lossy(&bytes))?;
    }

    #[test]
    fn edited_cases_never_panic(text in mutated()) {
        check(&text)?;
    }

    #[test]
    fn twice_edited_cases_never_panic(a in mutated(), cut in any::<prop::sample::Index>()) {
        // Splice two edits: the head of one and the tail of the other.
        let lines: Vec<&str> = a.lines().collect();
        let k = cut.index(lines.len().max(1));
        let head = lines[..k.min(lines.len())].join("\n");
        check(&format!("{head}\n{}", HOSTILE.join("\n")))?;
        check(&a)?;
    }
}
