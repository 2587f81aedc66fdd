//! The paper's policy network: a CNN state encoder under a causal Decision Transformer,
//! read top to bottom as nanoGPT's `model.py` is — the parts ([`Embeddings`],
//! [`Attention`], [`Mlp`], [`Block`], [`Transformer`]), then the [`Model`] that owns them.
//!
//! Encoder (Sec. IV, [`StateEncoder`]): three 3×3 stride-2 convolutions 4→32→64→128, each
//! followed by batch normalisation, ReLU and spatial dropout; flatten; a linear layer to
//! `d_model` (the "lazy" layer: its input size is derived from the grid shape).
//! Channels-last throughout.
//!
//! Transformer: per step the three tokens (R_t, s_t, a_t), each plus a learned timestep
//! embedding, a LayerNorm, `layers` pre-LN GPT-2 blocks (causal self-attention, GELU
//! MLP), a final LayerNorm, and the action head on the state tokens: the prediction for
//! a_t reads R_1..R_t, s_1..s_t and a_1..a_{t-1} (the paper's X_{1:t}). See
//! `docs/method.md` for every choice the paper leaves open.
//!
//! Each part holds its parameters as `P` (`Var` here; `Vec<f32>` in [`crate::infer`], which
//! runs the same parts on raw slices) and gives them their checkpoint names in its `map`:
//! `embed.*`, `block{l}.ln1.*`, `block{l}.attn.qkv.*`, …, `ln_f.*`, `head.*`.

use crate::dense::{attention, gelu};
use crate::layers::{dropout, normal, param, LayerNorm, Linear, StateEncoder, Visit};
use crate::norm::{log_softmax, BatchStats};
use crate::tensors::{fill_tensors, load_tensors, save_tensors, tensor_map};
use candle_core::{DType, Device, Result, Tensor, Var};
use rand::SeedableRng;
use rand_chacha::ChaCha20Rng;
use std::collections::BTreeMap;
use std::path::Path;

pub use crate::config::{ActionToken, ModelConfig, ModelError, MAX_PARAMETERS};
pub use crate::layers::{dropout_mask, Mode, LAYER_NORM_EPS};

/// GPT-2's initialisation of the transformer's weights: N(0, 0.02²).
const INIT_STD: f32 = 0.02;

/// A batch of `b` left-padded windows of `k` steps.
#[derive(Clone, Debug)]
pub struct Steps {
    pub b: usize,
    pub k: usize,
    /// Returns-to-go, already scaled, `b·k`.
    pub rtg: Vec<f32>,
    /// Action token ids `b·k` (`actions` = the "none" token).
    pub action_in: Vec<u32>,
    /// Decision step of each slot within its episode, `b·k`.
    pub timestep: Vec<u32>,
    /// Whether each slot holds a step (false = padding), `b·k`.
    pub valid: Vec<bool>,
}

/// The token embeddings (`embed.*`): R_t through a linear layer, a_t and t through tables,
/// the timestep's row added to every token of its step, then a LayerNorm.
#[derive(Clone)]
pub struct Embeddings<P> {
    /// `embed.rtg`: R_t `[1]` → `[d]`; absent without return tokens (the BC-Transformer).
    pub rtg: Option<Linear<P>>,
    /// `embed.action` `[actions + 1, d]`: the meta-actions, then the "none" token.
    pub action: P,
    /// `embed.timestep` `[max_timestep, d]`.
    pub timestep: P,
    /// `embed.ln`.
    pub ln: LayerNorm<P>,
}

impl<P> Embeddings<P> {
    pub fn map<Q>(&self, at: &str, f: &mut Visit<P, Q>) -> Result<Embeddings<Q>> {
        Ok(Embeddings {
            rtg: self
                .rtg
                .as_ref()
                .map(|l| l.map(&format!("{at}.rtg"), f))
                .transpose()?,
            action: f(format!("{at}.action"), &self.action)?,
            timestep: f(format!("{at}.timestep"), &self.timestep)?,
            ln: self.ln.map(&format!("{at}.ln"), f)?,
        })
    }
}

