//! The report's figures: Fig. 3 (speed and reward per decision step), the training
//! curves of every learner (from their typed log lines) and the teacher's entropy.

use crate::entropy::EntropyReport;
use crate::error::{read_json, Result, StudyError};
use crate::methods::{EvalFile, GROUPS, METHODS};
use std::fmt::Write as _;
use std::path::Path;
use uwdt_eval::study::step_profile;
use uwdt_eval::EpisodeRecord;
use uwdt_report::{histogram, line_grid, Panel, Series};
use uwdt_train::cql::CqlLogLine;
use uwdt_train::observer::LogLine;
use uwdt_train::sac::SacLogLine;

/// A curve without a band (lo = hi = mean).
fn curve(name: &str, x: Vec<f64>, y: Vec<f64>) -> Series {
    Series {
        name: name.into(),
        x,
        mean: y.clone(),
        lo: y.clone(),
        hi: y,
    }
}

/// Fig. 3: one panel per (speed | reward, group), every method's mean with its band.
pub fn profiles(md: &mut String, fig: &Path, evals: &[Vec<EvalFile>]) -> Result<()> {
    let mut panels = Vec::new();
    for (what, label) in [("speed", "speed [m/s]"), ("reward", "reward")] {
        for (gi, (group, _)) in GROUPS.iter().enumerate() {
            let series = METHODS
                .iter()
                .zip(evals)
                .map(|((m, _), e)| {
                    let eps: Vec<&EpisodeRecord> = e[gi].episodes.iter().collect();
                    let p = if what == "speed" {
                        step_profile(&eps, |s| s.speed)
                    } else {
                        step_profile(&eps, |s| s.reward)
                    };
                    Series {
                        name: m.to_string(),
                        x: p.step.iter().map(|s| *s as f64).collect(),
                        mean: p.mean,
                        lo: p.lo,
                        hi: p.hi,
                    }
                })
                .collect();
            panels.push(Panel {
                title: format!("{what}, {group}"),
                x_label: "decision step".into(),
                y_label: label.into(),
                series,
                y_range: None,
            });
        }
    }
    line_grid(
        &fig.join("fig3_profiles"),
        "Mean speed and reward per decision step (95% CI; an ended episode counts 0)",
        2,
        4,
        &panels,
    )?;
    md.push_str("\n## Fig. 3 — speed and reward profiles\n\n![Fig. 3](figures/fig3_profiles.png)\n\nOne panel per density group; a crashed episode counts as 0 speed and 0 reward after its crash.\n\n");
    Ok(())
}

/// The typed lines of a run's `log.jsonl`.
/// The lines of `root/src/log.jsonl`; none, and `src` noted in `missing`, when the folder
/// kept no log (a network copied into a study folder without its training log).
fn log_lines<T: serde::de::DeserializeOwned>(
    root: &Path,
    src: &str,
    missing: &mut Vec<String>,
) -> Result<Vec<T>> {
    let f = root.join(src).join("log.jsonl");
    if !f.exists() && root.join(src).join("model.safetensors").is_file() {
        missing.push(src.to_string());
        return Ok(Vec::new());
    }
    let text = uwdt_store::read_to_string(&f).map_err(StudyError::io("cannot read", &f))?;
    text.lines()
        .map(|l| uwdt_store::from_json(l).map_err(StudyError::parse("a training log", &f)))
        .collect()
}

