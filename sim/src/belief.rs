//! A kinematic belief of the latch box, for backends without privileged state (the rig).
//!
//! The scripted expert plans from a [`WorldState`]. In sim that state is the true physical state.
//! On the rig nothing measures the objects, so the expert plans from this belief instead: every
//! object starts at its nominal pose from the scene file and then moves only as a rigid body with
//! the gripper. An object counts as held once the measured opening has closed to its width with the
//! TCP around it. When the gripper opens again the object stays where it was let go. The latch is
//! the exception: it stays flipped only past its locking angle and otherwise springs back to 0.
//! This is the "plan from nominal conditions" model. The belief never claims contact forces, breakage
//! or success. Those need sensors, or an operator's judgement on the rig.

use crate::scene::SceneConfig;
use crate::world::{StartPoses, World, WorldError, WorldState};
use nalgebra::{Isometry3, Vector3};
use torl_hw::Observation;
use torl_hw::description::RobotDescription;

/// The settings of the belief, with documented defaults.
#[derive(Debug, Clone, PartialEq)]
pub struct BeliefConfig {
    /// The opening must be within this of the object's width (or below it) to hold it, m. Default 0.004.
    pub grasp_margin_m: f64,
    /// Horizontal distance from the TCP to the object's axis that still counts as around it, m.
    /// Default 0.02.
    pub grasp_radius_m: f64,
    /// Opening above width + this releases a held object, m. Default 0.008.
    pub release_margin_m: f64,
}

impl Default for BeliefConfig {
    fn default() -> Self {
        BeliefConfig {
            grasp_margin_m: 0.004,
            grasp_radius_m: 0.02,
            release_margin_m: 0.008,
        }
    }
}

/// What the gripper holds in the belief.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Held {
    /// The cup, at this offset from the TCP (world frame).
    Cup(Vector3<f64>),
    /// The egg, at this offset from the TCP.
    Egg(Vector3<f64>),
    /// The latch handle.
    Latch,
}

/// The kinematic belief; see the module docs.
#[derive(Debug, Clone)]
pub struct NominalBelief {
    config: BeliefConfig,
    scene: SceneConfig,
    base: Isometry3<f64>,
    state: WorldState,
    held: Option<Held>,
}

impl NominalBelief {
    /// Objects at their `starts` poses, as a freshly built world would place them, on the nominal
    /// fixtures and objects: the episode's physical variation in `starts` (keeper edge, holder
    /// registration, egg size) is not perceived ([`StartPoses::perceived`]).
    pub fn new(
        scene: &SceneConfig,
        starts: StartPoses,
        config: BeliefConfig,
    ) -> Result<Self, WorldError> {
        let description = RobotDescription::from_urdf_file(&scene.urdf_path())
            .map_err(|e| WorldError::Arm(e.into()))?;
        let world = World::new(
            scene,
            &description,
            &scene.arm.q_initial_rad,
            starts.perceived(),
        )?;
        Ok(NominalBelief {
            config,
            scene: scene.clone(),
            base: world.handles().arm.base_pose,
            state: world.state(),
            held: None,
        })
    }

    /// Puts the objects where an episode starts them on the table (cup and egg centres `[x, y]`,
    /// latch angle and lock), for a belief told its episode's start: the simulator's own start
    /// state, or a recording's first row. Heights and orientations stay the belief's own (as
    /// spawned on the nominal scene): the belief knows where an object stands, not how far it
    /// settled into its support, which the rig never measures. Nothing is held afterwards.
    pub fn place_objects(
        &mut self,
        cup_xy_m: [f64; 2],
        egg_xy_m: [f64; 2],
        latch_angle_rad: f64,
        latch_locked: bool,
    ) {
        let s = &mut self.state;
        s.cup.position_m[..2].copy_from_slice(&cup_xy_m);
        s.egg.position_m[..2].copy_from_slice(&egg_xy_m);
        s.latch_angle_rad = latch_angle_rad;
        s.latch_locked = latch_locked;
        self.held = None;
    }

    /// The pose of the arm base in the world frame.
    pub fn base_pose(&self) -> &Isometry3<f64> {
        &self.base
    }

    /// The scene the belief was built from.
    pub fn scene(&self) -> &SceneConfig {
        &self.scene
    }

    /// The believed state.
    pub fn state(&self) -> &WorldState {
        &self.state
    }

