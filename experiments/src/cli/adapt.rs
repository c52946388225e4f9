//! `torl adapt`: one online-adaptation run, in the simulator or on the Piper; and
//! [`RunSettings`], the settings it shares with `torl ablate`, resolved into the run's complete
//! [`AdaptConfig`] in one place.

use super::piper::PiperArgs;
use super::values::{RunOn, choice};
use super::{check_max_episode_s, load_scene};
use anyhow::{Context, Result};
use std::path::PathBuf;
use torl_experiments::adapt::{
    self,
    config::{AdaptConfig, LearnedRouter, Router, Variant, Window},
};
use torl_experiments::rundir::{Finished, RunDir, Start};
use torl_experiments::viz;
use torl_sim::operator::{OperatorConfig, OperatorProfile};
use torl_sim::scene::{SceneConfig, find_scene};

/// The settings `torl adapt` and `torl ablate` share (ablate resolves them for every run).
#[derive(Debug, clap::Args)]
pub struct RunSettings {
    /// The contact window to refine.
    #[arg(long, value_parser = choice::<Window>(), default_value = "latch")]
    stage: Window,
    /// Online budget in simulated robot minutes (resets excluded). Default: the window's paper
    /// budget (cup 23.5, latch 40.3, egg-grasp 29.2, egg-place 27.8).
    #[arg(long)]
    budget_min: Option<f64>,
    /// Final evaluation trials (autonomous, no updates).
    #[arg(long, default_value_t = 30)]
    eval_trials: u64,
    /// Evaluation trials at each adaptation-curve point (0 = none).
    #[arg(long, default_value_t = 10)]
    curve_eval_trials: u64,
    /// Shift preset met online and in evaluation. Default: the window's (cup
    /// misregistered_holder, latch worn_keeper, egg-grasp varied_eggs, egg-place
    /// misregistered_nest).
    #[arg(long)]
    shift: Option<String>,
    /// Scene file (default: latch_box.toml as `torl --help` says, else the built-in one).
    #[arg(long)]
    scene: Option<PathBuf>,
    /// How the simulated operator rescues during online collection (docs/design.md §6.4.1): its
    /// triggers, correction, reaction delay and skill noise. A `--config` `[operator]` table still
    /// sets single fields on top.
    #[arg(long, value_parser = choice::<OperatorProfile>(), default_value = "restart")]
    operator: OperatorProfile,
    /// TOML file overriding any other setting of the run (e.g. `warmup_chunks = 50`,
    /// `[refiner] hidden = 128`); config.json of a run shows every field.
    #[arg(long)]
    config: Option<PathBuf>,
    /// The learned reference (`model/` of a `torl train-ref` run) instead of the scripted one;
    /// its compact token z joins the refiner's context.
    #[arg(long)]
    reference_model: Option<PathBuf>,
}

impl RunSettings {
    /// The window these settings name on the command line (a `--config` may still override it).
    pub fn stage(&self) -> Window {
        self.stage
    }

    /// The resolved configuration of one run; an invalid setting or scene is an error naming it.
    pub fn adapt_config(
        &self,
        variant: Variant,
        seed: u64,
        router: Router,
        stage_model: Option<PathBuf>,
    ) -> Result<AdaptConfig> {
        let scene = self.scene.clone().map_or_else(find_scene, Ok)?;
        let mut cfg = AdaptConfig::for_window(self.stage, variant, scene);
        cfg.seed = seed;
        if let Some(b) = self.budget_min {
            cfg.budget_min = b;
        }
        cfg.operator = OperatorConfig::for_profile(self.operator);
        cfg.eval_trials = self.eval_trials;
        cfg.curve_eval_trials = self.curve_eval_trials;
        if let Some(s) = &self.shift {
            cfg.shift = s.clone();
        }
        cfg.router = router;
        cfg.learned_router = stage_model.map(|model| LearnedRouter {
            model,
            gate: torl_rl::routing::GateConfig::default(),
        });
        if let Some(path) = &self.config {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read {}", path.display()))?;
            cfg = cfg
                .with_overrides(&text)
                .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        }
        if let Some(dir) = &self.reference_model {
            let m = torl_policy::wrench_ref::load_config(dir).with_context(|| {
                format!("cannot read the learned reference in {}", dir.display())
            })?;
            cfg.reference_model = Some(std::path::absolute(dir)?);
            cfg.layout.z_dim = m.d_model;
        }
        let cfg = cfg
            .resolve()
            .map_err(|e| anyhow::anyhow!("invalid adapt setting: {e}"))?;
        SceneConfig::load(&cfg.scene, Some(&cfg.shift))
            .with_context(|| format!("cannot load the scene {}", cfg.scene.display()))?;
        Ok(cfg)
    }
}

