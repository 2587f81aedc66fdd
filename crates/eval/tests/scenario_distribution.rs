//! The scenario distribution matches highway-env's: over thousands of seeds, the scripted
//! policies' outcome rates from our sampler (ChaCha20) agree with highway-env running the
//! reference scenario, in both named scenarios: `tight` (`tests/fixtures/reference_rates.json`,
//! 1000 seeds, made by `tools/reference/outcome_rates.py`; for the random policy pooled with
//! 2000 more seeds, `reference_rates_random_extra.json`) and `calibrated`
//! (`reference_rates_calibrated.json`, 1000 seeds, `outcome_rates.py --overrides` with its
//! three keys). The samplers use different random streams, so the
//! comparison is statistical: a two-sample z statistic per metric, |z| < 3.5
//! (p ≈ 5e-4 per comparison for equal distributions). Seeds are fixed: the test is
//! deterministic.

use serde_json::Value;
use std::sync::Arc;
use uwdt_eval::{evaluate, EvalOptions, EvalSummary, ScriptedKind, ScriptedPolicy};
use uwdt_sim::scenario::ScenarioConfig;
use uwdt_sim::RoadNetwork;

const EPISODES: usize = 2000;
const Z_MAX: f64 = 3.5;

fn rate_z(p1: f64, n1: f64, p2: f64, n2: f64) -> f64 {
    let p = (p1 * n1 + p2 * n2) / (n1 + n2);
    let se = (p * (1.0 - p) * (1.0 / n1 + 1.0 / n2)).sqrt();
    if se == 0.0 {
        if p1 == p2 {
            0.0
        } else {
            f64::INFINITY
        }
    } else {
        (p1 - p2) / se
    }
}

fn mean_z(m1: f64, s1: f64, n1: f64, m2: f64, s2: f64, n2: f64) -> f64 {
    let se = (s1 * s1 / n1 + s2 * s2 / n2).sqrt();
    if se < 1e-9 {
        // both samples constant (e.g. SLOWER): the values themselves must agree
        if (m1 - m2).abs() < 1e-3 {
            0.0
        } else {
            f64::INFINITY
        }
    } else {
        (m1 - m2) / se
    }
}

/// Pools two reference summaries of the same policy (rates and means weighted by episodes,
/// standard deviations combined exactly).
fn pool(a: &Value, b: &Value) -> Value {
    let (na, nb) = (
        a["episodes"].as_f64().unwrap(),
        b["episodes"].as_f64().unwrap(),
    );
    let n = na + nb;
    let mean = |k: &str| (a[k].as_f64().unwrap() * na + b[k].as_f64().unwrap() * nb) / n;
    let std = |m: &str, s: &str| {
        let (ma, mb, sa, sb) = (
            a[m].as_f64().unwrap(),
            b[m].as_f64().unwrap(),
            a[s].as_f64().unwrap(),
            b[s].as_f64().unwrap(),
        );
        // inputs are population (ddof = 0) standard deviations
        let m = (ma * na + mb * nb) / n;
        ((na * (sa * sa + (ma - m).powi(2)) + nb * (sb * sb + (mb - m).powi(2))) / n).sqrt()
    };
    serde_json::json!({
        "episodes": n,
        "collision_rate": mean("collision_rate"),
        "exit_rate": mean("exit_rate"),
        "success_rate": mean("success_rate"),
        "mean_speed": mean("mean_speed"),
        "mean_speed_std": std("mean_speed", "mean_speed_std"),
        "mean_return": mean("mean_return"),
        "return_std": std("mean_return", "return_std"),
    })
}

#[test]
fn scripted_outcome_rates_match_highway_env() {
    let mut reference: Value =
        serde_json::from_str(include_str!("../../../tests/fixtures/reference_rates.json")).unwrap();
    let extra: Value = serde_json::from_str(include_str!(
        "../../../tests/fixtures/reference_rates_random_extra.json"
    ))
    .unwrap();
    reference["random"] = pool(&reference["random"], &extra["random"]);
    check_against(&reference, &ScenarioConfig::tight(), "tight");
}

#[test]
fn calibrated_outcome_rates_match_highway_env() {
    let reference: Value = serde_json::from_str(include_str!(
        "../../../tests/fixtures/reference_rates_calibrated.json"
    ))
    .unwrap();
    // the fixture was made with exactly the keys that turn tight into calibrated
    let over = &reference["meta"]["overrides"];
    let mut cfg = ScenarioConfig::tight();
    cfg.interact_upstream_range =
        serde_json::from_value(over["interact_upstream_range"].clone()).unwrap();
    cfg.env.speed_reward = serde_json::from_value(over["speed_reward"].clone()).unwrap();
    cfg.env.arrival_roads = serde_json::from_value(over["arrival_roads"].clone()).unwrap();
    assert_eq!(
        cfg,
        ScenarioConfig::calibrated(),
        "the fixture's overrides are calibrated's"
    );
    check_against(&reference, &cfg, "calibrated");
}

/// Every scripted policy's rates and means in `scenario` against highway-env's `reference`.
fn check_against(reference: &Value, scenario: &ScenarioConfig, label: &str) {
    let net = Arc::new(RoadNetwork::roundabout());
    let mut failures = Vec::new();
    for kind in ScriptedKind::ALL {
        let opts = EvalOptions {
            episodes: EPISODES,
            seed: 2024,
            density: None,
            scenario: scenario.clone(),
        };
        let records = evaluate(&opts, &net, &ScriptedPolicy::new(kind), &|_| {}).unwrap();
        let ours = EvalSummary::of(kind.name(), 2024, None, &records).overall;
        let r = &reference[kind.name()];
        let n2 = r["episodes"].as_f64().unwrap();
        let n1 = EPISODES as f64;
        let f = |k: &str| r[k].as_f64().unwrap();
        let checks = [
            (
                "collision rate",
                ours.collision_rate.unwrap().mean,
                f("collision_rate"),
                rate_z(
                    ours.collision_rate.unwrap().mean,
                    n1,
                    f("collision_rate"),
                    n2,
                ),
            ),
            (
                "exit rate",
                ours.exit_rate.unwrap().mean,
                f("exit_rate"),
                rate_z(ours.exit_rate.unwrap().mean, n1, f("exit_rate"), n2),
            ),
            (
                "success rate",
                ours.success_rate.unwrap().mean,
                f("success_rate"),
                rate_z(ours.success_rate.unwrap().mean, n1, f("success_rate"), n2),
            ),
            (
                "mean speed",
                ours.mean_speed.unwrap().mean,
                f("mean_speed"),
                {
                    let s = ours.mean_speed.unwrap();
                    mean_z(s.mean, s.std, n1, f("mean_speed"), f("mean_speed_std"), n2)
                },
            ),
            (
                "return",
                ours.episode_return.unwrap().mean,
                f("mean_return"),
                {
                    let s = ours.episode_return.unwrap();
                    mean_z(s.mean, s.std, n1, f("mean_return"), f("return_std"), n2)
                },
            ),
        ];
        for (what, a, b, z) in checks {
            eprintln!(
                "{label:<10} {:<7} {:<15} uwdt {:>8.4}  highway-env {:>8.4}  z {:>6.2}",
                kind.name(),
                what,
                a,
                b,
                z
            );
            if z.is_nan() || z.abs() >= Z_MAX {
                failures.push(format!(
                    "{label} {} {what}: uwdt {a:.4} vs highway-env {b:.4} (z = {z:.2})",
                    kind.name()
                ));
            }
        }
    }
    assert!(
        failures.is_empty(),
        "scenario distribution differs from highway-env:\n{}",
        failures.join("\n")
    );
}
