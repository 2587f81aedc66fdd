//! The value-based baselines' network: the paper's CNN encoder (the same layers as the
//! Decision Transformer's) under a two-layer MLP with one output per meta-action. CQL uses
//! it as a Q-function; SAC as its twin critics (Q-values) and its actor (logits).
//!
//! [`ActionNet`] trains with candle's autograd; [`FrozenActionNet`] is the raw
//! evaluation-mode forward pass used for targets, roll-outs and playing, and also carries
//! Polyak-averaged target weights.

use crate::config::ModelError;
use crate::layers::{values, FrozenEncoder, Linear, StateEncoder, Visit};
use crate::model::{argmax, sample_index};
use crate::norm::BatchStats;
use crate::tensors::{fill_tensors, load_tensors, save_tensors, tensor_map};
use crate::{Mode, ModelConfig};
use candle_core::{Device, Result, Tensor, Var};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// Sizes of an [`ActionNet`]. The encoder fields default to the paper's encoder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActionNetConfig {
    /// Observation shape [channels, rows, columns].
    pub grid: [usize; 3],
    pub conv_channels: Vec<usize>,
    pub kernel: usize,
    pub stride: usize,
    pub padding: usize,
    /// Spatial dropout after each convolution block (0 by default: dropout in bootstrapped
    /// targets only adds noise; CleanRL and d3rlpy use none).
    pub spatial_dropout: f32,
    pub batch_norm_eps: f32,
    pub batch_norm_momentum: f32,
    /// Size of the state embedding (the encoder's output).
    pub embedding: usize,
    /// Hidden units of the MLP head.
    pub hidden: usize,
    pub actions: usize,
}

impl Default for ActionNetConfig {
    fn default() -> Self {
        let m = ModelConfig::default();
        Self {
            grid: m.grid,
            conv_channels: m.conv_channels,
            kernel: m.kernel,
            stride: m.stride,
            padding: m.padding,
            spatial_dropout: 0.0,
            batch_norm_eps: m.batch_norm_eps,
            batch_norm_momentum: m.batch_norm_momentum,
            embedding: m.d_model,
            hidden: 256,
            actions: m.actions,
        }
    }
}

impl ActionNetConfig {
    /// The encoder's part, in the form the shared encoder code takes.
    fn encoder(&self) -> ModelConfig {
        ModelConfig {
            grid: self.grid,
            conv_channels: self.conv_channels.clone(),
            kernel: self.kernel,
            stride: self.stride,
            padding: self.padding,
            spatial_dropout: self.spatial_dropout,
            batch_norm_eps: self.batch_norm_eps,
            batch_norm_momentum: self.batch_norm_momentum,
            d_model: self.embedding,
            actions: self.actions,
            ..ModelConfig::default()
        }
    }

    /// Checks every size, naming the first bad field.
    pub fn validate(&self) -> std::result::Result<(), ModelError> {
        if self.hidden == 0 || self.hidden > 4096 {
            return Err(ModelError::Config {
                field: "hidden",
                message: format!("{}: expected 1 to 4096", self.hidden),
            });
        }
        self.encoder().validate()
    }
}

/// The MLP on the state embedding (`head.*`): `head.fc` to `hidden` units, ReLU, and
/// `head.out` with one output per action.
#[derive(Clone)]
pub struct ActionHead<P> {
    pub fc: Linear<P>,
    pub out: Linear<P>,
}

impl<P> ActionHead<P> {
    pub fn map<Q>(&self, f: &mut Visit<P, Q>) -> Result<ActionHead<Q>> {
        Ok(ActionHead {
            fc: self.fc.map("head.fc", f)?,
            out: self.out.map("head.out", f)?,
        })
    }
}

impl ActionHead<Var> {
    fn forward(&self, emb: &Tensor) -> Result<Tensor> {
        self.out.forward(&self.fc.forward(emb)?.relu()?)
    }
}

impl ActionHead<Vec<f32>> {
    fn forward(&self, emb: &[f32]) -> Vec<f32> {
        let mut h = self.fc.forward(emb);
        h.iter_mut().for_each(|v| *v = v.max(0.0));
        self.out.forward(&h)
    }
}

/// Encoder + MLP with one output per action, trainable.
#[derive(Clone)]
pub struct ActionNet {
    pub config: ActionNetConfig,
    /// The encoder's sizes, as the shared encoder code takes them.
    encoder_config: ModelConfig,
    encoder: StateEncoder<Var>,
    head: ActionHead<Var>,
    /// The same `Var`s by checkpoint name, sorted: what the optimizer steps through and a
    /// checkpoint holds.
    params: BTreeMap<String, Var>,
}

