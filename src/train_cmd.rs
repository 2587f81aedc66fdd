//! `uwdt train {dt, uwdt, defaults}` and `uwdt entropy`.

use crate::{files, load_scenario, thread_pool, ScenarioOpts};
use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use uwdt_dataset::Dataset;
use uwdt_eval::{evaluate, EvalOptions, EvalSummary};
use uwdt_sim::RoadNetwork;
pub use uwdt_train::settings::{check_plays_simulator, BaselineFile, TrainFile};
use uwdt_train::trainer::{DataInfo, EpochLog, StepLog, TeacherInfo};
use uwdt_train::{
    EntropyRange, EntropyWeights, Objective, RunConfig, Sequences, StudentConfig, Teacher,
    TrainObserver,
};

#[derive(Subcommand)]
pub enum TrainCommand {
    /// Train the Decision Transformer teacher (= the DT baseline): masked cross-entropy.
    Dt(TrainArgs),
    /// Train the UWDT student: cross-entropy weighted by the frozen teacher's entropy.
    Uwdt(UwdtArgs),
    /// Train the BC-Transformer baseline: the same causal transformer over (s, a) tokens, no returns.
    Bc(TrainArgs),
    /// Train discrete CQL offline on the expert dataset (Q-network: the paper's encoder + MLP).
    Cql(CqlArgs),
    /// Train discrete SAC online in the simulator, many environments in parallel.
    Sac(SacArgs),
    /// Print the default configuration (TOML) of one kind of training, to edit and pass
    /// with its --config: `sequence` (dt, uwdt, bc) or `baselines` (cql, sac).
    Defaults {
        #[arg(default_value = "sequence", value_parser = ["sequence", "dt", "uwdt", "bc", "baselines", "cql", "sac"])]
        which: String,
    },
}

#[derive(Args)]
pub struct TrainArgs {
    /// Dataset folder (made by `uwdt generate`).
    #[arg(long)]
    data: PathBuf,
    /// Further dataset folders whose episodes join --data's (DAgger-style aggregation:
    /// rounds of `generate --dart-noise policy --behaviour RUN`). Repeatable.
    #[arg(long = "also-data")]
    also_data: Vec<PathBuf>,
    #[command(flatten)]
    run: RunFolderOpts,
    /// Model and training configuration (TOML; see `uwdt train defaults`). Defaults: the paper's.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override train.epochs.
    #[arg(long)]
    epochs: Option<usize>,
    /// Override train.seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Override train.batch_size.
    #[arg(long)]
    batch_size: Option<usize>,
    /// Override train.learning_rate.
    #[arg(long)]
    learning_rate: Option<f64>,
}

/// The options every trainer shares: where its run folder is, whether to continue it, and
/// how many threads.
#[derive(Args)]
pub struct RunFolderOpts {
    /// Run folder: config, log, checkpoint, model.
    #[arg(long)]
    out: PathBuf,
    /// Continue an interrupted run in --out (same arguments); only unfinished work is redone.
    #[arg(long)]
    resume: bool,
    /// Worker threads (default: all cores). The bytes do not depend on it.
    #[arg(long)]
    threads: Option<usize>,
}

#[derive(Args)]
pub struct UwdtArgs {
    #[command(flatten)]
    common: TrainArgs,
    /// The teacher's run folder (trained by `uwdt train dt`, with `uwdt entropy` run on it).
    #[arg(long)]
    teacher: PathBuf,
    /// Override student.r (ratio of the largest to the smallest weight).
    #[arg(long)]
    r: Option<f64>,
    /// Override student.w_max (weight ceiling).
    #[arg(long)]
    w_max: Option<f64>,
}

fn read_train_file(p: &Option<PathBuf>) -> Result<TrainFile> {
    match p {
        None => Ok(TrainFile::default()),
        Some(p) => {
            let f: TrainFile = files::read_toml(p, "training configuration")?;
            // settings are checked against the file they came from, before any work
            f.validate()
                .with_context(|| format!("in {}", p.display()))?;
            Ok(f)
        }
    }
}

