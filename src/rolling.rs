//! The time loop of adhesive scenes: cells rolling on bonds.
//!
//! Bond kinetics live on a time scale the hydrodynamics does not: at 100/s a receptor crosses
//! its binding window (a fraction of a nanometre) in tens of microseconds, and a bond's force,
//! at 100 pN/nm, changes its off-rate several-fold within a nanometre of stretch. A step must
//! resolve both (REFERENCES.md's pitfall: a step that grows while no bond exists steps over
//! the binding chances). The hydrodynamics, in contrast, depends only on the geometry, which
//! changes slowly once a cell rolls at a nearly constant height. So the loop is multi-rate:
//!
//! 1. **Mobility map** (rebuilt when the geometry has drifted): with the boundary integral
//!    operator of the current geometry, one mobility solve with the known loads (given,
//!    weight, colloidal; lubrication implicit) gives `v0`, and one per unit force and torque
//!    on each cell gives the columns of `M`, so that for any further loads `F` (bonds, contact)
//!    the rigid motions are `V = v0 + M F` exactly (the Stokes problem is linear). The map is
//!    rebuilt when a cell's height has moved by more than 2% of its gap ([`MAP_TOLERANCE`]),
//!    or a pair's separation by 2% of its gap times `(d / (a_i + a_j))^3` (the coupling's
//!    decay: far pairs may move farther).
//! 2. **Substeps** at the adhesion's step ([`crate::adhesion::AdhesionModel::step_limit`]):
//!    bond loads and their Jacobian `J`, a linearly implicit (backward Euler) motion
//!    `(I - dt M J) V = v0 + M F(x)`, stable for any bond stiffness; a rigid cell's contact
//!    with the asperities as a complementarity condition (the normal force that stops the tips
//!    at the wall, the seed's `F_hertz = F_z^bond` balance, eq. 14-16), an elastic cell's as
//!    the Hertz force of its indentation; then the Monte Carlo of formation and rupture.
//!
//! Cells are meshed as (graded) spheres for the map: an elastic cell's Hertz flattening enters
//! its receptors' positions (which ones can bind) but not its hydrodynamics, where its
//! indentation (at most ~0.1 radii over ~0.3 radii) is below what the level-8 mesh at this gap
//! resolves. The centre used for the map is kept at least `e_s + e_w` off the wall.

