//! Adhesion (seed V-VI): receptor-ligand bonds between the cells' microvillus tips and the
//! wall, their Monte Carlo kinetics, and the Hertz contact that decides which receptors reach
//! the ligands. The adhesion stage of a step reads the cells' poses and returns loads; it
//! knows nothing of the hydrodynamics (see [`crate::rolling`] for the time loop that couples
//! them).
//!
//! ## Geometry (nondimensional, lengths in cell radii)
//!
//! - Receptors sit at microvillus tips, at `R = a + e_s` from the cell centre, in directions
//!   drawn uniformly on the reference sphere at the scene's density, fixed in the body frame.
//! - The wall's asperities reach `z = e_w`; microvillus tips cannot go below them (the
//!   contact, [`contact`]). A cell touching the wall therefore has its body `e_s + e_w` above
//!   it: 225 nm with the seed's roughnesses, 0.045 radii.
//! - Ligand binding sites are at height `z_L` (default `e_w - lambda`), so a tip resting on the
//!   asperities holds a bond at its rest length `lambda`: the contact patch is where receptors
//!   can bind. The seed gives no ligand height; this choice is what makes its statement that
//!   the contact area "modulates the number of receptors available" hold.
//! - An elastic cell pressed by a normal force `F` flattens over the Hertz disc of radius
//!   `a_s(F)`: tips inside it rest on the asperities and tips outside follow Hertz's gap
//!   profile ([`contact::Hertz::gap`]). A rigid cell touches at a point.
//!
//! ## Bonds
//!
//! A bond is a Hookean spring (constant `sigma`, rest length `lambda`) from its receptor's tip
//! to its ligand anchor; it pulls (or, compressed, pushes) the tip with `f = -sigma (L - lambda)
//! e`. With ligand in excess (the default, Hammer & Apte 1992) a free receptor binds the ligand
//! directly below its tip; with a finite list of sites, the nearest free site, and each site
//! holds one bond. In a step `dt` a bond breaks with probability `1 - exp(-k_r dt)` and a free
//! receptor within reach binds with `1 - exp(-k_f dt)` ([`kinetics`]), each cell drawing from
//! its own random stream.

pub mod contact;
pub mod kinetics;

use crate::geometry::vec3::{add, cross, dot, norm, scale, sub, V3};
use contact::Hertz;
use kinetics::{probability, Kinetics};
use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

/// Where the wall's ligands are.
#[derive(Clone, Debug, PartialEq)]
pub enum Ligands {
    /// Ligand in excess: every receptor finds one directly below its tip.
    Excess,
    /// A finite list of binding sites `(x, y)` at height `z_L`, one bond each.
    Sites(Vec<[f64; 2]>),
}

/// The adhesion model of a scene (nondimensional: lengths in radii, time `1/shear_rate`,
/// force `mu shear_rate a^2`).
#[derive(Clone, Debug, PartialEq)]
pub struct AdhesionModel {
    pub kinetics: Kinetics,
    /// Bond rest length `lambda`.
    pub rest_length: f64,
    /// Cell roughness `e_s` (microvillus length).
    pub cell_roughness: f64,
    /// Wall roughness `e_w` (asperity height).
    pub wall_roughness: f64,
    /// Height of the ligand binding sites `z_L`.
    pub ligand_height: f64,
    /// Receptors per unit area of the reference sphere.
    pub receptor_density: f64,
    /// Formation is tried only for bonds that would start within this of their rest length.
    pub reactive_distance: f64,
    pub ligands: Ligands,
}

/// One bond: its receptor, its ligand anchor (world frame) and, with finite ligands, its site.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Bond {
    pub receptor: usize,
    pub anchor: V3,
    pub site: Option<usize>,
}

/// A cell's receptors (body-frame unit directions) and contact law: fixed for a run.
#[derive(Clone, Debug)]
pub struct CellReceptors {
    pub directions: Vec<V3>,
    pub hertz: Hertz,
}