pub fn run(cmd: TrainCommand) -> Result<()> {
    match cmd {
        TrainCommand::Defaults { which } => {
            // each output is a whole file that the matching --config accepts
            if matches!(which.as_str(), "baselines" | "cql" | "sac") {
                outln!("# uwdt train cql|sac --config FILE");
                out!("{}", toml::to_string(&BaselineFile::default())?);
            } else {
                outln!("# uwdt train dt|uwdt|bc --config FILE");
                out!("{}", toml::to_string(&TrainFile::default())?);
            }
            Ok(())
        }
        TrainCommand::Cql(a) => {
            let mut file = read_baseline_file(&a.config)?;
            if let Some(u) = a.updates {
                file.cql.updates = u;
            }
            if let Some(s) = a.seed {
                file.cql.seed = s;
            }
            let pool = thread_pool(a.run.threads)?;
            pool.install(|| train_cql(&file, &a.data, &a.run.out, a.run.resume))?;
            Ok(())
        }
        TrainCommand::Sac(a) => {
            let mut file = read_baseline_file(&a.config)?;
            if let Some(u) = a.env_steps {
                file.sac.env_steps = u;
            }
            if let Some(s) = a.seed {
                file.sac.seed = s;
            }
            if let Some(e) = a.envs {
                file.sac.envs = e;
            }
            let net = Arc::new(RoadNetwork::roundabout());
            let opts = ScenarioOpts {
                config: a.scenario.clone(),
                density: None,
            };
            let scenario = load_scenario(&opts, &net)?;
            let pool = thread_pool(a.run.threads)?;
            pool.install(|| train_sac(&file, scenario, &a.run.out, a.run.resume))?;
            Ok(())
        }
        TrainCommand::Dt(a) => train(&a, Learner::Dt),
        TrainCommand::Bc(a) => train(&a, Learner::Bc),
        TrainCommand::Uwdt(a) => train(
            &a.common,
            Learner::Uwdt {
                teacher: a.teacher.clone(),
                r: a.r,
                w_max: a.w_max,
            },
        ),
    }
}

fn read_baseline_file(p: &Option<PathBuf>) -> Result<BaselineFile> {
    match p {
        None => Ok(BaselineFile::default()),
        Some(p) => {
            let f: BaselineFile = files::read_toml(p, "baseline configuration")?;
            f.validate()
                .with_context(|| format!("in {}", p.display()))?;
            Ok(f)
        }
    }
}

#[derive(Args)]
pub struct CqlArgs {
    /// Dataset folder (made by `uwdt generate`).
    #[arg(long)]
    data: PathBuf,
    #[command(flatten)]
    run: RunFolderOpts,
    /// Network and CQL configuration (TOML with [net] and [cql]; see `uwdt train defaults baselines`).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override cql.updates.
    #[arg(long)]
    updates: Option<usize>,
    /// Override cql.seed.
    #[arg(long)]
    seed: Option<u64>,
}

#[derive(Args)]
pub struct SacArgs {
    #[command(flatten)]
    run: RunFolderOpts,
    /// Network and SAC configuration (TOML with [net] and [sac]; see `uwdt train defaults baselines`).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override sac.env_steps (environment transitions).
    #[arg(long)]
    env_steps: Option<usize>,
    /// Override sac.envs (environments stepped in parallel).
    #[arg(long)]
    envs: Option<usize>,
    /// Override sac.seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Scenario configuration the agent trains in (TOML; see `uwdt config`). Default: the paper's.
    #[arg(long)]
    scenario: Option<PathBuf>,
}

fn progress_bar(unit: &str) -> Bar {
    let bar = crate::progress::bar(0, unit);
    Bar {
        bar,
        t0: std::time::Instant::now(),
        start_step: 0,
        message: None,
    }
}

