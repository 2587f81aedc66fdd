//! The paper's policy network: a CNN state encoder under a causal Decision Transformer.
//!
//! Encoder (Sec. IV): three 3×3 stride-2 convolutions 4→32→64→128, each followed by batch
//! normalisation, ReLU and spatial dropout; flatten; a linear layer to `d_model` (the
//! "lazy" layer: its input size is derived from the grid shape). Channels-last throughout.
//!
//! Transformer: per step the three tokens (R_t, s_t, a_t), each plus a learned timestep
//! embedding, a LayerNorm, `layers` pre-LN GPT-2 blocks (causal self-attention, GELU
//! MLP), a final LayerNorm, and the action head on the state tokens: the prediction for
//! a_t reads R_1..R_t, s_1..s_t and a_1..a_{t-1} (the paper's X_{1:t}). See
//! `docs/method.md` for every choice the paper leaves open.

use crate::dense::layer_norm_rows;
use crate::norm::{log_softmax, BatchNormMode, BatchStats};
use candle_core::{DType, Device, Result, Tensor, Var};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// Epsilon of every LayerNorm of the transformer (PyTorch's default, as the reference
/// Decision Transformer uses).
pub const LAYER_NORM_EPS: f32 = 1e-5;

/// Which action fills the third token of step t.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ActionToken {
    /// (R_t, s_t, a_t): the standard Decision Transformer layout; a_t is causally hidden
    /// from the state token that predicts it.
    #[default]
    Current,
    /// (R_t, s_t, a_{t-1}), read literally; the first step's a_0 is a learned "no action"
    /// token. The state token then does not see a_{t-1} (it comes after it).
    Previous,
    /// Every action slot holds the "no action" token: the model conditions on returns
    /// and states only, never on its past actions (against the copycat failure of
    /// imitation from histories, where a learner repeats its last action because the
    /// expert's actions are persistent, and misses the moments they change).
    Hidden,
}

/// Most parameters a network may have (the paper's has about 0.3 million).
pub const MAX_PARAMETERS: u64 = 100_000_000;
/// Most channels, units or cells along one dimension.
const MAX_DIM: usize = 4096;
/// Most layers, and the largest kernel, stride and padding.
const MAX_GEOMETRY: usize = 64;

/// Sizes of the network. Defaults are the paper's (Sec. IV, Table III).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// Observation shape [channels, rows, columns] (the occupancy grid: 4 × 50 × 41).
    pub grid: [usize; 3],
    /// Output channels of the convolutions.
    pub conv_channels: Vec<usize>,
    pub kernel: usize,
    pub stride: usize,
    pub padding: usize,
    /// Spatial (channel) dropout after each convolution block.
    pub spatial_dropout: f32,
    pub batch_norm_eps: f32,
    /// Weight of the new batch in the running statistics (PyTorch's `momentum`).
    pub batch_norm_momentum: f32,
    /// Embedding size d = d_e.
    pub d_model: usize,
    /// Context length K in steps (3K tokens).
    pub context: usize,
    pub layers: usize,
    pub heads: usize,
    /// MLP hidden size as a multiple of d.
    pub mlp_ratio: usize,
    /// Dropout on embeddings, attention weights and residual branches.
    pub dropout: f32,
    pub actions: usize,
    /// Size of the timestep embedding table (decision steps 0..max_timestep).
    pub max_timestep: usize,
    pub action_token: ActionToken,
    /// Whether each step starts with a return-to-go token. `false` gives the
    /// BC-Transformer baseline: tokens (s_t, a_t), no returns.
    pub return_token: bool,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            grid: [4, 50, 41],
            conv_channels: vec![32, 64, 128],
            kernel: 3,
            stride: 2,
            padding: 1,
            spatial_dropout: 0.1,
            batch_norm_eps: 1e-5,
            batch_norm_momentum: 0.1,
            d_model: 32,
            context: 20,
            layers: 4,
            heads: 1,
            mlp_ratio: 4,
            dropout: 0.1,
            actions: 5,
            max_timestep: 64,
            action_token: ActionToken::Current,
            return_token: true,
        }
    }
}

/// A configuration the network cannot be built from.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("model config: {field}: {message}")]
    Config {
        field: &'static str,
        message: String,
    },
    #[error("checkpoint {file}: {message}")]
    Checkpoint { file: String, message: String },
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