impl Embeddings<Var> {
    fn init(c: &ModelConfig, rng: &mut ChaCha20Rng) -> Result<Self> {
        let (d, rows) = (c.d_model, c.actions + 1);
        let rtg = if c.return_token {
            Some(Linear::normal(rng, 1, d, INIT_STD)?)
        } else {
            None
        };
        let action = param(&[rows, d], normal(rng, rows * d, INIT_STD))?;
        let timestep = param(
            &[c.max_timestep, d],
            normal(rng, c.max_timestep * d, INIT_STD),
        )?;
        Ok(Self {
            rtg,
            action,
            timestep,
            ln: LayerNorm::new(d)?,
        })
    }

    /// The tokens `[b, tokens_per_step·k, d]` of the windows, step by step (R_t, s_t, a_t),
    /// from the state embeddings `emb` `[b·k, d]`; normalised, then dropped out.
    fn forward(
        &self,
        c: &ModelConfig,
        emb: &Tensor,
        steps: &Steps,
        mode: &mut Mode,
    ) -> Result<Tensor> {
        let (b, k, d) = (steps.b, steps.k, c.d_model);
        let dev = self.timestep.device();
        // steps past the table (longer episodes when playing) share its last row
        let ts: Vec<u32> = steps
            .timestep
            .iter()
            .map(|t| (*t).min(c.max_timestep as u32 - 1))
            .collect();
        let time = self
            .timestep
            .index_select(&Tensor::from_vec(ts, b * k, dev)?, 0)?;
        let s = (emb + &time)?;
        let a = (self
            .action
            .index_select(&Tensor::from_vec(steps.action_in.clone(), b * k, dev)?, 0)?
            + &time)?;
        let mut tokens = Vec::with_capacity(3);
        if let Some(rtg) = &self.rtg {
            let r = Tensor::from_vec(steps.rtg.clone(), (b * k, 1), dev)?;
            tokens.push((rtg.forward(&r)? + &time)?);
        }
        tokens.extend([s, a]);
        let x = Tensor::stack(&tokens, 1)?.reshape((b, c.tokens_per_step() * k, d))?;
        dropout(&self.ln.forward(&x)?, c.dropout, mode)
    }
}

/// Causal multi-head self-attention (`attn.qkv`: queries, keys and values side by side;
/// `attn.proj`); padding keys are masked too.
#[derive(Clone)]
pub struct Attention<P> {
    pub qkv: Linear<P>,
    pub proj: Linear<P>,
}

impl<P> Attention<P> {
    pub fn map<Q>(&self, at: &str, f: &mut Visit<P, Q>) -> Result<Attention<Q>> {
        Ok(Attention {
            qkv: self.qkv.map(&format!("{at}.qkv"), f)?,
            proj: self.proj.map(&format!("{at}.proj"), f)?,
        })
    }
}

impl Attention<Var> {
    /// The tokens `x` `[b, t, d]` attended over, with dropout on the attention weights and
    /// on the output (the residual branch).
    fn forward(
        &self,
        c: &ModelConfig,
        x: &Tensor,
        valid: &[bool],
        mode: &mut Mode,
    ) -> Result<Tensor> {
        let (b, t, _) = x.dims3()?;
        let h = c.heads;
        let qkv = self.qkv.forward(x)?;
        let drop = match mode.rng() {
            Some(rng) if c.dropout > 0.0 => Some(dropout_mask(rng, b * h * t * t, c.dropout)),
            _ => None,
        };
        let y = attention(&qkv, h, valid.to_vec(), drop)?;
        dropout(&self.proj.forward(&y)?, c.dropout, mode)
    }
}

/// The position-wise MLP: `mlp.fc` to `mlp_ratio·d`, GELU (tanh approximation), `mlp.proj`
/// back to d.
#[derive(Clone)]
pub struct Mlp<P> {
    pub fc: Linear<P>,
    pub proj: Linear<P>,
}

