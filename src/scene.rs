//! Scene files (TOML): the public input format, its validation and the nondimensional setup.
//!
//! Keys carry their unit in the name. Unknown keys are rejected (`deny_unknown_fields`), so a
//! typo never silently becomes a default. Everything here is checked before any numerics run:
//! a bad scene is reported with the file, the key and what is allowed.

pub use crate::bie::far_field::FarPoints;
use crate::bie::NearSingular;
use crate::bie::Surface;
use crate::geometry::vec3::{dist, sub, V3};
use crate::geometry::Mesh;
use crate::green::Domain;
use crate::linalg::GmresOptions;
use crate::mobility::{FarField, MobilityOptions};
use serde::Deserialize;
use std::path::Path;

/// Sane limits: keep a typo from asking for terabytes (6 L^2 elements per cell, dense O(N^2)).
pub const MAX_MESH_LEVEL: usize = 48;
pub const MAX_CELLS: usize = 10_000;
/// The dense operator stores `(3 N)^2` doubles: 30 000 unknowns is 7.2 GB, the most a 24 GB
/// machine should be asked for (until the FMM operator serves larger scenes).
pub const MAX_DENSE_UNKNOWNS: usize = 30_000;
/// The elastic map is dense in `3 (24 L^2 + 2)` nodal unknowns and assembled with a few dense
/// copies: level 10 (7206 unknowns) takes about 3 GB once per run.
pub const MAX_ELASTIC_LEVEL: usize = 10;
/// Coordinates beyond this (um, 1 m) lose the precision the near-field quadrature needs.
pub const MAX_COORDINATE_UM: f64 = 1e6;
/// Cell radii (um): a bacterium to a large egg. Outside, the geometry degenerates in floating
/// point (found by fuzzing: a radius of 1e-320 passed `> 0`).
pub const MIN_RADIUS_UM: f64 = 1e-2;
pub const MAX_RADIUS_UM: f64 = 1e3;
/// A run may not need more than this many steps at its largest step.
pub const MAX_STEPS_AT_DT_MAX: f64 = 1e8;

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    pub name: String,
    /// Base seed of all random streams (adhesion Monte Carlo); the same seed gives the same run.
    #[serde(default)]
    pub seed: u64,
    pub flow: Flow,
    #[serde(default)]
    pub numerics: Numerics,
    pub cells: Vec<CellSpec>,
    /// Interaction and body forces; absent: only each cell's given `force_pn` / `torque_pn_um`
    /// (the validation scenes), present: every term on unless switched off.
    pub forces: Option<ForcesSpec>,
    /// Time stepping (`leuko run`); `leuko solve` ignores it.
    pub time: Option<TimeSpec>,
    /// Receptor-ligand adhesion with the wall and Hertz contact (seed V-VI); absent: none.
    pub adhesion: Option<AdhesionSpec>,
    /// What a run checks at every step, and what it does when a check fails.
    #[serde(default)]
    pub guards: GuardSpec,
}

/// The `[guards]` table. Every step's end state is checked: finite values, converged solves,
/// no surface closer to another or to the wall than the mesh resolves, strain within
/// `max_strain`; and the step may not fall below `time.dt_min_s`.
#[derive(Debug, Deserialize, Clone, Copy)]
#[serde(deny_unknown_fields)]
pub struct GuardSpec {
    /// "retry" (default): a failed step is halved and retried, and the run stops only when the
    /// step falls below `dt_min_s` (naming the last failure); "stop": the run stops at the
    /// first failed step with its diagnosis. Adhesive runs always stop.
    #[serde(default)]
    pub on_failure: OnFailure,
    /// Largest engineering strain `|l/l0 - 1|` of any mesh edge of an elastic cell (default
    /// 0.5). Linear elasticity is a small-strain model; the seed's softest cell (Fig. 4,
    /// G = 0.5 Pa) reaches 0.28, the compliant rolling cell (Fig. 8) 0.09, and beyond ~0.5 the
    /// linear law is no longer a model of a cell.
    #[serde(default = "default_max_strain")]
    pub max_strain: f64,
}

impl Default for GuardSpec {
    fn default() -> Self {
        GuardSpec {
            on_failure: OnFailure::Retry,
            max_strain: default_max_strain(),
        }
    }
}

fn default_max_strain() -> f64 {
    0.5
}

/// What a failed step does (see [`GuardSpec::on_failure`]).
#[derive(Debug, Deserialize, Clone, Copy, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum OnFailure {
    #[default]
    Retry,
    Stop,
}

