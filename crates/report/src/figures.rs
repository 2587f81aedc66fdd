//! Paper figures: grids of line panels with confidence bands, and histograms
//! with marker lines, each written as a PNG and an SVG with the same layout.
//!
//! The API is data only (numbers and labels), so this module knows nothing
//! about the rest of the study. Text uses DejaVu Sans embedded in the crate
//! (registered with plotters as `"sans-serif"` on first use), so PNGs render
//! the same on every machine and need no system fonts.
//!
//! All text (titles, captions, tick labels, legends) is placed by this
//! module rather than by plotters' mesh, because PNG text must be drawn one
//! glyph at a time to work around a glyph-placement bug (see `glyphs.rs`);
//! plotters still picks the tick positions and draws grid and axes.

use std::cell::RefCell;
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{FontStyle, FontTransform};

use crate::glyphs::Glyphs;

/// DejaVu Sans (Bitstream Vera licence, see `assets/LICENSE-DejaVu.txt`).
pub(crate) static FONT_BYTES: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
/// Family name the font is registered under (plotters' default family).
const FONT: &str = "sans-serif";

/// Okabe–Ito palette: distinguishable under the common colour-vision
/// deficiencies. Yellow is last but one because it is faint on white.
const PALETTE: [RGBColor; 8] = [
    RGBColor(0x00, 0x72, 0xB2),
    RGBColor(0xD5, 0x5E, 0x00),
    RGBColor(0x00, 0x9E, 0x73),
    RGBColor(0xCC, 0x79, 0xA7),
    RGBColor(0xE6, 0x9F, 0x00),
    RGBColor(0x56, 0xB4, 0xE9),
    RGBColor(0xF0, 0xE4, 0x42),
    RGBColor(0x00, 0x00, 0x00),
];

/// Pixel size of one line panel.
const PANEL_W: u32 = 420;
const PANEL_H: u32 = 300;
/// Height of the figure title strip.
const TITLE_H: u32 = 40;
/// Height of one row of legend entries.
const LEGEND_ROW_H: u32 = 24;
/// Pixel size of a histogram.
const HIST_W: u32 = 640;
const HIST_H: u32 = 420;

/// Font sizes (plotters units). Even sizes only: plotters rounds each
/// glyph's vertical offset `size / 2 + top` toward zero, which for odd sizes
/// shifts tall and short glyphs by different half pixels (a raised "." in
/// "0.9"); with even sizes the offset is integral and the baseline exact.
const TITLE_SIZE: f64 = 22.0;
const HIST_TITLE_SIZE: f64 = 20.0;
const CAPTION_SIZE: f64 = 18.0;
const DESC_SIZE: f64 = 16.0;
const TICK_SIZE: f64 = 14.0;
const LEGEND_SIZE: f64 = 16.0;
const HIST_LEGEND_SIZE: f64 = 14.0;

/// Opacity of confidence bands: visible, yet lines of other series show
/// through (bands are also drawn before all lines).
const BAND_ALPHA: f64 = 0.18;

const GRID: RGBColor = RGBColor(225, 225, 225);
const AXIS: RGBColor = RGBColor(110, 110, 110);
const TEXT: RGBColor = RGBColor(25, 25, 25);
const TICK_TEXT: RGBColor = RGBColor(70, 70, 70);

/// Error while validating the data of a figure or drawing/writing it.
#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    /// Drawing or writing a file failed; `file` is the PNG or SVG path.
    #[error("figure {file}: {message}")]
    Draw {
        /// The file being written.
        file: String,
        /// What went wrong.
        message: String,
    },
    /// The input cannot be plotted (mismatched lengths, empty panels, grid
    /// too small, …); `file` is the stem the figure would have been written
    /// to. Nothing is written in this case.
    #[error("figure {file}: {message}")]
    Data {
        /// The figure's stem path (without `.png` / `.svg`).
        file: String,
        /// What is wrong with the input.
        message: String,
    },
}

/// One line with an optional confidence band.
///
/// `x`, `mean`, `lo` and `hi` must have the same length; use `lo = hi = mean`
/// for no band. Points with a non-finite `x` or `mean` are skipped and break
/// the line; band points with a non-finite `lo`/`hi` are skipped likewise.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend name; series with the same name share a colour in a figure.
    pub name: String,
    /// X coordinates, in drawing order.
    pub x: Vec<f64>,
    /// Central value, drawn as a solid 2-px line.
    pub mean: Vec<f64>,
    /// Lower edge of the band.
    pub lo: Vec<f64>,
    /// Upper edge of the band.
    pub hi: Vec<f64>,
}

/// One panel of a [`line_grid`].
#[derive(Debug, Clone, PartialEq)]
pub struct Panel {
    /// Caption above the panel.
    pub title: String,
    /// X axis label.
    pub x_label: String,
    /// Y axis label.
    pub y_label: String,
    /// Lines of this panel (at least one).
    pub series: Vec<Series>,
    /// Optional fixed y range `(min, max)`; otherwise min(lo, mean) ..
    /// max(hi, mean) plus a 5 % margin.
    pub y_range: Option<(f64, f64)>,
}

/// Writes a grid of line panels as `<stem>.png` and `<stem>.svg` and returns
/// the two paths (PNG first).
///
/// Panels fill the `rows × cols` grid row by row; spare cells stay blank.
/// One legend, under the title, lists every series name once; colours are
/// assigned by name in order of first appearance, so a method has the same
/// colour in every panel (8 colours, then they repeat). Each panel is
/// 420×300 px plus a title and legend strip (a 2×3 grid with one legend
/// row is 1260×670); an empty `title` drops the title. The extension is
/// appended to `stem` (`fig.speed` → `fig.speed.png`); parent directories are
/// created.
///
/// # Errors
/// [`FigureError::Data`] for `rows`/`cols` of 0, no panels, more panels than
/// cells, a panel without series or finite points, mismatched lengths, or an
/// invalid `y_range`; [`FigureError::Draw`] if rendering or writing fails.
pub fn line_grid(
    stem: &Path,
    title: &str,
    rows: usize,
    cols: usize,
    panels: &[Panel],
) -> Result<[PathBuf; 2], FigureError> {
    let prepared = prepare_grid(rows, cols, panels).map_err(|m| data_err(stem, m))?;
    let glyphs = ensure_font(stem)?;

    let width = cols as u32 * PANEL_W;
    let legend = legend_layout(&prepared.names, width);
    // Without a title only a thin top margin remains.
    let title_h = if title.is_empty() { 8 } else { TITLE_H };
    let size = (width, title_h + legend.height + rows as u32 * PANEL_H);
    let figure = GridFigure {
        title,
        title_h,
        rows,
        cols,
        legend: &legend,
        prepared: &prepared,
    };
    write_both(stem, size, glyphs, &figure)
}

