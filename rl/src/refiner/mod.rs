//! The refiner: a deterministic chunk actor with twin task critics and twin intervention-censored
//! (IC) critics, trained TD3-style (paper §3.2, eqs. 3–4; Appendix "online adaptation"). Cleanrl
//! style: the config, the networks and the update here, the batched targets and losses beside.
//!
//! Backend: burn 0.22's backend-free [`Tensor`] API. The caller passes a plain (non-autodiff)
//! [`Device`], normally [`Device::flex()`]; the online networks live on `device.autodiff()`, the
//! target networks on the plain device.
//!
//! The batched formulas ([`clip_bootstraps`], [`task_targets`], [`ic_targets`], [`bc_losses`],
//! [`ic_hinges`], [`actor_objective`]; `losses`) are exactly the scalar ones of [`crate::targets`]
//! and are tested against them; `persist` saves and loads a refiner.

use std::fs;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::optim::ModuleOptimizer;
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::config::TargetConfig;
use crate::fused::FusedAdam;
use torl_policy::average::polyak;
use torl_policy::mlp::{Mlp, mlp_forward};

mod batch;
mod losses;
mod persist;

pub use batch::Batch;
pub use losses::{
    actor_objective, bc_losses, clip_bootstraps, ic_hinges, ic_targets, task_targets,
};
pub use persist::CONFIG_FILE;

/// Whether the intervention-censored critics are trained and used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum IcMode {
    /// Twin Q_ic critics trained to eq. (3), and the IC hinge in the actor loss (the method).
    On,
    /// The `no-ic` ablation: no Q_ic critics and no hinge (task critics and BC only).
    #[serde(rename = "no-ic")]
    Off,
}

/// Every setting of one refiner (one stage head). Defaults: the Latch stage of the paper.
///
/// # Context layout (`context_dim`, default 329)
///
/// The refinement context `c_t`, row-major, in this order:
///
/// | part | size | what |
/// |---|---|---|
/// | `q_t` | 7 | 6 joint angles (rad) + gripper opening |
/// | `w_t` | 12 | current measured wrench (two fingertip pads × [force 3, torque 3]) |
/// | `W_{t−L:t−1}` | L × 12 = 120 | measured wrench history, L = 10, oldest first |
/// | `Ŵ_t^ref` | K × 12 = 120 | the reference model's predicted wrench for the chunk |
/// | `A_t^ref` | K × 7 = 70 | the reference action chunk (normalised to [−1, 1]) |
///
/// 7 + 12 + 120 + 120 + 70 = 329 (no VLA tokens in this testbed). Action chunks are `K × 7 = 70`
/// values, step-major (`a_{t,0}` first), normalised to [−1, 1].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RefinerConfig {
    /// Context width C (see the layout above). Default 329.
    pub context_dim: usize,
    /// Action chunk width A = K × 7. Default 70.
    pub action_dim: usize,
    /// Hidden width of every layer (actor and critics). Default 256.
    pub hidden: usize,
    /// Hidden layers of the actor. Default 4 (Latch; 3 for the other stages).
    pub actor_layers: usize,
    /// Hidden layers of each critic. Default 4 (Latch; 3 for the other stages).
    pub critic_layers: usize,
    /// Polyak rate τ of the target networks, per update. Default 0.005.
    pub tau: f64,
    /// Adam learning rate of the actor. Default 3e-4.
    pub actor_lr: f64,
    /// Adam learning rate of the critics. Default 3e-4.
    pub critic_lr: f64,
    /// One actor update (and target-actor EMA) every this many learner steps. Default 2.
    pub actor_every: usize,
    /// IC critics on (the method) or off (`no-ic`). Default on.
    pub ic: IcMode,
    /// Discount, chunk length, intervention cost, loss weights.
    pub targets: TargetConfig,
    /// Seed of the weight initialisation. Default 0. Not compared by [`Refiner::load`] (a
    /// resumed run may use any seed; the weights come from the files).
    pub seed: u64,
}

impl Default for RefinerConfig {
    fn default() -> Self {
        RefinerConfig {
            context_dim: 329,
            action_dim: 70,
            hidden: 256,
            actor_layers: 4,
            critic_layers: 4,
            tau: 0.005,
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            actor_every: 2,
            ic: IcMode::On,
            targets: TargetConfig::default(),
            seed: 0,
        }
    }
}

