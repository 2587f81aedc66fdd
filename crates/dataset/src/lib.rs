//! # uwdt-dataset — the offline dataset
//!
//! Expert (MCTS) episodes of the paper's scenario, written in checksummed shards
//! ([`format`]), each made atomically (temp file + rename), so generation can be killed at any
//! moment and resumed with the same arguments into a byte-identical dataset. A run can be
//! split across machines (`part i of n` takes shards `k ≡ i (mod n)`) and the parts merged.
//! Per step the dataset keeps every vehicle's pose (so every occupancy grid can be
//! recomputed exactly), the action, raw and normalised reward, termination, truncation, ego
//! speed and lane, the arrival flag and the MCTS root statistics. See `docs/dataset.md`.

pub mod export;
pub mod format;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use uwdt_expert::{MctsConfig, MctsPolicy};
use uwdt_policy::{episode_seed, Policy, PolicyFactory};
use uwdt_sim::observation::{GridConfig, OccupancyGrid, Pose};
use uwdt_sim::scenario::{Density, ScenarioConfig, ScenarioError};
use uwdt_sim::{MetaAction, Observation, ObservationKind, RoadNetwork, Role};

/// One decision step of an expert episode.
#[derive(Clone, Debug, PartialEq)]
pub struct StepData {
    /// The expert's decision: the label.
    pub action: u8,
    /// The action the ego executed: the label, or with probability `dart_epsilon` a
    /// uniformly drawn one (then `reward`, the next poses etc. follow from it).
    pub executed: u8,
    pub reward: f64,
    pub raw_reward: f64,
    pub terminated: bool,
    pub truncated: bool,
    /// Sticky arrival flag after the step.
    pub arrived: bool,
    /// Ego speed after the step [m/s].
    pub speed: f64,
    /// Ego lane after the step: (road id, lane id) in the network's graph order.
    pub lane: (u8, u8),
    /// MCTS root visit counts and mean returns per action, at this decision.
    pub visits: [u32; 5],
    pub values: [f64; 5],
}

/// One expert episode.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeData {
    /// Position in the run; its scenario seed is `episode_seed(run_seed, index)`.
    pub index: u32,
    pub seed: u64,
    pub n_circ: u8,
    pub n_interact: u8,
    pub crashed: bool,
    pub arrived: bool,
    pub roles: Vec<Role>,
    /// `(n_steps + 1) × n_vehicles` poses, row t = before decision t + 1.
    pub poses: Vec<Pose>,
    pub steps: Vec<StepData>,
}

impl EpisodeData {
    pub fn n_vehicles(&self) -> usize {
        self.roles.len()
    }

    /// The vehicles' poses before decision `t + 1` (`t = n_steps`: after the last).
    pub fn poses_at(&self, t: usize) -> &[Pose] {
        let n = self.n_vehicles();
        &self.poses[t * n..(t + 1) * n]
    }

    /// The occupancy grid the policy saw before decision `t + 1`.
    pub fn observation(&self, net: &RoadNetwork, grid: &OccupancyGrid, t: usize, out: &mut [f32]) {
        grid.observe_poses(net, self.poses_at(t), out);
    }

    pub fn density(&self) -> Density {
        Density::of_n_interact(self.n_interact as usize)
    }

    pub fn episode_return(&self) -> f64 {
        self.steps.iter().map(|s| s.reward).sum()
    }
}

/// Errors of dataset files, each naming the file.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// The OS error is the `source`, so a printed chain shows it once.
    #[error("{}", file.display())]
    Io {
        file: PathBuf,
        source: std::io::Error,
    },
    #[error("{file}: {message}")]
    Corrupt { file: PathBuf, message: String },
    #[error("{file}: dataset format version {found} is not supported (this uwdt reads version {expected})")]
    Version {
        file: PathBuf,
        found: u32,
        expected: u32,
    },
    #[error("{file}: {message}")]
    Mismatch { file: PathBuf, message: String },
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error(transparent)]
    Expert(#[from] uwdt_expert::MctsConfigError),
    /// Another process holds the folder's lock.
    #[error("{0}")]
    Busy(String),
    #[error("dataset setting `{field}`: {message}")]
    Setting {
        field: &'static str,
        message: String,
    },
}