/// Trains CQL from a dataset into `out` (library entry of `uwdt train cql`).
pub fn train_cql(
    file: &BaselineFile,
    data: &Path,
    out: &Path,
    resume: bool,
) -> Result<uwdt_train::cql::CqlSummary> {
    let dataset = Arc::new(
        Dataset::open(data).with_context(|| format!("cannot open dataset {}", data.display()))?,
    );
    let transitions = uwdt_train::transitions::DatasetTransitions::new(dataset.clone());
    let config = uwdt_train::cql::CqlRunConfig {
        uwdt_version: env!("CARGO_PKG_VERSION").into(),
        algorithm: "cql".into(),
        net: file.net.clone(),
        cql: file.cql.clone(),
        data: data.to_path_buf(),
        data_checksum: dataset.meta.checksum.clone(),
        transitions: transitions.len(),
    };
    eprintln!(
        "uwdt train cql: {} transitions from {} | {} updates of {} | {} threads",
        transitions.len(),
        data.display(),
        file.cql.updates,
        file.cql.batch_size,
        rayon::current_num_threads()
    );
    eprintln!("configuration:\n{}", toml::to_string(&config)?);
    let mut obs = progress_bar("updates");
    let s = uwdt_train::cql::train_cql(&transitions, config, out, resume, &mut obs)?;
    obs.bar.finish_and_clear();
    eprintln!(
        "done: {} updates in {:.0} s; final loss {:.4} (TD {:.4}, conservative {:.4}, mean Q {:.3}); wrote {}",
        s.updates,
        s.seconds,
        s.final_losses.loss,
        s.final_losses.td,
        s.final_losses.conservative,
        s.final_losses.mean_q,
        out.join("model.safetensors").display()
    );
    Ok(s)
}

/// Trains SAC online into `out` (library entry of `uwdt train sac`).
pub fn train_sac(
    file: &BaselineFile,
    scenario: uwdt_sim::scenario::ScenarioConfig,
    out: &Path,
    resume: bool,
) -> Result<uwdt_train::sac::SacSummary> {
    let config = uwdt_train::sac::SacRunConfig {
        uwdt_version: env!("CARGO_PKG_VERSION").into(),
        algorithm: "sac".into(),
        net: file.net.clone(),
        sac: file.sac.clone(),
        scenario,
    };
    eprintln!(
        "uwdt train sac: {} transitions from {} parallel environments | {} threads",
        file.sac.env_steps,
        file.sac.envs,
        rayon::current_num_threads()
    );
    eprintln!(
        "configuration:\n[net]\n{}\n[sac]\n{}",
        toml::to_string(&file.net)?,
        toml::to_string(&file.sac)?
    );
    let mut obs = progress_bar("transitions");
    let s = uwdt_train::sac::train_sac(config, out, resume, &mut obs)?;
    obs.bar.finish_and_clear();
    eprintln!(
        "done: {} transitions, {} episodes, {} updates in {:.0} s; last 100 episodes: return {:.2}, collisions {:.0}%; wrote {}",
        s.env_steps,
        s.episodes,
        s.updates,
        s.seconds,
        s.recent_return,
        s.recent_collision_rate * 100.0,
        out.join("model.safetensors").display()
    );
    Ok(s)
}

/// Which sequence learner to train.
pub enum Learner {
    Dt,
    Bc,
    Uwdt {
        teacher: PathBuf,
        r: Option<f64>,
        w_max: Option<f64>,
    },
}

impl Learner {
    fn name(&self) -> &'static str {
        match self {
            Learner::Dt => "dt",
            Learner::Bc => "bc",
            Learner::Uwdt { .. } => "uwdt",
        }
    }
}

struct Bar {
    bar: ProgressBar,
    t0: std::time::Instant,
    start_step: usize,
    /// A status line that replaces the loss message (SAC).
    message: Option<String>,
}

