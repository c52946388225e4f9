//! The wrench-aware reference network (paper §3.1, Appendix A.3 "Wrench-Aware Reference Model").
//!
//! - **Prefix** `P_t`: one token per state group (proprioception, cup pose, egg pose, latch angle,
//!   the subtask instruction: the camera-free stand-in for the VLM's image, language and state
//!   tokens), each by its own
//!   linear map, and a learned special token, then one self-attention block over them (the VLM
//!   stand-in). The special token's output after fusion is the compact token `z` the refiners
//!   read.
//! - **Wrench token** `z_tac`: an MLP over the current wrench and the J current-centred history
//!   samples (the current wrench alone without the history token).
//! - **Late fusion**: a self-attention block over `[P_t; z_tac]` gives `H_t`.
//! - **Soft MoE**: `ρ_t = softmax(R(H_t))` per token, `F_t = Σ_m ρ_m ⊙ E_m(H_t)`.
//! - **Guidance** `G_t = Π(F_t) + α·P^H(z_tac)`: `Π` maps the flattened tokens to H horizon
//!   tokens; the bypass projects `z_tac` to H tokens, its gate `α` a learnable scalar starting at 0.
//! - **Action expert**: the noisy joint variable `x` (H × (7 + 12)) embedded, plus the flow time
//!   `s` (sinusoidal features through an MLP) and a learned horizon position, plus `G_t` as a
//!   residual; self-attention + MLP blocks over the horizon, each preceded (with
//!   `prefix_every_block`) by a cross-attention to the fused tokens `F_t`, so the prefix reaches
//!   every block as in π0.5's action expert; one linear head gives the velocity over actions and
//!   wrench together.
//!
//! Every parameter is drawn from one seeded stream with numbered ids, so the same config builds the
//! same network and saved optimizer state matches it.

use super::config::{Switches, WrenchInput, WrenchRefConfig};
use crate::mlp::{linear, param};
use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::tensor::activation::{relu, softmax};
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Widths of the prefix groups: proprioception (6 joints, gripper, TCP pose), the cup's and the
/// egg's positions relative to the TCP (what a wrist camera sees), cup pose, egg pose (position +
/// quaternion each), latch angle, the instruction (one-hot over cup, latch, egg).
pub const PREFIX_GROUPS: [usize; 6] = [14, 6, 7, 7, 1, 3];

/// Prefix width (the sum of [`PREFIX_GROUPS`]).
pub const PREFIX_DIM: usize = 38;

/// Action dimensions of the joint variable.
pub const ACTION_DIM: usize = 7;

/// Wrench dimensions of the joint variable.
pub const WRENCH_DIM: usize = 12;

/// Layer normalisation over the last dimension, with its gain and shift.
#[derive(Module, Debug)]
pub struct Norm {
    gamma: Param<Tensor<1>>,
    beta: Param<Tensor<1>>,
}

/// Single-head scaled dot-product self-attention.
#[derive(Module, Debug)]
pub struct Attention {
    q: Linear,
    k: Linear,
    v: Linear,
    o: Linear,
}

/// A pre-norm transformer block: `x + Attn(LN(x))`, then `x + MLP(LN(x))`.
#[derive(Module, Debug)]
pub struct Block {
    ln1: Norm,
    attn: Attention,
    ln2: Norm,
    up: Linear,
    down: Linear,
}

/// The soft mixture of experts.
#[derive(Module, Debug)]
pub struct Moe {
    router: Linear,
    experts: Vec<Linear>,
}

/// Cross-attention of the action expert's horizon tokens to the fused prefix tokens, before a
/// block: `x + Attn(LN(x), C)`.
#[derive(Module, Debug)]
pub struct Cross {
    ln: Norm,
    attn: Attention,
}

/// The zero-initialised wrench-token bypass.
#[derive(Module, Debug)]
pub struct Bypass {
    project: Linear,
    alpha: Param<Tensor<1>>,
}

