//! Stage folders: each stage of the study writes into `ROOT/<name>` and, when it has
//! finished, a `stage.json` with the hash of everything it was made from. A stage whose
//! mark carries the same hash (and whose outputs still load) is skipped; an interrupted
//! stage is resumed where it can be, redone otherwise; a folder made from other settings
//! is an error naming it, never overwritten.

use crate::error::{read_json, Result, StudyError};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// FNV-1a over the JSON of a value: the stage's identity.
pub fn hash_of(v: &impl Serialize) -> String {
    let bytes = serde_json::to_vec(v).expect("serialisable");
    format!("{:016x}", uwdt_store::fnv1a64(&bytes))
}

#[derive(Serialize, Deserialize)]
struct StageMark {
    stage: String,
    hash: String,
    seconds: f64,
}

/// A finished (or skipped) stage, for the report.
pub struct StageTime {
    pub name: String,
    pub seconds: f64,
    /// Made by an earlier run and reused.
    pub reused: bool,
}

/// The stages of one study folder, in the order they ran.
pub struct Stages {
    root: PathBuf,
    pub done: Vec<StageTime>,
}

impl Stages {
    pub fn new(root: &Path) -> Self {
        Stages {
            root: root.to_path_buf(),
            done: Vec::new(),
        }
    }

    /// [`Stages::new`] for a study's `--out`, refused when it is another command's folder
    /// (a dataset or a training run) or a file: a study writes beside its stages, and
    /// nothing a user owns is mixed into one. `finals` are the files and `final_dirs` the
    /// folders the study writes last, checked now rather than after hours of stages.
    pub fn open(root: &Path, finals: &[&str], final_dirs: &[&str]) -> Result<Self> {
        let not = |what: &str| {
            Err(StudyError::Config(format!(
                "--out {} is {what}, not a study folder: a study writes its stages into a folder of its own; use another --out",
                root.display()
            )))
        };
        if root.exists() && !root.is_dir() {
            return not("a file");
        }
        if root.join(uwdt_dataset::META).exists() {
            return not("a dataset (it holds meta.json)");
        }
        if root.join("config.json").exists() || root.join("model.safetensors").exists() {
            return not("a training run (it holds config.json or model.safetensors)");
        }
        for name in finals {
            let f = root.join(name);
            uwdt_store::regular_or_absent(&f)
                .map_err(StudyError::io("cannot write the study's output", &f))?;
        }
        for name in final_dirs {
            let d = root.join(name);
            if d.exists() && !d.is_dir() {
                return Err(StudyError::Config(format!(
                    "{} is not a folder: the study writes its figures there; move it away",
                    d.display()
                )));
            }
        }
        Ok(Self::new(root))
    }

