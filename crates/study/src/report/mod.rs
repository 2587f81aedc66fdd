//! `report.md` and its figures, from the stages' outputs: the tables (`tables`), the
//! figures (`figures`) and the rendered episodes (`episodes`), in the order a reader
//! meets them; `summary.json` holds the mixed group's summaries, in the study's scenario
//! and in the others.

mod episodes;
mod figures;
mod percent;
pub(crate) mod seeds;
mod tables;

use crate::config::{Preset, StudyConfig};
use crate::error::{Result, StudyError};
use crate::methods::{cross_scenarios, read_cross, read_eval, EvalFile, GROUPS, METHODS, MIXED};
use crate::stages::Stages;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use uwdt_eval::EvalSummary;
use uwdt_sim::RoadNetwork;

/// `summary.json`: every method's mixed group in the study's scenario, and in each other
/// named scenario (the cross-evaluation).
#[derive(serde::Serialize)]
struct Summary {
    /// The study's scenario, when it is a named one.
    scenario: Option<uwdt_sim::ScenarioName>,
    mixed: Vec<EvalSummary>,
    /// Keyed by scenario name.
    cross: std::collections::BTreeMap<String, Vec<EvalSummary>>,
}

/// The machine and the versions a report was made with.
pub(crate) fn environment(threads: usize) -> Vec<(&'static str, String)> {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find_map(|l| l.strip_prefix("model name"))
                .map(|l| l.trim_start_matches([' ', '\t', ':']).to_string())
        })
        .unwrap_or_else(|| "unknown".into());
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    vec![
        ("uwdt", env!("CARGO_PKG_VERSION").to_string()),
        ("candle-core", env!("UWDT_CANDLE_VERSION").to_string()),
        ("compiler", env!("UWDT_RUSTC_VERSION").to_string()),
        (
            "machine",
            format!(
                "{cpu}, {cores} logical cores, {} {}",
                std::env::consts::OS,
                std::env::consts::ARCH
            ),
        ),
        (
            "worker threads",
            format!("{threads} (results do not depend on it)"),
        ),
    ]
}

/// What the learners were trained on, in a sentence.
pub(crate) fn data_description(
    episodes: usize,
    seed: u64,
    recovery: &[crate::config::RecoverySet],
) -> String {
    let mut s = format!("Data: {episodes} expert episodes (`generate --seed {seed}`)");
    if recovery.is_empty() {
        s.push('.');
        return s;
    }
    let total: usize = episodes + recovery.iter().map(|r| r.episodes).sum::<usize>();
    let sets: Vec<String> = recovery
        .iter()
        .map(|r| {
            let noise = match r.dart_noise {
                uwdt_dataset::DartNoise::Faster => "faster",
                uwdt_dataset::DartNoise::Uniform => "uniform",
                // refused by `check_recovery`; named rather than mislabelled if it ever passes
                uwdt_dataset::DartNoise::Policy => "policy",
            };
            let regime = r
                .scenario
                .map_or(String::new(), |n| format!(" in the `{n}` scenario"));
            if r.dart_epsilon == 0.0 {
                format!("{} clean{regime} (seed {})", r.episodes, r.seed)
            } else {
                format!(
                    "{} at DART ε = {} (`--dart-noise {noise}`, seed {}){regime}",
                    r.episodes, r.dart_epsilon, r.seed
                )
            }
        })
        .collect();
    s.push_str(&format!(
        " and extra sets of the same expert, labels the expert's: {} — {total} episodes for DT, UWDT and BC; CQL learns from the first {episodes}.",
        sets.join(", ")
    ));
    s
}

