//! 2-D convolution as a candle custom op, channels-last (NHWC), f32 on the CPU, square
//! kernel, one group, no bias (batch normalisation follows every convolution).
//!
//! Channels-last makes every layer one large matrix product: the im2col row of an output
//! pixel is the concatenation of `k·k` contiguous channel vectors, and the product
//! `cols (N·Ho·Wo × k·k·C) · W (k·k·C × O)` *is* the NHWC output, so batch normalisation
//! sees a plain `[rows, channels]` matrix. Work is split into fixed blocks of rows (not
//! per thread), and partial sums are reduced in block order, so results are the same
//! bytes whatever the thread count.

use candle_core::{CpuStorage, CustomOp2, Layout, Result, Shape, Storage, Tensor};
use rayon::prelude::*;

/// Output rows per im2col block (a block's columns stay in cache while multiplied).
const BLOCK_ROWS: usize = 256;
/// Output rows per partial sum of the weight gradient.
const WGRAD_ROWS: usize = 4096;
/// Images per block of the input gradient.
const XGRAD_IMAGES: usize = 8;

/// Geometry of a convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Geom {
    pub n: usize,
    pub h: usize,
    pub w: usize,
    pub c: usize,
    pub o: usize,
    pub k: usize,
    pub stride: usize,
    pub pad: usize,
    pub ho: usize,
    pub wo: usize,
}

impl Geom {
    /// From the input dims `[N, H, W, C]` and weight dims `[k, k, C, O]`.
    pub fn new(x: &[usize], wt: &[usize], stride: usize, pad: usize) -> Result<Self> {
        let ([n, h, w, c], [k, k2, c2, o]) = (dims4(x, "input")?, dims4(wt, "weight")?);
        if c != c2 || k != k2 {
            candle_core::bail!(
                "conv2d: input {x:?} (NHWC) and weight {wt:?} do not match (need weight [k, k, {c}, out])"
            );
        }
        if stride == 0 || h + 2 * pad < k || w + 2 * pad < k {
            candle_core::bail!(
                "conv2d: kernel {k} with padding {pad} does not fit input {h}x{w} (stride {stride})"
            );
        }
        Ok(Self {
            n,
            h,
            w,
            c,
            o,
            k,
            stride,
            pad,
            ho: (h + 2 * pad - k) / stride + 1,
            wo: (w + 2 * pad - k) / stride + 1,
        })
    }

    /// Length of one im2col row.
    pub fn kkc(&self) -> usize {
        self.k * self.k * self.c
    }

    /// Output pixels per image.
    pub fn pixels(&self) -> usize {
        self.ho * self.wo
    }

    fn rows(&self) -> usize {
        self.n * self.pixels()
    }

    fn image(&self) -> usize {
        self.h * self.w * self.c
    }

    /// Where the taps of output row `r` read (divisions done once per row).
    #[inline]
    fn taps(&self, r: usize) -> Taps {
        let (n, p) = (r / self.pixels(), r % self.pixels());
        let (oh, ow) = (p / self.wo, p % self.wo);
        Taps {
            ih0: (oh * self.stride) as isize - self.pad as isize,
            iw0: (ow * self.stride) as isize - self.pad as isize,
            image: n * self.h * self.w * self.c,
            h: self.h as isize,
            w: self.w as isize,
            c: self.c,
        }
    }
}

/// The receptive field of one output pixel.
struct Taps {
    ih0: isize,
    iw0: isize,
    image: usize,
    h: isize,
    w: isize,
    c: usize,
}

impl Taps {
    /// Input offset of tap (ki, kj), if inside the image.
    #[inline]
    fn at(&self, ki: usize, kj: usize) -> Option<usize> {
        let (ih, iw) = (self.ih0 + ki as isize, self.iw0 + kj as isize);
        (ih >= 0 && ih < self.h && iw >= 0 && iw < self.w)
            .then(|| self.image + ((ih * self.w + iw) as usize) * self.c)
    }
}

