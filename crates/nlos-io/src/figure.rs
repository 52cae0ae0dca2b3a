//! Figures a person can read: every PNG `nlos` writes for looking at has a title, axes
//! with their quantity and unit, and (for a colour-mapped image) a colour bar naming what
//! the colours mean.
//!
//! The types make the readable parts compulsory: a [`HeatMap`] cannot be built without a
//! non-empty title, two [`Axis`] (quantity, [`Unit`], physical extent) and a [`ColourBar`]
//! (quantity, [`Scale`], range); an [`RgbFigure`] (colours that code a vector, e.g. surface
//! normals) replaces the colour bar by a [`ColourKey`] sentence; a [`LineFigure`] (stacked
//! panels of series, with a legend) and a [`PanelGrid`] (a grid of heat maps sharing axes
//! and one colour bar, with row and column headers) complete the set.
//!
//! Drawing is by [`plotters`] 0.3.7, chosen on evidence: the widely used pure-Rust plotting
//! crate that draws axes, ticks, rotated labels and legends into an in-memory RGB buffer
//! (the alternatives draw SVG only, e.g. poloto, or through a JavaScript engine, e.g.
//! charming), and with `default-features = false` and only `bitmap_backend`, `ab_glyph`,
//! `line_series` and `point_series` it adds seven small crates (plotters, plotters-backend,
//! plotters-bitmap, ab_glyph, ab_glyph_rasterizer, owned_ttf_parser, ttf-parser; no `image`,
//! no font-kit/fontconfig, no SVG); building that stack from scratch took 30 CPU-seconds
//! (51 s wall on the shared 2-core machine, one job), and the bundled font adds 760 KB
//! to each binary that draws. The PNG encoding stays this crate's own
//! (`png`, written atomically like every output), so plotters' `image` encoder is not built.
//!
//! Text renders identically on any machine: the font is DejaVu Sans, bundled with
//! `include_bytes!` (its licence, `fonts/DejaVuSans-LICENSE.txt`, beside it) and registered
//! with plotters' `register_font`; there is no system font lookup. (plotters' ab_glyph
//! path places glyphs to whole pixels, so at tick-label sizes a decimal point can sit a
//! pixel high.)

use crate::image::{normalise, viridis, PngOptions, Scale};
use crate::IoError;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{register_font, FontStyle};
use std::path::Path;
use std::sync::Once;

const FONT: &[u8] = include_bytes!("../fonts/DejaVuSans.ttf");
const FAMILY: &str = "sans-serif";

/// Background of every figure.
pub const BACKGROUND: [u8; 3] = [255, 255, 255];
/// Colour of pixels that hold no value (NaN), named in the colour bar's note.
pub const NO_DATA: [u8; 3] = [190, 190, 190];

/// Height of the title band at the top of every figure (px).
pub const TITLE_BAND: u32 = 36;

fn register() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The font is a constant of this crate: parsing it cannot fail at run time
        // unless the file in the repository is damaged, which the tests would show.
        let _ = register_font(FAMILY, FontStyle::Normal, FONT);
    });
}

/// Why a figure could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FigureError {
    #[error("a figure needs a non-empty {0}")]
    Empty(&'static str),
    #[error("{what}: {detail}")]
    Invalid { what: &'static str, detail: String },
    #[error("drawing the figure: {0}")]
    Draw(String),
}

impl From<FigureError> for IoError {
    fn from(e: FigureError) -> Self {
        IoError::Image {
            path: Default::default(),
            detail: e.to_string(),
        }
    }
}

fn non_empty(s: &str, what: &'static str) -> Result<String, FigureError> {
    let t = s.trim();
    if t.is_empty() {
        Err(FigureError::Empty(what))
    } else {
        Ok(t.to_string())
    }
}

/// The unit of an axis; part of its label.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Unit {
    Metre,
    Picosecond,
    Nanosecond,
    /// A count of scan points (index along a scan).
    ScanIndex,
    Degree,
    /// A pure number (e.g. a coordinate of an equal-area map of directions).
    Dimensionless,
}

impl Unit {
    pub fn symbol(self) -> &'static str {
        match self {
            Unit::Metre => "m",
            Unit::Picosecond => "ps",
            Unit::Nanosecond => "ns",
            Unit::ScanIndex => "scan index",
            Unit::Degree => "°",
            Unit::Dimensionless => "dimensionless",
        }
    }

    /// Picoseconds or nanoseconds for a time span of `span_ps`, and the factor from ps.
    pub fn time_for_span(span_ps: f64) -> (Unit, f64) {
        if span_ps.abs() < 2000.0 {
            (Unit::Picosecond, 1.0)
        } else {
            (Unit::Nanosecond, 1e-3)
        }
    }
}

/// An axis: the quantity it shows, its unit and the values at its two ends (for a
/// heat map's x axis the left and right edges of the image, for its y axis the bottom and
/// top edges; either may be the larger, so time can run downwards).
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    quantity: String,
    unit: Unit,
    from: f64,
    to: f64,
}

