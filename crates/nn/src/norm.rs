//! Normalisation layers.
//!
//! - [`bn_relu_dropout`]: batch normalisation over the rows of a channels-last
//!   `[rows, C]` matrix, then ReLU, then spatial (whole-channel) dropout — the three steps
//!   after each encoder convolution, fused into one candle custom op with its backward.
//!   Done with candle's element-wise ops this would be ~25 passes over the largest
//!   activations of the model per training step.
//! - [`layer_norm`], [`softmax`], [`log_softmax`]: from candle's basic ops, which all have
//!   a backward pass (`candle_nn`'s fused LayerNorm and `softmax_last_dim` cut the graph
//!   silently; `docs/performance.md`, "candle 0.11.1 as found").

use crate::conv::{contiguous, with_slice};
use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor, D};
use rayon::prelude::*;
use std::sync::{Arc, Mutex};

/// Rows per partial sum of the batch statistics (fixed, so sums do not depend on threads).
const STAT_ROWS: usize = 2048;

/// How [`bn_relu_dropout`] normalises.
#[derive(Clone, Debug)]
pub enum BatchNormMode {
    /// Batch statistics; `keep[n·C + c]` is 0 (channel `c` of image `n` dropped) or the
    /// inverted-dropout scale 1/(1−p).
    Train { keep: Vec<f32> },
    /// Running statistics, no dropout.
    Eval { mean: Vec<f32>, var: Vec<f32> },
}

/// Batch statistics of one training call (biased variance, as used to normalise).
#[derive(Clone, Debug, PartialEq)]
pub struct BatchStats {
    pub mean: Vec<f32>,
    pub var: Vec<f32>,
    pub rows: usize,
}

/// Per-channel mean and 1/std used by a forward pass.
pub(crate) type MeanRstd = (Vec<f32>, Vec<f32>);

/// Per-channel sums and sums of squares: f32 within fixed blocks of rows, f64 across
/// blocks (in block order, whatever the thread count).
fn stats(x: &[f32], c: usize) -> (Vec<f64>, Vec<f64>) {
    let partials: Vec<(Vec<f32>, Vec<f32>)> = x
        .par_chunks(STAT_ROWS * c)
        .map(|blk| {
            let (mut s, mut q) = (vec![0f32; c], vec![0f32; c]);
            for row in blk.chunks_exact(c) {
                for ((s, q), v) in s.iter_mut().zip(q.iter_mut()).zip(row) {
                    *s += v;
                    *q += v * v;
                }
            }
            (s, q)
        })
        .collect();
    let (mut s, mut q) = (vec![0f64; c], vec![0f64; c]);
    for (ps, pq) in &partials {
        for i in 0..c {
            s[i] += ps[i] as f64;
            q[i] += pq[i] as f64;
        }
    }
    (s, q)
}

