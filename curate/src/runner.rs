//! The stage runner: decides per item and stage whether to run (fingerprints), runs items
//! in parallel, records failures, and writes the run record (SPEC section 8).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::config::Config;
use crate::datasets::{ItemKey, Record};
use crate::progress::{Progress, ProgressMode};
use crate::stages::{ItemCtx, Stage, StageError, StageId};
use crate::store::{
    STAGE_RECORD, StageRecord, StageStatus, StageWriter, StampedHash, StoreError, Timings,
    hash_json, stage_fingerprint, stamped_hash, write_atomic,
};
use crate::timefmt::now_unix_ms;

/// The work directory (`--out`) layout.
#[derive(Debug, Clone)]
pub struct WorkDir {
    root: PathBuf,
}

impl WorkDir {
    /// A work directory rooted at `root` (created on first write).
    pub fn new(root: &Path) -> Self {
        Self { root: root.to_path_buf() }
    }

    /// `--out`.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `work/<dataset>/<scene>/<image>`.
    pub fn item_dir(&self, key: &ItemKey) -> PathBuf {
        self.root.join("work").join(key.rel_dir())
    }

    /// `work/`.
    pub fn items_root(&self) -> PathBuf {
        self.root.join("work")
    }

    /// `runs/`.
    pub fn runs_dir(&self) -> PathBuf {
        self.root.join("runs")
    }

    /// `labels/`.
    pub fn labels_dir(&self) -> PathBuf {
        self.root.join("labels")
    }

    /// `audit/`.
    pub fn audit_dir(&self) -> PathBuf {
        self.root.join("audit")
    }

    /// `cache/`.
    pub fn cache_dir(&self) -> PathBuf {
        self.root.join("cache")
    }
}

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
        match self.only {
            Some(only) => only == id,
            None => true,
        }
    }

    /// Whether stage `id` reruns even when fresh.
    pub fn forced(&self, id: StageId) -> bool {
        self.force || self.from.is_some_and(|from| id >= from)
    }
}

/// What happened to one stage of one item.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StageOutcome {
    /// Fresh: nothing to do.
    Skipped,
    /// Ran and finished.
    Ran,
    /// Not run: an upstream stage is not done.
    Blocked,
    /// Ran and failed.
    Failed,
    /// Not reached: the run stopped on a fatal error.
    Aborted,
}

/// A failed item in the run summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Failure {
    /// `dataset/scene/image`.
    pub item: String,
    /// The stage.
    pub stage: StageId,
    /// The source image.
    pub source: PathBuf,
    /// Why.
    pub error: String,
}

/// Per-stage totals of a run.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StageTotals {
    /// Items that ran.
    pub ran: usize,
    /// Items already fresh.
    pub skipped: usize,
    /// Items that failed.
    pub failed: usize,
    /// Items blocked by an upstream stage.
    pub blocked: usize,
    /// Items not reached after a fatal error.
    pub aborted: usize,
    /// Milliseconds spent running this stage, summed over items.
    pub busy_ms: u64,
    /// Worker threads the stage had.
    #[serde(default)]
    pub workers: usize,
    /// Milliseconds its workers spent on items (fresh checks included).
    #[serde(default)]
    pub worker_busy_ms: u64,
    /// Milliseconds its workers waited for input after their first item: for a model stage,
    /// the time the model sat idle waiting for the stages before it.
    #[serde(default)]
    pub worker_wait_ms: u64,
    /// Stage-specific counts, summed over items that ran.
    pub stats: BTreeMap<String, f64>,
}