    /// Runs `stage` into `root/name` unless it is already done with the same `hash` and
    /// its outputs pass `verify`. `work(dir, resume)` gets `resume = true` when an
    /// unfinished attempt is there and the stage can resume it.
    pub fn run(
        &mut self,
        name: &str,
        hash: &str,
        resumable: bool,
        work: impl FnOnce(&Path, bool) -> Result<()>,
        verify: impl Fn(&Path) -> Result<()>,
    ) -> Result<PathBuf> {
        let dir = self.root.join(name);
        let mark = dir.join("stage.json");
        if mark.exists() {
            let m: StageMark = read_json(&mark, "a stage record")?;
            if m.hash == hash {
                // a finished stage is trusted only if what it made still checks out
                verify(&dir).map_err(|e| StudyError::Damaged {
                    stage: name.into(),
                    dir: dir.clone(),
                    source: Box::new(e),
                })?;
                eprintln!("[{name}] up to date ({}), skipped", dir.display());
                self.done.push(StageTime {
                    name: name.into(),
                    seconds: m.seconds,
                    reused: true,
                });
                return Ok(dir);
            }
            return Err(StudyError::Stale {
                stage: name.into(),
                dir,
                found: m.hash,
                expected: hash.into(),
            });
        }
        // a folder left empty (killed before its command wrote anything but its lock or a
        // temporary) starts afresh
        let started = dir.exists()
            && std::fs::read_dir(&dir)
                .map_err(StudyError::io("cannot read", &dir))?
                .any(|e| {
                    e.map_or(true, |e| {
                        e.file_name() != uwdt_store::LOCK_FILE
                            && !uwdt_store::is_temporary(&e.path())
                    })
                });
        let resume = started && resumable;
        if dir.exists() && !resumable {
            std::fs::remove_dir_all(&dir)
                .map_err(StudyError::io("cannot clear the unfinished", &dir))?;
        }
        eprintln!("[{name}] {}", if resume { "resuming" } else { "running" });
        let t0 = std::time::Instant::now();
        let stage = |e| StudyError::Stage {
            stage: name.into(),
            source: Box::new(e),
        };
        work(&dir, resume).map_err(stage)?;
        verify(&dir).map_err(|e| StudyError::Unverified {
            stage: name.into(),
            source: Box::new(e),
        })?;
        let seconds = t0.elapsed().as_secs_f64();
        std::fs::create_dir_all(&dir).map_err(StudyError::io("cannot create", &dir))?;
        let text = serde_json::to_string_pretty(&StageMark {
            stage: name.into(),
            hash: hash.into(),
            seconds,
        })
        .map_err(StudyError::json("a stage record"))?;
        crate::error::write(&mark, text.as_bytes())?;
        eprintln!("[{name}] done in {seconds:.0} s");
        self.done.push(StageTime {
            name: name.into(),
            seconds,
            reused: false,
        });
        Ok(dir)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("uwdt-stages-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn make(dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).unwrap();
        std::fs::write(dir.join("out.txt"), "made").unwrap();
        Ok(())
    }

    fn check(dir: &Path) -> Result<()> {
        std::fs::read_to_string(dir.join("out.txt"))
            .map(|_| ())
            .map_err(StudyError::io("cannot read", dir.join("out.txt")))
    }

    #[test]
    fn a_finished_stage_is_skipped_and_another_configuration_refused() {
        let root = scratch("skip");
        let mut st = Stages::new(&root);
        st.run("a", "h1", false, |d, _| make(d), check).unwrap();
        assert!(!st.done[0].reused);
        let mut ran = false;
        st.run(
            "a",
            "h1",
            false,
            |d, _| {
                ran = true;
                make(d)
            },
            check,
        )
        .unwrap();
        assert!(!ran && st.done[1].reused);
        let e = st.run("a", "h2", false, |d, _| make(d), check).unwrap_err();
        assert!(matches!(e, StudyError::Stale { .. }), "{e}");
        // what was made is untouched
        assert_eq!(
            std::fs::read_to_string(root.join("a/out.txt")).unwrap(),
            "made"
        );
        // a finished stage whose outputs are gone is not trusted
        std::fs::remove_file(root.join("a/out.txt")).unwrap();
        let e = st.run("a", "h1", false, |d, _| make(d), check).unwrap_err();
        assert!(matches!(e, StudyError::Damaged { .. }), "{e}");
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn an_unfinished_stage_resumes_only_when_it_can() {
        let root = scratch("resume");
        std::fs::create_dir_all(root.join("r")).unwrap();
        std::fs::write(root.join("r/partial"), "x").unwrap();
        std::fs::create_dir_all(root.join("n")).unwrap();
        std::fs::write(root.join("n/partial"), "x").unwrap();
        let mut st = Stages::new(&root);
        let mut seen = None;
        st.run(
            "r",
            "h",
            true,
            |d, resume| {
                seen = Some(resume);
                make(d)
            },
            check,
        )
        .unwrap();
        assert_eq!(seen, Some(true));
        assert!(root.join("r/partial").exists());
        st.run(
            "n",
            "h",
            false,
            |d, resume| {
                seen = Some(resume);
                make(d)
            },
            check,
        )
        .unwrap();
        assert_eq!(seen, Some(false));
        // a stage that cannot resume starts from an empty folder
        assert!(!root.join("n/partial").exists());
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn a_failed_stage_names_itself_and_leaves_no_mark() {
        let root = scratch("fail");
        let mut st = Stages::new(&root);
        let e = st
            .run(
                "f",
                "h",
                false,
                |_, _| Err(StudyError::Config("boom".into())),
                check,
            )
            .unwrap_err();
        assert_eq!(e.to_string(), "stage f");
        assert!(!root.join("f/stage.json").exists());
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn the_hash_is_the_content_not_the_object() {
        assert_eq!(hash_of(&("a", 1)), hash_of(&("a", 1)));
        assert_ne!(hash_of(&("a", 1)), hash_of(&("a", 2)));
    }
}
