//! The decision path: the network's evaluation-mode forward pass on raw slices, without
//! candle's autograd or tensor bookkeeping (a decision runs a few dozen small kernels; as
//! candle ops their overhead was most of the time). Same kernels as training (`encoder`,
//! `dense`), checked equal to [`Model`]'s forward pass (tests below).

use crate::dense::{attention_fwd, gelu_vec, layer_norm_fwd, linear_rows};
use crate::encoder::{embed_eval, EncoderShape};
use crate::{Model, ModelConfig, Steps};
use candle_core::Result;
use std::collections::BTreeMap;

/// The encoder's weights packed for the raw evaluation-mode forward pass.
#[derive(Clone)]
pub struct FrozenEncoder {
    shape: EncoderShape,
    packed: Vec<f32>,
    running: Vec<(Vec<f32>, Vec<f32>)>,
}

impl FrozenEncoder {
    /// From flattened parameters `encoder.*` and the batch-norm buffers.
    pub(crate) fn new(
        config: &ModelConfig,
        p: &BTreeMap<String, Vec<f32>>,
        buffers: &BTreeMap<String, Vec<f32>>,
    ) -> Self {
        let mut packed = Vec::new();
        for i in 0..config.conv_channels.len() {
            for s in ["conv", "bn", "bn"]
                .iter()
                .zip(["weight", "weight", "bias"])
            {
                packed.extend_from_slice(&p[&format!("encoder.{}{i}.{}", s.0, s.1)]);
            }
        }
        packed.extend_from_slice(&p["encoder.proj.weight"]);
        packed.extend_from_slice(&p["encoder.proj.bias"]);
        let running = (0..config.conv_channels.len())
            .map(|i| {
                (
                    buffers[&format!("encoder.bn{i}.running_mean")].clone(),
                    buffers[&format!("encoder.bn{i}.running_var")].clone(),
                )
            })
            .collect();
        Self {
            shape: crate::model::encoder_shape(config),
            packed,
            running,
        }
    }

    /// State embeddings `[n, d]` of channels-last observations `[n, H, W, C]`.
    pub fn embed(&self, hwc: &[f32]) -> Result<Vec<f32>> {
        embed_eval(hwc, &self.packed, &self.shape, &self.running)
    }
}

/// Every parameter of a map, flattened.
pub(crate) fn flatten(
    params: &BTreeMap<String, candle_core::Var>,
) -> Result<BTreeMap<String, Vec<f32>>> {
    params
        .iter()
        .map(|(k, v)| Ok((k.clone(), v.as_tensor().flatten_all()?.to_vec1::<f32>()?)))
        .collect()
}

/// A frozen copy of a model's weights for playing.
pub struct Inference {
    pub config: ModelConfig,
    encoder: FrozenEncoder,
    p: BTreeMap<String, Vec<f32>>,
}

impl Inference {
    pub fn new(model: &Model) -> Result<Self> {
        let config = model.config.clone();
        let p = flatten(model.params())?;
        Ok(Self {
            encoder: FrozenEncoder::new(&config, &p, model.running_stats()),
            config,
            p,
        })
    }

    /// State embeddings `[n, d]` of channels-last observations `[n, H, W, C]`.
    pub fn embed(&self, hwc: &[f32]) -> Result<Vec<f32>> {
        self.encoder.embed(hwc)
    }

    fn w(&self, name: &str) -> &[f32] {
        &self.p[name]
    }

    fn linear(&self, x: &[f32], name: &str, i: usize) -> Vec<f32> {
        let b = self.w(&format!("{name}.bias"));
        linear_rows(x, self.w(&format!("{name}.weight")), b, i, b.len())
    }

    fn ln(&self, x: &[f32], name: &str) -> Vec<f32> {
        let d = self.config.d_model;
        layer_norm_fwd(
            x,
            self.w(&format!("{name}.weight")),
            self.w(&format!("{name}.bias")),
            d,
            crate::model::LAYER_NORM_EPS,
        )
        .0
    }

