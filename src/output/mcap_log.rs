//! `run.mcap`: the run's record, readable in Foxglove and by any MCAP reader.
//!
//! Messages are JSON with JSON-schema schemas (encoding `jsonschema`). Foxglove renders the
//! well-known schemas by name (`foxglove.SceneUpdate`, `foxglove.FrameTransform`,
//! `foxglove.Log`); the schema files in `src/output/schemas/` describe the fields we write.
//! JSON rather than protobuf (the `foxglove` crate): no generated code or extra dependency
//! stack, readable with any JSON tool, and Foxglove's Plot panel charts the numeric fields
//! directly; the price is larger files, which zstd chunk compression mostly recovers.
//!
//! Topics (log time = simulated time):
//! - `/scene` (`foxglove.SceneUpdate`): the wall as a thin slab, rigid cells as spheres,
//!   elastic cells as triangle meshes coloured by radial deformation (blue in, red out);
//! - `/tf` (`foxglove.FrameTransform`): `world` -> `cells` (identity; frames for the 3D panel);
//! - `/cells` (`leuko.CellStates`): position, velocity, angular velocity, aspect ratio,
//!   orientation and wall gap of every cell, per step;
//! - `/solver` (`leuko.SolverStats`): step size, GMRES iterations, rejected steps and the
//!   wall-clock seconds of the step;
//! - `/log` (`foxglove.Log`): run start and end, the reason a run stopped, and the run's
//!   `tracing` events at info level and above ([`TracingLayer`]).
//!
//! The scene file is stored as metadata (`scene`) and as an attachment (`scene.toml`).
//! Writing happens on its own thread behind a bounded channel (the simulation never waits for
//! the disk unless the writer is 256 messages behind), with one zstd compression thread so it
//! does not compete with rayon, and the current chunk is closed at least every 2 s of wall time
//! so an interrupted run leaves a readable file up to there.

use crate::simulation::{Observer, StepReport};
use serde_json::{json, Value};
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::sync::Mutex;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

const SCHEMAS: [(&str, &str); 5] = [
    (
        "foxglove.SceneUpdate",
        include_str!("schemas/foxglove.SceneUpdate.json"),
    ),
    (
        "foxglove.FrameTransform",
        include_str!("schemas/foxglove.FrameTransform.json"),
    ),
    ("foxglove.Log", include_str!("schemas/foxglove.Log.json")),
    (
        "leuko.CellStates",
        include_str!("schemas/leuko.CellStates.json"),
    ),
    (
        "leuko.SolverStats",
        include_str!("schemas/leuko.SolverStats.json"),
    ),
];

/// Topics in the order of `SCHEMAS`.
pub const TOPICS: [&str; 5] = ["/scene", "/tf", "/log", "/cells", "/solver"];
const SCENE: usize = 0;
const TF: usize = 1;
const LOG: usize = 2;
const CELLS: usize = 3;
const SOLVER: usize = 4;

/// Close the current chunk at least this often, so a killed run loses at most this much.
const FLUSH_EVERY: Duration = Duration::from_secs(2);

enum Msg {
    Write {
        topic: usize,
        log_time: u64,
        data: Vec<u8>,
    },
    /// Close the current chunk, flush the file, and answer with the messages written per
    /// topic (everything sent before this is on disk when the answer comes).
    Flush(SyncSender<Result<Vec<u32>, String>>),
    Finish,
}

/// Where the tracing layer sends events while a log is open: the writer's channel and the
/// current simulated time (ns), which is the events' log time.
static SINK: Mutex<Option<(SyncSender<Msg>, u64)>> = Mutex::new(None);
static SIM_TIME_NS: AtomicU64 = AtomicU64::new(0);

/// The sink, even if a panic poisoned its lock (a log must still close after a panic).
fn sink() -> std::sync::MutexGuard<'static, Option<(SyncSender<Msg>, u64)>> {
    SINK.lock().unwrap_or_else(|e| e.into_inner())
}

