//! `torl pads calibrate`: zero the pads with nothing touching, then a gain per pad from a known
//! weight placed on it, into a calibration file the rig's tactile input applies
//! (`--tactile-calibration`; the procedure is `torl_hw::tactile_cal`). The frames come from the
//! rig's UDP tactile input, with the operator prompted at each phase, or from the simulated pads'
//! sensor model on a bench (`--source sim`), which checks the procedure against the scene's
//! configured gain error.

use super::load_scene;
use super::values::Choice;
use anyhow::{Context, Result};
use std::io::BufRead;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use torl_hw::tactile_cal::{self, CalibrationConfig, PadCalibration};
use torl_hw::tactile_udp::{IntakeConfig, TactileSource, TactileUdpConfig, UdpTactileSource};
use torl_hw::types::TactileFrame;

/// `torl pads` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum What {
    /// Calibrate the pads: offsets with nothing touching, then a gain per pad from a known
    /// weight at rest on it; writes the calibration file (JSON) the tactile input applies.
    Calibrate(CalibrateArgs),
}

/// Where the frames come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// The rig's tactile UDP input (the pad bridge); the operator is prompted at each phase.
    Udp,
    /// The simulated pads' sensor model under a known load (no operator).
    Sim,
}

impl Choice for Source {
    const ALL: &'static [Source] = &[Source::Udp, Source::Sim];
    fn name(self) -> &'static str {
        match self {
            Source::Udp => "udp",
            Source::Sim => "sim",
        }
    }
}

/// `torl pads calibrate` options.
#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {
    /// Calibration file to write.
    #[arg(long)]
    out: PathBuf,
    /// The known weight's force on the pad, N (mass × 9.81; e.g. 0.981 for 100 g).
    #[arg(long)]
    weight_n: f64,
    /// Where the frames come from.
    #[arg(long, value_parser = super::values::choice::<Source>(), default_value = "udp")]
    source: Source,
    /// Frames per phase (at the sensor's rate).
    #[arg(long, default_value_t = 200)]
    frames: usize,
    /// udp: the address to listen on.
    #[arg(long, default_value = torl_hw::tactile_udp::DEFAULT_BIND)]
    tactile_udp: String,
    /// sim: the scene whose pads and sensor model (with its gain error) are calibrated.
    #[arg(long)]
    scene: Option<PathBuf>,
    /// sim: the noise seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// sim: the weight rolls on the pad (its force swings by ±10%), to see the refusal.
    #[arg(long)]
    sim_moving_weight: bool,
    /// sim: seconds the operator takes between phases (the sensors drift meanwhile).
    #[arg(long, default_value_t = 5.0)]
    sim_gap_s: f64,
    /// TOML overriding the procedure's thresholds (`torl_hw::tactile_cal::CalibrationConfig`).
    #[arg(long)]
    config: Option<PathBuf>,
}

/// Runs `torl pads`.
pub fn run(what: What) -> Result<()> {
    match what {
        What::Calibrate(a) => calibrate(a),
    }
}

/// Frames of one phase.
trait Frames {
    /// Tells the operator what to do (`prompt`), then collects `n` frames with the load `load_n`
    /// (the simulated bench's; the rig's is whatever the operator placed).
    fn phase(&mut self, prompt: &str, load_n: [f64; 2], n: usize) -> Result<Vec<TactileFrame>>;
}

struct Sim {
    bench: torl_sim::tactile::bench::Bench,
    moving: bool,
    gap_s: f64,
}

impl Frames for Sim {
    fn phase(&mut self, prompt: &str, load_n: [f64; 2], n: usize) -> Result<Vec<TactileFrame>> {
        println!("{prompt} (simulated)");
        self.bench.wait(self.gap_s);
        if !self.moving || load_n == [0.0; 2] {
            return Ok(self.bench.frames(load_n, n));
        }
        Ok((0..n)
            .flat_map(|i| {
                let swing = 1.0 + 0.1 * (i as f64 * 0.2).sin();
                self.bench.frames(load_n.map(|f| f * swing), 1)
            })
            .collect())
    }
}

struct Udp {
    source: UdpTactileSource,
    clock: Instant,
    /// Packets accepted when the last frame was taken.
    seen: u64,
}

