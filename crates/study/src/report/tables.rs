//! The report's tables: Table I per group (with the paper's beside it), Table II, the
//! collisions by kind and the paired UWDT − DT comparison.

use crate::error::Result;
use crate::methods::{EvalFile, GROUPS, METHODS, MIXED};
use std::fmt::Write as _;
use uwdt_eval::study::paired_difference;
use uwdt_eval::{EpisodeRecord, GroupSummary};

/// The paper's Table I (20 episodes per density, all densities pooled), as printed there.
const PAPER_TABLE_ONE: &str = "| CQL | 12.82 ± 7.55 | 7.67 ± 3.27 | 14.60 ± 7.82 | 111.96 ± 76.64 | 14.00 ± 34.74 | 49.00 ± 50.05 | 21.44 ± 1.62 | 2.48 ± 5.11 |
| SAC | 20.66 ± 1.99 | 10.42 ± 6.61 | 21.71 ± 1.27 | 228.24 ± 145.33 | 60.00 ± 49.05 | 1.50 ± 7.06 | 17.80 ± 3.43 | 6.01 ± 7.76 |
| BC Transformer | 13.63 ± 7.82 | 7.89 ± 0.16 | 15.26 ± 8.06 | 120.47 ± 63.64 | 0.00 ± 0.00 | 41.25 ± 49.29 | 22.00 ± 0.00 | 0.00 ± 0.00 |
| DT | 20.88 ± 4.17 | 15.03 ± 1.73 | 21.02 ± 3.89 | 315.86 ± 68.81 | 94.00 ± 23.78 | 6.00 ± 23.78 | 15.77 ± 1.65 | 0.00 ± 0.00 |
| UWDT | 21.69 ± 2.01 | 15.31 ± 0.79 | 21.79 ± 1.90 | 333.55 ± 33.73 | 98.75 ± 11.12 | 1.25 ± 11.12 | 15.52 ± 0.98 | 0.00 ± 0.00 |
";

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

/// A rate in percent with its Wilson interval.
fn rate(w: Option<uwdt_eval::Wilson>) -> String {
    w.map_or("–".into(), |w| {
        format!(
            "{:.1} [{:.1}, {:.1}]",
            w.mean * 100.0,
            w.ci95[0] * 100.0,
            w.ci95[1] * 100.0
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
            rate(g.exit_rate),
            rate(g.collision_rate),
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
    md.push_str("### The paper's Table I (20 episodes per density, all densities pooled)\n\n| method | accumulated reward | average speed [m/s] | episode length | travel distance [m] | reach-exit rate [%] | collision rate [%] | time-to-exit | halt duration [s] |\n|---|---|---|---|---|---|---|---|---|\n");
    md.push_str(PAPER_TABLE_ONE);
    md.push_str("\nThe paper gives episode length and time-to-exit in decision steps and its travel distance is ≈ speed × steps; see `docs/metrics.md` for the conversions.\n\n");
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
            "| {} | {} | {:+.1} [{:+.1}, {:+.1}] | {} | {:.1} % |",
            METHODS[i].0,
            rate(Some(w)),
            100.0 * d.mean,
            100.0 * d.ci95[0],
            100.0 * d.ci95[1],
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
        let pp = |s: uwdt_eval::Stat| {
            format!(
                "{:+.1} [{:+.1}, {:+.1}]",
                s.mean * 100.0,
                s.ci95[0] * 100.0,
                s.ci95[1] * 100.0
            )
        };
        let _ = writeln!(
            md,
            "| {group} | {} | {} | {:+.2} [{:+.2}, {:+.2}] |",
            pp(c),
            pp(x),
            r.mean,
            r.ci95[0],
            r.ci95[1]
        );
    }
    Ok(())
}
