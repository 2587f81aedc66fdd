//! `World::available_actions` against highway-env's `get_available_actions()` at every
//! decision point of the 80 fixture traces (`tests/fixtures/available_actions.json`, made by
//! `tools/reference/available_actions.py`).

use std::path::Path;
use std::sync::Arc;
use uwdt_sim::trace::{initial_world, load_trace};
use uwdt_sim::{MetaAction, RoadNetwork};

#[test]
fn available_actions_match_highway_env() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures");
    let net = Arc::new(RoadNetwork::roundabout());
    let fixture: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(root.join("available_actions.json")).unwrap(),
    )
    .unwrap();
    let traces = fixture["traces"].as_object().unwrap();
    assert_eq!(traces.len(), 80);
    let (mut points, mut with_lane_change) = (0, 0);
    for (name, expected) in traces {
        let tpath = root.join("traces").join(format!("{name}.json"));
        let trace = load_trace(&tpath).unwrap();
        let mut world = initial_world(&trace, &tpath, &net).unwrap();
        for (k, theirs) in expected.as_array().unwrap().iter().enumerate() {
            if k > 0 {
                world.step(MetaAction::from_id(trace.applied_actions[k - 1]).unwrap());
            }
            let ours: Vec<u64> = world
                .available_actions()
                .iter()
                .map(|a| *a as u64)
                .collect();
            let theirs: Vec<u64> = theirs
                .as_array()
                .unwrap()
                .iter()
                .map(|a| a.as_u64().unwrap())
                .collect();
            assert_eq!(ours, theirs, "{name}, decision point {k}");
            points += 1;
            with_lane_change += ours.iter().any(|&a| a == 0 || a == 2) as usize;
        }
    }
    // every recorded point compared, and the lane-change branch exercised
    assert_eq!(points, 1233);
    assert!(with_lane_change > 500, "{with_lane_change}");
}