/// The `[adhesion]` table (seed V-VI and its table of parameters). Every default is the seed's
/// value unless said otherwise; the README's adhesion section gives the reasons.
#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct AdhesionSpec {
    /// Receptors per um^2 of the cell's reference sphere (seed: 20).
    #[serde(default = "default_receptor_density")]
    pub receptor_density_per_um2: f64,
    /// Microvillus length: receptors sit this far out from the cell surface (seed: 175 nm).
    #[serde(default = "default_cell_roughness")]
    pub cell_roughness_nm: f64,
    /// Height of the wall's asperities, on which microvillus tips rest (seed: 50 nm).
    #[serde(default = "default_wall_roughness")]
    pub wall_roughness_nm: f64,
    /// Bond spring constant (pN/nm; 1 pN/nm = 1 dyn/cm; seed: 100 dyn/cm).
    #[serde(default = "default_spring")]
    pub spring_constant_pn_per_nm: f64,
    /// Bond rest length lambda (seed: 30 nm).
    #[serde(default = "default_rest_length")]
    pub equilibrium_length_nm: f64,
    /// Unstressed on-rate of one receptor with ligand in excess (1/s; seed: 365). Exclusive
    /// with `on_rate_um2_per_s`.
    pub k_f0_per_s: Option<f64>,
    /// Two-dimensional on-rate (um^2/s): with it, `k_f0 = on_rate * ligand_density`.
    pub on_rate_um2_per_s: Option<f64>,
    /// Ligand density on the wall (per um^2), needed by `on_rate_um2_per_s`.
    pub ligand_density_per_um2: Option<f64>,
    /// Unstressed off-rate (1/s; seed: 2.4).
    #[serde(default = "default_k_r0")]
    pub k_r0_per_s: f64,
    /// Bell's reactive compliance r0 (nm; seed: 0.39 Angstrom).
    #[serde(default = "default_r0")]
    pub r0_nm: f64,
    /// Temperature (K); default 310 K (body temperature; the seed does not state one).
    #[serde(default = "default_temperature")]
    pub temperature_k: f64,
    /// Formation is tried only where a bond would start within this of its rest length (nm);
    /// default: where the on-rate has fallen to 1e-12 of k_f0 (1.5 nm with the seed's values).
    pub reactive_distance_nm: Option<f64>,
    /// "bell" (default; the seed's eq. 20-21) or "dembo" (Dembo et al. 1988).
    #[serde(default)]
    pub rate_law: RateLawChoice,
    /// Dembo's transition-state spring constant (pN/nm); default half the bond's (a slip bond).
    pub transition_spring_constant_pn_per_nm: Option<f64>,
    /// Height of the ligand binding sites (nm); default `wall_roughness - equilibrium_length`,
    /// so a tip resting on the asperities holds an unstressed bond.
    pub ligand_height_nm: Option<f64>,
    /// Finite ligand sites `[x, y]` (um), one bond each; absent: ligand in excess.
    pub ligand_sites_um: Option<Vec<[f64; 2]>>,
}

/// The bond rate law of the `[adhesion]` table.
#[derive(Debug, Deserialize, Clone, Copy, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum RateLawChoice {
    #[default]
    Bell,
    Dembo,
}

fn default_receptor_density() -> f64 {
    20.0
}
fn default_cell_roughness() -> f64 {
    175.0
}
fn default_wall_roughness() -> f64 {
    50.0
}
fn default_spring() -> f64 {
    100.0
}
fn default_rest_length() -> f64 {
    30.0
}
fn default_k_r0() -> f64 {
    2.4
}
fn default_r0() -> f64 {
    0.039
}
fn default_temperature() -> f64 {
    310.0
}
/// Most receptors a cell may carry (density x area), and most finite ligand sites.
pub const MAX_RECEPTORS: f64 = 1e6;

impl AdhesionSpec {
    /// The unstressed per-receptor on-rate (1/s), resolved.
    pub fn k_f0(&self) -> f64 {
        match (
            self.k_f0_per_s,
            self.on_rate_um2_per_s,
            self.ligand_density_per_um2,
        ) {
            (Some(k), _, _) => k,
            (None, Some(k2), Some(n)) => k2 * n,
            _ => 365.0,
        }
    }

    /// Ligand height (nm), resolved.
    pub fn ligand_height(&self) -> f64 {
        self.ligand_height_nm
            .unwrap_or(self.wall_roughness_nm - self.equilibrium_length_nm)
    }

    fn validate(&self, cells: &[CellSpec]) -> Result<(), String> {
        let positive = |v: f64, key: &str| -> Result<(), String> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("adhesion.{key} must be a positive number, got {v}"))
            }
        };
        positive(self.receptor_density_per_um2, "receptor_density_per_um2")?;
        positive(self.spring_constant_pn_per_nm, "spring_constant_pn_per_nm")?;
        positive(self.equilibrium_length_nm, "equilibrium_length_nm")?;
        positive(self.k_r0_per_s, "k_r0_per_s")?;
        positive(self.temperature_k, "temperature_k")?;
        for (v, key) in [
            (self.cell_roughness_nm, "cell_roughness_nm"),
            (self.wall_roughness_nm, "wall_roughness_nm"),
            (self.r0_nm, "r0_nm"),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("adhesion.{key} must be a number >= 0, got {v}"));
            }
        }
        match (self.k_f0_per_s, self.on_rate_um2_per_s, self.ligand_density_per_um2) {
            (Some(_), Some(_), _) => {
                return Err("adhesion: give either k_f0_per_s or on_rate_um2_per_s (with ligand_density_per_um2), not both".into())
            }
            (_, Some(k), Some(n)) => {
                positive(k, "on_rate_um2_per_s")?;
                positive(n, "ligand_density_per_um2")?;
            }
            (_, Some(_), None) => {
                return Err("adhesion.on_rate_um2_per_s needs adhesion.ligand_density_per_um2".into())
            }
            (_, None, Some(_)) => {
                return Err("adhesion.ligand_density_per_um2 is only used with on_rate_um2_per_s (k_f0_per_s is per receptor with ligand in excess)".into())
            }
            _ => {}
        }
        positive(self.k_f0(), "k_f0_per_s")?;
        if let Some(d) = self.reactive_distance_nm {
            positive(d, "reactive_distance_nm")?;
        }
        if let Some(s) = self.transition_spring_constant_pn_per_nm {
            if !s.is_finite() || s >= self.spring_constant_pn_per_nm {
                return Err(format!("adhesion.transition_spring_constant_pn_per_nm must be finite and below the spring constant ({}), got {s}", self.spring_constant_pn_per_nm));
            }
            if self.rate_law != RateLawChoice::Dembo {
                return Err("adhesion.transition_spring_constant_pn_per_nm is only used with rate_law = \"dembo\"".into());
            }
        }
        let z = self.ligand_height();
        if !(z.is_finite() && z >= 0.0 && z <= self.wall_roughness_nm) {
            return Err(format!("adhesion: the ligand height must be between 0 and wall_roughness_nm ({} nm), got {z} nm (ligand_height_nm, or wall_roughness_nm - equilibrium_length_nm)", self.wall_roughness_nm));
        }
        if let Some(sites) = &self.ligand_sites_um {
            if sites.len() as f64 > MAX_RECEPTORS {
                return Err(format!("adhesion.ligand_sites_um has {} sites, more than the limit of {MAX_RECEPTORS:e}", sites.len()));
            }
            if let Some(k) = sites.iter().position(|p| {
                !(p[0].is_finite()
                    && p[1].is_finite()
                    && p[0].abs() <= MAX_COORDINATE_UM
                    && p[1].abs() <= MAX_COORDINATE_UM)
            }) {
                return Err(format!("adhesion.ligand_sites_um[{k}] must be finite and within {MAX_COORDINATE_UM:e} um"));
            }
        }
        for (i, c) in cells.iter().enumerate() {
            let n =
                self.receptor_density_per_um2 * 4.0 * std::f64::consts::PI * c.radius_um.powi(2);
            if n > MAX_RECEPTORS {
                return Err(format!("adhesion.receptor_density_per_um2 = {} gives cells[{i}] {n:.3e} receptors, more than the limit of {MAX_RECEPTORS:e}", self.receptor_density_per_um2));
            }
        }
        Ok(())
    }
}

