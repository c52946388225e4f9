//! The operator's triggers ("near failure"), each a pure function of the physical state, the
//! sensed wrench and what the operator remembers since its last hand-back. See the parent module
//! for the list; the `nudge` and `predictive` profiles each add one.

use super::{OperatorConfig, OperatorProfile};
use crate::reference::{WrenchModelConfig, nominal_latch_wrench};
use crate::scene::SceneConfig;
use crate::world::WorldState;
use crate::world::fixtures::egg_seated_center_z;
use serde::{Deserialize, Serialize};
use torl_hw::types::WRENCH_DIM;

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
    /// The held egg presses on its holder near the collision force (off by default).
    EggPressing,
    /// The held latch stopped turning short of the lock (`nudge` profile).
    LatchStall,
    /// A pad reads well under what the latch grip should (`predictive` profile).
    GripFading,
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
    /// Since when, s, and at what angle, rad, the held latch has stopped turning (None: it turns,
    /// is not held, or is locked).
    pub stall: Option<(f64, f64)>,
    /// Since when, s, a pad has read under `fade_fraction` of the predicted grip.
    pub fade_since_s: Option<f64>,
}

impl Memory {
    /// Folds in the state `s` after a step, with the sensed wrench `sensed` (None: no pads): the
    /// grips seen, the latch's stall and the grip's fade (pure).
    pub fn observe(
        &mut self,
        s: &WorldState,
        sensed: Option<&[f64; WRENCH_DIM]>,
        scene: &SceneConfig,
        config: &OperatorConfig,
    ) {
        let held = s.pads_on_latch.iter().all(|p| *p);
        if held {
            self.had_latch_grip = true;
        }
        if s.pads_on_egg.iter().all(|p| *p) && self.egg_hold_offset_m.is_none() {
            self.egg_hold_offset_m = Some(s.tcp_position_m[2] - s.egg.position_m[2]);
        }
        let turning = !s.latch_locked && s.latch_angle_rad > config.latch_slip_min_angle_rad;
        self.stall = match self.stall {
            Some((since, angle))
                if held
                    && turning
                    && (s.latch_angle_rad - angle).abs() <= config.stall_advance_rad =>
            {
                Some((since, angle))
            }
            _ if held && turning => Some((s.t_s, s.latch_angle_rad)),
            _ => None,
        };
        let fading = self.had_latch_grip
            && turning
            && sensed.is_some_and(|w| {
                let closed = 2.0 * scene.latch.handle_radius_m - config.expected_squeeze_m;
                let predicted = nominal_latch_wrench(
                    scene,
                    closed,
                    s.latch_angle_rad,
                    &WrenchModelConfig::default(),
                );
                PAD_NORMALS
                    .iter()
                    .any(|&i| w[i] < config.fade_fraction * predicted[i])
            });
        self.fade_since_s = match self.fade_since_s {
            Some(since) if fading => Some(since),
            _ if fading => Some(s.t_s),
            _ => None,
        };
    }
}

/// The two pads' normal forces in the wrench (`fz` of the left pad, then of the right one, which
/// pushes the latch handle along its arc for the default scene's flip direction;
/// `crate::reference::WrenchModelConfig`).
const PAD_NORMALS: [usize; 2] = [2, 8];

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
    if config.egg_press_fraction > 0.0
        && egg_held
        && s.egg_holder_force_n
            > config.egg_press_fraction * scene.criteria.holder_collision_force_n
    {
        return Some(Trigger::EggPressing);
    }
    if let Some(held) = memory.egg_hold_offset_m
        && egg_held
        && s.tcp_position_m[2] - s.egg.position_m[2] > held + config.egg_sag_m
    {
        return Some(Trigger::EggSagging);
    }
    if config.profile == OperatorProfile::Nudge
        && memory
            .stall
            .is_some_and(|(since, _)| s.t_s - since >= config.stall_s - 1e-9)
    {
        return Some(Trigger::LatchStall);
    }
    if config.profile == OperatorProfile::Predictive
        && memory
            .fade_since_s
            .is_some_and(|since| s.t_s - since >= config.fade_s - 1e-9)
    {
        return Some(Trigger::GripFading);
    }
    None
}

fn dist_xy(p: &[f64; 3], c: &[f64; 2]) -> f64 {
    (p[0] - c[0]).hypot(p[1] - c[1])
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::operator::test_state as state;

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
        let mut pressing = s.clone();
        pressing.pads_on_egg = [true, true];
        pressing.egg_holder_force_n = 0.7 * scene.criteria.holder_collision_force_n;
        assert_eq!(
            trigger(&pressing, &scene, &c, &fresh),
            None,
            "off by default"
        );
        let press = OperatorConfig {
            egg_press_fraction: 0.6,
            ..c.clone()
        };
        assert_eq!(
            trigger(&pressing, &scene, &press, &fresh),
            Some(Trigger::EggPressing)
        );
        pressing.egg_holder_force_n = 0.5 * scene.criteria.holder_collision_force_n;
        assert_eq!(
            trigger(&pressing, &scene, &press, &fresh),
            None,
            "below the fraction"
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
}
