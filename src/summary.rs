//! `summary.json`: per-cell time series and statistics of a run, physics only (no wall-clock
//! timings), so that two runs of the same scene compare byte for byte.

use crate::simulation::{Observer, StepReport};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Keep at most this many samples per series: beyond it, every other sample is dropped and the
/// sampling stride doubles (bounded memory for long runs).
const MAX_SAMPLES: usize = 10_000;

#[derive(Serialize, Deserialize, Default, Clone)]
pub struct CellSeries {
    pub time_s: Vec<f64>,
    pub position_um: Vec<[f64; 3]>,
    pub velocity_um_per_s: Vec<[f64; 3]>,
    pub angular_velocity_rad_per_s: Vec<[f64; 3]>,
    pub aspect_ratio: Vec<f64>,
    pub orientation_deg: Vec<f64>,
    #[serde(skip_serializing_if = "Vec::is_empty", default)]
    pub wall_gap_um: Vec<f64>,
    /// Adhesive scenes: interval means of the bond count, contact force and contact area.
    #[serde(skip_serializing_if = "Vec::is_empty", default)]
    pub bonds: Vec<f64>,
    #[serde(skip_serializing_if = "Vec::is_empty", default)]
    pub contact_force_pn: Vec<f64>,
    #[serde(skip_serializing_if = "Vec::is_empty", default)]
    pub contact_area_um2: Vec<f64>,
}

/// Rolling statistics of an adhesive cell (time means over the run).
#[derive(Serialize, Clone, Debug, PartialEq)]
pub struct AdhesionStats {
    /// Mean x velocity, displacement over duration.
    pub mean_rolling_velocity_um_per_s: f64,
    pub mean_bonds: f64,
    pub mean_contact_area_um2: f64,
    pub mean_contact_force_pn: f64,
    /// Stop-and-go: a sample whose interval-mean x velocity is below
    /// [`PAUSE_FRACTION`] of the mean rolling velocity is a pause; consecutive ones are one.
    pub pause_time_fraction: f64,
    pub pauses: usize,
    pub mean_pause_s: f64,
}

/// A pause is a reporting interval slower than this fraction of the mean rolling velocity.
pub const PAUSE_FRACTION: f64 = 0.1;

#[derive(Serialize, Clone)]
pub struct CellStats {
    /// Time-averaged velocity over the run (displacement / duration).
    pub mean_velocity_um_per_s: [f64; 3],
    pub final_position_um: [f64; 3],
    pub final_aspect_ratio: f64,
    pub final_orientation_deg: f64,
    pub min_aspect_ratio: f64,
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    pub adhesion: Option<AdhesionStats>,
}

#[derive(Serialize)]
struct CellOut<'a> {
    #[serde(flatten)]
    stats: CellStats,
    series: &'a CellSeries,
}

/// Collects step reports into the summary. (Serialize: the whole collector, for checkpoints;
/// `summary.json` is [`Summary::to_json`].)
#[derive(Serialize, Deserialize, Clone)]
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
            if let Some(a) = &c.adhesion {
                s.bonds.push(a.bonds);
                s.contact_force_pn.push(a.contact_force_pn);
                s.contact_area_um2.push(a.contact_area_um2);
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
                keep_even(&mut s.bonds);
                keep_even(&mut s.contact_force_pn);
                keep_even(&mut s.contact_area_um2);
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
            .zip(&self.cells)
            .map(|(((c, x0), min_aspect), series)| {
                let t = last.time_s.max(f64::MIN_POSITIVE);
                let adhesion = c.adhesion.as_ref().map(|_| {
                    let rolling = (c.position_um[0] - x0[0]) / t;
                    // Time means over the samples (each the mean of its interval `dt`).
                    let mut dts: Vec<f64> = Vec::with_capacity(series.time_s.len());
                    for (k, &ts) in series.time_s.iter().enumerate() {
                        dts.push(if k == 0 {
                            0.0
                        } else {
                            ts - series.time_s[k - 1]
                        });
                    }
                    let total: f64 = dts.iter().sum::<f64>().max(f64::MIN_POSITIVE);
                    let mean =
                        |v: &[f64]| v.iter().zip(&dts).map(|(x, d)| x * d).sum::<f64>() / total;
                    let (mut paused, mut pauses, mut in_pause) = (0.0, 0, false);
                    for (v, d) in series.velocity_um_per_s.iter().zip(&dts).skip(1) {
                        let slow = v[0] < PAUSE_FRACTION * rolling;
                        if slow {
                            paused += d;
                            if !in_pause {
                                pauses += 1;
                            }
                        }
                        in_pause = slow;
                    }
                    AdhesionStats {
                        mean_rolling_velocity_um_per_s: rolling,
                        mean_bonds: mean(&series.bonds),
                        mean_contact_area_um2: mean(&series.contact_area_um2),
                        mean_contact_force_pn: mean(&series.contact_force_pn),
                        pause_time_fraction: paused / total,
                        pauses,
                        mean_pause_s: if pauses > 0 {
                            paused / pauses as f64
                        } else {
                            0.0
                        },
                    }
                });
                CellStats {
                    mean_velocity_um_per_s: [0, 1, 2].map(|k| (c.position_um[k] - x0[k]) / t),
                    final_position_um: c.position_um,
                    final_aspect_ratio: c.aspect_ratio,
                    final_orientation_deg: c.orientation_deg,
                    min_aspect_ratio: *min_aspect,
                    adhesion,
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
