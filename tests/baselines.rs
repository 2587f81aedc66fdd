//! The baselines end to end through the CLI: BC, CQL and SAC train on tiny budgets, their
//! run folders play as policies, the same seed gives the same bytes whatever the thread
//! count, a killed CQL or SAC run resumes to the same bytes, and bad settings are named.

use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::OnceLock;

mod common;
use common::{ok, uwdt};

fn tmp(name: &str) -> PathBuf {
    common::scratch("baselines", name)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// An 8-episode expert dataset, made once per test process.
fn dataset() -> &'static Path {
    static D: OnceLock<PathBuf> = OnceLock::new();
    D.get_or_init(|| {
        let d = tmp("data");
        ok(uwdt(&[
            "generate",
            "--episodes",
            "8",
            "--seed",
            "5",
            "--budget",
            "4",
            "--out",
            s(&d),
        ]));
        d
    })
}

/// Small networks so the tests run fast.
fn config(name: &str, extra: &str) -> PathBuf {
    let p = tmp(name).with_extension("toml");
    std::fs::write(
        &p,
        format!(
            "[net]\nconv_channels = [8, 8, 16]\nembedding = 16\nhidden = 32\n[cql]\nupdates = 12\nbatch_size = 8\ncheckpoint_every = 4\ntarget_update_interval = 5\n[sac]\nenv_steps = 120\nenvs = 4\nlearning_starts = 40\nbatch_size = 8\nlog_every = 5\n{extra}"
        ),
    )
    .unwrap();
    p
}

fn eval_json(policy: &Path) -> serde_json::Value {
    let j = tmp(&format!(
        "eval-{}.json",
        policy.file_name().unwrap().to_string_lossy()
    ));
    ok(uwdt(&[
        "eval",
        "--policy",
        s(policy),
        "--episodes",
        "4",
        "--seed",
        "9",
        "--json",
        s(&j),
    ]));
    serde_json::from_str(&std::fs::read_to_string(&j).unwrap()).unwrap()
}

fn cql(out: &Path, cfg: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "train",
        "cql",
        "--data",
        s(dataset()),
        "--out",
        s(out),
        "--config",
        s(cfg),
    ];
    args.extend_from_slice(extra);
    uwdt(&args)
}

#[test]
fn cql_trains_resumes_exactly_and_plays() {
    let cfg = config("cql", "");
    let a = tmp("cql-a");
    ok(cql(&a, &cfg, &["--threads", "1"]));
    let b = tmp("cql-b");
    ok(cql(&b, &cfg, &["--threads", "2"]));
    let model = std::fs::read(a.join("model.safetensors")).unwrap();
    assert_eq!(model, std::fs::read(b.join("model.safetensors")).unwrap());
    assert_eq!(
        std::fs::read(a.join("log.jsonl")).unwrap(),
        std::fs::read(b.join("log.jsonl")).unwrap()
    );
    // a run stopped after 8 updates, then resumed, ends with the same bytes
    let c = tmp("cql-c");
    let short = config("cql-short", "");
    ok(cql(&c, &short, &["--updates", "8"]));
    // the same config with the full number of updates: rewrite config.json's count so the
    // run is "the same run, interrupted" (what a kill after the 8th update leaves behind)
    let cf = c.join("config.json");
    let j = std::fs::read_to_string(&cf)
        .unwrap()
        .replace("\"updates\": 8", "\"updates\": 12");
    std::fs::write(&cf, j).unwrap();
    std::fs::remove_file(c.join("summary.json")).unwrap();
    ok(cql(&c, &short, &["--resume"]));
    assert_eq!(model, std::fs::read(c.join("model.safetensors")).unwrap());
    assert_eq!(
        std::fs::read(a.join("log.jsonl")).unwrap(),
        std::fs::read(c.join("log.jsonl")).unwrap()
    );
    let e = eval_json(&a);
    assert_eq!(e["overall"]["episodes"], 4);
    // greedy in Q: no action distribution, no entropy
    assert!(e["overall"].get("action_entropy").is_none());
}

