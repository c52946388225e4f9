//! The simulated human operator of online collection (paper §3.2, docs/design.md §6.4). It watches the
//! privileged state, takes over near failure or unsafe contact after a reaction delay, drives the
//! expert's correction from the current pose (no jump; an object already in hand is carried on
//! from where it is, not re-grasped), and hands back.
//!
//! The operator only ever acts during online collection; evaluation episodes run without one. Its
//! correction is the privileged expert, planned from the true state and the true (shifted) scene,
//! for the subtask in progress. Skill noise perturbs each translation step. It hands back when that
//! plan has run out (the subtask was redone), or after `max_takeover_s`.
//!
//! Triggers ("near failure"), each judged from physical state:
//! - **Unsafe contact**: the peak robot–fixture contact force passes a fraction of the unsafe level.
//! - **Egg overload**: the egg's peak contact force passes a fraction of its break force.
//! - **Latch slip**: the pads held the latch handle and lost it before the latch locked, with the
//!   latch part-way turned.
//! - **Cup tilt**: the held cup tilts past a fraction of the large-tilt criterion.
//! - **Cup off the holder**: the held cup is about to reach the holder's rim with its axis further
//!   from the (true) holder centre than the radial clearance, so it would land on the rim.
//! - **Egg off the nest**: the held egg is about to reach its holder's seat off its (true) centre
//!   by more than a set distance, so it would be pushed into the seat while still held.
//! - **Egg sagging**: the held egg has slid down in the grasp since it was first held (too little
//!   grip for its size), before it slips out.
//!
//! The three "about to" triggers watch the object within a height band above where it lands, as an
//! operator watching the gap closes would; they never fire on a well-aligned object.

use crate::expert::{Expert, ExpertConfig};
use crate::scene::SceneConfig;
use crate::task::{Subtask, Task};
use crate::world::WorldState;
use crate::world::fixtures::egg_seated_center_z;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use torl_hw::types::{Action, Pose};

/// The operator's settings, with documented defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OperatorConfig {
    /// Time from a trigger to the take-over, s. Default 0.3 (a human's reaction).
    pub reaction_delay_s: f64,
    /// Longest take-over, s. Default 6.
    pub max_takeover_s: f64,
    /// Half-width of the uniform noise added to each translation step, m. Default 0.0005.
    pub skill_noise_m: f64,
    /// Fraction of the unsafe-contact force that triggers a take-over. Default 0.6.
    pub unsafe_force_fraction: f64,
    /// Fraction of the egg's break force that triggers a take-over. Default 0.7.
    pub egg_force_fraction: f64,
    /// Fraction of the large-tilt criterion a held cup may reach. Default 0.6.
    pub cup_tilt_fraction: f64,
    /// Latch angle past which a lost grip counts as a slip, rad. Default 0.05.
    pub latch_slip_min_angle_rad: f64,
    /// Height band above the rim (cup bottom) or the seat (egg centre) in which a misaligned held
    /// object triggers a take-over, m. Default 0.015.
    pub landing_band_m: f64,
    /// Distance of the held egg from its holder's centre that triggers in the band, m. Default
    /// 0.0015.
    pub egg_nest_offset_m: f64,
    /// Slide of the held egg down the grasp since it was first held that triggers, m. Default
    /// 0.003.
    pub egg_sag_m: f64,
}

impl Default for OperatorConfig {
    fn default() -> Self {
        OperatorConfig {
            reaction_delay_s: 0.3,
            max_takeover_s: 6.0,
            skill_noise_m: 0.0005,
            unsafe_force_fraction: 0.6,
            egg_force_fraction: 0.7,
            cup_tilt_fraction: 0.6,
            latch_slip_min_angle_rad: 0.05,
            landing_band_m: 0.015,
            egg_nest_offset_m: 0.0015,
            egg_sag_m: 0.003,
        }
    }
}

/// Why the operator stepped in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Trigger {
    /// Robot–fixture contact force near the unsafe level.
    UnsafeContact,
    /// Egg contact force near its break force.
    EggOverload,
    /// The latch handle slipped out of the grip before the lock.
    LatchSlip,
    /// The held cup is tilting over.
    CupTilt,
    /// The held cup is about to land on the holder's rim.
    CupOffHolder,
    /// The held egg is about to be pushed into its holder off centre.
    EggOffNest,
    /// The held egg is sliding down in the grasp.
    EggSagging,
}

/// What the operator is doing.
#[derive(Debug, Clone)]
enum Mode {
    Watching,
    Reacting {
        trigger: Trigger,
        since_s: f64,
    },
    Driving {
        since_s: f64,
        expert: Box<Expert>,
        queue: VecDeque<Action>,
    },
}

