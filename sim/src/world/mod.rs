//! The latch-box world: a rapier `PhysicsWorld` holding the Piper arm, the latch box and the objects,
//! stepped at a fixed physics step. Everything the task predicates and the expert read comes out of here
//! as a plain [`WorldState`] computed from physical state only.

pub mod arm;
pub mod convert;
pub mod fixtures;
pub mod monitor;
pub mod snapshot;
pub mod tags;

use crate::scene::SceneConfig;
use crate::tactile::Pads;
use arm::{Arm, ArmBuildError, body_pose, build_arm};
use convert::to_isometry;
use fixtures::{LatchHandles, cup_holder_spec};
use monitor::PartnerForces;
use nalgebra::{Isometry3, Vector3};
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};
use tags::Tag;
use torl_hw::description::RobotDescription;
use torl_hw::types::{ARM_DOF, TactileFrame, WRENCH_DIM};

/// Penetration the solver tolerates without correcting it, m (rapier 0.36.1's field defaults to
/// 0.005; docs/contact-sim.md §1).
const ALLOWED_PENETRATION_M: f32 = 0.0002;

/// Where the randomised objects start in one episode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StartPoses {
    /// Cup centre `[x, y]`, m.
    pub cup_xy_m: [f64; 2],
    /// Egg nest centre `[x, y]`, m.
    pub egg_nest_xy_m: [f64; 2],
    /// Seed of this episode's tactile sensor noise and drift.
    pub sensor_seed: u64,
    /// This episode's offset of the keeper edge from the scene's `latch.lock_angle_rad`, rad.
    #[serde(default)]
    pub latch_lock_offset_rad: f64,
    /// This episode's offset `[x, y]` of the cup holder from the scene's `cup.holder_xy_m`, m.
    #[serde(default)]
    pub cup_holder_offset_xy_m: [f64; 2],
    /// This episode's offset `[x, y]` of the egg holder from the scene's `egg.holder_xy_m`, m.
    #[serde(default)]
    pub egg_holder_offset_xy_m: [f64; 2],
    /// This episode's offset of the egg radius from the scene's `egg.radius_m`, m.
    #[serde(default)]
    pub egg_radius_offset_m: f64,
}

impl StartPoses {
    /// `scene` with this episode's physical variation applied: the keeper edge, the holders'
    /// registration, the egg's size (its mass scaled with its volume).
    pub fn episode_scene(&self, scene: &SceneConfig) -> SceneConfig {
        let mut s = scene.clone();
        s.latch.lock_angle_rad += self.latch_lock_offset_rad;
        for i in 0..2 {
            s.cup.holder_xy_m[i] += self.cup_holder_offset_xy_m[i];
            s.egg.holder_xy_m[i] += self.egg_holder_offset_xy_m[i];
        }
        if self.egg_radius_offset_m != 0.0 {
            let r = scene.egg.radius_m + self.egg_radius_offset_m;
            s.egg.mass_kg *= (r / scene.egg.radius_m).powi(3);
            s.egg.radius_m = r;
        }
        s
    }

    /// What a planner that sees the objects but not the fixtures' or the objects' physical
    /// variation perceives: these starts with every episode variation zeroed.
    pub fn perceived(&self) -> StartPoses {
        StartPoses {
            latch_lock_offset_rad: 0.0,
            cup_holder_offset_xy_m: [0.0; 2],
            egg_holder_offset_xy_m: [0.0; 2],
            egg_radius_offset_m: 0.0,
            ..*self
        }
    }
}

/// Errors building the world.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// The arm could not be built from its URDF.
    #[error(transparent)]
    Arm(#[from] ArmBuildError),
    /// A tactile pad does not fit on the finger face it is mounted on.
    #[error(
        "scene field `gripper.pad_size_m` {pad_m:?} is larger than the finger face {face_m:?} of the URDF"
    )]
    PadTooLarge {
        /// Pad width × length, m.
        pad_m: [f64; 2],
        /// Finger face width × length, m.
        face_m: [f64; 2],
    },
    /// An object shape could not be built (degenerate geometry).
    #[error("scene {scene}: cannot build the {what} shape")]
    Shape {
        /// Scene name.
        scene: String,
        /// Which object.
        what: &'static str,
    },
}

