//! Discrete Conservative Q-Learning (Kumar et al. 2020), offline on the expert dataset.
//!
//! Loss per batch of transitions (s, a, r, s', d):
//!   TD  = huber(Q(s, a) − y),  y = r + γ (1 − d) Q_target(s', argmax_a' Q(s', a'))
//!         (double DQN: the online network picks a', the target network values it)
//!   CQL = logsumexp_a Q(s, a) − Q(s, a)
//!   L   = mean(TD) + α · mean(CQL)
//! The target network is a copy of the online one, refreshed every
//! `target_update_interval` updates. d3rlpy's `DiscreteCQL` is the reference design; the
//! values that differ from its defaults are noted at [`CqlConfig`] and in
//! `docs/baselines.md`. The Q-network is `uwdt-nn`'s [`ActionNet`] (the paper's encoder +
//! MLP).

use crate::observer::{StepLog, TrainObserver};
use crate::optim::{clip_scale, AdamW};
use crate::run_dir::{HasLogBytes, RunDir, Tensors};
use crate::transitions::{pick, DatasetTransitions, TransitionBatch};
use crate::TrainError;
use candle_core::{Device, Tensor, D};
use rand::SeedableRng;
use rand_chacha::ChaCha20Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;
use uwdt_nn::{ActionNet, ActionNetConfig, Mode};

/// CQL's hyper-parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CqlConfig {
    pub seed: u64,
    /// Gradient updates in total.
    pub updates: usize,
    /// Transitions per update (d3rlpy: 32).
    pub batch_size: usize,
    /// Adam learning rate (d3rlpy: 6.25e-5; higher here so that short runs learn).
    pub learning_rate: f64,
    pub gamma: f64,
    /// Weight of the conservative term (d3rlpy: 1.0).
    pub alpha: f64,
    /// Hard target-network refresh period in updates (d3rlpy: 8000).
    pub target_update_interval: usize,
    /// Global gradient-norm clip.
    pub grad_clip: f64,
    /// Updates between checkpoints (and log lines of the running means).
    pub checkpoint_every: usize,
}

impl Default for CqlConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            updates: 20_000,
            batch_size: 32,
            learning_rate: 3e-4,
            gamma: 0.99,
            alpha: 1.0,
            target_update_interval: 2_000,
            grad_clip: 10.0,
            checkpoint_every: 500,
        }
    }
}

impl CqlConfig {
    pub fn validate(&self) -> Result<(), TrainError> {
        let bad = |f: &str, m: &str| Err(TrainError::Config(format!("cql.{f}: {m}")));
        for (f, v, most) in [
            ("updates", self.updates, crate::MAX_UPDATES),
            ("batch_size", self.batch_size, crate::MAX_BATCH),
            (
                "target_update_interval",
                self.target_update_interval,
                crate::MAX_UPDATES,
            ),
            (
                "checkpoint_every",
                self.checkpoint_every,
                crate::MAX_UPDATES,
            ),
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
        if !(self.alpha >= 0.0 && self.alpha.is_finite()) {
            return bad("alpha", "must be ≥ 0");
        }
        if self.target_update_interval == 0 || self.checkpoint_every == 0 {
            return bad(
                "target_update_interval",
                "target_update_interval and checkpoint_every must be at least 1",
            );
        }
        if !(self.grad_clip > 0.0 && self.grad_clip.is_finite()) {
            return bad("grad_clip", "must be > 0");
        }
        Ok(())
    }
}

/// Everything a CQL run was made with (`config.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CqlRunConfig {
    pub uwdt_version: String,
    pub algorithm: String,
    pub net: ActionNetConfig,
    pub cql: CqlConfig,
    pub data: std::path::PathBuf,
    pub data_checksum: Option<String>,
    pub transitions: usize,
}

#[derive(Serialize, Deserialize)]
struct Progress {
    updates_done: usize,
    optimizer_t: u64,
    log_bytes: u64,
    seconds: f64,
}

impl HasLogBytes for Progress {
    fn log_bytes(&self) -> u64 {
        self.log_bytes
    }
}

/// The losses of one update.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
pub struct CqlLosses {
    pub loss: f64,
    pub td: f64,
    pub conservative: f64,
    pub mean_q: f64,
}

/// Huber loss with δ = 1, element-wise: ½m² + (|x| − m), m = min(|x|, 1).
fn huber(x: &Tensor) -> candle_core::Result<Tensor> {
    let a = x.abs()?;
    let m = a.clamp(0f32, 1f32)?;
    m.sqr()?.affine(0.5, 0.0)? + (a - m)?
}

