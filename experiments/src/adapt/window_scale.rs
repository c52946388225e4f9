//! A window's action scale fitted on recorded data (`torl action-scale`): the reference's
//! (demonstrator's) per-step actions of every row whose stage lies in the window, through
//! [`torl_rl::scale_fit::ScaleFit`]. The defaults of [`super::config::Window::action_scale`] are
//! this fit on the expert's demonstrations.

use torl_hw::stage::ContactWindow;
use torl_hw::types::ACTION_DIM;
use torl_policy::dataset::{Dataset, ROW_WIDTH, values};
use torl_rl::context::ActionScale;
use torl_rl::scale_fit::{ScaleFit, ScaleFitError};

/// The `label` action (what the reference or demonstrator chose) of every row of `dataset`
/// whose ground-truth stage lies in `window`.
pub fn reference_actions(dataset: &Dataset, window: ContactWindow) -> Vec<[f64; ACTION_DIM]> {
    let stages = dataset.manifest.stage_labels();
    dataset
        .episodes
        .iter()
        .flat_map(|e| e.chunks_exact(ROW_WIDTH))
        .filter(|row| {
            let [index] = values::<1>(row, "stage");
            stages
                .get(index as usize)
                .copied()
                .flatten()
                .and_then(|s| s.contact_window())
                == Some(window)
        })
        .map(|row| values::<ACTION_DIM>(row, "label"))
        .collect()
}

/// The fitted scale of `window` on `dataset` within `limits`, and the rows it was fitted on.
pub fn fit_window(
    dataset: &Dataset,
    window: ContactWindow,
    fit: &ScaleFit,
    limits: &ActionScale,
) -> Result<(ActionScale, usize), ScaleFitError> {
    let actions = reference_actions(dataset, window);
    Ok((fit.fit(&actions, limits)?, actions.len()))
}
