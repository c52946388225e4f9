//! The open-loop action figures of `train-ref`: the first K actions of each held-out query,
//! executed from the commander's target recorded at that row, against the demonstration's
//! labels. Per step (translation, rotation, gripper, against predicting no motion), and where the
//! K steps end (the endpoint error ‖Σ(â − a)‖ that a per-step figure cannot show: 1 mm per step
//! of bias is 10 mm at the end of a chunk), overall and per ground-truth stage of the query row.

use super::TrainRefConfig;
use super::{held_queries, inputs, rows};
use anyhow::Result;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use torl_policy::dataset::{Dataset, ROW_WIDTH, column};
use torl_policy::wrench_ref::WrenchRef;
use torl_policy::wrench_ref::chunk::endpoint;
use torl_policy::wrench_ref::config::{ChunkTargets, WrenchRefConfig};
use torl_policy::wrench_ref::data::{pose_at, target_mask};
use torl_policy::wrench_ref::train::TrainReport;

/// The first K predicted actions of each held-out query against the demonstration's labels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActionQuality {
    /// Queries.
    pub queries: usize,
    /// Steps of each chunk compared (the executed K).
    pub executed_steps: usize,
    /// Mean translation error per step, mm.
    pub translation_mae_mm: f64,
    /// The same for predicting no motion, mm.
    pub zero_motion_mae_mm: f64,
    /// Mean rotation error per step (the axis-angle difference's norm), mrad.
    pub rotation_mae_mrad: f64,
    /// The same for predicting no rotation, mrad.
    pub zero_rotation_mae_mrad: f64,
    /// Mean gripper-command error, mm.
    pub gripper_mae_mm: f64,
    /// Largest predicted translation step, mm.
    pub largest_step_mm: f64,
    /// Mean distance between where the predicted and the demonstrated K steps take the
    /// commander's target, mm (queries with K demonstrated steps, none after a coverage burst).
    pub endpoint_mae_mm: f64,
    /// 90th percentile of that distance, mm.
    pub endpoint_p90_mm: f64,
    /// The same for predicting no motion, mm.
    pub zero_motion_endpoint_mae_mm: f64,
    /// The endpoint error per ground-truth stage of the query row.
    pub endpoint_by_stage: BTreeMap<String, StageEndpoint>,
}

/// The endpoint error of the queries in one stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageEndpoint {
    /// Queries.
    pub queries: usize,
    /// Mean endpoint distance, mm.
    pub mae_mm: f64,
    /// Its 90th percentile, mm.
    pub p90_mm: f64,
}

fn group(rows: &[f32], t: usize, name: &str) -> Vec<f64> {
    let c = column(name).unwrap_or(0..0);
    rows[t * ROW_WIDTH + c.start..t * ROW_WIDTH + c.end]
        .iter()
        .map(|v| f64::from(*v))
        .collect()
}

fn p90(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * 0.9).round() as usize]
}

/// Measures `model` on the held-out queries of `report`.
pub(super) fn action_quality(
    model: &mut WrenchRef,
    data: &Dataset,
    report: &TrainReport,
    cfg: &TrainRefConfig,
) -> Result<ActionQuality> {
    let k_exec = cfg.reference.executed_steps;
    let stages = &data.manifest.stages;
    let stage_col = column("stage").map_or(0, |c| c.start);
    let q = held_queries(data, report, cfg.query_every_steps);
    let (mut err, mut zero, mut grip, mut n, mut largest) = (0.0, 0.0, 0.0, 0usize, 0.0f64);
    let (mut rot, mut rot_zero) = (0.0, 0.0);
    let (mut ends, mut zero_end) = (Vec::new(), 0.0);
    let mut by_stage: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    // The labels that answer the query's state: none after a coverage-perturbed row, none from
    // a row the learner drove (the state-relative chain's mask, for either form of target).
    let chain = WrenchRefConfig {
        targets: ChunkTargets::RelativeToState,
        ..cfg.reference.clone()
    };
    for &(e, t) in &q {
        let r = rows(data, e);
        let steps = r.len() / ROW_WIDTH;
        let (p, w, h) = inputs(data, e, t, &cfg.reference);
        let pred = model.predict(&p, &w, &h)?;
        let (measured, commanded) = (pose_at(r, t, "ee_pose"), pose_at(r, t, "ee_target"));
        let executed = model.increments(&pred.actions, &measured, &commanded);
        let mut demo: Vec<[f64; 7]> = Vec::new();
        let mask = target_mask(r, t, &chain);
        for (k, a) in executed.iter().take(k_exec).enumerate() {
            let i = t + 1 + k;
            if i >= steps || mask[k] == 0.0 {
                break;
            }
            let l = group(r, i, "label");
            let gap = |dims: std::ops::Range<usize>| {
                dims.map(|i| (a[i] - l[i]).powi(2)).sum::<f64>().sqrt()
            };
            let size =
                |dims: std::ops::Range<usize>| dims.map(|i| l[i].powi(2)).sum::<f64>().sqrt();
            err += gap(0..3);
            zero += size(0..3);
            rot += gap(3..6);
            rot_zero += size(3..6);
            grip += (a[6] - l[6]).abs();
            largest = largest.max((a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt());
            n += 1;
            demo.push(std::array::from_fn(|j| l[j]));
        }
        if demo.len() == k_exec {
            let (pe, _) = endpoint(&executed[..k_exec], &commanded);
            let (de, _) = endpoint(&demo, &commanded);
            let (c, _) = endpoint(&[], &commanded);
            let d = 1e3 * (pe - de).norm();
            ends.push(d);
            zero_end += 1e3 * (c - de).norm();
            let stage = stages
                .get(r[t * ROW_WIDTH + stage_col] as usize)
                .cloned()
                .unwrap_or_default();
            by_stage.entry(stage).or_default().push(d);
        }
    }
    let per = |v: f64| 1e3 * v / n.max(1) as f64;
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let ends_n = ends.len();
    Ok(ActionQuality {
        queries: q.len(),
        executed_steps: k_exec,
        translation_mae_mm: per(err),
        zero_motion_mae_mm: per(zero),
        rotation_mae_mrad: per(rot),
        zero_rotation_mae_mrad: per(rot_zero),
        gripper_mae_mm: per(grip),
        largest_step_mm: 1e3 * largest,
        endpoint_mae_mm: mean(&ends),
        endpoint_p90_mm: p90(&mut ends),
        zero_motion_endpoint_mae_mm: zero_end / ends_n.max(1) as f64,
        endpoint_by_stage: by_stage
            .into_iter()
            .map(|(s, mut v)| {
                let m = mean(&v);
                (
                    s,
                    StageEndpoint {
                        queries: v.len(),
                        mae_mm: m,
                        p90_mm: p90(&mut v),
                    },
                )
            })
            .collect(),
    })
}