/// The `[forces]` table (seed IV-V). Defaults and their reasons are in the README.
#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct ForcesSpec {
    /// Colloidal repulsion (seed eq. 13) cell-wall and cell-cell.
    #[serde(default = "yes")]
    pub colloidal: bool,
    /// `F0` of eq. 13 (pN). With the default length, 50 pN holds a cell's buoyant weight
    /// (0.26 pN) about 0.27 um off the wall and a 30 pN collision at about 50 nm.
    #[serde(default = "default_f0")]
    pub colloidal_f0_pn: f64,
    /// `1/tau` of eq. 13 (nm): the range of the repulsion, the roughness scale (the seed's
    /// 0.5 nm would make the force a stiff spring that the time step must resolve).
    #[serde(default = "default_colloidal_length")]
    pub colloidal_length_nm: f64,
    /// Lubrication between near-touching cells (squeeze and shear).
    #[serde(default = "yes")]
    pub lubrication: bool,
    /// Gap (in units of the pair's mean radius) below which lubrication is added; default
    /// `0.8 / mesh_level` (see `forces::lubrication::default_cutoff`).
    pub lubrication_cutoff: Option<f64>,
    /// Minimum film thickness (nm): the lubrication gap never counts as thinner than this.
    #[serde(default = "default_film")]
    pub film_thickness_nm: f64,
    /// Gravity (m/s^2) along -z; 0 switches gravity and buoyancy off.
    #[serde(default = "default_gravity")]
    pub gravity_m_per_s2: f64,
    /// Fluid density (kg/m^3); the seed's 1 g/cc.
    #[serde(default = "default_fluid_density")]
    pub fluid_density_kg_m3: f64,
}

fn default_f0() -> f64 {
    50.0
}
fn default_colloidal_length() -> f64 {
    50.0
}
fn default_film() -> f64 {
    10.0
}
fn default_gravity() -> f64 {
    9.81
}
fn default_fluid_density() -> f64 {
    1000.0
}

/// Explicit time integrator.
#[derive(Debug, Deserialize, Clone, Copy, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum Scheme {
    /// Forward Euler, first order (the seed's).
    Euler,
    /// Heun's predictor-corrector (explicit trapezoid), second order; the default.
    #[default]
    Heun,
}

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct TimeSpec {
    /// Simulated time (s).
    pub duration_s: f64,
    /// Stop after this many steps if the duration is not reached first (optional).
    pub steps: Option<usize>,
    /// Largest step (s); default `0.05 / shear_rate` (or `duration / 20` if smaller).
    pub dt_max_s: Option<f64>,
    /// Smallest step (s) before a run stops with a diagnosis; default `dt_max * 1e-6`.
    pub dt_min_s: Option<f64>,
    #[serde(default)]
    pub scheme: Scheme,
    /// How elastic relaxation is advanced: "exponential" (default; exact for the step's load,
    /// stable for any step) or "explicit" (with `scheme`; stable only for dt < 2 mu / G).
    #[serde(default)]
    pub deformation: DeformationUpdate,
    /// With adhesion: report (log, summary) once per this interval (s), with the interval's
    /// mean velocity, bonds and contact; default `duration / 2000`. The kinetics take far more
    /// steps than a reader needs.
    pub output_interval_s: Option<f64>,
}

/// How the deformation relaxation `du/dt = (u_eq - u) / tau` is advanced in a step.
#[derive(Debug, Deserialize, Clone, Copy, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum DeformationUpdate {
    #[default]
    Exponential,
    Explicit,
}
#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct Flow {
    /// Fluid viscosity (Pa s); blood plasma is about 1.2e-3, the seed uses water's 1e-3.
    pub viscosity_pa_s: f64,
    /// Wall shear rate (1/s) of the far field `u = (shear_rate * z, 0, 0)`; 0 is quiescent.
    pub shear_rate_per_s: f64,
    /// No-slip plane at z = 0 (default); `false` for an unbounded fluid.
    #[serde(default = "yes")]
    pub wall: bool,
}

fn yes() -> bool {
    true
}

