//! The command line as a user meets it: bad input is a clear error with exit code 2 (never a
//! panic), a failed check exits 1, and results do not depend on the thread count.

use std::path::PathBuf;
use std::process::Output;

mod common;
use common::uwdt;

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("uwdt-cli-test-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

fn assert_bad_input(o: &Output, needle: &str) {
    let e = stderr(o);
    assert_eq!(
        o.status.code(),
        Some(2),
        "expected exit 2, got {:?}; stderr: {e}",
        o.status
    );
    assert!(e.contains(needle), "stderr should mention {needle:?}: {e}");
    assert!(!e.contains("panicked"), "must not panic: {e}");
}

#[test]
fn unknown_policy_is_a_clear_error() {
    assert_bad_input(
        &uwdt(&["eval", "--policy", "teleport", "--episodes", "2"]),
        "unknown policy \"teleport\"",
    );
}

#[test]
fn density_out_of_range_is_a_clear_error() {
    assert_bad_input(
        &uwdt(&["eval", "--policy", "idle", "--density", "extreme"]),
        "unknown density \"extreme\"",
    );
}

#[test]
fn unwritable_output_is_reported_before_running() {
    let o = uwdt(&[
        "eval",
        "--policy",
        "idle",
        "--episodes",
        "2",
        "--json",
        "/nonexistent-dir/x.json",
    ]);
    assert_bad_input(&o, "/nonexistent-dir");
}

#[test]
fn bad_config_names_the_file_and_field() {
    let p = tmp("bad.toml");
    std::fs::write(&p, "name = \"tight\"\nego_speed = 8.0\nbogus_key = 3\n").unwrap();
    let o = uwdt(&[
        "eval",
        "--policy",
        "idle",
        "--episodes",
        "2",
        "--config",
        p.to_str().unwrap(),
    ]);
    assert_bad_input(&o, "bogus_key");
    assert!(stderr(&o).contains("bad.toml"));
    std::fs::write(
        &p,
        "name = \"tight\"\ncirc_lane = [\"wer\", \"nowhere\", 0]\n",
    )
    .unwrap();
    let o = uwdt(&[
        "eval",
        "--policy",
        "idle",
        "--episodes",
        "2",
        "--config",
        p.to_str().unwrap(),
    ]);
    assert_bad_input(&o, "circ_lane");
    // a file that names no scenario must give every key, and says how to give fewer
    std::fs::write(&p, "ego_speed = 8.0\n").unwrap();
    let o = uwdt(&[
        "eval",
        "--policy",
        "idle",
        "--episodes",
        "2",
        "--config",
        p.to_str().unwrap(),
    ]);
    assert_bad_input(&o, "name = \"calibrated\"");
    assert!(stderr(&o).contains("bad.toml"));
}

/// The eval summary of `faster` over a few episodes, with extra arguments.
fn eval_faster(name: &str, extra: &[&str]) -> serde_json::Value {
    let p = tmp(name);
    let mut args = vec![
        "eval",
        "--policy",
        "faster",
        "--episodes",
        "40",
        "--seed",
        "9",
        "--json",
        p.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let o = uwdt(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap()
}

/// Every command takes `--scenario calibrated | tight` (default calibrated); `uwdt config
/// --scenario NAME` prints it and `--config` of that print plays the same episodes; an
/// unknown name, or a name beside `--config`, is exit 2.
#[test]
fn named_scenarios_are_selectable_everywhere() {
    let default = eval_faster("named-default.json", &[]);
    let cal = eval_faster("named-cal.json", &["--scenario", "calibrated"]);
    let tight = eval_faster("named-tight.json", &["--scenario", "tight"]);
    assert_eq!(default["overall"], cal["overall"]);
    assert_eq!(cal["scenario"], "calibrated");
    assert_eq!(tight["scenario"], "tight");
    assert_ne!(cal["overall"], tight["overall"]);
    for name in ["calibrated", "tight"] {
        let o = uwdt(&["config", "--scenario", name]);
        assert!(o.status.success(), "{}", stderr(&o));
        let text = String::from_utf8(o.stdout).unwrap();
        assert!(text.starts_with(&format!("name = \"{name}\"")), "{text}");
        let p = tmp(&format!("{name}.toml"));
        std::fs::write(&p, &text).unwrap();
        let from_file = eval_faster(
            &format!("named-file-{name}.json"),
            &["--config", p.to_str().unwrap()],
        );
        let named = if name == "tight" { &tight } else { &cal };
        assert_eq!(from_file["overall"], named["overall"], "{name}");
        assert_eq!(from_file["scenario"], name);
    }
    // the print of `uwdt config` is the default's
    let o = uwdt(&["config"]);
    assert!(String::from_utf8_lossy(&o.stdout).starts_with("name = \"calibrated\""));
    for args in [
        &[
            "eval",
            "--policy",
            "idle",
            "--episodes",
            "2",
            "--scenario",
            "loose",
        ][..],
        &[
            "generate",
            "--episodes",
            "1",
            "--out",
            "x",
            "--scenario",
            "loose",
        ],
        &[
            "render",
            "--policy",
            "idle",
            "--out",
            "x.gif",
            "--scenario",
            "loose",
        ],
        &["scenario", "--scenario", "loose"],
        &[
            "expert",
            "consistency",
            "--episodes",
            "1",
            "--scenario",
            "loose",
        ],
        &["entropy", "--teacher", "x", "--scenario", "loose"],
        &["config", "--scenario", "loose"],
        &["pipeline", "--print-config", "--scenario", "loose"],
        &["seeds", "--print-config", "--scenario", "loose"],
        &["train", "sac", "--out", "x", "--scenario", "loose"],
    ] {
        let o = uwdt(args);
        assert_bad_input(&o, "loose");
        assert!(
            stderr(&o).contains("calibrated or tight"),
            "{args:?}: {}",
            stderr(&o)
        );
    }
    let p = tmp("tight.toml");
    let o = uwdt(&[
        "eval",
        "--policy",
        "idle",
        "--scenario",
        "tight",
        "--config",
        p.to_str().unwrap(),
    ]);
    assert_bad_input(&o, "--config");
}

/// `uwdt scenario calibrate` on a tiny grid: every candidate scored, the best refined, the
/// JSON written; its output never replaces its grid.
#[test]
fn calibration_ranks_a_tiny_grid() {
    let grid = tmp("grid.toml");
    std::fs::write(
        &grid,
        "base = \"tight\"\nwindows = [[8.0, 48.0], [40.0, 80.0]]\nlanes = [[0, 1]]\n\
         speed_rewards = [\"speed_index\"]\narrivals = [\"exit_straight\"]\nepisodes = 30\n\
         seed = 1\nrefine_top = 1\nrefine_episodes = 40\nrefine_seed = 2\n",
    )
    .unwrap();
    let out = tmp("calibration.json");
    let o = uwdt(&[
        "scenario",
        "calibrate",
        "--config",
        grid.to_str().unwrap(),
        "--json",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let md = String::from_utf8_lossy(&o.stdout);
    assert!(
        md.contains("The winner") && md.contains("`faster` for DT"),
        "{md}"
    );
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    assert_eq!(v["candidates"].as_array().unwrap().len(), 2);
    assert_eq!(v["refined"].as_array().unwrap().len(), 1);
    assert_eq!(v["refined"][0]["stand_ins"][0]["episodes"], 40);
    let score = |i: usize| v["candidates"][i]["score"].as_f64().unwrap();
    assert!(score(0) <= score(1));
    // far upstream, `faster` gets in ahead of the ring traffic: fewer crashes than [8, 48]
    let coll = |w: f64| {
        v["candidates"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["candidate"]["window"][0] == w)
            .unwrap()["stand_ins"][1]["fits"][1]["ours"]
            .as_f64()
            .unwrap()
    };
    assert!(coll(40.0) < coll(8.0), "{} {}", coll(40.0), coll(8.0));
    let o = uwdt(&[
        "scenario",
        "calibrate",
        "--config",
        grid.to_str().unwrap(),
        "--json",
        grid.to_str().unwrap(),
    ]);
    assert_bad_input(&o, "would overwrite");
    let o = uwdt(&["scenario", "calibrate", "--episodes", "0"]);
    assert_bad_input(&o, "episodes");
}

/// The calibration as a study of stages (`--out DIR`): the same `calibration.json` and the
/// same printed ranking as the in-memory run, made in one go or stage by stage from its
/// plan (the refine stages read every sweep stage); `--plan` without `--out` is refused.
#[test]
fn a_staged_calibration_is_the_calibration() {
    let grid = tmp("staged-grid.toml");
    let windows: Vec<String> = (0..14)
        .map(|i| format!("[{}.0, {}.0]", 8 + 3 * i, 64 + 3 * i))
        .collect();
    std::fs::write(
        &grid,
        format!(
            "base = \"tight\"\nwindows = [{}]\nlanes = [[0, 1], [0]]\n\
             speed_rewards = [\"speed_index\"]\narrivals = [\"exit_straight\"]\nepisodes = 12\n\
             seed = 1\nrefine_top = 2\nrefine_episodes = 16\nrefine_seed = 2\n",
            windows.join(", ")
        ),
    )
    .unwrap();
    let g = grid.to_str().unwrap();
    let json = tmp("staged-calibration.json");
    let one = uwdt(&[
        "scenario",
        "calibrate",
        "--config",
        g,
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(one.status.success(), "{}", stderr(&one));
    let staged = tmp("staged-calibration");
    let _ = std::fs::remove_dir_all(&staged);
    let s = staged.to_str().unwrap();
    let plan = common::plan(uwdt(&[
        "scenario",
        "calibrate",
        "--config",
        g,
        "--out",
        s,
        "--plan",
    ]));
    let names = common::stage_names(&plan);
    // 28 candidates, 12 to a stage
    assert_eq!(
        names,
        [
            "sweep/000",
            "sweep/001",
            "sweep/002",
            "refine/0",
            "refine/1"
        ]
    );
    assert_eq!(
        plan[3]["needs"],
        serde_json::json!(["sweep/000", "sweep/001", "sweep/002"])
    );
    for name in &names {
        let o = uwdt(&[
            "scenario",
            "calibrate",
            "--config",
            g,
            "--out",
            s,
            "--stage",
            name,
        ]);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
    }
    let whole = uwdt(&["scenario", "calibrate", "--config", g, "--out", s]);
    assert!(whole.status.success(), "{}", stderr(&whole));
    assert_eq!(whole.stdout, one.stdout, "the same ranking printed");
    assert_eq!(
        std::fs::read(staged.join("calibration.json")).unwrap(),
        std::fs::read(&json).unwrap()
    );
    let o = uwdt(&["scenario", "calibrate", "--config", g, "--plan"]);
    assert_bad_input(&o, "need --out");
}

#[test]
fn malformed_traces_are_clear_errors() {
    let d = tmp("traces");
    std::fs::create_dir_all(&d).unwrap();
    let p = d.join("broken.json");
    std::fs::write(&p, "{\"schema_version\": 1, \"name\": ").unwrap();
    let o = uwdt(&["parity", "--fixtures", d.to_str().unwrap()]);
    assert_bad_input(&o, "broken.json");
    // a structurally valid trace with an impossible lane
    let golden = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/traces/seed100_idle.json"
    ))
    .unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&golden).unwrap();
    v["initial_state"]["vehicles"][1]["lane_index"] = serde_json::json!(["wer", "moon", 0]);
    std::fs::write(&p, serde_json::to_string(&v).unwrap()).unwrap();
    let o = uwdt(&["parity", "--fixtures", d.to_str().unwrap()]);
    assert_bad_input(&o, "vehicles[1].lane_index");
}

#[test]
fn a_tampered_trace_is_a_mismatch_with_exit_1() {
    let d = tmp("tampered");
    std::fs::create_dir_all(&d).unwrap();
    let src = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/traces/");
    let mut v: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(format!("{src}seed101_faster.json")).unwrap(),
    )
    .unwrap();
    let x = v["steps"][3]["vehicles"][0]["position"][0]
        .as_f64()
        .unwrap();
    v["steps"][3]["vehicles"][0]["position"][0] = (x + 1e-4).into();
    std::fs::write(
        d.join("seed101_faster.json"),
        serde_json::to_string(&v).unwrap(),
    )
    .unwrap();
    std::fs::copy(
        format!("{src}seed101_faster_grid.npy"),
        d.join("seed101_faster_grid.npy"),
    )
    .unwrap();
    let o = uwdt(&["parity", "--fixtures", d.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("step 4 (FASTER), vehicle 0 (ego): position differs by 1.000e-4"),
        "{out}"
    );
}

#[test]
fn eval_json_does_not_depend_on_thread_count() {
    let (a, b) = (tmp("t1.json"), tmp("t2.json"));
    for (p, t) in [(&a, "1"), (&b, "2")] {
        let o = uwdt(&[
            "eval",
            "--policy",
            "random",
            "--episodes",
            "40",
            "--seed",
            "9",
            "--threads",
            t,
            "--json",
            p.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let (ja, jb) = (std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    assert_eq!(
        ja, jb,
        "same seed, different thread count must give the same bytes"
    );
    let v: serde_json::Value = serde_json::from_slice(&ja).unwrap();
    for k in ["low", "medium", "high"] {
        assert!(v["by_density"][k]["episodes"].is_u64(), "by_density.{k}");
    }
    for m in [
        "collision_rate",
        "exit_rate",
        "success_rate",
        "mean_speed",
        "episode_length_steps",
        "return",
        "travel_distance_m",
        "time_to_exit_s",
        "halt_duration_s",
    ] {
        let s = &v["overall"][m];
        assert!(
            s["mean"].is_f64() && s["std"].is_f64() && s["ci95"][1].is_f64(),
            "overall.{m}: {s}"
        );
    }
}

#[test]
fn density_restricts_interacting_traffic() {
    let p = tmp("high.json");
    let o = uwdt(&[
        "eval",
        "--policy",
        "idle",
        "--episodes",
        "30",
        "--density",
        "high",
        "--json",
        p.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
    assert_eq!(v["by_density"]["high"]["episodes"], 30);
    assert_eq!(v["by_density"]["low"]["episodes"], 0);
}

#[test]
fn render_writes_an_animated_gif() {
    let p = tmp("ep.gif");
    let o = uwdt(&[
        "render",
        "--seed",
        "4",
        "--policy",
        "faster",
        "--out",
        p.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let bytes = std::fs::read(&p).unwrap();
    assert_eq!(&bytes[..6], b"GIF89a");
    assert!(bytes.len() > 10_000);
}

#[test]
fn scenario_state_round_trips_through_json() {
    let p = tmp("state.json");
    let o = uwdt(&[
        "scenario",
        "--seed",
        "5",
        "--density",
        "medium",
        "--out",
        p.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
    assert_eq!(v["scenario"]["n_interact"], 3);
    assert_eq!(v["roles"][0], "ego");
    assert_eq!(
        v["vehicles"][0]["class"],
        "highway_env.vehicle.controller.MDPVehicle"
    );
}

#[test]
fn expert_commands_name_their_bad_input() {
    assert_bad_input(
        &uwdt(&["expert", "consistency", "--episodes", "1", "--replans", "0"]),
        "--replans",
    );
    assert_bad_input(
        &uwdt(&[
            "expert",
            "consistency",
            "--episodes",
            "1",
            "--belief",
            "psychic",
        ]),
        "psychic",
    );
    assert_bad_input(
        &uwdt(&[
            "expert",
            "consistency",
            "--episodes",
            "1",
            "--value-tolerance=-1",
        ]),
        "value_tolerance",
    );
    let bad = tmp("not-episodes.jsonl");
    std::fs::write(&bad, "{\"hello\": 1}\n").unwrap();
    assert_bad_input(
        &uwdt(&["expert", "relabel", "--episodes", bad.to_str().unwrap()]),
        "line 1: not an episode record",
    );
    assert_bad_input(
        &uwdt(&[
            "generate",
            "--episodes",
            "1",
            "--out",
            tmp("dart").to_str().unwrap(),
            "--dart-epsilon",
            "1.5",
        ]),
        "dart_epsilon",
    );
}

/// `expert consistency` writes its JSON with the agreement at the top level, and the
/// decisive default agrees with itself; `eval --episodes-out` feeds `expert relabel`.
#[test]
fn consistency_and_relabel_run_end_to_end() {
    let j = tmp("consistency.json");
    let o = uwdt(&[
        "expert",
        "consistency",
        "--episodes",
        "2",
        "--seed",
        "3",
        "--replans",
        "2",
        "--budget",
        "8",
        "--horizon",
        "4",
        "--json",
        j.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&j).unwrap()).unwrap();
    assert_eq!(v["agreement"].as_f64(), Some(1.0), "{v}");
    assert!(v["by_density"].is_object() && v["by_action"].is_object());
    let eps = tmp("faster-episodes.jsonl");
    let o = uwdt(&[
        "eval",
        "--policy",
        "faster",
        "--episodes",
        "6",
        "--seed",
        "1",
        "--episodes-out",
        eps.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r = tmp("relabel.json");
    let o = uwdt(&[
        "expert",
        "relabel",
        "--episodes",
        eps.to_str().unwrap(),
        "--budget",
        "8",
        "--horizon",
        "4",
        "--json",
        r.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&r).unwrap()).unwrap();
    assert_eq!(v["report"]["episodes"], 6, "{v}");
    // a record that cannot be replayed is refused before any planning, naming it; a value
    // of the wrong type is named by its field
    let text = std::fs::read_to_string(&eps).unwrap();
    let mut lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let last = lines.len() - 1;
    lines[last]["steps"][0]["action"] = serde_json::json!(9);
    let bad_eps = tmp("bad-episodes.jsonl");
    let write = |lines: &[serde_json::Value]| {
        let t: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
        std::fs::write(&bad_eps, t.join("\n")).unwrap();
    };
    write(&lines);
    let relabel = || {
        uwdt(&[
            "expert",
            "relabel",
            "--episodes",
            bad_eps.to_str().unwrap(),
            "--budget",
            "100000",
            "--horizon",
            "20",
        ])
    };
    let t0 = std::time::Instant::now();
    assert_bad_input(&relabel(), "action 9 is not 0..=4");
    assert!(t0.elapsed().as_secs() < 30, "the planner ran first");
    lines[last]["steps"][0]["action"] = serde_json::json!("left");
    write(&lines);
    assert_bad_input(&relabel(), "field `steps[0].action`");
}

/// A reader that goes away (`| head`) ends the program quietly; a full disk is an error
/// naming standard output, exit 2, never a panic.
#[test]
fn a_closed_or_full_stdout_is_handled() {
    use std::process::{Command, Stdio};
    // a pipe whose reader is gone before the program starts: its first write fails
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let o = Command::new(env!("CARGO_BIN_EXE_uwdt"))
        .args(["train", "defaults"])
        .stdout(writer)
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    assert!(o.status.success(), "{:?}: {}", o.status, stderr(&o));
    assert!(!stderr(&o).contains("panicked"), "{}", stderr(&o));
    if std::path::Path::new("/dev/full").exists() {
        let full = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .unwrap();
        let o = Command::new(env!("CARGO_BIN_EXE_uwdt"))
            .arg("config")
            .stdout(full)
            .output()
            .unwrap();
        assert_bad_input(&o, "cannot write to standard output");
    }
}

/// What `train defaults` prints, `--config` takes back; a model the simulator cannot play
/// is refused before any run folder is made, naming the file.
#[test]
fn train_defaults_round_trip_and_bad_models_leave_no_folder() {
    // `uwdt train CMD` on a dataset that does not exist, with config file `f`
    let train_missing = |cmd: &str, out: &PathBuf, f: &PathBuf| {
        uwdt(&[
            "train",
            cmd,
            "--data",
            "/nonexistent-dataset",
            "--out",
            out.to_str().unwrap(),
            "--config",
            f.to_str().unwrap(),
        ])
    };
    for (which, cmd) in [("sequence", "dt"), ("baselines", "cql")] {
        let o = uwdt(&["train", "defaults", which]);
        assert!(o.status.success(), "{}", stderr(&o));
        let f = tmp(&format!("defaults-{which}.toml"));
        std::fs::write(&f, &o.stdout).unwrap();
        // a missing dataset is the only complaint: the file itself is accepted
        let o = train_missing(cmd, &tmp(&format!("never-{which}")), &f);
        assert_bad_input(&o, "nonexistent-dataset");
    }
    let f = tmp("three-actions.toml");
    std::fs::write(&f, "[model]\nactions = 3\n").unwrap();
    let out = tmp("three-actions-run");
    let _ = std::fs::remove_dir_all(&out);
    let o = train_missing("dt", &out, &f);
    assert_bad_input(&o, "actions = 3");
    assert!(stderr(&o).contains("three-actions.toml"), "{}", stderr(&o));
    assert!(!out.exists(), "no half-made run folder");
}

/// An output never replaces a device, nor another output or an input of the same command.
#[test]
fn outputs_never_replace_devices_or_inputs() {
    let o = uwdt(&[
        "eval",
        "--policy",
        "idle",
        "--episodes",
        "2",
        "--json",
        "/dev/null",
    ]);
    assert_bad_input(&o, "not a regular file");
    let a = tmp("same.json");
    let o = uwdt(&[
        "eval",
        "--policy",
        "idle",
        "--episodes",
        "2",
        "--json",
        a.to_str().unwrap(),
        "--episodes-out",
        a.to_str().unwrap(),
    ]);
    assert_bad_input(&o, "name the same file");
    let o = uwdt(&[
        "eval",
        "--policy",
        "idle",
        "--episodes",
        "2",
        "--target-return",
        "NaN",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let o = uwdt(&[
        "eval",
        "--policy",
        "faster",
        "--episodes",
        "2",
        "--threads",
        "100000",
    ]);
    assert_bad_input(&o, "--threads 100000");
    let o = uwdt(&[
        "generate",
        "--episodes",
        "18446744073709551615",
        "--out",
        "/tmp/x",
    ]);
    assert_bad_input(&o, "--episodes 18446744073709551615");
    let o = uwdt(&[
        "generate",
        "--episodes",
        "2",
        "--horizon",
        "4294967295",
        "--out",
        "/tmp/x",
    ]);
    assert_bad_input(&o, "horizon");
}

/// Every command that writes a file refuses, before any work and without touching it, an
/// output path that is a FIFO (or a link to one): never replaced, never blocked on.
#[cfg(unix)]
#[test]
fn no_output_path_replaces_a_fifo() {
    use std::os::unix::fs::FileTypeExt;
    let fifo = tmp("out.fifo");
    let _ = std::fs::remove_file(&fifo);
    if !std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .is_ok_and(|s| s.success())
    {
        return; // no mkfifo on this system
    }
    let link = tmp("out-link.json");
    let _ = std::fs::remove_file(&link);
    std::os::unix::fs::symlink(&fifo, &link).unwrap();
    // inputs some commands need
    let data = tmp("fifo-data");
    let _ = std::fs::remove_dir_all(&data);
    let eps = tmp("fifo-episodes.jsonl");
    for args in [
        vec![
            "generate",
            "--episodes",
            "2",
            "--budget",
            "4",
            "--horizon",
            "2",
            "--out",
            data.to_str().unwrap(),
        ],
        vec![
            "eval",
            "--policy",
            "faster",
            "--episodes",
            "2",
            "--episodes-out",
            eps.to_str().unwrap(),
        ],
    ] {
        let o = uwdt(&args);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    for out in [&fifo, &link] {
        let f = out.to_str().unwrap();
        let cases: Vec<Vec<&str>> = vec![
            vec!["eval", "--policy", "idle", "--episodes", "2", "--json", f],
            vec![
                "eval",
                "--policy",
                "idle",
                "--episodes",
                "2",
                "--episodes-out",
                f,
            ],
            vec!["render", "--seed", "0", "--policy", "idle", "--out", f],
            vec!["scenario", "--seed", "0", "--out", f],
            vec![
                "expert",
                "consistency",
                "--episodes",
                "1",
                "--replans",
                "1",
                "--budget",
                "4",
                "--horizon",
                "2",
                "--json",
                f,
            ],
            vec![
                "expert",
                "relabel",
                "--episodes",
                eps.to_str().unwrap(),
                "--budget",
                "4",
                "--horizon",
                "2",
                "--json",
                f,
            ],
            vec![
                "dataset",
                "export",
                data.to_str().unwrap(),
                "--format",
                "npz",
                "--out",
                f,
            ],
        ];
        for args in cases {
            let o = uwdt(&args);
            assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
            assert!(
                stderr(&o).contains("not a regular file"),
                "{args:?}: {}",
                stderr(&o)
            );
            assert!(
                std::fs::metadata(&fifo).unwrap().file_type().is_fifo(),
                "{args:?}"
            );
        }
    }
}

/// Every count a flag takes is bounded: a huge one is a clear error naming the flag, exit
/// 2, before anything is allocated or looped over.
#[test]
fn every_count_is_bounded() {
    let huge = "18446744073709551615";
    for (args, needle) in [
        (&["bench", "conv", "--batch", "100000000"][..], "--batch"),
        (&["bench", "expert", "--decisions", huge], "--decisions"),
        (&["bench", "sim", "--steps", huge], "--steps"),
        (&["bench", "train", "--threads", "100000"], "--threads"),
        (&["bench", "train", "--batch", "0"], "--batch"),
        (
            &[
                "expert",
                "consistency",
                "--episodes",
                "1",
                "--replans",
                huge,
            ],
            "--replans",
        ),
        (
            &["train", "sac", "--out", "/tmp/never", "--envs", "1000000"],
            "sac.envs",
        ),
        (
            &["train", "sac", "--out", "/tmp/never", "--env-steps", huge],
            "sac.env_steps",
        ),
        (&["scenario", "calibrate", "--top", "0"], "--top"),
        (
            &[
                "eval",
                "--policy",
                "mcts",
                "--episodes",
                "1",
                "--margin-penalty",
                "1e308",
            ],
            "margin_penalty",
        ),
        (
            &[
                "eval",
                "--policy",
                "mcts",
                "--episodes",
                "1",
                "--exploration",
                "inf",
            ],
            "exploration",
        ),
    ] {
        let o = uwdt(args);
        assert_bad_input(&o, needle);
    }
    assert!(!std::path::Path::new("/tmp/never").exists());
}

/// A FIFO (or a device) where a folder's file should be — a dataset shard, `meta.json`, a
/// run's model, a trace's grid — is refused at once, naming it, never waited on.
#[test]
fn a_fifo_inside_a_folder_is_refused_not_waited_on() {
    let mkfifo = |p: &std::path::Path| {
        let _ = std::fs::remove_file(p);
        std::process::Command::new("mkfifo")
            .arg(p)
            .status()
            .is_ok_and(|s| s.success())
    };
    let probe = tmp("probe.fifo");
    if !mkfifo(&probe) {
        return; // no mkfifo on this system
    }
    let data = tmp("fifo-in-data");
    let _ = std::fs::remove_dir_all(&data);
    let o = common::generate_tiny(&data, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let shard = std::fs::read_dir(&data)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|x| x == "uwds"))
        .unwrap();
    let t0 = std::time::Instant::now();
    for victim in [shard.clone(), data.join("meta.json")] {
        let kept = std::fs::read(&victim).unwrap();
        assert!(mkfifo(&victim));
        let o = uwdt(&["dataset", "stats", data.to_str().unwrap()]);
        assert_bad_input(&o, "FIFO");
        assert!(stderr(&o).contains(victim.file_name().unwrap().to_str().unwrap()));
        std::fs::remove_file(&victim).unwrap();
        std::fs::write(&victim, kept).unwrap();
    }
    // a trace whose grid file is a FIFO
    let traces = tmp("fifo-traces");
    let _ = std::fs::remove_dir_all(&traces);
    std::fs::create_dir_all(&traces).unwrap();
    let fixtures = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/traces");
    for f in ["seed100_idle.json", "network.json"] {
        std::fs::copy(fixtures.join(f), traces.join(f)).unwrap();
    }
    assert!(mkfifo(&traces.join("seed100_idle_grid.npy")));
    let o = uwdt(&["parity", "--fixtures", traces.to_str().unwrap()]);
    assert_bad_input(&o, "seed100_idle_grid.npy");
    assert!(stderr(&o).contains("FIFO"), "{}", stderr(&o));
    assert!(t0.elapsed().as_secs() < 60);
}

/// A path that is not UTF-8 (which no JSON or TOML record can hold) is refused before
/// anything is made: no folder, no lock, no panic.
#[test]
fn a_non_utf8_path_is_refused_before_anything_is_written() {
    use std::os::unix::ffi::OsStrExt;
    let dir = tmp("non-utf8");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join(std::ffi::OsStr::from_bytes(b"data-\xff"));
    let run = dir.join("run");
    let cases: [Vec<&std::ffi::OsStr>; 2] = [
        vec![
            "generate".as_ref(),
            "--episodes".as_ref(),
            "2".as_ref(),
            "--out".as_ref(),
            bad.as_os_str(),
        ],
        vec![
            "train".as_ref(),
            "dt".as_ref(),
            "--data".as_ref(),
            bad.as_os_str(),
            "--out".as_ref(),
            run.as_os_str(),
        ],
    ];
    for args in cases {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_uwdt"))
            .args(args)
            .output()
            .unwrap();
        assert_bad_input(&o, "not valid UTF-8");
    }
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0);
}

/// TOML's `nan` and `inf` in any configuration are named by key (not reported as a type
/// error of a null, which is what they would become in a JSON table).
#[test]
fn non_finite_settings_are_named_by_key() {
    let p = tmp("nan.toml");
    std::fs::write(
        &p,
        "name = \"tight\"\nego_speed = 8.0\n[env]\nreward_speed_range = [nan, 16.0]\n",
    )
    .unwrap();
    let o = uwdt(&[
        "eval",
        "--policy",
        "idle",
        "--episodes",
        "1",
        "--config",
        p.to_str().unwrap(),
    ]);
    assert_bad_input(&o, "env.reward_speed_range[0]");
    assert!(
        stderr(&o).contains("is not a finite number"),
        "{}",
        stderr(&o)
    );
    assert!(stderr(&o).contains("nan.toml"));
    std::fs::write(&p, "[train]\nlearning_rate = inf\n").unwrap();
    let o = uwdt(&[
        "train",
        "dt",
        "--data",
        "/nonexistent",
        "--out",
        tmp("nan-run").to_str().unwrap(),
        "--config",
        p.to_str().unwrap(),
    ]);
    assert_bad_input(&o, "train.learning_rate");
    assert!(
        stderr(&o).contains("is not a finite number"),
        "{}",
        stderr(&o)
    );
    assert!(!tmp("nan-run").exists());
}
