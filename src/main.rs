//! `uwdt`: the command-line front end of the study. Each subcommand is one stage of the data
//! flow (scenario → simulator → policy → evaluation); see ARCHITECTURE.md.

/// `println!` for the program's output: a closed pipe (`uwdt … | head`) ends the program
/// quietly, as Unix tools do; any other failure (a full disk) is an error naming standard
/// output, exit code 2 — never a panic.
macro_rules! outln {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        if let Err(e) = writeln!(std::io::stdout().lock(), $($t)*) {
            $crate::stdout_failed(e)
        }
    }};
}

/// `print!` with [`outln!`]'s handling of a closed or full standard output.
macro_rules! out {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        if let Err(e) = write!(std::io::stdout().lock(), $($t)*) {
            $crate::stdout_failed(e)
        }
    }};
}

mod bench;
mod dataset_cmd;
mod expert_cmd;
mod files;
mod pipeline;
mod policies;
mod train_cmd;

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use uwdt_eval::{evaluate, EvalOptions, EvalSummary, GroupSummary};
use uwdt_sim::scenario::{Density, ScenarioConfig};
use uwdt_sim::RoadNetwork;

#[derive(Parser)]
#[command(
    name = "uwdt",
    version,
    about = "Uncertainty-Weighted Decision Transformer study on highway-env's roundabout, in Rust"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Evaluate a policy over many episodes of the paper's scenario (Table I metrics).
    Eval(EvalArgs),
    /// Generate the expert (MCTS) dataset in parallel, resumable shards.
    Generate(dataset_cmd::GenerateArgs),
    /// The expert: `expert consistency` (does it agree with itself when re-planned?).
    #[command(subcommand)]
    Expert(expert_cmd::ExpertCommand),
    /// Dataset tools: merge parts, statistics, export.
    #[command(subcommand)]
    Dataset(dataset_cmd::DatasetCommand),
    /// Replay traces recorded from highway-env and compare every vehicle, reward and grid.
    Parity(ParityArgs),
    /// Benchmarks: `bench sim` (simulator steps/s), `bench expert` (MCTS latency), `bench conv` (encoder convolutions), `bench train` (training step and decision vs PyTorch).
    #[command(subcommand)]
    Bench(bench::BenchCommand),
    /// Render one episode as a top-down GIF animation (headless).
    Render(RenderArgs),
    /// Sample one scenario and write its initial world state as JSON (golden-trace schema).
    Scenario(ScenarioArgs),
    /// Print the default scenario configuration (TOML), to edit and pass with --config.
    Config,
    /// Train a Decision Transformer: `train dt` (teacher / DT baseline), `train uwdt` (student).
    #[command(subcommand)]
    Train(train_cmd::TrainCommand),
    /// Deploy a trained teacher greedily and record its action entropy (H_min, H_max for UWDT).
    Entropy(train_cmd::EntropyArgs),
    /// The whole study: dataset → teacher → entropy → UWDT → baselines → evaluation → report.md (resumable).
    Pipeline(pipeline::PipelineArgs),
}

/// Options shared by commands that sample scenarios.
#[derive(Args, Clone)]
struct ScenarioOpts {
    /// Scenario configuration file (TOML; see `uwdt config`). Defaults reproduce the paper.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Restrict the interacting-vehicle count: low = {0,1,2}, medium = 3, high = 4.
    #[arg(long, value_parser = parse_density)]
    density: Option<Density>,
}

fn parse_density(s: &str) -> Result<Density, String> {
    s.parse()
}

#[derive(Args)]
struct EvalArgs {
    /// idle | faster | slower | random | mcts | a training run folder
    #[arg(long)]
    policy: String,
    #[command(flatten)]
    mcts: policies::MctsOpts,
    #[command(flatten)]
    dt: policies::DtOpts,
    /// Number of episodes.
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Run seed (episode i uses a seed derived from it).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    scenario: ScenarioOpts,
    /// Write the summary (overall and by density) as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Also write every episode (seeds, actions, rewards, speeds) as JSON lines here.
    #[arg(long)]
    episodes_out: Option<PathBuf>,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    threads: Option<usize>,
}

#[derive(Args)]
struct ParityArgs {
    /// Folder of traces (`<name>.json` with `<name>_grid.npy`), e.g. made by tools/reference/record.py.
    #[arg(long)]
    fixtures: PathBuf,
    /// Print every mismatch, not only the first of each trace.
    #[arg(long)]
    verbose: bool,
}

