//! The parts both networks are built from — linear layers, LayerNorms and the CNN state
//! encoder — each holding its parameters as `P`: candle [`Var`]s to train (forward passes
//! on tensors, with autograd) or flat `Vec<f32>`s to play (forward passes on raw slices,
//! see [`crate::infer`]). Every part knows its parameters' checkpoint names (its `map`
//! hands each parameter to a function together with its name), its initialisation and
//! its forward passes; the kernels they call are `dense`, `conv`, `norm` and `encoder`.

use crate::config::ModelConfig;
use crate::dense::{layer_norm_fwd, layer_norm_rows, linear_rows};
use crate::encoder::{embed_eval, EncoderShape};
use crate::norm::{BatchNormMode, BatchStats};
use candle_core::{Device, Result, Tensor, Var};
use rand::Rng;
use rand_chacha::ChaCha20Rng;

/// Epsilon of every LayerNorm of the transformer (PyTorch's default, as the reference
/// Decision Transformer uses).
pub const LAYER_NORM_EPS: f32 = 1e-5;

/// What a part's `map` calls once per parameter, in declaration order: the parameter's
/// checkpoint name and value, giving the value the mapped part holds instead.
pub type Visit<'f, P, Q> = dyn FnMut(String, &P) -> Result<Q> + 'f;

/// Training (batch statistics, dropout drawn from the generator) or evaluation.
pub enum Mode<'a> {
    Train(&'a mut ChaCha20Rng),
    Eval,
}

impl Mode<'_> {
    pub(crate) fn rng(&mut self) -> Option<&mut ChaCha20Rng> {
        match self {
            Mode::Train(r) => Some(r),
            Mode::Eval => None,
        }
    }
}

/// A trainable parameter of `shape` holding `values`.
pub(crate) fn param(shape: &[usize], values: Vec<f32>) -> Result<Var> {
    Var::from_vec(values, shape, &Device::Cpu)
}

/// A parameter's values, flattened (what the raw forward passes read).
pub(crate) fn values(v: &Var) -> Result<Vec<f32>> {
    v.as_tensor().flatten_all()?.to_vec1::<f32>()
}

/// `n` draws from N(0, std²).
pub(crate) fn normal(rng: &mut ChaCha20Rng, n: usize, std: f32) -> Vec<f32> {
    use rand_distr::{Distribution, Normal};
    let d = Normal::new(0.0f32, std).expect("std > 0");
    (0..n).map(|_| d.sample(rng)).collect()
}

/// `n` draws from U(−bound, bound).
pub(crate) fn uniform(rng: &mut ChaCha20Rng, n: usize, bound: f32) -> Vec<f32> {
    (0..n).map(|_| rng.gen_range(-bound..bound)).collect()
}

/// Inverted-dropout mask values: 0 with probability p, else 1/(1-p).
pub fn dropout_mask(rng: &mut ChaCha20Rng, n: usize, p: f32) -> Vec<f32> {
    let keep = 1.0 / (1.0 - p);
    (0..n)
        .map(|_| if rng.gen::<f32>() < p { 0.0 } else { keep })
        .collect()
}

/// Inverted dropout of every element with probability `p`, in training mode only (the
/// mask is drawn from the training generator).
pub(crate) fn dropout(x: &Tensor, p: f32, mode: &mut Mode) -> Result<Tensor> {
    match mode.rng() {
        Some(rng) if p > 0.0 => {
            let m = dropout_mask(rng, x.elem_count(), p);
            x.mul(&Tensor::from_vec(m, x.shape(), x.device())?)
        }
        _ => Ok(x.clone()),
    }
}

/// `y = x·W + b` with W `[inputs, outputs]`: `{at}.weight`, `{at}.bias`.
#[derive(Clone)]
pub struct Linear<P> {
    pub weight: P,
    pub bias: P,
}