#[test]
fn sac_trains_online_deterministically_and_plays_with_its_entropy() {
    let cfg = config("sac", "");
    let a = tmp("sac-a");
    ok(uwdt(&[
        "train",
        "sac",
        "--out",
        s(&a),
        "--config",
        s(&cfg),
        "--threads",
        "1",
    ]));
    let b = tmp("sac-b");
    ok(uwdt(&[
        "train",
        "sac",
        "--out",
        s(&b),
        "--config",
        s(&cfg),
        "--threads",
        "2",
    ]));
    assert_eq!(
        std::fs::read(a.join("model.safetensors")).unwrap(),
        std::fs::read(b.join("model.safetensors")).unwrap()
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["env_steps"], 120);
    assert_eq!(summary["updates"], 21); // at transitions 40, 44, …, 120
    assert!(summary["episodes"].as_u64().unwrap() >= 4);
    let log = std::fs::read_to_string(a.join("log.jsonl")).unwrap();
    assert_eq!(log.lines().count(), 5); // updates 5, 10, 15, 20 and the last, 21
    let e = eval_json(&a);
    let h = e["overall"]["action_entropy"]["mean"].as_f64().unwrap();
    assert!(h > 0.0 && h <= 5f64.ln() + 1e-9, "entropy {h}");
}

fn sac(out: &Path, cfg: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["train", "sac", "--out", s(out), "--config", s(cfg)];
    args.extend_from_slice(extra);
    uwdt(&args)
}

/// A SAC log without its wall-clock field.
fn sac_log(run: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run.join("log.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            v.as_object_mut().unwrap().remove("seconds").unwrap();
            v
        })
        .collect()
}

#[test]
fn sac_killed_part_way_resumes_to_the_same_bytes() {
    // two updates per vector step of 4 environments and a log line (and checkpoint) every
    // 4 updates: every checkpoint falls after the first update of its vector step, with a
    // loss sum pending; 1002 transitions end in a partial vector step
    let cfg = config("sac-k", "update_every = 2\n");
    let text = std::fs::read_to_string(&cfg).unwrap();
    std::fs::write(&cfg, text.replace("log_every = 5", "log_every = 4")).unwrap();
    let steps = ["--env-steps", "1002"];
    let full = tmp("sac-full");
    ok(sac(&full, &cfg, &steps));
    // the same run, killed once it has written a checkpoint past its first few
    let c = tmp("sac-killed");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_uwdt"))
        .args(["train", "sac", "--out", s(&c), "--config", s(&cfg)])
        .args(steps)
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // the checkpoint in place: `checkpoint/`, or `checkpoint.old/` in the middle of a swap
    let checkpoint = |run: &Path| -> Option<(PathBuf, serde_json::Value)> {
        ["checkpoint", "checkpoint.old"].iter().find_map(|d| {
            let dir = run.join(d);
            let text = std::fs::read_to_string(dir.join("progress.json")).ok()?;
            Some((dir, serde_json::from_str(&text).ok()?))
        })
    };
    while checkpoint(&c).is_none_or(|(_, p)| p["progress"]["updates"].as_u64().unwrap() < 20)
        && child.try_wait().unwrap().is_none()
    {
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    let _ = child.kill();
    child.wait().unwrap();
    assert!(
        !c.join("summary.json").exists(),
        "the run was to be killed part-way"
    );
    let (dir, progress) = checkpoint(&c).unwrap();
    assert_eq!(progress["progress"]["sums_n"], 1, "{progress}");
    // as if the kill came during a checkpoint swap, after the log had been appended to and
    // the policy rewritten: resuming must use checkpoint.old, cut the log back and
    // rewrite the policy
    let old = c.join("checkpoint.old");
    if dir != old {
        // (the kill may have come after the new checkpoint was in place but before the
        // old one was removed)
        if old.exists() {
            std::fs::remove_dir_all(&old).unwrap();
        }
        std::fs::rename(&dir, &old).unwrap();
    }
    let log = c.join("log.jsonl");
    let mut text = std::fs::read_to_string(&log).unwrap();
    text.push_str("{\"updates\": 999999}\n");
    std::fs::write(&log, text).unwrap();
    std::fs::write(c.join("model.safetensors"), b"half-written").unwrap();
    // without --resume a used folder is refused
    let o = sac(&c, &cfg, &steps);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--resume"));
    // an edited progress record (its seal no longer matches) is named
    let d = tmp("sac-damaged");
    std::fs::create_dir_all(d.join("checkpoint")).unwrap();
    for f in ["config.json", "log.jsonl"] {
        std::fs::copy(c.join(f), d.join(f)).unwrap();
    }
    for e in std::fs::read_dir(&old).unwrap() {
        let e = e.unwrap().path();
        std::fs::copy(&e, d.join("checkpoint").join(e.file_name().unwrap())).unwrap();
    }
    let pf = d.join("checkpoint/progress.json");
    let fp = progress["progress"]["fingerprint"].as_u64().unwrap();
    let sealed = std::fs::read_to_string(&pf).unwrap();
    let text = sealed.replace(&fp.to_string(), &(fp ^ 1).to_string());
    std::fs::write(&pf, text).unwrap();
    let o = sac(&d, &cfg, &resume_args(&steps));
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("seal") && e.contains("progress.json"), "{e}");
    // a missing tensors file is named
    std::fs::write(&pf, sealed).unwrap();
    std::fs::remove_file(d.join("checkpoint/opt_q1.safetensors")).unwrap();
    let o = sac(&d, &cfg, &resume_args(&steps));
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("opt_q1.safetensors"), "{e}");
    // resumed: the same actor, the same log (but for wall-clock seconds), the same summary
    let summary = |r: &Path| {
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(r.join("summary.json")).unwrap())
                .unwrap();
        v.as_object_mut().unwrap().remove("seconds").unwrap();
        v
    };
    let same = |run: &Path| {
        assert_eq!(
            std::fs::read(full.join("model.safetensors")).unwrap(),
            std::fs::read(run.join("model.safetensors")).unwrap()
        );
        assert_eq!(sac_log(&full), sac_log(run));
        assert_eq!(summary(&full), summary(run));
    };
    ok(sac(&c, &cfg, &resume_args(&steps)));
    same(&c);
    assert_eq!(summary(&c)["env_steps"], 1002);
    assert_eq!(summary(&c)["updates"], 482);
    assert!(!old.exists() && c.join("checkpoint/progress.json").is_file());
    // resuming the finished run changes nothing
    ok(sac(&c, &cfg, &resume_args(&steps)));
    same(&c);
}

