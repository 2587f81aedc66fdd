//! Records the compiler and the tensor library's version for the study report's
//! environment section (`uwdt pipeline`).

use std::path::PathBuf;
use std::process::Command;

fn main() {
    let rustc = std::env::var("RUSTC").unwrap_or_else(|_| "rustc".into());
    let version = Command::new(rustc)
        .arg("--version")
        .output()
        .ok()
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|| "unknown".into());
    println!("cargo:rustc-env=UWDT_RUSTC_VERSION={version}");
    // candle-core's version(s) as the workspace's Cargo.lock resolved them
    let lock = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("set by cargo"))
        .join("../../Cargo.lock");
    let text = std::fs::read_to_string(&lock).unwrap_or_default();
    let versions: Vec<&str> = text
        .split("[[package]]")
        .filter(|p| p.lines().any(|l| l.trim() == "name = \"candle-core\""))
        .filter_map(|p| p.lines().find_map(|l| l.trim().strip_prefix("version = ")))
        .map(|v| v.trim_matches('"'))
        .collect();
    let candle = if versions.is_empty() {
        println!(
            "cargo:warning=no candle-core entry in {}; the study report will say `unknown`",
            lock.display()
        );
        "unknown".to_string()
    } else {
        versions.join(", ")
    };
    println!("cargo:rustc-env=UWDT_CANDLE_VERSION={candle}");
    println!("cargo:rerun-if-changed={}", lock.display());
    println!("cargo:rerun-if-changed=build.rs");
}
