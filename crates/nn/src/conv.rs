//! 2-D convolution (NCHW, f32, square kernel, no dilation, one group) as a candle custom op:
//! forward by im2col + gemm, backward by gemm + col2im (input) and gemm (weight). Bias is
//! left to the caller (a broadcast add, differentiated by candle).

use candle_core::{CpuStorage, CustomOp2, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

/// Geometry of a convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Geom {
    b: usize,
    c: usize,
    h: usize,
    w: usize,
    o: usize,
    k: usize,
    stride: usize,
    pad: usize,
    ho: usize,
    wo: usize,
}

impl Geom {
    fn new(x: &[usize], wt: &[usize], stride: usize, pad: usize) -> Result<Self> {
        let ([b, c, h, w], [o, c2, k, k2]) = (dims4(x, "input")?, dims4(wt, "weight")?);
        if c != c2 || k != k2 {
            candle_core::bail!(
                "conv2d: input {x:?} and weight {wt:?} do not match (need weight [out, {c}, k, k])"
            );
        }
        if stride == 0 || h + 2 * pad < k || w + 2 * pad < k {
            candle_core::bail!("conv2d: kernel {k} with padding {pad} does not fit input {h}x{w} (stride {stride})");
        }
        Ok(Self {
            b,
            c,
            h,
            w,
            o,
            k,
            stride,
            pad,
            ho: (h + 2 * pad - k) / stride + 1,
            wo: (w + 2 * pad - k) / stride + 1,
        })
    }

    fn ck(&self) -> usize {
        self.c * self.k * self.k
    }

    fn hw_out(&self) -> usize {
        self.ho * self.wo
    }
}

fn dims4(d: &[usize], what: &str) -> Result<[usize; 4]> {
    match d {
        [a, b, c, e] => Ok([*a, *b, *c, *e]),
        _ => candle_core::bail!("conv2d: {what} must be 4-D (NCHW), got {d:?}"),
    }
}

fn contiguous<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    let data = s.as_slice::<f32>()?;
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => candle_core::bail!("conv2d: {what} must be contiguous"),
    }
}

/// Output columns `ow` whose input column `ow·s + kj - p` lies inside `[0, w)`.
#[inline]
fn valid_cols(g: &Geom, kj: usize) -> std::ops::Range<usize> {
    let (s, p) = (g.stride, g.pad);
    // ow·s + kj >= p  and  ow·s + kj - p <= w - 1
    let lo = if kj >= p { 0 } else { (p - kj).div_ceil(s) };
    let hi = if g.w + p > kj {
        ((g.w + p - kj - 1) / s + 1).min(g.wo)
    } else {
        0
    };
    lo..hi.max(lo)
}

/// im2col of one image `x` (C, H, W) into `cols` (C·k·k, Ho·Wo), zero padding.
fn im2col(g: &Geom, x: &[f32], cols: &mut [f32]) {
    let hw = g.hw_out();
    for c in 0..g.c {
        for ki in 0..g.k {
            for kj in 0..g.k {
                let row = &mut cols[((c * g.k + ki) * g.k + kj) * hw..][..hw];
                let valid = valid_cols(g, kj);
                for oh in 0..g.ho {
                    let ih = (oh * g.stride + ki) as isize - g.pad as isize;
                    let out = &mut row[oh * g.wo..(oh + 1) * g.wo];
                    if ih < 0 || ih >= g.h as isize || valid.is_empty() {
                        out.fill(0.0);
                        continue;
                    }
                    let src = &x[(c * g.h + ih as usize) * g.w..][..g.w];
                    out[..valid.start].fill(0.0);
                    out[valid.end..].fill(0.0);
                    let first = valid.start * g.stride + kj - g.pad;
                    for (o, ow) in out[valid.clone()].iter_mut().zip(0..) {
                        *o = src[first + ow * g.stride];
                    }
                }
            }
        }
    }
}

