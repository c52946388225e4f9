//! `torl piper check`, and the rig's option groups every command with `--backend piper` shares:
//! how to reach the arm ([`LinkArgs`]) and what else the rig needs ([`PiperArgs`]), with the one
//! refusal of rig-only flags on the simulator.

use anyhow::{Context, Result};
use clap::Subcommand;
use std::path::{Path, PathBuf};
use torl_experiments::rig;
use torl_hw::piper::driver::{PiperConfig, SendMode};

/// `torl piper` subcommands.
#[derive(Debug, Subcommand)]
pub enum What {
    /// Connect, print firmware, state and errors; sends only the firmware query, moves nothing.
    Check {
        #[command(flatten)]
        link: LinkArgs,
        #[command(flatten)]
        tactile: TactileArgs,
        /// With a tactile input: how long to listen to it, s.
        #[arg(long, default_value_t = 1.0)]
        listen_s: f64,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// A long run on the emulator: the 200 Hz loop, the tactile input and the background learner
    /// of a Latch refiner together, sampled every --sample-s: resident memory, loop lateness and
    /// overruns, tactile age and loss, learner rate. Writes soak.csv, soak.png/.svg and
    /// results.json (memory growth per hour after warm-up, lateness at the start and the end).
    Soak {
        /// Length, wall minutes.
        #[arg(long, default_value_t = 60.0)]
        minutes: f64,
        /// Time between samples, s.
        #[arg(long, default_value_t = 60.0)]
        sample_s: f64,
        /// Samples before this are warm-up (left out of the memory-growth fit), minutes.
        #[arg(long, default_value_t = 5.0)]
        warmup_min: f64,
        /// Run directory (default: a fresh runs/soak-N).
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

/// Runs `torl piper <what>`.
pub fn run(what: What) -> Result<()> {
    match what {
        What::Check {
            link,
            tactile,
            listen_s,
            json,
        } => check(&link, &tactile, listen_s, json),
        What::Soak {
            minutes,
            sample_s,
            warmup_min,
            out,
        } => soak(minutes, sample_s, warmup_min, out.as_deref()),
    }
}

/// The rig's options (with `--backend piper`).
#[derive(Debug, Clone, clap::Args)]
pub struct PiperArgs {
    #[command(flatten)]
    link: LinkArgs,
    /// Piper: send nothing; log what would be sent (with --can-log) and count it.
    #[arg(long)]
    dry_run: bool,
    #[command(flatten)]
    tactile: TactileArgs,
    /// Piper: SocketCAN interface of a leader arm for human take-over (keyboard `t`/`h` + Enter switch).
    #[arg(long)]
    leader_can: Option<String>,
    /// Piper: driver settings (TOML; any field of `PiperConfig`, e.g. `feedback_timeout_s = 0.1`;
    /// the rest keep their defaults).
    #[arg(long)]
    piper_config: Option<PathBuf>,
    #[command(flatten)]
    world: WorldArgs,
}

/// The rapier world behind the emulated arm (a rehearsal with physics).
#[derive(Debug, Clone, clap::Args)]
pub struct WorldArgs {
    /// Piper emulator: run this scene's rapier world behind the emulated arm, in real time. The
    /// world's arm follows the emulator's joints, the objects respond, the virtual pads' taxels and
    /// wrench arrive over the rig's UDP tactile input, and the world's task monitor judges each
    /// episode (a stand-in for the operator's verdict, marked `task_monitor` in the results).
    #[arg(long, value_name = "SCENE", requires = "piper_emulator")]
    emulator_world: Option<PathBuf>,
    /// Piper emulator: a shift of the world's scene (`[shifts.NAME]`); the plan keeps the nominal
    /// scene.
    #[arg(long, value_name = "NAME", requires = "emulator_world")]
    emulator_shift: Option<String>,
    /// Piper emulator: seed of the world's hidden per-episode variations and pad noise [default: 0].
    #[arg(long, value_name = "N", requires = "emulator_world")]
    emulator_seed: Option<u64>,
    /// Piper emulator: share of the world's pad packets dropped before sending, in [0, 1)
    /// [default: 0].
    #[arg(long, value_name = "P", requires = "emulator_world")]
    emulator_packet_loss: Option<f64>,
    /// Piper emulator: window over which the emulated arm's position and speed are averaged
    /// before they drive the world's joints, s (docs/piper.md §8) [default: 0.02].
    #[arg(long, value_name = "S", requires = "emulator_world")]
    emulator_motion_window_s: Option<f64>,
}

impl WorldArgs {
    /// The world's settings, checked (its scene loads) before anything is opened.
    fn world(&self) -> Result<Option<rig::EmulatorWorld>> {
        let Some(scene_file) = &self.emulator_world else {
            return Ok(None);
        };
        let w = rig::EmulatorWorld {
            scene_file: scene_file.clone(),
            shift: self.emulator_shift.clone(),
            seed: self.emulator_seed.unwrap_or(0),
            packet_loss: self.emulator_packet_loss.unwrap_or(0.0),
            motion_window_s: self
                .emulator_motion_window_s
                .unwrap_or_else(rig::default_motion_window_s),
            settle_s: rig::default_settle_s(),
        };
        w.check()?;
        Ok(Some(w))
    }
}

impl PiperArgs {
    /// The flags that only mean something on the rig, and whether each was given.
    fn rig_only_flags(&self) -> [(&'static str, bool); 11] {
        [
            ("--piper-emulator", self.link.piper_emulator),
            ("--replay", self.link.replay.is_some()),
            ("--can-log", self.link.can_log.is_some()),
            ("--dry-run", self.dry_run),
            ("--tactile-udp", self.tactile.udp.is_some()),
            ("--tactile-peer", self.tactile.peer.is_some()),
            ("--tactile-key", self.tactile.key.is_some()),
            ("--tactile-calibration", self.tactile.calibration.is_some()),
            ("--leader-can", self.leader_can.is_some()),
            ("--piper-config", self.piper_config.is_some()),
            ("--emulator-world", self.world.emulator_world.is_some()),
        ]
    }

    /// Refuses rig-only flags on the simulator.
    pub fn refuse_on_sim(&self) -> Result<()> {
        for (flag, set) in self.rig_only_flags() {
            if set {
                anyhow::bail!("{flag} needs --backend piper");
            }
        }
        Ok(())
    }

    /// The rig: its link, CAN log, tactile input, leader arm and driver settings. Refuses a
    /// recorded log (episodes need a live arm) and an unwritable CAN log before anything moves.
    pub fn setup(&self) -> Result<rig::RigSetup> {
        if self.link.replay.is_some() {
            anyhow::bail!(
                "--replay is for `torl piper check`; an episode needs a live arm or --piper-emulator"
            );
        }
        let mut driver = match &self.piper_config {
            Some(path) => load_piper_config(path)?,
            None => PiperConfig::default(),
        };
        if self.dry_run {
            driver.send_mode = SendMode::DryRun;
        }
        if let (Some(leader), rig::Link::Can(follower)) = (&self.leader_can, self.link.link())
            && *leader == follower
        {
            anyhow::bail!(
                "--leader-can {leader} is the follower's interface: the leader arm sends joint \
                 commands, so on the follower's bus the arm would obey two masters. Wire the \
                 leader to its own CAN interface"
            );
        }
        let (peer, key) = self.tactile.checked(self.link.piper_emulator)?;
        if let Some(log) = &self.link.can_log {
            std::fs::File::create(log)
                .with_context(|| format!("cannot write the CAN log {}", log.display()))?;
        }
        Ok(rig::RigSetup {
            link: self.link.link(),
            can_log: self.link.can_log.clone(),
            tactile_udp: self.tactile.udp.clone(),
            tactile_peer: peer,
            tactile_key: key,
            leader_can: self.leader_can.clone(),
            tactile_calibration: self.tactile.calibration()?,
            emulator_world: self.world.world()?,
            driver,
        })
    }

    /// `piper` or `piper-emulator`.
    pub fn backend_name(&self) -> &'static str {
        if self.link.piper_emulator {
            "piper-emulator"
        } else {
            "piper"
        }
    }
}

/// The rig's tactile input.
#[derive(Debug, Clone, clap::Args)]
pub struct TactileArgs {
    /// Piper: listen for the pad bridge's tactile UDP packets (layout in hw/src/tactile_udp/mod.rs).
    /// Without a value: on loopback, 127.0.0.1:9870, reachable only from this machine; give an
    /// address to listen elsewhere (e.g. 0.0.0.0:9870, best with --tactile-peer and
    /// --tactile-key). The emulator feeds a local one when not given.
    #[arg(long = "tactile-udp", value_name = "ADDR", num_args = 0..=1,
          default_missing_value = torl_hw::tactile_udp::DEFAULT_BIND)]
    udp: Option<String>,
    /// Piper: the only tactile sender heard, IP:port (the bridge's source address). Default: the
    /// first sender of a valid packet, announced; anyone else is counted and dropped.
    #[arg(long = "tactile-peer", value_name = "IP:PORT")]
    peer: Option<String>,
    /// Piper: a file holding the key the bridge tags its packets with (HMAC-SHA256, at least 16
    /// bytes); packets without a valid tag are refused.
    #[arg(long = "tactile-key", value_name = "FILE")]
    key: Option<PathBuf>,
    /// Piper: the pads' calibration file (`torl pads calibrate`), applied to every tactile frame.
    #[arg(long = "tactile-calibration", value_name = "FILE")]
    calibration: Option<PathBuf>,
}

impl TactileArgs {
    /// The pads' calibration, read and checked before anything is opened.
    fn calibration(&self) -> Result<Option<torl_hw::tactile_cal::PadCalibration>> {
        Ok(self
            .calibration
            .as_deref()
            .map(torl_hw::tactile_cal::PadCalibration::load)
            .transpose()?)
    }

