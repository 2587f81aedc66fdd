//! The run folder of every trainer (sequence models, CQL, SAC): `config.json` written
//! first and checked on resume, an append-only `log.jsonl` cut back to the last
//! checkpoint, and a `checkpoint/` folder of named tensors files + `progress.json`,
//! replaced as a whole.
//!
//! `progress.json` is sealed and bound to what it covers: it records the FNV-1a of the log
//! up to the checkpoint and of each tensors file beside it, and a seal over all of that, so
//! a resume refuses an edited progress record (more epochs claimed), an edited log line of
//! the same length, or a tensors file from another checkpoint.

use crate::TrainError;
use candle_core::Tensor;
use serde::{de::DeserializeOwned, Serialize};
use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};

/// A logged number that JSON wrote as `null` (a NaN: e.g. SAC's recent return before its
/// first finished episode) reads back as NaN.
pub(crate) fn f64_or_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(<Option<f64> as serde::Deserialize>::deserialize(d)?.unwrap_or(f64::NAN))
}

pub(crate) fn io(file: &Path) -> impl Fn(std::io::Error) -> TrainError + '_ {
    move |e| TrainError::Io {
        file: file.to_path_buf(),
        message: e.to_string(),
    }
}

/// A file-store error as a training error, the path named once.
pub(crate) fn store_error(e: uwdt_store::StoreError) -> TrainError {
    match e {
        uwdt_store::StoreError::Io { path, source } => TrainError::Io {
            file: path,
            message: source.to_string(),
        },
        e @ uwdt_store::StoreError::Busy { .. } => TrainError::Busy(e.to_string()),
        e => TrainError::Config(e.to_string()),
    }
}

/// Writes `bytes` to `path` atomically (`uwdt_store::write_atomic`).
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), TrainError> {
    uwdt_store::write_atomic(path, bytes).map_err(store_error)
}

/// The fields in which two configurations differ (`uwdt_store::differing_fields`).
fn differing_fields<C: Serialize>(saved: &C, now: &C) -> Vec<String> {
    match (serde_json::to_value(saved), serde_json::to_value(now)) {
        (Ok(a), Ok(b)) => uwdt_store::differing_fields(&a, &b),
        _ => Vec::new(),
    }
}

/// An open run folder.
pub(crate) struct RunDir {
    pub out: PathBuf,
    /// Held while the run is open: a second trainer in the folder fails at once.
    _lock: uwdt_store::FolderLock,
    log: std::fs::File,
    log_bytes: u64,
    /// FNV-1a of the log's first `log_bytes` bytes.
    log_hash: uwdt_store::Fnv1a,
}

/// Tensors files of a checkpoint, by file stem.
pub(crate) type Tensors = HashMap<String, HashMap<String, Tensor>>;

/// A checkpoint read back: its progress record, its tensors files and the folder they
/// came from (`checkpoint/`, or `checkpoint.old/` after a kill during a swap).
pub(crate) struct Restored<P> {
    pub progress: P,
    pub tensors: Tensors,
    pub dir: PathBuf,
}

impl<P> Restored<P> {
    /// The tensors file `stem`, or an error naming the file that is missing.
    pub fn take(&mut self, stem: &str) -> Result<HashMap<String, Tensor>, TrainError> {
        self.tensors.remove(stem).ok_or_else(|| {
            TrainError::Resume(format!(
                "{} is missing",
                self.dir.join(format!("{stem}.safetensors")).display()
            ))
        })
    }

    /// Restores `opt` (after `t` updates of `params`) from the tensors file `stem`.
    pub fn optimizer(
        &mut self,
        stem: &str,
        opt: &mut crate::optim::AdamW,
        t: u64,
        params: &std::collections::BTreeMap<String, candle_core::Var>,
    ) -> Result<(), TrainError> {
        let state = self.take(stem)?;
        opt.restore(t, state, params, &self.file(stem))
    }

    /// The path of the tensors file `stem`, for error messages.
    pub fn file(&self, stem: &str) -> String {
        self.dir
            .join(format!("{stem}.safetensors"))
            .display()
            .to_string()
    }
}

