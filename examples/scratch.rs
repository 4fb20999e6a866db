use leuko::bie::Surface;
use leuko::green::Domain;
use leuko::mobility::*;
use std::f64::consts::PI;
fn main() {
    let hs = [1.0453, 1.1];
    let refs = [
        [
            2.64797, 0.145587, 1.69993, 23.6794, 1.14853, 1.6682, 0.94769,
        ],
        [0.0, 0.0, 0.0, 11.459157, 0.0, 0.0, 0.0],
        [
            1.56745, 0.014649, 1.09980, 3.03599, 1.03572, 1.4391, 0.97419,
        ],
        [
            1.17381, 0.000422, 1.00592, 1.41287, 1.00235, 1.1671, 0.99711,
        ],
    ];
    for level in [8] {
        for (hi, &h) in hs.iter().enumerate() {
            let s = vec![Surface::sphere(level, 1.0, [0.0, 0.0, h])];
            let t0 = std::time::Instant::now();
            let mut opts = MobilityOptions::default();
            opts.near.ratio = std::env::var("RATIO")
                .map(|v| v.parse().unwrap())
                .unwrap_or(3.0);
            let k = assemble_double_layer(&s, Domain::Wall, opts.near);
            let ta = t0.elapsed().as_secs_f64();
            let run = |f: [f64; 3], t: [f64; 3], sh: f64| {
                solve_with(
                    &s,
                    &k,
                    Domain::Wall,
                    FarField { shear_rate: sh },
                    &[f],
                    &[t],
                    &opts,
                )
                .unwrap()
            };
            let a = run([1.0, 0.0, 0.0], [0.0; 3], 0.0);
            let b = run([0.0; 3], [0.0, 1.0, 0.0], 0.0);
            let c = run([0.0, 0.0, 1.0], [0.0; 3], 0.0);
            let d = run([0.0; 3], [0.0, 0.0, 1.0], 0.0);
            let e = run([0.0; 3], [0.0; 3], 1.0);
            let (m11, m12, m21, m22) = (
                a.motions[0].velocity[0],
                b.motions[0].velocity[0],
                a.motions[0].angular_velocity[1],
                b.motions[0].angular_velocity[1],
            );
            let det = m11 * m22 - m12 * m21;
            let (r11, r12, r21, r22) = (m22 / det, -m12 / det, -m21 / det, m11 / det);
            let ft = r11 / (6.0 * PI);
            let tt = -r21 / (8.0 * PI);
            let tr = r22 / (8.0 * PI);
            let lam = 1.0 / (6.0 * PI * c.motions[0].velocity[2]);
            let tz = 1.0 / (8.0 * PI * d.motions[0].angular_velocity[2]);
            let (us, ws) = (e.motions[0].velocity[0], e.motions[0].angular_velocity[1]);
            let fs = (r11 * us + r12 * ws) / (6.0 * PI * h);
            let ts = (r21 * us + r22 * ws) / (4.0 * PI);
            let got = [ft, tt, tr, lam, tz, fs, ts];
            let rf = refs[hi];
            let errs: Vec<String> = got
                .iter()
                .zip(rf.iter())
                .map(|(g, r)| {
                    if *r != 0.0 {
                        format!("{:+.2e}", (g - r) / r)
                    } else {
                        format!("{:.4}", g)
                    }
                })
                .collect();
            println!("L={level} h={h} [Ft Tt Tr lam Tz Fs Ts] relerr {:?} U/h={:.4} W={:.4} it={} t_asm={ta:.2}s", errs, us/h, ws, a.gmres.iterations);
        }
    }
}
