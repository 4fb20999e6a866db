#[path = "../tests/common/mod.rs"]
mod common;
use leuko_fmm::{direct::direct, Fmm, FmmOptions, KernelKind};
fn main() {
    let (p, nn) = common::cube(3000, 1);
    let (t, _) = common::cube(500, 7);
    let kind = KernelKind::Stokeslet;
    let d = common::random_density(p.len(), 3, 2);
    for order in [4, 6] {
        let opts = FmmOptions { digits: 9, order: Some(order), max_leaf: Some(100), wall: true };
        let f = Fmm::new(kind, &p, Some(&nn), Some(&t), &opts).unwrap();
        let u = f.evaluate(&d);
        let e = common::rel_error_sampled(kind, true, &t, &p, &nn, &d, &u, 100, 3);
        let dw = direct(kind, true, &p, None, Some(&t), &d);
        let df = direct(kind, false, &p, None, Some(&t), &d);
        let ff = Fmm::new(kind, &p, Some(&nn), Some(&t), &FmmOptions { wall: false, ..opts.clone() }).unwrap().evaluate(&d);
        let num: f64 = (0..u.len()).map(|i| ((u[i] - ff[i]) - (dw[i] - df[i])).powi(2)).sum();
        let den: f64 = (0..u.len()).map(|i| (dw[i] - df[i]).powi(2)).sum();
        let numf: f64 = (0..u.len()).map(|i| (ff[i] - df[i]).powi(2)).sum();
        let denf: f64 = (0..u.len()).map(|i| df[i].powi(2)).sum();
        println!("order {order} sep targets err {e:.2e}  image-part err {:.2e} free err {:.2e}", (num / den).sqrt(), (numf / denf).sqrt());
    }
}
