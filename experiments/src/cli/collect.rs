//! `torl collect`: expert demonstrations into a dataset directory, resumable.

use super::piper::PiperArgs;
use super::settings_or_default;
use super::values::{RunOn, choice};
use anyhow::{Context, Result};
use std::path::PathBuf;
use torl_experiments::collect;
use torl_experiments::jobs::Jobs;
use torl_experiments::rundir::{Finished, RunDir, Start};
use torl_hw::robot::Robot;
use torl_sim::expert::ExpertConfig;
use torl_sim::scene::find_scene;
use torl_sim::task::Task;

/// `torl collect` options.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Episodes to record (the paper used 539 demonstrations).
    #[arg(long, default_value_t = 539)]
    episodes: usize,
    /// Which task the expert demonstrates.
    #[arg(long, value_parser = choice::<Task>(), default_value = "full")]
    task: Task,
    /// Run seed; starts and perturbations derive from it.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Scene file (default: latch_box.toml as `torl --help` says, else the built-in one).
    #[arg(long)]
    scene: Option<PathBuf>,
    /// TOML overriding the coverage perturbations (`burst_probability`, `burst_steps`,
    /// `translation_std_m`, `rotation_std_rad`, `gripper_std_m`).
    #[arg(long)]
    coverage: Option<PathBuf>,
    /// Dataset directory (default: a fresh runs/collect-N).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Episodes run at once, one per thread (default: one per core). The dataset is the same,
    /// byte for byte, for any number.
    #[arg(long)]
    jobs: Option<usize>,
    /// Continue the collection in --out (repeat the original command and add --resume).
    #[arg(long, requires = "out")]
    resume: bool,
    /// Who demonstrates: the simulator's privileged expert, or a person on the Piper through
    /// the leader arm (--leader-can; each episode waits for the leader at the follower's start
    /// pose, Enter marks the next stage, `e` + Enter ends the episode, `s`/`f` + Enter judges it).
    #[arg(long, value_parser = choice::<RunOn>(), default_value = "sim")]
    backend: RunOn,
    #[command(flatten)]
    piper: PiperArgs,
    /// Piper: longest demonstration, s (default: the task's time limit).
    #[arg(long)]
    max_episode_s: Option<f64>,
    /// DAgger-style relabelling (sim only): the learned reference in this model directory
    /// (`train-ref`'s `model/`) drives, and the privileged expert takes over from the states it
    /// reaches on a schedule (--takeover), then hands back. The expert's rows are the
    /// demonstrations; the learner's are masked in training. No coverage noise. A reference
    /// trained on such data is stronger than a real one could be (no rig has a privileged
    /// expert): report it beside the paper's recipe, not instead of it.
    #[arg(long, value_name = "MODEL")]
    dagger: Option<PathBuf>,
    /// With --dagger: TOML overriding when the expert takes over (`learner_chunks = [1, 6]`,
    /// `expert_chunks = 6`).
    #[arg(long, requires = "dagger")]
    takeover: Option<PathBuf>,
    /// With --dagger: the learner's actions per query, K (default: the model's own).
    #[arg(long, requires = "dagger")]
    steps_per_query: Option<usize>,
    /// With --dagger: scale of the learner's flow noise (1 samples the learned distribution).
    #[arg(long, requires = "dagger", default_value_t = 1.0)]
    flow_noise_scale: f32,
}

