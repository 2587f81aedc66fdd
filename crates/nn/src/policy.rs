//! A trained Decision Transformer as a [`Policy`]: a rolling context of the last K steps,
//! each state encoded once (its embedding is cached), so a decision costs one encoder pass
//! and one transformer pass over at most K steps.

use crate::infer::Inference;
use crate::model::softmax_entropy;
use crate::{ActionToken, Model, Steps};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;
use std::collections::VecDeque;
use std::sync::Arc;
use uwdt_policy::{Decision, Policy, PolicyFactory};
use uwdt_sim::observation::{GridConfig, OccupancyGrid};
use uwdt_sim::{MetaAction, Observation, ObservationKind, World};

/// How a checkpoint plays.
#[derive(Clone, Debug, PartialEq)]
pub struct PlaySettings {
    /// Return-to-go asked for at the first step (unscaled).
    pub target_return: f64,
    /// Divisor of the returns-to-go (the training run's).
    pub rtg_scale: f64,
    /// Discount of the returns-to-go: after reward r, R ← (R − r) / γ.
    pub gamma: f64,
    /// Sample from the action distribution instead of taking the most likely action.
    pub sample: bool,
}

/// Builds [`DtPolicy`]s sharing one set of weights.
pub struct DtPolicyFactory {
    pub name: String,
    model: Arc<Inference>,
    settings: PlaySettings,
}

impl DtPolicyFactory {
    /// Checks that the model plays this simulator: its grid is the occupancy grid's shape
    /// and it has one logit per meta-action.
    pub fn new(
        name: String,
        model: Model,
        settings: PlaySettings,
    ) -> Result<Self, crate::ModelError> {
        let grid = OccupancyGrid::new(GridConfig::default()).shape();
        let bad = |field, message: String| Err(crate::ModelError::Config { field, message });
        if model.config.grid != grid {
            return bad(
                "grid",
                format!(
                    "{:?}, but the simulator's occupancy grid is {grid:?}",
                    model.config.grid
                ),
            );
        }
        if model.config.actions != MetaAction::ALL.len() {
            return bad(
                "actions",
                format!(
                    "{}, but the simulator has {} meta-actions",
                    model.config.actions,
                    MetaAction::ALL.len()
                ),
            );
        }
        if !(settings.rtg_scale > 0.0 && settings.gamma > 0.0 && settings.target_return.is_finite())
        {
            return bad(
                "context",
                format!(
                    "play settings {settings:?} need rtg_scale > 0, gamma > 0 and a finite target"
                ),
            );
        }
        Ok(Self {
            name,
            model: Arc::new(Inference::new(&model)?),
            settings,
        })
    }
}

impl PolicyFactory for DtPolicyFactory {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn build(&self) -> Box<dyn Policy> {
        Box::new(DtPolicy::new(self.model.clone(), self.settings.clone()))
    }
}

struct Slot {
    rtg: f32,
    emb: Vec<f32>,
    timestep: u32,
    /// a_t, once chosen.
    action: Option<u32>,
    /// a_{t-1} (none at the episode's first step).
    previous: Option<u32>,
}

/// One episode's player of a checkpoint.
pub struct DtPolicy {
    model: Arc<Inference>,
    settings: PlaySettings,
    context: VecDeque<Slot>,
    rtg: f64,
    t: u32,
    previous: Option<u32>,
    rng: ChaCha20Rng,
}

impl DtPolicy {
    pub fn new(model: Arc<Inference>, settings: PlaySettings) -> Self {
        let rtg = settings.target_return;
        Self {
            model,
            settings,
            context: VecDeque::new(),
            rtg,
            t: 0,
            previous: None,
            rng: ChaCha20Rng::seed_from_u64(0),
        }
    }

