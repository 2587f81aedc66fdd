//! Diagnostic only (not a study policy): behaviour cloning of the expert from a kinematic
//! table instead of the paper's occupancy grid, to tell whether the grid encoder or the
//! imitation of this expert is what fails at the braking moments (`docs/method.md`).
//!
//! The table holds what the grid shows, in exact numbers: the ego's pose and speed, and
//! for every vehicle inside the grid's window (x ∈ [-50, 50), y ∈ [-41, 41) m around the
//! ego, world-axis aligned) its offset and velocity relative to the ego, nearest first.
//! A two-layer MLP is trained with cross-entropy on the expert's labels (K = 1: the state
//! alone), then played greedily in closed loop.
//!
//! ```text
//! cargo run --release -p uwdt-train --example kinematic_probe -- \
//!     DATA[:EPISODES][,DATA[:EPISODES]...] EPOCHS EVAL_EPISODES EVAL_SEED [HIDDEN] [MAX_VEHICLES] [LR] [WINDOW] [ROUNDS] [PER_ROUND] [CRITICALITY] [USE]
//! ```
//! `WINDOW` = `grid` (default: only vehicles inside the grid's window) or `all`; with the
//! suffix `-polar` (`grid-polar`, `all-polar`) in polar coordinates around the ring's centre;
//! with `+target` (e.g. `grid+target`) the ego's target speed is appended.
//! With `ROUNDS` > 0 (after `WINDOW`, then `PER_ROUND`, default 1,000), DAgger: each round
//! the probe drives `PER_ROUND` new episodes, the expert labels every state it visits,
//! and the probe is retrained from scratch on everything so far.
//! With `CRITICALITY` c > 0 (after `PER_ROUND`), each state's loss is weighted by
//! 1 + c · g / mean g over the training states, g = max_a Q(a) − min(Q(IDLE), Q(FASTER),
//! Q(SLOWER)) from the expert's root values: the states where the speed choice matters
//! count most. With `USE` = `sample` (after `CRITICALITY`; default `weight`) the weights
//! choose how often each state is drawn into the batches instead, and the loss is the
//! plain mean.

use candle_core::{DType, Device, Tensor, Var};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use uwdt_dataset::Dataset;
use uwdt_policy::{Decision, Policy, PolicyFactory};
use uwdt_sim::math::wrap_to_pi;
use uwdt_sim::observation::Pose;
use uwdt_sim::vehicle::speed_to_index;
use uwdt_sim::{MetaAction, Observation, RoadNetwork, World};
use uwdt_train::optim::AdamW;
use uwdt_train::sequence::value_spread;

const EGO: usize = 5;
const PER: usize = 5;

#[derive(Clone, Copy)]
struct Table {
    max_vehicles: usize,
    whole_scene: bool,
    /// Polar coordinates around the ring's centre instead of the world's x, y.
    polar: bool,
    /// Append the ego's target speed (its speed controller's set point, which IDLE keeps
    /// and the grid does not show).
    target: bool,
}

/// `[r / 50, cos θ, sin θ, v_t / 20, v_r / 20]`: position and velocity in polar
/// coordinates around the ring's centre (the origin; ring radius 20 m).
fn polar(p: &Pose) -> [f32; PER] {
    let r = p.position[0].hypot(p.position[1]).max(1e-6);
    let (c, s) = (p.position[0] / r, p.position[1] / r);
    let v = p.velocity();
    let (vr, vt) = (v[0] * c + v[1] * s, -v[0] * s + v[1] * c);
    [
        (r / 50.0) as f32,
        c as f32,
        s as f32,
        (vt / 20.0) as f32,
        (vr / 20.0) as f32,
    ]
}

impl Table {
    fn len(&self) -> usize {
        let n = if self.polar {
            (PER + 1) * (1 + self.max_vehicles)
        } else {
            EGO + PER * self.max_vehicles
        };
        n + usize::from(self.target)
    }

