//! The artifact store: work-directory layout, `stage.json` records, atomic writes and
//! content fingerprints (README, "The work directory").

use std::collections::BTreeMap;
use std::fs;
use std::io::{self, Write};
use std::path::{Component, Path, PathBuf};

use serde::{Deserialize, Serialize};

/// The tool version written into every record.
pub const TOOL_VERSION: &str = env!("CARGO_PKG_VERSION");

/// File name of a stage's record.
pub const STAGE_RECORD: &str = "stage.json";

/// An I/O failure while reading or writing the store, naming the file.
#[derive(Debug, thiserror::Error)]
#[error("{action} {path}: {source}")]
pub struct StoreError {
    /// What was being done.
    pub action: &'static str,
    /// The file or directory.
    pub path: PathBuf,
    /// The OS error.
    pub source: io::Error,
}

impl StoreError {
    /// True when the disk (or quota) is full: no later item can succeed either.
    pub fn is_disk_full(&self) -> bool {
        is_disk_full(&self.source)
    }
}

/// True for "no space left on device" and quota errors.
pub fn is_disk_full(err: &io::Error) -> bool {
    matches!(err.kind(), io::ErrorKind::StorageFull | io::ErrorKind::QuotaExceeded)
        || err.raw_os_error() == Some(28)
}

fn store_err<'a>(
    action: &'static str,
    path: &'a Path,
) -> impl FnOnce(io::Error) -> StoreError + 'a {
    move |source| StoreError { action, path: path.to_path_buf(), source }
}

/// Hex digest (128 bits) of some bytes.
pub fn hash_bytes(bytes: &[u8]) -> String {
    let h = blake3::hash(bytes);
    h.to_hex()[..32].to_string()
}

/// Fingerprint of a serializable value (its compact JSON: struct order, `BTreeMap` keys).
pub fn hash_json<T: Serialize>(value: &T) -> Result<String, serde_json::Error> {
    Ok(hash_bytes(&serde_json::to_vec(value)?))
}

/// Fingerprint of a serializable value in canonical form: through a JSON value, so object
/// keys are sorted whatever the field order of the type (typed parameters hash like the
/// same JSON written by hand).
pub fn hash_canonical<T: Serialize>(value: &T) -> Result<String, serde_json::Error> {
    hash_json(&serde_json::to_value(value)?)
}

/// Serialises a record as pretty JSON, or says which file could not be written.
fn record_bytes<T: Serialize>(value: &T, path: &Path) -> Result<Vec<u8>, StoreError> {
    serde_json::to_vec_pretty(value).map_err(|e| StoreError {
        action: "serialising",
        path: path.to_path_buf(),
        source: io::Error::other(e),
    })
}

/// Hashes a file's content, streaming.
pub fn hash_file(path: &Path) -> Result<String, StoreError> {
    let mut file = fs::File::open(path).map_err(store_err("opening", path))?;
    let mut hasher = blake3::Hasher::new();
    io::copy(&mut file, &mut hasher).map_err(store_err("reading", path))?;
    Ok(hasher.finalize().to_hex()[..32].to_string())
}

/// Size and modification time of a file, the cheap change detector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileStamp {
    /// Bytes.
    pub size: u64,
    /// Modification time, nanoseconds since the epoch.
    pub mtime_ns: i128,
}

impl FileStamp {
    /// Reads the stamp of `path`.
    pub fn of(path: &Path) -> Result<Self, StoreError> {
        let meta = fs::metadata(path).map_err(store_err("reading metadata of", path))?;
        let mtime_ns = meta
            .modified()
            .ok()
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map(|d| d.as_nanos() as i128)
            .unwrap_or(0);
        Ok(Self { size: meta.len(), mtime_ns })
    }
}

/// A content hash remembered with the stamp it was computed at.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct StampedHash {
    /// The file.
    pub path: PathBuf,
    /// Its stamp when hashed.
    pub stamp: FileStamp,
    /// Its content hash.
    pub hash: String,
}

/// Returns the content hash of `path`, reusing `cached` when size and mtime are unchanged.
pub fn stamped_hash(path: &Path, cached: Option<&StampedHash>) -> Result<StampedHash, StoreError> {
    let stamp = FileStamp::of(path)?;
    if let Some(c) = cached
        && c.stamp == stamp
        && c.path == path
    {
        return Ok(c.clone());
    }
    Ok(StampedHash { path: path.to_path_buf(), stamp, hash: hash_file(path)? })
}

