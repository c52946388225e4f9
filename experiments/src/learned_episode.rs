//! One simulated episode driven by a learned reference with receding horizon: at every chunk
//! boundary the model is queried (prefix from the proprioception and the objects' poses, the
//! camera-free stand-in; the measured wrench and its history), and the first K of its H actions
//! run (the one episode loop of `torl_hw::runner` with the model as chunk source). Outcome and
//! stage labels come from the simulated physical state, as for every policy.

use anyhow::{Context, Result};
use torl_hw::robot::Robot;
use torl_hw::runner::{
    Chunk, ChunkSource, Flow, Human, Nobody, PartError, Parts, StepInfo, run_episode,
};
use torl_hw::types::{Action, Observation, WRENCH_DIM};
use torl_policy::history::WrenchHistory;
use torl_policy::wrench_ref::WrenchRef;
use torl_policy::{Perception, ReferencePolicy};
use torl_sim::episode::{EpisodeObserver, EpisodeResult};
use torl_sim::parts::{Recorded, TaskEnd, episode_result, start_episode};
use torl_sim::robot::SimRobot;
use torl_sim::task::{Outcome, Stage, Subtask, Task};
use torl_sim::world::{StartPoses, WorldState};

/// What the prefix sees of `s` while `subtask` is asked for.
pub fn perception(s: &WorldState, subtask: Subtask) -> Perception {
    let pose = |p: [f64; 3], q: [f64; 4]| [p[0], p[1], p[2], q[0], q[1], q[2], q[3]];
    Perception {
        instruction: subtask,
        cup_pose: pose(s.cup.position_m, s.cup.quaternion_xyzw),
        egg_pose: pose(s.egg.position_m, s.egg.quaternion_xyzw),
        latch_angle_rad: s.latch_angle_rad,
    }
}

/// The learned reference as a chunk source: at every boundary the model is queried and the first
/// `chunk_len` of its H actions run.
struct Learned<'m> {
    model: &'m mut WrenchRef,
    history: WrenchHistory,
    chunk_len: usize,
    subtask: Subtask,
}

impl ChunkSource<SimRobot, Outcome> for Learned<'_> {
    type View = ();

    fn view(&self) -> &() {
        &()
    }

    fn begin(&mut self, _robot: &SimRobot, obs: &Observation) -> Result<(), PartError> {
        self.history.push(wrench(obs));
        Ok(())
    }

    fn plan(
        &mut self,
        robot: &SimRobot,
        obs: &Observation,
        stage: Option<Stage>,
    ) -> Result<Option<Chunk>, PartError> {
        // The evaluator asks for the subtask at hand (the full task's next one once one is done).
        if let Some(st) = stage {
            self.subtask = st.subtask;
        }
        self.model
            .perceive(&perception(&robot.world().state(), self.subtask));
        let chunk = self.model.query(obs, &self.history.samples())?;
        Ok(Some(Chunk {
            actions: chunk
                .actions
                .iter()
                .take(self.chunk_len.max(1))
                .map(|a| Action::from_array(*a))
                .collect(),
            note: None,
        }))
    }

    fn after_step(
        &mut self,
        _robot: &SimRobot,
        step: &StepInfo<'_, Outcome>,
    ) -> Result<Flow, PartError> {
        self.history.push(wrench(step.obs));
        Ok(Flow::Continue)
    }
}

fn wrench(o: &Observation) -> [f64; WRENCH_DIM] {
    o.tactile.as_ref().map_or([0.0; WRENCH_DIM], |t| t.wrench)
}

/// Runs one episode of `task` from `starts`, executing the first `chunk_len` actions of each query.
pub fn run_learned_episode(
    robot: &mut SimRobot,
    model: &mut WrenchRef,
    task: Task,
    episode: u64,
    starts: StartPoses,
    chunk_len: usize,
    observer: &mut dyn EpisodeObserver,
) -> Result<EpisodeResult> {
    let spec = LearnedEpisode {
        task,
        episode,
        starts,
        chunk_len,
    };
    run_learned_episode_with(robot, model, spec, &mut Nobody, observer)
}

/// One learned-reference episode: which, from where, and how many actions of each query run.
#[derive(Debug, Clone, Copy)]
pub struct LearnedEpisode {
    /// The task.
    pub task: Task,
    /// Episode index (for the observer).
    pub episode: u64,
    /// The objects' starts.
    pub starts: StartPoses,
    /// Actions of each query that run (K).
    pub chunk_len: usize,
}

/// [`run_learned_episode`] with `human` able to take over at any step (the expert of a DAgger
/// collection, `torl_sim::dagger`); its steps are labelled human.
pub fn run_learned_episode_with(
    robot: &mut SimRobot,
    model: &mut WrenchRef,
    spec: LearnedEpisode,
    human: &mut dyn Human<SimRobot>,
    observer: &mut dyn EpisodeObserver,
) -> Result<EpisodeResult> {
    let LearnedEpisode {
        task,
        episode,
        starts,
        chunk_len,
    } = spec;
    start_episode(robot, starts).context("starting the episode")?;
    let scene = robot.world().scene().clone();
    let history = WrenchHistory::new(model.config().history());
    let mut source = Learned {
        model,
        history,
        chunk_len,
        subtask: task.subtasks()[0],
    };
    let run = run_episode(
        robot,
        Parts {
            source: &mut source,
            human,
            perturb: None,
            end: &mut TaskEnd::new(task, &scene),
            observer: &mut Recorded { episode, observer },
        },
    )
    .context("running the learned reference")?;
    robot.deactivate().context("deactivating the simulator")?;
    let result = episode_result(robot, episode, run.outcome, run.steps, starts);
    observer.end(&result);
    Ok(result)
}