impl Axis {
    pub fn new(quantity: &str, unit: Unit, from: f64, to: f64) -> Result<Self, FigureError> {
        let quantity = non_empty(quantity, "axis quantity")?;
        if !(from.is_finite() && to.is_finite()) || from == to {
            return Err(FigureError::Invalid {
                what: "axis extent",
                detail: format!("{quantity}: need two different finite ends, got {from}, {to}"),
            });
        }
        Ok(Self {
            quantity,
            unit,
            from,
            to,
        })
    }

    /// The label drawn beside the axis: `quantity (unit)`.
    pub fn label(&self) -> String {
        format!("{} ({})", self.quantity, self.unit.symbol())
    }

    pub fn ends(&self) -> (f64, f64) {
        (self.from, self.to)
    }

    /// Widens a zero-length data range so that it can be an axis.
    fn padded(lo: f64, hi: f64) -> (f64, f64) {
        if hi > lo {
            (lo, hi)
        } else {
            let d = lo.abs().max(1.0) * 0.5;
            (lo - d, hi + d)
        }
    }
}

/// What the colours of a heat map mean: the quantity (with its unit, e.g. "counts",
/// "residual (σ)", "depth (m)"), how values map to the colour map and over which range
/// (`None`: the finite min / max of the data).
#[derive(Debug, Clone, PartialEq)]
pub struct ColourBar {
    label: String,
    scale: Scale,
    range: Option<(f64, f64)>,
}

impl ColourBar {
    pub fn new(label: &str, scale: Scale, range: Option<(f64, f64)>) -> Result<Self, FigureError> {
        let label = non_empty(label, "colour-bar label")?;
        if let Some((a, b)) = range {
            if !(a.is_finite() && b.is_finite() && b > a) {
                return Err(FigureError::Invalid {
                    what: "colour-bar range",
                    detail: format!("{label}: need finite lo < hi, got {a}, {b}"),
                });
            }
        }
        if let Scale::Log { floor } = scale {
            if !(floor > 0.0 && floor < 1.0) {
                return Err(FigureError::Invalid {
                    what: "colour-bar log floor",
                    detail: format!("{label}: need 0 < floor < 1, got {floor}"),
                });
            }
        }
        Ok(Self {
            label,
            scale,
            range,
        })
    }

    /// Linear over `[lo, hi]` (or the data's min / max).
    pub fn linear(label: &str, range: Option<(f64, f64)>) -> Result<Self, FigureError> {
        Self::new(label, Scale::Linear, range)
    }

    /// Linear over `[−m, m]` with zero at the middle of the colour map (signed residuals).
    pub fn symmetric(label: &str, m: f64) -> Result<Self, FigureError> {
        let m = if m.is_finite() && m > 0.0 { m } else { 1.0 };
        Self::new(label, Scale::Linear, Some((-m, m)))
    }

    pub fn label(&self) -> &str {
        &self.label
    }

    /// The range the colours span for `values`.
    fn resolve(&self, values: &[f64]) -> (f64, f64) {
        if let Some(r) = self.range {
            return r;
        }
        let (lo, hi) = values
            .iter()
            .filter(|v| v.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        if !lo.is_finite() {
            return (0.0, 1.0);
        }
        Axis::padded(lo, hi)
    }
}

/// A sentence that stands in for a colour bar where colours code something other than
/// a scalar (e.g. "colour = normal: R = x, G = y, B = z, each (n + 1)/2").
#[derive(Debug, Clone, PartialEq)]
pub struct ColourKey(String);

impl ColourKey {
    pub fn new(text: &str) -> Result<Self, FigureError> {
        non_empty(text, "colour key").map(Self)
    }
}

/// Row-major values, row 0 at the top.
#[derive(Debug, Clone, PartialEq)]
struct Raster {
    width: usize,
    height: usize,
    values: Vec<f64>,
}

impl Raster {
    fn new(width: usize, height: usize, values: Vec<f64>) -> Result<Self, FigureError> {
        if width == 0 || height == 0 || width.checked_mul(height) != Some(values.len()) {
            return Err(FigureError::Invalid {
                what: "image",
                detail: format!(
                    "{width}x{height} image needs {} values, got {}",
                    width.saturating_mul(height),
                    values.len()
                ),
            });
        }
        Ok(Self {
            width,
            height,
            values,
        })
    }

    /// The plotting area for this raster: the long side between 400 and 800 px (the
    /// raster's own long side when it lies between), the aspect ratio the raster's,
    /// clamped to [1/2, 2].
    fn plot_size(&self) -> (u32, u32) {
        let long = self.width.max(self.height).clamp(400, 800) as f64;
        let aspect = (self.width as f64 / self.height as f64).clamp(0.5, 2.0);
        if aspect >= 1.0 {
            (long as u32, (long / aspect).round() as u32)
        } else {
            ((long * aspect).round() as u32, long as u32)
        }
    }