/// One line of a CQL run's `log.jsonl`: the mean losses since the previous line.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CqlLogLine {
    pub updates: usize,
    #[serde(deserialize_with = "crate::run_dir::f64_or_nan")]
    pub loss: f64,
    #[serde(deserialize_with = "crate::run_dir::f64_or_nan")]
    pub td: f64,
    #[serde(deserialize_with = "crate::run_dir::f64_or_nan")]
    pub conservative: f64,
    #[serde(deserialize_with = "crate::run_dir::f64_or_nan")]
    pub mean_q: f64,
}

/// Row-wise log Σ exp, stabilised by the (constant) row maximum.
fn logsumexp(q: &Tensor) -> candle_core::Result<Tensor> {
    let mx = q.max_keepdim(D::Minus1)?.detach();
    (q.broadcast_sub(&mx)?.exp()?.sum_keepdim(D::Minus1)?.log()? + mx)?.squeeze(D::Minus1)
}

/// One CQL update on `batch`.
pub fn cql_step(
    q: &mut ActionNet,
    target: &uwdt_nn::FrozenActionNet,
    opt: &mut AdamW,
    batch: &TransitionBatch,
    cfg: &CqlConfig,
    rng: &mut ChaCha20Rng,
) -> Result<CqlLosses, TrainError> {
    let [c, h, w] = q.config.grid;
    let (b, na) = (batch.b, q.config.actions);
    // double-DQN target, without gradients, in evaluation mode
    let online_next = q.frozen()?.forward(&batch.next_states)?;
    let target_next = target.forward(&batch.next_states)?;
    let y: Vec<f32> = (0..b)
        .map(|i| {
            let row = i * na..(i + 1) * na;
            let best = uwdt_nn::model::argmax(&online_next[row.clone()]);
            let v = target_next[row][best];
            batch.rewards[i] + cfg.gamma as f32 * (1.0 - batch.done[i]) * v
        })
        .collect();
    let y = Tensor::from_vec(y, b, &Device::Cpu)?;
    let states = Tensor::from_vec(batch.states.clone(), (b, h, w, c), &Device::Cpu)?;
    let (values, stats) = q.forward(&states, &mut Mode::Train(rng))?;
    let q_sa = pick(&values, &batch.actions)?;
    let td = huber(&(&q_sa - &y)?)?.mean_all()?;
    let conservative = (logsumexp(&values)? - &q_sa)?.mean_all()?;
    let loss = (&td + conservative.affine(cfg.alpha, 0.0)?)?;
    let lv = loss.to_scalar::<f32>()? as f64;
    if !lv.is_finite() {
        return Err(TrainError::Diverged(format!("CQL loss {lv}")));
    }
    let grads = loss.backward()?;
    let (_, scale) = clip_scale(q.params(), &grads, cfg.grad_clip)?;
    opt.step(q.params(), &grads, cfg.learning_rate, scale)?;
    q.update_running_stats(&stats);
    Ok(CqlLosses {
        loss: lv,
        td: td.to_scalar::<f32>()? as f64,
        conservative: conservative.to_scalar::<f32>()? as f64,
        mean_q: q_sa.mean_all()?.to_scalar::<f32>()? as f64,
    })
}

/// Summary of a finished CQL run (`summary.json`).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CqlSummary {
    pub updates: usize,
    pub seconds: f64,
    pub final_losses: CqlLosses,
}