fn io(file: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io {
        file: file.to_path_buf(),
        source,
    }
}

/// Most episodes one dataset may hold (a bound on every count read from a flag or a file
/// before anything is allocated for it).
pub const MAX_EPISODES: usize = 10_000_000;

/// An episode count out of [1, [`MAX_EPISODES`]]: what every command and study setting
/// that counts episodes refuses (results are kept per episode).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("{0}: expected 1 to {MAX_EPISODES}")]
pub struct EpisodeCount(pub usize);

/// `n` if it is an episode count within [1, [`MAX_EPISODES`]].
pub fn check_episode_count(n: usize) -> Result<usize, EpisodeCount> {
    if (1..=MAX_EPISODES).contains(&n) {
        Ok(n)
    } else {
        Err(EpisodeCount(n))
    }
}

/// What a dataset is made of: everything that determines its bytes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetSpec {
    pub seed: u64,
    pub episodes: usize,
    pub shard_size: usize,
    pub scenario: ScenarioConfig,
    pub expert: MctsConfig,
    /// DART (Laskey et al., 2017): the probability that the ego executes a uniformly drawn
    /// action instead of the expert's at a step; the label stays the expert's. 0 records the
    /// expert's own roll-outs.
    #[serde(default)]
    pub dart_epsilon: f64,
    /// What a noised step executes.
    #[serde(default)]
    pub dart_noise: DartNoise,
    /// With `dart_noise = "policy"`: which policy executes the noised steps (a name that
    /// identifies it, e.g. a run folder and its model's checksum).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub behaviour: Option<String>,
}

/// The action a DART-noised step executes instead of the expert's.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DartNoise {
    /// One of the five actions, uniformly.
    #[default]
    Uniform,
    /// FASTER: the error a learner trained on this expert makes most (it keeps going where
    /// the expert would wait or brake), so the data shows the expert recovering from it.
    Faster,
    /// The action of a behaviour policy (a learner): with `dart_epsilon = 1` the data is the
    /// learner's own roll-outs with the expert's labels — one DAgger relabelling round.
    Policy,
}

impl DatasetSpec {
    /// Checks the expert's settings and the noise level.
    pub fn validate(&self) -> Result<(), DatasetError> {
        self.expert.validate()?;
        if (self.dart_noise == DartNoise::Policy) != self.behaviour.is_some() {
            return Err(DatasetError::Setting {
                field: "behaviour",
                message: "a behaviour policy is named exactly when dart_noise = \"policy\"".into(),
            });
        }
        if !(0.0..=1.0).contains(&self.dart_epsilon) {
            return Err(DatasetError::Setting {
                field: "dart_epsilon",
                message: format!("must be a probability in [0, 1], got {}", self.dart_epsilon),
            });
        }
        if !(1..=MAX_EPISODES).contains(&self.episodes) {
            return Err(DatasetError::Setting {
                field: "episodes",
                message: format!("must be in [1, {MAX_EPISODES}], got {}", self.episodes),
            });
        }
        if !(1..=MAX_EPISODES).contains(&self.shard_size) {
            return Err(DatasetError::Setting {
                field: "shard_size",
                message: format!("must be in [1, {MAX_EPISODES}], got {}", self.shard_size),
            });
        }
        Ok(())
    }

    pub fn n_shards(&self) -> usize {
        self.episodes.div_ceil(self.shard_size)
    }

    /// Hash of the canonical JSON of the spec: shards carry it, so shards of different
    /// configurations are never mixed.
    pub fn config_hash(&self) -> u64 {
        let v = serde_json::json!({ "format_version": format::VERSION, "spec": self });
        format::fnv1a64(
            serde_json::to_string(&v)
                .expect("spec serialises")
                .as_bytes(),
        )
    }

    pub fn shard_episodes(&self, k: usize) -> std::ops::Range<usize> {
        k * self.shard_size..((k + 1) * self.shard_size).min(self.episodes)
    }
}

/// Counts written into the metadata of a complete dataset.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Counts {
    pub episodes: usize,
    pub steps: usize,
    pub crashed: usize,
    pub arrived: usize,
}

