//! `torl run --backend piper`: the same episodes on the real Piper (SocketCAN) or on the built-in
//! frame-level emulator (`--piper-emulator`), and `torl piper check` for bring-up.
//!
//! The policy path is the one the simulator's belief episodes use
//! ([`torl_sim::rig_episode::run_belief_episode`]). The expert plans on the nominal belief, writes
//! 7-D actions through the `Robot` trait, and the driver's 200 Hz loop streams the IK joint targets
//! under host-side safety. The rig's own settings (safety limits, start pose, URDF) are a
//! [`RigConfig`]; `torl run` takes the scene's ([`SceneConfig::rig_config`]), `torl piper check`
//! the defaults. Before each episode the arm moves in joint space to the start pose; after it,
//! the driver parks the arm on its rest pose and quick-stops it. Nothing here can judge success
//! on the rig, so the run directory records how each episode ended, the human steps and the loop
//! timing, never a success label — except in a rehearsal with physics (`--piper-emulator
//! --emulator-world SCENE`, [`WorldFeed`]), where the world's task monitor judges each episode
//! before the arm parks, written as `task_monitor` (a stand-in for the operator), and the trace
//! carries the world's ground-truth stage.

mod feed;
mod report;
use crate::rundir::RunDir;
use anyhow::{Context, Result, bail};
use feed::TactileFeed;
pub use feed::{
    EmulatorWorld, EmulatorWorldError, TrueStage, WorldFeed, WorldReport, WorldView,
    default_motion_window_s, default_settle_s,
};
pub use report::{
    AgeStats, MonitorSummary, RigResults, RigRunEpisode, TASK_MONITOR_JUDGE, TactileReport,
};
use serde::Serialize;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use torl_hw::intervention::{
    KeyboardSwitch, LeaderArm, LeaderTakeover, LeaderTakeoverConfig, TakeoverSwitch,
};
use torl_hw::kinematics::ArmKinematics;
use torl_hw::piper::bus::{BusError, CanBus, LoggingBus, ReplayBus};
use torl_hw::piper::driver::{ArmReport, DriverStats, PiperConfig, PiperRobot};
use torl_hw::piper::emulated_piper;
use torl_hw::piper::emulator::{EmulatorConfig, EmulatorHandle};
use torl_hw::rig::RigConfig;
use torl_hw::robot::Robot;
use torl_hw::tactile_udp::{
    IntakeConfig, PacketKey, TactileMonitor, TactileUdpConfig, UdpTactileSource,
};
use torl_sim::belief::{BeliefConfig, NominalBelief};
use torl_sim::episode::StepRecord;
use torl_sim::expert::ExpertConfig;
use torl_sim::rig_episode::{RigEpisodeSpec, run_belief_episode_settled};
use torl_sim::scene::SceneConfig;
use torl_sim::task::Task;
use torl_sim::world::StartPoses;

/// Where the arm is.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Link {
    /// A SocketCAN interface, e.g. `can0`.
    Can(String),
    /// The in-process emulator.
    Emulator,
    /// A recorded `candump -L` log played back (check only).
    Replay(PathBuf),
}

/// How the rig is reached and what runs beside the driver (saved in `config.json`).
#[derive(Debug, Clone, Serialize)]
pub struct RigSetup {
    /// The arm's link.
    pub link: Link,
    /// Record every frame to this `candump -L` file.
    pub can_log: Option<PathBuf>,
    /// Bind the tactile UDP input here (the emulator feeds a local one by default).
    pub tactile_udp: Option<String>,
    /// The only tactile sender heard; `None`: the first valid one, announced.
    pub tactile_peer: Option<std::net::SocketAddr>,
    /// The file holding the key tactile packets must be tagged with (the key itself is never
    /// written to `config.json`).
    pub tactile_key: Option<PathBuf>,
    /// The leader arm's SocketCAN interface (human take-over), if any.
    pub leader_can: Option<String>,
    /// The pads' calibration (`torl pads calibrate`), applied to every tactile frame.
    pub tactile_calibration: Option<torl_hw::tactile_cal::PadCalibration>,
    /// The rapier world behind the emulated arm (`--emulator-world`), if any.
    pub emulator_world: Option<EmulatorWorld>,
    /// The driver's settings.
    pub driver: PiperConfig,
}

