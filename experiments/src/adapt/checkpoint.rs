//! Checkpoints of an adaptation run: `checkpoint/` beside `config.json` holds the refiner (weights,
//! targets, Adam state, learner step, its own config), the executing actor snapshot, the run state
//! (counters, curve, episode log) and the mark of the replay log. The replay itself is
//! `replay.jsonl` beside `checkpoint/`, an append-only log ([`torl_rl::replay_log`]): a checkpoint
//! appends the chunks stored since the last one, so its cost does not grow with the run. The
//! random streams need no state of their own: each is derived from `(seed, stream, index)`.
//!
//! The log's new lines are flushed first; then the rest is written into `checkpoint.tmp/` and
//! swapped in by renames (`checkpoint/` → `checkpoint.old/`, `checkpoint.tmp/` → `checkpoint/`),
//! so a crash at any moment leaves a complete checkpoint under `checkpoint/` or
//! `checkpoint.old/`; loading takes the former, else the latter, and reads the log up to that
//! checkpoint's mark.

use super::AdaptState;
use super::config::AdaptConfig;
use anyhow::{Context, Result, bail};
use std::fs;
use std::path::{Path, PathBuf};
use torl_rl::Device;
use torl_rl::refiner::{ActorSnapshot, Refiner};
use torl_rl::replay::Replay;
use torl_rl::replay_log::{self, LogMark};

const DIR: &str = "checkpoint";
const TMP: &str = "checkpoint.tmp";
const OLD: &str = "checkpoint.old";
const STATE: &str = "state.json";
/// The replay log, beside `checkpoint/` (appended to, never swapped).
pub const REPLAY_LOG: &str = "replay.jsonl";
/// The checkpoint's mark in the replay log.
const REPLAY_MARK: &str = "replay_mark.json";
const REFINER: &str = "refiner";
const SNAPSHOT: &str = "snapshot.bpk";
const CURVE_ACTORS: &str = "curve_actors";

/// Writes a checkpoint of `state`, `replay` and the learner into `run`.
pub fn save(
    run: &Path,
    state: &AdaptState,
    replay: &Replay,
    learner: Option<(&Refiner, &ActorSnapshot)>,
) -> Result<()> {
    let tmp = run.join(TMP);
    if tmp.exists() {
        fs::remove_dir_all(&tmp).with_context(|| format!("cannot clear {}", tmp.display()))?;
    }
    fs::create_dir_all(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
    if let Some((refiner, snapshot)) = learner {
        refiner
            .save(&tmp.join(REFINER))
            .context("cannot save the refiner")?;
        snapshot
            .save(&tmp.join(SNAPSHOT))
            .context("cannot save the actor snapshot")?;
    }
    // Append from the committed checkpoint's mark: lines past it never committed.
    let from = match complete(run) {
        Some(dir) => read_mark(&dir)?,
        None => LogMark::default(),
    };
    let mark = replay_log::append(&run.join(REPLAY_LOG), replay, from)
        .context("cannot append to the replay log")?;
    crate::rundir::write_atomic(
        &tmp.join(REPLAY_MARK),
        serde_json::to_string(&mark)?.as_bytes(),
    )?;
    crate::rundir::write_atomic(&tmp.join(STATE), serde_json::to_string(state)?.as_bytes())?;
    let (dir, old) = (run.join(DIR), run.join(OLD));
    if old.exists() {
        fs::remove_dir_all(&old).with_context(|| format!("cannot clear {}", old.display()))?;
    }
    if dir.exists() {
        fs::rename(&dir, &old).with_context(|| format!("cannot move {}", dir.display()))?;
    }
    fs::rename(&tmp, &dir).with_context(|| format!("cannot move {}", tmp.display()))?;
    if old.exists() {
        fs::remove_dir_all(&old).with_context(|| format!("cannot clear {}", old.display()))?;
    }
    Ok(())
}

/// A loaded checkpoint.
pub struct Loaded {
    /// The run state.
    pub state: AdaptState,
    /// The replay.
    pub replay: Replay,
    /// The refiner and its executing snapshot (None for `ref-only`).
    pub refiner: Option<(Refiner, ActorSnapshot)>,
}

fn read_mark(checkpoint: &Path) -> Result<LogMark> {
    let path = checkpoint.join(REPLAY_MARK);
    let text =
        fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{} is corrupt", path.display()))
}

fn complete(run: &Path) -> Option<PathBuf> {
    [DIR, OLD]
        .iter()
        .map(|d| run.join(d))
        .find(|d| d.join(STATE).is_file())
}

/// Loads the latest complete checkpoint of `run` for `cfg`. A run killed before its first
/// checkpoint starts over (same seed, same run).
pub fn load(run: &Path, cfg: &AdaptConfig, device: &Device) -> Result<Loaded> {
    let Some(dir) = complete(run) else {
        return Ok(Loaded {
            state: AdaptState::start(cfg),
            replay: Replay::new(),
            refiner: None,
        });
    };
    let state = read_state(&dir)?;
    let replay = replay_log::read(&run.join(REPLAY_LOG), read_mark(&dir)?)
        .context("cannot load the checkpoint's replay")?;
    let refiner = if cfg.variant.learns() && dir.join(REFINER).is_dir() {
        let r = Refiner::load(&dir.join(REFINER), &cfg.refiner, device).with_context(|| {
            format!(
                "checkpoint {} does not match this run's refiner",
                dir.display()
            )
        })?;
        if r.learner_step() != state.learner_steps {
            bail!(
                "checkpoint {}: the refiner is at learner step {} but the run state says {}",
                dir.display(),
                r.learner_step(),
                state.learner_steps
            );
        }
        let s = r
            .load_snapshot(&dir.join(SNAPSHOT), state.snapshot_step)
            .context("cannot load the actor snapshot")?;
        Some((r, s))
    } else {
        None
    };
    Ok(Loaded {
        state,
        replay,
        refiner,
    })
}

/// The run state of `run`'s committed checkpoint (None: it has none).
pub fn state(run: &Path) -> Result<Option<AdaptState>> {
    match complete(run) {
        Some(dir) => Ok(Some(read_state(&dir)?)),
        None => Ok(None),
    }
}

fn read_state(dir: &Path) -> Result<AdaptState> {
    let path = dir.join(STATE);
    let text =
        fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text)
        .with_context(|| format!("checkpoint state {} is corrupt", path.display()))
}

