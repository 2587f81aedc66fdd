//! The whole study, stage by stage: expert dataset → DT teacher → deployment entropy →
//! UWDT student → baselines (BC, CQL, SAC) → every method evaluated on the same seeds →
//! the report. Each stage's hash covers its settings and the hashes of the stages it
//! reads, so changing one setting redoes exactly the stages that depend on it.

use crate::config::StudyConfig;
use crate::error::{Result, StudyError};
use crate::learners::{self, Learner};
use crate::methods::{cross_scenarios, method_policy, verify_run, METHODS};
use crate::stages::{
    data_stages, entropy_stage, eval_stage, expert_dataset, hash_of, mixed_group, own_groups,
    sequence_stage, Outcome, Select, Stages, StudyData,
};
use std::path::Path;
use std::sync::Arc;
use uwdt_sim::RoadNetwork;

/// The files the pipeline writes at its folder's top, last: its description, report and
/// summary (beside `figures/`).
pub const OUTPUTS: [&str; 3] = ["study.toml", "report.md", "summary.json"];

/// Runs (or resumes) the study `cfg` in the folder `root`, in the current rayon thread
/// pool, and writes `root/report.md` (its path is the outcome); or the part of it `select`
/// asks for.
pub fn run(cfg: &StudyConfig, root: &Path, select: &Select) -> Result<Outcome> {
    let t_all = std::time::Instant::now();
    // before anything is made: another command's folder is refused as it is
    let mut st = Stages::open(root, &OUTPUTS, &["figures"])?.selecting(select.clone());
    if *select != Select::Plan {
        std::fs::create_dir_all(root).map_err(StudyError::io("cannot create", root))?;
    }
    let threads = rayon::current_num_threads();
    let text = cfg.to_toml()?;
    if *select == Select::All {
        eprintln!(
            "uwdt pipeline --preset {} into {} | {} threads",
            cfg.preset.name(),
            root.display(),
            threads
        );
        eprintln!("study configuration:\n{text}");
    }
    let net = Arc::new(RoadNetwork::roundabout());
    cfg.scenario.validate(&net)?;
    let spec = dataset_spec(cfg);
    let StudyData {
        main: data,
        also,
        h_main,
        h_data,
    } = data_stages(&mut st, &spec, &cfg.dataset_recovery, &net)?;
    // the teacher = the DT baseline
    let h_teacher = hash_of(&("dt", &h_data, &cfg.sequence));
    let teacher = sequence_stage(
        &mut st,
        "teacher",
        &h_teacher,
        &Learner::Dt,
        &cfg.sequence,
        &data,
        &also,
        &[],
    )?;
    let (entropy, h_entropy) = entropy_stage(
        &mut st,
        "entropy",
        &teacher,
        &h_teacher,
        cfg.entropy_episodes,
        cfg.entropy_seed,
        &cfg.scenario,
    )?;
    let h_uwdt = hash_of(&("uwdt", &h_entropy, &cfg.sequence));
    let student = Learner::Uwdt {
        teacher: teacher.clone(),
    };
    sequence_stage(
        &mut st,
        "uwdt",
        &h_uwdt,
        &student,
        &cfg.sequence,
        &data,
        &also,
        &[&teacher, &entropy],
    )?;
    let h_bc = hash_of(&("bc", &h_data, &cfg.sequence));
    sequence_stage(
        &mut st,
        "bc",
        &h_bc,
        &Learner::Bc,
        &cfg.sequence,
        &data,
        &also,
        &[],
    )?;
    // CQL learns from the main dataset's transitions (docs/method.md)
    let h_cql = hash_of(&("cql", &h_main, &cfg.baselines.net, &cfg.baselines.cql));
    st.run(
        "cql",
        &h_cql,
        true,
        &[&data],
        |dir, resume| {
            let summary = learners::train_cql(&cfg.baselines, &data, dir, resume)?;
            Ok(Some(summary.seconds))
        },
        verify_run,
    )?;
    let h_sac = hash_of(&("sac", &cfg.scenario, &cfg.baselines.net, &cfg.baselines.sac));
    st.run(
        "sac",
        &h_sac,
        true,
        &[],
        |dir, resume| {
            let summary = learners::train_sac(&cfg.baselines, cfg.scenario.clone(), dir, resume)?;
            Ok(Some(summary.seconds))
        },
        verify_run,
    )?;
    // evaluation: every method on the same seeds
    let upstream = [
        ("mcts", hash_of(&spec.expert)),
        ("faster", hash_of(&"scripted faster")),
        ("cql", h_cql),
        ("sac", h_sac),
        ("bc", h_bc),
        ("teacher", h_teacher),
        ("uwdt", h_uwdt),
    ];
    let own = own_groups(cfg.eval_episodes_per_density, cfg.eval_mixed_episodes);
    let cross = cross_scenarios(&cfg.scenario);
    for (label, src) in METHODS {
        let h = &upstream
            .iter()
            .find(|(s, _)| *s == src)
            .expect("every method has a training stage")
            .1;
        // the expert may play the first of the others' episodes only (its cost)
        let (per_density, mixed) = if src == "mcts" {
            cfg.expert_eval_episodes()
        } else {
            (cfg.eval_episodes_per_density, cfg.eval_mixed_episodes)
        };
        let h_eval = hash_of(&("eval", h, per_density, mixed, cfg.eval_seed, &cfg.scenario));
        let groups = if src == "mcts" {
            own_groups(per_density, mixed)
        } else {
            own.clone()
        };
        let factory = || method_policy(root, src, &cfg.expert);
        // a learned method's run folder (the expert and `faster` read none)
        let run = root.join(src);
        let needs: Vec<&Path> = if matches!(src, "mcts" | "faster") {
            vec![]
        } else {
            vec![&run]
        };
        eval_stage(
            &mut st,
            &format!("eval/{src}"),
            &h_eval,
            label,
            factory,
            &needs,
            &groups,
            cfg.eval_seed,
            &cfg.scenario,
            &net,
        )?;
        // the cross-evaluation: the same method, its mixed group in the other regimes (not
        // the expert: a planner of whatever world it is given, and the costliest to play)
        for other in cross.iter().filter(|_| src != "mcts") {
            let scenario = other.config();
            let h_cross = hash_of(&(
                "cross",
                h,
                cfg.eval_mixed_episodes,
                cfg.eval_seed,
                &scenario,
            ));
            let factory = || method_policy(root, src, &cfg.expert);
            eval_stage(
                &mut st,
                &format!("cross-{other}/{src}"),
                &h_cross,
                label,
                factory,
                &needs,
                &mixed_group(cfg.eval_mixed_episodes),
                cfg.eval_seed,
                &scenario,
                &net,
            )?;
        }
    }
    if *select != Select::All {
        return Ok(st
            .finish_selection()?
            .expect("a selection ends with its outcome"));
    }
    // written with the report, not before the stages: a run refused by a stage made from
    // other settings leaves the folder's description of its finished study as it was
    crate::error::write(&root.join("study.toml"), text.as_bytes())?;
    let report = crate::report::write(root, cfg, &st, &net, threads)?;
    eprintln!(
        "pipeline finished in {:.0} s: {}",
        t_all.elapsed().as_secs_f64(),
        report.display()
    );
    Ok(Outcome::Report(report))
}

/// The expert dataset `cfg` asks for.
fn dataset_spec(cfg: &StudyConfig) -> uwdt_dataset::DatasetSpec {
    let mut spec = expert_dataset(
        cfg.dataset_seed,
        cfg.dataset_episodes,
        &cfg.scenario,
        &cfg.expert,
    );
    spec.dart_epsilon = cfg.dataset_dart_epsilon;
    spec.dart_noise = cfg.dataset_dart_noise;
    spec
}