/// One take-over, for diagnostics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intervention {
    /// What triggered it.
    pub trigger: Trigger,
    /// When it was triggered, s.
    pub triggered_s: f64,
    /// When the operator took over, s.
    pub started_s: f64,
    /// When it handed back, s (None while still driving).
    pub ended_s: Option<f64>,
}

/// The simulated operator; see the module docs.
#[derive(Debug, Clone)]
pub struct SimOperator {
    config: OperatorConfig,
    expert: ExpertConfig,
    rng: ChaCha8Rng,
    mode: Mode,
    memory: Memory,
    interventions: Vec<Intervention>,
}

/// What the operator remembers between steps, for the triggers.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Memory {
    /// Both pads held the latch handle at some step since the last hand-back.
    pub had_latch_grip: bool,
    /// Peak robot–fixture force already dealt with (the world's peak is sticky), N.
    pub unsafe_handled_n: f64,
    /// Peak egg force already dealt with, N.
    pub egg_handled_n: f64,
    /// TCP height above the egg centre when both pads first held it since the last hand-back, m.
    pub egg_hold_offset_m: Option<f64>,
}

/// The trigger, if any, for the state `s` (pure). Peak forces trigger only when they rise past
/// both their fraction of the criterion and what an earlier take-over already handled.
pub fn trigger(
    s: &WorldState,
    scene: &SceneConfig,
    config: &OperatorConfig,
    memory: &Memory,
) -> Option<Trigger> {
    let unsafe_level = config.unsafe_force_fraction * scene.criteria.unsafe_contact_force_n;
    if s.unsafe_peak_force_n > unsafe_level.max(memory.unsafe_handled_n) {
        return Some(Trigger::UnsafeContact);
    }
    let egg_level = config.egg_force_fraction * scene.egg.break_force_n;
    if !s.egg_broken && s.egg_peak_force_n > egg_level.max(memory.egg_handled_n) {
        return Some(Trigger::EggOverload);
    }
    let latch_free = !s.pads_on_latch.iter().any(|p| *p);
    if memory.had_latch_grip
        && latch_free
        && !s.latch_locked
        && s.latch_angle_rad > config.latch_slip_min_angle_rad
    {
        return Some(Trigger::LatchSlip);
    }
    let cup_held = s.pads_on_cup.iter().all(|p| *p);
    if cup_held && s.cup.tilt_rad > config.cup_tilt_fraction * scene.criteria.large_tilt_rad {
        return Some(Trigger::CupTilt);
    }
    let c = &scene.cup;
    let above_rim = s.cup.position_m[2] - 0.5 * c.height_m - c.holder_depth_m;
    let off_holder = dist_xy(&s.cup.position_m, &c.holder_xy_m);
    let over_holder = c.radius_m + c.holder_clearance_m + c.holder_wall_m + c.holder_chamfer_m;
    if cup_held
        && (0.0..config.landing_band_m).contains(&above_rim)
        && (c.holder_clearance_m..over_holder).contains(&off_holder)
    {
        return Some(Trigger::CupOffHolder);
    }
    let e = &scene.egg;
    let egg_held = s.pads_on_egg.iter().all(|p| *p);
    let above_seat = s.egg.position_m[2] - egg_seated_center_z(e);
    let off_nest = dist_xy(&s.egg.position_m, &e.holder_xy_m);
    if egg_held
        && (0.0..config.landing_band_m).contains(&above_seat)
        && (config.egg_nest_offset_m..e.seat_radius_m + e.radius_m).contains(&off_nest)
    {
        return Some(Trigger::EggOffNest);
    }
    if let Some(held) = memory.egg_hold_offset_m
        && egg_held
        && s.tcp_position_m[2] - s.egg.position_m[2] > held + config.egg_sag_m
    {
        return Some(Trigger::EggSagging);
    }
    None
}

fn dist_xy(p: &[f64; 3], c: &[f64; 2]) -> f64 {
    (p[0] - c[0]).hypot(p[1] - c[1])
}

fn subtask_task(subtask: Subtask) -> Task {
    match subtask {
        Subtask::Cup => Task::Cup,
        Subtask::Latch => Task::Latch,
        Subtask::Egg => Task::Egg,
    }
}

impl SimOperator {
    /// An operator whose skill noise draws from `rng` (derive it from the run seed).
    pub fn new(config: OperatorConfig, expert: ExpertConfig, rng: ChaCha8Rng) -> Self {
        SimOperator {
            config,
            expert,
            rng,
            mode: Mode::Watching,
            memory: Memory::default(),
            interventions: Vec::new(),
        }
    }

    /// The take-overs so far.
    pub fn interventions(&self) -> &[Intervention] {
        &self.interventions
    }

