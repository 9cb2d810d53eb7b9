//! The one freshness rule (README, "The work directory"): whether a stage of an item is fresh, must run,
//! is blocked by an upstream stage, or cannot even be judged. `status`, the triage of a run
//! and the runner itself all ask [`decide`], so they never disagree.

use std::collections::BTreeMap;
use std::path::Path;

use crate::datasets::Record;
use crate::pipeline::Planned;
use crate::stages::StageId;
use crate::store::{StageRecord, StageStatus, stage_fingerprint};
use crate::workdir::{WorkDir, read_item, source_hash};

/// A stage's inputs for one item and the fingerprint they give.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Inputs {
    /// `source`, `stage:<upstream>`, `file:<model key>` → fingerprint or hash.
    pub map: BTreeMap<String, String>,
    /// Fingerprint of (stage, version, parameters, inputs).
    pub fingerprint: String,
}

/// Why a stage has to run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Why {
    /// It never ran, or was interrupted.
    Missing,
    /// It ran with other parameters, inputs or tool version.
    Stale,
    /// It failed with these inputs; the error on record.
    Failed(String),
    /// It is done with these inputs, but an artifact is missing or damaged (what, in words).
    Damaged(String),
}

/// How closely a finished stage's files are checked.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Check {
    /// Every artifact exists with its recorded size (always: a few `stat` calls).
    #[default]
    Sizes,
    /// Also its recorded content hash (`run --verify-artifacts`, `status --deep`).
    Hashes,
}

/// The decision for one stage of one item.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Decision {
    /// Done with the current fingerprint: nothing to do (unless forced).
    Fresh(Inputs),
    /// Its upstream stages are fresh, so it can run, and it must.
    Run {
        /// What it would run on.
        inputs: Inputs,
        /// Why.
        why: Why,
    },
    /// An upstream stage is not fresh: it cannot run yet. Wins over an old failure on
    /// record, which belongs to other inputs.
    Blocked(StageId),
    /// Its inputs cannot be determined (the source image cannot be read).
    Failed(String),
}

impl Decision {
    /// Fresh.
    pub fn is_fresh(&self) -> bool {
        matches!(self, Decision::Fresh(_))
    }

    /// The fingerprint when fresh.
    pub fn fresh_fingerprint(&self) -> Option<&str> {
        match self {
            Decision::Fresh(i) => Some(&i.fingerprint),
            _ => None,
        }
    }

    /// The state as `status` counts it.
    pub fn state(&self) -> State {
        match self {
            Decision::Fresh(_) => State::Done,
            Decision::Run { why: Why::Missing, .. } => State::Missing,
            Decision::Run { why: Why::Stale, .. } => State::Stale,
            Decision::Run { why: Why::Damaged(_), .. } => State::Damaged,
            Decision::Run { why: Why::Failed(_), .. } | Decision::Failed(_) => State::Failed,
            Decision::Blocked(_) => State::Blocked,
        }
    }

    /// The error of a failed stage, or what is damaged.
    pub fn error(&self) -> Option<&str> {
        match self {
            Decision::Run { why: Why::Failed(e) | Why::Damaged(e), .. } | Decision::Failed(e) => {
                Some(e)
            }
            _ => None,
        }
    }

    /// In words, for messages: "fresh", "stale", "missing", "failed: …", "blocked by sam3".
    pub fn describe(&self) -> String {
        match self {
            Decision::Blocked(up) => format!("blocked by `{up}`"),
            Decision::Run { why: Why::Damaged(e), .. } => format!("damaged ({e})"),
            d => match d.error() {
                Some(e) => format!("failed ({e})"),
                None => d.state().name().to_string(),
            },
        }
    }
}

/// A stage's state in `status`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum State {
    /// Fresh.
    Done,
    /// Must rerun: parameters, inputs or version changed.
    Stale,
    /// Failed.
    Failed,
    /// Never ran.
    Missing,
    /// Upstream not fresh.
    Blocked,
    /// Done, but an artifact is missing or damaged: reruns.
    Damaged,
}