/// The result of a run, also written to `runs/<timestamp>.json`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// `curate` version.
    pub tool_version: String,
    /// Start, ISO 8601.
    pub started: String,
    /// Wall-clock seconds.
    pub elapsed_s: f64,
    /// `--input`.
    pub input: PathBuf,
    /// The command line.
    pub args: Vec<String>,
    /// The effective configuration, as TOML.
    pub config: String,
    /// Items considered (after filter, shard and limit).
    pub items: usize,
    /// Shard `[index, count]`.
    pub shard: [u32; 2],
    /// The stages this run selected (all built ones, or the one of `--only`), in order.
    pub stages: Vec<StageId>,
    /// Stages the pipeline has that this build does not (never pretended to run).
    pub not_built: Vec<StageId>,
    /// Totals per stage.
    pub totals: BTreeMap<StageId, StageTotals>,
    /// Failed items.
    pub failures: Vec<Failure>,
    /// The fatal error that stopped the run, if any.
    pub fatal: Option<String>,
    /// CPU time of the process (user + system), milliseconds.
    #[serde(default)]
    pub process_cpu_ms: u64,
    /// Peak resident memory of the process, KiB.
    #[serde(default)]
    pub peak_rss_kib: u64,
    /// Items that were already done (every selected stage fresh) and never entered the
    /// pipeline; they count as `skipped` in `totals`.
    #[serde(default)]
    pub already_done: usize,
    /// CPU time spent inside model calls on the calling threads, milliseconds (see
    /// `models::model_thread_cpu_ms`).
    #[serde(default)]
    pub model_thread_cpu_ms: u64,
}

/// CPU milliseconds (user + system) and peak resident KiB of this process (Linux `/proc`).
pub fn process_usage() -> (u64, u64) {
    let ticks = 100.0; // USER_HZ on Linux
    let cpu = std::fs::read_to_string("/proc/self/stat")
        .ok()
        .and_then(|s| {
            let rest = s[s.rfind(')')? + 2..].to_string();
            let f: Vec<&str> = rest.split_whitespace().collect();
            let (u, k): (f64, f64) = (f.get(11)?.parse().ok()?, f.get(12)?.parse().ok()?);
            Some(((u + k) / ticks * 1000.0) as u64)
        })
        .unwrap_or(0);
    let rss = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
        })
        .unwrap_or(0);
    (cpu, rss)
}

impl RunSummary {
    /// Exit code: 0 all done, 2 fatal, 3 some items failed.
    pub fn exit_code(&self) -> u8 {
        if self.fatal.is_some() {
            2
        } else if !self.failures.is_empty() {
            3
        } else {
            0
        }
    }
}

/// A stage prepared for a run: the stage and its fingerprinted parameters.
pub struct PlannedStage {
    /// The stage.
    pub stage: Box<dyn Stage>,
    /// Fingerprint of its parameters.
    pub params_fp: String,
    /// External inputs (model hashes), computed once.
    pub external: BTreeMap<String, String>,
}

impl PlannedStage {
    /// Prepares a stage.
    pub fn new(stage: Box<dyn Stage>) -> Self {
        let params_fp = hash_json(&stage.params());
        let external = stage.external_inputs();
        Self { stage, params_fp, external }
    }
}

/// Everything a run needs.
pub struct RunCtx<'a> {
    /// The effective config.
    pub config: &'a Config,
    /// The work directory.
    pub work: WorkDir,
    /// Stages in order.
    pub stages: Vec<PlannedStage>,
    /// `--from` / `--only` / `--force`.
    pub selection: Selection,
    /// Progress display.
    pub progress: ProgressMode,
    /// Threads for items.
    pub jobs: usize,
}

/// The fingerprint state of one stage of one item, as `status` reports it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Freshness {
    /// Done with the current fingerprint.
    Fresh(String),
    /// Done, but with another fingerprint (config, inputs or version changed).
    Stale,
    /// Failed; the error.
    Failed(String),
    /// Never ran, or was interrupted.
    Missing,
    /// Cannot be evaluated: an upstream stage is not fresh.
    Blocked(StageId),
}

/// A stage's inputs and fingerprint, or the upstream stage that is not done.
type Planned = Result<(BTreeMap<String, String>, String), StageId>;

/// Computes the inputs and fingerprint of stage `ps` for an item.
fn inputs_for(
    ps: &PlannedStage,
    source: &dyn Fn() -> Result<String, StageError>,
    done: &BTreeMap<StageId, String>,
) -> Result<Planned, StageError> {
    let mut inputs = BTreeMap::new();
    if ps.stage.uses_source() {
        inputs.insert("source".to_string(), source()?);
    }
    for up in ps.stage.upstream() {
        match done.get(&up) {
            Some(fp) => {
                inputs.insert(format!("stage:{}", up.name()), fp.clone());
            }
            None => return Ok(Err(up)),
        }
    }
    for (k, v) in &ps.external {
        inputs.insert(k.clone(), v.clone());
    }
    let fp = stage_fingerprint(ps.stage.id().name(), &ps.params_fp, &inputs);
    Ok(Ok((inputs, fp)))
}

