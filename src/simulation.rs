//! The time loop. One step reads straight through the pipeline:
//! state -> forces -> mobility -> traction -> deformation -> advect, and each accepted step is
//! handed to the observers (summary, log, progress), which the physics never imports.
//!
//! Internal units are nondimensional (length: the first cell's radius, time: `1/shear_rate`,
//! stress: `mu * shear_rate`); step reports are physical.
//!
//! ## Deformation dynamics
//!
//! The interior problem gives the quasi-static displacement `u_eq = (a/G) Lambda t` of a cell
//! under its current surface load (seed eq. 12). An elastic solid in a viscous fluid does not
//! reach it instantly: moving its surface displaces fluid, and the deformation relaxes towards
//! `u_eq` on the viscous-elastic time `tau = mu / G` (Kelvin-Voigt-like). We integrate
//! `du/dt = (u_eq - u) / tau` in the body frame. Steady states are the seed's quasi-static ones;
//! the lag gives tank-treading shapes their orientation below 45 degrees. `tau = mu/G` is an
//! order-of-magnitude model (a mode-resolved viscous resistance would change it by an O(1)
//! factor). By default the relaxation is advanced exactly for the step's frozen load
//! (exponential update, stable for any step); `deformation = "explicit"` advances it with the
//! explicit scheme instead, whose stability limit is `dt < 2 tau` (Euler and Heun alike); the
//! adaptive step then stays below `tau / 2`.
//!
//! ## Adaptive step
//!
//! `dt` is the largest step within `[dt_min, dt_max]` such that no gap (to the wall or between
//! cells) closes by more than 20% and no displacement changes by more than 0.02 radii; a step
//! whose end state is unphysical (a gap below [`resolvable_gap`], non-finite values) is halved
//! and retried, and a run whose step falls below `dt_min` stops with the reason.

use crate::bie::far_field::{
    FarFieldOptions, FmmOperator, Layer, NearCorrections, OwnBlocks, Prior,
};
use crate::bie::{LinearOperator, Surface};
use crate::deformation::{equilibrate, ElasticMap};
use crate::forces::{self, Body, ForceModel, Lubrication};
use crate::geometry::shape::Shape;
use crate::geometry::vec3::{add, dist, scale, V3};
use crate::geometry::Mesh;
use crate::green::Domain;
use crate::linalg::{BlockInverse, BlockPreconditioner, GroupInverse, GroupedPreconditioner};
use crate::mobility::{self, FarField, MobilityOptions, SolveError};
pub use crate::scene::DeformationUpdate;
use crate::scene::PreconditionerChoice;
use crate::scene::{sphere_mesh, Grading, Scene, Scheme, Units};
use crate::traction;
use nalgebra::{UnitQuaternion, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// An elastic cell's material model.
#[derive(Clone)]
pub struct Elastic {
    /// Shear modulus in units of `mu * shear_rate`.
    pub modulus: f64,
    pub poisson_ratio: f64,
    pub map: Arc<ElasticMap>,
}

/// A cell's fixed properties (nondimensional).
#[derive(Clone)]
pub struct CellModel {
    pub radius: f64,
    pub force: V3,
    pub torque: V3,
    pub elastic: Option<Elastic>,
}

/// A cell's evolving state (nondimensional).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CellState {
    pub centre: V3,
    /// Body frame to world frame.
    pub orientation: UnitQuaternion<f64>,
    /// Nodal displacement in the body frame (3 per node of the reference mesh); empty for
    /// rigid cells.
    pub displacement: Vec<f64>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct State {
    pub time: f64,
    pub cells: Vec<CellState>,
    /// Bonds and random streams per cell (empty without `[adhesion]`).
    pub bonds: Vec<crate::adhesion::CellBonds>,
}

/// Time-stepping settings (nondimensional times).
#[derive(Clone, Copy, Debug)]
pub struct Stepping {
    pub duration: f64,
    pub dt_max: f64,
    pub dt_min: f64,
    pub scheme: Scheme,
    pub deformation: DeformationUpdate,
    /// A surface may close at most this fraction of its gap in one step.
    pub gap_fraction: f64,
    /// Surfaces closer than this (in radii) are a failed step: the smallest gap the mesh
    /// resolves (see [`resolvable_gap`]), and never below 1e-3.
    pub min_gap: f64,
    /// With explicit deformation, the step is kept below this fraction of `tau = mu/G` (the
    /// stability limit of Euler and Heun is 2).
    pub deformation_cfl: f64,
    /// No node's displacement may change by more than this (in radii) in one step.
    pub deformation_step: f64,
    /// Stop after this many steps (the scene's `time.steps`), if the duration is not reached.
    pub max_steps: usize,
    /// What a failed step does (`guards.on_failure`).
    pub on_failure: crate::scene::OnFailure,
    /// Largest edge strain of an elastic cell (`guards.max_strain`).
    pub max_strain: f64,
}

/// The checks every step passes (`[guards]`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Guard {
    /// NaN or infinity in a position, displacement, velocity or solve.
    NonFinite,
    /// A GMRES solve that did not converge within `numerics.gmres_max_iterations`, or an
    /// operator that could not be built.
    Solver,
    /// A surface closer to another cell or to the wall than the mesh resolves.
    Overlap,
    /// An elastic cell strained beyond `guards.max_strain`.
    Strain,
}

impl std::fmt::Display for Guard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Guard::NonFinite => "non-finite",
            Guard::Solver => "solver",
            Guard::Overlap => "overlap",
            Guard::Strain => "strain",
        })
    }
}

/// Why a trial step failed: the guard and what it saw (cell, quantity, value).
#[derive(Clone, Debug)]
pub struct Failure {
    pub guard: Guard,
    pub detail: String,
}

impl Failure {
    fn of(e: &RunError) -> Failure {
        let guard = match e {
            RunError::Solve {
                source: SolveError::NonFinite,
                ..
            }
            | RunError::NonFinite { .. } => Guard::NonFinite,
            RunError::Guard { guard, .. } => *guard,
            _ => Guard::Solver,
        };
        let detail = match e {
            RunError::Solve { source, .. } => source.to_string(),
            RunError::NonFinite { cell, quantity, .. } => {
                format!("cells[{cell}] has a non-finite {quantity}")
            }
            RunError::Guard { detail, .. } => detail.clone(),
            other => other.to_string(),
        };
        Failure { guard, detail }
    }
}

/// What one accepted step reports to observers (physical units).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StepReport {
    pub step: usize,
    pub time_s: f64,
    pub dt_s: f64,
    pub cells: Vec<CellReport>,
    pub mobility_iterations: usize,
    pub traction_iterations: usize,
    pub rejected_steps: usize,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CellReport {
    pub position_um: V3,
    pub velocity_um_per_s: V3,
    pub angular_velocity_rad_per_s: V3,
    /// Shortest over longest semi-axis of the equivalent ellipsoid (1 for rigid cells).
    pub aspect_ratio: f64,
    /// Angle of the longest axis from the flow direction in the shear plane (degrees).
    pub orientation_deg: f64,
    /// Gap to the wall (um), or infinity without a wall.
    pub wall_gap_um: f64,
    pub radius_um: f64,
    /// Body-to-world rotation as a unit quaternion `[x, y, z, w]`.
    pub orientation: [f64; 4],
    /// World positions (um) of the deformed mesh nodes of an elastic cell (see
    /// [`Simulation::triangles`]); `None` for rigid cells (spheres).
    pub mesh_nodes_um: Option<Vec<V3>>,
    /// Bonds and wall contact, with `[adhesion]`: means over the reporting interval.
    pub adhesion: Option<AdhesionReport>,
}

/// A cell's adhesion over a reporting interval (time means).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdhesionReport {
    pub bonds: f64,
    /// Normal contact force between the microvillus tips and the wall's asperities (pN).
    pub contact_force_pn: f64,
    /// Hertz contact area `pi a_s^2` (um^2; 0 for a rigid cell).
    pub contact_area_um2: f64,
}

/// Receives each accepted step. Output (summary, MCAP, progress bars) implements this; the
/// simulation knows nothing else about it.
pub trait Observer {
    fn observe(&mut self, report: &StepReport);
}

/// A run that cannot continue, with the cell, time and quantity.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("at t = {time_s:.6e} s: {source}")]
    Solve { time_s: f64, source: SolveError },
    #[error("at t = {time_s:.6e} s: the step fell below dt_min = {dt_min_s:.3e} s: {reason}")]
    StepTooSmall {
        time_s: f64,
        dt_min_s: f64,
        reason: String,
    },
    #[error("at t = {time_s:.6e} s, step {step}: the {guard} guard fired: {detail}")]
    Guard {
        time_s: f64,
        step: usize,
        guard: Guard,
        detail: String,
    },
    #[error("at t = {time_s:.6e} s after step {step}: interrupted by a signal")]
    Interrupted { time_s: f64, step: usize },
    #[error("at t = {time_s:.6e} s: {reason}")]
    Setup { time_s: f64, reason: String },
    #[error("at t = {time_s:.6e} s: cells[{cell}] has a non-finite {quantity}")]
    NonFinite {
        time_s: f64,
        cell: usize,
        quantity: &'static str,
    },
}

/// Everything a time loop carries from one step to the next: the complete state of a run,
/// which a checkpoint saves (`crate::output::checkpoint`) and [`Simulation::resume`] continues
/// from, bitwise as if never stopped.
#[derive(Clone, Serialize, Deserialize)]
pub enum LoopState {
    Plain(Box<PlainLoop>),
    Rolling(Box<crate::rolling::RollingLoop>),
}

impl LoopState {
    /// The cells' state and the time.
    pub fn state(&self) -> &State {
        match self {
            LoopState::Plain(l) => &l.state,
            LoopState::Rolling(l) => &l.state,
        }
    }

    /// The cells' state, to change (a perturbed restart, or a test that trips a guard).
    pub fn state_mut(&mut self) -> &mut State {
        match self {
            LoopState::Plain(l) => &mut l.state,
            LoopState::Rolling(l) => &mut l.state,
        }
    }

