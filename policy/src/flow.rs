//! Flow matching, the pure parts (paper §3.1, "Joint action-and-wrench prediction"): the
//! interpolation between noise and data, the velocity the model regresses, and the Euler sampler
//! that solves the learned flow from noise (`s = 0`) to a sample (`s = 1`).
//!
//! Convention (π0's, with the paper's direction): `x_s = (1 − s)·ε + s·y` with `ε ~ N(0, I)`, so
//! the target velocity is `u = y − ε` whatever `s` is, and integrating `dx/ds = v(x, s)` from
//! `s = 0` to `1` carries noise to data.

/// `x_s = (1 − s)·ε + s·y`, elementwise.
pub fn interpolate(noise: &[f32], data: &[f32], s: f32) -> Vec<f32> {
    noise
        .iter()
        .zip(data)
        .map(|(e, y)| (1.0 - s) * e + s * y)
        .collect()
}

/// The regression target `u = y − ε`.
pub fn target_velocity(noise: &[f32], data: &[f32]) -> Vec<f32> {
    data.iter().zip(noise).map(|(y, e)| y - e).collect()
}

/// Integrates `dx/ds = velocity(x, s)` from `s = 0` to `1` in `steps` equal Euler steps, starting
/// from the noise `x`; `velocity` sees the current state and the step's start time.
pub fn euler_sample<E>(
    mut x: Vec<f32>,
    steps: usize,
    mut velocity: impl FnMut(&[f32], f32) -> Result<Vec<f32>, E>,
) -> Result<Vec<f32>, E> {
    let n = steps.max(1);
    let ds = 1.0 / n as f32;
    for i in 0..n {
        let v = velocity(&x, i as f32 * ds)?;
        x.iter_mut().zip(&v).for_each(|(x, v)| *x += ds * v);
    }
    Ok(x)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::wrench_ref::standard_normal as normal;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn interpolation_runs_from_noise_to_data_at_the_target_velocity() {
        let (e, y) = ([1.0, -2.0], [3.0, 0.5]);
        assert_eq!(interpolate(&e, &y, 0.0), e.to_vec());
        assert_eq!(interpolate(&e, &y, 1.0), y.to_vec());
        let u = target_velocity(&e, &y);
        assert_eq!(u, vec![2.0, 2.5]);
        // d x_s / ds is u everywhere on the straight path.
        let (a, b) = (interpolate(&e, &y, 0.25), interpolate(&e, &y, 0.75));
        for i in 0..2 {
            assert!(((b[i] - a[i]) / 0.5 - u[i]).abs() < 1e-6);
        }
    }

    #[test]
    fn the_sampler_carries_noise_to_a_known_gaussian_under_its_exact_flow() {
        // For y ~ N(μ, σ²) the marginal velocity of x_s = (1−s)ε + s·y is known in closed form:
        // v(x, s) = μ + (sσ² − (1−s)) / ((1−s)² + s²σ²) · (x − sμ).
        let (mu, sigma) = (2.0_f32, 0.5_f32);
        let v = |x: &[f32], s: f32| -> Result<Vec<f32>, ()> {
            let var = (1.0 - s).powi(2) + s * s * sigma * sigma;
            let k = (s * sigma * sigma - (1.0 - s)) / var;
            Ok(x.iter().map(|x| mu + k * (x - s * mu)).collect())
        };
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let noise: Vec<f32> = (0..20_000).map(|_| normal(&mut rng)).collect();
        let y = euler_sample(noise, 200, v).unwrap();
        let n = y.len() as f32;
        let mean = y.iter().sum::<f32>() / n;
        let std = (y.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / n).sqrt();
        assert!((mean - mu).abs() < 0.02, "mean {mean}");
        assert!((std - sigma).abs() < 0.02, "std {std}");
    }

    #[test]
    fn one_euler_step_of_a_constant_field_lands_exactly() {
        let x = euler_sample(vec![0.0, 1.0], 1, |_, _| Ok::<_, ()>(vec![2.0, -1.0])).unwrap();
        assert_eq!(x, vec![2.0, 0.0]);
    }
}
