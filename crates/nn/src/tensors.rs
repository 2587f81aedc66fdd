//! A network's tensors by checkpoint name — its parameters and its batch-norm running
//! statistics — as a safetensors file holds them: saved (sealed, atomically) and loaded
//! back with every name and shape checked.

use crate::config::ModelError;
use candle_core::{DType, Device, Result, Tensor, Var};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// Parameters and running statistics as one map of tensors.
pub(crate) fn tensor_map(
    params: &BTreeMap<String, Var>,
    buffers: &[(String, &Vec<f32>)],
) -> Result<HashMap<String, Tensor>> {
    let mut map: HashMap<String, Tensor> = params
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
        .collect();
    for (k, v) in buffers {
        map.insert(
            k.clone(),
            Tensor::from_vec(v.to_vec(), v.len(), &Device::Cpu)?,
        );
    }
    Ok(map)
}

/// Saves parameters and running statistics as safetensors, atomically.
pub(crate) fn save_tensors(
    params: &BTreeMap<String, Var>,
    buffers: &[(String, &Vec<f32>)],
    path: &Path,
) -> std::result::Result<(), ModelError> {
    let map = tensor_map(params, buffers)?;
    crate::sealed::save(&map, path).map_err(|message| ModelError::Checkpoint {
        file: path.display().to_string(),
        message,
    })
}

/// Fills `params` and `buffers` from a checkpoint written by [`save_tensors`].
pub(crate) fn load_tensors(
    params: &BTreeMap<String, Var>,
    buffers: Vec<(String, &mut Vec<f32>)>,
    path: &Path,
) -> std::result::Result<(), ModelError> {
    let file = path.display().to_string();
    let map = crate::sealed::load(path).map_err(|message| ModelError::Checkpoint {
        file: file.clone(),
        message,
    })?;
    fill_tensors(params, buffers, map, &file)
}

/// Fills `params` and `buffers` from a map of tensors read from `file` (for errors): every
/// tensor must be present with the expected shape, and no other; the first problem in name
/// order is the one reported.
pub(crate) fn fill_tensors(
    params: &BTreeMap<String, Var>,
    buffers: Vec<(String, &mut Vec<f32>)>,
    mut map: HashMap<String, Tensor>,
    file: &str,
) -> std::result::Result<(), ModelError> {
    let err = |message: String| ModelError::Checkpoint {
        file: file.to_string(),
        message,
    };
    for (name, var) in params {
        let t = map
            .remove(name)
            .ok_or_else(|| err(format!("tensor {name} is missing")))?;
        if t.dims() != var.dims() || t.dtype() != DType::F32 {
            return Err(err(format!("tensor {name} is {:?} {:?}, expected f32 {:?} (was it saved with another model config?)", t.dtype(), t.dims(), var.dims())));
        }
        var.set(&t)?;
    }
    let buffers: BTreeMap<String, &mut Vec<f32>> = buffers.into_iter().collect();
    for (name, buf) in buffers {
        let t = map
            .remove(&name)
            .ok_or_else(|| err(format!("tensor {name} is missing")))?;
        if t.dims() != [buf.len()] {
            return Err(err(format!(
                "tensor {name} is {:?}, expected [{}]",
                t.dims(),
                buf.len()
            )));
        }
        *buf = t.to_vec1()?;
    }
    if let Some(extra) = map.keys().next() {
        return Err(err(format!(
            "unexpected tensor {extra} (saved with another model config?)"
        )));
    }
    Ok(())
}