/// A cell's evolving adhesion state.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CellBonds {
    pub bonds: Vec<Bond>,
    /// Whether each receptor is bonded.
    pub bonded: Vec<bool>,
    pub rng: Xoshiro256PlusPlus,
    /// Hertz contact radius `a_s` of the current contact (0 for rigid cells).
    pub contact_radius: f64,
    /// Receptors near the bottom at the last [`AdhesionModel::refresh_nearby`] (a cache: the
    /// per-step loops visit these instead of every receptor while it is valid).
    pub nearby: Option<Nearby>,
}

/// The receptors within `angle` of the body-frame direction `down`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Nearby {
    pub down: V3,
    pub angle: f64,
    pub list: Vec<usize>,
}

impl Nearby {
    /// Whether the cached cone still holds every receptor within `angle` of `down`.
    fn covers(&self, down: V3, angle: f64) -> bool {
        dot(self.down, down).clamp(-1.0, 1.0).acos() + angle <= self.angle
    }
}

/// The world's downward direction in the cell's body frame: it picks the receptors near the
/// bottom.
fn body_down(pose: &Pose) -> V3 {
    let d = pose.orientation.inverse() * Vector3::new(0.0, 0.0, -1.0);
    [d[0], d[1], d[2]]
}

/// A cell's pose, as adhesion sees it.
#[derive(Clone, Copy, Debug)]
pub struct Pose {
    pub centre: V3,
    pub orientation: UnitQuaternion<f64>,
}

/// Bond loads on a cell about its centre, and their derivative with respect to the cell's
/// rigid motion `(dx, dtheta)`: `d(F, T) = J (dx, dtheta)`, for the linearly implicit step.
#[derive(Clone, Debug, Default)]
pub struct BondLoads {
    pub force: V3,
    pub torque: V3,
    pub jacobian: [[f64; 6]; 6],
}

/// Independent random streams of a run: `2 c` is cell `c`'s receptor placement and `2 c + 1`
/// its Monte Carlo, each `jump()`s (2^128 draws) apart from the scene seed's stream.
pub fn stream(seed: u64, index: usize) -> Xoshiro256PlusPlus {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    for _ in 0..index {
        rng.jump();
    }
    rng
}

impl AdhesionModel {
    /// The nondimensional model of a scene's `[adhesion]` table.
    pub fn of(spec: &crate::scene::AdhesionSpec, units: crate::scene::Units) -> AdhesionModel {
        let nm = 1e-3 / units.length_um;
        let force = units.force_pn();
        let rate = units.time_s;
        // kB T in pN nm, then in force x length units.
        let kt = 1.380649e-2 * spec.temperature_k / (force * 1e3 * units.length_um);
        let sigma = spec.spring_constant_pn_per_nm * 1e3 * units.length_um / force;
        let law = match spec.rate_law {
            crate::scene::RateLawChoice::Bell => kinetics::RateLaw::Bell,
            crate::scene::RateLawChoice::Dembo => kinetics::RateLaw::Dembo {
                sigma_ts: spec
                    .transition_spring_constant_pn_per_nm
                    .map(|s| s * 1e3 * units.length_um / force)
                    .unwrap_or(0.5 * sigma),
            },
        };
        let kinetics = Kinetics {
            law,
            k_r0: spec.k_r0_per_s * rate,
            k_f0: spec.k_f0() * rate,
            r0: spec.r0_nm * nm,
            sigma,
            kt,
        };
        AdhesionModel {
            kinetics,
            rest_length: spec.equilibrium_length_nm * nm,
            cell_roughness: spec.cell_roughness_nm * nm,
            wall_roughness: spec.wall_roughness_nm * nm,
            ligand_height: spec.ligand_height() * nm,
            receptor_density: spec.receptor_density_per_um2 * units.length_um.powi(2),
            reactive_distance: spec
                .reactive_distance_nm
                .map(|d| d * nm)
                .unwrap_or_else(|| kinetics.reach()),
            ligands: match &spec.ligand_sites_um {
                None => Ligands::Excess,
                Some(s) => Ligands::Sites(
                    s.iter()
                        .map(|p| [p[0] / units.length_um, p[1] / units.length_um])
                        .collect(),
                ),
            },
        }
    }

    /// Body gap of a cell whose microvillus tips rest on the asperities, `e_s + e_w`.
    pub fn contact_gap(&self) -> f64 {
        self.cell_roughness + self.wall_roughness
    }