/// Writes `bytes` to `path` atomically: a temporary file in the same directory, flushed,
/// then renamed. An existing file with identical content is left untouched, so reruns that
/// produce the same bytes rewrite nothing.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<bool, StoreError> {
    if let Ok(existing) = fs::read(path)
        && existing == bytes
    {
        return Ok(false);
    }
    let dir = path.parent().unwrap_or(Path::new("."));
    fs::create_dir_all(dir).map_err(store_err("creating directory", dir))?;
    let tmp = tmp_path(path);
    let result = (|| {
        let mut f = fs::File::create(&tmp).map_err(store_err("creating", &tmp))?;
        f.write_all(bytes).map_err(store_err("writing", &tmp))?;
        f.sync_data().map_err(store_err("flushing", &tmp))?;
        drop(f);
        fs::rename(&tmp, path).map_err(store_err("renaming into place", path))
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result.map(|()| true)
}

fn tmp_path(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.{}.tmp", std::process::id()))
}

fn is_tmp_name(name: &str) -> bool {
    name.starts_with('.') && name.ends_with(".tmp")
}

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

/// `stage.json`: what ran, on what, with which parameters, and what it produced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
    /// Artifact paths relative to the stage directory, with content hashes.
    #[serde(default)]
    pub artifacts: BTreeMap<String, String>,
    /// Stage-specific counts.
    #[serde(default)]
    pub stats: BTreeMap<String, serde_json::Value>,
    /// Files written outside the stage directory (relative to `--out`), with content hashes.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub outputs: BTreeMap<String, String>,
    /// Bytes of each artifact (keys of `artifacts`): checked on every freshness decision.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub sizes: BTreeMap<String, u64>,
    /// Bytes of each output (keys of `outputs`).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub output_sizes: BTreeMap<String, u64>,
    /// Why it failed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// Set when a downstream stage found one of its artifacts unreadable: the stage is not
    /// fresh any more and reruns (what was found, in words).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub damaged: Option<String>,
    /// When and how long.
    #[serde(default)]
    pub timings: Timings,
}