impl State {
    /// Every state, in `status` column order.
    pub const ALL: [State; 6] =
        [State::Done, State::Stale, State::Failed, State::Missing, State::Blocked, State::Damaged];

    /// The column name.
    pub fn name(self) -> &'static str {
        match self {
            State::Done => "done",
            State::Stale => "stale",
            State::Failed => "failed",
            State::Missing => "missing",
            State::Blocked => "blocked",
            State::Damaged => "damaged",
        }
    }
}

/// Decides stage `stage` of the item at `item_dir` of `work`. `done` holds the
/// fingerprints of the item's stages already found fresh (its upstream stages come first in
/// pipeline order); `source` gives the source image's hash, asked only when the stage uses
/// it; `check` says how closely a finished stage's files are checked.
pub fn decide(
    stage: &Planned,
    work: &WorkDir,
    item_dir: &Path,
    source: &mut dyn FnMut() -> Result<String, String>,
    done: &BTreeMap<StageId, String>,
    check: Check,
) -> Decision {
    let spec = &stage.spec;
    let mut map = BTreeMap::new();
    for up in spec.upstream() {
        match done.get(up) {
            Some(fp) => map.insert(format!("stage:{}", up.name()), fp.clone()),
            None => return Decision::Blocked(*up),
        };
    }
    if spec.uses_source() {
        match source() {
            Ok(h) => map.insert("source".to_string(), h),
            Err(e) => return Decision::Failed(e),
        };
    }
    for (k, v) in &stage.external {
        map.insert(k.clone(), v.clone());
    }
    if spec.is_scene_stage() {
        scene_inputs(spec.scene_stages(), item_dir, &mut map);
    }
    if spec.uses_overrides() {
        // Only items with overrides get the input: everything else keeps its fingerprint.
        match crate::overrides::ItemOverrides::read(item_dir) {
            Ok(Some(ov)) => {
                map.insert("overrides".to_string(), ov.fingerprint());
            }
            Ok(None) => {}
            Err(e) => return Decision::Failed(e.to_string()),
        }
    }
    let fingerprint = stage_fingerprint(spec.id().name(), spec.params_fp(), &map);
    let inputs = Inputs { map, fingerprint };
    let stage_dir = item_dir.join(spec.id().name());
    let record = StageRecord::read(&stage_dir).ok().flatten();
    match record {
        None => Decision::Run { inputs, why: Why::Missing },
        Some(r) if r.is_fresh(&inputs.fingerprint) => {
            let damaged = r
                .damaged
                .clone()
                .or_else(|| r.check_files(&stage_dir, work.root(), check == Check::Hashes));
            match damaged {
                None => Decision::Fresh(inputs),
                Some(what) => Decision::Run { inputs, why: Why::Damaged(what) },
            }
        }
        Some(r) if r.status == StageStatus::Failed && r.fingerprint == inputs.fingerprint => {
            let why = Why::Failed(r.error.unwrap_or_else(|| "failed".into()));
            Decision::Run { inputs, why }
        }
        Some(_) => Decision::Run { inputs, why: Why::Stale },
    }
}

/// The inputs a scene stage takes from the item's scene: `geometry` (the item's depth and
/// pose), and per other panorama of the scene in the work directory (a sibling folder with
/// an `item.json`) `scene:<image>:geometry` and `scene:<image>:<stage>`, the fingerprint its
/// `stage` is recorded done with. A sibling whose stage is not done gives no such input
/// (it is not used): when it gets done, the fingerprint changes and the stage reruns.
fn scene_inputs(stages: &[StageId], item_dir: &Path, map: &mut BTreeMap<String, String>) {
    map.insert("geometry".into(), geometry_stamp(read_item(item_dir).as_ref()));
    for (name, dir) in crate::workdir::scene_siblings(item_dir) {
        map.insert(format!("scene:{name}:geometry"), geometry_stamp(read_item(&dir).as_ref()));
        for st in stages {
            if let Ok(Some(r)) = StageRecord::read(&dir.join(st.name()))
                && r.status == StageStatus::Done
                && r.damaged.is_none()
            {
                map.insert(format!("scene:{name}:{st}"), r.fingerprint);
            }
        }
    }
}

