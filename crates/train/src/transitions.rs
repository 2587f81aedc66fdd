//! One-step transitions (s, a, r, s', done) for the value-based baselines: drawn from the
//! expert dataset (CQL) or from a replay buffer (SAC), with their occupancy grids
//! recomputed from the stored vehicle poses.

use candle_core::{Tensor, D};
use rand::Rng;
use rand_chacha::ChaCha20Rng;
use rayon::prelude::*;
use std::sync::Arc;
use uwdt_dataset::Dataset;
use uwdt_nn::encoder::to_channels_last;
use uwdt_sim::observation::{GridConfig, OccupancyGrid, Pose};
use uwdt_sim::RoadNetwork;

/// A batch of transitions; grids channels-last `[b, H, W, C]`.
pub struct TransitionBatch {
    pub b: usize,
    pub states: Vec<f32>,
    pub next_states: Vec<f32>,
    pub actions: Vec<u32>,
    pub rewards: Vec<f32>,
    /// 1 where s' is terminal (a crash): no bootstrapping from it.
    pub done: Vec<f32>,
}

/// Occupancy grids (channels-last, concatenated) of the given pose sets, in parallel.
pub fn grids(net: &RoadNetwork, grid: &OccupancyGrid, poses: &[&[Pose]]) -> Vec<f32> {
    let [c, h, w] = grid.shape();
    let len = c * h * w;
    let mut out = vec![0f32; poses.len() * len];
    out.par_chunks_mut(len).zip(poses.par_iter()).for_each_init(
        || vec![0f32; len],
        |chw, (o, p)| {
            grid.observe_poses(net, p, chw);
            to_channels_last(chw, c, h * w, o);
        },
    );
    out
}

/// Every transition of an expert dataset.
pub struct DatasetTransitions {
    pub dataset: Arc<Dataset>,
    /// (episode, step) of each transition.
    pub index: Vec<(u32, u16)>,
    net: RoadNetwork,
    grid: OccupancyGrid,
}

impl DatasetTransitions {
    pub fn new(dataset: Arc<Dataset>) -> Self {
        let index = dataset
            .episodes
            .iter()
            .enumerate()
            .flat_map(|(e, ep)| (0..ep.steps.len()).map(move |t| (e as u32, t as u16)))
            .collect();
        Self {
            dataset,
            index,
            net: RoadNetwork::roundabout(),
            grid: OccupancyGrid::new(GridConfig::default()),
        }
    }

    pub fn len(&self) -> usize {
        self.index.len()
    }

    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    /// The grid shape [C, H, W].
    pub fn grid_shape(&self) -> [usize; 3] {
        self.grid.shape()
    }

    /// `b` transitions drawn uniformly with replacement.
    pub fn sample(&self, b: usize, rng: &mut ChaCha20Rng) -> TransitionBatch {
        let picks: Vec<(u32, u16)> = (0..b)
            .map(|_| self.index[rng.gen_range(0..self.index.len())])
            .collect();
        let eps = &self.dataset.episodes;
        let now: Vec<&[Pose]> = picks
            .iter()
            .map(|&(e, t)| eps[e as usize].poses_at(t as usize))
            .collect();
        let next: Vec<&[Pose]> = picks
            .iter()
            .map(|&(e, t)| eps[e as usize].poses_at(t as usize + 1))
            .collect();
        let step = |&(e, t): &(u32, u16)| &eps[e as usize].steps[t as usize];
        TransitionBatch {
            b,
            states: grids(&self.net, &self.grid, &now),
            next_states: grids(&self.net, &self.grid, &next),
            // the transition followed the executed action
            actions: picks.iter().map(|p| step(p).executed as u32).collect(),
            rewards: picks.iter().map(|p| step(p).reward as f32).collect(),
            done: picks
                .iter()
                .map(|p| f32::from(u8::from(step(p).terminated)))
                .collect(),
        }
    }
}

/// Row-wise Q(s, a) of `[b, A]` values: a one-hot mask times the values.
pub(crate) fn pick(q: &Tensor, actions: &[u32]) -> candle_core::Result<Tensor> {
    let (b, a) = q.dims2()?;
    let mut m = vec![0f32; b * a];
    for (i, &x) in actions.iter().enumerate() {
        m[i * a + x as usize] = 1.0;
    }
    (q * Tensor::from_vec(m, (b, a), q.device())?)?.sum(D::Minus1)
}