/// Writes a histogram from precomputed bins as `<stem>.png` and `<stem>.svg`
/// (640×420 px) and returns the two paths (PNG first).
///
/// `edges` are the bin edges (`edges.len() == counts.len() + 1`, strictly
/// increasing, finite). Each marker `(label, x)` is drawn as a dashed
/// vertical line in its own colour and listed in a legend as
/// `"label = x"` (e.g. `"H_min = 0.994"`). The x range covers bins and
/// markers.
///
/// # Errors
/// [`FigureError::Data`] for no bins, a wrong edge count, unordered or
/// non-finite edges or a non-finite marker; [`FigureError::Draw`] if
/// rendering or writing fails.
pub fn histogram(
    stem: &Path,
    title: &str,
    x_label: &str,
    edges: &[f64],
    counts: &[u64],
    markers: &[(String, f64)],
) -> Result<[PathBuf; 2], FigureError> {
    let err = |m: String| data_err(stem, m);
    if counts.is_empty() {
        return Err(err("histogram has no bins".into()));
    }
    if edges.len() != counts.len() + 1 {
        return Err(err(format!(
            "histogram has {} counts but {} edges (need counts + 1)",
            counts.len(),
            edges.len()
        )));
    }
    if edges.iter().any(|e| !e.is_finite()) {
        return Err(err("histogram edges must be finite".into()));
    }
    if edges.windows(2).any(|w| w[1] <= w[0]) {
        return Err(err("histogram edges must be strictly increasing".into()));
    }
    if let Some((label, x)) = markers.iter().find(|(_, x)| !x.is_finite()) {
        return Err(err(format!("marker {label:?} has non-finite x {x}")));
    }
    let glyphs = ensure_font(stem)?;
    let figure = HistFigure {
        title,
        x_label,
        edges,
        counts,
        markers,
    };
    write_both(stem, (HIST_W, HIST_H), glyphs, &figure)
}

// ---------------------------------------------------------------------------
// Shared plumbing

fn data_err(stem: &Path, message: String) -> FigureError {
    FigureError::Data {
        file: stem.display().to_string(),
        message,
    }
}

/// Registers the embedded font with plotters once per process and reads its
/// glyph metrics. The outcome is cached, so a broken font is reported on
/// every call instead of panicking.
fn ensure_font(stem: &Path) -> Result<&'static Glyphs, FigureError> {
    static FONT_STATE: OnceLock<Option<Glyphs>> = OnceLock::new();
    FONT_STATE
        .get_or_init(|| {
            plotters::style::register_font(FONT, FontStyle::Normal, FONT_BYTES).ok()?;
            Glyphs::parse(FONT_BYTES)
        })
        .as_ref()
        .ok_or_else(|| FigureError::Draw {
            file: stem.display().to_string(),
            message: "embedded DejaVu Sans font could not be loaded".into(),
        })
}

/// `<stem>.<ext>`, appending rather than replacing so stems containing dots
/// (e.g. `fig.speed`) keep their full name.
/// 8-bit RGB pixels (rows top to bottom) as a PNG file.
fn encode_png(size: (u32, u32), rgb: &[u8]) -> Result<Vec<u8>, png::EncodingError> {
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, size.0, size.1);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.set_compression(png::Compression::Best);
    enc.write_header()?.write_image_data(rgb)?;
    Ok(out)
}

fn with_ext(stem: &Path, ext: &str) -> PathBuf {
    let mut s = OsString::from(stem.as_os_str());
    s.push(".");
    s.push(ext);
    PathBuf::from(s)
}

/// The coordinate system of every chart here.
type Chart2d = Cartesian2d<RangedCoordf64, RangedCoordf64>;

type AreaResult<DB, T> = Result<T, DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;
type DrawResult<DB> = AreaResult<DB, ()>;

/// A figure drawable on any backend: plotters' backends are distinct types
/// and closures cannot be generic, so each figure kind implements this.
trait Figure {
    fn draw<DB: DrawingBackend>(&self, p: &Painter<'_, DB>) -> DrawResult<DB>;
}

/// Renders `fig` to `<stem>.png` and `<stem>.svg`.
fn write_both(
    stem: &Path,
    size: (u32, u32),
    glyphs: &'static Glyphs,
    fig: &impl Figure,
) -> Result<[PathBuf; 2], FigureError> {
    let png = with_ext(stem, "png");
    let svg = with_ext(stem, "svg");
    let draw_err = |file: &Path, message: String| FigureError::Draw {
        file: file.display().to_string(),
        message,
    };
    if let Some(dir) = png.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .map_err(|e| draw_err(&png, format!("creating {}: {e}", dir.display())))?;
    }
    {
        // Render into memory and encode with the png crate at its best compression:
        // these files are committed, and plotters' own saving uses `image`'s fastest level.
        let mut rgb = vec![0u8; 3 * size.0 as usize * size.1 as usize];
        {
            let root = BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area();
            let painter = Painter {
                root: &root,
                glyphs: Some(glyphs),
            };
            fig.draw(&painter)
                .map_err(|e| draw_err(&png, e.to_string()))?;
            root.present().map_err(|e| draw_err(&png, e.to_string()))?;
        }
        let bytes = encode_png(size, &rgb).map_err(|e| draw_err(&png, e.to_string()))?;
        std::fs::write(&png, bytes).map_err(|e| draw_err(&png, e.to_string()))?;
    }
    {
        let root = SVGBackend::new(&svg, size).into_drawing_area();
        // SVG keeps whole strings as <text> elements: crisp, searchable and
        // editable; the viewer's text engine does the glyph placement.
        let painter = Painter {
            root: &root,
            glyphs: None,
        };
        fig.draw(&painter)
            .map_err(|e| draw_err(&svg, e.to_string()))?;
        root.present().map_err(|e| draw_err(&svg, e.to_string()))?;
    }
    Ok([png, svg])
}

/// The root drawing area plus the text placement strategy for its backend.
struct Painter<'a, DB: DrawingBackend> {
    root: &'a DrawingArea<DB, Shift>,
    /// `Some` for raster output: draw text glyph by glyph with corrected
    /// bearings; `None`: hand whole strings to the backend.
    glyphs: Option<&'static Glyphs>,
}

fn font(size: f64, colour: RGBColor) -> TextStyle<'static> {
    (FONT, size).into_font().color(&colour)
}