impl TrainObserver for Bar {
    fn start(&mut self, done: usize, total: usize) {
        self.bar.set_length(total as u64);
        self.bar.set_position(done as u64);
        self.start_step = done;
        self.t0 = std::time::Instant::now();
    }
    fn step(&mut self, l: &StepLog) {
        self.bar.set_position(l.step as u64 + 1);
        if let Some(m) = &self.message {
            self.bar.set_message(m.clone());
            return;
        }
        let rate =
            (l.step + 1 - self.start_step) as f64 / self.t0.elapsed().as_secs_f64().max(1e-9);
        self.bar.set_message(format!(
            "epoch {} loss {:.4} lr {:.2e} {:.2} steps/s",
            l.epoch + 1,
            l.loss,
            l.lr,
            rate
        ));
    }
    fn message(&mut self, m: &str) {
        self.message = Some(m.to_string());
    }
    fn epoch(&mut self, e: &EpochLog) {
        let recall: Vec<String> = e
            .validation_recall
            .iter()
            .enumerate()
            .filter_map(|(a, r)| {
                let name = uwdt_sim::MetaAction::from_id(a)?.name();
                r.map(|r| format!("{name} {r:.2}"))
            })
            .collect();
        let line = format!(
            "epoch {:>3}: train loss {:.4}  validation loss {}  accuracy {}{}  ({:.0} s, {:.2} steps/s)",
            e.epoch + 1,
            e.train_loss,
            e.validation_loss.map_or("-".into(), |v| format!("{v:.4}")),
            e.validation_accuracy.map_or("-".into(), |v| format!("{v:.3}")),
            if recall.is_empty() {
                String::new()
            } else {
                format!(" (recall: {})", recall.join(", "))
            },
            e.seconds,
            e.steps_per_s
        );
        // a hidden bar (no terminal) prints nothing, not even its println
        if self.bar.is_hidden() {
            eprintln!("{line}");
        } else {
            self.bar.println(line);
        }
    }
}

fn train(a: &TrainArgs, learner: Learner) -> Result<()> {
    let mut file = read_train_file(&a.config)?;
    if let Some(v) = a.epochs {
        file.train.epochs = v;
    }
    if let Some(v) = a.seed {
        file.train.seed = v;
    }
    if let Some(v) = a.batch_size {
        file.train.batch_size = v;
    }
    if let Some(v) = a.learning_rate {
        file.train.learning_rate = v;
    }
    if let Learner::Uwdt { r, w_max, .. } = &learner {
        if let Some(r) = r {
            file.student.r = *r;
        }
        if let Some(w) = w_max {
            file.student.w_max = *w;
        }
    }
    let pool = thread_pool(a.run.threads)?;
    pool.install(|| {
        train_run_on(
            &learner,
            file,
            &a.data,
            &a.also_data,
            &a.run.out,
            a.run.resume,
        )
    })?;
    Ok(())
}

/// Trains one sequence learner from a dataset into the run folder `out` (the library entry
/// of `uwdt train`, used by `uwdt pipeline` too).
pub fn train_run(
    learner: &Learner,
    file: TrainFile,
    data: &Path,
    out: &Path,
    resume: bool,
) -> Result<uwdt_train::Summary> {
    train_run_on(learner, file, data, &[], out, resume)
}