fn dims4(d: &[usize], what: &str) -> Result<[usize; 4]> {
    match d {
        [a, b, c, e] => Ok([*a, *b, *c, *e]),
        _ => candle_core::bail!("conv2d: {what} must be 4-D, got {d:?}"),
    }
}

pub(crate) fn contiguous<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    let data = s.as_slice::<f32>()?;
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => candle_core::bail!("{what} must be contiguous"),
    }
}

/// Runs `f` on the f32 data of a contiguous CPU tensor, without copying.
pub(crate) fn with_slice<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
    let t = t.contiguous()?;
    let (storage, layout) = t.storage_and_layout();
    match &*storage {
        Storage::Cpu(s) => Ok(f(contiguous(s, layout, "tensor")?)),
        _ => candle_core::bail!("uwdt-nn ops run on the CPU only"),
    }
}

/// im2col of output rows `r0..r0+rows.len()/kkc` into `rows` (zero padding).
fn im2col(g: &Geom, x: &[f32], r0: usize, cols: &mut [f32]) {
    match g.c {
        // fixed-width copies for the encoder's channel counts (no memcpy call per tap)
        4 => im2col_c::<4>(g, x, r0, cols),
        32 => im2col_c::<32>(g, x, r0, cols),
        64 => im2col_c::<64>(g, x, r0, cols),
        _ => im2col_c::<0>(g, x, r0, cols),
    }
}

/// im2col with `C` channels known at compile time (`C` = 0: read from `g`).
fn im2col_c<const C: usize>(g: &Geom, x: &[f32], r0: usize, cols: &mut [f32]) {
    let c = if C == 0 { g.c } else { C };
    let kkc = g.kkc();
    for (i, row) in cols.chunks_exact_mut(kkc).enumerate() {
        let t = g.taps(r0 + i);
        for ki in 0..g.k {
            for kj in 0..g.k {
                let dst = &mut row[(ki * g.k + kj) * c..][..c];
                match t.at(ki, kj) {
                    Some(at) => dst.copy_from_slice(&x[at..at + c]),
                    None => dst.fill(0.0),
                }
            }
        }
    }
}

