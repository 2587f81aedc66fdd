//! Export to NumPy's `.npz` (a ZIP64 archive of `.npy` arrays, stored uncompressed), readable
//! with numpy alone: `np.load("expert.npz")`. Arrays are flat over decision steps, with
//! per-episode arrays alongside (see `docs/dataset.md`).

use crate::{Dataset, DatasetError, EpisodeData, StepData};
use std::io::{Seek, SeekFrom, Write};
use std::path::Path;
use uwdt_sim::RoadNetwork;

struct Entry {
    name: String,
    offset: u64,
    size: u64,
    crc: u32,
}

/// A streaming ZIP64 writer for uncompressed members.
struct Zip<W: Write + Seek> {
    w: W,
    entries: Vec<Entry>,
    pos: u64,
}

const DOS_DATE: u16 = (1 << 5) | 1; // 1980-01-01, fixed: same bytes every run

impl<W: Write + Seek> Zip<W> {
    fn new(w: W) -> Self {
        Self {
            w,
            entries: Vec::new(),
            pos: 0,
        }
    }

    fn put(&mut self, b: &[u8]) -> std::io::Result<()> {
        self.w.write_all(b)?;
        self.pos += b.len() as u64;
        Ok(())
    }

    fn local_header(&mut self, name: &str, crc: u32, size: u64) -> std::io::Result<()> {
        let mut h = Vec::with_capacity(50 + name.len());
        h.extend_from_slice(&0x0403_4b50u32.to_le_bytes());
        h.extend_from_slice(&45u16.to_le_bytes());
        h.extend_from_slice(&0u16.to_le_bytes()); // flags
        h.extend_from_slice(&0u16.to_le_bytes()); // stored
        h.extend_from_slice(&0u16.to_le_bytes()); // time
        h.extend_from_slice(&DOS_DATE.to_le_bytes());
        h.extend_from_slice(&crc.to_le_bytes());
        h.extend_from_slice(&u32::MAX.to_le_bytes());
        h.extend_from_slice(&u32::MAX.to_le_bytes());
        h.extend_from_slice(&(name.len() as u16).to_le_bytes());
        h.extend_from_slice(&20u16.to_le_bytes());
        h.extend_from_slice(name.as_bytes());
        h.extend_from_slice(&1u16.to_le_bytes());
        h.extend_from_slice(&16u16.to_le_bytes());
        h.extend_from_slice(&size.to_le_bytes());
        h.extend_from_slice(&size.to_le_bytes());
        self.w.write_all(&h)
    }

    /// Writes one member whose bytes come from `fill` (streamed), patching the header after.
    fn member(
        &mut self,
        name: &str,
        fill: impl FnOnce(&mut dyn FnMut(&[u8]) -> std::io::Result<()>) -> std::io::Result<()>,
    ) -> std::io::Result<()> {
        let offset = self.pos;
        self.local_header(name, 0, 0)?;
        let header_len = 50 + name.len() as u64;
        self.pos += header_len;
        let mut crc = crc32fast::Hasher::new();
        let mut size = 0u64;
        {
            let w = &mut self.w;
            let mut sink = |b: &[u8]| {
                crc.update(b);
                size += b.len() as u64;
                w.write_all(b)
            };
            fill(&mut sink)?;
        }
        self.pos += size;
        let crc = crc.finalize();
        self.w.seek(SeekFrom::Start(offset))?;
        self.local_header(name, crc, size)?;
        self.w.seek(SeekFrom::Start(self.pos))?;
        self.entries.push(Entry {
            name: name.into(),
            offset,
            size,
            crc,
        });
        Ok(())
    }

