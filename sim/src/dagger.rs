//! DAgger-style relabelling in the simulator: a learned reference drives, and at random chunk
//! boundaries the privileged expert takes over from the state the learner reached, drives for a
//! fixed number of chunks and hands back. The expert's steps are the demonstrator's (labelled
//! human); the learner's are not demonstrations at all. A dataset of such episodes shows the
//! learner what the expert does from the states the learner itself reaches — the covariate shift
//! behaviour cloning alone never sees (DAgger, with the expert acting on a schedule rather than
//! only labelling). It makes a simulated reference stronger than a real one could be (a rig has no
//! privileged expert), so its results are reported beside the paper's recipe, never instead.
//!
//! Stage, subtask and the expert's entry leg come from the true physical state
//! ([`Expert::resume_from_state`]).

use crate::expert::{Expert, ExpertConfig, PlanCursor};
use crate::robot::SimRobot;
use crate::scene::SceneConfig;
use crate::task::{Stage, Task};
use nalgebra::Isometry3;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use torl_hw::intervention::HumanControl;
use torl_hw::runner::Human;
use torl_hw::types::Pose;

/// When the expert takes over and for how long.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TakeoverConfig {
    /// Chunks the learner drives before each take-over, drawn uniformly from this inclusive
    /// range. Default [1, 6].
    pub learner_chunks: [u32; 2],
    /// Chunks the expert drives once it has taken over. Default 6: more than H/K = 5, so the
    /// queries at the start of a take-over have a whole horizon of the expert's labels.
    pub expert_chunks: u32,
}

impl Default for TakeoverConfig {
    fn default() -> Self {
        TakeoverConfig {
            learner_chunks: [1, 6],
            expert_chunks: 6,
        }
    }
}

impl TakeoverConfig {
    /// The first setting that cannot work, named.
    pub fn validate(&self) -> Result<(), String> {
        let [lo, hi] = self.learner_chunks;
        if lo == 0 || hi < lo {
            return Err(format!(
                "`learner_chunks` must be an increasing range of at least 1 chunk, got [{lo}, {hi}]"
            ));
        }
        if self.expert_chunks == 0 {
            return Err("`expert_chunks` must be at least 1".into());
        }
        Ok(())
    }
}

enum Mode {
    Learner {
        steps_left: u64,
    },
    Expert {
        plan: Box<PlanCursor>,
        steps_left: u64,
    },
}

/// The expert taking over a learned reference on a schedule, as the episode loop's
/// [`Human`]: it acts (labelled human) while it drives and leaves every other step to the
/// learner (labelled policy).
pub struct ExpertTakeover {
    config: TakeoverConfig,
    expert: ExpertConfig,
    scene: SceneConfig,
    task: Task,
    chunk_steps: u64,
    rng: ChaCha8Rng,
    mode: Mode,
    takeovers: u32,
}

impl ExpertTakeover {
    /// Take-overs of a `task` episode in `scene`, whose learner runs `chunk_steps` steps per
    /// query; `rng` is the episode's own stream.
    pub fn new(
        config: TakeoverConfig,
        expert: ExpertConfig,
        scene: &SceneConfig,
        task: Task,
        chunk_steps: usize,
        mut rng: ChaCha8Rng,
    ) -> Self {
        let chunk_steps = chunk_steps.max(1) as u64;
        let steps_left = learner_steps(&config, chunk_steps, &mut rng);
        ExpertTakeover {
            config,
            expert,
            scene: scene.clone(),
            task,
            chunk_steps,
            rng,
            mode: Mode::Learner { steps_left },
            takeovers: 0,
        }
    }

    /// Take-overs so far.
    pub fn takeovers(&self) -> u32 {
        self.takeovers
    }

    /// The expert for the rest of the task from what `robot` shows in `stage`.
    fn take_over(&self, robot: &SimRobot, stage: Stage) -> PlanCursor {
        let world = robot.world();
        let s = world.state();
        let mut expert = Expert::new(
            self.expert.clone(),
            &self.scene,
            self.task,
            &Pose::from_isometry(&world.tcp_pose()),
            s.gripper_m,
        );
        expert.start_at(stage.subtask);
        expert.resume_from_state(&s, stage.phase);
        PlanCursor::new(expert)
    }
}

fn learner_steps(config: &TakeoverConfig, chunk_steps: u64, rng: &mut ChaCha8Rng) -> u64 {
    let [lo, hi] = config.learner_chunks;
    u64::from(rng.random_range(lo..=hi.max(lo))) * chunk_steps
}

impl Human<SimRobot> for ExpertTakeover {
    fn poll(
        &mut self,
        robot: &SimRobot,
        _commanded: &Isometry3<f64>,
        stage: Option<Stage>,
    ) -> HumanControl {
        if let Mode::Learner { steps_left } = &mut self.mode {
            match (*steps_left, stage) {
                (0, Some(stage)) => {
                    self.takeovers += 1;
                    self.mode = Mode::Expert {
                        plan: Box::new(self.take_over(robot, stage)),
                        steps_left: u64::from(self.config.expert_chunks) * self.chunk_steps,
                    };
                }
                (0, None) => return HumanControl::Policy,
                (n, _) => {
                    *steps_left = n - 1;
                    return HumanControl::Policy;
                }
            }
        }
        let Mode::Expert { plan, steps_left } = &mut self.mode else {
            return HumanControl::Policy;
        };
        let next = match *steps_left {
            0 => None,
            _ => plan.next(|| robot.world().state()),
        };
        match next {
            Some(a) => {
                *steps_left -= 1;
                HumanControl::Human(a)
            }
            None => {
                // Handed back on a chunk boundary of the learner's (the take-over began on one
                // and lasted whole chunks), or the expert's plan is done: the learner goes on.
                let steps_left = learner_steps(&self.config, self.chunk_steps, &mut self.rng);
                self.mode = Mode::Learner {
                    steps_left: steps_left.saturating_sub(1),
                };
                HumanControl::Policy
            }
        }
    }
}
