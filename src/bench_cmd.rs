//! `uwdt bench sim`: decision steps per second of the simulator, with and without the
//! occupancy grid, on one thread and on all threads — optionally side by side with
//! highway-env (`tools/reference/speed.py`) in the same run.

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;
use uwdt_sim::observation::{GridConfig, OccupancyGrid};
use uwdt_sim::scenario::ScenarioConfig;
use uwdt_sim::{MetaAction, RoadNetwork};

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Simulator throughput in decision steps per second.
    Sim(SimArgs),
    /// The MCTS expert's decision latency (single thread).
    Expert(ExpertArgs),
    /// The CNN encoder's convolutions: uwdt's conv2d op vs candle's, forward and backward.
    Conv(ConvArgs),
    /// The Decision Transformer: one training step (B × K) and one decision, optionally
    /// side by side with PyTorch (bench/pytorch_reference.py).
    Train(TrainBenchArgs),
}

#[derive(Args)]
pub struct TrainBenchArgs {
    /// Windows per training step (1 to 4,096).
    #[arg(long, default_value_t = 16, value_parser = crate::options::bounded::<1, 4096>)]
    batch: usize,
    /// Timed training steps (median reported; 1 to 10,000).
    #[arg(long, default_value_t = 20, value_parser = crate::options::bounded::<1, 10_000>)]
    runs: usize,
    /// Print the result as JSON on stdout.
    #[arg(long)]
    json: bool,
    /// Also time the same model and step in PyTorch with this Python (needs torch).
    #[arg(long)]
    reference_python: Option<PathBuf>,
    /// The PyTorch reference script.
    #[arg(long, default_value = "bench/pytorch_reference.py")]
    reference_script: PathBuf,
    /// Threads for both (PyTorch: torch.set_num_threads; 1 to 256).
    #[arg(long, default_value_t = 2, value_parser = crate::options::bounded::<1, 256>)]
    threads: usize,
    /// Alternating rounds (PyTorch, uwdt, PyTorch, uwdt, ...); the ratio reported is the
    /// median of the rounds' ratios (this machine's speed drifts between runs).
    #[arg(long, default_value_t = 4, value_parser = crate::options::bounded::<1, 1000>)]
    rounds: usize,
}

#[derive(Args)]
pub struct ConvArgs {
    /// Images per call (the training step's B × K = 16 × 20 = 320; 1 to 16,384).
    #[arg(long, default_value_t = 320, value_parser = crate::options::bounded::<1, 16_384>)]
    batch: usize,
    /// Timed runs per measurement (median reported; 1 to 10,000).
    #[arg(long, default_value_t = 5, value_parser = crate::options::bounded::<1, 10_000>)]
    runs: usize,
}

#[derive(Args)]
pub struct ExpertArgs {
    /// Decisions to time (along expert episodes of consecutive seeds; 1 to 100,000).
    #[arg(long, default_value_t = 200, value_parser = crate::options::bounded::<1, 100_000>)]
    decisions: usize,
    #[command(flatten)]
    mcts: crate::policies::MctsOpts,
    /// Print the result as JSON on stdout.
    #[arg(long)]
    json: bool,
    /// Also time the same planner in Python over highway-env (tools/reference/mcts_speed.py).
    #[arg(long)]
    reference_python: Option<PathBuf>,
    /// Decisions timed in Python (1 to 10,000).
    #[arg(long, default_value_t = 5, value_parser = crate::options::bounded::<1, 10_000>)]
    reference_decisions: usize,
    /// Folder holding the reference scenario `scenario.py` and `mcts_speed.py` (used with
    /// --reference-python).
    #[arg(long, default_value = "tools/reference")]
    reference_dir: PathBuf,
}

