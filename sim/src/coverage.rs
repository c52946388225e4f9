//! Coverage perturbations for demonstrations (`torl collect`): the executed action drifts away from
//! the expert's for a short burst, and the privileged expert, re-planning from the true state,
//! corrects it. The dataset then holds states off the expert's own path, each labelled with the
//! expert's action there (DART-style coverage), so a learned reference sees how to recover.
//!
//! A burst starts at a step with probability `burst_probability`; during it a constant per-step
//! offset, drawn once per burst, is added to the translation, rotation and gripper commands.
//! A learned reference fails where it has seen no recovery, so the guided contact phases where
//! millimetres decide (insert, place) are perturbed too: free-space motion (approach and
//! transport, [`Phase::is_free_space`]) at the full size, insert and place at `contact_scale` of
//! it. A burst ends when the phase changes between the two kinds. Never perturbed: the gripper's
//! own transitions (grasp, grip, release: moving the fingers sideways while they close on an egg
//! damages it) and the latch's flip and lock (in 40 collected episodes with bursts there, 7
//! missed the locking edge). At the full size, bursts during insertion hung the cup on the rim or
//! pushed it into the holder with unsafe force in 3 of 3 trial episodes. The vertical offset is
//! symmetric except in transport, where it only lifts: drifting down while carrying put 2 of 8
//! eggs into their holder's rim. docs/design.md §6.1.1 gives the collection's success rate with
//! these settings.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use torl_hw::types::Action;

use crate::task::Phase;

/// Coverage perturbation settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CoverageConfig {
    /// Probability that a burst starts at a control step with none running. Default 0.02 (about one
    /// burst every 2.5 s at 20 Hz).
    pub burst_probability: f64,
    /// Control steps a burst lasts. Default 8 (0.4 s).
    pub burst_steps: u32,
    /// Standard deviation of a burst's per-step translation offset in free space, m. Default
    /// 0.001 (≈8 mm over a burst). In transport the vertical offset only lifts.
    pub translation_std_m: f64,
    /// Standard deviation of a burst's per-step yaw offset, rad. Default 0.005 (≈2.3° over a
    /// burst). Tilt is never perturbed: the expert holds the tool vertical and has no tilt to
    /// correct back to, so a tilt offset would stay for the rest of the episode.
    pub rotation_std_rad: f64,
    /// Standard deviation of a burst's gripper-command offset, m. Default 0 (a held cup or egg
    /// slips or breaks under it).
    pub gripper_std_m: f64,
    /// Size of a burst in contact work relative to free space (0 leaves contact unperturbed).
    /// Default 0.15.
    pub contact_scale: f64,
}

impl Default for CoverageConfig {
    fn default() -> Self {
        CoverageConfig {
            burst_probability: 0.02,
            burst_steps: 8,
            translation_std_m: 0.001,
            rotation_std_rad: 0.005,
            gripper_std_m: 0.0,
            contact_scale: 0.15,
        }
    }
}

impl CoverageConfig {
    /// Checks the settings; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        if !(0.0..=1.0).contains(&self.burst_probability) {
            return Err(format!(
                "`coverage.burst_probability` must be in [0, 1], got {}",
                self.burst_probability
            ));
        }
        let stds = [
            ("coverage.translation_std_m", self.translation_std_m),
            ("coverage.rotation_std_rad", self.rotation_std_rad),
            ("coverage.gripper_std_m", self.gripper_std_m),
            ("coverage.contact_scale", self.contact_scale),
        ];
        for (field, v) in stds {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("`{field}` must be >= 0, got {v}"));
            }
        }
        Ok(())
    }
}

/// The perturbation of one episode (seeded per episode).
#[derive(Debug, Clone)]
pub struct CoverageNoise {
    config: CoverageConfig,
    rng: ChaCha8Rng,
    remaining: u32,
    /// Whether the running burst started in free space.
    free_space: bool,
    offset: [f64; 7],
}

/// A zero-mean normal draw with standard deviation `std`.
fn normal(rng: &mut ChaCha8Rng, std: f64) -> f64 {
    std * crate::seed::standard_normal(rng)
}

impl CoverageNoise {
    /// The perturbation drawn from `rng`.
    pub fn new(config: CoverageConfig, rng: ChaCha8Rng) -> Self {
        CoverageNoise {
            config,
            rng,
            remaining: 0,
            free_space: true,
            offset: [0.0; 7],
        }
    }

    /// Whether a burst is running (the step just perturbed belonged to one).
    pub fn active(&self) -> bool {
        self.remaining > 0
    }