/// Width of `s` in pixels as plotters lays it out (advances plus kerning).
fn text_width(s: &str, size: f64) -> i32 {
    (FONT, size)
        .into_font()
        .box_size(s)
        .map_or(s.chars().count() as i32 * (size * 0.5) as i32, |(w, _)| {
            w as i32
        })
}

/// Size, colour and anchoring of one piece of text.
#[derive(Clone, Copy)]
struct Txt {
    size: f64,
    colour: RGBColor,
    h: HPos,
    v: VPos,
    /// Rotated to read bottom-to-top (y axis labels).
    vertical: bool,
}

impl Txt {
    fn new(size: f64, colour: RGBColor, h: HPos, v: VPos) -> Self {
        Self {
            size,
            colour,
            h,
            v,
            vertical: false,
        }
    }

    fn vertical(self) -> Self {
        Self {
            vertical: true,
            ..self
        }
    }
}

impl<DB: DrawingBackend> Painter<'_, DB> {
    /// Draws `s` anchored at `pos` (absolute pixels).
    fn text(&self, s: &str, pos: (i32, i32), t: Txt) -> DrawResult<DB> {
        let Txt {
            size,
            colour,
            h,
            v,
            vertical,
        } = t;
        let transform = if vertical {
            FontTransform::Rotate270
        } else {
            FontTransform::None
        };
        debug_assert!(size % 2.0 == 0.0, "odd font size {size}");
        let Some(glyphs) = self.glyphs else {
            let style = font(size, colour).pos(Pos::new(h, v)).transform(transform);
            return self.root.draw_text(s, &style, pos);
        };
        let style = font(size, colour)
            .pos(Pos::new(HPos::Left, v))
            .transform(transform);
        let total = text_width(s, size) as f32;
        let start = match h {
            HPos::Left => 0.0,
            HPos::Center => -total / 2.0,
            HPos::Right => -total,
        };
        let mut buf = [0u8; 4];
        for (i, c) in s.char_indices() {
            if c.is_whitespace() {
                continue;
            }
            // Pen position from plotters' own layout of the prefix (so
            // kerning matches its width estimate), plus the bearing that
            // plotters' rasteriser drops.
            let end = i + c.len_utf8();
            let pen = text_width(&s[..end], size) as f32 - glyphs.advance_px(c, size);
            let off = (start + pen).round() as i32 + glyphs.bearing_px(c, size).floor() as i32;
            let at = if vertical {
                (pos.0, pos.1 - off)
            } else {
                (pos.0 + off, pos.1)
            };
            self.root.draw_text(c.encode_utf8(&mut buf), &style, at)?;
        }
        Ok(())
    }
}

/// Tick labels with the fewest decimals that still show every tick value
/// exactly (plotters' defaults can print `5.0` or float noise).
fn tick_labels(ticks: &[f64]) -> Vec<String> {
    let mut sorted: Vec<f64> = ticks.to_vec();
    sorted.sort_by(f64::total_cmp);
    let step = sorted
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|d| *d > 0.0)
        .fold(f64::INFINITY, f64::min);
    let scale = if step.is_finite() {
        step
    } else {
        sorted.first().map_or(1.0, |v| v.abs().max(1e-12))
    };
    let decimals = (0..=12)
        .find(|&d| {
            let f = 10f64.powi(d);
            sorted
                .iter()
                .all(|v| ((v * f).round() / f - v).abs() <= scale * 1e-6)
        })
        .unwrap_or(12) as usize;
    ticks
        .iter()
        // `+ 0.0` turns -0.0 into 0.0 so no "-0" label appears.
        .map(|v| format!("{:.*}", decimals, v + 0.0))
        .collect()
}

/// Marker values: 3 decimals for values of order one (entropies in nats),
/// one for large values.
fn fmt_value(v: f64) -> String {
    if v.abs() >= 100.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.3}")
    }
}

/// Pads a degenerate range so plotters gets a non-empty axis.
fn padded(lo: f64, hi: f64, frac: f64) -> (f64, f64) {
    if hi > lo {
        let m = (hi - lo) * frac;
        (lo - m, hi + m)
    } else {
        let m = (lo.abs() * 0.1).max(0.5);
        (lo - m, hi + m)
    }
}

/// Axis texts of one chart.
struct AxisText<'a> {
    x_label: &'a str,
    y_label: &'a str,
    x_ticks: &'a [f64],
    y_ticks: &'a [f64],
    /// The cell the chart lives in (absolute pixels), for the axis labels.
    cell: ((i32, i32), (i32, i32)),
}

/// Draws grid and axes with plotters and returns the tick values it chose;
/// the labels themselves are drawn by [`draw_axis_text`].
fn draw_mesh<DB: DrawingBackend>(
    chart: &mut ChartContext<'_, DB, Chart2d>,
    n_x: usize,
    n_y: usize,
    x_grid: bool,
) -> AreaResult<DB, (Vec<f64>, Vec<f64>)> {
    // The label formatters are called once per labelled (bold) tick: record
    // the values and return empty labels.
    let xs = RefCell::new(Vec::new());
    let ys = RefCell::new(Vec::new());
    let fx = |v: &f64| {
        xs.borrow_mut().push(*v);
        String::new()
    };
    let fy = |v: &f64| {
        ys.borrow_mut().push(*v);
        String::new()
    };
    let mut mesh = chart.configure_mesh();
    mesh.x_labels(n_x)
        .y_labels(n_y)
        .x_label_formatter(&fx)
        .y_label_formatter(&fy)
        .max_light_lines(0)
        .bold_line_style(GRID)
        .axis_style(AXIS)
        .set_all_tick_mark_size(4);
    if !x_grid {
        mesh.disable_x_mesh();
    }
    mesh.draw()?;
    Ok((xs.into_inner(), ys.into_inner()))
}

