//! The expert's labels at the states another policy visited (DAgger's relabelling step, and
//! the diagnosis of a learner's failures): each recorded episode is replayed from its
//! scenario seed with its recorded actions — the world is deterministic, so the replay
//! passes through exactly the states the policy saw — and at every state the expert plans.
//!
//! The report says how often the policy did what the expert would have done, and, for
//! each crash, when the policy last departed from the expert before it: a crash the policy
//! reached by following the expert all along is one the expert could not have avoided from
//! there either (within its horizon), a crash right after a departure is an imitation error.

use crate::consistency::effect_classes;
use crate::{MctsConfig, MctsConfigError, MctsPolicy};
use rayon::prelude::*;
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::Arc;
use uwdt_policy::{EpisodeRecord, Policy};
use uwdt_sim::scenario::{ScenarioConfig, ScenarioError};
use uwdt_sim::{MetaAction, RoadNetwork};

/// The expert's label at one visited state.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Relabel {
    /// What the policy did.
    pub action: usize,
    /// What the expert plans there.
    pub expert: usize,
    /// The two agree in effect (see [`effect_classes`]).
    pub agrees: bool,
}

/// Agreement of a policy with the expert over a set of episodes.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RelabelReport {
    pub episodes: usize,
    pub states: usize,
    /// Share of visited states where the policy's action agrees in effect with the expert's.
    pub agreement: f64,
    /// The same in episodes that ended in a crash, and in the others.
    pub agreement_crashed: Option<f64>,
    pub agreement_not_crashed: Option<f64>,
    /// Per expert label (action name): visited states with that label, and the share where
    /// the policy agreed.
    pub by_expert_label: BTreeMap<String, (usize, f64)>,
    /// Crashed episodes by the number of decisions between the policy's last departure
    /// from the expert and the crash (`"0"`: the crashing decision itself departed; `"never"`:
    /// the policy agreed with the expert at every state of the episode).
    pub crashes_by_last_departure: BTreeMap<String, usize>,
    /// In crashed episodes: the expert's labels at the last departure (action name → count).
    pub expert_label_at_last_departure: BTreeMap<String, usize>,
}

#[derive(Debug, thiserror::Error)]
pub enum RelabelError {
    #[error(transparent)]
    Expert(#[from] MctsConfigError),
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error("episode {index} (seed {seed}): {message}")]
    Replay {
        index: usize,
        seed: u64,
        message: String,
    },
}

