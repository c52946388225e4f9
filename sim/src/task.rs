//! Tasks, ground-truth stages and outcome labels (docs/design.md §4), all computed from the simulated physical
//! state (poses, hinge angle, contacts, the egg's break flag) — never from what a script meant to do.

use crate::scene::SceneConfig;
use crate::world::WorldState;
use crate::world::fixtures::egg_seated_center_z;
use serde::{Deserialize, Serialize};
pub use torl_hw::stage::{ContactWindow, Phase, Stage, Subtask};

/// What an episode asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Task {
    /// Insert the coffee cup into its holder.
    Cup,
    /// Flip and lock the latch.
    Latch,
    /// Move the egg to its holder unbroken.
    Egg,
    /// Cup → Latch → Egg in one rollout.
    Full,
}

impl Task {
    /// The subtasks in execution order.
    pub fn subtasks(self) -> &'static [Subtask] {
        match self {
            Task::Cup => &[Subtask::Cup],
            Task::Latch => &[Subtask::Latch],
            Task::Egg => &[Subtask::Egg],
            Task::Full => &[Subtask::Cup, Subtask::Latch, Subtask::Egg],
        }
    }

    /// The episode time limit from the scene, s.
    pub fn time_limit_s(self, scene: &SceneConfig) -> f64 {
        scene.criteria.time_limit_s[self as usize]
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Task::Cup => "cup",
            Task::Latch => "latch",
            Task::Egg => "egg",
            Task::Full => "full",
        }
    }
}

/// How an episode ended (one label per episode).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// Every subtask succeeded.
    Success,
    /// Cup never reached the holder.
    CupHolderMiss,
    /// Cup resting on the holder rim.
    CupRimHangUp,
    /// Cup stuck part-way into the holder.
    CupPartialInsertion,
    /// Cup tilted over.
    CupLargeTilt,
    /// Cup dropped in mid-air.
    CupDrop,
    /// The robot pressed a fixture too hard during the cup subtask.
    CupUnsafeContact,
    /// The latch was never gripped.
    LatchMissed,
    /// The handle slipped out of the closed gripper while flipping.
    LatchSlip,
    /// Nearly at the locking edge but not past it.
    LatchMissedLockingEdge,
    /// Released part-way, short of the rebound range.
    LatchIncompleteLock,
    /// Pressed into the detent range but sprang back open after release.
    LatchRebound,
    /// The robot pushed the latch or a fixture too hard.
    LatchUnsafeForce,
    /// The egg slipped out of the closed grasp.
    EggSlip,
    /// The egg fell after the gripper opened in mid-air.
    EggDrop,
    /// The egg rolled off its holder after release.
    EggRollingOut,
    /// The egg broke while grasped (excess grip force).
    EggExcessGrip,
    /// The egg broke from an impact (visible damage).
    EggDamage,
    /// The grasped egg was pushed into its holder.
    EggHolderCollision,
    /// The robot pressed a fixture too hard during the egg subtask.
    EggUnsafeContact,
    /// The time limit passed with no outcome.
    Timeout,
}

impl Outcome {
    /// The label used in results and traces, e.g. `cup_rim_hang_up`.
    pub fn label(self) -> String {
        serde_json::to_value(self)
            .ok()
            .and_then(|v| v.as_str().map(str::to_owned))
            .unwrap_or_default()
    }

    /// True when no correction can undo the outcome: a broken egg, excess force on a fixture
    /// (a safety stop) or the time limit. An operator's take-over may still recover any other
    /// failure during online collection.
    pub fn is_irreversible(self) -> bool {
        matches!(
            self,
            Outcome::EggExcessGrip
                | Outcome::EggDamage
                | Outcome::CupUnsafeContact
                | Outcome::LatchUnsafeForce
                | Outcome::EggUnsafeContact
                | Outcome::Timeout
        )
    }

    /// Every label, for complete summaries.
    pub const ALL: [Outcome; 21] = [
        Outcome::Success,
        Outcome::CupHolderMiss,
        Outcome::CupRimHangUp,
        Outcome::CupPartialInsertion,
        Outcome::CupLargeTilt,
        Outcome::CupDrop,
        Outcome::CupUnsafeContact,
        Outcome::LatchMissed,
        Outcome::LatchSlip,
        Outcome::LatchMissedLockingEdge,
        Outcome::LatchIncompleteLock,
        Outcome::LatchRebound,
        Outcome::LatchUnsafeForce,
        Outcome::EggSlip,
        Outcome::EggDrop,
        Outcome::EggRollingOut,
        Outcome::EggExcessGrip,
        Outcome::EggDamage,
        Outcome::EggHolderCollision,
        Outcome::EggUnsafeContact,
        Outcome::Timeout,
    ];
}