fn draw_axis_text<DB: DrawingBackend>(
    p: &Painter<'_, DB>,
    chart: &ChartContext<'_, DB, Chart2d>,
    a: &AxisText<'_>,
) -> DrawResult<DB> {
    let (xr, yr) = chart.plotting_area().get_pixel_range();
    for (&v, label) in a.x_ticks.iter().zip(tick_labels(a.x_ticks)) {
        let (px, _) = chart.backend_coord(&(v, 0.0));
        p.text(
            &label,
            (px, yr.end + 7),
            Txt::new(TICK_SIZE, TICK_TEXT, HPos::Center, VPos::Top),
        )?;
    }
    for (&v, label) in a.y_ticks.iter().zip(tick_labels(a.y_ticks)) {
        let (_, py) = chart.backend_coord(&(0.0, v));
        p.text(
            &label,
            (xr.start - 8, py),
            Txt::new(TICK_SIZE, TICK_TEXT, HPos::Right, VPos::Center),
        )?;
    }
    let ((cell_x0, _), (_, cell_y1)) = a.cell;
    p.text(
        a.x_label,
        ((xr.start + xr.end) / 2, cell_y1 - 8),
        Txt::new(DESC_SIZE, TEXT, HPos::Center, VPos::Bottom),
    )?;
    p.text(
        a.y_label,
        (cell_x0 + 8, (yr.start + yr.end) / 2),
        Txt::new(DESC_SIZE, TEXT, HPos::Center, VPos::Top).vertical(),
    )
}

fn cell_rect<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>) -> ((i32, i32), (i32, i32)) {
    let (x0, y0) = area.get_base_pixel();
    let (w, h) = area.dim_in_pixel();
    ((x0, y0), (x0 + w as i32, y0 + h as i32))
}

// ---------------------------------------------------------------------------
// Line grid

/// Validated panel data: finite runs of points and axis ranges.
struct PreparedGrid {
    /// Series names in order of first appearance (index = palette slot).
    names: Vec<String>,
    /// Whether any series of that name has a visible band (for the legend).
    has_band: Vec<bool>,
    panels: Vec<PreparedPanel>,
}

struct PreparedPanel {
    title: String,
    x_label: String,
    y_label: String,
    x_range: (f64, f64),
    y_range: (f64, f64),
    series: Vec<PreparedSeries>,
}

/// Runs are contiguous finite stretches, so a NaN breaks a line instead of
/// being silently joined over.
struct PreparedSeries {
    colour: usize,
    lines: Vec<Vec<(f64, f64)>>,
    /// Each run: (x, lo, hi) with lo <= hi.
    bands: Vec<Vec<(f64, f64, f64)>>,
}