/// A `tracing` layer that writes events as `foxglove.Log` messages on `/log` of the open
/// `run.mcap` (no published crate does this). Install it once at start-up; it is silent when
/// no log is open.
pub struct TracingLayer;

struct Fields(String, String);

impl tracing::field::Visit for Fields {
    fn record_debug(&mut self, field: &tracing::field::Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            self.0 = format!("{value:?}");
        } else {
            self.1.push_str(&format!(" {}={value:?}", field.name()));
        }
    }
}

impl<S: tracing::Subscriber> tracing_subscriber::Layer<S> for TracingLayer {
    fn on_event(
        &self,
        event: &tracing::Event<'_>,
        _ctx: tracing_subscriber::layer::Context<'_, S>,
    ) {
        let sink = sink();
        let Some((tx, _)) = sink.as_ref() else { return };
        let mut f = Fields(String::new(), String::new());
        event.record(&mut f);
        let meta = event.metadata();
        let level = match *meta.level() {
            tracing::Level::TRACE | tracing::Level::DEBUG => 1,
            tracing::Level::INFO => 2,
            tracing::Level::WARN => 3,
            tracing::Level::ERROR => 4,
        };
        let ns = SIM_TIME_NS.load(Ordering::Relaxed);
        let v = json!({"timestamp": {"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000}, "level": level,
            "message": format!("{}{}", f.0, f.1), "name": meta.target(), "file": meta.file().unwrap_or(""), "line": meta.line().unwrap_or(0)});
        let _ = tx.try_send(Msg::Write {
            topic: LOG,
            log_time: ns,
            data: serde_json::to_vec(&v).expect("JSON values serialise"),
        });
    }
}

/// The MCAP observer. [`McapLog::finish`] closes the file; if it is dropped without (a panic
/// unwinding through the run, in an observer or a rayon task), `Drop` finishes the file with
/// every message sent before (`tests/report.rs`).
pub struct McapLog {
    tx: Option<SyncSender<Msg>>,
    writer: Option<JoinHandle<Result<(), String>>>,
    /// Triangle lists of elastic cells (constant connectivity), by cell index.
    triangles: Vec<Option<Vec<u32>>>,
    wall: bool,
    last_step: Instant,
}

fn stamp(t_s: f64) -> (u64, Value) {
    let ns = (t_s.max(0.0) * 1e9).round() as u64;
    (
        ns,
        json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000}),
    )
}

fn v3(v: [f64; 3]) -> Value {
    json!({"x": v[0], "y": v[1], "z": v[2]})
}

fn writer_thread(
    path: &Path,
    scene_name: &str,
    scene_text: &str,
    rx: Receiver<Msg>,
) -> Result<(), String> {
    let err = |e: mcap::McapError| format!("{}: {e}", path.display());
    let file = std::fs::File::create(path)
        .map_err(|e| format!("cannot create {}: {e}", path.display()))?;
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .compression_threads(1)
        .chunk_size(Some(4 << 20))
        .profile("")
        .library(concat!("leuko ", env!("CARGO_PKG_VERSION")))
        .create(BufWriter::new(file))
        .map_err(err)?;
    let mut channels = Vec::new();
    for ((name, schema), topic) in SCHEMAS.iter().zip(TOPICS) {
        let sid = w
            .add_schema(name, "jsonschema", schema.as_bytes())
            .map_err(err)?;
        channels.push(
            w.add_channel(sid, topic, "json", &BTreeMap::new())
                .map_err(err)?,
        );
    }
    let mut meta = BTreeMap::new();
    meta.insert("name".to_string(), scene_name.to_string());
    meta.insert("toml".to_string(), scene_text.to_string());
    w.write_metadata(&mcap::records::Metadata {
        name: "scene".into(),
        metadata: meta,
    })
    .map_err(err)?;
    w.attach(&mcap::Attachment {
        log_time: 0,
        create_time: 0,
        name: "scene.toml".into(),
        media_type: "application/toml".into(),
        data: Cow::Borrowed(scene_text.as_bytes()),
    })
    .map_err(err)?;
    let mut sequence = [0u32; 5];
    let mut last_flush = Instant::now();
    // A closed channel (the observer dropped, e.g. on a panic) ends the file like Finish.
    loop {
        let (topic, log_time, data) = match rx.recv() {
            Ok(Msg::Write {
                topic,
                log_time,
                data,
            }) => (topic, log_time, data),
            Ok(Msg::Flush(answer)) => {
                let _ = answer.send(w.flush().map(|_| sequence.to_vec()).map_err(err));
                last_flush = Instant::now();
                continue;
            }
            Ok(Msg::Finish) | Err(_) => break,
        };
        let header = mcap::records::MessageHeader {
            channel_id: channels[topic],
            sequence: sequence[topic],
            log_time,
            publish_time: log_time,
        };
        sequence[topic] += 1;
        w.write_to_known_channel(&header, &data).map_err(err)?;
        if last_flush.elapsed() >= FLUSH_EVERY {
            w.flush().map_err(err)?;
            last_flush = Instant::now();
        }
    }
    w.finish().map_err(err)?;
    Ok(())
}

