//! Every setting of an online-adaptation run in one struct (cleanrl style), saved as `config.json`
//! before anything runs and compared on `--resume`. Defaults are the paper's (Appendix A.3, Table
//! "Key hyperparameters") where it gives one, and documented choices of this testbed otherwise.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use torl_policy::history::HistorySpec;
use torl_rl::background::Schedule;
use torl_rl::context::{ActionScale, ContextLayout, WrenchContext};
use torl_rl::refiner::{IcMode, RefinerConfig};
use torl_rl::routing::GateConfig;
use torl_sim::expert::ExpertConfig;
use torl_sim::operator::OperatorConfig;
use torl_sim::reference::ReferenceConfig;
use torl_sim::scene::merge_toml;
use torl_sim::task::{ContactWindow, Task};

/// The online-adaptation variants of the paper's right Table 2.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    /// The method: wrench context and the intervention-censored critic.
    Full,
    /// No Q_ic and no IC hinge (the task critic alone).
    NoIc,
    /// No measured or predicted wrench in the refiner's context.
    NoWrench,
    /// RLT: neither wrench context nor the IC critic.
    Rlt,
    /// The reference alone: no refinement (the "w/o RL" row).
    RefOnly,
}

impl Variant {
    /// The name used on the command line and in run directories.
    pub fn name(self) -> &'static str {
        match self {
            Variant::Full => "full",
            Variant::NoIc => "no-ic",
            Variant::NoWrench => "no-wrench",
            Variant::Rlt => "rlt",
            Variant::RefOnly => "ref-only",
        }
    }

    /// Every variant, in the paper's order.
    pub const ALL: [Variant; 5] = [
        Variant::Full,
        Variant::NoIc,
        Variant::NoWrench,
        Variant::Rlt,
        Variant::RefOnly,
    ];

    /// Whether the refiner learns at all.
    pub fn learns(self) -> bool {
        self != Variant::RefOnly
    }

    /// Whether the refiner sees the wrench groups.
    pub fn wrench(self) -> WrenchContext {
        match self {
            Variant::Full | Variant::NoIc | Variant::RefOnly => WrenchContext::On,
            Variant::NoWrench | Variant::Rlt => WrenchContext::Off,
        }
    }

    /// Whether the IC critics are trained and used.
    pub fn ic(self) -> IcMode {
        match self {
            Variant::Full | Variant::NoWrench | Variant::RefOnly => IcMode::On,
            Variant::NoIc | Variant::Rlt => IcMode::Off,
        }
    }
}

/// The contact window being adapted: one stage-specific refiner, met in the episodes of its
/// subtask (paper Appendix A.3, "Key hyperparameters" and "Real-robot data budget").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Window {
    /// Cup insertion (`cup/insert`), 3/3-layer refiner, Cup episodes.
    Cup,
    /// Latch engagement and locking (`latch/flip`, `latch/lock`), 4/4-layer refiner, Latch episodes.
    Latch,
    /// Egg grasping (`egg/grasp`), 3/3-layer refiner, Egg episodes.
    EggGrasp,
    /// Egg placement (`egg/place`), 3/3-layer refiner, Egg episodes.
    EggPlace,
}

impl Window {
    /// Every window this testbed refines, in the full task's order.
    pub const ALL: [Window; 4] = [
        Window::Cup,
        Window::Latch,
        Window::EggGrasp,
        Window::EggPlace,
    ];

