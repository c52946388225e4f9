//! The paper's credit-assignment argument on a tiny deterministic chain. At the contact state
//! the policy either acts well (and succeeds) or badly. After a bad chunk a human takes over and
//! the episode still succeeds. The standard task critic learns that the bad chunk is worth almost
//! as much as the good one, because success was reached after the rescue. The intervention-censored
//! critic does not bootstrap across the boundary and charges the intervention cost, so it ranks the
//! rescued chunk far below.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests may unwrap

use burn::tensor::Device;
use torl_hw::types::ControlSource;
use torl_rl::config::TargetConfig;
use torl_rl::refiner::{Batch, IcMode, RefinerConfig};
use torl_rl::targets::{boundary_mask, chunk_return, human_fraction, span_discount};

const C: usize = 4;
const A: usize = 2;
const CONTACT: usize = 0;
const RESCUE: usize = 1;
const DONE: usize = 2;
const GOOD: [f32; A] = [1.0, 1.0];
const BAD: [f32; A] = [-1.0, -1.0];
const HUMAN: [f32; A] = [0.5, -0.5];
const REFERENCE: [f32; A] = [0.0, 0.0];

fn state(i: usize) -> [f32; C] {
    let mut s = [0.0; C];
    s[i] = 1.0;
    s[C - 1] = 1.0; // bias input
    s
}

/// One stored chunk of the chain.
struct Chunk {
    at: usize,
    action: [f32; A],
    sources: Vec<ControlSource>,
    rewards: Vec<f64>,
    terminated: bool,
    next: usize,
    next_sources: Option<Vec<ControlSource>>,
}

fn chain(k: usize) -> Vec<Chunk> {
    let success = {
        let mut r = vec![0.0; k];
        r[k - 1] = 1.0;
        r
    };
    vec![
        // A good policy chunk: success.
        Chunk {
            at: CONTACT,
            action: GOOD,
            sources: vec![ControlSource::Policy; k],
            rewards: success.clone(),
            terminated: true,
            next: DONE,
            next_sources: None,
        },
        // A bad policy chunk: no reward, abnormal contact, and the next chunk is the human's.
        Chunk {
            at: CONTACT,
            action: BAD,
            sources: vec![ControlSource::Policy; k],
            rewards: vec![0.0; k],
            terminated: false,
            next: RESCUE,
            next_sources: Some(vec![ControlSource::Human; k]),
        },
        // The human's rescue: success.
        Chunk {
            at: RESCUE,
            action: HUMAN,
            sources: vec![ControlSource::Human; k],
            rewards: success,
            terminated: true,
            next: DONE,
            next_sources: None,
        },
    ]
}

/// A batch that repeats the chain's chunks, with returns and masks from the pure functions.
fn batch(targets: &TargetConfig, copies: usize) -> Batch {
    let chunks = chain(targets.chunk_len);
    let mut b = Batch::zeros(chunks.len() * copies, C, A);
    for (i, c) in (0..copies).flat_map(|_| chunks.iter()).enumerate() {
        let human = c.sources.iter().all(|s| *s == ControlSource::Human);
        b.context[i * C..(i + 1) * C].copy_from_slice(&state(c.at));
        b.next_context[i * C..(i + 1) * C].copy_from_slice(&state(c.next));
        b.a_data[i * A..(i + 1) * A].copy_from_slice(&c.action);
        b.a_ref[i * A..(i + 1) * A].copy_from_slice(&REFERENCE);
        b.a_bc[i * A..(i + 1) * A].copy_from_slice(if human { &c.action } else { &REFERENCE });
        b.ret[i] = chunk_return(&c.rewards, targets.gamma) as f32;
        b.discount[i] = span_discount(targets.gamma, c.rewards.len()) as f32;
        b.terminated[i] = if c.terminated { 1.0 } else { 0.0 };
        let h_next = c.next_sources.as_deref().map(human_fraction);
        let m = boundary_mask(human_fraction(&c.sources), h_next, targets.human_threshold);
        b.boundary[i] = if m { 1.0 } else { 0.0 };
    }
    b
}

#[test]
fn task_critic_over_credits_the_rescued_chunk_and_the_ic_critic_does_not() {
    let config = RefinerConfig {
        context_dim: C,
        action_dim: A,
        hidden: 32,
        actor_layers: 2,
        critic_layers: 2,
        tau: 0.05,
        actor_lr: 1e-3,
        critic_lr: 1e-3,
        ic: IcMode::On,
        seed: 5,
        ..RefinerConfig::default()
    };
    let targets = config.targets.clone();
    let mut refiner = config.init(&Device::flex());
    let b = batch(&targets, 16);
    assert_eq!(
        &b.boundary[..3],
        &[0.0, 1.0, 0.0],
        "only the rescued policy chunk is a boundary"
    );
    for _ in 0..1500 {
        refiner.update(&b).unwrap();
    }
    let contact = state(CONTACT);
    let both = [contact, contact].concat();
    let actions = [GOOD, BAD].concat();
    let q_task = refiner.q_task(&both, &actions).unwrap();
    let q_ic = refiner.q_ic(&both, &actions).unwrap();
    let (task_gap, ic_gap) = (q_task[0] - q_task[1], q_ic[0] - q_ic[1]);
    eprintln!(
        "Q_task good {:.3} bad {:.3}; Q_ic good {:.3} bad {:.3}",
        q_task[0], q_task[1], q_ic[0], q_ic[1]
    );
    // The exact values: good = γ^(K-1); task(bad) = γ^K · γ^(K-1); ic(bad) = −c_int.
    let g = targets.gamma as f32;
    let good = g.powi(targets.chunk_len as i32 - 1);
    assert!(
        (q_task[0] - good).abs() < 0.1,
        "Q_task(good) = {}",
        q_task[0]
    );
    assert!(
        q_task[1] > 0.6,
        "the task critic credits the rescued chunk: {}",
        q_task[1]
    );
    assert!(task_gap < 0.3, "task critic gap {task_gap}");
    assert!(q_ic[1] < -0.7, "IC critic: rescued chunk worth {}", q_ic[1]);
    assert!(ic_gap > 1.4, "IC critic gap {ic_gap}");
}
