//! Figures: what a chart shows (lines with 95% bands, markers with intervals, bars, shaded
//! spans, axes and their ranges), drawn by plotters and written as PNG and SVG side by side.
//!
//! Every figure torl writes goes through [`Figure::save`], so one style holds throughout: round
//! ticks, a range from zero for counts and rates ([`Range::FromZero`]), units in the axis labels
//! (the caller's job), and the legend in its own strip beside the axes so it never covers data.
//! The text is drawn with the DejaVu Sans face shipped in `experiments/assets/fonts` (its
//! licence beside it), so no system font is needed. What the figures *are* (which run files
//! they read) lives in [`crate::figures`].

mod draw;

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// An RGB colour.
pub type Rgb = [u8; 3];

/// Distinct line colours (Tableau 10).
pub const PALETTE: [Rgb; 8] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [23, 190, 207],
];

/// Neutral grey for baselines and references.
pub const GREY: Rgb = [127, 127, 127];

/// The `i`-th palette colour, wrapping around.
pub fn color(i: usize) -> Rgb {
    PALETTE[i % PALETTE.len()]
}

/// How an axis chooses its range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Range {
    /// The data's range, padded by 5% each side.
    Data,
    /// From zero to the data's maximum plus 5% (data below zero: the data's range padded by 5%
    /// each side, zero included): for counts, rates and elapsed time, so a small change does not
    /// look like a collapse.
    FromZero,
    /// Exactly `(lo, hi)`.
    Fixed(f64, f64),
}

/// One axis: its label (with the unit) and its range.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// Label, unit included (e.g. `online time (min)`).
    pub label: String,
    /// Range rule.
    pub range: Range,
    /// Named ticks `(value, text)` instead of round numbers (e.g. stage names); empty: round
    /// numeric ticks.
    pub ticks: Vec<(f64, String)>,
}

impl Axis {
    /// An axis over the data's range.
    pub fn data(label: impl Into<String>) -> Self {
        Axis {
            label: label.into(),
            range: Range::Data,
            ticks: Vec::new(),
        }
    }

    /// An axis from zero.
    pub fn from_zero(label: impl Into<String>) -> Self {
        Axis {
            range: Range::FromZero,
            ..Axis::data(label)
        }
    }

    /// An axis over `[lo, hi]`.
    pub fn fixed(label: impl Into<String>, lo: f64, hi: f64) -> Self {
        Axis {
            range: Range::Fixed(lo, hi),
            ..Axis::data(label)
        }
    }

    /// The same axis with named ticks.
    pub fn with_ticks(mut self, ticks: Vec<(f64, String)>) -> Self {
        self.ticks = ticks;
        self
    }

    /// The drawn range for data spanning `(lo, hi)` (`None`: no data).
    fn resolve(&self, data: Option<(f64, f64)>) -> (f64, f64) {
        let (lo, hi) = data.unwrap_or((0.0, 1.0));
        let (lo, hi) = match self.range {
            Range::Fixed(a, b) => return (a, b),
            Range::Data => (lo, hi),
            Range::FromZero => (lo.min(0.0), hi.max(0.0)),
        };
        if hi - lo < 1e-12 {
            let pad = if lo.abs() > 1e-12 {
                lo.abs() * 0.1
            } else {
                1.0
            };
            return match self.range {
                Range::FromZero if lo >= 0.0 => (0.0, hi + pad),
                _ => (lo - pad, hi + pad),
            };
        }
        let pad = 0.05 * (hi - lo);
        match self.range {
            Range::FromZero if lo >= 0.0 => (0.0, hi + pad),
            _ => (lo - pad, hi + pad),
        }
    }
}

/// A line through points, optionally with a shaded band `(x, lo, hi)` around it.
#[derive(Debug, Clone, PartialEq)]
pub struct Line {
    /// Legend label (empty: not in the legend).
    pub label: String,
    /// Points `(x, y)`, in order.
    pub points: Vec<(f64, f64)>,
    /// Band `(x, lo, hi)` drawn under the line (e.g. a 95% interval over seeds); may be empty.
    pub band: Vec<(f64, f64, f64)>,
    /// Colour.
    pub color: Rgb,
    /// Stroke width, px.
    pub width_px: u32,
    /// Dashed stroke.
    pub dashed: bool,
    /// A dot at every point.
    pub marked: bool,
}

