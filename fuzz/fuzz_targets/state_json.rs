//! A world state in the golden-trace schema (`uwdt parity`, the Python package's
//! `options["state"]`): parsed, built into a world and played for a few decisions.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::sync::{Arc, OnceLock};
use uwdt_sim::state::StateJson;
use uwdt_sim::{KinematicsConfig, MetaAction, OccupancyGrid, RoadNetwork};

fn net() -> &'static Arc<RoadNetwork> {
    static N: OnceLock<Arc<RoadNetwork>> = OnceLock::new();
    N.get_or_init(|| Arc::new(RoadNetwork::roundabout()))
}

fuzz_target!(|data: &[u8]| {
    let Ok(state) = serde_json::from_slice::<StateJson>(data) else {
        return;
    };
    let Ok(mut world) = state.to_world(net().clone()) else {
        return;
    };
    let grid = OccupancyGrid::new(Default::default());
    let kinematics = KinematicsConfig::default();
    grid.observe(&world);
    kinematics.observe(&world);
    for k in 0..4 {
        if world.is_done() {
            break;
        }
        world.step(MetaAction::ALL[(k * 3) % 5]);
        grid.observe(&world);
    }
});