impl McapLog {
    /// Start writing `path`. `triangles[c]` is the triangle list of elastic cell `c` (see
    /// `Simulation::triangles`).
    pub fn create(
        path: &Path,
        scene_name: &str,
        scene_text: &str,
        triangles: Vec<Option<Vec<u32>>>,
        wall: bool,
    ) -> Result<McapLog, String> {
        let mut log = Self::open(path, scene_name, scene_text, triangles, wall)?;
        log.log(0.0, 2, &format!("run of '{scene_name}' started"));
        Ok(log)
    }

    /// Continue the log of a run resumed from a checkpoint: the file's first `counts[k]`
    /// messages of each topic `k` (what it held at the checkpoint) are copied into a new
    /// `path`, and the new steps follow. The old file (perhaps truncated by a kill after the
    /// checkpoint) is moved to `path.partial` first and removed once the copy is on disk.
    #[allow(clippy::too_many_arguments)]
    pub fn resume(
        path: &Path,
        scene_name: &str,
        scene_text: &str,
        triangles: Vec<Option<Vec<u32>>>,
        wall: bool,
        counts: &[u32],
        time_s: f64,
        step: usize,
    ) -> Result<McapLog, String> {
        let partial = path.with_extension("mcap.partial");
        if path.exists() {
            std::fs::rename(path, &partial).map_err(|e| {
                format!(
                    "cannot move {} to {}: {e}",
                    path.display(),
                    partial.display()
                )
            })?;
        }
        let old = std::fs::read(&partial).unwrap_or_default();
        let mut log = Self::open(path, scene_name, scene_text, triangles, wall)?;
        let mut copied = vec![0u32; TOPICS.len()];
        if let Ok(stream) = mcap::MessageStream::new(&old) {
            // A truncated file ends the stream with an error: what came before it is kept.
            for m in stream.map_while(Result::ok) {
                let Some(k) = TOPICS.iter().position(|t| *t == m.channel.topic) else {
                    continue;
                };
                if copied[k] < counts.get(k).copied().unwrap_or(0) {
                    copied[k] += 1;
                    if let Some(tx) = &log.tx {
                        let _ = tx.send(Msg::Write {
                            topic: k,
                            log_time: m.log_time,
                            data: m.data.into_owned(),
                        });
                    }
                }
            }
        }
        if copied.as_slice() != counts {
            tracing::warn!(
                "{}: the log before the checkpoint is incomplete ({copied:?} of {counts:?} messages per topic); the run continues",
                partial.display()
            );
        }
        log.flush()?;
        let _ = std::fs::remove_file(&partial);
        let (ns, _) = stamp(time_s);
        SIM_TIME_NS.store(ns, Ordering::Relaxed);
        log.log(
            time_s,
            2,
            &format!("run of '{scene_name}' resumed from its checkpoint at step {step}"),
        );
        Ok(log)
    }