/// Everything that determines a rig run (saved as `config.json`).
#[derive(Debug, Clone, Serialize)]
pub struct RigRunConfig {
    /// The task planned.
    pub task: Task,
    /// Policy name.
    pub policy: String,
    /// Episodes to run.
    pub episodes: u64,
    /// Longest episode, s.
    pub time_limit_s: f64,
    /// Scene file (the nominal layout the plan assumes).
    pub scene_file: PathBuf,
    /// The resolved scene.
    pub scene: SceneConfig,
    /// The expert's settings.
    pub expert: ExpertConfig,
    /// The rig.
    pub rig: RigSetup,
}

/// The driver, and whatever keeps its far side alive.
pub struct Rig {
    /// The driver.
    pub robot: PiperRobot,
    /// The rig's settings it was opened with (the start pose of every episode).
    pub arm: RigConfig,
    /// The emulator, when `--piper-emulator`.
    pub emulator: Option<EmulatorHandle>,
    /// The tactile input's counters and notices, when there is one.
    pub tactile: Option<TactileMonitor>,
    /// The world behind the emulated arm (`--emulator-world`): it resets and judges episodes.
    pub world: Option<WorldFeed>,
    // Kept alive for its thread: the emulated pads' UDP stream.
    _tactile_feed: Option<TactileFeed>,
}

impl Rig {
    /// Starts an episode of `task`: activates the arm, moves it to the start pose in joint
    /// space, and rebuilds a rehearsal's world there (episode `episode` of evaluation set
    /// `evaluation`, if one). The caller deactivates the arm after the episode.
    pub fn begin_episode(
        &mut self,
        task: Task,
        episode: u64,
        evaluation: Option<u64>,
    ) -> Result<()> {
        self.robot.activate()?;
        let ready = self
            .robot
            .move_to_joints(&self.arm.start_pose_rad)
            .context("cannot reach the start pose")
            .and_then(|()| match &self.world {
                Some(w) => w.reset(task, episode, evaluation),
                None => Ok(()),
            });
        if let Err(e) = ready {
            return Err(match self.robot.deactivate() {
                Ok(()) => e,
                Err(p) => e.context(format!("and the arm could not be parked: {p}")),
            });
        }
        Ok(())
    }
}

fn wrap_log(bus: Box<dyn CanBus>, log: Option<&Path>) -> Result<Box<dyn CanBus>, BusError> {
    match log {
        Some(path) => Ok(Box::new(LoggingBus::create(bus, path)?)),
        None => Ok(bus),
    }
}

