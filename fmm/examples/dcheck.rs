#[path = "../tests/common/mod.rs"]
mod common;
use leuko_fmm::KernelKind;
fn main() {
    let (p, nn) = common::cube(300, 5);
    for kind in [
        KernelKind::Laplace,
        KernelKind::Stokeslet,
        KernelKind::Stresslet,
        KernelKind::StokesletStresslet,
    ] {
        for wall in [false, true] {
            if wall && kind == KernelKind::Laplace {
                continue;
            }
            let d = common::random_density(p.len(), kind.density_dim(), 9);
            let u = leuko_fmm::direct::direct(kind, wall, &p, Some(&nn), None, &d);
            let e = common::rel_error_sampled(kind, wall, &p, &p, &nn, &d, &u, 50, 1);
            println!("{kind:?} wall={wall} err={e:.2e}");
        }
    }
}
