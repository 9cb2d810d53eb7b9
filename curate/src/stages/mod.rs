//! The pipeline stages. Each stage is one module with a [`StageSpec`] (what it is: id,
//! upstream stages, typed parameters, model files, workers) that loads a [`StageRun`] (the
//! one entry point from its inputs to its artifacts). The runner, not the stage, decides
//! whether it runs and where its files go; `status` and the triage of a run only ever see
//! specs, so a stage without its models cannot be asked to run.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use serde::Serialize;

use crate::artifacts::{ArtifactError, EncodeError};
use crate::config::Config;
use crate::datasets::{ItemKey, Record};
use crate::imageio::{ImageError, LoadedErp, load_erp};
use crate::models::ModelError;
use crate::store::{PutError, StageWriter, StoreError, hash_canonical};
use crate::workdir::WorkDir;

pub use crate::stage_id::StageId;
pub use crate::store::{RecordDecl, RecordError, Recorded};

pub mod consensus;
pub mod export;
pub mod matching;
pub mod panst3r;
pub mod project;
pub mod sam3;
pub mod verify;

/// Why a stage did not produce its artifacts for an item.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// A problem with this item only (corrupt image, bad artifact): the item fails, the
    /// run goes on.
    #[error("{what}")]
    Item {
        /// What went wrong, naming the file where there is one.
        what: String,
        /// The underlying error, if any.
        #[source]
        source: Option<Box<dyn std::error::Error + Send + Sync>>,
    },
    /// A problem no later item can escape (disk full, model crashed, server gone): the run
    /// stops, keeping everything already finished.
    #[error("{what}")]
    Fatal {
        /// What went wrong.
        what: String,
        /// The underlying error, if any.
        #[source]
        source: Option<Box<dyn std::error::Error + Send + Sync>>,
    },
    /// An upstream stage's artifact cannot be read: the item fails here, and the upstream
    /// stage is marked damaged so the next run rebuilds it.
    #[error("{what}")]
    Upstream {
        /// The stage whose artifact is unreadable.
        stage: StageId,
        /// What was found.
        what: String,
    },
    /// The stage wrote its artifacts but some of its work failed (verifier requests): the
    /// artifacts are kept for the audit, the stage counts as failed, a rerun redoes it.
    #[error("{message}")]
    Incomplete {
        /// What failed.
        message: String,
        /// The stage's record.
        stats: Recorded,
    },
}

impl StageError {
    /// An item failure with a message only.
    pub fn item(what: impl Into<String>) -> Self {
        StageError::Item { what: what.into(), source: None }
    }

    /// An item failure caused by `source`.
    pub fn item_from(
        what: impl Into<String>,
        source: impl std::error::Error + Send + Sync + 'static,
    ) -> Self {
        StageError::Item { what: what.into(), source: Some(Box::new(source)) }
    }

    /// A fatal error with a message only.
    pub fn fatal(what: impl Into<String>) -> Self {
        StageError::Fatal { what: what.into(), source: None }
    }

    /// A fatal error caused by `source`.
    pub fn fatal_from(
        what: impl Into<String>,
        source: impl std::error::Error + Send + Sync + 'static,
    ) -> Self {
        StageError::Fatal { what: what.into(), source: Some(Box::new(source)) }
    }

    /// The message with its causes, `a: b: c`, as stage records and run summaries keep it.
    pub fn chain(&self) -> String {
        error_chain(self)
    }
}

/// `err` and its sources joined by `: `, each source's text once (a message that already
/// quotes its source, `reading config x.toml: No such file or directory (os error 2)`,
/// gets nothing appended).
pub fn error_chain(err: &dyn std::error::Error) -> String {
    let mut msg = err.to_string();
    let mut src = err.source();
    while let Some(s) = src {
        let t = s.to_string();
        if !msg.contains(&t) {
            msg.push_str(": ");
            msg.push_str(&t);
        }
        src = s.source();
    }
    msg
}

impl From<ImageError> for StageError {
    fn from(e: ImageError) -> Self {
        StageError::Item { what: e.to_string(), source: None }
    }
}

impl From<StoreError> for StageError {
    fn from(e: StoreError) -> Self {
        if e.is_disk_full() {
            let what =
                format!("{e}. The disk is full: free space and rerun; finished items are kept");
            StageError::Fatal { what, source: None }
        } else {
            StageError::Item { what: e.to_string(), source: None }
        }
    }
}

impl From<EncodeError> for StageError {
    fn from(e: EncodeError) -> Self {
        match e {
            EncodeError::Image(e) => e.into(),
            EncodeError::Json { .. } => StageError::fatal_from("encoding an artifact", e),
        }
    }
}

impl From<RecordError> for StageError {
    fn from(e: RecordError) -> Self {
        StageError::fatal_from("recording the stage's result", e)
    }
}

