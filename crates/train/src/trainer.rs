//! The training loop of the teacher (= the DT baseline) and of the UWDT student, with its
//! run directory: configuration, JSONL log, per-epoch checkpoints, resumption.
//!
//! Run directory:
//! - `config.json` — everything the run was made with ([`RunConfig`]) plus what a policy
//!   needs to play it (target return, RTG scale); written first, checked on `--resume`.
//! - `model.safetensors` — the weights after the last finished epoch (the policy).
//! - `checkpoint/` — `model.safetensors`, `optimizer.safetensors`, `progress.json` of the
//!   last finished epoch, replaced as a whole (temp dir + rename) after every epoch.
//! - `log.jsonl` — one line per update and per epoch; cut back to the checkpoint on resume.
//! - `summary.json` — when the run is complete.

pub use crate::observer::{EpochLog, LogLine, Quiet, StepLog, TrainObserver};
use crate::optim::{clip_scale, learning_rate, AdamW};
use crate::run_dir::{io, write_atomic, HasLogBytes, RunDir};
use crate::sequence::{Batch, Sequences, Spread, Window};
use crate::weights::{sample_weights, EntropyRange, EntropyWeights};
use crate::TrainError;
use rand::SeedableRng;
use rand_chacha::ChaCha20Rng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use uwdt_nn::model::{distributions, soft_cross_entropy, weighted_cross_entropy};
use uwdt_nn::{ActionToken, Mode, Model, ModelConfig};

/// Optimisation settings. Defaults are Table III's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    pub seed: u64,
    /// One epoch = every training episode once, as one window of K steps (see
    /// `docs/method.md`).
    pub epochs: usize,
    pub batch_size: usize,
    pub learning_rate: f64,
    pub weight_decay: f64,
    pub betas: [f64; 2],
    pub adam_eps: f64,
    /// Fraction of all updates spent warming the learning rate up linearly from 0.
    pub warmup_ratio: f64,
    /// Global gradient-norm clip.
    pub grad_clip: f64,
    /// Discount of the returns-to-go (eq. 4).
    pub gamma: f64,
    /// Returns-to-go are divided by this before embedding.
    pub rtg_scale: f64,
    /// Fraction of episodes held out for the validation loss.
    pub validation_fraction: f64,
    /// Class balancing of the loss: each label's tokens are weighted by (its frequency
    /// among the training labels)^−p, normalised so the mean weight over the training
    /// tokens is 1. 0 (the paper) weighs every token alike; 1 is inverse-frequency.
    /// Multiplies the student's entropy weights. Written only when not 0, so earlier runs'
    /// settings keep their hash.
    #[serde(skip_serializing_if = "is_zero")]
    pub class_balance: f64,
    /// Distillation of the expert's values: with τ > 0 the target of each step is
    /// (1 − `soft_mix`)·onehot(label) + `soft_mix`·softmax(root values / τ)
    /// (`Sequences::soft_targets`); 0 (the paper) trains on the labels alone. The label's
    /// share keeps the expert's tie-break (FASTER over an equal IDLE). Written only when
    /// not 0.
    #[serde(skip_serializing_if = "is_zero")]
    pub soft_labels: f64,
    #[serde(skip_serializing_if = "is_half")]
    pub soft_mix: f64,
    /// Criticality weighting of the loss: each step's token is weighted by
    /// (1 + c·g/ḡ)/(1 + c), g the expert's best root value less the worst of IDLE's,
    /// FASTER's and SLOWER's at that step (`sequence::value_spread`), ḡ its mean over the
    /// training steps — so the states where the speed choice matters (a brake before a
    /// conflict) count most, and the mean weight stays 1. Multiplies the student's entropy
    /// weights. 0 (the paper) weighs every token alike. Written only when not 0.
    #[serde(skip_serializing_if = "is_zero")]
    pub criticality: f64,
    /// Which root values the criticality spread g compares: `speed` (IDLE, FASTER,
    /// SLOWER — the default) or `all` (lane changes too, so a state where a lane change
    /// would be fatal counts as critical). Written only when not `speed`.
    #[serde(skip_serializing_if = "is_speed")]
    pub criticality_spread: Spread,
    /// Augmentation of the training grids: every background vehicle of a training window
    /// is moved along its heading by an offset drawn uniformly in ±`jitter` metres (one
    /// offset per vehicle for the whole window, from the epoch's seed), below the grid's
    /// 2 m cell — the perturbation under which the expert keeps its labels (`uwdt expert
    /// consistency --jitter`). 0 (the paper) trains on the recorded grids. Written only when
    /// not 0.
    #[serde(skip_serializing_if = "is_zero")]
    pub jitter: f64,
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

