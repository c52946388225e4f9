//! The direct over-credit measurement and the held-out critic diagnostics (docs/design.md
//! §6.4.2). The intervention-censored critic exists because a task critic credits a policy chunk
//! with the success a human's rescue earned. That is measurable here: the final evaluation runs
//! with the run's operator as a *shadow* that marks where it would have taken over and never acts,
//! so every evaluated chunk's actual autonomous return `G_cf` is known (the counterfactual of the
//! rescue the training data had). On those held-out chunks, which no critic trained on:
//!
//! - **Over-credit**: `Q_task − G_cf` and `Q_ic − G_cf` on the executed chunk, for chunks the
//!   shadow would have made boundaries and for clean ones.
//! - **Ranking**: at each shadow-boundary context, whether a critic ranks the executed chunk
//!   above the reference's chunk while the autonomous returns rank it below. `G_cf` of the
//!   reference's chunk comes from re-running the logged episode (bit-reproducible) with the
//!   reference's chunk at that boundary.
//! - **AUC** of `−Q_ic` and `−Q_task` for telling shadow-boundary from clean chunks, and the
//!   critics' values on the reference's and the actor's chunk at the same contexts.
//!
//! A chunk is labelled as the replay's boundary mask would have labelled it had the shadow acted:
//! with the take-over at step `s`, the chunk whose span holds `s` would have had a human fraction
//! of `(q + K − s) / K` (`q` its query step); if that is below `ρ_int` it is the boundary, else
//! the chunk before it is. Chunks after the boundary would have been the human's and are left
//! out; chunks before it, and every chunk of an episode the shadow never took over, are clean.

use super::diagnostics::{auc, mean};
use super::episode::EpisodeLog;
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use torl_rl::config::TargetConfig;
use torl_rl::context::ActionScale;
use torl_rl::refiner::{IcMode, Refiner};
use torl_rl::replay::ChunkTransition;
use torl_rl::targets::{boundary_mask, chunk_return, span_discount};

/// How the shadow labels one evaluated chunk.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Label {
    /// The policy chunk the take-over would have followed.
    Boundary,
    /// A policy chunk no take-over would have followed.
    Clean,
    /// A chunk the human would have driven.
    Human,
}

/// One evaluated chunk's label and autonomous return.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Probed {
    /// Its label.
    pub label: Label,
    /// Its actual autonomous discounted return from its query, `G_cf`.
    pub g_cf: f64,
    /// Its query step (steps into the episode).
    pub query_step: u64,
}

/// Labels and autonomous returns of an evaluated episode's chunks (pure): `chunks` in episode
/// order, `steps` the episode's control steps, `takeover_step` when the shadow would have taken
/// over (None: never; at or past the episode's end: in its last chunk's span).
pub fn label(
    chunks: &[ChunkTransition],
    steps: u64,
    takeover_step: Option<u64>,
    targets: &TargetConfig,
) -> Vec<Probed> {
    let k = targets.chunk_len as u64;
    let mut query = vec![0u64; chunks.len()];
    let mut g = vec![0.0; chunks.len()];
    let (mut end, mut after) = (steps, 0.0);
    for (i, c) in chunks.iter().enumerate().rev() {
        query[i] = end.saturating_sub(c.span_steps() as u64);
        g[i] = chunk_return(&c.rewards, targets.gamma)
            + span_discount(targets.gamma, c.span_steps()) * after;
        after = g[i];
        end = query[i];
    }
    // The chunk whose span holds the take-over, and the human fraction it would have had.
    let at = takeover_step.and_then(|s| {
        let s = s.min(steps.saturating_sub(1));
        let i = (0..chunks.len()).rev().find(|&i| query[i] <= s)?;
        let human = (query[i] + k).saturating_sub(s).min(k) as f64 / k as f64;
        Some((i, human))
    });
    // The replay's own rule on the would-be fractions: 0 before chunk i, 1 after it.
    let fraction = |j: usize| match at {
        Some((i, h)) if j == i => h,
        Some((i, _)) if j > i => 1.0,
        _ => 0.0,
    };
    (0..chunks.len())
        .map(|j| {
            let boundary = at.is_some()
                && boundary_mask(fraction(j), Some(fraction(j + 1)), targets.human_threshold);
            Probed {
                label: if boundary {
                    Label::Boundary
                } else if fraction(j) >= targets.human_threshold {
                    Label::Human
                } else {
                    Label::Clean
                },
                g_cf: g[j],
                query_step: query[j],
            }
        })
        .collect()
}