    /// The value under plot pixel `(px, py)` of a `pw × ph` area: the mean of the finite
    /// raster values the pixel covers (nearest value when enlarging), NaN if none.
    fn sample(&self, px: u32, py: u32, pw: u32, ph: u32) -> f64 {
        let span = |p: u32, n: usize, pn: u32| {
            let a = (p as usize * n) / pn as usize;
            let b = ((p as usize + 1) * n).div_ceil(pn as usize).max(a + 1);
            (a.min(n - 1), b.min(n))
        };
        let (x0, x1) = span(px, self.width, pw);
        let (y0, y1) = span(py, self.height, ph);
        let (mut s, mut c) = (0.0, 0usize);
        for y in y0..y1 {
            for &v in &self.values[y * self.width + x0..y * self.width + x1] {
                if v.is_finite() {
                    s += v;
                    c += 1;
                }
            }
        }
        if c == 0 {
            f64::NAN
        } else {
            s / c as f64
        }
    }
}

/// A colour-mapped image with axes and a colour bar.
#[derive(Debug, Clone, PartialEq)]
pub struct HeatMap {
    title: String,
    x: Axis,
    y: Axis,
    bar: ColourBar,
    raster: Raster,
}

impl HeatMap {
    /// `values`: `width × height`, row-major, row 0 at the top (the y axis's `to` end).
    pub fn new(
        title: &str,
        x: Axis,
        y: Axis,
        bar: ColourBar,
        width: usize,
        height: usize,
        values: Vec<f64>,
    ) -> Result<Self, FigureError> {
        Ok(Self {
            title: non_empty(title, "title")?,
            x,
            y,
            bar,
            raster: Raster::new(width, height, values)?,
        })
    }

    pub fn x_axis(&self) -> &Axis {
        &self.x
    }

    pub fn y_axis(&self) -> &Axis {
        &self.y
    }

    pub fn title(&self) -> &str {
        &self.title
    }

    pub fn colour_bar(&self) -> &ColourBar {
        &self.bar
    }

    /// The pixel size of the figure [`HeatMap::render`] draws.
    pub fn size(&self) -> (u32, u32) {
        let (pw, ph) = self.raster.plot_size();
        (
            (PAD + MARGIN_L + pw + BAR_GAP + BAR_W + BAR_LABELS + PAD)
                .max(title_width(&self.title)),
            TITLE_BAND + ph + MARGIN_B,
        )
    }

    /// Draws the figure: `(width, height, RGB bytes)`.
    pub fn render(&self) -> Result<(usize, usize, Vec<u8>), FigureError> {
        let (w, h) = self.size();
        let (pw, ph) = self.raster.plot_size();
        draw(w, h, |root| {
            title(root, &self.title, w)?;
            let plot = root
                .clone()
                .shrink((PAD, TITLE_BAND), (MARGIN_L + pw, ph + MARGIN_B));
            let range = self.bar.resolve(&self.raster.values);
            let opts = PngOptions {
                scale: self.bar.scale,
                range: Some(range),
            };
            heat_panel(
                &plot,
                &self.raster,
                &opts,
                (&self.x, &self.y),
                (MARGIN_L, MARGIN_B),
            )?;
            let bar_area = root.clone().shrink(
                (PAD + MARGIN_L + pw + BAR_GAP, TITLE_BAND),
                (BAR_W + BAR_LABELS, ph + MARGIN_B),
            );
            let nan = self.raster.values.iter().any(|v| !v.is_finite());
            colour_bar(&bar_area, &self.bar, range, MARGIN_B, nan)
        })
    }

    /// Draws the figure and writes it as a PNG (atomically).
    pub fn write_png(&self, path: impl AsRef<Path>) -> Result<(), IoError> {
        write_figure(path.as_ref(), self.render())
    }
}

/// An image whose colours code a vector (e.g. surface normals as RGB), with axes and a
/// [`ColourKey`] sentence where a heat map has its colour bar.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbFigure {
    title: String,
    x: Axis,
    y: Axis,
    key: ColourKey,
    width: usize,
    height: usize,
    rgb: Vec<u8>,
}

impl RgbFigure {
    /// `rgb`: `3 · width · height` bytes, row-major, row 0 at the top.
    pub fn new(
        title: &str,
        x: Axis,
        y: Axis,
        key: ColourKey,
        width: usize,
        height: usize,
        rgb: Vec<u8>,
    ) -> Result<Self, FigureError> {
        if width == 0 || height == 0 || width.checked_mul(height).map(|n| n * 3) != Some(rgb.len())
        {
            return Err(FigureError::Invalid {
                what: "RGB image",
                detail: format!(
                    "{width}x{height} needs {} bytes, got {}",
                    3 * width * height,
                    rgb.len()
                ),
            });
        }
        Ok(Self {
            title: non_empty(title, "title")?,
            x,
            y,
            key,
            width,
            height,
            rgb,
        })
    }

    fn plot_size(&self) -> (u32, u32) {
        Raster {
            width: self.width,
            height: self.height,
            values: Vec::new(),
        }
        .plot_size()
    }

    pub fn size(&self) -> (u32, u32) {
        let (pw, ph) = self.plot_size();
        (
            (PAD + MARGIN_L + pw + MARGIN_R)
                .max(title_width(&self.title))
                .max(PAD + MARGIN_L + text_width(&self.key.0, 15.0) + PAD),
            TITLE_BAND + ph + MARGIN_B + KEY_BAND,
        )
    }

