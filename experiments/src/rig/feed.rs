//! What feeds the rig's UDP tactile input when the arm is the emulator: the emulated pads of the
//! grip alone ([`TactileFeed`]), or the rapier world following the emulated arm in real time
//! ([`WorldFeed`], `--emulator-world`), whose virtual pads send taxels and wrench as a pad bridge
//! would and whose task monitor judges each episode (a stand-in for the operator's verdict,
//! marked as such wherever it is written).

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};
use torl_hw::piper::emulator::ArmMotion;
use torl_hw::tactile_udp::{PacketKey, SyntheticGripConfig, TactilePacket, TactileSender};
use torl_sim::follower::{ArmSample, MotionWindow, WorldFollower};
use torl_sim::scene::SceneConfig;
use torl_sim::seed::{Stream, derive, rng};
use torl_sim::task::{Outcome, Stage, Task};
use torl_sim::world::StartPoses;

/// Emulated pads: sends the synthetic grip wrench of the emulator's gripper over UDP at 100 Hz.
pub(super) struct TactileFeed {
    quit: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// Period of the emulated tactile stream.
const TACTILE_FEED_PERIOD: Duration = Duration::from_millis(10);

impl TactileFeed {
    pub(super) fn spawn(
        stroke_m: Box<dyn Fn() -> f64 + Send>,
        target: &str,
        key: Option<PacketKey>,
    ) -> Result<TactileFeed> {
        let sender = TactileSender::connect_from(target, None, key)?;
        let quit = Arc::new(AtomicBool::new(false));
        let q = Arc::clone(&quit);
        let model = SyntheticGripConfig::default();
        let t0 = std::time::Instant::now();
        let thread = std::thread::spawn(move || {
            while !q.load(Ordering::SeqCst) {
                let packet = model.packet(t0.elapsed().as_secs_f64(), stroke_m());
                // A lost packet is a stale sample to the receiver, which is what it checks for.
                let _ = sender.send(&packet);
                std::thread::sleep(TACTILE_FEED_PERIOD);
            }
        });
        Ok(TactileFeed {
            quit,
            thread: Some(thread),
        })
    }
}

impl Drop for TactileFeed {
    fn drop(&mut self) {
        self.quit.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The world behind the emulated arm (`--emulator-world`; saved in `config.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EmulatorWorld {
    /// The world's scene file: objects, fixtures, pads and their sensor model.
    pub scene_file: PathBuf,
    /// The scene's shift applied to the world (`None`: the file as it is). The rig's plan keeps
    /// its own nominal scene.
    pub shift: Option<String>,
    /// Seed of each episode's hidden variations (keeper edge, holder registration, egg size, where
    /// the scene varies them) and of the pads' noise; independent of a run's own seed. Default 0.
    #[serde(default)]
    pub seed: u64,
    /// Share of pad packets dropped before they are sent, as a lossy link to a pad bridge would,
    /// in [0, 1). Default 0.
    #[serde(default)]
    pub packet_loss: f64,
    /// Longest hold of the arm after the plan's end while the world's task monitor has not
    /// decided, s (the simulator's episode holds until the outcome settles). Default 2.
    #[serde(default = "default_settle_s")]
    pub settle_s: f64,
    /// Window over which the emulated arm's position and speed are averaged before they drive
    /// the world's joint motors, s ([`MotionWindow`]). Default 0.02: four of the emulated arm's
    /// 5 ms command periods.
    #[serde(default = "default_motion_window_s")]
    pub motion_window_s: f64,
}

/// The default [`EmulatorWorld::settle_s`], s.
pub fn default_settle_s() -> f64 {
    2.0
}

/// Longest [`EmulatorWorld::motion_window_s`], s.
const MAX_MOTION_WINDOW_S: f64 = 1.0;

/// The default [`EmulatorWorld::motion_window_s`], s.
pub fn default_motion_window_s() -> f64 {
    0.02
}

/// Why an [`EmulatorWorld`] was refused; each names the flag or field and the value.
#[derive(Debug, thiserror::Error)]
pub enum EmulatorWorldError {
    /// `motion_window_s` outside `[0, MAX_MOTION_WINDOW_S]`.
    #[error("--emulator-motion-window-s must be in [0, {max_s}] s, got {got_s}")]
    MotionWindow {
        /// The value given, s.
        got_s: f64,
        /// The longest window, s.
        max_s: f64,
    },
    /// `settle_s` negative or not finite.
    #[error("emulator world: settle_s must be a finite number of seconds ≥ 0, got {got_s}")]
    Settle {
        /// The value given, s.
        got_s: f64,
    },
    /// `packet_loss` outside `[0, 1)`.
    #[error("--emulator-packet-loss must be in [0, 1), got {got}")]
    PacketLoss {
        /// The value given.
        got: f64,
    },
    /// The scene file (with its shift) does not load.
    #[error("cannot load the emulator world {}", path.display())]
    Scene {
        /// The scene file.
        path: PathBuf,
        /// What the scene loader said (it names the field or the shift).
        #[source]
        source: torl_sim::scene::SceneError,
    },
}

impl EmulatorWorld {
    /// The world's scene, loaded and checked (the error names the file and the shift).
    pub fn scene(&self) -> Result<SceneConfig, EmulatorWorldError> {
        SceneConfig::load(&self.scene_file, self.shift.as_deref()).map_err(|source| {
            EmulatorWorldError::Scene {
                path: self.scene_file.clone(),
                source,
            }
        })
    }

    /// Checks the settings: the window and the hold are in range, the loss is a share, the scene
    /// loads.
    pub fn check(&self) -> Result<(), EmulatorWorldError> {
        if !(0.0..=MAX_MOTION_WINDOW_S).contains(&self.motion_window_s) {
            return Err(EmulatorWorldError::MotionWindow {
                got_s: self.motion_window_s,
                max_s: MAX_MOTION_WINDOW_S,
            });
        }
        if !(self.settle_s.is_finite() && self.settle_s >= 0.0) {
            return Err(EmulatorWorldError::Settle {
                got_s: self.settle_s,
            });
        }
        if !(0.0..1.0).contains(&self.packet_loss) {
            return Err(EmulatorWorldError::PacketLoss {
                got: self.packet_loss,
            });
        }
        self.scene().map(|_| ())
    }

    /// Episode `episode`'s starts: the objects where the nominal scene puts them (the rig's plan
    /// perceives nothing else), the hidden variations drawn from the seed — for evaluation trial
    /// set `evaluation`, from the evaluation stream (disjoint from the episodes').
    fn starts(&self, scene: &SceneConfig, episode: u64, evaluation: Option<u64>) -> StartPoses {
        let seed = match evaluation {
            Some(set) => derive(self.seed, Stream::Evaluation, set),
            None => self.seed,
        };
        StartPoses {
            cup_xy_m: scene.cup.start.center_xy_m,
            egg_nest_xy_m: scene.egg.start.center_xy_m,
            ..StartPoses::sample(scene, seed, episode)
        }
    }
}

/// How the world kept up with real time, and what its pads sent.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct WorldReport {
    /// Physics steps taken.
    pub physics_steps: u64,
    /// Pad samples sent over UDP.
    pub packets_sent: u64,
    /// Pad samples dropped on purpose (`packet_loss`).
    pub packets_dropped: u64,
    /// How far the world's clock trailed real time when a pass of the feed ended: median, ms.
    pub behind_p50_ms: f64,
    /// 99th percentile, ms.
    pub behind_p99_ms: f64,
    /// Largest, ms.
    pub behind_max_ms: f64,
}

/// How many passes of the feed its lag statistics keep (one a millisecond: the last ≈ 4 min).
const LAG_WINDOW: usize = 1 << 18;

struct WorldShared {
    follower: WorldFollower,
    report: WorldReport,
    behind_s: std::collections::VecDeque<f64>,
}

/// The world following the emulated arm on its own thread: every millisecond it reads the arm's
/// joints, steps the physics to real time, and sends each new pad sample to the rig's tactile
/// input. Episodes are reset and judged from the rig's loop.
pub struct WorldFeed {
    config: EmulatorWorld,
    scene: SceneConfig,
    t0: Instant,
    motion: Arc<dyn Fn() -> ArmMotion + Send + Sync>,
    shared: Arc<Mutex<WorldShared>>,
    quit: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

fn lock(s: &Mutex<WorldShared>) -> MutexGuard<'_, WorldShared> {
    s.lock().unwrap_or_else(PoisonError::into_inner)
}

fn sample(m: ArmMotion) -> ArmSample {
    ArmSample {
        q_rad: m.q_rad,
        qd_rad_s: m.qd_rad_s,
        gripper_m: m.gripper_m,
    }
}

/// Period of the feed's passes.
const WORLD_FEED_PERIOD: Duration = Duration::from_millis(1);

impl WorldFeed {
    /// Starts the world of `config` behind the arm `motion` reads, sending to `target`; the
    /// world's finger opening goes back to the arm through `gripper_stop` (the jaws stop on what
    /// they hold, so the arm reports the opening the world measures).
    pub fn spawn(
        config: &EmulatorWorld,
        motion: Arc<dyn Fn() -> ArmMotion + Send + Sync>,
        gripper_stop: Box<dyn Fn(Option<f64>) + Send>,
        target: &str,
        key: Option<PacketKey>,
    ) -> Result<WorldFeed> {
        let scene = config.scene()?;
        let t0 = Instant::now();
        let follower = WorldFollower::new(
            &scene,
            Task::Latch,
            config.starts(&scene, 0, None),
            &sample(motion()),
            0.0,
        )
        .context("cannot build the emulator world")?;
        let shared = Arc::new(Mutex::new(WorldShared {
            follower,
            report: WorldReport::default(),
            behind_s: Default::default(),
        }));
        let sender = TactileSender::connect_from(target, None, key)?;
        let quit = Arc::new(AtomicBool::new(false));
        let thread = {
            let (shared, quit, motion) =
                (Arc::clone(&shared), Arc::clone(&quit), Arc::clone(&motion));
            let mut loss = rng(config.seed, Stream::PacketLoss, 0);
            let p_loss = config.packet_loss;
            let mut window = MotionWindow::new(config.motion_window_s);
            std::thread::spawn(move || {
                use rand::Rng;
                while !quit.load(Ordering::SeqCst) {
                    let mut arm = sample(motion());
                    let now = t0.elapsed().as_secs_f64();
                    (arm.q_rad, arm.qd_rad_s) = window.push(now, arm.q_rad);
                    let frame = {
                        let mut s = lock(&shared);
                        let steps = s.follower.follow(now, &arm);
                        s.report.physics_steps += steps as u64;
                        let behind = t0.elapsed().as_secs_f64() - s.follower.now_s();
                        if s.behind_s.len() >= LAG_WINDOW {
                            s.behind_s.pop_front();
                        }
                        s.behind_s.push_back(behind.max(0.0));
                        gripper_stop(Some(s.follower.world().gripper_opening_m()));
                        let frame = s.follower.take_frame();
                        if frame.is_some() {
                            let dropped = p_loss > 0.0 && loss.random::<f64>() < p_loss;
                            s.report.packets_dropped += u64::from(dropped);
                            s.report.packets_sent += u64::from(!dropped);
                            frame.filter(|_| !dropped)
                        } else {
                            None
                        }
                    };
                    if let Some(f) = frame {
                        let packet = TactilePacket {
                            stamp_s: f.stamp_s,
                            seq: None,
                            session: 0,
                            wrench: f.wrench,
                            taxels_n: Some(f.taxels_n),
                        };
                        // A lost packet is a stale sample to the receiver, which is what it checks for.
                        let _ = sender.send(&packet);
                    }
                    std::thread::sleep(WORLD_FEED_PERIOD);
                }
            })
        };
        Ok(WorldFeed {
            config: config.clone(),
            scene,
            t0,
            motion,
            shared,
            quit,
            thread: Some(thread),
        })
    }

    /// A handle on the world for readers beside the rig's loop (the ground-truth stage, the
    /// scripted operator), valid while the feed runs.
    pub fn view(&self) -> WorldView {
        WorldView(Arc::clone(&self.shared))
    }

    /// Starts episode `episode` of `task` (of evaluation trial set `evaluation`, if one): the
    /// world rebuilt with the objects at their starts and its arm where the emulated arm is now.
    pub fn reset(&self, task: Task, episode: u64, evaluation: Option<u64>) -> Result<()> {
        self.alive()?;
        let starts = self.config.starts(&self.scene, episode, evaluation);
        let arm = sample((self.motion)());
        let now = self.t0.elapsed().as_secs_f64();
        lock(&self.shared)
            .follower
            .reset(task, starts, &arm, now)
            .context("cannot rebuild the emulator world")
    }

    /// The task monitor's verdict on the episode now (kept while the arm parks); an error when
    /// the world's thread has died (its world froze).
    pub fn judge(&self) -> Result<Outcome> {
        self.alive()?;
        Ok(lock(&self.shared).follower.judge())
    }

    /// The task monitor's first decision this episode, if it has reached one.
    pub fn decided(&self) -> Option<Outcome> {
        lock(&self.shared).follower.decided()
    }

    /// The ground-truth stage now.
    pub fn stage(&self) -> Stage {
        self.view().stage()
    }

    /// Control steps the arm holds after the plan's end, at most, for the monitor to decide.
    pub fn settle_steps(&self, control_period_s: f64) -> u32 {
        (self.config.settle_s / control_period_s).ceil() as u32
    }

    fn alive(&self) -> Result<()> {
        if self.thread.as_ref().is_none_or(|t| t.is_finished()) {
            anyhow::bail!("the emulator world's thread has stopped (its physics failed)");
        }
        Ok(())
    }

    /// How the world kept up, so far.
    pub fn report(&self) -> WorldReport {
        let s = lock(&self.shared);
        // The same percentiles as the tactile ages of a run.
        let lag = super::AgeStats::of(s.behind_s.iter().copied().collect());
        WorldReport {
            behind_p50_ms: lag.map_or(0.0, |l| l.p50_ms),
            behind_p99_ms: lag.map_or(0.0, |l| l.p99_ms),
            behind_max_ms: lag.map_or(0.0, |l| l.max_ms),
            ..s.report.clone()
        }
    }
}

/// A reader's handle on the world of a [`WorldFeed`] ([`WorldFeed::view`]).
#[derive(Clone)]
pub struct WorldView(Arc<Mutex<WorldShared>>);

/// The world's ground truth at one step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrueStage {
    /// The stage its task monitor sees (after the outcome is decided: the last one it ran).
    pub stage: Stage,
    /// Whether the monitor is still running: once it has decided the outcome, the simulator's
    /// episode would have ended, so a sim-trained estimator has no stage to be right about.
    pub running: bool,
}

impl WorldView {
    /// The ground-truth stage now.
    pub fn stage(&self) -> Stage {
        lock(&self.0).follower.stage()
    }

    /// The stage now, and whether the world's task monitor is still running (it has not
    /// decided the outcome).
    pub fn truth(&self) -> TrueStage {
        let s = lock(&self.0);
        TrueStage {
            stage: s.follower.stage(),
            running: s.follower.decided().is_none(),
        }
    }

    /// Runs `f` on the world as it is now (what the scripted operator sees).
    pub fn with_world<T>(&self, f: impl FnOnce(&WorldFollower) -> T) -> T {
        f(&lock(&self.0).follower)
    }

    /// Tells the world's judging whether a human deals with a failure they may still undo
    /// ([`WorldFollower::set_human_engaged`]).
    pub fn set_human_engaged(&self, engaged: bool) {
        lock(&self.0).follower.set_human_engaged(engaged);
    }
}

impl Drop for WorldFeed {
    fn drop(&mut self) {
        self.quit.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn world() -> EmulatorWorld {
        EmulatorWorld {
            scene_file: torl_sim::scene::default_scene_path(),
            shift: None,
            seed: 0,
            packet_loss: 0.0,
            settle_s: default_settle_s(),
            motion_window_s: default_motion_window_s(),
        }
    }

    #[test]
    fn the_default_world_settings_pass_the_check() {
        world().check().unwrap();
    }

    #[test]
    fn each_bad_world_setting_is_refused_with_its_own_error() {
        let refused = |w: EmulatorWorld| w.check().unwrap_err();
        assert!(matches!(
            refused(EmulatorWorld {
                motion_window_s: 1.5,
                ..world()
            }),
            EmulatorWorldError::MotionWindow { got_s, .. } if got_s == 1.5
        ));
        for bad in [-0.1, f64::NAN, f64::INFINITY] {
            assert!(matches!(
                refused(EmulatorWorld {
                    settle_s: bad,
                    ..world()
                }),
                EmulatorWorldError::Settle { .. }
            ));
        }
        assert!(matches!(
            refused(EmulatorWorld {
                packet_loss: 1.0,
                ..world()
            }),
            EmulatorWorldError::PacketLoss { got } if got == 1.0
        ));
        let no_shift = refused(EmulatorWorld {
            shift: Some("no_such_shift".into()),
            ..world()
        });
        assert!(matches!(no_shift, EmulatorWorldError::Scene { .. }));
        let chain = format!("{:#}", anyhow::Error::from(no_shift));
        assert!(
            chain.contains("cannot load the emulator world") && chain.contains("no_such_shift"),
            "{chain}"
        );
    }
}
