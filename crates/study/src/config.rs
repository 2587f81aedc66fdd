//! What a study is made from: the preset it starts from and every stage's settings
//! (`study.toml`, printed by `uwdt pipeline --print-config`).

use crate::error::{Result, StudyError};
use serde::{Deserialize, Serialize};
use uwdt_expert::MctsConfig;
use uwdt_sim::scenario::{ScenarioConfig, ScenarioName};
use uwdt_train::settings::{check_plays_simulator, BaselineFile, TrainFile};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// 1,000 expert episodes and short training: every table and figure in about 16
    /// minutes on 2 cores (987 s measured with nothing beside it; not the paper's scale).
    Quick,
    /// The paper's scale: its 5,400 expert episodes (4,320 of them with recovery states),
    /// 30 epochs at η = 3e-4 with criticality weighting (Table III's η and epochs learn
    /// only FASTER here: `docs/method.md`); evaluated on 100 episodes per density group and 2,000
    /// mixed (uwdt's choice: the paper gives no count, its ± imply 400).
    Paper,
}

impl Preset {
    pub const NAMES: [&'static str; 2] = ["quick", "paper"];

    pub fn name(&self) -> &'static str {
        match self {
            Preset::Quick => "quick",
            Preset::Paper => "paper",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "quick" => Some(Preset::Quick),
            "paper" => Some(Preset::Paper),
            _ => None,
        }
    }
}

/// Everything the study is made from (printed, and saved as `study.toml`).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudyConfig {
    /// The preset it started from (the report says whether it is the paper's scale).
    pub preset: Preset,
    /// The expert that writes the dataset (and is evaluated as a reference).
    pub expert: MctsConfig,
    pub dataset_episodes: usize,
    pub dataset_seed: u64,
    /// DART noise of the data collection (see `uwdt generate --dart-epsilon`).
    pub dataset_dart_epsilon: f64,
    pub dataset_dart_noise: uwdt_dataset::DartNoise,
    /// Extra expert datasets with recovery states, trained on beside the main one by the
    /// sequence learners (DT, UWDT, BC); none by default (see [`RecoverySet`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub dataset_recovery: Vec<RecoverySet>,
    /// DT teacher (= the DT baseline), UWDT student and BC share these settings.
    pub sequence: TrainFile,
    pub baselines: BaselineFile,
    pub entropy_episodes: usize,
    pub entropy_seed: u64,
    pub eval_episodes_per_density: usize,
    /// Episodes of the mixed group (the training distribution, on seed `eval_seed + 3`):
    /// its first 400 are Table I as the paper made it, and it is played again in every
    /// other named scenario (the cross-evaluation). Files written before the field
    /// existed get the default, 2,000.
    #[serde(default = "default_mixed_episodes")]
    pub eval_mixed_episodes: usize,
    /// At most this many episodes per density group for the MCTS expert, the costliest
    /// method to play (its reference row needs fewer: it seldom crashes); its episodes are
    /// the first of the others', so it is still paired with them. None: as many as the rest.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eval_expert_episodes_per_density: Option<usize>,
    /// The same for the expert's mixed group.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eval_expert_mixed_episodes: Option<usize>,
    pub eval_seed: u64,
    /// The scenario every stage plays (`[scenario] name = "calibrated"` or `"tight"`,
    /// with any keys it changes).
    #[serde(
        serialize_with = "uwdt_sim::scenario::serialize_named",
        deserialize_with = "uwdt_sim::scenario::deserialize_named"
    )]
    pub scenario: ScenarioConfig,
}

/// The mixed group's episodes when a study file does not say (`eval_mixed_episodes`).
pub const DEFAULT_MIXED_EPISODES: usize = 2000;

fn default_mixed_episodes() -> usize {
    DEFAULT_MIXED_EPISODES
}

