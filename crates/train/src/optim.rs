//! AdamW (decoupled weight decay, PyTorch's update rule) with its state kept for
//! checkpoints, the global gradient-norm clip, and the learning-rate schedule.

use crate::TrainError;
use candle_core::backprop::GradStore;
use candle_core::{Device, Tensor, Var};
use std::collections::{BTreeMap, HashMap};

/// AdamW over named parameters.
pub struct AdamW {
    pub betas: [f64; 2],
    pub eps: f64,
    pub weight_decay: f64,
    /// Updates taken so far.
    pub t: u64,
    m: BTreeMap<String, Vec<f32>>,
    v: BTreeMap<String, Vec<f32>>,
}

impl AdamW {
    pub fn new(betas: [f64; 2], eps: f64, weight_decay: f64) -> Self {
        Self {
            betas,
            eps,
            weight_decay,
            t: 0,
            m: BTreeMap::new(),
            v: BTreeMap::new(),
        }
    }

    /// One update with learning rate `lr`, the gradients scaled by `scale` (the clip).
    /// Parameters without a gradient are left alone (as PyTorch does).
    pub fn step(
        &mut self,
        params: &BTreeMap<String, Var>,
        grads: &GradStore,
        lr: f64,
        scale: f64,
    ) -> Result<(), TrainError> {
        self.t += 1;
        let [b1, b2] = self.betas;
        let bc1 = 1.0 - b1.powi(self.t as i32);
        let bc2 = 1.0 - b2.powi(self.t as i32);
        let (step, sq) = ((lr / bc1) as f32, bc2.sqrt() as f32);
        let decay = (1.0 - lr * self.weight_decay) as f32;
        let (b1, b2, eps, scale) = (b1 as f32, b2 as f32, self.eps as f32, scale as f32);
        for (name, var) in params {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            let g: Vec<f32> = g.flatten_all()?.to_vec1()?;
            let mut p: Vec<f32> = var.as_tensor().flatten_all()?.to_vec1()?;
            let m = self
                .m
                .entry(name.clone())
                .or_insert_with(|| vec![0.0; p.len()]);
            let v = self
                .v
                .entry(name.clone())
                .or_insert_with(|| vec![0.0; p.len()]);
            for i in 0..p.len() {
                let gi = g[i] * scale;
                m[i] = b1 * m[i] + (1.0 - b1) * gi;
                v[i] = b2 * v[i] + (1.0 - b2) * gi * gi;
                p[i] = p[i] * decay - step * m[i] / (v[i].sqrt() / sq + eps);
            }
            var.set(&Tensor::from_vec(p, var.shape(), var.device())?)?;
        }
        Ok(())
    }

    /// The moment estimates, as tensors named `m.<param>` / `v.<param>`.
    pub fn state(&self) -> Result<HashMap<String, Tensor>, TrainError> {
        let mut out = HashMap::new();
        for (prefix, map) in [("m", &self.m), ("v", &self.v)] {
            for (k, v) in map {
                out.insert(
                    format!("{prefix}.{k}"),
                    Tensor::from_vec(v.clone(), v.len(), &Device::Cpu)?,
                );
            }
        }
        Ok(out)
    }

    /// Restores the moments saved by [`AdamW::state`] after `t` updates, checking each
    /// against the parameter it belongs to; `file` names the source in errors.
    pub fn restore(
        &mut self,
        t: u64,
        state: HashMap<String, Tensor>,
        params: &BTreeMap<String, Var>,
        file: &str,
    ) -> Result<(), TrainError> {
        let bad = |message: String| TrainError::Io {
            file: file.into(),
            message,
        };
        self.t = t;
        for (k, v) in state {
            let vals: Vec<f32> = v
                .flatten_all()?
                .to_vec1()
                .map_err(|e| bad(format!("{k}: {e}")))?;
            let (map, name) = match k.split_once('.') {
                Some(("m", name)) => (&mut self.m, name),
                Some(("v", name)) => (&mut self.v, name),
                _ => return Err(bad(format!("unexpected optimiser tensor {k}"))),
            };
            let Some(p) = params.get(name) else {
                return Err(bad(format!("optimiser tensor {k} belongs to no parameter")));
            };
            if p.elem_count() != vals.len() {
                return Err(bad(format!(
                    "optimiser tensor {k} has {} values, its parameter {}",
                    vals.len(),
                    p.elem_count()
                )));
            }
            map.insert(name.to_string(), vals);
        }
        Ok(())
    }
}

