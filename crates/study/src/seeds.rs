//! The multi-seed study (`uwdt seeds`): is UWDT better than DT, over training seeds, and
//! when do the entropy weights matter? One expert dataset; for every training seed a DT
//! (the teacher), its deployment entropy, and a UWDT student for every cell of the
//! weighting's ablation grid (r × w_max); every network played on the same mixed-group
//! episodes. The report gives per-seed rows, the mean over seeds with a confidence
//! interval across seeds, and the paired UWDT − DT difference, seed by seed.
//!
//! Folder layout (stage folders as in the pipeline, so a run resumes and never
//! overwrites): `data/`, `seed-S/teacher/` (+ `entropy.json`), `seed-S/uwdt-rR-wW/`,
//! `eval/seed-S/<network>/mixed.json`, `report.md`, `summary.json`, `seeds.toml`.

use crate::config::{Preset, StudyConfig};
use crate::error::{read_json, Result, StudyError};
use crate::learners::Learner;
use crate::methods::{EvalFile, MIXED};
use crate::pipeline::{
    data_stages, entropy_stage, eval_stage, expert_dataset, sequence_stage, StudyData,
};
use crate::stages::{hash_of, Stages};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use uwdt_eval::study::paired_difference;
use uwdt_eval::{GroupSummary, Stat, Wilson};
use uwdt_expert::MctsConfig;
use uwdt_sim::scenario::{Density, ScenarioConfig, ScenarioName};
use uwdt_sim::RoadNetwork;
use uwdt_train::settings::TrainFile;

/// Everything the multi-seed study is made from (`seeds.toml` beside its report).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SeedsConfig {
    /// The scale it starts from: the pipeline preset whose dataset, training and entropy
    /// settings it takes.
    pub preset: Preset,
    pub expert: MctsConfig,
    pub dataset_episodes: usize,
    pub dataset_seed: u64,
    /// Extra expert datasets with recovery states, as in the pipeline (`study.toml`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub dataset_recovery: Vec<crate::config::RecoverySet>,
    /// DT and UWDT settings; `train.seed` is replaced by each training seed, and the
    /// student's `r` and `w_max` by each cell of the ablation.
    pub sequence: TrainFile,
    /// Training seeds (network initialisation, train / validation split, batch order,
    /// dropout): each gets its own DT and its own students.
    pub train_seeds: Vec<u64>,
    /// The weighting's ablation grid: every `r` (desired largest / smallest weight ratio)
    /// with every `w_max` (the weight ceiling). The paper's cell is r = 1.3, w_max = 1.5.
    pub ratios: Vec<f64>,
    pub ceilings: Vec<f64>,
    /// The training seeds that get every cell of the grid; the others get only its first
    /// cell (`ratios[0]`, `ceilings[0]`: the paper's). Left out: every seed gets every
    /// cell. At paper scale a cell is a 25–45-minute training, so the paper preset runs
    /// the ablation on one seed (docs/method.md, "At paper scale").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ablation_seeds: Option<Vec<u64>>,
    pub entropy_episodes: usize,
    pub entropy_seed: u64,
    /// Mixed-group evaluation episodes per network, on seed `eval_seed + 3` (the
    /// pipeline's mixed group: with the same dataset and settings, seed 0's DT row is the
    /// pipeline's DT).
    pub eval_episodes: usize,
    pub eval_seed: u64,
    /// As in the pipeline's `study.toml`.
    #[serde(
        serialize_with = "uwdt_sim::scenario::serialize_named",
        deserialize_with = "uwdt_sim::scenario::deserialize_named"
    )]
    pub scenario: ScenarioConfig,
}

