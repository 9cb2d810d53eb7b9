//! Which stages exist in this build and how they are constructed from a configuration.

use std::collections::{BTreeMap, BTreeSet};

use crate::config::Config;
use crate::models::ModelError;
use crate::runner::{PlannedStage, WorkDir};
use crate::stages::StageId;
use crate::stages::export::ExportStage;
use crate::stages::matching::MatchStage;
use crate::stages::panst3r::{Panst3rModel, Panst3rStage};
use crate::stages::project::ProjectStage;
use crate::stages::sam3::{Sam3Models, Sam3Stage};
use crate::stages::verify::{Verifier, VerifyStage};
use crate::vocab::Vocabulary;

/// Why the pipeline cannot start (nothing has run).
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    /// A configuration problem: exit code 1.
    #[error("{0}")]
    Config(String),
    /// A missing model, runtime or server: exit code 2.
    #[error("{0}")]
    Fatal(String),
}

impl From<ModelError> for PlanError {
    fn from(e: ModelError) -> Self {
        match e {
            // A graph that does not fit the contract is a configuration mistake.
            ModelError::Contract { .. } => PlanError::Config(e.to_string()),
            _ => PlanError::Fatal(e.to_string()),
        }
    }
}

/// Which stages get their models (and the verifier its server): those a run has work
/// for, or none (`status`, and the triage of a run before it knows what is left to do).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Mode {
    /// Load the models of these stages; the others give fingerprints only.
    Load(BTreeSet<StageId>),
    /// Fingerprints only.
    Evaluate,
}

impl Mode {
    fn loads(&self, id: StageId) -> bool {
        match self {
            Mode::Load(ids) => ids.contains(&id),
            Mode::Evaluate => false,
        }
    }
}

/// The stages of the pipeline that this configuration enables, in order.
pub fn enabled(config: &Config) -> Vec<StageId> {
    StageId::ALL
        .into_iter()
        .filter(|s| match s {
            StageId::Sam3 => config.sam3.enabled,
            StageId::Verify => config.verify.enabled,
            _ => true,
        })
        .collect()
}

fn hashes(
    work: &WorkDir,
    files: &[(&str, &std::path::Path)],
) -> Result<BTreeMap<String, String>, PlanError> {
    let cache = work.cache_dir().join("model-hashes.json");
    let mut out = BTreeMap::new();
    for (name, path) in files {
        if path.as_os_str().is_empty() {
            continue;
        }
        let h = crate::models::model_hash(path, &cache)
            .map_err(|e| PlanError::Fatal(format!("hashing {name} {}: {e}", path.display())))?;
        out.insert(format!("file:{name}"), h);
    }
    Ok(out)
}

/// Builds the enabled stages this build has; returns them and the enabled ones it lacks.
/// The models of the stages [`Mode::Load`] names are loaded and checked here, before any
/// work.
pub fn plan(
    config: &Config,
    mode: &Mode,
    work: &WorkDir,
) -> Result<(Vec<PlannedStage>, Vec<StageId>), PlanError> {
    let mut stages = Vec::new();
    let missing = Vec::new();
    let vocab = Vocabulary::load(&config.vocabulary.classes).map_err(PlanError::Config)?;
    for id in enabled(config) {
        let stage: Box<dyn crate::stages::Stage> = match id {
            StageId::Project => Box::new(ProjectStage::new(config).map_err(PlanError::Config)?),
            StageId::Sam3 => {
                let files = [
                    ("sam3.encoder", config.sam3.encoder.as_path()),
                    ("sam3.decoder", config.sam3.decoder.as_path()),
                ];
                let (models, h) = if mode.loads(id) {
                    (Some(Sam3Models::load(config)?), hashes(work, &files)?)
                } else {
                    (None, hashes_if_present(work, &files))
                };
                Box::new(Sam3Stage::new(config, models, h))
            }
            StageId::Panst3r => {
                let files = [
                    ("panst3r.model", config.panst3r.model.as_path()),
                    ("panst3r.class_embeddings", config.panst3r.class_embeddings.as_path()),
                ];
                let (model, h) = if mode.loads(id) {
                    (Some(Panst3rModel::load(config, &vocab)?), hashes(work, &files)?)
                } else {
                    (None, hashes_if_present(work, &files))
                };
                Box::new(Panst3rStage::new(config, vocab.clone(), model, h))
            }
            StageId::Match => {
                Box::new(MatchStage::new(config, vocab.clone()).map_err(PlanError::Config)?)
            }
            StageId::Verify => {
                if !config.sam3.enabled {
                    // Without SAM3 masks there is nothing to verify.
                    continue;
                }
                let verifier = if mode.loads(id) {
                    Some(Verifier::connect(config).map_err(PlanError::Fatal)?)
                } else {
                    None
                };
                Box::new(VerifyStage::new(config, verifier))
            }
            StageId::Export => {
                let verify_runs = config.verify.enabled && config.sam3.enabled;
                Box::new(ExportStage::new(config, verify_runs))
            }
        };
        stages.push(PlannedStage::new(stage));
    }
    Ok((stages, missing))
}

/// For `status`: hash what exists, so a moved or missing model shows as stale, not as an error.
fn hashes_if_present(
    work: &WorkDir,
    files: &[(&str, &std::path::Path)],
) -> BTreeMap<String, String> {
    let present: Vec<(&str, &std::path::Path)> =
        files.iter().copied().filter(|(_, p)| p.is_file()).collect();
    let mut h = hashes(work, &present).unwrap_or_default();
    for (name, p) in files {
        if !p.as_os_str().is_empty() && !p.is_file() {
            h.insert(format!("file:{name}"), "missing".into());
        }
    }
    h
}
