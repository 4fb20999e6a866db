//! Quadrature of a kernel over one QUAD9 element, refined adaptively near the target.
//!
//! The regular rule is 3x3 Gauss (the seed's). A kernel that decays like `1/r^2` is integrated
//! by it to about `(rho / d)^6` relative accuracy for an element of radius `rho` at distance
//! `d`, which is poor when another surface is close (a cell near the wall or near another
//! cell) and for the neighbours of the collocation point on the same cell. Such elements are
//! split into 4 parametric quarters recursively until every piece satisfies `d >= ratio * rho`
//! (or the depth limit is reached). With the wall, the image of the target `x* = (x1, x2, -x3)`
//! is a singular point of the image kernel too, so the distance is the smaller of the two.
//! The singular element itself is never integrated: singularity subtraction removes it (see
//! `mobility`).

use crate::geometry::mesh::{ElementGeometry, SurfacePoint};
use crate::geometry::vec3::{dist, mirror, V3};
use crate::geometry::{GaussRule, Mesh};
use crate::green::Domain;
use std::sync::OnceLock;

/// When and how far elements are refined near a target.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NearSingular {
    /// Refine while the target is closer than `ratio` element radii. 3 keeps the 3x3 rule's
    /// error near 1e-4 for a `1/r^2` kernel; larger is more accurate and costlier.
    pub ratio: f64,
    /// Maximum number of 4-way splits (a piece is at least `2^-max_depth` of the element).
    pub max_depth: u32,
}

impl Default for NearSingular {
    fn default() -> Self {
        NearSingular {
            ratio: 3.0,
            max_depth: 10,
        }
    }
}

type M3 = [[f64; 3]; 3];

fn gauss3() -> &'static GaussRule {
    static RULE: OnceLock<GaussRule> = OnceLock::new();
    RULE.get_or_init(|| GaussRule::square(3))
}

#[inline]
fn acc(a: &mut M3, b: &M3, w: f64) {
    for i in 0..3 {
        for j in 0..3 {
            a[i][j] += w * b[i][j];
        }
    }
}

#[inline]
fn target_distance(domain: Domain, x: V3, y: V3) -> f64 {
    let d = dist(x, y);
    match domain {
        Domain::FreeSpace => d,
        Domain::Wall => d.min(dist(mirror(x), y)),
    }
}

/// `int_e f(y, n(y)) dS(y)` for a 3x3-valued kernel `f`, with the regular 3x3 rule when the
/// target `x` is far and adaptive refinement when it is near (see the module docs).
pub fn integrate_element(
    mesh: &Mesh,
    e: usize,
    geom: &ElementGeometry,
    x: V3,
    domain: Domain,
    near: NearSingular,
    f: &impl Fn(V3, V3) -> M3,
) -> M3 {
    integrate_element_with(mesh, e, geom, x, domain, near, &|y, ny, _p, w| {
        Block(scale_m3(f(y, ny), w))
    })
    .0
}

/// `int_e image(y, n(y)) dS(y)` of a wall image kernel, refined by the distance from `y` to the
/// mirrored target `x* = (x1, x2, -x3)` alone (the image of `y` is as far from `x` as `y` is from
/// `x*`): the image part of a near correction whose free part is far, or the reverse.
pub fn integrate_image(
    mesh: &Mesh,
    e: usize,
    geom: &ElementGeometry,
    x: V3,
    near: NearSingular,
    image: &impl Fn(V3, V3) -> M3,
) -> M3 {
    integrate_element(mesh, e, geom, mirror(x), Domain::FreeSpace, near, image)
}

/// The general form of [`integrate_element`]: `f(y, n, (xi, eta), weight)` returns the weighted
/// contribution of one quadrature point (so shape functions can be applied), summed with `+=`.
pub fn integrate_element_with<T: Default + std::ops::AddAssign>(
    mesh: &Mesh,
    e: usize,
    geom: &ElementGeometry,
    x: V3,
    domain: Domain,
    near: NearSingular,
    f: &impl Fn(V3, V3, [f64; 2], f64) -> T,
) -> T {
    integrate_element_cached(mesh, e, geom, x, domain, near, None, f)
}

