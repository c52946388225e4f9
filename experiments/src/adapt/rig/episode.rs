//! One episode on the rig: the window router (stage estimator with its gate, or the belief), the
//! actor slot the background learner refreshes, and the chunk source that composes the one runner
//! ([`torl_hw::runner::run_episode`]) with the shared window core; then the sealing of the
//! episode's chunks by the operator's verdict.
use super::console::Verdict;
use crate::adapt::config::{AdaptConfig, Router, Window};
use crate::adapt::episode::StepReference;
use crate::adapt::learned_router;
use crate::adapt::route::{BeliefRouter, EstimatorRouter, WindowRouter};
use crate::adapt::scripted::Scripted;
use crate::adapt::window::{WindowCore, WindowDrive};
use anyhow::{Result, bail};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;
use torl_hw::intervention::HumanInput;
use torl_hw::robot::Robot;
use torl_hw::runner::{
    self, Chunk, ChunkRun, ChunkSource, Flow, PartError, Parts, PlanOrTimeLimit, RigEnd, StepInfo,
    Takeover, Unobserved,
};
use torl_hw::stage::Stage;
use torl_hw::types::Observation;
use torl_policy::ReferencePolicy;
use torl_policy::stage::{ObjectSource, StageEstimator};
use torl_rl::background::{BackgroundLearner, RefinerLearner};
use torl_rl::refiner::ActorSnapshot;
use torl_rl::replay::ChunkTransition;
use torl_rl::routing::GateConfig;
use torl_sim::scene::SceneConfig;
use torl_sim::task::ContactWindow;
use torl_sim::world::WorldState;

// ---------------------------------------------------------------------------------------------
// Routing and the actor on the rig
// ---------------------------------------------------------------------------------------------

/// The router of a rig run: the estimator (with its gate) or the belief.
pub(super) enum RigRouting {
    Learned(Box<StageEstimator>, GateConfig),
    Belief,
}

impl RigRouting {
    pub(super) fn of(cfg: &AdaptConfig) -> Result<Self> {
        match (cfg.router, learned_router(cfg)?) {
            (Router::Belief, _) => Ok(RigRouting::Belief),
            (Router::Learned, Some((e, _)))
                if e.config().features.objects == ObjectSource::True =>
            {
                bail!(
                    "the stage estimator in {} was trained on the simulator's true object state, which the rig does not have: retrain it with `torl train-stage --objects belief`",
                    cfg.learned_router
                        .as_ref()
                        .map_or_else(String::new, |r| r.model.display().to_string())
                )
            }
            (Router::Learned, Some((e, g))) => Ok(RigRouting::Learned(Box::new(e), g)),
            (Router::Learned, None) => {
                bail!("`--router learned` needs the estimator: `--stage-model DIR`")
            }
            (Router::Oracle, _) => bail!(
                "the rig has no ground-truth stage to route on: use `--router learned --stage-model DIR` or `--router belief`"
            ),
        }
    }

    /// A fresh router for one episode.
    pub(super) fn episode(
        &self,
        nominal: &SceneConfig,
        window: Window,
    ) -> Box<dyn WindowRouter + '_> {
        match self {
            RigRouting::Learned(e, g) => Box::new(EstimatorRouter::new(e, g)),
            RigRouting::Belief => Box::new(BeliefRouter::new(nominal, window.task())),
        }
    }
}

/// The actor that drives the window: the newest snapshot the learner has published, picked up at
/// chunk boundaries without waiting. `None` until warm-up is done (the reference drives).
pub struct ActorSlot<'a> {
    /// The executing snapshot and the learner step it was taken at.
    pub current: Option<(ActorSnapshot, u64)>,
    /// The learner that publishes new ones (None: the snapshot stays).
    pub learner: Option<&'a BackgroundLearner<RefinerLearner>>,
}

impl ActorSlot<'_> {
    fn refresh(&mut self) {
        if let Some(p) = self.learner.and_then(BackgroundLearner::latest) {
            self.current = Some((p.actor, p.learner_step));
        }
    }
}

