//! The report's tables: Table I per group (with the paper's beside it), Table II, the
//! collisions by kind and the paired UWDT − DT comparison.

use super::percent::{paired_points, wilson_rate};
use crate::error::Result;
use crate::methods::{EvalFile, GROUPS, METHODS, MIXED};
use crate::paper;
use std::fmt::Write as _;
use uwdt_eval::study::paired_difference;
use uwdt_eval::{EpisodeRecord, GroupSummary};

/// mean ± std [CI] of a statistic, scaled.
fn pm(s: Option<uwdt_eval::Stat>, scale: f64, digits: usize) -> String {
    s.map_or("–".into(), |s| {
        format!(
            "{:.d$} ± {:.d$} [{:.d$}, {:.d$}]",
            s.mean * scale,
            s.std * scale,
            s.ci95[0] * scale,
            s.ci95[1] * scale,
            d = digits
        )
    })
}

fn table_one_rows(out: &mut String, rows: &[(&str, GroupSummary)]) {
    out.push_str("| method | n | accumulated reward | average speed [m/s] | episode length [steps] | travel distance [m] | reach-exit rate [%] | collision rate [%] | time-to-exit [s] | halt duration [s] |\n|---|---|---|---|---|---|---|---|---|---|\n");
    for (m, g) in rows {
        let _ = writeln!(
            out,
            "| {m} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            g.episodes,
            pm(g.episode_return, 1.0, 2),
            pm(g.mean_speed, 1.0, 2),
            pm(g.episode_length_steps, 1.0, 2),
            pm(g.travel_distance_m, 1.0, 1),
            wilson_rate(g.exit_rate),
            wilson_rate(g.collision_rate),
            pm(g.time_to_exit_s, 1.0, 2),
            pm(g.halt_duration_s, 1.0, 2),
        );
    }
}

/// Every episode of a method, all groups pooled.
fn pooled(e: &[EvalFile]) -> Vec<&EpisodeRecord> {
    e.iter().flat_map(|f| f.episodes.iter()).collect()
}

/// Table I for each group, then the paper's.
pub fn table_one(md: &mut String, evals: &[Vec<EvalFile>]) {
    for (gi, (group, _)) in GROUPS.iter().enumerate() {
        let title = match *group {
            "mixed" => {
                "mixed (the training distribution, N_interact uniform in {0,…,4})".to_string()
            }
            "low" => "low density (N_interact ∈ {0,1,2})".into(),
            "medium" => "medium density (N_interact = 3)".into(),
            _ => "high density (N_interact = 4)".into(),
        };
        let _ = writeln!(md, "## Table I — {title}\n");
        let rows: Vec<(&str, GroupSummary)> = METHODS
            .iter()
            .zip(evals)
            .map(|((m, _), e)| {
                (
                    *m,
                    GroupSummary::of(&e[gi].episodes.iter().collect::<Vec<_>>()),
                )
            })
            .collect();
        table_one_rows(md, &rows);
        md.push('\n');
    }
}

/// Table I as the paper made it: the first 400 episodes of the mixed group (the training
/// mix; the paper's ± columns imply 400 episodes), in the paper's units, above its rows.
pub fn paper_table_one(md: &mut String, evals: &[Vec<EvalFile>]) {
    let n = paper::TABLE_ONE_EPISODES;
    let _ = writeln!(
        md,
        "## Table I as the paper made it — {n} episodes of the training mix\n\nThe first {n} episodes of the mixed group, in the paper's units (episode length and time-to-exit in decision steps, 22 when the exit is never reached; travel distance as speed × steps, its convention), mean ± standard deviation as the paper prints them. The paper gives no count; its ± columns fit {n} episodes exactly (`docs/metrics.md`).\n\n| method | accumulated reward | average speed [m/s] | episode length | travel distance [m] | reach-exit rate [%] | collision rate [%] | time-to-exit | halt duration [s] |\n|---|---|---|---|---|---|---|---|---|"
    );
    for ((m, _), e) in METHODS.iter().zip(evals) {
        let eps: Vec<&EpisodeRecord> = e[MIXED].episodes.iter().take(n).collect();
        let col = |f: &dyn Fn(&EpisodeRecord) -> f64| {
            let xs: Vec<f64> = eps.iter().map(|e| f(e)).collect();
            uwdt_eval::Stat::of(&xs)
                .map_or("–".into(), |s| format!("{:.2} ± {:.2}", s.mean, s.std))
        };
        let steps = |e: &EpisodeRecord| e.length() as f64;
        let _ = writeln!(
            md,
            "| {m} (n = {}) | {} | {} | {} | {} | {} | {} | {} | {} |",
            eps.len(),
            col(&|e| e.episode_return()),
            col(&|e| e.mean_speed()),
            col(&steps),
            col(&|e| e.mean_speed() * steps(e)),
            col(&|e| 100.0 * f64::from(u8::from(e.arrived))),
            col(&|e| 100.0 * f64::from(u8::from(e.crashed))),
            col(&|e| e.arrival_step.unwrap_or(e.max_steps) as f64),
            col(&|e| e.halt_duration_s),
        );
    }
    md.push_str("\nThe paper's Table I, as printed:\n\n| method | accumulated reward | average speed [m/s] | episode length | travel distance [m] | reach-exit rate [%] | collision rate [%] | time-to-exit | halt duration |\n|---|---|---|---|---|---|---|---|---|\n");
    for r in &paper::TABLE_ONE {
        let _ = writeln!(md, "{}", paper::markdown_row(r));
    }
    md.push('\n');
}