    /// The table with the ego's target speed, if asked for, in the last slot.
    fn features_with(&self, poses: &[Pose], target_speed: f64, out: &mut [f32]) {
        let n = out.len() - usize::from(self.target);
        self.features(poses, &mut out[..n]);
        if self.target {
            out[n] = (target_speed / 20.0) as f32;
        }
    }

    /// The table of one scene (the ego first in `poses`).
    fn features(&self, poses: &[Pose], out: &mut [f32]) {
        if self.polar {
            return self.polar_features(poses, out);
        }
        out.fill(0.0);
        let ego = poses[0];
        let ev = ego.velocity();
        out[..EGO].copy_from_slice(&[
            (ego.position[0] / 100.0) as f32,
            (ego.position[1] / 100.0) as f32,
            ego.heading.cos() as f32,
            ego.heading.sin() as f32,
            (ego.speed / 20.0) as f32,
        ]);
        self.write_others(poses, EGO, out, |p, d| {
            let v = p.velocity();
            [
                1.0,
                (d[0] / 50.0) as f32,
                (d[1] / 41.0) as f32,
                ((v[0] - ev[0]) / 20.0) as f32,
                ((v[1] - ev[1]) / 20.0) as f32,
            ]
        });
    }

    /// Writes one row per other vehicle from `base` on, nearest first: those inside the
    /// grid's window (or all, with `whole_scene`), at most `max_vehicles`. `row` gets the
    /// vehicle and its offset from the ego.
    fn write_others<const W: usize>(
        &self,
        poses: &[Pose],
        base: usize,
        out: &mut [f32],
        row: impl Fn(&Pose, [f64; 2]) -> [f32; W],
    ) {
        let ego = poses[0];
        let mut others: Vec<(f64, [f32; W])> = poses[1..]
            .iter()
            .filter_map(|p| {
                let d = [
                    p.position[0] - ego.position[0],
                    p.position[1] - ego.position[1],
                ];
                let inside = (-50.0..50.0).contains(&d[0]) && (-41.0..41.0).contains(&d[1]);
                (inside || self.whole_scene).then(|| (d[0].hypot(d[1]), row(p, d)))
            })
            .collect();
        others.sort_by(|a, b| a.0.total_cmp(&b.0));
        for (k, (_, r)) in others.iter().take(self.max_vehicles).enumerate() {
            out[base + k * W..base + (k + 1) * W].copy_from_slice(r);
        }
    }
}

impl Table {
    /// Ego: polar pose and speed; others: presence, polar pose and velocity, and the angle
    /// from the ego, nearest first (same window rule).
    fn polar_features(&self, poses: &[Pose], out: &mut [f32]) {
        out.fill(0.0);
        let ego = poses[0];
        let pe = polar(&ego);
        out[..PER].copy_from_slice(&pe);
        out[PER] = (ego.speed / 20.0) as f32;
        let te = ego.position[1].atan2(ego.position[0]);
        self.write_others(poses, PER + 1, out, |p, _| {
            let q = polar(p);
            let dt = wrap_to_pi(p.position[1].atan2(p.position[0]) - te);
            [
                1.0,
                q[0],
                q[1],
                q[2],
                q[3],
                (dt / std::f64::consts::PI) as f32,
            ]
        });
    }
}

/// The trained MLP's weights, row-major, for a plain forward pass when playing.
#[derive(Clone)]
struct Mlp {
    layers: Vec<(Vec<f32>, Vec<f32>, usize, usize)>,
}

impl Mlp {
    fn logits(&self, x: &[f32]) -> Vec<f32> {
        let mut h = x.to_vec();
        for (k, (w, b, n_in, n_out)) in self.layers.iter().enumerate() {
            let mut y = b.clone();
            for i in 0..*n_in {
                let xi = h[i];
                if xi != 0.0 {
                    let row = &w[i * n_out..(i + 1) * n_out];
                    for (yj, wj) in y.iter_mut().zip(row) {
                        *yj += xi * wj;
                    }
                }
            }
            if k + 1 < self.layers.len() {
                y.iter_mut().for_each(|v| *v = v.max(0.0));
            }
            h = y;
        }
        h
    }
}

