//! The histogram: bars from precomputed bins, dashed marker lines and the
//! marker legend.

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, VPos};

use super::axes::{cell_rect, draw_axis_text, draw_mesh, padded, AxisText, Chart2d};
use super::output::Figure;
use super::text::{fmt_value, text_width, Painter, Txt};
use super::{
    DrawResult, HIST_LEGEND_SIZE, HIST_TITLE_SIZE, PALETTE, SAMPLE_GAP, SAMPLE_W, TEXT, TITLE_H,
};

/// A histogram whose bins and markers the caller has validated.
pub(super) struct HistFigure<'a> {
    pub(super) title: &'a str,
    pub(super) x_label: &'a str,
    pub(super) edges: &'a [f64],
    pub(super) counts: &'a [u64],
    pub(super) markers: &'a [(String, f64)],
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
