//! Command implementations: each turns its validated request ([`crate::args::Request`])
//! into work and an exit code, one module per command.

mod ablate;
mod audit;
mod datasets;
mod eval;
mod models;
mod pack;
mod project;
mod review;
mod run;
mod status;
mod synth;

use crate::args::{ArgsError, Request};
use crate::cli::Cli;
use crate::stages::LoadError;

/// An error that ends a command, with its exit code.
#[derive(Debug, thiserror::Error)]
pub enum AppError {
    /// Arguments or configuration: nothing ran (exit 1).
    #[error(transparent)]
    Args(#[from] ArgsError),
    /// The input folder (exit 1; 2 when it cannot be read).
    #[error(transparent)]
    Datasets(#[from] crate::datasets::DatasetError),
    /// A stage could not be loaded: a graph that does not fit is exit 1, a missing model or
    /// server exit 2.
    #[error(transparent)]
    Load(#[from] LoadError),
    /// `eval` (exit 1).
    #[error(transparent)]
    Eval(#[from] crate::eval::EvalError),
    /// `audit` (exit 1).
    #[error(transparent)]
    Audit(#[from] crate::audit::AuditError),
    /// `review` (exit 1; nothing was written).
    #[error(transparent)]
    Review(#[from] crate::review::ReviewError),
    /// `pack` (exit 1 for the request, 2 for a failed write).
    #[error(transparent)]
    Pack(#[from] crate::pack::PackError),
    /// Another usage problem, said in words (exit 1).
    #[error("{0}")]
    Usage(String),
    /// A fatal runtime error (exit 2).
    #[error("{what}")]
    Fatal {
        /// What failed.
        what: String,
        /// Why.
        #[source]
        source: Option<Box<dyn std::error::Error + Send + Sync>>,
    },
}

impl AppError {
    /// The process exit code.
    pub fn exit_code(&self) -> u8 {
        match self {
            AppError::Load(e) => e.exit_code(),
            AppError::Datasets(e) => e.exit_code(),
            AppError::Pack(e) => e.exit_code(),
            AppError::Fatal { .. } => 2,
            _ => 1,
        }
    }

    fn fatal(
        what: impl Into<String>,
        source: impl std::error::Error + Send + Sync + 'static,
    ) -> Self {
        AppError::Fatal { what: what.into(), source: Some(Box::new(source)) }
    }
}

impl From<crate::config::ConfigError> for AppError {
    fn from(e: crate::config::ConfigError) -> Self {
        AppError::Args(ArgsError::Config(e))
    }
}

/// Prints a line to stdout; false when stdout is closed (`curate … | head -1`), so a
/// command can stop quietly.
pub(crate) fn out(line: std::fmt::Arguments<'_>) -> bool {
    use std::io::Write;
    let mut stdout = std::io::stdout().lock();
    stdout.write_fmt(line).and_then(|()| stdout.write_all(b"\n")).is_ok()
}

/// Prints pretty JSON to stdout.
pub(crate) fn print_json<T: serde::Serialize>(value: &T) -> Result<(), AppError> {
    let text = serde_json::to_string_pretty(value)
        .map_err(|e| AppError::fatal("serialising the output", e))?;
    out(format_args!("{text}"));
    Ok(())
}

/// The binary's whole work: parses the command line, runs the command, and turns the
/// outcome into the exit code (`--help` and `--version` are successes, every other parse
/// error is a usage error, 1; a failed command prints each cause once).
pub fn entry() -> std::process::ExitCode {
    use clap::Parser as _;
    use std::process::ExitCode;
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let code = if e.use_stderr() { 1 } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    match main(cli) {
        Ok(code) => ExitCode::from(code),
        Err(err) => {
            // Each cause once: most messages already carry their source's text.
            crate::say!("error: {}", crate::stages::error_chain(&err));
            ExitCode::from(err.exit_code())
        }
    }
}

/// Runs a parsed command line; returns the exit code.
pub(crate) fn main(cli: Cli) -> Result<u8, AppError> {
    let env = |k: &str| std::env::var(k).ok();
    match Request::new(cli, env)? {
        Request::Run(req) => run::run(req),
        Request::Project(req) => project::explain(&req),
        Request::Status(req) => status::status(&req),
        Request::Datasets(req) => datasets::datasets(&req),
        Request::Audit(req) => audit::audit(&req),
        Request::Eval(req) => eval::eval(&req),
        Request::Ablate(req) => ablate::ablate(&req),
        Request::ReviewApply(req) => review::apply(&req),
        Request::ReviewImport(req) => review::import(&req),
        Request::Pack(req) => pack::pack(&req),
        Request::Inspect(req) => models::inspect(&req),
        Request::Synth(req) => synth::synth(&req),
    }
}
