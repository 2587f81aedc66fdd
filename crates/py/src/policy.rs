//! `uwdt.load_policy`: the policy of any trained run folder (DT, UWDT, BC, CQL, SAC) or a
//! scripted one, played from Python one observation at a time.

use crate::core::BadInput;
use crate::{chain, exclusive};
use numpy::{PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;
use std::path::Path;
use std::sync::Mutex;
use uwdt_policy::{Decision, PolicyFactory, ScriptedKind, ScriptedPolicy};
use uwdt_sim::{Observation, ObservationKind};
use uwdt_train::{open_run, PlayOptions};

struct Player {
    policy: Box<dyn uwdt_policy::Policy>,
    /// Decisions made in this episode.
    steps: usize,
    last: Option<Decision>,
}

impl Player {
    fn new(policy: Box<dyn uwdt_policy::Policy>) -> Self {
        Self {
            policy,
            steps: 0,
            last: None,
        }
    }

    fn begin(&mut self, seed: u64) {
        self.policy.begin_episode(seed);
        self.steps = 0;
        self.last = None;
    }

    /// One decision: `reward` is what the previous action earned (`None` for the episode's
    /// first observation, required after it: a return-conditioned model counts its
    /// return-to-go down with it).
    fn decide(&mut self, obs: &Observation, reward: Option<f64>) -> Result<Decision, BadInput> {
        match (self.steps, reward) {
            (0, Some(_)) => {
                return Err(BadInput(
                    "reward: the first act() of an episode takes no reward (None)".into(),
                ))
            }
            (1.., None) => {
                return Err(BadInput(
                    "reward: required after the episode's first act(): the reward the previous action earned".into(),
                ))
            }
            (_, Some(r)) if !r.is_finite() => {
                return Err(BadInput(format!("reward: {r}, expected a finite number")))
            }
            _ => {}
        }
        if let Some(r) = reward {
            self.policy.observe_reward(r);
        }
        let d = self
            .policy
            .decide_observation(obs)
            .ok_or_else(|| BadInput("observation: the policy cannot decide from it".into()))?;
        self.steps += 1;
        self.last = Some(d);
        Ok(d)
    }
}

/// `observation` as the policy's input, checked: the shape it was trained on (`want`), finite.
fn observation_of(
    observation: &PyReadonlyArrayDyn<'_, f32>,
    want: Option<&[usize]>,
) -> PyResult<Observation> {
    let shape = observation.shape().to_vec();
    if let Some(want) = want {
        if shape != want {
            return Err(PyValueError::new_err(format!(
                "observation: shape {shape:?}, expected {want:?} (what this policy was trained on)"
            )));
        }
    }
    let data = observation.as_slice()?.to_vec();
    if let Some(x) = data.iter().find(|x| !x.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "observation: holds {x}, expected finite values"
        )));
    }
    Ok(Observation { shape, data })
}

/// A policy: `reset(seed)`, then `act(observation, reward)` once per decision.
#[pyclass(module = "uwdt._uwdt")]
pub struct Policy {
    player: Mutex<Player>,
    name: String,
    algorithm: String,
    /// The observation it needs: the grid's shape, or `None` for scripted policies.
    shape: Option<Vec<usize>>,
}

/// What a run folder or a scripted name holds: a maker of policies, and what it is.
struct Source {
    factory: Box<dyn PolicyFactory>,
    name: String,
    algorithm: String,
    /// The observation its policies need: the grid's shape, or `None` for scripted ones.
    shape: Option<Vec<usize>>,
}

/// Opens the run folder `run` (a trained DT, UWDT, BC, CQL or SAC run), or the scripted
/// policy named `run` (`idle`, `faster`, `slower`, `random`).
fn open(py: Python<'_>, run: &str, sample: bool, target_return: Option<f64>) -> PyResult<Source> {
    if let Some(k) = ScriptedKind::parse(run) {
        if sample || target_return.is_some() {
            return Err(PyValueError::new_err(format!(
                "sample, target_return: do not apply to the scripted policy {run:?}"
            )));
        }
        return Ok(Source {
            factory: Box::new(ScriptedPolicy::new(k)),
            name: run.to_string(),
            algorithm: "scripted".into(),
            shape: None,
        });
    }
    if let Some(t) = target_return {
        if !t.is_finite() {
            return Err(PyValueError::new_err(format!(
                "target_return: {t}, expected a finite number"
            )));
        }
    }
    let dir = Path::new(run);
    if !dir.is_dir() {
        return Err(PyValueError::new_err(format!(
            "run: {run:?} is neither a run folder nor a scripted policy (idle, faster, slower, random)"
        )));
    }
    let to_py = |e: uwdt_train::TrainError| match e {
        uwdt_train::TrainError::Io { .. } => PyOSError::new_err(chain(&e)),
        _ => PyValueError::new_err(chain(&e)),
    };
    let r = py.detach(|| open_run(dir)).map_err(to_py)?;
    let factory = r
        .policy(&PlayOptions {
            sample,
            target_return,
        })
        .map_err(to_py)?;
    let algorithm = r.algorithm();
    let shape = match factory.build().observation() {
        ObservationKind::None => None,
        kind => Some(kind.shape()),
    };
    Ok(Source {
        name: factory.name(),
        factory,
        algorithm: algorithm.into(),
        shape,
    })
}

