//! The architecture as Cargo sees it: every workspace crate depends only on crates before it
//! in the data flow (scenario → simulator → policy/expert → dataset → network → trainer →
//! evaluator → pictures/report → CLI), and the crate graph in ARCHITECTURE.md is the one
//! `cargo metadata` reports. `UWDT_BLESS=1 cargo test --test architecture` rewrites the
//! graph in ARCHITECTURE.md after a deliberate change.

use std::collections::BTreeMap;
use std::path::Path;

/// The data flow's order; a crate may depend only on crates to its left.
const FLOW: [&str; 13] = [
    "uwdt-store",
    "uwdt-sim",
    "uwdt-policy",
    "uwdt-expert",
    "uwdt-dataset",
    "uwdt-nn",
    "uwdt-train",
    "uwdt-eval",
    "uwdt-render",
    "uwdt-report",
    "uwdt-study",
    "uwdt",
    "uwdt-py",
];

const BEGIN: &str =
    "<!-- crate graph: generated from `cargo metadata` by tests/architecture.rs -->";
const END: &str = "<!-- end of crate graph -->";

/// Workspace crate → its (normal) workspace dependencies.
fn graph() -> BTreeMap<String, Vec<String>> {
    let cargo = option_env!("CARGO").unwrap_or("cargo");
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = std::process::Command::new(cargo)
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .current_dir(root)
        .output()
        .expect("cargo metadata");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let m: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let pkgs = m["packages"].as_array().unwrap();
    let names: Vec<String> = pkgs
        .iter()
        .map(|p| p["name"].as_str().unwrap().to_string())
        .collect();
    pkgs.iter()
        .map(|p| {
            let mut deps: Vec<String> = p["dependencies"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|d| d["kind"].is_null())
                .map(|d| d["name"].as_str().unwrap().to_string())
                .filter(|d| names.contains(d))
                .collect();
            deps.sort_by_key(|d| FLOW.iter().position(|f| f == d));
            (p["name"].as_str().unwrap().to_string(), deps)
        })
        .collect()
}

fn rendered(g: &BTreeMap<String, Vec<String>>) -> String {
    let mut s = format!("{BEGIN}\n```\n");
    for name in FLOW {
        let deps = &g[name];
        let list = if deps.is_empty() {
            "(nothing of ours)".to_string()
        } else {
            deps.join(", ")
        };
        s += &format!("{name:<13} ← {list}\n");
    }
    s += &format!("```\n{END}");
    s
}

#[test]
fn crates_depend_only_on_what_comes_before_them() {
    let g = graph();
    let mut names: Vec<&String> = g.keys().collect();
    names.sort();
    let mut flow: Vec<&str> = FLOW.to_vec();
    flow.sort();
    assert_eq!(
        names.iter().map(|s| s.as_str()).collect::<Vec<_>>(),
        flow,
        "every workspace crate has its place in FLOW"
    );
    for (name, deps) in &g {
        let at = FLOW.iter().position(|f| f == name).unwrap();
        for d in deps {
            let dat = FLOW.iter().position(|f| f == d).unwrap();
            assert!(
                dat < at,
                "{name} depends on {d}, which comes after it in the data flow"
            );
        }
    }
}

#[test]
fn architecture_md_shows_the_real_crate_graph() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("ARCHITECTURE.md");
    let text = std::fs::read_to_string(&path).unwrap();
    let want = rendered(&graph());
    let (Some(b), Some(e)) = (text.find(BEGIN), text.find(END)) else {
        panic!("ARCHITECTURE.md has no generated crate graph ({BEGIN} … {END})");
    };
    let have = &text[b..e + END.len()];
    if have != want {
        if std::env::var_os("UWDT_BLESS").is_some() {
            let new = format!("{}{want}{}", &text[..b], &text[e + END.len()..]);
            std::fs::write(&path, new).unwrap();
            return;
        }
        panic!("ARCHITECTURE.md's crate graph is stale; run UWDT_BLESS=1 cargo test --test architecture\nexpected:\n{want}");
    }
}
