//! The rig's adaptation episode (`adapt::rig::run_rig_episode`) on the mock arm: the reference's
//! belief routes its latch window, the window chunks are stored whole (K steps each, contexts
//! chained), a take-over inside the window is labelled `human` step by step and counted once, and
//! the rest of the chunk the human cut into holds (labelled `policy`).

#![allow(clippy::unwrap_used)]

use nalgebra::Isometry3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use torl_experiments::adapt::config::{AdaptConfig, Variant};
use torl_experiments::adapt::rig::{
    ActorSlot, BeliefRouter, RigEpisodeSpec, RigMode, WindowRouter, run_rig_episode,
};
use torl_experiments::adapt::scripted;
use torl_hw::description::{RobotDescription, piper_urdf_path};
use torl_hw::intervention::HumanInput;
use torl_hw::kinematics::ArmKinematics;
use torl_hw::mock::{MockConfig, MockRobot};
use torl_hw::robot::Robot;
use torl_hw::types::{Action, ControlSource, Observation};
use torl_sim::rig_episode::RigEnd;
use torl_sim::scene::{SceneConfig, default_scene_path};
use torl_sim::task::{ContactWindow, Stage, Task};
use torl_sim::world::{StartPoses, WorldState};

/// A human who holds the arm for `len` polls, starting at the `from`-th poll inside the window.
struct Holder {
    polls: u64,
    from: u64,
    len: u64,
    routed: Arc<AtomicBool>,
}

impl HumanInput for Holder {
    fn human_action(&mut self, _commanded: &Isometry3<f64>) -> Option<Action> {
        if !self.routed.load(Ordering::SeqCst) {
            return None;
        }
        self.polls += 1;
        (self.from..self.from + self.len)
            .contains(&self.polls)
            .then(|| Action::hold(0.0))
    }

    fn human_in_control(&self) -> bool {
        false
    }
}

/// The belief router, also telling the human when the window is on.
struct Watched {
    inner: BeliefRouter,
    routed: Arc<AtomicBool>,
}

impl WindowRouter for Watched {
    fn observe(&mut self, obs: &Observation) {
        self.inner.observe(obs);
    }

    fn route(
        &mut self,
        obs: &Observation,
        belief: &WorldState,
        stage: Option<Stage>,
    ) -> anyhow::Result<Option<ContactWindow>> {
        let r = self.inner.route(obs, belief, stage)?;
        self.routed
            .store(r == Some(ContactWindow::Latch), Ordering::SeqCst);
        Ok(r)
    }
}

#[test]
fn a_take_over_in_the_window_is_labelled_and_the_cut_chunk_holds() {
    let scene = SceneConfig::load_default().unwrap();
    let cfg = AdaptConfig::new(Variant::Full, default_scene_path())
        .resolve()
        .unwrap();
    let kin = ArmKinematics::piper(&RobotDescription::from_urdf_file(&piper_urdf_path()).unwrap())
        .unwrap();
    let mut robot = MockRobot::new(kin, scene.safety.clone(), MockConfig::default());
    robot.configure().unwrap();
    robot.activate().unwrap();
    let obs = robot.read().unwrap();
    let mut reference =
        scripted::scripted(&cfg, Task::Latch, &scene, StartPoses::nominal(&scene), &obs).unwrap();
    let routed = Arc::new(AtomicBool::new(false));
    let mut router = Watched {
        inner: BeliefRouter::new(&scene, Task::Latch),
        routed: routed.clone(),
    };
    // Steps 4..=6 of the window's first chunk: the human, then holds to the chunk's end.
    let mut human = Holder {
        polls: 0,
        from: 4,
        len: 3,
        routed,
    };
    let spec = RigEpisodeSpec {
        config: &cfg,
        episode: 7,
        time_limit_s: Task::Latch.time_limit_s(&scene),
        evaluation: false,
        truth: None,
    };
    let mut actor = ActorSlot {
        current: None,
        learner: None,
    };
    let log = run_rig_episode(
        &mut robot,
        &mut reference,
        &mut router,
        &mut actor,
        &spec,
        RigMode::Collect {
            human: Some(&mut human),
            noise: Box::new(ChaCha8Rng::seed_from_u64(3)),
            noise_std: [0.0; 7],
        },
        None,
    )
    .unwrap();
    assert_eq!(log.end, RigEnd::PlanComplete);
    assert!(
        log.window_chunks >= 2,
        "the belief routes the latch window: {log:?}"
    );
    assert_eq!(log.chunks.len() as u64, log.window_chunks);
    assert_eq!((log.human_steps, log.interventions), (3, 1));
    let k = cfg.refiner.targets.chunk_len;
    for c in &log.chunks {
        assert_eq!((c.executed.len(), c.sources.len()), (k, k));
        assert_eq!(c.episode, 7);
        assert_eq!(c.context.len(), cfg.layout.dim());
        assert_eq!(c.next_context.len(), cfg.layout.dim());
    }
    for pair in log.chunks.windows(2) {
        assert_eq!(pair[0].next_context, pair[1].context, "contexts chain");
    }
    let first = &log.chunks[0];
    let human: Vec<usize> = (0..k)
        .filter(|&i| first.sources[i] == ControlSource::Human)
        .collect();
    assert_eq!(human, vec![3, 4, 5]);
    // After the hand-back the chunk holds where the human left the arm.
    for i in 6..k {
        assert_eq!(first.sources[i], ControlSource::Policy);
        assert_eq!(&first.executed[i][..6], &[0.0; 6], "step {i} holds");
    }
}
