//! Command implementations: each turns validated arguments into work and an exit code.

mod ablate;
mod explain;
mod models;
mod run;
mod status;

use crate::args::{ArgsError, RunRequest, load_config, work_config};
use crate::cli::{Cli, Command, ModelsCommand};
use crate::runner::Selection;
use crate::stages::LoadError;
use crate::workdir::WorkDir;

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

/// Runs a parsed command line; returns the exit code.
pub fn main(cli: Cli) -> Result<u8, AppError> {
    let env = |k: &str| std::env::var(k).ok();
    match cli.command {
        Command::Run { args, from, only } => {
            let selection = Selection { from, only, force: args.force };
            run::run(RunRequest::new(&args, selection, env)?)
        }
        Command::Stage { stage, args } => {
            let selection = Selection { from: None, only: Some(stage), force: args.force };
            run::run(RunRequest::new(&args, selection, env)?)
        }
        Command::Project { config, json, .. } => {
            explain::explain(&load_config(&config, &[])?, json)
        }
        Command::Status { out, config, items, deep, json } => {
            status::status(&out, &config, items, deep, json)
        }
        Command::Datasets { input, dataset, json } => {
            explain::datasets(&input, dataset.as_deref(), json)
        }
        Command::Audit { out: dir, html, gt, dataset, gt_classes, config, json } => {
            let cfg = work_config(&WorkDir::new(&dir), &config)?;
            let gt = match (gt, dataset) {
                (Some(dir), Some(dataset)) => {
                    Some(crate::audit::GtOptions { dir, dataset, classes: gt_classes })
                }
                _ => None,
            };
            if json {
                print_json(&crate::audit::collect(&dir, &cfg, gt.as_ref())?)?;
            } else {
                let (page, report) = crate::audit::write(&dir, &cfg, gt.as_ref(), html.as_deref())?;
                crate::say!(
                    "wrote {} ({} removed, {} unparsed, {} failed of {} verified masks; {} unlabelled; {} panorama pages)",
                    page.display(),
                    report.removed,
                    report.unparsed,
                    report.failed,
                    report.kept + report.removed + report.failed,
                    report.unlabelled,
                    report.panorama_pages
                );
            }
            Ok(0)
        }
        Command::Eval { out: dir, gt, dataset, classes, stage, gt_classes, config, json } => {
            let cfg = work_config(&WorkDir::new(&dir), &config)?;
            let vocab =
                crate::vocab::Vocabulary::load(&cfg.vocabulary.classes).map_err(AppError::Usage)?;
            let opts = crate::eval::EvalOptions {
                out: dir,
                gt,
                dataset,
                classes,
                stage,
                gt_classes,
                vocab,
            };
            let report = crate::eval::evaluate(&opts, &cfg)?;
            if json {
                print_json(&report)?;
            } else {
                out(format_args!("{}", crate::eval::table(&report).trim_end()));
            }
            Ok(0)
        }
        Command::Ablate(args) => ablate::ablate(args),
        Command::Review { action } => match action {
            crate::cli::ReviewCommand::Apply { file, to } => {
                let crate::cli::ReviewTarget { out: dir, who, why, config } = to;
                let cfg = work_config(&WorkDir::new(&dir), &config)?;
                let a = crate::review::apply(&file, &dir, &cfg, who.as_deref(), why.as_deref())?;
                let actions: Vec<String> =
                    a.by_action.iter().map(|(k, v)| format!("{v} {k}")).collect();
                crate::say!(
                    "recorded {} decision(s) ({}) in {}; {} panorama(s) changed: `curate run` re-exports them",
                    a.decisions,
                    actions.join(", "),
                    dir.join("overrides.jsonl").display(),
                    a.items
                );
                Ok(0)
            }
            crate::cli::ReviewCommand::Import { format, dir, to, json } => {
                let crate::cli::ReviewTarget { out, who, why, config } = to;
                let work = WorkDir::new(&out);
                let cfg = work_config(&work, &config)?;
                let note = std::path::absolute(&dir).unwrap_or_else(|_| dir.clone());
                let note = note.display().to_string();
                let by = crate::pack::import::ImportBy {
                    source: Some(&note),
                    who: who.as_deref(),
                    why: why.as_deref(),
                };
                let label_studio = format == "label-studio";
                let r = if label_studio {
                    crate::pack::labelstudio::import(&work, &cfg, &dir, &by)?
                } else {
                    crate::pack::voc::import(&work, &cfg, &dir, &by)?
                };
                if json {
                    print_json(&r)?;
                } else if label_studio {
                    crate::say!(
                        "read {} annotated task(s) from {} ({} without annotation left alone): {} pixel(s) differ from curate's labels; {} panorama(s) changed: `curate run` re-exports them",
                        r.files,
                        dir.display(),
                        r.unannotated.unwrap_or(0),
                        r.pixels,
                        r.items_changed
                    );
                } else {
                    crate::say!(
                        "read {} mask(s) from {}: {} pixel(s) differ from curate's labels; {} panorama(s) changed: `curate run` re-exports them",
                        r.files,
                        dir.join("SegmentationClass").display(),
                        r.pixels,
                        r.items_changed
                    );
                }
                if !r.unmatched.is_empty() {
                    crate::say!(
                        "{} file(s) name no item of {} and were left alone, e.g. {}",
                        r.unmatched.len(),
                        out.display(),
                        r.unmatched[0]
                    );
                }
                Ok(0)
            }
        },
        Command::Pack { out: dir, options, config, json } => {
            let opts = crate::pack::PackOptions::from(options);
            let work = WorkDir::new(&dir);
            let cfg = work_config(&work, &config)?;
            let report = crate::pack::pack(&work, &cfg, &opts)?;
            if json {
                print_json(&report)?;
            } else {
                let n = |m: &std::collections::BTreeMap<&str, usize>, k: &str| {
                    m.get(k).copied().unwrap_or(0)
                };
                let left: usize = report.left_out.values().sum();
                crate::say!(
                    "wrote {} ({}, {} labels): train {} panoramas / {} scenes, val {} / {}{}",
                    report.to.display(),
                    opts.format.name(),
                    report.label_source,
                    n(&report.items, "train"),
                    n(&report.scenes, "train"),
                    n(&report.items, "val"),
                    n(&report.scenes, "val"),
                    if left == 0 {
                        String::new()
                    } else {
                        let why: Vec<String> =
                            report.left_out.iter().map(|(k, c)| format!("{c} × {k}")).collect();
                        format!("; left out {left} (map not fresh: {})", why.join(", "))
                    }
                );
                if !report.shards.is_empty() {
                    let list: Vec<String> =
                        report.shards.iter().map(|(k, n)| format!("{k} {n}")).collect();
                    crate::say!("parquet shards: {}", list.join(", "));
                }
                if let Some(note) = &report.confirm {
                    crate::say!("{note}");
                }
            }
            Ok(0)
        }
        Command::Models { command: ModelsCommand::Inspect { file, config, json } } => {
            models::inspect(&file, &load_config(&config, &[])?, json)
        }
        Command::Synth { out, scenes, panos, width, seed, format, layout } => {
            let layout = match layout.as_str() {
                "realsee3d" => crate::synth::SynthLayout::Realsee3d,
                _ => crate::synth::SynthLayout::Curate,
            };
            let opts = crate::synth::SynthOptions { scenes, panos, width, seed, format, layout };
            let n = crate::synth::write_dataset(&out, &opts).map_err(|e| match e {
                // A bad option is a usage error (exit 1), a failed write a runtime one.
                crate::synth::SynthError::Option(m) => AppError::Usage(m),
                e => AppError::fatal(format!("writing {}", out.display()), e),
            })?;
            crate::say!("wrote {n} panoramas ({scenes} scenes) to {}", out.display());
            Ok(0)
        }
    }
}
