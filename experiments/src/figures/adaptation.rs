//! Online-adaptation figures from `torl adapt` results: success and throughput against online
//! time (the paper's Latch figure), one line per variant with a 95% band over seeds, and the IC
//! diagnostics (critic values on boundary vs clean chunks, hinge activity per checkpoint).

use crate::ablate::mean_ci;
use crate::adapt::AdaptResults;
use crate::plot::{Axis, Bar, Chart, Figure, GREY, Line, color};

/// The runs of one variant (one per seed).
pub struct Group<'a> {
    /// Variant name.
    pub variant: String,
    /// Its runs.
    pub runs: Vec<&'a AdaptResults>,
}

/// Success of the autonomous evaluation trials along a run: the point at 0 min (the reference
/// alone, when the run evaluated one), every curve point, and the final evaluation at the run's
/// last online minute.
pub fn success_points(r: &AdaptResults) -> Vec<(f64, f64)> {
    let mut v: Vec<(f64, f64)> = r
        .curve
        .iter()
        .filter(|p| p.eval_trials > 0)
        .filter_map(|p| {
            p.eval_successes
                .map(|k| (p.online_min, k as f64 / p.eval_trials as f64))
        })
        .collect();
    if r.trials > 0 {
        v.push((
            r.online_min.max(v.last().map_or(0.0, |p| p.0)),
            r.final_success,
        ));
    }
    v
}

/// Online success (last `curve_window_min` of episodes) at the curve points that had episodes.
fn online_points(r: &AdaptResults) -> Vec<(f64, f64)> {
    r.curve
        .iter()
        .filter(|p| p.window_episodes > 0)
        .map(|p| (p.online_min, p.online_success_rate))
        .collect()
}

/// Successes per 10 minutes of robot time at the curve points that had episodes.
fn throughput_points(r: &AdaptResults) -> Vec<(f64, f64)> {
    r.curve
        .iter()
        .filter(|p| p.window_episodes > 0)
        .map(|p| (p.online_min, p.throughput_per_10_min))
        .collect()
}

/// A band `(x, lo, hi)` around a line.
pub type Band = Vec<(f64, f64, f64)>;

/// Mean over seeds, point by point (index-aligned; as many points as the shortest run), and
/// its 95% t-band (empty for one seed), clipped to `within` (the quantity's possible range: a
/// rate's band does not go past 1, a count's not below 0).
pub fn mean_band(curves: &[Vec<(f64, f64)>], within: (f64, f64)) -> (Vec<(f64, f64)>, Band) {
    let n = curves.iter().map(Vec::len).min().unwrap_or(0);
    let (mut mean, mut band) = (Vec::new(), Vec::new());
    for i in 0..n {
        let xs: Vec<f64> = curves.iter().map(|c| c[i].0).collect();
        let ys: Vec<f64> = curves.iter().map(|c| c[i].1).collect();
        let x = xs.iter().sum::<f64>() / xs.len() as f64;
        let (m, h) = mean_ci(&ys);
        mean.push((x, m));
        if h.is_finite() {
            band.push((x, (m - h).max(within.0), (m + h).min(within.1)));
        }
    }
    if curves.len() < 2 {
        band.clear();
    }
    (mean, band)
}

fn seeds_text(groups: &[Group]) -> String {
    let n: Vec<usize> = groups.iter().map(|g| g.runs.len()).collect();
    let (lo, hi) = (
        n.iter().copied().min().unwrap_or(0),
        n.iter().copied().max().unwrap_or(0),
    );
    match (lo == hi, hi) {
        (true, 1) => "1 seed".into(),
        (true, k) => format!("{k} seeds, mean and 95% band"),
        _ => format!("{lo}–{hi} seeds, mean and 95% band"),
    }
}

/// Success and throughput against online minutes for `groups` on `window` (the throughput panel
/// only where some curve point had online episodes).
pub fn curves(window: &str, groups: &[Group]) -> Figure {
    let x = || Axis::from_zero("online time (simulated min)");
    let mut success = Chart::new(
        format!("{window}: success ({})", seeds_text(groups)),
        x(),
        Axis::fixed("success rate, autonomous trials", 0.0, 1.0),
    );
    let mut throughput = Chart::new(
        format!("{window}: throughput while adapting"),
        x(),
        Axis::from_zero("successes per 10 min of robot time"),
    );
    let single = groups.len() == 1;
    for (i, g) in groups.iter().enumerate() {
        let c = color(i);
        let of = |f: fn(&AdaptResults) -> Vec<(f64, f64)>, within| {
            mean_band(&g.runs.iter().map(|r| f(r)).collect::<Vec<_>>(), within)
        };
        let (m, b) = of(success_points, (0.0, 1.0));
        success
            .lines
            .push(Line::new(g.variant.clone(), c, m).band(b).marked());
        if single {
            let (m, _) = of(online_points, (0.0, 1.0));
            let label = format!("{} (online episodes)", g.variant);
            success.lines.push(Line::new(label, c, m).dashed());
        }
        let (m, b) = of(throughput_points, (0.0, f64::INFINITY));
        throughput
            .lines
            .push(Line::new(g.variant.clone(), c, m).band(b).marked());
    }
    // A run shorter than one curve spacing has no online window to rate: no empty panel.
    let panels = [success, throughput]
        .into_iter()
        .filter(|c| !c.is_empty())
        .collect();
    Figure::new(panels)
}