/// How cell meshes are graded towards the nearest surface.
#[derive(Debug, Deserialize, Clone, Copy, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum Grading {
    /// Graded when a cell is within half a radius of the wall or another cell (see
    /// [`grading_factor`]); uniform otherwise.
    #[default]
    Auto,
    /// Graded towards the wall only; the default of `auto` when lubrication is on, whose
    /// correction assumes a mesh that does not resolve the film between cells (see
    /// [`crate::forces::lubrication`]).
    Wall,
    /// Always the uniform cube-sphere.
    None,
}

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct Numerics {
    /// `6 * mesh_level^2` QUAD9 elements per cell.
    #[serde(default = "default_level")]
    pub mesh_level: usize,
    /// Relative residual at which GMRES stops.
    #[serde(default = "default_tolerance")]
    pub gmres_tolerance: f64,
    /// Matrix-vector products a GMRES solve may take before it counts as not converged
    /// (default 1000; the preconditioned solves take 10-40).
    #[serde(default = "default_gmres_max_iterations")]
    pub gmres_max_iterations: usize,
    #[serde(default)]
    pub mesh_grading: Grading,
    /// Near-singular refinement: elements closer than this many element radii are subdivided.
    #[serde(default = "default_near_ratio")]
    pub near_field_ratio: f64,
    /// How the boundary integral operators are applied: "dense" (assembled matrices),
    /// "fmm" (far field by the FMM, near field by a sparse correction) or "auto" (default:
    /// the FMM from [`FMM_CROSSOVER_CELLS`] cells on, or whenever dense would not fit).
    #[serde(default)]
    pub operator: OperatorChoice,
    /// FMM accuracy in digits; default: matched to `gmres_tolerance` (`ceil(-log10 tol)`),
    /// at most 3 with centre points (`bie::far_field::CENTRE_RULE_DIGITS`).
    pub fmm_digits: Option<u32>,
    /// Inexact GMRES (default false): with the FMM operator, a GMRES iteration whose residual
    /// has fallen to `r` asks the far field for only `tolerance / r` relative accuracy (never
    /// looser than 1e-2; `linalg::gmres`), which a lower FMM order gives faster. Off by
    /// default: measured on the 200-cell case it costs more than it saves (README, Many
    /// cells), as the preconditioned, warm-started solves take only 3-6 products.
    #[serde(default)]
    pub fmm_relaxation: bool,
    /// FMM sources per element: "gauss" (the 3x3 rule), "centre" (one point; its one-point
    /// rule beyond the correction radius limits the operator to ~5e-4) or "auto" (default:
    /// centre when `gmres_tolerance >= 1e-4`, gauss for tighter solves).
    #[serde(default)]
    pub far_field_points: FarPointsChoice,
    /// GMRES preconditioner: "block" (each cell's block inverted on a reference sphere, groups
    /// of close cells' coupled operator factored, see `linalg::precondition`), "none", or
    /// "auto" (default: block with the FMM operator at mesh levels up to
    /// [`MAX_PRECONDITIONER_LEVEL`], none with dense).
    #[serde(default)]
    pub preconditioner: PreconditionerChoice,
    /// With the FMM operator, a cell's own blocks (its exact self-interaction) are reused,
    /// turned with the cell, while its shape at the scale of its elements changes by at most
    /// this fraction (`bie::far_field::OwnBlocks`); the blocks' error is then at most this
    /// relative to their largest entry. 0: computed anew for every geometry. Default:
    /// `gmres_tolerance` (the solve cannot tell such a block from the exact one).
    pub own_block_reuse: Option<f64>,
    /// Adhesive scenes: the mobility map is rebuilt once a gap has changed by this fraction
    /// (see `crate::rolling`); default 0.02.
    #[serde(default = "default_map_tolerance")]
    pub map_tolerance: f64,
}

fn default_gmres_max_iterations() -> usize {
    1000
}

/// Sane limit on `numerics.gmres_max_iterations` (each iteration keeps a Krylov vector until
/// the restart).
pub const MAX_GMRES_ITERATIONS: usize = 100_000;

fn default_map_tolerance() -> f64 {
    0.02
}

/// The scene's choice of preconditioner.
#[derive(Debug, Deserialize, Clone, Copy, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum PreconditionerChoice {
    #[default]
    Auto,
    None,
    Block,
}

/// The block preconditioner inverts a dense `18 L^2` square reference block once per run.
pub const MAX_PRECONDITIONER_LEVEL: usize = 16;

/// The scene's choice of FMM source points.
#[derive(Debug, Deserialize, Clone, Copy, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum FarPointsChoice {
    #[default]
    Auto,
    Gauss,
    Centre,
}

/// The operator behind the GMRES solves.
#[derive(Debug, Deserialize, Clone, Copy, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum OperatorChoice {
    #[default]
    Auto,
    Dense,
    Fmm,
}

/// From this many cells on, `operator = "auto"` uses the FMM: the measured crossover of a step
/// evaluation at mesh level 4 with centre points (`cargo run --release --example many_cells`:
/// FMM 1.0 s against dense 1.8 s at 10 cells); with Gauss points the FMM is slower than dense
/// up to about 50 cells (`cargo run --release --example accuracy`).
pub const FMM_CROSSOVER_CELLS: usize = 8;
pub const FMM_CROSSOVER_CELLS_GAUSS: usize = 50;
/// The FMM operator still stores each cell's own block densely: `(18 L^2)^2` doubles a cell and
/// layer (both layers with elastic cells), kept from step to step; at most three states' blocks
/// are alive at once (a Heun step's accepted state, predictor and corrector).
pub const MAX_FMM_BLOCK_BYTES: f64 = 16e9;

