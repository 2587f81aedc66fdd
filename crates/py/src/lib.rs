//! # uwdt-py — the Python package's native module `uwdt._uwdt`
//!
//! Owns the bridge from Python to the study: the roundabout as one environment
//! ([`Simulator`]) and as a batch stepped in Rust threads with the GIL released
//! ([`VecSimulator`]), datasets read with grids computed on demand ([`dataset`]), and the
//! trained policies of any run folder ([`policy`]). The gymnasium classes that wrap these
//! live in `python/uwdt/`; the environments' logic is plain Rust in [`core`].
//!
//! Every entry point validates its arguments before anything can panic and turns errors
//! into Python exceptions naming the field: `ValueError` for bad input, `OSError` for
//! files that cannot be read, `RuntimeError` for an object used by two threads at once.
//! Every class holds its state behind a mutex that a second thread finds taken and is
//! told so, never blocked on or raced.

mod cli;
pub mod core;
pub mod dataset;
pub mod policy;

use crate::core::{BadInput, ConfigText, EnvCore, Report, ResetOptions, Settings, VecCore};
use numpy::{IntoPyArray, PyArray1, PyArrayMethods, PyReadonlyArray1};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::sync::{Arc, Mutex, MutexGuard, TryLockError};
use uwdt_sim::RoadNetwork;

impl From<BadInput> for PyErr {
    fn from(e: BadInput) -> Self {
        PyValueError::new_err(e.0)
    }
}

/// An error with its causes, one line.
pub(crate) fn chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut src = e.source();
    while let Some(c) = src {
        let m = c.to_string();
        if !s.contains(&m) {
            s.push_str(": ");
            s.push_str(&m);
        }
        src = c.source();
    }
    s
}

/// Takes an object's lock, or tells the caller another thread holds it.
pub(crate) fn exclusive<'a, T>(m: &'a Mutex<T>, what: &str) -> PyResult<MutexGuard<'a, T>> {
    match m.try_lock() {
        Ok(g) => Ok(g),
        Err(TryLockError::WouldBlock) => Err(PyRuntimeError::new_err(format!(
            "this {what} is in use by another thread: give each thread its own {what}"
        ))),
        // a panic while held is impossible by construction (inputs are checked first);
        // if it ever happened the state may be half-updated, so refuse to go on
        Err(TryLockError::Poisoned(_)) => Err(PyRuntimeError::new_err(format!(
            "this {what} was left inconsistent by an earlier internal error: make a new one"
        ))),
    }
}

fn settings(
    config_toml: Option<&str>,
    config_origin: Option<&str>,
    config_json: Option<&str>,
    scenario: Option<&str>,
    observation: &str,
) -> Result<Settings, BadInput> {
    let text = match (config_toml, config_json) {
        (Some(_), Some(_)) => {
            return Err(BadInput(
                "config: give a TOML file or a dict, not both".into(),
            ))
        }
        (Some(text), None) => Some(ConfigText::Toml {
            text,
            origin: config_origin.unwrap_or("(TOML text)"),
        }),
        (None, Some(j)) => Some(ConfigText::Json(j)),
        (None, None) => None,
    };
    Settings::new(text, scenario, observation)
}

/// `render_scale`: pixels per metre, 0.5 to 16.
fn check_scale(scale: f64) -> PyResult<()> {
    if !(scale.is_finite() && (0.5..=16.0).contains(&scale)) {
        return Err(PyValueError::new_err(format!(
            "render_scale: {scale}, expected 0.5 to 16 pixels per metre"
        )));
    }
    Ok(())
}

fn reset_options(
    density: Option<&str>,
    n_interact: Option<usize>,
    state_json: Option<&str>,
) -> Result<ResetOptions, BadInput> {
    Ok(ResetOptions {
        density: density.map(ResetOptions::density).transpose()?,
        n_interact,
        state: state_json.map(ResetOptions::state).transpose()?,
        episode_seed: None,
    })
}

