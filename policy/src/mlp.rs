//! The plain MLP both learners build: linear layers with ReLU between them, PyTorch's default
//! initialisation drawn from a seeded stream, and deterministic parameter ids (so saved optimizer
//! state matches the parameters of any network built from the same config).

use burn::module::{Param, ParamId};
use burn::nn::Linear;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// An MLP as a list of linear layers; ReLU between them, none after the last.
pub type Mlp = Vec<Linear>;

/// Layers `dims[0] → dims[1] → … → dims[n]`, weights and biases `U(±1/√fan_in)` drawn from `rng`
/// in layer order, parameter ids numbered on from `ids`. On an autodiff `device` the parameters
/// require gradients.
pub fn mlp(dims: &[usize], rng: &mut ChaCha8Rng, ids: &mut u64, device: &Device) -> Mlp {
    dims.windows(2)
        .map(|w| linear(w[0], w[1], rng, ids, device))
        .collect()
}

/// One layer `i → o`, initialised as in [`mlp`].
pub fn linear(i: usize, o: usize, rng: &mut ChaCha8Rng, ids: &mut u64, device: &Device) -> Linear {
    let k = 1.0 / (i as f32).sqrt();
    let weight: Vec<f32> = (0..i * o).map(|_| rng.random_range(-k..k)).collect();
    let bias: Vec<f32> = (0..o).map(|_| rng.random_range(-k..k)).collect();
    Linear {
        weight: param(weight, [i, o], ids, device),
        bias: Some(param(bias, [o], ids, device)),
    }
}

/// A parameter holding `values` in `shape`, with the next id after `ids`.
pub fn param<const D: usize>(
    values: Vec<f32>,
    shape: [usize; D],
    ids: &mut u64,
    device: &Device,
) -> Param<Tensor<D>> {
    *ids += 1;
    Param::initialized(
        ParamId::from(*ids),
        Tensor::from_data(TensorData::new(values, shape), device).require_grad(),
    )
}

/// The forward pass.
///
/// # Shapes
/// - `x`: `[B, in]` → `[B, out]`
pub fn mlp_forward(net: &[Linear], x: Tensor<2>) -> Tensor<2> {
    let last = net.len().saturating_sub(1);
    net.iter().enumerate().fold(x, |h, (i, layer)| {
        let y = layer.forward(h);
        if i < last { relu(y) } else { y }
    })
}
