//! One simulated episode driven by a learned reference with receding horizon: at every chunk
//! boundary the model is queried (prefix from the proprioception and the objects' poses, the
//! camera-free stand-in; the measured wrench and its history), and the first K of its H actions
//! run. Outcome and stage labels come from the simulated physical state, as for every policy.

use anyhow::{Context, Result};
use std::collections::VecDeque;
use torl_hw::robot::{Lifecycle, Robot};
use torl_hw::types::{Action, ControlSource, WRENCH_DIM};
use torl_policy::wrench_ref::WrenchRef;
use torl_policy::{Instruction, Perception, ReferencePolicy};
use torl_sim::episode::{EpisodeObserver, EpisodeResult, StepRecord};
use torl_sim::robot::{CONTROL_PERIOD_S, SimRobot};
use torl_sim::task::{Progress, Subtask, Task, TaskMonitor};
use torl_sim::world::{StartPoses, WorldState};

/// The instruction for `subtask`.
pub fn instruction(subtask: Subtask) -> Instruction {
    match subtask {
        Subtask::Cup => Instruction::Cup,
        Subtask::Latch => Instruction::Latch,
        Subtask::Egg => Instruction::Egg,
    }
}

/// What the prefix sees of `s` while `subtask` is asked for.
pub fn perception(s: &WorldState, subtask: Subtask) -> Perception {
    let pose = |p: [f64; 3], q: [f64; 4]| [p[0], p[1], p[2], q[0], q[1], q[2], q[3]];
    Perception {
        instruction: instruction(subtask),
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
    robot.reset(starts).context("resetting the world")?;
    if robot.lifecycle() == Lifecycle::Unconfigured {
        robot.configure().context("configuring the simulator")?;
    }
    robot.activate().context("activating the simulator")?;
    observer.begin(episode, robot.world());
    let scene = robot.world().scene().clone();
    let limit_s = task.time_limit_s(&scene);
    let mut monitor = TaskMonitor::new(task);
    let c = model.config();
    let mut history = History {
        samples: VecDeque::new(),
        len: c.history_len,
        stride: c.history_stride_steps,
    };
    let wrench = |o: &torl_hw::types::Observation| {
        o.tactile.as_ref().map_or([0.0; WRENCH_DIM], |t| t.wrench)
    };
    let mut obs = robot.read().context("reading the first observation")?;
    history.push(wrench(&obs));
    let mut step = 0u64;
    let outcome = 'episode: loop {
        // The evaluator asks for the subtask at hand (the full task's next one once one is done).
        model.perceive(&perception(&robot.world().state(), monitor.subtask()));
        let chunk = model
            .query(&obs, &history.window())
            .context("querying the learned reference")?;
        for a in chunk.actions.iter().take(chunk_len.max(1)) {
            let action = Action::from_array(*a);
            let applied = robot.write(&action).context("writing an action")?;
            robot
                .advance(CONTROL_PERIOD_S)
                .context("stepping the world")?;
            step += 1;
            let s = robot.world().state();
            let progress = match monitor.update(&s, &scene) {
                Progress::Running(_) if s.t_s >= limit_s => {
                    Progress::Done(monitor.final_outcome(&s, &scene))
                }
                p => p,
            };
            obs = robot.read().context("reading an observation")?;
            history.push(wrench(&obs));
            let label = match progress {
                Progress::Running(st) => st.to_string(),
                Progress::Done(o) => o.label(),
            };
            let record = StepRecord::new(
                episode,
                step,
                label,
                obs.clone(),
                &action,
                ControlSource::Policy,
                applied.limits.clone(),
                &s,
            );
            observer.step(&record, robot.world());
            if let Progress::Done(o) = progress {
                break 'episode o;
            }
        }
    };
    robot.deactivate().context("deactivating the simulator")?;
    let s = robot.world().state();
    let result = EpisodeResult {
        episode,
        outcome,
        duration_s: s.t_s,
        steps: step,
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
