//! Training queries from a demonstration dataset, and the standardisation saved with the model.
//!
//! A query is a row `t` of an episode: the prefix state (with the instruction of the subtask the
//! row's stage belongs to, as a demonstration annotated per subtask would give it) and the wrench (current + J current-centred
//! history samples, oldest first, `history_stride_steps` apart) *seen at* row `t`, and the target
//! of the H steps after it. Rows hold what was seen after a step and the action sent at it, so the
//! action for the observation of row `t` is row `t + 1`'s label (the expert's intended action, not
//! the coverage noise), and the wrench after it is row `t + 1`'s. Targets past the episode's end
//! hold: zero motion with the last gripper command, the last wrench.

use super::chunk::relative_from_increments;
use super::config::{ChunkTargets, WrenchRefConfig};
use super::net::{ACTION_DIM, PREFIX_DIM, joint_dim, wrench_input_dim};
use crate::dataset::{Dataset, ROW_WIDTH, column, source};
use crate::history::centred;
use crate::reference::{Instruction, Perception};
use serde::{Deserialize, Serialize};
use torl_hw::types::{Pose, WRENCH_DIM};

fn cols(name: &str) -> std::ops::Range<usize> {
    // This crate's own layout; a miss is a programming error the dataset tests catch.
    column(name).unwrap_or(0..0)
}

fn row(rows: &[f32], t: usize) -> &[f32] {
    &rows[t * ROW_WIDTH..(t + 1) * ROW_WIDTH]
}

/// What the robot reports of itself at a query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Proprio {
    /// Joint angles, rad.
    pub q_rad: [f64; 6],
    /// Gripper opening, m.
    pub gripper_m: f64,
    /// TCP position (m) and quaternion `[x, y, z, w]`.
    pub ee_pose: [f64; 7],
}

/// The prefix in [`PREFIX_GROUPS`](super::net::PREFIX_GROUPS) order: proprioception, the cup's and
/// the egg's positions minus the TCP's, the cup's and the egg's poses, the latch angle, and the
/// instruction one-hot. Training rows and live queries both go through here.
pub fn assemble_prefix(robot: &Proprio, seen: &Perception) -> [f32; PREFIX_DIM] {
    let relative = |pose: [f64; 7]| (0..3).map(move |i| pose[i] - robot.ee_pose[i]);
    let mut one_hot = [0.0f64; 3];
    one_hot[seen.instruction.index()] = 1.0;
    let values = robot
        .q_rad
        .iter()
        .copied()
        .chain(std::iter::once(robot.gripper_m))
        .chain(robot.ee_pose)
        .chain(relative(seen.cup_pose))
        .chain(relative(seen.egg_pose))
        .chain(seen.cup_pose)
        .chain(seen.egg_pose)
        .chain(std::iter::once(seen.latch_angle_rad))
        .chain(one_hot);
    let mut p = [0.0f32; PREFIX_DIM];
    p.iter_mut().zip(values).for_each(|(o, v)| *o = v as f32);
    p
}

/// The prefix of row `t` with `instruction` ([`assemble_prefix`]).
pub fn prefix_of(rows: &[f32], t: usize, instruction: Instruction) -> [f32; PREFIX_DIM] {
    let r = row(rows, t);
    let get = |name: &str| r[cols(name)].iter().map(|v| f64::from(*v));
    let fill =
        |name: &str, out: &mut [f64]| out.iter_mut().zip(get(name)).for_each(|(o, v)| *o = v);
    let mut robot = Proprio {
        q_rad: [0.0; 6],
        gripper_m: 0.0,
        ee_pose: [0.0; 7],
    };
    fill("q_rad", &mut robot.q_rad);
    fill("gripper_m", std::slice::from_mut(&mut robot.gripper_m));
    fill("ee_pose", &mut robot.ee_pose);
    let mut seen = Perception {
        instruction,
        ..Perception::default()
    };
    fill("cup_pose", &mut seen.cup_pose);
    fill("egg_pose", &mut seen.egg_pose);
    fill(
        "latch_angle_rad",
        std::slice::from_mut(&mut seen.latch_angle_rad),
    );
    assemble_prefix(&robot, &seen)
}