struct Probe {
    table: Table,
    mlp: Arc<Mlp>,
    buf: Vec<f32>,
}

impl Policy for Probe {
    fn begin_episode(&mut self, _seed: u64) {}
    fn decide(&mut self, world: &World, _: Option<&Observation>) -> Decision {
        let poses: Vec<Pose> = world.vehicles.iter().map(Pose::of).collect();
        self.table
            .features_with(&poses, world.ego().target_speed, &mut self.buf);
        let l = self.mlp.logits(&self.buf);
        let a = (0..5).max_by(|&i, &j| l[i].total_cmp(&l[j])).unwrap_or(1);
        MetaAction::from_id(a).unwrap_or(MetaAction::Idle).into()
    }
}

struct ProbeFactory {
    table: Table,
    mlp: Arc<Mlp>,
}

impl PolicyFactory for ProbeFactory {
    fn name(&self) -> String {
        "kinematic-probe".into()
    }
    fn build(&self) -> Box<dyn Policy> {
        Box::new(Probe {
            table: self.table,
            mlp: self.mlp.clone(),
            buf: vec![0.0; self.table.len()],
        })
    }
}

const NAMES: [&str; 12] = [
    "DATA",
    "EPOCHS",
    "EVAL_EPISODES",
    "EVAL_SEED",
    "HIDDEN",
    "MAX_VEHICLES",
    "LR",
    "WINDOW",
    "ROUNDS",
    "PER_ROUND",
    "CRITICALITY",
    "USE",
];

/// Positional argument `i`, or its default; a missing or unparsable one is named.
fn arg<T: std::str::FromStr>(args: &[String], i: usize, default: Option<T>) -> Result<T, String> {
    match args.get(i) {
        Some(s) => s
            .parse()
            .map_err(|_| format!("argument {} ({}): cannot parse {s:?}", i + 1, NAMES[i])),
        None => default.ok_or_else(|| {
            format!(
                "argument {} ({}) missing; usage: kinematic_probe {}",
                i + 1,
                NAMES[i],
                NAMES.join(" ")
            )
        }),
    }
}

struct Settings {
    epochs: usize,
    /// Criticality drawn into the batches (states sampled with replacement in proportion
    /// to their weight, plain mean loss) instead of weighing the loss.
    sample: bool,
    hidden: usize,
    lr: f64,
}

/// Per-state loss weights 1 + c · gap / mean gap (all 1 when c = 0).
fn criticality_weights(gaps: &[f64], c: f64) -> Vec<f32> {
    let mean = gaps.iter().sum::<f64>() / gaps.len().max(1) as f64;
    gaps.iter()
        .map(|g| {
            if c > 0.0 && mean > 0.0 {
                (1.0 + c * g / mean) as f32
            } else {
                1.0
            }
        })
        .collect()
}