impl ModelConfig {
    /// Checks every size, naming the first bad field.
    pub fn validate(&self) -> std::result::Result<(), ModelError> {
        let bad = |field, message: &str| {
            Err(ModelError::Config {
                field,
                message: message.into(),
            })
        };
        if self.grid.contains(&0) {
            return bad("grid", "every dimension must be at least 1");
        }
        if self.conv_channels.is_empty() || self.conv_channels.contains(&0) {
            return bad(
                "conv_channels",
                "need at least one layer, each with at least 1 channel",
            );
        }
        if self.kernel == 0 || self.stride == 0 {
            return bad("kernel", "kernel and stride must be at least 1");
        }
        // every size bounded before anything is computed from it (far above the paper's
        // network, far below what would exhaust memory)
        let dims = [
            (
                "grid",
                self.grid.iter().copied().max().unwrap_or(0),
                MAX_DIM,
            ),
            (
                "conv_channels",
                self.conv_channels.iter().copied().max().unwrap_or(0),
                MAX_DIM,
            ),
            ("conv_channels", self.conv_channels.len(), MAX_GEOMETRY),
            ("kernel", self.kernel, MAX_GEOMETRY),
            ("stride", self.stride, MAX_GEOMETRY),
            ("padding", self.padding, MAX_GEOMETRY),
            ("d_model", self.d_model, MAX_DIM),
            ("context", self.context, 1024),
            ("layers", self.layers, MAX_GEOMETRY),
            ("heads", self.heads, MAX_DIM),
            ("mlp_ratio", self.mlp_ratio, 16),
            ("max_timestep", self.max_timestep, 100_000),
            ("actions", self.actions, 1024),
        ];
        for (field, v, most) in dims {
            if v > most {
                return Err(ModelError::Config {
                    field,
                    message: format!("{v} is too large (at most {most})"),
                });
            }
        }
        let (mut h, mut w) = (self.grid[1], self.grid[2]);
        for _ in &self.conv_channels {
            if h + 2 * self.padding < self.kernel || w + 2 * self.padding < self.kernel {
                return bad("kernel", "the kernel does not fit the feature map");
            }
            h = (h + 2 * self.padding - self.kernel) / self.stride + 1;
            w = (w + 2 * self.padding - self.kernel) / self.stride + 1;
        }
        for (field, p) in [
            ("spatial_dropout", self.spatial_dropout),
            ("dropout", self.dropout),
        ] {
            if !(0.0..1.0).contains(&p) {
                return bad(field, "must be in [0, 1)");
            }
        }
        if self.batch_norm_eps.is_nan()
            || self.batch_norm_eps <= 0.0
            || !(0.0..=1.0).contains(&self.batch_norm_momentum)
        {
            return bad("batch_norm_eps", "eps must be > 0 and momentum in [0, 1]");
        }
        if self.d_model == 0 || self.heads == 0 || !self.d_model.is_multiple_of(self.heads) {
            return bad("heads", "d_model must be a positive multiple of heads");
        }
        if self.context == 0 || self.layers == 0 || self.mlp_ratio == 0 || self.max_timestep == 0 {
            return bad(
                "context",
                "context, layers, mlp_ratio and max_timestep must be at least 1",
            );
        }
        if self.actions < 2 {
            return bad("actions", "need at least 2 actions");
        }
        let parts = self.parameter_bound();
        let n: u64 = parts.iter().map(|p| p.1).sum();
        if n > MAX_PARAMETERS {
            // name the setting behind the largest part
            let (field, _) = parts.iter().max_by_key(|p| p.1).expect("three parts");
            return Err(ModelError::Config {
                field,
                message: format!(
                    "the network would have about {n} parameters (at most {MAX_PARAMETERS}): fewer or narrower layers, or a larger stride"
                ),
            });
        }
        Ok(())
    }