impl RefinerConfig {
    /// Number of critics: 4 with IC (task ×2, IC ×2), 2 without.
    pub fn critics(&self) -> usize {
        match self.ic {
            IcMode::On => 4,
            IcMode::Off => 2,
        }
    }

    /// A fresh refiner with seeded weights (same seed → identical weights) and empty Adam state.
    /// `device` is the plain device (e.g. [`Device::flex()`]).
    pub fn init(&self, device: &Device) -> Refiner {
        let ad = device.clone().autodiff();
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let mut ids = 0u64;
        let actor = mlp(
            self.context_dim,
            self.hidden,
            self.actor_layers,
            self.action_dim,
            &mut rng,
            &mut ids,
            &ad,
        );
        let critics: Vec<Mlp> = (0..self.critics())
            .map(|_| {
                mlp(
                    self.context_dim + self.action_dim,
                    self.hidden,
                    self.critic_layers,
                    1,
                    &mut rng,
                    &mut ids,
                    &ad,
                )
            })
            .collect();
        let actor_target = actor.clone().valid();
        let critics_target = critics.clone().valid();
        Refiner {
            config: self.clone(),
            device: device.clone(),
            actor,
            critics,
            actor_target,
            critics_target,
            actor_opt: adam(),
            critic_opt: adam(),
            step: 0,
        }
    }
}

impl std::fmt::Debug for Refiner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Refiner")
            .field("config", &self.config)
            .field("learner_step", &self.step)
            .finish_non_exhaustive()
    }
}

fn adam() -> ModuleOptimizer {
    // PyTorch's defaults (burn's ε default is 1e-5); burn's Adam, fused into one pass.
    ModuleOptimizer::from(FusedAdam::new(0.9, 0.999, 1e-8))
}

/// Layers `input → hidden × layers → output` ([`torl_policy::mlp::mlp`]).
fn mlp(
    input: usize,
    hidden: usize,
    layers: usize,
    output: usize,
    rng: &mut ChaCha8Rng,
    ids: &mut u64,
    device: &Device,
) -> Mlp {
    let mut dims = vec![input];
    dims.extend(std::iter::repeat_n(hidden, layers));
    dims.push(output);
    torl_policy::mlp::mlp(&dims, rng, ids, device)
}

/// The actor: `tanh(MLP(c))`.
///
/// # Shapes
/// - `context`: `[B, C]` → `[B, A]`, in [−1, 1]
fn actor_forward(net: &Mlp, context: Tensor<2>) -> Tensor<2> {
    mlp_forward(net, context).tanh()
}

/// The smaller of a critic pair at one (context, action) input.
///
/// # Shapes
/// - `input`: `[B, C + A]` (`[c; a]`) → `[B, 1]`
fn twin_min(pair: &[Mlp], input: &Tensor<2>) -> Tensor<2> {
    match pair {
        [a, b] => mlp_forward(a, input.clone()).min_pair(mlp_forward(b, input.clone())),
        [a] => mlp_forward(a, input.clone()),
        _ => Tensor::zeros([input.dims()[0], 1], &input.device()),
    }
}

// ---------------------------------------------------------------------------------------------
// Stats and errors.
// ---------------------------------------------------------------------------------------------

/// What one learner step did.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct UpdateStats {
    /// The learner step after this update (1 for the first).
    pub learner_step: u64,
    /// Sum of the two task critics' MSE to `y_task`.
    pub critic_loss_task: f32,
    /// Sum of the two IC critics' MSE to `y_ic`; `None` without IC.
    pub critic_loss_ic: Option<f32>,
    /// The actor loss of eq. (4), when the actor was updated this step.
    pub actor_loss: Option<f32>,
    /// Mean of `Q_task^(1)(c, A_data)` over the batch (before the step).
    pub q_task_mean: f32,
    /// Mean of `Q_ic^(1)(c, A_data)` over the batch (before the step); `None` without IC.
    pub q_ic_mean: Option<f32>,
    /// Mean task target `y_task`.
    pub y_task_mean: f32,
}

