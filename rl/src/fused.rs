//! One-pass Adam and Polyak (EMA) updates for the learner (the Polyak rule itself is
//! `torl_policy::average`, shared with the learned reference's weight EMA).
//!
//! burn's `Adam` makes about a dozen whole-tensor passes per parameter (each a fresh buffer), and
//! the target EMA three. Over the critics' 1.2 M parameters every step (and the actor's 0.3 M every 2nd) those memory-bound passes were a
//! visible share of the update next to the gemm kernels (`docs/learner-speed.md`).
//! Here each is one loop over the raw `f32` buffers.
//!
//! The arithmetic is burn's, operation for operation and in the same order (`f32`, no fused
//! multiply-add), with one addition: Adam's moments are flushed to zero where they turn
//! subnormal (burn keeps them, and each later operation on them then costs ~100 cycles). Away from
//! that, the results are bit-identical to `burn::optim::Adam` and to
//! `θ'·(1 − τ) + θ·τ`; the optimizer state is burn's own [`AdamState`], so checkpoints written by
//! either load in the other. A tensor that is not `f32` takes burn's path.

use burn::optim::{AdamConfig, AdamState, AdaptiveMomentumState, LearningRate, Optimizer};
use burn::tensor::{Device, Tensor, TensorData};

/// Adam (no weight decay, no AMSGrad) whose step is one pass over parameter, gradient and moments.
#[derive(Clone)]
pub struct FusedAdam {
    beta_1: f32,
    beta_2: f32,
    epsilon: f32,
    /// For tensors that are not `f32`.
    fallback: burn::optim::Adam,
}

impl FusedAdam {
    /// Adam with the given decay rates and ε (burn's parameterisation).
    pub fn new(beta_1: f32, beta_2: f32, epsilon: f32) -> Self {
        FusedAdam {
            beta_1,
            beta_2,
            epsilon,
            fallback: AdamConfig::new()
                .with_beta_1(beta_1)
                .with_beta_2(beta_2)
                .with_epsilon(epsilon)
                .build(),
        }
    }
}

/// The moments after one step and the parameter update, in place:
/// `m ← m·β₁ + g·(1−β₁)`, `v ← v·β₂ + g²·(1−β₂)`, `p ← p − (m·c / (√v + ε·b)) · lr` with the
/// bias corrections `b = √(1 − β₂ᵗ)`, `c = b / (1 − β₁ᵗ)`. `first`: the moments start from zero
/// (burn then computes `g·(1−β₁)` and `g²·(1−β₂)` directly, which is the same value).
#[allow(clippy::too_many_arguments)]
fn adam_pass(
    p: &mut [f32],
    g: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    betas: [f32; 2],
    epsilon: f32,
    time: i32,
    lr: f32,
    first: bool,
) {
    let [b1, b2] = betas;
    let (f1, f2) = (1.0 - b1, 1.0 - b2);
    let bias2_sqrt = (1.0 - b2.powi(time)).sqrt();
    let combined = bias2_sqrt / (1.0 - b1.powi(time));
    let eps = epsilon * bias2_sqrt;
    for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
        let (m1, m2) = if first {
            (g * f1, (g * g) * f2)
        } else {
            (*m * b1 + g * f1, *v * b2 + (g * g) * f2)
        };
        // Subnormal moments (the decaying moments of a unit whose gradient went to zero) would
        // make every later step of this pass ~100× slower on x86; their update is ~1e-38·lr.
        let (m1, m2) = (flush_subnormal(m1), flush_subnormal(m2));
        *m = m1;
        *v = m2;
        *p -= ((m1 * combined) / (m2.sqrt() + eps)) * lr;
    }
}

/// `x`, or 0 where `x` is subnormal.
fn flush_subnormal(x: f32) -> f32 {
    if x.is_subnormal() { 0.0 } else { x }
}

