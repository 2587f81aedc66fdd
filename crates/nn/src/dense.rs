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

/// `x · W + b` on raw rows: x `[n, i]`, W `[i, o]`, b `[o]`.
pub(crate) fn linear_rows(x: &[f32], w: &[f32], b: &[f32], i: usize, o: usize) -> Vec<f32> {
    let n = x.len() / i;
    let mut y: Vec<f32> = b.iter().copied().cycle().take(n * o).collect();
    matmul((n, o, i), &mut y, true, x, (i, 1), w, (o, 1));
    y
}

impl CustomOp3 for Linear {
    fn name(&self) -> &'static str {
        "uwdt-linear"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let ((n, i), (i2, o)) = (dims2(l1, "linear input")?, dims2(l2, "linear weight")?);
        let (x, w, b) = (
            contiguous(s1, l1, "linear input")?,
            contiguous(s2, l2, "linear weight")?,
            contiguous(s3, l3, "linear bias")?,
        );
        if i != i2 || b.len() != o {
            candle_core::bail!(
                "linear: input {:?}, weight {:?}, bias {:?}",
                l1.dims(),
                l2.dims(),
                l3.dims()
            );
        }
        Ok((
            CpuStorage::F32(linear_rows(x, w, b, i, o)),
            Shape::from((n, o)),
        ))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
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
    let y = x.reshape((rows, i))?.contiguous()?.apply_op3(
        &w.contiguous()?,
        &b.contiguous()?,
        Linear,
    )?;
    let mut out = dims;
    *out.last_mut().expect("at least 1-D") = w.dims()[1];
    y.reshape(out)
}

type RowStats = (Vec<f32>, Vec<f32>);

/// Layer norm of raw rows of width `d`: output and per-row (mean, 1/std).
pub(crate) fn layer_norm_fwd(
    x: &[f32],
    w: &[f32],
    b: &[f32],
    d: usize,
    eps: f32,
) -> (Vec<f32>, RowStats) {
    let n = x.len() / d;
    let (mut mean, mut rstd) = (vec![0f32; n], vec![0f32; n]);
    let mut y = vec![0f32; n * d];
    for (r, (xr, yr)) in x.chunks_exact(d).zip(y.chunks_exact_mut(d)).enumerate() {
        let m = xr.iter().map(|v| *v as f64).sum::<f64>() / d as f64;
        let var = xr.iter().map(|v| (*v as f64 - m).powi(2)).sum::<f64>() / d as f64;
        let rs = (1.0 / (var + eps as f64).sqrt()) as f32;
        let m = m as f32;
        for j in 0..d {
            yr[j] = (xr[j] - m) * rs * w[j] + b[j];
        }
        mean[r] = m;
        rstd[r] = rs;
    }
    (y, (mean, rstd))
}

struct LayerNorm {
    eps: f32,
    /// (mean, 1/std) of each row, from the forward pass.
    saved: Arc<Mutex<Option<RowStats>>>,
}