/// Errors of the refiner.
#[derive(Debug, thiserror::Error)]
pub enum RefinerError {
    /// A malformed batch or input.
    #[error("bad batch: {0}")]
    Batch(String),
    /// Reading or writing a file failed.
    #[error("{file}: {message}")]
    File {
        /// The file.
        file: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// The saved config differs from the expected one.
    #[error("refiner config mismatch in `{field}`: expected {expected}, found {found}")]
    ConfigMismatch {
        /// Dotted path of the first differing field (e.g. `targets.gamma`).
        field: String,
        /// The expected value (JSON).
        expected: String,
        /// The saved value (JSON).
        found: String,
    },
}

fn file_err(file: &Path, e: impl std::fmt::Display) -> RefinerError {
    RefinerError::File {
        file: file.to_path_buf(),
        message: e.to_string(),
    }
}

// ---------------------------------------------------------------------------------------------
// The refiner.
// ---------------------------------------------------------------------------------------------

/// Actor, critics, their targets and optimizers, and the learner step counter.
pub struct Refiner {
    config: RefinerConfig,
    device: Device,
    actor: Mlp,
    /// `[task1, task2]` or `[task1, task2, ic1, ic2]`.
    critics: Vec<Mlp>,
    actor_target: Mlp,
    critics_target: Vec<Mlp>,
    actor_opt: ModuleOptimizer,
    critic_opt: ModuleOptimizer,
    step: u64,
}

/// A frozen actor: what the robot executes between snapshots.
#[derive(Debug, Clone)]
pub struct ActorSnapshot {
    actor: Mlp,
    context_dim: usize,
    device: Device,
    learner_step: u64,
}

impl ActorSnapshot {
    /// The learner step the snapshot was taken at.
    pub fn learner_step(&self) -> u64 {
        self.learner_step
    }

    /// Writes the actor weights to `path` atomically (temporary file, then rename).
    pub fn save(&self, path: &Path) -> Result<(), RefinerError> {
        let tmp = path.with_extension("tmp");
        self.actor
            .clone()
            .save_file(&tmp)
            .map_err(|e| file_err(&tmp, e))?;
        fs::rename(&tmp, path).map_err(|e| file_err(path, e))
    }

    /// The chunk for one context.
    ///
    /// # Shapes
    /// - `context`: `[C]` → `[A]`, in [−1, 1]
    pub fn act(&self, context: &[f32]) -> Result<Vec<f32>, RefinerError> {
        if context.len() != self.context_dim {
            return Err(RefinerError::Batch(format!(
                "context: {} values, the actor takes {}",
                context.len(),
                self.context_dim
            )));
        }
        let c = tensor2(context, 1, self.context_dim, &self.device);
        to_vec(actor_forward(&self.actor, c))
    }
}

/// The 2-D tensor of a row-major buffer.
fn tensor2(v: &[f32], rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(v.to_vec(), [rows, cols]), device)
}

fn scalar(t: Tensor<1>) -> f32 {
    t.into_scalar::<f32>()
}

impl Refiner {
    /// The config this refiner was built from.
    pub fn config(&self) -> &RefinerConfig {
        &self.config
    }

    /// Learner steps (critic updates) done so far.
    pub fn learner_step(&self) -> u64 {
        self.step
    }

    /// The actor's chunks for a batch of contexts (no grad).
    ///
    /// # Shapes
    /// - `context`: `[B, C]` row-major, `context.len() = B·C` → `[B, A]` row-major, in [−1, 1]
    pub fn act(&self, context: &[f32]) -> Result<Vec<f32>, RefinerError> {
        let b = self.rows(context.len(), self.config.context_dim, "context")?;
        let c = tensor2(context, b, self.config.context_dim, &self.device);
        let actor = self.actor.clone().valid();
        to_vec(actor_forward(&actor, c))
    }

    /// A frozen copy of the actor for closed-loop execution (the paper's actor snapshot, refreshed
    /// every `snapshot_every` learner steps by the caller).
    pub fn actor_snapshot(&self) -> ActorSnapshot {
        ActorSnapshot {
            actor: self.actor.clone().valid(),
            context_dim: self.config.context_dim,
            device: self.device.clone(),
            learner_step: self.step,
        }
    }