/// The `info` dict of a reset or a step (highway-env's keys and uwdt's own).
fn info_dict<'py>(py: Python<'py>, s: &Settings, r: &Report) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let i = &r.info;
    d.set_item("speed", i.speed)?;
    d.set_item("crashed", i.crashed)?;
    d.set_item("arrived", i.arrived)?;
    d.set_item("on_exit_lane", i.on_exit_lane)?;
    let (from, to, id) = s.net.lane_names(i.lane_index);
    d.set_item("lane_index", (from, to, id))?;
    d.set_item("distance", i.distance_travelled)?;
    let rw = PyDict::new(py);
    rw.set_item("collision_reward", i.rewards.collision_reward)?;
    rw.set_item("high_speed_reward", i.rewards.high_speed_reward)?;
    rw.set_item("lane_change_reward", i.rewards.lane_change_reward)?;
    rw.set_item("on_road_reward", i.rewards.on_road_reward)?;
    d.set_item("rewards", rw)?;
    d.set_item("episode_seed", r.episode_seed)?;
    d.set_item("n_circ", r.scenario.n_circ)?;
    d.set_item("n_interact", r.scenario.n_interact)?;
    if let Some(st) = &r.step {
        d.set_item("action", st.action.id())?;
        d.set_item("raw_reward", st.raw_reward)?;
    }
    Ok(d)
}

fn array<'py>(
    py: Python<'py>,
    data: Vec<f32>,
    shape: &[usize],
) -> PyResult<Bound<'py, numpy::PyArrayDyn<f32>>> {
    // the Vec becomes the array's memory: no copy
    data.into_pyarray(py).reshape(shape)
}

/// One roundabout environment (the engine of `uwdt.RoundaboutEnv`).
#[pyclass(module = "uwdt._uwdt")]
pub struct Simulator {
    core: Mutex<EnvCore>,
    shape: Vec<usize>,
}

#[pymethods]
impl Simulator {
    #[new]
    #[pyo3(signature = (config_toml=None, config_origin=None, config_json=None, scenario=None, observation="grid"))]
    fn new(
        config_toml: Option<&str>,
        config_origin: Option<&str>,
        config_json: Option<&str>,
        scenario: Option<&str>,
        observation: &str,
    ) -> PyResult<Self> {
        let s = Arc::new(settings(
            config_toml,
            config_origin,
            config_json,
            scenario,
            observation,
        )?);
        Ok(Self {
            shape: s.shape(),
            core: Mutex::new(EnvCore::new(s)),
        })
    }

    /// The observation's shape.
    #[getter]
    fn shape(&self) -> Vec<usize> {
        self.shape.clone()
    }

    /// Seconds of simulated time per decision and the episode's length in decisions.
    #[getter]
    fn timing(&self) -> PyResult<(f64, u32)> {
        let g = exclusive(&self.core, "environment")?;
        let c = &g.settings.scenario.env;
        Ok((1.0 / c.policy_frequency as f64, c.max_decisions()))
    }

