//! The simulated pads on a calibration bench: each pad's sensor model (noise, bias drift, gain
//! error, saturation) under a known normal load spread evenly over its taxels, sampled at the
//! sensor's rate into the frames a tactile input delivers. `torl pads calibrate --source sim`
//! calibrates these, so a calibration can be checked against the scene's configured gain error.

use super::TactileConfig;
use super::model::PadGeometry;
use super::sensor::PadSensor;
use torl_hw::types::{TactileFrame, WRENCH_DIM};

/// Both pads' sensors on the bench, with their own clock.
pub struct Bench {
    geometry: PadGeometry,
    sensors: [PadSensor; 2],
    period_s: f64,
    t_s: f64,
}

impl Bench {
    /// The pads of the scene's `tactile` section and `pad_size_m` (`[width, length, thickness]`),
    /// their noise drawn from `seed`.
    pub fn new(cfg: &TactileConfig, pad_size_m: [f64; 3], seed: u64) -> Self {
        let (geometry, sensors) = super::pad_sensors(cfg, pad_size_m, seed);
        Bench {
            geometry,
            sensors,
            period_s: 1.0 / cfg.sensor.rate_hz,
            t_s: 0.0,
        }
    }

    /// Lets `s` seconds pass without sampling (the operator placing or removing a weight): the
    /// sensors' bias drifts meanwhile.
    pub fn wait(&mut self, s: f64) {
        self.t_s += s.max(0.0);
    }

    /// The next `n` frames, one per sensor period, with a normal load of `load_n[k]` newtons on
    /// pad `k` spread evenly over its taxels (0: nothing on it).
    pub fn frames(&mut self, load_n: [f64; 2], n: usize) -> Vec<TactileFrame> {
        let taxels = self.geometry.taxels();
        let truth = load_n.map(|f| vec![[0.0, 0.0, f / taxels as f64]; taxels]);
        let mut out = Vec::with_capacity(n);
        for _ in 0..n {
            for (s, t) in self.sensors.iter_mut().zip(&truth) {
                s.sample(self.t_s, &self.geometry, t);
            }
            let stamp_s = self.t_s;
            self.t_s += self.period_s;
            let (Some(l), Some(r)) = (self.sensors[0].latest(), self.sensors[1].latest()) else {
                continue;
            };
            let mut wrench = [0.0; WRENCH_DIM];
            wrench[..6].copy_from_slice(&l.wrench);
            wrench[6..].copy_from_slice(&r.wrench);
            out.push(TactileFrame {
                stamp_s,
                wrench,
                taxels_n: l.taxels_n.iter().chain(&r.taxels_n).copied().collect(),
            });
        }
        out
    }
}
