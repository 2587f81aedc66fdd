//! `uwdt scenario`: one sampled scenario's initial state as JSON (the golden-trace schema);
//! `uwdt scenario calibrate`: the scenario's open choices fitted to the paper's Table I on
//! scripted stand-ins (`uwdt_study::calibrate`).

use crate::files;
use crate::options::{load_scenario, thread_pool, ScenarioOpts};
use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use std::path::PathBuf;
use std::sync::Arc;
use uwdt_sim::RoadNetwork;
use uwdt_study::calibrate::{self, CalibrationConfig};

#[derive(Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct ScenarioArgs {
    #[command(subcommand)]
    command: Option<ScenarioCommand>,
    #[command(flatten)]
    sample: SampleArgs,
}

#[derive(Subcommand)]
enum ScenarioCommand {
    /// Sweep the choices the paper leaves open (the interacting vehicles' window and lanes,
    /// the speed term, the exit point), play `idle` and `faster` in each candidate, and rank
    /// the candidates by their fit to the paper's Table I (docs/scenario.md).
    Calibrate(CalibrateArgs),
}

#[derive(Args)]
struct SampleArgs {
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    scenario: ScenarioOpts,
    /// Output JSON file (default: stdout).
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Args)]
struct CalibrateArgs {
    /// The grid (TOML, as `--print-config` prints it; default: the grid of
    /// docs/results/calibration, 732 candidates).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Print the grid's configuration as TOML and exit.
    #[arg(long)]
    print_config: bool,
    /// Override the episodes per policy and candidate (the calibration's: 2,000).
    #[arg(long)]
    episodes: Option<usize>,
    /// Override the run seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Write every candidate's fit as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Run it as a study of stages in this folder (resumable; `calibration.json` at its
    /// top when done): what `--plan`, `--stage` and `python -m uwdt.cluster calibrate` use.
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    selection: crate::options::StageSelection,
    /// Candidates shown in the printed ranking (1 to 10,000).
    #[arg(long, default_value_t = 20, value_parser = crate::options::bounded::<1, 10_000>)]
    top: usize,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    threads: Option<usize>,
}

pub fn run(a: ScenarioArgs) -> Result<()> {
    match a.command {
        Some(ScenarioCommand::Calibrate(c)) => run_calibrate(c),
        None => sample(a.sample),
    }
}

fn sample(a: SampleArgs) -> Result<()> {
    let net = Arc::new(RoadNetwork::roundabout());
    let config = load_scenario(&a.scenario.choice, &net)?;
    let s = config.sample(&net, a.seed, a.scenario.density)?;
    let extra = match serde_json::to_value(&config)? {
        serde_json::Value::Object(m) => m,
        _ => unreachable!("config is a struct"),
    };
    let state = uwdt_sim::state::StateJson::from_world(&s.world, Some(a.seed), s.info, extra);
    let text = serde_json::to_string_pretty(&state)?;
    match &a.out {
        Some(p) => {
            files::check_writable(p)?;
            let inputs: Vec<(&str, &std::path::Path)> = a
                .scenario
                .choice
                .config
                .iter()
                .map(|c| ("--config", c.as_path()))
                .collect();
            files::check_outputs_apart(&[("--out", p)], &inputs)?;
            files::write_atomic(p, text.as_bytes())?;
            eprintln!("wrote {}", p.display());
        }
        None => outln!("{text}"),
    }
    Ok(())
}

fn run_calibrate(a: CalibrateArgs) -> Result<()> {
    let mut cfg: CalibrationConfig = match &a.config {
        Some(p) => files::read_toml(p, "calibration configuration")?,
        None => CalibrationConfig::default(),
    };
    if let Some(n) = a.episodes {
        cfg.episodes = n;
    }
    if let Some(s) = a.seed {
        cfg.seed = s;
    }
    if a.print_config {
        out!("{}", cfg.to_toml()?);
        return Ok(());
    }
    cfg.validate().with_context(|| match &a.config {
        Some(p) => format!("in {}", p.display()),
        None => "in the default grid".into(),
    })?;
    if let Some(p) = &a.json {
        files::check_writable(p)?;
        files::Inputs::new()
            .file("--config", a.config.as_deref())
            .check(&[("--json", p)])?;
    }
    let n = cfg.candidates().len();
    eprintln!(
        "uwdt scenario calibrate: {n} candidates × 2 policies × {} episodes, seed {}; the best {} again on {} episodes, seed {}",
        cfg.episodes, cfg.seed, cfg.refine_top, cfg.refine_episodes, cfg.refine_seed
    );
    let pool = thread_pool(a.threads)?;
    let t0 = std::time::Instant::now();
    let select = a.selection.select();
    let cal = match &a.out {
        Some(root) => {
            files::Inputs::new()
                .file("--config", a.config.as_deref())
                .check_folder("--out", root, &[root.join("calibration.json")])?;
            let bar = uwdt_study::progress::bar(calibrate::units(&cfg) as u64, "candidates");
            let outcome =
                pool.install(|| calibrate::run_staged(&cfg, root, &select, &|| bar.inc(1)))?;
            bar.finish_and_clear();
            if !matches!(outcome, uwdt_study::Outcome::Report(_)) {
                return crate::options::print_outcome(outcome);
            }
            calibrate::read_staged(root)?
        }
        None => {
            if select != uwdt_study::Select::All {
                bail!("--plan and --stage need --out (the folder of the calibration's stages)");
            }
            let bar = uwdt_study::progress::bar(calibrate::units(&cfg) as u64, "candidates");
            let cal = pool.install(|| calibrate::run(&cfg, &|| bar.inc(1)))?;
            bar.finish_and_clear();
            cal
        }
    };
    out!("{}", calibrate::markdown(&cal, a.top));
    eprintln!("{n} candidates in {:.0} s", t0.elapsed().as_secs_f64());
    if let Some(p) = &a.json {
        files::write_atomic(p, serde_json::to_string_pretty(&cal)?.as_bytes())?;
        eprintln!("wrote {}", p.display());
    }
    Ok(())
}
