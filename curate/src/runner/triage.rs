//! The triage before anything is loaded: which items have work for which stages, and which
//! of those a shared store can serve.

use std::collections::{BTreeMap, BTreeSet};

use super::RunCtx;
use crate::datasets::Record;
use crate::freshness::{self, Decision};
use crate::stages::StageId;
use crate::workdir::{SOURCE_RECORD, read_item, source_hash};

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
            // What a killed run left (an `item.json` being rewritten, a stage's staging
            // directory, a half-done swap): an item that is done never reaches the pipeline,
            // which would clear it. A failure here is the pipeline's to report, if it goes on.
            let _ = crate::store::recover_item_dir(&dir);
            crate::store::remove_leftover_staging(&dir);
            crate::store::remove_leftover_tmp(&dir);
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

/// With a scene stage in the plan: every item of a scene in which some item has work before
/// that stage gets the scene stage and the stages after it as work too. Their freshness is
/// decided when they are reached, after the barrier, against what the scene's other panoramas
/// have then: the triage, which sees those panoramas' results from before this run, cannot
/// tell (a panorama whose image changed reruns its stages, so its scene's consensus must be
/// decided again in the same run).
pub fn widen_to_scenes(ctx: &RunCtx<'_>, records: &[Record], triage: &mut [Triage]) {
    let Some(k) = ctx.stages.iter().position(|p| p.spec.is_scene_stage()) else { return };
    let before: BTreeSet<StageId> = ctx.stages[..k].iter().map(|p| p.id()).collect();
    let from_scene: Vec<StageId> =
        ctx.stages[k..].iter().map(|p| p.id()).filter(|&id| ctx.selection.selected(id)).collect();
    let busy: BTreeSet<(&str, &str)> = records
        .iter()
        .zip(triage.iter())
        .filter(|(_, t)| t.work.iter().any(|s| before.contains(s)))
        .map(|(r, _)| (r.dataset.as_str(), r.scene_id.as_str()))
        .collect();
    for (r, t) in records.iter().zip(triage.iter_mut()) {
        if busy.contains(&(r.dataset.as_str(), r.scene_id.as_str())) {
            t.work.extend(from_scene.iter().copied());
        }
    }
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