/// Whether the episode goes on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Progress {
    /// Still running, in this stage.
    Running(Stage),
    /// Finished with this outcome.
    Done(Outcome),
}

/// Time after touching a fixture during which a release still counts as supported, s.
const SUPPORT_WINDOW_S: f64 = 0.1;
/// An object this far below the table top has fallen off it, m.
const OFF_TABLE_M: f64 = 0.05;
/// Distance beyond the holder's reach at which a released, rolling egg counts as rolled out, m.
const ROLL_OUT_MARGIN_M: f64 = 0.03;
/// Height tolerance of a seated egg, m.
const EGG_SEAT_TOLERANCE_M: f64 = 0.004;
/// Height above its rest pose at which an object counts as lifted, m.
const LIFT_HEIGHT_M: f64 = 0.01;
/// Height above its rest pose above which an unsupported release counts as a drop, m.
const DROP_HEIGHT_M: f64 = 0.01;
/// How much narrower than the egg the gripper must be to count as still closed on it, m.
const EGG_SLIP_MARGIN_M: f64 = 0.002;
/// Extra radius around the holder wall within which a resting cup counts as at the holder, m.
const NEAR_HOLDER_MARGIN_M: f64 = 0.01;
/// Slide of the cup up the grasp that shows the insertion was blocked, m.
const RIM_SLIDE_M: f64 = 0.005;
/// A cup whose centre is within this of the rim height (above the seated height) hangs on the rim, m.
const RIM_BAND_M: f64 = 0.01;

fn dist_xy(p: &[f64; 3], c: &[f64; 2]) -> f64 {
    ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2)).sqrt()
}

fn both(t: [bool; 2]) -> bool {
    t[0] && t[1]
}

/// Memory a subtask monitor keeps between steps (all derived from past physical states).
#[derive(Debug, Clone, Default)]
struct Memory {
    grasped_ever: bool,
    lifted: bool,
    robot_was_on: bool,
    last_supported_s: Option<f64>,
    dropped: bool,
    tilted_since_s: Option<f64>,
    hold_offset_m: Option<f64>,
    blocked_at_rim: bool,
    released_at_s: Option<f64>,
    max_angle_rad: f64,
}

/// Tracks one subtask: its stage each step and its outcome.
#[derive(Debug, Clone)]
pub struct SubtaskMonitor {
    subtask: Subtask,
    mem: Memory,
}

impl SubtaskMonitor {
    /// A fresh monitor.
    pub fn new(subtask: Subtask) -> Self {
        SubtaskMonitor {
            subtask,
            mem: Memory::default(),
        }
    }

    /// Updates with this step's state.
    pub fn update(&mut self, s: &WorldState, scene: &SceneConfig) -> Progress {
        match self.subtask {
            Subtask::Cup => self.cup(s, scene),
            Subtask::Latch => self.latch(s, scene),
            Subtask::Egg => self.egg(s, scene),
        }
    }

    fn stage(&self, phase: Phase) -> Progress {
        Progress::Running(Stage {
            subtask: self.subtask,
            phase,
        })
    }

    /// Tracks grasp and release: an object the robot lets go of in the air — clear of its rest height and
    /// not resting on anything within the last moment — has been dropped.
    fn track_release(
        &mut self,
        t_s: f64,
        grasped: bool,
        robot: bool,
        fixture: bool,
        height_m: f64,
    ) {
        if fixture {
            self.mem.last_supported_s = Some(t_s);
        }
        let released = self.mem.robot_was_on && !robot;
        let recently_supported = self
            .mem
            .last_supported_s
            .is_some_and(|t0| t_s - t0 < SUPPORT_WINDOW_S);
        if released && self.mem.lifted && height_m > DROP_HEIGHT_M && !recently_supported {
            self.mem.dropped = true;
        }
        self.mem.robot_was_on = robot;
        self.mem.grasped_ever |= grasped;
        self.mem.lifted |= grasped && height_m > LIFT_HEIGHT_M;
    }

    /// True once an object has lain tilted over, untouched by the robot, for the settle time.
    fn tilted_over(
        &mut self,
        s: &WorldState,
        tilt_rad: f64,
        touching: bool,
        scene: &SceneConfig,
    ) -> bool {
        if touching || tilt_rad <= scene.criteria.large_tilt_rad {
            self.mem.tilted_since_s = None;
            return false;
        }
        let since = *self.mem.tilted_since_s.get_or_insert(s.t_s);
        s.t_s - since >= scene.criteria.settle_s
    }

