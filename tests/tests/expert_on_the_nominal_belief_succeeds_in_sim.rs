//! The rig's policy path (the expert planning on the kinematic nominal belief, no privileged state)
//! succeeds in the simulator when the world matches the nominal layout, and the physical outcome
//! label confirms it.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests may unwrap

use torl_hw::robot::{Lifecycle, Robot, RobotError, RobotSpec};
use torl_hw::types::{Action, Applied, Observation};
use torl_sim::SimRobot;
use torl_sim::belief::{BeliefConfig, NominalBelief};
use torl_sim::expert::ExpertConfig;
use torl_sim::rig_episode::{RigEnd, RigEpisodeSpec, run_belief_episode};
use torl_sim::robot::CONTROL_PERIOD_S;
use torl_sim::scene::SceneConfig;
use torl_sim::task::{Outcome, Progress, Task, TaskMonitor};
use torl_sim::world::StartPoses;

/// The simulator with a task monitor watching the true state after every step.
struct Watched {
    sim: SimRobot,
    scene: SceneConfig,
    monitor: TaskMonitor,
    outcome: Option<Outcome>,
}

impl Robot for Watched {
    fn spec(&self) -> &RobotSpec {
        self.sim.spec()
    }
    fn lifecycle(&self) -> Lifecycle {
        self.sim.lifecycle()
    }
    fn configure(&mut self) -> Result<(), RobotError> {
        self.sim.configure()
    }
    fn activate(&mut self) -> Result<(), RobotError> {
        self.sim.activate()
    }
    fn read(&mut self) -> Result<Observation, RobotError> {
        self.sim.read()
    }
    fn write(&mut self, action: &Action) -> Result<Applied, RobotError> {
        self.sim.write(action)
    }
    fn advance(&mut self, period_s: f64) -> Result<(), RobotError> {
        self.sim.advance(period_s)?;
        let s = self.sim.world().state();
        if self.outcome.is_none()
            && let Progress::Done(o) = self.monitor.update(&s, &self.scene)
        {
            self.outcome = Some(o);
        }
        Ok(())
    }
    fn deactivate(&mut self) -> Result<(), RobotError> {
        self.sim.deactivate()
    }
    fn now_s(&self) -> f64 {
        self.sim.now_s()
    }
}

fn belief_episode(task: Task) -> (RigEnd, Option<Outcome>, u64) {
    let scene = SceneConfig::load_default().unwrap();
    let starts = StartPoses::nominal(&scene);
    let mut robot = Watched {
        sim: SimRobot::new(&scene, starts).unwrap(),
        scene: scene.clone(),
        monitor: TaskMonitor::new(task),
        outcome: None,
    };
    robot.configure().unwrap();
    robot.activate().unwrap();
    let mut belief = NominalBelief::new(&scene, starts, BeliefConfig::default()).unwrap();
    let spec = RigEpisodeSpec {
        task,
        expert: ExpertConfig::default(),
        episode: 0,
        time_limit_s: task.time_limit_s(&scene),
        control_period_s: CONTROL_PERIOD_S,
    };
    let mut policy_steps = 0;
    let r = run_belief_episode(&mut robot, &mut belief, &spec, None, &mut |rec| {
        assert_eq!(rec.stage, "unlabelled");
        policy_steps += 1;
    })
    .unwrap();
    assert_eq!(r.steps, policy_steps);
    assert_eq!(r.human_steps, 0);
    (r.end, robot.outcome, r.steps)
}

#[test]
fn cup_goes_into_the_holder_from_the_nominal_plan() {
    let (end, outcome, _) = belief_episode(Task::Cup);
    assert_eq!(end, RigEnd::PlanComplete);
    assert_eq!(outcome, Some(Outcome::Success));
}

#[test]
fn latch_locks_from_the_nominal_plan() {
    let (end, outcome, _) = belief_episode(Task::Latch);
    assert_eq!(end, RigEnd::PlanComplete);
    assert_eq!(outcome, Some(Outcome::Success));
}
