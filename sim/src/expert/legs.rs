//! How each leg of a subtask plan expands into segments from the state when it starts: the
//! pick-and-place legs of the cup and the egg, and the latch's grip, flip and the operator's
//! short corrections.

use super::{
    APPROACH_GAP_M, Expert, HOVER_DWELL_S, Leg, Perturbation, REGRIP_CLEARANCE_M,
    RETREAT_ABOVE_CARRY_M, Segment, wrap,
};
use crate::world::WorldState;
use crate::world::fixtures::egg_seated_center_z;
use nalgebra::Vector3;

impl Expert {
    fn seg(
        &self,
        position_m: Vector3<f64>,
        yaw_rad: f64,
        gripper_m: f64,
        speed_m_s: f64,
        dwell_s: f64,
    ) -> Segment {
        Segment {
            position_m,
            yaw_rad,
            gripper_m,
            speed_m_s,
            dwell_s,
        }
    }

    /// Rise (if needed) and travel to hover above `grasp`, turning to `yaw`, gripper open.
    fn hover_over(&self, grasp: Vector3<f64>, yaw: f64) -> Vec<Segment> {
        let c = &self.config;
        let here = self.position_m;
        let up = Vector3::new(here.x, here.y, here.z.max(grasp.z + c.hover_m));
        let above = grasp + Vector3::z() * c.hover_m;
        vec![
            self.seg(up, yaw, c.open_m, c.travel_speed_m_s, 0.0),
            self.seg(above, yaw, c.open_m, c.travel_speed_m_s, HOVER_DWELL_S),
        ]
    }

    /// Descend, gripper open, to the grasp point.
    fn descend_to(&self, grasp: Vector3<f64>, yaw: f64) -> Segment {
        let c = &self.config;
        self.seg(
            grasp,
            yaw,
            c.open_m,
            c.contact_speed_m_s * 2.0,
            HOVER_DWELL_S,
        )
    }

    fn radial_yaw(p: &[f64; 3]) -> f64 {
        p[1].atan2(p[0])
    }

    fn squeeze(&self, diameter_m: f64, squeeze_m: f64) -> f64 {
        match self.config.perturbation {
            Perturbation::OverSqueeze => 0.0,
            _ => (diameter_m - squeeze_m).max(0.0),
        }
    }

    fn grasp_offset(&self) -> Vector3<f64> {
        match self.config.perturbation {
            Perturbation::GraspOffset(d) => Vector3::new(d, 0.0, 0.0),
            _ => Vector3::zeros(),
        }
    }

    fn press_down(&self) -> f64 {
        match self.config.perturbation {
            Perturbation::PressDown(d) => d,
            _ => 0.0,
        }
    }

    fn lateral_offset(&self) -> Vector3<f64> {
        match self.config.perturbation {
            Perturbation::LateralOffset(d) => Vector3::new(0.0, d, 0.0),
            _ => Vector3::zeros(),
        }
    }