    /// The name used on the command line and in run directories.
    pub fn name(self) -> &'static str {
        match self {
            Window::Cup => "cup",
            Window::Latch => "latch",
            Window::EggGrasp => "egg-grasp",
            Window::EggPlace => "egg-place",
        }
    }

    /// The ground-truth stages this window's refiner drives.
    pub fn contact_window(self) -> ContactWindow {
        match self {
            Window::Cup => ContactWindow::CupInsert,
            Window::Latch => ContactWindow::Latch,
            Window::EggGrasp => ContactWindow::EggGrasp,
            Window::EggPlace => ContactWindow::EggPlace,
        }
    }

    /// The window of a ground-truth contact window.
    pub fn of(window: ContactWindow) -> Window {
        match window {
            ContactWindow::CupInsert => Window::Cup,
            ContactWindow::Latch => Window::Latch,
            ContactWindow::EggGrasp => Window::EggGrasp,
            ContactWindow::EggPlace => Window::EggPlace,
        }
    }

    /// The task whose episodes adapt this window (the whole subtask runs; only the window's
    /// chunks are refined).
    pub fn task(self) -> Task {
        match self {
            Window::Cup => Task::Cup,
            Window::Latch => Task::Latch,
            Window::EggGrasp | Window::EggPlace => Task::Egg,
        }
    }

    /// The paper's online budget of this window, simulated robot minutes: 23.5 (cup), 40.3
    /// (latch), 29.2 (egg grasp), 27.8 (egg place).
    pub fn budget_min(self) -> f64 {
        match self {
            Window::Cup => 23.5,
            Window::Latch => 40.3,
            Window::EggGrasp => 29.2,
            Window::EggPlace => 27.8,
        }
    }

    /// Hidden layers of the actor and of each critic: 4 for the latch, 3 for the others.
    pub fn layers(self) -> usize {
        match self {
            Window::Latch => 4,
            Window::Cup | Window::EggGrasp | Window::EggPlace => 3,
        }
    }

    /// The action normalisation of this window's refiner: `torl action-scale --stage W` on the
    /// expert's demonstrations (`torl collect --task T --episodes 30 --seed 1`), i.e. the
    /// reference's per-step extent in the window (and the chunk that runs past it) × 1.5, floored at 5%, capped at the
    /// safety-limit scale and the gripper range cut to the stroke ([`torl_rl::scale_fit`], docs/design.md §4.3.2).
    pub fn action_scale(self) -> ActionScale {
        let (translation_m, rotation_rad, gripper_centre_m, gripper_half_range_m) = match self {
            Window::Cup => (0.0045, 0.017_945_5, 0.051_875, 0.018_125),
            Window::Latch => (0.0045, 0.075, 0.035_25, 0.034_75),
            Window::EggGrasp => (0.008_763_09, 0.018_710_2, 0.051_875, 0.018_125),
            Window::EggPlace => (0.0045, 0.015_189_3, 0.051_875, 0.018_125),
        };
        ActionScale {
            translation_m,
            rotation_rad,
            gripper_centre_m,
            gripper_half_range_m,
        }
    }

    /// The shift preset this window meets by default, under which the reference is imperfect for
    /// a physical reason (docs/design.md §4.6): a mis-registered cup holder, eggs that vary in
    /// size, a worn keeper, a mis-registered egg nest.
    pub fn shift(self) -> &'static str {
        match self {
            Window::Cup => "misregistered_holder",
            Window::Latch => "worn_keeper",
            Window::EggGrasp => "varied_eggs",
            Window::EggPlace => "misregistered_nest",
        }
    }
}

/// The units the behaviour-cloning error is measured in (docs/design.md §4.3.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BcUnits {
    /// The window's own action scale: the actor's normalised units (scenarios W2, W3). A finer
    /// scale then weighs BC more against Q.
    #[default]
    Scale,
    /// The rig's per-step safety limits, the same in every window ([`ActionScale::default`]): the
    /// pull back to the target per physical millimetre does not depend on the window's scale
    /// (scenario W4).
    Limits,
}

/// Where routes come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Router {
    /// The ground-truth stage of the simulated physical state (no gate: it is never unsure).
    Oracle,
    /// The stage estimator of `torl train-stage` (`learned_router.model`), through the route gate.
    Learned,
    /// Rig only: the stage the scripted reference's own belief is in (its plan's progress on the
    /// nominal model), with no gate.
    Belief,
}

