//! The sensor of one tactile pad: real pads do not report the true taxel map, so the map from
//! [`super::model`] is read through the errors real pads have — sample-and-hold at the sensor's own rate,
//! white noise, a slowly drifting bias, a fixed calibration gain error and saturation — with a seeded
//! RNG, so the same seed gives the same readings.

use super::model::{PadGeometry, wrench};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

/// Default sample rate, Hz.
const DEFAULT_RATE_HZ: f64 = 200.0;
/// Default white-noise standard deviation per taxel component, N.
const DEFAULT_NOISE_STD_N: f64 = 0.005;
/// Default bias random-walk intensity per taxel component, N/√s.
const DEFAULT_BIAS_DRIFT_N_PER_SQRT_S: f64 = 0.001;
/// Default saturation per taxel component, N.
const DEFAULT_SATURATION_N: f64 = 2.0;
/// Sample rate of the ideal sensor, Hz.
const IDEAL_RATE_HZ: f64 = 1000.0;
/// A sample slot counts as reached when the query time is within this fraction of a sample period
/// before it, so `k / rate_hz` reached by summing physics steps still samples despite rounding.
const SLOT_TOLERANCE_PERIODS: f64 = 1e-6;

/// The sensor model of the tactile pads (both pads share it; the gain error is per pad).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorConfig {
    /// Sample rate, Hz; samples fall at `k / rate_hz`, `k = 0, 1, 2, …`. Default: 200.
    pub rate_hz: f64,
    /// Gaussian white-noise standard deviation per taxel component, N. Default: 0.005.
    pub noise_std_n: f64,
    /// Bias random walk per taxel component, N/√s: at every sample `bias += N(0, (d·√Δt)²)` with `Δt` the
    /// time since the previous sample (the bias starts at 0 at t = 0). Default: 0.001.
    pub bias_drift_n_per_sqrt_s: f64,
    /// Fixed calibration gain error per pad `[left, right]`, dimensionless: `reading = (1 + g)·true`.
    /// Default: `[0.0, 0.0]`.
    pub gain_error: [f64; 2],
    /// Each taxel component is clipped to `±saturation_n` after gain, bias and noise, N. Default: 2.0.
    pub saturation_n: f64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        SensorConfig {
            rate_hz: DEFAULT_RATE_HZ,
            noise_std_n: DEFAULT_NOISE_STD_N,
            bias_drift_n_per_sqrt_s: DEFAULT_BIAS_DRIFT_N_PER_SQRT_S,
            gain_error: [0.0; 2],
            saturation_n: DEFAULT_SATURATION_N,
        }
    }
}

impl SensorConfig {
    /// A perfect sensor: 1 kHz, no noise, no drift, no gain error, no saturation (`f64::INFINITY`).
    pub fn ideal() -> Self {
        SensorConfig {
            rate_hz: IDEAL_RATE_HZ,
            noise_std_n: 0.0,
            bias_drift_n_per_sqrt_s: 0.0,
            gain_error: [0.0; 2],
            saturation_n: f64::INFINITY,
        }
    }

    /// Checks the ranges: `Err((field, detail))` names the first bad field (e.g. `"rate_hz"`,
    /// `"gain_error"`) and says what is wrong. `rate_hz` must be finite and > 0; `noise_std_n` and
    /// `bias_drift_n_per_sqrt_s` finite and ≥ 0; `saturation_n` > 0 (infinity allowed); each
    /// `gain_error` finite and > −1.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        positive_finite("rate_hz", self.rate_hz)?;
        nonneg_finite("noise_std_n", self.noise_std_n)?;
        nonneg_finite("bias_drift_n_per_sqrt_s", self.bias_drift_n_per_sqrt_s)?;
        for (pad, &g) in self.gain_error.iter().enumerate() {
            if !(g.is_finite() && g > -1.0) {
                let detail = format!("[{pad}] must be finite and > -1 (got {g})");
                return Err(("gain_error", detail));
            }
        }
        if self.saturation_n.is_nan() || self.saturation_n <= 0.0 {
            let detail = format!("must be > 0 (got {})", self.saturation_n);
            return Err(("saturation_n", detail));
        }
        Ok(())
    }
}

