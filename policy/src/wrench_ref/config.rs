//! Every setting of the learned reference in one struct, saved beside its weights; the ablation
//! switches of the paper's left Table 2 and the offline baselines of Table 1 as named variants.

use crate::history::HistorySpec;
use serde::{Deserialize, Serialize};

/// How the wrench enters the model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WrenchInput {
    /// Not at all (π0.5-like).
    None,
    /// One wrench token `z_tac`, fused after the prefix encoder (the method; ForceVLA-like).
    LateToken,
    /// Every history sample as its own token inside the prefix encoder (TA-VLA-like).
    PrefixTokens,
}

/// The architecture switches.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Switches {
    /// How the wrench enters.
    pub wrench_input: WrenchInput,
    /// The wrench token sees the J-sample history (off: the current wrench alone; "w/o WHT").
    pub history: bool,
    /// Late-fusion self-attention over `[P_t; z_tac]` (off: the tokens go on unfused).
    pub fusion: bool,
    /// The soft mixture of experts after fusion (off: `F_t = H_t`; "w/o MoE").
    pub moe: bool,
    /// The zero-initialised wrench-token bypass `α·P^H(z_tac)` ("w/o Bypass").
    pub bypass: bool,
    /// Future-wrench prediction: the wrench dimensions are trained (`λ_w`) and predicted (off: the
    /// model predicts actions only and `Ŵ_ref` holds the current wrench; "w/o FWP").
    pub future_wrench: bool,
}

/// Which recorded episodes a model learns from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Demonstrations {
    /// Episodes whose outcome is `success`.
    Successful,
    /// Every episode, failures included.
    All,
}

impl Demonstrations {
    /// Whether an episode with `outcome` is used.
    pub fn admits(self, outcome: &str) -> bool {
        match self {
            Demonstrations::Successful => outcome == "success",
            Demonstrations::All => true,
        }
    }
}

/// How a chunk's actions are written as training targets and sampled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ChunkTargets {
    /// Every element is the increment of the commanded TCP target at that step, the form the robot
    /// takes. Run open loop from the commander's target, so the chunk's end is an implicit count of
    /// steps and per-step errors add up (the first models were trained this way).
    Increments,
    /// Every element is the commanded TCP target after that step relative to the TCP pose
    /// *measured* at the query (position difference, base frame; rotation vector of
    /// `R_target · R_measured⁻¹`), with the gripper absolute: the state-relative chunk of
    /// π0/openpi. At execution it is turned back into increments anchored on the measured pose
    /// and the commander's target at that query ([`super::chunk`]), so errors do not carry over
    /// from one query to the next.
    RelativeToState,
}

/// The named configurations of the paper's tables.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RefVariant {
    /// The method (Full w/o RL).
    Full,
    /// w/o the wrench-history token: the token encodes the current wrench only.
    NoWht,
    /// w/o future-wrench prediction.
    NoFwp,
    /// w/o the mixture of experts.
    NoMoe,
    /// w/o the zero-initialised bypass.
    NoBypass,
    /// π0.5-like: no wrench input, actions only.
    Pi05,
    /// TA-VLA-like: wrench history as extra prefix tokens, with future-wrench prediction.
    TaVla,
    /// ForceVLA-like: the wrench token routed through the MoE into action generation, without
    /// the late-fusion attention and the bypass; actions only.
    ForceVla,
}

impl RefVariant {
    /// Every variant: the ablations, then the baselines.
    pub const ALL: [RefVariant; 8] = [
        RefVariant::Full,
        RefVariant::NoWht,
        RefVariant::NoFwp,
        RefVariant::NoMoe,
        RefVariant::NoBypass,
        RefVariant::Pi05,
        RefVariant::TaVla,
        RefVariant::ForceVla,
    ];