impl Router {
    /// Every route source.
    pub const ALL: [Router; 3] = [Router::Oracle, Router::Learned, Router::Belief];

    /// The name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Router::Oracle => "oracle",
            Router::Learned => "learned",
            Router::Belief => "belief",
        }
    }
}

/// The learned router's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearnedRouter {
    /// The estimator's directory (`model/` of a `torl train-stage` run).
    pub model: PathBuf,
    /// The route gate. Default: confidence > 0.9, the same route twice in a row.
    #[serde(default)]
    pub gate: GateConfig,
}

/// The whole configuration of one `torl adapt` run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdaptConfig {
    /// The contact window. Default latch.
    pub stage: Window,
    /// The variant.
    pub variant: Variant,
    /// Run seed; every random stream derives from it. Default 1.
    pub seed: u64,
    /// Online budget in simulated robot minutes (collection episodes only, resets excluded as in
    /// the paper's Table "data budget"). Default: the window's paper budget (40.3 for the latch;
    /// [`Window::budget_min`]).
    pub budget_min: f64,
    /// Scene file.
    pub scene: PathBuf,
    /// Shift preset met online and in evaluation. Default: the window's ([`Window::shift`];
    /// `worn_keeper` for the latch).
    pub shift: String,
    /// Route source. Default oracle.
    pub router: Router,
    /// The learned router (with `router = learned` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub learned_router: Option<LearnedRouter>,
    /// Final evaluation trials (autonomous, no updates). Default 30.
    pub eval_trials: u64,
    /// Refiner networks, optimiser and targets (context/action widths and IC mode are derived
    /// from the variant and layout when the run starts).
    pub refiner: RefinerConfig,
    /// Context layout (the wrench groups follow the variant).
    pub layout: ContextLayout,
    /// Action normalisation. Default: the window's fitted scale ([`Window::action_scale`]).
    pub action_scale: ActionScale,
    /// Units of the behaviour-cloning error, `scale` or `limits`; `refiner.targets.bc_weights` is
    /// derived from it when the run starts. Default `scale`.
    #[serde(default)]
    pub bc_units: BcUnits,
    /// Control steps between the refinement context's wrench-history samples (their number is
    /// `layout.history_len`). Default 4 (J = 10 samples over 2 s at 20 Hz, paper §3.1).
    pub wrench_history_stride_steps: usize,
    /// Learner updates per stored chunk (UTD). Default 5.
    pub utd: usize,
    /// Batch size. Default 256.
    pub batch_size: usize,
    /// Chunks in replay before any update. Default 300.
    pub warmup_chunks: usize,
    /// Updates done at once when warm-up data is in, before the actor drives. Default 5000.
    pub warmup_updates: u64,
    /// Learner steps between actor snapshots used for execution. Default 100.
    pub snapshot_every: u64,
    /// Learner steps between checkpoints (taken at the next episode end). Default 1000.
    pub checkpoint_every: u64,
    /// Exploration noise on the normalised window chunk during collection (std, in units of the
    /// action scale: 0.05 is 0.11 mm a step on the cup's scale, 0.18 mm on the latch's). Default
    /// 0.05. Never in evaluation.
    pub exploration_std: f64,
    /// The gripper's exploration std as a fraction of `exploration_std` (0: the gripper runs as
    /// the actor commands it, 1: as every other dimension). Default 1.
    #[serde(default = "one")]
    pub exploration_gripper_fraction: f64,
    /// Simulated minutes between adaptation-curve points (each also a checkpoint). Default 5.
    pub curve_every_min: f64,
    /// Window of online episodes behind each curve point, simulated minutes. Default 10.
    pub curve_window_min: f64,
    /// Autonomous evaluation trials at each curve point (0 = none). Default 10.
    pub curve_eval_trials: u64,
    /// Record every online episode's steps into `rollouts/` (a torl dataset: observation, executed
    /// and reference action, control source, stage; `torl export lerobot RUN` writes it as a
    /// LeRobot dataset). About 0.3 kB a step. Default true.
    #[serde(default = "yes")]
    pub record_rollouts: bool,
    /// Reset time assumed per trial for throughput, s (the operator re-opens the latch and steps
    /// back). Default 20.
    pub reset_overhead_s: f64,
    /// The simulated operator.
    pub operator: OperatorConfig,
    /// The expert (the reference plans with it on nominal conditions).
    pub expert: ExpertConfig,
    /// The scripted reference.
    pub reference: ReferenceConfig,
    /// The learned reference (`model/` of a `torl train-ref` run) instead of the scripted one; its
    /// compact token `z` enters the refiner's context. Default none (the scripted reference).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference_model: Option<PathBuf>,
}

