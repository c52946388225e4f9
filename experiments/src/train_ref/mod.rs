//! `torl train-ref`: trains the learned wrench-aware reference ([`torl_policy::wrench_ref`]) on a
//! `torl collect` dataset, then measures it on the held-out episodes: the flow losses, the
//! inference latency of one query on this machine, the open-loop error of its first K actions
//! against the demonstration's (per step, against no motion, and where the chunk ends, per
//! stage), and how well it predicts the wrench of the
//! next H steps (against holding the current wrench, the trivial predictor).
//!
//! The run directory holds `config.json` (first), `checkpoint/` (after every epoch, atomic;
//! `--resume` continues from it, and may lengthen `epochs`), `model/` (the trained reference),
//! `training_curve.json` and `curve.png` (losses per epoch), `reference_wrench.json` and its
//! figures (`wrench`: measured vs predicted wrench norm on a held-out episode and the error over
//! the horizon; `wrench_segments`: one latch, cup and egg contact segment; `wrench_latch_left`:
//! the 6-D left-fingertip wrench on the latch segment; see [`crate::figures`]) and
//! `results.json`.

mod actions;

use crate::figures::wrench::{REFERENCE_WRENCH, ReferenceWrench, WrenchSegment};
use crate::figures::{CurvePanel, TRAINING_CURVE, TrainingCurve};
use crate::rundir::RunDir;
use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::Instant;
use torl_policy::backend::Backend;
use torl_policy::dataset::{Dataset, ROW_WIDTH, column};
use torl_policy::start::Start;
use torl_policy::wrench_ref::WrenchRef;
use torl_policy::wrench_ref::config::{RefVariant, WrenchRefConfig};
use torl_policy::wrench_ref::data::{instructions, prefix_of};
use torl_policy::wrench_ref::net::PREFIX_DIM;
use torl_policy::wrench_ref::train::{EpochStats, TrainReport, train};
use torl_rl::Device;
use torl_sim::robot::CONTROL_PERIOD_S;
use torl_sim::scene::merge_toml;

/// Everything `train-ref` depends on (`config.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainRefConfig {
    /// The dataset directories (one or more `torl collect` runs, merged by
    /// [`Dataset::open_all`]).
    pub datasets: Vec<PathBuf>,
    /// The model and its training.
    pub reference: WrenchRefConfig,
    /// Control steps between the held-out queries the wrench prediction is measured at. Default
    /// 10 (the executed horizon K).
    pub query_every_steps: usize,
    /// Queries timed for the latency figure. Default 50.
    pub latency_queries: usize,
    /// Where training runs. Default `cpu`; the measurements after it (latency, held-out queries)
    /// run on the CPU, one query at a time, as the loop queries the model.
    #[serde(default)]
    pub device: Backend,
}

/// Latency of one query (prefix, flow integration), ms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Latency {
    /// Median.
    pub p50_ms: f64,
    /// 95th percentile.
    pub p95_ms: f64,
    /// Queries timed.
    pub queries: usize,
    /// Euler steps per query.
    pub flow_steps: usize,
}

/// Future-wrench prediction on the held-out episodes: the norm of the 12-D wrench, predicted at a
/// query for each of the next H steps, against the measured one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WrenchQuality {
    /// Queries.
    pub queries: usize,
    /// Mean absolute error of the norm over all horizon steps, N.
    pub mae_n: f64,
    /// The same for holding the current wrench, N.
    pub hold_mae_n: f64,
    /// Mean absolute error at horizon steps 1, 10, 25 and 50 (where the horizon reaches), N.
    pub mae_at_steps_n: Vec<(usize, f64)>,
    /// Correlation of predicted and measured norms over all horizon steps.
    pub correlation: f64,
}