    fn finish(mut self) -> std::io::Result<W> {
        let cd_start = self.pos;
        let entries = std::mem::take(&mut self.entries);
        for e in &entries {
            let mut h = Vec::new();
            h.extend_from_slice(&0x0201_4b50u32.to_le_bytes());
            h.extend_from_slice(&45u16.to_le_bytes());
            h.extend_from_slice(&45u16.to_le_bytes());
            h.extend_from_slice(&0u16.to_le_bytes());
            h.extend_from_slice(&0u16.to_le_bytes());
            h.extend_from_slice(&0u16.to_le_bytes());
            h.extend_from_slice(&DOS_DATE.to_le_bytes());
            h.extend_from_slice(&e.crc.to_le_bytes());
            h.extend_from_slice(&u32::MAX.to_le_bytes());
            h.extend_from_slice(&u32::MAX.to_le_bytes());
            h.extend_from_slice(&(e.name.len() as u16).to_le_bytes());
            h.extend_from_slice(&28u16.to_le_bytes());
            h.extend_from_slice(&0u16.to_le_bytes()); // comment
            h.extend_from_slice(&0u16.to_le_bytes()); // disk
            h.extend_from_slice(&0u16.to_le_bytes()); // internal attrs
            h.extend_from_slice(&0u32.to_le_bytes()); // external attrs
            h.extend_from_slice(&u32::MAX.to_le_bytes());
            h.extend_from_slice(e.name.as_bytes());
            h.extend_from_slice(&1u16.to_le_bytes());
            h.extend_from_slice(&24u16.to_le_bytes());
            h.extend_from_slice(&e.size.to_le_bytes());
            h.extend_from_slice(&e.size.to_le_bytes());
            h.extend_from_slice(&e.offset.to_le_bytes());
            self.put(&h)?;
        }
        let cd_size = self.pos - cd_start;
        let z64 = self.pos;
        let n = entries.len() as u64;
        let mut t = Vec::new();
        t.extend_from_slice(&0x0606_4b50u32.to_le_bytes());
        t.extend_from_slice(&44u64.to_le_bytes());
        t.extend_from_slice(&45u16.to_le_bytes());
        t.extend_from_slice(&45u16.to_le_bytes());
        t.extend_from_slice(&0u32.to_le_bytes());
        t.extend_from_slice(&0u32.to_le_bytes());
        t.extend_from_slice(&n.to_le_bytes());
        t.extend_from_slice(&n.to_le_bytes());
        t.extend_from_slice(&cd_size.to_le_bytes());
        t.extend_from_slice(&cd_start.to_le_bytes());
        t.extend_from_slice(&0x0706_4b50u32.to_le_bytes());
        t.extend_from_slice(&0u32.to_le_bytes());
        t.extend_from_slice(&z64.to_le_bytes());
        t.extend_from_slice(&1u32.to_le_bytes());
        t.extend_from_slice(&0x0605_4b50u32.to_le_bytes());
        t.extend_from_slice(&0u16.to_le_bytes());
        t.extend_from_slice(&0u16.to_le_bytes());
        t.extend_from_slice(&u16::MAX.to_le_bytes());
        t.extend_from_slice(&u16::MAX.to_le_bytes());
        t.extend_from_slice(&u32::MAX.to_le_bytes());
        t.extend_from_slice(&u32::MAX.to_le_bytes());
        t.extend_from_slice(&0u16.to_le_bytes());
        self.put(&t)?;
        Ok(self.w)
    }
}

/// The values of one exported array, by numpy dtype.
#[derive(Clone, Debug, PartialEq)]
pub enum Values {
    I64(Vec<i64>),
    U32(Vec<u32>),
    U64(Vec<u64>),
    F64(Vec<f64>),
    Bool(Vec<bool>),
}

