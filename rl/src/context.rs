//! The refinement context `c_t = [z; q; w_t; W_{t-L:t-1}; Ŵ_ref; A_ref]` (paper §3.2) and the
//! normalisation of action chunks, as pure functions.
//!
//! The wrench history and the predicted future wrench enter *current-centred*: each sample minus
//! the current wrench `w_t`, so the refiner sees changes of contact force rather than its offset,
//! as the paper's wrench-history token does. Without wrench context (variants `no-wrench` and
//! `rlt`), the wrench groups are left out of the vector entirely, not zeroed. That keeps the input
//! honest about what the refiner can see.

use serde::{Deserialize, Serialize};
use thiserror::Error;
use torl_hw::types::{ACTION_DIM, WRENCH_DIM};

/// Whether the refiner sees the wrench groups `w_t`, `W`, `Ŵ_ref`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WrenchContext {
    /// The full context.
    On,
    /// No measured or predicted wrench (variants `no-wrench`, `rlt`).
    Off,
}

/// The layout of `c_t`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ContextLayout {
    /// Width of the reference's compact token `z`. Default 0 (the scripted reference has none).
    pub z_dim: usize,
    /// Proprioception: 6 joint angles (rad) and the gripper opening (m). Default 7.
    pub proprio_dim: usize,
    /// Wrench history length L, samples. Default 10 (over 2 s, paper Table hyperparameters).
    pub history_len: usize,
    /// Executed chunk length K, steps. Default 10.
    pub chunk_len: usize,
    /// Whether the wrench groups are in. Default on.
    pub wrench: WrenchContext,
}

impl Default for ContextLayout {
    fn default() -> Self {
        ContextLayout {
            z_dim: 0,
            proprio_dim: 7,
            history_len: torl_policy::history::HistorySpec::default().len,
            chunk_len: 10,
            wrench: WrenchContext::On,
        }
    }
}

/// A context part of the wrong size.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("context part `{part}` has {got} values, the layout expects {expected}")]
pub struct ContextError {
    /// Which part.
    pub part: &'static str,
    /// What the layout expects.
    pub expected: usize,
    /// What was given.
    pub got: usize,
}

/// The parts of one context, in physical units.
#[derive(Debug, Clone, PartialEq)]
pub struct ContextParts<'a> {
    /// The reference's compact token.
    pub z: &'a [f32],
    /// Joint angles (rad) then the gripper opening (m).
    pub proprio: &'a [f64],
    /// The current fingertip wrench, N and N·m.
    pub wrench: &'a [f64; WRENCH_DIM],
    /// The last L wrench samples, oldest first.
    pub history: &'a [[f64; WRENCH_DIM]],
    /// The reference's predicted wrench for the K executed steps.
    pub predicted: &'a [[f64; WRENCH_DIM]],
    /// The reference's K-step action chunk (7-D actions, physical units).
    pub reference: &'a [[f64; ACTION_DIM]],
}

impl ContextLayout {
    /// Length of `c_t`.
    pub fn dim(&self) -> usize {
        let wrench = match self.wrench {
            WrenchContext::On => WRENCH_DIM * (1 + self.history_len + self.chunk_len),
            WrenchContext::Off => 0,
        };
        self.z_dim + self.proprio_dim + wrench + ACTION_DIM * self.chunk_len
    }

    /// Length of a flattened action chunk, `K × 7`.
    pub fn action_dim(&self) -> usize {
        ACTION_DIM * self.chunk_len
    }

