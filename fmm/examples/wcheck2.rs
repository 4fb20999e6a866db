#[path = "../tests/common/mod.rs"]
mod common;
use leuko_fmm::{direct::direct, Fmm, FmmOptions, KernelKind};
fn main() {
    let (p, nn) = common::cube(3000, 1);
    let kind = KernelKind::Stokeslet;
    let d = common::random_density(p.len(), 3, 2);
    for order in [4, 6] {
        let opts = FmmOptions { digits: 9, order: Some(order), max_leaf: Some(100), wall: true };
        let u = Fmm::new(kind, &p, Some(&nn), None, &opts).unwrap().evaluate(&d);
        let u2 = Fmm::new(kind, &p, Some(&nn), Some(&p), &opts).unwrap().evaluate(&d);
        let dw = direct(kind, true, &p, None, None, &d);
        let err = |a: &[f64]| ((0..a.len()).map(|i| (a[i] - dw[i]).powi(2)).sum::<f64>() / dw.iter().map(|x| x * x).sum::<f64>()).sqrt();
        let mut worst = (0.0, 0);
        for i in 0..p.len() { let e = (0..3).map(|c| (u[3*i+c]-dw[3*i+c]).powi(2)).sum::<f64>().sqrt(); if e > worst.0 { worst = (e, i); } }
        let i = worst.1;
        {
            use leuko_fmm::kernel::*;
            let mut o = [0.0; 3];
            BlakeImageStokeslet.p2p(&Sources { x: &[p[i][0]], y: &[p[i][1]], z: &[-p[i][2]], q: &d[3*i..3*i+3] }, &Targets { x: &[p[i][0]], y: &[p[i][1]], z: &[p[i][2]] }, &mut o);
            println!("self image {o:?} diff {:?}", [u[3*i]-dw[3*i], u[3*i+1]-dw[3*i+1], u[3*i+2]-dw[3*i+2]]);
        }
        let ds = direct(kind, true, &p, None, Some(&[p[i]]), &d);
        let pert: Vec<[f64;3]> = vec![[p[i][0], p[i][1], p[i][2] * (1.0 + 1e-12)]];
        let dp = direct(kind, true, &p, None, Some(&pert), &d);
        let uf = Fmm::new(kind, &p, Some(&nn), Some(&pert), &opts).unwrap().evaluate(&d);
        println!("fmm {:?}\ndirect {:?}\n direct single {:?}\n direct perturbed {:?} fmm perturbed {:?}", &u[3*i..3*i+3], &dw[3*i..3*i+3], ds, dp, uf);
        println!("order {order}: None {:.2e} Some {:.2e} worst {:?} at {:?} |u|={:.3e}", err(&u), err(&u2), worst, p[worst.1], (0..3).map(|c| dw[3*worst.1+c].powi(2)).sum::<f64>().sqrt());
    }
}
