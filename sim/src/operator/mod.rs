//! The simulated human operator of online collection (paper §3.2, docs/design.md §6.4). It
//! watches the privileged state after every step, takes over near failure or unsafe contact after
//! a reaction delay, drives the expert's correction from the current pose (no jump; an object
//! already in hand is carried on from where it is, not re-grasped), and hands back.
//!
//! The operator acts during online collection only; in evaluation it can ride along as a *shadow*
//! that marks where it would have taken over and never acts (`SimOperator::shadow`). Its
//! correction is the privileged expert, planned from the true state and the true (shifted) scene,
//! for the subtask in progress. Skill noise perturbs each translation step.
//!
//! # Profiles (`OperatorProfile`, `--operator`)
//! How people rescue a robot differs, and that difference is what the intervention-censored critic
//! is sensitive to (docs/design.md §6.4.1):
//! - **`restart`**: redoes the subtask in progress from where the arm is (for the latch: hover,
//!   descend, close, flip, open, retreat) and hands back when that plan has run out, or after
//!   `max_takeover_s`. A cautious operator who takes the whole subtask over.
//! - **`nudge`**: also watches a held latch that stops turning short of the lock (`LatchStall`)
//!   and finishes the failing motion from the current state: flips on past the keeper with the
//!   grip held and hands back at the lock, within `brief_takeover_s` (one or two chunks). A
//!   handle it lost it re-grasps where the handle is, flips on and hands back at the lock. An
//!   operator poised on the leader arm, with a shorter reaction.
//! - **`predictive`**: also watches the pads' normal forces against what the latch grip should
//!   read (`GripFading`); when one stays under `fade_fraction` of that for `fade_s`, it takes over
//!   briefly to slide the fingers back onto the handle and squeeze, and hands back as soon as the
//!   grip reads right again, so one episode can have several policy→human→policy boundaries. A
//!   lost handle it re-grasps like `nudge`. An operator reading the force display.
//!
//! Every correction a profile has no short form for (cup, egg, unsafe force) is the subtask's
//! plan, as in `restart`.
//!
//! Triggers ("near failure"), each judged from physical state (`trigger`):
//! - **Unsafe contact**: the peak robot–fixture contact force passes a fraction of the unsafe level.
//! - **Egg overload**: the egg's peak contact force passes a fraction of its break force.
//! - **Latch slip**: the pads held the latch handle and lost it before the latch locked, with the
//!   latch part-way turned. The operator sees the state before the episode's end is judged, so a
//!   slip out of the closed gripper is rescuable.
//! - **Cup tilt**: the held cup tilts past a fraction of the large-tilt criterion.
//! - **Cup off the holder**: the held cup is about to reach the holder's rim with its axis further
//!   from the (true) holder centre than the radial clearance, so it would land on the rim.
//! - **Egg off the nest**: the held egg is about to reach its holder's seat off its (true) centre
//!   by more than a set distance, so it would be pushed into the seat while still held.
//! - **Egg sagging**: the held egg has slid down in the grasp since it was first held (too little
//!   grip for its size), before it slips out.
//! - **Latch stall** (`nudge`) and **grip fading** (`predictive`), above.
//!
//! The three "about to" triggers watch the object within a height band above where it lands, as an
//! operator watching the gap closes would; they never fire on a well-aligned object.

mod trigger;

pub use trigger::{Memory, Trigger, trigger};

use crate::expert::{Expert, ExpertConfig, LatchCorrection};
use crate::scene::SceneConfig;
use crate::task::{Subtask, Task};
use crate::world::WorldState;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use torl_hw::types::{Action, Pose, WRENCH_DIM};

/// How the operator rescues (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OperatorProfile {
    /// Redoes the subtask in progress.
    #[default]
    Restart,
    /// Finishes the failing motion and hands back at the lock.
    Nudge,
    /// Re-makes a fading grip and hands back once it is made.
    Predictive,
}

impl OperatorProfile {
    /// Every profile, in the order `--help` lists them.
    pub const ALL: [OperatorProfile; 3] = [
        OperatorProfile::Restart,
        OperatorProfile::Nudge,
        OperatorProfile::Predictive,
    ];

    /// Its name in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            OperatorProfile::Restart => "restart",
            OperatorProfile::Nudge => "nudge",
            OperatorProfile::Predictive => "predictive",
        }
    }
}

