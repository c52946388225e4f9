//! What an adaptation episode does at its chunk boundaries, in sim and on the rig alike (paper
//! §3.2): query the reference for `A_ref` and `Ŵ_ref`, build the refinement context, run the
//! refiner's chunk instead of the reference's when the route says the chunk is inside the contact
//! window, tell the reference what ran, and assemble the window's chunk transitions.
//!
//! `WindowCore` holds that logic once; the sim's and the rig's chunk sources
//! (`episode::SimAdapt`, `rig::RigAdapt`) only add where routes and actors come from.
//!
//! # The replay's view of an episode
//! Only chunks that start inside the contact window are stored. Steps outside the window run the
//! reference unchanged and are collapsed: a stored chunk's successor is the next stored chunk of the
//! same episode, and its span (`torl_rl::targets` module docs) counts every control step from its
//! query to that successor's, the collapsed ones included, so the bootstrap is discounted by the
//! time that actually passed. The last stored chunk's span runs to the episode's last step, where
//! it carries the episode's sparse reward (1 on success) and its terminal flag. An episode cut by
//! the time limit is truncated, not terminal. A chunk cut short by the episode's end is padded with
//! holds to K executed steps; its span is the steps that ran.

use anyhow::{Context, Result};
use nalgebra::Isometry3;
use rand_chacha::ChaCha8Rng;
use torl_hw::runner::{Chunk, ChunkNote, ChunkRun};
use torl_hw::stage::ContactWindow;
use torl_hw::types::{ACTION_DIM, Action, ControlSource, Observation, Pose, WRENCH_DIM};
use torl_policy::history::{HistorySpec, WrenchHistory};
use torl_policy::{Executed, ReferencePolicy};
use torl_rl::context::{ActionScale, ContextLayout, ContextParts};
use torl_rl::refiner::{ActorSnapshot, IcMode, Refiner};
use torl_rl::replay::ChunkTransition;
use torl_sim::seed::standard_normal;

/// The sensed fingertip wrench of `obs` (zero before the first tactile sample).
pub(super) fn wrench_of(obs: &Observation) -> [f64; WRENCH_DIM] {
    obs.tactile
        .as_ref()
        .map(|t| t.wrench)
        .unwrap_or([0.0; WRENCH_DIM])
}

fn proprio(obs: &Observation) -> Vec<f64> {
    let mut p = obs.q_rad.to_vec();
    p.push(obs.gripper_m);
    p
}

/// One chunk boundary's query and context.
pub(super) struct Query {
    pub(super) context: Vec<f32>,
    pub(super) a_ref: Vec<[f64; ACTION_DIM]>,
    pub(super) w_ref: Vec<[f64; WRENCH_DIM]>,
    pub(super) history: Vec<[f64; WRENCH_DIM]>,
    pub(super) wrench: [f64; WRENCH_DIM],
    pub(super) proprio: Vec<f64>,
}

/// Queries `reference` at `obs` and builds the refinement context of the first `k` steps.
pub(super) fn query_context(
    reference: &mut dyn ReferencePolicy,
    obs: &Observation,
    trace: &WrenchHistory,
    layout: &ContextLayout,
    scale: &ActionScale,
    k: usize,
) -> Result<Query> {
    let history = trace.samples();
    let r = reference
        .query(obs, &history)
        .context("querying the reference")?;
    let a_ref: Vec<[f64; ACTION_DIM]> = r.actions.iter().take(k).copied().collect();
    let w_ref: Vec<[f64; WRENCH_DIM]> = r.wrench.iter().take(k).copied().collect();
    let wrench = wrench_of(obs);
    let proprio = proprio(obs);
    let context = layout
        .build(
            &ContextParts {
                z: &r.z,
                proprio: &proprio,
                wrench: &wrench,
                history: &history,
                predicted: &w_ref,
                reference: &a_ref,
            },
            scale,
        )
        .context("building the refinement context")?;
    Ok(Query {
        context,
        a_ref,
        w_ref,
        history,
        wrench,
        proprio,
    })
}

