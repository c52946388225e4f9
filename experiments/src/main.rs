//! `torl`: one binary for the whole method. `torl run` runs episodes in the latch-box world or on the
//! Piper (`--backend piper`, real or `--piper-emulator`); `torl piper check` brings the arm up without
//! moving it; `torl bench sim` / `torl bench piper` measure the simulator and the driver.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use std::path::PathBuf;
use torl_experiments::rundir::{Finished, RunDir, Start};
use torl_experiments::{ablate, adapt, bench, collect, piper_bench, rig, run, train_stage, viz};
use torl_sim::expert::ExpertConfig;
use torl_sim::scene::{SceneConfig, default_scene_path};
use torl_sim::task::Task;

/// Tactile-guided online RL testbed: the latch-box world, the Piper arm, the TORL-VLA method.
#[derive(Debug, Parser)]
#[command(name = "torl", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run episodes of a policy on a task and write a run directory (config.json, episodes.jsonl/.csv,
    /// results.json).
    Run(Box<RunArgs>),
    /// Piper bring-up tools.
    Piper {
        #[command(subcommand)]
        what: PiperWhat,
    },
    /// Online refinement of one contact window under a shift (paper §3.2): collect with the
    /// simulated operator, learn with the intervention-censored critic, evaluate autonomously.
    /// Writes config.json, checkpoint/, episodes.jsonl, curve.csv and results.json.
    Adapt(Box<AdaptArgs>),
    /// Run online-adaptation variants × seeds as parallel `torl adapt` processes, then write the
    /// aggregate: ablation.md (mean ± 95% CI), ablation.json and curves.png. Re-running the same
    /// command skips finished runs and resumes unfinished ones.
    Ablate(Box<AblateArgs>),
    /// Record expert demonstrations for the learned reference and the stage estimator: full-task
    /// episodes from randomised starts with coverage perturbations the expert corrects. Writes
    /// config.json, dataset.json and episodes/ (one binary file per episode); --resume continues
    /// a killed collection.
    Collect(Box<CollectArgs>),
    /// Train the stage estimator on a `torl collect` dataset and measure it on held-out
    /// episodes: per-step accuracy (per stage), mismatches next to stage changes, route switches
    /// per episode with and without the route gate. Writes config.json, model/, curve.png and
    /// results.json.
    TrainStage(Box<TrainStageArgs>),
    /// Train the learned wrench-aware reference (paper §3.1: wrench-history token, late fusion,
    /// soft MoE, zero-initialised bypass, joint action-wrench flow matching) on a `torl collect`
    /// dataset, or one of its ablations / baselines; then measure the held-out losses, the query
    /// latency and the future-wrench prediction. Writes config.json, checkpoint/ (every epoch;
    /// --resume), model/, curve.png, wrench.png and results.json.
    TrainRef(Box<TrainRefArgs>),
    /// The reference ablation (paper Table 2 left) and offline baselines (Table 1): every variant
    /// × training seed trained with `train-ref`, then run on each task for the same trials under
    /// the same shift; writes ablation.md (successes out of the trials, mean ± 95% CI over seeds)
    /// and ablation.json. Re-running resumes.
    AblateRef(Box<AblateRefArgs>),
    /// Benchmarks.
    Bench {
        #[command(subcommand)]
        what: BenchWhat,
    },
}

