//! The writer of one stage's result: artifacts built in a staging directory beside the
//! previous result, the record written last, the two swapped when complete.

use std::collections::BTreeMap;
use std::fs;
use std::io;
use std::path::{Component, Path, PathBuf};

use super::{
    FileEntry, Place, StageRecord, StoreError, hash_bytes, remove_leftover_tmp_of, store_err,
    write_atomic,
};
use crate::artifacts::{Artifact, Encode, EncodeError};

/// Why [`StageWriter::put`] could not write an artifact.
#[derive(Debug, thiserror::Error)]
pub enum PutError {
    /// The value could not be encoded.
    #[error(transparent)]
    Encode(#[from] EncodeError),
    /// The file could not be written.
    #[error(transparent)]
    Store(#[from] StoreError),
}

fn entry(bytes: &[u8]) -> FileEntry {
    FileEntry { hash: hash_bytes(bytes), size: Some(bytes.len() as u64) }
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
    files: BTreeMap<(Place, String), FileEntry>,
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

/// Removes the staging directories (`.<stage>.staging/`) a killed process left in an item
/// directory. Only a running stage writes one, so outside a run's pipeline each is garbage:
/// its stage's result is the one in place (a half-done swap is [`recover_item_dir`]'s).
pub fn remove_leftover_staging(item_dir: &Path) {
    let Ok(entries) = fs::read_dir(item_dir) else { return };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') && name.ends_with(".staging") && entry.path().is_dir() {
            let _ = fs::remove_dir_all(entry.path());
        }
    }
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
            files: BTreeMap::new(),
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
        self.files.insert((Place::Out, rel.to_string()), entry(bytes));
        self.pending.push((path, bytes.to_vec()));
        self.root = Some(root.to_path_buf());
        Ok(())
    }

    /// Outputs of the previous run under `root` that this run does not write again are
    /// removed on commit.
    pub fn sweep_outputs(&mut self, root: &Path) {
        self.root = Some(root.to_path_buf());
    }

    /// Writes one artifact (relative path, `/`-separated) atomically.
    pub fn write(&mut self, rel: &str, bytes: &[u8]) -> Result<(), StoreError> {
        let path = self.staging.join(checked_rel(rel, &self.staging)?);
        write_atomic(&path, bytes)?;
        self.files.insert((Place::Stage, rel.to_string()), entry(bytes));
        Ok(())
    }

    /// Writes `value` as the artifact `artifact`, encoded by its codec (the one encoding of
    /// that file).
    pub fn put<C, V>(&mut self, artifact: &Artifact<C>, value: &V) -> Result<(), PutError>
    where
        C: Encode<V>,
        V: ?Sized,
    {
        let bytes = artifact.encode(value)?;
        self.write(artifact.rel(), &bytes)?;
        Ok(())
    }

    /// Publishes the new result: the record into the staging directory, the outputs into
    /// place (the previous run's other outputs swept), then the staging directory replaces
    /// the stage directory.
    pub fn commit(mut self, mut record: StageRecord) -> Result<(), StoreError> {
        record.files = std::mem::take(&mut self.files);
        record.write(&self.staging)?;
        for (path, bytes) in std::mem::take(&mut self.pending) {
            remove_leftover_tmp_of(&path);
            write_atomic(&path, &bytes)?;
        }
        if let (Some(root), Some(previous)) = (&self.root, &self.previous) {
            for old in previous.outputs() {
                if !record.files.contains_key(&(Place::Out, old.to_string())) {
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
        record.files.retain(|(place, _), _| *place != Place::Stage);
        record.write(&self.staging)?;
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