/// Opens the link (checking the log file first), and the tactile input; nothing is sent yet.
pub fn open_rig(setup: &RigSetup, arm: &RigConfig) -> Result<Rig> {
    let kin = arm
        .kinematics()
        .with_context(|| format!("cannot build the arm from {}", arm.urdf.display()))?;
    let limits = arm.safety.clone();
    let log = setup.can_log.as_deref();
    let (robot, emulator) = match &setup.link {
        Link::Emulator => {
            // The arm in a rehearsal's world is that world's arm: its gripper closes at the
            // world's gripper speed.
            let emulator = match &setup.emulator_world {
                Some(w) => EmulatorConfig {
                    gripper_speed_m_s: w.scene()?.gripper.speed_m_s,
                    ..EmulatorConfig::default()
                },
                None => EmulatorConfig::default(),
            };
            let (r, h) = emulated_piper(emulator, kin, limits, setup.driver.clone(), |b| {
                wrap_log(Box::new(b), log)
            })?;
            (r, Some(h))
        }
        Link::Can(iface) => {
            let bus = open_can(iface)?;
            let bus = wrap_log(bus, log)?;
            (
                PiperRobot::new(bus, kin, limits, setup.driver.clone())?,
                None,
            )
        }
        Link::Replay(path) => {
            let bus = ReplayBus::open(path)?;
            let bus = wrap_log(Box::new(bus), log)?;
            (
                PiperRobot::new(bus, kin, limits, setup.driver.clone())?,
                None,
            )
        }
    };
    let mut rig = Rig {
        robot,
        arm: arm.clone(),
        emulator,
        tactile: None,
        world: None,
        _tactile_feed: None,
    };
    let addr = match (&setup.tactile_udp, &rig.emulator) {
        (Some(a), _) => Some(a.clone()),
        (None, Some(_)) => Some("127.0.0.1:0".to_owned()),
        (None, None) => None,
    };
    if let Some(addr) = addr {
        let key = setup
            .tactile_key
            .as_deref()
            .map(PacketKey::from_file)
            .transpose()?;
        let intake = IntakeConfig {
            peer: setup.tactile_peer,
            key: key.clone(),
            ..IntakeConfig::default()
        };
        let mut source = UdpTactileSource::bind(&addr, TactileUdpConfig::default(), intake)
            .with_context(|| format!("cannot open the tactile input on {addr}"))?;
        if let Some(c) = &setup.tactile_calibration {
            source = source.with_calibration(c.clone());
        }
        let local = source.local_addr();
        match (&rig.emulator, &setup.emulator_world) {
            (Some(emu), Some(world)) => {
                rig.world = Some(WorldFeed::spawn(
                    world,
                    Arc::new(emu.motion_reader()),
                    Box::new(emu.gripper_stop_setter()),
                    &local.to_string(),
                    key,
                )?);
            }
            (Some(emu), None) => {
                rig._tactile_feed = Some(TactileFeed::spawn(
                    Box::new(emu.gripper_reader()),
                    &local.to_string(),
                    key,
                )?);
            }
            (None, Some(_)) => bail!("--emulator-world needs --piper-emulator"),
            (None, None) => {}
        }
        rig.tactile = Some(source.monitor());
        rig.robot = rig.robot.with_tactile(Box::new(source));
    }
    Ok(rig)
}

#[cfg(target_os = "linux")]
pub(crate) fn open_can(iface: &str) -> Result<Box<dyn CanBus>> {
    Ok(Box::new(torl_hw::piper::bus::SocketCanBus::open(iface)?))
}

#[cfg(not(target_os = "linux"))]
pub(crate) fn open_can(iface: &str) -> Result<Box<dyn CanBus>> {
    bail!("SocketCAN interface `{iface}` needs Linux; use --piper-emulator elsewhere")
}

/// What `torl piper check` reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CheckReport {
    /// The arm (with the command frames of other masters seen).
    #[serde(flatten)]
    pub arm: ArmReport,
    /// The tactile input over the listening time (`None` without one).
    pub tactile: Option<TactileReport>,
}

/// `torl piper check`: connect, read firmware and state, listen to the tactile input for
/// `listen`, move nothing.
pub fn check(setup: &RigSetup, arm: &RigConfig, listen: Duration) -> Result<CheckReport> {
    let mut rig = open_rig(setup, arm)?;
    rig.robot
        .configure()
        .context("cannot bring up the arm (nothing was moved)")?;
    if rig.tactile.is_some() {
        std::thread::sleep(listen);
    }
    let tactile = rig.tactile.as_ref().map(|m| {
        for n in m.take_notices() {
            eprintln!("{n}");
        }
        TactileReport::of(m)
    });
    Ok(CheckReport {
        arm: rig.robot.report()?,
        tactile,
    })
}

/// The human take-over: keyboard switch on stdin, actions from the leader arm.
fn takeover(setup: &RigSetup, kinematics: &ArmKinematics) -> Result<Option<LeaderTakeover>> {
    let Some(iface) = &setup.leader_can else {
        return Ok(None);
    };
    let leader =
        LeaderArm::spawn(open_can(iface).with_context(|| format!("leader arm on `{iface}`"))?);
    let switch = TakeoverSwitch::new();
    KeyboardSwitch::spawn(switch.clone(), std::io::BufReader::new(std::io::stdin()));
    eprintln!(
        "human take-over: type `t` + Enter to take over with the leader arm, `h` + Enter to hand back"
    );
    Ok(Some(LeaderTakeover::new(
        switch,
        leader,
        kinematics.clone(),
        LeaderTakeoverConfig::default(),
    )?))
}

