//! `torl collect --backend piper` on the emulated Piper with a scripted leader arm on its own
//! (in-process) CAN bus: every step is the demonstrator's, the follower mirrors the leader
//! through the safety layer, the stages are the ones the console marked, each episode's outcome is
//! the typed verdict, and the dataset is the sim's format (it exports to LeRobot).

#![allow(clippy::unwrap_used)]

use anyhow::Result;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;
use torl_experiments::adapt::rig::Verdict;
use torl_experiments::rig::{Link, RigSetup, open_rig};
use torl_experiments::rig_collect::{
    AlignConfig, DemoConsole, DemoKey, RigCollectConfig, collect_on_rig, stage_list,
};
use torl_experiments::rundir::RunDir;
use torl_hw::intervention::{LeaderArm, LeaderTakeover, LeaderTakeoverConfig, TakeoverSwitch};
use torl_hw::piper::bus::{CanBus, InProcessBus};
use torl_hw::piper::codec::{Command, GripperCode, encode};
use torl_hw::piper::driver::PiperConfig;
use torl_hw::robot::Robot;
use torl_policy::dataset::{Dataset, ROW_WIDTH, column};
use torl_policy::start::Start;
use torl_sim::scene::{SceneConfig, default_scene_path};
use torl_sim::task::Task;

/// Marks the next stage every `every` steps, ends at step `end`, and judges from a list; the
/// scripted demonstrator holds the leader at the start pose until the demonstration's first step,
/// and returns it there after each verdict.
struct Script {
    calls: u64,
    every: u64,
    end: u64,
    verdicts: Vec<Verdict>,
    at_start: Arc<AtomicBool>,
    /// The gripper the leader shows at the start pose (f64 bits): where the follower's is.
    home_gripper: Arc<AtomicU64>,
}

impl DemoConsole for Script {
    fn key(&mut self) -> Option<DemoKey> {
        self.at_start.store(false, Ordering::SeqCst);
        self.calls += 1;
        if self.calls == self.end {
            self.calls = 0;
            return Some(DemoKey::End);
        }
        self.calls
            .is_multiple_of(self.every)
            .then_some(DemoKey::NextStage)
    }

    fn verdict(&mut self, _what: &str) -> Result<Verdict> {
        // The follower's gripper stays where the demonstration left it.
        self.home_gripper
            .store(GRIPPER_M.to_bits(), Ordering::SeqCst);
        self.at_start.store(true, Ordering::SeqCst);
        Ok(self.verdicts.remove(0))
    }
}

/// The leader's pose: the start pose with joints 1 and 3 moved by `OFFSET_RAD`, gripper at
/// `GRIPPER_M`.
const OFFSET_RAD: f64 = 0.08;
const GRIPPER_M: f64 = 0.03;

