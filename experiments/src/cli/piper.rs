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
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
}

/// Runs `torl piper <what>`.
pub fn run(what: What) -> Result<()> {
    match what {
        What::Check { link, json } => check(&link, json),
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
    /// Piper: bind the tactile UDP input here (e.g. 0.0.0.0:9870; packet layout in hw/src/tactile_udp.rs).
    /// The emulator feeds a local one when not given.
    #[arg(long)]
    tactile_udp: Option<String>,
    /// Piper: SocketCAN interface of a leader arm for human take-over (keyboard `t`/`h` + Enter switch).
    #[arg(long)]
    leader_can: Option<String>,
    /// Piper: driver settings (TOML; any field of `PiperConfig`, e.g. `feedback_timeout_s = 0.1`;
    /// the rest keep their defaults).
    #[arg(long)]
    piper_config: Option<PathBuf>,
}

impl PiperArgs {
    /// The flags that only mean something on the rig, and whether each was given.
    fn rig_only_flags(&self) -> [(&'static str, bool); 7] {
        [
            ("--piper-emulator", self.link.piper_emulator),
            ("--replay", self.link.replay.is_some()),
            ("--can-log", self.link.can_log.is_some()),
            ("--dry-run", self.dry_run),
            ("--tactile-udp", self.tactile_udp.is_some()),
            ("--leader-can", self.leader_can.is_some()),
            ("--piper-config", self.piper_config.is_some()),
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
        if let Some(log) = &self.link.can_log {
            std::fs::File::create(log)
                .with_context(|| format!("cannot write the CAN log {}", log.display()))?;
        }
        Ok(rig::RigSetup {
            link: self.link.link(),
            can_log: self.link.can_log.clone(),
            tactile_udp: self.tactile_udp.clone(),
            leader_can: self.leader_can.clone(),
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

fn check(link: &LinkArgs, json: bool) -> Result<()> {
    let arm = torl_hw::rig::RigConfig::default();
    let setup = rig::RigSetup {
        link: link.link(),
        can_log: link.can_log.clone(),
        tactile_udp: None,
        leader_can: None,
        driver: Default::default(),
    };
    let r = rig::check(&setup, &arm)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&r)?);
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
    }
    Ok(())
}