impl Line {
    /// A solid 2-px line.
    pub fn new(label: impl Into<String>, color: Rgb, points: Vec<(f64, f64)>) -> Self {
        Line {
            label: label.into(),
            points,
            band: Vec::new(),
            color,
            width_px: 2,
            dashed: false,
            marked: false,
        }
    }

    /// With a band.
    pub fn band(mut self, band: Vec<(f64, f64, f64)>) -> Self {
        self.band = band;
        self
    }

    /// With a stroke width.
    pub fn width(mut self, px: u32) -> Self {
        self.width_px = px;
        self
    }

    /// Dashed.
    pub fn dashed(mut self) -> Self {
        self.dashed = true;
        self
    }

    /// With a dot at every point.
    pub fn marked(mut self) -> Self {
        self.marked = true;
        self
    }
}

/// A point with optional intervals on either axis (drawn as error bars with caps).
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    /// Legend label.
    pub label: String,
    /// The point.
    pub at: (f64, f64),
    /// Interval on x.
    pub x_interval: Option<(f64, f64)>,
    /// Interval on y.
    pub y_interval: Option<(f64, f64)>,
    /// Colour.
    pub color: Rgb,
}

/// A bar from zero to `height`, centred on `x`.
#[derive(Debug, Clone, PartialEq)]
pub struct Bar {
    /// Legend label (a label repeated over bars is listed once).
    pub label: String,
    /// Centre.
    pub x: f64,
    /// Width, in x units.
    pub width: f64,
    /// Height.
    pub height: f64,
    /// Colour.
    pub color: Rgb,
}

/// A shaded x range over the full height of the axes (e.g. a stage, a mismatch).
#[derive(Debug, Clone, PartialEq)]
pub struct Span {
    /// Legend label (a label repeated over spans is listed once; empty: not listed).
    pub label: String,
    /// `(from, to)` on x.
    pub x: (f64, f64),
    /// Colour (drawn translucent).
    pub color: Rgb,
}

/// A closed interval `(lo, hi)` on one axis.
type Span1 = (f64, f64);

/// One panel: a title, two axes and what is drawn on them.
#[derive(Debug, Clone, PartialEq)]
pub struct Chart {
    /// Title above the axes.
    pub title: String,
    /// Horizontal axis.
    pub x: Axis,
    /// Vertical axis.
    pub y: Axis,
    /// Lines (drawn after spans and bars).
    pub lines: Vec<Line>,
    /// Markers (drawn last).
    pub markers: Vec<Marker>,
    /// Bars.
    pub bars: Vec<Bar>,
    /// Shaded x ranges (drawn first).
    pub spans: Vec<Span>,
}

impl Chart {
    /// An empty chart.
    pub fn new(title: impl Into<String>, x: Axis, y: Axis) -> Self {
        Chart {
            title: title.into(),
            x,
            y,
            lines: Vec::new(),
            markers: Vec::new(),
            bars: Vec::new(),
            spans: Vec::new(),
        }
    }

    /// With a line.
    pub fn line(mut self, l: Line) -> Self {
        self.lines.push(l);
        self
    }

    /// Whether nothing would be drawn on the axes.
    pub fn is_empty(&self) -> bool {
        self.lines.iter().all(|l| l.points.is_empty())
            && self.markers.is_empty()
            && self.bars.is_empty()
            && self.spans.is_empty()
    }

