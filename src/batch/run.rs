//! Running a batch's realizations: the share of a shard, in parallel, each result written
//! atomically, those already done skipped (requeue-safe).

use super::{realization_path, write_atomic, OutcomeSpec, Plan, Realization};
use crate::simulation::Simulation;
use crate::summary::{CellSeries, Summary};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// What one realization gives.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Outcome {
    pub captured: bool,
    /// When the capture began (s), if captured.
    pub capture_time_s: Option<f64>,
    /// x of the captured cell minus x of the reference cell at the capture, in diameters of
    /// the captured cell (positive: downstream).
    pub capture_position_diameters: Option<f64>,
    pub mean_rolling_velocity_um_per_s: f64,
    pub mean_bonds: f64,
    pub final_x_um: f64,
    /// The run stopped early with this reason (counted as not captured).
    pub failed: Option<String>,
}

/// A realization and its outcome: the file `realizations/NNNNNNNN.json`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Record {
    pub realization: Realization,
    pub outcome: Outcome,
}

/// Capture from a cell's reported series: the first sample from which the cell has bonds and
/// an x velocity below the threshold for at least `duration_s` (the samples are interval
/// means).
pub fn capture(
    o: &OutcomeSpec,
    s: &CellSeries,
    reference: &CellSeries,
    diameter_um: f64,
) -> (Option<f64>, Option<f64>) {
    let n = s.time_s.len();
    let slow = |k: usize| {
        s.bonds.get(k).is_some_and(|&b| b > 0.0) && s.velocity_um_per_s[k][0] < o.velocity_um_per_s
    };
    let mut k = 1;
    while k < n {
        if slow(k) {
            // The interval of sample k started at time_s[k - 1].
            let start = s.time_s[k - 1];
            let mut j = k;
            while j + 1 < n && slow(j + 1) {
                j += 1;
            }
            if s.time_s[j] - start >= o.duration_s * (1.0 - 1e-9) {
                let x = s.position_um[k][0] - reference.position_um[k][0];
                return (Some(start), Some(x / diameter_um));
            }
            k = j + 1;
        } else {
            k += 1;
        }
    }
    (None, None)
}

/// Run one realization (in the calling thread's rayon context).
pub fn run_one(plan: &Plan, r: &Realization) -> Result<Outcome, String> {
    let scene = plan.scene_of(r)?;
    let sim = Simulation::from_scene(&scene)?;
    let mut summary = Summary::new(&scene.name, scene.seed);
    let result = sim.run(&mut [&mut summary]);
    summary.finish();
    let failed = result.err().map(|e| e.to_string());
    let stats = summary.stats();
    let o = &plan.outcome;
    let c = o.cell;
    let diameter = 2.0 * scene.cells[c].radius_um;
    let (time, position) = match (summary.cells.get(c), summary.cells.get(o.reference_cell)) {
        (Some(s), Some(reference)) => capture(o, s, reference, diameter),
        _ => (None, None),
    };
    let adhesion = stats.get(c).and_then(|s| s.adhesion.clone());
    Ok(Outcome {
        captured: time.is_some(),
        capture_time_s: time,
        capture_position_diameters: position,
        mean_rolling_velocity_um_per_s: adhesion
            .as_ref()
            .map(|a| a.mean_rolling_velocity_um_per_s)
            .or_else(|| stats.get(c).map(|s| s.mean_velocity_um_per_s[0]))
            .unwrap_or(f64::NAN),
        mean_bonds: adhesion.map(|a| a.mean_bonds).unwrap_or(0.0),
        final_x_um: stats
            .get(c)
            .map(|s| s.final_position_um[0])
            .unwrap_or(f64::NAN),
        failed,
    })
}

/// The indices of shard `i` of `n` (round robin, so shards get similar mixes of points).
pub fn shard(plan: &Plan, i: usize, n: usize) -> Vec<usize> {
    (0..plan.len()).filter(|k| k % n == i).collect()
}

/// Run the given realizations not yet done in `dir`, in parallel; returns how many ran.
pub fn run_indices(plan: &Plan, dir: &Path, indices: &[usize]) -> Result<usize, String> {
    let todo: Vec<usize> = indices
        .iter()
        .copied()
        .filter(|&i| !realization_path(dir, i).exists())
        .collect();
    // One realization per worker: the realizations outnumber the cores in any useful batch.
    todo.par_iter()
        .with_max_len(1)
        .map(|&i| {
            let r = plan.realization(i);
            let outcome = run_one(plan, &r)?;
            let text = serde_json::to_string_pretty(&Record {
                realization: r,
                outcome,
            })
            .map_err(|e| e.to_string())?;
            write_atomic(&realization_path(dir, i), &text)
                .map_err(|e| format!("cannot write realization {i}: {e}"))
        })
        .collect::<Result<Vec<()>, String>>()?;
    Ok(todo.len())
}

/// Write (or check) `dir/plan.json`: shards sharing a folder must run the same batch.
pub fn claim(plan: &Plan, dir: &Path) -> Result<(), String> {
    let path = dir.join("plan.json");
    let text = serde_json::to_string_pretty(plan).map_err(|e| e.to_string())?;
    match std::fs::read_to_string(&path) {
        Ok(old) if old == text => Ok(()),
        Ok(_) => Err(format!(
            "{} holds a different batch (plan.json differs): use another --out folder",
            dir.display()
        )),
        Err(_) => {
            write_atomic(&path, &text).map_err(|e| format!("cannot write {}: {e}", path.display()))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn series(v: &[f64], bonds: &[f64]) -> CellSeries {
        CellSeries {
            time_s: (0..v.len()).map(|k| k as f64 * 0.001).collect(),
            position_um: (0..v.len()).map(|k| [k as f64, 0.0, 5.0]).collect(),
            velocity_um_per_s: v.iter().map(|&x| [x, 0.0, 0.0]).collect(),
            bonds: bonds.to_vec(),
            ..Default::default()
        }
    }

    #[test]
    fn capture_needs_bonds_and_a_slow_stretch_of_the_duration() {
        let o = OutcomeSpec {
            cell: 0,
            reference_cell: 0,
            velocity_um_per_s: 10.0,
            duration_s: 0.003,
        };
        let mut still = series(&[0.0; 8], &[0.0; 8]);
        still.position_um = vec![[0.0; 3]; 8];
        // Slow for 2 ms only, then slow with bonds from sample 4 for 3 ms.
        let s = series(
            &[300.0, 5.0, 5.0, 300.0, 1.0, 1.0, 1.0, 300.0],
            &[0.0, 1.0, 1.0, 0.0, 2.0, 2.0, 2.0, 0.0],
        );
        let (t, x) = capture(&o, &s, &still, 10.0);
        assert_eq!(t, Some(0.003));
        assert_eq!(x, Some(0.4));
        // Slow without bonds is not a capture.
        let s = series(&[300.0, 1.0, 1.0, 1.0, 1.0, 300.0], &[0.0; 6]);
        assert_eq!(capture(&o, &s, &still, 10.0), (None, None));
    }
}