impl SeedsConfig {
    /// The pipeline preset's settings, three training seeds, the ablation r ∈ {1.3, 2, 4}
    /// × w_max ∈ {1.5, 3}, 500 evaluation episodes.
    pub fn of(preset: Preset, scenario: ScenarioName) -> Self {
        let s = StudyConfig::of(preset, scenario);
        Self {
            preset,
            expert: s.expert,
            dataset_episodes: s.dataset_episodes,
            dataset_seed: s.dataset_seed,
            dataset_recovery: s.dataset_recovery,
            sequence: s.sequence,
            train_seeds: vec![0, 1, 2],
            ratios: vec![1.3, 2.0, 4.0],
            ceilings: vec![1.5, 3.0],
            ablation_seeds: match preset {
                Preset::Paper => Some(vec![0]),
                Preset::Quick => None,
            },
            entropy_episodes: s.entropy_episodes,
            entropy_seed: s.entropy_seed,
            // the committed tight studies played 500; the reports now play 2,000
            eval_episodes: match scenario {
                ScenarioName::Tight => 500,
                ScenarioName::Calibrated => crate::config::DEFAULT_MIXED_EPISODES,
            },
            eval_seed: s.eval_seed,
            scenario: s.scenario,
        }
    }

    pub fn validate(&self) -> Result<()> {
        crate::config::check_common(
            &self.expert,
            &self.sequence,
            self.eval_seed,
            &[
                ("dataset_episodes", self.dataset_episodes),
                ("entropy_episodes", self.entropy_episodes),
                ("eval_episodes", self.eval_episodes),
            ],
        )?;
        crate::config::check_recovery(&self.dataset_recovery, self.dataset_seed)?;
        crate::config::check_scenario(&self.scenario)?;
        let field = |name: &str, what: &str| {
            Err(StudyError::Config(format!(
                "field `{name}`: expected {what}"
            )))
        };
        if self.train_seeds.is_empty() {
            return field("train_seeds", "at least one training seed");
        }
        let mut seeds = self.train_seeds.clone();
        seeds.sort_unstable();
        seeds.dedup();
        if seeds.len() != self.train_seeds.len() {
            return field("train_seeds", "distinct seeds");
        }
        if let Some(a) = &self.ablation_seeds {
            let mut distinct = a.clone();
            distinct.sort_unstable();
            distinct.dedup();
            if a.is_empty() || distinct.len() != a.len() || a.iter().any(|s| !seeds.contains(s)) {
                return field(
                    "ablation_seeds",
                    "distinct seeds out of `train_seeds` (at least one; leave the field out \
                     for every seed)",
                );
            }
        }
        for (name, xs) in [("ratios", &self.ratios), ("ceilings", &self.ceilings)] {
            if xs.is_empty() || xs.iter().any(|x| !(x.is_finite() && *x > 1.0)) {
                return field(name, "a non-empty list of numbers above 1");
            }
            let mut names: Vec<String> = xs.iter().map(|x| number(*x)).collect();
            names.sort();
            names.dedup();
            if names.len() != xs.len() {
                return field(name, "distinct values");
            }
        }
        Ok(())
    }

    pub fn to_toml(&self) -> Result<String> {
        toml::to_string(self).map_err(StudyError::toml("the multi-seed study configuration"))
    }

    /// The ablation's cells, in report order (r outer, w_max inner).
    fn cells(&self) -> Vec<(f64, f64)> {
        self.ratios
            .iter()
            .flat_map(|r| self.ceilings.iter().map(move |w| (*r, *w)))
            .collect()
    }

    /// The cells that training seed `seed` gets: all of them, or only the first when
    /// `ablation_seeds` leaves it out.
    fn cells_of(&self, seed: u64) -> Vec<(f64, f64)> {
        let mut cells = self.cells();
        if self
            .ablation_seeds
            .as_ref()
            .is_some_and(|a| !a.contains(&seed))
        {
            cells.truncate(1);
        }
        cells
    }

    /// How many trainings the study makes (DT and students, every seed).
    fn trainings(&self) -> usize {
        self.train_seeds
            .iter()
            .map(|&s| 1 + self.cells_of(s).len())
            .sum()
    }
}

/// A number as a folder name and label (shortest form: 1.3, 2, 4).
fn number(x: f64) -> String {
    format!("{x}")
}

fn cell_name(r: f64, w: f64) -> String {
    format!("uwdt-r{}-w{}", number(r), number(w))
}

/// The files the multi-seed study writes at its folder's top, last: its description,
/// report and summary.
pub const OUTPUTS: [&str; 3] = ["seeds.toml", "report.md", "summary.json"];

