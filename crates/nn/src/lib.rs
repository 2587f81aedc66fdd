//! # uwdt-nn — neural-network building blocks on candle
//!
//! candle 0.11's CPU `conv2d` is the bottleneck of the paper's CNN encoder (forward and,
//! above all, backward) and its backward fails for the paper's 50 × 41 grid
//! (`docs/performance.md`, "candle 0.11.1 as found"). So the encoder runs channels-last with two custom ops of
//! our own: [`conv::conv2d`] (im2col + one large gemm per layer, and its backward) and
//! [`norm::bn_relu_dropout`] (batch norm, ReLU and spatial dropout fused, and its
//! backward), each checked against a direct implementation and finite differences.
//!
//! Above those kernels (`conv`, `norm`, `encoder`, `dense`): `layers` (the typed parts both
//! networks are built from — linear, LayerNorm, the state encoder — each with its
//! checkpoint names, initialisation and forward passes), `model` (the Decision Transformer
//! from those parts), `infer` (the same parts on raw slices, for playing), `qnet` (the
//! value-based baselines' network). `timing` holds the benchmark harnesses `uwdt bench` runs.

// the kernels
pub mod conv;
pub mod dense;
pub mod encoder;
pub mod norm;

pub use conv::conv2d;
pub use norm::{bn_relu_dropout, layer_norm, log_softmax, softmax, BatchNormMode, BatchStats};

// the networks
pub mod config;
pub mod infer;
pub mod layers;
pub mod model;
pub use model::{ActionToken, Mode, Model, ModelConfig, ModelError, Steps};
pub mod policy;
pub mod qnet;
pub mod sealed;
mod tensors;
pub mod timing;
pub use policy::{DtPolicy, DtPolicyFactory, EnsembleFactory, PlaySettings};
pub use qnet::{ActionNet, ActionNetConfig, ActionNetPolicyFactory, FrozenActionNet, Outputs};
