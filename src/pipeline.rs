//! `uwdt pipeline`: the whole study from one command — expert dataset → DT teacher →
//! deployment entropy → UWDT student → baselines (BC, CQL, SAC) → evaluation of every
//! method on the same seeds → `report.md` with Tables I and II, the paired comparison and
//! the figures.
//!
//! Every stage writes into its own folder and, when it has finished, a `stage.json` with
//! the hash of everything it was made from (its configuration and the hashes of the stages
//! it reads). A stage whose `stage.json` carries the same hash is skipped; an interrupted
//! stage is resumed where its command supports it (dataset, sequence learners, CQL, SAC)
//! and redone otherwise (entropy, evaluations: minutes at most); a stage made from another configuration is an error naming it.

use crate::policies::{self, DtOpts};
use crate::train_cmd::{self, BaselineFile, Learner, TrainFile};
use crate::{files, thread_pool, ScenarioOpts};
use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use uwdt_eval::study::{paired_difference, step_profile};
use uwdt_eval::{evaluate, EpisodeRecord, EvalOptions, EvalSummary, GroupSummary};
use uwdt_expert::MctsConfig;
use uwdt_report::{histogram, line_grid, Panel, Series};
use uwdt_sim::scenario::{Density, ScenarioConfig};
use uwdt_sim::RoadNetwork;
use uwdt_train::cql::CqlLogLine;
use uwdt_train::sac::SacLogLine;
use uwdt_train::trainer::LogLine;

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// Small data and short training: every table and figure in minutes (not the paper's numbers).
    Quick,
    /// The paper's scale: 5,400 expert episodes, Table III's training, 100 episodes per density.
    Paper,
}

#[derive(Args)]
pub struct PipelineArgs {
    /// Scale of the study.
    #[arg(long, value_enum, default_value = "quick")]
    preset: Preset,
    /// The whole study configuration instead of a preset (TOML: edit the `study.toml` a
    /// run writes; every field is required).
    #[arg(long, conflicts_with = "preset")]
    config: Option<PathBuf>,
    /// Output folder (default: runs/<preset>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Override the evaluation episodes per density.
    #[arg(long)]
    episodes: Option<usize>,
    /// Print the study configuration (of --preset or --config) as TOML and exit.
    #[arg(long)]
    print_config: bool,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    threads: Option<usize>,
}

/// Everything the study is made from (printed, and saved as `study.toml`).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudyConfig {
    /// The preset it started from (the report says whether it is the paper's scale).
    pub preset: Preset,
    /// The expert that writes the dataset (and is evaluated as a reference).
    pub expert: MctsConfig,
    pub dataset_episodes: usize,
    pub dataset_seed: u64,
    /// DART noise of the data collection (see `uwdt generate --dart-epsilon`).
    pub dataset_dart_epsilon: f64,
    pub dataset_dart_noise: uwdt_dataset::DartNoise,
    /// DT teacher (= the DT baseline), UWDT student and BC share these settings.
    pub sequence: TrainFile,
    pub baselines: BaselineFile,
    pub entropy_episodes: usize,
    pub entropy_seed: u64,
    pub eval_episodes_per_density: usize,
    pub eval_seed: u64,
    pub scenario: ScenarioConfig,
}

impl StudyConfig {
    pub fn of(preset: Preset) -> Self {
        let mut sequence = TrainFile::default();
        let mut baselines = BaselineFile::default();
        let (dataset_episodes, entropy_episodes, eval_episodes_per_density) = match preset {
            Preset::Paper => (5400, 400, 100),
            Preset::Quick => {
                // Table III's learning rate (1e-5) learns nothing in a few hundred updates
                sequence.train.epochs = 12;
                sequence.train.learning_rate = 3e-4;
                baselines.cql.updates = 1500;
                baselines.cql.checkpoint_every = 250;
                baselines.cql.target_update_interval = 250;
                baselines.sac.env_steps = 3000;
                baselines.sac.learning_starts = 500;
                baselines.sac.log_every = 50;
                (300, 100, 50)
            }
        };
        Self {
            preset,
            expert: MctsConfig::default(),
            dataset_episodes,
            dataset_seed: 0,
            dataset_dart_epsilon: 0.0,
            dataset_dart_noise: uwdt_dataset::DartNoise::Uniform,
            sequence,
            baselines,
            entropy_episodes,
            entropy_seed: 0,
            eval_episodes_per_density,
            eval_seed: 1000,
            scenario: ScenarioConfig::default(),
        }
    }
}

