//! Figures drawn like the paper's, each written as PNG and SVG.
//!
//! - [`plot_displacements`]: Fig. 1a / 3a, an arrow per particle from its start to its end.
//! - [`plot_snapshot_with_field`]: Fig. 1b / 3b, disks at their true diameter with the
//!   averaged velocity field as short lines.
//! - [`plot_series`]: Fig. 2 / 4, points with error bars for several series.
//!
//! Text uses DejaVu Sans, embedded in the binary and registered with plotters' `ab_glyph`
//! renderer, so the figures build and render on a machine with no fontconfig or freetype.
//! Box figures have equal scales on both axes (in units of d0) so disks stay round.

use crate::cycles::Snapshot;
use crate::displacement::DisplacementSet;
use crate::field::VelocityField;
use msgs::scene::Sides;
use msgs::Scene;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::element::{DashedPathElement, Drawable, PointCollection};
use plotters::prelude::*;
use plotters::style::FontStyle;
use plotters_backend::{BackendCoord, DrawingErrorKind};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// DejaVu Sans (Bitstream Vera licence with public-domain DejaVu changes, see
/// assets/DejaVuSans-LICENSE.txt), the font of every label.
static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
/// The family name the embedded font is registered under.
const FAMILY: &str = "sans-serif";

/// Registers the embedded font once per process; plotters keeps it in a global table.
fn ensure_font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED
        .get_or_init(|| plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    if ok {
        Ok(())
    } else {
        Err(PlotError::Font)
    }
}

/// A figure that could not be written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("the embedded font assets/DejaVuSans.ttf does not parse; rebuild analysis-node with an intact copy")]
    Font,
    #[error("drawing {file} failed: {message}")]
    Draw { file: String, message: String },
    #[error("cannot create the directory of {file}: {source}")]
    Io {
        file: String,
        source: std::io::Error,
    },
    #[error("nothing to plot: {0}")]
    Empty(String),
}

/// The two files of a figure.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FigureFiles {
    pub png: PathBuf,
    pub svg: PathBuf,
}

/// What a box figure needs to know about the box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxGeometry {
    /// L, m.
    pub width: f64,
    /// d0, m: the unit of both axes.
    pub d0: f64,
    pub sides: Sides,
}

impl BoxGeometry {
    pub fn for_scene(scene: &Scene) -> Self {
        BoxGeometry {
            width: scene.width(),
            d0: scene.d0(),
            sides: scene.container.sides,
        }
    }

    fn width_d0(&self) -> f64 {
        self.width / self.d0
    }
}

// Layout of every figure, in pixels.
const TITLE_HEIGHT: u32 = 40;
const MARGIN: u32 = 15;
const RIGHT_MARGIN: u32 = 25;
const X_LABEL_AREA: u32 = 50;
const Y_LABEL_AREA: u32 = 60;
/// Width of a box figure; its height follows from the data at equal scales.
const BOX_FIGURE_WIDTH: u32 = 1000;
/// Box figures taller than this shrink in width instead (a tall narrow box).
const BOX_FIGURE_MAX_HEIGHT: u32 = 2400;
const SERIES_FIGURE_SIZE: (u32, u32) = (900, 650);
const TITLE_SIZE: u32 = 22;
const LABEL_SIZE: u32 = 18;

const PLATE_FILL: RGBColor = RGBColor(205, 205, 205);
const DISK_FILL: RGBColor = RGBColor(200, 218, 240);
const DISK_EDGE: RGBColor = RGBColor(40, 60, 100);
const ARROW: RGBColor = RGBColor(20, 20, 20);
const FIELD_LINE: RGBColor = RGBColor(200, 30, 30);
/// Okabe–Ito colours, distinguishable with the common colour-vision deficiencies.
const PALETTE: [RGBColor; 7] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(0, 0, 0),
];

/// A figure drawn the same way on every backend.
trait Figure {
    fn size(&self) -> (u32, u32);
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String>;
}

fn drawing<E: std::error::Error + Send + Sync>(e: DrawingAreaErrorKind<E>) -> String {
    e.to_string()
}

/// Writes `stem.png` and `stem.svg`.
fn render(figure: &impl Figure, stem: &Path) -> Result<FigureFiles, PlotError> {
    ensure_font()?;
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    if let Some(dir) = png.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| PlotError::Io {
            file: png.display().to_string(),
            source,
        })?;
    }
    let size = figure.size();
    let failed = |file: &Path| {
        let file = file.display().to_string();
        move |message: String| PlotError::Draw { file, message }
    };
    // Drawn under temporary names (same extension, which picks the encoder) and renamed, so
    // a figure on disk is always complete.
    let (png_tmp, svg_tmp) = (
        crate::atomic::temp_path(&png),
        crate::atomic::temp_path(&svg),
    );
    {
        let root = BitMapBackend::new(&png_tmp, size).into_drawing_area();
        figure
            .draw(&root)
            .and_then(|()| root.present().map_err(drawing))
            .map_err(failed(&png))?;
    }
    {
        let root = SVGBackend::new(&svg_tmp, size).into_drawing_area();
        figure
            .draw(&root)
            .and_then(|()| root.present().map_err(drawing))
            .map_err(failed(&svg))?;
    }
    for (tmp, file) in [(&png_tmp, &png), (&svg_tmp, &svg)] {
        std::fs::rename(tmp, file).map_err(|source| PlotError::Io {
            file: file.display().to_string(),
            source,
        })?;
    }
    Ok(FigureFiles { png, svg })
}

fn font(size: u32) -> TextStyle<'static> {
    (FAMILY, size).into_font().color(&BLACK)
}