    /// Write everything sent so far to disk; the messages per topic in the file.
    pub fn flush(&mut self) -> Result<Vec<u32>, String> {
        let (tx, rx) = sync_channel(1);
        self.tx
            .as_ref()
            .ok_or("the MCAP log is closed")?
            .send(Msg::Flush(tx))
            .map_err(|_| "the MCAP writer stopped".to_string())?;
        rx.recv()
            .map_err(|_| "the MCAP writer stopped".to_string())?
    }

    fn open(
        path: &Path,
        scene_name: &str,
        scene_text: &str,
        triangles: Vec<Option<Vec<u32>>>,
        wall: bool,
    ) -> Result<McapLog, String> {
        let (tx, rx) = sync_channel(256);
        let (p, n, t) = (
            path.to_path_buf(),
            scene_name.to_string(),
            scene_text.to_string(),
        );
        let writer = std::thread::Builder::new()
            .name("mcap-writer".into())
            .spawn(move || writer_thread(&p, &n, &t, rx))
            .map_err(|e| format!("cannot start the MCAP writer thread: {e}"))?;
        SIM_TIME_NS.store(0, Ordering::Relaxed);
        *sink() = Some((tx.clone(), 0));
        Ok(McapLog {
            tx: Some(tx),
            writer: Some(writer),
            triangles,
            wall,
            last_step: Instant::now(),
        })
    }

    fn send(&mut self, topic: usize, log_time: u64, v: &Value) {
        self.send_bytes(
            topic,
            log_time,
            serde_json::to_vec(v).expect("JSON values serialise"),
        );
    }

    fn send_bytes(&mut self, topic: usize, log_time: u64, data: Vec<u8>) {
        if let Some(tx) = &self.tx {
            // A failed send means the writer stopped on an I/O error; finish() reports it.
            let _ = tx.send(Msg::Write {
                topic,
                log_time,
                data,
            });
        }
    }

    /// A `foxglove.Log` message (level: 1 debug, 2 info, 3 warning, 4 error).
    pub fn log(&mut self, t_s: f64, level: u8, message: &str) {
        let (ns, ts) = stamp(t_s);
        self.send(LOG, ns, &json!({"timestamp": ts, "level": level, "message": message, "name": "leuko", "file": "", "line": 0}));
    }

    /// Close the file and report any write error.
    pub fn finish(mut self) -> Result<(), String> {
        self.close()
    }

    fn close(&mut self) -> Result<(), String> {
        *sink() = None;
        if let Some(tx) = self.tx.take() {
            let _ = tx.send(Msg::Finish);
        }
        match self.writer.take() {
            Some(h) => h
                .join()
                .map_err(|_| "the MCAP writer thread panicked".to_string())?,
            None => Ok(()),
        }
    }