#[derive(Args)]
pub struct SimArgs {
    /// Decision steps per run and configuration (1 to 10,000,000).
    #[arg(long, default_value_t = 20_000, value_parser = crate::options::bounded::<1, 10_000_000>)]
    steps: usize,
    /// Runs per configuration (the median is reported; 1 to 1,000).
    #[arg(long, default_value_t = 5, value_parser = crate::options::bounded::<1, 1000>)]
    runs: usize,
    /// Print the result as JSON on stdout.
    #[arg(long)]
    json: bool,
    /// Also time highway-env with this Python (a venv with highway-env 1.12.1).
    #[arg(long)]
    reference_python: Option<PathBuf>,
    /// Folder holding the reference's `speed.py` and `scenario.py` (used with
    /// --reference-python).
    #[arg(long, default_value = "tools/reference")]
    reference_dir: PathBuf,
}

/// The reference scenario's folder, which a side-by-side run with highway-env needs: it
/// must hold `script` (checked before minutes of timing, not after).
fn reference_dir<'a>(d: &'a Path, script: &str) -> Result<&'a Path> {
    if !(d.join(script).is_file() && d.join("scenario.py").is_file()) {
        bail!(
            "--reference-dir {}: expected {script} and scenario.py there (the repository's tools/reference: run from the repository root, or name the folder)",
            d.display()
        );
    }
    Ok(d)
}

pub fn run(cmd: BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Sim(a) => sim(a),
        BenchCommand::Expert(a) => expert(a),
        BenchCommand::Conv(a) => conv(a),
        BenchCommand::Train(a) => train(a),
    }
}