    /// Receptor directions of a cell of `radius`, uniform on its reference sphere: the expected
    /// count `density 4 pi radius^2`, rounded (the Poisson fluctuation between cells is not
    /// what a scene studies).
    pub fn place_receptors(&self, radius: f64, rng: &mut Xoshiro256PlusPlus) -> Vec<V3> {
        let n = (self.receptor_density * 4.0 * std::f64::consts::PI * radius * radius).round();
        (0..n as usize)
            .map(|_| {
                let z: f64 = rng.random_range(-1.0..=1.0);
                let phi: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                let s = (1.0 - z * z).max(0.0).sqrt();
                [s * phi.cos(), s * phi.sin(), z]
            })
            .collect()
    }

    /// World position of a receptor tip: on the tip sphere `R = a + e_s`, or where an elastic
    /// cell is pressed flat, on Hertz's deformed surface above the asperities.
    pub fn tip(&self, pose: &Pose, hertz: &Hertz, a_s: f64, direction: V3) -> V3 {
        let n = pose.orientation * Vector3::from(direction);
        let r = hertz.radius;
        let mut p = [
            pose.centre[0] + r * n[0],
            pose.centre[1] + r * n[1],
            pose.centre[2] + r * n[2],
        ];
        if a_s > 0.0 && n[2] < 0.0 {
            let lateral = r * (n[0] * n[0] + n[1] * n[1]).sqrt();
            p[2] = p[2].max(self.wall_roughness + hertz.gap(lateral, a_s));
        }
        p
    }

    /// Lowest point of the tip sphere above the asperities, `z_c - R - e_w` (negative: the
    /// undeformed sphere overlaps them by the Hertz indentation).
    pub fn clearance(&self, pose: &Pose, hertz: &Hertz) -> f64 {
        pose.centre[2] - hertz.radius - self.wall_roughness
    }

