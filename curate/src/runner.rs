//! The stage runner: the triage before anything is loaded, then every item through the
//! planned stages on the pipelined pool, each stage decided by [`freshness::decide`], its
//! artifacts written through a [`StageWriter`], failures recorded, totals summed into the
//! run summary.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, OnceLock};
use std::time::Instant;

use crate::config::Config;
use crate::datasets::{ItemKey, Record};
use crate::freshness::{self, Decision, Inputs, Why};
use crate::pipeline::Planned;
use crate::progress::{Progress, ProgressMode};
use crate::stages::{ItemCtx, StageError, StageId, Stats};
use crate::store::{StageRecord, StageStatus, StageWriter, Timings, write_atomic};
use crate::summary::{Failure, Repair, RunSummary, StageOutcome, Unlabelled, UnlabelledItem};
use crate::timefmt::now_unix_ms;
use crate::workdir::{ITEM_RECORD, SOURCE_RECORD, WorkDir, read_item, source_hash};

/// Which stages a run touches and which it forces.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Selection {
    /// `--from STAGE`: run this stage and all later ones even if fresh.
    pub from: Option<StageId>,
    /// `--only STAGE` / `curate stage STAGE`: run just this stage.
    pub only: Option<StageId>,
    /// `--force`: rerun selected stages even if fresh.
    pub force: bool,
}

impl Selection {
    /// Whether this run may run stage `id`.
    pub fn selected(&self, id: StageId) -> bool {
        self.only.is_none_or(|only| only == id)
    }

    /// Whether stage `id` reruns even when fresh.
    pub fn forced(&self, id: StageId) -> bool {
        self.force || self.from.is_some_and(|from| id >= from)
    }
}

/// Everything a run needs.
pub struct RunCtx<'a> {
    /// The effective config.
    pub config: &'a Config,
    /// The work directory.
    pub work: WorkDir,
    /// Stages in order.
    pub stages: Vec<Planned>,
    /// `--from` / `--only` / `--force`.
    pub selection: Selection,
    /// Progress display.
    pub progress: ProgressMode,
    /// Threads for items.
    pub jobs: usize,
    /// How closely finished stages' files are checked (`--verify-artifacts`: hashes).
    pub check: freshness::Check,
    /// Stage results shared with other work directories (`runtime.share_dir`).
    pub share: Option<crate::share::Share>,
}

impl RunCtx<'_> {
    /// The stages this run selects, in order.
    pub fn selected(&self) -> Vec<StageId> {
        self.stages.iter().map(Planned::id).filter(|&id| self.selection.selected(id)).collect()
    }
}

/// What a run has to do for one item, found before anything is loaded.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Triage {
    /// Selected stages that are not fresh (or are forced): the item enters the pipeline.
    pub work: BTreeSet<StageId>,
    /// Of those, the ones the shared store has a result for: they need no model.
    pub adopt: BTreeSet<StageId>,
    /// Fingerprints of the item's fresh stages.
    pub fresh: BTreeMap<StageId, String>,
}

impl Triage {
    /// The stages this item needs loaded (their models, their server).
    pub fn needs_loading(&self) -> impl Iterator<Item = StageId> + '_ {
        self.work.difference(&self.adopt).copied()
    }
}

/// Sorts `records` into items with work and items that are already done, in parallel and
/// without models: a rerun loads only the models (and contacts the VLM server only) where
/// some item needs them, and fresh items never enter the pipeline. An item the work
/// directory has never seen is work for every selected stage without hashing its image
/// here (the pipeline does that once).
pub fn triage(ctx: &RunCtx<'_>, records: &[Record]) -> Vec<Triage> {
    use rayon::prelude::*;
    let selected = ctx.selected();
    records
        .par_iter()
        .map(|record| {
            let dir = ctx.work.item_dir(&record.key());
            if let Some(share) = &ctx.share {
                return triage_shared(ctx, share, record, &selected);
            }
            if !dir.join(SOURCE_RECORD).is_file() || read_item(&dir).as_ref() != Some(record) {
                // New, or its record changed (moved dataset, new ground truth): the pipeline
                // rewrites item.json and decides stage by stage.
                return Triage { work: selected.iter().copied().collect(), ..Default::default() };
            }
            let mut t = Triage::default();
            for (id, d) in freshness::evaluate(&ctx.stages, &ctx.work, record, ctx.check) {
                if let Some(fp) = d.fresh_fingerprint() {
                    t.fresh.insert(id, fp.to_string());
                }
                if ctx.selection.selected(id) && (!d.is_fresh() || ctx.selection.forced(id)) {
                    t.work.insert(id);
                }
            }
            t
        })
        .collect()
}