impl<P> Linear<P> {
    pub fn map<Q>(&self, at: &str, f: &mut Visit<P, Q>) -> Result<Linear<Q>> {
        Ok(Linear {
            weight: f(format!("{at}.weight"), &self.weight)?,
            bias: f(format!("{at}.bias"), &self.bias)?,
        })
    }
}

impl Linear<Var> {
    /// GPT-2's initialisation: W ~ N(0, std²), b = 0.
    pub(crate) fn normal(
        rng: &mut ChaCha20Rng,
        inputs: usize,
        outputs: usize,
        std: f32,
    ) -> Result<Self> {
        Ok(Self {
            weight: param(&[inputs, outputs], normal(rng, inputs * outputs, std))?,
            bias: param(&[outputs], vec![0.0; outputs])?,
        })
    }

    /// PyTorch's default initialisation: W, then b, ~ U(−1/√inputs, 1/√inputs).
    pub(crate) fn uniform(rng: &mut ChaCha20Rng, inputs: usize, outputs: usize) -> Result<Self> {
        let bound = 1.0 / (inputs as f32).sqrt();
        let weight = uniform(rng, inputs * outputs, bound);
        let bias = uniform(rng, outputs, bound);
        Ok(Self {
            weight: param(&[inputs, outputs], weight)?,
            bias: param(&[outputs], bias)?,
        })
    }

    /// Over the last dimension of `x`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        crate::dense::linear(x, self.weight.as_tensor(), self.bias.as_tensor())
    }
}

impl Linear<Vec<f32>> {
    /// On raw rows `[n, inputs]`.
    pub fn forward(&self, x: &[f32]) -> Vec<f32> {
        let outputs = self.bias.len();
        linear_rows(
            x,
            &self.weight,
            &self.bias,
            self.weight.len() / outputs,
            outputs,
        )
    }
}

/// LayerNorm over the last dimension (ε = [`LAYER_NORM_EPS`]): `{at}.weight` (γ, 1 at
/// initialisation), `{at}.bias` (β, 0).
#[derive(Clone)]
pub struct LayerNorm<P> {
    pub weight: P,
    pub bias: P,
}

impl<P> LayerNorm<P> {
    pub fn map<Q>(&self, at: &str, f: &mut Visit<P, Q>) -> Result<LayerNorm<Q>> {
        Ok(LayerNorm {
            weight: f(format!("{at}.weight"), &self.weight)?,
            bias: f(format!("{at}.bias"), &self.bias)?,
        })
    }
}

