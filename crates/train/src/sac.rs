//! Discrete Soft Actor-Critic (Christodoulou 2019), online in the simulator: the paper's
//! online baseline.
//!
//! Many environments step in parallel; every transition goes to a replay buffer that
//! stores vehicle poses (grids are recomputed per batch). Per update, on a batch
//! (s, a, r, s', d):
//!   y       = r + γ (1 − d) Σ_a' π(a'|s') [min_i Q̄_i(s', a') − α log π(a'|s')]
//!   critics : mean (Q_i(s, a) − y)²  for i = 1, 2
//!   actor   : mean Σ_a π(a|s) [α log π(a|s) − min_i Q_i(s, a)]
//!   α       : log α follows the gradient of α (H(π) − H̄), H̄ = scale · ln |A|
//!   targets : Q̄_i ← τ Q_i + (1 − τ) Q̄_i
//! CleanRL's `sac_atari.py` is the reference design; differences are noted at
//! [`SacConfig`] and in `docs/baselines.md`. All networks are `uwdt-nn`'s [`ActionNet`]
//! (the paper's encoder + MLP); the actor's outputs are logits.

use crate::observer::{StepLog, TrainObserver};
use crate::optim::{clip_scale, AdamW, ScalarAdam};
use crate::run_dir::{HasLogBytes, Restored, RunDir, Tensors};
use crate::transitions::{grids, pick, TransitionBatch};
use crate::TrainError;
use candle_core::{Device, Tensor, D};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::Arc;
use uwdt_nn::{log_softmax, ActionNet, ActionNetConfig, FrozenActionNet, Mode};
use uwdt_sim::observation::{GridConfig, OccupancyGrid, Pose};
use uwdt_sim::scenario::ScenarioConfig;
use uwdt_sim::RoadNetwork;

mod collect;
use collect::Collector;

/// One line of a SAC run's `log.jsonl`: progress and the mean losses since the previous line.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SacLogLine {
    pub updates: usize,
    pub env_steps: usize,
    pub episodes: usize,
    #[serde(deserialize_with = "crate::run_dir::f64_or_nan")]
    pub critic_loss: f64,
    #[serde(deserialize_with = "crate::run_dir::f64_or_nan")]
    pub actor_loss: f64,
    #[serde(deserialize_with = "crate::run_dir::f64_or_nan")]
    pub alpha: f64,
    #[serde(deserialize_with = "crate::run_dir::f64_or_nan")]
    pub entropy: f64,
    /// Mean return and collision rate of the last 100 finished episodes (NaN before any).
    #[serde(deserialize_with = "crate::run_dir::f64_or_nan")]
    pub recent_return: f64,
    #[serde(deserialize_with = "crate::run_dir::f64_or_nan")]
    pub recent_collision_rate: f64,
    pub seconds: f64,
}

/// SAC's hyper-parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SacConfig {
    pub seed: u64,
    /// Environment transitions in total.
    pub env_steps: usize,
    /// Environments stepped in parallel.
    pub envs: usize,
    /// Uniformly random actions for this many transitions before learning starts
    /// (CleanRL: 20,000 of 5,000,000).
    pub learning_starts: usize,
    /// One gradient update per this many transitions (CleanRL: 4).
    pub update_every: usize,
    pub batch_size: usize,
    /// Replay capacity in transitions.
    pub buffer_capacity: usize,
    /// Adam learning rate of actor, critics and temperature (CleanRL: 3e-4).
    pub learning_rate: f64,
    pub gamma: f64,
    /// Polyak factor per update (CleanRL: hard copies every 8,000 steps).
    pub tau: f64,
    /// Target entropy = this × ln |A| (CleanRL: 0.89, which lets the temperature run away
    /// here; see `docs/baselines.md`).
    pub target_entropy_scale: f64,
    pub grad_clip: f64,
    /// Updates between log lines, policy snapshots and checkpoints.
    pub log_every: usize,
    /// How the critic treats the end of an episode by the time limit (`docs/baselines.md`).
    /// Written only when not the default, so earlier runs keep their settings' hash.
    #[serde(skip_serializing_if = "TimeLimit::is_bootstrap")]
    pub time_limit: TimeLimit,
    /// The reward the critic learns from (`docs/baselines.md`). In a run folder's
    /// `config.json` written before the setting existed it is absent and means the
    /// normalised reward ([`SacRunConfig`]); in a `--config` file, as every field, it
    /// defaults to the current default.
    pub reward: SacReward,
}

