//! The taxel model of one pad: the rigid solver collapses a contact patch to 1–4 points, so the per-taxel
//! force map is synthesised by spreading each point force over the grid with a small Gaussian kernel (the
//! elastomer layer) and renormalising, so force is conserved exactly. The fingertip wrench and the
//! centre of pressure are read back from that map.
//!
//! Everything here is in the pad frame: origin at the centre of the contact face, x across the finger,
//! y along it, z the normal into the pad. Taxels are row-major: `rows` rows along x, `cols` columns along y.

use serde::{Deserialize, Serialize};

/// Default active width across the finger (pad x), m.
const DEFAULT_WIDTH_M: f64 = 0.0185;
/// Default active length along the finger (pad y), m.
const DEFAULT_LENGTH_M: f64 = 0.021;
/// Default number of taxel rows (along pad x).
const DEFAULT_ROWS: usize = 6;
/// Default number of taxel columns (along pad y).
const DEFAULT_COLS: usize = 8;
/// Default elastomer kernel width (Gaussian σ), m.
const DEFAULT_KERNEL_SIGMA_M: f64 = 0.0015;

/// Geometry of one pad's taxel grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PadGeometry {
    /// Active width across the finger (pad x), m. Default: 0.0185.
    pub width_m: f64,
    /// Active length along the finger (pad y), m. Default: 0.021.
    pub length_m: f64,
    /// Taxel rows, laid out along pad x. Default: 6.
    pub rows: usize,
    /// Taxel columns, laid out along pad y. Default: 8.
    pub cols: usize,
    /// Width of the elastomer spreading kernel (Gaussian σ), m. Default: 0.0015. A value that is not
    /// `> 0` puts each contact's whole force on its nearest taxel(s).
    pub kernel_sigma_m: f64,
}

impl Default for PadGeometry {
    fn default() -> Self {
        PadGeometry {
            width_m: DEFAULT_WIDTH_M,
            length_m: DEFAULT_LENGTH_M,
            rows: DEFAULT_ROWS,
            cols: DEFAULT_COLS,
            kernel_sigma_m: DEFAULT_KERNEL_SIGMA_M,
        }
    }
}

impl PadGeometry {
    /// Number of taxels, `rows × cols`.
    pub fn taxels(&self) -> usize {
        self.rows * self.cols
    }

    /// Centre `(x, y)` of taxel `index` relative to the pad centre, m. `index = row × cols + col`
    /// (row-major); each taxel is the centre of its cell in a regular grid over the active area. An
    /// `index ≥ taxels()` gives a point beyond the last row.
    pub fn taxel_center_m(&self, index: usize) -> [f64; 2] {
        let cols = self.cols.max(1);
        let (row, col) = (index / cols, index % cols);
        [
            cell_center(row, self.rows, self.width_m),
            cell_center(col, self.cols, self.length_m),
        ]
    }

    /// The point of the active area nearest to `(x, y)` (each coordinate clamped to the area's extent).
    fn clamp_to_area(&self, x: f64, y: f64) -> [f64; 2] {
        [
            clamp_symmetric(x, self.width_m / 2.0),
            clamp_symmetric(y, self.length_m / 2.0),
        ]
    }
}

/// Centre of cell `i` of `n` equal cells spanning `extent`, measured from the middle of the span.
fn cell_center(i: usize, n: usize, extent: f64) -> f64 {
    let pitch = extent / n.max(1) as f64;
    (i as f64 + 0.5) * pitch - extent / 2.0
}

/// `v` limited to `[−half, half]`; never panics (unlike `f64::clamp` on a bad range), NaN stays NaN.
fn clamp_symmetric(v: f64, half: f64) -> f64 {
    if v > half {
        half
    } else if v < -half {
        -half
    } else {
        v
    }
}

/// One solver contact on a pad, in the pad frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PadContact {
    /// Contact point, m (pad frame; z is ignored when spreading).
    pub point_m: [f64; 3],
    /// Force exerted on the pad, N (pad frame; a pressing object gives `force_n[2] > 0`).
    pub force_n: [f64; 3],
}

