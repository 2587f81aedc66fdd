//! The whole CNN state encoder — every (convolution → batch norm → ReLU → spatial
//! dropout) block, the flatten and the projection to d — as one candle custom op.
//!
//! Why one op: candle's autograd gives every node its own zero-filled gradient buffer and
//! an accumulation pass, and the first block's activations alone are 320 × 25 × 21 × 32
//! values per training step. As one op, the intermediate activations and their gradients
//! live in buffers of our own, and the only tensors candle sees are the observations
//! (no gradient), the parameters (concatenated into one vector by the caller, so their
//! gradients come back through candle's `cat`) and the embeddings. The maths is
//! [`crate::conv`]'s and [`crate::norm`]'s; the test below checks the op against the
//! same network composed from those ops and candle's.

use crate::conv::{backward_fused, contiguous, forward, matmul, with_slice, Geom};
use crate::norm::{
    batch_stats, bn_forward, bn_grad_sums, bn_input_coefficients, bn_input_grad_rows,
    BatchNormMode, BatchStats, MeanRstd,
};
use candle_core::{CpuStorage, CustomOp2, Layout, Result, Shape, Tensor};
use std::sync::{Arc, Mutex};

/// One observation `[C, H·W]` (the simulator's layout) → `[H·W, C]` (the encoder's).
pub fn to_channels_last(chw: &[f32], c: usize, hw: usize, out: &mut [f32]) {
    for ch in 0..c {
        for p in 0..hw {
            out[p * c + ch] = chw[ch * hw + p];
        }
    }
}

/// Sizes of the encoder.
#[derive(Clone, Debug, PartialEq)]
pub struct EncoderShape {
    /// Input (rows, columns, channels).
    pub input: (usize, usize, usize),
    pub channels: Vec<usize>,
    pub kernel: usize,
    pub stride: usize,
    pub padding: usize,
    pub d: usize,
    pub eps: f32,
}

impl EncoderShape {
    /// Per block: (input channels, output channels).
    fn blocks(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        let mut cin = self.input.2;
        self.channels.iter().map(move |&o| {
            let r = (cin, o);
            cin = o;
            r
        })
    }

    fn geoms(&self, n: usize) -> Result<Vec<Geom>> {
        let (mut h, mut w, _) = self.input;
        let mut out = Vec::new();
        for (c, o) in self.blocks() {
            let g = Geom::new(
                &[n, h, w, c],
                &[self.kernel, self.kernel, c, o],
                self.stride,
                self.padding,
            )?;
            (h, w) = (g.ho, g.wo);
            out.push(g);
        }
        Ok(out)
    }

    /// Values of the flattened last feature map.
    pub fn flat(&self) -> Result<usize> {
        let g = *self.geoms(1)?.last().expect("at least one block");
        Ok(g.pixels() * g.o)
    }

    /// Lengths of the packed parameters, in order: per block the weight `[k, k, C, O]`,
    /// γ `[O]`, β `[O]`; then the projection weight `[flat, d]` and bias `[d]`.
    pub fn param_lens(&self) -> Result<Vec<usize>> {
        let mut v = Vec::new();
        for (c, o) in self.blocks() {
            v.extend([self.kernel * self.kernel * c * o, o, o]);
        }
        v.extend([self.flat()? * self.d, self.d]);
        Ok(v)
    }
}

/// What the forward pass keeps for the backward pass, per block.
struct Saved {
    pre: Vec<Vec<f32>>,
    out: Vec<Vec<f32>>,
    stats: Vec<MeanRstd>,
}

struct Encoder {
    shape: EncoderShape,
    modes: Vec<BatchNormMode>,
    saved: Arc<Mutex<Option<Saved>>>,
}

fn split<'a>(p: &'a [f32], lens: &[usize]) -> Vec<&'a [f32]> {
    let mut out = Vec::with_capacity(lens.len());
    let mut at = 0;
    for &l in lens {
        out.push(&p[at..at + l]);
        at += l;
    }
    out
}

