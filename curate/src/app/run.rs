//! `curate run` and `curate stage`: select the items, take the shard's lock, triage, load
//! what has work, run, write the labels' manifest and the run record, report.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};

use super::AppError;
use crate::args::RunRequest;
use crate::datasets::{Record, Skipped, discover};
use crate::freshness::ItemStates;
use crate::pipeline::plan_with;
use crate::runner::{AbortFlag, RunCtx, Triage, shard_of};
use crate::stages::StageId;
use crate::summary::RunSummary;
use crate::workdir::{WorkDir, read_item};

/// Selects records by filter, shard and limit, in discovery order.
fn select(records: Vec<Record>, req: &RunRequest) -> Vec<Record> {
    let shard = req.shard;
    let mut out: Vec<Record> = records
        .into_iter()
        .filter(|r| req.filter.as_ref().is_none_or(|f| f.is_match(r.key().as_path())))
        .filter(|r| {
            shard.count <= 1
                || shard_of(r, shard.count, req.config.consensus.enabled) == shard.index
        })
        .collect();
    if let Some(n) = req.limit {
        out.truncate(n);
    }
    out
}

/// What the triage found: the records with work (by index) and those already done.
struct Sorted {
    todo: Vec<usize>,
    done: Vec<usize>,
    needed: BTreeSet<StageId>,
}

fn sort(triage: &[Triage]) -> Sorted {
    let needed = triage.iter().flat_map(|t| t.needs_loading()).collect();
    let (todo, done) = (0..triage.len()).partition(|&i| !triage[i].work.is_empty());
    Sorted { todo, done, needed }
}

/// The selected records of a run, and the input files discovery skipped.
type Items = (Vec<Record>, Vec<Skipped>);

/// This run's items: discovered (the skipped inputs said), then selected; `None` when a
/// shard of more array tasks than items has nothing to do, which is not an error.
fn items(req: &RunRequest) -> Result<Option<Items>, AppError> {
    let disc = discover(&req.input, req.dataset.as_deref())?;
    let skipped_inputs = disc.skipped;
    if !req.quiet && !skipped_inputs.is_empty() {
        let first: Vec<String> = skipped_inputs
            .iter()
            .take(3)
            .map(|s| format!("{} ({})", s.path.display(), s.reason))
            .collect();
        crate::say!(
            "skipped {} input file(s){}: {}{}",
            skipped_inputs.len(),
            if skipped_inputs.len() > 3 { ", e.g." } else { "" },
            first.join("; "),
            if skipped_inputs.len() > 3 { " (all in the run record)" } else { "" }
        );
    }
    let records = select(disc.records, req);
    if records.is_empty() {
        if req.shard.count > 1 && req.filter.is_none() && req.limit.is_none() {
            // More array tasks than items: an empty shard is not an error.
            if !req.quiet {
                crate::say!(
                    "shard {} of {} has no items; nothing to do",
                    req.shard,
                    req.input.display()
                );
            }
            return Ok(None);
        }
        return Err(AppError::Usage(format!(
            "no items left under {} after --filter/--shard/--limit",
            req.input.display()
        )));
    }
    Ok(Some((records, skipped_inputs)))
}