/// The first key path at which two tables differ.
fn table_difference(a: &toml::Table, b: &toml::Table, prefix: &str) -> Option<String> {
    let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
    keys.sort();
    keys.dedup();
    keys.into_iter().find_map(|k| {
        let path = format!("{prefix}{k}");
        match (a.get(k), b.get(k)) {
            (Some(toml::Value::Table(x)), Some(toml::Value::Table(y))) => {
                table_difference(x, y, &format!("{path}."))
            }
            (x, y) => (x != y).then_some(path),
        }
    })
}

fn yes() -> bool {
    true
}

fn one() -> f64 {
    1.0
}

impl AdaptConfig {
    /// The refinement context's wrench history.
    pub fn history(&self) -> HistorySpec {
        HistorySpec {
            len: self.layout.history_len,
            stride_steps: self.wrench_history_stride_steps,
        }
    }

    /// The defaults for `variant` on `scene`, adapting the Latch window.
    pub fn new(variant: Variant, scene: PathBuf) -> Self {
        Self::for_window(Window::Latch, variant, scene)
    }

    /// The defaults for `variant` adapting `window` on `scene`: the window's budget, shift and
    /// refiner depth, the rest shared.
    pub fn for_window(window: Window, variant: Variant, scene: PathBuf) -> Self {
        let refiner = RefinerConfig {
            actor_layers: window.layers(),
            critic_layers: window.layers(),
            ..RefinerConfig::default()
        };
        AdaptConfig {
            stage: window,
            variant,
            seed: 1,
            budget_min: window.budget_min(),
            scene,
            shift: window.shift().into(),
            router: Router::Oracle,
            learned_router: None,
            eval_trials: 30,
            refiner,
            layout: ContextLayout::default(),
            action_scale: window.action_scale(),
            bc_units: BcUnits::Scale,
            wrench_history_stride_steps: HistorySpec::default().stride_steps,
            utd: 5,
            batch_size: 256,
            warmup_chunks: 300,
            warmup_updates: 5000,
            snapshot_every: 100,
            checkpoint_every: 1000,
            exploration_std: 0.05,
            exploration_gripper_fraction: 1.0,
            curve_every_min: 5.0,
            curve_window_min: 10.0,
            curve_eval_trials: 10,
            record_rollouts: true,
            reset_overhead_s: 20.0,
            operator: OperatorConfig::default(),
            expert: ExpertConfig::default(),
            reference: ReferenceConfig::default(),
            reference_model: None,
        }
    }

    /// Overrides fields from a TOML file holding any subset of this struct (nested tables for the
    /// nested settings); an unknown field or a value of the wrong type is an error naming it. A
    /// complete configuration (what `torl ablate` writes for each of its runs) is the subset
    /// holding every field, the optional ones included.
    pub fn with_overrides(self, text: &str) -> Result<Self, String> {
        let mut over: toml::Table = toml::from_str(text).map_err(|e| e.to_string())?;
        let mut base = toml::Table::try_from(&self).map_err(|e| e.to_string())?;
        // The optional settings left unset are absent from `base`; take them whole (their own
        // types refuse unknown fields).
        for field in Self::OPTIONAL {
            if !base.contains_key(field)
                && let Some(v) = over.remove(field)
            {
                base.insert(field.into(), v);
            }
        }
        merge_toml(&mut base, &over, "").map_err(|field| format!("unknown field `{field}`"))?;
        toml::Value::Table(base)
            .try_into()
            .map_err(|e: toml::de::Error| e.to_string())
    }

