//! Line charts as PNG, with no plotting dependency: an RGB canvas, straight lines, and a built-in
//! 5 × 7 bitmap font (upper-case letters, digits and a few signs; lower case is drawn upper-case).
//! Enough for adaptation curves and loss curves that people would rather look at than read.

use anyhow::{Context, Result};
use std::path::Path;

/// An RGB colour.
pub type Rgb = [u8; 3];

/// Distinct line colours (Tableau 10).
pub const PALETTE: [Rgb; 6] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
];

const WHITE: Rgb = [255, 255, 255];
const BLACK: Rgb = [0, 0, 0];
const GRID: Rgb = [225, 225, 225];

/// An RGB raster.
pub struct Canvas {
    width: usize,
    height: usize,
    pixels: Vec<u8>,
}

impl Canvas {
    /// A white canvas.
    pub fn new(width: usize, height: usize) -> Self {
        Canvas {
            width,
            height,
            pixels: vec![255; width * height * 3],
        }
    }

    fn put(&mut self, x: i64, y: i64, c: Rgb) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let i = (y as usize * self.width + x as usize) * 3;
            self.pixels[i..i + 3].copy_from_slice(&c);
        }
    }

    /// A filled rectangle.
    pub fn rect(&mut self, x0: i64, y0: i64, w: i64, h: i64, c: Rgb) {
        for y in y0..y0 + h {
            for x in x0..x0 + w {
                self.put(x, y, c);
            }
        }
    }

    /// A line `thickness` pixels wide.
    pub fn line(&mut self, (x0, y0): (f64, f64), (x1, y1): (f64, f64), c: Rgb, thickness: i64) {
        let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
        let r = thickness / 2;
        for i in 0..=n {
            let t = i as f64 / n as f64;
            let (x, y) = (
                (x0 + t * (x1 - x0)).round() as i64,
                (y0 + t * (y1 - y0)).round() as i64,
            );
            self.rect(x - r, y - r, thickness, thickness, c);
        }
    }

    /// Text at `(x, y)` (top left), `scale` pixels per font pixel.
    pub fn text(&mut self, x: i64, y: i64, s: &str, c: Rgb, scale: i64) {
        for (k, ch) in s.chars().enumerate() {
            let rows = glyph(ch);
            for (r, row) in rows.iter().enumerate() {
                for (col, bit) in row.bytes().enumerate() {
                    if bit == b'#' {
                        self.rect(
                            x + (k as i64 * 6 + col as i64) * scale,
                            y + r as i64 * scale,
                            scale,
                            scale,
                            c,
                        );
                    }
                }
            }
        }
    }

    /// Width of `s` in pixels at `scale`.
    pub fn text_width(s: &str, scale: i64) -> i64 {
        s.chars().count() as i64 * 6 * scale
    }

    /// Writes the canvas as an 8-bit RGB PNG.
    pub fn save_png(&self, path: &Path) -> Result<()> {
        let mut bytes = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut bytes, self.width as u32, self.height as u32);
            enc.set_color(png::ColorType::Rgb);
            enc.set_depth(png::BitDepth::Eight);
            let mut w = enc.write_header().context("PNG header")?;
            w.write_image_data(&self.pixels).context("PNG data")?;
        }
        crate::rundir::write_atomic(path, &bytes)
    }
}

/// One line of a chart.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// Points `(x, y)`.
    pub points: Vec<(f64, f64)>,
    /// Colour.
    pub color: Rgb,
    /// Line width, px.
    pub thickness: i64,
}

/// A chart panel.
#[derive(Debug, Clone)]
pub struct Chart {
    /// Title above the panel.
    pub title: String,
    /// X-axis label.
    pub x_label: String,
    /// Y-axis label.
    pub y_label: String,
    /// Lines.
    pub series: Vec<Series>,
    /// Fixed y range, else from the data.
    pub y_range: Option<(f64, f64)>,
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 {
        (lo - 0.5, hi + 0.5)
    } else {
        (lo, hi)
    }
}

