//! The batched formulas of the refiner's update (eqs. 3–4), one tensor op per term, exactly the
//! scalar rules of [`crate::targets`] (tested against them).

use burn::tensor::activation::relu;
use burn::tensor::{Tensor, TensorData};

use crate::config::TargetConfig;

/// A target critic pair's value clipped to `range` before it is bootstrapped from, per sample
/// ([`crate::targets::clip_bootstrap`]).
///
/// # Shapes
/// - `next_q_min`: `[B, 1]` → `[B, 1]`
pub fn clip_bootstraps(next_q_min: Tensor<2>, range: [f64; 2]) -> Tensor<2> {
    next_q_min.clamp(range[0], range[1])
}

/// `y_task = R + (1 − d) γ^n min_i Q_task^(i)(c', Ā')` per sample ([`crate::targets::task_target`]),
/// with `discount` = γ^n for the `n` control steps each chunk spans to its successor
/// ([`crate::targets::span_discount`]; γ^K when the successor follows directly).
///
/// # Shapes
/// - `ret`, `terminated` (0/1), `next_q_min`, `discount`: `[B, 1]` → `[B, 1]`
pub fn task_targets(
    ret: Tensor<2>,
    terminated: Tensor<2>,
    next_q_min: Tensor<2>,
    discount: Tensor<2>,
) -> Tensor<2> {
    let keep = terminated.neg().add_scalar(1.0);
    ret + keep * next_q_min * discount
}

/// `y_ic = R − c_int m + (1 − d)(1 − m) γ^n min_i Q_ic^(i)(c', Ā')` per sample (eq. 3,
/// [`crate::targets::ic_target`]), `discount` = γ^n as in [`task_targets`].
///
/// # Shapes
/// - `ret`, `boundary` (0/1), `terminated` (0/1), `next_q_min`, `discount`: `[B, 1]` → `[B, 1]`
pub fn ic_targets(
    ret: Tensor<2>,
    boundary: Tensor<2>,
    terminated: Tensor<2>,
    next_q_min: Tensor<2>,
    intervention_cost: f64,
    discount: Tensor<2>,
) -> Tensor<2> {
    let keep = terminated.neg().add_scalar(1.0) * boundary.clone().neg().add_scalar(1.0);
    ret - boundary.mul_scalar(intervention_cost) + keep * next_q_min * discount
}

/// `L_bc = Σ_j Σ_d w_d (a_φ,j,d − a_bc,j,d)²` per sample ([`crate::targets::bc_loss`]), `weights`
/// = `w` per action dimension, tiled over the chunk's steps (step-major, 7 values a step: element
/// `i` has weight `w[i mod 7]`).
///
/// # Shapes
/// - `actor`, `bc`: `[B, A]` → `[B, 1]`
pub fn bc_losses(actor: Tensor<2>, bc: Tensor<2>, weights: &[f64; 7]) -> Tensor<2> {
    let d = actor - bc;
    let sq = d.clone() * d;
    if weights.iter().all(|w| *w == 1.0) {
        return sq.sum_dim(1);
    }
    let [_, a] = sq.dims();
    let tiled: Vec<f32> = (0..a).map(|i| weights[i % 7] as f32).collect();
    let w = Tensor::<2>::from_data(TensorData::new(tiled, [1, a]), &sq.device());
    (sq * w).sum_dim(1)
}

/// `ΔQ_ic = [min Q_ic(c, A_ref) − min Q_ic(c, A_φ)]_+` per sample ([`crate::targets::ic_hinge`]).
///
/// # Shapes
/// - `q_ref_min`, `q_actor_min`: `[B, 1]` → `[B, 1]`
pub fn ic_hinges(q_ref_min: Tensor<2>, q_actor_min: Tensor<2>) -> Tensor<2> {
    relu(q_ref_min - q_actor_min)
}

/// The actor loss of eq. (4): `λ_bc mean(L_bc) − λ_task mean(min Q_task(c, A_φ)) + λ_ic mean(ΔQ_ic)`
/// ([`crate::targets::actor_loss`]); `hinge = None` drops the IC term (`no-ic`).
///
/// # Shapes
/// - `bc`, `q_task_actor_min`, `hinge`: `[B, 1]` → `[1]`
pub fn actor_objective(
    bc: Tensor<2>,
    q_task_actor_min: Tensor<2>,
    hinge: Option<Tensor<2>>,
    config: &TargetConfig,
) -> Tensor<1> {
    let loss = bc.mean().mul_scalar(config.lambda_bc)
        - q_task_actor_min.mean().mul_scalar(config.lambda_task);
    match hinge {
        Some(h) => loss + h.mean().mul_scalar(config.lambda_ic),
        None => loss,
    }
}