/// Handles of everything in the world.
#[derive(Debug, Clone)]
pub struct Handles {
    /// The arm.
    pub arm: Arm,
    /// Table collider.
    pub table: ColliderHandle,
    /// Cup holder ring.
    pub cup_holder: ColliderHandle,
    /// Egg nest (seat balls).
    pub egg_nest: ColliderHandle,
    /// Egg holder (seat balls).
    pub egg_holder: ColliderHandle,
    /// Cup body and collider.
    pub cup: (RigidBodyHandle, ColliderHandle),
    /// Egg body and collider.
    pub egg: (RigidBodyHandle, ColliderHandle),
    /// Latch parts.
    pub latch: LatchHandles,
}

/// Names of the bodies, for snapshots.
fn part_names(
    physics: &PhysicsWorld,
    arm: &Arm,
    fixtures: [ColliderHandle; 4],
    latch: &LatchHandles,
    cup: RigidBodyHandle,
    egg: RigidBodyHandle,
) -> Vec<(String, RigidBodyHandle)> {
    let mut parts = vec![("arm/base".to_string(), arm.base)];
    parts.extend(
        arm.links
            .iter()
            .enumerate()
            .map(|(i, b)| (format!("arm/link{}", i + 1), *b)),
    );
    parts.push(("arm/finger_left".into(), arm.finger_bodies[0]));
    parts.push(("arm/finger_right".into(), arm.finger_bodies[1]));
    let names = ["table", "cup_holder", "egg_nest", "egg_holder"];
    for (name, c) in names.iter().zip(fixtures) {
        if let Some(body) = physics.colliders.get(c).and_then(|c| c.parent()) {
            parts.push((name.to_string(), body));
        }
    }
    parts.push(("latch/post".into(), latch.post_body));
    parts.push(("latch/arm".into(), latch.body));
    parts.push(("cup".into(), cup));
    parts.push(("egg".into(), egg));
    parts
}

/// The pads must fit on the finger face (the first box of the leading finger's link in the URDF).
fn check_pad_fits(scene: &SceneConfig, robot: &RobotDescription) -> Result<(), WorldError> {
    let finger = robot
        .joint("joint7")
        .and_then(|j| robot.link(&j.child))
        .map_err(ArmBuildError::from)?;
    let face = finger.collisions.iter().find_map(|c| match c.geometry {
        torl_hw::description::Geometry::Box { size_m } => Some([size_m[0], size_m[1]]),
        _ => None,
    });
    let pad = [scene.gripper.pad_size_m[0], scene.gripper.pad_size_m[1]];
    match face {
        Some(face_m) if pad[0] <= face_m[0] + 1e-9 && pad[1] <= face_m[1] + 1e-9 => Ok(()),
        face => Err(WorldError::PadTooLarge {
            pad_m: pad,
            face_m: face.unwrap_or([0.0; 2]),
        }),
    }
}

/// Rigid state of a movable object.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ObjectState {
    /// Centre position, m.
    pub position_m: [f64; 3],
    /// Orientation quaternion `[x, y, z, w]`.
    pub quaternion_xyzw: [f64; 4],
    /// Linear speed, m/s.
    pub speed_m_s: f64,
    /// Tilt of the object's axis from vertical, rad.
    pub tilt_rad: f64,
}

/// Which pads touch an object `[left, right]`.
pub type PadTouch = [bool; 2];

/// Everything the predicates, stages and the privileged expert read, from physical state only.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorldState {
    /// Simulated time, s.
    pub t_s: f64,
    /// Measured joint positions, rad.
    pub q_rad: [f64; ARM_DOF],
    /// Measured joint velocities, rad/s.
    pub qd_rad_s: [f64; ARM_DOF],
    /// Measured opening between the pads, m.
    pub gripper_m: f64,
    /// TCP position from the simulated link6 body, m.
    pub tcp_position_m: [f64; 3],
    /// The cup.
    pub cup: ObjectState,
    /// The egg.
    pub egg: ObjectState,
    /// True once the egg has broken (sticky).
    pub egg_broken: bool,
    /// Largest windowed contact force the egg has felt so far, N.
    pub egg_peak_force_n: f64,
    /// Latch hinge angle, rad (0 = open).
    pub latch_angle_rad: f64,
    /// True once the keeper has caught the latch.
    pub latch_locked: bool,
    /// Pads touching the cup.
    pub pads_on_cup: PadTouch,
    /// Pads touching the egg.
    pub pads_on_egg: PadTouch,
    /// Pads touching the latch.
    pub pads_on_latch: PadTouch,
    /// Any robot part touching the cup / egg / latch (pads or links).
    pub robot_on: [bool; 3],
    /// The cup / egg resting on (touching) the table or a fixture.
    pub supported: [bool; 2],
    /// Windowed contact force between the egg and its holder now, N.
    pub egg_holder_force_n: f64,
    /// True once a robot-fixture or robot-latch windowed contact force exceeded the unsafe level (sticky).
    pub unsafe_contact: bool,
    /// Largest windowed robot-fixture/latch force so far, N.
    pub unsafe_peak_force_n: f64,
}