impl From<PutError> for StageError {
    fn from(e: PutError) -> Self {
        match e {
            PutError::Encode(e) => e.into(),
            PutError::Store(e) => e.into(),
        }
    }
}

impl From<ArtifactError> for StageError {
    fn from(e: ArtifactError) -> Self {
        match e {
            ArtifactError::Unreadable { stage, .. } => {
                StageError::Upstream { stage, what: e.to_string() }
            }
            ArtifactError::NotFresh { .. } => {
                StageError::Item { what: e.to_string(), source: None }
            }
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
    /// The work directory.
    pub work: &'a WorkDir,
    /// Fingerprints of the item's stages that are fresh right now (its upstream stages, for
    /// a stage that runs).
    pub done: &'a BTreeMap<StageId, String>,
    config: &'a Config,
    erp: &'a OnceLock<Result<LoadedErp, String>>,
}

impl<'a> ItemCtx<'a> {
    /// A context for one item; `erp` caches the decoded panorama across its stages.
    pub fn new(
        record: &'a Record,
        key: &'a ItemKey,
        work: &'a WorkDir,
        done: &'a BTreeMap<StageId, String>,
        config: &'a Config,
        erp: &'a OnceLock<Result<LoadedErp, String>>,
    ) -> Self {
        Self { record, key, dir: work.item_dir(key), work, done, config, erp }
    }

    /// The panorama at the working size, decoded once per item and run.
    pub fn erp(&self) -> Result<&LoadedErp, StageError> {
        self.erp
            .get_or_init(|| {
                let erp = projection::Erp::new(self.config.erp.width).map_err(|e| e.to_string())?;
                load_erp(&self.record.rgb, erp, self.config.input.min_width)
                    .map_err(|e| e.to_string())
            })
            .as_ref()
            .map_err(|e| StageError::item(e.clone()))
    }

    /// `--out`.
    pub fn root(&self) -> &Path {
        self.work.root()
    }
}

impl crate::artifacts::ItemView for ItemCtx<'_> {
    fn item_dir(&self) -> &Path {
        &self.dir
    }

    fn item_name(&self) -> String {
        self.key.as_path()
    }

    fn state_of(&self, stage: StageId) -> Option<String> {
        if self.done.contains_key(&stage) { None } else { Some("not done".into()) }
    }
}

/// How many workers a stage gets in the pipelined runner.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Workers {
    /// One: a model stage owns one session and runs one item at a time.
    One,
    /// `--jobs` (every core by default): CPU stages.
    Jobs,
    /// A fixed number (the verifier holds several items' requests in flight).
    Fixed(usize),
}

impl Workers {
    /// The count for a run with `jobs` item threads.
    pub fn count(self, jobs: usize) -> usize {
        match self {
            Workers::One => 1,
            Workers::Jobs => jobs.max(1),
            Workers::Fixed(n) => n.max(1),
        }
    }
}

/// A model file whose content hash joins a stage's fingerprint.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ModelFile {
    /// The config key naming it (`sam3.encoder`).
    pub key: &'static str,
    /// The file; empty when the key is unset (an optional file).
    pub path: PathBuf,
}

/// Why a stage could not be loaded (nothing has run).
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// A configuration problem (exit 1).
    #[error("{0}")]
    Config(String),
    /// A model problem: a graph that does not fit the contract is a configuration mistake
    /// (exit 1), a missing file or runtime is fatal (exit 2).
    #[error(transparent)]
    Model(#[from] ModelError),
    /// Something the stage needs is not there (a server down): exit 2.
    #[error("{0}")]
    Unavailable(String),
}

impl LoadError {
    /// The exit code of a command that stops on this error.
    pub fn exit_code(&self) -> u8 {
        match self {
            LoadError::Config(_) | LoadError::Model(ModelError::Contract { .. }) => 1,
            LoadError::Model(_) | LoadError::Unavailable(_) => 2,
        }
    }
}

/// What a stage's loader sees: the whole configuration (for settings that do not change
/// its output, such as execution providers or server addresses).
pub struct LoadCtx<'a> {
    /// The effective configuration.
    pub config: &'a Config,
}