/// The network; see the module docs.
#[derive(Module, Debug)]
pub struct RefNet {
    prefix_in: Vec<Linear>,
    /// TA-VLA-like: each wrench sample is a prefix token.
    wrench_tokens: Option<Linear>,
    wrench_pos: Option<Param<Tensor<2>>>,
    /// The learned special token whose output is the compact token `z` for the refiners.
    special: Param<Tensor<2>>,
    prefix_block: Block,
    /// The wrench-history encoder (late token).
    tac: Option<Vec<Linear>>,
    fusion: Option<Block>,
    moe: Option<Moe>,
    project: Linear,
    bypass: Option<Bypass>,
    x_in: Linear,
    time: Vec<Linear>,
    horizon_pos: Param<Tensor<2>>,
    blocks: Vec<Block>,
    head: Linear,
    /// With `prefix_every_block`: the fused tokens projected to the action expert's width, and
    /// one cross-attention before each of its blocks (built last, so a model without them keeps
    /// the parameter ids of the first models).
    context_in: Option<Linear>,
    cross: Vec<Cross>,
}

/// What the prefix side hands the action expert at one query.
#[derive(Debug, Clone)]
pub struct Condition {
    /// `G_t`: `[B, H, d_ae]`.
    pub guidance: Tensor<3>,
    /// The MoE weights `ρ_t`: `[B, N, M]` (None without the MoE).
    pub routing: Option<Tensor<3>>,
    /// The bypass term `α·P^H(z_tac)`: `[B, H, d_ae]` (None without the bypass).
    pub bypass: Option<Tensor<3>>,
    /// The compact token `z` exported for the refiners: the special token's output after fusion,
    /// `[B, d_vl]`.
    pub z: Tensor<2>,
    /// The fused tokens `F_t` in the action expert's width, `[B, N, d_ae]`, which every block
    /// cross-attends to (None without `prefix_every_block`).
    pub context: Option<Tensor<3>>,
}

/// Width of the joint variable: actions, plus the wrench with future-wrench prediction.
pub fn joint_dim(switches: &Switches) -> usize {
    ACTION_DIM
        + if switches.future_wrench {
            WRENCH_DIM
        } else {
            0
        }
}

/// Width of the wrench input: the current wrench, then the J history residuals.
pub fn wrench_input_dim(cfg: &WrenchRefConfig) -> usize {
    WRENCH_DIM * (1 + cfg.history_len)
}

/// Tokens entering the fusion / MoE / projection: the state groups, the special token, and the
/// wrench's.
fn tokens(cfg: &WrenchRefConfig) -> usize {
    let s = &cfg.switches;
    PREFIX_GROUPS.len()
        + 1
        + match s.wrench_input {
            WrenchInput::None => 0,
            WrenchInput::LateToken => 1,
            WrenchInput::PrefixTokens => 1 + cfg.history_len,
        }
}

struct Init<'a> {
    rng: ChaCha8Rng,
    ids: u64,
    device: &'a Device,
}

impl Init<'_> {
    fn linear(&mut self, i: usize, o: usize) -> Linear {
        linear(i, o, &mut self.rng, &mut self.ids, self.device)
    }

    fn values<const D: usize>(&mut self, values: Vec<f32>, shape: [usize; D]) -> Param<Tensor<D>> {
        param(values, shape, &mut self.ids, self.device)
    }

    fn norm(&mut self, d: usize) -> Norm {
        Norm {
            gamma: self.values(vec![1.0; d], [d]),
            beta: self.values(vec![0.0; d], [d]),
        }
    }

    fn block(&mut self, d: usize) -> Block {
        Block {
            ln1: self.norm(d),
            attn: Attention {
                q: self.linear(d, d),
                k: self.linear(d, d),
                v: self.linear(d, d),
                o: self.linear(d, d),
            },
            ln2: self.norm(d),
            up: self.linear(d, 2 * d),
            down: self.linear(2 * d, d),
        }
    }

    fn cross(&mut self, d: usize) -> Cross {
        Cross {
            ln: self.norm(d),
            attn: Attention {
                q: self.linear(d, d),
                k: self.linear(d, d),
                v: self.linear(d, d),
                o: self.linear(d, d),
            },
        }
    }

    /// Small random values (a learned embedding's start).
    fn embedding(&mut self, rows: usize, cols: usize) -> Param<Tensor<2>> {
        use rand::Rng;
        let v: Vec<f32> = (0..rows * cols)
            .map(|_| self.rng.random_range(-0.02..0.02))
            .collect();
        self.values(v, [rows, cols])
    }
}