impl RunDir {
    /// Starts a run in `out` (which must be empty or absent), or, with `resume`, reopens
    /// it: the saved configuration must equal `config`. Returns the folder and the last
    /// checkpoint's progress and tensors, if any.
    pub fn open<C, P>(
        out: &Path,
        config: &C,
        resume: bool,
    ) -> Result<(Self, Option<Restored<P>>), TrainError>
    where
        C: Serialize + DeserializeOwned + PartialEq,
        P: Serialize + DeserializeOwned + HasLogBytes,
    {
        let cfg_file = out.join("config.json");
        // before anything is made: a configuration that cannot be recorded is an error
        let config_text = serde_json::to_string_pretty(config).map_err(|e| {
            TrainError::Config(format!(
                "cannot record the run's configuration in {}: {e} (every path in it must be UTF-8 text)",
                cfg_file.display()
            ))
        })?;
        if out.exists() && !out.is_dir() {
            return Err(TrainError::Config(format!(
                "the output folder {} is a file: a run is a folder; choose another --out",
                out.display()
            )));
        }
        if resume {
            let text = uwdt_store::read_to_string(&cfg_file).map_err(io(&cfg_file))?;
            let saved: C = uwdt_store::from_json(&text).map_err(|e| TrainError::Io {
                file: cfg_file.clone(),
                message: format!("not a run configuration of this kind: {e}"),
            })?;
            if &saved != config {
                let differ = differing_fields(&saved, config);
                return Err(TrainError::Resume(format!(
                    "{} was made with other settings ({}); resume with the same arguments",
                    cfg_file.display(),
                    if differ.is_empty() {
                        "no field differs as written".to_string()
                    } else {
                        differ.join(", ")
                    }
                )));
            }
        } else {
            std::fs::create_dir_all(out).map_err(io(out))?;
        }
        // the lock first, so that of two trainers started on one folder the second is told
        // who holds it
        let lock = uwdt_store::lock_folder(out, "training").map_err(store_error)?;
        // an earlier process killed mid-write left its temporaries (only ours are touched)
        for e in std::fs::read_dir(out).map_err(io(out))?.flatten() {
            if uwdt_store::is_temporary(&e.path()) {
                let _ = std::fs::remove_file(e.path());
            }
        }
        if !resume {
            let mut entries = std::fs::read_dir(out).map_err(io(out))?;
            if entries.any(|e| e.map_or(true, |e| e.file_name() != uwdt_store::LOCK_FILE)) {
                return Err(TrainError::Config(format!(
                    "the output folder {} exists and is not empty: pass --resume to continue the run in it, or choose another --out",
                    out.display()
                )));
            }
            write_atomic(&cfg_file, config_text.as_bytes())?;
        }
        // the files a run writes last, checked before its first update rather than after
        // its last
        for name in ["model.safetensors", "summary.json"] {
            let f = out.join(name);
            uwdt_store::regular_or_absent(&f).map_err(io(&f))?;
        }
        let mut restored: Option<Restored<P>> = None;
        let mut log_check: Option<(String, PathBuf)> = None;
        if resume {
            let dir = [out.join("checkpoint"), out.join("checkpoint.old")]
                .into_iter()
                .find(|d| d.join("progress.json").exists());
            if let Some(dir) = dir {
                let pf = dir.join("progress.json");
                let text = uwdt_store::read_to_string(&pf).map_err(io(&pf))?;
                let record = Record::read(&text, &pf)?;
                let progress: P = serde_json::from_value(record.progress.clone()).map_err(|e| {
                    TrainError::Io {
                        file: pf.clone(),
                        message: format!("field `progress`: {e}"),
                    }
                })?;
                let mut tensors = Tensors::new();
                for (stem, want) in &record.tensors {
                    let p = dir.join(format!("{stem}.safetensors"));
                    let bytes = uwdt_store::read(&p).map_err(io(&p))?;
                    let got = hex(uwdt_store::fnv1a64(&bytes));
                    if &got != want {
                        return Err(TrainError::Resume(format!(
                            "{} is not the file {} was written with (FNV-1a {got}, recorded {want}): the checkpoint was edited or mixed with another; start the run again in a new folder",
                            p.display(),
                            pf.display()
                        )));
                    }
                    let t =
                        uwdt_nn::sealed::load_bytes(&bytes).map_err(|message| TrainError::Io {
                            file: p.clone(),
                            message,
                        })?;
                    tensors.insert(stem.clone(), t);
                }
                log_check = Some((record.log, pf.clone()));
                restored = Some(Restored {
                    progress,
                    tensors,
                    dir,
                });
            }
        }
        let log_file = out.join("log.jsonl");
        let log_bytes = restored.as_ref().map_or(0, |r| r.progress.log_bytes());
        uwdt_store::regular_or_absent(&log_file).map_err(io(&log_file))?;
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log_file)
            .map_err(io(&log_file))?;
        // the log keeps exactly what the checkpoint covers; a log shorter than that lost
        // lines the checkpoint counts, which no resume can give back
        let have = log.metadata().map_err(io(&log_file))?.len();
        if have < log_bytes {
            return Err(TrainError::Resume(format!(
                "{} has {have} bytes but the checkpoint covers {log_bytes}: the log was cut or replaced after the checkpoint; start the run again in a new folder",
                log_file.display()
            )));
        }
        log.set_len(log_bytes).map_err(io(&log_file))?;
        let mut log_hash = uwdt_store::Fnv1a::default();
        if let Some((want, pf)) = log_check {
            use std::io::Read;
            let mut f = uwdt_store::open_regular(&log_file).map_err(io(&log_file))?;
            let mut buf = vec![0u8; 1 << 16];
            loop {
                let n = f.read(&mut buf).map_err(io(&log_file))?;
                if n == 0 {
                    break;
                }
                log_hash.write(&buf[..n]);
            }
            let got = hex(log_hash.finish());
            if got != want {
                return Err(TrainError::Resume(format!(
                    "{} is not the log {} covers (FNV-1a {got} of its first {log_bytes} bytes, recorded {want}): a line was edited after the checkpoint; start the run again in a new folder",
                    log_file.display(),
                    pf.display()
                )));
            }
        }
        Ok((
            Self {
                out: out.to_path_buf(),
                _lock: lock,
                log,
                log_bytes,
                log_hash,
            },
            restored,
        ))
    }

    /// Bytes of the log written so far (to store in the progress).
    pub fn log_bytes(&self) -> u64 {
        self.log_bytes
    }

    /// Appends one JSON line to the log.
    pub fn log(&mut self, v: &serde_json::Value) -> Result<(), TrainError> {
        let line = format!("{v}\n");
        let f = self.out.join("log.jsonl");
        self.log.write_all(line.as_bytes()).map_err(io(&f))?;
        self.log_bytes += line.len() as u64;
        self.log_hash.write(line.as_bytes());
        Ok(())
    }

    /// Replaces the checkpoint with `tensors` and `progress` (temp folder + rename), once
    /// the log lines it covers are on disk.
    pub fn checkpoint<P: Serialize>(
        &self,
        progress: &P,
        tensors: &Tensors,
    ) -> Result<(), TrainError> {
        self.log
            .sync_data()
            .map_err(io(&self.out.join("log.jsonl")))?;
        write_checkpoint(&self.out, progress, self.log_hash.finish(), tensors)
    }

    /// Writes a JSON file of the run atomically.
    pub fn write_json<T: Serialize>(&self, name: &str, v: &T) -> Result<(), TrainError> {
        write_atomic(
            &self.out.join(name),
            serde_json::to_string_pretty(v)
                .expect("serialisable")
                .as_bytes(),
        )
    }
}