    pub fn render(&self) -> Result<(usize, usize, Vec<u8>), FigureError> {
        let (w, h) = self.size();
        let (pw, ph) = self.plot_size();
        draw(w, h, |root| {
            title(root, &self.title, w)?;
            let plot = root
                .clone()
                .shrink((PAD, TITLE_BAND), (MARGIN_L + pw, ph + MARGIN_B));
            let mut chart = axes_chart(&plot, (&self.x, &self.y), (MARGIN_L, MARGIN_B))?;
            let (xr, yr) = chart.plotting_area().get_pixel_range();
            let (aw, ah) = ((xr.end - xr.start) as u32, (yr.end - yr.start) as u32);
            for py in 0..ah {
                for px in 0..aw {
                    let sx = ((px as usize * self.width) / aw as usize).min(self.width - 1);
                    let sy = ((py as usize * self.height) / ah as usize).min(self.height - 1);
                    let i = 3 * (sy * self.width + sx);
                    let c = RGBColor(self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]);
                    root.draw_pixel((xr.start + px as i32, yr.start + py as i32), &c)
                        .map_err(err)?;
                }
            }
            chart_mesh(&mut chart, (&self.x, &self.y), true, true)?;
            let key = root.clone().shrink(
                (PAD + MARGIN_L, TITLE_BAND + ph + MARGIN_B),
                (pw + MARGIN_R, KEY_BAND),
            );
            key.draw_text(&self.key.0, &text_style(15.0), (0, 4))
                .map_err(err)?;
            Ok(())
        })
    }

    pub fn write_png(&self, path: impl AsRef<Path>) -> Result<(), IoError> {
        write_figure(path.as_ref(), self.render())
    }
}

/// How a series of a [`LineFigure`] is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mark {
    Line,
    Dots,
}

/// One series: its legend entry, colour, mark and points.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    legend: String,
    colour: [u8; 3],
    mark: Mark,
    points: Vec<(f64, f64)>,
}

impl Series {
    pub fn new(
        legend: &str,
        colour: [u8; 3],
        mark: Mark,
        points: Vec<(f64, f64)>,
    ) -> Result<Self, FigureError> {
        Ok(Self {
            legend: non_empty(legend, "legend entry")?,
            colour,
            mark,
            points,
        })
    }
}

/// One panel of a [`LineFigure`]: a subtitle and its series.
#[derive(Debug, Clone, PartialEq)]
pub struct LinePanel {
    subtitle: String,
    series: Vec<Series>,
}

impl LinePanel {
    pub fn new(subtitle: &str, series: Vec<Series>) -> Result<Self, FigureError> {
        if series.is_empty() {
            return Err(FigureError::Empty("list of series"));
        }
        Ok(Self {
            subtitle: non_empty(subtitle, "panel subtitle")?,
            series,
        })
    }
}

/// Panels of line / dot series stacked vertically, sharing the axis quantities; each
/// panel has its own y range (from 0, or the data's minimum when negative, to its
/// maximum), a subtitle and a legend.
#[derive(Debug, Clone, PartialEq)]
pub struct LineFigure {
    title: String,
    x_quantity: String,
    x_unit: Unit,
    y_label: String,
    panels: Vec<LinePanel>,
}

/// Size of one [`LineFigure`] panel's plotting area (px).
pub const LINE_PANEL: (u32, u32) = (640, 200);

impl LineFigure {
    /// `y_label`: the quantity with its unit, e.g. "counts per bin".
    pub fn new(
        title: &str,
        x_quantity: &str,
        x_unit: Unit,
        y_label: &str,
        panels: Vec<LinePanel>,
    ) -> Result<Self, FigureError> {
        if panels.is_empty() {
            return Err(FigureError::Empty("list of panels"));
        }
        Ok(Self {
            title: non_empty(title, "title")?,
            x_quantity: non_empty(x_quantity, "x-axis quantity")?,
            x_unit,
            y_label: non_empty(y_label, "y-axis label")?,
            panels,
        })
    }

    const PANEL_H: u32 = LINE_PANEL.1 + 44 + MARGIN_B;

    pub fn size(&self) -> (u32, u32) {
        (
            PAD + MARGIN_L + LINE_PANEL.0 + MARGIN_R,
            TITLE_BAND + self.panels.len() as u32 * Self::PANEL_H,
        )
    }