impl StudyConfig {
    /// Every stage's settings, checked before the first stage runs.
    fn validate(&self) -> Result<()> {
        self.expert.validate()?;
        self.sequence.model.validate()?;
        train_cmd::check_plays_simulator(self.sequence.model.grid, self.sequence.model.actions)?;
        self.sequence.train.validate()?;
        self.baselines.validate()?;
        crate::check_episodes(self.dataset_episodes).context("field `dataset_episodes`")?;
        crate::check_episodes(self.entropy_episodes).context("field `entropy_episodes`")?;
        crate::check_episodes(self.eval_episodes_per_density)
            .context("field `eval_episodes_per_density`")?;
        Ok(())
    }
}

/// FNV-1a over the JSON of a value: the stage's identity.
fn hash_of(v: &impl Serialize) -> String {
    let bytes = serde_json::to_vec(v).expect("serialisable");
    format!("{:016x}", uwdt_store::fnv1a64(&bytes))
}

#[derive(Serialize, Deserialize)]
struct StageMark {
    stage: String,
    hash: String,
    seconds: f64,
}

/// Timings of the stages, for the report.
struct Stages {
    root: PathBuf,
    done: Vec<(String, f64, bool)>,
}

impl Stages {
    /// Runs `stage` into `root/name` unless it is already done with the same `hash` and
    /// its outputs pass `verify`. `work(dir, resume)` gets `resume = true` when an
    /// unfinished attempt is there.
    fn run(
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
            let m: StageMark = serde_json::from_str(&std::fs::read_to_string(&mark)?)
                .with_context(|| format!("{} is not a stage record", mark.display()))?;
            if m.hash == hash {
                // a finished stage is trusted only if what it made still checks out
                verify(&dir).with_context(|| {
                    format!(
                        "stage {name} in {} is marked done but its outputs do not verify; delete that folder to make it again",
                        dir.display()
                    )
                })?;
                eprintln!("[{name}] up to date ({}), skipped", dir.display());
                self.done.push((name.into(), m.seconds, true));
                return Ok(dir);
            }
            bail!(
                "stage {name} in {} was made from another configuration (hash {} ≠ {hash}): delete that folder or choose another --out",
                dir.display(),
                m.hash
            );
        }
        // a folder left empty (killed before its command wrote anything but its lock) starts
        // afresh
        let started = dir.exists()
            && std::fs::read_dir(&dir)
                .with_context(|| format!("cannot read {}", dir.display()))?
                .any(|e| e.map_or(true, |e| e.file_name() != uwdt_store::LOCK_FILE));
        let resume = started && resumable;
        if dir.exists() && !resumable {
            std::fs::remove_dir_all(&dir)
                .with_context(|| format!("cannot clear the unfinished {}", dir.display()))?;
        }
        eprintln!("[{name}] {}", if resume { "resuming" } else { "running" });
        let t0 = std::time::Instant::now();
        work(&dir, resume).with_context(|| format!("stage {name}"))?;
        verify(&dir).with_context(|| format!("stage {name}: its outputs do not verify"))?;
        let seconds = t0.elapsed().as_secs_f64();
        std::fs::create_dir_all(&dir)?;
        files::write_atomic(
            &mark,
            serde_json::to_string_pretty(&StageMark {
                stage: name.into(),
                hash: hash.into(),
                seconds,
            })?
            .as_bytes(),
        )?;
        eprintln!("[{name}] done in {seconds:.0} s");
        self.done.push((name.into(), seconds, false));
        Ok(dir)
    }
}

/// The methods compared, in table order: (label, stage folder or policy name).
const METHODS: [(&str, &str); 6] = [
    ("MCTS expert", "mcts"),
    ("CQL", "cql"),
    ("SAC", "sac"),
    ("BC Transformer", "bc"),
    ("DT", "teacher"),
    ("UWDT", "uwdt"),
];

/// Evaluation groups: the paper's three densities and the mixed training distribution.
const GROUPS: [(&str, Option<Density>); 4] = [
    ("low", Some(Density::Low)),
    ("medium", Some(Density::Medium)),
    ("high", Some(Density::High)),
    ("mixed", None),
];

#[derive(Serialize, Deserialize)]
struct EvalFile {
    method: String,
    group: String,
    seed: u64,
    episodes: Vec<EpisodeRecord>,
}

