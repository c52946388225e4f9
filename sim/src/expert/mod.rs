//! The privileged scripted expert: it reads the true object poses, plans each subtask as Cartesian
//! waypoints for a downward-pointing gripper, and drives the arm through the `Robot` trait with the
//! shared 7-D actions, emitted in K-step chunks at the control rate (replanning at chunk boundaries).
//!
//! Named [`Perturbation`]s make it fail on purpose, so every failure outcome can be reached and pinned.

use crate::scene::SceneConfig;
use crate::task::{Phase, Subtask, Task};
use crate::world::WorldState;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use torl_hw::types::{Action, Pose};

mod legs;

/// A deliberate mistake, to reach failure outcomes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Perturbation {
    /// Behave nominally.
    #[default]
    None,
    /// Close the gripper fully on the egg (and cup): squeeze at the force limit.
    OverSqueeze,
    /// Place the cup/egg this far (m) sideways of the holder, along +y.
    LateralOffset(f64),
    /// Flip the latch only this fraction of the way to the locking edge, then let go.
    ShallowPress(f64),
    /// Open the gripper halfway through the transfer, in mid-air.
    OpenMidAir,
    /// Aim the grasp (cup, egg, latch handle) this far (m) off the object, along +x.
    GraspOffset(f64),
    /// Lower the object (or the fingers on the latch) this far (m) further than planned.
    PressDown(f64),
}

/// Tunables of the expert.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExpertConfig {
    /// Steps per executed chunk, K. Default 10.
    pub chunk_len: usize,
    /// Control period, s. Default 0.05 (20 Hz).
    pub control_period_s: f64,
    /// Free-space TCP speed, m/s. Default 0.15.
    pub travel_speed_m_s: f64,
    /// TCP speed near contact (descend, insert, place), m/s. Default 0.03.
    pub contact_speed_m_s: f64,
    /// Yaw rate limit, rad/s. Default 1.0.
    pub yaw_rate_rad_s: f64,
    /// Hover height of the TCP above a grasp point, m. Default 0.06.
    pub hover_m: f64,
    /// Clearance of a carried object's bottom above any rim, m. Default 0.03.
    pub carry_clearance_m: f64,
    /// Gripper opening used to approach, m. Default 0.065.
    pub open_m: f64,
    /// How far past the cup diameter the gripper is commanded to close, m. Default 0.010 (≈10 N).
    pub cup_squeeze_m: f64,
    /// How far past the egg diameter the gripper is commanded to close, m. Default 0.004 (≈4 N).
    pub egg_squeeze_m: f64,
    /// How far past the latch handle diameter the gripper is commanded to close, m. Default 0.006.
    pub latch_squeeze_m: f64,
    /// Grasp height of the TCP above the cup's bottom, m. Default 0.065.
    pub cup_grasp_height_m: f64,
    /// Grasp height of the TCP above the latch arm's top, m. Default 0.025.
    pub latch_grasp_height_m: f64,
    /// Height of the cup's bottom above the holder floor when it is let go, m. Default 0.002.
    pub cup_release_height_m: f64,
    /// Height of the egg above its seated pose when it is let go, m. Default 0.002.
    pub egg_release_height_m: f64,
    /// Latch turning rate, rad/s. Default 0.6.
    pub flip_rate_rad_s: f64,
    /// How far past the locking edge the latch is pressed, rad. Default 0.1.
    pub latch_overpress_rad: f64,
    /// Dwell after closing or opening the gripper, s. Default 0.5.
    pub gripper_dwell_s: f64,
    /// Height the TCP retreats to after a release, m above the release point. Default 0.06.
    pub retreat_m: f64,
    /// Deliberate mistake. Default none.
    pub perturbation: Perturbation,
}

impl Default for ExpertConfig {
    fn default() -> Self {
        ExpertConfig {
            chunk_len: 10,
            control_period_s: 0.05,
            travel_speed_m_s: 0.15,
            contact_speed_m_s: 0.03,
            yaw_rate_rad_s: 1.0,
            hover_m: 0.06,
            carry_clearance_m: 0.03,
            open_m: 0.065,
            cup_squeeze_m: 0.010,
            egg_squeeze_m: 0.004,
            latch_squeeze_m: 0.006,
            cup_grasp_height_m: 0.065,
            latch_grasp_height_m: 0.025,
            cup_release_height_m: 0.002,
            egg_release_height_m: 0.002,
            flip_rate_rad_s: 0.6,
            latch_overpress_rad: 0.1,
            gripper_dwell_s: 0.5,
            retreat_m: 0.06,
            perturbation: Perturbation::None,
        }
    }
}

