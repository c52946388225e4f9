//! The latch box: table, cup holder, egg nest and holder rings, the hinged latch with its keeper and
//! detent, and the two objects (cup, egg). Geometry comes from the scene file.

use super::arm::{GROUP_FIXTURE, GROUP_OBJECT, GROUP_ROBOT, GROUP_ROBOT_PROXIMAL};
use super::convert::vec3;
use super::tags::Tag;
use crate::scene::{CupConfig, EggConfig, LatchConfig, SceneConfig};
use rapier3d::prelude::*;
use std::f32::consts::PI;

/// Half size of the table top (x, y), m.
const TABLE_HALF_XY_M: [f32; 2] = [0.6, 0.6];
/// Table thickness, m.
const TABLE_THICKNESS_M: f32 = 0.04;
/// Sides of the cup's prism.
const CUP_SIDES: usize = 24;
/// Gap left under objects at spawn (a hull spawned exactly touching can fall through), m.
pub const SPAWN_GAP_M: f64 = 0.0005;
/// Radius of the latch hinge post, m.
const POST_RADIUS_M: f32 = 0.012;
/// Angular damping of the egg, 1/s: a ball held between two point contacts has no torsional friction
/// and would spin freely (docs/contact-sim.md pitfall 8).
const EGG_ANGULAR_DAMPING: f32 = 2.0;

fn fixture_groups() -> InteractionGroups {
    InteractionGroups::new(
        GROUP_FIXTURE,
        GROUP_ROBOT | GROUP_OBJECT,
        InteractionTestMode::And,
    )
}

fn object_groups() -> InteractionGroups {
    InteractionGroups::new(
        GROUP_OBJECT,
        GROUP_ROBOT | GROUP_ROBOT_PROXIMAL | GROUP_FIXTURE | GROUP_OBJECT,
        InteractionTestMode::And,
    )
}

/// Inserts the table top (its surface at z = 0).
pub fn table(world: &mut PhysicsWorld, scene: &SceneConfig) -> ColliderHandle {
    let body = world.insert_body(RigidBodyBuilder::fixed().translation(Vector::new(
        0.25,
        0.0,
        -TABLE_THICKNESS_M / 2.0,
    )));
    let c = ColliderBuilder::cuboid(
        TABLE_HALF_XY_M[0],
        TABLE_HALF_XY_M[1],
        TABLE_THICKNESS_M / 2.0,
    )
    .friction(scene.table.friction as f32)
    .collision_groups(fixture_groups())
    .user_data(Tag::Table.bits());
    world.insert_collider(c, Some(body))
}

/// A ring of `segments` wall boxes standing on the table: one compound collider on a fixed body.
pub struct RingSpec {
    /// Centre `[x, y]`, m.
    pub center_xy_m: [f64; 2],
    /// Inner radius, m.
    pub inner_radius_m: f64,
    /// Wall thickness, m.
    pub wall_m: f64,
    /// Height, m.
    pub height_m: f64,
    /// Wall segments.
    pub segments: usize,
    /// Radial width (= height) of a 45° lead-in chamfer at the top of the wall, m (0 = none).
    pub chamfer_m: f64,
    /// Friction coefficient.
    pub friction: f64,
}

/// Inserts a ring fixture: straight wall segments, topped by a 45° lead-in when `chamfer_m > 0`.
pub fn ring(world: &mut PhysicsWorld, spec: &RingSpec, tag: Tag) -> ColliderHandle {
    let n = spec.segments as f32;
    let (r_in, wall, c) = (
        spec.inner_radius_m as f32,
        spec.wall_m as f32,
        spec.chamfer_m as f32,
    );
    let straight_h = spec.height_m as f32 - c;
    let half_tangential = (r_in + wall + c) * (PI / n).tan();
    let mut shapes = Vec::with_capacity(2 * spec.segments);
    for i in 0..spec.segments {
        let yaw = Rotation::from_rotation_z(2.0 * PI * i as f32 / n);
        let wall_pose = Pose::from_parts(
            yaw * Vector::new(r_in + wall / 2.0, 0.0, straight_h / 2.0),
            yaw,
        );
        shapes.push((
            wall_pose,
            SharedShape::cuboid(wall / 2.0, half_tangential, straight_h / 2.0),
        ));
        if c > 0.0 {
            // Inner face from (r_in, straight_h) to (r_in + c, straight_h + c); the box sits behind it.
            let s2 = std::f32::consts::FRAC_1_SQRT_2;
            let mid = Vector::new(
                r_in + c / 2.0 + wall / 2.0 * s2,
                0.0,
                straight_h + c / 2.0 - wall / 2.0 * s2,
            );
            let tilt = Rotation::from_rotation_y(PI / 4.0);
            let pose = Pose::from_parts(yaw * mid, yaw * tilt);
            shapes.push((
                pose,
                SharedShape::cuboid(wall / 2.0, half_tangential, c * s2),
            ));
        }
    }
    let [x, y] = spec.center_xy_m;
    let body = world.insert_body(RigidBodyBuilder::fixed().translation(vec3(x, y, 0.0)));
    let collider = ColliderBuilder::compound(shapes)
        .friction(spec.friction as f32)
        .collision_groups(fixture_groups())
        .user_data(tag.bits());
    world.insert_collider(collider, Some(body))
}

