//! The interior problem (seed eq. 11-12): surface displacement of a linear elastic cell from its
//! surface load, by the completed Somigliana boundary integral equation.
//!
//! For a body with smooth boundary `S` (outward `n`), shear modulus `G`, Poisson ratio `nu`,
//! Betti's reciprocal theorem gives at a surface point (Brebbia & Dominguez 1992, ch. 5)
//!
//! ```text
//! u(x)/2 + PV int P(x, y) u(y) dS(y) = int U(x, y) t(y) dS(y)
//! ```
//!
//! with the Kelvinlet `U` and its traction `P` ([`crate::green::kelvinlet`]). `P` is strongly
//! singular (a Cauchy principal value): with piecewise-constant displacements the
//! collocation error is first order (5% at level 6 in tests, measured), so this problem uses
//! the isoparametric QUAD9 displacement (biquadratic, nodal unknowns, collocation at the nodes,
//! Brebbia & Dominguez 1992 ch. 5) while the traction stays piecewise constant per element, as
//! the fluid problems deliver it. Weakly singular integrals over the elements that contain the
//! collocation node use Duffy triangles from the node; the strongly singular diagonal block
//! comes from the rigid-body identity (`u = const` has no traction). We use the
//! free-space Kelvinlet, not the seed's half-space one: inside a bounded cell the image terms
//! are regular, and the free-space kernel gives the same displacement for the same traction
//! (DESIGN.md). Rigid displacements are the null space; the equation is completed with the
//! rigid projection `P` (lumped nodal weights) and, as for the mobility operator, the discrete
//! double layer is applied to `u - P u` so that rigid modes are exact: `[K (I - P) + P] u = S t`. The displacement is
//! reported without its rigid part (the cell's rigid motion is the mobility problem's), so
//! `u = (I - P) [K (I - P) + P]^-1 S t`. The load must be self-equilibrated (zero net force and
//! torque); callers remove the rest (see [`equilibrate`]).
//!
//! Small strain is posed on the undeformed sphere, so the traction-to-displacement map `Lambda`
//! depends only on the mesh level and `nu` on the unit sphere with `G = 1`; a cell of radius
//! `a` and modulus `G` has `u = (a / G) Lambda t`. It is computed once (dense LU with faer),
//! cached, and used in each cell's body frame.

use crate::bie::{
    integrate_element_with, integrate_singular_at, NearSingular, RigidModes, Surface,
};
use crate::geometry::mesh::shape_functions;
use crate::geometry::vec3::V3;
use crate::green::{kelvinlet, kelvinlet_traction, Domain};
use faer::linalg::solvers::Solve;
use faer::Mat;
use rayon::prelude::*;
use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

/// Gauss points per direction on each Duffy triangle of a singular element.
const SINGULAR_POINTS: usize = 8;

type M3 = [[f64; 3]; 3];

/// The traction-to-displacement map of the unit sphere (`G = 1`) at one mesh level and Poisson
/// ratio, in the body frame: element tractions (3 per element) to nodal displacements (3 per
/// mesh node), rigid part removed.
pub struct ElasticMap {
    pub level: usize,
    pub poisson_ratio: f64,
    /// The reference (undeformed, unit, uniform) sphere the map is posed on.
    pub reference: Surface,
    /// `(3 n_nodes) x (3 n_elements)`, row-major.
    map: Vec<f64>,
}

/// Integrals of one element for one collocation node: `int P N_a dS` per element node `a`, and
/// `int U dS` (piecewise-constant traction).
#[derive(Default, Clone, Copy)]
struct NodalBlocks {
    h: [M3; 9],
    g: M3,
}

impl std::ops::AddAssign for NodalBlocks {
    fn add_assign(&mut self, o: NodalBlocks) {
        for a in 0..9 {
            for i in 0..3 {
                for j in 0..3 {
                    self.h[a][i][j] += o.h[a][i][j];
                }
            }
        }
        for i in 0..3 {
            for j in 0..3 {
                self.g[i][j] += o.g[i][j];
            }
        }
    }
}