    /// The peer and key file, checked before anything is opened: a malformed peer or an
    /// unreadable or short key is one clear error.
    fn checked(&self, emulator: bool) -> Result<(Option<std::net::SocketAddr>, Option<PathBuf>)> {
        let peer = self
            .peer
            .as_deref()
            .map(torl_hw::tactile_udp::parse_peer)
            .transpose()?;
        if let Some(key) = &self.key {
            torl_hw::tactile_udp::PacketKey::from_file(key)?;
        }
        if self.udp.is_none() && !emulator && (peer.is_some() || self.key.is_some()) {
            anyhow::bail!("--tactile-peer and --tactile-key need --tactile-udp");
        }
        if emulator && peer.is_some() {
            anyhow::bail!(
                "--tactile-peer names a pad bridge; the emulator's pads send from their own port"
            );
        }
        Ok((peer, self.key.clone()))
    }
}

/// How to reach the Piper.
#[derive(Debug, Clone, clap::Args)]
pub struct LinkArgs {
    /// SocketCAN interface of the arm (bring it up with `sudo ip link set can0 up type can bitrate 1000000`).
    #[arg(long, default_value = "can0")]
    can: String,
    /// Use the built-in frame-level Piper emulator instead of a CAN interface.
    #[arg(long, conflicts_with = "replay")]
    piper_emulator: bool,
    /// Play the arm's side of a recorded `candump -L` log instead of a CAN interface.
    #[arg(long)]
    replay: Option<PathBuf>,
    /// Record every frame sent and received to this file in `candump -L` format.
    #[arg(long)]
    can_log: Option<PathBuf>,
}

impl LinkArgs {
    fn link(&self) -> rig::Link {
        match (&self.replay, self.piper_emulator) {
            (Some(p), _) => rig::Link::Replay(p.clone()),
            (None, true) => rig::Link::Emulator,
            (None, false) => rig::Link::Can(self.can.clone()),
        }
    }
}

fn load_piper_config(path: &Path) -> Result<PiperConfig> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the driver settings {}", path.display()))?;
    let config: PiperConfig = toml::from_str(&text)
        .with_context(|| format!("{}: not valid driver settings", path.display()))?;
    config
        .validate()
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(config)
}

