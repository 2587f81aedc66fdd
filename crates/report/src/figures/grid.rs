//! The line grid: validating panels into finite runs and axis ranges, the
//! shared legend's layout, and drawing the legend and every panel.

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, VPos};

use super::axes::{cell_rect, draw_axis_text, draw_mesh, padded, AxisText};
use super::clip::{clip_polygon, clip_polyline};
use super::output::Figure;
use super::text::{text_width, Painter, Txt};
use super::{
    DrawResult, Panel, BAND_ALPHA, CAPTION_SIZE, LEGEND_ROW_H, LEGEND_SIZE, PALETTE, SAMPLE_GAP,
    SAMPLE_W, TEXT, TITLE_SIZE,
};

/// Validated panel data: finite runs of points and axis ranges.
pub(super) struct PreparedGrid {
    /// Series names in order of first appearance (index = palette slot).
    pub(super) names: Vec<String>,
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

pub(super) fn prepare_grid(
    rows: usize,
    cols: usize,
    panels: &[Panel],
) -> Result<PreparedGrid, String> {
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

/// Legend entries wrapped into centred rows that fit the figure width.
pub(super) struct LegendLayout {
    /// Per row: the entries (name index, x of the entry's left edge).
    rows: Vec<Vec<(usize, i32)>>,
    pub(super) height: u32,
}

/// Horizontal gap between two legend entries of a row.
const ENTRY_GAP: i32 = 28;

pub(super) fn legend_layout(names: &[String], width: u32) -> LegendLayout {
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

/// A validated line grid with its title strip and legend laid out.
pub(super) struct GridFigure<'a> {
    pub(super) title: &'a str,
    pub(super) title_h: u32,
    pub(super) rows: usize,
    pub(super) cols: usize,
    pub(super) legend: &'a LegendLayout,
    pub(super) prepared: &'a PreparedGrid,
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
