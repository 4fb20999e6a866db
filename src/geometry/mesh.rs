//! QUAD9 (9-node biquadratic Lagrange) surface meshes of cells.
//!
//! An element maps the reference square `(xi, eta) in [-1, 1]^2` to the surface by
//! `x(xi, eta) = sum_{a,b} l_a(xi) l_b(eta) X_{a + 3 b}`, with the 1D quadratic Lagrange basis
//! `l_0 = t (t - 1) / 2, l_1 = 1 - t^2, l_2 = t (t + 1) / 2` on the nodes `t = -1, 0, 1`. The
//! nodes are data (not a formula), so a deformed cell is the same mesh with displaced nodes.
//! Node 4 is the element centre, the collocation point of the piecewise-constant unknowns.

use super::quadrature::GaussRule;
use super::vec3::{add, cross, dot, norm, scale, sub, V3};
use std::collections::HashMap;

/// A point of an element: position, unit outward normal and area Jacobian `|x_xi x x_eta|`.
#[derive(Clone, Copy, Debug)]
pub struct SurfacePoint {
    pub x: V3,
    pub normal: V3,
    pub jacobian: f64,
}

/// Per-element data the boundary integrals need: collocation point and the 3x3 Gauss rule.
#[derive(Clone, Debug)]
pub struct ElementGeometry {
    /// Collocation point (element centre, node 4) and the normal there.
    pub centre: V3,
    pub normal: V3,
    /// Element area (sum of the Gauss weights).
    pub area: f64,
    /// Largest distance from the centre to a node: the element's size for near-field tests.
    pub radius: f64,
    pub points: [V3; 9],
    pub normals: [V3; 9],
    /// Area weights `w_a w_b J`.
    pub weights: [f64; 9],
}

/// A closed surface of QUAD9 elements with outward orientation.
#[derive(Clone, Debug)]
pub struct Mesh {
    pub nodes: Vec<V3>,
    /// Node indices of each element, `a + 3 b` for parametric node `(t_a, t_b)`.
    pub elements: Vec<[usize; 9]>,
}

/// The 9 biquadratic shape functions at `(xi, eta)`, node order `a + 3 b`.
#[inline]
pub fn shape_functions(xi: f64, eta: f64) -> [f64; 9] {
    let (la, _) = lagrange(xi);
    let (lb, _) = lagrange(eta);
    let mut n = [0.0; 9];
    for b in 0..3 {
        for a in 0..3 {
            n[a + 3 * b] = la[a] * lb[b];
        }
    }
    n
}

#[inline]
fn lagrange(t: f64) -> ([f64; 3], [f64; 3]) {
    (
        [0.5 * t * (t - 1.0), 1.0 - t * t, 0.5 * t * (t + 1.0)],
        [t - 0.5, -2.0 * t, t + 0.5],
    )
}

impl Mesh {
    /// Sphere of `radius` about `centre` from the equiangular cube-sphere map: each cube face
    /// split into `level x level` elements, `6 level^2` in all, every node on the sphere.
    /// Equiangular (`tan(pi u / 4)`) rather than gnomonic spacing keeps element sizes within
    /// a factor ~1.3 of each other.
    pub fn sphere(level: usize, radius: f64, centre: V3) -> Mesh {
        Mesh::sphere_graded(level, radius, centre, [0.0, 0.0, -1.0], 1.0)
    }

