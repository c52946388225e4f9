//! Training the learned reference on a demonstration dataset by joint action–wrench flow matching
//! (paper eq. 2): `L = ‖û_a − u_a‖² + λ_w ‖û_w − u_w‖²` (means over the action and the wrench
//! entries), flow times `s ~ U(0, 1)`, noise `ε ~ N(0, I)`, Adam.
//!
//! The last `holdout_fraction` of the episodes are held out; their loss is measured after every
//! epoch on a fixed set of queries with fixed noise and times, so epochs compare. Every random draw
//! of epoch `e` comes from a stream seeded by `(seed, e)`, so a run resumed from its checkpoint
//! (written atomically after every epoch: model, optimizer state, the epochs so far) ends exactly
//! where an uninterrupted one does.
//!
//! With `ema_decay` > 0 the saved model, and every held-out figure, uses an exponential moving
//! average of the weights ([`crate::average`]); the checkpoint keeps the raw weights beside it
//! (`online.bpk`) for a resume.

use super::config::WrenchRefConfig;
use super::data::{
    Standardisation, instructions, learner_failed, prefix_of, queries, standardisation,
    target_mask, target_of, wrench_of,
};
use super::net::{ACTION_DIM, PREFIX_DIM, RefNet, joint_dim, wrench_input_dim};
use super::{WrenchRef, WrenchRefError, file_err, load_config, standard_normal};
use crate::average::{ema_weight, polyak};
use crate::dataset::Dataset;
use crate::flow::{interpolate, target_velocity};
use crate::reference::Instruction;
use crate::start::Start;
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::fs;
use std::path::Path;
use std::time::Instant;

/// Held-out queries the per-epoch loss is measured on, at most.
const HELDOUT_QUERIES: usize = 2048;

/// One epoch's figures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochStats {
    /// Epoch (0-based).
    pub epoch: usize,
    /// Mean training loss.
    pub train_loss: f32,
    /// Mean training loss on the action entries.
    pub train_action_loss: f32,
    /// Mean training loss on the wrench entries (0 without future-wrench prediction).
    pub train_wrench_loss: f32,
    /// Held-out loss.
    pub heldout_loss: f32,
    /// Held-out loss on the action entries.
    pub heldout_action_loss: f32,
    /// Held-out loss on the wrench entries.
    pub heldout_wrench_loss: f32,
    /// The bypass gate `α` after the epoch (None without the bypass).
    pub alpha: Option<f32>,
    /// Wall time of the epoch, s.
    pub wall_s: f64,
}

/// What training did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainReport {
    /// Training episodes.
    pub train_episodes: usize,
    /// Held-out episodes (the last ones).
    pub heldout_episodes: Vec<usize>,
    /// Training queries per epoch.
    pub train_queries: usize,
    /// Parameters of the network.
    pub parameters: usize,
    /// Every epoch, including those of a run this one resumed.
    pub epochs: Vec<EpochStats>,
}

/// Progress within an epoch, for a progress bar.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    /// Epoch.
    pub epoch: usize,
    /// Batches done in it.
    pub batch: usize,
    /// Batches per epoch.
    pub batches: usize,
    /// Running mean loss of the epoch.
    pub loss: f32,
}

const CKPT: &str = "checkpoint";
const CKPT_TMP: &str = "checkpoint.tmp";
const CKPT_OLD: &str = "checkpoint.old";
const OPTIMIZER: &str = "optimizer.bpk";
/// The raw (not averaged) weights of a checkpoint whose model is the EMA.
const ONLINE: &str = "online.bpk";
const PROGRESS: &str = "progress.json";

/// A batch on the host.
struct HostBatch {
    prefix: Vec<f32>,
    wrench: Vec<f32>,
    x: Vec<f32>,
    u: Vec<f32>,
    s: Vec<f32>,
    /// `[B, H]`: 1 where a target step is trained ([`target_mask`]).
    mask: Vec<f32>,
}