fn runs<T: Copy>(points: impl Iterator<Item = Option<T>>) -> Vec<Vec<T>> {
    let mut out: Vec<Vec<T>> = Vec::new();
    let mut cur = Vec::new();
    for p in points {
        match p {
            Some(p) => cur.push(p),
            None if !cur.is_empty() => out.push(std::mem::take(&mut cur)),
            None => {}
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

fn prepare_grid(rows: usize, cols: usize, panels: &[Panel]) -> Result<PreparedGrid, String> {
    if rows == 0 || cols == 0 {
        return Err(format!("grid {rows}×{cols} has no cells"));
    }
    if panels.is_empty() {
        return Err("no panels".into());
    }
    if rows * cols < panels.len() {
        return Err(format!(
            "{} panels do not fit a {rows}×{cols} grid",
            panels.len()
        ));
    }
    let mut names: Vec<String> = Vec::new();
    let mut has_band: Vec<bool> = Vec::new();
    let mut out = Vec::with_capacity(panels.len());
    for (pi, p) in panels.iter().enumerate() {
        let what = format!("panel {pi} ({:?})", p.title);
        if p.series.is_empty() {
            return Err(format!("{what} has no series"));
        }
        let (mut x0, mut x1) = (f64::INFINITY, f64::NEG_INFINITY);
        let (mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY);
        let mut series = Vec::with_capacity(p.series.len());
        for s in &p.series {
            let n = s.x.len();
            if s.mean.len() != n || s.lo.len() != n || s.hi.len() != n {
                return Err(format!(
                    "{what}, series {:?}: lengths differ (x {}, mean {}, lo {}, hi {})",
                    s.name,
                    n,
                    s.mean.len(),
                    s.lo.len(),
                    s.hi.len()
                ));
            }
            let colour = match names.iter().position(|m| *m == s.name) {
                Some(i) => i,
                None => {
                    names.push(s.name.clone());
                    has_band.push(false);
                    names.len() - 1
                }
            };
            let lines = runs((0..n).map(|i| {
                (s.x[i].is_finite() && s.mean[i].is_finite()).then_some((s.x[i], s.mean[i]))
            }));
            let bands: Vec<_> = runs((0..n).map(|i| {
                let (x, a, b) = (s.x[i], s.lo[i], s.hi[i]);
                (x.is_finite() && a.is_finite() && b.is_finite()).then(|| (x, a.min(b), a.max(b)))
            }))
            .into_iter()
            // A band of zero width everywhere is "no band": skip it so the
            // legend does not advertise one and no hairline is drawn.
            .filter(|r| r.len() > 1 && r.iter().any(|&(_, a, b)| b > a))
            .collect();
            for &(x, y) in lines.iter().flatten() {
                x0 = x0.min(x);
                x1 = x1.max(x);
                y0 = y0.min(y);
                y1 = y1.max(y);
            }
            for &(x, a, b) in bands.iter().flatten() {
                x0 = x0.min(x);
                x1 = x1.max(x);
                y0 = y0.min(a);
                y1 = y1.max(b);
            }
            has_band[colour] |= !bands.is_empty();
            series.push(PreparedSeries {
                colour,
                lines,
                bands,
            });
        }
        if x0 > x1 {
            return Err(format!("{what} has no finite points"));
        }
        let y_range = match p.y_range {
            Some((a, b)) if a.is_finite() && b.is_finite() && a < b => (a, b),
            Some((a, b)) => return Err(format!("{what}: invalid y_range ({a}, {b})")),
            None => padded(y0, y1, 0.05),
        };
        let x_range = if x1 > x0 {
            (x0, x1)
        } else {
            padded(x0, x1, 0.0)
        };
        out.push(PreparedPanel {
            title: p.title.clone(),
            x_label: p.x_label.clone(),
            y_label: p.y_label.clone(),
            x_range,
            y_range,
            series,
        });
    }
    Ok(PreparedGrid {
        names,
        has_band,
        panels: out,
    })
}

/// Splits a polyline into the pieces inside `lo <= y <= hi`, with exact
/// crossing points at the borders.
fn clip_polyline(pts: &[(f64, f64)], lo: f64, hi: f64) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
    for w in pts.windows(2) {
        let ((xa, ya), (xb, yb)) = (w[0], w[1]);
        // Parametric range t in [t0, t1] of the segment inside the slab.
        let (mut t0, mut t1) = (0.0f64, 1.0f64);
        let dy = yb - ya;
        if dy == 0.0 {
            if ya < lo || ya > hi {
                continue;
            }
        } else {
            let (ta, tb) = ((lo - ya) / dy, (hi - ya) / dy);
            t0 = t0.max(ta.min(tb));
            t1 = t1.min(ta.max(tb));
            if t0 > t1 {
                continue;
            }
        }
        let at = |t: f64| (xa + t * (xb - xa), (ya + t * dy).clamp(lo, hi));
        let (a, b) = (at(t0), at(t1));
        match out.last_mut() {
            // Continue the current piece when this segment starts where it ended.
            Some(piece) if t0 == 0.0 && piece.last() == Some(&a) => piece.push(b),
            _ => out.push(vec![a, b]),
        }
    }
    out
}

/// Clips a polygon to the horizontal slab `lo <= y <= hi`
/// (Sutherland–Hodgman against its two edges).
fn clip_polygon(poly: &[(f64, f64)], lo: f64, hi: f64) -> Vec<(f64, f64)> {
    fn half(poly: &[(f64, f64)], edge: f64, keep_above: bool) -> Vec<(f64, f64)> {
        let inside = |p: &(f64, f64)| if keep_above { p.1 >= edge } else { p.1 <= edge };
        let cross = |a: (f64, f64), b: (f64, f64)| {
            let t = (edge - a.1) / (b.1 - a.1);
            (a.0 + t * (b.0 - a.0), edge)
        };
        let mut out = Vec::with_capacity(poly.len() + 4);
        for (i, &b) in poly.iter().enumerate() {
            let a = poly[(i + poly.len() - 1) % poly.len()];
            match (inside(&a), inside(&b)) {
                (true, true) => out.push(b),
                (true, false) => out.push(cross(a, b)),
                (false, true) => {
                    out.push(cross(a, b));
                    out.push(b);
                }
                (false, false) => {}
            }
        }
        out
    }
    if poly.is_empty() {
        return Vec::new();
    }
    let above = half(poly, lo, true);
    if above.is_empty() {
        return above;
    }
    half(&above, hi, false)
}

/// Legend entries wrapped into centred rows that fit the figure width.
struct LegendLayout {
    /// Per row: the entries (name index, x of the entry's left edge).
    rows: Vec<Vec<(usize, i32)>>,
    height: u32,
}

const SAMPLE_W: i32 = 30;
const SAMPLE_GAP: i32 = 7;
const ENTRY_GAP: i32 = 28;

fn legend_layout(names: &[String], width: u32) -> LegendLayout {
    let entry_w: Vec<i32> = names
        .iter()
        .map(|n| SAMPLE_W + SAMPLE_GAP + text_width(n, LEGEND_SIZE))
        .collect();
    let avail = width as i32 - 40;
    let mut rows: Vec<Vec<(usize, i32)>> = Vec::new();
    let mut widths: Vec<i32> = Vec::new();
    for (i, &w) in entry_w.iter().enumerate() {
        match (rows.last_mut(), widths.last_mut()) {
            (Some(row), Some(rw)) if *rw + ENTRY_GAP + w <= avail => {
                row.push((i, *rw + ENTRY_GAP));
                *rw += ENTRY_GAP + w;
            }
            _ => {
                rows.push(vec![(i, 0)]);
                widths.push(w);
            }
        }
    }
    for (row, w) in rows.iter_mut().zip(&widths) {
        let left = (width as i32 - w) / 2;
        for e in row.iter_mut() {
            e.1 += left;
        }
    }
    let height = rows.len() as u32 * LEGEND_ROW_H + 6;
    LegendLayout { rows, height }
}

struct GridFigure<'a> {
    title: &'a str,
    title_h: u32,
    rows: usize,
    cols: usize,
    legend: &'a LegendLayout,
    prepared: &'a PreparedGrid,
}

impl Figure for GridFigure<'_> {
    fn draw<DB: DrawingBackend>(&self, p: &Painter<'_, DB>) -> DrawResult<DB> {
        let root = p.root;
        root.fill(&WHITE)?;
        let (w, _) = root.dim_in_pixel();
        if !self.title.is_empty() {
            p.text(
                self.title,
                (w as i32 / 2, self.title_h as i32 / 2 + 4),
                Txt::new(TITLE_SIZE, TEXT, HPos::Center, VPos::Center),
            )?;
        }
        let g = self.prepared;
        for (ri, row) in self.legend.rows.iter().enumerate() {
            let y = self.title_h as i32 + (ri as i32 * 2 + 1) * LEGEND_ROW_H as i32 / 2 + 2;
            for &(i, x) in row {
                let c = PALETTE[i % PALETTE.len()];
                if g.has_band[i] {
                    root.draw(&Rectangle::new(
                        [(x, y - 6), (x + SAMPLE_W, y + 6)],
                        c.mix(BAND_ALPHA * 1.5).filled(),
                    ))?;
                }
                root.draw(&PathElement::new(
                    vec![(x, y), (x + SAMPLE_W, y)],
                    c.stroke_width(2),
                ))?;
                p.text(
                    &g.names[i],
                    (x + SAMPLE_W + SAMPLE_GAP, y),
                    Txt::new(LEGEND_SIZE, TEXT, HPos::Left, VPos::Center),
                )?;
            }
        }
        let (_, body) = root.split_vertically(self.title_h + self.legend.height);
        let cells = body.split_evenly((self.rows, self.cols));
        for (panel, cell) in g.panels.iter().zip(&cells) {
            draw_panel(p, cell, panel)?;
        }
        Ok(())
    }
}

