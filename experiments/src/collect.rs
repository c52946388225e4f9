//! `torl collect`: demonstrations for the learned reference and the stage estimator (paper §3.1).
//!
//! Each episode is the privileged expert doing the full Cup → Latch → Egg task from randomised
//! starts, with coverage perturbations ([`torl_sim::coverage`]) that it corrects. Every control
//! step becomes a dataset row ([`torl_policy::dataset`]): the observation (joints, gripper, the
//! 12-D wrench), the object state, the executed action and the expert's label, the ground-truth
//! stage and the control source. Failed episodes are kept with their outcome; a trainer chooses.
//!
//! With `dagger` set (`--dagger MODEL`), a learned reference drives instead and the expert takes
//! over from the states it reaches on a schedule ([`torl_sim::dagger`]): the expert's rows are
//! labelled human, the learner's `source::LEARNER`, which the reference's trainer masks. No
//! coverage noise then: the learner's own errors are the perturbation.
//!
//! The run directory holds `config.json` (written first), `dataset.json` and `episodes/`, and
//! once every episode is in, `summary.json` ([`SUMMARY`]). An episode is listed only once its
//! file is in place, so a killed collection resumes with `--resume` at the first unlisted
//! episode, and the dataset reads as incomplete until then.

use crate::jobs::{Jobs, for_each_in_order};
use crate::learned_episode::{LearnedEpisode, run_learned_episode_with};
use crate::rundir::RunDir;
use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use torl_hw::types::ControlSource;
use torl_policy::dataset::{DatasetWriter, ROW_WIDTH, column, source};
use torl_policy::start::Start;
use torl_policy::wrench_ref::WrenchRef;
use torl_sim::SimRobot;
use torl_sim::coverage::{CoverageConfig, CoverageNoise};
use torl_sim::dagger::{ExpertTakeover, TakeoverConfig};
use torl_sim::episode::{Assist, EpisodeObserver, EpisodeResult, PlanFrom, StepRecord};
use torl_sim::expert::ExpertConfig;
use torl_sim::scene::SceneConfig;
use torl_sim::seed::{Stream, derive, rng};
use torl_sim::task::Task;
use torl_sim::world::{StartPoses, World};

/// Everything a collection depends on (`config.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CollectConfig {
    /// Run seed: starts and perturbations derive from it.
    pub seed: u64,
    /// Episodes planned. Default 539 (the paper's demonstrations).
    pub episodes: usize,
    /// The scene file.
    pub scene: PathBuf,
    /// The task demonstrated. Default the full Cup → Latch → Egg sequence.
    pub task: Task,
    /// The expert.
    pub expert: ExpertConfig,
    /// Coverage perturbations (not with `dagger`).
    pub coverage: CoverageConfig,
    /// DAgger-style relabelling: a learned reference drives and the expert takes over (None: the
    /// expert demonstrates alone).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dagger: Option<DaggerCollect>,
}

/// The learner of a DAgger collection and when the expert takes it over.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DaggerCollect {
    /// The learned reference's model directory (`train-ref`'s `model/`).
    pub model: PathBuf,
    /// Actions of each query that run (K). Default: the model's `executed_steps`.
    pub steps_per_query: usize,
    /// Scale of the flow's starting noise (1: sample the learned distribution). Default 1.
    pub flow_noise_scale: f32,
    /// When the expert takes over and for how long.
    pub takeover: TakeoverConfig,
}

/// Rows of one episode, built step by step, each with its stage name: the dataset numbers stages
/// in the order they are first seen, which is known only when episodes are written in order.
#[derive(Default)]
struct Rows {
    rows: Vec<(String, Vec<f32>)>,
    /// A DAgger collection: the policy's rows are the learner's.
    learner_is_policy: bool,
}

/// Writes `values` into the column group `name` of `row` (a name not in the layout: nothing).
pub(crate) fn put(row: &mut [f32], name: &str, values: &[f64]) {
    if let Some(r) = column(name) {
        row[r]
            .iter_mut()
            .zip(values)
            .for_each(|(d, v)| *d = *v as f32);
    }
}

