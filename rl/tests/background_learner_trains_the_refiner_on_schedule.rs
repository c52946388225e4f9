//! The rig's learner: the real refiner on its own thread. The control side hands over chunks and
//! picks up actors; at the end of a run the learner has taken exactly the steps the schedule owes,
//! its published actors carry the due step counts, and the weights have moved.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests may unwrap

use std::time::{Duration, Instant};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use torl_hw::types::ControlSource;
use torl_rl::Device;
use torl_rl::background::{BackgroundLearner, Finish, RefinerLearner, Schedule};
use torl_rl::context::ActionScale;
use torl_rl::refiner::RefinerConfig;
use torl_rl::replay::{ChunkTransition, Replay};

const C: usize = 6;
const K: usize = 10;

fn chunk(episode: u64, chunk: u64, success: bool) -> ChunkTransition {
    let mut rewards = vec![0.0; K];
    rewards[K - 1] = if success { 1.0 } else { 0.0 };
    let x = (episode * 7 + chunk) as f32 * 0.1;
    ChunkTransition {
        episode,
        chunk,
        context: vec![x.sin(); C],
        reference: vec![[0.001; 7]; K],
        executed: vec![[0.002; 7]; K],
        proprio: vec![0.0; 7],
        wrench: [0.0; 12],
        wrench_history: vec![[0.0; 12]; K],
        predicted_wrench: vec![[0.0; 12]; K],
        rewards,
        terminated: success,
        truncated: false,
        next_context: vec![x.cos(); C],
        sources: vec![ControlSource::Policy; K],
    }
}

#[test]
fn background_learner_trains_the_refiner_on_schedule() {
    let config = RefinerConfig {
        context_dim: C,
        action_dim: K * 7,
        hidden: 16,
        actor_layers: 2,
        critic_layers: 2,
        ..Default::default()
    };
    let device = Device::flex();
    let refiner = config.init(&device);
    let probe = vec![0.3; C];
    let before = refiner.act(&probe).unwrap();
    let learner = RefinerLearner::new(
        refiner,
        Replay::new(),
        8,
        ActionScale::default(),
        Box::new(ChaCha8Rng::seed_from_u64),
    );
    let schedule = Schedule {
        utd: 2,
        warmup_chunks: 12,
        warmup_updates: 20,
        snapshot_every: 10,
    };
    let bg = BackgroundLearner::spawn(learner, schedule).unwrap();
    let mut published = Vec::new();
    for episode in 0..6u64 {
        for c in 0..4u64 {
            bg.push(chunk(episode, c, c == 3 && episode % 2 == 0))
                .unwrap();
            published.extend(bg.latest());
        }
    }
    let owed = schedule.owed(24);
    assert_eq!(owed, 20 + 2 * 12);
    // The last snapshot the schedule makes due by then (steps 20, 30, 40 of 44).
    let last_due = (1..=owed)
        .filter(|s| schedule.snapshot_due(*s))
        .max()
        .unwrap();
    assert_eq!(last_due, 40);
    let t0 = Instant::now();
    while published.last().map(|p| p.learner_step) != Some(last_due) {
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "no actor of step {last_due} published; got {:?}",
            published.iter().map(|p| p.learner_step).collect::<Vec<_>>()
        );
        published.extend(bg.latest());
        std::thread::sleep(Duration::from_millis(5));
    }
    let learner = bg.finish(Finish::Drain).unwrap();
    assert_eq!(learner.replay.len(), 24);
    assert_eq!(
        learner.refiner.learner_step(),
        owed,
        "every owed step taken"
    );
    assert!(!published.is_empty());
    for p in &published {
        assert!(schedule.snapshot_due(p.learner_step), "{}", p.learner_step);
        assert_eq!(p.actor.learner_step(), p.learner_step);
    }
    let steps: Vec<u64> = published.iter().map(|p| p.learner_step).collect();
    assert!(
        steps.windows(2).all(|w| w[0] < w[1]),
        "newer actors come later: {steps:?}"
    );
    let after = learner.refiner.act(&probe).unwrap();
    assert_ne!(before, after, "the actor never moved");
    let last = published.last().unwrap().actor.act(&probe).unwrap();
    assert_ne!(before, last, "the published actor is a trained one");
}
