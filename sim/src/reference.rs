//! The scripted reference (docs/design.md §6.1): the expert's plan computed from *nominal* conditions, queried
//! at each chunk boundary for an H-step action chunk and the wrench it expects over those steps.
//!
//! It plans on a [`NominalBelief`] of the unshifted scene: objects where they were perceived at the
//! start, moving only with the gripper, and the scene file's nominal friction, stiffness and keeper
//! edge. Under a shift it therefore fails in the ways the physics makes it fail (a keeper edge past
//! where it presses, a stiffer spring, an offset holder), not by injected noise.
//!
//! A query looks H steps ahead on copies of the plan and of the belief: the belief is fed the planned
//! TCP and gripper command, so it knows what the plan expects to hold and how far the latch should
//! have turned at every step. The predicted wrench `Ŵ_ref` comes from a documented nominal model of
//! that planned contact ([`WrenchModelConfig`]).
//!
//! Between queries the loop tells the reference what ran: the reference's own steps advance its plan,
//! and anybody else's (a refiner's chunk, a human's correction) also re-anchors it to where the arm
//! was actually sent.

use crate::belief::NominalBelief;
use crate::expert::{Expert, ExpertConfig, PlanCursor};
use crate::scene::SceneConfig;
use crate::task::Task;
use crate::world::WorldState;
use nalgebra::{Isometry3, Translation3, Vector3};
use serde::{Deserialize, Serialize};
use torl_hw::types::{Action, Observation, Pose, WRENCH_DIM};

/// The nominal model of the fingertip wrench the reference's plan implies, per pad
/// `[fx fy fz τx τy τz]` in the pad frame (z the normal into the pad).
///
/// - **Squeeze**: on an object the planned opening closes on, each pad's normal force is
///   `squeeze_transfer × min(kp × (width − commanded opening), max_force)` with the gripper's
///   nominal `kp_n_per_m` and `max_force_n`. Only part of the commanded finger force reaches the pad
///   in the simulated (and real) gripper: the soft contact gives way and the finger lags.
/// - **Latch push**: while the plan holds the latch handle, the return spring resists with
///   `min(spring × θ, detent) / arm_length` at the handle (θ the planned hinge angle); the pushing
///   pad (the right one, for the default scene's flip direction) carries half of it on top of the
///   squeeze, the other pad half less.
/// - Shear and moments are not modelled (zero): their sign and size depend on contact details a
///   nominal model does not know.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WrenchModelConfig {
    /// Fraction of the commanded squeeze force that reaches each pad, 1. Default 0.17 (a nominal
    /// latch grip commands ≈10 N and the pads read ≈1.7 N each).
    pub squeeze_transfer: f64,
}

impl Default for WrenchModelConfig {
    fn default() -> Self {
        WrenchModelConfig {
            squeeze_transfer: 0.17,
        }
    }
}

/// Settings of the scripted reference.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReferenceConfig {
    /// Reference horizon H, steps. Default 50 (paper Table hyperparameters).
    pub horizon: usize,
    /// The predicted-wrench model.
    pub wrench: WrenchModelConfig,
}

impl Default for ReferenceConfig {
    fn default() -> Self {
        ReferenceConfig {
            horizon: 50,
            wrench: WrenchModelConfig::default(),
        }
    }
}

/// One reference query: H actions and the wrench expected after each.
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceChunk {
    /// The planned actions, H × 7-D.
    pub actions: Vec<Action>,
    /// The predicted fingertip wrench after each action, H × 12 `[L fx fy fz τx τy τz, R …]`.
    pub wrench: Vec<[f64; WRENCH_DIM]>,
}

/// Who produced the steps executed since the last query.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Executed {
    /// The reference's own actions.
    Reference,
    /// Someone else's (a refiner or a human): the plan re-anchors to the commanded pose.
    Other,
}

/// The scripted reference; see the module docs.
#[derive(Debug, Clone)]
pub struct ScriptedReference {
    config: ReferenceConfig,
    belief: NominalBelief,
    cursor: PlanCursor,
    last_gripper_m: f64,
    /// The belief at the last query: the plan's next chunk is planned from it, as the query did.
    queried: Option<WorldState>,
}

