//! The calibration (`uwdt scenario calibrate`): the scenario's choices the paper leaves
//! open — where the interacting vehicles start (their upstream window and ring lanes), the
//! speed term of the reward, the point that counts as the exit — swept over a grid, each
//! candidate scored against the paper's Table I with scripted stand-ins for two of its
//! rows: `idle` (8 m/s, never exits: the profile of its BC Transformer) and `faster` (16
//! m/s, never brakes: the profile of its DT). Only scripted policies are played; no
//! learner's result ever enters the fit (`docs/scenario.md`).
//!
//! The score of a candidate is Σ z² over six Table I columns of both rows, z = (ours −
//! paper) / its standard error: the paper's ± over its 400 episodes
//! ([`paper::TABLE_ONE_EPISODES`]) and the rounding of its printed mean, with ours over
//! the candidate's episodes. Every candidate plays the same scenario seeds. The best
//! candidates are played again on more, fresh episodes, and the winner is the best of
//! those that agree with what the paper says outright: its interacting vehicles' lane
//! assignments are randomized (so not one lane), and both stand-ins' exit and collision
//! rates lie within the paper's 95 % intervals ([`Scored::departures`]).

use crate::error::{Result, StudyError};
use crate::paper::{self, Printed, TableOneRow};
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use uwdt_eval::{evaluate, EpisodeRecord, EvalOptions, Stat};
use uwdt_policy::{ScriptedKind, ScriptedPolicy};
use uwdt_sim::scenario::{ScenarioConfig, ScenarioName};
use uwdt_sim::{RoadNetwork, SpeedReward};

/// Most candidates one calibration may ask for (each plays two policies).
pub const MAX_CANDIDATES: usize = 10_000;

/// Where the ego counts as having reached the north exit.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ArrivalPoint {
    /// On the exit's curve as it leaves the ring, or past it (`nx → nxs`, `nxs → nxr`):
    /// `tight`'s rule.
    RingExit,
    /// On the straight after the exit's curve (`nxs → nxr`): about 17 m later.
    ExitStraight,
}

impl ArrivalPoint {
    pub fn roads(self) -> Vec<[String; 2]> {
        let r = |a: &str, b: &str| [a.to_string(), b.to_string()];
        match self {
            ArrivalPoint::RingExit => vec![r("nx", "nxs"), r("nxs", "nxr")],
            ArrivalPoint::ExitStraight => vec![r("nxs", "nxr")],
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            ArrivalPoint::RingExit => "ring_exit",
            ArrivalPoint::ExitStraight => "exit_straight",
        }
    }
}

/// The grid a calibration sweeps (`uwdt scenario calibrate --print-config`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationConfig {
    /// The scenario every candidate starts from; a candidate replaces only the four
    /// choices below.
    pub base: ScenarioName,
    /// `interact_upstream_range` candidates: [lo, hi] arc metres upstream of the entry.
    pub windows: Vec<[f64; 2]>,
    /// `interact_lanes` candidates (0 the inner ring lane, 1 the outer).
    pub lanes: Vec<Vec<u8>>,
    /// `env.speed_reward` candidates.
    pub speed_rewards: Vec<SpeedReward>,
    /// `env.arrival_roads` candidates.
    pub arrivals: Vec<ArrivalPoint>,
    /// Episodes of the training mix per policy and candidate.
    pub episodes: usize,
    /// Run seed: every candidate plays the same scenario seeds.
    pub seed: u64,
    /// The best this many of the sweep (with randomized lanes) are played again, on
    /// `refine_episodes` fresh episodes (`refine_seed`), and ranked anew: the winner is
    /// the refined ranking's best that the paper does not rule out, so that it is not a
    /// candidate the sweep's noise favoured (0: no refinement).
    pub refine_top: usize,
    pub refine_episodes: usize,
    pub refine_seed: u64,
}