/// The chunk that runs in the window: the actor's (the reference's before warm-up), with
/// exploration noise of `noise`'s std per action dimension when collecting, clamped to the
/// normalised range; and who produced it. Every element draws its normal sample, whatever its
/// std, so one dimension's std leaves the others' noise as it was.
pub(super) fn window_chunk(
    actor: Option<&ActorSnapshot>,
    q: &Query,
    scale: &ActionScale,
    noise: Option<(&mut ChaCha8Rng, [f64; ACTION_DIM])>,
) -> Result<(Vec<[f64; ACTION_DIM]>, Executed)> {
    let mut by = Executed::Reference;
    let mut flat = match actor {
        Some(a) => {
            by = Executed::Other;
            a.act(&q.context).context("running the actor")?
        }
        None => scale.normalise_chunk(&q.a_ref),
    };
    if let Some((rng, std)) = noise
        && std.iter().any(|s| *s > 0.0)
    {
        by = Executed::Other;
        for (i, v) in flat.iter_mut().enumerate() {
            *v = (*v + std[i % ACTION_DIM] as f32 * standard_normal(rng) as f32).clamp(-1.0, 1.0);
        }
    }
    let planned = match by {
        Executed::Other => scale.denormalise_chunk(&flat),
        Executed::Reference => q.a_ref.clone(),
    };
    Ok((planned, by))
}

/// Who drives inside the contact window at a boundary, and how.
pub(super) struct WindowDrive<'a> {
    /// The actor (None: the reference's chunk, before warm-up and for `ref-only`).
    pub(super) actor: Option<&'a ActorSnapshot>,
    /// The scale that actor emits in (None: the core's own, the adapted window's).
    pub(super) scale: Option<&'a ActionScale>,
    /// Exploration noise when collecting: the stream and its std on the normalised chunk.
    pub(super) noise: Option<(&'a mut ChaCha8Rng, [f64; ACTION_DIM])>,
    /// `Some` when observers are shown the boundary, with the critics that value a routed chunk
    /// (`Some(None)`: the route alone).
    pub(super) notes: Option<Option<&'a Refiner>>,
}

/// The boundary logic and the episode's transitions; see the module docs.
pub(super) struct WindowCore<'a> {
    layout: &'a ContextLayout,
    scale: &'a ActionScale,
    /// The scale of the open transition's window (its successor context is built in it).
    open_scale: Option<ActionScale>,
    k: usize,
    episode: u64,
    base: Isometry3<f64>,
    trace: WrenchHistory,
    /// The current chunk's query, who produced it, and whether it was routed.
    current: Option<(Query, Executed, bool)>,
    open: Option<ChunkTransition>,
    /// The stored chunks so far (the last one is still open until the episode ends).
    pub(super) chunks: Vec<ChunkTransition>,
    /// Queries.
    pub(super) queries: u64,
    /// Queries routed to the window.
    pub(super) window_chunks: u64,
    /// Queries whose route differs from the true stage's (sim, learned router).
    pub(super) route_mismatches: u64,
    /// The routed chunk at which the reference's chunk runs instead of the actor's.
    reference_at: Option<u64>,
}

impl<'a> WindowCore<'a> {
    /// The core of episode `episode`: `k`-step chunks in `layout`'s context with the wrench
    /// history `history`, the arm base at `base` (world frame).
    pub(super) fn new(
        layout: &'a ContextLayout,
        scale: &'a ActionScale,
        k: usize,
        episode: u64,
        base: Isometry3<f64>,
        history: HistorySpec,
    ) -> Self {
        WindowCore {
            trace: WrenchHistory::new(history),
            layout,
            scale,
            open_scale: None,
            k,
            episode,
            base,
            current: None,
            open: None,
            chunks: Vec::new(),
            queries: 0,
            window_chunks: 0,
            route_mismatches: 0,
            reference_at: None,
        }
    }

    /// Runs the reference's chunk at routed chunk `at` (0-based) instead of the actor's: a
    /// counterfactual re-run of a logged episode.
    pub(super) fn with_reference_at(mut self, at: Option<u64>) -> Self {
        self.reference_at = at;
        self
    }

    /// The reference's action for step `i` of the current chunk (`None` past its end or before
    /// the first query).
    pub(super) fn reference_action(&self, i: usize) -> Option<[f64; ACTION_DIM]> {
        self.current
            .as_ref()
            .and_then(|(q, _, _)| q.a_ref.get(i).copied())
    }

    /// Folds in an observation (the first, and the one after every step).
    pub(super) fn observe(&mut self, obs: &Observation) {
        self.trace.push(wrench_of(obs));
    }

