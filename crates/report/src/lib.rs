//! # uwdt-report — figures and tables of the study
//!
//! Plots study results to PNG and SVG (plotters): grids of line panels with
//! confidence bands and a shared legend ([`line_grid`]), and histograms with
//! marker lines ([`histogram`]). Text uses an embedded DejaVu Sans, so figures
//! look the same on every machine.

pub mod figures;
mod glyphs;

pub use figures::{histogram, line_grid, FigureError, Panel, Series};