/// Trains the MLP from scratch on `(xs, ys)`, reporting on the validation states.
fn train(
    set: &Settings,
    d: usize,
    (xs, ys, ws): (&[f32], &[u32], &[f32]),
    (vx, vy): (&[f32], &[u32]),
) -> Result<Mlp, Box<dyn std::error::Error>> {
    let n = ys.len();
    eprintln!("{n} training states, {} validation, {d} inputs", vy.len());
    let dev = Device::Cpu;
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let dims = [d, set.hidden, set.hidden, 5];
    let mut params = BTreeMap::new();
    for k in 0..3 {
        let bound = (1.0 / dims[k] as f64).sqrt();
        let w: Vec<f32> = (0..dims[k] * dims[k + 1])
            .map(|_| rand::Rng::gen_range(&mut rng, -bound..bound) as f32)
            .collect();
        let w = Var::from_tensor(&Tensor::from_vec(w, (dims[k], dims[k + 1]), &dev)?)?;
        let b = Var::zeros(dims[k + 1], DType::F32, &dev)?;
        params.insert(format!("{k}.w"), w);
        params.insert(format!("{k}.b"), b);
    }
    let forward = |x: &Tensor, params: &BTreeMap<String, Var>| -> candle_core::Result<Tensor> {
        let mut h = x.clone();
        for k in 0..3 {
            h = h
                .matmul(params[&format!("{k}.w")].as_tensor())?
                .broadcast_add(params[&format!("{k}.b")].as_tensor())?;
            if k < 2 {
                h = h.relu()?;
            }
        }
        Ok(h)
    };
    let nll = |logits: &Tensor, y: &[u32]| -> candle_core::Result<Tensor> {
        let lse = logits.log_sum_exp(1)?;
        let idx = Tensor::from_vec(y.to_vec(), (y.len(), 1), &dev)?;
        let picked = logits.gather(&idx, 1)?.squeeze(1)?;
        (lse - picked)?.mean_all()
    };
    // weighted: Σ w_i nll_i / Σ w_i
    let weighted_nll = |logits: &Tensor, y: &[u32], w: &[f32]| -> candle_core::Result<Tensor> {
        let lse = logits.log_sum_exp(1)?;
        let idx = Tensor::from_vec(y.to_vec(), (y.len(), 1), &dev)?;
        let picked = logits.gather(&idx, 1)?.squeeze(1)?;
        let wt = Tensor::from_vec(w.to_vec(), w.len(), &dev)?;
        let total: f32 = w.iter().sum();
        ((lse - picked)? * wt)?.sum_all()? / total as f64
    };
    let mut opt = AdamW::new([0.9, 0.999], 1e-8, 0.0);
    let batch = 256;
    let mut order: Vec<usize> = (0..n).collect();
    let val_x = Tensor::from_vec(vx.to_vec(), (vy.len(), d), &dev)?;
    let t0 = std::time::Instant::now();
    // sampling: every epoch draws n states in proportion to their weights, then trains
    // on them unweighted (the same expected gradient as the weighted loss)
    let draw = if set.sample {
        Some(rand::distributions::WeightedIndex::new(ws).map_err(|e| format!("weights: {e}"))?)
    } else {
        None
    };
    let ones = vec![1.0f32; n];
    let ws = if set.sample { &ones[..] } else { ws };
    for epoch in 0..set.epochs {
        match &draw {
            Some(d) => {
                for o in order.iter_mut() {
                    *o = rand::distributions::Distribution::sample(d, &mut rng);
                }
            }
            None => order.shuffle(&mut rng),
        }
        let mut total = 0.0;
        for chunk in order.chunks(batch) {
            let mut bx = Vec::with_capacity(chunk.len() * d);
            let mut by = Vec::with_capacity(chunk.len());
            let mut bw = Vec::with_capacity(chunk.len());
            for &i in chunk {
                bx.extend_from_slice(&xs[i * d..(i + 1) * d]);
                by.push(ys[i]);
                bw.push(ws[i]);
            }
            let x = Tensor::from_vec(bx, (chunk.len(), d), &dev)?;
            let logits = forward(&x, &params)?;
            // unweighted: the plain mean, as before the weights existed (same bytes)
            let loss = if bw.iter().all(|w| *w == 1.0) {
                nll(&logits, &by)?
            } else {
                weighted_nll(&logits, &by, &bw)?
            };
            total += loss.to_scalar::<f32>()? as f64 * chunk.len() as f64;
            let g = loss.backward()?;
            opt.step(&params, &g, set.lr, 1.0)?;
        }
        if epoch + 1 != set.epochs && epoch % 10 != 9 {
            continue;
        }
        let logits = forward(&val_x, &params)?;
        let vl = nll(&logits, vy)?.to_scalar::<f32>()?;
        let pred: Vec<u32> = logits.argmax(1)?.to_vec1()?;
        let acc = pred.iter().zip(vy).filter(|(p, y)| p == y).count() as f64 / vy.len() as f64;
        let mut recall = [0.0; 5];
        for (a, r) in recall.iter_mut().enumerate() {
            let of: Vec<_> = pred
                .iter()
                .zip(vy)
                .filter(|(_, y)| **y == a as u32)
                .collect();
            *r = of.iter().filter(|(p, y)| p == y).count() as f64 / of.len().max(1) as f64;
        }
        eprintln!(
            "epoch {epoch}: train {:.4} val {vl:.4} acc {acc:.3} recall L/I/R/F/S {:.2}/{:.2}/{:.2}/{:.2}/{:.2} ({:.0} s)",
            total / n as f64,
            recall[0],
            recall[1],
            recall[2],
            recall[3],
            recall[4],
            t0.elapsed().as_secs_f64()
        );
    }
    let mut layers = vec![];
    for k in 0..3 {
        let w: Vec<f32> = params[&format!("{k}.w")].flatten_all()?.to_vec1()?;
        let b: Vec<f32> = params[&format!("{k}.b")].to_vec1()?;
        layers.push((w, b, dims[k], dims[k + 1]));
    }
    Ok(Mlp { layers })
}

