//! The multi-seed study's report (`report.md`, `summary.json`): per-seed rows, the mean
//! over training seeds with an interval across seeds, the paired UWDT − DT difference and
//! what it says, the teachers' entropies. One function per section, as `report::write`.

use super::percent::{interval, paired_points, percent, wilson_rate};
use crate::config::{cell_name, number, SeedsConfig};
use crate::error::{read_json, Result, StudyError};
use crate::methods::{EvalFile, MIXED};
use crate::stages::Stages;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use uwdt_eval::study::paired_difference;
use uwdt_eval::{GroupSummary, Stat, Wilson};
use uwdt_sim::scenario::Density;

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

/// A network's label, its across-seed paired difference from DT and how many seeds it
/// ran on.
type Verdict = (String, Stat, usize);

/// Mean over seeds with Student's t interval across seeds (n − 1 degrees of freedom); the
/// statistic when there are at least two seeds.
fn across(xs: &[f64], signed: bool) -> (String, Option<Stat>) {
    match Stat::of(xs) {
        Some(s) if xs.len() > 1 && s.std == 0.0 => (
            format!("{} (the same on every seed)", percent(s.mean, signed)),
            Some(s),
        ),
        // a rate's interval ends at 0 and 100 % (two seeds give t = 12.7)
        Some(s) if xs.len() > 1 && !signed => (
            interval(s.mean, s.ci95.map(|x| x.clamp(0.0, 1.0)), signed),
            Some(s),
        ),
        Some(s) if xs.len() > 1 => (interval(s.mean, s.ci95, signed), Some(s)),
        Some(s) => (format!("{} (one seed)", percent(s.mean, signed)), None),
        None => ("–".into(), None),
    }
}

/// Writes `root/report.md` and `root/summary.json` from the study's evaluation files;
/// returns the report's path.
pub(crate) fn write(
    root: &Path,
    cfg: &SeedsConfig,
    st: &Stages,
    threads: usize,
) -> Result<PathBuf> {
    let networks = networks(cfg);
    let rows = rows(root, cfg, &networks)?;
    let mut md = String::new();
    header(&mut md, cfg);
    wall_time(&mut md, st, threads);
    let (verdicts, exit_verdicts) = means(&mut md, &networks, &rows);
    by_density(&mut md, &networks, &rows);
    md.push_str("\nThe paper (one run; it gives no episode count, its ± columns fit 400): DT 6.0 % collisions / 94.0 % reach-exit, UWDT 1.25 % / 98.75 %.\n\n");
    what_this_says(&mut md, cfg, &networks, &verdicts, &exit_verdicts);
    per_seed(&mut md, &rows);
    entropies(&mut md, root, cfg)?;
    md.push_str("\n## Configuration\n\n```toml\n");
    md.push_str(&cfg.to_toml()?);
    md.push_str("```\n");
    let report = root.join("report.md");
    crate::error::write(&report, md.as_bytes())?;
    let text = serde_json::to_string_pretty(&rows).map_err(StudyError::json("the summary"))?;
    crate::error::write(&root.join("summary.json"), text.as_bytes())?;
    Ok(report)
}

/// The networks of the report, (folder, label): DT, then every cell of the ablation.
fn networks(cfg: &SeedsConfig) -> Vec<(String, String)> {
    let mut networks: Vec<(String, String)> = vec![("dt".into(), "DT".into())];
    networks.extend(cfg.cells().iter().map(|&(r, w)| {
        (
            cell_name(r, w),
            format!("UWDT r = {}, w_max = {}", number(r), number(w)),
        )
    }));
    networks
}