/// Every method's mixed group in the study's scenario and in each other named one, each
/// against the scripted `faster` policy on the same episodes of that scenario.
pub fn cross_evaluation(
    md: &mut String,
    own: &uwdt_sim::ScenarioConfig,
    evals: &[Vec<EvalFile>],
    names: &[uwdt_sim::ScenarioName],
    cross: &[Vec<EvalFile>],
) -> Result<()> {
    let own_name = own
        .name()
        .map_or("this study's".to_string(), |n| format!("`{n}`"));
    // the expert is not cross-evaluated: its other columns are empty
    let mut columns: Vec<(String, Vec<Option<&EvalFile>>)> =
        vec![(own_name, evals.iter().map(|e| Some(&e[MIXED])).collect())];
    for (n, files) in names.iter().zip(cross) {
        columns.push((
            format!("`{n}`"),
            METHODS
                .iter()
                .map(|(m, _)| files.iter().find(|f| f.method == *m))
                .collect(),
        ));
    }
    let fi = METHODS
        .iter()
        .position(|(_, s)| *s == "faster")
        .expect("method");
    md.push_str("## Across regimes — every method played in each scenario (mixed group)\n\nThe methods trained in this study, each played on the mixed group of every scenario (the same seeds in each), beside the scripted `faster` policy on the same episodes: collisions with their Wilson interval, exits, and the paired difference from `faster` in collisions (percentage points; below zero means fewer crashes than `faster`). The MCTS expert, a planner of whatever world it is given, is played in its own scenario only.\n\n| method |");
    for (name, _) in &columns {
        let _ = write!(md, " {name}: collisions [%] | exit [%] | − `faster` (pp) |");
    }
    md.push_str("\n|---|");
    for _ in &columns {
        md.push_str("---|---|---|");
    }
    md.push('\n');
    for (mi, (m, _)) in METHODS.iter().enumerate() {
        let _ = write!(md, "| {m} |");
        for (_, files) in &columns {
            let (Some(own), Some(faster)) = (files[mi], files[fi]) else {
                md.push_str(" – | – | – |");
                continue;
            };
            let eps = &own.episodes;
            let g = GroupSummary::of(&eps.iter().collect::<Vec<_>>());
            // a method that played fewer (the expert) is paired with `faster`'s first episodes,
            // the same seeds (checked by the pairing)
            let theirs = &faster.episodes[..eps.len().min(faster.episodes.len())];
            let d = paired_difference(eps, theirs, |e| f64::from(u8::from(e.crashed)))?;
            let _ = write!(
                md,
                " {} (n = {}) | {:.1} | {} |",
                wilson_rate(g.collision_rate),
                eps.len(),
                g.exit_rate.map_or(f64::NAN, |w| 100.0 * w.mean),
                if mi == fi {
                    "–".to_string()
                } else {
                    paired_points(d)
                }
            );
        }
        md.push('\n');
    }
    md.push('\n');
    Ok(())
}

/// Table II: the entropy of each method's action distribution over testing.
pub fn table_two(md: &mut String, evals: &[Vec<EvalFile>]) {
    md.push_str("## Table II — action-distribution entropy over testing (nats, all groups pooled)\n\n| method | min | max | mean ± std | decisions |\n|---|---|---|---|---|\n");
    for ((m, _), e) in METHODS.iter().zip(evals) {
        match GroupSummary::of(&pooled(e)).action_entropy {
            Some(h) => {
                let _ = writeln!(
                    md,
                    "| {m} | {:.3} | {:.3} | {:.3} ± {:.3} | {} |",
                    h.min, h.max, h.mean, h.std, h.steps
                );
            }
            None => {
                let _ = writeln!(md, "| {m} | – | – | – (no action distribution) | – |");
            }
        }
    }
    md.push_str("\nPaper: DT 1.14 / 1.47 / 1.15 ± 0.02; UWDT 1.14 / 1.34 / 1.15 ± 0.01.\n\n");
}