/// `meta.json` of a dataset folder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Meta {
    pub format: String,
    pub format_version: u32,
    pub uwdt_version: String,
    pub config_hash: String,
    pub spec: DatasetSpec,
    /// `Some((i, n))`: this folder holds part i of n (shards k with k % n == i).
    pub part: Option<(usize, usize)>,
    pub n_shards: usize,
    /// Set once every shard of the folder is present.
    pub complete: bool,
    pub counts: Option<Counts>,
    /// FNV-1a over the shard checksums in order, once complete.
    pub checksum: Option<String>,
}

pub const META: &str = "meta.json";
pub const FORMAT: &str = "uwdt-expert-dataset";

pub fn shard_name(k: usize) -> String {
    format!("shard-{k:05}.uwds")
}

impl Meta {
    pub fn new(spec: DatasetSpec, part: Option<(usize, usize)>) -> Self {
        Self {
            format: FORMAT.into(),
            format_version: format::VERSION,
            uwdt_version: env!("CARGO_PKG_VERSION").into(),
            config_hash: format!("{:016x}", spec.config_hash()),
            n_shards: spec.n_shards(),
            spec,
            part,
            complete: false,
            counts: None,
            checksum: None,
        }
    }

    /// Shards this folder is responsible for.
    pub fn shards(&self) -> Vec<usize> {
        (0..self.n_shards)
            .filter(|k| self.part.is_none_or(|(i, n)| k % n == i))
            .collect()
    }

    pub fn read(dir: &Path) -> Result<Self, DatasetError> {
        let file = dir.join(META);
        let text = uwdt_store::read_to_string(&file).map_err(io(&file))?;
        Self::parse(&text, &file)
    }

    /// Parses and checks the text of a `meta.json` (`file` names it in errors).
    pub fn parse(text: &str, file: &Path) -> Result<Self, DatasetError> {
        let file = file.to_path_buf();
        let m: Meta = uwdt_store::from_json(text).map_err(|e| DatasetError::Corrupt {
            file: file.clone(),
            message: format!("not a dataset metadata file: {e}"),
        })?;
        if m.format != FORMAT {
            return Err(DatasetError::Corrupt {
                file,
                message: format!("format {:?} is not {FORMAT:?}", m.format),
            });
        }
        if m.format_version != format::VERSION {
            return Err(DatasetError::Version {
                file,
                found: m.format_version,
                expected: format::VERSION,
            });
        }
        if m.config_hash != format!("{:016x}", m.spec.config_hash()) {
            return Err(DatasetError::Mismatch {
                file,
                message: format!(
                    "config_hash does not match the recorded spec (edited by hand, or written by a uwdt whose dataset settings differ from this one's; it says uwdt {})",
                    m.uwdt_version
                ),
            });
        }
        // every count is bounded before anything is allocated for it
        if let Err(e) = m.spec.validate() {
            return Err(DatasetError::Corrupt {
                file,
                message: e.to_string(),
            });
        }
        let corrupt = |message: String| DatasetError::Corrupt {
            file: file.clone(),
            message,
        };
        if m.n_shards != m.spec.n_shards() {
            return Err(corrupt(format!(
                "n_shards = {} does not match the spec ({} episodes in shards of {}: {} shards)",
                m.n_shards,
                m.spec.episodes,
                m.spec.shard_size,
                m.spec.n_shards()
            )));
        }
        if let Some((i, n)) = m.part {
            if !(n >= 1 && i < n && n <= m.n_shards) {
                return Err(corrupt(format!(
                    "part = [{i}, {n}]: expected part i of n with i < n and 1 <= n <= n_shards ({})",
                    m.n_shards
                )));
            }
        }
        if let Some(c) = &m.counts {
            if c.episodes > m.spec.episodes || c.crashed > c.episodes || c.arrived > c.episodes {
                return Err(corrupt(format!(
                    "counts {c:?}: more episodes than the spec's {}, or more crashed or arrived than episodes",
                    m.spec.episodes
                )));
            }
        }
        Ok(m)
    }