fn pose7(position: &[f64; 3], q: &[f64; 4]) -> [f64; 7] {
    [
        position[0],
        position[1],
        position[2],
        q[0],
        q[1],
        q[2],
        q[3],
    ]
}

/// The dataset row of one step record (the layout of [`torl_policy::dataset::COLUMNS`]).
pub fn row(r: &StepRecord, stage_index: usize) -> Vec<f32> {
    let mut row = vec![0.0; ROW_WIDTH];
    put(&mut row, "step", &[r.step as f64]);
    put(&mut row, "t_s", &[r.t_s]);
    put(&mut row, "q_rad", &r.q_rad);
    put(&mut row, "gripper_m", &[r.gripper_m]);
    put(&mut row, "wrench", &r.wrench.unwrap_or([0.0; 12]));
    put(
        &mut row,
        "wrench_valid",
        &[f64::from(u8::from(r.wrench.is_some()))],
    );
    put(
        &mut row,
        "wrench_stamp_s",
        &[r.tactile_stamp_s.unwrap_or(0.0)],
    );
    put(
        &mut row,
        "ee_pose",
        &pose7(&r.ee_pose.position_m, &r.ee_pose.quaternion_xyzw),
    );
    put(
        &mut row,
        "ee_target",
        &pose7(&r.ee_target.position_m, &r.ee_target.quaternion_xyzw),
    );
    put(
        &mut row,
        "cup_pose",
        &pose7(&r.cup.position_m, &r.cup.quaternion_xyzw),
    );
    put(
        &mut row,
        "egg_pose",
        &pose7(&r.egg.position_m, &r.egg.quaternion_xyzw),
    );
    put(&mut row, "latch_angle_rad", &[r.latch_angle_rad]);
    put(
        &mut row,
        "latch_locked",
        &[f64::from(u8::from(r.latch_locked))],
    );
    put(&mut row, "egg_broken", &[f64::from(u8::from(r.egg_broken))]);
    put(&mut row, "action", &r.action);
    put(&mut row, "label", &r.label);
    put(&mut row, "stage", &[stage_index as f64]);
    let human = r.source == ControlSource::Human;
    put(&mut row, "source", &[f64::from(u8::from(human))]);
    row
}

impl EpisodeObserver for Rows {
    fn begin(&mut self, _episode: u64, _world: &World) {}
    fn step(&mut self, record: &StepRecord, _world: &World) {
        let mut r = row(record, 0);
        if self.learner_is_policy
            && record.source == ControlSource::Policy
            && let Some(c) = column("source")
        {
            r[c.start] = source::LEARNER;
        }
        self.rows.push((record.stage.clone(), r));
    }
    fn end(&mut self, _result: &EpisodeResult) {}
}

/// One thread's simulator and, in a DAgger collection, its own copy of the learner.
struct Worker {
    robot: SimRobot,
    learner: Option<WrenchRef>,
}

/// The file a finished collection writes last: its [`CollectSummary`].
pub const SUMMARY: &str = "summary.json";

/// What a collection produced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CollectSummary {
    /// Episodes in the dataset.
    pub episodes: usize,
    /// Of them, successes.
    pub successes: usize,
    /// Rows.
    pub steps: u64,
    /// Stages seen.
    pub stages: Vec<String>,
}

/// The dataset writer of a collection of `episodes` whose settings are `cfg`: a new dataset in
/// `dir` with `cfg` saved as `config.json` (refused where a dataset already is, before anything is
/// written), or the one there continued, refused when `config.json` holds other settings. The
/// simulator's and the rig's collections share it.
pub fn dataset_writer(
    dir: &RunDir,
    start: Start,
    episodes: usize,
    cfg: &impl Serialize,
) -> Result<DatasetWriter> {
    match start {
        Start::Fresh => {
            let w = DatasetWriter::create(dir.path(), episodes)?;
            dir.write_json("config.json", cfg)?;
            Ok(w)
        }
        Start::Resume => {
            let file = dir.path().join("config.json");
            let text = std::fs::read_to_string(&file)
                .with_context(|| format!("cannot read {}", file.display()))?;
            let saved: serde_json::Value = serde_json::from_str(&text)
                .with_context(|| format!("{} is not a collection config", file.display()))?;
            if saved != serde_json::to_value(cfg)? {
                bail!(
                    "{}: the collection was started with other settings; repeat its command with --resume",
                    file.display()
                );
            }
            Ok(DatasetWriter::resume(dir.path())?)
        }
    }
}