    /// Builds `c_t`; the reference chunk enters normalised by `scale`.
    pub fn build(
        &self,
        parts: &ContextParts<'_>,
        scale: &ActionScale,
    ) -> Result<Vec<f32>, ContextError> {
        let check = |part: &'static str, expected: usize, got: usize| {
            if expected == got {
                Ok(())
            } else {
                Err(ContextError {
                    part,
                    expected,
                    got,
                })
            }
        };
        check("z", self.z_dim, parts.z.len())?;
        check("proprio", self.proprio_dim, parts.proprio.len())?;
        check("reference", self.chunk_len, parts.reference.len())?;
        let mut c = Vec::with_capacity(self.dim());
        c.extend_from_slice(parts.z);
        c.extend(parts.proprio.iter().map(|v| learner_value(*v)));
        if self.wrench == WrenchContext::On {
            check("history", self.history_len, parts.history.len())?;
            check("predicted", self.chunk_len, parts.predicted.len())?;
            let w = parts.wrench;
            c.extend(w.iter().map(|v| learner_value(*v)));
            for sample in parts.history.iter().chain(parts.predicted) {
                c.extend(sample.iter().zip(w).map(|(s, w)| learner_value(s - w)));
            }
        }
        c.extend(scale.normalise_chunk(parts.reference));
        debug_assert_eq!(c.len(), self.dim());
        Ok(c)
    }
}

/// Learner inputs smaller in magnitude than this become exactly 0. 1e-12 (in the input's unit) is far
/// below any sensor or command resolution (a 1e-12 N force, a 1e-12 rad turn), while the round-off
/// of the f64 geometry leaves values like 1e-32 rad in the reference's rotations. Those are
/// normal `f32`s, but their products with small gradients are subnormal, which x86 CPUs compute
/// through microcode at ~100× the cost: with them the in-run learner ran at 17 updates/s against
/// the bench's 30 (`torl bench learner`).
pub const INPUT_FLOOR: f64 = 1e-12;

/// One learner input in `f32`, flushed to 0 below [`INPUT_FLOOR`].
pub fn learner_value(v: f64) -> f32 {
    if v.abs() < INPUT_FLOOR { 0.0 } else { v as f32 }
}

/// Per-dimension scale of the 7-D action, so normalised chunks lie in about [-1, 1]. The
/// defaults are the rig's per-step safety limits, the widest any window may use; each window's
/// own scale is fitted to its reference actions within them ([`crate::scale_fit`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActionScale {
    /// Translation per step that maps to 1, m. Default 0.02 (the per-step safety limit).
    pub translation_m: f64,
    /// Rotation per step that maps to 1, rad. Default 0.2 (the per-step safety limit).
    pub rotation_rad: f64,
    /// Gripper opening that maps to 0, m. Default 0.035 (mid-stroke).
    pub gripper_centre_m: f64,
    /// Gripper half-range that maps to 1, m. Default 0.035.
    pub gripper_half_range_m: f64,
}

impl Default for ActionScale {
    fn default() -> Self {
        ActionScale {
            translation_m: 0.02,
            rotation_rad: 0.2,
            gripper_centre_m: 0.035,
            gripper_half_range_m: 0.035,
        }
    }
}

impl ActionScale {
    /// One action → its normalised 7 values.
    pub fn normalise(&self, a: &[f64; ACTION_DIM]) -> [f32; ACTION_DIM] {
        std::array::from_fn(|i| {
            let v = match i {
                0..=2 => a[i] / self.translation_m,
                3..=5 => a[i] / self.rotation_rad,
                _ => (a[i] - self.gripper_centre_m) / self.gripper_half_range_m,
            };
            learner_value(v)
        })
    }

    /// Normalised 7 values → the action in physical units.
    pub fn denormalise(&self, n: &[f32]) -> [f64; ACTION_DIM] {
        std::array::from_fn(|i| {
            let v = f64::from(n.get(i).copied().unwrap_or(0.0));
            match i {
                0..=2 => v * self.translation_m,
                3..=5 => v * self.rotation_rad,
                _ => self.gripper_centre_m + v * self.gripper_half_range_m,
            }
        })
    }

