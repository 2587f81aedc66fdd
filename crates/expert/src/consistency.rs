//! How learnable the expert's labels are: each recorded state of an expert episode is
//! re-planned with other planner seeds, and the replans are compared with the recorded
//! action. An expert whose decision is a function of the state agrees with itself; one whose
//! label is decided by the planner's coin does not, and no learner can imitate the coin.
//!
//! Two actions *agree in effect* when one simulator step from the state with either gives
//! the same world (every vehicle's pose, speed, target lane and target speed) and the same
//! reward — e.g. FASTER and IDLE at the top target speed. A lane change that cannot be made
//! still pays the lane-change penalty, so it never agrees with IDLE.

use crate::{MctsConfig, MctsConfigError, MctsPolicy, N_ACTIONS};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;
use rayon::prelude::*;
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::Arc;
use uwdt_policy::{episode_seed, Policy};
use uwdt_sim::scenario::{Density, ScenarioConfig, ScenarioError};
use uwdt_sim::{MetaAction, RoadNetwork, World};

/// Settings of a consistency measurement.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ConsistencySpec {
    pub episodes: usize,
    pub seed: u64,
    /// Re-plans per recorded state, each with another planner seed.
    pub replans: usize,
    /// Each re-plan sees every background vehicle moved along its heading by a uniform
    /// draw in ±`jitter` metres (0 = the exact state). With jitter ≤ 1 m (half a grid
    /// cell) the moved world gives the same occupancy grid positions as often as not, so
    /// the agreement says how far the label is a function of what the grid resolves.
    pub jitter: f64,
}

/// Agreement over a group of states.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Agreement {
    pub states: usize,
    /// Mean over states of the share of replans whose action agrees in effect with the
    /// recorded one.
    pub agreement: f64,
    /// The same, counting only the identical action.
    pub exact_agreement: f64,
    /// Mean over states of the entropy (nats) of the recorded + replanned action ids.
    pub label_entropy: f64,
}

#[derive(Default)]
struct Acc {
    states: usize,
    agree: f64,
    exact: f64,
    entropy: f64,
}

impl Acc {
    fn add(&mut self, other: &Acc) {
        self.states += other.states;
        self.agree += other.agree;
        self.exact += other.exact;
        self.entropy += other.entropy;
    }

    fn summary(&self) -> Agreement {
        let n = self.states.max(1) as f64;
        Agreement {
            states: self.states,
            agreement: self.agree / n,
            exact_agreement: self.exact / n,
            label_entropy: self.entropy / n,
        }
    }
}

/// The measurement: overall, by density group and by recorded action.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ConsistencyReport {
    pub spec: ConsistencySpec,
    pub expert: MctsConfig,
    /// Overall: its fields (`agreement`, ...) sit at the top level of the JSON.
    #[serde(flatten)]
    pub overall: Agreement,
    pub by_density: BTreeMap<String, Agreement>,
    /// Keyed by the recorded action's name (LANE_LEFT, IDLE, ...).
    pub by_action: BTreeMap<String, Agreement>,
    /// Share of the recorded actions per action name.
    pub label_mix: BTreeMap<String, f64>,
}

