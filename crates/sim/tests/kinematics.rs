//! highway-env's stock `Kinematics` observation (roundabout-v0's default), compared with what
//! highway-env returned along the 80 fixture traces (`tests/fixtures/kinematics`, made by
//! `tools/reference/kinematics_obs.py`).

use std::path::Path;
use std::sync::Arc;
use uwdt_sim::observation::KinematicsConfig;
use uwdt_sim::trace::{initial_world, load_trace};
use uwdt_sim::{npy, MetaAction, RoadNetwork};

#[test]
fn kinematics_observation_matches_highway_env() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures");
    let net = Arc::new(RoadNetwork::roundabout());
    let kin = KinematicsConfig::default();
    let mut n_obs = 0;
    let mut worst = 0.0f32;
    for entry in std::fs::read_dir(root.join("kinematics")).unwrap() {
        let path = entry.unwrap().path();
        let file = path.file_name().unwrap().to_string_lossy().to_string();
        let Some(name) = file.strip_suffix("_kin.npy") else {
            continue;
        };
        let expected = npy::read(&path).unwrap();
        let tpath = root.join("traces").join(format!("{name}.json"));
        let trace = load_trace(&tpath).unwrap();
        let mut world = initial_world(&trace, &tpath, &net).unwrap();
        assert_eq!(
            expected.shape,
            vec![trace.applied_actions.len() + 1, 5, 5],
            "{name}"
        );
        for k in 0..expected.shape[0] {
            if k > 0 {
                world.step(MetaAction::from_id(trace.applied_actions[k - 1]).unwrap());
            }
            let ours = kin.observe(&world);
            let theirs = &expected.data[k * 25..(k + 1) * 25];
            for (i, (o, e)) in ours.iter().zip(theirs).enumerate() {
                let d = (o - e).abs();
                worst = worst.max(d);
                assert!(
                    d <= 1e-6,
                    "{name} after step {k}: row {} feature {} is {o} in uwdt, {e} in highway-env",
                    i / 5,
                    i % 5
                );
            }
            n_obs += 1;
        }
    }
    assert_eq!(n_obs, 1259, "all recorded observations compared");
    eprintln!("{n_obs} Kinematics observations, max deviation {worst:e}");
}