/// Which reward the critic is trained on; episode returns are always reported in the
/// scenario's own reward.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SacReward {
    /// The scenario's reward (the paper's eqs. 2 and 3, mapped to [0, 1]): a halted ego still
    /// earns 0.84 per step, so halting for ever is worth more than any drive with a few
    /// per cent of crash risk — the greedy policy halts (`docs/baselines.md`).
    Normalized,
    /// The unnormalised terms `w_c c + w_v v + w_l l` (0 when halted, −1 for a crash):
    /// the same ordering of outcomes without the positive offset that makes merely
    /// staying alive pay.
    Raw,
}

impl SacReward {
    /// The training reward of one step.
    pub fn of(&self, r: &uwdt_sim::world::StepResult) -> f64 {
        match self {
            SacReward::Normalized => r.reward,
            SacReward::Raw => r.raw_reward,
        }
    }
}

/// The critic's target at a time-out.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TimeLimit {
    /// Bootstrap from the next state, as if the episode went on (CleanRL, and the
    /// textbook treatment of a time limit that is not part of the task): the critic values
    /// an unbounded future.
    #[default]
    Bootstrap,
    /// A time-out ends the return like a crash does (no bootstrap): the critic values the
    /// 11-second task the reward is defined on.
    Terminal,
}

impl TimeLimit {
    fn is_bootstrap(&self) -> bool {
        *self == TimeLimit::Bootstrap
    }
}

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            env_steps: 100_000,
            envs: 16,
            learning_starts: 2_000,
            update_every: 4,
            batch_size: 64,
            buffer_capacity: 100_000,
            learning_rate: 3e-4,
            gamma: 0.99,
            tau: 0.005,
            target_entropy_scale: 0.5,
            grad_clip: 10.0,
            log_every: 100,
            time_limit: TimeLimit::Bootstrap,
            reward: SacReward::Raw,
        }
    }
}

/// Most environments SAC steps in parallel.
pub const MAX_ENVS: usize = 4096;
/// Largest replay buffer [transitions].
pub const MAX_BUFFER: usize = 10_000_000;

impl SacConfig {
    pub fn validate(&self) -> Result<(), TrainError> {
        let bad = |f: &str, m: &str| Err(TrainError::Config(format!("sac.{f}: {m}")));
        // each bounded before anything is allocated for it (the replay buffer holds poses,
        // about 1 KB a transition: 10 million is 10 GB)
        for (f, v, most) in [
            ("env_steps", self.env_steps, crate::MAX_UPDATES),
            ("envs", self.envs, MAX_ENVS),
            ("update_every", self.update_every, crate::MAX_UPDATES),
            ("batch_size", self.batch_size, crate::MAX_BATCH),
            ("buffer_capacity", self.buffer_capacity, MAX_BUFFER),
            ("log_every", self.log_every, crate::MAX_UPDATES),
        ] {
            if !(1..=most).contains(&v) {
                return bad(f, &format!("must be in [1, {most}], got {v}"));
            }
        }
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return bad("learning_rate", "must be > 0");
        }
        if !(self.gamma > 0.0 && self.gamma <= 1.0) {
            return bad("gamma", "must be in (0, 1]");
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return bad("tau", "must be in (0, 1]");
        }
        if !(0.0..=1.0).contains(&self.target_entropy_scale) {
            return bad("target_entropy_scale", "must be in [0, 1]");
        }
        if !(self.grad_clip > 0.0 && self.grad_clip.is_finite()) {
            return bad("grad_clip", "must be > 0");
        }
        if self.batch_size > self.buffer_capacity {
            return bad("batch_size", "must be at most buffer_capacity");
        }
        if self.first_update() > self.env_steps {
            return bad(
                "learning_starts",
                "leaves no update: learning_starts and batch_size must be at most env_steps",
            );
        }
        Ok(())
    }

    /// The transition count of the first update: one at every transition count t that is
    /// a multiple of `update_every` once t ≥ learning_starts and the buffer (min(t,
    /// capacity) transitions) holds a batch.
    fn first_update(&self) -> usize {
        let t = self.learning_starts.max(self.batch_size).max(1);
        t.div_ceil(self.update_every) * self.update_every
    }

    /// Updates in the whole run.
    pub fn total_updates(&self) -> usize {
        let first = self.first_update();
        if first > self.env_steps {
            0
        } else {
            (self.env_steps - first) / self.update_every + 1
        }
    }
}