/// What each method's collisions were (`docs/metrics.md`).
pub fn collision_kinds(md: &mut String, evals: &[Vec<EvalFile>]) {
    md.push_str("## Collisions by kind (all groups pooled)\n\nShare of episodes [%] whose ego collision was into a wreck, into a moving vehicle (ego struck) or by a moving vehicle into the ego; and of episodes with a collision between two background vehicles (`docs/metrics.md`).\n\n| method | episodes | into wreck | ego struck | struck by other | background collision |\n|---|---|---|---|---|---|\n");
    for ((m, _), e) in METHODS.iter().zip(evals) {
        let g = GroupSummary::of(&pooled(e));
        let pct = |w: Option<&uwdt_eval::Wilson>| {
            w.map_or("–".to_string(), |w| format!("{:.1}", 100.0 * w.mean))
        };
        let _ = writeln!(
            md,
            "| {m} | {} | {} | {} | {} | {} |",
            g.episodes,
            pct(g.collision_kinds.get("into_wreck")),
            pct(g.collision_kinds.get("ego_struck")),
            pct(g.collision_kinds.get("struck_by_other")),
            pct(g.background_collision_rate.as_ref())
        );
    }
    md.push('\n');
}

/// Whether the learners learned: each sequence model's mixed-group collision rate, its
/// upper 95 % bound against the scripted `faster` policy's rate on the same episodes, and
/// the paired difference.
pub fn against_faster(md: &mut String, evals: &[Vec<EvalFile>]) -> Result<()> {
    let idx = |src: &str| METHODS.iter().position(|(_, s)| *s == src).expect("method");
    let faster = &evals[idx("faster")][MIXED].episodes;
    let f = GroupSummary::of(&faster.iter().collect::<Vec<_>>());
    let Some(fw) = f.collision_rate else {
        return Ok(());
    };
    let _ = writeln!(
        md,
        "## Do the learners learn? Against the scripted `faster` policy (mixed group)\n\nThe scripted policy that presses FASTER at every step collides in {:.1} % [{:.1}, {:.1}] of these {} episodes. A sequence model that has learned only the expert's most frequent action drives exactly like it. A method beats it when the paired interval of the difference (same episodes) lies below zero.\n\n| method | collisions [95 % CI] | − `faster`, paired (pp) | beats `faster` | SLOWER or lane-change decisions |\n|---|---|---|---|---|",
        100.0 * fw.mean,
        100.0 * fw.ci95[0],
        100.0 * fw.ci95[1],
        faster.len()
    );
    for src in ["bc", "teacher", "uwdt"] {
        let i = idx(src);
        let eps = &evals[i][MIXED].episodes;
        let g = GroupSummary::of(&eps.iter().collect::<Vec<_>>());
        let Some(w) = g.collision_rate else { continue };
        let d = paired_difference(eps, faster, |e| f64::from(u8::from(e.crashed)))?;
        let (mut n, mut other) = (0usize, 0usize);
        for e in eps {
            for s in &e.steps {
                n += 1;
                other += usize::from(!matches!(
                    uwdt_sim::MetaAction::from_id(s.action),
                    Some(uwdt_sim::MetaAction::Faster | uwdt_sim::MetaAction::Idle)
                ));
            }
        }
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {:.1} % |",
            METHODS[i].0,
            wilson_rate(Some(w)),
            paired_points(d),
            if d.ci95[1] < 0.0 { "yes" } else { "no" },
            100.0 * other as f64 / n.max(1) as f64
        );
    }
    md.push('\n');
    Ok(())
}

/// UWDT − DT on the same seeds, per group, with paired intervals.
pub fn paired(md: &mut String, evals: &[Vec<EvalFile>]) -> Result<()> {
    let idx = |name: &str| {
        METHODS
            .iter()
            .position(|(m, _)| *m == name)
            .expect("method")
    };
    let (iu, id) = (idx("UWDT"), idx("DT"));
    md.push_str("## Paired comparison — UWDT − DT on the same seeds\n\nMean per-episode difference with its paired 95% confidence interval (percentage points).\n\n| group | collision rate | reach-exit rate | return |\n|---|---|---|---|\n");
    for (gi, (group, _)) in GROUPS.iter().enumerate() {
        let (u, d) = (&evals[iu][gi].episodes, &evals[id][gi].episodes);
        let c = paired_difference(u, d, |e| f64::from(u8::from(e.crashed)))?;
        let x = paired_difference(u, d, |e| f64::from(u8::from(e.arrived)))?;
        let r = paired_difference(u, d, |e| e.episode_return())?;
        let _ = writeln!(
            md,
            "| {group} | {} | {} | {:+.2} [{:+.2}, {:+.2}] |",
            paired_points(c),
            paired_points(x),
            r.mean,
            r.ci95[0],
            r.ci95[1]
        );
    }
    Ok(())
}