impl StudyConfig {
    /// The study of `preset` in the named scenario. In `tight` it is the study as first
    /// built, stage for stage (its committed stages' hashes stand).
    pub fn of(preset: Preset, scenario: ScenarioName) -> Self {
        let mut sequence = TrainFile::default();
        let mut baselines = BaselineFile::default();
        let mut expert = MctsConfig::default();
        let mut dataset_recovery = Vec::new();
        // the expert's own (smaller) evaluation: (per density group, mixed)
        let mut expert_eval: Option<(usize, usize)> = None;
        let (dataset_episodes, entropy_episodes, eval_episodes_per_density) = match preset {
            Preset::Paper => {
                // The paper's 5,400 expert episodes, made the most imitable way measured
                // (docs/method.md, "A teacher that values its belief draws in common"): an
                // expert that plans on what the grid shows (K = 8 belief draws, grid
                // visibility), a fifth of the episodes clean and four fifths with its
                // actions replaced by FASTER at DART rates 0.25 – 1 (labels the expert's).
                expert = MctsConfig {
                    belief: uwdt_expert::Belief::Observer,
                    particles: 8,
                    visibility: uwdt_expert::Visibility::Grid,
                    ..MctsConfig::default()
                };
                dataset_recovery = [(0.25, 2025), (0.5, 205), (0.75, 2075), (1.0, 21)]
                    .into_iter()
                    .map(|(dart_epsilon, seed)| RecoverySet {
                        episodes: 1080,
                        seed,
                        dart_epsilon,
                        dart_noise: uwdt_dataset::DartNoise::Faster,
                        scenario: None,
                    })
                    .collect();
                // Table III's η = 1e-5 with one window per episode and epoch learns only
                // FASTER (docs/method.md); 30× the rate and 30 epochs (9,630 updates) is
                // the recipe measured on this data
                sequence.train.epochs = 30;
                sequence.train.learning_rate = 3e-4;
                // the expert's root values weigh each step by how much its speed choice
                // matters (docs/method.md, "Criticality weighting"): DT 0.168 → 0.136
                sequence.train.criticality = 10.0;
                (1080, 400, 100)
            }
            Preset::Quick => {
                // Table III's learning rate (1e-5) learns nothing in a few hundred updates
                sequence.train.epochs = 12;
                sequence.train.learning_rate = 3e-4;
                baselines.cql.updates = 1500;
                baselines.cql.checkpoint_every = 250;
                baselines.cql.target_update_interval = 250;
                baselines.sac.env_steps = 3000;
                baselines.sac.learning_starts = 500;
                baselines.sac.log_every = 50;
                // 1,000 episodes: where the DT (training seed 0) beats the scripted `faster`
                // policy on the same episodes (300 were too few; other seeds by a thinner
                // margin, `docs/method.md`); 500 episodes per group so that a collision
                // rate's interval is about ±4 points
                match scenario {
                    ScenarioName::Tight => (1000, 400, 500),
                    // 300 per density group: what decides is compared on the mixed group's
                    // 2,000 (docs/performance.md, the quick preset's time)
                    ScenarioName::Calibrated => {
                        // where FASTER is mostly safe, half the episodes with recovery
                        // states teach more than 1,000 clean ones or a mix with tight's
                        // (docs/method.md, "The calibrated study's data"): DT 3.1 % against
                        // 4.7 % and 6.2 % (2,000 episodes; `faster` 6.6 %)
                        dataset_recovery = vec![RecoverySet {
                            episodes: 500,
                            seed: 11,
                            dart_epsilon: 0.5,
                            dart_noise: uwdt_dataset::DartNoise::Faster,
                            scenario: None,
                        }];
                        // the expert's 2,900 episodes took 138 of the preset's 987 s; it
                        // collides in about 0 %, which 500 mixed episodes bound to < 0.8 %
                        // (docs/performance.md, the quick preset's time)
                        expert_eval = Some((100, 500));
                        (500, 400, 300)
                    }
                }
            }
        };
        Self {
            preset,
            expert,
            dataset_episodes,
            dataset_seed: 0,
            dataset_dart_epsilon: 0.0,
            dataset_dart_noise: uwdt_dataset::DartNoise::Uniform,
            dataset_recovery,
            sequence,
            baselines,
            entropy_episodes,
            entropy_seed: 0,
            eval_episodes_per_density,
            eval_mixed_episodes: DEFAULT_MIXED_EPISODES,
            eval_expert_episodes_per_density: expert_eval.map(|e| e.0),
            eval_expert_mixed_episodes: expert_eval.map(|e| e.1),
            eval_seed: 1000,
            scenario: scenario.config(),
        }
    }

