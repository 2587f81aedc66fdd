//! `uwdt`: the command-line front end of the study. Each subcommand is one stage of the data
//! flow (scenario → simulator → policy → evaluation); see ARCHITECTURE.md.
//!
//! The program is a library with one entry, [`run`], so that it has two doors and one body:
//! the `uwdt` binary (`src/main.rs`) and the `uwdt` command that `pip install .` puts in a
//! virtual environment (the Python package's native module calls [`run`]; `crates/py`).

// The allocator of both doors (the binary, and the Python package's native module, which
// links this crate). glibc's malloc returns a large freed tensor buffer to the kernel, so the next
// training batch faults it in again page by page, each fault flushing the other core's TLB:
// up to a fifth of a paper-scale student's CPU time went to the kernel (docs/performance.md, "The
// allocator"). mimalloc keeps freed memory for reuse.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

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

mod bench_cmd;
mod dataset_cmd;
mod eval_cmd;
mod expert_cmd;
mod files;
mod options;
mod parity_cmd;
mod pipeline_cmd;
mod policies;
mod render_cmd;
mod scenario_cmd;
mod train_cmd;

use clap::{Args, Parser, Subcommand};
use uwdt_sim::scenario::ScenarioName;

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
    Eval(eval_cmd::EvalArgs),
    /// Generate the expert (MCTS) dataset in parallel, resumable shards.
    Generate(dataset_cmd::GenerateArgs),
    /// The expert: `expert consistency` (does it agree with itself when re-planned?).
    #[command(subcommand)]
    Expert(expert_cmd::ExpertCommand),
    /// Dataset tools: merge parts, statistics, export.
    #[command(subcommand)]
    Dataset(dataset_cmd::DatasetCommand),
    /// Replay traces recorded from highway-env and compare every vehicle, reward and grid.
    Parity(parity_cmd::ParityArgs),
    /// Benchmarks: `bench sim` (simulator steps/s), `bench expert` (MCTS latency), `bench conv` (encoder convolutions), `bench train` (training step and decision vs PyTorch).
    #[command(subcommand)]
    Bench(bench_cmd::BenchCommand),
    /// Render one episode as a top-down GIF animation (headless).
    Render(render_cmd::RenderArgs),
    /// Sample one scenario and write its initial world state as JSON (golden-trace schema).
    Scenario(scenario_cmd::ScenarioArgs),
    /// Print a named scenario's configuration (TOML; default `calibrated`), to edit and pass with --config.
    Config(ConfigArgs),
    /// Train a Decision Transformer: `train dt` (teacher / DT baseline), `train uwdt` (student).
    #[command(subcommand)]
    Train(train_cmd::TrainCommand),
    /// Deploy a trained teacher greedily and record its action entropy (H_min, H_max for UWDT).
    Entropy(train_cmd::EntropyArgs),
    /// The whole study: dataset → teacher → entropy → UWDT → baselines → evaluation → report.md (resumable).
    Pipeline(pipeline_cmd::PipelineArgs),
    /// UWDT against DT over training seeds, with the weighting's ablation (r × w_max): per-seed rows, means across seeds, paired differences (resumable).
    Seeds(pipeline_cmd::SeedsArgs),
}

#[derive(Args)]
struct ConfigArgs {
    /// The named scenario to print: `calibrated` (the default) or `tight`.
    #[arg(long, value_parser = options::parse_scenario_name, default_value = "calibrated")]
    scenario: ScenarioName,
}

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
    // SAFETY: mallopt only changes allocator thresholds, under glibc's arena lock, so threads
    // already running (the Python interpreter's, when the package's `uwdt` command runs this)
    // are no hazard.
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

/// The whole program: parses `args` (the program name first, as `std::env::args_os` gives
/// them), runs the command and returns the process's exit status: 0 done, 1 a parity check
/// failed, 2 an error (bad input, I/O), as every subcommand documents.
pub fn run<I, T>(args: I) -> u8
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString>,
{
    let args: Vec<std::ffi::OsString> = args.into_iter().map(Into::into).collect();
    keep_freed_memory();
    // candle's element-wise thread pool spins 25,000 times after each op by default, taking
    // a core from rayon's convolution workers; measured in `uwdt bench train`
    if std::env::var_os("CANDLE_BARRIER_POOL_SPIN_LIMIT").is_none() {
        std::env::set_var("CANDLE_BARRIER_POOL_SPIN_LIMIT", "200");
    }
    // every path uwdt is given ends up in a JSON or TOML record (run folders, stage marks,
    // reports), which hold UTF-8 text: a path that is not is refused before anything is
    // written (never a panic half-way, a lock left behind)
    if let Some((i, a)) = args
        .iter()
        .enumerate()
        .skip(1)
        .find(|(_, a)| a.to_str().is_none())
    {
        eprintln!(
            "error: argument {i} ({}) is not valid UTF-8: uwdt records the paths it is given in its JSON and TOML files, which hold UTF-8 text; rename the file or folder",
            a.to_string_lossy()
        );
        return 2;
    }
    let cli = Cli::parse_from(args);
    let result = match cli.command {
        Command::Eval(a) => eval_cmd::run(a),
        Command::Parity(a) => parity_cmd::run(a),
        Command::Generate(a) => dataset_cmd::generate(a),
        Command::Dataset(c) => dataset_cmd::run(c),
        Command::Expert(c) => expert_cmd::run(c),
        Command::Bench(b) => bench_cmd::run(b),
        Command::Render(a) => render_cmd::run(a),
        Command::Scenario(a) => scenario_cmd::run(a),
        Command::Train(c) => train_cmd::run(c),
        Command::Entropy(a) => train_cmd::entropy(a),
        Command::Pipeline(a) => pipeline_cmd::run(a),
        Command::Seeds(a) => pipeline_cmd::seeds(a),
        Command::Config(a) => {
            let config = a.scenario.config();
            out!(
                "{}",
                toml::to_string(&uwdt_sim::scenario::Named(&config)).expect("config serialises")
            );
            Ok(())
        }
    };
    if let Err(e) = std::io::Write::flush(&mut std::io::stdout()) {
        stdout_failed(e);
    }
    match result {
        Ok(()) => 0,
        Err(e) if e.downcast_ref::<parity_cmd::CheckFailed>().is_some() => {
            eprintln!("error: {e}");
            1
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            2
        }
    }
}