    /// True while the operator drives.
    pub fn driving(&self) -> bool {
        matches!(self.mode, Mode::Driving { .. })
    }

    /// True from a trigger until the hand-back: the operator is dealing with the situation.
    pub fn engaged(&self) -> bool {
        !matches!(self.mode, Mode::Watching)
    }

    /// One control step: watches `s` (the true state, with `tcp` the world-frame TCP pose) during
    /// `subtask` of the true `scene`, and returns the operator's action while it drives.
    pub fn step(
        &mut self,
        s: &WorldState,
        subtask: Subtask,
        tcp: &Pose,
        scene: &SceneConfig,
    ) -> Option<Action> {
        if s.pads_on_latch.iter().all(|p| *p) {
            self.memory.had_latch_grip = true;
        }
        if s.pads_on_egg.iter().all(|p| *p) && self.memory.egg_hold_offset_m.is_none() {
            self.memory.egg_hold_offset_m = Some(s.tcp_position_m[2] - s.egg.position_m[2]);
        }
        match &mut self.mode {
            Mode::Watching => {
                if let Some(t) = trigger(s, scene, &self.config, &self.memory) {
                    self.mode = Mode::Reacting {
                        trigger: t,
                        since_s: s.t_s,
                    };
                }
                None
            }
            Mode::Reacting { trigger, since_s } => {
                if s.t_s - *since_s < self.config.reaction_delay_s {
                    return None;
                }
                self.interventions.push(Intervention {
                    trigger: *trigger,
                    triggered_s: *since_s,
                    started_s: s.t_s,
                    ended_s: None,
                });
                let mut expert = Expert::new(
                    self.expert.clone(),
                    scene,
                    subtask_task(subtask),
                    tcp,
                    s.gripper_m,
                );
                expert.resume_holding(s);
                self.mode = Mode::Driving {
                    since_s: s.t_s,
                    expert: Box::new(expert),
                    queue: VecDeque::new(),
                };
                self.drive(s)
            }
            Mode::Driving { .. } => self.drive(s),
        }
    }