    /// Action logits at the last slot of one window (`steps.b` = 1, every slot valid),
    /// from its state embeddings `[k, d]`.
    pub fn last_logits(&self, emb: &[f32], steps: &Steps) -> Result<Vec<f32>> {
        let c = &self.config;
        let (k, d) = (steps.k, c.d_model);
        if steps.b != 1
            || k == 0
            || k > c.context
            || emb.len() != k * d
            || steps.valid.iter().any(|v| !v)
        {
            candle_core::bail!(
                "last_logits: one full window of at most {} steps, got {}x{k} with {} values",
                c.context,
                steps.b,
                emb.len()
            );
        }
        let (n, st) = (c.tokens_per_step(), c.state_token());
        let t = n * k;
        let (time, act) = (self.w("embed.timestep"), self.w("embed.action"));
        let mut x = vec![0f32; t * d];
        for s in 0..k {
            let ts = (steps.timestep[s] as usize).min(c.max_timestep - 1);
            let te = &time[ts * d..(ts + 1) * d];
            let a = steps.action_in[s] as usize;
            if c.return_token {
                let (rw, rb) = (self.w("embed.rtg.weight"), self.w("embed.rtg.bias"));
                for j in 0..d {
                    x[(n * s) * d + j] = steps.rtg[s] * rw[j] + rb[j] + te[j];
                }
            }
            for j in 0..d {
                x[(n * s + st) * d + j] = emb[s * d + j] + te[j];
                x[(n * s + st + 1) * d + j] = act[a * d + j] + te[j];
            }
        }
        let mut x = self.ln(&x, "embed.ln");
        let valid = vec![true; t];
        for l in 0..c.layers {
            let p = |s: &str| format!("block{l}.{s}");
            let y = self.ln(&x, &p("ln1"));
            let qkv = self.linear(&y, &p("attn.qkv"), d);
            let (att, _) = attention_fwd(&qkv, 1, t, d, c.heads, &valid, None);
            let y = self.linear(&att, &p("attn.proj"), d);
            x.iter_mut().zip(&y).for_each(|(a, b)| *a += b);
            let y = self.ln(&x, &p("ln2"));
            let h = gelu_vec(&self.linear(&y, &p("mlp.fc"), d));
            let y = self.linear(&h, &p("mlp.proj"), c.mlp_ratio * d);
            x.iter_mut().zip(&y).for_each(|(a, b)| *a += b);
        }
        let last = &x[(t - n + st) * d..(t - n + st + 1) * d];
        let last = layer_norm_fwd(
            last,
            self.w("ln_f.weight"),
            self.w("ln_f.bias"),
            d,
            crate::model::LAYER_NORM_EPS,
        )
        .0;
        Ok(self.linear(&last, "head", d))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Mode;
    use candle_core::{Device, Tensor};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha20Rng;

    #[test]
    fn the_decision_path_equals_the_models_forward_pass() {
        for return_token in [true, false] {
            decision_path_matches(ModelConfig {
                grid: [4, 12, 10],
                conv_channels: vec![8, 16],
                context: 6,
                heads: 2,
                return_token,
                ..ModelConfig::default()
            });
        }
    }

    fn decision_path_matches(cfg: ModelConfig) {
        let mut m = Model::new(cfg.clone(), 3).unwrap();
        let mut rng = ChaCha20Rng::seed_from_u64(4);
        let n = 6;
        let xs: Vec<f32> = (0..n * 12 * 10 * 4)
            .map(|_| rng.gen_range(-1.0..1.0))
            .collect();
        let x = Tensor::from_vec(xs.clone(), (n, 12, 10, 4), &Device::Cpu).unwrap();
        // move the running statistics away from (0, 1)
        let (_, st) = m.encode(&x, &mut Mode::Train(&mut rng)).unwrap();
        m.update_running_stats(&st);
        let inf = Inference::new(&m).unwrap();
        let (emb, _) = m.encode(&x, &mut Mode::Eval).unwrap();
        let want: Vec<f32> = emb.flatten_all().unwrap().to_vec1().unwrap();
        let got = inf.embed(&xs).unwrap();
        for (a, b) in got.iter().zip(&want) {
            assert!((a - b).abs() < 1e-5, "embedding {a} vs {b}");
        }
        for k in [1, 4, 6] {
            let steps = Steps {
                b: 1,
                k,
                rtg: (0..k).map(|_| rng.gen_range(0.0..1.0)).collect(),
                action_in: (0..k).map(|_| rng.gen_range(0..6)).collect(),
                timestep: (0..k as u32).map(|t| t + 3).collect(),
                valid: vec![true; k],
            };
            let e = &want[..k * 32];
            let logits = m
                .logits(
                    &Tensor::from_vec(e.to_vec(), (k, 32), &Device::Cpu).unwrap(),
                    &steps,
                    &mut Mode::Eval,
                )
                .unwrap();
            let all: Vec<f32> = logits.flatten_all().unwrap().to_vec1().unwrap();
            let got = inf.last_logits(e, &steps).unwrap();
            for (a, b) in got.iter().zip(&all[(k - 1) * 5..]) {
                assert!((a - b).abs() < 1e-5, "k {k}: logit {a} vs {b}");
            }
        }
    }
}
