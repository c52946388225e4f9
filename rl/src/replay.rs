//! Replay at the executed-chunk level (paper Appendix A.3, "Replay buffer and control-source
//! labels"). Each entry is one K-step chunk with everything the learner and the diagnostics need.
//! Sampling is seeded; on disk the buffer is an append-only log ([`crate::replay_log`]).
//!
//! The boundary mask needs the *next* chunk's human fraction, which is not known when a chunk is
//! stored. The replay therefore derives it at sample time from the entry that follows in the same
//! episode. The last chunk of an episode has no successor and is never a boundary.

use crate::config::TargetConfig;
use crate::context::ActionScale;
use crate::refiner::Batch;
use crate::targets::{bc_targets, boundary_mask, chunk_return, human_fraction, span_discount};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use thiserror::Error;
use torl_hw::types::{ACTION_DIM, ControlSource, WRENCH_DIM};

/// One executed chunk.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChunkTransition {
    /// Episode index.
    pub episode: u64,
    /// Chunk index within the episode.
    pub chunk: u64,
    /// The refinement context `c_t` at the query.
    pub context: Vec<f32>,
    /// The reference chunk `A_ref` (physical units).
    pub reference: Vec<[f64; ACTION_DIM]>,
    /// The chunk actually executed `A_data` (policy or human steps).
    pub executed: Vec<[f64; ACTION_DIM]>,
    /// Proprioception at the query: joints (rad), gripper (m).
    pub proprio: Vec<f64>,
    /// Measured wrench at the query.
    pub wrench: [f64; WRENCH_DIM],
    /// Measured wrench history before the query, oldest first.
    pub wrench_history: Vec<[f64; WRENCH_DIM]>,
    /// The reference's predicted wrench over the chunk `Ŵ_ref`.
    pub predicted_wrench: Vec<[f64; WRENCH_DIM]>,
    /// The reward of every control step of the chunk's span (`crate::targets` module docs):
    /// from this query to the successor's, or to the episode's last step. `K` long when the
    /// successor follows directly; its length is the span the bootstrap is discounted by.
    pub rewards: Vec<f64>,
    /// The episode reached an absorbing state inside this chunk (success or failure).
    pub terminated: bool,
    /// The episode was cut off by the time limit inside this chunk (still bootstraps).
    pub truncated: bool,
    /// The context at the next query `c_{t+K}`.
    pub next_context: Vec<f32>,
    /// Who chose each executed step.
    pub sources: Vec<ControlSource>,
}

impl ChunkTransition {
    /// The human fraction `h_t` of this chunk.
    pub fn human_fraction(&self) -> f64 {
        human_fraction(&self.sources)
    }

    /// The control steps from this chunk's query to its successor's (or to the episode's end).
    pub fn span_steps(&self) -> usize {
        self.rewards.len()
    }
}

/// A transition as the learner consumes it: its stored data plus the derived scalars.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sampled<'a> {
    /// The stored chunk.
    pub transition: &'a ChunkTransition,
    /// Its discounted chunk return `R_t` over its span.
    pub chunk_return: f64,
    /// The bootstrap discount γ^n over its span of n steps.
    pub discount: f64,
    /// Its boundary mask `m_t`.
    pub boundary: bool,
}

/// Errors reading or writing a replay file.
#[derive(Debug, Error)]
pub enum ReplayError {
    /// The file could not be written.
    #[error("cannot write replay {}: {cause}", .path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        cause: std::io::Error,
    },
    /// The file could not be read.
    #[error("cannot read replay {}: {cause}", .path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        cause: std::io::Error,
    },
    /// The file is not a replay (truncated or corrupt).
    #[error("replay {} is truncated or corrupt: {detail}", .path.display())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What the parser said.
        detail: String,
    },
    /// A stored chunk does not match the replay's layout.
    #[error("chunk {index}: {detail}")]
    Shape {
        /// Index of the chunk.
        index: usize,
        /// What does not fit.
        detail: String,
    },
}

/// The chunk-level replay buffer (unbounded: a paper-budget run stores about 5 k chunks).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Replay {
    chunks: Vec<ChunkTransition>,
}

impl Replay {
    /// An empty buffer.
    pub fn new() -> Self {
        Replay::default()
    }

    /// Number of stored chunks.
    pub fn len(&self) -> usize {
        self.chunks.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.chunks.is_empty()
    }

    /// All stored chunks, in the order they were added.
    pub fn chunks(&self) -> &[ChunkTransition] {
        &self.chunks
    }