    /// The name on the command line and in run directories.
    pub fn name(self) -> &'static str {
        match self {
            RefVariant::Full => "full",
            RefVariant::NoWht => "no-wht",
            RefVariant::NoFwp => "no-fwp",
            RefVariant::NoMoe => "no-moe",
            RefVariant::NoBypass => "no-bypass",
            RefVariant::Pi05 => "pi05",
            RefVariant::TaVla => "ta-vla",
            RefVariant::ForceVla => "force-vla",
        }
    }

    /// Parses [`RefVariant::name`].
    pub fn parse(name: &str) -> Option<RefVariant> {
        RefVariant::ALL.into_iter().find(|v| v.name() == name)
    }

    /// The switches of this variant.
    pub fn switches(self) -> Switches {
        let full = Switches {
            wrench_input: WrenchInput::LateToken,
            history: true,
            fusion: true,
            moe: true,
            bypass: true,
            future_wrench: true,
        };
        match self {
            RefVariant::Full => full,
            RefVariant::NoWht => Switches {
                history: false,
                ..full
            },
            RefVariant::NoFwp => Switches {
                future_wrench: false,
                ..full
            },
            RefVariant::NoMoe => Switches { moe: false, ..full },
            RefVariant::NoBypass => Switches {
                bypass: false,
                ..full
            },
            RefVariant::Pi05 => Switches {
                wrench_input: WrenchInput::None,
                history: false,
                fusion: false,
                moe: false,
                bypass: false,
                future_wrench: false,
            },
            RefVariant::TaVla => Switches {
                wrench_input: WrenchInput::PrefixTokens,
                fusion: false,
                moe: false,
                bypass: false,
                ..full
            },
            RefVariant::ForceVla => Switches {
                fusion: false,
                bypass: false,
                future_wrench: false,
                ..full
            },
        }
    }
}

/// The learned reference's sizes, flow and training settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WrenchRefConfig {
    /// The named variant the switches came from (for the record). Default full.
    pub variant: RefVariant,
    /// The architecture switches. Default: the full model's.
    pub switches: Switches,
    /// Prediction horizon H, steps. Default 50 (paper Table "key hyperparameters").
    pub horizon: usize,
    /// Wrench-history samples J. Default 10.
    pub history_len: usize,
    /// Control steps between history samples. Default 4 (J = 10 spans 2 s at 20 Hz).
    pub history_stride_steps: usize,
    /// Width of the prefix / fusion stream `d_vl`. Default 64.
    pub d_model: usize,
    /// Width of the action expert `d_ae`. Default 64.
    pub d_action: usize,
    /// Experts M of the soft MoE. Default 4.
    pub experts: usize,
    /// Self-attention + MLP blocks of the action expert over the horizon. Default 2.
    pub expert_blocks: usize,
    /// Euler steps when sampling the flow. Default 10 (as π0).
    pub flow_steps: usize,
    /// Weight of the wrench dimensions in the flow loss `λ_w`. Default 0.3 (paper).
    pub wrench_loss_weight: f32,
    /// Adam learning rate. Default 3e-4.
    pub lr: f64,
    /// Batch size. Default 128.
    pub batch_size: usize,
    /// Passes over the training episodes. Default 10.
    pub epochs: usize,
    /// Which demonstrations are imitated (and held out). Default `successful`: an episode whose
    /// outcome is a failure would teach the failure.
    pub demonstrations: Demonstrations,
    /// Share of episodes held out (the last ones). Default 0.1.
    pub holdout_fraction: f64,
    /// Use every n-th step of an episode as a training query (1 = all). Default 4: rows 50 ms
    /// apart are near-duplicates, and 4 halves an epoch against 2 (75 s on the 646-episode set).
    pub query_stride: usize,
    /// Seed of the weights, the batch order and the flow noise. Default 1.
    pub seed: u64,
    /// How chunk actions are written as targets. Default `relative-to-state` (a saved config
    /// without the field is an `increments` model).
    #[serde(default = "legacy_targets")]
    pub targets: ChunkTargets,
    /// The action expert cross-attends to the fused prefix tokens in every block, as π0.5's
    /// action expert attends to the prefix in every layer (off: the prefix reaches it only as the
    /// guidance added to its input). Default true (false for a saved config without the field).
    #[serde(default)]
    pub prefix_every_block: bool,
    /// The learning rate falls from `lr` to `lr · lr_final_fraction` along a cosine over the
    /// `epochs` (1: constant; a resume that lengthens `epochs` follows the longer schedule from
    /// where it is). Default 0.1 (1 for a saved config without the field).
    #[serde(default = "one")]
    pub lr_final_fraction: f64,
    /// Each epoch starts every episode's query rows at its own random offset below
    /// `query_stride`, so over the epochs every row is a query (off: only rows t ≡ 0 mod
    /// stride). Default true (false for a saved config without the field).
    #[serde(default)]
    pub stride_offset: bool,
    /// Steps of every chunk that run before the next query, K: where `train-ref` measures the
    /// chunk's endpoint. Default 10 (paper Table "key hyperparameters").
    #[serde(default = "default_executed_steps")]
    pub executed_steps: usize,
    /// Decay of the exponential moving average of the weights that every saved model and
    /// held-out figure uses, with the usual warm-up ([`crate::average::ema_weight`]; 0: the raw
    /// weights). Default 0.999 (0 for a saved config without the field).
    #[serde(default)]
    pub ema_decay: f64,
}

fn legacy_targets() -> ChunkTargets {
    ChunkTargets::Increments
}