    /// The data's extent `(x range, y range)`.
    fn extent(&self) -> (Option<Span1>, Option<Span1>) {
        let (mut xs, mut ys) = (Vec::new(), Vec::new());
        for l in &self.lines {
            xs.extend(l.points.iter().map(|p| p.0));
            ys.extend(l.points.iter().map(|p| p.1));
            for &(x, lo, hi) in &l.band {
                xs.push(x);
                ys.extend([lo, hi]);
            }
        }
        for m in &self.markers {
            xs.push(m.at.0);
            ys.push(m.at.1);
            if let Some((a, b)) = m.x_interval {
                xs.extend([a, b]);
            }
            if let Some((a, b)) = m.y_interval {
                ys.extend([a, b]);
            }
        }
        for b in &self.bars {
            xs.extend([b.x - b.width / 2.0, b.x + b.width / 2.0]);
            ys.extend([0.0, b.height]);
        }
        for s in &self.spans {
            xs.extend([s.x.0, s.x.1]);
        }
        let span = |v: Vec<f64>| {
            let v: Vec<f64> = v.into_iter().filter(|v| v.is_finite()).collect();
            let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            (!v.is_empty()).then_some((lo, hi))
        };
        (span(xs), span(ys))
    }

    /// The drawn ranges `(x, y)`.
    pub fn ranges(&self) -> ((f64, f64), (f64, f64)) {
        let (x, y) = self.extent();
        (self.x.resolve(x), self.y.resolve(y))
    }
}

/// Panels side by side, each `panel_px` in size.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// Panels, left to right.
    pub panels: Vec<Chart>,
    /// Size of one panel `(width, height)`, px. Default 640 × 420.
    pub panel_px: (u32, u32),
}

/// A pixel rectangle of the written image: `x` columns and `y` rows, end exclusive.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PixelRect {
    /// Columns.
    pub x: std::ops::Range<i32>,
    /// Rows.
    pub y: std::ops::Range<i32>,
}

/// What [`Figure::save`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct Rendered {
    /// The PNG.
    pub png: PathBuf,
    /// The SVG.
    pub svg: PathBuf,
    /// Image size `(width, height)`, px.
    pub size_px: (u32, u32),
    /// Each panel's axes (the plotting area), in image pixels.
    pub plot_areas: Vec<PixelRect>,
    /// Each panel's drawn ranges `((x lo, x hi), (y lo, y hi))`.
    pub ranges: Vec<((f64, f64), (f64, f64))>,
}

impl Rendered {
    /// Where the data point `p` of panel `panel` lands in the image (linear axes).
    pub fn pixel_of(&self, panel: usize, p: (f64, f64)) -> (i32, i32) {
        let (a, ((x0, x1), (y0, y1))) = (&self.plot_areas[panel], self.ranges[panel]);
        let fx = (p.0 - x0) / (x1 - x0);
        let fy = (p.1 - y0) / (y1 - y0);
        (
            a.x.start + (fx * f64::from(a.x.end - 1 - a.x.start)).round() as i32,
            a.y.end - 1 - (fy * f64::from(a.y.end - 1 - a.y.start)).round() as i32,
        )
    }
}

/// A written PNG read back (8-bit RGB), to check what a figure shows.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// Rows of RGB pixels.
    pub rgb: Vec<u8>,
}

impl Image {
    /// Decodes `path`.
    pub fn read(path: &Path) -> Result<Image> {
        let f =
            std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
        let mut reader = png::Decoder::new(std::io::BufReader::new(f))
            .read_info()
            .with_context(|| format!("{} is not a PNG", path.display()))?;
        let mut rgb = vec![0; reader.output_buffer_size().unwrap_or(0)];
        let info = reader
            .next_frame(&mut rgb)
            .with_context(|| format!("cannot decode {}", path.display()))?;
        if info.color_type != png::ColorType::Rgb || info.bit_depth != png::BitDepth::Eight {
            anyhow::bail!("{} is not 8-bit RGB", path.display());
        }
        rgb.truncate(info.buffer_size());
        Ok(Image {
            width: info.width,
            height: info.height,
            rgb,
        })
    }

