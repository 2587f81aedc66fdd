//! Property tests of the geometry and collision primitives, and the state round trip.

use proptest::prelude::*;
use std::sync::Arc;
use uwdt_sim::collision::{polygon, polygons_intersecting};
use uwdt_sim::math::wrap_to_pi;
use uwdt_sim::road::LaneIndex;
use uwdt_sim::scenario::ScenarioConfig;
use uwdt_sim::state::StateJson;
use uwdt_sim::{MetaAction, RoadNetwork};

fn net() -> RoadNetwork {
    RoadNetwork::roundabout()
}

proptest! {
    /// position(s, r) then local_coordinates gives back (s, r) on every lane.
    #[test]
    fn local_coordinates_invert_position(k in 0usize..32, fs in 0.0f64..1.0, r in -3.0f64..3.0) {
        let net = net();
        let li = net.index_of_flat(k);
        let lane = net.lane(li);
        let s = fs * lane.length;
        let p = lane.position(s, r);
        let (s2, r2) = lane.local_coordinates(p);
        prop_assert!((s - s2).abs() < 1e-9, "lane {k}: s {s} -> {s2}");
        prop_assert!((r - r2).abs() < 1e-9, "lane {k}: r {r} -> {r2}");
        // and the lane nearest to a centre-line point with the lane's heading is that lane
        // or one touching it at that point (distance 0)
        if r == 0.0 {
            let h = lane.heading_at(s);
            let c = net.closest_lane_index(p, h);
            prop_assert!(net.lane(c).distance_with_heading(p, h) <= 1e-9);
        }
    }

    /// The heading varies continuously along every lane (bounded curvature).
    #[test]
    fn heading_is_continuous_along_lanes(k in 0usize..32, fs in 0.0f64..0.999) {
        let net = net();
        let lane = net.lane(net.index_of_flat(k));
        let s = fs * lane.length;
        let ds = 1e-3;
        let dh = wrap_to_pi(lane.heading_at(s + ds) - lane.heading_at(s)).abs();
        prop_assert!(dh <= 0.1 * ds + 1e-12, "lane {k}: heading jumps by {dh} over {ds} m");
    }

    /// The separating-axis test is symmetric: swapping the vehicles swaps nothing but the
    /// sign of the translation.
    #[test]
    fn collision_test_is_symmetric(
        x in -6.0f64..6.0, y in -4.0f64..4.0,
        ha in -3.2f64..3.2, hb in -3.2f64..3.2,
        va in 0.0f64..16.0, vb in 0.0f64..16.0,
    ) {
        let dt = 1.0 / 15.0;
        let (pa, pb) = ([0.0, 0.0], [x, y]);
        let (da, db) = ([va * ha.cos() * dt, va * ha.sin() * dt], [vb * hb.cos() * dt, vb * hb.sin() * dt]);
        let ab = polygons_intersecting(&polygon(pa, ha), &polygon(pb, hb), da, db);
        let ba = polygons_intersecting(&polygon(pb, hb), &polygon(pa, ha), db, da);
        prop_assert_eq!(ab.intersecting, ba.intersecting);
        prop_assert_eq!(ab.will_intersect, ba.will_intersect);
        if let (Some(t1), Some(t2)) = (ab.translation, ba.translation) {
            prop_assert!((t1[0] + t2[0]).abs() < 1e-9 && (t1[1] + t2[1]).abs() < 1e-9, "{t1:?} vs {t2:?}");
        }
    }
}

/// Consecutive ring segments join without a gap or a kink (same lane id).
#[test]
fn ring_segments_join_smoothly() {
    let net = net();
    let ring = ["se", "ex", "ee", "nx", "ne", "wx", "we", "sx"];
    for id in 0..2 {
        for k in 0..8 {
            let a = net.lane_index(ring[k], ring[(k + 1) % 8], id).unwrap();
            let b = net
                .lane_index(ring[(k + 1) % 8], ring[(k + 2) % 8], id)
                .unwrap();
            let (la, lb) = (net.lane(a), net.lane(b));
            let (pa, pb) = (la.position(la.length, 0.0), lb.position(0.0, 0.0));
            assert!(
                (pa[0] - pb[0]).abs() < 1e-9 && (pa[1] - pb[1]).abs() < 1e-9,
                "{a:?} -> {b:?}"
            );
            assert!(wrap_to_pi(la.heading_at(la.length) - lb.heading_at(0.0)).abs() < 1e-9);
        }
    }
}

/// A sampled world written as JSON and read back steps bit for bit like the original.
#[test]
fn state_json_round_trip_is_exact() {
    let net = Arc::new(net());
    let cfg = ScenarioConfig::tight();
    for seed in 0..20 {
        let s = cfg.sample(&net, seed, None).unwrap();
        let json = StateJson::from_world(&s.world, Some(seed), s.info.clone(), Default::default());
        let text = serde_json::to_string(&json).unwrap();
        let back: StateJson = serde_json::from_str(&text).unwrap();
        let mut w2 = back.to_world(Arc::clone(&net)).unwrap();
        let mut w1 = s.world;
        for t in 0..22 {
            let a = MetaAction::from_id((seed as usize + t) % 5).unwrap();
            let (r1, r2) = (w1.step(a), w2.step(a));
            assert_eq!(r1, r2, "seed {seed} step {t}");
            for (v1, v2) in w1.vehicles.iter().zip(&w2.vehicles) {
                assert_eq!(v1.position, v2.position);
                assert_eq!(v1.heading, v2.heading);
            }
            if r1.done() {
                break;
            }
        }
    }
}

/// The sampler follows its config: counts forced, densities respected, spacing kept.
#[test]
fn sampler_respects_counts_and_spacing() {
    let net = Arc::new(net());
    let mut cfg = ScenarioConfig::tight();
    for seed in 0..200 {
        let s = cfg
            .sample(&net, seed, Some(uwdt_sim::Density::High))
            .unwrap();
        assert_eq!(s.info.n_interact, 4);
        assert_eq!(
            s.world.vehicles.len(),
            1 + s.info.n_circ + s.info.n_interact_spawned + 2
        );
        assert!(s.info.n_circ <= 2);
        let inter: Vec<_> = s
            .world
            .vehicles
            .iter()
            .filter(|v| v.role == uwdt_sim::Role::Interacting)
            .collect();
        for (i, a) in inter.iter().enumerate() {
            for b in s
                .world
                .vehicles
                .iter()
                .filter(|b| !std::ptr::eq(*b, *a))
                .take(1 + s.info.n_circ + i)
            {
                let d = ((a.position[0] - b.position[0]).powi(2)
                    + (a.position[1] - b.position[1]).powi(2))
                .sqrt();
                assert!(
                    d >= 8.0 - 1e-9,
                    "seed {seed}: interacting vehicle {d} m from an earlier one"
                );
            }
        }
    }
    cfg.force_n_circ = Some(0);
    cfg.force_n_interact = Some(0);
    cfg.exit_longitudinals.clear();
    let s = cfg.sample(&net, 1, None).unwrap();
    assert_eq!(s.world.vehicles.len(), 1);
    let ego = s.world.ego();
    assert_eq!(ego.position, [2.0, 45.0]);
    assert_eq!(
        ego.lane_index,
        LaneIndex {
            road: net.road_by_names("ser", "ses").unwrap(),
            id: 0
        }
    );
    // same seed, same world
    let a = ScenarioConfig::tight().sample(&net, 77, None).unwrap();
    let b = ScenarioConfig::tight().sample(&net, 77, None).unwrap();
    assert_eq!(a.world.vehicles, b.world.vehicles);
}
