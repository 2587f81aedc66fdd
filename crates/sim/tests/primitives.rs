//! Point checks of the low-level functions against highway-env 1.12.1
//! (`tests/fixtures/golden/primitives.json` and `network.json`, copied from the reference).

use serde_json::Value;
use std::path::Path;
use std::sync::Arc;
use uwdt_sim::collision::{polygon, polygons_intersecting};
use uwdt_sim::math::{not_zero, wrap_to_pi};
use uwdt_sim::road::{Geometry, LaneIndex};
use uwdt_sim::vehicle::{idm_point, speed_to_index, Control, Driver, IdmParams, Role, Vehicle};
use uwdt_sim::RoadNetwork;

fn golden(name: &str) -> Value {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures/golden")
        .join(name);
    serde_json::from_str(
        &std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display())),
    )
    .unwrap()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

fn pair(v: &Value) -> [f64; 2] {
    [f(&v[0]), f(&v[1])]
}

fn lane_of(net: &RoadNetwork, v: &Value) -> LaneIndex {
    net.lane_index(
        v[0].as_str().unwrap(),
        v[1].as_str().unwrap(),
        v[2].as_u64().unwrap() as usize,
    )
    .unwrap()
}

fn close(a: f64, b: f64, what: &str) {
    assert!(
        (a - b).abs() <= 1e-9 * b.abs().max(1.0),
        "{what}: {a} vs {b}"
    );
}

#[test]
fn network_matches_graph_order_and_geometry() {
    let net = RoadNetwork::roundabout();
    let g = golden("network.json");
    let lanes = g["lanes"].as_array().unwrap();
    assert_eq!(lanes.len(), 32);
    assert_eq!(net.lanes.len(), 32);
    for (k, (li, l)) in net.lane_indices().zip(lanes).enumerate() {
        let (from, to, id) = net.lane_names(li);
        assert_eq!(
            (from, to, id as u64),
            (
                l["index"][0].as_str().unwrap(),
                l["index"][1].as_str().unwrap(),
                l["index"][2].as_u64().unwrap()
            ),
            "lane {k}"
        );
        let lane = net.lane(li);
        assert_eq!(lane.length, f(&l["length"]), "lane {k} length");
        assert_eq!(lane.width, f(&l["width"]));
        assert_eq!(lane.speed_limit, f(&l["speed_limit"]));
        let lt: Vec<i64> = l["line_types"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_i64().unwrap())
            .collect();
        assert_eq!(
            lane.line_types.map(|t| t as i64).to_vec(),
            lt,
            "lane {k} line types"
        );
        match (&lane.geometry, l["type"].as_str().unwrap()) {
            (
                Geometry::Circular {
                    center,
                    radius,
                    start_phase,
                    end_phase,
                    direction,
                },
                "CircularLane",
            ) => {
                assert_eq!(*center, pair(&l["center"]));
                assert_eq!(*radius, f(&l["radius"]));
                assert_eq!(*start_phase, f(&l["start_phase"]), "lane {k} start phase");
                assert_eq!(*end_phase, f(&l["end_phase"]));
                assert_eq!(*direction, f(&l["direction"]));
            }
            (
                Geometry::Sine {
                    line,
                    amplitude,
                    pulsation,
                    phase,
                },
                "SineLane",
            ) => {
                assert_eq!(line.start, pair(&l["start"]));
                assert_eq!(line.end, pair(&l["end"]));
                assert_eq!(line.heading, f(&l["heading"]));
                assert_eq!(*amplitude, f(&l["amplitude"]));
                assert_eq!(*pulsation, f(&l["pulsation"]));
                assert_eq!(*phase, f(&l["phase"]), "lane {k} phase");
            }
            (Geometry::Straight(line), "StraightLane") => {
                assert_eq!(line.start, pair(&l["start"]));
                assert_eq!(line.end, pair(&l["end"]));
                assert_eq!(line.heading, f(&l["heading"]));
            }
            (g, t) => panic!("lane {k}: {g:?} is not a {t}"),
        }
    }
}

#[test]
fn lane_geometry_point_checks() {
    let net = RoadNetwork::roundabout();
    let g = golden("primitives.json");
    let mut n = 0;
    for rec in g["lanes"].as_array().unwrap() {
        let lane = net.lane(lane_of(&net, &rec["index"]));
        for s in rec["samples"].as_array().unwrap() {
            let p = lane.position(f(&s["s"]), f(&s["r"]));
            let e = pair(&s["position"]);
            close(p[0], e[0], "position x");
            close(p[1], e[1], "position y");
            close(
                lane.heading_at(f(&s["s"])),
                f(&s["heading_at"]),
                "heading_at",
            );
            let q = pair(&s["query"]);
            let h = f(&s["query_heading"]);
            let (ls, lr) = lane.local_coordinates(q);
            close(ls, f(&s["local_coordinates"][0]), "local s");
            close(lr, f(&s["local_coordinates"][1]), "local r");
            close(lane.distance(q), f(&s["distance"]), "distance");
            close(
                lane.distance_with_heading(q, h),
                f(&s["distance_with_heading"]),
                "distance_with_heading",
            );
            assert_eq!(lane.on_lane(q, 0.0), s["on_lane"].as_bool().unwrap());
            assert_eq!(
                lane.on_lane(q, 1.0),
                s["on_lane_margin1"].as_bool().unwrap()
            );
            assert_eq!(
                lane.is_reachable_from(q),
                s["is_reachable_from"].as_bool().unwrap()
            );
            assert_eq!(lane.after_end(q), s["after_end"].as_bool().unwrap());
            n += 1;
        }
    }
    assert_eq!(n, 32 * 7);
}