/// `torl adapt` options.
#[derive(Debug, clap::Args)]
#[command(args_override_self = true)]
pub struct Args {
    /// The variant: full (the method), no-ic, no-wrench, rlt (neither), ref-only (no refinement).
    #[arg(long, value_parser = choice::<Variant>(), default_value = "full")]
    variant: Variant,
    /// Run seed; every random stream derives from it.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Run directory (default: a fresh runs/adapt-<stage>-<variant>-N).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the run in --out from its checkpoint (repeat the original command and add --resume).
    #[arg(long, requires = "out")]
    resume: bool,
    /// Route source: the ground-truth stage (oracle) or the stage estimator through the route
    /// gate (learned, with --stage-model).
    #[arg(long, value_parser = choice::<Router>(), default_value = "oracle")]
    router: Router,
    /// The stage estimator for `--router learned`: the `model/` directory of a `torl train-stage`
    /// run (train it on demonstrations of the same task: `torl collect --task latch`).
    #[arg(long)]
    stage_model: Option<PathBuf>,
    /// Save a rerun recording to this .rrd file: the first online episode, the first after every
    /// curve point, and every final evaluation trial (scene, pads, wrenches, stage, source, route,
    /// critic values).
    #[arg(long)]
    rrd: Option<PathBuf>,
    /// Evaluation trials run at once, one per thread (final and curve evaluations; default: one
    /// per core, 1 with --rrd). Results are the same for any number; online episodes and learner
    /// steps stay in one sequence.
    #[arg(long)]
    jobs: Option<usize>,
    /// Where the online episodes run: the simulator, or the Piper (`--backend piper`, with
    /// `--router learned`). On the rig the learner runs beside the 20 Hz loop, the operator takes
    /// over with the leader arm and types each episode's verdict (`s`/`f` + Enter); there are no
    /// curve points (`--curve-eval-trials` and `--shift` do not apply). Rehearsed on the emulator
    /// with physics (`--piper-emulator --emulator-world SCENE`), the world's task monitor judges
    /// and the `--operator` profile takes over where no leader arm is connected.
    #[arg(long, value_parser = choice::<RunOn>(), default_value = "sim")]
    backend: RunOn,
    #[command(flatten)]
    piper: PiperArgs,
    /// Piper: cap each episode at this many seconds (default: the time limit of the window's task).
    #[arg(long)]
    max_episode_s: Option<f64>,
    #[command(flatten)]
    settings: RunSettings,
}

impl Args {
    fn config(&self) -> Result<AdaptConfig> {
        self.settings.adapt_config(
            self.variant,
            self.seed,
            self.router,
            self.stage_model.clone(),
        )
    }

    /// How the run starts, and its directory: a fresh start refuses a started run, `--resume`
    /// continues an unfinished one.
    fn run_dir(&self, stem: &str) -> Result<(Start, RunDir)> {
        let start = Start::from_resume_flag(self.resume);
        let dir = RunDir::start(self.out.as_deref(), stem, start, Finished::Refuse)?;
        Ok((start, dir))
    }
}