impl ElasticMap {
    /// Assemble and factor the map: dense in the nodes, `O(n_nodes^3)` (level 8: 4614 unknowns,
    /// a few seconds); [`ElasticMap::cached`] does it once per `(level, nu)`.
    pub fn assemble(level: usize, poisson_ratio: f64) -> ElasticMap {
        let nu = poisson_ratio;
        let surf = Surface::sphere(level, 1.0, [0.0; 3]);
        let mesh = &surf.mesh;
        let (nn, ne) = (mesh.nodes.len(), surf.len());
        let (n, m) = (3 * nn, 3 * ne);
        let near = NearSingular::default();
        let tnodes = [-1.0, 0.0, 1.0];
        let mut h = vec![0.0; n * n];
        let mut g = vec![0.0; n * m];
        h.par_chunks_mut(3 * n)
            .zip(g.par_chunks_mut(3 * m))
            .enumerate()
            .for_each(|(i, (hrow, grow))| {
                let x = mesh.nodes[i];
                let point = |y: V3, ny: V3, p: [f64; 2], w: f64| {
                    let pk = kelvinlet_traction(y, ny, x, nu);
                    let uk = kelvinlet(y, x, nu, 1.0);
                    let sf = shape_functions(p[0], p[1]);
                    let mut b = NodalBlocks::default();
                    for a in 0..9 {
                        for r in 0..3 {
                            for c in 0..3 {
                                b.h[a][r][c] = pk[r][c] * sf[a] * w;
                            }
                        }
                    }
                    for r in 0..3 {
                        for c in 0..3 {
                            b.g[r][c] = uk[r][c] * w;
                        }
                    }
                    b
                };
                for (e, geom) in surf.elements.iter().enumerate() {
                    let el = &mesh.elements[e];
                    let local = el.iter().position(|&k| k == i);
                    let blocks = match local {
                        Some(a) => integrate_singular_at(
                            mesh,
                            e,
                            [tnodes[a % 3], tnodes[a / 3]],
                            SINGULAR_POINTS,
                            &point,
                        ),
                        None => integrate_element_with(
                            mesh,
                            e,
                            geom,
                            x,
                            Domain::FreeSpace,
                            near,
                            &point,
                        ),
                    };
                    for (a, &k) in el.iter().enumerate() {
                        if k == i {
                            continue; // strongly singular: from the rigid-body identity below
                        }
                        for r in 0..3 {
                            for c in 0..3 {
                                hrow[r * n + 3 * k + c] += blocks.h[a][r][c];
                            }
                        }
                    }
                    for r in 0..3 {
                        for c in 0..3 {
                            grow[r * m + 3 * e + c] = blocks.g[r][c];
                        }
                    }
                }
                // u/2 + PV int P u: rigid translations have no traction, so the diagonal block is
                // minus the sum of the others.
                for r in 0..3 {
                    for c in 0..3 {
                        let s: f64 = (0..nn)
                            .filter(|&k| k != i)
                            .map(|k| hrow[r * n + 3 * k + c])
                            .sum();
                        hrow[r * n + 3 * i + c] = -s;
                    }
                }
            });
        // Lumped nodal weights int N_a dS for the rigid projection.
        let mut w = vec![0.0; nn];
        let rule = crate::geometry::GaussRule::square(3);
        for (e, el) in mesh.elements.iter().enumerate() {
            for (p, &wq) in rule.points.iter().zip(&rule.weights) {
                let sf = shape_functions(p[0], p[1]);
                let jac = mesh.eval(e, p[0], p[1]).jacobian;
                for a in 0..9 {
                    w[el[a]] += wq * jac * sf[a];
                }
            }
        }
        // Rigid projection of nodal fields in the lumped-area inner product, in its rank-6 form
        // `P = F L`: `F` (n x 6) the fields of unit rigid motions, `L` (6 x n) the fit of each
        // unit nodal value. Applying it as such keeps the map's cost at one LU: the dense
        // products `H (I - P)` and `(I - P) X` were 2 n^3 and 2 n^2 m flops (level 8: the map
        // took 11.3 s with them, 5.7 s without, on 2026-12-17's machine).
        let rigid = RigidModes::new(mesh.nodes.clone(), w).expect("rigid modes of the unit sphere");
        let unit_motion = |a: usize| {
            let mut v = [[0.0; 3]; 2];
            v[a / 3][a % 3] = 1.0;
            v
        };
        let fields: Vec<Vec<f64>> = (0..6)
            .map(|a| {
                let [u, w] = unit_motion(a);
                rigid.field(u, w)
            })
            .collect();
        let fm = Mat::<f64>::from_fn(n, 6, |i, a| fields[a][i]);
        let mut lm = Mat::<f64>::zeros(6, n);
        let mut unit = vec![0.0; n];
        for j in 0..n {
            unit[j] = 1.0;
            let (u, w) = rigid.fit(&unit);
            for a in 0..6 {
                lm[(a, j)] = if a < 3 { u[a] } else { w[a - 3] };
            }
            unit[j] = 0.0;
        }
        let hm = Mat::<f64>::from_fn(n, n, |i, j| h[i * n + j]);
        let gm = Mat::<f64>::from_fn(n, m, |i, j| g[i * m + j]);
        // A = H (I - P) + P = H + (F - H F) L.
        let a = &hm + (&fm - &hm * &fm) * &lm;
        let x = a.partial_piv_lu().solve(&gm);
        // (I - P) X.
        let lam = &x - &fm * (&lm * &x);
        let mut map = vec![0.0; n * m];
        for i in 0..n {
            for j in 0..m {
                map[i * m + j] = lam[(i, j)];
            }
        }
        ElasticMap {
            level,
            poisson_ratio,
            reference: surf,
            map,
        }
    }