impl<P> Mlp<P> {
    pub fn map<Q>(&self, at: &str, f: &mut Visit<P, Q>) -> Result<Mlp<Q>> {
        Ok(Mlp {
            fc: self.fc.map(&format!("{at}.fc"), f)?,
            proj: self.proj.map(&format!("{at}.proj"), f)?,
        })
    }
}

impl Mlp<Var> {
    /// With dropout on the output (the residual branch).
    fn forward(&self, c: &ModelConfig, x: &Tensor, mode: &mut Mode) -> Result<Tensor> {
        let y = self.proj.forward(&gelu(&self.fc.forward(x)?)?)?;
        dropout(&y, c.dropout, mode)
    }
}

/// One pre-LN GPT-2 block (`block{l}.*`): x + attn(ln1(x)), then x + mlp(ln2(x)).
#[derive(Clone)]
pub struct Block<P> {
    pub ln1: LayerNorm<P>,
    pub attn: Attention<P>,
    pub ln2: LayerNorm<P>,
    pub mlp: Mlp<P>,
}

impl<P> Block<P> {
    pub fn map<Q>(&self, at: &str, f: &mut Visit<P, Q>) -> Result<Block<Q>> {
        Ok(Block {
            ln1: self.ln1.map(&format!("{at}.ln1"), f)?,
            attn: self.attn.map(&format!("{at}.attn"), f)?,
            ln2: self.ln2.map(&format!("{at}.ln2"), f)?,
            mlp: self.mlp.map(&format!("{at}.mlp"), f)?,
        })
    }
}

impl Block<Var> {
    /// GPT-2's initialisation; `proj_std` is that of the two residual projections.
    fn init(c: &ModelConfig, rng: &mut ChaCha20Rng, proj_std: f32) -> Result<Self> {
        let (d, hidden) = (c.d_model, c.mlp_ratio * c.d_model);
        let ln1 = LayerNorm::new(d)?;
        let attn = Attention {
            qkv: Linear::normal(rng, d, 3 * d, INIT_STD)?,
            proj: Linear::normal(rng, d, d, proj_std)?,
        };
        let ln2 = LayerNorm::new(d)?;
        let mlp = Mlp {
            fc: Linear::normal(rng, d, hidden, INIT_STD)?,
            proj: Linear::normal(rng, hidden, d, proj_std)?,
        };
        Ok(Self {
            ln1,
            attn,
            ln2,
            mlp,
        })
    }

    fn forward(
        &self,
        c: &ModelConfig,
        x: &Tensor,
        valid: &[bool],
        mode: &mut Mode,
    ) -> Result<Tensor> {
        let x = (x + self.attn.forward(c, &self.ln1.forward(x)?, valid, mode)?)?;
        let y = self.mlp.forward(c, &self.ln2.forward(&x)?, mode)?;
        x + y
    }
}

/// Everything above the state encoder: the embeddings, the blocks, the final LayerNorm
/// (`ln_f`) and the action head (`head`, read at the state tokens).
#[derive(Clone)]
pub struct Transformer<P> {
    pub embed: Embeddings<P>,
    pub blocks: Vec<Block<P>>,
    pub ln_f: LayerNorm<P>,
    pub head: Linear<P>,
}

impl<P> Transformer<P> {
    /// The same transformer with every parameter mapped by `f`, in the order of its
    /// checkpoint names' parts: `embed`, `block0` … `block{layers-1}`, `ln_f`, `head`.
    pub fn map<Q>(&self, f: &mut Visit<P, Q>) -> Result<Transformer<Q>> {
        let embed = self.embed.map("embed", f)?;
        let mut blocks = Vec::with_capacity(self.blocks.len());
        for (l, b) in self.blocks.iter().enumerate() {
            blocks.push(b.map(&format!("block{l}"), f)?);
        }
        Ok(Transformer {
            embed,
            blocks,
            ln_f: self.ln_f.map("ln_f", f)?,
            head: self.head.map("head", f)?,
        })
    }
}