    /// Largest angle from the cell's lowest point at which a tip can be within reach of a
    /// ligand: none (`None`) when even the lowest tip is out of reach.
    fn reach_angle(&self, pose: &Pose, hertz: &Hertz, a_s: f64) -> Option<f64> {
        let top = self.ligand_height + self.rest_length + self.reactive_distance;
        let low = pose.centre[2] - hertz.radius;
        let flat = self.wall_roughness.max(low);
        if flat > top {
            return None;
        }
        let h = (top - low).max(0.0) / hertz.radius;
        let base = (1.0 - h).clamp(-1.0, 1.0).acos();
        if a_s <= 0.0 {
            return Some(base);
        }
        // Flattened: the lateral radius at which Hertz's gap above the asperities reaches the
        // top of the reactive layer (the gap grows monotonically outside the disc).
        let window = top - self.wall_roughness;
        let (mut lo, mut hi) = (
            a_s,
            a_s + (2.0 * hertz.radius * window.max(0.0)).sqrt() + 1e-12,
        );
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if hertz.gap(mid, a_s) < window {
                lo = mid
            } else {
                hi = mid
            }
        }
        let lateral = (hi / hertz.radius).min(1.0).asin();
        // 1% margin: the tip's lateral radius is that of the undeformed sphere.
        Some((1.01 * lateral).max(base).min(std::f64::consts::PI))
    }

    /// The receptors that may be within reach at this pose (every one with no valid cache),
    /// and the cosine of the reach angle: `None` when the cell is out of reach.
    fn near_bottom<'a>(
        &self,
        pose: &Pose,
        cell: &CellReceptors,
        a_s: f64,
        nearby: &'a Option<Nearby>,
    ) -> Option<(std::borrow::Cow<'a, [usize]>, f64, V3)> {
        let angle = self.reach_angle(pose, &cell.hertz, a_s)?;
        let down = body_down(pose);
        let list = match nearby {
            Some(n) if n.covers(down, angle) => std::borrow::Cow::Borrowed(n.list.as_slice()),
            _ => std::borrow::Cow::Owned((0..cell.directions.len()).collect()),
        };
        Some((list, angle.cos(), down))
    }

    /// Cache the receptors within the reach angle plus a margin of the cell's bottom, so the
    /// per-step loops do not visit all of them while the cell turns by less than the margin.
    pub fn refresh_nearby(&self, pose: &Pose, cell: &CellReceptors, bonds: &mut CellBonds) {
        let Some(angle) = self.reach_angle(pose, &cell.hertz, bonds.contact_radius) else {
            return;
        };
        let down = body_down(pose);
        if bonds.nearby.as_ref().is_some_and(|n| n.covers(down, angle)) {
            return;
        }
        let cone = (2.0 * angle).max(angle + 0.05).min(std::f64::consts::PI);
        let c = cone.cos();
        bonds.nearby = Some(Nearby {
            down,
            angle: cone,
            list: (0..cell.directions.len())
                .filter(|&i| dot(cell.directions[i], down) >= c)
                .collect(),
        });
    }

    /// Bond length deviation `L - lambda` and unit direction from anchor to tip.
    fn stretch(&self, tip: V3, anchor: V3) -> (f64, V3) {
        let d = sub(tip, anchor);
        let l = norm(d).max(1e-300);
        (l - self.rest_length, scale(d, 1.0 / l))
    }

    /// The anchor a free receptor at `tip` would bind, if one is within reach: the ligand
    /// below it (excess) or the nearest free site.
    fn candidate(&self, tip: V3, taken: &[bool]) -> Option<(V3, Option<usize>)> {
        match &self.ligands {
            Ligands::Excess => Some(([tip[0], tip[1], self.ligand_height], None)),
            Ligands::Sites(sites) => {
                let mut best: Option<(f64, usize)> = None;
                for (k, s) in sites.iter().enumerate() {
                    if taken[k] {
                        continue;
                    }
                    let d2 = (s[0] - tip[0]).powi(2) + (s[1] - tip[1]).powi(2);
                    if best.is_none_or(|b| d2 < b.0) {
                        best = Some((d2, k));
                    }
                }
                best.map(|(_, k)| ([sites[k][0], sites[k][1], self.ligand_height], Some(k)))
            }
        }
    }

    /// A bond's tip and the force it exerts on the cell there,
    /// `f = -sigma (L - lambda) e` (`e` from anchor to tip).
    pub fn bond_force(&self, pose: &Pose, cell: &CellReceptors, a_s: f64, b: &Bond) -> (V3, V3) {
        let tip = self.tip(pose, &cell.hertz, a_s, cell.directions[b.receptor]);
        let (delta, e) = self.stretch(tip, b.anchor);
        (tip, scale(e, -self.kinetics.sigma * delta))
    }

    /// Bond loads on one cell and their Jacobian.
    pub fn loads(&self, pose: &Pose, cell: &CellReceptors, bonds: &CellBonds) -> BondLoads {
        let mut out = BondLoads::default();
        let sigma = self.kinetics.sigma;
        for b in &bonds.bonds {
            let tip = self.tip(
                pose,
                &cell.hertz,
                bonds.contact_radius,
                cell.directions[b.receptor],
            );
            let (delta, e) = self.stretch(tip, b.anchor);
            let l = delta + self.rest_length;
            let f = scale(e, -sigma * delta);
            let arm = sub(tip, pose.centre);
            out.force = add(out.force, f);
            out.torque = add(out.torque, cross(arm, f));
            // df = K dx_tip with K = -sigma [ (1 - lambda/L)(I - e e^T) + e e^T ];
            // dx_tip = dx - [arm]x dtheta; dT = [arm]x df + [f]x [arm]x dtheta.
            let mut k = [[0.0; 3]; 3];
            let t = 1.0 - self.rest_length / l;
            for i in 0..3 {
                for j in 0..3 {
                    let id = if i == j { 1.0 } else { 0.0 };
                    k[i][j] = -sigma * (t * (id - e[i] * e[j]) + e[i] * e[j]);
                }
            }
            let ax = skew(arm);
            let fx = skew(f);
            let k_ax = mul3(&k, &ax);
            let ax_k = mul3(&ax, &k);
            let ax_k_ax = mul3(&ax, &k_ax);
            let fx_ax = mul3(&fx, &ax);
            for i in 0..3 {
                for j in 0..3 {
                    out.jacobian[i][j] += k[i][j];
                    out.jacobian[i][3 + j] -= k_ax[i][j];
                    out.jacobian[3 + i][j] += ax_k[i][j];
                    out.jacobian[3 + i][3 + j] += fx_ax[i][j] - ax_k_ax[i][j];
                }
            }
        }
        out
    }

    /// One Monte Carlo step of length `dt` at the cell's current pose: bonds break, then free
    /// receptors within reach bind (`taken`: the finite sites already bonded, by any cell).
    /// Returns (formed, broken).
    pub fn react(
        &self,
        pose: &Pose,
        cell: &CellReceptors,
        bonds: &mut CellBonds,
        taken: &mut [bool],
        dt: f64,
    ) -> (usize, usize) {
        let a_s = bonds.contact_radius;
        let kin = &self.kinetics;
        let mut broken = 0;
        let mut kept = Vec::with_capacity(bonds.bonds.len());
        for b in std::mem::take(&mut bonds.bonds) {
            let tip = self.tip(pose, &cell.hertz, a_s, cell.directions[b.receptor]);
            let (delta, _) = self.stretch(tip, b.anchor);
            if bonds.rng.random::<f64>() < probability(kin.k_r(delta), dt) {
                bonds.bonded[b.receptor] = false;
                if let Some(s) = b.site {
                    taken[s] = false;
                }
                broken += 1;
            } else {
                kept.push(b);
            }
        }
        bonds.bonds = kept;
        let Some((near, cos_max, down)) = self.near_bottom(pose, cell, a_s, &bonds.nearby) else {
            return (0, broken);
        };
        let mut formed = 0;
        for &i in near.iter() {
            let d = &cell.directions[i];
            if bonds.bonded[i] || dot(*d, down) < cos_max {
                continue;
            }
            let tip = self.tip(pose, &cell.hertz, a_s, *d);
            let Some((anchor, site)) = self.candidate(tip, taken) else {
                continue;
            };
            let (delta, _) = self.stretch(tip, anchor);
            if delta.abs() > self.reactive_distance {
                continue;
            }
            if bonds.rng.random::<f64>() < probability(kin.k_f(delta), dt) {
                bonds.bonded[i] = true;
                if let Some(s) = site {
                    taken[s] = true;
                }
                bonds.bonds.push(Bond {
                    receptor: i,
                    anchor,
                    site,
                });
                formed += 1;
            }
        }
        (formed, broken)
    }

    /// Largest step that resolves the kinetics at the cell's velocity `(u, w)`: no free
    /// receptor near the binding window crosses more than a fifth of its width, no bond's
    /// force changes its off-rate by more than 10%, and no rate times `dt` exceeds 0.1.
    pub fn step_limit(
        &self,
        pose: &Pose,
        cell: &CellReceptors,
        bonds: &CellBonds,
        u: V3,
        w: V3,
    ) -> f64 {
        let kin = &self.kinetics;
        let a_s = bonds.contact_radius;
        let window = kin.window();
        let mut dt = f64::INFINITY;
        let speed = |tip: V3, e: V3| -> f64 {
            let v = add(u, cross(w, sub(tip, pose.centre)));
            dot(v, e).abs().max(1e-300)
        };
        for b in &bonds.bonds {
            let tip = self.tip(pose, &cell.hertz, a_s, cell.directions[b.receptor]);
            let (delta, e) = self.stretch(tip, b.anchor);
            let rate = speed(tip, e);
            let sensitivity = match kin.law {
                kinetics::RateLaw::Bell => kin.r0 * kin.sigma / kin.kt,
                kinetics::RateLaw::Dembo { sigma_ts } => {
                    (sigma_ts * delta.abs() / kin.kt).abs().max(1e-300)
                }
            };
            dt = dt.min(0.1 / (sensitivity * rate)).min(0.1 / kin.k_r(delta));
        }
        if let Some((near, cos_max, down)) = self.near_bottom(pose, cell, a_s, &bonds.nearby) {
            dt = dt.min(0.1 / kin.k_f0.max(kin.k_f(kin.r0)));
            let none = vec![false; self.site_count()];
            for &i in near.iter() {
                let d = &cell.directions[i];
                if bonds.bonded[i] || dot(*d, down) < cos_max {
                    continue;
                }
                let tip = self.tip(pose, &cell.hertz, a_s, *d);
                if let Some((anchor, _)) = self.candidate(tip, &none) {
                    let (delta, e) = self.stretch(tip, anchor);
                    let room = (delta.abs() - 3.0 * window).max(0.2 * window);
                    dt = dt.min(room / speed(tip, e));
                }
            }
        } else {
            // Out of reach: do not step past the edge of the reactive layer.
            let top = self.ligand_height + self.rest_length + self.reactive_distance;
            let low = pose.centre[2] - cell.hertz.radius;
            if u[2] < 0.0 {
                dt = dt.min(((low - top).max(0.0) + 0.2 * window) / -u[2]);
            }
        }
        dt
    }

    fn site_count(&self) -> usize {
        match &self.ligands {
            Ligands::Excess => 0,
            Ligands::Sites(s) => s.len(),
        }
    }

    /// A fresh adhesion state for a cell: no bonds.
    pub fn unbonded(&self, cell: &CellReceptors, rng: Xoshiro256PlusPlus) -> CellBonds {
        CellBonds {
            bonds: Vec::new(),
            bonded: vec![false; cell.directions.len()],
            rng,
            contact_radius: 0.0,
            nearby: None,
        }
    }

    /// Number of finite ligand sites (0 with ligand in excess), for the `taken` flags.
    pub fn sites(&self) -> usize {
        self.site_count()
    }
}

