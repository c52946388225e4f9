//! The simulator is deterministic: the same start poses on fresh robots give bit-identical traces of a
//! whole full-task expert episode; a different seed gives a different trace.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests may unwrap

use std::sync::OnceLock;
use torl_sim::SimRobot;
use torl_sim::episode::{EpisodeResult, StepRecord, run_expert_episode};
use torl_sim::expert::ExpertConfig;
use torl_sim::scene::SceneConfig;
use torl_sim::task::Task;
use torl_sim::world::{ObjectState, StartPoses};

fn run_full(
    robot: &mut SimRobot,
    scene: &SceneConfig,
    seed: u64,
) -> (EpisodeResult, Vec<StepRecord>) {
    let starts = StartPoses::sample(scene, seed, 0);
    let mut trace = Vec::new();
    let result = run_expert_episode(
        robot,
        Task::Full,
        &ExpertConfig::default(),
        0,
        starts,
        &mut |r| trace.push(r.clone()),
    )
    .unwrap();
    (result, trace)
}

fn full_episode(scene: &SceneConfig, seed: u64) -> (EpisodeResult, Vec<StepRecord>) {
    let mut robot = SimRobot::new(scene, StartPoses::sample(scene, seed, 0)).unwrap();
    run_full(&mut robot, scene, seed)
}

/// The scene, loaded once: every run of this file must see the very same configuration.
fn scene() -> &'static SceneConfig {
    static SCENE: OnceLock<SceneConfig> = OnceLock::new();
    SCENE.get_or_init(|| SceneConfig::load_default().unwrap())
}

/// The reference: seed 7 on a fresh robot, computed once for all tests of this file.
fn reference() -> &'static (EpisodeResult, Vec<StepRecord>) {
    static REF: OnceLock<(EpisodeResult, Vec<StepRecord>)> = OnceLock::new();
    REF.get_or_init(|| full_episode(scene(), 7))
}

fn object_bits(o: &ObjectState) -> Vec<u64> {
    o.position_m
        .iter()
        .chain(&o.quaternion_xyzw)
        .chain([&o.speed_m_s, &o.tilt_rad])
        .map(|v| v.to_bits())
        .collect()
}

/// Every floating-point field of a record, as raw bits, in a fixed order.
fn float_bits(r: &StepRecord) -> Vec<u64> {
    let mut bits: Vec<u64> = [r.t_s, r.gripper_m, r.latch_angle_rad]
        .iter()
        .map(|v| v.to_bits())
        .collect();
    bits.extend(r.q_rad.iter().map(|v| v.to_bits()));
    bits.extend(
        r.ee_pose
            .position_m
            .iter()
            .chain(&r.ee_pose.quaternion_xyzw)
            .map(|v| v.to_bits()),
    );
    bits.extend(r.action.iter().map(|v| v.to_bits()));
    bits.extend(object_bits(&r.cup));
    bits.extend(object_bits(&r.egg));
    // The sensed tactile data (noise and drift come from the seed too).
    bits.extend(r.wrench.iter().flatten().map(|v| v.to_bits()));
    bits.extend(r.taxels_n.iter().flatten().map(|v| v.to_bits()));
    bits
}

fn assert_identical(a: &(EpisodeResult, Vec<StepRecord>), b: &(EpisodeResult, Vec<StepRecord>)) {
    let ((ra, a), (rb, b)) = (a, b);
    assert_eq!(
        a.len(),
        b.len(),
        "the two runs took different numbers of steps"
    );
    for (x, y) in a.iter().zip(b) {
        let first = float_bits(x)
            .iter()
            .zip(float_bits(y))
            .position(|(p, q)| *p != q);
        assert!(
            first.is_none(),
            "step {}: float field #{} differs:\n{x:?}\n{y:?}",
            x.step,
            first.unwrap_or(0)
        );
        // The non-float fields too (stage labels, flags, contacts, limit events).
        assert_eq!(
            (x.episode, x.step, &x.stage, &x.limits),
            (y.episode, y.step, &y.stage, &y.limits)
        );
        assert_eq!(
            (x.egg_broken, x.latch_locked, x.pads_on),
            (y.egg_broken, y.latch_locked, y.pads_on),
            "step {}",
            x.step
        );
    }
    assert_eq!(ra.outcome, rb.outcome);
    assert_eq!(
        (ra.duration_s.to_bits(), ra.egg_peak_force_n.to_bits()),
        (rb.duration_s.to_bits(), rb.egg_peak_force_n.to_bits())
    );
}

#[test]
fn same_start_poses_give_bit_identical_traces() {
    let scene = scene();
    let reference = reference();
    let (r, trace) = reference;
    println!(
        "seed 7: {:?} after {:.2} s ({} steps), peak egg force {:.3} N",
        r.outcome, r.duration_s, r.steps, r.egg_peak_force_n
    );
    assert!(trace.len() > 100, "only {} steps", trace.len());
    assert_identical(reference, &full_episode(scene, 7));
}

/// Reusing a robot (`reset` between episodes) must not leak state from the previous episode.
#[test]
fn a_reused_robot_gives_the_same_trace_as_a_fresh_one() {
    let scene = scene();
    let starts = StartPoses::sample(scene, 8, 0);
    let mut robot = SimRobot::new(scene, starts).unwrap();
    run_expert_episode(
        &mut robot,
        Task::Cup,
        &ExpertConfig::default(),
        0,
        starts,
        &mut |_| {},
    )
    .unwrap();
    assert_identical(reference(), &run_full(&mut robot, scene, 7));
}

#[test]
fn a_different_seed_gives_a_different_trace() {
    let scene = scene();
    assert_ne!(
        StartPoses::sample(scene, 7, 0),
        StartPoses::sample(scene, 8, 0)
    );
    let (_, a) = reference();
    let (_, b) = full_episode(scene, 8);
    let same = a.len() == b.len()
        && a.iter()
            .zip(&b)
            .all(|(x, y)| float_bits(x) == float_bits(y));
    assert!(!same, "seeds 7 and 8 gave the same trace");
    assert_ne!(
        float_bits(&a[0]),
        float_bits(&b[0]),
        "the first records of seeds 7 and 8 agree"
    );
}