/// Runs `torl collect`.
pub fn run(a: Args) -> Result<()> {
    if a.episodes == 0 {
        anyhow::bail!("--episodes must be at least 1");
    }
    super::check_max_episode_s(a.max_episode_s)?;
    if a.backend == RunOn::Piper {
        return collect_piper(a);
    }
    a.piper.refuse_on_sim()?;
    if a.max_episode_s.is_some() {
        anyhow::bail!(
            "--max-episode-s caps demonstrations on the rig (--backend piper); the expert's episodes end with the task"
        );
    }
    let jobs = match a.jobs {
        Some(n) => Jobs::new(n).context("--jobs must be at least 1")?,
        None => Jobs::cores(),
    };
    if a.dagger.is_some() && a.coverage.is_some() {
        anyhow::bail!(
            "--coverage perturbs the expert's own demonstrations; with --dagger the learner's errors are the perturbation"
        );
    }
    let coverage: torl_sim::coverage::CoverageConfig =
        settings_or_default(a.coverage.as_deref(), "coverage")?;
    let dagger = match &a.dagger {
        None => None,
        Some(model) => {
            let saved = torl_policy::wrench_ref::load_config(model).with_context(|| {
                format!(
                    "--dagger {}: not a learned reference's model directory (train-ref's `model/`)",
                    model.display()
                )
            })?;
            let steps_per_query = a.steps_per_query.unwrap_or(saved.executed_steps);
            if steps_per_query == 0 || steps_per_query > saved.horizon {
                anyhow::bail!(
                    "--steps-per-query {steps_per_query}: must be 1 to the model's horizon {}",
                    saved.horizon
                );
            }
            Some(collect::DaggerCollect {
                model: model.clone(),
                steps_per_query,
                flow_noise_scale: a.flow_noise_scale,
                takeover: settings_or_default(a.takeover.as_deref(), "takeover")?,
            })
        }
    };
    let cfg = collect::CollectConfig {
        seed: a.seed,
        episodes: a.episodes,
        scene: a.scene.map_or_else(find_scene, Ok)?,
        task: a.task,
        expert: ExpertConfig::default(),
        coverage,
        dagger,
    };
    let start = Start::from_resume_flag(a.resume);
    // A complete dataset resumes to itself; `collect` refuses other settings.
    let dir = RunDir::start(a.out.as_deref(), "collect", start, Finished::Continue)?;
    let s = collect::collect(&cfg, &dir, start, jobs)?;
    println!(
        "{} episodes ({} successes), {} steps, {} stages; dataset: {}",
        s.episodes,
        s.successes,
        s.steps,
        s.stages.len(),
        dir.path().display()
    );
    Ok(())
}

/// `torl collect --backend piper`: leader-arm demonstrations on the rig.
fn collect_piper(a: Args) -> Result<()> {
    if a.jobs.is_some_and(|n| n > 1) {
        anyhow::bail!("--jobs runs simulated episodes side by side; the rig has one arm");
    }
    if a.coverage.is_some() {
        anyhow::bail!("--coverage perturbs the simulated expert; on the rig a person demonstrates");
    }
    if a.dagger.is_some() {
        anyhow::bail!(
            "--dagger needs the simulator's privileged expert to take over; on the rig a person demonstrates"
        );
    }
    let (_, scene) = super::load_scene(a.scene.clone(), None)?;
    let setup = a.piper.setup()?;
    if setup.leader_can.is_none() {
        anyhow::bail!(
            "--backend piper records demonstrations by leader-arm teleoperation: give --leader-can IFACE (the leader's own CAN interface)"
        );
    }
    let cfg = torl_experiments::rig_collect::RigCollectConfig {
        task: a.task,
        episodes: a.episodes,
        time_limit_s: a
            .max_episode_s
            .unwrap_or(f64::INFINITY)
            .min(a.task.time_limit_s(&scene)),
        align: torl_experiments::rig_collect::AlignConfig::default(),
        rig: setup,
    };
    let start = Start::from_resume_flag(a.resume);
    let dir = RunDir::start(a.out.as_deref(), "collect-piper", start, Finished::Continue)?;
    let mut rig = torl_experiments::rig::open_rig(&cfg.rig, &scene.rig_config())?;
    let interrupted = torl_experiments::rig::stop_on_signals(&rig)?;
    let mut leader =
        torl_experiments::rig::demo_leader(&cfg.rig, rig.robot.commander().kinematics())?;
    rig.robot.configure().context("cannot bring up the arm")?;
    let mut console = torl_experiments::rig_collect::TypedConsole::spawn(std::io::BufReader::new(
        std::io::stdin(),
    ))
    .with_stop(interrupted.clone());
    let s = torl_experiments::rig_collect::collect_on_rig(
        &cfg,
        &mut rig,
        &mut leader,
        &mut console,
        &dir,
        start,
    );
    if s.is_err() && interrupted.load(std::sync::atomic::Ordering::SeqCst) {
        anyhow::bail!(
            "interrupted (Ctrl-C): the arm was quick-stopped; --resume continues at the first unjudged demonstration"
        );
    }
    let s = s?;
    println!(
        "{} demonstrations ({} judged successes), {} steps ({} held for a stale leader); dataset: {}",
        s.episodes,
        s.successes,
        s.steps,
        s.held_steps,
        dir.path().display()
    );
    Ok(())
}