fn check(link: &LinkArgs, tactile: &TactileArgs, listen_s: f64, json: bool) -> Result<()> {
    if !(listen_s.is_finite() && listen_s >= 0.0) {
        anyhow::bail!("--listen-s must be a finite number of seconds ≥ 0, got {listen_s}");
    }
    let (peer, key) = tactile.checked(link.piper_emulator)?;
    let arm = torl_hw::rig::RigConfig::default();
    let setup = rig::RigSetup {
        link: link.link(),
        can_log: link.can_log.clone(),
        tactile_udp: tactile.udp.clone(),
        tactile_peer: peer,
        tactile_key: key,
        leader_can: None,
        tactile_calibration: tactile.calibration()?,
        emulator_world: None,
        driver: Default::default(),
    };
    let listen = std::time::Duration::try_from_secs_f64(listen_s)
        .map_err(|_| anyhow::anyhow!("--listen-s {listen_s} is not a usable duration"))?;
    let report = rig::check(&setup, &arm, listen)?;
    let r = &report.arm;
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "firmware {}\nstatus {} (control mode {})\nlimit errors on joints {:?}, comms errors on joints {:?}\nenabled J1..J6 {:?}\nq {:.4?} rad, gripper {:.4} m ({} frames)",
            r.firmware,
            r.arm_status,
            r.ctrl_mode,
            r.limit_errors,
            r.comm_errors,
            r.enabled,
            r.q_rad,
            r.gripper_m,
            r.frames
        );
        let m = r.bus_masters;
        println!(
            "command frames from another master on the bus: {} (echoes of our own: {})",
            m.foreign_command_frames, m.echoed_command_frames
        );
        if let Some(t) = &report.tactile {
            let c = t.counters;
            println!(
                "tactile input: sender {}; {} accepted, refused {} foreign, {} malformed, {} \
                 unauthenticated, {} replayed, {} reordered; {} lost, {} version-1",
                t.peer.as_deref().unwrap_or("none yet"),
                c.accepted,
                c.foreign,
                c.malformed,
                c.unauthenticated,
                c.replayed,
                c.reordered,
                c.lost,
                c.unsequenced
            );
        }
    }
    Ok(())
}