    /// Upper bounds of the parameter count by part, each with the setting that sizes it:
    /// the convolutions, the projection of their feature map, the transformer (every size
    /// is bounded already, so nothing overflows).
    fn parameter_bound(&self) -> [(&'static str, u64); 3] {
        let (k, d) = (self.kernel as u64, self.d_model as u64);
        let mut cin = self.grid[0] as u64;
        let mut conv = 0u64;
        for &c in &self.conv_channels {
            let c = c as u64;
            conv += k * k * cin * c + 5 * c;
            cin = c;
        }
        let (h, w, c) = self.feature_map();
        let projection = (h * w * c) as u64 * d + d;
        let per_layer = (4 + 2 * self.mlp_ratio as u64) * d * d + 16 * d;
        let transformer = self.layers as u64 * per_layer
            + (self.max_timestep as u64 + 2 * self.actions as u64 + 8) * d;
        [
            ("conv_channels", conv),
            ("stride", projection),
            ("d_model", transformer),
        ]
    }

    /// Feature-map size after the convolutions: (rows, columns, channels).
    /// Tokens per step: (R, s, a) or, without returns, (s, a).
    pub fn tokens_per_step(&self) -> usize {
        if self.return_token {
            3
        } else {
            2
        }
    }

    /// Position of the state token (the one the action head reads) within a step.
    pub fn state_token(&self) -> usize {
        usize::from(self.return_token)
    }

    pub fn feature_map(&self) -> (usize, usize, usize) {
        let (mut h, mut w) = (self.grid[1], self.grid[2]);
        for _ in &self.conv_channels {
            h = (h + 2 * self.padding - self.kernel) / self.stride + 1;
            w = (w + 2 * self.padding - self.kernel) / self.stride + 1;
        }
        (h, w, *self.conv_channels.last().expect("validated"))
    }
}

/// Training (batch statistics, dropout drawn from the generator) or evaluation.
pub enum Mode<'a> {
    Train(&'a mut ChaCha20Rng),
    Eval,
}

impl Mode<'_> {
    fn rng(&mut self) -> Option<&mut ChaCha20Rng> {
        match self {
            Mode::Train(r) => Some(r),
            Mode::Eval => None,
        }
    }
}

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

/// The network's parameters (trainable) and batch-norm running statistics (buffers).
#[derive(Clone)]
pub struct Model {
    pub config: ModelConfig,
    params: BTreeMap<String, Var>,
    buffers: BTreeMap<String, Vec<f32>>,
    device: Device,
}

fn normal(rng: &mut ChaCha20Rng, n: usize, std: f32) -> Vec<f32> {
    use rand_distr::{Distribution, Normal};
    let d = Normal::new(0.0f32, std).expect("std > 0");
    (0..n).map(|_| d.sample(rng)).collect()
}

fn uniform(rng: &mut ChaCha20Rng, n: usize, bound: f32) -> Vec<f32> {
    (0..n).map(|_| rng.gen_range(-bound..bound)).collect()
}

/// Inverted-dropout mask values: 0 with probability p, else 1/(1-p).
pub fn dropout_mask(rng: &mut ChaCha20Rng, n: usize, p: f32) -> Vec<f32> {
    let keep = 1.0 / (1.0 - p);
    (0..n)
        .map(|_| if rng.gen::<f32>() < p { 0.0 } else { keep })
        .collect()
}