impl StageRecord {
    /// A finished record of `stage` with `fingerprint` and nothing else (unit tests).
    #[cfg(test)]
    pub(crate) fn done_for_test(stage: &str, fingerprint: &str) -> Self {
        StageRecord {
            stage: stage.into(),
            tool_version: TOOL_VERSION.into(),
            status: StageStatus::Done,
            params: "p".into(),
            inputs: BTreeMap::new(),
            fingerprint: fingerprint.into(),
            artifacts: BTreeMap::new(),
            stats: BTreeMap::new(),
            outputs: BTreeMap::new(),
            sizes: BTreeMap::new(),
            output_sizes: BTreeMap::new(),
            error: None,
            damaged: None,
            timings: Timings::default(),
        }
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

    /// The stage's typed record (its `stats`), e.g. `stages::export::ExportRecord`.
    pub fn output<T: serde::de::DeserializeOwned>(&self) -> Result<T, serde_json::Error> {
        let map: serde_json::Map<String, serde_json::Value> =
            self.stats.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        serde_json::from_value(serde_json::Value::Object(map))
    }

    /// Checks that every artifact and output is there with its recorded size (and, with
    /// `hashes`, its recorded content hash); the first problem found, in words.
    pub fn check_files(&self, stage_dir: &Path, root: &Path, hashes: bool) -> Option<String> {
        let files = self
            .artifacts
            .iter()
            .map(|(rel, h)| (stage_dir.join(rel), rel, h, self.sizes.get(rel)))
            .chain(
                self.outputs
                    .iter()
                    .map(|(rel, h)| (root.join(rel), rel, h, self.output_sizes.get(rel))),
            );
        for (path, rel, hash, size) in files {
            let meta = match fs::metadata(&path) {
                Ok(m) if m.is_file() => m,
                _ => return Some(format!("{rel} is missing")),
            };
            if let Some(&want) = size
                && meta.len() != want
            {
                return Some(format!("{rel} is {} bytes, {want} recorded", meta.len()));
            }
            if hashes && hash_file(&path).ok().as_ref() != Some(hash) {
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
        let path = stage_dir.join(STAGE_RECORD);
        write_atomic(&path, &record_bytes(&r, &path)?)?;
        Ok(())
    }

    /// True when this record is a success with exactly this fingerprint.
    pub fn is_fresh(&self, fingerprint: &str) -> bool {
        self.status == StageStatus::Done
            && self.fingerprint == fingerprint
            && self.tool_version == TOOL_VERSION
    }
}

/// Fingerprint of a stage run from its name, parameter fingerprint and inputs.
pub fn stage_fingerprint(stage: &str, params: &str, inputs: &BTreeMap<String, String>) -> String {
    // Strings and a map of strings always serialise.
    let text = serde_json::json!([stage, TOOL_VERSION, params, inputs]).to_string();
    hash_bytes(text.as_bytes())
}

/// Collects one stage's artifacts and publishes them with the record last.
///
/// A new result is built beside the previous one, in `.<stage>.staging/` of the item, and
/// replaces it only when it is complete (`commit` or `fail`): until then the previous
/// result, its record and its outputs (`labels/`) stay exactly as they were, so a rerun that
/// fails or is killed loses nothing. Dropping the writer without committing discards the
/// new result. The swap is two renames (`<stage>` → `.<stage>.old`, staging → `<stage>`);
/// a kill between them is repaired by [`recover_stage_dir`] on the next run.
#[derive(Debug)]
pub struct StageWriter {
    dir: PathBuf,
    staging: PathBuf,
    previous: Option<StageRecord>,
    artifacts: BTreeMap<String, String>,
    outputs: BTreeMap<String, String>,
    sizes: BTreeMap<String, u64>,
    output_sizes: BTreeMap<String, u64>,
    /// Outputs outside the stage directory, written on commit.
    pending: Vec<(PathBuf, Vec<u8>)>,
    /// Where outputs live (`--out`), for sweeping the previous run's outputs on commit.
    root: Option<PathBuf>,
    done: bool,
}

/// The sibling of a stage directory with `suffix` (`.verify.staging`, `.verify.old`).
fn sibling(dir: &Path, suffix: &str) -> PathBuf {
    let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    dir.with_file_name(format!(".{name}.{suffix}"))
}

/// Finishes or undoes a swap a killed process left half done: the previous result
/// (`.<stage>.old`) goes back when the stage directory is missing, and is removed when the
/// new one is in place.
pub fn recover_stage_dir(dir: &Path) -> Result<(), StoreError> {
    let old = sibling(dir, "old");
    if !old.is_dir() {
        return Ok(());
    }
    if dir.is_dir() {
        fs::remove_dir_all(&old).map_err(store_err("removing the replaced result", &old))
    } else {
        fs::rename(&old, dir).map_err(store_err("restoring the previous result", dir))
    }
}

/// [`recover_stage_dir`] for every stage directory of an item.
pub fn recover_item_dir(item_dir: &Path) -> Result<(), StoreError> {
    let Ok(entries) = fs::read_dir(item_dir) else { return Ok(()) };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if let Some(stage) = name.strip_prefix('.').and_then(|n| n.strip_suffix(".old")) {
            recover_stage_dir(&item_dir.join(stage))?;
        }
    }
    Ok(())
}

fn remove_dir_if_there(dir: &Path) -> Result<(), StoreError> {
    match fs::remove_dir_all(dir) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(StoreError { action: "removing", path: dir.to_path_buf(), source: e }),
    }
}

impl StageWriter {
    /// Prepares a new run of the stage whose directory is `dir` (the previous result, if
    /// any, stays in place until [`StageWriter::commit`]).
    pub fn begin(dir: &Path) -> Result<Self, StoreError> {
        recover_stage_dir(dir)?;
        let staging = sibling(dir, "staging");
        remove_dir_if_there(&staging)?;
        fs::create_dir_all(&staging).map_err(store_err("creating directory", &staging))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            staging,
            previous: StageRecord::read(dir).ok().flatten(),
            artifacts: BTreeMap::new(),
            outputs: BTreeMap::new(),
            sizes: BTreeMap::new(),
            output_sizes: BTreeMap::new(),
            pending: Vec::new(),
            root: None,
            done: false,
        })
    }

    /// True when the previous result in place is a complete, undamaged success with exactly
    /// this fingerprint: a failed rerun keeps it instead of recording the failure.
    pub fn previous_is_fresh(&self, fingerprint: &str) -> bool {
        self.previous.as_ref().is_some_and(|r| r.is_fresh(fingerprint) && r.damaged.is_none())
    }

    /// Writes a file outside the stage directory: `root.join(rel)` (for `export`, whose
    /// labels live in `labels/`), on commit. `rel` must be relative and stay inside `root`.
    pub fn write_output(&mut self, root: &Path, rel: &str, bytes: &[u8]) -> Result<(), StoreError> {
        let path = root.join(checked_rel(rel, root)?);
        self.outputs.insert(rel.to_string(), hash_bytes(bytes));
        self.output_sizes.insert(rel.to_string(), bytes.len() as u64);
        self.pending.push((path, bytes.to_vec()));
        self.root = Some(root.to_path_buf());
        Ok(())
    }

    /// Outputs of the previous run under `root` that this run does not write again are
    /// removed on commit.
    pub fn sweep_outputs(&mut self, root: &Path) {
        self.root = Some(root.to_path_buf());
    }

    /// Where this run's artifacts are written until commit.
    pub fn staging_dir(&self) -> &Path {
        &self.staging
    }

    /// Writes one artifact (relative path, `/`-separated) atomically.
    pub fn write(&mut self, rel: &str, bytes: &[u8]) -> Result<(), StoreError> {
        let path = self.staging.join(checked_rel(rel, &self.staging)?);
        write_atomic(&path, bytes)?;
        self.artifacts.insert(rel.to_string(), hash_bytes(bytes));
        self.sizes.insert(rel.to_string(), bytes.len() as u64);
        Ok(())
    }

    /// Artifacts written so far.
    pub fn artifacts(&self) -> &BTreeMap<String, String> {
        &self.artifacts
    }

    /// Publishes the new result: the record into the staging directory, the outputs into
    /// place (the previous run's other outputs swept), then the staging directory replaces
    /// the stage directory.
    pub fn commit(mut self, mut record: StageRecord) -> Result<(), StoreError> {
        record.artifacts = std::mem::take(&mut self.artifacts);
        record.outputs = std::mem::take(&mut self.outputs);
        record.sizes = std::mem::take(&mut self.sizes);
        record.output_sizes = std::mem::take(&mut self.output_sizes);
        let path = self.staging.join(STAGE_RECORD);
        write_atomic(&path, &record_bytes(&record, &path)?)?;
        for (path, bytes) in std::mem::take(&mut self.pending) {
            remove_leftover_tmp_of(&path);
            write_atomic(&path, &bytes)?;
        }
        if let (Some(root), Some(previous)) = (&self.root, &self.previous) {
            for old in previous.outputs.keys() {
                if !record.outputs.contains_key(old) {
                    let _ = fs::remove_file(root.join(old));
                }
            }
        }
        self.swap()
    }

    /// Records a failure: no artifacts are kept, the record says why (it replaces the
    /// previous result: call it only when [`StageWriter::previous_is_fresh`] is false).
    pub fn fail(mut self, mut record: StageRecord) -> Result<(), StoreError> {
        remove_dir_if_there(&self.staging)?;
        fs::create_dir_all(&self.staging)
            .map_err(store_err("creating directory", &self.staging))?;
        record.artifacts.clear();
        let path = self.staging.join(STAGE_RECORD);
        write_atomic(&path, &record_bytes(&record, &path)?)?;
        self.swap()
    }

    fn swap(&mut self) -> Result<(), StoreError> {
        let old = sibling(&self.dir, "old");
        remove_dir_if_there(&old)?;
        if self.dir.is_dir() {
            fs::rename(&self.dir, &old).map_err(store_err("setting aside", &self.dir))?;
        }
        fs::rename(&self.staging, &self.dir)
            .map_err(store_err("renaming into place", &self.dir))?;
        self.done = true;
        remove_dir_if_there(&old)
    }
}