fn is_speed(s: &Spread) -> bool {
    *s == Spread::Speed
}

fn is_half(x: &f64) -> bool {
    *x == 0.5
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            epochs: 20,
            batch_size: 16,
            learning_rate: 1e-5,
            weight_decay: 5e-5,
            betas: [0.9, 0.999],
            adam_eps: 1e-8,
            warmup_ratio: 0.1,
            grad_clip: 0.25,
            gamma: 0.99,
            rtg_scale: 20.0,
            validation_fraction: 0.05,
            class_balance: 0.0,
            soft_labels: 0.0,
            soft_mix: 0.5,
            criticality: 0.0,
            criticality_spread: Spread::Speed,
            jitter: 0.0,
        }
    }
}

impl TrainConfig {
    pub fn validate(&self) -> Result<(), TrainError> {
        let bad = |f: &str, m: &str| Err(TrainError::Config(format!("train.{f}: {m}")));
        if !(1..=crate::MAX_EPOCHS).contains(&self.epochs) {
            return bad(
                "epochs",
                &format!("must be in [1, {}], got {}", crate::MAX_EPOCHS, self.epochs),
            );
        }
        if !(1..=crate::MAX_BATCH).contains(&self.batch_size) {
            return bad(
                "batch_size",
                &format!(
                    "must be in [1, {}], got {}",
                    crate::MAX_BATCH,
                    self.batch_size
                ),
            );
        }
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return bad("learning_rate", "must be > 0");
        }
        if !(self.weight_decay >= 0.0 && self.weight_decay.is_finite()) {
            return bad("weight_decay", "must be a finite number >= 0");
        }
        if !(self.adam_eps > 0.0 && self.adam_eps.is_finite()) {
            return bad("adam_eps", "must be a finite number > 0");
        }
        if !self.betas.iter().all(|b| (0.0..1.0).contains(b)) {
            return bad(
                "betas",
                &format!("must be two numbers in [0, 1), got {:?}", self.betas),
            );
        }
        if !(0.0..=1.0).contains(&self.warmup_ratio) {
            return bad("warmup_ratio", "must be in [0, 1]");
        }
        if !(self.grad_clip > 0.0 && self.grad_clip.is_finite()) {
            return bad("grad_clip", "must be > 0");
        }
        if !(self.gamma > 0.0 && self.gamma <= 1.0) {
            return bad("gamma", "must be in (0, 1]");
        }
        if !(self.rtg_scale > 0.0 && self.rtg_scale.is_finite()) {
            return bad("rtg_scale", "must be > 0");
        }
        if !(0.0..1.0).contains(&self.validation_fraction) {
            return bad("validation_fraction", "must be in [0, 1)");
        }
        if !(0.0..=2.0).contains(&self.jitter) {
            return bad("jitter", "must be in [0, 2] metres");
        }
        if !(0.0..=2.0).contains(&self.class_balance) {
            return bad("class_balance", "must be in [0, 2]");
        }
        if !(self.criticality.is_finite() && (0.0..=100.0).contains(&self.criticality)) {
            return bad("criticality", "must be in [0, 100] (0 = every step alike)");
        }
        if !(0.0..=1.0).contains(&self.soft_mix) {
            return bad("soft_mix", "must be in [0, 1]");
        }
        if !(self.soft_labels.is_finite() && self.soft_labels >= 0.0) {
            return bad(
                "soft_labels",
                "must be a temperature >= 0 (0 = the expert's labels)",
            );
        }
        Ok(())
    }
}

/// The student's weighting (Sec. IV-B). Defaults are the paper's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StudentConfig {
    /// Desired ratio between the largest and the smallest weight.
    pub r: f64,
    /// Weight ceiling after normalisation.
    pub w_max: f64,
    /// Entropies are floored here (nats).
    pub h_floor: f64,
}

