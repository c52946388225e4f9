//! rerun recordings of episodes. This is the only module that imports rerun: the simulator exposes plain
//! snapshots (part geometry and poses, pad contacts and readings, stages) and this adapter draws them.
//!
//! Entity paths (the contract for later streams too): `world/<part>` (3-D scene, per-step transforms),
//! `tactile/{left,right}/taxels` (6 × 8 normal-force image), `tactile/{left,right}/forces` (contact forces
//! as arrows, world frame), `tactile/{left,right}/wrench/{fx,fy,fz,tx,ty,tz}` (scalars), `stage/true`,
//! `control/source`, `episode/outcome`, and for online adaptation `critic/{route,window,q_task,q_ic}`.
//! Timelines: `sim_time`, `step`, `chunk`, `episode`.

use anyhow::{Context, Result};
use nalgebra::{Isometry3, Point3};
use rerun::blueprint::{
    Blueprint, Horizontal, Spatial2DView, Spatial3DView, TimeSeriesView, Vertical,
};
use rerun::{RecordingStream, RecordingStreamBuilder};
use std::path::{Path, PathBuf};
use torl_hw::runner::ChunkNote;
use torl_hw::types::ControlSource;
use torl_sim::episode::{EpisodeObserver, EpisodeResult, StepRecord};
use torl_sim::world::World;
use torl_sim::world::snapshot::{Part, Primitive};

/// Application id of the recordings.
const APP_ID: &str = "torl";
/// Names of the six wrench components, as entity leaves.
const WRENCH_NAMES: [&str; 6] = ["fx", "fy", "fz", "tx", "ty", "tz"];
/// The two pads, as entity segments.
const PADS: [&str; 2] = ["left", "right"];
/// Drawn arrow length per newton of contact force, m/N.
const ARROW_M_PER_N: f32 = 0.01;
/// Executed chunk length (steps per `chunk` tick).
const CHUNK_LEN: u64 = 10;
/// Colours: parts of the robot, fixtures, movable objects, the broken egg.
const ROBOT_RGB: [u8; 3] = [90, 110, 140];
const FIXTURE_RGB: [u8; 3] = [160, 140, 110];
const OBJECT_RGB: [u8; 3] = [230, 200, 80];
const BROKEN_RGB: [u8; 3] = [220, 40, 40];

/// Whether geometry holds for the whole recording or from the current time on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Timing {
    /// Static: fixtures and robot parts never change shape or colour.
    Static,
    /// Temporal: the egg changes colour when it breaks.
    Temporal,
}

/// Where a recording goes.
#[derive(Debug, Clone)]
pub enum Sink {
    /// Save to an `.rrd` file.
    File(PathBuf),
    /// Spawn (or connect to) a rerun viewer.
    Viewer,
}

/// Checks that an `.rrd` path can be written, before any episode runs.
pub fn check_writable(path: &Path) -> Result<()> {
    std::fs::File::create(path)
        .with_context(|| format!("cannot write the recording {}", path.display()))?;
    Ok(())
}

/// Records episodes into a rerun stream.
pub struct Recorder {
    rec: RecordingStream,
    parts: Vec<Part>,
    egg_index: Option<usize>,
    egg_broken_drawn: bool,
    episode_step_offset: u64,
    global_step: u64,
}

fn colour(name: &str) -> [u8; 3] {
    if name.starts_with("arm/") {
        ROBOT_RGB
    } else if matches!(name, "cup" | "egg" | "latch/arm") {
        OBJECT_RGB
    } else {
        FIXTURE_RGB
    }
}

fn quat(iso: &Isometry3<f64>) -> rerun::Quaternion {
    let q = iso.rotation.into_inner();
    rerun::Quaternion::from_xyzw([q.i as f32, q.j as f32, q.k as f32, q.w as f32])
}

fn translation(iso: &Isometry3<f64>) -> [f32; 3] {
    let t = iso.translation.vector;
    [t.x as f32, t.y as f32, t.z as f32]
}

fn transform(iso: &Isometry3<f64>) -> rerun::Transform3D {
    rerun::Transform3D::from_translation_rotation(translation(iso), quat(iso))
}

impl Recorder {
    /// Opens a recording on `sink` and sends the default layout.
    pub fn open(sink: &Sink) -> Result<Self> {
        let builder = RecordingStreamBuilder::new(APP_ID);
        let rec = match sink {
            Sink::File(path) => {
                check_writable(path)?;
                builder
                    .save(path)
                    .with_context(|| format!("cannot write the recording {}", path.display()))?
            }
            Sink::Viewer => builder.spawn().context(
                "cannot start a rerun viewer (install one: pip install rerun-sdk==0.36.3)",
            )?,
        };
        layout().send(
            &rec,
            rerun::blueprint::BlueprintActivation {
                make_active: true,
                make_default: true,
            },
        )?;
        Ok(Recorder {
            rec,
            parts: Vec::new(),
            egg_index: None,
            egg_broken_drawn: false,
            episode_step_offset: 0,
            global_step: 0,
        })
    }

