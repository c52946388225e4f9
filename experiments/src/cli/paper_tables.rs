//! `torl paper-tables`: the grid of adaptations and evaluations behind Table 1 and Table 2
//! (right), resolved here (each adaptation by the same defaults `torl adapt --stage W` uses) and
//! run by the library.

use super::executor::{GridArgs, finish};
use super::values::choice;
use anyhow::{Context, Result};
use std::path::PathBuf;
use torl_experiments::adapt::config::{AdaptConfig, Variant, Window};
use torl_experiments::paper_tables::{self, TablesConfig};
use torl_sim::operator::{OperatorConfig, OperatorProfile};
use torl_sim::scene::find_scene;

/// `torl paper-tables` options.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Comma-separated variants: Table 1 needs ref-only, rlt and full; Table 2 (right) no-wrench,
    /// no-ic and full.
    #[arg(
        long,
        value_parser = choice::<Variant>(),
        value_delimiter = ',',
        default_value = "ref-only,rlt,full,no-ic,no-wrench"
    )]
    variants: Vec<Variant>,
    /// Seeds per variant (1..=N): each seed adapts every window anew and evaluates on its own
    /// starts. A directory made with fewer seeds is continued with more (its done cells kept).
    #[arg(long, default_value_t = 3)]
    seeds: u64,
    /// Autonomous trials per evaluation cell.
    #[arg(long, default_value_t = 30)]
    trials: u64,
    /// The learned reference (`model/` of a `torl train-ref` run) every variant refines (the paper's
    /// setting); without it, the scripted reference.
    #[arg(long)]
    reference_model: Option<PathBuf>,
    /// How the simulated operator rescues in every adaptation (docs/design.md §6.4.1).
    #[arg(long, value_parser = choice::<OperatorProfile>(), default_value = "restart")]
    operator: OperatorProfile,
    /// TOML overriding settings of every adaptation (e.g. `eval_trials = 10`); `stage`, `variant`
    /// and `seed` are the grid's.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Scene file (default: latch_box.toml as `torl --help` says, else the built-in one).
    #[arg(long)]
    scene: Option<PathBuf>,
    #[command(flatten)]
    grid: GridArgs,
}

/// Runs `torl paper-tables`.
pub fn run(a: Args) -> Result<()> {
    if a.variants.is_empty() {
        anyhow::bail!("--variants is empty");
    }
    if a.seeds == 0 || a.trials == 0 {
        anyhow::bail!("--seeds and --trials must be at least 1");
    }
    let scene = a.scene.clone().map_or_else(find_scene, Ok)?;
    let scene = if torl_hw::assets::builtin_text(&scene).is_none() {
        std::path::absolute(&scene)?
    } else {
        scene
    };
    let overrides = match &a.config {
        Some(p) => Some(
            std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?,
        ),
        None => None,
    };
    let reference_model = a
        .reference_model
        .as_ref()
        .map(std::path::absolute)
        .transpose()?;
    let z_dim = match &reference_model {
        Some(dir) => Some(
            torl_policy::wrench_ref::load_config(dir)
                .with_context(|| format!("cannot read the learned reference in {}", dir.display()))?
                .d_model,
        ),
        None => None,
    };
    let settings = |window: Window, variant: Variant, seed: u64| -> Result<AdaptConfig> {
        let mut c = AdaptConfig::for_window(window, variant, scene.clone());
        c.seed = seed;
        c.eval_trials = a.trials;
        c.operator = OperatorConfig::for_profile(a.operator);
        if let Some(text) = &overrides {
            c = c
                .with_overrides(text)
                .map_err(|e| anyhow::anyhow!("--config: {e}"))?;
            if (c.stage, c.variant, c.seed) != (window, variant, seed) {
                anyhow::bail!(
                    "--config may not set `stage`, `variant` or `seed`: the grid sets them"
                );
            }
        }
        c.reference_model = reference_model.clone();
        if let Some(z) = z_dim {
            c.layout.z_dim = z;
        }
        c.resolve()
            .map_err(|e| anyhow::anyhow!("invalid adapt setting: {e}"))
    };
    settings(Window::Latch, a.variants[0], 1)?;
    let cfg = TablesConfig {
        variants: a.variants.clone(),
        seeds: a.seeds,
        trials: a.trials,
        reference_model: reference_model.clone(),
    };
    let (dir, exec) = a.grid.start("paper-tables")?;
    let run = paper_tables::tables(&cfg, &dir, exec.as_ref(), &settings)?;
    finish(&dir, run, |t| {
        format!("{}\n{}", paper_tables::table1(t), paper_tables::table2(t))
    })
}