    /// The `/scene` message, serialised from typed values: a 200-cell step has 77k mesh
    /// points and colours, which as a `serde_json::Value` tree took 0.3 s a step.
    fn scene_update(&self, r: &StepReport, ts: &Value) -> Vec<u8> {
        let mut entities = Vec::new();
        if self.wall {
            let span = r
                .cells
                .iter()
                .map(|c| c.position_um[0].abs().max(c.position_um[1].abs()))
                .fold(50.0, f64::max)
                * 2.5;
            entities.push(scene::Entity {
                timestamp: ts,
                frame_id: "world",
                id: "wall".into(),
                lifetime: scene::Duration { sec: 0, nsec: 0 },
                frame_locked: false,
                metadata: Vec::new(),
                cubes: vec![scene::Cube {
                    pose: scene::Pose::at([0.0, 0.0, -0.25]),
                    size: [span, span, 0.5].into(),
                    color: scene::Rgba::new(0.6, 0.6, 0.6, 0.5),
                }],
                spheres: Vec::new(),
                triangles: Vec::new(),
            });
        }
        for (i, c) in r.cells.iter().enumerate() {
            let mut e = scene::Entity {
                timestamp: ts,
                frame_id: "world",
                id: format!("cell{i}"),
                lifetime: scene::Duration { sec: 0, nsec: 0 },
                frame_locked: false,
                metadata: vec![scene::KeyValue {
                    key: "aspect_ratio",
                    value: format!("{:.4}", c.aspect_ratio),
                }],
                cubes: Vec::new(),
                spheres: Vec::new(),
                triangles: Vec::new(),
            };
            match (
                &c.mesh_nodes_um,
                self.triangles.get(i).and_then(|t| t.as_ref()),
            ) {
                (Some(nodes), Some(tri)) => {
                    let dev: Vec<f64> = nodes
                        .iter()
                        .map(|x| crate::geometry::vec3::dist(*x, c.position_um) - c.radius_um)
                        .collect();
                    let scale = dev.iter().fold(1e-12f64, |m, d| m.max(d.abs()));
                    let colors = dev
                        .iter()
                        .map(|d| {
                            let s = (d / scale).clamp(-1.0, 1.0);
                            scene::Rgba::new(
                                0.5 + 0.5 * s.max(0.0),
                                0.5 - 0.3 * s.abs(),
                                0.5 + 0.5 * (-s).max(0.0),
                                1.0,
                            )
                        })
                        .collect();
                    e.triangles.push(scene::Triangles {
                        pose: scene::Pose::at([0.0; 3]),
                        points: nodes.iter().map(|&x| x.into()).collect(),
                        color: scene::Rgba::new(0.8, 0.3, 0.3, 1.0),
                        colors,
                        indices: tri,
                    });
                }
                _ => {
                    let d = 2.0 * c.radius_um;
                    let o = c.orientation;
                    e.spheres.push(scene::Sphere {
                        pose: scene::Pose {
                            position: c.position_um.into(),
                            orientation: scene::Quaternion {
                                x: o[0],
                                y: o[1],
                                z: o[2],
                                w: o[3],
                            },
                        },
                        size: [d, d, d].into(),
                        color: scene::Rgba::new(0.85, 0.35, 0.35, 0.9),
                    });
                }
            }
            entities.push(e);
        }
        serde_json::to_vec(&scene::SceneUpdate {
            deletions: [],
            entities,
        })
        .expect("JSON values serialise")
    }
}

/// The parts of `foxglove.SceneUpdate` that `/scene` writes (field names as the schema's;
/// empty lists are left out).
mod scene {
    use serde::Serialize;
    use serde_json::Value;

