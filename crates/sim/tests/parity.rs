//! Parity with highway-env 1.12.1: replay every recorded trace (the reference's golden
//! traces, copied into `tests/fixtures/golden`, and this repository's own fixtures) and
//! compare every vehicle, frame, reward and grid.

use std::path::{Path, PathBuf};

fn fixtures(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(name)
}
use std::sync::Arc;
use uwdt_sim::trace::{check_trace, Tolerance};
use uwdt_sim::RoadNetwork;

fn traces_in(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| {
            let n = p.file_name().unwrap().to_string_lossy().to_string();
            n.ends_with(".json")
                && !["index.json", "network.json", "primitives.json"].contains(&n.as_str())
        })
        .collect();
    v.sort();
    v
}

fn check_dir(dir: &Path, min_traces: usize) {
    let net = Arc::new(RoadNetwork::roundabout());
    let traces = traces_in(dir);
    assert!(
        traces.len() >= min_traces,
        "expected at least {min_traces} traces in {}",
        dir.display()
    );
    let mut failures = Vec::new();
    for p in &traces {
        let r = check_trace(p, &net, Tolerance::default()).unwrap_or_else(|e| panic!("{e}"));
        eprintln!(
            "{:<22} steps {:>2} frames {:>3} grids {} | max dev pos {:.1e} head {:.1e} speed {:.1e} grid {:.1e} (edge ties {})",
            r.name, r.steps, r.frames, r.grids, r.max_position_dev, r.max_heading_dev, r.max_speed_dev, r.max_grid_dev, r.grid_edge_ties
        );
        if !r.ok() {
            failures.push(format!("{}: {}", r.name, r.mismatches[0]));
        }
    }
    assert!(
        failures.is_empty(),
        "{} trace(s) differ:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

#[test]
fn golden_traces_match_highway_env() {
    check_dir(&fixtures("golden"), 28);
}

#[test]
fn fixture_traces_match_highway_env() {
    check_dir(&fixtures("traces"), 80);
}

/// highway-env's roundabout-v1 neighbour search (`neighbour_vehicles_connected_lanes`).
#[test]
fn connected_lane_variant_matches_highway_env() {
    check_dir(&fixtures("traces_v1"), 12);
}

/// highway-env's own speed term (`speed_index / 2`) instead of the paper's indicator.
#[test]
fn speed_index_reward_variant_matches_highway_env() {
    check_dir(&fixtures("traces_speed_index"), 12);
}

/// The `calibrated` scenario (its window, the speed index, the exit straight), recorded with
/// its three keys by `tools/reference/record_variants.py calibrated`.
#[test]
fn calibrated_scenario_matches_highway_env() {
    check_dir(&fixtures("traces_calibrated"), 12);
}