/// Mean values of one group of held-out chunks.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CreditGroup {
    /// Chunks in the group.
    pub chunks: usize,
    /// Mean autonomous return `G_cf`.
    pub g_cf: Option<f64>,
    /// Mean `Q_task` on the executed chunk.
    pub q_task: Option<f64>,
    /// Mean `Q_task − G_cf`: the task critic's over-credit (positive: credits more than the
    /// chunk earns alone).
    pub q_task_minus_g: Option<f64>,
    /// Mean `Q_ic` on the executed chunk (IC variants).
    pub q_ic: Option<f64>,
    /// Mean `Q_ic − G_cf`.
    pub q_ic_minus_g: Option<f64>,
    /// Mean `Q_task` on the reference's chunk at the same contexts.
    pub q_task_reference: Option<f64>,
    /// Mean `Q_ic` on the reference's chunk.
    pub q_ic_reference: Option<f64>,
    /// Mean `Q_task` on the final actor's chunk (the executed chunk, in evaluation).
    pub q_task_actor: Option<f64>,
    /// Mean `Q_ic` on the final actor's chunk.
    pub q_ic_actor: Option<f64>,
}

/// How often a critic ranks the executed chunk above the reference's where the autonomous
/// returns rank it below, over shadow-boundary contexts.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RankFlips {
    /// Contexts compared (boundaries whose counterfactual re-run was made).
    pub contexts: usize,
    /// Of those, where `G_cf(A_data) < G_cf(A_ref)`: the executed chunk did worse alone.
    pub data_worse: usize,
    /// Contexts where `Q_task(A_data) > Q_task(A_ref)` while `G_cf(A_data) < G_cf(A_ref)`.
    pub task_flips: usize,
    /// The same for `Q_ic` (IC variants).
    pub ic_flips: Option<usize>,
}

/// The held-out table; see the module docs.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct HeldOut {
    /// Evaluated episodes.
    pub episodes: usize,
    /// Of those, episodes cut by the time limit, left out of every group.
    #[serde(default)]
    pub truncated_left_out: usize,
    /// Episodes the shadow would have taken over.
    pub shadow_takeovers: usize,
    /// Chunks the human would have driven (after a would-be take-over), in no group.
    #[serde(default)]
    pub human_chunks: usize,
    /// Shadow-boundary chunks.
    pub boundary: CreditGroup,
    /// Clean chunks.
    pub clean: CreditGroup,
    /// AUC of `−Q_ic` on the executed chunk, shadow-boundary vs clean.
    pub auc_q_ic: Option<f64>,
    /// AUC of `−Q_task`, shadow-boundary vs clean.
    pub auc_q_task: Option<f64>,
    /// The ranking test at shadow-boundary contexts.
    pub ranking: RankFlips,
}

/// One chunk for the critics: its context and the executed and reference chunks (normalised).
struct Inputs {
    context: Vec<f32>,
    executed: Vec<f32>,
    reference: Vec<f32>,
    g_cf: Vec<f64>,
}

fn inputs(rows: &[(&ChunkTransition, f64)], scale: &ActionScale) -> Inputs {
    let mut i = Inputs {
        context: Vec::new(),
        executed: Vec::new(),
        reference: Vec::new(),
        g_cf: Vec::new(),
    };
    for (t, g) in rows {
        i.context.extend_from_slice(&t.context);
        i.executed.extend(scale.normalise_chunk(&t.executed));
        i.reference.extend(scale.normalise_chunk(&t.reference));
        i.g_cf.push(*g);
    }
    i
}

/// The critics' values of one group: (group means, Q_task on executed, Q_ic on executed,
/// Q_task on reference, Q_ic on reference).
type Valued = (CreditGroup, Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>);