    pub fn write(&self, dir: &Path) -> Result<(), DatasetError> {
        let text = serde_json::to_string_pretty(self).expect("meta serialises") + "\n";
        write_atomic(&dir.join(META), text.as_bytes())
    }
}

/// Writes a file atomically (`uwdt_store::write_atomic`).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DatasetError> {
    uwdt_store::write_atomic(path, bytes).map_err(DatasetError::from)
}

impl From<uwdt_store::StoreError> for DatasetError {
    fn from(e: uwdt_store::StoreError) -> Self {
        match e {
            uwdt_store::StoreError::Io { path, source } => DatasetError::Io { file: path, source },
            e @ uwdt_store::StoreError::NotRegular { .. } => DatasetError::Corrupt {
                file: e.path().to_path_buf(),
                message: "not a regular file: refusing to replace it".into(),
            },
            e @ uwdt_store::StoreError::Busy { .. } => DatasetError::Busy(e.to_string()),
        }
    }
}

/// Plays one expert episode and records it.
pub fn expert_episode(
    spec: &DatasetSpec,
    net: &Arc<RoadNetwork>,
    policy: &mut MctsPolicy,
    mut behaviour: Option<&mut (dyn Policy + 'static)>,
    index: usize,
) -> Result<EpisodeData, DatasetError> {
    let seed = episode_seed(spec.seed, index);
    let s = spec.scenario.sample(net, seed, None)?;
    let mut world = s.world;
    policy.begin_episode(seed);
    if let Some(b) = behaviour.as_deref_mut() {
        b.begin_episode(seed);
    }
    let mut poses: Vec<Pose> = world.vehicles.iter().map(Pose::of).collect();
    let mut steps = Vec::new();
    // the noise has its own stream, so a noise-free dataset does not depend on it
    let mut noise = ChaCha20Rng::seed_from_u64(seed ^ 0x4441_5254_0000_0000);
    loop {
        let (action, stats) = policy.plan(&world);
        // a behaviour policy decides at every step (its context must follow the episode)
        let proposed = behaviour.as_deref_mut().map(|b| {
            let kind = b.observation();
            let obs = (kind != ObservationKind::None).then(|| Observation::of(kind, &world));
            b.decide(&world, obs.as_ref()).action
        });
        let executed = if spec.dart_epsilon > 0.0 && noise.gen_bool(spec.dart_epsilon) {
            match spec.dart_noise {
                DartNoise::Uniform => {
                    MetaAction::from_id(noise.gen_range(0..5)).expect("action id")
                }
                DartNoise::Faster => MetaAction::Faster,
                DartNoise::Policy => proposed.expect("behaviour checked by generate"),
            }
        } else {
            action
        };
        let r = world.step(executed);
        if let Some(b) = behaviour.as_deref_mut() {
            b.observe_reward(r.reward);
        }
        poses.extend(world.vehicles.iter().map(Pose::of));
        steps.push(StepData {
            action: action.id() as u8,
            executed: executed.id() as u8,
            reward: r.reward,
            raw_reward: r.raw_reward,
            terminated: r.terminated,
            truncated: r.truncated,
            arrived: r.info.arrived,
            speed: r.info.speed,
            lane: (r.info.lane_index.road, r.info.lane_index.id),
            visits: stats.visits,
            values: stats.values,
        });
        if r.done() {
            return Ok(EpisodeData {
                index: index as u32,
                seed,
                n_circ: s.info.n_circ as u8,
                n_interact: s.info.n_interact as u8,
                crashed: r.info.crashed,
                arrived: r.info.arrived,
                roles: world.vehicles.iter().map(|v| v.role).collect(),
                poses,
                steps,
            });
        }
    }
}

/// Reads and verifies one shard of a dataset folder.
pub fn read_shard(dir: &Path, meta: &Meta, k: usize) -> Result<Vec<EpisodeData>, DatasetError> {
    Ok(read_shard_summed(dir, meta, k)?.1)
}

/// [`read_shard`], with the shard's own checksum (what `meta.json`'s checksum sums).
fn read_shard_summed(
    dir: &Path,
    meta: &Meta,
    k: usize,
) -> Result<(u64, Vec<EpisodeData>), DatasetError> {
    let file = dir.join(shard_name(k));
    let bytes = uwdt_store::read(&file).map_err(io(&file))?;
    let (h, eps) = format::decode(&bytes, &file)?;
    let want = meta.spec.config_hash();
    if h.config_hash != want {
        return Err(DatasetError::Mismatch {
            file,
            message: format!(
                "shard of a different configuration (config hash {:016x}, dataset {want:016x})",
                h.config_hash
            ),
        });
    }
    let range = meta.spec.shard_episodes(k);
    if h.shard_index as usize != k
        || eps.len() != range.len()
        || eps
            .iter()
            .zip(range.clone())
            .any(|(e, i)| e.index as usize != i)
    {
        return Err(DatasetError::Mismatch {
            file,
            message: format!("holds episodes other than {range:?} of shard {k}"),
        });
    }
    Ok((h.checksum, eps))
}

/// Progress of [`generate`].
pub trait Progress: Sync {
    fn episode_done(&self);
}

impl<F: Fn() + Sync> Progress for F {
    fn episode_done(&self) {
        self()
    }
}

/// Outcome of a [`generate`] call.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GenerateReport {
    pub shards_total: usize,
    pub shards_existing: usize,
    pub shards_written: usize,
}