fn one() -> f64 {
    1.0
}

fn default_executed_steps() -> usize {
    10
}

impl Default for WrenchRefConfig {
    fn default() -> Self {
        WrenchRefConfig {
            variant: RefVariant::Full,
            switches: RefVariant::Full.switches(),
            horizon: 50,
            history_len: HistorySpec::default().len,
            history_stride_steps: HistorySpec::default().stride_steps,
            d_model: 64,
            d_action: 64,
            experts: 4,
            expert_blocks: 2,
            flow_steps: 10,
            wrench_loss_weight: 0.3,
            lr: 3e-4,
            batch_size: 128,
            epochs: 10,
            demonstrations: Demonstrations::Successful,
            holdout_fraction: 0.1,
            query_stride: 4,
            seed: 1,
            targets: ChunkTargets::RelativeToState,
            prefix_every_block: true,
            lr_final_fraction: 0.1,
            stride_offset: true,
            executed_steps: default_executed_steps(),
            ema_decay: 0.999,
        }
    }
}

impl WrenchRefConfig {
    /// The wrench history the model reads.
    pub fn history(&self) -> HistorySpec {
        HistorySpec {
            len: self.history_len,
            stride_steps: self.history_stride_steps,
        }
    }

    /// The defaults for `variant`.
    pub fn for_variant(variant: RefVariant) -> Self {
        WrenchRefConfig {
            variant,
            switches: variant.switches(),
            ..WrenchRefConfig::default()
        }
    }

    /// Checks the sizes; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        let counts = [
            ("horizon", self.horizon),
            ("history_len", self.history_len),
            ("history_stride_steps", self.history_stride_steps),
            ("d_model", self.d_model),
            ("d_action", self.d_action),
            ("experts", self.experts),
            ("flow_steps", self.flow_steps),
            ("batch_size", self.batch_size),
            ("query_stride", self.query_stride),
            ("executed_steps", self.executed_steps),
        ];
        for (field, v) in counts {
            if v == 0 {
                return Err(format!("`{field}` must be at least 1"));
            }
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(format!("`lr` must be > 0, got {}", self.lr));
        }
        if !(self.wrench_loss_weight.is_finite() && self.wrench_loss_weight >= 0.0) {
            return Err(format!(
                "`wrench_loss_weight` must be >= 0, got {}",
                self.wrench_loss_weight
            ));
        }
        if !(self.lr_final_fraction > 0.0 && self.lr_final_fraction <= 1.0) {
            return Err(format!(
                "`lr_final_fraction` must be in (0, 1], got {}",
                self.lr_final_fraction
            ));
        }
        if !(0.0..1.0).contains(&self.ema_decay) {
            return Err(format!(
                "`ema_decay` must be in [0, 1), got {}",
                self.ema_decay
            ));
        }
        if self.executed_steps > self.horizon {
            return Err(format!(
                "`executed_steps` ({}) must not exceed `horizon` ({})",
                self.executed_steps, self.horizon
            ));
        }
        if !(0.0..1.0).contains(&self.holdout_fraction) {
            return Err(format!(
                "`holdout_fraction` must be in [0, 1), got {}",
                self.holdout_fraction
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_saved_config_without_the_new_fields_reads_as_the_first_models_form() {
        let mut v = serde_json::to_value(WrenchRefConfig::default()).unwrap();
        if let Some(m) = v.as_object_mut() {
            for f in [
                "targets",
                "prefix_every_block",
                "lr_final_fraction",
                "stride_offset",
                "executed_steps",
                "ema_decay",
            ] {
                m.remove(f);
            }
        }
        let old: WrenchRefConfig = serde_json::from_value(v).unwrap();
        assert_eq!(old.targets, ChunkTargets::Increments);
        assert!(!old.prefix_every_block && !old.stride_offset);
        assert_eq!((old.lr_final_fraction, old.executed_steps), (1.0, 10));
        assert_eq!(old.ema_decay, 0.0);
        let new = WrenchRefConfig::default();
        assert_eq!(new.targets, ChunkTargets::RelativeToState);
    }

    #[test]
    fn variants_differ_from_the_full_model_in_the_named_switch_only() {
        let full = RefVariant::Full.switches();
        assert!(!RefVariant::NoMoe.switches().moe);
        assert_eq!(
            Switches {
                moe: true,
                ..RefVariant::NoMoe.switches()
            },
            full
        );
        assert_eq!(RefVariant::Pi05.switches().wrench_input, WrenchInput::None);
        for v in RefVariant::ALL {
            assert_eq!(RefVariant::parse(v.name()), Some(v));
        }
        assert_eq!(RefVariant::parse("bogus"), None);
    }
}