    /// The action distribution for the next step of the current episode, given its
    /// observation (`[C, H, W]`), with its entropy; records the step in the context.
    pub fn distribution(&mut self, grid_chw: &[f32]) -> candle_core::Result<(Vec<f64>, f64)> {
        let cfg = &self.model.config;
        let [c, h, w] = cfg.grid;
        if grid_chw.len() != c * h * w {
            candle_core::bail!(
                "observation has {} values, the model expects {c}x{h}x{w}",
                grid_chw.len()
            );
        }
        let mut hwc = vec![0f32; grid_chw.len()];
        crate::encoder::to_channels_last(grid_chw, c, h * w, &mut hwc);
        let emb = self.model.embed(&hwc)?;
        if self.context.len() == cfg.context {
            self.context.pop_front();
        }
        self.context.push_back(Slot {
            rtg: (self.rtg / self.settings.rtg_scale) as f32,
            emb,
            timestep: self.t,
            action: None,
            previous: self.previous,
        });
        let k = self.context.len();
        let none = cfg.actions as u32;
        let steps = Steps {
            b: 1,
            k,
            rtg: self.context.iter().map(|s| s.rtg).collect(),
            action_in: self
                .context
                .iter()
                .map(|s| match cfg.action_token {
                    // the current step's own action is not chosen yet: the "none" token
                    // (causally invisible to the state token that predicts it)
                    ActionToken::Current => s.action.unwrap_or(none),
                    ActionToken::Previous => s.previous.unwrap_or(none),
                    ActionToken::Hidden => none,
                })
                .collect(),
            timestep: self.context.iter().map(|s| s.timestep).collect(),
            valid: vec![true; k],
        };
        let embs: Vec<f32> = self
            .context
            .iter()
            .flat_map(|s| s.emb.iter().copied())
            .collect();
        let logits = self.model.last_logits(&embs, &steps)?;
        Ok(softmax_entropy(&logits))
    }

    /// Records the action taken after the last [`DtPolicy::distribution`] and moves to the
    /// next step (what `decide` does with its own choice).
    pub fn record_action(&mut self, a: usize) {
        self.previous = Some(a as u32);
        if let Some(s) = self.context.back_mut() {
            s.action = Some(a as u32);
        }
        self.t += 1;
    }

    fn choose(&mut self, p: &[f64]) -> usize {
        if self.settings.sample {
            crate::model::sample_index(p, self.rng.gen())
        } else {
            // most likely action, ties to the lowest id
            crate::model::argmax(p)
        }
    }
}

impl Policy for DtPolicy {
    fn begin_episode(&mut self, seed: u64) {
        self.context.clear();
        self.rtg = self.settings.target_return;
        self.t = 0;
        self.previous = None;
        self.rng = ChaCha20Rng::seed_from_u64(seed ^ 0xD75A_3B1E);
    }

    fn observation(&self) -> ObservationKind {
        ObservationKind::Grid
    }

    fn decide(&mut self, _world: &World, observation: Option<&Observation>) -> Decision {
        let obs = observation.expect("the runner computes the grid this policy asks for");
        // the factory checked the grid shape and the action count: the forward pass of a
        // loaded model on a grid of its own shape cannot fail
        self.decide_observation(obs)
            .expect("decision transformer forward pass")
    }

    /// `None` if the observation is not a grid of the model's shape.
    fn decide_observation(&mut self, observation: &Observation) -> Option<Decision> {
        let (p, h) = self.distribution(&observation.data).ok()?;
        let a = self.choose(&p);
        self.record_action(a);
        Some(Decision {
            action: MetaAction::from_id(a).expect("actions = 5"),
            entropy: Some(h),
            probabilities: p.as_slice().try_into().ok(),
        })
    }

    fn observe_reward(&mut self, reward: f64) {
        self.rtg = (self.rtg - reward) / self.settings.gamma;
    }
}

/// Several checkpoints deciding together (e.g. DTs of different training seeds): each
/// decision takes the mean of the members' action distributions; every member keeps its
/// own context and records the ensemble's action, not its own.
pub struct EnsembleFactory {
    name: String,
    members: Vec<DtPolicyFactory>,
}

impl EnsembleFactory {
    /// `None` without members.
    pub fn new(members: Vec<DtPolicyFactory>) -> Option<Self> {
        if members.is_empty() {
            return None;
        }
        let names: Vec<&str> = members.iter().map(|m| m.name.as_str()).collect();
        Some(Self {
            name: format!("ensemble({})", names.join(", ")),
            members,
        })
    }
}

impl PolicyFactory for EnsembleFactory {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn build(&self) -> Box<dyn Policy> {
        Box::new(EnsemblePolicy {
            members: self
                .members
                .iter()
                .map(|f| DtPolicy::new(f.model.clone(), f.settings.clone()))
                .collect(),
            rng: ChaCha20Rng::seed_from_u64(0),
        })
    }
}

