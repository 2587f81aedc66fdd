//! Options several commands share (the scenario, a density group, bounded counts, worker
//! threads) and what they turn into: each command file declares only its own flags.

use crate::files;
use anyhow::{bail, Context, Result};
use clap::Args;
use std::path::PathBuf;
use uwdt_sim::scenario::{Density, ScenarioConfig, ScenarioName};
use uwdt_sim::RoadNetwork;

/// Which scenario a command plays. The rule for every command: `--scenario NAME`, or
/// `--config FILE`, else `calibrated` (docs/scenario.md).
#[derive(Args, Clone, Default)]
pub(crate) struct ScenarioChoice {
    /// The named scenario: `calibrated` (the paper's regime, fitted to its Table I; the
    /// default) or `tight` (ring traffic meets a fast ego at the merge). See docs/scenario.md.
    #[arg(long, value_parser = parse_scenario_name, conflicts_with = "config")]
    pub(crate) scenario: Option<ScenarioName>,
    /// A scenario configuration file instead (TOML, as `uwdt config` prints it; a file
    /// that starts with `name = "calibrated"` or `"tight"` gives only the keys it changes).
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
}

/// Options shared by commands that sample scenarios.
#[derive(Args, Clone)]
pub(crate) struct ScenarioOpts {
    #[command(flatten)]
    pub(crate) choice: ScenarioChoice,
    /// Restrict the interacting-vehicle count: low = {0,1,2}, medium = 3, high = 4.
    #[arg(long, value_parser = parse_density)]
    pub(crate) density: Option<Density>,
}

pub(crate) fn parse_scenario_name(s: &str) -> Result<ScenarioName, String> {
    s.parse()
}

/// A count flag's parser: an integer in [LO, HI] (every count a flag takes is bounded, so
/// that a typo cannot allocate or loop without end; docs/reliability.md lists the bounds).
pub(crate) fn bounded<const LO: usize, const HI: usize>(s: &str) -> Result<usize, String> {
    let n: usize = s
        .parse()
        .map_err(|_| format!("expected an integer from {LO} to {HI}, got {s:?}"))?;
    if (LO..=HI).contains(&n) {
        Ok(n)
    } else {
        Err(format!("expected {LO} to {HI}, got {n}"))
    }
}

pub(crate) fn parse_density(s: &str) -> Result<Density, String> {
    s.parse()
}

/// The scenario a command plays (`--scenario`, `--config`, else `calibrated`), checked
/// against the road.
pub(crate) fn load_scenario(choice: &ScenarioChoice, net: &RoadNetwork) -> Result<ScenarioConfig> {
    let (config, origin) = match (&choice.config, choice.scenario) {
        (Some(p), _) => {
            let table: serde_json::Value = files::read_toml(p, "scenario configuration")?;
            let config = ScenarioConfig::from_table(table, None)
                .with_context(|| format!("config file {}", p.display()))?;
            (config, p.display().to_string())
        }
        (None, name) => {
            let name = name.unwrap_or(ScenarioName::Calibrated);
            (name.config(), format!("the {name} scenario"))
        }
    };
    config
        .validate(net)
        .with_context(|| format!("in {origin}"))?;
    Ok(config)
}

/// `--episodes` within [1, `uwdt_dataset::MAX_EPISODES`] (results are kept per episode).
pub(crate) fn check_episodes(n: usize) -> Result<()> {
    uwdt_dataset::check_episode_count(n).map_err(|e| anyhow::anyhow!("--episodes {e}"))?;
    Ok(())
}

pub(crate) fn thread_pool(threads: Option<usize>) -> Result<rayon::ThreadPool> {
    let mut b = rayon::ThreadPoolBuilder::new();
    if let Some(n) = threads {
        // a bound, so that a typo cannot start a hundred thousand threads
        let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
        let most = (4 * cores).max(64);
        if !(1..=most).contains(&n) {
            bail!("--threads {n}: expected 1 to {most} (this machine has {cores} cores)");
        }
        b = b.num_threads(n);
    }
    b.build().context("cannot start worker threads")
}

/// `--plan` / `--stage NAME`: a study's stages one at a time, for a distributed engine
/// (`python -m uwdt.cluster`, docs/cluster.md).
#[derive(clap::Args)]
pub struct StageSelection {
    /// Print the study's stages as JSON (name, hash, done, the stages each reads), in the
    /// order it makes them, and make nothing.
    #[arg(long, conflicts_with_all = ["stage", "print_config"])]
    plan: bool,
    /// Make this stage alone (a name `--plan` lists; the stages it reads must be done) and
    /// no report: what one worker of a cluster runs. A stage already done is skipped.
    #[arg(long, value_name = "NAME", conflicts_with = "print_config")]
    stage: Option<String>,
}

impl StageSelection {
    pub fn select(&self) -> uwdt_study::Select {
        match (&self.stage, self.plan) {
            (Some(s), _) => uwdt_study::Select::Only(s.clone()),
            (None, true) => uwdt_study::Select::Plan,
            (None, false) => uwdt_study::Select::All,
        }
    }
}

/// Prints what a `--plan` or `--stage` invocation of a study ended with.
pub fn print_outcome(outcome: uwdt_study::Outcome) -> anyhow::Result<()> {
    match outcome {
        uwdt_study::Outcome::Plan(plan) => {
            out!("{}", serde_json::to_string_pretty(&plan)?);
        }
        uwdt_study::Outcome::Stage(name) => eprintln!("[{name}] done"),
        uwdt_study::Outcome::Report(_) => {}
    }
    Ok(())
}
