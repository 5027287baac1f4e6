//! The study's figures, PNG and SVG: the work-precision panels (error against wall time per
//! cycle, log-log, one line per integrator) and the stability map (measured edge over the
//! a-priori bound, per case and rate set).
//!
//! `analysis_node::plot` has no log axes and keeps its font helper private, so this draws
//! with plotters directly and registers the same embedded DejaVu Sans under its own family
//! name (no fontconfig or freetype needed).

use std::path::Path;
use std::sync::OnceLock;

use anyhow::{anyhow, Context, Result};
use plotters::coord::combinators::IntoLogRange;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

static FONT: &[u8] = include_bytes!("../../../analysis-node/assets/DejaVuSans.ttf");
const FAMILY: &str = "study-sans";

fn ensure_font() -> Result<()> {
    static OK: OnceLock<bool> = OnceLock::new();
    if *OK.get_or_init(|| plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok()) {
        Ok(())
    } else {
        Err(anyhow!("the embedded DejaVu Sans does not parse"))
    }
}

fn font(size: u32) -> TextStyle<'static> {
    (FAMILY, size).into_font().color(&BLACK)
}

/// One line of a panel: points (x, y, error bar half-height).
#[derive(Debug, Clone, PartialEq)]
pub struct Line {
    pub label: String,
    pub colour: RGBColor,
    /// Filled circles if true, open circles otherwise.
    pub filled: bool,
    pub points: Vec<(f64, f64, Option<f64>)>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Panel {
    pub title: String,
    pub y_label: String,
    pub lines: Vec<Line>,
    /// Horizontal reference lines (e.g. the trajectory floor), with a label.
    pub marks: Vec<(f64, String)>,
}

pub const GEAR: RGBColor = RGBColor(31, 90, 180);
pub const VERLET: RGBColor = RGBColor(200, 50, 40);
pub const GEAR_LIGHT: RGBColor = RGBColor(120, 170, 230);
pub const VERLET_LIGHT: RGBColor = RGBColor(240, 140, 110);

fn err(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow!("{e}")
}

/// Range of the positive values, widened to whole decades' halves.
fn log_range(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let (lo, hi) = values
        .filter(|v| v.is_finite() && *v > 0.0)
        .fold((f64::INFINITY, 0.0f64), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if !lo.is_finite() {
        return None;
    }
    Some((lo / 2.0, hi * 2.0))
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    panel: &Panel,
    x_label: &str,
) -> Result<()> {
    let xs = || {
        panel
            .lines
            .iter()
            .flat_map(|l| l.points.iter().map(|p| p.0))
    };
    let ys = || {
        panel
            .lines
            .iter()
            .flat_map(|l| l.points.iter().map(|p| p.1))
            .chain(panel.marks.iter().map(|m| m.0))
    };
    let Some(x) = log_range(xs()) else {
        return Ok(());
    };
    let y = log_range(ys()).unwrap_or((1e-6, 1.0));
    let mut chart = ChartBuilder::on(area)
        .caption(panel.title.as_str(), font(15))
        .margin(8)
        .x_label_area_size(36)
        .y_label_area_size(62)
        .build_cartesian_2d((x.0..x.1).log_scale(), (y.0..y.1).log_scale())
        .map_err(err)?;
    chart
        .configure_mesh()
        .light_line_style(BLACK.mix(0.04))
        .bold_line_style(BLACK.mix(0.12))
        .x_desc(x_label)
        .y_desc(panel.y_label.as_str())
        .x_label_formatter(&|v| format!("{v:.0e}"))
        .y_label_formatter(&|v| format!("{v:.0e}"))
        .label_style(font(11))
        .axis_desc_style(font(12))
        .draw()
        .map_err(err)?;
    for (level, label) in &panel.marks {
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(x.0, *level), (x.1, *level)],
                BLACK.mix(0.5),
            )))
            .map_err(err)?
            .label(label.as_str())
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLACK.mix(0.5)));
    }
    for line in &panel.lines {
        let colour = line.colour;
        let pts: Vec<(f64, f64, Option<f64>)> = line
            .points
            .iter()
            .copied()
            .filter(|p| p.0 > 0.0 && p.0.is_finite() && p.1.is_finite())
            .map(|p| (p.0, p.1.max(y.0), p.2))
            .collect();
        for p in &pts {
            if let Some(e) = p.2.filter(|e| e.is_finite() && *e > 0.0) {
                let lo = (p.1 - e).max(y.0);
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(p.0, lo), (p.0, (p.1 + e).min(y.1))],
                        colour.stroke_width(1),
                    )))
                    .map_err(err)?;
            }
        }
        chart
            .draw_series(LineSeries::new(
                pts.iter().map(|p| (p.0, p.1)),
                colour.stroke_width(2),
            ))
            .map_err(err)?;
        let drawn = if line.filled {
            chart
                .draw_series(
                    pts.iter()
                        .map(|p| Circle::new((p.0, p.1), 4, colour.filled())),
                )
                .map_err(err)?
        } else {
            chart
                .draw_series(
                    pts.iter()
                        .map(|p| Circle::new((p.0, p.1), 4, colour.stroke_width(2))),
                )
                .map_err(err)?
        };
        let filled = line.filled;
        drawn.label(line.label.as_str()).legend(move |(x, y)| {
            // Inside a composed element, coordinates are offsets from its anchor.
            let path = PathElement::new(vec![(0, 0), (16, 0)], colour.stroke_width(2));
            let style = if filled {
                colour.filled()
            } else {
                colour.stroke_width(1)
            };
            EmptyElement::at((x, y)) + path + Circle::new((8, 0), 3, style)
        });
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .label_font(font(10))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.3))
        .draw()
        .map_err(err)?;
    Ok(())
}