fn host_batch(
    data: &Dataset,
    instr: &[Vec<Instruction>],
    idx: &[(usize, usize)],
    cfg: &WrenchRefConfig,
    stats: &Standardisation,
    rng: &mut ChaCha8Rng,
) -> HostBatch {
    let mut b = HostBatch {
        prefix: Vec::new(),
        wrench: Vec::new(),
        x: Vec::new(),
        u: Vec::new(),
        s: Vec::new(),
        mask: Vec::new(),
    };
    for &(e, t) in idx {
        let rows = &data.episodes[e];
        let mut p = prefix_of(rows, t, instr[e][t]).to_vec();
        stats.prefix.standardise(&mut p);
        let mut w = wrench_of(rows, t, cfg);
        stats.wrench.standardise(&mut w);
        let mut y = target_of(rows, t, cfg);
        stats.target.standardise(&mut y);
        let noise: Vec<f32> = (0..y.len()).map(|_| standard_normal(rng)).collect();
        let s: f32 = rng.random_range(0.0..1.0);
        b.x.extend(interpolate(&noise, &y, s));
        b.u.extend(target_velocity(&noise, &y));
        b.prefix.extend(p);
        b.wrench.extend(w);
        b.s.push(s);
        b.mask.extend(target_mask(rows, t, cfg));
    }
    b
}

/// The loss of one batch: (total, action part, wrench part), each the mean squared velocity
/// error over the entries of the unmasked target steps.
///
/// # Shapes
/// - the batch's `B` queries → three scalars `[1]`
fn loss(
    net: &RefNet,
    b: &HostBatch,
    cfg: &WrenchRefConfig,
    device: &Device,
) -> (Tensor<1>, Tensor<1>, Option<Tensor<1>>) {
    let n = b.s.len();
    let (h, y) = (cfg.horizon, joint_dim(&cfg.switches));
    let p = Tensor::from_data(TensorData::new(b.prefix.clone(), [n, PREFIX_DIM]), device);
    let w = Tensor::from_data(
        TensorData::new(b.wrench.clone(), [n, wrench_input_dim(cfg)]),
        device,
    );
    let x = Tensor::from_data(TensorData::new(b.x.clone(), [n, h, y]), device);
    let u = Tensor::<3>::from_data(TensorData::new(b.u.clone(), [n, h, y]), device);
    let mask = Tensor::<3>::from_data(TensorData::new(b.mask.clone(), [n, h, 1]), device);
    let kept = b.mask.iter().sum::<f32>().max(1.0);
    let cond = net.condition(p, w);
    let err = (net.velocity(&cond, x, &b.s) - u).square() * mask;
    let mean = |e: Tensor<3>, dims: usize| e.sum().div_scalar(kept * dims as f32);
    let la = mean(err.clone().narrow(2, 0, ACTION_DIM), ACTION_DIM);
    if y > ACTION_DIM {
        let lw = mean(err.narrow(2, ACTION_DIM, y - ACTION_DIM), y - ACTION_DIM);
        let total = la.clone() + lw.clone().mul_scalar(cfg.wrench_loss_weight);
        (total, la, Some(lw))
    } else {
        (la.clone(), la, None)
    }
}

/// The learning rate after `step` of `steps`: a cosine from `lr` down to
/// `lr · lr_final_fraction` (constant at a fraction of 1).
pub fn learning_rate(cfg: &WrenchRefConfig, step: usize, steps: usize) -> f64 {
    let f = cfg.lr_final_fraction;
    let progress = step as f64 / steps.max(1) as f64;
    cfg.lr * (f + (1.0 - f) * 0.5 * (1.0 + (std::f64::consts::PI * progress.min(1.0)).cos()))
}

/// The training queries of epoch `epoch`: every `query_stride`-th row of each episode, from a
/// random offset per episode and epoch with `stride_offset` (from 0 without).
fn epoch_queries(
    data: &Dataset,
    episodes: &[usize],
    cfg: &WrenchRefConfig,
    rng: &mut ChaCha8Rng,
) -> Vec<(usize, usize)> {
    let stride = cfg.query_stride.max(1);
    episodes
        .iter()
        .flat_map(|&e| {
            let offset = if cfg.stride_offset {
                rng.random_range(0..stride)
            } else {
                0
            };
            let n = data.episodes[e].len() / crate::dataset::ROW_WIDTH;
            (offset..n.saturating_sub(1))
                .step_by(stride)
                .map(move |t| (e, t))
        })
        .collect()
}

