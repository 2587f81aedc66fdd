//! From dataset episodes to the transformer's windows: returns-to-go, the train/validation
//! split, windows of K steps, and batches with their occupancy grids.

use crate::TrainError;
use candle_core::{Device, Tensor};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;
use rayon::prelude::*;
use std::sync::Arc;
use uwdt_dataset::{Dataset, EpisodeData};
use uwdt_nn::encoder::to_channels_last;
use uwdt_nn::{ActionToken, ModelConfig, Steps};
use uwdt_sim::observation::{GridConfig, OccupancyGrid};
use uwdt_sim::RoadNetwork;

/// Discounted returns-to-go (eq. 5): R_t = Σ_{k≥t} γ^{k−t} r_k, by the recursion
/// R_t = r_t + γ R_{t+1}, R_{T+1} = 0.
pub fn returns_to_go(rewards: &[f64], gamma: f64) -> Vec<f64> {
    let mut out = vec![0.0; rewards.len()];
    let mut acc = 0.0;
    for (o, r) in out.iter_mut().zip(rewards).rev() {
        acc = r + gamma * acc;
        *o = acc;
    }
    out
}

/// One episode, ready to cut into windows.
#[derive(Clone, Debug)]
pub struct Sequence {
    /// Index of the episode in the dataset.
    pub episode: usize,
    /// The expert's decisions (the labels).
    pub actions: Vec<u8>,
    /// The actions executed (the history tokens).
    pub executed: Vec<u8>,
    /// Returns-to-go, unscaled.
    pub rtg: Vec<f64>,
}

impl Sequence {
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }
}

/// A window of `len` steps of sequence `seq` starting at step `start`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Window {
    pub seq: usize,
    pub start: usize,
    pub len: usize,
}

/// The dataset's episodes as sequences, split into training and validation episodes.
pub struct Sequences {
    pub dataset: Arc<Dataset>,
    pub all: Vec<Sequence>,
    /// Indices into `all`.
    pub train: Vec<usize>,
    pub validation: Vec<usize>,
    net: Arc<RoadNetwork>,
    grid: OccupancyGrid,
}

impl Sequences {
    /// Prepares every episode (RTG with `gamma`), and holds out `val_fraction` of them
    /// (at least one when there are two or more), chosen by `seed`.
    pub fn new(
        dataset: Arc<Dataset>,
        gamma: f64,
        val_fraction: f64,
        seed: u64,
        model: &ModelConfig,
    ) -> Result<Self, TrainError> {
        let grid = OccupancyGrid::new(GridConfig::default());
        if grid.shape() != model.grid {
            return Err(TrainError::Config(format!(
                "model.grid is {:?} but the dataset's occupancy grid is {:?}",
                model.grid,
                grid.shape()
            )));
        }
        let all: Vec<Sequence> = dataset
            .episodes
            .iter()
            .enumerate()
            .map(|(i, e)| {
                let rewards: Vec<f64> = e.steps.iter().map(|s| s.reward).collect();
                Sequence {
                    episode: i,
                    actions: e.steps.iter().map(|s| s.action).collect(),
                    executed: e.steps.iter().map(|s| s.executed).collect(),
                    rtg: returns_to_go(&rewards, gamma),
                }
            })
            .collect();
        if let Some(e) = all.iter().find(|s| s.len() > model.max_timestep) {
            return Err(TrainError::Config(format!(
                "episode {} has {} steps, more than model.max_timestep = {}",
                e.episode,
                e.len(),
                model.max_timestep
            )));
        }
        let mut ids: Vec<usize> = (0..all.len()).filter(|i| !all[*i].is_empty()).collect();
        ids.shuffle(&mut ChaCha20Rng::seed_from_u64(seed ^ 0x5E_ED0F_5B17));
        let n_val = if ids.len() >= 2 {
            ((ids.len() as f64 * val_fraction).round() as usize)
                .clamp(usize::from(val_fraction > 0.0), ids.len() - 1)
        } else {
            0
        };
        let mut validation = ids.split_off(ids.len() - n_val);
        ids.sort_unstable();
        validation.sort_unstable();
        if ids.is_empty() {
            return Err(TrainError::Config(
                "the dataset has no episode with a step".into(),
            ));
        }
        Ok(Self {
            dataset,
            all,
            train: ids,
            validation,
            net: Arc::new(RoadNetwork::roundabout()),
            grid,
        })
    }