    /// Tracks "released and left alone": returns true once the robot has been off the object for `settle_s`
    /// with the object at rest.
    fn settled(&mut self, s: &WorldState, touching: bool, speed: f64, scene: &SceneConfig) -> bool {
        if touching || speed > scene.criteria.rest_speed_m_s {
            self.mem.released_at_s = None;
            return false;
        }
        let since = *self.mem.released_at_s.get_or_insert(s.t_s);
        s.t_s - since >= scene.criteria.settle_s
    }

    fn cup(&mut self, s: &WorldState, scene: &SceneConfig) -> Progress {
        let c = &scene.cup;
        if s.unsafe_contact {
            return Progress::Done(Outcome::CupUnsafeContact);
        }
        let bottom = s.cup.position_m[2] - c.height_m / 2.0;
        let d = dist_xy(&s.cup.position_m, &c.holder_xy_m);
        let inner = c.radius_m + c.holder_clearance_m;
        let near_holder = d < inner + c.holder_wall_m && bottom < c.holder_depth_m + 0.02;
        let grasped = both(s.pads_on_cup);
        // A cup let go over the holder mouth falls into the holder: that is an insertion, not a drop.
        let over_mouth = d < inner;
        self.track_release(
            s.t_s,
            grasped,
            s.robot_on[0],
            s.supported[0] || over_mouth,
            bottom,
        );
        if self.mem.dropped || s.cup.position_m[2] < -OFF_TABLE_M {
            return Progress::Done(Outcome::CupDrop);
        }
        self.track_rim_block(s, scene, grasped, d);
        if self.mem.lifted
            && (self.tilted_over(s, s.cup.tilt_rad, s.robot_on[0], scene)
                || self.settled(s, s.robot_on[0], s.cup.speed_m_s, scene))
        {
            return Progress::Done(self.classify_cup(s, scene, d));
        }
        let tcp = &s.tcp_position_m;
        let at_cup = dist_xy(tcp, &[s.cup.position_m[0], s.cup.position_m[1]]) < c.radius_m;
        let phase = match (grasped, near_holder) {
            (true, true) => Phase::Insert,
            (true, false) if bottom > 0.005 => Phase::Transport,
            (true, false) => Phase::Grasp,
            (false, true) => Phase::Release,
            (false, false) if self.mem.lifted => Phase::Release,
            (false, false) if at_cup && tcp[2] < c.height_m + 0.02 => Phase::Grasp,
            (false, false) => Phase::Approach,
        };
        self.stage(phase)
    }

    fn latch(&mut self, s: &WorldState, scene: &SceneConfig) -> Progress {
        let l = &scene.latch;
        if s.unsafe_contact {
            return Progress::Done(Outcome::LatchUnsafeForce);
        }
        let gripped = both(s.pads_on_latch);
        let was_gripped = self.mem.grasped_ever;
        self.mem.grasped_ever |= gripped;
        self.mem.max_angle_rad = self.mem.max_angle_rad.max(s.latch_angle_rad);
        let closed_on_handle = s.gripper_m < 2.0 * l.handle_radius_m + 0.003;
        if was_gripped && !s.pads_on_latch.iter().any(|t| *t) && closed_on_handle && !s.latch_locked
        {
            return Progress::Done(Outcome::LatchSlip);
        }
        if self.mem.grasped_ever && self.settled(s, s.robot_on[2], 0.0, scene) {
            return Progress::Done(self.classify_latch(s, scene));
        }
        let edge_zone = scene.criteria.rebound_fraction * l.lock_angle_rad;
        let phase = match (gripped || s.robot_on[2], s.latch_locked) {
            (_, true) if !s.robot_on[2] => Phase::Release,
            (true, _) if s.latch_angle_rad >= edge_zone => Phase::Lock,
            (true, _) if s.latch_angle_rad > 0.05 => Phase::Flip,
            (true, _) => Phase::Grip,
            (false, _) if self.mem.grasped_ever => Phase::Release,
            (false, _) => Phase::Approach,
        };
        self.stage(phase)
    }