/// The settings `torl adapt` and `torl ablate` share (ablate passes them to every run).
#[derive(Debug, clap::Args)]
struct RunSettings {
    /// The contact window to refine.
    #[arg(long, value_enum, default_value = "latch")]
    stage: adapt::config::StageArg,
    /// Online budget in simulated robot minutes (resets excluded).
    #[arg(long, default_value_t = 40.3)]
    budget_min: f64,
    /// Final evaluation trials (autonomous, no updates).
    #[arg(long, default_value_t = 30)]
    eval_trials: u64,
    /// Evaluation trials at each adaptation-curve point (0 = none).
    #[arg(long, default_value_t = 10)]
    curve_eval_trials: u64,
    /// Shift preset met online and in evaluation.
    #[arg(long, default_value = "worn_keeper")]
    shift: String,
    /// Scene file (default: the built-in scenes/latch_box.toml).
    #[arg(long)]
    scene: Option<PathBuf>,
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
    /// The resolved configuration of one run; an invalid setting or scene is an error naming it.
    fn adapt_config(
        &self,
        variant: adapt::config::Variant,
        seed: u64,
        router: adapt::config::Router,
        stage_model: Option<PathBuf>,
    ) -> Result<adapt::config::AdaptConfig> {
        let scene = self.scene.clone().unwrap_or_else(default_scene_path);
        let mut cfg = adapt::config::AdaptConfig::new(variant, scene);
        cfg.stage = self.stage;
        cfg.seed = seed;
        cfg.budget_min = self.budget_min;
        cfg.eval_trials = self.eval_trials;
        cfg.curve_eval_trials = self.curve_eval_trials;
        cfg.shift = self.shift.clone();
        cfg.router = router;
        cfg.learned_router = stage_model.map(|model| adapt::config::LearnedRouter {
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

    /// The same settings as `torl adapt` arguments (paths made absolute).
    fn adapt_args(&self) -> Result<Vec<String>> {
        let abs = |p: &PathBuf| {
            std::path::absolute(p).with_context(|| format!("bad path {}", p.display()))
        };
        let mut args = vec![
            "--stage".to_owned(),
            "latch".to_owned(),
            format!("--budget-min={}", self.budget_min),
            format!("--eval-trials={}", self.eval_trials),
            format!("--curve-eval-trials={}", self.curve_eval_trials),
            format!("--shift={}", self.shift),
        ];
        if let Some(s) = &self.scene {
            args.push(format!("--scene={}", abs(s)?.display()));
        }
        if let Some(c) = &self.config {
            args.push(format!("--config={}", abs(c)?.display()));
        }
        if let Some(m) = &self.reference_model {
            args.push(format!("--reference-model={}", abs(m)?.display()));
        }
        Ok(args)
    }
}

/// `torl adapt` options.
#[derive(Debug, clap::Args)]
#[command(args_override_self = true)]
struct AdaptArgs {
    /// The variant: full (the method), no-ic, no-wrench, rlt (neither), ref-only (no refinement).
    #[arg(long, value_enum, default_value = "full")]
    variant: adapt::config::Variant,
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
    #[arg(long, value_enum, default_value = "oracle")]
    router: adapt::config::Router,
    /// The stage estimator for `--router learned`: the `model/` directory of a `torl train-stage`
    /// run (train it on demonstrations of the same task: `torl collect --task latch`).
    #[arg(long)]
    stage_model: Option<PathBuf>,
    /// Save a rerun recording to this .rrd file: the first online episode, the first after every
    /// curve point, and every final evaluation trial (scene, pads, wrenches, stage, source, route,
    /// critic values).
    #[arg(long)]
    rrd: Option<PathBuf>,
    /// Where the online episodes run: the simulator, or the Piper (`--backend piper`, with
    /// `--router learned`). On the rig the learner runs beside the 20 Hz loop, the operator takes
    /// over with the leader arm and types each episode's verdict (`s`/`f` + Enter); there are no
    /// curve points (`--curve-eval-trials` and `--shift` do not apply).
    #[arg(long, value_enum, default_value = "sim")]
    backend: BackendArg,
    #[command(flatten)]
    piper: PiperArgs,
    /// Piper: cap each episode at this many seconds (default: the Latch time limit).
    #[arg(long)]
    max_episode_s: Option<f64>,
    #[command(flatten)]
    settings: RunSettings,
}

/// `torl collect` options.
#[derive(Debug, clap::Args)]
struct CollectArgs {
    /// Episodes to record (the paper used 539 demonstrations).
    #[arg(long, default_value_t = 539)]
    episodes: usize,
    /// Which task the expert demonstrates.
    #[arg(long, value_enum, default_value = "full")]
    task: TaskArg,
    /// Run seed; starts and perturbations derive from it.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Scene file (default: the built-in scenes/latch_box.toml).
    #[arg(long)]
    scene: Option<PathBuf>,
    /// TOML overriding the coverage perturbations (`burst_probability`, `burst_steps`,
    /// `translation_std_m`, `rotation_std_rad`, `gripper_std_m`).
    #[arg(long)]
    coverage: Option<PathBuf>,
    /// Dataset directory (default: a fresh runs/collect-N).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the collection in --out (repeat the original command and add --resume).
    #[arg(long, requires = "out")]
    resume: bool,
}

/// `torl train-stage` options.
#[derive(Debug, clap::Args)]
struct TrainStageArgs {
    /// The dataset directory (from `torl collect`); repeat it to train on several at once (e.g.
    /// full-task demos and per-subtask ones), merged with their held-out fractions kept.
    #[arg(long, required = true)]
    dataset: Vec<PathBuf>,
    /// Run directory (default: a fresh runs/stage-N).
    #[arg(long)]
    out: Option<PathBuf>,
    /// TOML overriding the estimator settings (`hidden`, `layers`, `lr`, `batch_size`, `epochs`,
    /// `holdout_fraction`, `boundary_window_steps`, `seed`, `[features]`).
    #[arg(long)]
    config: Option<PathBuf>,
}

/// `torl train-ref` options.
#[derive(Debug, clap::Args)]
struct TrainRefArgs {
    /// The dataset directory (from `torl collect`); repeat it to train on several at once (e.g.
    /// full-task demos and per-subtask ones), merged with their held-out fractions kept.
    #[arg(long, required = true)]
    dataset: Vec<PathBuf>,
    /// The model: full (the method), the ablations no-wht, no-fwp, no-moe, no-bypass, or the
    /// offline baselines pi05 (no wrench), ta-vla (wrench history as prefix tokens), force-vla
    /// (wrench through the MoE, no late fusion or bypass).
    #[arg(long, default_value = "full", value_parser = parse_ref_variant)]
    variant: torl_policy::wrench_ref::config::RefVariant,
    /// Passes over the training episodes (default: the config's, 10).
    #[arg(long)]
    epochs: Option<usize>,
    /// Seed of the weights, batch order and flow noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Run directory (default: a fresh runs/ref-<variant>-N).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the run in --out from its checkpoint (repeat the command; --epochs may grow).
    #[arg(long, requires = "out")]
    resume: bool,
    /// TOML overriding any setting of the model (`d_model`, `experts`, `flow_steps`,
    /// `wrench_loss_weight`, `batch_size`, `[switches]`, ...; see config.json of a run).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Where training runs: cpu, or wgpu (a GPU; builds with `--features torl-experiments/wgpu`).
    /// The measurements after training run on the CPU.
    #[arg(long, default_value = "cpu", value_parser = parse_device)]
    device: torl_policy::backend::Backend,
}

fn parse_device(s: &str) -> Result<torl_policy::backend::Backend, String> {
    use torl_policy::backend::Backend;
    match s {
        "cpu" => Ok(Backend::Cpu),
        "wgpu" => Ok(Backend::Wgpu),
        _ => Err(format!("unknown device `{s}`; one of cpu, wgpu")),
    }
}

fn parse_ref_variant(s: &str) -> Result<torl_policy::wrench_ref::config::RefVariant, String> {
    use torl_policy::wrench_ref::config::RefVariant;
    RefVariant::parse(s).ok_or_else(|| {
        let names: Vec<&str> = RefVariant::ALL.iter().map(|v| v.name()).collect();
        format!("unknown variant `{s}`; one of {}", names.join(", "))
    })
}

fn parse_variant_seeds(
    s: &str,
) -> Result<(torl_policy::wrench_ref::config::RefVariant, u64), String> {
    let (v, n) = s
        .split_once('=')
        .ok_or_else(|| format!("`{s}`: expected variant=N"))?;
    let n: u64 = n
        .parse()
        .map_err(|_| format!("`{s}`: {n} is not a number of seeds"))?;
    if n == 0 {
        return Err(format!("`{s}`: at least one seed"));
    }
    Ok((parse_ref_variant(v)?, n))
}

/// `torl ablate-ref` options.
#[derive(Debug, clap::Args)]
struct AblateRefArgs {
    /// The dataset directory (from `torl collect`); repeat it to train on several at once (e.g.
    /// full-task demos and per-subtask ones), merged with their held-out fractions kept.
    #[arg(long, required = true)]
    dataset: Vec<PathBuf>,
    /// Comma-separated variants (default: the four ablations, the full model and the three
    /// baselines).
    #[arg(
        long,
        value_delimiter = ',',
        value_parser = parse_ref_variant,
        default_value = "full,no-wht,no-fwp,no-moe,no-bypass,pi05,ta-vla,force-vla"
    )]
    variants: Vec<torl_policy::wrench_ref::config::RefVariant>,
    /// Training seeds per variant (1..=N).
    #[arg(long, default_value_t = 3)]
    seeds: u64,
    /// Comma-separated `variant=N` pairs giving some variants another number of seeds than
    /// --seeds (e.g. `full=3,no-moe=3` with `--seeds 1`).
    #[arg(long, value_delimiter = ',', value_parser = parse_variant_seeds)]
    seeds_of: Vec<(torl_policy::wrench_ref::config::RefVariant, u64)>,
    /// Actions of each query run before the next one (K of H), passed to every `run`.
    #[arg(long, default_value_t = 10)]
    steps_per_query: usize,
    /// Scale of the flow's starting noise, passed to every `run`.
    #[arg(long, default_value_t = 1.0)]
    flow_noise_scale: f32,
    /// Comma-separated tasks evaluated.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "cup,latch,egg"
    )]
    tasks: Vec<TaskArg>,
    /// Trials per task (the same start poses for every variant).
    #[arg(long, default_value_t = 30)]
    trials: u64,
    /// Seed of the evaluation start poses.
    #[arg(long, default_value_t = 1000)]
    eval_seed: u64,
    /// Shift preset of the evaluation ("none" for the nominal scene).
    #[arg(long, default_value = "worn_keeper")]
    shift: String,
    /// Passes over the training episodes (default: the model config's).
    #[arg(long)]
    epochs: Option<usize>,
    /// TOML overriding model settings, passed to every `train-ref`.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Processes at once (default: the number of cores).
    #[arg(long)]
    jobs: Option<usize>,
    /// Output directory (default: a fresh runs/ablate-ref-N).
    #[arg(long)]
    out: Option<PathBuf>,
}

