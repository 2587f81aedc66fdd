//! The shard file format (version 2), little-endian:
//!
//! ```text
//! "UWDS" u32:version u64:config_hash u32:shard_index u32:n_episodes
//! n_episodes × Episode
//! u64:fnv1a64(all bytes before) "SDWU"
//!
//! Episode = u32:index u64:seed u8:n_circ u8:n_interact u8:flags(bit0 crashed, bit1 arrived)
//!           u16:n_steps u16:n_vehicles  n_vehicles × u8:role
//!           (n_steps + 1) × n_vehicles × Pose(f64 x, f64 y, f64 heading, f64 speed)
//!           n_steps × Step
//! Step    = u8:action u8:executed f64:reward f64:raw_reward u8:flags(bit0 terminated, bit1 truncated,
//!           bit2 arrived) f64:speed u8:lane_road u8:lane_id 5 × u32:visits 5 × f64:values
//! ```
//!
//! Poses `t = 0..=n_steps` are the vehicles before decision `t + 1` (t = 0: the reset state)
//! and after the last one: enough to recompute every occupancy grid exactly.

use crate::{DatasetError, EpisodeData, StepData};
use uwdt_sim::observation::Pose;
use uwdt_sim::Role;

pub const MAGIC: &[u8; 4] = b"UWDS";
pub const END: &[u8; 4] = b"SDWU";
/// 2: each step also records the executed action (DART noise), besides the expert's label.
pub const VERSION: u32 = 2;

/// 64-bit FNV-1a, the content checksum of shards and datasets.
pub use uwdt_store::fnv1a64;

struct W(Vec<u8>);

impl W {
    fn u8(&mut self, x: u8) {
        self.0.push(x);
    }
    fn u16(&mut self, x: u16) {
        self.0.extend_from_slice(&x.to_le_bytes());
    }
    fn u32(&mut self, x: u32) {
        self.0.extend_from_slice(&x.to_le_bytes());
    }
    fn u64(&mut self, x: u64) {
        self.0.extend_from_slice(&x.to_le_bytes());
    }
    fn f64(&mut self, x: f64) {
        self.0.extend_from_slice(&x.to_le_bytes());
    }
}

fn role_code(r: Role) -> u8 {
    match r {
        Role::Ego => 0,
        Role::Circulating => 1,
        Role::Interacting => 2,
        Role::Exiting => 3,
    }
}

/// Encodes a shard.
pub fn encode(config_hash: u64, shard_index: u32, episodes: &[EpisodeData]) -> Vec<u8> {
    let mut w = W(Vec::new());
    w.0.extend_from_slice(MAGIC);
    w.u32(VERSION);
    w.u64(config_hash);
    w.u32(shard_index);
    w.u32(episodes.len() as u32);
    for e in episodes {
        w.u32(e.index);
        w.u64(e.seed);
        w.u8(e.n_circ);
        w.u8(e.n_interact);
        w.u8(e.crashed as u8 | (e.arrived as u8) << 1);
        w.u16(e.steps.len() as u16);
        w.u16(e.roles.len() as u16);
        for r in &e.roles {
            w.u8(role_code(*r));
        }
        for p in &e.poses {
            w.f64(p.position[0]);
            w.f64(p.position[1]);
            w.f64(p.heading);
            w.f64(p.speed);
        }
        for s in &e.steps {
            w.u8(s.action);
            w.u8(s.executed);
            w.f64(s.reward);
            w.f64(s.raw_reward);
            w.u8(s.terminated as u8 | (s.truncated as u8) << 1 | (s.arrived as u8) << 2);
            w.f64(s.speed);
            w.u8(s.lane.0);
            w.u8(s.lane.1);
            for v in s.visits {
                w.u32(v);
            }
            for v in s.values {
                w.f64(v);
            }
        }
    }
    let sum = fnv1a64(&w.0);
    w.u64(sum);
    w.0.extend_from_slice(END);
    w.0
}

struct R<'a> {
    b: &'a [u8],
    at: usize,
}

impl R<'_> {
    /// A capacity for `n` items of at least `each` bytes: never more than the bytes left
    /// can hold, so a count read from a damaged (or forged) file cannot make a huge
    /// allocation before the reads run out and fail.
    fn cap(&self, n: usize, each: usize) -> usize {
        n.min((self.b.len() - self.at) / each.max(1))
    }

    fn take(&mut self, n: usize) -> Result<&[u8], String> {
        if self.at + n > self.b.len() {
            return Err(format!(
                "truncated: needed {n} more bytes at offset {}",
                self.at
            ));
        }
        let s = &self.b[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, String> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<u16, String> {
        Ok(u16::from_le_bytes(
            self.take(2)?.try_into().expect("2 bytes"),
        ))
    }
    fn u32(&mut self) -> Result<u32, String> {
        Ok(u32::from_le_bytes(
            self.take(4)?.try_into().expect("4 bytes"),
        ))
    }
    fn u64(&mut self) -> Result<u64, String> {
        Ok(u64::from_le_bytes(
            self.take(8)?.try_into().expect("8 bytes"),
        ))
    }
    fn f64(&mut self) -> Result<f64, String> {
        Ok(f64::from_le_bytes(
            self.take(8)?.try_into().expect("8 bytes"),
        ))
    }
}

/// The header of a shard.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ShardHeader {
    pub config_hash: u64,
    pub shard_index: u32,
    pub n_episodes: u32,
    pub checksum: u64,
}

