//! `uwdt.load_dataset`: an expert dataset folder as numpy arrays — the fields of the npz
//! export, flat over decision steps, and the occupancy grids computed on demand, one
//! episode at a time, so that no dataset needs its grids in memory at once.

use crate::chain;
use numpy::{IntoPyArray, PyArrayMethods};
use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::Path;
use std::sync::Arc;
use uwdt_dataset::{paper_grid, DatasetError, EpisodeData, StepData};
use uwdt_sim::observation::OccupancyGrid;
use uwdt_sim::RoadNetwork;

/// A complete dataset, verified on opening.
#[pyclass(module = "uwdt._uwdt", frozen)]
pub struct Dataset {
    data: uwdt_dataset::Dataset,
    net: Arc<RoadNetwork>,
    grid: OccupancyGrid,
    path: String,
}

/// Opens the dataset folder `path` (checking every shard and the metadata).
#[pyfunction]
pub fn open_dataset(py: Python<'_>, path: &str) -> PyResult<Dataset> {
    let p = Path::new(path);
    let data = py
        .detach(|| uwdt_dataset::Dataset::open(p))
        .map_err(|e| match e {
            DatasetError::Io { .. } => PyOSError::new_err(chain(&e)),
            _ => PyValueError::new_err(chain(&e)),
        })?;
    Ok(Dataset {
        data,
        net: Arc::new(RoadNetwork::roundabout()),
        grid: paper_grid(),
        path: path.to_string(),
    })
}

impl Dataset {
    fn episode(&self, i: i64) -> PyResult<&EpisodeData> {
        let n = self.data.episodes.len();
        usize::try_from(i)
            .ok()
            .and_then(|k| self.data.episodes.get(k))
            .ok_or_else(|| {
                PyValueError::new_err(format!(
                    "episode: {i}, expected 0 to {} ({} holds {n} episodes)",
                    n.saturating_sub(1),
                    self.path
                ))
            })
    }
}

#[pymethods]
impl Dataset {
    fn __len__(&self) -> usize {
        self.data.episodes.len()
    }

    /// `meta.json`, as JSON text.
    #[getter]
    fn meta_json(&self) -> PyResult<String> {
        serde_json::to_string(&self.data.meta).map_err(|e| PyValueError::new_err(e.to_string()))
    }

    /// The grid's shape `(channels, x cells, y cells)`.
    #[getter]
    fn grid_shape(&self) -> [usize; 3] {
        self.grid.shape()
    }

    /// Every per-step and per-episode field of the npz export except the grids, by the
    /// export's names (`actions`, `rewards`, …, `episode_starts`, `episode_seeds`, …).
    fn arrays<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let eps = &self.data.episodes;
        let steps = || eps.iter().flat_map(|e| e.steps.iter());
        let d = PyDict::new(py);
        let per_step_i64 = |f: fn(&StepData) -> i64| steps().map(f).collect::<Vec<i64>>();
        let per_step_f64 = |f: fn(&StepData) -> f64| steps().map(f).collect::<Vec<f64>>();
        let per_step_bool = |f: fn(&StepData) -> bool| steps().map(f).collect::<Vec<bool>>();
        d.set_item(
            "actions",
            per_step_i64(|s| s.action as i64).into_pyarray(py),
        )?;
        d.set_item(
            "executed_actions",
            per_step_i64(|s| s.executed as i64).into_pyarray(py),
        )?;
        d.set_item("rewards", per_step_f64(|s| s.reward).into_pyarray(py))?;
        d.set_item(
            "raw_rewards",
            per_step_f64(|s| s.raw_reward).into_pyarray(py),
        )?;
        d.set_item(
            "terminations",
            per_step_bool(|s| s.terminated).into_pyarray(py),
        )?;
        d.set_item(
            "truncations",
            per_step_bool(|s| s.truncated).into_pyarray(py),
        )?;
        d.set_item("arrived", per_step_bool(|s| s.arrived).into_pyarray(py))?;
        d.set_item("speeds", per_step_f64(|s| s.speed).into_pyarray(py))?;
        let t = steps().count();
        d.set_item(
            "lanes",
            steps()
                .flat_map(|s| [s.lane.0 as i64, s.lane.1 as i64])
                .collect::<Vec<i64>>()
                .into_pyarray(py)
                .reshape([t, 2])?,
        )?;
        d.set_item(
            "mcts_visits",
            steps()
                .flat_map(|s| s.visits)
                .collect::<Vec<u32>>()
                .into_pyarray(py)
                .reshape([t, 5])?,
        )?;
        d.set_item(
            "mcts_values",
            steps()
                .flat_map(|s| s.values)
                .collect::<Vec<f64>>()
                .into_pyarray(py)
                .reshape([t, 5])?,
        )?;
        d.set_item(
            "episode_index",
            eps.iter()
                .flat_map(|e| std::iter::repeat_n(e.index as i64, e.steps.len()))
                .collect::<Vec<i64>>()
                .into_pyarray(py),
        )?;
        let mut at = 0i64;
        d.set_item(
            "episode_starts",
            eps.iter()
                .map(|e| {
                    let s = at;
                    at += e.steps.len() as i64;
                    s
                })
                .collect::<Vec<i64>>()
                .into_pyarray(py),
        )?;
        let per_ep_i64 = |f: fn(&EpisodeData) -> i64| eps.iter().map(f).collect::<Vec<i64>>();
        d.set_item(
            "episode_lengths",
            per_ep_i64(|e| e.steps.len() as i64).into_pyarray(py),
        )?;
        d.set_item(
            "episode_seeds",
            eps.iter()
                .map(|e| e.seed)
                .collect::<Vec<u64>>()
                .into_pyarray(py),
        )?;
        d.set_item(
            "episode_n_circ",
            per_ep_i64(|e| e.n_circ as i64).into_pyarray(py),
        )?;
        d.set_item(
            "episode_n_interact",
            per_ep_i64(|e| e.n_interact as i64).into_pyarray(py),
        )?;
        d.set_item(
            "episode_crashed",
            eps.iter()
                .map(|e| e.crashed)
                .collect::<Vec<bool>>()
                .into_pyarray(py),
        )?;
        d.set_item(
            "episode_arrived",
            eps.iter()
                .map(|e| e.arrived)
                .collect::<Vec<bool>>()
                .into_pyarray(py),
        )?;
        Ok(d)
    }

    /// Episode `episode`'s grids, `(steps + 1, 4, 50, 41)` float32: row t is the
    /// observation before decision t + 1, the last row the one after the final step.
    fn observations<'py>(
        &self,
        py: Python<'py>,
        episode: i64,
    ) -> PyResult<Bound<'py, numpy::PyArrayDyn<f32>>> {
        let e = self.episode(episode)?;
        let m = self.grid.len();
        let rows = e.steps.len() + 1;
        let mut out = vec![0f32; rows * m];
        py.detach(|| {
            for (t, row) in out.chunks_mut(m).enumerate() {
                e.observation(&self.net, &self.grid, t, row);
            }
        });
        let [c, x, y] = self.grid.shape();
        out.into_pyarray(py).reshape([rows, c, x, y].as_slice())
    }
}
