//! Batches of stochastic realizations of a scene (`leuko batch`): parameter sweeps, seeds
//! derived from the realization's index (never from the shard), atomic per-realization
//! results, and the merge into `results.csv` and `summary.json` with Wilson intervals.
//!
//! A batch file names a base scene, the realizations per parameter point, the swept
//! parameters (a product of lists), parameters drawn at random per realization (uniform
//! ranges) and the capture outcome. Parameters are dotted paths into the scene file:
//! `flow.shear_rate_per_s`, `cells.1.center_um.2` (the second cell's height),
//! `adhesion.receptor_density_per_um2`.
//!
//! Realization `i` is replicate `i % realizations` of point `i / realizations`, with seed
//! `splitmix64(base_seed ^ splitmix64(i)) >> 1` (63 bits, a TOML integer): any split of the indices (threads, shards, MPI ranks,
//! interrupted and resumed runs) runs the same realizations with the same seeds, and the merged
//! CSV is byte-identical.

pub mod merge;
pub mod run;

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The batch file.
#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct BatchSpec {
    /// Base scene file, relative to the batch file.
    pub scene: PathBuf,
    /// Realizations per parameter point.
    pub realizations: usize,
    /// Base seed; default the scene's.
    pub seed: Option<u64>,
    /// Swept parameters: each a list of values; the points are their product (in the file's
    /// order, the last varying fastest).
    #[serde(default)]
    pub sweep: BTreeMap<String, Vec<f64>>,
    /// Parameters drawn uniformly in `[lo, hi]` per realization.
    #[serde(default)]
    pub random: BTreeMap<String, [f64; 2]>,
    pub outcome: OutcomeSpec,
}

/// What counts as a capture.
#[derive(Debug, Deserialize, Serialize, Clone, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct OutcomeSpec {
    /// The cell whose capture is scored.
    #[serde(default = "one")]
    pub cell: usize,
    /// Capture position is measured from this cell, in cell diameters along x.
    #[serde(default)]
    pub reference_cell: usize,
    /// Captured: bonded and slower than this (x velocity, um/s)...
    #[serde(default = "default_capture_velocity")]
    pub velocity_um_per_s: f64,
    /// ...for at least this long (s).
    #[serde(default = "default_capture_duration")]
    pub duration_s: f64,
}

fn one() -> usize {
    1
}
fn default_capture_velocity() -> f64 {
    10.0
}
fn default_capture_duration() -> f64 {
    0.01
}

/// Most realizations a batch may ask for.
pub const MAX_REALIZATIONS: usize = 10_000_000;

/// A batch resolved against its base scene: every realization's parameters are known.
#[derive(Debug, Serialize, Deserialize, Clone, PartialEq)]
pub struct Plan {
    /// The base scene's text (TOML).
    pub scene: String,
    pub base_seed: u64,
    pub realizations: usize,
    /// Swept names and the point values (one row per point).
    pub swept: Vec<String>,
    pub points: Vec<Vec<f64>>,
    /// Random names and ranges.
    pub random: Vec<(String, [f64; 2])>,
    pub outcome: OutcomeSpec,
}

/// One realization's identity.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Realization {
    pub index: usize,
    pub point: usize,
    pub replicate: usize,
    pub seed: u64,
    /// Every parameter's value (swept, then random), by name.
    pub parameters: Vec<(String, f64)>,
}

/// SplitMix64: a bijective mixer, so distinct indices give distinct, uncorrelated seeds.
pub fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