    /// An actor snapshot saved by [`ActorSnapshot::save`] for this refiner's configuration, taken
    /// at `learner_step`.
    pub fn load_snapshot(
        &self,
        path: &Path,
        learner_step: u64,
    ) -> Result<ActorSnapshot, RefinerError> {
        if !path.is_file() {
            return Err(file_err(path, "missing"));
        }
        let actor = self
            .actor
            .clone()
            .valid()
            .try_load_file(path)
            .map_err(|e| file_err(path, e))?;
        Ok(ActorSnapshot {
            actor,
            context_dim: self.config.context_dim,
            device: self.device.clone(),
            learner_step,
        })
    }

    /// `min_i Q_task^(i)(c, a)` (diagnostics, no grad).
    ///
    /// # Shapes
    /// - `context`: `[B, C]`, `action`: `[B, A]`, row-major → `[B]`
    pub fn q_task(&self, context: &[f32], action: &[f32]) -> Result<Vec<f32>, RefinerError> {
        self.q_min(context, action, 0)
    }

    /// `min_i Q_ic^(i)(c, a)` (diagnostics, no grad); an error without IC critics.
    ///
    /// # Shapes
    /// - `context`: `[B, C]`, `action`: `[B, A]`, row-major → `[B]`
    pub fn q_ic(&self, context: &[f32], action: &[f32]) -> Result<Vec<f32>, RefinerError> {
        if self.config.ic == IcMode::Off {
            return Err(RefinerError::Batch("no IC critics (ic = no-ic)".into()));
        }
        self.q_min(context, action, 2)
    }

    fn rows(&self, len: usize, width: usize, what: &str) -> Result<usize, RefinerError> {
        if width == 0 || !len.is_multiple_of(width) || len == 0 {
            return Err(RefinerError::Batch(format!(
                "{what}: {len} values is not a whole number of rows of {width}"
            )));
        }
        Ok(len / width)
    }

    fn q_min(
        &self,
        context: &[f32],
        action: &[f32],
        first: usize,
    ) -> Result<Vec<f32>, RefinerError> {
        let (cd, ad) = (self.config.context_dim, self.config.action_dim);
        let b = self.rows(context.len(), cd, "context")?;
        if self.rows(action.len(), ad, "action")? != b {
            return Err(RefinerError::Batch("context and action rows differ".into()));
        }
        let x = Tensor::cat(
            vec![
                tensor2(context, b, cd, &self.device),
                tensor2(action, b, ad, &self.device),
            ],
            1,
        );
        let critics = self.critics.clone().valid();
        to_vec(twin_min(&critics[first..first + 2], &x))
    }