fn valued(
    refiner: &Refiner,
    rows: &[(&ChunkTransition, f64)],
    scale: &ActionScale,
) -> Result<Valued> {
    if rows.is_empty() {
        return Ok(Default::default());
    }
    let x = inputs(rows, scale);
    let f = |v: Vec<f32>| v.into_iter().map(f64::from).collect::<Vec<f64>>();
    let qt = f(refiner.q_task(&x.context, &x.executed)?);
    let qt_ref = f(refiner.q_task(&x.context, &x.reference)?);
    let actor = refiner
        .act(&x.context)
        .context("actor on held-out contexts")?;
    let qt_actor = f(refiner.q_task(&x.context, &actor)?);
    let ic = refiner.config().ic == IcMode::On;
    let (qi, qi_ref, qi_actor) = if ic {
        (
            f(refiner.q_ic(&x.context, &x.executed)?),
            f(refiner.q_ic(&x.context, &x.reference)?),
            f(refiner.q_ic(&x.context, &actor)?),
        )
    } else {
        (Vec::new(), Vec::new(), Vec::new())
    };
    let minus = |q: &[f64]| -> Vec<f64> { q.iter().zip(&x.g_cf).map(|(q, g)| q - g).collect() };
    let group = CreditGroup {
        chunks: rows.len(),
        g_cf: mean(&x.g_cf),
        q_task: mean(&qt),
        q_task_minus_g: mean(&minus(&qt)),
        q_ic: mean(&qi),
        q_ic_minus_g: mean(&minus(&qi)),
        q_task_reference: mean(&qt_ref),
        q_ic_reference: mean(&qi_ref),
        q_task_actor: mean(&qt_actor),
        q_ic_actor: mean(&qi_actor),
    };
    Ok((group, qt, qi, qt_ref, qi_ref))
}