// ---------------------------------------------------------------------------------------------
// One episode
// ---------------------------------------------------------------------------------------------

/// Online collection (a human may take over, exploration noise) or evaluation (neither).
pub enum RigMode<'a> {
    /// Online collection.
    Collect {
        /// The human's take-over input (None: nobody at the leader arm).
        human: Option<&'a mut dyn HumanInput>,
        /// This episode's exploration noise stream.
        noise: Box<ChaCha8Rng>,
        /// Noise std on the normalised window chunk, per action dimension (0 = none).
        noise_std: [f64; torl_hw::types::ACTION_DIM],
    },
    /// Autonomous: no take-over, no noise.
    Evaluate,
}

/// What one rig episode did, before the operator's verdict.
#[derive(Debug, Clone)]
pub struct RigEpisodeLog {
    /// Episode index.
    pub episode: u64,
    /// How it ended.
    pub end: RigEnd,
    /// Duration on the robot clock, s.
    pub duration_s: f64,
    /// Control steps.
    pub steps: u64,
    /// Steps the human controlled.
    pub human_steps: u64,
    /// Take-overs (policy → human switches).
    pub interventions: usize,
    /// Queries routed to the refiner.
    pub window_chunks: u64,
    /// Queries.
    pub queries: u64,
    /// Longest chunk boundary (actor pick-up, query, route, actor), s: what the loop spends
    /// between two control steps besides the step itself.
    pub slowest_boundary_s: f64,
    /// The stored chunks; the last one still waits for the verdict ([`seal_episode`]).
    pub chunks: Vec<ChunkTransition>,
    /// Every step as a rollout row with its stage name (collection with `record_rollouts`; empty
    /// otherwise): the reference's action as the label, the objects as the reference's belief
    /// holds them (what the rig's router sees), no stage (the rig sees none; a rehearsal's world
    /// gives its ground truth); the last row's name becomes the verdict's label.
    pub rows: Vec<(String, Vec<f32>)>,
    /// The router's per-step stage estimate against the ground truth (a rehearsal with a
    /// learned router only).
    pub stage_audit: Option<StageAudit>,
}

/// Per-step stage estimates against a ground truth, by true stage: every step while the world's
/// task monitor runs (after its decision the simulator's episode would have ended).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StageAudit {
    /// Steps audited.
    pub steps: u64,
    /// Steps whose estimate was the true stage.
    pub correct: u64,
    /// Per true stage: `[steps, correct]`.
    pub by_stage: std::collections::BTreeMap<String, [u64; 2]>,
    /// Per true stage, the steps estimated as each stage (what a wrong estimate took it for).
    #[serde(default)]
    pub confusion: std::collections::BTreeMap<String, std::collections::BTreeMap<String, u64>>,
}

impl StageAudit {
    /// Counts one step.
    pub fn count(&mut self, truth: Stage, estimate: Stage) {
        let hit = u64::from(truth == estimate);
        self.steps += 1;
        self.correct += hit;
        let e = self.by_stage.entry(truth.to_string()).or_default();
        e[0] += 1;
        e[1] += hit;
        *self
            .confusion
            .entry(truth.to_string())
            .or_default()
            .entry(estimate.to_string())
            .or_default() += 1;
    }

    /// Adds `other`'s counts.
    pub fn merge(&mut self, other: &StageAudit) {
        self.steps += other.steps;
        self.correct += other.correct;
        for (k, [n, c]) in &other.by_stage {
            let e = self.by_stage.entry(k.clone()).or_default();
            e[0] += n;
            e[1] += c;
        }
        for (truth, row) in &other.confusion {
            let mine = self.confusion.entry(truth.clone()).or_default();
            for (estimate, n) in row {
                *mine.entry(estimate.clone()).or_default() += n;
            }
        }
    }

    /// The share of steps estimated right (0 with none).
    pub fn accuracy(&self) -> f64 {
        self.correct as f64 / self.steps.max(1) as f64
    }
}