/// Runs the pipeline over the selected items, then writes the labels' manifest and the
/// run record; the exit code says how it went.
pub(super) fn run(req: RunRequest) -> Result<u8, AppError> {
    if let (Some(origin), false) = (req.shard_origin, req.quiet) {
        crate::say!("shard {} (from {origin})", req.shard);
    }
    let Some((records, skipped_inputs)) = items(&req)? else {
        return Ok(0);
    };
    let work = WorkDir::new(&req.out);
    // One process per shard: a second one on the same shard is refused before any work.
    let _lock = crate::lock::acquire(&req.out, req.shard.index, req.shard.count)
        .map_err(AppError::Usage)?;
    // From here a signal ends the run in order (see `signals`), releasing the lock.
    let stop = crate::signals::watch(Some(_lock.path().to_path_buf()))
        .map_err(|e| AppError::fatal("installing the signal handlers", e))?;
    let config = &req.config;
    let config_toml = config.to_toml()?;
    work.begin_run(&config_toml).map_err(|e| AppError::fatal("starting the run", e))?;
    // Fingerprints first; models are loaded below for the stages that have work.
    // One plan for the run: the class list loaded and the specs built once, the stages with
    // work loaded into it after the triage.
    let vocab = crate::pipeline::vocabulary(config)?;
    let stages = plan_with(config, &vocab, &work)?;
    if let Some(only) = req.selection.only
        && !stages.iter().any(|s| s.id() == only)
    {
        return Err(AppError::Usage(format!("stage `{only}` is disabled by the configuration")));
    }
    let mut ctx = RunCtx {
        config,
        work: work.clone(),
        stages,
        selection: req.selection,
        progress: req.progress,
        jobs: req.jobs,
        check: req.check,
        share: (!config.runtime.share_dir.as_os_str().is_empty())
            .then(|| crate::share::Share::new(&config.runtime.share_dir)),
    };
    let started_ms = crate::timefmt::now_unix_ms();
    let mut triage = crate::runner::triage(&ctx, &records);
    crate::runner::widen_to_scenes(&ctx, &records, &mut triage);
    let sorted = sort(&triage);
    if !sorted.needed.is_empty() {
        // Every model (and the VLM server) a stage with work needs, checked before any work.
        crate::pipeline::load(&mut ctx.stages, &sorted.needed, config, &work)?;
    }
    let todo_records: Vec<Record> = sorted.todo.iter().map(|&i| records[i].clone()).collect();
    let mut summary = RunSummary {
        tool_version: crate::store::TOOL_VERSION.into(),
        started: crate::timefmt::iso_utc(started_ms),
        input: req.input.clone(),
        args: std::env::args().collect(),
        config: config_toml,
        items: records.len(),
        skipped_inputs,
        shard: [req.shard.index, req.shard.count],
        stages: ctx.selected(),
        ..Default::default()
    };
    if !req.quiet {
        announce(&summary, &sorted);
    }
    let abort = AbortFlag::default();
    let ran = crate::runner::run(&ctx, &todo_records, &mut summary, &abort, &stop);
    summary.already_done = sorted.done.len();
    let mut fresh: Vec<Option<BTreeMap<StageId, String>>> = vec![None; records.len()];
    for (&i, f) in sorted.todo.iter().zip(ran) {
        fresh[i] = f;
    }
    for &i in &sorted.done {
        for id in ctx.selected() {
            summary.totals.entry(id).or_default().skipped += 1;
        }
        fresh[i] = Some(std::mem::take(&mut triage[i].fresh));
    }
    if summary.stages.contains(&StageId::Consensus) {
        scene_points(&ctx, &records, &fresh);
    }
    if summary.stages.contains(&StageId::Export)
        && let Err(e) = finalize_labels(&ctx, &vocab, &mut summary, &records, &fresh)
    {
        // The first error stays the one reported: after a fatal stop (a full disk, say)
        // the manifest write usually fails too, and that says nothing new.
        let e = crate::stages::error_chain(&e);
        summary.fatal.get_or_insert(e);
    }
    Ok(finish(&work, &summary, started_ms, req.quiet, &stop))
}

/// Writes the labelled point cloud of every scene of this run whose panoramas — all of the
/// scene's in the work directory, not only this run's — have a fresh consensus
/// (`stages::consensus::points`); a scene that fails is a warning, its labels are not touched.
fn scene_points(ctx: &RunCtx<'_>, records: &[Record], fresh: &[Option<BTreeMap<StageId, String>>]) {
    use rayon::prelude::*;
    let mine: HashMap<PathBuf, (&Record, Option<&String>)> = records
        .iter()
        .zip(fresh)
        .map(|(r, f)| {
            let fp = f.as_ref().and_then(|f| f.get(&StageId::Consensus));
            (ctx.work.item_dir(&r.key()), (r, fp))
        })
        .collect();
    let scenes: std::collections::BTreeSet<PathBuf> =
        mine.keys().filter_map(|d| d.parent().map(Path::to_path_buf)).collect();
    let c = &ctx.config.consensus;
    let results: Vec<Option<String>> = scenes
        .into_par_iter()
        .map(|scene| {
            let mut members: Vec<(Record, PathBuf, String)> = Vec::new();
            for dir in crate::workdir::scene_dirs(&scene) {
                let (record, fp) = match mine.get(&dir) {
                    Some((r, fp)) => ((*r).clone(), fp.cloned()),
                    None => {
                        let record = read_item(&dir)?;
                        let states = ItemStates::evaluate(&ctx.stages, &ctx.work, record);
                        let fp = states.fresh().remove(&StageId::Consensus);
                        (states.record, fp)
                    }
                };
                // A panorama of the scene without a fresh consensus: the cloud waits.
                members.push((record, dir, fp?));
            }
            let fps: Vec<&String> = members.iter().map(|m| &m.2).collect();
            let stamp = crate::stages::consensus::points::scene_stamp(
                &fps,
                c.voxel_m,
                ctx.config.erp.width,
            );
            let items: Vec<(&Record, PathBuf)> =
                members.iter().map(|(r, d, _)| (r, d.clone())).collect();
            crate::stages::consensus::points::write_scene(
                ctx.work.root(),
                &items,
                ctx.config.erp.width,
                c.voxel_m,
                &stamp,
            )
            .err()
            .map(|e| format!("{}: the scene's point cloud was not written: {e}", scene.display()))
        })
        .collect();
    for warning in results.into_iter().flatten() {
        crate::say!("warning: {warning}");
    }
}