fn draw_panel<DB: DrawingBackend>(
    p: &Painter<'_, DB>,
    cell: &DrawingArea<DB, Shift>,
    panel: &PreparedPanel,
) -> DrawResult<DB> {
    let rect = cell_rect(cell);
    let mut chart = ChartBuilder::on(cell)
        .margin_top(32)
        .margin_bottom(4)
        .margin_left(4)
        .margin_right(18)
        .x_label_area_size(44)
        .y_label_area_size(62)
        .build_cartesian_2d(
            panel.x_range.0..panel.x_range.1,
            panel.y_range.0..panel.y_range.1,
        )?;
    let (x_ticks, y_ticks) = draw_mesh(&mut chart, 8, 8, true)?;
    // Clip to the y range ourselves: plotters clamps out-of-range points to
    // the border, which would draw values above a fixed y_range as a flat
    // line along the top.
    let (lo, hi) = panel.y_range;
    // All bands first, then all lines: no band can cover another's line.
    for s in &panel.series {
        let c = PALETTE[s.colour % PALETTE.len()];
        for run in &s.bands {
            let outline: Vec<(f64, f64)> = run
                .iter()
                .map(|&(x, _, hi)| (x, hi))
                .chain(run.iter().rev().map(|&(x, lo, _)| (x, lo)))
                .collect();
            let clipped = clip_polygon(&outline, lo, hi);
            if clipped.len() >= 3 {
                chart.draw_series(std::iter::once(Polygon::new(
                    clipped,
                    c.mix(BAND_ALPHA).filled(),
                )))?;
            }
        }
    }
    for s in &panel.series {
        let c = PALETTE[s.colour % PALETTE.len()];
        for run in &s.lines {
            if let [pt] = run[..] {
                // A lone point has no segment to draw; show it as a dot.
                if (lo..=hi).contains(&pt.1) {
                    chart.draw_series(std::iter::once(Circle::new(pt, 3, c.filled())))?;
                }
                continue;
            }
            for piece in clip_polyline(run, lo, hi) {
                chart.draw_series(LineSeries::new(piece, c.stroke_width(2)))?;
            }
        }
    }
    let ((x0, y0), (x1, _)) = rect;
    p.text(
        &panel.title,
        ((x0 + x1) / 2, y0 + 8),
        Txt::new(CAPTION_SIZE, TEXT, HPos::Center, VPos::Top),
    )?;
    draw_axis_text(
        p,
        &chart,
        &AxisText {
            x_label: &panel.x_label,
            y_label: &panel.y_label,
            x_ticks: &x_ticks,
            y_ticks: &y_ticks,
            cell: rect,
        },
    )
}

// ---------------------------------------------------------------------------
// Histogram

struct HistFigure<'a> {
    title: &'a str,
    x_label: &'a str,
    edges: &'a [f64],
    counts: &'a [u64],
    markers: &'a [(String, f64)],
}

/// Bars in a muted blue-grey so the coloured markers stand out.
const BAR: RGBColor = RGBColor(0x86, 0xA3, 0xC0);
/// Marker colours: the palette without its blue (too close to the bars).
const MARKER_COLOURS: [RGBColor; 7] = [
    PALETTE[1], PALETTE[2], PALETTE[3], PALETTE[7], PALETTE[4], PALETTE[5], PALETTE[6],
];

impl Figure for HistFigure<'_> {
    fn draw<DB: DrawingBackend>(&self, p: &Painter<'_, DB>) -> DrawResult<DB> {
        let root = p.root;
        root.fill(&WHITE)?;
        let (w, _) = root.dim_in_pixel();
        let marker_xs = self.markers.iter().map(|m| m.1);
        let lo = marker_xs.clone().fold(self.edges[0], f64::min);
        let hi = marker_xs.fold(self.edges[self.edges.len() - 1], f64::max);
        let (x0, x1) = padded(lo, hi, 0.03);
        let max_count = self.counts.iter().copied().max().unwrap_or(0).max(1) as f64;
        // Head room above the tallest bar for the marker legend.
        let y1 = max_count * if self.markers.is_empty() { 1.06 } else { 1.22 };

        let top = if self.title.is_empty() { 12 } else { TITLE_H };
        let mut chart = ChartBuilder::on(root)
            .margin_top(top)
            .margin_bottom(4)
            .margin_left(6)
            .margin_right(24)
            .x_label_area_size(48)
            .y_label_area_size(66)
            .build_cartesian_2d(x0..x1, 0.0..y1)?;
        let (x_ticks, y_ticks) = draw_mesh(&mut chart, 10, 6, false)?;
        let bars = || {
            self.edges
                .windows(2)
                .zip(self.counts)
                .filter(|(_, &c)| c > 0)
                .map(|(e, &c)| [(e[0], 0.0), (e[1], c as f64)])
        };
        chart.draw_series(bars().map(|r| Rectangle::new(r, BAR.filled())))?;
        // Thin white outlines separate adjacent bars.
        chart.draw_series(bars().map(|r| Rectangle::new(r, WHITE.stroke_width(1))))?;
        for (i, (_, x)) in self.markers.iter().enumerate() {
            let c = MARKER_COLOURS[i % MARKER_COLOURS.len()];
            chart.draw_series(DashedLineSeries::new(
                vec![(*x, 0.0), (*x, y1)],
                8,
                5,
                c.stroke_width(2),
            ))?;
        }
        if !self.title.is_empty() {
            p.text(
                self.title,
                (w as i32 / 2, TITLE_H as i32 / 2 + 2),
                Txt::new(HIST_TITLE_SIZE, TEXT, HPos::Center, VPos::Center),
            )?;
        }
        draw_axis_text(
            p,
            &chart,
            &AxisText {
                x_label: self.x_label,
                y_label: "count",
                x_ticks: &x_ticks,
                y_ticks: &y_ticks,
                cell: cell_rect(root),
            },
        )?;
        self.draw_legend(p, &chart)
    }
}

