//! The aggregate of an ablation grid (`ablation.json`, `ablation.md`): per variant, final success
//! over seeds with a 95% t-interval, early-adaptation points, the A.4 diagnostics of the training
//! replay and the held-out over-credit table of the final trials (docs/design.md §6.4.2). Runs
//! that have not finished are listed as pending, so a grid run on a cluster can be reported
//! while it runs (`torl report`).

use super::{AblateConfig, Job};
use crate::adapt::config::Window;
use crate::adapt::{AdaptResults, CurvePoint};
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

/// Two-sided 95% Student-t quantile for `df` degrees of freedom.
pub fn t95(df: usize) -> f64 {
    const T: [f64; 10] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
    ];
    match df {
        0 => f64::NAN,
        1..=10 => T[df - 1],
        11..=30 => 2.1,
        _ => 1.96,
    }
}

/// Mean and 95% t-interval half-width of `v` (half-width NaN for one value).
pub fn mean_ci(v: &[f64]) -> (f64, f64) {
    let n = v.len();
    if n == 0 {
        return (f64::NAN, f64::NAN);
    }
    let m = v.iter().sum::<f64>() / n as f64;
    if n == 1 {
        return (m, f64::NAN);
    }
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1) as f64;
    (m, t95(n - 1) * (var / n as f64).sqrt())
}

/// One variant over its seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VariantRow {
    /// Variant name.
    pub variant: String,
    /// Per-seed final success.
    pub final_success: Vec<f64>,
    /// Mean final success.
    pub mean: f64,
    /// 95% t-interval half-width over seeds.
    pub ci95: f64,
    /// Mean AUC(−Q_ic) on logged boundary vs clean chunks.
    pub auc_q_ic: Option<f64>,
    /// Mean AUC(−Q_task).
    pub auc_q_task: Option<f64>,
    /// Mean boundary chunks in the final replay.
    pub boundary_chunks: f64,
    /// Mean clean chunks.
    pub clean_chunks: f64,
    /// Mean interventions per episode over the last 50 episodes.
    pub interventions_per_episode_last_50: f64,
    /// Mean intervention-free fraction over the last 50 episodes.
    pub intervention_free_last_50: f64,
    /// Mean wall time per run, s.
    pub wall_s: f64,
    /// Per-seed curves.
    pub curves: Vec<Vec<CurvePoint>>,
    /// Mean success of the curve's evaluation trials at 10 and 20 online minutes (the paper's
    /// early-adaptation claim); None where no run has that point.
    #[serde(default)]
    pub early_success: [Option<f64>; 2],
    /// Held-out (final trials, shadow operator): mean `Q_task − G_cf` on shadow-boundary and on
    /// clean chunks.
    #[serde(default)]
    pub heldout_task_excess: [Option<f64>; 2],
    /// Held-out: mean `Q_ic − G_cf` on shadow-boundary and on clean chunks.
    #[serde(default)]
    pub heldout_ic_excess: [Option<f64>; 2],
    /// Held-out: mean AUC of `−Q_ic` and of `−Q_task`, shadow-boundary vs clean.
    #[serde(default)]
    pub heldout_auc: [Option<f64>; 2],
    /// Held-out: shadow-boundary contexts, summed over seeds, and of those where the task critic
    /// ranks the executed chunk above the reference's while the autonomous returns rank it below.
    #[serde(default)]
    pub heldout_task_flips: [usize; 2],
    /// Held-out: of the same contexts, where the IC critic ranks the executed chunk above the
    /// reference's while the autonomous returns rank it below (None without an IC critic).
    #[serde(default)]
    pub heldout_ic_flips: Option<usize>,
}

/// `ablation.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Aggregate {
    /// The window every run adapted.
    #[serde(default = "latch")]
    pub window: Window,
    /// Seeds per variant.
    pub seeds: u64,
    /// One row per variant.
    pub rows: Vec<VariantRow>,
    /// Runs without results yet (`<variant>-s<seed>`).
    #[serde(default)]
    pub pending: Vec<String>,
}

fn latch() -> Window {
    Window::Latch
}