impl Model {
    /// A freshly initialised network (PyTorch's default initialisation for the encoder,
    /// GPT-2's N(0, 0.02) for the transformer), from `seed`.
    pub fn new(config: ModelConfig, seed: u64) -> std::result::Result<Self, ModelError> {
        config.validate()?;
        let mut rng = ChaCha20Rng::seed_from_u64(seed);
        let dev = Device::Cpu;
        let mut params = BTreeMap::new();
        let mut add = |name: String, shape: &[usize], v: Vec<f32>| -> Result<()> {
            params.insert(name, Var::from_vec(v, shape, &dev)?);
            Ok(())
        };
        let mut buffers = BTreeMap::new();
        init_encoder(&config, &mut rng, &mut add, &mut buffers)?;
        let d = config.d_model;
        let g = |rng: &mut ChaCha20Rng, n| normal(rng, n, 0.02);
        if config.return_token {
            add("embed.rtg.weight".into(), &[1, d], g(&mut rng, d))?;
            add("embed.rtg.bias".into(), &[d], vec![0.0; d])?;
        }
        add(
            "embed.action".into(),
            &[config.actions + 1, d],
            g(&mut rng, (config.actions + 1) * d),
        )?;
        add(
            "embed.timestep".into(),
            &[config.max_timestep, d],
            g(&mut rng, config.max_timestep * d),
        )?;
        add("embed.ln.weight".into(), &[d], vec![1.0; d])?;
        add("embed.ln.bias".into(), &[d], vec![0.0; d])?;
        let h = config.mlp_ratio * d;
        // GPT-2 scales the residual projections by 1/sqrt(2·layers)
        let proj_std = 0.02 / (2.0 * config.layers as f32).sqrt();
        for l in 0..config.layers {
            let p = |s: &str| format!("block{l}.{s}");
            add(p("ln1.weight"), &[d], vec![1.0; d])?;
            add(p("ln1.bias"), &[d], vec![0.0; d])?;
            add(p("attn.qkv.weight"), &[d, 3 * d], g(&mut rng, 3 * d * d))?;
            add(p("attn.qkv.bias"), &[3 * d], vec![0.0; 3 * d])?;
            add(
                p("attn.proj.weight"),
                &[d, d],
                normal(&mut rng, d * d, proj_std),
            )?;
            add(p("attn.proj.bias"), &[d], vec![0.0; d])?;
            add(p("ln2.weight"), &[d], vec![1.0; d])?;
            add(p("ln2.bias"), &[d], vec![0.0; d])?;
            add(p("mlp.fc.weight"), &[d, h], g(&mut rng, d * h))?;
            add(p("mlp.fc.bias"), &[h], vec![0.0; h])?;
            add(
                p("mlp.proj.weight"),
                &[h, d],
                normal(&mut rng, h * d, proj_std),
            )?;
            add(p("mlp.proj.bias"), &[d], vec![0.0; d])?;
        }
        add("ln_f.weight".into(), &[d], vec![1.0; d])?;
        add("ln_f.bias".into(), &[d], vec![0.0; d])?;
        add(
            "head.weight".into(),
            &[d, config.actions],
            g(&mut rng, d * config.actions),
        )?;
        add(
            "head.bias".into(),
            &[config.actions],
            vec![0.0; config.actions],
        )?;
        Ok(Self {
            config,
            params,
            buffers,
            device: dev,
        })
    }

    fn p(&self, name: &str) -> &Tensor {
        self.params
            .get(name)
            .unwrap_or_else(|| panic!("parameter {name} is created by Model::new"))
            .as_tensor()
    }

    /// Trainable parameters by name (sorted).
    pub fn params(&self) -> &BTreeMap<String, Var> {
        &self.params
    }

    /// Batch-norm running statistics by name (sorted).
    pub fn running_stats(&self) -> &BTreeMap<String, Vec<f32>> {
        &self.buffers
    }

