//! Validated arguments: what clap parsed, checked and resolved (configuration loaded,
//! globs compiled, shard taken from the command line or the scheduler's environment)
//! before any command does work. The commands in [`crate::app`] see only these.

use std::path::PathBuf;

pub use crate::cli::Shard;
use crate::cli::{ConfigArgs, RunArgs};
use crate::config::Config;
use crate::progress::ProgressMode;
use crate::runner::Selection;
use crate::workdir::WorkDir;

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

/// `run` and `stage`, validated.
#[derive(Debug)]
pub struct RunRequest {
    /// `--input`.
    pub input: PathBuf,
    /// `--out`.
    pub out: PathBuf,
    /// The effective configuration.
    pub config: Config,
    /// `--from`, `--only`, `--force`.
    pub selection: Selection,
    /// The shard, and where it came from when not `--shard`.
    pub shard: Shard,
    /// Where the shard came from, when it was the environment's.
    pub shard_origin: Option<&'static str>,
    /// `--filter`, compiled.
    pub filter: Option<globset::GlobMatcher>,
    /// `--limit`.
    pub limit: Option<usize>,
    /// `--dataset`.
    pub dataset: Option<String>,
    /// Item threads (`--jobs`, else `runtime.jobs`, else the CPUs).
    pub jobs: usize,
    /// Progress display.
    pub progress: ProgressMode,
    /// `--quiet`.
    pub quiet: bool,
    /// `--verify-artifacts`: hashes, not only sizes.
    pub check: crate::freshness::Check,
}

impl RunRequest {
    /// Validates `args`; `env` reads the scheduler's variables (Slurm, Kubernetes).
    pub fn new(
        args: &RunArgs,
        selection: Selection,
        env: impl Fn(&str) -> Option<String>,
    ) -> Result<Self, ArgsError> {
        let mut extra: Vec<String> = Vec::new();
        if args.no_sam3 {
            extra.push("sam3.enabled=false".into());
        }
        if args.no_verify {
            extra.push("verify.enabled=false".into());
        }
        let config = load_config(&args.config, &extra)?;
        let (shard, shard_origin) = match args.shard {
            Some(s) => (s, None),
            None => match crate::lock::shard_from_env(env).map_err(ArgsError::Shard)? {
                Some((index, count, from)) => (Shard { index, count }, Some(from)),
                None => (Shard::ALL, None),
            },
        };
        let filter = match &args.filter {
            Some(g) => Some(
                globset::Glob::new(g)
                    .map_err(|source| ArgsError::Filter { glob: g.clone(), source })?
                    .compile_matcher(),
            ),
            None => None,
        };
        let jobs = effective_jobs(args.jobs, &config);
        let progress = if args.quiet {
            ProgressMode::Quiet
        } else if args.log {
            ProgressMode::Log
        } else {
            ProgressMode::Auto
        };
        Ok(Self {
            input: args.input.clone(),
            out: args.out.clone(),
            config,
            selection,
            shard,
            shard_origin,
            filter,
            limit: args.limit,
            dataset: args.dataset.clone(),
            jobs,
            progress,
            quiet: args.quiet,
            check: if args.verify_artifacts {
                crate::freshness::Check::Hashes
            } else {
                crate::freshness::Check::Sizes
            },
        })
    }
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
