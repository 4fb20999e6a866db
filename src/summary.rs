//! `summary.json`: per-cell time series and statistics of a run, physics only (no wall-clock
//! timings), so that two runs of the same scene compare byte for byte.

use crate::simulation::{Observer, StepReport};
use serde::Serialize;
use std::path::Path;

/// Keep at most this many samples per series: beyond it, every other sample is dropped and the
/// sampling stride doubles (bounded memory for long runs).
const MAX_SAMPLES: usize = 10_000;

#[derive(Serialize, Default, Clone)]
pub struct CellSeries {
    pub time_s: Vec<f64>,
    pub position_um: Vec<[f64; 3]>,
    pub velocity_um_per_s: Vec<[f64; 3]>,
    pub angular_velocity_rad_per_s: Vec<[f64; 3]>,
    pub aspect_ratio: Vec<f64>,
    pub orientation_deg: Vec<f64>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub wall_gap_um: Vec<f64>,
}

#[derive(Serialize, Clone)]
pub struct CellStats {
    /// Time-averaged velocity over the run (displacement / duration).
    pub mean_velocity_um_per_s: [f64; 3],
    pub final_position_um: [f64; 3],
    pub final_aspect_ratio: f64,
    pub final_orientation_deg: f64,
    pub min_aspect_ratio: f64,
}

#[derive(Serialize)]
struct CellOut<'a> {
    #[serde(flatten)]
    stats: CellStats,
    series: &'a CellSeries,
}

/// Collects step reports into the summary.
pub struct Summary {
    pub scene: String,
    pub seed: u64,
    pub steps: usize,
    pub rejected_steps: usize,
    pub final_time_s: f64,
    stride: usize,
    start: Vec<[f64; 3]>,
    /// Smallest aspect ratio over every step (the series may be thinned).
    min_aspect: Vec<f64>,
    pub cells: Vec<CellSeries>,
    last: Option<StepReport>,
}

impl Summary {
    pub fn new(scene: &str, seed: u64) -> Summary {
        Summary {
            scene: scene.to_string(),
            seed,
            steps: 0,
            rejected_steps: 0,
            final_time_s: 0.0,
            stride: 1,
            start: Vec::new(),
            min_aspect: Vec::new(),
            cells: Vec::new(),
            last: None,
        }
    }

    fn push(&mut self, r: &StepReport) {
        for (s, c) in self.cells.iter_mut().zip(&r.cells) {
            s.time_s.push(r.time_s);
            s.position_um.push(c.position_um);
            s.velocity_um_per_s.push(c.velocity_um_per_s);
            s.angular_velocity_rad_per_s
                .push(c.angular_velocity_rad_per_s);
            s.aspect_ratio.push(c.aspect_ratio);
            s.orientation_deg.push(c.orientation_deg);
            if c.wall_gap_um.is_finite() {
                s.wall_gap_um.push(c.wall_gap_um);
            }
        }
        if self
            .cells
            .first()
            .is_some_and(|s| s.time_s.len() > MAX_SAMPLES)
        {
            for s in &mut self.cells {
                fn keep_even<T: Clone>(v: &mut Vec<T>) {
                    *v = v.iter().step_by(2).cloned().collect();
                }
                keep_even(&mut s.time_s);
                keep_even(&mut s.position_um);
                keep_even(&mut s.velocity_um_per_s);
                keep_even(&mut s.angular_velocity_rad_per_s);
                keep_even(&mut s.aspect_ratio);
                keep_even(&mut s.orientation_deg);
                keep_even(&mut s.wall_gap_um);
            }
            self.stride *= 2;
        }
    }

    pub fn stats(&self) -> Vec<CellStats> {
        let Some(last) = &self.last else {
            return Vec::new();
        };
        last.cells
            .iter()
            .zip(&self.start)
            .zip(&self.min_aspect)
            .map(|((c, x0), min_aspect)| {
                let t = last.time_s.max(f64::MIN_POSITIVE);
                CellStats {
                    mean_velocity_um_per_s: [0, 1, 2].map(|k| (c.position_um[k] - x0[k]) / t),
                    final_position_um: c.position_um,
                    final_aspect_ratio: c.aspect_ratio,
                    final_orientation_deg: c.orientation_deg,
                    min_aspect_ratio: *min_aspect,
                }
            })
            .collect()
    }

    /// Make sure the last reported step is in the series (the stride may have skipped it).
    pub fn finish(&mut self) {
        if let Some(last) = self.last.clone() {
            if self
                .cells
                .first()
                .is_some_and(|s| s.time_s.last() != Some(&last.time_s))
            {
                self.push(&last);
            }
        }
    }

    /// The JSON text of the summary.
    pub fn to_json(&self) -> String {
        #[derive(Serialize)]
        struct Out<'a> {
            scene: &'a str,
            seed: u64,
            steps: usize,
            rejected_steps: usize,
            final_time_s: f64,
            cells: Vec<CellOut<'a>>,
        }
        let cells = self
            .stats()
            .into_iter()
            .zip(&self.cells)
            .map(|(stats, series)| CellOut { stats, series })
            .collect();
        let out = Out {
            scene: &self.scene,
            seed: self.seed,
            steps: self.steps,
            rejected_steps: self.rejected_steps,
            final_time_s: self.final_time_s,
            cells,
        };
        serde_json::to_string_pretty(&out).expect("finite numbers serialise")
    }

    /// Write `dir/summary.json` (write then rename, so a reader never sees half a file).
    pub fn write(&self, dir: &Path) -> std::io::Result<()> {
        std::fs::create_dir_all(dir)?;
        let tmp = dir.join("summary.json.tmp");
        std::fs::write(&tmp, self.to_json())?;
        std::fs::rename(tmp, dir.join("summary.json"))
    }
}

impl Observer for Summary {
    fn observe(&mut self, r: &StepReport) {
        if self.cells.is_empty() {
            self.cells = vec![CellSeries::default(); r.cells.len()];
            self.start = r.cells.iter().map(|c| c.position_um).collect();
            self.min_aspect = vec![f64::INFINITY; r.cells.len()];
        }
        for (m, c) in self.min_aspect.iter_mut().zip(&r.cells) {
            *m = m.min(c.aspect_ratio);
        }
        self.steps = r.step;
        self.rejected_steps += r.rejected_steps;
        self.final_time_s = r.time_s;
        if r.step % self.stride == 0 {
            self.push(r);
        }
        self.last = Some(r.clone());
    }
}