/// The expert's labels along every episode (in the given order), planning as the expert
/// would in an episode of that seed (its planner is seeded by the episode seed). Every
/// record is replayed without the planner first, so that one that does not match this
/// scenario is refused before any planning is done.
pub fn relabel(
    expert: &MctsConfig,
    scenario: &ScenarioConfig,
    net: &Arc<RoadNetwork>,
    episodes: &[EpisodeRecord],
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<Vec<Relabel>>, RelabelError> {
    expert.validate()?;
    scenario.validate(net)?;
    // cheap: a draw and the recorded actions, no planning
    episodes
        .par_iter()
        .try_for_each(|e| replay(scenario, net, e, &mut |_| Ok(())))?;
    episodes
        .par_iter()
        .map(|e| {
            let mut p = MctsPolicy::new(expert.clone())?;
            p.begin_episode(e.seed);
            let mut out = Vec::with_capacity(e.steps.len());
            replay(scenario, net, e, &mut |world| {
                let class = effect_classes(world);
                let b = p.plan(world).0.id();
                out.push((b, class));
                Ok(())
            })?;
            progress();
            Ok(out
                .into_iter()
                .zip(&e.steps)
                .map(|((b, class), step)| Relabel {
                    action: step.action,
                    expert: b,
                    agrees: class[b] == class[step.action],
                })
                .collect())
        })
        .collect()
}

/// Replays the record `e` in `scenario`, calling `before(world)` before each step; fails,
/// naming the record, where the replay departs from what was recorded.
fn replay(
    scenario: &ScenarioConfig,
    net: &Arc<RoadNetwork>,
    e: &EpisodeRecord,
    before: &mut dyn FnMut(&uwdt_sim::World) -> Result<(), RelabelError>,
) -> Result<(), RelabelError> {
    let bad = |message: String| RelabelError::Replay {
        index: e.index,
        seed: e.seed,
        message,
    };
    // an episode of `uwdt eval --density D` was drawn with that restriction
    let matches =
        |s: &uwdt_sim::Scenario| s.info.n_interact == e.n_interact && s.info.n_circ == e.n_circ;
    let mut s = scenario.sample(net, e.seed, None)?;
    if !matches(&s) {
        s = scenario.sample(net, e.seed, Some(e.density))?;
    }
    if !matches(&s) {
        return Err(bad(format!(
            "the scenario drawn from this seed has N_circ {} and N_interact {}, the record {} and {} (recorded with another scenario configuration?)",
            s.info.n_circ, s.info.n_interact, e.n_circ, e.n_interact
        )));
    }
    if e.steps.is_empty() {
        return Err(bad("the record has no steps".into()));
    }
    let mut world = s.world;
    for (t, step) in e.steps.iter().enumerate() {
        let action = MetaAction::from_id(step.action)
            .ok_or_else(|| bad(format!("step {t}: action {} is not 0..=4", step.action)))?;
        before(&world)?;
        let r = world.step(action);
        if r.info.crashed != step.crashed {
            return Err(bad(format!(
                "step {t}: the replay {} where the record {}",
                if r.info.crashed {
                    "crashes"
                } else {
                    "does not crash"
                },
                if step.crashed { "does" } else { "does not" }
            )));
        }
    }
    Ok(())
}

/// Summarises [`relabel`]'s labels.
pub fn report(episodes: &[EpisodeRecord], labels: &[Vec<Relabel>]) -> RelabelReport {
    let name = |a: usize| {
        MetaAction::from_id(a)
            .expect("action id")
            .name()
            .to_string()
    };
    let share = |xs: &mut dyn Iterator<Item = &Relabel>| {
        let (mut n, mut k) = (0usize, 0usize);
        for r in xs {
            n += 1;
            k += r.agrees as usize;
        }
        (n > 0).then(|| k as f64 / n as f64)
    };
    let all = || episodes.iter().zip(labels);
    let mut by_label: BTreeMap<String, (usize, usize)> = BTreeMap::new();
    for r in labels.iter().flatten() {
        let e = by_label.entry(name(r.expert)).or_default();
        e.0 += 1;
        e.1 += r.agrees as usize;
    }
    let mut crashes = BTreeMap::new();
    let mut at_departure = BTreeMap::new();
    for (e, l) in all() {
        if !e.crashed {
            continue;
        }
        let key = match l.iter().rposition(|r| !r.agrees) {
            Some(t) => {
                *at_departure.entry(name(l[t].expert)).or_insert(0) += 1;
                (l.len() - 1 - t).to_string()
            }
            None => "never".to_string(),
        };
        *crashes.entry(key).or_insert(0) += 1;
    }
    RelabelReport {
        episodes: episodes.len(),
        states: labels.iter().map(Vec::len).sum(),
        agreement: share(&mut labels.iter().flatten()).unwrap_or(0.0),
        agreement_crashed: share(&mut all().filter(|(e, _)| e.crashed).flat_map(|(_, l)| l)),
        agreement_not_crashed: share(&mut all().filter(|(e, _)| !e.crashed).flat_map(|(_, l)| l)),
        by_expert_label: by_label
            .into_iter()
            .map(|(k, (n, a))| (k, (n, a as f64 / n.max(1) as f64)))
            .collect(),
        crashes_by_last_departure: crashes,
        expert_label_at_last_departure: at_departure,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use uwdt_policy::{episode_seed, run_episode, ScriptedKind, ScriptedPolicy};

    fn small() -> MctsConfig {
        MctsConfig {
            budget: 10,
            horizon: 4,
            ..MctsConfig::default()
        }
    }

    /// The expert's own episodes agree with it everywhere; every crash of a scripted policy
    /// is counted once, by its last departure.
    #[test]
    fn relabelling_replays_the_episodes_and_accounts_for_every_crash() {
        let net = Arc::new(RoadNetwork::roundabout());
        let sc = ScenarioConfig::tight();
        let mut expert = MctsPolicy::new(small()).unwrap();
        let mut faster = ScriptedPolicy::new(ScriptedKind::Faster);
        let (mut own, mut scripted) = (Vec::new(), Vec::new());
        for i in 0..12 {
            let seed = episode_seed(9, i);
            own.push(run_episode(&sc, &net, &mut expert, i, seed, None).unwrap());
            scripted.push(run_episode(&sc, &net, &mut faster, i, seed, None).unwrap());
        }
        let labels = relabel(&small(), &sc, &net, &own, &|| {}).unwrap();
        let r = report(&own, &labels);
        assert_eq!(r.agreement, 1.0, "{r:?}");
        assert_eq!(r.states, own.iter().map(|e| e.steps.len()).sum::<usize>());
        let labels = relabel(&small(), &sc, &net, &scripted, &|| {}).unwrap();
        let r = report(&scripted, &labels);
        let crashes = scripted.iter().filter(|e| e.crashed).count();
        assert!(crashes > 0);
        assert_eq!(r.crashes_by_last_departure.values().sum::<usize>(), crashes);
        // a record that does not match its seed's scenario is refused, naming the episode
        let mut bad = scripted[0].clone();
        bad.n_circ += 5;
        let e = relabel(&small(), &sc, &net, &[bad], &|| {}).unwrap_err();
        assert!(e.to_string().contains("episode 0"), "{e}");
    }
}
