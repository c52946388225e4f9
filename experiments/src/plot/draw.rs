//! The plotters side of [`Figure`]: one drawing routine for any backend (bitmap for the PNG, SVG
//! for the vector copy), the font registered once, and the legend strip.

use super::{Chart, Figure, PixelRect, Rgb, tick_text};
use anyhow::{Result, anyhow};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::sync::OnceLock;

const FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
const FAMILY: &str = "sans-serif";
const TITLE_PX: u32 = 17;
const LABEL_PX: u32 = 13;
const DESC_PX: u32 = 14;
const LEGEND_ROW_PX: i32 = 18;

/// Registers the shipped face under the family name plotters asks for.
fn font() -> Result<()> {
    static DONE: OnceLock<Result<(), String>> = OnceLock::new();
    DONE.get_or_init(|| {
        plotters::style::register_font(FAMILY, FontStyle::Normal, FONT)
            .map_err(|_| "the shipped DejaVu Sans face does not parse".to_owned())
    })
    .clone()
    .map_err(|e| anyhow!(e))
}

fn ok<T, E: std::fmt::Display>(r: std::result::Result<T, E>) -> Result<T> {
    r.map_err(|e| anyhow!("plotters: {e}"))
}

fn rgb(c: Rgb) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

/// Draws `fig` into an RGB buffer of its size; returns each panel's plotting area.
pub fn bitmap(fig: &Figure, rgb_buf: &mut [u8]) -> Result<Vec<PixelRect>> {
    font()?;
    let root = BitMapBackend::with_buffer(rgb_buf, fig.size_px()).into_drawing_area();
    let areas = draw(&root, fig)?;
    ok(root.present())?;
    Ok(areas)
}

/// Draws `fig` as an SVG document.
pub fn svg(fig: &Figure) -> Result<String> {
    font()?;
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, fig.size_px()).into_drawing_area();
        draw(&root, fig)?;
        ok(root.present())?;
    }
    Ok(out)
}

fn draw<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, fig: &Figure) -> Result<Vec<PixelRect>> {
    ok(root.fill(&WHITE))?;
    let panels = root.split_evenly((1, fig.panels.len().max(1)));
    let mut areas = Vec::new();
    for (area, chart) in panels.iter().zip(&fig.panels) {
        areas.push(panel(root, area, chart)?);
    }
    Ok(areas)
}

/// Legend entries: label, colour, kind (line, dashed line, box, marker), each label once.
fn legend(chart: &Chart) -> Vec<(String, Rgb, Kind)> {
    let mut out: Vec<(String, Rgb, Kind)> = Vec::new();
    let mut add = |label: &str, c: Rgb, k: Kind| {
        if !label.is_empty() && !out.iter().any(|(l, _, _)| l == label) {
            out.push((label.to_owned(), c, k));
        }
    };
    for l in chart.lines.iter().filter(|l| !l.points.is_empty()) {
        add(
            &l.label,
            l.color,
            if l.dashed { Kind::Dashed } else { Kind::Line },
        );
    }
    for b in &chart.bars {
        add(&b.label, b.color, Kind::Box);
    }
    for s in &chart.spans {
        add(&s.label, s.color, Kind::Span);
    }
    for m in &chart.markers {
        add(&m.label, m.color, Kind::Marker);
    }
    out
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    Line,
    Dashed,
    Box,
    Span,
    Marker,
}

fn text_px(s: &str, px: u32) -> i32 {
    // DejaVu Sans averages a little over half an em per character.
    (s.chars().count() as f64 * px as f64 * 0.55).ceil() as i32
}