/// Generates (or resumes) the dataset `spec` into `dir`: every missing shard of this part
/// is made in parallel over episodes and written atomically; existing shards are verified
/// and kept. Same arguments, same bytes.
pub fn generate(
    dir: &Path,
    spec: &DatasetSpec,
    part: Option<(usize, usize)>,
    net: &Arc<RoadNetwork>,
    progress: &dyn Progress,
) -> Result<GenerateReport, DatasetError> {
    generate_with(dir, spec, part, net, None, progress)
}

/// [`generate`] with the behaviour policy that `dart_noise = "policy"` executes.
pub fn generate_with(
    dir: &Path,
    spec: &DatasetSpec,
    part: Option<(usize, usize)>,
    net: &Arc<RoadNetwork>,
    behaviour: Option<&dyn PolicyFactory>,
    progress: &dyn Progress,
) -> Result<GenerateReport, DatasetError> {
    use rayon::prelude::*;
    spec.scenario.validate(net)?;
    spec.validate()?;
    if (spec.dart_noise == DartNoise::Policy) != behaviour.is_some() {
        return Err(DatasetError::Setting {
            field: "behaviour",
            message: "dart_noise = \"policy\" needs a behaviour policy, and only it".into(),
        });
    }
    check_output_folder(dir)?;
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    // one generator per folder: a second one fails at once, naming the first
    let _lock = uwdt_store::lock_folder(dir, "generate")?;
    let meta = Meta::new(spec.clone(), part);
    let mfile = dir.join(META);
    if mfile.exists() {
        let old = Meta::read(dir)?;
        if old.spec != meta.spec || old.part != meta.part {
            let differ = uwdt_store::differing_fields(
                &serde_json::json!({"spec": &old.spec, "part": old.part}),
                &serde_json::json!({"spec": &meta.spec, "part": meta.part}),
            );
            return Err(DatasetError::Mismatch {
                file: mfile,
                message: format!(
                    "this folder holds a dataset made with other arguments ({}); use another --out",
                    differ.join(", ")
                ),
            });
        }
    } else {
        meta.write(dir)?;
    }
    // leftovers of an interrupted write: only uwdt's own temporaries, never a user's file
    for e in std::fs::read_dir(dir).map_err(io(dir))?.flatten() {
        if uwdt_store::is_temporary(&e.path()) {
            let _ = std::fs::remove_file(e.path());
        }
    }
    let shards = meta.shards();
    let mut report = GenerateReport {
        shards_total: shards.len(),
        ..Default::default()
    };
    let hash = spec.config_hash();
    let template = MctsPolicy::new(spec.expert.clone())?;
    for &k in &shards {
        let file = dir.join(shard_name(k));
        if file.exists() {
            read_shard(dir, &meta, k)?;
            report.shards_existing += 1;
            for _ in spec.shard_episodes(k) {
                progress.episode_done();
            }
            continue;
        }
        let eps: Vec<EpisodeData> = spec
            .shard_episodes(k)
            .into_par_iter()
            .map_init(
                || (template.clone(), behaviour.map(|f| f.build())),
                |(p, b), i| {
                    let e = expert_episode(spec, net, p, b.as_deref_mut(), i);
                    progress.episode_done();
                    e
                },
            )
            .collect::<Result<_, _>>()?;
        // what a reader would refuse is never written: a faulty writer fails here, at once
        for (i, e) in eps.iter().enumerate() {
            format::check_values(e).map_err(|m| DatasetError::Corrupt {
                file: file.clone(),
                message: format!("episode {i} as generated: {m}"),
            })?;
        }
        write_atomic(&file, &format::encode(hash, k as u32, &eps))?;
        report.shards_written += 1;
    }
    finish(dir, &meta)?;
    Ok(report)
}