impl Default for CalibrationConfig {
    /// The grid `docs/results/calibration/` was made with: 61 windows × 3 lane choices ×
    /// 2 speed terms × 2 arrival points = 732 candidates, 2,000 episodes each; the best 10
    /// refined on 10,000.
    fn default() -> Self {
        let los = [
            8.0, 16.0, 24.0, 28.0, 32.0, 34.0, 36.0, 38.0, 40.0, 44.0, 48.0,
        ];
        let his = [48.0, 56.0, 64.0, 72.0, 80.0, 96.0, 112.0];
        let windows = los
            .iter()
            .flat_map(|&lo| his.iter().map(move |&hi| [lo, hi]))
            // room for four interacting vehicles in single file, 8 m apart (narrower windows
            // could not place them all: `ScenarioConfig::validate` refuses them)
            .filter(|[lo, hi]| hi - lo >= 24.0)
            .collect();
        Self {
            base: ScenarioName::Tight,
            windows,
            lanes: vec![vec![0, 1], vec![0], vec![1]],
            speed_rewards: vec![SpeedReward::Indicator, SpeedReward::SpeedIndex],
            arrivals: vec![ArrivalPoint::RingExit, ArrivalPoint::ExitStraight],
            episodes: 2000,
            seed: 2024,
            refine_top: 10,
            refine_episodes: 10_000,
            refine_seed: 4048,
        }
    }
}

/// One point of the grid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    pub window: [f64; 2],
    pub lanes: Vec<u8>,
    pub speed_reward: SpeedReward,
    pub arrival: ArrivalPoint,
}

impl Candidate {
    /// `base` with this candidate's four choices.
    pub fn scenario(&self, base: &ScenarioConfig) -> ScenarioConfig {
        let mut s = base.clone();
        s.interact_upstream_range = self.window;
        s.interact_lanes = self.lanes.clone();
        s.env.speed_reward = self.speed_reward;
        s.env.arrival_roads = self.arrival.roads();
        s
    }

    /// `[36, 96] m, lanes 0+1, speed_index, exit_straight`.
    pub fn label(&self) -> String {
        let lanes: Vec<String> = self.lanes.iter().map(|l| l.to_string()).collect();
        format!(
            "[{}, {}] m, lanes {}, {}, {}",
            self.window[0],
            self.window[1],
            lanes.join("+"),
            speed_name(self.speed_reward),
            self.arrival.name()
        )
    }
}

fn speed_name(s: SpeedReward) -> &'static str {
    match s {
        SpeedReward::Indicator => "indicator",
        SpeedReward::SpeedIndex => "speed_index",
    }
}

impl CalibrationConfig {
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, what: String| {
            Err(StudyError::Config(format!(
                "field `{field}`: expected {what}"
            )))
        };
        crate::check_episodes(self.episodes)
            .map_err(|e| StudyError::Config(format!("field `episodes`: {e}")))?;
        if self.refine_top > 0 {
            crate::check_episodes(self.refine_episodes)
                .map_err(|e| StudyError::Config(format!("field `refine_episodes`: {e}")))?;
            if self.refine_seed == self.seed {
                return bad(
                    "refine_seed",
                    "a seed other than `seed` (the refinement plays fresh episodes)".into(),
                );
            }
        }
        if self.windows.is_empty()
            || self.lanes.is_empty()
            || self.speed_rewards.is_empty()
            || self.arrivals.is_empty()
        {
            return bad(
                "windows, lanes, speed_rewards, arrivals",
                "at least one candidate value each".into(),
            );
        }
        let n = self.candidate_count();
        if n > MAX_CANDIDATES {
            return bad(
                "windows × lanes × speed_rewards × arrivals",
                format!("at most {MAX_CANDIDATES} candidates, got {n}"),
            );
        }
        // every candidate must be a valid scenario: checked now, not after hours
        let net = RoadNetwork::roundabout();
        let base = self.base.config();
        for c in self.candidates() {
            c.scenario(&base)
                .validate(&net)
                .map_err(|e| StudyError::Config(format!("candidate {}: {e}", c.label())))?;
        }
        Ok(())
    }

    fn candidate_count(&self) -> usize {
        self.windows
            .len()
            .saturating_mul(self.lanes.len())
            .saturating_mul(self.speed_rewards.len())
            .saturating_mul(self.arrivals.len())
    }

    /// Every candidate, windows outermost.
    pub fn candidates(&self) -> Vec<Candidate> {
        let mut out = Vec::new();
        for w in &self.windows {
            for l in &self.lanes {
                for s in &self.speed_rewards {
                    for a in &self.arrivals {
                        out.push(Candidate {
                            window: *w,
                            lanes: l.clone(),
                            speed_reward: *s,
                            arrival: *a,
                        });
                    }
                }
            }
        }
        out
    }

    pub fn to_toml(&self) -> Result<String> {
        toml::to_string(self).map_err(StudyError::toml("the calibration configuration"))
    }
}