    /// Sphere mesh graded towards the direction `toward` (unit vector from the centre): a
    /// conformal (Moebius) map of the sphere onto itself, `tan(theta'/2) = s tan(theta/2)` with
    /// `theta` the angle from `toward`, shrinks elements near `toward` by `s` and grows those
    /// at the antipode by `1/s`, keeping their shape. `s = 1` is the uniform cube-sphere. A
    /// cell close to the wall needs small elements only where the gap is thin.
    pub fn sphere_graded(level: usize, radius: f64, centre: V3, toward: V3, s: f64) -> Mesh {
        assert!(level >= 1, "mesh level must be at least 1");
        assert!(s > 0.0 && s <= 1.0, "grading factor must be in (0, 1]");
        let d = scale(toward, 1.0 / norm(toward));
        let grade = |p: V3| -> V3 {
            if s == 1.0 {
                return p;
            }
            let c = dot(p, d).clamp(-1.0, 1.0);
            let perp = sub(p, scale(d, c));
            let pn = norm(perp);
            if pn < 1e-14 {
                return p;
            }
            let theta = c.acos();
            let t = 2.0 * (s * (0.5 * theta).tan()).atan();
            add(scale(d, t.cos()), scale(perp, t.sin() / pn))
        };
        let e = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let neg = |v: V3| scale(v, -1.0);
        // (face normal, t1, t2) with t1 x t2 = normal: outward orientation by construction.
        let faces = [
            (e[0], e[1], e[2]),
            (neg(e[0]), e[2], e[1]),
            (e[1], e[2], e[0]),
            (neg(e[1]), e[0], e[2]),
            (e[2], e[0], e[1]),
            (neg(e[2]), e[1], e[0]),
        ];
        let n = 2 * level + 1;
        let mut nodes = Vec::new();
        let mut index: HashMap<[i64; 3], usize> = HashMap::new();
        let mut elements = Vec::with_capacity(6 * level * level);
        for (fnorm, t1, t2) in faces {
            let mut grid = vec![0usize; n * n];
            for j in 0..n {
                for i in 0..n {
                    let u = -1.0 + i as f64 / level as f64;
                    let v = -1.0 + j as f64 / level as f64;
                    let c = |w: f64| (std::f64::consts::FRAC_PI_4 * w).tan();
                    let p = add(fnorm, add(scale(t1, c(u)), scale(t2, c(v))));
                    let unit = scale(p, 1.0 / norm(p));
                    let key = [0, 1, 2].map(|k| (unit[k] * 1e9).round() as i64);
                    let id = *index.entry(key).or_insert_with(|| {
                        nodes.push(add(centre, scale(grade(unit), radius)));
                        nodes.len() - 1
                    });
                    grid[i + n * j] = id;
                }
            }
            for ej in 0..level {
                for ei in 0..level {
                    let mut el = [0usize; 9];
                    for b in 0..3 {
                        for a in 0..3 {
                            el[a + 3 * b] = grid[(2 * ei + a) + n * (2 * ej + b)];
                        }
                    }
                    elements.push(el);
                }
            }
        }
        Mesh { nodes, elements }
    }

    pub fn n_elements(&self) -> usize {
        self.elements.len()
    }

    /// Position, normal and Jacobian of element `e` at `(xi, eta)`.
    pub fn eval(&self, e: usize, xi: f64, eta: f64) -> SurfacePoint {
        let (la, da) = lagrange(xi);
        let (lb, db) = lagrange(eta);
        let el = &self.elements[e];
        let mut x = [0.0; 3];
        let mut tx = [0.0; 3];
        let mut te = [0.0; 3];
        for b in 0..3 {
            for a in 0..3 {
                let p = self.nodes[el[a + 3 * b]];
                x = add(x, scale(p, la[a] * lb[b]));
                tx = add(tx, scale(p, da[a] * lb[b]));
                te = add(te, scale(p, la[a] * db[b]));
            }
        }
        let c = cross(tx, te);
        let jacobian = norm(c);
        SurfacePoint {
            x,
            normal: scale(c, 1.0 / jacobian),
            jacobian,
        }
    }

    /// Collocation point and 3x3 Gauss rule of every element.
    pub fn geometry(&self) -> Vec<ElementGeometry> {
        let rule = GaussRule::square(3);
        (0..self.n_elements())
            .map(|e| {
                let mut points = [[0.0; 3]; 9];
                let mut normals = [[0.0; 3]; 9];
                let mut weights = [0.0; 9];
                for (q, (&[xi, eta], &w)) in rule.points.iter().zip(&rule.weights).enumerate() {
                    let sp = self.eval(e, xi, eta);
                    points[q] = sp.x;
                    normals[q] = sp.normal;
                    weights[q] = w * sp.jacobian;
                }
                let c = self.eval(e, 0.0, 0.0);
                let radius = self.elements[e]
                    .iter()
                    .map(|&i| norm(sub(self.nodes[i], c.x)))
                    .fold(0.0, f64::max);
                ElementGeometry {
                    centre: c.x,
                    normal: c.normal,
                    area: weights.iter().sum(),
                    radius,
                    points,
                    normals,
                    weights,
                }
            })
            .collect()
    }

    /// Surface area with an `n x n` Gauss rule per element.
    pub fn area(&self, n: usize) -> f64 {
        self.integrate(n, |_| 1.0)
    }

    /// Enclosed volume `(1/3) int x . n dS` with an `n x n` Gauss rule per element.
    pub fn volume(&self, n: usize) -> f64 {
        self.integrate(n, |sp| dot(sp.x, sp.normal) / 3.0)
    }

    fn integrate(&self, n: usize, f: impl Fn(&SurfacePoint) -> f64) -> f64 {
        let rule = GaussRule::square(n);
        let mut s = 0.0;
        for e in 0..self.n_elements() {
            for (&[xi, eta], &w) in rule.points.iter().zip(&rule.weights) {
                let sp = self.eval(e, xi, eta);
                s += w * sp.jacobian * f(&sp);
            }
        }
        s
    }
}
