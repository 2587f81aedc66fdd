//! `uwdt parity`: replay highway-env's recorded traces and compare every vehicle, reward
//! and grid.

use anyhow::{bail, Context, Result};
use clap::Args;
use std::path::PathBuf;
use std::sync::Arc;
use uwdt_sim::RoadNetwork;

#[derive(Args)]
pub struct ParityArgs {
    /// Folder of traces (`<name>.json` with `<name>_grid.npy`), e.g. made by tools/reference/record.py.
    #[arg(long)]
    fixtures: PathBuf,
    /// Print every mismatch, not only the first of each trace.
    #[arg(long)]
    verbose: bool,
}

pub fn run(a: ParityArgs) -> Result<()> {
    let net = Arc::new(RoadNetwork::roundabout());
    let dir = &a.fixtures;
    let entries = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read fixtures folder {}", dir.display()))?;
    let mut traces: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let n = p
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            n.ends_with(".json")
                && !matches!(
                    n.as_str(),
                    "index.json" | "network.json" | "primitives.json"
                )
        })
        .collect();
    traces.sort();
    if traces.is_empty() {
        bail!("no trace files (*.json) in {}", dir.display());
    }
    outln!(
        "{:<24} {:>5} {:>6} {:>5} {:>10} {:>10} {:>10} {:>9} {:>6}  result",
        "trace",
        "steps",
        "frames",
        "grids",
        "max |dpos|",
        "max |dhdg|",
        "max |dv|",
        "max |dgrid|",
        "ties"
    );
    let mut bad = 0;
    for p in &traces {
        let r = uwdt_sim::trace::check_trace(p, &net, Default::default())?;
        outln!(
            "{:<24} {:>5} {:>6} {:>5} {:>10.1e} {:>10.1e} {:>10.1e} {:>9.1e} {:>6}  {}",
            r.name,
            r.steps,
            r.frames,
            r.grids,
            r.max_position_dev,
            r.max_heading_dev,
            r.max_speed_dev,
            r.max_grid_dev,
            r.grid_edge_ties,
            if r.ok() {
                "ok".to_string()
            } else {
                format!("MISMATCH: {}", r.mismatches[0])
            }
        );
        if !r.ok() {
            bad += 1;
            if a.verbose {
                for m in &r.mismatches[1..] {
                    outln!("    {m}");
                }
            }
        }
    }
    outln!("{} traces: {} ok, {} mismatched (tolerance 1e-6 on positions, headings, speeds and grid cells)", traces.len(), traces.len() - bad, bad);
    if bad > 0 {
        return Err(CheckFailed(format!(
            "{bad} of {} traces differ from highway-env",
            traces.len()
        ))
        .into());
    }
    Ok(())
}

/// A check that ran and failed (exit code 1).
#[derive(Debug)]
pub struct CheckFailed(pub String);

impl std::fmt::Display for CheckFailed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for CheckFailed {}
