//! `uwdt pipeline` end to end on a tiny study configuration: every stage runs and the
//! report holds every table and figure; a second run skips every stage and changes no
//! result; a changed configuration is refused, naming the stage folder.

mod common;
use common::{ok, uwdt};
use std::path::Path;

fn set(v: &mut toml::Value, path: &[&str], x: toml::Value) {
    let (last, head) = path.split_last().unwrap();
    let mut t = v;
    for k in head {
        t = match k.parse::<usize>() {
            Ok(i) => t.get_mut(i),
            Err(_) => t.get_mut(*k),
        }
        .unwrap_or_else(|| panic!("no table {k}"));
    }
    assert!(t.get(*last).is_some(), "no field {}", path.join("."));
    t.as_table_mut().unwrap().insert(last.to_string(), x);
}

/// The quick preset's configuration, shrunk to seconds.
fn tiny_config(file: &Path) -> toml::Value {
    let printed = ok(uwdt(&["pipeline", "--print-config"]));
    let mut v: toml::Value = String::from_utf8(printed.stdout).unwrap().parse().unwrap();
    let int = toml::Value::Integer;
    let small_conv = toml::Value::Array(vec![int(8), int(8), int(16)]);
    for (path, x) in [
        (&["dataset_episodes"][..], int(6)),
        (&["entropy_episodes"], int(3)),
        (&["eval_episodes_per_density"], int(3)),
        (&["eval_mixed_episodes"], int(5)),
        (&["dataset_recovery", "0", "episodes"], int(3)),
        (&["expert", "budget"], int(4)),
        (&["sequence", "model", "conv_channels"], small_conv.clone()),
        (&["sequence", "model", "d_model"], int(16)),
        (&["sequence", "model", "context"], int(8)),
        (&["sequence", "model", "layers"], int(2)),
        (&["sequence", "train", "epochs"], int(2)),
        (&["sequence", "train", "batch_size"], int(4)),
        (
            &["sequence", "train", "validation_fraction"],
            toml::Value::Float(0.2),
        ),
        (&["baselines", "net", "conv_channels"], small_conv),
        (&["baselines", "net", "embedding"], int(16)),
        (&["baselines", "net", "hidden"], int(32)),
        (&["baselines", "cql", "updates"], int(10)),
        (&["baselines", "cql", "batch_size"], int(8)),
        (&["baselines", "cql", "checkpoint_every"], int(5)),
        (&["baselines", "sac", "env_steps"], int(60)),
        (&["baselines", "sac", "envs"], int(4)),
        (&["baselines", "sac", "learning_starts"], int(20)),
        (&["baselines", "sac", "batch_size"], int(8)),
        (&["baselines", "sac", "log_every"], int(3)),
    ] {
        set(&mut v, path, x);
    }
    std::fs::write(file, toml::to_string(&v).unwrap()).unwrap();
    v
}