impl ActionNet {
    /// A freshly initialised network (PyTorch's default initialisation), from `seed`: the
    /// encoder's values are drawn first, then `head.fc`'s and `head.out`'s.
    pub fn new(config: ActionNetConfig, seed: u64) -> std::result::Result<Self, ModelError> {
        config.validate()?;
        let encoder_config = config.encoder();
        let mut rng = ChaCha20Rng::seed_from_u64(seed);
        let encoder = StateEncoder::init(&encoder_config, &mut rng)?;
        let head = ActionHead {
            fc: Linear::uniform(&mut rng, config.embedding, config.hidden)?,
            out: Linear::uniform(&mut rng, config.hidden, config.actions)?,
        };
        let mut params = BTreeMap::new();
        let mut index = |name: String, v: &Var| -> Result<()> {
            let twice = params.insert(name.clone(), v.clone()).is_some();
            assert!(!twice, "two parameters are named {name}");
            Ok(())
        };
        encoder.map(&mut index)?;
        head.map(&mut index)?;
        Ok(Self {
            config,
            encoder_config,
            encoder,
            head,
            params,
        })
    }

    /// Trainable parameters by name (sorted).
    pub fn params(&self) -> &BTreeMap<String, Var> {
        &self.params
    }

    /// Outputs `[n, actions]` of `n` channels-last observations `[n, H, W, C]`, with the
    /// batch statistics in training mode.
    pub fn forward(&self, states: &Tensor, mode: &mut Mode) -> Result<(Tensor, Vec<BatchStats>)> {
        let (emb, stats) = self.encoder.forward(&self.encoder_config, states, mode)?;
        Ok((self.head.forward(&emb)?, stats))
    }

    /// Folds a training batch's statistics into the batch-norm running averages.
    pub fn update_running_stats(&mut self, stats: &[BatchStats]) {
        self.encoder
            .update_running_stats(&self.encoder_config, stats);
    }

    /// The evaluation-mode copy of the current weights.
    pub fn frozen(&self) -> Result<FrozenActionNet> {
        Ok(FrozenActionNet::new(
            &self.config,
            self.encoder.map(&mut |_, v| values(v))?,
            self.head.map(&mut |_, v| values(v))?,
        ))
    }

    /// Saves weights and batch-norm statistics as safetensors, atomically.
    pub fn save(&self, path: &Path) -> std::result::Result<(), ModelError> {
        save_tensors(&self.params, &self.encoder.running_stats(), path)
    }

    /// Weights and batch-norm statistics as named tensors (for checkpoints).
    pub fn tensors(&self) -> Result<std::collections::HashMap<String, Tensor>> {
        tensor_map(&self.params, &self.encoder.running_stats())
    }

    /// A network of this configuration from [`ActionNet::tensors`] read from `file`.
    pub fn from_tensors(
        config: ActionNetConfig,
        map: std::collections::HashMap<String, Tensor>,
        file: &str,
    ) -> std::result::Result<Self, ModelError> {
        let mut m = Self::new(config, 0)?;
        fill_tensors(&m.params, m.encoder.running_stats_mut(), map, file)?;
        Ok(m)
    }

    /// Loads a checkpoint written by [`ActionNet::save`] for this configuration.
    pub fn load(config: ActionNetConfig, path: &Path) -> std::result::Result<Self, ModelError> {
        let mut m = Self::new(config, 0)?;
        load_tensors(&m.params, m.encoder.running_stats_mut(), path)?;
        Ok(m)
    }
}

/// An [`ActionNet`]'s weights frozen for the raw evaluation-mode forward pass.
#[derive(Clone)]
pub struct FrozenActionNet {
    pub config: ActionNetConfig,
    encoder_config: ModelConfig,
    /// The encoder's weights one by one (what tracking mixes) …
    weights: StateEncoder<Vec<f32>>,
    /// … and packed (what the forward pass reads).
    encoder: FrozenEncoder,
    head: ActionHead<Vec<f32>>,
}

impl FrozenActionNet {
    fn new(
        config: &ActionNetConfig,
        weights: StateEncoder<Vec<f32>>,
        head: ActionHead<Vec<f32>>,
    ) -> Self {
        let encoder_config = config.encoder();
        Self {
            encoder: weights.pack(&encoder_config),
            config: config.clone(),
            encoder_config,
            weights,
            head,
        }
    }

    /// Outputs `[n, actions]` (row-major) of channels-last observations `[n, H, W, C]`.
    pub fn forward(&self, hwc: &[f32]) -> Result<Vec<f32>> {
        Ok(self.head.forward(&self.encoder.embed(hwc)?))
    }