/// `torl ablate` options.
#[derive(Debug, clap::Args)]
struct AblateArgs {
    /// Comma-separated variants.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "full,no-ic,no-wrench,rlt,ref-only"
    )]
    variants: Vec<adapt::config::Variant>,
    /// Seeds per variant (1..=N).
    #[arg(long, default_value_t = 3)]
    seeds: u64,
    /// Runs at once (default: the number of cores); each run's learner uses one thread.
    #[arg(long)]
    jobs: Option<usize>,
    /// Output directory (default: a fresh runs/ablate-latch-N).
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    settings: RunSettings,
}

#[derive(Debug, Subcommand)]
enum PiperWhat {
    /// Connect, print firmware, state and errors; sends only the firmware query, moves nothing.
    Check {
        #[command(flatten)]
        link: LinkArgs,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
}

/// The rig's options (with `--backend piper`).
#[derive(Debug, Clone, clap::Args)]
struct PiperArgs {
    #[command(flatten)]
    link: LinkArgs,
    /// Piper: send nothing; log what would be sent (with --can-log) and count it.
    #[arg(long)]
    dry_run: bool,
    /// Piper: bind the tactile UDP input here (e.g. 0.0.0.0:9870; packet layout in hw/src/tactile_udp.rs).
    /// The emulator feeds a local one when not given.
    #[arg(long)]
    tactile_udp: Option<String>,
    /// Piper: SocketCAN interface of a leader arm for human take-over (keyboard `t`/`h` + Enter switch).
    #[arg(long)]
    leader_can: Option<String>,
    /// Piper: driver settings (TOML; any field of `PiperConfig`, e.g. `feedback_timeout_s = 0.1`;
    /// the rest keep their defaults).
    #[arg(long)]
    piper_config: Option<PathBuf>,
}

impl PiperArgs {
    /// The flags that only mean something on the rig, and whether each was given.
    fn rig_only_flags(&self) -> [(&'static str, bool); 7] {
        [
            ("--piper-emulator", self.link.piper_emulator),
            ("--replay", self.link.replay.is_some()),
            ("--can-log", self.link.can_log.is_some()),
            ("--dry-run", self.dry_run),
            ("--tactile-udp", self.tactile_udp.is_some()),
            ("--leader-can", self.leader_can.is_some()),
            ("--piper-config", self.piper_config.is_some()),
        ]
    }

    /// Refuses rig-only flags on the simulator.
    fn refuse_on_sim(&self) -> Result<()> {
        for (flag, set) in self.rig_only_flags() {
            if set {
                anyhow::bail!("{flag} needs --backend piper");
            }
        }
        Ok(())
    }

    /// The rig: its link, CAN log, tactile input, leader arm and driver settings. Refuses a
    /// recorded log (episodes need a live arm) and an unwritable CAN log before anything moves.
    fn setup(&self) -> Result<rig::RigSetup> {
        if self.link.replay.is_some() {
            anyhow::bail!(
                "--replay is for `torl piper check`; an episode needs a live arm or --piper-emulator"
            );
        }
        let mut driver = match &self.piper_config {
            Some(path) => load_piper_config(path)?,
            None => torl_hw::piper::driver::PiperConfig::default(),
        };
        if self.dry_run {
            driver.send_mode = torl_hw::piper::driver::SendMode::DryRun;
        }
        if let Some(log) = &self.link.can_log {
            std::fs::File::create(log)
                .with_context(|| format!("cannot write the CAN log {}", log.display()))?;
        }
        Ok(rig::RigSetup {
            link: self.link.link(),
            can_log: self.link.can_log.clone(),
            tactile_udp: self.tactile_udp.clone(),
            leader_can: self.leader_can.clone(),
            driver,
        })
    }

    /// `piper` or `piper-emulator`.
    fn backend_name(&self) -> &'static str {
        if self.link.piper_emulator {
            "piper-emulator"
        } else {
            "piper"
        }
    }
}

/// How to reach the Piper.
#[derive(Debug, Clone, clap::Args)]
struct LinkArgs {
    /// SocketCAN interface of the arm (bring it up with `sudo ip link set can0 up type can bitrate 1000000`).
    #[arg(long, default_value = "can0")]
    can: String,
    /// Use the built-in frame-level Piper emulator instead of a CAN interface.
    #[arg(long, conflicts_with = "replay")]
    piper_emulator: bool,
    /// Play the arm's side of a recorded `candump -L` log instead of a CAN interface.
    #[arg(long)]
    replay: Option<PathBuf>,
    /// Record every frame sent and received to this file in `candump -L` format.
    #[arg(long)]
    can_log: Option<PathBuf>,
}

impl LinkArgs {
    fn link(&self) -> rig::Link {
        match (&self.replay, self.piper_emulator) {
            (Some(p), _) => rig::Link::Replay(p.clone()),
            (None, true) => rig::Link::Emulator,
            (None, false) => rig::Link::Can(self.can.clone()),
        }
    }
}

#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
enum BackendArg {
    /// The rapier latch-box world.
    Sim,
    /// The AgileX Piper over SocketCAN (or its emulator with --piper-emulator).
    Piper,
}

#[derive(Debug, Subcommand)]
enum BenchWhat {
    /// Updates/s of the exact Latch refiner update (twin task + twin IC critics, actor every 2nd
    /// step, Adam, EMA) on fixed random inputs. For figures to compare, run it on one thread:
    /// `RAYON_NUM_THREADS=1`; `scripts/learner_update.py` is the PyTorch twin with the same flags.
    Learner {
        /// Batch size.
        #[arg(long, default_value_t = 256)]
        batch: usize,
        /// Timed updates.
        #[arg(long, default_value_t = 40)]
        updates: usize,
        /// Untimed warm-up updates.
        #[arg(long, default_value_t = 4)]
        warmup: usize,
        /// The no-ic variant: 2 critics, no hinge.
        #[arg(long)]
        no_ic: bool,
        /// Print JSON (`updates_per_s` and the sizes) instead of text.
        #[arg(long)]
        json: bool,
    },
    /// The Piper driver on the emulator: 200 Hz loop jitter while streaming, and the reaction time of
    /// each safety stop (watchdog, stale feedback, arm error, Ctrl-C).
    Piper {
        /// Seconds of streaming for the loop timing.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Physics steps/s and real-time factor of the full scene with the expert running (one thread).
    Sim {
        /// Full-task episodes to run.
        #[arg(long, default_value_t = 3)]
        episodes: u64,
        /// Seed of the start poses.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Scene file (default: the built-in scenes/latch_box.toml).
        #[arg(long)]
        scene: Option<PathBuf>,
        /// Print JSON (`steps_per_s`, `real_time_factor`, shares) instead of text.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum TaskArg {
    Cup,
    Latch,
    Egg,
    Full,
}

#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
enum PolicyArg {
    /// The privileged scripted expert (true object poses every chunk).
    Expert,
    /// The scripted reference: the expert planning on the nominal belief (objects as perceived at the
    /// start, then moving only with the gripper; nominal physics). Imperfect under --shift.
    Reference,
}

#[derive(Debug, clap::Args)]
struct RunArgs {
    /// Which task: cup, latch, egg, or the full Cup → Latch → Egg sequence.
    #[arg(long, value_enum, default_value = "full")]
    task: TaskArg,
    /// Which policy drives the arm (default: expert in sim; the rig runs the reference, since the
    /// expert needs the simulator's true state).
    #[arg(long, value_enum)]
    policy: Option<PolicyArg>,
    /// With `--policy reference`: run the learned reference in this model directory (`model/` of
    /// a `torl train-ref` run) instead of the scripted one.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// With --checkpoint: actions of each query run before the next one (K of H).
    #[arg(long, default_value_t = 10, requires = "checkpoint")]
    steps_per_query: usize,
    /// With --checkpoint: scale of the noise the flow starts from (1 samples the learned
    /// distribution, 0 is deterministic).
    #[arg(long, default_value_t = 1.0, requires = "checkpoint")]
    flow_noise_scale: f32,
    /// Number of episodes (start poses are randomised per episode from the seed).
    #[arg(long, default_value_t = 30)]
    episodes: u64,
    /// Run seed; every random stream derives from it.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Scene file (default: the built-in scenes/latch_box.toml).
    #[arg(long)]
    scene: Option<PathBuf>,
    /// Apply a shift preset from the scene's [shifts] table (e.g. low_friction, stiff_latch).
    #[arg(long)]
    shift: Option<String>,
    /// Make the expert fail on purpose: none, over-squeeze (close fully), lateral-offset (place beside the
    /// holder), shallow-press (stop short of the detent), open-mid-air, grasp-offset (grasp beside the
    /// object), press-down (push past the planned height).
    #[arg(long, default_value = "none")]
    perturb: String,
    /// Size of the perturbation: m for lateral-offset (0.006), grasp-offset (0.02) and press-down (0.03);
    /// fraction of the lock angle for shallow-press (0.7). Negative press-down releases higher.
    #[arg(long, allow_negative_numbers = true)]
    perturb_amount: Option<f64>,
    /// Write one JSON line per control step to this file (state, action, stage, objects, 12-D wrench).
    #[arg(long)]
    trace: Option<PathBuf>,
    /// Also write the 2 × 48 × 3 taxel forces into each trace line.
    #[arg(long, requires = "trace")]
    trace_taxels: bool,
    /// Save a rerun recording (scene, taxels, wrenches, stages, outcomes) to this .rrd file.
    #[arg(long)]
    rrd: Option<PathBuf>,
    /// Stream the recording to a rerun viewer (spawned if none is running; needs `rerun` on PATH).
    #[arg(long, conflicts_with = "rrd")]
    viewer: bool,
    /// Run directory (default: a fresh runs/<task>-<policy>-seed<S>-N).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Where the episodes run: the simulator, or the Piper.
    #[arg(long, value_enum, default_value = "sim")]
    backend: BackendArg,
    #[command(flatten)]
    piper: PiperArgs,
    /// Cap each episode at this many seconds (default: the task's time limit).
    #[arg(long)]
    max_episode_s: Option<f64>,
}

fn task(t: TaskArg) -> Task {
    match t {
        TaskArg::Cup => Task::Cup,
        TaskArg::Latch => Task::Latch,
        TaskArg::Egg => Task::Egg,
        TaskArg::Full => Task::Full,
    }
}

fn load_scene(path: Option<PathBuf>, shift: Option<&str>) -> Result<(PathBuf, SceneConfig)> {
    let path = path.unwrap_or_else(default_scene_path);
    let scene = SceneConfig::load(&path, shift)?;
    Ok((path, scene))
}

fn cmd_run(a: RunArgs) -> Result<()> {
    if let Some(m) = a.max_episode_s
        && !(m.is_finite() && m > 0.0)
    {
        anyhow::bail!("--max-episode-s {m} must be a positive number of seconds");
    }
    if a.backend == BackendArg::Piper {
        return cmd_run_piper(a);
    }
    a.piper.refuse_on_sim()?;
    if a.checkpoint.is_some() && a.policy != Some(PolicyArg::Reference) {
        anyhow::bail!("--checkpoint is the learned reference's model: add --policy reference");
    }
    if a.steps_per_query == 0 {
        anyhow::bail!("--steps-per-query must be at least 1");
    }
    if !(a.flow_noise_scale.is_finite() && a.flow_noise_scale >= 0.0) {
        anyhow::bail!(
            "--flow-noise-scale {} must be a finite number ≥ 0",
            a.flow_noise_scale
        );
    }
    let (scene_file, scene) = load_scene(a.scene, a.shift.as_deref())?;
    let expert = ExpertConfig {
        perturbation: run::perturbation(&a.perturb, a.perturb_amount)?,
        ..Default::default()
    };
    let task = task(a.task);
    let config = run::RunConfig {
        task,
        policy: match (a.policy, &a.checkpoint) {
            (Some(PolicyArg::Reference), Some(_)) => run::PolicyKind::Learned,
            (None | Some(PolicyArg::Expert), _) => run::PolicyKind::Expert,
            (Some(PolicyArg::Reference), None) => run::PolicyKind::Reference,
        },
        checkpoint: a.checkpoint.clone(),
        learned: run::LearnedExecution {
            steps_per_query: a.steps_per_query,
            flow_noise_scale: a.flow_noise_scale,
        },
        episodes: a.episodes,
        seed: a.seed,
        scene_file,
        shift: a.shift,
        scene,
        expert,
    };
    let recording = match (a.rrd, a.viewer) {
        (Some(path), _) => Some(viz::Sink::File(path)),
        (None, true) => Some(viz::Sink::Viewer),
        (None, false) => None,
    };
    if let Some(viz::Sink::File(path)) = &recording {
        // Refuse an unwritable path before any episode runs.
        viz::check_writable(path)?;
    }
    let stem = format!(
        "{}-{}-seed{}",
        task.name(),
        config.policy.name(),
        config.seed
    );
    let dir = RunDir::create(a.out.as_deref(), &stem)?;
    println!("run directory: {}", dir.path().display());
    let trace = a.trace.map(|path| run::TraceSpec {
        path,
        detail: if a.trace_taxels {
            run::TraceDetail::Taxels
        } else {
            run::TraceDetail::Wrench
        },
    });
    let results = run::run(&config, &dir, trace.as_ref(), recording.as_ref())?;
    print!("{}", run::summary_text(&results));
    Ok(())
}

fn cmd_run_piper(a: RunArgs) -> Result<()> {
    if a.checkpoint.is_some() {
        anyhow::bail!(
            "--checkpoint runs the learned reference, whose prefix reads the objects' poses from the simulator; on the rig the scripted reference runs"
        );
    }
    if a.rrd.is_some() || a.viewer {
        anyhow::bail!("--rrd/--viewer record the simulated scene; they need --backend sim");
    }
    if a.shift.is_some() {
        anyhow::bail!("--shift changes the simulated world; the rig is what it is (--backend sim)");
    }
    if a.policy == Some(PolicyArg::Expert) {
        anyhow::bail!(
            "--policy expert plans from the simulator's true state; on the rig the scripted reference \
             runs (--policy reference, the default there)"
        );
    }
    let (scene_file, scene) = load_scene(a.scene, a.shift.as_deref())?;
    let task = task(a.task);
    let setup = a.piper.setup()?;
    let config = rig::RigRunConfig {
        task,
        policy: run::PolicyKind::Reference.name().into(),
        episodes: a.episodes,
        time_limit_s: a
            .max_episode_s
            .unwrap_or(f64::INFINITY)
            .min(task.time_limit_s(&scene)),
        scene_file,
        expert: ExpertConfig {
            perturbation: run::perturbation(&a.perturb, a.perturb_amount)?,
            ..Default::default()
        },
        scene,
        rig: setup,
    };
    let backend = a.piper.backend_name();
    let dir = RunDir::create(a.out.as_deref(), &format!("{}-{backend}", task.name()))?;
    println!("run directory: {}", dir.path().display());
    let r = rig::run(&config, &dir, a.trace.as_deref())?;
    let t = r.loop_timing;
    println!(
        "{} episode(s) on {}; 200 Hz loop: lateness p50 {:.3} ms, p99 {:.3} ms, period jitter p99 {:.3} ms, {} overruns; {} frames sent, {} received",
        r.episodes,
        r.backend,
        t.lateness_p50_s * 1e3,
        t.lateness_p99_s * 1e3,
        t.period_jitter_p99_s * 1e3,
        t.overruns,
        r.frames_sent,
        r.frames_received
    );
    Ok(())
}

fn load_piper_config(path: &std::path::Path) -> Result<torl_hw::piper::driver::PiperConfig> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the driver settings {}", path.display()))?;
    let config: torl_hw::piper::driver::PiperConfig = toml::from_str(&text)
        .with_context(|| format!("{}: not valid driver settings", path.display()))?;
    config
        .validate()
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(config)
}

fn cmd_piper_check(link: LinkArgs, json: bool) -> Result<()> {
    let scene = SceneConfig::load_default()?;
    let setup = rig::RigSetup {
        link: link.link(),
        can_log: link.can_log.clone(),
        tactile_udp: None,
        leader_can: None,
        driver: Default::default(),
    };
    let r = rig::check(&setup, &scene)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        println!(
            "firmware {}\nstatus {} (control mode {})\nlimit errors on joints {:?}, comms errors on joints {:?}\nenabled J1..J6 {:?}\nq {:.4?} rad, gripper {:.4} m ({} frames)",
            r.firmware,
            r.arm_status,
            r.ctrl_mode,
            r.limit_errors,
            r.comm_errors,
            r.enabled,
            r.q_rad,
            r.gripper_m,
            r.frames
        );
    }
    Ok(())
}

fn cmd_bench_learner(
    batch: usize,
    updates: usize,
    warmup: usize,
    no_ic: bool,
    json: bool,
) -> Result<()> {
    if batch == 0 || updates == 0 {
        anyhow::bail!("--batch and --updates must be at least 1");
    }
    let config = torl_rl::refiner::RefinerConfig {
        ic: if no_ic {
            torl_rl::refiner::IcMode::Off
        } else {
            torl_rl::refiner::IcMode::On
        },
        ..Default::default()
    };
    let b = torl_rl::learner_bench::bench_learner(&config, batch, updates, warmup, 1)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&b)?);
    } else {
        println!(
            "{:.1} updates/s wall ({} per CPU-second), batch {}, context {}, action {}, hidden {}, {}/{} layers, {} critics, {}{}, RAYON_NUM_THREADS={}",
            b.updates_per_s,
            b.cpu_updates_per_s
                .map_or("n/a".to_owned(), |c| format!("{c:.1}")),
            b.batch,
            b.context_dim,
            b.action_dim,
            b.hidden,
            b.actor_layers,
            b.critic_layers,
            b.critics,
            b.backend,
            if b.avx512f {
                " (AVX-512 gemm)"
            } else {
                " (AVX2 gemm)"
            },
            b.rayon_threads.as_deref().unwrap_or("unset")
        );
    }
    Ok(())
}