/// Progress records that remember how long the log was.
pub(crate) trait HasLogBytes {
    fn log_bytes(&self) -> u64;
}

/// Replaces `out/checkpoint/` with one tensors file per entry of `tensors` and
/// `progress.json`: written into `checkpoint.tmp/`, then swapped in by renames, so a kill
/// leaves either the old or the new checkpoint (`checkpoint.old/` during the swap).
pub(crate) fn write_checkpoint<P: Serialize>(
    out: &Path,
    progress: &P,
    log_hash: u64,
    tensors: &Tensors,
) -> Result<(), TrainError> {
    let tmp = out.join("checkpoint.tmp");
    let (cur, old) = (out.join("checkpoint"), out.join("checkpoint.old"));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(io(&tmp))?;
    }
    std::fs::create_dir_all(&tmp).map_err(io(&tmp))?;
    let mut files = std::collections::BTreeMap::new();
    for (stem, map) in tensors {
        let f = tmp.join(format!("{stem}.safetensors"));
        uwdt_nn::sealed::save(map, &f).map_err(|message| TrainError::Io {
            file: f.clone(),
            message,
        })?;
        let bytes = std::fs::read(&f).map_err(io(&f))?;
        files.insert(stem.clone(), hex(uwdt_store::fnv1a64(&bytes)));
    }
    let pf = tmp.join("progress.json");
    let record = Record {
        progress: serde_json::to_value(progress).expect("serialisable"),
        log: hex(log_hash),
        tensors: files,
    };
    std::fs::write(&pf, record.sealed()).map_err(io(&pf))?;
    if !cur.exists() && old.exists() {
        // an earlier swap was interrupted: keep its checkpoint until this one is in place
        std::fs::rename(&old, &cur).map_err(io(&old))?;
    }
    if old.exists() {
        std::fs::remove_dir_all(&old).map_err(io(&old))?;
    }
    if cur.exists() {
        std::fs::rename(&cur, &old).map_err(io(&cur))?;
    }
    std::fs::rename(&tmp, &cur).map_err(io(&tmp))?;
    if old.exists() {
        std::fs::remove_dir_all(&old).map_err(io(&old))?;
    }
    Ok(())
}