/// The triage with a shared store: every item is decided (a new one too: its image is
/// hashed here), and a stage the store has a result for counts as done for the stages after
/// it, so what can be adopted all along the pipeline needs no model.
fn triage_shared(
    ctx: &RunCtx<'_>,
    share: &crate::share::Share,
    record: &Record,
    selected: &[StageId],
) -> Triage {
    let dir = ctx.work.item_dir(&record.key());
    let mut cached: Option<Result<String, String>> = None;
    let mut source = || {
        cached
            .get_or_insert_with(|| source_hash(&dir, record, false).map_err(|e| e.to_string()))
            .clone()
    };
    let mut t = Triage::default();
    let mut done = BTreeMap::new();
    for planned in &ctx.stages {
        let id = planned.id();
        let d = freshness::decide(planned, &ctx.work, &dir, &mut source, &done, ctx.check);
        let forced = ctx.selection.forced(id);
        match &d {
            Decision::Fresh(i) if !forced => {
                t.fresh.insert(id, i.fingerprint.clone());
                done.insert(id, i.fingerprint.clone());
                continue;
            }
            // Forced stages are computed again, never adopted.
            Decision::Fresh(i) | Decision::Run { inputs: i, .. }
                if !forced && share.find(id.name(), &i.fingerprint).is_some() =>
            {
                t.adopt.insert(id);
                done.insert(id, i.fingerprint.clone());
            }
            _ => {}
        }
        if ctx.selection.selected(id) && selected.contains(&id) {
            t.work.insert(id);
        }
    }
    t
}

/// One stage's outcome for one item.
struct Step {
    stage: StageId,
    outcome: StageOutcome,
    busy_ms: u64,
    stats: Stats,
}

/// One item flowing through the pipeline.
struct Flow<'r> {
    index: usize,
    record: &'r Record,
    key: ItemKey,
    dir: PathBuf,
    /// The decoded panorama, shared by every stage of the item.
    erp: OnceLock<Result<crate::imageio::LoadedErp, String>>,
    source: Option<Result<String, String>>,
    /// Fingerprints of the item's stages that are fresh so far.
    done: BTreeMap<StageId, String>,
    steps: Vec<Step>,
    failure: Option<Failure>,
    repairs: Vec<Repair>,
    prepared: bool,
    /// `item.json` could not be written: no stage runs.
    dead: bool,
}

impl<'r> Flow<'r> {
    fn new(work: &WorkDir, index: usize, record: &'r Record) -> Self {
        let key = record.key();
        let dir = work.item_dir(&key);
        Self {
            index,
            record,
            key,
            dir,
            erp: OnceLock::new(),
            source: None,
            done: BTreeMap::new(),
            steps: Vec::new(),
            failure: None,
            repairs: Vec::new(),
            prepared: false,
            dead: false,
        }
    }

    fn fail(&mut self, stage: StageId, error: String) {
        if self.failure.is_none() {
            self.failure = Some(Failure {
                item: self.key.as_path(),
                stage,
                source: self.record.rgb.clone(),
                error,
            });
        }
    }

    fn push(&mut self, stage: StageId, outcome: StageOutcome, busy_ms: u64, stats: Stats) {
        self.steps.push(Step { stage, outcome, busy_ms, stats });
    }
}

