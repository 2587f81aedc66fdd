//! The network's sizes ([`ModelConfig`], the paper's by default) and their validation:
//! every size bounded before anything is allocated from it, and the error a network's
//! configuration or checkpoint is refused with.

use serde::{Deserialize, Serialize};

/// A configuration the network cannot be built from, or a checkpoint it cannot load.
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
        for (field, v) in [("kernel", self.kernel), ("stride", self.stride)] {
            if v == 0 {
                return bad(field, "must be at least 1");
            }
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
        if !(self.batch_norm_eps > 0.0 && self.batch_norm_eps.is_finite()) {
            return bad("batch_norm_eps", "must be a finite number > 0");
        }
        if !(0.0..=1.0).contains(&self.batch_norm_momentum) {
            return bad("batch_norm_momentum", "must be in [0, 1]");
        }
        for (field, v) in [
            ("d_model", self.d_model),
            ("heads", self.heads),
            ("context", self.context),
            ("layers", self.layers),
            ("mlp_ratio", self.mlp_ratio),
            ("max_timestep", self.max_timestep),
        ] {
            if v == 0 {
                return bad(field, "must be at least 1");
            }
        }
        if !self.d_model.is_multiple_of(self.heads) {
            return bad(
                "heads",
                "must divide d_model (each head takes d_model / heads dimensions)",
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

    /// Feature-map size after the convolutions: (rows, columns, channels).
    pub fn feature_map(&self) -> (usize, usize, usize) {
        let (mut h, mut w) = (self.grid[1], self.grid[2]);
        for _ in &self.conv_channels {
            h = (h + 2 * self.padding - self.kernel) / self.stride + 1;
            w = (w + 2 * self.padding - self.kernel) / self.stride + 1;
        }
        (h, w, *self.conv_channels.last().expect("validated"))
    }
}
