//! Which stages exist in this build and how they are constructed from a configuration.

use crate::config::Config;
use crate::runner::PlannedStage;
use crate::stages::StageId;
use crate::stages::project::ProjectStage;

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

/// Stages this build implements.
pub const BUILT: &[StageId] = &[StageId::Project];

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

/// Builds the enabled stages this build has; returns them and the enabled ones it lacks.
pub fn plan(config: &Config) -> Result<(Vec<PlannedStage>, Vec<StageId>), PlanError> {
    let mut stages = Vec::new();
    let mut missing = Vec::new();
    for id in enabled(config) {
        if !BUILT.contains(&id) {
            missing.push(id);
            continue;
        }
        let stage: Box<dyn crate::stages::Stage> = match id {
            StageId::Project => Box::new(ProjectStage::new(config).map_err(PlanError::Config)?),
            _ => {
                missing.push(id);
                continue;
            }
        };
        stages.push(PlannedStage::new(stage));
    }
    Ok((stages, missing))
}