fn scalar(t: Tensor<1>) -> f32 {
    t.into_data()
        .try_to_vec::<f32>()
        .ok()
        .and_then(|v| v.first().copied())
        .unwrap_or(f32::NAN)
}

fn epoch_rng(seed: u64, epoch: usize) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ (epoch as u64 + 1))
}

/// Trains `cfg` on `data` in `run` (its `checkpoint/`), calling `on_progress` after every batch.
/// A resume may lengthen `epochs`; any other difference from the checkpoint's configuration is
/// refused, naming the field, as is data too small to hold out.
pub fn train(
    data: &Dataset,
    cfg: &WrenchRefConfig,
    run: &Path,
    start: Start,
    device: &Device,
    on_progress: &mut dyn FnMut(Progress),
) -> Result<(WrenchRef, TrainReport), WrenchRefError> {
    cfg.validate().map_err(WrenchRefError::Invalid)?;
    let n = data.episodes.len();
    let used: Vec<usize> = data
        .manifest
        .episodes
        .iter()
        .enumerate()
        .filter(|(i, e)| {
            cfg.demonstrations.admits(&e.outcome) || learner_failed(&data.episodes[*i])
        })
        .map(|(i, _)| i)
        .collect();
    let m = used.len();
    let held = ((m as f64 * cfg.holdout_fraction).ceil() as usize).min(m.saturating_sub(1));
    if m < 2 || held == 0 {
        return Err(WrenchRefError::Invalid(format!(
            "{m} of {n} episodes are {:?} demonstrations: need at least 2 to train and hold out (holdout_fraction {})",
            cfg.demonstrations, cfg.holdout_fraction
        )));
    }
    let train_eps = used[..m - held].to_vec();
    let held_eps = used[m - held..].to_vec();
    let train_q = queries(data, &train_eps, cfg.query_stride);
    let mut held_q = queries(data, &held_eps, 1);
    held_q.shuffle(&mut ChaCha8Rng::seed_from_u64(cfg.seed));
    held_q.truncate(HELDOUT_QUERIES);
    let ad = device.clone().autodiff();
    let (mut net, mut ema, mut opt, stats, mut epochs) = match start {
        Start::Fresh => {
            let net = RefNet::init(cfg, &ad);
            let ema = net.valid();
            (
                net,
                ema,
                AdamConfig::new().init(),
                standardisation(data, &train_q, cfg),
                Vec::new(),
            )
        }
        Start::Resume => resume(run, cfg, device)?,
    };
    let mut report = TrainReport {
        train_episodes: train_eps.len(),
        heldout_episodes: held_eps,
        train_queries: train_q.len(),
        parameters: net.num_params(),
        epochs: Vec::new(),
    };
    let instr: Vec<Vec<Instruction>> = (0..n).map(|e| instructions(data, e)).collect();
    let held_batch = host_batch(
        data,
        &instr,
        &held_q,
        cfg,
        &stats,
        &mut ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x4e1d),
    );
    let batches = train_q.len().div_ceil(cfg.batch_size);
    let steps = batches * cfg.epochs;
    for epoch in epochs.len()..cfg.epochs {
        let t0 = Instant::now();
        let mut rng = epoch_rng(cfg.seed, epoch);
        let mut order = epoch_queries(data, &train_eps, cfg, &mut rng);
        order.shuffle(&mut rng);
        let (mut sum, mut sum_a, mut sum_w) = (0.0f64, 0.0f64, 0.0f64);
        for (i, idx) in order.chunks(cfg.batch_size).enumerate() {
            let b = host_batch(data, &instr, idx, cfg, &stats, &mut rng);
            let (total, la, lw) = loss(&net, &b, cfg, &ad);
            sum_a += f64::from(scalar(la.clone().inner()));
            sum_w += lw.map_or(0.0, |l| f64::from(scalar(l.inner())));
            sum += f64::from(scalar(total.clone().inner()));
            let grads = GradientsParams::from_grads(total.backward(), &net);
            let step = epoch * batches + i;
            net = opt.step(learning_rate(cfg, step, steps), net, grads);
            ema = if cfg.ema_decay > 0.0 {
                polyak(ema, &net.valid(), ema_weight(cfg.ema_decay, step as u64))
            } else {
                net.valid()
            };
            on_progress(Progress {
                epoch,
                batch: i + 1,
                batches,
                loss: (sum / (i + 1) as f64) as f32,
            });
        }
        let (ht, ha, hw) = loss(&ema, &held_batch, cfg, device);
        let k = batches.max(1) as f64;
        epochs.push(EpochStats {
            epoch,
            train_loss: (sum / k) as f32,
            train_action_loss: (sum_a / k) as f32,
            train_wrench_loss: (sum_w / k) as f32,
            heldout_loss: scalar(ht),
            heldout_action_loss: scalar(ha),
            heldout_wrench_loss: hw.map_or(0.0, scalar),
            alpha: ema.alpha(),
            wall_s: t0.elapsed().as_secs_f64(),
        });
        save_checkpoint(run, cfg, &stats, (&net, &ema), &opt, &epochs)?;
    }
    report.epochs = epochs;
    let model = WrenchRef::new(cfg.clone(), stats, ema, device);
    Ok((model, report))
}

