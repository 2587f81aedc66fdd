//! The scripted policies: idle, faster, slower, random.

use crate::{Decision, Policy, PolicyFactory};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;
use uwdt_sim::{MetaAction, Observation, World};

/// The scripted policies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScriptedKind {
    /// Always IDLE (keeps 8 m/s).
    Idle,
    /// Always FASTER.
    Faster,
    /// Always SLOWER.
    Slower,
    /// Uniform over the five actions, from a ChaCha20 stream seeded by the episode seed.
    Random,
}

impl ScriptedKind {
    pub const ALL: [ScriptedKind; 4] = [
        ScriptedKind::Idle,
        ScriptedKind::Faster,
        ScriptedKind::Slower,
        ScriptedKind::Random,
    ];

    pub fn name(self) -> &'static str {
        match self {
            ScriptedKind::Idle => "idle",
            ScriptedKind::Faster => "faster",
            ScriptedKind::Slower => "slower",
            ScriptedKind::Random => "random",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == s)
    }
}

/// A scripted policy (also its own factory).
#[derive(Clone, Debug)]
pub struct ScriptedPolicy {
    kind: ScriptedKind,
    rng: ChaCha20Rng,
}

impl ScriptedPolicy {
    pub fn new(kind: ScriptedKind) -> Self {
        Self {
            kind,
            rng: ChaCha20Rng::seed_from_u64(0),
        }
    }
}

/// Stream offset so the random policy's draws are independent of the scenario's.
const RANDOM_POLICY_STREAM: u64 = 0x0005_eed0_fa11;

impl Policy for ScriptedPolicy {
    fn begin_episode(&mut self, seed: u64) {
        self.rng = ChaCha20Rng::seed_from_u64(seed ^ RANDOM_POLICY_STREAM);
    }

    fn decide(&mut self, _world: &World, _obs: Option<&Observation>) -> Decision {
        self.next()
    }

    fn decide_observation(&mut self, _observation: &Observation) -> Option<Decision> {
        Some(self.next())
    }
}

impl ScriptedPolicy {
    /// The next decision: scripted policies look at nothing.
    fn next(&mut self) -> Decision {
        match self.kind {
            ScriptedKind::Idle => MetaAction::Idle.into(),
            ScriptedKind::Faster => MetaAction::Faster.into(),
            ScriptedKind::Slower => MetaAction::Slower.into(),
            ScriptedKind::Random => {
                let a = MetaAction::from_id(self.rng.gen_range(0..5)).expect("0..5");
                Decision {
                    action: a,
                    entropy: Some((5.0f64).ln()),
                    probabilities: Some([0.2; 5]),
                }
            }
        }
    }
}

impl PolicyFactory for ScriptedPolicy {
    fn name(&self) -> String {
        self.kind.name().to_string()
    }

    fn build(&self) -> Box<dyn Policy> {
        Box::new(self.clone())
    }
}