/// White background, the title on top; returns the area below the title.
fn titled<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
) -> Result<DrawingArea<DB, Shift>, String> {
    root.fill(&WHITE).map_err(drawing)?;
    root.draw_text(
        title,
        &font(TITLE_SIZE),
        (MARGIN as i32 + Y_LABEL_AREA as i32, 10),
    )
    .map_err(drawing)?;
    Ok(root.margin(TITLE_HEIGHT, MARGIN, MARGIN, RIGHT_MARGIN))
}

type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Pixel layout of a box figure with equal scales on both axes.
#[derive(Debug, Clone, Copy, PartialEq)]
struct BoxFrame {
    x: (f64, f64),
    y: (f64, f64),
    size: (u32, u32),
}

impl BoxFrame {
    /// Fits `x` × `y` (in d0) into a figure of fixed width, stretching `y.1` so that one d0
    /// spans the same number of pixels on both axes.
    fn new(x: (f64, f64), y: (f64, f64)) -> BoxFrame {
        let horizontal_overhead = MARGIN + Y_LABEL_AREA + RIGHT_MARGIN;
        let vertical_overhead = TITLE_HEIGHT + X_LABEL_AREA + MARGIN;
        let x_span = (x.1 - x.0).max(1e-9);
        let y_span = (y.1 - y.0).max(1e-9);
        let px_per_d0 = ((BOX_FIGURE_WIDTH - horizontal_overhead) as f64 / x_span)
            .min((BOX_FIGURE_MAX_HEIGHT - vertical_overhead) as f64 / y_span);
        let plot_width = (x_span * px_per_d0).round().max(1.0) as u32;
        let plot_height = (y_span * px_per_d0).ceil().max(1.0) as u32;
        // Exact aspect: the x range fixes the scale, the y range follows the pixel height.
        let scale = plot_width as f64 / x_span;
        BoxFrame {
            x,
            y: (y.0, y.0 + plot_height as f64 / scale),
            size: (
                plot_width + horizontal_overhead,
                plot_height + vertical_overhead,
            ),
        }
    }

    fn chart<'a, DB: DrawingBackend>(
        &self,
        area: &'a DrawingArea<DB, Shift>,
    ) -> Result<Chart<'a, DB>, String> {
        let mut chart = ChartBuilder::on(area)
            .x_label_area_size(X_LABEL_AREA)
            .y_label_area_size(Y_LABEL_AREA)
            .build_cartesian_2d(self.x.0..self.x.1, self.y.0..self.y.1)
            .map_err(drawing)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc("x / d0")
            .y_desc("y / d0")
            .label_style(font(LABEL_SIZE - 2))
            .axis_desc_style(font(LABEL_SIZE))
            .draw()
            .map_err(drawing)?;
        Ok(chart)
    }
}

/// Pixels per d0 of a chart, measured over its whole x range (integer rounding of one d0
/// alone would be off by up to a pixel).
fn pixels_per_d0<DB: DrawingBackend>(chart: &Chart<'_, DB>, x: (f64, f64)) -> f64 {
    let left = chart.backend_coord(&(x.0, 0.0)).0;
    let right = chart.backend_coord(&(x.1, 0.0)).0;
    (right - left) as f64 / (x.1 - x.0)
}

/// Side walls as thick lines, periodic seams as dashed ones.
fn draw_sides<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    geometry: &BoxGeometry,
    y: (f64, f64),
) -> Result<(), String> {
    let l = geometry.width_d0();
    for x in [0.0, l] {
        match geometry.sides {
            Sides::Walls => {
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(x, y.0), (x, y.1)],
                        BLACK.stroke_width(3),
                    )))
                    .map_err(drawing)?;
            }
            Sides::Periodic => {
                chart
                    .draw_series(std::iter::once(DashedPathElement::new(
                        vec![(x, y.0), (x, y.1)],
                        6,
                        6,
                        BLACK.mix(0.5),
                    )))
                    .map_err(drawing)?;
            }
        }
    }
    Ok(())
}

/// The plate as a grey band whose top is the surface a resting disk sits on: a plate acts as
/// a virtual disk of diameter d0 centred on z0 (docs/model.md §2), so disks touch it at z0 + d0/2.
fn draw_plate<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    surface: &[(f64, f64)],
    bottom: f64,
) -> Result<(), String> {
    let mut outline: Vec<(f64, f64)> = surface.to_vec();
    if let (Some(first), Some(last)) = (surface.first(), surface.last()) {
        outline.push((last.0, bottom));
        outline.push((first.0, bottom));
    }
    chart
        .draw_series(std::iter::once(Polygon::new(outline, PLATE_FILL.filled())))
        .map_err(drawing)?;
    chart
        .draw_series(std::iter::once(PathElement::new(
            surface.to_vec(),
            BLACK.stroke_width(2),
        )))
        .map_err(drawing)?;
    Ok(())
}

struct DisplacementFigure<'a> {
    set: &'a DisplacementSet,
    geometry: BoxGeometry,
    title: &'a str,
    frame: BoxFrame,
}

impl Figure for DisplacementFigure<'_> {
    fn size(&self) -> (u32, u32) {
        self.frame.size
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let area = titled(root, self.title)?;
        let mut chart = self.frame.chart(&area)?;
        let l = self.geometry.width_d0();
        let y = self.frame.y;
        draw_plate(&mut chart, &[(0.0, 0.5), (l, 0.5)], y.0)?;
        draw_sides(&mut chart, &self.geometry, y)?;
        let inverse_d0 = 1.0 / self.geometry.d0;
        let style = ARROW.stroke_width(1);
        for d in &self.set.particles {
            let start = (d.x0 * inverse_d0, d.y0 * inverse_d0);
            let end = (start.0 + d.dx * inverse_d0, start.1 + d.dy * inverse_d0);
            chart
                .draw_series(
                    arrow(start, end)
                        .into_iter()
                        .map(|path| PathElement::new(path, style)),
                )
                .map_err(drawing)?;
        }
        Ok(())
    }
}

