//! One simulated episode driven by a learned reference with receding horizon: at every chunk
//! boundary the model is queried (prefix from the proprioception and the objects' poses, the
//! camera-free stand-in; the measured wrench and its history), and the first K of its H actions
//! run (the one episode loop of `torl_hw::runner` with the model as chunk source). Outcome and
//! stage labels come from the simulated physical state, as for every policy.

use anyhow::{Context, Result};
use std::collections::VecDeque;
use torl_hw::robot::Robot;
use torl_hw::runner::{
    Chunk, ChunkSource, Flow, Nobody, PartError, Parts, StepInfo, run_episode,
};
use torl_hw::types::{Action, Observation, WRENCH_DIM};
use torl_policy::wrench_ref::WrenchRef;
use torl_policy::{Perception, ReferencePolicy};
use torl_sim::episode::{EpisodeObserver, EpisodeResult};
use torl_sim::parts::{Recorded, TaskEnd, start_episode};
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

/// The measured wrench per control step, enough for the model's history.
struct History {
    samples: VecDeque<[f64; WRENCH_DIM]>,
    len: usize,
    stride: usize,
}

impl History {
    fn push(&mut self, w: [f64; WRENCH_DIM]) {
        self.samples.push_back(w);
        while self.samples.len() > self.len * self.stride + 1 {
            self.samples.pop_front();
        }
    }

    /// `k · stride` steps back for k = J..=1 (oldest first); the oldest kept sample before that.
    fn window(&self) -> Vec<[f64; WRENCH_DIM]> {
        let last = self.samples.len().saturating_sub(1);
        (1..=self.len)
            .rev()
            .map(|k| {
                let i = last.saturating_sub(k * self.stride);
                self.samples.get(i).copied().unwrap_or([0.0; WRENCH_DIM])
            })
            .collect()
    }
}

/// The learned reference as a chunk source: at every boundary the model is queried and the first
/// `chunk_len` of its H actions run.
struct Learned<'m> {
    model: &'m mut WrenchRef,
    history: History,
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
        let chunk = self.model.query(obs, &self.history.window())?;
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
    start_episode(robot, starts).context("starting the episode")?;
    let scene = robot.world().scene().clone();
    let c = model.config();
    let history = History {
        samples: VecDeque::new(),
        len: c.history_len,
        stride: c.history_stride_steps,
    };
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
            human: &mut Nobody,
            perturb: None,
            end: &mut TaskEnd::new(task, &scene),
            observer: &mut Recorded { episode, observer },
        },
    )
    .context("running the learned reference")?;
    robot.deactivate().context("deactivating the simulator")?;
    let s = robot.world().state();
    let result = EpisodeResult {
        episode,
        outcome: run.outcome,
        duration_s: s.t_s,
        steps: run.steps,
        starts,
        egg_peak_force_n: s.egg_peak_force_n,
    };
    observer.end(&result);
    Ok(result)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_history_window_is_oldest_first_at_the_stride_and_clamps_at_the_start() {
        let mut h = History {
            samples: VecDeque::new(),
            len: 3,
            stride: 2,
        };
        for t in 0..5 {
            h.push([t as f64; WRENCH_DIM]);
        }
        // Newest is 4: samples 6, 4 and 2 steps back → clamped 0, 0, 2.
        let w: Vec<f64> = h.window().iter().map(|s| s[0]).collect();
        assert_eq!(w, vec![0.0, 0.0, 2.0]);
        for t in 5..20 {
            h.push([t as f64; WRENCH_DIM]);
        }
        let w: Vec<f64> = h.window().iter().map(|s| s[0]).collect();
        assert_eq!(w, vec![13.0, 15.0, 17.0]);
    }
}
