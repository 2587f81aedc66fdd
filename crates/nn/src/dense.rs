//! The transformer's row-wise layers as candle custom ops on `[rows, features]` matrices:
//! [`linear`] (one gemm forward, two backward, bias sums by column), [`layer_norm_rows`]
//! and [`gelu`] (tanh approximation, as GPT-2).
//!
//! With candle's generic ops the tiny transformer (16 × 60 tokens of width 32) spent most
//! of its time in strided reductions over broadcast dimensions (bias and LayerNorm weight
//! gradients) and in GELU's backward (`powf` per element); these fused ops do the same
//! arithmetic in one pass each.

use crate::conv::{contiguous, matmul, with_slice};
use candle_core::{CpuStorage, CustomOp1, CustomOp3, Layout, Result, Shape, Tensor};
use std::sync::{Arc, Mutex};

fn dims2(l: &Layout, what: &str) -> Result<(usize, usize)> {
    match l.dims() {
        [r, c] => Ok((*r, *c)),
        d => candle_core::bail!("{what}: expected a [rows, features] matrix, got {d:?}"),
    }
}

fn column_sums(g: &[f32], cols: usize) -> Vec<f32> {
    let mut s = vec![0f64; cols];
    for row in g.chunks_exact(cols) {
        for (a, v) in s.iter_mut().zip(row) {
            *a += *v as f64;
        }
    }
    s.into_iter().map(|v| v as f32).collect()
}

struct Linear;

impl CustomOp3 for Linear {
    fn name(&self) -> &'static str {
        "uwdt-linear"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout, s3: &CpuStorage, l3: &Layout) -> Result<(CpuStorage, Shape)> {
        let ((n, i), (i2, o)) = (dims2(l1, "linear input")?, dims2(l2, "linear weight")?);
        let (x, w, b) = (contiguous(s1, l1, "linear input")?, contiguous(s2, l2, "linear weight")?, contiguous(s3, l3, "linear bias")?);
        if i != i2 || b.len() != o {
            candle_core::bail!("linear: input {:?}, weight {:?}, bias {:?}", l1.dims(), l2.dims(), l3.dims());
        }
        let mut y: Vec<f32> = b.iter().copied().cycle().take(n * o).collect();
        matmul((n, o, i), &mut y, true, x, (i, 1), w, (o, 1));
        Ok((CpuStorage::F32(y), Shape::from((n, o))))
    }

    fn bwd(&self, x: &Tensor, w: &Tensor, _b: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (n, i) = x.dims2()?;
        let o = w.dims()[1];
        let dev = x.device();
        let (gx, gw, gb) = with_slice(grad, |g| {
            with_slice(x, |xs| {
                with_slice(w, |ws| {
                    let gx = x.track_op().then(|| {
                        let mut gx = vec![0f32; n * i];
                        // gx (n × i) = g (n × o) · Wᵀ (o × i)
                        matmul((n, i, o), &mut gx, false, g, (o, 1), ws, (1, o));
                        gx
                    });
                    let mut gw = vec![0f32; i * o];
                    // gw (i × o) = xᵀ (i × n) · g (n × o)
                    matmul((i, o, n), &mut gw, false, xs, (1, i), g, (o, 1));
                    (gx, gw, column_sums(g, o))
                })
            })
        })???;
        Ok((
            gx.map(|v| Tensor::from_vec(v, (n, i), dev)).transpose()?,
            Some(Tensor::from_vec(gw, (i, o), dev)?),
            Some(Tensor::from_vec(gb, o, dev)?),
        ))
    }
}

/// `x · W + b` for x `[n, in]`, W `[in, out]`, b `[out]`; any leading dimensions of `x`
/// are flattened and restored.
pub fn linear(x: &Tensor, w: &Tensor, b: &Tensor) -> Result<Tensor> {
    let dims = x.dims().to_vec();
    let i = *dims.last().unwrap_or(&0);
    let rows = x.elem_count() / i.max(1);
    let y = x.reshape((rows, i))?.contiguous()?.apply_op3(&w.contiguous()?, &b.contiguous()?, Linear)?;
    let mut out = dims;
    *out.last_mut().expect("at least 1-D") = w.dims()[1];
    y.reshape(out)
}

