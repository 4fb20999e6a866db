//! Pairs per second of the P2P kernels (free, wall image field and channels) on one thread:
//! `cargo run --release -p leuko-fmm --example kernel_cost`.
#[path = "../tests/common/mod.rs"]
mod common;
use leuko_fmm::kernel::*;
use std::time::Instant;
fn main() {
    let (ns, nt) = (4096usize, 1024usize);
    let mut rng = common::Rng(1);
    let mut r = || rng.uniform();
    let src: [Vec<f64>; 3] = [
        (0..ns).map(|_| r()).collect(),
        (0..ns).map(|_| r()).collect(),
        (0..ns).map(|_| -0.1 - r()).collect(),
    ];
    let tgt: [Vec<f64>; 3] = [
        (0..nt).map(|_| r() + 2.0).collect(),
        (0..nt).map(|_| r()).collect(),
        (0..nt).map(|_| r() + 0.1).collect(),
    ];
    let q: Vec<f64> = (0..ns * 9).map(|_| r() - 0.5).collect();
    let ks: Vec<(&str, Box<dyn Kernel>)> = vec![
        ("stokeslet", Box::new(Stokeslet)),
        ("stresslet", Box::new(Stresslet)),
        ("image stresslet", Box::new(BlakeImageStresslet)),
        ("image stresslet channels", Box::new(ImageStressletSplit)),
        ("image stokeslet", Box::new(BlakeImageStokeslet)),
        ("image stokeslet channels", Box::new(ImageStokesletSplit)),
        (
            "image stokeslet+stresslet",
            Box::new(BlakeImageStokesletStresslet),
        ),
        ("stokeslet+stresslet", Box::new(StokesletStresslet)),
        ("stokes+source", Box::new(StokesSource)),
        (
            "stokes+source+laplace2 velocity",
            Box::new(StokesSourceLaplace2Velocity),
        ),
    ];
    for (name, k) in ks {
        let sd = k.source_dim();
        let s = Sources {
            x: &src[0],
            y: &src[1],
            z: &src[2],
            q: &q[..sd * ns],
        };
        let t = Targets {
            x: &tgt[0],
            y: &tgt[1],
            z: &tgt[2],
        };
        let mut out = vec![0.0; k.target_dim() * nt];
        let dt = five(|| k.p2p(&s, &t, &mut out));
        let mut low = vec![0.0; k.target_dim() * nt];
        let dt32 = five(|| k.p2p_f32(&s, &t, &mut low));
        let err = common::rel_l2(&low, &out);
        println!(
            "{name:34} {:.2e} pairs/s; f32 {:.2e} pairs/s ({:.2}x), relative L2 difference {err:.1e}",
            5.0 * (ns * nt) as f64 / dt,
            5.0 * (ns * nt) as f64 / dt32,
            dt / dt32
        );
    }
    // The traction kernels (a normal per target).
    let units: Vec<[f64; 3]> = (0..nt).map(|_| rng.unit()).collect();
    let nrm: [Vec<f64>; 3] = std::array::from_fn(|d| units.iter().map(|u| u[d]).collect());
    let tks: Vec<(&str, Box<dyn TargetKernel>)> = vec![
        ("traction", Box::new(StokesletTraction)),
        ("image traction", Box::new(BlakeImageStokesletTraction)),
    ];
    for (name, k) in tks {
        let s = Sources {
            x: &src[0],
            y: &src[1],
            z: &src[2],
            q: &q[..3 * ns],
        };
        let t = NormalTargets {
            t: Targets {
                x: &tgt[0],
                y: &tgt[1],
                z: &tgt[2],
            },
            nx: &nrm[0],
            ny: &nrm[1],
            nz: &nrm[2],
        };
        let mut out = vec![0.0; 3 * nt];
        let dt = five(|| k.p2p(&s, &t, &mut out));
        let mut low = vec![0.0; 3 * nt];
        let dt32 = five(|| k.p2p_f32(&s, &t, &mut low));
        println!(
            "{name:34} {:.2e} pairs/s; f32 {:.2e} pairs/s ({:.2}x)",
            5.0 * (ns * nt) as f64 / dt,
            5.0 * (ns * nt) as f64 / dt32,
            dt / dt32
        );
    }
}

/// Seconds for five calls of `run`.
fn five(mut run: impl FnMut()) -> f64 {
    let t0 = Instant::now();
    for _ in 0..5 {
        run();
    }
    t0.elapsed().as_secs_f64()
}
