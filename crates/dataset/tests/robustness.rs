//! A dataset shard's decoder, given any bytes, returns an error or episodes — never a
//! panic, never an allocation sized by a forged count. The inputs are mutations of a real
//! shard with the checksum recomputed afterwards (a forged file that verifies), so the
//! parser behind the checksum is what is exercised.

use proptest::prelude::*;
use std::path::Path;
use std::sync::{Arc, OnceLock};
use uwdt_dataset::{expert_episode, format, DatasetSpec};
use uwdt_expert::{MctsConfig, MctsPolicy};
use uwdt_sim::scenario::ScenarioConfig;
use uwdt_sim::RoadNetwork;

/// A real two-episode shard.
fn shard() -> &'static [u8] {
    static S: OnceLock<Vec<u8>> = OnceLock::new();
    S.get_or_init(|| {
        let net = Arc::new(RoadNetwork::roundabout());
        let spec = DatasetSpec {
            seed: 1,
            episodes: 2,
            shard_size: 2,
            scenario: ScenarioConfig::tight(),
            expert: MctsConfig {
                budget: 4,
                horizon: 2,
                ..MctsConfig::default()
            },
            dart_epsilon: 0.0,
            dart_noise: Default::default(),
            behaviour: None,
        };
        let mut policy = MctsPolicy::new(spec.expert.clone()).unwrap();
        let eps: Vec<_> = (0..2)
            .map(|i| expert_episode(&spec, &net, &mut policy, None, i).unwrap())
            .collect();
        format::encode(spec.config_hash(), 0, &eps)
    })
}

/// Re-seals a mutated shard: the stored checksum is that of the (mutated) body.
fn reseal(mut b: Vec<u8>) -> Vec<u8> {
    if b.len() >= 12 {
        let n = b.len();
        let sum = format::fnv1a64(&b[..n - 12]);
        b[n - 12..n - 4].copy_from_slice(&sum.to_le_bytes());
    }
    b
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, .. ProptestConfig::default() })]

    #[test]
    fn forged_shards_are_errors_not_panics(
        at in 0usize..1_000_000,
        value in any::<u32>(),
        width in prop::sample::select(vec![1usize, 2, 4]),
    ) {
        let mut b = shard().to_vec();
        // overwrite 1, 2 or 4 bytes anywhere before the checksum (counts are u8/u16/u32)
        let body = b.len() - 12;
        let i = at % (body - width);
        b[i..i + width].copy_from_slice(&value.to_le_bytes()[..width]);
        let _ = format::decode(&reseal(b), Path::new("fuzz.uwds"));
    }

    #[test]
    fn cut_shards_are_errors(at in 0usize..1_000_000) {
        let b = shard();
        let cut = &b[..at % b.len()];
        prop_assert!(format::decode(cut, Path::new("fuzz.uwds")).is_err());
        let _ = format::decode(&reseal(cut.to_vec()), Path::new("fuzz.uwds"));
    }
}