/// Runs `torl adapt`.
pub fn run(a: Args) -> Result<()> {
    if a.backend == RunOn::Piper {
        return run_piper(a);
    }
    a.piper.refuse_on_sim()?;
    if a.max_episode_s.is_some() {
        anyhow::bail!("--max-episode-s needs --backend piper");
    }
    let jobs = super::episode_jobs(a.jobs, a.rrd.as_deref())?;
    let cfg = a.config()?;
    if cfg.router == Router::Belief {
        anyhow::bail!(
            "--router belief routes on the scripted reference's belief, the rig's view; in sim use the oracle or the learned router"
        );
    }
    let (start, dir) = a.run_dir(&format!(
        "adapt-{}-{}",
        cfg.stage.name(),
        cfg.variant.name()
    ))?;
    let sink = a.rrd.map(viz::Sink::File);
    let r = adapt::adapt(&cfg, &dir, start, sink.as_ref(), jobs)?;
    println!(
        "{} / seed {}: final success {}/{} ({:.0}%, 95% CI {:.0}–{:.0}%) after {:.1} online min, {} updates ({:.1}/s), {:.0} s wall",
        r.variant,
        r.seed,
        r.evaluation.successes,
        r.trials,
        100.0 * r.final_success,
        100.0 * r.final_success_interval[0],
        100.0 * r.final_success_interval[1],
        r.online_min,
        r.learner_steps,
        r.updates_per_s,
        r.wall_s
    );
    let d = &r.diagnostics;
    println!(
        "diagnostics: {} boundary / {} clean chunks; AUC(-Q_ic) {}, AUC(-Q_task) {}; interventions/episode (last 50) {:.2}",
        d.boundary_chunks,
        d.clean_chunks,
        d.auc_q_ic.map(|v| format!("{v:.3}")).unwrap_or("-".into()),
        d.auc_q_task
            .map(|v| format!("{v:.3}"))
            .unwrap_or("-".into()),
        d.last_50.interventions_per_episode
    );
    if let Some(c) = &d.operator_calls {
        println!(
            "operator (shadow, final evaluation): would take over {} of {} trials, {} of them needlessly (the trial succeeded on its own); {} failures it would not have called",
            c.takeovers, c.trials, c.needless, c.unflagged_failures
        );
        for (name, t) in &c.by_trigger {
            println!(
                "  {name}: {} take-overs, {} needless",
                t.takeovers, t.needless
            );
        }
    }
    if let Some(g) = &d.actor_gap {
        println!(
            "actor vs reference on {} replay contexts: chunk endpoints {:.1} mm apart (p50; p90 {:.1}) against a reference travel of {:.1} mm; gripper {:.2} mm apart on average",
            g.chunks,
            g.endpoint_p50_mm,
            g.endpoint_p90_mm,
            g.reference_travel_p50_mm,
            g.gripper_mean_mm
        );
    }
    if r.routing.router == Router::Learned {
        println!(
            "learned router: {} of {} online route decisions differ from the true stage's",
            r.routing.mismatches, r.routing.queries
        );
    }
    println!("run directory: {}", dir.path().display());
    Ok(())
}

fn run_piper(a: Args) -> Result<()> {
    if a.rrd.is_some() {
        anyhow::bail!("--rrd records the simulated scene; it needs --backend sim");
    }
    if a.jobs.is_some_and(|n| n > 1) {
        anyhow::bail!(
            "--jobs runs simulated trials side by side; the rig has one arm (--backend sim)"
        );
    }
    check_max_episode_s(a.max_episode_s)?;
    let cfg = a.config()?;
    if cfg.router == Router::Oracle {
        anyhow::bail!(
            "the rig has no ground-truth stage to route on: use `--router learned --stage-model DIR` or `--router belief`"
        );
    }
    let (_, scene) = load_scene(Some(cfg.scene.clone()), None)?;
    let setup = adapt::rig::RigAdaptSetup {
        rig: a.piper.setup()?,
        time_limit_s: adapt::rig::time_limit_s(&scene, cfg.stage, a.max_episode_s),
    };
    let (start, dir) = a.run_dir(&format!(
        "adapt-{}-{}-{}",
        cfg.stage.name(),
        cfg.variant.name(),
        a.piper.backend_name()
    ))?;
    println!("run directory: {}", dir.path().display());
    let console = Box::new(std::io::BufReader::new(std::io::stdin()));
    let r = adapt::rig::rig_adapt(&cfg, &setup, &dir, start, console)?;
    println!(
        "{} on {}: final success {}/{} (judged by {}) after {} online episodes ({:.1} min), {} learner steps; slowest chunk boundary {:.2} ms",
        r.variant,
        r.backend,
        r.evaluation
            .iter()
            .filter(|v| **v == adapt::rig::Verdict::Success)
            .count(),
        r.trials,
        r.judged_by,
        r.online_episodes,
        r.online_min,
        r.learner_steps,
        r.slowest_boundary_ms
    );
    if let Some(a) = &r.stage_audit {
        println!(
            "stage estimator against the world's ground truth: {:.1}% of {} steps",
            100.0 * a.accuracy(),
            a.steps
        );
    }
    Ok(())
}