    /// The fields that may be absent (`None` is not written).
    const OPTIONAL: [&'static str; 2] = ["learned_router", "reference_model"];

    /// This configuration as TOML that [`AdaptConfig::with_overrides`] reads back to it.
    pub fn to_toml(&self) -> Result<String, String> {
        toml::to_string(self).map_err(|e| e.to_string())
    }

    /// The dotted name of the first setting in which `other` differs from this one (`None` if
    /// none), e.g. `refiner.targets.bc_weights`.
    pub fn first_difference(&self, other: &Self) -> Option<String> {
        let (Ok(a), Ok(b)) = (toml::Table::try_from(self), toml::Table::try_from(other)) else {
            return (self != other).then(|| "(unserialisable settings)".into());
        };
        table_difference(&a, &b, "")
    }

    /// The exploration noise's std per action dimension on the normalised window chunk during
    /// collection: `exploration_std`, the gripper's scaled by `exploration_gripper_fraction`; none
    /// for a variant that does not learn.
    pub fn exploration_noise(&self) -> [f64; torl_hw::types::ACTION_DIM] {
        if !self.variant.learns() {
            return [0.0; torl_hw::types::ACTION_DIM];
        }
        let mut std = [self.exploration_std; torl_hw::types::ACTION_DIM];
        std[torl_hw::types::ACTION_DIM - 1] *= self.exploration_gripper_fraction;
        std
    }

    /// The learner's schedule (the same one the rig's background learner follows).
    pub fn schedule(&self) -> Schedule {
        Schedule {
            utd: self.utd as u64,
            warmup_chunks: self.warmup_chunks,
            warmup_updates: self.warmup_updates,
            snapshot_every: self.snapshot_every,
        }
    }

    /// Applies what the variant decides (wrench groups, IC critics, widths) and checks the rest;
    /// the error names the field.
    pub fn resolve(mut self) -> Result<Self, String> {
        self.layout.wrench = self.variant.wrench();
        self.layout.chunk_len = self.refiner.targets.chunk_len;
        self.refiner.ic = self.variant.ic();
        self.refiner.context_dim = self.layout.dim();
        self.refiner.action_dim = self.layout.action_dim();
        self.refiner.seed = self.seed;
        let positive = [
            ("budget_min", self.budget_min),
            ("curve_every_min", self.curve_every_min),
            ("curve_window_min", self.curve_window_min),
        ];
        for (field, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("`{field}` must be > 0, got {v}"));
            }
        }
        let counts = [
            ("eval_trials", self.eval_trials as usize),
            ("utd", self.utd),
            ("warmup_updates", self.warmup_updates as usize),
            ("batch_size", self.batch_size),
            ("snapshot_every", self.snapshot_every as usize),
            ("checkpoint_every", self.checkpoint_every as usize),
            ("refiner.targets.chunk_len", self.refiner.targets.chunk_len),
            (
                "wrench_history_stride_steps",
                self.wrench_history_stride_steps,
            ),
        ];
        for (field, v) in counts {
            if v == 0 {
                return Err(format!("`{field}` must be at least 1"));
            }
        }
        match (self.router, &self.learned_router) {
            (Router::Learned, None) => {
                return Err("`--router learned` needs the estimator: `--stage-model DIR`".into());
            }
            (Router::Oracle | Router::Belief, Some(_)) => {
                return Err("`learned_router` is set but the router is not `learned`".into());
            }
            _ => {}
        }
        if self.reference.horizon < self.refiner.targets.chunk_len {
            return Err(format!(
                "`reference.horizon` {} is shorter than the executed chunk {}",
                self.reference.horizon, self.refiner.targets.chunk_len
            ));
        }
        self.action_scale.check_within(&ActionScale::default())?;
        self.refiner.targets.bc_weights = match self.bc_units {
            BcUnits::Scale => [1.0; torl_hw::types::ACTION_DIM],
            BcUnits::Limits => self.action_scale.bc_weights_in(&ActionScale::default()),
        };
        if !(self.exploration_gripper_fraction.is_finite()
            && self.exploration_gripper_fraction >= 0.0)
        {
            return Err(format!(
                "`exploration_gripper_fraction` must be >= 0, got {}",
                self.exploration_gripper_fraction
            ));
        }
        if !(self.exploration_std.is_finite() && self.exploration_std >= 0.0) {
            return Err(format!(
                "`exploration_std` must be >= 0, got {}",
                self.exploration_std
            ));
        }
        Ok(self)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn overrides_change_only_the_named_fields_and_refuse_unknown_ones() {
        let base = AdaptConfig::new(Variant::Full, "scene.toml".into());
        let c = base
            .clone()
            .with_overrides("warmup_chunks = 12\n[refiner]\nhidden = 32\n")
            .unwrap();
        assert_eq!(c.warmup_chunks, 12);
        assert_eq!(c.refiner.hidden, 32);
        assert_eq!(c.batch_size, base.batch_size);
        let e = base
            .clone()
            .with_overrides("[refiner]\nhiden = 3\n")
            .unwrap_err();
        assert!(e.contains("refiner.hiden"), "{e}");
        let e = base.with_overrides("utd = \"five\"\n").unwrap_err();
        assert!(e.contains("utd"), "{e}");
    }