/// col2im: accumulates `cols` (C·k·k, Ho·Wo) into one image `x` (C, H, W).
fn col2im(g: &Geom, cols: &[f32], x: &mut [f32]) {
    let hw = g.hw_out();
    for c in 0..g.c {
        for ki in 0..g.k {
            for kj in 0..g.k {
                let row = &cols[((c * g.k + ki) * g.k + kj) * hw..][..hw];
                let valid = valid_cols(g, kj);
                if valid.is_empty() {
                    continue;
                }
                let first = valid.start * g.stride + kj - g.pad;
                for oh in 0..g.ho {
                    let ih = (oh * g.stride + ki) as isize - g.pad as isize;
                    if ih < 0 || ih >= g.h as isize {
                        continue;
                    }
                    let dst = &mut x[(c * g.h + ih as usize) * g.w..][..g.w];
                    for (v, ow) in row[oh * g.wo..(oh + 1) * g.wo][valid.clone()]
                        .iter()
                        .zip(0..)
                    {
                        dst[first + ow * g.stride] += v;
                    }
                }
            }
        }
    }
}

/// `dst (m×n) = [dst +] lhs (m×k) · rhs (k×n)` with explicit (row, column) strides.
#[allow(clippy::too_many_arguments)]
fn matmul(
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [f32],
    accumulate: bool,
    lhs: &[f32],
    lhs_rs: usize,
    lhs_cs: usize,
    rhs: &[f32],
    rhs_rs: usize,
    rhs_cs: usize,
) {
    assert!(dst.len() >= m * n);
    // SAFETY: the slices cover every element addressed by the (m, n, k) shape and strides
    // (asserted by the callers' construction); gemm reads lhs/rhs and writes dst only.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            lhs.as_ptr(),
            lhs_cs as isize,
            lhs_rs as isize,
            rhs.as_ptr(),
            rhs_cs as isize,
            rhs_rs as isize,
            if accumulate { 1.0 } else { 0.0 },
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        )
    }
}

/// Forward op on (input, weight).
struct Conv2d {
    stride: usize,
    pad: usize,
}

impl CustomOp2 for Conv2d {
    fn name(&self) -> &'static str {
        "uwdt-conv2d"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let g = Geom::new(l1.dims(), l2.dims(), self.stride, self.pad)?;
        let (x, w) = (contiguous(s1, l1, "input")?, contiguous(s2, l2, "weight")?);
        let (ck, hw, img) = (g.ck(), g.hw_out(), g.c * g.h * g.w);
        let mut out = vec![0f32; g.b * g.o * hw];
        out.par_chunks_mut(g.o * hw).enumerate().for_each_init(
            || vec![0f32; ck * hw],
            |cols, (b, out_b)| {
                im2col(&g, &x[b * img..(b + 1) * img], cols);
                matmul(g.o, hw, ck, out_b, false, w, ck, 1, cols, hw, 1);
            },
        );
        Ok((CpuStorage::F32(out), Shape::from((g.b, g.o, g.ho, g.wo))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let [_, _, h, wd] = dims4(x.dims(), "input")?;
        let gx = grad.apply_op2_no_bwd(
            w,
            &GradInput {
                stride: self.stride,
                pad: self.pad,
                h,
                w: wd,
            },
        )?;
        let [_, _, k, _] = dims4(w.dims(), "weight")?;
        let gw = x.apply_op2_no_bwd(
            &grad,
            &GradWeight {
                stride: self.stride,
                pad: self.pad,
                k,
            },
        )?;
        Ok((Some(gx), Some(gw)))
    }
}

/// Gradient of the input, from (grad_output, weight).
struct GradInput {
    stride: usize,
    pad: usize,
    h: usize,
    w: usize,
}

impl CustomOp2 for GradInput {
    fn name(&self) -> &'static str {
        "uwdt-conv2d-grad-input"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let [b, o, _, _] = dims4(l1.dims(), "grad")?;
        let [_, c, _, _] = dims4(l2.dims(), "weight")?;
        let g = Geom::new(&[b, c, self.h, self.w], l2.dims(), self.stride, self.pad)?;
        if g.o != o || l1.dims()[2] != g.ho || l1.dims()[3] != g.wo {
            candle_core::bail!(
                "conv2d backward: grad {:?} does not match the convolution",
                l1.dims()
            );
        }
        let (gy, w) = (contiguous(s1, l1, "grad")?, contiguous(s2, l2, "weight")?);
        let (ck, hw, img) = (g.ck(), g.hw_out(), g.c * g.h * g.w);
        let mut gx = vec![0f32; b * img];
        gx.par_chunks_mut(img).enumerate().for_each_init(
            || vec![0f32; ck * hw],
            |cols, (bi, gx_b)| {
                // cols (ck × hw) = Wᵀ (ck × o) · gy_b (o × hw)
                matmul(
                    ck,
                    hw,
                    g.o,
                    cols,
                    false,
                    w,
                    1,
                    ck,
                    &gy[bi * g.o * hw..(bi + 1) * g.o * hw],
                    hw,
                    1,
                );
                col2im(&g, cols, gx_b);
            },
        );
        Ok((CpuStorage::F32(gx), Shape::from((b, c, self.h, self.w))))
    }
}