/// Shaft and head of an arrow in data coordinates (equal scales make the head symmetric).
/// A displacement too short to see is drawn as a small cross so the particle still shows.
fn arrow(start: (f64, f64), end: (f64, f64)) -> Vec<Vec<(f64, f64)>> {
    let (dx, dy) = (end.0 - start.0, end.1 - start.1);
    let length = dx.hypot(dy);
    if length < 0.05 {
        let s = 0.08;
        return vec![
            vec![(start.0 - s, start.1), (start.0 + s, start.1)],
            vec![(start.0, start.1 - s), (start.0, start.1 + s)],
        ];
    }
    let head = (0.4 * length).min(0.35);
    let (ux, uy) = (dx / length, dy / length);
    // Head sides at ±25° from the shaft, pointing back from the tip.
    let (c, s) = (25f64.to_radians().cos(), 25f64.to_radians().sin());
    let left = (
        end.0 - head * (ux * c - uy * s),
        end.1 - head * (uy * c + ux * s),
    );
    let right = (
        end.0 - head * (ux * c + uy * s),
        end.1 - head * (uy * c - ux * s),
    );
    vec![vec![start, end], vec![left, end, right]]
}

/// Fig. 1a / 3a: each particle's unwrapped displacement as an arrow from its start position
/// (wrapped into the box), over a box of width L with the plate at the bottom; axes in d0.
/// Writes `stem.png` and `stem.svg`.
pub fn plot_displacements(
    set: &DisplacementSet,
    geometry: &BoxGeometry,
    title: &str,
    stem: &Path,
) -> Result<FigureFiles, PlotError> {
    if set.particles.is_empty() {
        return Err(PlotError::Empty(
            "the displacement set has no particles".into(),
        ));
    }
    let inverse_d0 = 1.0 / geometry.d0;
    let (mut y_low, mut y_high) = (0.0f64, 1.0f64);
    let (mut x_low, mut x_high) = (0.0f64, geometry.width_d0());
    for d in &set.particles {
        for (x, y) in [(d.x0, d.y0), (d.x0 + d.dx, d.y0 + d.dy)] {
            y_low = y_low.min(y * inverse_d0);
            y_high = y_high.max(y * inverse_d0);
            x_low = x_low.min(x * inverse_d0);
            x_high = x_high.max(x * inverse_d0);
        }
    }
    let frame = BoxFrame::new((x_low - 0.5, x_high + 0.5), (y_low - 1.0, y_high + 1.0));
    render(
        &DisplacementFigure {
            set,
            geometry: *geometry,
            title,
            frame,
        },
        stem,
    )
}

/// How the velocity field of [`plot_snapshot_with_field`] is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FieldStyle {
    /// Bins whose mean occupancy (particle centres per sample) is below this are left out:
    /// their mean rests on a few particles thrown above the bed, which are fast and noisy.
    pub min_occupancy: f64,
    /// The line of the speed at this quantile of the drawn bins spans one bin width
    /// (1.0: the fastest bin does). Below 1 the few fastest bins at the surface no longer
    /// shrink every line in the bulk to a dot.
    pub reference_quantile: f64,
    /// Lines longer than this many bin widths are cut to it (only above the quantile).
    pub max_line_bins: f64,
}

impl Default for FieldStyle {
    fn default() -> Self {
        FieldStyle {
            min_occupancy: 0.25,
            reference_quantile: 0.95,
            max_line_bins: 1.5,
        }
    }
}

struct SnapshotFigure<'a> {
    snapshot: &'a Snapshot,
    field: Option<&'a VelocityField>,
    geometry: BoxGeometry,
    style: FieldStyle,
    title: &'a str,
    frame: BoxFrame,
}

impl Figure for SnapshotFigure<'_> {
    fn size(&self) -> (u32, u32) {
        self.frame.size
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let area = titled(root, self.title)?;
        let mut chart = self.frame.chart(&area)?;
        let d0 = self.geometry.d0;
        let inverse_d0 = 1.0 / d0;
        let l = self.geometry.width_d0();
        let y = self.frame.y;
        // The plate where it was at the snapshot: A(x) varies along x when B ≠ 0.
        let header = &self.snapshot.header;
        let surface: Vec<(f64, f64)> = (0..=200)
            .map(|i| {
                let x = l * i as f64 / 200.0;
                (
                    x,
                    header.plate_height(x * d0, self.geometry.width) * inverse_d0 + 0.5,
                )
            })
            .collect();
        draw_plate(&mut chart, &surface, y.0)?;
        draw_sides(&mut chart, &self.geometry, y)?;
        let px = pixels_per_d0(&chart, self.frame.x);
        let radius = |p: &msgs::ParticleState| 0.5 * p.diameter * inverse_d0 * px;
        let centre = |p: &msgs::ParticleState| (p.x * inverse_d0, p.y * inverse_d0);
        chart
            .draw_series(
                self.snapshot
                    .particles
                    .iter()
                    .map(|p| Circle::new(centre(p), radius(p), DISK_FILL.filled())),
            )
            .map_err(drawing)?;
        chart
            .draw_series(
                self.snapshot
                    .particles
                    .iter()
                    .map(|p| Circle::new(centre(p), radius(p), DISK_EDGE.stroke_width(1))),
            )
            .map_err(drawing)?;
        if let Some(field) = self.field {
            let one_bin = self.draw_field(&mut chart, field)?;
            if one_bin > 0.0 {
                // The scale of the lines, bottom right beside the x axis label: a sample line
                // one bin long, drawn as the field's are (dot at the bin centre), and the speed
                // it stands for. Lines are proportional to the bin's mean velocity.
                let bin_d0 = field.grid.bin_width * inverse_d0;
                let note = format!(
                    "= {:.1} mm/s (a line one bin, {:.2} d0, long)",
                    one_bin * 1e3,
                    bin_d0
                );
                let style = font(LABEL_SIZE - 2);
                let (width, height) = root.estimate_text_size(&note, &style).map_err(drawing)?;
                let x = self.frame.size.0 as i32 - RIGHT_MARGIN as i32 - width as i32;
                let y = self.frame.size.1 as i32 - MARGIN as i32 - height as i32;
                root.draw_text(&note, &style, (x, y)).map_err(drawing)?;
                let length = (px * bin_d0).round().max(2.0) as i32;
                let (x1, ym) = (x - 6, y + height as i32 / 2);
                let x0 = x1 - length;
                root.draw(&PathElement::new(
                    vec![(x0, ym), (x1, ym)],
                    FIELD_LINE.stroke_width(2),
                ))
                .map_err(drawing)?;
                root.draw(&Circle::new((x0, ym), 2, FIELD_LINE.filled()))
                    .map_err(drawing)?;
            }
        }
        Ok(())
    }
}