impl ScriptedReference {
    /// A reference for `task` planning on `belief` (built on the nominal scene), starting from the
    /// first observation `obs`.
    pub fn new(
        config: ReferenceConfig,
        expert: &ExpertConfig,
        task: Task,
        mut belief: NominalBelief,
        obs: &Observation,
    ) -> Self {
        belief.update(obs);
        let tcp = Pose::from_isometry(&(belief.base_pose() * obs.ee_pose.to_isometry()));
        let cursor = PlanCursor::new(Expert::new(
            expert.clone(),
            belief.scene(),
            task,
            &tcp,
            obs.gripper_m,
        ));
        ScriptedReference {
            config,
            belief,
            cursor,
            last_gripper_m: obs.gripper_m,
            queried: None,
        }
    }

    /// The settings.
    pub fn config(&self) -> &ReferenceConfig {
        &self.config
    }

    /// The believed state.
    pub fn belief(&self) -> &WorldState {
        self.belief.state()
    }

    /// The arm base in the world frame, as the belief has it.
    pub fn base_pose(&self) -> &Isometry3<f64> {
        self.belief.base_pose()
    }

    /// Whether the plan has been executed to its end (later chunks only hold).
    pub fn plan_complete(&self) -> bool {
        self.cursor.finished()
    }

    /// Folds in one observation (call after every control step).
    pub fn observe(&mut self, obs: &Observation) {
        self.belief.update(obs);
    }

    /// The next H planned actions from the current belief, with their predicted wrench; the plan
    /// itself does not advance. Once the plan has run out, the chunk holds the gripper.
    pub fn query(&mut self) -> ReferenceChunk {
        self.queried = Some(self.belief.state().clone());
        let mut cursor = self.cursor.clone();
        let mut belief = self.belief.clone();
        let base_inv = belief.base_pose().inverse();
        let start = belief.state().clone();
        // The plan's own commanded TCP: the measured one lags it by the tracking error.
        let mut tcp = cursor.commanded_position_m();
        let mut gripper = self.last_gripper_m;
        let mut obs = planned_observation(&start);
        let h = self.config.horizon;
        let (mut actions, mut wrench) = (Vec::with_capacity(h), Vec::with_capacity(h));
        for _ in 0..h {
            let a = cursor
                .next(|| belief.state().clone())
                .unwrap_or(Action::hold(gripper));
            tcp += Vector3::from(a.delta_position_m);
            gripper = a.gripper_m;
            obs.t_s += self.cursor.control_period_s();
            obs.gripper_m = gripper;
            obs.ee_pose = Pose::from_isometry(
                &(base_inv
                    * Isometry3::from_parts(
                        Translation3::from(tcp),
                        nalgebra::UnitQuaternion::identity(),
                    )),
            );
            belief.update(&obs);
            wrench.push(nominal_wrench(
                belief.state(),
                belief.scene(),
                gripper,
                &self.config.wrench,
            ));
            actions.push(a);
        }
        ReferenceChunk { actions, wrench }
    }

    /// `steps` control steps ran since the last query (or call), produced by `by`; `commanded` is
    /// the TCP target the robot was last sent (world frame).
    pub fn executed(&mut self, steps: usize, by: Executed, commanded: &Pose) {
        let state = self
            .queried
            .take()
            .unwrap_or_else(|| self.belief.state().clone());
        for _ in 0..steps {
            if let Some(a) = self.cursor.next(|| state.clone()) {
                self.last_gripper_m = a.gripper_m;
            }
        }
        if by == Executed::Other {
            self.cursor.interrupt();
            self.cursor.sync(commanded);
        }
    }
}

/// An observation carrying only what the belief reads (time, joints, opening, TCP).
fn planned_observation(s: &WorldState) -> Observation {
    Observation {
        t_s: s.t_s,
        joint_stamp_s: s.t_s,
        q_rad: s.q_rad,
        qd_rad_s: [0.0; 6],
        gripper_m: s.gripper_m,
        ee_pose: Pose::from_isometry(&Isometry3::identity()),
        ee_target: Pose::from_isometry(&Isometry3::identity()),
        tactile: None,
    }
}

/// The nominal wrench of the believed contact `s` with the gripper commanded to `gripper_m`; see
/// [`WrenchModelConfig`].
pub fn nominal_wrench(
    s: &WorldState,
    scene: &SceneConfig,
    gripper_m: f64,
    model: &WrenchModelConfig,
) -> [f64; WRENCH_DIM] {
    let mut w = [0.0; WRENCH_DIM];
    let width = if s.pads_on_latch[0] {
        2.0 * scene.latch.handle_radius_m
    } else if s.pads_on_cup[0] {
        2.0 * scene.cup.radius_m
    } else if s.pads_on_egg[0] {
        2.0 * scene.egg.radius_m
    } else {
        return w;
    };
    let angle = s.pads_on_latch[0].then_some(s.latch_angle_rad);
    pad_normals(scene, width, gripper_m, angle, model, &mut w);
    w
}