/// A folder a dataset may be written into: absent, empty, or a dataset already (one to
/// resume, or to refuse with its differences). Anything else is a user's folder.
fn check_output_folder(dir: &Path) -> Result<(), DatasetError> {
    let refuse = |message: &str| {
        Err(DatasetError::Mismatch {
            file: dir.to_path_buf(),
            message: message.into(),
        })
    };
    match std::fs::metadata(dir) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(io(dir)(e)),
        Ok(m) if !m.is_dir() => {
            refuse("is a file, not a folder: a dataset is a folder of shards; use another --out")
        }
        Ok(_) if dir.join(META).exists() => Ok(()),
        Ok(_) => {
            let foreign = std::fs::read_dir(dir).map_err(io(dir))?.flatten().any(|e| {
                let p = e.path();
                !uwdt_store::is_temporary(&p) && e.file_name() != uwdt_store::LOCK_FILE
            });
            if foreign {
                refuse("holds files but no dataset (no meta.json): a dataset is written only into an empty folder or one it resumes; use another --out")
            } else {
                Ok(())
            }
        }
    }
}

/// Verifies every shard of the folder and writes the complete metadata (counts, checksum).
pub fn finish(dir: &Path, meta: &Meta) -> Result<Meta, DatasetError> {
    let mut counts = Counts::default();
    let mut sums = Vec::new();
    for k in meta.shards() {
        let file = dir.join(shard_name(k));
        let bytes = uwdt_store::read(&file).map_err(io(&file))?;
        let (h, eps) = format::decode(&bytes, &file)?;
        if h.config_hash != meta.spec.config_hash() {
            return Err(DatasetError::Mismatch {
                file,
                message: "shard of a different configuration".into(),
            });
        }
        sums.extend_from_slice(&h.checksum.to_le_bytes());
        for e in &eps {
            counts.episodes += 1;
            counts.steps += e.steps.len();
            counts.crashed += e.crashed as usize;
            counts.arrived += e.arrived as usize;
        }
    }
    let mut m = meta.clone();
    m.complete = true;
    m.counts = Some(counts);
    m.checksum = Some(format!("{:016x}", format::fnv1a64(&sums)));
    m.write(dir)?;
    Ok(m)
}

/// A complete dataset, loaded.
pub struct Dataset {
    pub meta: Meta,
    pub episodes: Vec<EpisodeData>,
}

impl Dataset {
    /// Opens a complete (unsplit or merged) dataset and verifies every shard.
    pub fn open(dir: &Path) -> Result<Self, DatasetError> {
        let meta = Meta::read(dir)?;
        let mfile = dir.join(META);
        if meta.part.is_some() {
            return Err(DatasetError::Mismatch { file: mfile, message: "this folder is one part of a split run: merge the parts first (uwdt dataset merge)".into() });
        }
        if !meta.complete {
            return Err(DatasetError::Mismatch { file: mfile, message: "the dataset is incomplete: re-run the same `uwdt generate` command to finish it".into() });
        }
        // bounded by MAX_EPISODES (the spec was validated when read)
        let mut episodes = Vec::with_capacity(meta.spec.episodes);
        let mut sums = Vec::new();
        for k in meta.shards() {
            let (sum, eps) = read_shard_summed(dir, &meta, k)?;
            sums.extend_from_slice(&sum.to_le_bytes());
            episodes.extend(eps);
        }
        if let Err(message) = verify_counts(&meta, &episodes) {
            return Err(DatasetError::Mismatch {
                file: mfile,
                message,
            });
        }
        let sum = format!("{:016x}", format::fnv1a64(&sums));
        if meta.checksum.as_deref() != Some(sum.as_str()) {
            return Err(DatasetError::Mismatch {
                file: mfile,
                message: format!(
                    "field `checksum` is {}, but the shards sum to {sum}: the metadata was edited or belongs to other shards",
                    meta.checksum.as_deref().unwrap_or("missing")
                ),
            });
        }
        Ok(Self { meta, episodes })
    }
}