/// Everything a SAC run was made with (`config.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SacRunConfig {
    pub uwdt_version: String,
    pub algorithm: String,
    pub net: ActionNetConfig,
    #[serde(deserialize_with = "sac_of_a_run")]
    pub sac: SacConfig,
    pub scenario: ScenarioConfig,
}

/// A run's `[sac]` settings: one recorded before `reward` existed learned the normalised
/// reward, so it resumes (or is refused) as such, never silently with another reward.
fn sac_of_a_run<'de, D: serde::Deserializer<'de>>(d: D) -> Result<SacConfig, D::Error> {
    let mut v = serde_json::Value::deserialize(d)?;
    if let Some(o) = v.as_object_mut() {
        o.entry("reward")
            .or_insert_with(|| serde_json::json!("normalized"));
    }
    serde_json::from_value(v).map_err(serde::de::Error::custom)
}

/// The losses and temperature of one update.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
pub struct SacLosses {
    pub critic: f64,
    pub actor: f64,
    pub alpha: f64,
    pub entropy: f64,
}

/// The learner's state.
struct Learner {
    actor: ActionNet,
    q: [ActionNet; 2],
    target: [FrozenActionNet; 2],
    opt_actor: AdamW,
    opt_q: [AdamW; 2],
    log_alpha: f64,
    opt_alpha: ScalarAdam,
    target_entropy: f64,
}

impl SacLosses {
    fn add(&mut self, l: &SacLosses) {
        self.critic += l.critic;
        self.actor += l.actor;
        self.alpha += l.alpha;
        self.entropy += l.entropy;
    }

    fn scaled(&self, k: f64) -> SacLosses {
        SacLosses {
            critic: self.critic * k,
            actor: self.actor * k,
            alpha: self.alpha * k,
            entropy: self.entropy * k,
        }
    }

    fn to_bits(self) -> [u64; 4] {
        [self.critic, self.actor, self.alpha, self.entropy].map(f64::to_bits)
    }

    fn from_bits(b: [u64; 4]) -> Self {
        let [critic, actor, alpha, entropy] = b.map(f64::from_bits);
        Self {
            critic,
            actor,
            alpha,
            entropy,
        }
    }
}

/// What a checkpoint records besides tensors. The f64 values are kept as their bits, so
/// that the resumed run starts from exactly the saved values whatever the JSON reader.
#[derive(Default, Serialize, Deserialize)]
struct Progress {
    /// Vector steps taken; their actions are the checkpoint's `actions` tensor.
    vector_steps: usize,
    transitions: usize,
    updates: usize,
    /// [`Collector::fingerprint`] after `vector_steps`.
    fingerprint: u64,
    /// Adam steps of the actor and the two critics.
    optimizer_t: [u64; 3],
    log_alpha_bits: u64,
    /// The temperature's Adam: m, v (bits) and its step count.
    alpha_adam_bits: [u64; 2],
    alpha_adam_t: i32,
    /// Loss sums since the last log line, how many, and the last logged means.
    sums_bits: [u64; 4],
    sums_n: usize,
    last_bits: [u64; 4],
    log_bytes: u64,
    seconds: f64,
}

impl HasLogBytes for Progress {
    fn log_bytes(&self) -> u64 {
        self.log_bytes
    }
}

impl Learner {
    fn new(nc: &ActionNetConfig, cfg: &SacConfig) -> Result<Self, TrainError> {
        Ok(Self {
            actor: ActionNet::new(nc.clone(), cfg.seed)?,
            q: [
                ActionNet::new(nc.clone(), cfg.seed + 1)?,
                ActionNet::new(nc.clone(), cfg.seed + 2)?,
            ],
            target: [
                ActionNet::new(nc.clone(), cfg.seed + 1)?.frozen()?,
                ActionNet::new(nc.clone(), cfg.seed + 2)?.frozen()?,
            ],
            opt_actor: AdamW::new([0.9, 0.999], 1e-4, 0.0),
            opt_q: [
                AdamW::new([0.9, 0.999], 1e-4, 0.0),
                AdamW::new([0.9, 0.999], 1e-4, 0.0),
            ],
            log_alpha: 0.0,
            opt_alpha: ScalarAdam {
                m: 0.0,
                v: 0.0,
                t: 0,
            },
            target_entropy: cfg.target_entropy_scale * (nc.actions as f64).ln(),
        })
    }