/// `Err` naming `field` unless `x` is finite and > 0.
fn positive_finite(field: &'static str, x: f64) -> Result<(), (&'static str, String)> {
    if x.is_finite() && x > 0.0 {
        Ok(())
    } else {
        Err((field, format!("must be finite and > 0 (got {x})")))
    }
}

/// `Err` naming `field` unless `x` is finite and ≥ 0.
fn nonneg_finite(field: &'static str, x: f64) -> Result<(), (&'static str, String)> {
    if x.is_finite() && x >= 0.0 {
        Ok(())
    } else {
        Err((field, format!("must be finite and >= 0 (got {x})")))
    }
}

/// One reading of one pad.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PadReading {
    /// Time the sample was taken, s (the `t_s` passed to [`PadSensor::sample`]).
    pub stamp_s: f64,
    /// Sensed per-taxel force, N, pad frame, row-major as in [`PadGeometry`].
    pub taxels_n: Vec<[f64; 3]>,
    /// Wrench `[fx, fy, fz, τx, τy, τz]` (N, N·m) about the pad centre computed from `taxels_n`.
    pub wrench: [f64; 6],
}

/// The sensor of one pad: sample-and-hold at `rate_hz` with noise, bias drift, gain error and saturation.
#[derive(Debug, Clone)]
pub struct PadSensor {
    config: SensorConfig,
    /// Gain error of this pad.
    gain: f64,
    rng: ChaCha8Rng,
    /// Current bias per taxel component, N.
    bias_n: Vec<[f64; 3]>,
    /// Index `k` of the next sample slot `k / rate_hz`.
    next_slot: u64,
    /// Time of the previous sample (0 before the first), s.
    last_sample_s: f64,
    latest: Option<PadReading>,
}

impl PadSensor {
    /// The sensor of pad `pad` (0 left, 1 right; it selects `config.gain_error[pad]`, any other index
    /// has no gain error) on a grid of `geom`, with its noise and drift drawn from `seed`. The bias starts
    /// at zero and the first sample is due at t = 0. `config` is taken as is; validate it with
    /// [`SensorConfig::check`].
    pub fn new(config: &SensorConfig, pad: usize, geom: &PadGeometry, seed: u64) -> Self {
        PadSensor {
            config: config.clone(),
            gain: config.gain_error.get(pad).copied().unwrap_or(0.0),
            rng: ChaCha8Rng::seed_from_u64(seed),
            bias_n: vec![[0.0; 3]; geom.taxels()],
            next_slot: 0,
            last_sample_s: 0.0,
            latest: None,
        }
    }

    /// True when a sample is due at time `t_s`: the next slot `k / rate_hz` has been reached (within a
    /// millionth of a period, so times built by summing steps are not missed to rounding).
    pub fn due(&self, t_s: f64) -> bool {
        self.slot_at(t_s) >= self.next_slot as f64
    }

    /// Takes a sample of the true taxel map at `t_s` (call only when [`due`](Self::due); a call when no
    /// sample is due is ignored and the held reading kept): applies the gain, the bias (advanced by the
    /// drift for the time since the previous sample), white noise and saturation, computes the wrench
    /// from the sensed taxels ([`wrench`]) and stores the reading. If slots were skipped (calls slower
    /// than `rate_hz`) the next sample is due at the first slot after `t_s`, without catching up.
    pub fn sample(&mut self, t_s: f64, geom: &PadGeometry, true_taxels: &[[f64; 3]]) {
        if !self.due(t_s) {
            return;
        }
        let drift_std_n = self.drift_std_n(t_s);
        self.bias_n.resize(true_taxels.len(), [0.0; 3]);
        let mut taxels_n = Vec::with_capacity(true_taxels.len());
        for (truth, bias) in true_taxels.iter().zip(self.bias_n.iter_mut()) {
            let mut sensed = [0.0; 3];
            for ((out, &f), b) in sensed.iter_mut().zip(truth).zip(bias.iter_mut()) {
                let [z_drift, z_noise] = standard_normal_pair(&mut self.rng);
                *b += drift_std_n * z_drift;
                let raw = (1.0 + self.gain) * f + *b + self.config.noise_std_n * z_noise;
                *out = saturate(raw, self.config.saturation_n);
            }
            taxels_n.push(sensed);
        }
        let wrench = wrench(geom, &taxels_n);
        self.latest = Some(PadReading {
            stamp_s: t_s,
            taxels_n,
            wrench,
        });
        self.next_slot = self.slot_at(t_s).floor().max(0.0) as u64 + 1;
        self.last_sample_s = t_s;
    }