/// Errors of [`consistency`], naming the setting.
#[derive(Debug, thiserror::Error)]
pub enum ConsistencyError {
    #[error("consistency setting `{field}`: {message}")]
    Setting {
        field: &'static str,
        message: String,
    },
    #[error(transparent)]
    Expert(#[from] MctsConfigError),
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
}

/// The classes of actions with the same one-step effect: `class[a]` is the smallest action
/// id with the same effect as `a`.
pub fn effect_classes(world: &World) -> [usize; N_ACTIONS] {
    let after: Vec<(World, f64)> = MetaAction::ALL
        .iter()
        .map(|&a| {
            let mut w = world.clone();
            let r = w.step(a).reward;
            (w, r)
        })
        .collect();
    let same = |x: &(World, f64), y: &(World, f64)| {
        x.1 == y.1
            && x.0.vehicles.iter().zip(&y.0.vehicles).all(|(u, v)| {
                u.position == v.position
                    && u.heading == v.heading
                    && u.speed == v.speed
                    && u.crashed == v.crashed
                    && u.target_lane_index == v.target_lane_index
                    && u.target_speed == v.target_speed
            })
    };
    let mut class = [0; N_ACTIONS];
    for a in 0..N_ACTIONS {
        class[a] = (0..=a)
            .find(|&b| same(&after[a], &after[b]))
            .expect("a itself");
    }
    class
}

fn entropy(counts: &[usize; N_ACTIONS]) -> f64 {
    let n: usize = counts.iter().sum();
    counts
        .iter()
        .filter(|&&c| c > 0)
        .map(|&c| {
            let p = c as f64 / n as f64;
            -p * p.ln()
        })
        .sum()
}

/// Plays `spec.episodes` expert episodes (episode `i` from scenario seed
/// `episode_seed(spec.seed, i)`, as `uwdt generate` does) and re-plans every state
/// `spec.replans` times with planner seeds of its own. Parallel over episodes; the result
/// does not depend on the thread count.
pub fn consistency(
    expert: &MctsConfig,
    scenario: &ScenarioConfig,
    net: &Arc<RoadNetwork>,
    spec: &ConsistencySpec,
    progress: &(dyn Fn() + Sync),
) -> Result<ConsistencyReport, ConsistencyError> {
    expert.validate()?;
    scenario.validate(net)?;
    if spec.episodes == 0 {
        return Err(ConsistencyError::Setting {
            field: "episodes",
            message: "must be at least 1".into(),
        });
    }
    if spec.replans == 0 {
        return Err(ConsistencyError::Setting {
            field: "replans",
            message: "must be at least 1".into(),
        });
    }
    if !(spec.jitter.is_finite() && (0.0..=4.0).contains(&spec.jitter)) {
        return Err(ConsistencyError::Setting {
            field: "jitter",
            message: "must be a number of metres in [0, 4] (vehicles spawn 8 m apart)".into(),
        });
    }
    // (density, recorded action, Acc) per state, in episode order
    let per_episode: Vec<Vec<(Density, usize, Acc)>> = (0..spec.episodes)
        .into_par_iter()
        .map(|i| -> Result<_, ConsistencyError> {
            let seed = episode_seed(spec.seed, i);
            let s = scenario.sample(net, seed, None)?;
            let density = Density::of_n_interact(s.info.n_interact);
            let mut world = s.world;
            let mut policy = MctsPolicy::new(expert.clone())?;
            policy.begin_episode(seed);
            let mut replanner = MctsPolicy::new(expert.clone())?;
            let mut out = Vec::new();
            let mut step = 0u64;
            loop {
                let (action, _) = policy.plan(&world);
                let a = action.id();
                let class = effect_classes(&world);
                let mut counts = [0usize; N_ACTIONS];
                counts[a] += 1;
                let mut acc = Acc {
                    states: 1,
                    ..Acc::default()
                };
                for m in 0..spec.replans {
                    // a fresh tree with another seed, at the same decision index
                    replanner.begin_episode(episode_seed(seed, m + 1));
                    let (b, _) = if spec.jitter > 0.0 {
                        let mut rng = ChaCha20Rng::seed_from_u64(episode_seed(
                            episode_seed(seed, m + 1),
                            step as usize,
                        ));
                        let mut moved = world.clone();
                        for v in moved.vehicles.iter_mut().skip(1) {
                            let d = rng.gen_range(-spec.jitter..=spec.jitter);
                            v.position[0] += d * v.heading.cos();
                            v.position[1] += d * v.heading.sin();
                        }
                        replanner.plan_at(&moved, step)
                    } else {
                        replanner.plan_at(&world, step)
                    };
                    let b = b.id();
                    counts[b] += 1;
                    acc.exact += (b == a) as u8 as f64;
                    acc.agree += (class[b] == class[a]) as u8 as f64;
                }
                acc.exact /= spec.replans as f64;
                acc.agree /= spec.replans as f64;
                acc.entropy = entropy(&counts);
                out.push((density, a, acc));
                step += 1;
                if world.step(action).done() {
                    break;
                }
            }
            progress();
            Ok(out)
        })
        .collect::<Result<_, _>>()?;
    let mut overall = Acc::default();
    let mut by_density: BTreeMap<String, Acc> = BTreeMap::new();
    let mut by_action: BTreeMap<String, Acc> = BTreeMap::new();
    for (d, a, acc) in per_episode.iter().flatten() {
        overall.add(acc);
        by_density.entry(d.name().into()).or_default().add(acc);
        let name = MetaAction::from_id(*a).expect("action id").name();
        by_action.entry(name.into()).or_default().add(acc);
    }
    let label_mix = by_action
        .iter()
        .map(|(k, v)| (k.clone(), v.states as f64 / overall.states as f64))
        .collect();
    Ok(ConsistencyReport {
        spec: spec.clone(),
        expert: expert.clone(),
        overall: overall.summary(),
        by_density: by_density
            .iter()
            .map(|(k, v)| (k.clone(), v.summary()))
            .collect(),
        by_action: by_action
            .iter()
            .map(|(k, v)| (k.clone(), v.summary()))
            .collect(),
        label_mix,
    })
}