    /// Accepted steps so far (substeps for adhesive runs).
    pub fn step(&self) -> usize {
        match self {
            LoopState::Plain(l) => l.step,
            LoopState::Rolling(l) => l.step,
        }
    }
}

/// The loop state of scenes without adhesion: the state, its rates and the next step size.
#[derive(Clone, Serialize, Deserialize)]
pub struct PlainLoop {
    state: State,
    rates: Rates,
    dt: f64,
    step: usize,
}

/// A run in progress: [`Simulation::start`] or [`Simulation::resume`], then [`Run::step`]
/// until [`Run::done`]. Whoever drives it decides when to stop or save (the command line:
/// signals and checkpoints).
pub struct Run<'a> {
    sim: &'a Simulation,
    state: LoopState,
    /// Where the wall time went (adhesive runs).
    pub stats: crate::rolling::RollingStats,
}

impl Run<'_> {
    /// Whether the duration (or the step limit) is reached.
    pub fn done(&self) -> bool {
        let s = self.state.state();
        s.time >= self.sim.stepping.duration * (1.0 - 1e-12)
            || self.state.step() >= self.sim.stepping.max_steps
    }

    /// Advance one step; the report, when this step is one to report (every step, or for
    /// adhesive runs the end of each output interval).
    pub fn step(&mut self) -> Result<Option<StepReport>, RunError> {
        match &mut self.state {
            LoopState::Plain(l) => self.sim.step_plain(l).map(Some),
            LoopState::Rolling(l) => self.sim.step_rolling(l, &mut self.stats),
        }
    }

    /// The complete loop state, for a checkpoint.
    pub fn snapshot(&self) -> &LoopState {
        &self.state
    }

    pub fn into_state(self) -> State {
        match self.state {
            LoopState::Plain(l) => l.state,
            LoopState::Rolling(l) => l.state,
        }
    }

    /// Where the run is: accepted steps (substeps for adhesive runs) and simulated seconds.
    pub fn position(&self) -> (usize, f64) {
        (
            self.state.step(),
            self.state.state().time * self.sim.units.time_s,
        )
    }

    /// The error of a run stopped here by a signal.
    pub fn interrupted(&self) -> RunError {
        let (step, time_s) = self.position();
        RunError::Interrupted { time_s, step }
    }
}

/// A cell's surface as the gap checks see it (see [`Outline::gap`]).
struct Outline {
    centre: V3,
    radius: f64,
    /// Height of the lowest point.
    low: f64,
    /// Largest distance of the surface from the centre.
    reach: f64,
    /// Deformed mesh nodes relative to the centre (elastic cells).
    nodes: Option<Vec<V3>>,
}

impl Outline {
    /// Extent of the surface from the centre along the unit direction `u` (the support
    /// function): the radius for a sphere, the farthest node for a deformed mesh.
    fn support(&self, u: V3) -> f64 {
        match &self.nodes {
            None => self.radius,
            Some(n) => n
                .iter()
                .map(|x| crate::geometry::vec3::dot(*x, u))
                .fold(f64::NEG_INFINITY, f64::max),
        }
    }

    /// The gap to another cell: the bounding spheres' when they are well apart (a lower
    /// bound), else the separation along the centre line less both surfaces' extents towards
    /// each other (a separating-plane test: exact for spheres, and for gently deformed cells
    /// far tighter than the bounding spheres, which count a cell stretched along the flow as
    /// reaching out in every direction). The step limit and the overlap guard both use it.
    fn gap(&self, other: &Outline) -> f64 {
        let sep = dist(self.centre, other.centre);
        let bound = sep - self.reach - other.reach;
        if bound > 0.25 * self.radius.min(other.radius)
            || self.nodes.is_none() && other.nodes.is_none()
        {
            return bound;
        }
        let u = scale(
            crate::geometry::vec3::sub(other.centre, self.centre),
            1.0 / sep,
        );
        sep - self.support(u) - other.support(scale(u, -1.0))
    }
}

/// What [`Simulation::solve_state`] returns (nondimensional velocities).
#[derive(Clone, Debug)]
pub struct StateSolution {
    pub velocity: Vec<V3>,
    pub angular_velocity: Vec<V3>,
    pub mobility_iterations: usize,
    pub traction_iterations: usize,
}

/// Velocities and deformation rates of a state.
#[derive(Clone, Serialize, Deserialize)]
pub(crate) struct Rates {
    velocity: Vec<V3>,
    angular: Vec<V3>,
    /// Quasi-static displacement target per elastic cell (body frame).
    target: Vec<Vec<f64>>,
    /// `du/dt = (target - u) / tau` at the evaluated state (body frame).
    deformation_rate: Vec<Vec<f64>>,
    mobility_iterations: usize,
    traction_iterations: usize,
    /// The solved densities, where the next state's solves start.
    #[serde(default)]
    densities: Densities,
}

/// The solved unknowns of a state: the mobility problem's double-layer density and the
/// surface traction, 3 per element, world frame.
///
/// The next state's solves start from them as they are. Turning an elastic cell's values
/// with its body was tried and is worse: the traction pattern of a cell in shear is nearly
/// steady in the world frame while the material tank-treads through it (200 cells: 6
/// traction products per step kept as they are, 7 turned, 7 from zero; the mobility 4 either
/// way, 5 from zero).
///
/// The next state's guess is extrapolated in time from the last accepted states' densities
/// when they are held ([`Densities::guess_at`]): the first-order guess leaves a residual of
/// order `dt`, the linear extrapolation (mobility) one of order `dt^2`, the quadratic
/// (traction, three states) one of order `dt^3`.
#[derive(Clone, Default, Serialize, Deserialize)]
pub(crate) struct Densities {
    mobility: Vec<f64>,
    traction: Vec<f64>,
    /// Time of the state they solve (problem units).
    #[serde(default)]
    time: f64,
    /// The previous accepted state's densities, with theirs (one level deeper, no further)
    /// for the traction's quadratic guess.
    #[serde(default)]
    earlier: Option<Box<Densities>>,
    /// The FMM orders the mobility and traction operators of their state accepted: the next
    /// state's checks start there (`far_field::Prior::order`).
    #[serde(default)]
    fmm_orders: [Option<usize>; 2],
    /// The FMM operator's own-cell blocks of their state: the next state reuses those of the
    /// cells whose shape has not changed beyond `FarFieldOptions::own_reuse`. A checkpoint
    /// keeps their shapes, from which a resumed run computes the same blocks.
    #[serde(default)]
    own: Option<std::sync::Arc<OwnBlocks>>,
    /// The preconditioner's factored close groups of their state. Only a Heun predictor's are
    /// passed on, to the accepted state `O(dt^2)` away, which reuses the groups of the same
    /// cells ([`GroupFactors`]); never kept in the history or a checkpoint.
    #[serde(skip)]
    groups: Option<std::sync::Arc<GroupFactors>>,
}

/// Both layers' factored close groups of one state ([`Simulation::close_groups`]).
/// A predictor's serve the accepted state of its step: the states are `O(dt^2)` apart, so the
/// factors are as good a preconditioner there, and building them is about 10 ms a pair and
/// layer (6 groups of the bench's 200 cells: 0.12 s an evaluation).
struct GroupFactors {
    cells: Vec<Vec<usize>>,
    mobility: Vec<GroupInverse>,
    traction: Vec<GroupInverse>,
}

impl GroupFactors {
    /// The factors of a group of these cells in one layer, if built.
    fn find(&self, layer: Layer, cells: &[usize]) -> Option<&GroupInverse> {
        let i = self.cells.iter().position(|c| c == cells)?;
        match layer {
            Layer::Double => self.mobility.get(i),
            Layer::Adjoint => self.traction.get(i),
        }
    }
}

impl Densities {
    /// These densities without their history.
    fn alone(&self) -> Densities {
        Densities {
            earlier: None,
            groups: None,
            ..self.clone()
        }
    }

    /// The guess for the state at time `t`: `q + (t - t1) (q - q0) / (t1 - t0)` from these
    /// (`q`, at `t1`) and the earlier ones (`q0`, at `t0`), or these alone without a history.
    /// The traction is extrapolated by the quadratic through three states when the earlier
    /// ones hold theirs: on the bench's 6.7% suspension (Heun, `dt` = 5e-4 s) a predictor's
    /// traction guess left a residual of 4.4e-3 linearly and 1.2e-3 quadratically (3.3e-2
    /// from the last state alone), one traction product fewer a step. The mobility's linear
    /// guess is already at the solve's own error (2-3e-4 either way).
    fn guess_at(&self, t: f64) -> Densities {
        let Some(e) = self.earlier.as_deref() else {
            return self.alone();
        };
        let span = self.time - e.time;
        let lin = |q: &[f64], q0: &[f64]| -> Vec<f64> {
            if span <= 0.0 || q.len() != q0.len() {
                return q.to_vec();
            }
            let a = (t - self.time) / span;
            q.iter().zip(q0).map(|(v, v0)| v + a * (v - v0)).collect()
        };
        // The traction: Lagrange through the three latest states at `t` where they are held.
        let (q2, q1) = (&self.traction, &e.traction);
        let traction = match e.earlier.as_deref() {
            Some(e2)
                if e2.time < e.time
                    && e.time < self.time
                    && q1.len() == q2.len()
                    && e2.traction.len() == q2.len() =>
            {
                let (t2, t1, t0) = (self.time, e.time, e2.time);
                let l2 = (t - t1) * (t - t0) / ((t2 - t1) * (t2 - t0));
                let l1 = (t - t2) * (t - t0) / ((t1 - t2) * (t1 - t0));
                let l0 = (t - t2) * (t - t1) / ((t0 - t2) * (t0 - t1));
                q2.iter()
                    .zip(q1)
                    .zip(&e2.traction)
                    .map(|((a, b), c)| l2 * a + l1 * b + l0 * c)
                    .collect()
            }
            _ => lin(q2, q1),
        };
        Densities {
            mobility: lin(&self.mobility, &e.mobility),
            traction,
            time: t,
            earlier: None,
            fmm_orders: self.fmm_orders,
            own: self.own.clone(),
            groups: None,
        }
    }
}