    /// The colour at `(x, y)` (`None` outside the image).
    pub fn at(&self, x: i32, y: i32) -> Option<Rgb> {
        if x < 0 || y < 0 || x as u32 >= self.width || y as u32 >= self.height {
            return None;
        }
        let i = (y as usize * self.width as usize + x as usize) * 3;
        Some([self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]])
    }

    /// Pixels of exactly colour `c` inside `area`.
    pub fn count(&self, area: &PixelRect, c: Rgb) -> usize {
        area.y
            .clone()
            .flat_map(|y| area.x.clone().map(move |x| (x, y)))
            .filter(|&(x, y)| self.at(x, y) == Some(c))
            .count()
    }

    /// Whether a pixel of colour `c` lies within `r` pixels of `p`.
    pub fn near(&self, p: (i32, i32), r: i32, c: Rgb) -> bool {
        (-r..=r).any(|dy| (-r..=r).any(|dx| self.at(p.0 + dx, p.1 + dy) == Some(c)))
    }
}

impl Figure {
    /// `panels` at the default size.
    pub fn new(panels: Vec<Chart>) -> Self {
        Figure {
            panels,
            panel_px: (640, 420),
        }
    }

    /// The whole image's size, px.
    pub fn size_px(&self) -> (u32, u32) {
        (
            self.panel_px.0 * self.panels.len().max(1) as u32,
            self.panel_px.1,
        )
    }

    /// Writes `<stem>.png` and `<stem>.svg` (atomically, each).
    pub fn save(&self, stem: &Path) -> Result<Rendered> {
        let (w, h) = self.size_px();
        let with = |ext: &str| {
            let mut s = stem.as_os_str().to_owned();
            s.push(ext);
            PathBuf::from(s)
        };
        let (png, svg) = (with(".png"), with(".svg"));
        let mut rgb = vec![255u8; w as usize * h as usize * 3];
        let ranges = self.panels.iter().map(Chart::ranges).collect();
        let plot_areas = draw::bitmap(self, &mut rgb)
            .with_context(|| format!("cannot draw {}", png.display()))?;
        crate::rundir::write_atomic(&png, &encode_png(&rgb, w, h)?)?;
        let text = draw::svg(self).with_context(|| format!("cannot draw {}", svg.display()))?;
        crate::rundir::write_atomic(&svg, text.as_bytes())?;
        Ok(Rendered {
            png,
            svg,
            size_px: (w, h),
            plot_areas,
            ranges,
        })
    }
}

fn encode_png(rgb: &[u8], w: u32, h: u32) -> Result<Vec<u8>> {
    let mut bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut bytes, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut wr = enc.write_header().context("PNG header")?;
        wr.write_image_data(rgb).context("PNG data")?;
    }
    Ok(bytes)
}

/// Tick text: at most 3 decimals, trailing zeros dropped (`0.25`, `10`, `1.5`).
pub fn tick_text(v: f64) -> String {
    let v = if v.abs() < 1e-9 { 0.0 } else { v };
    let s = if v.abs() >= 1000.0 {
        format!("{v:.0}")
    } else {
        format!("{v:.3}")
    };
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_owned()
    } else {
        s
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_rate_axis_starts_at_zero_and_a_flat_series_still_has_height() {
        let a = Axis::from_zero("successes per 10 min");
        assert_eq!(a.resolve(Some((13.1, 19.2))).0, 0.0);
        let (lo, hi) = a.resolve(Some((0.0, 0.0)));
        assert!(lo == 0.0 && hi > 0.0);
        let (lo, hi) = Axis::data("x").resolve(Some((5.0, 5.0)));
        assert!(lo < 5.0 && hi > 5.0);
        assert_eq!(
            Axis::fixed("y", 0.0, 1.0).resolve(Some((0.2, 3.0))),
            (0.0, 1.0)
        );
    }

    #[test]
    fn ticks_read_as_round_numbers() {
        assert_eq!(tick_text(0.30000000000000004), "0.3");
        assert_eq!(tick_text(10.0), "10");
        assert_eq!(tick_text(-1e-12), "0");
        assert_eq!(tick_text(2.125), "2.125");
        assert_eq!(tick_text(12345.6), "12346");
    }
}
