//! Pad calibration (docs/piper.md §5.2): offsets measured with nothing touching the pads, then a
//! gain per pad from a known weight placed on it, written to a calibration file the tactile input
//! applies to every frame (`corrected = (raw − offset) / gain`, taxels and wrench alike).
//!
//! The procedure is pure: [`zero`] and [`gain`] take the frames a phase collected and either
//! return the phase's result or refuse it with the reason (something touched the pads while they
//! were zeroed; the weight moved, drifted or was not there). The shells that collect the frames
//! are `torl pads calibrate` (the rig's UDP input with the operator's prompts, or the simulated
//! pads' sensor model).

use crate::types::{TactileFrame, WRENCH_DIM};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// The file format version this build writes and reads.
pub const CALIBRATION_VERSION: u32 = 1;

/// The normal-force component of each pad in the wrench `[L fx fy fz τx τy τz, R …]`.
const NORMAL: [usize; 2] = [2, 8];

/// Thresholds of the procedure, with documented defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrationConfig {
    /// Frames a phase needs, at least. Default 100 (0.5 s at 200 Hz).
    pub min_frames: usize,
    /// Largest standard deviation of a pad's normal force while it is zeroed, N. Default 0.05
    /// (a few times the sensor noise; a touch or a vibration reads more).
    pub max_zero_std_n: f64,
    /// Largest standard deviation of a pad's normal force under the weight, as a multiple of its
    /// standard deviation when zeroed (the sensor's own noise), 1. Default 1.5 (a weight at rest
    /// adds no variation; one rolling or held by hand does).
    pub max_noise_ratio: f64,
    /// Floor of that limit as a fraction of the weight's reading, for a sensor with almost no
    /// noise, 1. Default 0.005.
    pub min_weight_relative_std: f64,
    /// Largest change of the mean between the phase's first and second halves, in standard
    /// errors of that change under the zeroed noise (`σ·√(4/n)`), 1. Default 4 (a settling or
    /// sliding weight; noise alone passes 99.99% of the time). Floored at
    /// `min_weight_relative_std` of the reading.
    pub max_drift_sigmas: f64,
    /// Accepted gains `[lo, hi]`: a reading outside means the weight is not the one given, or not
    /// on this pad, 1. Default [0.5, 2.0].
    pub gain_range: [f64; 2],
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        CalibrationConfig {
            min_frames: 100,
            max_zero_std_n: 0.05,
            max_noise_ratio: 1.5,
            min_weight_relative_std: 0.005,
            max_drift_sigmas: 4.0,
            gain_range: [0.5, 2.0],
        }
    }
}

/// Why a calibration phase or file was refused.
#[derive(Debug, Error, PartialEq)]
pub enum CalibrationError {
    /// Too few frames arrived for the phase.
    #[error("{phase}: {got} frames, at least {need} needed (is the tactile input streaming?)")]
    TooFew {
        /// The phase.
        phase: String,
        /// Frames received.
        got: usize,
        /// Frames needed.
        need: usize,
    },
    /// A pad's reading varied while it should have been untouched.
    #[error(
        "zeroing: the {pad} pad's normal force varies by {std_n:.3} N (at most {max_n} N): something touched it or it vibrates; clear the pads and repeat"
    )]
    NotQuiet {
        /// Which pad.
        pad: &'static str,
        /// Its standard deviation, N.
        std_n: f64,
        /// The limit, N.
        max_n: f64,
    },
    /// The weight moved or was held: the reading was not steady.
    #[error(
        "{pad} pad: the weight's reading varies by {std_n:.4} N (at most {max_n:.4} N, from the sensor's own noise) or drifts by {drift:.2}% (at most {max_drift:.2}%): let the weight rest on the pad and repeat"
    )]
    Moving {
        /// Which pad.
        pad: &'static str,
        /// Standard deviation of its normal force, N.
        std_n: f64,
        /// Its limit, N.
        max_n: f64,
        /// Drift between the halves, %.
        drift: f64,
        /// Its limit, %.
        max_drift: f64,
    },
    /// The reading does not fit the weight given.
    #[error(
        "{pad} pad: reads {read_n:.3} N for a {weight_n} N weight (gain {gain:.3}, accepted {lo}–{hi}): is the weight on this pad, and is it the weight given?"
    )]
    OutOfRange {
        /// Which pad.
        pad: &'static str,
        /// Offset-corrected mean normal force, N.
        read_n: f64,
        /// The weight, N.
        weight_n: f64,
        /// The gain it implies.
        gain: f64,
        /// Accepted range.
        lo: f64,
        /// Accepted range.
        hi: f64,
    },
    /// Frames or a file whose taxels do not match the calibration's layout.
    #[error("taxel layout: {0}")]
    Layout(String),
    /// The weight given is not a positive, finite force.
    #[error("the weight must be a finite force > 0 N, got {0}")]
    BadWeight(f64),
    /// The calibration file could not be read or written.
    #[error("calibration file {}: {detail}", .path.display())]
    File {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        detail: String,
    },
}