/// What the two FMM operators of one state share: the cells' own blocks (kept for the next
/// states too) and the near corrections of both layers, each from one quadrature pass.
struct Shared {
    own: OwnBlocks,
    near: std::sync::Arc<NearCorrections>,
}

/// A scene's simulation: models, settings and the initial state.
pub struct Simulation {
    pub name: String,
    /// Colloidal, lubrication and body forces.
    pub forces: ForceModel,
    /// FMM settings when the operators run on the FMM; `None`: dense.
    pub fmm: Option<FarFieldOptions>,
    /// Reference-cell inverses of the block preconditioner, if on.
    pub preconditioner: Option<Arc<ReferenceInverses>>,
    pub units: Units,
    pub domain: Domain,
    pub far: FarField,
    pub level: usize,
    pub grading: Grading,
    pub options: MobilityOptions,
    pub cells: Vec<CellModel>,
    pub stepping: Stepping,
    pub initial: State,
    /// Receptors, bonds and contact, with `[adhesion]` (runs take the loop of
    /// [`crate::rolling`]).
    pub adhesion: Option<crate::rolling::Adhesion>,
}

impl Simulation {
    /// Build from a validated scene; `Err` if the scene has no `[time]` table.
    pub fn from_scene(scene: &Scene) -> Result<Simulation, String> {
        let setup = crate::scene::Setup::new(scene);
        let units = setup.units;
        let time = scene
            .time
            .as_ref()
            .ok_or("the scene has no [time] table (time.duration_s is needed to run)")?;
        let t = |s: f64| s / units.time_s;
        let duration = t(time.duration_s);
        let dt_max = time
            .dt_max_s
            .map(t)
            .unwrap_or(0.05_f64.min(duration / 20.0));
        let dt_min = time.dt_min_s.map(t).unwrap_or(dt_max * 1e-6);
        if duration / dt_max > crate::scene::MAX_STEPS_AT_DT_MAX {
            return Err(format!(
                "time.duration_s = {} s needs at least {:.1e} steps at dt_max = {:.3e} s (limit {:e}): shorten the run or raise dt_max_s",
                time.duration_s,
                duration / dt_max,
                dt_max * units.time_s,
                crate::scene::MAX_STEPS_AT_DT_MAX
            ));
        }
        if dt_min > dt_max {
            return Err(format!(
                "time.dt_min_s is larger than the step limit dt_max = {:.3e} s",
                dt_max * units.time_s
            ));
        }
        let stress = units.viscosity_pa_s / units.time_s;
        let cells: Vec<CellModel> = scene
            .cells
            .iter()
            .zip(setup.forces.iter().zip(&setup.torques))
            .map(|(c, (f, tq))| CellModel {
                radius: c.radius_um / units.length_um,
                force: *f,
                torque: *tq,
                elastic: c.shear_modulus_pa.map(|g| Elastic {
                    modulus: g / stress,
                    poisson_ratio: c.nu(),
                    map: ElasticMap::cached(scene.numerics.mesh_level, c.nu()),
                }),
            })
            .collect();
        let forces = ForceModel::of(scene, units);
        let fmm = scene.numerics.uses_fmm(scene.cells.len()).then(|| {
            let mut o = FarFieldOptions::for_tolerance(
                setup.options.gmres.tolerance,
                scene.numerics.far_points(),
                setup.options.near,
            );
            if let Some(r) = scene.numerics.own_block_reuse {
                o.own_reuse = r;
            }
            if let Some(d) = scene.numerics.fmm_digits {
                o.digits = d;
                // A linear but approximate operator: GMRES converges on it, and the solution's
                // error stops at the FMM's (examples/failure_map.rs).
                let tol = setup.options.gmres.tolerance;
                if 10f64.powi(-(d as i32)) > 10.0 * tol {
                    tracing::warn!(
                        "numerics.fmm_digits = {d} is below what gmres_tolerance = {tol:e} asks: the solution's error stays near 1e-{d} however far GMRES converges (leave fmm_digits out to follow the tolerance)"
                    );
                }
            }
            o
        });
        // With repulsion or lubrication keeping surfaces apart, the guard is only against
        // overlap; without them, against gaps the mesh cannot resolve.
        let min_gap = if forces.colloidal.is_some() || forces.lubrication.is_some() {
            1e-3
        } else {
            resolvable_gap(scene.numerics.mesh_level).max(1e-3)
        };
        let grading = match (scene.numerics.mesh_grading, &forces.lubrication) {
            (Grading::Auto, Some(_)) => Grading::Wall,
            (g, _) => g,
        };
        let block = match scene.numerics.preconditioner {
            PreconditionerChoice::Block => true,
            PreconditionerChoice::None => false,
            PreconditionerChoice::Auto => {
                fmm.is_some() && scene.numerics.mesh_level <= crate::scene::MAX_PRECONDITIONER_LEVEL
            }
        };
        let preconditioner = block.then(|| {
            Arc::new(ReferenceInverses::new(
                scene.numerics.mesh_level,
                setup.options.near,
            ))
        });
        let mut initial = State {
            bonds: Vec::new(),
            time: 0.0,
            cells: setup
                .surfaces
                .iter()
                .zip(&cells)
                .map(|(s, m)| CellState {
                    centre: s.centre,
                    orientation: UnitQuaternion::identity(),
                    displacement: m
                        .elastic
                        .as_ref()
                        .map(|e| vec![0.0; 3 * e.map.reference.mesh.nodes.len()])
                        .unwrap_or_default(),
                })
                .collect(),
        };
        let adhesion = match &scene.adhesion {
            None => None,
            Some(spec) => {
                let model = crate::adhesion::AdhesionModel::of(spec, units);
                let floor = model.contact_gap();
                for (i, m) in cells.iter().enumerate() {
                    let need = resolvable_gap(scene.numerics.mesh_level);
                    if need * m.radius > floor {
                        let level = (2.0 / (1.2 * (floor / m.radius).sqrt())).ceil();
                        return Err(format!(
                            "numerics.mesh_level = {} resolves wall gaps down to {:.3} radii, but cells[{i}] rests on its microvilli {:.3} radii off the wall (cell_roughness_nm + wall_roughness_nm): use mesh_level >= {level}",
                            scene.numerics.mesh_level,
                            need,
                            floor / m.radius
                        ));
                    }
                }
                let radii: Vec<f64> = cells.iter().map(|c| c.radius).collect();
                let hertz = cells
                    .iter()
                    .zip(&scene.cells)
                    .map(|(c, spec)| {
                        let r = c.radius + model.cell_roughness;
                        match spec.shear_modulus_pa {
                            Some(g) => {
                                crate::adhesion::contact::Hertz::new(g / stress, spec.nu(), r)
                            }
                            None => crate::adhesion::contact::Hertz::rigid(r),
                        }
                    })
                    .collect();
                let (receptors, bonds) = crate::rolling::setup(&model, scene.seed, &radii, hertz);
                initial.bonds = bonds;
                let output_interval = time.output_interval_s.map(t).unwrap_or(duration / 2000.0);
                Some(crate::rolling::Adhesion {
                    model,
                    cells: receptors,
                    output_interval,
                    map_tolerance: scene.numerics.map_tolerance,
                })
            }
        };
        Ok(Simulation {
            adhesion,
            name: scene.name.clone(),
            forces,
            fmm,
            preconditioner,
            units,
            domain: setup.domain,
            far: setup.far,
            level: scene.numerics.mesh_level,
            grading,
            options: setup.options,
            cells,
            stepping: Stepping {
                duration,
                dt_max,
                dt_min,
                scheme: time.scheme,
                deformation: time.deformation,
                gap_fraction: 0.2,
                min_gap,
                deformation_cfl: 0.5,
                deformation_step: 0.02,
                max_steps: time.steps.unwrap_or(usize::MAX),
                on_failure: scene.guards.on_failure,
                max_strain: scene.guards.max_strain,
            },
            initial,
        })
    }

    /// The cell surfaces of a state: rigid cells as (graded) spheres, elastic cells as their
    /// reference mesh rotated into the world and displaced.
    pub fn surfaces(&self, state: &State) -> Vec<Surface> {
        let centres: Vec<V3> = state.cells.iter().map(|c| c.centre).collect();
        let radii: Vec<f64> = self.cells.iter().map(|c| c.radius).collect();
        // In parallel (14-19 ms a state serially at 200 cells); each cell's surface is its own.
        state
            .cells
            .par_iter()
            .zip(&self.cells)
            .enumerate()
            .map(|(i, (s, m))| match &m.elastic {
                None => Surface::new(
                    sphere_mesh(i, &centres, &radii, self.domain, self.level, self.grading),
                    s.centre,
                ),
                Some(e) => {
                    Surface::new(deformed_mesh(&e.map.reference.mesh, m.radius, s), s.centre)
                }
            })
            .collect()
    }

