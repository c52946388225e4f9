//! Exponential moving averages of a network's weights: the critics' and the actor's target
//! networks of online refinement (`θ' ← θ'·(1 − τ) + θ·τ` after each update) and the weight EMA
//! the learned reference is saved with. One rule for both, so they cannot drift apart.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::Tensor;

/// `θ' ← θ'·(1 − τ) + θ·τ` in one pass over the raw `f32` buffers (burn's three-pass form for
/// anything but two `f32` tensors of one shape; the results are bit-identical).
pub fn polyak_tensor<const D: usize>(target: Tensor<D>, online: Tensor<D>, tau: f64) -> Tensor<D> {
    let device = target.device();
    let (mut t, s) = (target.into_data(), online.to_data());
    let (keep, take) = ((1.0 - tau) as f32, tau as f32);
    match (t.as_mut_slice::<f32>(), s.as_slice::<f32>()) {
        (Ok(ts), Ok(ss)) if ts.len() == ss.len() => {
            ts.iter_mut()
                .zip(ss)
                .for_each(|(t, &s)| *t = *t * keep + s * take);
            Tensor::from_data(t, &device)
        }
        _ => {
            let (t, s) = (Tensor::from_data(t, &device), Tensor::from_data(s, &device));
            t.mul_scalar(1.0 - tau) + s.mul_scalar(tau)
        }
    }
}

/// Collects a module's float parameters (plain values, flattened) in visiting order.
struct Collect(Vec<Tensor<1>>);

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let t = param.val().inner();
        let n = t.shape().num_elements();
        self.0.push(t.reshape([n]));
    }
}

/// Moves each parameter toward the collected online value by `tau`.
struct Polyak {
    src: std::vec::IntoIter<Tensor<1>>,
    tau: f64,
}

impl ModuleMapper for Polyak {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        match self.src.next() {
            Some(src) => {
                let tau = self.tau;
                param.map(|t| {
                    let s: Tensor<D> = src.reshape(t.dims());
                    polyak_tensor(t, s, tau)
                })
            }
            None => param,
        }
    }
}

/// `target` with every parameter moved toward `online`'s by `tau` (the two of one architecture).
pub fn polyak<M: Module>(target: M, online: &M, tau: f64) -> M {
    let mut c = Collect(Vec::new());
    online.visit(&mut c);
    target.map(&mut Polyak {
        src: c.0.into_iter(),
        tau,
    })
}

/// The weight of the online value in an EMA of decay `decay` after `updates` updates:
/// `1 − min(decay, (1 + n)/(10 + n))`, so an average over few updates is not held near the
/// initial weights (the warm-up of common EMA implementations). 1 (no averaging) at decay 0.
pub fn ema_weight(decay: f64, updates: u64) -> f64 {
    let n = updates as f64;
    1.0 - decay.min((1.0 + n) / (10.0 + n)).max(0.0)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use burn::tensor::{Device, TensorData};

    #[test]
    fn the_one_pass_average_is_bit_identical_to_the_three_pass_form() {
        let device = Device::flex();
        let values = |phase: f32| -> Tensor<2> {
            let v: Vec<f32> = (0..120).map(|i| (i as f32 * 0.37 + phase).sin()).collect();
            Tensor::from_data(TensorData::new(v, [40, 3]), &device)
        };
        let (target, online, tau) = (values(0.0), values(1.0), 0.005);
        let three = target.clone().mul_scalar(1.0 - tau) + online.clone().mul_scalar(tau);
        let one = polyak_tensor(target, online, tau);
        let bits = |t: Tensor<2>| -> Vec<u32> {
            let v = t.into_data().try_to_vec::<f32>().unwrap();
            v.iter().map(|x| x.to_bits()).collect()
        };
        assert_eq!(bits(three), bits(one));
    }

    #[test]
    fn the_ema_weight_warms_up_then_holds_at_one_minus_the_decay() {
        assert_eq!(ema_weight(0.0, 5), 1.0);
        assert!((ema_weight(0.999, 0) - 0.9).abs() < 1e-12);
        assert!(ema_weight(0.999, 100) > 0.001);
        assert!((ema_weight(0.999, 1_000_000) - 0.001).abs() < 1e-12);
    }
}