fn opt_mean(v: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let v: Vec<f64> = v.flatten().collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// The success rate of `r`'s curve evaluation at `min` online minutes.
fn curve_success_at(r: &AdaptResults, min: f64) -> Option<f64> {
    r.curve
        .iter()
        .find(|p| (p.online_min - min).abs() < 1e-6)
        .and_then(|p| {
            p.eval_successes
                .map(|s| s as f64 / p.eval_trials.max(1) as f64)
        })
}

/// The aggregate of the finished runs of `all`; the others are listed as pending.
pub(super) fn aggregate(cfg: &AblateConfig, all: &[Job]) -> Result<Aggregate> {
    let mut rows = Vec::new();
    let mut pending = Vec::new();
    for &variant in &cfg.variants {
        let mut results = Vec::new();
        for job in all.iter().filter(|j| j.variant == variant) {
            let path = job.dir.join("results.json");
            if !path.exists() {
                pending.push(format!("{}-s{}", variant.name(), job.seed));
                continue;
            }
            let text = std::fs::read_to_string(&path)
                .with_context(|| format!("cannot read {}", path.display()))?;
            let r: AdaptResults = serde_json::from_str(&text)
                .with_context(|| format!("{} is not an adapt results file", path.display()))?;
            results.push(r);
        }
        let fs: Vec<f64> = results.iter().map(|r| r.final_success).collect();
        let (mean, ci95) = mean_ci(&fs);
        let avg = |f: &dyn Fn(&AdaptResults) -> f64| {
            results.iter().map(f).sum::<f64>() / results.len().max(1) as f64
        };
        rows.push(VariantRow {
            variant: variant.name().into(),
            mean,
            ci95,
            auc_q_ic: opt_mean(results.iter().map(|r| r.diagnostics.auc_q_ic)),
            auc_q_task: opt_mean(results.iter().map(|r| r.diagnostics.auc_q_task)),
            boundary_chunks: avg(&|r| r.diagnostics.boundary_chunks as f64),
            clean_chunks: avg(&|r| r.diagnostics.clean_chunks as f64),
            interventions_per_episode_last_50: avg(&|r| {
                r.diagnostics.last_50.interventions_per_episode
            }),
            intervention_free_last_50: avg(&|r| r.diagnostics.last_50.intervention_free_fraction),
            wall_s: avg(&|r| r.wall_s),
            curves: results.iter().map(|r| r.curve.clone()).collect(),
            early_success: [10.0, 20.0]
                .map(|m| opt_mean(results.iter().map(|r| curve_success_at(r, m)))),
            heldout_task_excess: [0, 1].map(|g| {
                opt_mean(results.iter().map(|r| {
                    let h = r.diagnostics.heldout.as_ref()?;
                    [&h.boundary, &h.clean][g].q_task_minus_g
                }))
            }),
            heldout_ic_excess: [0, 1].map(|g| {
                opt_mean(results.iter().map(|r| {
                    let h = r.diagnostics.heldout.as_ref()?;
                    [&h.boundary, &h.clean][g].q_ic_minus_g
                }))
            }),
            heldout_auc: [0, 1].map(|k| {
                opt_mean(results.iter().map(|r| {
                    let h = r.diagnostics.heldout.as_ref()?;
                    [h.auc_q_ic, h.auc_q_task][k]
                }))
            }),
            heldout_task_flips: results
                .iter()
                .filter_map(|r| r.diagnostics.heldout.as_ref())
                .fold([0, 0], |[c, f], h| {
                    [c + h.ranking.contexts, f + h.ranking.task_flips]
                }),
            heldout_ic_flips: results
                .iter()
                .filter_map(|r| r.diagnostics.heldout.as_ref()?.ranking.ic_flips)
                .reduce(|a, b| a + b),
            final_success: fs,
        });
    }
    Ok(Aggregate {
        window: cfg.window,
        seeds: cfg.seeds,
        rows,
        pending,
    })
}

fn pct(v: f64) -> String {
    if v.is_finite() {
        format!("{:.1}", 100.0 * v)
    } else {
        "–".into()
    }
}

fn opt3(v: Option<f64>) -> String {
    v.map(|x| format!("{x:.3}")).unwrap_or_else(|| "–".into())
}

/// The markdown table.
pub fn markdown(a: &Aggregate) -> String {
    let mut s = format!(
        "# {} online adaptation: {} seed(s) per variant\n\n\
         | variant | final success % (mean ± 95% CI) | per seed % | AUC(−Q_ic) | AUC(−Q_task) | boundary / clean chunks | interventions/ep (last 50) | intervention-free (last 50) | wall s/run |\n\
         |---|---|---|---|---|---|---|---|---|\n",
        a.window.name(),
        a.seeds
    );
    for r in &a.rows {
        s.push_str(&format!(
            "| {} | {} ± {} | {} | {} | {} | {:.0} / {:.0} | {:.2} | {}% | {:.0} |\n",
            r.variant,
            pct(r.mean),
            pct(r.ci95),
            r.final_success
                .iter()
                .map(|v| pct(*v))
                .collect::<Vec<_>>()
                .join(", "),
            opt3(r.auc_q_ic),
            opt3(r.auc_q_task),
            r.boundary_chunks,
            r.clean_chunks,
            r.interventions_per_episode_last_50,
            pct(r.intervention_free_last_50),
            r.wall_s
        ));
    }
    s.push_str(
        "\nFinal success: autonomous trials (no operator, no noise, no updates) after the online budget. \
         Curves: `curves_<window>.png` (mean and 95% band over seeds; `torl figures` redraws them).\n",
    );
    s.push_str(
        "\n## Early adaptation and held-out critics\n\n\
         | variant | success at 10 / 20 online min % | Q_task − G_cf boundary / clean | Q_ic − G_cf boundary / clean | held-out AUC(−Q_ic) / AUC(−Q_task) | rank flips task / IC / boundaries |\n\
         |---|---|---|---|---|---|\n",
    );
    for r in &a.rows {
        let pair = |v: [Option<f64>; 2], f: fn(Option<f64>) -> String| {
            format!("{} / {}", f(v[0]), f(v[1]))
        };
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} / {} / {} |\n",
            r.variant,
            pair(r.early_success, |v| v.map_or_else(|| "–".into(), pct)),
            pair(r.heldout_task_excess, opt3),
            pair(r.heldout_ic_excess, opt3),
            pair(r.heldout_auc, opt3),
            r.heldout_task_flips[1],
            r.heldout_ic_flips
                .map_or_else(|| "–".into(), |f| f.to_string()),
            r.heldout_task_flips[0],
        ));
    }
    s.push_str(
        "\nHeld-out: the final trials' chunks, labelled by the operator's shadow (where it would have \
         taken over) and valued by the final critics against their actual autonomous return G_cf \
         (docs/design.md §6.4.2). A rank flip: the executed chunk did worse alone than the \
         reference's (a re-run from the same state) and the critic still ranks it higher.\n",
    );
    if !a.pending.is_empty() {
        s.push_str(&format!(
            "\nPending (no results yet): {}.\n",
            a.pending.join(", ")
        ));
    }
    s
}
