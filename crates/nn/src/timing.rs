//! Benchmark harnesses for `uwdt bench` (not on any training or decision path): our
//! convolution against candle's built-in one, and the fused encoder's training pass phase
//! by phase. Each figure is the median of `runs` timed runs after one warm-up.

use crate::conv::{backward_fused, conv2d, forward, Geom};
use crate::norm::{bn_forward, bn_grad_sums, bn_input_coefficients, bn_input_grad_rows};
use crate::BatchNormMode;
use candle_core::{Result, Tensor};

/// Timing of one convolution layer, forward and forward + backward (ms, medians).
#[derive(Clone, Debug, PartialEq)]
pub struct LayerTiming {
    /// NHWC input shape.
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
/// the 50×41 grid) on `batch` images, ours (NHWC) against candle's built-in (NCHW)
/// `conv2d`; both with the input gradient, as in the inner layers.
pub fn bench_encoder(batch: usize, runs: usize) -> Result<Vec<LayerTiming>> {
    use candle_core::{Device, Var};
    let dev = Device::Cpu;
    let layers = [
        ([batch, 50, 41, 4], 32),
        ([batch, 25, 21, 32], 64),
        ([batch, 13, 11, 64], 128),
    ];
    let mut out = Vec::new();
    for (input, o) in layers {
        let c = input[3];
        let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, input.as_slice(), &dev)?)?;
        let w = Var::from_tensor(&Tensor::randn(0f32, 0.1, (3, 3, c, o), &dev)?)?;
        let xc = Var::from_tensor(&x.as_tensor().permute((0, 3, 1, 2))?.contiguous()?)?;
        let wc = Var::from_tensor(&w.as_tensor().permute((3, 2, 0, 1))?.contiguous()?)?;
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
            || {
                xc.as_tensor()
                    .conv2d(wc.as_tensor(), 1, 2, 1, 1)
                    .map(|_| ())
            },
            runs,
        )?;
        let candle_train_ms = median_ms(
            || {
                xc.as_tensor()
                    .conv2d(wc.as_tensor(), 1, 2, 1, 1)?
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

/// Milliseconds (median of `runs`) of each phase of the fused encoder's training pass on
/// `batch` images of the 50 × 41 grid: (phase, ms).
pub fn phase_timings(batch: usize, runs: usize) -> Result<Vec<(String, f64)>> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha20Rng::seed_from_u64(0);
    let mut out = Vec::new();
    let mut shape = [batch, 50, 41, 4];
    for (i, o) in [32usize, 64, 128].into_iter().enumerate() {
        let x: Vec<f32> = (0..shape.iter().product())
            .map(|_| rng.gen_range(-1.0..1.0))
            .collect();
        let w: Vec<f32> = (0..9 * shape[3] * o)
            .map(|_| rng.gen_range(-0.1..0.1))
            .collect();
        let g = Geom::new(&shape, &[3, 3, shape[3], o], 2, 1)?;
        let keep = vec![1.0f32; batch * o];
        let (gamma, beta) = (vec![1.0f32; o], vec![0.0f32; o]);
        let mode = BatchNormMode::Train { keep: keep.clone() };
        let (mut pre, mut y, mut st) = (Vec::new(), Vec::new(), (Vec::new(), Vec::new()));
        let mut time = |name: &str, f: &mut dyn FnMut() -> Result<()>| -> Result<()> {
            out.push((format!("block {i} {name}"), median_ms(&mut *f, runs)?));
            Ok(())
        };
        time("conv forward", &mut || {
            pre = forward(&g, &x, &w);
            Ok(())
        })?;
        time("batch-norm forward", &mut || {
            (y, st) = bn_forward(&pre, o, g.pixels(), &gamma, &beta, &mode, 1e-5)?;
            Ok(())
        })?;
        // the backward as the fused encoder runs it: the batch-norm sums, then both conv
        // gradients with the batch-norm input gradient made block by block
        let dy = y.clone();
        let mut sums = (Vec::new(), Vec::new());
        time("batch-norm gradient sums", &mut || {
            sums = bn_grad_sums(&pre, &y, &dy, o, g.pixels(), &st, Some(&keep));
            Ok(())
        })?;
        let coef = bn_input_coefficients(&gamma, &st, &sums.0, &sums.1, batch * g.pixels(), true);
        let make = |r0: usize, out: &mut [f32]| {
            bn_input_grad_rows(&coef, &pre, &y, &dy, Some(&keep), g.pixels(), r0, out)
        };
        let name = if i > 0 {
            "conv weight + input gradient"
        } else {
            "conv weight gradient"
        };
        time(name, &mut || {
            backward_fused(&g, &x, &w, i > 0, &make);
            Ok(())
        })?;
        shape = [batch, g.ho, g.wo, o];
    }
    Ok(out)
}
