//! The environments without Python: one seeded episode stream per environment
//! ([`EnvCore`]) and a batch of them stepped in parallel with gymnasium's next-step
//! autoreset ([`VecCore`]). The Python classes in `lib.rs` only convert arguments and
//! results, so everything here is plain Rust and tested as such.

use rayon::prelude::*;
use std::sync::Arc;
use uwdt_policy::episode_seed;
use uwdt_sim::observation::{KinematicsConfig, OccupancyGrid};
use uwdt_sim::scenario::{Density, ScenarioConfig, ScenarioName, MAX_INTERACT};
use uwdt_sim::state::{ScenarioInfo, StateJson};
use uwdt_sim::{Info, MetaAction, ObservationKind, RoadNetwork, StepResult, World};

/// A bad argument, naming the field: raised as `ValueError` in Python.
#[derive(Debug, Clone, PartialEq)]
pub struct BadInput(pub String);

impl std::fmt::Display for BadInput {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

fn bad(m: impl Into<String>) -> BadInput {
    BadInput(m.into())
}

/// Parses JSON; the error starts with the path of the bad field (`.vehicles[0].speed:
/// invalid type …`), or `: …` when the text is not JSON at all.
fn from_json<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, String> {
    let de = &mut serde_json::Deserializer::from_str(text);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        if path == "." || path.is_empty() {
            format!(": {inner}")
        } else {
            format!(".{path}: {inner}")
        }
    })
}

/// As [`from_json`], for TOML.
fn from_toml<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, String> {
    let de = toml::Deserializer::new(text);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        let m = inner.message().to_string();
        if path == "." || path.is_empty() {
            format!(": {m}")
        } else {
            format!(": field `{path}`: {m}")
        }
    })
}

/// What every environment of a kind shares: the road, the scenario, the observation.
#[derive(Debug)]
pub struct Settings {
    pub net: Arc<RoadNetwork>,
    pub scenario: ScenarioConfig,
    pub kind: ObservationKind,
    grid: OccupancyGrid,
    kinematics: KinematicsConfig,
}

/// Which text a scenario configuration came in.
pub enum ConfigText<'a> {
    /// A scenario TOML file's text (the `uwdt --config` format), with its path for errors.
    Toml { text: &'a str, origin: &'a str },
    /// The same fields as JSON (a Python dict, dumped).
    Json(&'a str),
}

impl Settings {
    /// `scenario` names the scenario (`calibrated`, the default, or `tight`); a config is
    /// read over it when it names one (a dict, partial by nature, over `calibrated` when
    /// none is named; a TOML file as `uwdt --config` reads it).
    pub fn new(
        config: Option<ConfigText>,
        scenario: Option<&str>,
        observation: &str,
    ) -> Result<Self, BadInput> {
        let kind = match observation {
            "grid" => ObservationKind::Grid,
            "kinematics" => ObservationKind::Kinematics,
            "none" => ObservationKind::None,
            other => {
                return Err(bad(format!(
                    "observation: {other:?}, expected \"grid\", \"kinematics\" or \"none\""
                )))
            }
        };
        let name = scenario
            .map(|s| s.parse::<ScenarioName>())
            .transpose()
            .map_err(|e| bad(format!("scenario: {e}")))?;
        let net = Arc::new(RoadNetwork::roundabout());
        let (scenario, origin) = match config {
            None => {
                let name = name.unwrap_or(ScenarioName::Calibrated);
                (name.config(), format!("the {name} scenario"))
            }
            Some(ConfigText::Toml { text, origin }) => {
                let table: serde_json::Value =
                    from_toml(text).map_err(|e| bad(format!("config {origin}{e}")))?;
                (
                    ScenarioConfig::from_table(table, name)
                        .map_err(|e| bad(format!("config {origin}: {e}")))?,
                    format!("config {origin}"),
                )
            }
            Some(ConfigText::Json(text)) => {
                let table: serde_json::Value =
                    from_json(text).map_err(|e| bad(format!("config{e}")))?;
                // a dict that names no scenario, given none, is read over calibrated
                let base = match (name, table.get("name")) {
                    (None, None) => Some(ScenarioName::Calibrated),
                    (n, _) => n,
                };
                (
                    ScenarioConfig::from_table(table, base)
                        .map_err(|e| bad(format!("config: {e}")))?,
                    "config".to_string(),
                )
            }
        };
        scenario
            .validate(&net)
            .map_err(|e| bad(format!("{origin}: {e}")))?;
        Ok(Self {
            net,
            scenario,
            kind,
            grid: uwdt_dataset::paper_grid(),
            kinematics: KinematicsConfig::default(),
        })
    }