/// `results.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainRefResults {
    /// The variant.
    pub variant: String,
    /// Network parameters.
    pub parameters: usize,
    /// Training episodes and queries per epoch.
    pub train_episodes: usize,
    /// Training queries per epoch.
    pub train_queries: usize,
    /// Held-out episodes.
    pub heldout_episodes: usize,
    /// The last epoch's figures.
    pub final_epoch: Option<EpochStats>,
    /// Training wall time of all epochs (including those of a run this one resumed), s.
    pub train_wall_s: f64,
    /// One query on this machine.
    pub latency: Latency,
    /// Future-wrench prediction (None for a variant without it).
    pub future_wrench: Option<WrenchQuality>,
    /// Open-loop action error on the held-out queries.
    pub actions: ActionQuality,
}

pub use actions::{ActionQuality, StageEndpoint};

/// The model settings of one training run: `variant`'s defaults with `seed`, then the fields of
/// `overrides` (any subset of [`WrenchRefConfig`]; nested tables for nested settings; an unknown
/// field is an error naming it), then `epochs` when given; checked. What `torl train-ref` trains
/// and what `torl ablate-ref` writes for each of its runs.
pub fn reference_config(
    variant: RefVariant,
    seed: u64,
    overrides: &toml::Table,
    epochs: Option<usize>,
) -> Result<WrenchRefConfig> {
    let mut reference = WrenchRefConfig {
        seed,
        ..WrenchRefConfig::for_variant(variant)
    };
    if !overrides.is_empty() {
        let mut base = toml::Table::try_from(&reference).context("cannot tabulate the settings")?;
        merge_toml(&mut base, overrides, "")
            .map_err(|f| anyhow::anyhow!("unknown setting `{f}`"))?;
        reference = toml::Value::Table(base)
            .try_into()
            .context("bad reference settings")?;
    }
    if let Some(e) = epochs {
        reference.epochs = e;
    }
    reference
        .validate()
        .map_err(|e| anyhow::anyhow!("reference settings: {e}"))?;
    Ok(reference)
}

/// Trains and measures `cfg` in `dir`.
pub fn train_ref(cfg: &TrainRefConfig, dir: &RunDir, start: Start) -> Result<TrainRefResults> {
    let data = crate::lerobot::import::open_any(&cfg.datasets)?;
    // A resumed run may have lengthened `epochs`; the checkpoint keeps the rest.
    dir.write_json("config.json", cfg)?;
    let bar = ProgressBar::new(cfg.reference.epochs as u64);
    if let Ok(style) =
        ProgressStyle::with_template("{bar:30} epoch {pos}/{len}  {msg}  {elapsed} (eta {eta})")
    {
        bar.set_style(style);
    }
    let device = cfg.device.device()?;
    let (model, report) = train(
        &data,
        &cfg.reference,
        dir.path(),
        start,
        &device,
        &mut |p| {
            bar.set_position(p.epoch as u64);
            bar.set_message(format!(
                "batch {}/{}  loss {:.4}",
                p.batch, p.batches, p.loss
            ));
        },
    )
    .context("training the reference")?;
    bar.finish_and_clear();
    model.save(&dir.path().join("model"))?;
    // Measured as the loop runs it: loaded back from disk, on the CPU.
    let mut model = WrenchRef::load(&dir.path().join("model"), None, &Device::flex())?;
    training_curve(dir, &report)?;
    let latency = latency(&mut model, &data, &report, cfg)?;
    let actions = actions::action_quality(&mut model, &data, &report, cfg)?;
    let future_wrench = if cfg.reference.switches.future_wrench {
        Some(wrench_quality(&mut model, &data, &report, cfg, dir)?)
    } else {
        None
    };
    let results = TrainRefResults {
        variant: cfg.reference.variant.name().into(),
        parameters: report.parameters,
        train_episodes: report.train_episodes,
        train_queries: report.train_queries,
        heldout_episodes: report.heldout_episodes.len(),
        final_epoch: report.epochs.last().cloned(),
        train_wall_s: report.epochs.iter().map(|e| e.wall_s).sum(),
        latency,
        future_wrench,
        actions,
    };
    dir.write_json("results.json", &results)?;
    crate::figures::draw_supported(dir.path())?;
    Ok(results)
}

pub(crate) fn rows(data: &Dataset, e: usize) -> &[f32] {
    &data.episodes[e]
}