fn resume_args<'a>(args: &[&'a str]) -> Vec<&'a str> {
    let mut v = args.to_vec();
    v.push("--resume");
    v
}

#[test]
fn bc_trains_without_returns_and_plays() {
    let p = tmp("bc").with_extension("toml");
    std::fs::write(
        &p,
        "[model]\nconv_channels = [8, 8, 16]\nd_model = 16\ncontext = 8\nlayers = 2\n[train]\nepochs = 2\nbatch_size = 4\n",
    )
    .unwrap();
    let run = tmp("bc-run");
    ok(uwdt(&[
        "train",
        "bc",
        "--data",
        s(dataset()),
        "--out",
        s(&run),
        "--config",
        s(&p),
    ]));
    let cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("config.json")).unwrap()).unwrap();
    assert_eq!(cfg["objective"], "bc");
    assert_eq!(cfg["model"]["return_token"], false);
    let e = eval_json(&run);
    assert!(e["overall"]["action_entropy"]["steps"].as_u64().unwrap() > 0);
}

#[test]
fn bad_baseline_settings_are_named() {
    let cfg = config("bad", "");
    let bad = tmp("bad.toml");
    std::fs::write(
        &bad,
        std::fs::read_to_string(&cfg)
            .unwrap()
            .replace("hidden = 32", "hidden = 0"),
    )
    .unwrap();
    let o = uwdt(&[
        "train",
        "sac",
        "--out",
        s(&tmp("bad-sac")),
        "--config",
        s(&bad),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("hidden"));
    std::fs::write(&bad, "[cql]\nalpah = 1.0\n").unwrap();
    let o = cql(&tmp("bad-cql"), &bad, &[]);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("bad.toml") && e.contains("alpah"), "{e}");
    let o = uwdt(&[
        "train",
        "sac",
        "--out",
        s(&tmp("bad-sac2")),
        "--env-steps",
        "0",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("sac.env_steps"));
    let o = uwdt(&[
        "eval",
        "--policy",
        s(&tmp("cql-missing")),
        "--episodes",
        "1",
    ]);
    assert_eq!(o.status.code(), Some(2));
}