    /// The insertion was blocked at the rim: the held cup stopped on the rim while the gripper went on
    /// down, so the cup slid up in the grasp.
    fn track_rim_block(&mut self, s: &WorldState, scene: &SceneConfig, grasped: bool, d: f64) {
        let c = &scene.cup;
        let offset = s.tcp_position_m[2] - s.cup.position_m[2];
        if !grasped || !self.mem.lifted {
            return;
        }
        let held = *self.mem.hold_offset_m.get_or_insert(offset);
        let raised = s.cup.position_m[2] - c.height_m / 2.0;
        let near = d < c.radius_m
            + c.holder_clearance_m
            + c.holder_wall_m
            + c.holder_chamfer_m
            + NEAR_HOLDER_MARGIN_M;
        if near && raised > c.holder_depth_m - RIM_BAND_M && held - offset > RIM_SLIDE_M {
            self.mem.blocked_at_rim = true;
        }
    }

    fn classify_cup(&self, s: &WorldState, scene: &SceneConfig, d: f64) -> Outcome {
        match classify_cup(s, scene, d) {
            Outcome::Success => Outcome::Success,
            _ if self.mem.blocked_at_rim => Outcome::CupRimHangUp,
            other => other,
        }
    }

    fn classify_egg(&self, s: &WorldState, scene: &SceneConfig) -> Outcome {
        let e = &scene.egg;
        let lift = s.egg.position_m[2] - egg_seated_center_z(e);
        let d = dist_xy(&s.egg.position_m, &e.holder_xy_m);
        if d < e.seat_radius_m / 2.0 && lift.abs() < EGG_SEAT_TOLERANCE_M {
            Outcome::Success
        } else if self.mem.lifted {
            Outcome::EggRollingOut
        } else {
            Outcome::EggSlip
        }
    }

    /// The outcome when time runs out: the physical state then decides; `Timeout` only while the robot
    /// still holds or touches the object.
    pub fn final_outcome(&self, s: &WorldState, scene: &SceneConfig) -> Outcome {
        match self.subtask {
            Subtask::Cup if !s.robot_on[0] => {
                let d = dist_xy(&s.cup.position_m, &scene.cup.holder_xy_m);
                self.classify_cup(s, scene, d)
            }
            Subtask::Latch if !s.robot_on[2] => self.classify_latch(s, scene),
            Subtask::Egg if !s.robot_on[1] => self.classify_egg(s, scene),
            _ => Outcome::Timeout,
        }
    }

    fn classify_latch(&self, s: &WorldState, scene: &SceneConfig) -> Outcome {
        let l = &scene.latch;
        let max = self.mem.max_angle_rad;
        if s.latch_locked {
            Outcome::Success
        } else if max >= 0.9 * l.lock_angle_rad {
            Outcome::LatchMissedLockingEdge
        } else if max >= scene.criteria.rebound_fraction * l.lock_angle_rad
            && s.latch_angle_rad < 0.5 * max
        {
            Outcome::LatchRebound
        } else if self.mem.grasped_ever {
            Outcome::LatchIncompleteLock
        } else {
            Outcome::LatchMissed
        }
    }

    fn egg(&mut self, s: &WorldState, scene: &SceneConfig) -> Progress {
        let e = &scene.egg;
        let grasped = both(s.pads_on_egg);
        if s.egg_broken {
            let held = s.pads_on_egg.iter().any(|t| *t);
            return Progress::Done(if held {
                Outcome::EggExcessGrip
            } else {
                Outcome::EggDamage
            });
        }
        if s.unsafe_contact {
            return Progress::Done(Outcome::EggUnsafeContact);
        }
        if grasped && s.egg_holder_force_n > scene.criteria.holder_collision_force_n {
            return Progress::Done(Outcome::EggHolderCollision);
        }
        let seat_z = egg_seated_center_z(e);
        let lift = s.egg.position_m[2] - seat_z;
        let d = dist_xy(&s.egg.position_m, &e.holder_xy_m);
        let near_holder = d < e.seat_radius_m + e.radius_m && lift < 0.03;
        let was_grasped = self.mem.grasped_ever;
        let closed = s.gripper_m < 2.0 * e.radius_m - EGG_SLIP_MARGIN_M;
        self.track_release(
            s.t_s,
            grasped,
            s.robot_on[1],
            s.supported[1] || near_holder,
            lift,
        );
        if self.mem.dropped || s.egg.position_m[2] < -OFF_TABLE_M {
            // Let go while closed means it slipped out; an opened gripper dropped it.
            return Progress::Done(if closed {
                Outcome::EggSlip
            } else {
                Outcome::EggDrop
            });
        }
        if was_grasped && self.settled(s, s.robot_on[1], s.egg.speed_m_s, scene) {
            return Progress::Done(self.classify_egg(s, scene));
        }
        // A ball left rolling away from the holder after release never settles: it rolled out.
        if self.mem.lifted && !s.robot_on[1] && d > e.seat_radius_m + e.radius_m + ROLL_OUT_MARGIN_M
        {
            return Progress::Done(Outcome::EggRollingOut);
        }
        let tcp = &s.tcp_position_m;
        let at_egg = dist_xy(tcp, &[s.egg.position_m[0], s.egg.position_m[1]]) < e.radius_m;
        let phase = match (grasped, near_holder) {
            (true, true) if self.mem.lifted => Phase::Place,
            (true, _) if lift > 0.005 => Phase::Transport,
            (true, _) => Phase::Grasp,
            (false, _) if self.mem.lifted => Phase::Release,
            (false, _) if at_egg && (tcp[2] - s.egg.position_m[2]).abs() < 0.02 => Phase::Grasp,
            (false, _) => Phase::Approach,
        };
        self.stage(phase)
    }
}