    /// Checks that every normalised value in [−1, 1] is an action `limits` allow: each scale
    /// positive and finite and no wider than the limits', the gripper range inside their stroke.
    /// The error names the field.
    pub fn check_within(&self, limits: &ActionScale) -> Result<(), String> {
        let fields = [
            ("translation_m", self.translation_m, limits.translation_m),
            ("rotation_rad", self.rotation_rad, limits.rotation_rad),
        ];
        for (field, v, max) in fields {
            if !(v.is_finite() && v > 0.0 && v <= max * (1.0 + 1e-9)) {
                return Err(format!(
                    "`action_scale.{field}` must be in (0, {max}], got {v}"
                ));
            }
        }
        let (lo, hi) = (
            self.gripper_centre_m - self.gripper_half_range_m,
            self.gripper_centre_m + self.gripper_half_range_m,
        );
        let (min, max) = (
            limits.gripper_centre_m - limits.gripper_half_range_m,
            limits.gripper_centre_m + limits.gripper_half_range_m,
        );
        let slack = 1e-9;
        if !(self.gripper_half_range_m.is_finite()
            && self.gripper_half_range_m > 0.0
            && lo >= min - slack
            && hi <= max + slack)
        {
            return Err(format!(
                "`action_scale.gripper_centre_m` ± `gripper_half_range_m` spans [{lo}, {hi}] m, \
                 outside the gripper's [{min}, {max}] m"
            ));
        }
        Ok(())
    }

    /// The behaviour-cloning weights that measure an error in this scale's normalised units as
    /// the same error in `metric`'s units: `(s_d / m_d)²` per dimension (translation, rotation and
    /// gripper half-range). A step `δ` off the target in physical units is `δ / s_d` here, and
    /// weighted `(s_d / m_d)²` its squared error is `(δ / m_d)²`, whatever this scale.
    pub fn bc_weights_in(&self, metric: &ActionScale) -> [f64; ACTION_DIM] {
        let ratio = |s: f64, m: f64| (s / m).powi(2);
        std::array::from_fn(|i| match i {
            0..=2 => ratio(self.translation_m, metric.translation_m),
            3..=5 => ratio(self.rotation_rad, metric.rotation_rad),
            _ => ratio(self.gripper_half_range_m, metric.gripper_half_range_m),
        })
    }

    /// A chunk, flattened step-major and normalised.
    pub fn normalise_chunk(&self, chunk: &[[f64; ACTION_DIM]]) -> Vec<f32> {
        chunk.iter().flat_map(|a| self.normalise(a)).collect()
    }