/// The leader arm on `setup.leader_can` as the demonstrator of every step (its switch held on the
/// human side: no keyboard switch), for `torl collect --backend piper`.
pub fn demo_leader(setup: &RigSetup, kinematics: &ArmKinematics) -> Result<LeaderTakeover> {
    let Some(iface) = &setup.leader_can else {
        bail!(
            "--backend piper records demonstrations by leader-arm teleoperation: give --leader-can IFACE (the leader's own CAN interface)"
        );
    };
    let leader =
        LeaderArm::spawn(open_can(iface).with_context(|| format!("leader arm on `{iface}`"))?);
    let switch = TakeoverSwitch::new();
    switch.set_human(true);
    Ok(LeaderTakeover::new(
        switch,
        leader,
        kinematics.clone(),
        LeaderTakeoverConfig::default(),
    )?)
}

/// Quick-stops the arm on Ctrl-C and SIGTERM (the driver's stop flag).
pub fn stop_on_signals(rig: &Rig) -> Result<Arc<AtomicBool>> {
    let interrupted = rig.robot.stop_flag();
    signal_hook::flag::register(signal_hook::consts::SIGINT, Arc::clone(&interrupted))
        .context("cannot install the Ctrl-C handler")?;
    signal_hook::flag::register(signal_hook::consts::SIGTERM, Arc::clone(&interrupted))
        .context("cannot install the SIGTERM handler")?;
    Ok(interrupted)
}

/// Runs the episodes on the rig and writes the run directory.
pub fn run(config: &RigRunConfig, dir: &RunDir, trace: Option<&Path>) -> Result<RigResults> {
    dir.write_json("config.json", config)?;
    let mut trace_out = match trace {
        Some(p) => Some(BufWriter::new(
            std::fs::File::create(p)
                .with_context(|| format!("cannot create trace file {}", p.display()))?,
        )),
        None => None,
    };
    let mut rig = open_rig(&config.rig, &config.scene.rig_config())?;
    let interrupted = stop_on_signals(&rig)?;
    let mut human = takeover(&config.rig, rig.robot.commander().kinematics())?;
    rig.robot.configure().context("cannot bring up the arm")?;
    println!(
        "arm firmware {}; {} episode(s) of {}",
        rig.robot.firmware().unwrap_or("unknown (dry run)"),
        config.episodes,
        config.task.name()
    );
    let mut results: Vec<RigRunEpisode> = Vec::new();
    let mut jsonl = String::new();
    let mut steps_with_tactile = 0;
    let mut ages_s = Vec::new();
    for i in 0..config.episodes {
        let r = rig_episode(
            &mut rig,
            config,
            i,
            human.as_mut().map(|h| h as _),
            &mut trace_out,
            &mut StepTally {
                with_tactile: &mut steps_with_tactile,
                ages_s: &mut ages_s,
            },
        )
        .with_context(|| format!("episode {i} stopped"));
        let r = match r {
            Ok(r) => r,
            // The chain below would only repeat the interrupt; say it once.
            Err(_) if interrupted.load(Ordering::SeqCst) => {
                bail!("interrupted (Ctrl-C) in episode {i}: the arm was quick-stopped");
            }
            Err(e) => return Err(e),
        };
        println!(
            "episode {:>3}/{}  {:<14} {:6.2} s  {} steps ({} human){}",
            i + 1,
            config.episodes,
            format!("{:?}", r.result.end),
            r.result.duration_s,
            r.result.steps,
            r.result.human_steps,
            r.task_monitor
                .as_deref()
                .map(|o| format!("  task monitor: {o}"))
                .unwrap_or_default()
        );
        jsonl.push_str(&serde_json::to_string(&r)?);
        jsonl.push('\n');
        dir.write("episodes.jsonl", jsonl.as_bytes())?;
        results.push(r);
    }
    if let Some(w) = trace_out.as_mut() {
        w.flush().context("cannot write the trace")?;
    }
    let stats: DriverStats = rig.robot.stats();
    let summary = RigResults {
        task: config.task,
        backend: match config.rig.link {
            Link::Emulator => "piper-emulator".into(),
            _ => "piper".into(),
        },
        firmware: rig.robot.firmware().map(str::to_owned),
        episodes: results.len() as u64,
        task_monitor: rig.world.as_ref().map(|_| MonitorSummary {
            judged_by: TASK_MONITOR_JUDGE.into(),
            successes: results
                .iter()
                .filter(|r| r.task_monitor.as_deref() == Some("success"))
                .count() as u64,
            episodes: results.len() as u64,
        }),
        per_episode: results,
        loop_timing: rig.robot.loop_timing(),
        control_timing: rig.robot.control_timing(),
        tactile_age: AgeStats::of(ages_s),
        world: rig.world.as_ref().map(WorldFeed::report),
        frames_received: stats.frames_received,
        frames_sent: stats.frames_sent,
        watchdog_holds: stats.watchdog_holds,
        steps_with_tactile,
        tactile: rig.tactile.as_ref().map(TactileReport::of),
        bus_masters: stats.bus_masters,
    };
    dir.write_json("results.json", &summary)?;
    Ok(summary)
}