/// What the tactile input applies to every frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PadCalibration {
    /// File format version ([`CALIBRATION_VERSION`]).
    pub version: u32,
    /// Wrench offsets with nothing touching, `[L fx fy fz τx τy τz, R …]`, N and N·m.
    pub wrench_offset: [f64; WRENCH_DIM],
    /// Per-taxel force offsets, left pad then right pad, N.
    pub taxel_offset_n: Vec<[f64; 3]>,
    /// Gain per pad `[left, right]`: offset-corrected reading / true force, 1.
    pub gain: [f64; 2],
    /// The weight the gains were measured with, N.
    pub weight_n: f64,
}

impl Offsets {
    /// The offsets midway between two zeroings, `self` before a weight phase and `after` it: the
    /// sensors' bias drift during the weight phase, interpolated. The noise is the larger one.
    pub fn midway(&self, after: &Offsets) -> Offsets {
        let mid = |a: f64, b: f64| 0.5 * (a + b);
        let mut wrench = self.wrench;
        for (w, b) in wrench.iter_mut().zip(&after.wrench) {
            *w = mid(*w, *b);
        }
        let taxels_n = self
            .taxels_n
            .iter()
            .zip(&after.taxels_n)
            .map(|(a, b)| [mid(a[0], b[0]), mid(a[1], b[1]), mid(a[2], b[2])])
            .collect();
        Offsets {
            wrench,
            taxels_n,
            noise_std_n: [0, 1].map(|k| self.noise_std_n[k].max(after.noise_std_n[k])),
        }
    }
}

/// The offsets of the zeroing phase.
#[derive(Debug, Clone, PartialEq)]
pub struct Offsets {
    /// Mean wrench.
    pub wrench: [f64; WRENCH_DIM],
    /// Mean taxel forces.
    pub taxels_n: Vec<[f64; 3]>,
    /// Standard deviation of each pad's normal force: the sensor's noise, N.
    pub noise_std_n: [f64; 2],
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (m, var.sqrt())
}

fn pad_name(pad: usize) -> &'static str {
    if pad == 0 { "left" } else { "right" }
}

fn enough(
    phase: &str,
    frames: &[TactileFrame],
    c: &CalibrationConfig,
) -> Result<(), CalibrationError> {
    if frames.len() < c.min_frames.max(2) {
        return Err(CalibrationError::TooFew {
            phase: phase.into(),
            got: frames.len(),
            need: c.min_frames.max(2),
        });
    }
    Ok(())
}

/// The zeroing phase (pure): the mean wrench and taxels of `frames` taken with nothing touching;
/// refused when a pad's normal force is not quiet.
pub fn zero(frames: &[TactileFrame], c: &CalibrationConfig) -> Result<Offsets, CalibrationError> {
    enough("zeroing", frames, c)?;
    let mut noise_std_n = [0.0; 2];
    for (pad, &k) in NORMAL.iter().enumerate() {
        let v: Vec<f64> = frames.iter().map(|f| f.wrench[k]).collect();
        let (_, std_n) = mean_std(&v);
        noise_std_n[pad] = std_n;
        if std_n > c.max_zero_std_n {
            return Err(CalibrationError::NotQuiet {
                pad: pad_name(pad),
                std_n,
                max_n: c.max_zero_std_n,
            });
        }
    }
    let n = frames.len() as f64;
    let mut wrench = [0.0; WRENCH_DIM];
    let taxels = frames.first().map_or(0, |f| f.taxels_n.len());
    if frames.iter().any(|f| f.taxels_n.len() != taxels) || !taxels.is_multiple_of(2) {
        return Err(CalibrationError::Layout(
            "zeroing frames carry different taxel counts (or an odd one)".into(),
        ));
    }
    let mut taxels_n = vec![[0.0; 3]; taxels];
    for f in frames {
        for (w, x) in wrench.iter_mut().zip(&f.wrench) {
            *w += x / n;
        }
        for (t, x) in taxels_n.iter_mut().zip(&f.taxels_n) {
            for (a, b) in t.iter_mut().zip(x) {
                *a += b / n;
            }
        }
    }
    Ok(Offsets {
        wrench,
        taxels_n,
        noise_std_n,
    })
}

