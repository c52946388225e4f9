//! LeRobotDataset v3.0, both ways (docs/lerobot.md): `torl export lerobot` writes a torl dataset
//! (demonstrations from `torl collect`, or an adaptation run's rollouts) as a LeRobot v3 directory
//! that the `lerobot` package opens from its local root, and [`import`] reads such a directory back
//! into a torl [`Dataset`](torl_policy::dataset::Dataset), so that a dataset recorded elsewhere in LeRobot's layout trains the
//! stage estimator and the reference (`--dataset` of `train-stage` and `train-ref` takes either).
//!
//! The mapping between a torl row ([`torl_policy::dataset::COLUMNS`]) and a LeRobot frame is one
//! table, [`FEATURES`]: each LeRobot feature is a run of torl column groups. Export and import both
//! read it, so what one writes the other reads back value for value (every value is an `f32` on
//! both sides).

pub mod export;
pub mod import;
pub mod table;

use torl_policy::dataset::column;

/// The LeRobot dataset format version written and read.
pub const CODEBASE_VERSION: &str = "v3.0";

/// The `robot_type` written into `meta/info.json`.
pub const ROBOT_TYPE: &str = "agilex_piper";

/// How one LeRobot feature is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dtype {
    /// `float32` (a vector of the groups' widths).
    F32,
    /// `int64`, one value (an index stored as a float in torl).
    I64,
    /// `bool`, one value (a 0/1 flag in torl).
    Bool,
}

impl Dtype {
    /// The name `meta/info.json` gives it.
    pub fn name(self) -> &'static str {
        match self {
            Dtype::F32 => "float32",
            Dtype::I64 => "int64",
            Dtype::Bool => "bool",
        }
    }
}

/// A LeRobot feature made of torl column groups.
#[derive(Debug, Clone, Copy)]
pub struct Feature {
    /// The feature's key (LeRobot's names where it has a convention: `observation.state`, `action`).
    pub key: &'static str,
    /// Its storage.
    pub dtype: Dtype,
    /// The torl column groups it holds, in order.
    pub groups: &'static [&'static str],
    /// Whether an imported dataset must have it (the others read as zeros when absent: a rig's
    /// dataset has no object poses, for instance).
    pub required: bool,
}

/// Every torl column group but `step` (the frame index + 1), as LeRobot features.
pub const FEATURES: [Feature; 13] = [
    Feature {
        key: "observation.state",
        dtype: Dtype::F32,
        groups: &["q_rad", "gripper_m"],
        required: true,
    },
    Feature {
        key: "observation.ee_pose",
        dtype: Dtype::F32,
        groups: &["ee_pose"],
        required: true,
    },
    Feature {
        key: "commander.ee_target",
        dtype: Dtype::F32,
        groups: &["ee_target"],
        required: false,
    },
    Feature {
        key: "observation.wrench",
        dtype: Dtype::F32,
        groups: &["wrench"],
        required: true,
    },
    Feature {
        key: "wrench.valid",
        dtype: Dtype::Bool,
        groups: &["wrench_valid"],
        required: true,
    },
    Feature {
        key: "wrench.stamp_s",
        dtype: Dtype::F32,
        groups: &["wrench_stamp_s"],
        required: false,
    },
    Feature {
        key: "robot.time_s",
        dtype: Dtype::F32,
        groups: &["t_s"],
        required: false,
    },
    Feature {
        key: "observation.environment_state",
        dtype: Dtype::F32,
        groups: &[
            "cup_pose",
            "egg_pose",
            "latch_angle_rad",
            "latch_locked",
            "egg_broken",
        ],
        required: false,
    },
    Feature {
        key: "action",
        dtype: Dtype::F32,
        groups: &["action"],
        required: true,
    },
    Feature {
        key: "reference.action",
        dtype: Dtype::F32,
        groups: &["label"],
        required: true,
    },
    Feature {
        key: "control_source",
        dtype: Dtype::I64,
        groups: &["source"],
        required: false,
    },
    Feature {
        key: "subtask_index",
        dtype: Dtype::I64,
        groups: &["stage"],
        required: true,
    },
    // Written from the outcome, not from a column; listed so that the table is the whole frame.
    Feature {
        key: "next.reward",
        dtype: Dtype::F32,
        groups: &[],
        required: false,
    },
];

/// Frame features that are not torl columns: the episode's end (from its outcome) and LeRobot's own
/// indices.
pub const DERIVED: [(&str, Dtype); 7] = [
    ("next.done", Dtype::Bool),
    ("next.success", Dtype::Bool),
    ("timestamp", Dtype::F32),
    ("frame_index", Dtype::I64),
    ("episode_index", Dtype::I64),
    ("index", Dtype::I64),
    ("task_index", Dtype::I64),
];

/// The names of a column group's values, with units (LeRobot's `names`).
pub fn group_names(group: &str) -> Vec<String> {
    let pose = |p: &str| {
        ["x_m", "y_m", "z_m", "qx", "qy", "qz", "qw"]
            .iter()
            .map(|n| format!("{p}{n}"))
            .collect::<Vec<_>>()
    };
    let action = || {
        [
            "dx_m",
            "dy_m",
            "dz_m",
            "rx_rad",
            "ry_rad",
            "rz_rad",
            "gripper_m",
        ]
        .iter()
        .map(|n| (*n).to_owned())
        .collect::<Vec<_>>()
    };
    match group {
        "q_rad" => (1..=6).map(|j| format!("joint{j}_rad")).collect(),
        "ee_pose" | "ee_target" => pose(""),
        "cup_pose" => pose("cup."),
        "egg_pose" => pose("egg."),
        "wrench" => ["left", "right"]
            .iter()
            .flat_map(|pad| {
                ["fx_n", "fy_n", "fz_n", "tx_nm", "ty_nm", "tz_nm"]
                    .iter()
                    .map(move |c| format!("{pad}.{c}"))
            })
            .collect(),
        "action" | "label" => action(),
        "source" => vec!["human".into()],
        other => vec![other.to_owned()],
    }
}

/// The width of a feature: the sum of its groups' widths (1 for a derived one).
pub fn width(f: &Feature) -> usize {
    let w: usize = f
        .groups
        .iter()
        .map(|g| column(g).map_or(0, |r| r.len()))
        .sum();
    w.max(1)
}

/// The feature's value names.
pub fn names(f: &Feature) -> Vec<String> {
    if f.groups.is_empty() {
        return vec![f.key.to_owned()];
    }
    f.groups.iter().flat_map(|g| group_names(g)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use torl_policy::dataset::COLUMNS;

    /// Every torl column group but `step` sits in exactly one feature, so an export loses nothing.
    #[test]
    fn every_column_group_but_the_step_is_in_one_feature() {
        for (group, w) in COLUMNS {
            let holders = FEATURES
                .iter()
                .filter(|f| f.groups.contains(&group))
                .count();
            let expected = usize::from(group != "step");
            assert_eq!(holders, expected, "column group `{group}`");
            if group != "step" {
                assert_eq!(group_names(group).len(), w, "names of `{group}`");
            }
        }
    }
}