impl Transformer<Var> {
    /// GPT-2's initialisation, drawn in the order embeddings, blocks, head.
    fn init(c: &ModelConfig, rng: &mut ChaCha20Rng) -> Result<Self> {
        let embed = Embeddings::init(c, rng)?;
        // GPT-2 scales the residual projections by 1/sqrt(2·layers)
        let proj_std = INIT_STD / (2.0 * c.layers as f32).sqrt();
        let blocks = (0..c.layers)
            .map(|_| Block::init(c, rng, proj_std))
            .collect::<Result<Vec<_>>>()?;
        let ln_f = LayerNorm::new(c.d_model)?;
        let head = Linear::normal(rng, c.d_model, c.actions, INIT_STD)?;
        Ok(Self {
            embed,
            blocks,
            ln_f,
            head,
        })
    }

    /// Action logits `[b, k, actions]` at the state tokens (see [`Model::logits`]).
    fn forward(
        &self,
        c: &ModelConfig,
        emb: &Tensor,
        steps: &Steps,
        mode: &mut Mode,
    ) -> Result<Tensor> {
        let (b, k, d) = (steps.b, steps.k, c.d_model);
        let per_step = c.tokens_per_step();
        let t = per_step * k;
        let mut x = self.embed.forward(c, emb, steps, mode)?;
        // causal attention that also skips padding keys (left padding)
        let valid: Vec<bool> = (0..b * t)
            .map(|i| steps.valid[(i / t) * k + (i % t) / per_step])
            .collect();
        for block in &self.blocks {
            x = block.forward(c, &x, &valid, mode)?;
        }
        let x = self.ln_f.forward(&x)?;
        let states = x
            .reshape((b, k, per_step, d))?
            .narrow(2, c.state_token(), 1)?
            .squeeze(2)?;
        self.head.forward(&states)
    }
}

/// The network: the state encoder and the transformer, their parameters (trainable) and
/// the encoder's batch-norm running statistics (buffers).
#[derive(Clone)]
pub struct Model {
    pub config: ModelConfig,
    pub(crate) encoder: StateEncoder<Var>,
    pub(crate) transformer: Transformer<Var>,
    /// The same `Var`s by checkpoint name, sorted: what the optimizer steps through and a
    /// checkpoint holds.
    params: BTreeMap<String, Var>,
    device: Device,
}

impl Model {
    /// A freshly initialised network (PyTorch's default initialisation for the encoder,
    /// GPT-2's N(0, 0.02) for the transformer), from `seed`: the encoder's values are
    /// drawn first, then the transformer's.
    pub fn new(config: ModelConfig, seed: u64) -> std::result::Result<Self, ModelError> {
        config.validate()?;
        let mut rng = ChaCha20Rng::seed_from_u64(seed);
        let encoder = StateEncoder::init(&config, &mut rng)?;
        let transformer = Transformer::init(&config, &mut rng)?;
        let mut params = BTreeMap::new();
        let mut index = |name: String, v: &Var| -> Result<()> {
            let twice = params.insert(name.clone(), v.clone()).is_some();
            assert!(!twice, "two parameters are named {name}");
            Ok(())
        };
        encoder.map(&mut index)?;
        transformer.map(&mut index)?;
        Ok(Self {
            config,
            encoder,
            transformer,
            params,
            device: Device::Cpu,
        })
    }

    /// Trainable parameters by name (sorted).
    pub fn params(&self) -> &BTreeMap<String, Var> {
        &self.params
    }

    /// Batch-norm running statistics by name (sorted).
    pub fn running_stats(&self) -> BTreeMap<String, Vec<f32>> {
        self.encoder
            .running_stats()
            .into_iter()
            .map(|(k, v)| (k, v.clone()))
            .collect()
    }