    /// One epoch's windows: every training episode once, in an order drawn from `rng`, each
    /// as K consecutive steps from a uniformly drawn start (the whole episode if shorter).
    pub fn epoch_windows(&self, k: usize, rng: &mut ChaCha20Rng) -> Vec<Window> {
        let mut order = self.train.clone();
        order.shuffle(rng);
        order
            .into_iter()
            .map(|seq| {
                let n = self.all[seq].len();
                let start = if n > k { rng.gen_range(0..=n - k) } else { 0 };
                Window {
                    seq,
                    start,
                    len: n.min(k),
                }
            })
            .collect()
    }

    /// Validation windows, fixed: each held-out episode tiled by windows of K steps (the
    /// last one ending at the last step), so every step is predicted at least once.
    pub fn validation_windows(&self, k: usize) -> Vec<Window> {
        let mut out = Vec::new();
        for &seq in &self.validation {
            let n = self.all[seq].len();
            let mut start = 0;
            loop {
                let s = start.min(n.saturating_sub(k));
                out.push(Window {
                    seq,
                    start: s,
                    len: n.min(k),
                });
                if s + k >= n {
                    break;
                }
                start += k;
            }
        }
        out
    }

    /// The largest return-to-go at the first step of a training episode (the default
    /// target return at evaluation).
    pub fn max_initial_rtg(&self) -> f64 {
        self.train
            .iter()
            .map(|&i| self.all[i].rtg[0])
            .fold(f64::NEG_INFINITY, f64::max)
    }

    fn episode(&self, seq: usize) -> &EpisodeData {
        &self.dataset.episodes[self.all[seq].episode]
    }

    /// Builds the batch of `windows` (each left-padded to `k` slots), computing the
    /// occupancy grid of every valid step in parallel.
    pub fn batch(
        &self,
        windows: &[Window],
        k: usize,
        rtg_scale: f64,
        token: ActionToken,
        actions: usize,
    ) -> Result<Batch, TrainError> {
        let b = windows.len();
        let n = b * k;
        let mut steps = Steps {
            b,
            k,
            rtg: vec![0.0; n],
            action_in: vec![actions as u32; n],
            timestep: vec![0; n],
            valid: vec![false; n],
        };
        let mut targets = vec![0u32; n];
        let mut slots = vec![0u32; n];
        let mut refs = Vec::new(); // (seq, step) of each state row
        for (bi, w) in windows.iter().enumerate() {
            let s = &self.all[w.seq];
            let pad = k - w.len;
            for j in 0..w.len {
                let (t, i) = (w.start + j, bi * k + pad + j);
                steps.rtg[i] = (s.rtg[t] / rtg_scale) as f32;
                steps.timestep[i] = t as u32;
                steps.valid[i] = true;
                targets[i] = s.actions[t] as u32;
                // the label is the expert's decision; the history holds what was executed
                // (they differ only at DART-noised steps)
                steps.action_in[i] = match token {
                    ActionToken::Current => s.executed[t] as u32,
                    ActionToken::Previous if t > 0 => s.executed[t - 1] as u32,
                    ActionToken::Previous => actions as u32,
                };
                refs.push((w.seq, t));
                slots[i] = refs.len() as u32;
            }
        }
        let [c, h, wd] = self.grid.shape();
        let len = c * h * wd;
        let mut states = vec![0f32; refs.len() * len];
        states
            .par_chunks_mut(len)
            .zip(refs.par_iter())
            .for_each_init(
                || vec![0f32; len],
                |chw, (out, &(seq, t))| {
                    self.episode(seq).observation(&self.net, &self.grid, t, chw);
                    to_channels_last(chw, c, h * wd, out);
                },
            );
        let states = Tensor::from_vec(states, (refs.len(), h, wd, c), &Device::Cpu)?;
        Ok(Batch {
            states,
            slots,
            steps,
            targets,
        })
    }
}

/// A training or validation batch.
pub struct Batch {
    /// Observations of the valid slots, channels-last `[n_valid, H, W, C]`.
    pub states: Tensor,
    /// Per slot: 0 = padding, else 1 + the row of `states`.
    pub slots: Vec<u32>,
    pub steps: Steps,
    /// The expert's action per slot (0 at padding).
    pub targets: Vec<u32>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn returns_to_go_follow_the_recursion() {
        let r = [1.0, 0.5, 0.0, 2.0];
        let g = 0.9;
        let rtg = returns_to_go(&r, g);
        // by the definition: R_t = Σ γ^{k−t} r_k
        for (t, got) in rtg.iter().enumerate() {
            let want: f64 = (t..r.len()).map(|k| g.powi((k - t) as i32) * r[k]).sum();
            assert!((got - want).abs() < 1e-12);
        }
        assert_eq!(rtg[3], 2.0);
        assert!((rtg[2] - 1.8).abs() < 1e-12);
        assert!(returns_to_go(&[], 0.99).is_empty());
    }
}