fn skew(a: V3) -> [[f64; 3]; 3] {
    [[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]]
}

fn mul3(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use kinetics::RateLaw;

    fn model() -> AdhesionModel {
        AdhesionModel {
            kinetics: Kinetics {
                law: RateLaw::Bell,
                k_r0: 1.0,
                k_f0: 10.0,
                r0: 0.01,
                sigma: 100.0,
                kt: 0.01,
            },
            rest_length: 0.006,
            cell_roughness: 0.035,
            wall_roughness: 0.01,
            ligand_height: 0.004,
            receptor_density: 1.0,
            reactive_distance: 0.01,
            ligands: Ligands::Excess,
        }
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let m = model();
        let cell = CellReceptors {
            directions: vec![
                [0.3, 0.1, -0.9486832980505138],
                [-0.2, 0.0, -0.9797958971132712],
            ],
            hertz: Hertz::rigid(1.035),
        };
        let pose = Pose {
            centre: [0.1, 0.0, 1.05],
            orientation: UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.2, 0.0)),
        };
        let mut bonds = m.unbonded(&cell, stream(1, 0));
        for r in 0..2 {
            let tip = m.tip(&pose, &cell.hertz, 0.0, cell.directions[r]);
            bonds.bonds.push(Bond {
                receptor: r,
                anchor: [tip[0] - 0.01, tip[1] + 0.003, 0.0],
                site: None,
            });
        }
        let l0 = m.loads(&pose, &cell, &bonds);
        let h = 1e-7;
        for k in 0..6 {
            let mut p = pose;
            if k < 3 {
                p.centre[k] += h;
            } else {
                let mut a = [0.0; 3];
                a[k - 3] = h;
                p.orientation = UnitQuaternion::from_scaled_axis(Vector3::from(a)) * p.orientation;
            }
            let l1 = m.loads(&p, &cell, &bonds);
            let fd: Vec<f64> = (0..3)
                .map(|i| (l1.force[i] - l0.force[i]) / h)
                .chain((0..3).map(|i| (l1.torque[i] - l0.torque[i]) / h))
                .collect();
            for i in 0..6 {
                let scale = l0
                    .jacobian
                    .iter()
                    .flatten()
                    .fold(0.0f64, |a, b| a.max(b.abs()));
                assert!(
                    (fd[i] - l0.jacobian[i][k]).abs() < 1e-4 * scale,
                    "J[{i}][{k}] = {} vs {}",
                    l0.jacobian[i][k],
                    fd[i]
                );
            }
        }
    }

    #[test]
    fn streams_differ_and_repeat() {
        let a: u64 = stream(7, 3).random();
        let b: u64 = stream(7, 3).random();
        let c: u64 = stream(7, 4).random();
        assert_eq!(a, b);
        assert_ne!(a, c);
    }
}
