//! The intervention-censored critic diagnostics of paper Appendix A.4, computed on the final replay:
//! boundary vs clean chunk counts, mean critic values on logged, reference and actor chunks for both
//! groups, the AUC of `−Q` for ranking boundary above clean chunks, the IC-hinge-active boundary
//! contexts of each checkpoint's actor under the final `Q_ic`, and the human-control statistics over
//! the last episodes.
//!
//! *Clean* chunks are policy-dominated chunks (`h < ρ_int`) that are not boundaries: nothing in the
//! same episode took over right after them.

use super::EpisodeSummary;
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use torl_rl::config::TargetConfig;
use torl_rl::context::ActionScale;
use torl_rl::refiner::{ActorSnapshot, IcMode, Refiner};
use torl_rl::replay::Replay;

/// Area under the ROC curve of `score` ranking positives above negatives (ties count half):
/// `P(score(pos) > score(neg))`. `None` when either group is empty.
pub fn auc(positives: &[f64], negatives: &[f64]) -> Option<f64> {
    if positives.is_empty() || negatives.is_empty() {
        return None;
    }
    let mut wins = 0.0;
    for p in positives {
        for n in negatives {
            wins += if p > n {
                1.0
            } else if p == n {
                0.5
            } else {
                0.0
            };
        }
    }
    Some(wins / (positives.len() * negatives.len()) as f64)
}

/// The mean of `v` (None when empty).
pub(super) fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// Mean critic values of one group of chunks.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct GroupValues {
    /// Chunks in the group.
    pub chunks: usize,
    /// Mean `Q_task` on the logged (executed) chunk.
    pub q_task_logged: Option<f64>,
    /// Mean `Q_task` on the reference chunk.
    pub q_task_reference: Option<f64>,
    /// Mean `Q_task` on the final actor's chunk.
    pub q_task_actor: Option<f64>,
    /// Mean `Q_ic` on the logged chunk (IC variants only).
    pub q_ic_logged: Option<f64>,
    /// Mean `Q_ic` on the reference chunk.
    pub q_ic_reference: Option<f64>,
    /// Mean `Q_ic` on the final actor's chunk.
    pub q_ic_actor: Option<f64>,
}

/// IC-hinge activity of one checkpoint's actor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HingePoint {
    /// Online minutes at the checkpoint.
    pub online_min: f64,
    /// Boundary contexts where `Q_ic(c, A_ref) > Q_ic(c, π(c))` under the final `Q_ic`.
    pub hinge_active: usize,
    /// Boundary contexts evaluated.
    pub boundary_contexts: usize,
}

/// Human-control statistics over the last `episodes` online episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HumanStats {
    /// Episodes counted (fewer when the run had fewer).
    pub episodes: usize,
    /// Human-controlled steps / all steps.
    pub human_step_ratio: f64,
    /// Take-overs per episode.
    pub interventions_per_episode: f64,
    /// Episodes without a take-over / episodes.
    pub intervention_free_fraction: f64,
}

/// Human-control statistics of the last `n` episodes.
pub fn human_stats(episodes: &[EpisodeSummary], n: usize) -> HumanStats {
    let last = &episodes[episodes.len().saturating_sub(n)..];
    let steps: u64 = last.iter().map(|e| e.steps).sum();
    let human: u64 = last.iter().map(|e| e.human_steps).sum();
    let count = last.len().max(1) as f64;
    HumanStats {
        episodes: last.len(),
        human_step_ratio: if steps == 0 {
            0.0
        } else {
            human as f64 / steps as f64
        },
        interventions_per_episode: last.iter().map(|e| e.interventions as f64).sum::<f64>() / count,
        intervention_free_fraction: last.iter().filter(|e| e.interventions == 0).count() as f64
            / count,
    }
}