impl Numerics {
    /// The FMM source points, resolved.
    pub fn far_points(&self) -> FarPoints {
        match self.far_field_points {
            FarPointsChoice::Gauss => FarPoints::Gauss,
            FarPointsChoice::Centre => FarPoints::Centre,
            FarPointsChoice::Auto if self.gmres_tolerance >= 1e-4 => FarPoints::Centre,
            FarPointsChoice::Auto => FarPoints::Gauss,
        }
    }

    /// Whether a scene of `cells` cells runs on the FMM operator.
    pub fn uses_fmm(&self, cells: usize) -> bool {
        match self.operator {
            OperatorChoice::Dense => false,
            OperatorChoice::Fmm => true,
            OperatorChoice::Auto => {
                let crossover = match self.far_points() {
                    FarPoints::Centre => FMM_CROSSOVER_CELLS,
                    FarPoints::Gauss => FMM_CROSSOVER_CELLS_GAUSS,
                };
                cells >= crossover
                    || 3 * 6 * self.mesh_level * self.mesh_level * cells > MAX_DENSE_UNKNOWNS
            }
        }
    }
}

fn default_level() -> usize {
    4
}
fn default_tolerance() -> f64 {
    1e-8
}
fn default_near_ratio() -> f64 {
    NearSingular::default().ratio
}

impl Default for Numerics {
    fn default() -> Self {
        Numerics {
            mesh_level: default_level(),
            gmres_tolerance: default_tolerance(),
            gmres_max_iterations: default_gmres_max_iterations(),
            fmm_relaxation: false,
            mesh_grading: Grading::Auto,
            near_field_ratio: default_near_ratio(),
            operator: OperatorChoice::Auto,
            fmm_digits: None,
            own_block_reuse: None,
            far_field_points: FarPointsChoice::Auto,
            preconditioner: PreconditionerChoice::Auto,
            map_tolerance: default_map_tolerance(),
        }
    }
}

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct CellSpec {
    pub radius_um: f64,
    pub center_um: [f64; 3],
    /// External force on the cell (pN).
    #[serde(default)]
    pub force_pn: [f64; 3],
    /// External torque about the cell centre (pN um).
    #[serde(default)]
    pub torque_pn_um: [f64; 3],
    /// Shear modulus (Pa) of a linear elastic cell; absent: a rigid cell.
    pub shear_modulus_pa: Option<f64>,
    /// Poisson ratio of an elastic cell; default 0.33 (the seed's), allowed (-1, 0.5).
    pub poisson_ratio: Option<f64>,
    /// Cell density (kg/m^3) for gravity and buoyancy; default the seed's 1.05 g/cc.
    pub density_kg_m3: Option<f64>,
}

impl CellSpec {
    /// Poisson ratio, defaulted.
    pub fn nu(&self) -> f64 {
        self.poisson_ratio.unwrap_or(0.33)
    }
    /// Density, defaulted (kg/m^3).
    pub fn density(&self) -> f64 {
        self.density_kg_m3.unwrap_or(1050.0)
    }
}

/// A scene that could not be read or is not physical.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {message}")]
pub struct SceneError {
    pub path: String,
    pub message: String,
}

impl Scene {
    /// Read and validate a scene file.
    pub fn load(path: &Path) -> Result<Scene, SceneError> {
        let err = |message: String| SceneError {
            path: path.display().to_string(),
            message,
        };
        let text =
            std::fs::read_to_string(path).map_err(|e| err(format!("cannot read the file: {e}")))?;
        let scene = Scene::parse(&text).map_err(err)?;
        Ok(scene)
    }

    /// Parse and validate scene text; the error is one line naming the key and the problem.
    pub fn parse(text: &str) -> Result<Scene, String> {
        let scene: Scene = toml::from_str(text).map_err(|e| {
            let msg = e.message().to_string();
            match e.span() {
                Some(span) => {
                    // Name the line and quote it, so the key is in the message even when the
                    // parser's own text only names a type.
                    let start = span.start.min(text.len());
                    let line = text[..start].matches('\n').count() + 1;
                    let quoted = text.lines().nth(line - 1).unwrap_or("").trim();
                    if quoted.is_empty() {
                        format!("line {line}: {msg}")
                    } else {
                        format!("line {line} (`{quoted}`): {msg}")
                    }
                }
                None => msg,
            }
        })?;
        scene.validate()?;
        Ok(scene)
    }