/// The raw weights (autodiff), the saved model's (EMA) weights, Adam, the standardisation and the
/// epochs so far.
type Resumed = (
    RefNet,
    RefNet,
    ModuleOptimizer,
    Standardisation,
    Vec<EpochStats>,
);

fn resume(run: &Path, cfg: &WrenchRefConfig, device: &Device) -> Result<Resumed, WrenchRefError> {
    let ad = &device.clone().autodiff();
    let dir = [CKPT, CKPT_OLD]
        .iter()
        .map(|d| run.join(d))
        .find(|d| d.join(PROGRESS).is_file())
        .ok_or_else(|| file_err(&run.join(CKPT), "no complete checkpoint to resume from"))?;
    let path = dir.join(super::CONFIG_FILE);
    super::check_config(&path, cfg, &load_config(&dir)?, &["epochs"])?;
    let saved = WrenchRef::load(&dir, None, device)?;
    // The raw weights on the autodiff device, so training goes on from them (the model's own are
    // the raw ones without an EMA).
    let raw = match dir.join(ONLINE) {
        p if p.is_file() => p,
        _ => dir.join(super::WEIGHTS_FILE),
    };
    let net = RefNet::init(cfg, ad)
        .try_load_file(&raw)
        .map_err(|e| file_err(&raw, e))?;
    let p = dir.join(OPTIMIZER);
    let opt = AdamConfig::new()
        .init()
        .load(&p)
        .map_err(|e| file_err(&p, e))?;
    let p = dir.join(PROGRESS);
    let text = fs::read_to_string(&p).map_err(|e| file_err(&p, e))?;
    let epochs: Vec<EpochStats> = serde_json::from_str(&text).map_err(|e| file_err(&p, e))?;
    Ok((net, saved.net, opt, saved.stats, epochs))
}

/// Writes the checkpoint whole into `checkpoint.tmp/`, then swaps it in by renames, so a crash at
/// any moment leaves a complete one under `checkpoint/` or `checkpoint.old/`.
fn save_checkpoint(
    run: &Path,
    cfg: &WrenchRefConfig,
    stats: &Standardisation,
    (net, ema): (&RefNet, &RefNet),
    opt: &ModuleOptimizer,
    epochs: &[EpochStats],
) -> Result<(), WrenchRefError> {
    let (dir, tmp, old) = (run.join(CKPT), run.join(CKPT_TMP), run.join(CKPT_OLD));
    if tmp.exists() {
        fs::remove_dir_all(&tmp).map_err(|e| file_err(&tmp, e))?;
    }
    let model = WrenchRef::new(cfg.clone(), stats.clone(), ema.clone(), &Device::flex());
    model.save(&tmp)?;
    if cfg.ema_decay > 0.0 {
        net.valid()
            .save_file(tmp.join(ONLINE))
            .map_err(|e| file_err(&tmp.join(ONLINE), e))?;
    }
    opt.save(tmp.join(OPTIMIZER))
        .map_err(|e| file_err(&tmp.join(OPTIMIZER), e))?;
    let progress = serde_json::to_string(epochs).map_err(|e| file_err(&tmp.join(PROGRESS), e))?;
    fs::write(tmp.join(PROGRESS), progress).map_err(|e| file_err(&tmp.join(PROGRESS), e))?;
    if old.exists() {
        fs::remove_dir_all(&old).map_err(|e| file_err(&old, e))?;
    }
    if dir.exists() {
        fs::rename(&dir, &old).map_err(|e| file_err(&dir, e))?;
    }
    fs::rename(&tmp, &dir).map_err(|e| file_err(&tmp, e))?;
    if old.exists() {
        fs::remove_dir_all(&old).map_err(|e| file_err(&old, e))?;
    }
    Ok(())
}