/// The cup holder ring of the scene.
pub fn cup_holder_spec(cup: &CupConfig) -> RingSpec {
    RingSpec {
        center_xy_m: cup.holder_xy_m,
        inner_radius_m: cup.radius_m + cup.holder_clearance_m,
        wall_m: cup.holder_wall_m,
        height_m: cup.holder_depth_m,
        segments: cup.holder_segments,
        chamfer_m: cup.holder_chamfer_m,
        friction: cup.holder_friction,
    }
}

/// Inserts an egg seat (nest or holder): a circle of balls resting on the table, one compound collider.
/// Smooth ball contacts hold a convex-hull egg steadily (thin box rims let the hull sink and pop).
pub fn egg_seat(
    world: &mut PhysicsWorld,
    egg: &EggConfig,
    xy: [f64; 2],
    tag: Tag,
) -> ColliderHandle {
    let n = egg.seat_balls;
    let (r, rb) = (egg.seat_radius_m as f32, egg.seat_ball_radius_m as f32);
    let shapes = (0..n)
        .map(|i| {
            let a = 2.0 * PI * i as f32 / n as f32;
            (
                Pose::translation(r * a.cos(), r * a.sin(), rb),
                SharedShape::ball(rb),
            )
        })
        .collect();
    let body = world.insert_body(RigidBodyBuilder::fixed().translation(vec3(xy[0], xy[1], 0.0)));
    let c = ColliderBuilder::compound(shapes)
        .friction(egg.friction as f32)
        .collision_groups(fixture_groups())
        .user_data(tag.bits());
    world.insert_collider(c, Some(body))
}

/// Inserts the cup standing upright at `xy`: a convex prism of `CUP_SIDES` sides. A true cylinder
/// touches a flat pad at a single solver point, so a held cup pivots freely about the grip axis; the
/// prism's vertical edges give line contacts with torsional friction, as a real grasp has.
pub fn cup(
    world: &mut PhysicsWorld,
    cfg: &CupConfig,
    xy: [f64; 2],
) -> Option<(RigidBodyHandle, ColliderHandle)> {
    let body = world.insert_body(
        RigidBodyBuilder::dynamic()
            .translation(vec3(xy[0], xy[1], cfg.height_m / 2.0 + SPAWN_GAP_M))
            .can_sleep(false),
    );
    let (r, hz) = (cfg.radius_m as f32, cfg.height_m as f32 / 2.0);
    let points: Vec<Vector> = (0..CUP_SIDES)
        .flat_map(|i| {
            let a = 2.0 * PI * i as f32 / CUP_SIDES as f32;
            [
                Vector::new(r * a.cos(), r * a.sin(), -hz),
                Vector::new(r * a.cos(), r * a.sin(), hz),
            ]
        })
        .collect();
    let c = ColliderBuilder::convex_hull(&points)?
        .mass(cfg.mass_kg as f32)
        .friction(cfg.friction as f32)
        .collision_groups(object_groups())
        .user_data(Tag::Cup.bits());
    Some((body, world.insert_collider(c, Some(body))))
}

/// Height of the egg's centre when it rests on its seat balls, m above the table.
pub fn egg_seated_center_z(egg: &EggConfig) -> f64 {
    let reach = egg.radius_m + egg.seat_ball_radius_m;
    egg.seat_ball_radius_m
        + (reach * reach - egg.seat_radius_m * egg.seat_radius_m)
            .max(0.0)
            .sqrt()
}