    /// Flushes everything to the sink.
    pub fn finish(self) -> Result<()> {
        self.rec
            .flush_blocking()
            .context("cannot flush the recording")?;
        Ok(())
    }

    fn log_geometry(&self, part: &Part, rgb: [u8; 3], timing: Timing) -> Result<()> {
        let log = |path: String, a: &dyn rerun::AsComponents| match timing {
            Timing::Static => self.rec.log_static(path, a),
            Timing::Temporal => self.rec.log(path, a),
        };
        for (i, s) in part.shapes.iter().enumerate() {
            let path = format!("world/{}/shape{i}", part.name);
            let (t, q) = (translation(&s.local_pose), quat(&s.local_pose));
            match s.primitive {
                Primitive::Box { half_extents_m: h } => log(
                    path,
                    &rerun::Boxes3D::from_half_sizes([[h[0] as f32, h[1] as f32, h[2] as f32]])
                        .with_centers([t])
                        .with_quaternions([q])
                        .with_colors([rgb])
                        .with_fill_mode(rerun::FillMode::Solid),
                )?,
                Primitive::Sphere { radius_m } => log(
                    path,
                    &rerun::Ellipsoids3D::from_centers_and_radii([t], [radius_m as f32])
                        .with_colors([rgb])
                        .with_fill_mode(rerun::FillMode::Solid),
                )?,
                Primitive::Cylinder {
                    half_height_m,
                    radius_m,
                } => log(
                    path,
                    &rerun::Cylinders3D::from_lengths_and_radii(
                        [2.0 * half_height_m as f32],
                        [radius_m as f32],
                    )
                    .with_centers([t])
                    .with_quaternions([q])
                    .with_colors([rgb])
                    .with_fill_mode(rerun::FillMode::Solid),
                )?,
            }
        }
        Ok(())
    }

    fn set_times(&self, record: &StepRecord) {
        self.rec.set_duration_secs("sim_time", record.t_s);
        self.rec.set_time_sequence("step", self.global_step as i64);
        self.rec.set_time_sequence(
            "chunk",
            ((record.step.saturating_sub(1)) / CHUNK_LEN) as i64,
        );
        self.rec.set_time_sequence("episode", record.episode as i64);
    }

    fn log_scene(&mut self, world: &World, record: &StepRecord) -> Result<()> {
        for (part, pose) in self.parts.iter().zip(world.part_poses()) {
            self.rec
                .log(format!("world/{}", part.name), &transform(&pose))?;
        }
        if let (Some(i), true, false) = (self.egg_index, record.egg_broken, self.egg_broken_drawn) {
            self.log_geometry(&self.parts[i], BROKEN_RGB, Timing::Temporal)?;
            self.egg_broken_drawn = true;
        }
        Ok(())
    }

    fn log_tactile(&self, world: &World, record: &StepRecord) -> Result<()> {
        let pads = world.pads();
        let geom = pads.geometry();
        for (k, side) in PADS.iter().enumerate() {
            if let Some(reading) = pads.reading(k) {
                let normal: Vec<f32> = reading.taxels_n.iter().map(|t| t[2] as f32).collect();
                // Rows run across the finger (pad x), columns along it (pad y): an image `cols` wide.
                let image = rerun::Image::from_elements(
                    &normal,
                    [geom.cols as u32, geom.rows as u32],
                    rerun::ColorModel::L,
                );
                self.rec.log(format!("tactile/{side}/taxels"), &image)?;
            }
            let frame = world.pad_frame(k);
            let (origins, vectors): (Vec<[f32; 3]>, Vec<[f32; 3]>) = pads
                .contacts(k)
                .iter()
                .map(|c| {
                    let p = frame * Point3::from(c.point_m);
                    let f = frame.rotation * nalgebra::Vector3::from(c.force_n);
                    (
                        [p.x as f32, p.y as f32, p.z as f32],
                        [f.x as f32, f.y as f32, f.z as f32].map(|v| v * ARROW_M_PER_N),
                    )
                })
                .unzip();
            self.rec.log(
                format!("tactile/{side}/forces"),
                &rerun::Arrows3D::from_vectors(vectors).with_origins(origins),
            )?;
            if let Some(w) = record.wrench {
                for (j, name) in WRENCH_NAMES.iter().enumerate() {
                    self.rec.log(
                        format!("tactile/{side}/wrench/{name}"),
                        &rerun::Scalars::single(w[6 * k + j]),
                    )?;
                }
            }
        }
        Ok(())
    }
}

/// The default view: the 3-D scene beside the two taxel maps and the wrench plots.
fn layout() -> Blueprint {
    Blueprint::new(Horizontal::new([
        Spatial3DView::new("scene").with_origin("world").into(),
        Vertical::new([
            Horizontal::new([
                Spatial2DView::new("left pad")
                    .with_origin("tactile/left/taxels")
                    .into(),
                Spatial2DView::new("right pad")
                    .with_origin("tactile/right/taxels")
                    .into(),
            ])
            .into(),
            TimeSeriesView::new("left wrench")
                .with_origin("tactile/left/wrench")
                .into(),
            TimeSeriesView::new("right wrench")
                .with_origin("tactile/right/wrench")
                .into(),
            TimeSeriesView::new("critic values and route")
                .with_origin("critic")
                .into(),
        ])
        .into(),
    ]))
}