/// Runs (or resumes) the multi-seed study in `root`; returns the report's path.
pub fn run(cfg: &SeedsConfig, root: &Path) -> Result<PathBuf> {
    let t_all = std::time::Instant::now();
    cfg.validate()?;
    // before anything is made: another command's folder is refused as it is
    let mut st = Stages::open(root, &OUTPUTS, &[])?;
    std::fs::create_dir_all(root).map_err(StudyError::io("cannot create", root))?;
    let threads = rayon::current_num_threads();
    let text = cfg.to_toml()?;
    eprintln!(
        "uwdt seeds: {} training seeds, {} trainings (DT + UWDT cells; {} cells on seeds {:?}) into {} | {} threads",
        cfg.train_seeds.len(),
        cfg.trainings(),
        cfg.cells().len(),
        cfg.ablation_seeds.as_ref().unwrap_or(&cfg.train_seeds),
        root.display(),
        threads
    );
    let net = Arc::new(RoadNetwork::roundabout());
    cfg.scenario.validate(&net)?;
    let spec = expert_dataset(
        cfg.dataset_seed,
        cfg.dataset_episodes,
        &cfg.scenario,
        &cfg.expert,
    );
    let StudyData {
        main: data,
        also,
        h_data,
        ..
    } = data_stages(&mut st, &spec, &cfg.dataset_recovery, &net)?;
    let eval = |st: &mut Stages, seed: u64, name: &str, label: &str, run: &Path, h: &str| {
        let h_eval = hash_of(&(
            "eval-mixed",
            h,
            cfg.eval_episodes,
            cfg.eval_seed,
            &cfg.scenario,
        ));
        let factory = || -> Result<Box<dyn uwdt_policy::PolicyFactory>> {
            Ok(uwdt_train::open_run(run)?.policy(&uwdt_train::PlayOptions::default())?)
        };
        eval_stage(
            st,
            &format!("eval/seed-{seed}/{name}"),
            &h_eval,
            label,
            factory,
            &crate::pipeline::mixed_group(cfg.eval_episodes),
            cfg.eval_seed,
            &cfg.scenario,
            &net,
        )
    };
    for &seed in &cfg.train_seeds {
        let mut file = cfg.sequence.clone();
        file.train.seed = seed;
        // the pipeline's teacher hash: seed 0 with the pipeline's settings is its DT
        let h_teacher = hash_of(&("dt", &h_data, &file));
        let teacher = sequence_stage(
            &mut st,
            &format!("seed-{seed}/teacher"),
            &h_teacher,
            &Learner::Dt,
            &file,
            &data,
            &also,
        )?;
        eval(&mut st, seed, "dt", "DT", &teacher, &h_teacher)?;
        let h_entropy = entropy_stage(
            &mut st,
            &format!("seed-{seed}/entropy"),
            &teacher,
            &h_teacher,
            cfg.entropy_episodes,
            cfg.entropy_seed,
            &cfg.scenario,
        )?;
        for (r, w) in cfg.cells_of(seed) {
            let mut f = file.clone();
            f.student.r = r;
            f.student.w_max = w;
            let name = cell_name(r, w);
            let h = hash_of(&("uwdt", &h_entropy, &f));
            let student = Learner::Uwdt {
                teacher: teacher.clone(),
            };
            let dir = sequence_stage(
                &mut st,
                &format!("seed-{seed}/{name}"),
                &h,
                &student,
                &f,
                &data,
                &also,
            )?;
            eval(
                &mut st,
                seed,
                &name,
                &format!("UWDT r = {}, w_max = {}", number(r), number(w)),
                &dir,
                &h,
            )?;
        }
    }
    // with the report (as the pipeline's study.toml): a refused run replaces nothing
    crate::error::write(&root.join("seeds.toml"), text.as_bytes())?;
    let report = write_report(root, cfg, &st, threads)?;
    eprintln!(
        "uwdt seeds finished in {:.0} s: {}",
        t_all.elapsed().as_secs_f64(),
        report.display()
    );
    Ok(report)
}

/// One network's mixed-group outcome.
#[derive(Serialize)]
struct Row {
    network: String,
    seed: u64,
    episodes: usize,
    collisions: usize,
    exits: usize,
    successes: usize,
    collision_rate: f64,
    exit_rate: f64,
    success_rate: f64,
    mean_speed: Option<f64>,
    /// Collision rate within the mixed group's low, medium and high density episodes.
    collision_by_density: [Option<f64>; 3],
    /// UWDT − DT of the same seed on the same episodes, paired by episode (None for DT).
    paired_collision: Option<Stat>,
    paired_exit: Option<Stat>,
}