/// Inserts the egg resting in the nest at `xy`.
pub fn egg(
    world: &mut PhysicsWorld,
    cfg: &EggConfig,
    xy: [f64; 2],
) -> (RigidBodyHandle, ColliderHandle) {
    let body = world.insert_body(
        RigidBodyBuilder::dynamic()
            .translation(vec3(xy[0], xy[1], egg_seated_center_z(cfg) + SPAWN_GAP_M))
            .angular_damping(EGG_ANGULAR_DAMPING)
            .can_sleep(false),
    );
    let c = ColliderBuilder::ball(cfg.radius_m as f32)
        .mass(cfg.mass_kg as f32)
        .friction(cfg.friction as f32)
        .collision_groups(object_groups())
        .user_data(Tag::Egg.bits());
    (body, world.insert_collider(c, Some(body)))
}

/// Handles of the latch.
#[derive(Debug, Clone, Copy)]
pub struct LatchHandles {
    /// The fixed hinge post body.
    pub post_body: RigidBodyHandle,
    /// The fixed hinge post.
    pub post: ColliderHandle,
    /// The moving latch body (arm + handle).
    pub body: RigidBodyHandle,
    /// The latch arm/handle collider.
    pub collider: ColliderHandle,
    /// The hinge joint.
    pub joint: ImpulseJointHandle,
}

/// Inserts the hinged latch: a vertical-axis hinge on a post, an arm with a peg handle at its tip, a return
/// spring/detent (a weak, torque-limited position motor toward open) and hinge limits `[0, travel]`.
pub fn latch(world: &mut PhysicsWorld, cfg: &LatchConfig) -> LatchHandles {
    let [x, y] = cfg.hinge_xy_m;
    let h = cfg.arm_height_m as f32;
    let post_body = world.insert_body(RigidBodyBuilder::fixed().translation(vec3(x, y, 0.0)));
    let post = world.insert_collider(
        ColliderBuilder::cylinder(h / 2.0, POST_RADIUS_M)
            .rotation(Vector::new(PI / 2.0, 0.0, 0.0))
            .translation(Vector::new(0.0, 0.0, h / 2.0))
            .collision_groups(fixture_groups())
            .user_data(Tag::LatchPost.bits()),
        Some(post_body),
    );
    let body = world.insert_body(
        RigidBodyBuilder::dynamic()
            .translation(vec3(x, y, cfg.arm_height_m))
            .can_sleep(false),
    );
    let [w, t] = cfg.arm_section_m;
    let l = cfg.arm_length_m as f32;
    let m = cfg.mass_kg as f32;
    let arm = SharedShape::cuboid(l / 2.0, w as f32 / 2.0, t as f32 / 2.0);
    let handle =
        SharedShape::cylinder(cfg.handle_height_m as f32 / 2.0, cfg.handle_radius_m as f32);
    let handle_pose = Pose::from_parts(
        Vector::new(l, 0.0, t as f32 + cfg.handle_height_m as f32 / 2.0),
        Rotation::from_rotation_x(PI / 2.0),
    );
    // The body keeps the post's orientation so the hinge angle reads 0 at rest; the geometry points along
    // the rest direction.
    let rest = Pose::from_rotation(Rotation::from_rotation_z(cfg.rest_yaw_rad as f32));
    let shapes = vec![
        (rest * Pose::translation(l / 2.0, 0.0, t as f32 / 2.0), arm),
        (rest * handle_pose, handle),
    ];
    let collider = world.insert_collider(
        ColliderBuilder::compound(shapes)
            .friction(cfg.friction as f32)
            .mass(m)
            .collision_groups(object_groups())
            .user_data(Tag::Latch.bits()),
        Some(body),
    );
    let joint = RevoluteJointBuilder::new(Vector::Z)
        .local_anchor1(Vector::new(0.0, 0.0, h))
        .local_anchor2(Vector::ZERO)
        .limits([0.0, cfg.travel_rad as f32])
        .motor_model(MotorModel::ForceBased)
        .motor_position(
            0.0,
            cfg.spring_nm_per_rad as f32,
            cfg.spring_damping_nms_per_rad as f32,
        )
        .motor_max_force(cfg.detent_torque_nm as f32)
        .contacts_enabled(false);
    let joint = world.insert_impulse_joint(post_body, body, joint);
    LatchHandles {
        post_body,
        post,
        body,
        collider,
        joint,
    }
}