    /// Hover → descend → close → lift → transfer → lower → open → retreat, for an object at `obj` whose
    /// grasp point is `grasp_z` (TCP height) and whose placement TCP height is `place_z`.
    #[allow(clippy::too_many_arguments)]
    fn pick_place_leg(
        &mut self,
        leg: Leg,
        obj: &[f64; 3],
        grasp_z: f64,
        carry_z: f64,
        target_xy: [f64; 2],
        place_z: f64,
        closed_m: f64,
    ) -> Vec<Segment> {
        let c = self.config.clone();
        let yaw = self.yaw_rad;
        let here = self.position_m;
        let grasp = Vector3::new(obj[0], obj[1], grasp_z) + self.grasp_offset();
        let target = Vector3::new(target_xy[0], target_xy[1], 0.0)
            + self.grasp_offset_m
            + self.lateral_offset();
        let place_z = place_z - self.press_down();
        match leg {
            Leg::Hover => self.hover_over(grasp, Self::radial_yaw(obj)),
            Leg::Descend => vec![self.descend_to(grasp, yaw)],
            Leg::Close => {
                vec![self.seg(here, yaw, closed_m, c.contact_speed_m_s, c.gripper_dwell_s)]
            }
            Leg::Lift => {
                // Remember where the object sits relative to the TCP, to place it precisely.
                self.grasp_offset_m = Vector3::new(here.x - obj[0], here.y - obj[1], 0.0);
                vec![self.seg(
                    Vector3::new(here.x, here.y, carry_z),
                    yaw,
                    closed_m,
                    c.contact_speed_m_s * 2.0,
                    0.0,
                )]
            }
            Leg::Transfer => {
                let over = Vector3::new(target.x, target.y, carry_z);
                if c.perturbation == Perturbation::OpenMidAir {
                    let mid = (here + over) / 2.0;
                    vec![
                        self.seg(mid, yaw, closed_m, c.travel_speed_m_s, 0.0),
                        self.seg(mid, yaw, c.open_m, c.travel_speed_m_s, 1.0),
                    ]
                } else {
                    vec![self.seg(over, yaw, closed_m, c.travel_speed_m_s, 0.3)]
                }
            }
            Leg::Align => {
                let fix = Vector3::new(target_xy[0] - obj[0], target_xy[1] - obj[1], 0.0)
                    + self.lateral_offset();
                vec![self.seg(here + fix, yaw, closed_m, c.contact_speed_m_s, 0.3)]
            }
            Leg::Approach => {
                let z = place_z + (carry_z - place_z).min(APPROACH_GAP_M);
                vec![self.seg(
                    Vector3::new(here.x, here.y, z),
                    yaw,
                    closed_m,
                    c.contact_speed_m_s,
                    0.0,
                )]
            }
            Leg::Lower => vec![self.seg(
                Vector3::new(here.x, here.y, place_z),
                yaw,
                closed_m,
                c.contact_speed_m_s,
                0.2,
            )],
            Leg::Open => {
                vec![self.seg(here, yaw, c.open_m, c.contact_speed_m_s, c.gripper_dwell_s)]
            }
            Leg::Retreat => {
                // Clear the object even when it hung up high (on a rim).
                let z = (here.z + c.retreat_m).max(carry_z + RETREAT_ABOVE_CARRY_M);
                vec![self.seg(
                    Vector3::new(here.x, here.y, z),
                    yaw,
                    c.open_m,
                    c.contact_speed_m_s * 2.0,
                    0.0,
                )]
            }
            Leg::Flip | Leg::Recentre => Vec::new(),
        }
    }

    /// Where an object seen at `position_m` when the chunk was planned is now. A held object
    /// moves with the hand: it has moved as far as the commanded TCP since `s` was taken. So a leg
    /// that starts mid-chunk, when `s` is a few steps old, plans from the same geometry as one
    /// that starts on a chunk boundary (where the two are the same). An object not in hand is
    /// where `s` saw it.
    fn object_now(&self, position_m: &[f64; 3], in_hand: bool) -> Vector3<f64> {
        let seen = Vector3::from(*position_m);
        if in_hand {
            seen + (self.position_m - self.planned_at_m)
        } else {
            seen
        }
    }

    pub(super) fn cup_leg(&mut self, leg: Leg, s: &WorldState) -> Vec<Segment> {
        let cup = self.scene.cup.clone();
        let c = &self.config;
        let in_hand = s.pads_on_cup.iter().all(|t| *t);
        let at = self.object_now(&s.cup.position_m, in_hand);
        let bottom = at.z - cup.height_m / 2.0;
        let grasp_z = bottom + c.cup_grasp_height_m;
        // TCP height above the cup bottom, as grasped (measured when planning each leg).
        let held = if in_hand {
            self.position_m.z - bottom
        } else {
            c.cup_grasp_height_m
        };
        let carry_z = cup.holder_depth_m + c.carry_clearance_m + held;
        let place_z = c.cup_release_height_m + held;
        let closed = self.squeeze(2.0 * cup.radius_m, c.cup_squeeze_m);
        self.pick_place_leg(
            leg,
            &at.into(),
            grasp_z,
            carry_z,
            cup.holder_xy_m,
            place_z,
            closed,
        )
    }