    /// The MCTS expert's evaluation, `(per density group, mixed)`: at most the others'.
    pub fn expert_eval_episodes(&self) -> (usize, usize) {
        let at_most = |n: usize, cap: Option<usize>| cap.map_or(n, |c| c.min(n));
        (
            at_most(
                self.eval_episodes_per_density,
                self.eval_expert_episodes_per_density,
            ),
            at_most(self.eval_mixed_episodes, self.eval_expert_mixed_episodes),
        )
    }

    /// Every stage's settings, checked before the first stage runs (not hours later, when
    /// the stage comes).
    pub fn validate(&self) -> Result<()> {
        check_common(
            &self.expert,
            &self.sequence,
            self.eval_seed,
            &[
                ("dataset_episodes", self.dataset_episodes),
                ("entropy_episodes", self.entropy_episodes),
                ("eval_episodes_per_density", self.eval_episodes_per_density),
                ("eval_mixed_episodes", self.eval_mixed_episodes),
                (
                    "eval_expert_episodes_per_density",
                    self.eval_expert_episodes_per_density.unwrap_or(1),
                ),
                (
                    "eval_expert_mixed_episodes",
                    self.eval_expert_mixed_episodes.unwrap_or(1),
                ),
            ],
        )?;
        check_recovery(&self.dataset_recovery, self.dataset_seed)?;
        check_scenario(&self.scenario)?;
        if !(0.0..=1.0).contains(&self.dataset_dart_epsilon) {
            return Err(StudyError::Config(format!(
                "field `dataset_dart_epsilon`: expected a probability in [0, 1], got {}",
                self.dataset_dart_epsilon
            )));
        }
        self.baselines
            .validate()
            .map_err(|e| StudyError::Config(format!("table `[baselines]`: {e}")))
    }

    /// The study as TOML, the form `--config` reads.
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string(self).map_err(StudyError::toml("the study configuration"))
    }
}

/// An extra expert dataset, trained on beside the main one by the sequence learners. Its
/// roll-outs execute a noised action with probability `dart_epsilon` at every step (DART,
/// Laskey et al. 2017) while the label stays the expert's: with ε > 0 it visits the states
/// a learner that departs from the expert reaches, with what the expert would do there.
/// Offline expert data, recorded by the study's expert, on the study's scenario unless
/// `scenario` names another (a mix of regimes); in a TOML study file, one
/// `[[dataset_recovery]]` table per set.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecoverySet {
    pub episodes: usize,
    /// Run seed of its episodes (distinct from `dataset_seed` and from every other set's,
    /// so that no two sets play the same scenes).
    pub seed: u64,
    /// In [0, 1]; 0 (the expert's own actions) only for a set of another scenario.
    pub dart_epsilon: f64,
    /// `uniform` or `faster` (a behaviour policy cannot be named here).
    pub dart_noise: uwdt_dataset::DartNoise,
    /// The named scenario the set is recorded in, when not the study's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scenario: Option<ScenarioName>,
}

impl RecoverySet {
    /// The scenario the set is recorded in.
    pub fn scenario_of(&self, study: &ScenarioConfig) -> ScenarioConfig {
        self.scenario.map_or_else(|| study.clone(), |n| n.config())
    }
}

/// The study's scenario against the road, named as the study's field.
pub(crate) fn check_scenario(scenario: &uwdt_sim::ScenarioConfig) -> Result<()> {
    scenario
        .validate(&uwdt_sim::RoadNetwork::roundabout())
        .map_err(|e| StudyError::Config(format!("table `[scenario]`: {e}")))
}