fn tick_label(v: f64) -> String {
    if v.abs() >= 100.0 || (v - v.round()).abs() < 1e-9 {
        format!("{v:.0}")
    } else if v.abs() >= 10.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

impl Chart {
    /// Draws the chart into the `w × h` box at `(x0, y0)` of `canvas`.
    pub fn draw(&self, canvas: &mut Canvas, x0: i64, y0: i64, w: i64, h: i64) {
        let (left, right, top, bottom) = (70, 20, 40, 60);
        let (px, py, pw, ph) = (x0 + left, y0 + top, w - left - right, h - top - bottom);
        let all = || self.series.iter().flat_map(|s| s.points.iter());
        let (xmin, xmax) = range(all().map(|p| p.0));
        let (ymin, ymax) = self.y_range.unwrap_or_else(|| range(all().map(|p| p.1)));
        let sx = |x: f64| px as f64 + (x - xmin) / (xmax - xmin) * pw as f64;
        let sy = |y: f64| (py + ph) as f64 - (y - ymin) / (ymax - ymin) * ph as f64;
        canvas.text(x0 + left, y0 + 4, &self.title, BLACK, 2);
        for i in 0..=4 {
            let f = i as f64 / 4.0;
            let (xv, yv) = (xmin + f * (xmax - xmin), ymin + f * (ymax - ymin));
            canvas.line((sx(xv), py as f64), (sx(xv), (py + ph) as f64), GRID, 1);
            canvas.line((px as f64, sy(yv)), ((px + pw) as f64, sy(yv)), GRID, 1);
            let xl = tick_label(xv);
            canvas.text(
                sx(xv) as i64 - Canvas::text_width(&xl, 1) / 2,
                py + ph + 8,
                &xl,
                BLACK,
                1,
            );
            let yl = tick_label(yv);
            canvas.text(
                px - 8 - Canvas::text_width(&yl, 1),
                sy(yv) as i64 - 3,
                &yl,
                BLACK,
                1,
            );
        }
        canvas.line(
            (px as f64, py as f64),
            (px as f64, (py + ph) as f64),
            BLACK,
            1,
        );
        canvas.line(
            (px as f64, (py + ph) as f64),
            ((px + pw) as f64, (py + ph) as f64),
            BLACK,
            1,
        );
        canvas.text(
            px + pw / 2 - Canvas::text_width(&self.x_label, 2) / 2,
            py + ph + 24,
            &self.x_label,
            BLACK,
            2,
        );
        canvas.text(x0 + 4, y0 + 26, &self.y_label, BLACK, 1);
        for s in &self.series {
            for pair in s.points.windows(2) {
                canvas.line(
                    (sx(pair[0].0), sy(pair[0].1)),
                    (sx(pair[1].0), sy(pair[1].1)),
                    s.color,
                    s.thickness,
                );
            }
            if let [p] = s.points.as_slice() {
                canvas.rect(sx(p.0) as i64 - 2, sy(p.1) as i64 - 2, 5, 5, s.color);
            }
        }
        let mut ly = py + 6;
        for s in self.series.iter().filter(|s| !s.label.is_empty()) {
            canvas.rect(px + pw - 150, ly, 14, 8, s.color);
            canvas.text(px + pw - 130, ly, &s.label, BLACK, 1);
            ly += 14;
        }
    }
}

/// Draws `charts` side by side into one PNG of `panel_w × panel_h` panels.
pub fn save_charts(path: &Path, charts: &[Chart], panel_w: i64, panel_h: i64) -> Result<()> {
    let mut canvas = Canvas::new((panel_w * charts.len() as i64) as usize, panel_h as usize);
    canvas.rect(0, 0, panel_w * charts.len() as i64, panel_h, WHITE);
    for (i, c) in charts.iter().enumerate() {
        c.draw(&mut canvas, i as i64 * panel_w, 0, panel_w, panel_h);
    }
    canvas
        .save_png(path)
        .with_context(|| format!("cannot write {}", path.display()))
}

/// The 5 × 7 glyph of `c` (`#` = ink); unknown characters draw as a box.
fn glyph(c: char) -> [&'static str; 7] {
    match c.to_ascii_uppercase() {
        ' ' => [
            ".....", ".....", ".....", ".....", ".....", ".....", ".....",
        ],
        'A' => [
            ".###.", "#...#", "#...#", "#####", "#...#", "#...#", "#...#",
        ],
        'B' => [
            "####.", "#...#", "#...#", "####.", "#...#", "#...#", "####.",
        ],
        'C' => [
            ".###.", "#...#", "#....", "#....", "#....", "#...#", ".###.",
        ],
        'D' => [
            "####.", "#...#", "#...#", "#...#", "#...#", "#...#", "####.",
        ],
        'E' => [
            "#####", "#....", "#....", "####.", "#....", "#....", "#####",
        ],
        'F' => [
            "#####", "#....", "#....", "####.", "#....", "#....", "#....",
        ],
        'G' => [
            ".###.", "#...#", "#....", "#.###", "#...#", "#...#", ".####",
        ],
        'H' => [
            "#...#", "#...#", "#...#", "#####", "#...#", "#...#", "#...#",
        ],
        'I' => [
            ".###.", "..#..", "..#..", "..#..", "..#..", "..#..", ".###.",
        ],
        'J' => [
            "..###", "...#.", "...#.", "...#.", "...#.", "#..#.", ".##..",
        ],
        'K' => [
            "#...#", "#..#.", "#.#..", "##...", "#.#..", "#..#.", "#...#",
        ],
        'L' => [
            "#....", "#....", "#....", "#....", "#....", "#....", "#####",
        ],
        'M' => [
            "#...#", "##.##", "#.#.#", "#.#.#", "#...#", "#...#", "#...#",
        ],
        'N' => [
            "#...#", "#...#", "##..#", "#.#.#", "#..##", "#...#", "#...#",
        ],
        'O' => [
            ".###.", "#...#", "#...#", "#...#", "#...#", "#...#", ".###.",
        ],
        'P' => [
            "####.", "#...#", "#...#", "####.", "#....", "#....", "#....",
        ],
        'Q' => [
            ".###.", "#...#", "#...#", "#...#", "#.#.#", "#..#.", ".##.#",
        ],
        'R' => [
            "####.", "#...#", "#...#", "####.", "#.#..", "#..#.", "#...#",
        ],
        'S' => [
            ".####", "#....", "#....", ".###.", "....#", "....#", "####.",
        ],
        'T' => [
            "#####", "..#..", "..#..", "..#..", "..#..", "..#..", "..#..",
        ],
        'U' => [
            "#...#", "#...#", "#...#", "#...#", "#...#", "#...#", ".###.",
        ],
        'V' => [
            "#...#", "#...#", "#...#", "#...#", "#...#", ".#.#.", "..#..",
        ],
        'W' => [
            "#...#", "#...#", "#...#", "#.#.#", "#.#.#", "#.#.#", ".#.#.",
        ],
        'X' => [
            "#...#", "#...#", ".#.#.", "..#..", ".#.#.", "#...#", "#...#",
        ],
        'Y' => [
            "#...#", "#...#", ".#.#.", "..#..", "..#..", "..#..", "..#..",
        ],
        'Z' => [
            "#####", "....#", "...#.", "..#..", ".#...", "#....", "#####",
        ],
        '0' => [
            ".###.", "#...#", "#..##", "#.#.#", "##..#", "#...#", ".###.",
        ],
        '1' => [
            "..#..", ".##..", "..#..", "..#..", "..#..", "..#..", ".###.",
        ],
        '2' => [
            ".###.", "#...#", "....#", "...#.", "..#..", ".#...", "#####",
        ],
        '3' => [
            "#####", "...#.", "..#..", "...#.", "....#", "#...#", ".###.",
        ],
        '4' => [
            "...#.", "..##.", ".#.#.", "#..#.", "#####", "...#.", "...#.",
        ],
        '5' => [
            "#####", "#....", "####.", "....#", "....#", "#...#", ".###.",
        ],
        '6' => [
            "..##.", ".#...", "#....", "####.", "#...#", "#...#", ".###.",
        ],
        '7' => [
            "#####", "....#", "...#.", "..#..", ".#...", ".#...", ".#...",
        ],
        '8' => [
            ".###.", "#...#", "#...#", ".###.", "#...#", "#...#", ".###.",
        ],
        '9' => [
            ".###.", "#...#", "#...#", ".####", "....#", "...#.", ".##..",
        ],
        '.' => [
            ".....", ".....", ".....", ".....", ".....", ".##..", ".##..",
        ],
        ',' => [
            ".....", ".....", ".....", ".....", ".##..", "..#..", ".#...",
        ],
        '-' => [
            ".....", ".....", ".....", "#####", ".....", ".....", ".....",
        ],
        '+' => [
            ".....", "..#..", "..#..", "#####", "..#..", "..#..", ".....",
        ],
        '%' => [
            "##...", "##..#", "...#.", "..#..", ".#...", "#..##", "...##",
        ],
        '/' => [
            ".....", "....#", "...#.", "..#..", ".#...", "#....", ".....",
        ],
        '(' => [
            "...#.", "..#..", ".#...", ".#...", ".#...", "..#..", "...#.",
        ],
        ')' => [
            ".#...", "..#..", "...#.", "...#.", "...#.", "..#..", ".#...",
        ],
        ':' => [
            ".....", ".##..", ".##..", ".....", ".##..", ".##..", ".....",
        ],
        '=' => [
            ".....", ".....", "#####", ".....", "#####", ".....", ".....",
        ],
        '_' => [
            ".....", ".....", ".....", ".....", ".....", ".....", "#####",
        ],
        _ => [
            "#####", "#...#", "#...#", "#...#", "#...#", "#...#", "#####",
        ],
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_chart_draws_its_lines_in_their_colours() {
        let chart = Chart {
            title: "Success".into(),
            x_label: "online min".into(),
            y_label: "rate".into(),
            series: vec![Series {
                label: "full".into(),
                points: vec![(0.0, 0.0), (10.0, 1.0)],
                color: PALETTE[3],
                thickness: 3,
            }],
            y_range: Some((0.0, 1.0)),
        };
        let mut c = Canvas::new(400, 300);
        chart.draw(&mut c, 0, 0, 400, 300);
        let red = c
            .pixels
            .chunks(3)
            .filter(|p| *p == PALETTE[3].as_slice())
            .count();
        assert!(red > 200, "only {red} pixels of the line's colour");
        let dir = std::env::temp_dir().join(format!("torl-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("c.png");
        save_charts(&path, &[chart], 400, 300).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
