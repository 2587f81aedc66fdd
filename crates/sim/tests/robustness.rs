//! Whatever bytes arrive, the readers of the simulator's file formats return an error or a
//! value, never panic: world-state JSON (golden-trace schema, also what `--state` and the
//! Python package take) and `.npy` grids. Inputs are mutations of real files (the fixtures),
//! so the parsers' deep paths are reached, not only their first check. A world that parses
//! is also stepped: a state that loads must simulate.

use proptest::prelude::*;
use std::path::Path;
use std::sync::Arc;
use uwdt_sim::state::StateJson;
use uwdt_sim::{npy, MetaAction, RoadNetwork};

fn fixture(name: &str) -> Vec<u8> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures/golden")
        .join(name);
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// The initial state of a golden trace, as JSON text.
fn state_text() -> String {
    let v: serde_json::Value = serde_json::from_slice(&fixture("seed0_faster.json")).unwrap();
    serde_json::to_string(&v["initial_state"]).unwrap()
}

/// Replaces the `k`-th number of `text` by `x` (numbers are where the physics is).
fn replace_number(text: &str, k: usize, x: &str) -> String {
    let bytes = text.as_bytes();
    let mut starts = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        let c = bytes[i];
        if (c == b'-' || c.is_ascii_digit()) && (i == 0 || b":[, ".contains(&bytes[i - 1])) {
            let s = i;
            i += 1;
            while i < bytes.len() && (bytes[i].is_ascii_digit() || b".eE+-".contains(&bytes[i])) {
                i += 1;
            }
            starts.push((s, i));
        } else {
            i += 1;
        }
    }
    if starts.is_empty() {
        return text.to_string();
    }
    let (s, e) = starts[k % starts.len()];
    format!("{}{x}{}", &text[..s], &text[e..])
}

fn load_and_step(text: &str) {
    let Ok(state) = serde_json::from_str::<StateJson>(text) else {
        return;
    };
    let net = Arc::new(RoadNetwork::roundabout());
    if let Ok(mut world) = state.to_world(net) {
        for a in [MetaAction::Faster, MetaAction::LaneLeft, MetaAction::Slower] {
            if world.step(a).done() {
                break;
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, .. ProptestConfig::default() })]

    /// Any number of a real state replaced by an extreme or odd value.
    #[test]
    fn world_states_with_odd_numbers_load_or_fail_cleanly(
        k in 0usize..4000,
        x in prop::sample::select(vec![
            "0", "-1", "1e308", "-1e308", "1e-320", "4294967296", "18446744073709551616",
            "-0.0", "255", "65536", "3.5", "123456789012",
        ]),
    ) {
        load_and_step(&replace_number(&state_text(), k, x));
    }

    /// Bytes of a real state flipped, cut or dropped.
    #[test]
    fn mutated_world_state_json_never_panics(
        at in 0usize..100_000, byte in any::<u8>(), cut in any::<bool>(),
    ) {
        let mut b = state_text().into_bytes();
        let i = at % b.len();
        if cut {
            b.truncate(i);
        } else {
            b[i] = byte;
        }
        if let Ok(text) = String::from_utf8(b) {
            load_and_step(&text);
        }
    }

    /// A real grid file with bytes flipped or cut, and arbitrary bytes.
    #[test]
    fn npy_parsing_never_panics(at in 0usize..1_000_000, byte in any::<u8>(), cut in any::<bool>(),
                                noise in prop::collection::vec(any::<u8>(), 0..256)) {
        let mut b = fixture("seed0_faster_grid.npy");
        let i = at % b.len();
        if cut { b.truncate(i) } else { b[i] = byte }
        let _ = npy::parse(&b);
        let _ = npy::parse(&noise);
        let mut header = b"\x93NUMPY\x01\x00".to_vec();
        header.extend_from_slice(&noise);
        let _ = npy::parse(&header);
    }
}

/// Headers found by the fuzzer (`fuzz/`, target `npy`) and their relatives: each is an
/// error, never a panic.
#[test]
fn fuzzer_found_npy_headers_are_errors() {
    let npy = |header: &str, body: &[u8]| {
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend_from_slice(&(header.len() as u16).to_le_bytes());
        b.extend_from_slice(header.as_bytes());
        b.extend_from_slice(body);
        b
    };
    // a `)` before the tuple's `(` (the crash: a slice that ended before it began)
    let b = npy(
        "{'descr': '<f4', 'fortran_order': False, 'shape':)(1, 4, 5, 3), }",
        &[0; 64],
    );
    assert!(npy::parse(&b).is_err());
    // a shape whose size overflows
    let b = npy(
        "{'descr': '<f4', 'fortran_order': False, 'shape': (18446744073709551615, 2), }",
        &[0; 8],
    );
    assert!(npy::parse(&b)
        .unwrap_err()
        .to_string()
        .contains("too large"));
    // a dtype whose eighth byte falls inside a multi-byte character
    let b = npy(
        "{'descr': '<f8ééééé', 'fortran_order': False, 'shape': (1,), }",
        &[0; 8],
    );
    assert!(npy::parse(&b).is_err());
    // and a good one still parses
    let b = npy(
        "{'descr': '<f4', 'fortran_order': False, 'shape': (2,), }",
        &1f32.to_le_bytes().repeat(2),
    );
    assert_eq!(npy::parse(&b).unwrap().data, vec![1.0, 1.0]);
}

/// Found in review: a duration of 1e300 s validated and `max_decisions` never returned (and
/// 4e9 Hz would have stepped billions of frames). Both are bounded now.
#[test]
fn episode_length_and_frequency_are_bounded() {
    use uwdt_sim::EnvConfig;
    for (config, field) in [
        (
            EnvConfig {
                duration: 1e300,
                ..EnvConfig::default()
            },
            "duration",
        ),
        (
            EnvConfig {
                simulation_frequency: 4_000_000_000,
                ..EnvConfig::default()
            },
            "simulation_frequency",
        ),
    ] {
        let e = config.validate().unwrap_err();
        assert!(e.contains(field), "{e}");
    }
    assert!(EnvConfig::default().validate().is_ok());
}
