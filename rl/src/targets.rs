//! The pure core of intervention-censored actor-critic learning (paper §3.2, eqs. 3–4), as scalar
//! functions over one executed chunk. The learner evaluates the same formulas on batches of tensors
//! and is tested against these.
//!
//! Conventions:
//! - A chunk is the `K` executed steps between two policy queries. `sources[j]` labels who chose
//!   step `j`.
//! - A chunk's *span* is the control steps from its query to its successor's query (the next
//!   stored chunk of the same episode), or to the episode's last step for the episode's last
//!   stored chunk. It is `K` when the successor follows directly, longer when the episode ran
//!   outside the contact window in between (those steps are not stored), shorter when the
//!   episode ended inside the chunk. Rewards are per step of the span, and the bootstrap is
//!   discounted by the span, `γ^n` ([`span_discount`]): the value of the successor is reached
//!   after the time that actually passed, not after one chunk.
//! - `terminated` means the episode ended in an absorbing state (success, failure, breakage): no
//!   bootstrap. A time-limit truncation is *not* terminal; its chunk still bootstraps from the next
//!   context (the usual partial-episode bootstrapping).
//! - The boundary mask marks a mostly-policy chunk (human fraction `h_t < ρ_int`) followed by an
//!   intervention-dominated one (`h_{t+1} ≥ ρ_int`). Only the IC critic uses it. There it removes
//!   the bootstrap and charges the intervention cost, so success reached after a human correction
//!   is not credited to the policy chunk that needed it.

use crate::config::TargetConfig;
use torl_hw::types::ControlSource;

/// Fraction `h_t` of the steps in a chunk that the human controlled; 0 for an empty chunk.
pub fn human_fraction(sources: &[ControlSource]) -> f64 {
    if sources.is_empty() {
        return 0.0;
    }
    let human = sources
        .iter()
        .filter(|s| **s == ControlSource::Human)
        .count();
    human as f64 / sources.len() as f64
}

/// The intervention-boundary mask `m_t`: this chunk was mostly the policy's (`h_t < ρ`) and the
/// next one is intervention-dominated (`h_{t+1} ≥ ρ`). With no next chunk (the episode ended) it is 0.
pub fn boundary_mask(h_this: f64, h_next: Option<f64>, human_threshold: f64) -> bool {
    match h_next {
        Some(h_next) => h_this < human_threshold && h_next >= human_threshold,
        None => false,
    }
}

/// The discount `γ^n` of the bootstrap after a chunk whose span is `n` control steps (see the
/// module docs).
pub fn span_discount(gamma: f64, span_steps: usize) -> f64 {
    gamma.powi(span_steps as i32)
}

/// The discounted chunk reward `R_t = Σ_j γ^j r_{t,j}` over the steps of the chunk's span.
pub fn chunk_return(rewards: &[f64], gamma: f64) -> f64 {
    rewards.iter().rev().fold(0.0, |acc, r| r + gamma * acc)
}

/// The task-critic target `y_task = R + (1 − d) γ^n min_i Q_task^(i)(c', Ā')`, with
/// `chunk_discount` = γ^n over the chunk's span ([`span_discount`]).
///
/// `next_q_min` is the smaller of the two target task critics at the next context and the target
/// actor's chunk.
pub fn task_target(
    chunk_return: f64,
    terminated: bool,
    chunk_discount: f64,
    next_q_min: f64,
) -> f64 {
    let bootstrap = if terminated {
        0.0
    } else {
        chunk_discount * next_q_min
    };
    chunk_return + bootstrap
}

/// A target critic's value clipped to the range its critic can take (`TargetConfig::
/// task_value_range` / `ic_value_range`) before it is bootstrapped from. Not in eqs. (3)–(4):
/// this testbed's guard against a runaway critic ([`TargetConfig::return_range`]), which the
/// learner applies to every bootstrap of both targets ([`crate::refiner::clip_bootstraps`]).
pub fn clip_bootstrap(next_q_min: f64, range: [f64; 2]) -> f64 {
    next_q_min.clamp(range[0], range[1])
}

/// The intervention-censored target of eq. (3):
/// `y_ic = R − c_int m + (1 − d)(1 − m) γ^n min_i Q_ic^(i)(c', Ā')`, `chunk_discount` = γ^n as in
/// [`task_target`].
pub fn ic_target(
    chunk_return: f64,
    boundary: bool,
    intervention_cost: f64,
    terminated: bool,
    chunk_discount: f64,
    next_q_min: f64,
) -> f64 {
    let m = if boundary { 1.0 } else { 0.0 };
    let keep = if terminated { 0.0 } else { 1.0 - m };
    chunk_return - intervention_cost * m + keep * chunk_discount * next_q_min
}

/// The behaviour-cloning target of each step: the reference action where the policy acted, the
/// executed (corrected) action where the human did.
pub fn bc_targets<'a, A>(
    sources: &[ControlSource],
    reference: &'a [A],
    executed: &'a [A],
) -> Vec<&'a A> {
    sources
        .iter()
        .zip(reference.iter().zip(executed))
        .map(|(s, (r, e))| match s {
            ControlSource::Policy => r,
            ControlSource::Human => e,
        })
        .collect()
}