    #[test]
    fn a_complete_configuration_reads_back_whole() {
        let mut c = AdaptConfig::new(Variant::NoIc, "/scenes/a.toml".into());
        c.seed = 7;
        c.router = Router::Learned;
        c.learned_router = Some(LearnedRouter {
            model: "/runs/stage-1/model".into(),
            gate: GateConfig::default(),
        });
        c.reference_model = Some("/runs/ref-1/model".into());
        c.layout.z_dim = 16;
        let c = c.resolve().unwrap();
        let text = c.to_toml().unwrap();
        let back = AdaptConfig::new(Variant::Full, "other.toml".into())
            .with_overrides(&text)
            .unwrap()
            .resolve()
            .unwrap();
        assert_eq!(back, c);
        let e = AdaptConfig::new(Variant::Full, "s.toml".into())
            .with_overrides("[learned_router]\nmodel = \"m\"\nmodle = 1\n")
            .unwrap_err();
        assert!(e.contains("modle"), "{e}");
    }

    #[test]
    fn each_window_defaults_to_its_budget_shift_and_depth_on_its_task() {
        let scene = torl_sim::scene::default_scene_path();
        let shifts = torl_sim::scene::SceneConfig::load(&scene, None)
            .unwrap()
            .shift_names();
        for w in Window::ALL {
            let c = AdaptConfig::for_window(w, Variant::Full, scene.clone());
            assert_eq!(c.stage, w);
            assert_eq!(c.budget_min, w.budget_min());
            assert!(
                shifts.contains(&c.shift),
                "{} has no shift {}",
                w.name(),
                c.shift
            );
            assert_eq!(c.refiner.actor_layers, w.layers());
            assert_eq!(Window::of(w.contact_window()), w);
            assert!(w.task().subtasks().len() == 1);
        }
        let latch = AdaptConfig::new(Variant::Full, scene.clone());
        assert_eq!(
            (
                latch.budget_min,
                latch.shift.as_str(),
                latch.refiner.critic_layers
            ),
            (40.3, "worn_keeper", 4)
        );
        let cup = AdaptConfig::for_window(Window::Cup, Variant::Full, scene);
        assert_eq!((cup.budget_min, cup.refiner.critic_layers), (23.5, 3));
    }