fn mean_of(v: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let v: Vec<f64> = v.flatten().collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// The IC diagnostics: mean `Q_task` and `Q_ic` of the executed chunk on boundary and clean
/// chunks per variant, and the hinge-active count at each checkpoint. `None` when no run of
/// `groups` has a trained critic.
pub fn ic_diagnostics(window: &str, groups: &[Group]) -> Option<Figure> {
    let bars = [
        ("Q_task, boundary chunks", color(3)),
        ("Q_task, clean chunks", color(0)),
        ("Q_ic, boundary chunks", color(1)),
        ("Q_ic, clean chunks", color(2)),
    ];
    let mut values = Chart::new(
        format!("{window}: critic values of the executed chunk"),
        Axis::data(""),
        Axis::data("mean Q"),
    );
    let mut hinge = Chart::new(
        format!("{window}: IC hinge activity"),
        Axis::from_zero("online time at the checkpoint (simulated min)"),
        Axis::from_zero("boundary contexts with an active hinge"),
    );
    let mut ticks = Vec::new();
    for (i, g) in groups.iter().enumerate() {
        let slot = ticks.len() as f64;
        let d: Vec<_> = g.runs.iter().map(|r| &r.diagnostics).collect();
        let v = [
            mean_of(d.iter().map(|d| d.boundary.q_task_logged)),
            mean_of(d.iter().map(|d| d.clean.q_task_logged)),
            mean_of(d.iter().map(|d| d.boundary.q_ic_logged)),
            mean_of(d.iter().map(|d| d.clean.q_ic_logged)),
        ];
        let centre = slot * 5.0 + 1.5;
        for (j, (&(label, c), y)) in bars.iter().zip(v).enumerate() {
            if let Some(y) = y {
                values.bars.push(Bar {
                    label: label.into(),
                    x: slot * 5.0 + j as f64,
                    width: 0.8,
                    height: y,
                    color: c,
                });
            }
        }
        if v.iter().any(Option::is_some) {
            ticks.push((centre, g.variant.clone()));
        }
        // The hinge is the IC critic's: variants without one have none to draw.
        if v[2].is_none() {
            continue;
        }
        let curves: Vec<Vec<(f64, f64)>> = d
            .iter()
            .map(|d| {
                d.hinge_active
                    .iter()
                    .map(|h| (h.online_min, h.hinge_active as f64))
                    .collect()
            })
            .collect();
        let (m, b) = mean_band(&curves, (0.0, f64::INFINITY));
        if !m.is_empty() {
            hinge
                .lines
                .push(Line::new(g.variant.clone(), color(i), m).band(b).marked());
        }
    }
    if values.bars.is_empty() {
        return None;
    }
    let slots = ticks.len() as f64;
    values.x = values.x.with_ticks(ticks);
    values.lines.push(Line::new(
        "",
        GREY,
        vec![(-0.6, 0.0), (slots * 5.0 - 1.4, 0.0)],
    ));
    let mut panels = vec![values];
    if !hinge.is_empty() {
        panels.push(hinge);
    }
    Some(Figure::new(panels))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_average_point_by_point_with_a_t_band_from_two_seeds_on() {
        let a = vec![(0.0, 0.5), (5.0, 0.6), (10.0, 0.9)];
        let b = vec![(0.0, 0.7), (5.0, 0.8)];
        let (m, band) = mean_band(&[a.clone(), b], (f64::NEG_INFINITY, f64::INFINITY));
        assert_eq!(m.len(), 2, "as many points as the shortest run");
        assert!((m[1].1 - 0.7).abs() < 1e-12);
        // Two seeds: half-width t(1) · s / √2 = 12.706 · 0.1414 / 1.414.
        let h = band[0].2 - m[0].1;
        assert!((h - 12.706 * 0.1).abs() < 1e-2, "{h}");
        let (m1, b1) = mean_band(std::slice::from_ref(&a), (0.0, 1.0));
        assert_eq!(m1.len(), 3);
        assert!(b1.is_empty(), "no band from one seed");
        let (_, clipped) = mean_band(&[a.clone(), vec![(0.0, 0.9), (5.0, 1.0)]], (0.0, 1.0));
        assert!(
            clipped.iter().all(|&(_, lo, hi)| lo >= 0.0 && hi <= 1.0),
            "{clipped:?}"
        );
    }
}