/// Loads the policy of the run folder `run` (a trained DT, UWDT, BC, CQL or SAC run), or
/// the scripted policy named `run` (`idle`, `faster`, `slower`, `random`).
#[pyfunction]
#[pyo3(signature = (run, sample=false, target_return=None))]
pub fn load_policy(
    py: Python<'_>,
    run: &str,
    sample: bool,
    target_return: Option<f64>,
) -> PyResult<Policy> {
    let src = open(py, run, sample, target_return)?;
    Ok(Policy {
        player: Mutex::new(Player::new(src.factory.build())),
        name: src.name,
        algorithm: src.algorithm,
        shape: src.shape,
    })
}

#[pymethods]
impl Policy {
    #[getter]
    fn name(&self) -> String {
        self.name.clone()
    }

    /// `dt`, `uwdt`, `bc`, `cql`, `sac` or `scripted`.
    #[getter]
    fn algorithm(&self) -> String {
        self.algorithm.clone()
    }

    /// Starts an episode (sampling policies draw from `seed`).
    #[pyo3(signature = (seed=0))]
    fn reset(&self, seed: u64) -> PyResult<()> {
        exclusive(&self.player, "policy")?.begin(seed);
        Ok(())
    }

    /// The next action (0 to 4) for `observation`; `reward` is what the previous action
    /// earned (`None` for the episode's first observation, required after it: a return-
    /// conditioned model counts its return-to-go down with it).
    #[pyo3(signature = (observation, reward=None))]
    fn act(
        &self,
        py: Python<'_>,
        observation: PyReadonlyArrayDyn<'_, f32>,
        reward: Option<f64>,
    ) -> PyResult<usize> {
        let obs = observation_of(&observation, self.shape.as_deref())?;
        let mut p = exclusive(&self.player, "policy")?;
        let player = &mut *p;
        let d = py.detach(|| player.decide(&obs, reward))?;
        Ok(d.action.id())
    }

    /// The probabilities the last action was chosen from (`None` for policies that do not
    /// choose from a distribution: CQL, the deterministic scripted ones).
    #[getter]
    fn probabilities(&self) -> PyResult<Option<Vec<f64>>> {
        let p = exclusive(&self.player, "policy")?;
        Ok(p.last.and_then(|d| d.probabilities).map(|x| x.to_vec()))
    }

    /// The entropy of that distribution (nats).
    #[getter]
    fn entropy(&self) -> PyResult<Option<f64>> {
        let p = exclusive(&self.player, "policy")?;
        Ok(p.last.and_then(|d| d.entropy))
    }
}

/// One policy per environment of a batch, deciding for all of them in one call (the
/// players in parallel threads, the interpreter's lock released): `uwdt.load_policy(run,
/// num_envs=N)`, beside `RoundaboutVectorEnv`.
#[pyclass(module = "uwdt._uwdt")]
pub struct PolicyBatch {
    state: Mutex<BatchState>,
    name: String,
    algorithm: String,
    shape: Option<Vec<usize>>,
}

struct BatchState {
    players: Vec<Player>,
    /// Player `i`'s run seed and the number of episodes it has begun: its `k`-th episode
    /// draws from `episode_seed(run, k)`, as `Policy.reset(seed)` would be given.
    runs: Vec<(u64, usize)>,
    /// Players whose next observation starts an episode (all, after `reset`).
    starting: Vec<bool>,
}

/// Loads `num_envs` players of the policy `run` (see `load_policy`).
#[pyfunction]
#[pyo3(signature = (run, num_envs, sample=false, target_return=None))]
pub fn load_policy_batch(
    py: Python<'_>,
    run: &str,
    num_envs: usize,
    sample: bool,
    target_return: Option<f64>,
) -> PyResult<PolicyBatch> {
    if !(1..=crate::core::MAX_ENVS).contains(&num_envs) {
        return Err(PyValueError::new_err(format!(
            "num_envs: {num_envs}, expected 1 to {}",
            crate::core::MAX_ENVS
        )));
    }
    let src = open(py, run, sample, target_return)?;
    let players = (0..num_envs)
        .map(|_| Player::new(src.factory.build()))
        .collect();
    Ok(PolicyBatch {
        state: Mutex::new(BatchState {
            players,
            runs: (0..num_envs as u64).map(|i| (i, 0)).collect(),
            starting: vec![true; num_envs],
        }),
        name: src.name,
        algorithm: src.algorithm,
        shape: src.shape,
    })
}