    /// A flattened normalised chunk back into actions.
    pub fn denormalise_chunk(&self, flat: &[f32]) -> Vec<[f64; ACTION_DIM]> {
        flat.chunks(ACTION_DIM)
            .map(|n| self.denormalise(n))
            .collect()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn bc_weights_measure_a_physical_error_in_the_metrics_units() {
        let fine = ActionScale {
            translation_m: 0.005,
            rotation_rad: 0.05,
            gripper_centre_m: 0.05,
            gripper_half_range_m: 0.0175,
        };
        let limits = ActionScale::default();
        let w = fine.bc_weights_in(&limits);
        // 2 mm, 0.02 rad and 7 mm off, through the fine scale and weighted, cost what they cost
        // in the limits' units.
        let err = [0.002, 0.0, 0.0, 0.02, 0.0, 0.0, 0.007];
        for d in [0, 3, 6] {
            let (s, m) = match d {
                0 => (fine.translation_m, limits.translation_m),
                3 => (fine.rotation_rad, limits.rotation_rad),
                _ => (fine.gripper_half_range_m, limits.gripper_half_range_m),
            };
            let weighted = w[d] * (err[d] / s).powi(2);
            assert!(
                (weighted - (err[d] / m).powi(2)).abs() < 1e-12,
                "dimension {d}"
            );
        }
        assert_eq!(limits.bc_weights_in(&limits), [1.0; ACTION_DIM]);
    }

    fn parts<'a>(
        proprio: &'a [f64],
        w: &'a [f64; 12],
        hist: &'a [[f64; 12]],
        pred: &'a [[f64; 12]],
        reference: &'a [[f64; 7]],
    ) -> ContextParts<'a> {
        ContextParts {
            z: &[],
            proprio,
            wrench: w,
            history: hist,
            predicted: pred,
            reference,
        }
    }

    #[test]
    fn full_context_is_current_centred_and_has_the_documented_size() {
        let layout = ContextLayout::default();
        assert_eq!(layout.dim(), 7 + 12 + 120 + 120 + 70);
        let proprio = [0.1; 7];
        let w = [1.0; 12];
        let hist = vec![[3.0; 12]; 10];
        let pred = vec![[0.5; 12]; 10];
        let reference = vec![[0.01, 0.0, 0.0, 0.0, 0.0, 0.1, 0.07]; 10];
        let c = layout
            .build(
                &parts(&proprio, &w, &hist, &pred, &reference),
                &ActionScale::default(),
            )
            .unwrap();
        assert_eq!(c.len(), layout.dim());
        assert_eq!(c[7], 1.0, "w_t as measured");
        assert_eq!(c[7 + 12], 2.0, "history minus w_t");
        assert_eq!(c[7 + 12 + 120], -0.5, "prediction minus w_t");
        let a0 = &c[7 + 12 + 240..7 + 12 + 247];
        assert!(
            (a0[0] - 0.5).abs() < 1e-6 && (a0[5] - 0.5).abs() < 1e-6 && (a0[6] - 1.0).abs() < 1e-6
        );
    }

    #[test]
    fn no_wrench_layout_leaves_the_wrench_groups_out() {
        let layout = ContextLayout {
            wrench: WrenchContext::Off,
            ..ContextLayout::default()
        };
        assert_eq!(layout.dim(), 7 + 70);
        let c = layout
            .build(
                &parts(&[0.0; 7], &[9.0; 12], &[], &[], &vec![[0.0; 7]; 10]),
                &ActionScale::default(),
            )
            .unwrap();
        assert_eq!(c.len(), 77);
        assert!(
            c.iter().all(|v| (*v - 9.0).abs() > 1e-6),
            "no wrench value leaked in"
        );
    }

    #[test]
    fn wrong_part_sizes_are_named() {
        let layout = ContextLayout::default();
        let err = layout
            .build(
                &parts(
                    &[0.0; 7],
                    &[0.0; 12],
                    &[[0.0; 12]; 3],
                    &[[0.0; 12]; 10],
                    &[[0.0; 7]; 10],
                ),
                &ActionScale::default(),
            )
            .unwrap_err();
        assert_eq!((err.part, err.expected, err.got), ("history", 10, 3));
    }

    #[test]
    fn action_normalisation_round_trips() {
        let s = ActionScale::default();
        let chunk = vec![
            [0.004, -0.02, 0.01, 0.05, -0.2, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.1, 0.07],
        ];
        let back = s.denormalise_chunk(&s.normalise_chunk(&chunk));
        for (a, b) in chunk.iter().zip(&back) {
            for (x, y) in a.iter().zip(b) {
                assert!((x - y).abs() < 1e-7);
            }
        }
        assert_eq!(
            s.normalise(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])[6],
            -1.0,
            "closed gripper"
        );
    }

    #[test]
    fn a_scale_beyond_the_limits_is_refused_by_field() {
        let limits = ActionScale::default();
        assert_eq!(limits.check_within(&limits), Ok(()));
        let wide = ActionScale {
            translation_m: 0.03,
            ..limits.clone()
        };
        assert!(
            wide.check_within(&limits)
                .unwrap_err()
                .contains("translation_m")
        );
        let past_open = ActionScale {
            gripper_centre_m: 0.0355,
            ..limits.clone()
        };
        let e = past_open.check_within(&limits).unwrap_err();
        assert!(e.contains("gripper_half_range_m"), "{e}");
    }

    #[test]
    fn round_off_below_the_input_floor_enters_as_exact_zero() {
        let s = ActionScale::default();
        let a = s.normalise(&[1e-32, 0.0, 0.0, 3e-33, 0.0, 0.01, 0.035]);
        assert_eq!(a[0], 0.0);
        assert_eq!(a[3], 0.0);
        assert!((a[5] - 0.05).abs() < 1e-7, "a real rotation is kept");
        assert_eq!(learner_value(-2e-13), 0.0);
        assert_eq!(learner_value(2e-12), 2e-12_f32);
    }
}