/// The encoder's forward pass on raw slices: embeddings `[n, d]` and what the backward
/// pass needs.
fn forward_raw(
    x: &[f32],
    packed: &[f32],
    sh: &EncoderShape,
    modes: &[BatchNormMode],
    n: usize,
) -> Result<(Vec<f32>, Saved)> {
    let lens = sh.param_lens()?;
    if packed.len() != lens.iter().sum::<usize>() {
        candle_core::bail!(
            "encoder: {} packed parameters, the shape needs {}",
            packed.len(),
            lens.iter().sum::<usize>()
        );
    }
    let p = split(packed, &lens);
    let geoms = sh.geoms(n)?;
    let mut saved = Saved {
        pre: Vec::new(),
        out: Vec::new(),
        stats: Vec::new(),
    };
    for (i, g) in geoms.iter().enumerate() {
        let input = if i == 0 { x } else { &saved.out[i - 1] };
        let pre = forward(g, input, p[3 * i]);
        let (y, st) = bn_forward(
            &pre,
            g.o,
            g.pixels(),
            p[3 * i + 1],
            p[3 * i + 2],
            &modes[i],
            sh.eps,
        )?;
        saved.pre.push(pre);
        saved.out.push(y);
        saved.stats.push(st);
    }
    let (flat, d) = (sh.flat()?, sh.d);
    let nb = geoms.len();
    let mut e: Vec<f32> = p[3 * nb + 1].iter().copied().cycle().take(n * d).collect();
    matmul(
        (n, d, flat),
        &mut e,
        true,
        saved.out.last().expect("a block"),
        (flat, 1),
        p[3 * nb],
        (d, 1),
    );
    Ok((e, saved))
}

/// Embeddings `[n, d]` of `n` channels-last observations in evaluation mode (running
/// statistics `(mean, var)` per block), without autograd: the decision path.
pub fn embed_eval(
    x: &[f32],
    packed: &[f32],
    sh: &EncoderShape,
    running: &[(Vec<f32>, Vec<f32>)],
) -> Result<Vec<f32>> {
    let (h, w, c) = sh.input;
    let n = x.len() / (h * w * c).max(1);
    let modes: Vec<BatchNormMode> = running
        .iter()
        .map(|(m, v)| BatchNormMode::Eval {
            mean: m.clone(),
            var: v.clone(),
        })
        .collect();
    Ok(forward_raw(x, packed, sh, &modes, n)?.0)
}

