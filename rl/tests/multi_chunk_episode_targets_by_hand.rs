//! One rescued episode of five stored chunks, with every number the learner derives from it
//! (returns, spans, boundary mask, BC targets, both critics' targets) worked out by hand, γ = 0.99,
//! K = 10:
//!
//! | chunk | sources | span (steps) | note |
//! |---|---|---|---|
//! | 0 | P×10 | 10 | |
//! | 1 | P×7 + H×3 | 10 | the operator takes over at its 8th step: h = 0.3, still mostly policy |
//! | 2 | H×10 | 10 | |
//! | 3 | H×10 | 25 | the correction leaves the window for 15 steps before chunk 4 |
//! | 4 | H×4 + 6 holds | 4 | the episode succeeds at its 4th step (reward 1 there) |
//!
//! Chunk 1 is the only boundary (mostly policy, followed by an intervention-dominated chunk).

#![allow(clippy::unwrap_used)] // tests may unwrap

use torl_hw::types::ControlSource::{self, Human as H, Policy as P};
use torl_rl::config::TargetConfig;
use torl_rl::context::ActionScale;
use torl_rl::refiner::Batch;
use torl_rl::replay::{ChunkTransition, Replay};
use torl_rl::targets::{ic_target, task_target};

const K: usize = 10;

fn chunk(index: u64, sources: Vec<ControlSource>, span: usize, success: bool) -> ChunkTransition {
    let mut rewards = vec![0.0; span];
    if success {
        rewards[span - 1] = 1.0;
    }
    // Reference +1 mm in x each step; the human's steps go −1 mm.
    let reference = vec![[0.001, 0.0, 0.0, 0.0, 0.0, 0.0, 0.03]; K];
    let executed = sources
        .iter()
        .map(|s| match s {
            P => [0.001, 0.0, 0.0, 0.0, 0.0, 0.0, 0.03],
            H => [-0.001, 0.0, 0.0, 0.0, 0.0, 0.0, 0.03],
        })
        .collect();
    ChunkTransition {
        episode: 7,
        chunk: index,
        context: vec![index as f32; 3],
        reference,
        executed,
        proprio: vec![0.0; 7],
        wrench: [0.0; 12],
        wrench_history: Vec::new(),
        predicted_wrench: Vec::new(),
        rewards,
        terminated: success,
        truncated: false,
        next_context: vec![index as f32 + 1.0; 3],
        sources,
    }
}

fn episode() -> Replay {
    let mixed: Vec<ControlSource> = [[P; 7].as_slice(), [H; 3].as_slice()].concat();
    let last: Vec<ControlSource> = [[H; 4].as_slice(), [P; 6].as_slice()].concat();
    let mut r = Replay::new();
    for c in [
        chunk(0, vec![P; K], 10, false),
        chunk(1, mixed, 10, false),
        chunk(2, vec![H; K], 10, false),
        chunk(3, vec![H; K], 25, false),
        chunk(4, last, 4, true),
    ] {
        r.push(c).unwrap();
    }
    r
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-9
}

#[test]
fn returns_spans_and_the_boundary_follow_the_hand_computation() {
    let r = episode();
    let cfg = TargetConfig::default();
    let got: Vec<_> = (0..5).map(|i| r.get(i, &cfg).unwrap()).collect();
    let boundary: Vec<bool> = got.iter().map(|s| s.boundary).collect();
    assert_eq!(boundary, [false, true, false, false, false]);
    // R = Σ γ^j r_j over the span: only the last chunk earns, 0.99³ = 0.970299.
    for s in &got[..4] {
        assert_eq!(s.chunk_return, 0.0);
    }
    assert!(close(got[4].chunk_return, 0.970299));
    // γ^span: 0.99¹⁰ = 0.904382075008804, 0.99²⁵ = 0.777821359399147, 0.99⁴ = 0.96059601.
    let want = [
        0.904_382_075_008_804_4,
        0.904_382_075_008_804_4,
        0.904_382_075_008_804_4,
        0.777_821_359_399_146_7,
        0.960_596_01,
    ];
    for (s, w) in got.iter().zip(want) {
        assert!(close(s.discount, w), "{} vs {w}", s.discount);
    }
}

/// With next values those of a converged task critic (the discounted success, back from the
/// end: V4 = 0.99³, V3 = 0.99²⁸, V2 = 0.99³⁸, V1 = 0.99⁴⁸), the boundary chunk's task target is
/// 0.99⁴⁸ = 0.617290140942288, its IC target is 0 − c_int = −1 with no bootstrap, and every other
/// chunk's two targets agree.
#[test]
fn the_boundary_chunk_alone_is_censored_in_the_ic_target() {
    let r = episode();
    let cfg = TargetConfig::default();
    let v = [
        0.682_554_595_010_387_1, // V2 = 0.99^38
        0.754_719_287_203_632_6, // V3 = 0.99^28
        0.970_299,               // V4 = 0.99^3
    ];
    let next = [0.617_290_140_942_288, v[0], v[1], v[2], 0.0];
    let mut task = Vec::new();
    let mut ic = Vec::new();
    for (i, q_next) in next.iter().enumerate() {
        let s = r.get(i, &cfg).unwrap();
        let d = s.transition.terminated;
        task.push(task_target(s.chunk_return, d, s.discount, *q_next));
        ic.push(ic_target(
            s.chunk_return,
            s.boundary,
            cfg.intervention_cost,
            d,
            s.discount,
            *q_next,
        ));
    }
    let want_task = [
        0.558_266_138_547_863_7, // V0 = 0.99^58
        0.617_290_140_942_288,   // V1 = 0.99^48
        v[0],
        v[1],
        0.970_299,
    ];
    for (got, want) in task.iter().zip(want_task) {
        assert!(close(*got, want), "task {got} vs {want}");
    }
    assert!(close(ic[1], -1.0), "boundary: {}", ic[1]);
    for i in [0, 2, 3, 4] {
        assert!(close(ic[i], task[i]), "chunk {i}: {} vs {}", ic[i], task[i]);
    }
}

/// The batch carries the same numbers, and each step's BC target follows its source: the
/// reference's +1 mm on policy steps, the human's −1 mm on human steps (normalised by the
/// 20 mm per-step limit: ±0.05).
#[test]
fn the_batch_carries_the_spans_and_per_step_bc_targets() {
    let r = episode();
    let cfg = TargetConfig::default();
    let mut b = Batch::zeros(5, 3, K * 7);
    r.fill_batch(&[0, 1, 2, 3, 4], &ActionScale::default(), &cfg, &mut b)
        .unwrap();
    assert_eq!(b.boundary, vec![0.0, 1.0, 0.0, 0.0, 0.0]);
    assert_eq!(b.terminated, vec![0.0, 0.0, 0.0, 0.0, 1.0]);
    assert!((f64::from(b.discount[3]) - 0.777_821_359_399_146_7).abs() < 1e-7);
    assert!((f64::from(b.ret[4]) - 0.970_299).abs() < 1e-7);
    let row1 = &b.a_bc[K * 7..2 * K * 7];
    for j in 0..K {
        let want = if j < 7 { 0.05 } else { -0.05 };
        assert!(
            (row1[j * 7] - want).abs() < 1e-6,
            "step {j}: {}",
            row1[j * 7]
        );
    }
}
