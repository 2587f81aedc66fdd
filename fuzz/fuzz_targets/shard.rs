//! A dataset shard: decoded as it is (the checksum rejects almost every mutation) and
//! re-sealed (the stored checksum set to the mutated body's), so the parser behind the
//! checksum sees forged counts and lengths.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;
use uwdt_dataset::format;

fuzz_target!(|data: &[u8]| {
    let file = Path::new("fuzz.uwds");
    let _ = format::decode(data, file);
    if data.len() >= 12 {
        let mut b = data.to_vec();
        let n = b.len();
        let sum = format::fnv1a64(&b[..n - 12]);
        b[n - 12..n - 4].copy_from_slice(&sum.to_le_bytes());
        let _ = format::decode(&b, file);
    }
});
