//! Mesh grading constant against the error in Brenner's lambda over a sweep of heights (any
//! height, not only the tabulated ones): `cargo run --release --example grading [-- LEVEL]`.
//! The grading is `s = min(1, c sqrt(gap/a))`; this prints the error for several `c`.

use leuko::bie::Surface;
use leuko::geometry::Mesh;
use leuko::green::Domain;
use leuko::mobility::{solve, FarField, MobilityOptions};
use leuko::reference::brenner_lambda;
use std::f64::consts::PI;

fn main() {
    let level: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(8);
    let gaps: [f64; 11] = [0.03, 0.045, 0.06, 0.08, 0.1, 0.12, 0.15, 0.2, 0.3, 0.5, 0.8];
    let cs: [f64; 5] = [1.0, 1.2, 1.3, 1.4, 1.6];
    print!("| gap/a |");
    for c in cs {
        print!(" c = {c} |");
    }
    println!("\n|---|{}", "---|".repeat(cs.len()));
    let mut worst = vec![0.0f64; cs.len()];
    for g in gaps {
        print!("| {g} |");
        for (k, c) in cs.iter().enumerate() {
            let h = 1.0 + g;
            let s = (c * g.sqrt()).clamp(1e-3, 1.0);
            let surf = vec![Surface::new(
                Mesh::sphere_graded(level, 1.0, [0.0, 0.0, h], [0.0, 0.0, -1.0], s),
                [0.0, 0.0, h],
            )];
            let sol = solve(
                &surf,
                Domain::Wall,
                FarField { shear_rate: 0.0 },
                &[[0.0, 0.0, 1.0]],
                &[[0.0; 3]],
                &MobilityOptions::default(),
            )
            .unwrap();
            let lambda = 1.0 / (6.0 * PI * sol.motions[0].velocity[2]);
            let e = (lambda - brenner_lambda(h)) / brenner_lambda(h);
            if g >= 0.1 {
                worst[k] = worst[k].max(e.abs());
            }
            print!(" {e:+.2e} |");
        }
        println!();
    }
    print!("| max for gap >= 0.1 |");
    for w in worst {
        print!(" {w:.2e} |");
    }
    println!();
}