/// A Table I column the fit uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Column {
    ReachExit,
    Collision,
    AverageSpeed,
    AccumulatedReward,
    EpisodeLength,
    TimeToExit,
}

impl Column {
    pub const ALL: [Column; 6] = [
        Column::ReachExit,
        Column::Collision,
        Column::AverageSpeed,
        Column::AccumulatedReward,
        Column::EpisodeLength,
        Column::TimeToExit,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Column::ReachExit => "reach-exit [%]",
            Column::Collision => "collision [%]",
            Column::AverageSpeed => "average speed [m/s]",
            Column::AccumulatedReward => "accumulated reward",
            Column::EpisodeLength => "episode length [steps]",
            Column::TimeToExit => "time-to-exit [steps]",
        }
    }

    fn paper(self, r: &TableOneRow) -> Printed {
        match self {
            Column::ReachExit => r.exit_pct,
            Column::Collision => r.collision_pct,
            Column::AverageSpeed => r.speed,
            Column::AccumulatedReward => r.reward,
            Column::EpisodeLength => r.length_steps,
            Column::TimeToExit => r.time_to_exit_steps,
        }
    }

    /// The episode's value in the paper's units (rates in percent, times in decision
    /// steps with 22 when the exit is never reached).
    fn of(self, e: &EpisodeRecord) -> f64 {
        match self {
            Column::ReachExit => 100.0 * e.arrived as u8 as f64,
            Column::Collision => 100.0 * e.crashed as u8 as f64,
            Column::AverageSpeed => e.mean_speed(),
            Column::AccumulatedReward => e.episode_return(),
            Column::EpisodeLength => e.length() as f64,
            Column::TimeToExit => e.arrival_step.unwrap_or(e.max_steps) as f64,
        }
    }
}

/// One column of one stand-in against the paper.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Fit {
    pub column: Column,
    pub ours: f64,
    pub ours_sd: f64,
    pub paper: f64,
    pub paper_sd: f64,
    /// (ours − paper) / the standard error of the difference.
    pub z: f64,
}

/// Half a unit of the paper's last printed digit: its means are rounded to 0.01.
const PRINTED_ROUNDING: f64 = 0.005;

/// z of `ours` (mean, sd over `n` episodes) against a printed Table I figure over 400.
fn z_score(mean: f64, sd: f64, n: usize, paper: Printed) -> f64 {
    let n_paper = paper::TABLE_ONE_EPISODES as f64;
    // the rounding error of a printed mean is uniform on ±0.005: variance 0.005² / 3
    let var = paper.sd.powi(2) / n_paper + PRINTED_ROUNDING.powi(2) / 3.0 + sd.powi(2) / n as f64;
    (mean - paper.mean) / var.sqrt()
}

/// A scripted policy standing in for one of the paper's rows, and its fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StandIn {
    /// `idle` or `faster`.
    pub policy: String,
    /// The Table I row it is compared with.
    pub row: String,
    pub episodes: usize,
    pub fits: Vec<Fit>,
}

/// The two stand-ins and the row each is held against.
pub const STAND_INS: [(ScriptedKind, &str, &str); 2] = [
    (ScriptedKind::Idle, "idle", "BC Transformer"),
    (ScriptedKind::Faster, "faster", "DT"),
];

