//! The training configurations (`uwdt train ... --config`): a sequence model's and the
//! baselines' TOML, parsed and validated; a valid model configuration is also built.
#![no_main]
use libfuzzer_sys::fuzz_target;
use uwdt_train::settings::{BaselineFile, TrainFile};

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(f) = toml::from_str::<TrainFile>(text) {
        if f.validate().is_ok() {
            let _ = uwdt_nn::Model::new(f.model, 0);
        }
    }
    if let Ok(f) = toml::from_str::<BaselineFile>(text) {
        if f.validate().is_ok() {
            let _ = uwdt_nn::ActionNet::new(f.net, 0);
        }
    }
});
