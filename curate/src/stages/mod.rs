//! The pipeline stages. Each stage is one module with one entry point from its inputs to
//! its artifacts; the runner decides whether it runs and where its files go.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use serde::Serialize;

use crate::datasets::{ItemKey, Record};
use crate::imageio::{ImageError, LoadedErp, load_erp};
use crate::store::{StageWriter, StoreError};

pub mod export;
pub mod matching;
pub mod panst3r;
pub mod project;
pub mod sam3;
pub mod verify;

/// The stages, in pipeline order.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum StageId {
    /// ERP → perspective crops.
    Project,
    /// Class-agnostic masks on the whole ERP.
    Sam3,
    /// Coarse labels on the crops.
    Panst3r,
    /// Shape–label matching.
    Match,
    /// VLM verification.
    Verify,
    /// Training labels.
    Export,
}

impl StageId {
    /// All stages in order.
    pub const ALL: [StageId; 6] = [
        StageId::Project,
        StageId::Sam3,
        StageId::Panst3r,
        StageId::Match,
        StageId::Verify,
        StageId::Export,
    ];

    /// The stage's name on the command line and on disk.
    pub fn name(self) -> &'static str {
        match self {
            StageId::Project => "project",
            StageId::Sam3 => "sam3",
            StageId::Panst3r => "panst3r",
            StageId::Match => "match",
            StageId::Verify => "verify",
            StageId::Export => "export",
        }
    }

    /// Parses a stage name.
    pub fn parse(name: &str) -> Option<StageId> {
        Self::ALL.into_iter().find(|s| s.name() == name)
    }
}

impl std::fmt::Display for StageId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Why a stage did not produce its artifacts for an item.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// A problem with this item only (corrupt image, bad artifact): the item fails, the
    /// run goes on.
    #[error("{0}")]
    Item(String),
    /// A problem no later item can escape (disk full, model crashed, server gone): the run
    /// stops, keeping everything already finished.
    #[error("{0}")]
    Fatal(String),
    /// The stage wrote its artifacts but some of its work failed (verifier requests): the
    /// artifacts are kept for the audit, the stage counts as failed, a rerun redoes it.
    #[error("{message}")]
    Incomplete {
        /// What failed.
        message: String,
        /// The stage's counts.
        stats: Stats,
    },
}

impl From<ImageError> for StageError {
    fn from(e: ImageError) -> Self {
        StageError::Item(e.to_string())
    }
}

impl From<StoreError> for StageError {
    fn from(e: StoreError) -> Self {
        if e.is_disk_full() {
            StageError::Fatal(format!(
                "{e}. The disk is full: free space and rerun; finished items are kept"
            ))
        } else {
            StageError::Item(e.to_string())
        }
    }
}

/// What a stage sees of one item.
pub struct ItemCtx<'a> {
    /// The dataset record.
    pub record: &'a Record,
    /// Its sanitised key.
    pub key: &'a ItemKey,
    /// `work/<dataset>/<scene>/<image>`.
    pub dir: PathBuf,
    /// `--out`.
    pub root: PathBuf,
    erp_width: u32,
    erp: &'a OnceLock<Result<LoadedErp, String>>,
}

impl<'a> ItemCtx<'a> {
    /// A context for one item; `erp` caches the decoded panorama across its stages.
    pub fn new(
        record: &'a Record,
        key: &'a ItemKey,
        dir: PathBuf,
        root: PathBuf,
        erp_width: u32,
        erp: &'a OnceLock<Result<LoadedErp, String>>,
    ) -> Self {
        Self { record, key, dir, root, erp_width, erp }
    }

    /// The panorama at the working size, decoded once per item and run.
    pub fn erp(&self) -> Result<&LoadedErp, StageError> {
        self.erp
            .get_or_init(|| {
                let erp = projection::Erp::new(self.erp_width).map_err(|e| e.to_string())?;
                load_erp(&self.record.rgb, erp).map_err(|e| e.to_string())
            })
            .as_ref()
            .map_err(|e| StageError::Item(e.clone()))
    }

    /// The directory of another stage of this item.
    pub fn stage_dir(&self, stage: StageId) -> PathBuf {
        self.dir.join(stage.name())
    }

    /// A file of another stage's artifacts.
    pub fn artifact(&self, stage: StageId, rel: &str) -> PathBuf {
        self.stage_dir(stage).join(rel)
    }
}

/// Counts a stage reports for one item (go into `stage.json` and the run summary).
pub type Stats = BTreeMap<String, serde_json::Value>;

/// A pipeline stage.
pub trait Stage: Send + Sync {
    /// Which stage this is.
    fn id(&self) -> StageId;

    /// The stage's own parameters; their fingerprint decides freshness.
    fn params(&self) -> serde_json::Value;

    /// Upstream stages whose results this stage reads.
    fn upstream(&self) -> Vec<StageId>;

    /// Whether the source image is an input (its hash joins the fingerprint).
    fn uses_source(&self) -> bool {
        false
    }

    /// Content hashes of model files or other external inputs, by name.
    fn external_inputs(&self) -> BTreeMap<String, String> {
        BTreeMap::new()
    }

    /// A progress line for the stage's bar (verify: requests in flight, verdict counts).
    fn progress_message(&self) -> Option<String> {
        None
    }

    /// Computes the artifacts of one item into `out`.
    fn run(&self, item: &ItemCtx<'_>, out: &mut StageWriter) -> Result<Stats, StageError>;
}

/// Reads and parses a JSON artifact of an upstream stage.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, StageError> {
    let bytes = std::fs::read(path)
        .map_err(|e| StageError::Item(format!("reading {}: {e}", path.display())))?;
    serde_json::from_slice(&bytes)
        .map_err(|e| StageError::Item(format!("parsing {}: {e}", path.display())))
}

/// Serializes a JSON artifact (pretty, stable key order, trailing newline).
pub fn to_json<T: Serialize>(value: &T) -> Vec<u8> {
    let mut v = serde_json::to_vec_pretty(value).unwrap_or_default();
    v.push(b'\n');
    v
}
