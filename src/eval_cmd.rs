//! `uwdt eval`: a policy over many episodes of the scenario, Table I's metrics.

use crate::files;
use crate::options::{check_episodes, load_scenario, thread_pool, ScenarioOpts};
use crate::policies;
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;
use std::sync::Arc;
use uwdt_eval::{evaluate, EvalOptions, EvalSummary, GroupSummary};
use uwdt_sim::RoadNetwork;

#[derive(Args)]
pub struct EvalArgs {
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

pub fn run(a: EvalArgs) -> Result<()> {
    let net = Arc::new(RoadNetwork::roundabout());
    let factory = policies::parse(&a.policy, &a.mcts, &a.dt)?;
    check_episodes(a.episodes)?;
    let scenario = load_scenario(&a.scenario.choice, &net)?;
    for p in [&a.json, &a.episodes_out].into_iter().flatten() {
        files::check_writable(p)?;
    }
    let outputs: Vec<(&str, &std::path::Path)> =
        [("--json", &a.json), ("--episodes-out", &a.episodes_out)]
            .into_iter()
            .filter_map(|(f, p)| p.as_deref().map(|p| (f, p)))
            .collect();
    // every run folder the policy reads (ensemble members too) and the scenario file
    policies::inputs(&a.policy, files::Inputs::new())
        .file("--config", a.scenario.choice.config.as_deref())
        .check(&outputs)?;
    eprintln!(
        "uwdt eval: policy {} | {} episodes | seed {} | density {}",
        factory.name(),
        a.episodes,
        a.seed,
        a.scenario.density.map_or("mixed", |d| d.name())
    );
    eprintln!(
        "scenario config:\n{}",
        toml::to_string(&uwdt_sim::scenario::Named(&scenario))?
    );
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
        if let Some(name) = scenario.name() {
            v["scenario"] = name.name().into();
        }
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

/// The summary as a table on standard output (also `uwdt entropy`'s).
pub fn print_summary(s: &EvalSummary) {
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