    /// Starts an episode: `(observation, info)`.
    #[pyo3(signature = (seed=None, density=None, n_interact=None, state_json=None, episode_seed=None))]
    fn reset<'py>(
        &self,
        py: Python<'py>,
        seed: Option<u64>,
        density: Option<&str>,
        n_interact: Option<usize>,
        state_json: Option<&str>,
        episode_seed: Option<u64>,
    ) -> PyResult<(Bound<'py, numpy::PyArrayDyn<f32>>, Bound<'py, PyDict>)> {
        let options = ResetOptions {
            episode_seed,
            ..reset_options(density, n_interact, state_json)?
        };
        let mut g = exclusive(&self.core, "environment")?;
        let mut obs = vec![0f32; g.settings.obs_len()];
        let core = &mut *g;
        let r = py.detach(|| core.reset(seed, &options, &mut obs))?;
        let info = info_dict(py, &g.settings, &r)?;
        Ok((array(py, obs, &self.shape)?, info))
    }

    /// Plays one decision: `(observation, reward, terminated, truncated, info)`.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &self,
        py: Python<'py>,
        action: i64,
    ) -> PyResult<(
        Bound<'py, numpy::PyArrayDyn<f32>>,
        f64,
        bool,
        bool,
        Bound<'py, PyDict>,
    )> {
        let mut g = exclusive(&self.core, "environment")?;
        let mut obs = vec![0f32; g.settings.obs_len()];
        let core = &mut *g;
        let r = py.detach(|| core.step(action, &mut obs))?;
        let st = r.step.clone().expect("a step report");
        let info = info_dict(py, &g.settings, &r)?;
        Ok((
            array(py, obs, &self.shape)?,
            st.reward,
            st.terminated,
            st.truncated,
            info,
        ))
    }

    /// A top-down picture of the current state, `(height, width, 3)` uint8.
    #[pyo3(signature = (scale=4.0, title="uwdt"))]
    fn render<'py>(
        &self,
        py: Python<'py>,
        scale: f64,
        title: &str,
    ) -> PyResult<Bound<'py, numpy::PyArrayDyn<u8>>> {
        check_scale(scale)?;
        let g = exclusive(&self.core, "environment")?;
        let Some(ep) = g.episode.as_ref() else {
            return Err(PyValueError::new_err(
                "render: call reset() before the first render()",
            ));
        };
        let img = py.detach(|| ep.frame(scale, title));
        img.rgb
            .into_pyarray(py)
            .reshape([img.height, img.width, 3].as_slice())
    }

    /// The effective scenario configuration (every field, the named scenario's values
    /// where the configuration left them out) as JSON.
    #[getter]
    fn config_json(&self) -> PyResult<String> {
        let g = exclusive(&self.core, "environment")?;
        serde_json::to_string(&g.settings.scenario)
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }

    /// The environment as text: its episode stream's position and the episode being
    /// played (`RoundaboutEnv`'s pickling and deep copies).
    fn snapshot(&self) -> PyResult<String> {
        Ok(exclusive(&self.core, "environment")?.snapshot())
    }

    /// Takes a `snapshot()` of an environment with the same settings.
    fn restore(&self, text: &str) -> PyResult<()> {
        Ok(exclusive(&self.core, "environment")?.restore(text)?)
    }

    /// highway-env's `get_available_actions()`: the action ids that change something now.
    fn available_actions(&self) -> PyResult<Vec<usize>> {
        let g = exclusive(&self.core, "environment")?;
        let Some(ep) = g.episode.as_ref() else {
            return Err(PyValueError::new_err(
                "get_available_actions: call reset() first",
            ));
        };
        Ok(ep
            .world
            .available_actions()
            .iter()
            .map(|a| a.id())
            .collect())
    }

    /// The current world state as JSON in the golden-trace schema (`options["state"]`).
    fn state_json(&self) -> PyResult<String> {
        let g = exclusive(&self.core, "environment")?;
        let Some(ep) = g.episode.as_ref() else {
            return Err(PyValueError::new_err("state: call reset() first"));
        };
        serde_json::to_string(&ep.state()).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }
}

/// N environments in one batch (the engine of `uwdt.RoundaboutVectorEnv`).
#[pyclass(module = "uwdt._uwdt")]
pub struct VecSimulator {
    core: Mutex<VecCore>,
    shape: Vec<usize>,
}

/// What a batch step returns beside the observations, as arrays of length N.
type BatchInfo<'py> = Bound<'py, PyDict>;

fn batch_info<'py>(
    py: Python<'py>,
    net: &RoadNetwork,
    reports: &[&Report],
) -> PyResult<BatchInfo<'py>> {
    let d = PyDict::new(py);
    let f64s = |f: &dyn Fn(&Report) -> f64| reports.iter().map(|r| f(r)).collect::<Vec<f64>>();
    let bools = |f: &dyn Fn(&Report) -> bool| reports.iter().map(|r| f(r)).collect::<Vec<bool>>();
    d.set_item("speed", f64s(&|r| r.info.speed).into_pyarray(py))?;
    d.set_item("crashed", bools(&|r| r.info.crashed).into_pyarray(py))?;
    d.set_item("arrived", bools(&|r| r.info.arrived).into_pyarray(py))?;
    d.set_item(
        "on_exit_lane",
        bools(&|r| r.info.on_exit_lane).into_pyarray(py),
    )?;
    d.set_item(
        "distance",
        f64s(&|r| r.info.distance_travelled).into_pyarray(py),
    )?;
    d.set_item(
        "raw_reward",
        f64s(&|r| r.step.as_ref().map_or(0.0, |s| s.raw_reward)).into_pyarray(py),
    )?;
    d.set_item(
        "episode_seed",
        reports
            .iter()
            .map(|r| r.episode_seed.unwrap_or(0))
            .collect::<Vec<u64>>()
            .into_pyarray(py),
    )?;
    let counts =
        |f: &dyn Fn(&Report) -> usize| reports.iter().map(|r| f(r) as i64).collect::<Vec<i64>>();
    d.set_item(
        "n_interact",
        counts(&|r| r.scenario.n_interact).into_pyarray(py),
    )?;
    d.set_item("n_circ", counts(&|r| r.scenario.n_circ).into_pyarray(py))?;
    // a list of (from, to, id) tuples: the Python side makes it gymnasium's object array
    let lanes: Vec<(String, String, u8)> = reports
        .iter()
        .map(|r| {
            let (from, to, id) = net.lane_names(r.info.lane_index);
            (from.to_string(), to.to_string(), id)
        })
        .collect();
    d.set_item("lane_index", lanes)?;
    let rw = PyDict::new(py);
    rw.set_item(
        "collision_reward",
        f64s(&|r| r.info.rewards.collision_reward).into_pyarray(py),
    )?;
    rw.set_item(
        "high_speed_reward",
        f64s(&|r| r.info.rewards.high_speed_reward).into_pyarray(py),
    )?;
    rw.set_item(
        "lane_change_reward",
        f64s(&|r| r.info.rewards.lane_change_reward).into_pyarray(py),
    )?;
    rw.set_item(
        "on_road_reward",
        f64s(&|r| r.info.rewards.on_road_reward).into_pyarray(py),
    )?;
    d.set_item("rewards", rw)?;
    Ok(d)
}