/// A candidate with its fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scored {
    pub candidate: Candidate,
    pub stand_ins: Vec<StandIn>,
    /// Σ z² over every column of both stand-ins (12 terms).
    pub score: f64,
    /// Where the candidate contradicts the paper outright (empty: it may win).
    pub departures: Vec<String>,
}

/// |z| beyond which a rate is outside the paper's two-sided 95 % interval.
pub const Z_95: f64 = 1.96;

/// What in `c` and its fit the paper rules out: a single ring lane for the interacting
/// vehicles (the paper: "their initial longitudinal offsets and lane assignments are
/// randomized"), and an exit or collision rate of a stand-in outside the paper's 95 %
/// interval.
fn departures(c: &Candidate, stand_ins: &[StandIn]) -> Vec<String> {
    let mut out = Vec::new();
    if c.lanes.len() < 2 {
        out.push("one ring lane for every interacting vehicle (the paper: lane assignments are randomized)".to_string());
    }
    for s in stand_ins {
        for f in &s.fits {
            if matches!(f.column, Column::ReachExit | Column::Collision) && f.z.abs() > Z_95 {
                out.push(format!(
                    "`{}` {} {:.1} against the paper's {} {:.2} (z = {:+.2})",
                    s.policy,
                    f.column.name(),
                    f.ours,
                    s.row,
                    f.paper,
                    f.z
                ));
            }
        }
    }
    out
}

impl Scored {
    pub fn fit(&self, policy: &str, column: Column) -> &Fit {
        self.stand_ins
            .iter()
            .find(|s| s.policy == policy)
            .and_then(|s| s.fits.iter().find(|f| f.column == column))
            .expect("every stand-in has every column")
    }

    /// The column that fits worst: (policy, column, z).
    pub fn worst(&self) -> (&str, Column, f64) {
        self.stand_ins
            .iter()
            .flat_map(|s| {
                s.fits
                    .iter()
                    .map(move |f| (s.policy.as_str(), f.column, f.z))
            })
            .max_by(|a, b| a.2.abs().total_cmp(&b.2.abs()))
            .expect("at least one column")
    }
}

/// The calibration's result (`calibration.json`): the grid, every candidate best first,
/// and the refined ranking of the best.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    pub config: CalibrationConfig,
    /// The sweep, ascending score.
    pub candidates: Vec<Scored>,
    /// The best `refine_top` of the sweep on the fresh episodes, ascending score.
    pub refined: Vec<Scored>,
}

impl Calibration {
    /// The refined ranking's best candidate the paper does not rule out (the sweep's,
    /// without refinement); the ranking's first when every one departs (`departures`
    /// then says how).
    pub fn winner(&self) -> &Scored {
        let ranking = if self.refined.is_empty() {
            &self.candidates
        } else {
            &self.refined
        };
        ranking
            .iter()
            .find(|s| s.departures.is_empty())
            .unwrap_or(&ranking[0])
    }
}

/// The fit of one candidate's episodes for a stand-in.
fn stand_in(policy: &str, row: &str, eps: &[EpisodeRecord]) -> StandIn {
    let r = paper::row(row);
    let fits = Column::ALL
        .iter()
        .map(|&column| {
            let xs: Vec<f64> = eps.iter().map(|e| column.of(e)).collect();
            let s = Stat::of(&xs).expect("at least one episode");
            let printed = column.paper(r);
            Fit {
                column,
                ours: s.mean,
                ours_sd: s.std,
                paper: printed.mean,
                paper_sd: printed.sd,
                z: z_score(s.mean, s.std, eps.len(), printed),
            }
        })
        .collect();
    StandIn {
        policy: policy.to_string(),
        row: row.to_string(),
        episodes: eps.len(),
        fits,
    }
}

