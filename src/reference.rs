//! Exact results for a sphere near a plane wall (REFERENCES.md), and the same quantities
//! computed by the mobility solver, for tests, the convergence table and benchmarks.
//!
//! Resistance functions (O'Neill 1964; Dean & O'Neill 1963; Goldman, Cox & Brenner 1967;
//! Brenner 1961), radius `a`, centre height `h`, viscosity `mu`:
//! translation parallel to the wall `F_x = -6 pi mu a U Ft`, `T_y = 8 pi mu a^2 U Tt`;
//! rotation `T_y = -8 pi mu a^3 Omega Tr`; approach `F_z = -6 pi mu a U lambda`;
//! rotation about the normal `T_z = -8 pi mu a^3 Omega Tz`; sphere held fixed in the shear
//! flow `F_x = 6 pi mu a h shear Fs`, `T_y = 4 pi mu a^3 shear Ts`.

use crate::bie::Surface;
use crate::geometry::Mesh;
use crate::green::Domain;
use crate::mobility::{assemble_double_layer, solve_with, FarField, MobilityOptions};
use crate::scene::grading_factor;
use std::f64::consts::PI;

/// One row of the exact sphere-wall table.
#[derive(Clone, Copy, Debug)]
pub struct WallRow {
    pub h: f64,
    pub ft: f64,
    pub tt: f64,
    pub tr: f64,
    pub lambda: f64,
    pub tz: f64,
    pub fs: f64,
    pub ts: f64,
}

/// REFERENCES.md, "Single sphere near the wall" (h in radii).
pub const WALL_TABLE: [WallRow; 4] = [
    WallRow {
        h: 1.0453,
        ft: 2.64797,
        tt: 0.145587,
        tr: 1.69993,
        lambda: 23.6794,
        tz: 1.14853,
        fs: 1.6682,
        ts: 0.94769,
    },
    WallRow {
        h: 1.5431,
        ft: 1.56745,
        tt: 0.014649,
        tr: 1.09980,
        lambda: 3.03599,
        tz: 1.03572,
        fs: 1.4391,
        ts: 0.97419,
    },
    WallRow {
        h: 3.7622,
        ft: 1.17381,
        tt: 0.000422,
        tr: 1.00592,
        lambda: 1.41287,
        tz: 1.00235,
        fs: 1.1671,
        ts: 0.99711,
    },
    WallRow {
        h: 10.0677,
        ft: 1.05906,
        tt: 0.0000088,
        tr: 1.00031,
        lambda: 1.12525,
        tz: 1.00012,
        fs: 1.0587,
        ts: 0.99981,
    },
];

/// Brenner's (1961) lambda at round heights (exact series): `(h/a, lambda)`.
pub const BRENNER: [(f64, f64); 4] = [
    (1.1, 11.459157),
    (1.5, 3.205390),
    (2.0, 2.125536),
    (5.0, 1.285087),
];

/// Freely suspended sphere in wall shear: `(h/a, U / (shear h), Omega_y / shear)`.
pub const FREE_IN_SHEAR: [(f64, f64, f64); 3] = [
    (1.0453, 0.6536, 0.3373),
    (3.7622, 0.9943, 0.4972),
    (10.0677, 0.9997, 0.4998),
];

/// The sphere-wall quantities from the solver (same definitions as [`WallRow`]).
#[derive(Clone, Copy, Debug)]
pub struct SphereWall {
    pub row: WallRow,
    /// Force- and torque-free sphere in shear: `U / (shear h)` and `Omega_y / shear`.
    pub free_velocity: f64,
    pub free_spin: f64,
    pub unknowns: usize,
    /// GMRES iterations of the parallel-translation solve.
    pub iterations: usize,
    /// Assembly plus the five solves.
    pub seconds: f64,
}

/// Solve the unit sphere at height `h` with `6 level^2` elements (graded towards the wall when
/// `graded`) for unit force and torque in each relevant direction and for the shear flow, and
/// reduce the mobilities to resistance functions.
pub fn sphere_wall(h: f64, level: usize, graded: bool, opts: &MobilityOptions) -> SphereWall {
    let t0 = std::time::Instant::now();
    let c = [0.0, 0.0, h];
    let s = if graded { grading_factor(h - 1.0) } else { 1.0 };
    let surfaces = vec![Surface::new(
        Mesh::sphere_graded(level, 1.0, c, [0.0, 0.0, -1.0], s),
        c,
    )];
    let k = assemble_double_layer(&surfaces, Domain::Wall, opts.near);
    let run = |f: [f64; 3], t: [f64; 3], shear: f64| {
        solve_with(
            &surfaces,
            &k,
            Domain::Wall,
            FarField { shear_rate: shear },
            &[f],
            &[t],
            opts,
        )
        .expect("sphere-wall solve converges")
    };
    let fx = run([1.0, 0.0, 0.0], [0.0; 3], 0.0);
    let ty = run([0.0; 3], [0.0, 1.0, 0.0], 0.0);
    let fz = run([0.0, 0.0, 1.0], [0.0; 3], 0.0);
    let tz = run([0.0; 3], [0.0, 0.0, 1.0], 0.0);
    let sh = run([0.0; 3], [0.0; 3], 1.0);
    // Mobility block of (F_x, T_y) -> (U_x, Omega_y), inverted to the resistance block.
    let (m11, m12) = (fx.motions[0].velocity[0], ty.motions[0].velocity[0]);
    let (m21, m22) = (
        fx.motions[0].angular_velocity[1],
        ty.motions[0].angular_velocity[1],
    );
    let det = m11 * m22 - m12 * m21;
    let (r11, r12, r21, r22) = (m22 / det, -m12 / det, -m21 / det, m11 / det);
    let (us, ws) = (sh.motions[0].velocity[0], sh.motions[0].angular_velocity[1]);
    SphereWall {
        row: WallRow {
            h,
            ft: r11 / (6.0 * PI),
            tt: -r21 / (8.0 * PI),
            tr: r22 / (8.0 * PI),
            lambda: 1.0 / (6.0 * PI * fz.motions[0].velocity[2]),
            tz: 1.0 / (8.0 * PI * tz.motions[0].angular_velocity[2]),
            // Held fixed: the hydrodynamic load is R (free motion).
            fs: (r11 * us + r12 * ws) / (6.0 * PI * h),
            ts: (r21 * us + r22 * ws) / (4.0 * PI),
        },
        free_velocity: us / h,
        free_spin: ws,
        unknowns: fx.density.len(),
        iterations: fx.gmres.iterations,
        seconds: t0.elapsed().as_secs_f64(),
    }
}