/// The instruction of every row of an episode: the subtask its stage label belongs to (an outcome
/// row keeps the subtask before it; rows before the first stage take the first one's).
pub fn instructions(data: &Dataset, episode: usize) -> Vec<Instruction> {
    let stage = cols("stage").start;
    let vocab: Vec<Option<Instruction>> = data
        .manifest
        .stage_labels()
        .into_iter()
        .map(|s| s.map(|s| s.subtask))
        .collect();
    let rows = &data.episodes[episode];
    let labels: Vec<Option<Instruction>> = rows
        .chunks_exact(ROW_WIDTH)
        .map(|r| vocab.get(r[stage] as usize).copied().flatten())
        .collect();
    let first = labels.iter().flatten().next().copied().unwrap_or_default();
    let mut last = first;
    labels
        .into_iter()
        .map(|l| {
            if let Some(i) = l {
                last = i;
            }
            last
        })
        .collect()
}

/// The wrench input of row `t`: the current wrench, then the J history samples minus it, oldest
/// first (samples before the episode's start repeat its first row).
pub fn wrench_of(rows: &[f32], t: usize, cfg: &WrenchRefConfig) -> Vec<f32> {
    let w = cols("wrench");
    let at = |i: usize| -> [f64; WRENCH_DIM] {
        std::array::from_fn(|j| f64::from(row(rows, i)[w.start + j]))
    };
    centred(&at(t), &cfg.history().of_recorded(t, at))
}

/// The pose in column group `name` (`ee_pose`, `ee_target`, …) of row `t`.
pub fn pose_at(rows: &[f32], t: usize, name: &str) -> Pose {
    let v = &row(rows, t)[cols(name)];
    let f = |i: usize| f64::from(v.get(i).copied().unwrap_or(0.0));
    let q = [f(3), f(4), f(5), f(6)];
    // A row without the column (all zeros) reads as the identity rotation.
    let q = if q.iter().all(|x| *x == 0.0) {
        [0.0, 0.0, 0.0, 1.0]
    } else {
        q
    };
    Pose {
        position_m: [f(0), f(1), f(2)],
        quaternion_xyzw: q,
    }
}

/// The target of row `t`: H rows of `[action (7), wrench residual (12, with future-wrench
/// prediction)]`, the action in the model's [`ChunkTargets`] form: the labels (the expert's
/// increments) themselves, or the commanded targets they lead to from the row's commander
/// target, relative to its measured TCP pose ([`relative_from_increments`]).
pub fn target_of(rows: &[f32], t: usize, cfg: &WrenchRefConfig) -> Vec<f32> {
    let n = rows.len() / ROW_WIDTH;
    let (label, w) = (cols("label"), cols("wrench"));
    let now = &row(rows, t)[w.clone()];
    let y = joint_dim(&cfg.switches);
    let last = row(rows, n - 1);
    let mut labels: Vec<[f64; ACTION_DIM]> = Vec::with_capacity(cfg.horizon);
    let mut wrenches: Vec<&[f32]> = Vec::with_capacity(cfg.horizon);
    for k in 0..cfg.horizon {
        let i = t + 1 + k;
        if i < n {
            let r = row(rows, i);
            labels.push(std::array::from_fn(|j| f64::from(r[label.start + j])));
            wrenches.push(&r[w.clone()]);
        } else {
            let mut hold = [0.0; ACTION_DIM];
            hold[ACTION_DIM - 1] = f64::from(last[label.clone()][ACTION_DIM - 1]);
            labels.push(hold);
            wrenches.push(&last[w.clone()]);
        }
    }
    let actions = match cfg.targets {
        ChunkTargets::Increments => labels,
        ChunkTargets::RelativeToState => relative_from_increments(
            &labels,
            &pose_at(rows, t, "ee_pose"),
            &pose_at(rows, t, "ee_target"),
        ),
    };
    let mut out = Vec::with_capacity(cfg.horizon * y);
    for (a, wrench) in actions.iter().zip(wrenches) {
        out.extend(a.iter().map(|v| *v as f32));
        if cfg.switches.future_wrench {
            out.extend(wrench.iter().zip(now).map(|(a, c)| a - c));
        }
    }
    debug_assert_eq!(out.len(), cfg.horizon * y);
    out
}

