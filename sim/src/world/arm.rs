//! The Piper arm in rapier, built from its URDF description: a multibody (reduced coordinates, no joint
//! drift) with ForceBased PD joint motors and torque limits, like a stiff position-controlled arm, and two
//! position-driven fingers with a force limit, each carrying a tactile pad collider on its inner face.
//!
//! The arm's own weight is compensated (gravity scale 0 on its links), as the real arm's servo does;
//! payload, contact and inertial forces still load the motors.

use super::convert::{to_isometry, to_pose, vec3, x_to_axis};
use super::tags::Tag;
use crate::scene::SceneConfig;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rapier3d::prelude::*;
use torl_hw::description::{Geometry, JointDesc, JointKind, LinkDesc, RobotDescription};
use torl_hw::types::ARM_DOF;

/// Collision group of the robot's distal links, fingers and pads.
pub const GROUP_ROBOT: Group = Group::GROUP_1;
/// Collision group of the robot links next to the base (kept out of table contact).
pub const GROUP_ROBOT_PROXIMAL: Group = Group::GROUP_2;
/// Collision group of fixed fixtures (table, holders, post).
pub const GROUP_FIXTURE: Group = Group::GROUP_3;
/// Collision group of movable objects (cup, egg, latch).
pub const GROUP_OBJECT: Group = Group::GROUP_4;

/// Errors building the arm from its description.
#[derive(Debug, thiserror::Error)]
pub enum ArmBuildError {
    /// The URDF lacks something the simulator needs.
    #[error(transparent)]
    Description(#[from] torl_hw::description::DescriptionError),
    /// The chain has the wrong shape (e.g. not six revolute joints).
    #[error("URDF {file}: {detail}")]
    Shape {
        /// The URDF file.
        file: String,
        /// What is wrong.
        detail: String,
    },
}

/// Handles of the simulated arm.
#[derive(Debug, Clone)]
pub struct Arm {
    /// The fixed base body.
    pub base: RigidBodyHandle,
    /// Pose of the robot base frame in the world.
    pub base_pose: Isometry3<f64>,
    /// Bodies of link1..link6.
    pub links: [RigidBodyHandle; ARM_DOF],
    /// Multibody joints joint1..joint6 (handle = child body).
    pub joints: [MultibodyJointHandle; ARM_DOF],
    /// Finger joints: leading (left, joint7) then following (right, joint8).
    pub fingers: [MultibodyJointHandle; 2],
    /// Finger bodies, left then right.
    pub finger_bodies: [RigidBodyHandle; 2],
    /// Pad colliders, left then right.
    pub pads: [ColliderHandle; 2],
    /// Pad frame in its finger body frame: centre of the contact face, x across the finger, y along it,
    /// z the normal into the pad.
    pub pad_in_finger: [Isometry3<f64>; 2],
    /// TCP pose in the link6 body frame.
    pub tcp_in_link6: Isometry3<f64>,
    /// Sign that maps each finger coordinate to its half of the opening.
    pub finger_sign: [f64; 2],
}

fn shape_error(d: &RobotDescription, detail: impl Into<String>) -> ArmBuildError {
    ArmBuildError::Shape {
        file: d.source.clone(),
        detail: detail.into(),
    }
}

fn link_mass(link: &LinkDesc, in_body: &Isometry3<f64>) -> MassProperties {
    let [cx, cy, cz] = link.com_m;
    let [ix, iy, iz] = link.inertia_diag_kgm2;
    let q = link.inertia_frame.into_inner();
    let frame = Rotation::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32);
    MassProperties::with_principal_inertia_frame(
        vec3(cx, cy, cz),
        link.mass_kg as f32,
        vec3(ix, iy, iz),
        frame,
    )
    .transform_by(&to_pose(in_body))
}

fn shape_collider(geometry: &Geometry) -> (ColliderBuilder, UnitQuaternion<f64>) {
    match geometry {
        Geometry::Box { size_m } => (
            ColliderBuilder::cuboid(
                size_m[0] as f32 / 2.0,
                size_m[1] as f32 / 2.0,
                size_m[2] as f32 / 2.0,
            ),
            UnitQuaternion::identity(),
        ),
        // parry cylinders run along y; URDF cylinders along z.
        Geometry::Cylinder { radius_m, length_m } => (
            ColliderBuilder::cylinder(*length_m as f32 / 2.0, *radius_m as f32),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2),
        ),
        Geometry::Sphere { radius_m } => (
            ColliderBuilder::ball(*radius_m as f32),
            UnitQuaternion::identity(),
        ),
    }
}

fn add_link_colliders(
    world: &mut PhysicsWorld,
    link: &LinkDesc,
    body: RigidBodyHandle,
    in_body: &Isometry3<f64>,
    group: Group,
) {
    for shape in &link.collisions {
        let (builder, fix) = shape_collider(&shape.geometry);
        let pose = in_body * shape.origin * fix;
        let collider = builder
            .position(to_pose(&pose))
            .density(0.0)
            .collision_groups(InteractionGroups::new(
                group,
                GROUP_FIXTURE | GROUP_OBJECT,
                InteractionTestMode::And,
            ))
            .user_data(Tag::Robot.bits());
        world.insert_collider(collider, Some(body));
    }
}