    pub fn render(&self) -> Result<(usize, usize, Vec<u8>), FigureError> {
        let (w, h) = self.size();
        draw(w, h, |root| {
            title(root, &self.title, w)?;
            for (i, p) in self.panels.iter().enumerate() {
                let top = TITLE_BAND + i as u32 * Self::PANEL_H;
                let area = root.clone().shrink((0, top), (w, Self::PANEL_H));
                let pts = p.series.iter().flat_map(|s| s.points.iter());
                let (mut x0, mut x1, mut y0, mut y1) =
                    (f64::INFINITY, f64::NEG_INFINITY, 0.0f64, f64::NEG_INFINITY);
                for &(x, y) in pts.filter(|(x, y)| x.is_finite() && y.is_finite()) {
                    x0 = x0.min(x);
                    x1 = x1.max(x);
                    y0 = y0.min(y);
                    y1 = y1.max(y);
                }
                if !x0.is_finite() {
                    (x0, x1, y1) = (0.0, 1.0, 1.0);
                }
                let (x0, x1) = Axis::padded(x0, x1);
                let (y0, y1) = Axis::padded(y0, y1 * 1.08);
                let mut chart = ChartBuilder::on(&area)
                    .caption(&p.subtitle, text_style(15.0))
                    .margin_right(MARGIN_R as i32 - 10)
                    .margin_left(PAD as i32 + 10)
                    .x_label_area_size(MARGIN_B as i32)
                    .y_label_area_size(MARGIN_L as i32 - 10)
                    .build_cartesian_2d(x0..x1, y0..y1)
                    .map_err(err)?;
                chart
                    .configure_mesh()
                    .light_line_style(RGBColor(240, 240, 240))
                    .bold_line_style(RGBColor(215, 215, 215))
                    .x_desc(format!("{} ({})", self.x_quantity, self.x_unit.symbol()))
                    .y_desc(&self.y_label)
                    .label_style(text_style(14.0))
                    .axis_desc_style(text_style(14.0))
                    .x_label_formatter(&|v| tick(*v, x1 - x0))
                    .y_label_formatter(&|v| tick(*v, y1 - y0))
                    .draw()
                    .map_err(err)?;
                for s in &p.series {
                    let c = RGBColor(s.colour[0], s.colour[1], s.colour[2]);
                    let pts = s
                        .points
                        .iter()
                        .copied()
                        .filter(|(x, y)| x.is_finite() && y.is_finite());
                    match s.mark {
                        Mark::Line => chart
                            .draw_series(LineSeries::new(pts, c.stroke_width(2)))
                            .map_err(err)?
                            .label(&s.legend)
                            .legend(move |(x, y)| {
                                PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2))
                            }),
                        Mark::Dots => chart
                            .draw_series(pts.map(|p| Circle::new(p, 2, c.filled())))
                            .map_err(err)?
                            .label(&s.legend)
                            .legend(move |(x, y)| Circle::new((x + 9, y), 3, c.filled())),
                    };
                }
                chart
                    .configure_series_labels()
                    .position(SeriesLabelPosition::UpperRight)
                    .background_style(WHITE.mix(0.85))
                    .border_style(RGBColor(160, 160, 160))
                    .label_font(text_style(14.0))
                    .draw()
                    .map_err(err)?;
            }
            Ok(())
        })
    }

    pub fn write_png(&self, path: impl AsRef<Path>) -> Result<(), IoError> {
        write_figure(path.as_ref(), self.render())
    }
}

/// One tile of a [`PanelGrid`]: values (row-major, row 0 at the top) and the colour of
/// the frame drawn around it.
#[derive(Debug, Clone, PartialEq)]
pub struct Tile {
    raster: Raster,
    frame: [u8; 3],
}

impl Tile {
    pub fn new(
        width: usize,
        height: usize,
        values: Vec<f64>,
        frame: [u8; 3],
    ) -> Result<Self, FigureError> {
        Ok(Self {
            raster: Raster::new(width, height, values)?,
            frame,
        })
    }
}

/// A grid of heat maps sharing their axes and one colour bar: row and column headers,
/// axis ticks on the left column and the bottom row, a caption line under the title
/// (e.g. what the frame colours mean). Missing tiles are left blank.
#[derive(Debug, Clone, PartialEq)]
pub struct PanelGrid {
    title: String,
    caption: String,
    x: Axis,
    y: Axis,
    bar: ColourBar,
    columns: Vec<String>,
    rows: Vec<String>,
    tiles: Vec<Option<Tile>>,
}

/// Size of one [`PanelGrid`] tile's plotting area (long side, px).
pub const GRID_TILE: u32 = 160;