/// What a panorama's geometry is for a fingerprint: its pose and depth record, and the depth
/// file's size and modification time (like the source image, a changed file is a changed
/// input). `none` for a panorama without both.
fn geometry_stamp(record: Option<&Record>) -> String {
    let Some(r) = record else { return "none".into() };
    let (Some(pose), Some(g)) = (&r.pose, &r.geometry) else { return "none".into() };
    let meta = std::fs::metadata(&g.depth).ok();
    let stamp = meta.map(|m| {
        let mtime = m
            .modified()
            .ok()
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map(|d| d.as_nanos());
        (m.len(), mtime)
    });
    crate::store::hash_canonical(&(pose, g, stamp)).unwrap_or_else(|_| "none".into())
}

/// Decides every stage of one item in pipeline order, without writing anything (for
/// `status`, the triage, and readers such as `audit` and `eval`).
pub fn evaluate(
    stages: &[Planned],
    work: &WorkDir,
    record: &Record,
    check: Check,
) -> Vec<(StageId, Decision)> {
    let dir = work.item_dir(&record.key());
    let mut cached: Option<Result<String, String>> = None;
    let mut source = || {
        cached
            .get_or_insert_with(|| source_hash(&dir, record, false).map_err(|e| e.to_string()))
            .clone()
    };
    let mut done = BTreeMap::new();
    let mut out = Vec::with_capacity(stages.len());
    for stage in stages {
        let d = decide(stage, work, &dir, &mut source, &done, check);
        if let Decision::Fresh(i) = &d {
            done.insert(stage.spec.id(), i.fingerprint.clone());
        }
        out.push((stage.spec.id(), d));
    }
    out
}

/// An item with the decisions of its stages: what readers of artifacts (`audit`, `eval`,
/// the manifest) look at.
#[derive(Debug, Clone)]
pub struct ItemStates {
    /// The record.
    pub record: Record,
    /// Its directory.
    pub dir: std::path::PathBuf,
    /// Per stage, in pipeline order.
    pub decisions: Vec<(StageId, Decision)>,
}

impl ItemStates {
    /// Evaluates `record` in `work` (artifact sizes checked).
    pub fn evaluate(stages: &[Planned], work: &WorkDir, record: Record) -> Self {
        Self::evaluate_with(stages, work, record, Check::Sizes)
    }

    /// Evaluates `record` in `work`, checking files as `check` says.
    pub fn evaluate_with(stages: &[Planned], work: &WorkDir, record: Record, check: Check) -> Self {
        let decisions = evaluate(stages, work, &record, check);
        Self { dir: work.item_dir(&record.key()), record, decisions }
    }

    /// The decision for `stage`, if the pipeline has it.
    pub fn decision(&self, stage: StageId) -> Option<&Decision> {
        self.decisions.iter().find(|(id, _)| *id == stage).map(|(_, d)| d)
    }

    /// Fingerprints of the fresh stages.
    pub fn fresh(&self) -> BTreeMap<StageId, String> {
        self.decisions
            .iter()
            .filter_map(|(id, d)| d.fresh_fingerprint().map(|f| (*id, f.to_string())))
            .collect()
    }
}

impl crate::artifacts::ItemView for ItemStates {
    fn item_dir(&self) -> &Path {
        &self.dir
    }

    fn item_name(&self) -> String {
        self.record.key().as_path()
    }

    fn state_of(&self, stage: StageId) -> Option<String> {
        match self.decision(stage) {
            Some(d) if d.is_fresh() => None,
            Some(d) => Some(d.describe()),
            None => Some("not part of this configuration's pipeline".into()),
        }
    }
}

#[cfg(test)]
mod tests;
