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
use uwdt_dataset::export::{columns, Values};
use uwdt_dataset::{paper_grid, DatasetError, EpisodeData};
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
    /// export's names (`actions`, `rewards`, …, `episode_starts`, `episode_seeds`, …): the
    /// export's own table, `uwdt_dataset::export::columns`.
    fn arrays<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for c in columns(&self.data.episodes) {
            let shape = c.shape.as_slice();
            match c.values {
                Values::I64(v) => d.set_item(c.name, v.into_pyarray(py).reshape(shape)?)?,
                Values::U32(v) => d.set_item(c.name, v.into_pyarray(py).reshape(shape)?)?,
                Values::U64(v) => d.set_item(c.name, v.into_pyarray(py).reshape(shape)?)?,
                Values::F64(v) => d.set_item(c.name, v.into_pyarray(py).reshape(shape)?)?,
                Values::Bool(v) => d.set_item(c.name, v.into_pyarray(py).reshape(shape)?)?,
            }
        }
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