/// The diagnostics table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Diagnostics {
    /// Boundary chunks in the final replay.
    pub boundary_chunks: usize,
    /// Clean (policy, not boundary) chunks.
    pub clean_chunks: usize,
    /// Human-dominated chunks.
    pub human_chunks: usize,
    /// Episodes by their number of boundary chunks (`"0"`, `"1"`, …).
    pub boundary_per_episode: BTreeMap<String, usize>,
    /// Values on boundary chunks.
    pub boundary: GroupValues,
    /// Values on clean chunks.
    pub clean: GroupValues,
    /// AUC of `−Q_ic` on logged chunks, boundary vs clean (paper: 0.999).
    pub auc_q_ic: Option<f64>,
    /// AUC of `−Q_task` on logged chunks, boundary vs clean (paper: 0.621).
    pub auc_q_task: Option<f64>,
    /// IC-hinge-active boundary contexts of each checkpoint's actor under the final `Q_ic`.
    pub hinge_active: Vec<HingePoint>,
    /// Human control over the last 100 episodes.
    pub last_100: HumanStats,
    /// Human control over the last 50 episodes.
    pub last_50: HumanStats,
    /// How far the final actor's chunks are from the reference's on every replay context (None:
    /// nothing learns).
    #[serde(default)]
    pub actor_gap: Option<ActorGap>,
    /// The over-credit measurement and critic values on held-out chunks: the final evaluation's,
    /// labelled by the operator's shadow (`super::overcredit`; None: nothing learns).
    #[serde(default)]
    pub heldout: Option<super::overcredit::HeldOut>,
    /// Where the run's operator would have taken over in the final evaluation (its shadow), against
    /// what each trial did without it (None: runs made before this was measured).
    #[serde(default)]
    pub operator_calls: Option<OperatorCalls>,
}

/// How well the run's operator's take-overs pick the trials that fail, read from the final
/// evaluation with the operator as a shadow (it marks where it would take over and never acts).
/// A human who steps in only to prevent a failure makes no needless take-over; every one this
/// operator makes online is a human segment, and boundary, in the replay that the trial did not
/// need (docs/design.md §6.4.3).
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct OperatorCalls {
    /// Trials.
    pub trials: u64,
    /// Trials the shadow would have taken over.
    pub takeovers: u64,
    /// Of those, trials that succeeded on their own: take-overs the trial did not need.
    pub needless: u64,
    /// Trials that failed with no take-over: failures the operator would have let happen.
    pub unflagged_failures: u64,
    /// Take-overs and needless ones by what triggered them (`cup_off_holder`, …).
    #[serde(default)]
    pub by_trigger: BTreeMap<String, TriggerCalls>,
}

/// One trigger's share of [`OperatorCalls`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct TriggerCalls {
    /// Trials it would have taken over.
    pub takeovers: u64,
    /// Of those, trials that succeeded on their own.
    pub needless: u64,
}

impl OperatorCalls {
    /// The calls of the probed trials `logs`.
    pub fn of(logs: &[super::episode::EpisodeLog]) -> Self {
        let mut c = OperatorCalls::default();
        for l in logs {
            c.trials += 1;
            let ok = l.autonomous_success();
            if l.shadow_takeover_step.is_none() {
                c.unflagged_failures += u64::from(!ok);
                continue;
            }
            c.takeovers += 1;
            c.needless += u64::from(ok);
            let name = l.shadow_trigger.map_or("unknown".to_string(), |t| {
                serde_json::to_value(t)
                    .ok()
                    .and_then(|v| v.as_str().map(str::to_string))
                    .unwrap_or_else(|| format!("{t:?}"))
            });
            let t = c.by_trigger.entry(name).or_default();
            t.takeovers += 1;
            t.needless += u64::from(ok);
        }
        c
    }
}

/// The final actor's chunk against the reference's on the same contexts, in robot units: what
/// the refiner changed, and by how much against the window's precision.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActorGap {
    /// Chunks compared.
    pub chunks: usize,
    /// Median distance between the two chunks' endpoints (summed translation steps), mm.
    pub endpoint_p50_mm: f64,
    /// 90th percentile of that distance, mm.
    pub endpoint_p90_mm: f64,
    /// Median translation of the reference's chunk itself, mm (the scale of the gap).
    pub reference_travel_p50_mm: f64,
    /// Mean |actor − reference| of the gripper command over the steps, mm.
    pub gripper_mean_mm: f64,
}

