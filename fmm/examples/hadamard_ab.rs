//! A/B timing of the two FFT-M2L product loops in one process (same machine load for both).
use leuko_fmm::fft::FftM2l;
use leuko_fmm::kernel::StokesSource;
use leuko_fmm::ops::{surface, R_INNER};
use std::time::Instant;
fn main() {
    let p = 8;
    let fft = FftM2l::new(&StokesSource, &surface(p), p, R_INNER);
    let nf = fft.nf;
    let ns = 400;
    let src: Vec<(Vec<f64>, Vec<f64>)> = (0..ns)
        .map(|i| {
            (
                (0..4 * nf).map(|j| ((i * 7 + j) % 13) as f64).collect(),
                (0..4 * nf).map(|j| ((i + j) % 5) as f64).collect(),
            )
        })
        .collect();
    let offs: Vec<u16> = (0..343u16)
        .filter(|&k| fft.spectra[k as usize].is_some())
        .collect();
    for round in 0..3 {
        for registers in [false, true] {
            let mut ur = vec![0.0; 3 * nf * 32];
            let mut ui = vec![0.0; 3 * nf * 32];
            let t0 = Instant::now();
            let mut f0 = 0;
            while f0 < nf {
                let f1 = (f0 + 1152).min(nf);
                for t in 0..32 {
                    let (a, b) = (
                        &mut ur[t * 3 * nf..(t + 1) * 3 * nf],
                        &mut ui[t * 3 * nf..(t + 1) * 3 * nf],
                    );
                    for j in 0..150 {
                        let (sr, si) = &src[(t * 37 + j * 11) % ns];
                        fft.accumulate_variant(
                            registers,
                            offs[(t + j) % offs.len()],
                            sr,
                            si,
                            f0,
                            f1,
                            a,
                            b,
                        );
                    }
                }
                f0 = f1;
            }
            let dt = t0.elapsed().as_secs_f64();
            println!(
                "round {round} registers={registers}: {:.1} us per interaction (check {})",
                dt / (32.0 * 150.0) * 1e6,
                ur[5]
            );
        }
    }
}
