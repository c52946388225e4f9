//! An action scale fitted to one contact window's reference actions (docs/design.md §4.3.2).
//!
//! The paper normalises action chunks "internally" without saying how. Scaling every window by the
//! rig's per-step safety limits (20 mm, 0.2 rad, the whole gripper stroke) makes a window whose
//! reference moves 1.5 mm a step live in 8% of the actor's range: the behaviour-cloning term then
//! barely sees a chunk error of several millimetres, and the exploration noise is a 3 mm walk per
//! chunk against a 3 mm clearance. Fitting the scale to the window's own reference actions, as
//! dataset normalisation does (LeRobot's `MIN_MAX`), makes one normalised unit the same share of
//! what the window does in every window.
//!
//! The rule is min–max over the reference's per-step actions in the window, widened by a margin
//! (so the reference's largest step stays inside tanh's useful range and the actor can exceed it),
//! floored (a dimension the reference never moves still gets a small range) and capped at the
//! safety-limit scale (no window may command more than the rig allows).

use serde::{Deserialize, Serialize};
use thiserror::Error;
use torl_hw::types::ACTION_DIM;

use crate::context::ActionScale;

/// How a window's reference actions become its [`ActionScale`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScaleFit {
    /// The reference's largest step maps to `1 / margin` (dimensionless, > 1). Default 1.5: the
    /// reference's fastest step sits at 0.67, where tanh keeps 55% of its slope, and the actor can
    /// go half as far again.
    pub margin: f64,
    /// The smallest range of a dimension, as a fraction of the safety-limit scale (in (0, 1]).
    /// Default 0.05: 1 mm and 10 mrad a step, 1.75 mm of gripper half-range with the default limits.
    pub floor_fraction: f64,
}

impl Default for ScaleFit {
    fn default() -> Self {
        ScaleFit {
            margin: 1.5,
            floor_fraction: 0.05,
        }
    }
}

/// Why no scale could be fitted.
#[derive(Debug, Error, PartialEq)]
pub enum ScaleFitError {
    /// A setting is out of range; names the field.
    #[error("`{field}` {detail}")]
    Config {
        /// The field.
        field: &'static str,
        /// What is wrong.
        detail: String,
    },
    /// No action to fit on.
    #[error("no reference action in the window to fit a scale on")]
    Empty,
    /// An action holds NaN or infinity.
    #[error("action {index} holds a non-finite value")]
    NonFinite {
        /// Its position in the input.
        index: usize,
    },
}

impl ScaleFit {
    /// Checks the settings; the error names the field.
    pub fn validate(&self) -> Result<(), ScaleFitError> {
        if !(self.margin.is_finite() && self.margin > 1.0) {
            return Err(ScaleFitError::Config {
                field: "margin",
                detail: format!("must be a finite number > 1, got {}", self.margin),
            });
        }
        if !(self.floor_fraction > 0.0 && self.floor_fraction <= 1.0) {
            return Err(ScaleFitError::Config {
                field: "floor_fraction",
                detail: format!("must be in (0, 1], got {}", self.floor_fraction),
            });
        }
        Ok(())
    }