use crate::adhesion::{AdhesionModel, CellBonds, CellReceptors, Pose};
use crate::bie::far_field::Layer;
use crate::bie::Surface;
use crate::geometry::vec3::{dist, sub, V3};
use crate::mobility::{self, FarField};
use crate::scene::sphere_mesh;
use crate::simulation::{AdhesionReport, Observer, RunError, Simulation, State, StepReport};
use nalgebra::{DMatrix, DVector, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// The default `numerics.map_tolerance`: a map is rebuilt once a gap has changed by this
/// fraction (of itself, or of the contact gap if smaller).
pub const MAP_TOLERANCE: f64 = 0.02;

/// The adhesion of a simulation: the model, each cell's receptors, the reporting interval.
#[derive(Clone, Debug)]
pub struct Adhesion {
    pub model: AdhesionModel,
    pub cells: Vec<CellReceptors>,
    /// Nondimensional time between reports.
    pub output_interval: f64,
    /// See `numerics.map_tolerance`.
    pub map_tolerance: f64,
}

/// Rigid motions as an affine function of extra loads: `V = v0 + M F`, 6 per cell
/// (`U`, `Omega`; `F`, `T`).
#[derive(Clone, Serialize, Deserialize)]
pub struct MobilityMap {
    pub v0: DVector<f64>,
    pub m: DMatrix<f64>,
    /// With elastic cells: the fluid traction, affine in the same loads.
    pub traction: Option<TractionMap>,
    /// Heights and separations the map was built at.
    centres: Vec<V3>,
    pub iterations: usize,
}

/// The fluid traction on the map's surfaces (3 per element, every cell, world frame) as an
/// affine function of the extra loads: `t = t0 + sum_j cols[j] F_j` (the exterior problem is
/// linear in the loads too).
#[derive(Clone, Serialize, Deserialize)]
pub struct TractionMap {
    /// Rebuilt from the map's centres on resume (a function of them).
    #[serde(skip)]
    pub surfaces: Vec<Surface>,
    pub t0: Vec<f64>,
    pub cols: Vec<Vec<f64>>,
}

/// Where the wall time of an adhesive run went.
#[derive(Clone, Debug, Default)]
pub struct RollingStats {
    pub substeps: usize,
    pub maps: usize,
    pub map_seconds: f64,
    /// Bond loads, step limits and Monte Carlo.
    pub adhesion_seconds: f64,
    /// The implicit motion and contact solves, advection.
    pub motion_seconds: f64,
    /// Elastic cells' shapes at the reports.
    pub deformation_seconds: f64,
    pub total_seconds: f64,
}

/// The adhesive loop's state between substeps (what a checkpoint saves).
#[derive(Clone, Serialize, Deserialize)]
pub struct RollingLoop {
    pub(crate) state: State,
    map: MobilityMap,
    /// The last substep's rigid motions (6 per cell).
    velocity: DVector<f64>,
    /// Ligand sites bonded (finite sites only).
    taken: Vec<bool>,
    /// Contact force per cell at the last substep.
    contact: Vec<f64>,
    acc: Interval,
    /// GMRES iterations since the last report.
    iterations: usize,
    pub(crate) step: usize,
    next_out: f64,
}

impl Simulation {
    /// The cells as (graded) spheres for the mobility map, centres at least `e_s + e_w` off
    /// the wall.
    fn map_surfaces(&self, centres: &[V3], floor: f64) -> Vec<Surface> {
        let radii: Vec<f64> = self.cells.iter().map(|c| c.radius).collect();
        let lifted: Vec<V3> = centres
            .iter()
            .zip(&radii)
            .map(|(c, r)| [c[0], c[1], c[2].max(r + floor)])
            .collect();
        (0..lifted.len())
            .map(|i| {
                Surface::new(
                    sphere_mesh(i, &lifted, &radii, self.domain, self.level, self.grading),
                    lifted[i],
                )
            })
            .collect()
    }

    /// The mobility map of a state's geometry (1 + 6 N solves on one operator).
    pub fn mobility_map(&self, state: &State, floor: f64) -> Result<MobilityMap, RunError> {
        let time_s = state.time * self.units.time_s;
        let centres: Vec<V3> = state.cells.iter().map(|c| c.centre).collect();
        let surfaces = self.map_surfaces(&centres, floor);
        let n = surfaces.len();
        let (forces, torques, lubrication) = self.loads(&surfaces);
        let k = self
            .operator(Layer::Double, &surfaces)
            .map_err(|reason| RunError::Setup { time_s, reason })?;
        let solve = |f: &[V3], t: &[V3], far: FarField| {
            mobility::solve_preconditioned(
                &surfaces,
                k.as_ref(),
                self.domain,
                far,
                f,
                t,
                &lubrication,
                None,
                None,
                &self.options,
            )
            .map_err(|source| RunError::Solve { time_s, source })
        };
        let flat = |s: &mobility::MobilitySolution| -> Vec<f64> {
            s.motions
                .iter()
                .flat_map(|m| m.velocity.into_iter().chain(m.angular_velocity))
                .collect()
        };
        let base = solve(&forces, &torques, self.far)?;
        let mut iterations = base.gmres.iterations;
        let v0 = DVector::from_vec(flat(&base));
        let mut m = DMatrix::zeros(6 * n, 6 * n);
        for j in 0..6 * n {
            let (f, t) = unit_load(j, n);
            let s = solve(&f, &t, FarField { shear_rate: 0.0 })?;
            iterations += s.gmres.iterations;
            m.set_column(j, &DVector::from_vec(flat(&s)));
        }
        let traction = if self.cells.iter().any(|c| c.elastic.is_some()) {
            let a = self
                .operator(Layer::Adjoint, &surfaces)
                .map_err(|reason| RunError::Setup { time_s, reason })?;
            let solve = |f: &[V3], t: &[V3], far: FarField| {
                crate::traction::solve_preconditioned(
                    &surfaces,
                    a.as_ref(),
                    far,
                    f,
                    t,
                    None,
                    None,
                    self.options.gmres,
                )
                .map_err(|source| RunError::Solve { time_s, source })
            };
            let base = solve(&forces, &torques, self.far)?;
            iterations += base.gmres.iterations;
            let mut cols = Vec::with_capacity(6 * n);
            for j in 0..6 * n {
                let (f, t) = unit_load(j, n);
                let s = solve(&f, &t, FarField { shear_rate: 0.0 })?;
                iterations += s.gmres.iterations;
                cols.push(s.traction);
            }
            Some(TractionMap {
                t0: base.traction,
                cols,
                surfaces,
            })
        } else {
            None
        };
        Ok(MobilityMap {
            v0,
            m,
            traction,
            centres,
            iterations,
        })
    }

    /// Whether a state has moved too far from the map's geometry.
    fn map_is_stale(&self, map: &MobilityMap, state: &State, floor: f64) -> bool {
        let adh = self.adhesion.as_ref().expect("an adhesive scene");
        let wall = self.domain == crate::green::Domain::Wall;
        for (i, (c, c0)) in state.cells.iter().zip(&map.centres).enumerate() {
            let r = self.cells[i].radius;
            if wall {
                let (g, g0) = ((c.centre[2] - r).max(floor), (c0[2] - r).max(floor));
                if (g - g0).abs() > adh.map_tolerance * g0.max(floor) {
                    return true;
                }
            }
            for (j, (d, d0)) in state.cells.iter().zip(&map.centres).enumerate().skip(i + 1) {
                let sum = r + self.cells[j].radius;
                let sep0 = dist(*c0, *d0);
                let gap0 = sep0 - sum;
                let moved = dist(sub(c.centre, d.centre), sub(*c0, *d0));
                // A pair's coupling falls off at least like (a/d)^3 (the wall screens the
                // Stokeslet's 1/d), so far pairs may move farther before their map is stale.
                let reach = (sep0 / sum).max(1.0).powi(3);
                if moved > adh.map_tolerance * gap0.max(floor) * reach {
                    return true;
                }
            }
        }
        false
    }

    /// [`Simulation::run_until`] for scenes with `[adhesion]` (see the module docs), with
    /// where the wall time went.
    pub fn run_adhesive(
        &self,
        observers: &mut [&mut dyn Observer],
        stop: &std::sync::atomic::AtomicBool,
    ) -> Result<(State, RollingStats), RunError> {
        let t_start = Instant::now();
        let run = self.drive(observers, stop)?;
        let mut stats = run.stats.clone();
        stats.total_seconds = t_start.elapsed().as_secs_f64();
        tracing::info!(
            substeps = stats.substeps,
            maps = stats.maps,
            map_s = stats.map_seconds,
            adhesion_s = stats.adhesion_seconds,
            motion_s = stats.motion_seconds,
            deformation_s = stats.deformation_seconds,
            "adhesive run"
        );
        Ok((run.into_state(), stats))
    }

    /// The adhesive loop at the initial state (its first mobility map), and the report of
    /// step 0.
    pub(crate) fn start_rolling(
        &self,
        stats: &mut RollingStats,
    ) -> Result<(RollingLoop, StepReport), RunError> {
        let adh = self.adhesion.as_ref().expect("an adhesive scene");
        let n = self.cells.len();
        let floor = adh.model.contact_gap();
        let state = self.initial.clone();
        let t0 = Instant::now();
        let map = self.mobility_map(&state, floor)?;
        stats.maps += 1;
        stats.map_seconds += t0.elapsed().as_secs_f64();
        let l = RollingLoop {
            velocity: map.v0.clone(),
            iterations: map.iterations,
            taken: vec![false; adh.model.sites()],
            contact: vec![0.0; n],
            acc: Interval::new(&state, n),
            step: 0,
            next_out: adh.output_interval.min(self.stepping.duration),
            map,
            state,
        };
        let report = self.adhesive_report(
            0,
            &l.state,
            &l.acc,
            &l.contact,
            l.velocity.as_slice(),
            0.0,
            l.iterations,
        );
        Ok((l, report))
    }

    /// A saved adhesive loop made whole again: the traction map's surfaces, which are a
    /// function of the map's centres, are not saved.
    pub(crate) fn resume_rolling(&self, mut l: RollingLoop) -> Result<RollingLoop, String> {
        let adh = self.adhesion.as_ref().expect("an adhesive scene");
        let n = self.cells.len();
        if l.map.centres.len() != n || l.velocity.len() != 6 * n || l.contact.len() != n {
            return Err("the checkpoint's mobility map does not fit the scene's cells".into());
        }
        if l.taken.len() != adh.model.sites() {
            return Err(format!(
                "the checkpoint has {} ligand sites, the scene {}",
                l.taken.len(),
                adh.model.sites()
            ));
        }
        let elastic = self.cells.iter().any(|c| c.elastic.is_some());
        match &mut l.map.traction {
            Some(t) if elastic => {
                t.surfaces = self.map_surfaces(&l.map.centres, adh.model.contact_gap());
            }
            None if !elastic => {}
            _ => return Err("the checkpoint's traction map does not fit the scene's cells".into()),
        }
        Ok(l)
    }

    /// One substep of the adhesive loop (the map rebuilt first if stale); the report at the
    /// end of an output interval.
    pub(crate) fn step_rolling(
        &self,
        l: &mut RollingLoop,
        stats: &mut RollingStats,
    ) -> Result<Option<StepReport>, RunError> {
        let adh = self.adhesion.as_ref().expect("an adhesive scene");
        let model = &adh.model;
        let n = self.cells.len();
        let floor = model.contact_gap();
        let end = self.stepping.duration;
        let time_s = l.state.time * self.units.time_s;
        if self.map_is_stale(&l.map, &l.state, floor) {
            let t0 = Instant::now();
            l.map = self.mobility_map(&l.state, floor)?;
            stats.maps += 1;
            stats.map_seconds += t0.elapsed().as_secs_f64();
            l.iterations += l.map.iterations;
        }
        let ta = Instant::now();
        let poses: Vec<Pose> = l
            .state
            .cells
            .iter()
            .map(|c| Pose {
                centre: c.centre,
                orientation: c.orientation,
            })
            .collect();
        // The step: the kinetics' limit at the last velocity, the gaps' closing, the
        // output times.
        let mut dt = self.stepping.dt_max.min(l.next_out - l.state.time);
        for c in 0..n {
            model.refresh_nearby(&poses[c], &adh.cells[c], &mut l.state.bonds[c]);
        }
        for c in 0..n {
            let v = &l.velocity.as_slice()[6 * c..6 * c + 6];
            dt = dt.min(model.step_limit(
                &poses[c],
                &adh.cells[c],
                &l.state.bonds[c],
                [v[0], v[1], v[2]],
                [v[3], v[4], v[5]],
            ));
            for d in c + 1..n {
                let sep = dist(poses[c].centre, poses[d].centre);
                let gap = sep - self.cells[c].radius - self.cells[d].radius;
                let e = sub(poses[d].centre, poses[c].centre);
                let closing: f64 = (0..3)
                    .map(|k| (l.velocity[6 * c + k] - l.velocity[6 * d + k]) * e[k] / sep)
                    .sum();
                let a = self.cells[c].radius.min(self.cells[d].radius);
                if gap < self.stepping.min_gap * a {
                    return Err(RunError::Guard {
                        time_s,
                        step: l.step,
                        guard: crate::simulation::Guard::Overlap,
                        detail: format!(
                            "cells[{c}] and cells[{d}] are {:.3e} um apart, below the smallest gap mesh level {} resolves",
                            gap * self.units.length_um,
                            self.level
                        ),
                    });
                }
                if closing > 0.0 {
                    dt = dt.min(self.stepping.gap_fraction * gap / closing);
                }
            }
        }
        if dt < self.stepping.dt_min && l.state.time + dt < end * (1.0 - 1e-12) {
            return Err(RunError::StepTooSmall {
                time_s,
                dt_min_s: self.stepping.dt_min * self.units.time_s,
                reason: format!(
                    "the bond kinetics need dt = {:.3e} s",
                    dt * self.units.time_s
                ),
            });
        }
        // Loads and their Jacobian at the current pose.
        let mut f = DVector::zeros(6 * n);
        let mut jac = DMatrix::zeros(6 * n, 6 * n);
        for c in 0..n {
            let b = model.loads(&poses[c], &adh.cells[c], &l.state.bonds[c]);
            for i in 0..3 {
                f[6 * c + i] = b.force[i];
                f[6 * c + 3 + i] = b.torque[i];
            }
            for i in 0..6 {
                for j in 0..6 {
                    jac[(6 * c + i, 6 * c + j)] = b.jacobian[i][j];
                }
            }
            let hertz = &adh.cells[c].hertz;
            if hertz.modulus.is_finite() {
                let delta = -model.clearance(&poses[c], hertz);
                f[6 * c + 2] += hertz.force(delta);
                jac[(6 * c + 2, 6 * c + 2)] -= hertz.stiffness(delta);
            }
        }
        stats.adhesion_seconds += ta.elapsed().as_secs_f64();
        let tm = Instant::now();
        let a = DMatrix::identity(6 * n, 6 * n) - &l.map.m * &jac * dt;
        let lu = a.lu();
        let rhs = &l.map.v0 + &l.map.m * &f;
        let mut v = lu.solve(&rhs).ok_or_else(|| RunError::Setup {
            time_s,
            reason: "the implicit bond step is singular".into(),
        })?;
        // Rigid contact: normal forces c_k >= 0 at the lowest tips keep them on the
        // asperities, U_z >= -clearance / dt, complementary (projected Gauss-Seidel).
        let rigid: Vec<usize> = (0..n)
            .filter(|&c| !adh.cells[c].hertz.modulus.is_finite())
            .collect();
        let mut push = vec![0.0; n];
        let gaps: Vec<f64> = (0..n)
            .map(|c| model.clearance(&poses[c], &adh.cells[c].hertz))
            .collect();
        if rigid.iter().any(|&c| gaps[c] + dt * v[6 * c + 2] < 0.0) {
            let cols: Vec<DVector<f64>> = rigid
                .iter()
                .map(|&c| {
                    let mut e = DVector::zeros(6 * n);
                    e[6 * c + 2] = 1.0;
                    lu.solve(&(&l.map.m * e)).expect("factored above")
                })
                .collect();
            let base = v.clone();
            for _ in 0..100 {
                for (k, &c) in rigid.iter().enumerate() {
                    let mut vz = base[6 * c + 2];
                    for (l, &d) in rigid.iter().enumerate() {
                        vz += cols[l][6 * c + 2] * push[d];
                    }
                    let need = -gaps[c] / dt;
                    push[c] = (push[c] + (need - vz) / cols[k][6 * c + 2]).max(0.0);
                }
            }
            v = base;
            for (l, &d) in rigid.iter().enumerate() {
                v += &cols[l] * push[d];
            }
        }
        if v.iter().any(|x| !x.is_finite()) {
            let cell = (0..n)
                .find(|&c| v.rows(6 * c, 6).iter().any(|x| !x.is_finite()))
                .unwrap_or(0);
            return Err(RunError::Guard {
                time_s,
                step: l.step + 1,
                guard: crate::simulation::Guard::NonFinite,
                detail: format!("cells[{cell}] has a non-finite velocity"),
            });
        }
        // Advect.
        for (c, s) in l.state.cells.iter_mut().enumerate() {
            for k in 0..3 {
                s.centre[k] += dt * v[6 * c + k];
            }
            let w = Vector3::new(v[6 * c + 3], v[6 * c + 4], v[6 * c + 5]);
            s.orientation = UnitQuaternion::from_scaled_axis(w * dt) * s.orientation;
        }
        l.state.time += dt;
        stats.motion_seconds += tm.elapsed().as_secs_f64();
        // Contact force and radius at the new pose, then the kinetics.
        let ta = Instant::now();
        for c in 0..n {
            let cell = &adh.cells[c];
            let pose = Pose {
                centre: l.state.cells[c].centre,
                orientation: l.state.cells[c].orientation,
            };
            l.contact[c] = if cell.hertz.modulus.is_finite() {
                cell.hertz.force(-model.clearance(&pose, &cell.hertz))
            } else {
                push[c]
            };
            l.state.bonds[c].contact_radius = cell.hertz.contact_radius(l.contact[c]);
            model.react(&pose, cell, &mut l.state.bonds[c], &mut l.taken, dt);
        }
        stats.adhesion_seconds += ta.elapsed().as_secs_f64();
        l.step += 1;
        stats.substeps += 1;
        l.velocity = v;
        l.acc.add(&l.state, &l.contact, l.velocity.as_slice(), dt);
        if l.state.time >= l.next_out * (1.0 - 1e-12) || l.state.time >= end * (1.0 - 1e-12) {
            let td = Instant::now();
            for (c, u) in self
                .deformations(&l.map, &l.state, &l.contact)
                .into_iter()
                .enumerate()
            {
                l.state.cells[c].displacement = u;
            }
            stats.deformation_seconds += td.elapsed().as_secs_f64();
            if let Some(f) = self.strained(&l.state) {
                return Err(RunError::Guard {
                    time_s: l.state.time * self.units.time_s,
                    step: l.step,
                    guard: f.guard,
                    detail: f.detail,
                });
            }
            let report = self.adhesive_report(
                l.step,
                &l.state,
                &l.acc,
                &l.contact,
                l.velocity.as_slice(),
                l.acc.time,
                l.iterations,
            );
            l.acc = Interval::new(&l.state, n);
            l.iterations = 0;
            l.next_out = (l.next_out + adh.output_interval).min(end);
            return Ok(Some(report));
        }
        Ok(None)
    }

    /// The quasi-static displacement (body frame, per reference node) of every elastic cell
    /// under its current surface load: the fluid traction of the map for the current bond and
    /// contact loads, each bond's force as a point load on the reference element under its
    /// receptor, and the contact force as Hertz's pressure `p ~ sqrt(1 - r^2/a_s^2)` on the
    /// elements under the disc (the nearest element when the disc is smaller than one). The
    /// relaxation time `mu / G` (2 us at 0.5 kPa) is far below any reporting interval, so the
    /// shape is the equilibrium one (seed eq. 12). It shapes the output (aspect ratio, mesh);
    /// the receptors near the wall follow Hertz's profile, which resolves the same contact
    /// deformation at the scale the mesh cannot (see the module docs).
    fn deformations(&self, map: &MobilityMap, state: &State, contact: &[f64]) -> Vec<Vec<f64>> {
        if map.traction.is_none() {
            return state.cells.iter().map(|c| c.displacement.clone()).collect();
        }
        self.surface_loads(map, state, contact)
            .into_iter()
            .zip(&self.cells)
            .map(|(mut load, m)| match &m.elastic {
                None => Vec::new(),
                Some(e) => {
                    crate::deformation::equilibrate(&e.map.reference, &mut load);
                    let u = e.map.nodal_displacement(&load);
                    u.iter().map(|v| v * m.radius / e.modulus).collect()
                }
            })
            .collect()
    }

    /// The surface load of each elastic cell on its reference elements (body frame, force per
    /// area; empty for rigid cells) that `Self::deformations` maps to a displacement: the
    /// fluid traction for the current bond and contact loads plus the bonds and the contact.
    /// `contact`: each cell's normal contact force. In equilibrium up to the solver tolerance.
    pub fn surface_loads(
        &self,
        map: &MobilityMap,
        state: &State,
        contact: &[f64],
    ) -> Vec<Vec<f64>> {
        let adh = self.adhesion.as_ref().expect("an adhesive scene");
        let model = &adh.model;
        let n = self.cells.len();
        let Some(tm) = &map.traction else {
            return vec![Vec::new(); self.cells.len()];
        };
        // The extra loads, as the traction map takes them.
        let mut loads = vec![0.0; 6 * n];
        for c in 0..n {
            let pose = Pose {
                centre: state.cells[c].centre,
                orientation: state.cells[c].orientation,
            };
            let b = model.loads(&pose, &adh.cells[c], &state.bonds[c]);
            loads[6 * c..6 * c + 3].copy_from_slice(&b.force);
            loads[6 * c + 3..6 * c + 6].copy_from_slice(&b.torque);
            loads[6 * c + 2] += contact[c];
        }
        let mut offset = 0;
        let mut out = Vec::with_capacity(n);
        for (c, (m, s)) in self.cells.iter().zip(&state.cells).enumerate() {
            let len = tm.surfaces[c].len();
            let Some(e) = &m.elastic else {
                out.push(Vec::new());
                offset += len;
                continue;
            };
            let reference = &e.map.reference;
            let inv = s.orientation.inverse();
            let body = |v: V3| {
                let b = inv * Vector3::from(v);
                [b[0], b[1], b[2]]
            };
            let nearest = |d: V3| {
                (0..reference.len())
                    .map(|k| {
                        (
                            k,
                            crate::geometry::vec3::dot(reference.elements[k].centre, d),
                        )
                    })
                    .fold((0, f64::NEG_INFINITY), |a, b| if b.1 > a.1 { b } else { a })
                    .0
            };
            let mut force = vec![[0.0; 3]; reference.len()];
            let mut add = |k: usize, f: V3| {
                for i in 0..3 {
                    force[k][i] += f[i];
                }
            };
            let surface = &tm.surfaces[c];
            for (el, g) in surface.elements.iter().enumerate() {
                let mut t = [0.0; 3];
                for i in 0..3 {
                    let row = 3 * (offset + el) + i;
                    t[i] = tm.t0[row] + (0..6 * n).map(|j| tm.cols[j][row] * loads[j]).sum::<f64>();
                }
                let d = body(sub(g.centre, surface.centre));
                add(nearest(d), body(t.map(|v| v * g.area)));
            }
            offset += len;
            let pose = Pose {
                centre: s.centre,
                orientation: s.orientation,
            };
            let cell = &adh.cells[c];
            let a_s = state.bonds[c].contact_radius;
            for b in &state.bonds[c].bonds {
                let (_, f) = model.bond_force(&pose, cell, a_s, b);
                add(nearest(cell.directions[b.receptor]), body(f));
            }
            if contact[c] > 0.0 {
                // Hertz pressure on the elements under the disc, in the world frame.
                let r = cell.hertz.radius;
                let weights: Vec<(usize, f64)> = (0..reference.len())
                    .filter_map(|k| {
                        let x = s.orientation * Vector3::from(reference.elements[k].centre);
                        let lateral = r * (x[0] * x[0] + x[1] * x[1]).sqrt();
                        (x[2] < 0.0 && lateral < a_s).then(|| {
                            (
                                k,
                                (1.0 - (lateral / a_s).powi(2)).sqrt() * reference.elements[k].area,
                            )
                        })
                    })
                    .collect();
                let total: f64 = weights.iter().map(|w| w.1).sum();
                let up = body([0.0, 0.0, contact[c]]);
                if total > 0.0 {
                    for (k, w) in weights {
                        add(k, up.map(|v| v * w / total));
                    }
                } else {
                    add(nearest(body([0.0, 0.0, -1.0])), up);
                }
            }
            // Force per element over the element's area on the cell (the unit reference
            // sphere scaled by the radius); the map's displacement is then scaled by a / G.
            out.push(
                force
                    .iter()
                    .zip(&reference.elements)
                    .flat_map(|(f, g)| f.map(|v| v / (g.area * m.radius * m.radius)))
                    .collect(),
            );
        }
        out
    }

    #[allow(clippy::too_many_arguments)]
    fn adhesive_report(
        &self,
        step: usize,
        state: &State,
        acc: &Interval,
        contact: &[f64],
        velocity: &[f64],
        interval: f64,
        iterations: usize,
    ) -> StepReport {
        let u = self.units;
        let area = u.length_um * u.length_um;
        StepReport {
            step,
            time_s: state.time * u.time_s,
            dt_s: interval * u.time_s,
            cells: state
                .cells
                .iter()
                .zip(&self.cells)
                .enumerate()
                .map(|(c, (s, m))| {
                    // Interval means; at the initial report, the instantaneous values.
                    let (vel, omega, bonds, force, contact_area) = if interval > 0.0 {
                        (
                            std::array::from_fn(|k| (s.centre[k] - acc.start[c][k]) / interval),
                            std::array::from_fn(|k| acc.spin[c][k] / interval),
                            acc.bonds[c] / interval,
                            acc.force[c] / interval,
                            acc.area[c] / interval,
                        )
                    } else {
                        let a_s = state.bonds[c].contact_radius;
                        (
                            std::array::from_fn(|k| velocity[6 * c + k]),
                            std::array::from_fn(|k| velocity[6 * c + 3 + k]),
                            state.bonds[c].bonds.len() as f64,
                            contact[c],
                            std::f64::consts::PI * a_s * a_s,
                        )
                    };
                    let mut report = self.cell_report(s, m, vel, omega);
                    report.adhesion = Some(AdhesionReport {
                        bonds,
                        contact_force_pn: force * u.force_pn(),
                        contact_area_um2: contact_area * area,
                    });
                    report
                })
                .collect(),
            mobility_iterations: iterations,
            traction_iterations: 0,
            rejected_steps: 0,
        }
    }
}

/// Load `j` of the maps' columns: a unit force (`j % 6 < 3`) or torque component on cell
/// `j / 6` of `n`, nothing elsewhere.
fn unit_load(j: usize, n: usize) -> (Vec<V3>, Vec<V3>) {
    let mut f = vec![[0.0; 3]; n];
    let mut t = vec![[0.0; 3]; n];
    if j % 6 < 3 {
        f[j / 6][j % 6] = 1.0;
    } else {
        t[j / 6][j % 6 - 3] = 1.0;
    }
    (f, t)
}

/// Time integrals over one reporting interval.
#[derive(Clone, Serialize, Deserialize)]
struct Interval {
    time: f64,
    start: Vec<V3>,
    spin: Vec<V3>,
    bonds: Vec<f64>,
    force: Vec<f64>,
    area: Vec<f64>,
}

impl Interval {
    fn new(state: &State, n: usize) -> Interval {
        Interval {
            time: 0.0,
            start: state.cells.iter().map(|c| c.centre).collect(),
            spin: vec![[0.0; 3]; n],
            bonds: vec![0.0; n],
            force: vec![0.0; n],
            area: vec![0.0; n],
        }
    }

    fn add(&mut self, state: &State, contact: &[f64], v: &[f64], dt: f64) {
        self.time += dt;
        for (c, b) in state.bonds.iter().enumerate() {
            for k in 0..3 {
                self.spin[c][k] += v[6 * c + 3 + k] * dt;
            }
            self.bonds[c] += b.bonds.len() as f64 * dt;
            self.force[c] += contact[c] * dt;
            self.area[c] += std::f64::consts::PI * b.contact_radius * b.contact_radius * dt;
        }
    }
}

/// Receptors and the empty adhesion state of every cell of a simulation (seeded streams).
pub fn setup(
    model: &AdhesionModel,
    seed: u64,
    radii: &[f64],
    hertz: Vec<crate::adhesion::contact::Hertz>,
) -> (Vec<CellReceptors>, Vec<CellBonds>) {
    radii
        .iter()
        .zip(hertz)
        .enumerate()
        .map(|(c, (r, h))| {
            let mut place = crate::adhesion::stream(seed, 2 * c);
            let cell = CellReceptors {
                directions: model.place_receptors(*r, &mut place),
                hertz: h,
            };
            let bonds = model.unbonded(&cell, crate::adhesion::stream(seed, 2 * c + 1));
            (cell, bonds)
        })
        .unzip()
}
