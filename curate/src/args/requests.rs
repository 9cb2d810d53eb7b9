//! The requests of the commands other than `run`: each command's flags, checked and
//! resolved (its configuration loaded, a work directory's effective configuration read)
//! into plain values, in the order the commands have always checked them.

use std::path::PathBuf;

use super::{ArgsError, load_config, work_config};
use crate::cli::{AblateArgs, ConfigArgs, GroundTruthArgs, PackArgs, ReviewTarget, WorkDirArgs};
use crate::config::Config;
use crate::freshness::Check;
use crate::stages::export::LabelSource;
use crate::vocab::Vocabulary;
use crate::workdir::WorkDir;

/// `project --explain`.
#[derive(Debug)]
pub struct ProjectRequest {
    /// The configuration to explain.
    pub config: Config,
    /// `--json`.
    pub json: bool,
}

/// `status`.
#[derive(Debug)]
pub struct StatusRequest {
    /// The work directory.
    pub work: WorkDir,
    /// Its effective configuration.
    pub config: Config,
    /// `--items`: every item's line.
    pub items: bool,
    /// `--deep`: hashes, not only sizes.
    pub check: Check,
    /// `--json`.
    pub json: bool,
}

impl StatusRequest {
    /// Refuses a folder where nothing has run before it reads the folder's configuration.
    pub fn new(
        work: WorkDirArgs,
        config: &ConfigArgs,
        items: bool,
        deep: bool,
        json: bool,
    ) -> Result<Self, ArgsError> {
        let work = WorkDir::new(&work.out);
        if !work.items_root().is_dir() {
            return Err(ArgsError::NotWorkDir(work.root().to_path_buf()));
        }
        let config = work_config(&work, config)?;
        let check = if deep { Check::Hashes } else { Check::Sizes };
        Ok(Self { work, config, items, check, json })
    }
}

/// `datasets`.
#[derive(Debug)]
pub struct DatasetsRequest {
    /// `--input`.
    pub input: PathBuf,
    /// `--dataset`: one adapter only.
    pub dataset: Option<String>,
    /// `--json`.
    pub json: bool,
}

/// `audit`.
#[derive(Debug)]
pub struct AuditRequest {
    /// The work directory.
    pub out: PathBuf,
    /// Its effective configuration.
    pub config: Config,
    /// `--html`: where the index goes.
    pub html: Option<PathBuf>,
    /// `--gt` with `--dataset` (and `--gt-classes`).
    pub gt: Option<crate::audit::GtOptions>,
    /// `--json`: the report's data instead of the pages.
    pub json: bool,
}

impl AuditRequest {
    /// Reads the work directory's configuration; the ground truth needs both `--gt` and
    /// `--dataset` (clap makes each require the other).
    pub fn new(
        work: WorkDirArgs,
        config: &ConfigArgs,
        html: Option<PathBuf>,
        gt: (Option<PathBuf>, Option<String>, Option<PathBuf>),
        json: bool,
    ) -> Result<Self, ArgsError> {
        let config = work_config(&WorkDir::new(&work.out), config)?;
        let gt = match gt {
            (Some(dir), Some(dataset), classes) => {
                Some(crate::audit::GtOptions { dir, dataset, classes })
            }
            _ => None,
        };
        Ok(Self { out: work.out, config, html, gt, json })
    }
}

/// The ground truth and class space of `eval` and `ablate`.
#[derive(Debug, Clone)]
pub struct GroundTruth {
    /// `--gt`.
    pub gt: PathBuf,
    /// `--dataset`: the class space.
    pub dataset: String,
    /// `--classes`: all, or a named subset.
    pub classes: String,
    /// `--gt-classes`: the class table of a plain-folder ground truth.
    pub gt_classes: Option<PathBuf>,
}

impl From<GroundTruthArgs> for GroundTruth {
    fn from(a: GroundTruthArgs) -> Self {
        Self { gt: a.gt, dataset: a.dataset, classes: a.classes, gt_classes: a.gt_classes }
    }
}

impl GroundTruth {
    /// The options of scoring the `stage` map of the work directory `out` against it.
    pub fn eval_options(
        &self,
        out: PathBuf,
        stage: Option<LabelSource>,
        vocab: Vocabulary,
    ) -> crate::eval::EvalOptions {
        crate::eval::EvalOptions {
            out,
            gt: self.gt.clone(),
            dataset: self.dataset.clone(),
            classes: self.classes.clone(),
            stage,
            gt_classes: self.gt_classes.clone(),
            vocab,
        }
    }
}

/// `eval`.
#[derive(Debug)]
pub struct EvalRequest {
    /// What to score against what (the work directory's class list loaded).
    pub options: crate::eval::EvalOptions,
    /// The work directory's effective configuration.
    pub config: Config,
    /// `--json`.
    pub json: bool,
}