impl LayerNorm<Var> {
    pub(crate) fn new(d: usize) -> Result<Self> {
        Ok(Self {
            weight: param(&[d], vec![1.0; d])?,
            bias: param(&[d], vec![0.0; d])?,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        layer_norm_rows(
            x,
            self.weight.as_tensor(),
            self.bias.as_tensor(),
            LAYER_NORM_EPS,
        )
    }
}

impl LayerNorm<Vec<f32>> {
    /// On raw rows of the parameters' width.
    pub fn forward(&self, x: &[f32]) -> Vec<f32> {
        let d = self.weight.len();
        layer_norm_fwd(x, &self.weight, &self.bias, d, LAYER_NORM_EPS).0
    }
}

/// Batch normalisation of one encoder block: the affine parameters `{at}.weight` (γ),
/// `{at}.bias` (β), and the running statistics evaluation normalises with
/// (`{at}.running_mean`, `{at}.running_var`: buffers, saved but not trained).
#[derive(Clone)]
pub struct BatchNorm<P> {
    pub weight: P,
    pub bias: P,
    pub running_mean: Vec<f32>,
    pub running_var: Vec<f32>,
}

/// One block of the state encoder: a convolution without bias (batch norm follows),
/// weight `[k, k, in, out]`, then batch norm, ReLU and spatial dropout (fused in
/// [`crate::encoder`]).
#[derive(Clone)]
pub struct ConvBlock<P> {
    pub conv: P,
    pub bn: BatchNorm<P>,
}

/// The CNN state encoder (Sec. IV): the convolution blocks, the flatten and the "lazy"
/// projection of the last feature map to d. Its checkpoint names are `encoder.conv{i}.weight`,
/// `encoder.bn{i}.*` and `encoder.proj.*` (both networks call it `encoder`).
#[derive(Clone)]
pub struct StateEncoder<P> {
    pub blocks: Vec<ConvBlock<P>>,
    pub proj: Linear<P>,
}

impl<P> StateEncoder<P> {
    /// The same encoder with every parameter mapped by `f` (running statistics copied).
    pub fn map<Q>(&self, f: &mut Visit<P, Q>) -> Result<StateEncoder<Q>> {
        let mut blocks = Vec::with_capacity(self.blocks.len());
        for (i, b) in self.blocks.iter().enumerate() {
            blocks.push(ConvBlock {
                conv: f(format!("encoder.conv{i}.weight"), &b.conv)?,
                bn: BatchNorm {
                    weight: f(format!("encoder.bn{i}.weight"), &b.bn.weight)?,
                    bias: f(format!("encoder.bn{i}.bias"), &b.bn.bias)?,
                    running_mean: b.bn.running_mean.clone(),
                    running_var: b.bn.running_var.clone(),
                },
            });
        }
        Ok(StateEncoder {
            blocks,
            proj: self.proj.map("encoder.proj", f)?,
        })
    }

    /// The running statistics by checkpoint name.
    pub fn running_stats(&self) -> Vec<(String, &Vec<f32>)> {
        let mut out = Vec::new();
        for (i, b) in self.blocks.iter().enumerate() {
            out.push((format!("encoder.bn{i}.running_mean"), &b.bn.running_mean));
            out.push((format!("encoder.bn{i}.running_var"), &b.bn.running_var));
        }
        out
    }

    /// The running statistics by checkpoint name, to overwrite (a checkpoint's, a copy's).
    pub fn running_stats_mut(&mut self) -> Vec<(String, &mut Vec<f32>)> {
        let mut out = Vec::new();
        for (i, b) in self.blocks.iter_mut().enumerate() {
            out.push((
                format!("encoder.bn{i}.running_mean"),
                &mut b.bn.running_mean,
            ));
            out.push((format!("encoder.bn{i}.running_var"), &mut b.bn.running_var));
        }
        out
    }

    /// The parameters in the fused op's packed order ([`EncoderShape::param_lens`]): per
    /// block the convolution, γ and β; then the projection's weight and bias.
    fn packed_order(&self) -> Vec<&P> {
        let mut out = Vec::new();
        for b in &self.blocks {
            out.extend([&b.conv, &b.bn.weight, &b.bn.bias]);
        }
        out.extend([&self.proj.weight, &self.proj.bias]);
        out
    }
}

impl StateEncoder<Var> {
    /// PyTorch's default initialisation: each convolution ~ U(−1/√fan_in, 1/√fan_in), then
    /// the projection (weight, bias); batch norm γ = 1, β = 0, running mean 0, variance 1.
    pub(crate) fn init(c: &ModelConfig, rng: &mut ChaCha20Rng) -> Result<Self> {
        let (k, mut cin) = (c.kernel, c.grid[0]);
        let mut blocks = Vec::with_capacity(c.conv_channels.len());
        for &o in &c.conv_channels {
            let fan_in = (k * k * cin) as f32;
            let conv = uniform(rng, k * k * cin * o, 1.0 / fan_in.sqrt());
            blocks.push(ConvBlock {
                conv: param(&[k, k, cin, o], conv)?,
                bn: BatchNorm {
                    weight: param(&[o], vec![1.0; o])?,
                    bias: param(&[o], vec![0.0; o])?,
                    running_mean: vec![0.0; o],
                    running_var: vec![1.0; o],
                },
            });
            cin = o;
        }
        let (fh, fw, fc) = c.feature_map();
        let proj = Linear::uniform(rng, fh * fw * fc, c.d_model)?;
        Ok(Self { blocks, proj })
    }

    /// Embeddings `[n, d]` of `n` channels-last observations `[n, rows, columns, channels]`
    /// through the fused op, with each block's batch statistics in training mode (its
    /// spatial-dropout masks drawn block by block).
    pub fn forward(
        &self,
        c: &ModelConfig,
        states: &Tensor,
        mode: &mut Mode,
    ) -> Result<(Tensor, Vec<BatchStats>)> {
        let n = states.dims()[0];
        let mut modes = Vec::with_capacity(self.blocks.len());
        for (b, &o) in self.blocks.iter().zip(&c.conv_channels) {
            modes.push(match mode.rng() {
                Some(rng) => BatchNormMode::Train {
                    keep: dropout_mask(rng, n * o, c.spatial_dropout),
                },
                None => BatchNormMode::Eval {
                    mean: b.bn.running_mean.clone(),
                    var: b.bn.running_var.clone(),
                },
            });
        }
        let parts = self
            .packed_order()
            .into_iter()
            .map(|p| p.as_tensor().flatten_all())
            .collect::<Result<Vec<_>>>()?;
        let packed = Tensor::cat(&parts, 0)?;
        crate::encoder::encode(states, &packed, &encoder_shape(c), modes)
    }

    /// Folds one training batch's statistics into the running averages (PyTorch's rule
    /// with `batch_norm_momentum`, unbiased variance).
    pub fn update_running_stats(&mut self, c: &ModelConfig, stats: &[BatchStats]) {
        let m = c.batch_norm_momentum;
        for (b, s) in self.blocks.iter_mut().zip(stats) {
            let unbias = if s.rows > 1 {
                s.rows as f32 / (s.rows - 1) as f32
            } else {
                1.0
            };
            for (r, v) in b.bn.running_mean.iter_mut().zip(&s.mean) {
                *r = (1.0 - m) * *r + m * v;
            }
            for (r, v) in b.bn.running_var.iter_mut().zip(&s.var) {
                *r = (1.0 - m) * *r + m * v * unbias;
            }
        }
    }

    /// The evaluation-mode copy for the raw forward pass.
    pub fn freeze(&self, c: &ModelConfig) -> Result<FrozenEncoder> {
        Ok(self.map(&mut |_, v| values(v))?.pack(c))
    }
}

impl StateEncoder<Vec<f32>> {
    /// The weights packed as the raw forward pass reads them.
    pub fn pack(&self, c: &ModelConfig) -> FrozenEncoder {
        let mut packed = Vec::new();
        for p in self.packed_order() {
            packed.extend_from_slice(p);
        }
        let running = self
            .blocks
            .iter()
            .map(|b| (b.bn.running_mean.clone(), b.bn.running_var.clone()))
            .collect();
        FrozenEncoder {
            shape: encoder_shape(c),
            packed,
            running,
        }
    }
}

/// The encoder's sizes, for the fused op.
pub(crate) fn encoder_shape(c: &ModelConfig) -> EncoderShape {
    EncoderShape {
        input: (c.grid[1], c.grid[2], c.grid[0]),
        channels: c.conv_channels.clone(),
        kernel: c.kernel,
        stride: c.stride,
        padding: c.padding,
        d: c.d_model,
        eps: c.batch_norm_eps,
    }
}

/// The encoder's weights packed for the raw evaluation-mode forward pass.
#[derive(Clone)]
pub struct FrozenEncoder {
    shape: EncoderShape,
    packed: Vec<f32>,
    running: Vec<(Vec<f32>, Vec<f32>)>,
}

impl FrozenEncoder {
    /// State embeddings `[n, d]` of channels-last observations `[n, H, W, C]`.
    pub fn embed(&self, hwc: &[f32]) -> Result<Vec<f32>> {
        embed_eval(hwc, &self.packed, &self.shape, &self.running)
    }
}
