//! Windowed contact-force monitors. Per-step contact force peaks scale as 1/dt (rigid contacts absorb an
//! impact in one or two steps), so break and unsafe-contact rules threshold the force averaged over a
//! fixed window instead (docs/contact-sim.md §4).

/// Mean of the last `len` samples, kept in a ring buffer.
#[derive(Debug, Clone)]
pub struct ForceWindow {
    samples: Vec<f64>,
    next: usize,
    sum: f64,
}

impl ForceWindow {
    /// A window of `len ≥ 1` steps, initially all zero.
    pub fn new(len: usize) -> Self {
        ForceWindow {
            samples: vec![0.0; len.max(1)],
            next: 0,
            sum: 0.0,
        }
    }

    /// Adds this step's force (N) and returns the window mean (N).
    pub fn push(&mut self, force_n: f64) -> f64 {
        self.sum += force_n - self.samples[self.next];
        self.samples[self.next] = force_n;
        self.next = (self.next + 1) % self.samples.len();
        self.mean()
    }

    /// Current window mean, N.
    pub fn mean(&self) -> f64 {
        (self.sum / self.samples.len() as f64).max(0.0)
    }
}

/// Windowed force per contact partner, keyed by a small integer id.
#[derive(Debug, Clone)]
pub struct PartnerForces {
    len: usize,
    windows: Vec<(u32, ForceWindow)>,
    peak_mean_n: f64,
}

impl PartnerForces {
    /// Windows of `len` steps.
    pub fn new(len: usize) -> Self {
        PartnerForces {
            len,
            windows: Vec::new(),
            peak_mean_n: 0.0,
        }
    }

    /// Records one step: `forces` holds (partner id, force N) for every partner in contact now; partners
    /// not listed get a zero sample. Returns the largest window mean over partners.
    pub fn step(&mut self, forces: &[(u32, f64)]) -> f64 {
        for &(id, _) in forces {
            if !self.windows.iter().any(|(k, _)| *k == id) {
                self.windows.push((id, ForceWindow::new(self.len)));
            }
        }
        let mut max_mean: f64 = 0.0;
        for (id, w) in &mut self.windows {
            let f: f64 = forces.iter().filter(|(k, _)| k == id).map(|(_, f)| f).sum();
            max_mean = max_mean.max(w.push(f));
        }
        self.peak_mean_n = self.peak_mean_n.max(max_mean);
        max_mean
    }

    /// Largest window mean seen so far, N.
    pub fn peak_mean_n(&self) -> f64 {
        self.peak_mean_n
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_mean_of_a_steady_force_is_the_force() {
        let mut w = ForceWindow::new(10);
        let mut m = 0.0;
        for _ in 0..25 {
            m = w.push(4.0);
        }
        assert!((m - 4.0).abs() < 1e-12);
    }

    #[test]
    fn one_step_spike_is_divided_by_the_window() {
        let mut w = ForceWindow::new(10);
        assert!((w.push(100.0) - 10.0).abs() < 1e-12);
        for _ in 0..10 {
            w.push(0.0);
        }
        assert!(w.mean().abs() < 1e-12);
    }

    #[test]
    fn partners_are_windowed_separately() {
        let mut p = PartnerForces::new(2);
        p.step(&[(1, 6.0), (2, 6.0)]);
        let m = p.step(&[(1, 6.0), (2, 6.0)]);
        assert!(
            (m - 6.0).abs() < 1e-12,
            "two partners of 6 N each are not one of 12 N"
        );
        assert!((p.step(&[]) - 3.0).abs() < 1e-12);
        assert!((p.peak_mean_n() - 6.0).abs() < 1e-12);
    }
}
