//! A dataset's `meta.json`: parsed and checked (format, version, hash, every bound).
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;
use uwdt_dataset::Meta;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(m) = Meta::parse(text, Path::new("meta.json")) {
        // a parsed spec's sizes are bounded: these must not overflow or allocate wildly
        let _ = m.spec.n_shards();
        let _ = m.spec.shard_episodes(m.n_shards.saturating_sub(1));
    }
});