/// The latch-box world.
pub struct World {
    physics: PhysicsWorld,
    scene: SceneConfig,
    handles: Handles,
    starts: StartPoses,
    latch_locked: bool,
    egg_forces: PartnerForces,
    egg_broken: bool,
    egg_holder_force: monitor::ForceWindow,
    robot_forces: PartnerForces,
    unsafe_contact: bool,
    pads: Pads,
    part_bodies: Vec<(String, RigidBodyHandle)>,
    steps: u64,
    timing: StepTiming,
}

/// Wall time spent inside [`World::step`], split by part (for `torl bench sim`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StepTiming {
    /// rapier's pipeline step, s.
    pub physics_s: f64,
    /// Latch keeper, egg break and unsafe-contact monitors, s.
    pub monitors_s: f64,
    /// Tactile pads: contact readback, taxel spreading and the sensor model, s.
    pub tactile_s: f64,
    /// Inside the physics step: collision detection (broad + narrow phase), s (only when profiling).
    pub collision_detection_s: f64,
    /// Inside the physics step: the constraint solver, s (only when profiling).
    pub solver_s: f64,
    /// Inside the physics step: island construction, s (only when profiling).
    pub islands_s: f64,
}

impl World {
    /// Builds the world for one episode with the arm at `q0` and objects at `starts`.
    pub fn new(
        scene: &SceneConfig,
        robot: &RobotDescription,
        q0: &[f64; ARM_DOF],
        starts: StartPoses,
    ) -> Result<Self, WorldError> {
        let scene = &starts.episode_scene(scene);
        let mut physics = PhysicsWorld::new();
        physics.gravity = Vector::new(0.0, 0.0, -scene.physics.gravity_m_s2 as f32);
        let p = &mut physics.integration_parameters;
        p.dt = scene.physics.dt_s as f32;
        p.num_solver_iterations = scene.physics.substeps;
        // Fresh contact geometry every step: recycling freezes normals and points (phantom rim contacts,
        // stale tactile data; docs/contact-sim.md pitfall 2).
        p.contact_recycling = false;
        // Millimetre-scale tasks (3 mm holder clearance): rapier's default 1 mm of tolerated penetration
        // per contact is too coarse.
        p.normalized_allowed_linear_error = ALLOWED_PENETRATION_M;
        let (nf, zeta) = (
            scene.physics.contact_natural_frequency_hz as f32,
            scene.physics.contact_damping_ratio as f32,
        );
        p.contact_softness = SpringCoefficients::new(nf, zeta);
        // Contacts against fixed bodies stay twice as stiff, as in rapier's defaults.
        p.static_contact_softness = SpringCoefficients::new(2.0 * nf, zeta);
        check_pad_fits(scene, robot)?;
        let arm = build_arm(&mut physics, robot, scene, q0)?;
        let table = fixtures::table(&mut physics, scene);
        let cup_holder = fixtures::ring(&mut physics, &cup_holder_spec(&scene.cup), Tag::CupHolder);
        let egg_nest =
            fixtures::egg_seat(&mut physics, &scene.egg, starts.egg_nest_xy_m, Tag::EggNest);
        let egg_holder = fixtures::egg_seat(
            &mut physics,
            &scene.egg,
            scene.egg.holder_xy_m,
            Tag::EggHolder,
        );
        let latch = fixtures::latch(&mut physics, &scene.latch);
        let cup = fixtures::cup(&mut physics, &scene.cup, starts.cup_xy_m).ok_or_else(|| {
            WorldError::Shape {
                scene: scene.name.clone(),
                what: "cup",
            }
        })?;
        let egg = fixtures::egg(&mut physics, &scene.egg, starts.egg_nest_xy_m);
        let window = |s: f64| (s / scene.physics.dt_s).round().max(1.0) as usize;
        let part_bodies = part_names(
            &physics,
            &arm,
            [table, cup_holder, egg_nest, egg_holder],
            &latch,
            cup.0,
            egg.0,
        );
        Ok(World {
            physics,
            handles: Handles {
                arm,
                table,
                cup_holder,
                egg_nest,
                egg_holder,
                cup,
                egg,
                latch,
            },
            starts,
            latch_locked: false,
            egg_forces: PartnerForces::new(window(scene.egg.break_window_s)),
            egg_broken: false,
            egg_holder_force: monitor::ForceWindow::new(window(scene.criteria.force_window_s)),
            robot_forces: PartnerForces::new(window(scene.criteria.force_window_s)),
            unsafe_contact: false,
            part_bodies,
            pads: Pads::new(&scene.tactile, scene.gripper.pad_size_m, starts.sensor_seed),
            steps: 0,
            timing: StepTiming::default(),
            scene: scene.clone(),
        })
    }