/// The gap between chunks `actor` and `reference` (normalised, flat, `k` steps each).
pub fn actor_gap(actor: &[f32], reference: &[f32], scale: &ActionScale, k: usize) -> ActorGap {
    let width = k * torl_hw::types::ACTION_DIM;
    let (mut end, mut travel, mut grip, mut steps) = (Vec::new(), Vec::new(), 0.0, 0usize);
    for (a, r) in actor.chunks(width).zip(reference.chunks(width)) {
        let (a, r) = (scale.denormalise_chunk(a), scale.denormalise_chunk(r));
        let sum = |c: &[[f64; torl_hw::types::ACTION_DIM]]| {
            c.iter()
                .fold([0.0; 3], |s, x| [s[0] + x[0], s[1] + x[1], s[2] + x[2]])
        };
        let (ea, er) = (sum(&a), sum(&r));
        let norm = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        end.push(1e3 * norm([ea[0] - er[0], ea[1] - er[1], ea[2] - er[2]]));
        travel.push(1e3 * norm(er));
        for (x, y) in a.iter().zip(&r) {
            grip += 1e3 * (x[6] - y[6]).abs();
            steps += 1;
        }
    }
    let quantile = |v: &mut Vec<f64>, q: f64| {
        v.sort_by(f64::total_cmp);
        v.get(((v.len() as f64 - 1.0) * q).round() as usize)
            .copied()
            .unwrap_or(f64::NAN)
    };
    ActorGap {
        chunks: end.len(),
        endpoint_p50_mm: quantile(&mut end, 0.5),
        endpoint_p90_mm: quantile(&mut end, 0.9),
        reference_travel_p50_mm: quantile(&mut travel, 0.5),
        gripper_mean_mm: grip / steps.max(1) as f64,
    }
}

/// Which replay chunks are boundary, clean or human.
struct Groups {
    boundary: Vec<usize>,
    clean: Vec<usize>,
    human: usize,
}

fn groups(replay: &Replay, targets: &TargetConfig) -> Groups {
    let mut g = Groups {
        boundary: Vec::new(),
        clean: Vec::new(),
        human: 0,
    };
    for (i, t) in replay.chunks().iter().enumerate() {
        if replay.boundary(i, targets) {
            g.boundary.push(i);
        } else if t.human_fraction() < targets.human_threshold {
            g.clean.push(i);
        } else {
            g.human += 1;
        }
    }
    g
}

/// Contexts and chunks (normalised) of the chunks at `idx`.
fn inputs(replay: &Replay, idx: &[usize], scale: &ActionScale) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let (mut c, mut logged, mut reference) = (Vec::new(), Vec::new(), Vec::new());
    for &i in idx {
        let t = &replay.chunks()[i];
        c.extend_from_slice(&t.context);
        logged.extend(scale.normalise_chunk(&t.executed));
        reference.extend(scale.normalise_chunk(&t.reference));
    }
    (c, logged, reference)
}

fn to_f64(v: Vec<f32>) -> Vec<f64> {
    v.into_iter().map(f64::from).collect()
}

/// Critic values of one group under the final refiner.
struct Values {
    group: GroupValues,
    q_task_logged: Vec<f64>,
    q_ic_logged: Vec<f64>,
}

fn values(
    refiner: &Refiner,
    replay: &Replay,
    idx: &[usize],
    scale: &ActionScale,
) -> Result<Values> {
    if idx.is_empty() {
        return Ok(Values {
            group: GroupValues::default(),
            q_task_logged: Vec::new(),
            q_ic_logged: Vec::new(),
        });
    }
    let (c, logged, reference) = inputs(replay, idx, scale);
    let actor = refiner.act(&c).context("actor on replay contexts")?;
    let qt = |a: &[f32]| refiner.q_task(&c, a).map(to_f64);
    let ic = refiner.config().ic == IcMode::On;
    let qi = |a: &[f32]| -> Result<Vec<f64>> {
        if ic {
            Ok(to_f64(refiner.q_ic(&c, a)?))
        } else {
            Ok(Vec::new())
        }
    };
    let q_task_logged = qt(&logged)?;
    let q_ic_logged = qi(&logged)?;
    let group = GroupValues {
        chunks: idx.len(),
        q_task_logged: mean(&q_task_logged),
        q_task_reference: mean(&qt(&reference)?),
        q_task_actor: mean(&qt(&actor)?),
        q_ic_logged: mean(&q_ic_logged),
        q_ic_reference: mean(&qi(&reference)?),
        q_ic_actor: mean(&qi(&actor)?),
    };
    Ok(Values {
        group,
        q_task_logged,
        q_ic_logged,
    })
}

