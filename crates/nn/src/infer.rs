//! The decision path: the network's evaluation-mode forward pass on raw slices, without
//! candle's autograd or tensor bookkeeping (a decision runs a few dozen small kernels; as
//! candle ops their overhead was most of the time). The same parts as [`Model`]'s (each
//! holding its weights as flat `Vec<f32>`s) and the same kernels as training (`encoder`,
//! `dense`), checked equal to [`Model`]'s forward pass (tests below).

use crate::dense::{attention_fwd, gelu_vec};
use crate::layers::values;
use crate::model::{Attention, Block, Embeddings, Mlp, Transformer};
use crate::{Model, ModelConfig, Steps};
use candle_core::Result;

pub use crate::layers::FrozenEncoder;

/// A frozen copy of a model's weights for playing.
pub struct Inference {
    pub config: ModelConfig,
    encoder: FrozenEncoder,
    transformer: Transformer<Vec<f32>>,
}

impl Inference {
    pub fn new(model: &Model) -> Result<Self> {
        let config = model.config.clone();
        Ok(Self {
            encoder: model.encoder.freeze(&config)?,
            transformer: model.transformer.map(&mut |_, v| values(v))?,
            config,
        })
    }

    /// State embeddings `[n, d]` of channels-last observations `[n, H, W, C]`.
    pub fn embed(&self, hwc: &[f32]) -> Result<Vec<f32>> {
        self.encoder.embed(hwc)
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
        Ok(self.transformer.last_logits(c, emb, steps))
    }
}

impl Transformer<Vec<f32>> {
    /// [`Transformer::forward`]'s logits at the last state token of one full window; the
    /// final LayerNorm and the head run on that token alone.
    fn last_logits(&self, c: &ModelConfig, emb: &[f32], steps: &Steps) -> Vec<f32> {
        let (n, st, d) = (c.tokens_per_step(), c.state_token(), c.d_model);
        let t = n * steps.k;
        let mut x = self.embed.forward(c, emb, steps);
        let valid = vec![true; t];
        for block in &self.blocks {
            block.forward(c, &mut x, t, &valid);
        }
        let last = &x[(t - n + st) * d..(t - n + st + 1) * d];
        self.head.forward(&self.ln_f.forward(last))
    }
}

impl Embeddings<Vec<f32>> {
    /// The window's tokens `[tokens_per_step·k, d]`, normalised.
    fn forward(&self, c: &ModelConfig, emb: &[f32], steps: &Steps) -> Vec<f32> {
        let (n, st, d) = (c.tokens_per_step(), c.state_token(), c.d_model);
        let (time, act) = (&self.timestep, &self.action);
        let mut x = vec![0f32; n * steps.k * d];
        for s in 0..steps.k {
            let ts = (steps.timestep[s] as usize).min(c.max_timestep - 1);
            let te = &time[ts * d..(ts + 1) * d];
            let a = steps.action_in[s] as usize;
            if let Some(rtg) = &self.rtg {
                let (rw, rb) = (&rtg.weight, &rtg.bias);
                for j in 0..d {
                    x[(n * s) * d + j] = steps.rtg[s] * rw[j] + rb[j] + te[j];
                }
            }
            for j in 0..d {
                x[(n * s + st) * d + j] = emb[s * d + j] + te[j];
                x[(n * s + st + 1) * d + j] = act[a * d + j] + te[j];
            }
        }
        self.ln.forward(&x)
    }
}

impl Block<Vec<f32>> {
    /// x ← x + attn(ln1(x)), then x ← x + mlp(ln2(x)), over the `t` tokens of one window.
    fn forward(&self, c: &ModelConfig, x: &mut [f32], t: usize, valid: &[bool]) {
        let y = self.attn.forward(c, &self.ln1.forward(x), t, valid);
        x.iter_mut().zip(&y).for_each(|(a, b)| *a += b);
        let y = self.mlp.forward(&self.ln2.forward(x));
        x.iter_mut().zip(&y).for_each(|(a, b)| *a += b);
    }
}

impl Attention<Vec<f32>> {
    fn forward(&self, c: &ModelConfig, x: &[f32], t: usize, valid: &[bool]) -> Vec<f32> {
        let qkv = self.qkv.forward(x);
        let (att, _) = attention_fwd(&qkv, 1, t, c.d_model, c.heads, valid, None);
        self.proj.forward(&att)
    }
}

impl Mlp<Vec<f32>> {
    fn forward(&self, x: &[f32]) -> Vec<f32> {
        self.proj.forward(&gelu_vec(&self.fc.forward(x)))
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
