//! `uwdt expert consistency`: how often the expert agrees with itself (docs/expert.md).

use crate::files;
use crate::options::ScenarioOpts;
use crate::policies::MctsOpts;
use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use std::path::PathBuf;
use std::sync::Arc;
use uwdt_expert::consistency::{consistency, Agreement, ConsistencySpec};
use uwdt_expert::relabel::{relabel, report};
use uwdt_policy::EpisodeRecord;
use uwdt_sim::RoadNetwork;

#[derive(Subcommand)]
pub enum ExpertCommand {
    /// Re-plan every state of N expert episodes with M other planner seeds and report how
    /// often the replans agree with the recorded action (overall, by density, by action).
    Consistency(ConsistencyArgs),
    /// The expert's label at every state of recorded episodes (`uwdt eval --episodes-out`):
    /// how often the policy agreed with it, and when it last departed before each crash.
    Relabel(RelabelArgs),
}

#[derive(Args)]
pub struct RelabelArgs {
    /// Episodes as JSON lines, as written by `uwdt eval --episodes-out`.
    #[arg(long)]
    episodes: PathBuf,
    #[command(flatten)]
    mcts: MctsOpts,
    /// The scenario the episodes were played in (as `uwdt eval` took it).
    #[command(flatten)]
    scenario: crate::options::ScenarioChoice,
    /// Write the report as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Also write every state's labels (per episode: action, expert, agrees) as JSON lines.
    #[arg(long)]
    labels_out: Option<PathBuf>,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    threads: Option<usize>,
}

#[derive(Args)]
pub struct ConsistencyArgs {
    /// Expert episodes to play (episode i from scenario seed episode_seed(seed, i)).
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Run seed (the same episodes as `uwdt generate --seed S`).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Re-plans per state, each with another planner seed (1 to 64).
    #[arg(long, default_value_t = 4, value_parser = crate::options::bounded::<1, 64>)]
    replans: usize,
    /// Re-plan on worlds whose background vehicles are moved along their heading by a
    /// uniform draw in ± this many metres (0 = the exact state; 1 = half a grid cell).
    #[arg(long, default_value_t = 0.0)]
    jitter: f64,
    #[command(flatten)]
    mcts: MctsOpts,
    #[command(flatten)]
    scenario: ScenarioOpts,
    /// Write the report as JSON here (key `agreement` overall, and by density and action).
    #[arg(long)]
    json: Option<PathBuf>,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    threads: Option<usize>,
}

pub fn run(c: ExpertCommand) -> Result<()> {
    match c {
        ExpertCommand::Consistency(a) => cmd_consistency(a),
        ExpertCommand::Relabel(a) => cmd_relabel(a),
    }
}