/// Forward of batch norm → ReLU → dropout on the rows of `x` (`c` channels, `per` rows
/// per image): the output and the (mean, 1/std) it normalised with.
pub(crate) fn bn_forward(
    x: &[f32],
    c: usize,
    per: usize,
    gamma: &[f32],
    beta: &[f32],
    mode: &BatchNormMode,
    eps: f32,
) -> Result<(Vec<f32>, MeanRstd)> {
    let rows = x.len() / c.max(1);
    if gamma.len() != c
        || beta.len() != c
        || rows == 0
        || rows * c != x.len()
        || !rows.is_multiple_of(per)
    {
        candle_core::bail!(
            "batch norm: {rows}x{c} input, {} weights, {per} rows per image",
            gamma.len()
        );
    }
    let (mean, rstd, keep): (Vec<f32>, Vec<f32>, Option<&[f32]>) = match mode {
        BatchNormMode::Train { keep } => {
            if keep.len() != rows / per * c {
                candle_core::bail!("batch norm: dropout mask of {} for {rows}x{c}", keep.len());
            }
            let (s, q) = stats(x, c);
            let n = rows as f64;
            let mean = s.iter().map(|s| (s / n) as f32).collect();
            let rstd = s
                .iter()
                .zip(&q)
                .map(|(s, q)| {
                    let var = (q / n - (s / n) * (s / n)).max(0.0);
                    (1.0 / (var + eps as f64).sqrt()) as f32
                })
                .collect();
            (mean, rstd, Some(keep.as_slice()))
        }
        BatchNormMode::Eval { mean, var } => {
            if mean.len() != c || var.len() != c {
                candle_core::bail!(
                    "batch norm: running statistics of {} / {} for {c} channels",
                    mean.len(),
                    var.len()
                );
            }
            (
                mean.clone(),
                var.iter().map(|v| 1.0 / (v + eps).sqrt()).collect(),
                None,
            )
        }
    };
    // y = relu(a·x + b) · keep with a = γ/σ, b = β − a·μ
    let a: Vec<f32> = (0..c).map(|j| gamma[j] * rstd[j]).collect();
    let b: Vec<f32> = (0..c).map(|j| beta[j] - a[j] * mean[j]).collect();
    let mut y = vec![0f32; rows * c];
    y.par_chunks_mut(per * c)
        .zip(x.par_chunks(per * c))
        .enumerate()
        .for_each(|(n, (yi, xi))| {
            // fold the dropout mask into the affine map: relu(a x + b)·k = relu(a k x + b k), k ≥ 0
            let (ak, bk): (Vec<f32>, Vec<f32>) = match keep {
                Some(k) => (0..c)
                    .map(|j| (a[j] * k[n * c + j], b[j] * k[n * c + j]))
                    .unzip(),
                None => (a.clone(), b.clone()),
            };
            for (yr, xr) in yi.chunks_exact_mut(c).zip(xi.chunks_exact(c)) {
                for (((y, x), a), b) in yr.iter_mut().zip(xr).zip(&ak).zip(&bk) {
                    *y = (a * x + b).max(0.0);
                }
            }
        });
    Ok((y, (mean, rstd)))
}

/// First half of the batch-norm backward: with g = dL/d(γx̂ + β) = dy · keep · [y > 0],
/// per channel Σg (= dL/dβ) and Σg·x̂ (= dL/dγ). g itself is not stored: the second half
/// ([`bn_input_grad_rows`]) recomputes it row by row. Sums are f32 within an image and
/// f64 across images, in order.
pub(crate) fn bn_grad_sums(
    x: &[f32],
    y: &[f32],
    dy: &[f32],
    c: usize,
    per: usize,
    (mean, rstd): &MeanRstd,
    keep: Option<&[f32]>,
) -> (Vec<f64>, Vec<f64>) {
    let blk = per * c;
    let sums: Vec<(Vec<f32>, Vec<f32>)> = x
        .par_chunks(blk)
        .zip(y.par_chunks(blk).zip(dy.par_chunks(blk)))
        .enumerate()
        .map(|(n, (xi, (yi, di)))| {
            let (mut sg, mut sgx) = (vec![0f32; c], vec![0f32; c]);
            let ones = vec![1f32; c];
            let k = keep.map_or(ones.as_slice(), |k| &k[n * c..(n + 1) * c]);
            for ((xr, yr), dr) in xi
                .chunks_exact(c)
                .zip(yi.chunks_exact(c))
                .zip(di.chunks_exact(c))
            {
                for ((((x, y), d), k), (s, sx)) in xr
                    .iter()
                    .zip(yr)
                    .zip(dr)
                    .zip(k)
                    .zip(sg.iter_mut().zip(sgx.iter_mut()))
                {
                    let v = if *y > 0.0 { d * k } else { 0.0 };
                    *s += v;
                    *sx += v * x;
                }
            }
            (sg, sgx)
        })
        .collect();
    let (mut sg, mut sgx) = (vec![0f64; c], vec![0f64; c]);
    for (a, b) in &sums {
        for j in 0..c {
            sg[j] += a[j] as f64;
            sgx[j] += b[j] as f64;
        }
    }
    let sgxh = (0..c)
        .map(|j| rstd[j] as f64 * (sgx[j] - mean[j] as f64 * sg[j]))
        .collect();
    (sg, sgxh)
}