/// Gradient of the weight, from (input, grad_output).
struct GradWeight {
    stride: usize,
    pad: usize,
    k: usize,
}

impl CustomOp2 for GradWeight {
    fn name(&self) -> &'static str {
        "uwdt-conv2d-grad-weight"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let [b, c, _, _] = dims4(l1.dims(), "input")?;
        let [_, o, _, _] = dims4(l2.dims(), "grad")?;
        let g = Geom::new(l1.dims(), &[o, c, self.k, self.k], self.stride, self.pad)?;
        let (x, gy) = (contiguous(s1, l1, "input")?, contiguous(s2, l2, "grad")?);
        let (ck, hw, img) = (g.ck(), g.hw_out(), g.c * g.h * g.w);
        let threads = rayon::current_num_threads().max(1);
        let per = b.div_ceil(threads);
        // per-thread partial sums over its images, then one reduction (deterministic order)
        let partials: Vec<Vec<f32>> = (0..b.div_ceil(per))
            .into_par_iter()
            .map(|t| {
                let mut acc = vec![0f32; o * ck];
                let mut cols = vec![0f32; ck * hw];
                for bi in t * per..((t + 1) * per).min(b) {
                    im2col(&g, &x[bi * img..(bi + 1) * img], &mut cols);
                    // acc (o × ck) += gy_b (o × hw) · colsᵀ (hw × ck)
                    matmul(
                        o,
                        ck,
                        hw,
                        &mut acc,
                        true,
                        &gy[bi * o * hw..(bi + 1) * o * hw],
                        hw,
                        1,
                        &cols,
                        1,
                        hw,
                    );
                }
                acc
            })
            .collect();
        let mut gw = vec![0f32; o * ck];
        for p in &partials {
            for (a, v) in gw.iter_mut().zip(p) {
                *a += v;
            }
        }
        Ok((CpuStorage::F32(gw), Shape::from((o, c, self.k, self.k))))
    }
}