/// Which of row `t`'s H target steps are trained (1) or masked (0). A state-relative target
/// chains the expert's labels, which hold only up to a coverage-perturbed step: after one the
/// expert plans from the perturbed target, so the chain no longer says where it commands. Steps
/// after the first perturbed row are masked; increments (each label on its own) never are. A row
/// the learner drove (`source` = [`source::LEARNER`], a DAgger collection) has no label at all:
/// its own step and every later one are masked, whatever the targets.
pub fn target_mask(rows: &[f32], t: usize, cfg: &WrenchRefConfig) -> Vec<f32> {
    let mut mask = vec![1.0; cfg.horizon];
    let n = rows.len() / ROW_WIDTH;
    let src = cols("source").start;
    // Step k (0-based) is row t + 1 + k.
    let learner = (t + 1..n.min(t + 1 + cfg.horizon))
        .find(|i| row(rows, *i)[src] == source::LEARNER)
        .map(|i| i - t - 1);
    let perturbed = match cfg.targets {
        ChunkTargets::Increments => None,
        ChunkTargets::RelativeToState => {
            let (action, label) = (cols("action"), cols("label"));
            // It holds while rows t + 1 ..= t + k ran as labelled.
            (t + 1..n.min(t + cfg.horizon))
                .find(|i| {
                    let r = row(rows, *i);
                    r[action.clone()] != r[label.clone()]
                })
                .map(|i| i - t)
        }
    };
    if let Some(first) = learner.into_iter().chain(perturbed).min() {
        mask.iter_mut().skip(first).for_each(|m| *m = 0.0);
    }
    mask
}

/// Whether an episode ended with the learner driving (`source::LEARNER`, a DAgger collection):
/// its failure is then the learner's, and the expert's rows before it are sound demonstrations
/// (the learner's own are masked), so a trainer keeps the episode whatever its outcome.
pub fn learner_failed(rows: &[f32]) -> bool {
    let src = cols("source").start;
    let n = rows.len() / ROW_WIDTH;
    n > 0 && row(rows, n - 1)[src] == source::LEARNER
}

/// Values per standardised target group: one horizon step (shared moments over the horizon) for
/// increments, the whole chunk (moments per step and dimension) for state-relative targets,
/// whose spread grows along the horizon.
pub fn target_width(cfg: &WrenchRefConfig) -> usize {
    match cfg.targets {
        ChunkTargets::Increments => joint_dim(&cfg.switches),
        ChunkTargets::RelativeToState => cfg.horizon * joint_dim(&cfg.switches),
    }
}

/// Deviations at or below this count as a constant dimension.
const CONSTANT_STD: f32 = 1e-6;

/// Per-dimension mean and standard deviation. A constant dimension (deviation at most 1e-6 in its
/// unit, e.g. the roll and pitch the expert never commands) standardises to exactly 0 and restores
/// to its mean, whatever the network puts there: with a unit deviation instead, the flow's error
/// on a target that is always 0 came out as radians of roll per step. A nearly constant one (the
/// servo's sub-milliradian tracking error in a state-relative rotation) is divided by at most
/// `floor`, so its noise is not blown up to unit variance and weighed like a motion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Moments {
    /// Means.
    pub mean: Vec<f32>,
    /// Standard deviations.
    pub std: Vec<f32>,
    /// Smallest deviation divided by (in the dimension's unit: m, rad, N, …); 0 in models saved
    /// before it existed.
    #[serde(default)]
    pub floor: f32,
}

/// The [`Moments::floor`] of new models: 1 mm, 1 mrad, 1 mN.
pub const STD_FLOOR: f32 = 1e-3;

impl Moments {
    /// The moments of rows of `width` values.
    pub fn of(values: &[f32], width: usize) -> Moments {
        let n = (values.len() / width.max(1)).max(1) as f64;
        let mut mean = vec![0.0f64; width];
        let mut sq = vec![0.0f64; width];
        for r in values.chunks_exact(width) {
            for (j, v) in r.iter().enumerate() {
                mean[j] += f64::from(*v);
                sq[j] += f64::from(*v) * f64::from(*v);
            }
        }
        let mean: Vec<f64> = mean.iter().map(|m| m / n).collect();
        let std = sq
            .iter()
            .zip(&mean)
            .map(|(s, m)| (s / n - m * m).max(0.0).sqrt() as f32)
            .collect();
        Moments {
            mean: mean.iter().map(|m| *m as f32).collect(),
            std,
            floor: STD_FLOOR,
        }
    }