impl CustomOp3 for LayerNorm {
    fn name(&self) -> &'static str {
        "uwdt-layer-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (n, d) = dims2(l1, "layer norm input")?;
        let (x, w, b) = (
            contiguous(s1, l1, "layer norm input")?,
            contiguous(s2, l2, "layer norm weight")?,
            contiguous(s3, l3, "layer norm bias")?,
        );
        if w.len() != d || b.len() != d {
            candle_core::bail!(
                "layer norm: {d} features, weight {}, bias {}",
                w.len(),
                b.len()
            );
        }
        let (y, (mean, rstd)) = layer_norm_fwd(x, w, b, d, self.eps);
        *self.saved.lock().expect("layer norm state") = Some((mean, rstd));
        Ok((CpuStorage::F32(y), Shape::from((n, d))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (mean, rstd) = self
            .saved
            .lock()
            .expect("layer norm state")
            .clone()
            .ok_or_else(|| candle_core::Error::Msg("layer norm backward before forward".into()))?;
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
        Ok((
            Some(Tensor::from_vec(gx, (n, d), dev)?),
            Some(Tensor::from_vec(gw, d, dev)?),
            Some(Tensor::from_vec(gb, d, dev)?),
        ))
    }
}

/// Layer normalisation over the last dimension (any leading dimensions).
pub fn layer_norm_rows(x: &Tensor, w: &Tensor, b: &Tensor, eps: f32) -> Result<Tensor> {
    let dims = x.dims().to_vec();
    let d = *dims.last().unwrap_or(&0);
    let op = LayerNorm {
        eps,
        saved: Arc::new(Mutex::new(None)),
    };
    x.reshape((x.elem_count() / d.max(1), d))?
        .contiguous()?
        .apply_op3(&w.contiguous()?, &b.contiguous()?, op)?
        .reshape(dims)
}

const SQRT_2_OVER_PI: f32 = 0.797_884_6;

#[inline]
fn gelu_parts(x: f32) -> (f32, f32) {
    let u = SQRT_2_OVER_PI * (x + 0.044715 * x * x * x);
    // tanh through one exp (libm's tanhf is several times slower); saturates cleanly
    let t = 1.0 - 2.0 / ((2.0 * u).exp() + 1.0);
    let y = 0.5 * x * (1.0 + t);
    let dy =
        0.5 * (1.0 + t) + 0.5 * x * (1.0 - t * t) * SQRT_2_OVER_PI * (1.0 + 3.0 * 0.044715 * x * x);
    (y, dy)
}

struct Gelu;

/// GELU of raw values.
pub(crate) fn gelu_vec(x: &[f32]) -> Vec<f32> {
    x.iter().map(|v| gelu_parts(*v).0).collect()
}

impl CustomOp1 for Gelu {
    fn name(&self) -> &'static str {
        "uwdt-gelu"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = contiguous(s, l, "gelu input")?;
        Ok((CpuStorage::F32(gelu_vec(x)), l.shape().clone()))
    }

    fn bwd(&self, x: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let g = with_slice(x, |xs| {
            with_slice(grad, |g| {
                xs.iter()
                    .zip(g)
                    .map(|(x, g)| g * gelu_parts(*x).1)
                    .collect::<Vec<f32>>()
            })
        })??;
        Ok(Some(Tensor::from_vec(g, x.dims(), x.device())?))
    }
}

/// GELU, tanh approximation (GPT-2's `gelu_new`).
pub fn gelu(x: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op1(Gelu)
}

/// Causal self-attention over `qkv` `[b, t, 3d]` (queries, keys, values side by side) with
/// `heads` heads: `[b, t, d]`. Keys of invalid tokens (`valid[b·t]` false) are masked as
/// well; a query that sees no valid key (a padding token) attends uniformly and its output
/// is never used. `drop` is an optional inverted-dropout mask on the attention weights,
/// `[b, heads, t, t]`.
pub fn attention(
    qkv: &Tensor,
    heads: usize,
    valid: Vec<bool>,
    drop: Option<Vec<f32>>,
) -> Result<Tensor> {
    let op = Attention {
        heads,
        valid,
        drop,
        probs: Arc::new(Mutex::new(None)),
    };
    qkv.contiguous()?.apply_op1(op)
}