    /// The observation's shape (highway-env's).
    pub fn shape(&self) -> Vec<usize> {
        self.kind.shape()
    }

    /// Values in one observation.
    pub fn obs_len(&self) -> usize {
        self.shape().iter().product()
    }

    fn observe(&self, world: &World, out: &mut [f32]) {
        match self.kind {
            ObservationKind::Grid => self.grid.observe_into(world, out),
            ObservationKind::Kinematics => out.copy_from_slice(&self.kinematics.observe(world)),
            ObservationKind::None => {}
        }
    }
}

/// How the next episode starts (`reset`'s `options`).
#[derive(Clone, Debug, Default)]
pub struct ResetOptions {
    pub density: Option<Density>,
    pub n_interact: Option<usize>,
    /// Start from this world state instead of sampling the scenario.
    pub state: Option<StateJson>,
    /// Play the episode of this scenario seed (what `info["episode_seed"]` and a dataset's
    /// episodes record) instead of the stream's next; the stream does not move.
    pub episode_seed: Option<u64>,
}

impl ResetOptions {
    pub fn density(name: &str) -> Result<Density, BadInput> {
        match name {
            "low" => Ok(Density::Low),
            "medium" => Ok(Density::Medium),
            "high" => Ok(Density::High),
            other => Err(bad(format!(
                "options[\"density\"]: {other:?}, expected \"low\", \"medium\" or \"high\""
            ))),
        }
    }

    pub fn state(json: &str) -> Result<StateJson, BadInput> {
        from_json(json).map_err(|e| {
            bad(format!(
                "options[\"state\"]{e} (expected a world state in the golden-trace schema)"
            ))
        })
    }
}

/// What `reset` and `step` report beside the observation.
#[derive(Clone, Debug, PartialEq)]
pub struct Report {
    pub info: Info,
    /// The episode's scenario seed (`None` for an episode started from a given state).
    pub episode_seed: Option<u64>,
    pub scenario: ScenarioInfo,
    /// Set by `step`.
    pub step: Option<StepReport>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct StepReport {
    pub action: MetaAction,
    pub reward: f64,
    pub raw_reward: f64,
    pub terminated: bool,
    pub truncated: bool,
}

impl From<(&StepResult, MetaAction)> for StepReport {
    fn from((r, action): (&StepResult, MetaAction)) -> Self {
        Self {
            action,
            reward: r.reward,
            raw_reward: r.raw_reward,
            terminated: r.terminated,
            truncated: r.truncated,
        }
    }
}

/// The episode being played.
#[derive(Clone, Debug)]
pub struct Episode {
    pub world: World,
    pub seed: Option<u64>,
    pub scenario: ScenarioInfo,
    pub done: bool,
    pub steps: usize,
    pub total_reward: f64,
    pub last: Option<StepReport>,
}

impl Episode {
    /// The world now as a golden-trace state (`options["state"]`, snapshots).
    pub fn state(&self) -> StateJson {
        StateJson::from_world(
            &self.world,
            self.seed,
            self.scenario.clone(),
            Default::default(),
        )
    }