impl RefNet {
    /// The same network for inference (no gradients), on `device`.
    pub fn init_inference(cfg: &WrenchRefConfig, device: &Device) -> Self {
        RefNet::init(cfg, &device.clone().autodiff()).valid()
    }

    /// A fresh network for `cfg` (weights from `cfg.seed`) whose parameters train; `device` must
    /// be an autodiff device.
    pub fn init(cfg: &WrenchRefConfig, device: &Device) -> Self {
        let s = &cfg.switches;
        let (d, da, h) = (cfg.d_model, cfg.d_action, cfg.horizon);
        let mut i = Init {
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            ids: 0,
            device,
        };
        let prefix_in = PREFIX_GROUPS.iter().map(|w| i.linear(*w, d)).collect();
        let prefix_tokens = s.wrench_input == WrenchInput::PrefixTokens;
        let wrench_tokens = prefix_tokens.then(|| i.linear(WRENCH_DIM, d));
        let wrench_pos = prefix_tokens.then(|| i.embedding(1 + cfg.history_len, d));
        let special = i.embedding(1, d);
        let prefix_block = i.block(d);
        let late = s.wrench_input == WrenchInput::LateToken;
        let tac_in = if s.history {
            wrench_input_dim(cfg)
        } else {
            WRENCH_DIM
        };
        let tac = late.then(|| vec![i.linear(tac_in, d), i.linear(d, d)]);
        let fusion = s.fusion.then(|| i.block(d));
        let moe = s.moe.then(|| Moe {
            router: i.linear(d, cfg.experts),
            experts: (0..cfg.experts).map(|_| i.linear(d, d)).collect(),
        });
        let project = i.linear(tokens(cfg) * d, h * da);
        let bypass = (s.bypass && late).then(|| Bypass {
            project: i.linear(d, h * da),
            alpha: i.values(vec![0.0], [1]),
        });
        let y = joint_dim(s);
        RefNet {
            prefix_in,
            wrench_tokens,
            wrench_pos,
            special,
            prefix_block,
            tac,
            fusion,
            moe,
            project,
            bypass,
            x_in: i.linear(y, da),
            time: vec![i.linear(da, da), i.linear(da, da)],
            horizon_pos: i.embedding(h, da),
            blocks: (0..cfg.expert_blocks).map(|_| i.block(da)).collect(),
            head: i.linear(da, y),
            context_in: cfg.prefix_every_block.then(|| i.linear(d, da)),
            cross: if cfg.prefix_every_block {
                (0..cfg.expert_blocks).map(|_| i.cross(da)).collect()
            } else {
                Vec::new()
            },
        }
    }