fn joint_frames(j: &JointDesc, parent_offset: &Isometry3<f64>) -> (Pose, Pose) {
    let align = Isometry3::from_parts(Translation3::identity(), x_to_axis(&j.axis));
    (
        to_pose(&(parent_offset * j.origin * align)),
        to_pose(&align),
    )
}

fn dynamic_body(pose: &Isometry3<f64>, mass: MassProperties) -> RigidBodyBuilder {
    RigidBodyBuilder::dynamic()
        .pose(to_pose(pose))
        .gravity_scale(0.0)
        .can_sleep(false)
        .additional_mass_properties(mass)
}

/// Builds the arm into `world` at joint positions `q0` with the gripper opened to `opening_m`.
pub fn build_arm(
    world: &mut PhysicsWorld,
    d: &RobotDescription,
    scene: &SceneConfig,
    q0: &[f64; ARM_DOF],
) -> Result<Arm, ArmBuildError> {
    let chain = d.chain("base_link", "link6")?;
    let revolute: Vec<&JointDesc> = chain
        .iter()
        .copied()
        .filter(|j| j.kind == JointKind::Revolute)
        .collect();
    if revolute.len() != ARM_DOF || chain.len() != ARM_DOF {
        return Err(shape_error(
            d,
            format!(
                "base_link → link6 must be {ARM_DOF} revolute joints, found {}",
                chain.len()
            ),
        ));
    }
    let cfg = &scene.arm;
    let base_pose = Isometry3::translation(0.0, 0.0, cfg.base_height_m);
    let base = world.insert_body(RigidBodyBuilder::fixed().pose(to_pose(&base_pose)));
    add_link_colliders(
        world,
        d.link("base_link")?,
        base,
        &Isometry3::identity(),
        GROUP_ROBOT_PROXIMAL,
    );
    let mut parent = base;
    let mut parent_pose = base_pose;
    let mut links = [base; ARM_DOF];
    let mut joints = Vec::with_capacity(ARM_DOF);
    for (i, j) in revolute.iter().enumerate() {
        let pose = parent_pose * j.transform(q0[i]);
        let link = d.link(&j.child)?;
        let body = world.insert_body(dynamic_body(&pose, link_mass(link, &Isometry3::identity())));
        let group = if i < 2 {
            GROUP_ROBOT_PROXIMAL
        } else {
            GROUP_ROBOT
        };
        add_link_colliders(world, link, body, &Isometry3::identity(), group);
        let (f1, f2) = joint_frames(j, &Isometry3::identity());
        let joint = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
            .local_frame1(f1)
            .local_frame2(f2)
            .limits(JointAxis::AngX, [j.lower as f32, j.upper as f32])
            .motor_model(JointAxis::AngX, MotorModel::ForceBased)
            .motor_position(
                JointAxis::AngX,
                q0[i] as f32,
                cfg.kp_nm_per_rad as f32,
                cfg.kd_nms_per_rad as f32,
            )
            .motor_max_force(JointAxis::AngX, cfg.max_torque_nm[i] as f32)
            .contacts_enabled(false);
        let h = world
            .insert_multibody_joint(parent, body, joint)
            .ok_or_else(|| shape_error(d, format!("cannot attach {} to the multibody", j.name)))?;
        joints.push(h);
        links[i] = body;
        parent = body;
        parent_pose = pose;
    }
    let link6 = links[ARM_DOF - 1];
    let gripper_base = d.joint("joint6_to_gripper_base")?;
    let gb_offset = gripper_base.origin;
    add_link_colliders(
        world,
        d.link(&gripper_base.child)?,
        link6,
        &gb_offset,
        GROUP_ROBOT,
    );
    let gb_mass = link_mass(d.link(&gripper_base.child)?, &gb_offset);
    if let Some(rb) = world.bodies.get_mut(link6) {
        let own = link_mass(d.link("link6")?, &Isometry3::identity());
        rb.set_additional_mass_properties(own + gb_mass, true);
    }
    let tcp = d.joint("joint_tcp")?;
    let fingers = build_fingers(world, d, scene, link6, &parent_pose, &gb_offset)?;
    set_initial_coordinates(
        world,
        &joints,
        q0,
        &fingers.0,
        scene.gripper.initial_opening_m,
        &fingers.3,
    );
    Ok(Arm {
        base,
        base_pose,
        links,
        joints: joints
            .try_into()
            .map_err(|_| shape_error(d, "joint count"))?,
        fingers: fingers.0,
        finger_bodies: fingers.1,
        pads: fingers.2,
        pad_in_finger: fingers.4,
        tcp_in_link6: gb_offset * tcp.origin,
        finger_sign: fingers.3,
    })
}

type Fingers = (
    [MultibodyJointHandle; 2],
    [RigidBodyHandle; 2],
    [ColliderHandle; 2],
    [f64; 2],
    [Isometry3<f64>; 2],
);