fn verify_counts(meta: &Meta, eps: &[EpisodeData]) -> Result<(), String> {
    let c = meta.counts.clone().unwrap_or_default();
    let held = Counts {
        episodes: eps.len(),
        steps: eps.iter().map(|e| e.steps.len()).sum(),
        crashed: eps.iter().filter(|e| e.crashed).count(),
        arrived: eps.iter().filter(|e| e.arrived).count(),
    };
    if c != held {
        return Err(format!(
            "field `counts` says {} episodes / {} steps / {} crashed / {} arrived, the shards hold {} / {} / {} / {}",
            c.episodes, c.steps, c.crashed, c.arrived, held.episodes, held.steps, held.crashed, held.arrived
        ));
    }
    Ok(())
}

/// Merges the parts of a split run into `out` (which must not exist or be empty): all parts
/// must have the same spec, cover every shard exactly once, and be complete.
pub fn merge(parts: &[PathBuf], out: &Path) -> Result<Meta, DatasetError> {
    let mut spec: Option<(DatasetSpec, PathBuf)> = None;
    let mut found: std::collections::BTreeMap<usize, PathBuf> = Default::default();
    for dir in parts {
        let m = Meta::read(dir)?;
        let mfile = dir.join(META);
        match &spec {
            None => spec = Some((m.spec.clone(), mfile.clone())),
            Some((s, first)) if *s != m.spec => {
                let differ = match (serde_json::to_value(s), serde_json::to_value(&m.spec)) {
                    (Ok(a), Ok(b)) => uwdt_store::differing_fields(&a, &b),
                    _ => Vec::new(),
                };
                return Err(DatasetError::Mismatch {
                    file: mfile,
                    message: format!(
                        "made with other arguments than {} ({})",
                        first.display(),
                        differ.join(", ")
                    ),
                });
            }
            _ => {}
        }
        if !m.complete {
            return Err(DatasetError::Mismatch {
                file: mfile,
                message:
                    "this part is incomplete: finish it with the same `uwdt generate` command first"
                        .into(),
            });
        }
        for k in m.shards() {
            if let Some(prev) = found.insert(k, dir.clone()) {
                return Err(DatasetError::Mismatch {
                    file: dir.join(shard_name(k)),
                    message: format!("shard {k} is also in {}", prev.display()),
                });
            }
        }
    }
    let Some((spec, first)) = spec else {
        return Err(DatasetError::Mismatch {
            file: out.to_path_buf(),
            message: "no parts given".into(),
        });
    };
    let meta = Meta::new(spec, None);
    if let Some(k) = (0..meta.n_shards).find(|k| !found.contains_key(k)) {
        return Err(DatasetError::Mismatch {
            file: first,
            message: format!("shard {k} is in none of the parts"),
        });
    }
    std::fs::create_dir_all(out).map_err(io(out))?;
    if out.join(META).exists() {
        return Err(DatasetError::Mismatch {
            file: out.join(META),
            message: "the output folder already holds a dataset".into(),
        });
    }
    for (k, dir) in &found {
        let m = Meta::read(dir)?;
        read_shard(dir, &m, *k)?;
        let (src, dst) = (dir.join(shard_name(*k)), out.join(shard_name(*k)));
        let bytes = uwdt_store::read(&src).map_err(io(&src))?;
        write_atomic(&dst, &bytes)?;
    }
    finish(out, &meta)
}

/// The occupancy grid of the paper (what learners are trained on).
pub fn paper_grid() -> OccupancyGrid {
    OccupancyGrid::new(GridConfig::default())
}