impl Drop for StageWriter {
    /// An uncommitted result is discarded; the previous one stays.
    fn drop(&mut self) {
        if !self.done {
            let _ = fs::remove_dir_all(&self.staging);
        }
    }
}

fn checked_rel(rel: &str, dir: &Path) -> Result<PathBuf, StoreError> {
    let p = Path::new(rel);
    if p.components().all(|c| matches!(c, Component::Normal(_))) {
        Ok(p.to_path_buf())
    } else {
        Err(StoreError {
            action: "refusing to write outside the stage directory",
            path: dir.join(rel),
            source: io::Error::new(io::ErrorKind::InvalidInput, "artifact path must be relative"),
        })
    }
}

/// Removes the temporaries that earlier, killed writers of `path` left beside it
/// (`.<name>.<pid>.tmp`). Only for files one process at a time writes: an item's label files
/// (its shard's lock), the manifest (the manifest lock), a shard's run records.
pub fn remove_leftover_tmp_of(path: &Path) {
    let (Some(dir), Some(name)) = (path.parent(), path.file_name()) else { return };
    let prefix = format!(".{}.", name.to_string_lossy());
    let Ok(entries) = fs::read_dir(dir) else { return };
    for entry in entries.flatten() {
        let n = entry.file_name().to_string_lossy().into_owned();
        if n.starts_with(&prefix) && is_tmp_name(&n) {
            let _ = fs::remove_file(entry.path());
        }
    }
}

