//! The refiner: batched targets and actor loss against the scalar formulas, determinism,
//! save/load, a learning sanity check, the `no-ic` variant, and the bench.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::float_cmp,
    missing_docs
)]

use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use torl_rl::config::TargetConfig;
use torl_rl::learner_bench::{bench_learner, random_batch};
use torl_rl::refiner::{
    IcMode, Refiner, RefinerConfig, RefinerError, actor_objective, bc_losses, clip_bootstraps,
    ic_hinges, ic_targets, task_targets,
};
use torl_rl::targets;

fn small(ic: IcMode) -> RefinerConfig {
    RefinerConfig {
        context_dim: 6,
        action_dim: 4,
        hidden: 16,
        actor_layers: 2,
        critic_layers: 2,
        ic,
        seed: 7,
        ..RefinerConfig::default()
    }
}

fn col(v: &[f32], dev: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(v.to_vec(), [v.len(), 1]), dev)
}

fn read(t: Tensor<2>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + b.abs())
}

/// The batched tensor formulas equal `targets.rs` on random inputs (0/1 flags mixed).
#[test]
fn batched_targets_and_actor_terms_match_the_scalar_formulas() {
    let dev = Device::flex();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let cfg = TargetConfig {
        lambda_bc: 0.7,
        lambda_task: 1.3,
        lambda_ic: 2.1,
        intervention_cost: 0.8,
        bc_weights: [1.0, 2.0, 0.5, 1.0, 3.0, 1.0, 0.25],
        ..TargetConfig::default()
    };
    let (b, a) = (33, 70);
    let mut u = |lo: f32, hi: f32, n: usize| -> Vec<f32> {
        (0..n).map(|_| rng.random_range(lo..hi)).collect()
    };
    let ret = u(-1.0, 2.0, b);
    let qn = u(-3.0, 3.0, b);
    let term: Vec<f32> = u(0.0, 1.0, b).iter().map(|x| f32::from(*x < 0.3)).collect();
    let bound: Vec<f32> = u(0.0, 1.0, b).iter().map(|x| f32::from(*x < 0.4)).collect();
    let a_phi = u(-1.0, 1.0, b * a);
    let a_bc = u(-1.0, 1.0, b * a);
    let q_task = u(-2.0, 2.0, b);
    let q_ref = u(-2.0, 2.0, b);
    let q_phi = u(-2.0, 2.0, b);
    // Spans of 1 to 40 control steps: the bootstrap discount differs per row.
    let spans: Vec<usize> = u(1.0, 41.0, b).iter().map(|x| *x as usize).collect();
    let disc: Vec<f32> = spans
        .iter()
        .map(|n| targets::span_discount(cfg.gamma, *n) as f32)
        .collect();

    let range = [-1.0, 1.5];
    let clipped = read(clip_bootstraps(col(&qn, &dev), range));
    let yt = read(task_targets(
        col(&ret, &dev),
        col(&term, &dev),
        col(&qn, &dev),
        col(&disc, &dev),
    ));
    let yi = read(ic_targets(
        col(&ret, &dev),
        col(&bound, &dev),
        col(&term, &dev),
        col(&qn, &dev),
        cfg.intervention_cost,
        col(&disc, &dev),
    ));
    let mat = |v: &[f32]| Tensor::<2>::from_data(TensorData::new(v.to_vec(), [b, a]), &dev);
    let bc = bc_losses(mat(&a_phi), mat(&a_bc), &cfg.bc_weights);
    let hinge = ic_hinges(col(&q_ref, &dev), col(&q_phi, &dev));
    let loss = actor_objective(bc.clone(), col(&q_task, &dev), Some(hinge.clone()), &cfg)
        .into_scalar::<f32>();
    let loss_no_ic =
        actor_objective(bc.clone(), col(&q_task, &dev), None, &cfg).into_scalar::<f32>();
    let bc = read(bc);
    let hinge = read(hinge);

    let mut terms = Vec::new();
    assert!(
        qn.iter().any(|q| f64::from(*q) < range[0]) && qn.iter().any(|q| f64::from(*q) > range[1]),
        "the inputs reach past both ends of the range"
    );
    for i in 0..b {
        let want_c = targets::clip_bootstrap(f64::from(qn[i]), range);
        assert_eq!(f64::from(clipped[i]), want_c, "{i}");
        let (d, m) = (term[i] == 1.0, bound[i] == 1.0);
        let gk = f64::from(disc[i]);
        let want_t = targets::task_target(f64::from(ret[i]), d, gk, f64::from(qn[i]));
        let want_i = targets::ic_target(
            f64::from(ret[i]),
            m,
            cfg.intervention_cost,
            d,
            gk,
            f64::from(qn[i]),
        );
        assert!(
            close(f64::from(yt[i]), want_t, 1e-5),
            "{i}: {} vs {want_t}",
            yt[i]
        );
        assert!(
            close(f64::from(yi[i]), want_i, 1e-5),
            "{i}: {} vs {want_i}",
            yi[i]
        );
        let steps = |v: &[f32]| -> Vec<[f64; 7]> {
            v[i * a..(i + 1) * a]
                .chunks(7)
                .map(|s| std::array::from_fn(|k| f64::from(s[k])))
                .collect()
        };
        let (phi, tgt) = (steps(&a_phi), steps(&a_bc));
        let tgt_refs: Vec<&[f64; 7]> = tgt.iter().collect();
        let want_bc = targets::bc_loss(&phi, &tgt_refs, &cfg.bc_weights);
        assert!(
            close(f64::from(bc[i]), want_bc, 1e-5),
            "{i}: {} vs {want_bc}",
            bc[i]
        );
        let want_h = targets::ic_hinge(f64::from(q_ref[i]), f64::from(q_phi[i]));
        assert!(close(f64::from(hinge[i]), want_h, 1e-5));
        terms.push(targets::ActorTerms {
            bc_loss: want_bc,
            q_task_actor_min: f64::from(q_task[i]),
            ic_hinge: want_h,
        });
    }
    let want = targets::actor_loss(&terms, &cfg);
    assert!(close(f64::from(loss), want, 1e-5), "{loss} vs {want}");
    let no_ic = TargetConfig {
        lambda_ic: 0.0,
        ..cfg.clone()
    };
    let want = targets::actor_loss(&terms, &no_ic);
    assert!(
        close(f64::from(loss_no_ic), want, 1e-5),
        "{loss_no_ic} vs {want}"
    );
}

