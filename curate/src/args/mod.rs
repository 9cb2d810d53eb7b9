//! Validated arguments: what clap parsed, checked and resolved (configuration loaded,
//! globs compiled, shard taken from the command line or the scheduler's environment)
//! before any command does work: one typed [`Request`] per command. The commands in
//! [`crate::app`] see only these.

mod requests;
mod run;

use std::path::PathBuf;

pub use crate::cli::Shard;
use crate::cli::{Cli, Command, ConfigArgs, InputArgs, ModelsCommand, ReviewCommand};
use crate::config::Config;
use crate::runner::Selection;
use crate::workdir::WorkDir;
pub use requests::{
    AblateRequest, AuditRequest, DatasetsRequest, EvalRequest, ImportFormat, InspectRequest,
    PackRequest, ProjectRequest, ReviewApplyRequest, ReviewImportRequest, ReviewTo, StatusRequest,
    SynthRequest,
};
pub use run::RunRequest;

/// Why arguments were refused (exit 1; nothing ran).
#[derive(Debug, thiserror::Error)]
pub enum ArgsError {
    /// The configuration.
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    /// `--filter`.
    #[error("--filter `{glob}`: {source}")]
    Filter {
        /// The glob.
        glob: String,
        /// Why.
        #[source]
        source: globset::Error,
    },
    /// The shard from the environment.
    #[error("{0}")]
    Shard(String),
    /// `--out` of `status`: a folder where nothing has run.
    #[error("{} has no work/ folder: nothing has run there yet", .0.display())]
    NotWorkDir(PathBuf),
    /// The class list of the configuration.
    #[error("{0}")]
    Vocabulary(String),
}

/// A command line, validated: one request per command.
#[derive(Debug)]
pub enum Request {
    /// `run` and `stage`.
    Run(RunRequest),
    /// `project --explain`.
    Project(ProjectRequest),
    /// `status`.
    Status(StatusRequest),
    /// `datasets`.
    Datasets(DatasetsRequest),
    /// `audit`.
    Audit(AuditRequest),
    /// `eval`.
    Eval(EvalRequest),
    /// `ablate`.
    Ablate(AblateRequest),
    /// `review apply`.
    ReviewApply(ReviewApplyRequest),
    /// `review import`.
    ReviewImport(ReviewImportRequest),
    /// `pack`.
    Pack(PackRequest),
    /// `models inspect`.
    Inspect(InspectRequest),
    /// `synth`.
    Synth(SynthRequest),
}

impl Request {
    /// Validates a parsed command line; `env` reads the scheduler's variables (Slurm,
    /// Kubernetes) for `run`.
    pub fn new(cli: Cli, env: impl Fn(&str) -> Option<String>) -> Result<Self, ArgsError> {
        Ok(match cli.command {
            Command::Run { args, from, only } => {
                let selection = Selection { from, only, force: args.force };
                Request::Run(RunRequest::new(&args, selection, env)?)
            }
            Command::Stage { stage, args } => {
                let selection = Selection { from: None, only: Some(stage), force: args.force };
                Request::Run(RunRequest::new(&args, selection, env)?)
            }
            Command::Project { config, json, .. } => {
                Request::Project(ProjectRequest { config: load_config(&config, &[])?, json })
            }
            Command::Status { work, config, items, deep, json } => {
                Request::Status(StatusRequest::new(work, &config, items, deep, json)?)
            }
            Command::Datasets { source, json } => {
                let InputArgs { input, dataset } = source;
                Request::Datasets(DatasetsRequest { input, dataset, json })
            }
            Command::Audit { work, html, gt, dataset, gt_classes, config, json } => {
                let gt = (gt, dataset, gt_classes);
                Request::Audit(AuditRequest::new(work, &config, html, gt, json)?)
            }
            Command::Eval { work, truth, stage, config, json } => {
                Request::Eval(EvalRequest::new(work, truth, stage, &config, json)?)
            }
            Command::Ablate(args) => Request::Ablate(args.into()),
            Command::Review { action: ReviewCommand::Apply { file, to } } => {
                Request::ReviewApply(ReviewApplyRequest { file, to: ReviewTo::new(to)? })
            }
            Command::Review { action: ReviewCommand::Import { format, dir, to, json } } => {
                Request::ReviewImport(ReviewImportRequest::new(&format, dir, to, json)?)
            }
            Command::Pack { work, options, config, json } => {
                Request::Pack(PackRequest::new(work, options, &config, json)?)
            }
            Command::Models { command: ModelsCommand::Inspect { file, config, json } } => {
                Request::Inspect(InspectRequest::new(file, &config, json)?)
            }
            Command::Synth { out, scenes, panos, width, seed, format, layout } => {
                let layout = match layout.as_str() {
                    "realsee3d" => crate::synth::SynthLayout::Realsee3d,
                    _ => crate::synth::SynthLayout::Curate,
                };
                let options =
                    crate::synth::SynthOptions { scenes, panos, width, seed, format, layout };
                Request::Synth(SynthRequest { out, options })
            }
        })
    }
}

/// Loads the configuration of `args`, with `extra` `--set` values after the user's.
pub fn load_config(args: &ConfigArgs, extra: &[String]) -> Result<Config, ArgsError> {
    let mut sets = args.sets.clone();
    sets.extend_from_slice(extra);
    Ok(Config::load(args.config.as_deref(), &sets)?)
}

/// The configuration `status` (and `audit`, `eval`, `review`) judge a work directory with:
/// the effective config its latest run saved (the defaults if none), with `--config` and
/// `--set` on top.
pub fn work_config(work: &WorkDir, args: &ConfigArgs) -> Result<Config, ArgsError> {
    let path = work.config_file();
    let saved = match std::fs::read_to_string(&path) {
        Ok(text) => Some((text, path.display().to_string())),
        Err(_) => work
            .latest_run::<crate::summary::RunSummary>()
            .map(|last| (last.config, "the latest run record".to_string())),
    };
    let saved = saved.as_ref().map(|(t, o)| (t.as_str(), o.as_str()));
    Ok(Config::load_layered(saved, args.config.as_deref(), &args.sets)?)
}

/// Images processed in parallel: `--jobs`, else `runtime.jobs`, where 0 means the number of
/// CPUs.
pub fn effective_jobs(flag: Option<u32>, config: &Config) -> usize {
    match flag.unwrap_or(config.runtime.jobs) as usize {
        0 => std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
        n => n,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_parse_and_refuse_what_cannot_be_a_shard() {
        assert_eq!("2/5".parse::<Shard>(), Ok(Shard { index: 2, count: 5 }));
        assert_eq!(" 0 / 1 ".parse::<Shard>(), Ok(Shard::ALL));
        for bad in ["5/5", "1/0", "x/3", "3", "-1/4"] {
            let err = bad.parse::<Shard>().unwrap_err();
            assert!(err.contains(bad), "{bad}: {err}");
        }
    }
}