/// The gain of pad `pad` (0 left, 1 right) from `frames` taken with a weight of `weight_n` at
/// rest on it (pure); refused when the reading moves, drifts or does not fit the weight.
pub fn gain(
    pad: usize,
    frames: &[TactileFrame],
    offsets: &Offsets,
    weight_n: f64,
    c: &CalibrationConfig,
) -> Result<f64, CalibrationError> {
    if !(weight_n.is_finite() && weight_n > 0.0) {
        return Err(CalibrationError::BadWeight(weight_n));
    }
    let name = pad_name(pad);
    enough(&format!("the weight on the {name} pad"), frames, c)?;
    let k = NORMAL[pad.min(1)];
    let v: Vec<f64> = frames
        .iter()
        .map(|f| f.wrench[k] - offsets.wrench[k])
        .collect();
    let (m, std) = mean_std(&v);
    let half = v.len() / 2;
    let (a, _) = mean_std(&v[..half]);
    let (b, _) = mean_std(&v[half..]);
    let scale = m.abs().max(1e-9);
    let drift = (b - a).abs() / scale;
    let noise = offsets.noise_std_n[pad.min(1)];
    let floor = c.min_weight_relative_std * scale;
    let max_n = (c.max_noise_ratio * noise).max(floor);
    let max_drift = (c.max_drift_sigmas * noise * (4.0 / v.len() as f64).sqrt()).max(floor) / scale;
    let g = m / weight_n;
    let [lo, hi] = c.gain_range;
    if !(lo..=hi).contains(&g) {
        return Err(CalibrationError::OutOfRange {
            pad: name,
            read_n: m,
            weight_n,
            gain: g,
            lo,
            hi,
        });
    }
    if std > max_n || drift > max_drift {
        return Err(CalibrationError::Moving {
            pad: name,
            std_n: std,
            max_n,
            drift: 100.0 * drift,
            max_drift: 100.0 * max_drift,
        });
    }
    Ok(g)
}

impl PadCalibration {
    /// The calibration of `offsets` and the per-pad `gain` measured with `weight_n`.
    pub fn new(offsets: Offsets, gain: [f64; 2], weight_n: f64) -> Self {
        PadCalibration {
            version: CALIBRATION_VERSION,
            wrench_offset: offsets.wrench,
            taxel_offset_n: offsets.taxels_n,
            gain,
            weight_n,
        }
    }

    /// Corrects `frame` in place: `(raw − offset) / gain` per pad, for the wrench and the taxels
    /// (the first half of the taxels is the left pad's). Taxel offsets apply only to a frame with
    /// the calibration's taxel count; a frame with another count gets the gains alone.
    pub fn apply(&self, frame: &mut TactileFrame) {
        let half = WRENCH_DIM / 2;
        for (i, w) in frame.wrench.iter_mut().enumerate() {
            *w = (*w - self.wrench_offset[i]) / self.gain[i / half];
        }
        let per_pad = frame.taxels_n.len() / 2;
        let frame_matches = frame.taxels_n.len() == self.taxel_offset_n.len();
        for (i, t) in frame.taxels_n.iter_mut().enumerate() {
            let g = self.gain[if i < per_pad { 0 } else { 1 }];
            let o = if frame_matches {
                self.taxel_offset_n[i]
            } else {
                [0.0; 3]
            };
            for (x, o) in t.iter_mut().zip(o) {
                *x = (*x - o) / g;
            }
        }
    }

    /// Reads a calibration file; refuses another version, or gains that are not positive.
    pub fn load(path: &Path) -> Result<Self, CalibrationError> {
        let err = |detail: String| CalibrationError::File {
            path: path.to_path_buf(),
            detail,
        };
        let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
        let c: PadCalibration =
            serde_json::from_str(&text).map_err(|e| err(format!("not a pad calibration: {e}")))?;
        if c.version != CALIBRATION_VERSION {
            return Err(err(format!(
                "version {} (this build reads version {CALIBRATION_VERSION})",
                c.version
            )));
        }
        if !c.gain.iter().all(|g| g.is_finite() && *g > 0.0) {
            return Err(err(format!("gains {:?} must be finite and > 0", c.gain)));
        }
        if !c.taxel_offset_n.len().is_multiple_of(2) {
            return Err(err(format!(
                "{} taxel offsets: two pads need an even count",
                c.taxel_offset_n.len()
            )));
        }
        Ok(c)
    }