fn cmd_bench_piper(seconds: f64, json: bool) -> Result<()> {
    let b = piper_bench::bench_piper(seconds)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&b)?);
    } else {
        print!("{}", piper_bench::bench_text(&b));
    }
    Ok(())
}

fn cmd_bench_sim(episodes: u64, seed: u64, scene: Option<PathBuf>, json: bool) -> Result<()> {
    let (_, scene) = load_scene(scene, None)?;
    let b = bench::bench_sim(&scene, episodes, seed)?;
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&b).context("cannot serialise")?
        );
    } else {
        println!(
            "{} steps in {:.2} s wall: {:.0} steps/s, {:.1}x real time\n  physics {:.0}% (collision detection {:.0}%, solver {:.0}%, islands {:.0}%), monitors {:.0}%, tactile {:.1}%, expert+IK+labels {:.0}%",
            b.steps,
            b.wall_time_s,
            b.steps_per_s,
            b.real_time_factor,
            100.0 * b.physics_share,
            100.0 * b.collision_detection_share,
            100.0 * b.solver_share,
            100.0 * b.islands_share,
            100.0 * b.monitors_share,
            100.0 * b.tactile_share,
            100.0 * b.other_share
        );
    }
    Ok(())
}

fn cmd_adapt(a: AdaptArgs) -> Result<()> {
    if a.backend == BackendArg::Piper {
        return cmd_adapt_piper(a);
    }
    a.piper.refuse_on_sim()?;
    if a.max_episode_s.is_some() {
        anyhow::bail!("--max-episode-s needs --backend piper");
    }
    if a.router == adapt::config::Router::Belief {
        anyhow::bail!(
            "--router belief routes on the scripted reference's belief, the rig's view; in sim use the oracle or the learned router"
        );
    }
    let cfg = a
        .settings
        .adapt_config(a.variant, a.seed, a.router, a.stage_model)?;
    let start = Start::from_resume_flag(a.resume);
    let stem = format!("adapt-latch-{}", cfg.variant.name());
    let dir = RunDir::start(a.out.as_deref(), &stem, start, Finished::Refuse)?;
    let sink = a.rrd.map(viz::Sink::File);
    let r = adapt::adapt(&cfg, &dir, start, sink.as_ref())?;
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
    if r.routing.router == adapt::config::Router::Learned {
        println!(
            "learned router: {} of {} online route decisions differ from the true stage's",
            r.routing.mismatches, r.routing.queries
        );
    }
    println!("run directory: {}", dir.path().display());
    Ok(())
}