impl StudentConfig {
    /// The weighting's own settings (the teacher's entropy range is checked when its
    /// report is read), so that a bad one is refused before any work.
    pub fn validate(&self) -> Result<(), TrainError> {
        let bad = |f: &str, m: String| Err(TrainError::Config(format!("student.{f}: {m}")));
        if !(self.r > 1.0 && self.r.is_finite()) {
            return bad("r", format!("must be a finite ratio > 1, got {}", self.r));
        }
        if !(self.w_max >= 1.0 && self.w_max.is_finite()) {
            return bad(
                "w_max",
                format!("must be a finite ceiling >= 1, got {}", self.w_max),
            );
        }
        if !(self.h_floor > 0.0 && self.h_floor.is_finite()) {
            return bad(
                "h_floor",
                format!("must be a finite entropy > 0 nats, got {}", self.h_floor),
            );
        }
        Ok(())
    }
}

impl Default for StudentConfig {
    fn default() -> Self {
        Self {
            r: 1.3,
            w_max: 1.5,
            h_floor: 1e-6,
        }
    }
}

/// The frozen teacher of a student run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TeacherInfo {
    pub run: PathBuf,
    pub range: EntropyRange,
    pub weights: EntropyWeights,
}

/// Which objective a run optimises.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Objective {
    /// Masked cross-entropy (eq. 5): the teacher, and the DT baseline.
    Dt,
    /// The same cross-entropy without return tokens (`model.return_token = false`): the
    /// BC-Transformer baseline.
    Bc,
    /// Entropy-weighted cross-entropy (eq. 6): the UWDT student.
    Uwdt {
        student: StudentConfig,
        teacher: TeacherInfo,
    },
}

/// Where the training data came from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DataInfo {
    pub dir: PathBuf,
    pub checksum: Option<String>,
    /// All episodes trained on (`dir`'s and those of `also`).
    pub episodes: usize,
    pub train_episodes: usize,
    pub validation_episodes: usize,
    /// Further datasets whose episodes followed `dir`'s (`train --also-data`); written only
    /// when there are any.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub also: Vec<ExtraData>,
}

/// A dataset joined to a run's main one.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExtraData {
    pub dir: PathBuf,
    pub checksum: Option<String>,
    pub episodes: usize,
}

/// Everything a run was made with (`config.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunConfig {
    pub uwdt_version: String,
    pub objective: Objective,
    pub model: ModelConfig,
    pub train: TrainConfig,
    pub data: DataInfo,
    /// Default target return at evaluation: the largest initial RTG of the training
    /// episodes (unscaled).
    pub target_return: f64,
}

#[derive(Serialize, Deserialize)]
struct Progress {
    epochs_done: usize,
    steps_done: usize,
    optimizer_t: u64,
    log_bytes: u64,
    seconds: f64,
}

impl HasLogBytes for Progress {
    fn log_bytes(&self) -> u64 {
        self.log_bytes
    }
}

/// Summary of a finished run (`summary.json`).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Summary {
    pub epochs: usize,
    pub steps: usize,
    pub seconds: f64,
    pub final_train_loss: f64,
    pub final_validation_loss: Option<f64>,
    pub final_validation_accuracy: Option<f64>,
    pub parameters: usize,
}

/// A frozen teacher and the weight mapping of a student run.
pub struct Teacher {
    pub model: Model,
    pub weights: EntropyWeights,
}

impl Teacher {
    /// The teacher's entropy at every slot of `batch` (evaluation mode).
    pub fn entropies(&self, batch: &Batch) -> Result<Vec<f64>, TrainError> {
        let (emb, _) = self
            .model
            .embed_slots(&batch.states, &batch.slots, &mut Mode::Eval)?;
        let logits = self.model.logits(&emb, &batch.steps, &mut Mode::Eval)?;
        Ok(distributions(&logits)?
            .into_iter()
            .map(|(_, h)| h)
            .collect())
    }

    /// Per-slot weights of a batch from the teacher's entropies (evaluation mode), with the
    /// batch's mean entropy and largest weight.
    pub fn weigh(&self, batch: &Batch) -> Result<(Vec<f32>, f64, f64), TrainError> {
        self.weigh_entropies(&self.entropies(batch)?, &batch.steps.valid)
    }

