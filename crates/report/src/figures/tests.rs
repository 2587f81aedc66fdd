//! End-to-end tests: both figure kinds written to disk, determinism, and
//! input validation.

use super::output::with_ext;
use super::*;
use std::sync::atomic::{AtomicUsize, Ordering};

const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A];
const METHODS: [&str; 5] = ["CQL", "SAC", "BC", "DT", "UWDT"];

/// A fresh directory per test (tests run in parallel in one process).
fn temp_dir(tag: &str) -> PathBuf {
    static N: AtomicUsize = AtomicUsize::new(0);
    let dir = std::env::temp_dir().join(format!(
        "uwdt-report-{tag}-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Deterministic pseudo-noise in [-1, 1] (no rand dependency).
fn noise(i: usize, j: usize) -> f64 {
    let h = (i as u64 * 2_654_435_761 + j as u64 * 40_503 + 12_345) % 10_007;
    h as f64 / 10_007.0 * 2.0 - 1.0
}

/// Realistic-looking curves: per-method speed (0–16 m/s) or reward (0–1)
/// over decision steps 1..=22, with a band that widens over time.
fn series(method: usize, panel: usize, reward: bool) -> Series {
    let x: Vec<f64> = (1..=22).map(f64::from).collect();
    let (scale, width) = if reward { (1.0, 0.06) } else { (16.0, 0.8) };
    let target = [0.55, 0.45, 0.62, 0.72, 0.85][method] - 0.04 * panel as f64;
    let mean: Vec<f64> = x
        .iter()
        .enumerate()
        .map(|(i, &t)| {
            let rise = 1.0 - (-t / (3.0 + method as f64)).exp();
            (scale * (target * rise + 0.02 * noise(i, method + 7 * panel))).clamp(0.0, scale)
        })
        .collect();
    let half: Vec<f64> = (0..x.len())
        .map(|i| width * (1.0 + i as f64 / 22.0) * (1.0 + 0.3 * noise(i, method)))
        .collect();
    Series {
        name: METHODS[method].into(),
        lo: mean.iter().zip(&half).map(|(m, h)| m - h).collect(),
        hi: mean.iter().zip(&half).map(|(m, h)| m + h).collect(),
        x,
        mean,
    }
}

fn panels() -> Vec<Panel> {
    let scenarios = ["highway", "merge", "roundabout"];
    let mut out = Vec::new();
    for reward in [false, true] {
        for (pi, sc) in scenarios.iter().enumerate() {
            out.push(Panel {
                title: format!("{sc}: {}", if reward { "reward" } else { "speed" }),
                x_label: "decision step".into(),
                y_label: if reward { "reward" } else { "speed (m/s)" }.into(),
                series: (0..METHODS.len()).map(|m| series(m, pi, reward)).collect(),
                y_range: reward.then_some((0.0, 1.0)),
            });
        }
    }
    out
}

/// Bins of an entropy-like distribution over 0.9–1.6 nats.
fn entropy_hist() -> (Vec<f64>, Vec<u64>, Vec<(String, f64)>) {
    let edges: Vec<f64> = (0..=35).map(|i| 0.9 + 0.02 * f64::from(i)).collect();
    let counts = (0..35)
        .map(|i| {
            let c = 0.9 + 0.02 * (i as f64 + 0.5);
            let g = (-((c - 1.3) / 0.12).powi(2) / 2.0).exp();
            (400.0 * g * (1.0 + 0.15 * noise(i, 3))).round() as u64
        })
        .collect();
    let markers = vec![("H_min".to_string(), 0.994), ("H_max".to_string(), 1.512)];
    (edges, counts, markers)
}

fn check_outputs(paths: &[PathBuf; 2], texts: &[&str]) {
    let png = std::fs::read(&paths[0]).unwrap();
    assert!(png.len() > 5_000, "PNG too small: {} bytes", png.len());
    assert_eq!(png[..8], PNG_SIGNATURE);
    let svg = std::fs::read_to_string(&paths[1]).unwrap();
    assert!(svg.contains("<svg"));
    for t in texts {
        assert!(svg.contains(t), "SVG lacks {t:?}");
    }
}

#[test]
fn line_grid_writes_png_and_svg() {
    let dir = temp_dir("grid");
    let panels = panels();
    let paths = line_grid(
        &dir.join("fig.speed"),
        "Closed-loop evaluation",
        2,
        3,
        &panels,
    )
    .unwrap();
    assert_eq!(paths[0], dir.join("fig.speed.png"));
    assert_eq!(paths[1], dir.join("fig.speed.svg"));
    let mut texts: Vec<&str> = METHODS.to_vec();
    texts.extend(panels.iter().map(|p| p.title.as_str()));
    texts.push("Closed-loop evaluation");
    check_outputs(&paths, &texts);
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn histogram_writes_png_and_svg() {
    let dir = temp_dir("hist");
    let (edges, counts, markers) = entropy_hist();
    let paths = histogram(
        &dir.join("entropy"),
        "Action entropy",
        "entropy (nats)",
        &edges,
        &counts,
        &markers,
    )
    .unwrap();
    check_outputs(
        &paths,
        &["Action entropy", "H_min = 0.994", "H_max = 1.512"],
    );
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn same_input_same_bytes() {
    let dir = temp_dir("det");
    let panels = panels();
    let a = line_grid(&dir.join("a"), "t", 2, 3, &panels).unwrap();
    let b = line_grid(&dir.join("b"), "t", 2, 3, &panels).unwrap();
    for (pa, pb) in a.iter().zip(&b) {
        assert_eq!(std::fs::read(pa).unwrap(), std::fs::read(pb).unwrap());
    }
    let (edges, counts, markers) = entropy_hist();
    let a = histogram(&dir.join("ha"), "h", "x", &edges, &counts, &markers).unwrap();
    let b = histogram(&dir.join("hb"), "h", "x", &edges, &counts, &markers).unwrap();
    for (pa, pb) in a.iter().zip(&b) {
        assert_eq!(std::fs::read(pa).unwrap(), std::fs::read(pb).unwrap());
    }
    std::fs::remove_dir_all(dir).unwrap();
}

fn assert_data_err(r: Result<[PathBuf; 2], FigureError>, stem: &Path, needle: &str) {
    match r {
        Err(e @ FigureError::Data { .. }) => {
            let msg = e.to_string();
            assert!(msg.contains(&stem.display().to_string()), "{msg}");
            assert!(msg.contains(needle), "{msg}");
        }
        other => panic!("expected Data error, got {other:?}"),
    }
    assert!(!with_ext(stem, "png").exists());
    assert!(!with_ext(stem, "svg").exists());
}

#[test]
fn bad_input_is_a_data_error_naming_the_file() {
    let dir = temp_dir("bad");
    let stem = dir.join("broken");
    let good = panels();

    let mut p = good.clone();
    p[1].series[2].lo.pop();
    assert_data_err(line_grid(&stem, "t", 2, 3, &p), &stem, "lengths differ");
    assert_data_err(line_grid(&stem, "t", 1, 3, &good), &stem, "do not fit");
    assert_data_err(line_grid(&stem, "t", 2, 3, &[]), &stem, "no panels");
    assert_data_err(line_grid(&stem, "t", 0, 3, &good), &stem, "no cells");
    let mut p = good.clone();
    p[0].series.clear();
    assert_data_err(line_grid(&stem, "t", 2, 3, &p), &stem, "no series");
    let mut p = good.clone();
    p[0].y_range = Some((1.0, 1.0));
    assert_data_err(line_grid(&stem, "t", 2, 3, &p), &stem, "y_range");
    let mut p = good.clone();
    for s in &mut p[0].series {
        s.mean.iter_mut().for_each(|m| *m = f64::NAN);
        s.lo.iter_mut().for_each(|m| *m = f64::NAN);
    }
    assert_data_err(line_grid(&stem, "t", 2, 3, &p), &stem, "no finite points");

    let (edges, counts, markers) = entropy_hist();
    assert_data_err(
        histogram(&stem, "h", "x", &edges[1..], &counts, &markers),
        &stem,
        "edges",
    );
    assert_data_err(
        histogram(&stem, "h", "x", &[0.0], &[], &[]),
        &stem,
        "no bins",
    );
    let mut e = edges.clone();
    e.swap(3, 4);
    assert_data_err(
        histogram(&stem, "h", "x", &e, &counts, &markers),
        &stem,
        "increasing",
    );
    let bad_marker = vec![("H".to_string(), f64::INFINITY)];
    assert_data_err(
        histogram(&stem, "h", "x", &edges, &counts, &bad_marker),
        &stem,
        "marker",
    );
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn non_finite_points_are_skipped() {
    let dir = temp_dir("nan");
    let mut p = panels();
    p.truncate(2);
    p[0].series[0].mean[5] = f64::NAN;
    p[0].series[1].hi[7] = f64::INFINITY;
    p[1].series[2].x[0] = f64::NAN;
    // No band at all for one series: lo = hi = mean.
    let s = &mut p[1].series[3];
    s.lo = s.mean.clone();
    s.hi = s.mean.clone();
    let paths = line_grid(&dir.join("nan"), "", 1, 2, &p).unwrap();
    check_outputs(&paths, &["CQL", "UWDT"]);
    std::fs::remove_dir_all(dir).unwrap();
}

/// Writes the example figures to `$UWDT_REPORT_FIGS` (for looking at
/// them); a no-op when the variable is unset.
#[test]
fn write_examples_when_asked() {
    let Some(dir) = std::env::var_os("UWDT_REPORT_FIGS") else {
        return;
    };
    let dir = PathBuf::from(dir);
    let g = line_grid(&dir.join("grid"), "Closed-loop evaluation", 2, 3, &panels()).unwrap();
    let (edges, counts, markers) = entropy_hist();
    let h = histogram(
        &dir.join("entropy"),
        "Action entropy of UWDT",
        "entropy (nats)",
        &edges,
        &counts,
        &markers,
    )
    .unwrap();
    // Narrow figure: legend wrapping, a gap (NaN), a band-less series
    // and names beyond the palette, no title.
    let mut narrow = panels();
    narrow.truncate(1);
    let s = &mut narrow[0].series;
    s[0].mean[9] = f64::NAN;
    s[4].lo = s[4].mean.clone();
    s[4].hi = s[4].mean.clone();
    for k in 0..5 {
        let mut extra = series(k, 1, false);
        extra.name = format!("ablation-{k}");
        extra.mean.iter_mut().for_each(|m| *m *= 0.6);
        s.push(extra);
    }
    let n = line_grid(&dir.join("narrow"), "", 1, 1, &narrow).unwrap();
    for p in g.iter().chain(&h).chain(&n) {
        println!("{} {}", p.display(), std::fs::metadata(p).unwrap().len());
    }
}