fn soak(minutes: f64, sample_s: f64, warmup_min: f64, out: Option<&Path>) -> Result<()> {
    for (flag, v) in [("--minutes", minutes), ("--sample-s", sample_s)] {
        if !(v.is_finite() && v > 0.0) {
            anyhow::bail!("{flag} must be a finite number > 0, got {v}");
        }
    }
    let scene = torl_sim::scene::find_scene()?;
    let learner = torl_experiments::adapt::config::AdaptConfig::for_window(
        torl_experiments::adapt::config::Window::Latch,
        torl_experiments::adapt::config::Variant::Full,
        scene,
    )
    .resolve()
    .map_err(anyhow::Error::msg)?;
    let cfg = torl_experiments::soak::SoakConfig {
        minutes,
        sample_s,
        warmup_min,
        gripper_period_s: 10.0,
        learner,
    };
    let dir = torl_experiments::rundir::RunDir::create(out, "soak")?;
    println!("run directory: {}", dir.path().display());
    let arm = torl_hw::rig::RigConfig::default();
    let r = torl_experiments::soak::soak(&cfg, &arm, &dir)?;
    println!(
        "memory growth after warm-up {} MiB/h (replay {} MiB/h); lateness p99/max first {:.3}/{:.3} ms, last {:.3}/{:.3} ms; {:.1} overruns/h; tactile loss {:.2e}; {} learner steps",
        r.rss_growth_mib_per_h
            .map_or("–".into(), |v| format!("{v:.2}")),
        r.replay_growth_mib_per_h
            .map_or("–".into(), |v| format!("{v:.2}")),
        r.lateness_first_last_ms[0][0],
        r.lateness_first_last_ms[0][1],
        r.lateness_first_last_ms[1][0],
        r.lateness_first_last_ms[1][1],
        r.overruns_per_h,
        r.tactile_loss_fraction,
        r.learner_steps
    );
    Ok(())
}