fn wrench_row(rows: &[f32], t: usize) -> [f64; 12] {
    let c = column("wrench").unwrap_or(0..0);
    let r = &rows[t * ROW_WIDTH..(t + 1) * ROW_WIDTH];
    std::array::from_fn(|i| f64::from(r[c.start + i]))
}

/// The model's inputs at row `t` of episode `e`: prefix, current wrench, the J history samples
/// (oldest first).
pub(crate) fn inputs(data: &Dataset, e: usize, t: usize, c: &WrenchRefConfig) -> Inputs {
    let rows = rows(data, e);
    let history = c.history().of_recorded(t, |i| wrench_row(rows, i));
    let instruction = instructions(data, e)[t];
    (
        prefix_of(rows, t, instruction),
        wrench_row(rows, t),
        history,
    )
}

pub(crate) type Inputs = ([f32; PREFIX_DIM], [f64; 12], Vec<[f64; 12]>);

pub(crate) fn held_queries(
    data: &Dataset,
    report: &TrainReport,
    every: usize,
) -> Vec<(usize, usize)> {
    report
        .heldout_episodes
        .iter()
        .flat_map(|&e| {
            let n = rows(data, e).len() / ROW_WIDTH;
            (0..n.saturating_sub(1))
                .step_by(every.max(1))
                .map(move |t| (e, t))
        })
        .collect()
}

fn latency(
    model: &mut WrenchRef,
    data: &Dataset,
    report: &TrainReport,
    cfg: &TrainRefConfig,
) -> Result<Latency> {
    let q = held_queries(data, report, cfg.query_every_steps);
    let mut ms: Vec<f64> = Vec::new();
    for &(e, t) in q.iter().cycle().take(cfg.latency_queries.max(1)) {
        let (p, w, h) = inputs(data, e, t, &cfg.reference);
        let t0 = Instant::now();
        model.predict(&p, &w, &h)?;
        ms.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    ms.sort_by(f64::total_cmp);
    let at = |f: f64| ms[((ms.len() - 1) as f64 * f).round() as usize];
    Ok(Latency {
        p50_ms: at(0.5),
        p95_ms: at(0.95),
        queries: ms.len(),
        flow_steps: cfg.reference.flow_steps,
    })
}

fn norm(w: &[f64; 12]) -> f64 {
    w.iter().map(|v| v * v).sum::<f64>().sqrt()
}

/// The subtask and contact stage of each wrench segment the figures show, in the paper's order.
const SEGMENT_STAGES: [(&str, &str); 3] = [
    ("latch", "latch/flip"),
    ("cup", "cup/insert"),
    ("egg", "egg/grasp"),
];

fn stage_at<'d>(data: &'d Dataset, rows: &[f32], t: usize) -> Option<&'d str> {
    let c = column("stage")?;
    let i = rows[t * ROW_WIDTH + c.start];
    data.manifest.stages.get(i as usize).map(String::as_str)
}

fn left(w: &[f64; 12]) -> [f64; 6] {
    std::array::from_fn(|i| w[i])
}

