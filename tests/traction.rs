//! The exterior problem: surface traction from the completed adjoint double layer.

use leuko::bie::{NearSingular, Surface};
use leuko::green::Domain;
use leuko::linalg::GmresOptions;
use leuko::mobility::FarField;
use leuko::traction::solve;
use std::f64::consts::PI;

fn max_err(s: &Surface, f: &[f64], exact: impl Fn(usize) -> [f64; 3]) -> f64 {
    (0..s.len())
        .map(|e| {
            let x = exact(e);
            (0..3)
                .map(|i| (f[3 * e + i] - x[i]).abs())
                .fold(0.0, f64::max)
        })
        .fold(0.0, f64::max)
}

/// A sphere translating under a force `F` in free space carries the uniform traction
/// `-F / (4 pi a^2)` (REFERENCES.md).
#[test]
fn translating_sphere_has_uniform_traction() {
    let f: [f64; 3] = [1.0, -2.0, 0.5];
    let fnorm = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt();
    let mut prev = f64::INFINITY;
    for level in [2, 4, 8] {
        let s = vec![Surface::sphere(level, 1.0, [0.0, 0.0, 0.0])];
        let sol = solve(
            &s,
            Domain::FreeSpace,
            FarField { shear_rate: 0.0 },
            &[f],
            &[[0.0; 3]],
            NearSingular::default(),
            GmresOptions::default(),
        )
        .unwrap();
        let err =
            max_err(&s[0], &sol.traction, |_| f.map(|v| -v / (4.0 * PI))) / (fnorm / (4.0 * PI));
        println!("level {level}: max relative traction error {err:.2e}");
        assert!(err < 2e-2 && err < prev, "level {level}: {err}");
        prev = err;
    }
}

/// A force- and torque-free sphere in the shear flow `u = (z, 0, 0)` carries `f = 5 mu E . n`
/// with the rate of strain `E = (e_x e_z + e_z e_x) / 2` (Batchelor 1970: stresslet
/// `(20/3) pi mu a^3 E`).
#[test]
fn free_sphere_in_shear_has_the_strain_traction() {
    let mut prev = f64::INFINITY;
    for level in [2, 4, 8] {
        let s = vec![Surface::sphere(level, 1.0, [0.0, 0.0, 0.0])];
        let sol = solve(
            &s,
            Domain::FreeSpace,
            FarField { shear_rate: 1.0 },
            &[[0.0; 3]],
            &[[0.0; 3]],
            NearSingular::default(),
            GmresOptions::default(),
        )
        .unwrap();
        let err = max_err(&s[0], &sol.traction, |e| {
            let n = s[0].elements[e].normal;
            [2.5 * n[2], 0.0, 2.5 * n[0]]
        }) / 2.5;
        println!("level {level}: max relative traction error {err:.2e}");
        assert!(err < 3e-2 && err < prev, "level {level}: {err}");
        prev = err;
    }
}

/// Near the wall and beside another cell, the traction's net force and torque are minus the
/// external ones for every cell. The operator removes the rigid moments of `(1/2 + K') f`, so
/// this holds to the GMRES tolerance at every mesh level (without that step the error was
/// 2.5e-2 at level 3).
#[test]
fn traction_balances_the_external_loads_near_the_wall() {
    let forces = [[1.0, 0.5, -2.0], [0.0, -1.0, 1.0]];
    let torques = [[0.3, 0.0, 0.2], [0.0, 1.0, 0.0]];
    for level in [3, 6] {
        let s = vec![
            Surface::sphere(level, 1.0, [0.0, 0.0, 1.3]),
            Surface::sphere(level, 1.0, [2.4, 0.0, 1.8]),
        ];
        let sol = solve(
            &s,
            Domain::Wall,
            FarField { shear_rate: 1.0 },
            &forces,
            &torques,
            NearSingular::default(),
            GmresOptions::default(),
        )
        .unwrap();
        let mut err: f64 = 0.0;
        let mut o = 0;
        for (c, surf) in s.iter().enumerate() {
            let (f, t) = surf.moments(&sol.traction[3 * o..3 * (o + surf.len())]);
            for i in 0..3 {
                err = err
                    .max((f[i] + forces[c][i]).abs())
                    .max((t[i] + torques[c][i]).abs());
            }
            o += surf.len();
        }
        println!("level {level}: force/torque balance error {err:.2e}");
        assert!(err < 1e-6, "level {level}: {err}");
    }
}