    /// Polyak averaging towards `online`: θ ← τ·θ_online + (1 − τ)·θ (τ = 1: a copy),
    /// weights and batch-norm statistics alike.
    pub fn track(&mut self, online: &ActionNet, tau: f32) -> Result<()> {
        let mix = |dst: &[f32], src: &[f32]| -> Vec<f32> {
            dst.iter()
                .zip(src)
                .map(|(d, s)| tau * s + (1.0 - tau) * *d)
                .collect()
        };
        let mut towards = |name: String, old: &Vec<f32>| -> Result<Vec<f32>> {
            Ok(mix(old, &values(&online.params[&name])?))
        };
        self.weights = self.weights.map(&mut towards)?;
        self.head = self.head.map(&mut towards)?;
        for ((_, dst), (_, src)) in self
            .weights
            .running_stats_mut()
            .into_iter()
            .zip(online.encoder.running_stats())
        {
            *dst = mix(dst, src);
        }
        self.encoder = self.weights.pack(&self.encoder_config);
        Ok(())
    }

    /// The weights as an [`ActionNet`] (to checkpoint a target network).
    pub fn to_net(&self) -> std::result::Result<ActionNet, ModelError> {
        let mut net = ActionNet::new(self.config.clone(), 0)?;
        let mut mine = BTreeMap::new();
        let mut index = |name: String, v: &Vec<f32>| -> Result<()> {
            mine.insert(name, v.clone());
            Ok(())
        };
        self.weights.map(&mut index)?;
        self.head.map(&mut index)?;
        for (k, v) in &net.params {
            v.set(&Tensor::from_vec(mine[k].clone(), v.dims(), &Device::Cpu)?)?;
        }
        for ((_, dst), (_, src)) in net
            .encoder
            .running_stats_mut()
            .into_iter()
            .zip(self.weights.running_stats())
        {
            *dst = src.clone();
        }
        Ok(net)
    }
}

/// What an [`ActionNet`]'s outputs are, for playing it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outputs {
    /// Q-values: play the best action (CQL). No action distribution, so no entropy.
    Values,
    /// Logits of a policy (SAC's actor): play the most likely action, or sample it;
    /// the entropy of the distribution is reported.
    Logits { sample: bool },
}

/// Builds players of a frozen [`ActionNet`], one per thread.
pub struct ActionNetPolicyFactory {
    name: String,
    net: std::sync::Arc<FrozenActionNet>,
    outputs: Outputs,
}

impl ActionNetPolicyFactory {
    pub fn new(name: String, net: &ActionNet, outputs: Outputs) -> Result<Self> {
        let grid = uwdt_sim::observation::OccupancyGrid::new(Default::default()).shape();
        if net.config.grid != grid || net.config.actions != uwdt_sim::MetaAction::ALL.len() {
            candle_core::bail!(
                "the network takes {:?} grids and {} actions; the simulator gives {grid:?} and {}",
                net.config.grid,
                net.config.actions,
                uwdt_sim::MetaAction::ALL.len()
            );
        }
        Ok(Self {
            name,
            net: std::sync::Arc::new(net.frozen()?),
            outputs,
        })
    }
}

impl uwdt_policy::PolicyFactory for ActionNetPolicyFactory {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn build(&self) -> Box<dyn uwdt_policy::Policy> {
        Box::new(ActionNetPolicy {
            net: self.net.clone(),
            outputs: self.outputs,
            rng: ChaCha20Rng::seed_from_u64(0),
        })
    }
}

struct ActionNetPolicy {
    net: std::sync::Arc<FrozenActionNet>,
    outputs: Outputs,
    rng: ChaCha20Rng,
}

impl uwdt_policy::Policy for ActionNetPolicy {
    fn begin_episode(&mut self, seed: u64) {
        self.rng = ChaCha20Rng::seed_from_u64(seed ^ 0xAC70_12E7);
    }

    fn observation(&self) -> uwdt_sim::ObservationKind {
        uwdt_sim::ObservationKind::Grid
    }

    fn decide(
        &mut self,
        _world: &uwdt_sim::World,
        observation: Option<&uwdt_sim::Observation>,
    ) -> uwdt_policy::Decision {
        let obs = observation.expect("the runner computes the grid this policy asks for");
        // the factory checked the shapes: the forward pass cannot fail
        self.decide_observation(obs)
            .expect("action network forward pass")
    }