fn cmd_adapt_piper(a: AdaptArgs) -> Result<()> {
    if a.rrd.is_some() {
        anyhow::bail!("--rrd records the simulated scene; it needs --backend sim");
    }
    if let Some(m) = a.max_episode_s
        && !(m.is_finite() && m > 0.0)
    {
        anyhow::bail!("--max-episode-s {m} must be a positive number of seconds");
    }
    let cfg = a
        .settings
        .adapt_config(a.variant, a.seed, a.router, a.stage_model)?;
    if cfg.router == adapt::config::Router::Oracle {
        anyhow::bail!(
            "the rig has no ground-truth stage to route on: use `--router learned --stage-model DIR` or `--router belief`"
        );
    }
    let start = Start::from_resume_flag(a.resume);
    let (_, scene) = load_scene(Some(cfg.scene.clone()), None)?;
    let setup = adapt::rig::RigAdaptSetup {
        rig: a.piper.setup()?,
        time_limit_s: adapt::rig::time_limit_s(&scene, a.max_episode_s),
    };
    let stem = format!(
        "adapt-latch-{}-{}",
        cfg.variant.name(),
        a.piper.backend_name()
    );
    let dir = RunDir::start(a.out.as_deref(), &stem, start, Finished::Refuse)?;
    println!("run directory: {}", dir.path().display());
    let console = Box::new(std::io::BufReader::new(std::io::stdin()));
    let r = adapt::rig::rig_adapt(&cfg, &setup, &dir, start, console)?;
    println!(
        "{} on {}: final success {}/{} (operator-judged) after {} online episodes ({:.1} min), {} learner steps; slowest chunk boundary {:.2} ms",
        r.variant,
        r.backend,
        r.evaluation
            .iter()
            .filter(|v| **v == adapt::rig::Verdict::Success)
            .count(),
        r.trials,
        r.online_episodes,
        r.online_min,
        r.learner_steps,
        r.slowest_boundary_ms
    );
    Ok(())
}