/// A fraction in per cent (signed with `+` when `signed`).
fn value(x: f64, signed: bool) -> String {
    if signed {
        format!("{:+.1}", 100.0 * x)
    } else {
        format!("{:.1}", 100.0 * x)
    }
}

/// `mean [lo, hi]` in per cent.
fn pct(mean: f64, ci: [f64; 2], signed: bool) -> String {
    format!(
        "{} [{}, {}]",
        value(mean, signed),
        value(ci[0], signed),
        value(ci[1], signed)
    )
}

/// Mean over seeds with Student's t interval across seeds (n − 1 degrees of freedom); the
/// statistic when there are at least two seeds.
fn across(xs: &[f64], signed: bool) -> (String, Option<Stat>) {
    match Stat::of(xs) {
        Some(s) if xs.len() > 1 && s.std == 0.0 => (
            format!("{} (the same on every seed)", value(s.mean, signed)),
            Some(s),
        ),
        // a rate's interval ends at 0 and 100 % (two seeds give t = 12.7)
        Some(s) if xs.len() > 1 && !signed => (
            pct(s.mean, s.ci95.map(|x| x.clamp(0.0, 1.0)), signed),
            Some(s),
        ),
        Some(s) if xs.len() > 1 => (pct(s.mean, s.ci95, signed), Some(s)),
        Some(s) => (format!("{} (one seed)", value(s.mean, signed)), None),
        None => ("–".into(), None),
    }
}

fn wilson(k: usize, n: usize) -> String {
    Wilson::of(k, n).map_or("–".into(), |w| pct(w.mean, w.ci95, false))
}

