//! Rendered episodes of the mixed group for every method: the fastest success, the
//! slowest success (the closest call: most yielding) when it is another episode, the
//! first time-out and the first crash.

use crate::config::StudyConfig;
use crate::error::Result;
use crate::methods::{method_policy, EvalFile, METHODS, MIXED};
use std::fmt::Write as _;
use std::path::Path;
use std::sync::Arc;
use uwdt_eval::EpisodeRecord;
use uwdt_sim::RoadNetwork;

pub fn gifs(
    md: &mut String,
    root: &Path,
    fig: &Path,
    cfg: &StudyConfig,
    net: &Arc<RoadNetwork>,
    evals: &[Vec<EvalFile>],
) -> Result<()> {
    md.push_str("## Episodes (mixed group)\n\nThe slowest success is the one that yielded most — the stand-in for the issue's \"near miss\" (episodes do not record gaps between vehicles). A time-out neither crashed nor reached the exit within the episode's duration.\n\n| method | fastest success | slowest success | time-out | crash |\n|---|---|---|---|---|\n");
    for ((m, src), e) in METHODS.iter().zip(evals) {
        let mixed = &e[MIXED].episodes;
        let by_speed =
            |a: &&EpisodeRecord, b: &&EpisodeRecord| a.mean_speed().total_cmp(&b.mean_speed());
        let fastest = mixed.iter().filter(|x| x.success()).max_by(by_speed);
        let slowest = mixed
            .iter()
            .filter(|x| x.success())
            .min_by(by_speed)
            .filter(|s| fastest.is_some_and(|f| f.seed != s.seed));
        let timeout = mixed.iter().find(|x| !x.success() && !x.crashed);
        let crash = mixed.iter().find(|x| x.crashed);
        let factory = method_policy(root, src, &cfg.expert)?;
        let mut cells = Vec::new();
        for (kind, ep) in [
            ("success", fastest),
            ("slow_success", slowest),
            ("timeout", timeout),
            ("crash", crash),
        ] {
            let Some(ep) = ep else {
                cells.push("–".to_string());
                continue;
            };
            let mut policy = factory.build();
            let gif = uwdt_render::render_episode(
                &cfg.scenario,
                net,
                policy.as_mut(),
                ep.seed,
                None,
                &uwdt_render::RenderOptions {
                    scale: 3.0,
                    every_frame: false,
                    title: format!("{m} seed {}", ep.seed),
                },
            )?;
            let name = format!("{src}_{kind}.gif");
            crate::error::write(&fig.join(&name), &gif.bytes)?;
            cells.push(format!("![{m} {kind}](figures/{name})"));
        }
        let _ = writeln!(md, "| {m} | {} |", cells.join(" | "));
    }
    Ok(())
}
