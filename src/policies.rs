//! Policy names accepted on the command line, and the expert's options.

use anyhow::{bail, Context, Result};
use clap::Args;
use std::path::Path;
use uwdt_expert::{
    Belief, DecisionRule, Expansion, MctsConfig, MctsPolicy, RolloutPolicy, Visibility,
};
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
    /// MCTS: root decision, value (best mean return, near-ties by a fixed preference) | visits (most visited).
    #[arg(long, value_parser = parse_choice::<DecisionRule>)]
    pub decision: Option<DecisionRule>,
    /// MCTS: with --decision value, mean returns within this of the best count as equal.
    #[arg(long)]
    pub value_tolerance: Option<f64>,
    /// MCTS: which untried action a node expands first, preference | random.
    #[arg(long, value_parser = parse_choice::<Expansion>)]
    pub expansion: Option<Expansion>,
    /// MCTS: what the planner knows of other vehicles, exact | observer (hidden destinations
    /// and IDM parameters re-drawn in every simulation).
    #[arg(long, value_parser = parse_choice::<Belief>)]
    pub belief: Option<Belief>,
    /// MCTS: a step ending with another vehicle's centre closer than this [m] costs the
    /// planner --margin-penalty (0 = off; planning only).
    #[arg(long)]
    pub safety_margin: Option<f64>,
    /// MCTS: the cost of a step inside the safety margin.
    #[arg(long)]
    pub margin_penalty: Option<f64>,
    /// MCTS: which other vehicles the planner knows of, all | grid (only those inside the
    /// learners' occupancy-grid window).
    #[arg(long, value_parser = parse_choice::<Visibility>)]
    pub visibility: Option<Visibility>,
    /// MCTS: with --belief observer, plan K determinised worlds drawn once per decision
    /// (each with --budget simulations) and average the root's values over them, so every
    /// action is valued on the same draws; 0 = re-draw in every simulation.
    #[arg(long)]
    pub particles: Option<usize>,
    /// MCTS: start from the earlier expert (most visited, random expansion) instead of
    /// the current defaults; other MCTS options still apply on top.
    #[arg(long)]
    pub legacy_expert: bool,
}

/// Parses a lower-case serde enum name (`value`, `observer`, ...).
fn parse_choice<T: serde::de::DeserializeOwned>(s: &str) -> Result<T, String> {
    serde_json::from_value(serde_json::Value::String(s.to_string())).map_err(|e| e.to_string())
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
        let d = if self.legacy_expert {
            MctsConfig::legacy()
        } else {
            MctsConfig::default()
        };
        MctsConfig {
            budget: self.budget.unwrap_or(d.budget),
            horizon: self.horizon.unwrap_or(d.horizon),
            gamma: self.gamma.unwrap_or(d.gamma),
            exploration: self.exploration.unwrap_or(d.exploration),
            rollout: self.rollout.unwrap_or(d.rollout),
            reuse_tree: self.reuse_tree || d.reuse_tree,
            progress_weight: self.progress_weight.unwrap_or(d.progress_weight),
            decision: self.decision.unwrap_or(d.decision),
            value_tolerance: self.value_tolerance.unwrap_or(d.value_tolerance),
            expansion: self.expansion.unwrap_or(d.expansion),
            belief: self.belief.unwrap_or(d.belief),
            destinations: d.destinations,
            safety_margin: self.safety_margin.unwrap_or(d.safety_margin),
            margin_penalty: self.margin_penalty.unwrap_or(d.margin_penalty),
            visibility: self.visibility.unwrap_or(d.visibility),
            particles: self.particles.unwrap_or(d.particles),
        }
    }

    fn any_set(&self) -> bool {
        self.budget.is_some()
            || self.horizon.is_some()
            || self.gamma.is_some()
            || self.exploration.is_some()
            || self.rollout.is_some()
            || self.reuse_tree
            || self.progress_weight.is_some()
            || self.decision.is_some()
            || self.value_tolerance.is_some()
            || self.expansion.is_some()
            || self.belief.is_some()
            || self.safety_margin.is_some()
            || self.margin_penalty.is_some()
            || self.visibility.is_some()
            || self.particles.is_some()
            || self.legacy_expert
    }
}

/// Options of a trained checkpoint (`--policy RUN`).
#[derive(Args, Clone, Debug, Default)]
pub struct DtOpts {
    /// Checkpoint policies: sample the action instead of taking the most likely one.
    #[arg(long)]
    pub sample: bool,
    /// Checkpoint policies: return-to-go asked for at the first step (default: the run's,
    /// the largest initial return-to-go of its training episodes).
    #[arg(long)]
    pub target_return: Option<f64>,
}