    /// The scale of the window whose reference took `actions` (per step: translation m,
    /// rotation rad, gripper opening m), within `limits` (the safety-limit scale): translation
    /// and rotation symmetric about 0 at `margin ×` their largest magnitude, the gripper centred
    /// on its range at `margin ×` its half-range, each floored at `floor_fraction ×` the limit's
    /// and capped at the limit's; the gripper range is then cut to the limits' stroke, so every
    /// normalised value in [−1, 1] is an opening the gripper can take.
    pub fn fit(
        &self,
        actions: &[[f64; ACTION_DIM]],
        limits: &ActionScale,
    ) -> Result<ActionScale, ScaleFitError> {
        self.validate()?;
        if actions.is_empty() {
            return Err(ScaleFitError::Empty);
        }
        if let Some(index) = actions
            .iter()
            .position(|a| a.iter().any(|v| !v.is_finite()))
        {
            return Err(ScaleFitError::NonFinite { index });
        }
        let largest = |dims: std::ops::Range<usize>| {
            actions
                .iter()
                .flat_map(|a| a[dims.clone()].iter().map(|v| v.abs()))
                .fold(0.0_f64, f64::max)
        };
        let (lo, hi) = actions
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), a| {
                (lo.min(a[6]), hi.max(a[6]))
            });
        let fitted = |extent: f64, limit: f64| {
            (self.margin * extent).clamp(self.floor_fraction * limit, limit)
        };
        // The widened gripper range, then cut to the stroke the limits allow (the actor's
        // whole range must be an opening the gripper can take).
        let half = fitted(0.5 * (hi - lo), limits.gripper_half_range_m);
        let stroke = (
            limits.gripper_centre_m - limits.gripper_half_range_m,
            limits.gripper_centre_m + limits.gripper_half_range_m,
        );
        let centre = 0.5 * (lo + hi);
        let (open_lo, open_hi) = ((centre - half).max(stroke.0), (centre + half).min(stroke.1));
        Ok(ActionScale {
            translation_m: fitted(largest(0..3), limits.translation_m),
            rotation_rad: fitted(largest(3..6), limits.rotation_rad),
            gripper_centre_m: 0.5 * (open_lo + open_hi),
            gripper_half_range_m: 0.5 * (open_hi - open_lo),
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn insert_like() -> Vec<[f64; ACTION_DIM]> {
        vec![
            [0.0, 0.0, -0.0015, 0.0, 0.0, 0.0, 0.040],
            [0.0005, -0.001, -0.0015, 0.0, 0.0, 0.0, 0.040],
            [0.0, 0.0, 0.003, 0.0, 0.0, 0.0, 0.065],
        ]
    }

    #[test]
    fn the_fit_widens_the_references_extent_by_the_margin() {
        let s = ScaleFit::default()
            .fit(&insert_like(), &ActionScale::default())
            .unwrap();
        assert!((s.translation_m - 0.0045).abs() < 1e-12, "{s:?}");
        let n = s.normalise(&insert_like()[2]);
        assert!((n[2] - 1.0 / 1.5).abs() < 1e-6, "largest step at 1/margin");
        let narrow = ScaleFit::default()
            .fit(
                &[[0.0; 7], [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.02]],
                &ActionScale::default(),
            )
            .unwrap();
        // [0, 20] mm widened to [-5, 25] mm, then cut at the closed gripper: [0, 25] mm.
        assert!(
            (narrow.gripper_centre_m - 0.0125).abs() < 1e-12,
            "{narrow:?}"
        );
        assert!(
            (narrow.gripper_half_range_m - 0.0125).abs() < 1e-12,
            "{narrow:?}"
        );
    }

    #[test]
    fn the_gripper_range_never_leaves_the_stroke() {
        let limits = ActionScale::default();
        let s = ScaleFit::default().fit(&insert_like(), &limits).unwrap();
        let (lo, hi) = (
            s.gripper_centre_m - s.gripper_half_range_m,
            s.gripper_centre_m + s.gripper_half_range_m,
        );
        assert!(
            (hi - 0.07).abs() < 1e-12,
            "widened past the stroke, then cut: {s:?}"
        );
        assert!((lo - (0.0525 - 0.01875)).abs() < 1e-12, "{s:?}");
        for n in [-1.0_f32, 1.0] {
            let g = s.denormalise(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, n])[6];
            assert!((0.0..=0.07 + 1e-9).contains(&g), "{g}");
        }
    }

    #[test]
    fn a_dimension_the_reference_never_moves_gets_the_floor() {
        let s = ScaleFit::default()
            .fit(&insert_like(), &ActionScale::default())
            .unwrap();
        assert!((s.rotation_rad - 0.05 * 0.2).abs() < 1e-12, "{s:?}");
    }

    #[test]
    fn no_window_scale_exceeds_the_safety_limits() {
        let wild = vec![[0.05, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0], [0.0; 7]];
        let limits = ActionScale::default();
        let s = ScaleFit::default().fit(&wild, &limits).unwrap();
        assert_eq!(s.translation_m, limits.translation_m);
        assert_eq!(s.rotation_rad, limits.rotation_rad);
        assert!(s.gripper_half_range_m <= limits.gripper_half_range_m);
    }

    #[test]
    fn bad_settings_and_inputs_are_named() {
        let limits = ActionScale::default();
        let bad = ScaleFit {
            margin: 1.0,
            ..ScaleFit::default()
        };
        let e = bad.fit(&insert_like(), &limits).unwrap_err();
        assert!(
            matches!(
                e,
                ScaleFitError::Config {
                    field: "margin",
                    ..
                }
            ),
            "{e}"
        );
        let bad = ScaleFit {
            floor_fraction: 0.0,
            ..ScaleFit::default()
        };
        assert!(matches!(
            bad.fit(&insert_like(), &limits).unwrap_err(),
            ScaleFitError::Config {
                field: "floor_fraction",
                ..
            }
        ));
        assert_eq!(
            ScaleFit::default().fit(&[], &limits).unwrap_err(),
            ScaleFitError::Empty
        );
        let mut nan = insert_like();
        nan[1][4] = f64::NAN;
        assert_eq!(
            ScaleFit::default().fit(&nan, &limits).unwrap_err(),
            ScaleFitError::NonFinite { index: 1 }
        );
    }
}