    /// The scene this world was built from.
    pub fn scene(&self) -> &SceneConfig {
        &self.scene
    }

    /// Handles of the bodies and colliders.
    pub fn handles(&self) -> &Handles {
        &self.handles
    }

    /// Object start poses of this episode.
    pub fn starts(&self) -> &StartPoses {
        &self.starts
    }

    /// The underlying rapier world (read-only: for snapshots and tests).
    pub fn physics(&self) -> &PhysicsWorld {
        &self.physics
    }

    /// The underlying rapier world, mutable: for tests and tools that add probe bodies (a weight on a pad).
    pub fn physics_mut(&mut self) -> &mut PhysicsWorld {
        &mut self.physics
    }

    /// Simulated time, s.
    pub fn time_s(&self) -> f64 {
        self.steps as f64 * self.scene.physics.dt_s
    }

    /// Physics steps taken.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Sets the arm joint motor targets (position rad, velocity rad/s).
    pub fn set_arm_targets(&mut self, q: &[f64; ARM_DOF], qd: &[f64; ARM_DOF]) {
        let (kp, kd) = (
            self.scene.arm.kp_nm_per_rad as f32,
            self.scene.arm.kd_nms_per_rad as f32,
        );
        for (i, h) in self.handles.arm.joints.iter().enumerate() {
            if let Some((mb, id)) = self.physics.multibody_joints.get_mut(*h)
                && let Some(link) = mb.link_mut(id)
            {
                link.joint
                    .data
                    .set_motor(JointAxis::AngX, q[i] as f32, qd[i] as f32, kp, kd);
            }
        }
    }

    /// Sets the leading finger's target so the pads close to `opening_m`.
    pub fn set_gripper_target(&mut self, opening_m: f64) {
        let g = &self.scene.gripper;
        let (kp, kd) = (g.kp_n_per_m as f32, g.kd_ns_per_m as f32);
        let target = self.handles.arm.finger_sign[0] * opening_m / 2.0;
        self.set_finger(0, target, kp, kd);
    }

    fn set_finger(&mut self, k: usize, target: f64, kp: f32, kd: f32) {
        if let Some((mb, id)) = self
            .physics
            .multibody_joints
            .get_mut(self.handles.arm.fingers[k])
            && let Some(link) = mb.link_mut(id)
        {
            link.joint
                .data
                .set_motor_position(JointAxis::LinX, target as f32, kp, kd);
        }
    }

    fn joint_coordinate(&self, h: MultibodyJointHandle, axis: usize) -> (f64, f64) {
        self.physics
            .multibody_joints
            .get(h)
            .and_then(|(mb, id)| {
                mb.link(id).map(|l| {
                    (
                        l.joint.coords()[axis] as f64,
                        mb.joint_velocity(l)[0] as f64,
                    )
                })
            })
            .unwrap_or((0.0, 0.0))
    }

    /// Measured joint positions (rad) and velocities (rad/s).
    pub fn joint_state(&self) -> ([f64; ARM_DOF], [f64; ARM_DOF]) {
        let mut q = [0.0; ARM_DOF];
        let mut qd = [0.0; ARM_DOF];
        for (i, h) in self.handles.arm.joints.iter().enumerate() {
            (q[i], qd[i]) = self.joint_coordinate(*h, 3);
        }
        (q, qd)
    }

    /// Measured opening between the pads, m.
    pub fn gripper_opening_m(&self) -> f64 {
        let arm = &self.handles.arm;
        (0..2)
            .map(|k| arm.finger_sign[k] * self.joint_coordinate(arm.fingers[k], 0).0)
            .sum()
    }

