//! The scripted reference of `torl-sim` behind the `torl-policy` trait (docs/design.md §6.1: the simulator's
//! planner is adapted here, so `torl-policy` never depends on `torl-sim`).

use super::config::AdaptConfig;
use anyhow::{Context, Result};
use torl_hw::types::{Observation, Pose, WRENCH_DIM};
use torl_policy::{Executed, ReferenceChunk, ReferenceError, ReferencePolicy};
use torl_sim::belief::{BeliefConfig, NominalBelief};
use torl_sim::reference::{self, ScriptedReference};
use torl_sim::scene::SceneConfig;
use torl_sim::task::Task;
use torl_sim::world::{StartPoses, WorldState};

/// [`ScriptedReference`] as a [`ReferencePolicy`].
pub struct Scripted(ScriptedReference);

/// The scripted reference of one episode of `task`: it perceives the objects at
/// `starts` but knows nothing of the shift (the nominal scene) nor of this episode's physical
/// variation (keeper edge, fixture registration, egg size).
pub fn scripted(
    cfg: &AdaptConfig,
    task: Task,
    nominal: &SceneConfig,
    starts: StartPoses,
    obs: &Observation,
) -> Result<Scripted> {
    let perceived = starts.perceived();
    let belief = NominalBelief::new(nominal, perceived, BeliefConfig::default())
        .context("cannot build the reference's belief")?;
    Ok(Scripted(ScriptedReference::new(
        cfg.reference.clone(),
        &cfg.expert,
        task,
        belief,
        obs,
    )))
}

impl Scripted {
    /// What the reference believes about the objects (the rig's only view of them).
    pub fn belief(&self) -> &WorldState {
        self.0.belief()
    }

    /// The arm base in the world frame.
    pub fn base_pose(&self) -> &nalgebra::Isometry3<f64> {
        self.0.base_pose()
    }

    /// Whether its plan has run to its end.
    pub fn plan_complete(&self) -> bool {
        self.0.plan_complete()
    }
}

impl ReferencePolicy for Scripted {
    fn horizon(&self) -> usize {
        self.0.config().horizon
    }

    fn z_dim(&self) -> usize {
        0
    }

    fn observe(&mut self, obs: &Observation) {
        self.0.observe(obs);
    }

    fn query(
        &mut self,
        _obs: &Observation,
        _wrench_history: &[[f64; WRENCH_DIM]],
    ) -> Result<ReferenceChunk, ReferenceError> {
        let c = self.0.query();
        Ok(ReferenceChunk {
            actions: c.actions.iter().map(|a| a.to_array()).collect(),
            wrench: c.wrench,
            z: Vec::new(),
        })
    }

    fn executed(&mut self, steps: usize, by: Executed, commanded: &Pose) {
        let by = match by {
            Executed::Reference => reference::Executed::Reference,
            Executed::Other => reference::Executed::Other,
        };
        self.0.executed(steps, by, commanded);
    }
}