/// Spreads `contacts` onto the taxels: `out` is overwritten with the per-taxel 3-D force (N, pad frame).
///
/// Each contact's force is distributed with weights `w_i ∝ exp(−|c_i − p|² / (2σ²))`, where `c_i` is the
/// taxel centre and `p` the contact point projected onto the pad plane (its z dropped). The weights are
/// normalised over the grid, so the taxel forces of each contact sum exactly (to rounding) to that
/// contact's force, even near the edges where part of the kernel falls off the pad. A contact whose point
/// lies outside the active area is first clamped onto the nearest point of the area (its edge), so its
/// force still lands on the edge taxels. With `σ ≤ 0` each force goes to its nearest taxel (split evenly
/// between exact ties).
///
/// `out` should have `geom.taxels()` entries; only the first `min(out.len(), taxels)` are used (and the
/// weights normalised over those), the rest are zeroed. Non-finite contact data propagates into the map.
pub fn spread(geom: &PadGeometry, contacts: &[PadContact], out: &mut [[f64; 3]]) {
    out.fill([0.0; 3]);
    let n = out.len().min(geom.taxels());
    for contact in contacts {
        spread_one(geom, contact, &mut out[..n]);
    }
}

/// Adds one contact's force to `out`, spread with the normalised kernel.
fn spread_one(geom: &PadGeometry, contact: &PadContact, out: &mut [[f64; 3]]) {
    let p = geom.clamp_to_area(contact.point_m[0], contact.point_m[1]);
    let d2 = |i: usize| dist2(geom.taxel_center_m(i), p);
    // Weights are taken relative to the nearest taxel (weight 1), so a narrow kernel cannot underflow.
    let d2_min = (0..out.len()).map(d2).fold(f64::INFINITY, f64::min);
    let weight = |i: usize| kernel_weight(d2(i) - d2_min, geom.kernel_sigma_m);
    let total: f64 = (0..out.len()).map(weight).sum();
    if total.is_nan() || total <= 0.0 {
        return;
    }
    for (i, taxel) in out.iter_mut().enumerate() {
        let share = weight(i) / total;
        for (t, f) in taxel.iter_mut().zip(contact.force_n) {
            *t += share * f;
        }
    }
}

/// Squared distance between two points of the pad plane, m².
fn dist2(a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (a[0] - b[0], a[1] - b[1]);
    dx * dx + dy * dy
}

/// Unnormalised Gaussian weight of a taxel whose squared distance exceeds the nearest one's by `excess_d2`.
fn kernel_weight(excess_d2: f64, sigma_m: f64) -> f64 {
    if excess_d2 <= 0.0 {
        1.0
    } else if sigma_m > 0.0 {
        (-excess_d2 / (2.0 * sigma_m * sigma_m)).exp()
    } else {
        0.0
    }
}

/// The fingertip wrench `[fx, fy, fz, τx, τy, τz]` about the pad centre, pad frame (N, N·m):
/// `F = Σ f_i`, `τ = Σ r_i × f_i` with `r_i = (x_i, y_i, 0)` the centre of taxel `i`.
pub fn wrench(geom: &PadGeometry, taxels: &[[f64; 3]]) -> [f64; 6] {
    let mut w = [0.0; 6];
    for (i, f) in taxels.iter().enumerate() {
        let [x, y] = geom.taxel_center_m(i);
        let torque = [y * f[2], -x * f[2], x * f[1] - y * f[0]];
        for (acc, v) in w.iter_mut().zip(f.iter().chain(&torque)) {
            *acc += v;
        }
    }
    w
}