/// Settings from a TOML file (unknown fields refused by the type), or the defaults without one;
/// errors name the file.
fn settings_or_default<T: Default + serde::de::DeserializeOwned>(
    path: Option<&std::path::Path>,
    what: &str,
) -> Result<T> {
    let Some(p) = path else {
        return Ok(T::default());
    };
    let text =
        std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?;
    toml::from_str(&text).with_context(|| format!("{}: bad {what} settings", p.display()))
}

fn cmd_collect(a: CollectArgs) -> Result<()> {
    if a.episodes == 0 {
        anyhow::bail!("--episodes must be at least 1");
    }
    let coverage: torl_sim::coverage::CoverageConfig =
        settings_or_default(a.coverage.as_deref(), "coverage")?;
    let cfg = collect::CollectConfig {
        seed: a.seed,
        episodes: a.episodes,
        scene: a.scene.unwrap_or_else(default_scene_path),
        task: task(a.task),
        expert: ExpertConfig::default(),
        coverage,
    };
    let start = Start::from_resume_flag(a.resume);
    // A complete dataset resumes to itself; `collect` refuses other settings.
    let dir = RunDir::start(a.out.as_deref(), "collect", start, Finished::Continue)?;
    let s = collect::collect(&cfg, &dir, start)?;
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

fn cmd_train_stage(a: TrainStageArgs) -> Result<()> {
    let estimator: torl_policy::stage::StageEstimatorConfig =
        settings_or_default(a.config.as_deref(), "estimator")?;
    let cfg = train_stage::TrainStageConfig {
        datasets: a.dataset,
        estimator,
        gate: torl_rl::routing::GateConfig::default(),
        chunk_len: 10,
    };
    let dir = RunDir::create(a.out.as_deref(), "stage")?;
    let r = train_stage::train_stage(&cfg, &dir)?;
    println!(
        "held-out accuracy {:.1}% over {} steps of {} episodes ({:.0}% of the mismatches within {} steps of a stage change); route switches per episode: truth {:.1}, raw {:.1}, gated {:.1}; trained in {:.0} s",
        100.0 * r.heldout_accuracy,
        r.heldout_steps,
        r.heldout_episodes,
        100.0 * r.mismatches_near_boundary,
        cfg.estimator.boundary_window_steps,
        r.route_switches_per_episode.truth,
        r.route_switches_per_episode.raw,
        r.route_switches_per_episode.gated,
        r.train_wall_s
    );
    println!("run directory: {}", dir.path().display());
    Ok(())
}

fn cmd_train_ref(a: TrainRefArgs) -> Result<()> {
    use torl_policy::wrench_ref::config::WrenchRefConfig;
    let mut reference = WrenchRefConfig {
        seed: a.seed,
        ..WrenchRefConfig::for_variant(a.variant)
    };
    if let Some(p) = &a.config {
        let text =
            std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?;
        let over: toml::Table =
            toml::from_str(&text).with_context(|| format!("{}: not valid TOML", p.display()))?;
        let mut base = toml::Table::try_from(&reference)?;
        torl_sim::scene::merge_toml(&mut base, &over, "")
            .map_err(|f| anyhow::anyhow!("{}: unknown setting `{f}`", p.display()))?;
        reference = toml::Value::Table(base)
            .try_into()
            .with_context(|| format!("{}: bad reference settings", p.display()))?;
    }
    if let Some(e) = a.epochs {
        reference.epochs = e;
    }
    reference
        .validate()
        .map_err(|e| anyhow::anyhow!("reference settings: {e}"))?;
    a.device.device().context("--device")?;
    let cfg = torl_experiments::train_ref::TrainRefConfig {
        datasets: a.dataset,
        reference,
        query_every_steps: 10,
        latency_queries: 50,
        device: a.device,
    };
    let start = Start::from_resume_flag(a.resume);
    // Resuming a finished run trains on to a longer schedule.
    let dir = RunDir::start(
        a.out.as_deref(),
        &format!("ref-{}", cfg.reference.variant.name()),
        start,
        Finished::Continue,
    )?;
    let r = torl_experiments::train_ref::train_ref(&cfg, &dir, start)?;
    if let Some(e) = &r.final_epoch {
        println!(
            "{} ({} parameters): {} epochs in {:.0} s; final loss train {:.4}, held out {:.4} (action {:.4}, wrench {:.4}); bypass gate {}",
            r.variant,
            r.parameters,
            e.epoch + 1,
            r.train_wall_s,
            e.train_loss,
            e.heldout_loss,
            e.heldout_action_loss,
            e.heldout_wrench_loss,
            e.alpha.map_or("-".into(), |a| format!("{a:.4}"))
        );
    }
    println!(
        "query latency p50 {:.2} ms, p95 {:.2} ms ({} flow steps)",
        r.latency.p50_ms, r.latency.p95_ms, r.latency.flow_steps
    );
    println!(
        "open-loop actions on {} held-out queries: translation error {:.2} mm per step (no motion: {:.2} mm), rotation {:.1} mrad (none: {:.1} mrad), gripper {:.2} mm, largest step {:.1} mm",
        r.actions.queries,
        r.actions.translation_mae_mm,
        r.actions.zero_motion_mae_mm,
        r.actions.rotation_mae_mrad,
        r.actions.zero_rotation_mae_mrad,
        r.actions.gripper_mae_mm,
        r.actions.largest_step_mm
    );
    if let Some(w) = &r.future_wrench {
        println!(
            "future wrench on {} held-out queries: |w| MAE {:.3} N (holding the current wrench: {:.3} N), correlation {:.3}",
            w.queries, w.mae_n, w.hold_mae_n, w.correlation
        );
    }
    println!("run directory: {}", dir.path().display());
    Ok(())
}

fn cmd_ablate_ref(a: AblateRefArgs) -> Result<()> {
    if a.variants.is_empty() || a.tasks.is_empty() || a.seeds == 0 || a.trials == 0 {
        anyhow::bail!("--variants, --tasks, --seeds and --trials must each name at least one");
    }
    if let Some((v, _)) = a.seeds_of.iter().find(|(v, _)| !a.variants.contains(v)) {
        anyhow::bail!("--seeds-of names {}, which --variants leaves out", v.name());
    }
    if a.steps_per_query == 0 {
        anyhow::bail!("--steps-per-query must be at least 1");
    }
    if a.tasks.iter().any(|t| matches!(t, TaskArg::Full)) {
        anyhow::bail!("--tasks takes cup, latch and egg (the table's columns)");
    }
    torl_policy::dataset::Dataset::open_all(&a.dataset)?;
    let shift = (a.shift != "none").then_some(a.shift);
    if let Some(s) = &shift {
        SceneConfig::load(&default_scene_path(), Some(s))
            .with_context(|| format!("--shift {s}"))?;
    }
    let datasets = a
        .dataset
        .iter()
        .map(std::path::absolute)
        .collect::<std::io::Result<Vec<_>>>()?;
    let mut train_args = Vec::new();
    if let Some(e) = a.epochs {
        train_args.extend(["--epochs".to_string(), e.to_string()]);
    }
    if let Some(c) = &a.config {
        train_args.extend([
            "--config".to_string(),
            std::path::absolute(c)?.display().to_string(),
        ]);
    }
    let cfg = torl_experiments::ablate_ref::AblateRefConfig {
        datasets,
        variants: a.variants,
        seeds: a.seeds,
        seeds_of: a.seeds_of,
        steps_per_query: a.steps_per_query,
        flow_noise_scale: a.flow_noise_scale,
        tasks: a.tasks.into_iter().map(task).collect(),
        trials: a.trials,
        eval_seed: a.eval_seed,
        shift,
        jobs: a
            .jobs
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())),
        train_args,
    };
    let dir = RunDir::create(a.out.as_deref(), "ablate-ref")?;
    println!("output: {}", dir.path().display());
    let agg = torl_experiments::ablate_ref::ablate_ref(&cfg, &dir)?;
    print!(
        "{}",
        torl_experiments::ablate_ref::markdown(&agg, cfg.shift.as_deref())
    );
    Ok(())
}

