//! Stage folders: each stage of the study writes into `ROOT/<name>` and, when it has
//! finished, a `stage.json` with the hash of everything it was made from. A stage whose
//! mark carries the same hash (and whose outputs still load) is skipped; an interrupted
//! stage is resumed where it can be, redone otherwise; a folder made from other settings
//! is an error naming it, never overwritten.
//!
//! A study can also be asked for its plan (every stage, its hash, whether it is done, the
//! stages it reads: [`Select::Plan`]) or to make one stage alone once those are done
//! ([`Select::Only`]): what a distributed engine needs to run the stages side by side
//! (`uwdt.cluster`, `docs/cluster.md`). The stages' hashes come from their settings alone,
//! so the plan of a study that has not started is its whole plan.
//!
//! Below the folder record, the stage builders both studies are made of (`pipeline` and
//! `seeds`): the expert datasets, a sequence learner's training, the teacher's entropy and
//! an evaluation, each with the hash it is recorded under.

use crate::entropy::{EntropyOptions, EntropyReport};
use crate::error::{read_json, Result, StudyError};
use crate::learners::{self, Learner};
use crate::methods::{verify_run, EvalFile, GROUPS, MIXED};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use uwdt_eval::{evaluate, EvalOptions};
use uwdt_sim::RoadNetwork;

/// FNV-1a over the JSON of a value: the stage's identity.
pub fn hash_of(v: &impl Serialize) -> String {
    let bytes = serde_json::to_vec(v).expect("serialisable");
    format!("{:016x}", uwdt_store::fnv1a64(&bytes))
}

#[derive(Serialize, Deserialize)]
struct StageMark {
    stage: String,
    hash: String,
    /// The wall time of the sitting that finished the stage.
    seconds: f64,
    /// That sitting resumed an unfinished attempt, so `seconds` is not the stage's whole
    /// time (absent in marks written before it was recorded: false).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    resumed: bool,
    /// When resumed: the stage's own count of its time over every sitting, where it keeps
    /// one (a training's checkpointed seconds, its `summary.json`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    seconds_over_sittings: Option<f64>,
}

/// A finished (or skipped) stage, for the report.
pub struct StageTime {
    pub name: String,
    /// The wall time of the sitting that finished it.
    pub seconds: f64,
    /// Made by an earlier run and reused.
    pub reused: bool,
    /// Finished by a sitting that resumed an unfinished attempt: `seconds` leaves out the
    /// time the earlier sittings spent.
    pub resumed: bool,
    /// When resumed, the stage's own count of its time over every sitting, where it keeps
    /// one (a training run's, as far as its checkpoints counted).
    pub seconds_over_sittings: Option<f64>,
}

impl StageTime {
    /// What the reports print beside a stage's time.
    pub fn remark(&self) -> String {
        let partial = match (self.reused, self.resumed) {
            (false, false) => return String::new(),
            (true, false) => return "from an earlier run".into(),
            (false, true) => "resumed: the finishing sitting's time only",
            (true, true) => "from an earlier run, resumed there: the finishing sitting's time only",
        };
        match self.seconds_over_sittings {
            Some(s) => format!("{partial}; its training's own count over every sitting: {s:.0} s"),
            None => partial.into(),
        }
    }
}

/// Which of a study's stages one invocation makes.
#[derive(Clone, Debug, Default, PartialEq)]
pub enum Select {
    /// Every stage not done yet, then the report: the study.
    #[default]
    All,
    /// None: every stage is only recorded in [`Stages::plan`] (`--plan`).
    Plan,
    /// This stage alone, if the stages it reads are done (`--stage NAME`); the others are
    /// recorded, not made, and no report is written.
    Only(String),
}

/// What one invocation of a study ended with.
#[derive(Debug)]
pub enum Outcome {
    /// [`Select::All`]: every stage done, the report written (its path).
    Report(PathBuf),
    /// [`Select::Plan`]: the stages, in order.
    Plan(Vec<PlannedStage>),
    /// [`Select::Only`]: that stage is done (made now or before).
    Stage(String),
}