    /// The cells as the force models see them: centre, radius and (elastic) surface nodes.
    fn bodies<'a>(&self, surfaces: &'a [Surface]) -> Vec<Body<'a>> {
        surfaces
            .iter()
            .zip(&self.cells)
            .map(|(s, m)| Body {
                centre: s.centre,
                radius: m.radius,
                nodes: m.elastic.as_ref().map(|_| s.mesh.nodes.as_slice()),
            })
            .collect()
    }

    /// The known loads of a state (given, weight, colloidal) and its lubricating pairs.
    pub fn loads(&self, surfaces: &[Surface]) -> (Vec<V3>, Vec<V3>, Lubrication) {
        let bodies = self.bodies(surfaces);
        let mut forces: Vec<V3> = self.cells.iter().map(|c| c.force).collect();
        let torques: Vec<V3> = self.cells.iter().map(|c| c.torque).collect();
        // With adhesion the microvilli's contact with the asperities (crate::rolling) is the
        // wall's repulsion: the colloidal term would float the cell out of the bonds' reach.
        forces::add_static_loads(
            &self.forces,
            &bodies,
            self.domain == Domain::Wall && self.adhesion.is_none(),
            &mut forces,
        );
        let lubrication = match &self.forces.lubrication {
            Some(model) => {
                let radii: Vec<f64> = self.cells.iter().map(|c| c.radius).collect();
                let rmax = radii.iter().cloned().fold(0.0, f64::max);
                Lubrication::new(
                    model,
                    &forces::contacts(&bodies, model.cutoff * rmax),
                    &radii,
                )
            }
            None => Lubrication::default(),
        };
        (forces, torques, lubrication)
    }

    /// The operator of the mobility (`Layer::Double`) or traction (`Layer::Adjoint`)
    /// problem: dense or FMM (see [`Self::fmm`]).
    pub fn operator(
        &self,
        layer: Layer,
        surfaces: &[Surface],
    ) -> Result<Box<dyn LinearOperator>, String> {
        Ok(match self.operator_of(layer, surfaces, None, None)? {
            Operator::Dense(d) => Box::new(d),
            Operator::Fmm(f) => f,
        })
    }

    /// [`Self::operator`] with the FMM operator's own-cell blocks taken from `own` if it holds
    /// them (one quadrature pass serves both layers of a state) and its order check started
    /// at `order` if given (a nearby state's).
    fn operator_of(
        &self,
        layer: Layer,
        surfaces: &[Surface],
        shared: Option<&Shared>,
        order: Option<usize>,
    ) -> Result<Operator, String> {
        let (domain, near) = (self.domain, self.options.near);
        Ok(match self.fmm {
            None => Operator::Dense(layer.assemble_dense(surfaces, domain, near)),
            Some(o) => {
                let prior = Prior {
                    own: shared.map(|s| &s.own),
                    order,
                    near: shared.map(|s| s.near.clone()),
                };
                Operator::Fmm(Box::new(FmmOperator::build_with(
                    layer, surfaces, domain, near, o, prior,
                )?))
            }
        })
    }

    /// Body-to-world rotation of each cell: the frame of its preconditioner block (elastic
    /// cells are the reference mesh rotated; rigid meshes are not rotated).
    fn frames(&self, state: &State) -> Vec<[[f64; 3]; 3]> {
        state
            .cells
            .iter()
            .zip(&self.cells)
            .map(|(s, m)| match m.elastic {
                Some(_) => {
                    let r = s.orientation.to_rotation_matrix();
                    std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)]))
                }
                None => [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            })
            .collect()
    }

    /// The block preconditioner of one problem in the cells' frames, if on, with the close
    /// groups' exact inverses.
    fn block<'a>(
        &'a self,
        layer: Layer,
        frames: &'a [[[f64; 3]; 3]],
        groups: &'a [GroupInverse],
    ) -> Option<GroupedPreconditioner<'a>> {
        self.preconditioner.as_ref().map(|p| GroupedPreconditioner {
            base: BlockPreconditioner {
                block: match layer {
                    Layer::Double => &p.mobility,
                    Layer::Adjoint => &p.traction,
                },
                frames,
            },
            groups,
        })
    }

    /// The groups of cells the preconditioner inverts together: pairs whose surfaces are
    /// closer than [`PAIR_GAP`] times the smallest radius join, closest first, into groups
    /// of at most [`MAX_GROUP`] cells (each cell in one group).
    fn close_groups(&self, surfaces: &[Surface]) -> Vec<Vec<usize>> {
        if self.preconditioner.is_none() {
            return Vec::new();
        }
        let bodies = self.bodies(surfaces);
        let rmin = self
            .cells
            .iter()
            .map(|c| c.radius)
            .fold(f64::INFINITY, f64::min);
        let mut close = forces::contacts(&bodies, PAIR_GAP * rmin);
        close.sort_by(|a, b| a.gap.total_cmp(&b.gap));
        let mut group: Vec<usize> = (0..surfaces.len()).collect();
        let mut members: Vec<Vec<usize>> = (0..surfaces.len()).map(|c| vec![c]).collect();
        for c in close {
            let (gi, gj) = (group[c.i], group[c.j]);
            if gi == gj || members[gi].len() + members[gj].len() > MAX_GROUP {
                continue;
            }
            let moved = std::mem::take(&mut members[gj]);
            for &m in &moved {
                group[m] = gi;
            }
            members[gi].extend(moved);
        }
        members
            .into_iter()
            .filter(|m| m.len() > 1)
            .map(|mut m| {
                m.sort_unstable();
                m
            })
            .collect()
    }

    /// Each group's coupled operator (as `k` applies it, completed) factored, or taken from
    /// `prior` where it holds the same cells' factors.
    fn group_inverses(
        &self,
        surfaces: &[Surface],
        layer: Layer,
        k: &Operator,
        groups: &[Vec<usize>],
        prior: Option<&GroupFactors>,
    ) -> Vec<GroupInverse> {
        let found: Vec<Option<&GroupInverse>> = groups
            .iter()
            .map(|p| prior.and_then(|f| f.find(layer, p)))
            .collect();
        let reused = found.iter().flatten().count();
        let _span =
            tracing::debug_span!("group_inverses", ?layer, groups = groups.len(), reused).entered();
        let off = mobility::offsets(surfaces);
        groups
            .par_iter()
            .zip(&found)
            .map(|(p, found)| {
                if let Some(g) = found {
                    return (*g).clone();
                }
                let inner = k.block_of(surfaces, p);
                let sub: Vec<Surface> = p.iter().map(|&c| surfaces[c].clone()).collect();
                let m = match layer {
                    Layer::Double => mobility::completed_matrix(&sub, &inner),
                    Layer::Adjoint => traction::completed_matrix(&sub, &inner),
                };
                GroupInverse::new(p.iter().map(|&c| 3 * off[c]..3 * off[c + 1]).collect(), &m)
            })
            .collect()
    }

    /// forces -> mobility: the known loads, the lubricating pairs and the mobility solution of
    /// a state (the first stages of a step; also `leuko solve`).
    pub fn solve_mobility(
        &self,
        state: &State,
        surfaces: &[Surface],
    ) -> Result<MobilityStage, RunError> {
        let close = self.close_groups(surfaces);
        self.solve_mobility_from(state, surfaces, &close, None, None, None, None)
            .map(|(stage, _)| stage)
    }

    /// [`Simulation::solve_mobility`] with GMRES started from a guess of the density; `close`:
    /// the state's [`Simulation::close_groups`] (the traction's preconditioner shares them),
    /// factored or taken from `prior`; with the stage, the factors.
    #[allow(clippy::too_many_arguments)]
    fn solve_mobility_from(
        &self,
        state: &State,
        surfaces: &[Surface],
        close: &[Vec<usize>],
        guess: Option<&[f64]>,
        shared: Option<&Shared>,
        order: Option<usize>,
        prior: Option<&GroupFactors>,
    ) -> Result<(MobilityStage, Vec<GroupInverse>), RunError> {
        let time_s = state.time * self.units.time_s;
        let (forces, torques, lubrication) = self.loads(surfaces);
        let k = self
            .operator_of(Layer::Double, surfaces, shared, order)
            .map_err(|reason| RunError::Setup { time_s, reason })?;
        let frames = self.frames(state);
        let groups = self.group_inverses(surfaces, Layer::Double, &k, close, prior);
        let solution = mobility::solve_preconditioned(
            surfaces,
            k.as_dyn(),
            self.domain,
            self.far,
            &forces,
            &torques,
            &lubrication,
            self.block(Layer::Double, &frames, &groups)
                .as_ref()
                .map(|p| p as &dyn LinearOperator),
            guess,
            &self.options,
        )
        .map_err(|source| RunError::Solve { time_s, source })?;
        let stage = MobilityStage {
            solution,
            forces,
            torques,
            lubrication,
            fmm_order: k.fmm_order(),
        };
        Ok((stage, groups))
    }

    /// forces -> mobility -> traction -> deformation target, the solves started from `guess`
    /// (a nearby state's [`Densities`]) if given.
    fn rates(&self, state: &State, guess: Option<&Densities>) -> Result<Rates, RunError> {
        let time_s = state.time * self.units.time_s;
        let surfaces = self.surfaces(state);
        let elastic = self.cells.iter().any(|c| c.elastic.is_some());
        let shared = self.fmm.map(|o| Shared {
            own: OwnBlocks::reusing(
                &surfaces,
                &self.frames(state),
                self.options.near,
                o.points,
                elastic,
                guess.and_then(|g| g.own.as_deref()),
                o.own_reuse,
            ),
            near: std::sync::Arc::new(NearCorrections::new(
                &surfaces,
                self.domain,
                self.options.near,
                o,
                elastic,
            )),
        });
        let orders = guess.map_or([None; 2], |g| g.fmm_orders);
        let close = self.close_groups(&surfaces);
        let prior = guess.and_then(|g| g.groups.as_deref());
        let (
            MobilityStage {
                solution: mob,
                mut forces,
                mut torques,
                lubrication,
                fmm_order: mobility_order,
            },
            mobility_groups,
        ) = self.solve_mobility_from(
            state,
            &surfaces,
            &close,
            guess.map(|g| g.mobility.as_slice()),
            shared.as_ref(),
            orders[0],
            prior,
        )?;
        // The lubrication loads of the solved motions join the known loads for the traction.
        let (velocity, angular) = mob.velocities();
        let pair_forces = lubrication.pair_forces(&velocity, &angular);
        let (lf, lt) = lubrication.loads_of(&pair_forces, forces.len());
        for c in 0..forces.len() {
            forces[c] = add(forces[c], lf[c]);
            torques[c] = add(torques[c], lt[c]);
        }
        let contact_loads = lubrication_surface_loads(&surfaces, &lubrication, &pair_forces);
        let mut target = vec![Vec::new(); self.cells.len()];
        let mut traction_iterations = 0;
        let mut traction = Vec::new();
        let mut traction_order = orders[1];
        let mut traction_groups = Vec::new();
        if elastic {
            let k = self
                .operator_of(Layer::Adjoint, &surfaces, shared.as_ref(), orders[1])
                .map_err(|reason| RunError::Setup { time_s, reason })?;
            let frames = self.frames(state);
            traction_groups = self.group_inverses(&surfaces, Layer::Adjoint, &k, &close, prior);
            let tr = traction::solve_preconditioned(
                &surfaces,
                k.as_dyn(),
                self.far,
                &forces,
                &torques,
                self.block(Layer::Adjoint, &frames, &traction_groups)
                    .as_ref()
                    .map(|p| p as &dyn LinearOperator),
                guess.map(|g| g.traction.as_slice()),
                self.options.gmres,
            )
            .map_err(|source| RunError::Solve { time_s, source })?;
            traction_iterations = tr.gmres.iterations;
            traction_order = k.fmm_order();
            let mut o = 0;
            for (c, (m, s)) in self.cells.iter().zip(&state.cells).enumerate() {
                let n = surfaces[c].len();
                if let Some(e) = &m.elastic {
                    // World -> body frame, equilibrate, map, scale by a / G.
                    let inv = s.orientation.inverse();
                    let mut load: Vec<f64> = tr.traction[3 * o..3 * (o + n)]
                        .chunks(3)
                        .zip(&contact_loads[c])
                        .map(|(f, p)| [f[0] + p[0], f[1] + p[1], f[2] + p[2]])
                        .flat_map(|f| {
                            let v = inv * Vector3::new(f[0], f[1], f[2]);
                            [v[0], v[1], v[2]]
                        })
                        .collect();
                    equilibrate(&e.map.reference, &mut load);
                    let u = e.map.nodal_displacement(&load);
                    target[c] = u.iter().map(|v| v * m.radius / e.modulus).collect();
                }
                o += n;
            }
            traction = tr.traction;
        }
        for (c, (u, w)) in velocity.iter().zip(&angular).enumerate() {
            if u.iter().chain(w).any(|v| !v.is_finite()) {
                return Err(RunError::NonFinite {
                    time_s,
                    cell: c,
                    quantity: "velocity",
                });
            }
        }
        let deformation_rate = self
            .cells
            .iter()
            .zip(&state.cells)
            .zip(&target)
            .map(|((m, s), t)| match &m.elastic {
                None => Vec::new(),
                Some(e) => s
                    .displacement
                    .iter()
                    .zip(t)
                    .map(|(u, t)| e.modulus * (t - u))
                    .collect(),
            })
            .collect();
        Ok(Rates {
            velocity,
            angular,
            target,
            deformation_rate,
            mobility_iterations: mob.gmres.iterations,
            traction_iterations,
            densities: Densities {
                mobility: mob.density,
                traction,
                time: state.time,
                earlier: None,
                fmm_orders: [mobility_order, traction_order],
                own: shared.map(|s| std::sync::Arc::new(s.own)),
                groups: (!close.is_empty()).then(|| {
                    std::sync::Arc::new(GroupFactors {
                        cells: close,
                        mobility: mobility_groups,
                        traction: traction_groups,
                    })
                }),
            },
        })
    }

    /// One evaluation of the step pipeline at `state` (forces, mobility, traction, deformation
    /// target), as a step does it: the GMRES iterations of the mobility and traction solves.
    pub fn solve_state(&self, state: &State) -> Result<StateSolution, RunError> {
        let r = self.rates(state, None)?;
        Ok(StateSolution {
            velocity: r.velocity,
            angular_velocity: r.angular,
            mobility_iterations: r.mobility_iterations,
            traction_iterations: r.traction_iterations,
        })
    }

    /// `state + dt * rates` (positions, orientations; deformation per the update rule).
    fn advance(&self, state: &State, r: &Rates, dt: f64) -> State {
        let cells = state
            .cells
            .iter()
            .zip(&self.cells)
            .enumerate()
            .map(|(c, (s, m))| {
                let rot = UnitQuaternion::from_scaled_axis(Vector3::from(scale(r.angular[c], dt)));
                let displacement = match &m.elastic {
                    None => Vec::new(),
                    Some(e) => {
                        // du/dt = (u_eq - u) / tau with tau = 1 / G (nondimensional).
                        let k = match self.stepping.deformation {
                            DeformationUpdate::Exponential => 1.0 - (-dt * e.modulus).exp(),
                            DeformationUpdate::Explicit => dt * e.modulus,
                        };
                        s.displacement
                            .iter()
                            .zip(&r.target[c])
                            .map(|(u, t)| u + k * (t - u))
                            .collect()
                    }
                };
                CellState {
                    centre: add(s.centre, scale(r.velocity[c], dt)),
                    orientation: rot * s.orientation,
                    displacement,
                }
            })
            .collect();
        State {
            time: state.time + dt,
            cells,
            bonds: state.bonds.clone(),
        }
    }

    /// Heun's corrector: average of the two rates (explicit deformation: of `du/dt` at the two
    /// stages, true Heun; exponential: of the two targets, relaxed exactly).
    fn average(a: &Rates, b: &Rates) -> Rates {
        let mid = |x: &[V3], y: &[V3]| {
            x.iter()
                .zip(y)
                .map(|(p, q)| scale(add(*p, *q), 0.5))
                .collect()
        };
        let mid_fields = |x: &[Vec<f64>], y: &[Vec<f64>]| -> Vec<Vec<f64>> {
            x.iter()
                .zip(y)
                .map(|(p, q)| p.iter().zip(q).map(|(u, v)| 0.5 * (u + v)).collect())
                .collect()
        };
        Rates {
            velocity: mid(&a.velocity, &b.velocity),
            angular: mid(&a.angular, &b.angular),
            target: mid_fields(&a.target, &b.target),
            deformation_rate: mid_fields(&a.deformation_rate, &b.deformation_rate),
            mobility_iterations: a.mobility_iterations + b.mobility_iterations,
            traction_iterations: a.traction_iterations + b.traction_iterations,
            // Only advanced with, never a state's rates: no densities to carry.
            densities: Densities::default(),
        }
    }

    /// Largest step the rates allow: closing at most `gap_fraction` of any gap, and for
    /// explicit deformation at most half the relaxation time.
    fn step_limit(&self, state: &State, r: &Rates) -> f64 {
        let mut dt = self.stepping.dt_max;
        // The same gaps as the overlap guard's (the deformed surfaces).
        let outline = self.outlines(state);
        for (c, (s, m)) in state.cells.iter().zip(&self.cells).enumerate() {
            if self.domain == Domain::Wall {
                let gap = outline[c].low;
                let approach = -r.velocity[c][2];
                if approach > 0.0 {
                    dt = dt.min(self.stepping.gap_fraction * gap / approach);
                }
            }
            for (d, s2) in state.cells.iter().enumerate().skip(c + 1) {
                let sep = dist(s.centre, s2.centre);
                let gap = outline[c].gap(&outline[d]);
                let n = scale(crate::geometry::vec3::sub(s2.centre, s.centre), 1.0 / sep);
                let closing = crate::geometry::vec3::dot(
                    crate::geometry::vec3::sub(r.velocity[c], r.velocity[d]),
                    n,
                );
                if closing > 0.0 {
                    dt = dt.min(self.stepping.gap_fraction * gap / closing);
                }
            }
            if let Some(rep) = &self.forces.colloidal {
                // Explicit repulsion is a spring of stiffness |dF/d eps| on the gap; keep
                // dt below 0.5 / (stiffness x mobility), the mobility across a gap `h` being
                // at most `h / (6 pi a)` (Brenner's near-wall limit; two spheres: the
                // lubricated pair's, below its free value).
                if self.domain == Domain::Wall {
                    let h = s.centre[2] - m.radius;
                    let mob = h.min(m.radius) / (6.0 * std::f64::consts::PI * m.radius * m.radius);
                    dt = dt.min(0.5 / (rep.stiffness(h) * mob).max(1e-300));
                }
                for (s2, m2) in state.cells.iter().zip(&self.cells).skip(c + 1) {
                    let h = dist(s.centre, s2.centre) - m.radius - m2.radius;
                    if h < rep.range() {
                        let a = m.radius.min(m2.radius);
                        let mob = h.min(a) / (3.0 * std::f64::consts::PI * a * a);
                        dt = dt.min(0.5 / (rep.stiffness(h) * mob).max(1e-300));
                    }
                }
            }
            if let (Some(e), DeformationUpdate::Explicit) = (&m.elastic, self.stepping.deformation)
            {
                dt = dt.min(self.stepping.deformation_cfl / e.modulus);
            }
        }
        dt
    }

    /// Each cell's surface for the gap checks: the deformed mesh's nodes for elastic cells, the
    /// sphere for rigid ones.
    fn outlines(&self, state: &State) -> Vec<Outline> {
        state
            .cells
            .iter()
            .zip(&self.cells)
            .map(|(s, m)| {
                let nodes = m.elastic.as_ref().map(|e| {
                    deformed_mesh(&e.map.reference.mesh, m.radius, s)
                        .nodes
                        .iter()
                        .map(|x| crate::geometry::vec3::sub(*x, s.centre))
                        .collect::<Vec<V3>>()
                });
                let (low, reach) = match &nodes {
                    None => (s.centre[2] - m.radius, m.radius),
                    Some(n) => (
                        s.centre[2] + n.iter().map(|x| x[2]).fold(f64::INFINITY, f64::min),
                        n.iter()
                            .map(|x| crate::geometry::vec3::norm(*x))
                            .fold(0.0, f64::max),
                    ),
                };
                Outline {
                    centre: s.centre,
                    radius: m.radius,
                    low,
                    reach,
                    nodes,
                }
            })
            .collect()
    }

    /// Why a state is not physical, if it is not: non-finite values, a surface (the deformed
    /// one for elastic cells) closer to the wall or to another cell than the mesh resolves, or
    /// an elastic cell strained beyond `guards.max_strain`.
    pub fn unphysical(&self, state: &State) -> Option<Failure> {
        let fail = |guard, detail| Some(Failure { guard, detail });
        for (c, s) in state.cells.iter().enumerate() {
            if s.centre
                .iter()
                .chain(&s.displacement)
                .any(|v| !v.is_finite())
            {
                return fail(
                    Guard::NonFinite,
                    format!("cells[{c}] has a non-finite position or displacement"),
                );
            }
        }
        if let Some(f) = self.strained(state) {
            return Some(f);
        }
        let outline = self.outlines(state);
        let l = self.units.length_um;
        for (c, m) in self.cells.iter().enumerate() {
            if self.domain == Domain::Wall && outline[c].low < self.stepping.min_gap * m.radius {
                return fail(Guard::Overlap, format!(
                    "cells[{c}] would come within {:.3} radii of the wall (gap {:.3e} um), below the smallest gap mesh level {} resolves",
                    self.stepping.min_gap,
                    outline[c].low * l,
                    self.level
                ));
            }
            for (d, m2) in self.cells.iter().enumerate().skip(c + 1) {
                let gap = outline[c].gap(&outline[d]);
                if gap < self.stepping.min_gap * m.radius.min(m2.radius) {
                    return fail(Guard::Overlap, format!(
                        "cells[{c}] and cells[{d}] would come within {:.3} radii (gap {:.3e} um), below the smallest gap mesh level {} resolves",
                        self.stepping.min_gap,
                        gap * l,
                        self.level
                    ));
                }
            }
        }
        None
    }

    /// The first elastic cell strained beyond `guards.max_strain`, if any.
    pub fn strained(&self, state: &State) -> Option<Failure> {
        for (c, (s, m)) in state.cells.iter().zip(&self.cells).enumerate() {
            let Some(e) = &m.elastic else { continue };
            let (strain, element) =
                crate::deformation::max_strain(&e.map.reference.mesh, m.radius, &s.displacement);
            if strain > self.stepping.max_strain {
                return Some(Failure {
                    guard: Guard::Strain,
                    detail: format!(
                        "cells[{c}] is strained {strain:.3} at element {element}, beyond guards.max_strain = {} (linear elasticity)",
                        self.stepping.max_strain
                    ),
                });
            }
        }
        None
    }

    /// One trial step of size `dt` from `state`: the new state and its rates, or why not.
    fn trial(&self, state: &State, rates: &Rates, dt: f64) -> Result<(State, Rates), Failure> {
        let mut predicted = None;
        let ahead = rates.densities.guess_at(state.time + dt);
        let next = match self.stepping.scheme {
            Scheme::Euler => self.advance(state, rates, dt),
            Scheme::Heun => {
                let predictor = self.advance(state, rates, dt);
                if let Some(why) = self.unphysical(&predictor) {
                    return Err(why);
                }
                let r2 = self
                    .rates(&predictor, Some(&ahead))
                    .map_err(|e| Failure::of(&e))?;
                let next = self.advance(state, &Self::average(rates, &r2), dt);
                predicted = Some(r2);
                next
            }
        };
        if let Some(why) = self.unphysical(&next) {
            return Err(why);
        }
        // The predictor's densities (at the same time) are the nearer guess.
        let guess = predicted.as_ref().map_or(&ahead, |r2| &r2.densities);
        let mut r = self
            .rates(&next, Some(guess))
            .map_err(|e| Failure::of(&e))?;
        // The next step's predictor is `O(dt)` away: it factors its own groups.
        r.densities.groups = None;
        // The history extrapolates densities only: its own-cell blocks are not kept alive.
        // Two states back (the traction's quadratic guess).
        let two_back = |d: &Densities| Densities {
            own: None,
            ..d.alone()
        };
        r.densities.earlier = Some(Box::new(Densities {
            earlier: rates
                .densities
                .earlier
                .as_deref()
                .map(|e| Box::new(two_back(e))),
            ..two_back(&rates.densities)
        }));
        Ok((next, r))
    }

    /// Run to the end, reporting each accepted step (and the initial state as step 0).
    pub fn run(&self, observers: &mut [&mut dyn Observer]) -> Result<State, RunError> {
        self.run_until(observers, &std::sync::atomic::AtomicBool::new(false))
    }

    /// [`Simulation::run`] that stops after the current step once `stop` is set (SIGINT,
    /// SIGTERM), with [`RunError::Interrupted`].
    pub fn run_until(
        &self,
        observers: &mut [&mut dyn Observer],
        stop: &std::sync::atomic::AtomicBool,
    ) -> Result<State, RunError> {
        self.drive(observers, stop).map(Run::into_state)
    }

    /// Start and step to the end, each report to the observers, stopping after the current
    /// step once `stop` is set.
    pub(crate) fn drive(
        &self,
        observers: &mut [&mut dyn Observer],
        stop: &std::sync::atomic::AtomicBool,
    ) -> Result<Run<'_>, RunError> {
        let (mut run, first) = self.start()?;
        observers.iter_mut().for_each(|o| o.observe(&first));
        while !run.done() {
            if stop.load(std::sync::atomic::Ordering::Relaxed) {
                return Err(run.interrupted());
            }
            if let Some(report) = run.step()? {
                observers.iter_mut().for_each(|o| o.observe(&report));
            }
        }
        Ok(run)
    }

    /// A run at the initial state, and its report (step 0).
    pub fn start(&self) -> Result<(Run<'_>, StepReport), RunError> {
        let mut stats = crate::rolling::RollingStats::default();
        let (state, report) = if self.adhesion.is_some() {
            let (l, report) = self.start_rolling(&mut stats)?;
            (LoopState::Rolling(Box::new(l)), report)
        } else {
            let state = self.initial.clone();
            if let Some(f) = self.unphysical(&state) {
                return Err(RunError::Guard {
                    time_s: state.time * self.units.time_s,
                    step: 0,
                    guard: f.guard,
                    detail: format!("the initial state: {}", f.detail),
                });
            }
            let rates = self.rates(&state, None).map_err(|e| {
                let f = Failure::of(&e);
                RunError::Guard {
                    time_s: state.time * self.units.time_s,
                    step: 0,
                    guard: f.guard,
                    detail: format!("the initial state: {}", f.detail),
                }
            })?;
            let dt = self.step_limit(&state, &rates);
            let report = self.report(0, &state, &rates, 0.0, 0);
            let l = PlainLoop {
                state,
                rates,
                dt,
                step: 0,
            };
            (LoopState::Plain(Box::new(l)), report)
        };
        Ok((
            Run {
                sim: self,
                state,
                stats,
            },
            report,
        ))
    }

    /// A run continued from a saved loop state (a checkpoint of this simulation); `Err` if it
    /// does not fit this simulation (kind of loop, number of cells, mesh).
    pub fn resume(&self, state: LoopState) -> Result<Run<'_>, String> {
        let cells = &state.state().cells;
        if cells.len() != self.cells.len() {
            return Err(format!(
                "the checkpoint has {} cells, the scene {}",
                cells.len(),
                self.cells.len()
            ));
        }
        for (c, (s, m)) in cells.iter().zip(&self.cells).enumerate() {
            let nodes = m
                .elastic
                .as_ref()
                .map_or(0, |e| e.map.reference.mesh.nodes.len());
            if s.displacement.len() != 3 * nodes {
                return Err(format!(
                    "cells[{c}] has {} displacement values in the checkpoint, the scene's mesh {}",
                    s.displacement.len(),
                    3 * nodes
                ));
            }
        }
        let state = match (state, self.adhesion.is_some()) {
            (LoopState::Plain(l), false) => LoopState::Plain(l),
            (LoopState::Rolling(l), true) => LoopState::Rolling(Box::new(self.resume_rolling(*l)?)),
            _ => {
                return Err(
                    "the checkpoint's time loop (adhesive or not) differs from the scene's".into(),
                )
            }
        };
        Ok(Run {
            sim: self,
            state,
            stats: Default::default(),
        })
    }

    /// One accepted step of the plain loop: the step limited by the rates, halved and retried
    /// on an unphysical end state or a failed solve.
    fn step_plain(&self, l: &mut PlainLoop) -> Result<StepReport, RunError> {
        let end = self.stepping.duration;
        let mut dt =
            l.dt.min(self.step_limit(&l.state, &l.rates))
                .min(end - l.state.time);
        let mut rejected = 0;
        let mut reason = String::new();
        let (next, next_rates, used) = loop {
            if dt < self.stepping.dt_min && l.state.time + dt < end * (1.0 - 1e-12) {
                return Err(RunError::StepTooSmall {
                    time_s: l.state.time * self.units.time_s,
                    dt_min_s: self.stepping.dt_min * self.units.time_s,
                    reason,
                });
            }
            match self.trial(&l.state, &l.rates, dt) {
                Ok((s, r)) => break (s, r, dt),
                Err(f) if self.stepping.on_failure == crate::scene::OnFailure::Stop => {
                    return Err(RunError::Guard {
                        time_s: l.state.time * self.units.time_s,
                        step: l.step + 1,
                        guard: f.guard,
                        detail: format!(
                            "{} (a step of {:.3e} s)",
                            f.detail,
                            dt * self.units.time_s
                        ),
                    });
                }
                Err(f) => reason = format!("the {} guard: {}", f.guard, f.detail),
            }
            rejected += 1;
            tracing::trace!(dt, reason = reason.as_str(), "step rejected");
            dt *= 0.5;
        };
        l.state = next;
        l.rates = next_rates;
        l.step += 1;
        tracing::debug!(
            step = l.step,
            time = l.state.time,
            dt = used,
            rejected,
            "step"
        );
        let report = self.report(l.step, &l.state, &l.rates, used, rejected);
        // Grow again after a cut, at most by 2x a step.
        l.dt = (used * 2.0).min(self.stepping.dt_max);
        Ok(report)
    }

    fn report(
        &self,
        step: usize,
        state: &State,
        r: &Rates,
        dt: f64,
        rejected: usize,
    ) -> StepReport {
        let u = self.units;
        StepReport {
            step,
            time_s: state.time * u.time_s,
            dt_s: dt * u.time_s,
            cells: state
                .cells
                .iter()
                .zip(&self.cells)
                .enumerate()
                .map(|(c, (s, m))| self.cell_report(s, m, r.velocity[c], r.angular[c]))
                .collect(),
            mobility_iterations: r.mobility_iterations,
            traction_iterations: r.traction_iterations,
            rejected_steps: rejected,
        }
    }
}