impl HistFigure<'_> {
    /// Marker legend in the upper right corner of the plot, on a translucent
    /// white box so bars and markers behind it stay faintly visible.
    fn draw_legend<DB: DrawingBackend>(
        &self,
        p: &Painter<'_, DB>,
        chart: &ChartContext<'_, DB, Chart2d>,
    ) -> DrawResult<DB> {
        if self.markers.is_empty() {
            return Ok(());
        }
        let labels: Vec<String> = self
            .markers
            .iter()
            .map(|(l, x)| format!("{l} = {}", fmt_value(*x)))
            .collect();
        let text_w = labels
            .iter()
            .map(|l| text_width(l, HIST_LEGEND_SIZE))
            .max()
            .unwrap_or(0);
        const ROW: i32 = 22;
        const PAD: i32 = 9;
        let (xr, yr) = chart.plotting_area().get_pixel_range();
        let box_w = PAD + SAMPLE_W + SAMPLE_GAP + text_w + PAD;
        let box_h = PAD + ROW * labels.len() as i32 + PAD - 6;
        let (bx1, by0) = (xr.end - 8, yr.start + 8);
        let bx0 = bx1 - box_w;
        p.root.draw(&Rectangle::new(
            [(bx0, by0), (bx1, by0 + box_h)],
            WHITE.mix(0.92).filled(),
        ))?;
        p.root.draw(&Rectangle::new(
            [(bx0, by0), (bx1, by0 + box_h)],
            RGBColor(190, 190, 190).stroke_width(1),
        ))?;
        for (i, label) in labels.iter().enumerate() {
            let c = MARKER_COLOURS[i % MARKER_COLOURS.len()];
            let y = by0 + PAD + ROW * i as i32 + ROW / 2 - 3;
            let x = bx0 + PAD;
            // A dashed sample, matching the marker lines.
            for seg in [(0, 8), (13, 21), (26, SAMPLE_W)] {
                p.root.draw(&PathElement::new(
                    vec![(x + seg.0, y), (x + seg.1, y)],
                    c.stroke_width(2),
                ))?;
            }
            p.text(
                label,
                (x + SAMPLE_W + SAMPLE_GAP, y),
                Txt::new(HIST_LEGEND_SIZE, TEXT, HPos::Left, VPos::Center),
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A];
    const METHODS: [&str; 5] = ["CQL", "SAC", "BC", "DT", "UWDT"];

    /// A fresh directory per test (tests run in parallel in one process).
    fn temp_dir(tag: &str) -> PathBuf {
        static N: AtomicUsize = AtomicUsize::new(0);
        let dir = std::env::temp_dir().join(format!(
            "uwdt-report-{tag}-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// Deterministic pseudo-noise in [-1, 1] (no rand dependency).
    fn noise(i: usize, j: usize) -> f64 {
        let h = (i as u64 * 2_654_435_761 + j as u64 * 40_503 + 12_345) % 10_007;
        h as f64 / 10_007.0 * 2.0 - 1.0
    }

    /// Realistic-looking curves: per-method speed (0–16 m/s) or reward (0–1)
    /// over decision steps 1..=22, with a band that widens over time.
    fn series(method: usize, panel: usize, reward: bool) -> Series {
        let x: Vec<f64> = (1..=22).map(f64::from).collect();
        let (scale, width) = if reward { (1.0, 0.06) } else { (16.0, 0.8) };
        let target = [0.55, 0.45, 0.62, 0.72, 0.85][method] - 0.04 * panel as f64;
        let mean: Vec<f64> = x
            .iter()
            .enumerate()
            .map(|(i, &t)| {
                let rise = 1.0 - (-t / (3.0 + method as f64)).exp();
                (scale * (target * rise + 0.02 * noise(i, method + 7 * panel))).clamp(0.0, scale)
            })
            .collect();
        let half: Vec<f64> = (0..x.len())
            .map(|i| width * (1.0 + i as f64 / 22.0) * (1.0 + 0.3 * noise(i, method)))
            .collect();
        Series {
            name: METHODS[method].into(),
            lo: mean.iter().zip(&half).map(|(m, h)| m - h).collect(),
            hi: mean.iter().zip(&half).map(|(m, h)| m + h).collect(),
            x,
            mean,
        }
    }

    fn panels() -> Vec<Panel> {
        let scenarios = ["highway", "merge", "roundabout"];
        let mut out = Vec::new();
        for reward in [false, true] {
            for (pi, sc) in scenarios.iter().enumerate() {
                out.push(Panel {
                    title: format!("{sc}: {}", if reward { "reward" } else { "speed" }),
                    x_label: "decision step".into(),
                    y_label: if reward { "reward" } else { "speed (m/s)" }.into(),
                    series: (0..METHODS.len()).map(|m| series(m, pi, reward)).collect(),
                    y_range: reward.then_some((0.0, 1.0)),
                });
            }
        }
        out
    }

    /// Bins of an entropy-like distribution over 0.9–1.6 nats.
    fn entropy_hist() -> (Vec<f64>, Vec<u64>, Vec<(String, f64)>) {
        let edges: Vec<f64> = (0..=35).map(|i| 0.9 + 0.02 * f64::from(i)).collect();
        let counts = (0..35)
            .map(|i| {
                let c = 0.9 + 0.02 * (i as f64 + 0.5);
                let g = (-((c - 1.3) / 0.12).powi(2) / 2.0).exp();
                (400.0 * g * (1.0 + 0.15 * noise(i, 3))).round() as u64
            })
            .collect();
        let markers = vec![("H_min".to_string(), 0.994), ("H_max".to_string(), 1.512)];
        (edges, counts, markers)
    }

    fn check_outputs(paths: &[PathBuf; 2], texts: &[&str]) {
        let png = std::fs::read(&paths[0]).unwrap();
        assert!(png.len() > 5_000, "PNG too small: {} bytes", png.len());
        assert_eq!(png[..8], PNG_SIGNATURE);
        let svg = std::fs::read_to_string(&paths[1]).unwrap();
        assert!(svg.contains("<svg"));
        for t in texts {
            assert!(svg.contains(t), "SVG lacks {t:?}");
        }
    }

    #[test]
    fn line_grid_writes_png_and_svg() {
        let dir = temp_dir("grid");
        let panels = panels();
        let paths = line_grid(
            &dir.join("fig.speed"),
            "Closed-loop evaluation",
            2,
            3,
            &panels,
        )
        .unwrap();
        assert_eq!(paths[0], dir.join("fig.speed.png"));
        assert_eq!(paths[1], dir.join("fig.speed.svg"));
        let mut texts: Vec<&str> = METHODS.to_vec();
        texts.extend(panels.iter().map(|p| p.title.as_str()));
        texts.push("Closed-loop evaluation");
        check_outputs(&paths, &texts);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn histogram_writes_png_and_svg() {
        let dir = temp_dir("hist");
        let (edges, counts, markers) = entropy_hist();
        let paths = histogram(
            &dir.join("entropy"),
            "Action entropy",
            "entropy (nats)",
            &edges,
            &counts,
            &markers,
        )
        .unwrap();
        check_outputs(
            &paths,
            &["Action entropy", "H_min = 0.994", "H_max = 1.512"],
        );
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn same_input_same_bytes() {
        let dir = temp_dir("det");
        let panels = panels();
        let a = line_grid(&dir.join("a"), "t", 2, 3, &panels).unwrap();
        let b = line_grid(&dir.join("b"), "t", 2, 3, &panels).unwrap();
        for (pa, pb) in a.iter().zip(&b) {
            assert_eq!(std::fs::read(pa).unwrap(), std::fs::read(pb).unwrap());
        }
        let (edges, counts, markers) = entropy_hist();
        let a = histogram(&dir.join("ha"), "h", "x", &edges, &counts, &markers).unwrap();
        let b = histogram(&dir.join("hb"), "h", "x", &edges, &counts, &markers).unwrap();
        for (pa, pb) in a.iter().zip(&b) {
            assert_eq!(std::fs::read(pa).unwrap(), std::fs::read(pb).unwrap());
        }
        std::fs::remove_dir_all(dir).unwrap();
    }

    fn assert_data_err(r: Result<[PathBuf; 2], FigureError>, stem: &Path, needle: &str) {
        match r {
            Err(e @ FigureError::Data { .. }) => {
                let msg = e.to_string();
                assert!(msg.contains(&stem.display().to_string()), "{msg}");
                assert!(msg.contains(needle), "{msg}");
            }
            other => panic!("expected Data error, got {other:?}"),
        }
        assert!(!with_ext(stem, "png").exists());
        assert!(!with_ext(stem, "svg").exists());
    }

    #[test]
    fn bad_input_is_a_data_error_naming_the_file() {
        let dir = temp_dir("bad");
        let stem = dir.join("broken");
        let good = panels();

        let mut p = good.clone();
        p[1].series[2].lo.pop();
        assert_data_err(line_grid(&stem, "t", 2, 3, &p), &stem, "lengths differ");
        assert_data_err(line_grid(&stem, "t", 1, 3, &good), &stem, "do not fit");
        assert_data_err(line_grid(&stem, "t", 2, 3, &[]), &stem, "no panels");
        assert_data_err(line_grid(&stem, "t", 0, 3, &good), &stem, "no cells");
        let mut p = good.clone();
        p[0].series.clear();
        assert_data_err(line_grid(&stem, "t", 2, 3, &p), &stem, "no series");
        let mut p = good.clone();
        p[0].y_range = Some((1.0, 1.0));
        assert_data_err(line_grid(&stem, "t", 2, 3, &p), &stem, "y_range");
        let mut p = good.clone();
        for s in &mut p[0].series {
            s.mean.iter_mut().for_each(|m| *m = f64::NAN);
            s.lo.iter_mut().for_each(|m| *m = f64::NAN);
        }
        assert_data_err(line_grid(&stem, "t", 2, 3, &p), &stem, "no finite points");

        let (edges, counts, markers) = entropy_hist();
        assert_data_err(
            histogram(&stem, "h", "x", &edges[1..], &counts, &markers),
            &stem,
            "edges",
        );
        assert_data_err(
            histogram(&stem, "h", "x", &[0.0], &[], &[]),
            &stem,
            "no bins",
        );
        let mut e = edges.clone();
        e.swap(3, 4);
        assert_data_err(
            histogram(&stem, "h", "x", &e, &counts, &markers),
            &stem,
            "increasing",
        );
        let bad_marker = vec![("H".to_string(), f64::INFINITY)];
        assert_data_err(
            histogram(&stem, "h", "x", &edges, &counts, &bad_marker),
            &stem,
            "marker",
        );
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn non_finite_points_are_skipped() {
        let dir = temp_dir("nan");
        let mut p = panels();
        p.truncate(2);
        p[0].series[0].mean[5] = f64::NAN;
        p[0].series[1].hi[7] = f64::INFINITY;
        p[1].series[2].x[0] = f64::NAN;
        // No band at all for one series: lo = hi = mean.
        let s = &mut p[1].series[3];
        s.lo = s.mean.clone();
        s.hi = s.mean.clone();
        let paths = line_grid(&dir.join("nan"), "", 1, 2, &p).unwrap();
        check_outputs(&paths, &["CQL", "UWDT"]);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn tick_labels_use_just_enough_decimals() {
        let l = |t: &[f64]| tick_labels(t);
        assert_eq!(l(&[5.0, 10.0, 15.0]), ["5", "10", "15"]);
        assert_eq!(l(&[0.0, 0.2, 0.4]), ["0.0", "0.2", "0.4"]);
        assert_eq!(l(&[0.25, 0.5, 0.75]), ["0.25", "0.50", "0.75"]);
        assert_eq!(l(&[-0.0, 1e-5, 2e-5]), ["0.00000", "0.00001", "0.00002"]);
        assert_eq!(l(&[0.1 + 0.2, 0.4]), ["0.3", "0.4"]);
        assert_eq!(l(&[3.0]), ["3"]);
        assert!(l(&[]).is_empty());
    }

    #[test]
    fn clipping_keeps_the_inside_exactly() {
        // A tent 0 -> 2 -> 0 clipped to y <= 1 leaves two rising/falling pieces.
        let pieces = clip_polyline(&[(0.0, 0.0), (1.0, 2.0), (2.0, 0.0)], -1.0, 1.0);
        assert_eq!(
            pieces,
            vec![vec![(0.0, 0.0), (0.5, 1.0)], vec![(1.5, 1.0), (2.0, 0.0)]]
        );
        let pieces = clip_polyline(&[(0.0, 0.0), (1.0, 0.5), (2.0, 0.2)], 0.0, 1.0);
        assert_eq!(pieces, vec![vec![(0.0, 0.0), (1.0, 0.5), (2.0, 0.2)]]);
        assert!(clip_polyline(&[(0.0, 5.0), (1.0, 6.0)], 0.0, 1.0).is_empty());
        // A square 0..2 clipped to 0.5..1.5 in y.
        let sq = [(0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0)];
        let c = clip_polygon(&sq, 0.5, 1.5);
        assert!(c.iter().all(|p| (0.5..=1.5).contains(&p.1)));
        assert_eq!(c.len(), 4);
        assert!(clip_polygon(&sq, 3.0, 4.0).is_empty());
    }

    /// Writes the example figures to `$UWDT_REPORT_FIGS` (for looking at
    /// them); a no-op when the variable is unset.
    #[test]
    fn write_examples_when_asked() {
        let Some(dir) = std::env::var_os("UWDT_REPORT_FIGS") else {
            return;
        };
        let dir = PathBuf::from(dir);
        let g = line_grid(&dir.join("grid"), "Closed-loop evaluation", 2, 3, &panels()).unwrap();
        let (edges, counts, markers) = entropy_hist();
        let h = histogram(
            &dir.join("entropy"),
            "Action entropy of UWDT",
            "entropy (nats)",
            &edges,
            &counts,
            &markers,
        )
        .unwrap();
        // Narrow figure: legend wrapping, a gap (NaN), a band-less series
        // and names beyond the palette, no title.
        let mut narrow = panels();
        narrow.truncate(1);
        let s = &mut narrow[0].series;
        s[0].mean[9] = f64::NAN;
        s[4].lo = s[4].mean.clone();
        s[4].hi = s[4].mean.clone();
        for k in 0..5 {
            let mut extra = series(k, 1, false);
            extra.name = format!("ablation-{k}");
            extra.mean.iter_mut().for_each(|m| *m *= 0.6);
            s.push(extra);
        }
        let n = line_grid(&dir.join("narrow"), "", 1, 1, &narrow).unwrap();
        for p in g.iter().chain(&h).chain(&n) {
            println!("{} {}", p.display(), std::fs::metadata(p).unwrap().len());
        }
    }
}