    /// The boundary at `obs`: query, then the window's chunk when `route` names the window it is
    /// routed to (`mismatch`: the true stage would have routed it elsewhere; false where there is
    /// no truth).
    pub(super) fn plan(
        &mut self,
        reference: &mut dyn ReferencePolicy,
        obs: &Observation,
        route: Option<ContactWindow>,
        mismatch: bool,
        drive: WindowDrive<'_>,
    ) -> Result<Chunk> {
        let routed = route.is_some();
        let scale = drive.scale.unwrap_or(self.scale);
        let q = query_context(reference, obs, &self.trace, self.layout, scale, self.k)?;
        self.queries += 1;
        self.route_mismatches += u64::from(mismatch);
        // The previous stored chunk's successor is this one (collapsed across non-window steps).
        if routed && let Some(mut t) = self.open.take() {
            t.next_context = q.context.clone();
            self.chunks.push(t);
        }
        let (planned, by) = if routed {
            let swapped = self.reference_at == Some(self.window_chunks);
            self.window_chunks += 1;
            if swapped {
                window_chunk(None, &q, scale, None)?
            } else {
                window_chunk(drive.actor, &q, scale, drive.noise)?
            }
        } else {
            (q.a_ref.clone(), Executed::Reference)
        };
        let note = match drive.notes {
            Some(critics) => Some(note(critics, scale, &q, &planned, route)?),
            None => None,
        };
        if routed {
            self.open_scale = Some(scale.clone());
        }
        self.current = Some((q, by, routed));
        Ok(Chunk {
            actions: planned
                .iter()
                .take(self.k)
                .map(|a| Action::from_array(*a))
                .collect(),
            note,
        })
    }

    /// The chunk has ended: the reference is told what ran, and a routed chunk becomes the open
    /// transition (the previous open one is stored); the steps of a chunk outside the window
    /// lengthen the open transition's span.
    pub(super) fn chunk_done(
        &mut self,
        reference: &mut dyn ReferencePolicy,
        run: &ChunkRun<'_>,
    ) -> Result<()> {
        let Some((q, by, routed)) = self.current.take() else {
            return Ok(());
        };
        let deviated = by == Executed::Other
            || run
                .steps
                .iter()
                .any(|s| !s.unmodified || s.source == ControlSource::Human);
        let reference_steps = run.steps.iter().filter(|s| s.ran_planned).count();
        if let Some(last) = run.steps.last() {
            let commanded = Pose::from_isometry(&(self.base * last.ee_target));
            let by = if deviated { Executed::Other } else { by };
            reference.executed(reference_steps, by, &commanded);
        }
        let ran = run.steps.len();
        if !routed {
            // Collapsed steps: they lengthen the open chunk's span.
            if let Some(t) = self.open.as_mut() {
                t.rewards.extend(std::iter::repeat_n(0.0, ran));
            }
            return Ok(());
        }
        let last_gripper = run.steps.last().map_or(0.0, |s| s.action.gripper_m);
        let mut executed: Vec<[f64; ACTION_DIM]> =
            run.steps.iter().map(|s| s.action.to_array()).collect();
        let mut sources: Vec<ControlSource> = run.steps.iter().map(|s| s.source).collect();
        while executed.len() < self.k {
            executed.push(Action::hold(last_gripper).to_array());
            sources.push(ControlSource::Policy);
        }
        if let Some(t) = self.open.take() {
            self.chunks.push(t);
        }
        self.open = Some(ChunkTransition {
            episode: self.episode,
            chunk: self.window_chunks - 1,
            context: q.context,
            reference: q.a_ref,
            executed,
            proprio: q.proprio,
            wrench: q.wrench,
            wrench_history: q.history,
            predicted_wrench: q.w_ref,
            rewards: vec![0.0; ran.max(1)],
            terminated: false,
            truncated: false,
            next_context: Vec::new(),
            sources,
        });
        Ok(())
    }