fn build_fingers(
    world: &mut PhysicsWorld,
    d: &RobotDescription,
    scene: &SceneConfig,
    link6: RigidBodyHandle,
    link6_pose: &Isometry3<f64>,
    gb_offset: &Isometry3<f64>,
) -> Result<Fingers, ArmBuildError> {
    let g = &scene.gripper;
    let tcp_z = d.joint("joint_tcp")?.origin.translation.vector.z;
    let mut handles = Vec::new();
    let mut bodies = Vec::new();
    let mut pads = Vec::new();
    let mut signs = [1.0; 2];
    let mut pad_poses = [Isometry3::identity(); 2];
    for (k, name) in ["joint7", "joint8"].into_iter().enumerate() {
        let j = d.joint(name)?;
        if j.kind != JointKind::Prismatic {
            return Err(shape_error(d, format!("{name} must be prismatic")));
        }
        // Each finger moves half the opening; the sign maps the coordinate onto it.
        signs[k] = if j.upper > 0.0 { 1.0 } else { -1.0 };
        let half = signs[k] * g.initial_opening_m / 2.0;
        let pose = link6_pose * gb_offset * j.transform(half);
        let link = d.link(&j.child)?;
        let body = world.insert_body(dynamic_body(&pose, link_mass(link, &Isometry3::identity())));
        add_link_colliders(world, link, body, &Isometry3::identity(), GROUP_ROBOT);
        let (f1, f2) = joint_frames(j, gb_offset);
        let (kp, kd, force) = if k == 0 {
            (g.kp_n_per_m, g.kd_ns_per_m, g.max_force_n)
        } else {
            (
                g.mimic_kp_n_per_m,
                g.mimic_kd_ns_per_m,
                10.0 * g.max_force_n,
            )
        };
        let joint = GenericJointBuilder::new(JointAxesMask::LOCKED_PRISMATIC_AXES)
            .local_frame1(f1)
            .local_frame2(f2)
            .limits(JointAxis::LinX, [j.lower as f32, j.upper as f32])
            .motor_model(JointAxis::LinX, MotorModel::ForceBased)
            .motor_position(JointAxis::LinX, half as f32, kp as f32, kd as f32)
            .motor_max_force(JointAxis::LinX, force as f32)
            .contacts_enabled(false);
        let h = world
            .insert_multibody_joint(link6, body, joint)
            .ok_or_else(|| shape_error(d, format!("cannot attach {name}")))?;
        // Pad centre in the finger frame: local y runs along the finger (gripper z), local z is the outward
        // normal; the pad fills local z ∈ [0, thickness] at the TCP height.
        let finger_z0 =
            (gb_offset * j.origin).translation.vector.z - gb_offset.translation.vector.z;
        let along = tcp_z - finger_z0;
        let [w, l, t] = g.pad_size_m;
        let pad_center = Isometry3::translation(0.0, along, t / 2.0);
        let pad = ColliderBuilder::cuboid(w as f32 / 2.0, l as f32 / 2.0, t as f32 / 2.0)
            .position(to_pose(&pad_center))
            .density(0.0)
            .friction(g.pad_friction as f32)
            .collision_groups(InteractionGroups::new(
                GROUP_ROBOT,
                GROUP_FIXTURE | GROUP_OBJECT,
                InteractionTestMode::And,
            ))
            .user_data(if k == 0 {
                Tag::PadLeft.bits()
            } else {
                Tag::PadRight.bits()
            });
        pads.push(world.insert_collider(pad, Some(body)));
        // Contact face centre at local z = 0; local z points into the pad (away from the object).
        pad_poses[k] = Isometry3::translation(0.0, along, 0.0);
        handles.push(h);
        bodies.push(body);
    }
    let err = || shape_error(d, "finger count");
    Ok((
        handles.try_into().map_err(|_| err())?,
        bodies.try_into().map_err(|_| err())?,
        pads.try_into().map_err(|_| err())?,
        signs,
        pad_poses,
    ))
}

/// Multibody coordinates start at zero; move them to `q0` and place the bodies accordingly.
fn set_initial_coordinates(
    world: &mut PhysicsWorld,
    joints: &[MultibodyJointHandle],
    q0: &[f64; ARM_DOF],
    fingers: &[MultibodyJointHandle; 2],
    opening_m: f64,
    signs: &[f64; 2],
) {
    let targets = joints.iter().zip(q0.iter().copied()).chain(
        fingers
            .iter()
            .zip(signs.iter().map(|s| s * opening_m / 2.0)),
    );
    for (h, q) in targets {
        if let Some((mb, id)) = world.multibody_joints.get_mut(*h)
            && let Some(link) = mb.link_mut(id)
        {
            link.joint.apply_displacement(&[q as f32]);
        }
    }
    if let Some((mb, _)) = joints
        .first()
        .and_then(|h| world.multibody_joints.get_mut(*h))
    {
        mb.forward_kinematics(&world.bodies, true);
        mb.update_rigid_bodies(&mut world.bodies, false);
    }
}

/// Pose of a body in the world (f64).
pub fn body_pose(world: &PhysicsWorld, h: RigidBodyHandle) -> Isometry3<f64> {
    world
        .bodies
        .get(h)
        .map(|b| to_isometry(b.position()))
        .unwrap_or_else(Isometry3::identity)
}