    /// `(x − mean) / std`, in place, for rows of this width (0 in a constant dimension).
    pub fn standardise(&self, x: &mut [f32]) {
        let w = self.mean.len();
        for r in x.chunks_exact_mut(w) {
            for (j, v) in r.iter_mut().enumerate() {
                *v = if self.std[j] > CONSTANT_STD {
                    (*v - self.mean[j]) / self.std[j].max(self.floor)
                } else {
                    0.0
                };
            }
        }
    }

    /// `x · std + mean`, in place (the mean in a constant dimension).
    pub fn restore(&self, x: &mut [f32]) {
        let w = self.mean.len();
        for r in x.chunks_exact_mut(w) {
            for (j, v) in r.iter_mut().enumerate() {
                *v = if self.std[j] > CONSTANT_STD {
                    *v * self.std[j].max(self.floor) + self.mean[j]
                } else {
                    self.mean[j]
                };
            }
        }
    }
}

/// The standardisation of a model's inputs and targets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Standardisation {
    /// Prefix values.
    pub prefix: Moments,
    /// Wrench input values (current, then residuals).
    pub wrench: Moments,
    /// Target values per [`target_width`] group.
    pub target: Moments,
}

/// The queries of some episodes: `(episode, row)` pairs.
pub fn queries(data: &Dataset, episodes: &[usize], stride: usize) -> Vec<(usize, usize)> {
    episodes
        .iter()
        .flat_map(|&e| {
            let n = data.episodes[e].len() / ROW_WIDTH;
            // The last row has no action after it.
            (0..n.saturating_sub(1))
                .step_by(stride.max(1))
                .map(move |t| (e, t))
        })
        .collect()
}