/// Median ms of one training step and of one decision (full context of K steps).
fn time_ours(batch: usize, runs: usize) -> Result<(f64, f64, usize)> {
    use candle_core::{Device, Tensor};
    use uwdt_nn::{Model, ModelConfig, Steps};
    use uwdt_train::optim::AdamW;
    use uwdt_train::sequence::Batch;
    let cfg = ModelConfig::default();
    let tc = uwdt_train::TrainConfig::default();
    let (k, [c, h, w]) = (cfg.context, cfg.grid);
    let n = batch * k;
    let mut rng = ChaCha20Rng::seed_from_u64(0);
    let states: Vec<f32> = (0..n * c * h * w)
        .map(|_| rng.gen_range(-1.0..1.0))
        .collect();
    let b = Batch {
        states: Tensor::from_vec(states, (n, h, w, c), &Device::Cpu)?,
        slots: (1..=n as u32).collect(),
        steps: Steps {
            b: batch,
            k,
            rtg: (0..n).map(|_| rng.gen_range(0.0..1.0)).collect(),
            action_in: (0..n).map(|_| rng.gen_range(0..5)).collect(),
            timestep: (0..n).map(|i| (i % k) as u32).collect(),
            valid: vec![true; n],
        },
        targets: (0..n).map(|_| rng.gen_range(0..5)).collect(),
    };
    let mut model = Model::new(cfg.clone(), 0)?;
    let mut opt = AdamW::new(tc.betas, tc.adam_eps, tc.weight_decay);
    let weights = vec![1.0f32; n];
    let mut step = || -> Result<f64> {
        let t0 = Instant::now();
        uwdt_train::trainer::train_step(
            &mut model,
            &mut opt,
            &b,
            uwdt_train::trainer::Targets::Labels,
            &weights,
            1e-5,
            tc.grad_clip,
            &mut rng,
        )?;
        Ok(t0.elapsed().as_secs_f64() * 1e3)
    };
    step()?;
    let train_ms = median((0..runs).map(|_| step()).collect::<Result<Vec<_>>>()?);
    let params = model.n_params();
    // a decision with the context full: K − 1 cached steps + the new one
    let settings = uwdt_nn::PlaySettings {
        target_return: 15.0,
        rtg_scale: tc.rtg_scale,
        gamma: tc.gamma,
        sample: false,
    };
    let mut policy =
        uwdt_nn::DtPolicy::new(Arc::new(uwdt_nn::infer::Inference::new(&model)?), settings);
    let grid: Vec<f32> = (0..c * h * w).map(|_| rng.gen_range(-1.0..1.0)).collect();
    for _ in 0..k {
        policy.distribution(&grid)?;
    }
    let mut v = Vec::new();
    for _ in 0..runs * 10 {
        let t0 = Instant::now();
        policy.distribution(&grid)?;
        v.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    Ok((train_ms, median(v), params))
}

fn train(a: TrainBenchArgs) -> Result<()> {
    if a.batch == 0 || a.runs == 0 || a.threads == 0 || a.rounds == 0 {
        bail!("--batch, --runs, --threads and --rounds must be at least 1");
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads)
        .build()?;
    let reference = |label: &str| -> Result<Option<serde_json::Value>> {
        let Some(py) = &a.reference_python else {
            return Ok(None);
        };
        eprintln!("timing PyTorch ({label}) ...");
        let out = std::process::Command::new(py)
            .arg(&a.reference_script)
            .args([
                "--threads",
                &a.threads.to_string(),
                "--batch",
                &a.batch.to_string(),
                "--runs",
                &a.runs.to_string(),
            ])
            .output()
            .with_context(|| {
                format!(
                    "cannot run {} {}",
                    py.display(),
                    a.reference_script.display()
                )
            })?;
        if !out.status.success() {
            bail!(
                "{} failed: {}",
                a.reference_script.display(),
                String::from_utf8_lossy(&out.stderr)
            );
        }
        let text = String::from_utf8_lossy(&out.stdout);
        let line = text.lines().last().unwrap_or("");
        Ok(Some(serde_json::from_str(line).with_context(|| {
            format!("unexpected output of the reference: {text}")
        })?))
    };
    // alternate: reference, ours, reference, ours (the machine's speed drifts)
    let mut rounds = Vec::new();
    for round in 0..a.rounds {
        let r = reference(&format!("round {}", round + 1))?;
        eprintln!("timing uwdt (round {}) ...", round + 1);
        let ours = pool.install(|| time_ours(a.batch, a.runs))?;
        rounds.push((r, ours));
    }
    let train_ms = median(rounds.iter().map(|r| r.1 .0).collect());
    let decision_ms = median(rounds.iter().map(|r| r.1 .1).collect());
    let of =
        |r: &Option<serde_json::Value>, key: &str| r.as_ref().and_then(|v| v.get(key)?.as_f64());
    let ratios = |i: usize, key: &str| -> Vec<f64> {
        rounds
            .iter()
            .filter_map(|r| Some(if i == 0 { r.1 .0 } else { r.1 .1 } / of(&r.0, key)?))
            .collect()
    };
    let (tr, dr) = (ratios(0, "train_step_ms"), ratios(1, "decision_ms"));
    let ref_median = |key: &str| -> Option<f64> {
        let v: Vec<f64> = rounds.iter().filter_map(|r| of(&r.0, key)).collect();
        (!v.is_empty()).then(|| median(v))
    };
    let (rt, rd) = (ref_median("train_step_ms"), ref_median("decision_ms"));
    let (train_ratio, decision_ratio) = (
        (!tr.is_empty()).then(|| median(tr.clone())),
        (!dr.is_empty()).then(|| median(dr.clone())),
    );
    let result = serde_json::json!({
        "batch": a.batch, "context": 20, "threads": a.threads, "runs": a.runs, "rounds": a.rounds,
        "parameters": rounds[0].1 .2,
        "uwdt_train_step_ms": rounds.iter().map(|r| r.1 .0).collect::<Vec<_>>(),
        "uwdt_decision_ms": rounds.iter().map(|r| r.1 .1).collect::<Vec<_>>(),
        "pytorch": rounds.iter().filter_map(|r| r.0.clone()).collect::<Vec<_>>(),
        "train_ratio_per_round": tr,
        "decision_ratio_per_round": dr,
        "train_ratio": train_ratio,
        "decision_ratio": decision_ratio,
    });
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&result)?);
        return Ok(());
    }
    outln!(
        "uwdt bench train: B={} K=20, {} threads, medians of {} steps per round, {} rounds",
        a.batch,
        a.threads,
        a.runs,
        a.rounds
    );
    outln!(
        "{:<28} {:>14} {:>14} {:>10}",
        "",
        "uwdt (ms)",
        "PyTorch (ms)",
        "ratio"
    );
    let fmt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}"));
    outln!(
        "{:<28} {:>14.2} {:>14} {:>10}",
        "training step",
        train_ms,
        fmt(rt),
        fmt(rt.map(|r| train_ms / r))
    );
    outln!(
        "{:<28} {:>14.3} {:>14} {:>10}",
        "decision (B=1, K=20)",
        decision_ms,
        fmt(rd),
        fmt(rd.map(|r| decision_ms / r))
    );
    Ok(())
}

