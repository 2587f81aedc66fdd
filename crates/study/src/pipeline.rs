//! The whole study, stage by stage: expert dataset → DT teacher → deployment entropy →
//! UWDT student → baselines (BC, CQL, SAC) → every method evaluated on the same seeds →
//! the report. Each stage's hash covers its settings and the hashes of the stages it
//! reads, so changing one setting redoes exactly the stages that depend on it.

use crate::config::StudyConfig;
use crate::entropy::{EntropyOptions, EntropyReport};
use crate::error::{read_json, Result, StudyError};
use crate::learners::{self, Learner};
use crate::methods::{
    cross_scenarios, method_policy, verify_run, EvalFile, GROUPS, METHODS, MIXED,
};
use crate::stages::{hash_of, Stages};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use uwdt_eval::{evaluate, EvalOptions};
use uwdt_sim::RoadNetwork;

/// Runs (or resumes) the study `cfg` in the folder `root`, in the current rayon thread
/// pool, and writes `root/report.md`; returns its path.
/// The files the pipeline writes at its folder's top, last: its description, report and
/// summary (beside `figures/`).
pub const OUTPUTS: [&str; 3] = ["study.toml", "report.md", "summary.json"];

pub fn run(cfg: &StudyConfig, root: &Path) -> Result<PathBuf> {
    let t_all = std::time::Instant::now();
    // before anything is made: another command's folder is refused as it is
    let mut st = Stages::open(root, &OUTPUTS, &["figures"])?;
    std::fs::create_dir_all(root).map_err(StudyError::io("cannot create", root))?;
    let threads = rayon::current_num_threads();
    let text = cfg.to_toml()?;
    eprintln!(
        "uwdt pipeline --preset {} into {} | {} threads",
        cfg.preset.name(),
        root.display(),
        threads
    );
    eprintln!("study configuration:\n{text}");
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
    )?;
    let h_entropy = entropy_stage(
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
    )?;
    // CQL learns from the main dataset's transitions (docs/method.md)
    let h_cql = hash_of(&("cql", &h_main, &cfg.baselines.net, &cfg.baselines.cql));
    st.run(
        "cql",
        &h_cql,
        true,
        |dir, resume| {
            learners::train_cql(&cfg.baselines, &data, dir, resume)?;
            Ok(())
        },
        verify_run,
    )?;
    let h_sac = hash_of(&("sac", &cfg.scenario, &cfg.baselines.net, &cfg.baselines.sac));
    st.run(
        "sac",
        &h_sac,
        true,
        |dir, resume| {
            learners::train_sac(&cfg.baselines, cfg.scenario.clone(), dir, resume)?;
            Ok(())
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
        let h_eval = hash_of(&(
            "eval",
            h,
            cfg.eval_episodes_per_density,
            cfg.eval_mixed_episodes,
            cfg.eval_seed,
            &cfg.scenario,
        ));
        let factory = || method_policy(root, src, &cfg.expert);
        eval_stage(
            &mut st,
            &format!("eval/{src}"),
            &h_eval,
            label,
            factory,
            &own,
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
                &mixed_group(cfg.eval_mixed_episodes),
                cfg.eval_seed,
                &scenario,
                &net,
            )?;
        }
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
    Ok(report)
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

/// `episodes` expert episodes from `seed`, in shards of 100, as the expert plays them.
pub(crate) fn expert_dataset(
    seed: u64,
    episodes: usize,
    scenario: &uwdt_sim::scenario::ScenarioConfig,
    expert: &uwdt_expert::MctsConfig,
) -> uwdt_dataset::DatasetSpec {
    uwdt_dataset::DatasetSpec {
        seed,
        episodes,
        shard_size: 100,
        scenario: scenario.clone(),
        expert: expert.clone(),
        dart_epsilon: 0.0,
        dart_noise: uwdt_dataset::DartNoise::Uniform,
        behaviour: None,
    }
}

/// The stage `name` (`data`, `recovery-i`): an expert dataset; returns its folder and hash.
fn dataset_stage(
    st: &mut Stages,
    name: &str,
    spec: &uwdt_dataset::DatasetSpec,
    net: &Arc<RoadNetwork>,
) -> Result<(PathBuf, String)> {
    spec.validate()?;
    let h_data = hash_of(spec);
    let data = st.run(
        name,
        &h_data,
        true,
        |dir, _| {
            let bar = crate::progress::bar(spec.n_shards() as u64, "shards");
            uwdt_dataset::generate(dir, spec, None, net, &|| bar.inc(1))?;
            bar.finish_and_clear();
            Ok(())
        },
        |dir| {
            uwdt_dataset::Dataset::open(dir)?;
            Ok(())
        },
    )?;
    Ok((data, h_data))
}

/// The study's data: the main dataset and the recovery sets' folders, with their hashes.
pub(crate) struct StudyData {
    pub main: PathBuf,
    pub also: Vec<PathBuf>,
    /// The main dataset's hash (what CQL depends on).
    pub h_main: String,
    /// What the sequence learners' stages depend on: the main dataset's hash alone when
    /// there are no recovery sets (so a study without them keeps its earlier hashes).
    pub h_data: String,
}

/// The stages `data` (`spec`) and `recovery-0`, `recovery-1`, … (`sets`, recorded by
/// `spec`'s expert on its scenario).
pub(crate) fn data_stages(
    st: &mut Stages,
    spec: &uwdt_dataset::DatasetSpec,
    sets: &[crate::config::RecoverySet],
    net: &Arc<RoadNetwork>,
) -> Result<StudyData> {
    let (main, h_main) = dataset_stage(st, "data", spec, net)?;
    let mut also = Vec::new();
    let mut hashes = Vec::new();
    for (i, set) in sets.iter().enumerate() {
        let scenario = set.scenario_of(&spec.scenario);
        let mut set_spec = expert_dataset(set.seed, set.episodes, &scenario, &spec.expert);
        set_spec.dart_epsilon = set.dart_epsilon;
        set_spec.dart_noise = set.dart_noise;
        let (dir, h) = dataset_stage(st, &format!("recovery-{i}"), &set_spec, net)?;
        also.push(dir);
        hashes.push(h);
    }
    let h_data = if hashes.is_empty() {
        h_main.clone()
    } else {
        hash_of(&(&h_main, &hashes))
    };
    Ok(StudyData {
        main,
        also,
        h_main,
        h_data,
    })
}

/// The stage `name`: one sequence learner (DT, UWDT, BC) trained on `data` and the
/// datasets `also`; returns its run folder.
pub(crate) fn sequence_stage(
    st: &mut Stages,
    name: &str,
    hash: &str,
    learner: &Learner,
    file: &uwdt_train::settings::TrainFile,
    data: &Path,
    also: &[PathBuf],
) -> Result<PathBuf> {
    st.run(
        name,
        hash,
        true,
        |dir, resume| {
            learners::train_sequence(learner, file.clone(), data, also, dir, resume)?;
            Ok(())
        },
        verify_run,
    )
}

/// The stage `name`: the teacher's deployment entropy, written to `teacher/entropy.json`;
/// returns the stage's hash.
pub(crate) fn entropy_stage(
    st: &mut Stages,
    name: &str,
    teacher: &Path,
    h_teacher: &str,
    episodes: usize,
    seed: u64,
    scenario: &uwdt_sim::scenario::ScenarioConfig,
) -> Result<String> {
    let h_entropy = hash_of(&("entropy", h_teacher, episodes, seed));
    let entropy_file = teacher.join("entropy.json");
    st.run(
        name,
        &h_entropy,
        false,
        |dir, _| {
            std::fs::create_dir_all(dir).map_err(StudyError::io("cannot create", dir))?;
            let (report, _) = crate::entropy::measure(
                teacher,
                &EntropyOptions {
                    episodes,
                    seed,
                    density: None,
                    scenario: scenario.clone(),
                },
            )?;
            eprintln!("{}", report.line());
            Ok(report.write(&entropy_file)?)
        },
        |_| {
            read_json::<EntropyReport>(&entropy_file, "an entropy report")?;
            Ok(())
        },
    )?;
    Ok(h_entropy)
}

/// One evaluation group of a stage: its name in [`GROUPS`] and how many episodes it plays.
#[derive(Clone, Copy, Debug)]
pub(crate) struct GroupPlan {
    pub name: &'static str,
    pub density: Option<uwdt_sim::scenario::Density>,
    pub episodes: usize,
}

/// The study's own evaluation: every group of [`GROUPS`], the densities with
/// `per_density` episodes each and the mixed group with `mixed`.
pub(crate) fn own_groups(per_density: usize, mixed: usize) -> Vec<GroupPlan> {
    GROUPS
        .iter()
        .enumerate()
        .map(|(i, (name, density))| GroupPlan {
            name,
            density: *density,
            episodes: if i == MIXED { mixed } else { per_density },
        })
        .collect()
}

/// The mixed group alone, with `episodes` episodes.
pub(crate) fn mixed_group(episodes: usize) -> Vec<GroupPlan> {
    vec![GroupPlan {
        name: GROUPS[MIXED].0,
        density: GROUPS[MIXED].1,
        episodes,
    }]
}

/// The stage `name`: the policy of `factory` played in each of `groups` (group i on seed
/// `seed + i`, i its index in [`GROUPS`]), one `<group>.json` each.
#[allow(clippy::too_many_arguments)]
pub(crate) fn eval_stage(
    st: &mut Stages,
    name: &str,
    hash: &str,
    label: &str,
    factory: impl FnOnce() -> Result<Box<dyn uwdt_policy::PolicyFactory>>,
    groups: &[GroupPlan],
    seed: u64,
    scenario: &uwdt_sim::scenario::ScenarioConfig,
    net: &Arc<RoadNetwork>,
) -> Result<()> {
    st.run(
        name,
        hash,
        false,
        |dir, _| {
            std::fs::create_dir_all(dir).map_err(StudyError::io("cannot create", dir))?;
            let factory = factory()?;
            for GroupPlan {
                name: group,
                density,
                episodes,
            } in groups
            {
                let gi = GROUPS
                    .iter()
                    .position(|(g, _)| g == group)
                    .expect("a group of GROUPS");
                let opts = EvalOptions {
                    episodes: *episodes,
                    seed: seed + gi as u64,
                    density: *density,
                    scenario: scenario.clone(),
                };
                let bar = crate::progress::bar(
                    opts.episodes as u64,
                    &format!("episodes {label} {group}"),
                );
                let eps = evaluate(&opts, net, factory.as_ref(), &|_| bar.inc(1))?;
                bar.finish_and_clear();
                let f = EvalFile {
                    method: label.to_string(),
                    group: group.to_string(),
                    seed: opts.seed,
                    episodes: eps,
                };
                let text = serde_json::to_string(&f).map_err(StudyError::json("an evaluation"))?;
                crate::error::write(&dir.join(format!("{group}.json")), text.as_bytes())?;
            }
            Ok(())
        },
        |dir| {
            for g in groups {
                let f = dir.join(format!("{}.json", g.name));
                read_json::<EvalFile>(&f, "an evaluation file")?;
            }
            Ok(())
        },
    )?;
    Ok(())
}