    /// Writes the calibration file atomically (a sibling `.tmp` file, synced, then renamed).
    pub fn save(&self, path: &Path) -> Result<(), CalibrationError> {
        let err = |detail: String| CalibrationError::File {
            path: path.to_path_buf(),
            detail,
        };
        let text = serde_json::to_string_pretty(self).map_err(|e| err(e.to_string()))?;
        let tmp = path.with_extension("tmp");
        let write = || -> std::io::Result<()> {
            use std::io::Write;
            let mut f = std::fs::File::create(&tmp)?;
            f.write_all(text.as_bytes())?;
            f.sync_all()?;
            std::fs::rename(&tmp, path)
        };
        write().map_err(|e| err(e.to_string()))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// A frame whose pads read normal forces `[left, right]` spread over 48 taxels each.
    fn frame(left: f64, right: f64) -> TactileFrame {
        let mut wrench = [0.0; WRENCH_DIM];
        wrench[2] = left;
        wrench[8] = right;
        let mut taxels_n = vec![[0.0, 0.0, left / 48.0]; 48];
        taxels_n.extend(vec![[0.0, 0.0, right / 48.0]; 48]);
        TactileFrame {
            stamp_s: 0.0,
            wrench,
            taxels_n,
        }
    }

    #[test]
    fn offsets_and_gains_correct_a_frame_to_the_true_force() {
        let c = CalibrationConfig::default();
        let quiet: Vec<TactileFrame> = (0..100).map(|_| frame(0.2, -0.1)).collect();
        let offsets = zero(&quiet, &c).unwrap();
        // A 1 N weight reads 1.05 N (+5%) on the left pad over its 0.2 N offset.
        let on_left: Vec<TactileFrame> = (0..100).map(|_| frame(1.25, -0.1)).collect();
        let g = gain(0, &on_left, &offsets, 1.0, &c).unwrap();
        assert!((g - 1.05).abs() < 1e-9, "{g}");
        let cal = PadCalibration::new(offsets, [g, 1.0], 1.0);
        let mut f = frame(2.3, -0.1);
        cal.apply(&mut f);
        assert!((f.wrench[2] - 2.0).abs() < 1e-9, "{}", f.wrench[2]);
        assert!(f.wrench[8].abs() < 1e-12);
        let sum: f64 = f.taxels_n[..48].iter().map(|t| t[2]).sum();
        assert!((sum - 2.0).abs() < 1e-9, "{sum}");
    }

    #[test]
    fn a_touched_pad_a_moving_weight_and_a_missing_weight_are_refused() {
        let c = CalibrationConfig::default();
        let touched: Vec<TactileFrame> = (0..100)
            .map(|i| frame(if i % 10 == 0 { 0.5 } else { 0.0 }, 0.0))
            .collect();
        assert!(matches!(
            zero(&touched, &c),
            Err(CalibrationError::NotQuiet { pad: "left", .. })
        ));
        let offsets = zero(&(0..100).map(|_| frame(0.0, 0.0)).collect::<Vec<_>>(), &c).unwrap();
        let rolling: Vec<TactileFrame> = (0..100)
            .map(|i| frame(0.0, 1.0 + 0.1 * (i as f64 * 0.3).sin()))
            .collect();
        assert!(matches!(
            gain(1, &rolling, &offsets, 1.0, &c),
            Err(CalibrationError::Moving { pad: "right", .. })
        ));
        let settling: Vec<TactileFrame> = (0..100)
            .map(|i| frame(0.0, 0.97 + 0.0006 * i as f64))
            .collect();
        assert!(matches!(
            gain(1, &settling, &offsets, 1.0, &c),
            Err(CalibrationError::Moving { .. })
        ));
        // A slow settle, with the spread check switched off: the drift check alone refuses it.
        let lenient = CalibrationConfig {
            max_noise_ratio: 1e9,
            ..CalibrationConfig::default()
        };
        let e = gain(1, &settling, &offsets, 1.0, &lenient).unwrap_err();
        assert!(matches!(e, CalibrationError::Moving { .. }), "{e}");
        let nothing: Vec<TactileFrame> = (0..100).map(|_| frame(0.0, 0.0)).collect();
        assert!(matches!(
            gain(0, &nothing, &offsets, 1.0, &c),
            Err(CalibrationError::OutOfRange { pad: "left", .. })
        ));
        assert!(matches!(
            gain(0, &nothing[..10], &offsets, 1.0, &c),
            Err(CalibrationError::TooFew { .. })
        ));
        assert_eq!(
            gain(0, &nothing, &offsets, -1.0, &c),
            Err(CalibrationError::BadWeight(-1.0))
        );
    }

    #[test]
    fn a_file_of_another_version_or_with_a_zero_gain_is_refused() {
        let dir = std::env::temp_dir().join(format!("torl-cal-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("cal.json");
        let offsets = Offsets {
            wrench: [0.0; WRENCH_DIM],
            taxels_n: Vec::new(),
            noise_std_n: [0.0; 2],
        };
        let cal = PadCalibration::new(offsets, [1.02, 0.97], 0.98);
        cal.save(&path).unwrap();
        assert_eq!(PadCalibration::load(&path).unwrap(), cal);
        let mut other = cal.clone();
        other.version = 9;
        other.save(&path).unwrap();
        let e = PadCalibration::load(&path).unwrap_err().to_string();
        assert!(e.contains("version 9"), "{e}");
        let mut zero_gain = cal;
        zero_gain.gain[1] = 0.0;
        zero_gain.save(&path).unwrap();
        let e = PadCalibration::load(&path).unwrap_err().to_string();
        assert!(e.contains("gains"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
