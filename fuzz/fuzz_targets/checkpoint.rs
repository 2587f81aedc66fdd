//! A saved model (`RUN/model.safetensors`, sealed with a checksum): loaded as it is, and
//! re-sealed so that the safetensors parser and the shape checks behind the seal see the
//! mutation. The model configuration is the seed corpus's (a tiny network).
#![no_main]
use libfuzzer_sys::fuzz_target;
use uwdt_nn::ModelConfig;

fn config() -> ModelConfig {
    ModelConfig {
        conv_channels: vec![2, 2, 2],
        d_model: 4,
        context: 2,
        layers: 1,
        ..ModelConfig::default()
    }
}

fuzz_target!(|data: &[u8]| {
    let _ = uwdt_nn::Model::load_bytes(config(), data, "fuzz.safetensors");
    if let Ok(sealed) = uwdt_nn::sealed::seal(data) {
        let _ = uwdt_nn::Model::load_bytes(config(), &sealed, "fuzz.safetensors");
    }
});
