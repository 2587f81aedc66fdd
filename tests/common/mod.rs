//! What the CLI test suites share: running the binary and scratch folders.
#![allow(dead_code)] // each test crate uses its own part

use std::path::PathBuf;
use std::process::{Command, Output};

/// Runs the `uwdt` binary with `args`.
pub fn uwdt(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_uwdt"))
        .args(args)
        .output()
        .expect("run uwdt")
}

/// `uwdt generate` of a two-episode dataset with a tiny expert into `out` (`extra` appended):
/// the smallest real dataset a test can make.
pub fn generate_tiny(out: &std::path::Path, extra: &[&str]) -> Output {
    let out = out.to_str().expect("a UTF-8 scratch path");
    let mut args = vec![
        "generate",
        "--episodes",
        "2",
        "--budget",
        "4",
        "--horizon",
        "2",
        "--out",
        out,
    ];
    args.extend_from_slice(extra);
    uwdt(&args)
}

/// The output of a run that must succeed (its stderr on failure).
pub fn ok(o: Output) -> Output {
    assert!(
        o.status.success(),
        "uwdt failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

/// A fresh path `name` in this test process's scratch folder for `suite` (removed first
/// if a previous test left it).
pub fn scratch(suite: &str, name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("uwdt-{suite}-test-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    let p = d.join(name);
    let _ = std::fs::remove_dir_all(&p);
    p
}

/// The stages a `--plan` run prints (it must succeed), in the study's order.
pub fn plan(o: Output) -> Vec<serde_json::Value> {
    let o = ok(o);
    match serde_json::from_slice(&o.stdout).expect("--plan prints JSON") {
        serde_json::Value::Array(stages) => stages,
        other => panic!("--plan printed {other}, expected an array of stages"),
    }
}

/// The names of a plan's stages.
pub fn stage_names(stages: &[serde_json::Value]) -> Vec<&str> {
    stages
        .iter()
        .map(|s| s["name"].as_str().expect("a stage's name"))
        .collect()
}
