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
use torl_sim::scene::{SceneConfig, ServoFeedForward};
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

/// The simulator's own joint targets and gripper command at every control step of an expert Latch
/// episode, with the pads' true wrench after the step.
struct Commanded {
    t_s: f64,
    q_target_rad: [f64; ARM_DOF],
    gripper_command_m: f64,
    wrench: [[f64; 6]; 2],
}

fn commanded_latch_episode(scene: &SceneConfig) -> Vec<Commanded> {
    use torl_hw::robot::Robot;
    use torl_hw::types::Pose;
    use torl_sim::expert::Expert;
    use torl_sim::robot::CONTROL_PERIOD_S;
    use torl_sim::task::{Progress, TaskMonitor};

    let mut robot = SimRobot::new(scene, StartPoses::nominal(scene)).unwrap();
    robot.configure().unwrap();
    robot.activate().unwrap();
    let tcp = Pose::from_isometry(&robot.world().tcp_pose());
    let mut expert = Expert::new(ExpertConfig::default(), scene, Task::Latch, &tcp, 0.06);
    let mut monitor = TaskMonitor::new(Task::Latch);
    let mut steps = Vec::new();
    'run: while !expert.finished() {
        let state = robot.world().state();
        for action in expert.chunk(&state) {
            robot.write(&action).unwrap();
            let q_target_rad = *robot.commander().q_target();
            robot.advance(CONTROL_PERIOD_S).unwrap();
            let pads = robot.world().pads();
            steps.push(Commanded {
                t_s: robot.world().time_s(),
                q_target_rad,
                gripper_command_m: action.gripper_m,
                wrench: [pads.true_wrench(0), pads.true_wrench(1)],
            });
            if let Progress::Done(outcome) = monitor.update(&robot.world().state(), scene) {
                assert_eq!(outcome, Outcome::Success, "the expert's own episode");
                break 'run;
            }
        }
    }
    steps
}

/// Follows `steps` as the sim's servo drives its motors (each control period's segment at the
/// physics step, with the segment's velocity to the period's end; the gripper ramping to the
/// command at the scene's speed); the pads' true wrench after each step, and the verdict.
fn follow_commanded(scene: &SceneConfig, steps: &[Commanded]) -> (Vec<[[f64; 6]; 2]>, Outcome) {
    let q0 = scene.arm.q_initial_rad;
    let first = ArmSample {
        q_rad: q0,
        qd_rad_s: [0.0; ARM_DOF],
        gripper_m: scene.gripper.initial_opening_m,
    };
    let mut f =
        WorldFollower::new(scene, Task::Latch, StartPoses::nominal(scene), &first, 0.0).unwrap();
    let dt = scene.physics.dt_s;
    let (mut q_from, mut ramp_m, mut t0) = (q0, first.gripper_m, 0.0);
    let mut felt = Vec::new();
    for s in steps {
        let n = ((s.t_s - t0) / dt).round() as usize;
        for k in 1..=n {
            let a = k as f64 / n as f64;
            let max_step = scene.gripper.speed_m_s * dt;
            ramp_m += (s.gripper_command_m - ramp_m).clamp(-max_step, max_step);
            let arm = ArmSample {
                q_rad: std::array::from_fn(|j| q_from[j] + a * (s.q_target_rad[j] - q_from[j])),
                qd_rad_s: std::array::from_fn(|j| (s.q_target_rad[j] - q_from[j]) / (s.t_s - t0)),
                gripper_m: ramp_m,
            };
            f.follow(t0 + k as f64 * dt, &arm);
        }
        (q_from, t0) = (s.q_target_rad, s.t_s);
        let pads = f.world().pads();
        felt.push([pads.true_wrench(0), pads.true_wrench(1)]);
    }
    (felt, f.judge())
}

/// With the `through_period` servo rule, the simulator's servo and the follower's are one model: a
/// world whose arm follows the sim's joint targets as the sim's servo does feels, on every step of
/// a Latch episode, exactly the pad forces the sim felt (docs/contact-sim.md §2.1).
#[test]
fn following_the_sims_joint_targets_reproduces_its_pad_forces() {
    let mut scene = SceneConfig::load_default().unwrap();
    scene.tactile.sensor = torl_sim::tactile::sensor::SensorConfig::ideal();
    scene.arm.servo_feedforward = ServoFeedForward::ThroughPeriod;
    let steps = commanded_latch_episode(&scene);
    let (felt, verdict) = follow_commanded(&scene, &steps);
    for (s, followed) in steps.iter().zip(&felt) {
        for (sim, followed) in s.wrench.iter().zip(followed) {
            for (a, b) in sim.iter().zip(followed) {
                assert!(
                    (a - b).abs() < 1e-9,
                    "t = {:.3} s: sim {sim:?}, follower {followed:?}",
                    s.t_s
                );
            }
        }
    }
    let dragging = steps.iter().filter(|s| s.wrench[1][0].abs() > 0.5).count();
    assert!(dragging > 10, "the pads never dragged the handle");
    assert_eq!(verdict, Outcome::Success);
}

/// The default servo rule brakes the arm for one physics step every control period, and the
/// dragged handle's shear shows it: the follower, driven by the same targets without the brake,
/// feels a shear that differs from the sim's by newtons (why a stage estimator trained on the
/// default's pads does not transfer to the rig, docs/contact-sim.md §2.1).
#[test]
fn the_default_servo_rule_brakes_where_the_follower_does_not() {
    let mut scene = SceneConfig::load_default().unwrap();
    scene.tactile.sensor = torl_sim::tactile::sensor::SensorConfig::ideal();
    assert_eq!(
        scene.arm.servo_feedforward,
        ServoFeedForward::DropAtPeriodEnd
    );
    let steps = commanded_latch_episode(&scene);
    let (felt, _) = follow_commanded(&scene, &steps);
    let gap_n = steps
        .iter()
        .zip(&felt)
        .map(|(s, f)| (s.wrench[1][0] - f[1][0]).abs())
        .fold(0.0, f64::max);
    let dragging: Vec<usize> = (0..steps.len())
        .filter(|&i| steps[i].wrench[1][2] > 1.0 && felt[i][1][2] > 1.0)
        .collect();
    let mean = |x: &dyn Fn(usize) -> f64| {
        dragging.iter().map(|&i| x(i)).sum::<f64>() / dragging.len() as f64
    };
    println!(
        "right pad shear fx while it pushes the handle ({} steps): sim {:.2} N, follower {:.2} N on average; largest gap {gap_n:.2} N",
        dragging.len(),
        mean(&|i| steps[i].wrench[1][0]),
        mean(&|i| felt[i][1][0]),
    );
    assert!(gap_n > 1.0, "the right pad's shear agreed within {gap_n} N");
}