impl Simulation {
    /// A cell's report in physical units from its state and (nondimensional) velocities: the
    /// shape of an elastic cell's deformed mesh, no adhesion.
    pub(crate) fn cell_report(
        &self,
        s: &CellState,
        m: &CellModel,
        velocity: V3,
        angular: V3,
    ) -> CellReport {
        let u = self.units;
        let mesh = m
            .elastic
            .as_ref()
            .map(|e| deformed_mesh(&e.map.reference.mesh, m.radius, s));
        let (aspect_ratio, orientation_deg) = match &mesh {
            None => (1.0, 0.0),
            Some(mesh) => {
                let sh = Shape::of(mesh);
                (sh.aspect_ratio(), sh.orientation_deg())
            }
        };
        let q = s.orientation.quaternion();
        CellReport {
            position_um: s.centre.map(|v| v * u.length_um),
            velocity_um_per_s: velocity.map(|v| v * u.velocity_um_per_s()),
            angular_velocity_rad_per_s: angular.map(|w| w / u.time_s),
            aspect_ratio,
            orientation_deg,
            wall_gap_um: if self.domain == Domain::Wall {
                (s.centre[2] - m.radius) * u.length_um
            } else {
                f64::INFINITY
            },
            radius_um: m.radius * u.length_um,
            orientation: [q.i, q.j, q.k, q.w],
            adhesion: None,
            mesh_nodes_um: mesh.map(|mesh| {
                mesh.nodes
                    .iter()
                    .map(|x| x.map(|v| v * u.length_um))
                    .collect()
            }),
        }
    }