    /// Folds in one measured observation (base-frame TCP, gripper opening) and returns the belief.
    pub fn update(&mut self, obs: &Observation) -> &WorldState {
        let tcp = (self.base * obs.ee_pose.to_isometry()).translation.vector;
        let s = &mut self.state;
        s.t_s = obs.t_s;
        s.q_rad = obs.q_rad;
        s.qd_rad_s = obs.qd_rad_s;
        s.gripper_m = obs.gripper_m;
        s.tcp_position_m = tcp.into();
        self.held = match self.held {
            None => self.grasp(&tcp, obs.gripper_m),
            Some(h) => self.carry(h, &tcp, obs.gripper_m),
        };
        let s = &mut self.state;
        s.pads_on_cup = [matches!(self.held, Some(Held::Cup(_))); 2];
        s.pads_on_egg = [matches!(self.held, Some(Held::Egg(_))); 2];
        s.pads_on_latch = [matches!(self.held, Some(Held::Latch)); 2];
        s.robot_on = [s.pads_on_cup[0], s.pads_on_egg[0], s.pads_on_latch[0]];
        &self.state
    }

    fn closes_on(&self, width_m: f64, gripper_m: f64) -> bool {
        gripper_m <= width_m + self.config.grasp_margin_m
    }

    fn around(&self, tcp: &Vector3<f64>, axis: &[f64; 3], half_height_m: f64) -> bool {
        let dxy = ((tcp.x - axis[0]).powi(2) + (tcp.y - axis[1]).powi(2)).sqrt();
        dxy <= self.config.grasp_radius_m && (tcp.z - axis[2]).abs() <= half_height_m
    }

    fn latch_handle(&self) -> Vector3<f64> {
        let l = &self.scene.latch;
        let dir = l.rest_yaw_rad + self.state.latch_angle_rad;
        Vector3::new(
            l.hinge_xy_m[0] + l.arm_length_m * dir.cos(),
            l.hinge_xy_m[1] + l.arm_length_m * dir.sin(),
            l.arm_height_m + l.arm_section_m[1],
        )
    }

    fn grasp(&self, tcp: &Vector3<f64>, gripper_m: f64) -> Option<Held> {
        let cup = &self.scene.cup;
        let c = self.state.cup.position_m;
        if self.closes_on(2.0 * cup.radius_m, gripper_m) && self.around(tcp, &c, cup.height_m) {
            return Some(Held::Cup(Vector3::from(c) - tcp));
        }
        let egg = &self.scene.egg;
        let e = self.state.egg.position_m;
        if self.closes_on(2.0 * egg.radius_m, gripper_m) && self.around(tcp, &e, 2.0 * egg.radius_m)
        {
            return Some(Held::Egg(Vector3::from(e) - tcp));
        }
        let l = &self.scene.latch;
        let h = self.latch_handle();
        let reach = l.arm_section_m[1] + self.config.grasp_radius_m * 2.0;
        if self.closes_on(2.0 * l.handle_radius_m, gripper_m) && self.around(tcp, &h.into(), reach)
        {
            return Some(Held::Latch);
        }
        None
    }

    fn carry(&mut self, held: Held, tcp: &Vector3<f64>, gripper_m: f64) -> Option<Held> {
        let width = match held {
            Held::Cup(_) => 2.0 * self.scene.cup.radius_m,
            Held::Egg(_) => 2.0 * self.scene.egg.radius_m,
            Held::Latch => 2.0 * self.scene.latch.handle_radius_m,
        };
        let released = gripper_m > width + self.config.release_margin_m;
        match held {
            Held::Cup(offset) => self.state.cup.position_m = (tcp + offset).into(),
            Held::Egg(offset) => self.state.egg.position_m = (tcp + offset).into(),
            Held::Latch => {
                let l = &self.scene.latch;
                let dir = (tcp.y - l.hinge_xy_m[1]).atan2(tcp.x - l.hinge_xy_m[0]);
                let angle = wrap(dir - l.rest_yaw_rad).clamp(0.0, l.travel_rad);
                self.state.latch_angle_rad = angle;
                if released {
                    let locked = angle >= l.lock_angle_rad;
                    self.state.latch_locked = locked;
                    if !locked {
                        self.state.latch_angle_rad = 0.0;
                    }
                }
            }
        }
        (!released).then_some(held)
    }
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI
}