/// Writes `item.json` (and clears temporaries a killed run left); false when the item
/// cannot even start.
fn prepare(ctx: &RunCtx<'_>, flow: &mut Flow<'_>, abort: &AbortFlag) -> bool {
    flow.prepared = true;
    crate::store::remove_leftover_tmp(&flow.dir);
    // A stage result swap a kill interrupted is finished or undone first.
    if let Err(e) = crate::store::recover_item_dir(&flow.dir) {
        let first = ctx.stages.first().map(Planned::id).unwrap_or(StageId::Project);
        flow.fail(first, e.to_string());
        return false;
    }
    let written = serde_json::to_vec_pretty(flow.record)
        .map_err(|e| StageError::fatal_from("serialising item.json", e))
        .and_then(|mut bytes| {
            bytes.push(b'\n');
            write_atomic(&flow.dir.join(ITEM_RECORD), &bytes).map_err(StageError::from)
        });
    match written {
        Ok(_) => true,
        Err(err) => {
            if let StageError::Fatal { .. } = &err {
                abort.set(err.chain());
            }
            let first = ctx.stages.first().map(Planned::id).unwrap_or(StageId::Project);
            flow.fail(first, err.chain());
            false
        }
    }
}

fn stage_record(
    planned: &Planned,
    status: StageStatus,
    inputs: &Inputs,
    stats: Stats,
    error: Option<String>,
    started: (Instant, u64),
) -> StageRecord {
    StageRecord {
        stage: planned.id().name().into(),
        tool_version: crate::store::TOOL_VERSION.into(),
        status,
        params: planned.spec.params_fp().to_string(),
        inputs: inputs.map.clone(),
        fingerprint: inputs.fingerprint.clone(),
        artifacts: BTreeMap::new(),
        stats: stats.into_map(),
        outputs: BTreeMap::new(),
        sizes: BTreeMap::new(),
        output_sizes: BTreeMap::new(),
        error,
        damaged: None,
        timings: Timings {
            started_unix_ms: started.1,
            elapsed_ms: started.0.elapsed().as_millis() as u64,
        },
    }
}

/// What became of a stage run that did not succeed.
struct Failed {
    err: StageError,
    /// The previous result, complete and with the same fingerprint, is still in place: the
    /// failed run replaced nothing (a forced rerun against a failing server, say).
    kept: bool,
}

/// Runs the stage of `planned` for one item with `inputs` and records the result. A
/// failure never replaces a previous result with the same fingerprint (see
/// [`StageWriter`]): the run fails, the previous result stays.
fn execute(
    ctx: &RunCtx<'_>,
    planned: &Planned,
    flow: &Flow<'_>,
    inputs: &Inputs,
) -> Result<(Stats, bool), Failed> {
    let lost = |err: StageError| Failed { err, kept: false };
    let id = planned.id();
    let stage_dir = flow.dir.join(id.name());
    if let Some(share) = &ctx.share
        && !ctx.selection.forced(id)
        && let Some(record) =
            share.adopt(id.name(), &inputs.fingerprint, &stage_dir).map_err(|e| lost(e.into()))?
    {
        let mut stats = Stats::default();
        stats.extend(record.stats);
        return Ok((stats, true));
    }
    let run = planned.run.as_ref().ok_or_else(|| {
        // The triage found no work for this stage, so it was not loaded; the item changed
        // since (a file edited during the run).
        lost(StageError::item(format!(
            "stage `{id}` has work that appeared after the run started; run the command again"
        )))
    })?;
    let started = (Instant::now(), now_unix_ms());
    let item = ItemCtx::new(flow.record, &flow.key, &ctx.work, &flow.done, ctx.config, &flow.erp);
    let mut writer = StageWriter::begin(&stage_dir).map_err(|e| lost(e.into()))?;
    writer.sweep_outputs(ctx.work.root());
    match run.run(&item, &mut writer) {
        // An unreadable upstream artifact is not kept over: the previous result was made
        // from it, so it is marked and rebuilt as before.
        Err(err)
            if !matches!(err, StageError::Upstream { .. })
                && writer.previous_is_fresh(&inputs.fingerprint) =>
        {
            // Dropping the writer discards the new, incomplete result.
            drop(writer);
            Err(Failed { err, kept: true })
        }
        Ok(stats) => {
            let record =
                stage_record(planned, StageStatus::Done, inputs, stats.clone(), None, started);
            writer.commit(record).map_err(|e| lost(e.into()))?;
            if let Some(share) = &ctx.share
                && let Ok(Some(r)) = StageRecord::read(&stage_dir)
            {
                share.publish(id.name(), &stage_dir, &r).map_err(|e| lost(e.into()))?;
            }
            Ok((stats, false))
        }
        Err(StageError::Incomplete { message, stats }) => {
            // Artifacts stay for the audit; the failed status makes a rerun redo it.
            let record = stage_record(
                planned,
                StageStatus::Failed,
                inputs,
                stats.clone(),
                Some(message.clone()),
                started,
            );
            writer.commit(record).map_err(|e| lost(e.into()))?;
            Err(lost(StageError::Incomplete { message, stats }))
        }
        Err(err) => {
            if let StageError::Upstream { stage, what } = &err {
                // The upstream stage was taken as fresh but its artifact is unreadable: mark
                // it, so the next run rebuilds it instead of this stage failing forever.
                let dir = flow.dir.join(stage.name());
                StageRecord::mark_damaged(&dir, &format!("{what} (found by `{id}`)"))
                    .map_err(|e| lost(e.into()))?;
            }
            // Fatal errors leave no record: the item is simply not done, so a rerun after
            // the cause is fixed picks it up without a failure on file.
            if let StageError::Item { .. } | StageError::Upstream { .. } = &err {
                let record = stage_record(
                    planned,
                    StageStatus::Failed,
                    inputs,
                    Stats::default(),
                    Some(err.chain()),
                    started,
                );
                writer.fail(record).map_err(|e| lost(e.into()))?;
            }
            Err(lost(err))
        }
    }
}

