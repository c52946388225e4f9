//! A chunk the time limit cut off is stored truncated and not terminated (as the episodes seal it:
//! `seal_episode` on the rig, the sim episode's end). Through the learner's own path (replay →
//! batch → [`Refiner::update`]) its critic target still bootstraps from its next context; a
//! terminated chunk's does not.

#![allow(clippy::unwrap_used, clippy::float_cmp, missing_docs)]

use torl_hw::types::ControlSource;
use torl_rl::Device;
use torl_rl::config::TargetConfig;
use torl_rl::context::ActionScale;
use torl_rl::refiner::{Batch, IcMode, Refiner, RefinerConfig};
use torl_rl::replay::{ChunkTransition, Replay};
use torl_rl::targets;

const C: usize = 6;
const K: usize = 10;
const ROWS: usize = 4;

fn config() -> RefinerConfig {
    RefinerConfig {
        context_dim: C,
        action_dim: K * 7,
        hidden: 16,
        actor_layers: 2,
        critic_layers: 2,
        ic: IcMode::On,
        seed: 3,
        // Wide enough that no value of the fresh critics is clipped: the bootstrap shows as is.
        targets: TargetConfig {
            return_range: [-100.0, 100.0],
            ..TargetConfig::default()
        },
        ..RefinerConfig::default()
    }
}

/// The last chunk of an episode that ended without reward; `context` and `next_context` differ.
fn last_chunk(terminated: bool, truncated: bool) -> ChunkTransition {
    ChunkTransition {
        episode: 0,
        chunk: 0,
        context: vec![-0.4; C],
        reference: vec![[0.001; 7]; K],
        executed: vec![[0.002; 7]; K],
        proprio: vec![0.0; 7],
        wrench: [0.0; 12],
        wrench_history: vec![[0.0; 12]; K],
        predicted_wrench: vec![[0.0; 12]; K],
        rewards: vec![0.0; K],
        terminated,
        truncated,
        next_context: vec![0.7, -0.2, 0.9, 0.1, -0.8, 0.5],
        sources: vec![ControlSource::Policy; K],
    }
}

/// The learner's batch of `ROWS` copies of the replay's only chunk.
fn batch_of(chunk: ChunkTransition, cfg: &RefinerConfig) -> Batch {
    let mut replay = Replay::new();
    replay.push(chunk).unwrap();
    let mut b = Batch::zeros(ROWS, C, K * 7);
    replay
        .fill_batch(&[0; ROWS], &ActionScale::default(), &cfg.targets, &mut b)
        .unwrap();
    b
}

/// `min Q_task(c, π(c))` of a fresh refiner (whose target networks are its online ones).
fn value(r: &Refiner, context: &[f32]) -> f64 {
    let a = r.act(context).unwrap();
    f64::from(r.q_task(context, &a).unwrap()[0])
}

#[test]
fn a_truncated_chunk_bootstraps_from_its_next_context() {
    let cfg = config();
    let chunk = last_chunk(false, true);
    let (context, next) = (chunk.context.clone(), chunk.next_context.clone());
    let batch = batch_of(chunk, &cfg);
    assert_eq!(
        batch.terminated,
        vec![0.0; ROWS],
        "truncated is not terminal"
    );
    assert_eq!(&batch.next_context[..C], next.as_slice());
    let mut r = cfg.init(&Device::flex());
    let (q_next, q_here) = (value(&r, &next), value(&r, &context));
    assert!(
        q_next.abs() > 1e-3 && (q_next - q_here).abs() > 1e-4,
        "the test needs a visible bootstrap: Q(c') = {q_next}, Q(c) = {q_here}"
    );
    let gk = cfg.targets.chunk_discount();
    let want = targets::task_target(
        0.0,
        false,
        gk,
        targets::clip_bootstrap(q_next, cfg.targets.task_value_range()),
    );
    let got = f64::from(r.update(&batch).unwrap().y_task_mean);
    assert!(
        (got - want).abs() < 1e-5,
        "y_task {got}, want γ^K Q(c') = {want}"
    );
}

#[test]
fn a_terminated_chunk_does_not_bootstrap() {
    let cfg = config();
    let chunk = last_chunk(true, false);
    let next = chunk.next_context.clone();
    let batch = batch_of(chunk, &cfg);
    assert_eq!(batch.terminated, vec![1.0; ROWS]);
    let mut r = cfg.init(&Device::flex());
    assert!(value(&r, &next).abs() > 1e-3, "a bootstrap would show");
    let got = r.update(&batch).unwrap().y_task_mean;
    assert_eq!(got, 0.0, "y_task is the chunk return alone");
}