#[test]
fn a_tiny_study_runs_every_stage_and_then_skips_them() {
    let dir = common::scratch("pipeline", "study");
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("study-config.toml");
    let mut v = tiny_config(&cfg);
    let out = dir.join("run");
    let (c, o) = (cfg.to_str().unwrap(), out.to_str().unwrap());
    ok(uwdt(&["pipeline", "--config", c, "--out", o]));
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    for needle in [
        "Table I — low density",
        "Table I — mixed",
        "| UWDT | 3 |",
        "| CQL | 3 |",
        "| UWDT | 5 |",
        "Scenario: the `calibrated` scenario",
        "## Table I as the paper made it — 400 episodes of the training mix",
        "| UWDT (n = 5) |",
        "| BC Transformer | 13.63 ± 7.82 |",
        "## Across regimes",
        "`tight`: collisions [%]",
        "3 at DART ε = 0.5",
        "Table II",
        "Paired comparison — UWDT − DT",
        "Do the learners learn? Against the scripted `faster` policy",
        "| scripted faster | 3 |",
        "figures/fig3_profiles.png",
        "figures/teacher_entropy.png",
        "budget = 4",
        "## Environment",
        "- candle-core: 0.",
        "- compiler: rustc ",
        "| **all stages** |",
    ] {
        assert!(
            report.contains(needle),
            "report lacks {needle:?}:\n{report}"
        );
    }
    for f in [
        "fig3_profiles.png",
        "fig3_profiles.svg",
        "training_curves.png",
        "teacher_entropy.svg",
    ] {
        assert!(out.join("figures").join(f).is_file(), "{f}");
    }
    let eval = std::fs::read(out.join("eval/uwdt/mixed.json")).unwrap();
    let described = std::fs::read(out.join("study.toml")).unwrap();
    // the same command again: every stage is skipped, nothing is recomputed
    let again = ok(uwdt(&["pipeline", "--config", c, "--out", o]));
    let e = String::from_utf8_lossy(&again.stderr);
    // data, recovery-0, 5 trainings, entropy, 7 evaluations and 6 cross-evaluations (all
    // but the expert's)
    assert_eq!(e.matches("skipped").count(), 21, "{e}");
    assert!(!e.contains("] running"), "{e}");
    assert_eq!(
        eval,
        std::fs::read(out.join("eval/uwdt/mixed.json")).unwrap()
    );
    // a training killed after its last checkpoint but before its stage was marked: the
    // next run resumes it (nothing is retrained: the model keeps its bytes) and the report
    // gives the training's own count of its time beside the finishing sitting's
    let model = std::fs::read(out.join("teacher/model.safetensors")).unwrap();
    std::fs::remove_file(out.join("teacher/stage.json")).unwrap();
    let resumed = ok(uwdt(&["pipeline", "--config", c, "--out", o]));
    assert!(
        String::from_utf8_lossy(&resumed.stderr).contains("[teacher] resuming"),
        "{}",
        String::from_utf8_lossy(&resumed.stderr)
    );
    assert_eq!(
        model,
        std::fs::read(out.join("teacher/model.safetensors")).unwrap()
    );
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        report.contains("| resumed: the finishing sitting's time only; its training's own count over every sitting: "),
        "{report}"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["scenario"], "calibrated");
    assert_eq!(summary["mixed"].as_array().unwrap().len(), 7);
    assert_eq!(summary["cross"]["tight"].as_array().unwrap().len(), 6);
    assert_eq!(summary["cross"]["tight"][0]["overall"]["episodes"], 5);
    // another evaluation seed is another configuration of the evaluation stages
    set(&mut v, &["eval_seed"], toml::Value::Integer(7));
    std::fs::write(&cfg, toml::to_string(&v).unwrap()).unwrap();
    let o2 = uwdt(&["pipeline", "--config", c, "--out", o]);
    assert_eq!(o2.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o2.stderr);
    assert!(
        e.contains("eval/mcts") && e.contains("another configuration"),
        "{e}"
    );
    // the refused run leaves the finished study's description as it was
    assert_eq!(described, std::fs::read(out.join("study.toml")).unwrap());
    // a config file with a misspelt field is named
    std::fs::write(&cfg, "preset = \"quick\"\nevall_seed = 3\n").unwrap();
    let o3 = uwdt(&["pipeline", "--config", c, "--out", o]);
    assert_eq!(o3.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o3.stderr).contains("study-config.toml"));
}

/// The quick multi-seed study shrunk to seconds: training seeds 3 and 5, r = 2 with w_max
/// 1.5 and 3 (the whole grid on seed 5 only), one recovery set; written to `dir/seeds.toml`.
fn tiny_seeds(dir: &Path) -> (std::path::PathBuf, toml::Value) {
    let cfg = dir.join("seeds.toml");
    let printed = ok(uwdt(&["seeds", "--preset", "quick", "--print-config"]));
    let mut v: toml::Value = String::from_utf8(printed.stdout).unwrap().parse().unwrap();
    let int = toml::Value::Integer;
    let float = toml::Value::Float;
    for (path, x) in [
        (&["dataset_episodes"][..], int(6)),
        (&["entropy_episodes"], int(3)),
        (&["eval_episodes"], int(4)),
        (&["train_seeds"], toml::Value::Array(vec![int(3), int(5)])),
        (&["ratios"], toml::Value::Array(vec![float(2.0)])),
        (
            &["ceilings"],
            toml::Value::Array(vec![float(1.5), float(3.0)]),
        ),
        (&["expert", "budget"], int(4)),
        (
            &["sequence", "model", "conv_channels"],
            toml::Value::Array(vec![int(8), int(8), int(16)]),
        ),
        (&["sequence", "model", "d_model"], int(16)),
        (&["sequence", "model", "context"], int(8)),
        (&["sequence", "model", "layers"], int(2)),
        (&["sequence", "train", "epochs"], int(1)),
        (&["sequence", "train", "batch_size"], int(4)),
        (&["sequence", "train", "validation_fraction"], float(0.2)),
    ] {
        set(&mut v, path, x);
    }
    // seed 5 gets the whole grid, seed 3 its first cell only (the quick preset leaves the
    // field out: every seed every cell)
    v.as_table_mut()
        .unwrap()
        .insert("ablation_seeds".into(), toml::Value::Array(vec![int(5)]));
    // one recovery set: the learners train on both datasets
    let recovery: toml::Value =
        "episodes = 3\nseed = 9\ndart_epsilon = 0.5\ndart_noise = \"faster\"\n"
            .parse()
            .unwrap();
    v.as_table_mut().unwrap().insert(
        "dataset_recovery".into(),
        toml::Value::Array(vec![recovery]),
    );
    std::fs::write(&cfg, toml::to_string(&v).unwrap()).unwrap();
    (cfg, v)
}