#[derive(Args)]
struct RenderArgs {
    /// Scenario seed of the episode.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// idle | faster | slower | random | mcts | a training run folder
    #[arg(long, default_value = "faster")]
    policy: String,
    #[command(flatten)]
    mcts: policies::MctsOpts,
    #[command(flatten)]
    dt: policies::DtOpts,
    #[command(flatten)]
    scenario: ScenarioOpts,
    /// Output GIF.
    #[arg(long)]
    out: PathBuf,
    /// Pixels per metre.
    #[arg(long, default_value_t = 3.0)]
    scale: f64,
    /// Draw every simulation frame (15 fps) instead of one frame per decision (2 fps).
    #[arg(long)]
    every_frame: bool,
}

#[derive(Args)]
struct ScenarioArgs {
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    scenario: ScenarioOpts,
    /// Output JSON file (default: stdout).
    #[arg(long)]
    out: Option<PathBuf>,
}

/// A check that ran and failed (exit code 1).
#[derive(Debug)]
struct CheckFailed(String);

impl std::fmt::Display for CheckFailed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for CheckFailed {}

/// Keeps freed activation buffers in the heap for reuse (glibc): by default blocks over
/// the mmap threshold go back to the system on free and every training step page-faults
/// ~150 MB of fresh memory in again (`docs/performance.md`).
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn keep_freed_memory() {
    extern "C" {
        fn mallopt(param: std::ffi::c_int, value: std::ffi::c_int) -> std::ffi::c_int;
    }
    const M_TRIM_THRESHOLD: std::ffi::c_int = -1;
    const M_MMAP_THRESHOLD: std::ffi::c_int = -3;
    // SAFETY: mallopt only changes allocator parameters; called before any other thread.
    unsafe {
        mallopt(M_MMAP_THRESHOLD, 32 << 20); // glibc's maximum on 64-bit
        mallopt(M_TRIM_THRESHOLD, 1 << 30);
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn keep_freed_memory() {}

/// Standard output could not be written: a reader that went away (a closed pipe) ends the
/// program quietly with success; anything else is an error.
fn stdout_failed(e: std::io::Error) -> ! {
    if e.kind() == std::io::ErrorKind::BrokenPipe {
        std::process::exit(0);
    }
    eprintln!("error: cannot write to standard output: {e}");
    std::process::exit(2);
}

fn main() -> ExitCode {
    keep_freed_memory();
    // candle's element-wise thread pool spins 25,000 times after each op by default, taking
    // a core from rayon's convolution workers; measured in `uwdt bench train`
    if std::env::var_os("CANDLE_BARRIER_POOL_SPIN_LIMIT").is_none() {
        std::env::set_var("CANDLE_BARRIER_POOL_SPIN_LIMIT", "200");
    }
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Eval(a) => cmd_eval(a),
        Command::Parity(a) => cmd_parity(a),
        Command::Generate(a) => dataset_cmd::generate(a),
        Command::Dataset(c) => dataset_cmd::run(c),
        Command::Expert(c) => expert_cmd::run(c),
        Command::Bench(b) => bench::run(b),
        Command::Render(a) => cmd_render(a),
        Command::Scenario(a) => cmd_scenario(a),
        Command::Train(c) => train_cmd::run(c),
        Command::Entropy(a) => train_cmd::entropy(a),
        Command::Pipeline(a) => pipeline::run(a),
        Command::Config => {
            out!(
                "{}",
                toml::to_string(&ScenarioConfig::default()).expect("config serialises")
            );
            Ok(())
        }
    };
    if let Err(e) = std::io::Write::flush(&mut std::io::stdout()) {
        stdout_failed(e);
    }
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if e.downcast_ref::<CheckFailed>().is_some() => {
            eprintln!("error: {e}");
            ExitCode::from(1)
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// Loads the scenario configuration (defaults if no file) and checks it against the road.
fn load_scenario(opts: &ScenarioOpts, net: &RoadNetwork) -> Result<ScenarioConfig> {
    let config = match &opts.config {
        None => ScenarioConfig::default(),
        Some(p) => files::read_toml(p, "scenario configuration")?,
    };
    config.validate(net).with_context(|| {
        format!(
            "in {}",
            opts.config
                .as_ref()
                .map_or("the default configuration".into(), |p| p
                    .display()
                    .to_string())
        )
    })?;
    Ok(config)
}

/// `--episodes` within [1, `uwdt_dataset::MAX_EPISODES`] (results are kept per episode).
fn check_episodes(n: usize) -> Result<()> {
    Ok(uwdt_study::check_episodes(n)?)
}

fn thread_pool(threads: Option<usize>) -> Result<rayon::ThreadPool> {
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

fn cmd_eval(a: EvalArgs) -> Result<()> {
    let net = Arc::new(RoadNetwork::roundabout());
    let factory = policies::parse(&a.policy, &a.mcts, &a.dt)?;
    check_episodes(a.episodes)?;
    let scenario = load_scenario(&a.scenario, &net)?;
    for p in [&a.json, &a.episodes_out].into_iter().flatten() {
        files::check_writable(p)?;
    }
    let outputs: Vec<(&str, &std::path::Path)> =
        [("--json", &a.json), ("--episodes-out", &a.episodes_out)]
            .into_iter()
            .filter_map(|(f, p)| p.as_deref().map(|p| (f, p)))
            .collect();
    // a run folder's own files (outputs beside them, e.g. RUN/eval.json, are fine)
    let run = std::path::Path::new(&a.policy);
    let run_files: Vec<PathBuf> = if run.is_dir() {
        [
            "config.json",
            "model.safetensors",
            "checkpoint",
            "log.jsonl",
        ]
        .iter()
        .map(|f| run.join(f))
        .collect()
    } else {
        Vec::new()
    };
    let inputs: Vec<(&str, &std::path::Path)> = run_files
        .iter()
        .map(|p| ("--policy", p.as_path()))
        .chain(a.scenario.config.as_deref().map(|p| ("--config", p)))
        .collect();
    files::check_outputs_apart(&outputs, &inputs)?;
    eprintln!(
        "uwdt eval: policy {} | {} episodes | seed {} | density {}",
        factory.name(),
        a.episodes,
        a.seed,
        a.scenario.density.map_or("mixed", |d| d.name())
    );
    eprintln!("scenario config:\n{}", toml::to_string(&scenario)?);
    if a.policy == "mcts" {
        eprintln!("expert config:\n{}", toml::to_string(&a.mcts.config())?);
    }
    let opts = EvalOptions {
        episodes: a.episodes,
        seed: a.seed,
        density: a.scenario.density,
        scenario: scenario.clone(),
    };
    let bar = uwdt_study::progress::bar(a.episodes as u64, "episodes");
    let pool = thread_pool(a.threads)?;
    let t0 = std::time::Instant::now();
    let records = pool.install(|| evaluate(&opts, &net, factory.as_ref(), &|_| bar.inc(1)))?;
    bar.finish_and_clear();
    let elapsed = t0.elapsed().as_secs_f64();
    let summary = EvalSummary::of(&factory.name(), a.seed, a.scenario.density, &records);
    print_summary(&summary);
    eprintln!(
        "{} episodes in {:.2} s ({} threads)",
        records.len(),
        elapsed,
        pool.current_num_threads()
    );
    if let Some(p) = &a.json {
        let mut v = serde_json::to_value(&summary)?;
        v["episodes"] = a.episodes.into();
        v["config"] = serde_json::to_value(&scenario)?;
        if a.policy == "mcts" {
            v["expert_config"] = serde_json::to_value(a.mcts.config())?;
        }
        files::write_atomic(p, serde_json::to_string_pretty(&v)?.as_bytes())?;
        eprintln!("wrote {}", p.display());
    }
    if let Some(p) = &a.episodes_out {
        let mut out = String::new();
        for r in &records {
            out.push_str(&serde_json::to_string(r)?);
            out.push('\n');
        }
        files::write_atomic(p, out.as_bytes())?;
        eprintln!("wrote {}", p.display());
    }
    Ok(())
}

fn print_summary(s: &EvalSummary) {
    outln!("policy {}  (mean ± std, [95% CI])", s.policy);
    outln!(
        "{:<8} {:>5} {:>22} {:>22} {:>22} {:>20} {:>20} {:>18} {:>20} {:>18} {:>18}",
        "group",
        "n",
        "collision rate",
        "exit rate",
        "success rate",
        "mean speed m/s",
        "return",
        "length steps",
        "travel m",
        "time-to-exit s",
        "halt s"
    );
    let rate = |w: &Option<uwdt_eval::Wilson>| {
        w.map_or("-".into(), |w| {
            format!("{:.3} [{:.3},{:.3}]", w.mean, w.ci95[0], w.ci95[1])
        })
    };
    let stat = |s: &Option<uwdt_eval::Stat>| {
        s.map_or("-".into(), |s| format!("{:.2} ± {:.2}", s.mean, s.std))
    };
    let row = |name: &str, g: &GroupSummary| {
        outln!(
            "{:<8} {:>5} {:>22} {:>22} {:>22} {:>20} {:>20} {:>18} {:>20} {:>18} {:>18}",
            name,
            g.episodes,
            rate(&g.collision_rate),
            rate(&g.exit_rate),
            rate(&g.success_rate),
            stat(&g.mean_speed),
            stat(&g.episode_return),
            stat(&g.episode_length_steps),
            stat(&g.travel_distance_m),
            stat(&g.time_to_exit_s),
            stat(&g.halt_duration_s)
        );
    };
    row("overall", &s.overall);
    for d in uwdt_sim::Density::ALL {
        if let Some(g) = s.by_density.get(d.name()) {
            row(d.name(), g);
        }
    }
    let g = &s.overall;
    let kinds: Vec<String> = g
        .collision_kinds
        .iter()
        .map(|(k, w)| format!("{k} {:.3}", w.mean))
        .collect();
    outln!(
        "ego collisions by kind: {}; episodes with a background collision: {}",
        kinds.join(", "),
        rate(&g.background_collision_rate)
    );
}

fn cmd_parity(a: ParityArgs) -> Result<()> {
    let net = Arc::new(RoadNetwork::roundabout());
    let dir = &a.fixtures;
    let entries = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read fixtures folder {}", dir.display()))?;
    let mut traces: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let n = p
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            n.ends_with(".json")
                && !matches!(
                    n.as_str(),
                    "index.json" | "network.json" | "primitives.json"
                )
        })
        .collect();
    traces.sort();
    if traces.is_empty() {
        bail!("no trace files (*.json) in {}", dir.display());
    }
    outln!(
        "{:<24} {:>5} {:>6} {:>5} {:>10} {:>10} {:>10} {:>9} {:>6}  result",
        "trace",
        "steps",
        "frames",
        "grids",
        "max |dpos|",
        "max |dhdg|",
        "max |dv|",
        "max |dgrid|",
        "ties"
    );
    let mut bad = 0;
    for p in &traces {
        let r = uwdt_sim::trace::check_trace(p, &net, Default::default())?;
        outln!(
            "{:<24} {:>5} {:>6} {:>5} {:>10.1e} {:>10.1e} {:>10.1e} {:>9.1e} {:>6}  {}",
            r.name,
            r.steps,
            r.frames,
            r.grids,
            r.max_position_dev,
            r.max_heading_dev,
            r.max_speed_dev,
            r.max_grid_dev,
            r.grid_edge_ties,
            if r.ok() {
                "ok".to_string()
            } else {
                format!("MISMATCH: {}", r.mismatches[0])
            }
        );
        if !r.ok() {
            bad += 1;
            if a.verbose {
                for m in &r.mismatches[1..] {
                    outln!("    {m}");
                }
            }
        }
    }
    outln!("{} traces: {} ok, {} mismatched (tolerance 1e-6 on positions, headings, speeds and grid cells)", traces.len(), traces.len() - bad, bad);
    if bad > 0 {
        return Err(CheckFailed(format!(
            "{bad} of {} traces differ from highway-env",
            traces.len()
        ))
        .into());
    }
    Ok(())
}

fn cmd_render(a: RenderArgs) -> Result<()> {
    let net = Arc::new(RoadNetwork::roundabout());
    let factory = policies::parse(&a.policy, &a.mcts, &a.dt)?;
    let scenario = load_scenario(&a.scenario, &net)?;
    files::check_writable(&a.out)?;
    if !(a.scale.is_finite() && a.scale > 0.5 && a.scale <= 20.0) {
        bail!(
            "--scale must be between 0.5 and 20 pixels per metre, got {}",
            a.scale
        );
    }
    let mut policy = factory.build();
    let gif = uwdt_render::render_episode(
        &scenario,
        &net,
        policy.as_mut(),
        a.seed,
        a.scenario.density,
        &uwdt_render::RenderOptions {
            scale: a.scale,
            every_frame: a.every_frame,
            title: format!("{} seed {}", factory.name(), a.seed),
        },
    )?;
    files::write_atomic(&a.out, &gif.bytes)?;
    eprintln!(
        "wrote {} ({} frames, {} steps, {})",
        a.out.display(),
        gif.frames,
        gif.steps,
        if gif.crashed {
            "crashed"
        } else if gif.arrived {
            "reached the exit"
        } else {
            "did not reach the exit"
        }
    );
    Ok(())
}

fn cmd_scenario(a: ScenarioArgs) -> Result<()> {
    let net = Arc::new(RoadNetwork::roundabout());
    let config = load_scenario(&a.scenario, &net)?;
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
            files::write_atomic(p, text.as_bytes())?;
            eprintln!("wrote {}", p.display());
        }
        None => outln!("{text}"),
    }
    Ok(())
}
