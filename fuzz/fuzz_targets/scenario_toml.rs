//! A scenario TOML (`--config`): parsed, validated, and — when valid — sampled and played
//! for a few decisions with the grid observed. Must return or error, never panic or hang.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::sync::{Arc, OnceLock};
use uwdt_sim::{MetaAction, OccupancyGrid, RoadNetwork, ScenarioConfig};

fn net() -> &'static Arc<RoadNetwork> {
    static N: OnceLock<Arc<RoadNetwork>> = OnceLock::new();
    N.get_or_init(|| Arc::new(RoadNetwork::roundabout()))
}

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    // as `uwdt --config` reads it: a table, read over the scenario it names
    let Ok(table) = toml::from_str::<serde_json::Value>(text) else {
        return;
    };
    let Ok(config) = ScenarioConfig::from_table(table, None) else {
        return;
    };
    if config.validate(net()).is_err() {
        return;
    }
    let Ok(scenario) = config.sample(net(), 7, None) else {
        return;
    };
    let mut world = scenario.world;
    let grid = OccupancyGrid::new(Default::default());
    for k in 0..8 {
        if world.is_done() {
            break;
        }
        world.step(MetaAction::ALL[k % 5]);
        grid.observe(&world);
    }
});
