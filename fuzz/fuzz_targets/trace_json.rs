//! A recorded trace (`uwdt parity --fixtures DIR`): parsed and checked; a valid one's
//! initial world is built.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;
use std::sync::{Arc, OnceLock};
use uwdt_sim::trace::{initial_world, parse_trace};
use uwdt_sim::RoadNetwork;

fn net() -> &'static Arc<RoadNetwork> {
    static N: OnceLock<Arc<RoadNetwork>> = OnceLock::new();
    N.get_or_init(|| Arc::new(RoadNetwork::roundabout()))
}

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let path = Path::new("fuzz.json");
    if let Ok(t) = parse_trace(text, path) {
        let _ = initial_world(&t, path, net());
    }
});