impl PanelGrid {
    /// `tiles`: `rows.len() × columns.len()`, row-major.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        title: &str,
        caption: &str,
        x: Axis,
        y: Axis,
        bar: ColourBar,
        columns: Vec<String>,
        rows: Vec<String>,
        tiles: Vec<Option<Tile>>,
    ) -> Result<Self, FigureError> {
        if columns.is_empty() || rows.is_empty() {
            return Err(FigureError::Empty("grid (rows and columns)"));
        }
        for c in columns.iter().chain(&rows) {
            non_empty(c, "row / column header")?;
        }
        if tiles.len() != rows.len() * columns.len() {
            return Err(FigureError::Invalid {
                what: "grid",
                detail: format!(
                    "{} rows x {} columns need {} tiles, got {}",
                    rows.len(),
                    columns.len(),
                    rows.len() * columns.len(),
                    tiles.len()
                ),
            });
        }
        Ok(Self {
            title: non_empty(title, "title")?,
            caption: non_empty(caption, "caption")?,
            x,
            y,
            bar,
            columns,
            rows,
            tiles,
        })
    }

    fn tile_size(&self) -> (u32, u32) {
        let (w, h) = self
            .tiles
            .iter()
            .flatten()
            .next()
            .map_or((1, 1), |t| (t.raster.width, t.raster.height));
        let aspect = (w as f64 / h as f64).clamp(0.5, 2.0);
        if aspect >= 1.0 {
            (GRID_TILE, (GRID_TILE as f64 / aspect).round() as u32)
        } else {
            ((GRID_TILE as f64 * aspect).round() as u32, GRID_TILE)
        }
    }

    const ROW_HEAD: u32 = 150;
    const COL_HEAD: u32 = 24;
    const GAP_X: u32 = 30;
    const GAP_Y: u32 = 22;
    const CAPTION: u32 = 22;

    fn cell(&self) -> (u32, u32) {
        let (tw, th) = self.tile_size();
        (tw + Self::GAP_X, th + Self::GAP_Y)
    }

    pub fn size(&self) -> (u32, u32) {
        let (cw, ch) = self.cell();
        let left = Self::ROW_HEAD + MARGIN_L;
        (
            (left + cw * self.columns.len() as u32 + BAR_GAP + BAR_W + BAR_LABELS + PAD)
                .max(title_width(&self.title))
                .max(12 + text_width(&self.caption, 14.0) + PAD),
            TITLE_BAND + Self::CAPTION + Self::COL_HEAD + ch * self.rows.len() as u32 + MARGIN_B,
        )
    }

    pub fn render(&self) -> Result<(usize, usize, Vec<u8>), FigureError> {
        let (w, h) = self.size();
        let (tw, th) = self.tile_size();
        let (cw, ch) = self.cell();
        let all: Vec<f64> = self
            .tiles
            .iter()
            .flatten()
            .flat_map(|t| t.raster.values.iter().copied())
            .collect();
        let range = self.bar.resolve(&all);
        let opts = PngOptions {
            scale: self.bar.scale,
            range: Some(range),
        };
        let nrow = self.rows.len();
        draw(w, h, |root| {
            title(root, &self.title, w)?;
            root.draw_text(&self.caption, &text_style(14.0), (12, TITLE_BAND as i32))
                .map_err(err)?;
            let top = TITLE_BAND + Self::CAPTION + Self::COL_HEAD;
            let left = Self::ROW_HEAD + MARGIN_L;
            for (ci, c) in self.columns.iter().enumerate() {
                let x = (left + ci as u32 * cw + tw / 2) as i32;
                root.draw_text(
                    c,
                    &text_style(14.0).pos(Pos::new(HPos::Center, VPos::Bottom)),
                    (x, top as i32 - 4),
                )
                .map_err(err)?;
            }
            for (ri, r) in self.rows.iter().enumerate() {
                let y = (top + ri as u32 * ch + th / 2) as i32;
                root.draw_text(
                    r,
                    &text_style(14.0).pos(Pos::new(HPos::Left, VPos::Center)),
                    (8, y),
                )
                .map_err(err)?;
                for ci in 0..self.columns.len() {
                    let Some(t) = &self.tiles[ri * self.columns.len() + ci] else {
                        continue;
                    };
                    let (x0, y0) = (left + ci as u32 * cw, top + ri as u32 * ch);
                    let first_col = ci == 0;
                    let last_row = ri + 1 == nrow;
                    let bl = if first_col { MARGIN_L } else { 0 };
                    let bb = if last_row { MARGIN_B } else { 0 };
                    let area = root.clone().shrink((x0 - bl, y0), (tw + bl, th + bb));
                    let f = t.frame;
                    root.draw(&Rectangle::new(
                        [
                            (x0 as i32 - 3, y0 as i32 - 3),
                            ((x0 + tw) as i32 + 2, (y0 + th) as i32 + 2),
                        ],
                        RGBColor(f[0], f[1], f[2]).filled(),
                    ))
                    .map_err(err)?;
                    let mut chart = ChartBuilder::on(&area)
                        .x_label_area_size(bb as i32)
                        .y_label_area_size(bl as i32)
                        .build_cartesian_2d(self.x.from..self.x.to, self.y.from..self.y.to)
                        .map_err(err)?;
                    fill_raster(root, &chart, &t.raster, &opts)?;
                    grid_mesh(&mut chart, (&self.x, &self.y), last_row, first_col)?;
                }
            }
            let bar_area = root.clone().shrink(
                (
                    left + cw * self.columns.len() as u32 + BAR_GAP - Self::GAP_X,
                    top,
                ),
                (
                    BAR_W + BAR_LABELS,
                    ch * nrow as u32 - Self::GAP_Y + MARGIN_B,
                ),
            );
            let nan = all.iter().any(|v| !v.is_finite());
            colour_bar(&bar_area, &self.bar, range, MARGIN_B, nan)
        })
    }

    pub fn write_png(&self, path: impl AsRef<Path>) -> Result<(), IoError> {
        write_figure(path.as_ref(), self.render())
    }
}

// ---- layout and drawing ----------------------------------------------------------------

/// Left margin: y tick labels and the y-axis label (px).
pub const MARGIN_L: u32 = 80;
/// Blank padding at the left and right edges, so that rotated axis labels stay inside (px).
pub const PAD: u32 = 16;
/// Bottom margin: x tick labels and the x-axis label (px).
pub const MARGIN_B: u32 = 52;
/// Right margin of figures without a colour bar (px).
pub const MARGIN_R: u32 = 24;
/// Gap between a heat map and its colour bar, and the bar's width (px).
pub const BAR_GAP: u32 = 18;
pub const BAR_W: u32 = 22;
/// Right of the colour bar: its ticks and its label (px).
pub const BAR_LABELS: u32 = 96;
const KEY_BAND: u32 = 28;

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