fn write_report(root: &Path, cfg: &SeedsConfig, st: &Stages, threads: usize) -> Result<PathBuf> {
    let read = |seed: u64, name: &str| -> Result<EvalFile> {
        let f = root
            .join("eval")
            .join(format!("seed-{seed}"))
            .join(name)
            .join("mixed.json");
        read_json(&f, "an evaluation file")
    };
    let cells = cfg.cells();
    let mut networks: Vec<(String, String)> = vec![("dt".into(), "DT".into())];
    networks.extend(cells.iter().map(|&(r, w)| {
        (
            cell_name(r, w),
            format!("UWDT r = {}, w_max = {}", number(r), number(w)),
        )
    }));
    let mut rows: Vec<Row> = Vec::new();
    for &seed in &cfg.train_seeds {
        let dt = read(seed, "dt")?;
        let trained: Vec<String> = cfg
            .cells_of(seed)
            .iter()
            .map(|&(r, w)| cell_name(r, w))
            .collect();
        for (name, label) in &networks {
            if name != "dt" && !trained.contains(name) {
                continue;
            }
            let e = if name == "dt" {
                None
            } else {
                Some(read(seed, name)?)
            };
            let eps = &e.as_ref().unwrap_or(&dt).episodes;
            let g = GroupSummary::of(&eps.iter().collect::<Vec<_>>());
            let n = eps.len();
            let count =
                |f: fn(&uwdt_eval::EpisodeRecord) -> bool| eps.iter().filter(|x| f(x)).count();
            let (collisions, exits, successes) = (
                count(|x| x.crashed),
                count(|x| x.arrived),
                count(|x| x.success()),
            );
            let rate = |k: usize| k as f64 / n as f64;
            let by_density = Density::ALL.map(|d| {
                let of: Vec<_> = eps.iter().filter(|x| x.density == d).collect();
                (!of.is_empty())
                    .then(|| of.iter().filter(|x| x.crashed).count() as f64 / of.len() as f64)
            });
            let pair = |e: &EvalFile, f: fn(&uwdt_eval::EpisodeRecord) -> f64| {
                paired_difference(&e.episodes, &dt.episodes, f).map_err(|err| {
                    StudyError::Config(format!(
                        "cannot pair eval/seed-{seed}/{name} with eval/seed-{seed}/dt in {}: {err}",
                        root.display()
                    ))
                })
            };
            let (pc, px) = match &e {
                Some(e) => (
                    Some(pair(e, |x| f64::from(u8::from(x.crashed)))?),
                    Some(pair(e, |x| f64::from(u8::from(x.arrived)))?),
                ),
                None => (None, None),
            };
            rows.push(Row {
                network: label.clone(),
                seed,
                episodes: n,
                collisions,
                exits,
                successes,
                collision_rate: rate(collisions),
                exit_rate: rate(exits),
                success_rate: rate(successes),
                mean_speed: g.mean_speed.map(|s| s.mean),
                collision_by_density: by_density,
                paired_collision: pc,
                paired_exit: px,
            });
        }
    }
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# uwdt multi-seed study — UWDT against DT, and the weighting's ablation\n\nPreset `{}` ({} expert episodes); training seeds {:?}; every network played on the same {} mixed-group episodes (seed {}). Rates in per cent; [95 % interval]: Wilson for one network's rate, paired by episode for one seed's difference, Student t across seeds for a mean over seeds (a rate's interval cut at 0 and 100). Every seed plays the same episodes, so an interval across seeds measures how much training seeds differ on these episodes; it leaves out the episodes' own sampling noise (each seed's Wilson interval, per seed below).\n",
        cfg.preset.name(),
        cfg.dataset_episodes,
        cfg.train_seeds,
        cfg.eval_episodes,
        cfg.eval_seed + MIXED as u64
    );
    let _ = writeln!(
        md,
        "{}\n",
        crate::report::data_description(
            cfg.dataset_episodes,
            cfg.dataset_seed,
            &cfg.dataset_recovery
        )
    );
    md.push_str("## Environment and wall time\n\n");
    for (k, v) in crate::report::environment(threads) {
        let _ = writeln!(md, "- {k}: {v}");
    }
    let total: f64 = st.done.iter().map(|s| s.seconds).sum();
    let reused = st.done.iter().filter(|s| s.reused).count();
    let _ = writeln!(
        md,
        "- wall time of all {} stages: {total:.0} s ({:.1} h){}\n",
        st.done.len(),
        total / 3600.0,
        if reused > 0 {
            format!(", {reused} of them from an earlier run (their recorded times)")
        } else {
            String::new()
        }
    );
    md.push_str("| stage | wall time [s] |\n|---|---|\n");
    for s in &st.done {
        let _ = writeln!(md, "| {} | {:.0} |", s.name, s.seconds);
    }
    md.push_str("\n## Mean over training seeds\n\n| network | collisions | reach-exit | success | UWDT − DT collisions (paired, pp) | UWDT − DT reach-exit (paired, pp) |\n|---|---|---|---|---|---|\n");
    let mut verdicts = Vec::new();
    let mut exit_verdicts = Vec::new();
    for (_, label) in &networks {
        let of = |f: fn(&Row) -> Option<f64>| -> Vec<f64> {
            rows.iter()
                .filter(|r| &r.network == label)
                .filter_map(f)
                .collect()
        };
        let (dc, dcs) = across(&of(|r| r.paired_collision.map(|s| s.mean)), true);
        let (dx, dxs) = across(&of(|r| r.paired_exit.map(|s| s.mean)), true);
        let _ = writeln!(
            md,
            "| {label} | {} | {} | {} | {dc} | {dx} |",
            across(&of(|r| Some(r.collision_rate)), false).0,
            across(&of(|r| Some(r.exit_rate)), false).0,
            across(&of(|r| Some(r.success_rate)), false).0,
        );
        let seeds = rows.iter().filter(|r| &r.network == label).count();
        if let Some(s) = dcs {
            verdicts.push((label.clone(), s, seeds));
        }
        if let Some(s) = dxs {
            exit_verdicts.push((label.clone(), s, seeds));
        }
    }
    md.push_str("\n### Collisions by density within the mixed group (mean over seeds, %)\n\n| network | low (N_interact ≤ 2) | medium (3) | high (4) |\n|---|---|---|---|\n");
    for (_, label) in &networks {
        let cell = |d: usize| {
            let xs: Vec<f64> = rows
                .iter()
                .filter(|r| &r.network == label)
                .filter_map(|r| r.collision_by_density[d])
                .collect();
            across(&xs, false).0
        };
        let _ = writeln!(md, "| {label} | {} | {} | {} |", cell(0), cell(1), cell(2));
    }
    md.push_str("\nThe paper (one run, 80 episodes): DT 6.0 % collisions / 94.0 % reach-exit, UWDT 1.25 % / 98.75 %.\n\n");
    md.push_str("### What this says\n\n");
    let (better, worse) = below_above(&verdicts);
    let mut seed_counts: Vec<usize> = verdicts.iter().map(|v| v.2).collect();
    seed_counts.dedup();
    let one_seed = networks.len() - 1 - verdicts.len();
    if verdicts.is_empty() {
        md.push_str("With one training seed there is no interval across seeds; see the per-seed paired intervals below.\n");
    } else {
        let _ = writeln!(
            md,
            "Of the {} UWDT cell{} trained on more than one seed, {} collide less than DT (the across-seed interval of the paired difference below zero){}, {} collide more (above zero){}, and for {} the interval spans zero: not distinguishable from DT at {} seeds (which does not rule out an effect as large as the interval's ends).",
            verdicts.len(),
            if verdicts.len() == 1 { "" } else { "s" },
            better.len(),
            list(&better),
            worse.len(),
            list(&worse),
            verdicts.len() - better.len() - worse.len(),
            seed_counts
                .iter()
                .map(|n| n.to_string())
                .collect::<Vec<_>>()
                .join(" / ")
        );
        // a student can trade exits for caution: the exit rate gets its own verdict
        let (fewer, more) = below_above(&exit_verdicts);
        let _ = writeln!(
            md,
            "\nOn reach-exit, {} reach the exit more often than DT (the interval above zero){}, {} less often (below zero){}, and for {} the interval spans zero.",
            more.len(),
            list(&more),
            fewer.len(),
            list(&fewer),
            exit_verdicts.len() - more.len() - fewer.len(),
        );
        if one_seed > 0 {
            let _ = writeln!(
                md,
                "\n{one_seed} more {} of the ablation ran on training seed {:?} only: per seed below, the paired interval compares each with that seed's DT on the same episodes, but no interval across seeds is measured for {}.",
                if one_seed == 1 { "cell" } else { "cells" },
                cfg.ablation_seeds.as_deref().unwrap_or(&[]),
                if one_seed == 1 { "it" } else { "them" },
            );
        }
    }
    md.push_str("\n## Per seed\n\n| network | seed | collisions | reach-exit | success | mean speed [m/s] | UWDT − DT collisions (paired, pp) | UWDT − DT reach-exit (paired, pp) |\n|---|---|---|---|---|---|---|---|\n");
    let paired = |s: Option<Stat>| s.map_or("–".into(), |s| pct(s.mean, s.ci95, true));
    for r in &rows {
        let n = r.episodes;
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | {} | {} |",
            r.network,
            r.seed,
            wilson(r.collisions, n),
            wilson(r.exits, n),
            wilson(r.successes, n),
            r.mean_speed.map_or("–".into(), |v| format!("{v:.2}")),
            paired(r.paired_collision),
            paired(r.paired_exit),
        );
    }
    md.push_str("\n## Teachers' deployment entropy\n\n| seed | H_min | H_max | mean ± std (nats) |\n|---|---|---|---|\n");
    for &seed in &cfg.train_seeds {
        let f = root
            .join(format!("seed-{seed}"))
            .join("teacher")
            .join("entropy.json");
        let e: crate::entropy::EntropyReport = read_json(&f, "an entropy report")?;
        let _ = writeln!(
            md,
            "| {seed} | {:.3} | {:.3} | {:.3} ± {:.3} |",
            e.h_min, e.h_max, e.mean, e.std
        );
    }
    md.push_str("\n## Configuration\n\n```toml\n");
    md.push_str(&cfg.to_toml()?);
    md.push_str("```\n");
    let report = root.join("report.md");
    crate::error::write(&report, md.as_bytes())?;
    let text = serde_json::to_string_pretty(&rows).map_err(StudyError::json("the summary"))?;
    crate::error::write(&root.join("summary.json"), text.as_bytes())?;
    Ok(report)
}

