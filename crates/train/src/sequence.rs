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
use uwdt_sim::observation::{GridConfig, OccupancyGrid, Pose};
use uwdt_sim::{MetaAction, RoadNetwork};

/// Discounted returns-to-go (eq. 4): R_t = Σ_{k≥t} γ^{k−t} r_k, by the recursion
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

/// Which root values a step's criticality spread compares (`train.criticality_spread`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Spread {
    /// The best root value less the worst of IDLE's, FASTER's and SLOWER's: where the
    /// speed choice matters (a brake before a conflict).
    #[default]
    Speed,
    /// The best root value less the worst of all five: also where a lane change would be
    /// fatal — in `calibrated`, most of the DT's crashes are a LANE_LEFT at the merge.
    All,
}

/// How much the choice matters at a step: the planner's best root value less the worst of
/// the actions `spread` compares (≥ 0). With [`Spread::Speed`] lane changes are left out
/// of the worst: in `tight` they are nearly always poor, and counting them would make
/// every state look critical.
pub fn value_spread(values: &[f64; 5], spread: Spread) -> f64 {
    let best = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let worst = match spread {
        Spread::Speed => [MetaAction::Idle, MetaAction::Faster, MetaAction::Slower]
            .iter()
            .map(|a| values[*a as usize])
            .fold(f64::INFINITY, f64::min),
        Spread::All => values.iter().copied().fold(f64::INFINITY, f64::min),
    };
    (best - worst).max(0.0)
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
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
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

    /// Per-action loss weights ∝ (label frequency among the training episodes)^−`power`,
    /// scaled so the mean weight over the training labels is 1; an action never seen
    /// gets weight 0 (it has no token to weigh). `power` = 0 gives all ones.
    pub fn class_weights(&self, actions: usize, power: f64) -> Vec<f32> {
        if power == 0.0 {
            return vec![1.0; actions];
        }
        let mut count = vec![0usize; actions];
        for &i in &self.train {
            for &a in &self.all[i].actions {
                if let Some(c) = count.get_mut(a as usize) {
                    *c += 1;
                }
            }
        }
        class_weights_of(&count, power)
    }

    /// The mean [`value_spread`] over the training episodes' steps (the normaliser of the
    /// criticality weights).
    pub fn mean_value_spread(&self, spread: Spread) -> f64 {
        let (mut sum, mut n) = (0.0, 0usize);
        for &i in &self.train {
            for s in &self.dataset.episodes[self.all[i].episode].steps {
                sum += value_spread(&s.values, spread);
                n += 1;
            }
        }
        if n == 0 {
            0.0
        } else {
            sum / n as f64
        }
    }

    /// Criticality loss weights of a batch's slots (the layout of [`Sequences::batch`]):
    /// (1 + c·g/ḡ) / (1 + c) with g the step's [`value_spread`] and ḡ = `mean` (from
    /// [`Sequences::mean_value_spread`]), so the mean weight over the training steps is 1
    /// and the states where the speed choice matters count most. Padding slots get 1 (the
    /// loss masks them).
    pub fn criticality_weights(
        &self,
        windows: &[Window],
        k: usize,
        c: f64,
        mean: f64,
        spread: Spread,
    ) -> Vec<f32> {
        let mut w = vec![1f32; windows.len() * k];
        for (bi, win) in windows.iter().enumerate() {
            let e = self.episode(win.seq);
            let pad = k - win.len;
            for j in 0..win.len {
                let g = value_spread(&e.steps[win.start + j].values, spread);
                w[bi * k + pad + j] = ((1.0 + c * g / mean) / (1.0 + c)) as f32;
            }
        }
        w
    }

    /// Soft targets of a batch's slots (row-major `[slot][action]`, zeros at padding): the
    /// expert's label mixed with its root values at each step turned into a distribution,
    /// (1 − mix)·onehot(label) + mix·softmax(values / τ).
    /// The values are the planner's mean discounted returns per action (`StepData::values`),
    /// so τ is in those units: near-equal actions share the mass, an action that crashes gets
    /// none. Uses the same slot layout as [`Sequences::batch`].
    pub fn soft_targets(
        &self,
        windows: &[Window],
        k: usize,
        actions: usize,
        tau: f64,
        mix: f64,
    ) -> Vec<f32> {
        let mut q = vec![0f32; windows.len() * k * actions];
        for (bi, w) in windows.iter().enumerate() {
            let e = self.episode(w.seq);
            let pad = k - w.len;
            for j in 0..w.len {
                let (t, i) = (w.start + j, bi * k + pad + j);
                let v = &e.steps[t].values;
                let top = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                let ex: Vec<f64> = v.iter().map(|x| ((x - top) / tau).exp()).collect();
                let z: f64 = ex.iter().sum();
                let label = e.steps[t].action as usize;
                for (a, x) in ex.iter().enumerate().take(actions) {
                    let hard = if a == label { 1.0 - mix } else { 0.0 };
                    q[i * actions + a] = (hard + mix * x / z) as f32;
                }
            }
        }
        q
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
        jitter: Option<(f64, u64)>,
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
                    ActionToken::Previous | ActionToken::Hidden => actions as u32,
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
                    let ep = self.episode(seq);
                    match jitter {
                        None => ep.observation(&self.net, &self.grid, t, chw),
                        Some((metres, seed)) => {
                            let poses = jittered(ep.poses_at(t), metres, seed, seq);
                            self.grid.observe_poses(&self.net, &poses, chw);
                        }
                    }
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

/// `poses` with every vehicle but the ego (the first) moved along its heading by an offset
/// uniform in ±`metres`, the same for that vehicle at every step of episode `seq` under
/// `seed` (so a window's motion stays consistent, and the draw does not depend on threads).
fn jittered(poses: &[Pose], metres: f64, seed: u64, seq: usize) -> Vec<Pose> {
    let mut rng = ChaCha20Rng::seed_from_u64(uwdt_policy::episode_seed(seed, seq));
    poses
        .iter()
        .enumerate()
        .map(|(i, p)| {
            if i == 0 {
                return *p;
            }
            let d = rng.gen_range(-metres..=metres);
            Pose {
                position: [
                    p.position[0] + d * p.heading.cos(),
                    p.position[1] + d * p.heading.sin(),
                ],
                ..*p
            }
        })
        .collect()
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

/// Class weights from label counts: count^−`power` (as a frequency), normalised to mean 1
/// over the labels; 0 for an action never seen.
fn class_weights_of(count: &[usize], power: f64) -> Vec<f32> {
    if power == 0.0 {
        return vec![1.0; count.len()];
    }
    let n: usize = count.iter().sum();
    if n == 0 {
        return vec![1.0; count.len()];
    }
    let raw: Vec<f64> = count
        .iter()
        .map(|&c| {
            if c == 0 {
                0.0
            } else {
                (c as f64 / n as f64).powf(-power)
            }
        })
        .collect();
    let mean: f64 = raw
        .iter()
        .zip(count)
        .map(|(w, &c)| w * c as f64)
        .sum::<f64>()
        / n as f64;
    raw.iter().map(|w| (w / mean) as f32).collect()
}

/// A small expert dataset for unit tests, written under the temp folder (`tag` and the
/// process id name it): `episodes` episodes from `seed` at MCTS `budget`.
#[cfg(test)]
pub(crate) fn expert_dataset(
    tag: &str,
    seed: u64,
    episodes: usize,
    budget: usize,
) -> (std::path::PathBuf, Arc<Dataset>) {
    let dir = std::env::temp_dir().join(format!("uwdt-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let spec = uwdt_dataset::DatasetSpec {
        seed,
        episodes,
        shard_size: episodes,
        scenario: uwdt_sim::ScenarioConfig::tight(),
        expert: uwdt_expert::MctsConfig {
            budget,
            ..Default::default()
        },
        dart_epsilon: 0.0,
        dart_noise: Default::default(),
        behaviour: None,
    };
    let net = Arc::new(RoadNetwork::roundabout());
    uwdt_dataset::generate(&dir, &spec, None, &net, &|| ()).unwrap();
    let data = Arc::new(Dataset::open(&dir).unwrap());
    (dir, data)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Class weights: frequency^−p normalised to mean 1 over the training labels.
    #[test]
    fn class_weights_balance_the_labels() {
        // the formula on counts 3:1 of actions 0 and 1, action 2 unseen
        let w = class_weights_of(&[3, 1, 0], 1.0);
        assert!(
            (w[0] - 2.0 / 3.0).abs() < 1e-6 && (w[1] - 2.0).abs() < 1e-6,
            "{w:?}"
        );
        assert_eq!(w[2], 0.0);
        let mean = (3.0 * w[0] + w[1]) / 4.0;
        assert!((mean - 1.0).abs() < 1e-6);
        assert_eq!(class_weights_of(&[3, 1, 0], 0.0), vec![1.0; 3]);
        let half = class_weights_of(&[3, 1, 0], 0.5);
        assert!(half[1] > 1.0 && half[1] < w[1]);
    }

    #[test]
    fn jitter_moves_background_vehicles_along_their_heading_within_its_bound() {
        let poses: Vec<Pose> = (0..6)
            .map(|i| Pose {
                position: [i as f64 * 10.0, -3.0],
                heading: 0.3 * i as f64,
                speed: 8.0,
            })
            .collect();
        let a = jittered(&poses, 1.0, 7, 3);
        assert_eq!(a, jittered(&poses, 1.0, 7, 3));
        assert_eq!(a[0], poses[0], "the ego is never moved");
        let mut moved = 0;
        for (p, q) in poses.iter().zip(&a).skip(1) {
            let (dx, dy) = (q.position[0] - p.position[0], q.position[1] - p.position[1]);
            let along = dx * p.heading.cos() + dy * p.heading.sin();
            assert!(along.abs() <= 1.0 + 1e-12);
            assert!((dx * p.heading.sin() - dy * p.heading.cos()).abs() < 1e-12);
            assert_eq!((q.heading, q.speed), (p.heading, p.speed));
            moved += usize::from(along != 0.0);
        }
        assert!(moved > 0);
        assert_ne!(
            a,
            jittered(&poses, 1.0, 7, 4),
            "another episode, other offsets"
        );
    }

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

    /// The spread is the best root value less the worst speed action's (lane changes are
    /// left out of the worst, not of the best).
    #[test]
    fn value_spread_is_the_speed_actions_range() {
        // [LEFT, IDLE, RIGHT, FASTER, SLOWER]
        let speed = Spread::Speed;
        assert_eq!(value_spread(&[5.0, 1.0, -3.0, 2.0, 0.5], speed), 4.5);
        assert_eq!(value_spread(&[-9.0, 1.0, -9.0, 2.0, 1.5], speed), 1.0);
        assert_eq!(value_spread(&[0.0; 5], speed), 0.0);
        // with every action compared, a fatal lane change counts
        assert_eq!(value_spread(&[5.0, 1.0, -3.0, 2.0, 0.5], Spread::All), 8.0);
        assert_eq!(
            value_spread(&[-9.0, 1.0, -9.0, 2.0, 1.5], Spread::All),
            11.0
        );
        assert_eq!(value_spread(&[0.0; 5], Spread::All), 0.0);
    }

    /// Criticality weights follow (1 + c·g/ḡ)/(1 + c): mean 1 over the training steps, the
    /// most critical steps heaviest.
    #[test]
    fn criticality_weights_have_mean_one_over_the_training_steps() {
        let (dir, data) = expert_dataset("criticality", 5, 6, 4);
        let model = ModelConfig::default();
        let seqs = Sequences::new(data, 0.99, 0.0, 0, &model).unwrap();
        let k = seqs.all.iter().map(Sequence::len).max().unwrap();
        // one window per training episode, covering all of it
        let windows: Vec<Window> = seqs
            .train
            .iter()
            .map(|&seq| Window {
                seq,
                start: 0,
                len: seqs.all[seq].len(),
            })
            .collect();
        for spread in [Spread::Speed, Spread::All] {
            let mean = seqs.mean_value_spread(spread);
            assert!(mean > 0.0, "the planner's values differ somewhere");
            let c = 3.0;
            let w = seqs.criticality_weights(&windows, k, c, mean, spread);
            let (mut sum, mut n, mut top) = (0.0, 0usize, (0f32, 0f64));
            for (bi, win) in windows.iter().enumerate() {
                let e = &seqs.dataset.episodes[seqs.all[win.seq].episode];
                for j in 0..win.len {
                    let (wt, g) = (
                        w[bi * k + k - win.len + j],
                        value_spread(&e.steps[j].values, spread),
                    );
                    let want = (1.0 + c * g / mean) / (1.0 + c);
                    assert!((wt as f64 - want).abs() < 1e-6, "{wt} vs {want}");
                    sum += wt as f64;
                    n += 1;
                    if wt > top.0 {
                        top = (wt, g);
                    }
                }
                // padding slots carry 1 (masked by the loss)
                assert!(w[bi * k..bi * k + k - win.len].iter().all(|x| *x == 1.0));
            }
            assert!(
                (sum / n as f64 - 1.0).abs() < 1e-5,
                "mean {}",
                sum / n as f64
            );
            assert!(top.0 > 1.0 && top.1 > mean);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