    /// `None` if the observation is not a grid of the network's shape.
    fn decide_observation(
        &mut self,
        observation: &uwdt_sim::Observation,
    ) -> Option<uwdt_policy::Decision> {
        let [c, h, w] = self.net.config.grid;
        if observation.data.len() != c * h * w {
            return None;
        }
        let mut hwc = vec![0f32; observation.data.len()];
        crate::encoder::to_channels_last(&observation.data, c, h * w, &mut hwc);
        let out = self.net.forward(&hwc).ok()?;
        let (a, entropy, probabilities) = match self.outputs {
            Outputs::Values => (argmax(&out), None, None),
            Outputs::Logits { sample } => {
                let (p, h) = crate::model::softmax_entropy(&out);
                let a = if sample {
                    sample_index(&p, self.rng.gen())
                } else {
                    argmax(&out)
                };
                (a, Some(h), p.as_slice().try_into().ok())
            }
        };
        Some(uwdt_policy::Decision {
            action: uwdt_sim::MetaAction::from_id(a)?,
            entropy,
            probabilities,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> ActionNetConfig {
        ActionNetConfig {
            grid: [4, 12, 10],
            conv_channels: vec![8, 16],
            hidden: 16,
            ..ActionNetConfig::default()
        }
    }

    fn states(n: usize, seed: u64) -> Vec<f32> {
        let mut r = ChaCha20Rng::seed_from_u64(seed);
        (0..n * 4 * 12 * 10)
            .map(|_| r.gen_range(-1.0..1.0))
            .collect()
    }

    #[test]
    fn the_frozen_forward_pass_equals_the_trainable_one_and_every_weight_learns() {
        let mut net = ActionNet::new(small(), 1).unwrap();
        let xs = states(5, 2);
        let x = Tensor::from_vec(xs.clone(), (5, 12, 10, 4), &Device::Cpu).unwrap();
        let mut rng = ChaCha20Rng::seed_from_u64(3);
        let (q, st) = net.forward(&x, &mut Mode::Train(&mut rng)).unwrap();
        let g = q.sqr().unwrap().sum_all().unwrap().backward().unwrap();
        for (name, v) in net.params() {
            let s: f32 = g
                .get(v.as_tensor())
                .unwrap_or_else(|| panic!("{name} has no gradient"))
                .abs()
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar()
                .unwrap();
            assert!(s > 0.0, "{name}");
        }
        net.update_running_stats(&st);
        let (q, _) = net.forward(&x, &mut Mode::Eval).unwrap();
        let want: Vec<f32> = q.flatten_all().unwrap().to_vec1().unwrap();
        let got = net.frozen().unwrap().forward(&xs).unwrap();
        assert_eq!(got.len(), 25);
        for (a, b) in got.iter().zip(&want) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
    }

    #[test]
    fn checkpoint_names_are_those_networks_were_saved_with() {
        let net = ActionNet::new(small(), 0).unwrap();
        let mut names: Vec<String> = net.tensors().unwrap().into_keys().collect();
        names.sort();
        let mut want: Vec<String> = ["head.fc", "head.out", "encoder.proj"]
            .iter()
            .flat_map(|l| [format!("{l}.weight"), format!("{l}.bias")])
            .collect();
        for i in 0..2 {
            want.push(format!("encoder.conv{i}.weight"));
            for part in ["weight", "bias", "running_mean", "running_var"] {
                want.push(format!("encoder.bn{i}.{part}"));
            }
        }
        want.sort();
        assert_eq!(names, want);
    }

    #[test]
    fn tracking_interpolates_and_a_full_step_copies() {
        let a = ActionNet::new(small(), 1).unwrap();
        let b = ActionNet::new(small(), 2).unwrap();
        let xs = states(3, 4);
        let mut t = a.frozen().unwrap();
        t.track(&b, 1.0).unwrap();
        assert_eq!(
            t.forward(&xs).unwrap(),
            b.frozen().unwrap().forward(&xs).unwrap()
        );
        let mut h = a.frozen().unwrap();
        h.track(&b, 0.5).unwrap();
        let (fa, fb) = (a.frozen().unwrap(), b.frozen().unwrap());
        let (pa, pb) = (&fa.head.out.bias, &fb.head.out.bias);
        for ((m, x), y) in h.head.out.bias.iter().zip(pa).zip(pb) {
            assert!((m - 0.5 * (x + y)).abs() < 1e-6);
        }
        let back = h.to_net().unwrap().frozen().unwrap();
        assert_eq!(back.forward(&xs).unwrap(), h.forward(&xs).unwrap());
    }

    #[test]
    fn save_then_load_is_identical_and_bad_sizes_are_named() {
        let net = ActionNet::new(small(), 5).unwrap();
        let dir = std::env::temp_dir().join(format!("uwdt-qnet-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("q.safetensors");
        net.save(&f).unwrap();
        let back = ActionNet::load(small(), &f).unwrap();
        let xs = states(2, 6);
        assert_eq!(
            back.frozen().unwrap().forward(&xs).unwrap(),
            net.frozen().unwrap().forward(&xs).unwrap()
        );
        let other = ActionNetConfig {
            hidden: 8,
            ..small()
        };
        let e = ActionNet::load(other, &f).err().unwrap().to_string();
        assert!(e.contains("head.fc") && e.contains("q.safetensors"), "{e}");
        let bad = ActionNetConfig {
            hidden: 0,
            ..small()
        };
        assert!(ActionNet::new(bad, 0)
            .err()
            .unwrap()
            .to_string()
            .contains("hidden"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
