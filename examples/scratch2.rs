use leuko::bie::Surface;
use leuko::geometry::Mesh;
use leuko::green::Domain;
use leuko::mobility::*;
use std::f64::consts::PI;
fn main() {
    let cases = [
        (1.0453, [2.64797, 1.69993, 23.6794]),
        (1.1, [0.0, 0.0, 11.459157]),
        (1.5, [0.0, 0.0, 3.205390]),
    ];
    for (h, rf) in cases {
        for level in [8, 12, 16] {
            for cg in [1.0, 1.25, 1.5] {
                let sg = f64::min(1.0, cg * (h - 1.0f64).sqrt());
                let c = [0.0, 0.0, h];
                let s = vec![Surface::new(
                    Mesh::sphere_graded(level, 1.0, c, [0.0, 0.0, -1.0], sg),
                    c,
                )];
                let opts = MobilityOptions::default();
                let k = assemble_double_layer(&s, Domain::Wall, opts.near);
                let run = |f: [f64; 3], t: [f64; 3]| {
                    solve_with(
                        &s,
                        &k,
                        Domain::Wall,
                        FarField { shear_rate: 0.0 },
                        &[f],
                        &[t],
                        &opts,
                    )
                    .unwrap()
                };
                let a = run([1.0, 0.0, 0.0], [0.0; 3]);
                let b = run([0.0; 3], [0.0, 1.0, 0.0]);
                let cz = run([0.0, 0.0, 1.0], [0.0; 3]);
                let (m11, m12, m21, m22) = (
                    a.motions[0].velocity[0],
                    b.motions[0].velocity[0],
                    a.motions[0].angular_velocity[1],
                    b.motions[0].angular_velocity[1],
                );
                let det = m11 * m22 - m12 * m21;
                let ft = m22 / det / (6.0 * PI);
                let tr = m11 / det / (8.0 * PI);
                let lam = 1.0 / (6.0 * PI * cz.motions[0].velocity[2]);
                let e = |g: f64, r: f64| if r != 0.0 { (g - r) / r } else { f64::NAN };
                println!(
                    "h={h} L={level} c={cg} s={sg:.3}: Ft {:+.2e} Tr {:+.2e} lam {:+.2e}  it={}",
                    e(ft, rf[0]),
                    e(tr, rf[1]),
                    e(lam, rf[2]),
                    cz.gmres.iterations
                );
            }
        }
    }
}