impl Frames for Udp {
    fn phase(&mut self, prompt: &str, _load_n: [f64; 2], n: usize) -> Result<Vec<TactileFrame>> {
        println!("{prompt}, then press Enter");
        let mut line = String::new();
        let read = std::io::stdin()
            .lock()
            .read_line(&mut line)
            .context("reading the operator's Enter")?;
        if read == 0 {
            anyhow::bail!("no operator on stdin (end of input): the calibration needs one");
        }
        // Let the pads settle after the hands leave them.
        std::thread::sleep(Duration::from_millis(500));
        self.seen = self.source.packets_received();
        let mut out: Vec<TactileFrame> = Vec::with_capacity(n);
        let deadline = Instant::now() + Duration::from_secs(30);
        while out.len() < n && Instant::now() < deadline {
            let now = self.clock.elapsed().as_secs_f64();
            // One frame per accepted packet: a steady (quantised) reading still counts.
            let received = self.source.packets_received();
            if received > self.seen
                && let Some(f) = self.source.latest(now)
            {
                self.seen = received;
                out.push(f);
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        Ok(out)
    }
}

fn calibrate(a: CalibrateArgs) -> Result<()> {
    let cfg: CalibrationConfig = super::settings_or_default(a.config.as_deref(), "calibration")?;
    if !(a.weight_n.is_finite() && a.weight_n > 0.0) {
        anyhow::bail!(
            "--weight-n must be a finite force > 0 N, got {}",
            a.weight_n
        );
    }
    let mut configured = None;
    let mut frames: Box<dyn Frames> = match a.source {
        Source::Sim => {
            let (_, scene) = load_scene(a.scene.clone(), None)?;
            configured = Some(scene.tactile.sensor.gain_error);
            Box::new(Sim {
                bench: torl_sim::tactile::bench::Bench::new(
                    &scene.tactile,
                    scene.gripper.pad_size_m,
                    a.seed,
                ),
                moving: a.sim_moving_weight,
                gap_s: a.sim_gap_s,
            })
        }
        Source::Udp => Box::new(Udp {
            source: UdpTactileSource::bind(
                &a.tactile_udp,
                TactileUdpConfig::default(),
                IntakeConfig::default(),
            )
            .with_context(|| format!("cannot open the tactile input on {}", a.tactile_udp))?,
            clock: Instant::now(),
            seen: 0,
        }),
    };
    let w = a.weight_n;
    if a.frames < cfg.min_frames {
        anyhow::bail!(
            "--frames {} is below the {} frames a phase needs (`min_frames`)",
            a.frames,
            cfg.min_frames
        );
    }
    // Each weight phase is bracketed by zeroings (nothing on the pads before and after), and its
    // offsets are taken midway between them: the sensors' bias drifts while the operator places
    // the weight. The last zeroing's offsets are the file's.
    let clear = "Clear both pads: nothing may touch them";
    let mut before = tactile_cal::zero(&frames.phase(clear, [0.0; 2], a.frames)?, &cfg)?;
    let mut gains = [0.0; 2];
    let mut last = None;
    for (pad, name) in ["left", "right"].iter().enumerate() {
        let mut load = [0.0; 2];
        load[pad] = w;
        let prompt =
            format!("Lay the {w} N weight on the {name} pad (pad facing up) and let it rest");
        let f = frames.phase(&prompt, load, a.frames)?;
        let after = tactile_cal::zero(&frames.phase(clear, [0.0; 2], a.frames)?, &cfg)?;
        gains[pad] = tactile_cal::gain(pad, &f, &before.midway(&after), w, &cfg)?;
        before = after.clone();
        last = Some(after);
    }
    let offsets = last.context("no zeroing phase ran")?;
    let cal = PadCalibration::new(offsets, gains, w);
    cal.save(&a.out)?;
    for (pad, name) in ["left", "right"].iter().enumerate() {
        match configured {
            Some(g) => println!(
                "{name} pad: gain {:.4} (the scene's configured gain error {:+.2}%: {:.4})",
                gains[pad],
                100.0 * g[pad],
                1.0 + g[pad]
            ),
            None => println!("{name} pad: gain {:.4}", gains[pad]),
        }
    }
    println!("calibration: {}", a.out.display());
    Ok(())
}