/// End to end: with the critics frozen (critic_lr = 0, so the critics the second update's actor
/// loss is evaluated at are the ones read before it), the actor loss that update reports is
/// eq. (4) computed with the scalar formulas from `act`, `q_task` and `q_ic`.
#[test]
fn update_reports_the_scalar_actor_loss() {
    let dev = Device::flex();
    let cfg = RefinerConfig {
        critic_lr: 0.0,
        actor_lr: 1e-2,
        ..small(IcMode::On)
    };
    let mut r = cfg.init(&dev);
    let batch = random_batch(&cfg, 16, 3);
    let s1 = r.update(&batch).unwrap();
    assert_eq!(s1.learner_step, 1);
    assert!(s1.actor_loss.is_none());
    assert!(s1.critic_loss_ic.is_some());
    let a_phi = r.act(&batch.context).unwrap();
    let q_task = r.q_task(&batch.context, &a_phi).unwrap();
    let q_ref = r.q_ic(&batch.context, &batch.a_ref).unwrap();
    let q_phi = r.q_ic(&batch.context, &a_phi).unwrap();
    let a = cfg.action_dim;
    let terms: Vec<targets::ActorTerms> = (0..16)
        .map(|i| {
            let bc: f64 = (0..a)
                .map(|k| f64::from(a_phi[i * a + k] - batch.a_bc[i * a + k]).powi(2))
                .sum();
            targets::ActorTerms {
                bc_loss: bc,
                q_task_actor_min: f64::from(q_task[i]),
                ic_hinge: targets::ic_hinge(f64::from(q_ref[i]), f64::from(q_phi[i])),
            }
        })
        .collect();
    let want = targets::actor_loss(&terms, &cfg.targets);
    let s2 = r.update(&batch).unwrap();
    let got = f64::from(s2.actor_loss.expect("actor runs on step 2"));
    assert!(close(got, want, 1e-5), "{got} vs {want}");
    assert!(r.update(&batch).unwrap().actor_loss.is_none());
    assert!(r.update(&batch).unwrap().actor_loss.is_some());
    assert_eq!(r.learner_step(), 4);
}

