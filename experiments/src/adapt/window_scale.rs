//! A window's action scale fitted on recorded data (`torl action-scale`): the reference's
//! (demonstrator's) per-step actions of every row whose stage lies in the window and of the
//! chunk that may run past its last row, through
//! [`torl_rl::scale_fit::ScaleFit`]. The defaults of [`super::config::Window::action_scale`] are
//! this fit on the expert's demonstrations.

use torl_hw::stage::ContactWindow;
use torl_hw::types::ACTION_DIM;
use torl_policy::dataset::{Dataset, ROW_WIDTH, values};
use torl_rl::context::ActionScale;
use torl_rl::scale_fit::{ScaleFit, ScaleFitError};

/// The `label` action (what the reference or demonstrator chose) of every row of `dataset`
/// whose ground-truth stage lies in `window`, and of the `chunk_len − 1` rows after each such
/// row in its episode: a chunk routed at the window's last step runs `chunk_len` steps, so the
/// actor must be able to emit what the reference does just past the window (the egg's release
/// after its placement, the cup's retreat after its insertion).
pub fn reference_actions(
    dataset: &Dataset,
    window: ContactWindow,
    chunk_len: usize,
) -> Vec<[f64; ACTION_DIM]> {
    let stages = dataset.manifest.stage_labels();
    let in_window = |row: &[f32]| {
        let [index] = values::<1>(row, "stage");
        stages
            .get(index as usize)
            .copied()
            .flatten()
            .and_then(|s| s.contact_window())
            == Some(window)
    };
    let mut out = Vec::new();
    for episode in &dataset.episodes {
        let rows: Vec<&[f32]> = episode.chunks_exact(ROW_WIDTH).collect();
        // Steps left of the chunk the last in-window row could have started.
        let mut left = 0_usize;
        for row in rows {
            if in_window(row) {
                left = chunk_len.max(1);
            }
            if left > 0 {
                out.push(values::<ACTION_DIM>(row, "label"));
                left -= 1;
            }
        }
    }
    out
}

/// The fitted scale of `window` on `dataset` within `limits`, and the rows it was fitted on.
pub fn fit_window(
    dataset: &Dataset,
    window: ContactWindow,
    chunk_len: usize,
    fit: &ScaleFit,
    limits: &ActionScale,
) -> Result<(ActionScale, usize), ScaleFitError> {
    let actions = reference_actions(dataset, window, chunk_len);
    Ok((fit.fit(&actions, limits)?, actions.len()))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use torl_policy::dataset::{Manifest, column};

    /// An episode of `stages` (indices into `vocab`), the label's x translation = the step.
    fn dataset(vocab: &[&str], stages: &[usize]) -> Dataset {
        let mut rows = Vec::new();
        for (t, s) in stages.iter().enumerate() {
            let mut row = vec![0.0_f32; ROW_WIDTH];
            row[column("stage").unwrap().start] = *s as f32;
            row[column("label").unwrap().start] = t as f32;
            rows.extend(row);
        }
        Dataset {
            manifest: Manifest {
                format_version: torl_policy::dataset::FORMAT_VERSION,
                columns: torl_policy::dataset::column_names(),
                stages: vocab.iter().map(|s| (*s).to_owned()).collect(),
                planned_episodes: 1,
                episodes: Vec::new(),
                complete: true,
            },
            episodes: vec![rows],
        }
    }

    #[test]
    fn the_fit_covers_the_chunk_that_runs_past_the_windows_last_row() {
        let d = dataset(
            &["egg/transport", "egg/place", "egg/release"],
            &[0, 0, 1, 1, 2, 2, 2, 2],
        );
        let xs: Vec<f64> = reference_actions(&d, ContactWindow::EggPlace, 3)
            .iter()
            .map(|a| a[0])
            .collect();
        assert_eq!(
            xs,
            vec![2.0, 3.0, 4.0, 5.0],
            "rows 2-3 and the two after the last"
        );
    }
}