pub fn run(a: PipelineArgs) -> Result<()> {
    let t_all = std::time::Instant::now();
    let mut cfg = match &a.config {
        Some(p) => files::read_toml(p, "study configuration")?,
        None => StudyConfig::of(a.preset),
    };
    if let Some(n) = a.episodes {
        if n == 0 {
            bail!("--episodes must be at least 1");
        }
        cfg.eval_episodes_per_density = n;
    }
    if a.print_config {
        out!("{}", toml::to_string(&cfg)?);
        return Ok(());
    }
    // every stage's settings are checked now, not when the stage comes (hours later)
    cfg.validate().with_context(|| match &a.config {
        Some(p) => format!("in {}", p.display()),
        None => "in the preset's configuration".into(),
    })?;
    let root = a.out.clone().unwrap_or_else(|| {
        PathBuf::from("runs").join(match cfg.preset {
            Preset::Quick => "quick",
            Preset::Paper => "paper",
        })
    });
    std::fs::create_dir_all(&root).with_context(|| format!("cannot create {}", root.display()))?;
    let pool = thread_pool(a.threads)?;
    let text = toml::to_string(&cfg)?;
    eprintln!(
        "uwdt pipeline --preset {:?} into {} | {} threads",
        cfg.preset,
        root.display(),
        pool.current_num_threads()
    );
    eprintln!("study configuration:\n{text}");
    files::write_atomic(&root.join("study.toml"), text.as_bytes())?;
    let net = Arc::new(RoadNetwork::roundabout());
    cfg.scenario.validate(&net)?;
    let mut st = Stages {
        root: root.clone(),
        done: Vec::new(),
    };
    pool.install(|| -> Result<()> {
        // dataset
        let spec = uwdt_dataset::DatasetSpec {
            seed: cfg.dataset_seed,
            episodes: cfg.dataset_episodes,
            shard_size: 100,
            scenario: cfg.scenario.clone(),
            expert: cfg.expert.clone(),
            dart_epsilon: cfg.dataset_dart_epsilon,
            dart_noise: cfg.dataset_dart_noise,
            behaviour: None,
        };
        spec.validate()?;
        let h_data = hash_of(&spec);
        let data = st.run(
            "data",
            &h_data,
            true,
            |dir, _| {
                let bar = bar(spec.n_shards(), "shards");
                uwdt_dataset::generate(dir, &spec, None, &net, &|| bar.inc(1))?;
                bar.finish_and_clear();
                Ok(())
            },
            |dir| {
                uwdt_dataset::Dataset::open(dir)?;
                Ok(())
            },
        )?;
        // the teacher = the DT baseline
        let h_teacher = hash_of(&("dt", &h_data, &cfg.sequence));
        let teacher = st.run(
            "teacher",
            &h_teacher,
            true,
            |dir, resume| {
                train_cmd::train_run(&Learner::Dt, cfg.sequence.clone(), &data, dir, resume)?;
                Ok(())
            },
            verify_run,
        )?;
        let h_entropy = hash_of(&(
            "entropy",
            &h_teacher,
            cfg.entropy_episodes,
            cfg.entropy_seed,
        ));
        st.run(
            "entropy",
            &h_entropy,
            false,
            |dir, _| {
                std::fs::create_dir_all(dir)?;
                train_cmd::entropy_in(
                    train_cmd::EntropyArgs {
                        teacher: teacher.clone(),
                        episodes: cfg.entropy_episodes,
                        seed: cfg.entropy_seed,
                        scenario: ScenarioOpts {
                            config: None,
                            density: None,
                        },
                        out: None,
                        threads: None,
                    },
                    cfg.scenario.clone(),
                )
            },
            |_| {
                let f = teacher.join("entropy.json");
                let text = std::fs::read_to_string(&f)
                    .with_context(|| format!("cannot read {}", f.display()))?;
                serde_json::from_str::<train_cmd::EntropyReport>(&text)
                    .with_context(|| format!("{} is not an entropy report", f.display()))?;
                Ok(())
            },
        )?;
        let h_uwdt = hash_of(&("uwdt", &h_entropy, &cfg.sequence));
        st.run(
            "uwdt",
            &h_uwdt,
            true,
            |dir, resume| {
                let l = Learner::Uwdt {
                    teacher: teacher.clone(),
                    r: None,
                    w_max: None,
                };
                train_cmd::train_run(&l, cfg.sequence.clone(), &data, dir, resume)?;
                Ok(())
            },
            verify_run,
        )?;
        let h_bc = hash_of(&("bc", &h_data, &cfg.sequence));
        st.run(
            "bc",
            &h_bc,
            true,
            |dir, resume| {
                train_cmd::train_run(&Learner::Bc, cfg.sequence.clone(), &data, dir, resume)?;
                Ok(())
            },
            verify_run,
        )?;
        let h_cql = hash_of(&("cql", &h_data, &cfg.baselines.net, &cfg.baselines.cql));
        st.run(
            "cql",
            &h_cql,
            true,
            |dir, resume| {
                train_cmd::train_cql(&cfg.baselines, &data, dir, resume)?;
                Ok(())
            },
            verify_run,
        )?;
        let h_sac = hash_of(&("sac", &cfg.scenario, &cfg.baselines.net, &cfg.baselines.sac));
        st.run(
            "sac",
            &h_sac,
            true,
            |dir, resume| {
                train_cmd::train_sac(&cfg.baselines, cfg.scenario.clone(), dir, resume)?;
                Ok(())
            },
            verify_run,
        )?;
        // evaluation: every method on the same seeds
        let upstream = [
            ("mcts", hash_of(&spec.expert)),
            ("cql", h_cql),
            ("sac", h_sac),
            ("bc", h_bc),
            ("teacher", h_teacher),
            ("uwdt", h_uwdt),
        ];
        for (label, src) in METHODS {
            let h = &upstream
                .iter()
                .find(|(s, _)| *s == src)
                .expect("every method has a training stage")
                .1;
            let h_eval = hash_of(&(
                "eval",
                h,
                cfg.eval_episodes_per_density,
                cfg.eval_seed,
                &cfg.scenario,
            ));
            let stage = format!("eval/{src}");
            st.run(
                &stage,
                &h_eval,
                false,
                |dir, _| {
                    std::fs::create_dir_all(dir)?;
                    let factory = method_policy(&root, src, &cfg.expert)?;
                    for (gi, (group, density)) in GROUPS.iter().enumerate() {
                        let opts = EvalOptions {
                            episodes: cfg.eval_episodes_per_density,
                            seed: cfg.eval_seed + gi as u64,
                            density: *density,
                            scenario: cfg.scenario.clone(),
                        };
                        let bar = bar(opts.episodes, &format!("episodes {label} {group}"));
                        let eps = evaluate(&opts, &net, factory.as_ref(), &|_| bar.inc(1))?;
                        bar.finish_and_clear();
                        let f = EvalFile {
                            method: label.to_string(),
                            group: group.to_string(),
                            seed: opts.seed,
                            episodes: eps,
                        };
                        files::write_atomic(
                            &dir.join(format!("{group}.json")),
                            serde_json::to_string(&f)?.as_bytes(),
                        )?;
                    }
                    Ok(())
                },
                |dir| {
                    for (group, _) in GROUPS {
                        let f = dir.join(format!("{group}.json"));
                        let text = std::fs::read_to_string(&f)
                            .with_context(|| format!("cannot read {}", f.display()))?;
                        serde_json::from_str::<EvalFile>(&text).with_context(|| {
                            format!("{} is not an evaluation file", f.display())
                        })?;
                    }
                    Ok(())
                },
            )?;
        }
        Ok(())
    })?;
    report(&root, &cfg, &st, &net, pool.current_num_threads())?;
    eprintln!(
        "pipeline finished in {:.0} s: {}",
        t_all.elapsed().as_secs_f64(),
        root.join("report.md").display()
    );
    Ok(())
}