/// One stage of a study's plan, in the order the study makes them.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PlannedStage {
    pub name: String,
    pub hash: String,
    /// Finished with this hash (its `stage.json` says so).
    pub done: bool,
    /// The stages whose outputs it reads.
    pub needs: Vec<String>,
}

/// The stages of one study folder, in the order they ran.
pub struct Stages {
    root: PathBuf,
    pub done: Vec<StageTime>,
    select: Select,
    /// Every stage met so far, made or not.
    pub plan: Vec<PlannedStage>,
}

impl Stages {
    pub fn new(root: &Path) -> Self {
        Stages {
            root: root.to_path_buf(),
            done: Vec::new(),
            select: Select::All,
            plan: Vec::new(),
        }
    }

    /// The same folder, making only what `select` asks for.
    pub fn selecting(mut self, select: Select) -> Self {
        self.select = select;
        self
    }

    /// What this invocation makes.
    pub fn select(&self) -> &Select {
        &self.select
    }

    /// After the study's last stage, under [`Select::Plan`] or [`Select::Only`]: what the
    /// invocation ends with (`None` under [`Select::All`]: the study writes its report).
    /// A `--stage` name that is none of the study's is refused, not ignored.
    pub fn finish_selection(self) -> Result<Option<Outcome>> {
        match self.select {
            Select::All => Ok(None),
            Select::Plan => Ok(Some(Outcome::Plan(self.plan))),
            Select::Only(name) => {
                if self.plan.iter().any(|p| p.name == name) {
                    Ok(Some(Outcome::Stage(name)))
                } else {
                    Err(StudyError::Config(format!(
                        "--stage {name}: this study has no such stage (`--plan` lists them: {})",
                        self.plan
                            .iter()
                            .map(|p| p.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    )))
                }
            }
        }
    }

    /// A stage folder's name as the plan names it (`root/seed-0/teacher` → `seed-0/teacher`).
    fn name_of(&self, dir: &Path) -> String {
        dir.strip_prefix(&self.root)
            .unwrap_or(dir)
            .to_string_lossy()
            .into_owned()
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
    /// unfinished attempt is there and the stage can resume it, and returns the stage's own
    /// count of its seconds over every sitting where it keeps one (a training's), else
    /// `None`: a killed sitting cannot record its time, a checkpoint can. `needs` are the
    /// folders of the stages whose outputs it reads (for the plan; they run before it in
    /// any case).
    pub fn run(
        &mut self,
        name: &str,
        hash: &str,
        resumable: bool,
        needs: &[&Path],
        work: impl FnOnce(&Path, bool) -> Result<Option<f64>>,
        verify: impl Fn(&Path) -> Result<()>,
    ) -> Result<PathBuf> {
        let dir = self.root.join(name);
        let mark = dir.join("stage.json");
        let found: Option<StageMark> = if mark.exists() {
            Some(read_json(&mark, "a stage record")?)
        } else {
            None
        };
        let needs: Vec<String> = needs.iter().map(|d| self.name_of(d)).collect();
        self.plan.push(PlannedStage {
            name: name.into(),
            hash: hash.into(),
            done: found.as_ref().is_some_and(|m| m.hash == hash),
            needs: needs.clone(),
        });
        let chosen = match &self.select {
            Select::All => true,
            Select::Plan => false,
            Select::Only(only) => only == name,
        };
        if let Some(m) = found {
            if m.hash == hash {
                if !chosen && self.select != Select::All {
                    // reported in the plan; checked when a stage that reads it is made
                    return Ok(dir);
                }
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
                    resumed: m.resumed,
                    seconds_over_sittings: m.seconds_over_sittings,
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
        if !chosen {
            return Ok(dir);
        }
        if self.select != Select::All {
            // one stage alone: what it reads must be there already
            if let Some(missing) = needs
                .iter()
                .find(|n| !self.plan.iter().any(|p| &p.name == *n && p.done))
            {
                return Err(StudyError::Config(format!(
                    "--stage {name}: it reads the stage {missing}, which is not done yet (`--plan` gives the order)"
                )));
            }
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
        let own_count = work(&dir, resume).map_err(stage)?;
        let seconds_over_sittings = own_count.filter(|_| resume);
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
            resumed: resume,
            seconds_over_sittings,
        })
        .map_err(StudyError::json("a stage record"))?;
        crate::error::write(&mark, text.as_bytes())?;
        if let Some(p) = self.plan.last_mut() {
            p.done = true;
        }
        eprintln!("[{name}] done in {seconds:.0} s");
        self.done.push(StageTime {
            name: name.into(),
            seconds,
            reused: false,
            resumed: resume,
            seconds_over_sittings,
        });
        Ok(dir)
    }
}

// ---- the stage builders both studies use (`pipeline`, `seeds`) ----

/// `episodes` expert episodes from `seed`, in shards of 100, as the expert plays them.
pub(crate) fn expert_dataset(
    seed: u64,
    episodes: usize,
    scenario: &uwdt_sim::scenario::ScenarioConfig,
    expert: &uwdt_expert::MctsConfig,
) -> uwdt_dataset::DatasetSpec {
    uwdt_dataset::DatasetSpec {
        seed,
        episodes,
        shard_size: 100,
        scenario: scenario.clone(),
        expert: expert.clone(),
        dart_epsilon: 0.0,
        dart_noise: uwdt_dataset::DartNoise::Uniform,
        behaviour: None,
    }
}

/// The stage `name` (`data`, `recovery-i`): an expert dataset; returns its folder and hash.
fn dataset_stage(
    st: &mut Stages,
    name: &str,
    spec: &uwdt_dataset::DatasetSpec,
    net: &Arc<RoadNetwork>,
) -> Result<(PathBuf, String)> {
    spec.validate()?;
    let h_data = hash_of(spec);
    let data = st.run(
        name,
        &h_data,
        true,
        &[],
        |dir, _| {
            let bar = crate::progress::bar(spec.n_shards() as u64, "shards");
            uwdt_dataset::generate(dir, spec, None, net, &|| bar.inc(1))?;
            bar.finish_and_clear();
            Ok(None)
        },
        |dir| {
            uwdt_dataset::Dataset::open(dir)?;
            Ok(())
        },
    )?;
    Ok((data, h_data))
}

/// The study's data: the main dataset and the recovery sets' folders, with their hashes.
pub(crate) struct StudyData {
    pub main: PathBuf,
    pub also: Vec<PathBuf>,
    /// The main dataset's hash (what CQL depends on).
    pub h_main: String,
    /// What the sequence learners' stages depend on: the main dataset's hash alone when
    /// there are no recovery sets (so a study without them keeps its earlier hashes).
    pub h_data: String,
}

/// The stages `data` (`spec`) and `recovery-0`, `recovery-1`, … (`sets`, recorded by
/// `spec`'s expert on its scenario).
pub(crate) fn data_stages(
    st: &mut Stages,
    spec: &uwdt_dataset::DatasetSpec,
    sets: &[crate::config::RecoverySet],
    net: &Arc<RoadNetwork>,
) -> Result<StudyData> {
    let (main, h_main) = dataset_stage(st, "data", spec, net)?;
    let mut also = Vec::new();
    let mut hashes = Vec::new();
    for (i, set) in sets.iter().enumerate() {
        let scenario = set.scenario_of(&spec.scenario);
        let mut set_spec = expert_dataset(set.seed, set.episodes, &scenario, &spec.expert);
        set_spec.dart_epsilon = set.dart_epsilon;
        set_spec.dart_noise = set.dart_noise;
        let (dir, h) = dataset_stage(st, &format!("recovery-{i}"), &set_spec, net)?;
        also.push(dir);
        hashes.push(h);
    }
    let h_data = if hashes.is_empty() {
        h_main.clone()
    } else {
        hash_of(&(&h_main, &hashes))
    };
    Ok(StudyData {
        main,
        also,
        h_main,
        h_data,
    })
}

/// The stage `name`: one sequence learner (DT, UWDT, BC) trained on `data` and the
/// datasets `also` (and reading the stages `reads`); returns its run folder.
#[allow(clippy::too_many_arguments)]
pub(crate) fn sequence_stage(
    st: &mut Stages,
    name: &str,
    hash: &str,
    learner: &Learner,
    file: &uwdt_train::settings::TrainFile,
    data: &Path,
    also: &[PathBuf],
    reads: &[&Path],
) -> Result<PathBuf> {
    // the data, and what else the learner reads (a student: its teacher and the entropy stage)
    let needs: Vec<&Path> = std::iter::once(data)
        .chain(also.iter().map(|p| p.as_path()))
        .chain(reads.iter().copied())
        .collect();
    st.run(
        name,
        hash,
        true,
        &needs,
        |dir, resume| {
            let summary = learners::train_sequence(learner, file.clone(), data, also, dir, resume)?;
            Ok(Some(summary.seconds))
        },
        verify_run,
    )
}

/// The stage `name`: the teacher's deployment entropy, written to `teacher/entropy.json`;
/// returns the stage's folder (its mark) and hash.
pub(crate) fn entropy_stage(
    st: &mut Stages,
    name: &str,
    teacher: &Path,
    h_teacher: &str,
    episodes: usize,
    seed: u64,
    scenario: &uwdt_sim::scenario::ScenarioConfig,
) -> Result<(PathBuf, String)> {
    let h_entropy = hash_of(&("entropy", h_teacher, episodes, seed));
    let entropy_file = teacher.join("entropy.json");
    let dir = st.run(
        name,
        &h_entropy,
        false,
        &[teacher],
        |dir, _| {
            std::fs::create_dir_all(dir).map_err(StudyError::io("cannot create", dir))?;
            let (report, _) = crate::entropy::measure(
                teacher,
                &EntropyOptions {
                    episodes,
                    seed,
                    density: None,
                    scenario: scenario.clone(),
                },
            )?;
            eprintln!("{}", report.line());
            report.write(&entropy_file)?;
            Ok(None)
        },
        |_| {
            read_json::<EntropyReport>(&entropy_file, "an entropy report")?;
            Ok(())
        },
    )?;
    Ok((dir, h_entropy))
}

/// One evaluation group of a stage: its name in [`GROUPS`] and how many episodes it plays.
#[derive(Clone, Copy, Debug)]
pub(crate) struct GroupPlan {
    pub name: &'static str,
    pub density: Option<uwdt_sim::scenario::Density>,
    pub episodes: usize,
}

/// The study's own evaluation: every group of [`GROUPS`], the densities with
/// `per_density` episodes each and the mixed group with `mixed`.
pub(crate) fn own_groups(per_density: usize, mixed: usize) -> Vec<GroupPlan> {
    GROUPS
        .iter()
        .enumerate()
        .map(|(i, (name, density))| GroupPlan {
            name,
            density: *density,
            episodes: if i == MIXED { mixed } else { per_density },
        })
        .collect()
}

/// The mixed group alone, with `episodes` episodes.
pub(crate) fn mixed_group(episodes: usize) -> Vec<GroupPlan> {
    vec![GroupPlan {
        name: GROUPS[MIXED].0,
        density: GROUPS[MIXED].1,
        episodes,
    }]
}

/// The stage `name`: the policy of `factory` played in each of `groups` (group i on seed
/// `seed + i`, i its index in [`GROUPS`]), one `<group>.json` each.
#[allow(clippy::too_many_arguments)]
pub(crate) fn eval_stage(
    st: &mut Stages,
    name: &str,
    hash: &str,
    label: &str,
    factory: impl FnOnce() -> Result<Box<dyn uwdt_policy::PolicyFactory>>,
    needs: &[&Path],
    groups: &[GroupPlan],
    seed: u64,
    scenario: &uwdt_sim::scenario::ScenarioConfig,
    net: &Arc<RoadNetwork>,
) -> Result<()> {
    st.run(
        name,
        hash,
        false,
        needs,
        |dir, _| {
            std::fs::create_dir_all(dir).map_err(StudyError::io("cannot create", dir))?;
            let factory = factory()?;
            for GroupPlan {
                name: group,
                density,
                episodes,
            } in groups
            {
                let gi = GROUPS
                    .iter()
                    .position(|(g, _)| g == group)
                    .expect("a group of GROUPS");
                let opts = EvalOptions {
                    episodes: *episodes,
                    seed: seed + gi as u64,
                    density: *density,
                    scenario: scenario.clone(),
                };
                let bar = crate::progress::bar(
                    opts.episodes as u64,
                    &format!("episodes {label} {group}"),
                );
                let eps = evaluate(&opts, net, factory.as_ref(), &|_| bar.inc(1))?;
                bar.finish_and_clear();
                let f = EvalFile {
                    method: label.to_string(),
                    group: group.to_string(),
                    seed: opts.seed,
                    episodes: eps,
                };
                let text = serde_json::to_string(&f).map_err(StudyError::json("an evaluation"))?;
                crate::error::write(&dir.join(format!("{group}.json")), text.as_bytes())?;
            }
            Ok(None)
        },
        |dir| {
            for g in groups {
                let f = dir.join(format!("{}.json", g.name));
                read_json::<EvalFile>(&f, "an evaluation file")?;
            }
            Ok(())
        },
    )?;
    Ok(())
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

    fn make(dir: &Path) -> Result<Option<f64>> {
        std::fs::create_dir_all(dir).unwrap();
        std::fs::write(dir.join("out.txt"), "made").unwrap();
        Ok(None)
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
        st.run("a", "h1", false, &[], |d, _| make(d), check)
            .unwrap();
        assert!(!st.done[0].reused);
        let mut ran = false;
        st.run(
            "a",
            "h1",
            false,
            &[],
            |d, _| {
                ran = true;
                make(d)
            },
            check,
        )
        .unwrap();
        assert!(!ran && st.done[1].reused);
        let e = st
            .run("a", "h2", false, &[], |d, _| make(d), check)
            .unwrap_err();
        assert!(matches!(e, StudyError::Stale { .. }), "{e}");
        // what was made is untouched
        assert_eq!(
            std::fs::read_to_string(root.join("a/out.txt")).unwrap(),
            "made"
        );
        // a finished stage whose outputs are gone is not trusted
        std::fs::remove_file(root.join("a/out.txt")).unwrap();
        let e = st
            .run("a", "h1", false, &[], |d, _| make(d), check)
            .unwrap_err();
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
            &[],
            |d, resume| {
                seen = Some(resume);
                // a training's own count over its sittings (its checkpointed seconds)
                make(d).map(|_| Some(1234.0))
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
            &[],
            |d, resume| {
                seen = Some(resume);
                make(d).map(|_| Some(99.0))
            },
            check,
        )
        .unwrap();
        assert_eq!(seen, Some(false));
        // a stage that cannot resume starts from an empty folder
        assert!(!root.join("n/partial").exists());
        // the resumed stage's time is marked as its finishing sitting's only, in its
        // record too, so a later run's report says so; a fresh stage's record is unchanged
        assert!(st.done[0].resumed && !st.done[1].resumed);
        assert_eq!(st.done[0].seconds_over_sittings, Some(1234.0));
        // a fresh stage's own count is its sitting's: not recorded
        assert_eq!(st.done[1].seconds_over_sittings, None);
        let fresh = std::fs::read_to_string(root.join("n/stage.json")).unwrap();
        assert!(
            !fresh.contains("resumed") && !fresh.contains("sittings"),
            "{fresh}"
        );
        let mut later = Stages::new(&root);
        later
            .run("r", "h", true, &[], |d, _| make(d), check)
            .unwrap();
        assert!(later.done[0].reused && later.done[0].resumed);
        assert_eq!(
            later.done[0].remark(),
            "from an earlier run, resumed there: the finishing sitting's time only; \
             its training's own count over every sitting: 1234 s"
        );
        assert_eq!(st.done[1].remark(), "");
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
                &[],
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