    /// The prefix side at one query, computed once per query.
    ///
    /// # Shapes
    /// - `prefix`: `[B, PREFIX_DIM]` (standardised)
    /// - `wrench`: `[B, 12 · (1 + J)]`: the current wrench, then the J history residuals
    ///   (standardised)
    /// - returns `guidance` `[B, H, d_ae]`, `routing` `[B, N, M]`, `bypass` `[B, H, d_ae]`, `z`
    ///   `[B, d_vl]`
    pub fn condition(&self, prefix: Tensor<2>, wrench: Tensor<2>) -> Condition {
        let [b, _] = prefix.dims();
        let mut at = 0;
        let mut toks: Vec<Tensor<3>> = self
            .prefix_in
            .iter()
            .zip(PREFIX_GROUPS)
            .map(|(l, w)| {
                let x = prefix.clone().narrow(1, at, w);
                at += w;
                relu(l.forward(x)).unsqueeze_dim(1)
            })
            .collect();
        let d = self.special.val().dims()[1];
        toks.push(self.special.val().unsqueeze_dim::<3>(0).expand([b, 1, d]));
        if let (Some(l), Some(pos)) = (&self.wrench_tokens, &self.wrench_pos) {
            let [rows, d] = pos.val().dims();
            let samples = wrench.clone().reshape([b, rows, WRENCH_DIM]);
            let pos = pos.val().unsqueeze_dim::<3>(0).expand([b, rows, d]);
            toks.push(relu(l.forward(samples)) + pos);
        }
        let prefix_tokens = self.prefix_block.forward(Tensor::cat(toks, 1));
        let z = self.tac.as_ref().map(|mlp| {
            let [d_in, _] = mlp[0].weight.val().dims();
            let x = wrench.narrow(1, 0, d_in);
            mlp[1].forward(relu(mlp[0].forward(x)))
        });
        let mut h = match &z {
            Some(z) => Tensor::cat(vec![prefix_tokens, z.clone().unsqueeze_dim(1)], 1),
            None => prefix_tokens,
        };
        if let Some(f) = &self.fusion {
            h = f.forward(h);
        }
        // The special token sits right after the state groups.
        let z_out = h.clone().narrow(1, PREFIX_GROUPS.len(), 1).reshape([b, d]);
        let (f, routing) = match &self.moe {
            Some(m) => {
                let (f, rho) = m.forward(h);
                (f, Some(rho))
            }
            None => (h, None),
        };
        let context = self.context_in.as_ref().map(|l| l.forward(f.clone()));
        let [_, n, d] = f.dims();
        let [_, hd] = self.project.weight.val().dims();
        let da = self.horizon_pos.val().dims()[1];
        let horizon = hd / da;
        let mut guidance = self
            .project
            .forward(f.reshape([b, n * d]))
            .reshape([b, horizon, da]);
        let bypass = match (&self.bypass, &z) {
            (Some(bp), Some(z)) => {
                let term = bp
                    .project
                    .forward(z.clone())
                    .reshape([b, horizon, da])
                    .mul(bp.alpha.val().unsqueeze_dim::<2>(0).unsqueeze_dim::<3>(0));
                guidance = guidance + term.clone();
                Some(term)
            }
            _ => None,
        };
        Condition {
            guidance,
            routing,
            bypass,
            z: z_out,
            context,
        }
    }

    /// The predicted velocity of the joint variable.
    ///
    /// # Shapes
    /// - `cond`: from [`RefNet::condition`] (`guidance` `[B, H, d_ae]`, `context` `[B, N, d_ae]`)
    /// - `x`: `[B, H, joint_dim]`, the noisy joint variable at time `s`
    /// - `s`: `[B]` flow times in `[0, 1]`
    /// - returns `[B, H, joint_dim]`
    pub fn velocity(&self, cond: &Condition, x: Tensor<3>, s: &[f32]) -> Tensor<3> {
        let [b, h, _] = x.dims();
        let da = self.horizon_pos.val().dims()[1];
        let device = x.device();
        let t = Tensor::<2>::from_data(TensorData::new(time_features(s, da), [b, da]), &device);
        let t = self.time[1]
            .forward(relu(self.time[0].forward(t)))
            .unsqueeze_dim(1);
        let pos = self.horizon_pos.val().unsqueeze_dim::<3>(0);
        let mut y = self.x_in.forward(x) + t + pos + cond.guidance.clone();
        for (i, blk) in self.blocks.iter().enumerate() {
            if let (Some(c), Some(ctx)) = (self.cross.get(i), &cond.context) {
                y = y.clone() + c.attn.attend(c.ln.forward(y), ctx.clone());
            }
            y = blk.forward(y);
        }
        debug_assert_eq!(y.dims()[1], h);
        self.head.forward(y)
    }

