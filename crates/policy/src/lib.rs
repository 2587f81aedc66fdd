//! # uwdt-policy — controllers of the ego and their episodes
//!
//! Owns the [`Policy`] interface every controller implements (the scripted policies here;
//! the MCTS expert and the learned policies in later crates), and the roll-out of one
//! episode of a policy in a sampled scenario ([`run_episode`]), recording what the
//! evaluator and the dataset need.
//!
//! Determinism: episode `i` of a run with seed `S` starts from scenario seed
//! [`episode_seed`]`(S, i)` and its policy is re-seeded from that seed.

pub mod rollout;
pub mod scripted;

pub use rollout::{episode_seed, run_episode, EpisodeRecord, StepRecord};
pub use scripted::{ScriptedKind, ScriptedPolicy};

use uwdt_sim::{MetaAction, Observation, ObservationKind, World};

/// One decision: the action and, for models that choose from a distribution, that
/// distribution (in [`MetaAction`] id order) and its entropy (nats).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decision {
    pub action: MetaAction,
    pub entropy: Option<f64>,
    pub probabilities: Option<[f64; 5]>,
}

impl From<MetaAction> for Decision {
    fn from(action: MetaAction) -> Self {
        Self {
            action,
            entropy: None,
            probabilities: None,
        }
    }
}

/// A controller of the ego vehicle.
pub trait Policy: Send {
    /// Called before each episode with the episode's seed (for any randomness of its own).
    fn begin_episode(&mut self, seed: u64);
    /// Which observation [`Policy::decide`] needs (computed only if not `None`).
    fn observation(&self) -> ObservationKind {
        ObservationKind::None
    }
    /// Chooses the next meta-action.
    fn decide(&mut self, world: &World, observation: Option<&Observation>) -> Decision;
    /// Chooses from the observation alone, for players outside the simulator (the Python
    /// package's `load_policy`): `None` for policies that need the world itself (the
    /// scripted ones, the expert). The observation must be of [`Policy::observation`]'s
    /// kind and shape.
    fn decide_observation(&mut self, _observation: &Observation) -> Option<Decision> {
        None
    }
    /// Called after each step with the (normalised) reward the decision earned; return-
    /// conditioned policies update their return-to-go here.
    fn observe_reward(&mut self, _reward: f64) {}
}

/// Builds fresh policies, one per worker thread.
pub trait PolicyFactory: Sync {
    /// A short name for tables and file names.
    fn name(&self) -> String;
    fn build(&self) -> Box<dyn Policy>;
}
