//! The methods the study compares and the groups it evaluates them in, each method's
//! policy, and the evaluation files (`ROOT/eval/<method>/<group>.json`).

use crate::error::{read_json, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;
use uwdt_eval::EpisodeRecord;
use uwdt_expert::MctsConfig;
use uwdt_sim::scenario::Density;

/// The methods compared, in table order: (label, stage folder — or `mcts`, the expert, or
/// `faster`, the scripted policy the learners must beat: FASTER at every step).
pub const METHODS: [(&str, &str); 7] = [
    ("MCTS expert", "mcts"),
    ("scripted faster", "faster"),
    ("CQL", "cql"),
    ("SAC", "sac"),
    ("BC Transformer", "bc"),
    ("DT", "teacher"),
    ("UWDT", "uwdt"),
];

/// Evaluation groups: the paper's three densities and the mixed training distribution.
pub const GROUPS: [(&str, Option<Density>); 4] = [
    ("low", Some(Density::Low)),
    ("medium", Some(Density::Medium)),
    ("high", Some(Density::High)),
    ("mixed", None),
];

/// The index of the mixed group in [`GROUPS`].
pub const MIXED: usize = 3;

/// The named scenarios other than `own` that every method is also played in (the
/// cross-evaluation); both named ones for a scenario that is neither.
pub fn cross_scenarios(own: &uwdt_sim::ScenarioConfig) -> Vec<uwdt_sim::ScenarioName> {
    let own = own.name();
    uwdt_sim::ScenarioName::ALL
        .into_iter()
        .filter(|n| Some(*n) != own)
        .collect()
}

/// The cross-evaluation of method `src` in scenario `name` (its mixed group).
pub fn read_cross(root: &Path, name: uwdt_sim::ScenarioName, src: &str) -> Result<EvalFile> {
    let f = root
        .join(format!("cross-{name}"))
        .join(src)
        .join("mixed.json");
    read_json(&f, "a cross-evaluation file")
}

/// One method's episodes in one group.
#[derive(Serialize, Deserialize)]
pub struct EvalFile {
    pub method: String,
    pub group: String,
    pub seed: u64,
    pub episodes: Vec<EpisodeRecord>,
}

/// A training stage's run folder verifies when its policy loads (configuration, and the
/// model with its checksum).
pub fn verify_run(dir: &Path) -> Result<()> {
    uwdt_train::open_run(dir)?.policy(&uwdt_train::PlayOptions::default())?;
    Ok(())
}

/// The policy of a method: the MCTS expert, the scripted `faster` policy, or the run
/// folder of its training stage.
pub fn method_policy(
    root: &Path,
    src: &str,
    expert: &MctsConfig,
) -> Result<Box<dyn uwdt_policy::PolicyFactory>> {
    if src == "mcts" {
        Ok(Box::new(uwdt_expert::MctsPolicy::new(expert.clone())?))
    } else if src == "faster" {
        Ok(Box::new(uwdt_policy::ScriptedPolicy::new(
            uwdt_policy::ScriptedKind::Faster,
        )))
    } else {
        Ok(uwdt_train::open_run(&root.join(src))?.policy(&uwdt_train::PlayOptions::default())?)
    }
}

/// The evaluation of method `src` in `group`.
pub fn read_eval(root: &Path, src: &str, group: &str) -> Result<EvalFile> {
    let f = root.join("eval").join(src).join(format!("{group}.json"));
    read_json(&f, "an evaluation file")
}