/// Largest |x|, |y| of a pose [m]: 10,000 km. A vehicle past the end of its route drives on,
/// so an hour-long episode (the longest a scenario allows) can take one hundreds of
/// kilometres away; this bound is far beyond any of that, and catches only the absurd.
pub const MAX_COORDINATE: f64 = 1e7;
/// Largest |speed| of a recorded vehicle or step [m/s]. Starting speeds are normal draws,
/// not clipped (mean ≤ 40 m/s, standard deviation ≤ 10 by the scenario's bounds), so a
/// valid episode may start above the simulator's 40 m/s limit; 1,000 m/s is 96 standard
/// deviations beyond the largest mean.
pub const MAX_RECORDED_SPEED: f64 = 1e3;
/// Largest |reward| of a step: the reward weights are bounded by 100 each.
pub const MAX_REWARD: f64 = 1e4;

/// What a well-formed episode cannot be, checked behind the checksum: a record made by a
/// faulty writer or re-sealed by hand is refused naming the field, not learned from.
pub(crate) fn check_values(e: &EpisodeData) -> Result<(), String> {
    if e.steps.is_empty() {
        return Err("no steps (every episode records at least one decision)".into());
    }
    if e.roles.first() != Some(&Role::Ego)
        || e.roles.iter().filter(|r| **r == Role::Ego).count() != 1
    {
        return Err(format!(
            "roles {:?}: expected the ego first and only once",
            e.roles.iter().take(8).collect::<Vec<_>>()
        ));
    }
    if e.n_interact as usize > uwdt_sim::scenario::MAX_INTERACT {
        return Err(format!(
            "n_interact = {}: expected at most {}",
            e.n_interact,
            uwdt_sim::scenario::MAX_INTERACT
        ));
    }
    // circulating vehicles always find their places; an interacting one that finds no room
    // in `spawn_max_tries` is left out, so `n_interact` (the count drawn) may exceed those placed
    let count = |role: Role| e.roles.iter().filter(|r| **r == role).count();
    if count(Role::Circulating) != e.n_circ as usize
        || count(Role::Interacting) > e.n_interact as usize
    {
        return Err(format!(
            "n_circ = {}, n_interact = {} (drawn), but the roles list {} circulating and {} interacting vehicles",
            e.n_circ,
            e.n_interact,
            count(Role::Circulating),
            count(Role::Interacting)
        ));
    }
    let within = |x: f64, most: f64| x.is_finite() && x.abs() <= most;
    for (i, p) in e.poses.iter().enumerate() {
        let (t, v) = (i / e.roles.len(), i % e.roles.len());
        if !(within(p.position[0], MAX_COORDINATE)
            && within(p.position[1], MAX_COORDINATE)
            && within(p.heading, 1e6)
            && within(p.speed, MAX_RECORDED_SPEED))
        {
            return Err(format!(
                "pose of vehicle {v} at t = {t}: position {:?}, heading {}, speed {}: expected finite, |x|, |y| <= {MAX_COORDINATE} m, |speed| <= {MAX_RECORDED_SPEED} m/s",
                p.position, p.heading, p.speed
            ));
        }
    }
    let net = network();
    for (t, s) in e.steps.iter().enumerate() {
        if !(within(s.reward, MAX_REWARD) && within(s.raw_reward, MAX_REWARD)) {
            return Err(format!(
                "step {t}: reward {}, raw_reward {}: expected finite, at most {MAX_REWARD} in size",
                s.reward, s.raw_reward
            ));
        }
        if !within(s.speed, MAX_RECORDED_SPEED) {
            return Err(format!(
                "step {t}: speed {}: expected finite, at most {MAX_RECORDED_SPEED} m/s in size",
                s.speed
            ));
        }
        let (road, id) = s.lane;
        if road as usize >= net.roads.len() || id >= net.n_lanes(road as _) {
            return Err(format!(
                "step {t}: lane ({road}, {id}): not a lane of the roundabout ({} roads, at most 2 lanes each)",
                net.roads.len()
            ));
        }
        if s.values.iter().any(|v| !v.is_finite()) {
            return Err(format!("step {t}: values {:?}: expected finite", s.values));
        }
        if t + 1 < e.steps.len() && (s.terminated || s.truncated) {
            return Err(format!(
                "step {t}: terminated or truncated before the episode's last step"
            ));
        }
    }
    Ok(())
}