/// Plays the probe greedily and prints its outcomes.
fn evaluate(
    factory: &ProbeFactory,
    scenario: &uwdt_sim::scenario::ScenarioConfig,
    net: &Arc<RoadNetwork>,
    episodes: usize,
    seed: u64,
) -> Result<(), Box<dyn std::error::Error>> {
    let opts = uwdt_eval::EvalOptions {
        episodes,
        seed,
        density: None,
        scenario: scenario.clone(),
    };
    let records = uwdt_eval::evaluate(&opts, net, factory, &|_| {})?;
    let m = records.len() as f64;
    let crashed = records.iter().filter(|r| r.crashed).count();
    let arrived = records.iter().filter(|r| r.arrived).count() as f64;
    let mut counts = [0usize; 5];
    for r in &records {
        for s in &r.steps {
            counts[s.action] += 1;
        }
    }
    let total: usize = counts.iter().sum();
    let kinds: Vec<String> = uwdt_sim::incident::EgoCollisionKind::ALL
        .iter()
        .map(|k| {
            let n = records
                .iter()
                .filter(|r| r.ego_collision.as_ref().is_some_and(|c| c.kind == *k))
                .count();
            format!("{k:?} {:.3}", n as f64 / m)
        })
        .collect();
    println!("  ego collisions: {}", kinds.join(", "));
    let c = uwdt_eval::Wilson::of(crashed, records.len()).ok_or("EVAL_EPISODES: must be >= 1")?;
    println!(
        "{} episodes (seed {seed}): collisions {:.3} [{:.3}, {:.3}] (Wilson 95 %), exit {:.3}, actions L/I/R/F/S {}",
        records.len(),
        c.mean,
        c.ci95[0],
        c.ci95[1],
        arrived / m,
        counts
            .iter()
            .map(|c| format!("{:.3}", *c as f64 / total as f64))
            .collect::<Vec<_>>()
            .join("/")
    );
    Ok(())
}

