//! Policy names accepted on the command line, and the expert's options.

use anyhow::{bail, Result};
use clap::Args;
use uwdt_expert::{MctsConfig, MctsPolicy, RolloutPolicy};
use uwdt_policy::{PolicyFactory, ScriptedKind, ScriptedPolicy};

/// Options of `--policy mcts` (defaults: the expert's; see docs/expert.md).
#[derive(Args, Clone, Debug, Default)]
pub struct MctsOpts {
    /// MCTS: simulations per decision.
    #[arg(long)]
    pub budget: Option<usize>,
    /// MCTS: look-ahead in decision steps.
    #[arg(long)]
    pub horizon: Option<usize>,
    /// MCTS: discount of future rewards.
    #[arg(long)]
    pub gamma: Option<f64>,
    /// MCTS: UCB1 exploration constant (values normalised to [0, 1]).
    #[arg(long)]
    pub exploration: Option<f64>,
    /// MCTS: roll-out policy, random | idle.
    #[arg(long, value_parser = parse_rollout)]
    pub rollout: Option<RolloutPolicy>,
    /// MCTS: keep the chosen subtree between decisions.
    #[arg(long)]
    pub reuse_tree: bool,
    /// MCTS: weight of the progress term in the planner's objective (0 = reward only).
    #[arg(long)]
    pub progress_weight: Option<f64>,
}

fn parse_rollout(s: &str) -> Result<RolloutPolicy, String> {
    match s {
        "random" => Ok(RolloutPolicy::Random),
        "idle" => Ok(RolloutPolicy::Idle),
        other => Err(format!(
            "unknown roll-out policy {other:?}: expected random or idle"
        )),
    }
}

impl MctsOpts {
    /// The planner configuration: defaults overridden by the options given.
    pub fn config(&self) -> MctsConfig {
        let d = MctsConfig::default();
        MctsConfig {
            budget: self.budget.unwrap_or(d.budget),
            horizon: self.horizon.unwrap_or(d.horizon),
            gamma: self.gamma.unwrap_or(d.gamma),
            exploration: self.exploration.unwrap_or(d.exploration),
            rollout: self.rollout.unwrap_or(d.rollout),
            reuse_tree: self.reuse_tree || d.reuse_tree,
            progress_weight: self.progress_weight.unwrap_or(d.progress_weight),
        }
    }

    fn any_set(&self) -> bool {
        self.budget.is_some()
            || self.horizon.is_some()
            || self.gamma.is_some()
            || self.exploration.is_some()
            || self.rollout.is_some()
            || self.reuse_tree
    }
}

/// The policy a `--policy` argument names.
pub fn parse(name: &str, mcts: &MctsOpts) -> Result<Box<dyn PolicyFactory>> {
    if name == "mcts" {
        return Ok(Box::new(MctsPolicy::new(mcts.config())?));
    }
    if mcts.any_set() {
        bail!("--budget, --horizon, --gamma, --exploration, --rollout, --reuse-tree and --progress-weight apply only to --policy mcts");
    }
    match ScriptedKind::parse(name) {
        Some(k) => Ok(Box::new(ScriptedPolicy::new(k))),
        None => {
            bail!("unknown policy {name:?}: expected one of idle, faster, slower, random, mcts")
        }
    }
}