impl CustomOp2 for Encoder {
    fn name(&self) -> &'static str {
        "uwdt-cnn-encoder"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let sh = &self.shape;
        let n = match l1.dims() {
            [n, h, w, c] if (*h, *w, *c) == sh.input => *n,
            d => candle_core::bail!(
                "encoder: observations must be [n, {}, {}, {}] (channels last), got {d:?}",
                sh.input.0,
                sh.input.1,
                sh.input.2
            ),
        };
        let (x, packed) = (
            contiguous(s1, l1, "encoder input")?,
            contiguous(s2, l2, "encoder parameters")?,
        );
        let (e, saved) = forward_raw(x, packed, sh, &self.modes, n)?;
        let d = sh.d;
        *self.saved.lock().expect("encoder state") = Some(saved);
        Ok((CpuStorage::F32(e), Shape::from((n, d))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        packed: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        if x.track_op() {
            candle_core::bail!("encoder: the observations must be data (no gradient through them)");
        }
        let saved = self
            .saved
            .lock()
            .expect("encoder state")
            .take()
            .ok_or_else(|| {
                candle_core::Error::Msg("encoder backward before forward (or twice)".into())
            })?;
        let sh = &self.shape;
        let n = x.dims()[0];
        let geoms = sh.geoms(n)?;
        let lens = sh.param_lens()?;
        let nb = geoms.len();
        let (flat, d) = (sh.flat()?, sh.d);
        let pv: Vec<f32> = packed.to_vec1()?;
        let p = split(&pv, &lens);
        let mut grads: Vec<Vec<f32>> = lens.iter().map(|l| vec![0f32; *l]).collect();
        let gy = with_slice(grad, |g| {
            let last = saved.out.last().expect("a block");
            // projection: gW = yᵀ g, gb = Σ g, gy = g Wᵀ
            matmul(
                (flat, d, n),
                &mut grads[3 * nb],
                false,
                last,
                (1, flat),
                g,
                (d, 1),
            );
            for row in g.chunks_exact(d) {
                for (a, v) in grads[3 * nb + 1].iter_mut().zip(row) {
                    *a += v;
                }
            }
            let mut gy = vec![0f32; n * flat];
            matmul((n, flat, d), &mut gy, false, g, (d, 1), p[3 * nb], (1, d));
            gy
        })?;
        let mut gy = gy;
        with_slice(x, |xs| {
            for i in (0..nb).rev() {
                let g = &geoms[i];
                let keep = match &self.modes[i] {
                    BatchNormMode::Train { keep } => Some(keep.as_slice()),
                    BatchNormMode::Eval { .. } => None,
                };
                let (pre, out) = (&saved.pre[i], &saved.out[i]);
                let (sg, sgxh) =
                    bn_grad_sums(pre, out, &gy, g.o, g.pixels(), &saved.stats[i], keep);
                let coef = bn_input_coefficients(
                    p[3 * i + 1],
                    &saved.stats[i],
                    &sg,
                    &sgxh,
                    g.n * g.pixels(),
                    keep.is_some(),
                );
                let (gyr, px) = (&gy, g.pixels());
                let make = |r0: usize, o: &mut [f32]| {
                    bn_input_grad_rows(&coef, pre, out, gyr, keep, px, r0, o)
                };
                let input = if i == 0 { xs } else { &saved.out[i - 1] };
                let (gw, gx) = backward_fused(g, input, p[3 * i], i > 0, &make);
                grads[3 * i] = gw;
                grads[3 * i + 1] = sgxh.iter().map(|v| *v as f32).collect();
                grads[3 * i + 2] = sg.iter().map(|v| *v as f32).collect();
                if let Some(gx) = gx {
                    gy = gx;
                }
            }
        })?;
        let flat_grads: Vec<f32> = grads.into_iter().flatten().collect();
        Ok((
            None,
            Some(Tensor::from_vec(
                flat_grads,
                packed.dims(),
                packed.device(),
            )?),
        ))
    }
}

/// Runs the encoder on observations `[n, H, W, C]` with the packed parameters
/// ([`EncoderShape::param_lens`]) and one batch-norm mode per block: embeddings `[n, d]`
/// and, in training mode, each block's batch statistics.
pub fn encode(
    x: &Tensor,
    packed: &Tensor,
    shape: &EncoderShape,
    modes: Vec<BatchNormMode>,
) -> Result<(Tensor, Vec<BatchStats>)> {
    if modes.len() != shape.channels.len() {
        candle_core::bail!(
            "encoder: {} batch-norm modes for {} blocks",
            modes.len(),
            shape.channels.len()
        );
    }
    let train: Vec<bool> = modes
        .iter()
        .map(|m| matches!(m, BatchNormMode::Train { .. }))
        .collect();
    let saved = Arc::new(Mutex::new(None));
    let op = Encoder {
        shape: shape.clone(),
        modes,
        saved: saved.clone(),
    };
    let e = x.contiguous()?.apply_op2(&packed.contiguous()?, op)?;
    let n = x.dims()[0];
    let mut stats = Vec::new();
    if train.iter().any(|t| *t) {
        let guard = saved.lock().expect("encoder state");
        let s = guard.as_ref().expect("set by forward");
        for (g, (st, t)) in shape.geoms(n)?.iter().zip(s.stats.iter().zip(&train)) {
            if *t {
                stats.push(batch_stats(st, shape.eps, n * g.pixels()));
            }
        }
    }
    Ok((e, stats))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{bn_relu_dropout, conv2d};
    use candle_core::{Device, Var};
    use rand::{Rng, SeedableRng};

    fn random(shape: &[usize], seed: u64, scale: f32) -> Tensor {
        let mut rng = rand_chacha::ChaCha20Rng::seed_from_u64(seed);
        let n: usize = shape.iter().product();
        Tensor::from_vec(
            (0..n)
                .map(|_| rng.gen_range(-scale..scale))
                .collect::<Vec<_>>(),
            shape,
            &Device::Cpu,
        )
        .unwrap()
    }

    #[test]
    fn the_fused_encoder_equals_its_composition() {
        let sh = EncoderShape {
            input: (11, 9, 3),
            channels: vec![6, 8],
            kernel: 3,
            stride: 2,
            padding: 1,
            d: 5,
            eps: 1e-5,
        };
        let n = 9;
        let x = random(&[n, 11, 9, 3], 1, 1.0);
        let lens = sh.param_lens().unwrap();
        let params: Vec<Var> = lens
            .iter()
            .enumerate()
            .map(|(i, l)| {
                Var::from_tensor(
                    &(random(&[*l], 10 + i as u64, 0.5)
                        + if i % 3 == 1 && i < 6 { 1.0 } else { 0.0 })
                    .unwrap(),
                )
                .unwrap()
            })
            .collect();
        let r = random(&[n, 5], 2, 1.0);
        let keeps: Vec<Vec<f32>> = [6usize, 8]
            .iter()
            .map(|o| {
                (0..n * o)
                    .map(|i| if i % 7 == 3 { 0.0 } else { 1.1 })
                    .collect()
            })
            .collect();
        for eval in [false, true] {
            let modes = || -> Vec<BatchNormMode> {
                [6usize, 8]
                    .iter()
                    .zip(&keeps)
                    .map(|(o, k)| {
                        if eval {
                            BatchNormMode::Eval {
                                mean: vec![0.05; *o],
                                var: vec![0.8; *o],
                            }
                        } else {
                            BatchNormMode::Train { keep: k.clone() }
                        }
                    })
                    .collect()
            };
            let packed =
                Tensor::cat(&params.iter().map(|v| v.as_tensor()).collect::<Vec<_>>(), 0).unwrap();
            let (e1, s1) = encode(&x, &packed, &sh, modes()).unwrap();
            let g1 = (&e1 * &r).unwrap().sum_all().unwrap().backward().unwrap();
            // the same network from the separate ops
            let mut h = x.clone();
            let mut s2 = Vec::new();
            for (i, (o, mode)) in [6usize, 8].iter().zip(modes()).enumerate() {
                let c = h.dims()[3];
                let w = params[3 * i].as_tensor().reshape((3, 3, c, *o)).unwrap();
                let y = conv2d(&h, &w, 2, 1).unwrap();
                let (nn, ho, wo, _) = y.dims4().unwrap();
                let (z, st) = bn_relu_dropout(
                    &y.reshape((nn * ho * wo, *o)).unwrap(),
                    params[3 * i + 1].as_tensor(),
                    params[3 * i + 2].as_tensor(),
                    mode,
                    1e-5,
                    ho * wo,
                )
                .unwrap();
                s2.extend(st);
                h = z.reshape((nn, ho, wo, *o)).unwrap();
            }
            let flat = sh.flat().unwrap();
            let e2 = h
                .flatten_from(1)
                .unwrap()
                .matmul(&params[6].as_tensor().reshape((flat, 5)).unwrap())
                .unwrap()
                .broadcast_add(params[7].as_tensor())
                .unwrap();
            let g2 = (&e2 * &r).unwrap().sum_all().unwrap().backward().unwrap();
            assert_eq!(s1, s2);
            let v = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let close = |a: Vec<f32>, b: Vec<f32>, what: &str| {
                assert_eq!(a.len(), b.len());
                for (p, q) in a.iter().zip(&b) {
                    assert!(
                        (p - q).abs() < 1e-4 * (1.0 + q.abs()),
                        "eval {eval} {what}: {p} vs {q}"
                    );
                }
            };
            close(v(&e1), v(&e2), "embedding");
            for (i, var) in params.iter().enumerate() {
                close(
                    v(g1.get(var.as_tensor()).unwrap()),
                    v(g2.get(var.as_tensor()).unwrap()),
                    &format!("parameter {i}"),
                );
            }
        }
    }

    #[test]
    fn the_fused_encoder_gives_the_same_bytes_whatever_the_thread_count() {
        // 300 images: several backward tasks per block, so partial sums really are reduced
        let sh = EncoderShape {
            input: (11, 9, 3),
            channels: vec![6, 8],
            kernel: 3,
            stride: 2,
            padding: 1,
            d: 5,
            eps: 1e-5,
        };
        let n = 300;
        let x = random(&[n, 11, 9, 3], 3, 1.0);
        let total: usize = sh.param_lens().unwrap().iter().sum();
        let packed = Var::from_tensor(&random(&[total], 4, 0.5)).unwrap();
        let r = random(&[n, 5], 5, 1.0);
        let keeps: Vec<Vec<f32>> = [6usize, 8]
            .iter()
            .map(|o| {
                (0..n * o)
                    .map(|i| if i % 7 == 3 { 0.0 } else { 1.1 })
                    .collect()
            })
            .collect();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let modes = keeps
                    .iter()
                    .map(|k| BatchNormMode::Train { keep: k.clone() })
                    .collect();
                let (e, st) = encode(&x, packed.as_tensor(), &sh, modes).unwrap();
                let g = (&e * &r).unwrap().sum_all().unwrap().backward().unwrap();
                let v = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
                (v(&e), st, v(g.get(packed.as_tensor()).unwrap()))
            })
        };
        assert!(run(1) == run(3));
    }
}
