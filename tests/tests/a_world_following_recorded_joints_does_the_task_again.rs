//! The world behind an emulated rig (`torl_sim::follower`): a world whose arm follows nothing but
//! the joint trajectory of an expert's successful sim episode, interpolated between its 20 Hz
//! samples as an emulated arm's 1 ms feedback would be, moves the objects the same way — the latch
//! is flipped and locked, the cup goes into its holder — and its pads feel the grasp.

#![allow(clippy::unwrap_used)]

use torl_hw::types::ARM_DOF;
use torl_sim::SimRobot;
use torl_sim::episode::run_expert_episode;
use torl_sim::expert::ExpertConfig;
use torl_sim::follower::{ArmSample, WorldFollower};
use torl_sim::scene::SceneConfig;
use torl_sim::task::{Outcome, Phase, Task};
use torl_sim::world::StartPoses;

/// The arm's measured joints and gripper at every control step of an expert episode, with times.
fn recorded(task: Task, scene: &SceneConfig) -> Vec<(f64, [f64; ARM_DOF], f64)> {
    let mut robot = SimRobot::new(scene, StartPoses::nominal(scene)).unwrap();
    let mut samples = Vec::new();
    let r = run_expert_episode(
        &mut robot,
        task,
        &ExpertConfig::default(),
        0,
        StartPoses::nominal(scene),
        &mut |rec| samples.push((rec.t_s, rec.q_rad, rec.gripper_m)),
    )
    .unwrap();
    assert_eq!(r.outcome, Outcome::Success, "the expert's own episode");
    samples
}

/// Follows `samples` linearly interpolated at 1 ms; returns the verdict and the largest pad
/// normal force sensed, N.
fn follow(
    task: Task,
    scene: &SceneConfig,
    samples: &[(f64, [f64; ARM_DOF], f64)],
) -> (Outcome, f64, Vec<Phase>) {
    let at = |i: usize| ArmSample {
        q_rad: samples[i].1,
        qd_rad_s: [0.0; ARM_DOF],
        gripper_m: samples[i].2,
    };
    let mut f = WorldFollower::new(scene, task, StartPoses::nominal(scene), &at(0), 0.0).unwrap();
    let (mut peak_n, mut phases) = (0.0_f64, vec![f.stage().phase]);
    for w in 0..samples.len() - 1 {
        let ((t0, q0, g0), (t1, q1, g1)) = (samples[w], samples[w + 1]);
        let n = ((t1 - t0) / 1e-3).round() as usize;
        for k in 1..=n {
            let a = k as f64 / n as f64;
            let mut arm = ArmSample {
                q_rad: q0,
                qd_rad_s: [0.0; ARM_DOF],
                gripper_m: g0 + a * (g1 - g0),
            };
            for j in 0..ARM_DOF {
                arm.q_rad[j] = q0[j] + a * (q1[j] - q0[j]);
                arm.qd_rad_s[j] = (q1[j] - q0[j]) / (t1 - t0);
            }
            f.follow(t0 + a * (t1 - t0), &arm);
            if let Some(frame) = f.take_frame() {
                peak_n = peak_n.max(frame.wrench[2]).max(frame.wrench[8]);
            }
        }
        if phases.last() != Some(&f.stage().phase) {
            phases.push(f.stage().phase);
        }
    }
    // The sim episode ended when the monitor decided; give the follower's slightly lagging world
    // a moment at the last pose to come to the same decision.
    let (t_end, ..) = samples[samples.len() - 1];
    let last = at(samples.len() - 1);
    for k in 1..=1000 {
        f.follow(t_end + k as f64 * 1e-3, &last);
    }
    (f.judge(), peak_n, phases)
}

#[test]
fn the_latch_is_flipped_and_locked_by_the_recorded_joints_alone() {
    let scene = SceneConfig::load_default().unwrap();
    let samples = recorded(Task::Latch, &scene);
    let (outcome, peak_n, phases) = follow(Task::Latch, &scene, &samples);
    assert_eq!(outcome, Outcome::Success, "stages seen: {phases:?}");
    assert!(
        phases.contains(&Phase::Flip) && phases.contains(&Phase::Lock),
        "{phases:?}"
    );
    assert!(peak_n > 0.5, "the pads felt the handle: {peak_n} N");
}

#[test]
fn the_cup_is_carried_into_its_holder_by_the_recorded_joints_alone() {
    let scene = SceneConfig::load_default().unwrap();
    let samples = recorded(Task::Cup, &scene);
    let (outcome, peak_n, phases) = follow(Task::Cup, &scene, &samples);
    assert_eq!(outcome, Outcome::Success, "stages seen: {phases:?}");
    assert!(phases.contains(&Phase::Insert), "{phases:?}");
    assert!(peak_n > 1.0, "the pads felt the grasp: {peak_n} N");
}

#[test]
fn an_arm_that_never_closes_its_gripper_leaves_the_cup_where_it_was() {
    let scene = SceneConfig::load_default().unwrap();
    let mut samples = recorded(Task::Cup, &scene);
    let open = samples[0].2;
    for s in &mut samples {
        s.2 = open;
    }
    let (outcome, peak_n, _) = follow(Task::Cup, &scene, &samples);
    assert_ne!(outcome, Outcome::Success);
    assert!(peak_n < 0.5, "nothing was squeezed: {peak_n} N");
}

#[test]
fn the_egg_is_carried_and_seated_by_the_recorded_joints_alone() {
    let scene = SceneConfig::load_default().unwrap();
    let samples = recorded(Task::Egg, &scene);
    let (outcome, peak_n, phases) = follow(Task::Egg, &scene, &samples);
    assert_eq!(outcome, Outcome::Success, "stages seen: {phases:?}");
    assert!(phases.contains(&Phase::Place), "{phases:?}");
    assert!(peak_n > 0.5, "the pads felt the egg: {peak_n} N");
}