/// What this run is about to do.
fn announce(summary: &RunSummary, sorted: &Sorted) {
    let names: Vec<&str> = summary.stages.iter().map(|s| s.name()).collect();
    crate::say!(
        "curate {}: {} item(s), stages: {}",
        crate::store::TOOL_VERSION,
        summary.items,
        names.join(" → ")
    );
    if !sorted.done.is_empty() {
        crate::say!("{} item(s) already done, {} to process", sorted.done.len(), sorted.todo.len());
    }
}

/// Writes the run record, prints the totals and works out the exit code (a signal's, when
/// one cut the run short).
fn finish(
    work: &WorkDir,
    summary: &RunSummary,
    started_ms: u64,
    quiet: bool,
    stop: &crate::signals::Stop,
) -> u8 {
    let name = summary.record_name(started_ms);
    let record = match work.write_run_record(&name, summary, &summary.config) {
        Ok(p) => Some(p),
        Err(e) => {
            crate::say!("warning: the run record could not be written: {e}");
            None
        }
    };
    // `--quiet` means no progress and no totals, never silence about what failed.
    print_summary(summary, record.as_deref(), quiet);
    if let (Some(code), Some(sig)) = (stop.exit_code(), stop.signal()) {
        // The exit says what happened: a signal that came when every item had finished
        // cut nothing short.
        if summary.totals.values().any(|t| t.aborted > 0) {
            crate::say!("stopped by {sig}: finished items are kept; run the same command to go on");
            return code;
        }
        crate::say!("{sig} received after every item had finished: nothing was cut short");
    }
    summary.exit_code()
}

/// Rewrites `labels/classes.json` and `labels/manifest.jsonl` over every item of the work
/// directory whose export is fresh under this configuration (not only this run's items, so
/// filtered and sharded runs add up). This run's items are not evaluated again: `fresh`
/// holds what the run found (per record, `None` where it cannot tell).
fn finalize_labels(
    ctx: &RunCtx<'_>,
    vocab: &crate::vocab::Vocabulary,
    summary: &mut RunSummary,
    records: &[Record],
    fresh: &[Option<BTreeMap<StageId, String>>],
) -> Result<(), AppError> {
    use rayon::prelude::*;
    let mine: HashMap<PathBuf, (&Record, &BTreeMap<StageId, String>)> = records
        .iter()
        .zip(fresh)
        .filter_map(|(r, f)| f.as_ref().map(|f| (ctx.work.item_dir(&r.key()), (r, f))))
        .collect();
    // Items whose export is fresh go into the manifest; the others (a stale or failed
    // export, an earlier configuration) must leave no label file behind that a loader
    // globbing `labels/` would pick up.
    let all: Vec<(Record, BTreeMap<StageId, String>)> = ctx
        .work
        .item_dirs()
        .par_iter()
        .filter_map(|dir| match mine.get(dir) {
            Some((r, f)) => Some(((*r).clone(), (*f).clone())),
            None => {
                let states = ItemStates::evaluate(&ctx.stages, &ctx.work, read_item(dir)?);
                let fps = states.fresh();
                Some((states.record, fps))
            }
        })
        .collect();
    let (items, stale): (Vec<_>, Vec<_>) =
        all.into_iter().partition(|(_, fps)| fps.contains_key(&StageId::Export));
    let items: Vec<(Record, BTreeMap<String, String>)> = items
        .into_iter()
        .map(|(r, fps)| (r, fps.into_iter().map(|(id, fp)| (id.name().to_string(), fp)).collect()))
        .collect();
    let written = crate::lock::with_manifest_lock(ctx.work.root(), || {
        let n = crate::stages::export::write_manifest(&ctx.work, vocab, &items)?;
        // Items another running shard owns may be exported right now: theirs to sweep.
        let others = crate::lock::others_running(ctx.work.root());
        let owned_elsewhere = |r: &Record| {
            others.iter().any(|&(i, count)| shard_of(r, count, ctx.config.consensus.enabled) == i)
        };
        for (record, _) in stale.iter().filter(|(r, _)| !owned_elsewhere(r)) {
            crate::stages::export::remove_labels(&ctx.work, record);
        }
        Ok::<_, crate::stages::export::ManifestError>(n)
    })
    .map_err(AppError::Usage)?;
    let n = written.map_err(|e| AppError::fatal("writing labels/manifest.jsonl", e))?;
    let export = summary.totals.entry(StageId::Export).or_default();
    export.stats.insert("manifest_lines".into(), n as f64);
    Ok(())
}