/// Forward of causal attention on raw `qkv` `[b, t, 3d]`: output `[b, t, d]` and the
/// softmax weights `[b, heads, t, t]`.
pub(crate) fn attention_fwd(
    qkv: &[f32],
    b: usize,
    t: usize,
    d: usize,
    heads: usize,
    valid_all: &[bool],
    drop: Option<&[f32]>,
) -> (Vec<f32>, Vec<f32>) {
    use rayon::prelude::*;
    let dh = d / heads;
    let h = heads;
    let scale = 1.0 / (dh as f32).sqrt();
    let mut y = vec![0f32; b * t * d];
    let mut probs = vec![0f32; b * h * t * t];
    y.par_chunks_mut(t * d)
        .zip(probs.par_chunks_mut(h * t * t))
        .enumerate()
        .for_each(|(bi, (yb, pb))| {
            let base = &qkv[bi * t * 3 * d..(bi + 1) * t * 3 * d];
            let valid = &valid_all[bi * t..(bi + 1) * t];
            let mut pd = vec![0f32; t * t];
            for hi in 0..h {
                let p = &mut pb[hi * t * t..(hi + 1) * t * t];
                // S = Q Kᵀ (t × t): Q rows at offset hi·dh, K at d + hi·dh, row stride 3d
                matmul(
                    (t, t, dh),
                    p,
                    false,
                    &base[hi * dh..],
                    (3 * d, 1),
                    &base[d + hi * dh..],
                    (1, 3 * d),
                );
                for i in 0..t {
                    let row = &mut p[i * t..(i + 1) * t];
                    let mut mx = f32::NEG_INFINITY;
                    for j in 0..t {
                        row[j] = if j > i || !valid[j] {
                            -1e9
                        } else {
                            row[j] * scale
                        };
                        mx = mx.max(row[j]);
                    }
                    let mut z = 0f32;
                    for v in row.iter_mut() {
                        *v = (*v - mx).exp();
                        z += *v;
                    }
                    for v in row.iter_mut() {
                        *v /= z;
                    }
                }
                let pm: &[f32] = match drop {
                    Some(m) => {
                        let m = &m[(bi * h + hi) * t * t..(bi * h + hi + 1) * t * t];
                        for ((o, p), m) in pd.iter_mut().zip(p.iter()).zip(m) {
                            *o = p * m;
                        }
                        &pd
                    }
                    None => p,
                };
                // Y_h (t × dh) = P V_h, written into columns hi·dh.. of y (row stride d)
                let mut yh = vec![0f32; t * dh];
                matmul(
                    (t, dh, t),
                    &mut yh,
                    false,
                    pm,
                    (t, 1),
                    &base[2 * d + hi * dh..],
                    (3 * d, 1),
                );
                for i in 0..t {
                    yb[i * d + hi * dh..i * d + (hi + 1) * dh]
                        .copy_from_slice(&yh[i * dh..(i + 1) * dh]);
                }
            }
        });
    (y, probs)
}

struct Attention {
    heads: usize,
    valid: Vec<bool>,
    drop: Option<Vec<f32>>,
    /// Softmax weights P per (batch, head), `[b, heads, t, t]`, from the forward pass.
    probs: Arc<Mutex<Option<Vec<f32>>>>,
}

impl Attention {
    fn dims(&self, d: &[usize]) -> Result<(usize, usize, usize, usize)> {
        let [b, t, d3] = match d {
            [b, t, d3] => [*b, *t, *d3],
            _ => candle_core::bail!("attention: qkv must be [b, t, 3d], got {d:?}"),
        };
        let dm = d3 / 3;
        if d3 % 3 != 0 || self.heads == 0 || dm % self.heads != 0 || self.valid.len() != b * t {
            candle_core::bail!(
                "attention: qkv {d:?} with {} heads and {} validity flags",
                self.heads,
                self.valid.len()
            );
        }
        if let Some(m) = &self.drop {
            if m.len() != b * self.heads * t * t {
                candle_core::bail!(
                    "attention: dropout mask of {} for {b}x{}x{t}x{t}",
                    m.len(),
                    self.heads
                );
            }
        }
        Ok((b, t, dm, dm / self.heads))
    }
}