/// The pieces of one element's adaptive refinement down to a depth (the element, its
/// quarters, their quarters, ...), each evaluated at its first use and kept for the next
/// targets: within a cell most elements are refined for most of its collocation points, and
/// the surface evaluations ([`Mesh::eval`]) were the largest cost of its block.
/// [`integrate_element_cached`] with them gives bitwise the result without them.
pub struct Pieces<'a> {
    mesh: &'a Mesh,
    e: usize,
    depth: u32,
    /// By piece (breadth-first over the quadtree): its centre, and its 3x3 Gauss points.
    centres: Vec<OnceLock<V3>>,
    points: Vec<OnceLock<Box<[SurfacePoint; 9]>>>,
}

impl<'a> Pieces<'a> {
    /// Room for every piece of element `e` down to `depth` splits (none evaluated yet).
    pub fn new(mesh: &'a Mesh, e: usize, depth: u32) -> Pieces<'a> {
        let n = ((1usize << (2 * depth + 2)) - 1) / 3;
        Pieces {
            mesh,
            e,
            depth,
            centres: (0..n).map(|_| OnceLock::new()).collect(),
            points: (0..n).map(|_| OnceLock::new()).collect(),
        }
    }

    fn index(&self, depth: u32, ix: usize, iy: usize) -> Option<usize> {
        (depth <= self.depth).then(|| {
            let k = 1usize << depth;
            (k * k - 1) / 3 + iy * k + ix
        })
    }

    fn centre(&self, i: usize, c: [f64; 2]) -> V3 {
        *self.centres[i].get_or_init(|| self.mesh.eval(self.e, c[0], c[1]).x)
    }

    fn points(&self, i: usize, c: [f64; 2], s: f64) -> &[SurfacePoint; 9] {
        self.points[i].get_or_init(|| {
            let rule = gauss3();
            Box::new(std::array::from_fn(|q| {
                let p = rule.points[q];
                self.mesh.eval(self.e, c[0] + s * p[0], c[1] + s * p[1])
            }))
        })
    }
}

/// Whether the element (`geom`) is integrated at `x` with its plain 3x3 rule, unrefined:
/// `x` (or, on the wall, its mirror) is at least `near.ratio` element radii from its centre.
pub fn is_regular(domain: Domain, x: V3, geom: &ElementGeometry, near: NearSingular) -> bool {
    target_distance(domain, x, geom.centre) >= near.ratio * geom.radius
}

/// [`integrate_element_with`] reading the surface from `pieces` of element `e` where they go
/// deep enough (see [`Pieces`]).
#[allow(clippy::too_many_arguments)]
pub fn integrate_element_cached<T: Default + std::ops::AddAssign>(
    mesh: &Mesh,
    e: usize,
    geom: &ElementGeometry,
    x: V3,
    domain: Domain,
    near: NearSingular,
    pieces: Option<&Pieces<'_>>,
    f: &impl Fn(V3, V3, [f64; 2], f64) -> T,
) -> T {
    let mut out = T::default();
    if is_regular(domain, x, geom, near) {
        let rule = gauss3();
        for q in 0..9 {
            out += f(
                geom.points[q],
                geom.normals[q],
                rule.points[q],
                geom.weights[q],
            );
        }
        return out;
    }
    let at = Refinement {
        mesh,
        e,
        radius: geom.radius,
        x,
        domain,
        near,
        pieces,
    };
    refine(&at, [0.0, 0.0], 1.0, (0, 0, 0), f, &mut out);
    out
}

/// What stays fixed through one element's refinement.
struct Refinement<'a> {
    mesh: &'a Mesh,
    e: usize,
    radius: f64,
    x: V3,
    domain: Domain,
    near: NearSingular,
    pieces: Option<&'a Pieces<'a>>,
}