/// Where a rehearsal's ground-truth stage comes from (the world behind the emulated arm).
pub type Truth<'a> = &'a (dyn Fn() -> crate::rig::TrueStage + Sync);

/// What the rig loop keeps of every step: a rollout row.
struct RigRows<'t> {
    episode: u64,
    t0_s: f64,
    truth: Option<Truth<'t>>,
    rows: Vec<(String, Vec<f32>)>,
}

impl RigRows<'_> {
    /// The row of `step`, with the reference's `action` as its label and the objects as
    /// `belief` holds them (what the rig's router sees of them).
    fn push(&mut self, action: Option<[f64; 7]>, belief: &WorldState, step: &StepInfo<'_, RigEnd>) {
        let stage = match self.truth {
            Some(t) => t().stage.to_string(),
            None => torl_sim::rig_episode::UNLABELLED_STAGE.to_owned(),
        };
        let mut record = torl_sim::rig_episode::rig_step_record(
            self.episode,
            self.t0_s,
            stage.clone(),
            step,
            Some(belief),
        );
        if let Some(a) = action {
            record.label = a;
        }
        self.rows.push((stage, crate::collect::row(&record, 0)));
    }
}

/// The settings of one rig episode.
pub struct RigEpisodeSpec<'a> {
    /// The run's configuration.
    pub config: &'a AdaptConfig,
    /// Episode index.
    pub episode: u64,
    /// Longest episode, s.
    pub time_limit_s: f64,
    /// An evaluation trial (its episode index counts the trials).
    pub evaluation: bool,
    /// The ground-truth stage, in a rehearsal with physics (`None` on a real arm).
    pub truth: Option<Truth<'a>>,
}

