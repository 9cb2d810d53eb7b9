//! `curate ablate`: runs every setting as a normal `curate run` into its own work directory
//! under `OUT/ablate/`, all of them sharing one store of stage results (`runtime.share_dir`),
//! then scores each setting's raw, matched and verified maps with `curate eval`'s code and
//! writes the tables and the plot.

use std::collections::BTreeMap;
use std::collections::btree_map::Entry;
use std::path::{Path, PathBuf};

use super::AppError;
use crate::ablate::{Ablation, Score, Setting, Work};
use crate::args::{AblateRequest, RunRequest, Shard};
use crate::config::Config;
use crate::progress::ProgressMode;
use crate::runner::Selection;
use crate::stages::export::LabelSource;
use crate::summary::RunSummary;
use crate::workdir::WorkDir;

/// Where the settings and the shared store live.
pub fn ablate_dir(out: &Path) -> PathBuf {
    out.join("ablate")
}

fn setting_config(o: &AblateRequest, s: &Setting, share: &Path) -> Result<Config, AppError> {
    let mut sets = s.sets.clone();
    if o.no_verify {
        sets.push("verify.enabled=false".into());
    }
    // TOML basic string: the path with its backslashes and quotes escaped.
    let share = share.display().to_string().replace('\\', "\\\\").replace('"', "\\\"");
    sets.push(format!("runtime.share_dir=\"{share}\""));
    Ok(Config::load(o.config_file.as_deref(), &sets)?)
}

/// The maps a configuration produces, in pipeline order.
fn maps(config: &Config) -> Vec<LabelSource> {
    let mut m = vec![LabelSource::Raw];
    if config.sam3.enabled {
        m.push(LabelSource::Matched);
        if config.verify.enabled {
            m.push(LabelSource::Verified);
        }
        if config.consensus.enabled {
            m.push(LabelSource::Consensus);
        }
    }
    m
}

/// Runs every setting, scores each, writes the tables and the plot; the exit code is the
/// worst of the runs' (a signal's at once).
pub(super) fn ablate(o: &AblateRequest) -> Result<u8, AppError> {
    let settings = crate::ablate::settings(o.grids.as_deref(), &o.sets)
        .map_err(|e| AppError::Usage(e.to_string()))?;
    let root = ablate_dir(&o.out);
    let share = root.join("shared");
    // Every setting's configuration first: a bad key stops the ablation before any run.
    let configs: Vec<Config> =
        settings.iter().map(|s| setting_config(o, s, &share)).collect::<Result<_, _>>()?;
    let vocab =
        crate::vocab::Vocabulary::load(&configs[0].vocabulary.classes).map_err(AppError::Usage)?;
    // The class space and subset too: a typo in --classes is found now, not after hours.
    crate::eval::gt::ClassSpace::load(&o.truth.dataset, &vocab, o.truth.gt_classes.as_deref())?;
    let mut work: BTreeMap<String, Work> = BTreeMap::new();
    let mut code = 0u8;
    for (i, (s, config)) in settings.iter().zip(&configs).enumerate() {
        if !o.quiet {
            crate::say!(
                "── setting {} ({}/{}): {}",
                s.name,
                i + 1,
                settings.len(),
                s.sets.join(" ")
            );
        }
        match run_setting(o, &root.join(&s.name), config, work.entry(s.name.clone()))? {
            0 => {}
            // Stopped by a signal: what finished is kept; the next `ablate` goes on.
            rc @ (130 | 143) => return Ok(rc),
            n => {
                crate::say!(
                    "setting {}: the run ended with exit code {n}; its figures count the finished items",
                    s.name
                );
                code = code.max(n);
            }
        }
    }
    let mut scores = Vec::new();
    for (s, config) in settings.iter().zip(&configs) {
        for map in maps(config) {
            let opts = o.truth.eval_options(root.join(&s.name), Some(map), vocab.clone());
            let r = crate::eval::evaluate(&opts, config)?;
            scores.push(Score {
                setting: s.name.clone(),
                stage: map.to_string(),
                miou: r.miou,
                macc: r.macc,
                images: r.images,
                verifier: (map == LabelSource::Verified).then_some(r.verifier).flatten(),
                consistency: r.multi_view.as_ref().and_then(|m| m.consistency),
                miou_3d: r.multi_view.as_ref().map(|m| m.miou_3d),
            });
        }
    }
    let result = Ablation {
        dataset: o.truth.dataset.clone(),
        classes: o.truth.classes.clone(),
        settings,
        scores,
        work,
        paper: crate::ablate::paper_figures(&o.truth.dataset),
    };
    write_results(o, &root, &result)?;
    Ok(code)
}

/// Runs one setting as a plain `curate run` into `dir`; what this run ran and reused goes
/// into its entry (only when the run got as far as its record).
fn run_setting(
    o: &AblateRequest,
    dir: &Path,
    config: &Config,
    entry: Entry<'_, String, Work>,
) -> Result<u8, AppError> {
    let req = RunRequest {
        input: o.input.clone(),
        out: dir.to_path_buf(),
        config: config.clone(),
        selection: Selection::default(),
        shard: Shard::ALL,
        shard_origin: None,
        filter: None,
        limit: None,
        dataset: None,
        jobs: crate::args::effective_jobs(o.jobs, config),
        progress: if o.quiet { ProgressMode::Quiet } else { ProgressMode::Auto },
        quiet: o.quiet,
        check: crate::freshness::Check::Sizes,
    };
    let started = crate::timefmt::now_unix_ms();
    let rc = super::run::run(req)?;
    if let Some(r) = WorkDir::new(dir).latest_run::<RunSummary>()
        && r.started >= crate::timefmt::iso_utc(started)
    {
        let w = entry.or_default();
        for (stage, t) in &r.totals {
            w.ran.insert(stage.name().to_string(), t.ran);
            w.reused.insert(stage.name().to_string(), t.reused);
        }
    }
    Ok(rc)
}

/// OUT/ablate/ablation.{md,json,png}, and the table (or the JSON) on stdout.
fn write_results(o: &AblateRequest, root: &Path, result: &Ablation) -> Result<(), AppError> {
    let md = crate::ablate::markdown(result);
    let json = serde_json::to_vec_pretty(result)
        .map_err(|e| AppError::fatal("serialising the ablation", e))?;
    let write = |name: &str, bytes: &[u8]| {
        let path = root.join(name);
        crate::store::write_atomic(&path, bytes)
            .map_err(|e| AppError::fatal(format!("writing {}", path.display()), e))
    };
    write("ablation.md", md.as_bytes())?;
    write("ablation.json", &json)?;
    let png = root.join("ablation.png");
    let with_text =
        crate::ablate::plot(result, &png).map_err(|e| AppError::Usage(e.to_string()))?;
    if o.json {
        super::print_json(result)?;
    } else {
        super::out(format_args!("{}", md.trim_end()));
    }
    if !o.quiet {
        crate::say!(
            "wrote {} (tables), {} and {}{}",
            root.join("ablation.md").display(),
            root.join("ablation.json").display(),
            png.display(),
            if with_text { "" } else { " (no system font found: drawn without text)" }
        );
    }
    Ok(())
}