/// The road the records' lane indices refer to, made once.
fn network() -> &'static uwdt_sim::road::RoadNetwork {
    static NET: std::sync::OnceLock<uwdt_sim::road::RoadNetwork> = std::sync::OnceLock::new();
    NET.get_or_init(uwdt_sim::road::RoadNetwork::roundabout)
}

/// Decodes and verifies a shard (`file` names it in errors).
pub fn decode(
    bytes: &[u8],
    file: &std::path::Path,
) -> Result<(ShardHeader, Vec<EpisodeData>), DatasetError> {
    let bad = |m: String| DatasetError::Corrupt {
        file: file.to_path_buf(),
        message: m,
    };
    if bytes.len() < 4 || &bytes[..4] != MAGIC {
        return Err(bad("not a uwdt dataset shard (bad magic)".into()));
    }
    if bytes.len() < 36 {
        return Err(bad(format!("truncated: {} bytes", bytes.len())));
    }
    let version = u32::from_le_bytes(bytes[4..8].try_into().expect("4 bytes"));
    if version != VERSION {
        return Err(DatasetError::Version {
            file: file.to_path_buf(),
            found: version,
            expected: VERSION,
        });
    }
    if &bytes[bytes.len() - 4..] != END {
        return Err(bad("truncated or damaged: the end marker is missing".into()));
    }
    let body = &bytes[..bytes.len() - 12];
    let stored = u64::from_le_bytes(
        bytes[bytes.len() - 12..bytes.len() - 4]
            .try_into()
            .expect("8 bytes"),
    );
    let actual = fnv1a64(body);
    if stored != actual {
        return Err(bad(format!("checksum mismatch (stored {stored:016x}, content {actual:016x}): the file is corrupted")));
    }
    let mut r = R { b: body, at: 8 };
    let parse = |r: &mut R| -> Result<(ShardHeader, Vec<EpisodeData>), String> {
        let config_hash = r.u64()?;
        let shard_index = r.u32()?;
        let n = r.u32()?;
        let mut eps = Vec::with_capacity(r.cap(n as usize, 19));
        for _ in 0..n {
            let index = r.u32()?;
            let seed = r.u64()?;
            let n_circ = r.u8()?;
            let n_interact = r.u8()?;
            let flags = r.u8()?;
            let n_steps = r.u16()? as usize;
            let n_veh = r.u16()? as usize;
            let mut roles = Vec::with_capacity(r.cap(n_veh, 1));
            for _ in 0..n_veh {
                roles.push(match r.u8()? {
                    0 => Role::Ego,
                    1 => Role::Circulating,
                    2 => Role::Interacting,
                    3 => Role::Exiting,
                    c => return Err(format!("episode {index}: unknown role code {c}")),
                });
            }
            let mut poses = Vec::with_capacity(r.cap((n_steps + 1) * n_veh, 32));
            for _ in 0..(n_steps + 1) * n_veh {
                poses.push(Pose {
                    position: [r.f64()?, r.f64()?],
                    heading: r.f64()?,
                    speed: r.f64()?,
                });
            }
            let mut steps = Vec::with_capacity(r.cap(n_steps, 12));
            for _ in 0..n_steps {
                let action = r.u8()?;
                if action > 4 {
                    return Err(format!("episode {index}: action {action} is not 0..=4"));
                }
                let executed = r.u8()?;
                if executed > 4 {
                    return Err(format!(
                        "episode {index}: executed action {executed} is not 0..=4"
                    ));
                }
                let reward = r.f64()?;
                let raw_reward = r.f64()?;
                let f = r.u8()?;
                let speed = r.f64()?;
                let lane = (r.u8()?, r.u8()?);
                let mut visits = [0u32; 5];
                for v in visits.iter_mut() {
                    *v = r.u32()?;
                }
                let mut values = [0f64; 5];
                for v in values.iter_mut() {
                    *v = r.f64()?;
                }
                steps.push(StepData {
                    action,
                    executed,
                    reward,
                    raw_reward,
                    terminated: f & 1 != 0,
                    truncated: f & 2 != 0,
                    arrived: f & 4 != 0,
                    speed,
                    lane,
                    visits,
                    values,
                });
            }
            let e = EpisodeData {
                index,
                seed,
                n_circ,
                n_interact,
                crashed: flags & 1 != 0,
                arrived: flags & 2 != 0,
                roles,
                poses,
                steps,
            };
            check_values(&e).map_err(|m| format!("episode {index}: {m}"))?;
            eps.push(e);
        }
        if r.at != r.b.len() {
            return Err(format!(
                "{} unexpected bytes after the last episode",
                r.b.len() - r.at
            ));
        }
        Ok((
            ShardHeader {
                config_hash,
                shard_index,
                n_episodes: n,
                checksum: stored,
            },
            eps,
        ))
    };
    parse(&mut r).map_err(bad)
}
