//! Training end to end through the CLI: a tiny dataset is overfitted; the same seed gives
//! the same bytes whatever the thread count; a killed run resumes to the same bytes; the
//! entropy report and the student run; a run folder is a policy; bad input is named.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

mod common;
use common::{ok, uwdt};

fn tmp(name: &str) -> PathBuf {
    common::scratch("train", name)
}

/// A 12-episode expert dataset, made once per test process.
fn dataset() -> &'static Path {
    static D: OnceLock<PathBuf> = OnceLock::new();
    D.get_or_init(|| {
        let d = tmp("data");
        ok(uwdt(&[
            "generate",
            "--episodes",
            "12",
            "--seed",
            "3",
            "--budget",
            "4",
            "--shard-size",
            "6",
            "--out",
            d.to_str().unwrap(),
        ]));
        d
    })
}

/// A small model (the paper's grid, fewer channels and layers) so the tests run fast.
fn config(name: &str, extra: &str) -> PathBuf {
    let p = tmp(name).with_extension("toml");
    std::fs::write(
        &p,
        format!(
            "[model]\nconv_channels = [8, 8, 16]\nd_model = 16\ncontext = 8\nlayers = 2\n{extra}\n[train]\nbatch_size = 4\nlearning_rate = 1e-3\nvalidation_fraction = 0.2\n"
        ),
    )
    .unwrap();
    p
}

fn train(kind: &str, out: &Path, cfg: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "train",
        kind,
        "--data",
        dataset().to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--config",
        cfg.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    uwdt(&args)
}

