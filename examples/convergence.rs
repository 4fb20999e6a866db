//! Mesh level against error and solve time for a sphere near the wall: the speed-accuracy
//! chart of the mesh knob. `cargo run --release --example convergence [-- --quick]`.
//!
//! Error is the largest relative error of Ft, Tr, lambda and the free-sphere velocity against
//! the exact values (REFERENCES.md), at h/a = 1.5431 (gap 0.54 a) and near contact
//! h/a = 1.0453 (gap 0.045 a), with uniform and graded meshes.

use leuko::mobility::MobilityOptions;
use leuko::reference::{sphere_wall, FREE_IN_SHEAR, WALL_TABLE};
use leuko::scene::grading_factor;

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let levels: &[usize] = if quick {
        &[2, 4, 8]
    } else {
        &[2, 4, 6, 8, 12, 16, 20]
    };
    let opts = MobilityOptions::default();
    println!("| h/a | mesh | level | elements | max rel. error | Ft | Tr | lambda | U_free | GMRES its | seconds |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for (row, free) in [
        (WALL_TABLE[1], None),
        (WALL_TABLE[0], Some(FREE_IN_SHEAR[0])),
    ] {
        for graded in [false, true] {
            if !graded && row.h > 1.5 {
                continue; // the grading is off (s = 1) at this gap: the same mesh.
            }
            for &level in levels {
                let g = sphere_wall(row.h, level, graded, &opts);
                let e = |a: f64, b: f64| (a - b) / b;
                let eu = free
                    .map(|(_, u, _)| e(g.free_velocity, u))
                    .unwrap_or(f64::NAN);
                let errs = [
                    e(g.row.ft, row.ft),
                    e(g.row.tr, row.tr),
                    e(g.row.lambda, row.lambda),
                ];
                let max = errs
                    .iter()
                    .chain(free.iter().map(|_| &eu))
                    .fold(0.0f64, |m, v| m.max(v.abs()));
                println!(
                    "| {} | {} | {level} | {} | {max:.2e} | {:+.2e} | {:+.2e} | {:+.2e} | {} | {} | {:.2} |",
                    row.h,
                    if graded && grading_factor(row.h - 1.0) < 1.0 { "graded" } else { "uniform" },
                    6 * level * level,
                    errs[0],
                    errs[1],
                    errs[2],
                    if eu.is_nan() { "-".to_string() } else { format!("{eu:+.2e}") },
                    g.iterations,
                    g.seconds
                );
            }
        }
    }
}