    #[test]
    fn variants_decide_wrench_and_ic_and_bad_budgets_are_refused() {
        let scene = std::path::PathBuf::from("scene.toml");
        let rlt = AdaptConfig::new(Variant::Rlt, scene.clone())
            .resolve()
            .unwrap();
        assert_eq!(rlt.layout.wrench, WrenchContext::Off);
        assert_eq!(rlt.refiner.ic, IcMode::Off);
        assert_eq!(rlt.refiner.context_dim, 77);
        let full = AdaptConfig::new(Variant::Full, scene.clone())
            .resolve()
            .unwrap();
        assert_eq!(full.refiner.context_dim, 329);
        assert_eq!(full.refiner.ic, IcMode::On);
        for budget in [0.0, -1.0, f64::NAN] {
            let mut c = AdaptConfig::new(Variant::Full, scene.clone());
            c.budget_min = budget;
            let e = c.resolve().unwrap_err();
            assert!(e.contains("budget_min"), "{e}");
        }
    }

    #[test]
    fn bc_in_limit_units_weighs_each_dimension_by_its_scale_ratio() {
        let scene = std::path::PathBuf::from("scene.toml");
        let cup = AdaptConfig::for_window(Window::Cup, Variant::Full, scene.clone());
        assert_eq!(
            cup.clone().resolve().unwrap().refiner.targets.bc_weights,
            [1.0; 7]
        );
        let limits = cup.with_overrides("bc_units = \"limits\"\n").unwrap();
        let w = limits.resolve().unwrap().refiner.targets.bc_weights;
        let s = Window::Cup.action_scale();
        let l = ActionScale::default();
        assert!((w[0] - (s.translation_m / l.translation_m).powi(2)).abs() < 1e-12);
        assert!((w[4] - (s.rotation_rad / l.rotation_rad).powi(2)).abs() < 1e-12);
        assert!((w[6] - (s.gripper_half_range_m / l.gripper_half_range_m).powi(2)).abs() < 1e-12);
        assert!(
            w.iter().all(|x| *x < 1.0),
            "the cup's scale is finer than the limits"
        );
        let e = AdaptConfig::for_window(Window::Cup, Variant::Full, scene)
            .with_overrides("bc_units = \"meters\"\n")
            .unwrap_err();
        assert!(e.contains("meters") || e.contains("bc_units"), "{e}");
    }

    #[test]
    fn the_first_difference_names_the_nested_setting() {
        let a = AdaptConfig::new(Variant::Full, "s.toml".into());
        assert_eq!(a.first_difference(&a.clone()), None);
        let mut b = a.clone();
        b.refiner.targets.lambda_ic = 2.0;
        assert_eq!(
            a.first_difference(&b).as_deref(),
            Some("refiner.targets.lambda_ic")
        );
        let c = a.clone().with_overrides("bc_units = \"limits\"\n").unwrap();
        assert_eq!(a.first_difference(&c).as_deref(), Some("bc_units"));
    }

    #[test]
    fn exploration_noise_is_per_dimension_and_off_without_learning() {
        let scene = std::path::PathBuf::from("scene.toml");
        let full = AdaptConfig::for_window(Window::EggPlace, Variant::Full, scene.clone());
        assert_eq!(full.exploration_noise(), [0.05; 7]);
        let still = full
            .clone()
            .with_overrides("exploration_gripper_fraction = 0.0\n")
            .unwrap()
            .resolve()
            .unwrap();
        assert_eq!(
            still.exploration_noise(),
            [0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.0]
        );
        let reference = AdaptConfig::for_window(Window::EggPlace, Variant::RefOnly, scene);
        assert_eq!(reference.exploration_noise(), [0.0; 7]);
        let e = full
            .with_overrides("exploration_gripper_fraction = -1.0\n")
            .unwrap()
            .resolve()
            .unwrap_err();
        assert!(e.contains("exploration_gripper_fraction"), "{e}");
    }
}