fn conv(a: ConvArgs) -> Result<()> {
    if a.batch == 0 || a.runs == 0 {
        bail!("--batch and --runs must be at least 1");
    }
    let t = uwdt_nn::timing::bench_encoder(a.batch, a.runs)?;
    outln!(
        "uwdt bench conv: 3x3 stride 2 padding 1, batch {}, median of {} runs, ms ({} threads)",
        a.batch,
        a.runs,
        rayon::current_num_threads()
    );
    outln!(
        "{:<22} {:>12} {:>12} {:>14} {:>14}",
        "layer",
        "uwdt fwd",
        "candle fwd",
        "uwdt fwd+bwd",
        "candle fwd+bwd"
    );
    for l in &t {
        outln!(
            "{:<22} {:>12.2} {:>12.2} {:>14.2} {:>14}",
            format!("{:?}->{}", &l.input[1..], l.out_channels),
            l.ours_forward_ms,
            l.candle_forward_ms,
            l.ours_train_ms,
            l.candle_train_ms
                .map_or("fails".to_string(), |v| format!("{v:.2}"))
        );
    }
    // the fused encoder's phases (what a training step spends in the encoder)
    outln!("fused encoder, phases of one training pass (ms):");
    for (name, ms) in uwdt_nn::timing::phase_timings(a.batch, a.runs)? {
        outln!("  {name:<34} {ms:>8.2}");
    }
    Ok(())
}