impl CustomOp1 for Attention {
    fn name(&self) -> &'static str {
        "uwdt-causal-attention"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, t, d, _) = self.dims(l.dims())?;
        let qkv = contiguous(s, l, "attention input")?;
        let (y, probs) = attention_fwd(qkv, b, t, d, self.heads, &self.valid, self.drop.as_deref());
        *self.probs.lock().expect("attention state") = Some(probs);
        Ok((CpuStorage::F32(y), Shape::from((b, t, d))))
    }

    fn bwd(&self, qkv: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        use rayon::prelude::*;
        let (b, t, d, dh) = self.dims(qkv.dims())?;
        let probs = self
            .probs
            .lock()
            .expect("attention state")
            .take()
            .ok_or_else(|| {
                candle_core::Error::Msg("attention backward before forward (or twice)".into())
            })?;
        let h = self.heads;
        let scale = 1.0 / (dh as f32).sqrt();
        let gq = with_slice(qkv, |x| {
            with_slice(grad, |gy| {
                let mut g = vec![0f32; b * t * 3 * d];
                g.par_chunks_mut(t * 3 * d)
                    .enumerate()
                    .for_each(|(bi, gb)| {
                        let base = &x[bi * t * 3 * d..(bi + 1) * t * 3 * d];
                        let gyb = &gy[bi * t * d..(bi + 1) * t * d];
                        let (mut pd, mut dp) = (vec![0f32; t * t], vec![0f32; t * t]);
                        let mut tmp = vec![0f32; t * dh];
                        for hi in 0..h {
                            let p = &probs[(bi * h + hi) * t * t..(bi * h + hi + 1) * t * t];
                            let m = self
                                .drop
                                .as_ref()
                                .map(|m| &m[(bi * h + hi) * t * t..(bi * h + hi + 1) * t * t]);
                            match m {
                                Some(m) => pd
                                    .iter_mut()
                                    .zip(p)
                                    .zip(m)
                                    .for_each(|((o, p), m)| *o = p * m),
                                None => pd.copy_from_slice(p),
                            }
                            // dV (t × dh) = Pdᵀ dY
                            matmul(
                                (t, dh, t),
                                &mut tmp,
                                false,
                                &pd,
                                (1, t),
                                &gyb[hi * dh..],
                                (d, 1),
                            );
                            for i in 0..t {
                                gb[i * 3 * d + 2 * d + hi * dh..][..dh]
                                    .copy_from_slice(&tmp[i * dh..(i + 1) * dh]);
                            }
                            // dPd (t × t) = dY Vᵀ; dP = dPd ⊙ mask; dS = P ⊙ (dP − Σ_j dP P)
                            matmul(
                                (t, t, dh),
                                &mut dp,
                                false,
                                &gyb[hi * dh..],
                                (d, 1),
                                &base[2 * d + hi * dh..],
                                (1, 3 * d),
                            );
                            if let Some(m) = m {
                                dp.iter_mut().zip(m).for_each(|(v, m)| *v *= m);
                            }
                            for i in 0..t {
                                let (pr, dr) =
                                    (&p[i * t..(i + 1) * t], &mut dp[i * t..(i + 1) * t]);
                                let s: f32 = pr.iter().zip(dr.iter()).map(|(p, d)| p * d).sum();
                                for (dv, pv) in dr.iter_mut().zip(pr) {
                                    *dv = pv * (*dv - s) * scale;
                                }
                            }
                            // dQ = dS K, dK = dSᵀ Q (scale folded into dS)
                            matmul(
                                (t, dh, t),
                                &mut tmp,
                                false,
                                &dp,
                                (t, 1),
                                &base[d + hi * dh..],
                                (3 * d, 1),
                            );
                            for i in 0..t {
                                gb[i * 3 * d + hi * dh..][..dh]
                                    .copy_from_slice(&tmp[i * dh..(i + 1) * dh]);
                            }
                            matmul(
                                (t, dh, t),
                                &mut tmp,
                                false,
                                &dp,
                                (1, t),
                                &base[hi * dh..],
                                (3 * d, 1),
                            );
                            for i in 0..t {
                                gb[i * 3 * d + d + hi * dh..][..dh]
                                    .copy_from_slice(&tmp[i * dh..(i + 1) * dh]);
                            }
                        }
                    });
                g
            })
        })??;
        Ok(Some(Tensor::from_vec(gq, qkv.dims(), qkv.device())?))
    }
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
            let y =
                gelu(&layer_norm_rows(&y, lw.as_tensor(), lb.as_tensor(), 1e-5).unwrap()).unwrap();
            (
                y.clone(),
                (y * &r).unwrap().sum_all().unwrap().backward().unwrap(),
            )
        };
        let theirs = {
            let y = x
                .as_tensor()
                .matmul(w.as_tensor())
                .unwrap()
                .broadcast_add(b.as_tensor())
                .unwrap();
            let y = crate::norm::layer_norm(&y, lw.as_tensor(), lb.as_tensor(), 1e-5)
                .unwrap()
                .gelu()
                .unwrap();
            (
                y.clone(),
                (y * &r).unwrap().sum_all().unwrap().backward().unwrap(),
            )
        };
        let v = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let close = |a: Vec<f32>, b: Vec<f32>, what: &str| {
            assert_eq!(a.len(), b.len());
            for (p, q) in a.iter().zip(&b) {
                assert!((p - q).abs() < 1e-4 * (1.0 + q.abs()), "{what}: {p} vs {q}");
            }
        };
        close(v(&ours.0), v(&theirs.0), "output");
        for (name, var) in [
            ("x", &x),
            ("w", &w),
            ("b", &b),
            ("ln weight", &lw),
            ("ln bias", &lb),
        ] {
            close(
                v(ours.1.get(var.as_tensor()).unwrap()),
                v(theirs.1.get(var.as_tensor()).unwrap()),
                name,
            );
        }
        // leading dimensions are kept
        let x3 = Tensor::from_vec(vals(2 * 3 * i, 7), (2, 3, i), &dev).unwrap();
        assert_eq!(
            linear(&x3, w.as_tensor(), b.as_tensor()).unwrap().dims(),
            &[2, 3, o]
        );
    }

    #[test]
    fn attention_matches_candles_generic_ops_forward_and_backward() {
        let dev = Device::Cpu;
        let (b, t, d, h) = (2, 7, 6, 2);
        let dh = d / h;
        let qkv = Var::from_vec(vals(b * t * 3 * d, 31), (b, t, 3 * d), &dev).unwrap();
        let mut valid = vec![true; b * t];
        valid[t] = false; // left padding of sequence 1
        valid[t + 1] = false;
        let drop: Vec<f32> = (0..b * h * t * t)
            .map(|i| if i % 9 == 4 { 0.0 } else { 1.25 })
            .collect();
        let r = Tensor::from_vec(vals(b * t * d, 32), (b, t, d), &dev).unwrap();
        for with_drop in [false, true] {
            let ours = attention(
                qkv.as_tensor(),
                h,
                valid.clone(),
                with_drop.then(|| drop.clone()),
            )
            .unwrap();
            let g1 = (&ours * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let mut mask = vec![0f32; b * t * t];
            for bi in 0..b {
                for i in 0..t {
                    for j in 0..t {
                        if j > i || !valid[bi * t + j] {
                            mask[(bi * t + i) * t + j] = -1e9;
                        }
                    }
                }
            }
            let mask = Tensor::from_vec(mask, (b, 1, t, t), &dev).unwrap();
            let x = qkv.as_tensor();
            let head = |i: usize| {
                x.narrow(2, i * d, d)
                    .unwrap()
                    .reshape((b, t, h, dh))
                    .unwrap()
                    .transpose(1, 2)
                    .unwrap()
                    .contiguous()
                    .unwrap()
            };
            let (q, k, v) = (head(0), head(1), head(2));
            let s = (q.matmul(&k.t().unwrap()).unwrap() * (1.0 / (dh as f64).sqrt()))
                .unwrap()
                .broadcast_add(&mask)
                .unwrap();
            let mut p = crate::norm::softmax(&s).unwrap();
            if with_drop {
                p = (p * Tensor::from_vec(drop.clone(), (b, h, t, t), &dev).unwrap()).unwrap();
            }
            let theirs = p
                .matmul(&v)
                .unwrap()
                .transpose(1, 2)
                .unwrap()
                .reshape((b, t, d))
                .unwrap();
            let g2 = (&theirs * &r)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            let v = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            // padding queries' outputs are unused and may differ (uniform weights over
            // masked keys); compare the valid ones
            let (a, bb) = (v(&ours), v(&theirs));
            for i in 0..b * t {
                if valid[i] {
                    for j in 0..d {
                        let (p, q) = (a[i * d + j], bb[i * d + j]);
                        assert!(
                            (p - q).abs() < 1e-4 * (1.0 + q.abs()),
                            "drop {with_drop} output {i},{j}: {p} vs {q}"
                        );
                    }
                }
            }
            for (p, q) in v(g1.get(qkv.as_tensor()).unwrap())
                .iter()
                .zip(&v(g2.get(qkv.as_tensor()).unwrap()))
            {
                assert!(
                    (p - q).abs() < 1e-4 * (1.0 + q.abs()),
                    "drop {with_drop} gradient: {p} vs {q}"
                );
            }
        }
    }
}
