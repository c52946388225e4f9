//! Saving and loading a [`Refiner`]: networks, target networks, both optimizers' state and the
//! learner step, each file written atomically, and a load that refuses a different configuration.

use std::fs;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::tensor::Device;
use serde::{Deserialize, Serialize};
use torl_policy::config_diff::first_difference;

use super::{Refiner, RefinerConfig, RefinerError, adam, file_err};

impl Refiner {
    /// Writes the networks (online and target), both optimizers' state, the learner step and
    /// `refiner_config.json` into `dir` (created if needed). Each file is written under a temporary
    /// name and renamed into place, so a crash never leaves a half-written file under a final name.
    pub fn save(&self, dir: &Path) -> Result<(), RefinerError> {
        fs::create_dir_all(dir).map_err(|e| file_err(dir, e))?;
        let put = |name: &str, write: &dyn Fn(&Path) -> Result<(), String>| {
            let fin = dir.join(name);
            let tmp = dir.join(format!(".{name}.tmp"));
            write(&tmp).map_err(|e| file_err(&tmp, e))?;
            fs::rename(&tmp, &fin).map_err(|e| file_err(&fin, e))
        };
        let json = |v: &dyn erased::Json| v.json();
        put(CONFIG_FILE, &|p| {
            fs::write(p, json(&self.config)?).map_err(|e| e.to_string())
        })?;
        put(STATE_FILE, &|p| {
            fs::write(
                p,
                json(&LearnerState {
                    learner_step: self.step,
                })?,
            )
            .map_err(|e| e.to_string())
        })?;
        put(ACTOR, &|p| {
            self.actor.clone().save_file(p).map_err(|e| e.to_string())
        })?;
        put(CRITICS, &|p| {
            self.critics.clone().save_file(p).map_err(|e| e.to_string())
        })?;
        put(ACTOR_TARGET, &|p| {
            self.actor_target
                .clone()
                .save_file(p)
                .map_err(|e| e.to_string())
        })?;
        put(CRITICS_TARGET, &|p| {
            self.critics_target
                .clone()
                .save_file(p)
                .map_err(|e| e.to_string())
        })?;
        put(ACTOR_OPT, &|p| save_optimizer(&self.actor_opt, p))?;
        put(CRITIC_OPT, &|p| save_optimizer(&self.critic_opt, p))?;
        Ok(())
    }

    /// Loads a refiner saved by [`Refiner::save`]. Refuses a directory whose `refiner_config.json`
    /// differs from `expected` (every field but `seed`), naming the first differing field, and a
    /// missing or unreadable file, naming the file.
    pub fn load(
        dir: &Path,
        expected: &RefinerConfig,
        device: &Device,
    ) -> Result<Refiner, RefinerError> {
        let cfg_path = dir.join(CONFIG_FILE);
        let text = fs::read_to_string(&cfg_path).map_err(|e| file_err(&cfg_path, e))?;
        let saved: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| file_err(&cfg_path, e))?;
        let want = serde_json::to_value(expected).map_err(|e| file_err(&cfg_path, e))?;
        if let Some((field, e, f)) = first_difference(&want, &saved, &["seed"]) {
            return Err(RefinerError::ConfigMismatch {
                field,
                expected: e,
                found: f,
            });
        }
        let mut r = expected.init(device);
        let state_path = dir.join(STATE_FILE);
        let state: LearnerState = fs::read_to_string(&state_path)
            .map_err(|e| e.to_string())
            .and_then(|t| serde_json::from_str(&t).map_err(|e| e.to_string()))
            .map_err(|e| file_err(&state_path, e))?;
        r.step = state.learner_step;
        let need = |name: &str| -> Result<PathBuf, RefinerError> {
            let p = dir.join(name);
            if p.is_file() {
                Ok(p)
            } else {
                Err(file_err(&p, "missing"))
            }
        };
        let p = need(ACTOR)?;
        r.actor = r.actor.try_load_file(&p).map_err(|e| file_err(&p, e))?;
        let p = need(CRITICS)?;
        r.critics = r.critics.try_load_file(&p).map_err(|e| file_err(&p, e))?;
        let p = need(ACTOR_TARGET)?;
        r.actor_target = r
            .actor_target
            .try_load_file(&p)
            .map_err(|e| file_err(&p, e))?;
        let p = need(CRITICS_TARGET)?;
        r.critics_target = r
            .critics_target
            .try_load_file(&p)
            .map_err(|e| file_err(&p, e))?;
        let p = need(ACTOR_OPT)?;
        r.actor_opt = adam().load(&p).map_err(|e| file_err(&p, e))?;
        let p = need(CRITIC_OPT)?;
        r.critic_opt = adam().load(&p).map_err(|e| file_err(&p, e))?;
        Ok(r)
    }
}

