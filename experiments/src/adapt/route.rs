//! Where an adaptation episode's routes come from: one [`WindowRouter`] trait, decided at each
//! chunk boundary, with three implementations — the true stage ([`OracleRouter`], sim only, for
//! diagnosis), the stage estimator through the route gate ([`EstimatorRouter`], sim and rig), and
//! the stage of the scripted reference's own belief ([`BeliefRouter`], the rig without an
//! estimator).

use super::window::wrench_of;
use anyhow::{Context, Result, bail};
use torl_hw::types::Observation;
use torl_policy::history::WrenchHistory;
use torl_policy::stage::{FeatureParts, StageEstimator, features_from};
use torl_rl::routing::{GateConfig, RouteGate};
use torl_sim::belief::NominalBelief;
use torl_sim::scene::SceneConfig;
use torl_sim::task::{ContactWindow, Progress, Stage, Task, TaskMonitor};
use torl_sim::world::{ObjectState, WorldState};

/// Decides, at each query, which contact window's refiner (if any) drives the next chunk.
pub trait WindowRouter {
    /// Folds in the observation after a control step (and the first one).
    fn observe(&mut self, obs: &Observation);
    /// The window whose refiner the chunk starting at `obs` goes to (`None`: the base route, the
    /// reference's chunk). `objects` is what the loop knows of the objects (the true state in sim,
    /// the reference's belief on the rig); `stage` is the true stage where there is one.
    fn route(
        &mut self,
        obs: &Observation,
        objects: &WorldState,
        stage: Option<Stage>,
    ) -> Result<Option<ContactWindow>>;

    /// The stage this router believes `obs` is in, without routing or advancing anything (for an
    /// audit against a ground truth); `None` when it has no per-step estimate. Default `None`.
    fn estimate(&mut self, _obs: &Observation, _objects: &WorldState) -> Result<Option<Stage>> {
        Ok(None)
    }
}

/// The true stage's contact window (the simulator's diagnosis route).
pub struct OracleRouter;

impl WindowRouter for OracleRouter {
    fn observe(&mut self, _obs: &Observation) {}

    fn route(
        &mut self,
        _: &Observation,
        _: &WorldState,
        stage: Option<Stage>,
    ) -> Result<Option<ContactWindow>> {
        let Some(stage) = stage else {
            bail!("the oracle router needs the true stage, which this backend does not have");
        };
        Ok(stage.contact_window())
    }
}

/// The stage estimator through the route gate.
pub struct EstimatorRouter<'a> {
    estimator: &'a StageEstimator,
    gate: RouteGate<ContactWindow>,
    recent: WrenchHistory,
    /// The belief the object features come from where the router runs its own (see
    /// [`EstimatorRouter::with_belief`]); `None`: the objects the loop passes.
    belief: Option<NominalBelief>,
}

impl<'a> EstimatorRouter<'a> {
    /// Routes with `estimator` through a fresh gate, its object features taken from what the loop
    /// passes to [`WindowRouter::route`] (the rig: its belief).
    pub fn new(estimator: &'a StageEstimator, gate: &GateConfig) -> Self {
        EstimatorRouter {
            estimator,
            gate: RouteGate::new(gate.clone()),
            recent: WrenchHistory::new(estimator.config().features.history()),
            belief: None,
        }
    }

    /// Takes the object features from `belief`, which it updates with every observation, instead
    /// of from the loop: the simulator's loop passes the true state, which an estimator trained
    /// on the belief ([`torl_policy::stage::ObjectSource::Belief`]) must not see.
    pub fn with_belief(mut self, belief: NominalBelief) -> Self {
        self.belief = Some(belief);
        self
    }
}

impl WindowRouter for EstimatorRouter<'_> {
    fn observe(&mut self, obs: &Observation) {
        self.recent.push(wrench_of(obs));
        if let Some(b) = self.belief.as_mut() {
            b.update(obs);
        }
    }

    fn route(
        &mut self,
        obs: &Observation,
        objects: &WorldState,
        _: Option<Stage>,
    ) -> Result<Option<ContactWindow>> {
        let (class, confidence) = self.predict(obs, objects)?;
        let window = self
            .estimator
            .classes()
            .get(class)
            .and_then(|s| s.contact_window());
        Ok(self.gate.update(window, confidence))
    }

    fn estimate(&mut self, obs: &Observation, objects: &WorldState) -> Result<Option<Stage>> {
        let (class, _) = self.predict(obs, objects)?;
        Ok(self.estimator.classes().get(class).copied())
    }
}

impl EstimatorRouter<'_> {
    /// The estimator's class index and confidence for `obs` with `objects`.
    fn predict(&self, obs: &Observation, objects: &WorldState) -> Result<(usize, f64)> {
        let objects = self.belief.as_ref().map_or(objects, NominalBelief::state);
        let q = obs.q_rad;
        let proprio = [q[0], q[1], q[2], q[3], q[4], q[5], obs.gripper_m];
        let pose = |o: &ObjectState| {
            let (p, r) = (o.position_m, o.quaternion_xyzw);
            [p[0], p[1], p[2], r[0], r[1], r[2], r[3]]
        };
        let f = features_from(&FeatureParts {
            proprio: &proprio,
            wrench: &wrench_of(obs),
            history: &self.recent.samples(),
            cup_pose: &pose(&objects.cup),
            egg_pose: &pose(&objects.egg),
            latch_angle_rad: objects.latch_angle_rad,
        });
        let p = self
            .estimator
            .predict(&f)
            .context("running the stage estimator")?;
        Ok((p.class, f64::from(p.confidence)))
    }
}

/// The stage of the reference's own belief (a task monitor run on it): the scripted reference's
/// plan progress on the nominal model, which is all the rig knows without an estimator.
pub struct BeliefRouter {
    monitor: TaskMonitor,
    scene: SceneConfig,
}

impl BeliefRouter {
    /// Routes the stages of `task` on the nominal `scene`.
    pub fn new(scene: &SceneConfig, task: Task) -> Self {
        BeliefRouter {
            monitor: TaskMonitor::new(task),
            scene: scene.clone(),
        }
    }
}

impl WindowRouter for BeliefRouter {
    fn observe(&mut self, _obs: &Observation) {}

    fn route(
        &mut self,
        _: &Observation,
        belief: &WorldState,
        _: Option<Stage>,
    ) -> Result<Option<ContactWindow>> {
        Ok(match self.monitor.update(belief, &self.scene) {
            Progress::Running(stage) => stage.contact_window(),
            Progress::Done(_) => None,
        })
    }
}