/// A training stage's run folder verifies when its policy loads (configuration, and the
/// model with its checksum).
fn verify_run(dir: &Path) -> Result<()> {
    uwdt_train::open_run(dir)?.policy(&uwdt_train::PlayOptions::default())?;
    Ok(())
}

/// The policy of a method: the MCTS expert, or the run folder of its training stage.
fn method_policy(
    root: &Path,
    src: &str,
    expert: &MctsConfig,
) -> Result<Box<dyn uwdt_policy::PolicyFactory>> {
    if src == "mcts" {
        Ok(Box::new(uwdt_expert::MctsPolicy::new(expert.clone())?))
    } else {
        policies::run_policy(&root.join(src), &DtOpts::default())
    }
}

fn bar(n: usize, unit: &str) -> ProgressBar {
    crate::progress::bar(n as u64, unit)
}

fn read_eval(root: &Path, src: &str, group: &str) -> Result<EvalFile> {
    let f = root.join("eval").join(src).join(format!("{group}.json"));
    let text =
        std::fs::read_to_string(&f).with_context(|| format!("cannot read {}", f.display()))?;
    serde_json::from_str(&text)
        .with_context(|| format!("{} is not an evaluation file", f.display()))
}

fn pm(s: Option<uwdt_eval::Stat>, scale: f64, digits: usize) -> String {
    s.map_or("–".into(), |s| {
        format!(
            "{:.d$} ± {:.d$} [{:.d$}, {:.d$}]",
            s.mean * scale,
            s.std * scale,
            s.ci95[0] * scale,
            s.ci95[1] * scale,
            d = digits
        )
    })
}

fn rate(w: Option<uwdt_eval::Wilson>) -> String {
    w.map_or("–".into(), |w| {
        format!(
            "{:.1} [{:.1}, {:.1}]",
            w.mean * 100.0,
            w.ci95[0] * 100.0,
            w.ci95[1] * 100.0
        )
    })
}