/// [`train_run`] on `data`'s episodes followed by those of every folder in `also`.
pub fn train_run_on(
    learner: &Learner,
    mut file: TrainFile,
    data: &Path,
    also: &[PathBuf],
    out: &Path,
    resume: bool,
) -> Result<uwdt_train::Summary> {
    if matches!(learner, Learner::Bc) {
        file.model.return_token = false;
    }
    file.model.validate()?;
    file.train.validate()?;
    check_plays_simulator(file.model.grid, file.model.actions)?;
    let mut dataset =
        Dataset::open(data).with_context(|| format!("cannot open dataset {}", data.display()))?;
    let mut extra = Vec::new();
    for d in also {
        let more =
            Dataset::open(d).with_context(|| format!("cannot open dataset {}", d.display()))?;
        extra.push(uwdt_train::trainer::ExtraData {
            dir: d.clone(),
            checksum: more.meta.checksum.clone(),
            episodes: more.episodes.len(),
        });
        dataset.episodes.extend(more.episodes);
    }
    let dataset = Arc::new(dataset);
    let seqs = Sequences::new(
        dataset.clone(),
        file.train.gamma,
        file.train.validation_fraction,
        file.train.seed,
        &file.model,
    )?;
    let (objective, teacher) = match learner {
        Learner::Dt => (Objective::Dt, None),
        Learner::Bc => (Objective::Bc, None),
        Learner::Uwdt { teacher, .. } => {
            let (t, info) = load_teacher(teacher, &file.student)?;
            if t.model.config.grid != file.model.grid
                || t.model.config.context != file.model.context
            {
                bail!(
                    "the teacher in {} has grid {:?} and context {}, the student {:?} and {}",
                    teacher.display(),
                    t.model.config.grid,
                    t.model.config.context,
                    file.model.grid,
                    file.model.context
                );
            }
            (
                Objective::Uwdt {
                    student: file.student.clone(),
                    teacher: info,
                },
                Some(t),
            )
        }
    };
    let config = RunConfig {
        uwdt_version: env!("CARGO_PKG_VERSION").into(),
        objective,
        model: file.model.clone(),
        train: file.train.clone(),
        data: DataInfo {
            dir: data.to_path_buf(),
            checksum: dataset.meta.checksum.clone(),
            episodes: dataset.episodes.len(),
            train_episodes: seqs.train.len(),
            validation_episodes: seqs.validation.len(),
            also: extra,
        },
        target_return: seqs.max_initial_rtg(),
    };
    eprintln!(
        "uwdt train {}: {} training / {} validation episodes from {} | {} updates per epoch | {} threads",
        learner.name(),
        seqs.train.len(),
        seqs.validation.len(),
        data.display(),
        seqs.train.len().div_ceil(file.train.batch_size),
        rayon::current_num_threads()
    );
    eprintln!("configuration:\n{}", toml::to_string(&file)?);
    let mut obs = progress_bar("updates");
    let summary = uwdt_train::train(&seqs, config, teacher.as_ref(), out, resume, &mut obs)?;
    obs.bar.finish_and_clear();
    eprintln!(
        "done: {} epochs, {} updates in {:.0} s; final validation loss {}; wrote {}",
        summary.epochs,
        summary.steps,
        summary.seconds,
        summary
            .final_validation_loss
            .map_or("-".into(), |v| format!("{v:.4}")),
        out.join("model.safetensors").display()
    );
    Ok(summary)
}

fn load_teacher(run: &Path, student: &StudentConfig) -> Result<(Teacher, TeacherInfo)> {
    let model = uwdt_train::open_run(run)
        .and_then(|r| r.sequence_model().map(|(_, m)| m))
        .with_context(|| format!("cannot load the teacher {}", run.display()))?;
    let ef = run.join("entropy.json");
    let text = std::fs::read_to_string(&ef).with_context(|| {
        format!(
            "cannot read {}: run `uwdt entropy --teacher {}` first",
            ef.display(),
            run.display()
        )
    })?;
    let report: EntropyReport = serde_json::from_str(&text)
        .with_context(|| format!("{} is not an entropy report", ef.display()))?;
    let range = EntropyRange {
        h_min: report.h_min,
        h_max: report.h_max,
    };
    let weights = EntropyWeights::new(&range, student.r, student.w_max, student.h_floor)
        .with_context(|| format!("teacher entropy range from {}", ef.display()))?;
    eprintln!(
        "teacher {}: H_min {:.4}, H_max {:.4} → β = {:.4}",
        run.display(),
        range.h_min,
        range.h_max,
        weights.beta
    );
    Ok((
        Teacher {
            model,
            weights: weights.clone(),
        },
        TeacherInfo {
            run: run.to_path_buf(),
            range,
            weights,
        },
    ))
}

#[derive(Args)]
pub struct EntropyArgs {
    /// The teacher's run folder.
    #[arg(long)]
    pub(crate) teacher: PathBuf,
    /// Episodes of greedy deployment (the paper: 400).
    #[arg(long, default_value_t = 400)]
    pub(crate) episodes: usize,
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    #[command(flatten)]
    pub(crate) scenario: ScenarioOpts,
    /// Report file (default: <teacher>/entropy.json, which `uwdt train uwdt` reads).
    #[arg(long)]
    pub(crate) out: Option<PathBuf>,
    #[arg(long)]
    pub(crate) threads: Option<usize>,
}