fn panel<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    area: &DrawingArea<DB, Shift>,
    chart: &Chart,
) -> Result<PixelRect> {
    let entries = legend(chart);
    let (w, _) = area.dim_in_pixel();
    let legend_w = entries
        .iter()
        .map(|(l, _, _)| text_px(l, LABEL_PX) + 44)
        .max()
        .unwrap_or(0)
        .min(w as i32 / 3);
    let (axes_area, legend_area) = area.split_horizontally(w as i32 - legend_w);
    let ((x0, x1), (y0, y1)) = chart.ranges();
    let y_tick_w = if chart.y.ticks.is_empty() {
        56
    } else {
        chart
            .y
            .ticks
            .iter()
            .map(|(_, t)| text_px(t, LABEL_PX))
            .max()
            .unwrap_or(0)
            + 36
    };
    let mut c = ok(ChartBuilder::on(&axes_area)
        .caption(&chart.title, (FAMILY, TITLE_PX))
        .margin(12)
        .x_label_area_size(46)
        .y_label_area_size(y_tick_w)
        .build_cartesian_2d(x0..x1, y0..y1))?;
    let fmt = |v: &f64| tick_text(*v);
    let label_style = (FAMILY, LABEL_PX).into_font();
    {
        let mut mesh = c.configure_mesh();
        mesh.x_desc(chart.x.label.as_str())
            .y_desc(chart.y.label.as_str())
            .x_labels(if chart.x.ticks.is_empty() { 8 } else { 0 })
            .y_labels(if chart.y.ticks.is_empty() { 7 } else { 0 })
            .x_label_formatter(&fmt)
            .y_label_formatter(&fmt)
            .label_style(label_style.clone())
            .axis_desc_style((FAMILY, DESC_PX))
            .bold_line_style(RGBColor(225, 225, 225))
            .light_line_style(RGBColor(245, 245, 245));
        ok(mesh.draw())?;
    }
    let (yl, yh) = (y0, y1);
    for s in &chart.spans {
        let style = rgb(s.color).mix(0.18).filled();
        ok(c.draw_series(std::iter::once(Rectangle::new(
            [(s.x.0, yl), (s.x.1, yh)],
            style,
        ))))?;
    }
    for b in &chart.bars {
        let r = Rectangle::new(
            [(b.x - b.width / 2.0, 0.0), (b.x + b.width / 2.0, b.height)],
            rgb(b.color).filled(),
        );
        ok(c.draw_series(std::iter::once(r)))?;
    }
    for l in &chart.lines {
        if l.band.len() >= 2 {
            let mut verts: Vec<(f64, f64)> = l.band.iter().map(|&(x, _, hi)| (x, hi)).collect();
            verts.extend(l.band.iter().rev().map(|&(x, lo, _)| (x, lo)));
            ok(c.draw_series(std::iter::once(Polygon::new(
                verts,
                rgb(l.color).mix(0.2).filled(),
            ))))?;
        }
    }
    for l in &chart.lines {
        let style = rgb(l.color).stroke_width(l.width_px);
        if l.dashed {
            ok(c.draw_series(DashedLineSeries::new(l.points.iter().copied(), 6, 4, style)))?;
        } else {
            ok(c.draw_series(LineSeries::new(l.points.iter().copied(), style)))?;
        }
        if l.marked || l.points.len() == 1 {
            let dot = rgb(l.color).filled();
            ok(c.draw_series(
                l.points
                    .iter()
                    .map(|&p| Circle::new(p, 2 + l.width_px, dot)),
            ))?;
        }
    }
    for m in &chart.markers {
        let style = rgb(m.color).stroke_width(2);
        let (cap_x, cap_y) = ((x1 - x0) * 0.008, (y1 - y0) * 0.012);
        if let Some((lo, hi)) = m.y_interval {
            let x = m.at.0;
            for seg in [
                vec![(x, lo), (x, hi)],
                vec![(x - cap_x, lo), (x + cap_x, lo)],
                vec![(x - cap_x, hi), (x + cap_x, hi)],
            ] {
                ok(c.draw_series(std::iter::once(PathElement::new(seg, style))))?;
            }
        }
        if let Some((lo, hi)) = m.x_interval {
            let y = m.at.1;
            for seg in [
                vec![(lo, y), (hi, y)],
                vec![(lo, y - cap_y), (lo, y + cap_y)],
                vec![(hi, y - cap_y), (hi, y + cap_y)],
            ] {
                ok(c.draw_series(std::iter::once(PathElement::new(seg, style))))?;
            }
        }
        ok(c.draw_series(std::iter::once(Circle::new(m.at, 6, rgb(m.color).filled()))))?;
    }
    // Marker names beside the markers; markers at the same point share one text.
    let mut named: Vec<((f64, f64), Vec<&str>)> = Vec::new();
    for m in chart.markers.iter().filter(|m| !m.label.is_empty()) {
        match named.iter_mut().find(|(at, _)| *at == m.at) {
            Some((_, names)) => names.push(&m.label),
            None => named.push((m.at, vec![&m.label])),
        }
    }
    for (at, names) in named {
        let (x, y) = c.backend_coord(&at);
        let style = label_style
            .clone()
            .color(&BLACK)
            .pos(Pos::new(HPos::Left, VPos::Bottom));
        ok(root.draw(&Text::new(names.join(", "), (x + 9, y - 4), style)))?;
    }
    // Named ticks, drawn on the whole image at the axes' pixel positions.
    let (px, py) = c.plotting_area().get_pixel_range();
    for (v, t) in &chart.x.ticks {
        let (x, _) = c.backend_coord(&(*v, y0));
        let style = label_style
            .clone()
            .color(&BLACK)
            .pos(Pos::new(HPos::Center, VPos::Top));
        ok(root.draw(&Text::new(t.clone(), (x, py.end + 6), style)))?;
    }
    for (v, t) in &chart.y.ticks {
        let (_, y) = c.backend_coord(&(x0, *v));
        let grid = PathElement::new(vec![(px.start, y), (px.end, y)], RGBColor(230, 230, 230));
        ok(root.draw(&grid))?;
        let style = label_style
            .clone()
            .color(&BLACK)
            .pos(Pos::new(HPos::Right, VPos::Center));
        ok(root.draw(&Text::new(t.clone(), (px.start - 6, y), style)))?;
    }
    draw_legend(&legend_area, &entries)?;
    Ok(PixelRect { x: px, y: py })
}

fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[(String, Rgb, Kind)],
) -> Result<()> {
    let text = (FAMILY, LABEL_PX).into_font().color(&BLACK);
    for (i, (label, c, kind)) in entries.iter().enumerate() {
        let y = 44 + i as i32 * LEGEND_ROW_PX;
        let color = rgb(*c);
        match kind {
            Kind::Line => ok(area.draw(&PathElement::new(
                vec![(4, y), (28, y)],
                color.stroke_width(3),
            )))?,
            Kind::Dashed => {
                for x in [4, 14, 24] {
                    ok(area.draw(&PathElement::new(
                        vec![(x, y), (x + 5, y)],
                        color.stroke_width(3),
                    )))?;
                }
            }
            Kind::Box => ok(area.draw(&Rectangle::new([(6, y - 5), (26, y + 5)], color.filled())))?,
            Kind::Span => ok(area.draw(&Rectangle::new(
                [(6, y - 5), (26, y + 5)],
                color.mix(0.3).filled(),
            )))?,
            Kind::Marker => ok(area.draw(&Circle::new((16, y), 5, color.filled())))?,
        }
        ok(area.draw(&Text::new(
            label.clone(),
            (34, y),
            text.clone().pos(Pos::new(HPos::Left, VPos::Center)),
        )))?;
    }
    Ok(())
}