    /// Triangle list (node indices, outward counter-clockwise) of an elastic cell's mesh, for
    /// drawing [`CellReport::mesh_nodes_um`]: each QUAD9 element as 8 triangles.
    pub fn triangles(&self, cell: usize) -> Option<Vec<u32>> {
        let e = self.cells.get(cell)?.elastic.as_ref()?;
        let mut t = Vec::new();
        for el in &e.map.reference.mesh.elements {
            for b in 0..2 {
                for a in 0..2 {
                    let n = |da: usize, db: usize| el[(a + da) + 3 * (b + db)] as u32;
                    t.extend_from_slice(&[n(0, 0), n(1, 0), n(1, 1), n(0, 0), n(1, 1), n(0, 1)]);
                }
            }
        }
        Some(t)
    }
}

/// Cells whose surfaces are closer than this many radii (of the smallest cell) are
/// preconditioned together, in groups of up to [`MAX_GROUP`]: their coupled operator, as the
/// product applies it (`FmmOperator::block_of`, completed), is LU-factored in place of the
/// reference blocks.
///
/// Near-touching cells passing each other in shear are where the reference blocks miss most
/// (their coupling) and where the densities' extrapolation in time fails: on the bench's
/// 400-cell 6.7% scene, 90% of a predictor's traction guess error sat on 2-4 cells of pairs
/// 1.0-1.3 um apart (radius 4 um). There 0.3 (11 pairs) saves as many products as 0.5 (51
/// pairs): the predictor's traction solve 6-7 products -> 4-5, a step 10.0 -> 8.9 s and 11.2
/// -> 9.7 s (alternated runs); exact single-cell blocks (the wall image and the shape
/// included) instead of the reference saved none. A pair costs about 10 ms a layer.
pub const PAIR_GAP: f64 = 0.3;

