//! `uwdt generate` and `uwdt dataset {merge, stats, export}`.

use crate::options::ScenarioOpts;
use crate::policies::MctsOpts;
use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use std::path::PathBuf;
use std::sync::Arc;
use uwdt_dataset::export::{write_npz, ExportObservations};
use uwdt_dataset::{DartNoise, Dataset, DatasetSpec};
use uwdt_sim::scenario::Density;
use uwdt_sim::RoadNetwork;

#[derive(Args)]
pub struct GenerateArgs {
    /// Number of expert episodes (the paper: 5400).
    #[arg(long, default_value_t = 5400)]
    episodes: usize,
    /// Run seed; episode i uses scenario seed episode_seed(seed, i).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output folder (re-run the same command to resume an interrupted run).
    #[arg(long)]
    out: PathBuf,
    /// Make only part i of n (shards k with k mod n = i), e.g. --shard 0/4; merge with `uwdt dataset merge`.
    #[arg(long, value_parser = parse_part)]
    shard: Option<(usize, usize)>,
    /// Episodes per shard file.
    #[arg(long, default_value_t = 50)]
    shard_size: usize,
    #[command(flatten)]
    scenario: ScenarioOpts,
    #[command(flatten)]
    mcts: MctsOpts,
    /// DART noise: probability that a step executes a uniformly drawn action instead of
    /// the expert's (the label stays the expert's), so the data visits recovery states.
    #[arg(long, default_value_t = 0.0)]
    dart_epsilon: f64,
    /// What a noised step executes: uniform (any of the five actions) | faster | policy (the
    /// --behaviour policy's action; with --dart-epsilon 1, a DAgger relabelling round).
    #[arg(long, default_value = "uniform", value_parser = parse_noise)]
    dart_noise: DartNoise,
    /// The behaviour policy of --dart-noise policy: a training run folder.
    #[arg(long)]
    behaviour: Option<PathBuf>,
    /// Worker threads (default: all cores). The bytes do not depend on it.
    #[arg(long)]
    threads: Option<usize>,
}

fn parse_noise(s: &str) -> Result<DartNoise, String> {
    match s {
        "uniform" => Ok(DartNoise::Uniform),
        "faster" => Ok(DartNoise::Faster),
        "policy" => Ok(DartNoise::Policy),
        other => Err(format!(
            "unknown DART noise {other:?}: expected uniform, faster or policy"
        )),
    }
}

fn parse_part(s: &str) -> Result<(usize, usize), String> {
    let err = || format!("expected i/n with 0 <= i < n (e.g. 0/4), got {s:?}");
    let (i, n) = s.split_once('/').ok_or_else(err)?;
    let (i, n): (usize, usize) = (i.parse().map_err(|_| err())?, n.parse().map_err(|_| err())?);
    if n == 0 || i >= n {
        return Err(err());
    }
    Ok((i, n))
}

