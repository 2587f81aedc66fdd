//! Training one method into its run folder: the sequence learners (DT, UWDT, BC), CQL and
//! SAC — the entries that `uwdt train` and the study's stages share. Each assembles the run
//! configuration from its settings and its data, shows progress, and calls `uwdt-train`.

use crate::error::{Result, StudyError};
use crate::progress::TrainBar;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use uwdt_dataset::Dataset;
use uwdt_train::settings::{check_plays_simulator, BaselineFile, TrainFile};
use uwdt_train::trainer::{DataInfo, TeacherInfo};
use uwdt_train::{Objective, RunConfig, Sequences, StudentConfig, Teacher};

/// Which sequence learner to train.
pub enum Learner {
    Dt,
    Bc,
    /// The student of the teacher in `teacher` (a DT run with its `entropy.json`).
    Uwdt {
        teacher: PathBuf,
    },
}

impl Learner {
    pub fn name(&self) -> &'static str {
        match self {
            Learner::Dt => "dt",
            Learner::Bc => "bc",
            Learner::Uwdt { .. } => "uwdt",
        }
    }
}

fn open_dataset(dir: &Path) -> Result<Dataset> {
    Dataset::open(dir).map_err(|source| StudyError::OpenDataset {
        dir: dir.to_path_buf(),
        source,
    })
}

fn toml_text(v: &impl serde::Serialize) -> Result<String> {
    toml::to_string(v).map_err(StudyError::toml("the configuration"))
}

/// Trains one sequence learner on `data`'s episodes followed by those of every folder in
/// `also` (DAgger-style aggregation) into the run folder `out`.
pub fn train_sequence(
    learner: &Learner,
    mut file: TrainFile,
    data: &Path,
    also: &[PathBuf],
    out: &Path,
    resume: bool,
) -> Result<uwdt_train::Summary> {
    if matches!(learner, Learner::Bc) {
        file.model.return_token = false;
    }
    file.model
        .validate()
        .map_err(uwdt_train::TrainError::from)?;
    file.train.validate()?;
    check_plays_simulator(file.model.grid, file.model.actions)?;
    let mut dataset = open_dataset(data)?;
    let mut extra = Vec::new();
    for d in also {
        let more = open_dataset(d)?;
        extra.push(uwdt_train::trainer::ExtraData {
            dir: d.clone(),
            checksum: more.meta.checksum.clone(),
            episodes: more.episodes.len(),
        });
        dataset.episodes.extend(more.episodes);
    }
    let dataset = Arc::new(dataset);
    let seqs = Sequences::new(
        dataset.clone(),
        file.train.gamma,
        file.train.validation_fraction,
        file.train.seed,
        &file.model,
    )?;
    let (objective, teacher) = match learner {
        Learner::Dt => (Objective::Dt, None),
        Learner::Bc => (Objective::Bc, None),
        Learner::Uwdt { teacher } => {
            let (t, info) = load_teacher(teacher, &file.student)?;
            if t.model.config.grid != file.model.grid
                || t.model.config.context != file.model.context
            {
                return Err(StudyError::Config(format!(
                    "the teacher in {} has grid {:?} and context {}, the student {:?} and {}",
                    teacher.display(),
                    t.model.config.grid,
                    t.model.config.context,
                    file.model.grid,
                    file.model.context
                )));
            }
            (
                Objective::Uwdt {
                    student: file.student.clone(),
                    teacher: info,
                },
                Some(t),
            )
        }
    };
    let config = RunConfig {
        uwdt_version: env!("CARGO_PKG_VERSION").into(),
        objective,
        model: file.model.clone(),
        train: file.train.clone(),
        data: DataInfo {
            dir: data.to_path_buf(),
            checksum: dataset.meta.checksum.clone(),
            episodes: dataset.episodes.len(),
            train_episodes: seqs.train.len(),
            validation_episodes: seqs.validation.len(),
            also: extra,
        },
        target_return: seqs.max_initial_rtg(),
    };
    eprintln!(
        "uwdt train {}: {} training / {} validation episodes from {} | {} updates per epoch | {} threads",
        learner.name(),
        seqs.train.len(),
        seqs.validation.len(),
        data.display(),
        seqs.train.len().div_ceil(file.train.batch_size),
        rayon::current_num_threads()
    );
    eprintln!("configuration:\n{}", toml_text(&file)?);
    let mut obs = TrainBar::new("updates");
    let summary = uwdt_train::train(&seqs, config, teacher.as_ref(), out, resume, &mut obs)?;
    obs.bar.finish_and_clear();
    eprintln!(
        "done: {} epochs, {} updates in {:.0} s; final validation loss {}; wrote {}",
        summary.epochs,
        summary.steps,
        summary.seconds,
        summary
            .final_validation_loss
            .map_or("-".into(), |v| format!("{v:.4}")),
        out.join("model.safetensors").display()
    );
    Ok(summary)
}

