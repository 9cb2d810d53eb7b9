//! `run` and `stage`, validated: the configuration with `--no-sam3`/`--no-verify` applied,
//! the shard from the flag or the scheduler, the filter compiled, the threads resolved.

use std::path::PathBuf;

use super::{ArgsError, Shard, effective_jobs, load_config};
use crate::cli::RunArgs;
use crate::config::Config;
use crate::progress::ProgressMode;
use crate::runner::Selection;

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
            input: args.source.input.clone(),
            out: args.out.clone(),
            config,
            selection,
            shard,
            shard_origin,
            filter,
            limit: args.limit,
            dataset: args.source.dataset.clone(),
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
