//! `uwdt pipeline`: the whole study from one command (`uwdt_study::run`); `uwdt seeds`:
//! the multi-seed UWDT-against-DT study with the weighting's ablation (`uwdt_study::seeds`).

use crate::files;
use crate::options::{print_outcome, thread_pool, StageSelection};
use anyhow::{bail, Context, Result};
use clap::Args;
use std::path::PathBuf;
use uwdt_sim::ScenarioName;
use uwdt_study::{Preset, SeedsConfig, StudyConfig};

#[derive(Args)]
pub struct PipelineArgs {
    /// Scale of the study: `quick` (1,000 expert episodes and short training: every table
    /// and figure in about 16 minutes on 2 cores, not the paper's scale) or `paper` (5,400 expert
    /// episodes, 4,320 of them with recovery states, 30 epochs, 100 episodes per density:
    /// about three hours on 2 cores).
    #[arg(long, default_value = "quick", value_parser = Preset::NAMES)]
    preset: String,
    /// The scenario the preset's study plays: `calibrated` (the paper's regime, the
    /// default) or `tight` (docs/scenario.md).
    #[arg(long, default_value = "calibrated", value_parser = crate::options::parse_scenario_name)]
    scenario: ScenarioName,
    /// The whole study configuration instead of a preset (TOML: edit the `study.toml` a
    /// finished run writes beside its report, or `--print-config`; every field is required
    /// but in `[scenario]`, which may name its scenario and give only what it changes).
    #[arg(long, conflicts_with_all = ["preset", "scenario"])]
    config: Option<PathBuf>,
    /// Output folder (default: runs/<preset>, runs/<preset>-tight for `--scenario tight`).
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
    #[command(flatten)]
    selection: StageSelection,
}

pub fn run(a: PipelineArgs) -> Result<()> {
    let mut cfg = match &a.config {
        Some(p) => files::read_toml(p, "study configuration")?,
        None => StudyConfig::of(
            Preset::parse(&a.preset).expect("clap checked the name"),
            a.scenario,
        ),
    };
    if let Some(n) = a.episodes {
        if n == 0 {
            bail!("--episodes must be at least 1");
        }
        cfg.eval_episodes_per_density = n;
    }
    if a.print_config {
        out!("{}", cfg.to_toml()?);
        return Ok(());
    }
    // every stage's settings are checked now, not when the stage comes (hours later)
    cfg.validate().with_context(|| source(&a.config))?;
    let root = a.out.clone().unwrap_or_else(|| {
        PathBuf::from("runs").join(default_folder(cfg.preset.name(), &cfg.scenario))
    });
    // the study rewrites its description, report and summary: never over its own input
    files::Inputs::new()
        .file("--config", a.config.as_deref())
        .check_folder(
            "--out",
            &root,
            &written(&root, &uwdt_study::pipeline::OUTPUTS),
        )?;
    let pool = thread_pool(a.threads)?;
    let select = a.selection.select();
    print_outcome(pool.install(|| uwdt_study::run(&cfg, &root, &select))?)
}

/// `quick`, `quick-tight`, `paper-custom`: the preset, and the scenario unless it is the
/// default `calibrated`.
fn default_folder(preset: &str, scenario: &uwdt_sim::ScenarioConfig) -> String {
    match scenario.name() {
        Some(ScenarioName::Calibrated) => preset.to_string(),
        Some(n) => format!("{preset}-{n}"),
        None => format!("{preset}-custom"),
    }
}

/// The files a study writes at its folder's top (`uwdt_study::pipeline::OUTPUTS`, ...).
fn written(root: &std::path::Path, outputs: &[&str]) -> Vec<PathBuf> {
    outputs.iter().map(|f| root.join(f)).collect()
}

/// Where a configuration came from, for its errors.
fn source(config: &Option<PathBuf>) -> String {
    match config {
        Some(p) => format!("in {}", p.display()),
        None => "in the preset's configuration".into(),
    }
}

#[derive(Args)]
pub struct SeedsArgs {
    /// Scale: the pipeline preset whose dataset, training and entropy settings it takes:
    /// `quick` (1,000 episodes, about an hour on 2 cores) or `paper` (the pipeline's
    /// paper data and training, the ablation on seed 0 only: about 5 hours on 2 cores with
    /// nothing beside it, its 11 trainings taking 1,390 to 1,630 s each in `calibrated`).
    #[arg(long, default_value = "quick", value_parser = Preset::NAMES)]
    preset: String,
    /// The scenario: `calibrated` (the default) or `tight`.
    #[arg(long, default_value = "calibrated", value_parser = crate::options::parse_scenario_name)]
    scenario: ScenarioName,
    /// The whole multi-seed configuration instead of a preset (TOML: edit the `seeds.toml`
    /// a finished run writes beside its report, or `--print-config`; every field is
    /// required but in `[scenario]`, as for `uwdt pipeline --config`).
    #[arg(long, conflicts_with_all = ["preset", "scenario"])]
    config: Option<PathBuf>,
    /// Output folder (default: runs/seeds-<preset>, runs/seeds-<preset>-tight for `--scenario tight`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the configuration (of --preset or --config) as TOML and exit.
    #[arg(long)]
    print_config: bool,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    threads: Option<usize>,
    #[command(flatten)]
    selection: StageSelection,
}

pub fn seeds(a: SeedsArgs) -> Result<()> {
    let cfg = match &a.config {
        Some(p) => files::read_toml(p, "multi-seed study configuration")?,
        None => SeedsConfig::of(
            Preset::parse(&a.preset).expect("clap checked the name"),
            a.scenario,
        ),
    };
    if a.print_config {
        out!("{}", cfg.to_toml()?);
        return Ok(());
    }
    cfg.validate().with_context(|| source(&a.config))?;
    let root = a.out.clone().unwrap_or_else(|| {
        PathBuf::from("runs").join(format!(
            "seeds-{}",
            default_folder(cfg.preset.name(), &cfg.scenario)
        ))
    });
    files::Inputs::new()
        .file("--config", a.config.as_deref())
        .check_folder("--out", &root, &written(&root, &uwdt_study::seeds::OUTPUTS))?;
    let pool = thread_pool(a.threads)?;
    let select = a.selection.select();
    print_outcome(pool.install(|| uwdt_study::seeds::run(&cfg, &root, &select))?)
}