fn table_one(out: &mut String, rows: &[(&str, GroupSummary)]) {
    out.push_str("| method | n | accumulated reward | average speed [m/s] | episode length [steps] | travel distance [m] | reach-exit rate [%] | collision rate [%] | time-to-exit [s] | halt duration [s] |\n|---|---|---|---|---|---|---|---|---|---|\n");
    for (m, g) in rows {
        let _ = writeln!(
            out,
            "| {m} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            g.episodes,
            pm(g.episode_return, 1.0, 2),
            pm(g.mean_speed, 1.0, 2),
            pm(g.episode_length_steps, 1.0, 2),
            pm(g.travel_distance_m, 1.0, 1),
            rate(g.exit_rate),
            rate(g.collision_rate),
            pm(g.time_to_exit_s, 1.0, 2),
            pm(g.halt_duration_s, 1.0, 2),
        );
    }
}

const PAPER_TABLE_ONE: &str = "| CQL | 12.82 ± 7.55 | 7.67 ± 3.27 | 14.60 ± 7.82 | 111.96 ± 76.64 | 14.00 ± 34.74 | 49.00 ± 50.05 | 21.44 ± 1.62 | 2.48 ± 5.11 |
| SAC | 20.66 ± 1.99 | 10.42 ± 6.61 | 21.71 ± 1.27 | 228.24 ± 145.33 | 60.00 ± 49.05 | 1.50 ± 7.06 | 17.80 ± 3.43 | 6.01 ± 7.76 |
| BC Transformer | 13.63 ± 7.82 | 7.89 ± 0.16 | 15.26 ± 8.06 | 120.47 ± 63.64 | 0.00 ± 0.00 | 41.25 ± 49.29 | 22.00 ± 0.00 | 0.00 ± 0.00 |
| DT | 20.88 ± 4.17 | 15.03 ± 1.73 | 21.02 ± 3.89 | 315.86 ± 68.81 | 94.00 ± 23.78 | 6.00 ± 23.78 | 15.77 ± 1.65 | 0.00 ± 0.00 |
| UWDT | 21.69 ± 2.01 | 15.31 ± 0.79 | 21.79 ± 1.90 | 333.55 ± 33.73 | 98.75 ± 11.12 | 1.25 ± 11.12 | 15.52 ± 0.98 | 0.00 ± 0.00 |
";

/// The machine and the versions a report was made with.
fn environment(threads: usize) -> Vec<(&'static str, String)> {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find_map(|l| l.strip_prefix("model name"))
                .map(|l| l.trim_start_matches([' ', '\t', ':']).to_string())
        })
        .unwrap_or_else(|| "unknown".into());
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    vec![
        ("uwdt", env!("CARGO_PKG_VERSION").to_string()),
        ("candle-core", env!("UWDT_CANDLE_VERSION").to_string()),
        ("compiler", env!("UWDT_RUSTC_VERSION").to_string()),
        (
            "machine",
            format!(
                "{cpu}, {cores} logical cores, {} {}",
                std::env::consts::OS,
                std::env::consts::ARCH
            ),
        ),
        (
            "worker threads",
            format!("{threads} (results do not depend on it)"),
        ),
    ]
}