/// Force-weighted centroid of the normal force (the centre of pressure) `(x, y)`, m, pad frame;
/// `None` when `Σ fz ≤ 0` (nothing pressing; also when the sum is NaN).
pub fn normal_centroid_m(geom: &PadGeometry, taxels: &[[f64; 3]]) -> Option<[f64; 2]> {
    let mut sum = [0.0; 2];
    let mut total = 0.0;
    for (i, f) in taxels.iter().enumerate() {
        let [x, y] = geom.taxel_center_m(i);
        sum[0] += x * f[2];
        sum[1] += y * f[2];
        total += f[2];
    }
    (total > 0.0).then(|| [sum[0] / total, sum[1] / total])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Relative tolerance for quantities conserved up to rounding.
    const EXACT: f64 = 1e-12;

    fn geom() -> PadGeometry {
        PadGeometry::default()
    }

    fn contact(x: f64, y: f64, force_n: [f64; 3]) -> PadContact {
        PadContact {
            point_m: [x, y, 0.0],
            force_n,
        }
    }

    fn map(contacts: &[PadContact]) -> Vec<[f64; 3]> {
        let g = geom();
        let mut out = vec![[0.0; 3]; g.taxels()];
        spread(&g, contacts, &mut out);
        out
    }

    fn total(taxels: &[[f64; 3]]) -> [f64; 3] {
        let mut t = [0.0; 3];
        for f in taxels {
            for k in 0..3 {
                t[k] += f[k];
            }
        }
        t
    }

    fn assert_close(a: f64, b: f64, tol: f64) {
        assert!((a - b).abs() <= tol, "{a} vs {b} (tol {tol})");
    }

    fn cross(r: [f64; 3], f: [f64; 3]) -> [f64; 3] {
        [
            r[1] * f[2] - r[2] * f[1],
            r[2] * f[0] - r[0] * f[2],
            r[0] * f[1] - r[1] * f[0],
        ]
    }

    #[test]
    fn default_grid_is_six_by_eight_cells_centred_on_the_pad() {
        let g = geom();
        assert_eq!(g.taxels(), 48);
        let first = g.taxel_center_m(0);
        assert_close(first[0], -0.0185 / 2.0 + 0.0185 / 12.0, EXACT);
        assert_close(first[1], -0.021 / 2.0 + 0.021 / 16.0, EXACT);
        // Index 1 is the next column (along y), index 8 the next row (along x).
        assert_close(g.taxel_center_m(1)[1] - first[1], 0.021 / 8.0, EXACT);
        assert_close(g.taxel_center_m(1)[0], first[0], EXACT);
        assert_close(g.taxel_center_m(8)[0] - first[0], 0.0185 / 6.0, EXACT);
        let last = g.taxel_center_m(47);
        assert_close(last[0], -first[0], EXACT);
        assert_close(last[1], -first[1], EXACT);
    }

    #[test]
    fn centred_contact_force_is_conserved() {
        let f = [0.3, -0.2, 4.0];
        let t = total(&map(&[contact(0.0, 0.0, f)]));
        for k in 0..3 {
            assert_close(t[k], f[k], EXACT * 4.0);
        }
    }

    #[test]
    fn edge_and_corner_contacts_conserve_force() {
        let g = geom();
        let (hx, hy) = (g.width_m / 2.0, g.length_m / 2.0);
        let f = [-0.5, 0.7, 3.0];
        for (x, y) in [(hx, 0.0), (0.0, -hy), (-hx, hy), (hx * 0.97, hy * 0.99)] {
            let t = total(&map(&[contact(x, y, f)]));
            for k in 0..3 {
                assert_close(t[k], f[k], EXACT * 4.0);
            }
        }
    }

    #[test]
    fn contact_outside_the_area_lands_on_the_nearest_edge_point() {
        let g = geom();
        let (hx, hy) = (g.width_m / 2.0, g.length_m / 2.0);
        let f = [0.0, 0.0, 2.0];
        assert_eq!(
            map(&[contact(hx + 0.01, 0.002, f)]),
            map(&[contact(hx, 0.002, f)])
        );
        assert_eq!(
            map(&[contact(-hx - 1.0, -hy - 1.0, f)]),
            map(&[contact(-hx, -hy, f)])
        );
        let t = total(&map(&[contact(hx + 0.01, 0.002, f)]));
        assert_close(t[2], 2.0, EXACT * 2.0);
    }

    #[test]
    fn centred_contact_gives_a_mirror_symmetric_map() {
        let g = geom();
        let m = map(&[contact(0.0, 0.0, [0.0, 0.0, 5.0])]);
        let at = |r: usize, c: usize| m[r * g.cols + c][2];
        for r in 0..g.rows {
            for c in 0..g.cols {
                let v = at(r, c);
                assert!(v > 0.0);
                assert_close(at(g.rows - 1 - r, c), v, v * 1e-9);
                assert_close(at(r, g.cols - 1 - c), v, v * 1e-9);
            }
        }
        // The four central taxels carry the most.
        let peak = at(g.rows / 2, g.cols / 2);
        assert!(m.iter().all(|f| f[2] <= peak * (1.0 + 1e-9)));
        assert!(at(0, 0) < peak * 0.1);
    }

    #[test]
    fn the_kernel_spreads_a_point_over_several_taxels() {
        let m = map(&[contact(0.0, 0.0, [0.0, 0.0, 1.0])]);
        let loaded = m.iter().filter(|f| f[2] > 0.01).count();
        assert!(loaded >= 4, "{loaded} taxels above 1% of the force");
        assert!(m.iter().all(|f| f[2] < 0.5));
    }

    #[test]
    fn off_centre_wrench_is_force_and_moment_of_the_contact() {
        let g = geom();
        let margin = 2.0 * g.kernel_sigma_m;
        let (hx, hy) = (g.width_m / 2.0 - margin, g.length_m / 2.0 - margin);
        let f = [0.4, -0.6, 3.0];
        for (x, y) in [(hx, hy), (-hx, hy * 0.5), (0.5 * hx, -hy), (-0.004, -0.003)] {
            let w = wrench(&g, &map(&[contact(x, y, f)]));
            for k in 0..3 {
                assert_close(w[k], f[k], EXACT * 4.0);
            }
            let expect = cross([x, y, 0.0], f);
            let norm = expect.iter().map(|v| v * v).sum::<f64>().sqrt();
            let err = (0..3)
                .map(|k| (w[3 + k] - expect[k]).powi(2))
                .sum::<f64>()
                .sqrt();
            assert!(
                err <= 0.05 * norm,
                "at ({x}, {y}): {:?} vs {expect:?}",
                &w[3..]
            );
        }
    }

    #[test]
    fn centre_of_pressure_error_stays_below_a_tenth_of_a_millimetre_inside_the_pad() {
        // Sampling a σ ≈ pitch/2 kernel on the grid shifts the centroid slightly (aliasing); bound it.
        let g = geom();
        let margin = 2.0 * g.kernel_sigma_m;
        let (hx, hy) = (g.width_m / 2.0 - margin, g.length_m / 2.0 - margin);
        let steps = 30;
        let mut worst: f64 = 0.0;
        for i in 0..=steps {
            for j in 0..=steps {
                let x = -hx + 2.0 * hx * i as f64 / steps as f64;
                let y = -hy + 2.0 * hy * j as f64 / steps as f64;
                let c = normal_centroid_m(&g, &map(&[contact(x, y, [0.0, 0.0, 1.0])]));
                let Some([cx, cy]) = c else {
                    panic!("no centroid")
                };
                worst = worst.max((cx - x).abs()).max((cy - y).abs());
            }
        }
        assert!(worst < 1e-4, "worst centroid error {worst} m");
        assert!(worst > 0.0);
    }

    #[test]
    fn wrench_sums_forces_and_their_moments_about_the_centre() {
        let g = geom();
        let mut taxels = vec![[0.0; 3]; g.taxels()];
        taxels[0] = [1.0, 2.0, 3.0];
        let [x, y] = g.taxel_center_m(0);
        let w = wrench(&g, &taxels);
        let expect = cross([x, y, 0.0], [1.0, 2.0, 3.0]);
        assert_eq!(&w[..3], &[1.0, 2.0, 3.0]);
        for k in 0..3 {
            assert_close(w[3 + k], expect[k], EXACT);
        }
    }

    #[test]
    fn centroid_moves_monotonically_across_the_pad_in_x() {
        let g = geom();
        let steps = 40;
        let mut last = f64::NEG_INFINITY;
        for s in 0..=steps {
            let x = -g.width_m / 2.0 + g.width_m * s as f64 / steps as f64;
            let c = normal_centroid_m(&g, &map(&[contact(x, 0.001, [0.0, 0.0, 1.0])]));
            let Some([cx, _]) = c else {
                panic!("no centroid at x = {x}")
            };
            assert!(cx > last, "centroid x {cx} not past {last} at x = {x}");
            last = cx;
        }
    }

    #[test]
    fn centroid_moves_monotonically_along_the_pad_in_y() {
        let g = geom();
        let steps = 40;
        let mut last = f64::NEG_INFINITY;
        for s in 0..=steps {
            let y = -g.length_m / 2.0 + g.length_m * s as f64 / steps as f64;
            let c = normal_centroid_m(&g, &map(&[contact(-0.002, y, [0.0, 0.0, 1.0])]));
            let Some([_, cy]) = c else {
                panic!("no centroid at y = {y}")
            };
            assert!(cy > last, "centroid y {cy} not past {last} at y = {y}");
            last = cy;
        }
    }

    #[test]
    fn centroid_of_a_centred_contact_is_the_centre_and_none_without_pressure() {
        let g = geom();
        let c = normal_centroid_m(&g, &map(&[contact(0.0, 0.0, [0.0, 0.0, 1.0])]));
        let Some([cx, cy]) = c else {
            panic!("no centroid")
        };
        assert_close(cx, 0.0, 1e-12);
        assert_close(cy, 0.0, 1e-12);
        assert_eq!(normal_centroid_m(&g, &map(&[])), None);
        let pulling = map(&[contact(0.0, 0.0, [0.0, 0.0, -1.0])]);
        assert_eq!(normal_centroid_m(&g, &pulling), None);
    }

    #[test]
    fn no_contacts_overwrite_the_map_with_zeros_and_give_zero_wrench() {
        let g = geom();
        let mut out = vec![[9.0; 3]; g.taxels()];
        spread(&g, &[], &mut out);
        assert!(out.iter().all(|f| *f == [0.0; 3]));
        assert_eq!(wrench(&g, &out), [0.0; 6]);
    }

    #[test]
    fn two_contacts_superpose() {
        let a = contact(0.003, -0.004, [0.1, 0.0, 2.0]);
        let b = contact(-0.005, 0.006, [0.0, -0.2, 1.0]);
        let (ma, mb, both) = (map(&[a]), map(&[b]), map(&[a, b]));
        for i in 0..both.len() {
            for k in 0..3 {
                assert_close(both[i][k], ma[i][k] + mb[i][k], EXACT);
            }
        }
        let t = total(&both);
        assert_close(t[2], 3.0, EXACT * 4.0);
    }

    #[test]
    fn zero_sigma_puts_the_force_on_the_nearest_taxel() {
        let g = PadGeometry {
            kernel_sigma_m: 0.0,
            ..geom()
        };
        let target = 2 * g.cols + 5;
        let [x, y] = g.taxel_center_m(target);
        let mut out = vec![[0.0; 3]; g.taxels()];
        spread(
            &g,
            &[contact(x + 1e-4, y - 1e-4, [0.0, 0.0, 1.5])],
            &mut out,
        );
        assert_eq!(out[target], [0.0, 0.0, 1.5]);
        assert_close(total(&out)[2], 1.5, 0.0);
    }

    #[test]
    fn narrow_kernel_does_not_underflow_far_from_a_taxel() {
        let g = PadGeometry {
            kernel_sigma_m: 1e-6,
            ..geom()
        };
        let mut out = vec![[0.0; 3]; g.taxels()];
        spread(&g, &[contact(0.0004, 0.0003, [0.0, 0.0, 1.0])], &mut out);
        assert!(out.iter().all(|f| f[2].is_finite()));
        assert_close(total(&out)[2], 1.0, EXACT);
    }
}
