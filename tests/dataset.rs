//! The expert dataset: resumable and byte-identical after a kill, split/merge equal to one
//! run, corrupted or mismatched shards rejected with the file named, and the npz export.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const SMALL: &[&str] = &[
    "--episodes",
    "24",
    "--seed",
    "3",
    "--shard-size",
    "4",
    "--budget",
    "6",
    "--horizon",
    "4",
];

mod common;
use common::uwdt;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("uwdt-dataset-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn generate(out: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["generate", "--out", out.to_str().unwrap()];
    args.extend_from_slice(SMALL);
    args.extend_from_slice(extra);
    let o = uwdt(&args);
    assert!(
        o.status.success(),
        "generate failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

/// Every file of a dataset folder, name → bytes.
fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        // the folder's lock file names the process that held it: not part of the data
        .filter(|p| p.file_name().is_some_and(|n| n != ".uwdt.lock"))
        .map(|p| {
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect();
    v.sort();
    v
}

#[test]
fn killed_and_resumed_runs_and_split_runs_give_the_same_bytes() {
    let full = tmp("full");
    generate(&full, &["--threads", "2"]);
    let reference = files(&full);
    assert_eq!(reference.len(), 7, "meta.json + 6 shards");

    // killed at some moment, then resumed with the same arguments (and another thread count)
    let resumed = tmp("resumed");
    let mut args = vec!["generate", "--out", resumed.to_str().unwrap()];
    args.extend_from_slice(SMALL);
    let mut child = Command::new(env!("CARGO_BIN_EXE_uwdt"))
        .args(&args)
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // kill it as soon as its first shard is on disk, i.e. in the middle of the run
    let t0 = std::time::Instant::now();
    while !resumed.join("shard-00000.uwds").exists() && t0.elapsed().as_secs() < 60 {
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    let _ = child.kill();
    let _ = child.wait();
    let present = std::fs::read_dir(&resumed)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "uwds")
        })
        .count();
    assert!(
        (1..6).contains(&present),
        "the run was to be killed part-way, found {present} of 6 shards"
    );
    // an interrupted write of ours is cleaned up; a file of the user's is never touched
    std::fs::write(resumed.join(".uwdt-99999-0.tmp"), b"half a shard").unwrap();
    std::fs::write(resumed.join("notes.tmp"), b"the user's").unwrap();
    generate(&resumed, &["--threads", "1"]);
    assert_eq!(
        std::fs::read(resumed.join("notes.tmp")).unwrap(),
        b"the user's"
    );
    std::fs::remove_file(resumed.join("notes.tmp")).unwrap();
    assert_eq!(
        files(&resumed),
        reference,
        "resumed run differs from an uninterrupted one"
    );

    // split in two parts, merged
    let (p0, p1, merged) = (tmp("p0"), tmp("p1"), tmp("merged"));
    generate(&p0, &["--shard", "0/2"]);
    generate(&p1, &["--shard", "1/2"]);
    let o = uwdt(&[
        "dataset",
        "merge",
        p0.to_str().unwrap(),
        p1.to_str().unwrap(),
        "--out",
        merged.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        files(&merged),
        reference,
        "merged parts differ from one run"
    );

    // merging a part twice, or an incomplete set, is refused
    let o = uwdt(&[
        "dataset",
        "merge",
        p0.to_str().unwrap(),
        p0.to_str().unwrap(),
        "--out",
        tmp("m2").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    let o = uwdt(&[
        "dataset",
        "merge",
        p0.to_str().unwrap(),
        "--out",
        tmp("m3").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("in none of the parts"));

    // other arguments into the same folder are refused
    let mut args = vec!["generate", "--out", full.to_str().unwrap()];
    args.extend_from_slice(SMALL);
    args.extend_from_slice(&["--gamma", "0.8"]);
    let o = uwdt(&args);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("other arguments"));

    // stats runs
    let o = uwdt(&["dataset", "stats", full.to_str().unwrap(), "--json"]);
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["episodes"], 24);
    let actions: u64 = v["actions"]
        .as_object()
        .unwrap()
        .values()
        .map(|x| x.as_u64().unwrap())
        .sum();
    assert_eq!(actions, v["steps"].as_u64().unwrap());
}

#[test]
fn damaged_shards_are_named_and_rejected() {
    let d = tmp("damaged");
    generate(&d, &[]);
    let shard = d.join("shard-00002.uwds");
    let good = std::fs::read(&shard).unwrap();
    let check = |needle: &str| {
        let o = uwdt(&["dataset", "stats", d.to_str().unwrap()]);
        let e = String::from_utf8_lossy(&o.stderr).into_owned();
        assert_eq!(o.status.code(), Some(2), "{e}");
        assert!(
            e.contains("shard-00002.uwds") && e.contains(needle),
            "expected {needle:?} naming the shard: {e}"
        );
    };
    let mut bad = good.clone();
    bad[200] ^= 0x40;
    std::fs::write(&shard, &bad).unwrap();
    check("checksum mismatch");
    std::fs::write(&shard, &good[..good.len() / 2]).unwrap();
    check("truncated");
    let mut v2 = good.clone();
    v2[4] = 9; // format version
    std::fs::write(&shard, &v2).unwrap();
    check("format version 9");
    // a valid shard of another configuration
    let other = tmp("other");
    generate(&other, &["--gamma", "0.8"]);
    std::fs::copy(other.join("shard-00002.uwds"), &shard).unwrap();
    check("different configuration");
    std::fs::write(&shard, &good).unwrap();
    assert!(uwdt(&["dataset", "stats", d.to_str().unwrap()])
        .status
        .success());
}

/// numpy reads the export (skipped with a message when no Python with numpy is found;
/// CI installs one).
#[test]
fn npz_export_is_readable_by_numpy() {
    let python = std::env::var("UWDT_PYTHON").unwrap_or_else(|_| "python3".into());
    let has_numpy = Command::new(&python)
        .args(["-c", "import numpy"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !has_numpy {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI must provide python3 with numpy (set UWDT_PYTHON)"
        );
        eprintln!("skipped: no {python} with numpy");
        return;
    }
    // The export goes beside the dataset folder, not into it: `export` refuses to write
    // into the dataset it reads.
    let d = tmp("npz");
    let data = d.join("data");
    generate(&data, &[]);
    let out = d.join("expert.npz");
    let o = uwdt(&[
        "dataset",
        "export",
        data.to_str().unwrap(),
        "--format",
        "npz",
        "--out",
        out.to_str().unwrap(),
        "--episodes",
        "2..9",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let script = r#"
import sys, numpy as np
z = np.load(sys.argv[1])
T = z["actions"].shape[0]
assert z["observations"].shape == (T, 4, 50, 41) and z["observations"].dtype == np.float32
assert z["episode_lengths"].sum() == T and len(z["episode_seeds"]) == 7
assert z["final_observations"].shape == (7, 4, 50, 41)
assert z["mcts_visits"].shape == (T, 5) and (z["mcts_visits"].sum(1) == 6).all()
obs = z["observations"]
assert (obs[:, 0] >= 0).all() and (obs <= 1).all() and (obs >= -1).all()
# the ego sits in cell (25, 20) of the presence layer in every observation
assert (obs[:, 0, 25, 20] == 1).all()
assert set(np.unique(z["actions"])) <= {0, 1, 2, 3, 4}
print("ok", T)
"#;
    let o = Command::new(&python)
        .args(["-c", script, out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "numpy could not read the export: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// The grids recomputed from a dataset's stored poses are exactly the grids the simulator
/// shows when the episode is replayed from its scenario seed with the recorded actions, and
/// the replay reproduces the recorded rewards and outcome.
#[test]
fn stored_poses_recompute_the_observations_exactly() {
    check_recorded_episodes(0.0);
}

/// With DART noise the dataset still replays exactly (the executed actions drive it), and
/// every label is what the expert plans in the state it was recorded in.
#[test]
fn dart_noise_executes_other_actions_and_keeps_the_experts_labels() {
    check_recorded_episodes(0.3);
}

fn check_recorded_episodes(dart_epsilon: f64) {
    use std::sync::Arc;
    use uwdt_dataset::{generate, paper_grid, Dataset, DatasetSpec};
    use uwdt_expert::{MctsConfig, MctsPolicy};
    use uwdt_policy::Policy;
    use uwdt_sim::scenario::ScenarioConfig;
    use uwdt_sim::{MetaAction, RoadNetwork};
    let net = Arc::new(RoadNetwork::roundabout());
    let spec = DatasetSpec {
        seed: 7,
        episodes: 6,
        shard_size: 3,
        scenario: ScenarioConfig::tight(),
        expert: MctsConfig {
            budget: 8,
            horizon: 4,
            ..MctsConfig::default()
        },
        dart_epsilon,
        dart_noise: Default::default(),
        behaviour: None,
    };
    let dir = tmp(&format!("exact-{dart_epsilon}"));
    generate(&dir, &spec, None, &net, &|| {}).unwrap();
    let d = Dataset::open(&dir).unwrap();
    assert_eq!(d.episodes.len(), 6);
    let grid = paper_grid();
    let (mut a, mut b) = (vec![0f32; grid.len()], vec![0f32; grid.len()]);
    let mut noised = 0;
    for e in &d.episodes {
        let mut world = spec.scenario.sample(&net, e.seed, None).unwrap().world;
        let mut expert = MctsPolicy::new(spec.expert.clone()).unwrap();
        expert.begin_episode(e.seed);
        for (t, s) in e.steps.iter().enumerate() {
            grid.observe_into(&world, &mut a);
            e.observation(&net, &grid, t, &mut b);
            assert!(
                a == b,
                "episode {} step {t}: recomputed grid differs",
                e.index
            );
            assert_eq!(expert.plan(&world).0.id(), s.action as usize, "label");
            noised += usize::from(s.executed != s.action);
            let r = world.step(MetaAction::from_id(s.executed as usize).unwrap());
            assert_eq!(
                (r.reward, r.raw_reward, r.terminated, r.truncated),
                (s.reward, s.raw_reward, s.terminated, s.truncated)
            );
        }
        grid.observe_into(&world, &mut a);
        e.observation(&net, &grid, e.steps.len(), &mut b);
        assert!(a == b);
        assert_eq!((world.ego().crashed, world.arrived), (e.crashed, e.arrived));
    }
    if dart_epsilon == 0.0 {
        assert_eq!(noised, 0);
    } else {
        assert!(noised > 0, "no step executed a noised action");
    }
}

/// A behaviour policy executes the steps (`dart_noise = "policy"`, ε = 1): the data is its
/// roll-outs, labelled by the expert; naming no behaviour for it is refused.
#[test]
fn a_behaviour_policy_drives_and_the_expert_labels() {
    use std::sync::Arc;
    use uwdt_dataset::{generate, generate_with, DartNoise, Dataset, DatasetSpec};
    use uwdt_expert::MctsConfig;
    use uwdt_policy::{ScriptedKind, ScriptedPolicy};
    use uwdt_sim::scenario::ScenarioConfig;
    use uwdt_sim::RoadNetwork;
    let net = Arc::new(RoadNetwork::roundabout());
    let spec = DatasetSpec {
        seed: 3,
        episodes: 8,
        shard_size: 4,
        scenario: ScenarioConfig::tight(),
        expert: MctsConfig {
            budget: 8,
            horizon: 4,
            ..MctsConfig::default()
        },
        dart_epsilon: 1.0,
        dart_noise: DartNoise::Policy,
        behaviour: Some("scripted faster".into()),
    };
    let dir = tmp("behaviour");
    let faster = ScriptedPolicy::new(ScriptedKind::Faster);
    generate_with(&dir, &spec, None, &net, Some(&faster), &|| {}).unwrap();
    let d = Dataset::open(&dir).unwrap();
    let steps: Vec<_> = d.episodes.iter().flat_map(|e| &e.steps).collect();
    assert!(steps.iter().all(|s| s.executed == 3));
    assert!(
        steps.iter().any(|s| s.action != 3),
        "the expert never disagreed"
    );
    let e = generate(&tmp("behaviour-missing"), &spec, None, &net, &|| {}).unwrap_err();
    assert!(e.to_string().contains("behaviour"), "{e}");
}

/// `meta.json`'s checksum and counts are checked against the shards: an edit is named.
#[test]
fn edited_metadata_is_named() {
    let d = tmp("edited-meta");
    generate(&d, &[]);
    let meta = d.join("meta.json");
    let text = std::fs::read_to_string(&meta).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let sum = v["checksum"].as_str().unwrap().to_string();
    let forged = text.replacen(&sum, "0000000000000000", 1);
    std::fs::write(&meta, forged).unwrap();
    let o = uwdt(&["dataset", "stats", d.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("checksum") && e.contains("meta.json"), "{e}");
    let crashed = format!("\"crashed\": {}", v["counts"]["crashed"]);
    let forged = text.replacen(&crashed, "\"crashed\": 7", 1);
    assert_ne!(forged, text);
    std::fs::write(&meta, forged).unwrap();
    let o = uwdt(&["dataset", "stats", d.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("counts"));
}

/// A second writer in a folder fails at once and names the holder (here this test
/// process, which holds the folder's lock as a running `generate` would).
#[test]
fn a_folder_in_use_is_refused_naming_its_holder() {
    let d = tmp("locked");
    std::fs::create_dir_all(&d).unwrap();
    let _held = uwdt_store::lock_folder(&d, "test").unwrap();
    let mut args = vec!["generate", "--out", d.to_str().unwrap()];
    args.extend_from_slice(SMALL);
    let o = uwdt(&args);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("in use by another uwdt") && err.contains(&std::process::id().to_string()),
        "{err}"
    );
}