/// Writes `opt`'s state to `path` with its tensors in name order. burn lays them out in the order
/// of a hash map seeded afresh in every process, so the same state would be saved as different
/// bytes by every run (and a resumed run's checkpoint could not be compared with an
/// uninterrupted run's); loading looks the tensors up by name, so the order changes nothing else.
fn save_optimizer(opt: &ModuleOptimizer, path: &Path) -> Result<(), String> {
    let bytes = opt.into_bytes().map_err(|e| e.to_string())?;
    let reader = burn_pack::Reader::from_bytes(bytes).map_err(|e| e.to_string())?;
    let (scalars, metadata) = (reader.scalars().clone(), reader.metadata().clone());
    let mut tensors = reader.into_tensors().map_err(|e| e.to_string())?;
    tensors.sort_by(|a, b| a.name.cmp(&b.name));
    let mut writer = burn_pack::Writer::new(tensors);
    for (key, value) in &scalars {
        writer = writer.with_scalar(key, *value);
    }
    for (key, value) in &metadata {
        writer = writer.with_metadata(key, value);
    }
    writer.write_to_file(path).map_err(|e| e.to_string())
}

/// The file names of a saved refiner.
pub const CONFIG_FILE: &str = "refiner_config.json";
const STATE_FILE: &str = "learner_state.json";
const ACTOR: &str = "actor.bpk";
const CRITICS: &str = "critics.bpk";
const ACTOR_TARGET: &str = "actor_target.bpk";
const CRITICS_TARGET: &str = "critics_target.bpk";
const ACTOR_OPT: &str = "actor_adam.bpk";
const CRITIC_OPT: &str = "critics_adam.bpk";

#[derive(Serialize, Deserialize)]
struct LearnerState {
    learner_step: u64,
}

mod erased {
    /// Object-safe JSON serialisation for the save helper.
    pub trait Json {
        fn json(&self) -> Result<String, String>;
    }
    impl<T: serde::Serialize> Json for T {
        fn json(&self) -> Result<String, String> {
            serde_json::to_string_pretty(self).map_err(|e| e.to_string())
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::learner_bench::random_batch;

    /// The round trip restores the Adam state: a loaded refiner whose optimizers are replaced by
    /// fresh ones updates differently from the original, the loaded one identically.
    #[test]
    fn loaded_optimizer_state_is_what_makes_the_next_update_match() {
        let dev = Device::flex();
        let cfg = RefinerConfig {
            context_dim: 5,
            action_dim: 3,
            hidden: 8,
            actor_layers: 1,
            critic_layers: 1,
            ..RefinerConfig::default()
        };
        let batch = random_batch(&cfg, 4, 1);
        let mut r = cfg.init(&dev);
        for _ in 0..3 {
            r.update(&batch).unwrap();
        }
        let dir = std::env::temp_dir().join(format!("torl-refiner-opt-{}", std::process::id()));
        r.save(&dir).unwrap();
        let mut l = Refiner::load(&dir, &cfg, &dev).unwrap();
        let mut f = Refiner::load(&dir, &cfg, &dev).unwrap();
        f.actor_opt = adam();
        f.critic_opt = adam();
        let (sr, sl, sf) = (
            r.update(&batch).unwrap(),
            l.update(&batch).unwrap(),
            f.update(&batch).unwrap(),
        );
        assert_eq!(sr, sl);
        assert_eq!(
            r.act(&batch.context).unwrap(),
            l.act(&batch.context).unwrap()
        );
        assert_ne!(
            r.act(&batch.context).unwrap(),
            f.act(&batch.context).unwrap()
        );
        assert_eq!(
            sr.critic_loss_task, sf.critic_loss_task,
            "same weights before the step"
        );
        let _ = fs::remove_dir_all(&dir);
    }
}