/// The recovery sets' own checks, each error naming the set's field.
pub(crate) fn check_recovery(sets: &[RecoverySet], dataset_seed: u64) -> Result<()> {
    let mut seeds = vec![dataset_seed];
    for (i, set) in sets.iter().enumerate() {
        let bad = |field: &str, what: String| {
            Err(StudyError::Config(format!(
                "field `dataset_recovery[{i}].{field}`: expected {what}"
            )))
        };
        crate::check_episodes(set.episodes).map_err(|e| {
            StudyError::Config(format!("field `dataset_recovery[{i}].episodes`: {e}"))
        })?;
        let other_regime = set.scenario.is_some();
        let lowest = if other_regime { 0.0 } else { f64::MIN_POSITIVE };
        if !(set.dart_epsilon >= lowest && set.dart_epsilon <= 1.0) {
            return bad(
                "dart_epsilon",
                if other_regime {
                    format!("a probability in [0, 1], got {}", set.dart_epsilon)
                } else {
                    format!(
                        "a probability in (0, 1] (0 only for a set of another `scenario`), got {}",
                        set.dart_epsilon
                    )
                },
            );
        }
        if set.dart_noise == uwdt_dataset::DartNoise::Policy {
            return bad(
                "dart_noise",
                "\"uniform\" or \"faster\" (a study's recovery set names no behaviour policy)"
                    .into(),
            );
        }
        if seeds.contains(&set.seed) {
            return bad(
                "seed",
                format!(
                    "a run seed used by no other dataset of the study, got {}",
                    set.seed
                ),
            );
        }
        seeds.push(set.seed);
    }
    Ok(())
}

/// What the pipeline and the multi-seed study both check: the expert, the sequence
/// learners' settings, an evaluation seed that leaves room for every group, and episode
/// counts (each named by its field).
pub(crate) fn check_common(
    expert: &MctsConfig,
    sequence: &TrainFile,
    eval_seed: u64,
    counts: &[(&str, usize)],
) -> Result<()> {
    // each named as the study file spells it: `[expert]`, `[sequence.model]`, ...
    let within = |table: &str| {
        let table = table.to_string();
        move |e: &dyn std::fmt::Display| StudyError::Config(format!("table `[{table}]`: {e}"))
    };
    expert.validate().map_err(|e| within("expert")(&e))?;
    sequence
        .model
        .validate()
        .map_err(|e| within("sequence")(&e))?;
    check_plays_simulator(sequence.model.grid, sequence.model.actions)
        .map_err(|e| within("sequence")(&e))?;
    sequence
        .train
        .validate()
        .map_err(|e| within("sequence")(&e))?;
    sequence
        .student
        .validate()
        .map_err(|e| within("sequence")(&e))?;
    if eval_seed
        .checked_add(crate::methods::GROUPS.len() as u64)
        .is_none()
    {
        return Err(StudyError::Config(
            "field `eval_seed`: expected a seed below 2^64 − 4 (group i plays seed eval_seed + i)"
                .into(),
        ));
    }
    for (field, n) in counts {
        crate::check_episodes(*n)
            .map_err(|e| StudyError::Config(format!("field `{field}`: {e}")))?;
    }
    Ok(())
}

// ---- the multi-seed study (`uwdt seeds`, `seeds.toml`) ----

/// Everything the multi-seed study is made from (`seeds.toml` beside its report).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SeedsConfig {
    /// The scale it starts from: the pipeline preset whose dataset, training and entropy
    /// settings it takes.
    pub preset: Preset,
    pub expert: MctsConfig,
    pub dataset_episodes: usize,
    pub dataset_seed: u64,
    /// Extra expert datasets with recovery states, as in the pipeline (`study.toml`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub dataset_recovery: Vec<RecoverySet>,
    /// DT and UWDT settings; `train.seed` is replaced by each training seed, and the
    /// student's `r` and `w_max` by each cell of the ablation.
    pub sequence: TrainFile,
    /// Training seeds (network initialisation, train / validation split, batch order,
    /// dropout): each gets its own DT and its own students.
    pub train_seeds: Vec<u64>,
    /// The weighting's ablation grid: every `r` (desired largest / smallest weight ratio)
    /// with every `w_max` (the weight ceiling). The paper's cell is r = 1.3, w_max = 1.5.
    pub ratios: Vec<f64>,
    pub ceilings: Vec<f64>,
    /// The training seeds that get every cell of the grid; the others get only its first
    /// cell (`ratios[0]`, `ceilings[0]`: the paper's). Left out: every seed gets every
    /// cell. At paper scale a cell is a 25–45-minute training, so the paper preset runs
    /// the ablation on one seed (docs/method.md, "At paper scale").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ablation_seeds: Option<Vec<u64>>,
    pub entropy_episodes: usize,
    pub entropy_seed: u64,
    /// Mixed-group evaluation episodes per network, on seed `eval_seed + 3` (the
    /// pipeline's mixed group: with the same dataset and settings, seed 0's DT row is the
    /// pipeline's DT).
    pub eval_episodes: usize,
    pub eval_seed: u64,
    /// As in the pipeline's `study.toml`.
    #[serde(
        serialize_with = "uwdt_sim::scenario::serialize_named",
        deserialize_with = "uwdt_sim::scenario::deserialize_named"
    )]
    pub scenario: ScenarioConfig,
}