    /// [`Teacher::weigh`] from the slots' entropies `h`.
    pub fn weigh_entropies(
        &self,
        h: &[f64],
        valid: &[bool],
    ) -> Result<(Vec<f32>, f64, f64), TrainError> {
        let w = self.weights.weights(h, valid)?;
        let m = valid.iter().filter(|v| **v).count().max(1) as f64;
        let mean_h = h
            .iter()
            .zip(valid)
            .filter(|(_, v)| **v)
            .map(|(h, _)| h)
            .sum::<f64>()
            / m;
        let max_w = w.iter().fold(0f32, |a, b| a.max(*b)) as f64;
        Ok((w, mean_h, max_w))
    }
}

/// The frozen teacher's entropies per training window, computed once: a window's entropies
/// depend on nothing else (evaluation mode: no dropout, batch norm from running
/// statistics, every sample computed apart; equal to a pass over the whole batch to float
/// rounding), and an episode of at most K + m steps has only
/// m + 1 windows, so after the first epochs the student's updates need no teacher pass.
struct EntropyCache {
    k: usize,
    rtg_scale: f64,
    token: ActionToken,
    actions: usize,
    by_window: std::collections::HashMap<Window, Vec<f64>>,
}

impl EntropyCache {
    /// For the batches of `model` at `rtg_scale`, as the student's.
    fn new(model: &ModelConfig, rtg_scale: f64) -> Self {
        EntropyCache {
            k: model.context,
            rtg_scale,
            token: model.action_token,
            actions: model.actions,
            by_window: Default::default(),
        }
    }

    /// The teacher's entropy at every slot of the batch of `windows` (K slots each, as
    /// [`Sequences::batch`] lays them out), computing the windows not seen before in one
    /// batch of their own.
    fn entropies(
        &mut self,
        teacher: &Teacher,
        seqs: &Sequences,
        windows: &[Window],
    ) -> Result<Vec<f64>, TrainError> {
        let mut missing: Vec<Window> = Vec::new();
        for w in windows {
            if !self.by_window.contains_key(w) && !missing.contains(w) {
                missing.push(*w);
            }
        }
        if !missing.is_empty() {
            let batch = seqs.batch(
                &missing,
                self.k,
                self.rtg_scale,
                self.token,
                self.actions,
                None,
            )?;
            let h = teacher.entropies(&batch)?;
            for (w, h) in missing.iter().zip(h.chunks(self.k)) {
                self.by_window.insert(*w, h.to_vec());
            }
        }
        Ok(windows
            .iter()
            .flat_map(|w| self.by_window[w].iter().copied())
            .collect())
    }
}

/// Held-out scores of a model.
#[derive(Clone, Debug, PartialEq)]
pub struct ValidationScore {
    /// Mean unweighted cross-entropy.
    pub loss: f64,
    /// Share of steps whose most likely action is the label.
    pub accuracy: f64,
    /// Per action: the accuracy over the steps with that label (`None`: no such step).
    pub recall: Vec<Option<f64>>,
}

/// Unweighted cross-entropy, accuracy and per-action recall over windows (evaluation mode).
pub fn evaluate_loss(
    model: &Model,
    seqs: &Sequences,
    windows: &[Window],
    rtg_scale: f64,
) -> Result<ValidationScore, TrainError> {
    let (mut nll, mut hits, mut n) = (0f64, 0usize, 0usize);
    let na = model.config.actions;
    let (mut label_n, mut label_hits) = (vec![0usize; na], vec![0usize; na]);
    let k = model.config.context;
    for chunk in windows.chunks(64) {
        let batch = seqs.batch(
            chunk,
            k,
            rtg_scale,
            model.config.action_token,
            model.config.actions,
            None,
        )?;
        let (emb, _) = model.embed_slots(&batch.states, &batch.slots, &mut Mode::Eval)?;
        let logits = model.logits(&emb, &batch.steps, &mut Mode::Eval)?;
        for (i, (p, _)) in distributions(&logits)?.into_iter().enumerate() {
            if batch.steps.valid[i] {
                let t = batch.targets[i] as usize;
                nll -= p[t].max(1e-300).ln();
                let best = (0..p.len()).fold(0, |b, a| if p[a] > p[b] { a } else { b });
                hits += usize::from(best == t);
                n += 1;
                label_n[t] += 1;
                label_hits[t] += usize::from(best == t);
            }
        }
    }
    Ok(ValidationScore {
        loss: nll / n.max(1) as f64,
        accuracy: hits as f64 / n.max(1) as f64,
        recall: label_n
            .iter()
            .zip(&label_hits)
            .map(|(&n, &h)| (n > 0).then(|| h as f64 / n as f64))
            .collect(),
    })
}