fn wrench_quality(
    model: &mut WrenchRef,
    data: &Dataset,
    report: &TrainReport,
    cfg: &TrainRefConfig,
    dir: &RunDir,
) -> Result<WrenchQuality> {
    let h = cfg.reference.horizon;
    let (mut abs, mut hold) = (vec![(0.0, 0usize); h], 0.0);
    let (mut pred_all, mut meas_all) = (Vec::new(), Vec::new());
    let q = held_queries(data, report, cfg.query_every_steps);
    let first = report.heldout_episodes.first().copied();
    let mut predictions = Vec::new();
    let mut segments: Vec<WrenchSegment> = Vec::new();
    for &(e, t) in &q {
        let r = rows(data, e);
        let n = r.len() / ROW_WIDTH;
        let (p, w, hist) = inputs(data, e, t, &cfg.reference);
        let pred = model.predict(&p, &w, &hist)?;
        let mut line = Vec::new();
        for (k, pw) in pred.wrench.iter().enumerate() {
            let i = t + 1 + k;
            if i >= n {
                break;
            }
            let m = norm(&wrench_row(r, i));
            let pn = norm(pw);
            abs[k].0 += (pn - m).abs();
            abs[k].1 += 1;
            hold += (norm(&w) - m).abs();
            pred_all.push(pn);
            meas_all.push(m);
            line.push(pn);
        }
        let segment =
            stage_at(data, r, t).and_then(|s| SEGMENT_STAGES.iter().find(|(_, stage)| *stage == s));
        if let Some(&(subtask, stage)) = segment
            && t + h < n
            && pred.wrench.len() >= h
            && !segments.iter().any(|g| g.subtask == subtask)
        {
            let measured: Vec<[f64; 12]> = (1..=h).map(|k| wrench_row(r, t + k)).collect();
            segments.push(WrenchSegment {
                subtask: subtask.into(),
                stage: stage.into(),
                episode: e,
                query_step: t,
                predicted_norm_n: pred.wrench[..h].iter().map(norm).collect(),
                measured_norm_n: measured.iter().map(norm).collect(),
                predicted_left: pred.wrench[..h].iter().map(left).collect(),
                measured_left: measured.iter().map(left).collect(),
            });
        }
        if Some(e) == first {
            predictions.push((t, line));
        }
    }
    segments.sort_by_key(|s| SEGMENT_STAGES.iter().position(|(sub, _)| *sub == s.subtask));
    let measured_norm_n = first.map_or_else(Vec::new, |e| {
        let r = rows(data, e);
        (0..r.len() / ROW_WIDTH)
            .map(|t| norm(&wrench_row(r, t)))
            .collect()
    });
    let count: usize = abs.iter().map(|a| a.1).sum();
    let total: f64 = abs.iter().map(|a| a.0).sum();
    let mae_k: Vec<(usize, f64)> = abs
        .iter()
        .enumerate()
        .filter(|(_, a)| a.1 > 0)
        .map(|(k, a)| (k + 1, a.0 / a.1 as f64))
        .collect();
    let picks = [1, 10, 25, 50];
    let quality = WrenchQuality {
        queries: q.len(),
        mae_n: total / count.max(1) as f64,
        hold_mae_n: hold / count.max(1) as f64,
        mae_at_steps_n: mae_k
            .iter()
            .filter(|(k, _)| picks.contains(k))
            .copied()
            .collect(),
        correlation: correlation(&pred_all, &meas_all),
    };
    let figure_data = ReferenceWrench {
        dt_s: CONTROL_PERIOD_S,
        episode: first.unwrap_or(0),
        measured_norm_n,
        predictions,
        mae_by_step_n: mae_k,
        hold_mae_n: quality.hold_mae_n,
        segments,
    };
    dir.write_json(REFERENCE_WRENCH, &figure_data)?;
    Ok(quality)
}

fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len()).max(1) as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma).powi(2);
        sbb += (y - mb).powi(2);
    }
    if saa <= 0.0 || sbb <= 0.0 {
        0.0
    } else {
        sab / (saa * sbb).sqrt()
    }
}

/// The losses per epoch, as `training_curve.json`.
fn training_curve(dir: &RunDir, report: &TrainReport) -> Result<()> {
    let e = &report.epochs;
    let of = |f: fn(&EpochStats) -> f32| e.iter().map(|s| f64::from(f(s))).collect::<Vec<f64>>();
    let curve = TrainingCurve {
        panels: vec![
            CurvePanel {
                title: "flow-matching loss".into(),
                y_label: "loss (standardised units)".into(),
                y_range: None,
                series: vec![
                    ("train".into(), of(|s| s.train_loss)),
                    ("held out".into(), of(|s| s.heldout_loss)),
                ],
            },
            CurvePanel {
                title: "held-out loss: action vs wrench entries".into(),
                y_label: "loss (standardised units)".into(),
                y_range: None,
                series: vec![
                    ("action".into(), of(|s| s.heldout_action_loss)),
                    ("wrench".into(), of(|s| s.heldout_wrench_loss)),
                ],
            },
        ],
    };
    dir.write_json(TRAINING_CURVE, &curve)
}