/// Appends an episode's tables and labels. The ego's target speed is replayed from its executed actions as `act_ego` sets it: a
/// speed change moves the index of the closest target speed by one, anything else keeps it.
fn add(
    table: &Table,
    scenario: &uwdt_sim::scenario::ScenarioConfig,
    ep: &uwdt_dataset::EpisodeData,
    xs: &mut Vec<f32>,
    ys: &mut Vec<u32>,
    gaps: &mut Vec<f64>,
) {
    let speeds = &scenario.ego_target_speeds;
    let mut target = speeds[speed_to_index(speeds, scenario.ego_speed)];
    let mut buf = vec![0f32; table.len()];
    for (t, s) in ep.steps.iter().enumerate() {
        let poses = ep.poses_at(t);
        table.features_with(poses, target, &mut buf);
        xs.extend_from_slice(&buf);
        ys.push(s.action as u32);
        gaps.push(value_spread(&s.values, uwdt_train::sequence::Spread::Speed));
        let step: i64 = match MetaAction::from_id(s.executed as usize) {
            Some(MetaAction::Faster) => 1,
            Some(MetaAction::Slower) => -1,
            _ => 0,
        };
        if step != 0 {
            let idx = speed_to_index(speeds, poses[0].speed) as i64 + step;
            target = speeds[idx.clamp(0, speeds.len() as i64 - 1) as usize];
        }
    }
}

/// Quantiles of the states' criticality, over all training states and by label.
fn report_gaps(gaps: &[f64], ys: &[u32]) {
    let q = |mut v: Vec<f64>| -> String {
        if v.is_empty() {
            return "-".into();
        }
        v.sort_by(f64::total_cmp);
        let at = |p: f64| v[((v.len() - 1) as f64 * p) as usize];
        format!(
            "n {} mean {:.4} | p50 {:.4} p90 {:.4} p99 {:.4} max {:.4}",
            v.len(),
            v.iter().sum::<f64>() / v.len() as f64,
            at(0.5),
            at(0.9),
            at(0.99),
            at(1.0)
        )
    };
    eprintln!(
        "criticality (best root value - the worst of IDLE, FASTER, SLOWER): all {}",
        q(gaps.to_vec())
    );
    for (a, name) in ["LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER", "SLOWER"]
        .iter()
        .enumerate()
    {
        let of: Vec<f64> = gaps
            .iter()
            .zip(ys)
            .filter(|(_, y)| **y == a as u32)
            .map(|(g, _)| *g)
            .collect();
        eprintln!("  labelled {name}: {}", q(of));
    }
}