/// What one update fits: the expert's labels, or (value distillation) a distribution per
/// slot, row-major `[slot][action]`.
#[derive(Clone, Copy, Debug)]
pub enum Targets<'a> {
    Labels,
    Soft(&'a [f32]),
}

/// One update: forward in training mode, weighted cross-entropy, backward, global-norm
/// clip, AdamW at `lr`, running batch-norm statistics. Returns (loss, gradient norm).
#[allow(clippy::too_many_arguments)]
pub fn train_step(
    model: &mut Model,
    opt: &mut AdamW,
    batch: &Batch,
    targets: Targets,
    weights: &[f32],
    lr: f64,
    grad_clip: f64,
    rng: &mut ChaCha20Rng,
) -> Result<(f64, f64), TrainError> {
    let mut mode = Mode::Train(rng);
    let (emb, stats) = model.embed_slots(&batch.states, &batch.slots, &mut mode)?;
    let logits = model.logits(&emb, &batch.steps, &mut mode)?;
    let loss = match targets {
        Targets::Labels => {
            weighted_cross_entropy(&logits, &batch.targets, &batch.steps.valid, weights)?
        }
        Targets::Soft(q) => soft_cross_entropy(&logits, q, &batch.steps.valid, weights)?,
    };
    let lv = loss.to_scalar::<f32>()? as f64;
    if !lv.is_finite() {
        return Ok((lv, f64::NAN));
    }
    let grads = loss.backward()?;
    let (norm, scale) = clip_scale(model.params(), &grads, grad_clip)?;
    opt.step(model.params(), &grads, lr, scale)?;
    model.update_running_stats(&stats);
    Ok((lv, norm))
}