    fn drive(&mut self, s: &WorldState) -> Option<Action> {
        let Mode::Driving {
            since_s,
            expert,
            queue,
        } = &mut self.mode
        else {
            return None;
        };
        if queue.is_empty() && !expert.finished() {
            queue.extend(expert.chunk(s));
        }
        let timed_out = s.t_s - *since_s >= self.config.max_takeover_s;
        match queue.pop_front() {
            Some(mut a) if !timed_out => {
                let n = self.config.skill_noise_m;
                if n > 0.0 {
                    for d in &mut a.delta_position_m {
                        *d += self.rng.random_range(-n..=n);
                    }
                }
                Some(a)
            }
            _ => {
                if let Some(last) = self.interventions.last_mut() {
                    last.ended_s = Some(s.t_s);
                }
                self.mode = Mode::Watching;
                self.memory = Memory {
                    had_latch_grip: false,
                    unsafe_handled_n: s.unsafe_peak_force_n,
                    egg_handled_n: s.egg_peak_force_n,
                    egg_hold_offset_m: None,
                };
                None
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::robot::SimRobot;
    use crate::world::StartPoses;
    use torl_hw::robot::Robot;

    fn state() -> (SceneConfig, WorldState) {
        let scene = SceneConfig::load_default().unwrap();
        let mut robot = SimRobot::new(&scene, StartPoses::nominal(&scene)).unwrap();
        robot.configure().unwrap();
        let s = robot.world().state();
        (scene, s)
    }

    #[test]
    fn triggers_come_from_physical_state() {
        let (scene, s) = state();
        let c = OperatorConfig::default();
        let fresh = Memory::default();
        let gripped = Memory {
            had_latch_grip: true,
            ..Memory::default()
        };
        assert_eq!(trigger(&s, &scene, &c, &fresh), None, "a quiet start");
        let mut unsafe_s = s.clone();
        unsafe_s.unsafe_peak_force_n = 0.7 * scene.criteria.unsafe_contact_force_n;
        assert_eq!(
            trigger(&unsafe_s, &scene, &c, &fresh),
            Some(Trigger::UnsafeContact)
        );
        let handled = Memory {
            unsafe_handled_n: unsafe_s.unsafe_peak_force_n,
            ..Memory::default()
        };
        assert_eq!(
            trigger(&unsafe_s, &scene, &c, &handled),
            None,
            "already handled"
        );
        let mut egg = s.clone();
        egg.egg_peak_force_n = 0.8 * scene.egg.break_force_n;
        assert_eq!(
            trigger(&egg, &scene, &c, &fresh),
            Some(Trigger::EggOverload)
        );
        egg.egg_broken = true;
        assert_eq!(
            trigger(&egg, &scene, &c, &fresh),
            None,
            "too late to help a broken egg"
        );
        let mut slip = s.clone();
        slip.latch_angle_rad = 0.3;
        assert_eq!(
            trigger(&slip, &scene, &c, &gripped),
            Some(Trigger::LatchSlip)
        );
        assert_eq!(trigger(&slip, &scene, &c, &fresh), None, "never gripped");
        slip.latch_locked = true;
        assert_eq!(
            trigger(&slip, &scene, &c, &gripped),
            None,
            "released after the lock"
        );
        let mut tilt = s.clone();
        tilt.pads_on_cup = [true, true];
        tilt.cup.tilt_rad = 0.7 * scene.criteria.large_tilt_rad;
        assert_eq!(trigger(&tilt, &scene, &c, &fresh), Some(Trigger::CupTilt));
    }

    #[test]
    fn a_held_object_landing_off_its_holder_triggers_and_an_aligned_one_does_not() {
        let (scene, s) = state();
        let c = OperatorConfig::default();
        let fresh = Memory::default();
        let cup = &scene.cup;
        let mut held = s.clone();
        held.pads_on_cup = [true, true];
        // The cup's bottom 5 mm above the rim.
        held.cup.position_m[2] = cup.holder_depth_m + 0.5 * cup.height_m + 0.005;
        let [hx, hy] = cup.holder_xy_m;
        held.cup.position_m[0] = hx;
        held.cup.position_m[1] = hy + 0.001;
        assert_eq!(
            trigger(&held, &scene, &c, &fresh),
            None,
            "within the clearance"
        );
        held.cup.position_m[1] = hy + 0.005;
        assert_eq!(
            trigger(&held, &scene, &c, &fresh),
            Some(Trigger::CupOffHolder)
        );
        held.cup.position_m[2] += 0.02;
        assert_eq!(
            trigger(&held, &scene, &c, &fresh),
            None,
            "still high above the rim"
        );
        let egg = &scene.egg;
        let mut e = s.clone();
        e.pads_on_egg = [true, true];
        e.egg.position_m = [
            egg.holder_xy_m[0] + 0.0005,
            egg.holder_xy_m[1],
            egg_seated_center_z(egg) + 0.005,
        ];
        assert_eq!(
            trigger(&e, &scene, &c, &fresh),
            None,
            "over the seat's centre"
        );
        e.egg.position_m[0] = egg.holder_xy_m[0] + 0.003;
        assert_eq!(trigger(&e, &scene, &c, &fresh), Some(Trigger::EggOffNest));
    }

    #[test]
    fn an_egg_sliding_down_the_grasp_triggers() {
        let (scene, mut s) = state();
        let c = OperatorConfig::default();
        s.pads_on_egg = [true, true];
        s.egg.position_m = [0.2, 0.2, 0.1];
        s.tcp_position_m = [0.2, 0.2, 0.1];
        let held = Memory {
            egg_hold_offset_m: Some(0.0),
            ..Memory::default()
        };
        s.egg.position_m[2] -= 0.002;
        assert_eq!(trigger(&s, &scene, &c, &held), None, "2 mm of give");
        s.egg.position_m[2] -= 0.002;
        assert_eq!(trigger(&s, &scene, &c, &held), Some(Trigger::EggSagging));
        assert_eq!(
            trigger(&s, &scene, &c, &Memory::default()),
            None,
            "never held"
        );
    }

    #[test]
    fn takes_over_after_the_reaction_delay_and_starts_where_the_arm_is() {
        use rand::SeedableRng;
        let (scene, mut s) = state();
        let mut op = SimOperator::new(
            OperatorConfig::default(),
            ExpertConfig::default(),
            ChaCha8Rng::seed_from_u64(3),
        );
        let tcp = Pose {
            position_m: s.tcp_position_m,
            quaternion_xyzw: crate::expert::down_orientation(0.0).coords.into(),
        };
        s.unsafe_peak_force_n = scene.criteria.unsafe_contact_force_n;
        let dt = 0.05;
        let mut first = None;
        for i in 0..20 {
            s.t_s = i as f64 * dt;
            if let Some(a) = op.step(&s, Subtask::Cup, &tcp, &scene) {
                first.get_or_insert((s.t_s, a));
            }
        }
        let (t, a) = first.expect("the operator never took over");
        assert!((t - 0.3).abs() < 1e-9, "took over at {t} s");
        let step = nalgebra::Vector3::from(a.delta_position_m).norm();
        assert!(step < 0.02, "first human step jumps {step} m");
        assert!(op.driving());
        assert_eq!(op.interventions()[0].trigger, Trigger::UnsafeContact);
    }
}