type RowStats = (Vec<f32>, Vec<f32>);

struct LayerNorm {
    eps: f32,
    /// (mean, 1/std) of each row, from the forward pass.
    saved: Arc<Mutex<Option<RowStats>>>,
}

impl CustomOp3 for LayerNorm {
    fn name(&self) -> &'static str {
        "uwdt-layer-norm"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout, s3: &CpuStorage, l3: &Layout) -> Result<(CpuStorage, Shape)> {
        let (n, d) = dims2(l1, "layer norm input")?;
        let (x, w, b) = (contiguous(s1, l1, "layer norm input")?, contiguous(s2, l2, "layer norm weight")?, contiguous(s3, l3, "layer norm bias")?);
        if w.len() != d || b.len() != d {
            candle_core::bail!("layer norm: {d} features, weight {}, bias {}", w.len(), b.len());
        }
        let (mut mean, mut rstd) = (vec![0f32; n], vec![0f32; n]);
        let mut y = vec![0f32; n * d];
        for (r, (xr, yr)) in x.chunks_exact(d).zip(y.chunks_exact_mut(d)).enumerate() {
            let m = xr.iter().map(|v| *v as f64).sum::<f64>() / d as f64;
            let var = xr.iter().map(|v| (*v as f64 - m).powi(2)).sum::<f64>() / d as f64;
            let rs = (1.0 / (var + self.eps as f64).sqrt()) as f32;
            let m = m as f32;
            for j in 0..d {
                yr[j] = (xr[j] - m) * rs * w[j] + b[j];
            }
            mean[r] = m;
            rstd[r] = rs;
        }
        *self.saved.lock().expect("layer norm state") = Some((mean, rstd));
        Ok((CpuStorage::F32(y), Shape::from((n, d))))
    }

    fn bwd(&self, x: &Tensor, w: &Tensor, _b: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (mean, rstd) = self.saved.lock().expect("layer norm state").clone().ok_or_else(|| candle_core::Error::Msg("layer norm backward before forward".into()))?;
        let (n, d) = x.dims2()?;
        let dev = x.device();
        let (gx, gw, gb) = with_slice(grad, |g| {
            with_slice(x, |xs| {
                with_slice(w, |ws| {
                    let mut gx = vec![0f32; n * d];
                    let (mut gw, mut gb) = (vec![0f64; d], vec![0f64; d]);
                    let mut xh = vec![0f32; d];
                    for r in 0..n {
                        let (xr, gr) = (&xs[r * d..(r + 1) * d], &g[r * d..(r + 1) * d]);
                        let (mut s1, mut s2) = (0f64, 0f64);
                        for j in 0..d {
                            xh[j] = (xr[j] - mean[r]) * rstd[r];
                            let dxh = (gr[j] * ws[j]) as f64;
                            s1 += dxh;
                            s2 += dxh * xh[j] as f64;
                            gw[j] += (gr[j] * xh[j]) as f64;
                            gb[j] += gr[j] as f64;
                        }
                        let (m1, m2) = ((s1 / d as f64) as f32, (s2 / d as f64) as f32);
                        for j in 0..d {
                            gx[r * d + j] = rstd[r] * (gr[j] * ws[j] - m1 - xh[j] * m2);
                        }
                    }
                    let f = |v: Vec<f64>| v.into_iter().map(|v| v as f32).collect::<Vec<f32>>();
                    (gx, f(gw), f(gb))
                })
            })
        })???;
        Ok((Some(Tensor::from_vec(gx, (n, d), dev)?), Some(Tensor::from_vec(gw, d, dev)?), Some(Tensor::from_vec(gb, d, dev)?)))
    }
}

/// Layer normalisation over the last dimension (any leading dimensions).
pub fn layer_norm_rows(x: &Tensor, w: &Tensor, b: &Tensor, eps: f32) -> Result<Tensor> {
    let dims = x.dims().to_vec();
    let d = *dims.last().unwrap_or(&0);
    let op = LayerNorm { eps, saved: Arc::new(Mutex::new(None)) };
    x.reshape((x.elem_count() / d.max(1), d))?.contiguous()?.apply_op3(&w.contiguous()?, &b.contiguous()?, op)?.reshape(dims)
}