impl Optimizer for FusedAdam {
    type State<const D: usize> = AdamState<D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        param: Tensor<D>,
        grad: Tensor<D>,
        state: Option<AdamState<D>>,
    ) -> (Tensor<D>, Option<AdamState<D>>) {
        let device = param.device();
        let (mut p, g) = (param.into_data(), grad.into_data());
        let amsgrad = state
            .as_ref()
            .is_some_and(|s| s.momentum.max_moment_2.is_some());
        // The moments are the optimizer's alone, so taking their data does not copy.
        let (time, first, mut m, mut v) = match state {
            Some(s) if !amsgrad => (
                s.momentum.time + 1,
                false,
                s.momentum.moment_1.into_data(),
                s.momentum.moment_2.into_data(),
            ),
            Some(s) => {
                let (p, g) = (Tensor::from_data(p, &device), Tensor::from_data(g, &device));
                return self.fallback.step(lr, p, g, Some(s));
            }
            None => {
                let zeros = TensorData::zeros::<f32, _>(p.shape().clone());
                (1, true, zeros.clone(), zeros)
            }
        };
        match (
            p.as_mut_slice::<f32>(),
            g.as_slice::<f32>(),
            m.as_mut_slice::<f32>(),
            v.as_mut_slice::<f32>(),
        ) {
            (Ok(ps), Ok(gs), Ok(ms), Ok(vs)) if gs.len() == ps.len() && ms.len() == ps.len() => {
                adam_pass(
                    ps,
                    gs,
                    ms,
                    vs,
                    [self.beta_1, self.beta_2],
                    self.epsilon,
                    time as i32,
                    lr as f32,
                    first,
                )
            }
            _ => {
                let state = (!first).then(|| {
                    AdamState::new(AdaptiveMomentumState::new(
                        time - 1,
                        Tensor::from_data(m, &device),
                        Tensor::from_data(v, &device),
                    ))
                });
                let (p, g) = (Tensor::from_data(p, &device), Tensor::from_data(g, &device));
                return self.fallback.step(lr, p, g, state);
            }
        }
        let momentum = AdaptiveMomentumState::new(
            time,
            Tensor::from_data(m, &device),
            Tensor::from_data(v, &device),
        );
        (
            Tensor::from_data(p, &device),
            Some(AdamState::new(momentum)),
        )
    }

    fn to_device<const D: usize>(state: AdamState<D>, device: &Device) -> AdamState<D> {
        burn::optim::Adam::to_device(state, device)
    }
}

pub use torl_policy::average::polyak_tensor;

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random(n: usize, seed: u64, device: &Device) -> Tensor<2> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let v: Vec<f32> = (0..n * 3).map(|_| rng.random_range(-1.0..1.0)).collect();
        Tensor::from_data(TensorData::new(v, [n, 3]), device)
    }

    fn bits(t: &Tensor<2>) -> Vec<u32> {
        t.to_data()
            .try_to_vec::<f32>()
            .unwrap()
            .iter()
            .map(|x| x.to_bits())
            .collect()
    }

    #[test]
    fn fused_adam_is_bit_identical_to_burns_adam_over_several_steps() {
        let device = Device::flex();
        let burn_adam = AdamConfig::new()
            .with_beta_1(0.9)
            .with_beta_2(0.999)
            .with_epsilon(1e-8)
            .build();
        let fused = FusedAdam::new(0.9, 0.999, 1e-8);
        let (mut p_burn, mut p_fused) = (random(50, 1, &device), random(50, 1, &device));
        let (mut s_burn, mut s_fused) = (None, None);
        for step in 0..5 {
            let g = random(50, 10 + step, &device);
            let (p, s) = burn_adam.step(3e-4, p_burn, g.clone(), s_burn);
            (p_burn, s_burn) = (p, s);
            let (p, s) = fused.step(3e-4, p_fused, g, s_fused);
            (p_fused, s_fused) = (p, s);
            assert_eq!(
                bits(&p_burn),
                bits(&p_fused),
                "parameters after step {step}"
            );
        }
        let (b, f) = (s_burn.unwrap().momentum, s_fused.unwrap().momentum);
        assert_eq!(b.time, f.time);
        assert_eq!(bits(&b.moment_1), bits(&f.moment_1));
        assert_eq!(bits(&b.moment_2), bits(&f.moment_2));
    }

    #[test]
    fn moments_that_decay_into_the_subnormal_range_are_flushed_to_zero() {
        // Just above f32::MIN_POSITIVE (1.1755e-38); one decay step takes both below it.
        let (mut p, mut m, mut v) = ([0.5_f32], [1.2e-38_f32], [1.176e-38_f32]);
        // A dead unit: zero gradient, so both moments only decay.
        adam_pass(
            &mut p,
            &[0.0],
            &mut m,
            &mut v,
            [0.9, 0.999],
            1e-8,
            7,
            3e-4,
            false,
        );
        assert_eq!(
            (m[0], v[0]),
            (0.0, 0.0),
            "both decayed moments are subnormal"
        );
        assert_eq!(p[0], 0.5);
        let (mut m, mut v) = ([1e-3_f32], [1e-3_f32]);
        adam_pass(
            &mut p,
            &[0.0],
            &mut m,
            &mut v,
            [0.9, 0.999],
            1e-8,
            7,
            3e-4,
            false,
        );
        assert_eq!(
            (m[0], v[0]),
            (1e-3 * 0.9, 1e-3 * 0.999),
            "normal moments decay as in burn"
        );
    }
}