    /// The map for `(level, poisson_ratio)`, assembled on first use and shared afterwards.
    pub fn cached(level: usize, poisson_ratio: f64) -> Arc<ElasticMap> {
        type Cache = Mutex<HashMap<(usize, u64), Arc<ElasticMap>>>;
        static CACHE: OnceLock<Cache> = OnceLock::new();
        let key = (level, poisson_ratio.to_bits());
        let cache = CACHE.get_or_init(Default::default);
        if let Some(m) = cache.lock().expect("elastic map cache").get(&key) {
            return m.clone();
        }
        // Assemble outside the lock: another thread may do the same work, never wrong work.
        let m = Arc::new(ElasticMap::assemble(level, poisson_ratio));
        cache
            .lock()
            .expect("elastic map cache")
            .entry(key)
            .or_insert(m)
            .clone()
    }

    /// Nodal displacement (unit sphere, `G = 1`, body frame) of an equilibrated element
    /// traction: 3 values per mesh node, without rigid part.
    pub fn nodal_displacement(&self, traction: &[f64]) -> Vec<f64> {
        let m = traction.len();
        assert_eq!(m, 3 * self.reference.len(), "one traction per element");
        // Fixed-order row dot products: bitwise independent of the thread count.
        let mut u = vec![0.0; self.map.len() / m];
        u.par_iter_mut()
            .zip(self.map.par_chunks(m))
            .for_each(|(ui, row)| *ui = crate::bie::operator::dot(row, traction));
        u
    }

    /// Displacement at the element centres (node 4 of each element).
    pub fn displacement(&self, traction: &[f64]) -> Vec<f64> {
        let u = self.nodal_displacement(traction);
        self.reference
            .mesh
            .elements
            .iter()
            .flat_map(|el| [u[3 * el[4]], u[3 * el[4] + 1], u[3 * el[4] + 2]])
            .collect()
    }
}

/// Remove a load's net force and torque by subtracting the rigid-mode field with the same
/// moments (as if the unbalanced part were carried by a uniform body force and its moment):
/// the interior problem needs a self-equilibrated load.
pub fn equilibrate(surface: &Surface, load: &mut [f64]) {
    let (f, t) = surface.moments(load);
    let (u, w) = surface.rigid_from_moments(f, t);
    for (l, v) in load.iter_mut().zip(surface.rigid_field(u, w)) {
        *l -= v;
    }
}

/// Largest engineering strain `|l / l0 - 1|` over the edges between neighbouring nodes of the
/// QUAD9 elements (rows and columns of each element's 3x3 nodes) of a cell of `radius` whose
/// reference nodes (unit sphere) are displaced by `displacement` (3 per node, any frame the
/// nodes share); and the element where it is. A rigid rotation has strain 0.
pub fn max_strain(
    reference: &crate::geometry::Mesh,
    radius: f64,
    displacement: &[f64],
) -> (f64, usize) {
    let node = |k: usize| -> V3 {
        let x = reference.nodes[k];
        std::array::from_fn(|i| radius * x[i] + displacement[3 * k + i])
    };
    let len = |a: V3, b: V3| crate::geometry::vec3::dist(a, b);
    let mut worst = (0.0, 0);
    for (e, el) in reference.elements.iter().enumerate() {
        for i in 0..3 {
            for j in 0..2 {
                for (p, q) in [
                    (el[j + 3 * i], el[j + 1 + 3 * i]),
                    (el[i + 3 * j], el[i + 3 * (j + 1)]),
                ] {
                    let l0 = radius * len(reference.nodes[p], reference.nodes[q]);
                    let strain = (len(node(p), node(q)) / l0 - 1.0).abs();
                    if strain > worst.0 {
                        worst = (strain, e);
                    }
                }
            }
        }
    }
    worst
}