/// The saved file `name` of `r`, as bytes.
fn saved(r: &Refiner, name: &str, tag: &str) -> Vec<u8> {
    let dir = std::env::temp_dir().join(format!("torl-refiner-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    r.save(&dir).unwrap();
    let bytes = std::fs::read(dir.join(name)).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    bytes
}

/// With a nonzero critic learning rate, learner step 2 of a refiner whose actor steps every 2nd
/// step (critic step, then actor step) leaves the critics, their targets and the critics' Adam
/// state bit-identical to those of a twin that never takes an actor step (critic step only),
/// while the actor moves: the actor step trains the actor alone.
#[test]
fn the_actor_step_leaves_the_critics_bit_identical() {
    let dev = Device::flex();
    let cfg = RefinerConfig {
        critic_lr: 1e-2,
        actor_lr: 1e-2,
        actor_every: 2,
        ..small(IcMode::On)
    };
    let critic_only = RefinerConfig {
        actor_every: 1_000,
        ..cfg.clone()
    };
    let (mut r, mut twin) = (cfg.init(&dev), critic_only.init(&dev));
    let batch = random_batch(&cfg, 16, 3);
    let critics0 = saved(&r, "critics.bpk", "c0");
    for _ in 0..2 {
        r.update(&batch).unwrap();
        twin.update(&batch).unwrap();
    }
    assert_ne!(
        saved(&r, "critics.bpk", "r"),
        critics0,
        "the critic steps moved the critics"
    );
    for file in ["critics.bpk", "critics_target.bpk", "critics_adam.bpk"] {
        assert!(
            saved(&r, file, "r") == saved(&twin, file, "twin"),
            "{file} differs after the actor step"
        );
    }
    assert_ne!(
        saved(&r, "actor.bpk", "r"),
        saved(&twin, "actor.bpk", "twin"),
        "the actor step moved the actor"
    );
}

/// A bootstrapped value is clipped to the range its critic can take: with a one-point return
/// range every target critic's value becomes that point, whatever the critics say, so the task
/// target is `R + (1 − d) γ^K · 0.25` exactly.
#[test]
fn update_bootstraps_from_the_clipped_target_value() {
    let dev = Device::flex();
    let cfg = RefinerConfig {
        targets: TargetConfig {
            return_range: [0.25, 0.25],
            ..TargetConfig::default()
        },
        ..small(IcMode::On)
    };
    let mut r = cfg.init(&dev);
    let batch = random_batch(&cfg, 32, 9);
    assert!(batch.terminated.contains(&0.0), "some rows bootstrap");
    let gk = cfg.targets.chunk_discount();
    let want = (0..32)
        .map(|i| {
            targets::task_target(
                f64::from(batch.ret[i]),
                batch.terminated[i] == 1.0,
                gk,
                0.25,
            )
        })
        .sum::<f64>()
        / 32.0;
    let got = f64::from(r.update(&batch).unwrap().y_task_mean);
    assert!(close(got, want, 1e-5), "{got} vs {want}");
}

#[test]
fn same_seed_gives_identical_weights_and_updates() {
    let dev = Device::flex();
    let cfg = small(IcMode::On);
    let batch = random_batch(&cfg, 8, 11);
    let run = |cfg: &RefinerConfig| {
        let mut r = cfg.init(&dev);
        let a0 = r.act(&batch.context).unwrap();
        let stats: Vec<_> = (0..5).map(|_| r.update(&batch).unwrap()).collect();
        (
            a0,
            stats,
            r.act(&batch.context).unwrap(),
            r.q_ic(&batch.context, &batch.a_ref).unwrap(),
        )
    };
    let (a, b) = (run(&cfg), run(&cfg));
    assert_eq!(a, b);
    let other = run(&RefinerConfig {
        seed: 8,
        ..cfg.clone()
    });
    assert_ne!(a.0, other.0);
}

#[test]
fn save_load_round_trip_restores_outputs_and_optimizer_state() {
    let dev = Device::flex();
    let cfg = small(IcMode::On);
    let batch = random_batch(&cfg, 8, 5);
    let mut r = cfg.init(&dev);
    for _ in 0..3 {
        r.update(&batch).unwrap();
    }
    let dir = std::env::temp_dir().join(format!("torl-refiner-rt-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    r.save(&dir).unwrap();
    assert!(
        std::fs::read_dir(&dir).unwrap().all(|e| !e
            .unwrap()
            .file_name()
            .to_string_lossy()
            .ends_with(".tmp")),
        "no temporary files left"
    );
    let mut l = Refiner::load(&dir, &cfg, &dev).unwrap();
    assert_eq!(l.learner_step(), 3);
    let a = r.act(&batch.context).unwrap();
    assert_eq!(l.act(&batch.context).unwrap(), a);
    assert_eq!(
        l.q_task(&batch.context, &a).unwrap(),
        r.q_task(&batch.context, &a).unwrap()
    );
    assert_eq!(
        l.q_ic(&batch.context, &a).unwrap(),
        r.q_ic(&batch.context, &a).unwrap()
    );
    // Step 4 runs the actor too: the Adam moments and step counts of both optimizers matter.
    let (sr, sl) = (r.update(&batch).unwrap(), l.update(&batch).unwrap());
    assert_eq!(sr, sl);
    let (sr, sl) = (r.update(&batch).unwrap(), l.update(&batch).unwrap());
    assert_eq!(sr, sl);
    assert_eq!(
        l.act(&batch.context).unwrap(),
        r.act(&batch.context).unwrap()
    );
    // A different seed is accepted (weights come from the files).
    assert!(
        Refiner::load(
            &dir,
            &RefinerConfig {
                seed: 99,
                ..cfg.clone()
            },
            &dev
        )
        .is_ok()
    );
    // A differing config field is named.
    let other = RefinerConfig {
        targets: TargetConfig {
            gamma: 0.9,
            ..cfg.targets.clone()
        },
        ..cfg.clone()
    };
    match Refiner::load(&dir, &other, &dev) {
        Err(RefinerError::ConfigMismatch { field, .. }) => assert_eq!(field, "targets.gamma"),
        other => panic!("expected a mismatch, got {other:?}"),
    }
    let other = RefinerConfig {
        ic: IcMode::Off,
        ..cfg.clone()
    };
    let e = Refiner::load(&dir, &other, &dev).unwrap_err().to_string();
    assert!(e.contains("`ic`"), "{e}");
    // A truncated weights file and a missing optimizer file are named.
    let critics = dir.join("critics.bpk");
    let bytes = std::fs::read(&critics).unwrap();
    std::fs::write(&critics, &bytes[..bytes.len() / 2]).unwrap();
    let e = Refiner::load(&dir, &cfg, &dev).unwrap_err().to_string();
    assert!(e.contains("critics.bpk"), "{e}");
    std::fs::write(&critics, &bytes).unwrap();
    std::fs::remove_file(dir.join("actor_adam.bpk")).unwrap();
    let e = Refiner::load(&dir, &cfg, &dev).unwrap_err().to_string();
    assert!(e.contains("actor_adam.bpk"), "{e}");
    std::fs::remove_file(dir.join("refiner_config.json")).unwrap();
    let e = Refiner::load(&dir, &cfg, &dev).unwrap_err().to_string();
    assert!(e.contains("refiner_config.json"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Tiny problem, terminal transitions (fixed targets y = R, a smooth function of the inputs): the
/// critic loss falls by a large factor in a few hundred updates.
#[test]
fn critic_loss_falls_toward_fixed_targets() {
    let dev = Device::flex();
    let cfg = RefinerConfig {
        context_dim: 4,
        action_dim: 2,
        hidden: 32,
        actor_layers: 2,
        critic_layers: 2,
        critic_lr: 3e-3,
        ..small(IcMode::On)
    };
    let mut batch = random_batch(&cfg, 64, 2);
    batch.terminated.iter_mut().for_each(|d| *d = 1.0);
    batch.boundary.iter_mut().for_each(|m| *m = 0.0);
    for i in 0..64 {
        let c = &batch.context[i * 4..i * 4 + 4];
        let a = &batch.a_data[i * 2..i * 2 + 2];
        batch.ret[i] = 0.5 * c[0] - 0.3 * c[1] * c[2] + 0.8 * a[0] - 0.2 * a[1];
    }
    let mut r = cfg.init(&dev);
    let first = r.update(&batch).unwrap();
    let mut last = first;
    for _ in 0..400 {
        last = r.update(&batch).unwrap();
    }
    let (l0, l1) = (first.critic_loss_task, last.critic_loss_task);
    assert!(l1 < l0 / 20.0, "task critic loss {l0} → {l1}");
    let (i0, i1) = (first.critic_loss_ic.unwrap(), last.critic_loss_ic.unwrap());
    assert!(i1 < i0 / 20.0, "IC critic loss {i0} → {i1}");
}

#[test]
fn no_ic_variant_has_no_ic_critics() {
    let dev = Device::flex();
    let cfg = small(IcMode::Off);
    assert_eq!(cfg.critics(), 2);
    let mut r = cfg.init(&dev);
    let batch = random_batch(&cfg, 8, 1);
    let s = r.update(&batch).unwrap();
    assert!(s.critic_loss_ic.is_none() && s.q_ic_mean.is_none());
    assert!(r.update(&batch).unwrap().actor_loss.is_some());
    assert!(r.q_ic(&batch.context, &batch.a_ref).is_err());
    let json = serde_json::to_string(&cfg).unwrap();
    assert!(json.contains("\"no-ic\""), "{json}");
}

#[test]
fn bad_batch_is_an_error() {
    let dev = Device::flex();
    let cfg = small(IcMode::On);
    let mut r = cfg.init(&dev);
    let mut batch = random_batch(&cfg, 8, 1);
    batch.a_ref.pop();
    let e = r.update(&batch).unwrap_err().to_string();
    assert!(e.contains("a_ref"), "{e}");
    assert_eq!(r.learner_step(), 0);
}

#[test]
fn default_config_matches_the_paper_sizes() {
    let c = RefinerConfig::default();
    assert_eq!(c.context_dim, 7 + 12 + 10 * 12 + 10 * 12 + 10 * 7);
    assert_eq!(c.action_dim, c.targets.chunk_len * 7);
    assert_eq!(
        (c.hidden, c.actor_layers, c.critic_layers, c.actor_every),
        (256, 4, 4, 2)
    );
    assert_eq!(c.critics(), 4);
    let back: RefinerConfig = serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
    assert_eq!(back, c);
}

#[test]
fn bench_learner_returns_sane_fields() {
    let b = bench_learner(&small(IcMode::On), 8, 4, 1, 3).unwrap();
    assert!(b.updates_per_s.is_finite() && b.updates_per_s > 0.0);
    assert_eq!(
        (b.context_dim, b.action_dim, b.hidden, b.batch, b.critics),
        (6, 4, 16, 8, 4)
    );
    assert_eq!(
        (b.actor_layers, b.critic_layers, b.updates, b.warmup),
        (2, 2, 4, 1)
    );
    assert_eq!(b.backend, "burn-flex");
    assert!(b.last_critic_loss_task.is_finite());
    assert!(serde_json::to_string(&b).unwrap().contains("updates_per_s"));
    let b = bench_learner(&small(IcMode::Off), 8, 2, 0, 3).unwrap();
    assert_eq!(b.critics, 2);
}

/// The actor's gradient flows through the (frozen) critics: with only the task term (λ_bc =
/// λ_ic = 0) and the critics held fixed, actor steps raise min Q_task(c, π(c)).
#[test]
fn actor_climbs_the_frozen_task_critic() {
    let dev = Device::flex();
    let cfg = RefinerConfig {
        critic_lr: 0.0,
        actor_lr: 1e-2,
        targets: TargetConfig {
            lambda_bc: 0.0,
            lambda_ic: 0.0,
            ..TargetConfig::default()
        },
        ..small(IcMode::On)
    };
    let mut r = cfg.init(&dev);
    let batch = random_batch(&cfg, 32, 4);
    let mean_q = |r: &Refiner| {
        let a = r.act(&batch.context).unwrap();
        let q = r.q_task(&batch.context, &a).unwrap();
        q.iter().sum::<f32>() / q.len() as f32
    };
    let before = mean_q(&r);
    for _ in 0..40 {
        r.update(&batch).unwrap();
    }
    let after = mean_q(&r);
    assert!(after > before + 1e-3, "mean Q_task {before} → {after}");
}

/// Two refiners in the same state save the same bytes, file for file, Adam state included (burn
/// orders the optimizer's tensors by a hash map seeded per instance; the save puts them in name
/// order), so checkpoints of two runs can be compared byte for byte.
#[test]
fn refiners_in_the_same_state_save_the_same_bytes() {
    let dev = Device::flex();
    let cfg = small(IcMode::On);
    let batch = random_batch(&cfg, 8, 5);
    let save = |tag: &str| {
        let mut r = cfg.init(&dev);
        for _ in 0..3 {
            r.update(&batch).unwrap();
        }
        let dir = std::env::temp_dir().join(format!("torl-refiner-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        r.save(&dir).unwrap();
        let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| {
                let p = e.unwrap().path();
                let name = p.file_name().unwrap().to_string_lossy().into_owned();
                (name, std::fs::read(&p).unwrap())
            })
            .collect();
        files.sort();
        let _ = std::fs::remove_dir_all(&dir);
        files
    };
    let (a, b) = (save("same-a"), save("same-b"));
    assert_eq!(
        a.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>(),
        [
            "actor.bpk",
            "actor_adam.bpk",
            "actor_target.bpk",
            "critics.bpk",
            "critics_adam.bpk",
            "critics_target.bpk",
            "learner_state.json",
            "refiner_config.json"
        ]
    );
    for ((name, x), (_, y)) in a.iter().zip(&b) {
        assert!(x == y, "{name} differs");
    }
}
