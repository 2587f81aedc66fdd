//! # uwdt-eval — policies in the simulator, and what they score
//!
//! Owns the [`Policy`] interface every controller implements (scripted policies here; the
//! expert and learned policies in later crates), the roll-out of one episode
//! ([`rollout`]), parallel evaluation over seeds ([`evaluate`]), the paper's Table I metrics
//! ([`metrics`]) and their statistics with confidence intervals ([`stats`]).
//!
//! Determinism: episode `i` of a run with seed `S` always starts from scenario seed
//! [`episode_seed`]`(S, i)` and its policy is re-seeded from that seed, so results do not
//! depend on the thread count.

pub mod metrics;
pub mod policy;
pub mod rollout;
pub mod stats;

pub use metrics::{EvalSummary, GroupSummary};
pub use policy::{Decision, Policy, PolicyFactory, ScriptedKind, ScriptedPolicy};
pub use rollout::{episode_seed, evaluate, run_episode, EpisodeRecord, EvalOptions, StepRecord};
pub use stats::{Stat, Wilson};