fn classify_cup(s: &WorldState, scene: &SceneConfig, d: f64) -> Outcome {
    let c = &scene.cup;
    let cr = &scene.criteria;
    let inner = c.radius_m + c.holder_clearance_m;
    let near = d < inner + c.holder_wall_m + c.holder_chamfer_m + NEAR_HOLDER_MARGIN_M;
    // Height of the cup's centre above its seated height (tilt-independent, unlike its "bottom").
    let raised = s.cup.position_m[2] - c.height_m / 2.0;
    if near && raised > c.holder_depth_m - RIM_BAND_M {
        Outcome::CupRimHangUp
    } else if d < inner && raised < cr.seat_tolerance_m && s.cup.tilt_rad < cr.large_tilt_rad {
        Outcome::Success
    } else if near && s.cup.tilt_rad < cr.large_tilt_rad {
        Outcome::CupPartialInsertion
    } else if s.cup.tilt_rad > cr.large_tilt_rad {
        Outcome::CupLargeTilt
    } else {
        Outcome::CupHolderMiss
    }
}

/// Tracks a whole task: subtasks in order, each must succeed before the next starts.
#[derive(Debug, Clone)]
pub struct TaskMonitor {
    task: Task,
    index: usize,
    current: SubtaskMonitor,
}

impl TaskMonitor {
    /// A fresh monitor for `task`.
    pub fn new(task: Task) -> Self {
        TaskMonitor {
            task,
            index: 0,
            current: SubtaskMonitor::new(task.subtasks()[0]),
        }
    }

    /// The subtask now being tracked.
    pub fn subtask(&self) -> Subtask {
        self.task.subtasks()[self.index]
    }

    /// The outcome when the time limit is reached (decided by the physical state of the current subtask).
    pub fn final_outcome(&self, s: &WorldState, scene: &SceneConfig) -> Outcome {
        self.current.final_outcome(s, scene)
    }

    /// Updates with this step's state; `Done(Success)` only when the last subtask succeeds.
    pub fn update(&mut self, s: &WorldState, scene: &SceneConfig) -> Progress {
        match self.current.update(s, scene) {
            Progress::Done(Outcome::Success) if self.index + 1 < self.task.subtasks().len() => {
                self.index += 1;
                self.current = SubtaskMonitor::new(self.subtask());
                self.current.update(s, scene)
            }
            p => p,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stage_labels_parse_back() {
        for subtask in [Subtask::Cup, Subtask::Latch, Subtask::Egg] {
            for phase in Phase::ALL {
                let s = Stage { subtask, phase };
                assert_eq!(Stage::parse(&s.to_string()), Some(s));
            }
        }
        assert_eq!(Stage::parse("success"), None);
        assert_eq!(Stage::parse("cup/fly"), None);
    }

    #[test]
    fn contact_windows_cover_the_papers_refined_stages_only() {
        let stage = |subtask, phase| Stage { subtask, phase };
        assert_eq!(
            stage(Subtask::Cup, Phase::Insert).contact_window(),
            Some(ContactWindow::CupInsert)
        );
        assert_eq!(
            stage(Subtask::Latch, Phase::Lock).contact_window(),
            Some(ContactWindow::Latch)
        );
        assert_eq!(
            stage(Subtask::Latch, Phase::Flip).contact_window(),
            Some(ContactWindow::Latch)
        );
        assert_eq!(
            stage(Subtask::Egg, Phase::Place).contact_window(),
            Some(ContactWindow::EggPlace)
        );
        for (s, p) in [
            (Subtask::Cup, Phase::Transport),
            (Subtask::Latch, Phase::Approach),
            (Subtask::Latch, Phase::Release),
            (Subtask::Egg, Phase::Transport),
        ] {
            assert_eq!(stage(s, p).contact_window(), None, "{s:?}/{p:?} is base");
        }
    }
}