    /// One physics step, then the latch keeper, egg and unsafe-contact rules.
    pub fn step(&mut self) {
        self.mirror_following_finger();
        let t0 = std::time::Instant::now();
        self.physics.step();
        let t1 = std::time::Instant::now();
        self.steps += 1;
        self.update_latch();
        self.update_egg();
        self.update_robot_forces();
        let t2 = std::time::Instant::now();
        self.update_pads();
        self.timing.physics_s += (t1 - t0).as_secs_f64();
        self.timing.monitors_s += (t2 - t1).as_secs_f64();
        self.timing.tactile_s += t2.elapsed().as_secs_f64();
        let c = &self.physics.physics_pipeline.counters;
        if c.enabled() {
            self.timing.collision_detection_s += c.collision_detection_time_ms() / 1e3;
            self.timing.solver_s += c.solver_time_ms() / 1e3;
            self.timing.islands_s += c.island_construction_time_ms() / 1e3;
        }
    }

    /// Samples both pads when their sensor is due (sample-and-hold between samples).
    fn update_pads(&mut self) {
        let t = self.time_s();
        if !self.pads.due(t) {
            return;
        }
        for k in 0..2 {
            let frame = self.pad_frame(k);
            self.pads
                .update(k, t, &self.physics, self.handles.arm.pads[k], &frame);
        }
    }

    /// Pad `k`'s frame in the world (see [`crate::tactile`]).
    pub fn pad_frame(&self, k: usize) -> Isometry3<f64> {
        let arm = &self.handles.arm;
        body_pose(&self.physics, arm.finger_bodies[k]) * arm.pad_in_finger[k]
    }

    /// The tactile pads (true maps and sensor readings).
    pub fn pads(&self) -> &Pads {
        &self.pads
    }

    /// The latest sensed fingertip wrench of both pads `[L …, R …]` (the wrench of
    /// [`World::tactile_frame`], without copying the taxels).
    pub fn sensed_wrench(&self) -> Option<[f64; WRENCH_DIM]> {
        let (l, r) = (self.pads.reading(0)?, self.pads.reading(1)?);
        let mut wrench = [0.0; WRENCH_DIM];
        wrench[..6].copy_from_slice(&l.wrench);
        wrench[6..].copy_from_slice(&r.wrench);
        Some(wrench)
    }

    /// The latest tactile sample of both pads, as the robot reports it.
    pub fn tactile_frame(&self) -> Option<TactileFrame> {
        let (l, r) = (self.pads.reading(0)?, self.pads.reading(1)?);
        let mut wrench = [0.0; WRENCH_DIM];
        wrench[..6].copy_from_slice(&l.wrench);
        wrench[6..].copy_from_slice(&r.wrench);
        Some(TactileFrame {
            stamp_s: l.stamp_s.min(r.stamp_s),
            wrench,
            taxels_n: l.taxels_n.iter().chain(&r.taxels_n).copied().collect(),
        })
    }

    /// Turns on rapier's internal stage timers (costs a little; for benchmarks).
    pub fn enable_profiling(&mut self) {
        self.physics.physics_pipeline.counters.enable();
    }

    /// Wall time spent in `step` so far.
    pub fn timing(&self) -> StepTiming {
        self.timing
    }

    /// The following finger tracks the leader's measured coordinate (rapier has no mimic joint; two
    /// force-saturated independent fingers would drift sideways).
    fn mirror_following_finger(&mut self) {
        let arm = &self.handles.arm;
        let lead = self.joint_coordinate(arm.fingers[0], 0).0;
        let target = arm.finger_sign[1] * arm.finger_sign[0] * lead;
        let g = &self.scene.gripper;
        let (kp, kd) = (g.mimic_kp_n_per_m as f32, g.mimic_kd_ns_per_m as f32);
        self.set_finger(1, target, kp, kd);
    }

    /// Latch hinge angle, rad.
    pub fn latch_angle_rad(&self) -> f64 {
        let l = &self.handles.latch;
        let (Some(j), Some(b1), Some(b2)) = (
            self.physics.impulse_joints.get(l.joint),
            self.physics.bodies.get(l.post_body),
            self.physics.bodies.get(l.body),
        ) else {
            return 0.0;
        };
        j.data
            .as_revolute()
            .map_or(0.0, |r| r.angle(b1.rotation(), b2.rotation()) as f64)
    }

