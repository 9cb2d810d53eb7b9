//! The run record: what a run did, per stage and per failed item, with its resource use;
//! written to `runs/<timestamp>-shard-I-of-N-<pid>.json` (README, "The work directory").

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::stage_id::StageId;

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
    /// Taken from the shared store (`runtime.share_dir`): same fingerprint, not recomputed.
    Reused,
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

/// A finished stage found damaged (an artifact missing, resized, or unreadable) and rebuilt.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Repair {
    /// `dataset/scene/image`.
    pub item: String,
    /// The stage.
    pub stage: StageId,
    /// What was damaged.
    pub what: String,
}

/// Why an item has no label at all.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Unlabelled {
    /// SAM3 found no mask on the panorama: nothing can carry a label.
    NoMask,
    /// There are masks, but no pixel of the exported map has a class.
    NoLabel,
}

/// An item this run left without a single labelled pixel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UnlabelledItem {
    /// `dataset/scene/image`.
    pub item: String,
    /// Why.
    pub why: Unlabelled,
}

impl UnlabelledItem {
    /// The warning line: the item, what it means and what to do.
    pub fn warning(&self) -> String {
        let what = match self.why {
            Unlabelled::NoMask => {
                "SAM3 found no mask on this panorama, so it has no label at all (its label map \
                 is all 255, unlabelled); check the image (blank, very dark, not a panorama?) \
                 or lower sam3.pred_iou_thresh and sam3.stability_score_thresh"
            }
            Unlabelled::NoLabel => {
                "no pixel got a label (no mask matched a PanSt3R region, or every match was \
                 removed); its label map is all 255, unlabelled: look at it with `curate \
                 audit`, or lower match.iou_threshold"
            }
        };
        format!("warning: {}: {what}", self.item)
    }
}

/// Per-stage totals of a run.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StageTotals {
    /// Items that ran.
    pub ran: usize,
    /// Items whose result was taken from the shared store (not recomputed).
    #[serde(default)]
    pub reused: usize,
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
    /// The stages this run selected (all enabled ones, or the one of `--only`), in order.
    pub stages: Vec<StageId>,
    /// Totals per stage.
    pub totals: BTreeMap<StageId, StageTotals>,
    /// Failed items.
    pub failures: Vec<Failure>,
    /// Input files discovery passed over, and why (not 2:1, a work directory, a link loop…).
    #[serde(default)]
    pub skipped_inputs: Vec<crate::datasets::Skipped>,
    /// Damaged stage results this run found and rebuilt (or marked for rebuilding).
    #[serde(default)]
    pub repaired: Vec<Repair>,
    /// Items this run left with no label at all, in input order.
    #[serde(default)]
    pub unlabelled: Vec<UnlabelledItem>,
    /// How many of them had no mask and how many no labelled pixel.
    #[serde(default)]
    pub unlabelled_counts: BTreeMap<Unlabelled, usize>,
    /// The fatal error that stopped the run, if any.
    pub fatal: Option<String>,
    /// The signal that stopped the run early (`SIGINT`, `SIGTERM`), if one did.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub interrupted: Option<String>,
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

impl RunSummary {
    /// The run record's file name.
    pub fn record_name(&self, started_ms: u64) -> String {
        format!(
            "{}-shard-{}-of-{}-{}.json",
            crate::timefmt::compact_utc(started_ms),
            self.shard[0],
            self.shard[1],
            std::process::id()
        )
    }
}
