//! `uwdt.load_policy`: the policy of any trained run folder (DT, UWDT, BC, CQL, SAC) or a
//! scripted one, played from Python one observation at a time.

use crate::{chain, exclusive};
use numpy::{PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;
use std::path::Path;
use std::sync::Mutex;
use uwdt_policy::{Decision, ScriptedKind, ScriptedPolicy};
use uwdt_sim::{Observation, ObservationKind};
use uwdt_train::{open_run, PlayOptions};

struct Player {
    policy: Box<dyn uwdt_policy::Policy>,
    /// Decisions made in this episode.
    steps: usize,
    last: Option<Decision>,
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
    if let Some(k) = ScriptedKind::parse(run) {
        if sample || target_return.is_some() {
            return Err(PyValueError::new_err(format!(
                "sample, target_return: do not apply to the scripted policy {run:?}"
            )));
        }
        return Ok(Policy {
            player: Mutex::new(Player {
                policy: Box::new(ScriptedPolicy::new(k)),
                steps: 0,
                last: None,
            }),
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
    let (policy, name, algorithm) = py
        .detach(|| {
            let r = open_run(dir)?;
            let f = r.policy(&PlayOptions {
                sample,
                target_return,
            })?;
            Ok::<_, uwdt_train::TrainError>((f.build(), f.name(), r.algorithm()))
        })
        .map_err(|e| match e {
            uwdt_train::TrainError::Io { .. } => PyOSError::new_err(chain(&e)),
            _ => PyValueError::new_err(chain(&e)),
        })?;
    let shape = match policy.observation() {
        ObservationKind::None => None,
        kind => Some(kind.shape()),
    };
    Ok(Policy {
        player: Mutex::new(Player {
            policy,
            steps: 0,
            last: None,
        }),
        name,
        algorithm: algorithm.into(),
        shape,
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
        let mut p = exclusive(&self.player, "policy")?;
        p.policy.begin_episode(seed);
        p.steps = 0;
        p.last = None;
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
        let mut p = exclusive(&self.player, "policy")?;
        match (p.steps, reward) {
            (0, Some(_)) => {
                return Err(PyValueError::new_err(
                    "reward: the first act() of an episode takes no reward (None)",
                ))
            }
            (1.., None) => {
                return Err(PyValueError::new_err(
                    "reward: required after the episode's first act(): the reward the previous action earned",
                ))
            }
            (_, Some(r)) if !r.is_finite() => {
                return Err(PyValueError::new_err(format!(
                    "reward: {r}, expected a finite number"
                )))
            }
            _ => {}
        }
        let shape = observation.shape().to_vec();
        if let Some(want) = &self.shape {
            if &shape != want {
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
        let obs = Observation { shape, data };
        let player = &mut *p;
        let d = py.detach(|| {
            if let Some(r) = reward {
                player.policy.observe_reward(r);
            }
            player.policy.decide_observation(&obs)
        });
        let Some(d) = d else {
            return Err(PyValueError::new_err(
                "observation: the policy cannot decide from it",
            ));
        };
        p.steps += 1;
        p.last = Some(d);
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