/// Writes `report.md` and the figures from the stages' outputs.
fn report(
    root: &Path,
    cfg: &StudyConfig,
    st: &Stages,
    net: &Arc<RoadNetwork>,
    threads: usize,
) -> Result<()> {
    let fig = root.join("figures");
    std::fs::create_dir_all(&fig)?;
    let mut evals: Vec<Vec<EvalFile>> = Vec::new();
    for (_, src) in METHODS {
        evals.push(
            GROUPS
                .iter()
                .map(|(g, _)| read_eval(root, src, g))
                .collect::<Result<_>>()?,
        );
    }
    let mut md = String::new();
    let _ = writeln!(md, "# uwdt study report — preset `{:?}`\n", cfg.preset);
    if cfg.preset == Preset::Quick {
        md.push_str("**Quick preset**: a small dataset and short training so that every table and figure is produced in minutes on a laptop. These numbers show that the pipeline works; they are *not* the paper-scale results (`uwdt pipeline --preset paper`).\n\n");
    }
    let _ = writeln!(
        md,
        "{} evaluation episodes per density group, seeds {}+group, the same for every method.\n",
        cfg.eval_episodes_per_density, cfg.eval_seed
    );
    md.push_str("## Environment\n\n");
    for (k, v) in environment(threads) {
        let _ = writeln!(md, "- {k}: {v}");
    }
    md.push_str("\n## Stages\n\n| stage | wall time [s] | |\n|---|---|---|\n");
    for (name, s, skipped) in &st.done {
        let _ = writeln!(
            md,
            "| {name} | {s:.0} | {} |",
            if *skipped { "from an earlier run" } else { "" }
        );
    }
    let total: f64 = st.done.iter().map(|(_, s, _)| s).sum();
    let _ = writeln!(
        md,
        "| **all stages** | {total:.0} | {:.1} h |",
        total / 3600.0
    );
    md.push_str("\nThe entropy stage writes `teacher/entropy.json`. Rows that coincide mean the policies chose the same action on every decision of every seed (as sequence models do when they have learned only the expert's most frequent action, FASTER; see `docs/method.md`).\n");
    md.push_str("\nEvery figure is mean ± standard deviation over episodes, then the 95% confidence interval of the mean in brackets (Student t; Wilson for rates). Definitions: `docs/metrics.md`.\n\n");
    for (gi, (group, _)) in GROUPS.iter().enumerate() {
        let title = match *group {
            "mixed" => {
                "mixed (the training distribution, N_interact uniform in {0,…,4})".to_string()
            }
            "low" => "low density (N_interact ∈ {0,1,2})".into(),
            "medium" => "medium density (N_interact = 3)".into(),
            _ => "high density (N_interact = 4)".into(),
        };
        let _ = writeln!(md, "## Table I — {title}\n");
        let rows: Vec<(&str, GroupSummary)> = METHODS
            .iter()
            .zip(&evals)
            .map(|((m, _), e)| {
                (
                    *m,
                    GroupSummary::of(&e[gi].episodes.iter().collect::<Vec<_>>()),
                )
            })
            .collect();
        table_one(&mut md, &rows);
        md.push('\n');
    }
    md.push_str("### The paper's Table I (20 episodes per density, all densities pooled)\n\n| method | accumulated reward | average speed [m/s] | episode length | travel distance [m] | reach-exit rate [%] | collision rate [%] | time-to-exit | halt duration [s] |\n|---|---|---|---|---|---|---|---|---|\n");
    md.push_str(PAPER_TABLE_ONE);
    md.push_str("\nThe paper gives episode length and time-to-exit in decision steps and its travel distance is ≈ speed × steps; see `docs/metrics.md` for the conversions.\n\n");
    // Table II
    md.push_str("## Table II — action-distribution entropy over testing (nats, all groups pooled)\n\n| method | min | max | mean ± std | decisions |\n|---|---|---|---|---|\n");
    for ((m, _), e) in METHODS.iter().zip(&evals) {
        let all: Vec<&EpisodeRecord> = e.iter().flat_map(|f| f.episodes.iter()).collect();
        match GroupSummary::of(&all).action_entropy {
            Some(h) => {
                let _ = writeln!(
                    md,
                    "| {m} | {:.3} | {:.3} | {:.3} ± {:.3} | {} |",
                    h.min, h.max, h.mean, h.std, h.steps
                );
            }
            None => {
                let _ = writeln!(md, "| {m} | – | – | – (no action distribution) | – |");
            }
        }
    }
    md.push_str("\nPaper: DT 1.14 / 1.47 / 1.15 ± 0.02; UWDT 1.14 / 1.34 / 1.15 ± 0.01.\n\n");
    // collisions by kind
    md.push_str("## Collisions by kind (all groups pooled)\n\nShare of episodes [%] whose ego collision was into a wreck, into a moving vehicle (ego struck) or by a moving vehicle into the ego; and of episodes with a collision between two background vehicles (`docs/metrics.md`).\n\n| method | episodes | into wreck | ego struck | struck by other | background collision |\n|---|---|---|---|---|---|\n");
    for ((m, _), e) in METHODS.iter().zip(&evals) {
        let all: Vec<&EpisodeRecord> = e.iter().flat_map(|f| f.episodes.iter()).collect();
        let g = GroupSummary::of(&all);
        let pct = |w: Option<&uwdt_eval::Wilson>| {
            w.map_or("–".to_string(), |w| format!("{:.1}", 100.0 * w.mean))
        };
        let _ = writeln!(
            md,
            "| {m} | {} | {} | {} | {} | {} |",
            g.episodes,
            pct(g.collision_kinds.get("into_wreck")),
            pct(g.collision_kinds.get("ego_struck")),
            pct(g.collision_kinds.get("struck_by_other")),
            pct(g.background_collision_rate.as_ref())
        );
    }
    md.push('\n');
    // paired
    let idx = |name: &str| {
        METHODS
            .iter()
            .position(|(m, _)| *m == name)
            .expect("method")
    };
    let (iu, id) = (idx("UWDT"), idx("DT"));
    md.push_str("## Paired comparison — UWDT − DT on the same seeds\n\nMean per-episode difference with its paired 95% confidence interval (percentage points).\n\n| group | collision rate | reach-exit rate | return |\n|---|---|---|---|\n");
    for (gi, (group, _)) in GROUPS.iter().enumerate() {
        let (u, d) = (&evals[iu][gi].episodes, &evals[id][gi].episodes);
        let c = paired_difference(u, d, |e| f64::from(u8::from(e.crashed)))?;
        let x = paired_difference(u, d, |e| f64::from(u8::from(e.arrived)))?;
        let r = paired_difference(u, d, |e| e.episode_return())?;
        let pp = |s: uwdt_eval::Stat| {
            format!(
                "{:+.1} [{:+.1}, {:+.1}]",
                s.mean * 100.0,
                s.ci95[0] * 100.0,
                s.ci95[1] * 100.0
            )
        };
        let _ = writeln!(
            md,
            "| {group} | {} | {} | {:+.2} [{:+.2}, {:+.2}] |",
            pp(c),
            pp(x),
            r.mean,
            r.ci95[0],
            r.ci95[1]
        );
    }
    // Fig. 3
    let mut panels = Vec::new();
    for (what, label) in [("speed", "speed [m/s]"), ("reward", "reward")] {
        for (gi, (group, _)) in GROUPS.iter().enumerate() {
            let series = METHODS
                .iter()
                .zip(&evals)
                .map(|((m, _), e)| {
                    let eps: Vec<&EpisodeRecord> = e[gi].episodes.iter().collect();
                    let p = if what == "speed" {
                        step_profile(&eps, |s| s.speed)
                    } else {
                        step_profile(&eps, |s| s.reward)
                    };
                    Series {
                        name: m.to_string(),
                        x: p.step.iter().map(|s| *s as f64).collect(),
                        mean: p.mean,
                        lo: p.lo,
                        hi: p.hi,
                    }
                })
                .collect();
            panels.push(Panel {
                title: format!("{what}, {group}"),
                x_label: "decision step".into(),
                y_label: label.into(),
                series,
                y_range: None,
            });
        }
    }
    line_grid(
        &fig.join("fig3_profiles"),
        "Mean speed and reward per decision step (95% CI; an ended episode counts 0)",
        2,
        4,
        &panels,
    )?;
    md.push_str("\n## Fig. 3 — speed and reward profiles\n\n![Fig. 3](figures/fig3_profiles.png)\n\nOne panel per density group; a crashed episode counts as 0 speed and 0 reward after its crash.\n\n");
    // training curves
    let mut curves = Vec::new();
    for (label, src) in [
        ("DT", "teacher"),
        ("UWDT", "uwdt"),
        ("BC Transformer", "bc"),
    ] {
        let log = std::fs::read_to_string(root.join(src).join("log.jsonl"))?;
        let (mut x, mut tr, mut va) = (Vec::new(), Vec::new(), Vec::new());
        for line in log.lines() {
            if let LogLine::Epoch(e) = serde_json::from_str(line)? {
                x.push(e.epoch as f64 + 1.0);
                tr.push(e.train_loss);
                va.push(e.validation_loss.unwrap_or(f64::NAN));
            }
        }
        let s = |n: &str, y: Vec<f64>| Series {
            name: n.into(),
            x: x.clone(),
            mean: y.clone(),
            lo: y.clone(),
            hi: y,
        };
        curves.push(Panel {
            title: label.into(),
            x_label: "epoch".into(),
            y_label: "cross-entropy [nats]".into(),
            series: vec![s("training loss", tr), s("validation loss", va)],
            y_range: None,
        });
    }
    let read_log = |src: &str| std::fs::read_to_string(root.join(src).join("log.jsonl"));
    let cql: Vec<CqlLogLine> = read_log("cql")?
        .lines()
        .map(serde_json::from_str)
        .collect::<Result<_, _>>()?;
    let sac: Vec<SacLogLine> = read_log("sac")?
        .lines()
        .map(serde_json::from_str)
        .collect::<Result<_, _>>()?;
    let points = |xy: &mut dyn Iterator<Item = (usize, f64)>| -> (Vec<f64>, Vec<f64>) {
        xy.map(|(u, v)| (u as f64, v)).unzip()
    };
    for ((x, y), label, title, series) in [
        (
            points(&mut cql.iter().map(|l| (l.updates, l.loss))),
            "loss",
            "CQL (TD + α·conservative)",
            "training loss",
        ),
        (
            points(&mut sac.iter().map(|l| (l.updates, l.recent_return))),
            "return (last 100 episodes)",
            "SAC",
            "episode return",
        ),
        (
            points(&mut sac.iter().map(|l| (l.updates, l.alpha))),
            "α",
            "SAC temperature",
            "temperature α",
        ),
    ] {
        curves.push(Panel {
            title: title.into(),
            x_label: "updates".into(),
            y_label: label.into(),
            series: vec![Series {
                name: series.into(),
                x,
                mean: y.clone(),
                lo: y.clone(),
                hi: y,
            }],
            y_range: None,
        });
    }
    // a very short run may have logged nothing finite yet (SAC before its first finished
    // episode): such a curve is left out and named
    let empty: Vec<String> = curves
        .iter()
        .filter(|p| {
            !p.series
                .iter()
                .any(|s| s.mean.iter().any(|v| v.is_finite()))
        })
        .map(|p| p.title.clone())
        .collect();
    curves.retain(|p| !empty.contains(&p.title));
    line_grid(
        &fig.join("training_curves"),
        "Training curves",
        curves.len().div_ceil(3),
        3,
        &curves,
    )?;
    md.push_str("## Training curves\n\n![training curves](figures/training_curves.png)\n\n");
    if !empty.is_empty() {
        let _ = writeln!(
            md,
            "No finite value logged yet, so not drawn: {}.\n",
            empty.join(", ")
        );
    }
    // entropy histogram
    let ent: train_cmd::EntropyReport = serde_json::from_str(&std::fs::read_to_string(
        root.join("teacher").join("entropy.json"),
    )?)?;
    histogram(
        &fig.join("teacher_entropy"),
        &format!("Teacher entropy over {} greedy episodes", ent.episodes),
        "entropy [nats]",
        &ent.histogram_edges,
        &ent.histogram_counts
            .iter()
            .map(|c| *c as u64)
            .collect::<Vec<_>>(),
        &[("H_min".into(), ent.h_min), ("H_max".into(), ent.h_max)],
    )?;
    let _ = writeln!(md, "## Teacher entropy under deployment\n\n![teacher entropy](figures/teacher_entropy.png)\n\nH_min = {:.4}, H_max = {:.4} nats over {} decisions (the paper: 1.14 / 1.47 for its DT).\n", ent.h_min, ent.h_max, ent.steps);
    // GIFs: the fastest success, the slowest success (the closest call: most yielding)
    // when it is another episode, the first time-out and the first crash, each from the
    // mixed group
    md.push_str("## Episodes (mixed group)\n\nThe slowest success is the one that yielded most — the stand-in for the issue's \"near miss\" (episodes do not record gaps between vehicles). A time-out neither crashed nor reached the exit within the episode's duration.\n\n| method | fastest success | slowest success | time-out | crash |\n|---|---|---|---|---|\n");
    for ((m, src), e) in METHODS.iter().zip(&evals) {
        let mixed = &e[3].episodes;
        let by_speed =
            |a: &&EpisodeRecord, b: &&EpisodeRecord| a.mean_speed().total_cmp(&b.mean_speed());
        let fastest = mixed.iter().filter(|x| x.success()).max_by(by_speed);
        let slowest = mixed
            .iter()
            .filter(|x| x.success())
            .min_by(by_speed)
            .filter(|s| fastest.is_some_and(|f| f.seed != s.seed));
        let timeout = mixed.iter().find(|x| !x.success() && !x.crashed);
        let crash = mixed.iter().find(|x| x.crashed);
        let factory = method_policy(root, src, &cfg.expert)?;
        let mut cells = Vec::new();
        for (kind, ep) in [
            ("success", fastest),
            ("slow_success", slowest),
            ("timeout", timeout),
            ("crash", crash),
        ] {
            let Some(ep) = ep else {
                cells.push("–".to_string());
                continue;
            };
            let mut policy = factory.build();
            let gif = uwdt_render::render_episode(
                &cfg.scenario,
                net,
                policy.as_mut(),
                ep.seed,
                None,
                &uwdt_render::RenderOptions {
                    scale: 3.0,
                    every_frame: false,
                    title: format!("{m} seed {}", ep.seed),
                },
            )?;
            let name = format!("{src}_{kind}.gif");
            files::write_atomic(&fig.join(&name), &gif.bytes)?;
            cells.push(format!("![{m} {kind}](figures/{name})"));
        }
        let _ = writeln!(md, "| {m} | {} |", cells.join(" | "));
    }
    md.push_str("\n## Configuration\n\n```toml\n");
    md.push_str(&toml::to_string(cfg)?);
    md.push_str("```\n");
    files::write_atomic(&root.join("report.md"), md.as_bytes())?;
    let summary: Vec<EvalSummary> = METHODS
        .iter()
        .zip(&evals)
        .map(|((m, _), e)| EvalSummary::of(m, cfg.eval_seed, None, &e[3].episodes))
        .collect();
    files::write_atomic(
        &root.join("summary.json"),
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    Ok(())
}