/// Loss per epoch of the sequence learners; CQL's loss, SAC's return and temperature per
/// update. A curve with nothing finite yet (SAC before its first finished episode) is
/// left out and named.
pub fn training_curves(md: &mut String, root: &Path, fig: &Path) -> Result<()> {
    let mut curves = Vec::new();
    let mut missing = Vec::new();
    for (label, src) in [
        ("DT", "teacher"),
        ("UWDT", "uwdt"),
        ("BC Transformer", "bc"),
    ] {
        let (mut x, mut tr, mut va) = (Vec::new(), Vec::new(), Vec::new());
        for line in log_lines::<LogLine>(root, src, &mut missing)? {
            if let LogLine::Epoch(e) = line {
                x.push(e.epoch as f64 + 1.0);
                tr.push(e.train_loss);
                va.push(e.validation_loss.unwrap_or(f64::NAN));
            }
        }
        curves.push(Panel {
            title: label.into(),
            x_label: "epoch".into(),
            y_label: "cross-entropy [nats]".into(),
            series: vec![
                curve("training loss", x.clone(), tr),
                curve("validation loss", x, va),
            ],
            y_range: None,
        });
    }
    let cql: Vec<CqlLogLine> = log_lines(root, "cql", &mut missing)?;
    let sac: Vec<SacLogLine> = log_lines(root, "sac", &mut missing)?;
    let points = |xy: &mut dyn Iterator<Item = (usize, f64)>| -> (Vec<f64>, Vec<f64>) {
        xy.map(|(u, v)| (u as f64, v)).unzip()
    };
    for ((x, y), label, title, series) in [
        (
            points(&mut cql.iter().map(|l| (l.updates, l.loss))),
            "loss",
            "CQL (TD + α·conservative)",
            "training loss",
        ),
        (
            points(&mut sac.iter().map(|l| (l.updates, l.recent_return))),
            "return (last 100 episodes)",
            "SAC",
            "episode return",
        ),
        (
            points(&mut sac.iter().map(|l| (l.updates, l.alpha))),
            "α",
            "SAC temperature",
            "temperature α",
        ),
    ] {
        curves.push(Panel {
            title: title.into(),
            x_label: "updates".into(),
            y_label: label.into(),
            series: vec![curve(series, x, y)],
            y_range: None,
        });
    }
    let empty: Vec<String> = curves
        .iter()
        .filter(|p| {
            !p.series
                .iter()
                .any(|s| s.mean.iter().any(|v| v.is_finite()))
        })
        .map(|p| p.title.clone())
        .collect();
    curves.retain(|p| !empty.contains(&p.title));
    md.push_str("## Training curves\n\n");
    if !curves.is_empty() {
        line_grid(
            &fig.join("training_curves"),
            "Training curves",
            curves.len().div_ceil(3),
            3,
            &curves,
        )?;
        md.push_str("![training curves](figures/training_curves.png)\n\n");
    }
    if !missing.is_empty() {
        let _ = writeln!(
            md,
            "Not drawn: the runs {} kept their networks but not their training logs.\n",
            missing
                .iter()
                .map(|m| format!("`{m}`"))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let empty: Vec<String> = empty
        .into_iter()
        .filter(|t| !missing.iter().any(|m| panel_of(m).contains(&t.as_str())))
        .collect();
    if !empty.is_empty() {
        let _ = writeln!(
            md,
            "No finite value logged yet, so not drawn: {}.\n",
            empty.join(", ")
        );
    }
    Ok(())
}

/// The panels a run's log feeds.
fn panel_of(src: &str) -> &'static [&'static str] {
    match src {
        "teacher" => &["DT"],
        "uwdt" => &["UWDT"],
        "bc" => &["BC Transformer"],
        "cql" => &["CQL (TD + α·conservative)"],
        "sac" => &["SAC", "SAC temperature"],
        _ => &[],
    }
}

/// The histogram of the teacher's deployment entropy with H_min and H_max marked.
pub fn teacher_entropy(md: &mut String, root: &Path, fig: &Path) -> Result<()> {
    let ent: EntropyReport = read_json(
        &root.join("teacher").join("entropy.json"),
        "an entropy report",
    )?;
    histogram(
        &fig.join("teacher_entropy"),
        &format!("Teacher entropy over {} greedy episodes", ent.episodes),
        "entropy [nats]",
        &ent.histogram_edges,
        &ent.histogram_counts
            .iter()
            .map(|c| *c as u64)
            .collect::<Vec<_>>(),
        &[("H_min".into(), ent.h_min), ("H_max".into(), ent.h_max)],
    )?;
    let _ = writeln!(md, "## Teacher entropy under deployment\n\n![teacher entropy](figures/teacher_entropy.png)\n\nH_min = {:.4}, H_max = {:.4} nats over {} decisions (the paper: 1.14 / 1.47 for its DT).\n", ent.h_min, ent.h_max, ent.steps);
    Ok(())
}
