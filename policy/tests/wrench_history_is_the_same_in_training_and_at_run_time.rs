//! A recorded episode's rows (what training reads) and a live history fed the same wrenches step by
//! step (what a query sees at run time) give the stage estimator and the learned reference the same
//! bytes at every step.

use torl_policy::dataset::{ROW_WIDTH, column};
use torl_policy::history::{HistorySpec, WrenchHistory, centred};
use torl_policy::stage::{FeatureParts, StageFeatureConfig, features, features_from};
use torl_policy::wrench_ref::config::WrenchRefConfig;
use torl_policy::wrench_ref::data::wrench_of;

/// An episode of `steps` rows whose every column holds a distinct, non-round value.
fn episode(steps: usize) -> Vec<f32> {
    (0..steps * ROW_WIDTH)
        .map(|i| ((i as f32) * 0.37).sin() * 3.1 + 0.013 * i as f32)
        .collect()
}

fn col<const N: usize>(rows: &[f32], t: usize, name: &str) -> [f64; N] {
    let Some(c) = column(name) else {
        panic!("no dataset column `{name}`");
    };
    std::array::from_fn(|i| f64::from(rows[t * ROW_WIDTH + c.start + i]))
}

#[test]
fn stage_features_from_rows_equal_the_live_ones() {
    let rows = episode(90);
    let cfg = StageFeatureConfig {
        history_len: 5,
        history_stride_steps: 3,
        ..StageFeatureConfig::default()
    };
    let mut live = WrenchHistory::new(cfg.history());
    for t in 0..90 {
        live.push(col(&rows, t, "wrench"));
        let q: [f64; 6] = col(&rows, t, "q_rad");
        let g: [f64; 1] = col(&rows, t, "gripper_m");
        let latch: [f64; 1] = col(&rows, t, "latch_angle_rad");
        let online = features_from(&FeatureParts {
            proprio: &[q[0], q[1], q[2], q[3], q[4], q[5], g[0]],
            wrench: &col(&rows, t, "wrench"),
            history: &live.samples(),
            cup_pose: &col(&rows, t, "cup_pose"),
            egg_pose: &col(&rows, t, "egg_pose"),
            latch_angle_rad: latch[0],
        });
        let recorded = features(&rows, t, &cfg);
        assert_eq!(
            online.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            recorded.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            "step {t}"
        );
    }
}

#[test]
fn learned_reference_wrench_input_from_rows_equals_the_live_one() {
    let rows = episode(70);
    let cfg = WrenchRefConfig {
        history_len: 4,
        history_stride_steps: 5,
        ..WrenchRefConfig::default()
    };
    let spec: HistorySpec = cfg.history();
    let mut live = WrenchHistory::new(spec);
    for t in 0..70 {
        let now = col(&rows, t, "wrench");
        live.push(now);
        let online = centred(&now, &live.samples());
        let recorded = wrench_of(&rows, t, &cfg);
        assert_eq!(
            online.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            recorded.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            "step {t}"
        );
    }
}