/// The operator's settings, with documented defaults (those of the `restart` profile;
/// [`OperatorConfig::for_profile`] gives each profile's).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OperatorConfig {
    /// How the operator rescues. Default `restart`.
    pub profile: OperatorProfile,
    /// Time from a trigger to the take-over, s. Default 0.3 (a human's reaction); `nudge` 0.15,
    /// `predictive` 0.2.
    pub reaction_delay_s: f64,
    /// Longest take-over that redoes a subtask or re-grasps, s. Default 6.
    pub max_takeover_s: f64,
    /// Longest brief take-over (a `nudge` push past the keeper, a `predictive` regrip), s.
    /// Default 1 (two chunks).
    pub brief_takeover_s: f64,
    /// Half-width of the uniform noise added to each translation step, m. Default 0.0005;
    /// `nudge` 0.0003.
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
    /// 0.0015. A value at or past the seat's reach (seat radius + egg radius) never fires.
    pub egg_nest_offset_m: f64,
    /// Fraction of the holder-collision force at which a held egg pressing on its holder triggers
    /// (`EggPressing`: the egg lowered onto the seat off centre pushes against it), 1; 0 turns the
    /// trigger off. Default 0 (off; scenario W5 sets 0.6, the fixture-force fraction of
    /// `unsafe_force_fraction`).
    pub egg_press_fraction: f64,
    /// Slide of the held egg down the grasp since it was first held that triggers, m. Default
    /// 0.003.
    pub egg_sag_m: f64,
    /// `nudge`: how long a held, unlocked latch may stay within `stall_advance_rad` of one angle
    /// before it counts as stalled, s. Default 0.1 (two control steps; a flip turns 0.03 rad a
    /// step).
    pub stall_s: f64,
    /// `nudge`: the turn below which the latch counts as not turning, rad. Default 0.005.
    pub stall_advance_rad: f64,
    /// `predictive`: the fraction of a pad's predicted normal force under which the grip counts as
    /// fading, 1. Default 0.5.
    pub fade_fraction: f64,
    /// `predictive`: how long the grip must read as fading before it triggers, s. Default 0.2.
    pub fade_s: f64,
    /// `predictive`: the squeeze past the handle diameter the operator expects the gripper to hold,
    /// from which the pads' predicted normal forces follow (the nominal wrench model with its
    /// default settings), m. Default 0.006 (the expert's latch squeeze).
    pub expected_squeeze_m: f64,
}

impl Default for OperatorConfig {
    fn default() -> Self {
        OperatorConfig {
            profile: OperatorProfile::Restart,
            reaction_delay_s: 0.3,
            max_takeover_s: 6.0,
            brief_takeover_s: 1.0,
            skill_noise_m: 0.0005,
            unsafe_force_fraction: 0.6,
            egg_force_fraction: 0.7,
            cup_tilt_fraction: 0.6,
            latch_slip_min_angle_rad: 0.05,
            landing_band_m: 0.015,
            egg_nest_offset_m: 0.0015,
            egg_press_fraction: 0.0,
            egg_sag_m: 0.003,
            stall_s: 0.1,
            stall_advance_rad: 0.005,
            fade_fraction: 0.5,
            fade_s: 0.2,
            expected_squeeze_m: 0.006,
        }
    }
}

impl OperatorConfig {
    /// The settings of `profile`: its reaction delay and skill noise, every trigger threshold and
    /// take-over length at its default.
    pub fn for_profile(profile: OperatorProfile) -> Self {
        let base = OperatorConfig::default();
        match profile {
            OperatorProfile::Restart => base,
            OperatorProfile::Nudge => OperatorConfig {
                profile,
                reaction_delay_s: 0.15,
                skill_noise_m: 0.0003,
                ..base
            },
            OperatorProfile::Predictive => OperatorConfig {
                profile,
                reaction_delay_s: 0.2,
                ..base
            },
        }
    }
}

/// When a take-over ends, besides its plan running out and `max_takeover_s`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum HandBack {
    /// When the plan has run out.
    PlanDone,
    /// As soon as the latch is locked.
    Locked,
    /// As soon as both pads hold the handle again and read the grip.
    GripMade,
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
        hand_back: HandBack,
        limit_s: f64,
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
    shadow: bool,
}