    /// Adds one chunk; its context sizes must match the first chunk's.
    pub fn push(&mut self, t: ChunkTransition) -> Result<(), ReplayError> {
        let index = self.chunks.len();
        if let Some(first) = self.chunks.first()
            && (first.context.len() != t.context.len()
                || first.next_context.len() != t.next_context.len())
        {
            return Err(ReplayError::Shape {
                index,
                detail: format!(
                    "context has {} values, the replay's have {}",
                    t.context.len(),
                    first.context.len()
                ),
            });
        }
        if t.sources.len() != t.executed.len() || t.rewards.is_empty() {
            return Err(ReplayError::Shape {
                index,
                detail: format!(
                    "{} executed steps but {} source labels and a span of {} steps",
                    t.executed.len(),
                    t.sources.len(),
                    t.rewards.len()
                ),
            });
        }
        self.chunks.push(t);
        Ok(())
    }

    /// The boundary mask of chunk `i`: mostly policy, followed in the same episode by an
    /// intervention-dominated chunk.
    pub fn boundary(&self, i: usize, config: &TargetConfig) -> bool {
        let Some(this) = self.chunks.get(i) else {
            return false;
        };
        let next = self
            .chunks
            .get(i + 1)
            .filter(|n| n.episode == this.episode && n.chunk == this.chunk + 1)
            .map(ChunkTransition::human_fraction);
        boundary_mask(this.human_fraction(), next, config.human_threshold)
    }

    /// Chunk `i` with its derived return and boundary mask.
    pub fn get(&self, i: usize, config: &TargetConfig) -> Option<Sampled<'_>> {
        let transition = self.chunks.get(i)?;
        Some(Sampled {
            transition,
            chunk_return: chunk_return(&transition.rewards, config.gamma),
            discount: span_discount(config.gamma, transition.span_steps()),
            boundary: self.boundary(i, config),
        })
    }

    /// `batch` indices drawn uniformly with replacement from `rng` (empty when the buffer is).
    pub fn sample_indices(&self, batch: usize, rng: &mut ChaCha8Rng) -> Vec<usize> {
        if self.chunks.is_empty() {
            return Vec::new();
        }
        (0..batch)
            .map(|_| rng.random_range(0..self.chunks.len()))
            .collect()
    }

    /// Fills `batch` in place from the chunks at `indices` (pure): contexts, the executed, reference
    /// and per-step BC chunks normalised by `scale` (the BC chunk clamped to the actor's range), the chunk return, terminal flag and boundary
    /// mask, and the bootstrap discount over the chunk's span. `batch` must have been sized by
    /// [`Batch::zeros`] for `indices.len()` rows.
    pub fn fill_batch(
        &self,
        indices: &[usize],
        scale: &ActionScale,
        config: &TargetConfig,
        batch: &mut Batch,
    ) -> Result<(), ReplayError> {
        let rows = indices.len();
        let (c, a) = (
            batch.context.len() / rows.max(1),
            batch.a_data.len() / rows.max(1),
        );
        for (row, &i) in indices.iter().enumerate() {
            let s = self.get(i, config).ok_or(ReplayError::Shape {
                index: i,
                detail: format!("no chunk {i} in a replay of {}", self.len()),
            })?;
            let t = s.transition;
            let bc: Vec<[f64; ACTION_DIM]> = bc_targets(&t.sources, &t.reference, &t.executed)
                .into_iter()
                .copied()
                .collect();
            let groups: [(&mut Vec<f32>, Vec<f32>, usize); 5] = [
                (&mut batch.context, t.context.clone(), c),
                (&mut batch.next_context, t.next_context.clone(), c),
                (&mut batch.a_data, scale.normalise_chunk(&t.executed), a),
                (&mut batch.a_ref, scale.normalise_chunk(&t.reference), a),
                // The actor's tanh cannot leave [-1, 1]: a human step beyond the window's
                // scale is imitated by the nearest chunk the actor can emit.
                (&mut batch.a_bc, clamp_unit(scale.normalise_chunk(&bc)), a),
            ];
            for (dst, src, width) in groups {
                if src.len() != width {
                    return Err(ReplayError::Shape {
                        index: i,
                        detail: format!("{} values where the batch holds {width}", src.len()),
                    });
                }
                dst[row * width..(row + 1) * width].copy_from_slice(&src);
            }
            batch.ret[row] = s.chunk_return as f32;
            batch.discount[row] = s.discount as f32;
            batch.terminated[row] = if t.terminated { 1.0 } else { 0.0 };
            batch.boundary[row] = if s.boundary { 1.0 } else { 0.0 };
        }
        Ok(())
    }
}