    /// One learner step (the paper's cadence): the critic update (every step), the actor update
    /// (every `actor_every` steps), the critic-target EMA (every step) and the actor-target EMA
    /// (on actor steps).
    ///
    /// Critic loss: `Σ_{i=1,2} mean (Q_task^(i)(c, A_data) − y_task)² + Σ_{i=1,2} mean (Q_ic^(i)(c,
    /// A_data) − y_ic)²` with `y` from the target critics at `c'` and the *target actor's* chunk
    /// (no grad), each target critic's value clipped to the range its critic can take
    /// ([`TargetConfig::task_value_range`], [`TargetConfig::ic_value_range`]). Actor loss: eq. (4) at the updated critics, whose weights the actor step leaves
    /// unchanged (they are frozen: no weight gradients are taken).
    pub fn update(&mut self, batch: &Batch) -> Result<UpdateStats, RefinerError> {
        let cfg = &self.config;
        let (cd, adim) = (cfg.context_dim, cfg.action_dim);
        batch.check(cd, adim)?;
        let b = batch.batch_size;
        let dev = &self.device;
        let ic = cfg.ic == IcMode::On;

        let context = tensor2(&batch.context, b, cd, dev);
        let next_context = tensor2(&batch.next_context, b, cd, dev);
        let a_data = tensor2(&batch.a_data, b, adim, dev);
        let ret = tensor2(&batch.ret, b, 1, dev);
        let term = tensor2(&batch.terminated, b, 1, dev);
        let discount = tensor2(&batch.discount, b, 1, dev);
        let bound = tensor2(&batch.boundary, b, 1, dev);

        // Targets (plain tensors: no graph).
        let next_a = actor_forward(&self.actor_target, next_context.clone());
        let next_x = Tensor::cat(vec![next_context, next_a], 1);
        let y_task = task_targets(
            ret.clone(),
            term.clone(),
            clip_bootstraps(
                twin_min(&self.critics_target[0..2], &next_x),
                cfg.targets.task_value_range(),
            ),
            discount.clone(),
        );
        let y_ic = ic.then(|| {
            ic_targets(
                ret,
                bound,
                term,
                clip_bootstraps(
                    twin_min(&self.critics_target[2..4], &next_x),
                    cfg.targets.ic_value_range(),
                ),
                cfg.targets.intervention_cost,
                discount,
            )
        });

        // Critic step.
        let x = Tensor::cat(vec![context.clone(), a_data], 1).autodiff();
        let qs: Vec<Tensor<2>> = self
            .critics
            .iter()
            .map(|q| mlp_forward(q, x.clone()))
            .collect();
        let mse = |q: &Tensor<2>, y: &Tensor<2>| {
            let d = q.clone() - y.clone();
            (d.clone() * d).mean()
        };
        let y_task_ad = y_task.clone().autodiff();
        let loss_task = mse(&qs[0], &y_task_ad) + mse(&qs[1], &y_task_ad);
        let loss_ic = y_ic.as_ref().map(|y| {
            let y = y.clone().autodiff();
            mse(&qs[2], &y) + mse(&qs[3], &y)
        });
        let q_task_mean = scalar(qs[0].clone().inner().mean());
        let q_ic_mean = ic.then(|| scalar(qs[2].clone().inner().mean()));
        let loss = match &loss_ic {
            Some(l) => loss_task.clone() + l.clone(),
            None => loss_task.clone(),
        };
        let critic_loss_task = scalar(loss_task.inner());
        let critic_loss_ic = loss_ic.map(|l| scalar(l.inner()));
        drop(qs);
        let grads = loss.backward();
        let critics = std::mem::take(&mut self.critics);
        let grads = GradientsParams::from_grads(grads, &critics);
        self.critics = self.critic_opt.step(cfg.critic_lr, critics, grads);

        self.step += 1;
        let actor_every = cfg.actor_every.max(1) as u64;
        let actor_loss = if self.step.is_multiple_of(actor_every) {
            let ctx = context.autodiff();
            let a_phi = actor_forward(&self.actor, ctx.clone());
            let frozen = self.critics.clone().no_grad();
            let x_phi = Tensor::cat(vec![ctx.clone(), a_phi.clone()], 1);
            let q_task_phi = twin_min(&frozen[0..2], &x_phi);
            let hinge = ic.then(|| {
                let a_ref = tensor2(&batch.a_ref, b, adim, dev).autodiff();
                let x_ref = Tensor::cat(vec![ctx.clone(), a_ref], 1);
                let q_ref = twin_min(&frozen[2..4], &x_ref).detach();
                ic_hinges(q_ref, twin_min(&frozen[2..4], &x_phi))
            });
            let a_bc = tensor2(&batch.a_bc, b, adim, dev).autodiff();
            let loss = actor_objective(
                bc_losses(a_phi, a_bc, &cfg.targets.bc_weights),
                q_task_phi,
                hinge,
                &cfg.targets,
            );
            let value = scalar(loss.clone().inner());
            let grads = loss.backward();
            let actor = std::mem::take(&mut self.actor);
            let grads = GradientsParams::from_grads(grads, &actor);
            self.actor = self.actor_opt.step(cfg.actor_lr, actor, grads);
            let target = std::mem::take(&mut self.actor_target);
            self.actor_target = polyak(target, &self.actor, cfg.tau);
            Some(value)
        } else {
            None
        };
        let target = std::mem::take(&mut self.critics_target);
        self.critics_target = polyak(target, &self.critics, cfg.tau);

        Ok(UpdateStats {
            learner_step: self.step,
            critic_loss_task,
            critic_loss_ic,
            actor_loss,
            q_task_mean,
            q_ic_mean,
            y_task_mean: scalar(y_task.mean()),
        })
    }
}

/// A tensor read back as a row-major buffer.
fn to_vec(t: Tensor<2>) -> Result<Vec<f32>, RefinerError> {
    t.into_data()
        .try_to_vec::<f32>()
        .map_err(|e| RefinerError::Batch(format!("tensor read-back: {e:?}")))
}