    /// The bypass gate `α` (None without the bypass).
    pub fn alpha(&self) -> Option<f32> {
        let b = self.bypass.as_ref()?;
        b.alpha
            .val()
            .into_data()
            .try_to_vec::<f32>()
            .ok()?
            .first()
            .copied()
    }
}

/// Sinusoidal features of the flow times: `[sin(s·ω_k), cos(s·ω_k)]` with `ω_k` log-spaced from 1
/// to 1000, `width` values per time (row-major `[len(s), width]`).
pub fn time_features(s: &[f32], width: usize) -> Vec<f32> {
    let half = (width / 2).max(1);
    let omega = |k: usize| 1000f32.powf(k as f32 / (half.max(2) - 1) as f32);
    s.iter()
        .flat_map(|s| {
            (0..width).map(move |j| {
                let k = j % half;
                if j < half {
                    (s * omega(k)).sin()
                } else {
                    (s * omega(k)).cos()
                }
            })
        })
        .collect()
}

impl Norm {
    /// # Shapes
    /// - `x`: `[B, N, d]` → `[B, N, d]`
    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let mean = x.clone().mean_dim(2);
        let centred = x - mean;
        let var = centred.clone().square().mean_dim(2);
        let y = centred / var.add_scalar(1e-5).sqrt();
        let g = self.gamma.val().unsqueeze_dim::<2>(0).unsqueeze_dim::<3>(0);
        let b = self.beta.val().unsqueeze_dim::<2>(0).unsqueeze_dim::<3>(0);
        y * g + b
    }
}

impl Attention {
    /// # Shapes
    /// - `x`: `[B, N, d]` → `[B, N, d]`
    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        self.attend(x.clone(), x)
    }

    /// Queries from `x` attending to keys and values from `ctx`.
    ///
    /// # Shapes
    /// - `x`: `[B, N, d]`, `ctx`: `[B, M, d]` → `[B, N, d]`
    fn attend(&self, x: Tensor<3>, ctx: Tensor<3>) -> Tensor<3> {
        let d = x.dims()[2];
        let q = self.q.forward(x);
        let k = self.k.forward(ctx.clone());
        let v = self.v.forward(ctx);
        let scores = q.matmul(k.swap_dims(1, 2)).div_scalar((d as f32).sqrt());
        self.o.forward(softmax(scores, 2).matmul(v))
    }
}

impl Block {
    /// # Shapes
    /// - `x`: `[B, N, d]` → `[B, N, d]`
    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let x = x.clone() + self.attn.forward(self.ln1.forward(x));
        x.clone()
            + self
                .down
                .forward(relu(self.up.forward(self.ln2.forward(x))))
    }
}