fn bytes(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn log_lines(run: &Path, kind: &str) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run.join("log.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|v| v["kind"] == kind)
        .collect()
}

#[test]
fn a_tiny_dataset_is_overfitted() {
    let cfg = config("overfit", "dropout = 0.0\nspatial_dropout = 0.0");
    let run = tmp("overfit");
    ok(train(
        "dt",
        &run,
        &cfg,
        &["--epochs", "60", "--learning-rate", "3e-3"],
    ));
    let epochs = log_lines(&run, "epoch");
    assert_eq!(epochs.len(), 60);
    let first = epochs[0]["train_loss"].as_f64().unwrap();
    let last = epochs[59]["train_loss"].as_f64().unwrap();
    // from about ln 5 to a memorised training set
    assert!(first > 1.2, "first epoch loss {first}");
    assert!(
        last < 0.25,
        "after 60 epochs the training loss is still {last}"
    );
    let summary: serde_json::Value =
        serde_json::from_slice(&bytes(&run.join("summary.json"))).unwrap();
    assert_eq!(summary["epochs"], 60);
}

#[test]
fn the_same_seed_gives_the_same_bytes_whatever_the_thread_count() {
    let cfg = config("same", "");
    let (a, b) = (tmp("same-a"), tmp("same-b"));
    ok(train("dt", &a, &cfg, &["--epochs", "2", "--threads", "2"]));
    ok(train("dt", &b, &cfg, &["--epochs", "2", "--threads", "1"]));
    assert!(bytes(&a.join("model.safetensors")) == bytes(&b.join("model.safetensors")));
    assert_eq!(log_lines(&a, "step"), log_lines(&b, "step"));
    let c = tmp("same-c");
    ok(train("dt", &c, &cfg, &["--epochs", "2", "--seed", "9"]));
    assert!(bytes(&a.join("model.safetensors")) != bytes(&c.join("model.safetensors")));
}

/// Starts `uwdt ARGS` writing the run folder `run`, and kills it once the first epoch's
/// checkpoint is on disk and some of the second epoch is logged.
fn kill_after_the_first_epoch(args: &[&str], run: &Path) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_uwdt"))
        .args(args)
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    loop {
        let done = run.join("checkpoint/progress.json").exists();
        let steps = std::fs::read_to_string(run.join("log.jsonl"))
            .map(|s| s.matches("\"step\"").count())
            .unwrap_or(0);
        if done && steps > 3 {
            break;
        }
        assert!(
            t0.elapsed().as_secs() < 600,
            "no checkpoint after 10 minutes"
        );
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let _ = child.kill();
    let _ = child.wait();
    assert!(
        !run.join("summary.json").exists(),
        "the run was to be killed part-way"
    );
}

#[test]
fn a_killed_run_resumes_to_the_same_bytes() {
    // the paper-size network, so that an epoch lasts long enough to be interrupted
    let cfg = tmp("resume").with_extension("toml");
    std::fs::write(
        &cfg,
        "[train]\nbatch_size = 4\nlearning_rate = 1e-3\nvalidation_fraction = 0.2\n",
    )
    .unwrap();
    let whole = tmp("resume-whole");
    ok(train("dt", &whole, &cfg, &["--epochs", "4"]));
    let run = tmp("resume-killed");
    kill_after_the_first_epoch(
        &[
            "train",
            "dt",
            "--data",
            dataset().to_str().unwrap(),
            "--out",
            run.to_str().unwrap(),
            "--config",
            cfg.to_str().unwrap(),
            "--epochs",
            "4",
        ],
        &run,
    );
    // without --resume the folder is refused; with other settings, resume is refused
    let o = train("dt", &run, &cfg, &["--epochs", "4"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--resume"));
    let o = train("dt", &run, &cfg, &["--epochs", "5", "--resume"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("other settings"));
    ok(train("dt", &run, &cfg, &["--epochs", "4", "--resume"]));
    assert!(bytes(&whole.join("model.safetensors")) == bytes(&run.join("model.safetensors")));
    assert_eq!(log_lines(&whole, "step"), log_lines(&run, "step"));
    assert_eq!(log_lines(&run, "epoch").len(), 4);
}

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

/// The student's cached teacher entropies are refilled on resume as the finished epochs
/// filled them, so a killed and resumed UWDT ends with the bytes of an unbroken one.
#[test]
fn a_killed_student_resumes_to_the_same_bytes() {
    let cfg = tmp("resume-student").with_extension("toml");
    std::fs::write(
        &cfg,
        "[train]\nbatch_size = 4\nlearning_rate = 1e-3\nvalidation_fraction = 0.2\n",
    )
    .unwrap();
    let teacher = tmp("resume-student-teacher");
    ok(train("dt", &teacher, &cfg, &["--epochs", "2"]));
    let t = teacher.to_str().unwrap().to_string();
    ok(uwdt(&["entropy", "--teacher", &t, "--episodes", "6"]));
    let data = dataset().to_str().unwrap().to_string();
    let c = cfg.to_str().unwrap().to_string();
    let args = |out: &Path| -> Vec<String> {
        [
            "train",
            "uwdt",
            "--data",
            &data,
            "--teacher",
            &t,
            "--out",
            out.to_str().unwrap(),
            "--config",
            &c,
            "--epochs",
            "4",
        ]
        .iter()
        .map(|a| a.to_string())
        .collect()
    };
    let whole = tmp("resume-student-whole");
    ok(uwdt(&strs(&args(&whole))));
    let run = tmp("resume-student-killed");
    kill_after_the_first_epoch(&strs(&args(&run)), &run);
    let mut resumed = args(&run);
    resumed.push("--resume".into());
    ok(uwdt(&strs(&resumed)));
    assert!(bytes(&whole.join("model.safetensors")) == bytes(&run.join("model.safetensors")));
    // the step log carries the batch's mean teacher entropy and its largest weight
    assert_eq!(log_lines(&whole, "step"), log_lines(&run, "step"));
}

#[test]
fn the_teacher_gives_an_entropy_report_and_trains_a_student_and_both_play() {
    let cfg = config("student", "");
    let teacher = tmp("teacher");
    ok(train("dt", &teacher, &cfg, &["--epochs", "2"]));
    // the student needs the entropy report first
    let student = tmp("student");
    let o = uwdt(&[
        "train",
        "uwdt",
        "--data",
        dataset().to_str().unwrap(),
        "--teacher",
        teacher.to_str().unwrap(),
        "--out",
        student.to_str().unwrap(),
        "--config",
        cfg.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("uwdt entropy"));
    ok(uwdt(&[
        "entropy",
        "--teacher",
        teacher.to_str().unwrap(),
        "--episodes",
        "6",
    ]));
    let rep: serde_json::Value =
        serde_json::from_slice(&bytes(&teacher.join("entropy.json"))).unwrap();
    let (lo, hi) = (
        rep["h_min"].as_f64().unwrap(),
        rep["h_max"].as_f64().unwrap(),
    );
    assert!(
        0.0 <= lo && lo < hi && hi <= 5f64.ln() + 1e-9,
        "entropy range {lo}..{hi}"
    );
    assert_eq!(
        rep["histogram_counts"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap())
            .sum::<u64>(),
        rep["steps"].as_u64().unwrap()
    );
    // an entropy no distribution over five actions can have is refused, naming the file
    let report = teacher.join("entropy.json");
    let kept = bytes(&report);
    let mut spoilt = rep.clone();
    spoilt["h_max"] = serde_json::json!(2.0);
    std::fs::write(&report, serde_json::to_vec(&spoilt).unwrap()).unwrap();
    let o = uwdt(&[
        "train",
        "uwdt",
        "--data",
        dataset().to_str().unwrap(),
        "--teacher",
        teacher.to_str().unwrap(),
        "--out",
        tmp("student-spoilt").to_str().unwrap(),
        "--config",
        cfg.to_str().unwrap(),
    ]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(e.contains("entropy.json") && e.contains("h_max"), "{e}");
    // a report of another model (another run's, or this one's before it was resumed)
    let mut other = rep.clone();
    other["model"] = serde_json::json!("0123456789abcdef");
    std::fs::write(&report, serde_json::to_vec(&other).unwrap()).unwrap();
    let o = uwdt(&[
        "train",
        "uwdt",
        "--data",
        dataset().to_str().unwrap(),
        "--teacher",
        teacher.to_str().unwrap(),
        "--out",
        tmp("student-other").to_str().unwrap(),
        "--config",
        cfg.to_str().unwrap(),
    ]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(
        e.contains("entropy.json") && e.contains("field `model`"),
        "{e}"
    );
    std::fs::write(&report, &kept).unwrap();
    ok(uwdt(&[
        "train",
        "uwdt",
        "--data",
        dataset().to_str().unwrap(),
        "--teacher",
        teacher.to_str().unwrap(),
        "--out",
        student.to_str().unwrap(),
        "--config",
        cfg.to_str().unwrap(),
        "--epochs",
        "2",
    ]));
    let steps = log_lines(&student, "step");
    assert!(!steps.is_empty());
    for s in &steps {
        let w = s["max_weight"].as_f64().unwrap();
        assert!(w > 0.0 && w <= 1.5 + 1e-6, "max weight {w}");
        assert!(s["teacher_entropy"].as_f64().unwrap() > 0.0);
    }
    let rc: serde_json::Value =
        serde_json::from_slice(&bytes(&student.join("config.json"))).unwrap();
    let beta = rc["objective"]["uwdt"]["teacher"]["weights"]["beta"]
        .as_f64()
        .unwrap();
    assert!((beta - 1.3f64.ln() / (hi.max(1e-6) / lo.max(1e-6)).ln()).abs() < 1e-9);
    // both runs are policies; greedy play is deterministic and reports the entropy
    for run in [&teacher, &student] {
        let j = tmp("eval.json");
        ok(uwdt(&[
            "eval",
            "--policy",
            run.to_str().unwrap(),
            "--episodes",
            "3",
            "--seed",
            "5",
            "--json",
            j.to_str().unwrap(),
        ]));
        let v: serde_json::Value = serde_json::from_slice(&bytes(&j)).unwrap();
        assert!(v["overall"]["action_entropy"]["max"].as_f64().unwrap() > 0.0);
    }
    let o = uwdt(&[
        "eval",
        "--policy",
        teacher.to_str().unwrap(),
        "--episodes",
        "2",
        "--budget",
        "5",
    ]);
    assert_eq!(o.status.code(), Some(2));
    // an ensemble of one plays exactly like its member; of two, it plays
    let play = |policy: &str| {
        let j = tmp("ensemble.json");
        ok(uwdt(&[
            "eval",
            "--policy",
            policy,
            "--episodes",
            "3",
            "--seed",
            "5",
            "--json",
            j.to_str().unwrap(),
        ]));
        let v: serde_json::Value = serde_json::from_slice(&bytes(&j)).unwrap();
        v["overall"].clone()
    };
    let (t, s) = (teacher.to_str().unwrap(), student.to_str().unwrap());
    assert_eq!(play(&format!("ensemble:{t}")), play(t));
    let both = play(&format!("ensemble:{t},{s}"));
    assert_eq!(both["episodes"], 3);
    let o = uwdt(&[
        "eval",
        "--policy",
        &format!("ensemble:{t},nowhere"),
        "--episodes",
        "1",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("\"nowhere\" is not a training run folder"));
}

#[test]
fn bad_training_input_is_named() {
    let o = uwdt(&[
        "train",
        "dt",
        "--data",
        "/nonexistent/data",
        "--out",
        tmp("bad").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent/data"));
    let cfg = tmp("bad-config").with_extension("toml");
    std::fs::write(&cfg, "[model]\nlayerz = 3\n").unwrap();
    let o = train("dt", &tmp("bad2"), &cfg, &[]);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("bad-config.toml") && e.contains("layerz"), "{e}");
    let cfg = config("bad-heads", "heads = 3");
    let o = train("dt", &tmp("bad3"), &cfg, &[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("heads"));
}

/// Playing a checkpoint builds the same inputs as training: fed an expert episode's grids,
/// actions and rewards with the episode's own initial return-to-go as the target, the
/// policy's distribution at each step equals the model's on the training window ending
/// there.
#[test]
fn the_policy_sees_what_training_saw() {
    use std::sync::Arc;
    use uwdt_nn::infer::Inference;
    use uwdt_nn::{DtPolicy, Mode, Model, ModelConfig, PlaySettings};
    use uwdt_train::sequence::Window;
    let ds = Arc::new(uwdt_dataset::Dataset::open(dataset()).unwrap());
    for token in [
        uwdt_nn::ActionToken::Current,
        uwdt_nn::ActionToken::Previous,
    ] {
        let cfg = ModelConfig {
            conv_channels: vec![8, 8, 16],
            d_model: 16,
            context: 8,
            layers: 2,
            action_token: token,
            ..ModelConfig::default()
        };
        let model = Model::new(cfg.clone(), 5).unwrap();
        let seqs = uwdt_train::Sequences::new(ds.clone(), 0.99, 0.0, 0, &cfg).unwrap();
        let seq = &seqs.all[0];
        let ep = &ds.episodes[seq.episode];
        let settings = PlaySettings {
            target_return: seq.rtg[0],
            rtg_scale: 20.0,
            gamma: 0.99,
            sample: false,
        };
        let mut policy = DtPolicy::new(Arc::new(Inference::new(&model).unwrap()), settings);
        let net = uwdt_sim::RoadNetwork::roundabout();
        let grid = uwdt_sim::observation::OccupancyGrid::new(Default::default());
        let mut chw = vec![0f32; grid.len()];
        for t in 0..seq.len().min(12) {
            ep.observation(&net, &grid, t, &mut chw);
            let (p, _) = policy.distribution(&chw).unwrap();
            // the training window ending at step t (at most K steps)
            let len = (t + 1).min(cfg.context);
            let w = Window {
                seq: 0,
                start: t + 1 - len,
                len,
            };
            let b = seqs
                .batch(&[w], len, 20.0, token, cfg.actions, None)
                .unwrap();
            let (e, _) = model
                .embed_slots(&b.states, &b.slots, &mut Mode::Eval)
                .unwrap();
            let logits = model.logits(&e, &b.steps, &mut Mode::Eval).unwrap();
            let (q, _) = uwdt_nn::model::distributions(&logits)
                .unwrap()
                .pop()
                .unwrap();
            for (a, b) in p.iter().zip(&q) {
                assert!((a - b).abs() < 1e-5, "{token:?} step {t}: {p:?} vs {q:?}");
            }
            policy.record_action(seq.actions[t] as usize);
            uwdt_policy::Policy::observe_reward(&mut policy, ep.steps[t].reward);
        }
    }
}

/// A flipped byte in a model is named when it is played; a log cut shorter than its
/// checkpoint is refused on resume (never padded); a second trainer on a folder in use is
/// told who holds it.
#[test]
fn damaged_models_and_cut_logs_are_refused() {
    let cfg = config("damaged", "");
    let run = tmp("damaged");
    ok(train("dt", &run, &cfg, &["--epochs", "1"]));
    let model = run.join("model.safetensors");
    let good = bytes(&model);
    let mut bad = good.clone();
    let last = bad.len() - 1;
    bad[last] ^= 0x10;
    std::fs::write(&model, &bad).unwrap();
    let o = uwdt(&["eval", "--policy", run.to_str().unwrap(), "--episodes", "2"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("checksum mismatch"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    std::fs::write(&model, &good).unwrap();
    ok(uwdt(&[
        "eval",
        "--policy",
        run.to_str().unwrap(),
        "--episodes",
        "2",
    ]));
    // two tensors of one shape with their names swapped (the data untouched): the seal
    // covers the header, so another network never plays
    std::fs::write(&model, swap_two_tensor_names(&good)).unwrap();
    let o = uwdt(&["eval", "--policy", run.to_str().unwrap(), "--episodes", "2"]);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("mismatch") && e.contains("model.safetensors"),
        "{e}"
    );
    std::fs::write(&model, &good).unwrap();
    // the progress record claims more epochs than were trained: its seal no longer matches
    let pf = run.join("checkpoint/progress.json");
    let kept = bytes(&pf);
    let text = String::from_utf8(kept.clone()).unwrap();
    assert!(text.contains("\"epochs_done\": 1"), "{text}");
    std::fs::write(
        &pf,
        text.replace("\"epochs_done\": 1", "\"epochs_done\": 4"),
    )
    .unwrap();
    let o = train("dt", &run, &cfg, &["--epochs", "1", "--resume"]);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("progress.json") && e.contains("seal"), "{e}");
    std::fs::write(&pf, &kept).unwrap();
    // a same-length edit of a logged number the checkpoint covers
    let log = run.join("log.jsonl");
    let kept = bytes(&log);
    let mut edited = kept.clone();
    let at = edited.iter().position(|b| b.is_ascii_digit()).unwrap();
    edited[at] = if edited[at] == b'7' { b'8' } else { b'7' };
    std::fs::write(&log, &edited).unwrap();
    let o = train("dt", &run, &cfg, &["--epochs", "1", "--resume"]);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("log.jsonl") && e.contains("edited"), "{e}");
    std::fs::write(&log, &kept).unwrap();
    ok(train("dt", &run, &cfg, &["--epochs", "1", "--resume"]));
    // the log loses its tail after the checkpoint
    let text = std::fs::read(&log).unwrap();
    std::fs::write(&log, &text[..text.len() / 2]).unwrap();
    let o = train("dt", &run, &cfg, &["--epochs", "1", "--resume"]);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("the checkpoint covers"), "{e}");
    assert!(!bytes(&log).contains(&0), "the log was not padded");
}

/// A safetensors file with the data offsets of two tensors of the same dtype and shape
/// exchanged: the same bytes of data under each other's names.
fn swap_two_tensor_names(file: &[u8]) -> Vec<u8> {
    let n = u64::from_le_bytes(file[..8].try_into().unwrap()) as usize;
    let mut header: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(&file[8..8 + n]).unwrap();
    let names: Vec<String> = header
        .keys()
        .filter(|k| *k != "__metadata__")
        .cloned()
        .collect();
    let key = |k: &str| (header[k]["dtype"].clone(), header[k]["shape"].clone());
    let (a, b) = names
        .iter()
        .enumerate()
        .find_map(|(i, a)| {
            names[i + 1..]
                .iter()
                .find(|b| key(a) == key(b))
                .map(|b| (a.clone(), b.clone()))
        })
        .expect("two tensors of one shape");
    let oa = header[&a]["data_offsets"].clone();
    let ob = header[&b]["data_offsets"].clone();
    header[&a]["data_offsets"] = ob;
    header[&b]["data_offsets"] = oa;
    let mut text = serde_json::to_vec(&header).unwrap();
    while !text.len().is_multiple_of(8) {
        text.push(b' ');
    }
    let mut out = (text.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&text);
    out.extend_from_slice(&file[8 + n..]);
    out
}

/// `--also-data` trains on the episodes of several datasets (DAgger-style aggregation) and
/// records each in the run's configuration.
#[test]
fn also_data_joins_datasets() {
    let cfg = config("also", "");
    let run = tmp("also");
    let other = tmp("also-data");
    let _ = std::fs::remove_dir_all(&other);
    ok(uwdt(&[
        "generate",
        "--episodes",
        "6",
        "--seed",
        "4",
        "--budget",
        "4",
        "--out",
        other.to_str().unwrap(),
    ]));
    let d = other.to_str().unwrap().to_string();
    ok(train(
        "dt",
        &run,
        &cfg,
        &["--epochs", "1", "--also-data", &d],
    ));
    let c: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("config.json")).unwrap()).unwrap();
    let also = c["data"]["also"][0]["episodes"].as_u64().unwrap();
    assert_eq!(also, 6, "{c}");
    assert_eq!(c["data"]["episodes"].as_u64().unwrap(), 12 + also, "{c}");
    assert_eq!(c["data"]["also"].as_array().unwrap().len(), 1);
    // a plain run's configuration has no `also` at all (earlier runs stay as they were)
    let plain = tmp("also-plain");
    ok(train("dt", &plain, &cfg, &["--epochs", "1"]));
    let text = std::fs::read_to_string(plain.join("config.json")).unwrap();
    assert!(!text.contains("\"also\""), "{text}");
}

/// A run folder another process is writing is refused at once, naming the holder.
#[test]
fn a_run_folder_in_use_is_refused_naming_its_holder() {
    let run = tmp("locked-run");
    std::fs::create_dir_all(&run).unwrap();
    let _held = uwdt_store::lock_folder(&run, "test").unwrap();
    let o = train("dt", &run, &config("locked", ""), &["--epochs", "1"]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("in use by another uwdt") && err.contains(&std::process::id().to_string()),
        "{err}"
    );
}

/// The paper-scale policies committed beside their report still load and play (a change of
/// the model format or of a run configuration's fields must not strand them).
#[test]
fn the_committed_paper_policies_play() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/results/tight/policies");
    for method in ["dt", "uwdt", "bc", "cql", "sac"] {
        let j = tmp(&format!("committed-{method}.json"));
        ok(uwdt(&[
            "eval",
            "--policy",
            root.join(method).to_str().unwrap(),
            "--episodes",
            "2",
            "--seed",
            "777",
            "--json",
            j.to_str().unwrap(),
        ]));
        let v: serde_json::Value = serde_json::from_slice(&bytes(&j)).unwrap();
        assert_eq!(v["overall"]["episodes"], 2, "{method}");
    }
}

/// No command replaces what it reads: every output flag against every input, files inside
/// run and dataset folders included — refused before any work, exit 2, the input intact.
#[test]
fn no_command_replaces_its_own_input() {
    let cfg = config("guard", "");
    let run = tmp("guard-run");
    ok(train("dt", &run, &cfg, &["--epochs", "1"]));
    let model = run.join("model.safetensors");
    let before = bytes(&model);
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let sc = tmp("guard-sc.toml");
    std::fs::write(&sc, "name = \"tight\"\n").unwrap();
    let episodes = tmp("guard-episodes.jsonl");
    ok(uwdt(&[
        "eval",
        "--policy",
        "faster",
        "--episodes",
        "2",
        "--episodes-out",
        &s(&episodes),
    ]));
    let kept = bytes(&episodes);
    let ensemble = format!("ensemble:{},{}", s(&run), s(&run));
    let data = s(dataset());
    let study = tmp("guard-study");
    std::fs::create_dir_all(&study).unwrap();
    let study_toml = study.join("study.toml");
    let printed = ok(uwdt(&["pipeline", "--print-config"])).stdout;
    std::fs::write(&study_toml, &printed).unwrap();
    let grid = tmp("guard-grid.toml");
    let grid_text = ok(uwdt(&["scenario", "calibrate", "--print-config"])).stdout;
    std::fs::write(&grid, &grid_text).unwrap();
    let cases: Vec<Vec<String>> = vec![
        vec![
            "render".into(),
            "--policy".into(),
            s(&run),
            "--out".into(),
            s(&model),
        ],
        vec![
            "eval".into(),
            "--policy".into(),
            ensemble.clone(),
            "--json".into(),
            s(&run.join("config.json")),
        ],
        vec![
            "scenario".into(),
            "--config".into(),
            s(&sc),
            "--out".into(),
            s(&sc),
        ],
        vec![
            "expert".into(),
            "relabel".into(),
            "--episodes".into(),
            s(&episodes),
            "--json".into(),
            s(&episodes),
        ],
        vec![
            "expert".into(),
            "relabel".into(),
            "--episodes".into(),
            s(&episodes),
            "--labels-out".into(),
            s(&episodes),
        ],
        vec![
            "entropy".into(),
            "--teacher".into(),
            s(&run),
            "--out".into(),
            s(&model),
        ],
        vec![
            "train".into(),
            "dt".into(),
            "--data".into(),
            data.clone(),
            "--out".into(),
            data.clone(),
        ],
        vec![
            "train".into(),
            "dt".into(),
            "--data".into(),
            data.clone(),
            "--out".into(),
            s(&dataset().join("run")),
        ],
        vec![
            "train".into(),
            "uwdt".into(),
            "--data".into(),
            data.clone(),
            "--teacher".into(),
            s(&run),
            "--out".into(),
            s(&run),
        ],
        vec![
            "train".into(),
            "cql".into(),
            "--data".into(),
            data.clone(),
            "--out".into(),
            data.clone(),
        ],
        vec![
            "generate".into(),
            "--episodes".into(),
            "1".into(),
            "--config".into(),
            s(&sc),
            "--out".into(),
            s(&sc),
        ],
        vec![
            "generate".into(),
            "--episodes".into(),
            "1".into(),
            "--dart-epsilon".into(),
            "0.5".into(),
            "--dart-noise".into(),
            "policy".into(),
            "--behaviour".into(),
            s(&run),
            "--out".into(),
            s(&run.join("checkpoint")),
        ],
        vec![
            "dataset".into(),
            "merge".into(),
            data.clone(),
            "--out".into(),
            data.clone(),
        ],
        vec![
            "pipeline".into(),
            "--config".into(),
            s(&study_toml),
            "--out".into(),
            s(&study),
        ],
        vec![
            "scenario".into(),
            "calibrate".into(),
            "--config".into(),
            s(&grid),
            "--json".into(),
            s(&grid),
        ],
    ];
    for args in &cases {
        let args: Vec<&str> = args.iter().map(|a| a.as_str()).collect();
        let o = uwdt(&args);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {e}");
        assert!(
            e.contains("would overwrite") || e.contains("name the same file"),
            "{args:?}: {e}"
        );
        assert!(!e.contains("panicked"), "{args:?}: {e}");
    }
    assert_eq!(bytes(&model), before);
    assert_eq!(bytes(&episodes), kept);
    assert_eq!(std::fs::read_to_string(&sc).unwrap(), "name = \"tight\"\n");
    assert_eq!(std::fs::read(&study_toml).unwrap(), printed);
    assert_eq!(std::fs::read(&grid).unwrap(), grid_text);
    assert!(!dataset().join("run").exists());
}

/// Another command's folder, a file or a user's folder as `--out` is refused by name before
/// any work, and a refusal says what differs (hardening round 2, class 7).
#[test]
fn outputs_that_are_another_commands_folder_are_refused_by_name() {
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let bad = |o: &Output, needle: &str| {
        let e = String::from_utf8_lossy(&o.stderr).into_owned();
        assert_eq!(o.status.code(), Some(2), "{e}");
        assert!(e.contains(needle), "stderr should mention {needle:?}: {e}");
        assert!(!e.contains("panicked"), "{e}");
    };
    let cfg = config("folders", "");
    let run = tmp("folders-run");
    ok(train("dt", &run, &cfg, &["--epochs", "1"]));
    let gen = |out: &Path, seed: &str| common::generate_tiny(out, &["--seed", seed]);
    // generate into a user's folder, a file, a run; a dataset of other arguments
    let user = tmp("folders-user");
    std::fs::create_dir_all(&user).unwrap();
    std::fs::write(user.join("notes.txt"), "mine").unwrap();
    bad(&gen(&user, "0"), "holds files but no dataset");
    assert_eq!(std::fs::read_dir(&user).unwrap().count(), 1);
    let file = tmp("folders-file");
    std::fs::write(&file, "mine").unwrap();
    bad(&gen(&file, "0"), "is a file");
    bad(&gen(&run, "0"), "holds files but no dataset");
    let data = tmp("folders-data");
    let _ = std::fs::remove_dir_all(&data);
    ok(gen(&data, "0"));
    bad(&gen(&data, "1"), "spec.seed: 0 → 1");
    // a study into a dataset, a run or a file
    for (out, what) in [
        (&data, "a dataset"),
        (&run, "a training run"),
        (&file, "a file"),
    ] {
        bad(
            &uwdt(&["pipeline", "--out", &s(out), "--episodes", "2"]),
            what,
        );
    }
    assert_eq!(std::fs::read(&file).unwrap(), b"mine");
    // the same dataset twice
    let d = s(dataset());
    let o = train("dt", &tmp("folders-twice"), &cfg, &["--also-data", &d]);
    bad(&o, "are the same dataset");
    // a non-empty --out without --resume is not a failed resume
    let o = train("dt", &user, &cfg, &["--epochs", "1"]);
    bad(&o, "exists and is not empty: pass --resume");
    assert!(!String::from_utf8_lossy(&o.stderr).contains("cannot resume"));
    // a run whose config.json is a folder is named as the run, not as an unknown policy
    let odd = tmp("folders-odd-run");
    std::fs::create_dir_all(odd.join("config.json")).unwrap();
    let o = uwdt(&["eval", "--policy", &s(&odd), "--episodes", "1"]);
    bad(&o, "config.json");
    assert!(!String::from_utf8_lossy(&o.stderr).contains("unknown policy"));
    // an entropy report of the wrong type names its field
    let teacher = tmp("folders-teacher");
    let _ = std::fs::remove_dir_all(&teacher);
    ok(train("dt", &teacher, &cfg, &["--epochs", "1"]));
    ok(uwdt(&[
        "entropy",
        "--teacher",
        &s(&teacher),
        "--episodes",
        "1",
        "--seed",
        "5",
    ]));
    let ej = teacher.join("entropy.json");
    let mut v: serde_json::Value = serde_json::from_slice(&bytes(&ej)).unwrap();
    v["h_max"] = serde_json::json!("high");
    std::fs::write(&ej, v.to_string()).unwrap();
    let o = train(
        "uwdt",
        &tmp("folders-student"),
        &cfg,
        &["--teacher", &s(&teacher), "--epochs", "1"],
    );
    bad(&o, "field `h_max`");
}