impl EvalRequest {
    /// Reads the work directory's configuration, then its class list.
    pub fn new(
        work: WorkDirArgs,
        truth: GroundTruthArgs,
        stage: Option<LabelSource>,
        config: &ConfigArgs,
        json: bool,
    ) -> Result<Self, ArgsError> {
        let config = work_config(&WorkDir::new(&work.out), config)?;
        let vocab = Vocabulary::load(&config.vocabulary.classes).map_err(ArgsError::Vocabulary)?;
        let options = GroundTruth::from(truth).eval_options(work.out, stage, vocab);
        Ok(Self { options, config, json })
    }
}

/// `ablate`: its settings are worked out (and checked) by [`crate::ablate::settings`].
#[derive(Debug)]
pub struct AblateRequest {
    /// `--input`.
    pub input: PathBuf,
    /// The ground truth each setting is scored against.
    pub truth: GroundTruth,
    /// `--out`: the settings go to OUT/ablate/<setting>/.
    pub out: PathBuf,
    /// `--grids`.
    pub grids: Option<String>,
    /// `--no-verify`.
    pub no_verify: bool,
    /// `--config`, for every setting.
    pub config_file: Option<PathBuf>,
    /// `--set`s: for every setting, or a sweep.
    pub sets: Vec<String>,
    /// `--jobs`.
    pub jobs: Option<u32>,
    /// `--quiet`.
    pub quiet: bool,
    /// `--json`.
    pub json: bool,
}

impl From<AblateArgs> for AblateRequest {
    fn from(a: AblateArgs) -> Self {
        Self {
            input: a.input,
            truth: a.truth.into(),
            out: a.out,
            grids: a.grids,
            no_verify: a.no_verify,
            config_file: a.config.config,
            sets: a.config.sets,
            jobs: a.jobs,
            quiet: a.quiet,
            json: a.json,
        }
    }
}

/// The work directory a review goes into, who made it and why.
#[derive(Debug)]
pub struct ReviewTo {
    /// The work directory.
    pub out: PathBuf,
    /// Its effective configuration.
    pub config: Config,
    /// `--who`.
    pub who: Option<String>,
    /// `--why`.
    pub why: Option<String>,
}

impl ReviewTo {
    /// Reads the work directory's configuration.
    pub fn new(to: ReviewTarget) -> Result<Self, ArgsError> {
        let config = work_config(&WorkDir::new(&to.work.out), &to.config)?;
        Ok(Self { out: to.work.out, config, who: to.who, why: to.why })
    }
}

/// `review apply`.
#[derive(Debug)]
pub struct ReviewApplyRequest {
    /// The decisions file.
    pub file: PathBuf,
    /// Where the decisions go.
    pub to: ReviewTo,
}

/// The annotation formats `review import` reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImportFormat {
    /// A Pascal VOC folder (CVAT's "Segmentation mask 1.1").
    Voc,
    /// A Label Studio project's JSON export.
    LabelStudio,
}

/// `review import`.
#[derive(Debug)]
pub struct ReviewImportRequest {
    /// `--format`.
    pub format: ImportFormat,
    /// The VOC folder or the Label Studio export.
    pub dir: PathBuf,
    /// Where the overrides go.
    pub to: ReviewTo,
    /// `--json`.
    pub json: bool,
}

impl ReviewImportRequest {
    /// `format` is one of clap's accepted values.
    pub fn new(
        format: &str,
        dir: PathBuf,
        to: ReviewTarget,
        json: bool,
    ) -> Result<Self, ArgsError> {
        let format =
            if format == "label-studio" { ImportFormat::LabelStudio } else { ImportFormat::Voc };
        Ok(Self { format, dir, to: ReviewTo::new(to)?, json })
    }
}

/// `pack`.
#[derive(Debug)]
pub struct PackRequest {
    /// The work directory.
    pub work: WorkDir,
    /// What to write where.
    pub options: crate::pack::PackOptions,
    /// The work directory's effective configuration.
    pub config: Config,
    /// `--json`.
    pub json: bool,
}

impl PackRequest {
    /// Reads the work directory's configuration.
    pub fn new(
        work: WorkDirArgs,
        options: PackArgs,
        config: &ConfigArgs,
        json: bool,
    ) -> Result<Self, ArgsError> {
        let options = crate::pack::PackOptions::from(options);
        let work = WorkDir::new(&work.out);
        let config = work_config(&work, config)?;
        Ok(Self { work, options, config, json })
    }
}

/// `models inspect`.
#[derive(Debug)]
pub struct InspectRequest {
    /// The graph.
    pub file: PathBuf,
    /// The runtime and crop settings it is checked with.
    pub config: Config,
    /// `--json`.
    pub json: bool,
}

impl InspectRequest {
    /// Loads the configuration.
    pub fn new(file: PathBuf, config: &ConfigArgs, json: bool) -> Result<Self, ArgsError> {
        Ok(Self { file, config: load_config(config, &[])?, json })
    }
}

/// `synth`.
#[derive(Debug)]
pub struct SynthRequest {
    /// `--out`.
    pub out: PathBuf,
    /// The scenes to write.
    pub options: crate::synth::SynthOptions,
}