/// The held-out table of the probed evaluation episodes `logs` under `refiner`.
/// `counterfactual(episode, chunk)` re-runs evaluation episode `episode` with the reference's
/// chunk at routed chunk `chunk` and returns its log. Episodes cut by the time limit are left
/// out: their autonomous return stops at the cut, where the critics bootstrap.
pub fn measure(
    refiner: &Refiner,
    logs: &[EpisodeLog],
    targets: &TargetConfig,
    scale: &ActionScale,
    mut counterfactual: impl FnMut(u64, u64) -> Result<EpisodeLog>,
) -> Result<HeldOut> {
    let (mut boundary, mut clean) = (Vec::new(), Vec::new());
    let mut ranking = RankFlips::default();
    let mut cf_rows: Vec<(usize, f64)> = Vec::new();
    let mut truncated = 0;
    let mut human = 0;
    for log in logs {
        if log.chunks.last().is_some_and(|c| c.truncated) {
            truncated += 1;
            continue;
        }
        let probed = label(&log.chunks, log.steps, log.shadow_takeover_step, targets);
        for (t, p) in log.chunks.iter().zip(&probed) {
            match p.label {
                Label::Boundary => {
                    let cf = counterfactual(log.episode, t.chunk)?;
                    let j = cf
                        .chunks
                        .iter()
                        .position(|c| c.chunk == t.chunk && c.context == t.context)
                        .with_context(|| {
                            format!(
                                "the counterfactual re-run of trial {} did not reproduce routed chunk {}",
                                log.episode, t.chunk
                            )
                        })?;
                    let g_ref =
                        label(&cf.chunks, cf.steps, cf.shadow_takeover_step, targets)[j].g_cf;
                    cf_rows.push((boundary.len(), g_ref));
                    boundary.push((t, p.g_cf));
                }
                Label::Clean => clean.push((t, p.g_cf)),
                Label::Human => human += 1,
            }
        }
    }
    let (b, bt, bi, bt_ref, bi_ref) = valued(refiner, &boundary, scale)?;
    let (c, ct, ci, _, _) = valued(refiner, &clean, scale)?;
    for (row, g_ref) in cf_rows {
        let g_data = boundary[row].1;
        ranking.contexts += 1;
        if g_data < g_ref {
            ranking.data_worse += 1;
            ranking.task_flips += usize::from(bt[row] > bt_ref[row]);
            if !bi.is_empty() {
                *ranking.ic_flips.get_or_insert(0) += usize::from(bi[row] > bi_ref[row]);
            }
        }
    }
    if refiner.config().ic == IcMode::On {
        ranking.ic_flips.get_or_insert(0);
    }
    let neg = |v: &[f64]| v.iter().map(|x| -x).collect::<Vec<f64>>();
    Ok(HeldOut {
        episodes: logs.len(),
        truncated_left_out: truncated,
        human_chunks: human,
        shadow_takeovers: logs
            .iter()
            .filter(|l| l.shadow_takeover_step.is_some())
            .count(),
        auc_q_ic: auc(&neg(&bi), &neg(&ci)),
        auc_q_task: auc(&neg(&bt), &neg(&ct)),
        boundary: b,
        clean: c,
        ranking,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use torl_hw::types::ControlSource;

    fn chunk(index: u64, span: usize, reward_last: f64) -> ChunkTransition {
        let mut rewards = vec![0.0; span];
        rewards[span - 1] = reward_last;
        ChunkTransition {
            episode: 0,
            chunk: index,
            context: vec![0.0; 2],
            reference: vec![[0.0; 7]; 10],
            executed: vec![[0.0; 7]; 10],
            proprio: Vec::new(),
            wrench: [0.0; 12],
            wrench_history: Vec::new(),
            predicted_wrench: Vec::new(),
            rewards,
            terminated: true,
            truncated: false,
            next_context: vec![0.0; 2],
            sources: vec![ControlSource::Policy; 10],
        }
    }

    /// Three routed chunks, queried at steps 40, 50 and 70 of a 90-step episode that succeeds.
    fn episode() -> Vec<ChunkTransition> {
        vec![chunk(0, 10, 0.0), chunk(1, 20, 0.0), chunk(2, 20, 1.0)]
    }

    #[test]
    fn the_autonomous_return_discounts_to_the_last_step() {
        let c = TargetConfig::default();
        let p = label(&episode(), 90, None, &c);
        assert_eq!(
            p.iter().map(|x| x.query_step).collect::<Vec<_>>(),
            [40, 50, 70]
        );
        // The success at step 89: from step 40, 49 steps later.
        assert!((p[0].g_cf - 0.99f64.powi(49)).abs() < 1e-12);
        assert!((p[2].g_cf - 0.99f64.powi(19)).abs() < 1e-12);
        assert!(p.iter().all(|x| x.label == Label::Clean));
    }

    #[test]
    fn a_late_take_over_makes_its_own_chunk_the_boundary() {
        let c = TargetConfig::default();
        // Step 57 is 7 steps into chunk 1 (queried at 50): 3 of its 10 steps would be human.
        let p = label(&episode(), 90, Some(57), &c);
        let labels: Vec<Label> = p.iter().map(|x| x.label).collect();
        assert_eq!(labels, [Label::Clean, Label::Boundary, Label::Human]);
    }

    #[test]
    fn an_early_take_over_makes_the_chunk_before_the_boundary() {
        let c = TargetConfig::default();
        // Step 52: 8 of chunk 1's 10 steps would be human, so chunk 0 is the boundary.
        let p = label(&episode(), 90, Some(52), &c);
        let labels: Vec<Label> = p.iter().map(|x| x.label).collect();
        assert_eq!(labels, [Label::Boundary, Label::Human, Label::Human]);
        // In chunk 1's collapsed steps (its span runs past its own 10): its own steps were the
        // policy's, so chunk 1 is the boundary.
        let p = label(&episode(), 90, Some(65), &c);
        assert_eq!(p[1].label, Label::Boundary);
    }

    #[test]
    fn an_early_take_over_in_the_first_chunk_leaves_no_clean_chunk() {
        let c = TargetConfig::default();
        let p = label(&episode(), 90, Some(41), &c);
        assert!(p.iter().all(|x| x.label == Label::Human), "{p:?}");
    }

    #[test]
    fn a_take_over_due_after_the_episode_ended_falls_in_its_last_chunk() {
        let c = TargetConfig::default();
        // The failure ended the episode at step 90 before the reaction delay ran out.
        let p = label(&episode(), 90, Some(95), &c);
        let labels: Vec<Label> = p.iter().map(|x| x.label).collect();
        assert_eq!(labels, [Label::Clean, Label::Clean, Label::Boundary]);
    }
}