    /// The keeper: once the latch passes the detent edge, the hinge ratchets (it cannot open back past
    /// the edge) and the keeper pulls it home. Triggered only by the physical hinge angle.
    fn update_latch(&mut self) {
        if self.latch_locked {
            return;
        }
        let cfg = &self.scene.latch;
        if self.latch_angle_rad() < cfg.lock_angle_rad {
            return;
        }
        self.latch_locked = true;
        let (edge, travel, k, d) = (
            cfg.lock_angle_rad as f32,
            cfg.travel_rad as f32,
            cfg.spring_nm_per_rad as f32,
            cfg.spring_damping_nms_per_rad as f32,
        );
        if let Some(j) = self
            .physics
            .impulse_joints
            .get_mut(self.handles.latch.joint, true)
        {
            j.data.set_limits(JointAxis::AngX, [edge, travel]);
            j.data.set_motor_position(JointAxis::AngX, travel, k, d);
        }
    }

    fn pair_forces(
        &self,
        collider: ColliderHandle,
        mut keep: impl FnMut(Tag) -> bool,
    ) -> Vec<(u32, f64)> {
        let dt = self.scene.physics.dt_s;
        self.physics
            .narrow_phase
            .contact_pairs_with(collider)
            .filter_map(|pair| {
                let other = if pair.collider1 == collider {
                    pair.collider2
                } else {
                    pair.collider1
                };
                let tag = Tag::of(&self.physics.colliders, other);
                let f = pair.total_impulse_magnitude() as f64 / dt;
                (keep(tag) && f > 0.0).then_some((other.0.into_raw_parts().0, f))
            })
            .collect()
    }

    /// The egg breaks when the mean contact force from any one partner over the break window exceeds the
    /// threshold (squeeze and impact alike); once broken it stays broken.
    fn update_egg(&mut self) {
        let forces = self.pair_forces(self.handles.egg.1, |_| true);
        let mean = self.egg_forces.step(&forces);
        let holder = self.handles.egg_holder.0.into_raw_parts().0;
        self.egg_holder_force.push(
            forces
                .iter()
                .filter(|(k, _)| *k == holder)
                .map(|(_, f)| f)
                .sum(),
        );
        if mean > self.scene.egg.break_force_n {
            self.egg_broken = true;
        }
    }

    /// Robot against fixtures or the latch: windowed force per partner, unsafe above the threshold.
    fn update_robot_forces(&mut self) {
        let h = &self.handles;
        let watched = [
            h.table,
            h.cup_holder,
            h.egg_nest,
            h.egg_holder,
            h.latch.post,
            h.latch.collider,
        ];
        let mut forces = Vec::new();
        for (i, c) in watched.into_iter().enumerate() {
            let f: f64 = self
                .pair_forces(c, Tag::is_robot)
                .iter()
                .map(|(_, f)| f)
                .sum();
            if f > 0.0 {
                forces.push((i as u32, f));
            }
        }
        if self.robot_forces.step(&forces) > self.scene.criteria.unsafe_contact_force_n {
            self.unsafe_contact = true;
        }
    }

    /// Touching = the solver pushed the pair apart this step (speculative contacts within the prediction
    /// distance do not count).
    fn touching(&self, a: ColliderHandle, b: ColliderHandle) -> bool {
        self.physics
            .narrow_phase
            .contact_pair(a, b)
            .is_some_and(|p| p.total_impulse_magnitude() > 0.0)
    }

    fn pads_on(&self, c: ColliderHandle) -> PadTouch {
        let pads = self.handles.arm.pads;
        [self.touching(pads[0], c), self.touching(pads[1], c)]
    }

    fn touches(&self, c: ColliderHandle, kind: impl Fn(Tag) -> bool) -> bool {
        self.physics.narrow_phase.contact_pairs_with(c).any(|p| {
            let other = if p.collider1 == c {
                p.collider2
            } else {
                p.collider1
            };
            kind(Tag::of(&self.physics.colliders, other)) && p.total_impulse_magnitude() > 0.0
        })
    }

    fn robot_touches(&self, c: ColliderHandle) -> bool {
        self.touches(c, Tag::is_robot)
    }