#[derive(Subcommand)]
pub enum DatasetCommand {
    /// Join the parts of a split run (`generate --shard i/n`) into one dataset.
    Merge {
        /// Part folders.
        #[arg(required = true)]
        parts: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
    },
    /// Episodes, steps, action histogram, expert outcomes by density, returns.
    Stats {
        dir: PathBuf,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Export for other tools: `npz` (numpy alone reads it).
    Export {
        dir: PathBuf,
        /// npz
        #[arg(long, default_value = "npz")]
        format: String,
        #[arg(long)]
        out: PathBuf,
        /// Episodes to export, `a..b` (default: all).
        #[arg(long)]
        episodes: Option<String>,
        /// grid (the 4×50×41 occupancy grids, recomputed exactly) | poses (vehicle poses only).
        #[arg(long, default_value = "grid")]
        observations: String,
    },
}

pub fn generate(a: GenerateArgs) -> Result<()> {
    let net = Arc::new(RoadNetwork::roundabout());
    crate::options::check_episodes(a.episodes)?;
    if !(1..=uwdt_dataset::MAX_EPISODES).contains(&a.shard_size) {
        bail!(
            "--shard-size {}: expected 1 to {}",
            a.shard_size,
            uwdt_dataset::MAX_EPISODES
        );
    }
    if a.scenario.density.is_some() {
        bail!("--density does not apply to generate: the dataset uses the mixed training distribution (set n_interact_range in --config to change it)");
    }
    let scenario = crate::options::load_scenario(&a.scenario.choice, &net)?;
    let spec = DatasetSpec {
        seed: a.seed,
        episodes: a.episodes,
        shard_size: a.shard_size,
        scenario,
        expert: a.mcts.config(),
        dart_epsilon: a.dart_epsilon,
        dart_noise: a.dart_noise,
        behaviour: match &a.behaviour {
            None => None,
            Some(run) => {
                let model = run.join("model.safetensors");
                let bytes = uwdt_store::read(&model).with_context(|| {
                    format!(
                        "--behaviour: cannot read {} (a trained run folder?)",
                        model.display()
                    )
                })?;
                Some(format!(
                    "{} (model fnv1a64 {:016x})",
                    run.display(),
                    uwdt_dataset::format::fnv1a64(&bytes)
                ))
            }
        },
    };
    spec.validate()?;
    eprintln!(
        "uwdt generate: {} episodes, seed {}, {} shards of {}{}, into {}",
        a.episodes,
        a.seed,
        spec.n_shards(),
        a.shard_size,
        a.shard
            .map_or(String::new(), |(i, n)| format!(" (part {i}/{n})")),
        a.out.display()
    );
    eprintln!("expert config:\n{}", toml::to_string(&spec.expert)?);
    let mut inputs =
        crate::files::Inputs::new().file("--config", a.scenario.choice.config.as_deref());
    if let Some(run) = &a.behaviour {
        inputs = inputs.run("--behaviour", run);
    }
    inputs.check_folder("--out", &a.out, &[a.out.join("meta.json")])?;
    let pool = crate::options::thread_pool(a.threads)?;
    let meta = uwdt_dataset::Meta::new(spec.clone(), a.shard);
    let todo: usize = meta
        .shards()
        .iter()
        .map(|&k| spec.shard_episodes(k).len())
        .sum();
    let bar = uwdt_study::progress::bar(todo as u64, "episodes");
    let t0 = std::time::Instant::now();
    let behaviour = match &a.behaviour {
        None => None,
        Some(run) => Some(crate::policies::parse(
            &run.to_string_lossy(),
            &MctsOpts::default(),
            &crate::policies::DtOpts::default(),
        )?),
    };
    let report = pool.install(|| {
        uwdt_dataset::generate_with(&a.out, &spec, a.shard, &net, behaviour.as_deref(), &|| {
            bar.inc(1)
        })
    })?;
    bar.finish_and_clear();
    eprintln!(
        "{} shards: {} already there (verified), {} written, in {:.1} s with {} threads",
        report.shards_total,
        report.shards_existing,
        report.shards_written,
        t0.elapsed().as_secs_f64(),
        pool.current_num_threads()
    );
    Ok(())
}

fn parse_range(s: &str, n: usize) -> Result<std::ops::Range<usize>> {
    let (a, b) = s
        .split_once("..")
        .with_context(|| format!("--episodes: expected a..b, got {s:?}"))?;
    let a: usize = if a.is_empty() {
        0
    } else {
        a.parse()
            .with_context(|| format!("--episodes: bad start {a:?}"))?
    };
    let b: usize = if b.is_empty() {
        n
    } else {
        b.parse()
            .with_context(|| format!("--episodes: bad end {b:?}"))?
    };
    if a >= b || b > n {
        bail!("--episodes {s}: the dataset has episodes 0..{n}");
    }
    Ok(a..b)
}

pub fn run(cmd: DatasetCommand) -> Result<()> {
    match cmd {
        DatasetCommand::Merge { parts, out } => {
            let mut inputs = crate::files::Inputs::new();
            for p in &parts {
                inputs = inputs.dataset("a part", p);
            }
            inputs.check_folder("--out", &out, &[out.join("meta.json")])?;
            let m = uwdt_dataset::merge(&parts, &out)?;
            let c = m.counts.unwrap_or_default();
            eprintln!(
                "merged {} parts into {}: {} episodes, {} steps, {} crashed, {} arrived",
                parts.len(),
                out.display(),
                c.episodes,
                c.steps,
                c.crashed,
                c.arrived
            );
            Ok(())
        }
        DatasetCommand::Stats { dir, json } => stats(&dir, json),
        DatasetCommand::Export {
            dir,
            format,
            out,
            episodes,
            observations,
        } => {
            if format != "npz" {
                bail!("unknown export format {format:?}: expected npz (for Minari: uwdt.to_minari in the Python package)");
            }
            let obs = match observations.as_str() {
                "grid" => ExportObservations::Grid,
                "poses" => ExportObservations::Poses,
                o => bail!("unknown --observations {o:?}: expected grid or poses"),
            };
            crate::files::check_writable(&out)?;
            crate::files::check_outputs_apart(&[("--out", &out)], &[("the dataset", &dir)])?;
            let net = RoadNetwork::roundabout();
            let d = Dataset::open(&dir)?;
            let range = match &episodes {
                Some(s) => parse_range(s, d.episodes.len())?,
                None => 0..d.episodes.len(),
            };
            write_npz(&d, range.clone(), obs, &net, &out)?;
            eprintln!("wrote {} (episodes {range:?})", out.display());
            Ok(())
        }
    }
}

fn stats(dir: &std::path::Path, json: bool) -> Result<()> {
    let d = Dataset::open(dir)?;
    let eps = &d.episodes;
    let steps: usize = eps.iter().map(|e| e.steps.len()).sum();
    let mut hist = [0usize; 5];
    let mut noised = 0usize;
    for e in eps {
        for s in &e.steps {
            hist[s.action as usize] += 1;
            noised += usize::from(s.executed != s.action);
        }
    }
    let group = |f: &dyn Fn(&uwdt_dataset::EpisodeData) -> bool| {
        let g: Vec<_> = eps.iter().filter(|e| f(e)).collect();
        let n = g.len();
        let rate = |k: usize| {
            if n == 0 {
                f64::NAN
            } else {
                k as f64 / n as f64
            }
        };
        serde_json::json!({
            "episodes": n,
            "success_rate": rate(g.iter().filter(|e| e.arrived && !e.crashed).count()),
            "collision_rate": rate(g.iter().filter(|e| e.crashed).count()),
            "exit_rate": rate(g.iter().filter(|e| e.arrived).count()),
        })
    };
    let mut returns: Vec<f64> = eps.iter().map(|e| e.episode_return()).collect();
    returns.sort_by(f64::total_cmp);
    let q = |p: f64| uwdt_eval::stats::quantile_sorted(&returns, p);
    let uwdt_eval::Stat { mean, std, .. } =
        uwdt_eval::Stat::of(&returns).context("the dataset has no episode")?;
    let mut bins = [0usize; 12];
    for r in &returns {
        bins[((r / 2.0).floor().clamp(0.0, 11.0)) as usize] += 1;
    }
    let names = ["LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER", "SLOWER"];
    let v = serde_json::json!({
        "dataset": dir.display().to_string(),
        "episodes": eps.len(),
        "steps": steps,
        "checksum": d.meta.checksum,
        "executed_differs_from_label": noised,
        "actions": names.iter().zip(hist).map(|(n, c)| (n.to_string(), serde_json::Value::from(c))).collect::<serde_json::Map<_, _>>(),
        "overall": group(&|_| true),
        "by_density": Density::ALL.iter().map(|dd| (dd.name().to_string(), group(&|e| e.density() == *dd))).collect::<serde_json::Map<_, _>>(),
        "return": {"mean": mean, "std": std, "min": q(0.0), "p10": q(0.1), "median": q(0.5), "p90": q(0.9), "max": q(1.0),
                   "histogram_bins_of_2": bins},
    });
    if json {
        outln!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    outln!(
        "dataset {}  ({} episodes, {} steps, checksum {})",
        dir.display(),
        eps.len(),
        steps,
        d.meta.checksum.unwrap_or_default()
    );
    outln!(
        "actions (the expert's labels; {noised} steps executed another action, DART ε = {}):",
        d.meta.spec.dart_epsilon
    );
    for (n, c) in names.iter().zip(hist) {
        outln!(
            "  {n:<11} {c:>8}  {:5.1}%",
            100.0 * c as f64 / steps.max(1) as f64
        );
    }
    outln!("expert outcomes:   episodes  success  collision  exit");
    let row = |name: &str, g: &serde_json::Value| {
        outln!(
            "  {name:<14} {:>9} {:>8.3} {:>10.3} {:>5.3}",
            g["episodes"],
            g["success_rate"].as_f64().unwrap_or(f64::NAN),
            g["collision_rate"].as_f64().unwrap_or(f64::NAN),
            g["exit_rate"].as_f64().unwrap_or(f64::NAN)
        )
    };
    row("overall", &v["overall"]);
    for dd in Density::ALL {
        row(dd.name(), &v["by_density"][dd.name()]);
    }
    outln!("return: mean {mean:.2} ± {std:.2}, min {:.2}, p10 {:.2}, median {:.2}, p90 {:.2}, max {:.2}", q(0.0), q(0.1), q(0.5), q(0.9), q(1.0));
    outln!("return histogram (bins of 2): {bins:?}");
    Ok(())
}