fn expert(a: ExpertArgs) -> Result<()> {
    if a.reference_python.is_some() {
        reference_dir(&a.reference_dir, "mcts_speed.py")?; // before minutes of timing, not after
    }
    use uwdt_policy::Policy;
    if a.decisions == 0 {
        bail!("--decisions must be at least 1");
    }
    let cfg = a.mcts.config();
    let mut policy = uwdt_expert::MctsPolicy::new(cfg.clone())?;
    let net = Arc::new(RoadNetwork::roundabout());
    let scenario = ScenarioConfig::tight();
    let mut lat = Vec::with_capacity(a.decisions);
    let mut seed = 0u64;
    'episodes: loop {
        let mut world = scenario.sample(&net, seed, None)?.world;
        policy.begin_episode(seed);
        loop {
            let t0 = Instant::now();
            let (action, _) = policy.plan(&world);
            lat.push(t0.elapsed().as_secs_f64());
            if lat.len() == a.decisions {
                break 'episodes;
            }
            if world.step(action).done() {
                break;
            }
        }
        seed += 1;
    }
    let med = median(lat.clone());
    let mut res = serde_json::json!({
        "budget": cfg.budget, "horizon": cfg.horizon, "decisions": a.decisions,
        "median_decision_ms": 1000.0 * med,
        "p90_decision_ms": 1000.0 * { let mut l = lat.clone(); l.sort_by(f64::total_cmp); uwdt_eval::stats::quantile_sorted(&l, 0.9) },
    });
    if let Some(py) = &a.reference_python {
        let script = a.reference_dir.join("mcts_speed.py");
        let out = std::process::Command::new(py)
            .arg(&script)
            .args([
                "--budget",
                &cfg.budget.to_string(),
                "--horizon",
                &cfg.horizon.to_string(),
            ])
            .args([
                "--gamma",
                &cfg.gamma.to_string(),
                "--exploration",
                &cfg.exploration.to_string(),
            ])
            .args([
                "--decisions",
                &a.reference_decisions.to_string(),
                "--reference",
            ])
            .arg(reference_dir(&a.reference_dir, "mcts_speed.py")?)
            .stderr(std::process::Stdio::inherit())
            .output()
            .with_context(|| format!("cannot run {}", py.display()))?;
        if !out.status.success() {
            bail!("{} failed ({})", script.display(), out.status);
        }
        let v: serde_json::Value =
            serde_json::from_slice(&out.stdout).context("mcts_speed.py output is not JSON")?;
        let py_med = v["median_s"]
            .as_f64()
            .context("mcts_speed.py JSON lacks median_s")?;
        res["python_median_decision_ms"] = (1000.0 * py_med).into();
        res["python_decisions"] = v["decisions"].clone();
        res["ratio"] = (py_med / med).into();
    }
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&res)?);
    } else {
        outln!(
            "uwdt bench expert: budget {}, horizon {}, {} decisions, 1 thread",
            cfg.budget,
            cfg.horizon,
            a.decisions
        );
        outln!("  median decision latency   {:>10.3} ms", 1000.0 * med);
        outln!(
            "  p90 decision latency      {:>10.3} ms",
            res["p90_decision_ms"].as_f64().unwrap_or(0.0)
        );
        if let Some(p) = res.get("python_median_decision_ms") {
            outln!(
                "  Python planner (median)   {:>10.1} ms over {} decisions",
                p.as_f64().unwrap_or(0.0),
                res["python_decisions"]
            );
            outln!(
                "  ratio                     {:>10.0}x",
                res["ratio"].as_f64().unwrap_or(0.0)
            );
        }
    }
    Ok(())
}

/// One stream of `steps` random-action decision steps, resetting (untimed) when an
/// episode ends, as `speed.py` does. Returns the timed steps per second.
fn stream(
    net: &Arc<RoadNetwork>,
    cfg: &ScenarioConfig,
    steps: usize,
    seed: u64,
    grid: bool,
) -> f64 {
    let obs = OccupancyGrid::new(GridConfig::default());
    let mut buf = vec![0.0f32; obs.len()];
    let mut rng = ChaCha20Rng::seed_from_u64(seed);
    let mut ep = seed.wrapping_mul(1_000_003);
    let mut world = cfg.sample(net, ep, None).expect("default scenario").world;
    let mut timed = 0.0;
    for _ in 0..steps {
        let a = MetaAction::from_id(rng.gen_range(0..5)).expect("0..5");
        let t0 = Instant::now();
        let r = world.step(a);
        if grid {
            obs.observe_into(&world, &mut buf);
        }
        timed += t0.elapsed().as_secs_f64();
        std::hint::black_box(&buf);
        if r.done() {
            ep += 1;
            world = cfg.sample(net, ep, None).expect("default scenario").world;
        }
    }
    steps as f64 / timed
}

use uwdt_eval::stats::median;

/// Aggregate steps/s of one stream per thread, by wall time (resets included).
fn parallel(
    net: &Arc<RoadNetwork>,
    cfg: &ScenarioConfig,
    steps: usize,
    run: u64,
    grid: bool,
) -> f64 {
    let threads = rayon::current_num_threads();
    let per = steps.div_ceil(threads);
    let t0 = Instant::now();
    (0..threads).into_par_iter().for_each(|k| {
        stream(net, cfg, per, run * 1000 + k as u64, grid);
    });
    (per * threads) as f64 / t0.elapsed().as_secs_f64()
}