fn err<E: std::fmt::Display>(e: E) -> FigureError {
    FigureError::Draw(e.to_string())
}

fn text_style(size: f64) -> TextStyle<'static> {
    TextStyle::from((FAMILY, size).into_font()).color(&BLACK)
}

fn draw(
    w: u32,
    h: u32,
    f: impl FnOnce(&Area<'_>) -> Result<(), FigureError>,
) -> Result<(usize, usize, Vec<u8>), FigureError> {
    register();
    let mut buf = vec![0u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&RGBColor(BACKGROUND[0], BACKGROUND[1], BACKGROUND[2]))
            .map_err(err)?;
        f(&root)?;
        root.present().map_err(err)?;
    }
    Ok((w as usize, h as usize, buf))
}

fn write_figure(
    path: &Path,
    fig: Result<(usize, usize, Vec<u8>), FigureError>,
) -> Result<(), IoError> {
    let (w, h, rgb) = fig.map_err(|e| IoError::Image {
        path: path.to_path_buf(),
        detail: e.to_string(),
    })?;
    crate::image::write_png_rgb(path, w, h, &rgb)
}

/// Width of `text` at `size` px in the bundled font (px).
fn text_width(text: &str, size: f64) -> u32 {
    register();
    (FAMILY, size)
        .into_font()
        .box_size(text)
        .map_or(text.chars().count() as u32 * size as u32, |(w, _)| w)
}

/// Least figure width that holds the title with padding (px).
fn title_width(text: &str) -> u32 {
    text_width(text, 19.0) + 4 * PAD
}

fn title(root: &Area<'_>, text: &str, w: u32) -> Result<(), FigureError> {
    root.draw_text(
        text,
        &text_style(19.0).pos(Pos::new(HPos::Center, VPos::Center)),
        (w as i32 / 2, TITLE_BAND as i32 / 2),
    )
    .map_err(err)
}

/// `10ⁿ` for a tick of a log axis (`v` a power of ten), else the number in `e` notation.
fn power_of_ten(v: f64) -> String {
    let e = v.log10().round();
    if v > 0.0 && ((v / 10f64.powf(e)) - 1.0).abs() < 1e-6 {
        const SUP: [char; 10] = ['⁰', '¹', '²', '³', '⁴', '⁵', '⁶', '⁷', '⁸', '⁹'];
        let digits: String = format!("{}", (e as i64).abs())
            .chars()
            .map(|c| SUP[c as usize - '0' as usize])
            .collect();
        format!("10{}{digits}", if e < 0.0 { "⁻" } else { "" })
    } else {
        format!("{v:.1e}")
    }
}

/// Tick text with as many decimals as the axis span needs.
fn tick(v: f64, span: f64) -> String {
    let span = span.abs();
    let v = if v.abs() < span * 1e-9 { 0.0 } else { v };
    if span == 0.0 || !span.is_finite() {
        return format!("{v}");
    }
    if !(1e-3..1e5).contains(&span) {
        return format!("{v:.2e}");
    }
    let decimals = (1.0 - span.log10().floor()).clamp(0.0, 6.0) as usize;
    format!("{v:.decimals$}")
}

type Chart<'a, 'b> = ChartContext<
    'a,
    BitMapBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

fn axes_chart<'a, 'b>(
    area: &'a Area<'b>,
    (x, y): (&Axis, &Axis),
    (left, bottom): (u32, u32),
) -> Result<Chart<'a, 'b>, FigureError> {
    ChartBuilder::on(area)
        .x_label_area_size(bottom as i32)
        .y_label_area_size(left as i32)
        .build_cartesian_2d(x.from..x.to, y.from..y.to)
        .map_err(err)
}

fn chart_mesh(
    chart: &mut Chart<'_, '_>,
    axes: (&Axis, &Axis),
    x_labels: bool,
    y_labels: bool,
) -> Result<(), FigureError> {
    mesh(chart, axes, (x_labels, y_labels), 13.0, 6)
}

fn grid_mesh(
    chart: &mut Chart<'_, '_>,
    axes: (&Axis, &Axis),
    x_labels: bool,
    y_labels: bool,
) -> Result<(), FigureError> {
    mesh(chart, axes, (x_labels, y_labels), 13.0, 5)
}

/// Axes, ticks and (where asked) axis labels, no grid lines over the image.
fn mesh(
    chart: &mut Chart<'_, '_>,
    (x, y): (&Axis, &Axis),
    (x_labels, y_labels): (bool, bool),
    size: f64,
    n: usize,
) -> Result<(), FigureError> {
    let (xs, ys) = ((x.to - x.from).abs(), (y.to - y.from).abs());
    let fx = |v: &f64| tick(*v, xs);
    let fy = |v: &f64| tick(*v, ys);
    let (xl, yl) = (x.label(), y.label());
    let mut m = chart.configure_mesh();
    m.disable_mesh()
        .label_style(text_style(size))
        .axis_desc_style(text_style(size + 1.0))
        .x_label_formatter(&fx)
        .y_label_formatter(&fy)
        .x_labels(n)
        .y_labels(n);
    if x_labels {
        m.x_desc(xl);
    }
    if y_labels {
        m.y_desc(yl);
    }
    m.draw().map_err(err)
}

