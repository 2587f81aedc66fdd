//! # uwdt-eval — what policies score
//!
//! Parallel evaluation of any policy over seeds ([`evaluate`]), the paper's Table I metrics
//! ([`metrics`]) and their statistics with confidence intervals ([`stats`]). Episode `i` of
//! a run with seed `S` always uses scenario seed `episode_seed(S, i)`, so results do not
//! depend on the thread count.

pub mod metrics;
pub mod stats;
pub mod study;

pub use metrics::{EvalSummary, GroupSummary};
pub use stats::{Stat, Wilson};
pub use uwdt_policy::{
    episode_seed, run_episode, Decision, EpisodeRecord, Policy, PolicyFactory, ScriptedKind,
    ScriptedPolicy, StepRecord,
};

use rayon::prelude::*;
use std::sync::Arc;
use uwdt_sim::scenario::{Density, ScenarioConfig, ScenarioError};
use uwdt_sim::RoadNetwork;

/// What to evaluate.
#[derive(Clone, Debug)]
pub struct EvalOptions {
    pub episodes: usize,
    pub seed: u64,
    pub density: Option<Density>,
    pub scenario: ScenarioConfig,
}

/// Runs `episodes` episodes in parallel (rayon); the records come back in episode order
/// and do not depend on the number of threads. `on_done` is called after each episode.
pub fn evaluate(
    opts: &EvalOptions,
    net: &Arc<RoadNetwork>,
    factory: &dyn PolicyFactory,
    on_done: &(dyn Fn(&EpisodeRecord) + Sync),
) -> Result<Vec<EpisodeRecord>, ScenarioError> {
    opts.scenario.validate(net)?;
    (0..opts.episodes)
        .into_par_iter()
        .map_init(
            || factory.build(),
            |policy, i| {
                let r = run_episode(
                    &opts.scenario,
                    net,
                    policy.as_mut(),
                    i,
                    episode_seed(opts.seed, i),
                    opts.density,
                )?;
                on_done(&r);
                Ok(r)
            },
        )
        .collect()
}