/// One episode's player of an [`EnsembleFactory`].
pub struct EnsemblePolicy {
    members: Vec<DtPolicy>,
    rng: ChaCha20Rng,
}

impl Policy for EnsemblePolicy {
    fn begin_episode(&mut self, seed: u64) {
        for m in &mut self.members {
            m.begin_episode(seed);
        }
        self.rng = ChaCha20Rng::seed_from_u64(seed ^ 0xE45E_4B1E);
    }

    fn observation(&self) -> ObservationKind {
        ObservationKind::Grid
    }

    fn decide(&mut self, _world: &World, observation: Option<&Observation>) -> Decision {
        let obs = observation.expect("the runner computes the grid this policy asks for");
        self.decide_observation(obs)
            .expect("decision transformer forward pass")
    }

    fn decide_observation(&mut self, observation: &Observation) -> Option<Decision> {
        let mut p = vec![0f64; MetaAction::ALL.len()];
        let n = self.members.len() as f64;
        for m in &mut self.members {
            let (q, _) = m.distribution(&observation.data).ok()?;
            for (a, b) in p.iter_mut().zip(q) {
                *a += b / n;
            }
        }
        let a = if self.members[0].settings.sample {
            crate::model::sample_index(&p, self.rng.gen())
        } else {
            crate::model::argmax(&p)
        };
        for m in &mut self.members {
            m.record_action(a);
        }
        let h = -p
            .iter()
            .filter(|x| **x > 0.0)
            .map(|x| x * x.ln())
            .sum::<f64>();
        Some(Decision {
            action: MetaAction::from_id(a).expect("actions = 5"),
            entropy: Some(h),
            probabilities: p.as_slice().try_into().ok(),
        })
    }

    fn observe_reward(&mut self, reward: f64) {
        for m in &mut self.members {
            m.observe_reward(reward);
        }
    }
}

#[cfg(test)]
mod ensemble_tests {
    use super::*;

    fn factory(seed: u64) -> DtPolicyFactory {
        let cfg = crate::ModelConfig {
            conv_channels: vec![4, 4],
            d_model: 8,
            layers: 1,
            context: 4,
            ..Default::default()
        };
        let model = Model::new(cfg, seed).unwrap();
        let settings = PlaySettings {
            target_return: 10.0,
            rtg_scale: 10.0,
            gamma: 0.99,
            sample: false,
        };
        DtPolicyFactory::new(format!("m{seed}"), model, settings).unwrap()
    }

    #[test]
    fn an_ensemble_of_one_plays_like_its_member_and_two_average() {
        let grid = OccupancyGrid::new(GridConfig::default()).shape();
        let n: usize = grid.iter().product();
        let obs: Vec<Observation> = (0..3)
            .map(|t| Observation {
                shape: grid.to_vec(),
                data: (0..n)
                    .map(|i| ((i * 7 + t) % 11) as f32 / 11.0 - 0.5)
                    .collect(),
            })
            .collect();
        let play = |p: &mut dyn Policy| -> Vec<[f64; 5]> {
            p.begin_episode(3);
            obs.iter()
                .map(|o| {
                    let d = p.decide_observation(o).unwrap();
                    p.observe_reward(0.5);
                    d.probabilities.unwrap()
                })
                .collect()
        };
        let single = play(factory(1).build().as_mut());
        let one = play(
            EnsembleFactory::new(vec![factory(1)])
                .unwrap()
                .build()
                .as_mut(),
        );
        for (a, b) in single.iter().zip(&one) {
            for (x, y) in a.iter().zip(b) {
                assert!((x - y).abs() < 1e-12);
            }
        }
        let other = play(factory(2).build().as_mut());
        let two = EnsembleFactory::new(vec![factory(1), factory(2)]).unwrap();
        assert_eq!(two.name(), "ensemble(m1, m2)");
        let both = play(two.build().as_mut());
        // the first decision of both members sees the same context: the mean of theirs
        for ((x, y), z) in single[0].iter().zip(&other[0]).zip(&both[0]) {
            assert!(((x + y) / 2.0 - z).abs() < 1e-9);
        }
        assert!(EnsembleFactory::new(vec![]).is_none());
    }
}