#[test]
fn a_tiny_multi_seed_study_pairs_every_student_with_its_seeds_dt() {
    let dir = common::scratch("pipeline", "seeds");
    std::fs::create_dir_all(&dir).unwrap();
    let (cfg, mut v) = tiny_seeds(&dir);
    let float = toml::Value::Float;
    let out = dir.join("run");
    let (c, o) = (cfg.to_str().unwrap(), out.to_str().unwrap());
    ok(uwdt(&["seeds", "--config", c, "--out", o]));
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    for needle in [
        "## Mean over training seeds",
        "| UWDT r = 2, w_max = 3 |",
        "| UWDT r = 2, w_max = 1.5 | 5 |",
        "| UWDT r = 2, w_max = 1.5 | 3 |",
        "| DT | 3 |",
        "Of the 1 UWDT cell trained on more than one seed",
        "1 more cell of the ablation ran on training seed [5] only",
        "On reach-exit, ",
        "## Teachers' deployment entropy",
        "### Collisions by density within the mixed group",
        "- wall time of all 14 stages",
        "3 at DART ε = 0.5 (`--dart-noise faster`, seed 9) — 9 episodes for DT, UWDT and BC",
    ] {
        assert!(
            report.contains(needle),
            "report lacks {needle:?}:\n{report}"
        );
    }
    // each seed's students learn from that seed's teacher, with the cell's weights
    let run: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("seed-5/uwdt-r2-w3/config.json")).unwrap(),
    )
    .unwrap();
    let u = &run["objective"]["uwdt"];
    assert!(
        u["teacher"]["run"]
            .as_str()
            .unwrap()
            .ends_with("seed-5/teacher"),
        "{run}"
    );
    assert_eq!(u["student"]["w_max"], 3.0);
    assert_eq!(u["student"]["r"], 2.0);
    assert_eq!(run["train"]["seed"], 5);
    let also = run["data"]["also"]
        .as_array()
        .expect("the recovery set is joined");
    assert_eq!(also.len(), 1, "{run}");
    assert_eq!(also[0]["episodes"], 3);
    assert!(also[0]["dir"].as_str().unwrap().ends_with("recovery-0"));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary.as_array().unwrap().len(), 2 + 3);
    assert!(!out.join("seed-3/uwdt-r2-w3").exists());
    // again: nothing is recomputed
    let again = ok(uwdt(&["seeds", "--config", c, "--out", o]));
    let e = String::from_utf8_lossy(&again.stderr);
    assert_eq!(e.matches("skipped").count(), 14, "{e}");
    // a grid value out of range is named before anything runs
    set(&mut v, &["ratios"], toml::Value::Array(vec![float(0.5)]));
    std::fs::write(&cfg, toml::to_string(&v).unwrap()).unwrap();
    let bad = uwdt(&["seeds", "--config", c, "--out", o]);
    assert_eq!(bad.status.code(), Some(2));
    let e = String::from_utf8_lossy(&bad.stderr);
    assert!(e.contains("`ratios`") && e.contains("seeds.toml"), "{e}");
}