/// `conv2d(x, w)`: x (B, C, H, W), w (O, C, k, k) → (B, O, Ho, Wo), f32 on the CPU, with a
/// backward pass for both arguments.
pub fn conv2d(x: &Tensor, w: &Tensor, stride: usize, padding: usize) -> Result<Tensor> {
    x.contiguous()?.apply_op2(
        &w.contiguous()?,
        Conv2d {
            stride,
            pad: padding,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};
    use rand::{Rng, SeedableRng};

    fn random(shape: &[usize], seed: u64) -> Tensor {
        let mut rng = rand_chacha::ChaCha20Rng::seed_from_u64(seed);
        let n: usize = shape.iter().product();
        let v: Vec<f32> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    /// Direct (six nested loops) convolution in f64.
    fn direct(x: &Tensor, w: &Tensor, s: usize, p: usize) -> Vec<f64> {
        let (xd, wd) = (x.dims().to_vec(), w.dims().to_vec());
        let g = Geom::new(&xd, &wd, s, p).unwrap();
        let xv: Vec<f32> = x.flatten_all().unwrap().to_vec1().unwrap();
        let wv: Vec<f32> = w.flatten_all().unwrap().to_vec1().unwrap();
        let mut out = vec![0f64; g.b * g.o * g.ho * g.wo];
        for b in 0..g.b {
            for o in 0..g.o {
                for oh in 0..g.ho {
                    for ow in 0..g.wo {
                        let mut acc = 0f64;
                        for c in 0..g.c {
                            for ki in 0..g.k {
                                for kj in 0..g.k {
                                    let ih = (oh * s + ki) as isize - p as isize;
                                    let iw = (ow * s + kj) as isize - p as isize;
                                    if ih >= 0
                                        && iw >= 0
                                        && (ih as usize) < g.h
                                        && (iw as usize) < g.w
                                    {
                                        acc += xv[((b * g.c + c) * g.h + ih as usize) * g.w
                                            + iw as usize]
                                            as f64
                                            * wv[((o * g.c + c) * g.k + ki) * g.k + kj] as f64;
                                    }
                                }
                            }
                        }
                        out[((b * g.o + o) * g.ho + oh) * g.wo + ow] = acc;
                    }
                }
            }
        }
        out
    }

    #[test]
    fn forward_matches_a_direct_convolution_on_the_paper_shapes() {
        // the encoder's three layers on the 50 × 41 grid (stride 2, padding 1)
        for (i, (xs, ws)) in [
            ([3, 4, 50, 41], [32, 4, 3, 3]),
            ([2, 32, 25, 21], [64, 32, 3, 3]),
            ([2, 64, 13, 11], [128, 64, 3, 3]),
            ([2, 3, 7, 6], [5, 3, 3, 3]),
        ]
        .into_iter()
        .enumerate()
        {
            let (x, w) = (random(&xs, 1 + i as u64), random(&ws, 100 + i as u64));
            let y = conv2d(&x, &w, 2, 1).unwrap();
            let want = direct(&x, &w, 2, 1);
            let got: Vec<f32> = y.flatten_all().unwrap().to_vec1().unwrap();
            assert_eq!(got.len(), want.len());
            for (a, b) in got.iter().zip(&want) {
                assert!(
                    (*a as f64 - b).abs() <= 1e-4 * (1.0 + b.abs()),
                    "layer {i}: {a} vs {b}"
                );
            }
        }
        assert_eq!(
            conv2d(
                &random(&[1, 4, 50, 41], 0),
                &random(&[32, 4, 3, 3], 0),
                2,
                1
            )
            .unwrap()
            .dims(),
            &[1, 32, 25, 21]
        );
    }

    #[test]
    fn gradients_match_finite_differences() {
        // loss = sum(conv(x, w) * r) for a fixed random r: dL/dx, dL/dw by the op's backward
        // vs central differences in f64 of the direct convolution
        let (xs, ws) = ([2usize, 3, 9, 8], [4usize, 3, 3, 3]);
        let (x0, w0, r) = (random(&xs, 7), random(&ws, 8), random(&[2, 4, 5, 4], 9));
        let (x, w) = (
            Var::from_tensor(&x0).unwrap(),
            Var::from_tensor(&w0).unwrap(),
        );
        let loss = (conv2d(x.as_tensor(), w.as_tensor(), 2, 1).unwrap() * &r)
            .unwrap()
            .sum_all()
            .unwrap();
        let grads = loss.backward().unwrap();
        let rv: Vec<f64> = r
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
            .iter()
            .map(|v| *v as f64)
            .collect();
        let f = |x: &Tensor, w: &Tensor| {
            direct(x, w, 2, 1)
                .iter()
                .zip(&rv)
                .map(|(a, b)| a * b)
                .sum::<f64>()
        };
        for (var, which) in [(&x, 0), (&w, 1)] {
            let g: Vec<f32> = grads
                .get(var.as_tensor())
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap();
            let base: Vec<f32> = var.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
            let shape = var.as_tensor().dims().to_vec();
            for idx in (0..base.len()).step_by(7) {
                let eps = 1e-2f32;
                let bump = |d: f32| {
                    let mut v = base.clone();
                    v[idx] += d;
                    Tensor::from_vec(v, shape.as_slice(), &Device::Cpu).unwrap()
                };
                let (lp, lm) = if which == 0 {
                    (f(&bump(eps), &w0), f(&bump(-eps), &w0))
                } else {
                    (f(&x0, &bump(eps)), f(&x0, &bump(-eps)))
                };
                let fd = (lp - lm) / (2.0 * eps as f64);
                assert!(
                    (g[idx] as f64 - fd).abs() <= 1e-3 * (1.0 + fd.abs()),
                    "grad {which}[{idx}]: {} vs {fd}",
                    g[idx]
                );
            }
        }
    }

    #[test]
    fn backward_works_on_the_50_by_41_grid() {
        // candle's own conv2d backward fails on this shape (dl-stack.md); ours must not
        let x = Var::from_tensor(&random(&[2, 4, 50, 41], 3)).unwrap();
        let w = Var::from_tensor(&random(&[32, 4, 3, 3], 4)).unwrap();
        let y = conv2d(x.as_tensor(), w.as_tensor(), 2, 1).unwrap();
        let g = y.sqr().unwrap().sum_all().unwrap().backward().unwrap();
        assert_eq!(g.get(x.as_tensor()).unwrap().dims(), &[2, 4, 50, 41]);
        assert_eq!(g.get(w.as_tensor()).unwrap().dims(), &[32, 4, 3, 3]);
    }
}

/// Timing of one convolution layer, forward and forward + backward (ms, medians).
#[derive(Clone, Debug, PartialEq)]
pub struct LayerTiming {
    pub input: [usize; 4],
    pub out_channels: usize,
    pub ours_forward_ms: f64,
    pub ours_train_ms: f64,
    pub candle_forward_ms: f64,
    /// `None` when candle's own backward fails on this shape.
    pub candle_train_ms: Option<f64>,
}

fn median_ms(mut f: impl FnMut() -> Result<()>, runs: usize) -> Result<f64> {
    f()?; // warm-up
    let mut v = Vec::with_capacity(runs);
    for _ in 0..runs {
        let t0 = std::time::Instant::now();
        f()?;
        v.push(t0.elapsed().as_secs_f64() * 1000.0);
    }
    v.sort_by(f64::total_cmp);
    Ok(v[v.len() / 2])
}

/// Times the paper encoder's three convolutions (3×3, stride 2, padding 1; 4→32→64→128 on
/// the 50×41 grid) on `batch` images, ours against candle's built-in `conv2d`.
pub fn bench_encoder(batch: usize, runs: usize) -> Result<Vec<LayerTiming>> {
    use candle_core::{Device, Var};
    let dev = Device::Cpu;
    let layers = [
        ([batch, 4, 50, 41], 32),
        ([batch, 32, 25, 21], 64),
        ([batch, 64, 13, 11], 128),
    ];
    let mut out = Vec::new();
    for (input, o) in layers {
        let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, input.as_slice(), &dev)?)?;
        let w = Var::from_tensor(&Tensor::randn(0f32, 0.1, (o, input[1], 3, 3), &dev)?)?;
        let ours_forward_ms = median_ms(
            || conv2d(x.as_tensor(), w.as_tensor(), 2, 1).map(|_| ()),
            runs,
        )?;
        let ours_train_ms = median_ms(
            || {
                conv2d(x.as_tensor(), w.as_tensor(), 2, 1)?
                    .sum_all()?
                    .backward()
                    .map(|_| ())
            },
            runs,
        )?;
        let candle_forward_ms = median_ms(
            || x.as_tensor().conv2d(w.as_tensor(), 1, 2, 1, 1).map(|_| ()),
            runs,
        )?;
        let candle_train_ms = median_ms(
            || {
                x.as_tensor()
                    .conv2d(w.as_tensor(), 1, 2, 1, 1)?
                    .sum_all()?
                    .backward()
                    .map(|_| ())
            },
            runs,
        )
        .ok();
        out.push(LayerTiming {
            input,
            out_channels: o,
            ours_forward_ms,
            ours_train_ms,
            candle_forward_ms,
            candle_train_ms,
        });
    }
    Ok(out)
}