/// One straight move of the TCP (position + yaw) with a gripper target, then a dwell.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Segment {
    position_m: Vector3<f64>,
    yaw_rad: f64,
    gripper_m: f64,
    speed_m_s: f64,
    dwell_s: f64,
}

/// Parts of a subtask plan; each expands into segments when it starts, from the state at that moment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Leg {
    Hover,
    Descend,
    Close,
    Lift,
    Transfer,
    /// Move sideways so the object itself (as it actually hangs in the grasp) is over the target.
    Align,
    /// Lower until the object's bottom is just above the holder rim.
    Approach,
    Lower,
    Flip,
    Open,
    Retreat,
    /// Slide the fingers, opened just past the handle, back onto the latch handle where it is now
    /// (a regrip; not in any subtask's own plan).
    Recentre,
}

/// Pause after arriving above (and at) a grasp point, s.
const HOVER_DWELL_S: f64 = 0.2;

/// How far above the carry height the TCP retreats after a release, at least, m.
const RETREAT_ABOVE_CARRY_M: f64 = 0.03;

/// Opening past the latch handle's diameter while a regrip slides the fingers back onto it, m.
const REGRIP_CLEARANCE_M: f64 = 0.002;

/// How far above the release height the final alignment happens, m.
const APPROACH_GAP_M: f64 = 0.045;

fn legs(subtask: Subtask) -> &'static [Leg] {
    use Leg::*;
    match subtask {
        Subtask::Cup | Subtask::Egg => &[
            Hover, Descend, Close, Lift, Transfer, Align, Approach, Align, Lower, Open, Retreat,
        ],
        Subtask::Latch => &[Hover, Descend, Close, Flip, Open, Retreat],
    }
}

/// The legs of a short latch correction.
fn correction_legs(c: LatchCorrection) -> &'static [Leg] {
    use Leg::*;
    match c {
        LatchCorrection::Push => &[Flip],
        LatchCorrection::Regrip => &[Recentre, Close],
        LatchCorrection::Regrasp => &[Hover, Descend, Close, Flip],
    }
}

/// Downward-pointing gripper with the fingers closing along `(−sin yaw, cos yaw)`.
pub fn down_orientation(yaw_rad: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_rad)
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::PI)
}

/// The yaw of a (roughly) downward tool orientation: for a downward tool, x = (−cos yaw, −sin yaw).
fn tool_yaw(rotation: &UnitQuaternion<f64>) -> f64 {
    let x = rotation * Vector3::x();
    (-x.y).atan2(-x.x)
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI
}

/// A short latch correction an operator drives from the current state (see
/// [`Expert::latch_correction`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LatchCorrection {
    /// The handle is held: flip on from the current angle past the (true) locking edge.
    Push,
    /// The grip is fading: open just past the handle, slide the fingers back onto it where it is
    /// now and squeeze again.
    Regrip,
    /// The handle was lost: hover over it where it is now, descend, close, and flip on from there.
    Regrasp,
}

/// The scripted expert.
#[derive(Debug, Clone)]
pub struct Expert {
    config: ExpertConfig,
    scene: SceneConfig,
    task: Task,
    subtask: usize,
    leg: usize,
    queue: VecDeque<Segment>,
    position_m: Vector3<f64>,
    /// The commanded TCP position when the current chunk was planned (world frame), m.
    planned_at_m: Vector3<f64>,
    yaw_rad: f64,
    gripper_m: f64,
    dwell_left_s: f64,
    grasp_offset_m: Vector3<f64>,
    /// The flip starts at the latch's current angle instead of at rest (corrections).
    flip_from_current: bool,
    /// A correction's own legs, replacing the subtask's plan (None: the subtask's plan).
    correction: Option<LatchCorrection>,
}

impl Expert {
    /// An expert for `task`, starting from the TCP pose `start` with the gripper at `gripper_m`.
    pub fn new(
        config: ExpertConfig,
        scene: &SceneConfig,
        task: Task,
        start: &Pose,
        gripper_m: f64,
    ) -> Self {
        let iso = start.to_isometry();
        let yaw = tool_yaw(&iso.rotation);
        Expert {
            config,
            scene: scene.clone(),
            task,
            subtask: 0,
            leg: 0,
            queue: VecDeque::new(),
            position_m: iso.translation.vector,
            planned_at_m: iso.translation.vector,
            yaw_rad: yaw,
            gripper_m,
            dwell_left_s: 0.0,
            grasp_offset_m: Vector3::zeros(),
            flip_from_current: false,
            correction: None,
        }
    }