#[pymethods]
impl PolicyBatch {
    #[getter]
    fn name(&self) -> String {
        self.name.clone()
    }

    #[getter]
    fn algorithm(&self) -> String {
        self.algorithm.clone()
    }

    #[getter]
    fn num_envs(&self) -> PyResult<usize> {
        Ok(exclusive(&self.state, "policy batch")?.players.len())
    }

    /// Every player starts over: player `i` takes run seed `seed + i` (sampling policies
    /// draw from it), and its next observation begins an episode.
    #[pyo3(signature = (seed=0))]
    fn reset(&self, seed: u64) -> PyResult<()> {
        let mut g = exclusive(&self.state, "policy batch")?;
        let n = g.players.len() as u64;
        if seed.checked_add(n - 1).is_none() {
            return Err(PyValueError::new_err(format!(
                "seed: {seed} + {} exceeds 2**64 - 1",
                n - 1
            )));
        }
        g.runs = (0..n).map(|i| (seed + i, 0)).collect();
        g.starting.iter_mut().for_each(|s| *s = true);
        Ok(())
    }

    /// The next action of every player, `(N,)` int64, for `observations` (`(N, ...)`, row
    /// `i` for player `i`). `rewards[i]` is what player `i`'s previous action earned;
    /// `starts[i]` marks an observation that begins an episode (after `reset` every player's
    /// next one does; in a vector env, where `info["_reset"]` or the last step's
    /// `terminated | truncated` says so), whose reward is not used.
    #[pyo3(signature = (observations, rewards=None, starts=None))]
    fn act<'py>(
        &self,
        py: Python<'py>,
        observations: PyReadonlyArrayDyn<'py, f32>,
        rewards: Option<Vec<f64>>,
        starts: Option<Vec<bool>>,
    ) -> PyResult<Bound<'py, numpy::PyArray1<i64>>> {
        let mut g = exclusive(&self.state, "policy batch")?;
        let n = g.players.len();
        let shape = observations.shape().to_vec();
        if shape.first() != Some(&n) {
            return Err(PyValueError::new_err(format!(
                "observations: shape {shape:?}, expected {n} rows (one per environment)"
            )));
        }
        let row: Vec<usize> = shape[1..].to_vec();
        if let Some(want) = &self.shape {
            if &row != want {
                return Err(PyValueError::new_err(format!(
                    "observations: rows of shape {row:?}, expected {want:?} (what this policy was trained on)"
                )));
            }
        }
        let data = observations.as_slice()?;
        if let Some(x) = data.iter().find(|x| !x.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "observations: hold {x}, expected finite values"
            )));
        }
        for (what, len) in [
            ("rewards", rewards.as_ref().map(Vec::len)),
            ("starts", starts.as_ref().map(Vec::len)),
        ] {
            if let Some(len) = len.filter(|&l| l != n) {
                return Err(PyValueError::new_err(format!(
                    "{what}: {len} values for {n} environments"
                )));
            }
        }
        let begin: Vec<bool> = match &starts {
            Some(s) => s.iter().zip(&g.starting).map(|(a, b)| *a || *b).collect(),
            None => g.starting.clone(),
        };
        if rewards.is_none() {
            if let Some(i) = begin.iter().position(|b| !b) {
                return Err(PyValueError::new_err(format!(
                    "rewards: required: environment {i}'s observation does not begin an episode (the reward its previous action earned)"
                )));
            }
        }
        // checked before any player moves, so a refused call leaves the batch as it was
        if let Some((i, r)) = rewards
            .iter()
            .flatten()
            .enumerate()
            .find(|(i, r)| !begin[*i] && !r.is_finite())
        {
            return Err(PyValueError::new_err(format!(
                "rewards[{i}]: {r}, expected a finite number"
            )));
        }
        let m: usize = row.iter().product();
        let state = &mut *g;
        let actions = py.detach(|| {
            use rayon::prelude::*;
            crate::core::first_error_in_order(
                state
                    .players
                    .par_iter_mut()
                    .zip(state.runs.par_iter_mut())
                    .enumerate()
                    .map(|(i, (player, run))| {
                        let reward = if begin[i] {
                            player.begin(uwdt_policy::rollout::episode_seed(run.0, run.1));
                            run.1 += 1;
                            None
                        } else {
                            rewards.as_ref().map(|r| r[i])
                        };
                        let obs = Observation {
                            shape: row.clone(),
                            data: data[i * m..(i + 1) * m].to_vec(),
                        };
                        player
                            .decide(&obs, reward)
                            .map(|d| d.action.id() as i64)
                            .map_err(|e| BadInput(format!("environment {i}: {}", e.0)))
                    }),
            )
        })?;
        state.starting.iter_mut().for_each(|s| *s = false);
        Ok(numpy::PyArray1::from_vec(py, actions))
    }
}