/// One chunk boundary of an online-adaptation episode, as the recording shows it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChunkView {
    /// Episode index.
    pub episode: u64,
    /// Control steps before the chunk.
    pub step: u64,
    /// Simulated time at the boundary, s.
    pub t_s: f64,
    /// Routed to the refiner (else the reference chunk runs).
    pub routed: bool,
    /// The window whose refiner drives it.
    pub window: Option<torl_hw::stage::ContactWindow>,
    /// `min Q_task` of the chunk about to run (routed chunks with a critic).
    pub q_task: Option<f32>,
    /// `min Q_ic` of the chunk about to run.
    pub q_ic: Option<f32>,
}

impl Recorder {
    /// Logs a chunk boundary: `critic/route` (1 = refiner, 0 = base) and the critic values.
    pub fn log_chunk(&mut self, c: &ChunkView) -> Result<()> {
        self.rec.set_duration_secs("sim_time", c.t_s);
        self.rec
            .set_time_sequence("step", (self.episode_step_offset + c.step) as i64);
        self.rec
            .set_time_sequence("chunk", (c.step / CHUNK_LEN) as i64);
        self.rec.set_time_sequence("episode", c.episode as i64);
        let route = if c.routed { 1.0 } else { 0.0 };
        self.rec
            .log("critic/route", &rerun::Scalars::single(route))?;
        let window = c
            .window
            .and_then(|w| serde_json::to_value(w).ok())
            .and_then(|v| v.as_str().map(str::to_owned))
            .unwrap_or_else(|| "base".into());
        self.rec
            .log("critic/window", &rerun::TextLog::new(window))?;
        if let Some(q) = c.q_task {
            self.rec
                .log("critic/q_task", &rerun::Scalars::single(f64::from(q)))?;
        }
        if let Some(q) = c.q_ic {
            self.rec
                .log("critic/q_ic", &rerun::Scalars::single(f64::from(q)))?;
        }
        Ok(())
    }
}

impl Recorder {
    fn begin_episode(&mut self, episode: u64, world: &World) -> Result<()> {
        self.rec.set_time_sequence("episode", episode as i64);
        self.rec.set_time_sequence("step", self.global_step as i64);
        if self.parts.is_empty() {
            self.parts = world.parts();
            self.egg_index = self.parts.iter().position(|p| p.name == "egg");
        }
        for (i, part) in self.parts.iter().enumerate() {
            let timing = if Some(i) == self.egg_index {
                Timing::Temporal
            } else {
                Timing::Static
            };
            self.log_geometry(part, colour(&part.name), timing)?;
        }
        self.egg_broken_drawn = false;
        self.episode_step_offset = self.global_step;
        Ok(())
    }

    fn step_episode(&mut self, record: &StepRecord, world: &World) -> Result<()> {
        self.global_step = self.episode_step_offset + record.step;
        self.set_times(record);
        self.log_scene(world, record)?;
        self.log_tactile(world, record)?;
        self.rec
            .log("stage/true", &rerun::TextLog::new(record.stage.clone()))?;
        let source = match record.source {
            ControlSource::Policy => "policy",
            ControlSource::Human => "human",
        };
        self.rec
            .log("control/source", &rerun::TextLog::new(source))?;
        Ok(())
    }

    fn end_episode(&mut self, result: &EpisodeResult) -> Result<()> {
        let text = format!(
            "episode {}: {} after {:.2} s",
            result.episode,
            result.outcome.label(),
            result.duration_s
        );
        let level = if result.outcome == torl_sim::task::Outcome::Success {
            "INFO"
        } else {
            "WARN"
        };
        self.rec.log(
            "episode/outcome",
            &rerun::TextLog::new(text).with_level(level),
        )?;
        Ok(())
    }
}

/// Records through the episode observer hooks; the first logging error is kept and reported at the end.
pub struct RecordingObserver {
    /// The recorder.
    pub recorder: Recorder,
    /// The first error, if any.
    pub error: Option<anyhow::Error>,
}

impl RecordingObserver {
    fn keep(&mut self, r: Result<()>) {
        if let (Err(e), None) = (r, &self.error) {
            self.error = Some(e);
        }
    }
}

impl EpisodeObserver for RecordingObserver {
    fn begin(&mut self, episode: u64, world: &World) {
        let r = self.recorder.begin_episode(episode, world);
        self.keep(r);
    }
    fn chunk(&mut self, episode: u64, note: &ChunkNote, step: u64, t_s: f64) {
        let r = self.recorder.log_chunk(&ChunkView {
            episode,
            step,
            t_s,
            routed: note.routed,
            window: note.window,
            q_task: note.q_task,
            q_ic: note.q_ic,
        });
        self.keep(r);
    }
    fn step(&mut self, record: &StepRecord, world: &World) {
        let r = self.recorder.step_episode(record, world);
        self.keep(r);
    }
    fn end(&mut self, result: &EpisodeResult) {
        let r = self.recorder.end_episode(result);
        self.keep(r);
    }
}