    fn object_state(&self, body: RigidBodyHandle) -> ObjectState {
        let Some(b) = self.physics.bodies.get(body) else {
            return ObjectState {
                position_m: [0.0; 3],
                quaternion_xyzw: [0.0, 0.0, 0.0, 1.0],
                speed_m_s: 0.0,
                tilt_rad: 0.0,
            };
        };
        let iso = to_isometry(b.position());
        let t = iso.translation.vector;
        let q = iso.rotation.into_inner();
        let axis = iso.rotation * Vector3::z();
        ObjectState {
            position_m: [t.x, t.y, t.z],
            quaternion_xyzw: [q.i, q.j, q.k, q.w],
            speed_m_s: b.linvel().length() as f64,
            tilt_rad: axis.z.clamp(-1.0, 1.0).acos(),
        }
    }

    /// TCP pose from the simulated link6 body.
    pub fn tcp_pose(&self) -> Isometry3<f64> {
        body_pose(&self.physics, self.handles.arm.links[ARM_DOF - 1])
            * self.handles.arm.tcp_in_link6
    }

    /// The physical state the predicates and the expert read.
    pub fn state(&self) -> WorldState {
        let h = &self.handles;
        let (q, qd) = self.joint_state();
        let tcp = self.tcp_pose().translation.vector;
        WorldState {
            t_s: self.time_s(),
            q_rad: q,
            qd_rad_s: qd,
            gripper_m: self.gripper_opening_m(),
            tcp_position_m: [tcp.x, tcp.y, tcp.z],
            cup: self.object_state(h.cup.0),
            egg: self.object_state(h.egg.0),
            egg_broken: self.egg_broken,
            egg_peak_force_n: self.egg_forces.peak_mean_n(),
            latch_angle_rad: self.latch_angle_rad(),
            latch_locked: self.latch_locked,
            pads_on_cup: self.pads_on(h.cup.1),
            pads_on_egg: self.pads_on(h.egg.1),
            pads_on_latch: self.pads_on(h.latch.collider),
            robot_on: [
                self.robot_touches(h.cup.1),
                self.robot_touches(h.egg.1),
                self.robot_touches(h.latch.collider),
            ],
            supported: [
                self.touches(h.cup.1, Tag::is_fixture),
                self.touches(h.egg.1, Tag::is_fixture),
            ],
            egg_holder_force_n: self.egg_holder_force.mean(),
            unsafe_contact: self.unsafe_contact,
            unsafe_peak_force_n: self.robot_forces.peak_mean_n(),
        }
    }

    /// Net contact force on a collider from every partner, normal and friction, world frame, N
    /// (the readback of docs/contact-sim.md §2). The normal part is each point's impulse over the
    /// step. Friction is the last substep's impulse × substeps: per point for a pair with a
    /// multibody link (Coulomb friction), once per manifold otherwise (the simplified model
    /// copies the manifold's value onto every point). Normal forces alone would not balance the
    /// load of an object leaning on a rim, where friction carries part of it.
    pub fn net_contact_force_n(&self, collider: ColliderHandle) -> [f64; 3] {
        let dt = self.physics.integration_parameters.dt;
        let substeps = self.physics.integration_parameters.num_solver_iterations as f32;
        let on_link = |c: ColliderHandle| {
            self.physics
                .colliders
                .get(c)
                .and_then(|c| c.parent())
                .is_some_and(|b| self.physics.multibody_joints.rigid_body_link(b).is_some())
        };
        let mut f = Vector::ZERO;
        for pair in self.physics.narrow_phase.contact_pairs_with(collider) {
            // Impulses push collider2 along +normal; friction impulses are those on collider1.
            let (normal_sign, friction_sign) = if pair.collider2 == collider {
                (1.0, -1.0)
            } else {
                (-1.0, 1.0)
            };
            let per_point = on_link(pair.collider1) || on_link(pair.collider2);
            for m in pair.solver_manifolds() {
                let mut active = m.points.iter().filter(|p| p.data.impulse > 0.0);
                let mut friction = Vector::ZERO;
                if per_point {
                    for p in active.clone() {
                        friction += p.data.warmstart_tangent_world;
                    }
                } else if let Some(p) = active.clone().next() {
                    friction = p.data.warmstart_tangent_world;
                }
                let normal: f32 = active.by_ref().map(|p| p.data.impulse).sum();
                f += m.data.normal * (normal_sign * normal / dt)
                    + friction * (friction_sign * substeps / dt);
            }
        }
        [f.x as f64, f.y as f64, f.z as f64]
    }
}