/// The refiner of `run`'s committed checkpoint alone (no replay), for evaluating it elsewhere;
/// `cfg` is the run's own configuration. A refiner of another size or window is refused, naming
/// the differing field.
pub fn load_refiner(run: &Path, cfg: &AdaptConfig, device: &Device) -> Result<Refiner> {
    let Some(dir) = complete(run) else {
        bail!(
            "{} has no checkpoint yet (no refiner to evaluate)",
            run.display()
        );
    };
    Refiner::load(&dir.join(REFINER), &cfg.refiner, device).with_context(|| {
        format!(
            "the refiner in {} does not match its run's {} configuration",
            dir.display(),
            cfg.stage.name()
        )
    })
}

fn curve_actor_path(run: &Path, online_min: f64) -> PathBuf {
    run.join(CURVE_ACTORS)
        .join(format!("actor-{online_min:07.2}min.bpk"))
}

/// Keeps the actor of a curve point for the hinge diagnostic.
pub fn save_curve_actor(run: &Path, online_min: f64, actor: &ActorSnapshot) -> Result<()> {
    let dir = run.join(CURVE_ACTORS);
    fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    actor
        .save(&curve_actor_path(run, online_min))
        .context("cannot save a curve actor")
}

/// The curve actors of the points already in `state` (after a resume).
pub fn load_curve_actors(
    run: &Path,
    refiner: Option<&Refiner>,
    state: &AdaptState,
) -> Result<Vec<(f64, ActorSnapshot)>> {
    let Some(r) = refiner else {
        return Ok(Vec::new());
    };
    state
        .curve
        .iter()
        .map(|p| {
            let s = r
                .load_snapshot(&curve_actor_path(run, p.online_min), p.learner_steps)
                .with_context(|| format!("curve actor at {} min", p.online_min))?;
            Ok((p.online_min, s))
        })
        .collect()
}

/// Refuses to resume `run` with a configuration other than the one it was started with, naming
/// the first differing field.
pub fn check_config(run: &Path, cfg: &AdaptConfig) -> Result<()> {
    let path = run.join("config.json");
    let text =
        fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
    let raw: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("{} is not valid JSON", path.display()))?;
    // Read as a configuration where it is one, so that a setting added since the run started
    // compares at its default (an older run resumes as it ran); otherwise as written.
    let saved = match serde_json::from_value::<AdaptConfig>(raw.clone()) {
        Ok(c) => serde_json::to_value(c)?,
        Err(_) => raw,
    };
    let given = serde_json::to_value(cfg)?;
    if let Some(field) = first_difference("", &saved, &given) {
        bail!(
            "cannot resume {}: this command's configuration differs from its config.json at `{field}` (saved {}, given {}); repeat the original command with --resume",
            run.display(),
            lookup(&saved, &field),
            lookup(&given, &field)
        );
    }
    Ok(())
}

fn first_difference(prefix: &str, a: &serde_json::Value, b: &serde_json::Value) -> Option<String> {
    use serde_json::Value;
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
            let path = |k: &str| {
                if prefix.is_empty() {
                    k.to_owned()
                } else {
                    format!("{prefix}.{k}")
                }
            };
            // This level's own values first (`variant` before `refiner.ic`), then the nested ones.
            let own = keys.iter().find(|k| match (x.get(**k), y.get(**k)) {
                (Some(Value::Object(_)), Some(Value::Object(_))) => false,
                (p, q) => p != q,
            });
            if let Some(k) = own {
                return Some(path(k));
            }
            keys.into_iter().find_map(|k| match (x.get(k), y.get(k)) {
                (Some(p), Some(q)) => first_difference(&path(k), p, q),
                _ => Some(path(k)),
            })
        }
        _ if a == b => None,
        _ => Some(prefix.to_owned()),
    }
}

fn lookup(v: &serde_json::Value, path: &str) -> String {
    path.split('.')
        .try_fold(v, |v, k| v.get(k))
        .map(|v| v.to_string())
        .unwrap_or_else(|| "nothing".into())
}