    pub(super) fn egg_leg(&mut self, leg: Leg, s: &WorldState) -> Vec<Segment> {
        let egg = self.scene.egg.clone();
        let c = &self.config;
        let seated = egg_seated_center_z(&egg);
        let in_hand = s.pads_on_egg.iter().all(|t| *t);
        let at = self.object_now(&s.egg.position_m, in_hand);
        let held = if in_hand {
            self.position_m.z - at.z
        } else {
            0.0
        };
        let carry_z = seated + egg.radius_m + c.carry_clearance_m + held;
        let place_z = seated + c.egg_release_height_m + held;
        let closed = self.squeeze(2.0 * egg.radius_m, c.egg_squeeze_m);
        self.pick_place_leg(
            leg,
            &at.into(),
            at.z,
            carry_z,
            egg.holder_xy_m,
            place_z,
            closed,
        )
    }

    /// TCP position and yaw that hold the latch handle at hinge angle `angle`.
    fn latch_grip(&self, angle: f64) -> (Vector3<f64>, f64) {
        let l = &self.scene.latch;
        let dir = l.rest_yaw_rad + angle;
        let z = l.arm_height_m + l.arm_section_m[1] + self.config.latch_grasp_height_m;
        let p = Vector3::new(
            l.hinge_xy_m[0] + l.arm_length_m * dir.cos(),
            l.hinge_xy_m[1] + l.arm_length_m * dir.sin(),
            z,
        ) + self.grasp_offset()
            - Vector3::z() * self.press_down();
        // Fingers close along the arc's tangent: gripper y ∥ (−sin dir, cos dir).
        (p, wrap(dir - std::f64::consts::PI))
    }

    pub(super) fn latch_leg(&mut self, leg: Leg, s: &WorldState) -> Vec<Segment> {
        let l = self.scene.latch.clone();
        let c = self.config.clone();
        let here = self.position_m;
        let (grip, yaw) = self.latch_grip(s.latch_angle_rad);
        let closed = self.squeeze(2.0 * l.handle_radius_m, c.latch_squeeze_m);
        match leg {
            Leg::Hover => self.hover_over(grip, yaw),
            Leg::Descend => vec![self.descend_to(grip, yaw)],
            Leg::Close => vec![self.seg(
                here,
                self.yaw_rad,
                closed,
                c.contact_speed_m_s,
                c.gripper_dwell_s,
            )],
            Leg::Flip => {
                let end = match c.perturbation {
                    Perturbation::ShallowPress(f) => f * l.lock_angle_rad,
                    _ => (l.lock_angle_rad + c.latch_overpress_rad).min(l.travel_rad),
                };
                let start = if self.flip_from_current {
                    s.latch_angle_rad.clamp(0.0, end)
                } else {
                    0.0
                };
                let n = (((end - start) / 0.05).ceil() as usize).max(1);
                let arc_speed = c.flip_rate_rad_s * l.arm_length_m;
                (1..=n)
                    .map(|i| {
                        let (p, y) = self.latch_grip(start + (end - start) * i as f64 / n as f64);
                        self.seg(p, y, closed, arc_speed, if i == n { 0.3 } else { 0.0 })
                    })
                    .collect()
            }
            Leg::Open => vec![self.seg(
                here,
                self.yaw_rad,
                c.open_m,
                c.contact_speed_m_s,
                c.gripper_dwell_s,
            )],
            Leg::Retreat => vec![self.seg(
                here + Vector3::z() * c.retreat_m,
                self.yaw_rad,
                c.open_m,
                c.contact_speed_m_s * 2.0,
                0.0,
            )],
            Leg::Recentre => {
                let loose = 2.0 * l.handle_radius_m + REGRIP_CLEARANCE_M;
                vec![self.seg(grip, yaw, loose, c.contact_speed_m_s, 0.0)]
            }
            Leg::Lift | Leg::Transfer | Leg::Align | Leg::Approach | Leg::Lower => Vec::new(),
        }
    }
}