fn main() {
    if let Err(e) = run() {
        // the chain: a library error names its file, its source says what went wrong
        let mut msg = e.to_string();
        let mut cause = e.source();
        while let Some(c) = cause {
            msg.push_str(&format!(": {c}"));
            cause = c.source();
        }
        eprintln!("kinematic_probe: {msg}");
        std::process::exit(2);
    }
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let data: String = arg(&args, 0, None)?;
    let epochs: usize = arg(&args, 1, None)?;
    let eval_episodes: usize = arg(&args, 2, None)?;
    let eval_seed: u64 = arg(&args, 3, None)?;
    let hidden: usize = arg(&args, 4, Some(256))?;
    let max_vehicles: usize = arg(&args, 5, Some(16))?;
    let lr: f64 = arg(&args, 6, Some(1e-3))?;
    let window: String = arg(&args, 7, Some("grid".to_string()))?;
    let rounds: usize = arg(&args, 8, Some(0))?;
    let per_round: usize = arg(&args, 9, Some(1000))?;
    let criticality: f64 = arg(&args, 10, Some(0.0))?;
    let known = ["grid", "all"]
        .iter()
        .flat_map(|w| [String::new(), "-polar".into()].map(|p| format!("{w}{p}")))
        .flat_map(|w| [w.clone(), format!("{w}+target")])
        .collect::<Vec<_>>();
    if !known.contains(&window) {
        return Err(format!("argument 8 (WINDOW): {window:?}, expected one of {known:?}").into());
    }
    let table = Table {
        max_vehicles,
        whole_scene: window.starts_with("all"),
        polar: window.contains("polar"),
        target: window.contains("target"),
    };
    let sample = match arg(&args, 11, Some("weight".to_string()))?.as_str() {
        "weight" => false,
        "sample" => true,
        other => {
            return Err(
                format!("argument 12 (USE): {other:?}, expected \"weight\" or \"sample\"").into(),
            )
        }
    };
    let set = Settings {
        epochs,
        sample,
        hidden,
        lr,
    };

    // `DIR` or `DIR:N` (its first N episodes)
    let mut sets = vec![];
    for item in data.split(',') {
        let (dir, cap) = match item.rsplit_once(':') {
            Some((dir, n)) => (
                dir,
                Some(
                    n.parse::<usize>()
                        .map_err(|_| format!("DATA: {item:?}: expected DIR or DIR:EPISODES"))?,
                ),
            ),
            None => (item, None),
        };
        let mut ds = Dataset::open(&PathBuf::from(dir))?;
        if let Some(n) = cap {
            ds.episodes.truncate(n);
        }
        sets.push(ds);
    }
    let ds = &sets[0];
    let d = table.len();
    // Every 20th episode of each dataset is held out (5 %, as the sequence trainers).
    let (mut xs, mut ys, mut vx, mut vy) = (vec![], vec![], vec![], vec![]);
    let (mut gaps, mut val_gaps) = (vec![], vec![]);
    for ep in sets.iter().flat_map(|s| &s.episodes) {
        if ep.index % 20 == 19 {
            add(
                &table,
                &sets[0].meta.spec.scenario,
                ep,
                &mut vx,
                &mut vy,
                &mut val_gaps,
            );
        } else {
            add(
                &table,
                &sets[0].meta.spec.scenario,
                ep,
                &mut xs,
                &mut ys,
                &mut gaps,
            );
        }
    }
    report_gaps(&gaps, &ys);
    if vy.is_empty() || ys.is_empty() {
        return Err(
            "DATA: need at least 20 episodes (every 20th is held out for validation)".into(),
        );
    }
    let net = Arc::new(RoadNetwork::roundabout());
    let scenario = ds.meta.spec.scenario.clone();
    let mut mlp = train(
        &set,
        d,
        (&xs, &ys, &criticality_weights(&gaps, criticality)),
        (&vx, &vy),
    )?;
    for round in 0..=rounds {
        let factory = ProbeFactory {
            table,
            mlp: Arc::new(mlp.clone()),
        };
        println!("round {round}: {} training states", ys.len());
        evaluate(&factory, &scenario, &net, eval_episodes, eval_seed)?;
        if round == rounds {
            break;
        }
        // DAgger: the probe drives, the expert labels every state it visits.
        let spec = uwdt_dataset::DatasetSpec {
            seed: 1_000_000 + round as u64,
            episodes: per_round,
            dart_epsilon: 1.0,
            dart_noise: uwdt_dataset::DartNoise::Policy,
            ..ds.meta.spec.clone()
        };
        let template = uwdt_expert::MctsPolicy::new(spec.expert.clone())?;
        let eps: Vec<uwdt_dataset::EpisodeData> = (0..per_round)
            .into_par_iter()
            .map_init(
                || (template.clone(), factory.build()),
                |(p, b), i| uwdt_dataset::expert_episode(&spec, &net, p, Some(b.as_mut()), i),
            )
            .collect::<Result<_, _>>()?;
        let mut labels = [0usize; 5];
        eps.iter()
            .flat_map(|e| &e.steps)
            .for_each(|s| labels[s.action as usize] += 1);
        let crashed = eps.iter().filter(|e| e.crashed).count();
        println!(
            "round {round}: {per_round} probe-driven episodes ({crashed} crashed), expert labels L/I/R/F/S {labels:?}"
        );
        for ep in &eps {
            add(&table, &spec.scenario, ep, &mut xs, &mut ys, &mut gaps);
        }
        mlp = train(
            &set,
            d,
            (&xs, &ys, &criticality_weights(&gaps, criticality)),
            (&vx, &vy),
        )?;
    }
    Ok(())
}
