//! `uwdt train {dt, uwdt, bc, cql, sac, defaults}` and `uwdt entropy`: the arguments, then
//! `uwdt_study::learners` and `uwdt_study::entropy`.

use crate::files;
use crate::options::{load_scenario, thread_pool, ScenarioOpts};
use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use std::path::PathBuf;
use std::sync::Arc;
use uwdt_sim::RoadNetwork;
use uwdt_study::entropy::EntropyOptions;
use uwdt_study::learners::{self, train_sequence, Learner};
use uwdt_train::settings::{BaselineFile, TrainFile};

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
            files::Inputs::new()
                .dataset("--data", &a.data)
                .file("--config", a.config.as_deref())
                .check_folder("--out", &a.run.out, &files::run_files(&a.run.out))?;
            let pool = thread_pool(a.run.threads)?;
            pool.install(|| learners::train_cql(&file, &a.data, &a.run.out, a.run.resume))?;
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
            let choice = crate::options::ScenarioChoice {
                scenario: a.scenario,
                config: a.scenario_config.clone(),
            };
            let scenario = load_scenario(&choice, &net)?;
            files::Inputs::new()
                .file("--config", a.config.as_deref())
                .file("--scenario-config", a.scenario_config.as_deref())
                .check_folder("--out", &a.run.out, &files::run_files(&a.run.out))?;
            let pool = thread_pool(a.run.threads)?;
            pool.install(|| learners::train_sac(&file, scenario, &a.run.out, a.run.resume))?;
            Ok(())
        }
        TrainCommand::Dt(a) => train(&a, Learner::Dt, None, None),
        TrainCommand::Bc(a) => train(&a, Learner::Bc, None, None),
        TrainCommand::Uwdt(a) => {
            let learner = Learner::Uwdt {
                teacher: a.teacher.clone(),
            };
            train(&a.common, learner, a.r, a.w_max)
        }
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
    /// The named scenario the agent trains in: `calibrated` (the default) or `tight`.
    #[arg(long, value_parser = crate::options::parse_scenario_name, conflicts_with = "scenario_config")]
    scenario: Option<uwdt_sim::ScenarioName>,
    /// A scenario configuration file to train in instead (TOML; see `uwdt config`).
    #[arg(long)]
    scenario_config: Option<PathBuf>,
}

fn train(a: &TrainArgs, learner: Learner, r: Option<f64>, w_max: Option<f64>) -> Result<()> {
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
    if let Some(r) = r {
        file.student.r = r;
    }
    if let Some(w) = w_max {
        file.student.w_max = w;
    }
    if r.is_some() || w_max.is_some() {
        file.student.validate().context("the flags --r / --w-max")?;
    }
    let mut datasets: Vec<(&str, &std::path::Path)> = vec![("--data", &a.data)];
    datasets.extend(a.also_data.iter().map(|d| ("--also-data", d.as_path())));
    files::check_distinct(&datasets)?;
    let mut inputs = files::Inputs::new()
        .dataset("--data", &a.data)
        .file("--config", a.config.as_deref());
    for d in &a.also_data {
        inputs = inputs.dataset("--also-data", d);
    }
    if let Learner::Uwdt { teacher } = &learner {
        inputs = inputs.run("--teacher", teacher);
    }
    inputs.check_folder("--out", &a.run.out, &files::run_files(&a.run.out))?;
    let pool = thread_pool(a.run.threads)?;
    pool.install(|| {
        train_sequence(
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

#[derive(Args)]
pub struct EntropyArgs {
    /// The teacher's run folder.
    #[arg(long)]
    teacher: PathBuf,
    /// Episodes of greedy deployment (the paper: 400).
    #[arg(long, default_value_t = 400)]
    episodes: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    scenario: ScenarioOpts,
    /// Report file (default: <teacher>/entropy.json, which `uwdt train uwdt` reads).
    #[arg(long)]
    out: Option<PathBuf>,
    #[arg(long)]
    threads: Option<usize>,
}

pub fn entropy(a: EntropyArgs) -> Result<()> {
    let net = RoadNetwork::roundabout();
    let scenario = load_scenario(&a.scenario.choice, &net)?;
    crate::options::check_episodes(a.episodes)?;
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| a.teacher.join("entropy.json"));
    files::check_writable(&out)?;
    // the teacher's own files but the report it is meant to write
    files::Inputs::new()
        .run("--teacher", &a.teacher)
        .except(&a.teacher.join("entropy.json"))
        .file("--config", a.scenario.choice.config.as_deref())
        .check(&[("--out", &out)])?;
    let opts = EntropyOptions {
        episodes: a.episodes,
        seed: a.seed,
        density: a.scenario.density,
        scenario,
    };
    let pool = thread_pool(a.threads)?;
    let (report, summary) = pool.install(|| uwdt_study::entropy::measure(&a.teacher, &opts))?;
    crate::eval_cmd::print_summary(&summary);
    outln!("{}", report.line());
    report.write(&out)?;
    eprintln!("wrote {}", out.display());
    Ok(())
}