    /// Number of trainable values.
    pub fn n_params(&self) -> usize {
        self.params.values().map(|v| v.elem_count()).sum()
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    fn linear(&self, x: &Tensor, name: &str) -> Result<Tensor> {
        crate::dense::linear(
            x,
            self.p(&format!("{name}.weight")),
            self.p(&format!("{name}.bias")),
        )
    }

    fn dropout(&self, x: &Tensor, p: f32, mode: &mut Mode) -> Result<Tensor> {
        match mode.rng() {
            Some(rng) if p > 0.0 => {
                let m = dropout_mask(rng, x.elem_count(), p);
                x.mul(&Tensor::from_vec(m, x.shape(), x.device())?)
            }
            _ => Ok(x.clone()),
        }
    }

    /// Encodes `n` observations `[n, rows, columns, channels]` (channels-last) into state
    /// embeddings `[n, d]`. In training mode also returns each layer's batch statistics.
    pub fn encode(&self, states: &Tensor, mode: &mut Mode) -> Result<(Tensor, Vec<BatchStats>)> {
        encode_with(&self.config, &self.params, &self.buffers, states, mode)
    }

    /// The encoder's sizes, for the fused op.
    pub fn encoder_shape(&self) -> crate::encoder::EncoderShape {
        encoder_shape(&self.config)
    }

    /// Folds one training batch's statistics into the running averages (PyTorch's rule,
    /// unbiased variance).
    pub fn update_running_stats(&mut self, stats: &[BatchStats]) {
        fold_running_stats(self.config.batch_norm_momentum, &mut self.buffers, stats);
    }

    /// Action logits `[b, k, actions]` at the state tokens, from state embeddings
    /// `[b·k, d]` (padding slots may hold anything).
    pub fn logits(&self, emb: &Tensor, steps: &Steps, mode: &mut Mode) -> Result<Tensor> {
        let c = &self.config;
        let (b, k, d) = (steps.b, steps.k, c.d_model);
        let dev = &self.device;
        if k > c.context || emb.dims() != [b * k, d] {
            candle_core::bail!(
                "logits: {b}x{k} steps (context {}) with embeddings {:?}",
                c.context,
                emb.dims()
            );
        }
        let ts: Vec<u32> = steps
            .timestep
            .iter()
            .map(|t| (*t).min(c.max_timestep as u32 - 1))
            .collect();
        let time = self
            .p("embed.timestep")
            .index_select(&Tensor::from_vec(ts, b * k, dev)?, 0)?;
        let s = (emb + &time)?;
        let a = (self
            .p("embed.action")
            .index_select(&Tensor::from_vec(steps.action_in.clone(), b * k, dev)?, 0)?
            + &time)?;
        let mut tokens = Vec::with_capacity(3);
        if c.return_token {
            let rtg = Tensor::from_vec(steps.rtg.clone(), (b * k, 1), dev)?;
            tokens.push((self.linear(&rtg, "embed.rtg")? + &time)?);
        }
        let per_step = c.tokens_per_step();
        tokens.extend([s, a]);
        let t = per_step * k;
        let x = Tensor::stack(&tokens, 1)?.reshape((b, t, d))?;
        let x = layer_norm_rows(
            &x,
            self.p("embed.ln.weight"),
            self.p("embed.ln.bias"),
            LAYER_NORM_EPS,
        )?;
        let mut x = self.dropout(&x, c.dropout, mode)?;
        // causal attention that also skips padding keys (left padding)
        let valid: Vec<bool> = (0..b * t)
            .map(|i| steps.valid[(i / t) * k + (i % t) / per_step])
            .collect();
        let h = c.heads;
        for l in 0..c.layers {
            let p = |s: &str| format!("block{l}.{s}");
            let y = layer_norm_rows(
                &x,
                self.p(&p("ln1.weight")),
                self.p(&p("ln1.bias")),
                LAYER_NORM_EPS,
            )?;
            let qkv = self.linear(&y, &p("attn.qkv"))?;
            let drop = match mode.rng() {
                Some(rng) if c.dropout > 0.0 => Some(dropout_mask(rng, b * h * t * t, c.dropout)),
                _ => None,
            };
            let y = crate::dense::attention(&qkv, h, valid.clone(), drop)?;
            let y = self.dropout(&self.linear(&y, &p("attn.proj"))?, c.dropout, mode)?;
            x = (x + y)?;
            let y = layer_norm_rows(
                &x,
                self.p(&p("ln2.weight")),
                self.p(&p("ln2.bias")),
                LAYER_NORM_EPS,
            )?;
            let y = self.linear(
                &crate::dense::gelu(&self.linear(&y, &p("mlp.fc"))?)?,
                &p("mlp.proj"),
            )?;
            x = (x + self.dropout(&y, c.dropout, mode)?)?;
        }
        let x = layer_norm_rows(
            &x,
            self.p("ln_f.weight"),
            self.p("ln_f.bias"),
            LAYER_NORM_EPS,
        )?;
        let states = x
            .reshape((b, k, per_step, d))?
            .narrow(2, c.state_token(), 1)?
            .squeeze(2)?;
        self.linear(&states, "head")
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
        tensor_map(&self.params, &self.buffers)
    }

    /// Saves parameters and running statistics as safetensors, atomically.
    pub fn save(&self, path: &Path) -> std::result::Result<(), ModelError> {
        save_tensors(&self.params, &self.buffers, path)
    }

    /// A model of this configuration from named tensors (as [`Model::tensors`] gives);
    /// `file` names their source in errors.
    pub fn from_tensors(
        config: ModelConfig,
        map: std::collections::HashMap<String, Tensor>,
        file: &str,
    ) -> std::result::Result<Self, ModelError> {
        let mut m = Self::new(config, 0)?;
        fill_tensors(&m.params, &mut m.buffers, map, file)?;
        Ok(m)
    }

    /// Loads a checkpoint written by [`Model::save`] for this configuration; every tensor
    /// must be present with the expected shape.
    pub fn load(config: ModelConfig, path: &Path) -> std::result::Result<Self, ModelError> {
        let mut m = Self::new(config, 0)?;
        load_tensors(&m.params, &mut m.buffers, path)?;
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

/// Registers one parameter: name, shape, initial values.
pub(crate) type AddParam<'a> = dyn FnMut(String, &[usize], Vec<f32>) -> Result<()> + 'a;

/// Creates the encoder's parameters (`encoder.*`, PyTorch's default initialisation) and
/// batch-norm buffers; shared by the Decision Transformer and the Q / policy networks.
pub(crate) fn init_encoder(
    config: &ModelConfig,
    rng: &mut ChaCha20Rng,
    add: &mut AddParam,
    buffers: &mut BTreeMap<String, Vec<f32>>,
) -> Result<()> {
    let (k, mut cin) = (config.kernel, config.grid[0]);
    for (i, &o) in config.conv_channels.iter().enumerate() {
        let fan_in = (k * k * cin) as f32;
        add(
            format!("encoder.conv{i}.weight"),
            &[k, k, cin, o],
            uniform(rng, k * k * cin * o, 1.0 / fan_in.sqrt()),
        )?;
        add(format!("encoder.bn{i}.weight"), &[o], vec![1.0; o])?;
        add(format!("encoder.bn{i}.bias"), &[o], vec![0.0; o])?;
        buffers.insert(format!("encoder.bn{i}.running_mean"), vec![0.0; o]);
        buffers.insert(format!("encoder.bn{i}.running_var"), vec![1.0; o]);
        cin = o;
    }
    let (fh, fw, fc) = config.feature_map();
    let (flat, d) = (fh * fw * fc, config.d_model);
    let b = 1.0 / (flat as f32).sqrt();
    add(
        "encoder.proj.weight".into(),
        &[flat, d],
        uniform(rng, flat * d, b),
    )?;
    add("encoder.proj.bias".into(), &[d], uniform(rng, d, b))?;
    Ok(())
}

/// The encoder's forward pass over parameters named `encoder.*` (see [`Model::encode`]).
pub(crate) fn encode_with(
    config: &ModelConfig,
    params: &BTreeMap<String, Var>,
    buffers: &BTreeMap<String, Vec<f32>>,
    states: &Tensor,
    mode: &mut Mode,
) -> Result<(Tensor, Vec<BatchStats>)> {
    let c = config;
    let p = |name: &str| params[name].as_tensor();
    let n = states.dims()[0];
    let mut modes = Vec::new();
    let mut parts = Vec::new();
    for (i, &o) in c.conv_channels.iter().enumerate() {
        modes.push(match mode.rng() {
            Some(rng) => BatchNormMode::Train {
                keep: dropout_mask(rng, n * o, c.spatial_dropout),
            },
            None => BatchNormMode::Eval {
                mean: buffers[&format!("encoder.bn{i}.running_mean")].clone(),
                var: buffers[&format!("encoder.bn{i}.running_var")].clone(),
            },
        });
        for name in ["conv{i}.weight", "bn{i}.weight", "bn{i}.bias"] {
            parts.push(
                p(&format!("encoder.{}", name.replace("{i}", &i.to_string()))).flatten_all()?,
            );
        }
    }
    for name in ["encoder.proj.weight", "encoder.proj.bias"] {
        parts.push(p(name).flatten_all()?);
    }
    let packed = Tensor::cat(&parts, 0)?;
    crate::encoder::encode(states, &packed, &encoder_shape(c), modes)
}

/// The encoder's sizes, for the fused op.
pub(crate) fn encoder_shape(c: &ModelConfig) -> crate::encoder::EncoderShape {
    crate::encoder::EncoderShape {
        input: (c.grid[1], c.grid[2], c.grid[0]),
        channels: c.conv_channels.clone(),
        kernel: c.kernel,
        stride: c.stride,
        padding: c.padding,
        d: c.d_model,
        eps: c.batch_norm_eps,
    }
}

/// Folds one training batch's statistics into the running averages (PyTorch's rule,
/// unbiased variance).
pub(crate) fn fold_running_stats(
    momentum: f32,
    buffers: &mut BTreeMap<String, Vec<f32>>,
    stats: &[BatchStats],
) {
    let m = momentum;
    for (i, s) in stats.iter().enumerate() {
        let unbias = if s.rows > 1 {
            s.rows as f32 / (s.rows - 1) as f32
        } else {
            1.0
        };
        let rm = buffers
            .get_mut(&format!("encoder.bn{i}.running_mean"))
            .expect("buffer");
        for (r, v) in rm.iter_mut().zip(&s.mean) {
            *r = (1.0 - m) * *r + m * v;
        }
        let rv = buffers
            .get_mut(&format!("encoder.bn{i}.running_var"))
            .expect("buffer");
        for (r, v) in rv.iter_mut().zip(&s.var) {
            *r = (1.0 - m) * *r + m * v * unbias;
        }
    }
}

/// Saves parameters and buffers as safetensors, atomically.
pub(crate) fn save_tensors(
    params: &BTreeMap<String, Var>,
    buffers: &BTreeMap<String, Vec<f32>>,
    path: &Path,
) -> std::result::Result<(), ModelError> {
    let map = tensor_map(params, buffers)?;
    crate::sealed::save(&map, path).map_err(|message| ModelError::Checkpoint {
        file: path.display().to_string(),
        message,
    })
}

/// Parameters and buffers as one map of tensors (what a safetensors file holds).
pub(crate) fn tensor_map(
    params: &BTreeMap<String, Var>,
    buffers: &BTreeMap<String, Vec<f32>>,
) -> Result<std::collections::HashMap<String, Tensor>> {
    let mut map: std::collections::HashMap<String, Tensor> = params
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
        .collect();
    for (k, v) in buffers {
        map.insert(
            k.clone(),
            Tensor::from_vec(v.clone(), v.len(), &Device::Cpu)?,
        );
    }
    Ok(map)
}

/// Fills `params` and `buffers` from a checkpoint written by [`save_tensors`]; every
/// tensor must be present with the expected shape, and no other.
pub(crate) fn load_tensors(
    params: &BTreeMap<String, Var>,
    buffers: &mut BTreeMap<String, Vec<f32>>,
    path: &Path,
) -> std::result::Result<(), ModelError> {
    let file = path.display().to_string();
    let map = crate::sealed::load(path).map_err(|message| ModelError::Checkpoint {
        file: file.clone(),
        message,
    })?;
    fill_tensors(params, buffers, map, &file)
}

/// Fills `params` and `buffers` from a map of tensors read from `file` (for errors).
pub(crate) fn fill_tensors(
    params: &BTreeMap<String, Var>,
    buffers: &mut BTreeMap<String, Vec<f32>>,
    mut map: std::collections::HashMap<String, Tensor>,
    file: &str,
) -> std::result::Result<(), ModelError> {
    let err = |message: String| ModelError::Checkpoint {
        file: file.to_string(),
        message,
    };
    for (name, var) in params {
        let t = map
            .remove(name)
            .ok_or_else(|| err(format!("tensor {name} is missing")))?;
        if t.dims() != var.dims() || t.dtype() != DType::F32 {
            return Err(err(format!("tensor {name} is {:?} {:?}, expected f32 {:?} (was it saved with another model config?)", t.dtype(), t.dims(), var.dims())));
        }
        var.set(&t)?;
    }
    for (name, buf) in buffers.iter_mut() {
        let t = map
            .remove(name)
            .ok_or_else(|| err(format!("tensor {name} is missing")))?;
        if t.dims() != [buf.len()] {
            return Err(err(format!(
                "tensor {name} is {:?}, expected [{}]",
                t.dims(),
                buf.len()
            )));
        }
        *buf = t.to_vec1()?;
    }
    if let Some(extra) = map.keys().next() {
        return Err(err(format!(
            "unexpected tensor {extra} (saved with another model config?)"
        )));
    }
    Ok(())
}

/// Masked, weighted cross-entropy (eqs. 6 and 7): −Σ w_t log p(a_t) / M over the valid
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
/// at valid slots), weighted per slot and divided by the number of valid slots as eq. 7:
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

/// Action probabilities and entropies (nats, eq. 8) of logits `[.., actions]`, in f64.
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

/// Probabilities (f64) and entropy (nats, eq. 8) of one vector of logits.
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