    /// A top-down picture of the world now, with the episode's head-up display.
    pub fn frame(&self, scale: f64, title: &str) -> uwdt_render::RgbImage {
        let hud = uwdt_render::Hud {
            step: self.steps,
            max_steps: self.world.config.max_decisions() as usize,
            speed: self.world.ego().speed,
            action: self.last.as_ref().map(|s| s.action),
            reward: self.last.as_ref().map_or(0.0, |s| s.reward),
            total: self.total_reward,
            crashed: self.world.ego().crashed,
            arrived: self.world.arrived,
        };
        uwdt_render::rgb_frame(&self.world, scale, title, &hud)
    }
}

/// One environment: a stream of episodes. `reset(seed = S)` starts episode 0 of run seed
/// `S`, whose scenario seed is `episode_seed(S, 0)`; each later `reset()` without a seed
/// starts the next episode of the same run — the episodes `uwdt eval --seed S` plays. An
/// environment never seeded plays run seed 0 (the Python classes give it one drawn from
/// the operating system's entropy first, as gymnasium does).
#[derive(Clone, Debug)]
pub struct EnvCore {
    pub settings: Arc<Settings>,
    run_seed: u64,
    next_episode: usize,
    pub episode: Option<Episode>,
}

/// An environment as text (what `pickle` and `copy.deepcopy` carry): the stream's
/// position and the episode being played — its world as a golden-trace state, with what
/// that schema leaves out (the arrival flag, the distance so far) beside it.
#[derive(serde::Serialize, serde::Deserialize)]
struct Snapshot {
    run_seed: u64,
    next_episode: usize,
    episode: Option<EpisodeSnapshot>,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct EpisodeSnapshot {
    state: StateJson,
    arrived: bool,
    distance_travelled: f64,
    seed: Option<u64>,
    scenario: ScenarioInfo,
    done: bool,
    steps: usize,
    total_reward: f64,
    /// The last step's (action id, reward, raw reward, terminated, truncated).
    last: Option<(usize, f64, f64, bool, bool)>,
}

impl EnvCore {
    pub fn new(settings: Arc<Settings>) -> Self {
        Self {
            settings,
            run_seed: 0,
            next_episode: 0,
            episode: None,
        }
    }

    /// This environment as text, for [`EnvCore::restore`].
    pub fn snapshot(&self) -> String {
        let episode = self.episode.as_ref().map(|e| EpisodeSnapshot {
            state: e.state(),
            arrived: e.world.arrived,
            distance_travelled: e.world.distance_travelled,
            seed: e.seed,
            scenario: e.scenario.clone(),
            done: e.done,
            steps: e.steps,
            total_reward: e.total_reward,
            last: e.last.as_ref().map(|l| {
                (
                    l.action.id(),
                    l.reward,
                    l.raw_reward,
                    l.terminated,
                    l.truncated,
                )
            }),
        });
        serde_json::to_string(&Snapshot {
            run_seed: self.run_seed,
            next_episode: self.next_episode,
            episode,
        })
        .expect("a snapshot is plain data")
    }

    /// Takes the stream position and the episode of a [`EnvCore::snapshot`] (of an
    /// environment with the same settings).
    pub fn restore(&mut self, text: &str) -> Result<(), BadInput> {
        let snap: Snapshot =
            serde_json::from_str(text).map_err(|e| bad(format!("an environment snapshot: {e}")))?;
        let episode = match snap.episode {
            None => None,
            Some(e) => {
                let mut world = e
                    .state
                    .to_world(self.settings.net.clone())
                    .map_err(|err| bad(format!("an environment snapshot's world: {err}")))?;
                world.arrived = e.arrived;
                world.distance_travelled = e.distance_travelled;
                let last = match e.last {
                    None => None,
                    Some((a, reward, raw_reward, terminated, truncated)) => Some(StepReport {
                        action: MetaAction::from_id(a)
                            .ok_or_else(|| bad(format!("an environment snapshot: action {a}")))?,
                        reward,
                        raw_reward,
                        terminated,
                        truncated,
                    }),
                };
                Some(Episode {
                    world,
                    seed: e.seed,
                    scenario: e.scenario,
                    done: e.done,
                    steps: e.steps,
                    total_reward: e.total_reward,
                    last,
                })
            }
        };
        self.run_seed = snap.run_seed;
        self.next_episode = snap.next_episode;
        self.episode = episode;
        Ok(())
    }