fn colour_of(u: f64) -> RGBColor {
    let c = if u.is_nan() { NO_DATA } else { viridis(u) };
    RGBColor(c[0], c[1], c[2])
}

/// Fills the plotting area of `chart` with `raster`'s colours, pixel by pixel, drawn on
/// `area` (the chart's pixel range is in absolute coordinates; `area`'s are relative to
/// its base pixel).
fn fill_raster(
    area: &Area<'_>,
    chart: &Chart<'_, '_>,
    raster: &Raster,
    opts: &PngOptions,
) -> Result<(), FigureError> {
    let (ox, oy) = area.get_base_pixel();
    let (xr, yr) = chart.plotting_area().get_pixel_range();
    let (aw, ah) = (
        (xr.end - xr.start).max(1) as u32,
        (yr.end - yr.start).max(1) as u32,
    );
    let mut vals = Vec::with_capacity((aw * ah) as usize);
    for py in 0..ah {
        for px in 0..aw {
            vals.push(raster.sample(px, py, aw, ah));
        }
    }
    let u = normalise(&vals, opts);
    for py in 0..ah {
        for px in 0..aw {
            area.draw_pixel(
                (xr.start - ox + px as i32, yr.start - oy + py as i32),
                &colour_of(u[(py * aw + px) as usize]),
            )
            .map_err(err)?;
        }
    }
    Ok(())
}

fn heat_panel(
    area: &Area<'_>,
    raster: &Raster,
    opts: &PngOptions,
    axes: (&Axis, &Axis),
    margins: (u32, u32),
) -> Result<(), FigureError> {
    let mut chart = axes_chart(area, axes, margins)?;
    fill_raster(area, &chart, raster, opts)?;
    chart_mesh(&mut chart, axes, true, true)
}

/// The colour bar in `area`: a `BAR_W`-wide strip whose every pixel row has the colour of
/// the value its axis gives that row, ticks and the label on the right.
fn colour_bar(
    area: &Area<'_>,
    bar: &ColourBar,
    (lo, hi): (f64, f64),
    bottom: u32,
    nan: bool,
) -> Result<(), FigureError> {
    let opts = PngOptions {
        scale: bar.scale,
        range: Some((lo, hi)),
    };
    let (ox, oy) = area.get_base_pixel();
    let paint =
        |xr: std::ops::Range<i32>, yr: std::ops::Range<i32>, value_at: &dyn Fn(f64) -> f64| {
            let n = (yr.end - yr.start).max(1);
            for py in yr.clone() {
                // Row centre → fraction from the top → value.
                let f = ((py - yr.start) as f64 + 0.5) / n as f64;
                let u = normalise(&[value_at(f)], &opts)[0];
                let c = colour_of(u);
                for px in xr.clone() {
                    area.draw_pixel((px - ox, py - oy), &c).map_err(err)?;
                }
            }
            Ok::<(), FigureError>(())
        };
    match bar.scale {
        Scale::Log { floor } => {
            let l0 = hi.max(f64::MIN_POSITIVE) * floor;
            let hi = hi.max(l0 * 10.0);
            let mut chart = ChartBuilder::on(area)
                .x_label_area_size(bottom as i32)
                .right_y_label_area_size(BAR_LABELS as i32)
                .build_cartesian_2d(0.0..1.0, (l0..hi).log_scale())
                .map_err(err)?;
            let (xr, yr) = chart.plotting_area().get_pixel_range();
            let (a, b) = (l0.log10(), hi.log10());
            paint(xr, yr, &|f| 10f64.powf(b - f * (b - a)))?;
            chart
                .configure_mesh()
                .disable_mesh()
                .disable_x_axis()
                .set_tick_mark_size(LabelAreaPosition::Right, 6)
                .label_style(text_style(14.0))
                .axis_desc_style(text_style(14.0))
                .y_label_formatter(&|v| power_of_ten(*v))
                .y_desc(bar.label())
                .draw()
                .map_err(err)?;
            let _ = &mut chart;
        }
        _ => {
            let mut chart = ChartBuilder::on(area)
                .x_label_area_size(bottom as i32)
                .right_y_label_area_size(BAR_LABELS as i32)
                .build_cartesian_2d(0.0..1.0, lo..hi)
                .map_err(err)?;
            let (xr, yr) = chart.plotting_area().get_pixel_range();
            paint(xr, yr, &|f| hi - f * (hi - lo))?;
            let span = hi - lo;
            chart
                .configure_mesh()
                .disable_mesh()
                .disable_x_axis()
                .set_tick_mark_size(LabelAreaPosition::Right, 6)
                .label_style(text_style(14.0))
                .axis_desc_style(text_style(14.0))
                .y_label_formatter(&|v| tick(*v, span))
                .y_labels(7)
                .y_desc(bar.label())
                .draw()
                .map_err(err)?;
        }
    }
    if nan {
        let (_, h) = area.dim_in_pixel();
        area.draw_text(
            "grey: no data",
            &text_style(13.0),
            (0, h as i32 - bottom as i32 + 30),
        )
        .map_err(err)?;
    }
    Ok(())
}
