//! The stage runner: the triage before anything is loaded, then every item through the
//! planned stages on the pipelined pool, each stage decided by [`freshness::decide`], its
//! artifacts written through a [`StageWriter`], failures recorded, totals summed into the
//! run summary.

mod step;
mod triage;

use std::collections::BTreeMap;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use self::step::{Flow, Step, step};
pub use self::triage::{Triage, triage, widen_to_scenes};
use crate::config::Config;
use crate::datasets::Record;
use crate::freshness;
use crate::pipeline::Planned;
use crate::progress::{Progress, ProgressMode};
use crate::stages::StageId;
use crate::summary::{RunSummary, StageOutcome, Unlabelled, UnlabelledItem};
use crate::workdir::WorkDir;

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
    // A scene stage reads the other panoramas of the scene: every item passes the stages
    // before it first (a barrier), then all go on from it; one barrier per scene stage.
    let mut bounds: Vec<usize> = ctx
        .stages
        .iter()
        .enumerate()
        .filter(|(i, p)| *i > 0 && p.spec.is_scene_stage())
        .map(|(i, _)| i)
        .collect();
    bounds.push(workers.len());
    let mut busy = crate::pool::run_pipeline(
        flows,
        &workers[..bounds[0]],
        &|si, flow: &mut Flow<'_>| step(ctx, si, flow, abort, stop, &progress),
        |mut flow| {
            // A finished item keeps only its outcomes: memory stays bounded by the queues,
            // not the dataset.
            drop(flow.erp.take());
            results.push(flow);
        },
    );
    for segment in bounds.windows(2) {
        let (from, to) = (segment[0], segment[1]);
        results.sort_by_key(|f| f.index);
        let first = std::mem::take(&mut results);
        busy.extend(crate::pool::run_pipeline(
            first.into_iter(),
            &workers[from..to],
            &|si, flow: &mut Flow<'_>| step(ctx, from + si, flow, abort, stop, &progress),
            |mut flow| {
                drop(flow.erp.take());
                results.push(flow);
            },
        ));
    }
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
    let ran = |stage: StageId| {
        steps
            .iter()
            .filter(|s| s.stage == stage)
            .find(|s| matches!(s.outcome, StageOutcome::Ran | StageOutcome::Reused))
            .map(|s| &s.stats)
    };
    let masks = ran(StageId::Sam3).and_then(|r| crate::stages::sam3::RECORD.of(r)).map(|r| r.masks);
    let classes =
        ran(StageId::Export).and_then(|r| crate::stages::export::RECORD.of(r)).map(|r| r.classes);
    if masks == Some(0) {
        Some(Unlabelled::NoMask)
    } else if classes == Some(0) {
        Some(Unlabelled::NoLabel)
    } else {
        None
    }
}

/// Stable shard of an item: a hash of (dataset, scene, image), never a listing position
/// ([`crate::stablehash::stable_hash64`], the rule `pack` splits scenes by). With
/// `by_scene` (a pipeline with a scene stage) a hash of (dataset, scene) only, so that every
/// panorama of a scene is in one shard and its scene stage never waits for another shard.
pub fn shard_of(record: &Record, count: u32, by_scene: bool) -> u32 {
    let h = if by_scene {
        crate::stablehash::stable_hash64(&[&record.dataset, &record.scene_id])
    } else {
        crate::stablehash::stable_hash64(&[&record.dataset, &record.scene_id, &record.image_id])
    };
    (h % count.max(1) as u64) as u32
}
