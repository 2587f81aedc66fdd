//! The scenario's documented variants: highway-env's own speed term and its connected-lane
//! neighbour search (roundabout-v1).

use std::sync::Arc;
use uwdt_sim::road::LaneIndex;
use uwdt_sim::scenario::ScenarioConfig;
use uwdt_sim::{MetaAction, RoadNetwork, SpeedReward, World};

fn world(cfg: &ScenarioConfig, seed: u64) -> World {
    let net = Arc::new(RoadNetwork::roundabout());
    cfg.sample(&net, seed, None).unwrap().world
}

#[test]
fn speed_index_reward_pays_half_for_the_middle_target_speed() {
    let mut cfg = ScenarioConfig {
        force_n_interact: Some(0),
        force_n_circ: Some(0),
        ..ScenarioConfig::tight()
    };
    cfg.env.speed_reward = SpeedReward::SpeedIndex;
    let norm = |v: f64| (0.2 * v + 1.05) / 1.25;
    for (action, term) in [
        (MetaAction::Idle, 0.5),
        (MetaAction::Faster, 1.0),
        (MetaAction::Slower, 0.0),
    ] {
        let mut w = world(&cfg, 1);
        let r = w.step(action);
        assert_eq!(r.info.rewards.high_speed_reward, term, "{action:?}");
        assert!(
            (r.reward - norm(term)).abs() < 1e-12,
            "{action:?}: {}",
            r.reward
        );
    }
    // the paper's indicator pays the same for 8 and 16 m/s
    cfg.env.speed_reward = SpeedReward::Indicator;
    let mut w = world(&cfg, 1);
    assert_eq!(w.step(MetaAction::Idle).reward, 1.0);
}

/// A ring vehicle 3 m before the end of its segment (not yet turning to the next one), a
/// stopped one 8 m into the next (beyond the 5 m past a segment's end that still count as on
/// it): roundabout-v0's search does not see it, roundabout-v1's does and brakes.
#[test]
fn connected_lanes_let_a_follower_see_across_a_segment_boundary() {
    let net = RoadNetwork::roundabout();
    let a = net.lane_index("ex", "ee", 0).unwrap();
    let b = net.lane_index("ee", "nx", 0).unwrap();
    let follower_speed = |connected: bool| {
        let mut cfg = ScenarioConfig {
            force_n_interact: Some(1),
            force_n_circ: Some(0),
            ..ScenarioConfig::tight()
        };
        cfg.env.neighbour_vehicles_connected_lanes = connected;
        let mut w = world(&cfg, 3);
        let place = |w: &mut World, i: usize, li: LaneIndex, s: f64, speed: f64| {
            let lane = w.net.lane(li);
            let (p, h) = (lane.position(s, 0.0), lane.heading_at(s));
            let v = &mut w.vehicles[i];
            v.position = p;
            v.heading = h;
            v.speed = speed;
            v.target_speed = speed.max(16.0);
            v.lane_index = li;
            v.target_lane_index = li;
            v.route = vec![uwdt_sim::road::RouteLane {
                road: li.road,
                id: None,
            }];
        };
        let len = w.net.lane(a).length;
        place(&mut w, 1, a, len - 3.0, 16.0);
        place(&mut w, 2, b, 8.0, 0.0);
        w.vehicles.truncate(3);
        // one frame's decisions: compare the follower's commanded acceleration
        let mut first = None;
        w.step_observed(MetaAction::Idle, |w| {
            first.get_or_insert(w.vehicles[1].control.acceleration);
        });
        first.unwrap()
    };
    let (v0, v1) = (follower_speed(false), follower_speed(true));
    assert!(
        v0 > -1.0,
        "roundabout-v0 follower should not see the stopped vehicle: {v0}"
    );
    assert!(v1 < -5.0, "roundabout-v1 follower should brake hard: {v1}");
}
