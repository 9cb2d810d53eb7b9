//! `stage.json`: what ran, on what, with which parameters, and which files it produced —
//! one map of file entries in memory, the layout of earlier versions on disk.

use std::collections::BTreeMap;
use std::fs;
use std::io;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{STAGE_RECORD, StoreError, TOOL_VERSION, hash_file, write_atomic};

/// Outcome of a stage for one item.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StageStatus {
    /// All artifacts written.
    Done,
    /// The stage failed for this item; `error` says why.
    Failed,
}

/// Wall-clock facts about a stage run (the only non-deterministic part of a record).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Timings {
    /// Start, milliseconds since the epoch.
    pub started_unix_ms: u64,
    /// Duration in milliseconds.
    pub elapsed_ms: u64,
}

/// Where a recorded file lives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Place {
    /// An artifact, relative to the stage directory.
    Stage,
    /// An output outside it (`export`'s labels), relative to `--out`.
    Out,
}

/// One file of a stage result.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FileEntry {
    /// Content hash.
    pub hash: String,
    /// Bytes (checked on every freshness decision); `None` in records of versions that did
    /// not keep sizes.
    pub size: Option<u64>,
}

/// `stage.json`: what ran, on what, with which parameters, and what it produced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(from = "OnDisk", into = "OnDisk")]
pub struct StageRecord {
    /// Stage name.
    pub stage: String,
    /// `curate` version that wrote it.
    pub tool_version: String,
    /// Done or failed.
    pub status: StageStatus,
    /// Fingerprint of the stage's own parameters.
    pub params: String,
    /// Fingerprints of its inputs: `source`, upstream stages, model files.
    pub inputs: BTreeMap<String, String>,
    /// Fingerprint of (stage, params, inputs): what downstream stages depend on.
    pub fingerprint: String,
    /// The files of the result: artifacts and outputs, by place and relative path.
    pub files: BTreeMap<(Place, String), FileEntry>,
    /// The stage's typed record (read through the stage's `RecordDecl`).
    pub stats: BTreeMap<String, serde_json::Value>,
    /// Why it failed.
    pub error: Option<String>,
    /// Set when a downstream stage found one of its artifacts unreadable: the stage is not
    /// fresh any more and reruns (what was found, in words).
    pub damaged: Option<String>,
    /// When and how long.
    pub timings: Timings,
}

/// The layout on disk: four parallel maps (kept so that records stay byte-identical and
/// records of earlier versions read).
#[derive(Serialize, Deserialize)]
struct OnDisk {
    stage: String,
    tool_version: String,
    status: StageStatus,
    params: String,
    inputs: BTreeMap<String, String>,
    fingerprint: String,
    /// Artifact paths relative to the stage directory, with content hashes.
    #[serde(default)]
    artifacts: BTreeMap<String, String>,
    #[serde(default)]
    stats: BTreeMap<String, serde_json::Value>,
    /// Files written outside the stage directory (relative to `--out`), with content hashes.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    outputs: BTreeMap<String, String>,
    /// Bytes of each artifact.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    sizes: BTreeMap<String, u64>,
    /// Bytes of each output.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    output_sizes: BTreeMap<String, u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    error: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    damaged: Option<String>,
    #[serde(default)]
    timings: Timings,
}

impl From<OnDisk> for StageRecord {
    fn from(d: OnDisk) -> Self {
        let mut files = BTreeMap::new();
        for (place, hashes, sizes) in
            [(Place::Stage, d.artifacts, &d.sizes), (Place::Out, d.outputs, &d.output_sizes)]
        {
            for (rel, hash) in hashes {
                let size = sizes.get(&rel).copied();
                files.insert((place, rel), FileEntry { hash, size });
            }
        }
        StageRecord {
            stage: d.stage,
            tool_version: d.tool_version,
            status: d.status,
            params: d.params,
            inputs: d.inputs,
            fingerprint: d.fingerprint,
            files,
            stats: d.stats,
            error: d.error,
            damaged: d.damaged,
            timings: d.timings,
        }
    }
}

impl From<StageRecord> for OnDisk {
    fn from(r: StageRecord) -> Self {
        let (mut artifacts, mut outputs) = (BTreeMap::new(), BTreeMap::new());
        let (mut sizes, mut output_sizes) = (BTreeMap::new(), BTreeMap::new());
        for ((place, rel), entry) in r.files {
            let (hashes, lens) = match place {
                Place::Stage => (&mut artifacts, &mut sizes),
                Place::Out => (&mut outputs, &mut output_sizes),
            };
            if let Some(size) = entry.size {
                lens.insert(rel.clone(), size);
            }
            hashes.insert(rel, entry.hash);
        }
        OnDisk {
            stage: r.stage,
            tool_version: r.tool_version,
            status: r.status,
            params: r.params,
            inputs: r.inputs,
            fingerprint: r.fingerprint,
            artifacts,
            stats: r.stats,
            outputs,
            sizes,
            output_sizes,
            error: r.error,
            damaged: r.damaged,
            timings: r.timings,
        }
    }
}