/// Runs (or resumes) the collection `cfg` in `dir`, `jobs` episodes at a time. The dataset is the
/// same, byte for byte, for any `jobs`: episodes are independent and written in order.
pub fn collect(
    cfg: &CollectConfig,
    dir: &RunDir,
    start: Start,
    jobs: Jobs,
) -> Result<CollectSummary> {
    cfg.coverage.validate().map_err(anyhow::Error::msg)?;
    let mut writer = dataset_writer(dir, start, cfg.episodes, cfg)?;
    let scene = SceneConfig::load(&cfg.scene, None)
        .with_context(|| format!("cannot load the scene {}", cfg.scene.display()))?;
    let done = writer.manifest().episodes.len();
    let bar = ProgressBar::new(cfg.episodes as u64);
    if let Ok(style) =
        ProgressStyle::with_template("{bar:30} {pos}/{len} episodes  {msg}  {elapsed} (eta {eta})")
    {
        bar.set_style(style);
    }
    bar.set_position(done as u64);
    if let Some(d) = &cfg.dagger {
        d.takeover.validate().map_err(anyhow::Error::msg)?;
    }
    let make = || -> Result<Worker> {
        let robot = SimRobot::new(&scene, StartPoses::nominal(&scene))
            .context("cannot build the simulator")?;
        let learner = match &cfg.dagger {
            Some(d) => Some(
                WrenchRef::load(&d.model, None, &torl_rl::Device::flex())
                    .with_context(|| {
                        format!("cannot load the learned reference in {}", d.model.display())
                    })?
                    .with_noise_scale(d.flow_noise_scale),
            ),
            None => None,
        };
        Ok(Worker { robot, learner })
    };
    let episode = |w: &mut Worker, episode: u64| -> Result<(EpisodeResult, Rows)> {
        let starts = StartPoses::sample(&scene, cfg.seed, episode);
        if let (Some(d), Some(model)) = (&cfg.dagger, w.learner.as_mut()) {
            model.reseed(derive(cfg.seed, Stream::Reference, episode));
            let mut expert = ExpertTakeover::new(
                d.takeover.clone(),
                cfg.expert.clone(),
                &scene,
                cfg.task,
                d.steps_per_query,
                rng(cfg.seed, Stream::Takeover, episode),
            );
            let mut rows = Rows {
                learner_is_policy: true,
                ..Rows::default()
            };
            let spec = LearnedEpisode {
                task: cfg.task,
                episode,
                starts,
                chunk_len: d.steps_per_query,
            };
            let r = run_learned_episode_with(&mut w.robot, model, spec, &mut expert, &mut rows)
                .with_context(|| format!("episode {episode}"))?;
            return Ok((r, rows));
        }
        let robot = &mut w.robot;
        let mut noise = CoverageNoise::new(
            cfg.coverage.clone(),
            rng(cfg.seed, Stream::Coverage, episode),
        );
        let mut rows = Rows::default();
        let r = torl_sim::episode::run_planned_episode(
            robot,
            cfg.task,
            &cfg.expert,
            episode,
            starts,
            PlanFrom::TrueState,
            Assist::Coverage(&mut noise),
            &mut rows,
        )
        .with_context(|| format!("episode {episode}"))?;
        Ok((r, rows))
    };
    for_each_in_order(
        jobs,
        done as u64..cfg.episodes as u64,
        make,
        episode,
        |i, (r, rows)| {
            writer.push_labelled_episode(i, &r.outcome.label(), rows.rows)?;
            bar.inc(1);
            bar.set_message(r.outcome.label());
            Ok(())
        },
    )?;
    bar.finish_and_clear();
    let m = writer.manifest();
    let summary = CollectSummary {
        episodes: m.episodes.len(),
        successes: m.episodes.iter().filter(|e| e.outcome == "success").count(),
        steps: m.episodes.iter().map(|e| e.steps).sum(),
        stages: m.stages.clone(),
    };
    dir.write_json(SUMMARY, &summary)?;
    Ok(summary)
}