/// The frozen teacher of a UWDT student (`uwdt_train::teacher::load_teacher`), announced.
pub fn load_teacher(run: &Path, student: &StudentConfig) -> Result<(Teacher, TeacherInfo)> {
    let (t, info) = uwdt_train::teacher::load_teacher(run, student)?;
    eprintln!(
        "teacher {}: H_min {:.4}, H_max {:.4} → β = {:.4}",
        run.display(),
        info.range.h_min,
        info.range.h_max,
        info.weights.beta
    );
    Ok((t, info))
}

/// Trains CQL from a dataset into `out`.
pub fn train_cql(
    file: &BaselineFile,
    data: &Path,
    out: &Path,
    resume: bool,
) -> Result<uwdt_train::cql::CqlSummary> {
    // every setting checked before the dataset is read or the run folder made
    file.net.validate().map_err(uwdt_train::TrainError::from)?;
    file.cql.validate()?;
    let dataset = Arc::new(open_dataset(data)?);
    let transitions = uwdt_train::transitions::DatasetTransitions::new(dataset.clone());
    let config = uwdt_train::cql::CqlRunConfig {
        uwdt_version: env!("CARGO_PKG_VERSION").into(),
        algorithm: "cql".into(),
        net: file.net.clone(),
        cql: file.cql.clone(),
        data: data.to_path_buf(),
        data_checksum: dataset.meta.checksum.clone(),
        transitions: transitions.len(),
    };
    eprintln!(
        "uwdt train cql: {} transitions from {} | {} updates of {} | {} threads",
        transitions.len(),
        data.display(),
        file.cql.updates,
        file.cql.batch_size,
        rayon::current_num_threads()
    );
    eprintln!("configuration:\n{}", toml_text(&config)?);
    let mut obs = TrainBar::new("updates");
    let s = uwdt_train::cql::train_cql(&transitions, config, out, resume, &mut obs)?;
    obs.bar.finish_and_clear();
    eprintln!(
        "done: {} updates in {:.0} s; final loss {:.4} (TD {:.4}, conservative {:.4}, mean Q {:.3}); wrote {}",
        s.updates,
        s.seconds,
        s.final_losses.loss,
        s.final_losses.td,
        s.final_losses.conservative,
        s.final_losses.mean_q,
        out.join("model.safetensors").display()
    );
    Ok(s)
}

/// Trains SAC online in `scenario` into `out`.
pub fn train_sac(
    file: &BaselineFile,
    scenario: uwdt_sim::scenario::ScenarioConfig,
    out: &Path,
    resume: bool,
) -> Result<uwdt_train::sac::SacSummary> {
    file.net.validate().map_err(uwdt_train::TrainError::from)?;
    file.sac.validate()?;
    let config = uwdt_train::sac::SacRunConfig {
        uwdt_version: env!("CARGO_PKG_VERSION").into(),
        algorithm: "sac".into(),
        net: file.net.clone(),
        sac: file.sac.clone(),
        scenario,
    };
    eprintln!(
        "uwdt train sac: {} transitions from {} parallel environments | {} threads",
        file.sac.env_steps,
        file.sac.envs,
        rayon::current_num_threads()
    );
    eprintln!(
        "configuration:\n[net]\n{}\n[sac]\n{}",
        toml_text(&file.net)?,
        toml_text(&file.sac)?
    );
    let mut obs = TrainBar::new("transitions");
    let s = uwdt_train::sac::train_sac(config, out, resume, &mut obs)?;
    obs.bar.finish_and_clear();
    eprintln!(
        "done: {} transitions, {} episodes, {} updates in {:.0} s; last 100 episodes: return {:.2}, collisions {:.0}%; wrote {}",
        s.env_steps,
        s.episodes,
        s.updates,
        s.seconds,
        s.recent_return,
        s.recent_collision_rate * 100.0,
        out.join("model.safetensors").display()
    );
    Ok(s)
}