impl SnapshotFigure<'_> {
    /// Draws the field lines; returns the speed drawn as one bin width (0 if none is drawn).
    fn draw_field<DB: DrawingBackend>(
        &self,
        chart: &mut Chart<'_, DB>,
        field: &VelocityField,
    ) -> Result<f64, String> {
        let inverse_d0 = 1.0 / self.geometry.d0;
        let shown: Vec<_> = field
            .bins()
            .filter(|b| b.occupancy >= self.style.min_occupancy)
            .filter_map(|b| b.velocity.map(|v| (b, v)))
            .collect();
        let mut speeds: Vec<f64> = shown.iter().map(|(_, v)| v.0.hypot(v.1)).collect();
        speeds.sort_by(f64::total_cmp);
        let Some(&reference) = speeds
            .get(
                ((speeds.len() as f64 - 1.0) * self.style.reference_quantile.clamp(0.0, 1.0))
                    .round() as usize,
            )
            .filter(|&&v| v > 0.0)
        else {
            return Ok(0.0);
        };
        let bin = field.grid.bin_width * inverse_d0;
        let scale = bin / reference;
        let longest = self.style.max_line_bins * bin;
        let line = FIELD_LINE.stroke_width(2);
        chart
            .draw_series(shown.iter().map(|(b, v)| {
                let from = (b.x * inverse_d0, b.y * inverse_d0);
                let (mut dx, mut dy) = (v.0 * scale, v.1 * scale);
                let length = dx.hypot(dy);
                if length > longest {
                    dx *= longest / length;
                    dy *= longest / length;
                }
                PathElement::new(vec![from, (from.0 + dx, from.1 + dy)], line)
            }))
            .map_err(drawing)?;
        // A dot marks where each line starts, so its direction reads without arrowheads.
        chart
            .draw_series(shown.iter().map(|(b, _)| {
                Circle::new((b.x * inverse_d0, b.y * inverse_d0), 2, FIELD_LINE.filled())
            }))
            .map_err(drawing)?;
        Ok(reference)
    }
}

/// Fig. 1b / 3b: the disks at their true diameter (filled light, outlined) and, if given, the
/// averaged velocity field as a line from each bin centre (one bin width for the speed at
/// `style.reference_quantile`, see [`FieldStyle`]); the plate at its height at the snapshot;
/// axes in d0.
/// Writes `stem.png` and `stem.svg`.
pub fn plot_snapshot_with_field(
    snapshot: &Snapshot,
    field: Option<&VelocityField>,
    geometry: &BoxGeometry,
    style: &FieldStyle,
    title: &str,
    stem: &Path,
) -> Result<FigureFiles, PlotError> {
    if snapshot.particles.is_empty() {
        return Err(PlotError::Empty("the snapshot has no particles".into()));
    }
    let inverse_d0 = 1.0 / geometry.d0;
    let lowest_plate =
        snapshot.header.amplitude * (1.0 + snapshot.header.modulation.abs()) * inverse_d0;
    let mut y_low = 0.5 - lowest_plate;
    let mut y_high = 1.0f64;
    for p in &snapshot.particles {
        let r = 0.5 * p.diameter * inverse_d0;
        y_low = y_low.min(p.y * inverse_d0 - r);
        y_high = y_high.max(p.y * inverse_d0 + r);
    }
    let frame = BoxFrame::new(
        (-0.5, geometry.width_d0() + 0.5),
        (y_low - 0.5, y_high + 1.0),
    );
    render(
        &SnapshotFigure {
            snapshot,
            field,
            geometry: *geometry,
            style: *style,
            title,
            frame,
        },
        stem,
    )
}

/// How a series is marked (the paper's Fig. 2 uses +, *, ×, ○, ◇).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Marker {
    Plus,
    Cross,
    Circle,
    Square,
    Triangle,
    Diamond,
}

/// One point; `error` is the half-height of its error bar.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeriesPoint {
    pub x: f64,
    pub y: f64,
    pub error: Option<f64>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// The legend entry (empty: none).
    pub label: String,
    pub points: Vec<SeriesPoint>,
    /// `None`: no markers (a fit line).
    pub marker: Option<Marker>,
    /// Connect the points in order.
    pub line: bool,
}