    /// The episode has ended at `last`: the open transition gets the context where it stopped (a
    /// truncated chunk bootstraps from it) and, when `seal` is given, its reward and flags
    /// (`(success, truncated)`); on the rig the operator's verdict seals it later.
    pub(super) fn finish(
        &mut self,
        reference: &mut dyn ReferencePolicy,
        last: &Observation,
        seal: Option<(bool, bool)>,
    ) -> Result<()> {
        let Some(mut t) = self.open.take() else {
            return Ok(());
        };
        if let Some((success, truncated)) = seal {
            if let Some(r) = t.rewards.last_mut()
                && success
            {
                *r = 1.0;
            }
            t.terminated = !truncated;
            t.truncated = truncated;
        }
        let scale = self.open_scale.as_ref().unwrap_or(self.scale);
        t.next_context =
            query_context(reference, last, &self.trace, self.layout, scale, self.k)?.context;
        self.chunks.push(t);
        Ok(())
    }
}

/// The boundary as observers see it: the route and the critics' values of a routed chunk (its
/// actions normalised by `scale`, the routed window's).
fn note(
    critics: Option<&Refiner>,
    scale: &ActionScale,
    q: &Query,
    planned: &[[f64; ACTION_DIM]],
    route: Option<ContactWindow>,
) -> Result<ChunkNote> {
    let (mut q_task, mut q_ic) = (None, None);
    if let (Some(critics), true) = (critics, route.is_some()) {
        let a = scale.normalise_chunk(planned);
        q_task = critics.q_task(&q.context, &a)?.first().copied();
        if critics.config().ic == IcMode::On {
            q_ic = critics.q_ic(&q.context, &a)?.first().copied();
        }
    }
    Ok(ChunkNote {
        routed: route.is_some(),
        window: route,
        q_task,
        q_ic,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use torl_hw::runner::StepDone;
    use torl_policy::{ReferenceChunk, ReferenceError};

    const K: usize = 10;

    /// A reference that always asks to hold still.
    struct Still;

    impl ReferencePolicy for Still {
        fn horizon(&self) -> usize {
            K
        }
        fn z_dim(&self) -> usize {
            0
        }
        fn observe(&mut self, _obs: &Observation) {}
        fn query(
            &mut self,
            _obs: &Observation,
            _history: &[[f64; WRENCH_DIM]],
        ) -> Result<ReferenceChunk, ReferenceError> {
            Ok(ReferenceChunk {
                actions: vec![Action::hold(0.04).to_array(); K],
                wrench: vec![[0.0; WRENCH_DIM]; K],
                z: Vec::new(),
            })
        }
        fn executed(&mut self, _steps: usize, _by: Executed, _commanded: &Pose) {}
    }

    fn obs() -> Observation {
        let pose = Pose::from_isometry(&Isometry3::identity());
        Observation {
            t_s: 0.0,
            joint_stamp_s: 0.0,
            q_rad: [0.0; 6],
            qd_rad_s: [0.0; 6],
            gripper_m: 0.04,
            ee_pose: pose,
            ee_target: pose,
            tactile: None,
        }
    }

    fn steps(n: usize, source: ControlSource) -> Vec<StepDone> {
        (0..n)
            .map(|_| StepDone {
                action: Action::hold(0.04),
                source,
                ran_planned: source == ControlSource::Policy,
                unmodified: true,
                ee_target: Isometry3::identity(),
            })
            .collect()
    }

    /// Runs one chunk through the core: planned on `route`, then `ran` of its steps by `source`.
    fn chunk(core: &mut WindowCore<'_>, routed: bool, ran: usize, source: ControlSource) {
        let route = routed.then_some(ContactWindow::Latch);
        let drive = WindowDrive {
            actor: None,
            scale: None,
            noise: None,
            notes: None,
        };
        core.plan(&mut Still, &obs(), route, false, drive).unwrap();
        let done = steps(ran, source);
        let run = ChunkRun {
            steps: &done,
            planned: K,
            episode_ended: ran < K,
        };
        core.chunk_done(&mut Still, &run).unwrap();
    }

    /// A gripper std of 0 leaves the gripper as commanded, and the other dimensions get the noise
    /// they get when every dimension explores (each element draws its sample either way).
    #[test]
    fn a_still_gripper_leaves_the_other_dimensions_noise_unchanged() {
        use rand::SeedableRng;
        let scale = ActionScale::default();
        let a_ref = vec![[0.001, 0.0, -0.002, 0.0, 0.01, 0.0, 0.03]; K];
        let q = Query {
            context: Vec::new(),
            a_ref: a_ref.clone(),
            w_ref: Vec::new(),
            history: Vec::new(),
            wrench: [0.0; WRENCH_DIM],
            proprio: Vec::new(),
        };
        let run = |std: [f64; ACTION_DIM]| {
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            window_chunk(None, &q, &scale, Some((&mut rng, std))).unwrap()
        };
        let (all, by_all) = run([0.05; ACTION_DIM]);
        let mut still_std = [0.05; ACTION_DIM];
        still_std[ACTION_DIM - 1] = 0.0;
        let (still, by_still) = run(still_std);
        assert_eq!((by_all, by_still), (Executed::Other, Executed::Other));
        for (j, (a, b)) in all.iter().zip(&still).enumerate() {
            assert_eq!(a[..6], b[..6], "step {j}: the other dimensions' noise");
            assert!(
                (b[6] - a_ref[j][6]).abs() < 1e-6,
                "step {j}: the gripper as commanded"
            );
            assert!(
                (a[6] - a_ref[j][6]).abs() > 1e-6,
                "step {j}: the gripper explores"
            );
        }
    }

    /// The discount follows the time that passed: steps outside the window lengthen the stored
    /// chunk before them, and the last stored chunk's span (and its reward) runs to the episode's
    /// last step.
    #[test]
    fn collapsed_steps_lengthen_the_span_and_the_reward_sits_at_the_last_step() {
        let layout = ContextLayout::default();
        let scale = ActionScale::default();
        let mut core = WindowCore::new(
            &layout,
            &scale,
            K,
            3,
            Isometry3::identity(),
            HistorySpec::default(),
        );
        core.observe(&obs());
        chunk(&mut core, true, K, ControlSource::Policy);
        chunk(&mut core, false, K, ControlSource::Human);
        chunk(&mut core, false, K, ControlSource::Human);
        chunk(&mut core, true, K, ControlSource::Human);
        chunk(&mut core, false, 4, ControlSource::Policy);
        core.finish(&mut Still, &obs(), Some((true, false)))
            .unwrap();
        let c = &core.chunks;
        assert_eq!(c.len(), 2, "only routed chunks are stored");
        assert_eq!(
            c[0].span_steps(),
            3 * K,
            "its own K and two collapsed chunks"
        );
        assert!(c[0].rewards.iter().all(|r| *r == 0.0));
        assert!(!c[0].terminated);
        assert_eq!(c[1].span_steps(), K + 4, "to the episode's last step");
        assert_eq!(c[1].rewards[K + 3], 1.0, "the success at the last step");
        assert_eq!(c[1].rewards.iter().sum::<f64>(), 1.0);
        assert!(c[1].terminated && !c[1].truncated);
        assert_eq!(c[1].executed.len(), K, "the executed chunk stays K steps");
        assert_eq!(c[1].sources, vec![ControlSource::Human; K]);
    }

    /// In an evaluation with one refiner per window, a routed chunk's context (whose last group
    /// is the reference chunk, normalised) is built in that window's refiner's scale, not the
    /// core's; and the open transition's successor context at the episode's end in the same.
    #[test]
    fn a_routed_window_builds_its_context_in_its_own_scale() {
        let layout = ContextLayout::default();
        let core_scale = ActionScale::default();
        let own = ActionScale {
            gripper_centre_m: 0.05,
            gripper_half_range_m: 0.02,
            ..ActionScale::default()
        };
        let mut core = WindowCore::new(
            &layout,
            &core_scale,
            K,
            0,
            Isometry3::identity(),
            HistorySpec::default(),
        );
        core.observe(&obs());
        let drive = WindowDrive {
            actor: None,
            scale: Some(&own),
            noise: None,
            notes: None,
        };
        let route = Some(ContactWindow::EggGrasp);
        core.plan(&mut Still, &obs(), route, false, drive).unwrap();
        let (q, ..) = core.current.as_ref().unwrap();
        let gripper = q.context[q.context.len() - 1];
        // The held 0.04 m opening: −0.5 in the window's scale, +0.14 in the core's.
        assert!((gripper - (-0.5)).abs() < 1e-6, "{gripper}");
        let done = steps(K, ControlSource::Policy);
        let run = ChunkRun {
            steps: &done,
            planned: K,
            episode_ended: false,
        };
        core.chunk_done(&mut Still, &run).unwrap();
        core.finish(&mut Still, &obs(), Some((false, true)))
            .unwrap();
        let next = &core.chunks[0].next_context;
        assert!((next[next.len() - 1] - (-0.5)).abs() < 1e-6);
    }
}
