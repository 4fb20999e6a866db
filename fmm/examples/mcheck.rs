use leuko_fmm::kernel::*;
use leuko_fmm::ops::{self, R_INNER, R_OUTER};
fn main() {
    let order: usize = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(6);
    let op = ops::Operators::build(&StokesSource, &[-1, -1, -1, -2], order, 1e-9);
    let c = [0.2, 0.1, -0.6];
    let w = 0.25;
    let y = [0.25, 0.05, -0.55];
    let f = [0.3, -0.7, 0.5];
    for (name, k) in [("free", &Stokeslet as &dyn Kernel), ("image", &BlakeImageStokeslet as &dyn Kernel)] {
        let cp: [Vec<f64>; 3] = std::array::from_fn(|d| op.surf.iter().map(|p| c[d] + R_OUTER * w * p[d]).collect());
        let mut u = vec![0.0; op.mc()];
        k.p2p(&Sources { x: &[y[0]], y: &[y[1]], z: &[y[2]], q: &f }, &Targets { x: &cp[0], y: &cp[1], z: &cp[2] }, &mut u);
        u.iter_mut().for_each(|v| *v *= w);
        let um = faer::Mat::from_fn(u.len(), 1, |i, _| u[i]);
        let d = ops::mul(op.uc2ue.as_ref(), um.as_ref(), faer::Par::Seq);
        let nn = op.n(); let dv: Vec<f64> = (0..d.nrows()).map(|i| d[(i, 0)] * if i >= 3 * nn { w } else { 1.0 }).collect();
        let ep: [Vec<f64>; 3] = std::array::from_fn(|dd| op.surf.iter().map(|p| c[dd] + R_INNER * w * p[dd]).collect());
        for x in [[1.5, 0.3, 0.4], [0.2, 0.1, 0.5], [0.9, 0.1, 0.1]] {
            let mut a = [0.0; 3];
            k.p2p(&Sources { x: &[y[0]], y: &[y[1]], z: &[y[2]], q: &f }, &Targets { x: &[x[0]], y: &[x[1]], z: &[x[2]] }, &mut a);
            let mut b = [0.0; 3];
            StokesSource.p2p(&Sources { x: &ep[0], y: &ep[1], z: &ep[2], q: &dv }, &Targets { x: &[x[0]], y: &[x[1]], z: &[x[2]] }, &mut b);
            let e = ((a[0]-b[0]).powi(2)+(a[1]-b[1]).powi(2)+(a[2]-b[2]).powi(2)).sqrt()/(a[0]*a[0]+a[1]*a[1]+a[2]*a[2]).sqrt();
            println!("{name} x={x:?} err={e:.2e}");
        }
    }
}