/// Boundary contexts where the snapshot's chunk is worth less than the reference under `Q_ic`.
fn hinge_active(
    refiner: &Refiner,
    snapshot: &ActorSnapshot,
    replay: &Replay,
    boundary: &[usize],
    scale: &ActionScale,
) -> Result<usize> {
    if boundary.is_empty() || refiner.config().ic == IcMode::Off {
        return Ok(0);
    }
    let (c, _, reference) = inputs(replay, boundary, scale);
    let width = refiner.config().context_dim;
    let mut actor = Vec::with_capacity(reference.len());
    for ctx in c.chunks(width) {
        actor.extend(snapshot.act(ctx)?);
    }
    let q_ref = refiner.q_ic(&c, &reference)?;
    let q_act = refiner.q_ic(&c, &actor)?;
    Ok(q_ref.iter().zip(&q_act).filter(|(r, a)| r > a).count())
}

/// Everything the final refiner and replay say; `snapshots` are the checkpoints' actors.
pub fn diagnose(
    refiner: Option<&Refiner>,
    replay: &Replay,
    snapshots: &[(f64, ActorSnapshot)],
    episodes: &[EpisodeSummary],
    targets: &TargetConfig,
    scale: &ActionScale,
) -> Result<Diagnostics> {
    let g = groups(replay, targets);
    let mut per_episode: BTreeMap<u64, usize> = BTreeMap::new();
    for e in episodes {
        per_episode.entry(e.episode).or_insert(0);
    }
    for &i in &g.boundary {
        *per_episode.entry(replay.chunks()[i].episode).or_insert(0) += 1;
    }
    let mut boundary_per_episode = BTreeMap::new();
    for n in per_episode.values() {
        *boundary_per_episode.entry(n.to_string()).or_insert(0) += 1;
    }
    let (mut boundary, mut clean) = (GroupValues::default(), GroupValues::default());
    let (mut auc_q_ic, mut auc_q_task) = (None, None);
    let mut hinge = Vec::new();
    let mut gap = None;
    boundary.chunks = g.boundary.len();
    clean.chunks = g.clean.len();
    if let Some(r) = refiner {
        let b = values(r, replay, &g.boundary, scale)?;
        let c = values(r, replay, &g.clean, scale)?;
        let neg = |v: &[f64]| v.iter().map(|x| -x).collect::<Vec<_>>();
        auc_q_task = auc(&neg(&b.q_task_logged), &neg(&c.q_task_logged));
        auc_q_ic = auc(&neg(&b.q_ic_logged), &neg(&c.q_ic_logged));
        boundary = b.group;
        clean = c.group;
        let every: Vec<usize> = (0..replay.len()).collect();
        if !every.is_empty() {
            let (c, _, reference) = inputs(replay, &every, scale);
            let actor = r.act(&c).context("actor on replay contexts")?;
            gap = Some(actor_gap(&actor, &reference, scale, targets.chunk_len));
        }
        for (online_min, s) in snapshots {
            hinge.push(HingePoint {
                online_min: *online_min,
                hinge_active: hinge_active(r, s, replay, &g.boundary, scale)?,
                boundary_contexts: g.boundary.len(),
            });
        }
    }
    Ok(Diagnostics {
        boundary_chunks: g.boundary.len(),
        clean_chunks: g.clean.len(),
        human_chunks: g.human,
        boundary_per_episode,
        boundary,
        clean,
        auc_q_ic,
        auc_q_task,
        hinge_active: hinge,
        last_100: human_stats(episodes, 100),
        last_50: human_stats(episodes, 50),
        actor_gap: gap,
        heldout: None,
        operator_calls: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn operator_calls_split_take_overs_by_what_the_trial_did_alone() {
        use super::super::episode::EpisodeLog;
        use torl_sim::operator::Trigger;
        use torl_sim::task::Outcome;
        let log = |outcome: Outcome, human_steps: u64, takeover: Option<u64>| EpisodeLog {
            episode: 0,
            outcome,
            duration_s: 1.0,
            steps: 20,
            human_steps,
            interventions: 0,
            window_chunks: 1,
            route_mismatches: 0,
            queries: 2,
            subtasks_done: 0,
            chunks: Vec::new(),
            shadow_takeover_step: takeover,
            shadow_trigger: takeover.map(|s| {
                if s < 10 {
                    Trigger::CupOffHolder
                } else {
                    Trigger::UnsafeContact
                }
            }),
            rows: Vec::new(),
        };
        let logs = [
            log(Outcome::Success, 0, Some(5)),       // needless
            log(Outcome::Success, 0, Some(9)),       // needless
            log(Outcome::CupRimHangUp, 0, Some(12)), // called a failure
            log(Outcome::CupDrop, 0, None),          // missed
            log(Outcome::Success, 0, None),          // left alone, fine
            log(Outcome::Success, 3, None),          // not autonomous: a failure here
        ];
        let c = OperatorCalls::of(&logs);
        assert_eq!(
            c,
            OperatorCalls {
                trials: 6,
                takeovers: 3,
                needless: 2,
                unflagged_failures: 2,
                by_trigger: BTreeMap::from([
                    (
                        "cup_off_holder".to_string(),
                        TriggerCalls {
                            takeovers: 2,
                            needless: 2
                        }
                    ),
                    (
                        "unsafe_contact".to_string(),
                        TriggerCalls {
                            takeovers: 1,
                            needless: 0
                        }
                    ),
                ]),
            }
        );
    }

    #[test]
    fn the_actor_gap_is_measured_in_robot_units() {
        let scale = ActionScale::default();
        let k = 2;
        let step = |dx_m: f64, gripper_m: f64| [dx_m, 0.0, 0.0, 0.0, 0.0, 0.0, gripper_m];
        let reference = scale.normalise_chunk(&[step(0.001, 0.04), step(0.001, 0.04)]);
        let actor = scale.normalise_chunk(&[step(0.002, 0.041), step(0.003, 0.043)]);
        let g = actor_gap(&actor, &reference, &scale, k);
        assert_eq!(g.chunks, 1);
        assert!((g.endpoint_p50_mm - 3.0).abs() < 1e-3, "{g:?}");
        assert!((g.reference_travel_p50_mm - 2.0).abs() < 1e-3);
        assert!((g.gripper_mean_mm - 2.0).abs() < 1e-3);
    }

    #[test]
    fn auc_counts_pairs_and_ties() {
        assert_eq!(auc(&[3.0, 4.0], &[1.0, 2.0]), Some(1.0));
        assert_eq!(auc(&[1.0], &[2.0]), Some(0.0));
        assert_eq!(auc(&[1.0, 3.0], &[2.0]), Some(0.5));
        assert_eq!(auc(&[2.0], &[2.0]), Some(0.5), "a tie counts half");
        assert_eq!(auc(&[], &[1.0]), None);
    }

    fn summary(episode: u64, steps: u64, human_steps: u64, interventions: usize) -> EpisodeSummary {
        EpisodeSummary {
            episode,
            outcome: "success".into(),
            duration_s: 1.0,
            steps,
            human_steps,
            interventions,
            window_chunks: 0,
            route_mismatches: 0,
            queries: 0,
            autonomous_success: human_steps == 0,
            learner_step: 0,
            online_min: 0.0,
        }
    }

    #[test]
    fn human_stats_cover_only_the_last_episodes() {
        let eps = vec![
            summary(0, 100, 100, 3),
            summary(1, 100, 20, 1),
            summary(2, 100, 0, 0),
        ];
        let s = human_stats(&eps, 2);
        assert_eq!(s.episodes, 2);
        assert!((s.human_step_ratio - 0.1).abs() < 1e-12);
        assert!((s.interventions_per_episode - 0.5).abs() < 1e-12);
        assert!((s.intervention_free_fraction - 0.5).abs() < 1e-12);
        assert_eq!(human_stats(&eps, 100).episodes, 3);
    }
}