type Verdict = (String, Stat, usize);

/// The cells whose across-seed interval lies wholly below zero, and those wholly above it.
fn below_above(vs: &[Verdict]) -> (Vec<&Verdict>, Vec<&Verdict>) {
    let below = vs.iter().filter(|(_, s, _)| s.ci95[1] < 0.0).collect();
    let above = vs.iter().filter(|(_, s, _)| s.ci95[0] > 0.0).collect();
    (below, above)
}

fn list(xs: &[&Verdict]) -> String {
    if xs.is_empty() {
        return String::new();
    }
    let items: Vec<String> = xs
        .iter()
        .map(|(l, s, _)| format!("{l}: {:+.1} pp", 100.0 * s.mean))
        .collect();
    format!(" ({})", items.join("; "))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_grid_is_the_issues_ablation() {
        let c = SeedsConfig::of(Preset::Paper, ScenarioName::Tight);
        c.validate().unwrap();
        assert_eq!(c.train_seeds.len(), 3);
        let names: Vec<String> = c.cells().iter().map(|&(r, w)| cell_name(r, w)).collect();
        assert_eq!(
            names,
            [
                "uwdt-r1.3-w1.5",
                "uwdt-r1.3-w3",
                "uwdt-r2-w1.5",
                "uwdt-r2-w3",
                "uwdt-r4-w1.5",
                "uwdt-r4-w3"
            ]
        );
    }

    /// The paper preset runs the ablation on seed 0 only: 3 DTs, 3 paper-cell students and
    /// the other five cells once (11 trainings, not 21).
    #[test]
    fn only_the_ablation_seeds_get_every_cell() {
        let c = SeedsConfig::of(Preset::Paper, ScenarioName::Tight);
        assert_eq!(c.cells_of(0).len(), 6);
        assert_eq!(c.cells_of(1), vec![(1.3, 1.5)]);
        assert_eq!(c.trainings(), 11);
        let mut q = SeedsConfig::of(Preset::Quick, ScenarioName::Tight);
        assert_eq!(q.trainings(), 21);
        q.ablation_seeds = Some(vec![3]);
        let e = q.validate().unwrap_err().to_string();
        assert!(e.contains("`ablation_seeds`"), "{e}");
        q.ablation_seeds = Some(vec![]);
        assert!(q.validate().is_err());
    }

    #[test]
    fn bad_grids_name_their_field() {
        let mut c = SeedsConfig::of(Preset::Quick, ScenarioName::Tight);
        c.ratios = vec![1.3, 0.5];
        assert!(c.validate().unwrap_err().to_string().contains("`ratios`"));
        let mut c = SeedsConfig::of(Preset::Quick, ScenarioName::Tight);
        c.train_seeds = vec![1, 1];
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("`train_seeds`"));
        let mut c = SeedsConfig::of(Preset::Quick, ScenarioName::Tight);
        c.ceilings = vec![];
        assert!(c.validate().unwrap_err().to_string().contains("`ceilings`"));
    }

    #[test]
    fn verdicts_sort_by_where_their_interval_lies() {
        let v = |name: &str, xs: &[f64]| (name.to_string(), Stat::of(xs).unwrap(), xs.len());
        let vs = [
            v("less", &[-0.03, -0.031, -0.029]),
            v("spans", &[-0.05, 0.0, 0.04]),
            v("more", &[0.02, 0.021, 0.019]),
        ];
        let (below, above) = below_above(&vs);
        assert_eq!(
            below.iter().map(|v| v.0.as_str()).collect::<Vec<_>>(),
            ["less"]
        );
        assert_eq!(
            above.iter().map(|v| v.0.as_str()).collect::<Vec<_>>(),
            ["more"]
        );
        assert_eq!(list(&below), " (less: -3.0 pp)");
    }

    #[test]
    fn a_mean_over_one_seed_says_so() {
        assert_eq!(across(&[0.25], false).0, "25.0 (one seed)");
        assert!(across(&[0.2, 0.3], false).0.starts_with("25.0 ["));
        assert_eq!(across(&[0.0, 0.9], false).0, "45.0 [0.0, 100.0]");
        assert!(across(&[-0.2, 0.7], true).0.starts_with("+25.0 [-"));
        assert_eq!(
            across(&[0.2, 0.2], true).0,
            "+20.0 (the same on every seed)"
        );
    }
}