/// The most cells in one group of [`PAIR_GAP`]. In a 12% suspension of 100 cells (gaps from
/// 0.15 um, radius 4 um; 16-18 groups) groups of up to 3 took 14-17 products a step against
/// 17-20 with pairs and 38-40 with the reference blocks alone (4.2-4.8 s against 5.4-5.8 s
/// and 8.5-10.7 s); up to 4 saved no more products and cost more to factor (a group of `g`
/// cells factors `(18 g L^2)^3 / 3` flops).
pub const MAX_GROUP: usize = 3;

/// The block preconditioner's reference inverses: the completed mobility and traction
/// operators of one isolated unit sphere (free space, uniform mesh) at a mesh level.
pub struct ReferenceInverses {
    pub mobility: BlockInverse,
    pub traction: BlockInverse,
}

impl ReferenceInverses {
    pub fn new(level: usize, near: crate::bie::NearSingular) -> ReferenceInverses {
        let r = [Surface::sphere(level, 1.0, [0.0; 3])];
        let k = mobility::assemble_double_layer(&r, Domain::FreeSpace, near);
        let mob = crate::bie::to_matrix(&mobility::MobilityOperator::new(&r, &k, false));
        let a = traction::assemble_adjoint(&r, Domain::FreeSpace, near);
        let tr = crate::bie::to_matrix(&traction::TractionOperator::new(&r, &a));
        ReferenceInverses {
            mobility: BlockInverse::new(&mob),
            traction: BlockInverse::new(&tr),
        }
    }
}

/// The forces and mobility stages of a step (see [`Simulation::solve_mobility`]).
pub struct MobilityStage {
    pub solution: mobility::MobilitySolution,
    /// Known loads (given, weight, colloidal), without lubrication.
    pub forces: Vec<V3>,
    pub torques: Vec<V3>,
    pub lubrication: Lubrication,
    /// The FMM order the mobility operator accepted (FMM operator only).
    pub fmm_order: Option<usize>,
}

/// A boundary integral operator as built for a state: dense, or FMM (whose accepted order the
/// next state's check starts from).
enum Operator {
    Dense(crate::bie::DenseOperator),
    Fmm(Box<FmmOperator>),
}

impl Operator {
    fn as_dyn(&self) -> &dyn LinearOperator {
        match self {
            Operator::Dense(d) => d,
            Operator::Fmm(f) => f.as_ref(),
        }
    }

    /// The operator on the elements of `cells` alone (see [`FmmOperator::block_of`]).
    fn block_of(&self, surfaces: &[Surface], cells: &[usize]) -> faer::Mat<f64> {
        match self {
            Operator::Fmm(f) => f.block_of(surfaces, cells),
            Operator::Dense(d) => {
                let off = mobility::offsets(surfaces);
                let idx: Vec<usize> = cells
                    .iter()
                    .flat_map(|&c| 3 * off[c]..3 * off[c + 1])
                    .collect();
                faer::Mat::from_fn(idx.len(), idx.len(), |i, j| d.a[idx[i] * d.n + idx[j]])
            }
        }
    }

    fn fmm_order(&self) -> Option<usize> {
        match self {
            Operator::Dense(_) => None,
            Operator::Fmm(f) => Some(f.order()),
        }
    }
}

/// Lubrication forces as surface loads (force per area on the element nearest each contact
/// point): they are the unresolved part of the fluid traction in the gap, so they deform the
/// cells (seed eq. 19: `b_j` of eq. 10 augmented). `pair_forces`: the force on `i` per pair.
fn lubrication_surface_loads(
    surfaces: &[Surface],
    lub: &Lubrication,
    pair_forces: &[V3],
) -> Vec<Vec<V3>> {
    let mut out: Vec<Vec<V3>> = surfaces.iter().map(|s| vec![[0.0; 3]; s.len()]).collect();
    for (p, &f) in lub.pairs.iter().zip(pair_forces) {
        let k = p.contact;
        for (c, side, arm) in [(k.i, 1.0, k.arms[0]), (k.j, -1.0, k.arms[1])] {
            let s = &surfaces[c];
            let x = add(s.centre, scale(k.normal, side * arm));
            let (e, _) = s
                .elements
                .iter()
                .enumerate()
                .map(|(e, g)| (e, dist(g.centre, x)))
                .fold((0, f64::INFINITY), |a, b| if b.1 < a.1 { b } else { a });
            out[c][e] = add(out[c][e], scale(f, side / s.elements[e].area));
        }
    }
    out
}

/// The smallest gap (in radii) to the wall or another cell that a graded mesh of this level
/// resolves. Grading by `s = 1.2 sqrt(gap)` keeps the elements under the gap a fixed fraction of
/// the lubrication width, but stretches the far side by `1/s`; beyond `s = 2 / level` those
/// elements exceed ~0.8 radii and the solve loses its accuracy (measured: level 3 at gap 0.02 a
/// returns a velocity away from the wall for a push towards it). So `gap >= (2 / (1.2 L))^2`:
/// 0.31 a at level 3, 0.043 a at level 8, 0.019 a at level 12. Below it, lubrication and contact
/// forces (not the mesh) must keep surfaces apart.
pub fn resolvable_gap(level: usize) -> f64 {
    (2.0 / (1.2 * level as f64)).powi(2)
}

/// The deformed mesh of an elastic cell: reference nodes (unit sphere) scaled to the radius,
/// displaced in the body frame, rotated into the world and moved to the centre.
pub fn deformed_mesh(reference: &Mesh, radius: f64, s: &CellState) -> Mesh {
    let nodes = reference
        .nodes
        .iter()
        .enumerate()
        .map(|(k, x)| {
            let b = Vector3::new(
                radius * x[0] + s.displacement[3 * k],
                radius * x[1] + s.displacement[3 * k + 1],
                radius * x[2] + s.displacement[3 * k + 2],
            );
            let w = s.orientation * b;
            [s.centre[0] + w[0], s.centre[1] + w[1], s.centre[2] + w[2]]
        })
        .collect();
    Mesh {
        nodes,
        elements: reference.elements.clone(),
    }
}

