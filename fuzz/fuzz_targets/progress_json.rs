//! A checkpoint's `progress.json` (sealed, bound to its log and tensors files): read as
//! `--resume` reads it, as given and re-sealed so that mutations reach the parser behind
//! the seal.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let file = Path::new("progress.json");
    let _ = uwdt_train::check_progress_record(text, file);
    if let Some(sealed) = uwdt_train::reseal_progress_record(text) {
        let _ = uwdt_train::check_progress_record(&sealed, file);
    }
});
