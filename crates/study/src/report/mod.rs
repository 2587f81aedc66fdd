//! `report.md` and its figures, from the stages' outputs: the tables (`tables`), the
//! figures (`figures`) and the rendered episodes (`episodes`), in the order a reader
//! meets them; `summary.json` holds the mixed group's summaries.

mod episodes;
mod figures;
mod tables;

use crate::config::{Preset, StudyConfig};
use crate::error::{Result, StudyError};
use crate::methods::{read_eval, EvalFile, GROUPS, METHODS, MIXED};
use crate::stages::Stages;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use uwdt_eval::EvalSummary;
use uwdt_sim::RoadNetwork;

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
            format!(
                "{} at DART ε = {} (`--dart-noise {noise}`, seed {})",
                r.episodes, r.dart_epsilon, r.seed
            )
        })
        .collect();
    s.push_str(&format!(
        " and recovery sets of the same expert, labels the expert's: {} — {total} episodes for DT, UWDT and BC; CQL learns from the first {episodes}.",
        sets.join(", ")
    ));
    s
}

/// The header: what the study is, where it ran, how long each stage took.
fn header(md: &mut String, cfg: &StudyConfig, st: &Stages, threads: usize) {
    let _ = writeln!(md, "# uwdt study report — preset `{:?}`\n", cfg.preset);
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
    let _ = writeln!(
        md,
        "{} evaluation episodes per density group, seeds {}+group, the same for every method.\n",
        cfg.eval_episodes_per_density, cfg.eval_seed
    );
    md.push_str("## Environment\n\n");
    for (k, v) in environment(threads) {
        let _ = writeln!(md, "- {k}: {v}");
    }
    md.push_str("\n## Stages\n\n| stage | wall time [s] | |\n|---|---|---|\n");
    for s in &st.done {
        let _ = writeln!(
            md,
            "| {} | {:.0} | {} |",
            s.name,
            s.seconds,
            if s.reused { "from an earlier run" } else { "" }
        );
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
    let mut md = String::new();
    header(&mut md, cfg, st, threads);
    tables::table_one(&mut md, &evals);
    tables::against_faster(&mut md, &evals)?;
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
    let summary: Vec<EvalSummary> = METHODS
        .iter()
        .zip(&evals)
        .map(|((m, _), e)| EvalSummary::of(m, cfg.eval_seed, None, &e[MIXED].episodes))
        .collect();
    let text = serde_json::to_string_pretty(&summary).map_err(StudyError::json("the summary"))?;
    crate::error::write(&root.join("summary.json"), text.as_bytes())?;
    Ok(report)
}