/// Every value clamped to [-1, 1].
fn clamp_unit(mut v: Vec<f32>) -> Vec<f32> {
    v.iter_mut().for_each(|x| *x = x.clamp(-1.0, 1.0));
    v
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use ControlSource::{Human as H, Policy as P};
    use rand::SeedableRng;

    fn chunk(
        episode: u64,
        chunk: u64,
        sources: [ControlSource; 10],
        reward_last: f64,
    ) -> ChunkTransition {
        let mut rewards = vec![0.0; 10];
        rewards[9] = reward_last;
        ChunkTransition {
            episode,
            chunk,
            context: vec![chunk as f32; 4],
            reference: vec![[0.0; 7]; 10],
            executed: vec![[0.0; 7]; 10],
            proprio: vec![0.0; 7],
            wrench: [0.0; 12],
            wrench_history: vec![[0.0; 12]; 10],
            predicted_wrench: vec![[0.0; 12]; 10],
            rewards,
            terminated: reward_last > 0.0,
            truncated: false,
            next_context: vec![chunk as f32 + 1.0; 4],
            sources: sources.to_vec(),
        }
    }

    fn rescued_episode() -> Replay {
        let mut r = Replay::new();
        r.push(chunk(0, 0, [P; 10], 0.0)).unwrap();
        r.push(chunk(0, 1, [P; 10], 0.0)).unwrap();
        r.push(chunk(0, 2, [H; 10], 1.0)).unwrap();
        r.push(chunk(1, 0, [P; 10], 0.0)).unwrap();
        r
    }

    #[test]
    fn boundary_is_derived_from_the_next_chunk_of_the_same_episode() {
        let r = rescued_episode();
        let c = TargetConfig::default();
        assert!(!r.boundary(0, &c));
        assert!(r.boundary(1, &c), "the policy chunk before the take-over");
        assert!(!r.boundary(2, &c), "inside the intervention");
        assert!(!r.boundary(3, &c), "last chunk: no successor");
        let s = r.get(2, &c).unwrap();
        assert!((s.chunk_return - 0.99f64.powi(9)).abs() < 1e-12);
        assert!(s.transition.terminated && !s.transition.truncated);
    }

    #[test]
    fn a_batch_carries_the_bc_target_by_source_and_the_derived_scalars() {
        let mut r = Replay::new();
        let mut policy = chunk(0, 0, [P; 10], 0.0);
        policy.reference = vec![[0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 0.035]; 10];
        let mut human = chunk(0, 1, [P, P, P, H, H, H, H, H, H, H], 1.0);
        human.reference = vec![[0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 0.035]; 10];
        human.executed = vec![[-0.02, 0.0, 0.0, 0.0, 0.0, 0.0, 0.07]; 10];
        r.push(policy).unwrap();
        r.push(human).unwrap();
        let cfg = TargetConfig::default();
        let scale = ActionScale::default();
        let mut b = Batch::zeros(2, 4, 70);
        r.fill_batch(&[0, 1], &scale, &cfg, &mut b).unwrap();
        // Row 0 is a boundary (the next chunk is mostly human); row 1 is terminal with reward.
        assert_eq!(b.boundary, vec![1.0, 0.0]);
        assert_eq!(b.terminated, vec![0.0, 1.0]);
        assert!((f64::from(b.ret[1]) - 0.99f64.powi(9)).abs() < 1e-6);
        assert_eq!(&b.context[4..8], &[1.0; 4]);
        assert_eq!(&b.next_context[0..4], &[1.0; 4]);
        // Row 1's BC target: the reference on its 3 policy steps, the human's action after.
        let bc = &b.a_bc[70..];
        assert!(
            (bc[0] - 0.5).abs() < 1e-6,
            "policy step imitates the reference"
        );
        assert!(
            (bc[3 * 7] + 1.0).abs() < 1e-6,
            "human step imitates the human"
        );
        assert!((bc[3 * 7 + 6] - 1.0).abs() < 1e-6);
        assert!(
            (b.a_data[70] + 1.0).abs() < 1e-6,
            "the critic sees what ran"
        );
        assert!((b.a_ref[70] - 0.5).abs() < 1e-6);
        let mut wrong = Batch::zeros(2, 5, 70);
        assert!(r.fill_batch(&[0, 1], &scale, &cfg, &mut wrong).is_err());
    }

    #[test]
    fn sampling_is_seeded() {
        let r = rescued_episode();
        let a = r.sample_indices(64, &mut ChaCha8Rng::seed_from_u64(7));
        let b = r.sample_indices(64, &mut ChaCha8Rng::seed_from_u64(7));
        let other = r.sample_indices(64, &mut ChaCha8Rng::seed_from_u64(8));
        assert_eq!(a, b);
        assert_ne!(a, other);
        assert!(a.iter().all(|i| *i < r.len()));
        assert!(
            Replay::new()
                .sample_indices(4, &mut ChaCha8Rng::seed_from_u64(1))
                .is_empty()
        );
    }

    #[test]
    fn mismatched_chunks_are_refused() {
        let mut r = rescued_episode();
        let mut wide = chunk(2, 0, [P; 10], 0.0);
        wide.context = vec![0.0; 5];
        let err = r.push(wide).unwrap_err().to_string();
        assert!(err.contains("context has 5 values"), "{err}");
        let mut short = chunk(2, 0, [P; 10], 0.0);
        short.sources.pop();
        assert!(r.push(short).is_err());
        let mut spanless = chunk(2, 0, [P; 10], 0.0);
        spanless.rewards.clear();
        assert!(r.push(spanless).is_err(), "a chunk spans at least one step");
        assert_eq!(r.len(), 4);
    }
}