impl Series {
    /// One quantity of many runs against another, e.g. v1 against f for one A0 (Fig. 2):
    /// `Series::from_summaries("v1, A0 = 0.5 d0", &runs, |s| s.frequency_hz,
    /// |s| (s.v1_mm_s, s.v1_stderr_mm_s), Some(Marker::Cross))`. Runs without the quantity
    /// are left out; the points are sorted by x and not connected.
    pub fn from_summaries(
        label: &str,
        summaries: &[crate::Summary],
        x: impl Fn(&crate::Summary) -> f64,
        y: impl Fn(&crate::Summary) -> (Option<f64>, Option<f64>),
        marker: Option<Marker>,
    ) -> Series {
        let mut points: Vec<SeriesPoint> = summaries
            .iter()
            .filter_map(|s| {
                let (mean, error) = y(s);
                mean.map(|y| SeriesPoint { x: x(s), y, error })
            })
            .collect();
        points.sort_by(|a, b| a.x.total_cmp(&b.x));
        Series {
            label: label.to_string(),
            points,
            marker,
            line: false,
        }
    }
}

/// A plot of several series against one x axis, e.g. v1 and v2 against f for three A0
/// (Fig. 2) or ⟨E⟩ against γ (Fig. 4).
#[derive(Debug, Clone, PartialEq)]
pub struct SeriesPlot {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
}

struct SeriesFigure<'a> {
    plot: &'a SeriesPlot,
    x: (f64, f64),
    y: (f64, f64),
}

impl Figure for SeriesFigure<'_> {
    fn size(&self) -> (u32, u32) {
        SERIES_FIGURE_SIZE
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let area = titled(root, &self.plot.title)?;
        let mut chart = ChartBuilder::on(&area)
            .x_label_area_size(X_LABEL_AREA)
            .y_label_area_size(Y_LABEL_AREA + 10)
            .build_cartesian_2d(self.x.0..self.x.1, self.y.0..self.y.1)
            .map_err(drawing)?;
        chart
            .configure_mesh()
            .light_line_style(BLACK.mix(0.05))
            .bold_line_style(BLACK.mix(0.15))
            .x_desc(self.plot.x_label.as_str())
            .y_desc(self.plot.y_label.as_str())
            .label_style(font(LABEL_SIZE - 2))
            .axis_desc_style(font(LABEL_SIZE))
            .draw()
            .map_err(drawing)?;
        if self.y.0 < 0.0 && self.y.1 > 0.0 {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(self.x.0, 0.0), (self.x.1, 0.0)],
                    BLACK.mix(0.6),
                )))
                .map_err(drawing)?;
        }
        let mut labelled = false;
        for (k, series) in self.plot.series.iter().enumerate() {
            let colour = PALETTE[k % PALETTE.len()];
            let stroke = colour.stroke_width(2);
            let points = || {
                series
                    .points
                    .iter()
                    .filter(|p| p.x.is_finite() && p.y.is_finite())
            };
            chart
                .draw_series(points().filter_map(|p| {
                    p.error.filter(|e| e.is_finite()).map(|e| ErrorBarGlyph {
                        ends: [(p.x, p.y - e), (p.x, p.y + e)],
                        colour,
                    })
                }))
                .map_err(drawing)?;
            if series.line {
                let drawn = chart
                    .draw_series(LineSeries::new(points().map(|p| (p.x, p.y)), stroke))
                    .map_err(drawing)?;
                // The legend entry goes with the markers when there are any.
                if series.marker.is_none() && !series.label.is_empty() {
                    drawn
                        .label(series.label.as_str())
                        .legend(move |(x, y)| LegendGlyph::new((x, y), true, None, colour));
                    labelled = true;
                }
            }
            if let Some(marker) = series.marker {
                let drawn = chart
                    .draw_series(points().map(|p| marker_element((p.x, p.y), marker, colour)))
                    .map_err(drawing)?;
                if !series.label.is_empty() {
                    let line = series.line;
                    drawn
                        .label(series.label.as_str())
                        .legend(move |(x, y)| LegendGlyph::new((x, y), line, Some(marker), colour));
                    labelled = true;
                }
            }
        }
        if labelled {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .label_font(font(LABEL_SIZE - 2))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK.mix(0.4))
                .draw()
                .map_err(drawing)?;
        }
        Ok(())
    }
}

/// The marker glyph as paths in pixel offsets around its point, about 12 px across. Markers
/// are open outlines, as in the paper's figures, so that overlapping points stay readable.
fn marker_paths(marker: Marker) -> Vec<Vec<(i32, i32)>> {
    let s = 6;
    match marker {
        Marker::Plus => vec![vec![(-s, 0), (s, 0)], vec![(0, -s), (0, s)]],
        Marker::Cross => vec![vec![(-s, -s), (s, s)], vec![(-s, s), (s, -s)]],
        Marker::Circle => vec![(0..=16)
            .map(|i| {
                let a = std::f64::consts::TAU * i as f64 / 16.0;
                (
                    (s as f64 * a.cos()).round() as i32,
                    (s as f64 * a.sin()).round() as i32,
                )
            })
            .collect()],
        Marker::Square => vec![vec![(-s, -s), (s, -s), (s, s), (-s, s), (-s, -s)]],
        Marker::Triangle => vec![vec![(0, -s), (s, s), (-s, s), (0, -s)]],
        Marker::Diamond => vec![vec![(0, -s), (s, 0), (0, s), (-s, 0), (0, -s)]],
    }
}

fn marker_element(at: (f64, f64), marker: Marker, colour: RGBColor) -> MarkerGlyph<(f64, f64)> {
    MarkerGlyph { at, marker, colour }
}

/// An element drawn in pixel offsets around one point of any coordinate type.
struct MarkerGlyph<C> {
    at: C,
    marker: Marker,
    colour: RGBColor,
}