    fn validate(&self) -> Result<(), String> {
        let f = &self.flow;
        if !(f.viscosity_pa_s.is_finite() && f.viscosity_pa_s > 0.0) {
            return Err(format!(
                "flow.viscosity_pa_s must be a positive number, got {}",
                f.viscosity_pa_s
            ));
        }
        if !f.shear_rate_per_s.is_finite() {
            return Err(format!(
                "flow.shear_rate_per_s must be finite, got {}",
                f.shear_rate_per_s
            ));
        }
        let n = &self.numerics;
        if !(1..=MAX_MESH_LEVEL).contains(&n.mesh_level) {
            return Err(format!(
                "numerics.mesh_level must be between 1 and {MAX_MESH_LEVEL}, got {}",
                n.mesh_level
            ));
        }
        if !(1..=MAX_GMRES_ITERATIONS).contains(&n.gmres_max_iterations) {
            return Err(format!(
                "numerics.gmres_max_iterations must be between 1 and {MAX_GMRES_ITERATIONS}, got {}",
                n.gmres_max_iterations
            ));
        }
        let g = &self.guards;
        if !(g.max_strain.is_finite() && g.max_strain > 0.0) {
            return Err(format!(
                "guards.max_strain must be a positive number, got {}",
                g.max_strain
            ));
        }
        if !(n.gmres_tolerance > 0.0 && n.gmres_tolerance < 1.0) {
            return Err(format!(
                "numerics.gmres_tolerance must be in (0, 1), got {}",
                n.gmres_tolerance
            ));
        }
        if !(n.near_field_ratio.is_finite() && (1.0..=50.0).contains(&n.near_field_ratio)) {
            return Err(format!(
                "numerics.near_field_ratio must be between 1 and 50, got {}",
                n.near_field_ratio
            ));
        }
        if !(n.map_tolerance > 0.0 && n.map_tolerance <= 1.0) {
            return Err(format!(
                "numerics.map_tolerance must be in (0, 1], got {}",
                n.map_tolerance
            ));
        }
        if self.cells.is_empty() {
            return Err("the scene has no [[cells]]".into());
        }
        if self.cells.len() > MAX_CELLS {
            return Err(format!(
                "{} cells is more than the limit of {MAX_CELLS}",
                self.cells.len()
            ));
        }
        if n.preconditioner == PreconditionerChoice::Block
            && n.mesh_level > MAX_PRECONDITIONER_LEVEL
        {
            return Err(format!(
                "numerics.preconditioner = \"block\" needs mesh_level <= {MAX_PRECONDITIONER_LEVEL} (a dense reference block of 18 L^2 unknowns), got {}",
                n.mesh_level
            ));
        }
        if let Some(r) = n.own_block_reuse {
            if !(0.0..=0.1).contains(&r) {
                return Err(format!(
                    "numerics.own_block_reuse must be in [0, 0.1] (a relative shape change; 0 turns reuse off), got {r}"
                ));
            }
        }
        if let Some(d) = n.fmm_digits {
            if !(2..=10).contains(&d) {
                return Err(format!(
                    "numerics.fmm_digits must be between 2 and 10, got {d}"
                ));
            }
        }
        let unknowns = 3 * 6 * n.mesh_level * n.mesh_level * self.cells.len();
        // Three states' blocks of one layer, or two with elastic cells: the most, as cells of
        // one shape share theirs and most are kept from state to state.
        let copies = if self.cells.iter().any(|c| c.shear_modulus_pa.is_some()) {
            6.0
        } else {
            3.0
        };
        let block_bytes = copies
            * 8.0
            * ((3 * 6 * n.mesh_level * n.mesh_level) as f64).powi(2)
            * self.cells.len() as f64;
        if n.uses_fmm(self.cells.len()) && block_bytes > MAX_FMM_BLOCK_BYTES {
            return Err(format!(
                "{} cells at numerics.mesh_level = {} need {:.1} GB for the cells' own blocks of the FMM operator (limit {:.0} GB): lower mesh_level or the number of cells",
                self.cells.len(),
                n.mesh_level,
                block_bytes / 1e9,
                MAX_FMM_BLOCK_BYTES / 1e9
            ));
        }
        if !n.uses_fmm(self.cells.len()) && unknowns > MAX_DENSE_UNKNOWNS {
            return Err(format!(
                "{} cells at numerics.mesh_level = {} give {unknowns} unknowns; the dense operator allows {MAX_DENSE_UNKNOWNS} ({:.1} GB): lower mesh_level or the number of cells, or set numerics.operator = \"fmm\"",
                self.cells.len(),
                n.mesh_level,
                8.0 * (MAX_DENSE_UNKNOWNS as f64).powi(2) / 1e9
            ));
        }
        for (i, c) in self.cells.iter().enumerate() {
            if !(c.radius_um.is_finite() && c.radius_um > 0.0) {
                return Err(format!(
                    "cells[{i}].radius_um must be a positive number, got {}",
                    c.radius_um
                ));
            }
            if !(MIN_RADIUS_UM..=MAX_RADIUS_UM).contains(&c.radius_um) {
                return Err(format!(
                    "cells[{i}].radius_um must be between {MIN_RADIUS_UM} and {MAX_RADIUS_UM} um, got {}",
                    c.radius_um
                ));
            }
            for (key, v) in [
                ("center_um", c.center_um),
                ("force_pn", c.force_pn),
                ("torque_pn_um", c.torque_pn_um),
            ] {
                if v.iter().any(|x| !x.is_finite()) {
                    return Err(format!("cells[{i}].{key} must be finite, got {v:?}"));
                }
            }
            if f.wall && c.center_um[2] - c.radius_um <= 0.0 {
                return Err(format!(
                    "cells[{i}] (center z = {} um, radius {} um) reaches below the wall at z = 0: the centre must be higher than the radius",
                    c.center_um[2], c.radius_um
                ));
            }
        }
        let r0 = self.cells[0].radius_um;
        for (i, c) in self.cells.iter().enumerate() {
            let ratio = c.radius_um / r0;
            if !(1e-3..=1e3).contains(&ratio) {
                return Err(format!(
                    "cells[{i}].radius_um = {} is {ratio:.3e} times cells[0]'s: radii must be within a factor 1000 of each other",
                    c.radius_um
                ));
            }
            if c.center_um.iter().any(|v| v.abs() > MAX_COORDINATE_UM) {
                return Err(format!(
                    "cells[{i}].center_um {:?} is beyond {MAX_COORDINATE_UM:e} um from the origin",
                    c.center_um
                ));
            }
            if c.shear_modulus_pa.is_some() && self.numerics.mesh_level > MAX_ELASTIC_LEVEL {
                return Err(format!(
                    "cells[{i}] is elastic: numerics.mesh_level must be at most {MAX_ELASTIC_LEVEL} for elastic cells (the dense elastic map), got {}",
                    self.numerics.mesh_level
                ));
            }
            if let Some(g) = c.shear_modulus_pa {
                if !(g.is_finite() && g > 0.0) {
                    return Err(format!(
                        "cells[{i}].shear_modulus_pa must be a positive number, got {g}"
                    ));
                }
            }
            if let Some(nu) = c.poisson_ratio {
                if c.shear_modulus_pa.is_none() {
                    return Err(format!("cells[{i}].poisson_ratio is set but shear_modulus_pa is not: a rigid cell has no Poisson ratio"));
                }
                if !(nu > -1.0 && nu < 0.5) {
                    return Err(format!(
                        "cells[{i}].poisson_ratio must be in (-1, 0.5), got {nu}"
                    ));
                }
            }
        }
        for (i, c) in self.cells.iter().enumerate() {
            if let Some(rho) = c.density_kg_m3 {
                if !(rho.is_finite() && rho > 0.0 && rho < 1e5) {
                    return Err(format!(
                        "cells[{i}].density_kg_m3 must be a positive number below 1e5, got {rho}"
                    ));
                }
            }
        }
        if let Some(fs) = &self.forces {
            for (key, v, lo, hi) in [
                ("colloidal_f0_pn", fs.colloidal_f0_pn, 0.0, 1e9),
                ("colloidal_length_nm", fs.colloidal_length_nm, 1e-3, 1e4),
                ("film_thickness_nm", fs.film_thickness_nm, 1e-3, 1e4),
                ("gravity_m_per_s2", fs.gravity_m_per_s2, 0.0, 1e4),
                ("fluid_density_kg_m3", fs.fluid_density_kg_m3, 1e-3, 1e5),
            ] {
                if !(v.is_finite() && v >= lo && v <= hi) {
                    return Err(format!(
                        "forces.{key} must be a number in [{lo:e}, {hi:e}], got {v}"
                    ));
                }
            }
            if let Some(c) = fs.lubrication_cutoff {
                if !(c.is_finite() && c > 0.0 && c <= 2.0) {
                    return Err(format!(
                        "forces.lubrication_cutoff must be in (0, 2] (gap over mean radius), got {c}"
                    ));
                }
            }
        }
        if let Some(t) = &self.time {
            if !(t.duration_s.is_finite() && t.duration_s > 0.0 && t.duration_s <= 1e6) {
                return Err(format!(
                    "time.duration_s must be a positive number of at most 1e6 s, got {}",
                    t.duration_s
                ));
            }
            for (key, v) in [("dt_max_s", t.dt_max_s), ("dt_min_s", t.dt_min_s)] {
                if let Some(v) = v {
                    if !(v.is_finite() && v > 0.0) {
                        return Err(format!("time.{key} must be a positive number, got {v}"));
                    }
                }
            }
            if let Some(dt) = t.dt_max_s {
                if dt < 1e-15 || t.duration_s / dt > MAX_STEPS_AT_DT_MAX {
                    return Err(format!(
                        "time.dt_max_s = {dt:e} s would need at least {:.1e} steps for duration_s = {}: at most {MAX_STEPS_AT_DT_MAX:e}, and dt_max_s >= 1e-15",
                        t.duration_s / dt,
                        t.duration_s
                    ));
                }
            }
            if let Some(o) = t.output_interval_s {
                if !(o.is_finite() && o > 0.0 && t.duration_s / o <= 1e7) {
                    return Err(format!("time.output_interval_s must be positive and give at most 1e7 samples of duration_s, got {o}"));
                }
            }
            if let (Some(a), Some(b)) = (t.dt_min_s, t.dt_max_s) {
                if a > b {
                    return Err(format!(
                        "time.dt_min_s ({a}) is larger than time.dt_max_s ({b})"
                    ));
                }
            }
        }
        // Overlap: sort by x so the check is O(n log n)-ish for spread-out suspensions.
        let mut order: Vec<usize> = (0..self.cells.len()).collect();
        order.sort_by(|&a, &b| self.cells[a].center_um[0].total_cmp(&self.cells[b].center_um[0]));
        let rmax = self.cells.iter().map(|c| c.radius_um).fold(0.0, f64::max);
        for (k, &a) in order.iter().enumerate() {
            for &b in &order[k + 1..] {
                let (ca, cb) = (&self.cells[a], &self.cells[b]);
                if cb.center_um[0] - ca.center_um[0] > 2.0 * rmax {
                    break;
                }
                let d = dist(ca.center_um, cb.center_um);
                if d <= ca.radius_um + cb.radius_um {
                    let (i, j) = (a.min(b), a.max(b));
                    return Err(format!(
                        "cells[{i}] and cells[{j}] overlap: centres {d:.4} um apart, radii {} + {} um",
                        self.cells[i].radius_um, self.cells[j].radius_um
                    ));
                }
            }
        }
        if let Some(a) = &self.adhesion {
            a.validate(&self.cells)?;
            if !self.flow.wall {
                return Err(
                    "[adhesion] needs the wall (flow.wall = true): ligands are on the wall".into(),
                );
            }
        }
        Ok(())
    }
}

