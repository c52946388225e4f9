//! A rig `adapt` rehearsed on the emulator with physics (`--emulator-world`): the world's task
//! monitor judges each episode instead of the operator at the console, and, without a leader arm,
//! the simulator's scripted operator ([`torl_sim::operator::SimOperator`], the run's `operator`
//! profile) takes over through the rig's human input, watching the world's true state as the
//! person at the leader arm would watch the box. Both are stand-ins, marked as such in the run's
//! results.

use super::console::Verdict;
use crate::rig::WorldView;
use nalgebra::Isometry3;
use torl_hw::intervention::HumanInput;
use torl_hw::types::{Action, Pose};
use torl_sim::operator::{Seen, SimOperator};
use torl_sim::task::Outcome;

/// The verdict a task monitor's outcome stands for.
pub fn verdict_of(outcome: Outcome) -> Verdict {
    if outcome == Outcome::Success {
        Verdict::Success
    } else {
        Verdict::Failure
    }
}

/// The scripted operator at the rehearsal's leader arm: it watches the world behind the emulated
/// arm at every control step and drives while its profile says so.
pub struct WorldOperator {
    world: WorldView,
    operator: SimOperator,
}

impl WorldOperator {
    /// `operator` watching `world`.
    pub fn new(world: WorldView, operator: SimOperator) -> Self {
        WorldOperator { world, operator }
    }
}

impl HumanInput for WorldOperator {
    fn human_action(&mut self, _commanded_tcp: &Isometry3<f64>) -> Option<Action> {
        let operator = &mut self.operator;
        let action = self.world.with_world(|f| {
            let world = f.world();
            let state = world.state();
            let tcp = Pose::from_isometry(&world.tcp_pose());
            let sensed = world.sensed_wrench();
            let seen = Seen {
                state: &state,
                subtask: f.stage().subtask,
                tcp: &tcp,
                scene: world.scene(),
                sensed: sensed.as_ref(),
            };
            // The rig polls once per step: the state the operator reacts to and acts on is the
            // same one.
            operator.watch(&seen);
            operator.step(&seen)
        });
        // A failure the operator is dealing with is not the outcome yet, as in sim.
        self.world.set_human_engaged(self.operator.engaged());
        action
    }

    fn human_in_control(&self) -> bool {
        self.operator.driving()
    }
}