/// The policy of a training run folder (`uwdt_train::run`).
pub fn run_policy(run: &Path, opts: &DtOpts) -> Result<Box<dyn PolicyFactory>> {
    if let Some(r) = opts.target_return {
        if !r.is_finite() {
            bail!("--target-return {r}: expected a finite number (a return-to-go, e.g. 20)");
        }
    }
    let play = uwdt_train::PlayOptions {
        sample: opts.sample,
        target_return: opts.target_return,
    };
    Ok(uwdt_train::open_run(run)?.policy(&play)?)
}

/// The training run folders a policy name reads: the folder itself, or every member of
/// `ensemble:RUN,RUN,...`; none for a scripted policy or the expert.
pub fn run_folders(name: &str) -> Vec<std::path::PathBuf> {
    match name.strip_prefix("ensemble:") {
        Some(list) => list
            .split(',')
            .filter(|m| !m.is_empty())
            .map(std::path::PathBuf::from)
            .collect(),
        None if Path::new(name).is_dir() => vec![std::path::PathBuf::from(name)],
        None => Vec::new(),
    }
}

/// The inputs of `--policy NAME`: the files of every run folder it names.
pub fn inputs(name: &str, mut inputs: crate::files::Inputs) -> crate::files::Inputs {
    for run in run_folders(name) {
        inputs = inputs.run("--policy", &run);
    }
    inputs
}

/// `ensemble:RUN,RUN,...`: sequence runs deciding together (the mean of their
/// distributions).
fn ensemble_policy(list: &str, opts: &DtOpts) -> Result<Box<dyn PolicyFactory>> {
    let play = uwdt_train::PlayOptions {
        sample: opts.sample,
        target_return: opts.target_return,
    };
    let mut members = Vec::new();
    for run in list.split(',') {
        let dir = Path::new(run);
        if !dir.join("config.json").is_file() {
            bail!(
                "--policy ensemble:{list}: {run:?} is not a training run folder (with config.json)"
            );
        }
        let m = uwdt_train::open_run(dir)?
            .sequence_policy(&play)
            .with_context(|| format!("--policy ensemble:{list}: member {run}"))?;
        members.push(m);
    }
    match uwdt_nn::EnsembleFactory::new(members) {
        Some(f) => Ok(Box::new(f)),
        None => {
            bail!("--policy ensemble: expected ensemble:RUN,RUN,... (DT, UWDT or BC run folders)")
        }
    }
}

/// The policy a `--policy` argument names: a scripted policy, `mcts`, a run folder, or an
/// ensemble of run folders (`ensemble:RUN,RUN,...`).
pub fn parse(name: &str, mcts: &MctsOpts, dt: &DtOpts) -> Result<Box<dyn PolicyFactory>> {
    if let Some(list) = name.strip_prefix("ensemble:") {
        if mcts.any_set() {
            bail!("the MCTS options apply only to --policy mcts");
        }
        return ensemble_policy(list, dt);
    }
    let path = Path::new(name);
    // whatever config.json is (a folder, a FIFO), the run's loader names it: never read as
    // a scripted name
    if std::fs::symlink_metadata(path.join("config.json")).is_ok() {
        if mcts.any_set() {
            bail!("the MCTS options (--budget, --horizon, --gamma, --exploration, --rollout, --reuse-tree, --progress-weight, --decision, --value-tolerance, --expansion, --belief, --safety-margin, --margin-penalty, --visibility, --particles, --legacy-expert) apply only to --policy mcts");
        }
        return run_policy(path, dt);
    }
    if dt.sample || dt.target_return.is_some() {
        bail!("--sample and --target-return apply only to a trained run (--policy RUN_FOLDER)");
    }
    if name == "mcts" {
        return Ok(Box::new(MctsPolicy::new(mcts.config())?));
    }
    if mcts.any_set() {
        bail!("the MCTS options (--budget, --horizon, --gamma, --exploration, --rollout, --reuse-tree, --progress-weight, --decision, --value-tolerance, --expansion, --belief, --safety-margin, --margin-penalty, --visibility, --particles, --legacy-expert) apply only to --policy mcts");
    }
    match ScriptedKind::parse(name) {
        Some(k) => Ok(Box::new(ScriptedPolicy::new(k))),
        None if path.is_dir() => {
            bail!("--policy {name}: the folder is not a training run (it holds no config.json)")
        }
        None => {
            bail!("unknown policy {name:?}: expected one of idle, faster, slower, random, mcts, a training run folder (with config.json), or ensemble:RUN,RUN,...")
        }
    }
}