/// Removes temporaries a killed process left directly in `dir` (not below it).
pub fn remove_leftover_tmp(dir: &Path) {
    let Ok(entries) = fs::read_dir(dir) else { return };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if is_tmp_name(&name) && entry.path().is_file() {
            let _ = fs::remove_file(entry.path());
        }
    }
}

/// Whether a non-ASCII character can stand in a path component and a URL as it is: every
/// script's letters, marks, digits and symbols can; control, space and invisible format
/// characters (zero-width, bidirectional controls, byte-order mark) cannot.
fn keeps_non_ascii(c: char) -> bool {
    !(c.is_control()
        || c.is_whitespace()
        || matches!(c, '\u{200b}'..='\u{200f}' | '\u{202a}'..='\u{202e}' | '\u{2060}'..='\u{2069}' | '\u{feff}' | '\u{fff9}'..='\u{fffb}'))
}

/// Makes a dataset, scene or image name safe as one path component (and in a URL):
/// ASCII characters outside `[A-Za-z0-9._-]` become `_` (so every name that was safe
/// before stays the same), letters of every other script are kept as they are; a
/// non-ASCII character that cannot be kept becomes `_` and the name gets a hash of the
/// original, so distinct names stay distinct. Names that are empty or start with `.` are
/// prefixed, and names over 120 bytes are cut (at a character) and hashed.
pub fn sanitize_component(name: &str) -> String {
    let mut lossy_non_ascii = false;
    let mut s: String = name
        .chars()
        .map(|c| {
            let safe_ascii = c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-');
            if safe_ascii || (!c.is_ascii() && keeps_non_ascii(c)) {
                c
            } else {
                lossy_non_ascii |= !c.is_ascii();
                '_'
            }
        })
        .collect();
    if s.is_empty() || s.starts_with('.') {
        s.insert(0, '_');
    }
    if s.len() > 120 || lossy_non_ascii {
        let h = hash_bytes(name.as_bytes());
        let mut cut = s.len().min(100);
        while !s.is_char_boundary(cut) {
            cut -= 1;
        }
        s.truncate(cut);
        s.push('-');
        s.push_str(&h[..12]);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(stage: &str) -> StageRecord {
        StageRecord::done_for_test(stage, "f")
    }

    #[test]
    fn commit_publishes_artifacts_and_record_last_and_sweeps_stale_files() {
        let dir = tempfile::tempdir().unwrap();
        let stage = dir.path().join("project");
        let mut w = StageWriter::begin(&stage).unwrap();
        w.write("crops/00.png", b"a").unwrap();
        w.write("old.txt", b"x").unwrap();
        assert!(StageRecord::read(&stage).unwrap().is_none(), "no record before commit");
        w.commit(record("project")).unwrap();
        let r = StageRecord::read(&stage).unwrap().unwrap();
        assert!(r.is_fresh("f"));
        assert_eq!(r.artifacts.len(), 2);

        let mut w = StageWriter::begin(&stage).unwrap();
        assert!(w.previous_is_fresh("f"));
        w.write("crops/00.png", b"a").unwrap();
        assert!(stage.join("old.txt").exists(), "the previous result stays until commit");
        assert!(StageRecord::read(&stage).unwrap().is_some());
        w.commit(record("project")).unwrap();
        assert!(!stage.join("old.txt").exists(), "stale artifact swept");
        assert!(stage.join("crops/00.png").exists());

        // Dropped without commit: the previous result is untouched, nothing left beside it.
        let mut w = StageWriter::begin(&stage).unwrap();
        w.write("crops/00.png", b"b").unwrap();
        drop(w);
        assert_eq!(fs::read(stage.join("crops/00.png")).unwrap(), b"a");
        assert!(StageRecord::read(&stage).unwrap().unwrap().is_fresh("f"));
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1, "no staging directory left");
    }

    #[test]
    fn identical_rewrites_keep_the_old_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.bin");
        assert!(write_atomic(&p, b"hello").unwrap());
        assert!(!write_atomic(&p, b"hello").unwrap());
        assert!(write_atomic(&p, b"world").unwrap());
        assert_eq!(fs::read(&p).unwrap(), b"world");
    }

    #[test]
    fn a_swap_killed_half_way_is_repaired() {
        let dir = tempfile::tempdir().unwrap();
        let stage = dir.path().join("s");
        let mut w = StageWriter::begin(&stage).unwrap();
        w.write("a.txt", b"a").unwrap();
        w.commit(record("s")).unwrap();
        // Killed after the first rename: the previous result comes back.
        fs::rename(&stage, dir.path().join(".s.old")).unwrap();
        fs::create_dir_all(dir.path().join(".s.staging")).unwrap();
        StageWriter::begin(&stage).unwrap();
        assert_eq!(fs::read(stage.join("a.txt")).unwrap(), b"a");
        // Killed after the second: the replaced result goes.
        fs::create_dir_all(dir.path().join(".s.old")).unwrap();
        recover_item_dir(dir.path()).unwrap();
        assert!(!dir.path().join(".s.old").exists());
        assert!(stage.join("a.txt").exists());
    }

    #[test]
    fn artifact_paths_cannot_escape() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = StageWriter::begin(dir.path()).unwrap();
        assert!(w.write("../evil", b"x").is_err());
        assert!(w.write("/etc/evil", b"x").is_err());
    }

    #[test]
    fn sanitized_names_are_single_safe_components() {
        assert_eq!(sanitize_component("scene_00008"), "scene_00008");
        assert_eq!(sanitize_component("../../etc"), "_.._.._etc");
        assert_eq!(sanitize_component(".."), "_..");
        assert_eq!(sanitize_component(""), "_");
        assert_eq!(sanitize_component("a b/c"), "a_b_c");
        assert!(sanitize_component(&"x".repeat(300)).len() <= 120);
    }

    #[test]
    fn names_of_every_script_stay_readable_and_distinct() {
        assert_eq!(sanitize_component("客厅"), "客厅");
        assert_eq!(sanitize_component("卧室"), "卧室");
        assert_eq!(sanitize_component("Küche"), "Küche");
        assert_eq!(sanitize_component("कमरा"), "कमरा", "vowel signs are kept");
        assert_eq!(sanitize_component("غرفة_1"), "غرفة_1");
        assert_eq!(sanitize_component("客厅 1"), "客厅_1", "ASCII as before");
        // Invisible characters cannot be kept: replaced, and the name hashed to stay unique.
        let a = sanitize_component("a\u{200b}b");
        let b = sanitize_component("a\u{feff}b");
        assert!(a.starts_with("a_b-") && b.starts_with("a_b-") && a != b, "{a} {b}");
        // Long names of multi-byte characters are cut at a character.
        let long = sanitize_component(&"客".repeat(100));
        assert!(long.len() <= 120 && long.starts_with("客"), "{long}");
        // Sanitising is idempotent (keys read back from files parse).
        for n in ["客厅", &a, &long, "_..", "a_b_c"] {
            assert_eq!(sanitize_component(n), n);
        }
    }
}