const SOURCE_RECORD: &str = "source.json";
const ITEM_RECORD: &str = "item.json";

/// The content hash of an item's source image, cached by size and mtime in `source.json`.
fn source_hash(item_dir: &Path, record: &Record) -> Result<String, StageError> {
    let path = item_dir.join(SOURCE_RECORD);
    let cached: Option<StampedHash> =
        std::fs::read(&path).ok().and_then(|b| serde_json::from_slice(&b).ok());
    let h =
        stamped_hash(&record.rgb, cached.as_ref()).map_err(|e| StageError::Item(e.to_string()))?;
    if cached.as_ref() != Some(&h) {
        write_atomic(&path, &serde_json::to_vec_pretty(&h).unwrap_or_default())?;
    }
    Ok(h.hash)
}

/// Evaluates every stage of one item without running anything (for `status`).
pub fn evaluate(ctx: &RunCtx<'_>, record: &Record) -> Vec<(StageId, Freshness)> {
    let key = record.key();
    let dir = ctx.work.item_dir(&key);
    let cell = std::cell::OnceCell::new();
    let source = || -> Result<String, StageError> {
        cell.get_or_init(|| {
            let cached: Option<StampedHash> = std::fs::read(dir.join(SOURCE_RECORD))
                .ok()
                .and_then(|b| serde_json::from_slice(&b).ok());
            stamped_hash(&record.rgb, cached.as_ref()).map(|h| h.hash).map_err(|e| e.to_string())
        })
        .clone()
        .map_err(StageError::Item)
    };
    let mut done = BTreeMap::new();
    let mut out = Vec::new();
    for ps in &ctx.stages {
        let id = ps.stage.id();
        let existing = StageRecord::read(&dir.join(id.name())).ok().flatten();
        let state = match inputs_for(ps, &source, &done) {
            Err(e) => Freshness::Failed(e.to_string()),
            Ok(Err(up)) => match existing {
                Some(r) if r.status == StageStatus::Failed => {
                    Freshness::Failed(r.error.unwrap_or_default())
                }
                _ => Freshness::Blocked(up),
            },
            Ok(Ok((_, fp))) => match existing {
                None => Freshness::Missing,
                Some(r) if r.status == StageStatus::Failed => {
                    Freshness::Failed(r.error.unwrap_or_default())
                }
                Some(r) if r.is_fresh(&fp) => {
                    done.insert(id, fp.clone());
                    Freshness::Fresh(fp)
                }
                Some(_) => Freshness::Stale,
            },
        };
        out.push((id, state));
    }
    out
}

/// What a run has to do for one item, found before anything is loaded.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Triage {
    /// Selected stages that are not fresh (or are forced): the item enters the pipeline.
    pub work: BTreeSet<StageId>,
    /// Fingerprints of the item's fresh stages.
    pub fresh: BTreeMap<StageId, String>,
}

/// Sorts `records` into items with work and items that are already done, in parallel and
/// without models: a rerun loads only the models (and contacts the VLM server only) where
/// some item needs them, and fresh items never enter the pipeline. An item the work
/// directory has never seen is work for every selected stage without hashing its image
/// here (the pipeline does that once).
pub fn triage(ctx: &RunCtx<'_>, records: &[Record]) -> Vec<Triage> {
    use rayon::prelude::*;
    let selected: Vec<StageId> =
        ctx.stages.iter().map(|s| s.stage.id()).filter(|&id| ctx.selection.selected(id)).collect();
    records
        .par_iter()
        .map(|record| {
            let dir = ctx.work.item_dir(&record.key());
            if !dir.join(SOURCE_RECORD).is_file() || read_item(&dir).as_ref() != Some(record) {
                // New, or its record changed (moved dataset, new ground truth): the pipeline
                // rewrites item.json and decides stage by stage.
                return Triage { work: selected.iter().copied().collect(), ..Default::default() };
            }
            let mut t = Triage::default();
            for (id, state) in evaluate(ctx, record) {
                let fresh = matches!(state, Freshness::Fresh(_));
                if let Freshness::Fresh(fp) = state {
                    t.fresh.insert(id, fp);
                }
                if ctx.selection.selected(id) && (!fresh || ctx.selection.forced(id)) {
                    t.work.insert(id);
                }
            }
            t
        })
        .collect()
}