    /// Networks and optimiser moments, for a checkpoint.
    fn tensors(&self, t: &mut Tensors) -> Result<(), TrainError> {
        t.insert("actor".into(), self.actor.tensors()?);
        t.insert("opt_actor".into(), self.opt_actor.state()?);
        for i in 0..2 {
            t.insert(format!("q{i}"), self.q[i].tensors()?);
            t.insert(format!("target{i}"), self.target[i].to_net()?.tensors()?);
            t.insert(format!("opt_q{i}"), self.opt_q[i].state()?);
        }
        Ok(())
    }

    fn write_progress(&self, p: &mut Progress) {
        p.optimizer_t = [self.opt_actor.t, self.opt_q[0].t, self.opt_q[1].t];
        p.log_alpha_bits = self.log_alpha.to_bits();
        p.alpha_adam_bits = [self.opt_alpha.m.to_bits(), self.opt_alpha.v.to_bits()];
        p.alpha_adam_t = self.opt_alpha.t;
    }

    /// The learner a checkpoint saved.
    fn restore(
        &mut self,
        nc: &ActionNetConfig,
        r: &mut Restored<Progress>,
    ) -> Result<(), TrainError> {
        let t = r.progress.optimizer_t;
        self.actor = ActionNet::from_tensors(nc.clone(), r.take("actor")?, &r.file("actor"))?;
        r.optimizer("opt_actor", &mut self.opt_actor, t[0], self.actor.params())?;
        for i in 0..2 {
            let (q, target, opt) = (format!("q{i}"), format!("target{i}"), format!("opt_q{i}"));
            self.q[i] = ActionNet::from_tensors(nc.clone(), r.take(&q)?, &r.file(&q))?;
            self.target[i] =
                ActionNet::from_tensors(nc.clone(), r.take(&target)?, &r.file(&target))?
                    .frozen()?;
            r.optimizer(&opt, &mut self.opt_q[i], t[1 + i], self.q[i].params())?;
        }
        let p = &r.progress;
        self.log_alpha = f64::from_bits(p.log_alpha_bits);
        self.opt_alpha = ScalarAdam {
            m: f64::from_bits(p.alpha_adam_bits[0]),
            v: f64::from_bits(p.alpha_adam_bits[1]),
            t: p.alpha_adam_t,
        };
        Ok(())
    }
}

fn softmax_rows(logits: &[f32], a: usize) -> Vec<(Vec<f64>, Vec<f64>)> {
    logits
        .chunks(a)
        .map(|l| {
            let mx = l.iter().fold(f32::NEG_INFINITY, |m, x| m.max(*x)) as f64;
            let z: f64 = l.iter().map(|x| (*x as f64 - mx).exp()).sum();
            let logp: Vec<f64> = l.iter().map(|x| *x as f64 - mx - z.ln()).collect();
            (logp.iter().map(|v| v.exp()).collect(), logp)
        })
        .collect()
}