/// The teacher's entropy under deployment (eq. 8): range, distribution, episode metrics.
#[derive(Serialize, Deserialize)]
pub struct EntropyReport {
    pub teacher: PathBuf,
    pub episodes: usize,
    pub seed: u64,
    pub steps: usize,
    pub h_min: f64,
    pub h_max: f64,
    pub mean: f64,
    pub std: f64,
    /// 1, 5, 25, 50, 75, 95, 99 % quantiles.
    pub quantiles: Vec<(f64, f64)>,
    /// Histogram over [0, ln 5] in 50 bins.
    pub histogram_edges: Vec<f64>,
    pub histogram_counts: Vec<usize>,
    pub summary: serde_json::Value,
}

pub fn entropy(a: EntropyArgs) -> Result<()> {
    let net = RoadNetwork::roundabout();
    let scenario = load_scenario(&a.scenario, &net)?;
    entropy_in(a, scenario)
}

/// `uwdt entropy` in a given scenario configuration (the pipeline's); `a.scenario.config`
/// is not read.
pub fn entropy_in(a: EntropyArgs, scenario: uwdt_sim::scenario::ScenarioConfig) -> Result<()> {
    let net = Arc::new(RoadNetwork::roundabout());
    let factory = uwdt_train::open_run(&a.teacher)?.policy(&uwdt_train::PlayOptions::default())?;
    crate::check_episodes(a.episodes)?;
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| a.teacher.join("entropy.json"));
    files::check_writable(&out)?;
    eprintln!(
        "uwdt entropy: teacher {} | {} greedy episodes | seed {}",
        a.teacher.display(),
        a.episodes,
        a.seed
    );
    let opts = EvalOptions {
        episodes: a.episodes,
        seed: a.seed,
        density: a.scenario.density,
        scenario,
    };
    let bar = crate::progress::bar(a.episodes as u64, "episodes");
    let pool = thread_pool(a.threads)?;
    let records = pool.install(|| evaluate(&opts, &net, factory.as_ref(), &|_| bar.inc(1)))?;
    bar.finish_and_clear();
    let mut h: Vec<f64> = records
        .iter()
        .flat_map(|r| r.steps.iter().filter_map(|s| s.entropy))
        .collect();
    if h.is_empty() {
        bail!("the teacher made no decision");
    }
    h.sort_by(f64::total_cmp);
    let uwdt_eval::Stat { mean, std, .. } = uwdt_eval::Stat::of(&h).expect("not empty");
    let q = |p: f64| uwdt_eval::stats::quantile_sorted(&h, p);
    let top = 5f64.ln();
    let bins = 50;
    let mut counts = vec![0usize; bins];
    for x in &h {
        counts[((x / top * bins as f64) as usize).min(bins - 1)] += 1;
    }
    let summary = EvalSummary::of(&factory.name(), a.seed, a.scenario.density, &records);
    crate::print_summary(&summary);
    let report = EntropyReport {
        teacher: a.teacher.clone(),
        episodes: a.episodes,
        seed: a.seed,
        steps: h.len(),
        h_min: h[0],
        h_max: h[h.len() - 1],
        mean,
        std,
        quantiles: [0.01, 0.05, 0.25, 0.5, 0.75, 0.95, 0.99]
            .iter()
            .map(|p| (*p, q(*p)))
            .collect(),
        histogram_edges: (0..=bins).map(|i| top * i as f64 / bins as f64).collect(),
        histogram_counts: counts,
        summary: serde_json::to_value(&summary)?,
    };
    outln!(
        "teacher entropy over {} decisions: H_min {:.5}  H_max {:.5}  mean {:.4} ± {:.4} (nats)",
        report.steps,
        report.h_min,
        report.h_max,
        mean,
        std
    );
    files::write_atomic(&out, serde_json::to_string_pretty(&report)?.as_bytes())?;
    eprintln!("wrote {}", out.display());
    Ok(())
}