/// Trains (or, with `resume`, continues) the run in `out`.
pub fn train(
    seqs: &Sequences,
    config: RunConfig,
    teacher: Option<&Teacher>,
    out: &Path,
    resume: bool,
    observer: &mut dyn TrainObserver,
) -> Result<Summary, TrainError> {
    config.train.validate()?;
    config.model.validate()?;
    let (mut run, restored) = RunDir::open::<_, Progress>(out, &config, resume)?;
    let tc = &config.train;
    let k = config.model.context;
    let mut model = Model::new(config.model.clone(), tc.seed)?;
    let mut opt = AdamW::new(tc.betas, tc.adam_eps, tc.weight_decay);
    let steps_per_epoch = seqs.train.len().div_ceil(tc.batch_size);
    let total = steps_per_epoch * tc.epochs;
    let warmup = (tc.warmup_ratio * total as f64).ceil() as usize;
    let mut progress = Progress {
        epochs_done: 0,
        steps_done: 0,
        optimizer_t: 0,
        log_bytes: 0,
        seconds: 0.0,
    };
    if let Some(mut r) = restored {
        model = Model::from_tensors(config.model.clone(), r.take("model")?, &r.file("model"))?;
        r.optimizer(
            "optimizer",
            &mut opt,
            r.progress.optimizer_t,
            model.params(),
        )?;
        progress = r.progress;
    }
    observer.start(progress.steps_done, total);
    let val_windows = seqs.validation_windows(k);
    let class_weights = seqs.class_weights(config.model.actions, tc.class_balance);
    let spread_mean = if tc.criticality > 0.0 {
        let m = seqs.mean_value_spread(tc.criticality_spread);
        if !(m > 0.0 && m.is_finite()) {
            return Err(TrainError::Config(format!(
                "train.criticality = {} needs the planner's root values, but every training \
                 step's values are equal (mean spread {m}): this dataset carries none to weigh by",
                tc.criticality
            )));
        }
        m
    } else {
        0.0
    };
    let mut step = progress.steps_done;
    let mut last_epoch: Option<EpochLog> = None;
    let mut entropy_cache = EntropyCache::new(&config.model, tc.rtg_scale);
    if let Some(t) = teacher.filter(|_| tc.jitter == 0.0) {
        // A cached window's entropies carry the last bits of the batch it was first
        // computed in, so a resumed run refills the cache as the finished epochs did:
        // the same windows in the same batches, hence the same bytes as an unbroken run.
        for epoch in 0..progress.epochs_done {
            let mut data_rng =
                ChaCha20Rng::seed_from_u64(uwdt_policy::episode_seed(tc.seed, epoch));
            for chunk in seqs.epoch_windows(k, &mut data_rng).chunks(tc.batch_size) {
                entropy_cache.entropies(t, seqs, chunk)?;
            }
        }
    }
    for epoch in progress.epochs_done..tc.epochs {
        let t0 = std::time::Instant::now();
        let epoch_seed = uwdt_policy::episode_seed(tc.seed, epoch);
        let mut data_rng = ChaCha20Rng::seed_from_u64(epoch_seed);
        let mut drop_rng = ChaCha20Rng::seed_from_u64(epoch_seed);
        drop_rng.set_stream(1);
        let windows = seqs.epoch_windows(k, &mut data_rng);
        let (mut loss_sum, mut n_steps) = (0f64, 0usize);
        for chunk in windows.chunks(tc.batch_size) {
            let jitter = (tc.jitter > 0.0).then_some((tc.jitter, epoch_seed));
            let batch = seqs.batch(
                chunk,
                k,
                tc.rtg_scale,
                config.model.action_token,
                config.model.actions,
                jitter,
            )?;
            let (weights, h_mean, w_top) = match teacher {
                // jittered grids are new every epoch: the teacher sees the batch itself
                Some(t) if jitter.is_some() => {
                    let (w, h, m) = t.weigh(&batch)?;
                    (w, Some(h), Some(m))
                }
                Some(t) => {
                    let h = entropy_cache.entropies(t, seqs, chunk)?;
                    let (w, h, m) = t.weigh_entropies(&h, &batch.steps.valid)?;
                    (w, Some(h), Some(m))
                }
                None => (vec![1.0; batch.targets.len()], None, None),
            };
            let criticality = (tc.criticality > 0.0).then(|| {
                seqs.criticality_weights(
                    chunk,
                    k,
                    tc.criticality,
                    spread_mean,
                    tc.criticality_spread,
                )
            });
            let weights = sample_weights(
                &weights,
                &batch.targets,
                &class_weights,
                criticality.as_deref(),
            );
            let lr = learning_rate(tc.learning_rate, warmup, step);
            let soft = (tc.soft_labels > 0.0).then(|| {
                seqs.soft_targets(chunk, k, config.model.actions, tc.soft_labels, tc.soft_mix)
            });
            let (lv, norm) = train_step(
                &mut model,
                &mut opt,
                &batch,
                soft.as_deref().map_or(Targets::Labels, Targets::Soft),
                &weights,
                lr,
                tc.grad_clip,
                &mut drop_rng,
            )?;
            if !lv.is_finite() {
                return Err(TrainError::Diverged(format!(
                    "loss is {lv} at update {step}"
                )));
            }
            let sl = StepLog {
                epoch,
                step,
                loss: lv,
                lr,
                grad_norm: norm,
                teacher_entropy: h_mean,
                max_weight: w_top,
            };
            let mut v = serde_json::to_value(&sl).expect("serialisable");
            v["kind"] = "step".into();
            run.log(&v)?;
            observer.step(&sl);
            loss_sum += lv;
            n_steps += 1;
            step += 1;
        }
        let score = if val_windows.is_empty() {
            None
        } else {
            Some(evaluate_loss(&model, seqs, &val_windows, tc.rtg_scale)?)
        };
        let secs = t0.elapsed().as_secs_f64();
        let el = EpochLog {
            epoch,
            steps: n_steps,
            train_loss: loss_sum / n_steps.max(1) as f64,
            validation_loss: score.as_ref().map(|s| s.loss),
            validation_accuracy: score.as_ref().map(|s| s.accuracy),
            validation_recall: score.map_or(Vec::new(), |s| s.recall),
            seconds: secs,
            steps_per_s: n_steps as f64 / secs.max(1e-9),
        };
        let mut v = serde_json::to_value(&el).expect("serialisable");
        v["kind"] = "epoch".into();
        run.log(&v)?;
        progress = Progress {
            epochs_done: epoch + 1,
            steps_done: step,
            optimizer_t: opt.t,
            log_bytes: run.log_bytes(),
            seconds: progress.seconds + secs,
        };
        save_checkpoint(&run, &model, &opt, &progress)?;
        observer.epoch(&el);
        last_epoch = Some(el);
    }
    let last = match last_epoch {
        Some(e) => e,
        None => {
            // resumed a finished run: report from the log's last epoch line
            let log_file = out.join("log.jsonl");
            let text = uwdt_store::read_to_string(&log_file).map_err(io(&log_file))?;
            let line = text
                .lines()
                .rev()
                .find(|l| l.contains("\"kind\":\"epoch\""))
                .ok_or_else(|| {
                    TrainError::Resume(format!("{} has no finished epoch", log_file.display()))
                })?;
            serde_json::from_str(line).map_err(|e| TrainError::Io {
                file: log_file.clone(),
                message: e.to_string(),
            })?
        }
    };
    let summary = Summary {
        epochs: tc.epochs,
        steps: step,
        seconds: progress.seconds,
        final_train_loss: last.train_loss,
        final_validation_loss: last.validation_loss,
        final_validation_accuracy: last.validation_accuracy,
        parameters: model.n_params(),
    };
    write_atomic(
        &out.join("summary.json"),
        serde_json::to_string_pretty(&summary)
            .expect("serialisable")
            .as_bytes(),
    )?;
    Ok(summary)
}