impl Learner {
    fn update(
        &mut self,
        batch: &TransitionBatch,
        cfg: &SacConfig,
        rng: &mut ChaCha20Rng,
    ) -> Result<SacLosses, TrainError> {
        let [c, h, w] = self.actor.config.grid;
        let (b, na) = (batch.b, self.actor.config.actions);
        let alpha = self.log_alpha.exp();
        let lr = cfg.learning_rate;
        // soft state value of s' from the current actor and the target critics
        let pi_next = softmax_rows(&self.actor.frozen()?.forward(&batch.next_states)?, na);
        let t1 = self.target[0].forward(&batch.next_states)?;
        let t2 = self.target[1].forward(&batch.next_states)?;
        let y: Vec<f32> = (0..b)
            .map(|i| {
                let (p, logp) = &pi_next[i];
                let v: f64 = (0..na)
                    .map(|j| p[j] * ((t1[i * na + j].min(t2[i * na + j]) as f64) - alpha * logp[j]))
                    .sum();
                batch.rewards[i] + (cfg.gamma * v) as f32 * (1.0 - batch.done[i])
            })
            .collect();
        let y = Tensor::from_vec(y, b, &Device::Cpu)?;
        let states = Tensor::from_vec(batch.states.clone(), (b, h, w, c), &Device::Cpu)?;
        let mut critic = 0.0;
        for i in 0..2 {
            let (q, stats) = self.q[i].forward(&states, &mut Mode::Train(rng))?;
            let loss = (pick(&q, &batch.actions)? - &y)?.sqr()?.mean_all()?;
            critic += loss.to_scalar::<f32>()? as f64 / 2.0;
            let grads = loss.backward()?;
            let (_, scale) = clip_scale(self.q[i].params(), &grads, cfg.grad_clip)?;
            self.opt_q[i].step(self.q[i].params(), &grads, lr, scale)?;
            self.q[i].update_running_stats(&stats);
        }
        // the actor against the updated critics (constants here)
        let q1 = self.q[0].frozen()?.forward(&batch.states)?;
        let q2 = self.q[1].frozen()?.forward(&batch.states)?;
        let qmin: Vec<f32> = q1.iter().zip(&q2).map(|(a, b)| a.min(*b)).collect();
        let qmin = Tensor::from_vec(qmin, (b, na), &Device::Cpu)?;
        let (logits, stats) = self.actor.forward(&states, &mut Mode::Train(rng))?;
        let logp = log_softmax(&logits)?;
        let p = logp.exp()?;
        let actor_loss = (&p * (logp.affine(alpha, 0.0)? - &qmin)?)?
            .sum(D::Minus1)?
            .mean_all()?;
        let entropy = (&p * &logp)?
            .sum(D::Minus1)?
            .mean_all()?
            .neg()?
            .to_scalar::<f32>()? as f64;
        let grads = actor_loss.backward()?;
        let (_, scale) = clip_scale(self.actor.params(), &grads, cfg.grad_clip)?;
        self.opt_actor
            .step(self.actor.params(), &grads, lr, scale)?;
        self.actor.update_running_stats(&stats);
        // temperature: d/d log α of α (H − H̄)
        let g = alpha * (entropy - self.target_entropy);
        self.opt_alpha.step(&mut self.log_alpha, g, lr);
        for i in 0..2 {
            self.target[i].track(&self.q[i], cfg.tau as f32)?;
        }
        let actor = actor_loss.to_scalar::<f32>()? as f64;
        if !(critic.is_finite() && actor.is_finite()) {
            return Err(TrainError::Diverged(format!(
                "SAC losses: critic {critic}, actor {actor}"
            )));
        }
        Ok(SacLosses {
            critic,
            actor,
            alpha,
            entropy,
        })
    }
}

/// Summary of a finished SAC run (`summary.json`).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SacSummary {
    pub env_steps: usize,
    pub episodes: usize,
    pub updates: usize,
    pub seconds: f64,
    /// Over the last 100 finished episodes.
    pub recent_return: f64,
    pub recent_collision_rate: f64,
    pub final_losses: SacLosses,
}

