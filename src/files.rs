//! Output files: early writability checks and atomic writes (`uwdt_store`).

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

fn parent_of(p: &Path) -> PathBuf {
    match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Fails now, before any long computation, if `p` cannot be written.
pub fn check_writable(p: &Path) -> Result<()> {
    if p.is_dir() {
        anyhow::bail!("cannot write {}: it is a folder", p.display());
    }
    // the file a write replaces: `p`, or a symbolic link's final target, whose folder is
    // where the temporary goes
    let dest = uwdt_store::destination(p).context("cannot write")?;
    let dir = parent_of(&dest);
    if !dir.is_dir() {
        let target = if dest != p {
            format!(" (a link to {})", dest.display())
        } else {
            String::new()
        };
        anyhow::bail!(
            "cannot write {}{target}: folder {} does not exist",
            p.display(),
            dir.display()
        );
    }
    let probe = dir.join(format!(".uwdt-write-test-{}", std::process::id()));
    std::fs::File::create(&probe).with_context(|| {
        format!(
            "cannot write {}: folder {} is not writable",
            p.display(),
            dir.display()
        )
    })?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

/// Writes `bytes` to `p` atomically: a temporary file in the same folder, then a rename.
pub fn write_atomic(p: &Path, bytes: &[u8]) -> Result<()> {
    uwdt_store::write_atomic(p, bytes).context("cannot write")
}

/// `p` made absolute with its folder resolved (the file itself need not exist), so that
/// two spellings of one path compare equal.
fn resolved(p: &Path) -> PathBuf {
    let dir = parent_of(p);
    let dir = dir.canonicalize().unwrap_or(dir);
    match p.file_name() {
        Some(n) => {
            let whole = dir.join(n);
            // an existing file (or link) resolves fully
            whole.canonicalize().unwrap_or(whole)
        }
        None => dir,
    }
}

/// The first two of `paths` that are one file (after resolving), by index.
fn same_file(paths: &[(&str, &Path)]) -> Option<(usize, usize, PathBuf)> {
    let all: Vec<PathBuf> = paths.iter().map(|(_, p)| resolved(p)).collect();
    (0..all.len()).find_map(|i| {
        (i + 1..all.len())
            .find(|&j| all[i] == all[j])
            .map(|j| (i, j, all[i].clone()))
    })
}

/// Fails if two of `outputs` name the same file, or an output is one of `inputs` or lies
/// inside an input folder: an output must never overwrite what the command reads.
pub fn check_outputs_apart(outputs: &[(&str, &Path)], inputs: &[(&str, &Path)]) -> Result<()> {
    if let Some((i, j, p)) = same_file(outputs) {
        anyhow::bail!(
            "{} and {} name the same file {}: give each its own",
            outputs[i].0,
            outputs[j].0,
            p.display()
        );
    }
    for (fa, a) in outputs {
        let a = resolved(a);
        for (fi, input) in inputs {
            let input = resolved(input);
            if a == input || a.starts_with(&input) {
                anyhow::bail!(
                    "{fa} {} would overwrite {fi} {}: write the output elsewhere",
                    a.display(),
                    input.display()
                );
            }
        }
    }
    Ok(())
}

/// Fails if two of the datasets a command reads are one folder: each would count twice.
pub fn check_distinct(inputs: &[(&str, &Path)]) -> Result<()> {
    if let Some((i, j, _)) = same_file(inputs) {
        anyhow::bail!(
            "{} {} and {} {} are the same dataset: give each dataset once",
            inputs[i].0,
            inputs[i].1.display(),
            inputs[j].0,
            inputs[j].1.display()
        );
    }
    Ok(())
}

/// The files of a training run folder that a command reading the run reads or relies on
/// (an output may sit beside them, as `RUN/eval.json` does, but never replace one).
pub fn run_files(dir: &Path) -> Vec<PathBuf> {
    [
        "config.json",
        "model.safetensors",
        "checkpoint",
        "log.jsonl",
        "summary.json",
        "entropy.json",
        "stage.json",
        uwdt_store::LOCK_FILE,
    ]
    .iter()
    .map(|f| dir.join(f))
    .collect()
}

/// Everything a command reads, labelled by the flag that names it, for
/// [`check_outputs_apart`]: files as they are, the files of run folders ([`run_files`]),
/// and dataset folders whole (nothing may be written inside one).
#[derive(Default)]
pub struct Inputs {
    paths: Vec<(String, PathBuf)>,
}

impl Inputs {
    pub fn new() -> Self {
        Self::default()
    }

    /// A file the command reads.
    pub fn file(mut self, flag: &str, p: Option<&Path>) -> Self {
        if let Some(p) = p {
            self.paths.push((flag.to_string(), p.to_path_buf()));
        }
        self
    }

    /// A training run folder the command reads.
    pub fn run(mut self, flag: &str, dir: &Path) -> Self {
        for f in run_files(dir) {
            self.paths.push((flag.to_string(), f));
        }
        self
    }

    /// A dataset folder the command reads.
    pub fn dataset(mut self, flag: &str, dir: &Path) -> Self {
        self.paths.push((flag.to_string(), dir.to_path_buf()));
        self
    }

    /// Not an input after all: the one file of an input folder the command is meant to
    /// write (`uwdt entropy` writes `TEACHER/entropy.json`).
    pub fn except(mut self, p: &Path) -> Self {
        self.paths.retain(|(_, q)| q != p);
        self
    }

    /// As [`Inputs::check`] for an output folder and the files the command writes in it:
    /// the folder must not be (or lie inside) an input, nor any of those files be one.
    pub fn check_folder(&self, flag: &str, dir: &Path, writes: &[PathBuf]) -> Result<()> {
        let mut outputs: Vec<(&str, &Path)> = vec![(flag, dir)];
        outputs.extend(writes.iter().map(|w| (flag, w.as_path())));
        self.check(&outputs)
    }

    /// Fails if an output replaces one of these inputs or lies inside an input folder (and
    /// if two outputs are the same file).
    pub fn check(&self, outputs: &[(&str, &Path)]) -> Result<()> {
        let inputs: Vec<(&str, &Path)> = self
            .paths
            .iter()
            .map(|(f, p)| (f.as_str(), p.as_path()))
            .collect();
        check_outputs_apart(outputs, &inputs)
    }
}

/// Reads a TOML configuration file; errors name the file and what it should have been.
pub fn read_toml<T: serde::de::DeserializeOwned>(p: &Path, what: &str) -> Result<T> {
    let text = std::fs::read_to_string(p)
        .with_context(|| format!("cannot read config file {}", p.display()))?;
    // TOML's nan and inf are no setting of uwdt's, and would reach a JSON table as null
    // (then named as a type error): refuse them by key first
    if let Ok(table) = toml::from_str::<toml::Value>(&text) {
        if let Some(key) = non_finite(&table, "") {
            anyhow::bail!(
                "config file {}: `{key}` is not a finite number: every setting is a finite value in its range",
                p.display()
            );
        }
    }
    toml::from_str(&text)
        .with_context(|| format!("config file {} is not a valid {what}", p.display()))
}

/// The dotted key of the first `nan` or `inf` in a TOML value.
fn non_finite(v: &toml::Value, at: &str) -> Option<String> {
    let join = |k: &str| {
        if at.is_empty() {
            k.to_string()
        } else {
            format!("{at}.{k}")
        }
    };
    match v {
        toml::Value::Float(x) if !x.is_finite() => Some(format!("{at} = {x}")),
        toml::Value::Table(t) => t.iter().find_map(|(k, v)| non_finite(v, &join(k))),
        toml::Value::Array(a) => a
            .iter()
            .enumerate()
            .find_map(|(i, v)| non_finite(v, &format!("{at}[{i}]"))),
        _ => None,
    }
}