/// Scales between the scene's physical units and the solver's nondimensional ones: length `a`
/// (the first cell's radius), time `1/shear_rate` (1 s when quiescent), stress
/// `mu * shear_rate`. In these units the viscosity is 1 and the shear rate 1 (or 0).
#[derive(Clone, Copy, Debug)]
pub struct Units {
    pub length_um: f64,
    pub time_s: f64,
    pub viscosity_pa_s: f64,
}

impl Units {
    pub fn of(scene: &Scene) -> Units {
        let g = scene.flow.shear_rate_per_s.abs();
        Units {
            length_um: scene.cells[0].radius_um,
            time_s: if g > 0.0 { 1.0 / g } else { 1.0 },
            viscosity_pa_s: scene.flow.viscosity_pa_s,
        }
    }
    /// um/s per unit velocity.
    pub fn velocity_um_per_s(&self) -> f64 {
        self.length_um / self.time_s
    }
    /// pN per unit force: Pa s * um/s * um = 1e-12 N.
    pub fn force_pn(&self) -> f64 {
        self.viscosity_pa_s * self.velocity_um_per_s() * self.length_um
    }
    /// pN um per unit torque.
    pub fn torque_pn_um(&self) -> f64 {
        self.force_pn() * self.length_um
    }
}

/// Mesh grading factor for a cell whose nearest surface is `gap` away (in cell radii):
/// `s = min(1, 1.2 sqrt(gap / a))`. The lubrication region under a sphere has width
/// ~ `sqrt(2 a gap)`, so element size there should shrink like `sqrt(gap)`; the constant 1.2 is
/// the measured best for Brenner's lambda over gaps 0.03-0.8 a at level 8
/// (`cargo run --release --example grading`).
/// Cells farther than this (in radii) from every surface keep the uniform mesh: above it the
/// uniform mesh is already within 1e-3 and grading would only coarsen the far side.
pub const GRADING_GAP: f64 = 0.3;