impl Values {
    /// numpy's type string.
    pub fn descr(&self) -> &'static str {
        match self {
            Values::I64(_) => "<i8",
            Values::U32(_) => "<u4",
            Values::U64(_) => "<u8",
            Values::F64(_) => "<f8",
            Values::Bool(_) => "|b1",
        }
    }

    fn to_le_bytes(&self) -> Vec<u8> {
        match self {
            Values::I64(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            Values::U32(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            Values::U64(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            Values::F64(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            Values::Bool(v) => v.iter().map(|&x| x as u8).collect(),
        }
    }
}

/// One exported array beside the grids: its name in the npz, its shape, its values.
#[derive(Clone, Debug, PartialEq)]
pub struct Column {
    pub name: &'static str,
    pub shape: Vec<usize>,
    pub values: Values,
}

/// Every array of the export but the observations, in the npz's order: per-step arrays
/// flat over the episodes' decision steps, then per-episode ones (`docs/dataset.md`). The
/// Python package's `load_dataset` reads the same table.
pub fn columns(eps: &[EpisodeData]) -> Vec<Column> {
    let steps = || eps.iter().flat_map(|e| e.steps.iter());
    let t = steps().count();
    let n = eps.len();
    let col = |name, shape: Vec<usize>, values| Column {
        name,
        shape,
        values,
    };
    let i64s = |f: fn(&StepData) -> i64| Values::I64(steps().map(f).collect());
    let f64s = |f: fn(&StepData) -> f64| Values::F64(steps().map(f).collect());
    let bools = |f: fn(&StepData) -> bool| Values::Bool(steps().map(f).collect());
    let per_episode = |f: fn(&EpisodeData) -> i64| Values::I64(eps.iter().map(f).collect());
    let mut at = 0i64;
    let starts = eps
        .iter()
        .map(|e| {
            let s = at;
            at += e.steps.len() as i64;
            s
        })
        .collect();
    vec![
        col("actions", vec![t], i64s(|s| s.action as i64)),
        col("executed_actions", vec![t], i64s(|s| s.executed as i64)),
        col("rewards", vec![t], f64s(|s| s.reward)),
        col("raw_rewards", vec![t], f64s(|s| s.raw_reward)),
        col("terminations", vec![t], bools(|s| s.terminated)),
        col("truncations", vec![t], bools(|s| s.truncated)),
        col("arrived", vec![t], bools(|s| s.arrived)),
        col("speeds", vec![t], f64s(|s| s.speed)),
        col(
            "lanes",
            vec![t, 2],
            Values::I64(
                steps()
                    .flat_map(|s| [s.lane.0 as i64, s.lane.1 as i64])
                    .collect(),
            ),
        ),
        col(
            "mcts_visits",
            vec![t, 5],
            Values::U32(steps().flat_map(|s| s.visits).collect()),
        ),
        col(
            "mcts_values",
            vec![t, 5],
            Values::F64(steps().flat_map(|s| s.values).collect()),
        ),
        col(
            "episode_index",
            vec![t],
            Values::I64(
                eps.iter()
                    .flat_map(|e| std::iter::repeat_n(e.index as i64, e.steps.len()))
                    .collect(),
            ),
        ),
        col("episode_starts", vec![n], Values::I64(starts)),
        col(
            "episode_lengths",
            vec![n],
            per_episode(|e| e.steps.len() as i64),
        ),
        col(
            "episode_seeds",
            vec![n],
            Values::U64(eps.iter().map(|e| e.seed).collect()),
        ),
        col("episode_n_circ", vec![n], per_episode(|e| e.n_circ as i64)),
        col(
            "episode_n_interact",
            vec![n],
            per_episode(|e| e.n_interact as i64),
        ),
        col(
            "episode_crashed",
            vec![n],
            Values::Bool(eps.iter().map(|e| e.crashed).collect()),
        ),
        col(
            "episode_arrived",
            vec![n],
            Values::Bool(eps.iter().map(|e| e.arrived).collect()),
        ),
    ]
}

/// What to put in the export.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExportObservations {
    /// The occupancy grids, recomputed exactly (float32, 32.8 kB per step).
    Grid,
    /// Only the vehicle poses (`(steps + episodes, n_vehicles_max, 4)` float64, NaN-padded).
    Poses,
}

/// Writes `dataset` (episodes `range`) as an `.npz` at `path` (atomically).
pub fn write_npz(
    dataset: &Dataset,
    range: std::ops::Range<usize>,
    obs: ExportObservations,
    net: &RoadNetwork,
    path: &Path,
) -> Result<(), DatasetError> {
    let eps = &dataset.episodes
        [range.start.min(dataset.episodes.len())..range.end.min(dataset.episodes.len())];
    let mut out = uwdt_store::AtomicFile::create(path)?;
    let tmp = out.temp_path().to_path_buf();
    let ioe = |source| DatasetError::Io {
        file: tmp.clone(),
        source,
    };
    let f = std::io::BufWriter::with_capacity(1 << 20, out.file().try_clone().map_err(ioe)?);
    let mut z = Zip::new(f);
    let t_total: usize = eps.iter().map(|e| e.steps.len()).sum();
    let n_eps = eps.len();
    let grid = crate::paper_grid();
    let [c, nx, ny] = grid.shape();
    let mut buf = vec![0f32; grid.len()];
    macro_rules! array {
        ($name:expr, $descr:expr, $shape:expr, $write:expr) => {
            z.member(concat!($name, ".npy"), |sink| {
                sink(&uwdt_sim::npy::header($descr, &$shape))?;
                #[allow(clippy::redundant_closure_call)]
                ($write)(sink)
            })
            .map_err(ioe)?
        };
    }
    type Sink<'a> = &'a mut dyn FnMut(&[u8]) -> std::io::Result<()>;
    match obs {
        ExportObservations::Grid => {
            array!(
                "observations",
                "<f4",
                [t_total, c, nx, ny],
                |sink: Sink| -> std::io::Result<()> {
                    for e in eps {
                        for t in 0..e.steps.len() {
                            e.observation(net, &grid, t, &mut buf);
                            let bytes: Vec<u8> = buf.iter().flat_map(|x| x.to_le_bytes()).collect();
                            sink(&bytes)?;
                        }
                    }
                    Ok(())
                }
            );
            array!(
                "final_observations",
                "<f4",
                [n_eps, c, nx, ny],
                |sink: Sink| -> std::io::Result<()> {
                    for e in eps {
                        e.observation(net, &grid, e.steps.len(), &mut buf);
                        let bytes: Vec<u8> = buf.iter().flat_map(|x| x.to_le_bytes()).collect();
                        sink(&bytes)?;
                    }
                    Ok(())
                }
            );
        }
        ExportObservations::Poses => {
            let vmax = eps.iter().map(|e| e.n_vehicles()).max().unwrap_or(0);
            array!(
                "poses",
                "<f8",
                [t_total + n_eps, vmax, 4],
                |sink: Sink| -> std::io::Result<()> {
                    for e in eps {
                        for t in 0..=e.steps.len() {
                            let mut row = vec![f64::NAN; vmax * 4];
                            for (k, p) in e.poses_at(t).iter().enumerate() {
                                row[4 * k..4 * k + 4].copy_from_slice(&[
                                    p.position[0],
                                    p.position[1],
                                    p.heading,
                                    p.speed,
                                ]);
                            }
                            sink(
                                &row.iter()
                                    .flat_map(|x| x.to_le_bytes())
                                    .collect::<Vec<u8>>(),
                            )?;
                        }
                    }
                    Ok(())
                }
            );
        }
    }
    for col in columns(eps) {
        z.member(&format!("{}.npy", col.name), |sink| {
            sink(&uwdt_sim::npy::header(col.values.descr(), &col.shape))?;
            sink(&col.values.to_le_bytes())
        })
        .map_err(ioe)?;
    }
    let mut f = z.finish().map_err(ioe)?;
    f.flush().map_err(ioe)?;
    drop(f);
    out.commit()?;
    Ok(())
}