#[test]
fn closest_lane_matches() {
    let net = RoadNetwork::roundabout();
    let g = golden("primitives.json");
    for (k, c) in g["closest_lane"].as_array().unwrap().iter().enumerate() {
        let got = net.closest_lane_index(pair(&c["position"]), f(&c["heading"]));
        assert_eq!(
            got,
            lane_of(&net, &c["lane_index"]),
            "closest lane case {k}"
        );
    }
}

#[test]
fn speed_index_rounds_half_to_even() {
    let g = golden("primitives.json");
    for c in g["speed_to_index"].as_array().unwrap() {
        assert_eq!(
            speed_to_index(&[0.0, 8.0, 16.0], f(&c["speed"])) as u64,
            c["index"].as_u64().unwrap(),
            "speed {}",
            c["speed"]
        );
    }
}

#[test]
fn polygon_collisions_match() {
    let g = golden("primitives.json");
    for (k, c) in g["polygons"].as_array().unwrap().iter().enumerate() {
        let dt = f(&c["dt"]);
        let (pa, ha, sa) = (
            pair(&c["a"]["position"]),
            f(&c["a"]["heading"]),
            f(&c["a"]["speed"]),
        );
        let (pb, hb, sb) = (
            pair(&c["b"]["position"]),
            f(&c["b"]["heading"]),
            f(&c["b"]["speed"]),
        );
        let r = polygons_intersecting(
            &polygon(pa, ha),
            &polygon(pb, hb),
            [sa * ha.cos() * dt, sa * ha.sin() * dt],
            [sb * hb.cos() * dt, sb * hb.sin() * dt],
        );
        assert_eq!(
            r.intersecting,
            c["intersecting"].as_bool().unwrap(),
            "case {k}"
        );
        assert_eq!(
            r.will_intersect,
            c["will_intersect"].as_bool().unwrap(),
            "case {k}"
        );
        match (r.translation, c["translation"].as_array()) {
            (None, None) => {}
            (Some(t), Some(e)) => {
                close(t[0], f(&e[0]), "translation x");
                close(t[1], f(&e[1]), "translation y");
            }
            (a, b) => panic!("case {k}: translation {a:?} vs {b:?}"),
        }
    }
}

#[test]
fn idm_accelerations_match() {
    let net = Arc::new(RoadNetwork::roundabout());
    let li = net.lane_index("ser", "ses", 0).unwrap();
    let lane = net.lane(li).clone();
    let make = |s: f64, speed: f64, target: f64| Vehicle {
        role: Role::Interacting,
        position: lane.position(s, 0.0),
        heading: lane.heading_at(s),
        speed,
        control: Control::default(),
        crashed: false,
        impact: None,
        lane_index: net.closest_lane_index(lane.position(s, 0.0), lane.heading_at(s)),
        target_lane_index: li,
        target_speed: target,
        route: vec![],
        driver: Driver::Idm {
            params: IdmParams::default(),
            timer: 0.0,
            enable_lane_change: true,
        },
        point: net.point(lane.position(s, 0.0)),
    };
    let g = golden("primitives.json");
    for (k, c) in g["idm"].as_array().unwrap().iter().enumerate() {
        let params = IdmParams {
            delta: f(&c["delta"]),
            ..IdmParams::default()
        };
        let follower = make(10.0, f(&c["speed"]), f(&c["target_speed"]));
        let leader = make(
            10.0 + f(&c["gap_centre_to_centre"]),
            f(&c["front_speed"]),
            0.0,
        );
        let (free, _) = idm_point(&net, &params, &follower, None);
        let (acc, gap) = idm_point(&net, &params, &follower, Some(&leader));
        close(free, f(&c["acc_free"]), &format!("case {k} acc_free"));
        close(acc, f(&c["acc"]), &format!("case {k} acc"));
        close(
            gap.unwrap(),
            f(&c["desired_gap"]),
            &format!("case {k} desired gap"),
        );
    }
}

#[test]
fn scalar_helpers_match() {
    let g = golden("primitives.json");
    for c in g["not_zero"].as_array().unwrap() {
        assert_eq!(not_zero(f(&c[0])), f(&c[1]));
    }
    for c in g["wrap_to_pi"].as_array().unwrap() {
        assert_eq!(wrap_to_pi(f(&c[0])), f(&c[1]), "wrap_to_pi({})", c[0]);
    }
}