/// The standardisation of `queries`.
pub fn standardisation(
    data: &Dataset,
    queries: &[(usize, usize)],
    cfg: &WrenchRefConfig,
) -> Standardisation {
    let (mut p, mut w, mut y) = (Vec::new(), Vec::new(), Vec::new());
    let instr: Vec<Vec<Instruction>> = (0..data.episodes.len())
        .map(|e| instructions(data, e))
        .collect();
    for &(e, t) in queries {
        let rows = &data.episodes[e];
        p.extend(prefix_of(rows, t, instr[e][t]));
        w.extend(wrench_of(rows, t, cfg));
        y.extend(target_of(rows, t, cfg));
    }
    Standardisation {
        prefix: Moments::of(&p, PREFIX_DIM),
        wrench: Moments::of(&w, wrench_input_dim(cfg)),
        target: Moments::of(&y, target_width(cfg)),
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn rows(n: usize) -> Vec<f32> {
        let mut r = vec![0.0; n * ROW_WIDTH];
        for t in 0..n {
            let row = &mut r[t * ROW_WIDTH..(t + 1) * ROW_WIDTH];
            row[cols("wrench")].iter_mut().for_each(|v| *v = t as f32);
            row[cols("label")]
                .iter_mut()
                .for_each(|v| *v = 10.0 + t as f32);
        }
        r
    }

    #[test]
    fn targets_are_the_next_actions_and_wrench_residuals_then_hold() {
        let cfg = WrenchRefConfig {
            horizon: 4,
            targets: ChunkTargets::Increments,
            ..WrenchRefConfig::default()
        };
        let r = rows(4);
        let y = target_of(&r, 1, &cfg);
        assert_eq!(y.len(), 4 * 19);
        assert_eq!(&y[0..7], &[12.0; 7], "the action for row 1 is row 2's");
        assert_eq!(&y[7..19], &[1.0; 12], "row 2's wrench minus row 1's");
        assert_eq!(&y[19..26], &[13.0; 7]);
        // Past the end (row 4 does not exist): no motion, the last gripper, the last wrench.
        assert_eq!(&y[38..44], &[0.0; 6]);
        assert_eq!(y[44], 13.0);
        assert_eq!(&y[45..57], &[2.0; 12]);
    }

    fn put(r: &mut [f32], t: usize, name: &str, v: &[f32]) {
        r[t * ROW_WIDTH + cols(name).start..][..v.len()].copy_from_slice(v);
    }

    #[test]
    fn relative_targets_are_the_commanded_chain_from_the_commander_seen_from_the_measured_pose() {
        let cfg = WrenchRefConfig {
            horizon: 3,
            ..WrenchRefConfig::default()
        };
        let mut r = vec![0.0; 4 * ROW_WIDTH];
        for t in 0..4 {
            put(
                &mut r,
                t,
                "label",
                &[0.001, 0.0, -0.002, 0.0, 0.0, 0.0, 0.03],
            );
            put(
                &mut r,
                t,
                "action",
                &[0.001, 0.0, -0.002, 0.0, 0.0, 0.0, 0.03],
            );
        }
        put(&mut r, 0, "ee_pose", &[0.3, 0.0, 0.2, 0.0, 0.0, 0.0, 1.0]);
        // The commander sits 5 mm below the measured TCP (pressing on something).
        put(
            &mut r,
            0,
            "ee_target",
            &[0.3, 0.0, 0.195, 0.0, 0.0, 0.0, 1.0],
        );
        let y = target_of(&r, 0, &cfg);
        let j = joint_dim(&cfg.switches);
        let z: Vec<f32> = (0..3).map(|k| y[k * j + 2]).collect();
        for (got, want) in z.iter().zip([-0.007f32, -0.009, -0.011]) {
            assert!((got - want).abs() < 1e-6, "{z:?}");
        }
        assert!((y[0] - 0.001).abs() < 1e-6 && (y[j] - 0.002).abs() < 1e-6);
        // Past the episode's end the target holds: rows 1..3 exist, row 4 does not.
        let past = target_of(&r, 1, &cfg);
        assert_eq!(past[2 * j + 2], past[j + 2]);
    }

    #[test]
    fn relative_target_steps_after_a_perturbed_row_are_masked() {
        let cfg = WrenchRefConfig {
            horizon: 5,
            ..WrenchRefConfig::default()
        };
        let mut r = vec![0.0; 8 * ROW_WIDTH];
        put(&mut r, 3, "action", &[0.004]);
        assert_eq!(target_mask(&r, 0, &cfg), vec![1.0, 1.0, 1.0, 0.0, 0.0]);
        assert_eq!(
            target_mask(&r, 3, &cfg),
            vec![1.0; 5],
            "its own row is the anchor"
        );
        let inc = WrenchRefConfig {
            targets: ChunkTargets::Increments,
            ..cfg
        };
        assert_eq!(target_mask(&r, 0, &inc), vec![1.0; 5]);
    }

    #[test]
    fn a_row_the_learner_drove_is_masked_from_its_own_step_on_in_either_form() {
        let cfg = WrenchRefConfig {
            horizon: 5,
            ..WrenchRefConfig::default()
        };
        let mut r = vec![0.0; 8 * ROW_WIDTH];
        // Rows 3 and 4: the learner drove (its action is its own label, so nothing is perturbed).
        put(&mut r, 3, "source", &[source::LEARNER]);
        put(&mut r, 4, "source", &[source::LEARNER]);
        assert_eq!(target_mask(&r, 0, &cfg), vec![1.0, 1.0, 0.0, 0.0, 0.0]);
        assert_eq!(target_mask(&r, 2, &cfg), vec![0.0; 5]);
        assert_eq!(
            target_mask(&r, 4, &cfg),
            vec![1.0; 5],
            "the expert's rows after it"
        );
        let inc = WrenchRefConfig {
            targets: ChunkTargets::Increments,
            ..cfg
        };
        assert_eq!(target_mask(&r, 0, &inc), vec![1.0, 1.0, 0.0, 0.0, 0.0]);
        assert!(!learner_failed(&r), "the expert drove last");
        put(&mut r, 7, "source", &[source::LEARNER]);
        assert!(learner_failed(&r));
    }

    #[test]
    fn history_is_current_centred_oldest_first_and_repeats_the_first_row() {
        let cfg = WrenchRefConfig {
            history_len: 3,
            history_stride_steps: 2,
            ..WrenchRefConfig::default()
        };
        let w = wrench_of(&rows(10), 5, &cfg);
        assert_eq!(w.len(), 12 * 4);
        assert_eq!(w[0], 5.0, "the current wrench first");
        // Rows 5 − 6 → 0 (clamped), 5 − 4 = 1, 5 − 2 = 3, minus the current 5.
        assert_eq!([w[12], w[24], w[36]], [-5.0, -4.0, -2.0]);
    }

    #[test]
    fn moments_standardise_and_restore() {
        let x = vec![1.0, 5.0, 3.0, 5.0];
        let m = Moments::of(&x, 2);
        assert_eq!(m.mean, vec![2.0, 5.0]);
        assert_eq!(m.std, vec![1.0, 0.0]);
        let mut y = x.clone();
        m.standardise(&mut y);
        assert_eq!(y, vec![-1.0, 0.0, 1.0, 0.0]);
        m.restore(&mut y);
        assert_eq!(y, x);
    }

    #[test]
    fn every_row_is_instructed_with_its_stages_subtask_and_outcomes_keep_the_last() {
        use crate::dataset::Manifest;
        let stages = ["cup/insert", "success", "latch/grip"]
            .map(String::from)
            .to_vec();
        let mut r = rows(4);
        let s = cols("stage").start;
        for (t, label) in [1.0, 0.0, 1.0, 2.0].iter().enumerate() {
            r[t * ROW_WIDTH + s] = *label;
        }
        let data = Dataset {
            manifest: Manifest {
                format_version: crate::dataset::FORMAT_VERSION,
                columns: crate::dataset::column_names(),
                stages,
                planned_episodes: 1,
                episodes: Vec::new(),
                complete: true,
            },
            episodes: vec![r.clone()],
        };
        let i = instructions(&data, 0);
        assert_eq!(
            i,
            vec![
                Instruction::Cup,
                Instruction::Cup,
                Instruction::Cup,
                Instruction::Latch
            ],
            "the leading outcome row takes the first stage's subtask"
        );
        let p = prefix_of(&r, 3, Instruction::Latch);
        assert_eq!(&p[PREFIX_DIM - 3..], &[0.0, 1.0, 0.0]);
    }

    #[test]
    fn the_prefix_holds_the_objects_relative_to_the_tcp_in_group_order() {
        let robot = Proprio {
            q_rad: [0.1, 0.2, 0.3, 0.4, 0.5, 0.6],
            gripper_m: 0.03,
            ee_pose: [0.3, -0.1, 0.2, 0.0, 1.0, 0.0, 0.0],
        };
        let seen = Perception {
            instruction: Instruction::Egg,
            cup_pose: [0.25, 0.1, 0.05, 0.0, 0.0, 0.0, 1.0],
            egg_pose: [0.4, -0.2, 0.03, 0.0, 0.0, 0.0, 1.0],
            latch_angle_rad: 0.7,
        };
        let p = assemble_prefix(&robot, &seen);
        let groups: Vec<&[f32]> = {
            let mut at = 0;
            super::super::net::PREFIX_GROUPS
                .iter()
                .map(|w| {
                    at += w;
                    &p[at - w..at]
                })
                .collect()
        };
        assert_eq!(groups[0][6], 0.03);
        assert_eq!(groups[0][7..10], [0.3, -0.1, 0.2]);
        let want = [-0.05f32, 0.2, -0.15, 0.1, -0.1, -0.17];
        for (g, w) in groups[1].iter().zip(want) {
            assert!((g - w).abs() < 1e-6, "{:?}", groups[1]);
        }
        assert_eq!(groups[2][..3], [0.25, 0.1, 0.05]);
        assert_eq!(groups[4], [0.7]);
        assert_eq!(groups[5], [0.0, 0.0, 1.0]);
    }

    #[test]
    fn a_nearly_constant_dimension_is_divided_by_the_floor_not_blown_up() {
        let m = Moments::of(&[0.0, 2e-4, 0.0, 2e-4], 1);
        let mut x = [2e-4f32];
        m.standardise(&mut x);
        assert!(
            (x[0] - 0.1).abs() < 1e-4,
            "{x:?}: 0.1 mrad over a 1 mrad floor"
        );
        m.restore(&mut x);
        assert!((x[0] - 2e-4).abs() < 1e-7);
    }

    #[test]
    fn a_constant_dimension_restores_to_its_mean_whatever_the_network_says() {
        let values = [1.0f32, 0.0, 3.0, 0.0, 5.0, 0.0];
        let m = Moments::of(&values, 2);
        assert_eq!((m.mean[1], m.std[1]), (0.0, 0.0));
        let mut x = [3.0f32, 7.0];
        m.standardise(&mut x);
        assert_eq!(x, [0.0, 0.0], "{:?}", m);
        let mut y = [1.0f32, 0.4];
        m.restore(&mut y);
        assert!((y[0] - (3.0 + m.std[0])).abs() < 1e-6);
        assert_eq!(y[1], 0.0, "a constant target leaks the network's output");
    }
}