impl SeedsConfig {
    /// The pipeline preset's settings, three training seeds, the ablation r ∈ {1.3, 2, 4}
    /// × w_max ∈ {1.5, 3}, 500 evaluation episodes.
    pub fn of(preset: Preset, scenario: ScenarioName) -> Self {
        let s = StudyConfig::of(preset, scenario);
        Self {
            preset,
            expert: s.expert,
            dataset_episodes: s.dataset_episodes,
            dataset_seed: s.dataset_seed,
            dataset_recovery: s.dataset_recovery,
            sequence: s.sequence,
            train_seeds: vec![0, 1, 2],
            ratios: vec![1.3, 2.0, 4.0],
            ceilings: vec![1.5, 3.0],
            ablation_seeds: match preset {
                Preset::Paper => Some(vec![0]),
                Preset::Quick => None,
            },
            entropy_episodes: s.entropy_episodes,
            entropy_seed: s.entropy_seed,
            // the committed tight studies played 500; the reports now play 2,000
            eval_episodes: match scenario {
                ScenarioName::Tight => 500,
                ScenarioName::Calibrated => DEFAULT_MIXED_EPISODES,
            },
            eval_seed: s.eval_seed,
            scenario: s.scenario,
        }
    }

    pub fn validate(&self) -> Result<()> {
        check_common(
            &self.expert,
            &self.sequence,
            self.eval_seed,
            &[
                ("dataset_episodes", self.dataset_episodes),
                ("entropy_episodes", self.entropy_episodes),
                ("eval_episodes", self.eval_episodes),
            ],
        )?;
        check_recovery(&self.dataset_recovery, self.dataset_seed)?;
        check_scenario(&self.scenario)?;
        let field = |name: &str, what: &str| {
            Err(StudyError::Config(format!(
                "field `{name}`: expected {what}"
            )))
        };
        if self.train_seeds.is_empty() {
            return field("train_seeds", "at least one training seed");
        }
        let mut seeds = self.train_seeds.clone();
        seeds.sort_unstable();
        seeds.dedup();
        if seeds.len() != self.train_seeds.len() {
            return field("train_seeds", "distinct seeds");
        }
        if let Some(a) = &self.ablation_seeds {
            let mut distinct = a.clone();
            distinct.sort_unstable();
            distinct.dedup();
            if a.is_empty() || distinct.len() != a.len() || a.iter().any(|s| !seeds.contains(s)) {
                return field(
                    "ablation_seeds",
                    "distinct seeds out of `train_seeds` (at least one; leave the field out \
                     for every seed)",
                );
            }
        }
        for (name, xs) in [("ratios", &self.ratios), ("ceilings", &self.ceilings)] {
            if xs.is_empty() || xs.iter().any(|x| !(x.is_finite() && *x > 1.0)) {
                return field(name, "a non-empty list of numbers above 1");
            }
            let mut names: Vec<String> = xs.iter().map(|x| number(*x)).collect();
            names.sort();
            names.dedup();
            if names.len() != xs.len() {
                return field(name, "distinct values");
            }
        }
        Ok(())
    }

    pub fn to_toml(&self) -> Result<String> {
        toml::to_string(self).map_err(StudyError::toml("the multi-seed study configuration"))
    }