fn cmd_ablate(a: AblateArgs) -> Result<()> {
    if a.variants.is_empty() {
        anyhow::bail!("--variants is empty");
    }
    if a.seeds == 0 {
        anyhow::bail!("--seeds must be at least 1");
    }
    // Check the settings once here rather than in every child.
    a.settings
        .adapt_config(a.variants[0], 1, adapt::config::Router::Oracle, None)?;
    let args = a.settings.adapt_args()?;
    let cfg = ablate::AblateConfig {
        variants: a.variants,
        seeds: a.seeds,
        jobs: a.jobs.unwrap_or_else(|| {
            std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
        }),
        adapt_args: args,
    };
    let dir = RunDir::create(a.out.as_deref(), "ablate-latch")?;
    let agg = ablate::ablate(&cfg, &dir)?;
    print!("{}", ablate::markdown(&agg));
    println!("run directory: {}", dir.path().display());
    Ok(())
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run(a) => cmd_run(*a),
        Command::Adapt(a) => cmd_adapt(*a),
        Command::Collect(a) => cmd_collect(*a),
        Command::TrainStage(a) => cmd_train_stage(*a),
        Command::TrainRef(a) => cmd_train_ref(*a),
        Command::AblateRef(a) => cmd_ablate_ref(*a),
        Command::Ablate(a) => cmd_ablate(*a),
        Command::Bench {
            what:
                BenchWhat::Sim {
                    episodes,
                    seed,
                    scene,
                    json,
                },
        } => cmd_bench_sim(episodes, seed, scene, json),
        Command::Piper {
            what: PiperWhat::Check { link, json },
        } => cmd_piper_check(link, json),
        Command::Bench {
            what: BenchWhat::Piper { seconds, json },
        } => cmd_bench_piper(seconds, json),
        Command::Bench {
            what:
                BenchWhat::Learner {
                    batch,
                    updates,
                    warmup,
                    no_ic,
                    json,
                },
        } => cmd_bench_learner(batch, updates, warmup, no_ic, json),
    };
    if let Err(e) = result {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