/// The nominal wrench of a latch handle held at hinge angle `angle_rad` with the gripper commanded
/// to `gripper_m` (the latch case of [`nominal_wrench`], for an operator that compares the pads
/// with what the grip should read).
pub fn nominal_latch_wrench(
    scene: &SceneConfig,
    gripper_m: f64,
    angle_rad: f64,
    model: &WrenchModelConfig,
) -> [f64; WRENCH_DIM] {
    let mut w = [0.0; WRENCH_DIM];
    let width = 2.0 * scene.latch.handle_radius_m;
    pad_normals(scene, width, gripper_m, Some(angle_rad), model, &mut w);
    w
}

/// The two pads' normal forces of [`WrenchModelConfig`]'s model on an object `width_m` wide,
/// pushed along the latch's arc when `latch_angle_rad` is given.
fn pad_normals(
    scene: &SceneConfig,
    width_m: f64,
    gripper_m: f64,
    latch_angle_rad: Option<f64>,
    model: &WrenchModelConfig,
    w: &mut [f64; WRENCH_DIM],
) {
    let g = &scene.gripper;
    let squeeze =
        model.squeeze_transfer * (g.kp_n_per_m * (width_m - gripper_m).max(0.0)).min(g.max_force_n);
    let push = latch_angle_rad.map_or(0.0, |a| {
        let l = &scene.latch;
        (l.spring_nm_per_rad * a.max(0.0)).min(l.detent_torque_nm) / l.arm_length_m
    });
    w[2] = (squeeze - 0.5 * push).max(0.0);
    w[8] = squeeze + 0.5 * push;
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::belief::BeliefConfig;
    use crate::robot::SimRobot;
    use crate::world::StartPoses;
    use torl_hw::robot::Robot;

    #[test]
    fn a_query_looks_ahead_without_advancing_and_predicts_the_latch_grip() {
        let scene = SceneConfig::load_default().unwrap();
        let starts = StartPoses::nominal(&scene);
        let mut robot = SimRobot::new(&scene, starts).unwrap();
        robot.configure().unwrap();
        let obs = robot.read().unwrap();
        let belief = NominalBelief::new(&scene, starts, BeliefConfig::default()).unwrap();
        let mut r = ScriptedReference::new(
            ReferenceConfig::default(),
            &ExpertConfig::default(),
            Task::Latch,
            belief,
            &obs,
        );
        let first = r.query();
        assert_eq!(first.actions.len(), 50);
        assert_eq!(first.wrench.len(), 50);
        assert_eq!(r.query(), first, "a query does not advance the plan");
        // Walk the plan chunk by chunk until its lookahead closes on the latch handle.
        let pose = Pose::from_isometry(&Isometry3::identity());
        let mut gripping = None;
        for k in 0..40 {
            let q = r.query();
            // The grip starts within this chunk's first K steps.
            if let Some(i) = q.wrench.iter().position(|w| w[8] > 0.5).filter(|i| *i < 10) {
                gripping = Some((k, i, q));
                break;
            }
            r.executed(10, Executed::Reference, &pose);
        }
        let (_, i, q) = gripping.expect("the plan never grips the latch");
        assert!(q.actions[i].gripper_m < 2.0 * scene.latch.handle_radius_m);
        // Within the horizon the plan starts to flip the latch: the spring's push shows on the
        // pushing pad.
        let planned_push = q.wrench.iter().map(|w| w[8] - w[2]).fold(0.0, f64::max);
        assert!(planned_push > 0.1, "no planned push: {planned_push} N");
    }

    #[test]
    fn nothing_held_means_no_predicted_wrench() {
        let scene = SceneConfig::load_default().unwrap();
        let robot = SimRobot::new(&scene, StartPoses::nominal(&scene)).unwrap();
        let s = robot.world().state();
        let w = nominal_wrench(&s, &scene, 0.0, &WrenchModelConfig::default());
        assert_eq!(w, [0.0; WRENCH_DIM]);
        let mut held = s.clone();
        held.pads_on_latch = [true; 2];
        held.latch_angle_rad = 1.0;
        let w = nominal_wrench(&held, &scene, 0.007, &WrenchModelConfig::default());
        let l = &scene.latch;
        let push = l.detent_torque_nm.min(l.spring_nm_per_rad) / l.arm_length_m;
        assert!((w[8] - w[2] - push).abs() < 1e-9, "{w:?}");
    }
}
