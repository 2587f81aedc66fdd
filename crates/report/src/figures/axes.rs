//! One chart's frame: axis ranges, grid lines and axes (drawn by plotters),
//! and the tick and axis labels (drawn by the [`Painter`]).

use std::cell::RefCell;

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, VPos};

use super::text::{tick_labels, Painter, Txt};
use super::{AreaResult, DrawResult, AXIS, DESC_SIZE, GRID, TEXT, TICK_SIZE, TICK_TEXT};

/// The coordinate system of every chart here.
pub(super) type Chart2d = Cartesian2d<RangedCoordf64, RangedCoordf64>;

/// Pads a degenerate range so plotters gets a non-empty axis.
pub(super) fn padded(lo: f64, hi: f64, frac: f64) -> (f64, f64) {
    if hi > lo {
        let m = (hi - lo) * frac;
        (lo - m, hi + m)
    } else {
        let m = (lo.abs() * 0.1).max(0.5);
        (lo - m, hi + m)
    }
}

/// Axis texts of one chart.
pub(super) struct AxisText<'a> {
    pub(super) x_label: &'a str,
    pub(super) y_label: &'a str,
    pub(super) x_ticks: &'a [f64],
    pub(super) y_ticks: &'a [f64],
    /// The cell the chart lives in (absolute pixels), for the axis labels.
    pub(super) cell: ((i32, i32), (i32, i32)),
}

/// Draws grid and axes with plotters and returns the tick values it chose;
/// the labels themselves are drawn by [`draw_axis_text`].
pub(super) fn draw_mesh<DB: DrawingBackend>(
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

pub(super) fn draw_axis_text<DB: DrawingBackend>(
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

pub(super) fn cell_rect<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
) -> ((i32, i32), (i32, i32)) {
    let (x0, y0) = area.get_base_pixel();
    let (w, h) = area.dim_in_pixel();
    ((x0, y0), (x0 + w as i32, y0 + h as i32))
}