/// The piece of centre `c`, half-width `s`, at `(depth, ix, iy)` in the quadtree.
fn refine<T: std::ops::AddAssign>(
    at: &Refinement<'_>,
    c: [f64; 2],
    s: f64,
    (depth, ix, iy): (u32, usize, usize),
    f: &impl Fn(V3, V3, [f64; 2], f64) -> T,
    out: &mut T,
) {
    let cached = at
        .pieces
        .and_then(|p| p.index(depth, ix, iy).map(|i| (p, i)));
    let centre = match cached {
        Some((p, i)) => p.centre(i, c),
        None => at.mesh.eval(at.e, c[0], c[1]).x,
    };
    if depth >= at.near.max_depth
        || target_distance(at.domain, at.x, centre) >= at.near.ratio * at.radius * s
    {
        let rule = gauss3();
        let kept = cached.map(|(p, i)| p.points(i, c, s));
        for (k, (p, w)) in rule.points.iter().zip(&rule.weights).enumerate() {
            let q = [c[0] + s * p[0], c[1] + s * p[1]];
            let sp = match kept {
                Some(pts) => pts[k],
                None => at.mesh.eval(at.e, q[0], q[1]),
            };
            *out += f(sp.x, sp.normal, q, w * s * s * sp.jacobian);
        }
        return;
    }
    let h = 0.5 * s;
    for (i, (dx, dy)) in [(-h, -h), (h, -h), (-h, h), (h, h)].into_iter().enumerate() {
        refine(
            at,
            [c[0] + dx, c[1] + dy],
            h,
            (depth + 1, 2 * ix + (i & 1), 2 * iy + (i >> 1)),
            f,
            out,
        );
    }
}

/// `int_e f(y, n(y), xi, eta) dS(y)` over an element `e` that contains the target at the
/// parametric point `apex` (a node: each coordinate -1, 0 or 1), for kernels with a weak (`1/r`)
/// singularity there: the reference square is split into the triangles (apex, corner, next
/// corner) of non-zero area, and each is mapped from the unit square by the Duffy transform
/// `(u, v) -> apex + u (c1 - apex + v (c2 - c1))`, whose Jacobian (proportional to `u`) cancels
/// the `1/r`. `n x n` Gauss points per triangle. `f` gets the parametric point too, so that
/// shape functions can be applied.
pub fn integrate_singular_at<T: Default + std::ops::AddAssign>(
    mesh: &Mesh,
    e: usize,
    apex: [f64; 2],
    n: usize,
    f: &impl Fn(V3, V3, [f64; 2], f64) -> T,
) -> T {
    let (x, w) = crate::geometry::gauss_legendre(n);
    let corners = [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]];
    let mut out = T::default();
    for k in 0..4 {
        let (c1, c2) = (corners[k], corners[(k + 1) % 4]);
        let a = [c1[0] - apex[0], c1[1] - apex[1]];
        let b = [c2[0] - c1[0], c2[1] - c1[1]];
        let area2 = (a[0] * b[1] - a[1] * b[0]).abs();
        if area2 < 1e-12 {
            continue; // the apex lies on this edge
        }
        for (&ui, &wu) in x.iter().zip(&w) {
            let u = 0.5 * (ui + 1.0);
            for (&vi, &wv) in x.iter().zip(&w) {
                let v = 0.5 * (vi + 1.0);
                let p = [
                    apex[0] + u * (a[0] + v * b[0]),
                    apex[1] + u * (a[1] + v * b[1]),
                ];
                let sp = mesh.eval(e, p[0], p[1]);
                // d(xi, eta) / d(u, v) = u |a x b|; Gauss weights on [0, 1]^2 are w / 4.
                out += f(sp.x, sp.normal, p, u * area2 * 0.25 * wu * wv * sp.jacobian);
            }
        }
    }
    out
}

/// [`integrate_singular_at`] for a 3x3 kernel with the target at the element centre.
pub fn integrate_singular(mesh: &Mesh, e: usize, n: usize, f: &impl Fn(V3, V3) -> M3) -> M3 {
    integrate_singular_at(mesh, e, [0.0, 0.0], n, &|y, ny, _p, w| {
        Block(scale_m3(f(y, ny), w))
    })
    .0
}

#[derive(Default, Clone, Copy)]
struct Block(M3);
impl std::ops::AddAssign for Block {
    fn add_assign(&mut self, o: Block) {
        acc(&mut self.0, &o.0, 1.0);
    }
}

fn scale_m3(mut m: M3, w: f64) -> M3 {
    m.iter_mut().flatten().for_each(|v| *v *= w);
    m
}