/// The class the hardening issue reported: a header that claims four billion episodes.
#[test]
fn a_huge_claimed_episode_count_fails_fast() {
    let mut b = shard().to_vec();
    // magic, version, then config hash (8), shard index (4), episode count (4)
    let at = 8 + 8 + 4;
    b[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
    let t0 = std::time::Instant::now();
    assert!(format::decode(&reseal(b), Path::new("fuzz.uwds")).is_err());
    assert!(t0.elapsed().as_secs() < 5);
}

/// A `meta.json` whose counts disagree with its spec (a forged shard count, an impossible
/// part, more crashes than episodes) is refused naming the field, before anything is
/// allocated for it.
#[test]
fn metadata_counts_are_bounded_by_the_spec() {
    let spec = DatasetSpec {
        seed: 1,
        episodes: 10,
        shard_size: 5,
        scenario: ScenarioConfig::tight(),
        expert: MctsConfig::default(),
        dart_epsilon: 0.0,
        dart_noise: Default::default(),
        behaviour: None,
    };
    let good = uwdt_dataset::Meta::new(spec, None);
    let text = |m: &uwdt_dataset::Meta| serde_json::to_string(m).unwrap();
    let f = Path::new("meta.json");
    assert!(uwdt_dataset::Meta::parse(&text(&good), f).is_ok());
    type Spoil = Box<dyn Fn(&mut uwdt_dataset::Meta)>;
    let cases: [(&str, Spoil); 4] = [
        ("n_shards", Box::new(|m| m.n_shards = 1_000_000_000_000_000)),
        ("part", Box::new(|m| m.part = Some((3, 2)))),
        ("part", Box::new(|m| m.part = Some((0, 0)))),
        (
            "counts",
            Box::new(|m| {
                m.counts = Some(uwdt_dataset::Counts {
                    episodes: 10,
                    steps: 200,
                    crashed: 11,
                    arrived: 0,
                })
            }),
        ),
    ];
    for (field, spoil) in cases {
        let mut m = good.clone();
        spoil(&mut m);
        let t0 = std::time::Instant::now();
        let e = uwdt_dataset::Meta::parse(&text(&m), f)
            .unwrap_err()
            .to_string();
        assert!(e.contains(field) && e.contains("meta.json"), "{field}: {e}");
        assert!(t0.elapsed().as_secs() < 1);
    }
}

/// Records no simulator writes, behind a valid checksum (a faulty writer, or a shard
/// re-sealed by hand): each is refused naming what is wrong, not learned from.
#[test]
fn impossible_values_behind_a_valid_checksum_are_refused() {
    let (_, good) = format::decode(shard(), Path::new("s.uwds")).unwrap();
    type Spoil = Box<dyn Fn(&mut uwdt_dataset::EpisodeData)>;
    let cases: Vec<(&str, Spoil)> = vec![
        ("reward", Box::new(|e| e.steps[0].reward = f64::NAN)),
        (
            "reward",
            Box::new(|e| e.steps[1].raw_reward = f64::INFINITY),
        ),
        ("pose", Box::new(|e| e.poses[3].position[0] = f64::NAN)),
        ("pose", Box::new(|e| e.poses[0].speed = 1e300)),
        ("speed", Box::new(|e| e.steps[0].speed = f64::NEG_INFINITY)),
        ("lane", Box::new(|e| e.steps[0].lane = (0, 255))),
        ("lane", Box::new(|e| e.steps[0].lane = (250, 0))),
        ("n_interact", Box::new(|e| e.n_interact = 250)),
        (
            "n_interact",
            Box::new(|e| {
                // more interacting vehicles placed than drawn
                e.roles[1] = uwdt_sim::Role::Interacting;
                e.n_interact = 0;
            }),
        ),
        ("n_circ", Box::new(|e| e.n_circ = e.n_circ.wrapping_add(1))),
        (
            "no steps",
            Box::new(|e| {
                e.steps.clear();
                e.poses.truncate(e.roles.len());
            }),
        ),
        (
            "ego",
            Box::new(|e| {
                e.roles[0] = uwdt_sim::Role::Exiting;
            }),
        ),
        ("values", Box::new(|e| e.steps[0].values[2] = f64::NAN)),
        ("terminated", Box::new(|e| e.steps[0].terminated = true)),
    ];
    // not impossible: struck on the step the exit is reached (`tight` records such episodes)
    let mut both = good.clone();
    both[1].crashed = true;
    both[1].arrived = true;
    assert!(format::decode(&format::encode(0, 0, &both), Path::new("s.uwds")).is_ok());
    // nor these: an interacting vehicle left out for want of room (fewer placed than drawn),
    // and a background vehicle drawn faster than the simulator's 40 m/s limit
    let mut legit = good.clone();
    legit[1].n_interact += 1;
    legit[1].poses[1].speed = 60.0;
    assert!(format::decode(&format::encode(0, 0, &legit), Path::new("s.uwds")).is_ok());
    for (needle, spoil) in cases {
        let mut eps = good.clone();
        spoil(&mut eps[1]);
        let bytes = format::encode(0, 0, &eps);
        let e = format::decode(&bytes, Path::new("s.uwds"))
            .expect_err(needle)
            .to_string();
        assert!(
            e.contains(needle) && e.contains("s.uwds") && e.contains("episode"),
            "{needle}: {e}"
        );
    }
}
