//! # uwdt-nn — neural-network building blocks on candle
//!
//! candle 0.11's CPU `conv2d` is the bottleneck of the paper's CNN encoder (forward and,
//! above all, backward) and its backward fails for the paper's 50 × 41 grid
//! (`docs/performance.md`, "candle 0.11.1 as found"). So the encoder runs channels-last with two custom ops of
//! our own: [`conv::conv2d`] (im2col + one large gemm per layer, and its backward) and
//! [`norm::bn_relu_dropout`] (batch norm, ReLU and spatial dropout fused, and its
//! backward), each checked against a direct implementation and finite differences.

pub mod conv;
pub mod dense;
pub mod encoder;
pub mod infer;
pub mod norm;

pub use conv::conv2d;
pub use norm::{bn_relu_dropout, layer_norm, log_softmax, softmax, BatchNormMode, BatchStats};

pub mod model;
pub use model::{ActionToken, Mode, Model, ModelConfig, ModelError, Steps};
pub mod policy;
pub mod qnet;
pub mod sealed;
pub use policy::{DtPolicy, DtPolicyFactory, PlaySettings};
pub use qnet::{ActionNet, ActionNetConfig, ActionNetPolicyFactory, FrozenActionNet, Outputs};