/// Both stand-ins in `c`, scored.
fn score(
    c: Candidate,
    base: &ScenarioConfig,
    episodes: usize,
    seed: u64,
    net: &Arc<RoadNetwork>,
) -> Result<Scored> {
    let opts = EvalOptions {
        episodes,
        seed,
        density: None,
        scenario: c.scenario(base),
    };
    let mut stand_ins = Vec::new();
    for (kind, policy, row) in STAND_INS {
        let eps = evaluate(&opts, net, &ScriptedPolicy::new(kind), &|_| {})?;
        stand_ins.push(stand_in(policy, row, &eps));
    }
    let score = stand_ins
        .iter()
        .flat_map(|s| s.fits.iter().map(|f| f.z * f.z))
        .sum();
    Ok(Scored {
        departures: departures(&c, &stand_ins),
        candidate: c,
        stand_ins,
        score,
    })
}

fn ranked(mut xs: Vec<Scored>) -> Vec<Scored> {
    // stable: ties keep grid order
    xs.sort_by(|a, b| a.score.total_cmp(&b.score));
    xs
}

/// Plays both stand-ins in every candidate of `cfg` (in the current rayon pool), ranks the
/// candidates, and plays the best again on fresh episodes; `on_candidate` is called after
/// each candidate of either stage.
pub fn run(cfg: &CalibrationConfig, on_candidate: &(dyn Fn() + Sync)) -> Result<Calibration> {
    cfg.validate()?;
    let net = Arc::new(RoadNetwork::roundabout());
    let base = cfg.base.config();
    let mut sweep = Vec::new();
    for c in cfg.candidates() {
        sweep.push(score(c, &base, cfg.episodes, cfg.seed, &net)?);
        on_candidate();
    }
    let candidates = ranked(sweep);
    // refined: the best with randomized lanes (the sweep's rates are the noisier
    // estimate, so they are judged on the refined episodes)
    let mut refined = Vec::new();
    for s in candidates
        .iter()
        .filter(|s| s.candidate.lanes.len() >= 2)
        .take(cfg.refine_top)
    {
        refined.push(score(
            s.candidate.clone(),
            &base,
            cfg.refine_episodes,
            cfg.refine_seed,
            &net,
        )?);
        on_candidate();
    }
    Ok(Calibration {
        config: cfg.clone(),
        candidates,
        refined: ranked(refined),
    })
}

/// Candidates per sweep stage of a staged calibration ([`run_staged`]): stages of a few
/// seconds each, so that a cluster's tasks are not mostly start-up.
pub const CANDIDATES_PER_STAGE: usize = 12;

/// The files a staged calibration writes at its folder's top, last.
pub const OUTPUTS: [&str; 2] = ["calibration.json", "calibration.toml"];

