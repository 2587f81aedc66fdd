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
//!
//! This file holds the public API and the style shared by both figure kinds
//! (palette, sizes, colours). The submodules:
//! - `grid` and `hist`: validating and drawing each figure kind;
//! - `axes`: grid lines, axes, tick and axis labels of one chart;
//! - `clip`: clipping lines and bands to a fixed y range;
//! - `text`: the embedded font and glyph-by-glyph text placement;
//! - `output`: rendering a figure to PNG and SVG and writing both files.

use std::path::{Path, PathBuf};

use plotters::prelude::*;

mod axes;
mod clip;
mod grid;
mod hist;
mod output;
#[cfg(test)]
mod tests;
// Crate-visible only for `FONT_BYTES`, which the glyph metrics' tests parse.
pub(crate) mod text;

use grid::{legend_layout, prepare_grid, GridFigure};
use hist::HistFigure;
use output::write_both;
use text::ensure_font;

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

/// Legend samples (a short line, or a dashed one for histogram markers) and
/// the gap between sample and name.
const SAMPLE_W: i32 = 30;
const SAMPLE_GAP: i32 = 7;

/// Errors of the drawing backend `DB`, as plotters' drawing areas report them.
type AreaResult<DB, T> = Result<T, DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;
type DrawResult<DB> = AreaResult<DB, ()>;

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

fn data_err(stem: &Path, message: String) -> FigureError {
    FigureError::Data {
        file: stem.display().to_string(),
        message,
    }
}