/// The rig's adaptation chunk source: the window core, routed by a [`WindowRouter`] on what the
/// rig sees, the newest actor snapshot picked up at every boundary. Nothing is left to plan once
/// the scripted reference's plan has run out.
struct RigAdapt<'a, 'r, 's, 't> {
    core: WindowCore<'a>,
    reference: &'r mut Scripted,
    router: &'r mut dyn WindowRouter,
    /// The window being adapted (other windows run the reference).
    window: ContactWindow,
    actor: &'r mut ActorSlot<'s>,
    noise: Option<(&'r mut ChaCha8Rng, [f64; torl_hw::types::ACTION_DIM])>,
    slowest_boundary_s: f64,
    /// Steps run of the current chunk.
    step_in_chunk: usize,
    /// What observers see of the step just run.
    view: StepReference,
    /// The ground truth the router's estimates are audited against, and the audit.
    audit: Option<(Truth<'t>, StageAudit)>,
    /// Every step as a rollout row, when recording.
    rows: Option<RigRows<'t>>,
}

impl<'x> ChunkSource<dyn Robot + 'x, RigEnd> for RigAdapt<'_, '_, '_, '_> {
    type View = StepReference;

    fn view(&self) -> &StepReference {
        &self.view
    }

    fn begin(&mut self, _robot: &(dyn Robot + 'x), obs: &Observation) -> Result<(), PartError> {
        self.core.observe(obs);
        self.router.observe(obs);
        Ok(())
    }

    fn plan(
        &mut self,
        _robot: &(dyn Robot + 'x),
        obs: &Observation,
        _stage: Option<Stage>,
    ) -> Result<Option<Chunk>, PartError> {
        if self.core.queries > 0 && self.reference.plan_complete() {
            return Ok(None);
        }
        let boundary = Instant::now();
        self.actor.refresh();
        let route = self
            .router
            .route(obs, self.reference.belief(), None)?
            .filter(|w| *w == self.window);
        let drive = WindowDrive {
            actor: self.actor.current.as_ref().map(|(a, _)| a),
            scale: None,
            noise: self.noise.as_mut().map(|(rng, std)| (&mut **rng, *std)),
            notes: None,
        };
        self.step_in_chunk = 0;
        let chunk = self
            .core
            .plan(&mut *self.reference, obs, route, false, drive)?;
        self.slowest_boundary_s = self
            .slowest_boundary_s
            .max(boundary.elapsed().as_secs_f64());
        Ok(Some(chunk))
    }

    fn after_step(
        &mut self,
        _robot: &(dyn Robot + 'x),
        step: &StepInfo<'_, RigEnd>,
    ) -> Result<Flow, PartError> {
        self.view.action = self.core.reference_action(self.step_in_chunk);
        self.step_in_chunk += 1;
        self.core.observe(step.obs);
        self.router.observe(step.obs);
        self.reference.observe(step.obs);
        // The belief after the step, as the router reads it at the next query.
        if let Some(rows) = self.rows.as_mut() {
            rows.push(self.view.action, self.reference.belief(), step);
        }
        if let Some((truth, audit)) = self.audit.as_mut()
            && let Some(estimate) = self.router.estimate(step.obs, self.reference.belief())?
        {
            let t = truth();
            if t.running {
                audit.count(t.stage, estimate);
            }
        }
        Ok(Flow::Continue)
    }

    fn chunk_done(
        &mut self,
        _robot: &(dyn Robot + 'x),
        run: &ChunkRun<'_>,
    ) -> Result<(), PartError> {
        Ok(self.core.chunk_done(&mut *self.reference, run)?)
    }

    fn finish(
        &mut self,
        _robot: &(dyn Robot + 'x),
        last: &Observation,
        _end: &RigEnd,
    ) -> Result<(), PartError> {
        Ok(self.core.finish(&mut *self.reference, last, None)?)
    }
}

/// Runs one episode on an Active `robot`: the one episode loop with the rig's adaptation source,
/// the human at the leader arm when collecting, and the rig's end (the reference's plan has run
/// out, or the time limit).
pub fn run_rig_episode(
    robot: &mut dyn Robot,
    reference: &mut Scripted,
    router: &mut dyn WindowRouter,
    actor: &mut ActorSlot<'_>,
    spec: &RigEpisodeSpec<'_>,
    mode: RigMode<'_>,
    settle: Option<(torl_hw::runner::Settled<'_>, u32)>,
) -> Result<RigEpisodeLog> {
    let cfg = spec.config;
    let base = *reference.base_pose();
    let (human, mut noise) = match mode {
        RigMode::Collect {
            human,
            noise,
            noise_std,
        } => (human, Some((noise, noise_std))),
        RigMode::Evaluate => (None, None),
    };
    let record_rows = noise.is_some() && cfg.record_rollouts;
    let mut source = RigAdapt {
        core: WindowCore::new(
            &cfg.layout,
            &cfg.action_scale,
            cfg.refiner.targets.chunk_len,
            spec.episode,
            base,
            cfg.history(),
        ),
        reference,
        router,
        window: cfg.stage.contact_window(),
        actor,
        noise: noise.as_mut().map(|(rng, std)| (&mut **rng, *std)),
        slowest_boundary_s: 0.0,
        step_in_chunk: 0,
        view: StepReference::default(),
        audit: spec.truth.map(|t| (t, StageAudit::default())),
        rows: None,
    };
    let t0 = robot.now_s();
    let mut end = PlanOrTimeLimit::new(t0, spec.time_limit_s);
    if let Some((settled, steps)) = settle {
        end = end.until_settled(settled, steps);
    }
    let mut takeover = Takeover(human);
    source.rows = record_rows.then(|| RigRows {
        episode: spec.episode,
        t0_s: t0,
        truth: spec.truth,
        rows: Vec::new(),
    });
    let run = runner::run_episode(
        robot,
        Parts {
            source: &mut source,
            human: &mut takeover,
            perturb: None,
            end: &mut end,
            observer: &mut Unobserved,
        },
    )?;
    Ok(RigEpisodeLog {
        episode: spec.episode,
        end: run.outcome,
        duration_s: run.duration_s,
        steps: run.steps,
        human_steps: run.human_steps,
        interventions: run.interventions as usize,
        window_chunks: source.core.window_chunks,
        queries: source.core.queries,
        slowest_boundary_s: source.slowest_boundary_s,
        chunks: std::mem::take(&mut source.core.chunks),
        rows: source.rows.take().map(|r| r.rows).unwrap_or_default(),
        stage_audit: source.audit.take().map(|(_, a)| a).filter(|a| a.steps > 0),
    })
}

/// Applies the operator's verdict to an episode's last stored chunk: reward 1 at its last step on
/// a success; terminal unless the time limit cut a failed episode (truncated, still bootstraps).
pub fn seal_episode(chunks: &mut [ChunkTransition], verdict: Verdict, end: RigEnd) {
    let Some(t) = chunks.last_mut() else { return };
    if verdict == Verdict::Success
        && let Some(r) = t.rewards.last_mut()
    {
        *r = 1.0;
    }
    t.truncated = verdict == Verdict::Failure && end == RigEnd::TimeLimit;
    t.terminated = !t.truncated;
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use torl_hw::types::{ACTION_DIM, ControlSource};

    fn chunk() -> ChunkTransition {
        ChunkTransition {
            episode: 0,
            chunk: 0,
            context: vec![0.0; 2],
            reference: vec![[0.0; ACTION_DIM]; 3],
            executed: vec![[0.0; ACTION_DIM]; 3],
            proprio: Vec::new(),
            wrench: [0.0; 12],
            wrench_history: Vec::new(),
            predicted_wrench: Vec::new(),
            rewards: vec![0.0; 3],
            terminated: false,
            truncated: false,
            next_context: vec![0.0; 2],
            sources: vec![ControlSource::Policy; 3],
        }
    }

    #[test]
    fn the_stage_audit_counts_by_true_stage_and_merges() {
        use torl_hw::stage::{Phase, Subtask};
        let stage = |phase| Stage {
            subtask: Subtask::Latch,
            phase,
        };
        let mut a = StageAudit::default();
        a.count(stage(Phase::Flip), stage(Phase::Flip));
        a.count(stage(Phase::Flip), stage(Phase::Approach));
        a.count(stage(Phase::Lock), stage(Phase::Lock));
        assert_eq!((a.steps, a.correct), (3, 2));
        assert_eq!(a.by_stage["latch/flip"], [2, 1]);
        let mut b = StageAudit::default();
        b.count(stage(Phase::Flip), stage(Phase::Flip));
        a.merge(&b);
        assert_eq!(a.by_stage["latch/flip"], [3, 2]);
        assert!((a.accuracy() - 0.75).abs() < 1e-12);
        assert_eq!(StageAudit::default().accuracy(), 0.0);
    }

    #[test]
    fn a_success_rewards_the_last_chunk_and_ends_it() {
        let mut c = vec![chunk(), chunk()];
        seal_episode(&mut c, Verdict::Success, RigEnd::PlanComplete);
        assert_eq!(c[1].rewards, vec![0.0, 0.0, 1.0]);
        assert!(c[1].terminated && !c[1].truncated);
        assert_eq!(c[0].rewards, vec![0.0; 3], "earlier chunks keep no reward");
        assert!(!c[0].terminated);
    }

    #[test]
    fn a_failure_at_the_time_limit_is_truncated_and_one_at_the_plan_end_is_terminal() {
        let mut c = vec![chunk()];
        seal_episode(&mut c, Verdict::Failure, RigEnd::TimeLimit);
        assert!(c[0].truncated && !c[0].terminated);
        assert_eq!(c[0].rewards, vec![0.0; 3]);
        let mut c = vec![chunk()];
        seal_episode(&mut c, Verdict::Failure, RigEnd::PlanComplete);
        assert!(c[0].terminated && !c[0].truncated);
        let mut c = vec![chunk()];
        seal_episode(&mut c, Verdict::Success, RigEnd::TimeLimit);
        assert!(c[0].terminated, "a success is absorbing even at the limit");
        seal_episode(&mut [], Verdict::Success, RigEnd::TimeLimit);
    }
}