/// Every trained network's row, seed by seed, paired with its seed's DT.
fn rows(root: &Path, cfg: &SeedsConfig, networks: &[(String, String)]) -> Result<Vec<Row>> {
    let read = |seed: u64, name: &str| -> Result<EvalFile> {
        let f = root
            .join("eval")
            .join(format!("seed-{seed}"))
            .join(name)
            .join("mixed.json");
        read_json(&f, "an evaluation file")
    };
    let mut rows: Vec<Row> = Vec::new();
    for &seed in &cfg.train_seeds {
        let dt = read(seed, "dt")?;
        let trained: Vec<String> = cfg
            .cells_of(seed)
            .iter()
            .map(|&(r, w)| cell_name(r, w))
            .collect();
        for (name, label) in networks {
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
    Ok(rows)
}

/// The title, what was played and how the intervals are made, the data.
fn header(md: &mut String, cfg: &SeedsConfig) {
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
        super::data_description(
            cfg.dataset_episodes,
            cfg.dataset_seed,
            &cfg.dataset_recovery
        )
    );
}

/// Where it ran and how long each stage took.
fn wall_time(md: &mut String, st: &Stages, threads: usize) {
    md.push_str("## Environment and wall time\n\n");
    for (k, v) in super::environment(threads) {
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
    md.push_str("| stage | wall time [s] | |\n|---|---|---|\n");
    for s in &st.done {
        // the line above counts the reused stages; a row names only a partial time
        let note = if s.resumed { s.remark() } else { String::new() };
        let _ = writeln!(md, "| {} | {:.0} | {note} |", s.name, s.seconds);
    }
}

/// The mean over training seeds of every network; returns the across-seed differences
/// from DT (collisions, reach-exit) of the networks trained on more than one seed.
fn means(
    md: &mut String,
    networks: &[(String, String)],
    rows: &[Row],
) -> (Vec<Verdict>, Vec<Verdict>) {
    md.push_str("\n## Mean over training seeds\n\n| network | collisions | reach-exit | success | UWDT − DT collisions (paired, pp) | UWDT − DT reach-exit (paired, pp) |\n|---|---|---|---|---|---|\n");
    let mut verdicts = Vec::new();
    let mut exit_verdicts = Vec::new();
    for (_, label) in networks {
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
    (verdicts, exit_verdicts)
}

/// Collisions within the mixed group's density levels, mean over seeds.
fn by_density(md: &mut String, networks: &[(String, String)], rows: &[Row]) {
    md.push_str("\n### Collisions by density within the mixed group (mean over seeds, %)\n\n| network | low (N_interact ≤ 2) | medium (3) | high (4) |\n|---|---|---|---|\n");
    for (_, label) in networks {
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
}

/// The verdict in words: which cells collide less or more than DT, which reach the exit
/// more or less often, and which ran on one seed only.
fn what_this_says(
    md: &mut String,
    cfg: &SeedsConfig,
    networks: &[(String, String)],
    verdicts: &[Verdict],
    exit_verdicts: &[Verdict],
) {
    md.push_str("### What this says\n\n");
    let (better, worse) = below_above(verdicts);
    let mut seed_counts: Vec<usize> = verdicts.iter().map(|v| v.2).collect();
    seed_counts.dedup();
    let one_seed = networks.len() - 1 - verdicts.len();
    if verdicts.is_empty() {
        md.push_str("With one training seed there is no interval across seeds; see the per-seed paired intervals below.\n");
        return;
    }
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
    let (fewer, more) = below_above(exit_verdicts);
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

/// Every network of every seed, with Wilson intervals and the paired difference from DT.
fn per_seed(md: &mut String, rows: &[Row]) {
    md.push_str("\n## Per seed\n\n| network | seed | collisions | reach-exit | success | mean speed [m/s] | UWDT − DT collisions (paired, pp) | UWDT − DT reach-exit (paired, pp) |\n|---|---|---|---|---|---|---|---|\n");
    let paired = |s: Option<Stat>| s.map_or("–".into(), paired_points);
    let wilson = |k: usize, n: usize| wilson_rate(Wilson::of(k, n));
    for r in rows {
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
}

/// Each seed's teacher's deployment entropy (what its students' weights are made from).
fn entropies(md: &mut String, root: &Path, cfg: &SeedsConfig) -> Result<()> {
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
    Ok(())
}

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
