//! A `.npy` array (the traces' grids): parsed without trusting its header's shape.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = uwdt_sim::npy::parse(data);
});