/// `dst (m×n) = [dst +] lhs (m×k) · rhs (k×n)` with explicit (row, column) strides.
#[allow(clippy::too_many_arguments)]
pub(crate) fn matmul(
    (m, n, k): (usize, usize, usize),
    dst: &mut [f32],
    accumulate: bool,
    lhs: &[f32],
    (lhs_rs, lhs_cs): (usize, usize),
    rhs: &[f32],
    (rhs_rs, rhs_cs): (usize, usize),
) {
    assert!(dst.len() >= m * n);
    assert!(m == 0 || k == 0 || lhs.len() > (m - 1) * lhs_rs + (k - 1) * lhs_cs);
    assert!(n == 0 || k == 0 || rhs.len() > (k - 1) * rhs_rs + (n - 1) * rhs_cs);
    // SAFETY: the asserts above bound every element addressed by the shapes and strides;
    // gemm reads lhs/rhs and writes dst only, and the three do not alias (&mut vs &).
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
        let (x, w) = (
            contiguous(s1, l1, "conv2d input")?,
            contiguous(s2, l2, "conv2d weight")?,
        );
        let (out, o) = (forward(&g, x, w), g.o);
        Ok((CpuStorage::F32(out), Shape::from((g.n, g.ho, g.wo, o))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let g = Geom::new(x.dims(), w.dims(), self.stride, self.pad)?;
        let grad = grad.contiguous()?;
        let gw = with_slice(x, |xs| with_slice(&grad, |gy| grad_weight(&g, xs, gy)))??;
        let gw = Tensor::from_vec(gw, w.dims(), w.device())?;
        // the first layer's input is data: no gradient needed
        let gx = if x.track_op() {
            let v = with_slice(w, |ws| with_slice(&grad, |gy| grad_input(&g, ws, gy)))??;
            Some(Tensor::from_vec(v, x.dims(), x.device())?)
        } else {
            None
        };
        Ok((gx, Some(gw)))
    }
}

/// The convolution of NHWC `x` with `[k, k, C, O]` `w`: `[N·Ho·Wo, O]` (row-major).
pub(crate) fn forward(g: &Geom, x: &[f32], w: &[f32]) -> Vec<f32> {
    let (kkc, o) = (g.kkc(), g.o);
    let mut out = vec![0f32; g.rows() * o];
    out.par_chunks_mut(BLOCK_ROWS * o)
        .enumerate()
        .for_each_init(
            || vec![0f32; BLOCK_ROWS * kkc],
            |cols, (b, out_b)| {
                let rows = out_b.len() / o;
                let cols = &mut cols[..rows * kkc];
                im2col(g, x, b * BLOCK_ROWS, cols);
                matmul((rows, o, kkc), out_b, false, cols, (kkc, 1), w, (o, 1));
            },
        );
    out
}

/// dL/dW (k·k·C × O) = Σ_blocks colsᵀ · gy, partials reduced in block order.
pub(crate) fn grad_weight(g: &Geom, x: &[f32], gy: &[f32]) -> Vec<f32> {
    let (kkc, o) = (g.kkc(), g.o);
    let partials: Vec<Vec<f32>> = gy
        .par_chunks(WGRAD_ROWS * o)
        .enumerate()
        .map(|(b, gy_b)| {
            let mut acc = vec![0f32; kkc * o];
            let mut cols = vec![0f32; BLOCK_ROWS * kkc];
            for (s, gy_s) in gy_b.chunks(BLOCK_ROWS * o).enumerate() {
                let r = gy_s.len() / o;
                let cols = &mut cols[..r * kkc];
                im2col(g, x, b * WGRAD_ROWS + s * BLOCK_ROWS, cols);
                // acc (kkc × o) += colsᵀ (kkc × r) · gy_s (r × o)
                matmul((kkc, o, r), &mut acc, true, cols, (1, kkc), gy_s, (o, 1));
            }
            acc
        })
        .collect();
    let mut gw = vec![0f32; kkc * o];
    for p in &partials {
        for (a, v) in gw.iter_mut().zip(p) {
            *a += v;
        }
    }
    gw
}

/// dL/dx: per block of images, gcols = gy · Wᵀ, scattered back onto the input pixels.
pub(crate) fn grad_input(g: &Geom, w: &[f32], gy: &[f32]) -> Vec<f32> {
    let (kkc, o, c, px, img) = (g.kkc(), g.o, g.c, g.pixels(), g.image());
    let mut gx = vec![0f32; g.n * img];
    gx.par_chunks_mut(XGRAD_IMAGES * img)
        .enumerate()
        .for_each(|(b, gx_b)| {
            let n0 = b * XGRAD_IMAGES;
            let rows = gx_b.len() / img * px;
            let r0 = n0 * px;
            let mut gcols = vec![0f32; rows * kkc];
            // gcols (rows × kkc) = gy (rows × o) · Wᵀ (o × kkc)
            matmul(
                (rows, kkc, o),
                &mut gcols,
                false,
                &gy[r0 * o..(r0 + rows) * o],
                (o, 1),
                w,
                (1, o),
            );
            let base = n0 * img;
            for (i, row) in gcols.chunks_exact(kkc).enumerate() {
                let taps = g.taps(r0 + i);
                for ki in 0..g.k {
                    for kj in 0..g.k {
                        if let Some(at) = taps.at(ki, kj) {
                            let src = &row[(ki * g.k + kj) * c..][..c];
                            for (d, s) in gx_b[at - base..at - base + c].iter_mut().zip(src) {
                                *d += s;
                            }
                        }
                    }
                }
            }
        });
    gx
}

/// Both gradients of a convolution in one pass over blocks of whole images, with the
/// output gradient produced block by block by `make_gy(first_row, rows_out)` — so a
/// preceding element-wise backward (batch norm) never materialises it. Returns dL/dW and,
/// if `need_x`, dL/dx. Tasks cover fixed groups of images and their weight-gradient
/// partials are reduced in order: the bytes do not depend on the thread count.
pub(crate) fn backward_fused(
    g: &Geom,
    x: &[f32],
    w: &[f32],
    need_x: bool,
    make_gy: &(dyn Fn(usize, &mut [f32]) + Sync),
) -> (Vec<f32>, Option<Vec<f32>>) {
    let (kkc, o, c, px, img) = (g.kkc(), g.o, g.c, g.pixels(), g.image());
    // images per sub-block (≈ BLOCK_ROWS rows) and per task (≈ WGRAD_ROWS rows)
    let ipb = (BLOCK_ROWS / px).max(1);
    let ipt = ((WGRAD_ROWS / px).max(1)).div_ceil(ipb) * ipb;
    let tasks = g.n.div_ceil(ipt);
    let mut gx = if need_x {
        vec![0f32; g.n * img]
    } else {
        Vec::new()
    };
    let mut gx_chunks: Vec<&mut [f32]> = if need_x {
        gx.chunks_mut(ipt * img).collect()
    } else {
        (0..tasks).map(|_| <&mut [f32]>::default()).collect()
    };
    let partials: Vec<Vec<f32>> = gx_chunks
        .par_iter_mut()
        .enumerate()
        .map(|(t, gx_t)| {
            let mut acc = vec![0f32; kkc * o];
            let mut cols = vec![0f32; ipb * px * kkc];
            let mut gy = vec![0f32; ipb * px * o];
            let (n0, n1) = (t * ipt, ((t + 1) * ipt).min(g.n));
            let mut n = n0;
            while n < n1 {
                let m = ipb.min(n1 - n);
                let (r0, rows) = (n * px, m * px);
                let gy = &mut gy[..rows * o];
                make_gy(r0, gy);
                let cols = &mut cols[..rows * kkc];
                im2col(g, x, r0, cols);
                // acc (kkc × o) += colsᵀ (kkc × rows) · gy (rows × o)
                matmul((kkc, o, rows), &mut acc, true, cols, (1, kkc), gy, (o, 1));
                if need_x {
                    // gcols (rows × kkc) = gy (rows × o) · Wᵀ (o × kkc), scattered onto x
                    matmul((rows, kkc, o), cols, false, gy, (o, 1), w, (1, o));
                    let base = n0 * img;
                    for (i, row) in cols.chunks_exact(kkc).enumerate() {
                        let taps = g.taps(r0 + i);
                        for ki in 0..g.k {
                            for kj in 0..g.k {
                                if let Some(at) = taps.at(ki, kj) {
                                    let src = &row[(ki * g.k + kj) * c..][..c];
                                    for (d, s) in gx_t[at - base..at - base + c].iter_mut().zip(src)
                                    {
                                        *d += s;
                                    }
                                }
                            }
                        }
                    }
                }
                n += m;
            }
            acc
        })
        .collect();
    let mut gw = vec![0f32; kkc * o];
    for p in &partials {
        for (a, v) in gw.iter_mut().zip(p) {
            *a += v;
        }
    }
    (gw, need_x.then_some(gx))
}

/// `conv2d(x, w)`: x `[N, H, W, C]`, w `[k, k, C, O]` → `[N, Ho, Wo, O]`, with a backward
/// pass for the weight and (when `x` needs one) the input.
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

    /// Direct (seven nested loops) NHWC convolution in f64.
    fn direct(x: &Tensor, w: &Tensor, s: usize, p: usize) -> Vec<f64> {
        let g = Geom::new(x.dims(), w.dims(), s, p).unwrap();
        let xv: Vec<f32> = x.flatten_all().unwrap().to_vec1().unwrap();
        let wv: Vec<f32> = w.flatten_all().unwrap().to_vec1().unwrap();
        let mut out = vec![0f64; g.n * g.ho * g.wo * g.o];
        for n in 0..g.n {
            for oh in 0..g.ho {
                for ow in 0..g.wo {
                    for o in 0..g.o {
                        let mut acc = 0f64;
                        for ki in 0..g.k {
                            for kj in 0..g.k {
                                let ih = (oh * s + ki) as isize - p as isize;
                                let iw = (ow * s + kj) as isize - p as isize;
                                if ih < 0 || iw < 0 || ih as usize >= g.h || iw as usize >= g.w {
                                    continue;
                                }
                                for c in 0..g.c {
                                    let xi =
                                        ((n * g.h + ih as usize) * g.w + iw as usize) * g.c + c;
                                    let wi = ((ki * g.k + kj) * g.c + c) * g.o + o;
                                    acc += xv[xi] as f64 * wv[wi] as f64;
                                }
                            }
                        }
                        out[((n * g.ho + oh) * g.wo + ow) * g.o + o] = acc;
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
            ([3, 50, 41, 4], [3, 3, 4, 32]),
            ([2, 25, 21, 32], [3, 3, 32, 64]),
            ([2, 13, 11, 64], [3, 3, 64, 128]),
            ([2, 7, 6, 3], [3, 3, 3, 5]),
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
        let y = conv2d(
            &random(&[1, 50, 41, 4], 0),
            &random(&[3, 3, 4, 32], 0),
            2,
            1,
        )
        .unwrap();
        assert_eq!(y.dims(), &[1, 25, 21, 32]);
    }

    #[test]
    fn gradients_match_finite_differences() {
        // loss = sum(conv(x, w) * r) for a fixed random r: dL/dx, dL/dw by the op's backward
        // vs central differences in f64 of the direct convolution. 9 images cross an
        // input-gradient block boundary.
        let (xs, ws) = ([9usize, 9, 8, 3], [3usize, 3, 3, 4]);
        let (x0, w0, r) = (random(&xs, 7), random(&ws, 8), random(&[9, 5, 4, 4], 9));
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
            for idx in (0..base.len()).step_by(5) {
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
    fn data_input_gets_no_gradient_and_the_50_by_41_grid_trains() {
        // candle's own conv2d backward fails on this shape (docs/performance.md); ours must not
        let x = random(&[2, 50, 41, 4], 3);
        let w = Var::from_tensor(&random(&[3, 3, 4, 32], 4)).unwrap();
        let y = conv2d(&x, w.as_tensor(), 2, 1).unwrap();
        let g = y.sqr().unwrap().sum_all().unwrap().backward().unwrap();
        assert!(g.get(&x).is_none());
        assert_eq!(g.get(w.as_tensor()).unwrap().dims(), &[3, 3, 4, 32]);
        let xv = Var::from_tensor(&x).unwrap();
        let y = conv2d(xv.as_tensor(), w.as_tensor(), 2, 1).unwrap();
        let g = y.sqr().unwrap().sum_all().unwrap().backward().unwrap();
        assert_eq!(g.get(xv.as_tensor()).unwrap().dims(), &[2, 50, 41, 4]);
    }

    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let x = Var::from_tensor(&random(&[40, 25, 21, 32], 5)).unwrap();
        let w = Var::from_tensor(&random(&[3, 3, 32, 64], 6)).unwrap();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let y = conv2d(x.as_tensor(), w.as_tensor(), 2, 1).unwrap();
                let g = y.sqr().unwrap().sum_all().unwrap().backward().unwrap();
                let v = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
                (
                    v(&y),
                    v(g.get(x.as_tensor()).unwrap()),
                    v(g.get(w.as_tensor()).unwrap()),
                )
            })
        };
        assert!(run(1) == run(3));
    }
}
