//! The refiner's training batch: chunk transitions as plain row-major buffers, checked against the
//! network sizes before an update.

use super::RefinerError;

/// One training batch of `batch_size` chunk transitions, as plain row-major `f32` buffers (the
/// replay's own layout; no backend types leak into the replay). [`Refiner::update`](super::Refiner::update) copies each
/// buffer once into a tensor, which is ~1 MB per step at the default sizes and batch 256, small
/// beside the 3.37 GFLOP of the default update (docs/learner-speed.md §2); the caller can reuse the `Batch` buffers between steps.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Batch {
    /// B.
    pub batch_size: usize,
    /// Context `c_t`, `[B, C]`.
    pub context: Vec<f32>,
    /// Executed chunk `A_t^data`, `[B, A]` (the critics' action).
    pub a_data: Vec<f32>,
    /// Reference chunk `A_t^ref`, `[B, A]` (the IC hinge's baseline).
    pub a_ref: Vec<f32>,
    /// Per-step BC target, `[B, A]`: the reference where the policy acted, the executed action where
    /// the human did (already selected by the caller, see [`crate::targets::bc_targets`]).
    pub a_bc: Vec<f32>,
    /// Chunk return `R_t` over the chunk's span, `[B]`.
    pub ret: Vec<f32>,
    /// Bootstrap discount γ^n over the `n` control steps from the chunk's query to its
    /// successor's, `[B]` ([`crate::targets::span_discount`]).
    pub discount: Vec<f32>,
    /// Terminated `d_t` (1.0 / 0.0), `[B]`. A time-limit truncation is not terminal.
    pub terminated: Vec<f32>,
    /// Intervention-boundary mask `m_t` (1.0 / 0.0), `[B]`.
    pub boundary: Vec<f32>,
    /// Next context `c_{t+K}`, `[B, C]`.
    pub next_context: Vec<f32>,
}

impl Batch {
    /// An all-zero batch of the given sizes (buffers to fill in place).
    pub fn zeros(batch_size: usize, context_dim: usize, action_dim: usize) -> Batch {
        let (bc, ba) = (batch_size * context_dim, batch_size * action_dim);
        Batch {
            batch_size,
            context: vec![0.0; bc],
            a_data: vec![0.0; ba],
            a_ref: vec![0.0; ba],
            a_bc: vec![0.0; ba],
            ret: vec![0.0; batch_size],
            discount: vec![0.0; batch_size],
            terminated: vec![0.0; batch_size],
            boundary: vec![0.0; batch_size],
            next_context: vec![0.0; bc],
        }
    }

    pub(super) fn check(&self, c: usize, a: usize) -> Result<(), RefinerError> {
        let b = self.batch_size;
        let fields: [(&'static str, usize, usize); 9] = [
            ("context", self.context.len(), b * c),
            ("discount", self.discount.len(), b),
            ("a_data", self.a_data.len(), b * a),
            ("a_ref", self.a_ref.len(), b * a),
            ("a_bc", self.a_bc.len(), b * a),
            ("ret", self.ret.len(), b),
            ("terminated", self.terminated.len(), b),
            ("boundary", self.boundary.len(), b),
            ("next_context", self.next_context.len(), b * c),
        ];
        if b == 0 {
            return Err(RefinerError::Batch("empty batch".into()));
        }
        for (name, got, want) in fields {
            if got != want {
                return Err(RefinerError::Batch(format!(
                    "{name}: {got} values, expected {want}"
                )));
            }
        }
        Ok(())
    }
}
