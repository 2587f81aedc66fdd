//! Why a study (or one of its stages) cannot go on. Each variant names the file or the
//! stage; the error below it is its `source`, so a printed chain shows every level once.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    /// A setting out of range, or a combination that cannot work (names the field).
    #[error("{0}")]
    Config(String),
    /// A file or folder operation failed (`action` says which: "cannot read", …).
    #[error("{action} {}", path.display())]
    Io {
        action: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    /// A file the study reads is not what it should be.
    #[error("{} is not {what}: {message}", path.display())]
    Parse {
        path: PathBuf,
        what: &'static str,
        message: String,
    },
    /// Settings that could not be written out as TOML or JSON.
    #[error("cannot serialise {what}: {message}")]
    Serialise { what: &'static str, message: String },
    /// A stage failed while running.
    #[error("stage {stage}")]
    Stage {
        stage: String,
        source: Box<StudyError>,
    },
    /// A stage ran to its end but what it wrote does not load.
    #[error("stage {stage}: its outputs do not verify")]
    Unverified {
        stage: String,
        source: Box<StudyError>,
    },
    /// A stage marked done whose outputs no longer load.
    #[error("stage {stage} in {} is marked done but its outputs do not verify; delete that folder to make it again", dir.display())]
    Damaged {
        stage: String,
        dir: PathBuf,
        source: Box<StudyError>,
    },
    /// A stage folder made from other settings: never overwritten.
    #[error("stage {stage} in {} was made from another configuration (hash {found} ≠ {expected}): delete that folder or choose another --out", dir.display())]
    Stale {
        stage: String,
        dir: PathBuf,
        found: String,
        expected: String,
    },
    #[error("cannot open dataset {}", dir.display())]
    OpenDataset {
        dir: PathBuf,
        source: uwdt_dataset::DatasetError,
    },
    #[error(transparent)]
    Scenario(#[from] uwdt_sim::scenario::ScenarioError),
    #[error(transparent)]
    Expert(#[from] uwdt_expert::MctsConfigError),
    #[error(transparent)]
    Dataset(#[from] uwdt_dataset::DatasetError),
    #[error(transparent)]
    Train(#[from] uwdt_train::TrainError),
    #[error(transparent)]
    Pairing(#[from] uwdt_eval::study::PairingError),
    #[error(transparent)]
    Render(#[from] uwdt_render::RenderError),
    #[error(transparent)]
    Figure(#[from] uwdt_report::FigureError),
    /// A file the study writes could not be written (the store's error, naming the file
    /// or its temporary, is the source).
    #[error("cannot write {}", path.display())]
    Write {
        path: PathBuf,
        source: uwdt_store::StoreError,
    },
}

impl StudyError {
    pub(crate) fn io(
        action: &'static str,
        path: impl Into<PathBuf>,
    ) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| StudyError::Io {
            action,
            path,
            source,
        }
    }

    pub(crate) fn parse(
        what: &'static str,
        path: impl Into<PathBuf>,
    ) -> impl FnOnce(String) -> Self {
        let path = path.into();
        move |message| StudyError::Parse {
            path,
            what,
            message,
        }
    }

    pub(crate) fn toml(what: &'static str) -> impl FnOnce(toml::ser::Error) -> Self {
        move |e| StudyError::Serialise {
            what,
            message: e.to_string(),
        }
    }

    pub(crate) fn json(what: &'static str) -> impl FnOnce(serde_json::Error) -> Self {
        move |e| StudyError::Serialise {
            what,
            message: e.to_string(),
        }
    }
}

pub type Result<T, E = StudyError> = std::result::Result<T, E>;

/// Writes `bytes` to `path` atomically (`uwdt_store::write_atomic`).
pub(crate) fn write(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    uwdt_store::write_atomic(path, bytes).map_err(|source| StudyError::Write {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads a JSON file the study wrote (an evaluation, an entropy report, a stage mark).
pub(crate) fn read_json<T: serde::de::DeserializeOwned>(
    path: &std::path::Path,
    what: &'static str,
) -> Result<T> {
    let text = uwdt_store::read_to_string(path).map_err(StudyError::io("cannot read", path))?;
    uwdt_store::from_json(&text).map_err(StudyError::parse(what, path))
}