/// The squared-error behaviour-cloning loss of one chunk, `Σ_j Σ_d w_d (a_φ,j,d − a_bc,j,d)²`,
/// with `weights` = `w` per action dimension (all 1: `Σ_j ‖a_φ,j − a_bc,j‖²`).
pub fn bc_loss(actor: &[[f64; 7]], bc: &[&[f64; 7]], weights: &[f64; 7]) -> f64 {
    actor
        .iter()
        .zip(bc)
        .map(|(a, b)| {
            a.iter()
                .zip(b.iter())
                .zip(weights)
                .map(|((x, y), w)| w * (x - y).powi(2))
                .sum::<f64>()
        })
        .sum()
}

/// The IC hinge `ΔQ_ic = [min_i Q_ic(c, A_ref) − min_i Q_ic(c, A_φ)]_+`: positive only when the
/// actor's chunk is worth less than the reference under the IC critic.
pub fn ic_hinge(q_ic_reference_min: f64, q_ic_actor_min: f64) -> f64 {
    (q_ic_reference_min - q_ic_actor_min).max(0.0)
}

/// One sample's terms of the actor objective of eq. (4).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActorTerms {
    /// `L_bc` of the sample.
    pub bc_loss: f64,
    /// `min_i Q_task(c, A_φ)`.
    pub q_task_actor_min: f64,
    /// `ΔQ_ic` of the sample.
    pub ic_hinge: f64,
}

/// The actor loss of eq. (4) over a batch:
/// `λ_bc mean(L_bc) − λ_task mean(min Q_task(c, A_φ)) + λ_ic mean(ΔQ_ic)`; 0 for an empty batch.
pub fn actor_loss(terms: &[ActorTerms], config: &TargetConfig) -> f64 {
    if terms.is_empty() {
        return 0.0;
    }
    let n = terms.len() as f64;
    let mean = |f: fn(&ActorTerms) -> f64| terms.iter().map(f).sum::<f64>() / n;
    config.lambda_bc * mean(|t| t.bc_loss) - config.lambda_task * mean(|t| t.q_task_actor_min)
        + config.lambda_ic * mean(|t| t.ic_hinge)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::float_cmp)]
mod tests {
    use super::*;
    use ControlSource::{Human as H, Policy as P};

    const EPS: f64 = 1e-12;

    fn cfg() -> TargetConfig {
        TargetConfig::default()
    }

    #[test]
    fn bootstrapped_values_stay_in_the_reachable_range() {
        let c = cfg();
        assert_eq!(c.task_value_range(), [0.0, 1.0]);
        assert_eq!(c.ic_value_range(), [-1.0, 1.0]);
        assert_eq!(clip_bootstrap(3e11, c.task_value_range()), 1.0);
        assert_eq!(clip_bootstrap(-0.5, c.task_value_range()), 0.0);
        assert_eq!(clip_bootstrap(-0.5, c.ic_value_range()), -0.5);
        assert_eq!(
            clip_bootstrap(0.7, c.task_value_range()),
            0.7,
            "inside: unchanged"
        );
        // A diverged target critic cannot lift the target past one success.
        let y = task_target(
            0.0,
            false,
            c.chunk_discount(),
            clip_bootstrap(1e9, c.task_value_range()),
        );
        assert!(y <= 1.0 + EPS);
    }

    #[test]
    fn human_fraction_counts_human_steps() {
        assert_eq!(human_fraction(&[P; 10]), 0.0);
        assert_eq!(human_fraction(&[H, H, H, P, P, P, P, P, P, P]), 0.3);
        assert_eq!(human_fraction(&[H; 10]), 1.0);
        assert_eq!(human_fraction(&[]), 0.0);
    }

    #[test]
    fn boundary_is_a_policy_chunk_before_a_human_one() {
        let rho = cfg().human_threshold;
        assert!(boundary_mask(0.0, Some(1.0), rho));
        assert!(
            boundary_mask(0.4, Some(0.5), rho),
            "h_next = ρ counts as dominated"
        );
        assert!(
            !boundary_mask(0.5, Some(1.0), rho),
            "a half-human chunk is not mostly policy"
        );
        assert!(!boundary_mask(0.0, Some(0.4), rho));
        assert!(
            !boundary_mask(1.0, Some(1.0), rho),
            "inside an intervention"
        );
        assert!(!boundary_mask(0.0, None, rho), "no next chunk");
    }

    #[test]
    fn chunk_return_discounts_within_the_chunk() {
        let r = chunk_return(&[1.0, 0.0, 2.0], 0.5);
        assert!((r - (1.0 + 0.25 * 2.0)).abs() < EPS);
        assert_eq!(chunk_return(&[], 0.9), 0.0);
    }