impl<'a, C> PointCollection<'a, C> for &'a MarkerGlyph<C> {
    type Point = &'a C;
    type IntoIter = std::iter::Once<&'a C>;
    fn point_iter(self) -> Self::IntoIter {
        std::iter::once(&self.at)
    }
}

impl<C, DB: DrawingBackend> Drawable<DB> for MarkerGlyph<C> {
    fn draw<I: Iterator<Item = BackendCoord>>(
        &self,
        mut points: I,
        backend: &mut DB,
        _: (u32, u32),
    ) -> Result<(), DrawingErrorKind<DB::ErrorType>> {
        match points.next() {
            Some(centre) => draw_marker(backend, centre, self.marker, self.colour),
            None => Ok(()),
        }
    }
}

fn draw_marker<DB: DrawingBackend>(
    backend: &mut DB,
    centre: BackendCoord,
    marker: Marker,
    colour: RGBColor,
) -> Result<(), DrawingErrorKind<DB::ErrorType>> {
    let paths = marker_paths(marker);
    let style = colour.stroke_width(2);
    for path in paths {
        backend.draw_path(
            path.into_iter()
                .map(|(dx, dy)| (centre.0 + dx, centre.1 + dy)),
            &style,
        )?;
    }
    Ok(())
}

/// A vertical error bar with caps, and no tick at the mean (the marker shows it).
struct ErrorBarGlyph<C> {
    ends: [C; 2],
    colour: RGBColor,
}

impl<'a, C> PointCollection<'a, C> for &'a ErrorBarGlyph<C> {
    type Point = &'a C;
    type IntoIter = std::slice::Iter<'a, C>;
    fn point_iter(self) -> Self::IntoIter {
        self.ends.iter()
    }
}

impl<C, DB: DrawingBackend> Drawable<DB> for ErrorBarGlyph<C> {
    fn draw<I: Iterator<Item = BackendCoord>>(
        &self,
        mut points: I,
        backend: &mut DB,
        _: (u32, u32),
    ) -> Result<(), DrawingErrorKind<DB::ErrorType>> {
        let (Some(low), Some(high)) = (points.next(), points.next()) else {
            return Ok(());
        };
        let style = self.colour.stroke_width(1);
        let cap = 4;
        backend.draw_path([low, high], &style)?;
        for end in [low, high] {
            backend.draw_path([(end.0 - cap, end.1), (end.0 + cap, end.1)], &style)?;
        }
        Ok(())
    }
}

/// A legend entry: a short line and/or a marker, in pixel coordinates.
struct LegendGlyph {
    at: BackendCoord,
    line: bool,
    marker: Option<Marker>,
    colour: RGBColor,
}

impl LegendGlyph {
    fn new(at: BackendCoord, line: bool, marker: Option<Marker>, colour: RGBColor) -> Self {
        LegendGlyph {
            at,
            line,
            marker,
            colour,
        }
    }
}

impl<'a> PointCollection<'a, BackendCoord> for &'a LegendGlyph {
    type Point = &'a BackendCoord;
    type IntoIter = std::iter::Once<&'a BackendCoord>;
    fn point_iter(self) -> Self::IntoIter {
        std::iter::once(&self.at)
    }
}

impl<DB: DrawingBackend> Drawable<DB> for LegendGlyph {
    fn draw<I: Iterator<Item = BackendCoord>>(
        &self,
        mut points: I,
        backend: &mut DB,
        _: (u32, u32),
    ) -> Result<(), DrawingErrorKind<DB::ErrorType>> {
        let Some(centre) = points.next() else {
            return Ok(());
        };
        if self.line {
            backend.draw_path(
                [(centre.0 - 12, centre.1), (centre.0 + 12, centre.1)],
                &self.colour.stroke_width(2),
            )?;
        }
        if let Some(marker) = self.marker {
            draw_marker(backend, centre, marker, self.colour)?;
        }
        Ok(())
    }
}

/// Data range padded by 5 % (or ±1 around a single value), over finite values only.
fn padded_range(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let (low, high) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if !low.is_finite() {
        return None;
    }
    let pad = if high > low {
        0.05 * (high - low)
    } else {
        low.abs().max(1.0) * 0.1
    };
    Some((low - pad, high + pad))
}