/// The header: what the study is, where it ran, how long each stage took.
fn header(md: &mut String, cfg: &StudyConfig, st: &Stages, threads: usize) {
    let _ = writeln!(md, "# uwdt study report — preset `{}`\n", cfg.preset.name());
    if cfg.preset == Preset::Quick {
        let _ = writeln!(
            md,
            "**Quick preset**: {} expert episodes and short training ({} epochs at η = {}), so that every table and figure is produced in minutes on a laptop. These are *not* the paper-scale results (`uwdt pipeline --preset paper`).\n",
            cfg.dataset_episodes, cfg.sequence.train.epochs, cfg.sequence.train.learning_rate
        );
    }
    let _ = writeln!(
        md,
        "{}\n",
        data_description(
            cfg.dataset_episodes,
            cfg.dataset_seed,
            &cfg.dataset_recovery
        )
    );
    let scenario = cfg.scenario.name().map_or(
        "a custom scenario (neither `calibrated` nor `tight`)".to_string(),
        |n| format!("the `{n}` scenario (`docs/scenario.md`)"),
    );
    let expert = cfg.expert_eval_episodes();
    let expert = if expert == (cfg.eval_episodes_per_density, cfg.eval_mixed_episodes) {
        String::new()
    } else {
        format!(
            " (the MCTS expert, the costliest to play, the first {} and {} of them)",
            expert.0, expert.1
        )
    };
    let _ = writeln!(
        md,
        "Scenario: {scenario}. {} evaluation episodes per density group and {} in the mixed group (the training distribution), seeds {}+group, the same for every method{expert}.\n",
        cfg.eval_episodes_per_density, cfg.eval_mixed_episodes, cfg.eval_seed
    );
    md.push_str("## Environment\n\n");
    for (k, v) in environment(threads) {
        let _ = writeln!(md, "- {k}: {v}");
    }
    md.push_str("\n## Stages\n\n| stage | wall time [s] | |\n|---|---|---|\n");
    for s in &st.done {
        let _ = writeln!(md, "| {} | {:.0} | {} |", s.name, s.seconds, s.remark());
    }
    let total: f64 = st.done.iter().map(|s| s.seconds).sum();
    let _ = writeln!(
        md,
        "| **all stages** | {total:.0} | {:.1} h |",
        total / 3600.0
    );
    md.push_str("\nThe entropy stage writes `teacher/entropy.json`. Rows that coincide mean the policies chose the same action on every decision of every seed (as sequence models do when they have learned only the expert's most frequent action, FASTER; see `docs/method.md`).\n");
    md.push_str("\nEvery figure is mean ± standard deviation over episodes, then the 95% confidence interval of the mean in brackets (Student t; Wilson for rates). Definitions: `docs/metrics.md`.\n\n");
}

/// Writes `root/report.md`, its figures in `root/figures` and `root/summary.json`;
/// returns the report's path.
pub fn write(
    root: &Path,
    cfg: &StudyConfig,
    st: &Stages,
    net: &Arc<RoadNetwork>,
    threads: usize,
) -> Result<PathBuf> {
    let fig = root.join("figures");
    std::fs::create_dir_all(&fig).map_err(StudyError::io("cannot create", &fig))?;
    // evals[method][group]
    let mut evals: Vec<Vec<EvalFile>> = Vec::new();
    for (_, src) in METHODS {
        evals.push(
            GROUPS
                .iter()
                .map(|(g, _)| read_eval(root, src, g))
                .collect::<Result<_>>()?,
        );
    }
    // cross[scenario][method]: the mixed group played in the other regimes
    let cross_names = cross_scenarios(&cfg.scenario);
    let mut cross: Vec<Vec<EvalFile>> = Vec::new();
    for name in &cross_names {
        cross.push(
            METHODS
                .iter()
                .filter(|(_, src)| *src != "mcts")
                .map(|(_, src)| read_cross(root, *name, src))
                .collect::<Result<_>>()?,
        );
    }
    let mut md = String::new();
    header(&mut md, cfg, st, threads);
    tables::table_one(&mut md, &evals);
    tables::paper_table_one(&mut md, &evals);
    tables::against_faster(&mut md, &evals)?;
    tables::cross_evaluation(&mut md, &cfg.scenario, &evals, &cross_names, &cross)?;
    tables::table_two(&mut md, &evals);
    tables::collision_kinds(&mut md, &evals);
    tables::paired(&mut md, &evals)?;
    figures::profiles(&mut md, &fig, &evals)?;
    figures::training_curves(&mut md, root, &fig)?;
    figures::teacher_entropy(&mut md, root, &fig)?;
    episodes::gifs(&mut md, root, &fig, cfg, net, &evals)?;
    md.push_str("\n## Configuration\n\n```toml\n");
    md.push_str(&cfg.to_toml()?);
    md.push_str("```\n");
    let report = root.join("report.md");
    crate::error::write(&report, md.as_bytes())?;
    let mixed = |files: &mut dyn Iterator<Item = &EvalFile>| -> Vec<EvalSummary> {
        files
            .map(|f| EvalSummary::of(&f.method, f.seed, None, &f.episodes))
            .collect()
    };
    let summary = Summary {
        scenario: cfg.scenario.name(),
        mixed: mixed(&mut evals.iter().map(|e| &e[MIXED])),
        cross: cross_names
            .iter()
            .zip(&cross)
            .map(|(n, files)| (n.name().to_string(), mixed(&mut files.iter())))
            .collect(),
    };
    let text = serde_json::to_string_pretty(&summary).map_err(StudyError::json("the summary"))?;
    crate::error::write(&root.join("summary.json"), text.as_bytes())?;
    Ok(report)
}