/// What the operator sees after a step: the true state and scene, the subtask in progress, the
/// world-frame TCP pose and the pads' sensed wrench (None: no pads).
#[derive(Debug, Clone, Copy)]
pub struct Seen<'a> {
    /// The true physical state.
    pub state: &'a WorldState,
    /// The subtask in progress.
    pub subtask: Subtask,
    /// The TCP pose, world frame.
    pub tcp: &'a Pose,
    /// The true (shifted) scene.
    pub scene: &'a SceneConfig,
    /// The sensed fingertip wrench.
    pub sensed: Option<&'a [f64; WRENCH_DIM]>,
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
            shadow: false,
        }
    }

    /// A shadow of the operator `config` describes, for evaluation: it watches and marks, in
    /// [`SimOperator::interventions`], the first moment it would have taken over (its trigger
    /// plus its reaction delay, marked when the trigger fires: the episode may end on the failure
    /// first), and never acts or holds the episode's end.
    pub fn shadow(config: OperatorConfig, expert: ExpertConfig) -> Self {
        use rand::SeedableRng;
        SimOperator {
            shadow: true,
            ..SimOperator::new(config, expert, ChaCha8Rng::seed_from_u64(0))
        }
    }

    /// True for a shadow ([`SimOperator::shadow`]).
    pub fn is_shadow(&self) -> bool {
        self.shadow
    }

    /// The settings.
    pub fn config(&self) -> &OperatorConfig {
        &self.config
    }

    /// The take-overs so far (a shadow's: the one it would have made).
    pub fn interventions(&self) -> &[Intervention] {
        &self.interventions
    }

    /// True while the operator drives.
    pub fn driving(&self) -> bool {
        matches!(self.mode, Mode::Driving { .. })
    }

    /// True from a trigger until the hand-back: the operator is dealing with the situation (never
    /// for a shadow).
    pub fn engaged(&self) -> bool {
        !self.shadow && !matches!(self.mode, Mode::Watching)
    }

    /// Watches the state after a step: what it remembers, and whether a trigger fires. Call before
    /// the episode's end is judged on that state, so a failure the operator can still undo waits.
    pub fn watch(&mut self, seen: &Seen<'_>) {
        let s = seen.state;
        self.memory
            .observe(s, seen.sensed, seen.scene, &self.config);
        // A shadow marks only the first take-over it would make.
        let marked = self.shadow && !self.interventions.is_empty();
        if !marked
            && matches!(self.mode, Mode::Watching)
            && let Some(t) = trigger(s, seen.scene, &self.config, &self.memory)
        {
            if self.shadow {
                // Marked at once, at the moment it would take over: the episode may end on the
                // failure before that moment comes, since a shadow holds nothing off.
                self.interventions.push(Intervention {
                    trigger: t,
                    triggered_s: s.t_s,
                    started_s: s.t_s + self.config.reaction_delay_s,
                    ended_s: None,
                });
                return;
            }
            self.mode = Mode::Reacting {
                trigger: t,
                since_s: s.t_s,
            };
        }
    }

    /// One control step: the operator's action while it drives (None: the policy's step).
    pub fn step(&mut self, seen: &Seen<'_>) -> Option<Action> {
        let s = seen.state;
        let Mode::Reacting { trigger, since_s } = self.mode else {
            return self.drive(seen);
        };
        if s.t_s - since_s < self.config.reaction_delay_s - 1e-9 {
            return None;
        }
        let mut expert = Expert::new(
            self.expert.clone(),
            seen.scene,
            subtask_task(seen.subtask),
            seen.tcp,
            s.gripper_m,
        );
        expert.resume_holding(s);
        use OperatorProfile::{Nudge, Predictive};
        let (brief, long) = (self.config.brief_takeover_s, self.config.max_takeover_s);
        let (hand_back, limit_s) = match (self.config.profile, trigger) {
            (Nudge, Trigger::LatchStall) => {
                expert.latch_correction(LatchCorrection::Push);
                (HandBack::Locked, brief)
            }
            (Nudge | Predictive, Trigger::LatchSlip) => {
                expert.latch_correction(LatchCorrection::Regrasp);
                (HandBack::Locked, long)
            }
            (Predictive, Trigger::GripFading) => {
                expert.latch_correction(LatchCorrection::Regrip);
                (HandBack::GripMade, brief)
            }
            _ => (HandBack::PlanDone, long),
        };
        if self.resolved(hand_back, seen) {
            // It sorted itself out during the reaction: nothing to take over.
            self.mode = Mode::Watching;
            return None;
        }
        self.interventions.push(Intervention {
            trigger,
            triggered_s: since_s,
            started_s: s.t_s,
            ended_s: None,
        });
        self.mode = Mode::Driving {
            since_s: s.t_s,
            expert: Box::new(expert),
            queue: VecDeque::new(),
            hand_back,
            limit_s,
        };
        self.drive(seen)
    }

    /// True once the hand-back condition of the take-over holds on what the operator sees.
    fn resolved(&self, hand_back: HandBack, seen: &Seen<'_>) -> bool {
        let s = seen.state;
        match hand_back {
            HandBack::PlanDone => false,
            HandBack::Locked => s.latch_locked,
            HandBack::GripMade => {
                let mut probe = self.memory;
                probe.fade_since_s = None;
                probe.observe(s, seen.sensed, seen.scene, &self.config);
                s.pads_on_latch.iter().all(|p| *p) && probe.fade_since_s.is_none()
            }
        }
    }

    fn drive(&mut self, seen: &Seen<'_>) -> Option<Action> {
        let s = seen.state;
        let (since, hand_back, limit) = match &self.mode {
            Mode::Driving {
                since_s,
                hand_back,
                limit_s,
                ..
            } => (*since_s, *hand_back, *limit_s),
            _ => return None,
        };
        let done = s.t_s - since >= limit || self.resolved(hand_back, seen);
        let Mode::Driving { expert, queue, .. } = &mut self.mode else {
            return None;
        };
        if queue.is_empty() && !expert.finished() {
            queue.extend(expert.chunk(s));
        }
        match queue.pop_front() {
            Some(mut a) if !done => {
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
                // A brief latch correction hands the grip back: the operator knows the handle
                // was held, so losing it afterwards is still a slip.
                let grip_kept = hand_back != HandBack::PlanDone && self.memory.had_latch_grip;
                self.memory = Memory {
                    had_latch_grip: grip_kept,
                    unsafe_handled_n: s.unsafe_peak_force_n,
                    egg_handled_n: s.egg_peak_force_n,
                    ..Memory::default()
                };
                None
            }
        }
    }
}