fn cmd_relabel(a: RelabelArgs) -> Result<()> {
    let net = Arc::new(RoadNetwork::roundabout());
    let scenario = crate::options::load_scenario(&a.scenario, &net)?;
    let text = std::fs::read_to_string(&a.episodes)
        .with_context(|| format!("cannot read {}", a.episodes.display()))?;
    let mut episodes: Vec<EpisodeRecord> = Vec::new();
    for (i, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        episodes.push(uwdt_store::from_json(line).map_err(|e| {
            anyhow::anyhow!(
                "{} line {}: not an episode record (as `uwdt eval --episodes-out` writes): {e}",
                a.episodes.display(),
                i + 1
            )
        })?);
    }
    if episodes.is_empty() {
        bail!("{}: no episodes", a.episodes.display());
    }
    for p in [&a.json, &a.labels_out].into_iter().flatten() {
        files::check_writable(p)?;
    }
    let outputs: Vec<(&str, &std::path::Path)> =
        [("--json", &a.json), ("--labels-out", &a.labels_out)]
            .into_iter()
            .filter_map(|(f, p)| p.as_deref().map(|p| (f, p)))
            .collect();
    files::Inputs::new()
        .file("--episodes", Some(&a.episodes))
        .file("--config", a.scenario.config.as_deref())
        .check(&outputs)?;
    let expert = a.mcts.config();
    let pool = crate::options::thread_pool(a.threads)?;
    let bar = uwdt_study::progress::bar(episodes.len() as u64, "episodes");
    let labels = pool
        .install(|| relabel(&expert, &scenario, &net, &episodes, &|| bar.inc(1)))
        .with_context(|| format!("replaying {}", a.episodes.display()))?;
    bar.finish_and_clear();
    let r = report(&episodes, &labels);
    let f = |x: Option<f64>| x.map_or("-".into(), |x| format!("{x:.3}"));
    outln!(
        "{} episodes, {} states: agreement with the expert {:.3} (crashed episodes {}, others {})",
        r.episodes,
        r.states,
        r.agreement,
        f(r.agreement_crashed),
        f(r.agreement_not_crashed)
    );
    for (k, (n, s)) in &r.by_expert_label {
        outln!("  expert label {k:<10} {n:>6} states, policy agreed {s:.3}");
    }
    outln!("crashes by decisions since the policy last departed from the expert:");
    for (k, n) in &r.crashes_by_last_departure {
        outln!("  {k:>5}: {n}");
    }
    outln!("the expert's label at that last departure:");
    for (k, n) in &r.expert_label_at_last_departure {
        outln!("  {k:<10} {n}");
    }
    if let Some(p) = &a.json {
        let text = serde_json::to_string_pretty(&serde_json::json!({
            "episodes_file": a.episodes,
            "expert": expert,
            "report": r,
        }))? + "\n";
        files::write_atomic(p, text.as_bytes())?;
        eprintln!("wrote {}", p.display());
    }
    if let Some(p) = &a.labels_out {
        let mut out = String::new();
        for (e, l) in episodes.iter().zip(&labels) {
            out.push_str(&serde_json::to_string(&serde_json::json!({
                "index": e.index, "seed": e.seed, "labels": l,
            }))?);
            out.push('\n');
        }
        files::write_atomic(p, out.as_bytes())?;
        eprintln!("wrote {}", p.display());
    }
    Ok(())
}

fn cmd_consistency(a: ConsistencyArgs) -> Result<()> {
    let net = Arc::new(RoadNetwork::roundabout());
    if a.scenario.density.is_some() {
        bail!("--density does not apply: the episodes follow the mixed training distribution, and the report splits them by density");
    }
    let scenario = crate::options::load_scenario(&a.scenario.choice, &net)?;
    let expert = a.mcts.config();
    if let Some(p) = &a.json {
        files::check_writable(p)?;
        files::Inputs::new()
            .file("--config", a.scenario.choice.config.as_deref())
            .check(&[("--json", p)])?;
    }
    let spec = ConsistencySpec {
        episodes: a.episodes,
        seed: a.seed,
        replans: a.replans,
        jitter: a.jitter,
    };
    let pool = crate::options::thread_pool(a.threads)?;
    let bar = uwdt_study::progress::bar(a.episodes as u64, "episodes");
    let report = pool.install(|| consistency(&expert, &scenario, &net, &spec, &|| bar.inc(1)))?;
    bar.finish_and_clear();
    let row = |name: &str, g: &Agreement| {
        outln!(
            "{name:<10} {:>7} {:>10.3} {:>10.3} {:>14.3}",
            g.states,
            g.agreement,
            g.exact_agreement,
            g.label_entropy
        );
    };
    outln!(
        "expert consistency: {} episodes, seed {}, {} replans per state, jitter {} m",
        a.episodes,
        a.seed,
        a.replans,
        a.jitter
    );
    outln!(
        "{:<10} {:>7} {:>10} {:>10} {:>14}",
        "group",
        "states",
        "agreement",
        "exact",
        "label entropy"
    );
    row("overall", &report.overall);
    for (k, g) in &report.by_density {
        row(k, g);
    }
    for (k, g) in &report.by_action {
        row(k, g);
    }
    if let Some(p) = &a.json {
        let text = serde_json::to_string_pretty(&report)? + "\n";
        files::write_atomic(p, text.as_bytes())?;
        eprintln!("wrote {}", p.display());
    }
    Ok(())
}