fn rig_episode(
    rig: &mut Rig,
    config: &RigRunConfig,
    episode: u64,
    human: Option<&mut dyn torl_hw::intervention::HumanInput>,
    trace: &mut Option<BufWriter<std::fs::File>>,
    tally: &mut StepTally<'_>,
) -> Result<RigRunEpisode> {
    rig.begin_episode(config.task, episode, None)?;
    let robot = &mut rig.robot;
    let world = rig.world.as_ref();
    let mut belief = NominalBelief::new(
        &config.scene,
        StartPoses::nominal(&config.scene),
        BeliefConfig::default(),
    )?;
    let spec = RigEpisodeSpec {
        task: config.task,
        expert: config.expert.clone(),
        episode,
        time_limit_s: config.time_limit_s,
        control_period_s: robot.spec().control_period_s,
    };
    let mut trace_error = None;
    let monitor = rig.tactile.clone();
    let mut on_step = |rec: &StepRecord| {
        tally.step(rec);
        // The rehearsal's ground truth: the stage the world's task monitor sees now.
        let labelled;
        let rec = match world {
            Some(w) => {
                labelled = StepRecord {
                    stage: w.stage().to_string(),
                    ..rec.clone()
                };
                &labelled
            }
            None => rec,
        };
        for n in monitor.iter().flat_map(TactileMonitor::take_notices) {
            eprintln!("{n}");
        }
        if let (Some(w), None) = (trace.as_mut(), &trace_error) {
            let line = serde_json::to_string(rec).map_err(std::io::Error::other);
            if let Err(e) = line.and_then(|l| writeln!(w, "{l}")) {
                trace_error = Some(e);
            }
        }
    };
    // A rehearsal holds the arm after the plan's end until the world's monitor decides, as the
    // simulator's episode does.
    let mut settled = || world.is_some_and(|w| w.decided().is_some());
    let settle = world.map(|w| {
        (
            &mut settled as torl_hw::runner::Settled<'_>,
            w.settle_steps(spec.control_period_s),
        )
    });
    let result = run_belief_episode_settled(robot, &mut belief, &spec, human, &mut on_step, settle);
    // Judged before the arm parks: what parking does to the objects is no part of the episode.
    let task_monitor = world.map(WorldFeed::judge).transpose();
    let parked = robot.deactivate();
    let result = result?;
    parked.context("cannot park the arm")?;
    let task_monitor = task_monitor?.map(|o| o.label());
    if let Some(e) = trace_error {
        bail!("cannot write the trace: {e}");
    }
    Ok(RigRunEpisode {
        result,
        task_monitor,
    })
}

/// What a rig run counts over its steps.
struct StepTally<'a> {
    /// Steps whose observation carried a tactile sample.
    with_tactile: &'a mut u64,
    /// Age of each step's tactile sample (since it arrived), s.
    ages_s: &'a mut Vec<f64>,
}

impl StepTally<'_> {
    fn step(&mut self, rec: &StepRecord) {
        *self.with_tactile += u64::from(rec.wrench.is_some());
        // The driver stamps a sample `now − age` on the episode's clock.
        if let Some(stamp) = rec.tactile_stamp_s {
            self.ages_s.push((rec.t_s - stamp).max(0.0));
        }
    }
}