/// Brenner's (1961) exact series for a sphere approaching a plane wall:
/// `lambda = (4/3) sinh(alpha) sum_{n>=1} n(n+1) / ((2n-1)(2n+3)) *
/// [ (2 sinh((2n+1) alpha) + (2n+1) sinh(2 alpha)) / (4 sinh^2((n+1/2) alpha) - (2n+1)^2 sinh^2(alpha)) - 1 ]`
/// with `cosh(alpha) = h / a`. Summed until the terms fall below 1e-16 of the sum.
pub fn brenner_lambda(h_over_a: f64) -> f64 {
    assert!(h_over_a > 1.0, "the sphere must be above the wall");
    let alpha = h_over_a.acosh();
    let (s1, s2) = (alpha.sinh(), (2.0 * alpha).sinh());
    let mut sum = 0.0;
    for n in 1..100_000 {
        let nf = n as f64;
        let k = 2.0 * nf + 1.0;
        let num = 2.0 * (k * alpha).sinh() + k * s2;
        let den = 4.0 * ((nf + 0.5) * alpha).sinh().powi(2) - k * k * s1 * s1;
        let term = nf * (nf + 1.0) / ((2.0 * nf - 1.0) * (2.0 * nf + 3.0)) * (num / den - 1.0);
        sum += term;
        if term.abs() < 1e-16 * sum.abs() || !term.is_finite() {
            break;
        }
    }
    4.0 / 3.0 * s1 * sum
}

/// Two equal spheres' squeeze resistance over `6 pi mu a`, `(X11A - X12A) / 2`, to `O(xi)` at
/// gap `xi = gap / a` (Jeffrey & Onishi 1984; REFERENCES.md).
pub fn jeffrey_onishi_squeeze(xi: f64) -> f64 {
    0.25 / xi + 0.225 * (1.0 / xi).ln() + 0.5 * (0.99542 + 0.35015)
}

/// The same resistance from the solver, `(mesh only, mesh + lubrication)`: two unit spheres at
/// gap `xi` in free space, pushed together by unit forces (meshes graded as with lubrication
/// on: not towards each other; the level's default cut-off).
pub fn two_sphere_squeeze(level: usize, xi: f64) -> (f64, f64) {
    use crate::forces::lubrication::{default_cutoff, LubricationModel};
    use crate::forces::{contacts, Body, Lubrication};
    let centres = [[-1.0 - xi / 2.0, 0.0, 0.0], [1.0 + xi / 2.0, 0.0, 0.0]];
    let radii = [1.0, 1.0];
    let surfaces: Vec<Surface> = (0..2)
        .map(|i| {
            let m = crate::scene::sphere_mesh(
                i,
                &centres,
                &radii,
                Domain::FreeSpace,
                level,
                crate::scene::Grading::Wall,
            );
            Surface::new(m, centres[i])
        })
        .collect();
    let model = LubricationModel {
        cutoff: default_cutoff(level),
        film: 1e-6,
    };
    let bodies: Vec<Body> = centres
        .iter()
        .map(|&centre| Body {
            centre,
            radius: 1.0,
            nodes: None,
        })
        .collect();
    let opts = MobilityOptions {
        deflate: false,
        ..Default::default()
    };
    let k = assemble_double_layer(&surfaces, Domain::FreeSpace, opts.near);
    let resistance = |lub: &Lubrication| {
        let sol = crate::mobility::solve_lubricated(
            &surfaces,
            &k,
            Domain::FreeSpace,
            FarField { shear_rate: 0.0 },
            &[[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]],
            &[[0.0; 3]; 2],
            lub,
            &opts,
        )
        .expect("a two-sphere solve converges");
        let v = sol.motions[0].velocity[0] - sol.motions[1].velocity[0];
        1.0 / (6.0 * PI * v)
    };
    (
        resistance(&Lubrication::default()),
        resistance(&Lubrication::new(&model, &contacts(&bodies, 1.0), &radii)),
    )
}