/// [`run`] as a study of stages in the folder `root` (`uwdt scenario calibrate --out
/// DIR`): `sweep/NNN` scores candidates `NNN·12 …` (12 to a stage), `refine/K` the sweep's
/// K-th best with randomized lanes on the fresh episodes (it reads every sweep stage), and
/// a whole run writes `calibration.json` — the same [`Calibration`] as [`run`], whatever
/// ran where. Resumable, and plannable and runnable one stage at a time like the other
/// studies ([`Select`]: `python -m uwdt.cluster calibrate`).
pub fn run_staged(
    cfg: &CalibrationConfig,
    root: &std::path::Path,
    select: &crate::stages::Select,
    on_candidate: &(dyn Fn() + Sync),
) -> Result<crate::stages::Outcome> {
    use crate::stages::{hash_of, Outcome, Select, Stages};
    cfg.validate()?;
    let mut st = Stages::open(root, &OUTPUTS, &[])?.selecting(select.clone());
    if *select != Select::Plan {
        std::fs::create_dir_all(root).map_err(StudyError::io("cannot create", root))?;
    }
    let net = Arc::new(RoadNetwork::roundabout());
    let base = cfg.base.config();
    let read = |dir: &std::path::Path| -> Result<Vec<Scored>> {
        crate::error::read_json(&dir.join("scored.json"), "a calibration stage's scores")
    };
    let write = |dir: &std::path::Path, xs: &[Scored]| -> Result<()> {
        std::fs::create_dir_all(dir).map_err(StudyError::io("cannot create", dir))?;
        let text = serde_json::to_string(xs).map_err(StudyError::json("calibration scores"))?;
        crate::error::write(&dir.join("scored.json"), text.as_bytes())
    };
    let candidates = cfg.candidates();
    let mut sweep_dirs = Vec::new();
    for (k, chunk) in candidates.chunks(CANDIDATES_PER_STAGE).enumerate() {
        let h = hash_of(&("calibrate-sweep", chunk, &base, cfg.episodes, cfg.seed));
        let dir = st.run(
            &format!("sweep/{k:03}"),
            &h,
            false,
            &[],
            |dir, _| {
                let mut xs = Vec::new();
                for c in chunk {
                    xs.push(score(c.clone(), &base, cfg.episodes, cfg.seed, &net)?);
                    on_candidate();
                }
                write(dir, &xs).map(|()| None)
            },
            |dir| read(dir).map(|_| ()),
        )?;
        sweep_dirs.push(dir);
    }
    let ranked_sweep = || -> Result<Vec<Scored>> {
        let mut all = Vec::new();
        for d in &sweep_dirs {
            all.extend(read(d)?);
        }
        Ok(ranked(all))
    };
    let needs: Vec<&std::path::Path> = sweep_dirs.iter().map(|d| d.as_path()).collect();
    let refinable = candidates.iter().filter(|c| c.lanes.len() >= 2).count();
    let mut refine_dirs = Vec::new();
    for k in 0..cfg.refine_top.min(refinable) {
        let h = hash_of(&(
            "calibrate-refine",
            k,
            &candidates,
            &base,
            (cfg.episodes, cfg.seed),
            (cfg.refine_episodes, cfg.refine_seed),
        ));
        let dir = st.run(
            &format!("refine/{k}"),
            &h,
            false,
            &needs,
            |dir, _| {
                let best = ranked_sweep()?
                    .into_iter()
                    .filter(|s| s.candidate.lanes.len() >= 2)
                    .nth(k)
                    .expect("as many refinable candidates as refine stages");
                let x = score(
                    best.candidate,
                    &base,
                    cfg.refine_episodes,
                    cfg.refine_seed,
                    &net,
                )?;
                on_candidate();
                write(dir, &[x]).map(|()| None)
            },
            |dir| read(dir).map(|_| ()),
        )?;
        refine_dirs.push(dir);
    }
    if *select != Select::All {
        return Ok(st
            .finish_selection()?
            .expect("a selection ends with its outcome"));
    }
    let mut refined = Vec::new();
    for d in &refine_dirs {
        refined.extend(read(d)?);
    }
    let cal = Calibration {
        config: cfg.clone(),
        candidates: ranked_sweep()?,
        refined: ranked(refined),
    };
    crate::error::write(&root.join("calibration.toml"), cfg.to_toml()?.as_bytes())?;
    let path = root.join("calibration.json");
    let text = serde_json::to_string_pretty(&cal).map_err(StudyError::json("the calibration"))?;
    crate::error::write(&path, text.as_bytes())?;
    Ok(Outcome::Report(path))
}

/// The finished calibration of a staged folder (`calibration.json`).
pub fn read_staged(root: &std::path::Path) -> Result<Calibration> {
    crate::error::read_json(&root.join("calibration.json"), "a calibration")
}

/// Work units of a run (for a progress bar): the sweep's candidates and the refined ones.
pub fn units(cfg: &CalibrationConfig) -> usize {
    cfg.candidate_count() + cfg.refine_top.min(cfg.candidate_count())
}

