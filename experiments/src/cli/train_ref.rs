//! `torl train-ref`: the learned wrench-aware reference trained on collected demonstrations
//! (or one of its ablations / baselines), resumable; then its held-out measurements.

use super::read_toml_table;
use super::values::choice;
use anyhow::{Context, Result};
use std::path::PathBuf;
use torl_experiments::rundir::{Finished, RunDir, Start};
use torl_experiments::train_ref::{self, reference_config};
use torl_policy::backend::Backend;
use torl_policy::wrench_ref::config::RefVariant;

/// `torl train-ref` options.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The dataset directory (from `torl collect`); repeat it to train on several at once (e.g.
    /// full-task demos and per-subtask ones), merged with their held-out fractions kept.
    #[arg(long, required = true)]
    dataset: Vec<PathBuf>,
    /// The model: full (the method), the ablations no-wht, no-fwp, no-moe, no-bypass, or the
    /// offline baselines pi05 (no wrench), ta-vla (wrench history as prefix tokens), force-vla
    /// (wrench through the MoE, no late fusion or bypass).
    #[arg(long, value_parser = choice::<RefVariant>(), default_value = "full")]
    variant: RefVariant,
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
    #[arg(long, value_parser = choice::<Backend>(), default_value = "cpu")]
    device: Backend,
}

/// Runs `torl train-ref`.
pub fn run(a: Args) -> Result<()> {
    let overrides = match &a.config {
        Some(p) => read_toml_table(p)?,
        None => toml::Table::new(),
    };
    let reference =
        reference_config(a.variant, a.seed, &overrides, a.epochs).with_context(|| {
            a.config
                .as_ref()
                .map_or("the model settings".into(), |p| p.display().to_string())
        })?;
    a.device.device().context("--device")?;
    let cfg = train_ref::TrainRefConfig {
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
    let r = train_ref::train_ref(&cfg, &dir, start)?;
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
    println!(
        "where the first {} steps end: {:.2} mm from the demonstration's endpoint (p90 {:.2} mm; no motion: {:.2} mm)",
        r.actions.executed_steps,
        r.actions.endpoint_mae_mm,
        r.actions.endpoint_p90_mm,
        r.actions.zero_motion_endpoint_mae_mm
    );
    for (stage, e) in &r.actions.endpoint_by_stage {
        println!(
            "  {stage:<22} {:>5} queries  endpoint {:.2} mm (p90 {:.2} mm)",
            e.queries, e.mae_mm, e.p90_mm
        );
    }
    if let Some(w) = &r.future_wrench {
        println!(
            "future wrench on {} held-out queries: |w| MAE {:.3} N (holding the current wrench: {:.3} N), correlation {:.3}",
            w.queries, w.mae_n, w.hold_mae_n, w.correlation
        );
    }
    println!("run directory: {}", dir.path().display());
    Ok(())
}
