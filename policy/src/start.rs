//! How a resumable run begins: the one `Start` of every resumable command (`torl adapt`,
//! `collect`, `train-ref`, and the children of `ablate` / `ablate-ref`). It lives in this crate,
//! the lowest one with a resumable run (the reference's training), so every crate above shares it.

/// Whether a run starts fresh or continues from what its directory holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Start {
    /// A new run: initialised weights, an empty dataset.
    Fresh,
    /// Continue the run in its directory from its checkpoint (refused if its configuration
    /// differs).
    Resume,
}

impl Start {
    /// The start a `--resume` flag asks for.
    pub fn from_resume_flag(resume: bool) -> Start {
        if resume { Start::Resume } else { Start::Fresh }
    }

    /// Whether this continues a run (what `--resume` says).
    pub fn is_resume(self) -> bool {
        self == Start::Resume
    }
}
