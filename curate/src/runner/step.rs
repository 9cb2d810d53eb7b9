//! One item's step through one stage: prepare the item, decide, run (or adopt a shared
//! result), record the result or the failure.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::OnceLock;
use std::time::Instant;

use super::{AbortFlag, RunCtx};
use crate::datasets::{ItemKey, Record};
use crate::freshness::{self, Decision, Inputs, Why};
use crate::pipeline::Planned;
use crate::progress::Progress;
use crate::stages::{ItemCtx, Recorded, StageError, StageId};
use crate::store::{StageRecord, StageStatus, StageWriter, Timings, write_atomic};
use crate::summary::{Failure, Repair, StageOutcome};
use crate::timefmt::now_unix_ms;
use crate::workdir::{ITEM_RECORD, WorkDir, source_hash};

/// One stage's outcome for one item.
pub(super) struct Step {
    pub(super) stage: StageId,
    pub(super) outcome: StageOutcome,
    pub(super) busy_ms: u64,
    pub(super) stats: Recorded,
}

/// One item flowing through the pipeline.
pub(super) struct Flow<'r> {
    pub(super) index: usize,
    pub(super) record: &'r Record,
    pub(super) key: ItemKey,
    pub(super) dir: PathBuf,
    /// The decoded panorama, shared by every stage of the item.
    pub(super) erp: OnceLock<Result<crate::imageio::LoadedErp, String>>,
    pub(super) source: Option<Result<String, String>>,
    /// Fingerprints of the item's stages that are fresh so far.
    pub(super) done: BTreeMap<StageId, String>,
    pub(super) steps: Vec<Step>,
    pub(super) failure: Option<Failure>,
    pub(super) repairs: Vec<Repair>,
    pub(super) prepared: bool,
    /// `item.json` could not be written: no stage runs.
    pub(super) dead: bool,
}

impl<'r> Flow<'r> {
    pub(super) fn new(work: &WorkDir, index: usize, record: &'r Record) -> Self {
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

    fn push(&mut self, stage: StageId, outcome: StageOutcome, busy_ms: u64, stats: Recorded) {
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
    stats: Recorded,
    error: Option<String>,
    started: (Instant, u64),
) -> StageRecord {
    let mut record = StageRecord::new(
        planned.id().name(),
        status,
        planned.spec.params_fp(),
        &inputs.fingerprint,
    );
    record.inputs = inputs.map.clone();
    record.stats = stats.into_map();
    record.error = error;
    record.timings =
        Timings { started_unix_ms: started.1, elapsed_ms: started.0.elapsed().as_millis() as u64 };
    record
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
) -> Result<(Recorded, bool), Failed> {
    let lost = |err: StageError| Failed { err, kept: false };
    let id = planned.id();
    let stage_dir = flow.dir.join(id.name());
    if let Some(share) = &ctx.share
        && !ctx.selection.forced(id)
        && let Some(record) =
            share.adopt(id.name(), &inputs.fingerprint, &stage_dir).map_err(|e| lost(e.into()))?
    {
        return Ok((Recorded::adopted(id, record.stats), true));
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
                    Recorded::default(),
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
pub(super) fn step(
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
        flow.push(id, StageOutcome::Aborted, 0, Recorded::default());
        return;
    }
    if !flow.prepared && !prepare(ctx, flow, abort) {
        flow.dead = true;
        flow.push(id, StageOutcome::Failed, 0, Recorded::default());
        bump();
        return;
    }
    if flow.dead {
        flow.push(id, StageOutcome::Blocked, 0, Recorded::default());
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
            flow.push(id, StageOutcome::Skipped, 0, Recorded::default());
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
            flow.push(id, StageOutcome::Blocked, 0, Recorded::default());
            bump();
            return;
        }
        Decision::Failed(reason) => {
            flow.fail(id, reason);
            flow.push(id, StageOutcome::Failed, 0, Recorded::default());
            bump();
            return;
        }
    };
    if planned.spec.uses_source() && matches!(flow.erp.get(), Some(Err(_))) {
        // The source image could not be decoded for an earlier stage, which failed with
        // that reason: this stage would fail the same way, so it waits instead, and the
        // item counts as failed once.
        flow.push(id, StageOutcome::Blocked, 0, Recorded::default());
        bump();
        return;
    }
    let t = Instant::now();
    let result = execute(ctx, planned, flow, &inputs);
    settle(flow, id, inputs.fingerprint, result, t.elapsed().as_millis() as u64, abort);
    bump();
}

/// Records what running stage `id` for the item came to (`busy` milliseconds of work).
fn settle(
    flow: &mut Flow<'_>,
    id: StageId,
    fingerprint: String,
    result: Result<(Recorded, bool), Failed>,
    busy: u64,
    abort: &AbortFlag,
) {
    match result {
        Ok((stats, reused)) => {
            flow.done.insert(id, fingerprint);
            let outcome = if reused { StageOutcome::Reused } else { StageOutcome::Ran };
            flow.push(id, outcome, busy, stats);
        }
        Err(Failed { err: err @ StageError::Fatal { .. }, kept }) => {
            let kept = if kept { format!("; {KEPT}") } else { String::new() };
            abort.set(format!("{}: stage {id}: {}{kept}", flow.key.as_path(), err.chain()));
            flow.push(id, StageOutcome::Aborted, busy, Recorded::default());
        }
        Err(Failed { err, kept: true }) => {
            // The stage's result is the previous one: later stages go on from it.
            flow.done.insert(id, fingerprint);
            flow.fail(id, format!("{}; {KEPT}", err.chain()));
            flow.push(id, StageOutcome::Failed, busy, Recorded::default());
        }
        Err(Failed { err: StageError::Upstream { stage, what }, .. }) => {
            flow.repairs.push(Repair { item: flow.key.as_path(), stage, what: what.clone() });
            flow.fail(
                id,
                format!("{what}; `{stage}` is marked for rebuilding: run the same command again"),
            );
            flow.push(id, StageOutcome::Failed, busy, Recorded::default());
        }
        Err(Failed { err, .. }) => {
            flow.fail(id, err.chain());
            flow.push(id, StageOutcome::Failed, busy, Recorded::default());
        }
    }
}