    /// Starts an episode and writes its first observation into `obs`.
    pub fn reset(
        &mut self,
        seed: Option<u64>,
        options: &ResetOptions,
        obs: &mut [f32],
    ) -> Result<Report, BadInput> {
        let s = &self.settings;
        let (world, episode_seed_used, scenario) = match &options.state {
            Some(state) => {
                if seed.is_some() {
                    return Err(bad(
                        "seed: a reset from options[\"state\"] draws nothing; give a seed or a state, not both",
                    ));
                }
                if options.density.is_some() || options.n_interact.is_some() {
                    return Err(bad(
                        "options: \"state\" fixes the traffic; give it without \"density\" or \"n_interact\"",
                    ));
                }
                if options.episode_seed.is_some() {
                    return Err(bad(
                        "options: \"state\" and \"episode_seed\" both say where the episode starts; give one",
                    ));
                }
                let world = state
                    .to_world(s.net.clone())
                    .map_err(|e| bad(format!("options[\"state\"]: {e}")))?;
                (world, None, state.scenario.clone())
            }
            None => {
                let mut config = std::borrow::Cow::Borrowed(&s.scenario);
                if let Some(n) = options.n_interact {
                    if n > MAX_INTERACT {
                        return Err(bad(format!(
                            "options[\"n_interact\"]: {n}, expected 0 to {MAX_INTERACT}"
                        )));
                    }
                    config.to_mut().force_n_interact = Some(n);
                    config
                        .validate(&s.net)
                        .map_err(|e| bad(format!("options[\"n_interact\"]: {e}")))?;
                }
                let es = match options.episode_seed {
                    Some(es) => {
                        if seed.is_some() {
                            return Err(bad(
                                "seed: options[\"episode_seed\"] names the episode; give a seed or an episode seed, not both",
                            ));
                        }
                        es
                    }
                    None => {
                        if let Some(seed) = seed {
                            self.run_seed = seed;
                            self.next_episode = 0;
                        }
                        let es = episode_seed(self.run_seed, self.next_episode);
                        // counted even if it fails, so that the next reset draws another episode
                        self.next_episode += 1;
                        es
                    }
                };
                let sc = config
                    .sample(&s.net, es, options.density)
                    .map_err(|e| bad(format!("the scenario: {e}")))?;
                (sc.world, Some(es), sc.info)
            }
        };
        check_len(obs, s.obs_len())?;
        s.observe(&world, obs);
        let info = world.reset_info();
        let done = world.is_done();
        self.episode = Some(Episode {
            world,
            seed: episode_seed_used,
            scenario: scenario.clone(),
            done,
            steps: 0,
            total_reward: 0.0,
            last: None,
        });
        Ok(Report {
            info,
            episode_seed: episode_seed_used,
            scenario,
            step: None,
        })
    }

    /// Plays one decision and writes the next observation into `obs`.
    pub fn step(&mut self, action: i64, obs: &mut [f32]) -> Result<Report, BadInput> {
        let a = usize::try_from(action)
            .ok()
            .and_then(MetaAction::from_id)
            .ok_or_else(|| {
                bad(format!(
                    "action: {action}, expected an integer 0 to 4 (LANE_LEFT, IDLE, LANE_RIGHT, FASTER, SLOWER)"
                ))
            })?;
        check_len(obs, self.settings.obs_len())?;
        let Some(ep) = self.episode.as_mut() else {
            return Err(bad("step: call reset() before the first step"));
        };
        if ep.done {
            return Err(bad(
                "step: the episode has ended (terminated or truncated): call reset()",
            ));
        }
        let r = ep.world.step(a);
        let rep = StepReport::from((&r, a));
        ep.done = r.done();
        ep.steps += 1;
        ep.total_reward += r.reward;
        ep.last = Some(rep.clone());
        self.settings.observe(&ep.world, obs);
        Ok(Report {
            info: r.info,
            episode_seed: ep.seed,
            scenario: ep.scenario.clone(),
            step: Some(rep),
        })
    }
}

/// Every environment's result, or the error of the lowest-numbered one that failed: rayon's
/// `collect::<Result<_>>()` returns whichever error a thread meets first, so the message
/// would name a different environment from run to run.
pub(crate) fn first_error_in_order<T, E: Send>(
    results: impl rayon::iter::IndexedParallelIterator<Item = Result<T, E>>,
) -> Result<Vec<T>, E>
where
    T: Send,
{
    let all: Vec<Result<T, E>> = results.collect();
    all.into_iter().collect()
}

fn check_len(obs: &[f32], n: usize) -> Result<(), BadInput> {
    if obs.len() != n {
        return Err(bad(format!(
            "observation buffer: {} values, expected {n}",
            obs.len()
        )));
    }
    Ok(())
}

/// What one vectorised step reports per environment.
#[derive(Clone, Debug, PartialEq)]
pub struct VecStep {
    pub reward: f64,
    pub terminated: bool,
    pub truncated: bool,
    /// This step was an automatic reset (the action was ignored).
    pub reset: bool,
    pub report: Report,
}

/// N environments stepped together in a thread pool, with gymnasium 1.x's next-step
/// autoreset: the step after an environment's episode ended resets it (its action is
/// ignored; reward 0, not terminated, not truncated). Environment `i` of `reset(seed = S)`
/// is a single environment reset with seed `S + i`, so the batch equals N single
/// environments whatever the thread count.
pub struct VecCore {
    pub envs: Vec<EnvCore>,
    pool: rayon::ThreadPool,
}

/// Most environments in one batch.
pub const MAX_ENVS: usize = 4096;

impl VecCore {
    pub fn new(
        settings: Arc<Settings>,
        n: usize,
        threads: Option<usize>,
    ) -> Result<Self, BadInput> {
        if !(1..=MAX_ENVS).contains(&n) {
            return Err(bad(format!("num_envs: {n}, expected 1 to {MAX_ENVS}")));
        }
        let mut b = rayon::ThreadPoolBuilder::new();
        if let Some(t) = threads {
            let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
            let most = (4 * cores).max(64);
            if !(1..=most).contains(&t) {
                return Err(bad(format!(
                    "threads: {t}, expected 1 to {most} (this machine has {cores} cores)"
                )));
            }
            b = b.num_threads(t);
        }
        let pool = b
            .build()
            .map_err(|e| bad(format!("threads: cannot start the thread pool: {e}")))?;
        Ok(Self {
            envs: vec![EnvCore::new(settings); n],
            pool,
        })
    }