    /// The latest reading, held until the next sample (None before the first sample).
    pub fn latest(&self) -> Option<&PadReading> {
        self.latest.as_ref()
    }

    /// `t_s` in sample periods, nudged forward by the rounding tolerance.
    fn slot_at(&self, t_s: f64) -> f64 {
        t_s * self.config.rate_hz + SLOT_TOLERANCE_PERIODS
    }

    /// Standard deviation of the bias step for the time since the previous sample, N.
    fn drift_std_n(&self, t_s: f64) -> f64 {
        let dt_s = (t_s - self.last_sample_s).max(0.0);
        self.config.bias_drift_n_per_sqrt_s * dt_s.sqrt()
    }
}

/// `v` clipped to `±limit` (NaN stays NaN; an infinite limit clips nothing).
fn saturate(v: f64, limit: f64) -> f64 {
    if v > limit {
        limit
    } else if v < -limit {
        -limit
    } else {
        v
    }
}

/// Two independent standard normal samples (Box–Muller).
fn standard_normal_pair(rng: &mut ChaCha8Rng) -> [f64; 2] {
    // `random::<f64>()` is in [0, 1); 1 − u is in (0, 1], so the logarithm is finite.
    let u1 = 1.0 - rng.random::<f64>();
    let u2 = rng.random::<f64>();
    let r = (-2.0 * u1.ln()).sqrt();
    let (s, c) = (TAU * u2).sin_cos();
    [r * c, r * s]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tactile::model::{PadContact, spread};

    fn geom() -> PadGeometry {
        PadGeometry::default()
    }

    /// A realistic true map: one pressing, shearing contact.
    fn pressed_map(g: &PadGeometry) -> Vec<[f64; 3]> {
        let mut out = vec![[0.0; 3]; g.taxels()];
        let c = PadContact {
            point_m: [0.002, -0.003, 0.0],
            force_n: [0.2, -0.1, 3.0],
        };
        spread(g, &[c], &mut out);
        out
    }

    fn only_noise(std_n: f64) -> SensorConfig {
        SensorConfig {
            noise_std_n: std_n,
            ..SensorConfig::ideal()
        }
    }

    /// Samples `n` times at the sensor's own slots and returns every reading.
    fn run(sensor: &mut PadSensor, g: &PadGeometry, map: &[[f64; 3]], n: usize) -> Vec<PadReading> {
        let rate = sensor.config.rate_hz;
        let mut readings = Vec::with_capacity(n);
        for k in 0..n {
            let t = k as f64 / rate;
            assert!(sensor.due(t), "slot {k} not due");
            sensor.sample(t, g, map);
            readings.extend(sensor.latest().cloned());
        }
        readings
    }

    fn mean_and_std(values: &[f64]) -> (f64, f64) {
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
        (mean, var.sqrt())
    }

    #[test]
    fn ideal_sensor_reads_the_true_map_and_wrench_exactly() {
        let g = geom();
        let truth = pressed_map(&g);
        let mut s = PadSensor::new(&SensorConfig::ideal(), 0, &g, 7);
        assert!(s.latest().is_none());
        s.sample(0.0, &g, &truth);
        let Some(r) = s.latest() else {
            panic!("no reading")
        };
        assert_eq!(r.stamp_s, 0.0);
        assert_eq!(r.taxels_n, truth);
        assert_eq!(r.wrench, wrench(&g, &truth));
        assert!(r.wrench[2] > 2.9);
    }

    #[test]
    fn white_noise_has_the_configured_std_and_zero_mean() {
        let g = geom();
        let std_n = 0.01;
        let n = 10_000;
        let mut s = PadSensor::new(&only_noise(std_n), 1, &g, 11);
        let readings = run(&mut s, &g, &vec![[0.0; 3]; g.taxels()], n);
        assert_eq!(readings.len(), n);
        // One component over time...
        let series: Vec<f64> = readings.iter().map(|r| r.taxels_n[13][1]).collect();
        let (mean, std) = mean_and_std(&series);
        println!(
            "noise: std {std:.5} N, mean {mean:.1e} N over {n} samples (configured {std_n} N)"
        );
        assert!((std - std_n).abs() < 0.1 * std_n, "std {std}");
        assert!(mean.abs() < 4.0 * std_n / (n as f64).sqrt(), "mean {mean}");
        // ...and every component pooled.
        let pooled: Vec<f64> = readings
            .iter()
            .flat_map(|r| r.taxels_n.iter().flatten().copied())
            .collect();
        let (mean, std) = mean_and_std(&pooled);
        assert!((std - std_n).abs() < 0.02 * std_n, "pooled std {std}");
        assert!(
            mean.abs() < 4.0 * std_n / (pooled.len() as f64).sqrt(),
            "pooled mean {mean}"
        );
    }

    #[test]
    fn noise_is_independent_between_neighbouring_taxels() {
        let g = geom();
        let mut s = PadSensor::new(&only_noise(0.01), 0, &g, 5);
        let readings = run(&mut s, &g, &vec![[0.0; 3]; g.taxels()], 5_000);
        let a: Vec<f64> = readings.iter().map(|r| r.taxels_n[20][2]).collect();
        let b: Vec<f64> = readings.iter().map(|r| r.taxels_n[21][2]).collect();
        let ((ma, sa), (mb, sb)) = (mean_and_std(&a), mean_and_std(&b));
        let cov = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x - ma) * (y - mb))
            .sum::<f64>()
            / (a.len() as f64 - 1.0);
        let corr = cov / (sa * sb);
        assert!(corr.abs() < 0.06, "correlation {corr}");
    }

    #[test]
    fn bias_variance_grows_as_drift_squared_times_time() {
        let g = geom();
        let drift = 0.01;
        let cfg = SensorConfig {
            bias_drift_n_per_sqrt_s: drift,
            ..SensorConfig::ideal()
        };
        let duration_s = 2.0;
        let samples = (duration_s * cfg.rate_hz) as usize + 1;
        let zero = vec![[0.0; 3]; g.taxels()];
        let mut bias = Vec::new();
        for seed in 0..10 {
            let mut s = PadSensor::new(&cfg, 0, &g, seed);
            let readings = run(&mut s, &g, &zero, samples);
            let Some(last) = readings.last() else {
                panic!("no readings")
            };
            assert_eq!(last.stamp_s, duration_s);
            // With only drift on, the reading of a zero map is the bias itself.
            assert_eq!(last.taxels_n, s.bias_n);
            bias.extend(last.taxels_n.iter().flatten().copied());
        }
        assert_eq!(bias.len(), 10 * 48 * 3);
        let var = bias.iter().map(|b| b * b).sum::<f64>() / bias.len() as f64;
        let expect = drift * drift * duration_s;
        println!(
            "drift: bias variance {var:.3e} N² after {duration_s} s vs d²·T = {expect:.3e} N²"
        );
        assert!(
            (var - expect).abs() < 0.2 * expect,
            "variance {var} vs {expect}"
        );
    }

    #[test]
    fn drift_is_a_random_walk_not_white_noise() {
        let g = geom();
        let cfg = SensorConfig {
            bias_drift_n_per_sqrt_s: 0.01,
            ..SensorConfig::ideal()
        };
        let mut s = PadSensor::new(&cfg, 0, &g, 3);
        let readings = run(&mut s, &g, &vec![[0.0; 3]; g.taxels()], 1000);
        // Consecutive readings differ by one small step (σ = d·√(1 ms) ≈ 3e-4 N), far less than the spread.
        let series: Vec<f64> = readings.iter().map(|r| r.taxels_n[0][0]).collect();
        let max_step = series
            .windows(2)
            .map(|w| (w[1] - w[0]).abs())
            .fold(0.0, f64::max);
        assert!(max_step < 0.01 * 0.001f64.sqrt() * 6.0, "step {max_step}");
        assert_eq!(series[0], 0.0, "the bias starts at zero at t = 0");
    }

    #[test]
    fn gain_error_scales_a_constant_map_per_pad() {
        let g = geom();
        let cfg = SensorConfig {
            gain_error: [0.1, -0.2],
            ..SensorConfig::ideal()
        };
        let map = vec![[0.25, -0.5, 1.0]; g.taxels()];
        for (pad, factor) in [(0, 1.1), (1, 0.8)] {
            let mut s = PadSensor::new(&cfg, pad, &g, 1);
            s.sample(0.0, &g, &map);
            let Some(r) = s.latest() else {
                panic!("no reading")
            };
            for f in &r.taxels_n {
                for k in 0..3 {
                    assert!(
                        (f[k] - factor * map[0][k]).abs() < 1e-12,
                        "pad {pad}: {f:?}"
                    );
                }
            }
            assert!((r.wrench[2] - factor * 48.0).abs() < 1e-9);
        }
    }

    #[test]
    fn saturation_clips_each_component_to_exactly_the_limit() {
        let g = geom();
        let cfg = SensorConfig {
            saturation_n: 2.0,
            ..SensorConfig::ideal()
        };
        let mut map = vec![[5.0, -7.0, 1.5]; g.taxels()];
        map[3] = [-2.5, 2.0, 0.0];
        let mut s = PadSensor::new(&cfg, 0, &g, 1);
        s.sample(0.0, &g, &map);
        let Some(r) = s.latest() else {
            panic!("no reading")
        };
        assert_eq!(r.taxels_n[0], [2.0, -2.0, 1.5]);
        assert_eq!(r.taxels_n[3], [-2.0, 2.0, 0.0]);
        assert_eq!(r.wrench, wrench(&g, &r.taxels_n));
    }

    #[test]
    fn saturation_applies_after_noise_and_bias() {
        let g = geom();
        let cfg = SensorConfig {
            noise_std_n: 0.5,
            saturation_n: 0.1,
            ..SensorConfig::default()
        };
        let mut s = PadSensor::new(&cfg, 0, &g, 9);
        let readings = run(&mut s, &g, &vec![[0.0; 3]; g.taxels()], 50);
        let all: Vec<f64> = readings
            .iter()
            .flat_map(|r| r.taxels_n.iter().flatten().copied())
            .collect();
        assert!(all.iter().all(|v| v.abs() <= 0.1));
        assert!(all.contains(&0.1) && all.contains(&-0.1));
    }

    /// Steps a clock by `dt_s` (accumulating, as a simulator does) for `steps` steps and counts samples.
    fn count_samples(rate_hz: f64, dt_s: f64, steps: usize) -> (usize, Vec<f64>) {
        let g = geom();
        let cfg = SensorConfig {
            rate_hz,
            ..SensorConfig::ideal()
        };
        let mut s = PadSensor::new(&cfg, 0, &g, 1);
        let map = vec![[0.0; 3]; g.taxels()];
        let mut stamps = Vec::new();
        let mut t = 0.0;
        for _ in 0..steps {
            if s.due(t) {
                s.sample(t, &g, &map);
                stamps.extend(s.latest().map(|r| r.stamp_s));
            }
            t += dt_s;
        }
        (stamps.len(), stamps)
    }

    #[test]
    fn cadence_gives_rate_hz_samples_per_second_of_1khz_steps() {
        let (n, stamps) = count_samples(200.0, 0.001, 1000);
        assert_eq!(n, 200);
        // Every 5th step, despite the accumulated clock's rounding.
        for (k, t) in stamps.iter().enumerate() {
            assert!((t - k as f64 * 0.005).abs() < 1e-9, "sample {k} at {t}");
        }
        assert_eq!(count_samples(300.0, 0.001, 1000).0, 300);
        assert_eq!(count_samples(1000.0, 0.001, 1000).0, 1000);
    }

    #[test]
    fn calls_slower_than_the_rate_sample_every_call_without_bursts() {
        assert_eq!(count_samples(2000.0, 0.001, 1000).0, 1000);
    }

    #[test]
    fn reading_is_held_between_samples_and_off_slot_calls_are_ignored() {
        let g = geom();
        let cfg = SensorConfig {
            rate_hz: 100.0,
            ..SensorConfig::default()
        };
        let mut s = PadSensor::new(&cfg, 0, &g, 4);
        assert!(s.due(0.0));
        s.sample(0.0, &g, &pressed_map(&g));
        let held = s.latest().cloned();
        assert!(!s.due(0.005));
        assert!(!s.due(0.0099));
        s.sample(0.005, &g, &vec![[0.0; 3]; g.taxels()]);
        assert_eq!(s.latest().cloned(), held);
        assert!(s.due(0.01));
    }

    #[test]
    fn same_seed_repeats_and_different_seeds_differ() {
        let g = geom();
        let cfg = SensorConfig::default();
        let truth = pressed_map(&g);
        let read = |seed: u64| {
            let mut s = PadSensor::new(&cfg, 0, &g, seed);
            run(&mut s, &g, &truth, 20)
        };
        let a = read(42);
        assert_eq!(a, read(42));
        let b = read(43);
        assert_eq!(a.len(), b.len());
        for (ra, rb) in a.iter().zip(&b) {
            assert_ne!(ra.taxels_n, rb.taxels_n);
        }
        assert_ne!(a[0].taxels_n, truth, "the default sensor is noisy");
    }

    #[test]
    fn default_and_ideal_configs_pass_the_check() {
        assert_eq!(SensorConfig::default().check(), Ok(()));
        assert_eq!(SensorConfig::ideal().check(), Ok(()));
        let d = SensorConfig::default();
        assert_eq!(
            (d.rate_hz, d.noise_std_n, d.bias_drift_n_per_sqrt_s),
            (200.0, 0.005, 0.001)
        );
        assert_eq!((d.gain_error, d.saturation_n), ([0.0, 0.0], 2.0));
    }

    #[test]
    fn check_names_the_field_of_each_bad_value() {
        let ok = SensorConfig::default();
        let cases: Vec<(SensorConfig, &str)> = vec![
            (
                SensorConfig {
                    rate_hz: 0.0,
                    ..ok.clone()
                },
                "rate_hz",
            ),
            (
                SensorConfig {
                    rate_hz: -5.0,
                    ..ok.clone()
                },
                "rate_hz",
            ),
            (
                SensorConfig {
                    rate_hz: f64::INFINITY,
                    ..ok.clone()
                },
                "rate_hz",
            ),
            (
                SensorConfig {
                    rate_hz: f64::NAN,
                    ..ok.clone()
                },
                "rate_hz",
            ),
            (
                SensorConfig {
                    noise_std_n: -0.1,
                    ..ok.clone()
                },
                "noise_std_n",
            ),
            (
                SensorConfig {
                    noise_std_n: f64::NAN,
                    ..ok.clone()
                },
                "noise_std_n",
            ),
            (
                SensorConfig {
                    bias_drift_n_per_sqrt_s: -1e-3,
                    ..ok.clone()
                },
                "bias_drift_n_per_sqrt_s",
            ),
            (
                SensorConfig {
                    saturation_n: 0.0,
                    ..ok.clone()
                },
                "saturation_n",
            ),
            (
                SensorConfig {
                    saturation_n: -1.0,
                    ..ok.clone()
                },
                "saturation_n",
            ),
            (
                SensorConfig {
                    saturation_n: f64::NAN,
                    ..ok.clone()
                },
                "saturation_n",
            ),
            (
                SensorConfig {
                    gain_error: [-1.0, 0.0],
                    ..ok.clone()
                },
                "gain_error",
            ),
            (
                SensorConfig {
                    gain_error: [0.0, -1.5],
                    ..ok.clone()
                },
                "gain_error",
            ),
            (
                SensorConfig {
                    gain_error: [f64::NAN, 0.0],
                    ..ok.clone()
                },
                "gain_error",
            ),
            (
                SensorConfig {
                    gain_error: [0.0, f64::INFINITY],
                    ..ok.clone()
                },
                "gain_error",
            ),
        ];
        for (cfg, field) in cases {
            match cfg.check() {
                Err((name, detail)) => {
                    assert_eq!(name, field, "{cfg:?}");
                    assert!(detail.contains("got"), "{detail}");
                }
                Ok(()) => panic!("{cfg:?} passed the check"),
            }
        }
        assert_eq!(
            SensorConfig {
                gain_error: [-0.99, 3.0],
                ..ok
            }
            .check(),
            Ok(())
        );
    }
}
