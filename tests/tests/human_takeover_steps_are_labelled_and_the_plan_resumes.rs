//! On the rig path, a human takes over with the leader arm (switch on), the arm follows the leader,
//! every such step is labelled `human`, and after the hand-back the expert's plan resumes from where
//! the arm was left and runs to its end. Run on the mock arm (ideal servo, no physics) with a leader
//! Piper emulated on an in-process CAN bus.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests may unwrap

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use torl_hw::description::{RobotDescription, piper_urdf_path};
use torl_hw::intervention::{LeaderArm, LeaderTakeover, LeaderTakeoverConfig, TakeoverSwitch};
use torl_hw::kinematics::ArmKinematics;
use torl_hw::mock::{MockConfig, MockRobot, READY_POSE_RAD};
use torl_hw::piper::bus::{CanBus, InProcessBus};
use torl_hw::piper::codec::{Command, GripperCode, encode};
use torl_hw::robot::Robot;
use torl_hw::types::ControlSource;
use torl_sim::belief::{BeliefConfig, NominalBelief};
use torl_sim::expert::ExpertConfig;
use torl_sim::rig_episode::{RigEnd, RigEpisodeSpec, run_belief_episode};
use torl_sim::robot::CONTROL_PERIOD_S;
use torl_sim::scene::SceneConfig;
use torl_sim::task::Task;
use torl_sim::world::StartPoses;

/// Human control from step `TAKE_OVER + 1` through `HAND_BACK`.
const TAKE_OVER: u64 = 20;
const HAND_BACK: u64 = 40;

#[test]
fn leader_takeover_is_labelled_human_and_the_plan_completes_after_hand_back() {
    let scene = SceneConfig::load_default().unwrap();
    let kin = ArmKinematics::piper(&RobotDescription::from_urdf_file(&piper_urdf_path()).unwrap())
        .unwrap();
    let mut robot = MockRobot::new(kin.clone(), scene.safety.clone(), MockConfig::default());
    robot.configure().unwrap();
    robot.activate().unwrap();

    // The leader arm: held 0.15 rad further round J1 than the follower's start, gripper at 40 mm.
    let (mut leader_bus, follower_side) = InProcessBus::pair("leader");
    let mut q_leader = READY_POSE_RAD;
    q_leader[0] += 0.15;
    let quit = Arc::new(AtomicBool::new(false));
    let q = Arc::clone(&quit);
    let feeder = std::thread::spawn(move || {
        let mut frames = encode(&Command::JointTargets { q_rad: q_leader }).unwrap();
        frames.extend(
            encode(&Command::Gripper {
                stroke_m: 0.04,
                effort_nm: 1.0,
                code: GripperCode::Enable,
                set_zero: false,
            })
            .unwrap(),
        );
        while !q.load(Ordering::SeqCst) {
            for f in &frames {
                if leader_bus.send(f).is_err() {
                    return;
                }
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    });
    let leader = LeaderArm::spawn(follower_side);
    while leader.latest(Duration::from_millis(100)).is_none() {
        std::thread::sleep(Duration::from_millis(5));
    }
    let switch = TakeoverSwitch::new();
    let mut human = LeaderTakeover::new(
        switch.clone(),
        leader,
        kin.clone(),
        LeaderTakeoverConfig::default(),
    )
    .unwrap();

    let starts = StartPoses::nominal(&scene);
    let mut belief = NominalBelief::new(&scene, starts, BeliefConfig::default()).unwrap();
    let spec = RigEpisodeSpec {
        task: Task::Cup,
        expert: ExpertConfig::default(),
        episode: 0,
        time_limit_s: Task::Cup.time_limit_s(&scene),
        control_period_s: CONTROL_PERIOD_S,
    };
    let mut records = Vec::new();
    let result = run_belief_episode(&mut robot, &mut belief, &spec, Some(&mut human), &mut |r| {
        records.push(r.clone());
        match r.step {
            TAKE_OVER => switch.set_human(true),
            HAND_BACK => switch.set_human(false),
            _ => {}
        }
    })
    .unwrap();
    quit.store(true, Ordering::SeqCst);
    feeder.join().unwrap();

    assert_eq!(result.end, RigEnd::PlanComplete);
    assert_eq!(result.human_steps, HAND_BACK - TAKE_OVER);
    for r in &records {
        let expected = if (TAKE_OVER + 1..=HAND_BACK).contains(&r.step) {
            ControlSource::Human
        } else {
            ControlSource::Policy
        };
        assert_eq!(r.source, expected, "step {}", r.step);
    }
    // While the human drove, the arm went to the leader's TCP.
    let leader_tcp = kin.fk(&q_leader).translation.vector;
    let at_hand_back = &records[(HAND_BACK - 1) as usize];
    let gap = (at_hand_back.ee_pose.position() - leader_tcp).norm();
    assert!(
        gap < 0.01,
        "the arm is {gap} m from the leader's TCP at the hand-back"
    );
    assert!(
        (at_hand_back.action[6] - 0.04).abs() < 1e-9,
        "the leader's gripper was used"
    );
    // After the hand-back the policy went on from there: no jump larger than one step's limit.
    let after = &records[HAND_BACK as usize];
    let jump = (after.ee_pose.position() - at_hand_back.ee_pose.position()).norm();
    assert!(
        jump <= scene.safety.max_translation_step_m + 1e-6,
        "jumped {jump} m"
    );
}