#[pymethods]
impl VecSimulator {
    #[new]
    #[pyo3(signature = (num_envs, config_toml=None, config_origin=None, config_json=None, scenario=None, observation="grid", threads=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        num_envs: usize,
        config_toml: Option<&str>,
        config_origin: Option<&str>,
        config_json: Option<&str>,
        scenario: Option<&str>,
        observation: &str,
        threads: Option<usize>,
    ) -> PyResult<Self> {
        let s = Arc::new(settings(
            config_toml,
            config_origin,
            config_json,
            scenario,
            observation,
        )?);
        Ok(Self {
            shape: s.shape(),
            core: Mutex::new(VecCore::new(s, num_envs, threads)?),
        })
    }

    #[getter]
    fn shape(&self) -> Vec<usize> {
        self.shape.clone()
    }

    /// As `Simulator.config_json` (every environment of the batch has the same).
    #[getter]
    fn config_json(&self) -> PyResult<String> {
        let g = exclusive(&self.core, "vector environment")?;
        let s = &g.envs.first().expect("at least one environment").settings;
        serde_json::to_string(&s.scenario).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }

    /// Resets only the environments `indices` (each to the next episode of its stream):
    /// `(observations of those, info of those)`, in the order given.
    fn reset_envs<'py>(
        &self,
        py: Python<'py>,
        indices: Vec<usize>,
    ) -> PyResult<(Bound<'py, numpy::PyArrayDyn<f32>>, BatchInfo<'py>)> {
        let mut g = exclusive(&self.core, "vector environment")?;
        let m: usize = self.shape.iter().product();
        let mut obs = vec![0f32; indices.len() * m];
        let core = &mut *g;
        let reports = py.detach(|| core.reset_some(&indices, &mut obs))?;
        let net = core.envs[0].settings.net.clone();
        let info = batch_info(py, &net, &reports.iter().collect::<Vec<_>>())?;
        let mut shape = vec![indices.len()];
        shape.extend_from_slice(&self.shape);
        Ok((array(py, obs, &shape)?, info))
    }

    /// Every environment's picture (`Simulator.render`), drawn in the batch's threads.
    #[pyo3(signature = (scale=4.0, title="uwdt"))]
    fn render<'py>(
        &self,
        py: Python<'py>,
        scale: f64,
        title: &str,
    ) -> PyResult<Vec<Bound<'py, numpy::PyArrayDyn<u8>>>> {
        check_scale(scale)?;
        let g = exclusive(&self.core, "vector environment")?;
        let core = &*g;
        let frames = py.detach(|| core.frames(scale, title))?;
        frames
            .into_iter()
            .map(|img| {
                img.rgb
                    .into_pyarray(py)
                    .reshape([img.height, img.width, 3].as_slice())
            })
            .collect()
    }

    /// Every environment's `Simulator.available_actions()`.
    fn available_actions(&self) -> PyResult<Vec<Vec<usize>>> {
        let g = exclusive(&self.core, "vector environment")?;
        Ok(g.episodes("get_available_actions")?
            .iter()
            .map(|e| e.world.available_actions().iter().map(|a| a.id()).collect())
            .collect())
    }

    /// Every environment's `Simulator.state_json()`.
    fn state_json(&self) -> PyResult<Vec<String>> {
        let g = exclusive(&self.core, "vector environment")?;
        g.episodes("state")?
            .iter()
            .map(|e| {
                serde_json::to_string(&e.state())
                    .map_err(|e| PyRuntimeError::new_err(e.to_string()))
            })
            .collect()
    }

    #[getter]
    fn num_envs(&self) -> PyResult<usize> {
        Ok(exclusive(&self.core, "vector environment")?.len())
    }

    /// Resets every environment: `(observations, info)`; environment `i` gets `seeds[i]`
    /// (`None`: the next episode of its run).
    /// `states_json[i]` (a world state as JSON) starts environment `i` from that state.
    #[pyo3(signature = (seeds=None, density=None, n_interact=None, states_json=None))]
    fn reset<'py>(
        &self,
        py: Python<'py>,
        seeds: Option<Vec<Option<u64>>>,
        density: Option<&str>,
        n_interact: Option<usize>,
        states_json: Option<Vec<Option<String>>>,
    ) -> PyResult<(Bound<'py, numpy::PyArrayDyn<f32>>, BatchInfo<'py>)> {
        let options = reset_options(density, n_interact, None)?;
        let states = states_json
            .map(|v| {
                v.iter()
                    .enumerate()
                    .map(|(i, j)| {
                        j.as_deref()
                            .map(|j| {
                                ResetOptions::state(j)
                                    .map_err(|e| BadInput(format!("environment {i}: {}", e.0)))
                            })
                            .transpose()
                    })
                    .collect::<Result<Vec<_>, _>>()
            })
            .transpose()?;
        let mut g = exclusive(&self.core, "vector environment")?;
        let n = g.len();
        let m: usize = self.shape.iter().product();
        let mut obs = vec![0f32; n * m];
        let core = &mut *g;
        let reports =
            py.detach(|| core.reset(seeds.as_deref(), states.as_deref(), &options, &mut obs))?;
        let net = core.envs[0].settings.net.clone();
        let info = batch_info(py, &net, &reports.iter().collect::<Vec<_>>())?;
        let mut shape = vec![n];
        shape.extend_from_slice(&self.shape);
        Ok((array(py, obs, &shape)?, info))
    }

    /// Steps every environment: `(observations, rewards, terminations, truncations, info)`
    /// with next-step autoreset; `info["_reset"]` marks the environments that were reset.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &self,
        py: Python<'py>,
        actions: PyReadonlyArray1<'py, i64>,
    ) -> PyResult<(
        Bound<'py, numpy::PyArrayDyn<f32>>,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray1<bool>>,
        BatchInfo<'py>,
    )> {
        let actions = actions.as_slice()?.to_vec();
        let mut g = exclusive(&self.core, "vector environment")?;
        let n = g.len();
        let m: usize = self.shape.iter().product();
        let mut obs = vec![0f32; n * m];
        let core = &mut *g;
        let steps = py.detach(|| core.step(&actions, &mut obs))?;
        let net = core.envs[0].settings.net.clone();
        let info = batch_info(
            py,
            &net,
            &steps.iter().map(|s| &s.report).collect::<Vec<_>>(),
        )?;
        info.set_item(
            "_reset",
            steps
                .iter()
                .map(|s| s.reset)
                .collect::<Vec<_>>()
                .into_pyarray(py),
        )?;
        let mut shape = vec![n];
        shape.extend_from_slice(&self.shape);
        Ok((
            array(py, obs, &shape)?,
            steps
                .iter()
                .map(|s| s.reward)
                .collect::<Vec<_>>()
                .into_pyarray(py),
            steps
                .iter()
                .map(|s| s.terminated)
                .collect::<Vec<_>>()
                .into_pyarray(py),
            steps
                .iter()
                .map(|s| s.truncated)
                .collect::<Vec<_>>()
                .into_pyarray(py),
            info,
        ))
    }
}

#[pymodule]
fn _uwdt(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Simulator>()?;
    m.add_class::<VecSimulator>()?;
    m.add_class::<dataset::Dataset>()?;
    m.add_class::<policy::Policy>()?;
    m.add_function(wrap_pyfunction!(dataset::open_dataset, m)?)?;
    m.add_function(wrap_pyfunction!(policy::load_policy, m)?)?;
    m.add_function(wrap_pyfunction!(policy::load_policy_batch, m)?)?;
    m.add_class::<policy::PolicyBatch>()?;
    m.add_function(wrap_pyfunction!(cli::cli_main, m)?)?;
    m.add("MAX_ENVS", crate::core::MAX_ENVS)?;
    m.add("MAX_INTERACT", uwdt_sim::scenario::MAX_INTERACT)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