    /// Replaces a Latch expert's plan with the correction `c` from the current state (the flip,
    /// when it runs, continues from the latch's current angle); the plan ends after the
    /// correction's last leg, before any release. No effect on other tasks. Call before the
    /// first chunk.
    pub fn latch_correction(&mut self, c: LatchCorrection) {
        if self.task.subtasks().get(self.subtask) != Some(&Subtask::Latch) {
            return;
        }
        self.correction = Some(c);
        self.leg = 0;
        self.flip_from_current = true;
    }

    /// Starts the first subtask's plan at its lift when `s` shows its object already held (both
    /// pads on the cup or the egg): a correction taken over with the object in hand carries it
    /// from where it is instead of re-grasping it. Call before the first chunk.
    pub fn resume_holding(&mut self, s: &WorldState) {
        let Some(&subtask) = self.task.subtasks().get(self.subtask) else {
            return;
        };
        let held = match subtask {
            Subtask::Cup => s.pads_on_cup,
            Subtask::Egg => s.pads_on_egg,
            Subtask::Latch => return,
        };
        if held.iter().all(|p| *p)
            && let Some(lift) = legs(subtask).iter().position(|l| *l == Leg::Lift)
        {
            self.leg = self.leg.max(lift);
        }
    }

    /// Starts the plan at `subtask` of the task (the subtasks before it count as done); no
    /// effect when the task has no such subtask. Call before the first chunk.
    pub fn start_at(&mut self, subtask: Subtask) {
        if let Some(i) = self.task.subtasks().iter().position(|t| *t == subtask) {
            (self.subtask, self.leg) = (i, 0);
        }
    }

    /// Enters the current subtask's plan at the leg the physical state `s` in `phase` calls for,
    /// as an operator taking over there would: letting go when the object is placed (`Release`);
    /// with the cup or egg in both pads, re-aligning over the holder (from `Insert`/`Place`) or
    /// lifting and carrying it (otherwise); with the latch handle held, opening once it is
    /// locked, else flipping on from its current angle; with nothing held, from the hover. The
    /// latch flip always starts at the angle the latch is at. Call before the first chunk.
    pub fn resume_from_state(&mut self, s: &WorldState, phase: Phase) {
        let Some(&subtask) = self.task.subtasks().get(self.subtask) else {
            return;
        };
        let plan = legs(subtask);
        let at = |leg: Leg| plan.iter().position(|l| *l == leg).unwrap_or(0);
        let held = |pads: [bool; 2]| pads.iter().all(|p| *p);
        self.leg = match subtask {
            Subtask::Cup | Subtask::Egg => {
                let pads = if subtask == Subtask::Cup {
                    s.pads_on_cup
                } else {
                    s.pads_on_egg
                };
                match phase {
                    Phase::Release => at(Leg::Open),
                    Phase::Insert | Phase::Place if held(pads) => at(Leg::Align),
                    _ if held(pads) => at(Leg::Lift),
                    _ => at(Leg::Hover),
                }
            }
            Subtask::Latch => {
                self.flip_from_current = true;
                match held(s.pads_on_latch) {
                    true if s.latch_locked => at(Leg::Open),
                    true => at(Leg::Flip),
                    false => at(Leg::Hover),
                }
            }
        };
    }

    /// The configuration.
    pub fn config(&self) -> &ExpertConfig {
        &self.config
    }

    /// True once every subtask's plan has run out.
    pub fn finished(&self) -> bool {
        self.subtask >= self.task.subtasks().len()
    }

    /// The next K actions, planned from the true state `s` (replanning only at chunk boundaries).
    pub fn chunk(&mut self, s: &WorldState) -> Vec<Action> {
        self.planned_at_m = self.position_m;
        (0..self.config.chunk_len).map(|_| self.step(s)).collect()
    }

    /// Re-anchors the expert's commanded pose (position and yaw) to what the robot actually
    /// applied: after limits, a human's steps or a refiner's chunk.
    pub fn sync(&mut self, applied_target: &Pose) {
        let iso = applied_target.to_isometry();
        self.position_m = iso.translation.vector;
        self.yaw_rad = tool_yaw(&iso.rotation);
    }

