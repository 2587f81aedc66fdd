//! The teacher's entropy under deployment (eq. 7): it plays greedily, and the entropy of
//! every decision gives the range, the distribution and the episodes' metrics that
//! `RUN/entropy.json` holds ([`EntropyReport`], `uwdt-train`'s) and the UWDT student's
//! weights are made from.

use crate::error::{Result, StudyError};
use std::path::Path;
use std::sync::Arc;
use uwdt_eval::{evaluate, EvalOptions, EvalSummary};
use uwdt_sim::scenario::{Density, ScenarioConfig};
use uwdt_sim::RoadNetwork;
pub use uwdt_train::teacher::EntropyReport;

/// What to play the teacher on.
pub struct EntropyOptions {
    pub episodes: usize,
    pub seed: u64,
    pub density: Option<Density>,
    pub scenario: ScenarioConfig,
}

/// Plays the teacher in `teacher` greedily (in the current thread pool) and measures the
/// entropy of its decisions; the summary is of the same episodes.
pub fn measure(teacher: &Path, o: &EntropyOptions) -> Result<(EntropyReport, EvalSummary)> {
    let net = Arc::new(RoadNetwork::roundabout());
    let run = uwdt_train::open_run(teacher)?;
    // only a sequence model has an action distribution whose entropy weights a student
    if !matches!(run.kind, uwdt_train::RunKind::Sequence(_)) {
        return Err(StudyError::Config(format!(
            "--teacher {}: a {} run, not a DT, UWDT or BC run (only those give an action distribution to measure)",
            teacher.display(),
            run.algorithm().to_uppercase()
        )));
    }
    let factory = run.policy(&uwdt_train::PlayOptions::default())?;
    // the fingerprint of the model played, taken again once played: a report never names
    // weights it did not measure (a teacher resumed meanwhile)
    let model = uwdt_train::teacher::model_fingerprint(teacher)?;
    crate::check_episodes(o.episodes)?;
    eprintln!(
        "uwdt entropy: teacher {} | {} greedy episodes | seed {}",
        teacher.display(),
        o.episodes,
        o.seed
    );
    let opts = EvalOptions {
        episodes: o.episodes,
        seed: o.seed,
        density: o.density,
        scenario: o.scenario.clone(),
    };
    let bar = crate::progress::bar(o.episodes as u64, "episodes");
    let records = evaluate(&opts, &net, factory.as_ref(), &|_| bar.inc(1))?;
    bar.finish_and_clear();
    if uwdt_train::teacher::model_fingerprint(teacher)? != model {
        return Err(StudyError::Config(format!(
            "{} changed while its entropy was measured (a teacher still training?): measure it again once it has finished",
            teacher.join("model.safetensors").display()
        )));
    }
    let mut h: Vec<f64> = records
        .iter()
        .flat_map(|r| r.steps.iter().filter_map(|s| s.entropy))
        .collect();
    if h.is_empty() {
        return Err(StudyError::Config("the teacher made no decision".into()));
    }
    h.sort_by(f64::total_cmp);
    let uwdt_eval::Stat { mean, std, .. } = uwdt_eval::Stat::of(&h).expect("not empty");
    let q = |p: f64| uwdt_eval::stats::quantile_sorted(&h, p);
    let top = 5f64.ln();
    let bins = 50;
    let mut counts = vec![0usize; bins];
    for x in &h {
        counts[((x / top * bins as f64) as usize).min(bins - 1)] += 1;
    }
    let summary = EvalSummary::of(&factory.name(), o.seed, o.density, &records);
    let report = EntropyReport {
        teacher: teacher.to_path_buf(),
        model: Some(model),
        episodes: o.episodes,
        seed: o.seed,
        steps: h.len(),
        h_min: h[0],
        h_max: h[h.len() - 1],
        mean,
        std,
        quantiles: [0.01, 0.05, 0.25, 0.5, 0.75, 0.95, 0.99]
            .iter()
            .map(|p| (*p, q(*p)))
            .collect(),
        histogram_edges: (0..=bins).map(|i| top * i as f64 / bins as f64).collect(),
        histogram_counts: counts,
        summary: serde_json::to_value(&summary).map_err(StudyError::json("the summary"))?,
    };
    Ok((report, summary))
}