    /// A policy chunk, then a human chunk that goes on to succeed (reward 1 at the end of the
    /// human chunk). The task target of the policy chunk bootstraps through the success; the IC
    /// target is R − c_int with no bootstrap.
    #[test]
    fn rescued_policy_chunk_is_censored_only_in_the_ic_target() {
        let c = cfg();
        let policy = [P; 10];
        let human = [H; 10];
        let m = boundary_mask(
            human_fraction(&policy),
            Some(human_fraction(&human)),
            c.human_threshold,
        );
        assert!(m);
        let r_policy = chunk_return(&[0.0; 10], c.gamma);
        // The next context's value: the human chunk's success, as a converged critic would have it.
        let q_next = chunk_return(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], c.gamma);
        let gk = c.chunk_discount();
        let y_task = task_target(r_policy, false, gk, q_next);
        let y_ic = ic_target(r_policy, m, c.intervention_cost, false, gk, q_next);
        assert!(
            (y_task - 0.99f64.powi(19)).abs() < EPS,
            "task target bootstraps: {y_task}"
        );
        assert!(
            (y_ic - (0.0 - 1.0)).abs() < EPS,
            "IC target is R − c_int: {y_ic}"
        );
    }

    /// A mostly human chunk (7 of 10 steps) is not a boundary even before another human chunk:
    /// both targets bootstrap; its BC targets follow each step's source.
    #[test]
    fn mostly_human_chunk_bootstraps_and_imitates_the_human_steps() {
        let c = cfg();
        let sources = [H, H, H, H, H, H, H, P, P, P];
        let h = human_fraction(&sources);
        assert!((h - 0.7).abs() < EPS);
        let m = boundary_mask(h, Some(1.0), c.human_threshold);
        assert!(!m);
        let gk = c.chunk_discount();
        let y_ic = ic_target(0.5, m, c.intervention_cost, false, gk, 2.0);
        let y_task = task_target(0.5, false, gk, 2.0);
        assert!((y_ic - y_task).abs() < EPS);
        assert!((y_task - (0.5 + gk * 2.0)).abs() < EPS);
        let reference: Vec<[f64; 7]> = (0..10).map(|i| [i as f64; 7]).collect();
        let executed: Vec<[f64; 7]> = (0..10).map(|i| [-(i as f64); 7]).collect();
        let bc = bc_targets(&sources, &reference, &executed);
        assert_eq!(bc[0], &executed[0]);
        assert_eq!(bc[6], &executed[6]);
        assert_eq!(bc[7], &reference[7]);
        assert!(
            (bc_loss(&reference, &bc, &c.bc_weights)
                - (0..7).map(|i| 7.0 * (2.0 * i as f64).powi(2)).sum::<f64>())
            .abs()
                < EPS
        );
    }

    /// Each dimension's squared error is scaled by its weight at every step of the chunk.
    #[test]
    fn the_bc_weights_scale_each_dimensions_error_at_every_step() {
        let actor = vec![[1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0]; 3];
        let target = [0.0; 7];
        let bc: Vec<&[f64; 7]> = vec![&target; 3];
        let w = [4.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.25];
        // 3 steps × (4 × 1² + 0.25 × 2²) = 3 × 5.
        assert!((bc_loss(&actor, &bc, &w) - 15.0).abs() < EPS);
        assert!((bc_loss(&actor, &bc, &[1.0; 7]) - 15.0).abs() < EPS);
        let w2 = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0];
        assert!((bc_loss(&actor, &bc, &w2) - 3.0).abs() < EPS);
    }

    /// A terminal chunk (the episode succeeded or failed inside it) never bootstraps, and a
    /// boundary at a terminal chunk still charges the cost.
    #[test]
    fn terminal_chunk_does_not_bootstrap() {
        let c = cfg();
        let gk = c.chunk_discount();
        assert_eq!(task_target(1.0, true, gk, 100.0), 1.0);
        assert_eq!(
            ic_target(1.0, false, c.intervention_cost, true, gk, 100.0),
            1.0
        );
        assert_eq!(
            ic_target(1.0, true, c.intervention_cost, true, gk, 100.0),
            0.0
        );
    }

    #[test]
    fn hinge_only_penalises_a_worse_actor() {
        assert_eq!(ic_hinge(1.0, 0.25), 0.75);
        assert_eq!(ic_hinge(0.25, 1.0), 0.0);
    }

    #[test]
    fn actor_loss_weights_the_three_terms() {
        let c = TargetConfig {
            lambda_bc: 2.0,
            lambda_task: 0.5,
            lambda_ic: 3.0,
            ..cfg()
        };
        let terms = [
            ActorTerms {
                bc_loss: 1.0,
                q_task_actor_min: 2.0,
                ic_hinge: 0.0,
            },
            ActorTerms {
                bc_loss: 3.0,
                q_task_actor_min: 0.0,
                ic_hinge: 1.0,
            },
        ];
        // 2·mean(1,3) − 0.5·mean(2,0) + 3·mean(0,1) = 4 − 0.5 + 1.5
        assert!((actor_loss(&terms, &c) - 5.0).abs() < EPS);
        assert_eq!(actor_loss(&[], &c), 0.0);
    }
}
