//! The artifact store: work-directory layout, `stage.json` records, atomic writes and
//! content fingerprints (SPEC section 8).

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

    /// The stage's typed record (its `stats`), e.g. [`crate::stages::export::ExportRecord`].
    pub fn output<T: serde::de::DeserializeOwned>(&self) -> Result<T, serde_json::Error> {
        crate::stages::read_stats(&self.stats)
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
/// `begin` removes the old record first, so an interrupted rerun is never mistaken for a
/// fresh result; `commit` renames every artifact into place, removes files that are no
/// longer produced, and writes `stage.json` last.
#[derive(Debug)]
pub struct StageWriter {
    dir: PathBuf,
    artifacts: BTreeMap<String, String>,
    outputs: BTreeMap<String, String>,
    sizes: BTreeMap<String, u64>,
    output_sizes: BTreeMap<String, u64>,
    old_outputs: Vec<PathBuf>,
}

impl StageWriter {
    /// Prepares `dir` for a new run of its stage.
    pub fn begin(dir: &Path) -> Result<Self, StoreError> {
        fs::create_dir_all(dir).map_err(store_err("creating directory", dir))?;
        // Outputs of the previous run outside the stage directory, swept on commit if this
        // run does not write them again.
        let old_outputs = StageRecord::read(dir)
            .ok()
            .flatten()
            .map(|r| r.outputs.keys().map(PathBuf::from).collect())
            .unwrap_or_default();
        let record = dir.join(STAGE_RECORD);
        match fs::remove_file(&record) {
            Ok(()) => {}
            Err(e) if e.kind() == io::ErrorKind::NotFound => {}
            Err(e) => return Err(StoreError { action: "removing", path: record, source: e }),
        }
        remove_tmp_files(dir)?;
        Ok(Self {
            dir: dir.to_path_buf(),
            artifacts: BTreeMap::new(),
            outputs: BTreeMap::new(),
            sizes: BTreeMap::new(),
            output_sizes: BTreeMap::new(),
            old_outputs,
        })
    }

    /// Writes a file outside the stage directory: `root.join(rel)` (for `export`, whose
    /// labels live in `labels/`). `rel` must be relative and stay inside `root`.
    pub fn write_output(&mut self, root: &Path, rel: &str, bytes: &[u8]) -> Result<(), StoreError> {
        let path = root.join(checked_rel(rel, root)?);
        remove_leftover_tmp_of(&path);
        write_atomic(&path, bytes)?;
        self.outputs.insert(rel.to_string(), hash_bytes(bytes));
        self.output_sizes.insert(rel.to_string(), bytes.len() as u64);
        Ok(())
    }

    /// Removes outputs of the previous run that this run did not write again.
    pub fn sweep_outputs(&self, root: &Path) {
        for old in &self.old_outputs {
            let rel = old.to_string_lossy();
            if !self.outputs.contains_key(rel.as_ref()) {
                let _ = fs::remove_file(root.join(old));
            }
        }
    }

    /// The stage directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Writes one artifact (relative path, `/`-separated) atomically.
    pub fn write(&mut self, rel: &str, bytes: &[u8]) -> Result<(), StoreError> {
        let path = self.dir.join(checked_rel(rel, &self.dir)?);
        write_atomic(&path, bytes)?;
        self.artifacts.insert(rel.to_string(), hash_bytes(bytes));
        self.sizes.insert(rel.to_string(), bytes.len() as u64);
        Ok(())
    }

    /// Artifacts written so far.
    pub fn artifacts(&self) -> &BTreeMap<String, String> {
        &self.artifacts
    }

    /// Removes stale artifacts, then writes the record last.
    pub fn commit(self, mut record: StageRecord) -> Result<(), StoreError> {
        sweep(&self.dir, &self.dir, &self.artifacts)?;
        record.artifacts = self.artifacts;
        record.outputs = self.outputs;
        record.sizes = self.sizes;
        record.output_sizes = self.output_sizes;
        let path = self.dir.join(STAGE_RECORD);
        write_atomic(&path, &record_bytes(&record, &path)?)?;
        Ok(())
    }

    /// Records a failure: no artifacts are kept, the record says why.
    pub fn fail(self, mut record: StageRecord) -> Result<(), StoreError> {
        let empty = BTreeMap::new();
        sweep(&self.dir, &self.dir, &empty)?;
        record.artifacts.clear();
        let path = self.dir.join(STAGE_RECORD);
        write_atomic(&path, &record_bytes(&record, &path)?)?;
        Ok(())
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

fn remove_tmp_files(dir: &Path) -> Result<(), StoreError> {
    let Ok(entries) = fs::read_dir(dir) else { return Ok(()) };
    for entry in entries.flatten() {
        let path = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        if path.is_dir() {
            remove_tmp_files(&path)?;
        } else if is_tmp_name(&name) {
            fs::remove_file(&path).map_err(store_err("removing leftover", &path))?;
        }
    }
    Ok(())
}

fn sweep(root: &Path, dir: &Path, keep: &BTreeMap<String, String>) -> Result<(), StoreError> {
    let Ok(entries) = fs::read_dir(dir) else { return Ok(()) };
    for entry in entries.flatten() {
        let path = entry.path();
        if path.is_dir() {
            sweep(root, &path, keep)?;
            let _ = fs::remove_dir(&path); // only succeeds when empty
            continue;
        }
        let rel = path.strip_prefix(root).unwrap_or(&path).to_string_lossy().replace('\\', "/");
        if rel != STAGE_RECORD && !keep.contains_key(&rel) {
            fs::remove_file(&path).map_err(store_err("removing stale artifact", &path))?;
        }
    }
    Ok(())
}

/// Makes a dataset, scene or image name safe as one path component: characters outside
/// `[A-Za-z0-9._-]` become `_`, and names that are empty or start with `.` are prefixed.
pub fn sanitize_component(name: &str) -> String {
    let mut s: String = name
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') { c } else { '_' })
        .collect();
    if s.is_empty() || s.starts_with('.') {
        s.insert(0, '_');
    }
    if s.len() > 120 {
        let h = hash_bytes(name.as_bytes());
        s.truncate(100);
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
        assert!(StageRecord::read(&stage).unwrap().is_none(), "begin removes the old record");
        w.write("crops/00.png", b"a").unwrap();
        w.commit(record("project")).unwrap();
        assert!(!stage.join("old.txt").exists(), "stale artifact swept");
        assert!(stage.join("crops/00.png").exists());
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
    fn leftover_temporaries_are_removed_on_begin() {
        let dir = tempfile::tempdir().unwrap();
        let stage = dir.path().join("s");
        fs::create_dir_all(stage.join("crops")).unwrap();
        fs::write(stage.join("crops/.00.png.123.tmp"), b"partial").unwrap();
        StageWriter::begin(&stage).unwrap();
        assert!(!stage.join("crops/.00.png.123.tmp").exists());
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
}