#[test]
fn leader_demonstrations_are_recorded_as_the_demonstrator_marked_and_judged_them() {
    let scene = SceneConfig::load(&default_scene_path(), None).unwrap();
    let arm = scene.rig_config();
    let setup = RigSetup {
        emulator_world: None,
        link: Link::Emulator,
        can_log: None,
        tactile_udp: None,
        tactile_peer: None,
        tactile_key: None,
        leader_can: None,
        tactile_calibration: None,
        driver: PiperConfig::default(),
    };
    let mut rig = open_rig(&setup, &arm).unwrap();
    rig.robot.configure().unwrap();
    rig.robot.activate().unwrap();
    rig.robot.move_to_joints(&arm.start_pose_rad).unwrap();
    let start_gripper = rig.robot.read().unwrap().gripper_m;
    rig.robot.deactivate().unwrap();
    // The scripted leader: its command frames every 5 ms on the leader's own bus.
    let (mut leader_side, host_side) = InProcessBus::pair("leader");
    let stop = Arc::new(AtomicBool::new(false));
    let at_start = Arc::new(AtomicBool::new(true));
    let home_gripper = Arc::new(AtomicU64::new(start_gripper.to_bits()));
    let start = arm.start_pose_rad;
    let mut target = arm.start_pose_rad;
    target[0] += OFFSET_RAD;
    target[2] -= OFFSET_RAD;
    let sender = {
        let (stop, at_start, home_gripper) = (stop.clone(), at_start.clone(), home_gripper.clone());
        std::thread::spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                let home = at_start.load(Ordering::SeqCst);
                let q_rad = if home { start } else { target };
                let mut frames = encode(&Command::JointTargets { q_rad }).unwrap();
                frames.extend(
                    encode(&Command::Gripper {
                        stroke_m: if home {
                            f64::from_bits(home_gripper.load(Ordering::SeqCst))
                        } else {
                            GRIPPER_M
                        },
                        effort_nm: 1.0,
                        code: GripperCode::Enable,
                        set_zero: false,
                    })
                    .unwrap(),
                );
                for f in &frames {
                    if leader_side.send(f).is_err() {
                        return;
                    }
                }
                std::thread::sleep(Duration::from_millis(5));
            }
        })
    };
    let switch = TakeoverSwitch::new();
    switch.set_human(true);
    let mut leader = LeaderTakeover::new(
        switch,
        LeaderArm::spawn(host_side),
        rig.robot.commander().kinematics().clone(),
        LeaderTakeoverConfig::default(),
    )
    .unwrap();
    let mut console = Script {
        calls: 0,
        every: 8,
        end: 60,
        verdicts: vec![Verdict::Success, Verdict::Failure],
        at_start: at_start.clone(),
        home_gripper: home_gripper.clone(),
    };
    let out = std::env::temp_dir().join(format!("torl-rig-collect-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let dir = RunDir::create(Some(&out), "x").unwrap();
    let cfg = RigCollectConfig {
        task: Task::Cup,
        episodes: 2,
        time_limit_s: 30.0,
        align: AlignConfig::default(),
        rig: setup,
    };
    let s = collect_on_rig(
        &cfg,
        &mut rig,
        &mut leader,
        &mut console,
        &dir,
        Start::Fresh,
    )
    .unwrap();
    stop.store(true, Ordering::Relaxed);
    sender.join().unwrap();

    assert_eq!((s.episodes, s.successes), (2, 1));
    let data = Dataset::open(&out).unwrap();
    let outcomes: Vec<&str> = data
        .manifest
        .episodes
        .iter()
        .map(|e| e.outcome.as_str())
        .collect();
    assert_eq!(outcomes, ["success", "failure"]);
    let (src, stage, q, grip) = (
        column("source").unwrap().start,
        column("stage").unwrap().start,
        column("q_rad").unwrap(),
        column("gripper_m").unwrap().start,
    );
    let stages = stage_list(Task::Cup);
    for rows in &data.episodes {
        let rows: Vec<&[f32]> = rows.chunks_exact(ROW_WIDTH).collect();
        assert_eq!(
            rows.len(),
            60,
            "the demonstration ends where the console ended it"
        );
        assert!(
            rows.iter().all(|r| r[src] == 1.0),
            "every step is the demonstrator's"
        );
        // Step k (1-based) saw k keys: the stage index is floor(k / 8), capped at the list's end.
        for (k, r) in rows.iter().enumerate().take(59) {
            let expect = stages[((k + 1) / 8).min(stages.len() - 1)].to_string();
            assert_eq!(
                data.manifest.stages[r[stage] as usize],
                expect,
                "step {}",
                k + 1
            );
        }
        // The follower reached the leader through the safety layer.
        let last = rows[59];
        let reached: Vec<f64> = last[q.clone()].iter().map(|v| f64::from(*v)).collect();
        for j in 0..6 {
            assert!(
                (reached[j] - target[j]).abs() < 0.02,
                "joint {j}: {} against the leader's {}",
                reached[j],
                target[j]
            );
        }
        assert!((f64::from(last[grip]) - GRIPPER_M).abs() < 0.003);
    }
    let _ = std::fs::remove_dir_all(&out);
}

fn torl_fails(args: &[&str]) -> String {
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_torl"))
        .args(args)
        .output()
        .unwrap();
    assert!(!o.status.success(), "expected a failure: {args:?}");
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn a_rig_collection_without_a_leader_arm_is_refused_before_anything_moves() {
    let out =
        std::env::temp_dir().join(format!("torl-rig-collect-noleader-{}", std::process::id()));
    let e = torl_fails(&[
        "collect",
        "--backend",
        "piper",
        "--piper-emulator",
        "--episodes",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(e.contains("--leader-can"), "{e}");
    assert!(!out.exists(), "nothing is written");
}

#[test]
fn leader_and_rig_flags_on_the_simulator_are_refused() {
    let e = torl_fails(&["collect", "--leader-can", "can9", "--episodes", "1"]);
    assert!(e.contains("--leader-can needs --backend piper"), "{e}");
    let e = torl_fails(&["collect", "--max-episode-s", "5", "--episodes", "1"]);
    assert!(e.contains("--backend piper"), "{e}");
}