/// One item flowing through the pipeline.
struct Flow<'r> {
    index: usize,
    record: &'r Record,
    key: ItemKey,
    dir: PathBuf,
    /// The decoded panorama, shared by every stage of the item.
    erp: OnceLock<Result<crate::imageio::LoadedErp, String>>,
    source: OnceLock<Result<String, String>>,
    done: BTreeMap<StageId, String>,
    outcomes: Vec<(StageId, StageOutcome, u64, crate::stages::Stats)>,
    failure: Option<Failure>,
    prepared: bool,
    /// `item.json` could not be written: no stage runs.
    dead: bool,
}

impl<'r> Flow<'r> {
    fn new(ctx: &RunCtx<'_>, index: usize, record: &'r Record) -> Self {
        let key = record.key();
        let dir = ctx.work.item_dir(&key);
        Self {
            index,
            record,
            key,
            dir,
            erp: OnceLock::new(),
            source: OnceLock::new(),
            done: BTreeMap::new(),
            outcomes: Vec::new(),
            failure: None,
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
}

/// Writes `item.json` (and clears temporaries a killed run left); false when the item
/// cannot even start.
fn prepare(ctx: &RunCtx<'_>, flow: &mut Flow<'_>, abort: &AbortFlag) -> bool {
    flow.prepared = true;
    crate::store::remove_leftover_tmp(&flow.dir);
    match write_atomic(&flow.dir.join(ITEM_RECORD), &crate::stages::to_json(flow.record)) {
        Ok(_) => true,
        Err(e) => {
            let err = StageError::from(e);
            if let StageError::Fatal(msg) = &err {
                abort.set(msg.clone());
            }
            let first = ctx.stages.first().map(|s| s.stage.id()).unwrap_or(StageId::Project);
            flow.fail(first, err.to_string());
            false
        }
    }
}

fn stage_record(
    ps: &PlannedStage,
    status: StageStatus,
    inputs: &BTreeMap<String, String>,
    fp: &str,
    stats: crate::stages::Stats,
    error: Option<String>,
    started: (Instant, u64),
) -> StageRecord {
    StageRecord {
        stage: ps.stage.id().name().into(),
        tool_version: crate::store::TOOL_VERSION.into(),
        status,
        params: ps.params_fp.clone(),
        inputs: inputs.clone(),
        fingerprint: fp.to_string(),
        artifacts: BTreeMap::new(),
        stats,
        outputs: BTreeMap::new(),
        error,
        timings: Timings {
            started_unix_ms: started.1,
            elapsed_ms: started.0.elapsed().as_millis() as u64,
        },
    }
}

/// Runs stage `si` for one item: decides fresh / stale / blocked, runs, records.
fn step(ctx: &RunCtx<'_>, si: usize, flow: &mut Flow<'_>, abort: &AbortFlag, progress: &Progress) {
    let ps = &ctx.stages[si];
    let id = ps.stage.id();
    let bump = || {
        if let Some(p) = progress.stage(si) {
            if let Some(msg) = ps.stage.progress_message() {
                p.set_message(msg);
            }
            p.inc();
        }
    };
    if abort.is_set() {
        flow.outcomes.push((id, StageOutcome::Aborted, 0, Default::default()));
        return;
    }
    if !flow.prepared && !prepare(ctx, flow, abort) {
        flow.dead = true;
        flow.outcomes.push((id, StageOutcome::Failed, 0, Default::default()));
        bump();
        return;
    }
    if flow.dead {
        flow.outcomes.push((id, StageOutcome::Blocked, 0, Default::default()));
        bump();
        return;
    }
    let (dir, record) = (flow.dir.clone(), flow.record);
    let source_cell = &flow.source;
    let source = || -> Result<String, StageError> {
        source_cell
            .get_or_init(|| source_hash(&dir, record).map_err(|e| e.to_string()))
            .clone()
            .map_err(StageError::Item)
    };
    let stage_dir = flow.dir.join(id.name());
    let selected = ctx.selection.selected(id);
    let planned = match inputs_for(ps, &source, &flow.done) {
        Ok(p) => p,
        Err(e) => {
            flow.fail(id, e.to_string());
            flow.outcomes.push((id, StageOutcome::Failed, 0, Default::default()));
            bump();
            return;
        }
    };
    let (inputs, fp) = match planned {
        Ok(x) => x,
        Err(up) => {
            if selected {
                flow.fail(
                    id,
                    format!("blocked: upstream stage `{up}` is not done for this item; run `curate run` (or `curate stage {up}`) first"),
                );
            }
            flow.outcomes.push((id, StageOutcome::Blocked, 0, Default::default()));
            bump();
            return;
        }
    };
    let existing = StageRecord::read(&stage_dir).ok().flatten();
    let fresh = existing.as_ref().is_some_and(|r| r.is_fresh(&fp));
    if !selected {
        if fresh {
            flow.done.insert(id, fp);
        }
        return;
    }
    if fresh && !ctx.selection.forced(id) {
        flow.done.insert(id, fp);
        flow.outcomes.push((id, StageOutcome::Skipped, 0, Default::default()));
        bump();
        return;
    }
    let started = (Instant::now(), now_unix_ms());
    let item = ItemCtx::new(
        flow.record,
        &flow.key,
        flow.dir.clone(),
        ctx.work.root().to_path_buf(),
        ctx.config.erp.width,
        &flow.erp,
    );
    let run = (|| -> Result<crate::stages::Stats, StageError> {
        let mut writer = StageWriter::begin(&stage_dir)?;
        match ps.stage.run(&item, &mut writer) {
            Ok(stats) => {
                writer.sweep_outputs(ctx.work.root());
                writer.commit(stage_record(
                    ps,
                    StageStatus::Done,
                    &inputs,
                    &fp,
                    stats.clone(),
                    None,
                    started,
                ))?;
                Ok(stats)
            }
            Err(StageError::Incomplete { message, stats }) => {
                // Artifacts stay for the audit; the failed status makes a rerun redo it.
                writer.commit(stage_record(
                    ps,
                    StageStatus::Failed,
                    &inputs,
                    &fp,
                    stats.clone(),
                    Some(message.clone()),
                    started,
                ))?;
                Err(StageError::Incomplete { message, stats })
            }
            Err(err) => {
                // Fatal errors leave no record: the item is simply not done, so a rerun
                // after the cause is fixed picks it up without a failure on file.
                if let StageError::Item(msg) = &err {
                    writer.fail(stage_record(
                        ps,
                        StageStatus::Failed,
                        &inputs,
                        &fp,
                        Default::default(),
                        Some(msg.clone()),
                        started,
                    ))?;
                }
                Err(err)
            }
        }
    })();
    let busy = started.0.elapsed().as_millis() as u64;
    match run {
        Ok(stats) => {
            flow.done.insert(id, fp);
            flow.outcomes.push((id, StageOutcome::Ran, busy, stats));
        }
        Err(StageError::Fatal(msg)) => {
            abort.set(format!("{}: stage {id}: {msg}", flow.key.as_path()));
            flow.outcomes.push((id, StageOutcome::Aborted, busy, Default::default()));
        }
        Err(err) => {
            flow.fail(id, err.to_string());
            flow.outcomes.push((id, StageOutcome::Failed, busy, Default::default()));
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

/// Worker threads of a stage: model stages own one session each and run one item at a
/// time; the verifier holds several items' requests in flight; CPU stages use every core.
fn workers_for(id: StageId, ctx: &RunCtx<'_>) -> usize {
    match id {
        StageId::Sam3 | StageId::Panst3r => 1,
        StageId::Verify => (ctx.config.verify.concurrency as usize / 8).clamp(2, 32),
        _ => ctx.jobs.max(1),
    }
}

/// How a stage's workers spent the run: processing, and waiting for input after their first
/// item (the "starved" time of a model stage).
#[derive(Debug, Default, Clone, Copy)]
struct Busy {
    busy: Duration,
    wait: Duration,
}

/// Runs the planned stages over `records` as a pipeline: one pool of workers per stage,
/// joined by bounded queues, so that CPU stages, model inference and VLM requests of
/// different items overlap while memory stays bounded (a queue holds a few items).
///
/// Returns, per record, the fingerprints of its fresh stages after the run (what
/// `evaluate` would say), or `None` where the run cannot tell (aborted, or the item could
/// not start).
pub fn run(
    ctx: &RunCtx<'_>,
    records: &[Record],
    summary: &mut RunSummary,
    abort: &AbortFlag,
) -> Vec<Option<BTreeMap<StageId, String>>> {
    let started = Instant::now();
    let names: Vec<Option<&str>> = ctx
        .stages
        .iter()
        .map(|s| s.stage.id())
        .map(|id| ctx.selection.selected(id).then(|| id.name()))
        .collect();
    let progress = Progress::new(ctx.progress, &names, records.len() as u64);
    let n = ctx.stages.len();
    let workers: Vec<usize> = ctx.stages.iter().map(|s| workers_for(s.stage.id(), ctx)).collect();
    // Queue i feeds stage i; queue n collects finished items.
    let mut senders = Vec::with_capacity(n + 1);
    let mut receivers = Vec::with_capacity(n + 1);
    for i in 0..=n {
        let cap = if i < n { 2 * workers[i] + 2 } else { 64 };
        let (tx, rx) = crossbeam_channel::bounded::<Flow<'_>>(cap);
        senders.push(tx);
        receivers.push(rx);
    }
    let busy: Vec<Mutex<Busy>> = (0..n).map(|_| Mutex::new(Busy::default())).collect();
    let mut results: Vec<Flow<'_>> = Vec::with_capacity(records.len());
    std::thread::scope(|s| {
        let feed = senders[0].clone();
        s.spawn(move || {
            for (i, r) in records.iter().enumerate() {
                if feed.send(Flow::new(ctx, i, r)).is_err() {
                    break;
                }
            }
        });
        for si in 0..n {
            for _ in 0..workers[si] {
                let (rx, tx) = (receivers[si].clone(), senders[si + 1].clone());
                let (progress, busy) = (&progress, &busy[si]);
                s.spawn(move || {
                    let mut local = Busy::default();
                    let mut waiting = Instant::now();
                    let mut first = true;
                    while let Ok(mut flow) = rx.recv() {
                        if !first {
                            local.wait += waiting.elapsed();
                        }
                        first = false;
                        let t = Instant::now();
                        step(ctx, si, &mut flow, abort, progress);
                        local.busy += t.elapsed();
                        if tx.send(flow).is_err() {
                            break;
                        }
                        waiting = Instant::now();
                    }
                    if let Ok(mut b) = busy.lock() {
                        b.busy += local.busy;
                        b.wait += local.wait;
                    }
                });
            }
        }
        // Only the workers hold queue ends now: a stage's queue closes when the one before
        // it has finished.
        senders.clear();
        let done = receivers.pop();
        receivers.clear();
        if let Some(done) = done {
            for mut flow in done.iter() {
                // A finished item keeps only its outcomes: memory stays bounded by the
                // queues, not the dataset.
                drop(flow.erp.take());
                results.push(flow);
            }
        }
    });
    progress.finish();
    results.sort_by_key(|f| f.index);
    // Stages an `--only` run passes through without running are not reported.
    for (si, ps) in ctx.stages.iter().enumerate() {
        if !ctx.selection.selected(ps.stage.id()) {
            continue;
        }
        let b = busy[si].lock().map(|b| *b).unwrap_or_default();
        let t = summary.totals.entry(ps.stage.id()).or_default();
        t.workers = workers[si];
        t.worker_busy_ms = b.busy.as_millis() as u64;
        t.worker_wait_ms = b.wait.as_millis() as u64;
    }
    let mut fresh = vec![None; records.len()];
    for flow in results {
        let complete =
            !flow.dead && !flow.outcomes.iter().any(|o| matches!(o.1, StageOutcome::Aborted));
        if complete && let Some(slot) = fresh.get_mut(flow.index) {
            *slot = Some(flow.done.clone());
        }
        for (id, outcome, busy, stats) in flow.outcomes {
            if !ctx.selection.selected(id) {
                continue;
            }
            let t = summary.totals.entry(id).or_default();
            match outcome {
                StageOutcome::Ran => t.ran += 1,
                StageOutcome::Skipped => t.skipped += 1,
                StageOutcome::Failed => t.failed += 1,
                StageOutcome::Blocked => t.blocked += 1,
                StageOutcome::Aborted => t.aborted += 1,
            }
            t.busy_ms += busy;
            for (k, v) in stats {
                if let Some(x) = v.as_f64() {
                    *t.stats.entry(k).or_default() += x;
                }
            }
        }
        if let Some(f) = flow.failure {
            summary.failures.push(f);
        }
    }
    summary.fatal = abort.message();
    summary.elapsed_s = started.elapsed().as_secs_f64();
    (summary.process_cpu_ms, summary.peak_rss_kib) = process_usage();
    summary.model_thread_cpu_ms = crate::models::model_thread_cpu_ms();
    fresh
}

/// Writes the run record `runs/<timestamp>-<pid>.json` and `config.toml` (the effective
/// config of the latest run).
pub fn write_run_record(
    work: &WorkDir,
    summary: &RunSummary,
    started_ms: u64,
) -> Result<PathBuf, StoreError> {
    let name = format!(
        "{}-shard-{}-of-{}-{}.json",
        crate::timefmt::compact_utc(started_ms),
        summary.shard[0],
        summary.shard[1],
        std::process::id()
    );
    let path = work.runs_dir().join(name);
    write_atomic(&path, &crate::stages::to_json(summary))?;
    write_atomic(&work.root().join("config.toml"), summary.config.as_bytes())?;
    Ok(path)
}

/// The newest run record, if any.
pub fn latest_run(work: &WorkDir) -> Option<RunSummary> {
    let mut names: Vec<PathBuf> = std::fs::read_dir(work.runs_dir())
        .ok()?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    names.sort();
    names
        .iter()
        .rev()
        .find_map(|p| std::fs::read(p).ok().and_then(|b| serde_json::from_slice(&b).ok()))
}

/// Every item directory under `work/` (`dataset/scene/image`), sorted.
pub fn item_dirs(work: &WorkDir) -> Vec<PathBuf> {
    let mut dirs: Vec<PathBuf> = Vec::new();
    let Ok(datasets) = std::fs::read_dir(work.items_root()) else { return dirs };
    for d in datasets.flatten() {
        for s in std::fs::read_dir(d.path()).into_iter().flatten().flatten() {
            for i in std::fs::read_dir(s.path()).into_iter().flatten().flatten() {
                dirs.push(i.path());
            }
        }
    }
    dirs.sort();
    dirs
}

/// The record an item directory was made for (its `item.json`).
pub fn read_item(dir: &Path) -> Option<Record> {
    let bytes = std::fs::read(dir.join(ITEM_RECORD)).ok()?;
    serde_json::from_slice(&bytes).ok()
}

/// Every item directory under `work/` that has an `item.json`, sorted.
pub fn known_items(work: &WorkDir) -> Vec<Record> {
    use rayon::prelude::*;
    item_dirs(work).par_iter().filter_map(|d| read_item(d)).collect()
}

/// Stable shard of an item: a hash of (dataset, scene, image), never a listing position.
pub fn shard_of(record: &Record, count: u32) -> u32 {
    let h = blake3::hash(
        format!("{}\0{}\0{}", record.dataset, record.scene_id, record.image_id).as_bytes(),
    );
    let mut b = [0u8; 8];
    b.copy_from_slice(&h.as_bytes()[..8]);
    (u64::from_le_bytes(b) % count.max(1) as u64) as u32
}

/// Name of a stage record (re-exported for tests and tools).
pub const RECORD_NAME: &str = STAGE_RECORD;