pub fn grading_factor(gap: f64) -> f64 {
    // Floored: touching surfaces (gap rounded to 0) must not produce a degenerate map.
    if gap >= GRADING_GAP {
        return 1.0;
    }
    (1.2 * gap.max(0.0).sqrt()).clamp(1e-3, 1.0)
}

/// Mesh of sphere `i` among spheres at `centres` with `radii`: graded towards its nearest
/// surface (the wall or another cell) when `grading` is auto (see [`grading_factor`]).
pub fn sphere_mesh(
    i: usize,
    centres: &[V3],
    radii: &[f64],
    domain: Domain,
    level: usize,
    grading: Grading,
) -> Mesh {
    let (c, r) = (centres[i], radii[i]);
    let mut best = (f64::INFINITY, [0.0, 0.0, -1.0]);
    if domain == Domain::Wall {
        best = ((c[2] - r) / r, [0.0, 0.0, -1.0]);
    }
    for j in 0..centres.len() {
        if j != i && grading == Grading::Auto {
            let gap = (dist(c, centres[j]) - r - radii[j]) / r;
            if gap < best.0 {
                best = (gap, sub(centres[j], c));
            }
        }
    }
    let s = match grading {
        Grading::Auto | Grading::Wall => grading_factor(best.0),
        Grading::None => 1.0,
    };
    Mesh::sphere_graded(level, r, c, best.1, s)
}

/// The nondimensional problem of a scene's initial state.
pub struct Setup {
    pub units: Units,
    pub domain: Domain,
    pub far: FarField,
    pub surfaces: Vec<Surface>,
    pub forces: Vec<V3>,
    pub torques: Vec<V3>,
    pub options: MobilityOptions,
}

impl Setup {
    pub fn new(scene: &Scene) -> Setup {
        let units = Units::of(scene);
        let domain = if scene.flow.wall {
            Domain::Wall
        } else {
            Domain::FreeSpace
        };
        let shear = if scene.flow.shear_rate_per_s == 0.0 {
            0.0
        } else {
            scene.flow.shear_rate_per_s.signum()
        };
        let l = units.length_um;
        let centres: Vec<V3> = scene
            .cells
            .iter()
            .map(|c| c.center_um.map(|v| v / l))
            .collect();
        let radii: Vec<f64> = scene.cells.iter().map(|c| c.radius_um / l).collect();
        let surfaces = (0..centres.len())
            .map(|i| {
                let mesh = sphere_mesh(
                    i,
                    &centres,
                    &radii,
                    domain,
                    scene.numerics.mesh_level,
                    scene.numerics.mesh_grading,
                );
                Surface::new(mesh, centres[i])
            })
            .collect();
        let forces = scene
            .cells
            .iter()
            .map(|c| c.force_pn.map(|v| v / units.force_pn()))
            .collect();
        let torques = scene
            .cells
            .iter()
            .map(|c| c.torque_pn_um.map(|v| v / units.torque_pn_um()))
            .collect();
        let options = MobilityOptions {
            gmres: GmresOptions {
                tolerance: scene.numerics.gmres_tolerance,
                max_iterations: scene.numerics.gmres_max_iterations,
                relax: scene.numerics.fmm_relaxation,
                ..GmresOptions::default()
            },
            near: NearSingular {
                ratio: scene.numerics.near_field_ratio,
                ..NearSingular::default()
            },
            deflate: false,
        };
        Setup {
            units,
            domain,
            far: FarField { shear_rate: shear },
            surfaces,
            forces,
            torques,
            options,
        }
    }
}

/// `n` non-overlapping centres (um) uniformly at random in the box `lo..hi` (centre
/// coordinates), at least `radius + gap / 2` from each other's surfaces, by seeded random
/// sequential addition (`Err` if the box is too full after many tries).
pub fn random_centres(
    n: usize,
    radius: f64,
    gap: f64,
    lo: V3,
    hi: V3,
    seed: u64,
) -> Result<Vec<V3>, String> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(seed);
    let mut out: Vec<V3> = Vec::with_capacity(n);
    let mut tries = 0usize;
    while out.len() < n {
        tries += 1;
        if tries > 1000 * n + 10_000 {
            return Err(format!(
                "could place only {} of {n} cells of radius {radius} um in the box",
                out.len()
            ));
        }
        let x: V3 = std::array::from_fn(|d| rng.random_range(lo[d]..=hi[d]));
        if out.iter().all(|y| dist(x, *y) >= 2.0 * radius + gap) {
            out.push(x);
        }
    }
    Ok(out)
}