const SQRT_2_OVER_PI: f32 = 0.797_884_6;

#[inline]
fn gelu_parts(x: f32) -> (f32, f32) {
    let u = SQRT_2_OVER_PI * (x + 0.044715 * x * x * x);
    // tanh through one exp (libm's tanhf is several times slower); saturates cleanly
    let t = 1.0 - 2.0 / ((2.0 * u).exp() + 1.0);
    let y = 0.5 * x * (1.0 + t);
    let dy = 0.5 * (1.0 + t) + 0.5 * x * (1.0 - t * t) * SQRT_2_OVER_PI * (1.0 + 3.0 * 0.044715 * x * x);
    (y, dy)
}

struct Gelu;

impl CustomOp1 for Gelu {
    fn name(&self) -> &'static str {
        "uwdt-gelu"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = contiguous(s, l, "gelu input")?;
        Ok((CpuStorage::F32(x.iter().map(|v| gelu_parts(*v).0).collect()), l.shape().clone()))
    }

    fn bwd(&self, x: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let g = with_slice(x, |xs| with_slice(grad, |g| xs.iter().zip(g).map(|(x, g)| g * gelu_parts(*x).1).collect::<Vec<f32>>()))??;
        Ok(Some(Tensor::from_vec(g, x.dims(), x.device())?))
    }
}

/// GELU, tanh approximation (GPT-2's `gelu_new`).
pub fn gelu(x: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op1(Gelu)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};
    use rand::{Rng, SeedableRng};

    fn vals(n: usize, seed: u64) -> Vec<f32> {
        let mut r = rand_chacha::ChaCha20Rng::seed_from_u64(seed);
        (0..n).map(|_| r.gen_range(-1.5..1.5)).collect()
    }

    /// Each op's gradients against the same function built from candle's generic ops.
    #[test]
    fn ops_match_candles_generic_ops_forward_and_backward() {
        let dev = Device::Cpu;
        let (n, i, o) = (7, 5, 3);
        let x = Var::from_vec(vals(n * i, 1), (n, i), &dev).unwrap();
        let w = Var::from_vec(vals(i * o, 2), (i, o), &dev).unwrap();
        let b = Var::from_vec(vals(o, 3), o, &dev).unwrap();
        let lw = Var::from_vec(vals(o, 4), o, &dev).unwrap();
        let lb = Var::from_vec(vals(o, 5), o, &dev).unwrap();
        let r = Tensor::from_vec(vals(n * o, 6), (n, o), &dev).unwrap();
        let ours = {
            let y = linear(x.as_tensor(), w.as_tensor(), b.as_tensor()).unwrap();
            let y = gelu(&layer_norm_rows(&y, lw.as_tensor(), lb.as_tensor(), 1e-5).unwrap()).unwrap();
            (y.clone(), (y * &r).unwrap().sum_all().unwrap().backward().unwrap())
        };
        let theirs = {
            let y = x.as_tensor().matmul(w.as_tensor()).unwrap().broadcast_add(b.as_tensor()).unwrap();
            let y = crate::norm::layer_norm(&y, lw.as_tensor(), lb.as_tensor(), 1e-5).unwrap().gelu().unwrap();
            (y.clone(), (y * &r).unwrap().sum_all().unwrap().backward().unwrap())
        };
        let v = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let close = |a: Vec<f32>, b: Vec<f32>, what: &str| {
            assert_eq!(a.len(), b.len());
            for (p, q) in a.iter().zip(&b) {
                assert!((p - q).abs() < 1e-4 * (1.0 + q.abs()), "{what}: {p} vs {q}");
            }
        };
        close(v(&ours.0), v(&theirs.0), "output");
        for (name, var) in [("x", &x), ("w", &w), ("b", &b), ("ln weight", &lw), ("ln bias", &lb)] {
            close(v(ours.1.get(var.as_tensor()).unwrap()), v(theirs.1.get(var.as_tensor()).unwrap()), name);
        }
        // leading dimensions are kept
        let x3 = Tensor::from_vec(vals(2 * 3 * i, 7), (2, 3, i), &dev).unwrap();
        assert_eq!(linear(&x3, w.as_tensor(), b.as_tensor()).unwrap().dims(), &[2, 3, o]);
    }
}