/// Appended to a failure whose stage kept its previous result.
const KEPT: &str = "the previous result is kept (its labels are unchanged)";

/// Runs stage `si` for one item: decides, runs if it must, records.
fn step(
    ctx: &RunCtx<'_>,
    si: usize,
    flow: &mut Flow<'_>,
    abort: &AbortFlag,
    stop: &crate::signals::Stop,
    progress: &Progress,
) {
    let planned = &ctx.stages[si];
    let id = planned.id();
    let selected = ctx.selection.selected(id);
    let bump = || {
        if let Some(p) = progress.stage(si) {
            if let Some(msg) = planned.run.as_ref().and_then(|r| r.progress_message()) {
                p.set_message(msg);
            }
            p.inc();
        }
    };
    // After a fatal error, or a signal: no stage takes new work; the stage results
    // finished so far are kept, the item is not reached further.
    if abort.is_set() || stop.requested() {
        flow.push(id, StageOutcome::Aborted, 0, Stats::default());
        return;
    }
    if !flow.prepared && !prepare(ctx, flow, abort) {
        flow.dead = true;
        flow.push(id, StageOutcome::Failed, 0, Stats::default());
        bump();
        return;
    }
    if flow.dead {
        flow.push(id, StageOutcome::Blocked, 0, Stats::default());
        bump();
        return;
    }
    let decision = {
        let (dir, record, cached) = (&flow.dir, flow.record, &mut flow.source);
        let mut source = || {
            cached
                .get_or_insert_with(|| source_hash(dir, record, true).map_err(|e| e.to_string()))
                .clone()
        };
        freshness::decide(planned, &ctx.work, &flow.dir, &mut source, &flow.done, ctx.check)
    };
    if !selected {
        // A stage an `--only` run passes through: only its freshness matters downstream.
        if let Decision::Fresh(inputs) = decision {
            flow.done.insert(id, inputs.fingerprint);
        }
        return;
    }
    if let Decision::Run { why: Why::Damaged(what), .. } = &decision {
        flow.repairs.push(Repair { item: flow.key.as_path(), stage: id, what: what.clone() });
    }
    let inputs = match decision {
        Decision::Fresh(inputs) if !ctx.selection.forced(id) => {
            flow.done.insert(id, inputs.fingerprint);
            flow.push(id, StageOutcome::Skipped, 0, Stats::default());
            bump();
            return;
        }
        Decision::Fresh(inputs) | Decision::Run { inputs, .. } => inputs,
        Decision::Blocked(up) => {
            flow.fail(
                id,
                format!(
                    "blocked: upstream stage `{up}` is not done for this item; run `curate run` (or `curate stage {up}`) first"
                ),
            );
            flow.push(id, StageOutcome::Blocked, 0, Stats::default());
            bump();
            return;
        }
        Decision::Failed(reason) => {
            flow.fail(id, reason);
            flow.push(id, StageOutcome::Failed, 0, Stats::default());
            bump();
            return;
        }
    };
    if planned.spec.uses_source() && matches!(flow.erp.get(), Some(Err(_))) {
        // The source image could not be decoded for an earlier stage, which failed with
        // that reason: this stage would fail the same way, so it waits instead, and the
        // item counts as failed once.
        flow.push(id, StageOutcome::Blocked, 0, Stats::default());
        bump();
        return;
    }
    let t = Instant::now();
    let result = execute(ctx, planned, flow, &inputs);
    let busy = t.elapsed().as_millis() as u64;
    match result {
        Ok((stats, reused)) => {
            flow.done.insert(id, inputs.fingerprint);
            let outcome = if reused { StageOutcome::Reused } else { StageOutcome::Ran };
            flow.push(id, outcome, busy, stats);
        }
        Err(Failed { err: err @ StageError::Fatal { .. }, kept }) => {
            let kept = if kept { format!("; {KEPT}") } else { String::new() };
            abort.set(format!("{}: stage {id}: {}{kept}", flow.key.as_path(), err.chain()));
            flow.push(id, StageOutcome::Aborted, busy, Stats::default());
        }
        Err(Failed { err, kept: true }) => {
            // The stage's result is the previous one: later stages go on from it.
            flow.done.insert(id, inputs.fingerprint);
            flow.fail(id, format!("{}; {KEPT}", err.chain()));
            flow.push(id, StageOutcome::Failed, busy, Stats::default());
        }
        Err(Failed { err: StageError::Upstream { stage, what }, .. }) => {
            flow.repairs.push(Repair { item: flow.key.as_path(), stage, what: what.clone() });
            flow.fail(
                id,
                format!("{what}; `{stage}` is marked for rebuilding: run the same command again"),
            );
            flow.push(id, StageOutcome::Failed, busy, Stats::default());
        }
        Err(Failed { err, .. }) => {
            flow.fail(id, err.chain());
            flow.push(id, StageOutcome::Failed, busy, Stats::default());
        }
    }
    bump();
}