    /// Number of trainable values.
    pub fn n_params(&self) -> usize {
        self.params.values().map(|v| v.elem_count()).sum()
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Encodes `n` observations `[n, rows, columns, channels]` (channels-last) into state
    /// embeddings `[n, d]`. In training mode also returns each layer's batch statistics.
    pub fn encode(&self, states: &Tensor, mode: &mut Mode) -> Result<(Tensor, Vec<BatchStats>)> {
        self.encoder.forward(&self.config, states, mode)
    }

    /// The encoder's sizes, for the fused op.
    pub fn encoder_shape(&self) -> crate::encoder::EncoderShape {
        crate::layers::encoder_shape(&self.config)
    }

    /// Folds one training batch's statistics into the running averages (PyTorch's rule,
    /// unbiased variance).
    pub fn update_running_stats(&mut self, stats: &[BatchStats]) {
        self.encoder.update_running_stats(&self.config, stats);
    }

    /// Action logits `[b, k, actions]` at the state tokens, from state embeddings
    /// `[b·k, d]` (padding slots may hold anything).
    pub fn logits(&self, emb: &Tensor, steps: &Steps, mode: &mut Mode) -> Result<Tensor> {
        let c = &self.config;
        let (b, k, d) = (steps.b, steps.k, c.d_model);
        if k > c.context || emb.dims() != [b * k, d] {
            candle_core::bail!(
                "logits: {b}x{k} steps (context {}) with embeddings {:?}",
                c.context,
                emb.dims()
            );
        }
        self.transformer.forward(c, emb, steps, mode)
    }

    /// Encodes the valid slots' observations and scatters them into `[b·k, d]` (zeros at
    /// padding). `slots[i]` is 0 for padding or 1 + the row of `states` for slot i.
    pub fn embed_slots(
        &self,
        states: &Tensor,
        slots: &[u32],
        mode: &mut Mode,
    ) -> Result<(Tensor, Vec<BatchStats>)> {
        let (emb, stats) = self.encode(states, mode)?;
        let zero = Tensor::zeros((1, self.config.d_model), DType::F32, &self.device)?;
        let table = Tensor::cat(&[&zero, &emb], 0)?;
        let idx = Tensor::from_vec(slots.to_vec(), slots.len(), &self.device)?;
        Ok((table.index_select(&idx, 0)?, stats))
    }

    /// Parameters and running statistics as named tensors (what a checkpoint holds).
    pub fn tensors(&self) -> Result<std::collections::HashMap<String, Tensor>> {
        tensor_map(&self.params, &self.encoder.running_stats())
    }

    /// Saves parameters and running statistics as safetensors, atomically.
    pub fn save(&self, path: &Path) -> std::result::Result<(), ModelError> {
        save_tensors(&self.params, &self.encoder.running_stats(), path)
    }

    /// A model of this configuration from named tensors (as [`Model::tensors`] gives);
    /// `file` names their source in errors.
    pub fn from_tensors(
        config: ModelConfig,
        map: std::collections::HashMap<String, Tensor>,
        file: &str,
    ) -> std::result::Result<Self, ModelError> {
        let mut m = Self::new(config, 0)?;
        fill_tensors(&m.params, m.encoder.running_stats_mut(), map, file)?;
        Ok(m)
    }

    /// Loads a checkpoint written by [`Model::save`] for this configuration; every tensor
    /// must be present with the expected shape.
    pub fn load(config: ModelConfig, path: &Path) -> std::result::Result<Self, ModelError> {
        let mut m = Self::new(config, 0)?;
        load_tensors(&m.params, m.encoder.running_stats_mut(), path)?;
        Ok(m)
    }

    /// A model of `config` from a saved file's bytes, its seal verified (`file` names it in
    /// errors).
    pub fn load_bytes(
        config: ModelConfig,
        bytes: &[u8],
        file: &str,
    ) -> std::result::Result<Self, ModelError> {
        let map = crate::sealed::load_bytes(bytes).map_err(|message| ModelError::Checkpoint {
            file: file.to_string(),
            message,
        })?;
        Self::from_tensors(config, map, file)
    }
}

/// Masked, weighted cross-entropy (eqs. 5 and 6): −Σ w_t log p(a_t) / M over the valid
/// slots, M = their number. `weights` is per slot (ignored at padding); 1 for the teacher.
pub fn weighted_cross_entropy(
    logits: &Tensor,
    targets: &[u32],
    valid: &[bool],
    weights: &[f32],
) -> Result<Tensor> {
    let a = logits.dims3()?.2;
    if targets.len() != valid.len() {
        candle_core::bail!(
            "cross-entropy: {} targets for {} slots",
            targets.len(),
            valid.len()
        );
    }
    // the one-hot rows of the labels (padding rows stay zero)
    let mut q = vec![0f32; targets.len() * a];
    for (i, (&t, &v)) in targets.iter().zip(valid).enumerate() {
        if v {
            let t = t as usize;
            if t >= a {
                candle_core::bail!("cross-entropy: target action {t} with {a} logits");
            }
            q[i * a + t] = 1.0;
        }
    }
    soft_cross_entropy(logits, &q, valid, weights)
}

/// Cross-entropy against target distributions `q` (`[slot][action]`, each row summing to 1
/// at valid slots), weighted per slot and divided by the number of valid slots as eq. 6:
/// −(1/M) Σ_t w_t Σ_a q_{t,a} log p_{t,a}. One-hot rows give [`weighted_cross_entropy`].
pub fn soft_cross_entropy(
    logits: &Tensor,
    q: &[f32],
    valid: &[bool],
    weights: &[f32],
) -> Result<Tensor> {
    let (b, k, a) = logits.dims3()?;
    let n = b * k;
    if q.len() != n * a || valid.len() != n || weights.len() != n {
        candle_core::bail!(
            "soft cross-entropy: {n} slots of {a} but {} targets, {} flags, {} weights",
            q.len(),
            valid.len(),
            weights.len()
        );
    }
    let m = valid.iter().filter(|v| **v).count();
    if m == 0 {
        candle_core::bail!("cross-entropy: the batch has no valid step");
    }
    let mut w = vec![0f32; n * a];
    for i in 0..n {
        if valid[i] {
            for j in 0..a {
                w[i * a + j] = weights[i] * q[i * a + j];
            }
        }
    }
    let w = Tensor::from_vec(w, (b, k, a), logits.device())?;
    (log_softmax(logits)? * w)?
        .sum_all()?
        .affine(-1.0 / m as f64, 0.0)
}

/// Action probabilities and entropies (nats, eq. 7) of logits `[.., actions]`, in f64.
pub fn distributions(logits: &Tensor) -> Result<Vec<(Vec<f64>, f64)>> {
    let a = *logits.dims().last().unwrap_or(&1);
    let v: Vec<f32> = logits.flatten_all()?.to_vec1()?;
    Ok(v.chunks(a).map(softmax_entropy).collect())
}

/// Index of the largest value, ties to the lowest.
pub fn argmax<T: PartialOrd>(v: &[T]) -> usize {
    (0..v.len()).fold(0, |b, a| if v[a] > v[b] { a } else { b })
}

/// The action a uniform draw `u` ∈ [0, 1) picks from probabilities `p` (inverse CDF; the
/// last action when rounding leaves the sum below `u`).
pub fn sample_index(p: &[f64], u: f64) -> usize {
    let mut acc = 0.0;
    p.iter()
        .position(|q| {
            acc += q;
            u < acc
        })
        .unwrap_or(p.len().saturating_sub(1))
}

/// Probabilities (f64) and entropy (nats, eq. 7) of one vector of logits.
pub fn softmax_entropy(l: &[f32]) -> (Vec<f64>, f64) {
    let mx = l.iter().fold(f32::NEG_INFINITY, |m, x| m.max(*x)) as f64;
    let e: Vec<f64> = l.iter().map(|x| (*x as f64 - mx).exp()).collect();
    let z: f64 = e.iter().sum();
    let p: Vec<f64> = e.iter().map(|e| e / z).collect();
    let h = -p
        .iter()
        .filter(|p| **p > 0.0)
        .map(|p| p * p.ln())
        .sum::<f64>();
    (p, h.max(0.0))
}