    #[derive(Serialize)]
    pub struct SceneUpdate<'a> {
        pub deletions: [(); 0],
        pub entities: Vec<Entity<'a>>,
    }

    #[derive(Serialize)]
    pub struct Entity<'a> {
        pub timestamp: &'a Value,
        pub frame_id: &'static str,
        pub id: String,
        pub lifetime: Duration,
        pub frame_locked: bool,
        #[serde(skip_serializing_if = "Vec::is_empty")]
        pub metadata: Vec<KeyValue>,
        #[serde(skip_serializing_if = "Vec::is_empty")]
        pub cubes: Vec<Cube>,
        #[serde(skip_serializing_if = "Vec::is_empty")]
        pub spheres: Vec<Sphere>,
        #[serde(skip_serializing_if = "Vec::is_empty")]
        pub triangles: Vec<Triangles<'a>>,
    }

    #[derive(Serialize)]
    pub struct Duration {
        pub sec: u64,
        pub nsec: u64,
    }

    #[derive(Serialize)]
    pub struct KeyValue {
        pub key: &'static str,
        pub value: String,
    }

    /// A point or size of the drawing, in single precision: 1e-7 relative is far below what
    /// a view resolves, and the 77k mesh points of a 200-cell step wrote and compressed in
    /// about half the time of the shortest round-trip `f64` text. `/cells` keeps full precision.
    #[derive(Serialize)]
    pub struct Xyz {
        x: f32,
        y: f32,
        z: f32,
    }

    impl From<[f64; 3]> for Xyz {
        fn from(v: [f64; 3]) -> Xyz {
            Xyz {
                x: v[0] as f32,
                y: v[1] as f32,
                z: v[2] as f32,
            }
        }
    }

    #[derive(Serialize)]
    pub struct Quaternion {
        pub x: f64,
        pub y: f64,
        pub z: f64,
        pub w: f64,
    }

    #[derive(Serialize)]
    pub struct Pose {
        pub position: Xyz,
        pub orientation: Quaternion,
    }

    impl Pose {
        /// At `p`, not rotated.
        pub fn at(p: [f64; 3]) -> Pose {
            Pose {
                position: p.into(),
                orientation: Quaternion {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    w: 1.0,
                },
            }
        }
    }

    /// A colour, each component rounded to 0.01 (a hundred levels per channel are more than
    /// the colour map shows; two digits of text, where a full `f32` takes nine).
    #[derive(Serialize)]
    pub struct Rgba {
        r: f32,
        g: f32,
        b: f32,
        a: f32,
    }

    impl Rgba {
        pub fn new(r: f64, g: f64, b: f64, a: f64) -> Rgba {
            let c = |v: f64| ((v * 100.0).round() / 100.0) as f32;
            Rgba {
                r: c(r),
                g: c(g),
                b: c(b),
                a: c(a),
            }
        }
    }

    #[derive(Serialize)]
    pub struct Cube {
        pub pose: Pose,
        pub size: Xyz,
        pub color: Rgba,
    }

    #[derive(Serialize)]
    pub struct Sphere {
        pub pose: Pose,
        pub size: Xyz,
        pub color: Rgba,
    }

    #[derive(Serialize)]
    pub struct Triangles<'a> {
        pub pose: Pose,
        pub points: Vec<Xyz>,
        pub color: Rgba,
        pub colors: Vec<Rgba>,
        pub indices: &'a [u32],
    }
}

impl Observer for McapLog {
    fn observe(&mut self, r: &StepReport) {
        let wall_seconds = self.last_step.elapsed().as_secs_f64();
        self.last_step = Instant::now();
        let (ns, ts) = stamp(r.time_s);
        SIM_TIME_NS.store(ns, Ordering::Relaxed);
        let scene = self.scene_update(r, &ts);
        self.send_bytes(SCENE, ns, scene);
        let tf = json!({"timestamp": ts, "parent_frame_id": "world", "child_frame_id": "cells", "translation": v3([0.0; 3]),
                        "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}});
        self.send(TF, ns, &tf);
        let cells: Vec<Value> = r.cells.iter().enumerate().map(|(i, c)| (json!({
            "id": i, "position_um": v3(c.position_um), "velocity_um_per_s": v3(c.velocity_um_per_s),
            "angular_velocity_rad_per_s": v3(c.angular_velocity_rad_per_s), "aspect_ratio": c.aspect_ratio,
            "orientation_deg": c.orientation_deg, "wall_gap_um": if c.wall_gap_um.is_finite() { json!(c.wall_gap_um) } else { Value::Null },
        }), c)).map(|(mut v, c): (Value, &crate::simulation::CellReport)| {
            if let Some(a) = &c.adhesion {
                v["bonds"] = json!(a.bonds);
                v["contact_force_pn"] = json!(a.contact_force_pn);
                v["contact_area_um2"] = json!(a.contact_area_um2);
            }
            v
        }).collect();
        self.send(
            CELLS,
            ns,
            &json!({"step": r.step, "time_s": r.time_s, "cells": cells}),
        );
        self.send(SOLVER, ns, &json!({"step": r.step, "time_s": r.time_s, "dt_s": r.dt_s, "mobility_iterations": r.mobility_iterations,
            "traction_iterations": r.traction_iterations, "rejected_steps": r.rejected_steps, "step_wall_seconds": wall_seconds}));
    }
}

impl Drop for McapLog {
    fn drop(&mut self) {
        let _ = self.close();
    }
}