/// Reads a `progress.json`'s text as `--resume` does first: its seal checked, its fields
/// parsed (the `progress_json` fuzz target's entry; `file` names it in errors).
pub fn check_progress_record(text: &str, file: &Path) -> Result<(), TrainError> {
    Record::read(text, file).map(|_| ())
}

/// `text` (a JSON object) with its `seal` recomputed, so that a mutation reaches the parser
/// behind the seal (for the fuzz target); `None` if it is not a JSON object.
pub fn reseal_progress_record(text: &str) -> Option<String> {
    let mut v: serde_json::Value = serde_json::from_str(text).ok()?;
    let m = v.as_object_mut()?;
    m.remove("seal");
    let seal = Record::seal_of(&v);
    v["seal"] = serde_json::Value::String(seal);
    Some(v.to_string())
}

fn hex(h: u64) -> String {
    format!("{h:016x}")
}

/// `progress.json` as written: the trainer's progress, the FNV-1a of the log it covers and
/// of each tensors file (by stem), and `seal`, the FNV-1a of the rest in canonical JSON.
#[derive(Serialize, serde::Deserialize)]
struct Record {
    progress: serde_json::Value,
    log: String,
    tensors: std::collections::BTreeMap<String, String>,
}

impl Record {
    fn seal_of(v: &serde_json::Value) -> String {
        hex(uwdt_store::fnv1a64(
            uwdt_store::canonical_json(v).as_bytes(),
        ))
    }

    /// The record as JSON text with its seal.
    fn sealed(&self) -> String {
        let mut v = serde_json::to_value(self).expect("serialisable");
        let seal = Self::seal_of(&v);
        v["seal"] = serde_json::Value::String(seal);
        serde_json::to_string_pretty(&v).expect("serialisable")
    }

    /// A record read back from `file`, its seal checked.
    fn read(text: &str, file: &Path) -> Result<Self, TrainError> {
        let bad = |message: String| TrainError::Io {
            file: file.to_path_buf(),
            message,
        };
        let mut v: serde_json::Value =
            serde_json::from_str(text).map_err(|e| bad(format!("not JSON: {e}")))?;
        let Some(serde_json::Value::String(want)) =
            v.as_object_mut().and_then(|m| m.remove("seal"))
        else {
            return Err(bad(
                "field `seal`: missing (a checkpoint of an earlier uwdt, or an edited one); start the run again in a new folder".into(),
            ));
        };
        let got = Self::seal_of(&v);
        if got != want {
            return Err(bad(format!(
                "field `seal`: {want}, but the record's FNV-1a is {got}: the progress record was edited; start the run again in a new folder"
            )));
        }
        serde_json::from_value(v).map_err(|e| bad(format!("not a progress record: {e}")))
    }
}