/// The ranking as markdown: the best `top` candidates, then the winner column by column.
pub fn markdown(cal: &Calibration, top: usize) -> String {
    use std::fmt::Write as _;
    let mut md = String::new();
    let n = cal.config.episodes;
    let _ = writeln!(
        md,
        "Candidates: {} ({} episodes of the training mix per policy, seed {}; base `{}`). \
         Score: Σ z² over six Table I columns of `idle` (against the paper's BC \
         Transformer) and `faster` (against its DT), z in standard errors of the \
         difference (the paper's ± over 400 episodes, ours over {n}).\n",
        cal.candidates.len(),
        n,
        cal.config.seed,
        cal.config.base
    );
    md.push_str("| rank | window [m] | lanes | speed term | exit at | idle exit / coll [%] | faster exit / coll [%] | score | worst z |\n|---|---|---|---|---|---|---|---|---|\n");
    for (i, s) in cal.candidates.iter().take(top).enumerate() {
        let c = &s.candidate;
        let lanes: Vec<String> = c.lanes.iter().map(|l| l.to_string()).collect();
        let (wp, wc, wz) = s.worst();
        let _ = writeln!(
            md,
            "| {} | [{}, {}] | {} | {} | {} | {:.1} / {:.1} | {:.1} / {:.1} | {:.1} | {:+.1} ({wp} {}) |",
            i + 1,
            c.window[0],
            c.window[1],
            lanes.join("+"),
            speed_name(c.speed_reward),
            c.arrival.name(),
            s.fit("idle", Column::ReachExit).ours,
            s.fit("idle", Column::Collision).ours,
            s.fit("faster", Column::ReachExit).ours,
            s.fit("faster", Column::Collision).ours,
            s.score,
            wz,
            wc.name()
        );
    }
    if !cal.refined.is_empty() {
        let _ = writeln!(
            md,
            "\nThe best {} with randomized lanes again, on {} fresh episodes (seed {}):\n\n| rank | candidate | idle exit / coll [%] | faster exit / coll [%] | score | sweep rank | ruled out by the paper |\n|---|---|---|---|---|---|---|",
            cal.refined.len(),
            cal.config.refine_episodes,
            cal.config.refine_seed
        );
        for (i, s) in cal.refined.iter().enumerate() {
            let sweep_rank = cal
                .candidates
                .iter()
                .position(|x| x.candidate == s.candidate)
                .map_or(0, |p| p + 1);
            let _ = writeln!(
                md,
                "| {} | {} | {:.1} / {:.1} | {:.1} / {:.1} | {:.1} | {sweep_rank} | {} |",
                i + 1,
                s.candidate.label(),
                s.fit("idle", Column::ReachExit).ours,
                s.fit("idle", Column::Collision).ours,
                s.fit("faster", Column::ReachExit).ours,
                s.fit("faster", Column::Collision).ours,
                s.score,
                if s.departures.is_empty() {
                    "–".to_string()
                } else {
                    s.departures.join("; ")
                }
            );
        }
    }
    let w = cal.winner();
    let _ = writeln!(
        md,
        "\nThe winner, {} (score {:.1}, {} episodes per stand-in):\n\n| stand-in | column | ours (mean ± sd) | paper (mean ± sd, n = 400) | z |\n|---|---|---|---|---|",
        w.candidate.label(),
        w.score,
        w.stand_ins[0].episodes
    );
    if !w.departures.is_empty() {
        let _ = writeln!(
            md,
            "\n**Every refined candidate departs from the paper**; the best shown: {}.\n",
            w.departures.join("; ")
        );
    }
    for s in &w.stand_ins {
        for f in &s.fits {
            let _ = writeln!(
                md,
                "| `{}` for {} | {} | {:.2} ± {:.2} | {:.2} ± {:.2} | {:+.2} |",
                s.policy,
                s.row,
                f.column.name(),
                f.ours,
                f.ours_sd,
                f.paper,
                f.paper_sd,
                f.z
            );
        }
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A hand-computed z: 5 % against the paper's 6 ± 23.78 over 400, ours over 2,000.
    #[test]
    fn z_is_the_difference_over_its_standard_error() {
        let paper = Printed {
            mean: 6.0,
            sd: 23.78,
        };
        let ours_sd = (0.05f64 * 0.95 * 2000.0 / 1999.0).sqrt() * 100.0;
        let se =
            (23.78f64.powi(2) / 400.0 + 0.005f64.powi(2) / 3.0 + ours_sd.powi(2) / 2000.0).sqrt();
        let z = z_score(5.0, ours_sd, 2000, paper);
        assert!((z - (-1.0 / se)).abs() < 1e-12, "{z}");
        assert!((se - 1.2850).abs() < 1e-3, "{se}");
        // equal figures with no spread on either side fit exactly, never divide by zero
        assert_eq!(
            z_score(
                22.0,
                0.0,
                10,
                Printed {
                    mean: 22.0,
                    sd: 0.0
                }
            ),
            0.0
        );
    }

    /// The default grid's candidates are valid scenarios, and a candidate changes only its
    /// four choices.
    #[test]
    fn the_default_grid_is_valid_and_changes_only_its_choices() {
        let cfg = CalibrationConfig::default();
        cfg.validate().unwrap();
        assert_eq!(cfg.candidates().len(), 732);
        let base = ScenarioConfig::tight();
        let c = &cfg.candidates()[5];
        let mut s = c.scenario(&base);
        assert_ne!(s, base);
        s.interact_upstream_range = base.interact_upstream_range;
        s.interact_lanes = base.interact_lanes.clone();
        s.env.speed_reward = base.env.speed_reward;
        s.env.arrival_roads = base.env.arrival_roads.clone();
        assert_eq!(s, base);
        let back: CalibrationConfig = toml::from_str(&cfg.to_toml().unwrap()).unwrap();
        assert_eq!(back, cfg);
    }

    /// `calibrated` is the committed calibration's winner, choice for choice
    /// (`uwdt scenario calibrate --json docs/results/calibration/calibration.json`).
    #[test]
    fn the_calibrated_scenario_is_the_committed_calibrations_winner() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../docs/results/calibration/calibration.json"
        );
        let cal: Calibration =
            serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        assert_eq!(cal.config, CalibrationConfig::default());
        let w = cal.winner();
        assert!(w.departures.is_empty(), "{:?}", w.departures);
        assert_eq!(
            w.candidate.scenario(&cal.config.base.config()),
            ScenarioConfig::calibrated()
        );
        // the refined ranking is sorted and every refined candidate has randomized lanes
        assert!(cal.refined.windows(2).all(|p| p[0].score <= p[1].score));
        assert!(cal.refined.iter().all(|s| s.candidate.lanes.len() >= 2));
    }

    /// One lane, or a rate outside the paper's 95 % interval, rules a candidate out.
    #[test]
    fn the_paper_rules_out_one_lane_and_rates_outside_its_interval() {
        let fit = |column, z| Fit {
            column,
            ours: 0.0,
            ours_sd: 0.0,
            paper: 0.0,
            paper_sd: 0.0,
            z,
        };
        let stand = |z| StandIn {
            policy: "faster".into(),
            row: "DT".into(),
            episodes: 10,
            fits: vec![fit(Column::Collision, z), fit(Column::AverageSpeed, 9.0)],
        };
        let c = |lanes: Vec<u8>| Candidate {
            window: [36.0, 80.0],
            lanes,
            speed_reward: SpeedReward::SpeedIndex,
            arrival: ArrivalPoint::ExitStraight,
        };
        assert!(departures(&c(vec![0, 1]), &[stand(1.9)]).is_empty());
        assert_eq!(departures(&c(vec![1]), &[stand(1.9)]).len(), 1);
        let d = departures(&c(vec![0, 1]), &[stand(-2.0)]);
        assert!(d.len() == 1 && d[0].contains("collision"), "{d:?}");
    }

    /// Bad grids are refused naming the field.
    #[test]
    fn bad_grids_name_the_field() {
        let mut c = CalibrationConfig {
            windows: vec![[40.0, 30.0]],
            ..CalibrationConfig::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("interact_upstream_range"), "{e}");
        c.windows = vec![[30.0, 40.0]];
        c.lanes = vec![vec![2]];
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("interact_lanes"), "{e}");
        c.lanes = vec![];
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("at least one"), "{e}");
        c.lanes = vec![vec![0]];
        c.episodes = 0;
        assert!(c.validate().unwrap_err().to_string().contains("episodes"));
        c.episodes = 10;
        c.refine_seed = c.seed;
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("refine_seed"));
    }
}