/// Fig. 2 / Fig. 4 style: every series as markers (and/or a line) with vertical error bars,
/// a legend of the labelled series, the y = 0 line when the range spans it.
/// Writes `stem.png` and `stem.svg`.
pub fn plot_series(plot: &SeriesPlot, stem: &Path) -> Result<FigureFiles, PlotError> {
    let all = || plot.series.iter().flat_map(|s| s.points.iter());
    let x = padded_range(all().map(|p| p.x))
        .ok_or_else(|| PlotError::Empty(format!("`{}` has no finite point", plot.title)))?;
    let y = padded_range(all().flat_map(|p| {
        let e = p.error.filter(|e| e.is_finite()).unwrap_or(0.0);
        [p.y - e, p.y + e]
    }))
    .expect("a finite x implies a finite point");
    render(&SeriesFigure { plot, x, y }, stem)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::field::FieldGrid;
    use crate::test_support::{cells, snapshot};
    use msgs::{ParticleState, StepHeader};

    fn out_dir(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("analysis-node-plot-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// Decodes the PNG and checks it is a real image of the announced size with dark
    /// (text or line) pixels in the title band, which proves the embedded font rendered.
    fn check_png(path: &Path, size: (u32, u32)) -> image::RgbImage {
        let bytes = std::fs::read(path).unwrap();
        assert_eq!(
            &bytes[..8],
            b"\x89PNG\r\n\x1a\n",
            "{} is not a PNG",
            path.display()
        );
        let img = image::load_from_memory(&bytes).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), size);
        let dark_in_title = (0..img.width())
            .flat_map(|x| (0..TITLE_HEIGHT).map(move |y| (x, y)))
            .filter(|&(x, y)| img.get_pixel(x, y).0.iter().all(|&c| c < 100))
            .count();
        assert!(
            dark_in_title > 50,
            "title text missing ({dark_in_title} dark pixels)"
        );
        img
    }

    fn check_svg(path: &Path, title: &str) {
        let text = std::fs::read_to_string(path).unwrap();
        assert!(text.starts_with("<svg"), "{}", &text[..text.len().min(80)]);
        assert!(text.contains(title), "the title is in the SVG text");
        assert!(text.trim_end().ends_with("</svg>"));
    }

    #[test]
    fn displacement_figure_is_written_as_png_and_svg() {
        let d0 = 1e-3;
        let geometry = BoxGeometry {
            width: 20.0 * d0,
            d0,
            sides: Sides::Periodic,
        };
        let dir = out_dir("displacements");
        let title = "Fig. 1a: displacements over 15 cycles";
        let files = plot_displacements(&cells(d0), &geometry, title, &dir.join("fig1a")).unwrap();
        assert_eq!(files.png, dir.join("fig1a.png"));
        let img = check_png(&files.png, image::image_dimensions(&files.png).unwrap());
        // Equal scales: the figure is wider than tall for a 20 d0 × ~12 d0 bed.
        assert!(img.width() == BOX_FIGURE_WIDTH && img.height() < img.width());
        check_svg(&files.svg, title);
        let svg = std::fs::read_to_string(&files.svg).unwrap();
        assert!(
            svg.matches("<polyline").count() >= 400,
            "an arrow has a shaft and a head per particle"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn box_frame_keeps_equal_scales() {
        let f = BoxFrame::new((-0.5, 20.5), (-1.0, 11.0));
        let plot_w = f.size.0 - MARGIN - Y_LABEL_AREA - RIGHT_MARGIN;
        let plot_h = f.size.1 - TITLE_HEIGHT - X_LABEL_AREA - MARGIN;
        let sx = plot_w as f64 / (f.x.1 - f.x.0);
        let sy = plot_h as f64 / (f.y.1 - f.y.0);
        assert!((sx - sy).abs() < 1e-9, "{sx} vs {sy}");
        assert!(f.y.1 >= 11.0);
        // A tall narrow box is capped in height.
        let tall = BoxFrame::new((0.0, 5.0), (0.0, 500.0));
        assert!(tall.size.1 <= BOX_FIGURE_MAX_HEIGHT && tall.size.0 < BOX_FIGURE_WIDTH);
    }

    #[test]
    fn snapshot_figure_draws_disks_and_field_lines() {
        let d0 = 1e-3;
        let geometry = BoxGeometry {
            width: 20.0 * d0,
            d0,
            sides: Sides::Walls,
        };
        let grid = FieldGrid {
            nx: 20,
            ny: 12,
            bin_width: d0,
            bin_height: d0,
            y_origin: -0.75 * d0,
        };
        let mut field = VelocityField::new(grid);
        let mut moving = snapshot(d0).particles;
        for p in &mut moving {
            let phase = std::f64::consts::TAU * p.x / (20.0 * d0);
            p.vx = 0.01 * phase.sin();
            p.vy = -0.01 * phase.cos();
        }
        field.accumulate(&moving);
        let dir = out_dir("snapshot");
        let title = "Fig. 1b: snapshot and mean velocities";
        let snap = snapshot(d0);
        let files = plot_snapshot_with_field(
            &snap,
            Some(&field),
            &geometry,
            &FieldStyle::default(),
            title,
            &dir.join("fig1b"),
        )
        .unwrap();
        let img = check_png(&files.png, image::image_dimensions(&files.png).unwrap());
        // Disk fill and field-line colours are both present.
        let has = |c: RGBColor| img.pixels().any(|p| p.0 == [c.0, c.1, c.2]);
        assert!(has(DISK_FILL), "disks are filled");
        assert!(has(FIELD_LINE), "field lines are drawn");
        check_svg(&files.svg, title);
        let svg = std::fs::read_to_string(&files.svg).unwrap();
        assert!(
            svg.matches("<circle").count() >= 400,
            "each disk is filled and outlined"
        );
        // Without a field only the disks are drawn.
        let files = plot_snapshot_with_field(
            &snap,
            None,
            &geometry,
            &FieldStyle::default(),
            title,
            &dir.join("plain"),
        )
        .unwrap();
        let img = check_png(&files.png, image::image_dimensions(&files.png).unwrap());
        assert!(!img
            .pixels()
            .any(|p| p.0 == [FIELD_LINE.0, FIELD_LINE.1, FIELD_LINE.2]));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn disks_are_drawn_at_their_true_diameter() {
        // One disk of 4 d0 in a 20 d0 box: its filled width in pixels is 4 d0 at the scale.
        let d0 = 1e-3;
        let geometry = BoxGeometry {
            width: 20.0 * d0,
            d0,
            sides: Sides::Periodic,
        };
        let header = StepHeader::default();
        let snap = Snapshot {
            header,
            particles: vec![ParticleState {
                x: 10.0 * d0,
                y: 3.0 * d0,
                diameter: 4.0 * d0,
                ..Default::default()
            }],
        };
        let dir = out_dir("diameter");
        let files = plot_snapshot_with_field(
            &snap,
            None,
            &geometry,
            &FieldStyle::default(),
            "one disk",
            &dir.join("disk"),
        )
        .unwrap();
        let img = image::open(&files.png).unwrap().to_rgb8();
        let frame = BoxFrame::new((-0.5, 20.5), (0.0, 1.0));
        let px_per_d0 = (frame.size.0 - MARGIN - Y_LABEL_AREA - RIGHT_MARGIN) as f64 / 21.0;
        let widest_row = (0..img.height())
            .map(|y| {
                (0..img.width())
                    .filter(|&x| img.get_pixel(x, y).0 == [DISK_FILL.0, DISK_FILL.1, DISK_FILL.2])
                    .count()
            })
            .max()
            .unwrap();
        let expected = 4.0 * px_per_d0;
        assert!(
            (widest_row as f64 - expected).abs() < 4.0,
            "disk is {widest_row} px wide, expected {expected:.1}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn series_figure_has_error_bars_and_a_legend() {
        let v = |f: f64, a: f64| 10.0 * a * (-(f - 60.0f64).powi(2) / 400.0).exp();
        let series = |label: &str, a: f64, sign: f64, marker| Series {
            label: label.into(),
            points: (2..=10)
                .map(|k| k as f64 * 10.0)
                .map(|f| SeriesPoint {
                    x: f,
                    y: sign * v(f, a),
                    error: Some(0.3 + 0.1 * a),
                })
                .collect(),
            marker: Some(marker),
            line: true,
        };
        let plot = SeriesPlot {
            title: "Fig. 2: v1 and v2 against f".into(),
            x_label: "f / Hz".into(),
            y_label: "v / (mm/s)".into(),
            series: vec![
                series("v1, A0 = 0.7 d0", 0.7, 1.0, Marker::Plus),
                series("v2, A0 = 0.7 d0", 0.7, -1.0, Marker::Cross),
                series("v1, A0 = 0.5 d0", 0.5, 1.0, Marker::Circle),
                series("v2, A0 = 0.5 d0", 0.5, -1.0, Marker::Diamond),
                Series {
                    label: "fit".into(),
                    points: vec![
                        SeriesPoint {
                            x: 20.0,
                            y: 1.0,
                            error: None,
                        },
                        SeriesPoint {
                            x: 100.0,
                            y: 2.0,
                            error: None,
                        },
                    ],
                    marker: None,
                    line: true,
                },
            ],
        };
        let dir = out_dir("series");
        let files = plot_series(&plot, &dir.join("fig2")).unwrap();
        check_png(&files.png, SERIES_FIGURE_SIZE);
        check_svg(&files.svg, "Fig. 2");
        let svg = std::fs::read_to_string(&files.svg).unwrap();
        assert!(
            svg.contains("v2, A0 = 0.5 d0") && svg.contains("fit"),
            "legend entries"
        );
        assert!(
            svg.contains("f / Hz") && svg.contains("v / (mm/s)"),
            "axis labels"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn series_from_summaries_sorts_and_skips_missing_values() {
        let summary = |f: f64, v1: Option<f64>| {
            let mut s: crate::Summary = serde_json::from_str(EMPTY_SUMMARY).unwrap();
            s.frequency_hz = f;
            s.v1_mm_s = v1;
            s.v1_stderr_mm_s = v1.map(|_| 0.5);
            s
        };
        let runs = [
            summary(60.0, Some(6.0)),
            summary(20.0, Some(1.0)),
            summary(40.0, None),
        ];
        let series = Series::from_summaries(
            "v1",
            &runs,
            |s| s.frequency_hz,
            |s| (s.v1_mm_s, s.v1_stderr_mm_s),
            Some(Marker::Plus),
        );
        assert_eq!(
            series.points,
            [
                SeriesPoint {
                    x: 20.0,
                    y: 1.0,
                    error: Some(0.5)
                },
                SeriesPoint {
                    x: 60.0,
                    y: 6.0,
                    error: Some(0.5)
                }
            ]
        );
    }

    /// A summary with nothing measured, as JSON.
    const EMPTY_SUMMARY: &str = r#"{"scene_id":1,"epoch":0,"drive_revision":0,"frequency_hz":50.0,
        "amplitude_d0":0.5,"modulation":0.5,"drive_strength":null,"relax_cycles":0,"measure_cycles":0,
        "cycles_measured":0,"samples":0,"samples_lost":0,"drive_mismatched_samples":0,"first_step":null,
        "last_step":null,"done":false,"v1_mm_s":null,"v1_stderr_mm_s":null,"v2_mm_s":null,
        "v2_stderr_mm_s":null,"v1_minus_v2_mm_s":null,"v1_minus_v2_stderr_mm_s":null,
        "v1_lagrangian_mm_s":null,"v1_lagrangian_stderr_mm_s":null,"v2_lagrangian_mm_s":null,
        "v2_lagrangian_stderr_mm_s":null,"kinetic_energy_mean":null,"kinetic_energy_stderr":null,
        "centre_particles_mean":null,"edge_particles_mean":null,"displacement_cycles":null,
        "field_samples":0,"field_cycles":0}"#;

    #[test]
    fn empty_inputs_are_refused_with_a_reason() {
        let plot = SeriesPlot {
            title: "nothing".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            series: vec![],
        };
        let e = plot_series(&plot, Path::new("/nonexistent/never")).unwrap_err();
        assert!(matches!(e, PlotError::Empty(_)), "{e}");
        let geometry = BoxGeometry {
            width: 1.0,
            d0: 0.1,
            sides: Sides::Walls,
        };
        let set = DisplacementSet {
            cycles: 0,
            start_step: 0,
            end_step: 0,
            duration: 0.0,
            particles: vec![],
        };
        assert!(matches!(
            plot_displacements(&set, &geometry, "t", Path::new("x")),
            Err(PlotError::Empty(_))
        ));
    }
}