fn print_summary(summary: &RunSummary, record: Option<&Path>, quiet: bool) {
    let mut err = std::io::stderr().lock();
    // Not a failure, but never hidden either: an item with nothing to train on.
    for u in summary.unlabelled.iter().take(10) {
        let _ = writeln!(err, "{}", u.warning());
    }
    if summary.unlabelled.len() > 10 {
        let _ = writeln!(
            err,
            "warning: … and {} more item(s) with no label (see the run record)",
            summary.unlabelled.len() - 10
        );
    }
    let failed = !summary.failures.is_empty() || summary.fatal.is_some();
    if quiet && !failed {
        return;
    }
    for (stage, t) in summary.totals.iter().filter(|_| !quiet) {
        let _ = writeln!(
            err,
            "  {:<8} ran {:>5}  fresh {:>5}  failed {:>4}  blocked {:>4}{}",
            stage.name(),
            t.ran,
            t.skipped,
            t.failed,
            t.blocked,
            if t.aborted > 0 { format!("  not reached {}", t.aborted) } else { String::new() }
        );
    }
    if let Some(t) = summary.totals.get(&StageId::Verify).filter(|_| !quiet) {
        let n = |k: &str| t.stats.get(k).copied().unwrap_or(0.0) as u64;
        if n("shared") > 0 {
            let _ = writeln!(
                err,
                "verify: {} question(s) asked, {} answered from the cache, {} mask(s) took the \
                 verdict of the same object in another panorama (requests saved)",
                n("asked"),
                n("cached"),
                n("shared")
            );
        }
    }
    if !summary.unlabelled.is_empty() && !quiet {
        let n = |k| summary.unlabelled_counts.get(&k).copied().unwrap_or(0);
        let _ = writeln!(
            err,
            "{} item(s) have no label at all: {} with no SAM3 mask, {} with masks but no labelled pixel",
            summary.unlabelled.len(),
            n(crate::summary::Unlabelled::NoMask),
            n(crate::summary::Unlabelled::NoLabel)
        );
    }
    if !summary.repaired.is_empty() && !quiet {
        let _ = writeln!(
            err,
            "{} damaged stage result(s) found (rebuilt, or marked for the next run):",
            summary.repaired.len()
        );
        for r in summary.repaired.iter().take(10) {
            let _ = writeln!(err, "  {} [{}]: {}", r.item, r.stage, r.what);
        }
        if summary.repaired.len() > 10 {
            let _ =
                writeln!(err, "  … and {} more (see the run record)", summary.repaired.len() - 10);
        }
    }
    if !summary.failures.is_empty() {
        let _ = writeln!(err, "{} item(s) failed:", summary.failures.len());
        for f in &summary.failures {
            let _ = writeln!(err, "  {} [{}]: {}", f.item, f.stage, f.error);
        }
    }
    if let Some(fatal) = &summary.fatal {
        let _ = writeln!(err, "stopped: {fatal}");
    }
    if let Some(record) = record {
        let _ = writeln!(err, "run record: {}", record.display());
    }
}