    /// The action to execute instead of `a` during `phase`: `a` itself outside a burst.
    pub fn perturb(&mut self, a: &Action, phase: Phase) -> Action {
        if matches!(
            phase,
            Phase::Grasp | Phase::Grip | Phase::Release | Phase::Flip | Phase::Lock
        ) {
            self.remaining = 0;
            return *a;
        }
        let free_space = phase.is_free_space();
        if self.remaining > 0 && free_space != self.free_space {
            self.remaining = 0;
        }
        let scale = if free_space {
            1.0
        } else {
            self.config.contact_scale
        };
        if self.remaining == 0 && scale > 0.0 && self.rng.random_bool(self.config.burst_probability)
        {
            let c = &self.config;
            let r = &mut self.rng;
            let t = scale * c.translation_std_m;
            let dz = normal(r, t);
            self.offset = [
                normal(r, t),
                normal(r, t),
                if phase == Phase::Transport {
                    dz.abs()
                } else {
                    dz
                },
                0.0,
                0.0,
                normal(r, scale * c.rotation_std_rad),
                normal(r, scale * c.gripper_std_m),
            ];
            self.remaining = c.burst_steps;
            self.free_space = free_space;
        }
        if self.remaining == 0 {
            return *a;
        }
        self.remaining -= 1;
        let mut v = a.to_array();
        v.iter_mut().zip(self.offset).for_each(|(x, o)| *x += o);
        Action::from_array(v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn bursts_perturb_a_few_steps_and_repeat_with_the_seed() {
        let config = CoverageConfig {
            burst_probability: 0.1,
            ..CoverageConfig::default()
        };
        let a = Action::hold(0.03);
        let run = |seed| {
            let mut n = CoverageNoise::new(config.clone(), ChaCha8Rng::seed_from_u64(seed));
            (0..400)
                .map(|_| n.perturb(&a, Phase::Approach))
                .collect::<Vec<_>>()
        };
        let (x, y) = (run(3), run(3));
        assert_eq!(x, y);
        let moved = x.iter().filter(|b| **b != a).count();
        assert!(moved > 40 && moved < 360, "{moved} of 400 steps perturbed");
        assert_ne!(x, run(4));
    }

    #[test]
    fn insert_and_place_bursts_are_smaller_by_the_contact_scale_and_gripper_and_latch_phases_are_never_perturbed()
     {
        let config = CoverageConfig {
            burst_probability: 0.2,
            ..CoverageConfig::default()
        };
        let a = Action::hold(0.03);
        let largest = |config: &CoverageConfig, phase| {
            let mut n = CoverageNoise::new(config.clone(), ChaCha8Rng::seed_from_u64(5));
            (0..2000)
                .map(|_| {
                    let d = n.perturb(&a, phase).delta_position_m;
                    d.iter().fold(0.0f64, |m, v| m.max(v.abs()))
                })
                .fold(0.0, f64::max)
        };
        let (free, contact) = (
            largest(&config, Phase::Approach),
            largest(&config, Phase::Insert),
        );
        assert!(contact > 0.0, "insertion is perturbed");
        assert!(
            contact < 0.5 * free,
            "contact offsets {contact} m against free-space {free} m"
        );
        for untouched in [
            Phase::Grasp,
            Phase::Grip,
            Phase::Release,
            Phase::Flip,
            Phase::Lock,
        ] {
            assert_eq!(largest(&config, untouched), 0.0, "{untouched:?}");
        }
        let off = CoverageConfig {
            contact_scale: 0.0,
            ..config
        };
        assert_eq!(largest(&off, Phase::Insert), 0.0);
    }

    #[test]
    fn transport_bursts_only_lift_and_approach_bursts_go_both_ways() {
        let config = CoverageConfig {
            burst_probability: 0.2,
            ..CoverageConfig::default()
        };
        let a = Action::hold(0.03);
        let dz = |phase| {
            let mut n = CoverageNoise::new(config.clone(), ChaCha8Rng::seed_from_u64(9));
            (0..2000)
                .map(|_| n.perturb(&a, phase).delta_position_m[2])
                .collect::<Vec<_>>()
        };
        assert!(dz(Phase::Transport).iter().all(|z| *z >= 0.0));
        assert!(dz(Phase::Approach).iter().any(|z| *z < 0.0));
    }

    #[test]
    fn zero_probability_never_perturbs_and_bad_settings_are_named() {
        let config = CoverageConfig {
            burst_probability: 0.0,
            ..CoverageConfig::default()
        };
        let mut n = CoverageNoise::new(config, ChaCha8Rng::seed_from_u64(1));
        let a = Action::hold(0.02);
        assert!((0..100).all(|_| n.perturb(&a, Phase::Transport) == a));
        let bad = CoverageConfig {
            rotation_std_rad: -1.0,
            ..CoverageConfig::default()
        };
        assert!(bad.validate().unwrap_err().contains("rotation_std_rad"));
    }
}