/// The default scene and its nominal start state, for the operator's unit tests.
#[cfg(test)]
#[allow(clippy::unwrap_used)]
pub(crate) fn test_state() -> (SceneConfig, WorldState) {
    use crate::robot::SimRobot;
    use crate::world::StartPoses;
    use torl_hw::robot::Robot;
    let scene = SceneConfig::load_default().unwrap();
    let mut robot = SimRobot::new(&scene, StartPoses::nominal(&scene)).unwrap();
    robot.configure().unwrap();
    let s = robot.world().state();
    (scene, s)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn state() -> (SceneConfig, WorldState) {
        test_state()
    }

    fn seen<'a>(s: &'a WorldState, tcp: &'a Pose, scene: &'a SceneConfig) -> Seen<'a> {
        Seen {
            state: s,
            subtask: Subtask::Cup,
            tcp,
            scene,
            sensed: None,
        }
    }

    #[test]
    fn a_shadow_marks_the_take_over_it_would_make_and_never_acts() {
        let (scene, mut s) = state();
        let mut op = SimOperator::shadow(OperatorConfig::default(), ExpertConfig::default());
        let tcp = Pose::from_isometry(&nalgebra::Isometry3::identity());
        s.unsafe_peak_force_n = scene.criteria.unsafe_contact_force_n;
        for i in 0..40 {
            s.t_s = i as f64 * 0.05;
            let seen = seen(&s, &tcp, &scene);
            assert_eq!(op.step(&seen), None, "a shadow never acts");
            op.watch(&seen);
            assert!(!op.engaged(), "a shadow never holds the episode's end");
        }
        let marked = op.interventions();
        assert_eq!(marked.len(), 1, "the first take-over only: {marked:?}");
        assert_eq!(marked[0].trigger, Trigger::UnsafeContact);
        assert_eq!(marked[0].triggered_s, 0.0);
        assert!((marked[0].started_s - 0.3).abs() < 1e-9, "{marked:?}");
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
            let seen = seen(&s, &tcp, &scene);
            if let Some(a) = op.step(&seen) {
                first.get_or_insert((s.t_s, a));
            }
            op.watch(&seen);
        }
        let (t, a) = first.expect("the operator never took over");
        assert!((t - 0.3).abs() < 1e-9, "took over at {t} s");
        let step = nalgebra::Vector3::from(a.delta_position_m).norm();
        assert!(step < 0.02, "first human step jumps {step} m");
        assert!(op.driving());
        assert_eq!(op.interventions()[0].trigger, Trigger::UnsafeContact);
    }
}