    /// The ablation's cells, in report order (r outer, w_max inner).
    pub(crate) fn cells(&self) -> Vec<(f64, f64)> {
        self.ratios
            .iter()
            .flat_map(|r| self.ceilings.iter().map(move |w| (*r, *w)))
            .collect()
    }

    /// The cells that training seed `seed` gets: all of them, or only the first when
    /// `ablation_seeds` leaves it out.
    pub(crate) fn cells_of(&self, seed: u64) -> Vec<(f64, f64)> {
        let mut cells = self.cells();
        if self
            .ablation_seeds
            .as_ref()
            .is_some_and(|a| !a.contains(&seed))
        {
            cells.truncate(1);
        }
        cells
    }

    /// How many trainings the study makes (DT and students, every seed).
    pub(crate) fn trainings(&self) -> usize {
        self.train_seeds
            .iter()
            .map(|&s| 1 + self.cells_of(s).len())
            .sum()
    }
}

/// A number as a folder name and label (shortest form: 1.3, 2, 4).
pub(crate) fn number(x: f64) -> String {
    format!("{x}")
}

/// The folder of the ablation cell (r, w_max): `uwdt-r1.3-w1.5`.
pub(crate) fn cell_name(r: f64, w: f64) -> String {
    format!("uwdt-r{}-w{}", number(r), number(w))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn set(seed: u64) -> RecoverySet {
        RecoverySet {
            episodes: 10,
            seed,
            dart_epsilon: 0.5,
            dart_noise: uwdt_dataset::DartNoise::Faster,
            scenario: None,
        }
    }

    /// A bad value in a sub-table is named as the study file spells it: its table first.
    #[test]
    fn a_bad_value_is_named_by_its_table() {
        let good = StudyConfig::of(Preset::Quick, ScenarioName::Calibrated);
        let mut c = good.clone();
        c.sequence.train.epochs = 0;
        let e = c.validate().unwrap_err().to_string();
        assert!(
            e.contains("table `[sequence]`") && e.contains("epochs"),
            "{e}"
        );
        let mut c = good.clone();
        c.expert.budget = 0;
        let e = c.validate().unwrap_err().to_string();
        assert!(
            e.contains("table `[expert]`") && e.contains("budget"),
            "{e}"
        );
        let mut c = good;
        c.baselines.cql.batch_size = 0;
        let e = c.validate().unwrap_err().to_string();
        assert!(
            e.contains("table `[baselines]`") && e.contains("batch_size"),
            "{e}"
        );
    }

    /// The expert's smaller evaluation: set only where a preset needs the time (quick,
    /// calibrated), at most the others' counts, absent from the study file when unset (so
    /// earlier files and hashes stand), and a zero is refused by name.
    #[test]
    fn the_experts_evaluation_is_at_most_the_others() {
        let quick = StudyConfig::of(Preset::Quick, ScenarioName::Calibrated);
        assert_eq!(quick.expert_eval_episodes(), (100, 500));
        let text = quick.to_toml().unwrap();
        assert!(text.contains("eval_expert_mixed_episodes = 500"), "{text}");
        let back: StudyConfig = toml::from_str(&text).unwrap();
        assert_eq!(back.expert_eval_episodes(), (100, 500));
        for preset in [Preset::Paper, Preset::Quick] {
            let other = StudyConfig::of(preset, ScenarioName::Tight);
            assert_eq!(
                other.expert_eval_episodes(),
                (other.eval_episodes_per_density, other.eval_mixed_episodes)
            );
            assert!(!other.to_toml().unwrap().contains("eval_expert"));
        }
        let paper = StudyConfig::of(Preset::Paper, ScenarioName::Calibrated);
        assert!(!paper.to_toml().unwrap().contains("eval_expert"));
        let mut fewer = quick.clone();
        fewer.eval_episodes_per_density = 50;
        assert_eq!(fewer.expert_eval_episodes(), (50, 500));
        let mut zero = quick;
        zero.eval_expert_mixed_episodes = Some(0);
        let e = zero.validate().unwrap_err().to_string();
        assert!(e.contains("eval_expert_mixed_episodes"), "{e}");
    }

    /// Recovery sets are written only when there are some (earlier study files and
    /// hashes stand), read back from `[[dataset_recovery]]` tables, and each bad field is
    /// named with the set's index.
    #[test]
    fn recovery_sets_round_trip_and_name_their_bad_fields() {
        let plain = StudyConfig::of(Preset::Quick, ScenarioName::Tight);
        assert!(!plain.to_toml().unwrap().contains("dataset_recovery"));
        let mut c = plain.clone();
        c.dataset_recovery = vec![set(5), set(6)];
        c.validate().unwrap();
        let back: StudyConfig = toml::from_str(&c.to_toml().unwrap()).unwrap();
        assert_eq!(back.dataset_recovery, c.dataset_recovery);
        let good = set(6);
        let cases = [
            (
                RecoverySet {
                    dart_epsilon: 0.0,
                    ..good.clone()
                },
                "`dataset_recovery[1].dart_epsilon`",
            ),
            (
                RecoverySet {
                    dart_noise: uwdt_dataset::DartNoise::Policy,
                    ..good.clone()
                },
                "`dataset_recovery[1].dart_noise`",
            ),
            (set(5), "`dataset_recovery[1].seed`"),
            (
                RecoverySet {
                    episodes: 0,
                    ..good.clone()
                },
                "`dataset_recovery[1].episodes`",
            ),
        ];
        for (spoilt, field) in cases {
            let mut bad = c.clone();
            bad.dataset_recovery[1] = spoilt;
            let e = bad.validate().unwrap_err().to_string();
            assert!(e.contains(field), "{e}");
        }
        let mut clash = c.clone();
        clash.dataset_recovery[0].seed = clash.dataset_seed;
        assert!(clash
            .validate()
            .unwrap_err()
            .to_string()
            .contains("`dataset_recovery[0].seed`"));
    }

    #[test]
    fn the_default_grid_is_the_issues_ablation() {
        let c = SeedsConfig::of(Preset::Paper, ScenarioName::Tight);
        c.validate().unwrap();
        assert_eq!(c.train_seeds.len(), 3);
        let names: Vec<String> = c.cells().iter().map(|&(r, w)| cell_name(r, w)).collect();
        assert_eq!(
            names,
            [
                "uwdt-r1.3-w1.5",
                "uwdt-r1.3-w3",
                "uwdt-r2-w1.5",
                "uwdt-r2-w3",
                "uwdt-r4-w1.5",
                "uwdt-r4-w3"
            ]
        );
    }

    /// The paper preset runs the ablation on seed 0 only: 3 DTs, 3 paper-cell students and
    /// the other five cells once (11 trainings, not 21).
    #[test]
    fn only_the_ablation_seeds_get_every_cell() {
        let c = SeedsConfig::of(Preset::Paper, ScenarioName::Tight);
        assert_eq!(c.cells_of(0).len(), 6);
        assert_eq!(c.cells_of(1), vec![(1.3, 1.5)]);
        assert_eq!(c.trainings(), 11);
        let mut q = SeedsConfig::of(Preset::Quick, ScenarioName::Tight);
        assert_eq!(q.trainings(), 21);
        q.ablation_seeds = Some(vec![3]);
        let e = q.validate().unwrap_err().to_string();
        assert!(e.contains("`ablation_seeds`"), "{e}");
        q.ablation_seeds = Some(vec![]);
        assert!(q.validate().is_err());
    }

    #[test]
    fn bad_grids_name_their_field() {
        let mut c = SeedsConfig::of(Preset::Quick, ScenarioName::Tight);
        c.ratios = vec![1.3, 0.5];
        assert!(c.validate().unwrap_err().to_string().contains("`ratios`"));
        let mut c = SeedsConfig::of(Preset::Quick, ScenarioName::Tight);
        c.train_seeds = vec![1, 1];
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("`train_seeds`"));
        let mut c = SeedsConfig::of(Preset::Quick, ScenarioName::Tight);
        c.ceilings = vec![];
        assert!(c.validate().unwrap_err().to_string().contains("`ceilings`"));
    }
}