/// A run-wide stop signal carrying the first fatal message.
#[derive(Default)]
pub struct AbortFlag {
    set: AtomicBool,
    message: Mutex<Option<String>>,
}

impl AbortFlag {
    /// Stops the run (first message wins).
    pub fn set(&self, msg: String) {
        if let Ok(mut m) = self.message.lock()
            && m.is_none()
        {
            *m = Some(msg);
        }
        self.set.store(true, Ordering::SeqCst);
    }

    /// Whether the run is stopping.
    pub fn is_set(&self) -> bool {
        self.set.load(Ordering::SeqCst)
    }

    /// The fatal message.
    pub fn message(&self) -> Option<String> {
        self.message.lock().ok().and_then(|m| m.clone())
    }
}

/// Runs the planned stages over `records` as a pipeline (see [`crate::pool`]): CPU stages,
/// model inference and VLM requests of different items overlap while memory stays bounded.
///
/// Returns, per record, the fingerprints of its fresh stages after the run (what `status`
/// would say), or `None` where the run cannot tell (aborted, or the item could not start).
pub fn run(
    ctx: &RunCtx<'_>,
    records: &[Record],
    summary: &mut RunSummary,
    abort: &AbortFlag,
    stop: &crate::signals::Stop,
) -> Vec<Option<BTreeMap<StageId, String>>> {
    let started = Instant::now();
    let names: Vec<Option<&str>> = ctx
        .stages
        .iter()
        .map(Planned::id)
        .map(|id| ctx.selection.selected(id).then(|| id.name()))
        .collect();
    let progress = Progress::new(ctx.progress, &names, records.len() as u64);
    let workers: Vec<usize> = ctx.stages.iter().map(|s| s.spec.workers().count(ctx.jobs)).collect();
    let mut results: Vec<Flow<'_>> = Vec::with_capacity(records.len());
    // After a signal no new item enters; the ones in flight finish.
    let flows = records
        .iter()
        .enumerate()
        .take_while(|_| !stop.requested())
        .map(|(i, r)| Flow::new(&ctx.work, i, r));
    let busy = crate::pool::run_pipeline(
        flows,
        &workers,
        &|si, flow: &mut Flow<'_>| step(ctx, si, flow, abort, stop, &progress),
        |mut flow| {
            // A finished item keeps only its outcomes: memory stays bounded by the queues,
            // not the dataset.
            drop(flow.erp.take());
            results.push(flow);
        },
    );
    progress.finish();
    results.sort_by_key(|f| f.index);
    // Stages an `--only` run passes through without running are not reported.
    for (si, planned) in ctx.stages.iter().enumerate() {
        if !ctx.selection.selected(planned.id()) {
            continue;
        }
        let t = summary.totals.entry(planned.id()).or_default();
        t.workers = workers[si];
        t.worker_busy_ms = busy[si].busy.as_millis() as u64;
        t.worker_wait_ms = busy[si].wait.as_millis() as u64;
    }
    let mut fresh = vec![None; records.len()];
    let started_items = results.len();
    for id in ctx.selected() {
        summary.totals.entry(id).or_default().aborted += records.len() - started_items;
    }
    summary.interrupted = stop.signal().map(str::to_string);
    for flow in results {
        let complete = !flow.dead && !flow.steps.iter().any(|s| s.outcome == StageOutcome::Aborted);
        if let Some(why) = unlabelled(&flow.steps) {
            summary.unlabelled.push(UnlabelledItem { item: flow.key.as_path(), why });
            *summary.unlabelled_counts.entry(why).or_default() += 1;
        }
        if complete && let Some(slot) = fresh.get_mut(flow.index) {
            *slot = Some(flow.done.clone());
        }
        for s in flow.steps {
            if !ctx.selection.selected(s.stage) {
                continue;
            }
            let t = summary.totals.entry(s.stage).or_default();
            match s.outcome {
                StageOutcome::Ran => t.ran += 1,
                StageOutcome::Reused => t.reused += 1,
                StageOutcome::Skipped => t.skipped += 1,
                StageOutcome::Failed => t.failed += 1,
                StageOutcome::Blocked => t.blocked += 1,
                StageOutcome::Aborted => t.aborted += 1,
            }
            t.busy_ms += s.busy_ms;
            for (k, v) in s.stats.numbers() {
                *t.stats.entry(k.to_string()).or_default() += v;
            }
        }
        if let Some(f) = flow.failure {
            summary.failures.push(f);
        }
        summary.repaired.extend(flow.repairs);
    }
    summary.fatal = abort.message();
    summary.elapsed_s = started.elapsed().as_secs_f64();
    (summary.process_cpu_ms, summary.peak_rss_kib) = crate::summary::process_usage();
    summary.model_thread_cpu_ms = crate::models::model_thread_cpu_ms();
    fresh
}

/// Whether the stages this item ran left it with no label at all: SAM3 found no mask, or
/// the exported map has no class.
fn unlabelled(steps: &[Step]) -> Option<Unlabelled> {
    let stat = |stage: StageId, key: &str| {
        steps
            .iter()
            .filter(|s| s.stage == stage)
            .find(|s| matches!(s.outcome, StageOutcome::Ran | StageOutcome::Reused))
            .and_then(|s| s.stats.numbers().find(|(k, _)| *k == key).map(|(_, v)| v))
    };
    if stat(StageId::Sam3, "masks") == Some(0.0) {
        Some(Unlabelled::NoMask)
    } else if stat(StageId::Export, "classes") == Some(0.0) {
        Some(Unlabelled::NoLabel)
    } else {
        None
    }
}

/// Stable shard of an item: a hash of (dataset, scene, image), never a listing position
/// ([`crate::stablehash::stable_hash64`], the rule `pack` splits scenes by).
pub fn shard_of(record: &Record, count: u32) -> u32 {
    let h =
        crate::stablehash::stable_hash64(&[&record.dataset, &record.scene_id, &record.image_id]);
    (h % count.max(1) as u64) as u32
}