impl Plan {
    /// Read and resolve a batch file; the error names the file and the problem.
    pub fn load(path: &Path) -> Result<Plan, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("{}: cannot read the file: {e}", path.display()))?;
        let spec: BatchSpec =
            toml::from_str(&text).map_err(|e| format!("{}: {}", path.display(), e.message()))?;
        let scene_path = path.parent().unwrap_or(Path::new(".")).join(&spec.scene);
        let scene = std::fs::read_to_string(&scene_path).map_err(|e| {
            format!(
                "{}: scene = {:?}: cannot read {}: {e}",
                path.display(),
                spec.scene,
                scene_path.display()
            )
        })?;
        Plan::new(&spec, scene).map_err(|e| format!("{}: {e}", path.display()))
    }

    pub fn new(spec: &BatchSpec, scene: String) -> Result<Plan, String> {
        let base =
            crate::scene::Scene::parse(&scene).map_err(|e| format!("the base scene: {e}"))?;
        if base.time.is_none() {
            return Err("the base scene needs a [time] table".into());
        }
        if spec.realizations == 0 {
            return Err("realizations must be at least 1".into());
        }
        let mut points: Vec<Vec<f64>> = vec![Vec::new()];
        for (name, values) in &spec.sweep {
            if values.is_empty() || values.iter().any(|v| !v.is_finite()) {
                return Err(format!(
                    "sweep.{name:?} must be a non-empty list of numbers"
                ));
            }
            points = points
                .into_iter()
                .flat_map(|p| {
                    values.iter().map(move |&v| {
                        let mut q = p.clone();
                        q.push(v);
                        q
                    })
                })
                .collect();
        }
        let total = points.len().saturating_mul(spec.realizations);
        if total > MAX_REALIZATIONS {
            return Err(format!(
                "{total} realizations is more than the limit of {MAX_REALIZATIONS}"
            ));
        }
        for (name, [lo, hi]) in &spec.random {
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(format!("random.{name:?} must be [lo, hi] with lo <= hi"));
            }
        }
        let n_cells = base.cells.len();
        let o = &spec.outcome;
        if o.cell >= n_cells || o.reference_cell >= n_cells {
            return Err(format!(
                "outcome.cell and outcome.reference_cell must be below the scene's {n_cells} cells"
            ));
        }
        if !(o.velocity_um_per_s.is_finite() && o.duration_s.is_finite() && o.duration_s >= 0.0) {
            return Err("outcome.velocity_um_per_s and outcome.duration_s must be finite".into());
        }
        let plan = Plan {
            base_seed: spec.seed.unwrap_or(base.seed),
            realizations: spec.realizations,
            swept: spec.sweep.keys().cloned().collect(),
            points,
            random: spec.random.iter().map(|(k, v)| (k.clone(), *v)).collect(),
            outcome: o.clone(),
            scene,
        };
        // Every parameter must name a number in the scene, and every point must be a valid
        // scene: check the first replicate of each point now, not an hour into the batch.
        for p in 0..plan.points.len() {
            let r = plan.realization(p * plan.realizations);
            plan.scene_of(&r)?;
        }
        Ok(plan)
    }

    pub fn len(&self) -> usize {
        self.points.len() * self.realizations
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Realization `index`: its point, replicate, seed and parameters.
    pub fn realization(&self, index: usize) -> Realization {
        use rand::{Rng, SeedableRng};
        // 63 bits: TOML integers (the scene's seed) are signed.
        let seed = splitmix64(self.base_seed ^ splitmix64(index as u64)) >> 1;
        let point = index / self.realizations;
        let mut parameters: Vec<(String, f64)> = self
            .swept
            .iter()
            .cloned()
            .zip(self.points[point].iter().cloned())
            .collect();
        // The random parameters' own stream (the scene's streams derive from `seed` by jumps).
        let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(splitmix64(seed));
        for (name, [lo, hi]) in &self.random {
            let u: f64 = rng.random();
            parameters.push((name.clone(), lo + (hi - lo) * u));
        }
        Realization {
            index,
            point,
            replicate: index % self.realizations,
            seed,
            parameters,
        }
    }

    /// The scene of a realization: the base scene with its parameters and seed set.
    pub fn scene_of(&self, r: &Realization) -> Result<crate::scene::Scene, String> {
        let mut value: toml::Value =
            toml::from_str(&self.scene).map_err(|e| format!("the base scene: {}", e.message()))?;
        for (name, v) in &r.parameters {
            set_path(&mut value, name, *v)?;
        }
        value
            .as_table_mut()
            .expect("a TOML document is a table")
            .insert("seed".into(), toml::Value::Integer(r.seed as i64));
        let text = toml::to_string(&value).map_err(|e| e.to_string())?;
        crate::scene::Scene::parse(&text).map_err(|e| {
            format!(
                "realization {} ({}): {e}",
                r.index,
                r.parameters
                    .iter()
                    .map(|(k, v)| format!("{k} = {v}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        })
    }
}

/// Set the number at a dotted path (`cells.1.center_um.2`) of a TOML document; the path must
/// exist and hold a number (an error names it otherwise).
fn set_path(doc: &mut toml::Value, path: &str, v: f64) -> Result<(), String> {
    let mut node = doc;
    let parts: Vec<&str> = path.split('.').collect();
    for (k, part) in parts.iter().enumerate() {
        let next = match node {
            toml::Value::Table(t) => t.get_mut(*part),
            toml::Value::Array(a) => part.parse::<usize>().ok().and_then(|i| a.get_mut(i)),
            _ => None,
        };
        node = next.ok_or_else(|| {
            format!(
                "parameter {path:?}: the scene has no {:?}",
                parts[..=k].join(".")
            )
        })?;
    }
    match node {
        toml::Value::Float(_) | toml::Value::Integer(_) => {
            *node = if matches!(node, toml::Value::Integer(_)) && v.fract() == 0.0 {
                toml::Value::Integer(v as i64)
            } else {
                toml::Value::Float(v)
            };
            Ok(())
        }
        _ => Err(format!(
            "parameter {path:?} does not name a number in the scene"
        )),
    }
}

/// The MPI ranks of a batch (cargo feature `mpi`): under `mpirun -n P` each rank is shard
/// `rank/P`, and rank 0 merges after a barrier. Without the feature, or when the process was
/// not started by `mpirun` (no `OMPI_COMM_WORLD_SIZE`/`PMI_SIZE`/`PMIX_RANK` in the
/// environment), one process is everything. MPI is finalised when this is dropped.
pub struct Ranks {
    #[cfg(feature = "mpi")]
    universe: Option<mpi::environment::Universe>,
}

impl Ranks {
    pub fn init() -> Ranks {
        #[cfg(feature = "mpi")]
        {
            let launched = ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_RANK"]
                .iter()
                .any(|v| std::env::var_os(v).is_some());
            Ranks {
                universe: if launched { mpi::initialize() } else { None },
            }
        }
        #[cfg(not(feature = "mpi"))]
        Ranks {}
    }

    /// `(rank, size)` with more than one rank.
    pub fn shard(&self) -> Option<(usize, usize)> {
        #[cfg(feature = "mpi")]
        if let Some(u) = &self.universe {
            use mpi::traits::Communicator;
            let w = u.world();
            if w.size() > 1 {
                return Some((w.rank() as usize, w.size() as usize));
            }
        }
        None
    }

    pub fn barrier(&self) {
        #[cfg(feature = "mpi")]
        if let Some(u) = &self.universe {
            use mpi::traits::CommunicatorCollectives;
            u.world().barrier();
        }
    }

    /// Whether this process merges: rank 0, or the only process.
    pub fn is_root(&self) -> bool {
        self.shard().is_none_or(|(r, _)| r == 0)
    }
}

/// Where a batch keeps its files.
pub fn realization_path(dir: &Path, index: usize) -> PathBuf {
    dir.join("realizations").join(format!("{index:08}.json"))
}

/// Write `path` atomically (a temporary file in the same folder, then rename).
pub fn write_atomic(path: &Path, text: &str) -> std::io::Result<()> {
    if let Some(p) = path.parent() {
        std::fs::create_dir_all(p)?;
    }
    let tmp = path.with_extension(format!("tmp{}", std::process::id()));
    std::fs::write(&tmp, text)?;
    std::fs::rename(tmp, path)
}
