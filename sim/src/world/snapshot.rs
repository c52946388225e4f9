//! Plain snapshots of the world for visualisers: every body's name, its collision geometry as primitives
//! (in the body frame) and its pose each step. The rerun adapter in `experiments` draws from these; the
//! simulator itself never imports a visualiser.

use super::World;
use super::convert::to_isometry;
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use rapier3d::prelude::*;

/// A drawable primitive, centred on its local frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Primitive {
    /// A box with these half extents, m.
    Box {
        /// Half extents along local x, y, z, m.
        half_extents_m: [f64; 3],
    },
    /// A sphere.
    Sphere {
        /// Radius, m.
        radius_m: f64,
    },
    /// A cylinder along local z (convex prisms, such as the cup, are drawn as their bounding cylinder).
    Cylinder {
        /// Half length along z, m.
        half_height_m: f64,
        /// Radius, m.
        radius_m: f64,
    },
}

/// One primitive placed in its body's frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PartShape {
    /// Pose of the primitive in the body frame.
    pub local_pose: Isometry3<f64>,
    /// The primitive.
    pub primitive: Primitive,
}

/// A named body and its geometry.
#[derive(Debug, Clone, PartialEq)]
pub struct Part {
    /// Entity-style name, e.g. `arm/link3`, `cup`, `latch/arm`.
    pub name: String,
    /// Its collision geometry as primitives.
    pub shapes: Vec<PartShape>,
}

fn push_shape(shape: &dyn Shape, pose: Isometry3<f64>, out: &mut Vec<PartShape>) {
    if let Some(c) = shape.as_cuboid() {
        let h = c.half_extents;
        let half_extents_m = [h.x as f64, h.y as f64, h.z as f64];
        out.push(PartShape {
            local_pose: pose,
            primitive: Primitive::Box { half_extents_m },
        });
    } else if let Some(b) = shape.as_ball() {
        out.push(PartShape {
            local_pose: pose,
            primitive: Primitive::Sphere {
                radius_m: b.radius as f64,
            },
        });
    } else if let Some(c) = shape.as_cylinder() {
        // parry cylinders run along y.
        let to_z =
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -std::f64::consts::FRAC_PI_2);
        let primitive = Primitive::Cylinder {
            half_height_m: c.half_height as f64,
            radius_m: c.radius as f64,
        };
        out.push(PartShape {
            local_pose: pose * to_z,
            primitive,
        });
    } else if let Some(compound) = shape.as_compound() {
        for (sub_pose, sub) in compound.shapes() {
            push_shape(sub.as_ref(), pose * to_isometry(sub_pose), out);
        }
    } else if let Some(hull) = shape.as_convex_polyhedron() {
        let pts = hull.points();
        let radius_m = pts
            .iter()
            .map(|p| (p.x as f64).hypot(p.y as f64))
            .fold(0.0, f64::max);
        let half_height_m = pts.iter().map(|p| (p.z as f64).abs()).fold(0.0, f64::max);
        out.push(PartShape {
            local_pose: pose,
            primitive: Primitive::Cylinder {
                half_height_m,
                radius_m,
            },
        });
    }
}

impl World {
    /// Every named body with its geometry, in a fixed order (the order of [`World::part_poses`]).
    pub fn parts(&self) -> Vec<Part> {
        self.part_bodies
            .iter()
            .map(|(name, body)| {
                let mut shapes = Vec::new();
                if let Some(b) = self.physics.bodies.get(*body) {
                    for c in b
                        .colliders()
                        .iter()
                        .filter_map(|h| self.physics.colliders.get(*h))
                    {
                        let local = c
                            .position_wrt_parent()
                            .map_or_else(Isometry3::identity, to_isometry);
                        push_shape(c.shape(), local, &mut shapes);
                    }
                }
                Part {
                    name: name.clone(),
                    shapes,
                }
            })
            .collect()
    }

    /// World pose of every part, in the order of [`World::parts`].
    pub fn part_poses(&self) -> Vec<Isometry3<f64>> {
        self.part_bodies
            .iter()
            .map(|(_, body)| {
                self.physics
                    .bodies
                    .get(*body)
                    .map_or_else(Isometry3::identity, |b| to_isometry(b.position()))
            })
            .collect()
    }
}