/// dL/dx for rows `r0..` (as many as `out` holds): A·g + B·x + C with g = dy · keep ·
/// [y > 0] recomputed on the fly (`per` rows per image, for the dropout mask).
#[allow(clippy::too_many_arguments)]
pub(crate) fn bn_input_grad_rows(
    coef: &[Vec<f32>; 3],
    x: &[f32],
    y: &[f32],
    dy: &[f32],
    keep: Option<&[f32]>,
    per: usize,
    r0: usize,
    out: &mut [f32],
) {
    let [a, b, cc] = coef;
    let c = a.len();
    let rows = out.len() / c;
    let mut ak = vec![0f32; c];
    let mut done = 0;
    // one image's rows at a time: the dropout mask folds into the coefficient of g
    while done < rows {
        let r = r0 + done;
        let n = r / per;
        let seg = ((n + 1) * per - r).min(rows - done);
        match keep {
            Some(k) => ak
                .iter_mut()
                .zip(a)
                .zip(&k[n * c..(n + 1) * c])
                .for_each(|((o, a), k)| *o = a * k),
            None => ak.copy_from_slice(a),
        }
        let (at, len) = (r * c, seg * c);
        let rows_in = x[at..at + len]
            .chunks_exact(c)
            .zip(y[at..at + len].chunks_exact(c))
            .zip(dy[at..at + len].chunks_exact(c));
        for (o, ((xr, yr), dr)) in out[done * c..done * c + len]
            .chunks_exact_mut(c)
            .zip(rows_in)
        {
            for (((((o, x), y), d), ak), (b, cc)) in o
                .iter_mut()
                .zip(xr)
                .zip(yr)
                .zip(dr)
                .zip(&ak)
                .zip(b.iter().zip(cc))
            {
                let g = if *y > 0.0 { *d } else { 0.0 };
                *o = ak * g + b * x + cc;
            }
        }
        done += seg;
    }
}

/// Second half: dL/dx = A·g + B·x + C per channel. Training (batch statistics depend on
/// x): dx = γσ⁻¹/n (n g − Σg − x̂ Σgx̂); evaluation: dx = γσ⁻¹ g.
pub(crate) fn bn_input_coefficients(
    gamma: &[f32],
    (mean, rstd): &MeanRstd,
    sg: &[f64],
    sgxh: &[f64],
    rows: usize,
    train: bool,
) -> [Vec<f32>; 3] {
    let c = gamma.len();
    let n = rows as f64;
    let (mut a, mut b, mut cc) = (vec![0f32; c], vec![0f32; c], vec![0f32; c]);
    for j in 0..c {
        let gr = gamma[j] as f64 * rstd[j] as f64;
        a[j] = gr as f32;
        if train {
            let r = rstd[j] as f64;
            b[j] = (-gr * r * sgxh[j] / n) as f32;
            cc[j] = (-gr * sg[j] / n + gr * r * mean[j] as f64 * sgxh[j] / n) as f32;
        }
    }
    [a, b, cc]
}

/// Backward of [`bn_forward`]: (dL/dx if `need_x`, dL/dγ, dL/dβ) from the input `x`, the
/// output `y` and dL/dy. `keep` is the training mode's dropout mask (None: evaluation).
#[allow(clippy::too_many_arguments)]
pub(crate) fn bn_backward(
    x: &[f32],
    y: &[f32],
    dy: &[f32],
    c: usize,
    per: usize,
    gamma: &[f32],
    stats: &MeanRstd,
    keep: Option<&[f32]>,
    need_x: bool,
) -> (Option<Vec<f32>>, Vec<f32>, Vec<f32>) {
    let (sg, sgxh) = bn_grad_sums(x, y, dy, c, per, stats, keep);
    let to32 = |v: &[f64]| v.iter().map(|v| *v as f32).collect::<Vec<f32>>();
    let (gg, gb) = (to32(&sgxh), to32(&sg));
    let gx = need_x.then(|| {
        let coef = bn_input_coefficients(gamma, stats, &sg, &sgxh, x.len() / c, keep.is_some());
        let mut gx = vec![0f32; x.len()];
        gx.par_chunks_mut(per * c)
            .enumerate()
            .for_each(|(n, gi)| bn_input_grad_rows(&coef, x, y, dy, keep, per, n * per, gi));
        gx
    });
    (gx, gg, gb)
}