fn draw_panels<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    panels: &[Panel],
    columns: usize,
    x_label: &str,
) -> Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let root = root.titled(title, font(18)).map_err(err)?;
    let rows = panels.len().div_ceil(columns);
    for (area, panel) in root.split_evenly((rows, columns)).iter().zip(panels) {
        draw_panel(area, panel, x_label)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// Writes `stem.png` and `stem.svg` with the panels on a grid of `columns`.
pub fn work_precision(
    stem: &Path,
    title: &str,
    panels: &[Panel],
    columns: usize,
    x_label: &str,
) -> Result<()> {
    ensure_font()?;
    let rows = panels.len().div_ceil(columns) as u32;
    let size = (460 * columns as u32, 340 * rows + 30);
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    draw_panels(
        BitMapBackend::new(&png, size).into_drawing_area(),
        title,
        panels,
        columns,
        x_label,
    )
    .with_context(|| format!("drawing {}", png.display()))?;
    draw_panels(
        SVGBackend::new(&svg, size).into_drawing_area(),
        title,
        panels,
        columns,
        x_label,
    )
    .with_context(|| format!("drawing {}", svg.display()))?;
    Ok(())
}

/// One category of the stability map: its label and, per integrator, measured/bound.
#[derive(Debug, Clone, PartialEq)]
pub struct StabilityColumn {
    pub label: String,
    pub gear: Option<f64>,
    pub verlet: Option<f64>,
}

fn draw_stability<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    columns: &[StabilityColumn],
) -> Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let n = columns.len() as f64;
    let values = columns.iter().flat_map(|c| [c.gear, c.verlet]).flatten();
    let (lo, hi) = log_range(values.chain([1.0, 2.0])).unwrap_or((0.5, 4.0));
    let labels: Vec<String> = columns.iter().map(|c| c.label.clone()).collect();
    let mut chart = ChartBuilder::on(&root)
        .caption(title, font(16))
        .margin(12)
        .x_label_area_size(90)
        .y_label_area_size(70)
        .build_cartesian_2d(-0.5..n - 0.5, (lo.min(0.5)..hi).log_scale())
        .map_err(err)?;
    let label_of = |v: &f64| {
        let i = v.round();
        if (v - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < labels.len() {
            labels[i as usize].clone()
        } else {
            String::new()
        }
    };
    chart
        .configure_mesh()
        .disable_x_mesh()
        .light_line_style(BLACK.mix(0.04))
        .bold_line_style(BLACK.mix(0.12))
        .x_labels(columns.len() * 2 + 1)
        .x_label_formatter(&label_of)
        .y_label_formatter(&|v| format!("{v:.2}"))
        .y_desc("largest stable dt / a-priori bound")
        .label_style(font(11))
        // After `label_style`, which would otherwise reset it.
        .x_label_style(font(11).transform(FontTransform::Rotate90))
        .axis_desc_style(font(12))
        .draw()
        .map_err(err)?;
    for (level, label, colour) in [
        (
            1.0,
            "1: the bound (below: accepts a blow-up)",
            BLACK.mix(0.8),
        ),
        (2.0, "2: 2x conservative", BLACK.mix(0.4)),
    ] {
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(-0.5, level), (n - 0.5, level)],
                colour,
            )))
            .map_err(err)?
            .label(label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], colour));
    }
    for (name, colour, offset, pick) in [
        (
            "Gear 5th order",
            GEAR,
            -0.12,
            (|c: &StabilityColumn| c.gear) as fn(&StabilityColumn) -> Option<f64>,
        ),
        ("velocity Verlet", VERLET, 0.12, |c: &StabilityColumn| {
            c.verlet
        }),
    ] {
        chart
            .draw_series(columns.iter().enumerate().filter_map(|(i, c)| {
                pick(c).map(|r| Circle::new((i as f64 + offset, r), 5, colour.filled()))
            }))
            .map_err(err)?
            .label(name)
            .legend(move |(x, y)| Circle::new((x + 8, y), 4, colour.filled()));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font(font(11))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.3))
        .draw()
        .map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

/// Writes `stem.png` and `stem.svg` of the stability map.
pub fn stability_map(stem: &Path, title: &str, columns: &[StabilityColumn]) -> Result<()> {
    ensure_font()?;
    let size = (1100, 560);
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    draw_stability(
        BitMapBackend::new(&png, size).into_drawing_area(),
        title,
        columns,
    )
    .with_context(|| format!("drawing {}", png.display()))?;
    draw_stability(
        SVGBackend::new(&svg, size).into_drawing_area(),
        title,
        columns,
    )
    .with_context(|| format!("drawing {}", svg.display()))?;
    Ok(())
}