#[cfg(test)]
mod densities_tests {
    use super::Densities;

    fn at(t: f64, q: impl Fn(f64) -> f64) -> Densities {
        Densities {
            mobility: (0..6).map(|i| q(t) * i as f64).collect(),
            traction: (0..6).map(|i| q(t) - i as f64).collect(),
            time: t,
            ..Densities::default()
        }
    }

    /// The guess is exact for densities linear in time, whatever the step ratio, and is the
    /// densities themselves without a history.
    #[test]
    fn the_guess_extrapolates_linear_densities_exactly() {
        let q = |t: f64| 2.0 - 3.0 * t;
        let mut d = at(0.3, q);
        let alone = d.guess_at(0.45);
        assert_eq!(alone.mobility, d.mobility);
        d.earlier = Some(Box::new(at(0.1, q)));
        let g = d.guess_at(0.45);
        let want = at(0.45, q);
        for (a, b) in g
            .mobility
            .iter()
            .chain(&g.traction)
            .zip(want.mobility.iter().chain(&want.traction))
        {
            assert!((a - b).abs() < 1e-14, "{a} vs {b}");
        }
        assert!(g.earlier.is_none() && g.time == 0.45);
    }

    /// With three states, the traction's guess is exact for densities quadratic in time at
    /// uneven steps; the mobility's stays the linear extrapolation of the last two.
    #[test]
    fn the_traction_guess_extrapolates_quadratic_densities_exactly() {
        let q = |t: f64| 1.0 + 2.0 * t - 5.0 * t * t;
        let mut mid = at(0.3, q);
        mid.earlier = Some(Box::new(at(0.1, q)));
        let mut d = at(0.42, q);
        d.earlier = Some(Box::new(mid));
        let g = d.guess_at(0.6);
        let want = at(0.6, q);
        for (a, b) in g.traction.iter().zip(&want.traction) {
            assert!((a - b).abs() < 1e-13, "traction {a} vs {b}");
        }
        let lin = |t0: f64, t1: f64, t: f64| q(t1) + (t - t1) * (q(t1) - q(t0)) / (t1 - t0);
        for (i, a) in g.mobility.iter().enumerate() {
            let b = lin(0.3, 0.42, 0.6) * i as f64;
            assert!((a - b).abs() < 1e-13, "mobility {a} vs {b}");
        }
        // The quadratic is not the linear guess here (the test can tell them apart).
        assert!((g.traction[0] - lin(0.3, 0.42, 0.6)).abs() > 1e-3);
    }
}

#[cfg(test)]
mod own_reuse_tests {
    use super::*;

    /// Eight elastic cells in wall shear on the FMM operator, own-block reuse at its default
    /// or as given.
    fn sim(reuse: Option<f64>) -> Simulation {
        let mut text = String::from(
            "name = \"reuse\"\n[flow]\nviscosity_pa_s = 1.0e-3\nshear_rate_per_s = 100.0\n\
             [numerics]\nmesh_level = 3\ngmres_tolerance = 1e-4\noperator = \"fmm\"\n",
        );
        if let Some(r) = reuse {
            text += &format!("own_block_reuse = {r}\n");
        }
        text += "[time]\nduration_s = 0.01\n";
        for k in 0..8 {
            let (x, y, z) = (12.0 * (k % 4) as f64, 14.0 * (k / 4) as f64, 6.0 + k as f64);
            text += &format!(
                "[[cells]]\nradius_um = 4.0\ncenter_um = [{x}, {y}, {z}]\nshear_modulus_pa = 1000.0\n"
            );
        }
        Simulation::from_scene(&crate::scene::Scene::parse(&text).unwrap()).unwrap()
    }

    fn computed(r: &Rates) -> usize {
        r.densities.own.as_ref().unwrap().computed
    }

    /// The undeformed cells of the first state share one block; later states reuse blocks;
    /// the motion then differs from the one computed without reuse by less than the GMRES
    /// tolerance allows.
    #[test]
    fn reused_own_blocks_keep_the_motion_within_the_tolerance() {
        let (on, off) = (sim(None), sim(Some(0.0)));
        let r0 = on.rates(&on.initial, None).unwrap();
        assert_eq!(computed(&r0), 1);
        let dt = on.step_limit(&on.initial, &r0);
        let s1 = on.advance(&on.initial, &r0, dt);
        let r1 = on.rates(&s1, Some(&r0.densities)).unwrap();
        let s2 = on.advance(&s1, &r1, dt);
        let r2 = on.rates(&s2, Some(&r1.densities)).unwrap();
        assert!(computed(&r2) < 8, "{} computed", computed(&r2));
        // The same states without reuse.
        let q1 = off.rates(&s1, Some(&r0.densities)).unwrap();
        let q2 = off.rates(&s2, Some(&q1.densities)).unwrap();
        assert_eq!(computed(&q2), 8);
        let diff = |a: &[V3], b: &[V3]| {
            let scale = b.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
            a.iter()
                .flatten()
                .zip(b.iter().flatten())
                .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
                / scale
        };
        let (dv, dw) = (
            diff(&r2.velocity, &q2.velocity),
            diff(&r2.angular, &q2.angular),
        );
        assert!(
            dv < 1e-4 && dw < 1e-4,
            "velocity {dv:e}, angular velocity {dw:e}"
        );
        println!(
            "velocity {dv:e}, angular velocity {dw:e}, computed {}",
            computed(&r2)
        );
    }
}

#[cfg(test)]
mod group_tests {
    use super::*;

    /// Rigid cells of radius 4 um on the FMM operator at the given centres.
    fn sim(centres: &[[f64; 3]]) -> Simulation {
        let mut text = String::from(
            "name = \"groups\"\n[flow]\nviscosity_pa_s = 1.0e-3\nshear_rate_per_s = 100.0\n\
             [numerics]\nmesh_level = 2\noperator = \"fmm\"\n[time]\nduration_s = 0.01\n",
        );
        for c in centres {
            text += &format!("[[cells]]\nradius_um = 4.0\ncenter_um = {c:?}\n");
        }
        Simulation::from_scene(&crate::scene::Scene::parse(&text).unwrap()).unwrap()
    }

    /// Close pairs join closest first into groups of at most `MAX_GROUP` cells, each cell in
    /// one group; cells beyond `PAIR_GAP` radii stay alone.
    #[test]
    fn close_cells_group_closest_first_up_to_the_cap() {
        let gap = |g: f64| 8.0 + g * 4.0;
        // A row of five, gaps 0.2, 0.1, 0.05, 0.25 radii, then one 0.5 radii away.
        let mut x = 0.0;
        let mut centres = vec![[x, 0.0, 10.0]];
        for g in [0.2, 0.1, 0.05, 0.25, 0.5] {
            x += gap(g);
            centres.push([x, 0.0, 10.0]);
        }
        let s = sim(&centres);
        let surfaces = s.surfaces(&s.initial);
        let groups = s.close_groups(&surfaces);
        // 2-3 (0.05) then 1-2 (0.1) make {1, 2, 3}; 0-1 (0.2) and 3-4 (0.25) would make four
        // cells; 4-5 (0.5) is beyond the gap. With pairs only it would be {2, 3} and {0, 1}.
        assert_eq!(MAX_GROUP, 3);
        assert_eq!(groups, vec![vec![1, 2, 3]]);
    }

    /// A state solved from a nearby state's densities takes that state's factors for the
    /// groups of the same cells (both layers' slots; rigid cells: the mobility's) and
    /// factors the others; its motion is a fresh solve's to the tolerance.
    #[test]
    fn a_nearby_state_reuses_the_factors_of_the_same_groups() {
        let gap = |g: f64| 8.0 + g * 4.0;
        let s = sim(&[
            [0.0, 0.0, 10.0],
            [gap(0.1), 0.0, 10.0],
            [30.0, 0.0, 10.0],
            [30.0 + gap(0.25), 0.0, 10.0],
        ]);
        let r0 = s.rates(&s.initial, None).unwrap();
        let f0 = r0.densities.groups.as_deref().unwrap();
        assert_eq!(f0.cells, vec![vec![0, 1], vec![2, 3]]);
        // Nudge the first pair; pull the second apart beyond the pair gap.
        let mut moved = s.initial.clone();
        moved.cells[1].centre[2] += 0.01;
        moved.cells[3].centre[0] += 0.1 * 4.0;
        let r1 = s.rates(&moved, Some(&r0.densities)).unwrap();
        let f1 = r1.densities.groups.as_deref().unwrap();
        assert_eq!(f1.cells, vec![vec![0, 1]]);
        assert!(f1.mobility[0].shares_factors(&f0.mobility[0]));
        // A group of other cells is factored anew.
        let mut other = moved.clone();
        other.cells[3].centre[0] -= 0.1 * 4.0;
        other.cells[1].centre[0] += 0.2 * 4.0;
        let r2 = s.rates(&other, Some(&r1.densities)).unwrap();
        let f2 = r2.densities.groups.as_deref().unwrap();
        assert_eq!(f2.cells, vec![vec![2, 3]]);
        assert!(!f2.mobility[0].shares_factors(&f0.mobility[0]));
        // The reused factors only precondition: the motion is a fresh solve's.
        let fresh = s.rates(&moved, None).unwrap();
        let scale = fresh
            .velocity
            .iter()
            .flatten()
            .fold(0.0f64, |m, v| m.max(v.abs()));
        let tol = s.options.gmres.tolerance;
        for (a, b) in r1
            .velocity
            .iter()
            .flatten()
            .zip(fresh.velocity.iter().flatten())
        {
            assert!((a - b).abs() < 10.0 * tol * scale, "{a} vs {b}");
        }
    }
}