impl Moe {
    /// # Shapes
    /// - `h`: `[B, N, d]` → (`F` `[B, N, d]`, `ρ` `[B, N, M]`)
    fn forward(&self, h: Tensor<3>) -> (Tensor<3>, Tensor<3>) {
        let rho = softmax(self.router.forward(h.clone()), 2);
        let f = self
            .experts
            .iter()
            .enumerate()
            .map(|(m, e)| relu(e.forward(h.clone())) * rho.clone().narrow(2, m, 1))
            .reduce(|a, b| a + b)
            .unwrap_or(h);
        (f, rho)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::super::config::RefVariant;
    use super::*;

    fn small(variant: RefVariant) -> WrenchRefConfig {
        WrenchRefConfig {
            horizon: 6,
            history_len: 3,
            d_model: 8,
            d_action: 8,
            experts: 3,
            expert_blocks: 1,
            ..WrenchRefConfig::for_variant(variant)
        }
    }

    fn inputs(cfg: &WrenchRefConfig, b: usize, device: &Device) -> (Tensor<2>, Tensor<2>) {
        let w = wrench_input_dim(cfg);
        let p: Vec<f32> = (0..b * PREFIX_DIM)
            .map(|i| (i as f32 * 0.37).sin())
            .collect();
        let v: Vec<f32> = (0..b * w).map(|i| (i as f32 * 0.11).cos()).collect();
        (
            Tensor::from_data(TensorData::new(p, [b, PREFIX_DIM]), device),
            Tensor::from_data(TensorData::new(v, [b, w]), device),
        )
    }

    fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    #[test]
    fn every_variant_maps_its_inputs_to_velocities_of_the_joint_shape() {
        let device = Device::flex();
        for v in RefVariant::ALL {
            let cfg = small(v);
            let net = RefNet::init_inference(&cfg, &device);
            let (p, w) = inputs(&cfg, 2, &device);
            let c = net.condition(p, w);
            assert_eq!(c.guidance.dims(), [2, 6, 8], "{v:?}");
            let y = joint_dim(&cfg.switches);
            let x = Tensor::zeros([2, 6, y], &device);
            let u = net.velocity(&c, x, &[0.2, 0.9]);
            assert_eq!(u.dims(), [2, 6, y], "{v:?}");
            assert!(values(u).iter().all(|x| x.is_finite()));
            assert_eq!(c.routing.is_some(), cfg.switches.moe, "{v:?}");
            assert_eq!(c.z.dims(), [2, 8], "{v:?}: the compact token");
        }
    }

    #[test]
    fn the_zero_initialised_bypass_contributes_nothing_at_step_zero() {
        let device = Device::flex();
        let cfg = small(RefVariant::Full);
        let net = RefNet::init_inference(&cfg, &device);
        assert_eq!(net.alpha(), Some(0.0));
        let (p, w) = inputs(&cfg, 3, &device);
        let c = net.condition(p.clone(), w.clone());
        let term = values(c.bypass.unwrap());
        assert!(term.iter().all(|v| *v == 0.0), "α = 0 zeroes the bypass");
        // With α = 1 the same projection does contribute.
        let mut net = net;
        if let Some(b) = net.bypass.as_mut() {
            b.alpha =
                Param::from_tensor(Tensor::from_data(TensorData::new(vec![1.0], [1]), &device));
        }
        let term = values(net.condition(p, w).bypass.unwrap());
        assert!(term.iter().any(|v| *v != 0.0));
        assert_eq!(
            RefNet::init_inference(&small(RefVariant::NoBypass), &device).alpha(),
            None
        );
    }

    #[test]
    fn the_moe_weights_of_every_token_sum_to_one() {
        let device = Device::flex();
        let cfg = small(RefVariant::Full);
        let net = RefNet::init_inference(&cfg, &device);
        let (p, w) = inputs(&cfg, 4, &device);
        let rho = net.condition(p, w).routing.unwrap();
        let [b, n, m] = rho.dims();
        assert_eq!((b, n, m), (4, PREFIX_GROUPS.len() + 2, 3));
        for row in values(rho).chunks_exact(m) {
            assert!(row.iter().all(|r| (0.0..=1.0).contains(r)));
            assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-5, "{row:?}");
        }
    }

    #[test]
    fn the_same_config_builds_the_same_network() {
        let device = Device::flex();
        let cfg = small(RefVariant::TaVla);
        let (a, b) = (
            RefNet::init_inference(&cfg, &device),
            RefNet::init_inference(&cfg, &device),
        );
        let (p, w) = inputs(&cfg, 2, &device);
        assert_eq!(
            values(a.condition(p.clone(), w.clone()).guidance),
            values(b.condition(p, w).guidance)
        );
    }

    #[test]
    fn time_features_are_bounded_and_tell_times_apart() {
        let f = time_features(&[0.0, 0.5], 8);
        assert_eq!(f.len(), 16);
        assert!(f.iter().all(|v| v.abs() <= 1.0));
        assert_ne!(&f[..8], &f[8..]);
    }
}