/// The global L2 norm of the gradients and the factor that clips it to `max_norm`
/// (PyTorch's `clip_grad_norm_`: max_norm / (norm + 1e-6), at most 1).
pub fn clip_scale(
    params: &BTreeMap<String, Var>,
    grads: &GradStore,
    max_norm: f64,
) -> Result<(f64, f64), TrainError> {
    let mut sq = 0f64;
    for var in params.values() {
        if let Some(g) = grads.get(var.as_tensor()) {
            let v: Vec<f32> = g.flatten_all()?.to_vec1()?;
            sq += v.iter().map(|x| (*x as f64) * (*x as f64)).sum::<f64>();
        }
    }
    let norm = sq.sqrt();
    if !norm.is_finite() {
        return Err(TrainError::Diverged(format!("gradient norm is {norm}")));
    }
    Ok((norm, (max_norm / (norm + 1e-6)).min(1.0)))
}

/// Linear warm-up over the first `warmup` updates, then constant.
pub fn learning_rate(base: f64, warmup: usize, step: usize) -> f64 {
    if warmup == 0 {
        base
    } else {
        base * ((step + 1) as f64 / warmup as f64).min(1.0)
    }
}

/// Adam on one scalar (the log-temperature).
pub(crate) struct ScalarAdam {
    pub(crate) m: f64,
    pub(crate) v: f64,
    pub(crate) t: i32,
}

impl ScalarAdam {
    pub(crate) fn step(&mut self, x: &mut f64, g: f64, lr: f64) {
        self.t += 1;
        self.m = 0.9 * self.m + 0.1 * g;
        self.v = 0.999 * self.v + 0.001 * g * g;
        let mh = self.m / (1.0 - 0.9f64.powi(self.t));
        let vh = self.v / (1.0 - 0.999f64.powi(self.t));
        *x -= lr * mh / (vh.sqrt() + 1e-8);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adamw_matches_the_closed_form_of_its_first_steps() {
        // first step of Adam moves every coordinate by lr·sign(g) (m̂ = g, v̂ = g²), after
        // the decoupled decay p·(1 − lr·wd)
        let dev = Device::Cpu;
        let w = Var::from_vec(vec![1.0f32, -2.0, 0.5], 3, &dev).unwrap();
        let params: BTreeMap<String, Var> = [("w".to_string(), w.clone())].into();
        let loss = (w.as_tensor() * Tensor::new(&[3.0f32, -1.0, 0.25], &dev).unwrap())
            .unwrap()
            .sum_all()
            .unwrap();
        let g = loss.backward().unwrap();
        let mut opt = AdamW::new([0.9, 0.999], 1e-8, 0.1);
        opt.step(&params, &g, 0.01, 1.0).unwrap();
        let got: Vec<f32> = w.as_tensor().to_vec1().unwrap();
        let want = [1.0 * 0.999 - 0.01, -2.0 * 0.999 + 0.01, 0.5 * 0.999 - 0.01];
        for (a, b) in got.iter().zip(&want) {
            assert!((*a as f64 - b).abs() < 1e-6, "{a} vs {b}");
        }
        // saving and restoring the state continues identically
        let state = opt.state().unwrap();
        let mut opt2 = AdamW::new([0.9, 0.999], 1e-8, 0.1);
        opt2.restore(opt.t, state, &params, "test").unwrap();
        let w2 = Var::from_tensor(&w.as_tensor().copy().unwrap()).unwrap();
        let p2: BTreeMap<String, Var> = [("w".to_string(), w2.clone())].into();
        let l2 = (w2.as_tensor() * Tensor::new(&[3.0f32, -1.0, 0.25], &dev).unwrap())
            .unwrap()
            .sum_all()
            .unwrap();
        opt.step(&params, &g, 0.01, 1.0).unwrap();
        opt2.step(&p2, &l2.backward().unwrap(), 0.01, 1.0).unwrap();
        assert_eq!(
            w.as_tensor().to_vec1::<f32>().unwrap(),
            w2.as_tensor().to_vec1::<f32>().unwrap()
        );
    }

    #[test]
    fn clipping_and_schedule() {
        let dev = Device::Cpu;
        let w = Var::from_vec(vec![0f32; 2], 2, &dev).unwrap();
        let params: BTreeMap<String, Var> = [("w".to_string(), w.clone())].into();
        let g = (w.as_tensor() * Tensor::new(&[3.0f32, 4.0], &dev).unwrap())
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let (norm, s) = clip_scale(&params, &g, 0.25).unwrap();
        assert!((norm - 5.0).abs() < 1e-9 && (s - 0.25 / (5.0 + 1e-6)).abs() < 1e-12);
        assert_eq!(clip_scale(&params, &g, 100.0).unwrap().1, 1.0);
        assert_eq!(learning_rate(1.0, 10, 0), 0.1);
        assert_eq!(learning_rate(1.0, 10, 9), 1.0);
        assert_eq!(learning_rate(1.0, 10, 500), 1.0);
        assert_eq!(learning_rate(1.0, 0, 0), 1.0);
    }
}