/// Batch statistics from the (mean, 1/std) of a training forward pass.
pub(crate) fn batch_stats((mean, rstd): &MeanRstd, eps: f32, rows: usize) -> BatchStats {
    let var = rstd
        .iter()
        .map(|r| (1.0 / (r * r) - eps).max(0.0))
        .collect();
    BatchStats {
        mean: mean.clone(),
        var,
        rows,
    }
}

struct BnReluDropout {
    mode: BatchNormMode,
    eps: f32,
    rows_per_image: usize,
    /// (mean, 1/std) used by the forward pass, kept for the backward pass.
    used: Arc<Mutex<Option<MeanRstd>>>,
}

impl CustomOp3 for BnReluDropout {
    fn name(&self) -> &'static str {
        "uwdt-bn-relu-dropout"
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
        let x = contiguous(s1, l1, "batch norm input")?;
        let (gamma, beta) = (
            contiguous(s2, l2, "batch norm weight")?,
            contiguous(s3, l3, "batch norm bias")?,
        );
        let [rows, c] = match l1.dims() {
            [r, c] => [*r, *c],
            d => candle_core::bail!("batch norm: input must be [rows, channels], got {d:?}"),
        };
        let (y, used) = bn_forward(x, c, self.rows_per_image, gamma, beta, &self.mode, self.eps)?;
        *self.used.lock().expect("batch norm state") = Some(used);
        Ok((CpuStorage::F32(y), Shape::from((rows, c))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        gamma: &Tensor,
        _beta: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let used = self
            .used
            .lock()
            .expect("batch norm state")
            .clone()
            .ok_or_else(|| candle_core::Error::Msg("batch norm backward before forward".into()))?;
        let (rows, c) = x.dims2()?;
        let gm: Vec<f32> = gamma.to_vec1()?;
        let keep = match &self.mode {
            BatchNormMode::Train { keep } => Some(keep.as_slice()),
            BatchNormMode::Eval { .. } => None,
        };
        let (gx, gg, gb) = with_slice(x, |xs| {
            with_slice(res, |ys| {
                with_slice(grad, |dy| {
                    bn_backward(
                        xs,
                        ys,
                        dy,
                        c,
                        self.rows_per_image,
                        &gm,
                        &used,
                        keep,
                        x.track_op(),
                    )
                })
            })
        })???;
        let dev = x.device();
        Ok((
            gx.map(|v| Tensor::from_vec(v, (rows, c), dev))
                .transpose()?,
            Some(Tensor::from_vec(gg, c, dev)?),
            Some(Tensor::from_vec(gb, c, dev)?),
        ))
    }
}

/// Batch norm → ReLU → spatial dropout on `x` `[rows, C]`, whose rows come in blocks of
/// `rows_per_image` per image (the dropout mask is per image and channel). Returns the
/// output and, in training mode, the batch statistics (for the running averages).
pub fn bn_relu_dropout(
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    mode: BatchNormMode,
    eps: f32,
    rows_per_image: usize,
) -> Result<(Tensor, Option<BatchStats>)> {
    let train = matches!(mode, BatchNormMode::Train { .. });
    let used = Arc::new(Mutex::new(None));
    let op = BnReluDropout {
        mode,
        eps,
        rows_per_image,
        used: used.clone(),
    };
    let y = x.contiguous()?.apply_op3(gamma, beta, op)?;
    let stats = if train {
        let u = used
            .lock()
            .expect("batch norm state")
            .clone()
            .expect("set by forward");
        Some(batch_stats(&u, eps, x.dims()[0]))
    } else {
        None
    };
    Ok((y, stats))
}

/// Layer normalisation over the last dimension.
pub fn layer_norm(x: &Tensor, weight: &Tensor, bias: &Tensor, eps: f64) -> Result<Tensor> {
    let mean = x.mean_keepdim(D::Minus1)?;
    let xc = x.broadcast_sub(&mean)?;
    let var = xc.sqr()?.mean_keepdim(D::Minus1)?;
    xc.broadcast_div(&(var + eps)?.sqrt()?)?
        .broadcast_mul(weight)?
        .broadcast_add(bias)
}

/// Softmax over the last dimension.
pub fn softmax(x: &Tensor) -> Result<Tensor> {
    let e = x
        .broadcast_sub(&x.max_keepdim(D::Minus1)?.detach())?
        .exp()?;
    e.broadcast_div(&e.sum_keepdim(D::Minus1)?)
}

/// Log-softmax over the last dimension.
pub fn log_softmax(x: &Tensor) -> Result<Tensor> {
    let xs = x.broadcast_sub(&x.max_keepdim(D::Minus1)?.detach())?;
    xs.broadcast_sub(&xs.exp()?.sum_keepdim(D::Minus1)?.log()?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};
    use rand::{Rng, SeedableRng};

    fn vec(n: usize, seed: u64) -> Vec<f32> {
        let mut rng = rand_chacha::ChaCha20Rng::seed_from_u64(seed);
        (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect()
    }

    /// Reference forward in f64: normalise with the given stats, ReLU, dropout.
    fn reference(
        x: &[f32],
        g: &[f32],
        b: &[f32],
        c: usize,
        per: usize,
        keep: Option<&[f32]>,
        eval: Option<(&[f32], &[f32])>,
    ) -> Vec<f64> {
        let rows = x.len() / c;
        let (mean, var): (Vec<f64>, Vec<f64>) = match eval {
            Some((m, v)) => (
                m.iter().map(|v| *v as f64).collect(),
                v.iter().map(|v| *v as f64).collect(),
            ),
            None => (0..c)
                .map(|j| {
                    let m = (0..rows).map(|r| x[r * c + j] as f64).sum::<f64>() / rows as f64;
                    let v = (0..rows)
                        .map(|r| (x[r * c + j] as f64 - m).powi(2))
                        .sum::<f64>()
                        / rows as f64;
                    (m, v)
                })
                .unzip(),
        };
        (0..rows * c)
            .map(|i| {
                let (r, j) = (i / c, i % c);
                let y = (g[j] as f64 * (x[i] as f64 - mean[j]) / (var[j] + 1e-5).sqrt()
                    + b[j] as f64)
                    .max(0.0);
                y * keep.map_or(1.0, |k| k[r / per * c + j] as f64)
            })
            .collect()
    }

    #[test]
    fn forward_matches_the_reference_in_both_modes() {
        let (rows, c, per) = (60, 5, 6);
        let (x, g, b) = (vec(rows * c, 1), vec(c, 2), vec(c, 3));
        let keep: Vec<f32> = vec(rows / per * c, 4)
            .iter()
            .map(|v| if *v > 0.0 { 2.0 } else { 0.0 })
            .collect();
        let dev = Device::Cpu;
        let t = |v: &[f32], s: &[usize]| Tensor::from_vec(v.to_vec(), s, &dev).unwrap();
        let (y, st) = bn_relu_dropout(
            &t(&x, &[rows, c]),
            &t(&g, &[c]),
            &t(&b, &[c]),
            BatchNormMode::Train { keep: keep.clone() },
            1e-5,
            per,
        )
        .unwrap();
        let want = reference(&x, &g, &b, c, per, Some(&keep), None);
        for (a, w) in y
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
            .iter()
            .zip(&want)
        {
            assert!((*a as f64 - w).abs() < 1e-5, "{a} vs {w}");
        }
        let st = st.unwrap();
        let (m, v) = (
            vec(c, 5),
            vec(c, 6)
                .iter()
                .map(|v| v.abs() + 0.1)
                .collect::<Vec<f32>>(),
        );
        let (y2, none) = bn_relu_dropout(
            &t(&x, &[rows, c]),
            &t(&g, &[c]),
            &t(&b, &[c]),
            BatchNormMode::Eval {
                mean: m.clone(),
                var: v.clone(),
            },
            1e-5,
            per,
        )
        .unwrap();
        assert!(none.is_none() && st.rows == rows);
        let want = reference(&x, &g, &b, c, per, None, Some((&m, &v)));
        for (a, w) in y2
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
            .iter()
            .zip(&want)
        {
            assert!((*a as f64 - w).abs() < 1e-5, "{a} vs {w}");
        }
    }

    #[test]
    fn gradients_match_finite_differences_in_both_modes() {
        let (rows, c, per) = (24, 3, 4);
        let (x0, g0, b0, r) = (vec(rows * c, 11), vec(c, 12), vec(c, 13), vec(rows * c, 14));
        let keep: Vec<f32> = vec(rows / per * c, 15)
            .iter()
            .map(|v| if *v > -0.3 { 1.0 / 0.65 } else { 0.0 })
            .collect();
        let (m, v) = (
            vec(c, 16),
            vec(c, 17)
                .iter()
                .map(|v| v.abs() + 0.2)
                .collect::<Vec<f32>>(),
        );
        let dev = Device::Cpu;
        for eval in [false, true] {
            let mode = || {
                if eval {
                    BatchNormMode::Eval {
                        mean: m.clone(),
                        var: v.clone(),
                    }
                } else {
                    BatchNormMode::Train { keep: keep.clone() }
                }
            };
            let xv = Var::from_vec(x0.clone(), (rows, c), &dev).unwrap();
            let gv = Var::from_vec(g0.clone(), c, &dev).unwrap();
            let bv = Var::from_vec(b0.clone(), c, &dev).unwrap();
            let rt = Tensor::from_vec(r.clone(), (rows, c), &dev).unwrap();
            let (y, _) = bn_relu_dropout(
                xv.as_tensor(),
                gv.as_tensor(),
                bv.as_tensor(),
                mode(),
                1e-5,
                per,
            )
            .unwrap();
            let grads = (y * &rt).unwrap().sum_all().unwrap().backward().unwrap();
            let loss = |x: &[f32], g: &[f32], b: &[f32]| {
                let k = mode();
                let (kp, ev) = match &k {
                    BatchNormMode::Train { keep } => (Some(keep.as_slice()), None),
                    BatchNormMode::Eval { mean, var } => {
                        (None, Some((mean.as_slice(), var.as_slice())))
                    }
                };
                reference(x, g, b, c, per, kp, ev)
                    .iter()
                    .zip(&r)
                    .map(|(a, b)| a * *b as f64)
                    .sum::<f64>()
            };
            for (which, var) in [(0, &xv), (1, &gv), (2, &bv)] {
                let got: Vec<f32> = grads
                    .get(var.as_tensor())
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .to_vec1()
                    .unwrap();
                let base = [&x0, &g0, &b0][which].clone();
                for i in 0..base.len() {
                    let eps = 1e-3f32;
                    let f = |d: f32| {
                        let mut p = [x0.clone(), g0.clone(), b0.clone()];
                        p[which][i] += d;
                        loss(&p[0], &p[1], &p[2])
                    };
                    let fd = (f(eps) - f(-eps)) / (2.0 * eps as f64);
                    assert!(
                        (got[i] as f64 - fd).abs() < 2e-2 * (1.0 + fd.abs()),
                        "eval {eval} param {which}[{i}]: {} vs {fd}",
                        got[i]
                    );
                }
            }
        }
    }

    #[test]
    fn softmax_and_layer_norm_have_gradients() {
        let dev = Device::Cpu;
        let x = Var::from_vec(vec(12, 21), (3, 4), &dev).unwrap();
        let w = Var::from_vec(vec(4, 22), 4, &dev).unwrap();
        let b = Var::from_vec(vec(4, 23), 4, &dev).unwrap();
        let y = layer_norm(x.as_tensor(), w.as_tensor(), b.as_tensor(), 1e-5).unwrap();
        let s = softmax(&y).unwrap();
        let l = log_softmax(&y).unwrap();
        let sum: Vec<f32> = s.sum(1).unwrap().to_vec1().unwrap();
        assert!(sum.iter().all(|v| (v - 1.0).abs() < 1e-6));
        let diff = (s.log().unwrap() - &l)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(diff < 1e-5);
        let r = Tensor::from_vec(vec(12, 24), (3, 4), &dev).unwrap();
        let g = (l * r).unwrap().sum_all().unwrap().backward().unwrap();
        for v in [&x, &w, &b] {
            let n = g
                .get(v.as_tensor())
                .unwrap()
                .abs()
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            assert!(n > 0.0);
        }
    }
}