/// The configuration of the checkpoint in `run` (to resume with the saved settings).
pub fn checkpoint_config(run: &Path) -> Result<WrenchRefConfig, WrenchRefError> {
    load_config(&run.join(CKPT))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::super::config::{Demonstrations, RefVariant};
    use super::*;
    use crate::dataset::{DatasetWriter, ROW_WIDTH, column};

    /// Episodes whose action is a smooth function of the first joint, and whose wrench follows it.
    fn toy(dir: &Path, episodes: usize) -> Dataset {
        toy_with_outcomes(dir, &vec!["success"; episodes])
    }

    /// [`toy`] episodes with these outcomes.
    fn toy_with_outcomes(dir: &Path, outcomes: &[&str]) -> Dataset {
        let episodes = outcomes.len();
        let _ = fs::remove_dir_all(dir);
        let mut w = DatasetWriter::create(dir, episodes).unwrap();
        let (q, label, wrench) = (
            column("q_rad").unwrap().start,
            column("label").unwrap().start,
            column("wrench").unwrap().start,
        );
        for (e, outcome) in outcomes.iter().enumerate() {
            let rows: Vec<Vec<f32>> = (0..30)
                .map(|t| {
                    let mut r = vec![0.0; ROW_WIDTH];
                    let x = (t as f32 + e as f32) * 0.1;
                    r[q] = x;
                    r[label] = 0.01 * x.sin();
                    r[label + 6] = 0.03;
                    r[wrench + 2] = x.cos();
                    r
                })
                .collect();
            w.push_episode(e as u64, outcome, &rows).unwrap();
        }
        Dataset::open(dir).unwrap()
    }

    fn tiny(epochs: usize) -> WrenchRefConfig {
        WrenchRefConfig {
            horizon: 4,
            executed_steps: 2,
            history_len: 2,
            d_model: 16,
            d_action: 16,
            experts: 2,
            expert_blocks: 1,
            batch_size: 16,
            epochs,
            lr: 3e-3,
            holdout_fraction: 0.25,
            query_stride: 1,
            ..WrenchRefConfig::for_variant(RefVariant::Full)
        }
    }

    fn scratch(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("torl-wref-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        fs::create_dir_all(&d).unwrap();
        d
    }

    /// A fresh training run of `cfg` on `data` in `run`, on the CPU.
    fn fresh(
        data: &Dataset,
        cfg: &WrenchRefConfig,
        run: &Path,
    ) -> Result<(WrenchRef, TrainReport), WrenchRefError> {
        train(data, cfg, run, Start::Fresh, &Device::flex(), &mut |_| {})
    }

    #[test]
    fn training_lowers_the_heldout_flow_loss_and_the_gate_moves_off_zero() {
        let root = scratch("learn");
        let data = toy(&root.join("data"), 8);
        let (_, r) = fresh(&data, &tiny(12), &root.join("run")).unwrap();
        let (first, last) = (&r.epochs[0], &r.epochs[11]);
        assert!(
            last.heldout_loss < 0.7 * first.heldout_loss,
            "{} → {}",
            first.heldout_loss,
            last.heldout_loss
        );
        assert!(last.alpha.unwrap() != 0.0, "the bypass gate learns");
        assert_eq!(r.heldout_episodes, vec![6, 7]);
    }

    #[test]
    fn failed_demonstrations_are_left_out_unless_asked_for() {
        let root = scratch("filter");
        let outcomes = ["success", "egg_slip", "success", "success", "latch_missed"];
        let data = toy_with_outcomes(&root.join("data"), &outcomes);
        let run = |demonstrations, name: &str| {
            let cfg = WrenchRefConfig {
                demonstrations,
                ..tiny(1)
            };
            let (_, r) = fresh(&data, &cfg, &root.join(name)).unwrap();
            (r.train_episodes, r.heldout_episodes)
        };
        assert_eq!(run(Demonstrations::Successful, "ok"), (2, vec![3]));
        assert_eq!(run(Demonstrations::All, "all"), (3, vec![3, 4]));
        let few = toy_with_outcomes(&root.join("few"), &["success", "egg_slip"]);
        let err = fresh(&few, &tiny(1), &root.join("f"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("1 of 2 episodes"), "{err}");
    }

    #[test]
    fn the_saved_model_is_the_weight_average_and_the_raw_weights_stay_beside_it() {
        let root = scratch("ema");
        let data = toy(&root.join("data"), 6);
        let file = |run: &str, f: &str| root.join(run).join(CKPT).join(f);
        let cfg = |ema_decay| WrenchRefConfig {
            ema_decay,
            ..tiny(2)
        };
        fresh(&data, &cfg(0.9), &root.join("ema")).unwrap();
        let (avg, raw) = (
            fs::read(file("ema", super::super::WEIGHTS_FILE)).unwrap(),
            fs::read(file("ema", ONLINE)).unwrap(),
        );
        assert_eq!(avg.len(), raw.len());
        assert_ne!(avg, raw, "the saved model is not the raw weights");
        fresh(&data, &cfg(0.0), &root.join("raw")).unwrap();
        assert!(!file("raw", ONLINE).exists(), "no average, nothing beside");
    }

    #[test]
    fn a_resumed_run_ends_where_an_uninterrupted_one_does_and_loads_back_identically() {
        let root = scratch("resume");
        let data = toy(&root.join("data"), 6);
        // A constant rate: lengthening a cosine schedule on resume changes the rate of the
        // epochs already run, so only a constant one can end where the longer run does.
        let tiny = |epochs| WrenchRefConfig {
            lr_final_fraction: 1.0,
            ..tiny(epochs)
        };
        let device = Device::flex();
        let (mut whole, rw) = train(
            &data,
            &tiny(3),
            &root.join("whole"),
            Start::Fresh,
            &device,
            &mut |_| {},
        )
        .unwrap();
        let part = root.join("part");
        train(&data, &tiny(1), &part, Start::Fresh, &device, &mut |_| {}).unwrap();
        assert_eq!(checkpoint_config(&part).unwrap().epochs, 1);
        // Another architecture is refused, naming the field; a longer schedule goes on.
        let other = WrenchRefConfig {
            d_model: 8,
            ..tiny(3)
        };
        let err = train(&data, &other, &part, Start::Resume, &device, &mut |_| {})
            .unwrap_err()
            .to_string();
        assert!(err.contains("d_model"), "{err}");
        let (mut resumed, rr) =
            train(&data, &tiny(3), &part, Start::Resume, &device, &mut |_| {}).unwrap();
        assert_eq!(rw.epochs.len(), rr.epochs.len());
        for (a, b) in rw.epochs.iter().zip(&rr.epochs) {
            assert_eq!(a.train_loss, b.train_loss, "epoch {}", a.epoch);
            assert_eq!(a.heldout_loss, b.heldout_loss);
        }
        let (prefix, now, hist) = ([0.1f32; PREFIX_DIM], [0.5f64; 12], vec![[0.4f64; 12]; 2]);
        let a = whole.predict(&prefix, &now, &hist).unwrap();
        assert_eq!(a, resumed.predict(&prefix, &now, &hist).unwrap());
        // Save and load: the same first prediction.
        let saved = root.join("model");
        let fresh_copy = |m: &WrenchRef| {
            WrenchRef::new(m.config.clone(), m.stats.clone(), m.net.clone(), &device)
        };
        let mut before = fresh_copy(&whole);
        before.save(&saved).unwrap();
        let mut after = WrenchRef::load(&saved, None, &device).unwrap();
        assert_eq!(
            before.predict(&prefix, &now, &hist).unwrap(),
            after.predict(&prefix, &now, &hist).unwrap()
        );
        // A truncated weights file is named.
        let w = saved.join(super::super::WEIGHTS_FILE);
        let bytes = fs::read(&w).unwrap();
        fs::write(&w, &bytes[..bytes.len() / 2]).unwrap();
        let e = WrenchRef::load(&saved, None, &device)
            .unwrap_err()
            .to_string();
        assert!(e.contains("reference.bpk"), "{e}");
    }
}