/// Trains (or, with `resume`, continues) CQL into the run folder `out`. The policy is
/// `out/model.safetensors` (the online Q-network after the last checkpoint).
pub fn train_cql(
    data: &DatasetTransitions,
    config: CqlRunConfig,
    out: &Path,
    resume: bool,
    observer: &mut dyn TrainObserver,
) -> Result<CqlSummary, TrainError> {
    config.cql.validate()?;
    config.net.validate()?;
    if data.is_empty() {
        return Err(TrainError::Config("the dataset has no transition".into()));
    }
    if data.grid_shape() != config.net.grid {
        return Err(TrainError::Config(format!(
            "net.grid is {:?} but the dataset's occupancy grid is {:?}",
            config.net.grid,
            data.grid_shape()
        )));
    }
    let cfg = config.cql.clone();
    let (mut run, restored) = RunDir::open::<_, Progress>(out, &config, resume)?;
    let mut q = ActionNet::new(config.net.clone(), cfg.seed)?;
    let mut target = q.frozen()?;
    let mut opt = AdamW::new([0.9, 0.999], 1e-8, 0.0);
    let mut progress = Progress {
        updates_done: 0,
        optimizer_t: 0,
        log_bytes: 0,
        seconds: 0.0,
    };
    if let Some(mut r) = restored {
        q = ActionNet::from_tensors(config.net.clone(), r.take("q")?, &r.file("q"))?;
        target = ActionNet::from_tensors(config.net.clone(), r.take("target")?, &r.file("target"))?
            .frozen()?;
        r.optimizer("optimizer", &mut opt, r.progress.optimizer_t, q.params())?;
        progress = r.progress;
    }
    observer.start(progress.updates_done, cfg.updates);
    let mut acc = CqlLosses::default();
    let mut n_acc = 0usize;
    let mut last = CqlLosses::default();
    let mut t0 = std::time::Instant::now();
    while progress.updates_done < cfg.updates {
        let u = progress.updates_done;
        // every update's randomness comes from (seed, update): resumption replays it exactly
        let mut rng = ChaCha20Rng::seed_from_u64(uwdt_policy::episode_seed(cfg.seed, u));
        let batch = data.sample(cfg.batch_size, &mut rng);
        let l = cql_step(&mut q, &target, &mut opt, &batch, &cfg, &mut rng)?;
        progress.updates_done += 1;
        if progress
            .updates_done
            .is_multiple_of(cfg.target_update_interval)
        {
            target.track(&q, 1.0)?;
        }
        acc.loss += l.loss;
        acc.td += l.td;
        acc.conservative += l.conservative;
        acc.mean_q += l.mean_q;
        n_acc += 1;
        observer.step(&StepLog {
            epoch: 0,
            step: u,
            loss: l.loss,
            lr: cfg.learning_rate,
            grad_norm: f64::NAN,
            teacher_entropy: None,
            max_weight: None,
        });
        if progress.updates_done.is_multiple_of(cfg.checkpoint_every)
            || progress.updates_done == cfg.updates
        {
            let k = n_acc as f64;
            last = CqlLosses {
                loss: acc.loss / k,
                td: acc.td / k,
                conservative: acc.conservative / k,
                mean_q: acc.mean_q / k,
            };
            progress.seconds += t0.elapsed().as_secs_f64();
            t0 = std::time::Instant::now();
            let line = CqlLogLine {
                updates: progress.updates_done,
                loss: last.loss,
                td: last.td,
                conservative: last.conservative,
                mean_q: last.mean_q,
            };
            run.log(&serde_json::to_value(&line).expect("serialisable"))?;
            progress.optimizer_t = opt.t;
            progress.log_bytes = run.log_bytes();
            let mut tensors = Tensors::new();
            tensors.insert("q".into(), q.tensors()?);
            tensors.insert("target".into(), target.to_net()?.tensors()?);
            tensors.insert("optimizer".into(), opt.state()?);
            run.checkpoint(&progress, &tensors)?;
            q.save(&out.join("model.safetensors"))?;
            acc = CqlLosses::default();
            n_acc = 0;
        }
    }
    let summary = CqlSummary {
        updates: progress.updates_done,
        seconds: progress.seconds,
        final_losses: last,
    };
    run.write_json("summary.json", &summary)?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn huber_and_logsumexp_match_their_definitions() {
        let x = Tensor::new(&[-3f32, -0.5, 0.0, 0.25, 2.0], &Device::Cpu).unwrap();
        let h: Vec<f32> = huber(&x).unwrap().to_vec1().unwrap();
        assert_eq!(h, vec![2.5, 0.125, 0.0, 0.03125, 1.5]);
        let q = Tensor::new(&[[1f32, 2.0, 3.0], [100.0, 100.0, 100.0]], &Device::Cpu).unwrap();
        let l: Vec<f32> = logsumexp(&q).unwrap().to_vec1().unwrap();
        let want0 = (1f32.exp() + 2f32.exp() + 3f32.exp()).ln();
        assert!((l[0] - want0).abs() < 1e-5);
        assert!((l[1] - (100.0 + 3f32.ln())).abs() < 1e-4);
        let p: Vec<f32> = pick(&q, &[2, 0]).unwrap().to_vec1().unwrap();
        assert_eq!(p, vec![3.0, 100.0]);
    }
}