/// A loaded stage: models in memory, servers connected.
pub trait StageRun: Send + Sync {
    /// Computes the artifacts of one item into `out`.
    fn run(&self, item: &ItemCtx<'_>, out: &mut StageWriter) -> Result<Recorded, StageError>;

    /// A progress line for the stage's bar (verify: requests in flight, verdict counts).
    fn progress_message(&self) -> Option<String> {
        None
    }
}

type Loader = dyn Fn(&LoadCtx<'_>) -> Result<Box<dyn StageRun>, LoadError> + Send + Sync;

/// What a stage is, without its models: enough for fingerprints, `status` and the triage.
pub struct StageSpec {
    id: StageId,
    upstream: Vec<StageId>,
    uses_source: bool,
    uses_overrides: bool,
    scene: Vec<StageId>,
    params_fp: String,
    models: Vec<ModelFile>,
    workers: Workers,
    loader: Box<Loader>,
}

impl StageSpec {
    /// A spec with typed parameters `params` (their canonical JSON fingerprint decides
    /// freshness) and the loader that builds the run from the same parameters.
    pub fn new<P, F>(id: StageId, params: P, load: F) -> Result<Self, LoadError>
    where
        P: Serialize + Send + Sync + 'static,
        F: Fn(&P, &LoadCtx<'_>) -> Result<Box<dyn StageRun>, LoadError> + Send + Sync + 'static,
    {
        let params_fp = hash_canonical(&params).map_err(|e| {
            LoadError::Config(format!("stage {id}: its parameters do not serialise: {e}"))
        })?;
        Ok(Self {
            id,
            upstream: Vec::new(),
            uses_source: false,
            uses_overrides: false,
            scene: Vec::new(),
            params_fp,
            models: Vec::new(),
            workers: Workers::Jobs,
            loader: Box::new(move |ctx| load(&params, ctx)),
        })
    }

    /// Upstream stages whose results this stage reads.
    pub fn with_upstream(mut self, upstream: Vec<StageId>) -> Self {
        self.upstream = upstream;
        self
    }

    /// The source image is an input (its hash joins the fingerprint).
    pub fn with_source(mut self) -> Self {
        self.uses_source = true;
        self
    }

    /// The item's curator overrides (`overrides.json`) are an input: they join the
    /// fingerprint when the item has any.
    pub fn with_overrides(mut self) -> Self {
        self.uses_overrides = true;
        self
    }

    /// A scene stage: besides the item's own upstream stages, the results of `stages` in every
    /// other panorama of its scene, and each panorama's depth and pose, are inputs (their
    /// fingerprints join this stage's). The runner runs it once every item has passed the
    /// stages before it.
    pub fn with_scene(mut self, stages: Vec<StageId>) -> Self {
        self.scene = stages;
        self
    }

    /// The stages of the other panoramas of the scene this stage reads (empty: an item stage).
    pub fn scene_stages(&self) -> &[StageId] {
        &self.scene
    }

    /// Whether this stage reads the other panoramas of its scene.
    pub fn is_scene_stage(&self) -> bool {
        !self.scene.is_empty()
    }

    /// Whether the item's overrides are an input.
    pub fn uses_overrides(&self) -> bool {
        self.uses_overrides
    }

    /// Model files whose hashes join the fingerprint.
    pub fn with_models(mut self, models: Vec<ModelFile>) -> Self {
        self.models = models;
        self
    }

    /// Workers in the pipelined runner.
    pub fn with_workers(mut self, workers: Workers) -> Self {
        self.workers = workers;
        self
    }

    /// Which stage this is.
    pub fn id(&self) -> StageId {
        self.id
    }

    /// Upstream stages.
    pub fn upstream(&self) -> &[StageId] {
        &self.upstream
    }

    /// Whether the source image is an input.
    pub fn uses_source(&self) -> bool {
        self.uses_source
    }

    /// Fingerprint of the parameters.
    pub fn params_fp(&self) -> &str {
        &self.params_fp
    }

    /// Model files.
    pub fn models(&self) -> &[ModelFile] {
        &self.models
    }

    /// Workers.
    pub fn workers(&self) -> Workers {
        self.workers
    }

    /// Loads the stage's models (or connects its server) and returns the run.
    pub fn load(&self, ctx: &LoadCtx<'_>) -> Result<Box<dyn StageRun>, LoadError> {
        (self.loader)(ctx)
    }
}

/// Rounds to 6 decimals: scores and fractions in artifacts stay short and stable.
pub fn round6(v: f64) -> f64 {
    (v * 1e6).round() / 1e6
}

/// Another panorama of the scene, as a reader of its artifacts: a stage counts as fresh
/// there when it is recorded done (the fingerprint it is done with is this stage's input).
pub(crate) struct Sibling {
    pub(crate) name: String,
    pub(crate) dir: PathBuf,
}

impl crate::artifacts::ItemView for Sibling {
    fn item_dir(&self) -> &Path {
        &self.dir
    }

    fn item_name(&self) -> String {
        self.name.clone()
    }

    fn state_of(&self, stage: StageId) -> Option<String> {
        match crate::store::StageRecord::read(&self.dir.join(stage.name())) {
            Ok(Some(r)) if r.status == crate::store::StageStatus::Done && r.damaged.is_none() => {
                None
            }
            _ => Some("not done".into()),
        }
    }
}