    fn step(&mut self, s: &WorldState) -> Action {
        let dt = self.config.control_period_s;
        let (p0, yaw0) = (self.position_m, self.yaw_rad);
        if self.queue.is_empty() {
            self.refill(s);
        }
        if let Some(seg) = self.queue.front().copied() {
            let dp = seg.position_m - self.position_m;
            let dist = dp.norm();
            let step = seg.speed_m_s * dt;
            self.position_m = if dist <= step {
                seg.position_m
            } else {
                self.position_m + dp * (step / dist)
            };
            let dyaw = wrap(seg.yaw_rad - self.yaw_rad);
            let max_yaw = self.config.yaw_rate_rad_s * dt;
            self.yaw_rad += dyaw.clamp(-max_yaw, max_yaw);
            self.gripper_m = seg.gripper_m;
            let arrived = dist <= step && dyaw.abs() <= max_yaw;
            if arrived {
                if self.dwell_left_s <= 0.0 {
                    self.dwell_left_s = seg.dwell_s;
                }
                self.dwell_left_s -= dt;
                if self.dwell_left_s <= 1e-9 {
                    self.dwell_left_s = 0.0;
                    self.queue.pop_front();
                }
            }
        }
        let rot = down_orientation(self.yaw_rad) * down_orientation(yaw0).inverse();
        Action {
            delta_position_m: (self.position_m - p0).into(),
            delta_rotation_rad: rot.scaled_axis().into(),
            gripper_m: self.gripper_m,
        }
    }

    fn refill(&mut self, s: &WorldState) {
        while self.queue.is_empty() && !self.finished() {
            let subtask = self.task.subtasks()[self.subtask];
            let plan = match self.correction {
                Some(c) => correction_legs(c),
                None => legs(subtask),
            };
            if self.correction.is_some() && self.leg >= plan.len() {
                self.subtask = self.task.subtasks().len();
                continue;
            }
            if self.leg >= plan.len() {
                self.subtask += 1;
                self.leg = 0;
                continue;
            }
            let leg = plan[self.leg];
            self.leg += 1;
            let segs = match subtask {
                Subtask::Cup => self.cup_leg(leg, s),
                Subtask::Latch => self.latch_leg(leg, s),
                Subtask::Egg => self.egg_leg(leg, s),
            };
            self.queue.extend(segs);
        }
    }
}

/// The TCP pose the expert would command at `position_m` and `yaw_rad` (for tests and tools).
pub fn expert_pose(position_m: Vector3<f64>, yaw_rad: f64) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(position_m), down_orientation(yaw_rad))
}

/// The expert's plan as one action per control step. Chunks of K are planned from the state at
/// each chunk boundary (the state is only built then). Both episode loops use this: the sim's,
/// planning on the true state or a belief, and the rig's.
#[derive(Debug, Clone)]
pub struct PlanCursor {
    expert: Expert,
    pending: VecDeque<Action>,
}

impl PlanCursor {
    /// Steps through `expert`'s plan.
    pub fn new(expert: Expert) -> Self {
        PlanCursor {
            expert,
            pending: VecDeque::new(),
        }
    }

    /// The next planned action; `state` is asked for only when a new chunk is planned. `None` once
    /// the whole plan has been handed out.
    pub fn next(&mut self, state: impl FnOnce() -> WorldState) -> Option<Action> {
        if self.pending.is_empty() && !self.expert.finished() {
            self.pending.extend(self.expert.chunk(&state()));
        }
        self.pending.pop_front()
    }

    /// Whether the whole plan has been handed out.
    pub fn finished(&self) -> bool {
        self.pending.is_empty() && self.expert.finished()
    }

    /// The TCP position the plan has commanded so far (world frame), m.
    pub fn commanded_position_m(&self) -> Vector3<f64> {
        self.expert.position_m
    }

    /// Steps per planned chunk.
    pub fn chunk_len(&self) -> usize {
        self.expert.config().chunk_len
    }

    /// The control period the plan is stepped at, s.
    pub fn control_period_s(&self) -> f64 {
        self.expert.config().control_period_s
    }

    /// Drops the rest of the current chunk (someone else acted; it was planned from a stale pose).
    pub fn interrupt(&mut self) {
        self.pending.clear();
    }

    /// Re-anchors the plan to the TCP target actually commanded (world frame).
    pub fn sync(&mut self, applied_target: &Pose) {
        self.expert.sync(applied_target);
    }
}