fn sim(a: SimArgs) -> Result<()> {
    if a.reference_python.is_some() {
        reference_dir(&a.reference_dir, "speed.py")?; // before minutes of timing, not after
    }
    if a.steps == 0 || a.runs == 0 {
        bail!("--steps and --runs must be at least 1");
    }
    let net = Arc::new(RoadNetwork::roundabout());
    let cfg = ScenarioConfig::tight();
    let threads = rayon::current_num_threads();
    let mut res = serde_json::Map::new();
    let mut runs_json = serde_json::Map::new();
    for (grid, name) in [(true, "grid"), (false, "noobs")] {
        let one: Vec<f64> = (0..a.runs)
            .map(|r| stream(&net, &cfg, a.steps, 7 + r as u64, grid))
            .collect();
        let all: Vec<f64> = (0..a.runs)
            .map(|r| parallel(&net, &cfg, a.steps, 7 + r as u64, grid))
            .collect();
        res.insert(
            format!("{name}_1thread_steps_per_s"),
            median(one.clone()).into(),
        );
        res.insert(
            format!("{name}_all_threads_steps_per_s"),
            median(all.clone()).into(),
        );
        runs_json.insert(format!("{name}_1thread"), serde_json::json!(one));
        runs_json.insert(format!("{name}_all_threads"), serde_json::json!(all));
    }
    res.insert("threads".into(), threads.into());
    res.insert("steps_per_run".into(), a.steps.into());
    res.insert("runs".into(), a.runs.into());
    res.insert("runs_steps_per_s".into(), runs_json.into());
    if let Some(py) = &a.reference_python {
        let out =
            std::env::temp_dir().join(format!("uwdt-hwenv-speed-{}.json", std::process::id()));
        let status = std::process::Command::new(py)
            .arg(reference_dir(&a.reference_dir, "speed.py")?.join("speed.py"))
            .args(["--steps", "200", "--runs", "3", "--out"])
            .arg(&out)
            .stdout(std::process::Stdio::null())
            .status()
            .with_context(|| format!("cannot run {}", py.display()))?;
        if !status.success() {
            bail!("highway-env speed.py failed ({status})");
        }
        let text = std::fs::read_to_string(&out)
            .with_context(|| format!("cannot read {}", out.display()))?;
        let _ = std::fs::remove_file(&out);
        let v: serde_json::Value =
            serde_json::from_str(&text).context("speed.py output is not JSON")?;
        let hw_grid = v["obs"]["grid"]["median_steps_per_s"]
            .as_f64()
            .context("speed.py JSON lacks obs.grid")?;
        let hw_none = v["obs"]["none"]["median_steps_per_s"]
            .as_f64()
            .context("speed.py JSON lacks obs.none")?;
        res.insert("highway_env_grid_steps_per_s".into(), hw_grid.into());
        res.insert("highway_env_noobs_steps_per_s".into(), hw_none.into());
        let g1 = res["grid_1thread_steps_per_s"].as_f64().unwrap_or(0.0);
        let n1 = res["noobs_1thread_steps_per_s"].as_f64().unwrap_or(0.0);
        res.insert("ratio_grid_1thread".into(), (g1 / hw_grid).into());
        res.insert("ratio_noobs_1thread".into(), (n1 / hw_none).into());
    }
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&res)?);
    } else {
        outln!(
            "uwdt bench sim: median of {} runs x {} decision steps ({} threads available)",
            a.runs,
            a.steps,
            threads
        );
        for k in [
            "grid_1thread_steps_per_s",
            "noobs_1thread_steps_per_s",
            "grid_all_threads_steps_per_s",
            "noobs_all_threads_steps_per_s",
        ] {
            outln!("  {:<34} {:>12.0}", k, res[k].as_f64().unwrap_or(0.0));
        }
        if res.contains_key("highway_env_grid_steps_per_s") {
            for k in [
                "highway_env_grid_steps_per_s",
                "highway_env_noobs_steps_per_s",
                "ratio_grid_1thread",
                "ratio_noobs_1thread",
            ] {
                outln!("  {:<34} {:>12.1}", k, res[k].as_f64().unwrap_or(0.0));
            }
        }
    }
    Ok(())
}