    pub fn len(&self) -> usize {
        self.envs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    fn obs_len(&self) -> usize {
        self.envs[0].settings.obs_len()
    }

    /// Resets every environment (environment `i` with seed `seeds[i]`, if given, or from
    /// the world state `states[i]`, if given) into the rows of `obs` (`len() × obs_len`).
    pub fn reset(
        &mut self,
        seeds: Option<&[Option<u64>]>,
        states: Option<&[Option<StateJson>]>,
        options: &ResetOptions,
        obs: &mut [f32],
    ) -> Result<Vec<Report>, BadInput> {
        let n = self.len();
        if let Some(s) = seeds {
            if s.len() != n {
                return Err(bad(format!("seed: {} seeds for {n} environments", s.len())));
            }
        }
        if let Some(s) = states {
            if s.len() != n {
                return Err(bad(format!(
                    "options[\"state\"]: {} states for {n} environments",
                    s.len()
                )));
            }
        }
        let m = self.obs_len();
        check_len(obs, n * m)?;
        self.pool.install(|| {
            first_error_in_order(
                self.envs
                    .par_iter_mut()
                    .zip(rows(obs, n, m))
                    .enumerate()
                    .map(|(i, (env, row))| {
                        let seed = seeds.and_then(|s| s[i]);
                        match states.and_then(|s| s[i].as_ref()) {
                            Some(state) => {
                                let mine = ResetOptions {
                                    state: Some(state.clone()),
                                    ..options.clone()
                                };
                                env.reset(seed, &mine, row)
                                    .map_err(|e| bad(format!("environment {i}: {}", e.0)))
                            }
                            None => env.reset(seed, options, row),
                        }
                    }),
            )
        })
    }

    /// Resets only the environments `indices` (each to the next episode of its stream, as
    /// `reset()` without a seed) into the rows of `obs` (`indices.len() × obs_len`): what a
    /// same-step autoreset (Stable-Baselines3's `VecEnv`) does to the episodes that ended.
    pub fn reset_some(
        &mut self,
        indices: &[usize],
        obs: &mut [f32],
    ) -> Result<Vec<Report>, BadInput> {
        let n = self.len();
        let mut seen = vec![false; n];
        for &i in indices {
            if i >= n {
                return Err(bad(format!("indices: {i}, expected 0 to {}", n - 1)));
            }
            if std::mem::replace(&mut seen[i], true) {
                return Err(bad(format!("indices: {i} given twice")));
            }
        }
        let m = self.obs_len();
        check_len(obs, indices.len() * m)?;
        let none = ResetOptions::default();
        let mut chosen: Vec<(usize, &mut EnvCore)> = self
            .envs
            .iter_mut()
            .enumerate()
            .filter(|(i, _)| seen[*i])
            .collect();
        // in the order given, whatever the environments' order
        chosen.sort_by_key(|(i, _)| indices.iter().position(|j| j == i));
        self.pool.install(|| {
            first_error_in_order(
                chosen
                    .par_iter_mut()
                    .zip(rows(obs, indices.len(), m))
                    .map(|((_, env), row)| env.reset(None, &none, row)),
            )
        })
    }

    /// The episode of every environment (an error naming the first never reset).
    pub fn episodes(&self, what: &str) -> Result<Vec<&Episode>, BadInput> {
        self.envs
            .iter()
            .enumerate()
            .map(|(i, e)| {
                e.episode.as_ref().ok_or_else(|| {
                    bad(format!(
                        "{what}: environment {i} was never reset: call reset() first"
                    ))
                })
            })
            .collect()
    }

    /// Every environment's picture ([`Episode::frame`]), drawn in the pool.
    pub fn frames(&self, scale: f64, title: &str) -> Result<Vec<uwdt_render::RgbImage>, BadInput> {
        let episodes = self.episodes("render")?;
        Ok(self
            .pool
            .install(|| episodes.par_iter().map(|e| e.frame(scale, title)).collect()))
    }

    /// Steps every environment with its action (or resets those whose episode ended).
    pub fn step(&mut self, actions: &[i64], obs: &mut [f32]) -> Result<Vec<VecStep>, BadInput> {
        let n = self.len();
        if actions.len() != n {
            return Err(bad(format!(
                "actions: {} actions for {n} environments",
                actions.len()
            )));
        }
        if let Some((i, a)) = actions
            .iter()
            .enumerate()
            .find(|(_, &a)| !(0..5).contains(&a))
        {
            return Err(bad(format!(
                "actions[{i}]: {a}, expected an integer 0 to 4 (LANE_LEFT, IDLE, LANE_RIGHT, FASTER, SLOWER)"
            )));
        }
        if let Some(i) = self.envs.iter().position(|e| e.episode.is_none()) {
            return Err(bad(format!(
                "step: environment {i} was never reset: call reset() first"
            )));
        }
        let m = self.obs_len();
        check_len(obs, n * m)?;
        let none = ResetOptions::default();
        self.pool.install(|| {
            first_error_in_order(
                self.envs
                    .par_iter_mut()
                    .zip(rows(obs, n, m))
                    .zip(actions.par_iter())
                    .map(|((env, row), &a)| {
                        if env.episode.as_ref().is_some_and(|e| e.done) {
                            let report = env.reset(None, &none, row)?;
                            Ok(VecStep {
                                reward: 0.0,
                                terminated: false,
                                truncated: false,
                                reset: true,
                                report,
                            })
                        } else {
                            let report = env.step(a, row)?;
                            let s = report.step.as_ref().expect("a step report");
                            Ok(VecStep {
                                reward: s.reward,
                                terminated: s.terminated,
                                truncated: s.truncated,
                                reset: false,
                                report,
                            })
                        }
                    }),
            )
        })
    }
}

/// The batch's rows, one per environment (of length 0 for the empty observation).
fn rows(obs: &mut [f32], n: usize, m: usize) -> Vec<&mut [f32]> {
    if m == 0 {
        (0..n).map(|_| <&mut [f32]>::default()).collect()
    } else {
        obs.chunks_mut(m).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings() -> Arc<Settings> {
        Arc::new(Settings::new(None, None, "grid").unwrap())
    }

    #[test]
    fn the_stream_of_episodes_is_uwdt_evals() {
        let s = settings();
        let mut env = EnvCore::new(s.clone());
        let mut obs = vec![0f32; s.obs_len()];
        let r0 = env
            .reset(Some(777), &ResetOptions::default(), &mut obs)
            .unwrap();
        let r1 = env.reset(None, &ResetOptions::default(), &mut obs).unwrap();
        assert_eq!(r0.episode_seed, Some(episode_seed(777, 0)));
        assert_eq!(r1.episode_seed, Some(episode_seed(777, 1)));
        let again = env
            .reset(Some(777), &ResetOptions::default(), &mut obs)
            .unwrap();
        assert_eq!(again, r0);
    }

    #[test]
    fn bad_actions_and_order_are_named() {
        let s = settings();
        let mut env = EnvCore::new(s.clone());
        let mut obs = vec![0f32; s.obs_len()];
        assert!(env.step(1, &mut obs).unwrap_err().0.contains("reset()"));
        env.reset(Some(1), &ResetOptions::default(), &mut obs)
            .unwrap();
        assert!(env
            .step(5, &mut obs)
            .unwrap_err()
            .0
            .starts_with("action: 5"));
        assert!(env
            .step(-1, &mut obs)
            .unwrap_err()
            .0
            .starts_with("action: -1"));
        assert!(Settings::new(None, None, "pixels")
            .unwrap_err()
            .0
            .starts_with("observation"));
        let e = Settings::new(Some(ConfigText::Json(r#"{"ego_speedd": 3}"#)), None, "grid")
            .unwrap_err();
        assert!(e.0.contains("ego_speedd"), "{e}");
        let e = Settings::new(None, Some("loose"), "grid").unwrap_err();
        assert!(
            e.0.starts_with("scenario:") && e.0.contains("calibrated or tight"),
            "{e}"
        );
        // a dict is read over the scenario it names, calibrated when it names none
        let d = |json: &str, name: Option<&str>| {
            Settings::new(Some(ConfigText::Json(json)), name, "none")
                .map(|s| s.scenario)
                .map_err(|e| e.0)
        };
        let short = d(r#"{"env": {"duration": 5}}"#, None).unwrap();
        assert_eq!(short.env.duration, 5.0);
        assert_eq!(
            short.interact_upstream_range,
            ScenarioConfig::calibrated().interact_upstream_range
        );
        let tight = d(r#"{"env": {"duration": 5}}"#, Some("tight")).unwrap();
        assert_eq!(
            tight.interact_upstream_range,
            ScenarioConfig::tight().interact_upstream_range
        );
        assert_eq!(
            d(r#"{"name": "tight"}"#, None).unwrap(),
            ScenarioConfig::tight()
        );
        let clash = d(r#"{"name": "tight"}"#, Some("calibrated")).unwrap_err();
        assert!(clash.contains("name"), "{clash}");
    }

    #[test]
    fn the_batch_equals_single_environments_whatever_the_threads() {
        let s = settings();
        let m = s.obs_len();
        let n = 3;
        let run = |threads| {
            let mut v = VecCore::new(s.clone(), n, Some(threads)).unwrap();
            let mut obs = vec![0f32; n * m];
            let seeds: Vec<Option<u64>> = (0..n as u64).map(|i| Some(40 + i)).collect();
            v.reset(Some(&seeds), None, &ResetOptions::default(), &mut obs)
                .unwrap();
            let mut trace = vec![obs.clone()];
            for t in 0..40 {
                let actions: Vec<i64> = (0..n as i64).map(|i| (t + i) % 5).collect();
                let steps = v.step(&actions, &mut obs).unwrap();
                trace.push(obs.clone());
                trace.push(steps.iter().map(|s| s.reward as f32).collect());
            }
            trace
        };
        let one = run(1);
        assert_eq!(one, run(2));
        // environment 1 alone
        let mut env = EnvCore::new(s.clone());
        let mut obs = vec![0f32; m];
        env.reset(Some(41), &ResetOptions::default(), &mut obs)
            .unwrap();
        assert_eq!(&one[0][m..2 * m], &obs[..]);
        for t in 0..40 {
            let a = (t + 1) % 5;
            let reward = if env.episode.as_ref().unwrap().done {
                env.reset(None, &ResetOptions::default(), &mut obs).unwrap();
                0.0
            } else {
                env.step(a, &mut obs).unwrap().step.unwrap().reward
            };
            assert_eq!(&one[1 + 2 * t as usize][m..2 * m], &obs[..], "step {t}");
            assert_eq!(one[2 + 2 * t as usize][1], reward as f32);
        }
    }
}
