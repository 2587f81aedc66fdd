//! The multi-seed study (`uwdt seeds`): is UWDT better than DT, over training seeds, and
//! when do the entropy weights matter? One expert dataset; for every training seed a DT
//! (the teacher), its deployment entropy, and a UWDT student for every cell of the
//! weighting's ablation grid (r × w_max); every network played on the same mixed-group
//! episodes. The report gives per-seed rows, the mean over seeds with a confidence
//! interval across seeds, and the paired UWDT − DT difference, seed by seed.
//!
//! Folder layout (stage folders as in the pipeline, so a run resumes and never
//! overwrites): `data/`, `seed-S/teacher/` (+ `entropy.json`), `seed-S/uwdt-rR-wW/`,
//! `eval/seed-S/<network>/mixed.json`, `report.md`, `summary.json`, `seeds.toml`.

use crate::config::{cell_name, number, SeedsConfig};
use crate::error::{Result, StudyError};
use crate::learners::Learner;
use crate::stages::{
    data_stages, entropy_stage, eval_stage, expert_dataset, hash_of, mixed_group, sequence_stage,
    Outcome, Select, Stages, StudyData,
};
use std::path::Path;
use std::sync::Arc;
use uwdt_sim::RoadNetwork;

/// The files the multi-seed study writes at its folder's top, last: its description,
/// report and summary.
pub const OUTPUTS: [&str; 3] = ["seeds.toml", "report.md", "summary.json"];

/// Runs (or resumes) the multi-seed study in `root`, or the part of it `select` asks for;
/// a whole study ends with its report's path.
pub fn run(cfg: &SeedsConfig, root: &Path, select: &Select) -> Result<Outcome> {
    let t_all = std::time::Instant::now();
    cfg.validate()?;
    // before anything is made: another command's folder is refused as it is
    let mut st = Stages::open(root, &OUTPUTS, &[])?.selecting(select.clone());
    if *select != Select::Plan {
        std::fs::create_dir_all(root).map_err(StudyError::io("cannot create", root))?;
    }
    let threads = rayon::current_num_threads();
    let text = cfg.to_toml()?;
    if *select == Select::All {
        eprintln!(
        "uwdt seeds: {} training seeds, {} trainings (DT + UWDT cells; {} cells on seeds {:?}) into {} | {} threads",
        cfg.train_seeds.len(),
        cfg.trainings(),
        cfg.cells().len(),
        cfg.ablation_seeds.as_ref().unwrap_or(&cfg.train_seeds),
        root.display(),
        threads
    );
    }
    let net = Arc::new(RoadNetwork::roundabout());
    cfg.scenario.validate(&net)?;
    let spec = expert_dataset(
        cfg.dataset_seed,
        cfg.dataset_episodes,
        &cfg.scenario,
        &cfg.expert,
    );
    let StudyData {
        main: data,
        also,
        h_data,
        ..
    } = data_stages(&mut st, &spec, &cfg.dataset_recovery, &net)?;
    let eval = |st: &mut Stages, seed: u64, name: &str, label: &str, run: &Path, h: &str| {
        let h_eval = hash_of(&(
            "eval-mixed",
            h,
            cfg.eval_episodes,
            cfg.eval_seed,
            &cfg.scenario,
        ));
        let factory = || -> Result<Box<dyn uwdt_policy::PolicyFactory>> {
            Ok(uwdt_train::open_run(run)?.policy(&uwdt_train::PlayOptions::default())?)
        };
        eval_stage(
            st,
            &format!("eval/seed-{seed}/{name}"),
            &h_eval,
            label,
            factory,
            &[run],
            &mixed_group(cfg.eval_episodes),
            cfg.eval_seed,
            &cfg.scenario,
            &net,
        )
    };
    for &seed in &cfg.train_seeds {
        let mut file = cfg.sequence.clone();
        file.train.seed = seed;
        // the pipeline's teacher hash: seed 0 with the pipeline's settings is its DT
        let h_teacher = hash_of(&("dt", &h_data, &file));
        let teacher = sequence_stage(
            &mut st,
            &format!("seed-{seed}/teacher"),
            &h_teacher,
            &Learner::Dt,
            &file,
            &data,
            &also,
            &[],
        )?;
        eval(&mut st, seed, "dt", "DT", &teacher, &h_teacher)?;
        let (entropy, h_entropy) = entropy_stage(
            &mut st,
            &format!("seed-{seed}/entropy"),
            &teacher,
            &h_teacher,
            cfg.entropy_episodes,
            cfg.entropy_seed,
            &cfg.scenario,
        )?;
        for (r, w) in cfg.cells_of(seed) {
            let mut f = file.clone();
            f.student.r = r;
            f.student.w_max = w;
            let name = cell_name(r, w);
            let h = hash_of(&("uwdt", &h_entropy, &f));
            let student = Learner::Uwdt {
                teacher: teacher.clone(),
            };
            let dir = sequence_stage(
                &mut st,
                &format!("seed-{seed}/{name}"),
                &h,
                &student,
                &f,
                &data,
                &also,
                &[&teacher, &entropy],
            )?;
            eval(
                &mut st,
                seed,
                &name,
                &format!("UWDT r = {}, w_max = {}", number(r), number(w)),
                &dir,
                &h,
            )?;
        }
    }
    if *select != Select::All {
        return Ok(st
            .finish_selection()?
            .expect("a selection ends with its outcome"));
    }
    // with the report (as the pipeline's study.toml): a refused run replaces nothing
    crate::error::write(&root.join("seeds.toml"), text.as_bytes())?;
    let report = crate::report::seeds::write(root, cfg, &st, threads)?;
    eprintln!(
        "uwdt seeds finished in {:.0} s: {}",
        t_all.elapsed().as_secs_f64(),
        report.display()
    );
    Ok(Outcome::Report(report))
}