/// Trains (or, with `resume`, continues) SAC online into the run folder `out`. The
/// policy (the actor) is `out/model.safetensors`, rewritten with a checkpoint every
/// `log_every` updates.
///
/// A checkpoint holds the networks, the optimisers, the counters and every action taken
/// so far, not the replay buffer: the environments and the buffer follow from the seed
/// and those actions, so a resumed run replays them (seconds for the paper's 100,000
/// transitions), checks the replayed state against the checkpoint's fingerprint, and then
/// continues exactly as the uninterrupted run would have.
pub fn train_sac(
    config: SacRunConfig,
    out: &Path,
    resume: bool,
    observer: &mut dyn TrainObserver,
) -> Result<SacSummary, TrainError> {
    let cfg = config.sac.clone();
    cfg.validate()?;
    config.net.validate()?;
    let net = Arc::new(RoadNetwork::roundabout());
    config
        .scenario
        .validate(&net)
        .map_err(|e| TrainError::Config(format!("scenario: {e}")))?;
    let grid = OccupancyGrid::new(GridConfig::default());
    if grid.shape() != config.net.grid {
        return Err(TrainError::Config(format!(
            "net.grid is {:?} but the simulator's occupancy grid is {:?}",
            config.net.grid,
            grid.shape()
        )));
    }
    let (mut run, restored) = RunDir::open::<_, Progress>(out, &config, resume)?;
    let na = config.net.actions;
    let n_envs = cfg.envs;
    let mut learner = Learner::new(&config.net, &cfg)?;
    let mut col = Collector::new(&config, &net)?;
    let mut history: Vec<u8> = Vec::new();
    let mut p = Progress::default();
    if let Some(mut r) = restored {
        learner.restore(&config.net, &mut r)?;
        let file = r.file("actions");
        let bad = |message: String| TrainError::Io {
            file: file.clone().into(),
            message,
        };
        history = r
            .take("actions")?
            .get("actions")
            .ok_or_else(|| bad("has no tensor `actions`".into()))?
            .to_vec1::<u8>()
            .map_err(|e| bad(format!("`actions` is not a vector of u8: {e}")))?;
        let saved = r.progress;
        if history.len() != saved.vector_steps * n_envs || history.iter().any(|&a| a as usize >= na)
        {
            return Err(bad(format!(
                "holds {} actions, expected {} vector steps × {n_envs} environments of actions below {na}",
                history.len(),
                saved.vector_steps
            )));
        }
        observer.message(&format!(
            "replaying {} vector steps of the checkpoint",
            saved.vector_steps
        ));
        for v in 0..saved.vector_steps {
            let obs = col.observe();
            let acts: Vec<usize> = history[v * n_envs..(v + 1) * n_envs]
                .iter()
                .map(|&a| a as usize)
                .collect();
            let results = col.step(&acts);
            for (i, res) in results.iter().enumerate() {
                col.record(i, res, &obs[i], acts[i])?;
            }
        }
        if col.transitions != saved.transitions || col.fingerprint() != saved.fingerprint {
            return Err(TrainError::Resume(format!(
                "{}: the checkpoint's actions do not replay to the state it was saved in (a changed simulator?); delete the folder to start over",
                r.dir.display()
            )));
        }
        p = saved;
    }
    let total_updates = cfg.total_updates();
    observer.start(col.transitions, cfg.env_steps);
    let mut sums = SacLosses::from_bits(p.sums_bits);
    let mut last = SacLosses::from_bits(p.last_bits);
    let mut t0 = std::time::Instant::now();
    while col.transitions < cfg.env_steps {
        // decide: the actor samples (uniform actions before learning starts)
        let mut rng =
            ChaCha20Rng::seed_from_u64(uwdt_policy::episode_seed(cfg.seed ^ 0x5AC, p.vector_steps));
        p.vector_steps += 1;
        let obs = col.observe();
        let actions: Vec<usize> = if col.transitions < cfg.learning_starts {
            (0..n_envs).map(|_| rng.gen_range(0..na)).collect()
        } else {
            let refs: Vec<&[Pose]> = obs.iter().map(|p| p.as_slice()).collect();
            let logits = learner
                .actor
                .frozen()?
                .forward(&grids(&net, &grid, &refs))?;
            debug_assert_eq!(logits.len(), n_envs * na);
            softmax_rows(&logits, na)
                .into_iter()
                .map(|(p, _)| uwdt_nn::model::sample_index(&p, rng.gen()))
                .collect()
        };
        history.extend(actions.iter().map(|&a| a as u8));
        let results = col.step(&actions);
        let mut logged = false;
        for (i, r) in results.iter().enumerate() {
            if !col.record(i, r, &obs[i], actions[i])? {
                break;
            }
            let t = col.transitions;
            if t >= cfg.learning_starts
                && t.is_multiple_of(cfg.update_every)
                && col.replay.items.len() >= cfg.batch_size
            {
                let mut urng =
                    ChaCha20Rng::seed_from_u64(uwdt_policy::episode_seed(cfg.seed, p.updates));
                let batch = col.replay.sample(cfg.batch_size, &mut urng, &net, &grid);
                let l = learner.update(&batch, &cfg, &mut urng)?;
                p.updates += 1;
                sums.add(&l);
                p.sums_n += 1;
                if p.updates.is_multiple_of(cfg.log_every) || p.updates == total_updates {
                    last = sums.scaled(1.0 / p.sums_n as f64);
                    sums = SacLosses::default();
                    p.sums_n = 0;
                    let (ret, col_rate) = col.recent_stats();
                    let line = SacLogLine {
                        updates: p.updates,
                        env_steps: t,
                        episodes: col.episodes,
                        critic_loss: last.critic,
                        actor_loss: last.actor,
                        alpha: last.alpha,
                        entropy: last.entropy,
                        recent_return: ret,
                        recent_collision_rate: col_rate,
                        seconds: p.seconds + t0.elapsed().as_secs_f64(),
                    };
                    run.log(&serde_json::to_value(&line).expect("serialisable"))?;
                    learner.actor.save(&out.join("model.safetensors"))?;
                    logged = true;
                }
            }
        }
        if logged {
            // at the end of a vector step, so that its actions are all in the history
            p.transitions = col.transitions;
            p.fingerprint = col.fingerprint();
            learner.write_progress(&mut p);
            p.sums_bits = sums.to_bits();
            p.last_bits = last.to_bits();
            p.seconds += t0.elapsed().as_secs_f64();
            t0 = std::time::Instant::now();
            p.log_bytes = run.log_bytes();
            let mut tensors = Tensors::new();
            learner.tensors(&mut tensors)?;
            let n = history.len();
            tensors.insert(
                "actions".into(),
                [(
                    "actions".to_string(),
                    Tensor::from_vec(history.clone(), n, &Device::Cpu)?,
                )]
                .into(),
            );
            run.checkpoint(&p, &tensors)?;
        }
        let (ret, col_rate) = col.recent_stats();
        observer.message(&format!(
            "episodes {}  return {ret:.2}  collisions {:.0}%  updates {}",
            col.episodes,
            col_rate * 100.0,
            p.updates
        ));
        observer.step(&StepLog {
            epoch: 0,
            step: col.transitions.saturating_sub(1),
            loss: last.critic,
            lr: cfg.learning_rate,
            grad_norm: f64::NAN,
            teacher_entropy: None,
            max_weight: None,
        });
    }
    learner.actor.save(&out.join("model.safetensors"))?;
    let (recent_return, recent_collision_rate) = col.recent_stats();
    let summary = SacSummary {
        env_steps: col.transitions,
        episodes: col.episodes,
        updates: p.updates,
        seconds: p.seconds + t0.elapsed().as_secs_f64(),
        recent_return,
        recent_collision_rate,
        final_losses: last,
    };
    run.write_json("summary.json", &summary)?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn new_runs_learn_the_raw_reward_and_older_runs_keep_theirs() {
        assert_eq!(SacConfig::default().reward, SacReward::Raw);
        // a --config file that leaves the field out gets the default, like every field
        let partial: SacConfig = serde_json::from_str(r#"{"env_steps": 500}"#).unwrap();
        assert_eq!(partial.reward, SacReward::Raw);
        // a run folder recorded before the setting existed trained on the normalised one
        let run = SacRunConfig {
            uwdt_version: "0.1.0".into(),
            algorithm: "sac".into(),
            net: ActionNetConfig::default(),
            sac: SacConfig::default(),
            scenario: ScenarioConfig::tight(),
        };
        let mut v = serde_json::to_value(&run).unwrap();
        assert_eq!(v["sac"]["reward"], "raw");
        let back: SacRunConfig = serde_json::from_value(v.clone()).unwrap();
        assert_eq!(back, run);
        v["sac"].as_object_mut().unwrap().remove("reward");
        let old: SacRunConfig = serde_json::from_value(v).unwrap();
        assert_eq!(old.sac.reward, SacReward::Normalized);
    }

    #[test]
    fn the_raw_reward_pays_nothing_for_halting() {
        let net = Arc::new(RoadNetwork::roundabout());
        let scenario = ScenarioConfig::tight();
        let mut world = scenario.sample(&net, 3, None).unwrap().world;
        // stop: SLOWER twice from 8 m/s, then wait
        let mut last = None;
        for _ in 0..4 {
            last = Some(world.step(uwdt_sim::MetaAction::Slower));
        }
        let r = last.unwrap();
        assert!(r.info.speed < 1.0, "{}", r.info.speed);
        assert!(!r.terminated);
        assert_eq!(SacReward::Raw.of(&r), 0.0);
        assert!(SacReward::Normalized.of(&r) > 0.8);
    }
}