fn save_checkpoint(
    run: &RunDir,
    model: &Model,
    opt: &AdamW,
    progress: &Progress,
) -> Result<(), TrainError> {
    let mut tensors = crate::run_dir::Tensors::new();
    tensors.insert("model".into(), model.tensors()?);
    tensors.insert("optimizer".into(), opt.state()?);
    run.checkpoint(progress, &tensors)?;
    // the run's policy: the last finished epoch's weights
    let cur = run.out.join("checkpoint");
    let from = cur.join("model.safetensors");
    let bytes = uwdt_store::read(&from).map_err(io(&from))?;
    write_atomic(&run.out.join("model.safetensors"), &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The criticality weight is a non-negative, finite factor; anything else names the
    /// field.
    #[test]
    fn criticality_outside_its_range_is_refused_by_name() {
        for c in [-1.0, f64::NAN, 1e9] {
            let tc = TrainConfig {
                criticality: c,
                ..Default::default()
            };
            let e = tc.validate().unwrap_err().to_string();
            assert!(e.contains("train.criticality"), "{e}");
        }
        let ok = TrainConfig {
            criticality: 10.0,
            ..Default::default()
        };
        assert!(ok.validate().is_ok());
    }

    /// The cached entropies are those of the teacher's pass over the batch itself, at every
    /// valid slot, in every epoch — to float rounding: the kernels' blocking follows the
    /// batch's size, so a window computed in another batch differs in the last bits
    /// (measured: ~1e-9 relative on the paper's network).
    #[test]
    fn cached_teacher_entropies_equal_the_batch_pass() {
        let (dir, data) = crate::sequence::expert_dataset("entropy-cache", 3, 10, 2);
        // the paper's network: the kernels' blocking is that of a real student's batches
        let model = ModelConfig::default();
        let seqs = Sequences::new(data, 0.99, 0.0, 0, &model).unwrap();
        let teacher = Teacher {
            model: Model::new(model.clone(), 5).unwrap(),
            weights: EntropyWeights::new(
                &EntropyRange {
                    h_min: 0.1,
                    h_max: 1.5,
                },
                1.3,
                1.5,
                1e-6,
            )
            .unwrap(),
        };
        let mut cache = EntropyCache::new(&model, 20.0);
        let mut rng = ChaCha20Rng::seed_from_u64(1);
        for _epoch in 0..4 {
            let windows = seqs.epoch_windows(model.context, &mut rng);
            for chunk in windows.chunks(4) {
                let batch = seqs
                    .batch(chunk, model.context, 20.0, model.action_token, 5, None)
                    .unwrap();
                let direct = teacher.entropies(&batch).unwrap();
                let cached = cache.entropies(&teacher, &seqs, chunk).unwrap();
                assert_eq!(cached.len(), direct.len());
                for ((c, d), v) in cached.iter().zip(&direct).zip(&batch.steps.valid) {
                    if *v {
                        assert!((c - d).abs() <= 1e-6 * d.abs().max(1e-3), "{c} vs {d}");
                    }
                }
            }
        }
        // at most 3 windows of K = 20 in an episode of at most 22 steps
        assert!(cache.by_window.len() <= 3 * 10, "{}", cache.by_window.len());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