impl StageRecord {
    /// A record of `stage` with no files yet (the writer adds them on commit).
    pub fn new(stage: &str, status: StageStatus, params: &str, fingerprint: &str) -> Self {
        StageRecord {
            stage: stage.into(),
            tool_version: TOOL_VERSION.into(),
            status,
            params: params.into(),
            inputs: BTreeMap::new(),
            fingerprint: fingerprint.into(),
            files: BTreeMap::new(),
            stats: BTreeMap::new(),
            error: None,
            damaged: None,
            timings: Timings::default(),
        }
    }

    /// A finished record of `stage` with `fingerprint` and nothing else (unit tests).
    #[cfg(test)]
    pub(crate) fn done_for_test(stage: &str, fingerprint: &str) -> Self {
        Self::new(stage, StageStatus::Done, "p", fingerprint)
    }

    /// Reads a record; `Ok(None)` when absent, an error when unreadable.
    pub fn read(stage_dir: &Path) -> Result<Option<Self>, StoreError> {
        let path = stage_dir.join(STAGE_RECORD);
        match fs::read(&path) {
            Ok(bytes) => match serde_json::from_slice(&bytes) {
                Ok(r) => Ok(Some(r)),
                // A record from an incompatible version or a torn disk: treat as absent.
                Err(_) => Ok(None),
            },
            Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(StoreError { action: "reading", path, source: e }),
        }
    }

    /// The artifacts' paths, relative to the stage directory.
    pub fn artifacts(&self) -> impl Iterator<Item = &str> + '_ {
        self.files_in(Place::Stage)
    }

    /// The outputs' paths, relative to `--out`.
    pub fn outputs(&self) -> impl Iterator<Item = &str> + '_ {
        self.files_in(Place::Out)
    }

    fn files_in(&self, place: Place) -> impl Iterator<Item = &str> + '_ {
        self.files.keys().filter(move |(p, _)| *p == place).map(|(_, rel)| rel.as_str())
    }

    /// Checks that every artifact and output is there with its recorded size (and, with
    /// `hashes`, its recorded content hash); the first problem found, in words.
    pub fn check_files(&self, stage_dir: &Path, root: &Path, hashes: bool) -> Option<String> {
        // Artifacts first (`Place::Stage` sorts first), then outputs.
        for ((place, rel), entry) in &self.files {
            let path = match place {
                Place::Stage => stage_dir.join(rel),
                Place::Out => root.join(rel),
            };
            let meta = match fs::metadata(&path) {
                Ok(m) if m.is_file() => m,
                _ => return Some(format!("{rel} is missing")),
            };
            if let Some(want) = entry.size
                && meta.len() != want
            {
                return Some(format!("{rel} is {} bytes, {want} recorded", meta.len()));
            }
            if hashes && hash_file(&path).ok().as_ref() != Some(&entry.hash) {
                return Some(format!("{rel} does not match its recorded content hash"));
            }
        }
        None
    }

    /// Marks the record of the stage in `stage_dir` damaged (`what` says why), so the next
    /// decision reruns it. Nothing happens when there is no record.
    pub fn mark_damaged(stage_dir: &Path, what: &str) -> Result<(), StoreError> {
        let Some(mut r) = Self::read(stage_dir)? else { return Ok(()) };
        r.damaged = Some(what.to_string());
        r.write(stage_dir)
    }

    /// Writes the record into `dir` (pretty JSON, atomically).
    pub(super) fn write(&self, dir: &Path) -> Result<(), StoreError> {
        let path = dir.join(STAGE_RECORD);
        let bytes = serde_json::to_vec_pretty(self).map_err(|e| StoreError {
            action: "serialising",
            path: path.clone(),
            source: io::Error::other(e),
        })?;
        write_atomic(&path, &bytes)?;
        Ok(())
    }

    /// True when this record is a success with exactly this fingerprint.
    pub fn is_fresh(&self, fingerprint: &str) -> bool {
        self.status == StageStatus::Done
            && self.fingerprint == fingerprint
            && self.tool_version == TOOL_VERSION
    }
}
