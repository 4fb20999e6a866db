use leuko_fmm::green;
use leuko_fmm::kernel::{BlakeImageStokeslet, Kernel, Sources, Targets};
fn main() {
    let y = [0.3, -0.2, 0.7];
    for x in [[1.1, 0.4, 0.9], [1.1, 0.4, 0.0]] {
        let g = green::blake(x, y);
        let gi = green::blake_image(x, y, false).0;
        for j in 0..3 {
            let mut f = [0.0; 3];
            f[j] = 1.0;
            let mut out = [0.0; 3];
            BlakeImageStokeslet.p2p(
                &Sources {
                    x: &[y[0]],
                    y: &[y[1]],
                    z: &[-y[2]],
                    q: &f,
                },
                &Targets {
                    x: &[x[0]],
                    y: &[x[1]],
                    z: &[x[2]],
                },
                &mut out,
            );
            let s = green::stokeslet([x[0] - y[0], x[1] - y[1], x[2] - y[2]]);
            let c = 8.0 * std::f64::consts::PI;
            println!(
                "x3={} col {j}: blake {:?}\n  green img {:?}\n  mine      {:?}\n  S+mine {:?}",
                x[2],
                [g[0][j], g[1][j], g[2][j]],
                [gi[0][j], gi[1][j], gi[2][j]],
                [out[0] * c, out[1] * c, out[2] * c],
                [
                    s[0][j] + out[0] * c,
                    s[1][j] + out[1] * c,
                    s[2][j] + out[2] * c
                ]
            );
        }
    }
}
