//! Forces on the cells (seed IV-V), the first stage of a step: body forces (gravity and
//! buoyancy), colloidal repulsion, and lubrication between near-touching cells.
//!
//! Gravity and colloidal repulsion depend on positions only and enter the mobility problem as
//! known loads. Lubrication depends on the cells' velocities, so it enters the mobility problem
//! implicitly: its resistance is part of the operator GMRES solves (see
//! [`lubrication::Lubrication`] and [`crate::mobility::MobilityOperator`]), which keeps it stable
//! for any step (the resistance is symmetric positive semi-definite: it only dissipates).
//!
//! All quantities here are nondimensional (see [`crate::scene::Units`]).

pub mod colloidal;
pub mod gravity;
pub mod lubrication;

use crate::geometry::vec3::{add, dist, dot, scale, sub, V3};
use crate::scene::{ForcesSpec, Scene, Units};

pub use lubrication::Lubrication;

/// The force model of a scene, nondimensional.
#[derive(Clone, Debug, PartialEq)]
pub struct ForceModel {
    /// `(F0, tau)` of the colloidal repulsion, if on.
    pub colloidal: Option<colloidal::Repulsion>,
    /// Lubrication cut-off and minimum film (gap over mean radius; absolute), if on.
    pub lubrication: Option<lubrication::LubricationModel>,
    /// Buoyant weight of each cell (force along -z), empty if gravity is off.
    pub weight: Vec<f64>,
}

impl ForceModel {
    /// No interaction or body forces (a scene without `[forces]`).
    pub fn none() -> ForceModel {
        ForceModel {
            colloidal: None,
            lubrication: None,
            weight: Vec::new(),
        }
    }

    pub fn of(scene: &Scene, units: Units) -> ForceModel {
        let Some(fs) = &scene.forces else {
            return ForceModel::none();
        };
        let l = units.length_um;
        let ForcesSpec {
            colloidal,
            colloidal_f0_pn,
            colloidal_length_nm,
            lubrication,
            lubrication_cutoff,
            film_thickness_nm,
            gravity_m_per_s2,
            fluid_density_kg_m3,
        } = fs.clone();
        let weight = if gravity_m_per_s2 > 0.0 {
            scene
                .cells
                .iter()
                .map(|c| {
                    gravity::buoyant_weight_pn(
                        c.radius_um,
                        c.density(),
                        fluid_density_kg_m3,
                        gravity_m_per_s2,
                    ) / units.force_pn()
                })
                .collect()
        } else {
            Vec::new()
        };
        ForceModel {
            colloidal: colloidal.then(|| colloidal::Repulsion {
                f0: colloidal_f0_pn / units.force_pn(),
                tau: l / (colloidal_length_nm * 1e-3),
            }),
            lubrication: lubrication.then(|| lubrication::LubricationModel {
                cutoff: lubrication_cutoff
                    .unwrap_or_else(|| lubrication::default_cutoff(scene.numerics.mesh_level)),
                film: film_thickness_nm * 1e-3 / l,
            }),
            weight,
        }
    }

    /// Whether any term is on.
    pub fn is_empty(&self) -> bool {
        self.colloidal.is_none() && self.lubrication.is_none() && self.weight.is_empty()
    }
}

/// Where a cell's surface is, for gaps: its centre, its radius, and (elastic cells) the
/// deformed surface nodes.
#[derive(Clone, Copy, Debug)]
pub struct Body<'a> {
    pub centre: V3,
    pub radius: f64,
    pub nodes: Option<&'a [V3]>,
}

impl Body<'_> {
    /// Gap to the wall `z = 0` (lowest surface point).
    pub fn wall_gap(&self) -> f64 {
        match self.nodes {
            None => self.centre[2] - self.radius,
            Some(n) => n.iter().map(|x| x[2]).fold(f64::INFINITY, f64::min),
        }
    }
    /// Distance from the centre to the surface along the unit direction `n` (the sphere's
    /// radius; for a deformed mesh the largest projection of its nodes on `n`).
    pub fn reach(&self, n: V3) -> f64 {
        match self.nodes {
            None => self.radius,
            Some(nodes) => nodes
                .iter()
                .map(|x| dot(sub(*x, self.centre), n))
                .fold(f64::NEG_INFINITY, f64::max),
        }
    }
}

/// A pair of cells and their surface gap along the line of centres.
#[derive(Clone, Copy, Debug)]
pub struct Contact {
    pub i: usize,
    pub j: usize,
    /// Unit vector from `i`'s centre to `j`'s.
    pub normal: V3,
    /// Surface separation along the line of centres.
    pub gap: f64,
    /// Centre-to-surface distances of `i` (along `normal`) and `j` (along `-normal`).
    pub arms: [f64; 2],
}

/// Pairs whose surfaces are closer than `range` (gap along the line of centres). Sphere bounds
/// prune first, so this is cheap for spread-out suspensions.
pub fn contacts(bodies: &[Body], range: f64) -> Vec<Contact> {
    let bound = |b: &Body| match b.nodes {
        None => b.radius,
        Some(n) => n.iter().map(|x| dist(*x, b.centre)).fold(0.0, f64::max),
    };
    let bounds: Vec<f64> = bodies.iter().map(bound).collect();
    let mut out = Vec::new();
    for i in 0..bodies.len() {
        for j in i + 1..bodies.len() {
            let d = dist(bodies[i].centre, bodies[j].centre);
            if d - bounds[i] - bounds[j] >= range || d == 0.0 {
                continue;
            }
            let n = scale(sub(bodies[j].centre, bodies[i].centre), 1.0 / d);
            let arms = [bodies[i].reach(n), bodies[j].reach(scale(n, -1.0))];
            let gap = d - arms[0] - arms[1];
            if gap < range {
                out.push(Contact {
                    i,
                    j,
                    normal: n,
                    gap,
                    arms,
                });
            }
        }
    }
    out
}

/// The position-dependent loads: buoyant weight and colloidal repulsion (wall and pairs), added
/// to `forces` (torques are unchanged: both act through the centre, as in seed sec. IV).
pub fn add_static_loads(model: &ForceModel, bodies: &[Body], wall: bool, forces: &mut [V3]) {
    for (c, w) in model.weight.iter().enumerate() {
        forces[c][2] -= w;
    }
    let Some(rep) = &model.colloidal else {
        return;
    };
    if wall {
        for (c, b) in bodies.iter().enumerate() {
            forces[c][2] += rep.force(b.wall_gap());
        }
    }
    for k in contacts(bodies, rep.range()) {
        let f = scale(k.normal, rep.force(k.gap));
        forces[k.i] = sub(forces[k.i], f);
        forces[k.j] = add(forces[k.j], f);
    }
}