/// `--plan` and `--stage`, what a cluster runs (`python -m uwdt.cluster`): the plan lists
/// every stage with the stages it reads, makes nothing; a stage whose inputs are missing or
/// a name the plan lacks is refused; made one stage at a time in the plan's order (one
/// thread each), then assembled by a plain run that skips every stage, the study is the
/// same, summary byte for byte, as one made in one go.
#[test]
fn a_study_made_one_stage_at_a_time_is_the_same_study() {
    let dir = common::scratch("pipeline", "stages");
    std::fs::create_dir_all(&dir).unwrap();
    let (cfg, _) = tiny_seeds(&dir);
    let c = cfg.to_str().unwrap();
    let whole = dir.join("whole");
    ok(uwdt(&[
        "seeds",
        "--config",
        c,
        "--out",
        whole.to_str().unwrap(),
    ]));
    let parts = dir.join("parts");
    let p = parts.to_str().unwrap();
    let plan = |out: &str| common::plan(uwdt(&["seeds", "--config", c, "--out", out, "--plan"]));
    let stages = plan(p);
    assert!(!parts.exists(), "--plan makes nothing");
    assert_eq!(stages.len(), 14);
    let names = common::stage_names(&stages);
    assert_eq!(&names[..3], ["data", "recovery-0", "seed-3/teacher"]);
    let needs = |name: &str| -> Vec<String> {
        let s = stages.iter().find(|s| s["name"] == name).unwrap();
        s["needs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|n| n.as_str().unwrap().to_string())
            .collect()
    };
    assert_eq!(
        needs("seed-5/uwdt-r2-w3"),
        ["data", "recovery-0", "seed-5/teacher", "seed-5/entropy"]
    );
    assert_eq!(needs("eval/seed-5/uwdt-r2-w3"), ["seed-5/uwdt-r2-w3"]);
    assert!(stages.iter().all(|s| s["done"] == false));
    // every stage comes after the stages it reads
    for (i, s) in stages.iter().enumerate() {
        for n in s["needs"].as_array().unwrap() {
            assert!(names[..i].contains(&n.as_str().unwrap()), "{s}");
        }
    }
    let early = uwdt(&[
        "seeds",
        "--config",
        c,
        "--out",
        p,
        "--stage",
        "seed-3/teacher",
    ]);
    assert_eq!(early.status.code(), Some(2));
    let e = String::from_utf8_lossy(&early.stderr);
    assert!(
        e.contains("reads the stage data, which is not done yet"),
        "{e}"
    );
    let unknown = uwdt(&[
        "seeds",
        "--config",
        c,
        "--out",
        p,
        "--stage",
        "seed-9/teacher",
    ]);
    assert_eq!(unknown.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&unknown.stderr).contains("no such stage"));
    for name in &names {
        ok(uwdt(&[
            "seeds",
            "--config",
            c,
            "--out",
            p,
            "--stage",
            name,
            "--threads",
            "1",
        ]));
        assert!(
            !parts.join("summary.json").exists(),
            "a stage alone writes no report"
        );
    }
    // a stage already done is skipped (a retried task does nothing)
    let again = ok(uwdt(&[
        "seeds", "--config", c, "--out", p, "--stage", "data",
    ]));
    assert!(String::from_utf8_lossy(&again.stderr).contains("up to date"));
    assert!(plan(p).iter().all(|s| s["done"] == true));
    let assembled = ok(uwdt(&["seeds", "--config", c, "--out", p]));
    let e = String::from_utf8_lossy(&assembled.stderr);
    assert_eq!(e.matches("skipped").count(), 14, "{e}");
    assert_eq!(
        std::fs::read(whole.join("summary.json")).unwrap(),
        std::fs::read(parts.join("summary.json")).unwrap()
    );
    // the pipeline plans the same way
    let pipe = dir.join("pipe-config.toml");
    tiny_config(&pipe);
    let pplan = common::plan(uwdt(&[
        "pipeline",
        "--config",
        pipe.to_str().unwrap(),
        "--out",
        dir.join("pipe").to_str().unwrap(),
        "--plan",
    ]));
    let pnames = common::stage_names(&pplan);
    for n in [
        "data",
        "teacher",
        "entropy",
        "uwdt",
        "bc",
        "cql",
        "sac",
        "eval/mcts",
        "eval/uwdt",
    ] {
        assert!(pnames.contains(&n), "{n} in {pnames:?}");
    }
    let uwdt_needs = &pplan.iter().find(|s| s["name"] == "uwdt").unwrap()["needs"];
    assert_eq!(
        uwdt_needs,
        &serde_json::json!(["data", "recovery-0", "teacher", "entropy"])
    );
}
