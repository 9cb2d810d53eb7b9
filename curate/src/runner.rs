//! The stage runner: decides per item and stage whether to run (fingerprints), runs items
//! in parallel, records failures, and writes the run record (SPEC section 8).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use rayon::prelude::*;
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
    fn selected(&self, id: StageId) -> bool {
        match self.only {
            Some(only) => only == id,
            None => true,
        }
    }

    fn forced(&self, id: StageId) -> bool {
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
    /// Stages that ran in this build, in order.
    pub stages: Vec<StageId>,
    /// Stages the pipeline has that this build does not (never pretended to run).
    pub not_built: Vec<StageId>,
    /// Totals per stage.
    pub totals: BTreeMap<StageId, StageTotals>,
    /// Failed items.
    pub failures: Vec<Failure>,
    /// The fatal error that stopped the run, if any.
    pub fatal: Option<String>,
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
    let source = || -> Result<String, StageError> {
        let cached: Option<StampedHash> = std::fs::read(dir.join(SOURCE_RECORD))
            .ok()
            .and_then(|b| serde_json::from_slice(&b).ok());
        stamped_hash(&record.rgb, cached.as_ref())
            .map(|h| h.hash)
            .map_err(|e| StageError::Item(e.to_string()))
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

struct ItemResult {
    outcomes: Vec<(StageId, StageOutcome, u64, crate::stages::Stats)>,
    failure: Option<Failure>,
}

fn process_item(
    ctx: &RunCtx<'_>,
    record: &Record,
    abort: &AbortFlag,
    progress: &Progress,
) -> ItemResult {
    let key = record.key();
    let dir = ctx.work.item_dir(&key);
    let mut result = ItemResult { outcomes: Vec::new(), failure: None };
    let fail = |stage: StageId, error: String| Failure {
        item: key.as_path(),
        stage,
        source: record.rgb.clone(),
        error,
    };
    crate::store::remove_leftover_tmp(&dir);
    if let Err(e) = write_atomic(&dir.join(ITEM_RECORD), &crate::stages::to_json(record)) {
        let err = StageError::from(e);
        if let StageError::Fatal(msg) = &err {
            abort.set(msg.clone());
        }
        let first = ctx.stages.first().map(|s| s.stage.id()).unwrap_or(StageId::Project);
        result.failure = Some(fail(first, err.to_string()));
        return result;
    }
    let source_cell: std::sync::OnceLock<Result<String, String>> = std::sync::OnceLock::new();
    let source = || -> Result<String, StageError> {
        source_cell
            .get_or_init(|| source_hash(&dir, record).map_err(|e| e.to_string()))
            .clone()
            .map_err(StageError::Item)
    };
    let item = ItemCtx::new(
        record,
        &key,
        dir.clone(),
        ctx.work.root().to_path_buf(),
        ctx.config.erp.width,
    );
    let mut done: BTreeMap<StageId, String> = BTreeMap::new();
    for (i, ps) in ctx.stages.iter().enumerate() {
        let id = ps.stage.id();
        let bump = || {
            if let Some(p) = progress.stage(i) {
                if let Some(msg) = ps.stage.progress_message() {
                    p.set_message(msg);
                }
                p.inc();
            }
        };
        if abort.is_set() {
            result.outcomes.push((id, StageOutcome::Aborted, 0, Default::default()));
            continue;
        }
        let stage_dir = dir.join(id.name());
        let selected = ctx.selection.selected(id);
        let planned = match inputs_for(ps, &source, &done) {
            Ok(p) => p,
            Err(e) => {
                if result.failure.is_none() {
                    result.failure = Some(fail(id, e.to_string()));
                }
                result.outcomes.push((id, StageOutcome::Failed, 0, Default::default()));
                bump();
                continue;
            }
        };
        let (inputs, fp) = match planned {
            Ok(x) => x,
            Err(up) => {
                if selected && result.failure.is_none() {
                    result.failure = Some(fail(
                        id,
                        format!(
                            "blocked: upstream stage `{up}` is not done for this item; run `curate run` (or `curate stage {up}`) first"
                        ),
                    ));
                }
                result.outcomes.push((id, StageOutcome::Blocked, 0, Default::default()));
                bump();
                continue;
            }
        };
        let existing = StageRecord::read(&stage_dir).ok().flatten();
        let fresh = existing.as_ref().is_some_and(|r| r.is_fresh(&fp));
        if !selected {
            if fresh {
                done.insert(id, fp);
            }
            continue;
        }
        if fresh && !ctx.selection.forced(id) {
            done.insert(id, fp);
            result.outcomes.push((id, StageOutcome::Skipped, 0, Default::default()));
            bump();
            continue;
        }
        let started = Instant::now();
        let started_ms = now_unix_ms();
        let run = (|| -> Result<crate::stages::Stats, StageError> {
            let mut writer = StageWriter::begin(&stage_dir)?;
            match ps.stage.run(&item, &mut writer) {
                Ok(stats) => {
                    let record = StageRecord {
                        stage: id.name().into(),
                        tool_version: crate::store::TOOL_VERSION.into(),
                        status: StageStatus::Done,
                        params: ps.params_fp.clone(),
                        inputs: inputs.clone(),
                        fingerprint: fp.clone(),
                        artifacts: BTreeMap::new(),
                        stats: stats.clone(),
                        outputs: BTreeMap::new(),
                        error: None,
                        timings: Timings {
                            started_unix_ms: started_ms,
                            elapsed_ms: started.elapsed().as_millis() as u64,
                        },
                    };
                    writer.sweep_outputs(ctx.work.root());
                    writer.commit(record)?;
                    Ok(stats)
                }
                Err(StageError::Incomplete { message, stats }) => {
                    // Artifacts stay for the audit; the failed status makes a rerun redo it.
                    let record = StageRecord {
                        stage: id.name().into(),
                        tool_version: crate::store::TOOL_VERSION.into(),
                        status: StageStatus::Failed,
                        params: ps.params_fp.clone(),
                        inputs: inputs.clone(),
                        fingerprint: fp.clone(),
                        artifacts: BTreeMap::new(),
                        stats: stats.clone(),
                        outputs: BTreeMap::new(),
                        error: Some(message.clone()),
                        timings: Timings {
                            started_unix_ms: started_ms,
                            elapsed_ms: started.elapsed().as_millis() as u64,
                        },
                    };
                    writer.commit(record)?;
                    Err(StageError::Incomplete { message, stats })
                }
                Err(err) => {
                    // Fatal errors leave no record: the item is simply not done, so a rerun
                    // after the cause is fixed picks it up without a failure on file.
                    if let StageError::Item(msg) = &err {
                        let record = StageRecord {
                            stage: id.name().into(),
                            tool_version: crate::store::TOOL_VERSION.into(),
                            status: StageStatus::Failed,
                            params: ps.params_fp.clone(),
                            inputs: inputs.clone(),
                            fingerprint: fp.clone(),
                            artifacts: BTreeMap::new(),
                            stats: Default::default(),
                            outputs: BTreeMap::new(),
                            error: Some(msg.clone()),
                            timings: Timings {
                                started_unix_ms: started_ms,
                                elapsed_ms: started.elapsed().as_millis() as u64,
                            },
                        };
                        writer.fail(record)?;
                    }
                    Err(err)
                }
            }
        })();
        let busy = started.elapsed().as_millis() as u64;
        match run {
            Ok(stats) => {
                done.insert(id, fp);
                result.outcomes.push((id, StageOutcome::Ran, busy, stats));
            }
            Err(err) => {
                if let StageError::Fatal(msg) = &err {
                    abort.set(format!("{}: stage {id}: {msg}", key.as_path()));
                    result.outcomes.push((id, StageOutcome::Aborted, busy, Default::default()));
                } else {
                    if result.failure.is_none() {
                        result.failure = Some(fail(id, err.to_string()));
                    }
                    result.outcomes.push((id, StageOutcome::Failed, busy, Default::default()));
                }
            }
        }
        bump();
    }
    result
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

/// Runs the planned stages over `records`.
pub fn run(ctx: &RunCtx<'_>, records: &[Record], summary: &mut RunSummary, abort: &AbortFlag) {
    let started = Instant::now();
    let names: Vec<&str> = ctx.stages.iter().map(|s| s.stage.id().name()).collect();
    let progress = Progress::new(ctx.progress, &names, records.len() as u64);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(ctx.jobs.max(1)).build();
    let results: Vec<ItemResult> = match pool {
        Ok(pool) => pool.install(|| {
            records.par_iter().map(|r| process_item(ctx, r, abort, &progress)).collect()
        }),
        Err(_) => records.iter().map(|r| process_item(ctx, r, abort, &progress)).collect(),
    };
    progress.finish();
    for ps in &ctx.stages {
        summary.totals.entry(ps.stage.id()).or_default();
    }
    for r in results {
        for (id, outcome, busy, stats) in r.outcomes {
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
        if let Some(f) = r.failure {
            summary.failures.push(f);
        }
    }
    summary.fatal = abort.message();
    summary.elapsed_s = started.elapsed().as_secs_f64();
}

/// Writes the run record `runs/<timestamp>-<pid>.json` and `config.toml` (the effective
/// config of the latest run).
pub fn write_run_record(
    work: &WorkDir,
    summary: &RunSummary,
    started_ms: u64,
) -> Result<PathBuf, StoreError> {
    let name = format!("{}-{}.json", crate::timefmt::compact_utc(started_ms), std::process::id());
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

/// Every item directory under `work/` that has an `item.json`, sorted.
pub fn known_items(work: &WorkDir) -> Vec<Record> {
    let mut out = Vec::new();
    let root = work.items_root();
    let Ok(datasets) = std::fs::read_dir(&root) else { return out };
    let mut dirs: Vec<PathBuf> = Vec::new();
    for d in datasets.flatten() {
        for s in std::fs::read_dir(d.path()).into_iter().flatten().flatten() {
            for i in std::fs::read_dir(s.path()).into_iter().flatten().flatten() {
                dirs.push(i.path());
            }
        }
    }
    dirs.sort();
    for d in dirs {
        if let Ok(bytes) = std::fs::read(d.join(ITEM_RECORD))
            && let Ok(r) = serde_json::from_slice::<Record>(&bytes)
        {
            out.push(r);
        }
    }
    out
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
