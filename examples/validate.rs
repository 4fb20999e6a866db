//! The sphere-wall validation table: every resistance function against the exact values
//! (REFERENCES.md) at one mesh level. `cargo run --release --example validate [-- LEVEL]`.

use leuko::mobility::MobilityOptions;
use leuko::reference::{sphere_wall, BRENNER, FREE_IN_SHEAR, WALL_TABLE};

fn main() {
    let level: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(8);
    let opts = MobilityOptions::default();
    let e = |a: f64, b: f64| format!("{:+.1e}", (a - b) / b);
    println!(
        "Mesh level {level} ({} elements), graded meshes (auto), relative errors:\n",
        6 * level * level
    );
    println!("| h/a | Ft | Tt | Tr | lambda | Tz | Fs | Ts | U_free | Omega_free |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for row in WALL_TABLE {
        let g = sphere_wall(row.h, level, true, &opts);
        let free = FREE_IN_SHEAR.iter().find(|f| f.0 == row.h);
        let (fu, fw) = match free {
            Some(&(_, u, w)) => (e(g.free_velocity, u), e(g.free_spin, w)),
            None => ("-".into(), "-".into()),
        };
        let r = g.row;
        println!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {fu} | {fw} |",
            row.h,
            e(r.ft, row.ft),
            e(r.tt, row.tt),
            e(r.tr, row.tr),
            e(r.lambda, row.lambda),
            e(r.tz, row.tz),
            e(r.fs, row.fs),
            e(r.ts, row.ts)
        );
    }
    println!("\n| h/a | Brenner lambda (exact) | error |\n|---|---|---|");
    for (h, l) in BRENNER {
        let g = sphere_wall(h, level, true, &opts);
        println!("| {h} | {l} | {} |", e(g.row.lambda, l));
    }
}
